"""Real-time timing of FixedStepLoop: an empty tick and a tick doing ~50 µs of numpy work.

Usage::

    python tools/bench_loop_timing.py [--seconds 10] [--period-ms 1] [--work-us 50]
                                      [--no-fifo] [--no-mlock] [--cpu N] [--spin-us 200] [--json]

Prints, per case, the loop report: period, ticks, overruns, skipped slots, lateness and work
p50/p99/p99.9/max (µs) and the notes (privileges missing etc.). On these VMs (hypervisor stalls
of 100-300 ms a few times a minute) only p50/p99 lateness are meaningful; p99.9/max and the
skip counts mostly show the stalls.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Callable

import numpy as np

from hil.loop import FixedStepLoop, LoopConfig, LoopReport


def make_numpy_work(target_us: float) -> tuple[Callable[[], None], int]:
    """Build an allocation-free numpy workload of about ``target_us`` µs (calibrated here,
    without real-time settings, so the in-loop work p50 differs by some percent).

    The unit of work is a 6x6 matrix product and a 6-vector update into preallocated
    outputs (the size of the controller's per-tick algebra). Returns ``(work, repetitions)``.
    """
    rng = np.random.default_rng(0)
    a = rng.normal(size=(6, 6))
    b = rng.normal(size=(6, 6))
    c = np.empty((6, 6))
    v = rng.normal(size=6)
    w = np.empty(6)

    def unit(reps: int) -> None:
        for _ in range(reps):
            np.matmul(a, b, out=c)
            np.dot(c, v, out=w)
            np.add(w, v, out=w)

    # calibrate: first from a warm block, then refine on single calls made the way the loop
    # makes them (after a sub-period sleep, caches partly cold)
    block = 200
    t = time.perf_counter_ns()
    unit(block)
    reps = max(1, int(round(target_us * 1e3 * block / (time.perf_counter_ns() - t))))
    for _ in range(2):
        samples = []
        for _ in range(40):
            time.sleep(0.8e-3)
            t = time.perf_counter_ns()
            unit(reps)
            samples.append(time.perf_counter_ns() - t)
        reps = max(1, int(round(reps * target_us * 1e3 / float(np.median(samples)))))
    return (lambda: unit(reps)), reps


def run_case(name: str, cfg: LoopConfig, n_ticks: int, work: Callable[[], None] | None) -> LoopReport:
    """Run one case in real time and return its report."""
    if work is None:
        def tick(k: int, t: float) -> bool:
            return True
    else:
        def tick(k: int, t: float) -> bool:
            work()
            return True
    loop = FixedStepLoop(cfg)
    return loop.run(tick, n_ticks)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=10.0, help="duration of each case (s)")
    p.add_argument("--period-ms", type=float, default=1.0, help="loop period (ms)")
    p.add_argument("--work-us", type=float, default=50.0, help="numpy work per tick (µs)")
    p.add_argument("--spin-us", type=float, default=200.0, help="spin before each deadline (µs)")
    p.add_argument("--no-fifo", action="store_true", help="do not try SCHED_FIFO")
    p.add_argument("--no-mlock", action="store_true", help="do not lock memory")
    p.add_argument("--cpu", type=int, default=None, help="pin the loop thread to this CPU")
    p.add_argument("--json", action="store_true", help="also print the reports as JSON")
    args = p.parse_args(argv)

    period = args.period_ms * 1e-3
    cfg = LoopConfig(period_s=period, realtime=True, spin_s=args.spin_us * 1e-6,
                     sched_fifo_priority=None if args.no_fifo else 80,
                     lock_memory=not args.no_mlock, cpu=args.cpu)
    n = int(round(args.seconds / period))
    work, reps = make_numpy_work(args.work_us)
    cases = [("empty tick", None), (f"numpy tick (~{args.work_us:g} us, {reps} x 6x6 matmul+dot)", work)]
    out = {}
    for name, w in cases:
        rep = run_case(name, cfg, n, w)
        print(f"== {name}")
        print(rep.format())
        print()
        out[name] = rep.to_dict()
    if args.json:
        print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
