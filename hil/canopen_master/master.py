"""A CiA 402 CANopen master configured by a bus file: boots the bus as real masters do, then
runs the cyclic exchange with precompiled PDO layouts.

Boot (:meth:`CanopenMaster.boot`): NMT reset communication (all nodes); every node's boot-up
(``0x700 + id``, data ``00``) within its ``boot_timeout_s`` (missing ones named); 0x1000
(CiA 402 in the low 16 bits) and 0x1018 against the file; by SDO: every PDO of the EDS
disabled (COB-ID bit 31), the file's PDOs written (mapping count 0, entries, count, transmission
type, COB-ID valid), 0x6060 mode, 0x1006 SYNC period (µs), 0x1017 / 0x1016 heartbeats, the
file's extra writes; every value read back and compared; NMT start; statusword and position read once by SDO (the state before the first SYNC); the
master's heartbeat.

Per tick: :meth:`set_commands` (rad/s for CSV drives → 0x60FF, rad for CSP drives → 0x607A, in
the drive's units; the DA code → 0x2001 for drives in the manufacturer-specific ``analog`` mode),
:meth:`cycle` (the enable sequencer's controlwords, each RPDO packed with a precompiled
``struct.Struct``, then SYNC, every ``sync_period_ticks``: all in one call,
:mod:`hil.transport.batch_send`, one socket write on socketcand);
TPDOs are unpacked in the bus thread into per-object lists (:meth:`value`). EMCY frames are
decoded into text (:attr:`emcy`). :meth:`close`: controlword 0x06 then 0x00, NMT stop, no more
SYNC. Nothing here assumes which drive (or emulator) is on the other end.
"""

from __future__ import annotations

import logging
import struct
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import can
import numpy as np

from controller.errors import RunError
from hil.canopen_master.busfile import (CONTROLWORD, POSITION_ACTUAL, STATUSWORD, TARGET_POSITION, TARGET_VELOCITY,
                                       VELOCITY_ACTUAL, BusFile, NodeConfig, PdoConfig)
from hil.canopen_master.cia402 import DISABLE_VOLTAGE, SHUTDOWN, DriveState, EnableSequencer, state_of
from hil.canopen_master.emcy import EmcyEvent, decode_frame
from hil.wire.canopen_frames import COB_INVALID, NMT, NMT_RESET_COMMUNICATION, NMT_START, NMT_STOP

log = logging.getLogger("robot_hil.canopen_master")

INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1
INT16_MIN, INT16_MAX = -(1 << 15), (1 << 15) - 1
_VELOCITY, _POSITION, _DA = 0, 1, 2  # the kinds of a node's command (set_commands)


class MasterError(RunError):
    """The bus could not be booted or run (the message names the node and the step)."""


@dataclass(frozen=True)
class _Rpdo:
    node: int  # position in the bus file's node list
    message: can.Message
    layout: struct.Struct
    sources: tuple[list, ...]  # per mapped object: the list of its values (one per node)


class _CyclicListener(can.Listener):
    """canopen's ``MessageListener`` with the cyclic frames (the every-SYNC TPDOs, extra cyclic
    inputs: 11-bit data frames) handed straight to their callback; every other frame, and any
    callback subscribed to the same COB-ID through the network, as canopen does it."""

    def __init__(self, network: Any, cyclic: dict[int, Callable]) -> None:
        self.network = network
        self.cyclic = cyclic

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame:
            return
        if msg.is_extended_id:
            try:
                self.network.notify(msg.arbitration_id, msg.data, msg.timestamp)
            except Exception as exc:  # a callback's error must not stop the bus thread (as canopen)
                log.error("%s", exc)
            return
        self.on_frame(msg.arbitration_id, msg.data, msg.timestamp)

    def on_frame(self, cid: int, data: bytearray, timestamp: float) -> None:
        """An 11-bit data frame (also straight from :mod:`hil.transport.socketcand_reader`)."""
        try:
            cb = self.cyclic.get(cid)
            if cb is not None:
                cb(cid, data, timestamp)
                if cid not in self.network.subscribers:
                    return
            self.network.notify(cid, data, timestamp)
        except Exception as exc:  # a callback's error must not stop the bus thread (as canopen)
            log.error("%s", exc)

    def stop(self) -> None:
        pass


def _wrap32(v: int) -> int:
    return (v + (1 << 31)) % (1 << 32) - (1 << 31)


class CanopenMaster:
    """The master of one bus file's drives (see the module docstring).

    ``period_s``: the control period (s); ``bus``: an open python-can bus to use (default: the
    bus file's ``[can]`` table, opened at :meth:`boot` and closed at :meth:`close`)."""

    def __init__(self, bus_file: BusFile, period_s: float, bus: can.BusABC | None = None) -> None:
        self.file = bus_file
        self.period_s = period_s
        self.nodes: tuple[NodeConfig, ...] = bus_file.nodes
        n = len(self.nodes)
        self._bus = bus
        self._own_bus = bus is None
        self.network = None
        self.remote: list[Any] = []
        self.started = False
        self.tick = 0
        self.emcy: list[EmcyEvent] = []
        self.boot_log: list[str] = []  # one line per boot step and node, for the user
        self.on_emcy: list[Callable[[EmcyEvent], None]] = []
        self.last_heartbeat = [0.0] * n  # time.monotonic() of each node's last heartbeat
        self.nmt_state = [None] * n  # last heartbeat state byte
        self._booted = [threading.Event() for _ in range(n)]
        self.sequencers = [EnableSequencer(bus_file.master.enable_timeout_ticks) for _ in range(n)]
        self.enable = [False] * n
        self.fault_reset = [False] * n
        self._switch_off = False
        # one list per mapped object key, one value per node (drive units)
        self.outputs: dict[tuple[int, int], list[int]] = {}
        self.inputs: dict[tuple[int, int], list[int]] = {}
        for node in self.nodes:
            for p in node.rpdo:
                for o in p.objects:
                    self.outputs.setdefault(o.key, [0] * n)
            for p in node.tpdo:
                for o in p.objects:
                    self.inputs.setdefault(o.key, [0] * n)
        self._controlword = self.outputs[CONTROLWORD]
        self._statusword = self.inputs[STATUSWORD]
        self._rpdos = [_Rpdo(i, can.Message(arbitration_id=p.cob_id, is_extended_id=False, data=bytes(p.layout.size)),
                             p.layout, tuple(self.outputs[o.key] for o in p.objects))
                       for i, node in enumerate(self.nodes) for p in node.rpdo]
        self._sync = can.Message(arbitration_id=bus_file.master.sync_cob_id, is_extended_id=False, data=b"")
        # the per-tick plan: (COB-ID, node, pack, value lists) per RPDO; the frames, the SYNC last
        self._rpdo_plan = [(r.message.arbitration_id, r.node, r.layout.pack, r.sources) for r in self._rpdos]
        self._frames: list[tuple[int, bytes]] = [(0, b"")] * len(self._rpdos) + [(bus_file.master.sync_cob_id, b"")]
        self._send_frames = None  # set at boot (hil.transport.batch_send)
        self._cyclic: dict[int, Callable] = {}  # COB-ID → callback of the cyclic inputs (_CyclicListener)
        self._tpdo_slot: dict[int, int] = {}
        sync_tpdos = [p for node in self.nodes for p in node.tpdo if p.transmission_type == 1]
        self._expected = len(sync_tpdos)
        self._n_drive_slots = self._expected  # the bus file's own; add_cyclic_input appends more
        self._slot_node: list[int] = []  # node ID of each every-SYNC TPDO
        for node in self.nodes:
            for p in node.tpdo:
                if p.transmission_type == 1:
                    self._tpdo_slot[p.cob_id] = len(self._slot_node)
                    self._slot_node.append(node.node_id)
        self._extra: list[tuple[int, struct.Struct, Callable[[tuple], None], int]] = []
        # freshness: SYNCs sent, and per every-SYNC TPDO the SYNCs it has answered (CAN keeps the
        # order of one sender's frames, so the n-th TPDO of a node answers the n-th SYNC)
        self.syncs = 0
        # SYNC → the cycle's last answer, ns (a ring of the last 2**16 cycles, for benchmarks)
        self.cycle_ns = np.zeros(1 << 16, dtype=np.int64)
        self._t_sync = 0
        self._answers = [0] * self._expected
        self._n_fresh = 0
        self._lock = threading.Lock()
        self._cycle_done = threading.Event()
        self._wait_done: Callable[[float], bool] = self._cycle_done.wait
        self._heartbeat_task = None
        self._target_keys = [nd.target for nd in self.nodes]
        # per node: (the target's value list, drive units per rad or rad/s, its kind), bound once
        self._cmd_plan = [(self.outputs[key], nd.units.velocity_units_per_rad_s if key == TARGET_VELOCITY
                           else nd.units.increments_per_rad if key == TARGET_POSITION else 1.0,
                           _VELOCITY if key == TARGET_VELOCITY else _POSITION if key == TARGET_POSITION else _DA)
                          for nd, key in zip(self.nodes, self._target_keys)]

    # ------------------------------------------------------------------ boot
    def boot(self) -> None:
        """Everything up to NMT start (see the module docstring); :class:`MasterError` names
        the node and step that failed, and leaves the bus closed."""
        import canopen

        from hil.transport.local_bus import LocalHubBus, open_bus

        if self._bus is None:
            try:
                self._bus = open_bus(self.file.can)
            except Exception as exc:  # python-can raises several types for a bad config
                raise MasterError(f"{self.file.path}: cannot open the CAN bus {dict(self.file.can)}: {exc}") from None
        self.network = canopen.Network(self._bus)
        self.network.listeners[0] = _CyclicListener(self.network, self._cyclic)
        from hil.transport.batch_send import batch_sender
        from hil.transport.bus_thread import connect

        self._send_frames = batch_sender(self._bus, self.network.send_lock)
        if isinstance(self._bus, LocalHubBus):  # a hub of this process: the waiting thread serves it
            hub, done = self._bus.hub, self._cycle_done
            self._wait_done = lambda timeout_s: hub.serve_until(done, timeout_s)
        for i, nd in enumerate(self.nodes):
            node = canopen.RemoteNode(nd.node_id, self.file.od[nd.node_id])
            node.sdo.RESPONSE_TIMEOUT = self.file.master.sdo_timeout_s
            self.network.add_node(node)
            # the master's own heartbeat and EMCY callbacks below take frames of any length;
            # canopen's consumers raise on a short one, which stops the master's from running
            self.network.unsubscribe(0x700 + nd.node_id, node.nmt.on_heartbeat)
            self.network.unsubscribe(0x080 + nd.node_id, node.emcy.on_emcy)
            self.remote.append(node)
            self.network.subscribe(0x700 + nd.node_id, self._heartbeat_cb(i))
            self.network.subscribe(0x080 + nd.node_id, self._emcy_cb(i))
        try:
            connect(self.network)
            self._reset_and_wait()
            for i in range(len(self.nodes)):
                self._check_identity(i)
            for i in range(len(self.nodes)):
                self._configure(i)
            for i, nd in enumerate(self.nodes):  # the cyclic frames: straight to their callback
                for p in nd.tpdo:
                    self._cyclic[p.cob_id] = self._tpdo_cb(i, p)
            for cob_id, layout, store, slot in self._extra:
                self._cyclic[cob_id] = self._extra_cb(layout, store, slot)
            self.network.send_message(NMT, bytes((NMT_START, 0)))
            self.boot_log.append(f"NMT start (all nodes); SYNC 0x{self.file.master.sync_cob_id:03X} every "
                                 f"{self.file.master.sync_period_ticks} control period(s)")
            for i, nd in enumerate(self.nodes):  # the state before the first SYNC, for the sequencer
                for key in (STATUSWORD, nd.feedback):
                    self.inputs[key][i] = int(self._read(i, *key, "first state"))
            mid = self.file.master.node_id
            self._heartbeat_task = self.network.send_periodic(0x700 + mid, bytes((0x05,)),
                                                              self.file.master.heartbeat_ms / 1000.0)
            self.started = True
        except BaseException:
            self.close()
            raise

    def _reset_and_wait(self) -> None:
        for ev in self._booted:
            ev.clear()
        self.network.send_message(NMT, bytes((NMT_RESET_COMMUNICATION, 0)))
        t0 = time.monotonic()
        missing = []
        for i, nd in enumerate(self.nodes):
            left = nd.boot_timeout_s - (time.monotonic() - t0)
            if not self._booted[i].wait(max(left, 0.0)):
                missing.append(nd)
        for nd in self.nodes:
            if nd not in missing:
                self.boot_log.append(f"node {nd.node_id} ('{nd.name}'): boot-up after NMT reset communication")
        if missing:
            names = ", ".join(f"{nd.node_id} ('{nd.name}')" for nd in missing)
            raise MasterError(f"no boot-up from node(s) {names} within {max(n.boot_timeout_s for n in missing):g} s "
                              f"after NMT reset communication on {dict(self.file.can) if self._own_bus else 'the bus'}")

    def _read(self, i: int, index: int, sub: int, step: str) -> int | float:
        od = self.file.od[self.nodes[i].node_id]
        var = od.get_variable(index, sub)
        try:
            return var.decode_raw(self.remote[i].sdo.upload(index, sub))
        except Exception as exc:
            raise MasterError(f"node {self.nodes[i].node_id}: {step}: SDO read of 0x{index:04X}:{sub:02X} failed: {exc}") from None

    def _write(self, i: int, index: int, sub: int, value: int | float, step: str) -> None:
        od = self.file.od[self.nodes[i].node_id]
        var = od.get_variable(index, sub)
        try:
            self.remote[i].sdo.download(index, sub, var.encode_raw(value))
        except Exception as exc:
            raise MasterError(f"node {self.nodes[i].node_id}: {step}: SDO write of 0x{index:04X}:{sub:02X} "
                              f"= {value!r} failed: {exc}") from None

    def _check_identity(self, i: int) -> None:
        nd = self.nodes[i]
        dev = self._read(i, 0x1000, 0, "device type")
        if dev & 0xFFFF != 402:
            raise MasterError(f"node {nd.node_id} ('{nd.name}'): device type 0x{dev:08X} is not a CiA 402 drive")
        ident = [f"device type 0x{dev:08X}"]
        for name, index, sub, want in nd.identity.expected():
            got = self._read(i, index, sub, "identity")
            if name != "device_type":
                ident.append(f"{name} 0x{got:08X}")
            if got != want:
                raise MasterError(f"node {nd.node_id} ('{nd.name}'): {name} (0x{index:04X}:{sub:02X}) is 0x{got:08X}, "
                                  f"the bus file {self.file.path} expects 0x{want:08X} (identity.{name})")
        self.boot_log.append(f"node {nd.node_id} ('{nd.name}'): {', '.join(ident)} (as the bus file expects)")

    def _configure(self, i: int) -> None:
        """PDOs, mode, SYNC period, heartbeats and extra writes by SDO, then read back."""
        nd = self.nodes[i]
        od = self.file.od[nd.node_id]
        expect: list[tuple[int, int, int | float, int]] = []  # index, sub, value, compare mask
        wanted = {(0x1400, p.number): p for p in nd.rpdo} | {(0x1800, p.number): p for p in nd.tpdo}
        for comm_base in (0x1400, 0x1800):
            for number in range(1, 513):
                comm = comm_base + number - 1
                if comm not in od:
                    continue
                cob = self._read(i, comm, 1, f"PDO {comm:04X}")
                if not cob & COB_INVALID:
                    self._write(i, comm, 1, cob | COB_INVALID, "disable PDO")
                p: PdoConfig | None = wanted.get((comm_base, number))
                if p is None:
                    expect.append((comm, 1, COB_INVALID, COB_INVALID))
                    continue
                mapping = comm + 0x200
                self._write(i, mapping, 0, 0, "PDO mapping")
                for k, o in enumerate(p.objects, 1):
                    self._write(i, mapping, k, o.mapping_entry, "PDO mapping")
                    expect.append((mapping, k, o.mapping_entry, 0xFFFFFFFF))
                self._write(i, mapping, 0, len(p.objects), "PDO mapping")
                expect.append((mapping, 0, len(p.objects), 0xFF))
                self._write(i, comm, 2, p.transmission_type, "PDO transmission type")
                expect.append((comm, 2, p.transmission_type, 0xFF))
                self._write(i, comm, 1, p.cob_id, "enable PDO")
                expect.append((comm, 1, p.cob_id, COB_INVALID | 0x7FF))
        writes: list[tuple[int, int, int | float]] = [(0x6060, 0, nd.mode_code)]
        if 0x1006 in od:
            writes.append((0x1006, 0, round(self.period_s * self.file.master.sync_period_ticks * 1e6)))
        writes.append((0x1017, 0, nd.heartbeat_producer_ms))
        if nd.heartbeat_consumer_ms is not None:
            writes.append((0x1016, 1, self.file.master.node_id << 16 | nd.heartbeat_consumer_ms))
        writes += [(w.index, w.subindex, w.value) for w in nd.sdo]
        for index, sub, value in writes:
            self._write(i, index, sub, value, "configuration")
            expect.append((index, sub, value, -1))
        for index, sub, value, mask in expect:
            got = self._read(i, index, sub, "read-back")
            ok = got == value if mask == -1 else (int(got) & mask) == (int(value) & mask)
            if not ok:
                raise MasterError(f"node {nd.node_id} ('{nd.name}'): read-back of 0x{index:04X}:{sub:02X} gave "
                                  f"{got!r}, {value!r} was written")
        pdos = "; ".join(f"{kind}{p.number} 0x{p.cob_id:03X} [{', '.join(f'{o.index:04X}:{o.subindex:02X}' for o in p.objects)}]"
                         for kind, ps in (("RPDO", nd.rpdo), ("TPDO", nd.tpdo)) for p in ps)
        self.boot_log.append(f"node {nd.node_id} ('{nd.name}'): mode {nd.mode.upper()} (0x6060 = {nd.mode_code}), {pdos}, "
                             f"heartbeat {nd.heartbeat_producer_ms} ms; {len(expect)} values written and read back")

    # ------------------------------------------------------------------ bus-thread callbacks
    def _heartbeat_cb(self, i: int):
        def cb(can_id: int, data: bytearray, timestamp: float) -> None:
            if not data:
                return
            self.last_heartbeat[i] = time.monotonic()
            self.nmt_state[i] = data[0] & 0x7F
            if data[0] == 0x00:
                self._booted[i].set()
        return cb

    def _emcy_cb(self, i: int):
        nd = self.nodes[i]

        def cb(can_id: int, data: bytearray, timestamp: float) -> None:
            ev = decode_frame(nd.node_id, bytes(data), timestamp)
            if ev is None:
                return
            self.emcy.append(ev)
            log.warning("%s", ev.message)
            for f in self.on_emcy:
                f(ev)
        return cb

    def _tpdo_cb(self, i: int, p: PdoConfig):
        unpack = p.layout.unpack_from
        size = p.layout.size
        dests = tuple(self.inputs[o.key] for o in p.objects)
        slot = self._tpdo_slot.get(p.cob_id) if p.transmission_type == 1 else None

        def cb(can_id: int, data: bytearray, timestamp: float) -> None:
            if len(data) < size:
                return
            for dest, v in zip(dests, unpack(data)):
                dest[i] = v
            if slot is not None:
                self._answered(slot)
        return cb

    # ------------------------------------------------------------------ per tick
    def set_commands(self, values: Sequence[float]) -> None:
        """Per node: the speed command (rad/s, CSV) or position setpoint (rad, CSP) at the joint
        (``units.velocity_to_drive`` / ``position_to_drive``, their factors bound once), or the
        DA code (``analog``, truncated to an integer, clamped to 16 bits)."""
        for i, (dest, scale, kind) in enumerate(self._cmd_plan):
            if kind == _DA:
                dest[i] = min(max(int(values[i]), INT16_MIN), INT16_MAX)
            else:
                v = round(values[i] * scale)
                dest[i] = _wrap32(v) if kind == _POSITION else min(max(v, INT32_MIN), INT32_MAX)

    def pack(self) -> list[can.Message]:
        """Step the enable sequencers and pack this tick's RPDOs (the messages are reused)."""
        out = []
        for r, (_, data) in zip(self._rpdos, self._pack_frames()):
            r.message.data = data
            out.append(r.message)
        return out

    def _pack_frames(self) -> list[tuple[int, bytes]]:
        """Step the enable sequencers; this tick's RPDOs as (COB-ID, data), then the SYNC."""
        sw, cw = self._statusword, self._controlword
        en, fr, off = self.enable, self.fault_reset, self._switch_off
        for i, seq in enumerate(self.sequencers):
            cw[i] = seq.step(sw[i], en[i], fr[i], off)
        frames = self._frames
        for k, (cob, i, pack, sources) in enumerate(self._rpdo_plan):
            frames[k] = (cob, pack(*[src[i] for src in sources]))
        return frames

    def cycle(self) -> bool:
        """One control tick: on a bus cycle, send the RPDOs then SYNC (one write where the bus
        allows, :mod:`hil.transport.batch_send`); True when a SYNC went out."""
        self.tick += 1
        if (self.tick - 1) % self.file.master.sync_period_ticks:
            return False
        frames = self._pack_frames()
        with self._lock:
            self.syncs += 1
            self._n_fresh = 0
            self._cycle_done.clear()
            self._t_sync = time.perf_counter_ns()
        self._send_frames(frames)
        return True

    def wait_cycle(self, timeout_s: float) -> bool:
        """Wait for every every-SYNC TPDO answering the last SYNC; False on timeout (a TPDO
        answering an earlier SYNC, late, does not count). On a hub of this process the waiting
        thread serves the hub meanwhile (:meth:`hil.transport.canhub.CanHub.serve_until`)."""
        return self._expected == 0 or self._wait_done(timeout_s)

    def stale_nodes(self, cycles: int) -> list[int]:
        """Node IDs with an every-SYNC TPDO whose latest frame answers a SYNC at least
        ``cycles`` SYNCs older than the last one sent (0: fresh)."""
        with self._lock:
            late = {self._slot_node[k] for k, a in enumerate(self._answers) if self.syncs - a >= cycles}
        return sorted(late)

    def add_cyclic_input(self, node_id: int, cob_id: int, layout: struct.Struct,
                         store: Callable[[tuple], None]) -> None:
        """Before :meth:`boot`: an every-SYNC frame of a node the bus file does not drive (e.g. an
        accelerometer booting with its own defaults), counted in the cycle like a TPDO;
        ``store`` gets its unpacked values in the bus thread."""
        if self.started:
            raise MasterError("add_cyclic_input: before boot()")
        slot = self._expected
        self._expected += 1
        self._answers.append(0)
        self._slot_node.append(node_id)
        self._extra.append((cob_id, layout, store, slot))

    def _extra_cb(self, layout: struct.Struct, store: Callable[[tuple], None], slot: int):
        unpack, size = layout.unpack_from, layout.size

        def cb(can_id: int, data: bytearray, timestamp: float) -> None:
            if len(data) < size:
                return
            store(unpack(data))
            self._answered(slot)
        return cb

    def _answered(self, slot: int) -> None:
        with self._lock:
            answers = self._answers
            if answers[slot] < self.syncs:  # a node cannot answer a SYNC not sent yet
                answers[slot] += 1
                if answers[slot] == self.syncs:
                    self._n_fresh += 1
                    if self._n_fresh == self._expected:
                        self.cycle_ns[self.syncs & 0xFFFF] = time.perf_counter_ns() - self._t_sync
                        self._cycle_done.set()

    def drive_answers(self) -> list[int]:
        """Per every-SYNC TPDO of the bus file's drives: the SYNCs it has answered."""
        return self._answers[:self._n_drive_slots]

    def staleness(self) -> int:
        """SYNCs the oldest every-SYNC TPDO lags behind the last SYNC sent (0: all fresh)."""
        with self._lock:
            return self.syncs - min(self._answers, default=self.syncs)

    # ------------------------------------------------------------------ feedback
    def value(self, index: int, sub: int = 0) -> list[int]:
        """The latest values (drive units, one per node) of a TPDO-mapped object."""
        return self.inputs[(index, sub)]

    def states(self) -> list[DriveState]:
        return [state_of(sw) for sw in self._statusword]

    def positions_rad(self) -> list[float]:
        """0x6064 of every node as a joint angle (rad; the counter's own zero; 0.0 for a node
        that does not map it)."""
        pos = self.inputs.get(POSITION_ACTUAL) or [0] * len(self.nodes)
        return [nd.units.position_from_drive(v) for nd, v in zip(self.nodes, pos)]

    def velocities_rad_s(self) -> list[float] | None:
        """0x606C of every node at the joint (rad/s), None when it is not mapped."""
        vals = self.inputs.get(VELOCITY_ACTUAL)
        return None if vals is None else [nd.units.velocity_from_drive(v) for nd, v in zip(self.nodes, vals)]

    def enable_problems(self) -> list[str]:
        """One line per drive whose enable sequence ran past ``enable_timeout_ticks``."""
        return [f"node {nd.node_id} ('{nd.name}'): not operation enabled after {s.waiting_ticks} ticks "
                f"(stuck in {s.state.name.lower().replace('_', ' ')})" for nd, s in zip(self.nodes, self.sequencers) if s.timed_out]

    def heartbeat_late(self, limit_s: float) -> list[int]:
        """Node IDs whose last heartbeat is older than ``limit_s``."""
        now = time.monotonic()
        return [nd.node_id for nd, t in zip(self.nodes, self.last_heartbeat) if now - t > limit_s]

    def read_absolute(self) -> dict[int, int]:
        """0x6064 by SDO for the nodes whose ``absolute_source`` is "0x6064": node ID → increments."""
        return {nd.node_id: int(self._read(i, 0x6064, 0, "absolute position"))
                for i, nd in enumerate(self.nodes) if nd.absolute_source == "0x6064"}

    # ------------------------------------------------------------------ shutdown
    def close(self, settle_s: float = 0.01) -> None:
        """Disable the drives (0x06 then 0x00), NMT stop, stop SYNC and the heartbeat."""
        if self.network is not None:
            try:
                if self.started:
                    for cw in (SHUTDOWN, DISABLE_VOLTAGE):
                        for i in range(len(self.nodes)):
                            self.enable[i] = False
                        self._switch_off = cw == DISABLE_VOLTAGE
                        for _ in range(2):
                            for msg in self.pack():
                                self._bus.send(msg)
                            self._bus.send(self._sync)
                            time.sleep(settle_s)
                    self.network.send_message(NMT, bytes((NMT_STOP, 0)))
            except Exception as exc:  # the bus may be gone already
                log.warning("CANopen master close: %s", exc)
            if self._heartbeat_task is not None:
                self._stop_heartbeat()
            self.started = False
            self.network.disconnect() if self._own_bus else self._stop_notifier()
            self.network = None
        elif self._own_bus and self._bus is not None:
            self._bus.shutdown()
        if self._own_bus:
            self._bus = None

    def _stop_heartbeat(self) -> None:
        """Stop the master's heartbeat before the bus closes. python-can's task thread is not
        joined by ``stop`` (it may sleep a whole period): a beat already being sent is waited
        for (its send lock), and one that races the bus's close ends the thread instead of
        raising in it."""
        task, self._heartbeat_task = self._heartbeat_task, None
        inner = getattr(task, "_task", None)  # canopen's PeriodicMessageTask -> python-can's task
        if inner is not None and hasattr(inner, "on_error"):
            inner.on_error = lambda exc: False
        task.stop()
        lock = getattr(inner, "send_lock", None)
        if lock is not None and lock.acquire(timeout=1.0):
            lock.release()

    def _stop_notifier(self) -> None:
        """Stop listening on a bus that belongs to the caller (it stays open)."""
        if self.network.notifier is not None:
            self.network.notifier.stop()
            self.network.notifier = None
