"""The CiA 402 CANopen master (hil.canopen_master) against an independent reference drive set
(tests/cia402_reference, a generic CiA 402 EDS + canopen LocalNode slaves), on python-can's
in-process ``virtual`` bus, with the raw frames watched by a plain ``can.Bus``."""

from __future__ import annotations

import math
import uuid
from dataclasses import replace
from pathlib import Path

import can
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cia402_reference import EDS_PATH, ReferenceDriveSet
from hil.canopen_master import BusFileError, CanopenMaster, MasterError, describe, load_bus_file
from hil.canopen_master.cia402 import DriveState, EnableSequencer, state_of
from hil.canopen_master.units import Units
from waiting import wait_for

EXAMPLE = Path(__file__).resolve().parents[1] / "hil" / "benches" / "drives_cia402.bus.toml"
EDS_LINE = 'eds = "../../tests/cia402_reference/cia402_servo.eds"'
PERIOD_S = 0.001


def variant(tmp_path: Path, *edits: tuple[str, str], append: str = "") -> Path:
    """The example bus file with text edits (old, new), written next to the test."""
    text = EXAMPLE.read_text().replace(EDS_LINE, f'eds = "{EDS_PATH.as_posix()}"')
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new, 1)
    p = tmp_path / "bus.toml"
    p.write_text(text + append)
    return p


@pytest.fixture
def channel():
    return f"h13-{uuid.uuid4().hex[:8]}"


MARKER_ID = 0x7FF  # no CANopen service (CiA 301's predefined set ends at LSS, 0x7E5)


class Watch:
    """Every frame on the bus, seen by a plain python-can listener in its own thread.

    ``mark`` and ``since`` first send a marker frame from a second connection and wait until the
    listener has it: the virtual bus queues frames in the order they were sent, so every frame
    sent before the call has then been seen too."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.marker_bus = can.Bus(interface="virtual", channel=channel)
        self.frames: list[can.Message] = []
        self.markers = 0
        self.notifier = can.Notifier(self.bus, [self._on], timeout=0.05)

    def _on(self, msg: can.Message) -> None:
        if msg.arbitration_id == MARKER_ID:
            self.markers += 1
        else:
            self.frames.append(msg)

    def _barrier(self) -> None:
        sent = self.markers + 1
        self.marker_bus.send(can.Message(arbitration_id=MARKER_ID, data=b"", is_extended_id=False))
        assert wait_for(lambda: self.markers >= sent, 5.0), "the watcher did not see its own marker"

    def mark(self) -> int:
        self._barrier()
        return len(self.frames)

    def since(self, mark: int) -> list[can.Message]:
        self._barrier()
        return self.frames[mark:]

    def close(self) -> None:
        self.notifier.stop()
        self.bus.shutdown()
        self.marker_bus.shutdown()


@pytest.fixture
def bench(channel):
    """(bus file on this channel, drive set factory, watcher); everything closed afterwards."""
    made: list = []
    watch = Watch(channel)

    def drives(node_ids, positions=None) -> ReferenceDriveSet:
        s = ReferenceDriveSet({"interface": "virtual", "channel": channel}, node_ids, positions)
        made.append(s)
        return s.power_on()

    def master(path=EXAMPLE) -> CanopenMaster:
        bf = load_bus_file(path)
        m = CanopenMaster(replace(bf, can={"interface": "virtual", "channel": channel}), PERIOD_S)
        made.append(m)
        return m

    yield master, drives, watch
    for x in reversed(made):
        x.close()
    watch.close()


def run(m: CanopenMaster, n: int, commands=None) -> None:
    for _ in range(n):
        if commands is not None:
            m.set_commands(commands)
        m.cycle()
        assert m.wait_cycle(2.0), "TPDOs of a cycle missing"


def enable_all(m: CanopenMaster, commands) -> int:
    m.enable = [True] * len(m.nodes)
    for k in range(1, 50):
        run(m, 1, commands)
        if all(s is DriveState.OPERATION_ENABLED for s in m.states()):
            return k
    raise AssertionError(f"not enabled: {m.states()}")


# ---------------------------------------------------------------------------- boot and run
def test_default_mapping_of_the_reference_drive_differs_from_the_bus_file(bench):
    _, drives, watch = bench
    drives([1])
    mark = watch.mark()
    watch.bus.send(can.Message(arbitration_id=0, data=[0x01, 1], is_extended_id=False))  # NMT start, no configuration
    watch.bus.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
    tpdos = {0x181, 0x281, 0x381, 0x481}   # the drive answers the SYNC from its own thread
    assert wait_for(lambda: tpdos <= {f.arbitration_id for f in watch.frames[mark:]}, 5.0)
    dlc = {f.arbitration_id: f.dlc for f in watch.since(mark) if 0x181 <= f.arbitration_id <= 0x4FF}
    # the CiA 402 pre-defined set: statusword; + mode display; + position; + velocity
    assert dlc == {0x181: 2, 0x281: 3, 0x381: 6, 0x481: 6}


def test_boot_remaps_enables_and_runs_six_drives(bench):
    master, drives, watch = bench
    ds = drives(range(1, 7))
    m = master()
    mark = watch.mark()
    m.boot()
    boot = watch.since(mark)
    assert (boot[0].arbitration_id, bytes(boot[0].data)) == (0x000, bytes((0x82, 0)))  # reset communication
    assert {f.arbitration_id for f in boot if bytes(f.data) == b"\x00" and f.arbitration_id > 0x700} == set(range(0x701, 0x707))
    assert any(f.arbitration_id == 0 and bytes(f.data) == bytes((0x01, 0)) for f in boot)  # NMT start
    for nid in range(1, 7):  # written into the other vendor's dictionary
        d = ds[nid]
        assert [d.get(0x1600, k) for k in range(3)] == [2, 0x60400010, 0x60FF0020]
        assert [d.get(0x1A01, k) for k in range(3)] == [2, 0x606C0020, 0x603F0010]
        assert d.get(0x1402, 1) & 0x8000_0000 and d.get(0x1803, 1) & 0x8000_0000  # unused PDOs disabled
        assert d.get(0x6060) == 9 and d.get(0x1006) == 1000 and d.get(0x1017) == 50
        assert d.get(0x1016, 1) == (127 << 16) | 300 and d.get(0x6065) == 100000
        assert wait_for(lambda d=d: d.nmt == "OPERATIONAL", 2.0)  # the drive handles NMT in its own thread
    mark = watch.mark()
    k = enable_all(m, [0.0] * 6)
    assert k == 3  # SOD --0x06--> RTSO --0x0F--> SO --0x0F--> OE, one per SYNC (this drive does 3, then 4)
    cyc = watch.since(mark)
    ids = {f.arbitration_id: f.dlc for f in cyc if f.arbitration_id not in (0x80,) and f.arbitration_id < 0x700}
    assert ids == {**{0x200 + n: 6 for n in range(1, 7)}, **{0x180 + n: 6 for n in range(1, 7)},
                   **{0x280 + n: 6 for n in range(1, 7)}}
    cws = [int.from_bytes(f.data[:2], "little") for f in cyc if f.arbitration_id == 0x201]
    assert cws == [0x06, 0x0F, 0x0F]
    assert all(ds[n].state == "operation enabled" for n in range(1, 7))

    # CSV: the position grows at the commanded rate, exactly in increments
    w = [0.5, -0.25, 0.1, 0.0, 0.3, 0.3]
    start = list(m.value(0x6064))
    n = 40
    run(m, n, w)
    for i, nd in enumerate(m.nodes):
        v = nd.units.velocity_to_drive(w[i])
        assert m.value(0x606C)[i] == v
        assert m.value(0x6064)[i] - start[i] == (v * n * 1000) // 1_000_000
    assert m.nodes[4].units.polarity == -1 and m.value(0x6064)[4] < start[4]  # counts the other way
    assert m.positions_rad()[4] > m.nodes[4].units.position_from_drive(start[4])  # same joint direction as node 6

    # close: shutdown then disable voltage, NMT stop, no SYNC afterwards
    mark = watch.mark()
    m.close()
    out = watch.since(mark)
    cws = [int.from_bytes(f.data[:2], "little") for f in out if f.arbitration_id == 0x203]
    assert cws[0] == 0x06 and cws[-1] == 0x00
    stop = next(j for j, f in enumerate(out) if f.arbitration_id == 0 and bytes(f.data) == bytes((0x02, 0)))
    assert not any(f.arbitration_id == 0x80 for f in out[stop:])
    assert wait_for(lambda: all(ds[n].state == "switch on disabled" and ds[n].nmt == "STOPPED" for n in range(1, 7)), 2.0)


CSP_APPEND = ""


def test_close_stops_the_masters_heartbeat_before_the_bus_goes(bench):
    """The master's heartbeat (python-can's cyclic task, not joined by its stop) is stopped at
    close: a beat in flight is waited for, none follows, and one that raced the bus's close would
    end the task's thread instead of raising in it."""
    master, drives, watch = bench
    drives(range(1, 7))
    m = master()
    m.boot()
    inner = m._heartbeat_task._task  # python-can's thread task under canopen's
    beat = 0x700 + m.file.master.node_id
    assert wait_for(lambda: any(f.arbitration_id == beat for f in watch.frames), 2.0)
    m.close()
    assert inner.stopped and inner.on_error(can.CanOperationError("bus closed")) is False
    mark = watch.mark()
    inner.thread.join(3 * m.file.master.heartbeat_ms / 1000)
    assert not inner.thread.is_alive()
    assert not any(f.arbitration_id == beat for f in watch.since(mark))


def test_csp_follows_the_setpoint_and_a_jump_is_a_following_error(bench, tmp_path):
    master, drives, _ = bench
    path = variant(tmp_path, ('mode = "csv"', 'mode = "csp"'),
                   ('map = ["0x6040:00", "0x60FF:00"]', 'map = ["Controlword", "0x607A"]'),
                   ('value = 100000', 'value = 5000'))
    ds = drives(range(1, 7), {n: 1000 * n for n in range(1, 7)})
    m = master(path)
    m.boot()
    q0 = m.positions_rad()
    run(m, 1, q0)
    q0 = m.positions_rad()
    assert [ds[n].position_inc for n in range(1, 7)] == [1000 * n for n in range(1, 7)]
    enable_all(m, q0)
    for k in range(1, 30):
        q = [a + 1e-5 * k * (i + 1) for i, a in enumerate(q0)]
        run(m, 1, q)
        assert m.value(0x6064) == [nd.units.position_to_drive(x) for nd, x in zip(m.nodes, q)]
    # a setpoint further than the window (0x6065 = 5000 increments) away: EMCY 0x8611
    jump = list(q)
    jump[2] += 6000 / m.nodes[2].units.increments_per_rad
    run(m, 3, jump)
    assert m.states()[2] is DriveState.FAULT
    ev = [e for e in m.emcy if e.node_id == 3]
    assert ev and ev[-1].code == 0x8611 and ev[-1].text == "following error"
    assert "node 3: EMCY 0x8611 following error" in ev[-1].message
    assert m.value(0x603F)[2] == 0x8611
    # fault reset (rising edge of bit 7) and enable again, setpoint back at the position
    m.fault_reset[2] = True
    enable_all(m, q)
    assert m.emcy[-1].code == 0x0000 and m.emcy[-1].text == "error reset or no error"


def test_a_missing_node_is_named(bench, tmp_path):
    master, drives, _ = bench
    drives([1, 2, 3, 4, 5])
    m = master(variant(tmp_path, ("boot_timeout_s = 5.0", "boot_timeout_s = 2.0")))
    with pytest.raises(MasterError, match=r"no boot-up from node\(s\) 6 \('T'\) within 2 s"):
        m.boot()


def test_an_identity_mismatch_is_refused(bench, tmp_path):
    master, drives, watch = bench
    drives(range(1, 7))
    m = master(variant(tmp_path, ("product_code = 0x00402001", "product_code = 0x00402002")))
    mark = watch.mark()
    with pytest.raises(MasterError, match=r"node 1 \('S'\): product_code \(0x1018:02\) is 0x00402001, .* expects 0x00402002"):
        m.boot()
    assert not any(f.arbitration_id == 0 and bytes(f.data) == bytes((0x01, 0)) for f in watch.since(mark))  # never started


def test_absolute_position_through_0x6064(bench, tmp_path):
    master, drives, _ = bench
    path = variant(tmp_path, ('[[nodes]]\nid = 2\nname = "L"', '[[nodes]]\nid = 2\nname = "L"\nabsolute_source = "0x6064"'))
    drives(range(1, 7), {2: -123456})
    m = master(path)
    m.boot()
    assert m.read_absolute() == {2: -123456}


def test_emcy_from_a_drive_is_decoded(bench):
    master, drives, _ = bench
    ds = drives(range(1, 7))
    m = master()
    m.boot()
    seen = []
    m.on_emcy.append(seen.append)
    enable_all(m, [0.0] * 6)
    ds[4].fault(0x4310)
    run(m, 3, [0.0] * 6)
    assert m.states()[3] is DriveState.FAULT
    assert [(e.node_id, e.code, e.text, e.register) for e in seen] == [(4, 0x4310, "excess temperature drive", 0x09)]


# ---------------------------------------------------------------------------- bus file checks
BAD = [
    (("id = 3", "idd = 3"), r"key 'nodes\[2\]\.idd': unknown key \(did you mean 'id'\?\)"),
    (("id = 3", "id = 0"), r"key 'nodes\[2\]\.id': must be an integer in \[1, 127\], got 0$"),
    (("id = 3", "id = 128"), r"key 'nodes\[2\]\.id': must be an integer in \[1, 127\], got 128$"),
    (("id = 3", "id = 2"), r"key 'nodes\[2\]\.id': node ID 2 is already nodes\[1\]'s"),
    (("id = 3", 'id = "3"'), r"key 'nodes\[2\]\.id': must be an integer"),
    (("boot_timeout_s = 5.0", "boot_timeout_s = nan"), r"key 'defaults\.boot_timeout_s': must be a finite number in \(0, 600\] s, got nan"),
    (("boot_timeout_s = 5.0", "boot_timeout_s = 1e9"), r"key 'defaults\.boot_timeout_s': must be a finite number in \(0, 600\] s, got 1000000000\.0$"),
    (("heartbeat_producer_ms = 50", "heartbeat_producer_ms = inf"), r"key 'defaults\.heartbeat_producer_ms': must be a finite"),
    (("heartbeat_producer_ms = 50", "heartbeat_producer_ms = -50"), r"key 'defaults\.heartbeat_producer_ms': must be a finite number in \(0, 65535\] ms, got -50"),
    (("heartbeat_ms = 100", "heartbeat_ms = 0"), r"key 'master\.heartbeat_ms': must be an integer in \[1, 65535\] ms, got 0"),
    (("sdo_timeout_s = 1.0", "sdo_timeout_s = -inf"), r"key 'master\.sdo_timeout_s': must be a finite"),
    (('map = ["0x6041:00", "0x6064:00"]', 'map = ["0x6041:00", "0x6064:00", "0x606C:00"]'),
     r"key 'defaults\.tpdo\[0\]\.map': 80 bits mapped: a CAN PDO holds at most 64 bits"),
    (('cob_id = "$NODEID+0x200"', 'cob_id = "$NODEID+0x800"'), r"key 'defaults\.rpdo\[0\]\.cob_id': 0x801 is not an 11-bit"),
    (('cob_id = "$NODEID+0x200"', 'cob_id = "$NODEID+0x280"'), r"key 'nodes\[0\]\.tpdo\[1\]\.cob_id': 0x281 is already node 1's RPDO1"),
    (('map = ["0x6040:00", "0x60FF:00"]', 'map = ["0x6040:00", "0x60FF:1FF"]'), r"key 'defaults\.rpdo\[0\]\.map\[1\]': .*sub-index 0\.\.0xFF"),
    (('map = ["0x6040:00", "0x60FF:00"]', 'map = ["0x6040:00", "0x6064:00"]'), r"key 'defaults\.rpdo\[0\]\.map\[1\]': .*read-only"),
    (("transmission_type = 1", "transmission_type = 0"), r"key 'defaults\.rpdo\[0\]\.transmission_type': 0: 1\.\.240"),
    (('mode = "csv"', 'mode = "cst"'), r"key 'defaults\.mode': must be one of 'csp', 'csv'"),
    (("value = 100000", "value = 4294967296"), r"key 'defaults\.sdo\[0\]\.value': must be an integer in \[0, 4294967295\] .*32-bit unsigned.*4294967296"),
    (("gear_ratio = 81.0", "gear_ratio = nan"), r"key 'nodes\[3\]\.gear_ratio': .*finite"),
    (("polarity = -1", "polarity = 2"), r"key 'nodes\[4\]\.polarity': must be 1 or -1"),
    (("heartbeat_consumer_ms = 300", "heartbeat_consumer_ms = 100"), r"key 'defaults\.heartbeat_consumer_ms': 100 ms: must be longer"),
    ((EDS_LINE, 'eds = "missing.eds"'), r"key 'defaults\.eds': cannot read the EDS"),
    (("number = 2\n", "numbr = 2\n"), r"key 'defaults\.tpdo\[1\]\.numbr': unknown key \(did you mean 'number'\?\)"),
    (('map = ["Velocity actual value", "Error code"]', ""), r"key 'defaults\.tpdo\[1\]\.map': required$"),
    (('map = ["0x6040:00", "0x60FF:00"]', 'map = ["0x6040:00", 24831]'), r"key 'defaults\.rpdo\[0\]\.map': must be a list of strings"),
    (("heartbeat_producer_ms = 50", "heartbeat_producer_ms = 50.5"), r"key 'defaults\.heartbeat_producer_ms': must be a whole number of ms"),
    (("heartbeat_ms = 100", "heartbeat_ms = 100.5"), r"key 'master\.heartbeat_ms': must be an integer, got 100\.5$"),
    (("sync_cob_id = 0x080", 'sync_cob_id = "$NODEID+0x900"'), r"key 'master\.sync_cob_id': 0x900 is not an 11-bit"),
    (('velocity_unit = "inc/s"', 'velocity_unit = "rmp"'), r"key 'defaults\.velocity_unit': must be one of .*'rpm'.* \(did you mean 'rpm'\?\)$"),
    (("device_type = 0x00020192", "device_type = 0x00020193"), r"key 'defaults\.identity\.device_type': 0x00020193 is not a CiA 402"),
    (("vendor_id = 0x000004D2", "vendor_id = -1"), r"key 'defaults\.identity\.vendor_id': must be an integer in \[0, 4294967295\], got -1$"),
    (('object = "0x6065:00"', 'objekt = "0x6065:00"'), r"key 'defaults\.sdo\[0\]\.objekt': unknown key \(did you mean 'object'\?\)"),
    (("gear_ratio = 101.0", "gear_ratio = -101.0"), r"key 'defaults\.gear_ratio': -101\.0 < 0: set the direction with polarity = -1$"),
]


@pytest.mark.parametrize("edit,message", BAD, ids=[e[1].split("'")[1] + ":" + e[0][1][:18] for e in BAD])
def test_a_bad_bus_file_is_refused_with_file_and_key(tmp_path, edit, message):
    if edit[0] == EDS_LINE:  # keep the relative path
        text = EXAMPLE.read_text().replace(*edit)
        path = tmp_path / "bus.toml"
        path.write_text(text)
    else:
        path = variant(tmp_path, edit)
    with pytest.raises(BusFileError) as exc:
        load_bus_file(path)
    text = str(exc.value)
    assert "\n" not in text and text.startswith(f"{path}: key '")
    assert __import__("re").search(message, text), text


def test_every_shipped_bus_file_loads():
    files = sorted(EXAMPLE.parent.glob("*.bus.toml"))
    assert EXAMPLE in files
    for f in files:
        assert load_bus_file(f).nodes


def test_the_example_bus_file_loads():
    bf = load_bus_file(EXAMPLE)
    assert bf.node_ids == (1, 2, 3, 4, 5, 6)
    assert [n.name for n in bf.nodes] == ["S", "L", "U", "R", "B", "T"]
    n = bf.nodes[0]
    assert (n.rpdo[0].cob_id, n.tpdo[0].cob_id, n.tpdo[1].cob_id) == (0x201, 0x181, 0x281)
    assert n.rpdo[0].layout.format == "<Hi" and n.tpdo[1].layout.format == "<iH"
    assert bf.nodes[4].units.polarity == -1 and bf.nodes[5].units.gear_ratio == 50.0


# ---------------------------------------------------------------------------- EMCY texts
@pytest.mark.parametrize("code,text", [
    (0x0000, "error reset or no error"), (0x1000, "generic error"),
    (0x2310, "continuous over-current"), (0x3210, "DC link over-voltage"), (0x3220, "DC link under-voltage"),
    (0x4310, "excess temperature drive"), (0x5530 & 0xFF00, "data storage (hardware)"),
    (0x6100, "internal software"), (0x7305, "incremental sensor 1 fault"),
    (0x8110, "CAN overrun (objects lost)"), (0x8120, "CAN in error passive mode"),
    (0x8130, "life guard error or heartbeat error"), (0x8140, "recovered from bus off"),
    (0x8611, "following error"), (0x8612, "reference limit"), (0x8400, "velocity speed controller"),
    (0x9000, "external error"), (0xFF00, "device specific"),
    # most specific class when the exact code is not in the table
    (0x2399, "current, device output side (0x2399)"), (0x8615, "positioning controller (0x8615)"),
    (0x4315, "excess temperature drive (0x4315)"), (0x1234, "generic error (0x1234)"),
    (0xFF42, "device specific (0xFF42, see the drive's manual)"), (0x0123, "unknown error code 0x0123"),
])
def test_emcy_code_texts(code, text):
    assert describe(code) == text


def test_emcy_code_range_is_checked():
    for bad in (-1, 0x10000, 1.0, True):
        with pytest.raises(ValueError):
            describe(bad)


# ---------------------------------------------------------------------------- units, state machine
units_st = st.builds(Units, increments_per_rev=st.integers(1, 1 << 24), gear_ratio=st.floats(0.01, 1000.0),
                     polarity=st.sampled_from([1, -1]), velocity_unit=st.sampled_from(["inc/s", "rpm", "0.1rpm", "0.01rpm", "0.001rpm"]))


@given(units_st, st.integers(-(1 << 31), (1 << 31) - 1))
def test_drive_integers_survive_the_round_trip(u, n):
    assert u.position_to_drive(u.position_from_drive(n)) == n
    assert u.velocity_to_drive(u.velocity_from_drive(n)) == n


@given(units_st, st.floats(-50.0, 50.0))
def test_joint_values_come_back_within_half_a_drive_unit(u, q):
    assert abs(u.position_from_drive(u.position_to_drive(q)) - q) <= 0.5 / abs(u.increments_per_rad) * (1 + 1e-9)
    assert abs(u.velocity_from_drive(u.velocity_to_drive(q)) - q) <= 0.5 / abs(u.velocity_units_per_rad_s) * (1 + 1e-9)


def test_units_exact_cases():
    u = Units(increments_per_rev=1 << 20, gear_ratio=101.0, polarity=-1, velocity_unit="rpm")
    assert u.position_to_drive(2 * math.pi) == -(101 << 20)  # one joint turn: 101 motor turns
    assert u.velocity_to_drive(2 * math.pi) == -101 * 60  # one joint turn per second, motor rpm
    assert Units(1000, 1.0, 1, "0.1rpm").velocity_to_drive(2 * math.pi) == 600
    with pytest.raises(ValueError):
        Units(velocity_unit="rad/s")


@pytest.mark.parametrize("sw,state", [
    (0x0000, DriveState.NOT_READY_TO_SWITCH_ON), (0x0240, DriveState.SWITCH_ON_DISABLED),
    (0x0221, DriveState.READY_TO_SWITCH_ON), (0x0233, DriveState.SWITCHED_ON),
    (0x0637, DriveState.OPERATION_ENABLED), (0x0217, DriveState.QUICK_STOP_ACTIVE),
    (0x021F, DriveState.FAULT_REACTION_ACTIVE), (0x0218, DriveState.FAULT), (0x0008, DriveState.FAULT),
])
def test_statusword_states(sw, state):
    assert state_of(sw) is state


def test_enable_sequencer_table_and_timeout():
    s = EnableSequencer(timeout_ticks=3)
    assert [s.step(sw, True) for sw in (0x0240, 0x0221, 0x0233, 0x0237)] == [0x06, 0x0F, 0x0F, 0x0F]
    assert s.step(0x0237, False) == 0x06 and s.step(0x0221, False, switch_off=True) == 0x00
    assert [s.step(0x0218, True, fault_reset=True) for _ in range(3)] == [0x80, 0x00, 0x80]  # edges
    assert s.step(0x0218, True) == 0x00 and s.timed_out  # past 3 ticks without operation enabled
    s.step(0x0237, True)
    assert not s.timed_out and s.waiting_ticks == 0


def test_the_reference_drives_share_nothing_with_the_emulator():
    import ast

    for f in (Path(__file__).parent / "cia402_reference").glob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            assert not any(n.split(".")[0] in ("hil", "controller", "plant_fmu") for n in names), (f, names)
