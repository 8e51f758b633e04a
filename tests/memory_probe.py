"""What a process holds, for the tests that bound memory growth (soaks, the long recording)."""

from __future__ import annotations

import gc
import sys


def rss_bytes() -> int:
    """This process's resident memory (VmRSS of /proc/self/status, bytes)."""
    for line in open("/proc/self/status", encoding="ascii"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def live_blocks() -> int:
    """Memory blocks Python's allocator holds after a full collection: every object and small
    buffer counts one (a large buffer, e.g. a numpy array's data, through its owner). Costs
    nothing while the code measured runs, unlike tracemalloc (which makes it 2-6x slower)."""
    gc.collect()
    return sys.getallocatedblocks()
