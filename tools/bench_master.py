"""Per-cycle cost of the CANopen master's cyclic part, for the example six-drive bus file:
commands → drive units + enable sequencers + RPDO packing (``set_commands`` + ``pack``), TPDO
unpacking (the bus-thread callbacks, fed the frames directly), and a whole ``cycle`` (pack +
send of the RPDOs and SYNC) on python-can's ``virtual`` bus with nobody listening.

    python tools/bench_master.py [--cycles 20000] [--bus-file hil/benches/drives_cia402.bus.toml]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import can

from hil.canopen_master import CanopenMaster, load_bus_file

ROOT = Path(__file__).resolve().parents[1]


def _per_cycle_us(f, cycles: int) -> float:
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(cycles):
            f()
        best = min(best, (time.perf_counter() - t0) / cycles * 1e6)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cycles", type=int, default=20000)
    ap.add_argument("--bus-file", default=str(ROOT / "hil" / "benches" / "drives_cia402.bus.toml"))
    a = ap.parse_args()
    bf = load_bus_file(a.bus_file)
    bus = can.Bus(interface="virtual", channel="bench-master")
    m = CanopenMaster(replace(bf, can={"interface": "virtual", "channel": "bench-master"}), 0.001, bus=bus)
    m.enable = [True] * len(m.nodes)
    m._statusword[:] = [0x0237] * len(m.nodes)
    cmd = [0.1 * (i + 1) for i in range(len(m.nodes))]

    def pack() -> None:
        m.set_commands(cmd)
        m.pack()

    cbs, frames = [], []
    for i, nd in enumerate(m.nodes):
        for p in nd.tpdo:
            cbs.append(m._tpdo_cb(i, p))
            frames.append((p.cob_id, bytearray(p.layout.pack(*([0x0237] + [1234] * (len(p.objects) - 1))
                                                             if p.objects[0].key == (0x6041, 0) else [1234] * len(p.objects)))))

    def unpack() -> None:
        m._got = [False] * m._expected
        m._n_got = 0
        for cb, (cob, data) in zip(cbs, frames):
            cb(cob, data, 0.0)

    def cycle() -> None:
        m.set_commands(cmd)
        m.cycle()

    n_rpdo, n_tpdo = len(m._rpdos), len(cbs)
    print(f"bus file {a.bus_file}: {len(m.nodes)} drives, {n_rpdo} RPDOs + SYNC out, {n_tpdo} TPDOs in per cycle")
    print(f"  set_commands + pack ({n_rpdo} RPDOs):  {_per_cycle_us(pack, a.cycles):7.2f} us/cycle")
    print(f"  TPDO unpack ({n_tpdo} frames):          {_per_cycle_us(unpack, a.cycles):7.2f} us/cycle")
    print(f"  whole cycle incl. virtual-bus send:  {_per_cycle_us(cycle, a.cycles // 4):7.2f} us/cycle")
    bus.shutdown()


if __name__ == "__main__":
    main()
