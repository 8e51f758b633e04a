"""The bus file: a CANopen master's description of its bus (TOML), loaded and checked.

Every value is checked where it is defined, with its unit and range, before anything moves on
the bus; a bad one is refused with one line naming the file and the key, e.g.
``bus.toml: key 'nodes[2].rpdo[0].cob_id': ...``. Layout (see ``hil/benches/drives_cia402.bus.toml``)::

    [master]      node_id, heartbeat_ms, sync_period_ticks, sync_cob_id, sdo_timeout_s,
                  enable_timeout_ticks
    [can]         passed through to ``can.Bus`` (interface, channel, bitrate, ...)
    [defaults]    any node key, for every node that does not set it
    [[nodes]]     id (1..127), name, eds (path relative to this file), mode ("csv" | "csp" |
                  "analog"),
                  rpdo / tpdo (lists of {number, cob_id, transmission_type, map}), sdo (extra
                  writes {object, value}), heartbeat_producer_ms, heartbeat_consumer_ms,
                  identity {device_type, vendor_id, product_code, revision_number,
                  serial_number}, increments_per_rev, velocity_unit, gear_ratio, polarity,
                  absolute_source ("rs232" | "0x6064"), boot_timeout_s

Modes: ``csv`` (9, cyclic synchronous velocity: 0x60FF in an RPDO), ``csp`` (8, cyclic synchronous
position: 0x607A), ``analog`` (−1, the emulated drive's manufacturer-specific analog velocity mode:
the DA code 0x2001 in an RPDO, the raw incremental counter 0x6063 in a TPDO instead of 0x6064;
see ``hil/wire/drive.eds``). Every mode needs the controlword in an RPDO and the statusword in a
TPDO.

PDO entries: ``cob_id`` an 11-bit integer or ``"$NODEID+0x200"`` (the EDS notation);
``transmission_type`` 1..240 (every n-th SYNC) or 254/255 (event-driven); ``map`` the mapped
objects as ``"0x60FF:00"`` (``"0x60FF"`` for sub-index 0) or a variable's EDS name, their
sizes from the node's EDS, at most 64 bits in all. PDOs of the EDS not listed are disabled.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from controller.checks import checked_dataclass, integer, key_name, number, one_of
from controller.config_file import read_toml
from controller.errors import UserError
from hil.canopen_master.units import VELOCITY_UNITS, Units


class BusFileError(UserError):
    """A bus file that cannot be used (the message names the file and the key)."""


#: CiA 301 data type → struct code (little-endian PDO packing); other types cannot be mapped here
STRUCT_CODES = {0x01: "?", 0x02: "b", 0x03: "h", 0x04: "i", 0x05: "B", 0x06: "H", 0x07: "I",
                0x08: "f", 0x11: "d", 0x15: "q", 0x1B: "Q"}
MODES = {"csp": 8, "csv": 9, "analog": -1}  # CiA 402 modes of operation (0x6060; < 0: manufacturer-specific)
ABSOLUTE_SOURCES = ("rs232", "0x6064")
CONTROLWORD, STATUSWORD = (0x6040, 0), (0x6041, 0)
TARGET_POSITION, TARGET_VELOCITY = (0x607A, 0), (0x60FF, 0)
POSITION_ACTUAL, VELOCITY_ACTUAL, ERROR_CODE = (0x6064, 0), (0x606C, 0), (0x603F, 0)
DA_COMMAND, POSITION_COUNTER = (0x2001, 0), (0x6063, 0)  # the analog mode's command and feedback
#: per mode: the object its command goes to (RPDO) and the position feedback it reads (TPDO)
TARGET = {"csv": TARGET_VELOCITY, "csp": TARGET_POSITION, "analog": DA_COMMAND}
FEEDBACK = {"csv": POSITION_ACTUAL, "csp": POSITION_ACTUAL, "analog": POSITION_COUNTER}
MAX_BOOT_TIMEOUT_S = 600.0
MAX_SDO_TIMEOUT_S = 30.0
IDENTITY_KEYS = ("device_type", "vendor_id", "product_code", "revision_number", "serial_number")


@dataclass(frozen=True)
class MappedObject:
    """One object in a PDO: index, sub-index, size (bits), struct code, EDS name."""

    index: int
    subindex: int
    bits: int
    code: str
    name: str

    @property
    def key(self) -> tuple[int, int]:
        return self.index, self.subindex

    @property
    def mapping_entry(self) -> int:
        """The UNSIGNED32 written to 0x1600/0x1A00: index << 16 | sub << 8 | bits."""
        return self.index << 16 | self.subindex << 8 | self.bits


@dataclass(frozen=True)
class PdoConfig:
    """One PDO to configure: number (1-based), COB-ID (11-bit), transmission type, objects."""

    number: int
    cob_id: int
    transmission_type: int
    objects: tuple[MappedObject, ...]

    @property
    def bits(self) -> int:
        return sum(o.bits for o in self.objects)

    @property
    def layout(self) -> struct.Struct:
        """The frame's layout (little-endian, as CANopen sends it)."""
        return struct.Struct("<" + "".join(o.code for o in self.objects))

    @property
    def synchronous(self) -> bool:
        return 1 <= self.transmission_type <= 240


@dataclass(frozen=True)
class SdoWrite:
    """An extra SDO write at boot (read back afterwards)."""

    index: int
    subindex: int
    value: int | float
    name: str


@dataclass(frozen=True)
class Identity:
    """Expected 0x1000 / 0x1018 values; None: not checked (0x1000 is always checked for 402)."""

    device_type: int | None = None
    vendor_id: int | None = None
    product_code: int | None = None
    revision_number: int | None = None
    serial_number: int | None = None

    def __post_init__(self) -> None:
        for name in IDENTITY_KEYS:
            if getattr(self, name) is not None:
                integer(getattr(self, name), name, 0, 0xFFFFFFFF, error=ValueError)
        if self.device_type is not None and self.device_type & 0xFFFF != 402:
            raise ValueError(f"device_type: 0x{self.device_type:08X} is not a CiA 402 device type "
                             "(402 in the low 16 bits)")

    def expected(self) -> list[tuple[str, int, int, int]]:
        """(name, index, sub, value) of every value to check."""
        rows = [("device_type", 0x1000, 0, self.device_type), ("vendor_id", 0x1018, 1, self.vendor_id),
                ("product_code", 0x1018, 2, self.product_code),
                ("revision_number", 0x1018, 3, self.revision_number),
                ("serial_number", 0x1018, 4, self.serial_number)]
        return [r for r in rows if r[3] is not None]


@dataclass(frozen=True)
class NodeConfig:
    """One drive on the bus (see the module docstring; times in ms or s as named)."""

    node_id: int
    name: str
    eds: Path
    mode: str
    rpdo: tuple[PdoConfig, ...]
    tpdo: tuple[PdoConfig, ...]
    sdo: tuple[SdoWrite, ...] = ()
    heartbeat_producer_ms: int = 100
    heartbeat_consumer_ms: int | None = None
    identity: Identity = Identity()
    units: Units = Units()
    absolute_source: str = "rs232"
    boot_timeout_s: float = 5.0

    @property
    def mode_code(self) -> int:
        return MODES[self.mode]

    @property
    def target(self) -> tuple[int, int]:
        """The object this node's command goes to in its mode (0x60FF, 0x607A or 0x2001)."""
        return TARGET[self.mode]

    @property
    def feedback(self) -> tuple[int, int]:
        """The position feedback this node's mode reads (0x6064, or 0x6063 in ``analog``)."""
        return FEEDBACK[self.mode]


@dataclass(frozen=True)
class MasterConfig:
    """The master's own settings: its node ID (heartbeat 0x700 + id), heartbeat period (ms),
    SYNC every ``sync_period_ticks`` control periods on ``sync_cob_id``, SDO timeout (s), and
    how many ticks the CiA 402 enable sequence may take per drive."""

    node_id: int = 127
    heartbeat_ms: int = 100
    sync_period_ticks: int = 1
    sync_cob_id: int = 0x080
    sdo_timeout_s: float = 1.0
    enable_timeout_ticks: int = 5000

    def __post_init__(self) -> None:
        integer(self.node_id, "node_id", 1, 127, error=ValueError)
        integer(self.heartbeat_ms, "heartbeat_ms", 1, 0xFFFF, "ms", error=ValueError)
        integer(self.sync_period_ticks, "sync_period_ticks", 1, 1000, "control periods", error=ValueError)
        integer(self.sync_cob_id, "sync_cob_id", 0x001, 0x7FF, error=ValueError)
        number(self.sdo_timeout_s, "sdo_timeout_s", 0.0, MAX_SDO_TIMEOUT_S, "s", lo_open=True, error=ValueError)
        integer(self.enable_timeout_ticks, "enable_timeout_ticks", 1, 10**7, "ticks", error=ValueError)


@dataclass(frozen=True)
class BusFile:
    """A loaded, checked bus file."""

    path: Path
    master: MasterConfig
    can: Mapping[str, Any]
    nodes: tuple[NodeConfig, ...]
    od: Mapping[int, Any] = field(default_factory=dict, repr=False, compare=False)  # node id → canopen OD

    @property
    def node_ids(self) -> tuple[int, ...]:
        return tuple(n.node_id for n in self.nodes)


# ------------------------------------------------------------------ the file's tables as written
# Keys, types and ranges go through controller.checks.checked_dataclass (one line naming the file
# and key); what depends on the EDS (objects, PDO mappings, COB-IDs) is checked below.
@dataclass(frozen=True)
class _BusTable:
    """The file's top level."""

    master: Mapping[str, Any] = field(default_factory=dict)
    can: Mapping[str, Any] = field(default_factory=lambda: {"interface": "socketcan", "channel": "can0"})
    defaults: Mapping[str, Any] = field(default_factory=dict)
    nodes: tuple = ()


def _ms(value: float, name: str) -> None:
    number(value, name, 0.0, 0xFFFF, "ms", lo_open=True, error=ValueError)
    if value != int(value):
        raise ValueError(f"{name}: must be a whole number of ms (the object counts ms), got {value!r}")


@dataclass(frozen=True)
class _NodeTable:
    """A ``[[nodes]]`` table or ``[defaults]`` as written (None: not given there)."""

    id: int | None = None
    name: str | None = None
    eds: str | None = None
    mode: str | None = None
    rpdo: tuple | None = None
    tpdo: tuple | None = None
    sdo: tuple | None = None
    heartbeat_producer_ms: float | None = None
    heartbeat_consumer_ms: float | None = None
    identity: Mapping[str, Any] | None = None
    increments_per_rev: int | None = None
    velocity_unit: str | None = None
    gear_ratio: float | None = None
    polarity: int | None = None
    absolute_source: str | None = None
    boot_timeout_s: float | None = None

    def __post_init__(self) -> None:
        if self.id is not None:
            integer(self.id, "id", 1, 127, error=ValueError)
        for name in ("heartbeat_producer_ms", "heartbeat_consumer_ms"):
            if getattr(self, name) is not None:
                _ms(getattr(self, name), name)
        for name, options in (("mode", MODES), ("velocity_unit", VELOCITY_UNITS),
                              ("absolute_source", ABSOLUTE_SOURCES)):
            if getattr(self, name) is not None:
                one_of(getattr(self, name), name, tuple(options), error=ValueError)
        if self.increments_per_rev is not None:
            integer(self.increments_per_rev, "increments_per_rev", 1, 1 << 31, "increments per motor revolution",
                    error=ValueError)
        if self.gear_ratio is not None:
            if self.gear_ratio < 0:
                raise ValueError(f"gear_ratio: {self.gear_ratio!r} < 0: set the direction with polarity = -1")
            number(self.gear_ratio, "gear_ratio", 0.0, 1e6, "motor revolutions per joint revolution",
                   lo_open=True, error=ValueError)
        if self.polarity is not None and self.polarity not in (1, -1):
            raise ValueError(f"polarity must be 1 or -1, got {self.polarity!r}")
        if self.boot_timeout_s is not None:
            number(self.boot_timeout_s, "boot_timeout_s", 0.0, MAX_BOOT_TIMEOUT_S, "s", lo_open=True,
                   error=ValueError)


@dataclass(frozen=True)
class _PdoTable:
    """One ``rpdo`` / ``tpdo`` entry as written."""

    number: int
    cob_id: int | str
    map: tuple[str, ...]
    transmission_type: int = 255

    def __post_init__(self) -> None:
        integer(self.number, "number", 1, 512, "(PDO number)", error=ValueError)
        tt = self.transmission_type
        if not (1 <= tt <= 240 or tt in (254, 255)):
            raise ValueError(f"transmission_type: {tt}: 1..240 (synchronous, every n-th SYNC) "
                             "or 254/255 (event-driven)")


@dataclass(frozen=True)
class _SdoTable:
    """One ``sdo`` entry as written (the value's range is the object's data type's)."""

    object: str
    value: bool | int | float


def _fail(src: str, key: str, problem: str) -> BusFileError:
    return BusFileError(f"{key_name(src, key)} {problem}")


def _parse_cob_id(src: str, value: Any, key: str, node_id: int) -> int:
    if isinstance(value, str):
        text = value.replace(" ", "").upper().replace("$NODEID", str(node_id))
        try:
            cob = sum(int(part, 0) for part in text.split("+"))
        except ValueError:
            cob = None
    else:
        cob = value if isinstance(value, int) and not isinstance(value, bool) else None
    if cob is None:
        raise _fail(src, key, f"must be an integer or like \"$NODEID+0x200\", got {value!r}")
    if not 0x001 <= cob <= 0x7FF:
        raise _fail(src, key, f"0x{cob:X} is not an 11-bit CAN identifier (0x001..0x7FF)")
    return cob


def _lookup(src: str, od, spec: str, key: str):
    """The OD variable named by ``spec`` ("0x60FF:00", "0x60FF" or an EDS name)."""
    from canopen.objectdictionary import ODVariable

    if spec.lower().startswith("0x"):
        idx_s, _, sub_s = spec.partition(":")
        try:
            index, sub = int(idx_s, 16), int(sub_s or "0", 16)
        except ValueError:
            raise _fail(src, key, f"{spec!r} is not like \"0x60FF:00\" (hex index:sub-index)") from None
        if not 0 <= index <= 0xFFFF or not 0 <= sub <= 0xFF:
            raise _fail(src, key, f"{spec!r}: index 0..0xFFFF, sub-index 0..0xFF")
        var = od.get_variable(index, sub)
        if var is None:
            raise _fail(src, key, f"object 0x{index:04X}:{sub:02X} is not in the EDS")
        return var
    try:
        var = od[spec]
    except KeyError:
        raise _fail(src, key, f"no object named {spec!r} in the EDS") from None
    if not isinstance(var, ODVariable):
        raise _fail(src, key, f"{spec!r} has sub-indices: name one as \"0x{var.index:04X}:SS\"")
    return var


def _pdo(src: str, raw: Any, key: str, node_id: int, od, receive: bool) -> PdoConfig:
    t = checked_dataclass(_PdoTable, raw, key, src, BusFileError)
    comm_base, map_base = (0x1400, 0x1600) if receive else (0x1800, 0x1A00)
    number = t.number
    if comm_base + number - 1 not in od or map_base + number - 1 not in od:
        raise _fail(src, f"{key}.number", f"the EDS has no {'R' if receive else 'T'}PDO{number} "
                    f"(0x{comm_base + number - 1:04X} / 0x{map_base + number - 1:04X})")
    cob = _parse_cob_id(src, t.cob_id, f"{key}.cob_id", node_id)
    mapping = od[map_base + number - 1]
    slots = max((s for s in mapping.subindices if s > 0), default=0)
    if not 1 <= len(t.map) <= slots:
        raise _fail(src, f"{key}.map", f"{len(t.map)} objects: this PDO's mapping takes 1..{slots} "
                    f"(sub-indices 1..{slots} of 0x{mapping.index:04X})")
    objects = []
    for j, spec in enumerate(t.map):
        k = f"{key}.map[{j}]"
        var = _lookup(src, od, spec, k)
        code = STRUCT_CODES.get(var.data_type)
        if code is None or struct.calcsize("<" + code) * 8 != len(var):
            raise _fail(src, k, f"0x{var.index:04X}:{var.subindex:02X} has data type 0x{var.data_type:04X}, which cannot be mapped here")
        if not var.pdo_mappable:
            raise _fail(src, k, f"0x{var.index:04X}:{var.subindex:02X} ({var.name}) is not PDO-mappable in the EDS")
        if receive and not var.writable:
            raise _fail(src, k, f"0x{var.index:04X}:{var.subindex:02X} ({var.name}) is read-only: it cannot be in an RPDO")
        if not receive and not var.readable:
            raise _fail(src, k, f"0x{var.index:04X}:{var.subindex:02X} ({var.name}) is write-only: it cannot be in a TPDO")
        objects.append(MappedObject(var.index, var.subindex, len(var), code, var.name))
    if len({o.key for o in objects}) != len(objects):
        raise _fail(src, f"{key}.map", "an object is mapped twice")
    pdo = PdoConfig(number, cob, t.transmission_type, tuple(objects))
    if pdo.bits > 64:
        raise _fail(src, f"{key}.map", f"{pdo.bits} bits mapped: a CAN PDO holds at most 64 bits (8 bytes)")
    return pdo


def _master(src: str, raw: Mapping[str, Any]) -> MasterConfig:
    if "sync_cob_id" in raw:  # the file may write it as "$NODEID+0x80" (node ID 0)
        raw = {**raw, "sync_cob_id": _parse_cob_id(src, raw["sync_cob_id"], "master.sync_cob_id", 0)}
    return checked_dataclass(MasterConfig, raw, "master", src, BusFileError)


def _value_for(src: str, var, value: Any, key: str) -> int | float:
    """An SDO write's value, checked against the object's data type."""
    name = key_name(src, key)
    if var.data_type in (0x08, 0x11):
        return number(value, name, error=BusFileError)
    code = STRUCT_CODES.get(var.data_type)
    if code == "?":
        if not isinstance(value, bool):
            raise _fail(src, key, f"must be true or false (0x{var.index:04X}:{var.subindex:02X} is a BOOLEAN), got {value!r}")
        return int(value)
    if code is None:
        raise _fail(src, key, f"0x{var.index:04X}:{var.subindex:02X} has data type 0x{var.data_type:04X}: only numbers can be written here")
    bits = struct.calcsize(code) * 8
    lo, hi = (-(1 << bits - 1), (1 << bits - 1) - 1) if code.islower() else (0, (1 << bits) - 1)
    return integer(value, name, lo, hi, f"(0x{var.index:04X}:{var.subindex:02X} is {bits}-bit "
                   f"{'signed' if code.islower() else 'unsigned'})", error=BusFileError)


def _node(src: str, path: Path, own: _NodeTable, defaults: _NodeTable, i: int,
          master: MasterConfig) -> tuple[NodeConfig, Any]:
    """A node from its checked table ``own`` and ``[defaults]``; the EDS-dependent checks."""
    from hil.wire.eds import import_od

    where = f"nodes[{i}]"

    def get(name: str, default: Any = None) -> Any:  # the node's value, else the default's
        for table in (own, defaults):
            if getattr(table, name) is not None:
                return getattr(table, name)
        return default

    def k(name: str) -> str:  # the key as the user wrote it: in the node or in [defaults]
        return f"{where}.{name}" if getattr(own, name) is not None else f"defaults.{name}"

    if own.id is None:
        raise _fail(src, f"{where}.id", "required")
    for req in ("eds", "mode", "rpdo", "tpdo"):
        if get(req) is None:
            raise _fail(src, f"{where}.{req}", "required (in the node or in [defaults])")
    nid = own.id
    if nid == master.node_id:
        raise _fail(src, f"{where}.id", f"{nid} is the master's own node ID (master.node_id)")
    name = get("name", f"axis{i + 1}")
    eds = (path.parent / get("eds")).resolve()
    try:
        od = import_od(eds, node_id=nid)
    except Exception as exc:
        raise _fail(src, k("eds"), f"cannot read the EDS {eds}: {exc}") from None
    mode = get("mode")
    pdos = {}
    for kind, receive in (("rpdo", True), ("tpdo", False)):
        items = tuple(_pdo(src, p, f"{k(kind)}[{j}]", nid, od, receive) for j, p in enumerate(get(kind)))
        numbers = [p.number for p in items]
        if len(set(numbers)) != len(numbers):
            raise _fail(src, k(kind), f"PDO number listed twice: {numbers}")
        pdos[kind] = items
    mapped_r = {o.key for p in pdos["rpdo"] for o in p.objects}
    mapped_t = {o.key for p in pdos["tpdo"] for o in p.objects}
    for obj in (CONTROLWORD, TARGET[mode]):
        if obj not in mapped_r:
            raise _fail(src, k("rpdo"), f"mode {mode!r} needs 0x{obj[0]:04X}:{obj[1]:02X} in an RPDO")
    for obj in (STATUSWORD, FEEDBACK[mode]):
        if obj not in mapped_t:
            raise _fail(src, k("tpdo"), f"mode {mode!r} needs 0x{obj[0]:04X}:{obj[1]:02X} in a TPDO")
    sdo = []
    for j, raw in enumerate(get("sdo", ())):
        kk = f"{k('sdo')}[{j}]"
        w = checked_dataclass(_SdoTable, raw, kk, src, BusFileError)
        var = _lookup(src, od, w.object, f"{kk}.object")
        if not var.writable:
            raise _fail(src, f"{kk}.object", f"0x{var.index:04X}:{var.subindex:02X} ({var.name}) is read-only")
        sdo.append(SdoWrite(var.index, var.subindex, _value_for(src, var, w.value, f"{kk}.value"), var.name))
    hb_c = get("heartbeat_consumer_ms")
    if hb_c is not None:
        hb_c = int(hb_c)
        if hb_c <= master.heartbeat_ms:
            raise _fail(src, k("heartbeat_consumer_ms"), f"{hb_c} ms: must be longer than the master's heartbeat "
                        f"period (master.heartbeat_ms = {master.heartbeat_ms} ms), or the drive faults on time")
        if 0x1016 not in od:
            raise _fail(src, k("heartbeat_consumer_ms"), "the EDS has no consumer heartbeat object 0x1016")
    ident = checked_dataclass(Identity, get("identity", {}), k("identity"), src, BusFileError)
    units = Units(get("increments_per_rev", Units.increments_per_rev), float(get("gear_ratio", 1.0)),
                  get("polarity", 1), get("velocity_unit", "inc/s"))
    node = NodeConfig(node_id=nid, name=name, eds=eds, mode=mode, rpdo=pdos["rpdo"], tpdo=pdos["tpdo"],
                      sdo=tuple(sdo), heartbeat_producer_ms=int(get("heartbeat_producer_ms", 100)),
                      heartbeat_consumer_ms=hb_c, identity=ident, units=units,
                      absolute_source=get("absolute_source", "rs232"),
                      boot_timeout_s=float(get("boot_timeout_s", 5.0)))
    return node, od


def load_bus_file(path: str | Path) -> BusFile:
    """Read and check a bus file; :class:`BusFileError` names the file and key of a bad value."""
    path = Path(path)
    src = str(path)
    top = checked_dataclass(_BusTable, read_toml(path, BusFileError, "bus file"), "", src, BusFileError)
    master = _master(src, top.master)
    if "interface" not in top.can:
        raise _fail(src, "can.interface", "required (the python-can interface: socketcan, virtual, ...)")
    defaults = checked_dataclass(_NodeTable, top.defaults, "defaults", src, BusFileError)
    if defaults.id is not None:
        raise _fail(src, "defaults.id", "a node ID cannot be a default")
    if not top.nodes:
        raise _fail(src, "nodes", "at least one [[nodes]] table required")
    nodes, ods, seen = [], {}, {}
    for i, raw in enumerate(top.nodes):
        own = checked_dataclass(_NodeTable, raw, f"nodes[{i}]", src, BusFileError)
        if own.id in seen:
            raise _fail(src, f"nodes[{i}].id", f"node ID {own.id} is already nodes[{seen[own.id]}]'s")
        node, od = _node(src, path, own, defaults, i, master)
        seen[node.node_id] = i
        nodes.append(node)
        ods[node.node_id] = od
    _check_cob_ids(src, master, nodes)
    return BusFile(path=path, master=master, can=dict(top.can), nodes=tuple(nodes), od=ods)


def _check_cob_ids(src: str, master: MasterConfig, nodes: list[NodeConfig]) -> None:
    """No PDO on a COB-ID another PDO or a service (NMT, SYNC, EMCY, SDO, heartbeat) uses."""
    taken = {0x000: "NMT", master.sync_cob_id: "SYNC", 0x700 + master.node_id: "the master's heartbeat"}
    for n in nodes:
        for base, what in ((0x080, "EMCY"), (0x580, "SDO"), (0x600, "SDO"), (0x700, "heartbeat")):
            taken[base + n.node_id] = f"node {n.node_id}'s {what}"
    for i, n in enumerate(nodes):
        for kind in ("rpdo", "tpdo"):
            for j, p in enumerate(getattr(n, kind)):
                if p.cob_id in taken:
                    raise _fail(src, f"nodes[{i}].{kind}[{j}].cob_id", f"0x{p.cob_id:03X} is already {taken[p.cob_id]}")
                taken[p.cob_id] = f"node {n.node_id}'s {kind.upper()}{p.number}"
