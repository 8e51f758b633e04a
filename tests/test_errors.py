"""The error tree: every error class of the project is a RobotHilError under the right branch,
keeps its builtin base, and user mistakes are UserErrors (the CLI prints them in one line)."""

import ast
import importlib
from pathlib import Path

import pytest

from controller.errors import RobotHilError, RunError, UserError

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("controller", "plant_fmu", "hil", "tools")
_BUILTIN = (ValueError, RuntimeError, OSError, AssertionError)


def _error_classes():
    """(module, class name) of every class deriving from an exception, found by parsing the
    sources (so that a new error class cannot be forgotten)."""
    found = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"))
            for node in tree.body:
                if isinstance(node, ast.ClassDef) and node.bases and (
                        node.name.endswith(("Error", "Failure")) or node.name == "UnknownBackend"):
                    mod = ".".join(path.relative_to(ROOT).with_suffix("").parts)
                    found.append((mod.removesuffix(".__init__"), node.name))
    return found


CLASSES = _error_classes()


def test_the_source_scan_finds_the_known_errors():
    names = {n for _, n in CLASSES}
    assert {"RobotFileError", "BenchFileError", "PlantError", "ScenarioError", "CanHubError",
            "UnknownBackend", "SweepError"} <= names
    assert len(CLASSES) >= 27


@pytest.mark.parametrize("module, name", CLASSES)
def test_every_error_class_is_a_robot_hil_error(module, name):
    cls = getattr(importlib.import_module(module), name)
    assert issubclass(cls, RobotHilError)
    assert issubclass(cls, _BUILTIN) or cls in (RobotHilError,) or name == "ScenarioFailure"


USER = ["controller.robot.RobotFileError", "controller.kinematics.KinematicsError",
        "controller.motion.MotionError", "controller.profiles.ProfileError", "controller.shaping.ShaperError",
        "controller.feedback.FeedbackError", "hil.bench_config.BenchFileError", "hil.scenario.schema.ScenarioError",
        "hil.faults.FaultError", "hil.backends.UnknownBackend", "hil.sweep.GridFileError",
        "plant_fmu.plant.PortMapError", "hil.cli.UserError", "hil.emulator.plant_host.PlantOptionsError"]
RUN = ["controller.task.ControllerError", "plant_fmu.plant.PlantError", "plant_fmu.build.BuildError",
       "hil.io.BackendError", "hil.bench.BenchError", "hil.demo.DemoError", "hil.sweep.SweepError",
       "hil.emulator.virtual_cabinet.CabinetError", "hil.emulator.plant_host.PlantStartError", "hil.backends.rs232_client.SerialLinkError",
       "hil.wire.rs232.FrameError", "hil.transport.canhub.CanHubError", "hil.analysis.study_model.StudyError"]


def _cls(dotted):
    mod, _, name = dotted.rpartition(".")
    return getattr(importlib.import_module(mod), name)


@pytest.mark.parametrize("dotted", USER)
def test_user_mistakes_are_user_errors_and_value_errors(dotted):
    cls = _cls(dotted)
    assert issubclass(cls, UserError) and issubclass(cls, ValueError) and cls.exit_code == 2


@pytest.mark.parametrize("dotted", RUN)
def test_run_time_failures_keep_their_builtin_base(dotted):
    cls = _cls(dotted)
    assert issubclass(cls, RunError)
    former = {"FrameError": ValueError, "CanHubError": OSError}.get(cls.__name__, RuntimeError)
    assert issubclass(cls, former)


def test_exit_codes_and_builtin_catching():
    assert (UserError.exit_code, RunError.exit_code) == (2, 1)
    assert _cls("hil.bench.BenchError").exit_code == 2  # nothing ran: as before
    with pytest.raises(ValueError):
        raise _cls("controller.robot.RobotFileError")("x")
    from hil.transport.canhub import CanHubError

    e = CanHubError(98, "in use")  # still an OSError with its errno
    assert e.errno == 98 and isinstance(e, RobotHilError)
    from hil.pytest_plugin import HilExpectationError

    assert issubclass(HilExpectationError, AssertionError)


def test_real_user_mistakes_raise_user_errors(tmp_path):
    from controller.robot import Robot
    from hil.bench_config import load_bench
    from hil.sweep import load_grid
    from plant_fmu.plant import load_port_map

    bad = tmp_path / "x.toml"
    bad.write_text("a = [\n")
    for load in (Robot.load, load_bench, load_grid, load_port_map):
        with pytest.raises(UserError, match="not valid TOML") as e:
            load(bad)
        assert str(bad) in str(e.value)
