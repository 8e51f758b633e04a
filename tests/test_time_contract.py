"""The time contract: the controller samples its motion at the time it is given, so a slot
skipped in real time skips a setpoint; the bench passes and records the loop's time; the FMU
plant is stepped over skipped slots and keeps the loop's time."""

import math
import time
from dataclasses import dataclass

import numpy as np
import pytest

from controller.feedback import encode_absolute
from controller.frames import DriveStatus, Sensors
from controller.modes import ModeSwitch, Source
from controller.motion import CartesianJog, joint_move
from controller.task import Controller
from hil.bench import Bench
from hil.bench_config import BenchConfig
from hil.steps import Enable, MoveJoint

DT = 1e-3


# ------------------------------------------------------------------ the pure controller
class _IdealEncoders:
    """Counters of motors that reach each tick's joint setpoint by the next read (rad → counts)."""

    def __init__(self, robot):
        self.robot = robot
        self.k = robot.incremental_counts_per_rev / (2 * math.pi)
        self.ratio = np.asarray(robot.reducer_ratio, dtype=float)

    def counts(self, q: np.ndarray) -> np.ndarray:
        return np.array([math.floor(m * self.k) for m in q * self.ratio], dtype=np.int64) % (1 << 32)

    def absolute(self, q: np.ndarray):
        return [encode_absolute(float(m), self.robot.abs_single_turn_bits) for m in q * self.ratio]


def _enabled(robot):
    """A controller powered on at home and enabled (ticks at t = k·DT), its sensors, next k."""
    enc = _IdealEncoders(robot)
    c = Controller(robot, DT)
    c.power_on(enc.absolute(robot.home), enc.counts(robot.home))
    s = Sensors()
    s.counts[:] = enc.counts(robot.home)
    s.status[:] = DriveStatus.READY
    k = 0
    c.step(k * DT, DT, s)
    k += 1
    c.enable()
    while not c.enabled:
        act = c.step(k * DT, DT, s)
        k += 1
        s.status[:] = np.where(act.enable, DriveStatus.ENABLED, DriveStatus.READY)
        assert k < 100
    return c, s, enc, k


def _run(c, s, enc, slots):
    """Step the controller at t = slot·DT for the given slots; the setpoints (rad) per step."""
    out = []
    for slot in slots:
        c.step(slot * DT, DT, s)
        s.counts[:] = enc.counts(c.q_set)  # the ideal motors reach the setpoint by the next read
        out.append((c.q_set.copy(), c.qd_set.copy()))
    return out


def test_controller_setpoint_after_a_time_jump_is_the_one_planned_for_that_time(robot):
    goal = robot.home + np.array([0.3, -0.2, 0.25, 0.1, -0.1, 0.2])
    c, s, enc, k0 = _enabled(robot)
    c_ref, s_ref, _, k_ref = _enabled(robot)
    assert k_ref == k0 and np.array_equal(c.q_set, c_ref.q_set)
    plan = joint_move(robot, c.q_set.copy(), goal, DT, "S", 0.5)  # the planner, called independently
    n = len(plan.q) - 1
    c.move_joint(goal)
    c_ref.move_joint(goal)
    # slots with jumps of 3·DT (two slots skipped) here and there, one at the very end
    slots = list(range(k0, k0 + 40)) + list(range(k0 + 42, k0 + 300, 3)) + list(range(k0 + 300, k0 + n + 8))
    got = _run(c, s, enc, slots)
    ref = dict(zip(range(k0, k0 + n + 8), _run(c_ref, s_ref, enc, range(k0, k0 + n + 8))))
    for slot, (q_set, qd_set) in zip(slots, got):
        i = min(slot - k0, n)  # the move's first setpoint is its first tick's
        assert np.array_equal(q_set, plan.q[i]), slot
        assert np.array_equal(qd_set, plan.qd[i]), slot
        assert np.array_equal(q_set, ref[slot][0])  # the same as without the skips
    assert c.tick == len(slots) + k0 and c.fault is None  # counted: executed ticks, no encoder fault


def test_encoder_plausibility_allows_for_the_elapsed_periods(robot):
    c, s, enc, k = _enabled(robot)
    bound = c.feedback.max_counts_per_tick
    s.counts[0] = (int(s.counts[0]) + 2 * bound) % (1 << 32)  # two ticks' worth of full speed
    c.step((k + 2) * DT, DT, s)  # ... over two periods: plausible
    assert c.fault is None
    s.counts[0] = (int(s.counts[0]) + 2 * bound) % (1 << 32)
    c.step((k + 3) * DT, DT, s)  # ... in one period: a glitch
    assert c.fault is not None and "in one tick" in c.fault


def _twin_switches(robot):
    return [ModeSwitch(robot.home, DT, robot.joint_limits, robot.max_joint_speed) for _ in range(2)]


@pytest.mark.parametrize("source", ["velocity", "jog", "joint_stop"])
def test_every_source_skips_setpoints_as_planned(robot, source):
    """A switch stepped at jumping times sends, at each of them, the setpoint of a twin
    stepped at every slot: jog and velocity advance by the elapsed time, a path move's stop
    ramp too."""
    every, skipping = _twin_switches(robot)
    for ms in (every, skipping):
        if source == "velocity":
            ms.velocity(np.array([0.4, -0.3, 0.2, 0.5, -0.5, 0.6]))
        elif source == "jog":
            ms.command(Source.JOG, lambda q: CartesianJog(robot, q, DT, "y", 0.2), "jog")
        else:
            goal = robot.home + np.array([0.3, -0.2, 0.25, 0.1, -0.1, 0.2])
            ms.command(Source.JOINT, lambda q, goal=goal: joint_move(robot, q, goal, DT), "move")
    stop_at = 150
    seen = {}
    for slot in range(400):
        if slot == stop_at:
            every.stop()
        every.step(slot * DT)
        seen[slot] = every.q_set.copy()
    slots = list(range(0, 100)) + list(range(103, 160, 4)) + list(range(161, 400, 7))
    # the stop request lands at the same time in both (a command given after skipped slots
    # applies over them: the switch learns of the skip only at the tick)
    slots = sorted(set(slots) | {stop_at - 1, stop_at})
    for slot in slots:
        if slot == stop_at:
            skipping.stop()
        skipping.step(slot * DT)
        assert np.array_equal(skipping.q_set, seen[slot]), slot
    assert skipping.tick == len(slots)
    assert not np.array_equal(seen[399], robot.home)  # it moved


# ------------------------------------------------------------------ the bench in real time
@dataclass
class _StallingMove(MoveJoint):
    """A joint move whose ``stall_at``-th tick sleeps ``stall_s`` (an overrun); notes per tick
    the plant's time and the bench's slot."""

    stall_at: int = 150
    stall_s: float = 0.006
    label: str = "stalling move"

    def start(self, bench):
        super().start(bench)
        self.n = 0
        self.stall_row = None
        self.times = []

    def poll(self, bench):
        self.times.append((bench.backend.plant.time_s, bench.slot))
        self.n += 1
        if self.n == self.stall_at:
            self.stall_row = bench.tick - 1
            time.sleep(self.stall_s)
        return super().poll(bench)


def test_fmu_realtime_overrun_skips_setpoints_and_the_plant_keeps_the_loops_time():
    with Bench(BenchConfig(realtime=True)) as b:
        b.power_on()
        assert b.run([Enable()]).ok
        T = b.period_s
        q_from = b.controller.q_set.copy()
        goal = q_from + np.array([0.3, -0.2, 0.25, 0.1, -0.1, 0.2])
        plan = joint_move(b.robot, q_from, goal, T, "S", 0.5)  # independently, the same call
        n = len(plan.q) - 1
        move = _StallingMove(q_goal=tuple(goal))
        res = b.run([move])
        assert res.ok, res.message
        rep = res.loop
        assert rep.skipped >= 5 and rep.overruns >= 1  # the loop reports the skipped slots
        _, first, last = b.step_ticks[-1]
        t = b.recorder.column("loop.t_s")[first:last + 1]
        q_set = np.column_stack([b.recorder.column(f"joint{i}.q_set_rad") for i in range(1, 7)])[first:last + 1]
        qd_set = np.column_stack([b.recorder.column(f"joint{i}.qd_set_rad_s") for i in range(1, 7)])[first:last + 1]
        # the recorded time is the loop's: whole slots, jumping over the skipped ones
        slots = t / T
        assert np.allclose(slots, np.round(slots), atol=1e-6)
        jumps = np.diff(np.round(slots).astype(int))
        assert (jumps >= 1).all() and int((jumps - 1).sum()) <= rep.skipped
        s = move.stall_row - first
        assert 10 < s < n - 10  # the stall fell inside the move
        assert jumps[s] >= 6, jumps[s]  # 6 ms asleep at 1 kHz: at least five slots skipped
        # every setpoint, the one after the stall included, is the plan sampled at its time
        idx = np.minimum(np.round((t - t[0]) / T).astype(int), n)
        assert np.array_equal(q_set, plan.q[idx])
        assert np.array_equal(qd_set, plan.qd[idx])
        # the plant was stepped over the skipped slots: its time is the loop's after every tick
        assert all(round(pt / T) == slot for pt, slot in move.times)
        assert b.backend.plant.time_s == pytest.approx(b.time_s, abs=1e-9)
        np.testing.assert_allclose(b.controller.q, goal, atol=2e-3)


# ------------------------------------------------------------------ a wait counts time, in scenarios too
def test_a_scenario_wait_is_the_bench_wait_and_counts_slots_over_skipped_ones(tmp_path):
    """A scenario's ``wait`` is a :class:`hil.steps.Wait` and lasts its time in slots: with
    slots skipped in real time (an overrun burst stalls ticks while it waits) it ends after
    fewer executed ticks than slots, at the first tick at or past its length."""
    from hil.recorder import load_recording
    from hil.scenario import ScenarioRunner, scenario_from_dict
    from hil.scenario.schema import build_step
    from hil.steps import ACTIONS, Wait

    assert ACTIONS["wait"] is Wait and type(build_step({"do": "wait", "seconds": 0.2}, 0).step) is Wait
    sc = scenario_from_dict({"bench": {"realtime": True}, "steps": [
        {"do": "enable"},
        {"do": "inject", "fault": "overrun_burst", "params": {"ticks": 12, "stall_ms": 4.0}},
        {"do": "wait", "seconds": 0.2, "label": "the wait"}]}, "w.scenario.toml")
    res = ScenarioRunner(sc, out_dir=tmp_path, log=None).run()
    assert res.ok, [s.failure_text() for s in res.steps]
    wait = next(s for s in res.steps if s.label == "the wait")
    rec = load_recording(tmp_path / "recording.mf4")
    T = rec.period_s
    slots = np.round(rec.column("loop.t_s") / T).astype(int)
    first, last = wait.first_tick, wait.last_tick
    n = int(round(0.2 / T))
    start = slots[first]  # the wait started before this tick: it ends once slot + 1 >= start + n
    assert slots[last] + 1 >= start + n > slots[last - 1] + 1  # ended at the first tick past its length
    rows = last - first + 1
    assert rows < n  # fewer executed ticks than slots: slots were skipped inside the wait ...
    assert (slots[last] - start + 1) - rows == int((np.diff(slots[first:last + 1]) - 1).sum()) > 0  # ... counted
