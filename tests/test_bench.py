"""Closed loop on the real plant FMU: the bench's controller against the in-process backend."""

import math
from pathlib import Path

import numpy as np
import pytest

from controller.kinematics import fk
from controller.motion import CartesianLimits
from controller.task import State
from hil.recorder import load_recording
from hil.bench import Bench
from hil.bench_config import BenchConfig, BenchFileError, bench_from_dict, load_bench
from hil.steps import Enable, MoveJoint, MoveLinear, Step, Wait

DT = 1e-3


# ``bench``: the default bench, opened and powered on (conftest.py)


def test_enable_sequence_on_plant(bench):
    assert bench.controller.state is State.DISABLED
    res = bench.run([Enable()])
    assert res.ok, res.message
    rec = bench.recorder
    enable = np.column_stack([rec.column(f"joint{i}.enable") for i in range(1, 7)])
    status = np.column_stack([rec.column(f"drive{i}.status") for i in range(1, 7)])
    first_on = int(np.argmax(enable.all(axis=1)))
    assert not enable[:first_on].any()  # nothing enabled before the request was served
    assert (status[-1] == 2).all()  # DriveStatus.ENABLED from the FMU


def test_feedback_matches_plant_motor_angle_across_wrap(bench):
    q_goal = bench.robot.home + np.radians([25, -10, 15, 30, -20, 60])
    res = bench.run([Enable(), MoveJoint(q_goal=q_goal), Wait(0.3)])
    assert res.ok, res.message
    rec = bench.recorder
    counts = np.column_stack([rec.column(f"joint{i}.counts") for i in range(1, 7)])
    assert (np.diff(counts, axis=0) < -2**31).any() or (np.diff(counts, axis=0) > 2**31).any(), \
        "the run should cross the 32-bit counter wrap"
    q = np.column_stack([rec.column(f"joint{i}.q_rad") for i in range(1, 7)])
    # plant truth: the motor angle / ratio is the encoder-side joint angle; one count of
    # quantisation plus the absolute encoder's own resolution
    motor = bench.backend.plant.outputs()[:6]
    res_rad = 2 * math.pi / bench.robot.incremental_counts_per_rev / bench.robot.reducer_ratio
    abs_res = 2 * math.pi / 2**17 / bench.robot.reducer_ratio
    # last recorded row was read before the final write: compare with the final step via monitor
    assert np.all(np.abs(q[-1] - motor / bench.robot.reducer_ratio) <= res_rad + abs_res + 2e-4)


def test_joint_move_tracking_error_bound(bench):
    q_goal = bench.robot.home + np.radians([30, -15, 20, 0, 0, 45])
    res = bench.run([Enable(), MoveJoint(q_goal=q_goal, speed_scale=0.5), Wait(0.5)])
    assert res.ok, res.message
    rec = bench.recorder
    qs = np.column_stack([rec.column(f"joint{i}.q_set_rad") for i in range(1, 7)])
    q = np.column_stack([rec.column(f"joint{i}.q_rad") for i in range(1, 7)])
    err = np.abs(qs - q).max()
    assert err < 5e-3, f"max tracking error {err:.2e} rad"
    assert np.abs(q[-1] - q_goal).max() < 1e-3


def test_line_move_stays_on_line(bench):
    start = bench.controller.pose()  # the controller's measured start (motor encoders)
    goal = start.copy()
    goal[:3, 3] += (0.0, 0.15, -0.05)
    res = bench.run([Enable(), MoveLinear(goal, "S", CartesianLimits(v_max=0.4, a_max=3.0, j_max=100.0)),
                     Wait(0.5)])
    assert res.ok, res.message
    rec = bench.recorder
    p0, p1 = start[:3, 3], goal[:3, 3]
    d = (p1 - p0) / np.linalg.norm(p1 - p0)

    def off_line(p):
        rel = p - p0
        return np.linalg.norm(rel - np.outer(rel @ d, d), axis=1)

    # the controller's view (FK of the motor-encoder joints) tracks the line closely
    q = np.column_stack([rec.column(f"joint{i}.q_rad") for i in range(1, 7)])
    p_enc = np.array([fk(bench.robot, qq)[:3, 3] for qq in q[::5]])
    assert off_line(p_enc).max() < 0.5e-3, f"encoder view off the line by {off_line(p_enc).max() * 1e3:.2f} mm"
    assert np.linalg.norm(p_enc[-1] - p1) < 0.1e-3
    # the real tool (plant truth) adds the joints' elastic deflection under gravity and inertia,
    # which motor encoders cannot see: a few millimetres on this arm
    tcp = np.column_stack([rec.column(c) for c in ("plant.tcp.x_m", "plant.tcp.y_m", "plant.tcp.z_m")])
    assert off_line(tcp).max() < 4e-3, f"tool off the line by {off_line(tcp).max() * 1e3:.2f} mm"
    assert np.linalg.norm(tcp[-1] - p1) < 3e-3


def test_virtual_time_runs_bit_identical(tmp_path):
    def run(path):
        with Bench(BenchConfig()) as b:
            b.power_on()
            start = fk(b.robot, b.robot.home)
            goal = start.copy()
            goal[:3, 3] += (0.05, 0.1, 0.0)
            assert b.run([Enable(), MoveLinear(goal, "T"), Wait(0.2)]).ok
            b.write_recording(path, "rec")
            return b.recorder.data.copy()

    a = run(tmp_path / "a")
    b = run(tmp_path / "b")
    assert a.shape == b.shape and np.array_equal(a, b)
    # the data channel group read back from the two files (wall-clock timing is in its own group)
    ra, rb = load_recording(tmp_path / "a" / "rec.mf4"), load_recording(tmp_path / "b" / "rec.mf4")
    assert "loop.work_s" not in ra.signals and "loop.work_s" in ra.groups[1]
    assert ra.signals == rb.signals and ra.data.tobytes() == rb.data.tobytes()
    assert ra.time_s.tobytes() == rb.time_s.tobytes()


def test_unreachable_target_refused_before_motion(bench):
    start = fk(bench.robot, bench.robot.home)
    goal = start.copy()
    goal[0, 3] += 1.5
    res = bench.run([Enable(), MoveLinear(goal, "S")])
    assert not res.ok and "refused" in res.message and "workspace" in res.message
    q = np.column_stack([bench.recorder.column(f"joint{i}.q_set_rad") for i in range(1, 7)])
    assert np.abs(q - q[0]).max() < 1e-3  # no motion commanded
    enable = bench.recorder.column("joint1.enable")
    assert enable[-1] == 0  # drives stopped and disabled afterwards


def test_following_error_faults_and_disables(tmp_path):
    from dataclasses import replace

    from controller.position_loop import PositionLoopConfig
    from controller.task import ControllerConfig

    cfg = replace(BenchConfig(), controller=ControllerConfig(
        position_loop=PositionLoopConfig(following_error_limit_rad=(1e-4,) * 6)))
    with Bench(cfg) as b:
        b.power_on()
        res = b.run([Enable(), MoveJoint(q_goal=b.robot.home + np.radians([40, 0, 0, 0, 0, 0]))])
        assert not res.ok and "following error" in res.message
        assert b.controller.state is State.FAULT
        assert b.recorder.column("joint2.enable")[-1] == 0
        files = b.write_recording(tmp_path, "fault")
        events = load_recording(files[0]).events
        assert any("FAULT" in e.label for e in events), events


def test_bench_file_errors_name_key(tmp_path):
    p = tmp_path / "b.toml"
    p.write_text("period_s = 0.001\nbackend = { name = 'fmu', q0_degs = [0,0,0,0,0,0] }\n")
    with pytest.raises(BenchFileError, match="backend.q0_degs"):  # checked with the file, before a bench
        load_bench(p)
    with pytest.raises(BenchFileError, match="period_s"):
        bench_from_dict({"period_s": -1})
    with pytest.raises(BenchFileError, match="controller.position_loop"):
        bench_from_dict({"controller": {"position_loop": {"kp_1_s": [1, 2]}}})
    with pytest.raises(BenchFileError, match="backend.name"):
        Bench(bench_from_dict({"backend": {"name": "nope"}}))


def test_plant_error_stops_with_clear_message(tmp_path):
    from dataclasses import replace

    cfg = replace(BenchConfig(), backend_options={"parameters": {"fault.fail_at_s": 0.05}})
    with Bench(cfg) as b:
        b.power_on()
        res = b.run([Enable(), Wait(1.0)])
        assert not res.ok and "plant FMU error" in res.message, res.message
        files = b.write_recording(tmp_path, "err")
        assert files[0].is_file()
        # every tick up to the failing step was kept, the fault is detected the tick after the
        # plant failed, and the safe stop's rows (quick stop, then the enables dropped) follow
        k = b.controller.fault_tick
        assert 0.05 <= b.recorder.column("loop.t_s")[k] <= 0.05 + 2e-3  # the failing step's time (fail_at_s)
        stop_ticks = b.controller.config.servo_enable.quick_stop_ticks + 5
        assert b.recorder.ticks == k + 1 + stop_ticks
        enables = np.column_stack([b.recorder.column(f"joint{i}.enable") for i in range(1, 7)])
        assert enables[49].all() and not enables[-1].any()


def test_demo_cli_plant_error_exit_code_and_message(tmp_path, capsys):
    from hil.cli import main

    bench = tmp_path / "bench.toml"
    bench.write_text("[backend]\nname = 'fmu'\n[backend.parameters]\n'fault.fail_at_s' = 0.2\n")
    rc = main(["demo", "--bench", str(bench), "--out", str(tmp_path / "out"), "--no-progress"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "plant FMU error" in err and "recording written" in err
    assert (tmp_path / "out" / "recording.mf4").is_file()
    assert load_recording(tmp_path / "out" / "recording.mf4").ticks > 100


def test_motion_steps_are_planned_before_the_loop(bench):
    start = fk(bench.robot, bench.robot.home)
    goal = start.copy()
    goal[:3, 3] += (0.0, 0.05, 0.0)
    q_goal = bench.robot.home + np.radians([5, 0, 0, 0, 0, 0])
    line = MoveLinear(goal, "S")
    steps = [Enable(), MoveJoint(q_goal=q_goal), Wait(0.05), line]
    res = bench.run(steps)
    assert res.ok, res.message
    assert line.move is line._plan  # the prepared plan ran, nothing was planned inside a tick
    np.testing.assert_array_equal(line._plan.q_start, steps[1]._plan.goal)


def test_shipped_bench_files_load():

    for f in (Path(__file__).resolve().parent.parent / "hil" / "benches").glob("*.toml"):
        if f.name.endswith(".bus.toml"):  # CANopen bus files (tests/test_canopen_master.py)
            continue
        cfg = load_bench(f)
        assert cfg.period_s == 0.001, f
    cfg = load_bench(Path(__file__).resolve().parent.parent / "hil" / "benches" / "fmu.toml")
    b = Bench(cfg)
    assert b.loop.config.spin_s == 0.0002 and b.loop.config.sched_fifo_priority == 80
    with pytest.raises(BenchFileError, match="loop.spin_us"):
        bench_from_dict({"loop": {"spin_us": 1}})


class _QueueTwo(Step):
    """Issue a joint move and queue a second one whose goal is outside the limits."""

    label = "queue two"

    def start(self, bench):
        q = bench.robot.home.copy()
        q[0] += 0.2
        bench.controller.move_joint(q)
        bad = q.copy()
        bad[1] = 3.0
        bench.controller.move_joint(bad)  # planned (and refused) only when it starts

    def poll(self, bench):
        return bench.controller.idle


def test_refused_queued_command_fails_that_run_only(bench):
    res = bench.run([Enable(), _QueueTwo()])
    assert not res.ok and "joint 2" in res.message
    assert bench.run([Enable(), Wait(0.05)]).ok  # a later run is not failed by the old refusal


@pytest.mark.parametrize("body, fragment", [
    ('q0_deg = "abc"', "key 'backend.q0_deg': must be a list of numbers"),
    ('counter_offset = "x"', "key 'backend.counter_offset': must be an integer"),
    ('fmu = 3', "key 'backend.fmu': must be a string"),
])
def test_backend_option_types_named_with_file_and_key(tmp_path, body, fragment):
    p = tmp_path / "b.toml"
    p.write_text(f'[backend]\nname = "fmu"\n{body}\n')
    with pytest.raises(BenchFileError, match=fragment) as err:
        Bench(load_bench(p))
    assert str(p) in str(err.value)


@pytest.mark.parametrize("params, fragment", [({"payload_kg": "x"}, "override 'payload_kg' must be a number"),
                                              ({"payload_kgg": 3.0}, "unknown override 'payload_kgg'")])
def test_bad_plant_parameters_are_a_backend_error(params, fragment):
    from dataclasses import replace

    from hil.bench import BenchError

    cfg = replace(BenchConfig(), backend_options={"parameters": params})
    with pytest.raises(BenchError, match=fragment):
        with Bench(cfg):
            pass


@pytest.mark.parametrize("realtime", [False, True])
def test_loop_timing_of_every_tick_in_the_recording(tmp_path, realtime):
    from dataclasses import replace

    with Bench(replace(BenchConfig(), realtime=realtime)) as b:
        b.power_on()
        r1 = b.run([Enable(), Wait(0.05)])
        r2 = b.run([Wait(0.03)])
        files = b.write_recording(tmp_path, "rec")
    rec = load_recording(files[0])
    rows = rec.column("joint1.q_rad").size
    work, late = rec.column("loop.work_s"), rec.column("loop.lateness_s")
    assert work.size == late.size == rows  # one sample per recorded tick
    assert (work > 0).all()
    # the bench's own tick work lies inside the loop's measured call of the same tick, and it
    # starts after the loop's start: work <= the loop's, lateness >= the loop's
    n1 = r1.loop.ticks - 1  # the loop's last call ended the run: no tick, no row
    n2 = r2.loop.ticks - 1
    assert (work[:n1] <= r1.loop.work_ns[:n1] * 1e-9 + 1e-9).all()
    assert (work[n1:n1 + n2] <= r2.loop.work_ns[:n2] * 1e-9 + 1e-9).all()
    if realtime:
        assert (late[:n1] >= r1.loop.lateness_ns[:n1] * 1e-9 - 1e-9).all()
        assert (late[:n1] <= r1.loop.lateness_ns[:n1] * 1e-9 + r1.loop.work_ns[:n1] * 1e-9).all()
    else:
        assert np.isnan(late).all()  # no deadline in virtual time
    assert r2.ok


def test_robot_without_dynamics_refused_by_the_robot_plant(tmp_path):
    """The robot FMU would silently run the ER3A's masses for another robot: refused instead."""
    import re
    from dataclasses import replace

    from controller.robot import default_robot_path
    from hil.bench import BenchError

    text = default_robot_path().read_text()
    cut = re.sub(r"(?ms)^\[dynamics\].*?(?=^\[(?!dynamics)|\Z)", "", text)
    assert "[dynamics]" not in cut
    p = tmp_path / "nodyn.toml"
    p.write_text(cut)
    with pytest.raises(BenchError, match="no \\[dynamics\\] table"):
        with Bench(replace(BenchConfig(), robot=str(p))):
            pass
