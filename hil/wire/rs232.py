"""RS232 absolute-position frames (8N1; one request per axis, at power-on).

* request ``0x02 (STX), 0x41 ('A'), axis (1..6), chk, 0x03 (ETX)`` (5 bytes);
* response ``0x02, 0x50 ('P'), axis, multi_turn i16 BE, single_turn u24 BE, status u8, chk, 0x03``
  (11 bytes), where ``chk`` is the XOR of the bytes between STX and the checksum, and
  ``status`` is 0 for a valid reading.
"""

from __future__ import annotations

from controller.errors import RunError
import struct

STX, ETX = 0x02, 0x03
REQUEST, RESPONSE = 0x41, 0x50
REQUEST_LEN, RESPONSE_LEN = 5, 11


class FrameError(RunError, ValueError):
    """A malformed or corrupted RS232 frame."""


def checksum(body: bytes) -> int:
    """XOR of the bytes between STX and the checksum."""
    c = 0
    for b in body:
        c ^= b
    return c


def encode_request(axis: int) -> bytes:
    body = bytes((REQUEST, axis))
    return bytes((STX,)) + body + bytes((checksum(body), ETX))


def decode_request(frame: bytes) -> int:
    """The axis a request asks for; :class:`FrameError` if bad."""
    if len(frame) != REQUEST_LEN or frame[0] != STX or frame[-1] != ETX or frame[1] != REQUEST:
        raise FrameError(f"bad request frame {frame.hex(' ')}")
    if checksum(frame[1:3]) != frame[3]:
        raise FrameError(f"request checksum mismatch in {frame.hex(' ')}")
    return frame[2]


def encode_response(axis: int, multi_turn: int, single_turn: int, status: int = 0) -> bytes:
    body = (bytes((RESPONSE, axis)) + struct.pack(">h", multi_turn) + single_turn.to_bytes(3, "big")
            + bytes((status,)))
    return bytes((STX,)) + body + bytes((checksum(body), ETX))


def decode_response(frame: bytes) -> tuple[int, int, int, int]:
    """(axis, multi_turn, single_turn, status) of a response; :class:`FrameError` if bad."""
    if len(frame) != RESPONSE_LEN or frame[0] != STX or frame[-1] != ETX or frame[1] != RESPONSE:
        raise FrameError(f"bad response frame {frame.hex(' ')}")
    if checksum(frame[1:9]) != frame[9]:
        raise FrameError(f"response checksum mismatch in {frame.hex(' ')}")
    axis = frame[2]
    (mt,) = struct.unpack(">h", frame[3:5])
    st = int.from_bytes(frame[5:8], "big")
    return axis, mt, st, frame[8]
