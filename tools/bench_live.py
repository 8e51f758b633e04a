"""Loop timing at 1 kHz real time with and without ``--live``, side by side in one run.

Usage::

    python tools/bench_live.py [--seconds 5] [--rate 100] [--json]

Cases, each a fresh FMU bench running enable + a joint move + a wait in real time:

* ``no live``: the bench alone;
* ``live + reader``: the live view's helper process (the Foxglove server and publisher), a
  real WebSocket client (a process of its own) subscribed to every topic and reading everything;
* ``live + stalled``: the same, but the client stops reading after subscribing (its socket
  fills; the server drops messages for it).

Prints per case: ticks, overruns, skipped slots, lateness and tick-work p50/p99 (µs), and for
the live cases the messages published, the ring's dropped rows and what the client received.
"""

from __future__ import annotations

import argparse
import json
import struct
import multiprocessing
import sys
import time
from typing import Any

import numpy as np

from hil.bench import Bench
from hil.bench_config import BenchConfig, override
from hil.steps import Enable, MoveJoint, Wait
from hil.live.config import LiveConfig
from hil.stats import summary


def _client(url: str, read: bool, stop: Any, got: Any) -> None:
    """A Foxglove client in its own process (as the Foxglove app is): subscribe to every topic,
    then read all (``got``: the message-data frames received) or, stalled, never read again."""
    from websockets.sync.client import connect

    with connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=5) as ws:
        channels: dict[str, int] = {}
        end = time.monotonic() + 5
        while time.monotonic() < end and "/tf" not in channels:
            m = ws.recv(timeout=5)
            if isinstance(m, str):
                msg = json.loads(m)
                if msg["op"] == "advertise":
                    channels.update({c["topic"]: c["id"] for c in msg["channels"]})
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": i + 1, "channelId": cid}
                                                                 for i, cid in enumerate(channels.values())]}))
        while not stop.is_set():
            if not read:
                time.sleep(0.05)
                continue
            try:
                m = ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            if isinstance(m, bytes) and m[0] == 1:
                struct.unpack_from("<IQ", m, 1)
                got.value += 1


def run_case(name: str, seconds: float, live: LiveConfig | None, client: str | None) -> dict:
    cfg = override(BenchConfig(), realtime=True, live=live)
    res: dict = {"case": name}
    with Bench(cfg) as bench:
        bench.power_on()
        mp = multiprocessing.get_context("spawn")
        stop, got, th = mp.Event(), mp.Value("q", 0), None
        if client is not None:
            th = mp.Process(target=_client, args=(bench.live.url, client == "reader", stop, got), daemon=True)
            th.start()
            while not bench.live.subscribed("joint"):  # the subscription landed
                pass
        q_goal = bench.robot.home + np.radians([30, -15, 20, 10, -10, 45])
        r = bench.run([Enable(), MoveJoint(q_goal=q_goal, speed_scale=0.4), Wait(seconds)])
        rep = bench.reports[-1]
        session = bench.live
        stop.set()
        if th is not None:
            th.join(timeout=5)
            res["client_received"] = got.value
    if session is not None:  # the helper's figures, told at its close
        res["published"] = session.published
        res["ring_dropped"] = session.dropped
    res.update(ok=r.ok, ticks=rep.ticks, overruns=rep.overruns, skipped=rep.skipped,
               lateness_us=summary(rep.lateness_ns / 1e3) if rep.lateness_ns is not None else None,
               work_us=summary(rep.work_ns / 1e3) if rep.work_ns is not None else None)
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=5.0, help="wait after the move, per case (s)")
    p.add_argument("--rate", type=float, default=100.0, help="live publish rate per signal group (Hz)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    live = LiveConfig(rate_hz=args.rate, param_port=-1)
    cases = [run_case("no live", args.seconds, None, None),
             run_case("live + reader", args.seconds, live, "reader"),
             run_case("live + stalled", args.seconds, live, "stalled")]
    if args.json:
        print(json.dumps(cases, indent=2))
        return 0
    print(f"1 kHz real time, FMU bench, enable + joint move + {args.seconds:g} s wait; live at {args.rate:g} Hz/group")
    print(f"{'case':<16} {'ticks':>6} {'overr':>5} {'skip':>5}  {'late p50':>8} {'late p99':>8}  "
          f"{'work p50':>8} {'work p99':>8}  [µs]   published  ring-dropped  received")
    for c in cases:
        la, wo = c["lateness_us"], c["work_us"]
        print(f"{c['case']:<16} {c['ticks']:>6} {c['overruns']:>5} {c['skipped']:>5}  "
              f"{la['p50']:>8.1f} {la['p99']:>8.1f}  {wo['p50']:>8.1f} {wo['p99']:>8.1f}         "
              f"{c.get('published', '-'):>9}  {c.get('ring_dropped', '-'):>12}  {c.get('client_received', '-'):>8}"
              + ("" if c["ok"] else "  RUN FAILED"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
