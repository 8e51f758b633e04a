"""The emulated cabinet's drives as CiA 301 / CiA 402 servo drives, driven by an independent
master: canopen's BaseNode402 / RemoteNode on a python-can ``virtual`` bus."""

from __future__ import annotations

import itertools
import math
import time
import warnings

import can
import canopen
import pytest

from controller.robot import default_robot
from hil.emulator.virtual_cabinet import Cabinet
from hil.emulator.cabinet_config import CabinetConfig
from hil.emulator.cia402_drive import wrap32
from hil.transport.bus_thread import connect
from hil.wire import canopen_frames as P
from waiting import wait_for

_channels = itertools.count()


@pytest.fixture
def bench(request):
    """(cabinet, master network, can.Bus kwargs): a cia402 cabinet and a master on a bus of their
    own: python-can ``virtual`` (default) or, with the parameter ``"hub"``, the socketcand hub."""
    hub = None
    if getattr(request, "param", "virtual") == "hub":
        from hil.transport.canhub import CanHub, bus_config, quiet_socketcand_logger

        quiet_socketcand_logger()
        hub = CanHub(port=0).start()
        cfg = bus_config(hub)
    else:
        cfg = {"interface": "virtual", "channel": f"cia402-{next(_channels)}-{time.monotonic_ns()}"}
    cab = Cabinet(default_robot(), CabinetConfig(can=cfg, pace_serial=False)).start()
    net = canopen.Network(can.Bus(**cfg))
    connect(net)
    try:
        yield cab, net, cfg
    finally:
        net.sync.stop()
        net.disconnect()
        cab.stop()
        if hub is not None:
            hub.stop()


def frames_on(cfg):
    """A plain python-can listener on the bench's bus."""
    return can.Bus(**cfg)


def test_eds_imports_without_warning_and_names_the_device():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        od = canopen.import_od(str(P.EDS_PATH), node_id=5)
        accel = canopen.import_od(str(P.ACCEL_EDS_PATH), node_id=7)
    assert caught == []
    assert od[0x1000].default == 0x00020192 and od[0x1018][4].default == 5
    assert od[0x6502].default & (1 << 7 | 1 << 8) == 1 << 7 | 1 << 8
    for n, (base_r, base_t) in enumerate(zip(P.RPDO_BASES, P.TPDO_BASES)):
        assert od[0x1400 + n][1].default == base_r + 5 and od[0x1800 + n][1].default == base_t + 5
        assert od[0x1400 + n][2].default == 1 and od[0x1800 + n][2].default == 1
        assert [od[0x1600 + n][k + 1].default for k in range(od[0x1600 + n][0].default)] == \
            [P.mapping_entry(*e) for e in P.DEFAULT_RPDO_MAPS[n]]
        assert [od[0x1A00 + n][k + 1].default for k in range(od[0x1A00 + n][0].default)] == \
            [P.mapping_entry(*e) for e in P.DEFAULT_TPDO_MAPS[n]]
    assert accel[0x1000].default & 0xFFFF == 404


def _configure(node):
    """In PRE-OPERATIONAL, by SDO (canopen's PDO save: the CiA 301 procedure): RPDO1 = controlword
    + target velocity, RPDO2 = target position, RPDO3/4 off; TPDO1 = statusword + position,
    TPDO2 = statusword + velocity, TPDO3 = mode display, TPDO4 off."""
    node.pdo.read()
    node.rpdo[1].clear()
    node.rpdo[1].add_variable(0x6040)
    node.rpdo[1].add_variable(0x60FF)
    node.rpdo[2].clear()
    node.rpdo[2].add_variable(0x607A)
    for n in (3, 4):
        node.rpdo[n].enabled = False
    node.tpdo[1].clear()
    node.tpdo[1].add_variable(0x6041)
    node.tpdo[1].add_variable(0x6064)
    node.tpdo[2].clear()
    node.tpdo[2].add_variable(0x6041)
    node.tpdo[2].add_variable(0x606C)
    node.tpdo[3].clear()
    node.tpdo[3].add_variable(0x6061)
    node.tpdo[4].enabled = False
    for n in (1, 2):
        node.rpdo[n].enabled = True
        node.rpdo[n].trans_type = 1
    for n in (1, 2, 3):
        node.tpdo[n].enabled = True
        node.tpdo[n].trans_type = 1
    node.pdo.save()


def _motor_inc(cab, i):
    y = cab.plant.outputs()
    return wrap32(math.floor(y[i] * cab.robot.incremental_counts_per_rev / (2 * math.pi)))


def _operational_402(cab, net, node_ids):
    """BaseNode402 masters of these drives, configured (:func:`_configure`) and OPERATIONAL, the
    RPDOs sent and SYNC produced every 4 ms."""
    nodes = []
    net.nmt.state = "PRE-OPERATIONAL"
    assert wait_for(lambda: all(n.state == "PRE-OPERATIONAL" for n in cab.nodes))
    for nid in node_ids:
        node = canopen.BaseNode402(nid, str(P.EDS_PATH))
        net.add_node(node)
        _configure(node)
        node.setup_402_state_machine(read_pdos=False)
        for n in (1, 2, 3):
            node.tpdo[n].subscribe()
        nodes.append(node)
    net.nmt.state = "OPERATIONAL"
    assert wait_for(lambda: all(n.state == "OPERATIONAL" for n in cab.nodes))
    for node in nodes:
        node.rpdo[1].start(0.004)
        node.rpdo[2].start(0.004)
    net.sync.start(0.004)
    return nodes


def test_base_node_402_takes_every_drive_through_every_state(bench):
    cab, net, _ = bench
    seen: dict[int, list[int]] = {nid: [] for nid in range(1, 7)}
    for nid in seen:
        net.subscribe(0x080 + nid, lambda cid, data, ts: seen[cid - 0x80].append(int.from_bytes(data[:2], "little")))
    for node in _operational_402(cab, net, range(1, 7)):
        _walk_every_state(node, seen[node.id], cab.drives[node.id - 1])


def _walk_every_state(node, emcy: list[int], drive) -> None:
    assert wait_for(lambda: node.state == "SWITCH ON DISABLED")
    node.op_mode = "CYCLIC SYNCHRONOUS VELOCITY"
    assert node.op_mode == "CYCLIC SYNCHRONOUS VELOCITY"
    for state in ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED", "SWITCHED ON",
                  "READY TO SWITCH ON", "OPERATION ENABLED"):
        node.state = state
        assert node.state == state, (node.id, state)
    node.sdo[0x605A].raw = 6  # quick stop option: ramp down, stay in QUICK STOP ACTIVE
    node.controlword = 0x000B  # quick stop (bit 2 low)
    assert wait_for(lambda: node.state == "QUICK STOP ACTIVE")
    node.controlword = 0x000F  # enable operation again (transition 16, options 5..8)
    assert wait_for(lambda: node.state == "OPERATION ENABLED")
    node.controlword = 0x000B
    assert wait_for(lambda: node.state == "QUICK STOP ACTIVE")
    node.state = "SWITCH ON DISABLED"  # disable voltage (transition 12)
    assert node.state == "SWITCH ON DISABLED"
    node.sdo[0x605A].raw = 2  # ramp down, then SWITCH ON DISABLED
    node.state = "OPERATION ENABLED"
    node.controlword = 0x000B
    assert wait_for(lambda: node.state == "SWITCH ON DISABLED")
    # a fault (injected by the test object), the fault reaction, FAULT, fault reset
    node.sdo[P.OD_FAULT_INJECTION][4].raw = 0x5530
    assert wait_for(lambda: node.state == "FAULT")
    assert node.sdo[0x603F].raw == 0x5530 and node.sdo[0x1001].raw & 1
    node.controlword = 0x0080
    assert wait_for(lambda: drive.controlword == 0x0080)
    assert node.state == "FAULT"  # the cause is still there
    node.sdo[P.OD_FAULT_INJECTION][4].raw = 0
    node.controlword = 0x0000
    assert wait_for(lambda: drive.controlword == 0x0000)
    node.controlword = 0x0080  # rising edge of bit 7
    assert wait_for(lambda: node.state == "SWITCH ON DISABLED")
    assert node.sdo[0x1001].raw == 0 and node.sdo[0x1003][1].raw == 0x5530 and node.sdo[0x603F].raw == 0
    assert wait_for(lambda: emcy == [0x5530, 0x0000]), emcy


def test_base_node_402_moves_the_axis_in_csv_and_csp(bench):
    cab, net, _ = bench
    (node,) = _operational_402(cab, net, [1])
    assert wait_for(lambda: node.state == "SWITCH ON DISABLED")
    node.op_mode = "CYCLIC SYNCHRONOUS VELOCITY"
    assert node.op_mode == "CYCLIC SYNCHRONOUS VELOCITY" and node.sdo[0x6060].raw == 9
    node.state = "OPERATION ENABLED"
    # CSV: 20 000 increments/s at the motor for a while; the position follows it
    p0 = node.sdo[0x6064].raw
    node.rpdo_pointers[0x60FF].raw = 20_000
    assert wait_for(lambda: node.sdo[0x6064].raw - p0 > 2_000)
    assert abs(node.sdo[0x606C].raw - 20_000) < 2_000
    node.rpdo_pointers[0x60FF].raw = 0
    assert wait_for(lambda: abs(node.sdo[0x606C].raw) < 50)
    # the position actual value is the plant's motor angle in increments, exactly
    with cab._lock:
        assert cab.drives[0].position == _motor_inc(cab, 0)
    # CSP: a target 3 000 increments ahead is reached by the drive's own position loop
    here = node.sdo[0x6064].raw
    node.rpdo_pointers[0x607A].raw = here
    node.op_mode = "CYCLIC SYNCHRONOUS POSITION"
    assert node.op_mode == "CYCLIC SYNCHRONOUS POSITION" and node.sdo[0x6061].raw == 8
    node.rpdo_pointers[0x607A].raw = here + 3_000
    assert wait_for(lambda: abs(node.sdo[0x6064].raw - (here + 3_000)) < 30, 10.0)
    with cab._lock:
        assert cab.drives[0].position == _motor_inc(cab, 0)
    # a setpoint beyond the following error window (0x6065) faults the drive
    node.sdo[0x6065].raw = 1_000
    node.rpdo_pointers[0x607A].raw = here + 10_000
    assert wait_for(lambda: node.state == "FAULT")
    assert node.sdo[0x603F].raw == 0x8611


def test_tpdo_remap_changes_the_frames(bench):
    cab, net, channel = bench
    node = canopen.RemoteNode(2, str(P.EDS_PATH))
    net.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = 2.0   # canopen's 0.3 s is short for a loaded machine
    listen = frames_on(channel)
    try:
        net.nmt.state = "OPERATIONAL"
        assert wait_for(lambda: all(n.state == "OPERATIONAL" for n in cab.nodes))
        net.sync.transmit()
        got = {}
        deadline = time.monotonic() + 2
        while len(got) < 4 and time.monotonic() < deadline:
            m = listen.recv(0.5)
            if m is not None and m.arbitration_id in (0x182, 0x282, 0x382, 0x482):
                got[m.arbitration_id] = len(m.data)
        assert got == {0x182: 2, 0x282: 3, 0x382: 6, 0x482: 6}  # the CiA 402 default set
        # a mapping change is refused while the TPDO is valid
        with pytest.raises(canopen.SdoAbortedError) as err:
            node.sdo[0x1A00][1].raw = P.mapping_entry(0x6064, 0, 32)
        assert err.value.code == 0x08000022
        net.nmt.state = "PRE-OPERATIONAL"
        assert wait_for(lambda: cab.nodes[1].state == "PRE-OPERATIONAL")
        node.sdo[0x1800][1].raw = 0x182 | 0x8000_0000
        node.sdo[0x1A00][0].raw = 0
        with pytest.raises(canopen.SdoAbortedError) as err:
            node.sdo[0x1A00][1].raw = P.mapping_entry(0x6041, 0, 16) ^ 0x10 ^ 0x20  # 32 bits of a 16-bit object
        assert err.value.code == 0x06040041
        node.sdo[0x1A00][1].raw = P.mapping_entry(0x6064, 0, 32)
        node.sdo[0x1A00][2].raw = P.mapping_entry(0x6041, 0, 16)
        node.sdo[0x1A00][0].raw = 2
        node.sdo[0x1800][1].raw = 0x182
        net.nmt.state = "OPERATIONAL"
        assert wait_for(lambda: cab.nodes[1].state == "OPERATIONAL")
        while listen.recv(0.05) is not None:
            pass
        net.sync.transmit()
        deadline = time.monotonic() + 2
        while time.monotonic() < deadline:
            m = listen.recv(0.5)
            if m is not None and m.arbitration_id == 0x182:
                break
        assert len(m.data) == 6
        pos, sw = int.from_bytes(m.data[:4], "little", signed=True), int.from_bytes(m.data[4:], "little")
        assert pos == node.sdo[0x6064].raw and sw == node.sdo[0x6041].raw
        # a 29-bit frame with an RPDO's number is not that RPDO
        before = cab.malformed
        listen.send(can.Message(arbitration_id=0x202, data=b"\x01", is_extended_id=True))
        listen.send(can.Message(arbitration_id=0x202, is_remote_frame=True, is_extended_id=False))
        assert wait_for(lambda: cab._listener.ignored >= 2)
        assert cab.malformed == before
    finally:
        listen.shutdown()


@pytest.mark.parametrize("bench", ["virtual", "hub"], indirect=True)
def test_nmt_resets_boot_up_and_sdo_refused_in_stopped(bench):
    cab, net, channel = bench
    node = canopen.RemoteNode(3, str(P.EDS_PATH))
    net.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = 2.0   # canopen's 0.3 s is short for a loaded machine
    listen = frames_on(channel)
    try:
        node.sdo[0x6060].raw = 9
        for cmd in ("RESET", "RESET COMMUNICATION"):
            node.nmt.state = cmd
            deadline = time.monotonic() + 2
            boot = None
            while time.monotonic() < deadline and boot is None:
                m = listen.recv(0.5)
                if m is not None and m.arbitration_id == 0x703 and bytes(m.data) == b"\x00":
                    boot = m
            assert boot is not None
            assert wait_for(lambda: cab.nodes[2].state == "PRE-OPERATIONAL")
            # reset node resets the application (mode back to 0); reset communication keeps it
            assert node.sdo[0x6060].raw == (0 if cmd == "RESET" else 9)
            node.sdo[0x6060].raw = 9
        node.nmt.state = "STOPPED"
        assert wait_for(lambda: cab.nodes[2].state == "STOPPED")
        node.sdo.RESPONSE_TIMEOUT = 0.3   # no answer is expected here
        with pytest.raises(canopen.SdoCommunicationError):
            node.sdo.upload(0x1000, 0)
        node.sdo.RESPONSE_TIMEOUT = 2.0
        node.nmt.state = "PRE-OPERATIONAL"
        assert wait_for(lambda: cab.nodes[2].state == "PRE-OPERATIONAL")
        assert node.sdo[0x1000].raw == 0x00020192
        with pytest.raises(canopen.SdoAbortedError):
            node.sdo[0x6060].raw = 3  # profile velocity: not supported
    finally:
        listen.shutdown()


@pytest.mark.parametrize("bench", ["virtual", "hub"], indirect=True)
def test_lost_master_heartbeat_faults_the_drive(bench):
    cab, net, _ = bench
    node = canopen.RemoteNode(4, str(P.EDS_PATH))
    net.add_node(node)
    seen = []
    net.subscribe(0x084, lambda cid, data, ts: seen.append(int.from_bytes(data[:2], "little")))
    net.nmt.state = "OPERATIONAL"
    net.sync.start(0.005)
    assert wait_for(lambda: cab.drives[3].statusword & 0x4F == 0x40)
    node.sdo[0x1016][1].raw = 127 << 16 | 100
    hb = net.send_periodic(0x77F, [0x05], 0.02)
    time.sleep(0.3)
    assert cab.drives[3].statusword & 0x4F == 0x40  # heartbeats on time: no fault
    hb.stop()
    assert wait_for(lambda: 0x8130 in seen)
    assert wait_for(lambda: node.sdo[0x6041].raw & 0x4F == 0x08)
    assert node.sdo[0x1001].raw & 0x01 and node.sdo[0x1003][0].raw == 1 and node.sdo[0x1003][1].raw == 0x8130
    node.sdo[0x6040].raw = 0x0080  # fault reset by SDO
    assert wait_for(lambda: 0x0000 in seen)
    assert node.sdo[0x6041].raw & 0x4F == 0x40 and node.sdo[0x1001].raw == 0
    node.sdo[0x1003][0].raw = 0
    assert node.sdo[0x1003][0].raw == 0


def test_a_second_sync_producer_is_seen():
    channel = f"cia402-sync-{time.monotonic_ns()}"
    cab = Cabinet(default_robot(), CabinetConfig(can={"interface": "virtual", "channel": channel},
                                                 pace_serial=False, bus_cycle_s=0.1)).start()
    net = canopen.Network(can.Bus(interface="virtual", channel=channel))
    connect(net)
    try:
        seen = []
        net.subscribe(0x081, lambda cid, data, ts: seen.append(int.from_bytes(data[:2], "little")))
        net.nmt.state = "OPERATIONAL"
        assert wait_for(lambda: all(n.state == "OPERATIONAL" for n in cab.nodes))
        for n in (1, 2, 3):  # the master's SYNCs with a counter (CiA 301, DLC 1)
            net.send_message(0x080, bytes((n,)))
            assert wait_for(lambda n=n: cab.cycles == n)
        net.send_message(0x080, bytes((9,)))  # another producer's counter
        assert wait_for(lambda: cab.syncs == 4 and cab.sync_conflicts == 1)  # counted in that order
        assert cab.cycles == 3  # that SYNC does not step the plant
        assert wait_for(lambda: 0x8100 in seen)
        net.send_message(0x080, bytes((10,)))
        assert wait_for(lambda: cab.cycles == 4)
        # two SYNCs within a quarter bus cycle, no RPDO between: suspected, logged, both served
        time.sleep(0.1)
        before = cab.sync_suspects
        net.send_message(0x080, bytes((11,)))
        net.send_message(0x080, bytes((12,)))
        assert wait_for(lambda: cab.cycles == 6)
        assert cab.sync_suspects == before + 1 and cab.sync_conflicts == 1
    finally:
        net.disconnect()
        cab.stop()


def test_the_bus_file_master_boots_enables_and_moves_the_emulated_drives(tmp_path):
    """hil.canopen_master (the shipped bus file, pointed at this drive's EDS and identity) against
    the cabinet: boot with remapping, enable in CSV, move; the master's joint positions are the
    plant's motor angles in increments over the reducer."""
    from dataclasses import replace
    from pathlib import Path

    from hil.canopen_master.busfile import load_bus_file
    from hil.canopen_master.master import CanopenMaster
    from hil.canopen_master.cia402 import DriveState

    robot = default_robot()
    example = Path(__file__).resolve().parents[1] / "hil" / "benches" / "drives_cia402.bus.toml"
    text = example.read_text()
    text = text.replace('eds = "../../tests/cia402_reference/cia402_servo.eds"', f'eds = "{P.EDS_PATH.as_posix()}"')
    text = text.replace("vendor_id = 0x000004D2, product_code = 0x00402001", "vendor_id = 0x00000000, product_code = 0x00000402")
    text = text.replace("increments_per_rev = 1048576", f"increments_per_rev = {robot.incremental_counts_per_rev}")
    ratios = [float(r) for r in robot.reducer_ratio]
    text = text.replace("gear_ratio = 101.0             #", f"gear_ratio = {ratios[0]}  #")
    for name, r in zip(("R", "B", "T"), ratios[3:]):
        text = text.replace(f'name = "{name}"\ngear_ratio = ', f'name = "{name}"\ngear_ratio = {r}  # ')
    text = text.replace("polarity = -1", "polarity = 1")
    path = tmp_path / "bus.toml"
    path.write_text(text)
    channel = f"cia402-master-{time.monotonic_ns()}"
    cab = Cabinet(robot, CabinetConfig(can={"interface": "virtual", "channel": channel},
                                       pace_serial=False)).start()
    m = CanopenMaster(replace(load_bus_file(path), can={"interface": "virtual", "channel": channel}), 1e-3)
    try:
        m.boot()
        m.enable = [True] * 6
        for _ in range(400):
            m.set_commands([0.0] * 6)
            m.cycle()
            assert m.wait_cycle(2.0), "TPDOs of a cycle missing"
            if all(s is DriveState.OPERATION_ENABLED for s in m.states()):
                break
        assert all(s is DriveState.OPERATION_ENABLED for s in m.states()), m.states()
        q0 = m.positions_rad()
        for _ in range(100):
            m.set_commands([0.2] * 6)  # rad/s at the joints
            m.cycle()
            assert m.wait_cycle(2.0)
        q1 = m.positions_rad()
        for i in range(6):
            assert 0.1 * 0.2 * 0.3 < q1[i] - q0[i] < 0.1 * 0.2 * 1.5, (i, q1[i] - q0[i])
            assert m.value(0x6064)[i] == wrap32(cab.drives[i].position) == _motor_inc(cab, i)
    finally:
        m.close()
        cab.stop()


def test_event_driven_tpdo_is_sent_when_its_data_changes(bench):
    cab, net, cfg = bench
    node = canopen.RemoteNode(5, str(P.EDS_PATH))
    net.add_node(node)
    node.sdo.RESPONSE_TIMEOUT = 2.0   # canopen's 0.3 s is short for a loaded machine
    listen = frames_on(cfg)
    try:
        node.sdo[0x1800][2].raw = 255  # TPDO1 (statusword): event-driven
        net.nmt.state = "OPERATIONAL"
        assert wait_for(lambda: all(n.state == "OPERATIONAL" for n in cab.nodes))
        for _ in range(5):
            net.sync.transmit()
            assert wait_for(lambda: cab.nodes[4].syncs >= 1)
        node.sdo[0x6040].raw = 0x0006  # shutdown: the statusword changes once
        for _ in range(5):
            net.sync.transmit()
        assert wait_for(lambda: cab.syncs >= 10)
        assert node.sdo[0x1000].raw  # answered after the 10th SYNC's TPDOs (one receive thread)
        frames, sync_frames = [], 0
        while (m := listen.recv(0.05)) is not None:
            if m.arbitration_id == 0x185:
                frames.append(int.from_bytes(m.data, "little"))
            elif m.arbitration_id == 0x285:
                sync_frames += 1
        # once at NMT start, once per change (NOT READY → SWITCH ON DISABLED → READY TO SWITCH ON);
        # TPDO2 (type 1) on each of the ten SYNCs
        assert frames == [0x0000, 0x0250, 0x0231] and sync_frames == 10
    finally:
        listen.shutdown()


# ---------------------------------------------------------------------------- between SYNCs
def _enabled_drive(mode: int):
    from hil.emulator.cia402_drive import DriveEmulator
    from hil.wire.cia402 import State

    d = DriveEmulator(1)
    d.set_mode(mode)
    d.state = State.OPERATION_ENABLED
    return d


def test_csp_interpolates_between_syncs_and_one_step_per_sync_is_the_sync_law():
    """Stepped on its own clock (4 steps of 1 ms per 4 ms SYNC) a CSP drive tracks the setpoint
    interpolated linearly from the previous 0x607A to the new one, with the segment's feed-forward,
    then holds it; stepped once per SYNC the setpoint is 0x607A itself (the lockstep law)."""
    from hil.emulator.cia402_drive import MODE_CSP

    d = _enabled_drive(MODE_CSP)
    d.sync_period_s, d.position, d.position_gain = 4e-3, 1000, 50.0
    d.target_position = 1000
    d.latch()
    d.target_position = 1400  # the next SYNC: +400 increments over 4 ms = 100 000 inc/s
    d.latch()
    for k in range(1, 7):
        d.step(1e-3)
        setpoint = 1000 + 400 * min(k, 4) / 4
        ff = 100_000.0 if k <= 4 else 0.0
        assert d.command_inc_s == pytest.approx(ff + 50.0 * (setpoint - 1000)), k
    once = _enabled_drive(MODE_CSP)
    once.sync_period_s, once.position, once.target_position = 4e-3, 1000, 1000
    once.latch()
    once.target_position = 1400
    once.latch()
    once.step(4e-3)
    assert once.command_inc_s == pytest.approx(400 / 4e-3 + once.position_gain * 400)


def test_csv_holds_the_last_target_velocity_between_syncs():
    from hil.emulator.cia402_drive import MODE_CSV

    d = _enabled_drive(MODE_CSV)
    d.target_velocity = 12_345
    d.latch()
    for _ in range(5):
        d.step(1e-3)
        assert d.command_inc_s == 12_345.0


def test_wall_clock_makes_the_due_steps_catches_up_and_counts_what_it_drops():
    from hil.emulator.plant_clock import WallClock

    made = []
    clock = WallClock(lambda: made.append(1) or True, 1e-3, max_catch_up=5, clock=lambda: 0.0)
    nxt = clock.advance(10.0)  # the first step at once
    assert (clock.steps, clock.lost_steps) == (1, 0) and nxt == pytest.approx(10.001)
    clock.advance(10.0035)  # deadlines 10.001, 10.002, 10.003 passed
    assert (clock.steps, clock.lost_steps) == (4, 0)
    clock.advance(10.0135)  # 10 due: 5 made (catch-up limit), 5 dropped and counted
    assert (clock.steps, clock.lost_steps) == (9, 5) and len(made) == 9
    assert clock.advance(10.0139) == pytest.approx(10.014)  # nothing due: the next deadline
    stopper = WallClock(lambda: False, 1e-3, clock=lambda: 0.0)
    stopper.running = True
    stopper.advance(1.0)
    assert not stopper.running  # a step that fails (the plant) stops the clock
