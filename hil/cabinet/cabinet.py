"""The virtual servo cabinet: the plant FMU and six CiA 402 drive nodes on CAN, plus the RS232
absolute-position responder on a pty — in its own process (``robot-hil cabinet``) or, on a
``virtual`` bus, in a thread of the controller's process.

CANopen through the ``canopen`` library where it fits: one :class:`canopen.LocalNode` per drive
with the object dictionary of ``drive.eds`` (SDO server, NMT slave with boot-up and heartbeat,
EMCY producer). The cyclic path is packed with :mod:`struct` (see :mod:`hil.wire.canopen_frames`):
on each SYNC the cabinet applies the latest RPDOs, steps the plant one bus cycle and sends the
six TPDOs — so the plant advances exactly once per SYNC, whatever the wall clock does.

The plant is stepped by the ``fmu`` backend (:class:`hil.backends.fmu.FmuBackend`), whose
encoders are the device emulations of :mod:`hil.emulation.encoders`: the same DA codes in give
the same counts out as the in-process bench, bit for bit. Each drive's CiA 402 state machine
(:mod:`hil.cabinet.drive`) makes its statusword; the configuration is the cabinet's own
(:mod:`hil.cabinet.config`).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

from controller.frames import Actuators, Sensors
from controller.robot import Robot
from hil.backends.fmu import FmuBackend
from hil.cabinet.config import CabinetConfig, CabinetConfigError, read_bench_file
from hil.cabinet.drive import DriveEmulator
from hil.cabinet.serial_link import PtyResponder
from controller.errors import RunError
from hil.io import BackendError
from hil.wire import canopen_frames as P

log = logging.getLogger("robot_hil.cabinet")


class CabinetError(RunError):
    """The cabinet cannot start (its CAN bus, serial port or plant)."""


class Cabinet:
    """Drive emulators + plant + RS232 responder; :meth:`start` / :meth:`stop`."""

    def __init__(self, robot: Robot, config: CabinetConfig = CabinetConfig()) -> None:
        self.robot = robot
        self.config = config
        self.plant = FmuBackend(robot, config.bus_cycle_s, config.plant_options())
        self.plant.plant_error_raises = True  # the cabinet answers a plant failure with EMCY 0x6100
        self.drives = [DriveEmulator(n, config.quick_stop_cycles) for n in config.node_ids]
        self._index = {n: i for i, n in enumerate(config.node_ids)}
        self._cw = [0] * 6
        self._da = [0] * 6
        self._act = Actuators()
        self._sensors = Sensors()
        self._tpdo_drop = [0] * 6
        self._tpdo_delay_s = 0.0
        self.cycles = 0
        self.ignored_syncs = 0
        self.malformed = 0
        self.plant_failed: str | None = None
        self.network = None
        self.serial: PtyResponder | None = None
        self._lock = threading.Lock()
        self._trace = None

    # ------------------------------------------------------------------ lifecycle
    def start(self, trace: str | None = None) -> "Cabinet":
        import can
        import canopen

        self.plant.open()
        self.plant.read(self._sensors)  # state at t = 0 for SDO reads before the first SYNC
        try:
            bus = can.Bus(**dict(self.config.can))
        except Exception as exc:  # python-can raises several types for a bad config / missing bus
            self.plant.close()
            raise CabinetError(f"cannot open the CAN bus {dict(self.config.can)}: {exc}") from None
        self.network = canopen.Network(bus)
        if trace:
            from hil.transport.trace import TraceLog

            self._trace = TraceLog(trace)
            self.network.listeners.append(self._trace)
        self.nodes = []
        for i, nid in enumerate(self.config.node_ids):
            node = canopen.LocalNode(nid, canopen.import_od(str(P.EDS_PATH), node_id=nid))
            node.add_read_callback(self._make_read_cb(i))
            node.add_write_callback(self._make_write_cb(i))
            node.data_store.setdefault(P.OD_HEARTBEAT_TIME, {})[0] = int(self.config.heartbeat_ms).to_bytes(2, "little")
            self.network.add_node(node)
            self.nodes.append(node)
        self.network.subscribe(P.SYNC, self._on_sync)
        for i, nid in enumerate(self.config.node_ids):
            self.network.subscribe(P.RPDO1_BASE + nid, self._make_rpdo_cb(i))
        self.network.connect()
        self.serial = PtyResponder(self._absolute, link=self.config.serial_link,
                                   baud=self.config.baud, pace=self.config.pace_serial).start()
        for node in self.nodes:
            # canopen's LocalNode is walked by hand: reset (boot-up message), then
            # PRE-OPERATIONAL (heartbeats start); the master's NMT start makes it OPERATIONAL
            node.nmt.send_command(P.NMT_RESET_NODE)
            node.nmt.send_command(P.NMT_ENTER_PRE_OPERATIONAL)
        log.info("cabinet up: nodes %s on %s, RS232 on %s", self.config.node_ids, dict(self.config.can),
                 self.serial.port)
        return self

    def stop(self) -> None:
        if self.network is not None:
            for node in self.nodes:
                node.nmt.stop_heartbeat()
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

    # ------------------------------------------------------------------ SDO / RS232
    def _make_read_cb(self, i: int):
        def cb(index: int, subindex: int, od: Any):
            if index == P.OD_STATUSWORD:
                return self.drives[i].statusword
            if index == P.OD_POSITION_COUNTER:
                return int(self._sensors.counts[i])
            if index == P.OD_ERROR_CODE:
                return self.drives[i].error_code
            if index == P.OD_ACCEL and 1 <= subindex <= 3:
                return float(self._sensors.accel_mps2[subindex - 1])
            return None
        return cb

    def _make_write_cb(self, i: int):
        def cb(index: int, subindex: int, od: Any, data: bytes):
            if index != P.OD_FAULT_INJECTION:
                return
            value = int(od.decode_raw(data))
            if subindex == 1:
                self._tpdo_drop[i] = value
            elif subindex == 2:
                self._tpdo_delay_s = value * 1e-6
            elif subindex == 3 and self.serial is not None:
                self.serial.corrupt_next = value
            elif subindex == 4:
                self.drives[i].forced_fault = value
            elif subindex == 5 and value:
                with self._lock:
                    self.plant.inject_fault("plant_error")
            log.warning("fault injection on node %d: 0x2100:%d = %d", self.config.node_ids[i], subindex, value)
        return cb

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
    def _make_rpdo_cb(self, i: int):
        def cb(can_id: int, data: bytearray, timestamp: float) -> None:
            if len(data) != P.RPDO.size:
                self.malformed += 1
                log.warning("RPDO 0x%03X with DLC %d ignored", can_id, len(data))
                return
            cw, da, _counter, _ = P.RPDO.unpack(data)
            self._cw[i] = cw
            self._da[i] = da
        return cb

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if any(node.nmt.state != "OPERATIONAL" for node in self.nodes):
            self.ignored_syncs += 1  # PDOs only in OPERATIONAL (CiA 301)
            return
        if self.plant_failed:
            return  # a failed plant answers no more cycles
        with self._lock:
            act, s = self._act, self._sensors
            for i, d in enumerate(self.drives):
                d.command(self._cw[i])
                act.enable[i] = d.enable
                act.da_code[i] = 0 if d.zero_command else self._da[i]
            try:
                self.plant.write(act)  # one bus cycle of the plant
            except BackendError as exc:
                self.plant_failed = str(exc)
                log.error("the cabinet's plant failed: %s; EMCY 0x%04X from every node, no more TPDOs",
                          exc, P.EMCY_PLANT_FAILED)
                for node in self.nodes:
                    node.emcy.send(P.EMCY_PLANT_FAILED, register=0x01)
                return
            self.plant.read(s)
            for i, d in enumerate(self.drives):
                d.update(int(s.status[i]))
            self.cycles += 1
        if self._tpdo_delay_s:
            time.sleep(self._tpdo_delay_s)
        net = self.network
        for i, d in enumerate(self.drives):
            nid = self.config.node_ids[i]
            if d.new_fault:
                self.nodes[i].emcy.send(d.error_code, register=0x01)
            if self._tpdo_drop[i] > 0:
                self._tpdo_drop[i] -= 1
                continue
            net.send_message(P.TPDO1_BASE + nid, P.TPDO.pack(d.statusword, int(s.counts[i]), d.error_code))
        for cob, value in zip(P.ACCEL_COB_IDS, s.accel_mps2):  # the vibration meter's channel
            net.send_message(cob, P.ACCEL.pack(float(value)))


# ---------------------------------------------------------------------------- the process
def cabinet_from_bench(bench_path: str | None, overrides: Mapping[str, Any] | None = None,
                       config_json: str | None = None) -> Cabinet:
    """Build a cabinet from a bench file whose backend is ``cabinet`` (its plant and CAN keys,
    :func:`hil.cabinet.config.read_bench_file`), or from the JSON a spawning backend writes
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
    except (CabinetError, CabinetConfigError, BackendError, RobotFileError, OSError) as exc:
        print(f"robot-hil cabinet: error: {exc}", file=sys.stderr, flush=True)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"robot-hil cabinet: RS232 on {cab.serial.port}; CAN {dict(cab.config.can)}; "
          f"nodes {list(cab.config.node_ids)}", flush=True)
    if args.ready_file:
        Path(args.ready_file).write_text(cab.serial.port)
    try:
        while not stop.wait(0.2):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        print(f"robot-hil cabinet: {cab.cycles} cycles, {cab.malformed} malformed frames, "
              f"{cab.serial.malformed if cab.serial else 0} malformed serial bytes", flush=True)
        cab.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
