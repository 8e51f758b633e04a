"""The cabinet backend: the controller-side client of a CiA 402 servo cabinet over CAN + RS232.

The same class drives the virtual cabinet (``hil.emulator``) and real drives (backend name
``drives``): nothing here assumes the emulator is on the other end (what both ends share is
:mod:`hil.wire`; the emulator is only started from here, configured by its own table). The CAN side is a python-can
configuration passed through to ``can.Bus`` (``socketcan`` on ``vcan0``/``can0``, ``virtual``
in-process, ``socketcand`` through ``robot-hil canhub`` where the kernel has no SocketCAN).

Bring-up (``open`` / ``power_on``): start the cabinet if this backend owns it (``cabinet =
"thread"`` on a virtual bus, ``"process"`` for its own process; ``"external"``: already running
or real drives); wait for every node's heartbeat; check the device type over SDO (CiA 402);
NMT start; read every axis's absolute position over RS232 (retries on checksum errors) and the
incremental counters and statuswords over SDO, latched together before the first SYNC.

Per tick (``write``): per drive an RPDO (controlword: ENABLE OPERATION when the controller
enables the axis, SHUTDOWN otherwise; the DA code; the tick counter), then SYNC; the cabinet
answers with the TPDOs (statusword, counter, error code). In lockstep (virtual time) ``write``
waits for the six TPDOs of the cycle, so that the run is bit-identical to the in-process FMU
backend; in real time ``read`` takes the latest TPDOs. Feedback carries the SYNC it answers (the
n-th cyclic frame of a node answers the n-th SYNC: CAN keeps one sender's order), so a frame
later than the lockstep wait is never taken for the next cycle's. TPDOs missing or stale for
``tpdo_timeout_cycles`` cycles in a row, a heartbeat older than ``heartbeat_timeout_s``, or a
SYNC this client did not send (a second SYNC producer) turn ``Sensors.link_ok`` false (the
controller quick-stops and faults). Only 11-bit frames are taken.

With ``bus = "FILE.bus.toml"`` the CAN side is the bus-file CiA 402 master instead
(:mod:`hil.backends.cia402_client`, :mod:`hil.canopen_master`): standard PDOs, the joint speed
as 0x60FF (CSV) or the setpoint as 0x607A (CSP), ``mode`` overriding every node's. A process
cabinet runs under :mod:`hil.backends.child_guard`: it never outlives the bench.
"""

from __future__ import annotations

import atexit
import json
import logging
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from controller.frames import AbsolutePosition, Actuators, DriveStatus, Sensors
from controller.robot import Robot
from hil.backends.fmu import FmuBackendOptions
from hil.io import BackendABC, BackendError
from hil.wire import canopen_frames as P
from hil.wire.cia402 import Command, ErrorCode, State, controlword_for, state_from_statusword

log = logging.getLogger("robot_hil.backend.cabinet")

#: the drive error code (0x603F, EMCY) of each :class:`DriveStatus` fault, both ways
ERROR_CODES: dict[DriveStatus, int] = {
    DriveStatus.FAULT: ErrorCode.GENERIC,
    DriveStatus.FAULT_OVERSPEED: ErrorCode.VELOCITY_SPEED_CONTROLLER,
    DriveStatus.FAULT_TORQUE: ErrorCode.CONTINUOUS_OVER_CURRENT,
    DriveStatus.FAULT_FOLLOWING: ErrorCode.FOLLOWING_ERROR,
}
_STATUS_OF_CODE = {v: k for k, v in ERROR_CODES.items()}


def drive_status(statusword: int, error_code: int) -> DriveStatus:
    """The bench's :class:`DriveStatus` of a drive reporting this statusword and error code
    (CiA 402 state table; a fault with an error code not in :data:`ERROR_CODES` is FAULT)."""
    st = state_from_statusword(statusword)
    if st in (State.FAULT, State.FAULT_REACTION_ACTIVE):
        return _STATUS_OF_CODE.get(error_code, DriveStatus.FAULT)
    if st is State.OPERATION_ENABLED:
        return DriveStatus.ENABLED
    if st is State.NOT_READY_TO_SWITCH_ON:
        return DriveStatus.NOT_READY
    return DriveStatus.READY


@dataclass(frozen=True)
class CabinetBackendOptions:
    """Options of the ``cabinet`` / ``drives`` backends (the ``[backend]`` table).

    ``can``: kwargs for ``can.Bus``; ``cabinet``: who runs the cabinet — ``"thread"``
    (this process, needs a ``virtual`` bus), ``"process"`` (spawned by this backend) or
    ``"external"`` (already running, or real drives); ``serial_port``: the RS232 device
    (default: the spawned cabinet's pty); ``bus_cycle_ticks``: SYNC every N control periods;
    ``bitrate`` / ``data_bitrate``: of the real bus, for the bus-load check (``data_bitrate``
    set: CAN FD with bit-rate switch); ``allow_overload``: run in real time even when the
    cycle would not fit that bus (emulated buses). The plant options (``fmu``, ``port_map``,
    ``q0_deg``, ``counter_offset``, ``parameters``) configure a cabinet this backend starts.
    ``bus``: a bus file (CiA 402 master, :mod:`hil.canopen_master`) instead of the private PDO
    set; ``mode``: "csv" / "csp" for every node of it; ``accel_node``: the node ID of an
    accelerometer sending x, y, z (REAL64, m/s²) in its TPDO1..3 every SYNC (None: none).
    """

    can: Mapping[str, Any] = field(default_factory=lambda: {"interface": "virtual", "channel": "robot-hil"})
    cabinet: str = "thread"
    node_ids: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    serial_port: str | None = None
    baud: int = 115200
    pace_serial: bool = True
    serial_retries: int = 3
    bus_cycle_ticks: int = 1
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
    counter_offset: int = FmuBackendOptions.counter_offset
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
        if len(self.node_ids) != 6:
            raise ValueError("node_ids: six CANopen node IDs required")
        if self.bus_cycle_ticks < 1:
            raise ValueError("bus_cycle_ticks must be >= 1")
        bad = [n for n in self.node_ids if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 127]
        if bad or len(set(self.node_ids)) != len(self.node_ids):
            raise ValueError(f"node_ids: six different CANopen node IDs in 1..127, got {list(self.node_ids)}")
        for name in ("lockstep_timeout_s", "heartbeat_timeout_s", "bringup_timeout_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name}: a finite time > 0 s, got {v!r}")
        if isinstance(self.tpdo_timeout_cycles, bool) or not isinstance(self.tpdo_timeout_cycles, int) \
                or self.tpdo_timeout_cycles < 1:
            raise ValueError(f"tpdo_timeout_cycles: an integer >= 1, got {self.tpdo_timeout_cycles!r}")
        if self.mode is not None and self.mode not in ("csv", "csp"):
            raise ValueError(f"mode: 'csv' or 'csp' (overrides every node of the bus file), got {self.mode!r}")
        if self.accel_node is not None and (isinstance(self.accel_node, bool) or not 1 <= self.accel_node <= 127
                                            or self.accel_node in self.node_ids):
            raise ValueError(f"accel_node: a CANopen node ID in 1..127 other than the drives', got {self.accel_node!r}")
        if self.mode is not None and self.bus is None:
            raise ValueError("mode: needs a bus file (bus = \"...\")")

    def cabinet_table(self, period_s: float, sync_ticks: int | None = None,
                      plant_step_s: float | None = None) -> dict[str, Any]:
        """The configuration table of a virtual cabinet this backend starts (the cabinet's own
        keys, plain values; see :mod:`hil.emulator.cabinet_config`); ``period_s``: the control
        period; ``sync_ticks``: control periods per SYNC (default ``bus_cycle_ticks``);
        ``plant_step_s``: real time, the plant on the wall clock in steps of this (s)."""
        table = {"can": dict(self.can), "node_ids": list(self.node_ids),
                 "bus_cycle_s": period_s * (sync_ticks or self.bus_cycle_ticks), "plant_step_s": plant_step_s,
                 "serial_link": self.serial_port if self.cabinet != "external" else None,
                 "baud": self.baud, "pace_serial": self.pace_serial, "fmu": self.fmu,
                 "port_map": self.port_map if not isinstance(self.port_map, Mapping) else dict(self.port_map),
                 "q0_deg": None if self.q0_deg is None else list(self.q0_deg),
                 "counter_offset": self.counter_offset, "parameters": dict(self.parameters),
                 # a bus file: the drives boot as CiA 402 drives (the master sets them up)
                 "dialect": "cia402" if self.bus is not None else None}
        return {k: v for k, v in table.items() if v is not None}


@dataclass(frozen=True)
class DrivesBackendOptions(CabinetBackendOptions):
    """Defaults of the ``drives`` backend: real CiA 402 drives on ``can0``, the cabinet's own
    RS232 port (``serial_port`` required), nothing started by the bench. Real drives run on the
    wall clock: the bench runs in real time; ``lockstep_on_real_drives = true`` allows virtual
    time (SYNCs as fast as the drives answer) for drive simulators that step once per SYNC."""

    can: Mapping[str, Any] = field(default_factory=lambda: {"interface": "socketcan", "channel": "can0"})
    cabinet: str = "external"
    accel_node: int | None = None
    lockstep_on_real_drives: bool = False

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.lockstep_on_real_drives, bool):
            raise ValueError(f"lockstep_on_real_drives: true or false, got {self.lockstep_on_real_drives!r}")
        if self.bus is None:  # never the emulator's private PDO set on a real drive
            raise ValueError("the drives backend needs a bus file (bus = \"FILE.bus.toml\", see the README's "
                             "'Real drives'): real CiA 402 drives are configured from it; without one the "
                             "emulated cabinet's private PDO layout would reach a drive's 0x60FF as a garbage "
                             "velocity")


class CabinetBackend(BackendABC):
    """Backend ``cabinet`` (and ``drives``): see the module docstring."""

    name = "cabinet"
    options_class = CabinetBackendOptions
    supported_faults = ("can_drop", "can_delay", "serial_checksum", "drive_fault", "cabinet_kill", "plant_error")

    def __init__(self, robot: Robot, period_s: float, options: CabinetBackendOptions | None = None) -> None:
        self.robot = robot
        self.period_s = period_s
        self.options = options or CabinetBackendOptions()
        self.lockstep = True  # the bench sets False for real-time runs
        self.nodes = tuple(self.options.node_ids)
        self._status = np.zeros(6, dtype=np.int64)
        self._counts = np.zeros(6, dtype=np.int64)
        self._error = np.zeros(6, dtype=np.int64)
        self._accel = np.zeros(3)
        self._n_frames = 9  # per cycle: six drive TPDOs + three accelerometer frames
        # freshness: the SYNCs each cyclic frame has answered (CAN keeps one sender's order, so
        # the n-th frame answers the n-th SYNC: a late frame is not taken for the next cycle's)
        self._answers = [0] * self._n_frames
        self._n_got = 0  # frames answering the last SYNC
        self._lock = threading.Lock()
        self._cycle_done = threading.Event()
        self._missing_cycles = 0
        self._heartbeat = [0.0] * 6
        self._link_ok = True
        self.link_message = ""
        self.cycles = 0
        self.missed_cycles = 0
        self.tick = 0
        self.emcy: list[tuple[int, int]] = []
        self.cabinet = None
        self._proc: subprocess.Popen | None = None
        self._hub = None
        self.network = None
        self._trace = None
        self._tmp: str | None = None  # temp dir of a spawned cabinet
        self.bus_load = None
        self._clear_fault_at: tuple[int, int] | None = None
        # SYNC → last TPDO of the cycle, ns (a ring of the last 2**16 cycles, for benchmarks)
        self.cycle_ns = np.zeros(1 << 16, dtype=np.int64)
        self._t_sync = 0
        self.client = None  # the bus-file CiA 402 client (hil.backends.cia402_client), with ``bus``
        self.events: list[tuple[int, str]] = []  # (tick, text) for the recording's marks

    # ------------------------------------------------------------------ bring-up
    def open(self) -> None:
        o = self.options
        self._check_bus_load()
        self._ensure_hub()
        if o.cabinet == "thread":
            from hil.emulator.virtual_cabinet import Cabinet, CabinetError

            try:
                self.cabinet = Cabinet.from_table(self.robot, self._cabinet_table()).start()
            except CabinetError as exc:
                raise BackendError(str(exc)) from None
            self.serial_port = self.cabinet.serial.port
        elif o.cabinet == "process":
            self.serial_port = self._spawn()
        elif o.bus is not None and not self._rs232_nodes():
            self.serial_port = None  # every absolute position comes through 0x6064
        else:
            if not o.serial_port:
                raise BackendError("backend serial_port: required with cabinet = 'external' (the RS232 "
                                   "device of the absolute encoders, e.g. /dev/ttyUSB0)")
            self.serial_port = o.serial_port
        try:
            self._connect_bus() if o.bus is not None else self._connect()
        except BaseException:
            self.close()
            raise

    def _bus_file(self):
        if getattr(self, "_bf", None) is None:
            from hil.backends.cia402_client import load_for_bench

            self._bf = load_for_bench(self.options.bus, self.options.mode, self.robot)
        return self._bf

    def _rs232_nodes(self) -> list[int]:
        """Positions (0-based) of the bus file's nodes whose absolute position comes over RS232."""
        return [i for i, nd in enumerate(self._bus_file().nodes) if nd.absolute_source == "rs232"]

    def _connect_bus(self) -> None:
        from hil.backends.cia402_client import Cia402Client

        o = self.options
        self.client = Cia402Client(self.robot, self.period_s, self._bus_file(), o.can,
                                   tpdo_timeout_cycles=o.tpdo_timeout_cycles,
                                   lockstep_timeout_s=o.lockstep_timeout_s,
                                   heartbeat_timeout_s=o.heartbeat_timeout_s, accel_node=o.accel_node)
        self.client.lockstep = self.lockstep
        self.nodes = tuple(nd.node_id for nd in self.client.file.nodes)
        self.client.boot()
        self.events = self.client.events
        self.cycle_ns = self.client.master.cycle_ns  # SYNC → the cycle's last answer, ns

    def _sync_ticks(self) -> int:
        """Control periods per SYNC: the bus file's ``sync_period_ticks``, else ``bus_cycle_ticks``."""
        return self._bus_file().master.sync_period_ticks if self.options.bus is not None else self.options.bus_cycle_ticks

    def _cabinet_table(self) -> dict[str, Any]:
        """The table of the cabinet this backend starts: its SYNC period, and in real time its
        plant on the wall clock in steps of the control period."""
        return self.options.cabinet_table(self.period_s, self._sync_ticks(),
                                          None if self.lockstep else self.period_s)

    def _check_bus_load(self) -> None:
        from hil.transport.busload import CanFrameSpec, bus_load, cabinet_schedule

        o = self.options
        fd = o.data_bitrate is not None
        if o.bus is not None:  # SYNC + the bus file's every-SYNC PDOs (+ the accelerometer's three)
            ps = [p for nd in self._bus_file().nodes for p in nd.rpdo + nd.tpdo if p.synchronous]
            frames = [CanFrameSpec(0)] + [CanFrameSpec(p.layout.size) for p in ps]
            if o.accel_node is not None:
                frames += [CanFrameSpec(P.ACCEL.size)] * len(P.ACCEL_COB_IDS)
        else:
            frames = cabinet_schedule(n_drives=6, rpdo_dlc=P.RPDO.size, tpdo_dlc=P.TPDO.size)
            frames += [CanFrameSpec(P.ACCEL.size)] * len(P.ACCEL_COB_IDS)
        if fd:
            frames = [CanFrameSpec(f.dlc, fd=True) for f in frames]
        cycle = self.period_s * self._sync_ticks()
        self.bus_load = bl = bus_load(frames, cycle, o.bitrate, o.data_bitrate)
        key = f"{o.bus}: master.sync_period_ticks" if o.bus is not None else "bus_cycle_ticks"
        msg = (f"bus load: {len(frames)} frames every {cycle * 1e3:g} ms ({key} = {self._sync_ticks()}) "
               f"at {o.bitrate / 1e6:g} Mbit/s"
               f"{' (CAN FD, data ' + format(o.data_bitrate / 1e6, 'g') + ' Mbit/s)' if fd else ''}: "
               f"{bl.load * 100:.0f} % of a real bus")
        if not bl.fits:
            msg += " — does not fit: " + bl.advice(control_period_s=self.period_s)
        elif bl.warn:
            msg += " — fits, above 70 %: " + bl.advice(control_period_s=self.period_s)
        self.bus_load_message = msg
        print(f"cabinet backend: {msg}", file=sys.stderr)
        if not self.lockstep and not bl.fits and not o.allow_overload:
            raise BackendError(f"refusing a real-time run: {msg} (set allow_overload = true for an "
                               "emulated bus)")

    def _ensure_hub(self) -> None:
        o = self.options
        if o.can.get("interface") != "socketcand" or not o.start_hub:
            return
        import socket

        import errno
        from dataclasses import replace

        from hil.transport.canhub import CanHub, CanHubError
        from hil.transport.hub_process import HubProcess

        # real time: the hub in a process of its own (its forwarding off the loop's interpreter lock)
        Hub = CanHub if self.lockstep else HubProcess
        host, port = o.can.get("host", "127.0.0.1"), int(o.can.get("port", 29536))
        if port == 0:  # a private hub on a free port, for this bench alone
            try:
                self._hub = Hub(host, 0).start()
            except CanHubError as exc:
                raise BackendError(str(exc)) from None
            self.options = replace(o, can={**o.can, "port": self._hub.port})
            return
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex((host, port)) == 0:
                return  # a hub is already listening
        hub = Hub(host, port)
        try:
            hub.start()
        except CanHubError as exc:
            if exc.errno != errno.EADDRINUSE:
                raise BackendError(str(exc)) from None
            return  # another bench started one in the meantime: join it
        self._hub = hub

    @classmethod
    def isolated_options(cls, options: Mapping[str, Any], tag: str) -> dict[str, Any] | None:
        """The bench file's backend options with a bus of this run's own, for runs side by side
        (sweeps): a private hub (``port = 0``) for ``socketcand``, a channel named after ``tag``
        for ``virtual``; None for a real bus (``socketcan``, an adapter), which cannot be private."""
        out = dict(options)
        can = dict(out.get("can") or cls.options_class().can)
        if can.get("interface") == "socketcand" and out.get("start_hub", True):
            can["port"] = 0
        elif can.get("interface") == "virtual":
            can["channel"] = f"{can.get('channel', 'robot-hil')}-{tag}"
        else:
            return None
        out["can"] = can
        return out

    def _spawn(self) -> str:
        o = self.options
        self._tmp = tempfile.mkdtemp(prefix="robot-hil-cabinet-")
        cfg = Path(self._tmp) / "cabinet.json"
        cfg.write_text(json.dumps({"robot": self.robot.source, "cabinet": self._cabinet_table()}))
        ready = Path(self._tmp) / "ready"
        from hil.backends.child_guard import guarded_popen

        # the cabinet never outlives this process (parent-death signal, pipe watchdog, temp dir removed);
        # its log goes to a file in its temp dir: a pipe nobody reads would block it after 64 KiB
        log_path = Path(self._tmp) / "cabinet.log"
        with open(log_path, "w") as log_file:
            self._proc, self._guard_w = guarded_popen(
                ["hil.emulator.virtual_cabinet", "--config-json", str(cfg), "--ready-file", str(ready)],
                remove=self._tmp, stdout=log_file, stderr=subprocess.STDOUT)
        atexit.register(self._at_exit)
        if not self.lockstep:  # real time: the cabinet's answers must not wait for a core
            from hil.transport.rt_priority import raise_to_fifo

            print(f"cabinet backend: {raise_to_fifo([self._proc.pid], 'cabinet process')}", file=sys.stderr)
        deadline = time.monotonic() + o.bringup_timeout_s
        while not ready.exists():
            if self._proc.poll() is not None:
                out = log_path.read_text(errors="replace") if log_path.exists() else ""
                raise BackendError(f"the cabinet process exited ({self._proc.returncode}) during start-up:\n{out[-2000:]}")
            if time.monotonic() > deadline:
                self._kill()
                raise BackendError(f"the cabinet process did not come up within {o.bringup_timeout_s} s")
            time.sleep(0.02)
        return ready.read_text()

    def _connect(self) -> None:
        import can
        import canopen

        o = self.options
        logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)
        from hil.backends.cia402_client import standard_frames_only

        try:  # 11-bit frames only: a 29-bit frame numbered like a TPDO is another frame
            bus = can.Bus(**standard_frames_only(o.can))
        except Exception as exc:  # python-can raises several types for a bad config
            raise BackendError(f"cannot open the CAN bus {dict(o.can)}: {exc}") from None
        self.network = canopen.Network(bus)
        if o.trace:
            from hil.transport.trace import TraceLog

            self._trace = TraceLog(o.trace)
            self.network.listeners.append(self._trace)
        self.remote = []
        for i, nid in enumerate(self.nodes):
            node = canopen.RemoteNode(nid, canopen.import_od(str(P.EDS_PATH), node_id=nid))
            self.network.add_node(node)
            self.remote.append(node)
            self.network.subscribe(P.TPDO1_BASE + nid, self._make_tpdo_cb(i))
            self.network.subscribe(P.HEARTBEAT_BASE + nid, self._make_heartbeat_cb(i))
            self.network.subscribe(P.EMCY_BASE + nid, self._make_emcy_cb(i))
        for j, cob in enumerate(P.ACCEL_COB_IDS):
            self.network.subscribe(cob, self._make_accel_cb(j))
        # this client's own SYNCs are not received back: a SYNC heard is another producer's
        self.network.subscribe(P.SYNC, self._foreign_sync)
        self.network.connect()
        deadline = time.monotonic() + o.bringup_timeout_s
        while not all(self._heartbeat):
            if time.monotonic() > deadline:
                missing = [n for n, h in zip(self.nodes, self._heartbeat) if not h]
                raise BackendError(f"no heartbeat from CANopen node(s) {missing} within "
                                   f"{o.bringup_timeout_s} s on {dict(o.can)}")
            time.sleep(0.01)
        for node in self.remote:
            try:
                dev = node.sdo[P.OD_DEVICE_TYPE].raw
            except Exception as exc:
                raise BackendError(f"node {node.id}: SDO read of the device type failed: {exc}") from None
            if dev & 0xFFFF != P.CIA402_PROFILE:
                raise BackendError(f"node {node.id}: device type 0x{dev:08X} is not a CiA 402 drive")
        self.network.nmt.state = "OPERATIONAL"  # NMT start, all nodes
        time.sleep(0.05)

    def power_on(self) -> tuple[list[AbsolutePosition], np.ndarray]:
        from hil.backends.rs232_client import SerialLinkError, read_absolute

        o = self.options
        if self.client is not None:
            return self._power_on_bus()
        try:
            absolute, self.serial_retries_used = read_absolute(
                self.serial_port, list(self.nodes), baud=o.baud, retries=o.serial_retries)
        except SerialLinkError as exc:
            raise BackendError(str(exc)) from None
        for i, node in enumerate(self.remote):
            try:
                self._counts[i] = node.sdo[P.OD_POSITION_COUNTER].raw
                self._status[i] = node.sdo[P.OD_STATUSWORD].raw
                self._error[i] = node.sdo[P.OD_ERROR_CODE].raw
            except Exception as exc:
                raise BackendError(f"node {node.id}: SDO read at power-on failed: {exc}") from None
        try:  # the accelerometer's value at power-on (then it comes with every cycle)
            for j in range(3):
                self._accel[j] = self.remote[0].sdo[P.OD_ACCEL][j + 1].raw
        except Exception as exc:
            log.warning("no power-on accelerometer reading over SDO: %s", exc)
        return absolute, self._counts.copy()

    def _power_on_bus(self) -> tuple[list[AbsolutePosition], np.ndarray]:
        from hil.backends.rs232_client import SerialLinkError, read_absolute

        c, o = self.client, self.options
        rs = self._rs232_nodes()
        absolute = c.absolute_from_feedback([i for i in range(6) if i not in rs])
        self.serial_retries_used = 0
        if rs:
            ids = [c.file.nodes[i].node_id for i in rs]
            try:
                got, self.serial_retries_used = read_absolute(self.serial_port, ids, baud=o.baud,
                                                              retries=o.serial_retries)
            except SerialLinkError as exc:
                raise BackendError(str(exc)) from None
            absolute.update(zip(rs, got))
        return [absolute[i] for i in range(6)], c.counts()

    # ------------------------------------------------------------------ callbacks (notifier thread)
    def _make_tpdo_cb(self, i: int):
        def cb(can_id: int, data: bytearray, timestamp: float) -> None:
            if len(data) != P.TPDO.size:
                return
            sw, cnt, err = P.TPDO.unpack(data)
            self._status[i], self._counts[i], self._error[i] = sw, cnt, err
            self._arrived(i)
        return cb

    def _make_accel_cb(self, j: int):
        def cb(can_id: int, data: bytearray, timestamp: float) -> None:
            if len(data) != P.ACCEL.size:
                return
            (self._accel[j],) = P.ACCEL.unpack(data)
            self._arrived(6 + j)
        return cb

    def _arrived(self, k: int) -> None:
        with self._lock:
            if self._answers[k] < self.cycles:  # no answer to a SYNC not sent yet
                self._answers[k] += 1
                if self._answers[k] == self.cycles:
                    self._n_got += 1
                    if self._n_got == self._n_frames:
                        self.cycle_ns[self.cycles & 0xFFFF] = time.perf_counter_ns() - self._t_sync
                        self._cycle_done.set()

    def _foreign_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self._lose_link(f"a second SYNC producer on 0x{can_id:03X} (a SYNC this client did not send)")

    def _make_heartbeat_cb(self, i: int):
        def cb(can_id: int, data: bytearray, timestamp: float) -> None:
            self._heartbeat[i] = time.monotonic()
        return cb

    def _make_emcy_cb(self, i: int):
        def cb(can_id: int, data: bytearray, timestamp: float) -> None:
            if len(data) >= 2:
                code = int.from_bytes(data[:2], "little")
                self.emcy.append((self.nodes[i], code))
                if code == P.EMCY_PLANT_FAILED:
                    self._lose_link(f"node {self.nodes[i]}: EMCY 0x{code:04X}, the cabinet's plant failed")
        return cb

    # ------------------------------------------------------------------ per tick
    def read(self, sensors: Sensors) -> None:
        if self.client is not None:
            return self.client.read(sensors)
        for i in range(6):
            sensors.counts[i] = self._counts[i]
            sensors.status[i] = drive_status(int(self._status[i]), int(self._error[i]))
        sensors.accel_mps2[:] = self._accel
        if self._link_ok:
            now, limit = time.monotonic(), self.options.heartbeat_timeout_s
            if now - min(self._heartbeat) > limit:
                late = [n for n, h in zip(self.nodes, self._heartbeat) if now - h > limit]
                self._lose_link(f"no heartbeat from node(s) {late} for {limit} s")
        sensors.link_ok = self._link_ok
        sensors.link_why = self.link_message

    def _lose_link(self, why: str) -> None:
        if self._link_ok:
            self._link_ok = False
            self.link_message = why
            log.error("cabinet link lost: %s", why)

    def write(self, actuators: Actuators) -> None:
        self.tick += 1
        link_ok = self.client.link_ok if self.client is not None else self._link_ok
        if self._clear_fault_at is not None and self.tick >= self._clear_fault_at[0] and link_ok:
            node = self._clear_fault_at[1]
            self._clear_fault_at = None
            self.inject(node, "drive_fault", 0)  # the fault's cause goes away; the drive stays latched
        if self.client is not None:
            c = self.client
            c.lockstep = self.lockstep
            c.write(actuators)
            self.cycles, self.missed_cycles = c.master.syncs, c.missed_cycles
            return
        if (self.tick - 1) % self.options.bus_cycle_ticks:
            return
        counter = self.tick & 0xFFFF
        for i, nid in enumerate(self.nodes):
            cw = controlword_for(state_from_statusword(int(self._status[i])),
                                 bool(actuators.enable[i]), bool(actuators.fault_reset[i]))
            code = max(-32768, min(32767, int(actuators.da_code[i])))
            self._send(P.RPDO1_BASE + nid, P.RPDO.pack(cw, code, counter, 0))
        if not self.lockstep and self.cycles and self._link_ok:
            # real time: the previous cycle's frames not all in is counted; feedback that answers a
            # SYNC tpdo_timeout_cycles or more before the last one is stale: the link is lost
            lag = self.cycles - min(self._answers)
            if lag:
                self.missed_cycles += 1
            if lag >= self.options.tpdo_timeout_cycles:
                self._missing_cycles = lag
                self._lose_link(self._stale_message())
        with self._lock:
            self._n_got = 0
            self._cycle_done.clear()
            self.cycles += 1
            self._t_sync = time.perf_counter_ns()
        self._send(P.SYNC, b"")
        if self.lockstep and self._link_ok:
            if not self._cycle_done.wait(self.options.lockstep_timeout_s):
                self._missed()
            else:
                self._missing_cycles = 0

    def _send(self, cob_id: int, data: bytes) -> None:
        self.network.send_message(cob_id, data)
        if self._trace is not None:  # the trace holds both directions
            self._trace.log_tx(cob_id, data, time.time())

    def _missed(self) -> None:
        if not self._link_ok:
            return
        self.missed_cycles += 1
        self._missing_cycles += 1
        if self._missing_cycles >= self.options.tpdo_timeout_cycles:
            self._lose_link(self._stale_message())

    def _stale_message(self) -> str:
        late = [n for n, a in zip(self.nodes + (P.ACCEL_NODE,) * 3, self._answers) if a < self.cycles]
        return (f"TPDOs of node(s) {sorted(set(late))} missing for {self._missing_cycles} cycles "
                f"(the latest answers SYNC {min(self._answers)} of {self.cycles}: stale)")

    def monitor(self, out: np.ndarray) -> None:
        pass

    # ------------------------------------------------------------------ fault injection
    def inject_fault(self, name: str, **params: Any) -> None:
        """The bench's named faults through object 0x2100 or the process; ``params`` as
        :func:`hil.faults.make_fault` hands them on (checked, defaults filled in)."""
        if name == "can_drop":
            self.inject(self.nodes[params["axis"] - 1], "drop_tpdo", params["frames"])
        elif name == "can_delay":
            self.inject(self.nodes[0], "delay_tpdo_us", params["us"])
        elif name == "serial_checksum":
            self.inject(self.nodes[0], "corrupt_serial", params["count"])
        elif name == "drive_fault":
            node = self.nodes[params["axis"] - 1]
            self.inject(node, "drive_fault", ERROR_CODES[params["code"]])
            self._clear_fault_at = (self.tick + params["ticks"], node)
        elif name == "cabinet_kill":
            self.kill_cabinet()
        elif name == "plant_error":
            self.inject(self.nodes[0], "plant_error", 1)
        else:
            super().inject_fault(name, **params)

    def kill_cabinet(self) -> None:
        """End the cabinet abruptly: SIGKILL its process, or silence the in-process one."""
        if self._proc is not None:
            self._proc.kill()
            self._proc.wait()
        elif self.cabinet is not None:
            self.cabinet.stop()
            self.cabinet = None
        else:
            raise BackendError("cabinet_kill: this backend did not start the cabinet (cabinet = 'external')")

    def inject(self, node: int, kind: str, value: int) -> None:
        """Fault injection through the drive's manufacturer object 0x2100 (SDO):
        ``drop_tpdo`` (next N), ``delay_tpdo_us``, ``corrupt_serial`` (next N), ``drive_fault``
        (error code, 0 clears), ``plant_error`` (1: the cabinet's plant fails at the next cycle)."""
        sub = {"drop_tpdo": 1, "delay_tpdo_us": 2, "corrupt_serial": 3, "drive_fault": 4, "plant_error": 5}[kind]
        if self.client is None:
            self.remote[self.nodes.index(node)].sdo[P.OD_FAULT_INJECTION][sub].raw = value
            return
        if P.OD_FAULT_INJECTION not in self.client.file.od[node]:  # a real drive has none
            raise BackendError(f"fault injection ({kind}): node {node}'s EDS has no object "
                               f"0x{P.OD_FAULT_INJECTION:04X} (only the emulated drives have it)")
        self.client.master.remote[self.nodes.index(node)].sdo[P.OD_FAULT_INJECTION][sub].raw = value

    # ------------------------------------------------------------------ shutdown
    def _kill(self) -> None:
        if self._proc is not None and self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(3.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()

    def _at_exit(self) -> None:
        """Interpreter exit without close(): end the cabinet process, remove its temp dir."""
        self._kill()
        self._release_guard()
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)

    def _release_guard(self) -> None:
        if getattr(self, "_guard_w", None) is not None:
            os.close(self._guard_w)
            self._guard_w = None

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.network is not None:
            try:
                for nid in self.nodes:  # leave the drives disabled
                    self.network.send_message(P.RPDO1_BASE + nid, P.RPDO.pack(Command.SHUTDOWN, 0, 0, 0))
                self.network.send_message(P.SYNC, b"")
            except Exception:
                pass
            self.network.disconnect()
            self.network = None
        if self._trace is not None:
            self._trace.stop()
            self._trace = None
        if self.cabinet is not None:
            self.cabinet.stop()
            self.cabinet = None
        self._kill()
        self._release_guard()
        if self._proc is not None:
            atexit.unregister(self._at_exit)
        self._proc = None
        if self._hub is not None:
            self._hub.stop()
            self._hub = None
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)  # the guarded child may have removed it
            self._tmp = None

    def can_bus_config(self) -> dict[str, Any] | None:
        """The ``can`` options of the bus (for the recording's passive bus monitor)."""
        return dict(self.options.can)


class DrivesBackend(CabinetBackend):
    """Backend ``drives``: the same client pointed at real CiA 402 drives (see the README)."""

    name = "drives"
    options_class = DrivesBackendOptions

    def open(self) -> None:
        if self.lockstep and not self.options.lockstep_on_real_drives:
            raise BackendError(
                "the drives backend runs in real time (realtime = true in the bench file, or --realtime): "
                "real drives move on their own clock, and virtual time would send SYNCs as fast as they "
                "answer, so a drive would move a different amount per tick than the controller assumes "
                "(backend lockstep_on_real_drives = true: for drive simulators that step once per SYNC)")
        super().open()
