"""The emulated cabinet's wall clock: the plant and the drives' own loops stepped every
``step_s`` seconds of real time, in a thread of their own, as a real cabinet's hardware runs
whatever the bus does (a SYNC only latches the RPDOs and samples the TPDOs).

Deadlines are absolute (``start + k·step_s`` on ``time.perf_counter``): a late thread catches up
with at most ``max_catch_up`` steps at once (giving the interpreter lock away between them, so that
a SYNC is not kept waiting), so that the plant's time stays the wall clock's; the steps beyond are
dropped and counted (:attr:`WallClock.lost_steps`), the plant's time then lags.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable

log = logging.getLogger("robot_hil.cabinet")


class WallClock:
    """Calls ``step()`` once per ``step_s`` of the clock (s); :meth:`start` / :meth:`stop`.
    ``step`` returns False to stop the clock (e.g. a failed plant). ``clock``: seconds, monotonic."""

    def __init__(self, step: Callable[[], bool], step_s: float, *, max_catch_up: int = 20,
                 clock: Callable[[], float] = time.perf_counter,
                 yield_: Callable[[], None] = lambda: time.sleep(0)) -> None:
        if not step_s > 0:
            raise ValueError(f"step_s must be > 0, got {step_s!r}")
        self.step = step
        self.step_s = step_s
        self.max_catch_up = max_catch_up
        self.clock = clock
        self.yield_ = yield_  # gives the interpreter lock away between catch-up steps
        self.steps = 0  # steps made
        self.lost_steps = 0  # deadlines passed without a step (more than max_catch_up late)
        self._t0: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.running = False

    def advance(self, now: float) -> float:
        """Make the steps whose deadlines are at or before ``now``; the next deadline (s)."""
        if self._t0 is None:
            self._t0 = now  # the first deadline: at once
        done = self.steps + self.lost_steps
        due = int((now - self._t0) / self.step_s + 1e-9) + 1 - done  # deadlines t0 + k·step_s, k >= 0
        if due > self.max_catch_up:
            self.lost_steps += due - self.max_catch_up
            due = self.max_catch_up
        for k in range(due):
            if k:
                self.yield_()  # between catch-up steps: the bus thread may take its SYNC
            self.steps += 1
            if not self.step():
                self.running = False
                break
        return self._t0 + (self.steps + self.lost_steps) * self.step_s

    def start(self) -> "WallClock":
        if self._thread is None:
            self.running = True
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="cabinet-plant-clock", daemon=True)
            self._thread.start()
        return self

    def _run(self) -> None:
        clock, wait = self.clock, self._stop.wait
        while self.running and not self._stop.is_set():
            nxt = self.advance(clock())
            left = nxt - clock()
            if left > 0:
                wait(left)
        if self.lost_steps:
            log.warning("cabinet plant clock: %d steps of %g s lost (the thread was late)", self.lost_steps, self.step_s)

    def stop(self) -> None:
        self._stop.set()
        self.running = False
        if self._thread is not None:
            self._thread.join()
            self._thread = None
