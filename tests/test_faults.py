"""Each fault's reaction on each backend that can produce it: detected within its bound,
drives stopped, no setpoint jump, the fault marked in the recording, a clear message."""

import time
from pathlib import Path
from dataclasses import replace

import numpy as np
import pytest

from controller.kinematics import fk
from hil.recorder import load_recording
from hil.bench import Bench
from hil.bench_config import BenchConfig
from hil.steps import Enable, Step, Wait
from hil.faults import FaultError


BENCHES = Path(__file__).resolve().parents[1] / "hil" / "benches"
#: the cabinet backends on the CiA 402 master: in-process in CSV, over the hub in CSP
BUS_FILES = {"cabinet_csv": str(BENCHES / "cabinet.bus.toml"), "hub_csp": str(BENCHES / "cabinet_csp.bus.toml")}


def _config(backend, request, lockstep_timeout_s=0.2):
    """``fmu``; ``cabinet``: the cabinet in a thread on a ``virtual`` bus; ``hub``: the cabinet
    in its own process, both joined through the loopback hub (socketcand); both on the default
    bus file (``cabinet_analog.bus.toml``, the DA code), ``cabinet_csv`` / ``hub_csp`` on CSV / CSP."""
    if backend == "fmu":
        return BenchConfig()
    # a lockstep wait of 0.2 s: a stall of the shared machine must not look like a lost link
    opts = {"tpdo_timeout_cycles": 4, "lockstep_timeout_s": lockstep_timeout_s, "heartbeat_timeout_s": 2.0}
    if backend in BUS_FILES:  # the same cabinet booted by the CiA 402 master from a bus file
        opts["bus"] = BUS_FILES[backend]
        backend = backend.split("_")[0]
    if backend == "hub":
        return request.getfixturevalue("hub_config")(channel=f"faults{time.monotonic_ns()}", **opts)
    return request.getfixturevalue("cabinet_config")(**opts)


class StartMove(Step):
    """Issue a line move and finish at once: the arm is in motion during the next steps."""

    label = "start move"

    def start(self, bench):
        goal = fk(bench.robot, bench.robot.home)
        goal[:3, 3] += (0.0, 0.15, -0.05)
        bench.controller.move_linear(goal, "S", v_max=0.3, a_max=2.0, j_max=40.0)


FAULTS = [  # fault, params, detection bound (ticks), message fragment, backends
    ("encoder_glitch", {"axis": 3, "counts": -30000}, 1, "encoder of axis 3", ("fmu", "cabinet", "hub")),
    ("encoder_freeze", {"axis": 2}, 400, "following error on joint 2", ("fmu", "cabinet", "hub")),
    ("drive_fault", {"axis": 5, "code": "FAULT_TORQUE"}, 2, "axis 5", ("fmu", "cabinet", "hub")),
    ("can_drop", {"axis": 6, "frames": 100}, 4 + 1, "link", ("cabinet", "hub")),
    ("cabinet_kill", {}, 4 + 1, "link", ("cabinet", "hub")),
    ("plant_error", {}, 2, "EMCY 0x6100 internal software", ("cabinet", "hub")),  # the drives' last EMCY
]
# the cabinet in its own process (over the hub) is the slow end-to-end variant
SLOW = {"hub", "hub_csp"}


def _backend_params(*backends):
    return [pytest.param(be, marks=pytest.mark.slow) if be in SLOW else be for be in backends]


CASES = [pytest.param(be, f, p, bound, frag, id=f"{be}-{f}", marks=[pytest.mark.slow] if be in SLOW else [])
         for f, p, bound, frag, backends in FAULTS
         for be in backends + (("cabinet_csv", "hub_csp") if "cabinet" in backends else ())]


@pytest.mark.parametrize("backend, fault, params, bound, fragment", CASES)
def test_fault_reaction(backend, fault, params, bound, fragment, tmp_path, request):
    with Bench(_config(backend, request)) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.05)]).ok
        assert b.run([StartMove(), Wait(0.15)]).ok
        assert not b.controller.idle  # moving when the fault comes
        t_inject = b.tick
        b.inject(fault, **params)
        res = b.run([Wait(2.0)])
        assert not res.ok
        ctl = b.controller
        assert fragment in res.message, res.message
        assert ctl.fault_tick is not None and ctl.fault_tick - t_inject <= bound, (ctl.fault_tick, t_inject)
        rec = b.recorder
        enable = np.column_stack([rec.column(f"joint{i}.enable") for i in range(1, 7)])
        assert not enable[-1].any(), "drives must end disabled"
        q_set = np.column_stack([rec.column(f"joint{i}.q_set_rad") for i in range(1, 7)])
        steps = np.abs(np.diff(q_set, axis=0)).max(axis=1)
        k = ctl.fault_tick
        # no setpoint jump: continuous up to the fault, then the setpoint holds still
        assert steps[k - 1:k + 1].max() <= steps[:k - 1].max() + 1e-9
        assert steps[k + 1:].max() == 0.0
        files = b.write_recording(tmp_path, "rec")
        labels = [e.label for e in load_recording(files[0]).events]
        assert any(lab.startswith("FAULT INJECTED: " + fault) for lab in labels)
        assert any(lab.startswith("FAULT: ") for lab in labels)


def test_plant_error_injected_into_the_fmu(tmp_path):
    with Bench(BenchConfig()) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.02)]).ok
        b.inject("plant_error")
        res = b.run([Wait(1.0)])
        assert not res.ok and "plant FMU error" in res.message
        # the FMU's own log: the injected error is a step at the wrong communication point
        assert "FMU log: [Error] fmi2DoStep: currentCommunicationPoint" in res.message, res.message
        assert "does not match the FMU time" in res.message, res.message
        files = b.write_recording(tmp_path, "rec")
        assert any("FAULT" in e.label for e in load_recording(files[0]).events)


@pytest.mark.parametrize("backend", _backend_params("cabinet", "hub", "cabinet_csv", "hub_csp"))
def test_serial_checksum_fault_at_power_on_on_cabinet(backend, request):
    with Bench(_config(backend, request)) as b:
        b.inject("serial_checksum", count=2)
        b.power_on()
        assert b.backend.serial_retries_used == 2
    with Bench(_config(backend, request)) as b:
        b.inject("serial_checksum", count=50)
        from hil.io import BackendError

        with pytest.raises(BackendError, match="RS232 absolute read of axis 1 failed"):
            b.power_on()


@pytest.mark.parametrize("backend", _backend_params("cabinet", "hub", "cabinet_csv", "hub_csp"))
def test_short_can_delay_is_waited_for_in_lockstep(backend, request):
    """A TPDO delay of two bus cycles: no fault, and (lockstep) the very same numbers as without it.
    The lockstep wait is 2 s here: no cycle may be missed, and CI once saw one 0.2 s wait run out
    on the shared machine (an answer lost for good would still time out)."""
    recs = []
    for delay_us in (None, 2000):
        with Bench(_config(backend, request, lockstep_timeout_s=2.0)) as b:
            b.power_on()
            assert b.run([Enable(), Wait(0.05)]).ok
            if delay_us:
                b.inject("can_delay", us=delay_us)
            res = b.run([StartMove(), Wait(0.3)])
            assert res.ok, res.message
            be = b.backend
            assert be.missed_cycles == 0
            if delay_us:  # the delay really acted: a sleep of delay_us sits in every cycle since
                last = be.cycle_ns[(be.cycles - 100) & 0xFFFF:be.cycles & 0xFFFF] / 1e3  # µs, SYNC -> TPDOs
                assert np.median(last) >= delay_us, np.median(last)
            recs.append({k: b.recorder.column(k).copy() for k in ("joint1.da_code", "joint4.da_code", "joint2.counts", "tool.accel_x_m_s2", "joint3.q_set_rad")})
    for k in recs[0]:
        assert np.array_equal(recs[0][k], recs[1][k]), k


@pytest.mark.parametrize("backend", _backend_params("cabinet", "hub", "cabinet_csv", "hub_csp"))
def test_can_delay_longer_than_the_lockstep_wait_is_stale_feedback(backend, request):
    """TPDOs later than the lockstep wait answer an earlier SYNC: never taken as the next
    cycle's feedback, the link is lost after tpdo_timeout_cycles cycles."""
    cfg = _config(backend, request)
    wait_s = cfg.backend_options["lockstep_timeout_s"]
    with Bench(cfg) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.05)]).ok
        t_inject = b.tick
        b.inject("can_delay", us=int(1.6 * wait_s * 1e6))
        res = b.run([Wait(1.0)])
        assert not res.ok and "stale" in res.message, res.message
        n = cfg.backend_options["tpdo_timeout_cycles"]
        assert b.controller.fault_tick - t_inject <= n + 1, (b.controller.fault_tick, t_inject)
        assert not b.controller.actuators.enable.any()


@pytest.mark.parametrize("backend", _backend_params("fmu", "cabinet", "hub"))
def test_overrun_burst_is_skipped_not_caught_up(backend, request):
    cfg = replace(_config(backend, request), realtime=True)
    if backend != "fmu":  # a shared machine stalls now and then: only the burst may count here
        cfg = replace(cfg, backend_options={**cfg.backend_options, "allow_overload": True,
                                            "tpdo_timeout_cycles": 500})
    with Bench(cfg) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.05)]).ok
        b.inject("overrun_burst", ticks=5, stall_ms=3.0)
        res = b.run([Wait(0.1)])
        assert res.ok  # the controller rides through; the loop counts what it lost
        assert res.loop.overruns >= 5 and res.loop.skipped >= 5


def test_backend_specific_faults_refused_on_fmu():
    with Bench(BenchConfig()) as b:
        for name in ("can_drop", "cabinet_kill", "serial_checksum", "can_delay"):
            with pytest.raises(FaultError, match="backend 'fmu'"):
                b.inject(name)
        with pytest.raises(FaultError, match="unknown fault"):
            b.inject("gremlins")
        with pytest.raises(FaultError, match="axis"):
            b.inject("encoder_glitch", axis=9)


@pytest.mark.parametrize("backend", ["fmu", "cabinet"])
@pytest.mark.parametrize("fault, params, fragment", [
    ("encoder_glitch", {"axis": 2, "count": 100}, "unknown parameter 'count'"),
    ("encoder_glitch", {}, "needs parameter 'axis'"),
    ("drive_fault", {"axis": 2, "code": "NOPE"}, "parameter 'code'"),
    ("drive_fault", {"axis": 7}, "parameter 'axis'"),
    ("overrun_burst", {"stall_ms": -1}, "stall_ms"),
])
def test_bad_fault_parameters_refused_before_arming(backend, fault, params, fragment, request):
    with Bench(_config(backend, request)) as b:
        with pytest.raises(FaultError, match=fragment):
            b.inject(fault, **params)
        assert not b.faults


@pytest.mark.parametrize("fault, params, fragment", [
    ("can_drop", {"axis": 9}, "parameter 'axis'"),
    ("can_drop", {"axis": 1, "frame": 3}, "unknown parameter 'frame'"),
    ("can_delay", {"us": -5}, "parameter 'us'"),
    ("serial_checksum", {"count": 0}, "parameter 'count'"),
    ("cabinet_kill", {"now": True}, "unknown parameter 'now'"),
])
def test_bad_backend_fault_parameters_refused_on_cabinet(fault, params, fragment, request):
    with Bench(_config("cabinet", request)) as b:
        with pytest.raises(FaultError, match=fragment):
            b.inject(fault, **params)
