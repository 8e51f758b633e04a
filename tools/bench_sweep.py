"""Benchmark: independent virtual-time runs per second, serial vs parallel (:mod:`hil.sweep`).

The runs are the study's: one S-curve line move each (the demo's move, a different jerk time
per run), on a fresh bench, with the study's rest before (2.5 s) and settle after (1.5 s).
Timed: serial in this process; local worker processes (the pool's start-up included, as a
user pays it); optionally a Dask cluster (``--dask ADDR``, or ``--local-cluster`` to start one
on 127.0.0.1; its start-up is reported apart). The results of every mode are compared
bit for bit with the serial ones.

Usage::

    python tools/bench_sweep.py [--runs 8] [--workers N] [--local-cluster | --dask tcp://host:8786]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any, Sequence

from hil.bench_config import BenchConfig
from hil.demo import DemoConfig, run_line_move
from hil.sweep import run_many


def _tasks(n: int) -> list[dict[str, Any]]:
    d = DemoConfig()
    tjs = [0.01 + 0.09 * i / max(1, n - 1) for i in range(n)]
    return [{"bench_config": BenchConfig(),
             "move": d.line_move("S", j_max=d.a_max / tj, settle_s=1.5, pre_settle_s=2.5)} for tj in tjs]


def _time(tasks: Sequence[dict[str, Any]], **kw: Any) -> tuple[float, list[dict[str, Any]]]:
    t0 = time.perf_counter()
    outs = run_many(run_line_move, tasks, **kw)
    wall = time.perf_counter() - t0
    bad = [o for o in outs if not o["ok"]]
    if bad:
        raise SystemExit(f"bench_sweep: run failed: {bad[0]['error']}")
    return wall, outs


def _numbers(outs: Sequence[dict[str, Any]]) -> list[Any]:
    return [(o["result"]["metrics"], o["result"]["signal"]) for o in outs]


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python tools/bench_sweep.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=8, help="runs per mode (default 8)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="local worker processes")
    grp = ap.add_mutually_exclusive_group()
    grp.add_argument("--dask", metavar="ADDR", help="also time a Dask cluster at this scheduler address")
    grp.add_argument("--local-cluster", action="store_true", help="also time a Dask LocalCluster on 127.0.0.1")
    args = ap.parse_args(argv)
    from plant_fmu.build import build_fmu

    build_fmu()  # compile (or fetch) the plant once, outside the timings
    load0 = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    tasks = _tasks(args.runs)
    rows = []
    wall, ref = _time(tasks, mode="serial")
    sim = sum(o["result"]["simulated_s"] for o in ref)
    rows.append(("serial", 1, wall, True))
    wall, outs = _time(tasks, mode="processes", workers=args.workers)
    rows.append(("processes", args.workers, wall, _numbers(outs) == _numbers(ref)))
    if args.local_cluster or args.dask:
        cluster_note = ""
        if args.local_cluster:
            from distributed import LocalCluster

            t0 = time.perf_counter()
            cluster = LocalCluster(n_workers=args.workers, threads_per_worker=1, host="127.0.0.1",
                                   dashboard_address=None)
            cluster_note = f" (+{time.perf_counter() - t0:.1f} s cluster start-up, not counted)"
            address = cluster.scheduler_address
        else:
            cluster, address = None, args.dask
        try:
            wall, outs = _time(tasks, dask=address)
        finally:
            if cluster is not None:
                cluster.close()
        rows.append((f"dask{cluster_note}", args.workers if cluster else "?", wall,
                     _numbers(outs) == _numbers(ref)))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{args.runs} runs of {sim / args.runs:.2f} s simulated each, on {os.cpu_count()} CPU(s) "
          f"(load average before: {load0:.2f}, after: {load:.2f}; other work on the machine skews parallel numbers)")
    print(f"{'mode':<12} {'workers':>7} {'wall s':>7} {'runs/s':>7} {'speed-up':>8} {'sim s / wall s':>14}  identical")
    base = rows[0][2]
    for name, workers, wall, same in rows:
        print(f"{name.split(' ')[0]:<12} {workers!s:>7} {wall:7.2f} {args.runs / wall:7.2f} {base / wall:8.2f} "
              f"{sim / wall:14.1f}  {same}{name[4:] if name.startswith('dask') else ''}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
