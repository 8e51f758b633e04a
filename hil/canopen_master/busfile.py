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

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from controller.config_file import did_you_mean, read_toml, type_problem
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


# ---------------------------------------------------------------------------- checking helpers
class _Check:
    def __init__(self, path: Path) -> None:
        self.path = path

    def fail(self, key: str, problem: str) -> BusFileError:
        return BusFileError(f"{self.path}: key '{key}': {problem}")

    def keys(self, table: Mapping[str, Any], known: set[str], where: str) -> None:
        for k in table:
            if k not in known:
                raise self.fail(f"{where}.{k}" if where else k, "unknown key" + did_you_mean(k, known))

    def typed(self, value: Any, hint: Any, key: str) -> Any:
        problem = type_problem(value, hint)
        if problem is not None:
            raise self.fail(key, f"must be {problem}, got {value!r}")
        return value

    def integer(self, value: Any, key: str, lo: int, hi: int, what: str = "") -> int:
        self.typed(value, int, key)
        if not lo <= value <= hi:
            raise self.fail(key, f"{value} is out of range {lo}..{hi}{' (' + what + ')' if what else ''}")
        return value

    def time(self, value: Any, key: str, hi: float, unit: str) -> float:
        self.typed(value, float, key)
        if not math.isfinite(value):
            raise self.fail(key, f"must be a finite time in {unit}, got {value!r}")
        if not 0 < value <= hi:
            raise self.fail(key, f"must be > 0 and <= {hi:g} {unit}, got {value!r}")
        return float(value)

    def ms(self, value: Any, key: str, hi: int = 0xFFFF) -> int:
        t = self.time(value, key, hi, "ms")
        if t != int(t):
            raise self.fail(key, f"must be a whole number of ms (the object counts ms), got {value!r}")
        return int(t)

    def choice(self, value: Any, key: str, options) -> str:
        self.typed(value, str, key)
        if value not in options:
            raise self.fail(key, f"must be one of {', '.join(repr(o) for o in options)}, got {value!r}"
                            + did_you_mean(value, options))
        return value


def _parse_cob_id(ck: _Check, value: Any, key: str, node_id: int) -> int:
    if isinstance(value, str):
        text = value.replace(" ", "").upper().replace("$NODEID", str(node_id))
        try:
            cob = sum(int(part, 0) for part in text.split("+"))
        except ValueError:
            raise ck.fail(key, f"must be an integer or like \"$NODEID+0x200\", got {value!r}") from None
    else:
        cob = ck.typed(value, int, key)
    if not 0x001 <= cob <= 0x7FF:
        raise ck.fail(key, f"0x{cob:X} is not an 11-bit CAN identifier (0x001..0x7FF)")
    return cob


def _lookup(ck: _Check, od, spec: Any, key: str):
    """The OD variable named by ``spec`` ("0x60FF:00", "0x60FF" or an EDS name)."""
    from canopen.objectdictionary import ODVariable

    ck.typed(spec, str, key)
    if spec.lower().startswith("0x"):
        idx_s, _, sub_s = spec.partition(":")
        try:
            index, sub = int(idx_s, 16), int(sub_s or "0", 16)
        except ValueError:
            raise ck.fail(key, f"{spec!r} is not like \"0x60FF:00\" (hex index:sub-index)") from None
        if not 0 <= index <= 0xFFFF or not 0 <= sub <= 0xFF:
            raise ck.fail(key, f"{spec!r}: index 0..0xFFFF, sub-index 0..0xFF")
        var = od.get_variable(index, sub)
        if var is None:
            raise ck.fail(key, f"object 0x{index:04X}:{sub:02X} is not in the EDS")
        return var
    try:
        var = od[spec]
    except KeyError:
        raise ck.fail(key, f"no object named {spec!r} in the EDS") from None
    if not isinstance(var, ODVariable):
        raise ck.fail(key, f"{spec!r} has sub-indices: name one as \"0x{var.index:04X}:SS\"")
    return var


def _pdo(ck: _Check, raw: Any, key: str, node_id: int, od, receive: bool) -> PdoConfig:
    ck.typed(raw, dict, key)
    ck.keys(raw, {"number", "cob_id", "transmission_type", "map"}, key)
    for k in ("number", "cob_id", "map"):
        if k not in raw:
            raise ck.fail(f"{key}.{k}", "required")
    comm_base, map_base = (0x1400, 0x1600) if receive else (0x1800, 0x1A00)
    number = ck.integer(raw["number"], f"{key}.number", 1, 512, "PDO number")
    if comm_base + number - 1 not in od or map_base + number - 1 not in od:
        raise ck.fail(f"{key}.number", f"the EDS has no {'R' if receive else 'T'}PDO{number} "
                      f"(0x{comm_base + number - 1:04X} / 0x{map_base + number - 1:04X})")
    cob = _parse_cob_id(ck, raw["cob_id"], f"{key}.cob_id", node_id)
    tt = ck.integer(raw.get("transmission_type", 255), f"{key}.transmission_type", 0, 255)
    if not (1 <= tt <= 240 or tt in (254, 255)):
        raise ck.fail(f"{key}.transmission_type", f"{tt}: 1..240 (synchronous, every n-th SYNC) or 254/255 (event-driven)")
    entries = ck.typed(raw["map"], list, f"{key}.map")
    mapping = od[map_base + number - 1]
    slots = max((s for s in mapping.subindices if s > 0), default=0)
    if not 1 <= len(entries) <= slots:
        raise ck.fail(f"{key}.map", f"{len(entries)} objects: this PDO's mapping takes 1..{slots} (sub-indices 1..{slots} of 0x{mapping.index:04X})")
    objects = []
    for j, spec in enumerate(entries):
        k = f"{key}.map[{j}]"
        var = _lookup(ck, od, spec, k)
        code = STRUCT_CODES.get(var.data_type)
        if code is None or struct.calcsize("<" + code) * 8 != len(var):
            raise ck.fail(k, f"0x{var.index:04X}:{var.subindex:02X} has data type 0x{var.data_type:04X}, which cannot be mapped here")
        if not var.pdo_mappable:
            raise ck.fail(k, f"0x{var.index:04X}:{var.subindex:02X} ({var.name}) is not PDO-mappable in the EDS")
        if receive and not var.writable:
            raise ck.fail(k, f"0x{var.index:04X}:{var.subindex:02X} ({var.name}) is read-only: it cannot be in an RPDO")
        if not receive and not var.readable:
            raise ck.fail(k, f"0x{var.index:04X}:{var.subindex:02X} ({var.name}) is write-only: it cannot be in a TPDO")
        objects.append(MappedObject(var.index, var.subindex, len(var), code, var.name))
    if len({o.key for o in objects}) != len(objects):
        raise ck.fail(f"{key}.map", "an object is mapped twice")
    pdo = PdoConfig(number, cob, tt, tuple(objects))
    if pdo.bits > 64:
        raise ck.fail(f"{key}.map", f"{pdo.bits} bits mapped: a CAN PDO holds at most 64 bits (8 bytes)")
    return pdo


_NODE_KEYS = {"id", "name", "eds", "mode", "rpdo", "tpdo", "sdo", "heartbeat_producer_ms",
              "heartbeat_consumer_ms", "identity", "increments_per_rev", "velocity_unit",
              "gear_ratio", "polarity", "absolute_source", "boot_timeout_s"}
_MASTER_KEYS = {"node_id", "heartbeat_ms", "sync_period_ticks", "sync_cob_id", "sdo_timeout_s",
                "enable_timeout_ticks"}
_IDENTITY_KEYS = ("device_type", "vendor_id", "product_code", "revision_number", "serial_number")


def _master(ck: _Check, raw: Any) -> MasterConfig:
    ck.typed(raw, dict, "master")
    ck.keys(raw, _MASTER_KEYS, "master")
    d = MasterConfig()
    return MasterConfig(
        node_id=ck.integer(raw.get("node_id", d.node_id), "master.node_id", 1, 127, "CANopen node ID"),
        heartbeat_ms=ck.ms(raw.get("heartbeat_ms", d.heartbeat_ms), "master.heartbeat_ms"),
        sync_period_ticks=ck.integer(raw.get("sync_period_ticks", d.sync_period_ticks), "master.sync_period_ticks", 1, 1000, "control periods"),
        sync_cob_id=_parse_cob_id(ck, raw.get("sync_cob_id", d.sync_cob_id), "master.sync_cob_id", 0),
        sdo_timeout_s=ck.time(raw.get("sdo_timeout_s", d.sdo_timeout_s), "master.sdo_timeout_s", MAX_SDO_TIMEOUT_S, "s"),
        enable_timeout_ticks=ck.integer(raw.get("enable_timeout_ticks", d.enable_timeout_ticks), "master.enable_timeout_ticks", 1, 10**7, "ticks"),
    )


def _value_for(ck: _Check, var, value: Any, key: str) -> int | float:
    if var.data_type in (0x08, 0x11):
        ck.typed(value, float, key)
        if not math.isfinite(value):
            raise ck.fail(key, f"must be finite, got {value!r}")
        return float(value)
    code = STRUCT_CODES.get(var.data_type)
    if code is None or code == "?":
        if code == "?":
            return 1 if ck.typed(value, bool, key) else 0
        raise ck.fail(key, f"0x{var.index:04X}:{var.subindex:02X} has data type 0x{var.data_type:04X}: only numbers can be written here")
    bits = struct.calcsize(code) * 8
    lo, hi = (-(1 << bits - 1), (1 << bits - 1) - 1) if code.islower() else (0, (1 << bits) - 1)
    return ck.integer(value, key, lo, hi, f"0x{var.index:04X}:{var.subindex:02X} is {bits}-bit {'signed' if code.islower() else 'unsigned'}")


def _node(ck: _Check, raw: dict, defaults: dict, i: int, master: MasterConfig) -> tuple[NodeConfig, Any]:
    import canopen

    where = f"nodes[{i}]"
    ck.keys(raw, _NODE_KEYS, where)
    merged = {**defaults, **raw}

    def k(name: str) -> str:  # the key as the user wrote it: in the node or in [defaults]
        return f"{where}.{name}" if name in raw else f"defaults.{name}"

    for req in ("id", "eds", "mode", "rpdo", "tpdo"):
        if req not in merged:
            raise ck.fail(f"{where}.{req}", "required (in the node or in [defaults])")
    if "id" in defaults:
        raise ck.fail("defaults.id", "a node ID cannot be a default")
    nid = ck.integer(raw["id"], f"{where}.id", 1, 127, "CANopen node ID")
    if nid == master.node_id:
        raise ck.fail(f"{where}.id", f"{nid} is the master's own node ID (master.node_id)")
    name = ck.typed(merged.get("name", f"axis{i + 1}"), str, k("name"))
    eds_rel = ck.typed(merged["eds"], str, k("eds"))
    eds = (ck.path.parent / eds_rel).resolve()
    try:
        od = canopen.import_od(str(eds), node_id=nid)
    except Exception as exc:
        raise ck.fail(k("eds"), f"cannot read the EDS {eds}: {exc}") from None
    mode = ck.choice(merged["mode"], k("mode"), tuple(MODES))
    pdos = {}
    for kind, receive in (("rpdo", True), ("tpdo", False)):
        lst = ck.typed(merged[kind], list, k(kind))
        items = tuple(_pdo(ck, p, f"{k(kind)}[{j}]", nid, od, receive) for j, p in enumerate(lst))
        numbers = [p.number for p in items]
        if len(set(numbers)) != len(numbers):
            raise ck.fail(k(kind), f"PDO number listed twice: {numbers}")
        pdos[kind] = items
    mapped_r = {o.key for p in pdos["rpdo"] for o in p.objects}
    mapped_t = {o.key for p in pdos["tpdo"] for o in p.objects}
    for obj in (CONTROLWORD, TARGET[mode]):
        if obj not in mapped_r:
            raise ck.fail(k("rpdo"), f"mode {mode!r} needs 0x{obj[0]:04X}:{obj[1]:02X} in an RPDO")
    for obj in (STATUSWORD, FEEDBACK[mode]):
        if obj not in mapped_t:
            raise ck.fail(k("tpdo"), f"mode {mode!r} needs 0x{obj[0]:04X}:{obj[1]:02X} in a TPDO")
    sdo = []
    for j, w in enumerate(ck.typed(merged.get("sdo", []), list, k("sdo"))):
        kk = f"{k('sdo')}[{j}]"
        ck.typed(w, dict, kk)
        ck.keys(w, {"object", "value"}, kk)
        if "object" not in w or "value" not in w:
            raise ck.fail(kk, "needs 'object' and 'value'")
        var = _lookup(ck, od, w["object"], f"{kk}.object")
        if not var.writable:
            raise ck.fail(f"{kk}.object", f"0x{var.index:04X}:{var.subindex:02X} ({var.name}) is read-only")
        sdo.append(SdoWrite(var.index, var.subindex, _value_for(ck, var, w["value"], f"{kk}.value"), var.name))
    hb_p = ck.ms(merged.get("heartbeat_producer_ms", 100), k("heartbeat_producer_ms"))
    hb_c = merged.get("heartbeat_consumer_ms")
    if hb_c is not None:
        hb_c = ck.ms(hb_c, k("heartbeat_consumer_ms"))
        if hb_c <= master.heartbeat_ms:
            raise ck.fail(k("heartbeat_consumer_ms"), f"{hb_c} ms: must be longer than the master's heartbeat period "
                          f"(master.heartbeat_ms = {master.heartbeat_ms} ms), or the drive faults on time")
        if 0x1016 not in od:
            raise ck.fail(k("heartbeat_consumer_ms"), "the EDS has no consumer heartbeat object 0x1016")
    ident_raw = ck.typed(merged.get("identity", {}), dict, k("identity"))
    ck.keys(ident_raw, set(_IDENTITY_KEYS), k("identity"))
    ident = Identity(**{n: ck.integer(ident_raw[n], f"{k('identity')}.{n}", 0, 0xFFFFFFFF)
                        for n in _IDENTITY_KEYS if n in ident_raw})
    if ident.device_type is not None and ident.device_type & 0xFFFF != 402:
        raise ck.fail(f"{k('identity')}.device_type", f"0x{ident.device_type:08X} is not a CiA 402 device type (402 in the low 16 bits)")
    ipr = ck.integer(merged.get("increments_per_rev", Units.increments_per_rev), k("increments_per_rev"), 1, 1 << 31, "increments per motor revolution")
    gear = ck.typed(merged.get("gear_ratio", 1.0), float, k("gear_ratio"))
    if not math.isfinite(gear) or not 0 < abs(gear) <= 1e6:
        raise ck.fail(k("gear_ratio"), f"motor revolutions per joint revolution: finite, > 0 and <= 1e6, got {gear!r}")
    if gear < 0:
        raise ck.fail(k("gear_ratio"), f"{gear!r} < 0: set the direction with polarity = -1")
    polarity = ck.typed(merged.get("polarity", 1), int, k("polarity"))
    if polarity not in (1, -1):
        raise ck.fail(k("polarity"), f"must be 1 or -1, got {polarity!r}")
    unit = ck.choice(merged.get("velocity_unit", "inc/s"), k("velocity_unit"), tuple(VELOCITY_UNITS))
    absolute = ck.choice(merged.get("absolute_source", "rs232"), k("absolute_source"), ABSOLUTE_SOURCES)
    boot = ck.time(merged.get("boot_timeout_s", 5.0), k("boot_timeout_s"), MAX_BOOT_TIMEOUT_S, "s")
    node = NodeConfig(node_id=nid, name=name, eds=eds, mode=mode, rpdo=pdos["rpdo"], tpdo=pdos["tpdo"],
                      sdo=tuple(sdo), heartbeat_producer_ms=hb_p, heartbeat_consumer_ms=hb_c, identity=ident,
                      units=Units(ipr, float(gear), polarity, unit), absolute_source=absolute, boot_timeout_s=boot)
    return node, od


def load_bus_file(path: str | Path) -> BusFile:
    """Read and check a bus file; :class:`BusFileError` names the file and key of a bad value."""
    path = Path(path)
    data = read_toml(path, BusFileError, "bus file")
    ck = _Check(path)
    ck.keys(data, {"master", "can", "defaults", "nodes"}, "")
    master = _master(ck, data.get("master", {}))
    can_cfg = ck.typed(data.get("can", {"interface": "socketcan", "channel": "can0"}), dict, "can")
    if "interface" not in can_cfg:
        raise ck.fail("can.interface", "required (the python-can interface: socketcan, virtual, ...)")
    defaults = ck.typed(data.get("defaults", {}), dict, "defaults")
    ck.keys(defaults, _NODE_KEYS, "defaults")
    raw_nodes = ck.typed(data.get("nodes"), list, "nodes") if "nodes" in data else None
    if not raw_nodes:
        raise ck.fail("nodes", "at least one [[nodes]] table required")
    nodes, ods, seen = [], {}, {}
    for i, raw in enumerate(raw_nodes):
        ck.typed(raw, dict, f"nodes[{i}]")
        if "id" in raw and raw["id"] in seen and type_problem(raw["id"], int) is None:
            raise ck.fail(f"nodes[{i}].id", f"node ID {raw['id']} is already nodes[{seen[raw['id']]}]'s")
        node, od = _node(ck, raw, defaults, i, master)
        seen[node.node_id] = i
        nodes.append(node)
        ods[node.node_id] = od
    _check_cob_ids(ck, master, nodes)
    return BusFile(path=path, master=master, can=dict(can_cfg), nodes=tuple(nodes), od=ods)


def _check_cob_ids(ck: _Check, master: MasterConfig, nodes: list[NodeConfig]) -> None:
    """No PDO on a COB-ID another PDO or a service (NMT, SYNC, EMCY, SDO, heartbeat) uses."""
    taken = {0x000: "NMT", master.sync_cob_id: "SYNC", 0x700 + master.node_id: "the master's heartbeat"}
    for n in nodes:
        for base, what in ((0x080, "EMCY"), (0x580, "SDO"), (0x600, "SDO"), (0x700, "heartbeat")):
            taken[base + n.node_id] = f"node {n.node_id}'s {what}"
    for i, n in enumerate(nodes):
        for kind in ("rpdo", "tpdo"):
            for j, p in enumerate(getattr(n, kind)):
                if p.cob_id in taken:
                    raise ck.fail(f"nodes[{i}].{kind}[{j}].cob_id", f"0x{p.cob_id:03X} is already {taken[p.cob_id]}")
                taken[p.cob_id] = f"node {n.node_id}'s {kind.upper()}{p.number}"
