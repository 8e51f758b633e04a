"""The wire protocol between the controller side and a (virtual or real) servo cabinet.

One place for everything both ends must agree on: CANopen COB-IDs, the cyclic PDO layouts
(packed with :mod:`struct`: canopen's per-field PDO access is too slow for 1 kHz), CiA 402
controlword commands and statusword states, the EMCY error codes of the drive faults, and the
RS232 absolute-position frames.

Cyclic frames (CiA 301 pre-defined connection set, node ``n`` = 1..6, little-endian):

* SYNC ``0x080``, DLC 0 — sent by the controller after the RPDOs of a cycle.
* RPDO1 ``0x200 + n``, DLC 8: controlword ``u16`` (0x6040), DA command code ``i16`` (0x2001),
  cycle counter ``u16`` (0x2002, the controller's tick modulo 2**16), reserved ``u16``.
* TPDO1 ``0x180 + n``, DLC 8: statusword ``u16`` (0x6041), incremental encoder counter ``u32``
  (0x6063, wraps at 2**32), error code ``u16`` (0x603F, 0 when no fault).

* Vibration meter (the end accelerometer's channel, node ``ACCEL_NODE`` = 7 by default):
  TPDO1..3 ``0x180/0x280/0x380 + 7``, DLC 8, each one ``float64`` — the x, y, z specific force
  in the tool frame (m/s²). Full double precision so that the recording is bit-identical to the
  in-process backend; a real vibration meter would send its own format.

On each SYNC the cabinet applies the latest RPDOs, steps the plant one bus cycle and sends the
six drive TPDOs and the three accelerometer frames. Other services: NMT (``0x000``), boot-up / heartbeat (``0x700 + n``), SDO
(``0x600 + n`` / ``0x580 + n``), EMCY (``0x080 + n``) on a drive fault.

RS232 absolute-position read (at power-on, one request per axis; 8N1):

* request ``0x02 (STX), 0x41 ('A'), axis (1..6), chk, 0x03 (ETX)`` (5 bytes);
* response ``0x02, 0x50, axis, multi_turn i16 BE, single_turn u24 BE, status u8, chk, 0x03``
  (11 bytes), where ``chk`` is the XOR of the bytes between STX and the checksum, and
  ``status`` is 0 for a valid reading.
"""

from __future__ import annotations

import enum
import struct
from pathlib import Path

from controller.frames import DriveStatus
from controller.errors import RunError

#: the drive's object dictionary, used by both ends (LocalNode in the cabinet, RemoteNode here)
EDS_PATH = Path(__file__).with_name("drive.eds")

# ---------------------------------------------------------------------------- CAN identifiers
NMT = 0x000
SYNC = 0x080
EMCY_BASE = 0x080
TPDO1_BASE = 0x180
RPDO1_BASE = 0x200
SDO_TX_BASE = 0x580
SDO_RX_BASE = 0x600
HEARTBEAT_BASE = 0x700

ACCEL_NODE = 7
ACCEL_COB_IDS = (0x180 + ACCEL_NODE, 0x280 + ACCEL_NODE, 0x380 + ACCEL_NODE)
ACCEL = struct.Struct("<d")

RPDO = struct.Struct("<HhHH")  # controlword, DA code, cycle counter, reserved
TPDO = struct.Struct("<HIH")  # statusword, counter, error code

# object dictionary indices used by both ends (see drive.eds)
OD_CONTROLWORD = 0x6040
OD_STATUSWORD = 0x6041
OD_ERROR_CODE = 0x603F
OD_POSITION_COUNTER = 0x6063
OD_DA_COMMAND = 0x2001
OD_CYCLE_COUNTER = 0x2002
OD_ACCEL = 0x2010  # sub 1..3: accelerometer x, y, z (REAL64, m/s²), for the power-on snapshot
OD_FAULT_INJECTION = 0x2100  # sub 1 drop TPDOs, 2 delay µs, 3 corrupt serial, 4 force fault code,
#                              5 fail the cabinet's plant
OD_HEARTBEAT_TIME = 0x1017


# ---------------------------------------------------------------------------- CiA 402
class Cw(enum.IntEnum):
    """Controlword commands (CiA 402)."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080


class Ds(enum.Enum):
    """CiA 402 drive states, with their statusword value (low byte pattern)."""

    NOT_READY_TO_SWITCH_ON = 0x0000
    SWITCH_ON_DISABLED = 0x0040
    READY_TO_SWITCH_ON = 0x0021
    SWITCHED_ON = 0x0023
    OPERATION_ENABLED = 0x0027
    QUICK_STOP_ACTIVE = 0x0007
    FAULT_REACTION_ACTIVE = 0x000F
    FAULT = 0x0008


def state_from_statusword(sw: int) -> Ds:
    """Decode a statusword (CiA 402 table: masks 0x4F / 0x6F)."""
    if sw & 0x4F == 0x00:
        return Ds.NOT_READY_TO_SWITCH_ON
    if sw & 0x4F == 0x40:
        return Ds.SWITCH_ON_DISABLED
    if sw & 0x6F == 0x21:
        return Ds.READY_TO_SWITCH_ON
    if sw & 0x6F == 0x23:
        return Ds.SWITCHED_ON
    if sw & 0x6F == 0x27:
        return Ds.OPERATION_ENABLED
    if sw & 0x6F == 0x07:
        return Ds.QUICK_STOP_ACTIVE
    if sw & 0x4F == 0x0F:
        return Ds.FAULT_REACTION_ACTIVE
    if sw & 0x4F == 0x08:
        return Ds.FAULT
    return Ds.NOT_READY_TO_SWITCH_ON


def command_of(cw: int) -> Cw | None:
    """The CiA 402 command a controlword encodes (bits 0-3 and 7), or None."""
    if cw & 0x80:
        return Cw.FAULT_RESET
    if cw & 0x02 == 0:
        return Cw.DISABLE_VOLTAGE
    if cw & 0x06 == 0x02:
        return Cw.QUICK_STOP
    if cw & 0x0F == 0x06:
        return Cw.SHUTDOWN
    if cw & 0x0F == 0x07:
        return Cw.SWITCH_ON
    if cw & 0x0F == 0x0F:
        return Cw.ENABLE_OPERATION
    return None


def controlword_for(state: Ds, enable: bool, fault_reset: bool = False) -> Cw:
    """The controller side of the CiA 402 enable sequence: the command that moves a drive in
    ``state`` towards OPERATION ENABLED (``enable``) or READY TO SWITCH ON (not ``enable``).

    SWITCH ON DISABLED needs SHUTDOWN first; from READY TO SWITCH ON / SWITCHED ON, ENABLE
    OPERATION (transitions 3+4); a fault reset is a rising edge of bit 7."""
    if fault_reset:
        return Cw.FAULT_RESET
    if not enable or state in (Ds.SWITCH_ON_DISABLED, Ds.NOT_READY_TO_SWITCH_ON):
        return Cw.SHUTDOWN
    return Cw.ENABLE_OPERATION


#: EMCY / 0x603F error codes of the drive faults (CiA 402 / 301 error code classes)
ERROR_CODES: dict[DriveStatus, int] = {
    DriveStatus.FAULT: 0x1000,  # generic error
    DriveStatus.FAULT_OVERSPEED: 0x8400,  # velocity speed controller
    DriveStatus.FAULT_TORQUE: 0x2310,  # continuous over-current (torque saturated)
    DriveStatus.FAULT_FOLLOWING: 0x8611,  # following error
}
_STATUS_OF_CODE = {v: k for k, v in ERROR_CODES.items()}
#: EMCY error code the cabinet sends (from every node) when its plant fails: it stops answering
EMCY_PLANT_FAILED = 0x6100  # internal software error (CiA 301)


def drive_status(statusword: int, error_code: int) -> DriveStatus:
    """The bench's :class:`DriveStatus` of a drive reporting this statusword and error code."""
    st = state_from_statusword(statusword)
    if st in (Ds.FAULT, Ds.FAULT_REACTION_ACTIVE):
        return _STATUS_OF_CODE.get(error_code, DriveStatus.FAULT)
    if st is Ds.OPERATION_ENABLED:
        return DriveStatus.ENABLED
    if st is Ds.NOT_READY_TO_SWITCH_ON:
        return DriveStatus.NOT_READY
    return DriveStatus.READY


# ---------------------------------------------------------------------------- RS232
STX, ETX = 0x02, 0x03
REQUEST_LEN, RESPONSE_LEN = 5, 11


class FrameError(RunError, ValueError):
    """A malformed or corrupted RS232 frame."""


def _chk(body: bytes) -> int:
    c = 0
    for b in body:
        c ^= b
    return c


def encode_request(axis: int) -> bytes:
    body = bytes((0x41, axis))
    return bytes((STX,)) + body + bytes((_chk(body), ETX))


def decode_request(frame: bytes) -> int:
    if len(frame) != REQUEST_LEN or frame[0] != STX or frame[-1] != ETX or frame[1] != 0x41:
        raise FrameError(f"bad request frame {frame.hex(' ')}")
    if _chk(frame[1:3]) != frame[3]:
        raise FrameError(f"request checksum mismatch in {frame.hex(' ')}")
    return frame[2]


def encode_response(axis: int, multi_turn: int, single_turn: int, status: int = 0) -> bytes:
    body = bytes((0x50, axis)) + struct.pack(">h", multi_turn) + single_turn.to_bytes(3, "big") + bytes((status,))
    return bytes((STX,)) + body + bytes((_chk(body), ETX))


def decode_response(frame: bytes) -> tuple[int, int, int, int]:
    """(axis, multi_turn, single_turn, status) of a response; :class:`FrameError` if bad."""
    if len(frame) != RESPONSE_LEN or frame[0] != STX or frame[-1] != ETX or frame[1] != 0x50:
        raise FrameError(f"bad response frame {frame.hex(' ')}")
    if _chk(frame[1:9]) != frame[9]:
        raise FrameError(f"response checksum mismatch in {frame.hex(' ')}")
    axis = frame[2]
    (mt,) = struct.unpack(">h", frame[3:5])
    st = int.from_bytes(frame[5:8], "big")
    return axis, mt, st, frame[8]
