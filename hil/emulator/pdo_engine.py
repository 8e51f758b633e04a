"""PDO layouts of the emulated nodes: compiled once at NMT start from the mapping objects
(0x1600.. / 0x1A00..) into one :class:`struct.Struct` per PDO, and the CiA 301 checks of an
SDO write to a PDO's communication or mapping parameter (the SDO abort code that refuses it).

Mapping entry (UNSIGNED32): index << 16 | sub-index << 8 | length in bits. Dummy entries
(index 0x0001..0x0007, a data type) are padding: skipped in an RPDO, zeros in a TPDO.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from controller.errors import RunError
from hil.wire.canopen_frames import COB_INVALID  # bit 31 of a PDO COB-ID: the PDO is not valid

#: CiA 301 data type → (struct code, bits) for the types a PDO can carry
CODES = {0x01: ("?", 8), 0x02: ("b", 8), 0x03: ("h", 16), 0x04: ("i", 32), 0x05: ("B", 8), 0x06: ("H", 16),
         0x07: ("I", 32), 0x08: ("f", 32), 0x11: ("d", 64), 0x15: ("q", 64), 0x1B: ("Q", 64)}

# SDO abort codes (CiA 301) used when a PDO parameter write is refused
ABORT_NOT_MAPPABLE = 0x06040041  # object cannot be mapped to the PDO
ABORT_PDO_TOO_LONG = 0x06040042  # number and length of the objects would exceed the PDO length
ABORT_INVALID_VALUE = 0x06090030  # value range of parameter exceeded
ABORT_DEVICE_STATE = 0x08000022  # data cannot be transferred because of the present device state
ABORT_NO_OBJECT = 0x06020000  # object does not exist in the object dictionary


class PdoRefused(RunError):
    """An SDO write to a PDO parameter refused with a CiA 301 abort ``code``."""

    def __init__(self, code: int) -> None:
        super().__init__(f"SDO abort 0x{code:08X}")
        self.code = code


def split(entry: int) -> tuple[int, int, int]:
    """(index, sub-index, bits) of a mapping entry."""
    return entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF


@dataclass(frozen=True)
class Layout:
    """One PDO's frame: ``frame`` packs/unpacks the mapped values (little-endian, dummies as pad
    bytes); ``keys``: the (index, sub-index) of each value, in frame order."""

    frame: struct.Struct
    keys: tuple[tuple[int, int], ...]


def compile_layout(entries: list[int], data_type_of) -> Layout:
    """The layout of a PDO from its mapping entries; ``data_type_of(index, sub)`` gives an
    object's CiA 301 data type (KeyError: no such object)."""
    fmt, keys = "<", []
    for entry in entries:
        index, sub, bits = split(entry)
        if 1 <= index <= 7 and sub == 0:  # dummy mapping: padding of the data type's size
            fmt += f"{bits // 8}x"
            continue
        code, _ = CODES[data_type_of(index, sub)]
        fmt += code
        keys.append((index, sub))
    return Layout(struct.Struct(fmt), tuple(keys))


def check_mapping_entry(entry: int, mappable, data_type_of) -> None:
    """Refuse (:class:`PdoRefused`) a mapping entry whose object does not exist, cannot be
    mapped, or whose length is not the object's."""
    if entry == 0:
        return
    index, sub, bits = split(entry)
    if 1 <= index <= 7 and sub == 0:
        if bits not in (8, 16, 32, 64):
            raise PdoRefused(ABORT_INVALID_VALUE)
        return
    try:
        dt = data_type_of(index, sub)
    except KeyError:
        raise PdoRefused(ABORT_NO_OBJECT) from None
    if dt not in CODES or not mappable(index, sub):
        raise PdoRefused(ABORT_NOT_MAPPABLE)
    if CODES[dt][1] != bits:
        raise PdoRefused(ABORT_NOT_MAPPABLE)


def check_pdo_write(sub: int, value: int, valid: bool, old_cob: int, count: int, entries: list[int],
                    is_mapping: bool, is_tpdo: bool) -> None:
    """Refuse an SDO write to a PDO parameter per the CiA 301 procedure: a mapping is changed
    only while the PDO is not valid (COB-ID bit 31 set), its entries only while sub 0 (``count``)
    is 0; sub 0 may not map more than 8 objects / 64 bits (``entries``: sub 1..8); a valid PDO's
    COB-ID cannot change to another valid one; transmission types 241..251 are reserved (252/253
    are for a TPDO only)."""
    if is_mapping:
        if valid:
            raise PdoRefused(ABORT_DEVICE_STATE)
        if sub == 0:
            if value > 8 or sum(split(e)[2] for e in entries[:value]) > 64:
                raise PdoRefused(ABORT_PDO_TOO_LONG)
        elif count != 0:
            raise PdoRefused(ABORT_DEVICE_STATE)
        return
    if sub == 1:
        if valid and not value & COB_INVALID and (value & 0x7FF) != (old_cob & 0x7FF):
            raise PdoRefused(ABORT_INVALID_VALUE)
        if value & 0x2000_0000:  # 29-bit COB-IDs are not supported
            raise PdoRefused(ABORT_INVALID_VALUE)
    elif sub == 2:
        if 241 <= value <= 251 or (not is_tpdo and value in (252, 253)):
            raise PdoRefused(ABORT_INVALID_VALUE)
