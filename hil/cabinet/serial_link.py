"""The RS232 absolute-position link: the cabinet's responder on a pty, the controller's client.

Frames are defined in :mod:`hil.cabinet.protocol`. The responder survives garbage (it
resynchronises on the next STX and counts what it dropped) and can pace its bytes at the
configured baud rate (a pty does not: 8N1 is 10 bits a byte). The client retries a request on
a checksum error or timeout.
"""

from __future__ import annotations

import logging
import os
import select
import threading
import time
import tty
from pathlib import Path
from typing import Callable, Sequence

from controller.frames import AbsolutePosition
from hil.cabinet import protocol as P
from controller.errors import RunError

log = logging.getLogger("robot_hil.cabinet.serial")


class SerialLinkError(RunError):
    pass


class PtyResponder:
    """Answers absolute-position requests on a pty; ``path`` is the slave device to open."""

    def __init__(self, answer: Callable[[int], AbsolutePosition | None], *, link: str | Path | None = None,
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
                resp = P.encode_response(axis, pos.multi_turn, pos.single_turn)
            if self.corrupt_next > 0:
                self.corrupt_next -= 1
                resp = resp[:4] + bytes((resp[4] ^ 0x5A,)) + resp[5:]
            self._write(resp)


def read_absolute(port: str, axes: Sequence[int], *, baud: int = 115200, retries: int = 3,
                  timeout_s: float = 0.5) -> tuple[list[AbsolutePosition], int]:
    """Read each axis's absolute position over RS232; returns (positions, retries used).

    Raises :class:`SerialLinkError` naming the axis when a valid answer does not come within
    ``retries`` repeats.
    """
    import serial

    try:
        ser = serial.Serial(port, baudrate=baud, timeout=timeout_s)
    except (serial.SerialException, OSError) as exc:
        raise SerialLinkError(f"cannot open the RS232 port {port}: {exc}") from None
    out: list[AbsolutePosition] = []
    used = 0
    try:
        ser.reset_input_buffer()
        for axis in axes:
            last = "no answer"
            for attempt in range(retries + 1):
                if attempt:
                    used += 1
                    ser.reset_input_buffer()
                ser.write(P.encode_request(axis))
                frame = _read_frame(ser, timeout_s)
                if frame is None:
                    last = f"no answer within {timeout_s} s"
                    continue
                try:
                    ax, mt, st, status = P.decode_response(frame)
                except P.FrameError as exc:
                    last = str(exc)
                    continue
                if ax != axis or status != 0:
                    last = f"answer for axis {ax} with status {status}"
                    continue
                out.append(AbsolutePosition(multi_turn=mt, single_turn=st))
                break
            else:
                raise SerialLinkError(f"RS232 absolute read of axis {axis} failed after "
                                      f"{retries + 1} attempts: {last}")
    finally:
        ser.close()
    return out, used


def _read_frame(ser, timeout_s: float) -> bytes | None:
    deadline = time.monotonic() + timeout_s
    buf = bytearray()
    while time.monotonic() < deadline:
        b = ser.read(1)
        if not b:
            continue
        if not buf and b[0] != P.STX:
            continue
        buf += b
        if len(buf) == P.RESPONSE_LEN:
            return bytes(buf)
    return None
