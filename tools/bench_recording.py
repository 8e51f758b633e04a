"""Loop cost of recording one row (ns, p50/p99): nothing vs today's ``hil.recorder.Recorder``
vs the streaming ring (``hil.recording.stream.StreamRecorder``), side by side in one process at
the bench's ~60 signals; then the MF4 writer's throughput (rows/s, MB per hour at 1 kHz).

    python tools/bench_recording.py [--rows N]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from hil.backends.fmu import MONITOR_SIGNALS
from hil.recorder import Recorder
from hil.recording.stream import StreamRecorder
from hil.signals import bench_registry


def _cost(fn, row: np.ndarray, n: int) -> np.ndarray:
    out = np.empty(n, dtype=np.int64)
    clock = time.perf_counter_ns
    for k in range(n):
        t0 = clock()
        fn(k, row)
        out[k] = clock() - t0
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=200_000)
    args = ap.parse_args()
    n = args.rows
    reg = bench_registry(MONITOR_SIGNALS, extras=True)
    sel = reg.select("*")
    row = np.random.default_rng(0).standard_normal(len(reg))
    with tempfile.TemporaryDirectory() as d:
        old = Recorder([(s.name, s.unit) for s in reg], n + 1, period_s=1e-3)
        # ring big enough for every row: the push path, not the drop path (drained afterwards)
        stream = StreamRecorder(Path(d) / "b.mf4", sel, period_s=1e-3, ring_s=(n + 1) * 1e-3)
        cases = {"nothing": lambda k, r: None,
                 "Recorder.record (today)": lambda k, r: old.record(r),
                 "StreamRecorder.record": stream.record}
        print(f"record() cost per row, {len(reg)} signals, {n} rows each (includes the clock call)")
        for name, fn in cases.items():
            c = _cost(fn, row, n)
            print(f"  {name:<26} p50 {np.percentile(c, 50):8.0f} ns   p99 {np.percentile(c, 99):8.0f} ns")
        rep = stream.close()
        assert rep.dropped == 0

        w = StreamRecorder(Path(d) / "w.mf4", sel, period_s=1e-3, ring_s=2.0)
        chunk = 1000
        total = 0
        t0 = time.perf_counter()
        for k in range(n):
            w.record(k, row)
            if k % chunk == chunk - 1:
                total += w.drain()
        w.close()
        dt = time.perf_counter() - t0
        size = (Path(d) / "w.mf4").stat().st_size
        print(f"writer (record + drain + MF4 write, {chunk}-row chunks): {n / dt:,.0f} rows/s; "
              f"file {size / n:.0f} B/row = {size / n * 3600e3 / 1e6:,.0f} MB per hour at 1 kHz")


if __name__ == "__main__":
    main()
