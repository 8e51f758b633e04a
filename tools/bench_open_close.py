"""Benchmark of a bench's life cycle outside the loop: open (the backend up: the plant built and
started, the cabinet launched and booted), power-on, a 0.2 s run, close — what every test and
every sweep point pays before and after its ticks.

    python tools/bench_open_close.py [--repeat 5]

Per backend — the FMU in-process, the cabinet in a thread on a ``virtual`` bus, the cabinet in
its own process over a private loopback hub — the median and the range of ``--repeat`` rounds,
wall clock, all cases interleaved round by round (the machine's load moves every figure; compare
within one run). A case that cannot start prints its error, never a traceback.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

from hil.bench import Bench
from hil.bench_config import BenchConfig, load_bench, override
from hil.steps import Enable, Wait

ROOT = Path(__file__).resolve().parents[1]
PHASES = ("open", "power_on", "run 0.2 s", "close")


def _cases() -> dict[str, BenchConfig]:
    hub = load_bench(ROOT / "hil" / "benches" / "cabinet_hub.toml")
    opts = dict(hub.backend_options)
    opts["can"] = {**opts["can"], "port": 0}  # a private hub on a free port
    return {
        "fmu (in-process)": BenchConfig(),
        "cabinet thread (virtual bus)": override(BenchConfig(), backend="cabinet", backend_options={
            "can": {"interface": "virtual", "channel": f"bench-oc-{time.monotonic_ns()}"}, "cabinet": "thread"}),
        "cabinet process (loopback hub)": override(hub, backend_options=opts),
    }


def _round(cfg: BenchConfig) -> list[float]:
    t = [time.perf_counter()]
    b = Bench(cfg)
    try:
        b.open()
        t.append(time.perf_counter())
        b.power_on()
        t.append(time.perf_counter())
        res = b.run([Enable(), Wait(0.2)])
        if not res.ok:
            raise RuntimeError(res.message)
        t.append(time.perf_counter())
    finally:
        b.close()
    t.append(time.perf_counter())
    return [b - a for a, b in zip(t, t[1:])]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    cases = _cases()
    got: dict[str, list[list[float]] | str] = {name: [] for name in cases}
    for _ in range(a.repeat):
        for name, cfg in cases.items():
            if isinstance(got[name], str):
                continue
            try:
                got[name].append(_round(cfg))
            except Exception as exc:  # a case that cannot start is a row, not the end of the run
                got[name] = f"{type(exc).__name__}: {str(exc).splitlines()[0]}"
    print(f"bench life cycle, wall clock s, median [min .. max] of {a.repeat} interleaved rounds")
    print(f"{'case':32s}" + "".join(f"{p:>22s}" for p in PHASES))
    for name, rows in got.items():
        if isinstance(rows, str):
            print(f"{name:32s}  {rows}")
            continue
        cols = list(zip(*rows))
        print(f"{name:32s}" + "".join(f"{statistics.median(c):8.3f} [{min(c):.2f} .. {max(c):.2f}]".rjust(22)
                                     for c in cols))


if __name__ == "__main__":
    main()
