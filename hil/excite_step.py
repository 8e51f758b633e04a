"""The ``excite`` step: an excitation signal on one joint's setpoint (issue 21).

Scenario keys::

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

The signal's keys are the fields of :class:`controller.excitation.ExcitationSpec` (its schema:
types, ranges); the step's own keys (``file``, ``settle_s``, ``label``, ``timeout_s``) are this
class's. Before anything moves: a scenario's preflight (:meth:`Excite.preflight`: this bench's
robot limits, Nyquist of its period, the position limits where the pose at the step is known),
then :meth:`Excite.start` again at the pose it starts at. The excitation is recorded as
``jointN.excitation_rad``; its start and end are events ``excite start: joint N <signal> ...`` /
``excite end: joint N`` (:mod:`hil.events`).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from controller.checks import checked_dataclass
from controller.excitation import ExcitationError, ExcitationSource, ExcitationSpec, check_excitation
from controller.modes import Source
from hil.steps import Step, StepError, check_settle, Settling

START = "excite start"
END = "excite end"
#: the keys of a scenario's excite table that describe the signal: ExcitationSpec's fields (a
#: table's offsets come from its ``file``)
SIGNAL_KEYS = tuple(f.name for f in fields(ExcitationSpec) if not f.name.startswith("table_"))


def read_table(path: Path) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``(t_s, offset_rad)`` from a CSV with columns ``t_s`` and ``offset_deg`` (times from the
    first row's; they must increase)."""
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
    return tuple(t - t[0]), tuple(np.radians(y))


@dataclass
class Excite(Step, Settling):
    """Excite joint ``spec.joint`` about the pose the setpoint holds; done ``settle_s`` (s) after
    the excitation ended. Python: ``Excite(ExcitationSpec(joint=2, ...))``; a file's table:
    ``file`` (read by :meth:`from_table`, relative to the scenario's folder)."""

    spec: ExcitationSpec | None = None
    file: str | None = None
    settle_s: float = 0.0

    action = "excite"
    table_keys = (*SIGNAL_KEYS, "file", "settle_s", "timeout_s")
    required = ("joint",)
    keeps_setpoint = True  # it ends where it started
    start_tick: ClassVar[int | None] = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.spec, ExcitationSpec):
            raise StepError(f"joint: an excite step needs its ExcitationSpec, got {self.spec!r}")
        check_settle(self)

    @classmethod
    def from_table(cls, table: Mapping[str, Any], where: str, source: str,
                   error: type[Exception] = StepError) -> "Excite":
        """The step of a scenario table: the signal's keys through :class:`ExcitationSpec`, a
        table signal's ``file`` read (relative to ``source``'s folder), the rest through this
        class (unknown keys named)."""
        if not isinstance(table, Mapping) or "spec" in table:
            return super().from_table(table, where, source, error)  # refused: not a table / unknown key
        for k in cls.required:
            if k not in table:
                raise error(f"{source}: key '{where}.{k}': required for {cls.action} (1..6)")
        signal = {k: v for k, v in table.items() if k in SIGNAL_KEYS}
        own = {k: v for k, v in table.items() if k not in SIGNAL_KEYS}
        if signal.get("signal") == "table":
            f = own.get("file")
            if not isinstance(f, str):
                raise error(f"{source}: key '{where}.file': a CSV file is required for signal = 'table'")
            p = Path(f)
            if not p.is_absolute() and source and not source.startswith("<"):
                p = Path(source).parent / p
            try:
                signal["table_t_s"], signal["table_rad"] = read_table(p)
            except ExcitationError as exc:
                key, _, why = str(exc).partition(": ")
                raise error(f"{source}: key '{where}.{key}': {why}") from None
        spec = checked_dataclass(ExcitationSpec, signal, where, source, error)
        return checked_dataclass(cls, {**own, "spec": spec}, where, source, error, keys=(*cls.keys(), "spec"))

    def preflight(self, robot: Any, period_s: float, q_from: np.ndarray | None) -> tuple[str, str] | None:
        """The robot's limits, Nyquist of ``period_s`` and, with the pose ``q_from`` (rad) it
        starts at, the position limits: ``(key, reason)`` of the first violated, or None."""
        try:
            check_excitation(self.spec, robot, period_s, q_from)
        except ExcitationError as exc:
            key, _, why = str(exc).partition(": ")
            return key, why
        return None

    def start(self, bench: Any) -> None:
        ctl = bench.controller
        ctl._require_enabled("excite")
        sp, dt = self.spec, bench.period_s
        u = check_excitation(sp, bench.robot, dt, ctl.q_set)  # at the pose it starts at: before anything moves
        self.timeout_s = max(self.timeout_s, u.size * dt + self.settle_s + 2.0)
        self._begin_settle()
        self._ended = False
        what = sp.signal if sp.signal in ("step", "table") else f"{sp.signal} {sp.f0_hz:g}-{sp.f1_hz:g} Hz"
        self.start_tick = bench.tick  # the row of its first sample
        bench.events.put(bench.tick, f"{START}: joint {sp.joint} {what} amplitude {sp.amplitude_deg:g} deg")
        ctl.modes.command(Source.EXCITE, lambda q: ExcitationSource(q, sp.index, u, dt), self.label)

    def poll(self, bench: Any) -> bool:
        if not self._ended and bench.controller.idle:
            bench.events.put(bench.tick, f"{END}: joint {self.spec.joint}")
            self._ended = True
        return self._settled(bench)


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


__all__ = ["END", "SIGNAL_KEYS", "START", "Excite", "excite_windows", "read_table"]
