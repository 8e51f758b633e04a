"""The receiving thread of a canopen network: bounded in how long it takes to stop, and on
python-can's ``socketcand`` bus one that reads frames without a ``can.Message`` each.

canopen's :class:`canopen.Network` reads its bus in a python-can ``Notifier`` thread whose
``recv`` waits up to ``Network.NOTIFIER_CYCLE`` (1 s by default) between checks for a stop, so
every close of a bus that has gone quiet (the other side already stopped) waits up to a second.
:func:`connect` sets that wait to :data:`RECV_CYCLE_S` first: a stop takes at most that long, and
an idle thread wakes 20 times a second (no frame is delayed by it: a frame ends the wait). On a
socketcand bus (the loopback hub, socketcand itself) the network's notifier is a
:class:`hil.transport.socketcand_reader.SocketcandReader` instead: the same listeners, the same
stop, a fraction of the cost per frame; on a hub of this process
(:class:`hil.transport.local_bus.LocalHubBus`) no thread at all: the hub's routing calls the
listeners.
"""

from __future__ import annotations

from typing import Any

from hil.transport.socketcand_reader import STOP_WAIT_S, SocketcandReader, socketcand_socket

#: the longest wait of the network's receiving thread between two checks for a stop (s)
RECV_CYCLE_S = STOP_WAIT_S


def connect(network: Any) -> None:
    """Start ``network``'s receiving thread on its bus (opened already): see the module doc."""
    from hil.transport.local_bus import LocalHubBus

    network.NOTIFIER_CYCLE = RECV_CYCLE_S
    if isinstance(network.bus, LocalHubBus):
        network.notifier = network.bus.dispatch_to(network.listeners)
    elif network.bus is not None and socketcand_socket(network.bus) is not None:
        network.notifier = SocketcandReader(network.bus, network.listeners).start()
    else:
        network.connect()


__all__ = ["RECV_CYCLE_S", "connect"]
