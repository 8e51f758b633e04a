"""The ``excite`` step: an excitation signal on one joint's setpoint (issue 21).

Scenario keys (:data:`EXCITE_KEYS`)::

    [[steps]]
    do = "excite"
    joint = 2              # 1..6
    signal = "chirp"       # "chirp" | "multisine" | "step" | "prbs" | "table"
    amplitude_deg = 0.3
    f0_hz = 3.0
    f1_hz = 45.0
    duration_s = 6.0
    # sweep = "log", ramp_s = 0.5, period_s (multisine), seed (prbs),
    # file = "offsets.csv" (table: columns t_s and offset_deg), settle_s

The signals are :mod:`controller.excitation`'s. The step checks everything before the
excitation starts (:func:`controller.excitation.check_excitation`, the pose it starts at
included); the scenario loader checks what is known before the bench starts (keys, ranges,
Nyquist, speed and acceleration, and the position limits where the pose is known from the
steps before). The excitation is recorded as ``jointN.excitation_rad``; its start and end are
events ``excite start: joint N <signal> ...`` / ``excite end: joint N`` in the recording.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from controller.excitation import ExcitationError, ExcitationSource, ExcitationSpec, check_excitation
from controller.modes import Source
from hil.bench import Step

#: the ``excite`` step's keys and their types (the scenario's action table entry)
EXCITE_KEYS: dict[str, type | tuple] = {
    "joint": int, "signal": str, "amplitude_deg": float, "f0_hz": float, "f1_hz": float,
    "duration_s": float, "sweep": str, "ramp_s": float, "period_s": float, "seed": int, "file": str,
    "settle_s": float, "timeout_s": float,
}
START = "excite start"
END = "excite end"


def read_table(path: Path, dt: float) -> tuple[float, ...]:
    """Offsets (rad) at period ``dt`` from a CSV with columns ``t_s`` and ``offset_deg``
    (linear interpolation; the file's times must increase)."""
    try:
        with open(path, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise ExcitationError(f"file: cannot read {path}: {exc.strerror}") from None
    try:
        t = np.array([float(r["t_s"]) for r in rows])
        y = np.array([float(r["offset_deg"]) for r in rows])
    except (KeyError, TypeError, ValueError):
        raise ExcitationError(f"file: {path} needs numeric columns 't_s' and 'offset_deg'") from None
    if t.size < 2 or not np.all(np.diff(t) > 0) or not np.isfinite(y).all():
        raise ExcitationError(f"file: {path}: 't_s' must increase over at least 2 rows, values finite")
    grid = np.arange(t[0], t[-1] + 0.5 * dt, dt)
    return tuple(np.radians(np.interp(grid, t, y)))


def spec_from_table(st: Mapping[str, Any], dt: float, base_dir: Path | None = None) -> ExcitationSpec:
    """The :class:`ExcitationSpec` of an ``excite`` step table (the file of a table read here)."""
    if "joint" not in st:
        raise ExcitationError("joint: required for excite (1..6)")
    keys = {k: st[k] for k in ("joint", "signal", "amplitude_deg", "f0_hz", "f1_hz", "duration_s",
                               "sweep", "ramp_s", "period_s", "seed") if k in st}
    if st.get("signal") == "table":
        if "file" not in st:
            raise ExcitationError("file: required for signal = 'table'")
        p = Path(st["file"])
        keys["table_rad"] = read_table(p if p.is_absolute() or base_dir is None else base_dir / p, dt)
    return ExcitationSpec(**keys)


def start_pose(config: Any, robot: Any) -> np.ndarray | None:
    """The pose (rad) a bench of ``config`` starts at, where it is known before it runs: the
    ``fmu`` backend's ``q0_deg`` or the robot's home; None for other backends (real drives)."""
    if config.backend != "fmu":
        return None
    q0 = dict(config.backend_options).get("q0_deg")
    return robot.home.copy() if q0 is None else np.radians(q0)


def _pose_before(steps: Sequence[Mapping[str, Any]], q0: np.ndarray | None, home: np.ndarray) -> np.ndarray | None:
    """The joint setpoint after ``steps`` where it is known without running (None otherwise)."""
    q: np.ndarray | None = None if q0 is None else q0.copy()
    for st in steps:
        act = st.get("do")
        if act == "home":
            q = home.copy()
        elif act == "move_joint":
            if "to_deg" in st:
                q = np.radians(st["to_deg"])
            elif q is not None:
                q = q + np.radians(st["by_deg"])
        elif act in ("move_linear", "jog", "inject", "reset_fault"):
            q = None
    return q


def check_excite_table(st: Mapping[str, Any], where: str, src: str, robot=None, dt: float = 1e-3,
                       before: Sequence[Mapping[str, Any]] = (), q0: np.ndarray | None = None) -> None:
    """Refuse an impossible ``excite`` step table before the bench starts (one line: the file
    and ``where.key``): its keys and ranges; with ``robot`` its limits at period ``dt`` (s) and
    Nyquist; the position limits too when the pose is known from the steps ``before``."""
    from hil.scenario import ScenarioError

    base = Path(src).parent if src and not src.startswith("<") else None
    try:
        spec = spec_from_table(st, dt, base)
        if robot is not None:
            check_excitation(spec, robot, dt, _pose_before(before, q0, robot.home))
    except ExcitationError as exc:
        key, _, why = str(exc).partition(": ")
        raise ScenarioError(f"{src}: key '{where}.{key}': {why}") from None


@dataclass
class Excite(Step):
    """Excite joint ``spec.joint`` about the pose the setpoint holds; done ``settle_s`` after the
    excitation ended. Python: ``Bench.run([Excite(ExcitationSpec(joint=2, ...))])``."""

    spec: ExcitationSpec = field(default_factory=lambda: ExcitationSpec(joint=1))
    settle_s: float = 0.0
    label: str = "excite"
    timeout_s: float = 60.0
    keeps_setpoint = True  # it ends where it started

    def start(self, bench) -> None:
        ctl = bench.controller
        ctl._require_enabled("excite")
        sp = self.spec
        u = check_excitation(sp, bench.robot, bench.period_s, ctl.q_set)  # before anything moves
        self.timeout_s = max(self.timeout_s, u.size * bench.period_s + self.settle_s + 2.0)
        self._settle = int(round(self.settle_s / bench.period_s))
        self._end: int | None = None
        what = sp.signal if sp.signal in ("step", "table") else f"{sp.signal} {sp.f0_hz:g}-{sp.f1_hz:g} Hz"
        self.start_tick = bench.tick  # the row of its first sample
        bench.recorder.mark(bench.tick, f"{START}: joint {sp.joint} {what} amplitude {sp.amplitude_deg:g} deg")
        dt = bench.period_s
        ctl.modes.command(Source.EXCITE, lambda q: ExcitationSource(q, sp.index, u, dt), self.label)

    def poll(self, bench) -> bool:
        ctl = bench.controller
        if self._end is None:
            if not ctl.idle:
                return False
            bench.recorder.mark(bench.tick, f"{END}: joint {self.spec.joint}")
            self._end = bench.tick + self._settle
        return bench.tick >= self._end


def excite_step(st: Mapping[str, Any], label: str, dt: float, base_dir: Path | None = None) -> Excite:
    """The :class:`Excite` step of a scenario's ``excite`` table (checked by the loader)."""
    try:
        spec = spec_from_table(st, dt, base_dir)
    except ExcitationError as exc:
        raise ValueError(str(exc)) from None
    return Excite(spec=spec, settle_s=float(st.get("settle_s", 0.0)), label=label,
                  timeout_s=float(st.get("timeout_s", 60.0)))


def excite_windows(events: Sequence[Any]) -> list[tuple[int, int, int]]:
    """``(joint, first row, end row)`` of every excitation in a recording's events."""
    out, open_ = [], {}
    for e in events:
        if e.label.startswith(START + ":"):
            j = int(e.label.split("joint", 1)[1].split()[0])
            open_[j] = e.row
        elif e.label.startswith(END + ":"):
            j = int(e.label.split("joint", 1)[1].split()[0])
            if j in open_:
                out.append((j, open_.pop(j), e.row))
    return out


__all__ = ["EXCITE_KEYS", "Excite", "excite_step", "check_excite_table", "excite_windows", "read_table",
           "spec_from_table", "start_pose"]
