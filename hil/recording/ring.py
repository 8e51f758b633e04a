"""Preallocated single-producer / single-consumer rings of fixed-size records, in a plain or a
shared-memory buffer.

Layout of a ring's buffer (``ring_bytes``): a 64-byte header of int64 counters (``head``:
records pushed, ``tail``: records consumed, ``dropped``, ``first_drop_tick`` or -1), then
``capacity`` records of the ring's numpy dtype. Producer and consumer may be two objects on one
buffer (:meth:`RecordRing.attach`), in two threads or two processes
(:mod:`multiprocessing.shared_memory`, :mod:`hil.recording.process`).

The producer (the loop) never blocks and never allocates: a full ring drops the record and
counts it (:attr:`RecordRing.dropped`, the tick of the first drop is kept), so that a gap is a
reported event rather than a stall. Lock-free: only the producer writes ``head`` (and the drop
counters), only the consumer writes ``tail``; the producer copies the record before it publishes
the new head, the consumer copies records out before it publishes the new tail; each counter is
one aligned 8-byte store (atomic and seen in program order on x86-64, CPython's GIL orders them
between threads).

:class:`RowRing` holds the bench's rows (a tick index and ``width`` float64 values per record)
with a per-tick :meth:`RowRing.push`; :class:`RecordRing` takes blocks of records (CAN frames,
event marks).
"""

from __future__ import annotations

import numpy as np

__all__ = ["RecordRing", "RowRing", "ring_bytes", "row_dtype"]

_HEAD, _TAIL, _DROPPED, _FIRST = range(4)
_HEADER_BYTES = 64


def ring_bytes(dtype: np.dtype, capacity: int) -> int:
    """Bytes of a ring buffer of ``capacity`` records of ``dtype`` (header included)."""
    return _HEADER_BYTES + int(capacity) * np.dtype(dtype).itemsize


def row_dtype(width: int) -> np.dtype:
    """One row record: ``tick`` (int64) then ``row`` (``width`` float64)."""
    return np.dtype([("tick", "<i8"), ("row", "<f8", (int(width),))])


class RecordRing:
    """Ring of ``capacity`` records of ``dtype`` (see the module doc).

    Args:
        dtype: the record.
        capacity: records held (>= 2).
        buffer: where the ring lives (``ring_bytes(dtype, capacity)`` bytes, e.g. a
            ``SharedMemory.buf``); default: allocated here. Its pages are touched here, not on
            the first ticks.
    """

    def __init__(self, dtype: np.dtype, capacity: int, *, buffer=None, _fresh: bool = True) -> None:
        if capacity < 2:
            raise ValueError(f"capacity must be >= 2, got {capacity}")
        self.dtype = np.dtype(dtype)
        self.capacity = int(capacity)
        if buffer is None:
            buffer = bytearray(ring_bytes(self.dtype, self.capacity))
        # the counters as a memoryview of int64 (a store or load is cheaper than numpy's)
        self._hdr = memoryview(buffer)[:_HEADER_BYTES].cast("B").cast("q")
        self._rec = np.ndarray((self.capacity,), self.dtype, buffer, _HEADER_BYTES)
        if _fresh:
            for i in range(len(self._hdr)):
                self._hdr[i] = 0
            self._hdr[_FIRST] = -1
            self._rec.view(np.uint8).fill(0)
        self._head = self._hdr[_HEAD]          # producer's copy of head
        self._tail_seen = self._hdr[_TAIL]     # producer's last look at tail
        self._dropped = self._hdr[_DROPPED]

    @classmethod
    def attach(cls, buffer, *args, **kw) -> "RecordRing":
        """The other end of a ring already made in ``buffer`` (same arguments as it was made)."""
        return cls(*args, buffer=buffer, _fresh=False, **kw)

    def release(self) -> None:
        """Drop the views of the buffer (before a shared memory block is closed)."""
        if self._hdr is not None:
            self._hdr.release()
        self._hdr = self._rec = None

    # ------------------------------------------------------------------ producer
    def _room(self, n: int) -> int:
        """Free records now (producer side; reads the consumer's tail only when short)."""
        free = self.capacity - (self._head - self._tail_seen)
        if free < n:
            self._tail_seen = self._hdr[_TAIL]
            free = self.capacity - (self._head - self._tail_seen)
        return free

    def backlog(self) -> int:
        """Records pushed and not consumed yet (producer side: refreshes its look at the tail)."""
        self._tail_seen = self._hdr[_TAIL]
        return self._head - self._tail_seen

    def _drop(self, n: int, tick: int) -> None:
        if self._dropped == 0:
            self._hdr[_FIRST] = int(tick)
        self._dropped += n
        self._hdr[_DROPPED] = self._dropped

    def push_records(self, records: np.ndarray, tick: int = 0) -> int:
        """Copy a block of records in (the oldest first); what does not fit is dropped and
        counted (``tick``: the first drop's tick). Returns how many were kept."""
        n = int(records.shape[0])
        keep = max(0, min(n, self._room(n)))
        if keep < n:
            self._drop(n - keep, tick)
        if keep:
            head = self._head
            i = head % self.capacity
            first = min(keep, self.capacity - i)
            self._rec[i:i + first] = records[:first]
            if keep > first:
                self._rec[:keep - first] = records[first:keep]
            self._head = head + keep
            self._hdr[_HEAD] = self._head
        return keep

    # ------------------------------------------------------------------ either side
    def __len__(self) -> int:
        return self._hdr[_HEAD] - self._hdr[_TAIL]

    @property
    def pushed(self) -> int:
        """Records accepted so far."""
        return self._hdr[_HEAD]

    @property
    def dropped(self) -> int:
        """Records lost to a full ring so far."""
        return self._hdr[_DROPPED]

    @property
    def first_drop_tick(self) -> int | None:
        return self._hdr[_FIRST] if self._hdr[_DROPPED] else None

    # ------------------------------------------------------------------ consumer
    def _span(self, limit: int) -> tuple[int, int, int]:
        """(tail, records to take, of which before the wrap) for up to ``limit`` records."""
        tail = self._hdr[_TAIL]
        n = min(self._hdr[_HEAD] - tail, int(limit))
        i = tail % self.capacity
        return tail, n, min(n, self.capacity - i)

    def take(self, out: np.ndarray) -> int:
        """Move up to ``len(out)`` oldest records into ``out``; returns how many."""
        tail, n, first = self._span(out.shape[0])
        if n <= 0:
            return 0
        i = tail % self.capacity
        out[:first] = self._rec[i:i + first]
        if n > first:
            out[first:n] = self._rec[:n - first]
        self._hdr[_TAIL] = tail + n
        return n


class RowRing(RecordRing):
    """Ring of ``capacity`` rows of ``width`` float64 values plus an int64 tick per row.

    Args:
        width: values per row.
        capacity: rows held (>= 2).
        columns: optional column indices: :meth:`push` then takes ``row[columns]`` (the
            selected values of a wider source row) without allocating.
        buffer: see :class:`RecordRing` (``ring_bytes(row_dtype(width), capacity)`` bytes).
    """

    def __init__(self, width: int, capacity: int, *, columns: np.ndarray | None = None,
                 buffer=None, _fresh: bool = True) -> None:
        if columns is not None:
            columns = np.ascontiguousarray(columns, dtype=np.intp)
            if columns.shape != (width,):
                raise ValueError(f"columns must have {width} entries, got {columns.shape}")
        super().__init__(row_dtype(width), capacity, buffer=buffer, _fresh=_fresh)
        self.width = int(width)
        self.columns = columns
        self._rows = self._rec["row"]     # (capacity, width) views, bound once
        self._ticks = self._rec["tick"]

    def release(self) -> None:
        self._rows = self._ticks = None
        super().release()

    # ------------------------------------------------------------------ producer
    def push(self, tick: int, row: np.ndarray) -> bool:
        """Copy one row in (``row[columns]`` if columns were given). Returns False, and counts
        the drop, when the ring is full."""
        head = self._head
        if head - self._tail_seen >= self.capacity:
            self._tail_seen = self._hdr[_TAIL]
            if head - self._tail_seen >= self.capacity:
                self._drop(1, tick)
                return False
        i = head % self.capacity
        if self.columns is None:
            self._rows[i] = row
        else:
            np.take(row, self.columns, out=self._rows[i])
        self._ticks[i] = tick
        self._head = head = head + 1
        self._hdr[_HEAD] = head
        return True

    # ------------------------------------------------------------------ consumer
    def drain(self, ticks_out: np.ndarray, rows_out: np.ndarray) -> int:
        """Move up to ``len(ticks_out)`` oldest rows into the caller's arrays; returns how many."""
        tail, n, first = self._span(ticks_out.shape[0])
        if n <= 0:
            return 0
        i = tail % self.capacity
        rows_out[:first] = self._rows[i:i + first]
        ticks_out[:first] = self._ticks[i:i + first]
        if n > first:
            rows_out[first:n] = self._rows[:n - first]
            ticks_out[first:n] = self._ticks[:n - first]
        self._hdr[_TAIL] = tail + n
        return n
