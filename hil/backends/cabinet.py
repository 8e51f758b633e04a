"""The cabinet backend: the bench's end of a CiA 402 servo cabinet over CAN + RS232.

One client for every PDO set: the bus file's CiA 402 master (:mod:`hil.backends.cia402_client`,
:mod:`hil.canopen_master`) boots and runs the drives — by default the emulated cabinet's analog
velocity mode −1 (``hil/benches/cabinet_analog.bus.toml``: the DA code in 0x2001, the counter
0x6063 back; in lockstep bit-identical to the in-process FMU backend), or CSV / CSP
(``cabinet.bus.toml``, ``cabinet_csp.bus.toml``), or real drives (backend ``drives``). The same
class drives the virtual cabinet and real drives: nothing here assumes the emulator is on the
other end (what both ends share is :mod:`hil.wire`). The CAN side is a python-can configuration
passed through to ``can.Bus`` (``socketcan`` on ``vcan0``/``can0``, ``virtual`` in-process,
``socketcand`` through ``robot-hil canhub`` where the kernel has no SocketCAN).

Bring-up (``open`` / ``power_on``): the bus-load check (:mod:`hil.backends.bus_load_check`);
the hub and the emulated cabinet started if this backend owns them (:mod:`hil.emulator.launch`:
``cabinet = "thread"`` on a virtual bus, ``"process"`` for its own process; ``"external"``:
already running, or real drives); the master's boot; the absolute positions over RS232 (retries
on checksum errors) or 0x6064, latched with the counters before the first SYNC. Per tick the
master's exchange (RPDOs + SYNC, TPDOs back; link supervision in the client). Faults are
injected through the emulated drives' object 0x2100 or the cabinet process itself.
"""

from __future__ import annotations

import logging
import sys
from dataclasses import replace
from typing import Any, Mapping

import numpy as np

from controller.frames import AbsolutePosition, Actuators, Sensors
from controller.robot import Robot
from hil.backends.bus_load_check import check_bus_load
from hil.backends.cabinet_options import CabinetBackendOptions, DrivesBackendOptions
from hil.backends.cia402_client import ERROR_CODES, Cia402Client, load_for_bench
from hil.io import BackendABC, BackendError
from hil.wire import canopen_frames as P

log = logging.getLogger("robot_hil.backend.cabinet")

#: 0x2100 sub-index of each fault the emulated drives take (see hil/wire/drive.eds)
FAULT_INJECTION_SUB = {"drop_tpdo": 1, "delay_tpdo_us": 2, "corrupt_serial": 3, "drive_fault": 4, "plant_error": 5}


class CabinetBackend(BackendABC):
    """Backend ``cabinet`` (and ``drives``): see the module docstring."""

    name = "cabinet"
    options_class = CabinetBackendOptions
    supported_faults = ("can_drop", "can_delay", "serial_checksum", "drive_fault", "cabinet_kill", "plant_error")

    def __init__(self, robot: Robot, period_s: float, options: CabinetBackendOptions | None = None) -> None:
        self.robot = robot
        self.period_s = period_s
        self.options = options or self.options_class()
        self.lockstep = True  # the bench sets False for real-time runs
        self.client: Cia402Client | None = None
        self.file = None  # the bus file as run (hil.canopen_master.busfile.BusFile)
        self.nodes: tuple[int, ...] = ()
        self.cabinet = None  # an emulated cabinet in this process (cabinet = "thread")
        self._process = None  # one in its own process (hil.emulator.launch.CabinetProcess)
        self._hub = None
        self.serial_port: str | None = None
        self.serial_retries_used = 0
        self.bus_load = None
        self.bus_load_message = ""
        self.cycles = 0
        self.missed_cycles = 0
        self.tick = 0
        self._clear_fault_at: tuple[int, int] | None = None
        self.events: list[tuple[int, str]] = []  # (tick, text) for the recording's marks
        self.cycle_ns = np.zeros(1, dtype=np.int64)  # SYNC → the cycle's last answer, ns (the master's)

    # ------------------------------------------------------------------ bring-up
    def open(self) -> None:
        o = self.options
        self.file = load_for_bench(o.bus_file, o.mode, self.robot, sync_period_ticks=o.bus_cycle_ticks)
        self.nodes = self.file.node_ids
        if o.accel_node is not None and o.accel_node in self.nodes:
            raise BackendError(f"backend accel_node: {o.accel_node} is a drive's node ID in {self.file.path}")
        self._check_bus_load()
        from hil.emulator.virtual_cabinet import CabinetError

        try:
            self._start_cabinet()
            self._connect()
        except CabinetError as exc:
            self.close()
            raise BackendError(str(exc)) from None
        except BaseException:
            self.close()
            raise

    def _check_bus_load(self) -> None:
        o = self.options
        self.bus_load, msg = check_bus_load(self.file, self.period_s, o.bitrate, o.data_bitrate,
                                            accelerometer=o.accel_node is not None)
        self.bus_load_message = msg
        print(f"cabinet backend: {msg}", file=sys.stderr)
        if not self.lockstep and not self.bus_load.fits and not o.allow_overload:
            raise BackendError(f"refusing a real-time run: {msg} (set allow_overload = true for an "
                               "emulated bus)")

    def _start_cabinet(self) -> None:
        from hil.emulator import launch

        o = self.options
        if o.start_hub:
            self._hub, can = launch.ensure_hub(o.can)
            if can != dict(o.can):
                self.options = o = replace(o, can=can)
        table = o.cabinet_table(self.period_s, self.nodes, self.file.master.sync_period_ticks)
        if o.cabinet == "thread":
            self.cabinet = launch.start_in_thread(self.robot, table)
            self.serial_port = self.cabinet.serial.port
        elif o.cabinet == "process":
            self._process = launch.CabinetProcess(self.robot.source, table, o.bringup_timeout_s)
            self.serial_port = self._process.start()
        elif not self._rs232_nodes():
            self.serial_port = None  # every absolute position comes through 0x6064
        else:
            if not o.serial_port:
                raise BackendError("backend serial_port: required with cabinet = 'external' (the RS232 "
                                   "device of the absolute encoders, e.g. /dev/ttyUSB0)")
            self.serial_port = o.serial_port

    def _rs232_nodes(self) -> list[int]:
        """Positions (0-based) of the bus file's nodes whose absolute position comes over RS232."""
        return [i for i, nd in enumerate(self.file.nodes) if nd.absolute_source == "rs232"]

    def _connect(self) -> None:
        o = self.options
        logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)
        self.client = Cia402Client(self.robot, self.period_s, self.file, o.can,
                                   tpdo_timeout_cycles=o.tpdo_timeout_cycles,
                                   lockstep_timeout_s=o.lockstep_timeout_s,
                                   heartbeat_timeout_s=o.heartbeat_timeout_s, accel_node=o.accel_node,
                                   trace=o.trace)
        self.client.lockstep = self.lockstep
        self.client.boot()
        self.events = self.client.events
        self.cycle_ns = self.client.master.cycle_ns

    def power_on(self) -> tuple[list[AbsolutePosition], np.ndarray]:
        from hil.backends.rs232_client import SerialLinkError, read_absolute

        c, o = self.client, self.options
        c.read_accel_at_power_on()
        rs = self._rs232_nodes()
        absolute = c.absolute_from_feedback([i for i in range(len(self.nodes)) if i not in rs])
        self.serial_retries_used = 0
        if rs:
            ids = [c.file.nodes[i].node_id for i in rs]
            try:
                got, self.serial_retries_used = read_absolute(self.serial_port, ids, baud=o.baud,
                                                              retries=o.serial_retries)
            except SerialLinkError as exc:
                raise BackendError(str(exc)) from None
            absolute.update(zip(rs, got))
        return [absolute[i] for i in range(len(self.nodes))], c.counts()

    # ------------------------------------------------------------------ per tick
    def read(self, sensors: Sensors) -> None:
        self.client.read(sensors)

    def write(self, actuators: Actuators) -> None:
        self.tick += 1
        c = self.client
        if self._clear_fault_at is not None and self.tick >= self._clear_fault_at[0] and c.link_ok:
            node = self._clear_fault_at[1]
            self._clear_fault_at = None
            self.inject(node, "drive_fault", 0)  # the fault's cause goes away; the drive stays latched
        c.lockstep = self.lockstep
        c.write(actuators)
        self.cycles, self.missed_cycles = c.master.syncs, c.missed_cycles

    @property
    def link_message(self) -> str:
        return getattr(self.client, "link_message", "")

    @property
    def emcy(self) -> list[tuple[int, int]]:
        """(node ID, error code) of every EMCY received."""
        master = getattr(self.client, "master", None)
        return [(ev.node_id, ev.code) for ev in master.emcy] if master is not None else []

    # ------------------------------------------------------------------ fault injection
    def inject_fault(self, name: str, **params: Any) -> None:
        """The bench's named faults through object 0x2100 or the process; ``params`` as
        :func:`hil.faults.make_fault` hands them on (checked, defaults filled in)."""
        if name not in self.supported_faults:
            super().inject_fault(name, **params)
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

    def kill_cabinet(self) -> None:
        """End the cabinet abruptly: SIGKILL its process, or silence the in-process one."""
        if self._process is not None:
            self._process.kill()
        elif self.cabinet is not None:
            self.cabinet.stop()
            self.cabinet = None
        else:
            raise BackendError("cabinet_kill: this backend did not start the cabinet (cabinet = 'external')")

    def inject(self, node: int, kind: str, value: int) -> None:
        """Fault injection through the emulated drive's manufacturer object 0x2100 (SDO):
        ``drop_tpdo`` (next N), ``delay_tpdo_us``, ``corrupt_serial`` (next N), ``drive_fault``
        (error code, 0 clears), ``plant_error`` (1: the cabinet's plant fails at the next cycle)."""
        sub = FAULT_INJECTION_SUB[kind]
        if P.OD_FAULT_INJECTION not in self.client.file.od[node]:  # a real drive has none
            raise BackendError(f"fault injection ({kind}): node {node}'s EDS has no object "
                               f"0x{P.OD_FAULT_INJECTION:04X} (only the emulated drives have it)")
        self.client.master.remote[self.nodes.index(node)].sdo[P.OD_FAULT_INJECTION][sub].raw = value

    # ------------------------------------------------------------------ shutdown
    def close(self) -> None:
        client, self.client = self.client, None
        if client is not None:
            client.close()
        if self.cabinet is not None:
            self.cabinet.stop()
            self.cabinet = None
        if self._process is not None:
            self._process.close()
            self._process = None
        if self._hub is not None:
            self._hub.stop()
            self._hub = None

    def can_bus_config(self) -> dict[str, Any] | None:
        """The ``can`` options of the bus (for the recording's passive bus monitor)."""
        return dict(self.options.can)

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


class DrivesBackend(CabinetBackend):
    """Backend ``drives``: the same client pointed at real CiA 402 drives (see the README); only
    the faults a real bus can have (no cabinet to kill, no emulated plant to fail)."""

    name = "drives"
    options_class = DrivesBackendOptions
    supported_faults = ("can_drop", "can_delay", "serial_checksum", "drive_fault")
