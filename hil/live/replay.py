"""Replay a recorded MF4 into the live Foxglove server, or export it to MCAP for Foxglove
offline: ``robot-hil replay REC.mf4 --live [HOST:]PORT | --mcap OUT.mcap``.

Messages are those of a live run (:mod:`hil.live.publisher`): ``/signals/<group>`` JSON by
signal name, log time = the recording's time (ns); decimated to ``--rate`` per group.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from controller.errors import UserError


def signal_messages(path: Path | str, rate_hz: float | None = None):
    """Yield (topic, log time ns, message dict) of a recorded MF4, in time order per group
    (groups interleaved by time). ``rate_hz``: at most this many messages per second per group."""
    from hil.recording.convert import read_groups
    from hil.signals import Signal

    streams = []
    for names, _units, t, cols in read_groups(path):
        by_group: dict[str, list[int]] = {}
        for i, n in enumerate(names):
            try:
                g = Signal(n, "", "").group
            except Exception:
                g = n.split(".", 1)[0]
            by_group.setdefault(g, []).append(i)
        step = 1
        if rate_hz and t.size > 1:
            dt = float(np.median(np.diff(t)))
            step = max(1, int(round(1.0 / (rate_hz * dt))))
        for g, ix in by_group.items():
            streams.append((g, [(names[i].partition(".")[0], names[i].partition(".")[2], cols[i]) for i in ix],
                            t, step))
    events = []
    for g, chans, t, step in streams:
        for k in range(0, t.size, step):
            events.append((float(t[k]), g, chans, k))
    events.sort(key=lambda e: (e[0], e[1]))
    for tk, g, chans, k in events:
        msg: dict[str, Any] = {"t_s": tk}
        for owner, qty, col in chans:
            v = col[k].item()
            if isinstance(v, float) and not math.isfinite(v):
                v = None
            if qty:
                msg.setdefault(owner, {})[qty] = v
            else:
                msg[owner] = v
        yield f"/signals/{g}", int(round(tk * 1e9)), msg


def _publish(path: Path, ctx: Any, rate_hz: float | None, pace: Callable[[float], None] | None,
             on_start: Callable[[dict], None] | None = None) -> int:
    from foxglove import Channel

    try:
        msgs = list(signal_messages(path, rate_hz))
    except Exception as exc:  # asammdf raises many kinds on a file that is not MF4
        raise UserError(f"{path}: not an MF4 recording ({type(exc).__name__}: {exc})") from None
    chans = {topic: Channel(topic, context=ctx) for topic in dict.fromkeys(m[0] for m in msgs)}
    if on_start is not None:
        on_start(chans)
    for topic, log_time, msg in msgs:
        if pace is not None:
            pace(log_time * 1e-9)
        chans[topic].log(msg, log_time=log_time)
    return len(msgs)


def export_mcap(path: Path | str, out: Path | str, rate_hz: float | None = None) -> int:
    """Write the recording's signals to an MCAP file; returns the number of messages."""
    import foxglove

    ctx = foxglove.Context()
    with foxglove.open_mcap(str(out), allow_overwrite=True, context=ctx):
        return _publish(Path(path), ctx, rate_hz, None)


def replay_live(path: Path | str, host: str = "127.0.0.1", port: int = 0, rate_hz: float | None = 100.0,
                speed: float = 1.0, linger_s: float = 0.5, on_start: Callable[[Any, dict], None] | None = None) -> int:
    """Serve the recording on a Foxglove WebSocket server at ``speed`` x real time."""
    import foxglove

    ctx = foxglove.Context()
    server = foxglove.start_server(name="robot-hil replay", host=host, port=port, context=ctx)
    print(f"replay: Foxglove WebSocket on ws://{host}:{server.port}", file=sys.stderr, flush=True)
    t0: list[float] = []

    def pace(t: float) -> None:
        now = time.perf_counter()
        if not t0:
            t0.append(now - t / speed)
        ahead = t0[0] + t / speed - now
        if ahead > 0:
            time.sleep(ahead)
    try:
        n = _publish(Path(path), ctx, rate_hz, pace,
                     None if on_start is None else (lambda chans: on_start(server, chans)))
        time.sleep(linger_s)  # let the last messages leave before the server stops
        return n
    finally:
        server.stop()


def main(argv: Sequence[str]) -> int:
    from hil.live.config import parse_live

    p = argparse.ArgumentParser(prog="robot-hil replay", description="replay an MF4 recording to Foxglove")
    p.add_argument("recording", metavar="REC.mf4")
    p.add_argument("--live", nargs="?", const="", metavar="[HOST:]PORT", help="serve it on ws://127.0.0.1")
    p.add_argument("--mcap", metavar="OUT", help="export it to an MCAP file for Foxglove offline")
    p.add_argument("--rate", type=float, default=None, metavar="HZ",
                   help="messages per second per signal group (default: every sample for --mcap, 100 live)")
    p.add_argument("--speed", type=float, default=1.0, help="replay speed, x real time (default 1)")
    args = p.parse_args(list(argv))
    rec = Path(args.recording)
    if not rec.is_file():
        raise UserError(f"{rec}: no such recording")
    if args.live is None and args.mcap is None:
        raise UserError("replay: give --live [HOST:]PORT and/or --mcap OUT")
    if not args.speed > 0:
        raise UserError("--speed must be > 0")
    if args.mcap:
        n = export_mcap(rec, args.mcap, args.rate)
        print(f"  MCAP: {args.mcap} ({n} messages)")
    if args.live is not None:
        live = parse_live(args.live)
        n = replay_live(rec, live.host, live.port, args.rate or 100.0, args.speed)
        print(f"  replayed {n} messages")
    return 0
