"""The receiving thread of a canopen network on python-can's ``socketcand`` bus, without a
``can.Message`` per frame.

python-can's ``Notifier`` over its socketcand client costs about 20 µs a frame on this kind of
machine: a ``select`` and a ``recv`` of at most 1 KiB per call, the element parsed into a
``can.Message``, the software filters, the Notifier's dispatch. A lockstep cycle of the cabinet
carries 16 frames through two such readers, all on the cycle's critical path.
:class:`SocketcandReader` takes the bus's socket after python-can's handshake and reads it itself:
one ``poll`` and one ``recv`` per TCP segment, every complete ``< frame ID SECS.USECS DATA >`` of
the segment parsed in one pass, and each standard data frame handed to a listener's
``on_frame(can_id, data, timestamp)`` where the listener has one (the master's cyclic dispatch,
the cabinet's canopen feed); a listener without it gets a ``can.Message`` as from a Notifier.
Extended frames and socketcand's ``< error ... >`` frames always come as ``can.Message``.

The dispatching half, :class:`FrameDispatcher` (no thread; fed socketcand elements with
``feed`` or parsed frames with ``feed_frames``), also serves the bus on a hub of this process
(:mod:`hil.transport.local_bus`). Either stands in for the Notifier where canopen keeps it
(``network.notifier``): ``stop(timeout)`` (which also calls each listener's ``stop``, as the
Notifier does), ``add_listener``, ``remove_listener``, ``exception`` (a failed read, which canopen
raises at the next send), ``threads``. The bus's filters (``can_filters``) are applied as python-can
applies them. The bus stays python-can's for sending (canopen's SDO, NMT, heartbeats; the cycle's
frames through :mod:`hil.transport.batch_send`). A server that closes the connection ends the
reading (logged once, ``closed_why``); nothing is sent to the listeners then, so the link's own
supervision (stale TPDOs, heartbeats) reports it, as with a python-can bus.
"""

from __future__ import annotations

import logging
import select
import socket
import threading
from typing import Any, Callable, Iterable, Sequence

import can

from hil.transport.socketcand_tap import parse_elements

log = logging.getLogger("robot_hil.transport")

__all__ = ["STOP_WAIT_S", "FrameDispatcher", "SocketcandReader", "socketcand_socket"]

#: the longest run of bytes without a complete element kept for the next segment
_MAX_PENDING = 4096
_QUICKACK = getattr(socket, "TCP_QUICKACK", None)
#: how long a stop request waits to be seen by the reading thread (s)
STOP_WAIT_S = 0.05
_POLL_MS = round(STOP_WAIT_S * 1000)


def socketcand_socket(bus: Any) -> socket.socket | None:
    """The TCP socket of a python-can ``socketcand`` bus, None for any other bus."""
    if type(bus).__name__ != "SocketCanDaemonBus":
        return None
    sock = getattr(bus, "_SocketCanDaemonBus__socket", None)
    return sock if isinstance(sock, socket.socket) else None


def _filter_test(filters: Sequence[dict] | None) -> Callable[[int, bool], bool] | None:
    """python-can's filter rule on (ID, extended): passes when any filter matches; None: all pass."""
    if not filters:
        return None
    rules = tuple((int(f["can_id"]), int(f["can_mask"]), f.get("extended")) for f in filters)

    def passes(cid: int, ext: bool) -> bool:
        for fid, mask, want_ext in rules:
            if (want_ext is None or want_ext == ext) and not (cid ^ fid) & mask:
                return True
        return False
    return passes


def _passes_all_standard(filters: Sequence[dict] | None) -> bool:
    """True when python-can's filter rule lets every 11-bit frame through."""
    return not filters or any(int(f["can_mask"]) == 0 and f.get("extended") in (None, False) for f in filters)


class FrameDispatcher:
    """The listeners of a bus fed with socketcand elements (``feed``), and python-can's
    ``Notifier`` interface (see the module doc); no thread of its own."""

    def __init__(self, bus: can.BusABC, listeners: Iterable[Any]) -> None:
        self.bus = bus
        self.listeners: list[Any] = list(listeners)
        self.exception: Exception | None = None  # a failed read, as the Notifier keeps it (canopen's check)
        self.frames = 0  # frames received (after the filters)
        self.malformed = 0  # elements that are neither a frame nor a known reply
        self.threads: list[threading.Thread] = []
        filters = getattr(bus, "_filters", None)
        self._passes = _filter_test(filters)
        self._all_standard = _passes_all_standard(filters)  # no 11-bit frame is filtered out
        self._lock = threading.Lock()
        self._stopped = False
        self._fast: list[Callable] = []
        self._slow: list[Any] = []
        self._bind()

    def _bind(self) -> None:
        self._fast = [ls.on_frame for ls in self.listeners if callable(getattr(ls, "on_frame", None))]
        self._slow = [ls for ls in self.listeners if not callable(getattr(ls, "on_frame", None))]

    def add_listener(self, listener: Any) -> None:
        with self._lock:
            self.listeners.append(listener)
            self._bind()

    def remove_listener(self, listener: Any) -> None:
        with self._lock:
            self.listeners.remove(listener)
            self._bind()

    def stop(self, timeout: float = 5.0) -> None:
        """No more frames to the listeners; each listener's ``stop`` called (as the Notifier
        does, on every call)."""
        self._stopped = True
        for listener in self.listeners:
            if hasattr(listener, "stop"):
                listener.stop()

    @property
    def stopped(self) -> bool:
        return self._stopped

    def feed(self, raw: bytes) -> None:
        """Whole socketcand elements (``< frame ... >`` and others) to the listeners."""
        if not self._stopped:
            with self._lock:
                self._elements(raw)

    def feed_frames(self, frames: Iterable[tuple[int, bool, float, Any]]) -> None:
        """Data frames ``(ID, extended, time stamp s, data)`` to the listeners (a hub of this
        process, :meth:`hil.transport.canhub.CanHub.attach`)."""
        if self._stopped:
            return
        with self._lock:
            self._frames_in(frames)

    def _frames_in(self, frames: Iterable[tuple[int, bool, float, Any]]) -> None:
        """:meth:`feed_frames` under the lock."""
        frame, fast = self._frame, self._fast
        if self._slow or len(fast) != 1 or not self._all_standard:
            for cid, ext, stamp, data in frames:
                frame(cid, ext, data, stamp)
            return
        on_frame = fast[0]  # the common case, in one loop: one listener, every 11-bit frame passes
        for cid, ext, stamp, data in frames:
            if ext or len(data) > 8:
                frame(cid, ext, data, stamp)
                continue
            self.frames += 1
            try:
                on_frame(cid, data, stamp)
            except Exception as exc:  # as canopen's listeners: one bad callback must not end reading
                log.error("socketcand reader: a listener failed: %s", exc)

    def _elements(self, raw: bytes) -> None:
        """Whole elements (:func:`hil.transport.socketcand_tap.parse_elements`) to the
        listeners, in order: the data frames in one pass, an error frame where it came."""
        frames, errors, bad = parse_elements(raw)
        for body in bad:
            self._bad(body)
        done = 0
        for before, cid, stamp in errors:
            if self._passes is None or self._passes(cid & 0x1FFFFFFF, False):
                self._frames_in(frames[done:before])
                done = before
                self._dispatch_message(can.Message(timestamp=stamp, arbitration_id=cid & 0x1FFFFFFF, is_error_frame=True,
                                                   data=bytearray(1), is_rx=True, channel=self.bus.channel), every=True)
        self._frames_in(frames[done:] if done else frames)

    def _frame(self, cid: int, ext: bool, data: Any, stamp: float) -> None:
        """One data frame: through the bus's filters to the listeners (``on_frame`` where a
        listener has it, else a ``can.Message``; an extended frame always as a message)."""
        if len(data) > 8 or self._passes is not None and not self._passes(cid, ext):
            return
        self.frames += 1
        if ext:
            self._dispatch_message(can.Message(timestamp=stamp, arbitration_id=cid, data=data,
                                               is_extended_id=True, is_rx=True, channel=self.bus.channel))
            return
        try:
            for on_frame in self._fast:
                on_frame(cid, data, stamp)
        except Exception as exc:  # as canopen's listeners: one bad callback must not end reading
            log.error("socketcand reader: a listener failed: %s", exc)
        if self._slow:
            self._dispatch_message(can.Message(timestamp=stamp, arbitration_id=cid, data=data,
                                               is_extended_id=False, is_rx=True, channel=self.bus.channel))

    def _dispatch_message(self, msg: can.Message, every: bool = False) -> None:
        """A message to the listeners without ``on_frame`` (``every``: to all of them)."""
        for listener in self.listeners if every or msg.is_extended_id else self._slow:
            try:
                listener(msg)
            except Exception as exc:  # as canopen's listeners: one bad callback must not end reading
                log.error("socketcand reader: a listener failed: %s", exc)

    def _bad(self, body: bytes) -> None:
        self.malformed += 1
        if self.malformed <= 5:
            log.warning("socketcand reader: element not understood: %r", bytes(body[:80]))


class SocketcandReader(FrameDispatcher):
    """A :class:`FrameDispatcher` fed by a thread reading ``bus``'s socket (python-can's
    socketcand bus, connected): see the module doc."""

    def __init__(self, bus: can.BusABC, listeners: Iterable[Any]) -> None:
        sock = socketcand_socket(bus)
        if sock is None:
            raise TypeError(f"SocketcandReader needs python-can's socketcand bus, got {type(bus).__name__}")
        super().__init__(bus, listeners)
        self.closed_why: str | None = None
        self._sock = sock
        self._tcp_tune = bool(getattr(bus, "_SocketCanDaemonBus__tcp_tune", False)) and _QUICKACK is not None
        # what python-can read past its handshake (normally nothing)
        self._pending = str(getattr(bus, "_SocketCanDaemonBus__receive_buffer", "")).encode("ascii", "replace")
        early = getattr(bus, "_SocketCanDaemonBus__message_buffer", None)
        self._early: list[can.Message] = list(early) if early else []
        if early:
            early.clear()
        self._thread = threading.Thread(target=self._run, name="can-socketcand-reader", daemon=True)
        self.threads = [self._thread]

    def start(self) -> "SocketcandReader":
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop reading (within :data:`STOP_WAIT_S`) and call each listener's ``stop``."""
        self._stopped = True
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        super().stop(timeout)

    def _run(self) -> None:
        sock = self._sock
        poller = select.poll()
        poller.register(sock, select.POLLIN)
        poll, recv, fd = poller.poll, sock.recv, sock.fileno()
        quickack = self._tcp_tune
        with self._lock:
            for msg in self._early:  # as any frame: data frames through the filters
                if msg.is_error_frame:
                    self._dispatch_message(msg, every=True)
                else:
                    self._frame(msg.arbitration_id, msg.is_extended_id, msg.data, msg.timestamp)
        self._early = []
        pending = self._pending
        while not self._stopped:
            try:
                if not poll(_POLL_MS):
                    continue
                data = recv(1 << 16)
            except OSError as exc:
                if not self._stopped:
                    self.exception = can.CanOperationError(f"Failed to receive: {exc}")
                    self._closed(str(exc))
                return
            if not data:
                self._closed("the server closed the connection")
                return
            if quickack:
                try:
                    sock.setsockopt(socket.IPPROTO_TCP, _QUICKACK, 1)
                except OSError:
                    pass
            pending = pending + data if pending else data
            cut = pending.rfind(b">") + 1
            if cut:
                self.feed(pending[:cut])
                pending = pending[cut:]
            if len(pending) > _MAX_PENDING:
                log.warning("socketcand reader (fd %d): %d bytes without a complete element; discarded",
                            fd, len(pending))
                pending = b""

    def _closed(self, why: str) -> None:
        self.closed_why = why
        log.warning("socketcand reader: %s; no further frames are received", why)
