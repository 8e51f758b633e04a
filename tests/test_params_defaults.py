"""Bench defaults as tunable parameters (hil.params): a write changes what the next step that
does not name its own value does — compared with the plan computed independently with the same
values — a bad write is refused and changes nothing, every change is an event in the MF4."""

from __future__ import annotations

import numpy as np
import pytest

from controller.kinematics import fk
from controller.motion import CartesianLimits, homing, joint_move, linear_move
from controller.shaping import make_shaper
from hil.bench import Bench
from hil.bench_config import BenchConfig
from hil.steps import Enable, Home, MoveJoint, MoveLinear, Wait
from hil.faults import PARAMETERS
from hil.params import FAULT_PARAMS, ParamError, motion_bounds
from hil.recorder import load_recording

BY = np.radians([20, -5, 5, 0, 0, 10])
FAR = np.radians([120, -30, 30, 0, 0, 90])  # long enough for the speed limit to matter


def _q_set(bench, label):
    """The recorded joint setpoints (rad) over the ticks of step ``label``."""
    [(first, last)] = [(f, e) for name, f, e in bench.step_ticks if name == label]
    rec = np.column_stack([bench.recorder.column(f"joint{j}.q_set_rad") for j in range(1, 7)])
    return rec[first:last + 1]


def _run(writes, steps, tmp_path=None):
    """Power on, queue ``writes`` (applied at the first tick), run ``steps`` after an enable."""
    bench = Bench(BenchConfig())
    bench.open()
    try:
        if tmp_path is not None:
            bench.record_to(tmp_path, "recording")
        bench.power_on()
        q0 = bench.controller.q_set.copy()
        for name, value in writes:
            bench.params.request(name, value)
        res = bench.run([Enable(), *steps, Wait(0.02)])
        assert res.ok, res.message
    finally:
        bench.close()
    return bench, q0


def _By(by, **kw):
    """A joint move by ``by`` (rad) from wherever it starts (known when it is planned)."""
    return MoveJoint(by_deg=tuple(np.degrees(by)), **kw)


def test_joint_speed_scale_default_is_what_the_next_move_plans():
    bench, q0 = _run([("motion.joint.speed_scale", 0.3)], [_By(FAR)])
    plan = joint_move(bench.robot, q0, q0 + FAR, bench.period_s, "S", 0.3)
    np.testing.assert_allclose(_q_set(bench, "move_joint"), plan.q, rtol=0, atol=1e-12)
    old = joint_move(bench.robot, q0, q0 + FAR, bench.period_s, "S", 0.5)  # the old default differs
    assert len(old.q) < len(plan.q)
    assert [(n, o, v) for _, n, o, v in bench.params.changes] == [("motion.joint.speed_scale", 0.5, 0.3)]


def test_home_speed_scale_default():
    bench, q0 = _run([("motion.home.speed_scale", 0.5)], [_By(FAR, speed_scale=1.0), Home()])
    plan = homing(bench.robot, q0 + FAR, bench.period_s, "S", 0.5)
    np.testing.assert_allclose(_q_set(bench, "home"), plan.q, rtol=0, atol=1e-12)
    assert len(homing(bench.robot, q0 + FAR, bench.period_s, "S", 0.25).q) > len(plan.q)


def test_cartesian_limit_defaults_shape_the_next_line_move_and_are_events(tmp_path):
    writes = [("motion.cartesian.v_max_mps", 0.2), ("motion.cartesian.a_max_mps2", 1.0),
              ("motion.cartesian.j_max_mps3", 10.0)]

    bench, q0 = _run(writes, [MoveLinear(by_xyz_m=(0.15, 0.05, -0.05))], tmp_path)
    goal = fk(bench.robot, q0)
    goal[:3, 3] += [0.15, 0.05, -0.05]
    plan = linear_move(bench.robot, q0, goal, bench.period_s, "S",
                       CartesianLimits(v_max=0.2, a_max=1.0, j_max=10.0))
    np.testing.assert_allclose(_q_set(bench, "move_linear"), plan.q, rtol=0, atol=1e-12)
    # the tool's speed along the line stays at the new limit (finite differences of fk)
    p = np.array([fk(bench.robot, q)[:3, 3] for q in plan.q])
    v = np.linalg.norm(np.diff(p, axis=0), axis=1) / bench.period_s
    assert 0.19 < v.max() <= 0.2 + 1e-6
    labels = [e.label for e in load_recording(tmp_path / "recording.mf4").events]
    for (name, new), old in zip(writes, (0.5, 2.0, 40.0)):
        assert f"param {name} {old:g} → {new:g}" in labels


def test_shaper_default_tuning_and_a_shaper_without_any_frequency_is_refused():
    bench, q0 = _run([("shaper.hz", 6.0), ("shaper.zeta", 0.1)], [_By(BY, shaper="ZVD")])
    plan = joint_move(bench.robot, q0, q0 + BY, bench.period_s, "S", 0.5,
                      shaper=make_shaper("ZVD", 6.0, 0.1))
    np.testing.assert_allclose(_q_set(bench, "move_joint"), plan.q, rtol=0, atol=1e-12)
    # no frequency named and no default (shaper.hz 0): the move is refused, nothing moves
    with Bench(BenchConfig()) as b2:
        b2.power_on()
        q_start = b2.controller.q_set.copy()
        res = b2.run([Enable(), MoveJoint(q_goal=q_start + BY, shaper="ZV")])
        assert not res.ok and "shaper_hz is required" in res.message
        np.testing.assert_array_equal(b2.recorder.column("joint1.q_set_rad"), q_start[0])


def test_jog_speed_default_in_a_scenario(tmp_path):
    from hil.scenario import ScenarioRunner, scenario_from_dict

    sc = scenario_from_dict({"steps": [
        {"do": "enable"}, {"do": "set_param", "name": "jog.speed_mps", "value": 0.08},
        {"do": "jog", "axis": "y", "seconds": 0.6, "label": "jog"}]}, "jog.scenario.toml")
    runner = ScenarioRunner(sc, out_dir=tmp_path, log=None)
    res = runner.run()
    assert res.ok, [s.failure_text() for s in res.steps if not s.ok]
    bench = runner.bench
    q = _q_set(bench, "jog")
    p = np.array([fk(bench.robot, qi)[:3, 3] for qi in q])
    v = np.diff(p, axis=0) / bench.period_s
    assert abs(v[:, 1].max() - 0.08) < 1e-6  # the jog's plateau is the new default speed
    assert np.abs(v[:, [0, 2]]).max() < 1e-6  # along y only
    labels = [e.label for e in load_recording(tmp_path / "recording.mf4").events]
    assert "param jog.speed_mps 0.05 → 0.08" in labels


def test_fault_defaults_apply_at_the_next_injection():
    with Bench(BenchConfig()) as bench:
        bench.power_on()
        bench.params.request("fault.encoder_glitch.counts", 7000)
        bench.params.request("fault.overrun_burst.stall_ms", 0.5)
        bench.params.apply_pending(bench.tick, bench.events.put)
        bench.inject("encoder_glitch", axis=2)
        bench.inject("overrun_burst")
        glitch, burst = bench.faults
        assert glitch.counts == 7000 and burst.stall_s == 0.5e-3
        bench.inject("encoder_glitch", axis=3, counts=-3)  # named: its own value
        assert bench.faults[-1].counts == -3
        # the faults' own checks refuse what the injection would refuse
        with pytest.raises(ParamError, match=r"must be a finite number in \(0, 1000\] ms"):
            bench.params.request("fault.overrun_burst.stall_ms", 0)
        with pytest.raises(ParamError, match="outside"):
            bench.params.request("fault.can_drop.axis", 7)
        with pytest.raises(ParamError, match="must be an integer"):
            bench.params.request("fault.can_delay.us", 1.5)
        assert bench.params.pending == 0


def test_fault_params_cover_every_numeric_default():
    numeric = {(f, k) for f, keys in PARAMETERS.items() for k, (d, _) in keys.items()
               if isinstance(d, (int, float)) and not isinstance(d, bool)}
    assert {(f, k) for f, k, _ in FAULT_PARAMS} == numeric


@pytest.mark.parametrize("name, value, why", [
    ("motion.joint.speed_scale", 1.2, "outside [0.01, 1]"),
    ("motion.joint.speed_scale", 0.0, "outside"),
    ("motion.cartesian.v_max_mps", 1e3, "outside"),
    ("motion.cartesian.a_max_mps2", "fast", "must be a number"),
    ("shaper.zeta", 1.0, "outside"),
    ("jog.speed_rad_s", -0.1, "outside"),
    ("motion.home.speed_scale", [0.5], "must be a number"),
])
def test_bad_default_writes_are_refused_and_nothing_changes(name, value, why):
    with Bench(BenchConfig()) as bench:
        before = bench.defaults
        with pytest.raises(ParamError, match=why.replace("[", r"\[")):
            bench.params.request(name, value)
        bench.params.apply_pending(bench.tick, bench.events.put)
        assert bench.defaults is before and bench.params.changes == []


class _Poke(MoveJoint):
    """A joint move by BY that tries ``writes`` half-way (while the robot moves)."""

    def __init__(self, writes, **kw):
        super().__init__(by_deg=tuple(np.degrees(BY)), **kw)
        self.writes, self.errors, self._polls = writes, [], 0

    def poll(self, bench):
        self._polls += 1
        if self._polls == 100:
            for name, value in self.writes:
                try:
                    bench.params.request(name, value)
                except ParamError as exc:
                    self.errors.append(str(exc))
        return super().poll(bench)


def test_refused_default_writes_during_a_run_move_nothing():
    bad = [("motion.joint.speed_scale", 1.5), ("motion.home.speed_scale", "x"),
           ("motion.cartesian.v_max_mps", 0.0), ("shaper.hz", 500.0), ("fault.can_delay.us", -1)]
    ref, _ = _run([], [_Poke([]), Home()])
    poke = _Poke(bad)
    bench, _ = _run([], [poke, Home()])
    assert len(poke.errors) == len(bad) and all(bad[i][0] in e for i, e in enumerate(poke.errors))
    assert bench.params.changes == [] and bench.params.pending == 0
    assert bench.recorder.ticks == ref.recorder.ticks
    for name in ("joint1.q_set_rad", "joint1.q_rad", "joint2.da_code"):
        np.testing.assert_array_equal(bench.recorder.column(name), ref.recorder.column(name))


def test_cartesian_bound_is_an_upper_bound_of_the_tool_speed():
    """motion_bounds' v / w against the tool speed of random joint velocities within the
    robot's speed limits at random poses (finite differences of fk)."""
    with Bench(BenchConfig()) as bench:
        robot = bench.robot
    b = motion_bounds(robot)
    rng = np.random.default_rng(3)
    lim, w = robot.joint_limits, robot.max_joint_speed
    dt, worst_v, worst_w = 1e-6, 0.0, 0.0
    for _ in range(300):
        q = rng.uniform(lim[:, 0], lim[:, 1])
        qd = w * rng.choice([-1.0, 1.0], 6)
        t0, t1 = fk(robot, q), fk(robot, q + qd * dt)
        worst_v = max(worst_v, np.linalg.norm(t1[:3, 3] - t0[:3, 3]) / dt)
        r = t0[:3, :3].T @ t1[:3, :3]
        worst_w = max(worst_w, np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1)) / dt)
    assert 0 < worst_v <= b["v_mps"] and 0 < worst_w <= b["w_rad_s"] * (1 + 1e-6)
    assert CartesianLimits().v_max <= b["v_mps"] and CartesianLimits().a_max <= b["a_mps2"]


def test_a_default_changed_mid_run_replans_the_moves_after(tmp_path):
    """A scenario plans its moves before the loop starts; a set_param in between makes the
    next move plan again with the new value."""
    from hil.scenario import ScenarioRunner, scenario_from_dict

    by_deg = np.degrees(FAR).tolist()
    sc = scenario_from_dict({"steps": [
        {"do": "enable"}, {"do": "set_param", "name": "motion.joint.speed_scale", "value": 0.3},
        {"do": "move_joint", "by_deg": by_deg, "label": "far"}]}, "far.scenario.toml")
    runner = ScenarioRunner(sc, out_dir=tmp_path, log=None)
    res = runner.run()
    assert res.ok, [s.failure_text() for s in res.steps if not s.ok]
    bench = runner.bench
    q = _q_set(bench, "far")
    q0 = q[0]  # the move's first setpoint is its start (the plan's first sample)
    plan = joint_move(bench.robot, q0, q0 + np.radians(by_deg), bench.period_s, "S", 0.3)
    np.testing.assert_allclose(q[:len(plan.q)], plan.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(q[len(plan.q):], np.broadcast_to(plan.goal, q[len(plan.q):].shape), atol=1e-12)


def test_record_signals_selects_the_recording_before_it_starts(tmp_path):
    import fnmatch

    globs = "joint*.q_rad, loop.t_s"
    with Bench(BenchConfig()) as bench:
        bench.record_to(tmp_path, "recording")
        bench.power_on()
        for bad, why in ((5, "comma-separated string"), ("joint9.*", "matches no signal"), (" , ", "at least one")):
            with pytest.raises(ParamError, match=why):
                bench.params.request("record.signals", bad)
        bench.params.request("record.signals", globs)
        poke = _Poke([("record.signals", "*")])
        res = bench.run([Enable(), poke])
        assert res.ok, res.message
        assert "may not change during motion" in poke.errors[0]
        with pytest.raises(ParamError, match="the recording has started"):  # standstill, too late
            bench.params.request("record.signals", "*")
        names = [s.name for s in bench.registry]
    want = [n for n in names if fnmatch.fnmatchcase(n, "joint*.q_rad") or n == "loop.t_s"]
    rec = load_recording(tmp_path / "recording.mf4")
    assert list(rec.signals) == want  # registry order
    assert "param record.signals * → joint*.q_rad,loop.t_s" in [e.label for e in rec.events]
    assert bench.params.get("record.signals") == "joint*.q_rad,loop.t_s"
