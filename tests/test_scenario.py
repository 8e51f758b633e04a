"""Scenarios: the shipped examples pass on both backends, failures read well (and in JUnit),
malformed files are refused with the key named, the pytest plugin works from a user's tests."""

import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from hil.cli import main
from hil.scenario import ScenarioError, load_scenario, run_file, scenario_from_dict

EXAMPLES = Path(__file__).resolve().parent.parent / "hil" / "scenarios"


@pytest.mark.parametrize("name", ["paper_experiment", "faults", "captures"])
def test_examples_pass_on_fmu_backend(name, tmp_path):
    res = run_file(EXAMPLES / f"{name}.scenario.toml", out_dir=tmp_path, log=None)
    assert res.ok, [s.failure_text() for s in res.steps if not s.ok]
    assert (tmp_path / "recording.mf4").is_file() and (tmp_path / "summary.md").is_file()


# On the CAN benches the faults example: the scenario runner through each CAN backend. The paper
# experiment adds no path there: its steps are the bench's step classes (hil.steps: enable,
# home, Cartesian T and S lines), which the demo runs over the hub on the master, CSV and CSP,
# its T/S numbers checked against the FMU backend (tests/test_cabinet.py::test_demo_over_hub_on_the_master); the cabinet in a thread
# (analog bus file) is the FMU backend bit for bit in lockstep
# (test_cabinet.py::test_lockstep_bit_identical_to_fmu_backend); schema, expectations and
# compare steps are backend-independent (test_examples_pass_on_fmu_backend[paper_experiment]).
@pytest.mark.slow
@pytest.mark.parametrize("name", ["faults"])
def test_examples_pass_on_cabinet_backend(name, tmp_path):
    res = run_file(EXAMPLES / f"{name}.scenario.toml", out_dir=tmp_path, backend="cabinet", log=None)
    assert res.ok, [s.failure_text() for s in res.steps if not s.ok]


FAILING = """
[scenario]
name = "too_strict"
[[steps]]
do = "enable"
[[steps]]
do = "move_joint"
label = "big move"
by_deg = [30, 0, 0, 0, 0, 0]
expect = { tracking_error_max_rad = 1e-6 }
[[steps]]
do = "wait"
seconds = 0.1
"""


def test_failing_expectation_message_and_junit(tmp_path, capsys):
    f = tmp_path / "strict.scenario.toml"
    f.write_text(FAILING)
    junit = tmp_path / "junit.xml"
    rc = main(["run", str(f), "--junit", str(junit), "--out", str(tmp_path / "out")])
    assert rc == 1
    out = capsys.readouterr().out
    assert "big move: FAIL" in out
    assert "tracking error joint1.follow_err_rad (q_set − q) =" in out and "bound 1e-06 rad at tick" in out
    root = ET.parse(junit).getroot()
    cases = {c.get("name"): c for c in root.iter("testcase")}
    fail = cases["01 big move"].find("failure")
    assert fail is not None and "tracking error" in fail.get("message")
    assert cases["02 wait#2"].find("failure") is None  # the later step still ran and passed


@pytest.mark.parametrize("mutate, fragment", [
    (lambda d: d["steps"][1].__setitem__("by_degs", [1] * 6), "steps[1].by_degs"),
    (lambda d: d["steps"][1].__setitem__("speed_scale", "fast"), "steps[1].speed_scale"),
    (lambda d: d["steps"][1].__setitem__("do", "teleport"), "steps[1].do"),
    (lambda d: d["steps"].append({"do": "wait"}), "seconds"),
    (lambda d: d["steps"].append({"do": "compare", "metric": "rms", "baseline": "nope", "candidate": "big move",
                                  "min_reduction_pct": 1.0}), "steps[3].baseline"),
    (lambda d: d["steps"].append({"do": "inject", "fault": "meteor"}), "steps[3].fault"),
    (lambda d: d["steps"][1]["expect"].__setitem__("tracking_err", 1.0), "steps[1].expect.tracking_err"),
    (lambda d: d.__setitem__("bench", {"period_s": "1ms"}), "period_s"),
    (lambda d: d["steps"][1].__setitem__("to_deg", [0] * 6), "exactly one of"),
    (lambda d: d["steps"].append({"do": "jog", "axis": "q7", "speed": 0.1, "seconds": 0.1}), "steps[3].axis"),
    (lambda d: d["steps"].append({"do": "jog", "axis": "x", "speed": 0.1, "seconds": 0.1, "frame": "moon"}),
     "steps[3].frame"),
    (lambda d: d["steps"].append({"do": "inject", "fault": "encoder_glitch", "params": {"axis": 2, "cnt": 1}}),
     "steps[3].params"),
    (lambda d: d["steps"].append({"do": "inject", "fault": "can_drop", "params": {"axis": 9}}), "steps[3].params"),
])
def test_malformed_scenarios_name_the_key(mutate, fragment):
    import tomllib

    data = tomllib.loads(FAILING)
    mutate(data)
    with pytest.raises(ScenarioError) as exc:
        scenario_from_dict(data, "bad.scenario.toml")
    assert fragment in str(exc.value) and "bad.scenario.toml" in str(exc.value)


def test_toml_syntax_error_names_line(tmp_path):
    f = tmp_path / "x.scenario.toml"
    f.write_text("[scenario]\nname = \n")
    with pytest.raises(ScenarioError, match="line 2"):
        load_scenario(f)


def test_impossible_goal_refused_before_motion(tmp_path, capsys):
    f = tmp_path / "far.scenario.toml"
    f.write_text('[[steps]]\ndo = "enable"\n[[steps]]\ndo = "move_linear"\n'
                 'to_xyz_m = [1.5, 0, 0.4]\nrpy_deg = [180, 0, 0]\n')
    rc = main(["run", str(f), "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err
    assert "steps[1].to_xyz_m" in err and "unreachable" in err


def test_impossible_step_refused_before_the_bench_starts(tmp_path, monkeypatch):
    """Nothing is started (no hub, no cabinet process, no drives) for a scenario that cannot run."""
    import hil.scenario.runner as scenario_module

    f = tmp_path / "far.scenario.toml"
    f.write_text('[bench]\nbackend = { name = "cabinet", cabinet = "process", can = { interface = "socketcand", '
                 'host = "127.0.0.1", port = 0 } }\n[[steps]]\ndo = "enable"\n[[steps]]\ndo = "move_joint"\n'
                 'to_deg = [400, 0, 0, 0, 90, 0]\n')

    def no_bench(*a, **k):
        raise AssertionError("the bench was opened")

    monkeypatch.setattr(scenario_module, "Bench", no_bench)
    with pytest.raises(ScenarioError, match="steps\\[1\\].to_deg.*outside the joint limits"):
        run_file(f, log=None)


def test_fault_not_offered_by_backend_is_refused(tmp_path):
    f = tmp_path / "kill.scenario.toml"
    f.write_text('[[steps]]\ndo = "enable"\n[[steps]]\ndo = "inject"\nfault = "cabinet_kill"\n')
    with pytest.raises(ScenarioError, match="steps\\[1\\].*cabinet_kill.*backend 'fmu'"):
        run_file(f, log=None)


PLUGIN_TEST = '''
import pytest

def test_line_move(hil_bench):
    hil_bench.enable()
    step = hil_bench.move_linear(by_xyz_m=[0.0, 0.08, 0.0], profile="S", settle_s=0.2,
                                 expect={"tracking_error_max_rad": 0.01})
    assert hil_bench.column("joint1.q_rad", step).size == step.last_tick - step.first_tick + 1
    assert step.metrics["band_10_30_max"] > 0

def test_too_strict(hil_bench):
    hil_bench.enable()
    hil_bench.move_joint(by_deg=[20, 0, 0, 0, 0, 0], expect={"tracking_error_max_rad": 1e-7})

@pytest.mark.hil_backend("cabinet")
def test_on_cabinet(hil_bench):
    hil_bench.enable()
    assert hil_bench.bench.backend.name == "cabinet"
'''


@pytest.mark.slow  # a nested pytest run
def test_pytest_plugin_fixture_and_scenario_items(tmp_path):
    (tmp_path / "test_user.py").write_text(PLUGIN_TEST)
    (tmp_path / "strict.scenario.toml").write_text(FAILING)
    ok = (EXAMPLES / "faults.scenario.toml").read_text()
    (tmp_path / "faults.scenario.toml").write_text(ok)
    junit = tmp_path / "j.xml"
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path),
                        f"--junitxml={junit}", "--rootdir", str(tmp_path)], capture_output=True, text=True,
                       cwd=tmp_path, timeout=600)
    out = r.stdout + r.stderr
    assert r.returncode == 1, out
    assert "2 failed, 3 passed" in out, out
    assert "tracking error joint1.follow_err_rad" in out  # the fixture's failure names signal, bound, tick
    root = ET.parse(junit).getroot()
    names = {c.get("name"): c for c in root.iter("testcase")}
    assert names["strict"].find("failure") is not None
    assert names["faults"].find("failure") is None


@pytest.mark.slow
@pytest.mark.parametrize("name", ["faults"])   # why not paper_experiment: see above
def test_examples_pass_on_cabinet_over_the_hub(name, tmp_path, hub_config):
    """As the shipped hub bench runs them: the drives booted as CiA 402 (CSV) from the bus file
    (cabinet_analog.bus.toml in a thread: test_examples_pass_on_cabinet_backend)."""
    from hil.scenario import ScenarioRunner

    sc = load_scenario(EXAMPLES / f"{name}.scenario.toml")
    res = ScenarioRunner(sc, bench_config=hub_config(bus=str(EXAMPLES.parent / "benches" / "cabinet.bus.toml")),
                         log=None).run()
    assert res.ok, [s.failure_text() for s in res.steps if not s.ok]


VOCABULARY = """
[scenario]
name = "vocabulary"
[expect]
max_skipped = 0
[[steps]]
do = "enable"
[[steps]]
do = "jog"
label = "jog up"
axis = "z"
speed = 0.02
seconds = 0.3
[[steps]]
do = "move_linear"
label = "shaped"
by_xyz_m = [0, 0.1, 0]
profile = "S"
shaper = "ZVD"
shaper_hz = 14.6
shaper_zeta = 0.024
settle_s = 0.5
expect = { vibration = { band_10_30_max_max = BAND, peak_to_peak_max = 100.0 }, final_position_tol_m = 0.001, final_rotation_tol_rad = 0.01, no_fault = true }
[[steps]]
do = "stop"
[[steps]]
do = "disable"
expect = { drive_states = "disabled" }
"""


def test_scenario_vocabulary_jog_shaper_vibration_stop_disable(tmp_path):
    """Each word does what it says: the jog lifts the tool by speed x time (jerk-limited ends),
    the shaped line arrives, the vibration bound is checked, stop and disable leave drives off."""
    from controller.kinematics import fk

    f = tmp_path / "vocabulary.scenario.toml"
    from hil.scenario import ScenarioRunner

    f.write_text(VOCABULARY.replace("BAND", "100.0"))
    runner = ScenarioRunner(load_scenario(f), out_dir=tmp_path / "ok", log=None)
    res = runner.run()
    assert res.ok, [s.failure_text() for s in res.steps if not s.ok]
    assert res.name == "vocabulary" and [s.action for s in res.steps] == [
        "enable", "jog", "move_linear", "stop", "disable"]
    shaped = res.steps[2]
    assert shaped.metrics["band_10_30_max"] < 100.0
    bench = runner.bench
    rec = bench.recorder
    import numpy as np

    q = np.column_stack([rec.column(f"joint{i}.q_set_rad") for i in range(1, 7)])
    jog = res.steps[1]
    z0, z1 = fk(bench.robot, q[jog.first_tick])[2, 3], fk(bench.robot, q[jog.last_tick])[2, 3]
    assert 0.8 * 0.02 * 0.3 < z1 - z0 < 1.01 * 0.02 * 0.3  # up by about speed x time (ramps shorten it)
    assert not np.column_stack([rec.column(f"joint{i}.enable") for i in range(1, 7)])[-1].any()
    # the same vibration bound made impossible fails, naming the metric and the bound
    bound = shaped.metrics["band_10_30_max"] / 2
    f.write_text(VOCABULARY.replace("BAND", repr(bound)))
    res = run_file(f, out_dir=tmp_path / "strict", log=None)
    bad = [s for s in res.steps if not s.ok]
    assert [s.label for s in bad] == ["shaped"]
    assert "band_10_30_max" in bad[0].failure_text() and f"{bound:g}" in bad[0].failure_text()


def test_a_scenario_that_cannot_start_is_a_junit_failure_and_the_others_run(tmp_path, capsys):
    ok = tmp_path / "ok.scenario.toml"
    ok.write_text('[[steps]]\ndo = "enable"\n')
    broken = tmp_path / "nofmu.scenario.toml"
    broken.write_text('[bench]\nbackend = { name = "fmu", fmu = "/no/such.fmu" }\n[[steps]]\ndo = "enable"\n')
    junit = tmp_path / "j.xml"
    rc = main(["run", str(broken), str(ok), "--junit", str(junit), "--out", str(tmp_path / "o")])
    assert rc == 2
    assert "scenario 'nofmu'" in capsys.readouterr().err
    suites = {s.get("name"): s for s in ET.parse(junit).getroot().iter("testsuite")}
    assert suites["nofmu"].get("failures") == "1" and suites["ok"].get("failures") == "0"
    msg = suites["nofmu"].find("testcase").find("failure").get("message")
    assert "no FMU file" in msg


def test_trace_on_a_backend_without_can_is_refused(tmp_path, capsys):
    f = tmp_path / "ok.scenario.toml"
    f.write_text('[[steps]]\ndo = "enable"\n')
    assert main(["run", str(f), "--trace", str(tmp_path / "t.asc"), "--out", str(tmp_path / "o")]) == 2
    assert "needs a CAN backend" in capsys.readouterr().err
