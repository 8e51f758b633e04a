"""A python-can bus on a CAN hub that runs in this process, without TCP.

A lockstep bench over the loopback hub runs the hub in a thread of the bench's own process
(:func:`hil.emulator.launch.ensure_hub`). Its CANopen master and its bus monitor would still
reach it over TCP: every cycle's frames cross the loopback twice more, and two more threads of
the same process wake to read them. :func:`open_bus` gives them the hub directly instead: a
:class:`LocalHubBus` is an in-process client of that hub (:meth:`hil.transport.canhub.CanHub.attach`)
with python-can's bus interface. What it sends reaches every other client (TCP ones in their
sockets) before ``send`` returns; what the hub routes to it arrives on the routing thread, as
frames, and goes to the listeners of
:func:`hil.transport.bus_thread.connect` at once (no reader thread, no ``can.Message`` per frame
where the listener takes frames; the hub hands them over parsed), or else into a queue for
``recv`` (python-can's ``Notifier``).
Everything else — the other processes, real time (its hub runs in a process of its own), any
other interface — opens ``can.Bus`` as configured.
"""

from __future__ import annotations

import queue
from typing import Any, Mapping, Sequence

import can

from hil.transport.canhub import CanHub, CanHubError, in_process_hub
from hil.transport.socketcand_reader import FrameDispatcher

__all__ = ["LocalHubBus", "open_bus"]

#: frames a LocalHubBus without a dispatcher keeps for ``recv`` before it drops the oldest
QUEUE_FRAMES = 1 << 16


def open_bus(can_kwargs: Mapping[str, Any]) -> can.BusABC:
    """``can.Bus(**can_kwargs)``, or a :class:`LocalHubBus` where the kwargs name python-can's
    ``socketcand`` interface on a hub this process runs."""
    kw = dict(can_kwargs)
    if kw.get("interface") == "socketcand":
        hub = in_process_hub(kw.get("host", "127.0.0.1"), int(kw.get("port", 29536)))
        if hub is not None:
            return LocalHubBus(hub, str(kw.get("channel", "vcan0")), can_filters=kw.get("can_filters"))
    return can.Bus(**kw)


class LocalHubBus(can.BusABC):
    """python-can's bus interface on an in-process hub (see the module doc)."""

    def __init__(self, hub: CanHub, channel: str, can_filters: Any = None, **kwargs: Any) -> None:
        self.hub = hub
        self.channel = channel
        self.channel_info = f"in-process canhub {hub.host}:{hub.port} {channel}"
        self.dispatcher: FrameDispatcher | None = None
        self._queue: queue.Queue[can.Message] = queue.Queue(QUEUE_FRAMES)
        self._parser = FrameDispatcher(self, [self._queue_message])  # frames into the queue
        try:
            self._port = hub.attach(channel, on_frames=self._on_frames)
        except CanHubError as exc:
            raise can.CanInitializationError(str(exc)) from None
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)

    def dispatch_to(self, listeners: list[Any]) -> FrameDispatcher:
        """From now on the frames go to ``listeners`` on the routing thread (the network's
        notifier, :func:`hil.transport.bus_thread.connect`), not into the queue."""
        self.dispatcher = FrameDispatcher(self, listeners)
        return self.dispatcher

    def _on_frames(self, frames: list[tuple[int, bool, float, bytes]]) -> None:
        (self.dispatcher or self._parser).feed_frames(frames)

    def _queue_message(self, msg: can.Message) -> None:
        try:
            self._queue.put_nowait(msg)
        except queue.Full:  # nobody reads: the oldest goes, as a full receive queue drops
            try:
                self._queue.get_nowait()
            except queue.Empty:
                pass
            self._queue.put_nowait(msg)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_remote_frame or msg.is_fd or msg.is_error_frame:
            raise can.CanOperationError("socketcand's raw mode carries data frames only (no RTR, FD or error frames)")
        data = bytes(msg.data[:msg.dlc])
        if not msg.is_extended_id:
            try:
                self.send_frames([(msg.arbitration_id, data)])
            except ValueError as exc:
                raise can.CanOperationError(str(exc)) from None
            return
        if not 0 <= msg.arbitration_id <= 0x1FFFFFFF:
            raise can.CanOperationError(f"not a 29-bit CAN ID: 0x{msg.arbitration_id:X}")
        try:  # as python-can's socketcand client writes it
            self._port.send((f"< send {msg.arbitration_id:08X} {len(data):X} "
                             + "".join(f"{b:x} " for b in data) + ">").encode("ascii"))
        except CanHubError as exc:
            raise can.CanOperationError(str(exc)) from None

    def send_frames(self, frames: Sequence[tuple[int, bytes]]) -> None:
        """11-bit data frames ``(ID, data)`` in one call of the hub's router
        (:mod:`hil.transport.batch_send`; ValueError for another frame, before any is sent)."""
        try:
            self._port.send_frames(frames)
        except CanHubError as exc:
            raise can.CanOperationError(str(exc)) from None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        try:
            return self._queue.get(timeout=timeout), False
        except queue.Empty:
            return None, False

    def shutdown(self) -> None:
        self._port.shutdown()
        super().shutdown()
