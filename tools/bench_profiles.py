"""Benchmark controller.profiles (T-/S-curve planning and sampling), side by side with Ruckig.

Usage: ``python tools/bench_profiles.py [--n 2000] [--repeat 20] [--seed 1]``

Prints median microseconds per call over seeded random feasible inputs (each input timed
over ``--repeat`` calls), the duration agreement with Ruckig (max relative difference over
the cases where Ruckig's own optimum is monotone) and the speed ratios; then sampling one
2 s S-curve move at 1 kHz as one numpy array vs Ruckig's ``at_time`` per point; then the
online update per 1 kHz tick of six joints (issue 22): the bare ``Ruckig.update`` +
``pass_to_input`` beside :class:`controller.online.OnlineSource` ``.step`` (the Python overhead
included) and the whole command path (:class:`controller.modes.ModeSwitch` with the source),
moving, and with a new target every tick.  Numbers only: nothing here asserts on time.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np

from controller.profiles import SCurve, TCurve

try:
    import ruckig
except ImportError:  # pragma: no cover
    ruckig = None


def random_inputs(n: int, seed: int) -> list[tuple[float, float, float, float, float, float]]:
    """Feasible (distance, v_max, a_max, j_max, v0, v1) over all S-curve regimes."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        vm = 10 ** rng.uniform(-1, 1)
        am = 10 ** rng.uniform(-1, 1.5)
        jm = 10 ** rng.uniform(-0.5, 2.5)
        v0 = float(vm * rng.choice([0.0, 1.0, rng.random()], p=[0.3, 0.1, 0.6]))
        v1 = float(vm * rng.choice([0.0, 1.0, rng.random()], p=[0.3, 0.1, 0.6]))
        dmin = SCurve.min_distance(v0, v1, vm, am, jm)
        D = dmin * (1 + 10 ** rng.uniform(-3, 2)) if dmin > 0 else 10 ** rng.uniform(-2, 1.5)
        out.append((float(D), float(vm), float(am), float(jm), v0, v1))
    return out


def per_call_us(fn: Callable[[], object], repeat: int) -> float:
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t0) / repeat * 1e6


def median_us(calls: list[Callable[[], object]], repeat: int) -> float:
    return statistics.median(per_call_us(c, repeat) for c in calls)


def ruckig_input(D, vm, am, jm, v0, v1):
    inp = ruckig.InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [D]
    inp.current_velocity, inp.target_velocity = [v0], [v1]
    inp.current_acceleration, inp.target_acceleration = [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [vm], [am], [jm]
    return inp


def ruckig_monotone(traj) -> bool:
    p = traj.profiles[0][0]
    vmin = min(p.v)
    for k in range(7):
        if p.t[k] > 0 and p.j[k] != 0:
            tau = -p.a[k] / p.j[k]
            if 0 < tau < p.t[k]:
                vmin = min(vmin, p.v[k] + p.a[k] * tau + 0.5 * p.j[k] * tau * tau)
    return vmin >= -1e-12


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="random inputs")
    ap.add_argument("--repeat", type=int, default=20, help="calls per input")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    n, rep = args.n, args.repeat
    inputs = random_inputs(n, args.seed)
    t_inputs = [(D, vm, am, v0, v1) for D, vm, am, _, v0, v1 in inputs]
    s_prof = [SCurve(*x) for x in inputs]
    t_prof = [TCurve(*x) for x in t_inputs]
    rng = np.random.default_rng(args.seed + 1)
    frac = rng.random(n)

    print(f"controller.profiles benchmark: {n} random feasible inputs x {rep} calls, "
          f"median per call (Python {sys.version.split()[0]}, numpy {np.__version__}"
          + (f", ruckig {getattr(ruckig, '__version__', '?')}" if ruckig else "") + ")")
    plan_t = median_us([lambda x=x: TCurve(*x) for x in t_inputs], rep)
    plan_s = median_us([lambda x=x: SCurve(*x) for x in inputs], rep)
    samp_s = median_us([lambda p=p, f=f: p.sample(f * p.duration)
                        for p, f in zip(s_prof, frac)], rep)
    samp_t = median_us([lambda p=p, f=f: p.sample(f * p.duration)
                        for p, f in zip(t_prof, frac)], rep)
    rows = [("plan T-curve", plan_t, None), ("plan S-curve", plan_s, None),
            ("sample 1 point, T-curve", samp_t, None), ("sample 1 point, S-curve", samp_s, None)]

    if ruckig is not None:
        otg = ruckig.Ruckig(1)
        rin = [ruckig_input(*x) for x in inputs]
        trajs = [ruckig.Trajectory(1) for _ in inputs]
        for i, tr in zip(rin, trajs):
            otg.calculate(i, tr)
        rk_calc = median_us([lambda i=i, tr=tr: otg.calculate(i, tr)
                             for i, tr in zip(rin, trajs)], rep)
        shared_inp, shared_tr = ruckig.InputParameter(1), ruckig.Trajectory(1)

        def set_and_calc(x):
            D, vm, am, jm, v0, v1 = x
            shared_inp.current_position, shared_inp.target_position = [0.0], [D]
            shared_inp.current_velocity, shared_inp.target_velocity = [v0], [v1]
            shared_inp.max_velocity, shared_inp.max_acceleration = [vm], [am]
            shared_inp.max_jerk = [jm]
            otg.calculate(shared_inp, shared_tr)

        rk_set = median_us([lambda x=x: set_and_calc(x) for x in inputs], rep)
        rk_samp = median_us([lambda tr=tr, f=f: tr.at_time(f * tr.duration)
                             for tr, f in zip(trajs, frac)], rep)
        rows[1] = ("plan S-curve", plan_s, rk_calc)
        rows[3] = ("sample 1 point, S-curve", samp_s, rk_samp)
        rows.append(("  (Ruckig incl. setting its inputs from Python)", None, rk_set))
        rel = [abs(p.duration - tr.duration) / tr.duration
               for p, tr in zip(s_prof, trajs) if tr.duration > 0 and ruckig_monotone(tr)]
    print(f"{'':44s} {'profiles µs':>12s} {'Ruckig µs':>10s} {'ratio':>7s}")
    for name, ours, theirs in rows:
        o = f"{ours:12.2f}" if ours is not None else " " * 12
        r = f"{theirs:10.2f}" if theirs is not None else " " * 10
        q = f"{ours / theirs:6.1f}x" if ours is not None and theirs else ""
        print(f"{name:44s} {o} {r} {q}")
    if ruckig is not None:
        print(f"S-curve duration vs Ruckig: max rel diff {max(rel):.2e} over {len(rel)} monotone "
              f"cases (of {n}); T-curve has no Ruckig counterpart (Ruckig needs finite jerk)")

    # one 2 s move at 1 kHz: pick the distance of a rest-to-rest move lasting 2 s
    vm, am, jm = 1.0, 2.0, 10.0
    lo, hi = 1e-3, 10.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if SCurve(mid, vm, am, jm).duration < 2.0 else (lo, mid)
    D = 0.5 * (lo + hi)
    move = SCurve(D, vm, am, jm)
    t = np.arange(2001) * 1e-3
    fresh = min(per_call_us(lambda: SCurve(D, vm, am, jm).sample(t), 50) for _ in range(5))
    ours = min(per_call_us(lambda: move.sample(t), 50) for _ in range(5))
    print(f"2 s move ({move.case}, D={D:.4f} m) at 1 kHz, 2001 points:")
    print(f"  profiles sample(array)          {ours:10.1f} µs  (plan + first array sample of "
          f"a fresh profile: {fresh:.1f} µs)")
    if ruckig is not None:
        tr = ruckig.Trajectory(1)
        otg.calculate(ruckig_input(D, vm, am, jm, 0.0, 0.0), tr)
        theirs = min(per_call_us(lambda: [tr.at_time(x) for x in t.tolist()], 5) for _ in range(5))
        print(f"  Ruckig at_time per point        {theirs:10.1f} µs  -> array sampling "
              f"{theirs / ours:.1f}x faster")
        rs = np.array([tr.at_time(x)[0][0] for x in t.tolist()])
        err = np.abs(move.sample(t)[0] - rs).max()
        print(f"  max |s_profiles - s_ruckig| over the move: {err:.2e} m")

    online_rows(max(200, rep * 10))


def online_rows(ticks: int) -> None:
    """Cost of the online update per tick (six joints, 1 kHz), medians of chunks of ``ticks``
    ticks, all in one process: bare Ruckig vs the source vs the mode switch running it."""
    from controller.modes import ModeSwitch, Source
    from controller.online import OnlineSource
    from controller.robot import default_robot

    robot, dt = default_robot(), 1e-3
    far = np.asarray(robot.home) + np.radians([150, 60, 90, 170, 30, 300])
    near = [np.asarray(robot.home) + np.radians([k % 7 - 3, 0.5, 0, 0, 0, 0]) for k in range(ticks)]

    def fresh() -> OnlineSource:
        src = OnlineSource(robot, robot.home, dt, 0.5)
        src.set_target(far)  # a long move: every timed tick is a moving one
        return src

    def chunks(make, body, n_chunks=15) -> float:
        times = []
        for _ in range(n_chunks):
            state = make()
            t0 = time.perf_counter()
            body(state)
            times.append((time.perf_counter() - t0) / ticks * 1e6)
        return statistics.median(times)

    def bare(src):
        otg, inp, out = src._otg, src._inp, src._out
        for _ in range(ticks):
            otg.update(inp, out)
            out.pass_to_input(inp)

    def bare_retarget(src):
        otg, inp, out = src._otg, src._inp, src._out
        for q in near:
            inp.target_position = q.tolist()
            otg.update(inp, out)
            out.pass_to_input(inp)

    def source(src):
        q, qd = np.zeros(6), np.zeros(6)
        step = src.step
        for _ in range(ticks):
            step(q, qd)

    def source_retarget(src):
        q, qd = np.zeros(6), np.zeros(6)
        step, set_target = src.step, src.set_target
        for g in near:
            set_target(g)
            step(q, qd)

    def switch_make():
        ms = ModeSwitch(np.asarray(robot.home), dt, robot.joint_limits, robot.max_joint_speed)
        ms.command(Source.STREAM, lambda q: fresh(), "stream")
        return ms

    def switch(ms):
        for k in range(ticks):
            ms.step(k * dt)

    rows = [("bare Ruckig.update + pass_to_input", chunks(fresh, bare)),
            ("OnlineSource.step (Python overhead incl.)", chunks(fresh, source)),
            ("ModeSwitch.step running the stream", chunks(switch_make, switch)),
            ("bare Ruckig, new target every tick", chunks(fresh, bare_retarget)),
            ("OnlineSource.set_target + step every tick", chunks(fresh, source_retarget))]
    print(f"online update per tick, 6 joints at 1 kHz (median of 15 chunks of {ticks} ticks):")
    base = rows[0][1]
    for name, us in rows:
        print(f"  {name:44s} {us:8.2f} µs  ({us / base:4.1f}x the bare update)")


if __name__ == "__main__":
    main()
