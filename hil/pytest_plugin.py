"""pytest plugin of robot-hil (entry point ``pytest11``): the ``hil_bench`` fixture and the
collection of ``*.scenario.toml`` files as test items.

* ``hil_bench``: a powered-on bench (backend from ``--hil-backend``, a ``hil_backend("name")``
  marker or ``--hil-bench FILE``; default the in-process FMU) with the scenario vocabulary in
  Python::

      def test_line(hil_bench):
          hil_bench.enable()
          step = hil_bench.move_linear(by_xyz_m=[0, 0.1, 0], profile="S",
                                       expect={"tracking_error_max_rad": 0.005})
          assert step.metrics["band_10_30_max"] < 5.0
          q = hil_bench.column("joint2.q_rad", step)

  A failing expectation raises :class:`HilExpectationError` naming the signal, the bound and
  the tick. Column names are the signal names of ``robot-hil signals`` (old names like ``q2``
  still work, deprecated). The run is streamed to ``<test name>.mf4`` in the test's
  ``tmp_path`` (or ``--hil-out``) and finalised in a ``finally``, however the test ends.
  ``hil_bench.capture("name", start={"kind": "event", "event": "FAULT*"}, pre_s=0.2,
  post_s=2.0)`` (before the first step) adds a triggered capture, its own MF4 beside it.
  Streamed motion: ``hil_bench.retarget([...], after_s=0.4)`` then
  ``hil_bench.stream(targets=[...])`` (marker ``hil_stream``: record the ``stream.*`` signals).
  ``hil_bench.excite(joint=2, signal="chirp", amplitude_deg=0.3, f0_hz=3, f1_hz=45,
  duration_s=6)`` runs the scenario's ``excite`` step (:mod:`hil.excite_step`; marker
  ``hil_excite``: record the ``jointN.excitation_rad`` signals).
* ``pytest scenarios/`` runs every ``*.scenario.toml`` as one item, with pytest's reporting and
  ``--junitxml``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from controller.errors import RobotHilError


class HilExpectationError(RobotHilError, AssertionError):
    """An expectation of a bench step failed (signal, bound and tick in the message)."""


class HilBench:
    """The fixture's object: step methods that run on the bench and check expectations."""

    def __init__(self, bench: Any, runner: Any) -> None:
        self.bench = bench
        self.runner = runner

    def step(self, do: str, expect: dict[str, Any] | None = None, **keys: Any):
        """Run one step (``do`` as in a scenario file); raise on a failed expectation."""
        spec = {"do": do, **keys}
        if expect:
            spec["expect"] = expect
        (res,) = self.runner.execute(self.bench, [spec])
        if not res.ok:
            raise HilExpectationError(f"step '{res.label}' ({do}) failed:\n{res.failure_text()}")
        return res

    def __getattr__(self, name: str):
        from hil.steps import ACTIONS  # the one list of step actions (compare: its own method)

        if name in ACTIONS and ACTIONS[name].in_loop:
            return lambda expect=None, **keys: self.step(name, expect, **keys)
        raise AttributeError(name)

    def compare(self, baseline, candidate, metric: str = "band_10_30_max", min_reduction_pct: float = 0.0):
        """``100·(baseline − candidate)/baseline`` of a vibration metric, checked against a bound."""
        spec = {"do": "compare", "metric": metric, "baseline": baseline.label, "candidate": candidate.label,
                "min_reduction_pct": float(min_reduction_pct)}
        (res,) = self.runner.execute(self.bench, [spec])
        if not res.ok:
            raise HilExpectationError(res.failure_text())
        return res.metrics["reduction_pct"]

    def capture(self, name: str, start: dict[str, Any], stop: dict[str, Any] | None = None, *,
                pre_s: float = 0.0, post_s: float = 0.0, signals: Any = ("*",),
                decimation: int = 1, max_count: int = 1) -> None:
        """A triggered capture (keys of a scenario's ``[[capture]]`` table); before the first
        step."""
        from hil.scenario import capture_spec

        table = {"name": name, "start": dict(start), "pre_s": float(pre_s), "post_s": float(post_s),
                 "signals": list(signals), "decimation": int(decimation), "max_count": int(max_count)}
        if stop is not None:
            table["stop"] = dict(stop)
        self.bench.capture(capture_spec(table, "capture", "<hil_bench>"))

    def retarget(self, to_deg=None, *, to_xyz_m=None, rpy_deg=None, after_s: float = 0.0, stop: bool = False) -> None:
        """New target of the streamed motion (:meth:`hil.bench.Bench.retarget`):
        6 joint angles (deg) or ``to_xyz_m`` (m, orientation held or ``rpy_deg``) or a quick
        ``stop``, due ``after_s`` from now — e.g. queued before ``hil_bench.stream(...)``, it
        arrives while that step moves."""
        self.bench.retarget(to_deg, to_xyz_m=to_xyz_m, rpy_deg=rpy_deg, after_s=after_s, stop=stop)

    @property
    def controller(self):
        return self.bench.controller

    @property
    def recording(self):
        return self.bench.recorder

    def column(self, name: str, step=None) -> np.ndarray:
        """A recorded signal, whole or over one step's ticks."""
        rec = self.bench.recorder
        return rec.column(name) if step is None else rec.window(step.first_tick, step.last_tick).column(name)


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("robot-hil")
    group.addoption("--hil-backend", default=None, metavar="NAME",
                    help="backend of hil_bench and of *.scenario.toml items (default: fmu / the scenario's)")
    group.addoption("--hil-bench", default=None, metavar="FILE", help="bench TOML file for hil_bench")
    group.addoption("--hil-out", default=None, metavar="DIR", help="write recordings here (default: tmp_path)")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "hil_backend(name): run this test's hil_bench on the named backend")
    config.addinivalue_line("markers", "hil_stream: hil_bench records the streamed motion's stream.* signals")
    config.addinivalue_line("markers", "hil_excite: hil_bench records the excitation's jointN.excitation_rad signals")


@pytest.fixture
def hil_bench(request: pytest.FixtureRequest, tmp_path: Path):
    from hil.bench import Bench
    from hil.bench_config import BenchConfig, load_bench, override
    from hil.scenario import Scenario, ScenarioRunner

    bench_file = request.config.getoption("--hil-bench")
    cfg = load_bench(bench_file) if bench_file else BenchConfig()
    marker = request.node.get_closest_marker("hil_backend")
    backend = marker.args[0] if marker else request.config.getoption("--hil-backend")
    cfg = override(cfg, backend=backend or None)
    out = Path(request.config.getoption("--hil-out") or tmp_path)
    runner = ScenarioRunner(Scenario(request.node.name, "<hil_bench>", cfg, [], {}), log=None)
    stem = request.node.name.replace("/", "_").replace("[", "_").strip("]")
    stream = request.node.get_closest_marker("hil_stream") is not None  # record the stream.* signals
    excite = request.node.get_closest_marker("hil_excite") is not None  # record jointN.excitation_rad
    with Bench(cfg, stream=stream, excite=excite) as bench:
        bench.record_to(out, stem, metadata={"test": request.node.nodeid})
        try:
            bench.power_on()
            yield HilBench(bench, runner)
        finally:
            bench.write_recording(out, stem)


def pytest_collect_file(parent: pytest.Collector, file_path: Path):
    if file_path.name.endswith(".scenario.toml"):
        return ScenarioFile.from_parent(parent, path=file_path)
    return None


class ScenarioFailure(RobotHilError):
    pass


class ScenarioFile(pytest.File):
    def collect(self):
        yield ScenarioItem.from_parent(self, name=self.path.name.removesuffix(".scenario.toml"))


class ScenarioItem(pytest.Item):
    def runtest(self) -> None:
        from hil.scenario import ScenarioError, run_file

        out = self.config.getoption("--hil-out")
        out_dir = Path(out) / self.name if out else None
        lines: list[str] = []
        try:
            res = run_file(self.path, out_dir=out_dir, backend=self.config.getoption("--hil-backend"),
                           log=lines.append)
        except ScenarioError as exc:
            raise ScenarioFailure(str(exc)) from None
        if not res.ok:
            failed = [f"step {s.index} '{s.label}': {s.failure_text()}" for s in res.steps if not s.ok]
            failed += [c.message for c in res.run_checks if not c.ok]
            raise ScenarioFailure("\n".join(failed) + "\n\nlog:\n" + "\n".join(lines))

    def repr_failure(self, excinfo, style=None):
        if isinstance(excinfo.value, ScenarioFailure):
            return f"scenario {self.path}:\n{excinfo.value}"
        return super().repr_failure(excinfo)

    def reportinfo(self):
        return self.path, 0, f"scenario: {self.name}"
