"""The receiving thread of a canopen network, bounded in how long it takes to stop.

canopen's :class:`canopen.Network` reads its bus in a python-can ``Notifier`` thread whose
``recv`` waits up to ``Network.NOTIFIER_CYCLE`` (1 s by default) between checks for a stop, so
every close of a bus that has gone quiet (the other side already stopped) waits up to a second.
:func:`connect` sets that wait to :data:`RECV_CYCLE_S` first: a stop takes at most that long, and
an idle thread wakes 20 times a second (no frame is delayed by it: a frame ends the wait).
"""

from __future__ import annotations

from typing import Any

#: the longest wait of the network's receiving thread between two checks for a stop (s)
RECV_CYCLE_S = 0.05


def connect(network: Any) -> None:
    """``network.connect()`` with its receiving thread's wait set to :data:`RECV_CYCLE_S`."""
    network.NOTIFIER_CYCLE = RECV_CYCLE_S
    network.connect()


__all__ = ["RECV_CYCLE_S", "connect"]
