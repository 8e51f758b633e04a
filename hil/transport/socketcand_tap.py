"""A passive socketcand client that keeps what it reads as raw bytes (a bus monitor's listener).

python-can's socketcand client builds a ``can.Message`` per frame on its receiving thread
(about 20 µs each, in the loop's process and under its interpreter lock). :class:`SocketcandTap`
does one ``recv`` per TCP segment and hands over the complete ``< ... >`` elements as they came;
:func:`parse_frames` turns a batch of them into frames later, on the consumer's side.

Handshake (socketcand's ``doc/protocol.md``): ``< hi >``, ``< open CHANNEL >`` → ``< ok >``,
``< rawmode >`` → ``< ok >``. The tap then sends ``< echo >`` at once: a server that holds
frames for a client that just entered raw mode until it sends something (the bench's hub, see
:mod:`hil.transport.canhub`) delivers them now instead of after its grace time, and socketcand
answers the echo with ``< echo >``. The parser reads the stream element by element, so replies
and frames in one segment are fine, and it keeps only ``< frame ... >`` elements (the data frames;
socketcand's ``< error ... >`` frames are left out, as the monitor leaves out error frames).
"""

from __future__ import annotations

import logging
import re
import socket
import threading
import time
from typing import Callable

from controller.errors import RunError

log = logging.getLogger("robot_hil.transport")

__all__ = ["SocketcandTap", "TapError", "parse_elements", "parse_frames"]

#: at each ``<``: ``< frame ID SECS.USECS DATA >`` (3 hex digits = 11-bit, else 29-bit: python-can's
#: rule), ``< error ID SECS.USECS ... >``, or any other element (its body)
_ELEMENT = re.compile(rb"< frame ([0-9A-Fa-f]{1,8}) ([0-9]+(?:\.[0-9]*)?) ([0-9A-Fa-f]*) ?>"
                      rb"|< error ([0-9A-Fa-f]{1,8}) ([0-9]+(?:\.[0-9]*)?)[^<>]*>"
                      rb"|<([^<>]*)>")
_REPLIES = frozenset({b"ok", b"echo"})
_HANDSHAKE_S = 5.0
_POLL_S = 0.05


class TapError(ConnectionError, RunError):
    """The tap could not connect or the server refused the handshake (one line)."""


def parse_elements(raw: bytes) -> tuple[list[tuple[int, bool, float, bytes]], list[tuple[int, int, float]],
                                         list[bytes]]:
    """A run of socketcand elements: its data frames ``(id, extended, stamp_s, data)`` in order
    (``stamp_s``: the server's wall-clock time stamp); its ``< error >`` frames ``(data frames
    before it, id, stamp_s)``; and the bodies of the elements that are neither nor a reply
    (``< ok >``, ``< echo >``), a frame with an odd number of hex digits among them."""
    frames: list[tuple[int, bool, float, bytes]] = []
    errors: list[tuple[int, int, float]] = []
    bad: list[bytes] = []
    for cid, stamp, data, ecid, estamp, other in _ELEMENT.findall(raw):
        if cid:
            try:
                frames.append((int(cid, 16), len(cid) != 3, float(stamp), bytes.fromhex(data.decode("ascii"))))
            except ValueError:
                bad.append(b"frame " + cid + b" " + stamp + b" " + data)
        elif ecid:
            errors.append((len(frames), int(ecid, 16), float(estamp)))
        elif other.strip() not in _REPLIES:
            bad.append(other)
    return frames, errors, bad


def parse_frames(raw: bytes) -> list[tuple[int, bool, float, bytes]]:
    """The data frames of :func:`parse_elements`."""
    return parse_elements(raw)[0]


class SocketcandTap:
    """Listen on a socketcand ``channel`` at ``host:port`` (see the module doc).

    ``on_chunk(wall_s, raw)`` is called on the tap's thread for each read that completed one or
    more elements: ``wall_s`` is ``time.time()`` at the read, ``raw`` those elements (bytes). It
    must be quick: the next read waits for it.
    """

    def __init__(self, host: str, port: int, channel: str, on_chunk: Callable[[float, bytes], None], *,
                 connect_timeout_s: float = 10.0) -> None:
        self.host, self.port, self.channel = str(host), int(port), str(channel)
        self.on_chunk = on_chunk
        self.connect_timeout_s = float(connect_timeout_s)
        self.closed_why: str | None = None  # why the reading ended on its own (the server went away)
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    @property
    def where(self) -> str:
        return f"socketcand {self.host}:{self.port} {self.channel}"

    def start(self) -> "SocketcandTap":
        """Connect, shake hands, start reading (raises :class:`TapError`)."""
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout_s)
        except OSError as exc:
            raise TapError(f"{self.where}: cannot connect ({exc})") from None
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.settimeout(_HANDSHAKE_S)
            rest = self._expect(sock, b"", b"< hi >")
            sock.sendall(f"< open {self.channel} >".encode("ascii"))
            rest = self._expect(sock, rest, b"< ok >")
            sock.sendall(b"< rawmode >< echo >")
            rest = self._expect(sock, rest, b"< ok >")
        except BaseException:
            sock.close()
            raise
        sock.settimeout(_POLL_S)
        self._sock = sock
        self._thread = threading.Thread(target=self._read, args=(sock, rest), name="can-monitor-tap", daemon=True)
        self._thread.start()
        return self

    def _expect(self, sock: socket.socket, buf: bytes, want: bytes) -> bytes:
        """Read until the first element is ``want``; returns what followed it."""
        end = time.monotonic() + _HANDSHAKE_S
        while True:
            i = buf.find(b">")
            if i >= 0:
                element = b" ".join(buf[:i + 1].split())
                if element != want:
                    raise TapError(f"{self.where}: expected {want.decode()} in the handshake, got "
                                   f"{element.decode('ascii', 'replace')[:80]}")
                return buf[i + 1:]
            if time.monotonic() > end or len(buf) > 256:
                raise TapError(f"{self.where}: no {want.decode()} in the handshake")
            try:
                data = sock.recv(4096)
            except OSError as exc:
                raise TapError(f"{self.where}: handshake: {exc}") from None
            if not data:
                raise TapError(f"{self.where}: the server closed the connection in the handshake")
            buf += data

    def _read(self, sock: socket.socket, pending: bytes) -> None:
        recv, clock, on_chunk, stop = sock.recv, time.time, self.on_chunk, self._stop
        while not stop.is_set():
            if pending:
                cut = pending.rfind(b">") + 1
                if cut:
                    on_chunk(clock(), pending[:cut])
                    pending = pending[cut:]
                if len(pending) > 4096:  # no element ends: nothing to resynchronise on
                    pending = b""
            try:
                data = recv(1 << 16)
            except TimeoutError:
                continue
            except OSError as exc:
                if not stop.is_set():
                    self.closed_why = str(exc)
                break
            if not data:
                self.closed_why = "the server closed the connection"
                break
            pending += data
        if self.closed_why is None:  # stopped: what the socket holds now still goes out
            sock.setblocking(False)
            end = time.monotonic() + _POLL_S  # the traffic may go on: a bounded last read
            try:
                while time.monotonic() < end and (data := recv(1 << 16)):
                    pending += data
            except OSError:  # nothing more queued
                pass
            cut = pending.rfind(b">") + 1
            if cut:
                on_chunk(clock(), pending[:cut])
        else:
            log.warning("CAN monitor: %s: %s; no further frames are logged", self.where, self.closed_why)

    def shutdown(self) -> None:
        """Stop reading (what the socket holds still goes out) and close the connection
        (idempotent; the name is python-can's)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None
