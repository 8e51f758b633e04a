"""Soak of the streaming recording: a long virtual-time bench run (moves and waits) recorded at
the default selection (every signal, every tick). Prints the process RSS over the run (MB per
simulated minute: ~0 when memory is flat), the rows written, dropped rows and the file size per
hour of recording, then reads two channels of the file back through asammdf.

    python tools/soak_recording.py [--minutes 60] [--out DIR] [--keep]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from hil.bench import Bench
from hil.bench_config import BenchConfig
from hil.steps import Enable, MoveJoint, Wait


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="simulated minutes (default 60)")
    ap.add_argument("--out", metavar="DIR", help="where the file goes (default: a temporary folder)")
    ap.add_argument("--keep", action="store_true", help="keep the file")
    args = ap.parse_args()
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="soak-"))
    wall0 = time.perf_counter()
    rss: list[tuple[float, float]] = []
    with Bench(BenchConfig()) as b:
        path = b.record_to(out, "soak", metadata={"tool": "soak_recording"})
        b.power_on()
        assert b.run([Enable()]).ok
        home = b.robot.home
        a = home + np.radians([20, -10, 15, 30, -20, 40])
        rss.append((b.time_s / 60.0, _rss_mb()))
        while b.time_s < args.minutes * 60.0:
            # about one simulated minute per run: moves there and back with waits between
            steps = []
            for _ in range(6):
                steps += [MoveJoint(q_goal=a, speed_scale=0.6), Wait(3.0),
                          MoveJoint(q_goal=home, speed_scale=0.6), Wait(3.0)]
            res = b.run(steps)
            assert res.ok, res.message
            rss.append((b.time_s / 60.0, _rss_mb()))
            m, r = rss[-1]
            print(f"  {m:6.1f} simulated min  RSS {r:7.1f} MB  rows {b.tick:>9,}  "
                  f"dropped {b.recorder.dropped}", flush=True)
        ticks = b.tick
        rep = b.recorder.finish()
    wall = time.perf_counter() - wall0
    size = path.stat().st_size
    t = np.array([m for m, _ in rss])
    r = np.array([x for _, x in rss])
    half = len(t) // 2  # after the warm-up (imports, first allocations)
    slope = np.polyfit(t[half:], r[half:], 1)[0] if len(t) - half >= 2 else float("nan")
    hours = ticks * b.period_s / 3600.0
    print(f"simulated {ticks * b.period_s / 60:.1f} min ({ticks:,} ticks) in {wall:.0f} s wall")
    print(f"rows in the file {rep.rows:,}, dropped {rep.dropped}, selection {len(b.recorder.selection.signals)} "
          f"signals")
    print(f"RSS: start {r[0]:.1f} MB, end {r[-1]:.1f} MB, max {r.max():.1f} MB; "
          f"slope over the second half {slope:+.3f} MB per simulated minute")
    print(f"file {size / 1e6:,.1f} MB = {size / ticks:.0f} B/tick = {size / hours / 1e9:,.2f} GB per hour "
          f"at {1 / b.period_s:g} Hz (default selection)")
    from asammdf import MDF

    with MDF(str(path)) as mdf:
        q = mdf.get("joint1.q_rad")
        n = q.samples.size
        print(f"read back through asammdf: joint1.q_rad {n:,} samples "
              f"({'every tick' if n == ticks else 'MISSING TICKS'}), last t {q.timestamps[-1]:.3f} s")
    if not args.keep and not args.out:
        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()
