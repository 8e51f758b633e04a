"""CANopen frames between the controller side and a (virtual or real) servo cabinet.

The emulated drives are CiA 301 / CiA 402 servo drives (``drive.eds``: device type 0x00020192,
the CiA 402 default PDO set; CSV, CSP and the manufacturer-specific mode −1 "analog velocity");
the CiA 402 master configures their PDOs by SDO from a bus file (:mod:`hil.canopen_master`,
``hil/benches/*.bus.toml``) and packs the cyclic PDOs with precompiled :mod:`struct` layouts.
Cyclic frames per bus cycle (CiA 301 pre-defined connection set, node ``n``, little-endian):

* SYNC ``0x080``, DLC 0 — sent by the master after the RPDOs of a cycle;
* the RPDOs and TPDOs the bus file maps (e.g. ``cabinet_analog.bus.toml``: RPDO1 ``0x200 + n``
  controlword + DA code 0x2001; TPDO1 ``0x180 + n`` statusword + incremental counter 0x6063 +
  error code 0x603F);
* Vibration meter (the end accelerometer's channel, node ``ACCEL_NODE`` = 7 by default):
  TPDO1..3 ``0x180/0x280/0x380 + 7``, DLC 8, each one ``float64`` (:data:`ACCEL`) — the x, y, z
  specific force in the tool frame (m/s²). Full double precision so that the recording is
  bit-identical to the in-process backend; a real vibration meter would send its own format.

On each SYNC the cabinet applies the latest RPDOs, steps the plant one bus cycle and sends the
drive TPDOs and the three accelerometer frames. Other services: NMT (``0x000``), boot-up /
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
#: the end accelerometer's (node ACCEL_NODE, CiA 404-style)
ACCEL_EDS_PATH = Path(__file__).with_name("accelerometer.eds")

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


#: CiA 402 default PDO set of the drive (drive.eds): COB-ID bases of RPDO1..4 and TPDO1..4 and
#: their mapped objects (index, sub-index, bits); all synchronous (transmission type 1). This is the
#: static standard mapping of CiA 402 (DSP 402) as drives ship it
RPDO_BASES = (0x200, 0x300, 0x400, 0x500)
TPDO_BASES = (0x180, 0x280, 0x380, 0x480)
DEFAULT_RPDO_MAPS = (((0x6040, 0, 16),), ((0x6040, 0, 16), (0x6060, 0, 8)),
                     ((0x6040, 0, 16), (0x607A, 0, 32)), ((0x6040, 0, 16), (0x60FF, 0, 32)))
DEFAULT_TPDO_MAPS = (((0x6041, 0, 16),), ((0x6041, 0, 16), (0x6061, 0, 8)),
                     ((0x6041, 0, 16), (0x6064, 0, 32)), ((0x6041, 0, 16), (0x606C, 0, 32)))


def mapping_entry(index: int, sub: int, bits: int) -> int:
    """A PDO mapping entry (0x1600.. / 0x1A00.. sub 1..8): index << 16 | sub << 8 | bits."""
    return index << 16 | sub << 8 | bits


#: bit 31 of a PDO's COB-ID (0x1400/0x1800 sub 1): the PDO is not valid (disabled)
COB_INVALID = 0x8000_0000

# ---------------------------------------------------------------------------- NMT
NMT_START = 0x01  # command specifier: start remote node (→ OPERATIONAL)
NMT_ENTER_PRE_OPERATIONAL = 0x80
NMT_STOP = 0x02
NMT_RESET_NODE = 0x81
NMT_RESET_COMMUNICATION = 0x82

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
