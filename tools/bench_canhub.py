"""Benchmark of the CAN hub: the cross-process round trip of a 13-frame cabinet cycle (SYNC + six
RPDOs from the controller, six TPDOs back from a cabinet peer) through ``robot-hil canhub``, three
processes on the loopback.

    python tools/bench_canhub.py [--cycles 2000] [--drives 6] [--no-tcp-tune]

(``--peer`` is the cabinet side, started by the benchmark itself.)
"""

from __future__ import annotations

import argparse
import queue
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from hil.stats import format_summary, summary
from hil.transport.canhub import DEFAULT_CHANNEL, bus_config, line_reader, quiet_socketcand_logger

_SYNC_ID, _RPDO_BASE, _TPDO_BASE, _NMT_ID = 0x080, 0x200, 0x180, 0x000


def _bench_peer(host: str, port: int, channel: str, n_drives: int, tcp_tune: bool,
                idle_s: float = 30.0) -> int:
    """The cabinet side of the benchmark: after a SYNC and all RPDOs of the cycle, answer with
    one TPDO per drive. Ends on NMT (ID 0) or after ``idle_s`` without traffic."""
    import can

    quiet_socketcand_logger()
    cfg = bus_config((host, port), channel)
    cfg["tcp_tune"] = tcp_tune
    tpdos = [can.Message(arbitration_id=_TPDO_BASE + i + 1, data=bytes(8), is_extended_id=False)
             for i in range(n_drives)]
    with can.Bus(**cfg) as bus:
        print("ready", flush=True)
        got = 0
        while True:
            msg = bus.recv(idle_s)
            if msg is None or msg.arbitration_id == _NMT_ID:
                return 0
            aid = msg.arbitration_id
            if aid == _SYNC_ID:
                got = 0
            elif _RPDO_BASE < aid <= _RPDO_BASE + n_drives:
                tpdos[aid - _RPDO_BASE - 1].data = msg.data  # echo the command as feedback
                got += 1
                if got == n_drives:
                    for t in tpdos:
                        bus.send(t)


def _expect_line(q: Any, pattern: str, timeout: float, what: str) -> re.Match[str]:
    end = time.monotonic() + timeout
    while True:
        try:
            line = q.get(timeout=max(0.01, end - time.monotonic()))
        except queue.Empty:
            raise RuntimeError(f"{what}: no '{pattern}' within {timeout} s") from None
        if line == "":
            raise RuntimeError(f"{what} exited before printing '{pattern}'")
        m = re.search(pattern, line)
        if m:
            return m
        if time.monotonic() > end:
            raise RuntimeError(f"{what}: no '{pattern}' within {timeout} s")


def bench(cycles: int = 2000, warmup: int = 200, n_drives: int = 6, tcp_tune: bool = True,
          channel: str = DEFAULT_CHANNEL) -> dict[str, float]:
    """Cross-process round trip of a cabinet cycle through the hub.

    Three processes: the hub (``python -m hil.transport.canhub --port 0``), the cabinet peer
    (this script with ``--peer``)
    and this process as controller. One cycle = SYNC + ``n_drives`` RPDOs sent, ``n_drives``
    TPDOs received (13 frames for 6 drives); timed from the SYNC send to the last TPDO
    received. Returns :func:`hil.stats.summary` of the round trips in µs and prints it.
    """
    import can

    quiet_socketcand_logger()
    procs: list[subprocess.Popen[str]] = []
    try:
        hub = subprocess.Popen([sys.executable, "-m", "hil.transport.canhub", "--port", "0"],
                               stdout=subprocess.PIPE, text=True)
        procs.append(hub)
        hub_lines = line_reader(hub.stdout)
        m = _expect_line(hub_lines, r"listening on ([\d.]+):(\d+)", 20, "hub")
        host, port = m.group(1), int(m.group(2))
        peer = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--peer",
                                 "--host", host, "--port", str(port), "--channel", channel,
                                 "--drives", str(n_drives)]
                                + ([] if tcp_tune else ["--no-tcp-tune"]),
                                stdout=subprocess.PIPE, text=True)
        procs.append(peer)
        _expect_line(line_reader(peer.stdout), r"ready", 20, "bench peer")
        cfg = bus_config((host, port), channel)
        cfg["tcp_tune"] = tcp_tune
        sync = can.Message(arbitration_id=_SYNC_ID, data=b"", is_extended_id=False)
        rpdos = [can.Message(arbitration_id=_RPDO_BASE + i + 1, data=bytes(8),
                             is_extended_id=False) for i in range(n_drives)]
        samples: list[float] = []
        with can.Bus(**cfg) as bus:
            for k in range(warmup + cycles):
                for r in rpdos:
                    r.data[0:4] = k.to_bytes(4, "little")
                t0 = time.perf_counter_ns()
                bus.send(sync)
                for r in rpdos:
                    bus.send(r)
                got = 0
                while got < n_drives:
                    msg = bus.recv(2.0)
                    if msg is None:
                        raise RuntimeError(f"cycle {k}: only {got}/{n_drives} TPDOs within 2 s")
                    if _TPDO_BASE < msg.arbitration_id <= _TPDO_BASE + n_drives:
                        got += 1
                dt = time.perf_counter_ns() - t0
                if k >= warmup:
                    samples.append(dt / 1e3)
            bus.send(can.Message(arbitration_id=_NMT_ID, data=b"\x02\x00", is_extended_id=False))
        peer.wait(10)
        res = summary(samples)
        frames = 1 + 2 * n_drives
        print(f"canhub bench: {frames}-frame cycle (SYNC + {n_drives} RPDO + {n_drives} TPDO) "
              f"controller -> hub -> cabinet -> hub -> controller, 3 processes, "
              f"tcp_tune={tcp_tune}, {cycles} cycles after {warmup} warm-up")
        print(f"round trip [µs]: {format_summary(res, fmt='.0f')}  mean {res['mean']:.0f}")
        print("(p99.9/max include hypervisor stalls; only p50/p99 are meaningful here)")
        hub.send_signal(signal.SIGINT)
        try:
            print(_expect_line(hub_lines, r"stopped after .*", 10, "hub").group(0))
        except RuntimeError:
            pass
        return res
    finally:
        for p in reversed(procs):
            try:
                p.wait(5)  # the peer ends on NMT, the hub on the SIGINT above
            except subprocess.TimeoutExpired:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cycles", type=int, default=2000, help="timed cycles")
    ap.add_argument("--drives", type=int, default=6, help="drives (2 PDOs each)")
    ap.add_argument("--no-tcp-tune", action="store_true",
                    help="clients without tcp_tune (Nagle on their side; the hub's immediate ACKs keep its cost small)")
    ap.add_argument("--channel", default=DEFAULT_CHANNEL)
    ap.add_argument("--peer", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--host", default="127.0.0.1", help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.peer:
        return _bench_peer(args.host, args.port, args.channel, args.drives, not args.no_tcp_tune)
    try:
        bench(cycles=args.cycles, n_drives=args.drives, tcp_tune=not args.no_tcp_tune, channel=args.channel)
    except (RuntimeError, OSError) as exc:
        print(f"canhub bench: error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
