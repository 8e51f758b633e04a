"""The virtual servo cabinet and the cabinet backend: protocol, CiA 402, RS232 on a real pty,
CANopen on python-can, bit-identity with the in-process FMU backend, and faults."""

import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controller.frames import DriveStatus
from controller.robot import default_robot
from controller.kinematics import fk
from controller.motion import CartesianLimits
from controller.task import State
from hil.bench import Bench, BenchError
from hil.bench_config import BenchConfig, load_bench
from hil.steps import Enable, MoveLinear, Wait
from hil.backends.cia402_client import drive_status
from hil.backends.rs232_client import SerialLinkError, read_absolute
from hil.emulator.rs232_responder import PtyResponder
from hil.transport.busload import CanFrameSpec, bus_load
from hil.wire import canopen_frames as P
from hil.wire import rs232
from hil.wire.cia402 import State as Ds
from hil.wire.cia402 import ErrorCode, state_from_statusword

ERROR_CODE_TORQUE = ErrorCode.CONTINUOUS_OVER_CURRENT


# ---------------------------------------------------------------------------- protocol
def test_rs232_frames_round_trip_and_checksum():
    for axis, mt, st in [(1, 0, 0), (6, -32768, 2**17 - 1), (3, 12345, 99999), (2, -1, 1)]:
        f = rs232.encode_response(axis, mt, st)
        assert len(f) == rs232.RESPONSE_LEN
        assert rs232.decode_response(f) == (axis, mt, st, 0)
        bad = bytearray(f)
        bad[5] ^= 0x01
        with pytest.raises(rs232.FrameError, match="checksum"):
            rs232.decode_response(bytes(bad))
    assert rs232.decode_request(rs232.encode_request(4)) == 4


def test_client_decodes_statusword_and_error_code_to_drive_status():
    for st in Ds:
        assert state_from_statusword(st.value) is st
    assert drive_status(state_from_statusword(0x0218), 0x8400) is DriveStatus.FAULT_OVERSPEED
    assert drive_status(state_from_statusword(0x0218), 0x2310) is DriveStatus.FAULT_TORQUE
    assert drive_status(state_from_statusword(0x0218), 0x8611) is DriveStatus.FAULT_FOLLOWING
    assert drive_status(state_from_statusword(0x021F), 0x8611) is DriveStatus.FAULT_FOLLOWING  # fault reaction active
    assert drive_status(state_from_statusword(0x0218), 0x1234) is DriveStatus.FAULT
    assert drive_status(state_from_statusword(0x0237), 0) is DriveStatus.ENABLED
    assert drive_status(state_from_statusword(0x0000), 0) is DriveStatus.NOT_READY
    for sw in (0x0250, 0x0231, 0x0233, 0x0217):
        assert drive_status(sw, 0) is DriveStatus.READY


# ---------------------------------------------------------------------------- RS232 on a pty
def test_serial_absolute_read_over_pty_with_garbage_and_corruption():
    table = {i: (i * 10 - 30, i * 1000 + 7) for i in range(1, 7)}
    resp = PtyResponder(lambda a: table.get(a), baud=115200, pace=True).start()
    try:
        # garbage first: the responder resynchronises and counts it
        fd = os.open(resp.path, os.O_RDWR | os.O_NOCTTY)
        os.write(fd, b"\x55\xaa garbage \x02\x41")
        os.close(fd)
        time.sleep(0.1)
        resp.corrupt_next = 2
        out, retries = read_absolute(resp.port, [1, 2, 3, 4, 5, 6], retries=3, timeout_s=2.0)  # corrupt replies come at once
        assert [(a.multi_turn, a.single_turn) for a in out] == list(table.values())
        assert retries == 2
        assert resp.malformed > 0
        resp.corrupt_next = 10
        with pytest.raises(SerialLinkError, match="axis 1"):
            read_absolute(resp.port, [1], retries=2, timeout_s=0.2)
    finally:
        resp.close()


# ---------------------------------------------------------------------------- the cabinet over CAN
def _short_move(b):
    start = fk(b.robot, b.robot.home)
    goal = start.copy()
    goal[:3, 3] += (0.0, 0.08, -0.03)
    return [Enable(), MoveLinear(goal, "S", CartesianLimits(v_max=0.3, a_max=3.0, j_max=100.0)), Wait(0.2)]


def check_bit_identical_to_fmu_backend(cfg):
    """A short line move on the bench ``cfg`` and on the FMU backend: every signal the bench
    records equal, bit for bit (lockstep); returns both recorders (FMU first)."""
    recs = []
    for c in (BenchConfig(), cfg):
        with Bench(c) as b:
            b.power_on()
            res = b.run(_short_move(b))
            assert res.ok, res.message
            recs.append(b.recorder)
    a, c = recs
    assert a.ticks == c.ticks
    assert {"joint1.q_rad", "joint1.da_code", "joint6.counts", "tool.accel_z_m_s2",
            "drive3.status"} <= set(c.signals)
    for n in c.signals:
        assert np.array_equal(a.column(n), c.column(n)), n
    return a, c


def test_lockstep_bit_identical_to_fmu_backend(cabinet_config):
    check_bit_identical_to_fmu_backend(cabinet_config())


def test_drive_fault_over_can_stops_safely(cabinet_config):
    with Bench(cabinet_config()) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.05)]).ok
        b.backend.inject(3, "drive_fault", 0x8400)
        res = b.run([Wait(0.5)])
        assert not res.ok and "axis 3" in res.message and "FAULT_OVERSPEED" in res.message
        assert b.controller.state is State.FAULT
        enable = np.column_stack([b.recorder.column(f"joint{i}.enable") for i in range(1, 7)])
        assert not enable[-1].any()  # every drive disabled at the end
        assert (3, 0x8400) in b.backend.emcy


def test_lost_tpdos_detected_within_timeout(cabinet_config):
    with Bench(cabinet_config(tpdo_timeout_cycles=4, lockstep_timeout_s=0.5)) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.05)]).ok
        t_fault = b.tick
        b.backend.inject(2, "drop_tpdo", 50)
        res = b.run([Wait(1.0)])
        assert not res.ok and "link" in res.message
        assert "TPDOs of node(s) [2]" in b.backend.link_message
        assert b.controller.fault_tick - t_fault <= 4 + 2


def test_corrupted_serial_at_power_on_is_retried(cabinet_config):
    with Bench(cabinet_config()) as b:
        b.backend.cabinet.serial.corrupt_next = 3
        q = b.power_on()
        assert b.backend.serial_retries_used == 3
    with Bench(BenchConfig()) as ref:  # the same plant in-process: the same absolute reading
        np.testing.assert_array_equal(q, ref.power_on())


def test_malformed_frames_are_survived(cabinet_config):
    import can

    cfg = cabinet_config()
    with Bench(cfg) as b:
        b.power_on()
        bus = can.Bus(**cfg.backend_options["can"])
        try:
            bus.send(can.Message(arbitration_id=P.RPDO1_BASE + 1, data=b"\x01", is_extended_id=False))
            bus.send(can.Message(arbitration_id=0x7FF, data=b"\xff" * 8, is_extended_id=False))
            deadline = time.monotonic() + 5.0
            while b.backend.cabinet.malformed < 1 and time.monotonic() < deadline:
                time.sleep(0.01)
        finally:
            bus.shutdown()
        # the short RPDO is counted (and ignored); a frame on an ID nobody serves is not malformed
        assert b.backend.cabinet.malformed == 1
        assert b.run([Enable(), Wait(0.05)]).ok
        assert b.backend.cabinet.malformed == 1


def test_trace_file_holds_both_directions(tmp_path, cabinet_config):
    import can

    trace = tmp_path / "bench.asc"
    with Bench(cabinet_config(trace=str(trace))) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.02)]).ok
    ids = {m.arbitration_id for m in can.ASCReader(str(trace))}
    assert P.SYNC in ids and P.RPDO1_BASE + 1 in ids and P.TPDO1_BASE + 6 in ids


def test_realtime_run_refused_when_bus_would_overload(cabinet_config):
    cfg = replace(cabinet_config(), realtime=True)
    b = Bench(cfg)
    with pytest.raises(BenchError, match="refusing a real-time run"):
        b.open()


# ---------------------------------------------------------------------------- two processes, hub
@pytest.mark.slow
def test_cabinet_process_over_hub_bit_identical(hub, hub_config):
    a, _ = check_bit_identical_to_fmu_backend(hub_config())
    assert hub.stats().frames_forwarded > 13 * a.ticks


@pytest.mark.slow
def test_killed_cabinet_process_detected_then_restarted_one_brought_up(hub_config):
    cfg = hub_config(tpdo_timeout_cycles=5, lockstep_timeout_s=0.1)
    with Bench(cfg) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.05)]).ok
        t_kill = b.tick
        b.inject("cabinet_kill")
        res = b.run([Wait(2.0)])
        assert not res.ok and "link" in res.message
        assert b.controller.fault_tick - t_kill <= 6
        assert not np.column_stack([b.recorder.column(f"joint{i}.enable") for i in range(1, 7)])[-1].any()
    with Bench(cfg) as b:  # a new cabinet process on the same hub comes up normally
        b.power_on()
        assert b.run([Enable(), Wait(0.05)]).ok


def test_cli_demo_fails_cleanly_when_no_cabinet_answers(tmp_path, capsys, hub):
    from hil.cli import main

    # the shipped bus file with a boot timeout of 0.5 s (the EDS path made absolute): the same
    # refusal, without waiting the shipped 10 s for drives that are not there
    shipped = Path(__file__).resolve().parents[1] / "hil" / "benches" / "cabinet_analog.bus.toml"
    text = shipped.read_text(encoding="utf-8")
    assert text.count("boot_timeout_s = 10.0") == 1 and text.count('eds = "../wire/drive.eds"') == 1
    bus = tmp_path / "analog.bus.toml"
    bus.write_text(text.replace("boot_timeout_s = 10.0", "boot_timeout_s = 0.5").replace(
        'eds = "../wire/drive.eds"', f'eds = "{(shipped.parent.parent / "wire" / "drive.eds").as_posix()}"'), encoding="utf-8")
    bench = tmp_path / "b.toml"
    bench.write_text(f"[backend]\nname = 'cabinet'\ncabinet = 'external'\nserial_port = '/dev/null'\n"
                     f"bringup_timeout_s = 0.5\nbus = '{bus.as_posix()}'\n"
                     f"can = {{ interface = 'socketcand', host = '127.0.0.1', port = {hub.port}, channel = 'vcan0' }}\n")
    rc = main(["demo", "--bench", str(bench), "--out", str(tmp_path / "o"), "--no-progress"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "no boot-up from node(s) 1 ('S'), 2 ('L'), 3 ('U'), 4 ('R'), 5 ('B'), 6 ('T')" in err
    assert "Traceback" not in err


def test_bus_cycle_a_multiple_of_the_control_period(cabinet_config):
    cfg = cabinet_config(bus_cycle_ticks=2)
    with Bench(cfg) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.2)]).ok
        assert b.backend.cycles == (b.tick + 1) // 2
        # cabinet_analog.bus.toml per SYNC: SYNC (DLC 0), per node RPDO1 (controlword + DA code,
        # DLC 4) and TPDO1 (statusword + counter + error code, DLC 8), the accelerometer's three (DLC 8)
        frames = [CanFrameSpec(0)] + [CanFrameSpec(4), CanFrameSpec(8)] * 6 + [CanFrameSpec(8)] * 3
        assert b.backend.bus_load.frames == tuple(frames)
        assert b.backend.bus_load.load == pytest.approx(bus_load(frames, 2e-3, 1e6).load)


def test_cabinet_cli_flags_override_single_can_keys():
    from hil.emulator.virtual_cabinet import cabinet_from_bench

    hub_bench = Path(__file__).resolve().parent.parent / "hil" / "benches" / "cabinet_hub.toml"
    cab = cabinet_from_bench(str(hub_bench), {"can": {"port": 29998}})
    assert cab.config.can["interface"] == "socketcand" and cab.config.can["port"] == 29998
    assert cab.config.can["channel"] == load_bench(hub_bench).backend_options["can"]["channel"]
    cab = cabinet_from_bench(None, {"can": {"interface": "socketcand", "host": "127.0.0.1", "port": 1,
                                            "channel": "vcan0"}})
    assert cab.config.can["interface"] == "socketcand"


def _shipped_bus_file_with_ids(path: Path, shipped: str, first_id: int) -> None:
    """A copy of a shipped bus file at ``path`` whose six nodes are ``first_id`` .. ``first_id + 5``."""
    src = Path(__file__).resolve().parents[1] / "hil" / "benches" / shipped
    text = src.read_text().replace('eds = "../wire/drive.eds"', f'eds = "{src.parent.parent / "wire" / "drive.eds"}"')
    for n in range(1, 7):
        text = text.replace(f"id = {n}\n", f"id = {first_id - 1 + n}\n")
    path.write_text(text)


def test_cabinet_reads_its_own_keys_of_a_bench_file(tmp_path):
    from hil.emulator.virtual_cabinet import cabinet_from_bench
    from hil.emulator.cabinet_config import CabinetConfigError

    _shipped_bus_file_with_ids(tmp_path / "ids.bus.toml", "cabinet_analog.bus.toml", 11)
    bench = tmp_path / "b.toml"
    bench.write_text("period_s = 0.002\n[backend]\nname = 'cabinet'\ncabinet = 'process'\nbus_cycle_ticks = 3\n"
                     "tpdo_timeout_cycles = 9\nserial_port = '/dev/ttyUSB7'\nbus = 'ids.bus.toml'\n"
                     "counter_offset = 5\ncan = { interface = 'socketcan', channel = 'vcan9' }\n")
    cab = cabinet_from_bench(str(bench), {"serial_link": str(tmp_path / "tty")})
    c = cab.config
    # the bus file's node IDs (relative to the bench file), its cycle overridden by bus_cycle_ticks
    assert c.bus_cycle_s == pytest.approx(0.006) and c.node_ids == (11, 12, 13, 14, 15, 16)
    assert c.counter_offset == 5 and c.plant_options().counter_offset == 5
    assert c.serial_link == str(tmp_path / "tty")  # the --serial-link flag; the client's serial_port is not the cabinet's
    assert dict(c.can) == {"interface": "socketcan", "channel": "vcan9"}
    bench.write_text("[backend]\nname = 'cabinet'\nbus_cycle_tick = 2\n")
    with pytest.raises(CabinetConfigError, match=r"key 'backend.bus_cycle_tick': unknown key \(did you mean 'bus_cycle_ticks'\?\)"):
        cabinet_from_bench(str(bench))
    bench.write_text("[backend]\nname = 'cabinet'\nbus = 'missing.bus.toml'\n")
    with pytest.raises(CabinetConfigError, match="key 'backend.bus'"):
        cabinet_from_bench(str(bench))
    bench.write_text("[backend]\nname = 'cabinet'\nbaud = 'fast'\n")
    with pytest.raises(CabinetConfigError, match="key 'backend.baud': must be an integer"):
        cabinet_from_bench(str(bench))
    bench.write_text("period_s = 1e-6\n[backend]\nname = 'cabinet'\n")  # the bench's own period range
    with pytest.raises(CabinetConfigError, match=r"period_s.*\[2e-05, 0.1\] s"):
        cabinet_from_bench(str(bench))


def test_cabinet_table_errors_are_one_line_naming_file_and_key():
    from hil.emulator.cabinet_config import CabinetConfig, CabinetConfigError

    assert CabinetConfig.from_table({"node_ids": [11, 12, 13, 14, 15, 16], "baud": 9600}, "c.json").node_ids == \
        (11, 12, 13, 14, 15, 16)
    cases = [({"bauds": 9600}, r"^c.json: key 'cabinet.bauds': unknown key \(did you mean 'baud'\?\) \(known: .*\)$"),
             ({"baud": 9600.0}, r"^c.json: key 'cabinet.baud': must be an integer, got 9600.0$"),
             ({"baud": 0}, r"^c.json: key 'cabinet.baud': must be >= 1, got 0$"),
             ({"quick_stop_cycles": 0}, r"^c.json: key 'cabinet.quick_stop_cycles': must be >= 1, got 0$"),
             ({"node_ids": [1, 2, 3, 4, 5, 5]}, r"^c.json: key 'cabinet.node_ids': the cabinet hosts exactly six drives"),
             ({"accel_node_id": 3}, r"^c.json: key 'cabinet.accel_node_id': must be a node ID in 1..127 that no drive has$"),
             ({"can": {"channel": "x"}}, r"^c.json: key 'cabinet.can': must be a table with at least 'interface'")]
    for table, message in cases:
        with pytest.raises(CabinetConfigError, match=message):
            CabinetConfig.from_table(table, "c.json")


def test_cabinet_without_its_bus_is_one_clear_error(capsys):
    from hil.emulator.virtual_cabinet import main as cabinet_main

    rc = cabinet_main(["--interface", "socketcan", "--channel", "nope0"])
    err = capsys.readouterr().err
    assert rc == 2 and "cannot open the CAN bus" in err and "Traceback" not in err


def test_bus_load_between_70_and_100_pct_warns_with_what_would_fit(cabinet_config):
    # 16 frames (1840 bits worst case) every 3 ms at 800 kbit/s: 2.3 ms busy, 76.7 %
    with Bench(cabinet_config(bitrate=800_000, bus_cycle_ticks=3)) as b:
        msg = b.backend.bus_load_message
    assert "77 %" in msg and "fits, above 70 %" in msg and "longer bus cycle" in msg and "CAN FD" in msg


# ---------------------------------------------------------------------------- child lifetime
def _guarded_children(parent_pid: int) -> list[tuple[int, list[str]]]:
    """(pid, argv) of the guarded cabinet processes whose parent is ``parent_pid``."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            argv = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == parent_pid and b"hil.emulator.child_guard" in argv:
            out.append((int(d.name), [a.decode() for a in argv if a]))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize("sig", ["SIGKILL", "SIGTERM"])
def test_killed_bench_leaves_no_cabinet_process_or_temp_dir(tmp_path, sig):
    import signal
    import subprocess
    import sys

    bench = tmp_path / "bench.toml"
    shipped = Path(__file__).resolve().parents[1] / "hil" / "benches" / "cabinet_hub.toml"
    text = shipped.read_text().replace("port = 29536", "port = 0")  # the shipped bench: CSV, bus file
    bench.write_text(text.replace('bus = "cabinet.bus.toml"', f'bus = "{shipped.parent / "cabinet.bus.toml"}"'))
    scen = tmp_path / "long.scenario.toml"
    scen.write_text('[scenario]\nname = "long"\n\n[[steps]]\ndo = "enable"\n\n[[steps]]\ndo = "wait"\nseconds = 600\n')
    run = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", str(scen), "--bench", str(bench),
                            "--out", str(tmp_path / "out")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        child = None
        while time.monotonic() < deadline and run.poll() is None:
            kids = _guarded_children(run.pid)
            if kids and Path(kids[0][1][kids[0][1].index("--remove") + 1], "ready").exists():
                child = kids[0]
                break
            time.sleep(0.1)
        assert child is not None, f"no cabinet process came up (run exited: {run.poll()})"
        pid, argv = child
        tmp = Path(argv[argv.index("--remove") + 1])
        time.sleep(0.5)  # the bench is running its wait
        run.send_signal(getattr(signal, sig))
        run.wait(10)
        t0 = time.monotonic()
        while (_alive(pid) or tmp.exists()) and time.monotonic() - t0 < 5.0:
            time.sleep(0.05)
        gone_after = time.monotonic() - t0
        assert not _alive(pid), f"the cabinet process {pid} outlived the bench ({sig})"
        assert not tmp.exists(), f"the cabinet's temp dir {tmp} was left behind ({sig})"
        print(f"{sig}: cabinet gone after {gone_after:.2f} s")
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()


# ---------------------------------------------------------------------------- hardening
def test_rs232_write_to_a_peer_that_stopped_reading_times_out():
    import tty

    master_fd, slave_fd = os.openpty()
    try:
        tty.setraw(slave_fd)
        os.set_blocking(slave_fd, False)
        while True:  # the peer (master side) reads nothing: fill the line until it blocks
            try:
                os.write(slave_fd, b"\0" * 1024)
            except BlockingIOError:
                break
        t0 = time.monotonic()
        with pytest.raises(SerialLinkError, match="RS232 write of the request for axis 1 .* did not complete"):
            read_absolute(os.ttyname(slave_fd), [1], timeout_s=0.3)
        assert time.monotonic() - t0 < 30  # it returned (no timing claim beyond "not forever")
    finally:
        os.close(slave_fd)
        os.close(master_fd)


def test_second_sync_producer_loses_the_link(cabinet_config):
    import can

    cfg = cabinet_config()
    with Bench(cfg) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.02)]).ok
        with can.Bus(**cfg.backend_options["can"]) as other:
            other.send(can.Message(arbitration_id=P.SYNC, data=b"", is_extended_id=False))
            res = b.run([Wait(0.2)])
        assert not res.ok and "second SYNC producer on 0x080" in res.message, res.message
        assert not b.controller.actuators.enable.any()


def test_29_bit_frames_with_the_tpdo_numbers_are_not_feedback(cabinet_config):
    import can

    cfg = cabinet_config()
    with Bench(cfg) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.02)]).ok
        with can.Bus(**cfg.backend_options["can"]) as other:
            tpdo1 = b.backend.file.nodes[2].tpdo[0]  # statusword, counter 0x6063, error code
            bogus = tpdo1.layout.pack(0x0218, 123456, ERROR_CODE_TORQUE)  # FAULT, far-away counter
            for _ in range(10):
                other.send(can.Message(arbitration_id=P.TPDO1_BASE + 3, data=bogus, is_extended_id=True))
                res = b.run([Wait(0.002)])
                assert res.ok, res.message
        assert (b.backend.client.master.inputs[(0x6041, 0)][2] & 0x6F) == 0x27  # still operation enabled
        assert b.run([Wait(0.02)]).ok


@pytest.mark.parametrize("opts, fragment", [
    ({"accel_node": 128}, "accel_node"),
    ({"bus_cycle_ticks": 0}, "bus_cycle_ticks"),
    ({"node_ids": [1, 2, 3, 4, 5, 6]}, "node_ids"),  # the bus file's, not an option
    ({"lockstep_timeout_s": float("nan")}, "lockstep_timeout_s"),
    ({"heartbeat_timeout_s": float("inf")}, "heartbeat_timeout_s"),
    ({"heartbeat_timeout_s": -1.0}, "heartbeat_timeout_s"),
    ({"tpdo_timeout_cycles": 0}, "tpdo_timeout_cycles"),
    ({"mode": "velocity"}, "mode"),
])
def test_bad_link_options_are_refused_in_one_line(cabinet_config, opts, fragment):
    from hil.bench_config import BenchFileError

    with pytest.raises(BenchFileError, match=fragment):
        Bench(cabinet_config(**opts))


# ---------------------------------------------------------------------------- on the CiA 402 master
BUS_CSV = str(Path(__file__).resolve().parents[1] / "hil" / "benches" / "cabinet.bus.toml")
BUS_CSP = str(Path(__file__).resolve().parents[1] / "hil" / "benches" / "cabinet_csp.bus.toml")


def _motion_start(rec) -> int:
    q_set = np.column_stack([rec.column(f"joint{i}.q_set_rad") for i in range(1, 7)])
    return int(np.argmax(np.abs(np.diff(q_set, axis=0)).max(axis=1) > 0))


def test_csv_on_the_master_matches_the_fmu_backend_within_one_encoder_count(cabinet_config):
    """The same move on the FMU backend (DA code, integer, to the plant) and on the cabinet in
    CSV (0x60FF = the joint speed in motor increments/s, rounded to 1 inc/s). The speed commands
    differ each tick by the DA code's rounding (<= 1/2 code) and 0x60FF's (<= 1/2 inc/s, i.e.
    2π/10 000/2 rad/s at the motor): their integral over the move stays below one count of the
    10 000-count motor encoder, the controller's resolution, so the measured joint angles agree
    to one count (2π / (10 000 · reducer ratio) at the joint). Compared from the start of the
    motion (the same tick: the emulated drive takes the master's 0x0F from READY TO SWITCH ON
    through transitions 3 + 4 at once)."""
    recs = {}
    for name, cfg in (("fmu", BenchConfig()), ("csv", cabinet_config(bus=BUS_CSV))):
        with Bench(cfg) as b:
            b.power_on()
            res = b.run(_short_move(b))
            assert res.ok, res.message
            recs[name] = b.recorder
    a, c = recs["fmu"], recs["csv"]
    sa, sc = _motion_start(a), _motion_start(c)
    assert sc == sa
    n = min(a.ticks - sa, c.ticks - sc)
    robot = default_robot()
    count_rad = 2 * np.pi / (robot.incremental_counts_per_rev * np.asarray(robot.reducer_ratio))
    q_a = np.column_stack([a.column(f"joint{i}.q_rad")[sa:sa + n] for i in range(1, 7)])
    q_c = np.column_stack([c.column(f"joint{i}.q_rad")[sc:sc + n] for i in range(1, 7)])
    assert (np.abs(q_a - q_c) <= count_rad * (1 + 1e-9)).all(), np.abs(q_a - q_c).max(axis=0) / count_rad
    assert np.abs(q_a - q_c).max() > 0  # two different command paths: not the same numbers
    for k in ("joint1.q_set_rad", "joint6.q_set_rad"):  # the same plan, sampled at the same motion times
        assert np.array_equal(a.column(k)[sa:sa + n], c.column(k)[sc:sc + n])
    assert np.abs(c.column("joint2.da_code")).max() > 0  # the DA code is still computed and recorded


@pytest.mark.slow
@pytest.mark.parametrize("bus", [BUS_CSV, BUS_CSP], ids=["csv", "csp"])
def test_cabinet_process_over_hub_on_the_master(hub_config, bus):
    with Bench(hub_config(channel=f"m{time.monotonic_ns()}", bus=bus)) as b:
        b.power_on()
        q0 = b.controller.q.copy()
        goal = q0 + np.radians([10, 5, -5, 20, 10, -15])
        from hil.steps import MoveJoint

        res = b.run([Enable(), MoveJoint(q_goal=goal), Wait(0.2)])
        assert res.ok, res.message
        robot = default_robot()
        count_rad = 2 * np.pi / (robot.incremental_counts_per_rev * np.asarray(robot.reducer_ratio))
        assert (np.abs(b.controller.q - goal) <= 20 * count_rad).all(), np.degrees(b.controller.q - goal)
        assert b.backend.missed_cycles == 0


DEMO_METRIC_REL = 5e-3
"""CSV against the FMU backend: each amplitude metric of the demo within 0.5 %. The joint angles
agree to one motor encoder count (test above); a count at the motor is 2π/10 000/ratio rad at
the joint, tens of µm at the tool, against tool accelerations of m/s²: measured, the metrics
differ by <= 0.2 % (demo, hub, CSV: peak-to-peak of the S-curve +0.18 %), 0.5 % leaves room."""


def check_demo_on_the_master(fmu: dict, rep: dict, mode: str) -> None:
    """CSV: the paper's numbers as on the FMU backend, to the DA / 0x60FF quantisation: each
    metric within DEMO_METRIC_REL, each reduction 100·(1 − S/T) within what that allows,
    100·(S/T)·2·DEMO_METRIC_REL percentage points (S and T off by DEMO_METRIC_REL in opposite
    directions; ~0.6 points at S/T ≈ 0.6, measured <= 0.1); CSP (the drive closes its own position
    loop): the S-curve still reduces the vibration."""
    assert rep["config"]["backend"] == "cabinet"
    if mode == "csv":  # the amplitude metrics (skewness and kurtosis amplify a count's difference)
        for key in ("abs_mean", "peak_to_peak", "rms", "sqrt_amplitude", "band_10_30_max"):
            for curve in ("t_curve", "s_curve"):
                assert rep[curve][key] == pytest.approx(fmu[curve][key], rel=DEMO_METRIC_REL), (curve, key)
            ratio = fmu["s_curve"][key] / fmu["t_curve"][key]
            tol_pts = 100.0 * ratio * 2 * DEMO_METRIC_REL / (1 - DEMO_METRIC_REL)
            assert rep["reduction_pct"][key] == pytest.approx(fmu["reduction_pct"][key], abs=tol_pts), key
    else:
        for key in ("abs_mean", "rms", "band_10_30_max"):
            assert rep["reduction_pct"][key] > 10.0, key


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["csv", "csp"])
def test_demo_over_hub_on_the_master(tmp_path, hub, mode, fmu_demo, demo_report):
    fmu = fmu_demo
    bus = BUS_CSV if mode == "csv" else BUS_CSP
    rep = demo_report(tmp_path, mode, f"""period_s = 0.001
[backend]
name = "cabinet"
cabinet = "process"
bus = "{bus}"
can = {{ interface = "socketcand", host = "127.0.0.1", port = {hub.port}, channel = "demo-{mode}-{time.monotonic_ns()}" }}
""")
    check_demo_on_the_master(fmu, rep, mode)


def test_a_window_of_a_recording_with_its_can_traffic_is_that_window(cabinet_config):
    """The CAN log holds more records than the every-tick groups: a window still reads those
    rows only (the demo's analysis windows on a cabinet bench)."""
    from hil.recording.convert import read_can_frames

    with Bench(cabinet_config(bus=BUS_CSV)) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.1)]).ok
        w = b.recorder.window(20, 49)
        full = b.recorder.recording()
        frames = read_can_frames(b.recorder.path)
    assert frames is not None and frames["ID"].size > full.data.shape[0]
    assert w.data.shape == (30, full.data.shape[1])
    for name in ("joint1.q_set_rad", "joint1.q_rad", "tool.accel_z_m_s2"):
        assert np.array_equal(w.column(name), full.column(name)[20:50]), name


def test_cabinet_from_a_bench_file_serves_what_that_benchs_client_expects(tmp_path):
    """``robot-hil cabinet --bench FILE`` for a second shell: the cabinet takes the bench's bus
    file (here CSP on node IDs 21..26, not the defaults) and the bench's client, pointed at it as
    an external cabinet, boots and runs those drives in that mode."""
    from hil.emulator.virtual_cabinet import cabinet_from_bench

    _shipped_bus_file_with_ids(tmp_path / "ids.bus.toml", "cabinet_csp.bus.toml", 21)
    tty = tmp_path / "tty"
    bench = tmp_path / "bench.toml"
    bench.write_text(f"[backend]\nname = 'cabinet'\ncabinet = 'external'\nserial_port = '{tty}'\n"
                     f"bus = 'ids.bus.toml'\ncan = {{ interface = 'virtual', channel = 'serve-{time.monotonic_ns()}' }}\n")
    cab = cabinet_from_bench(str(bench), {"serial_link": str(tty), "pace_serial": False}).start()
    try:
        assert cab.config.node_ids == (21, 22, 23, 24, 25, 26)
        with Bench(load_bench(bench)) as b:
            b.power_on()
            assert b.run([Enable(), Wait(0.05)]).ok
            assert b.backend.nodes == (21, 22, 23, 24, 25, 26)
        assert [d.mode_display for d in cab.drives] == [8] * 6  # CSP, as the bench's bus file says
        assert cab.syncs > 40
    finally:
        cab.stop()


# ---------------------------------------------------------------------------- the real-time CAN benches
BENCHES = Path(__file__).resolve().parents[1] / "hil" / "benches"
# SYNC (DLC 0: 55 bits) + 6 RPDOs of 6 bytes (115 bits) + 6 TPDOs and 3 accelerometer frames of
# 8 bytes (135 bits), worst-case stuffing (hil/transport/busload.py): bits of one bus cycle
RT_CYCLE_BITS = 55 + 6 * 115 + 9 * 135


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cabinet_hub_rt.toml", "cabinet_vcan0_rt.toml"])
def test_the_real_time_benches_run_in_virtual_time(hub, name):
    """The shipped real-time benches, in virtual time (the vcan0 one joined to the test's hub):
    the bus file's SYNC every 3 ticks is what the master sends, what the cabinet's plant steps
    per SYNC and what the bus-load check counts (65 % of 1 Mbit/s, under the 70 % warning)."""
    cfg = load_bench(BENCHES / name)
    assert cfg.realtime  # the bench is meant for real time
    can_cfg = {"interface": "socketcand", "host": "127.0.0.1", "port": hub.port,
               "channel": f"rt-{time.monotonic_ns()}", "tcp_tune": True}
    cfg = replace(cfg, realtime=False, backend_options={**cfg.backend_options, "can": can_cfg})
    with Bench(cfg) as b:
        b.power_on()
        res = b.run(_short_move(b))
        assert res.ok, res.message
        m = b.backend.client.master
        assert m.file.master.sync_period_ticks == 3
        assert m.syncs == (b.tick + 2) // 3 and b.backend.missed_cycles == 0
        bl = b.backend.bus_load
        assert bl.cycle_s == pytest.approx(3e-3) and bl.bits_per_cycle == RT_CYCLE_BITS
        assert bl.fits and not bl.warn
        assert "every 3 ms" in b.backend.bus_load_message and "sync_period_ticks = 3" in b.backend.bus_load_message
        goal = _short_move(b)[1].goal_pose
        assert np.abs(fk(b.robot, b.controller.q)[:3, 3] - goal[:3, 3]).max() < 1e-3


def test_bus_load_counts_the_bus_files_sync_period(cabinet_config, tmp_path):
    """The bus-load check of a bus file: SYNC every sync_period_ticks control periods (here
    2 ms: 98 %, fits, warns), not every tick (196 %: refused in real time)."""
    for ticks, load, fits in ((1, RT_CYCLE_BITS / 1000, False), (2, RT_CYCLE_BITS / 2000, True)):
        bus = tmp_path / f"bus{ticks}.toml"
        bus.write_text(Path(BUS_CSV).read_text().replace("sync_period_ticks = 1", f"sync_period_ticks = {ticks}")
                       .replace('eds = "../wire/drive.eds"', f'eds = "{(BENCHES.parent / "wire" / "drive.eds").as_posix()}"'))
        b = Bench(replace(cabinet_config(bus=str(bus)), realtime=True))
        if not fits:
            with pytest.raises(BenchError, match="refusing a real-time run: bus load: 16 frames every 1 ms"):
                b.open()
            continue
        with b:
            assert b.backend.bus_load.load == pytest.approx(load)
            assert b.backend.bus_load.cycle_s == pytest.approx(ticks * 1e-3)
            assert "16 frames every 2 ms" in b.backend.bus_load_message


def test_in_real_time_the_cabinet_steps_its_plant_on_the_wall_clock(cabinet_config):
    """Real time: the cabinet's plant runs on its own clock in steps of the control period
    (several per SYNC: the bus file's SYNC every 3 ms), not once per SYNC as in lockstep."""
    cfg = replace(cabinet_config(bus=str(BENCHES / "cabinet_rt.bus.toml"), tpdo_timeout_cycles=1000,
                                 lockstep_timeout_s=1.0), realtime=True)
    with Bench(cfg) as b:
        b.power_on()
        cab = b.backend.cabinet
        assert cab.config.plant_step_s == pytest.approx(1e-3) and cab.config.bus_cycle_s == pytest.approx(3e-3)
        assert cab.clock is not None and cab.clock.steps == 0
        b.run([Enable(), Wait(0.3)])
        syncs = cab.syncs - cab.ignored_syncs
        assert syncs > 0
        cab.clock.stop()
        assert cab.clock.steps + cab.clock.lost_steps > syncs  # about 3 per SYNC
        assert cab.cycles == cab.clock.steps  # every plant step was the clock's


def test_a_cabinet_started_from_a_bench_file_takes_its_bus_files_sync_period():
    """`robot-hil cabinet --bench FILE`: with a bus file, the plant advances the bus file's SYNC
    period per SYNC (cabinet_rt.bus.toml: 3 control periods), without one bus_cycle_ticks'."""
    from hil.emulator.cabinet_config import read_bench_file

    assert read_bench_file(BENCHES / "cabinet_hub_rt.toml")[1]["bus_cycle_s"] == pytest.approx(3e-3)
    assert read_bench_file(BENCHES / "cabinet_hub.toml")[1]["bus_cycle_s"] == pytest.approx(1e-3)
