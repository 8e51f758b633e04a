"""The bench on a real SocketCAN ``vcan0`` (CI runs these inside a VM with vcan0, see ``.ci/run``):
the cabinet demo over ``socketcan`` in two processes gives the in-process numbers, a killed
cabinet is caught and the drives stopped, and a python-can listener sees the documented traffic."""

import json
import os
import socket
import time
from dataclasses import replace
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parent.parent / "hil" / "benches" / "cabinet_vcan0.toml"


def _vcan0_available() -> bool:
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as s:
            s.bind(("vcan0",))
        return True
    except OSError:
        return False


_NEEDS = ("needs a SocketCAN interface vcan0 (Linux: modprobe vcan; ip link add dev vcan0 type vcan; "
          "ip link set up vcan0) — CI runs these inside a VM with vcan0 (see .ci/run)")
# CI sets ROBOT_HIL_REQUIRE_VCAN=1 inside the VM: there a missing vcan0 must fail, not skip
_REQUIRED = os.environ.get("ROBOT_HIL_REQUIRE_VCAN") == "1"
_AVAILABLE = _vcan0_available()

pytestmark = [pytest.mark.vcan, pytest.mark.skipif(not _AVAILABLE and not _REQUIRED, reason=_NEEDS)]


@pytest.fixture(autouse=True)
def _vcan0_required():
    if not _AVAILABLE:
        pytest.fail(f"ROBOT_HIL_REQUIRE_VCAN=1 but no vcan0 here: {_NEEDS}")


BUS_LINE = 'bus = "cabinet.bus.toml"'


ANALOG = str(BENCH.parent / "cabinet_analog.bus.toml")


#: how long a lockstep cycle may wait for its TPDOs here (s): CI's emulated VM runs one cycle in
#: 0.2-0.5 s (the shipped 0.5 s reads as a lost link there); a killed cabinet is still detected
#: within ``tpdo_timeout_cycles`` cycles, i.e. the same number of ticks
LOCKSTEP_S = 5.0


def _vm_paced(text: str) -> str:
    """A bench file's text with the lockstep wait of :data:`LOCKSTEP_S`."""
    assert "\n[backend]\n" in text
    return text.replace("\n[backend]\n", f"\n[backend]\nlockstep_timeout_s = {LOCKSTEP_S}\n", 1)


def test_lockstep_over_vcan0_analog_bus_file_bit_identical_to_in_process_backend():
    """The analog velocity bus file (the DA code on the wire) in lockstep over a real SocketCAN
    bus: every recorded signal of a short line move equal, bit for bit, to the FMU backend's."""
    from test_cabinet import check_bit_identical_to_fmu_backend

    from hil.bench_config import load_bench

    cfg = load_bench(BENCH)
    check_bit_identical_to_fmu_backend(
        replace(cfg, backend_options={**cfg.backend_options, "bus": ANALOG, "lockstep_timeout_s": LOCKSTEP_S}))


def test_killed_cabinet_is_detected_and_drives_stopped():
    """The analog velocity bus file (CSV/CSP: below)."""
    from hil.bench import Bench
    from hil.bench_config import load_bench
    from hil.steps import Enable, Wait

    cfg = load_bench(BENCH)
    cfg = replace(cfg, backend_options={**cfg.backend_options, "bus": ANALOG, "tpdo_timeout_cycles": 5,
                                        "lockstep_timeout_s": LOCKSTEP_S})
    with Bench(cfg) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.1)]).ok
        t_kill = b.tick
        b.inject("cabinet_kill")
        res = b.run([Wait(2.0)])
        assert not res.ok and "link" in res.message
        assert b.controller.fault_tick - t_kill <= 6
        assert b.recorder.column("joint1.enable")[-1] == 0


def test_listener_on_vcan0_sees_nmt_sync_and_pdos():
    import can

    from hil.bench import Bench
    from hil.bench_config import load_bench
    from hil.steps import Enable, Wait

    seen: set[int] = set()
    listener = can.Bus(interface="socketcan", channel="vcan0")
    # read while the bench runs: the CiA 402 boot's SDO traffic alone would fill a socket queue
    # that is only read afterwards, and the later SYNC and PDO frames would be dropped
    notifier = can.Notifier(listener, [lambda msg: seen.add(msg.arbitration_id)], timeout=0.05)
    try:
        with Bench(load_bench(BENCH)) as b:
            b.power_on()
            assert b.run([Enable(), Wait(0.05)]).ok
        time.sleep(0.5)
    finally:
        notifier.stop()
        listener.shutdown()
    assert 0x000 in seen, "NMT (the master's start command at bring-up)"
    assert any(0x701 <= i <= 0x706 for i in seen), "boot-up / heartbeats"
    assert 0x080 in seen, "SYNC"
    assert {0x201, 0x206} <= seen, "RPDOs of nodes 1 and 6"
    assert {0x181, 0x186} <= seen, "TPDOs of nodes 1 and 6"


@pytest.mark.parametrize("mode", ["csv", "csp"])
def test_demo_over_vcan0_on_the_canopen_master(tmp_path, mode, fmu_demo, demo_report):
    """The cabinet booted by the CiA 402 master from the shipped bus file, on vcan0: CSV gives the
    FMU backend's numbers to the DA / 0x60FF quantisation, CSP still shows the S-curve's gain."""
    from test_cabinet import BUS_CSP, BUS_CSV, check_demo_on_the_master

    fmu = fmu_demo
    assert BUS_LINE in BENCH.read_text()  # the shipped bench: CSV through the bus file
    text = _vm_paced(BENCH.read_text().replace(BUS_LINE, f'bus = "{BUS_CSV if mode == "csv" else BUS_CSP}"', 1))
    check_demo_on_the_master(fmu, demo_report(tmp_path, mode, text), mode)


@pytest.mark.parametrize("mode", ["csv", "csp"])
def test_killed_cabinet_on_the_canopen_master_is_detected(mode):
    from test_cabinet import BUS_CSP, BUS_CSV

    from hil.bench import Bench
    from hil.bench_config import load_bench
    from hil.steps import Enable, Wait

    cfg = load_bench(BENCH)
    cfg = replace(cfg, backend_options={**cfg.backend_options, "tpdo_timeout_cycles": 5, "lockstep_timeout_s": LOCKSTEP_S,
                                        "bus": BUS_CSV if mode == "csv" else BUS_CSP})
    with Bench(cfg) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.1)]).ok
        t_kill = b.tick
        b.inject("cabinet_kill")
        res = b.run([Wait(2.0)])
        assert not res.ok and "link" in res.message
        assert b.controller.fault_tick - t_kill <= 6
        assert b.recorder.column("joint1.enable")[-1] == 0


def test_the_real_time_vcan0_bench_runs_in_virtual_time_on_vcan0():
    """The shipped real-time bench on SocketCAN itself, in virtual time (what CI's emulated VM
    can run; in real time: the test below, wherever vcan0 is real): the master sends a SYNC
    every 3 ticks, the cabinet process answers each one, a short line move ends on its goal."""
    import numpy as np

    from controller.kinematics import fk
    from hil.bench import Bench
    from hil.bench_config import load_bench
    from test_cabinet import _short_move

    cfg = load_bench(BENCH.with_name("cabinet_vcan0_rt.toml"))
    assert cfg.realtime and cfg.backend_options["can"]["interface"] == "socketcan"
    cfg = replace(cfg, realtime=False, backend_options={**cfg.backend_options, "lockstep_timeout_s": LOCKSTEP_S})
    with Bench(cfg) as b:
        b.power_on()
        steps = _short_move(b)
        res = b.run(steps)
        assert res.ok, res.message
        m = b.backend.client.master
        assert m.file.master.sync_period_ticks == 3
        assert m.syncs == (b.tick + 2) // 3 and b.backend.missed_cycles == 0
        assert np.abs(fk(b.robot, b.controller.q)[:3, 3] - steps[1].goal_pose[:3, 3]).max() < 1e-3


def test_real_time_bench_on_vcan0_runs_the_demo_to_the_end(tmp_path):
    """The shipped real-time CAN bench (cabinet_vcan0_rt.toml: the cabinet in its own process,
    CiA 402, 1 kHz, a SYNC every 3 ms, the cabinet's plant on the wall clock): the demo runs to
    the end in real time without losing the link (how many slots a VM skips is reported, not
    asserted)."""
    from hil.cli import main

    rt = BENCH.with_name("cabinet_vcan0_rt.toml")
    out = tmp_path / "rt"
    assert main(["demo", "--realtime", "--bench", str(rt), "--settle", "0.4", "--no-progress",
                 "--out", str(out)]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["config"]["backend"] == "cabinet" and rep["loop"]["mode"] == "realtime"
    assert rep["loop"]["ticks"] > 0
