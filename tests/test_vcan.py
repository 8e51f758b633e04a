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


def _analog(text: str) -> str:
    """The shipped bench on the analog velocity bus file (mode -1, the DA code on the wire)."""
    assert BUS_LINE in text
    return text.replace(BUS_LINE, f'bus = "{ANALOG}"', 1)


def test_demo_over_vcan0_analog_bus_file_matches_in_process_backend(tmp_path):
    from hil.cli import main

    bench = tmp_path / "analog.toml"
    bench.write_text(_analog(BENCH.read_text()))
    common = ["--settle", "0.4", "--no-progress"]
    assert main(["demo", "--out", str(tmp_path / "fmu"), *common]) == 0
    assert main(["demo", "--bench", str(bench), "--out", str(tmp_path / "vcan"), *common]) == 0
    a = json.loads((tmp_path / "fmu" / "report.json").read_text())
    b = json.loads((tmp_path / "vcan" / "report.json").read_text())
    assert b["config"]["backend"] == "cabinet"
    for key in ("t_curve", "s_curve", "reduction_pct"):
        assert a[key] == b[key], key  # lockstep, the DA code on the wire: the same numbers, bit for bit


def test_killed_cabinet_is_detected_and_drives_stopped():
    """The analog velocity bus file (CSV/CSP: below)."""
    from hil.bench import Bench
    from hil.bench_config import load_bench
    from hil.steps import Enable, Wait

    cfg = load_bench(BENCH)
    cfg = replace(cfg, backend_options={**cfg.backend_options, "bus": ANALOG, "tpdo_timeout_cycles": 5,
                                        "lockstep_timeout_s": 0.1})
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
    notifier = can.Notifier(listener, [lambda msg: seen.add(msg.arbitration_id)])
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
def test_demo_over_vcan0_on_the_canopen_master(tmp_path, mode):
    """The cabinet booted by the CiA 402 master from the shipped bus file, on vcan0: CSV gives the
    FMU backend's numbers to the DA / 0x60FF quantisation, CSP still shows the S-curve's gain."""
    from test_cabinet import BUS_CSP, BUS_CSV, _demo_report, check_demo_on_the_master

    fmu = _demo_report(tmp_path, "fmu", None)
    assert BUS_LINE in BENCH.read_text()  # the shipped bench: CSV through the bus file
    text = BENCH.read_text().replace(BUS_LINE, f'bus = "{BUS_CSV if mode == "csv" else BUS_CSP}"', 1)
    check_demo_on_the_master(fmu, _demo_report(tmp_path, mode, text), mode)


@pytest.mark.parametrize("mode", ["csv", "csp"])
def test_killed_cabinet_on_the_canopen_master_is_detected(mode):
    from test_cabinet import BUS_CSP, BUS_CSV

    from hil.bench import Bench
    from hil.bench_config import load_bench
    from hil.steps import Enable, Wait

    cfg = load_bench(BENCH)
    cfg = replace(cfg, backend_options={**cfg.backend_options, "tpdo_timeout_cycles": 5, "lockstep_timeout_s": 0.1,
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
