"""Benchmark of the bench loop: per-tick controller cost, the demo's virtual-time real-time
factor, and 1 kHz real-time lateness percentiles with the FMU plant in the loop.

    python tools/bench_loop.py [--rt-seconds 5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from controller.kinematics import fk
from controller.motion import CartesianLimits
from hil.bench import Bench
from hil.bench_config import BenchConfig
from hil.steps import Enable, MoveLinear, Wait
from hil.stats import format_summary, summary


def controller_cost_us(n_moves: int = 3) -> dict[str, float]:
    """:func:`hil.stats.summary` (µs) of Controller.step alone during line moves on the FMU plant."""
    samples: list[float] = []
    with Bench(BenchConfig()) as b:
        b.power_on()
        assert b.run([Enable()]).ok
        ctl, be, s = b.controller, b.backend, b.sensors
        home = fk(b.robot, b.robot.home)
        for k in range(n_moves):
            goal = home.copy()
            goal[:3, 3] += (0.0, 0.12 if k % 2 == 0 else 0.0, -0.04)
            ctl.move_linear(goal, "S", CartesianLimits(v_max=0.5, a_max=4.0, j_max=150.0))
            while not ctl.idle:
                be.read(s)
                t0 = time.perf_counter_ns()
                act = ctl.step(0.0, b.period_s, s)
                samples.append((time.perf_counter_ns() - t0) / 1e3)
                be.write(act)
    return summary(samples)


def demo_rtf() -> tuple[float, float]:
    from hil.demo import run_demo

    with tempfile.TemporaryDirectory() as d:
        rep = run_demo(Path(d), BenchConfig(), log=lambda *_: None)
    return rep["run"]["realtime_factor"], rep["run"]["simulated_s"]


def realtime_run(seconds: float) -> dict:
    cfg = BenchConfig(realtime=True)
    with Bench(cfg) as b:
        b.power_on()
        home = fk(b.robot, b.robot.home)
        goal = home.copy()
        goal[:3, 3] += (0.0, 0.1, 0.0)
        res = b.run([Enable(), MoveLinear(goal, "S"), Wait(max(seconds - 1.5, 0.1))])
        return b.loop_summary() | {"ok": res.ok}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rt-seconds", type=float, default=5.0)
    args = ap.parse_args()
    c = controller_cost_us()
    print(f"Controller.step during line moves: median {c['p50']:.1f} µs, p99 {c['p99']:.1f} µs "
          f"over {c['n']} ticks (target: median < 50 µs)")
    rtf, sim = demo_rtf()
    print(f"demo in virtual time: {sim:.2f} s simulated, real-time factor {rtf:.1f}x (target >= 10x)")
    r = realtime_run(args.rt_seconds)
    lat, work = r["lateness_us"], r["work_us"]
    print(f"1 kHz real time, FMU plant, {r['ticks']} ticks: overruns {r['overruns']}, skipped {r['skipped']}")
    print(f"  lateness µs  {format_summary(lat)}")
    print(f"  tick work µs {format_summary(work)}")
    for n in r.get("notes", []):
        print(f"  note: {n}")


if __name__ == "__main__":
    main()
