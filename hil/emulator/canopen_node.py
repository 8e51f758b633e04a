"""One emulated CiA 301 node on canopen's ``LocalNode`` (its object dictionary from an EDS and
its SDO server), with the rest of CiA 301 done here:

* NMT: start / stop / enter pre-operational / reset node / reset communication; both resets
  end in PRE-OPERATIONAL through a boot-up message (0x700 + n, data 0x00); reset node also
  resets the application (``on_reset_application``), reset communication restores 0x1000..0x1FFF.
* SDO only in PRE-OPERATIONAL and OPERATIONAL (a request in STOPPED gets no answer).
* Heartbeat producer (0x1017; the state byte follows the NMT state) and consumer (0x1016 sub 1:
  node ID << 16 | time in ms; armed by the first heartbeat heard, :meth:`check_heartbeat`
  calls ``on_heartbeat_lost`` once when it is late).
* 0x1001 error register (bit 0 while an error is present, plus the error's class bit),
  0x1003 pre-defined error field (newest first, sub 0 the count, writing 0 clears it, any other
  value is refused), EMCY (0x1014) on each error and the error reset EMCY (code 0x0000).
* PDOs: four RPDOs / TPDOs at most, laid out once at NMT start from their communication and
  mapping parameters (:mod:`hil.emulator.pdo_engine`); mapping changes are refused while the PDO is
  valid. RPDOs of transmission type 0..240 are applied at the next SYNC, 254/255 at once;
  TPDOs are sent by :meth:`send_tpdos` (type n: every n-th SYNC; 254/255: when their data
  changed, looked at on each SYNC and at NMT start). Not emulated: inhibit time (sub 3) and event
  timer (sub 5) are stored only, RTR-only PDOs, type 0 (acyclic synchronous) TPDOs.

The application (the drive) gives ``getters`` / ``setters`` keyed by (index, sub-index): a
getter serves SDO reads and TPDOs with a live value, a setter takes SDO writes and RPDO values
(ValueError: refused, SDO abort 0x06090030).
"""

from __future__ import annotations

import logging
import struct
import time
from pathlib import Path
from typing import Any, Callable, Mapping

import canopen
from canopen.sdo.exceptions import SdoAbortedError

from hil.emulator.pdo_engine import (ABORT_INVALID_VALUE, Layout, PdoRefused, check_mapping_entry,
                                     check_pdo_write, compile_layout)
from hil.wire.canopen_frames import COB_INVALID
from hil.wire.eds import import_od

log = logging.getLogger("robot_hil.cabinet")

NMT_STATE_BYTE = {"INITIALISING": 0x00, "STOPPED": 0x04, "OPERATIONAL": 0x05, "PRE-OPERATIONAL": 0x7F}
EMCY_HEARTBEAT_LOST = 0x8130  # life guard error or heartbeat error
EMCY_PDO_LENGTH = 0x8210  # PDO not processed due to length error
EMCY_SYNC_CONFLICT = 0x8100  # communication, generic: a second SYNC producer seen
HISTORY_LENGTH = 8


def error_register(code: int) -> int:
    """0x1001 for an error code: bit 0 generic, plus current (1), voltage (2), temperature (3),
    communication (4), device profile (5) or manufacturer (7) by the code's class."""
    cls = code >> 12
    bit = {2: 0x02, 3: 0x04, 4: 0x08, 8: 0x10, 0xF: 0x80}.get(cls, 0x20 if cls in (5, 6, 7, 9) else 0)
    return 0x01 | bit


class EmulatedNode:
    """One node; ``preload``: (index, sub) → value written over the EDS defaults at every reset
    (the device's own defaults, e.g. its heartbeat time)."""

    def __init__(self, network: canopen.Network, node_id: int, eds: Path,
                 getters: Mapping[tuple[int, int], Callable[[], Any]] | None = None,
                 setters: Mapping[tuple[int, int], Callable[[Any], None]] | None = None,
                 preload: Mapping[tuple[int, int], Any] | None = None,
                 on_reset_application: Callable[[], None] = lambda: None,
                 on_heartbeat_lost: Callable[[], None] = lambda: None) -> None:
        self.network = network
        self.node_id = node_id
        self.node = canopen.LocalNode(node_id, import_od(eds, node_id=node_id))
        self.od = self.node.object_dictionary
        self.getters = dict(getters or {})
        self.getters[(0x1001, 0)] = lambda: self.error_register
        self.setters = dict(setters or {})
        self.preload = dict(preload or {})
        self.on_reset_application = on_reset_application
        self.on_heartbeat_lost = on_heartbeat_lost
        self.state = "INITIALISING"
        self.error_register = 0
        self.history: list[int] = []
        self.syncs = 0
        self.rpdo_seen = False
        self.malformed = 0
        self.sdo_malformed = 0  # SDO requests ignored (not 8 bytes, or unparsable)
        self.emcy_sent: list[int] = []
        self._rpdos: list[tuple[int, Callable]] = []
        self.tpdos: list[list] = []  # [cob_id, transmission type, Layout, getters, last data]
        self._pending: dict[int, tuple[Layout, tuple]] = {}
        self._hb_consumer: tuple[int, float] | None = None  # (producer node ID, time s)
        self._hb_last: float | None = None
        self._hb_cb: tuple[int, Callable] | None = None
        network.add_node(self.node)
        network.unsubscribe(0, self.node.nmt.on_command)
        network.subscribe(0, self._on_nmt)
        network.unsubscribe(0x600 + node_id, self.node.sdo.on_request)
        network.subscribe(0x600 + node_id, self._on_sdo)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)

    # ------------------------------------------------------------------ dictionary
    def get(self, index: int, sub: int = 0) -> Any:
        """A value of the dictionary (stored or EDS default)."""
        return self.od.get_variable(index, sub).decode_raw(self.node.get_data(index, sub))

    def store(self, index: int, sub: int, value: Any) -> None:
        self.node.data_store.setdefault(index, {})[sub] = self.od.get_variable(index, sub).encode_raw(value)

    def _data_type(self, index: int, sub: int) -> int:
        var = self.od.get_variable(index, sub)
        if var is None:
            raise KeyError((index, sub))
        return var.data_type

    def _mappable(self, index: int, sub: int) -> bool:
        return bool(self.od.get_variable(index, sub).pdo_mappable)

    def _on_read(self, index: int, subindex: int, od: Any, **_: Any) -> Any:
        g = self.getters.get((index, subindex))
        if g is not None:
            return g()
        if index == 0x1003:
            if subindex == 0:
                return len(self.history)
            return self.history[subindex - 1] if subindex <= len(self.history) else 0
        return None

    def _on_write(self, index: int, subindex: int, od: Any, data: bytes, **_: Any) -> None:
        value = od.decode_raw(data)
        try:
            if 0x1400 <= index <= 0x1BFF and (index & 0x1FF) < 4:
                self._check_pdo_write(index, subindex, value)
            elif index == 0x1003:
                if subindex != 0 or value != 0:
                    raise PdoRefused(ABORT_INVALID_VALUE)
                self.history.clear()
            elif index == 0x1016 and subindex == 1:
                self._arm_consumer(int(value))
            s = self.setters.get((index, subindex))
            if s is not None:
                s(value)
        except PdoRefused as exc:
            raise SdoAbortedError(exc.code) from None
        except ValueError:
            raise SdoAbortedError(ABORT_INVALID_VALUE) from None

    def _check_pdo_write(self, index: int, sub: int, value: int) -> None:
        base, n = index & 0xFE00, index & 0x1FF
        is_tpdo = base in (0x1800, 0x1A00)
        comm = (0x1800 if is_tpdo else 0x1400) + n
        mapping = (0x1A00 if is_tpdo else 0x1600) + n
        old_cob = self.get(comm, 1)
        valid = not old_cob & COB_INVALID
        is_mapping = index == mapping
        entries = [self.get(mapping, k) for k in range(1, 9)] if is_mapping else []
        if is_mapping and sub >= 1:
            check_mapping_entry(value, self._mappable, self._data_type)
        check_pdo_write(sub, value, valid, old_cob, self.get(mapping, 0), entries, is_mapping, is_tpdo)

    # ------------------------------------------------------------------ errors
    def raise_error(self, code: int) -> None:
        """An error: 0x1001 set, 0x1003 entry, EMCY with the code."""
        self.error_register = error_register(code)
        self.history.insert(0, code & 0xFFFF)
        del self.history[HISTORY_LENGTH:]
        self.emcy(code, self.error_register)

    def clear_error(self) -> None:
        """The error is gone (fault reset): 0x1001 = 0, the error reset EMCY (0x0000)."""
        self.error_register = 0
        self.emcy(0x0000, 0)

    def emcy(self, code: int, register: int) -> None:
        self.emcy_sent.append(code)
        self.node.emcy.send(code, register)

    # ------------------------------------------------------------------ NMT
    def boot(self, application: bool = True) -> None:
        """Power-on or reset node (``application``) / reset communication: defaults restored,
        boot-up message, PRE-OPERATIONAL."""
        self._stop_pdos()
        self.node.nmt.stop_heartbeat()
        self._disarm_consumer()
        for index in list(self.node.data_store):
            if application or 0x1000 <= index <= 0x1FFF:
                del self.node.data_store[index]
        for (index, sub), value in self.preload.items():
            if application or 0x1000 <= index <= 0x1FFF:
                self.store(index, sub, value)
        if application:
            self.error_register = 0
            self.history.clear()
            self.on_reset_application()
        self.node.nmt.send_command(0x82)  # INITIALISING: the boot-up frame 0x700 + n, data 0x00
        self.node.nmt.send_command(0x80)  # PRE-OPERATIONAL: heartbeat from 0x1017
        self.state = "PRE-OPERATIONAL"

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != 2 or data[1] not in (0, self.node_id):
            return
        cmd = data[0]
        if cmd in (0x81, 0x82):
            self.boot(application=cmd == 0x81)
        elif cmd == 0x01 and self.state != "OPERATIONAL":
            self._start_pdos()
            self.state = "OPERATIONAL"
            self.node.nmt.send_command(0x01)
        elif cmd in (0x02, 0x80):
            self._stop_pdos()
            self.state = "STOPPED" if cmd == 0x02 else "PRE-OPERATIONAL"
            self.node.nmt.send_command(cmd)

    def _on_sdo(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """An SDO request; one that is not 8 bytes (CiA 301) or that canopen's server cannot
        parse (e.g. a segment with no transfer open) is ignored and counted (``sdo_malformed``)."""
        if self.state not in ("PRE-OPERATIONAL", "OPERATIONAL"):
            return
        if len(data) != 8:
            self.sdo_malformed += 1
            return
        try:
            self.node.sdo.on_request(can_id, data, timestamp)
        except (struct.error, TypeError, AttributeError, KeyError, ValueError) as exc:
            self.sdo_malformed += 1
            log.warning("node %d: SDO request %s ignored: %s", self.node_id, bytes(data).hex(" "), exc)

    # ------------------------------------------------------------------ heartbeat consumer
    def _arm_consumer(self, value: int) -> None:
        self._disarm_consumer()
        producer, ms = (value >> 16) & 0x7F, value & 0xFFFF
        if producer == 0 or ms == 0:
            return
        self._hb_consumer = (producer, ms / 1000.0)

        def heard(can_id: int, data: bytearray, timestamp: float) -> None:
            self._hb_last = time.monotonic()
        self._hb_cb = (0x700 + producer, heard)
        self.network.subscribe(0x700 + producer, heard)

    def _disarm_consumer(self) -> None:
        if self._hb_cb is not None:
            self.network.unsubscribe(*self._hb_cb)
        self._hb_consumer = self._hb_cb = self._hb_last = None

    def check_heartbeat(self, now: float) -> None:
        """Call often: a heartbeat heard once and now late calls ``on_heartbeat_lost`` (once,
        until the next heartbeat)."""
        if self._hb_consumer is None or self._hb_last is None:
            return
        if now - self._hb_last > self._hb_consumer[1]:
            self._hb_last = None
            log.warning("node %d: heartbeat of node %d lost", self.node_id, self._hb_consumer[0])
            self.on_heartbeat_lost()

    # ------------------------------------------------------------------ PDOs
    def _accessor(self, key: tuple[int, int]) -> Callable[[], Any]:
        g = self.getters.get(key)
        return g if g is not None else (lambda: self.get(*key))

    def _start_pdos(self) -> None:
        self._stop_pdos()
        self.syncs = 0
        for n in range(4):
            for comm, mapping, tx in ((0x1400 + n, 0x1600 + n, False), (0x1800 + n, 0x1A00 + n, True)):
                if comm not in self.od or mapping not in self.od:
                    continue
                cob = self.get(comm, 1)
                if cob & COB_INVALID:
                    continue
                entries = [self.get(mapping, k) for k in range(1, self.get(mapping, 0) + 1)]
                layout = compile_layout(entries, self._data_type)
                tt = self.get(comm, 2)
                if tx:
                    getters = tuple(self._accessor(k) for k in layout.keys)
                    self.tpdos.append([cob & 0x7FF, tt, layout, getters, None])
                else:
                    setters = tuple(self.setters.get(k) or self._storer(k) for k in layout.keys)
                    cb = self._rpdo_cb(n, layout, setters, tt <= 240)
                    self.network.subscribe(cob & 0x7FF, cb)
                    self._rpdos.append((cob & 0x7FF, cb))
        self.send_tpdos(event_only=True)

    def _storer(self, key: tuple[int, int]) -> Callable[[Any], None]:
        return lambda v: self.store(key[0], key[1], v)

    def _stop_pdos(self) -> None:
        for cob, cb in self._rpdos:
            self.network.unsubscribe(cob, cb)
        self._rpdos, self.tpdos, self._pending = [], [], {}

    def _rpdo_cb(self, n: int, layout: Layout, setters: tuple, synchronous: bool):
        frame = layout.frame
        size = frame.size

        def cb(can_id: int, data: bytearray, timestamp: float) -> None:
            if len(data) < size:
                self.malformed += 1
                log.warning("node %d: RPDO 0x%03X with DLC %d < %d ignored", self.node_id, can_id, len(data), size)
                self.emcy(EMCY_PDO_LENGTH, self.error_register | 0x10)
                return
            values = frame.unpack_from(data)
            self.rpdo_seen = True
            if synchronous:
                self._pending[n] = (setters, values)
            else:
                _apply(setters, values)
        return cb

    def apply_rpdos(self) -> None:
        """At a SYNC: the synchronous RPDOs received since the last one take effect."""
        if self._pending:
            for setters, values in self._pending.values():
                _apply(setters, values)
            self._pending = {}

    def send_tpdos(self, event_only: bool = False, out: list | None = None) -> None:
        """After a SYNC (``event_only`` False; counts the SYNC): the TPDOs that are due; with
        ``out`` the synchronous ones are appended to it as (COB-ID, data) for the caller to send."""
        if not event_only:
            self.syncs += 1
        syncs, send = self.syncs, self.network.send_message
        for t in self.tpdos:
            cob, tt, layout, getters, last = t
            if tt <= 240:
                if event_only or tt == 0 or syncs % tt:
                    continue
                data = layout.frame.pack(*[g() for g in getters])
                if out is None:
                    send(cob, data)
                else:
                    out.append((cob, data))
            else:
                data = layout.frame.pack(*[g() for g in getters])
                if data != last:
                    t[4] = data
                    send(cob, data)


def _apply(setters: tuple, values: tuple) -> None:
    for s, v in zip(setters, values):
        try:
            s(v)
        except ValueError:
            pass  # an RPDO value the drive refuses (e.g. an unsupported mode) is ignored
