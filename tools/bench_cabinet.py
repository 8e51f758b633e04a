"""Benchmark of the cabinet link: the CAN cycle (RPDOs + SYNC → six TPDOs + accelerometer)
in-process on python-can's ``virtual`` bus and across processes through the loopback hub, in
lockstep (virtual time) and paced at 1 kHz (real time: overruns and skipped slots) — the CiA 402
master booted from the shipped bus files, analog velocity mode −1 (``cabinet_analog.bus.toml``,
the default) and CSV (``cabinet.bus.toml``), side by side.

    python tools/bench_cabinet.py [--seconds 3] [--only analog|csv]
"""


from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from hil.bench import Bench
from hil.bench_config import BenchConfig, override
from hil.steps import Enable, Wait
from hil.stats import summary

BUS_CSV = str(Path(__file__).resolve().parents[1] / "hil" / "benches" / "cabinet.bus.toml")


def _run(cfg: BenchConfig, seconds: float) -> tuple[np.ndarray, dict, int]:
    with Bench(cfg) as b:
        b.power_on()
        res = b.run([Enable(), Wait(seconds)])
        be = b.backend
        n = min(be.cycles, len(be.cycle_ns))
        lat = be.cycle_ns[1:n + 1].astype(float) / 1e3
        lat = lat[lat > 0]
        return lat, res.loop.to_dict(), be.missed_cycles


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--only", choices=("analog", "csv"), help="one bus file only")
    args = ap.parse_args()
    from hil.transport.canhub import CanHub

    virtual = override(BenchConfig(), backend="cabinet", backend_options={
        "can": {"interface": "virtual", "channel": "bench"}, "cabinet": "thread", "allow_overload": True,
        "tpdo_timeout_cycles": 1000})
    with CanHub("127.0.0.1", 0) as hub:
        hubcfg = override(BenchConfig(), backend="cabinet", backend_options={
            "can": {"interface": "socketcand", "host": "127.0.0.1", "port": hub.port, "channel": "vcan0",
                    "tcp_tune": True}, "cabinet": "process", "allow_overload": True,
            "tpdo_timeout_cycles": 1000})
        cases = []
        for client, extra in (("analog", {}), ("csv", {"bus": BUS_CSV})):
            if args.only not in (None, client):
                continue
            v = override(virtual, backend_options={**virtual.backend_options, **extra})
            h = override(hubcfg, backend_options={**hubcfg.backend_options, **extra})
            cases += [(f"{client}: in-process (virtual bus), lockstep", v),
                      (f"{client}: cross-process (hub), lockstep", h),
                      (f"{client}: in-process (virtual bus), real time 1 kHz", override(v, realtime=True)),
                      (f"{client}: cross-process (hub), real time 1 kHz", override(h, realtime=True))]
        print(f"{'case':54s} {'cycles':>7s} {'median µs':>10s} {'p99 µs':>8s} {'missed':>7s} "
              f"{'overruns':>9s} {'skipped':>8s}")
        for name, cfg in cases:
            lat, loop, missed = _run(cfg, args.seconds)
            s = summary(lat)
            p50, p99 = ("-", "-") if not s["n"] else (f"{s['p50']:.1f}", f"{s['p99']:.1f}")
            print(f"{name:54s} {s['n']:7d} {p50:>10s} {p99:>8s} "
                  f"{missed:7d} {loop['overruns']:9d} {loop['skipped']:8d}")
    print("cycle = RPDOs + SYNC sent -> the 6 TPDOs and 3 accelerometer frames answering it received;\n"
          "real-time rows: the cabinet answers while the loop sleeps; 'missed' cycles had not all\n"
          "arrived by the next tick (counted, not waited for; the link timeout is raised to 1000\n"
          "cycles here so that a VM stall does not end the measurement).")


if __name__ == "__main__":
    main()
