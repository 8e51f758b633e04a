"""Loop cost of recording one row (ns, p50/p99): nothing vs the retired buffer-and-write-at-end
recorder (its hot path: one row copy into a preallocated buffer, reproduced here as the
reference) vs the streaming ring (``hil.recording.stream.StreamRecorder``), side by side in one
process at the bench's ~64 signals; the MF4 writer's throughput (rows/s, MB per hour at 1 kHz);
then in one bench run the tick work p50/p99 with the streaming recorder vs no recording vs the
old buffer (alternating tick by tick), and a real-time run whose writer stalls (a slow disk):
dropped rows and the loop's lateness while the ring is full vs before.

    python tools/bench_recording.py [--rows N] [--seconds S]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from hil.backends.fmu import MONITOR_SIGNALS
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


class OldBuffer:
    """The retired ``hil.recorder.Recorder`` hot path: copy the row into a preallocated buffer,
    drop and count beyond capacity (everything written at the end)."""

    def __init__(self, width: int, capacity: int) -> None:
        self._buf = np.zeros((capacity, width))
        self._n = 0
        self.dropped = 0

    def record(self, tick: int, row: np.ndarray) -> None:
        n = self._n
        if n < self._buf.shape[0]:
            self._buf[n] = row
            self._n = n + 1
        else:
            self.dropped += 1


def _pct(x: np.ndarray) -> str:
    return f"p50 {np.percentile(x, 50):8.1f}   p99 {np.percentile(x, 99):8.1f}"


def bench_side_by_side(seconds: float) -> None:
    """One virtual-time bench run; tick k records through case k % 3."""
    from hil.bench import Bench
    from hil.bench_config import BenchConfig
    from hil.steps import Enable, MoveJoint, Wait

    with Bench(BenchConfig()) as b:
        b.power_on()
        b.recorder.start()
        stream = b.recorder.record
        old = OldBuffer(len(b.registry), int(seconds * 1000) + 10)
        cases = (("streaming ring", stream), ("no recording", lambda k, r: True),
                 ("old buffer", old.record))

        def switch(k: int, row: np.ndarray) -> object:
            return cases[k % 3][1](k, row)

        b.recorder.record = switch
        home = b.robot.home
        steps = [Enable()]
        while sum(getattr(s, "seconds", 0.6) for s in steps) < seconds:
            steps += [MoveJoint(q_goal=home + np.radians([20, -10, 15, 30, -20, 40])), Wait(0.5),
                      MoveJoint(q_goal=home), Wait(0.5)]
        res = b.run(steps)
        assert res.ok, res.message
        rep = res.loop
        n = rep.ticks - 1
        work = rep.work_ns[:n] / 1e3
        k = np.arange(n)
        print(f"bench tick work (us) in one virtual-time run, {n} ticks, case by tick % 3:")
        for i, (name, _) in enumerate(cases):
            print(f"  {name:<16} {_pct(work[k % 3 == i])}")


def realtime_stall(seconds: float) -> None:
    """Real-time run; the writer process is stopped (SIGSTOP, as by a disk that does not
    answer) for the middle third."""
    import os
    import signal
    import threading
    from dataclasses import replace

    from hil.bench import Bench
    from hil.bench_config import BenchConfig
    from hil.steps import Enable, Wait

    with Bench(replace(BenchConfig(), realtime=True), ring_s=0.2) as b:
        b.power_on()
        assert b.run([Enable()]).ok
        pid = b.recorder.writer_pid

        def hold() -> None:
            time.sleep(seconds / 3)
            os.kill(pid, signal.SIGSTOP)
            time.sleep(seconds / 3)
            os.kill(pid, signal.SIGCONT)

        th = threading.Thread(target=hold)
        th.start()
        res = b.run([Wait(seconds)])
        th.join()
        first = b.recorder.first_drop_tick
        rep = b.recorder.finish()
        from hil.recorder import load_recording

        rec = load_recording(rep.path)
    # the loop's own lateness of every tick (the file lacks the dropped rows), by slot time
    n = res.loop.ticks - 1
    late = res.loop.lateness_ns[:n] / 1e3
    slot = np.arange(n)  # executed-tick index ~ time
    third = n / 3
    before, stalled = slot < third, (slot >= third) & (slot < 2 * third)
    print(f"real-time run {seconds:g} s, ring 0.2 s, writer stalled {seconds / 3:.1f} s: "
          f"dropped {rep.dropped} rows (first at tick {first}), run ok={res.ok}, "
          f"'ring full' marked: {any(e.label.startswith('ring full') for e in rec.events)}")
    print(f"  lateness (us) before the stall   {_pct(late[before])}")
    print(f"  lateness (us) during the stall   {_pct(late[stalled])}  (ring full: rows dropped, loop untouched)")
    print(f"  loop overruns {res.loop.overruns}, skipped {res.loop.skipped}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=200_000)
    ap.add_argument("--seconds", type=float, default=6.0, help="length of the bench runs (s)")
    args = ap.parse_args()
    n = args.rows
    reg = bench_registry(MONITOR_SIGNALS, extras=True)
    sel = reg.select("*")
    row = np.random.default_rng(0).standard_normal(len(reg))
    with tempfile.TemporaryDirectory() as d:
        old = OldBuffer(len(reg), n + 1)
        # ring big enough for every row: the push path, not the drop path (drained afterwards)
        stream = StreamRecorder(Path(d) / "b.mf4", sel, period_s=1e-3, ring_s=(n + 1) * 1e-3)
        cases = {"nothing": lambda k, r: None,
                 "old buffer (retired)": old.record,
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
    bench_side_by_side(args.seconds)
    realtime_stall(args.seconds)


if __name__ == "__main__":
    main()
