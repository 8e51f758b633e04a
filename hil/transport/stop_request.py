"""Ctrl-C and SIGTERM as a flag that a service's main loop polls (the hub, the cabinet).

The handlers only set a boolean: no exception is raised into whatever the main thread is doing
and no lock is taken in the handler. Both matter: a ``KeyboardInterrupt`` that lands inside
``threading.Event.wait`` can leave the event's lock held (the ``with`` block's exit never runs),
and a handler that calls ``Event.set`` deadlocks when the signal arrives while the main thread
holds that lock. Either hangs the process at its stop.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType
from typing import Any


class StopRequest:
    """``with StopRequest() as stop: while not stop.requested: ...`` — ``requested`` turns
    True at the first SIGINT or SIGTERM; the previous handlers are restored on exit. Outside
    the main thread (where Python allows no handler) it installs nothing."""

    def __init__(self, signals: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)) -> None:
        self.signals = signals
        self.requested = False
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True
        self.signum = signum

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for sig in self.signals:
                self._previous[sig] = signal.signal(sig, self._on_signal)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, prev in self._previous.items():
            signal.signal(sig, prev)
        self._previous.clear()
