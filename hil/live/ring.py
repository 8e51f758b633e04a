"""A preallocated ring of rows: one writer (the loop), one reader (the publisher thread).

:meth:`LiveRing.push` copies a row (no allocation, no lock: one NumPy row copy and an integer
store, atomic under the GIL). A reader that falls more than the capacity behind loses the
oldest rows; they are counted in :attr:`LiveRing.dropped`. The writer never waits.
"""

from __future__ import annotations

import numpy as np


class LiveRing:
    """``capacity`` rows of ``width`` float64 values; row ``k`` of the stream is slot
    ``k % capacity``. :attr:`written` counts the rows pushed so far."""

    def __init__(self, width: int, capacity: int) -> None:
        self._buf = np.zeros((int(capacity), int(width)))
        self._cap = int(capacity)
        self.written = 0
        self._read = 0
        self.dropped = 0

    @property
    def capacity(self) -> int:
        return self._cap

    def push(self, row: np.ndarray) -> None:
        """Copy ``row`` in (loop thread)."""
        n = self.written
        self._buf[n % self._cap] = row
        self.written = n + 1  # published after the copy: a reader never sees a half row

    def take(self) -> tuple[int, np.ndarray]:
        """The rows pushed since the last take (reader thread): (stream index of the first one,
        a copy). Rows overwritten before they were taken are counted as dropped."""
        w = self.written
        r = self._read
        if w - r > self._cap - 1:  # keep one slot of slack for the row being written
            lost = w - r - (self._cap - 1)
            self.dropped += lost
            r += lost
        idx = np.arange(r, w) % self._cap
        rows = self._buf[idx]  # fancy indexing copies
        # a row the writer overwrote during the copy is lost too
        w2 = self.written
        if w2 - r > self._cap - 1:
            over = w2 - r - (self._cap - 1)
            self.dropped += min(over, rows.shape[0])
            rows = rows[over:]
            r += over
        self._read = w
        return r, rows
