"""Online motion on Ruckig (issue 22): the source against Ruckig itself and analytic bounds, the
stream step on the bench (FMU and the CiA 402 cabinet), refusals, parameters, the fixture."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Synchronization, Trajectory

from controller.modes import Source
from controller.motion import joint_move
from controller.online import OnlineSource, joint_target
from controller.position_loop import PositionLoopConfig
from controller.profiles import SCurve
from controller.robot import Robot, RobotFileError, default_robot
from hil.bench import Bench
from hil.bench_config import BenchConfig
from hil.params import ParamError
from hil.recorder import load_recording
from hil.scenario import ScenarioError, run_file, scenario_from_dict
from hil.steps import Enable
from hil.stream_step import Stream, StreamError

DT = 1e-3
SCALE = 0.5  # the bench's motion.joint.speed_scale
SCENARIO = Path(__file__).resolve().parents[1] / "hil" / "scenarios" / "stream.scenario.toml"
BUS_CSV = str(Path(__file__).resolve().parents[1] / "hil" / "benches" / "cabinet.bus.toml")


def _limits(robot: Robot, scale: float = SCALE):
    return scale * np.asarray(robot.max_joint_speed), np.asarray(robot.max_joint_accel), np.asarray(robot.max_joint_jerk)


def _ruckig_duration(robot, q, qd, qdd, target, scale=SCALE) -> float:
    """Ruckig's own time-optimal duration from a state to a target at rest (the test's instance)."""
    vmax, amax, jmax = _limits(robot, scale)
    inp = InputParameter(6)
    inp.current_position, inp.current_velocity, inp.current_acceleration = list(q), list(qd), list(qdd)
    inp.target_position = list(target)
    inp.target_velocity = inp.target_acceleration = [0.0] * 6
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = list(vmax), list(amax), list(jmax)
    inp.synchronization = Synchronization.Phase
    traj = Trajectory(6)
    assert Ruckig(6).calculate(inp, traj) in (Result.Working, Result.Finished)
    return traj.duration


def _check_bounds(q, qd, qdd, robot, scale=SCALE, dt=DT):
    """Continuity (no step beyond one tick of the limits) and |v|, |a|, |j| within them."""
    vmax, amax, jmax = _limits(robot, scale)
    tol = 1 + 1e-9
    assert (np.abs(qd) <= vmax * tol + 1e-12).all(), np.abs(qd).max(axis=0) / vmax
    assert (np.abs(qdd) <= amax * tol + 1e-12).all(), np.abs(qdd).max(axis=0) / amax
    jerk = np.abs(np.diff(qdd, axis=0)) / dt
    assert (jerk <= jmax * tol + 1e-9).all(), jerk.max(axis=0) / jmax
    assert (np.abs(np.diff(qd, axis=0)) <= amax * dt * tol + 1e-12).all()
    assert (np.abs(np.diff(q, axis=0)) <= vmax * dt * tol + 1e-12).all()


def _run_source(src: OnlineSource, ticks: int, changes: dict[int, np.ndarray] | None = None):
    q, qd = np.zeros(6), np.zeros(6)
    rows = []
    for k in range(ticks):
        if changes and k in changes:
            assert src.set_target(changes[k]) == ""
        src.step(q, qd)
        rows.append((q.copy(), qd.copy(), src.acc.copy()))
    return [np.array(x) for x in zip(*rows)]


# ---------------------------------------------------------------------------- the source alone
def test_random_retargets_continuous_within_limits_and_arrive_when_ruckig_says(robot):
    """Targets changed at random ticks while moving: continuity and limits over the whole motion;
    the last change's arrival at Ruckig's duration from the setpoint state before it (±1 tick)."""
    rng = np.random.default_rng(22)
    lim = robot.joint_limits
    home = np.array(robot.home)
    src = OnlineSource(robot, home, DT, SCALE)
    q0 = [home]
    qs, qds, qdds = [], [], []
    q, qd = np.zeros(6), np.zeros(6)
    for _ in range(8):
        goal = np.clip(home + rng.uniform(-0.6, 0.6, 6), lim[:, 0] + 0.05, lim[:, 1] - 0.05)
        state = src.state()
        why = src.set_target(goal)
        if why:  # a target it would overshoot from this speed: refused, the motion unchanged
            assert "would pass its limit" in why
            continue
        expect = _ruckig_duration(robot, *state, goal)
        assert src.duration_s == pytest.approx(expect, abs=1e-12)
        n = int(rng.integers(50, 400))
        for k in range(1, 5000):
            src.step(q, qd)
            qs.append(q.copy()), qds.append(qd.copy()), qdds.append(src.acc.copy())
            if src.at_target:
                assert abs(k * DT - expect) <= DT, (k, expect)
                break
            if k == n:
                break
    _check_bounds(np.array(q0 + qs), np.array([np.zeros(6)] + qds), np.array([np.zeros(6)] + qdds), robot)


@pytest.mark.parametrize("dist_deg", [0.5, 5.0, 30.0, 120.0])
@pytest.mark.parametrize("joint", [0, 3])
def test_rest_to_rest_duration_equals_the_s_curve_planner(robot, joint, dist_deg):
    """One joint, rest to rest: Ruckig's time-optimal duration is the S-curve's (same limits),
    and the joint planner's (controller.motion.joint_move) rounds it up to whole ticks."""
    goal = np.array(robot.home, dtype=float)
    goal[joint] += math.radians(dist_deg)
    src = OnlineSource(robot, robot.home, DT, SCALE)
    assert src.set_target(goal) == ""
    vmax, amax, jmax = _limits(robot)
    s = SCurve(math.radians(dist_deg), vmax[joint], amax[joint], jmax[joint])
    assert src.duration_s == pytest.approx(s.duration, rel=1e-9, abs=1e-9)
    mv = joint_move(robot, robot.home, goal, DT, "S", SCALE)
    assert mv.profile.duration == pytest.approx(src.duration_s, rel=1e-9, abs=1e-9)
    q, qd, _ = _run_source(src, int(math.ceil(s.duration / DT)) + 2)
    assert np.allclose(q[-1], goal, atol=1e-12) and not qd[-1].any()


def test_rest_to_rest_several_joints_on_the_joint_planners_straight_line(robot):
    """Phase synchronisation from rest: the joints move on the straight joint line, as the joint
    planner's; where one joint limits all of v, a, j, the durations agree."""
    goal = np.array(robot.home) + np.radians([40, 10, -8, 5, 0, 12])
    src = OnlineSource(robot, robot.home, DT, SCALE)
    assert src.set_target(goal) == ""
    mv = joint_move(robot, robot.home, goal, DT, "S", SCALE)
    assert src.duration_s == pytest.approx(mv.profile.duration, rel=1e-9)
    q, _, _ = _run_source(src, int(src.duration_s / DT) + 2)
    d = goal - robot.home
    s = (q - robot.home) @ d / (d @ d)
    assert np.abs(q - (robot.home + np.outer(s, d))).max() < 1e-9


def test_quick_stop_from_any_state_is_jerk_limited_and_time_optimal(robot):
    src = OnlineSource(robot, robot.home, DT, SCALE)
    src.set_target(np.array(robot.home) + np.radians([100, -40, 60, 0, 0, 90]))
    q, qd, qdd = _run_source(src, 180)  # accelerating: a != 0, v != 0
    state = src.state()
    assert np.abs(state[2]).max() > 1.0 and np.abs(state[1]).max() > 0.5
    src.request_stop()
    vmax, amax, jmax = _limits(robot)
    inp = InputParameter(6)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position, inp.current_velocity, inp.current_acceleration = state
    inp.target_velocity = inp.target_acceleration = [0.0] * 6
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = list(vmax), list(amax), list(jmax)
    inp.synchronization = Synchronization.Phase
    traj = Trajectory(6)
    Ruckig(6).calculate(inp, traj)
    q2, qd2, qdd2 = [], [], []
    qq, vv = np.zeros(6), np.zeros(6)
    n = 0
    while src.step(qq, vv):
        n += 1
        q2.append(qq.copy()), qd2.append(vv.copy()), qdd2.append(src.acc.copy())
    q2.append(qq.copy()), qd2.append(vv.copy()), qdd2.append(src.acc.copy())
    assert abs((n + 1) * DT - traj.duration) <= DT
    assert not qd2[-1].any()
    _check_bounds(np.vstack([q, q2]), np.vstack([qd, qd2]), np.vstack([qdd, qdd2]), robot)
    assert src.set_target(robot.home) == "the streamed motion is stopping"


def test_refusals_leave_the_motion_unchanged(robot):
    lim_hi = np.degrees(robot.joint_limits[1, 1])
    ref = OnlineSource(robot, robot.home, DT, SCALE)
    src = OnlineSource(robot, robot.home, DT, SCALE)
    goal = np.array(robot.home) + np.radians([30, 0, 0, 0, 0, 0])
    for s in (ref, src):
        s.set_target(goal)
    a = _run_source(ref, 300)
    b1 = _run_source(src, 100)
    bad_joint = np.array(robot.home, dtype=float)
    bad_joint[1] = math.radians(lim_hi + 1)
    assert "joint 2 target" in src.set_target(bad_joint) and "outside" in src.set_target(bad_joint)
    assert "finite" in src.set_target([math.nan] * 6)
    # joint 1 at 160 deg moving toward its 170 deg limit at 6 rad/s: it needs 1.8 rad to stop,
    # so a target short of the limit would be overshot past it
    near = np.array(robot.home, dtype=float)
    near[0] = math.radians(165.0)
    q0 = near.copy()
    q0[0] = math.radians(160.0)
    fast = OnlineSource(robot, q0, DT, 1.0, qd_start=[6.0, 0, 0, 0, 0, 0])
    assert "joint 1 would pass its limit" in fast.set_target(near)
    assert np.array_equal(fast.target, q0)
    b2 = _run_source(src, 200)
    for x, y1, y2 in zip(a, b1, b2):
        assert np.array_equal(x, np.vstack([y1, y2]))


def test_cartesian_target_nearest_ik_branch(robot):
    from controller.kinematics import fk

    q, why = joint_target(robot, [0.35, 0.1, 0.4], robot.home)
    assert why == "" and np.allclose(fk(robot, q)[:3, 3], [0.35, 0.1, 0.4], atol=1e-9)
    assert np.allclose(fk(robot, q)[:3, :3], fk(robot, robot.home)[:3, :3], atol=1e-9)  # orientation held
    assert np.abs(q - robot.home).max() < 1.0  # the near branch, not a flipped one
    q, why = joint_target(robot, [2.0, 0.0, 0.4], robot.home)
    assert q is None and "no IK solution: unreachable" in why
    q, why = joint_target(robot, [math.nan, 0, 0], robot.home)
    assert q is None and "finite" in why


# ---------------------------------------------------------------------------- robot file limits
def test_robot_file_accel_and_jerk_keys(robot, tmp_path):
    import tomllib

    data = tomllib.loads(Path(robot.source).read_text())
    assert (robot.max_joint_accel == 10.0).all() and (robot.max_joint_jerk == 200.0).all()  # the defaults
    data["joints"]["max_accel_deg_s2"] = [300.0] * 6
    data["joints"]["max_jerk_deg_s3"] = [6000.0, 6000.0, 6000.0, 6000.0, 6000.0, 8000.0]
    r = Robot.from_dict(data, "r.toml")
    assert np.allclose(r.max_joint_accel, math.radians(300.0))
    # every joint planner uses them: a joint move and homing are slower with lower limits
    goal = np.array(r.home) + np.radians([30, 0, 0, 0, 0, 0])
    s = SCurve(math.radians(30), SCALE * r.max_joint_speed[0], r.max_joint_accel[0], r.max_joint_jerk[0])
    assert joint_move(r, r.home, goal, DT, "S", SCALE).profile.duration == pytest.approx(s.duration)
    src = OnlineSource(r, r.home, DT, SCALE)
    src.set_target(goal)
    assert src.duration_s == pytest.approx(s.duration, rel=1e-9)
    for bad, msg in (([0.0] + [300.0] * 5, "every value must be > 0"), ([300.0] * 5, "wrong length"),
                     ([math.inf] * 6, "not a finite number"), ([2e6] * 6, "at most")):
        data["joints"]["max_accel_deg_s2"] = bad
        with pytest.raises(RobotFileError, match=f"r.toml: key 'joints.max_accel_deg_s2': .*{msg}"):
            Robot.from_dict(data, "r.toml")


# ---------------------------------------------------------------------------- on the bench
@pytest.fixture(scope="module")
def streamed(tmp_path_factory):
    """The shipped scenario, run once on the default bench."""
    out = tmp_path_factory.mktemp("stream")
    res = run_file(SCENARIO, out_dir=out, log=None)
    assert res.ok, [s.failure_text() for s in res.steps]
    return load_recording(out / "recording.mf4")


def _cols(rec, fmt):
    return np.column_stack([rec.column(fmt.format(i)) for i in range(1, 7)])


def test_scenario_setpoint_continuous_and_arrival_as_ruckig_predicts(streamed, robot):
    rec = streamed
    q, qd = _cols(rec, "joint{}.q_set_rad"), _cols(rec, "joint{}.qd_set_rad_s")
    qdd, target = _cols(rec, "stream.joint{}.qdd_set_rad_s2"), _cols(rec, "stream.joint{}.target_rad")
    qdd = np.nan_to_num(qdd)  # NaN outside the stream steps: the setpoint at rest there
    _check_bounds(q, qd, qdd, robot)
    changes = [e.row for e in rec.events if e.label.startswith("stream: target [")]
    reached = [e.row - 1 for e in rec.events if e.label == "stream: target reached"]  # marked the row after
    assert len(changes) == 4 and len(reached) == 2
    # the streamed rows are the STREAM source's (its code derived from the enum, not written here)
    assert (rec.column("ctl.source")[changes] == list(Source).index(Source.STREAM)).all()
    # the second target of each step arrives mid-motion: the setpoint moves at that tick
    assert np.abs(qd[changes[1] - 1]).max() > 0.1 and np.abs(qd[changes[3] - 1]).max() > 0.1
    for k, arrive in ((changes[1], reached[0]), (changes[3], reached[1])):
        expect = _ruckig_duration(robot, q[k - 1], qd[k - 1], qdd[k - 1], target[k])
        assert abs((arrive - (k - 1)) * DT - expect) <= DT
        assert np.array_equal(q[arrive], target[k]) and not qd[arrive].any()
        assert not np.array_equal(q[arrive - 1], target[k])  # arrived at that row, not before
        # synchronised: every joint that moves arrives at that row (none is there a tick early)
        moved = np.abs(target[k] - q[k - 1]) > 1e-3
        assert moved.sum() >= 2 and (np.abs(q[arrive - 1] - target[k])[moved] > 0).all()
        assert f"(Ruckig: {expect:.6f} s)" in next(e.label for e in rec.events if e.row == k
                                                      and e.label.startswith("stream: target ["))


def test_plant_follows_the_stream_within_the_following_error_limit(streamed):
    err = np.abs(_cols(streamed, "joint{}.follow_err_rad"))
    limit = np.array(PositionLoopConfig().following_error_limit_rad)
    assert (err.max(axis=0) < limit).all() and err.max() > 0


def _stream_run(cfg: BenchConfig, refusals: bool):
    with Bench(cfg, stream=True) as b:
        b.power_on()
        assert b.run([Enable()]).ok
        b.retarget([-10, 5, 0, 0, 90, 0], after_s=0.3)
        if refusals:
            with pytest.raises(StreamError, match="joint 2 target 95.00 deg is outside"):
                b.retarget([0, 95, 0, 0, 90, 0], after_s=0.1)
            with pytest.raises(StreamError, match="finite"):
                b.retarget([0, math.nan, 0, 0, 90, 0], after_s=0.2)
            with pytest.raises(StreamError, match="no IK solution: unreachable"):
                b.retarget(to_xyz_m=[2.0, 0.0, 0.5], after_s=0.25)
        res = b.run([Stream([{"at_s": 0.0, "to_deg": [30, 0, 0, 0, 90, 0]}], settle_s=0.1)])
        assert res.ok, res.message
        return b.recorder, [e for e in b.recorder.events if e.label.startswith("stream")]


def test_refused_targets_change_nothing_and_are_events():
    ref, ref_events = _stream_run(BenchConfig(), False)
    rec, events = _stream_run(BenchConfig(), True)
    for name in ("joint{}.q_set_rad", "joint{}.qd_set_rad_s", "joint{}.q_rad"):
        assert np.array_equal(_cols(ref, name), _cols(rec, name))
    refused = [e.label for e in events if "refused" in e.label]
    assert len(refused) == 3 and {e.label for e in ref_events} <= {e.label for e in events}
    assert any("outside" in r for r in refused) and any("finite" in r for r in refused)
    assert any("no IK solution" in r for r in refused)


def test_cia402_cabinet_follows_the_stream(cabinet_config):
    rec, events = _stream_run(cabinet_config(bus=BUS_CSV), False)
    err = np.abs(_cols(rec, "joint{}.follow_err_rad"))
    assert (err.max(axis=0) < np.array(PositionLoopConfig().following_error_limit_rad)).all()
    assert sum(e.label == "stream: target reached" for e in events) == 1


def test_stream_parameters_retarget_while_streaming():
    with Bench(BenchConfig(), stream=True) as b:
        b.power_on()
        with pytest.raises(ParamError, match="no streamed motion is running"):
            b.params.request("motion.stream.target_deg.j1", 10.0)
        with pytest.raises(ParamError, match="outside"):
            b.params.request("motion.stream.target_deg.j2", 95.0)
        step = Stream([{"at_s": 0.0, "to_deg": [20, 0, 0, 0, 90, 0]}], hold_s=0.6)

        done = {}  # a person at the parameter panel, 0.2 s into the stream

        def poll(bench, orig=step.poll):
            if bench.stream.source is not None and "set" not in done and bench.slot >= step._s0 + 200:
                bench.params.request("motion.stream.target_deg.j1", -15.0)
                bench.params.request("motion.stream.target_xyz_m.z", 0.5)
                done["set"] = bench.tick
            return orig(bench)
        step.poll = lambda bench: poll(bench)
        assert b.run([Enable(), step]).ok
        labels = [e.label for e in b.recorder.events]
        assert "param motion.stream.target_deg.j1 20 → -15" in labels
        changes = [lb for lb in labels if lb.startswith("stream: target [")]
        assert len(changes) == 3 and changes[1].startswith("stream: target [-15.000, 0.000")
        from controller.kinematics import fk

        q_end = _cols(b.recorder, "joint{}.q_set_rad")[-1]
        assert fk(default_robot(), q_end)[2, 3] == pytest.approx(0.5, abs=1e-9)
        assert math.degrees(q_end[0]) == pytest.approx(-15.0, abs=1e-6)


def test_scenario_stream_step_is_checked_before_the_bench_starts():
    base = {"steps": [{"do": "enable"}, {"do": "stream", "targets": [{"at_s": 0.0, "to_deg": [0] * 6}]}]}
    scenario_from_dict(base)
    for targets, key in (([{"at_s": 0.0, "to_deg": [0] * 5}], "targets[0].to_deg"),
                         ([{"at_s": 0.5, "to_deg": [0] * 6}, {"at_s": 0.1, "to_deg": [0] * 6}], "targets[1].at_s"),
                         ([{"at_s": 0.0, "to_xyz_m": [0, 0, 0]}], "targets[0].to_deg"),
                         ([{"at_s": -1.0, "to_deg": [0] * 6}], "targets[0].at_s"),
                         ([{"at_s": 0.0, "to_deg": [0] * 6, "speed": 1}], "targets[0].speed"),
                         ([], "targets")):
        data = {"steps": [{"do": "stream", "targets": targets}]}
        with pytest.raises(ScenarioError, match=re.escape(f"<dict>: key 'steps[0].{key}'")):
            scenario_from_dict(data)
    from hil.scenario import ScenarioRunner

    sc = scenario_from_dict({"steps": [{"do": "enable"},
                                       {"do": "stream", "targets": [{"at_s": 0.0, "to_deg": [0, 95, 0, 0, 0, 0]}]}]})
    with pytest.raises(ScenarioError, match=r"steps\[1\]\.targets\[0\]\.to_deg': outside the joint limits"):
        ScenarioRunner(sc, log=None).run()


@pytest.mark.hil_stream
def test_hil_bench_retarget_mid_motion(hil_bench):
    hil_bench.enable()
    hil_bench.retarget([-20, 0, 10, 0, 90, 0], after_s=0.3)
    step = hil_bench.stream(targets=[{"at_s": 0.0, "to_deg": [25, 0, 0, 0, 90, 0]}], settle_s=0.1,
                            expect={"tracking_error_max_rad": 0.01})
    target = hil_bench.column("stream.joint1.target_rad", step)
    assert math.degrees(np.nanmax(target)) == pytest.approx(25.0) and math.degrees(np.nanmin(target)) == pytest.approx(-20.0)


def test_quick_stop_target_on_the_bench_is_jerk_limited_from_the_moving_state(robot):
    with Bench(BenchConfig(), stream=True) as b:
        b.power_on()
        res = b.run([Enable(), Stream([{"at_s": 0.0, "to_deg": [40, -10, 20, 0, 90, 0]},
                                       {"at_s": 0.25, "stop": True},
                                       {"at_s": 0.3, "to_deg": [0, 0, 0, 0, 90, 0]}], settle_s=0.1)])
        assert res.ok, res.message
        rec = b.recorder
        events = list(rec.events)
    q, qd = _cols(rec, "joint{}.q_set_rad"), _cols(rec, "joint{}.qd_set_rad_s")
    qdd = np.nan_to_num(_cols(rec, "stream.joint{}.qdd_set_rad_s2"))
    _check_bounds(q, qd, qdd, robot)
    [k] = [e.row for e in events if e.label == "stream: quick stop"]
    assert any(e.label == "stream: target refused: the streamed motion is stopping" for e in events)
    vmax, amax, jmax = _limits(robot)
    inp = InputParameter(6)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position, inp.current_velocity, inp.current_acceleration = list(q[k - 1]), list(qd[k - 1]), list(qdd[k - 1])
    inp.target_velocity = inp.target_acceleration = [0.0] * 6
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = list(vmax), list(amax), list(jmax)
    inp.synchronization = Synchronization.Phase
    traj = Trajectory(6)
    Ruckig(6).calculate(inp, traj)
    moving = np.abs(qd[k:]).max(axis=1) > 0
    rest = k + int(np.argmin(moving))  # the first row at rest after the stop
    assert np.abs(qd[k - 1]).max() > 0.5 and abs((rest - (k - 1)) * DT - traj.duration) <= DT
    assert np.allclose(q[rest], traj.at_time(traj.duration)[0], atol=1e-9)
    assert (q[rest:] == q[rest]).all()  # and stays there


def test_robot_hil_param_set_drags_the_streamed_robot(capsys):
    """`robot-hil param set motion.stream.target_deg.j1 -15` from another "process" (a thread
    through the parameter server) while a stream holds: the target changes at a tick boundary."""
    import threading

    from hil.cli import main
    from hil.param_server import ParamServer

    with Bench(BenchConfig(), stream=True) as b:
        b.power_on()
        server = ParamServer(b.params).start()
        out: dict = {}

        def person():
            while b.stream.source is None:
                threading.Event().wait(0.01)
            out["set"] = main(["param", "--port", str(server.port), "set", "motion.stream.target_deg.j1", "-15"])
            out["bad"] = main(["param", "--port", str(server.port), "set", "motion.stream.target_deg.j2", "95"])
            while b.params.pending:
                threading.Event().wait(0.01)
            b.retarget(stop=True, after_s=1.0)  # ends the stream well before its hold

        th = threading.Thread(target=person)
        try:
            th.start()
            res = b.run([Enable(), Stream([{"at_s": 0.0, "to_deg": [10, 0, 0, 0, 90, 0]}], hold_s=20.0)])
            th.join()
        finally:
            server.stop()
        labels = [e.label for e in b.recorder.events]
    assert res.ok, res.message
    assert (out["set"], out["bad"]) == (0, 2) and "95 deg is outside" in capsys.readouterr().err
    assert "param motion.stream.target_deg.j1 10 → -15" in labels
    assert any(lb.startswith("stream: target [-15.000, 0.000, 0.000, 0.000, 90.000, 0.000] deg") for lb in labels)


def test_cartesian_stream_refuses_a_target_without_ik_when_it_is_due(robot):
    from controller.kinematics import fk

    def run(bad: bool):
        targets = [{"at_s": 0.0, "to_xyz_m": [0.30, 0.10, 0.40]}]
        if bad:
            targets.append({"at_s": 0.2, "to_xyz_m": [2.0, 0.0, 0.5]})  # outside the workspace
        with Bench(BenchConfig(), stream=True) as b:
            b.power_on()
            assert b.run([Enable(), Stream(targets, space="cartesian", settle_s=0.05)]).ok
            return _cols(b.recorder, "joint{}.q_set_rad"), [e.label for e in b.recorder.events]
    q_ref, _ = run(False)
    q, labels = run(True)
    assert np.array_equal(q, q_ref)
    assert any(lb.startswith("stream: target refused: cartesian target [2.0000, 0.0000, 0.5000] m has no IK "
                             "solution: unreachable") for lb in labels)
    pose = fk(robot, q[-1])
    assert np.allclose(pose[:3, 3], [0.30, 0.10, 0.40], atol=1e-9)


def test_stream_parameters_are_registered_on_the_objects_given_without_a_bench(robot):
    """hil.params registers motion.stream.* on any object with the Streamed protocol: a write is
    validated at once (refused while no stream runs), applied at the tick boundary as a retarget
    of that one coordinate, a refused retarget is the write's refusal event."""
    from controller.kinematics import fk
    from controller.task import Controller
    from hil.params import PARAM_NAMES, STREAM_PARAM_NAMES, bench_params
    from hil.signals import bench_registry

    class Rec:  # what record.signals needs of a recorder
        registry = bench_registry(extras=True)
        started = False
        selection = None

    class Streamed:  # what motion.stream.* needs of a streamed motion
        running = False
        q = np.radians([10.0, 0, 0, 0, 90, 0])
        writes: list = []

        def target_q(self):
            return self.q

        def target_xyz(self):
            return fk(robot, self.q)[:3, 3]

        def write(self, **target):
            if target.get("to_deg") is not None and target["to_deg"][1] > 50:
                raise StreamError("retarget: joint 2 is not allowed there")
            self.writes.append(target)

    stream = Streamed()
    reg = bench_params(Controller(robot, DT), robot, Rec(), stream)
    assert set(reg.names()) == set(PARAM_NAMES) and set(STREAM_PARAM_NAMES) <= set(reg.names())
    assert reg.get("motion.stream.target_deg.j1") == pytest.approx(10.0)
    assert reg.get("motion.stream.target_xyz_m.z") == pytest.approx(fk(robot, stream.q)[2, 3])
    with pytest.raises(ParamError, match="no streamed motion is running"):
        reg.request("motion.stream.target_deg.j1", 20.0)
    stream.running = True
    reg.request("motion.stream.target_deg.j1", 20.0)
    reg.request("motion.stream.target_deg.j2", 60.0)
    reg.request("motion.stream.target_xyz_m.x", 0.3)
    assert not stream.writes  # queued only
    events: list = []
    reg.apply_pending(3, lambda tick, text: events.append((tick, text)))
    assert np.allclose(stream.writes[0]["to_deg"], [20, 0, 0, 0, 90, 0])
    xyz = fk(robot, stream.q)[:3, 3]
    assert np.allclose(stream.writes[1]["to_xyz_m"], [0.3, xyz[1], xyz[2]]) and len(stream.writes) == 2
    assert events[0] == (3, "param motion.stream.target_deg.j1 10 → 20")
    assert events[1][1].startswith("param motion.stream.target_deg.j2 refused:") and "not allowed" in events[1][1]
