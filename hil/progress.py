"""One progress display for long jobs of known size (a bench run in simulated seconds, a sweep
in runs): a bar redrawn in place on a terminal, a line at each 20 % step otherwise, and 100 %
at the end of a job that finished (its total may have been an estimate)."""

from __future__ import annotations

import sys
import time
from typing import Callable, TextIO

__all__ = ["Progress"]


class Progress:
    """Progress of ``total`` units on ``stream`` (default stderr).

    ``describe(value)`` says where the job is (default ``"4.00 s simulated"``). A ``note``
    passed to :meth:`update` (e.g. one line per finished run) is printed above the bar on a
    terminal and stands for the progress line otherwise.
    """

    def __init__(self, total: float, *, describe: Callable[[float], str] | None = None,
                 stream: TextIO | None = None, width: int = 30, step_pct: int = 20) -> None:
        self.total = max(float(total), 1e-9)
        self.describe = describe or (lambda v: f"{v:.2f} s simulated")
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.width = width
        self.step_pct = step_pct
        self.t0 = time.perf_counter()
        self._last = -1
        self._milestone = 0  # last step written when the stream is not a terminal
        self._drawn = 0      # length of the bar on the terminal line

    def update(self, value: float, note: str | None = None) -> None:
        """The job is at ``value`` units (of ``total``); ``note``: a line to print too."""
        frac = min(max(value / self.total, 0.0), 1.0)
        pct = int(frac * 100)
        out = self.stream
        if self.tty:
            if note is not None:
                out.write("\r" + note.ljust(self._drawn) + "\n")
            elif pct == self._last:
                return
            n = int(frac * self.width)
            bar = (f"  [{'#' * n}{'.' * (self.width - n)}] {pct:3d}%  {self.describe(value)}, "
                   f"{time.perf_counter() - self.t0:5.1f} s wall")
            out.write("\r" + bar)
            self._drawn = len(bar)
        else:
            step = pct // self.step_pct
            if note is not None:
                out.write(note + "\n")
            elif step > self._milestone:  # one line per new step, even if updates skipped some
                out.write(f"  {step * self.step_pct}% ({self.describe(value)})\n")
            self._milestone = max(self._milestone, step)
        self._last = pct
        out.flush()

    def close(self, done: bool = False, value: float | None = None) -> None:
        """End the display; ``done``: the job finished, so it ends at 100 % (even when
        ``total`` was an overestimate)."""
        if done and value is not None:
            self.total = min(self.total, max(value, 1e-9))
            self.update(value)
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
