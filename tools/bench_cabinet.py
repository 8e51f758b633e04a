"""Benchmark of the CAN path, side by side in one run: the per-part costs (the emulated cabinet's
work per SYNC, its plant step, the CiA 402 master's cycle, the CAN monitor's cost per tick on the
loop's side), the lockstep real-time factor in-process and over the loopback hub — the analog
velocity mode −1 (``cabinet_analog.bus.toml``, the default) and CSV (``cabinet.bus.toml``) —, and
real-time rows (skipped slots, lateness) on the real-time bus file (CSV, a SYNC every 3 ms); per
case the cycle's latency (SYNC sent → the last answer received, median and p99).

    python tools/bench_cabinet.py [--seconds 3] [--repeat 7] [--only parts|lockstep|realtime] [--hub-process]

(``--hub-process``: the hub of the "over the hub" rows in a process of its own, as a real-time
bench starts it, instead of a thread of this process, as a lockstep bench does.)

Per-part costs are thread CPU time (``time.thread_time_ns``), min and median of ``--repeat``
batches, on the cabinet's six CiA 402 drives (CSV, hil/benches/cabinet.bus.toml) plus its
accelerometer, the frames fed straight into the receiving code and the frames sent to nowhere:
less sensitive to a loaded machine than wall-clock figures (a case that fails prints n/a).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any, Callable

from hil.bench import Bench
from hil.bench_config import BenchConfig, load_bench, override
from hil.recording.table import RecordingSpec
from hil.stats import summary
from hil.steps import Enable, Wait

ROOT = Path(__file__).resolve().parents[1]
BUS_CSV = str(ROOT / "hil" / "benches" / "cabinet.bus.toml")
BUS_RT = str(ROOT / "hil" / "benches" / "cabinet_rt.bus.toml")
HUB_RT = ROOT / "hil" / "benches" / "cabinet_hub_rt.toml"


def _fmt(v: float | None, spec: str = "8.1f") -> str:
    return "n/a".rjust(int(spec.split(".")[0])) if v is None else format(v, spec)


def _cost(f: Callable[[int], None], n: int, repeat: int) -> tuple[float, float]:
    """(min, median) thread CPU µs per call of ``f(n)`` / n over ``repeat`` batches."""
    f(max(n // 10, 1))  # warm-up
    out = []
    for _ in range(repeat):
        t0 = time.thread_time_ns()
        f(n)
        out.append((time.thread_time_ns() - t0) / n / 1e3)
    out.sort()
    return out[0], out[len(out) // 2]


def parts(n: int, repeat: int) -> list[tuple[str, tuple[float, float] | None]]:
    """The per-part costs (see the module docstring)."""
    import can

    from hil.emulator.plant_clock import WallClock
    from hil.recording.canbus import CanMonitor
    from hil.transport.batch_send import socketcand_commands

    cfg = override(BenchConfig(), backend="cabinet", recording=RecordingSpec(can=False), backend_options={
        "can": {"interface": "virtual", "channel": f"bench-parts-{time.monotonic_ns()}"}, "cabinet": "thread",
        "bus": BUS_CSV, "tpdo_timeout_cycles": 1_000_000})
    rows: list[tuple[str, tuple[float, float] | None]] = []
    with Bench(cfg) as b:
        b.power_on()
        b.run([Enable(), Wait(0.05)])
        cab, m = b.backend.cabinet, b.backend.client.master
        # from here on the frames go straight into the receiving code; nothing is sent
        cab.network.notifier.stop()
        m.network.notifier.stop()
        cab._watch_stop.set()  # no heartbeat check (the master's heartbeat is not heard any more)
        cab._send_frames = m._send_frames = lambda frames: None
        rpdos = [(cid, bytearray(d)) for cid, d in m._pack_frames()[:-1]]
        emu_notify, sync = cab.network.notify, bytearray()

        def emulator(k: int) -> None:
            for _ in range(k):
                for cid, d in rpdos:
                    emu_notify(cid, d, 0.0)
                emu_notify(0x080, sync, 0.0)

        rows.append(("emulator per SYNC, lockstep (6 RPDOs + SYNC -> plant step -> 9 TPDOs)", _cost(emulator, n, repeat)))
        stub = WallClock(lambda: True, 1e-3)
        stub.running = True  # a clock that "runs" without a thread: SYNCs take the real-time path
        cab.clock = stub
        rows.append(("emulator per SYNC, real time (6 RPDOs + SYNC -> latch -> 9 TPDOs)", _cost(emulator, n, repeat)))
        cab.clock = None

        def plant(k: int) -> None:
            for _ in range(k):
                cab._step_plant(1e-3)

        rows.append(("emulator plant step (6 drives + FMU), per wall-clock step", _cost(plant, n, repeat)))
        answers = [(0x180 + i, bytearray(b"\x37\x02" + bytes(6))) for i in range(1, 7)]
        answers += [(cob + 7, bytearray(8)) for cob in (0x180, 0x280, 0x380)]
        cmd = [0.1] * 6
        listener = m.network.listeners[0]  # what the master's bus thread calls per frame
        answer_msgs = [can.Message(arbitration_id=cid, data=d, is_extended_id=False) for cid, d in answers]

        def master_send(k: int) -> None:
            for _ in range(k):
                m.set_commands(cmd)
                m.cycle()

        def master_answers(k: int) -> None:
            for _ in range(k):
                for msg in answer_msgs:
                    listener.on_message_received(msg)

        def master(k: int) -> None:
            master_send(k)
            master_answers(k)

        rows.append(("master per cycle: commands, RPDOs + SYNC packed and sent", _cost(master_send, n, repeat)))
        rows.append(("master per cycle: the 9 answers dispatched (bus thread)", _cost(master_answers, n, repeat)))
        rows.append(("master per cycle, both", _cost(master, n, repeat)))
        frames = [(cid, bytes(d)) for cid, d in rpdos] + [(0x080, b"")] + [(cid, bytes(d)) for cid, d in answers]
        mon = CanMonitor({"interface": "virtual"}, clock=lambda t: t, capacity=1 << 20)
        msgs = [can.Message(arbitration_id=cid, data=d, is_extended_id=False) for cid, d in frames]
        # what the hub delivers to the monitor's socketcand client, one `< frame >` per frame
        wire = [_as_frame(socketcand_commands([f]).decode()) for f in frames]
        from can.interfaces.socketcand.socketcand import convert_ascii_message_to_can_message as parse

        def monitor_virtual(k: int) -> None:
            for _ in range(k):
                mon._tail = mon._head  # drained
                for msg in msgs:
                    mon.on_message_received(msg)

        def monitor_python_can(k: int) -> None:
            for _ in range(k):
                mon._tail = mon._head
                for text in wire:  # python-can's socketcand client parses each frame, then the ring
                    mon.on_message_received(parse(text))

        # the bench's monitor on socketcand: the tap keeps the cycle's read as it came (one
        # entry); the writer parses and packs it
        tap = CanMonitor({"interface": "socketcand", "channel": "vcan0"}, clock=lambda t: t, capacity=1 << 20)
        read = "".join(wire).encode("ascii")

        def monitor_hub(k: int) -> None:
            for _ in range(k):
                tap._tail = tap._head
                tap.on_raw_read(1700000000.0, read)

        def monitor_hub_writer(k: int) -> None:
            for _ in range(k):
                tap.on_raw_read(1700000000.0, read)
                tap.drain()

        cases = (("virtual", monitor_virtual), ("hub: the raw read into the ring", monitor_hub),
                 ("hub, python-can's socketcand client (parse + ring; not used)", monitor_python_can))
        for name, f in cases:
            try:
                lo, med = _cost(f, n, repeat)
                rows.append((f"CAN monitor per tick on the loop's GIL, {name} ({len(frames)} frames per cycle, "
                             f"1 kHz tick)", (lo, med)))
            except Exception as exc:  # a python-can without this parser
                print(f"CAN monitor ({name}): {exc}")
                rows.append((f"CAN monitor per tick, {name}", None))
        rows.append((f"CAN monitor per tick on the writer's side, hub: parse + pack {len(frames)} frames",
                     _cost(monitor_hub_writer, n, repeat)))
    return rows


def _as_frame(send_cmd: str) -> str:
    """A ``< send ID DLC B.. >`` command as the ``< frame ID SEC.USEC B.. >`` a socketcand
    server delivers (what python-can's client parses)."""
    parts = send_cmd.strip("<> ").split()
    data = "".join(f"{int(x, 16):02X}" for x in parts[3:])
    return f"< frame {parts[1]} 1700000000.000000 {data} >"


def _run(cfg: BenchConfig, seconds: float) -> dict[str, Any]:
    with Bench(cfg) as b:
        b.power_on()
        res = b.run([Enable(), Wait(seconds)])
        loop = res.loop.to_dict() if res.loop is not None else {}
        be = b.backend
        n = min(be.cycles, len(be.cycle_ns))
        lat = be.cycle_ns[1:n + 1].astype(float) / 1e3
        return {"ok": res.ok, "message": res.message, "loop": loop, "cycles": be.cycles,
                "missed": be.missed_cycles, "latency_us": summary(lat[lat > 0])}


def end_to_end(seconds: float, realtime: bool, hub_process: bool = False) -> list[tuple[str, dict[str, Any] | str]]:
    """Lockstep: the analog velocity set (the default bus file) and CSV, SYNC every tick; real
    time: CSV with a SYNC every 3 ms; each in-process and over the hub (cabinet process; the hub
    a thread of this process, or with ``hub_process`` a process of its own)."""
    from hil.emulator.hub_process import HubProcess
    from hil.transport.canhub import CanHub

    rows: list[tuple[str, dict[str, Any] | str]] = []
    buses = [("csv", BUS_RT)] if realtime else [("analog", None), ("csv", BUS_CSV)]
    hub_file = load_bench(HUB_RT)
    hub = (HubProcess if hub_process else CanHub)("127.0.0.1", 0).start()
    try:
        for set_name, bus in buses:
            extra = {} if bus is None else {"bus": bus}
            virtual = override(BenchConfig(), backend="cabinet", realtime=realtime, backend_options={
                "can": {"interface": "virtual", "channel": f"bench-{time.monotonic_ns()}"}, "cabinet": "thread",
                **extra})
            opts = {k: v for k, v in hub_file.backend_options.items() if k != "bus"}
            opts = {**opts, "can": {**opts["can"], "port": hub.port}, **extra}
            hubcfg = override(hub_file, realtime=realtime, backend_options=opts)
            for name, cfg in ((f"{set_name}: in-process (virtual bus, cabinet thread)", virtual),
                              (f"{set_name}: cross-process (loopback hub, cabinet process)", hubcfg)):
                try:
                    rows.append((name, _run(cfg, seconds)))
                except Exception as exc:  # a case that cannot start is a row, not the end of the run
                    rows.append((name, f"{type(exc).__name__}: {str(exc).splitlines()[0]}"))
    finally:
        hub.stop()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=3.0, help="run time of each end-to-end case (s)")
    ap.add_argument("--cycles", type=int, default=500, help="cycles per batch of the per-part costs")
    ap.add_argument("--repeat", type=int, default=7, help="batches per per-part cost (min, median)")
    ap.add_argument("--only", choices=("parts", "lockstep", "realtime"))
    ap.add_argument("--hub-process", action="store_true", help="the hub in a process of its own (default: a thread)")
    args = ap.parse_args()
    if args.only in (None, "parts"):
        print(f"{'per-part cost, thread CPU':96s} {'min µs':>8s} {'median µs':>10s}")
        for name, cost in parts(args.cycles, args.repeat):
            lo, med = cost if cost is not None else (None, None)
            print(f"{name:96s} {_fmt(lo)} {_fmt(med, '10.1f')}")
    for rt in (False, True):
        if args.only not in (None, "realtime" if rt else "lockstep"):
            continue
        title = ("real time 1 kHz, SYNC every 3 ms (cabinet_rt.bus.toml)" if rt
                 else "lockstep (virtual time), SYNC every tick (cabinet_analog.bus.toml, cabinet.bus.toml)")
        print(f"\n{title}")
        print(f"{'case':56s} {'ok':>3s} {'ticks':>6s} {'cycles':>7s} {'missed':>7s} {'cyc p50':>8s} {'cyc p99':>8s} "
              f"{'RT factor':>9s} {'skipped':>8s} {'late p50':>9s} {'late p99':>9s} {'work p50':>9s}")
        for name, r in end_to_end(args.seconds, rt, args.hub_process):
            if isinstance(r, str):
                print(f"{name:56s} n/a: {r}")
                continue
            lp, lt, wk = r["loop"], r["loop"].get("lateness_us") or {}, r["loop"].get("work_us") or {}
            cyc = r["latency_us"]
            print(f"{name:56s} {'yes' if r['ok'] else 'NO':>3s} {lp.get('ticks', 0):6d} {r['cycles']:7d} "
                  f"{r['missed']:7d} {_fmt(cyc.get('p50'))} {_fmt(cyc.get('p99'))} "
                  f"{_fmt(lp.get('realtime_factor'), '9.2f')} {lp.get('skipped', 0):8d} "
                  f"{_fmt(lt.get('p50'), '9.1f')} {_fmt(lt.get('p99'), '9.1f')} {_fmt(wk.get('p50'), '9.1f')}")
            if not r["ok"]:
                print(f"{'':56s} ({r['message']})")
    print("\ncyc = a cycle's latency, SYNC sent -> the 6 TPDOs and 3 accelerometer frames answering it received "
          "(µs);\nlate = lateness of the tick's start (µs), work = the tick's work (µs); RT factor = simulated / "
          "wall time;\nmissed = cycles whose answers had not all arrived by the next SYNC (lockstep: waited for). "
          "The machine's\nload shows in every wall-clock figure: quote medians and ratios of one run.")

if __name__ == "__main__":
    main()
