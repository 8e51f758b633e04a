"""The bench's end of a CiA 402 bus described by a bus file: :class:`hil.canopen_master.CanopenMaster`
turned into the backend's per-tick exchange (sensors in, actuators out).

Nothing here assumes which drive is on the other end. Per tick: the controller's enables and
fault-reset pulses go to the master's enable sequencers; the command is the joint speed
(rad/s → 0x60FF, CSV), the joint position setpoint (rad → 0x607A, CSP) or the DA code (→ 0x2001,
the manufacturer-specific ``analog`` mode −1), each node in the mode its bus file names; then
RPDOs + SYNC. Feedback: 0x6064 (drive increments) through the bus file's units to the joint
angle, then to the robot's motor-encoder counts (what the controller's feedback integrates) —
in ``analog`` mode the drive's incremental counter 0x6063 itself; the statusword (+ 0x603F when
mapped) to a :class:`DriveStatus` (:func:`drive_status`).

Link supervision: feedback carries the SYNC it answers (the n-th every-SYNC TPDO of a node
answers the n-th SYNC: CAN keeps one sender's order); in lockstep a cycle whose answers do not
all come within ``lockstep_timeout_s`` is missed, ``tpdo_timeout_cycles`` misses in a row lose
the link; in real time feedback ``tpdo_timeout_cycles`` SYNCs old is stale and loses the link.
A SYNC frame this master did not send (a second SYNC producer) loses the link; heartbeats older
than ``heartbeat_timeout_s`` too. Only 11-bit frames are taken (a 29-bit frame with the same
number is another frame). EMCY frames are decoded to text (:attr:`events`, the fault message).
"""

from __future__ import annotations

import logging
import math
import struct
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any, Mapping

import can
import numpy as np

from controller.frames import AbsolutePosition, Actuators, DriveStatus, Sensors
from controller.robot import Robot
from hil.canopen_master import busfile as B
from hil.canopen_master.busfile import BusFile, load_bus_file
from hil.canopen_master.cia402 import DriveState
from hil.canopen_master.emcy import EmcyEvent
from hil.canopen_master.master import CanopenMaster, MasterError
from hil.io import BackendError
from hil.transport.local_bus import open_bus
from hil.wire.cia402 import ErrorCode

log = logging.getLogger("robot_hil.backend.cia402")

#: the drive error code (0x603F, EMCY) of each :class:`DriveStatus` fault, both ways
ERROR_CODES: dict[DriveStatus, int] = {
    DriveStatus.FAULT: ErrorCode.GENERIC,
    DriveStatus.FAULT_OVERSPEED: ErrorCode.VELOCITY_SPEED_CONTROLLER,
    DriveStatus.FAULT_TORQUE: ErrorCode.CONTINUOUS_OVER_CURRENT,
    DriveStatus.FAULT_FOLLOWING: ErrorCode.FOLLOWING_ERROR,
}
#: 0x603F / EMCY error code → the bench's fault status (CiA 402 codes; others: FAULT)
FAULT_OF_CODE = {v: k for k, v in ERROR_CODES.items()}


def drive_status(state: DriveState, error_code: int) -> DriveStatus:
    """The bench's :class:`DriveStatus` of a drive in this CiA 402 state reporting this error
    code (a fault with an error code not in :data:`ERROR_CODES` is FAULT)."""
    if state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
        return FAULT_OF_CODE.get(error_code, DriveStatus.FAULT)
    if state is DriveState.OPERATION_ENABLED:
        return DriveStatus.ENABLED
    if state is DriveState.NOT_READY_TO_SWITCH_ON:
        return DriveStatus.NOT_READY
    return DriveStatus.READY

ACCEL_LAYOUT = struct.Struct("<d")  # one accelerometer axis per TPDO (m/s², REAL64)

#: python-can filter that passes 11-bit frames only
STANDARD_ONLY = [{"can_id": 0, "can_mask": 0, "extended": False}]


def standard_frames_only(can_kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """``can.Bus`` kwargs that take 11-bit frames only (the user's own filters are kept)."""
    out = dict(can_kwargs)
    filters = out.get("can_filters")
    out["can_filters"] = [dict(f, extended=False) for f in filters] if filters else STANDARD_ONLY
    return out


def load_for_bench(path: str | Path, mode: str | None, robot: Robot, sync_period_ticks: int | None = None) -> BusFile:
    """The bus file with an optional ``mode`` for every node and SYNC period (control periods);
    refused (BackendError) when a node's mapping lacks that mode's target or feedback or its gear
    ratio is not the robot's reducer ratio."""
    try:
        bf = load_bus_file(path)
    except B.BusFileError as exc:
        raise BackendError(str(exc)) from None
    if sync_period_ticks is not None:
        bf = replace(bf, master=replace(bf.master, sync_period_ticks=sync_period_ticks))
    nodes = list(bf.nodes)
    if len(nodes) != len(robot.reducer_ratio):
        raise BackendError(f"{path}: {len(nodes)} nodes, the robot has {len(robot.reducer_ratio)} axes")
    for i, nd in enumerate(nodes):
        if mode is not None and mode != nd.mode:
            if mode not in B.MODES:
                raise BackendError(f"backend mode: one of {', '.join(B.MODES)}, got {mode!r}")
            target, feedback = B.TARGET[mode], B.FEEDBACK[mode]
            if target not in {o.key for p in nd.rpdo for o in p.objects}:
                raise BackendError(f"{path}: node {nd.node_id} maps no 0x{target[0]:04X} in an RPDO: "
                                   f"it cannot run in mode {mode!r}")
            if feedback not in {o.key for p in nd.tpdo for o in p.objects}:
                raise BackendError(f"{path}: node {nd.node_id} maps no 0x{feedback[0]:04X} in a TPDO: "
                                   f"it cannot run in mode {mode!r}")
            nodes[i] = nd = replace(nd, mode=mode)
        if not math.isclose(nd.units.gear_ratio, float(robot.reducer_ratio[i]), rel_tol=1e-9):
            raise BackendError(f"{path}: node {nd.node_id} gear_ratio = {nd.units.gear_ratio:g}, the robot's "
                               f"reducer ratio of axis {i + 1} is {float(robot.reducer_ratio[i]):g}")
    return replace(bf, nodes=tuple(nodes))


class Cia402Client:
    """One bus file's drives as the backend's sensors / actuators (see the module docstring)."""

    def __init__(self, robot: Robot, period_s: float, bus_file: BusFile, can_kwargs: Mapping[str, Any],
                 *, tpdo_timeout_cycles: int, lockstep_timeout_s: float, heartbeat_timeout_s: float,
                 accel_node: int | None = None, trace: str | None = None) -> None:
        self.robot = robot
        self.file = bus_file
        self.period_s = period_s
        self.can_kwargs = standard_frames_only(can_kwargs)
        self.tpdo_timeout_cycles = tpdo_timeout_cycles
        self.lockstep_timeout_s = lockstep_timeout_s
        self.heartbeat_timeout_s = heartbeat_timeout_s
        self.lockstep = True
        self.bus: can.BusABC | None = None
        self.master: CanopenMaster | None = None
        self.events: list[tuple[int, str]] = []  # (master tick, text): EMCY, link lost
        self.link_ok = True
        self.link_message = ""
        self.missed_cycles = 0
        self._missing = 0
        self._emcy_mark = 0  # EMCYs received up to the last complete cycle
        self._emcy_text: dict[int, str] = {}  # node position → last EMCY text (fault message)
        n = len(bus_file.nodes)
        self._motor_counts_per_rad = np.asarray(robot.reducer_ratio, dtype=float) * (
            robot.incremental_counts_per_rev / (2 * math.pi))
        self._mod = 1 << robot.incremental_counter_bits
        self._counts_per_rad = [float(k) for k in self._motor_counts_per_rad]
        self._inc_per_rad = [nd.units.increments_per_rad for nd in bus_file.nodes]
        self._command = [nd.mode for nd in bus_file.nodes]  # csv / csp / analog
        self._raw_counter = [i for i, nd in enumerate(bus_file.nodes) if nd.feedback == B.POSITION_COUNTER]
        self._cmd = [0.0] * n
        self.accel_node = accel_node
        self._answered: list[int] = []  # per drive TPDO, the SYNCs answered at the last read
        self._fresh_tick = 0  # the master's tick at the last read with fresh feedback
        self._accel = np.zeros(3)
        self.trace = trace  # a CAN trace file (.asc / .blf) of the bus, both directions
        self._trace_bus: can.BusABC | None = None
        self._trace_notifier: can.Notifier | None = None
        self._trace_log = None
        self._can_all = dict(can_kwargs)

    # ------------------------------------------------------------------ bring-up
    def boot(self) -> None:
        try:
            self.bus = open_bus(self.can_kwargs)
        except Exception as exc:  # python-can raises several types for a bad config
            raise BackendError(f"cannot open the CAN bus {dict(self.can_kwargs)}: {exc}") from None
        if self.trace:
            self._start_trace()
        self.master = m = CanopenMaster(self.file, self.period_s, bus=self.bus)
        m.on_emcy.append(self._on_emcy)
        if self.accel_node is not None:  # x, y, z specific force: TPDO1..3 of its node, one REAL64 each
            for j, base in enumerate((0x180, 0x280, 0x380)):
                m.add_cyclic_input(self.accel_node, base + self.accel_node, ACCEL_LAYOUT, self._accel_store(j))
        try:
            m.boot()
        except MasterError as exc:
            self.close()
            raise BackendError(str(exc)) from None
        m.network.subscribe(self.file.master.sync_cob_id, self._foreign_sync)
        if not self.lockstep:  # real time: the answers are taken in as they come
            from hil.transport.rt_priority import notifier_threads, raise_to_fifo

            threads = notifier_threads(m.network.notifier)
            note = (raise_to_fifo(threads, "bus thread") if threads else
                    "bus thread: none (the CAN hub of this process routes the frames)")
            print(f"CiA 402 master: {note}", file=sys.stderr)
        for line in m.boot_log:  # what the boot did, node by node (README "Real drives")
            print(f"CiA 402 master: {line}", file=sys.stderr)

    def _start_trace(self) -> None:
        """A passive second connection to the bus logging every frame on it (what this master
        sends and what the drives answer) into :attr:`trace`."""
        from hil.transport.trace import TraceLog

        try:
            self._trace_bus = open_bus(self._can_all)
        except Exception as exc:  # python-can raises several types for a bad config
            raise BackendError(f"cannot open the CAN bus {dict(self._can_all)} for the trace: {exc}") from None
        self._trace_log = TraceLog(self.trace)
        self._trace_notifier = can.Notifier(self._trace_bus, [self._trace_log], timeout=0.1)

    def read_accel_at_power_on(self) -> None:
        """The accelerometer's value before the first SYNC, by SDO of the objects its TPDO1..3
        map (then it comes with every cycle); a warning when it does not answer."""
        import canopen

        from hil.wire.canopen_frames import ACCEL_EDS_PATH, OD_ACCEL
        from hil.wire.eds import import_od

        if self.accel_node is None:
            return
        node = canopen.RemoteNode(self.accel_node, import_od(ACCEL_EDS_PATH, node_id=self.accel_node))
        self.master.network.add_node(node)
        try:
            for j in range(3):
                self._accel[j] = node.sdo[OD_ACCEL][j + 1].raw
        except Exception as exc:
            log.warning("no power-on accelerometer reading over SDO: %s", exc)

    def absolute_from_feedback(self, nodes: list[int]) -> dict[int, AbsolutePosition]:
        """Node position → the absolute reading 0x6064 gives (read at boot), in the robot's
        absolute-encoder terms, for the nodes listed."""
        r = self.robot
        st_range = 1 << r.abs_single_turn_bits
        out = {}
        for i in nodes:
            nd = self.file.nodes[i]
            q = nd.units.position_from_drive(self.master.inputs[B.POSITION_ACTUAL][i])
            turns = q * float(r.reducer_ratio[i]) / (2 * math.pi)
            whole = math.floor(turns)
            st = min(int(round((turns - whole) * st_range)), st_range - 1)
            out[i] = AbsolutePosition(multi_turn=whole, single_turn=st)
        return out

    def counts(self) -> np.ndarray:
        """The robot's motor-encoder counts from 0x6064 (wrapping like the robot's counter), or
        the drive's own counter 0x6063 (``analog`` mode)."""
        return np.array(self._count_list(), dtype=np.int64)

    def _count_list(self) -> list[int]:
        """:meth:`counts` as plain ints (per tick: no numpy on six values; the same rounding,
        half to even; 0 for a node that maps no 0x6064)."""
        m, mod = self.master, self._mod
        pos = m.inputs.get(B.POSITION_ACTUAL) or [0] * len(self._inc_per_rad)
        out = [round(v / ipr * k) % mod for v, ipr, k in zip(pos, self._inc_per_rad, self._counts_per_rad)]
        if self._raw_counter:
            raw = m.inputs[B.POSITION_COUNTER]
            for i in self._raw_counter:
                out[i] = int(raw[i]) % mod
        return out

    # ------------------------------------------------------------------ bus-thread callbacks
    def _accel_store(self, j: int):
        accel = self._accel

        def store(values: tuple) -> None:
            accel[j] = values[0]
        return store

    def _on_emcy(self, ev: EmcyEvent) -> None:
        self.events.append((self.master.tick if self.master else 0, ev.message))
        if ev.code:
            for i, nd in enumerate(self.file.nodes):
                if nd.node_id == ev.node_id:
                    self._emcy_text[i] = ev.message

    def _foreign_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        # this master's own SYNCs are not received back (python-can, SocketCAN, socketcand)
        self.lose_link(f"a second SYNC producer on 0x{can_id:03X} (a SYNC this master did not send)")

    # ------------------------------------------------------------------ per tick
    def read(self, sensors: Sensors) -> None:
        m = self.master
        sensors.counts[:] = self._count_list()
        # the SYNCs a drive's feedback newly answers (the most of any drive: each drive's TPDOs
        # come on their own): the counters' change spans that many bus cycles
        # (or, when the SYNCs were answered late, the ticks since the last fresh feedback: the
        # samples are as far apart as the drive's handling of the SYNCs)
        answers = m.drive_answers()
        fresh = max((a - b for a, b in zip(answers, self._answered)), default=0)
        self._answered = answers
        periods = 1
        if fresh:
            periods = max(fresh * m.file.master.sync_period_ticks, m.tick - self._fresh_tick, 1)
            self._fresh_tick = m.tick
        sensors.counts_periods = periods
        errors = m.inputs.get(B.ERROR_CODE)
        for i, st in enumerate(m.states()):
            if st in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
                sensors.status[i] = drive_status(st, errors[i] if errors is not None else 0)
                sensors.drive_why[i] = self._emcy_text.get(i, "")
            elif sensors.drive_why[i]:
                sensors.drive_why[i] = ""  # the fault's text goes first, the status next tick
            else:
                sensors.status[i] = drive_status(st, 0)
        sensors.accel_mps2[:] = self._accel
        if self.link_ok:
            late = m.heartbeat_late(self.heartbeat_timeout_s)
            if late:
                self.lose_link(f"no heartbeat from node(s) {late} for {self.heartbeat_timeout_s} s")
        sensors.link_ok = self.link_ok
        sensors.link_why = self.link_message

    def fault_text(self, axis: int) -> str:
        """The last EMCY text of an axis (0-based), '' when none."""
        return self._emcy_text.get(axis, "")

    def write(self, act: Actuators) -> None:
        m = self.master
        for i in range(len(self._cmd)):
            m.enable[i] = bool(act.enable[i])
            m.fault_reset[i] = bool(act.fault_reset[i])
            mode = self._command[i]
            self._cmd[i] = float(act.qd_cmd_rad_s[i] if mode == "csv" else act.q_set_rad[i] if mode == "csp"
                                 else act.da_code[i])
        m.set_commands(self._cmd)
        if not self.lockstep and m.syncs and self.link_ok:
            lag = m.staleness()
            if lag == 0:
                self._emcy_mark = len(m.emcy)
            elif m.tick % m.file.master.sync_period_ticks == 0:
                self.missed_cycles += 1  # the last SYNC's answers not all in by the next SYNC
            told = lag > 0 and any(ev.code for ev in m.emcy[self._emcy_mark:])
            stale = m.stale_nodes(1 if told else self.tpdo_timeout_cycles)
            if stale:
                self.lose_link(f"feedback of node(s) {stale} stale: no TPDO answering the last "
                               f"{self.tpdo_timeout_cycles} SYNCs{self._last_emcy()}")
        if not m.cycle() or not self.lockstep or not self.link_ok:
            return
        if m.wait_cycle(self.lockstep_timeout_s):
            self._missing = 0
            self._emcy_mark = len(m.emcy)
            return
        self.missed_cycles += 1
        self._missing += 1
        # a node that reported an error (EMCY) and then stops answering has said why: no waiting
        told = any(ev.code for ev in m.emcy[self._emcy_mark:])
        if self._missing >= self.tpdo_timeout_cycles or told:
            self.lose_link(f"TPDOs of node(s) {m.stale_nodes(1)} missing or stale for {self._missing} cycles "
                           f"(lockstep wait {self.lockstep_timeout_s} s each){self._last_emcy()}")

    def _last_emcy(self) -> str:
        """'; last EMCY: ...' when a node reported an error before going silent."""
        errors = [ev for ev in (self.master.emcy if self.master else []) if ev.code]
        return f"; last EMCY: {errors[-1].message}" if errors else ""

    def lose_link(self, why: str) -> None:
        if self.link_ok:
            self.link_ok = False
            self.link_message = why
            self.events.append((self.master.tick if self.master else 0, f"LINK LOST: {why}"))
            log.error("CiA 402 link lost: %s", why)

    def close(self) -> None:
        if self.master is not None:
            self.master.close()
            self.master = None
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None
        if self._trace_notifier is not None:
            self._trace_notifier.stop()
            self._trace_notifier = None
            self._trace_log.stop()
        if self._trace_bus is not None:
            self._trace_bus.shutdown()
            self._trace_bus = None
