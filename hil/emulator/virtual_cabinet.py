"""The virtual servo cabinet: the plant FMU, six emulated CiA 301 / CiA 402 servo drives and the
end accelerometer (its own node) on CAN, plus the RS232 absolute-position responder on a pty —
in its own process (``robot-hil cabinet``) or, on a ``virtual`` bus, in a thread of the
controller's process.

Each drive is an :class:`hil.emulator.canopen_node.EmulatedNode` (CiA 301: NMT, SDO, heartbeat producer
and consumer, EMCY, error register and history, PDOs laid out from their mapping at NMT start)
with the object dictionary of ``hil/wire/drive.eds``, and a :class:`hil.emulator.cia402_drive.DriveEmulator`
(CiA 402: state machine, CSV / CSP / the manufacturer-specific analog velocity mode −1), stepping
the plant through :class:`hil.emulator.plant_host.PlantHost`. On each SYNC
the cabinet applies the synchronous RPDOs, steps every drive and the plant one bus cycle and sends
the TPDOs that are due — so the plant advances exactly once per SYNC, whatever the wall clock does
(lockstep). With ``plant_step_s`` (real time) the plant and the drives are stepped on the wall
clock instead (:mod:`hil.emulator.plant_clock`, from the first cyclic SYNC on), as a real
cabinet's: a SYNC latches the RPDOs (CSV holds 0x60FF until the next; CSP interpolates towards
0x607A over the SYNC period, 0x1006) and samples the TPDOs.
The cabinet takes the SYNC on 0x080 (0x1005 is stored, not followed). SYNCs are counted
(``syncs``). A second SYNC producer is seen where it can be: a SYNC counter (DLC 1) out of
sequence, or SYNCs with and without a counter, is one (``sync_conflicts``, logged, EMCY 0x8100
from every drive at the first, the SYNC ignored); a SYNC less than a quarter bus cycle after the
last with no RPDO between — which in lockstep is another producer's, but in real time may be one
late producer catching up — is logged and counted only (``sync_suspects``). 29-bit (extended)
frames and remote frames are ignored.

Units at the drive (the MOTOR shaft): position 0x6064 = the plant's incremental encoder count
minus its offset (``floor(motor angle × counts_per_rev / 2π)``, wrapped to 32 bits), velocity in
increments/s; a velocity command of v increments/s is the plant's command voltage for the motor
speed ``v × 2π / counts_per_rev`` rad/s (``drive.full_scale_V`` = the motor's maximum speed).

The drives boot with the CiA 402 default PDO set of ``drive.eds`` in mode 0, as drives ship: a
CiA 402 master configures PDOs and mode from its bus file (``hil/benches/*.bus.toml``), e.g. the
analog velocity mode −1 of ``cabinet_analog.bus.toml``.

Faults (manufacturer object 0x2100, test only): sub 1 drop the drive's next N TPDOs, 2 delay
the TPDOs by N µs, 3 corrupt the next N RS232 answers, 4 force a drive fault (error code),
5 fail the plant (EMCY 0x6100 from every node, no more TPDOs).
"""

from __future__ import annotations

import argparse
import gc
import logging
import sys
import threading
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import can
import numpy as np

from controller.errors import RunError
from controller.frames import Actuators, Sensors
from controller.robot import Robot
from hil.emulator.cabinet_config import CabinetConfig, CabinetConfigError, read_bench_file
from hil.emulator.cia402_drive import DriveEmulator
from hil.emulator.canopen_node import EMCY_HEARTBEAT_LOST, EMCY_SYNC_CONFLICT, EmulatedNode
from hil.emulator.plant_clock import WallClock
from hil.emulator.plant_host import PlantHost, PlantOptionsError, PlantStartError
from hil.emulator.rs232_responder import PtyResponder
from hil.transport.batch_send import batch_sender
from hil.transport.bus_thread import connect
from hil.transport.stop_request import StopRequest
from hil.wire import canopen_frames as P

log = logging.getLogger("robot_hil.cabinet")

HEARTBEAT_CHECK_S = 0.01  # how often the heartbeat consumers are checked (s)


class CabinetError(RunError):
    """The cabinet cannot start (its CAN bus, serial port or plant)."""


class _Listener(can.Listener):
    """Feeds the canopen network with standard data frames only (no 29-bit, no remote)."""

    def __init__(self, network: Any) -> None:
        self.network = network
        self.ignored = 0

    def on_message_received(self, msg: Any) -> None:
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self.ignored += 1
            return
        self.on_frame(msg.arbitration_id, msg.data, msg.timestamp)

    def on_frame(self, cid: int, data: bytearray, timestamp: float) -> None:
        """An 11-bit data frame (also straight from :mod:`hil.transport.socketcand_reader`)."""
        try:
            self.network.notify(cid, data, timestamp)
        except Exception as exc:  # a callback's error must not stop the bus
            log.error("cabinet: %s", exc)

    def on_error(self, exc: Exception) -> None:
        log.error("cabinet: CAN error %s", exc)

    def stop(self) -> None:
        pass


class Cabinet:
    """Drive emulators + plant + RS232 responder; :meth:`start` / :meth:`stop`."""

    def __init__(self, robot: Robot, config: CabinetConfig = CabinetConfig()) -> None:
        self.robot = robot
        self.config = config
        try:
            self.plant = PlantHost(robot, config.plant_step_s or config.bus_cycle_s, config.plant_options())
        except PlantOptionsError as exc:
            raise CabinetError(f"cabinet {exc}") from None
        self._index = {n: i for i, n in enumerate(config.node_ids)}
        self.drives = [DriveEmulator(n, config.quick_stop_cycles) for n in config.node_ids]
        self._act = Actuators(da_code=np.zeros(6))  # fractional DA codes: exact velocity commands
        self._sensors = Sensors()
        self._tpdo_drop = [0] * 6
        self._tpdo_delay_s = 0.0
        self.cycles = 0
        self.syncs = 0
        self.ignored_syncs = 0
        self.sync_conflicts = 0
        self.sync_suspects = 0
        self._last_sync_counter: int | None = None
        self._last_sync_ts: float | None = None
        self.plant_failed: str | None = None
        self.network = None
        self.nodes: list[EmulatedNode] = []
        self.accel: EmulatedNode | None = None
        self.serial: PtyResponder | None = None
        self._lock = threading.RLock()
        self._trace = None
        self._listener: _Listener | None = None
        self._watch_stop = threading.Event()
        self._watch: threading.Thread | None = None
        self.clock = None if config.plant_step_s is None else WallClock(self._wall_step, config.plant_step_s)

    # ------------------------------------------------------------------ lifecycle
    def start(self, trace: str | None = None) -> "Cabinet":
        import canopen

        try:
            self.plant.open()
        except PlantStartError as exc:
            raise CabinetError(str(exc)) from None
        self.plant.read(self._sensors)  # state at t = 0 for SDO reads before the first SYNC
        try:
            bus = can.Bus(**dict(self.config.can))
        except Exception as exc:  # python-can raises several types for a bad config / missing bus
            self.plant.close()
            raise CabinetError(f"cannot open the CAN bus {dict(self.config.can)}: {exc}") from None
        self.network = canopen.Network(bus)
        self._listener = _Listener(self.network)
        self.network.listeners[0] = self._listener
        if trace:
            from hil.transport.trace import TraceLog

            self._trace = TraceLog(trace)
            self.network.listeners.append(self._trace)
        self.nodes = [self._drive_node(i, nid) for i, nid in enumerate(self.config.node_ids)]
        s = self._sensors
        self.accel = EmulatedNode(
            self.network, self.config.accel_node_id, P.ACCEL_EDS_PATH,
            getters={(P.OD_ACCEL, k): (lambda k=k: float(s.accel_mps2[k - 1])) for k in (1, 2, 3)},
            preload={(P.OD_HEARTBEAT_TIME, 0): self.config.heartbeat_ms})
        self.network.subscribe(P.SYNC, self._on_sync)
        self._send_frames = batch_sender(bus, self.network.send_lock)
        connect(self.network)
        self.serial = PtyResponder(self._absolute, link=self.config.serial_link,
                                   baud=self.config.baud, pace=self.config.pace_serial).start()
        for node in self.nodes + [self.accel]:
            node.boot()
        self._watch_stop.clear()
        self._watch = threading.Thread(target=self._watch_heartbeats, name="cabinet-heartbeat", daemon=True)
        self._watch.start()
        log.info("cabinet up: nodes %s + accelerometer %d on %s, RS232 on %s",
                 self.config.node_ids, self.config.accel_node_id, dict(self.config.can), self.serial.port)
        return self

    def _drive_node(self, i: int, nid: int) -> EmulatedNode:
        d = self.drives[i]
        s = self._sensors

        def reset_application() -> None:
            d.reset_application()
            d.position = self._position(int(s.counts[i]))

        def attr(name: str, cast=int):
            def set_(v: Any) -> None:
                setattr(d, name, cast(v))
            return set_

        getters = {
            (P.OD_CONTROLWORD, 0): lambda: d.controlword, (P.OD_STATUSWORD, 0): lambda: d.statusword,
            (0x6060, 0): lambda: d.mode, (0x6061, 0): lambda: d.mode_display,
            (0x6064, 0): lambda: d.position, (0x606C, 0): lambda: d.velocity, (0x6077, 0): lambda: d.torque,
            (P.OD_ERROR_CODE, 0): lambda: d.error_code, (0x60FF, 0): lambda: d.target_velocity,
            (0x607A, 0): lambda: d.target_position, (P.OD_DA_COMMAND, 0): lambda: d.da_code,
            (P.OD_CYCLE_COUNTER, 0): lambda: d.cycle_counter, (0x605A, 0): lambda: d.quick_stop_option,
            (0x6085, 0): lambda: d.quick_stop_decel, (0x6065, 0): lambda: d.following_window,
            (0x2003, 0): lambda: d.position_gain,
            (P.OD_POSITION_COUNTER, 0): lambda: int(s.counts[i]) & 0xFFFF_FFFF,
            **{(P.OD_ACCEL, k): (lambda k=k: float(s.accel_mps2[k - 1])) for k in (1, 2, 3)},
        }
        setters = {
            (P.OD_CONTROLWORD, 0): d.set_controlword, (0x6060, 0): d.set_mode,
            (0x60FF, 0): attr("target_velocity"), (0x607A, 0): attr("target_position"),
            (P.OD_DA_COMMAND, 0): attr("da_code"), (P.OD_CYCLE_COUNTER, 0): attr("cycle_counter"),
            (0x605A, 0): attr("quick_stop_option"), (0x6085, 0): attr("quick_stop_decel"),
            (0x6065, 0): attr("following_window"), (0x2003, 0): attr("position_gain", float),
            **{(P.OD_FAULT_INJECTION, k): self._fault_setter(i, k) for k in range(1, 6)},
        }
        node = EmulatedNode(self.network, nid, P.EDS_PATH, getters=getters, setters=setters,
                            on_reset_application=reset_application,
                            on_heartbeat_lost=lambda: self._heartbeat_lost(i))
        node.preload = {(P.OD_HEARTBEAT_TIME, 0): self.config.heartbeat_ms, (0x1006, 0): round(self.config.bus_cycle_s * 1e6)}
        d.on_fault = node.raise_error
        d.on_fault_reset = node.clear_error
        return node

    @property
    def malformed(self) -> int:
        """RPDOs too short for their mapping (each answered with EMCY 0x8210), all nodes."""
        return sum(node.malformed for node in self.nodes)

    def _position(self, counts: int) -> int:
        """0x6064 (increments) of a counter value: the count from motor angle 0, 32-bit."""
        return self.plant.position_increments(counts)

    def _heartbeat_lost(self, i: int) -> None:
        with self._lock:
            self.drives[i].fault(EMCY_HEARTBEAT_LOST)

    def _watch_heartbeats(self) -> None:
        while not self._watch_stop.wait(HEARTBEAT_CHECK_S):
            now = time.monotonic()
            for node in self.nodes:
                node.check_heartbeat(now)

    def stop(self) -> None:
        if self.clock is not None:
            self.clock.stop()
        self._watch_stop.set()
        if self._watch is not None:
            self._watch.join()
            self._watch = None
        if self.network is not None:
            for node in self.nodes + ([self.accel] if self.accel else []):
                node.node.nmt.stop_heartbeat()
            self.network.disconnect()
            self.network = None
        if self._trace is not None:
            self._trace.stop()
            self._trace = None
        if self.serial is not None:
            self.serial.close()
            self.serial = None
        self.plant.close()

    def __enter__(self) -> "Cabinet":
        return self.start()

    def __exit__(self, *exc: Any) -> None:
        self.stop()

    # ------------------------------------------------------------------ faults / RS232
    def _fault_setter(self, i: int, sub: int):
        def set_(value: Any) -> None:
            value = int(value)
            if sub == 1:
                self._tpdo_drop[i] = value
            elif sub == 2:
                self._tpdo_delay_s = value * 1e-6
            elif sub == 3 and self.serial is not None:
                self.serial.corrupt_next = value
            elif sub == 4:
                self.drives[i].forced_fault = value
            elif sub == 5 and value:
                with self._lock:
                    self.plant.fail_next_step()
            log.warning("fault injection on node %d: 0x2100:%d = %d", self.config.node_ids[i], sub, value)
        return set_

    @classmethod
    def from_table(cls, robot: Robot, table: Mapping[str, Any], source: str = "<dict>") -> "Cabinet":
        """A cabinet from its own configuration table (:meth:`CabinetConfig.from_table`);
        :class:`CabinetError` for a bad table."""
        try:
            return cls(robot, CabinetConfig.from_table(table, source))
        except CabinetConfigError as exc:
            raise CabinetError(str(exc)) from None

    def _absolute(self, axis: int) -> tuple[int, int] | None:
        i = self._index.get(axis)
        if i is None:
            return None
        with self._lock:
            absolute, _ = self.plant.power_on()
        return absolute[i].multi_turn, absolute[i].single_turn

    # ------------------------------------------------------------------ the cyclic path
    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.syncs += 1
        nodes = self.nodes
        rpdo = False
        for node in nodes:
            rpdo |= node.rpdo_seen
            node.rpdo_seen = False
        last, self._last_sync_ts = self._last_sync_ts, timestamp
        counter, last_counter = (data[0] if len(data) == 1 else None), self._last_sync_counter
        self._last_sync_counter = counter
        if any(node.state != "OPERATIONAL" for node in nodes):
            self.ignored_syncs += 1  # PDOs only in OPERATIONAL (CiA 301)
            return
        if self.syncs > 1 and (counter is None) != (last_counter is None) or (
                counter is not None and last_counter is not None and counter not in (last_counter + 1, 1)):
            # the SYNC counter (CiA 301, DLC 1) out of sequence, or SYNCs with and without one
            self.sync_conflicts += 1
            log.warning("cabinet: SYNC counter %s after %s: two SYNC producers; this SYNC is ignored",
                        counter, last_counter)
            if self.sync_conflicts == 1:
                for node in nodes:
                    node.emcy(EMCY_SYNC_CONFLICT, node.error_register)
            return
        if last is not None and not rpdo and timestamp - last < 0.25 * self.config.bus_cycle_s:
            self.sync_suspects += 1  # a single producer catching up looks the same: log only
            log.warning("cabinet: a SYNC %.6f s after the last one with no RPDO between: two SYNC "
                        "producers? (a late producer catching up looks the same)", timestamp - last)
        if self.plant_failed:
            return  # a failed plant answers no more cycles
        with self._lock:
            for node, d in zip(nodes, self.drives):
                node.apply_rpdos()
                d.latch()
            if self.clock is None:
                dt = self.config.bus_cycle_s
                for d in self.drives:
                    d.sync_period_s = dt
                if not self._step_plant(dt):
                    return
            elif not self.clock.running:  # the first cyclic SYNC starts the wall clock
                period = self.nodes[0].get(0x1006, 0) * 1e-6 or self.config.bus_cycle_s
                for d in self.drives:
                    d.sync_period_s = period
                self.clock.start()
            elif self.plant_failed:
                return
        if self._tpdo_delay_s:
            time.sleep(self._tpdo_delay_s)
        frames: list[tuple[int, bytes]] = []  # the SYNC's TPDOs, sent in one write where the bus allows
        for i, node in enumerate(nodes):
            if self._tpdo_drop[i] > 0:
                self._tpdo_drop[i] -= 1
                node.syncs += 1
                continue
            node.send_tpdos(out=frames)
        if self.accel.state == "OPERATIONAL":
            self.accel.send_tpdos(out=frames)
        self._send_frames(frames)

    def _wall_step(self) -> bool:
        """One wall-clock step of the drives and the plant (the clock's thread); False: stop."""
        with self._lock:
            return self._step_plant(self.config.plant_step_s)

    def _step_plant(self, dt: float) -> bool:
        """Drives then plant ``dt`` s (one step of the plant host), the actual values back to the
        drives (under the lock); False when the plant failed (EMCY 0x6100 from every node, no
        more cycles)."""
        nodes, act, s, k, plant = self.nodes, self._act, self._sensors, self.plant.code_per_inc_s, self.plant
        for i, d in enumerate(self.drives):
            d.step(dt)
            act.enable[i] = d.enable
            if d.analog:
                act.da_code[i] = 0 if d.zero_command else d.da_code
            else:
                act.da_code[i] = d.command_inc_s * k[i]
        plant.apply(act.da_code, act.enable)
        if not plant.step(1):  # one step of the plant
            self.plant_failed = plant.failure
            log.error("the cabinet's plant failed: %s; EMCY 0x%04X from every node, no more TPDOs",
                      self.plant_failed, P.EMCY_PLANT_FAILED)
            for node in nodes:
                node.emcy(P.EMCY_PLANT_FAILED, 0x01)
            return False
        plant.read(s)
        for i, d in enumerate(self.drives):
            d.update(int(s.status[i]), self._position(int(s.counts[i])), dt)
        self.cycles += 1
        return True


# ---------------------------------------------------------------------------- the process
def cabinet_from_bench(bench_path: str | None, overrides: Mapping[str, Any] | None = None,
                       config_json: str | None = None) -> Cabinet:
    """Build a cabinet from a bench file whose backend is ``cabinet`` (its plant and CAN keys,
    :func:`hil.emulator.cabinet_config.read_bench_file`), or from the JSON a spawning backend writes
    (``robot``: robot file or None, ``cabinet``: the cabinet's own table). ``overrides``: keys of
    the cabinet's own table (``can`` overrides single keys of the file's ``can`` table)."""
    import json

    from controller.robot import default_robot

    if config_json:
        data = json.loads(Path(config_json).read_text())
        robot = data.get("robot")
        robot = robot if robot and Path(str(robot)).is_file() else None
        table, source = dict(data["cabinet"]), config_json
    elif bench_path:
        robot, table = read_bench_file(bench_path)
        source = bench_path
    else:
        robot, table, source = None, {}, "<defaults>"
    overrides = dict(overrides or {})
    if "can" in overrides:  # flags override single keys of the file's can table
        overrides["can"] = {**dict(table.get("can") or {}), **overrides["can"]}
    table.update(overrides)
    config = CabinetConfig.from_table(table, source, where="backend" if bench_path and not config_json else "cabinet")
    return Cabinet(default_robot() if robot is None else Robot.load(robot), config)


def main(argv: Sequence[str] | None = None) -> int:
    """``robot-hil cabinet``: run the virtual servo cabinet until Ctrl-C / SIGTERM."""
    ap = argparse.ArgumentParser(prog="robot-hil cabinet", description=main.__doc__)
    ap.add_argument("--bench", metavar="FILE", help="bench file with a [backend] name = 'cabinet' table")
    ap.add_argument("--interface", help="python-can interface (overrides the bench file)")
    ap.add_argument("--channel", help="python-can channel")
    ap.add_argument("--host", help="socketcand host (hub)")
    ap.add_argument("--port", type=int, help="socketcand port (hub)")
    ap.add_argument("--serial-link", metavar="PATH", help="symlink the pty to this stable path")
    ap.add_argument("--trace", metavar="FILE", help="CAN trace (.blf / .asc) of what the cabinet receives")
    ap.add_argument("--ready-file", metavar="FILE", help="write the RS232 port path here when up")
    ap.add_argument("--config-json", metavar="FILE", help=argparse.SUPPRESS)  # from a spawning backend
    args = ap.parse_args(argv)
    overrides: dict[str, Any] = {}
    can_cfg: dict[str, Any] = {}
    for key in ("interface", "channel", "host", "port"):
        if getattr(args, key) is not None:
            can_cfg[key] = getattr(args, key)
    if can_cfg:
        overrides["can"] = can_cfg
    if args.serial_link:
        overrides["serial_link"] = args.serial_link
    logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s")
    logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)
    from controller.robot import RobotFileError

    try:
        cab = cabinet_from_bench(args.bench, overrides, args.config_json)
        cab.start(trace=args.trace)
    except (CabinetError, CabinetConfigError, RobotFileError, OSError) as exc:
        print(f"robot-hil cabinet: error: {exc}", file=sys.stderr, flush=True)
        return 2
    # what start-up made (object dictionaries, the FMU, canopen) lives as long as the process:
    # out of every later collection, which then scans only what the cycles allocate
    gc.collect()
    gc.freeze()
    with StopRequest() as stop:  # SIGINT/SIGTERM from here on end the loop below
        try:
            print(f"robot-hil cabinet: RS232 on {cab.serial.port}; CAN {dict(cab.config.can)}; "
                  f"nodes {list(cab.config.node_ids)}", flush=True)
            if args.ready_file:
                ready = Path(args.ready_file)  # written whole, then renamed: whoever sees it sees the path
                tmp = ready.with_name(ready.name + ".tmp")
                tmp.write_text(cab.serial.port)
                tmp.replace(ready)
            while not stop.requested:
                time.sleep(0.05)  # how long a stop request waits to be seen (s)
        finally:
            print(f"robot-hil cabinet: {cab.cycles} cycles, {cab.malformed} malformed frames, "
                  f"{cab.serial.malformed if cab.serial else 0} malformed serial bytes", flush=True)
            cab.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
