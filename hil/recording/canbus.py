"""A passive CAN bus monitor (like ``candump``) feeding the recording's CAN bus-logging group.

:class:`CanMonitor` opens its own python-can connection to the bench's bus (the backend's
``can`` options, :meth:`hil.io.BackendABC.can_bus_config`): on ``virtual`` a second bus on the
same channel sees every other bus's frames, on the socketcand hub a second client, on
``socketcan`` a second socket; real drives the same. A python-can listener (the notifier's
thread) keeps each frame and its run time in a preallocated ring (a reference and a float
store, about 0.4 us: the loop shares the GIL with it), never blocking; a full ring drops the
frame and counts it (:attr:`CanMonitor.dropped`). The recording's writer thread drains the ring
(:meth:`CanMonitor.drain`), packing the frames into :func:`hil.recording.mf4.can_frame_dtype`
records (about 1 us a frame) for the file's CAN group.

Time stamps: ``clock(receive_time_s)`` maps the frame's python-can time stamp (s, wall clock)
onto the run's time base (s); the bench gives, in real time, the receive time on the loop's time
axis and, in virtual time, the time of the bench slot current at receipt (see :mod:`hil.bench`).
Error and remote frames are not logged (data frames only).
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import numpy as np

from hil.recording.mf4 import can_frame_dtype

__all__ = ["CanMonitor", "bus_label"]


def bus_label(config: Mapping[str, Any]) -> str:
    """A short name of the bus (the CAN group's acquisition source), e.g. ``virtual robot-hil``."""
    where = config.get("channel", "")
    if config.get("interface") == "socketcand":
        where = f"{config.get('host', '')}:{config.get('port', '')} {where}".strip()
    return f"{config.get('interface', 'can')} {where}".strip()


class CanMonitor:
    """Log every data frame on a CAN bus into a ring (see the module doc).

    Args:
        config: kwargs for ``can.Bus`` (the backend's ``can`` options).
        clock: maps a frame's receive time stamp (s) to the run's time (s).
        capacity: frames the ring holds (how far the writer may fall behind).
    """

    def __init__(self, config: Mapping[str, Any], clock: Callable[[float], float], *,
                 capacity: int = 1 << 16) -> None:
        self.config = dict(config)
        self.data_bytes = 64 if self.config.get("fd") else 8
        self.clock = clock
        self.capacity = int(capacity)
        self._dtype = can_frame_dtype(self.data_bytes)
        # the listener stores the frame object and its run time only (cheap: the loop shares
        # the GIL with it); the writer thread packs them into records
        self._msgs: list[Any] = [None] * self.capacity
        self._t = np.zeros(self.capacity, dtype=np.float64)
        self._head = 0       # frames pushed (listener thread only)
        self._tail = 0       # frames drained (writer thread only)
        self.dropped = 0     # listener thread only
        self._bus: Any = None
        self._notifier: Any = None

    @property
    def label(self) -> str:
        """The bus's short name (the CAN group's acquisition source, :func:`bus_label`)."""
        return bus_label(self.config)

    @property
    def received(self) -> int:
        """Frames logged so far (dropped ones not counted)."""
        return self._head

    def start(self) -> "CanMonitor":
        """Open the monitor's own connection to the bus and start listening."""
        import can

        self._bus = can.Bus(**self.config)
        self._notifier = can.Notifier(self._bus, [self.on_message_received], timeout=0.05)
        return self

    # ------------------------------------------------------------------ listener thread
    def on_message_received(self, msg: Any) -> None:
        """Keep one frame in the ring (a python-can listener callback)."""
        head = self._head
        if head - self._tail >= self.capacity:
            self.dropped += 1
            return
        i = head % self.capacity
        self._t[i] = self.clock(msg.timestamp)
        self._msgs[i] = msg
        self._head = head + 1

    # ------------------------------------------------------------------ writer thread
    def drain(self) -> np.ndarray:
        """The data frames received since the last drain as :func:`~hil.recording.mf4.can_frame_dtype`
        records, oldest first (error and remote frames left out)."""
        tail, head = self._tail, self._head
        idx = np.arange(tail, head) % self.capacity
        msgs = [self._msgs[i] for i in idx]
        t = self._t[idx]
        for i in idx:
            self._msgs[i] = None
        self._tail = head
        keep = [k for k, m in enumerate(msgs) if not (m.is_error_frame or m.is_remote_frame)]
        if len(keep) != len(msgs):
            msgs, t = [msgs[k] for k in keep], t[keep]
        n = len(msgs)
        out = np.zeros(n, dtype=self._dtype)
        if n == 0:
            return out
        w = self.data_bytes
        out["t"] = t
        out["bus"] = 1
        out["id"] = np.fromiter((m.arbitration_id for m in msgs), np.uint32, n)
        out["ide"] = np.fromiter((m.is_extended_id for m in msgs), np.uint8, n)
        out["dlc"] = np.fromiter((m.dlc for m in msgs), np.uint8, n)
        out["len"] = np.fromiter((min(len(m.data), w) for m in msgs), np.uint8, n)
        out["dir"] = np.fromiter((not m.is_rx for m in msgs), np.uint8, n)
        raw = b"".join(bytes(m.data[:w]).ljust(w, b"\0") for m in msgs)
        out["data"] = np.frombuffer(raw, dtype=np.uint8).reshape(n, w)
        return out

    def stop(self) -> None:
        """Stop listening and close the monitor's connection (idempotent)."""
        if self._notifier is not None:
            self._notifier.stop()
            self._notifier = None
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None
