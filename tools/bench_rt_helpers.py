"""What the recording costs a real-time loop: the bench in real time (FMU in-process, 1 kHz)
with no recording, the MF4 writer as a thread of the loop's process, and the writer as a
helper process fed through shared memory (hil.recording.process), interleaved run by run in one
process; per case the skipped slots of each run and the medians over the runs of lateness
p50/p99/max and tick work p50 (µs), side by side.

    python tools/bench_rt_helpers.py [--seconds S] [--rounds N]

Numbers from a loaded machine are indicative only: compare the cases with each other.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from dataclasses import replace

import numpy as np

from hil.bench import Bench
from hil.bench_config import BenchConfig
from hil.steps import Enable, MoveJoint, Wait

CASES = ("no recording", "writer thread", "writer process")


def _no_recording(bench: Bench) -> None:
    """The bench's recorder replaced by calls that do nothing (the loop's other work stays)."""
    rec = bench.recorder
    rec.start = lambda: None
    rec.record = lambda tick, row: True
    rec.mark = lambda tick, label: None
    rec.finish = lambda *a, **k: None


def _steps(bench: Bench, seconds: float) -> list:
    home = bench.robot.home
    steps: list = [Enable()]
    while sum(getattr(s, "seconds", 0.6) for s in steps) < seconds:
        steps += [MoveJoint(q_goal=home + np.radians([20, -10, 15, 30, -20, 40])), Wait(0.5),
                  MoveJoint(q_goal=home), Wait(0.5)]
    return steps


def run_case(case: str, seconds: float, out: str) -> dict:
    """One real-time run of about ``seconds``; its loop report's figures."""
    with Bench(replace(BenchConfig(), realtime=True)) as b:
        if case == "no recording":
            _no_recording(b)
        else:
            b.recorder.writer = "thread" if case == "writer thread" else "process"
            b.record_to(out, case.replace(" ", "_"))
        b.power_on()
        res = b.run(_steps(b, seconds))
        rep = res.loop
        return {"ok": res.ok, "ticks": rep.ticks, "skipped": rep.skipped,
                "overruns": rep.overruns, "late_p50": rep.lateness_us["p50"],
                "late_p99": rep.lateness_us["p99"], "late_max": rep.lateness_us["max"],
                "work_p50": rep.work_us["p50"], "dropped": res.dropped_rows,
                "first_drop": b.recorder.first_drop_tick, "notes": rep.notes}


def _med(rows: list[dict], key: str) -> str:
    vals = [r[key] for r in rows if r[key] is not None]
    return f"{statistics.median(vals):8.1f}" if vals else "       -"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="length of each run (s)")
    ap.add_argument("--rounds", type=int, default=3, help="runs per case (interleaved)")
    args = ap.parse_args()
    results: dict[str, list[dict]] = {c: [] for c in CASES}
    with tempfile.TemporaryDirectory() as out:
        for _ in range(args.rounds):
            for case in CASES:
                results[case].append(run_case(case, args.seconds, out))
    print(f"real time, FMU in-process, 1 kHz, {args.rounds} interleaved runs of ~{args.seconds:g} s "
          f"per case (medians over the runs; µs)")
    print(f"{'case':<16} {'ticks':>7} {'skipped slots per run':<24} {'late p50':>8} {'late p99':>8} "
          f"{'late max':>8} {'work p50':>8} {'dropped':>8}")
    for case, rows in results.items():
        skipped = ", ".join(str(r["skipped"]) for r in rows)
        ticks = statistics.median(r["ticks"] for r in rows)
        print(f"{case:<16} {ticks:>7.0f} {skipped:<24} {_med(rows, 'late_p50')} "
              f"{_med(rows, 'late_p99')} {_med(rows, 'late_max')} {_med(rows, 'work_p50')} "
              f"{sum(r['dropped'] for r in rows):>8}")
        drops = [(r["dropped"], r["first_drop"]) for r in rows if r["dropped"]]
        if drops:
            print(f"  {case}: rows dropped (first at tick) " +
                  ", ".join(f"{d} ({f})" for d, f in drops))
        if not all(r["ok"] for r in rows):
            print(f"  {case}: a run did not end ok")
    notes = {n for rows in results.values() for r in rows for n in r["notes"]}
    for n in sorted(notes):
        print(f"note: {n}")


if __name__ == "__main__":
    main()
