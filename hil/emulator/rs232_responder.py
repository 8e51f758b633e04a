"""The cabinet's end of the RS232 absolute-position link: a responder on a pty.

Frames are defined in :mod:`hil.wire.rs232`. The responder survives garbage (it resynchronises
on the next STX and counts what it dropped) and can pace its bytes at the configured baud rate
(a pty does not: 8N1 is 10 bits a byte). The controller's end is :mod:`hil.backends.rs232_client`.
"""

from __future__ import annotations

import logging
import os
import select
import threading
import time
import tty
from pathlib import Path
from typing import Callable

from hil.wire import rs232 as P

log = logging.getLogger("robot_hil.cabinet.serial")


class PtyResponder:
    """Answers absolute-position requests on a pty; ``path`` is the slave device to open.

    ``answer(axis)``: the encoder's (multi_turn, single_turn) words, or None for an axis the
    cabinet does not have (answered with status 1)."""

    def __init__(self, answer: Callable[[int], tuple[int, int] | None], *, link: str | Path | None = None,
                 baud: int = 115200, pace: bool = True) -> None:
        self._answer = answer
        self.baud = baud
        self.pace = pace
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # before any byte flows
        tty.setraw(self.master)
        self.path = os.ttyname(self._slave)
        self.link = Path(link) if link else None
        if self.link is not None:
            if self.link.is_symlink() or self.link.exists():
                self.link.unlink()
            self.link.symlink_to(self.path)
        self.requests = 0
        self.malformed = 0
        self.corrupt_next = 0  # fault injection: flip a byte in the next N responses
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cabinet-rs232", daemon=True)
        self._buf = bytearray()

    @property
    def port(self) -> str:
        return str(self.link) if self.link is not None else self.path

    def start(self) -> "PtyResponder":
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        if self.link is not None and self.link.is_symlink():
            self.link.unlink()

    def _write(self, data: bytes) -> None:
        if self.pace:
            time.sleep(len(data) * 10.0 / self.baud)
        os.write(self.master, data)

    def _run(self) -> None:
        while not self._stop.is_set():
            r, _, _ = select.select([self.master], [], [], 0.05)
            if not r:
                continue
            try:
                chunk = os.read(self.master, 256)
            except OSError:  # EIO once the last slave closed: wait for the next opener
                time.sleep(0.01)
                continue
            self._buf += chunk
            self._parse()

    def _parse(self) -> None:
        buf = self._buf
        while buf:
            start = buf.find(P.STX)
            if start < 0:
                self.malformed += len(buf)
                buf.clear()
                return
            if start > 0:
                self.malformed += start
                del buf[:start]
            if len(buf) < P.REQUEST_LEN:
                return
            frame = bytes(buf[:P.REQUEST_LEN])
            try:
                axis = P.decode_request(frame)
            except P.FrameError as exc:
                log.warning("RS232: %s", exc)
                self.malformed += 1
                del buf[:1]  # resynchronise on the next STX
                continue
            del buf[:P.REQUEST_LEN]
            self.requests += 1
            pos = self._answer(axis)
            if pos is None:
                resp = P.encode_response(axis, 0, 0, status=1)
            else:
                resp = P.encode_response(axis, *pos)
            if self.corrupt_next > 0:
                self.corrupt_next -= 1
                resp = resp[:4] + bytes((resp[4] ^ 0x5A,)) + resp[5:]
            self._write(resp)
