"""The controller's end of the RS232 absolute-position link: one request per axis over pyserial,
retried on a checksum error or timeout (frames: :mod:`hil.wire.rs232`). Every blocking call
has a timeout: reading, and writing (a peer that stops reading fills the line's buffer)."""

from __future__ import annotations

from controller.errors import RunError
import time
from typing import Sequence

from controller.frames import AbsolutePosition
from hil.wire import rs232 as P


class SerialLinkError(RunError):
    """No valid absolute reading over RS232 (port, axis and the last problem in the message)."""


def read_absolute(port: str, axes: Sequence[int], *, baud: int = 115200, retries: int = 3,
                  timeout_s: float = 0.5) -> tuple[list[AbsolutePosition], int]:
    """Read each axis's absolute position over RS232; returns (positions, retries used).

    Raises :class:`SerialLinkError` naming the axis when a valid answer does not come within
    ``retries`` repeats.
    """
    import serial

    try:
        ser = serial.Serial(port, baudrate=baud, timeout=timeout_s, write_timeout=timeout_s)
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
                try:
                    ser.write(P.encode_request(axis))
                except serial.SerialTimeoutException:
                    raise SerialLinkError(f"RS232 write of the request for axis {axis} on {port} did not "
                                          f"complete within {timeout_s} s (the other side stopped "
                                          "reading)") from None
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
