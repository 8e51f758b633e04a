"""Preallocated single-producer / single-consumer ring of float64 rows with their tick index.

The producer (the loop thread) calls :meth:`RowRing.push`: one row copy into a preallocated
slot, no allocation, no lock, never blocks. When the consumer (a writer thread) is behind and
the ring is full, the row is dropped and counted (:attr:`RowRing.dropped`), and the tick of the
first drop is kept, so that a gap is a reported event rather than a stall.

Lock-free under CPython's GIL: only the producer writes ``_head`` and only the consumer writes
``_tail``; the producer copies the row before it publishes the new head, the consumer copies
rows out before it publishes the new tail, and an ``int`` attribute store is atomic.
"""

from __future__ import annotations

import numpy as np

__all__ = ["RowRing"]


class RowRing:
    """Ring of ``capacity`` rows of ``width`` float64 values plus an int64 tick per row.

    Args:
        width: values per row.
        capacity: rows held (>= 2); the memory is allocated and touched here.
        columns: optional column indices: :meth:`push` then takes ``row[columns]`` (the
            selected values of a wider source row) without allocating.
    """

    def __init__(self, width: int, capacity: int, *, columns: np.ndarray | None = None) -> None:
        if capacity < 2:
            raise ValueError(f"capacity must be >= 2, got {capacity}")
        if columns is not None:
            columns = np.ascontiguousarray(columns, dtype=np.intp)
            if columns.shape != (width,):
                raise ValueError(f"columns must have {width} entries, got {columns.shape}")
        self.width = int(width)
        self.capacity = int(capacity)
        self.columns = columns
        self._rows = np.zeros((self.capacity, self.width), dtype=np.float64)
        self._ticks = np.zeros(self.capacity, dtype=np.int64)
        self._rows.fill(0.0)   # touch the pages now, not on the first ticks
        self._ticks.fill(0)
        self._head = 0          # rows pushed (producer only)
        self._tail = 0          # rows consumed (consumer only)
        self.dropped = 0        # producer only
        self.first_drop_tick: int | None = None

    # ------------------------------------------------------------------ producer
    def push(self, tick: int, row: np.ndarray) -> bool:
        """Copy one row in (``row[columns]`` if columns were given). Returns False, and counts
        the drop, when the ring is full."""
        head = self._head
        if head - self._tail >= self.capacity:
            if self.first_drop_tick is None:
                self.first_drop_tick = int(tick)
            self.dropped += 1
            return False
        i = head % self.capacity
        if self.columns is None:
            self._rows[i] = row
        else:
            np.take(row, self.columns, out=self._rows[i])
        self._ticks[i] = tick
        self._head = head + 1
        return True

    # ------------------------------------------------------------------ consumer
    def __len__(self) -> int:
        return self._head - self._tail

    @property
    def pushed(self) -> int:
        """Rows accepted so far."""
        return self._head

    def drain(self, ticks_out: np.ndarray, rows_out: np.ndarray) -> int:
        """Move up to ``len(ticks_out)`` oldest rows into the caller's arrays; returns how many."""
        tail = self._tail
        n = min(self._head - tail, ticks_out.shape[0])
        if n <= 0:
            return 0
        i = tail % self.capacity
        first = min(n, self.capacity - i)
        rows_out[:first] = self._rows[i:i + first]
        ticks_out[:first] = self._ticks[i:i + first]
        if n > first:
            rows_out[first:n] = self._rows[:n - first]
            ticks_out[first:n] = self._ticks[:n - first]
        self._tail = tail + n
        return n
