"""Triggered captures: windows of the recorded stream around a trigger, each its own MF4.

A capture is armed; its start trigger fires at tick T (a level crossed, an edge, or an event
whose label matches a glob); it records from ``T - pre`` to ``S + post``, where S is the tick
the stop trigger fires (at or after T) or T when there is no stop trigger; the trigger is an EV
block of type "trigger" at T. Then it re-arms (a level trigger only once its condition has been
false again) until ``max_count`` captures are written. Pre/post times are whole ticks
(``round(pre_s / period_s)``). Captures run in the writer thread on the drained chunks, never in
the loop; the pre-trigger history is the last ``pre`` ticks kept from earlier chunks.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from hil.recording.mf4 import EV_TRIGGER, ChannelGroup, Mf4Stream
from controller.config_file import did_you_mean
from hil.signals import Registry, Selection, SignalError

__all__ = ["Trigger", "CaptureSpec", "Capture", "KINDS"]

KINDS = ("above", "below", "rising", "falling", "event")


@dataclass(frozen=True)
class Trigger:
    """A condition. ``above``/``below``: ``signal`` > / < ``level``; ``rising``/``falling``:
    the previous value <= (>=) ``level`` and this one > (<) it; ``event``: an event whose label
    matches the glob ``event``."""

    kind: str
    signal: str = ""
    level: float = 0.0
    event: str = "*"

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise SignalError(f"trigger kind {self.kind!r} is not one of {KINDS}")
        if self.kind != "event" and not self.signal:
            raise SignalError(f"a {self.kind!r} trigger needs a signal")


@dataclass(frozen=True)
class CaptureSpec:
    """One capture: name (file ``<recording stem>.<name>.<k>.mf4``), start/stop triggers,
    pre/post time (s), signals (names/globs, of the recording's selection), decimation (every
    N-th tick counted from the trigger), how many captures at most."""

    name: str
    start: Trigger
    stop: Trigger | None = None
    pre_s: float = 0.0
    post_s: float = 0.0
    signals: tuple[str, ...] = ("*",)
    decimation: int = 1
    max_count: int = 1

    def __post_init__(self) -> None:
        if not (self.pre_s >= 0 and self.post_s >= 0):
            raise SignalError(f"capture {self.name}: pre_s and post_s must be >= 0")
        if self.decimation < 1 or self.max_count < 1:
            raise SignalError(f"capture {self.name}: decimation and max_count must be >= 1")


class _Cond:
    """Vectorised evaluation of a trigger over a chunk, with the previous value carried."""

    def __init__(self, trig: Trigger, names: Sequence[str]) -> None:
        self.t = trig
        if trig.kind == "event":
            self.col = -1
        elif trig.signal in names:
            self.col = list(names).index(trig.signal)
        else:
            raise SignalError(f"trigger signal {trig.signal!r} is not recorded"
                              f"{did_you_mean(trig.signal, names)}")
        self.prev = np.nan
        self.pending: set[int] = set()   # event ticks whose row has not come yet

    def fired(self, ticks: np.ndarray, rows: np.ndarray, marks: Sequence[tuple[int, str]]) -> np.ndarray:
        """Bool per row: the trigger condition (level) or its edge at that row."""
        k = self.t.kind
        if k == "event":
            self.pending |= {t for t, label in marks if fnmatch.fnmatchcase(label, self.t.event)}
            if not self.pending or ticks.shape[0] == 0:
                return np.zeros(ticks.shape[0], dtype=bool)
            want = np.fromiter(self.pending, dtype=np.int64)
            self.pending = {int(t) for t in want if t > ticks[-1]}
            return np.isin(ticks, want)
        v = rows[:, self.col]
        if k == "above":
            return v > self.t.level
        if k == "below":
            return v < self.t.level
        prev = np.concatenate(([self.prev], v[:-1]))
        if k == "rising":
            return (prev <= self.t.level) & (v > self.t.level)
        return (prev >= self.t.level) & (v < self.t.level)

    def carry(self, rows: np.ndarray) -> None:
        if self.col >= 0 and rows.shape[0]:
            self.prev = rows[-1, self.col]


class Capture:
    """The running state of one :class:`CaptureSpec` (fed by the stream recorder)."""

    def __init__(self, spec: CaptureSpec, selection: Selection, period_s: float,
                 out_dir: Path, stem: str) -> None:
        self.spec = spec
        names = list(selection.names)
        sub = Registry(selection.signals).select(spec.signals)
        self._cols = np.asarray([names.index(n) for n in sub.names], dtype=np.intp)
        self._signals = sub.signals
        self._start = _Cond(spec.start, names)
        self._stop = _Cond(spec.stop, names) if spec.stop else None
        self.period_s = period_s
        self._pre = int(round(spec.pre_s / period_s))
        self._post = int(round(spec.post_s / period_s))
        self.out_dir, self.stem = Path(out_dir), stem
        self._hist_t = np.zeros(0, dtype=np.int64)
        self._hist_v = np.zeros((0, len(names)))
        self._level_was_true = False   # level triggers re-arm only after a false
        self._file: Mf4Stream | None = None
        self._trig = 0
        self._end: int | None = None  # last tick of the running capture, once known
        self.files: list[Path] = []

    def feed(self, ticks: np.ndarray, rows: np.ndarray, marks: Sequence[tuple[int, str]]) -> None:
        start = self._start.fired(ticks, rows, marks)
        stop = self._stop.fired(ticks, rows, marks) if self._stop else None
        self._start.carry(rows)
        if self._stop:
            self._stop.carry(rows)
        level = self.spec.start.kind in ("above", "below")
        i, n = 0, ticks.shape[0]
        while i < n:
            if self._file is None:
                if len(self.files) >= self.spec.max_count:
                    break
                cand = start[i:]
                if level and self._level_was_true:   # wait for the condition to go false
                    f = np.flatnonzero(~cand)
                    if f.size == 0:
                        break
                    self._level_was_true = False
                    i += int(f[0])
                    continue
                hits = np.flatnonzero(cand)
                if hits.size == 0:
                    break
                i += int(hits[0])
                self._open(int(ticks[i]), ticks[:i], rows[:i])
                self._level_was_true = level
            if self._end is None:
                if stop is None:
                    self._end = self._trig + self._post
                else:
                    s = np.flatnonzero(stop[i:])
                    if s.size:
                        self._end = int(ticks[i + int(s[0])]) + self._post
            j = n if self._end is None else i + int(np.searchsorted(ticks[i:], self._end, "right"))
            self._write(ticks[i:j], rows[i:j])
            i = j
            if self._end is not None and (i < n or ticks[n - 1] >= self._end):
                self._finish()
        if level and self._file is None and n and not start[-1]:
            self._level_was_true = False
        self._keep_history(ticks, rows)

    def _open(self, trig: int, before_t: np.ndarray, before_v: np.ndarray) -> None:
        k = len(self.files) + 1
        path = self.out_dir / f"{self.stem}.{k}.mf4"
        self._file = Mf4Stream(path, [ChannelGroup(self.spec.name, self._signals)],
                               comment=f"capture {self.spec.name} #{k}",
                               metadata={"trigger_tick": trig, "pre_s": self.spec.pre_s,
                                         "post_s": self.spec.post_s})
        self.files.append(path)
        self._trig, self._end = trig, None
        self._file.event(trig * self.period_s, f"trigger: {self.spec.name}", kind=EV_TRIGGER,
                         base=trig, factor=self.period_s)
        ht = np.concatenate((self._hist_t, before_t))
        hv = np.concatenate((self._hist_v, before_v))
        keep = ht >= trig - self._pre
        self._write(ht[keep], hv[keep])

    def _write(self, t: np.ndarray, v: np.ndarray) -> None:
        if self._file is None or t.size == 0:
            return
        d = self.spec.decimation
        keep = (t - self._trig) % d == 0 if d > 1 else slice(None)
        self._file.append(0, t[keep] * self.period_s, v[keep][:, self._cols])

    def _finish(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
            self._end = None

    def _keep_history(self, ticks: np.ndarray, rows: np.ndarray) -> None:
        if self._pre == 0:
            return
        ht = np.concatenate((self._hist_t, ticks))[-self._pre:]
        hv = np.concatenate((self._hist_v, rows))[-self._pre:]
        self._hist_t, self._hist_v = ht.copy(), hv.copy()

    def close(self) -> None:
        """End a running capture where the recording ends."""
        self._finish()
