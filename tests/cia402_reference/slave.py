"""Reference CiA 402 servo drives on canopen's ``LocalNode`` (test-only; see the package doc).

Each drive: NMT (boot-up after power-on and after reset node / reset communication, which
restore the EDS defaults of the whole dictionary / of 0x1000..0x1FFF; heartbeat from 0x1017);
PDOs taken from the dictionary at NMT start (whatever the master wrote by SDO); on SYNC: the
synchronous RPDOs received since the last SYNC applied, the CiA 402 state machine stepped on
the controlword, the axis moved one communication cycle (0x1006, µs), the TPDOs sent
(transmission type n: every n-th SYNC; 254/255: when their data changed).

Axis, in increments: CSV (mode 9) integrates 0x60FF (increments/s) exactly (remainder kept in
increment·µs; 0x606C = 0x60FF); CSP (mode 8) takes 0x607A, faulting with EMCY 0x8611 (following error) when a
setpoint is further than 0x6065 from the position. :meth:`ReferenceDrive.fault` raises any
error code (EMCY, 0x603F, 0x1001); a fault reset (rising edge of controlword bit 7) clears it
with EMCY 0x0000.
"""

from __future__ import annotations

import struct
import threading
from pathlib import Path

import can
import canopen

EDS_PATH = Path(__file__).with_name("cia402_servo.eds")

_CODES = {0x01: "?", 0x02: "b", 0x03: "h", 0x04: "i", 0x05: "B", 0x06: "H", 0x07: "I", 0x08: "f",
          0x11: "d", 0x15: "q", 0x1B: "Q"}

# CiA 402 statusword of each state (bit 4 "voltage enabled" and bit 9 "remote" as a drive sets them)
NOT_READY, SOD, RTSO, SO, OE, QSA, FRA, FAULT = (
    "not ready", "switch on disabled", "ready to switch on", "switched on", "operation enabled",
    "quick stop active", "fault reaction active", "fault")
STATUSWORD = {NOT_READY: 0x0000, SOD: 0x0240, RTSO: 0x0221, SO: 0x0233, OE: 0x0237, QSA: 0x0217,
              FRA: 0x021F, FAULT: 0x0218}


def _command(cw: int) -> str | None:
    """Device control command of a controlword (CiA 402 command table, bits 0-3 and 7)."""
    if cw & 0x82 == 0x00:
        return "disable voltage"
    if cw & 0x86 == 0x02:
        return "quick stop"
    if cw & 0x87 == 0x06:
        return "shutdown"
    if cw & 0x8F == 0x07:
        return "switch on"  # also "disable operation" from OPERATION ENABLED
    if cw & 0x8F == 0x0F:
        return "enable operation"
    return None


#: (state, command) → next state; SWITCH ON from READY TO SWITCH ON with bit 3 set stops in
#: SWITCHED ON for one cycle (transition 3, then 4 on the next SYNC)
TRANSITIONS = {
    (SOD, "shutdown"): RTSO,
    (RTSO, "switch on"): SO, (RTSO, "enable operation"): SO,
    (RTSO, "disable voltage"): SOD, (RTSO, "quick stop"): SOD,
    (SO, "enable operation"): OE, (SO, "shutdown"): RTSO,
    (SO, "disable voltage"): SOD, (SO, "quick stop"): SOD,
    (OE, "switch on"): SO, (OE, "shutdown"): RTSO, (OE, "disable voltage"): SOD,
    (OE, "quick stop"): QSA,
    (QSA, "disable voltage"): SOD,
}


class ReferenceDrive:
    """One drive; ``position_inc``: its position counter at power-on (increments)."""

    def __init__(self, network: canopen.Network, node_id: int, position_inc: int = 0,
                 eds: Path = EDS_PATH) -> None:
        self.network = network
        self.node = canopen.LocalNode(node_id, canopen.import_od(str(eds), node_id=node_id))
        self.od = self.node.object_dictionary
        network.add_node(self.node)
        network.unsubscribe(0, self.node.nmt.on_command)  # NMT handled below (boot-up on reset)
        network.subscribe(0, self._on_nmt)
        self.node_id = node_id
        self.lock = threading.RLock()
        self.state = NOT_READY
        self.nmt = "INITIALISING"
        self.position_inc = position_inc
        self._rem = 0  # increment·µs not yet a whole increment (CSV)
        self._last_cw = 0
        self._pending_fault = 0
        self._rpdos: list[tuple[int, struct.Struct, tuple, bool]] = []
        self._pending: list[tuple[struct.Struct, tuple, bytes]] = []
        self._tpdos: list[list] = []
        self._sync_cob: int | None = None
        self.syncs = 0

    # ------------------------------------------------------------------ dictionary access
    def get(self, index: int, sub: int = 0):
        return self.od.get_variable(index, sub).decode_raw(self.node.get_data(index, sub))

    def set(self, index: int, sub: int, value) -> None:
        self.node.data_store.setdefault(index, {})[sub] = self.od.get_variable(index, sub).encode_raw(value)

    # ------------------------------------------------------------------ NMT
    def power_on(self) -> None:
        self._reset(node=True)

    def _reset(self, node: bool) -> None:
        with self.lock:
            self._stop_pdos()
            for index in list(self.node.data_store):
                if node or 0x1000 <= index <= 0x1FFF:
                    del self.node.data_store[index]
            if node:
                self.state, self._pending_fault, self._rem = NOT_READY, 0, 0
            self._publish()
            self.node.nmt.send_command(0x82)  # INITIALISING: the boot-up frame
            self.node.nmt.send_command(0x80)  # PRE-OPERATIONAL: heartbeat from 0x1017
            self.nmt = "PRE-OPERATIONAL"
            if self.state == NOT_READY:
                self.state = SOD  # self-test passed
            self._publish()

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != 2 or data[1] not in (0, self.node_id):
            return
        cmd = data[0]
        if cmd in (0x81, 0x82):
            self._reset(node=cmd == 0x81)
        elif cmd == 0x01:
            with self.lock:
                self._start_pdos()
                self.nmt = "OPERATIONAL"
                self.node.nmt.send_command(0x01)
        elif cmd in (0x02, 0x80):
            with self.lock:
                self._stop_pdos()
                self.nmt = "STOPPED" if cmd == 0x02 else "PRE-OPERATIONAL"
                self.node.nmt.send_command(cmd)

    # ------------------------------------------------------------------ PDOs from the dictionary
    def _layout(self, mapping: int) -> tuple[struct.Struct, tuple]:
        keys, fmt = [], "<"
        for k in range(1, self.get(mapping, 0) + 1):
            entry = self.get(mapping, k)
            index, sub = entry >> 16, (entry >> 8) & 0xFF
            fmt += _CODES[self.od.get_variable(index, sub).data_type]
            keys.append((index, sub))
        return struct.Struct(fmt), tuple(keys)

    def _start_pdos(self) -> None:
        self._stop_pdos()
        for n in range(512):
            if 0x1400 + n in self.od:
                cob = self.get(0x1400 + n, 1)
                if not cob & 0x8000_0000:
                    layout, keys = self._layout(0x1600 + n)
                    sync = self.get(0x1400 + n, 2) <= 240
                    cb = self._rpdo_cb(layout, keys, sync)
                    self.network.subscribe(cob & 0x7FF, cb)
                    self._rpdos.append((cob & 0x7FF, cb))
            if 0x1800 + n in self.od:
                cob = self.get(0x1800 + n, 1)
                if not cob & 0x8000_0000:
                    layout, keys = self._layout(0x1A00 + n)
                    self._tpdos.append([cob & 0x7FF, self.get(0x1800 + n, 2), layout, keys, None])
        self._sync_cob = self.get(0x1005) & 0x7FF
        self.network.subscribe(self._sync_cob, self._on_sync)
        self._send_tpdos(event_only=True)

    def _stop_pdos(self) -> None:
        for cob, cb in self._rpdos:
            self.network.unsubscribe(cob, cb)
        self._rpdos, self._tpdos, self._pending = [], [], []
        if self._sync_cob is not None:
            self.network.unsubscribe(self._sync_cob, self._on_sync)
            self._sync_cob = None

    def _rpdo_cb(self, layout: struct.Struct, keys: tuple, sync: bool):
        def cb(can_id: int, data: bytearray, timestamp: float) -> None:
            with self.lock:
                if len(data) < layout.size:
                    self.node.emcy.send(0x8210, 0x11)  # PDO not processed due to length error
                    return
                if sync:
                    self._pending.append((layout, keys, bytes(data)))
                else:
                    self._store(layout, keys, bytes(data))
        return cb

    def _store(self, layout, keys, data) -> None:
        for key, v in zip(keys, layout.unpack_from(data)):
            self.set(key[0], key[1], v)

    def _send_tpdos(self, event_only: bool) -> None:
        for t in self._tpdos:
            cob, tt, layout, keys, last = t
            data = layout.pack(*[self.get(*k) for k in keys])
            due = (tt in (254, 255) and data != last) or (not event_only and 1 <= tt <= 240 and self.syncs % tt == 0)
            if due:
                t[4] = data
                self.network.send_message(cob, data)

    # ------------------------------------------------------------------ the cycle
    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        with self.lock:
            self.syncs += 1
            for layout, keys, raw in self._pending:
                self._store(layout, keys, raw)
            self._pending = []
            self._step_state(self.get(0x6040))
            self._move(self.get(0x1006))
            self._publish()
            self._send_tpdos(event_only=False)

    def _step_state(self, cw: int) -> None:
        rising_reset = bool(cw & 0x80) and not self._last_cw & 0x80
        self._last_cw = cw
        if self._pending_fault and self.state not in (FRA, FAULT):
            self.state = FRA
            return
        if self.state == FRA:
            self.state = FAULT
            return
        if self.state == FAULT:
            if rising_reset:
                self._pending_fault = 0
                self.set(0x603F, 0, 0)
                self.state = SOD
                self.node.emcy.send(0x0000, 0x00)
            return
        if self.state == QSA:
            nxt = TRANSITIONS.get((QSA, _command(cw)), SOD)  # stopped: quick stop ends
        else:
            nxt = TRANSITIONS.get((self.state, _command(cw)), self.state)
        self.state = nxt

    def _move(self, cycle_us: int) -> None:
        mode = self.get(0x6060)
        if mode in (8, 9):
            self.set(0x6061, 0, mode)
        if self.state != OE or cycle_us == 0:
            self.set(0x606C, 0, 0)
            self._rem = 0
            return
        old = self.position_inc
        if self.get(0x6061) == 9:  # the ideal axis runs at the target velocity
            v = self.get(0x60FF)
            step, self._rem = divmod(v * cycle_us + self._rem, 1_000_000)
            self.position_inc = _wrap32(old + step)
            self.set(0x606C, 0, v)
        elif self.get(0x6061) == 8:
            target = self.get(0x607A)
            if abs(_wrap32(target - old)) > self.get(0x6065):
                self.fault(0x8611)
                return
            self.position_inc = target
            self.set(0x606C, 0, _wrap32((_wrap32(target - old) * 1_000_000) // cycle_us))

    def _publish(self) -> None:
        self.set(0x6041, 0, STATUSWORD[self.state])
        self.set(0x6064, 0, self.position_inc)

    def fault(self, code: int) -> None:
        """Raise a drive fault with this EMCY / 0x603F error code (FAULT at the next SYNC)."""
        with self.lock:
            self._pending_fault = code
            self.set(0x603F, 0, code)
            register = 0x01 | (0x02 if code >> 12 == 2 else 0x04 if code >> 12 == 3 else
                               0x08 if code >> 12 == 4 else 0x10 if code >> 8 == 0x81 else 0x80)
            self.set(0x1001, 0, register)
            self.node.emcy.send(code, register)


def _wrap32(v: int) -> int:
    return (v + (1 << 31)) % (1 << 32) - (1 << 31)


class ReferenceDriveSet:
    """Several reference drives on one python-can bus of their own (a cabinet of another
    vendor's drives); ``positions_inc``: node ID → position at power-on."""

    def __init__(self, can_config: dict, node_ids, positions_inc: dict[int, int] | None = None) -> None:
        self.bus = can.Bus(**can_config)
        self.network = canopen.Network(self.bus)
        self.network.NOTIFIER_CYCLE = 0.05  # its bus thread stops within 50 ms (canopen's default: 1 s)
        self.network.connect()
        self.drives = {nid: ReferenceDrive(self.network, nid, (positions_inc or {}).get(nid, 0)) for nid in node_ids}

    def power_on(self) -> "ReferenceDriveSet":
        for d in self.drives.values():
            d.power_on()
        return self

    def __getitem__(self, node_id: int) -> ReferenceDrive:
        return self.drives[node_id]

    def close(self) -> None:
        for d in self.drives.values():
            d.node.nmt.stop_heartbeat()
        self.network.disconnect()
