"""Live view: a real Foxglove WebSocket client (the ``websockets`` package speaking the
Foxglove protocol) against the bench's server on 127.0.0.1, during a run on the real FMU."""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("foxglove")
from websockets.exceptions import ConnectionClosed  # noqa: E402
from websockets.sync.client import connect  # noqa: E402

from hil.bench import Bench  # noqa: E402
from hil.bench_config import BenchConfig, override  # noqa: E402
from hil.cli import main  # noqa: E402
from hil.helper_process import off_loop_cpus  # noqa: E402
from hil.recorder import load_recording  # noqa: E402
from hil.steps import Enable, MoveJoint, Step, Wait  # noqa: E402
from hil.live.config import LiveConfig, LiveConfigError, parse_live  # noqa: E402
from hil.live.pose import link_points, link_transforms, quaternion  # noqa: E402

SUBPROTOCOL = "foxglove.sdk.v1"
KP = "position_loop.kp_1_s.j1"


class FoxgloveClient:
    """Just enough of the Foxglove WebSocket protocol: advertise, subscribe, message data,
    get/set parameters."""

    def __init__(self, url: str) -> None:
        # close_timeout: a client that stopped reading (its receive queue full) never sees the
        # server's closing frame; the default waits 10 s for it before dropping the connection
        self.ws = connect(url, subprotocols=[SUBPROTOCOL], open_timeout=5, close_timeout=0.5).__enter__()
        self.channels: dict[str, int] = {}
        self.messages: list[tuple[int, int, bytes]] = []  # (subscription, log time ns, payload)
        self.replies: list[dict] = []
        self.status: list[dict] = []
        while "/signals/joint" not in self.channels:
            self._handle(self.ws.recv(timeout=5))

    def _handle(self, m: str | bytes) -> None:
        if isinstance(m, bytes):
            assert m[0] == 1  # message data
            sub, log_time = struct.unpack_from("<IQ", m, 1)
            self.messages.append((sub, log_time, m[13:]))
            return
        msg = json.loads(m)
        if msg["op"] == "advertise":
            self.channels.update({c["topic"]: c["id"] for c in msg["channels"]})
        elif msg["op"] == "parameterValues":
            self.replies.append(msg)
        elif msg["op"] == "status":
            self.status.append(msg)

    def subscribe(self, topic: str, sub_id: int) -> None:
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub_id, "channelId": self.channels[topic]}]}))

    def set_param(self, name: str, value: float, req: str) -> None:
        self.ws.send(json.dumps({"op": "setParameters", "parameters": [{"name": name, "value": value}], "id": req}))

    def pump(self, until, timeout_s: float = 10.0) -> None:
        end = time.monotonic() + timeout_s
        while not until() and time.monotonic() < end:
            try:
                self._handle(self.ws.recv(timeout=0.2))
            except TimeoutError:
                pass
            except ConnectionClosed:
                return

    def close(self) -> None:
        self.ws.close()


def _wait_for_sink(bench: Bench, group: str) -> None:
    end = time.monotonic() + 5
    while not bench.live.subscribed(group):
        assert time.monotonic() < end, "the server never registered the subscription"
        time.sleep(0.01)


def _expected_da(bench: Bench, rec, k: int, kp: float, j: int = 0) -> int:
    """The DA code of joint ``j`` at row ``k`` from the position-loop law with gain ``kp``."""
    r = bench.robot
    ff = bench.controller.loop.config.velocity_feedforward
    e = rec.column(f"joint{j + 1}.q_set_rad")[k] - rec.column(f"joint{j + 1}.q_rad")[k]
    w = r.reducer_ratio[j] * (kp * e + ff * rec.column(f"joint{j + 1}.qd_set_rad_s")[k])
    wmax = r.motor_max_speed_rad_s[j]
    cmax = (1 << (r.da_bits - 1)) - 1
    return int(np.rint(np.clip(w, -wmax, wmax) * cmax / wmax))


def test_client_receives_signals_and_sets_a_gain_seen_in_the_recording():
    live = LiveConfig(signals=("joint*.q_rad", "joint*.da_code"), rate_hz=100.0, pace="realtime", param_port=-1)
    with Bench(override(BenchConfig(), live=live)) as bench:
        bench.power_on()
        client = FoxgloveClient(bench.live.url)
        client.subscribe("/signals/joint", 7)
        client.ws.send(json.dumps({"op": "subscribeParameterUpdates", "parameterNames": [KP]}))
        _wait_for_sink(bench, "joint")
        sent, done = threading.Event(), threading.Event()

        def listen() -> None:  # during the run: read, and set the gain once data flows
            def step():
                if not sent.is_set() and len(client.messages) >= 5:  # early: the move is 0.6 s
                    client.set_param(KP, 120.0, "set1")
                    sent.set()
                return done.is_set() and len(client.replies) >= 2
            client.pump(step, timeout_s=30)

        th = threading.Thread(target=listen)
        th.start()
        q_goal = bench.robot.home + np.radians([40, 0, 0, 0, 0, 0])
        res = bench.run([Enable(), MoveJoint(q_goal=q_goal, speed_scale=0.3), Wait(0.2)])
        done.set()
        th.join()
        client.pump(lambda: len(client.messages) >= bench.tick // 10, 10)  # the rest still on its way
        client.close()
    assert res.ok, res.message
    rec = bench.recorder
    period = bench.period_s
    # signals: every 10th tick (100 Hz at 1 kHz), each value the recorded one, log time = its t
    assert len(client.messages) >= 50
    every = 10
    for sub, log_time, payload in client.messages:
        assert sub == 7
        msg = json.loads(payload)
        k = int(round(msg["t_s"] / period))
        assert k % every == 0
        assert log_time == int(round(msg["t_s"] * 1e9))
        assert msg["t_s"] == rec.column("loop.t_s")[k]
        for i in range(1, 7):
            assert msg[f"joint{i}"]["q_rad"] == rec.column(f"joint{i}.q_rad")[k]
            assert msg[f"joint{i}"]["da_code"] == rec.column(f"joint{i}.da_code")[k]
            assert msg[f"joint{i}"]["follow_err_rad"] == rec.column(f"joint{i}.q_set_rad")[k] - rec.column(f"joint{i}.q_rad")[k]
        assert set(msg) == {"t_s"} | {f"joint{i}" for i in range(1, 7)}
    # the parameter: answered with the new value, applied at one tick, an event there; a
    # client subscribed to it is told once it is in force
    assert client.replies[0]["id"] == "set1"
    assert client.replies[0]["parameters"][0]["value"] == 120.0
    updates = [r["parameters"] for r in client.replies[1:]]  # the server's echo, then ours when applied
    assert updates and all(u == [{"name": KP, "type": "float64", "value": 120.0}] for u in updates)
    events = [e for e in rec.events if e.label.startswith(f"param {KP}")]
    assert [e.label for e in events] == [f"param {KP} 40 → 120"]
    t_applied = events[0].tick
    assert bench.params.changes == [(t_applied, KP, 40.0, 120.0)]
    moving = np.abs(rec.column("joint1.qd_set_rad_s")) > 0
    assert moving[t_applied - 1] and moving[t_applied], "the gain was meant to change during the move"
    da = rec.column("joint1.da_code")
    # the position-loop law with the old gain holds up to the tick before, the new one from it on
    for k in range(t_applied - 5, t_applied):
        assert da[k] == _expected_da(bench, rec, k, 40.0)
    after = range(t_applied, t_applied + 50)
    for k in after:
        assert da[k] == _expected_da(bench, rec, k, 120.0)
    assert any(da[k] != _expected_da(bench, rec, k, 40.0) for k in after)  # the gain does act


def _run(live: LiveConfig | None, stalled_client: bool = False):
    q_goal = BenchConfig().load_robot().home + np.radians([20, -10, 10, 0, 0, 30])
    with Bench(override(BenchConfig(), live=live)) as bench:
        bench.power_on()
        client = None
        if stalled_client:  # subscribes to everything, then never reads again
            client = FoxgloveClient(bench.live.url)
            for i, topic in enumerate(sorted(client.channels)):
                client.subscribe(topic, i + 1)
            for g in bench.live.groups:
                _wait_for_sink(bench, g)
        res = bench.run([Enable(), MoveJoint(q_goal=q_goal), Wait(0.1)])
        if client is not None:
            client.close()
        return res, bench.recorder, None


def test_a_stalled_client_does_not_change_the_run():
    ref, ref_rec, _ = _run(None)
    live = LiveConfig(rate_hz=1000.0, pace="free", param_port=-1)
    res, rec, _ = _run(live, stalled_client=True)
    assert ref.ok and res.ok, (ref.message, res.message)
    assert rec.ticks == ref_rec.ticks
    for name in ("joint1.q_rad", "joint1.da_code", "joint6.q_rad", "tool.accel_x_m_s2"):
        np.testing.assert_array_equal(rec.column(name), ref_rec.column(name))


def test_frames_compose_to_the_forward_kinematics(robot):
    from controller.kinematics import fk

    q = robot.home + np.array([0.3, -0.2, 0.4, 0.5, -0.6, 0.7])
    t = np.eye(4)
    for _parent, _child, m in link_transforms(robot, q):
        t = t @ m
    np.testing.assert_allclose(t, fk(robot, q), atol=1e-12)
    pts = link_points(robot, q)  # the drawn arm ends at the tool
    assert pts.shape == (9, 3)  # world, base, link1..6, tool
    np.testing.assert_allclose(pts[-1], fk(robot, q)[:3, 3], atol=1e-12)
    np.testing.assert_allclose(pts[0], 0.0)
    # quaternion round trip through a rotation matrix
    x, y, z, w = quaternion(t[:3, :3])
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    np.testing.assert_allclose(r, t[:3, :3], atol=1e-12)


def test_spectrum_finds_a_sine_with_its_amplitude():
    from hil.live.publisher import accel_spectrum

    n, dt = 1024, 1e-3
    t = np.arange(n) * dt
    f0 = 16 / (n * dt)  # on a bin: 15.625 Hz
    a = np.column_stack([0.5 * np.sin(2 * np.pi * f0 * t), np.zeros(n), 0.2 * np.cos(2 * np.pi * 2 * f0 * t) + 3.0])
    f, amp = accel_spectrum(a, dt, 100.0)
    assert f[-1] <= 100.0 and f[1] == pytest.approx(1 / (n * dt))
    assert f[np.argmax(amp[:, 0])] == pytest.approx(f0) and amp[:, 0].max() == pytest.approx(0.5, rel=1e-9)
    assert f[np.argmax(amp[:, 2])] == pytest.approx(2 * f0) and amp[:, 2].max() == pytest.approx(0.2, rel=1e-9)
    assert amp[:, 1].max() == 0.0


def test_live_settings_are_checked():
    assert parse_live("") == LiveConfig()
    assert parse_live("9000") == LiveConfig(port=9000)
    assert parse_live("0.0.0.0:9001") == LiveConfig(host="0.0.0.0", port=9001)
    for bad in ("x", "1:2:abc"):
        with pytest.raises(LiveConfigError):
            parse_live(bad)
    with pytest.raises(LiveConfigError):
        LiveConfig(rate_hz=0)
    with pytest.raises(LiveConfigError):
        LiveConfig(pace="fast")


def _layout_paths(node) -> list[str]:
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            if k == "value" and isinstance(v, str) and v.startswith("/"):
                out.append(v)
            else:
                out += _layout_paths(v)
    elif isinstance(node, list):
        for v in node:
            out += _layout_paths(v)
    return out


def test_shipped_layout_names_only_what_the_bench_publishes():
    from pathlib import Path

    import hil.live

    layout = json.loads((Path(hil.live.__file__).parent / "paper_experiment.layout.json").read_text())
    paths = _layout_paths(layout["configById"])
    assert len(paths) > 20
    live = LiveConfig(pace="free", param_port=-1)
    with Bench(override(BenchConfig(), live=live)) as bench:
        bench.power_on()
        client = FoxgloveClient(bench.live.url)
        client.pump(lambda: "/tf" in client.channels and "/analysis/accel_spectrum" in client.channels, 5)
        topics = sorted(client.channels)
        for i, topic in enumerate(topics):
            client.subscribe(topic, i + 1)
        for g in bench.live.groups:
            _wait_for_sink(bench, g)
        bench.params.request(KP, 41.0)  # an event for /events
        res = bench.run([Enable(), MoveJoint(q_goal=bench.robot.home + np.radians([10, 0, 0, 0, 0, 0])), Wait(1.2)])
        client.pump(lambda: len({s for s, _, _ in client.messages}) == len(topics), 10)
        client.close()
    assert res.ok, res.message
    last = {topics[sub - 1]: payload for sub, _, payload in client.messages}
    assert set(last) == set(topics)
    for p in paths:
        topic = next(t for t in topics if p == t or p.startswith(t + "."))
        if client_encoding_is_json(topic):
            node = json.loads(last[topic])
            for part in p[len(topic) + 1:].split("."):
                node = node[part.removesuffix("[:]")]
            assert isinstance(node, list) if p.endswith("[:]") else isinstance(node, (int, float, str)), p


def client_encoding_is_json(topic: str) -> bool:
    return topic not in ("/tf", "/events", "/robot/links")


def test_every_event_reaches_the_live_log_and_the_recording_exactly_once(tmp_path):
    """Events put while the loop runs — by the controller (its list, drained by the bench each
    tick), by a step and by another thread — are published once each to the live log (read by a
    Foxglove client from the helper process, running at the same time) and recorded once each in the MF4 file."""
    from dataclasses import dataclass

    from hil.recorder import load_recording
    from hil.steps import Step

    @dataclass
    class Chatty(Step):
        """For ``n`` ticks: a controller event and a bench event per tick."""

        n: int = 300

        def start(self, bench):
            self.k = 0

        def poll(self, bench):
            bench.controller.events.append((bench.tick, f"ctl {self.k}"))
            bench.mark(f"step {self.k}")
            self.k += 1
            return self.k >= self.n

    live = LiveConfig(rate_hz=50.0, pace="realtime", param_port=-1)  # ~0.3 s: the publisher runs meanwhile
    with Bench(override(BenchConfig(), live=live)) as bench:
        client = FoxgloveClient(bench.live.url)
        client.pump(lambda: "/events" in client.channels, 5)
        client.subscribe("/events", 1)
        time.sleep(0.3)  # the subscription lands before the first event
        done = threading.Event()
        reader = threading.Thread(target=client.pump, args=(done.is_set, 60))
        reader.start()
        bench.record_to(tmp_path, "run")
        bench.power_on()
        stop = threading.Event()
        put: list[str] = []

        def other_thread() -> None:
            i = 0
            while not stop.is_set() and i < 200:
                put.append(f"thread {i}")
                bench.events.put(bench.tick, put[-1])
                i += 1
                time.sleep(0.001)

        th = threading.Thread(target=other_thread)
        th.start()
        res = bench.run([Chatty(), Wait(0.05)])
        stop.set()
        th.join()
        published_during_run = len(client.messages)
        files = bench.write_recording(tmp_path, "run")
        n_events = len(bench.events)
    # the bench closed: the helper published the last events before it ended
    client.pump(lambda: len(client.messages) >= n_events, 5)
    done.set()
    reader.join()
    client.close()
    logged = [_log_message(payload) for _sub, _t, payload in client.messages]
    assert res.ok, res.message
    assert 0 < published_during_run  # the helper published events while the loop ran
    sent = [f"ctl {k}" for k in range(300)] + [f"step {k}" for k in range(300)] + put
    assert put
    recorded = [e.label for e in load_recording(files[0]).events]
    for text in sent:
        assert logged.count(text) == 1, text
        assert recorded.count(text) == 1, text
    # and nothing else twice: the bench's own events (power on, done: ...) too
    assert len(logged) == len(set(logged)) and sorted(logged) == sorted(recorded)


def _varint(b: bytes, i: int) -> tuple[int, int]:
    v = shift = 0
    while True:
        c = b[i]
        i += 1
        v |= (c & 0x7F) << shift
        shift += 7
        if c < 0x80:
            return v, i


def _log_message(payload: bytes) -> str:
    """The ``message`` (field 3) of a protobuf-encoded ``foxglove.Log``."""
    i = 0
    while i < len(payload):
        key, i = _varint(payload, i)
        field, wire = key >> 3, key & 7
        if wire == 0:
            _, i = _varint(payload, i)
        elif wire == 2:
            n, i = _varint(payload, i)
            if field == 3:
                return payload[i:i + n].decode("utf-8")
            i += n
        else:
            i += 8 if wire == 1 else 4
    raise AssertionError("a Log message without text")

# ---------------------------------------------------------------------------- the helper process
# The live view in its own process (hil.live.publisher, fed by hil.live.session): a separate
# process, pinned off the loop's CPU, that owns the Foxglove and parameter servers; parameter
# writes through it (Foxglove client, ``robot-hil param``) validated by the bench's registry and
# applied at a tick start; its death said loudly while the run goes on; never left behind.

def _listening_inode(port: int) -> int:
    """The socket inode listening on 127.0.0.1:``port`` (/proc/net/tcp)."""
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        f = line.split()
        addr, state = f[1], f[3]
        if state == "0A" and int(addr.split(":")[1], 16) == port:
            return int(f[9])
    raise AssertionError(f"nothing listens on port {port}")


def _socket_inodes(pid: int) -> set[int]:
    out = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            out.add(int(target[8:-1]))
    return out


def _gone(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] in "ZX"
    except OSError:
        return True


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc")
def test_the_live_view_is_a_separate_process_pinned_off_the_loop_cpu_owning_the_servers():
    live = LiveConfig(pace="free", param_port=0)
    with Bench(override(BenchConfig(), live=live)) as bench:
        session = bench.live
        pid = session.pid
        assert pid is not None and pid != os.getpid()
        assert int(Path(f"/proc/{pid}/stat").read_text().split(") ")[1].split()[1]) == os.getpid()
        # both servers listen in the helper, not in the bench's process
        for port in (session.port, session.param_port):
            inode = _listening_inode(port)
            assert inode in _socket_inodes(pid) and inode not in _socket_inodes(os.getpid())
        cpus = off_loop_cpus()
        if cpus is None:
            assert session.pinning == "not pinned"
        else:
            assert os.sched_getaffinity(pid) == cpus
            assert max(os.sched_getaffinity(0)) not in cpus   # the loop's CPU ("auto")
            assert session.pinning == f"CPUs {sorted(cpus)}"
        bench.power_on()
        assert bench.run([Enable(), Wait(0.05)]).ok
    assert _gone(pid)   # waited for at the bench's close


class KillLive(Step):
    """SIGKILL the live view's process once the run has gone ``after_s``."""

    label = "kill live view"
    keeps_setpoint = True

    def __init__(self, after_s: float) -> None:
        self.after_s, self.timeout_s = after_s, 10.0

    def start(self, bench) -> None:
        self.at = bench.time_s + self.after_s

    def poll(self, bench) -> bool:
        if bench.time_s >= self.at:
            os.kill(bench.live.pid, signal.SIGKILL)
            return True
        return False


def test_a_killed_live_view_is_said_in_one_line_and_in_the_recording_and_the_run_goes_on(tmp_path, capfd):
    live = LiveConfig(pace="realtime", param_port=0)
    with Bench(override(BenchConfig(), live=live)) as bench:
        session = bench.live
        bench.record_to(tmp_path, "run")
        bench.power_on()
        home = bench.robot.home
        res = bench.run([Enable(), KillLive(0.1), MoveJoint(q_goal=home + np.radians([10, 0, 0, 0, 0, 0])),
                         Wait(0.3)])
        files = bench.write_recording(tmp_path, "run")
    assert res.ok, res.message   # the live view only observes: the run ended as planned
    err = capfd.readouterr().err
    lines = [ln for ln in err.splitlines() if "live view process failed" in ln]
    assert lines == ["robot-hil: warning: the live view process failed (killed by signal 9): "
                     "the run goes on without the live view and its parameter server"]
    assert session.error is not None and "Traceback" not in err
    events = [e for e in load_recording(files[0]).events if e.label.startswith("live view lost")]
    assert [e.label for e in events] == ["live view lost: killed by signal 9"]
    assert _gone(session.pid)


def test_writes_from_a_foxglove_client_and_robot_hil_param_are_validated_by_the_bench_and_applied_at_a_tick_start(capsys):
    live = LiveConfig(pace="free", param_port=0)
    with Bench(override(BenchConfig(), live=live)) as bench:
        bench.power_on()
        client = FoxgloveClient(bench.live.url)
        port = str(bench.live.param_port)
        # between runs: queued, then applied at the start of the run's first tick
        assert main(["param", "--port", port, "set", KP, "55"]) == 0
        assert main(["param", "--port", port, "set", KP, "1e6"]) == 2   # refused by the registry
        client.set_param(KP, -3.0, "bad")                                 # refused too
        client.pump(lambda: any(r.get("id") == "bad" for r in client.replies) and client.status, 10)
        assert bench.params.pending == 1 and bench.controller.loop.config.kp_1_s[0] == 40.0
        tick0 = bench.tick
        res = bench.run([Enable(), Wait(0.05)])
        assert main(["param", "--port", port, "get", KP]) == 0
        client.close()
    assert res.ok, res.message
    text = capsys.readouterr()
    assert f"{KP} := 55 (applied at the next tick)" in text.out and f"{KP} = 55" in text.out
    refusal = [ln for ln in text.err.splitlines() if "outside" in ln]
    assert len(refusal) == 1 and "1e+06 1/s is outside [0.1, 1000] 1/s" in refusal[0]
    [status] = client.status
    assert "-3 1/s is outside" in status["message"] and "\n" not in status["message"]
    [reply] = [r for r in client.replies if r.get("id") == "bad"]
    assert reply["parameters"] == [{"name": KP, "type": "float64", "value": 55.0}]  # the queued value
    assert bench.params.changes == [(tick0, KP, 40.0, 55.0)]   # at the first tick's start
    assert bench.controller.loop.config.kp_1_s[0] == 55.0


def test_the_live_view_never_outlives_a_killed_bench(tmp_path):
    script = tmp_path / "bench.py"
    script.write_text(textwrap.dedent("""
        import sys, time
        from hil.bench import Bench
        from hil.bench_config import BenchConfig, override
        from hil.live.config import LiveConfig
        bench = Bench(override(BenchConfig(), live=LiveConfig(pace="free"))).open()
        print(bench.live.pid, flush=True)
        time.sleep(60)
    """))
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            env=env, text=True)
    try:
        helper = int(proc.stdout.readline())
        assert not _gone(helper)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        end = time.monotonic() + 20
        while not _gone(helper) and time.monotonic() < end:
            time.sleep(0.05)
        assert _gone(helper)
    finally:
        proc.kill()
        proc.wait()


def test_an_event_put_from_another_thread_reaches_the_client_once_with_its_tick_time():
    """A bench event (here from another thread, between runs) goes to the helper once, with
    the time of the tick it was put before."""
    live = LiveConfig(pace="free", param_port=-1)
    with Bench(override(BenchConfig(), live=live)) as bench:
        client = FoxgloveClient(bench.live.url)
        client.pump(lambda: "/events" in client.channels, 5)
        client.subscribe("/events", 1)
        time.sleep(0.3)
        bench.power_on()
        assert bench.run([Enable(), Wait(0.05)]).ok
        tick = bench.tick
        th = threading.Thread(target=bench.events.put, args=(tick, "hello from a thread"))
        th.start()
        th.join()
        client.pump(lambda: any(b"hello from a thread" in p for _, _, p in client.messages), 5)
        time.sleep(0.1)  # a second copy would be there by now
        client.pump(lambda: False, 0.2)
        client.close()
    hits = [(t, p) for _, t, p in client.messages if b"hello from a thread" in p]
    assert len(hits) == 1 and hits[0][0] == int(round(tick * bench.period_s * 1e9))
    assert _log_message(hits[0][1]) == "hello from a thread"
