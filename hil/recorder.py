"""The bench's recording: its signal row streamed to one MF4 file, and that file read back.

:class:`BenchRecorder` wraps :class:`hil.recording.stream.StreamRecorder` for the bench: the
bench fills one row per tick in the column order of its registry (:func:`hil.signals.bench_registry`)
and the recorder copies it into the preallocated ring (the loop's whole recording cost); the
writer drains the ring to the MF4 file in chunks: by default a helper process reading a
shared-memory ring (:mod:`hil.recording.process`, off the loop's interpreter lock), or a thread
of the bench's process (``writer="thread"``). Memory is the ring, whatever the run length. A
full ring drops rows, counted (:attr:`BenchRecorder.dropped`), never a stall. A writer process
that dies sets :attr:`BenchRecorder.error`: the bench stops the run and raises
:class:`RecordingError`; the file stays unfinalised and readable.

There is one way a run is written: this file, streamed while the run goes, finalised by
:meth:`BenchRecorder.finish` (the bench calls it from a ``finally``: at the end, on a fault, an
error, Ctrl-C, SIGTERM or SIGHUP). After SIGKILL or a crash, the file holds everything up to the
last chunk (``chunk_s``, 0.25 s; with the writer process, everything the ring held) and reads
back. CSV and NPZ are exports
(``robot-hil convert REC.mf4 --to csv|npz``).

Read-back (:meth:`BenchRecorder.column`, :func:`load_recording`) goes through the file (read by
asammdf, an independent MDF reader), never through a copy kept in memory. Column names are the
registry's (``joint1.q_rad``).

Bus traffic: on a CAN backend the bench attaches a passive bus monitor
(:meth:`BenchRecorder.attach_can`, :class:`hil.recording.canbus.CanMonitor`); its frames go
into a standard CAN bus-logging channel group of the same file (``CAN_DataFrame.ID``, ...), read
back with :func:`hil.recording.convert.read_can_frames` or asammdf's bus-logging functions.

Determinism: the loop's wall-clock values (``loop.lateness_s``, ``loop.work_s``) are written in
a channel group of their own, so the data channel group of a virtual-time run is bit-identical
run to run.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import weakref
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from hil.plain_data import plain
from hil.recording.canbus import CanMonitor
from hil.recording.captures import CaptureSpec
from hil.recording.process import RecordingError, WriterProcess
from hil.recording.stream import StreamRecorder, StreamReport
from hil.signals import Registry, Selection

__all__ = ["Event", "Recording", "BenchRecorder", "RecordingError", "load_recording",
           "WALL_CLOCK_SIGNALS"]

#: signals whose values come from the wall clock: their own channel group
WALL_CLOCK_SIGNALS = ("loop.lateness_s", "loop.work_s")


@dataclass(frozen=True)
class Event:
    """An event or fault mark: ``row``, the row it precedes. ``tick``: as marked by the bench
    (its row) in memory; read back from a file, the slot of its time (``time / period``),
    which is the row too unless a real-time loop skipped slots before it."""

    tick: int | None
    label: str
    row: int


@dataclass(frozen=True)
class Recording:
    """A recording read back from its MF4 file.

    Attributes:
        path: the file.
        signals, units: of the every-tick data channel group(s), in file order.
        period_s: tick period (s), from the header metadata (None if absent).
        data: ``(rows, n_signals)`` float64 of those channels.
        time_s: the master channel (s) of those rows.
        events: the file's markers (see :class:`Event`).
        metadata: the header's properties (strings, as MDF stores them).
        groups: every channel group as ``{name: samples}`` (the wall-clock ones too).
    """

    path: Path
    signals: tuple[str, ...]
    units: tuple[str, ...]
    period_s: float | None
    data: np.ndarray
    time_s: np.ndarray
    events: tuple[Event, ...] = ()
    metadata: Mapping[str, str] = field(default_factory=dict)
    groups: tuple[dict[str, np.ndarray], ...] = ()

    @property
    def ticks(self) -> int:
        return int(self.data.shape[0])

    @property
    def dropped(self) -> int:
        return int(self.metadata.get("dropped_rows", 0) or 0)

    def column(self, name: str) -> np.ndarray:
        """One signal (registry name) of any channel group."""
        n = name
        if n in self.signals:
            return self.data[:, self.signals.index(n)]
        for g in self.groups:
            if n in g:
                return g[n]
        from controller.config_file import did_you_mean
        from hil.signals import SignalError

        raise SignalError(f"{self.path.name}: no signal {name!r}{did_you_mean(n, self.signals)}")


def load_recording(path: Path | str, rows: tuple[int, int] | None = None) -> Recording:
    """Read an MF4 recording (finalised or not) through asammdf; ``rows`` (first, last): only that
    window of the every-tick groups (:func:`hil.recording.convert.read_groups`), its row 0 being
    ``first``."""
    from asammdf import MDF

    from hil.recording.convert import read_groups

    p = Path(path)
    groups = read_groups(p, rows)
    with MDF(str(p)) as mdf:
        meta = dict(getattr(mdf.header, "_common_properties", {}) or {})
        raw_events = [(str(e.name), float(e.value)) for e in mdf.events]
    try:
        period = float(meta["period_s"])
    except (KeyError, ValueError):
        period = None
    names: list[str] = []
    units: list[str] = []
    cols: list[np.ndarray] = []
    t = np.zeros(0)
    every = [g for g in groups if not set(g[0]) & set(WALL_CLOCK_SIGNALS)]
    if every:
        n0 = max(g[2].size for g in every)
        for gnames, gunits, gt, gcols in every:
            if gt.size != n0:
                continue   # a decimated group: in ``groups`` only
            t = gt
            names += gnames
            units += gunits
            cols += [c.astype(np.float64) for c in gcols]
    data = np.column_stack(cols) if cols else np.zeros((t.size, 0))
    # an event's tick is its slot (time / period); its row the first row at or after it
    events = tuple(Event(int(round(te / period)) if period else None, label,
                         int(np.searchsorted(t, te - 0.5 * (period or 0.0))))
                   for label, te in raw_events)
    allg = tuple({n: c for n, c in zip(g[0], g[3])} for g in groups)
    return Recording(p, tuple(names), tuple(units), period, data, t, events, meta, allg)


def _meta_value(v: Any) -> str | int | float:
    if isinstance(v, (str, int, float)) and not isinstance(v, bool):
        return v
    return json.dumps(plain(v), default=repr, sort_keys=True)


class BenchRecorder:
    """The bench's streaming recording (see the module doc).

    Args:
        registry: the bench's registry (the row's columns).
        period_s: tick period (s).
        selection: what goes into the file (default: every signal of the registry).
        ring_s: ring capacity (s of ticks): how long the writer may fall behind.
        chunk_s: writer period (s).
        lossless: never drop a row: when the ring is half full, :meth:`record` has it written
            (the writer process is told to drain; a full ring waits for it). For virtual
            time, which runs faster than the disk may and has no deadline to keep; a real-time
            run (False) drops and counts instead of waiting.
        writer: ``"process"`` (default): the MF4 writer is a helper process fed through shared
            memory (:mod:`hil.recording.process`), off the loop's interpreter lock;
            ``"thread"``: a thread of this process (:class:`~hil.recording.stream.StreamRecorder`).
        cpus: the writer process's CPUs (default: all but the loop's, where there are several).
    """

    def __init__(self, registry: Registry, *, period_s: float, selection: Selection | None = None,
                 ring_s: float = 2.0, chunk_s: float = 0.25, lossless: bool = False,
                 writer: str = "process", cpus: set[int] | None = None) -> None:
        if writer not in ("process", "thread"):
            raise ValueError(f"writer must be 'process' or 'thread', got {writer!r}")
        self.registry = registry
        self.lossless = bool(lossless)
        self.writer, self.cpus = writer, cpus
        #: why the writer process failed (one line), None while it works: the bench stops
        #: the run and raises :class:`RecordingError` (set from the writer's reply thread)
        self.error: str | None = None
        self._error_raised = False
        self.period_s = float(period_s)
        self.selection = selection if selection is not None else registry.select("*")
        self.ring_s, self.chunk_s = float(ring_s), float(chunk_s)
        self.path: Path | None = None
        self.metadata: dict[str, Any] = {"period_s": self.period_s}
        self.captures: list[CaptureSpec] = []
        self._tmp: str | None = None
        self._stream: StreamRecorder | WriterProcess | None = None
        self.can: CanMonitor | None = None   # the bus monitor (a CAN backend), see attach_can
        self._events: list[Event] = []
        self._rows = 0
        self.report: StreamReport | None = None
        self._cache: tuple[int, Recording] | None = None
        self.record = self._start_and_record   # the loop's call; rebound to the ring's push
        #: the current slot (the file's time index, ``time = slot * period_s``; rows are
        #: recorded with their slot, which skips over the slots a real-time loop skipped)
        self.slot_clock: Callable[[], int] | None = None

    # ------------------------------------------------------------------ set-up (before a run)
    def record_to(self, path: Path | str, *, metadata: Mapping[str, Any] | None = None,
                  select: Sequence[str] | None = None,
                  decimation: Mapping[str, int] | None = None,
                  captures: Sequence[CaptureSpec] = ()) -> Path:
        """Stream into ``path`` (``.mf4``), with header ``metadata``, the signals ``select``
        names (globs; default all), per-group ``decimation`` and triggered ``captures``. Only
        before the first recorded tick."""
        if self._stream is not None:
            raise RuntimeError("the recording has started: record_to() goes before the first run")
        self.path = Path(path)
        self.metadata.update(metadata or {})
        if select is not None or decimation:
            self.selection = self.registry.select(select or ("*",), decimation=decimation)
        self.captures = list(captures)
        return self.path

    def capture(self, spec: CaptureSpec) -> None:
        """Add a triggered capture (before the first recorded tick)."""
        if self._stream is not None:
            raise RuntimeError("the recording has started: add captures before the first run")
        self.captures.append(spec)

    def attach_can(self, monitor: CanMonitor) -> None:
        """Record a started bus monitor's frames into the file's CAN group (before the first
        recorded tick; frames it received before the file opened are kept in its ring). The
        recorder stops it when it finishes."""
        if self._stream is not None or self.report is not None:
            monitor.stop()
            raise RuntimeError("the recording has started: attach the CAN monitor before the first run")
        self.can = monitor

    def start(self) -> None:
        """Open the file and start the writer (the bench does it before its first tick)."""
        if self._stream is not None or self.report is not None:
            return
        if self.path is None:
            self._tmp = tempfile.mkdtemp(prefix="robot-hil-rec-")
            self.path = Path(self._tmp) / "recording.mf4"
            # a private file nobody asked to keep: removed with the recorder
            weakref.finalize(self, shutil.rmtree, self._tmp, True)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        meta = {k: _meta_value(v) for k, v in self.metadata.items()}
        sep = [n for n in WALL_CLOCK_SIGNALS if n in self.selection.names]
        kw = dict(period_s=self.period_s, ring_s=self.ring_s, chunk_s=self.chunk_s,
                  metadata=meta, captures=self.captures, separate=sep, can=self.can)
        if self.writer == "process":
            # real time: the helper drains before the first tick (its start-up would fill
            # the ring); virtual time waits for it only when the ring is full
            self._stream = WriterProcess(self.path, self.selection, cpus=self.cpus,
                                         on_error=self._on_error,
                                         **kw).start(wait=not self.lossless)
        else:
            self._stream = StreamRecorder(self.path, self.selection, **kw).start()
        self.record = self._stream.lossless_record if self.lossless else self._stream.record

    def _on_error(self, why: str) -> None:
        self.error = why

    def failure(self) -> RecordingError:
        """The writer's failure as the error a run raises (marked raised: :meth:`finish` does
        not raise it again)."""
        self._error_raised = True
        return RecordingError(self.error or f"the MF4 writer of {self.path} failed")

    @property
    def writer_pid(self) -> int | None:
        """The writer process's id while it runs (None: a writer thread, or not started)."""
        return getattr(self._stream, "pid", None)

    def _start_and_record(self, tick: int, row: np.ndarray) -> bool:
        if self.report is not None:
            raise RuntimeError(f"the recording {self.path} is finished")
        self.start()
        return self.record(tick, row)

    # ------------------------------------------------------------------ loop side
    def mark(self, tick: int | None, label: str) -> None:
        """An event before row ``tick`` (an EV marker in the file at the time of the current
        slot, :attr:`slot_clock`; captures may trigger on it)."""
        t = 0 if tick is None else int(tick)
        self._events.append(Event(tick, str(label), t))
        if self.report is not None:
            return
        if self._stream is None:
            self.start()
        self._stream.mark(self.slot_clock() if self.slot_clock else t, str(label))

    # ------------------------------------------------------------------ state
    @property
    def events(self) -> tuple[Event, ...]:
        return tuple(self._events)

    @property
    def dropped(self) -> int:
        """Rows lost to a full ring so far."""
        if self.report is not None:
            return self.report.dropped
        return self._stream.ring.dropped if self._stream is not None else 0

    @property
    def first_drop_tick(self) -> int | None:
        if self.report is not None:
            return self.report.first_drop_tick
        return self._stream.ring.first_drop_tick if self._stream is not None else None

    @property
    def ticks(self) -> int:
        """Rows recorded (in the file once synced)."""
        return self.recording().ticks

    @property
    def finished(self) -> bool:
        return self.report is not None

    @property
    def started(self) -> bool:
        """True once the file is open or finished (its signals are fixed from then on)."""
        return self._stream is not None or self.report is not None

    # ------------------------------------------------------------------ read back
    def sync(self) -> None:
        """Write what the ring holds now (between runs; never from the loop)."""
        if self._stream is not None:
            self._stream.sync()

    def recording(self) -> Recording:
        """The file read back (synced first)."""
        if self._stream is None and self.report is None:
            self.start()
        self.sync()
        pushed = self.report.rows if self.report else self._stream.ring.pushed
        key = pushed * 2 + (1 if self.report else 0)
        if self._cache is None or self._cache[0] != key:
            self._cache = (key, load_recording(self.path))
        return self._cache[1]

    def window(self, first: int, last: int) -> Recording:
        """Rows ``first..last`` (included) read back from the file (synced first), not cached:
        what a step's checks read, in memory that does not grow with the run."""
        if self._stream is None and self.report is None:
            self.start()
        self.sync()
        return load_recording(self.path, (first, last))

    @property
    def data(self) -> np.ndarray:
        return self.recording().data

    @property
    def signals(self) -> tuple[str, ...]:
        return self.recording().signals

    def column(self, name: str) -> np.ndarray:
        """One recorded signal, read back from the file."""
        return self.recording().column(name)

    # ------------------------------------------------------------------ end
    def finish(self, dest: Path | str | None = None, *,
               metadata: Mapping[str, Any] | None = None) -> StreamReport:
        """Finalise the file (idempotent) with more header ``metadata``; with ``dest``, the
        file ends up there (moved, with its captures, if it was recorded elsewhere)."""
        if self.report is None:
            self.start()
            extra = {k: _meta_value(v) for k, v in (metadata or {}).items()}
            stream = self._stream
            if self.can is not None:
                self.can.stop()   # its last frames are written by close()
                extra["can_dropped_frames"] = self.can.dropped
            try:
                self.report = stream.close(metadata={**extra, "dropped_rows": stream.ring.dropped})
            except RecordingError:
                self.report = stream.incomplete_report()
                if not self._error_raised:
                    raise self.failure() from None
            finally:
                self._stream = None
                self.record = self._start_and_record
        if dest is not None:
            dest = Path(dest)
            if dest.resolve() != self.path.resolve():
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.move(str(self.path), dest)
                caps = []
                for c in self.report.captures:
                    to = dest.parent / (dest.stem + c.name[len(self.path.stem):])
                    shutil.move(str(c), to)
                    caps.append(to)
                self.path = dest
                self.report = replace(self.report, path=dest, captures=tuple(caps))
                self._cache = None
        return self.report

    def cleanup(self) -> None:
        """Finalise, and remove the private temporary directory if the file is still in it."""
        if self._stream is not None:
            self.finish()
        if self.can is not None:
            self.can.stop()
        if self._tmp is not None and self.path is not None and \
                str(self.path).startswith(self._tmp):
            shutil.rmtree(self._tmp, ignore_errors=True)
        elif self._tmp is not None and os.path.isdir(self._tmp) and not os.listdir(self._tmp):
            os.rmdir(self._tmp)
