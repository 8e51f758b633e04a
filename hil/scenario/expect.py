"""A scenario's expectations, evaluated from the recording: per step (``expect`` table), the
``compare`` of two moves and the scenario-wide loop-health and data-loss checks.

* ``tracking_error_max_rad`` — max over the step of ``|q_set − q|`` (any joint);
* ``final_position_tol_m`` / ``final_rotation_tol_rad`` — the measured pose at the end of the
  step against the step's goal;
* ``vibration`` — ``{METRIC_max = bound}`` for any Table 2 metric or ``band_10_30_max``;
* ``fault_within_ticks`` (+ ``fault_contains``), ``no_fault``, ``drive_states``,
  ``signal_max_abs`` — see :mod:`hil.scenario`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from controller.kinematics import fk
from controller.task import State
from hil.scenario.schema import METRICS, ScenarioStep

__all__ = ["Check", "ScenarioResult", "StepResult", "compare", "evaluate", "fault_in_bounds", "run_checks", "vibration"]


@dataclass
class Check:
    """One evaluated expectation: what, the bound, the value and where."""

    name: str
    ok: bool
    message: str


@dataclass
class StepResult:
    index: int
    action: str
    label: str
    first_tick: int = -1
    last_tick: int = -1
    checks: list[Check] = field(default_factory=list)
    error: str | None = None
    skipped: bool = False
    seconds: float = 0.0
    metrics: dict[str, float] | None = None
    direction: list[float] | None = None  # projection of the vibration signal (tool frame)

    @property
    def ok(self) -> bool:
        return not self.skipped and self.error is None and all(c.ok for c in self.checks)

    def failure_text(self) -> str:
        lines = [self.error] if self.error else []
        lines += [c.message for c in self.checks if not c.ok]
        return "\n".join(lines)


@dataclass
class ScenarioResult:
    """The outcome of a scenario: per step, the scenario-wide checks, the loop report."""

    name: str
    path: str
    steps: list[StepResult]
    run_checks: list[Check]
    loop: dict[str, Any]
    wall_s: float
    files: list[Path] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return all(s.ok for s in self.steps) and all(c.ok for c in self.run_checks)


def fault_in_bounds(bench: Any, st: ScenarioStep, first_tick: int) -> bool:
    """The controller's fault came within the step's ``fault_within_ticks`` of its start."""
    ctl = bench.controller
    n = st.expect["fault_within_ticks"]
    return ctl.fault_tick is not None and first_tick <= ctl.fault_tick <= first_tick + n


def _cols(bench: Any, quantity: str, a: int, b: int) -> np.ndarray:
    """``joint1..6.<quantity>`` over ticks a..b, read back from the recording."""
    rec = bench.recorder.window(a, b)
    return np.column_stack([rec.column(f"joint{i}.{quantity}") for i in range(1, 7)])


def vibration(bench: Any, a: int, b: int, direction: Sequence[float] | None = None
              ) -> tuple[dict[str, float], list[float]]:
    """Metrics of ticks a..b (the demo's signal: projected on ``direction``, default the
    window's principal axis) and the direction used."""
    from hil.demo import measure_window

    m, _ = measure_window(bench, a, b - a + 1, direction)
    return {k: float(m[k]) for k in METRICS}, m["direction"]


def evaluate(bench: Any, st: ScenarioStep, r: StepResult) -> None:
    """Append the checks of ``st``'s expectations over its ticks to ``r`` (and its metrics)."""
    exp = st.expect
    a, b = r.first_tick, r.last_tick
    ctl = bench.controller
    if b < a:
        return
    if "tracking_error_max_rad" in exp:
        err = np.abs(_cols(bench, "follow_err_rad", a, b))
        k, j = np.unravel_index(int(np.argmax(err)), err.shape)
        bound = exp["tracking_error_max_rad"]
        v = float(err[k, j])
        r.checks.append(Check("tracking_error", v <= bound,
                              f"tracking error joint{j + 1}.follow_err_rad (q_set − q) = {v:.3g} rad "
                              f"> bound {bound:g} rad at tick {a + k}"))
    goal = getattr(st.step, "goal", None)
    if goal is not None and ("final_position_tol_m" in exp or "final_rotation_tol_rad" in exp):
        from controller.kinematics import pose_error

        q_end = _cols(bench, "q_rad", b, b)[0]
        dp, dr = pose_error(fk(bench.robot, q_end), goal)
        if "final_position_tol_m" in exp:
            tol = exp["final_position_tol_m"]
            r.checks.append(Check("final_position", dp <= tol,
                                  f"final position off the goal by {dp:.3g} m > tolerance {tol:g} m at tick {b}"))
        if "final_rotation_tol_rad" in exp:
            tol = exp["final_rotation_tol_rad"]
            r.checks.append(Check("final_rotation", dr <= tol,
                                  f"final orientation off the goal by {dr:.3g} rad > tolerance {tol:g} rad at tick {b}"))
    short = None
    if (st.step.moves or "vibration" in exp) and b > a:
        try:
            r.metrics, r.direction = vibration(bench, a, b)
        except ValueError as exc:  # a window too short for the metrics' frequency band
            short = str(exc)
    if r.metrics is not None:
        for key, bound in exp.get("vibration", {}).items():
            metric = key[:-4]
            v = r.metrics[metric]
            r.checks.append(Check(f"vibration.{metric}", v <= bound,
                                  f"vibration {metric} = {v:.4g} > bound {bound:g} over ticks {a}..{b}"))
    elif exp.get("vibration"):
        r.checks.append(Check("vibration", False, f"vibration bounds over ticks {a}..{b}: "
                                                  f"{short or 'a single tick has no vibration to measure'}"))
    if "fault_within_ticks" in exp:
        n = exp["fault_within_ticks"]
        ok = fault_in_bounds(bench, st, a)
        contains = exp.get("fault_contains")
        if ok and contains:
            ok = contains.lower() in (ctl.fault or "").lower()
        got = (f"fault at tick {ctl.fault_tick} ({ctl.fault})" if ctl.fault_tick is not None else "no fault")
        r.checks.append(Check("fault", ok, f"expected a fault{f' containing {contains!r}' if contains else ''} "
                                            f"within {n} ticks of tick {a}; got {got}"))
    elif exp.get("no_fault", True) and ctl.fault is not None and ctl.fault_tick is not None \
            and a <= ctl.fault_tick <= b and r.error is None:
        r.checks.append(Check("no_fault", False, f"unexpected fault at tick {ctl.fault_tick}: {ctl.fault}"))
    if "signal_max_abs" in exp:
        from hil.signals import Registry

        rec = bench.recorder.window(a, b)
        reg = Registry(tuple(bench.registry[n] for n in rec.signals))
        for pattern, bound in exp["signal_max_abs"].items():
            for n in reg.select(pattern).names:
                seg = np.abs(rec.column(n))
                k = int(np.argmax(seg))
                v = float(seg[k])
                r.checks.append(Check(f"signal_max_abs.{n}", v <= bound,
                                      f"|{n}| = {v:.4g} > bound {bound:g} at tick {a + k}"))
    if "drive_states" in exp:
        want = exp["drive_states"]
        state = ctl.state
        got = {State.ENABLED: "enabled", State.FAULT: "fault"}.get(state, "disabled")
        r.checks.append(Check("drive_states", got == want,
                              f"drive states '{got}' ({state.value}) at tick {b}, expected '{want}'"))


def compare(bench: Any, st: ScenarioStep, by_label: Mapping[str, StepResult]) -> StepResult:
    """The result of a compare step (:class:`hil.steps.Compare`) over two earlier results."""
    c = st.step
    r = StepResult(st.index, "compare", st.label)
    base, cand = by_label.get(c.baseline), by_label.get(c.candidate)
    if base is None or cand is None or base.metrics is None or cand.metrics is None:
        r.error = f"compare: '{c.baseline}' or '{c.candidate}' did not run to the end"
        return r
    m = c.metric
    # the candidate is measured along the baseline's direction (same signal for both)
    cand_metrics, _ = vibration(bench, cand.first_tick, cand.last_tick, base.direction)
    tv, cv = abs(base.metrics[m]), abs(cand_metrics[m])
    red = 100.0 * (tv - cv) / tv if tv else float("nan")
    bound = c.min_reduction_pct
    r.checks.append(Check(f"reduction.{m}", red >= bound,
                          f"{m}: {c.candidate} {cv:.4g} vs {c.baseline} {tv:.4g} is a "
                          f"{red:.1f} % reduction < required {bound:g} %"))
    r.metrics = {"reduction_pct": red}
    return r


def run_checks(expect: Mapping[str, Any], loop: Mapping[str, Any], dropped: int, first_drop: int | None
               ) -> list[Check]:
    """The scenario-wide checks: data loss (``allow_data_loss``), ``max_overruns``, ``max_skipped``."""
    out = []
    allowed = bool(expect.get("allow_data_loss", False))
    out.append(Check("data_loss", dropped == 0 or allowed,
                     f"recording: {dropped} rows lost to a full ring (first at tick {first_drop})"
                     + (" — allowed by allow_data_loss" if allowed and dropped else "")
                     if dropped else "recording: every tick recorded"))
    for key, bound in expect.items():
        if key == "allow_data_loss":
            continue
        field_ = {"max_overruns": "overruns", "max_skipped": "skipped"}[key]
        v = int(loop.get(field_, 0) or 0)
        out.append(Check(key, v <= bound, f"loop {field_} = {v} > bound {bound}"))
    return out
