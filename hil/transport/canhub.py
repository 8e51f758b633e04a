"""A loopback CAN hub speaking the socketcand protocol (raw mode).

Where the kernel has no SocketCAN (no ``vcan``), the processes of the bench — the virtual servo
cabinet, the controller — and any python-can tool meet on this hub through python-can's own
``socketcand`` interface::

    hub = CanHub(port=0).start()                  # or: robot-hil canhub
    bus = can.Bus(**bus_config(hub))              # interface="socketcand", tcp_tune=True, ...

It is a single-threaded ``selectors`` (epoll) TCP server; one TCP connection is one CAN
socket on one channel. Channels are independent buses named by the client (any name).

Wire format (matched to socketcand's ``doc/protocol.md`` and to python-can 4.6's client,
``can/interfaces/socketcand/socketcand.py``)
---------------------------------------------------------------------------------------------
- On connect the hub sends ``< hi >`` alone in one TCP write. The client answers
  ``< open CHANNEL >`` → ``< ok >``, then ``< rawmode >`` → ``< ok >``. python-can reads each
  reply with a single ``recv`` and compares the exact string, so every reply is one write and
  nothing else is sent before the client asked for the next step (see *join hold* below).
- Client → hub: ``< send ID DLC B0 B1 ... >``. ``ID`` is hex: 1..3 digits = 11-bit standard
  (≤ 0x7FF), exactly 8 digits = 29-bit extended (≤ 0x1FFFFFFF) — python-can sends ``%03X`` or
  ``%08X``, socketcand decides "extended" by the 8-digit length as well. ``DLC`` is 0..8
  (python-can writes it with ``%X``, socketcand reads decimal; identical for 0..8). Each data
  byte is 1..2 hex digits (python-can sends ``%x``, unpadded); exactly ``DLC`` of them.
- Hub → other clients on the channel: ``< frame ID SECS.USECS DATA >`` with ``ID`` as ``%03X``
  or ``%08X`` (python-can decides extended by ``len(ID) != 3``), ``SECS.USECS`` the
  ``time.time()`` of the TCP read that carried the frame into the hub, ``DATA`` contiguous
  upper-case hex followed by one space — also for DLC 0 (``< frame 080 1.000000  >``), because
  python-can splits on single spaces and needs the empty third field.
- The sender does not receive its own frames: SocketCAN's default (loopback on, so every
  *other* socket sees the frame; ``recv_own_msgs`` off). python-can's socketcand client has
  no way to ask for them. A third client on another channel sees nothing.
- ``< echo >`` is answered with ``< echo >``; ``< bcmmode >`` leaves raw mode (the client then
  receives nothing; BCM jobs/filters are not implemented); ``< send >`` is accepted in BCM mode
  too, as socketcand does. No CAN FD (``< fdsend >``), no RTR (``< sendrtr >``): python-can's
  client cannot receive them through socketcand anyway. They are counted as ``unsupported``.
- Malformed input is counted and logged at WARNING (first few per client); the hub never
  answers it in raw mode, because python-can would try to parse an ``< error ... >`` reply as
  an error frame and raise. The stream resynchronises at the next ``<``; an element that grows
  past 256 bytes without ``>`` (nothing left to resynchronise on) drops the client.

Latency: TCP_NODELAY on every socket, TCP_QUICKACK after every read (so even clients without
``tcp_tune`` are acknowledged at once), 64 KiB reads parsed for all complete elements, and one
``send()`` per receiver per read — frames that arrived together leave together, nothing waits
for more data. Slow receivers are buffered up to ``max_backlog_bytes`` each; beyond that
frames to them are dropped and counted (``overruns``), as a full SocketCAN receive queue would.

Join hold: python-can's handshake does a single ``recv`` for the ``< ok >`` of ``rawmode``; a
frame forwarded right behind it could land in the same ``recv`` and break the handshake. So
frames for a client that just entered raw mode are held (not dropped) until it sends anything
or ``join_grace_s`` (default 0.5 s: a loaded 2-core machine delayed that ``recv`` past 0.1 s) has
passed, then delivered in order.

In-process clients: a client in the hub's own process joins without TCP (:meth:`CanHub.attach`,
a :class:`LocalPort`; python-can's bus interface on it: :mod:`hil.transport.local_bus`). It is
routed to and from exactly as a TCP client in raw mode, under the hub's lock, on the thread that
routes: it is handed whole ``< frame >`` elements, or parsed :data:`Frame` tuples. A thread that
waits for what the hub routes can serve the hub meanwhile (:meth:`CanHub.serve_until`: a
lockstep bench's loop waiting for a cycle's answers); the hub's own thread steps aside for it.
A read of whole ``send`` commands of 11-bit IDs seen before is forwarded in one pass; anything
else is checked element by element as described above.

CLI: ``robot-hil canhub [--host 127.0.0.1] [--port 29536] [--allow-remote]`` (``main(argv)``);
``python tools/bench_canhub.py`` measures the cross-process 13-frame cycle.
"""

from __future__ import annotations

import argparse
import errno
import ipaddress
import logging
import queue
import re
import selectors
import socket
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Collection, Sequence
from controller.errors import RunError
from hil.transport.stop_request import StopRequest

__all__ = [
    "DEFAULT_CHANNEL",
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "Frame",
    "CanHub",
    "CanHubError",
    "HubStats",
    "LocalPort",
    "bus_config",
    "in_process_hub",
    "line_reader",
    "main",
    "quiet_socketcand_logger",
]

log = logging.getLogger(__name__)

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 29536  # socketcand's default port
DEFAULT_CHANNEL = "vcan0"

_RECV_SIZE = 65536
#: how long after the last :meth:`CanHub.serve_until` the hub's own thread serves again (s)
PUMP_PARK_S = 0.005
_MAX_ELEMENT = 256  # bytes of one "< ... >" before the stream counts as lost
_LOGGED_MALFORMED_PER_CLIENT = 5
_QUICKACK = getattr(socket, "TCP_QUICKACK", None)

#: a complete element: a ``send`` command (groups: ID, DLC, data bytes) or any other (no group)
_ELEMENT_RE = re.compile(rb"<\s*send\s+([0-9A-Fa-f]{1,8})\s+([0-9A-Fa-f]{1,2})((?:\s+[0-9A-Fa-f]{1,2})*)\s*>"
                         rb"|<[^<>]*>")
#: a read that holds whole ``send`` commands of 11-bit frames only, and one of them (the fast path)
_SEND_RUN = re.compile(rb"(?:<\s*send\s+[0-9A-Fa-f]{1,3}\s+[0-8](?:\s+[0-9A-Fa-f]{1,2})*\s*>)+")
_SEND_ONE = re.compile(rb"<\s*send\s+([0-9A-Fa-f]{1,3})\s+([0-8])((?:\s+[0-9A-Fa-f]{1,2})*)\s*>")
#: a data byte as a client writes it (1-2 hex digits, either case) -> as the hub sends it
_HEX_DIGITS = "0123456789abcdefABCDEF"
_HEX_BYTE = {t.encode("ascii"): b"%02X" % int(t, 16)
             for t in [*_HEX_DIGITS, *(a + b for a in _HEX_DIGITS for b in _HEX_DIGITS)]}
#: a standard ID as a client writes it -> (its value, as the hub sends it) (filled as IDs are seen)
_STANDARD_IDS: dict[bytes, tuple[int, bytes]] = {}
_MAX_CACHED_IDS = 1 << 14
_CHANNEL_RE = re.compile(r"[\x21-\x3b\x3d\x3f-\x7e]+")  # printable ASCII, no '<' '>' or space
_UNSUPPORTED = frozenset({b"fdsend", b"sendrtr", b"add", b"update", b"delete", b"filter",
                          b"muxfilter", b"subscribe", b"unsubscribe", b"controlmode",
                          b"statistics", b"isotpmode", b"isotpconf", b"sendpdu"})

_NO_BUS, _BCM, _RAW = "no-bus", "bcm", "raw"


#: a frame as an in-process client takes it: (ID, extended, time.time() of its routing, data), as
#: :func:`hil.transport.socketcand_tap.parse_frames` reads it from the wire
Frame = tuple[int, bool, float, bytes]


class CanHubError(OSError, RunError):
    """The hub cannot start: port in use, refused address, ..."""


@dataclass(frozen=True)
class HubStats:
    """A snapshot of the hub's counters (since ``start()``).

    ``frames_received``: valid ``send`` commands from clients; ``frames_forwarded``: frame
    deliveries (one per receiving client); ``clients``: connected now; ``clients_total``:
    accepted since start; ``malformed``: elements or junk that could not be parsed;
    ``unsupported``: valid socketcand commands the hub does not implement; ``rejected``:
    connections refused (too many clients, unknown channel); ``dropped``: clients disconnected
    because their stream could not be resynchronised; ``overruns``: frames not delivered to a
    receiver whose backlog was full.
    """

    frames_received: int = 0
    frames_forwarded: int = 0
    clients: int = 0
    clients_total: int = 0
    malformed: int = 0
    unsupported: int = 0
    rejected: int = 0
    dropped: int = 0
    overruns: int = 0

    def summary(self) -> str:
        """One line for humans."""
        return (f"{self.frames_received} frames in, {self.frames_forwarded} delivered, "
                f"{self.clients_total} clients served ({self.clients} connected), "
                f"{self.malformed} malformed, {self.unsupported} unsupported, "
                f"{self.rejected} rejected, {self.dropped} dropped, {self.overruns} overruns")


class _Client:
    """State of one TCP connection (one CAN socket on one channel)."""

    __slots__ = ("sock", "name", "state", "channel", "inbuf", "outbuf", "held", "held_bytes",
                 "hold_until", "malformed", "overrun", "closed", "local", "frames")

    def __init__(self, sock: socket.socket | None, name: str,
                 local: Callable[[float, bytes], None] | None = None,
                 frames: Callable[[list[Frame]], None] | None = None) -> None:
        self.sock = sock
        # a client in the hub's process (LocalPort): called with what it is sent, as bytes
        # (``local``) or as frames (``frames``)
        self.local = local
        self.frames = frames
        self.name = name
        self.state = _NO_BUS
        self.channel: str | None = None
        self.inbuf = b""
        self.outbuf = bytearray()
        self.held: list[bytes] | None = None
        self.held_bytes = 0
        self.hold_until = 0.0
        self.malformed = 0
        self.overrun = False
        self.closed = False


def _tune(sock: socket.socket) -> None:
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


def _resolve_ipv4(host: str) -> str:
    try:
        return str(ipaddress.IPv4Address(host))
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise CanHubError(f"cannot resolve host {host!r} to an IPv4 address: {exc}") from exc
    return str(infos[0][4][0])


class CanHub:
    """socketcand-protocol CAN hub on ``host:port`` (TCP, IPv4).

    ``port=0`` picks a free port; read :attr:`port` after :meth:`start`. ``channels``: names
    clients may open (``None``: any name). ``max_clients``: further connections get
    ``< error too many clients >`` and are closed. ``allow_remote``: permit a non-loopback
    ``host``. ``join_grace_s`` [s]: how long frames are held for a client that just entered raw
    mode (see module docstring). ``max_backlog_bytes``: per-receiver limit of the hub's own
    buffer for a receiver that does not keep up. ``sndbuf_bytes``: ``SO_SNDBUF`` of each client
    socket (``None``: the kernel's autotuning, up to ``net.ipv4.tcp_wmem`` max, 4 MiB here).
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *,
                 channels: Collection[str] | None = None, max_clients: int = 32,
                 allow_remote: bool = False, join_grace_s: float = 0.5,
                 max_backlog_bytes: int = 1 << 20, sndbuf_bytes: int | None = None) -> None:
        if not 0 <= int(port) <= 65535:
            raise ValueError(f"port must be 0..65535, got {port}")
        if max_clients < 1:
            raise ValueError(f"max_clients must be >= 1, got {max_clients}")
        self.host = host
        self.port = int(port)
        self.channels = None if channels is None else frozenset(channels)
        self.max_clients = int(max_clients)
        self.allow_remote = allow_remote
        self.join_grace_s = float(join_grace_s)
        self.max_backlog_bytes = int(max_backlog_bytes)
        self.sndbuf_bytes = None if sndbuf_bytes is None else int(sndbuf_bytes)
        self._sel: selectors.BaseSelector | None = None
        self._lsock: socket.socket | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._done = threading.Event()  # set by the server thread when it ends
        self._stopping = False
        self._clients: set[_Client] = set()
        self._lock = threading.RLock()  # the hub's state: its thread and LocalPort senders
        self._where: tuple[str, int] | None = None  # (address, port) while registered in _IN_PROCESS
        self._frame_rx: dict[str, int] = {}  # per channel: in-process clients that take frames
        # serve_until: one thread at a time selects; the hub's thread steps aside for a pump
        self._turn = threading.Condition()
        self._selecting = False  # the hub's thread is in select() (under _turn)
        self._pumping = 0  # pumps active or waiting for their turn (under _turn)
        self._pump_end = -PUMP_PARK_S  # time.monotonic() at the end of the last pump
        self._pump_lock = threading.Lock()
        self._now = 0.0  # time.time() of the routing in progress (to the µs of the frames' stamp)
        self._listeners: dict[str, list[_Client]] = {}  # raw-mode clients per channel
        self._holding: set[_Client] = set()
        self._started_at = 0.0
        self.error: BaseException | None = None  # set if the server thread died
        self._reset_counters()

    # -------------------------------------------------------------------- lifecycle
    def _reset_counters(self) -> None:
        self._n_rx = self._n_fwd = self._n_total = self._n_malformed = 0
        self._n_unsupported = self._n_rejected = self._n_dropped = self._n_overruns = 0

    def start(self) -> "CanHub":
        """Bind, listen and serve in a daemon thread. Raises :class:`CanHubError` when the
        address is refused (non-loopback without ``allow_remote``) or the port is in use."""
        if self._thread is not None:
            raise RuntimeError("CanHub already started")
        addr = _resolve_ipv4(self.host)
        if not ipaddress.IPv4Address(addr).is_loopback and not self.allow_remote:
            raise CanHubError(f"refusing to listen on non-loopback address {self.host} "
                              f"({addr}): the hub has no authentication; pass "
                              "allow_remote=True (CLI: --allow-remote) to do it anyway")
        lsock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            lsock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            lsock.bind((addr, self.port))
            lsock.listen(64)
        except OSError as exc:
            lsock.close()
            if exc.errno == errno.EADDRINUSE:
                raise CanHubError(
                    exc.errno, f"cannot listen on {addr}:{self.port}: address already in use "
                    "(another canhub or socketcand running? choose another port, or port 0 "
                    "for any free one)") from exc
            raise CanHubError(exc.errno, f"cannot listen on {addr}:{self.port}: "
                              f"{exc.strerror or exc}") from exc
        lsock.setblocking(False)
        self.port = lsock.getsockname()[1]
        self._lsock = lsock
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._sel = selectors.DefaultSelector()
        self._sel.register(lsock, selectors.EVENT_READ, "listen")
        self._sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self._stopping = False
        self._done.clear()
        self._reset_counters()
        self._started_at = time.monotonic()
        self._thread = threading.Thread(target=self._serve, name=f"canhub:{self.port}",
                                        daemon=True)
        self._thread.start()
        self._where = (addr, self.port)
        _IN_PROCESS[self._where] = self
        log.info("canhub listening on %s:%d", addr, self.port)
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop serving, close every connection. Idempotent."""
        thread = self._thread
        if thread is None:
            return
        if self._where is not None and _IN_PROCESS.get(self._where) is self:
            del _IN_PROCESS[self._where]
        self._where = None
        self._stopping = True
        try:
            assert self._wake_w is not None
            self._wake_w.send(b"x")
        except OSError:
            pass
        with self._turn:
            self._turn.notify_all()
        # Wait on an Event, not on join() alone: on CPython 3.11 a KeyboardInterrupt inside
        # Thread.join() of a live thread marks it stopped while it still runs (bpo-45274).
        if not self._done.wait(timeout):
            log.error("canhub thread did not stop within %.1f s", timeout)
            return
        thread.join(timeout)
        self._thread = None
        with self._pump_lock, self._lock:  # no pump selects on what is closed now
            for c in list(self._clients):
                self._close(c, "hub stopped", count=False)
        for s in (self._lsock, self._wake_r, self._wake_w):
            if s is not None:
                s.close()
        if self._sel is not None:
            self._sel.close()
        self._lsock = self._wake_r = self._wake_w = None
        self._sel = None

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the server thread ends (True) or ``timeout`` [s] passes (False).
        Safe to interrupt with Ctrl-C."""
        if self._thread is None:
            return True
        return self._done.wait(timeout)

    @property
    def running(self) -> bool:
        """The server thread is serving."""
        return self._thread is not None and not self._done.is_set()

    @property
    def uptime_s(self) -> float:
        """Seconds since :meth:`start`."""
        return time.monotonic() - self._started_at if self._started_at else 0.0

    def __enter__(self) -> "CanHub":
        if self._thread is None:
            self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stats(self) -> HubStats:
        """Counters since :meth:`start` (a consistent-enough snapshot from any thread)."""
        return HubStats(frames_received=self._n_rx, frames_forwarded=self._n_fwd,
                        clients=len(self._clients), clients_total=self._n_total,
                        malformed=self._n_malformed, unsupported=self._n_unsupported,
                        rejected=self._n_rejected, dropped=self._n_dropped,
                        overruns=self._n_overruns)

    # -------------------------------------------------------------------- event loop
    def _serve(self) -> None:
        sel = self._sel
        assert sel is not None
        try:
            while not self._stopping:
                timeout = None
                if self._holding:
                    with self._lock:
                        now = time.monotonic()
                        for c in list(self._holding):
                            if c.hold_until <= now:
                                self._release(c)
                        if self._holding:
                            timeout = max(0.0, min(c.hold_until for c in self._holding) - now)
                with self._turn:
                    while not self._stopping:  # a pump serves meanwhile, or did just now
                        idle = 0.0 if self._pumping else time.monotonic() - self._pump_end
                        if idle >= PUMP_PARK_S:
                            break
                        self._turn.wait(PUMP_PARK_S - idle)
                    if self._stopping:
                        break
                    self._selecting = True
                try:
                    events = sel.select(timeout)
                finally:
                    with self._turn:
                        self._selecting = False
                        self._turn.notify_all()
                with self._lock:
                    for key, mask in events:
                        self._serve_one(key.data, mask)
        except Exception as exc:  # pragma: no cover - defensive
            self.error = exc
            log.exception("canhub server thread died")
        finally:
            self._done.set()

    def serve_until(self, done: threading.Event, timeout_s: float) -> bool:
        """Serve the hub on the calling thread until ``done`` is set (by what the serving
        routes: an in-process client's callback) or ``timeout_s`` has passed; True when set.

        For a thread that would otherwise wait for ``done`` while the hub's thread routes the
        frames that set it (a lockstep cycle's answers): it is woken by the frames themselves,
        with no hand-over from the hub's thread. The hub's thread steps out of ``select`` for
        the time (woken if it is in it) and takes over again :data:`PUMP_PARK_S` after the
        last pump: a lockstep loop that serves every tick keeps it asleep. A second thread at
        the same time, or a hub that is not running, simply waits for ``done``."""
        if done.is_set():
            return True
        if not self.running or not self._pump_lock.acquire(blocking=False):
            return done.wait(timeout_s)
        try:
            with self._turn:
                self._pumping += 1
                if self._selecting:
                    try:
                        self._wake_w.send(b"x")  # type: ignore[union-attr]
                    except OSError:
                        pass
                while self._selecting:
                    self._turn.wait()
            sel, end = self._sel, time.monotonic() + timeout_s
            while not done.is_set():
                left = end - time.monotonic()
                if left <= 0 or self._stopping or sel is None:
                    break
                events = sel.select(left)
                with self._lock:
                    for key, mask in events:
                        self._serve_one(key.data, mask)
            return done.is_set()
        finally:
            with self._turn:  # the hub's thread goes on PUMP_PARK_S after the last pump
                self._pumping -= 1
                self._pump_end = time.monotonic()
            self._pump_lock.release()

    def _serve_one(self, data: Any, mask: int) -> None:
        """One ready socket (under the hub's lock)."""
        if data == "listen":
            self._accept()
        elif data == "wake":
            try:
                self._wake_r.recv(4096)  # type: ignore[union-attr]
            except OSError:
                pass
        elif not data.closed:
            c: _Client = data
            try:
                if mask & selectors.EVENT_WRITE:
                    self._flush(c)
                if mask & selectors.EVENT_READ and not c.closed:
                    self._on_readable(c)
            except Exception:  # a bug must not take the whole bus down
                log.exception("canhub: internal error serving %s; dropping it", c.name)
                self._close(c, "internal error")

    # -------------------------------------------------------------------- in-process clients
    def attach(self, channel: str, on_chunk: Callable[[float, bytes], None] | None = None, *,
               on_frames: Callable[[list[Frame]], None] | None = None) -> "LocalPort":
        """A client of this hub in its own process, without TCP: on ``channel`` in raw mode at
        once. Exactly one of: ``on_chunk(wall_s, raw)`` gets what a TCP client would be sent
        (whole ``< frame ... >`` and reply elements, ``wall_s`` the ``time.time()`` of the
        delivery); ``on_frames(frames)`` gets the data frames as :data:`Frame` tuples (nothing
        to parse). Either is called on the thread that routes the frames (the hub's, or a
        sender's) under the hub's lock: it must be quick and must not wait for another thread
        that sends. :class:`CanHubError` when the hub is not running or full."""
        if not _CHANNEL_RE.fullmatch(channel):
            raise ValueError(f"bad channel name {channel!r}")
        if (on_chunk is None) == (on_frames is None):
            raise ValueError("attach: one of on_chunk and on_frames")
        with self._lock:
            if not self.running:
                raise CanHubError("attach: the hub is not running")
            if self.channels is not None and channel not in self.channels:
                raise CanHubError(f"attach: unknown channel {channel!r}")
            if len(self._clients) >= self.max_clients:
                self._n_rejected += 1
                raise CanHubError(f"attach: too many clients ({self.max_clients})")
            self._n_total += 1
            c = _Client(None, f"local#{self._n_total}", local=on_chunk, frames=on_frames)
            c.channel, c.state = channel, _RAW
            self._clients.add(c)
            self._listeners.setdefault(channel, []).append(c)
            if on_frames is not None:
                self._frame_rx[channel] = self._frame_rx.get(channel, 0) + 1
        log.info("canhub: %s (in-process) opened %s", c.name, channel)
        return LocalPort(self, c)

    def _ingest_local(self, c: _Client, raw: bytes) -> None:
        with self._lock:
            if c.closed:
                raise CanHubError(f"canhub {c.name}: closed")
            self._ingest(c, raw)

    def _detach(self, c: _Client) -> None:
        with self._lock:
            self._close(c, "detached", count=False)

    def _accept(self) -> None:
        assert self._lsock is not None and self._sel is not None
        for _ in range(64):
            try:
                sock, peer = self._lsock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.warning("canhub: accept failed: %s", exc)
                return
            name = f"{peer[0]}:{peer[1]}"
            if len(self._clients) >= self.max_clients:
                self._n_rejected += 1
                log.warning("canhub: refusing %s: too many clients (%d)", name,
                            self.max_clients)
                try:
                    sock.setblocking(False)
                    sock.send(b"< error too many clients >")
                except OSError:
                    pass
                sock.close()
                continue
            sock.setblocking(False)
            _tune(sock)
            if self.sndbuf_bytes is not None:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, self.sndbuf_bytes)
            c = _Client(sock, name)
            self._clients.add(c)
            self._n_total += 1
            self._sel.register(sock, selectors.EVENT_READ, c)
            log.info("canhub: client %s connected", name)
            self._write(c, b"< hi >")

    def _on_readable(self, c: _Client) -> None:
        try:
            chunk = c.sock.recv(_RECV_SIZE)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._close(c, f"receive failed: {exc}")
            return
        if not chunk:
            if c.inbuf.strip():
                self._malformed(c, "connection closed inside an element", c.inbuf)
            self._close(c, "disconnected")
            return
        if _QUICKACK is not None:
            try:
                c.sock.setsockopt(socket.IPPROTO_TCP, _QUICKACK, 1)
            except OSError:
                pass
        self._ingest(c, chunk)

    def _ingest(self, c: _Client, chunk: bytes) -> None:
        """What client ``c`` wrote (read from its socket, or a local port's ``send``)."""
        if not c.inbuf and c.held is None and c.state is not _NO_BUS and _SEND_RUN.fullmatch(chunk) \
                and self._ingest_sends(c, _SEND_ONE.findall(chunk)):
            return
        self._ingest_elements(c, c.inbuf + chunk if c.inbuf else chunk)

    def _ingest_sends(self, c: _Client, sends: list[tuple[bytes, bytes, bytes]]) -> bool:
        """The common case in one pass: a read of whole ``send`` commands of 11-bit IDs seen
        before, each with as many bytes as its DLC. False (nothing done) for anything else,
        which :meth:`_ingest_elements` then checks element by element."""
        ids, add = _STANDARD_IDS, self._add_frame
        checked = []
        for ident, dlc_txt, data_txt in sends:
            known = ids.get(ident)
            items = data_txt.split()
            if known is None or len(items) != dlc_txt[0] - 48:
                return False
            checked.append((known, items))
        stamp = self._clock()
        outs: list[bytes] = []
        frames: list[Frame] | None = [] if self._wants_frames(c) else None
        for (cid, id_out), items in checked:
            add(outs, frames, cid, id_out, stamp, items)
        self._route(c, outs, frames)
        return True

    def _clock(self) -> bytes:
        """The time stamp of the frames routed now (socketcand's ``SECS.USECS``); the same as a
        float in :attr:`_now`, for in-process clients."""
        usec = int(time.time() * 1e6)
        self._now = usec / 1e6
        return b"%d.%06d" % (usec // 1_000_000, usec % 1_000_000)

    def _wants_frames(self, c: _Client) -> bool:
        """An in-process client other than ``c`` takes its channel's frames as Frame tuples."""
        return self._frame_rx.get(c.channel, 0) > (c.frames is not None)  # type: ignore[arg-type]

    def _add_frame(self, outs: list[bytes], frames: list[Frame] | None, cid: int, id_out: bytes,
                   stamp: bytes, items: list[bytes]) -> None:
        """A checked frame (its data bytes as a client wrote them) as ``< frame >`` element,
        and as a Frame tuple where ``frames`` is kept."""
        payload = b"".join([_HEX_BYTE[x] for x in items])
        outs.append(b"< frame %s %s %s >" % (id_out, stamp, payload))
        if frames is not None:
            frames.append((cid, len(id_out) == 8, self._now, bytes.fromhex(payload.decode("ascii"))))

    def _ingest_elements(self, c: _Client, data: bytes) -> None:
        """Element by element, every check (see the module doc)."""
        stamp = self._clock()
        outs: list[bytes] = []  # the frames to route, as `< frame >` elements
        frames: list[Frame] | None = [] if self._wants_frames(c) else None  # and as Frame tuples
        pos = 0
        for m in _ELEMENT_RE.finditer(data):  # the complete elements, a send command parsed
            start = m.start()
            if start != pos:
                self._junk(c, data[pos:start])
            pos = m.end()
            if c.held is not None:
                self._release(c)  # it sent something: its handshake is over
            ident = m.group(1)
            if ident is not None and c.state is not _NO_BUS:
                self._forward(c, ident, m.group(2), m.group(3), stamp, outs, frames, m)
            else:
                self._element(c, data[start + 1:pos - 1])
                if c.closed:
                    break
        else:
            c.inbuf = self._tail(c, data[pos:]) if pos < len(data) else b""
        if outs:  # what came before a close still goes out
            self._route(c, outs, frames)

    def _junk(self, c: _Client, seg: bytes) -> None:
        """Bytes between complete elements: text outside any element, and each ``<`` whose
        element the next ``<`` cut off (one count each)."""
        parts = seg.split(b"<")
        if parts[0].strip():
            self._malformed(c, "bytes outside an element", parts[0])
        for p in parts[1:]:
            self._malformed(c, "element not closed before the next '<'", b"<" + p)

    def _tail(self, c: _Client, rest: bytes) -> bytes:
        """What follows the last complete element: kept while it may still become one (from
        its last ``<`` on), the rest counted as junk; a client whose unfinished element grew
        past :data:`_MAX_ELEMENT` bytes is dropped. Returns the bytes to keep."""
        lt = rest.rfind(b"<")
        if lt < 0:
            self._junk(c, rest)
            return b""
        if lt:
            self._junk(c, rest[:lt])
        if len(rest) - lt > _MAX_ELEMENT:
            self._malformed(c, f"element longer than {_MAX_ELEMENT} bytes", rest[lt:])
            self._n_dropped += 1
            self._close(c, f"stream lost (no '>' within {_MAX_ELEMENT} bytes, nothing to resynchronise on)")
            return b""
        return rest[lt:]

    def _element(self, c: _Client, body: bytes) -> None:
        """Handle the text between ``<`` and ``>`` of one element from client ``c`` that is not
        a well-formed ``send`` on an open channel (those go to :meth:`_forward`)."""
        state = c.state
        tokens = body.split()
        if not tokens:
            self._malformed(c, "empty element", body)
            return
        cmd = tokens[0]
        if cmd == b"echo" and len(tokens) == 1:
            self._write(c, b"< echo >")
        elif state is _NO_BUS:
            if cmd == b"open" and len(tokens) == 2:
                self._open(c, tokens[1])
            else:
                self._malformed(c, "expected '< open CHANNEL >'", body)
                self._write(c, b"< error expected open >")
        elif cmd == b"rawmode" and len(tokens) == 1:
            self._enter_raw(c)
        elif cmd == b"bcmmode" and len(tokens) == 1:
            self._leave_raw(c)
            self._write(c, b"< ok >")
        elif cmd == b"send":
            self._malformed(c, "bad send command", body)
        elif cmd in _UNSUPPORTED:
            self._n_unsupported += 1
            self._complain(c, f"unsupported command '{cmd.decode()}' ignored "
                              "(no CAN FD, RTR, BCM jobs or ISO-TP)", body)
            if state is _BCM:
                self._write(c, b"< error unsupported command >")
        else:
            self._malformed(c, "unknown command", body)
            if state is _BCM:
                self._write(c, b"< error unknown command >")

    def _forward(self, c: _Client, ident: bytes, dlc_txt: bytes, data_txt: bytes, stamp: bytes,
                 outs: list[bytes], frames: list[Frame] | None, m: re.Match[bytes]) -> None:
        """A ``send`` command checked, and its frame appended to ``outs`` (and ``frames``)."""
        known = _STANDARD_IDS.get(ident)
        if known is not None:
            cid, id_out = known
        else:
            cid = int(ident, 16)
            if len(ident) == 8:
                if cid > 0x1FFFFFFF:
                    self._malformed(c, "extended ID above 0x1FFFFFFF", m.group(0)[1:-1])
                    return
                id_out = b"%08X" % cid
            elif len(ident) <= 3:
                if cid > 0x7FF:
                    self._malformed(c, "standard ID above 0x7FF", m.group(0)[1:-1])
                    return
                id_out = b"%03X" % cid
                if len(_STANDARD_IDS) < _MAX_CACHED_IDS:
                    _STANDARD_IDS[ident] = (cid, id_out)
            else:
                self._malformed(c, "ID must have 1-3 (standard) or 8 (extended) hex digits", m.group(0)[1:-1])
                return
        items = data_txt.split()
        dlc = int(dlc_txt, 16)
        if dlc > 8 or len(items) != dlc:
            self._malformed(c, f"DLC {dlc} with {len(items)} data bytes", m.group(0)[1:-1])
            return
        self._add_frame(outs, frames, cid, id_out, stamp, items)

    def _route(self, c: _Client, outs: list[bytes], frames: list[Frame] | None) -> None:
        """Frames from ``c`` (``< frame >`` elements, and the same as :data:`Frame` tuples
        where an in-process client takes those) to every other raw-mode client of its channel,
        in one write (or call) each, or held for a joining one."""
        batch: dict[_Client, list[Any]] = {}
        n = len(outs)
        self._n_rx += n
        for d in self._listeners.get(c.channel, ()):  # type: ignore[arg-type]
            if d is c:
                continue
            if d.frames is not None:
                got = batch.get(d)
                if got is None:
                    batch[d] = frames[:]  # type: ignore[index]
                else:
                    got.extend(frames)  # type: ignore[arg-type]
                self._n_fwd += n
                continue
            if d.held is not None:
                for out in outs:
                    if d.held_bytes + len(out) > self.max_backlog_bytes:
                        self._overrun(d, 1)
                        continue
                    d.held.append(out)
                    d.held_bytes += len(out)
                    self._n_fwd += 1
                continue
            parts = batch.get(d)
            if parts is None:
                batch[d] = outs[:]  # its own list: more may be appended to it
            else:
                parts.extend(outs)
            self._n_fwd += n
        self._deliver(batch)

    def _send_frames_local(self, c: _Client, frames: Sequence[tuple[int, bytes]]) -> None:
        """11-bit data frames ``(ID, data)`` from a local port, routed as :meth:`_ingest` routes
        the ``send`` commands of a TCP client (no text to parse)."""
        with self._lock:
            if c.closed:
                raise CanHubError(f"canhub {c.name}: closed")
            for cid, data in frames:
                if not 0 <= cid <= 0x7FF or len(data) > 8:
                    raise ValueError(f"not an 11-bit CAN data frame: ID 0x{cid:X}, {len(data)} bytes")
            if frames:
                stamp = self._clock()
                now = self._now
                outs = [b"< frame %03X %s %s >" % (cid, stamp, data.hex().upper().encode("ascii"))
                        for cid, data in frames]
                self._route(c, outs, [(cid, False, now, bytes(data)) for cid, data in frames]
                            if self._wants_frames(c) else None)

    def _open(self, c: _Client, raw_name: bytes) -> None:
        try:
            name = raw_name.decode("ascii")
        except UnicodeDecodeError:
            name = ""
        if not _CHANNEL_RE.fullmatch(name):
            self._malformed(c, "bad channel name", raw_name)
            self._write(c, b"< error bad channel name >")
            return
        if self.channels is not None and name not in self.channels:
            self._n_rejected += 1
            log.warning("canhub: %s asked for unknown channel %r (serving %s)", c.name, name,
                        ", ".join(sorted(self.channels)))
            self._write(c, b"< error unknown channel >")
            self._close(c, f"unknown channel {name!r}", count=False)
            return
        c.channel = name
        c.state = _BCM
        log.info("canhub: %s opened %s", c.name, name)
        self._write(c, b"< ok >")

    def _enter_raw(self, c: _Client) -> None:
        if c.state is not _RAW:
            c.state = _RAW
            self._listeners.setdefault(c.channel, []).append(c)  # type: ignore[arg-type]
            c.held, c.held_bytes = [], 0
            c.hold_until = time.monotonic() + self.join_grace_s
            self._holding.add(c)
        self._write(c, b"< ok >")

    def _leave_raw(self, c: _Client) -> None:
        if c.state is _RAW:
            lst = self._listeners.get(c.channel)  # type: ignore[arg-type]
            if lst is not None and c in lst:
                lst.remove(c)
                if not lst:
                    del self._listeners[c.channel]  # type: ignore[arg-type]
        if c.held is not None:
            self._release(c)
        if c.state is not _NO_BUS:
            c.state = _BCM

    def _release(self, c: _Client) -> None:
        held = c.held
        c.held, c.held_bytes = None, 0
        self._holding.discard(c)
        if held:
            self._write(c, b"".join(held), len(held))

    def _deliver(self, batch: dict[_Client, list[Any]]) -> None:
        for d, parts in batch.items():
            if d.frames is not None:
                if not d.closed:
                    try:
                        d.frames(parts)
                    except Exception:  # a bug on the other side must not take the whole bus down
                        log.exception("canhub: in-process client %s failed; dropping it", d.name)
                        self._close(d, "its callback failed")
            else:
                self._write(d, parts[0] if len(parts) == 1 else b"".join(parts), len(parts))

    # -------------------------------------------------------------------- I/O
    def _write(self, c: _Client, payload: bytes, frames: int = 0) -> None:
        if c.closed:
            return
        if c.sock is None:  # in-process: bytes to a bytes client (a frames client takes no replies)
            if c.local is None:
                return
            try:
                c.local(time.time(), payload)
            except Exception:  # a bug on the other side must not take the whole bus down
                log.exception("canhub: in-process client %s failed; dropping it", c.name)
                self._close(c, "its callback failed")
            return
        if c.outbuf:
            if len(c.outbuf) + len(payload) > self.max_backlog_bytes:
                self._overrun(c, frames)
                self._n_fwd -= frames
                return
            c.outbuf += payload
            return
        try:
            sent = c.sock.send(payload)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError as exc:
            self._close(c, f"send failed: {exc}")
            return
        if sent < len(payload):
            c.outbuf += payload[sent:]
            assert self._sel is not None
            self._sel.modify(c.sock, selectors.EVENT_READ | selectors.EVENT_WRITE, c)

    def _flush(self, c: _Client) -> None:
        try:
            sent = c.sock.send(c.outbuf)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._close(c, f"send failed: {exc}")
            return
        del c.outbuf[:sent]
        if not c.outbuf:
            assert self._sel is not None
            self._sel.modify(c.sock, selectors.EVENT_READ, c)

    def _close(self, c: _Client, reason: str, count: bool = True) -> None:
        if c.closed:
            return
        c.closed = True
        self._leave_raw(c)
        self._clients.discard(c)
        self._holding.discard(c)
        if c.frames is not None:
            self._frame_rx[c.channel] -= 1  # type: ignore[index]
        if c.sock is None:
            log.debug("canhub: client %s closed: %s", c.name, reason)
            return
        if self._sel is not None:
            try:
                self._sel.unregister(c.sock)
            except (KeyError, ValueError):
                pass
        try:
            c.sock.close()
        except OSError:
            pass
        (log.info if count else log.debug)("canhub: client %s closed: %s", c.name, reason)

    def _overrun(self, c: _Client, frames: int) -> None:
        self._n_overruns += frames
        if not c.overrun:
            c.overrun = True
            log.warning("canhub: %s does not keep up (backlog above %d bytes); dropping "
                        "frames for it (counted as overruns)", c.name, self.max_backlog_bytes)

    # -------------------------------------------------------------------- bad input
    def _malformed(self, c: _Client, why: str, raw: bytes) -> None:
        self._n_malformed += 1
        self._complain(c, why, raw)

    def _complain(self, c: _Client, why: str, raw: bytes) -> None:
        c.malformed += 1
        if c.malformed <= _LOGGED_MALFORMED_PER_CLIENT:
            log.warning("canhub: malformed input from %s: %s: %r", c.name, why, bytes(raw[:80]))
        elif c.malformed == _LOGGED_MALFORMED_PER_CLIENT + 1:
            log.warning("canhub: more malformed input from %s; counting it without logging",
                        c.name)


class LocalPort:
    """A hub's client in the hub's own process (:meth:`CanHub.attach`): no socket, no thread."""

    def __init__(self, hub: CanHub, client: _Client) -> None:
        self.hub = hub
        self._c = client
        self.channel = client.channel

    @property
    def closed(self) -> bool:
        return self._c.closed

    def send(self, raw: bytes) -> None:
        """Socketcand commands (``< send ID DLC B0 .. >`` ...) as if written to a TCP client's
        socket; the frames reach the other clients before this returns (those over TCP: in
        their sockets). :class:`CanHubError` once the port or the hub is closed."""
        self.hub._ingest_local(self._c, raw)

    def send_frames(self, frames: Sequence[tuple[int, bytes]]) -> None:
        """11-bit data frames ``(ID, data)`` (at most 8 bytes), as :meth:`send` would send their
        ``< send >`` commands, without the text (ValueError for another frame, before any is
        sent)."""
        self.hub._send_frames_local(self._c, frames)

    def shutdown(self) -> None:
        """Leave the hub (idempotent; the name is python-can's)."""
        self.hub._detach(self._c)


#: the hubs running in this process, by (IPv4 address, port)
_IN_PROCESS: dict[tuple[str, int], CanHub] = {}


def in_process_hub(host: str, port: int) -> CanHub | None:
    """The hub this process runs on ``host:port`` (a thread of it), None when there is none
    (a hub of another process, socketcand itself, or a name that does not resolve)."""
    if not _IN_PROCESS:
        return None
    try:
        addr = _resolve_ipv4(str(host))
    except CanHubError:
        return None
    hub = _IN_PROCESS.get((addr, int(port)))
    return hub if hub is not None and hub.running else None


# ------------------------------------------------------------------------ client helpers
def bus_config(hub: "CanHub | tuple[str, int]", channel: str = DEFAULT_CHANNEL) -> dict[str, Any]:
    """Keyword arguments for ``can.Bus(**cfg)`` to join ``hub`` (a started :class:`CanHub` or a
    ``(host, port)`` pair) on ``channel`` through python-can's socketcand interface."""
    if isinstance(hub, CanHub):
        host, port = hub.host, hub.port
    else:
        host, port = hub
    return {"interface": "socketcand", "host": host, "port": int(port), "channel": channel,
            "tcp_tune": True}


class _DropIncomplete(logging.Filter):
    """Drops python-can socketcand's 'Got incomplete message' warning (one per TCP segment
    boundary inside an element: expected on a stream, not an error)."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith("Got incomplete message")


_DROP_INCOMPLETE = _DropIncomplete()
_SOCKETCAND_LOGGER = "can.interfaces.socketcand.socketcand"


def quiet_socketcand_logger(level: int | None = None) -> logging.Logger:
    """Silence the "Got incomplete message" warnings of python-can's socketcand client.

    Installs (once) a filter that drops just that message, so other warnings ("Invalid
    Frame", "Incomplete message exceeds 200 chars => Discarding": real data loss) stay
    visible; pass ``level`` (e.g. ``logging.ERROR``) to raise the logger's level as well.
    Returns the logger.
    """
    logger = logging.getLogger(_SOCKETCAND_LOGGER)
    if _DROP_INCOMPLETE not in logger.filters:
        logger.addFilter(_DROP_INCOMPLETE)
    if level is not None:
        logger.setLevel(level)
    return logger


def line_reader(stream: Any) -> "queue.Queue[str]":
    """Lines of a text stream in a queue (fed by a daemon thread; "" at the end)."""
    q: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        for line in stream:
            q.put(line)
        q.put("")

    threading.Thread(target=pump, daemon=True).start()
    return q



# ------------------------------------------------------------------------ CLI
def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="robot-hil canhub",
        description="Loopback CAN hub speaking the socketcand protocol, so python-can's "
                    "'socketcand' interface (and can.viewer/can.logger) can share a virtual "
                    "bus between processes where the kernel has no SocketCAN/vcan.")
    p.add_argument("--host", default=DEFAULT_HOST,
                   help=f"address to listen on (default {DEFAULT_HOST})")
    p.add_argument("--port", type=int, default=DEFAULT_PORT,
                   help=f"TCP port (default {DEFAULT_PORT}; 0 = any free port)")
    p.add_argument("--allow-remote", action="store_true",
                   help="permit a non-loopback --host (the hub has no authentication)")
    p.add_argument("--channel", default=DEFAULT_CHANNEL,
                   help="channel name shown in the printed config (clients may open any name)")
    p.add_argument("--max-clients", type=int, default=32, help="connection limit (default 32)")
    p.add_argument("-v", "--verbose", action="store_true", help="log connections")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """``robot-hil canhub``: run a hub until Ctrl-C (or SIGTERM), then print statistics.
    Returns the exit code (0 ok, 2 usage/startup error)."""
    args = _parser().parse_args(list(sys.argv[1:] if argv is None else argv))
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(message)s")
    hub = CanHub(args.host, args.port, max_clients=args.max_clients,
                 allow_remote=args.allow_remote)
    try:
        hub.start()
    except CanHubError as exc:
        print(f"canhub: error: {exc}", file=sys.stderr)
        return 2
    cfg = bus_config(hub, args.channel)
    with StopRequest() as stop:
        try:
            print(f"canhub: listening on {hub.host}:{hub.port} (socketcand protocol, raw mode; "
                  "any channel name)", flush=True)
            print("python-can: can.Bus(" + ", ".join(f"{k}={v!r}" for k, v in cfg.items()) + ")")
            print(f"tools:      python -m can.viewer -i socketcand -c {args.channel} "
                  f"--bus-kwargs host={hub.host} port={hub.port} tcp_tune=True")
            print("Ctrl-C to stop", flush=True)
            while not stop.requested and not hub.wait(0.2):
                pass
            if hub.error is not None:
                print(f"canhub: error: server thread died: {hub.error}", file=sys.stderr)
        finally:
            up = hub.uptime_s
            hub.stop()
            try:
                print(f"canhub: stopped after {up:.1f} s: {hub.stats().summary()}", flush=True)
            except (BrokenPipeError, ValueError):  # stdout closed (e.g. piped into head)
                pass
    return 0 if hub.error is None else 1


if __name__ == "__main__":
    sys.exit(main())
