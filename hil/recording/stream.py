"""Streaming recorder: the loop pushes rows into a ring, a writer drains it to MF4.

The writer is a thread of the loop's process (:meth:`StreamRecorder.start`), or the same code
in a process of its own that drains a shared-memory ring (:mod:`hil.recording.process`, which
builds a :class:`StreamRecorder` on the consumer end of the ring and calls :meth:`drain`).

Loop side (:meth:`StreamRecorder.record`, :meth:`StreamRecorder.mark`): one row copy into the
preallocated :class:`~hil.recording.ring.RowRing` (the bench's row; the writer keeps the
selected columns),
never a lock held across I/O, never a block; a full ring drops the row and counts it.
Writer side (a daemon thread): every ``chunk_s`` it drains the ring into preallocated buffers,
writes each decimation group's rows into its channel group of the :class:`Mf4Stream` (one per
decimation rate), flushes to the OS and hands the chunk to the triggered captures. Memory is
the ring and the chunk buffers, whatever the run length. Drops are written into the file as an
event (``"ring full: N rows dropped"``) and reported by :meth:`StreamRecorder.close`.

With a :class:`~hil.recording.canbus.CanMonitor`, the writer also drains the monitor's frames
into a CAN bus-logging channel group (:class:`~hil.recording.mf4.CanGroup`) of the same file,
separate from the data groups (which stay bit-identical run to run in virtual time).
"""

from __future__ import annotations

import collections
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Protocol, Sequence

import numpy as np

from hil.recording.captures import Capture, CaptureSpec
from hil.recording.mf4 import EV_MARKER, CanGroup, ChannelGroup, Mf4Stream
from hil.recording.ring import RowRing
from hil.signals import Selection

__all__ = ["StreamRecorder", "StreamReport", "CanSource", "begin_file", "file_groups",
           "ring_capacity", "ring_width"]


class CanSource(Protocol):
    """Where the writer takes CAN frames from (a :class:`~hil.recording.canbus.CanMonitor`,
    or its frames forwarded through shared memory): ``label`` (the bus), ``data_bytes`` (8 or
    64), ``drain()`` (the new frames as :func:`~hil.recording.mf4.can_frame_dtype` records),
    ``dropped`` (frames lost)."""

    label: str
    data_bytes: int
    dropped: int

    def drain(self) -> np.ndarray: ...


def file_groups(selection: Selection, separate: Sequence[str] = (),
                can: CanSource | None = None) -> tuple[
        list[ChannelGroup | CanGroup], list[int], list[np.ndarray]]:
    """The channel groups of a recording: the data groups (one per decimation rate, the
    ``separate`` signals in a ``"... (wall clock)"`` group of their own), each with its rate
    and the positions of its signals in the selection, then the CAN group (with ``can``)."""
    sep = set(separate)
    groups: list[ChannelGroup | CanGroup] = []
    rates: list[int] = []
    positions: list[np.ndarray] = []
    for d, pos in selection.by_rate().items():
        base = "every tick" if d == 1 else f"every {d} ticks"
        for suffix, part in (("", [i for i in pos if selection.signals[i].name not in sep]),
                             (" (wall clock)", [i for i in pos if selection.signals[i].name in sep])):
            if part:
                groups.append(ChannelGroup(base + suffix, tuple(selection.signals[i] for i in part)))
                rates.append(d)
                positions.append(np.asarray(part, dtype=np.intp))
    if can is not None:
        groups.append(CanGroup("CAN", can.label, can.data_bytes))
    return groups, rates, positions


def begin_file(path: Path | str, selection: Selection, *, separate: Sequence[str] = (),
               can: CanSource | None = None, metadata: Mapping[str, object] | None = None,
               comment: str = "", start_ns: int) -> None:
    """Write the head of the recording a :class:`StreamRecorder` with the same arguments and
    ``resume=True`` continues (a valid, empty, unfinalised MF4 from this instant on)."""
    groups = file_groups(selection, separate, can)[0]
    Mf4Stream(path, groups, comment=comment, metadata=metadata, start_ns=start_ns).detach()


def ring_capacity(ring_s: float, period_s: float) -> int:
    """Rows of a ring that holds ``ring_s`` seconds of ticks."""
    return max(2, int(round(ring_s / period_s)))


def ring_width(selection: Selection) -> int:
    """Values per ring row: the registry's whole row (the writer picks the selected columns)."""
    return max(selection.row_width, int(selection.columns.max()) + 1)


@dataclass(frozen=True)
class StreamReport:
    """What a recording did. ``dropped``: rows lost to a full ring (first at
    ``first_drop_tick``); ``inexact``: integer-channel values that were not integers."""

    path: Path
    rows: int
    dropped: int
    first_drop_tick: int | None
    inexact: int
    captures: tuple[Path, ...]
    can_frames: int = 0      # CAN frames written into the CAN group
    can_dropped: int = 0     # CAN frames lost to the monitor's full ring
    complete: bool = True    # False: the writer failed, the file is left unfinalised


class StreamRecorder:
    """Record a selection of the bench's row to an MF4 file while the loop runs.

    Args:
        path: the MF4 file.
        selection: what to record (:meth:`hil.signals.Registry.select`); :meth:`record` takes the
            registry's full row and keeps ``selection.columns``.
        period_s: tick period (s); the file's time is ``tick * period_s``.
        ring_s: ring capacity in seconds of ticks (how long the writer may fall behind).
        chunk_s: writer period (s): at most this much data (plus one chunk) is lost on SIGKILL.
        metadata, comment: written into the file header.
        captures: triggered captures fed from the same stream (files beside ``path``).
        separate: names of selected signals written into channel groups of their own
            (``"... (wall clock)"``), e.g. the loop's lateness and work, so that the other
            groups hold only values that repeat bit-identically run to run in virtual time.
        can: where the CAN group's frames come from (none: no CAN group).
        ring: the ring to drain (default: one of ``ring_s`` made here); in a writer process,
            the consumer end of the loop's shared-memory ring (:mod:`hil.recording.process`).
        marks: returns the event marks that came since its last call (default: those given to
            :meth:`mark`); called after the rows are drained.
        start_ns, resume: of the :class:`~hil.recording.mf4.Mf4Stream` (a writer process
            resumes the file its bench began, :func:`begin_file`).
    """

    def __init__(self, path: Path | str, selection: Selection, *, period_s: float,
                 ring_s: float = 2.0, chunk_s: float = 0.25,
                 metadata: Mapping[str, object] | None = None, comment: str = "",
                 captures: Sequence[CaptureSpec] = (), separate: Sequence[str] = (),
                 can: CanSource | None = None, ring: RowRing | None = None,
                 marks: Callable[[], list[tuple[int, str]]] | None = None,
                 start_ns: int | None = None, resume: bool = False) -> None:
        if not selection.signals:
            raise ValueError("nothing selected to record")
        self.path = Path(path)
        self.selection = selection
        self.period_s = float(period_s)
        self.chunk_s = float(chunk_s)
        if ring is None:
            # the ring holds the registry's whole row (one contiguous copy per tick is cheaper
            # than gathering the selected columns in the loop); the writer picks the columns
            ring = RowRing(ring_width(selection), ring_capacity(ring_s, period_s))
        self.ring = ring
        cap, width = ring.capacity, ring.width
        self.record = self.ring.push      # the loop's call: no extra Python frame
        self._cols = selection.columns
        self._ticks = np.zeros(cap, dtype=np.int64)
        self._rows = np.zeros((cap, width), dtype=np.float64)
        groups, self._rates, self._pos = file_groups(selection, separate, can)
        self.can = can
        self._can_group = len(self._rates)   # after the data groups
        self._can_frames = 0
        self._lock = threading.Lock()   # writer thread vs sync() from another thread
        self._file = Mf4Stream(self.path, groups, comment=comment, metadata=metadata,
                               start_ns=start_ns, resume=resume)
        self._marks: collections.deque[tuple[int, str]] = collections.deque()
        self._take_marks = marks or self._pop_marks
        self.captures = [Capture(spec, selection, self.period_s, self.path.parent,
                                 f"{self.path.stem}.{spec.name}") for spec in captures]
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._reported_drops = 0
        self.error: BaseException | None = None

    # ------------------------------------------------------------------ loop thread
    def record(self, tick: int, row: np.ndarray) -> bool:  # replaced by ring.push in __init__
        """Copy the tick's row into the ring (False: ring full, row dropped). ``row`` is the
        registry's whole row (``selection.row_width`` values)."""
        return self.ring.push(tick, row)

    def lossless_record(self, tick: int, row: np.ndarray) -> bool:
        """``record`` that never drops (virtual time): a half-full ring is written out here, in
        the caller's thread."""
        ring = self.ring
        if ring._head - ring._tail_seen >= ring.capacity // 2 and \
                ring.backlog() >= ring.capacity // 2:
            self.sync()
        return ring.push(tick, row)

    def mark(self, tick: int, label: str) -> None:
        """An event at ``tick`` (an EV marker in the file; captures can trigger on it)."""
        self._marks.append((int(tick), str(label)))

    def _pop_marks(self) -> list[tuple[int, str]]:
        marks = []
        while self._marks:
            marks.append(self._marks.popleft())
        return marks

    # ------------------------------------------------------------------ writer thread
    def start(self) -> "StreamRecorder":
        self._thread = threading.Thread(target=self._run, name="mf4-writer", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        try:
            while not self._stop.wait(self.chunk_s):
                self.drain()
            self.drain()
        except BaseException as exc:  # reported by close(); the loop is never disturbed
            self.error = exc

    def sync(self) -> int:
        """Write what the ring holds now, from any thread but the loop's (e.g. to read the file
        back between runs); returns the rows written."""
        return self.drain()

    def drain(self) -> int:
        """Write what the ring holds (called by the writer thread; by hand without one)."""
        with self._lock:
            return self._drain()

    def _drain(self) -> int:
        total = 0
        if self.can is not None:
            frames = self.can.drain()
            if frames.size:
                self._file.append_frames(self._can_group, frames, flush=False)
                self._can_frames += int(frames.size)
                self._file.flush()
        while True:
            n = self.ring.drain(self._ticks, self._rows)
            marks = self._take_marks()   # after the rows: a row's marks come with it or before
            dropped = self.ring.dropped
            if dropped != self._reported_drops:
                tick = int(self._ticks[0]) if n else (self.ring.first_drop_tick or 0)
                marks.append((tick, f"ring full: {dropped - self._reported_drops} rows dropped"))
                self._reported_drops = dropped
            for tick, label in marks:
                self._file.event(tick * self.period_s, label, kind=EV_MARKER, base=tick,
                                 factor=self.period_s)
            if n == 0 and not marks:
                return total
            ticks, rows = self._ticks[:n], self._rows[:n][:, self._cols]
            for g, (d, pos) in enumerate(zip(self._rates, self._pos)):
                if d == 1:
                    t, v = ticks, rows[:, pos]
                else:
                    keep = ticks % d == 0
                    t, v = ticks[keep], rows[keep][:, pos]
                self._file.append(g, t * self.period_s, v, flush=False)
            self._file.flush()
            for c in self.captures:
                c.feed(ticks, rows, marks)
            total += n
            if n < self._ticks.shape[0]:
                return total

    def abandon(self) -> None:
        """Write what the ring holds and hand it to the disk, leaving the file unfinalised (a
        valid ``UnFinMF`` file): the loop that fed the ring is gone."""
        self.drain()
        self._file.flush(sync=True)

    def close(self, *, metadata: Mapping[str, object] | None = None) -> StreamReport:
        """Stop the writer, write the rest, finalise the file(s); ``metadata``: more run
        metadata for the file header (added to the one given at the start)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        else:
            self.drain()
        for c in self.captures:
            c.close()
        self._file.close(metadata=metadata)
        if self.error is not None:
            raise RuntimeError(f"MF4 writer of {self.path} failed: {self.error}") from self.error
        return StreamReport(self.path, self.ring.pushed, self.ring.dropped,
                            self.ring.first_drop_tick, self._file.inexact,
                            tuple(p for c in self.captures for p in c.files),
                            self._can_frames, self.can.dropped if self.can is not None else 0)

    def __enter__(self) -> "StreamRecorder":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
