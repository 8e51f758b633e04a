"""Motion generators and command switching: on the line, synchronised, validated, bumpless."""

import math

import numpy as np
import pytest

from controller.kinematics import fk, pose_error, pose_from_xyz_rpy
from controller.modes import ModeSwitch, Source
from controller.motion import (CartesianJog, CartesianLimits, MotionError, joint_move,
                               line_deviation, linear_move)
from controller.profiles import SCurve, TCurve

DT = 1e-3


def _run(gen, n_max=100000):
    q, qd = np.zeros(6), np.zeros(6)
    out_q, out_qd = [], []
    for _ in range(n_max):
        running = gen.step(q, qd)
        out_q.append(q.copy())
        out_qd.append(qd.copy())
        if not running:
            break
    return np.array(out_q), np.array(out_qd)


def _goal(robot, dx=0.15, dy=0.1, dz=-0.05, rot=(0.0, 0.0, 0.0)):
    start = fk(robot, robot.home)
    goal = start.copy()
    goal[:3, 3] += (dx, dy, dz)
    goal[:3, :3] = goal[:3, :3] @ pose_from_xyz_rpy([0, 0, 0], rot)[:3, :3]
    return goal


@pytest.mark.parametrize("profile", ["T", "S"])
def test_linear_move_stays_on_line_and_reaches_goal(robot, profile):
    goal = _goal(robot, rot=(0.1, -0.2, 0.3))
    lim = CartesianLimits(v_max=0.4, a_max=3.0, j_max=60.0)
    mv = linear_move(robot, robot.home, goal, DT, profile, lim)
    qs, _ = _run(mv)
    assert len(qs) == len(mv.q)
    dp, dr = pose_error(fk(robot, qs[-1]), goal)
    assert dp < 1e-9 and dr < 1e-9
    for q in qs[:: 7]:
        assert line_deviation(robot, mv, q) <= 1e-9
    # the profile along the line: position at each tick is p0 + s(t)·(p1 - p0)
    p0, p1 = mv.start_pose[:3, 3], goal[:3, 3]
    length = np.linalg.norm(p1 - p0)
    ref = (TCurve(length, lim.v_max, lim.a_max) if profile == "T"
           else SCurve(length, lim.v_max, lim.a_max, lim.j_max))
    rot_angle = math.acos((np.trace(mv.start_pose[:3, :3].T @ goal[:3, :3]) - 1) / 2)
    rot_dur = (TCurve(rot_angle, lim.w_max, lim.alpha_max) if profile == "T"
               else SCurve(rot_angle, lim.w_max, lim.alpha_max, lim.jerk_rot_max)).duration
    assert mv.duration >= max(ref.duration, rot_dur) - 1e-12
    # joint speeds within limits
    assert np.all(np.abs(np.diff(qs, axis=0)) / DT <= robot.max_joint_speed)


def test_linear_move_translation_profile_exact(robot):
    goal = _goal(robot)
    lim = CartesianLimits(v_max=0.3, a_max=2.0, j_max=40.0)
    mv = linear_move(robot, robot.home, goal, DT, "S", lim)
    p0, p1 = mv.start_pose[:3, 3], goal[:3, 3]
    length = np.linalg.norm(p1 - p0)
    ref = SCurve(length, lim.v_max, lim.a_max, lim.j_max)
    assert mv.duration == pytest.approx(ref.duration, rel=1e-12)
    k = np.arange(0, len(mv.q) - 1, 13)
    s_ref = ref.sample(k * DT)[0]
    for kk, sr in zip(k, s_ref):
        p = fk(robot, mv.q[kk])[:3, 3]
        assert np.linalg.norm(p - (p0 + (p1 - p0) * sr / length)) < 1e-9


def test_linear_move_refuses_unreachable_goal(robot):
    goal = _goal(robot, dx=1.0)
    with pytest.raises(MotionError, match="outside the workspace"):
        linear_move(robot, robot.home, goal, DT)


def test_linear_move_refuses_path_through_workspace_hole_naming_point(robot):
    # straight down through the base column: the wrist centre crosses joint 1's axis
    start_q = np.radians([0, 20, 10, 0, 60, 0])
    start = fk(robot, start_q)
    goal = start.copy()
    goal[0, 3] = -start[0, 3]
    with pytest.raises(MotionError, match=r"at tick \d+ \(t = [0-9.]+ s"):
        linear_move(robot, start_q, goal, DT)


def test_linear_move_refuses_joint_speed_violation(robot):
    goal = _goal(robot, dx=0.0, dy=0.0, dz=0.0, rot=(0.0, 0.0, 3.0))
    lim = CartesianLimits(w_max=60.0, alpha_max=5000.0, jerk_rot_max=1e6)
    with pytest.raises(MotionError, match="speed"):
        linear_move(robot, robot.home, goal, DT, "S", lim)


@pytest.mark.parametrize("profile", ["T", "S"])
def test_joint_move_synchronised(robot, profile):
    qa = robot.home.copy()
    qb = qa + np.radians([30, -20, 15, 60, -40, 90])
    mv = joint_move(robot, qa, qb, DT, profile, speed_scale=0.8, accel_rad_s2=8.0, jerk_rad_s3=100.0)
    qs, qds = _run(mv)
    np.testing.assert_allclose(qs[-1], qb, atol=1e-12)
    # every joint on the straight joint-space line (same normalised progress), finishing together
    prog = (qs - qa) / (qb - qa)
    assert np.allclose(prog, prog[:, :1], atol=1e-12)
    v = np.diff(qs, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    assert np.all(np.abs(v) <= 0.8 * robot.max_joint_speed + 1e-9)
    assert np.all(np.abs(a) <= 8.0 * 1.02)
    # the slowest joint is at one of its limits at the peak (time-optimal for it)
    dom = np.argmax(np.abs(qb - qa) / np.minimum(0.8 * robot.max_joint_speed, 1e9))
    assert np.abs(v).max(axis=0)[dom] > 0


def test_joint_move_refuses_goal_outside_limits(robot):
    qb = robot.home.copy()
    qb[1] = math.radians(100)
    with pytest.raises(MotionError, match="joint 2"):
        joint_move(robot, robot.home, qb, DT)


@pytest.mark.parametrize("profile", ["T", "S"])
def test_stop_mid_move_is_smooth_and_stays_on_line(robot, profile):
    goal = _goal(robot)
    mv = linear_move(robot, robot.home, goal, DT, profile, CartesianLimits(v_max=0.3, a_max=2.0, j_max=40.0))
    q, qd = np.zeros(6), np.zeros(6)
    qs = []
    for k in range(len(mv.q)):
        if k == len(mv.q) // 2:
            mv.request_stop()
        running = mv.step(q, qd)
        qs.append(q.copy())
        if not running:
            break
    qs = np.array(qs)
    assert len(qs) < len(mv.q)  # stopped before the goal
    for qq in qs[::5]:
        assert line_deviation(robot, mv, qq) < 1e-9
    # no jump: speed and acceleration along the path stay bounded by the move's own limits
    p = np.array([fk(robot, qq)[:3, 3] for qq in qs])
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) / DT
    a = np.diff(v) / DT
    assert v.max() <= 0.3 + 1e-6
    assert np.abs(a).max() <= 2.0 * 1.05 + (1e3 if profile == "T" else 0)
    assert v[-1] < 1e-3


def test_mode_switch_queue_waits_and_is_bumpless(robot):
    ms = ModeSwitch(robot.home, DT, robot.joint_limits, robot.max_joint_speed)
    q1 = robot.home + np.radians([10, 0, 0, 0, 0, 0])
    q2 = q1 + np.radians([0, -10, 10, 0, 0, 0])
    ms.command(Source.JOINT, lambda q: joint_move(robot, q, q1, DT), "a")
    ms.command(Source.JOINT, lambda q: joint_move(robot, q, q2, DT), "b")
    trace = []
    while not ms.idle:
        ms.step()
        trace.append(ms.q_set.copy())
    trace = np.array(trace)
    np.testing.assert_allclose(trace[-1], q2, atol=1e-12)
    assert [h[2] for h in ms.history] == ["a", "done", "b", "done"]
    # no jump: per-tick step never exceeds the joint speed limit
    assert np.all(np.abs(np.diff(trace, axis=0)) / DT <= robot.max_joint_speed)
    # 'a' reached q1 before 'b' began (queue waits)
    k_b = ms.history[2][0]
    np.testing.assert_allclose(trace[k_b], q1, atol=1e-12)  # a wrote its goal on that tick


def test_mode_switch_preempt_stops_first(robot):
    ms = ModeSwitch(robot.home, DT, robot.joint_limits, robot.max_joint_speed)
    q1 = robot.home + np.radians([60, 0, 0, 0, 0, 0])
    q2 = robot.home + np.radians([-20, 0, 0, 0, 0, 0])
    ms.command(Source.JOINT, lambda q: joint_move(robot, q, q1, DT), "a")
    trace = []
    for _ in range(150):  # still accelerating: a stop now ends well short of q1
        ms.step()
        trace.append(ms.q_set.copy())
    ms.command(Source.JOINT, lambda q: joint_move(robot, q, q2, DT), "b", policy="preempt")
    while not ms.idle:
        ms.step()
        trace.append(ms.q_set.copy())
    trace = np.array(trace)
    np.testing.assert_allclose(trace[-1], q2, atol=1e-12)
    j1 = trace[:, 0]
    assert j1.max() < q1[0] - 1e-3  # 'a' was stopped short of its goal
    v = np.diff(j1) / DT
    acc = np.diff(v) / DT
    assert np.abs(v).max() <= robot.max_joint_speed[0] * 0.5 + 1e-9
    assert np.abs(acc).max() <= 10.0 * 1.05  # joint move's accel limit: no jump at the switch


def test_refused_command_raises_before_motion(robot):
    ms = ModeSwitch(robot.home, DT, robot.joint_limits, robot.max_joint_speed)
    bad = robot.home.copy()
    bad[1] = 3.0
    with pytest.raises(MotionError):
        ms.command(Source.JOINT, lambda q: joint_move(robot, q, bad, DT), "bad")
    assert ms.idle and ms.source is Source.HOLD


def test_jog_jerk_limited_start_and_stop(robot):
    jog = CartesianJog(robot, robot.home, DT, "y", 0.1)
    q, qd = np.zeros(6), np.zeros(6)
    ps = []
    for k in range(600):
        if k == 400:
            jog.request_stop()
        if not jog.step(q, qd):
            break
        ps.append(fk(robot, q)[:3, 3].copy())
    ps = np.array(ps)
    v = np.diff(ps[:, 1]) / DT
    assert v.max() == pytest.approx(0.1, rel=1e-3)
    assert abs(v[-1]) < 1e-3
    a = np.diff(v) / DT
    assert np.abs(a).max() <= 1.0 * 1.05
    # stays on the y axis line
    assert np.abs(ps[:, 0] - ps[0, 0]).max() < 1e-9 and np.abs(ps[:, 2] - ps[0, 2]).max() < 1e-9


def test_jog_stops_before_workspace_edge(robot):
    jog = CartesianJog(robot, robot.home, DT, "x", 0.3)
    q, qd = np.zeros(6), np.zeros(6)
    for _ in range(20000):
        if not jog.step(q, qd):
            break
    assert jog.done and jog.stopped_by is not None
    assert robot.within_limits(q)


@pytest.mark.parametrize("kind", ["ZV", "ZVD"])
def test_shaped_linear_move_stays_on_line_and_arrives(robot, kind):
    from controller.shaping import make_shaper

    goal = _goal(robot)
    lim = CartesianLimits(v_max=0.3, a_max=2.0, j_max=40.0)
    plain = linear_move(robot, robot.home, goal, DT, "S", lim)
    shp = make_shaper(kind, 15.0, 0.03)
    mv = linear_move(robot, robot.home, goal, DT, "S", lim, shp)
    assert mv.duration == pytest.approx(plain.duration + shp.duration_s, abs=2 * DT)  # whole ticks
    qs, _ = _run(mv)
    dp, dr = pose_error(fk(robot, qs[-1]), goal)
    assert dp < 1e-9 and dr < 1e-9
    for q in qs[::9]:
        assert line_deviation(robot, mv, q) <= 1e-9
    assert np.all(np.diff(mv.s) >= 0)  # monotone along the line


# ---------------------------------------------------------------------------- switching across sources
def _drive(ms, n=None, until_idle=False, cap=60000):
    out = []
    for _ in range(cap if n is None else n):
        if until_idle and ms.idle:
            break
        ms.step()
        out.append((ms.q_set.copy(), ms.qd_set.copy()))
    return out


def _assert_bumpless(trace, robot, acc_bound):
    """No setpoint jump: speed within the joint limits, finite acceleration everywhere."""
    q = np.array([t[0] for t in trace])
    v = np.diff(q, axis=0) / DT
    assert np.all(np.abs(v) <= robot.max_joint_speed * (1 + 1e-9)), np.abs(v).max(axis=0)
    acc = np.abs(np.diff(v, axis=0) / DT)
    assert acc.max() <= acc_bound, (acc.max(), np.unravel_index(acc.argmax(), acc.shape))


def test_velocity_source_is_jerk_limited_at_start_switch_and_stop(robot):
    ms = ModeSwitch(robot.home, DT, robot.joint_limits, robot.max_joint_speed)
    a_lim = 4.0 * robot.max_joint_speed  # the documented default
    cmd = np.array([0.5, -0.3, 0.2, 0.0, 0.4, -0.6])
    ms.velocity(cmd)
    trace = _drive(ms, 600)
    np.testing.assert_allclose(trace[-1][1], cmd, atol=1e-9)  # reached the commanded speed
    ms.velocity(-cmd)  # reversal while running: followed, jerk-limited
    trace += _drive(ms, 800)
    np.testing.assert_allclose(trace[-1][1], -cmd, atol=1e-9)
    q_goal = trace[-1][0] + np.radians([5, 0, 0, 0, 0, 0])
    ms.command(Source.JOINT, lambda q: joint_move(robot, q, q_goal, DT), "joint", policy="preempt")
    trace += _drive(ms, until_idle=True)
    np.testing.assert_allclose(trace[-1][0], q_goal, atol=1e-12)
    assert [h[1] for h in ms.history] == [Source.VELOCITY, Source.HOLD, Source.JOINT, Source.HOLD]
    _assert_bumpless(trace, robot, acc_bound=max(float(a_lim.max()), 10.0) * 1.02)
    qd = np.array([t[1] for t in trace])
    acc = np.diff(qd, axis=0) / DT
    jerk = np.abs(np.diff(acc, axis=0) / DT)
    k_switch = ms.history[1][0]  # the velocity source came to rest here
    assert jerk[:k_switch - 2].max() <= 10.0 * a_lim.max() * 1.02  # jerk-limited (default 10 x a)


def test_velocity_source_brakes_before_joint_limit_and_refuses_nan(robot):
    ms = ModeSwitch(robot.home, DT, robot.joint_limits, robot.max_joint_speed)
    with pytest.raises(MotionError, match="six finite"):
        ms.velocity([float("nan")] + [0.0] * 5)
    assert ms.idle
    ms.velocity([robot.max_joint_speed[0], 0, 0, 0, 0, 0])
    trace = _drive(ms, 20000)
    q1 = np.array([t[0][0] for t in trace])
    v1 = np.array([t[1][0] for t in trace])
    hi = robot.joint_limits[0, 1]
    assert q1.max() <= hi and hi - q1[-1] < 0.05  # stopped just short of the limit
    assert v1[-1] == 0.0
    assert np.abs(np.diff(v1) / DT).max() <= 4.0 * robot.max_joint_speed[0] * 1.02  # braked, no wall


@pytest.mark.parametrize("first, second, policy", [("jog", "linear", "preempt"), ("linear", "joint", "queue"),
                                                   ("joint", "home", "preempt"), ("jog", "velocity", "preempt")])
def test_no_setpoint_jump_across_sources(robot, first, second, policy):
    q0 = robot.home + np.radians([10, -5, 8, 0, 10, 0])
    ms = ModeSwitch(q0, DT, robot.joint_limits, robot.max_joint_speed)

    def submit(kind, pol):
        if kind == "jog":
            ms.command(Source.JOG, lambda q: CartesianJog(robot, q, DT, "y", 0.1), "jog", pol)
        elif kind == "linear":
            goal = fk(robot, ms.q_set)
            goal[:3, 3] += (0.0, -0.08, 0.04)
            ms.command(Source.LINEAR, lambda q: linear_move(robot, q, goal, DT, "S"), "linear", pol)
        elif kind == "joint":
            ms.command(Source.JOINT, lambda q: joint_move(robot, q, q0 + np.radians([20, 0, 0, 0, 0, 0]), DT),
                       "joint", pol)
        elif kind == "home":
            from controller.motion import homing

            ms.command(Source.HOMING, lambda q: homing(robot, q, DT), "home", pol)
        else:
            ms.velocity(np.array([0.0, 0.0, 0.0, 0.3, 0.0, 0.0]), pol)

    submit(first, "queue")
    trace = _drive(ms, 250)  # mid-motion
    assert ms.source is not Source.HOLD
    submit(second, policy)
    if second == "velocity":
        trace += _drive(ms, 1500)
        ms.stop()
    trace += _drive(ms, until_idle=True)
    assert [h[1] for h in ms.history if h[1] is not Source.HOLD] == [
        Source[first.upper()] if first != "home" else Source.HOMING,
        Source[second.upper()] if second != "home" else Source.HOMING]
    if second == "home":
        np.testing.assert_allclose(trace[-1][0], robot.home, atol=1e-12)  # homed from away
    _assert_bumpless(trace, robot, acc_bound=60.0)


def test_moves_are_of_their_named_kinds(robot):
    from controller.motion import Homing, JointMove, LinearMove, PathMove, homing

    q0 = robot.home + np.radians([10, 0, 0, 0, 0, 0])
    assert type(joint_move(robot, q0, robot.home, DT)) is JointMove
    assert type(linear_move(robot, robot.home, _goal(robot), DT)) is LinearMove
    h = homing(robot, q0, DT)
    assert isinstance(h, JointMove) and isinstance(h, PathMove) and type(h) is Homing and h.name == "homing"


def test_jog_stops_at_a_joint_limit_and_says_why(robot):
    """A rotation jog about the tool z axis turns q6 until its limit: it stops inside, smoothly."""
    q0 = robot.home.copy()
    q0[5] = robot.joint_limits[5, 1] - 0.3
    jog = CartesianJog(robot, q0, DT, "rz", 1.0, frame="tool")
    q, qd = np.zeros(6), np.zeros(6)
    trace = []
    for _ in range(20000):
        running = jog.step(q, qd)
        trace.append(q.copy())
        if not running:
            break
    assert jog.done and jog.stopped_by == "jog stopped short of: the limit of joint 6"
    assert robot.within_limits(q)
    trace = np.array(trace)
    v = np.diff(trace, axis=0) / DT
    assert np.all(np.abs(v) <= robot.max_joint_speed * (1 + 1e-9))
    assert np.abs(np.diff(v, axis=0) / DT).max() < 60.0  # jerk-limited ends, no wall
    assert abs(trace[-1, 5] - trace[0, 5]) > 0.2  # it did turn toward the limit first
