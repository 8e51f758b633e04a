"""The MF4 writer in a process of its own, fed through shared memory: the loop keeps its
interpreter lock (a writer thread shares it and costs the loop slots).

Bench side, :class:`WriterProcess` (same calls as a :class:`~hil.recording.stream.StreamRecorder`
with a thread: ``record``, ``lossless_record``, ``mark``, ``sync``, ``close``, ``ring``):

* one ``multiprocessing.shared_memory`` block, made by the bench process, holds three
  single-producer rings (:mod:`hil.recording.ring`, each a 64-byte header of counters then its
  records): the rows (``tick`` int64 + the registry's whole row of float64, ``ring_s`` of
  ticks), the event marks (``tick``, byte length, UTF-8 label of up to 1 KiB), and, on a CAN
  bench, the bus monitor's frames (:func:`~hil.recording.mf4.can_frame_dtype` records; on
  socketcand its raw reads, :data:`~hil.recording.canbus.READ_DTYPE`, parsed by the helper: no
  frame is parsed in the bench process). The loop copies its row in (no lock, no system call,
  never blocks: a full ring drops and counts); marks that find their ring full wait in a local
  queue for the next mark or sync; a feeder thread of the bench process packs the monitor's
  frames (or reads) into their ring every ``chunk_s`` (as the writer thread did before).
* the bench writes the file's head (:func:`~hil.recording.stream.begin_file`: a valid, empty,
  unfinalised MF4 from that instant), then starts the helper,
  ``python -m hil.recording.process --fd N``, its end of a socket pair (a
  ``multiprocessing`` connection) on ``N``, which resumes the file (the head checked byte for
  byte) and appends to it. The bench sends it the :class:`WriterSpec` first;
  the helper attaches the block by name and answers ``("ready", pid)``; the bench's reply
  thread then unlinks the name (from then on no name is left behind whoever dies; before, the
  bench's resource tracker unlinks it if the bench dies). The bench pins the helper to every
  CPU but the loop's (``cpus``, default :func:`writer_cpus`), where there are several.
* commands (never from inside a real-time tick): ``("kick",)`` drain now (a lossless
  virtual-time loop whose ring is half full), ``("sync",)`` drain and answer ``("synced",
  rows)``, ``("close", metadata)`` drain, finalise and answer ``("closed", report)``; the helper
  then exits 0. Without a command it drains every ``chunk_s``.

End of run and failure:

* the bench closes normally: ``close`` — the file is finalised (``"MDF     "``).
* the bench process dies (SIGKILL included): the helper reads end of file on its connection
  (or sees its parent change), writes everything the ring still holds, fsyncs and exits,
  leaving the file unfinalised (``"UnFinMF "``, read by any MDF4 reader): nothing pushed
  before the kill is lost. The helper never outlives the bench by more than one ``chunk_s``.
* the helper dies (killed, or an error it answers with ``("error", line)``): the bench's
  reply thread sees the connection end and sets :attr:`WriterProcess.error` (one line) and
  calls ``on_error``; the loop's row copies go on into the ring (dropped and counted once
  full), the bench stops the run and raises :class:`RecordingError`; the file stays
  unfinalised — marked incomplete — and readable up to the helper's last chunk.

SIGINT, SIGTERM and SIGHUP are ignored by the helper: a Ctrl-C in the terminal, a hang-up or
``timeout``'s SIGTERM reach the whole process group, and the bench stops the motion and then
closes the recording itself; the helper ends with its bench in any case.
"""

from __future__ import annotations

import collections
import os
import queue
import subprocess
import sys
import threading
import time
import weakref
from dataclasses import dataclass
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from controller.errors import RunError
from hil.helper_process import (attach_block, block_layout, closed_push, death_reason, end_process,
                                free_block, helper_main, off_loop_cpus, spawn)
from hil.recording.captures import Capture, CaptureSpec
from hil.recording.canbus import READ_DTYPE, frames_of_reads, read_records
from hil.recording.mf4 import can_frame_dtype
from hil.recording.ring import RecordRing, RowRing, ring_bytes, row_dtype
from hil.recording.stream import (StreamRecorder, StreamReport, begin_file, ring_capacity,
                                  ring_width)
from hil.signals import Selection

__all__ = ["WriterProcess", "WriterSpec", "RecordingError", "MARK_DTYPE", "writer_cpus"]

#: one event mark in shared memory: its tick, its label's byte length, the UTF-8 label
MARK_DTYPE = np.dtype([("tick", "<i8"), ("len", "<i8"), ("text", "S1008")])
_MARKS = 512          # marks the ring holds (a full ring keeps the rest in the bench process)
_FRAMES = 1 << 16     # CAN frames the ring holds
_READS = 1 << 14      # raw socketcand reads the ring holds (a read: one cycle's frames, usually)


class RecordingError(RunError):
    """The MF4 writer process failed or died: the run stops; its file is incomplete
    (unfinalised) but readable up to the writer's last chunk."""


@dataclass(frozen=True)
class WriterSpec:
    """What the helper needs to write the file (sent pickled as its first message)."""

    path: Path
    selection: Selection
    period_s: float
    chunk_s: float
    metadata: Mapping[str, Any]
    captures: tuple[CaptureSpec, ...]
    separate: tuple[str, ...]
    shm_name: str
    width: int
    capacity: int
    #: (bus label, data bytes, raw) of the CAN group, or None; raw: None (frames), or the
    #: monitor's ``wire_stamps`` (socketcand reads, parsed by the helper)
    can: tuple[str, int, bool | None] | None
    start_ns: int                 # the file's start time (its head is written by the bench)


def _frame_ring(can: tuple[str, int, bool | None] | None) -> tuple[np.dtype, int] | None:
    """(record type, capacity) of the CAN ring of a spec's ``can``, or None."""
    if can is None:
        return None
    return (READ_DTYPE, _READS) if can[2] is not None else (can_frame_dtype(can[1]), _FRAMES)


def _layout(width: int, capacity: int, can: tuple[str, int, bool | None] | None) -> list[tuple[int, int]]:
    """(offset, bytes) of the row, mark and (on CAN) frame rings in the block."""
    sizes = [ring_bytes(row_dtype(width), capacity), ring_bytes(MARK_DTYPE, _MARKS)]
    if (fr := _frame_ring(can)) is not None:
        sizes.append(ring_bytes(*fr))
    return block_layout(sizes)


def _rings(buf: memoryview, spec_width: int, capacity: int, can: tuple[str, int, bool | None] | None, *,
           attach: bool) -> tuple[RowRing, RecordRing, RecordRing | None]:
    """The rings in the block: made (the bench) or attached (the helper)."""
    part = [buf[o:o + n] for o, n in _layout(spec_width, capacity, can)]

    def ring(cls: type, buffer: memoryview, *args: Any) -> Any:
        return cls.attach(buffer, *args) if attach else cls(*args, buffer=buffer)

    rows = ring(RowRing, part[0], spec_width, capacity)
    marks = ring(RecordRing, part[1], MARK_DTYPE, _MARKS)
    fr = _frame_ring(can)
    frames = ring(RecordRing, part[2], *fr) if fr is not None else None
    return rows, marks, frames


#: the CPUs for the writer: every CPU but the loop's (:func:`hil.helper_process.off_loop_cpus`)
writer_cpus = off_loop_cpus


class _Frames:
    """The helper's CAN source: the frames ring (:class:`~hil.recording.stream.CanSource`), or
    the ring of raw socketcand reads, parsed here (``raw``: the monitor's ``wire_stamps``)."""

    def __init__(self, ring: RecordRing, label: str, data_bytes: int, raw: bool | None) -> None:
        self.ring, self.label, self.data_bytes, self.raw = ring, label, data_bytes, raw
        self._out = np.zeros(ring.capacity, dtype=ring.dtype)

    @property
    def dropped(self) -> int:
        return self.ring.dropped

    def drain(self) -> np.ndarray:
        got = self._out[:self.ring.take(self._out)]
        if self.raw is None:
            return got.copy()
        return frames_of_reads(got, self.data_bytes, self.raw)


class WriterProcess:
    """The bench side of the writer process (see the module doc).

    Args:
        path, selection, period_s, ring_s, chunk_s, metadata, captures, separate: as for
            :class:`~hil.recording.stream.StreamRecorder`.
        can: the bench's bus monitor (its frames go to the file's CAN group), or None.
        cpus: CPUs the helper may run on (default :func:`writer_cpus`; empty: not pinned).
        on_error: called with the one-line reason when the helper fails (from the reply thread).
    """

    def __init__(self, path: Path | str, selection: Selection, *, period_s: float,
                 ring_s: float = 2.0, chunk_s: float = 0.25,
                 metadata: Mapping[str, Any] | None = None, captures: Sequence[CaptureSpec] = (),
                 separate: Sequence[str] = (), can: Any = None, cpus: set[int] | None = None,
                 on_error: Callable[[str], None] | None = None) -> None:
        if not selection.signals:
            raise ValueError("nothing selected to record")
        self.path = Path(path)
        self.chunk_s = float(chunk_s)
        self.can = can
        for spec in captures:   # a capture the selection cannot feed is refused here, as before
            Capture(spec, selection, float(period_s), self.path.parent, self.path.stem)
        width, cap = ring_width(selection), ring_capacity(ring_s, period_s)
        can_spec = None if can is None else \
            (can.label, can.data_bytes, can.wire_stamps if getattr(can, "raw", False) else None)
        off, size = _layout(width, cap, can_spec)[-1]
        self._shm = SharedMemory(create=True, size=off + size)
        self.ring, self._marks, self._frames = _rings(self._shm.buf, width, cap, can_spec,
                                                      attach=False)
        self._free = weakref.finalize(self, free_block, self._shm,
                                      (self.ring, self._marks, self._frames))
        self.record = self.ring.push          # the loop's call: no extra Python frame
        self._mark_rec = np.zeros(1, dtype=MARK_DTYPE)
        self._pending: collections.deque[tuple[int, str]] = collections.deque()
        self._spec = WriterSpec(self.path, selection, float(period_s), self.chunk_s,
                                dict(metadata or {}), tuple(captures), tuple(separate),
                                self._shm.name, width, cap, can_spec, time.time_ns())
        self._cpus = writer_cpus() if cpus is None else set(cpus)
        self.pinning = "not pinned"
        self.on_error = on_error
        self.error: str | None = None
        self._replies: queue.Queue = queue.Queue()
        self._kicked = False
        self._ready = threading.Event()   # the helper answered "ready" (or failed)
        self._proc: subprocess.Popen | None = None
        self._conn: Connection | None = None
        self._stop = threading.Event()
        self._feeder: threading.Thread | None = None
        self._feed_lock = threading.Lock()   # the feeder thread vs sync/close
        self._counts: tuple[int, int, int | None] = (0, 0, None)

    @property
    def pid(self) -> int | None:
        """The helper's process id (once started)."""
        return self._proc.pid if self._proc is not None else None

    # ------------------------------------------------------------------ start
    def start(self, *, wait: bool = False) -> "WriterProcess":
        """Start the helper; ``wait``: until it has attached the block and opened the file (a
        real-time loop: rows pushed before the helper drains fill the ring), else it does so
        while the loop runs. Raises :class:`RecordingError` if it failed to start (``wait``)."""
        # the file's head now, here: valid from this instant (and an unwritable place is said
        # here); the helper resumes it
        spec = self._spec
        begin_file(self.path, spec.selection, separate=spec.separate, can=self.can,
                   metadata=spec.metadata, start_ns=spec.start_ns)
        try:
            self._proc, mine, self.pinning = spawn("hil.recording.process", self._cpus)
        except BaseException:
            self._release()
            raise
        self._conn = mine
        mine.send(self._spec)
        threading.Thread(target=self._read, args=(weakref.ref(self), mine, self._replies),
                         name="mf4-writer-replies", daemon=True).start()
        if self.can is not None:
            self._feeder = threading.Thread(target=self._feed, args=(weakref.ref(self), self._stop),
                                            name="mf4-can-feeder", daemon=True)
            self._feeder.start()
        if wait:
            self._ready.wait()
            if self.error is not None:
                self.close()
        return self

    # ------------------------------------------------------------------ reply thread
    @staticmethod
    def _read(ref: "weakref.ref[WriterProcess]", conn: Connection, replies: queue.Queue) -> None:
        """Take the helper's answers; its end (or error) while the run goes is a failure. Holds
        its writer weakly: a writer dropped without :meth:`close` closes the connection here
        (the helper ends) within a second."""
        while True:
            try:
                if not conn.poll(1.0):
                    if ref() is None:
                        conn.close()
                        return
                    continue
                msg = conn.recv()
            except (EOFError, OSError):
                msg = None
            self = ref()
            if self is None:
                conn.close()
                return
            if msg is not None and msg[0] == "ready":
                self._unlink()
                self._ready.set()
                continue
            if msg is None or msg[0] == "error":
                self._fail(msg[1] if msg is not None else self._death())
                self._ready.set()
                replies.put(None)
                return
            replies.put(msg)
            if msg[0] == "closed":
                return
            del self

    def _death(self) -> str:
        return death_reason(self._proc)

    def _fail(self, why: str) -> None:
        if self.error is None:
            self.error = (f"the MF4 writer process of {self.path} failed ({why}): the file is "
                          f"incomplete (not finalised), readable up to its last chunk")
            if self.on_error is not None:
                self.on_error(self.error)

    def _unlink(self) -> None:
        try:
            self._shm.unlink()
        except FileNotFoundError:
            pass

    # ------------------------------------------------------------------ loop side
    def lossless_record(self, tick: int, row: np.ndarray) -> bool:
        """``record`` that never drops (virtual time): a half-full ring asks the helper to drain
        now; a full one waits until it did."""
        ring = self.ring
        if ring._head - ring._tail_seen >= ring.capacity // 2:
            used = ring.backlog()
            if used < ring.capacity // 2:
                self._kicked = False
            elif not self._kicked and self.error is None:
                self._kicked = True
                self._send(("kick",))
            if used >= ring.capacity:
                self.sync()
        return ring.push(tick, row)

    def mark(self, tick: int, label: str) -> None:
        """An event at ``tick`` (its ring full: kept here until the next mark or sync)."""
        self._pending.append((int(tick), str(label)))
        self._flush_marks()

    def _flush_marks(self) -> None:
        rec = self._mark_rec
        while self._pending:
            tick, label = self._pending[0]
            text = label.encode("utf-8")[:MARK_DTYPE["text"].itemsize]
            rec["tick"], rec["len"], rec["text"] = tick, len(text), text
            if self._marks._room(1) < 1:
                return
            self._marks.push_records(rec, tick)
            self._pending.popleft()

    @staticmethod
    def _feed(ref: "weakref.ref[WriterProcess]", stop: threading.Event) -> None:
        """Pack the bus monitor's frames into their ring every chunk (bench process thread;
        holds its writer weakly)."""
        while True:
            self = ref()
            if self is None or stop.wait(self.chunk_s):
                return
            self._forward_frames()
            del self

    def _forward_frames(self) -> None:
        with self._feed_lock:
            # raw socketcand reads go as they came: the helper parses them
            frames = read_records(self.can.drain_reads()) if self._spec.can[2] is not None else self.can.drain()
            if frames.size:
                self._frames.push_records(frames, 0)

    # ------------------------------------------------------------------ outside the loop
    def _send(self, msg: tuple) -> None:
        try:
            self._conn.send(msg)
        except OSError:   # the helper is gone: the reply thread says why
            pass

    def _wait(self, kind: str) -> Any:
        while True:
            try:
                msg = self._replies.get(timeout=1.0)
            except queue.Empty:
                if self.error is not None:
                    return None
                continue
            if msg is None:
                self._replies.put(None)   # the helper ended: every later wait ends too
                return None
            if msg[0] == kind:
                return msg[1]

    def sync(self) -> int:
        """Have the helper write what the rings hold now; returns the rows in the file (between
        runs, and by a lossless loop whose ring is full)."""
        if self.error is not None:
            return 0
        self._drain_marks()
        if self.can is not None:
            self._forward_frames()
        self._send(("sync",))
        rows = self._wait("synced")
        return int(rows) if rows is not None else 0

    def _drain_marks(self) -> None:
        """Every mark waiting here into the ring, the helper told to drain it as often as it
        is full (a helper still starting, or behind, leaves the ring full; outside the loop)."""
        self._flush_marks()
        while self._pending and self.error is None:
            self._send(("sync",))
            if self._wait("synced") is None:
                return
            self._flush_marks()

    def close(self, *, metadata: Mapping[str, object] | None = None) -> StreamReport:
        """Stop the feeder, have the helper write the rest and finalise the file; the helper
        exits. Raises :class:`RecordingError` (one line) if it failed: the file is then left
        unfinalised."""
        self._stop.set()
        if self._feeder is not None:
            self._feeder.join()
            self._feeder = None
        report = None
        if self.error is None:
            if self.can is not None:
                self._forward_frames()
            self._drain_marks()
            meta = dict(metadata or {})
            meta["writer"] = f"process, {self.pinning}"
            if self._pending:
                meta["events_lost"] = len(self._pending)
            self._send(("close", meta))
            report = self._wait("closed")
        self._end()
        if report is None:
            raise RecordingError(self.error or f"the MF4 writer process of {self.path} ended")
        return report

    def incomplete_report(self) -> StreamReport:
        """What is known of a recording whose helper failed (the file as it was left)."""
        pushed, dropped, first = self._counts
        return StreamReport(self.path, pushed, dropped, first, 0, (), complete=False)

    def _end(self) -> None:
        """The helper gone (waited for; ended if it hangs), the connection and block released."""
        if self._conn is not None:
            self._conn.close()
        if self._proc is not None:
            end_process(self._proc)
        self._release()

    def _release(self) -> None:
        if self.ring._hdr is not None:
            self._counts = (self.ring.pushed, self.ring.dropped, self.ring.first_drop_tick)
        self.record = closed_push
        self._free()


# ---------------------------------------------------------------------- the helper process
def _marks_taker(ring: RecordRing) -> Callable[[], list[tuple[int, str]]]:
    out = np.zeros(ring.capacity, dtype=MARK_DTYPE)

    def take() -> list[tuple[int, str]]:
        n = ring.take(out)
        return [(int(r["tick"]), bytes(r["text"])[:int(r["len"])].decode("utf-8", "replace"))
                for r in out[:n]]
    return take


def serve(conn: Connection) -> int:
    """The helper's work: build the writer on the shared rings, drain on commands and every
    chunk, until ``close`` (0) or the bench's end (0, file left unfinalised)."""
    spec: WriterSpec = conn.recv()
    shm = attach_block(spec.shm_name)
    rings = _rings(shm.buf, spec.width, spec.capacity, spec.can, attach=True)
    try:
        return _serve(conn, spec, *rings)
    finally:
        for r in rings:
            if r is not None:
                r.release()
        shm.close()


def _serve(conn: Connection, spec: WriterSpec, rows: RowRing, marks: RecordRing,
           frames: RecordRing | None) -> int:
    stream = StreamRecorder(spec.path, spec.selection, period_s=spec.period_s,
                            chunk_s=spec.chunk_s, metadata=spec.metadata, captures=spec.captures,
                            separate=spec.separate, ring=rows, marks=_marks_taker(marks),
                            can=_Frames(frames, *spec.can) if frames is not None else None,
                            start_ns=spec.start_ns, resume=True)
    conn.send(("ready", os.getpid()))
    parent = os.getppid()
    next_s = time.monotonic() + spec.chunk_s
    while True:
        wait = max(0.0, next_s - time.monotonic())
        if conn.poll(wait):
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break
            if msg[0] == "close":
                conn.send(("closed", stream.close(metadata=msg[1])))
                return 0
            stream.drain()
            if msg[0] == "sync":
                conn.send(("synced", rows.pushed))
        else:
            stream.drain()
            next_s = time.monotonic() + spec.chunk_s
        if os.getppid() != parent:
            break
    # the bench is gone without closing: keep all it pushed, leave the file unfinalised
    stream.abandon()
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    return helper_main("python -m hil.recording.process", serve, argv)


if __name__ == "__main__":
    sys.exit(main())
