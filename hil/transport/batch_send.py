"""One call for a cycle's CAN frames: on python-can's ``socketcand`` bus all frames in one socket
write (several ``< send >`` commands in one TCP segment, as socketcand takes them), on a hub of
this process (:class:`hil.transport.local_bus.LocalHubBus`) in one call of its router, on any other
bus one ``bus.send`` per frame with a reused message object (python-can buses copy or pack the
message when sent).

``batch_sender(bus, lock)`` returns ``send(frames)``: ``frames`` a sequence of ``(can_id, data)``
(11-bit identifiers, data of at most 8 bytes); ``lock``: a lock other senders on the bus hold too
(canopen's ``Network.send_lock``), or None.
"""

from __future__ import annotations

import threading
from typing import Callable, Sequence

import can

Frames = Sequence[tuple[int, bytes]]

#: socketcand's ``< send ID DLC B0 B1 ... >`` per DLC, byte for byte as python-can writes them
#: (bytes in hex without padding; no data: two spaces before ``>``)
_SEND_FORMATS = tuple(f"< send %03X {n:X} " + " ".join(["%x"] * n) + " >" for n in range(9))


def socketcand_commands(frames: Frames) -> bytes:
    """The socketcand ``< send >`` commands of ``frames``, concatenated (ASCII)."""
    fmt = _SEND_FORMATS
    return "".join(fmt[len(d)] % (cid & 0x7FF, *d) for cid, d in frames).encode("ascii")


def batch_sender(bus: can.BusABC, lock: threading.Lock | None = None) -> Callable[[Frames], None]:
    """``send(frames)`` for this bus (see the module docstring)."""
    lock = lock or threading.Lock()
    send_frames = getattr(bus, "send_frames", None)
    if callable(send_frames):  # a bus that takes them in one call (the hub of this process)
        return send_frames
    tcp_send = getattr(bus, "_tcp_send", None) if type(bus).__name__ == "SocketCanDaemonBus" else None
    sock_send = None
    if tcp_send is not None:
        sock = getattr(bus, "_SocketCanDaemonBus__socket", None)
        if sock is not None and not getattr(bus, "_SocketCanDaemonBus__tcp_tune", False):
            sock_send = sock.sendall

        def send(frames: Frames) -> None:
            data = socketcand_commands(frames)
            with lock:
                if sock_send is not None:
                    sock_send(data)
                else:
                    tcp_send(data.decode("ascii"))  # python-can's own write (TCP_QUICKACK after it)
        return send

    msg = can.Message(is_extended_id=False, data=bytes(8))
    bus_send = bus.send

    def send(frames: Frames) -> None:
        with lock:
            for cid, d in frames:
                msg.arbitration_id = cid
                msg.data = d
                msg.dlc = len(d)
                bus_send(msg)
    return send
