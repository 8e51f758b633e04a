"""The virtual cabinet's own configuration, read and checked by the cabinet itself.

Two sources: the cabinet's own table (:meth:`CabinetConfig.from_table`, its field names; what a
spawning backend writes), or a bench file whose ``[backend]`` table is a ``cabinet`` backend's
(:func:`read_bench_file`): the cabinet takes the keys that describe the cabinet (``can``,
``node_ids``, ``baud``, ``pace_serial``, ``bus_cycle_ticks`` × ``period_s`` — with a ``bus``
file its ``master.sync_period_ticks`` —, and the plant's
``fmu``, ``port_map``, ``q0_deg``, ``counter_offset``, ``parameters``) and passes over the keys
of the controller-side client (:data:`CLIENT_KEYS`); any other key is an error.
"""

from __future__ import annotations

import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping

from controller.config_file import did_you_mean, read_toml, type_problem
from controller.errors import UserError
from hil.backends.fmu import FmuBackendOptions


class CabinetConfigError(UserError):
    """A bad cabinet configuration; the message names the file and the key."""


@dataclass(frozen=True)
class CabinetConfig:
    """``can``: kwargs for ``can.Bus`` (e.g. ``{"interface": "socketcan", "channel": "vcan0"}``);
    ``node_ids``: the six drives' CANopen node IDs; ``bus_cycle_s``: plant time advanced per
    SYNC (s); ``serial_link``: a stable path to symlink the RS232 pty to (None: the pty path
    only); ``baud`` / ``pace_serial``: the RS232 rate and whether bytes are paced to it;
    ``heartbeat_ms``: the nodes' heartbeat period (ms); ``quick_stop_cycles``: bus cycles a quick
    stop holds zero speed (analog velocity mode); ``dialect``: the PDO set and mode the drives boot
with, ``"cia402"`` (the CiA 402 default set, mode 0: a standard master configures them) or
``"private"`` (today's controller-side client: see :mod:`hil.emulator.virtual_cabinet`);
``accel_node_id``: the end accelerometer's node ID; ``plant_step_s``: None (lockstep) the plant
advances one bus cycle per SYNC, a time (s, real time) the plant is stepped every
``plant_step_s`` of the wall clock and a SYNC only latches the RPDOs and samples the TPDOs
(:mod:`hil.emulator.plant_clock`). The plant: ``fmu``, ``port_map``, ``q0_deg``, ``counter_offset``,
    ``parameters`` as the ``fmu`` backend takes them (:class:`hil.backends.fmu.FmuBackendOptions`)."""

    can: Mapping[str, Any] = field(default_factory=lambda: {"interface": "virtual", "channel": "robot-hil"})
    node_ids: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    bus_cycle_s: float = 1e-3
    serial_link: str | None = None
    baud: int = 115200
    pace_serial: bool = True
    heartbeat_ms: int = 100
    quick_stop_cycles: int = 200
    dialect: str = "private"
    accel_node_id: int = 7
    plant_step_s: float | None = None
    fmu: str | None = None
    port_map: str | Mapping[str, str] | None = None
    q0_deg: tuple[float, ...] | None = None
    counter_offset: int = FmuBackendOptions.counter_offset
    parameters: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.can, Mapping) or "interface" not in self.can:
            raise ValueError("can must be a table with at least 'interface' (python-can kwargs)")
        if len(self.node_ids) != 6 or len(set(self.node_ids)) != 6 or not all(1 <= n <= 127 for n in self.node_ids):
            raise ValueError("the cabinet hosts exactly six drives (node_ids: six different "
                             "CANopen node IDs in 1..127)")
        if self.dialect not in ("cia402", "private"):
            raise ValueError(f"dialect must be 'cia402' or 'private', got {self.dialect!r}")
        if not 1 <= self.accel_node_id <= 127 or self.accel_node_id in self.node_ids:
            raise ValueError("accel_node_id must be a node ID in 1..127 that no drive has")
        if not self.bus_cycle_s > 0:
            raise ValueError(f"bus_cycle_s must be > 0, got {self.bus_cycle_s!r}")
        if self.plant_step_s is not None and not 0 < self.plant_step_s <= self.bus_cycle_s:
            raise ValueError(f"plant_step_s: a time in (0, bus_cycle_s] s or none, got {self.plant_step_s!r}")
        if self.baud <= 0 or self.heartbeat_ms <= 0 or self.quick_stop_cycles < 1:
            raise ValueError("baud and heartbeat_ms must be > 0, quick_stop_cycles >= 1")

    def plant_options(self) -> FmuBackendOptions:
        """The options of the plant the cabinet steps (the ``fmu`` backend's)."""
        return FmuBackendOptions(fmu=self.fmu, port_map=self.port_map, q0_deg=self.q0_deg,
                                 counter_offset=self.counter_offset, parameters=self.parameters)

    @classmethod
    def from_table(cls, table: Mapping[str, Any], source: str = "<dict>", where: str = "cabinet") -> "CabinetConfig":
        """A config from a table of its field names (lists become tuples); errors name ``source``
        and the key."""
        known = {f.name for f in fields(cls)}
        for key in table:
            if key not in known:
                raise CabinetConfigError(f"{source}: key '{where}.{key}': unknown key{did_you_mean(key, known)} "
                                         f"(known: {', '.join(sorted(known))})")
        hints = typing.get_type_hints(cls)
        kwargs = {}
        for key, value in table.items():
            must = type_problem(value, hints[key])
            if must is not None:
                raise CabinetConfigError(f"{source}: key '{where}.{key}': must be {must}, got {value!r}")
            kwargs[key] = tuple(value) if isinstance(value, list) else value
        try:
            return cls(**kwargs)
        except (TypeError, ValueError) as exc:
            raise CabinetConfigError(f"{source}: table '{where}': {exc}") from None


#: keys of a ``cabinet`` backend's bench table that the cabinet takes as they are
BENCH_KEYS = frozenset({"can", "node_ids", "baud", "pace_serial", "fmu", "port_map", "q0_deg",
                        "counter_offset", "parameters"})
#: keys of a ``cabinet`` backend's bench table that configure the controller-side client alone
CLIENT_KEYS = frozenset({"name", "cabinet", "serial_port", "serial_retries", "bitrate", "data_bitrate",
                         "allow_overload", "tpdo_timeout_cycles", "lockstep_timeout_s",
                         "heartbeat_timeout_s", "bringup_timeout_s", "trace", "start_hub"})
CLIENT_KEYS = CLIENT_KEYS | {"bus", "mode", "accel_node"}  # the client's CiA 402 master (hil.backends.cia402_client)


def table_from_bench(backend: Mapping[str, Any], period_s: float, source: str) -> dict[str, Any]:
    """The cabinet's own table from a bench file's ``[backend]`` table and ``period_s`` (s)."""
    out: dict[str, Any] = {}
    known = BENCH_KEYS | CLIENT_KEYS | {"bus_cycle_ticks"}
    for key, value in backend.items():
        if key in BENCH_KEYS:
            out[key] = value
        elif key not in known:
            raise CabinetConfigError(f"{source}: key 'backend.{key}': unknown key{did_you_mean(key, known)} "
                                     f"(known: {', '.join(sorted(known - {'name'}))})")
    ticks = backend.get("bus_cycle_ticks", 1)
    if not isinstance(ticks, int) or isinstance(ticks, bool) or ticks < 1:
        raise CabinetConfigError(f"{source}: key 'backend.bus_cycle_ticks': must be an integer >= 1, got {ticks!r}")
    bus = backend.get("bus")
    if isinstance(bus, str) and "bus_cycle_ticks" not in backend:  # the bus file's SYNC period
        from hil.canopen_master.busfile import BusFileError, load_bus_file

        try:
            ticks = load_bus_file(Path(source).parent / bus).master.sync_period_ticks
        except BusFileError as exc:
            raise CabinetConfigError(f"{source}: key 'backend.bus': {exc}") from None
    out["bus_cycle_s"] = period_s * ticks
    return out


#: the top-level keys of a bench file (the bench's own schema; a test keeps the two equal)
BENCH_FILE_KEYS = frozenset({"robot", "period_s", "realtime", "backend", "controller", "loop", "record_capacity_s",
                             "live", "recording"})


def read_bench_file(path: str | Path) -> tuple[str | None, dict[str, Any]]:
    """(robot file or None for the default robot, the cabinet's own table) of a bench file."""
    path = Path(path)
    data = read_toml(path, CabinetConfigError, "bench file")
    for key in data:  # a misspelt key must not leave the cabinet on a default (e.g. its period)
        if key not in BENCH_FILE_KEYS:
            raise CabinetConfigError(f"{path}: key '{key}': unknown key{did_you_mean(key, BENCH_FILE_KEYS)} "
                                     f"(known: {', '.join(sorted(BENCH_FILE_KEYS))})")
    period = data.get("period_s", 1e-3)
    if not isinstance(period, (int, float)) or isinstance(period, bool) or not (0 < period <= 0.1):
        raise CabinetConfigError(f"{path}: key 'period_s': must be a number in (0, 0.1] s, got {period!r}")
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
    return robot, table_from_bench(backend, float(period), str(path))
