"""Running a checked :class:`~hil.scenario.schema.Scenario` on its bench: the steps (objects of
:mod:`hil.steps`) in loop runs split at the ``compare`` steps, each step evaluated the tick it
ends (:mod:`hil.scenario.expect`), the results and the recording written at the end."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from hil.bench import Bench
from hil.bench_config import BenchConfig, override
from hil.scenario.expect import ScenarioResult, StepResult, compare, evaluate, fault_in_bounds, run_checks
from hil.scenario.junit import write_summary
from hil.scenario.schema import Scenario, ScenarioError, ScenarioStep, build_step, load_scenario, validate_step
from hil.steps import ACTIONS, Inject, Step
from hil.excite_step import Excite
from hil.stream_step import Stream

__all__ = ["ScenarioRunner", "run_file"]


class ScenarioRunner:
    """Runs a :class:`Scenario` on its bench, evaluates expectations, writes the results."""

    def __init__(self, scenario: Scenario, *, out_dir: Path | None = None,
                 log: Callable[[str], None] | None = print, backend: str | None = None,
                 bench_config: BenchConfig | None = None, ring_s: float = 2.0) -> None:
        self.sc = scenario
        self.ring_s = ring_s
        self.cfg = override(bench_config or scenario.bench, backend=backend)
        self.out_dir = out_dir
        self.log = log or (lambda s: None)
        self.results: list[StepResult] = []
        self._by_label: dict[str, StepResult] = {}
        self.bench: Bench | None = None
        self.loop: dict[str, Any] = {}

    def _preflight(self) -> None:
        """Impossible steps refused before the bench starts (no hub, no cabinet, no drives
        touched): absolute goals must be reachable, faults producible by this backend, and each
        step's own :meth:`~hil.steps.Step.preflight` against this robot and period, given the
        setpoint it starts at where the steps before fix it."""
        from hil.backends import UnknownBackend, backend_class

        try:
            robot = self.cfg.load_robot()
            backend = backend_class(self.cfg.backend)
        except UnknownBackend as exc:
            raise ScenarioError(f"{self.sc.path}: {exc}") from None
        q = backend.start_pose_rad(self.cfg.backend_options, robot)
        for i, sp in enumerate(self.sc.steps):
            where = f"{self.sc.path}: key 'steps[{i}]"
            step = build_step(sp, i, self.sc.path).step
            bad = step.preflight(robot, self.cfg.period_s, q)
            if bad is not None:
                raise ScenarioError(f"{where}.{bad[0]}': {bad[1]}")
            q = step.setpoint_after(robot, q)
            if sp["do"] == "inject":
                from hil.faults import FaultError, make_fault

                try:
                    make_fault(sp["fault"], dict(sp.get("params", {})), backend)
                except FaultError as exc:
                    raise ScenarioError(f"{where}': {exc}") from None

    def run(self) -> ScenarioResult:
        t0 = time.perf_counter()
        self.log(f"scenario '{self.sc.name}' on backend '{self.cfg.backend}' ({self.sc.path})")
        self._preflight()
        streams = any(issubclass(ACTIONS[sp["do"]], Stream) for sp in self.sc.steps)  # record its signals
        excites = any(issubclass(ACTIONS[sp["do"]], Excite) for sp in self.sc.steps)  # jointN.excitation_rad
        with Bench(self.cfg, ring_s=self.ring_s, stream=streams, excite=excites) as bench:
            self.bench = bench
            if self.out_dir is not None:  # streamed there from the first tick (crash safe)
                bench.record_to(self.out_dir, "recording", metadata={"scenario": self.sc.name},
                                captures=self.sc.captures)
            else:
                for c in self.sc.captures:
                    bench.capture(c)
            pending = [build_step(sp, i, self.sc.path) for i, sp in enumerate(self.sc.steps)]
            # faults at power-on (corrupted RS232 bytes) are armed before the absolute read
            while pending and isinstance(pending[0].step, Inject) and pending[0].step.fault == "serial_checksum":
                st = pending.pop(0)
                bench.inject(st.step.fault, **dict(st.step.params))
                self.results.append(StepResult(st.index, "inject", st.label))
                self.log(f"  [{st.index}] {st.label}: armed before power-on")
            try:
                bench.power_on()
            except Exception as exc:  # the backend's power-on failure fails the scenario, clearly
                first = pending.pop(0) if pending else None
                if first is not None:
                    self.results.append(StepResult(first.index, first.action, first.label,
                                                   error=f"power on failed: {exc}"))
                for st in pending:
                    self._record_skip(st, "power on failed")
                self.log(f"  power on failed: {exc}")
                pending = []
            self._run_steps(bench, pending)
            self.loop = bench.loop_summary()
            files: list[Path] = []
            if self.out_dir is not None:
                files = bench.write_recording(self.out_dir, "recording")
            dropped, first_drop = bench.recorder.dropped, bench.recorder.first_drop_tick
        checks = run_checks(self.sc.expect, self.loop, dropped, first_drop)
        res = ScenarioResult(self.sc.name, self.sc.path, sorted(self.results, key=lambda r: r.index),
                             checks, self.loop, time.perf_counter() - t0, files)
        verdict = "PASSED" if res.ok else "FAILED"
        self.log(f"scenario '{self.sc.name}': {verdict} ({sum(s.ok for s in res.steps)}/{len(res.steps)} steps, "
                 f"{res.wall_s:.1f} s)")
        return res

    def execute(self, bench: Bench, specs: Sequence[Mapping[str, Any]]) -> list[StepResult]:
        """Validate and run steps on an open, powered-on bench (the pytest fixture's path);
        returns their results (a compare step included)."""
        self.bench = bench
        first = len(self.results)
        labels = {r.label: r.index for r in self.results}  # a label names one step of the runner's
        steps = []
        for spec in specs:
            idx = len(self.results) + len(steps)
            validate_step(dict(spec), idx, "<hil_bench>", labels)
            steps.append(build_step(dict(spec), idx, "<hil_bench>"))
        self._run_steps(bench, steps)
        return self.results[first:]

    def _run_steps(self, bench: Bench, pending: list[ScenarioStep]) -> None:
        while pending:
            if not pending[0].step.in_loop:  # a compare: between loop runs, from the recording
                st = pending.pop(0)
                r = compare(bench, st, self._by_label)
                self.results.append(r)
                self._log_result(st, r)
                continue
            pending = self._run_segment(bench, pending)

    def _record_skip(self, st: ScenarioStep, why: str) -> None:
        self.results.append(StepResult(st.index, st.action, st.label, skipped=True, error=f"skipped: {why}"))

    def _log_result(self, st: ScenarioStep, r: StepResult) -> None:
        self.log(f"  [{st.index}] {st.label}: {'PASS' if r.ok else 'FAIL'}"
                 + ("" if r.ok else "\n      " + r.failure_text().replace("\n", "\n      ")))

    def _run_segment(self, bench: Bench, pending: list[ScenarioStep]) -> list[ScenarioStep]:
        """Run steps in one loop run until a compare step, the end or a stop; returns the rest.

        Each step is evaluated (and printed) the tick it finishes — in real time after the run,
        so that the analysis does not stall the paced loop. A run that stops inside a
        step (a fault, a refusal, a timeout) fails that step unless it expected the fault; the
        scenario goes on after an expected fault and skips the rest otherwise.
        """
        seg: list[ScenarioStep] = []
        for st in pending:
            if not st.step.in_loop:
                break
            seg.append(st)
        rest = pending[len(seg):]
        of_step = {id(st.step): st for st in seg}
        started: list[ScenarioStep] = []
        t_start: dict[int, float] = {}
        first_tick: dict[int, int] = {}

        def finish(st: ScenarioStep, first: int, last: int, error: str | None) -> StepResult:
            r = StepResult(st.index, st.action, st.label, first, last, error=error,
                           seconds=time.perf_counter() - t_start[st.index])
            evaluate(bench, st, r)
            self.results.append(r)
            self._by_label[st.label] = r
            self._log_result(st, r)
            return r

        def on_step(step: Step, what: str) -> None:
            st = of_step[id(step)]
            if what == "start":
                first_tick[st.index] = bench.tick
                t_start[st.index] = time.perf_counter()
                started.append(st)
                self.log(f"  [{st.index}] {st.label} ({st.action}) ...")
            else:
                _, first, last = bench.step_ticks[-1]
                if realtime:  # keep the analysis out of the paced loop: evaluate after the run
                    deferred.append((st, first, last))
                    self.log(f"  [{st.index}] {st.label}: done, ticks {first}..{last}")
                else:
                    finish(st, first, last, None)

        realtime = bench.config.realtime
        deferred: list[tuple[ScenarioStep, int, int]] = []
        result = bench.run([st.step for st in seg], on_step=on_step)
        for st, first, last in deferred:
            finish(st, first, last, None)
        if result.ok:
            return rest
        st = started[-1] if started else seg[0]
        t_start.setdefault(st.index, time.perf_counter())
        first = first_tick.get(st.index, bench.tick)
        expected = "fault_within_ticks" in st.expect and fault_in_bounds(bench, st, first)
        r = finish(st, first, bench.tick - 1, None if expected else result.message)
        later = seg[seg.index(st) + 1:] + rest
        if r.ok and expected:
            return later  # an expected fault: the scenario goes on
        for other in later:
            self._record_skip(other, f"the run stopped in step {st.index}")
        return []


def run_file(path: str | Path, *, out_dir: Path | None = None, backend: str | None = None,
             log: Callable[[str], None] | None = print) -> ScenarioResult:
    """Load, run and (with ``out_dir``) write the summary of a scenario file."""

    sc = load_scenario(path)
    res = ScenarioRunner(sc, out_dir=out_dir, backend=backend, log=log).run()
    if out_dir is not None:
        res.files.append(write_summary(res, Path(out_dir) / "summary.md"))
    return res
