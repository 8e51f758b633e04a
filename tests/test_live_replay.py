"""Replay of an MF4 recording: exported to MCAP (read back with the independent ``mcap``
reader) and served to a real Foxglove WebSocket client."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

pytest.importorskip("foxglove")

from hil.cli import main  # noqa: E402
from hil.live.replay import replay_live  # noqa: E402
from hil.recording.mf4 import ChannelGroup, Mf4Stream  # noqa: E402
from hil.signals import Signal  # noqa: E402

PERIOD = 1e-3


def _recording(path):
    sigs = (Signal("joint1.q_rad", "rad", "q1"), Signal("joint2.q_rad", "rad", "q2"),
            Signal("tool.accel_x_m_s2", "m/s^2", "ax"))
    t = np.arange(200) * PERIOD
    v = np.column_stack([np.sin(7 * t), np.cos(3 * t), 0.1 * np.arange(200.0)])
    with Mf4Stream(path, [ChannelGroup("1 kHz", sigs)]) as f:
        f.append(0, t, v)
    return t, v


def test_mcap_export_round_trip(tmp_path, capsys):
    mcap_reader = pytest.importorskip("mcap.reader")
    rec = tmp_path / "rec.mf4"
    t, v = _recording(rec)
    out = tmp_path / "rec.mcap"
    assert main(["replay", str(rec), "--mcap", str(out), "--rate", "100"]) == 0
    assert "(40 messages)" in capsys.readouterr().out  # 2 groups x 0.2 s at 100 Hz
    got: dict[str, list] = {}
    with open(out, "rb") as f:
        for _schema, channel, message in mcap_reader.make_reader(f).iter_messages():
            got.setdefault(channel.topic, []).append((message.log_time, json.loads(message.data)))
    assert set(got) == {"/signals/joint", "/signals/tool"}
    joint = got["/signals/joint"]
    assert [k for k, _ in joint] == [int(round(t[k] * 1e9)) for k in range(0, 200, 10)]
    for (_log_time, msg), k in zip(joint, range(0, 200, 10)):
        assert msg["t_s"] == t[k]
        assert msg["joint1"]["q_rad"] == v[k, 0] and msg["joint2"]["q_rad"] == v[k, 1]
    assert [m["tool"]["accel_x_m_s2"] for _, m in got["/signals/tool"]] == list(v[::10, 2])


def test_replay_serves_a_real_client(tmp_path):
    from test_live import FoxgloveClient

    rec = tmp_path / "rec.mf4"
    t, v = _recording(rec)
    box: dict = {}

    def on_start(server, chans):  # before the first message: a client subscribes to the joints
        c = FoxgloveClient(f"ws://127.0.0.1:{server.port}")
        c.subscribe("/signals/joint", 3)
        end = time.monotonic() + 5
        while not chans["/signals/joint"].has_sinks() and time.monotonic() < end:
            time.sleep(0.01)
        box["client"] = c
        box["pump"] = threading.Thread(target=lambda: c.pump(lambda: len(c.messages) >= 10, timeout_s=10))
        box["pump"].start()

    n = {}
    th = threading.Thread(target=lambda: n.setdefault("n", replay_live(rec, rate_hz=50.0, speed=1.0,
                                                                       on_start=on_start)))
    th.start()
    th.join()
    c = box["client"]
    box["pump"].join()
    c.close()
    assert n["n"] == 20
    assert [lt for _, lt, _ in c.messages] == [int(round(t[k] * 1e9)) for k in range(0, 200, 20)]
    assert [json.loads(p)["joint1"]["q_rad"] for _, _, p in c.messages] == list(v[::20, 0])
