"""The virtual cabinet's own configuration, read and checked by the cabinet itself.

Two sources: the cabinet's own table (:meth:`CabinetConfig.from_table`, its field names; what a
spawning backend writes), or a bench file whose ``[backend]`` table is a ``cabinet`` backend's
(:func:`read_bench_file`): the cabinet serves what that bench's client expects. It takes the keys
that describe the cabinet (``can``, ``baud``, ``pace_serial``, and the plant's ``fmu``,
``port_map``, ``q0_deg``, ``counter_offset``, ``parameters``: :data:`BENCH_KEYS`), derives its
node IDs and bus cycle from the bench's bus file (``bus``, default :data:`DEFAULT_BUS_FILE`;
``bus_cycle_ticks`` or the file's ``sync_period_ticks`` × ``period_s``) and its accelerometer's
node from ``accel_node``, and passes over the keys of the controller-side client alone
(:data:`CLIENT_KEYS`); any other key is an error.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from controller.checks import checked_dataclass, integer, number
from controller.config_file import did_you_mean, read_toml
from controller.errors import UserError
from hil.bench_file_keys import BENCH_KEYS as BENCH_FILE_KEYS
from hil.emulator.plant_host import PlantOptions
from hil.loop import PERIOD_MAX_S, PERIOD_MIN_S
from hil.wire.canopen_frames import SYNC

#: the bus file a ``cabinet`` bench without ``bus`` runs: the drives in the manufacturer-specific
#: analog velocity mode (−1), the DA code on the wire (bit-identical to the ``fmu`` backend)
DEFAULT_BUS_FILE = Path(__file__).resolve().parents[1] / "benches" / "cabinet_analog.bus.toml"


class CabinetConfigError(UserError):
    """A bad cabinet configuration; the message names the file and the key."""


@dataclass(frozen=True)
class CabinetConfig:
    """``can``: kwargs for ``can.Bus`` (e.g. ``{"interface": "socketcan", "channel": "vcan0"}``);
    ``node_ids``: the six drives' CANopen node IDs; ``bus_cycle_s``: plant time advanced per
    SYNC (s); ``serial_link``: a stable path to symlink the RS232 pty to (None: the pty path
    only); ``baud`` / ``pace_serial``: the RS232 rate and whether bytes are paced to it;
    ``heartbeat_ms``: the nodes' heartbeat period (ms); ``quick_stop_cycles``: bus cycles a quick
    stop holds zero speed (analog velocity mode); ``accel_node_id``: the end accelerometer's node
    ID; ``plant_step_s``: None (lockstep) the plant advances one bus cycle per SYNC, a time (s,
    real time) the plant is stepped every ``plant_step_s`` of the wall clock and a SYNC only
    latches the RPDOs and samples the TPDOs (:mod:`hil.emulator.plant_clock`). The drives boot
    as CiA 402 drives with the EDS's default PDO set in mode 0: a CiA 402 master configures them
    (PDOs, mode) from its bus file. The plant: ``fmu``, ``port_map``, ``q0_deg``,
    ``counter_offset``, ``parameters`` (:class:`hil.emulator.plant_host.PlantOptions`)."""

    can: Mapping[str, Any] = field(default_factory=lambda: {"interface": "virtual", "channel": "robot-hil"})
    node_ids: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    bus_cycle_s: float = 1e-3
    serial_link: str | None = None
    baud: int = 115200
    pace_serial: bool = True
    heartbeat_ms: int = 100
    quick_stop_cycles: int = 200
    accel_node_id: int = 7
    plant_step_s: float | None = None
    fmu: str | None = None
    port_map: str | Mapping[str, str] | None = None
    q0_deg: tuple[float, ...] | None = None
    counter_offset: int = PlantOptions.counter_offset
    parameters: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.can, Mapping) or "interface" not in self.can:
            raise ValueError("can must be a table with at least 'interface' (python-can kwargs)")
        if len(self.node_ids) != 6 or len(set(self.node_ids)) != 6 or not all(1 <= n <= 127 for n in self.node_ids):
            raise ValueError("node_ids: the cabinet hosts exactly six drives (six different "
                             "CANopen node IDs in 1..127)")
        if not 1 <= self.accel_node_id <= 127 or self.accel_node_id in self.node_ids:
            raise ValueError("accel_node_id must be a node ID in 1..127 that no drive has")
        if not self.bus_cycle_s > 0:
            raise ValueError(f"bus_cycle_s must be > 0, got {self.bus_cycle_s!r}")
        if self.plant_step_s is not None and not 0 < self.plant_step_s <= self.bus_cycle_s:
            raise ValueError(f"plant_step_s: a time in (0, bus_cycle_s] s or none, got {self.plant_step_s!r}")
        for name, least in (("baud", 1), ("heartbeat_ms", 1), ("quick_stop_cycles", 1)):
            if getattr(self, name) < least:
                raise ValueError(f"{name} must be >= {least}, got {getattr(self, name)!r}")

    def plant_options(self) -> PlantOptions:
        """The options of the plant the cabinet steps."""
        return PlantOptions(fmu=self.fmu, port_map=self.port_map, q0_deg=self.q0_deg,
                                 counter_offset=self.counter_offset, parameters=self.parameters)

    @classmethod
    def from_table(cls, table: Mapping[str, Any], source: str = "<dict>", where: str = "cabinet") -> "CabinetConfig":
        """A config from a table of its field names (lists become tuples); errors
        (:class:`CabinetConfigError`) name ``source`` and the key (:func:`checked_dataclass`)."""
        return checked_dataclass(cls, table, where, source, CabinetConfigError)


#: keys of a ``cabinet`` backend's bench table that the cabinet takes as they are
BENCH_KEYS = frozenset({"can", "baud", "pace_serial", "fmu", "port_map", "q0_deg", "counter_offset", "parameters"})
#: keys the cabinet derives its node IDs, bus cycle and accelerometer node from
DERIVED_KEYS = frozenset({"bus", "bus_cycle_ticks", "accel_node"})
#: keys of a ``cabinet`` backend's bench table that configure the controller-side client alone
CLIENT_KEYS = frozenset({"name", "cabinet", "serial_port", "serial_retries", "bitrate", "data_bitrate",
                         "allow_overload", "tpdo_timeout_cycles", "lockstep_timeout_s",
                         "heartbeat_timeout_s", "bringup_timeout_s", "trace", "start_hub", "mode"})


def table_from_bench(backend: Mapping[str, Any], period_s: float, source: str,
                     base_dir: Path | None = None) -> dict[str, Any]:
    """The cabinet's own table from a bench file's ``[backend]`` table and ``period_s`` (s): its
    own keys, and the node IDs and bus cycle of the bench's bus file (a relative ``bus`` path is
    relative to ``base_dir``, the bench file's folder)."""
    from hil.canopen_master.busfile import BusFileError, load_bus_file

    out: dict[str, Any] = {}
    known = BENCH_KEYS | DERIVED_KEYS | CLIENT_KEYS
    for key, value in backend.items():
        if key in BENCH_KEYS:
            out[key] = value
        elif key not in known:
            raise CabinetConfigError(f"{source}: key 'backend.{key}': unknown key{did_you_mean(key, known)} "
                                     f"(known: {', '.join(sorted(known - {'name'}))})")
    bus = backend.get("bus", str(DEFAULT_BUS_FILE))
    if not isinstance(bus, str) or not bus:
        raise CabinetConfigError(f"{source}: key 'backend.bus': must be a bus file path, got {bus!r}")
    bus_path = Path(bus) if Path(bus).is_absolute() or base_dir is None else base_dir / bus
    try:
        bf = load_bus_file(bus_path)
    except BusFileError as exc:
        raise CabinetConfigError(f"{source}: key 'backend.bus': {exc}") from None
    if bf.master.sync_cob_id != SYNC:
        raise CabinetConfigError(f"{source}: key 'backend.bus': {bus_path}: master.sync_cob_id = "
                                 f"0x{bf.master.sync_cob_id:03X}; the emulated cabinet takes SYNC on 0x{SYNC:03X}")
    ticks = backend.get("bus_cycle_ticks", bf.master.sync_period_ticks)
    integer(ticks, f"{source}: key 'backend.bus_cycle_ticks'", 1, 1000, "control periods", error=CabinetConfigError)
    out["bus_cycle_s"] = period_s * ticks
    out["node_ids"] = list(bf.node_ids)
    accel = backend.get("accel_node", CabinetConfig.accel_node_id)
    if accel is not None:
        out["accel_node_id"] = accel
    return out


def read_bench_file(path: str | Path) -> tuple[str | None, dict[str, Any]]:
    """(robot file or None for the default robot, the cabinet's own table) of a bench file."""
    path = Path(path)
    data = read_toml(path, CabinetConfigError, "bench file")
    for key in data:  # a misspelt key must not leave the cabinet on a default (e.g. its period)
        if key not in BENCH_FILE_KEYS:
            raise CabinetConfigError(f"{path}: key '{key}': unknown key{did_you_mean(key, BENCH_FILE_KEYS)} "
                                     f"(known: {', '.join(sorted(BENCH_FILE_KEYS))})")
    period = number(data.get("period_s", 1e-3), f"{path}: key 'period_s'", PERIOD_MIN_S, PERIOD_MAX_S, "s",
                    error=CabinetConfigError)
    backend = data.get("backend", {})
    if isinstance(backend, str):
        backend = {"name": backend}
    if not isinstance(backend, dict):
        raise CabinetConfigError(f"{path}: key 'backend': must be a table with a 'name'")
    robot = data.get("robot")
    if robot is not None:
        if not isinstance(robot, str):
            raise CabinetConfigError(f"{path}: key 'robot': must be a path string")
        if not Path(robot).is_absolute():
            robot = str(path.parent / robot)
    return robot, table_from_bench(backend, period, str(path), path.parent)
