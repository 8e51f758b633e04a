"""Real-time priority for the CAN path's helpers (the cabinet process, the hub process, the
CANopen master's bus thread): SCHED_FIFO at :data:`CAN_FIFO_PRIORITY`, below the loop's own
(``hil.loop``, 80), where the system permits it. On a loaded machine a helper left in SCHED_OTHER
waits tens of milliseconds for a core while the loop runs in SCHED_FIFO, and the SYNCs' answers
come too late; none of these helpers busy-waits (each blocks on its socket or its clock).

Threads a process starts later inherit its policy (Linux). Nothing here raises: each call
returns a note saying what was applied or refused, for the run's report.
"""

from __future__ import annotations

import os
import threading
from typing import Iterable

#: SCHED_FIFO priority of the CAN helpers (the loop thread's default is 80)
CAN_FIFO_PRIORITY = 70


def raise_to_fifo(ids: Iterable[int], what: str, priority: int = CAN_FIFO_PRIORITY) -> str:
    """SCHED_FIFO ``priority`` for these process / thread IDs (Linux TIDs); one line saying
    what was applied or why not."""
    ids = [i for i in ids if i]
    if not hasattr(os, "sched_setscheduler") or not ids:
        return f"{what}: SCHED_FIFO not available here"
    try:
        for i in ids:
            os.sched_setscheduler(i, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        return f"{what}: SCHED_FIFO not permitted (EPERM): SCHED_OTHER"
    except OSError as exc:
        return f"{what}: SCHED_FIFO refused ({exc})"
    return f"{what}: SCHED_FIFO {priority}"


def notifier_threads(notifier: object) -> list[int]:
    """The native thread IDs of a python-can ``Notifier``'s reader threads, or of a
    :class:`hil.transport.socketcand_reader.SocketcandReader` (none when unknown)."""
    readers = getattr(notifier, "threads", None) or getattr(notifier, "_readers", []) or []
    return [t.native_id for t in readers if isinstance(t, threading.Thread) and t.native_id]
