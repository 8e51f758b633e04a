"""Options of the ``cabinet`` and ``drives`` backends (the ``[backend]`` table of a bench file),
checked where they are defined (:mod:`controller.checks`), and the table of a virtual cabinet
such a backend starts."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

from controller.checks import integer, positive
from hil.emulator.cabinet_config import DEFAULT_BUS_FILE
from hil.emulator.plant_host import PlantOptions

MAX_TIMEOUT_S = 3600.0  # the longest lockstep / heartbeat / bring-up timeout taken (s)


@dataclass(frozen=True)
class CabinetBackendOptions:
    """Options of the ``cabinet`` / ``drives`` backends (the ``[backend]`` table).

    ``can``: kwargs for ``can.Bus``; ``cabinet``: who runs the cabinet — ``"thread"``
    (this process, needs a ``virtual`` bus), ``"process"`` (spawned by this backend) or
    ``"external"`` (already running, or real drives); ``serial_port``: the RS232 device
    (default: the spawned cabinet's pty); ``bus``: the bus file the CiA 402 master boots and runs
    (:mod:`hil.canopen_master`; default for ``cabinet``: ``hil/benches/cabinet_analog.bus.toml``,
    the analog velocity mode −1); ``mode``: "csv" / "csp" / "analog" for every node of it;
    ``bus_cycle_ticks``: SYNC every N control periods (default: the bus file's
    ``sync_period_ticks``); ``bitrate`` / ``data_bitrate``: of the real bus, for the bus-load
    check (``data_bitrate`` set: CAN FD with bit-rate switch); ``allow_overload``: run in real
    time even when the cycle would not fit that bus (emulated buses); ``accel_node``: the node
    ID of an accelerometer sending x, y, z (REAL64, m/s²) in its TPDO1..3 every SYNC (None:
    none). The plant options (``fmu``, ``port_map``, ``q0_deg``, ``counter_offset``,
    ``parameters``) configure a cabinet this backend starts.
    """

    can: Mapping[str, Any] = field(default_factory=lambda: {"interface": "virtual", "channel": "robot-hil"})
    cabinet: str = "thread"
    serial_port: str | None = None
    baud: int = 115200
    pace_serial: bool = True
    serial_retries: int = 3
    bus_cycle_ticks: int | None = None
    bitrate: int = 1_000_000
    data_bitrate: int | None = None
    allow_overload: bool = False
    tpdo_timeout_cycles: int = 5
    lockstep_timeout_s: float = 0.5
    heartbeat_timeout_s: float = 1.0
    bringup_timeout_s: float = 30.0
    trace: str | None = None
    start_hub: bool = True
    fmu: str | None = None
    port_map: str | Mapping[str, str] | None = None
    q0_deg: tuple[float, ...] | None = None
    counter_offset: int = PlantOptions.counter_offset
    parameters: Mapping[str, Any] = field(default_factory=dict)
    bus: str | None = None
    mode: str | None = None
    accel_node: int | None = 7

    def __post_init__(self) -> None:
        if self.cabinet not in ("thread", "process", "external"):
            raise ValueError(f"cabinet must be 'thread', 'process' or 'external', got {self.cabinet!r}")
        if not isinstance(self.can, Mapping) or "interface" not in self.can:
            raise ValueError("can must be a table with at least 'interface' (python-can kwargs)")
        if self.cabinet == "thread" and self.can.get("interface") != "virtual":
            raise ValueError("cabinet = 'thread' needs can.interface = 'virtual'; use 'process' "
                             "or 'external' for other buses")
        if self.bus_cycle_ticks is not None:
            integer(self.bus_cycle_ticks, "bus_cycle_ticks", 1, 1000, "control periods", error=ValueError)
        for name in ("lockstep_timeout_s", "heartbeat_timeout_s", "bringup_timeout_s"):
            positive(getattr(self, name), name, MAX_TIMEOUT_S, "s", error=ValueError)
        integer(self.tpdo_timeout_cycles, "tpdo_timeout_cycles", 1, 10**6, "cycles", error=ValueError)
        integer(self.serial_retries, "serial_retries", 0, 100, error=ValueError)
        if self.mode is not None and self.mode not in ("csv", "csp", "analog"):
            raise ValueError(f"mode: 'csv', 'csp' or 'analog' (overrides every node of the bus file), got {self.mode!r}")
        if self.accel_node is not None:
            integer(self.accel_node, "accel_node", 1, 127, "CANopen node ID", error=ValueError)

    @property
    def bus_file(self) -> str:
        """The bus file to run (``bus``, or the emulated cabinet's analog velocity set)."""
        return self.bus if self.bus is not None else str(DEFAULT_BUS_FILE)

    def cabinet_table(self, period_s: float, node_ids: tuple[int, ...], sync_period_ticks: int) -> dict[str, Any]:
        """The configuration table of a virtual cabinet this backend starts (the cabinet's own
        keys, plain values; see :mod:`hil.emulator.cabinet_config`): the bus file's ``node_ids``,
        a bus cycle of ``period_s`` (the control period, s) × ``sync_period_ticks``."""
        table = {"can": dict(self.can), "node_ids": list(node_ids),
                 "bus_cycle_s": period_s * sync_period_ticks,
                 "serial_link": self.serial_port if self.cabinet != "external" else None,
                 "baud": self.baud, "pace_serial": self.pace_serial, "fmu": self.fmu,
                 "port_map": self.port_map if not isinstance(self.port_map, Mapping) else dict(self.port_map),
                 "q0_deg": None if self.q0_deg is None else list(self.q0_deg),
                 "counter_offset": self.counter_offset, "parameters": dict(self.parameters),
                 "accel_node_id": self.accel_node}
        return {k: v for k, v in table.items() if v is not None}


@dataclass(frozen=True)
class DrivesBackendOptions(CabinetBackendOptions):
    """Defaults of the ``drives`` backend: real CiA 402 drives on ``can0``, the cabinet's own
    RS232 port (``serial_port`` required), nothing started by the bench; a bus file required."""

    can: Mapping[str, Any] = field(default_factory=lambda: {"interface": "socketcan", "channel": "can0"})
    cabinet: str = "external"
    accel_node: int | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.bus is None:  # never the emulator's analog velocity set on a real drive by default
            raise ValueError("the drives backend needs a bus file (bus = \"FILE.bus.toml\", see the README's "
                             "'Real drives'): real CiA 402 drives are configured from it")
