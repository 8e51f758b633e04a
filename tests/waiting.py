"""Bounded waits for tests whose other side runs in its own thread or process."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_for(pred: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    """True once ``pred()`` holds, False if it still does not after ``timeout_s`` (polled every 2 ms)."""
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.002)
    return True
