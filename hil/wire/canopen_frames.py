"""CANopen frames between the controller side and a (virtual or real) servo cabinet.

The cyclic PDO layouts are packed with :mod:`struct` (canopen's per-field PDO access is too slow
for 1 kHz). Cyclic frames (CiA 301 pre-defined connection set, node ``n`` = 1..6, little-endian):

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
six drive TPDOs and the three accelerometer frames. Other services: NMT (``0x000``), boot-up /
heartbeat (``0x700 + n``), SDO (``0x600 + n`` / ``0x580 + n``), EMCY (``0x080 + n``) on a
drive fault. The CiA 402 words are in :mod:`hil.wire.cia402`, the RS232 frames in
:mod:`hil.wire.rs232`.
"""

from __future__ import annotations

import struct
from pathlib import Path

from hil.wire.cia402 import ErrorCode

#: the drive's object dictionary, used by both ends (LocalNode in the cabinet, RemoteNode in the client)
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

# ---------------------------------------------------------------------------- NMT
NMT_START = 0x01  # command specifier: start remote node (→ OPERATIONAL)
NMT_ENTER_PRE_OPERATIONAL = 0x80
NMT_RESET_NODE = 0x81

# object dictionary indices used by both ends (see drive.eds)
OD_DEVICE_TYPE = 0x1000  # low 16 bits: the device profile, 402 for a drive
OD_HEARTBEAT_TIME = 0x1017
OD_CONTROLWORD = 0x6040
OD_STATUSWORD = 0x6041
OD_ERROR_CODE = 0x603F
OD_POSITION_COUNTER = 0x6063
OD_DA_COMMAND = 0x2001
OD_CYCLE_COUNTER = 0x2002
OD_ACCEL = 0x2010  # sub 1..3: accelerometer x, y, z (REAL64, m/s²), for the power-on snapshot
OD_FAULT_INJECTION = 0x2100  # sub 1 drop TPDOs, 2 delay µs, 3 corrupt serial, 4 force fault code,
#                              5 fail the cabinet's plant
CIA402_PROFILE = 402

#: EMCY error code the cabinet sends (from every node) when its plant fails: it stops answering
EMCY_PLANT_FAILED = ErrorCode.INTERNAL_SOFTWARE
