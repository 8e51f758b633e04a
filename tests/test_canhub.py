"""The loopback socketcand hub, driven by python-can's own socketcand client and by raw sockets.

All traffic is TCP on 127.0.0.1 with ephemeral ports; every wait is bounded; no timing asserts.
"""

from __future__ import annotations

import logging
import os
import queue
import random
import re
import signal
import socket
import subprocess
import sys
import time
from typing import Callable, Iterator

import can
import pytest

from hil.transport.canhub import (
    CanHub,
    line_reader,
    CanHubError,
    bus_config,
    main,
    quiet_socketcand_logger,
)
from waiting import wait_for

quiet_socketcand_logger()

# A python-can tool that knows nothing of the bench: echoes every frame with ID + 1, ends on ID 0.
ECHO_SCRIPT = r"""
import sys, logging
import can
logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)
bus = can.Bus(interface="socketcand", host=sys.argv[1], port=int(sys.argv[2]),
              channel="vcan0", tcp_tune=True)
print("ready", flush=True)
try:
    while True:
        m = bus.recv(20.0)
        if m is None or m.arbitration_id == 0:
            break
        bus.send(can.Message(arbitration_id=m.arbitration_id + 1, data=m.data,
                             is_extended_id=m.is_extended_id))
finally:
    bus.shutdown()
"""

# Writes bursts of 20 frames on a raw connection for at most argv[2] seconds.
FLOOD_SCRIPT = r"""
import socket, sys, time
s = socket.create_connection(("127.0.0.1", int(sys.argv[1])), timeout=5)
s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
s.recv(256); s.sendall(b"< open vcan0 >"); s.recv(256); s.sendall(b"< rawmode >"); s.recv(256)
burst = b"< send 300 4 1 2 3 4 >" * 20
end = time.monotonic() + float(sys.argv[2])
while time.monotonic() < end:
    s.sendall(burst)
    time.sleep(0.0002)
"""


# ----------------------------------------------------------------------------- helpers
# (``hub``, a loopback hub on an ephemeral port, comes from conftest.py)
@pytest.fixture
def open_bus() -> Iterator[Callable[..., can.BusABC]]:
    made: list[can.BusABC] = []

    def make(h: CanHub, channel: str = "vcan0") -> can.BusABC:
        b = can.Bus(**bus_config(h, channel))
        made.append(b)
        return b

    yield make
    for b in made:
        b.shutdown()


def _raw_client(h: CanHub, channel: str = "vcan0", rcvbuf: int | None = None) -> socket.socket:
    """Handshake exactly as python-can does: one recv per reply, exact comparison."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    if rcvbuf is not None:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.settimeout(5.0)
    s.connect(("127.0.0.1", h.port))
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    assert s.recv(256) == b"< hi >"
    s.sendall(f"< open {channel} >".encode())
    assert s.recv(256) == b"< ok >"
    s.sendall(b"< rawmode >")
    assert s.recv(256) == b"< ok >"
    return s


def _read_elements(s: socket.socket, n: int, timeout: float = 5.0) -> list[bytes]:
    buf = b""
    end = time.monotonic() + timeout
    while buf.count(b">") < n and time.monotonic() < end:
        s.settimeout(max(0.01, end - time.monotonic()))
        try:
            chunk = s.recv(65536)
        except socket.timeout:
            break
        if not chunk:
            break
        buf += chunk
    return re.findall(rb"<[^<>]*>", buf)


def _msg(aid: int, data: bytes, ext: bool) -> can.Message:
    return can.Message(arbitration_id=aid, data=data, is_extended_id=ext)


def _wait_line(q: "queue.Queue[str]", pattern: str, timeout: float = 20.0) -> re.Match[str]:
    end = time.monotonic() + timeout
    seen = []
    while time.monotonic() < end:
        try:
            line = q.get(timeout=max(0.01, end - time.monotonic()))
        except queue.Empty:
            break
        if line == "":
            break
        seen.append(line)
        m = re.search(pattern, line)
        if m:
            return m
    raise AssertionError(f"no line matching {pattern!r}; got {seen!r}")


def _stop(p: subprocess.Popen) -> int:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
    try:
        return p.wait(10)
    except subprocess.TimeoutExpired:
        p.kill()
        return p.wait(10)


# ----------------------------------------------------------------------------- python-can <-> hub
def _frames_for_test() -> list[tuple[int, bool, bytes]]:
    rng = random.Random(7)
    frames = [(0x000, False, b""), (0x7FF, False, bytes(8)), (0x080, False, b""),
              (0x00000000, True, b"\x00"), (0x1FFFFFFF, True, b"\xff" * 8),
              (0x123, False, b"\x00\x0f\xf0\xff\x01\x10\xab\xcd")]  # unpadded hex on the wire
    for dlc in range(9):
        for ext in (False, True):
            aid = rng.randrange(0x20000000 if ext else 0x800)
            frames.append((aid, ext, bytes(rng.randrange(256) for _ in range(dlc))))
    return frames


def test_two_buses_both_directions_bit_exact(hub, open_bus):
    a, b = open_bus(hub), open_bus(hub)
    other = open_bus(hub, "vcan1")
    frames = _frames_for_test()
    for src, dst in ((a, b), (b, a)):
        t0 = time.time()
        for aid, ext, data in frames:
            src.send(_msg(aid, data, ext))
        for aid, ext, data in frames:
            m = dst.recv(5.0)
            assert m is not None, "frame lost"
            assert (m.arbitration_id, m.is_extended_id, bytes(m.data), m.dlc) == \
                (aid, ext, data, len(data))
            assert not m.is_remote_frame and not m.is_error_frame and m.is_rx
            assert t0 - 1.0 <= m.timestamp <= time.time() + 1.0  # hub's time.time()
        assert src.recv(0.1) is None, "the sender must not receive its own frame"
    assert other.recv(0.2) is None, "another channel must see nothing"
    st = hub.stats()
    assert st.frames_received == 2 * len(frames)
    assert st.frames_forwarded == 2 * len(frames)
    assert st.clients == 3 and st.malformed == 0


def test_fan_out_to_every_other_client(hub, open_bus):
    a, b, c = open_bus(hub), open_bus(hub), open_bus(hub)
    a.send(_msg(0x181, b"\x01\x02", False))
    for rx in (b, c):
        m = rx.recv(5.0)
        assert m is not None and m.arbitration_id == 0x181 and bytes(m.data) == b"\x01\x02"
    assert a.recv(0.1) is None
    assert hub.stats().frames_forwarded == 2


def test_wire_format_exact(hub, open_bus):
    r = _raw_client(hub)
    a = open_bus(hub)
    a.send(_msg(0x080, b"", False))
    a.send(_msg(0x1ABCDEF, b"\x00\x0f\xff", True))
    a.send(_msg(0x7, b"\x5a", False))
    e = _read_elements(r, 3)
    assert len(e) == 3, e
    assert re.fullmatch(rb"< frame 080 \d+\.\d{6}  >", e[0]), e[0]  # DLC 0: two spaces
    assert re.fullmatch(rb"< frame 01ABCDEF \d+\.\d{6} 000FFF >", e[1]), e[1]
    assert re.fullmatch(rb"< frame 007 \d+\.\d{6} 5A >", e[2]), e[2]
    # raw client -> python-can, in both spellings socketcand accepts
    r.sendall(b"< send 7ff 0 >< send 00000001 2 a BC >\n< send 1 1 0F >")
    got = [a.recv(5.0) for _ in range(3)]
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got] == [
        (0x7FF, False, b""), (0x1, True, b"\x0a\xbc"), (0x1, False, b"\x0f")]
    r.close()


def test_echo_and_bcmmode(hub, open_bus):
    r = _raw_client(hub)
    a = open_bus(hub)
    r.sendall(b"< echo >")
    assert _read_elements(r, 1) == [b"< echo >"]
    r.sendall(b"< bcmmode >")
    assert _read_elements(r, 1) == [b"< ok >"]
    a.send(_msg(0x100, b"\x01", False))
    assert wait_for(lambda: hub.stats().frames_received == 1)  # the hub has handled it
    assert _read_elements(r, 1, timeout=0.3) == []  # BCM mode: no subscriptions, nothing
    r.sendall(b"< rawmode >")
    assert _read_elements(r, 1) == [b"< ok >"]
    a.send(_msg(0x101, b"\x02", False))
    e = _read_elements(r, 1)
    assert len(e) == 1 and e[0].startswith(b"< frame 101 ")
    r.close()


def test_notifier_listener_sees_traffic(hub, open_bus):
    a, b, mon = open_bus(hub), open_bus(hub), open_bus(hub)
    reader = can.BufferedReader()
    notifier = can.Notifier(mon, [reader], timeout=0.05)
    try:
        a.send(_msg(0x201, b"\x11" * 8, False))
        b.send(_msg(0x181, b"\x22" * 8, False))
        a.send(_msg(0x18FF0001, b"\x33", True))
        got = [reader.get_message(5.0) for _ in range(3)]
    finally:
        notifier.stop()
    assert sorted(m.arbitration_id for m in got) == [0x181, 0x201, 0x18FF0001]


def test_can_logger_tool_sees_traffic(hub, open_bus):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen(
        [sys.executable, "-m", "can.logger", "-i", "socketcand", "-c", "vcan0",
         "--bus-kwargs", "host=127.0.0.1", f"port={hub.port}", "tcp_tune=True"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        lines = line_reader(p.stdout)
        _wait_line(lines, r"Connected to")
        a, b = open_bus(hub), open_bus(hub)
        for i in range(5):
            a.send(_msg(0x101 + i, bytes([i]), False))
        b.send(_msg(0x1ABCDE00, b"\xde\xad", True))
        seen: set[int] = set()
        end = time.monotonic() + 10
        while len(seen) < 6 and time.monotonic() < end:
            try:
                line = lines.get(timeout=max(0.01, end - time.monotonic()))
            except queue.Empty:
                break
            m = re.search(r"ID:\s+([0-9a-fA-F]+)\s", line)
            if m:
                seen.add(int(m.group(1), 16))
        assert seen == {0x101, 0x102, 0x103, 0x104, 0x105, 0x1ABCDE00}
    finally:
        _stop(p)


def test_join_while_traffic_flows(hub, open_bus):
    """Clients joining a busy bus: python-can's handshake reads the '< ok >' of rawmode with one
    recv and compares it exactly; a frame forwarded right behind it would break it (measured:
    ~3 % of joins fail without the hub's join hold). A raw flooder in another process writes
    bursts while python-can clients join; every join must succeed and then see traffic."""
    p = subprocess.Popen([sys.executable, "-c", FLOOD_SCRIPT, str(hub.port), "20"])
    try:
        assert wait_for(lambda: hub.stats().frames_received > 0, 10.0)
        for i in range(60):
            nb = can.Bus(**bus_config(hub))  # raises CanError if the handshake is broken
            try:
                if i % 10 == 0:  # (each wait costs the 0.1 s hold of a silent newcomer)
                    m = nb.recv(5.0)
                    assert m is not None and m.arbitration_id == 0x300
            finally:
                nb.shutdown()
        assert hub.stats().malformed == 0
    finally:
        p.kill()
        p.wait(10)


# ----------------------------------------------------------------------------- across processes
def test_cross_process_round_trips(hub, open_bus):
    p = subprocess.Popen([sys.executable, "-c", ECHO_SCRIPT, "127.0.0.1", str(hub.port)],
                         stdout=subprocess.PIPE, text=True)
    try:
        _wait_line(line_reader(p.stdout), r"ready")
        ctl = open_bus(hub)
        for i in range(200):
            ext = i % 2 == 1
            aid = (0x1000000 + 2 * i) if ext else (0x100 + 2 * i)
            data = bytes((i + k) & 0xFF for k in range(i % 9))
            ctl.send(_msg(aid, data, ext))
            m = ctl.recv(5.0)
            assert m is not None, f"round trip {i} not answered"
            assert (m.arbitration_id, m.is_extended_id, bytes(m.data)) == (aid + 1, ext, data)
        ctl.send(_msg(0, b"", False))
        assert p.wait(10) == 0
    finally:
        _stop(p)


def test_cli_main_runs_until_interrupted(open_bus):
    p = subprocess.Popen([sys.executable, "-m", "hil.transport.canhub", "--port", "0"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = line_reader(p.stdout)
        m = _wait_line(lines, r"listening on 127\.0\.0\.1:(\d+)")
        port = int(m.group(1))
        cfg_line = _wait_line(lines, r"python-can: can\.Bus\(.*\)").group(0)
        assert "interface='socketcand'" in cfg_line and f"port={port}" in cfg_line
        assert "tcp_tune=True" in cfg_line
        a, b = open_bus((CanHub(port=port))), open_bus(CanHub(port=port))
        a.send(_msg(0x123, b"\x01", False))
        assert b.recv(5.0) is not None
        p.send_signal(signal.SIGINT)
        rc = p.wait(10)
        err = p.stderr.read()
        assert rc == 0, f"exit code {rc}, stderr: {err}"
        assert _wait_line(lines, r"stopped after .*1 frames in, 1 delivered")
    finally:
        _stop(p)


def test_cli_refuses_non_loopback_and_busy_port(capsys):
    assert main(["--host", "0.0.0.0", "--port", "0"]) == 2
    assert "non-loopback" in capsys.readouterr().err
    with CanHub(port=0) as h:
        assert main(["--port", str(h.port)]) == 2
        assert "already in use" in capsys.readouterr().err


# ----------------------------------------------------------------------------- robustness
def test_malformed_input_counted_and_resynchronised(hub, open_bus, caplog):
    caplog.set_level(logging.WARNING, logger="hil.transport.canhub")
    a, b = open_bus(hub), open_bus(hub)
    r = _raw_client(hub)
    bad = [b"junk ",                                   # bytes outside an element
           b"< send 123 2 01 >",                       # DLC 2, one byte
           b"< send 1234 1 00 >",                      # 4-digit ID: neither 11 nor 29 bit
           b"< send 800 0 >",                          # standard ID above 0x7FF
           b"< send 123 9 1 2 3 4 5 6 7 8 9 >",        # DLC 9
           b"< send 12g 0 >",                          # not hex
           b"< bogus >",                               # unknown command
           b"< >",                                     # empty element
           b"< send 123 1 100 >",                      # data byte with 3 digits
           b"< send 123 8 1 2 "]                       # cut off by the next '<'
    r.sendall(b"".join(bad) + b"< send 321 1 42 >")
    for rx in (a, b):
        m = rx.recv(5.0)
        assert m is not None and m.arbitration_id == 0x321 and bytes(m.data) == b"\x42"
    assert wait_for(lambda: hub.stats().malformed == len(bad)), hub.stats()
    r.sendall(b"< fdsend 123 1 1 00 >< sendrtr 123 0 >")
    assert wait_for(lambda: hub.stats().unsupported == 2), hub.stats()
    assert "malformed input" in caplog.text
    # the offender keeps its connection and everybody keeps working
    a.send(_msg(0x111, b"\x01", False))
    assert b.recv(5.0).arbitration_id == 0x111
    e = _read_elements(r, 1)
    assert len(e) == 1 and e[0].startswith(b"< frame 111 ")
    assert hub.stats().dropped == 0
    r.close()


def test_unresynchronisable_stream_drops_only_that_client(hub, open_bus):
    a, b = open_bus(hub), open_bus(hub)
    r = _raw_client(hub)
    r.sendall(b"< send " + b"1" * 400)  # no '>' and no further '<'
    assert wait_for(lambda: hub.stats().dropped == 1), hub.stats()
    r.settimeout(5.0)
    assert r.recv(100) == b""  # closed by the hub
    r.close()
    a.send(_msg(0x222, b"", False))
    assert b.recv(5.0).arbitration_id == 0x222


def test_disconnect_mid_frame(hub, open_bus):
    a, b = open_bus(hub), open_bus(hub)
    r = _raw_client(hub)
    r.sendall(b"< send 123 8 01 02")
    time.sleep(0.05)
    r.close()
    assert wait_for(lambda: hub.stats().clients == 2), hub.stats()
    # a python-can client vanishing while frames are in flight to it
    gone = can.Bus(**bus_config(hub))
    for i in range(50):
        a.send(_msg(0x10, bytes([i]), False))
    gone.shutdown()
    assert wait_for(lambda: hub.stats().clients == 2), hub.stats()
    for _ in range(50):
        assert b.recv(5.0) is not None
    a.send(_msg(0x333, b"\x03", False))
    assert b.recv(5.0).arbitration_id == 0x333
    assert hub.running


def test_slow_receiver_overruns_without_blocking_others(open_bus):
    with CanHub(port=0, max_backlog_bytes=4096, sndbuf_bytes=8192) as h:
        a, b = open_bus(h), open_bus(h)
        stalled = _raw_client(h, rcvbuf=4096)  # never reads
        time.sleep(3 * h.join_grace_s)  # the join hold shares the backlog bound: let it end
        try:
            sent = 0
            while h.stats().overruns == 0 and sent < 40_000:
                for _ in range(100):
                    a.send(_msg(0x400, b"\x00" * 8, False))
                sent += 100
                for _ in range(100):
                    assert b.recv(5.0) is not None  # the healthy receiver gets everything
            assert h.stats().overruns > 0
            assert h.stats().clients == 3
        finally:
            stalled.close()


def test_too_many_clients(open_bus):
    with CanHub(port=0, max_clients=2) as h:
        open_bus(h), open_bus(h)
        with pytest.raises(can.CanError, match="too many clients"):
            can.Bus(**bus_config(h))
        assert h.stats().rejected == 1


def test_restricted_channels():
    with CanHub(port=0, channels={"vcan0"}) as h:
        ok = can.Bus(**bus_config(h, "vcan0"))
        ok.shutdown()
        with pytest.raises(can.CanError, match="unknown channel"):
            can.Bus(**bus_config(h, "can7"))
        assert h.stats().rejected == 1


def test_port_in_use_and_non_loopback():
    with CanHub(port=0) as h1:
        with pytest.raises(CanHubError, match="already in use"):
            CanHub(port=h1.port).start()
    with pytest.raises(CanHubError, match="non-loopback"):
        CanHub(host="0.0.0.0", port=0).start()
    with pytest.raises(ValueError):
        CanHub(port=70000)


def test_lifecycle_and_config():
    h = CanHub(port=0)
    assert not h.running
    h.start()
    try:
        assert h.running and h.port != 0
        with pytest.raises(RuntimeError):
            h.start()
        cfg = bus_config(h, "vcan3")
        assert cfg == {"interface": "socketcand", "host": "127.0.0.1", "port": h.port,
                       "channel": "vcan3", "tcp_tune": True}
    finally:
        h.stop()
    h.stop()  # idempotent
    assert not h.running
    assert bus_config(("127.0.0.1", 1234))["port"] == 1234


def test_quiet_socketcand_logger(caplog):
    lg = quiet_socketcand_logger()
    quiet_socketcand_logger()
    assert lg.name == "can.interfaces.socketcand.socketcand"
    assert len([f for f in lg.filters if type(f).__name__ == "_DropIncomplete"]) == 1
    with caplog.at_level(logging.WARNING, logger=lg.name):
        lg.warning("Got incomplete message => waiting for more data")
        lg.warning("Invalid Frame: < nonsense >")
    assert "Got incomplete" not in caplog.text
    assert "Invalid Frame" in caplog.text


# ----------------------------------------------------------------------------- one write per cycle
def test_a_cycles_frames_in_one_write_reach_a_python_can_client_in_order(hub, open_bus):
    """hil.transport.batch_send on python-can's socketcand bus: the commands are python-can's
    own (its converter is the reference), all frames of the batch go out in one socket write,
    and another python-can client receives every frame, in order, bit-exact."""
    from can.interfaces.socketcand.socketcand import convert_can_message_to_ascii_message

    from hil.transport.batch_send import batch_sender, socketcand_commands

    frames = [(0x200 + i, bytes(range(i, i + i % 9))) for i in range(1, 13)] + [(0x080, b"")]
    ref = "".join(convert_can_message_to_ascii_message(_msg(cid, d, False)) for cid, d in frames)
    assert socketcand_commands(frames) == ref.encode("ascii")
    tx, rx = open_bus(hub), open_bus(hub)
    writes = []
    sock = tx._SocketCanDaemonBus__socket

    class Counting:  # the socket, counting writes
        def __getattr__(self, name):
            return getattr(sock, name)

        def sendall(self, data):
            writes.append(data)
            return sock.sendall(data)

    tx._SocketCanDaemonBus__socket = Counting()
    send = batch_sender(tx)
    send(frames)
    got = [rx.recv(5.0) for _ in frames]
    tx._SocketCanDaemonBus__socket = sock
    assert len(writes) == 1
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == frames


def test_batch_send_on_another_bus_sends_each_frame():
    from hil.transport.batch_send import batch_sender

    ch = f"batch-{time.monotonic_ns()}"
    with can.Bus(interface="virtual", channel=ch) as tx, can.Bus(interface="virtual", channel=ch) as rx:
        frames = [(0x181, b"\x01\x02\x03"), (0x080, b""), (0x7FF, bytes(8))]
        batch_sender(tx)(frames)
        got = [rx.recv(1.0) for _ in frames]
        assert [(m.arbitration_id, bytes(m.data), m.dlc, m.is_extended_id) for m in got] == \
            [(cid, d, len(d), False) for cid, d in frames]


def test_hub_process_forwards_between_python_can_clients_and_ends_with_stop(open_bus):
    """The hub in a process of its own (what a real-time bench starts): python-can clients
    exchange frames through it; stop() ends the process; a second hub on its port is refused
    with EADDRINUSE."""
    import errno

    from hil.emulator.hub_process import HubProcess

    hp = HubProcess("127.0.0.1", 0).start()
    try:
        assert hp.port > 0
        a, b = open_bus((hp.host, hp.port)), open_bus((hp.host, hp.port))
        a.send(_msg(0x181, b"\x01\x02\x03", False))
        m = b.recv(5.0)
        assert m is not None and (m.arbitration_id, bytes(m.data)) == (0x181, b"\x01\x02\x03")
        with pytest.raises(CanHubError) as exc:
            HubProcess("127.0.0.1", hp.port).start()
        assert exc.value.errno == errno.EADDRINUSE
        proc = hp._proc
    finally:
        hp.stop()
    assert proc.poll() is not None
