"""The CAN path without python-can's per-frame client: the socketcand reader (a canopen
network's receiving thread on a socketcand bus), a hub's in-process clients (``attach``,
``LocalHubBus``, the bus monitor) and a waiting thread that serves the hub (``serve_until``).

The reference is python-can's own socketcand client: what it receives through the hub over TCP
is what the reader and the in-process clients must hand over. All traffic is on 127.0.0.1.
"""

from __future__ import annotations

import random
import socket
import threading
import time

import can
import canopen
import numpy as np
import pytest

from hil.recording.canbus import CanMonitor
from hil.transport.bus_thread import RECV_CYCLE_S, connect
from hil.transport.batch_send import batch_sender
from hil.transport.canhub import PUMP_PARK_S, CanHubError, bus_config, in_process_hub, quiet_socketcand_logger
from hil.transport.local_bus import LocalHubBus, open_bus
from hil.transport.socketcand_reader import FrameDispatcher, SocketcandReader
from waiting import wait_for

quiet_socketcand_logger()


def _frames(seed: int, n: int) -> list[can.Message]:
    """Random data frames (11- and 29-bit IDs, 0..8 bytes), reproducible from ``seed``."""
    rng = random.Random(seed)
    out = []
    for _ in range(n):
        ext = rng.random() < 0.3
        out.append(can.Message(arbitration_id=rng.randrange(1 << 29 if ext else 1 << 11), is_extended_id=ext,
                               data=bytes(rng.randrange(256) for _ in range(rng.randrange(9)))))
    return out


def _key(m: can.Message) -> tuple:
    return m.arbitration_id, m.is_extended_id, m.dlc, bytes(m.data)


class _Frames:
    """A listener with ``on_frame`` (the fast path) that keeps what it got."""

    def __init__(self) -> None:
        self.got: list[tuple[int, bytes, float]] = []
        self.stopped = False

    def on_frame(self, cid: int, data, stamp: float) -> None:
        self.got.append((cid, bytes(data), stamp))

    def __call__(self, msg: can.Message) -> None:  # extended frames come as messages
        self.got.append((msg.arbitration_id | 1 << 31, bytes(msg.data), msg.timestamp))

    def stop(self) -> None:
        self.stopped = True


def _recv_all(bus: can.BusABC, n: int, timeout_s: float = 5.0) -> list[can.Message]:
    out: list[can.Message] = []
    end = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        m = bus.recv(0.1)
        if m is not None:
            out.append(m)
    return out


# ----------------------------------------------------------------------------- the reader
@pytest.mark.parametrize("seed", [1, 2])
def test_reader_hands_over_what_python_cans_client_receives(hub, seed):
    """Random frames from a python-can client: python-can's socketcand recv (the reference) and
    the reader (on another connection) see the same frames, in order, with the same stamps."""
    sender = can.Bus(**bus_config(hub))
    reference = can.Bus(**bus_config(hub))
    ours = can.Bus(**bus_config(hub))
    fast, slow = _Frames(), can.BufferedReader()
    reader = SocketcandReader(ours, [fast, slow]).start()
    try:
        sent = _frames(seed, 300)
        for m in sent:
            sender.send(m)
        ref = _recv_all(reference, len(sent))
        assert [_key(m) for m in ref] == [_key(m) for m in sent], f"seed {seed}"
        assert wait_for(lambda: len(fast.got) == len(sent)), (seed, len(fast.got))
        # the fast listener: standard frames through on_frame, extended ones as messages
        want = [(m.arbitration_id | (1 << 31 if m.is_extended_id else 0), bytes(m.data), m.timestamp) for m in ref]
        assert fast.got == want, f"seed {seed}"
        # a plain python-can listener gets messages equal to python-can's own
        mine = [slow.get_message(1.0) for _ in sent]
        assert [(_key(m), m.timestamp, m.is_rx, m.channel) for m in mine] == \
               [(_key(m), m.timestamp, m.is_rx, m.channel) for m in ref], f"seed {seed}"
        assert reader.malformed == 0
    finally:
        reader.stop()
        for b in (sender, reference, ours):
            b.shutdown()
    assert fast.stopped  # as python-can's Notifier: stop() stops the listeners


def test_reader_applies_the_bus_filters_as_python_can_does(hub):
    filters = [{"can_id": 0x180, "can_mask": 0x780, "extended": False}, {"can_id": 0x1000, "can_mask": 0x1000}]
    sender = can.Bus(**bus_config(hub))
    reference = can.Bus(**bus_config(hub), can_filters=filters)
    ours = can.Bus(**bus_config(hub), can_filters=filters)
    got = can.BufferedReader()
    reader = SocketcandReader(ours, [got]).start()
    try:
        sent = _frames(7, 400)
        for m in sent:
            sender.send(m)
        sender.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=b"end"))
        ref = []
        while not ref or ref[-1].data != b"end":
            m = reference.recv(5.0)
            assert m is not None
            ref.append(m)
        mine = []
        while not mine or mine[-1].data != b"end":
            m = got.get_message(5.0)
            assert m is not None
            mine.append(m)
        assert [_key(m) for m in mine] == [_key(m) for m in ref]
        assert len(ref) < len(sent)  # the filters did drop frames
    finally:
        reader.stop()
        for b in (sender, reference, ours):
            b.shutdown()


def test_reader_joins_elements_split_across_segments_and_sees_the_server_go():
    """A socketcand server (raw socket) that splits a frame across two writes, then closes."""
    srv = socket.create_server(("127.0.0.1", 0))
    port = srv.getsockname()[1]

    def serve() -> None:
        c, _ = srv.accept()
        with c:
            c.sendall(b"< hi >")
            assert c.recv(64).startswith(b"< open")
            c.sendall(b"< ok >")
            assert c.recv(64).startswith(b"< rawmode")
            c.sendall(b"< ok >")
            time.sleep(0.05)
            c.sendall(b"< frame 123 1.5 01020")
            time.sleep(0.05)
            c.sendall(b"3 >< frame 7FF 2.25  >< error 1 3.0 >")
            time.sleep(0.05)

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    bus = can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="x")
    fast = _Frames()
    errors = can.BufferedReader()
    reader = SocketcandReader(bus, [fast])
    reader.add_listener(errors)
    reader.start()
    try:
        assert wait_for(lambda: reader.closed_why is not None)
        assert fast.got[:2] == [(0x123, b"\x01\x02\x03", 1.5), (0x7FF, b"", 2.25)]
        frames = [errors.get_message(0.5) for _ in range(3)]  # the plain listener: all three
        assert [m.is_error_frame for m in frames] == [False, False, True]
        assert "closed" in reader.closed_why
    finally:
        reader.stop()
        bus.shutdown()
        srv.close()
        t.join(5)


def test_a_network_on_socketcand_reads_with_the_reader_and_stops_quickly(hub):
    net = canopen.Network(can.Bus(**bus_config(hub)))
    connect(net)
    try:
        assert isinstance(net.notifier, SocketcandReader)
        t0 = time.monotonic()
    finally:
        net.disconnect()
    assert time.monotonic() - t0 < 10 * RECV_CYCLE_S + 1.0  # not python-can's 1 s recv wait


# ----------------------------------------------------------------------------- in-process clients
def test_local_bus_and_tcp_clients_exchange_the_same_frames(hub):
    """A LocalHubBus sends to TCP clients and receives from them: python-can's own client over
    TCP (the reference) sees the same frames; the sender never sees its own."""
    local = open_bus(bus_config(hub))
    assert isinstance(local, LocalHubBus)
    tcp, ref = can.Bus(**bus_config(hub)), can.Bus(**bus_config(hub))
    try:
        sent = _frames(3, 200)
        for m in sent:
            local.send(m)
        assert [_key(m) for m in _recv_all(tcp, len(sent))] == [_key(m) for m in sent]
        assert [_key(m) for m in _recv_all(ref, len(sent))] == [_key(m) for m in sent]
        back = _frames(4, 200)
        for m in back:
            tcp.send(m)
        from_ref = _recv_all(ref, len(back))
        got = _recv_all(local, len(back))
        assert [(_key(m), m.timestamp) for m in got] == [(_key(m), m.timestamp) for m in from_ref]
        assert local.recv(0.05) is None  # nothing of its own
        for bad in (can.Message(arbitration_id=1, is_remote_frame=True, is_extended_id=False),
                    can.Message(arbitration_id=0x800, is_extended_id=False, check=False),
                    can.Message(arbitration_id=1 << 29, is_extended_id=True, check=False)):
            with pytest.raises(can.CanOperationError):
                local.send(bad)
        assert tcp.recv(0.05) is None  # none of them went out
    finally:
        for b in (local, tcp, ref):
            b.shutdown()


def test_open_bus_goes_local_only_for_a_hub_of_this_process(hub):
    assert in_process_hub("localhost", hub.port) is hub
    assert in_process_hub("127.0.0.1", hub.port + 1 if hub.port < 65535 else 1) is None
    b = open_bus({**bus_config(hub), "interface": "virtual", "channel": "not-the-hub"})
    try:
        assert not isinstance(b, LocalHubBus)
    finally:
        b.shutdown()


def test_batch_sender_on_a_local_bus_sends_the_cycle_in_order(hub):
    local = open_bus(bus_config(hub))
    tcp = can.Bus(**bus_config(hub))
    try:
        send = batch_sender(local)
        cycle = [(0x201 + i, bytes([i] * (i + 2))) for i in range(6)] + [(0x080, b"")]
        send(cycle)
        got = _recv_all(tcp, len(cycle))
        assert [(m.arbitration_id, bytes(m.data)) for m in got] == cycle
        with pytest.raises(ValueError):
            send([(0x800, b"")])  # not an 11-bit ID: refused, nothing sent
        assert tcp.recv(0.05) is None
    finally:
        local.shutdown()
        tcp.shutdown()


def test_a_stopped_hub_refuses_local_sends(hub):
    local = open_bus(bus_config(hub))
    hub.stop()
    with pytest.raises(can.CanOperationError):
        local.send(can.Message(arbitration_id=1, is_extended_id=False))
    with pytest.raises(CanHubError):
        hub.attach("vcan0", lambda w, r: None)
    local.shutdown()


def _drain(mon: CanMonitor, n: int, timeout_s: float = 5.0) -> np.ndarray:
    parts, end = [], time.monotonic() + timeout_s
    while sum(len(p) for p in parts) < n and time.monotonic() < end:
        parts.append(mon.drain())
        time.sleep(0.01)
    return np.concatenate(parts)


def test_the_monitor_on_a_hub_of_this_process_keeps_what_a_tcp_monitor_keeps(hub):
    """The recording's bus monitor attaches to the hub in this process: the frames it logs are
    the ones a monitor over TCP logs (ID, length, data, in order)."""
    cfg = bus_config(hub)
    local_mon = CanMonitor(cfg, clock=lambda t: t).start()
    assert not isinstance(local_mon._bus, can.BusABC)  # the hub's own client, no socket
    tcp_mon = CanMonitor(cfg, clock=lambda t: t)  # the same monitor, made to go over TCP
    from hil.transport.socketcand_tap import SocketcandTap

    tcp_mon._bus = SocketcandTap(cfg["host"], cfg["port"], cfg["channel"], tcp_mon.on_raw_read).start()
    a, b = can.Bus(**cfg), open_bus(cfg)
    try:
        sent = _frames(5, 120)
        for k, m in enumerate(sent):
            (a if k % 2 else b).send(m)
        ours, theirs = _drain(local_mon, len(sent)), _drain(tcp_mon, len(sent))
        cols = ("id", "ide", "dlc", "len")
        assert len(ours) == len(sent) == len(theirs)
        for c in cols:
            assert ours[c].tolist() == theirs[c].tolist()
        assert ours["data"].tolist() == theirs["data"].tolist()
    finally:
        local_mon.stop()
        tcp_mon.stop()
        a.shutdown()
        b.shutdown()


def test_a_frames_client_gets_parsed_frames_and_a_failing_one_is_dropped(hub):
    got: list[tuple] = []
    port = hub.attach("vcan0", on_frames=got.extend)
    bad = hub.attach("vcan0", on_frames=lambda frames: 1 / 0)
    tcp = can.Bus(**bus_config(hub))
    try:
        tcp.send(can.Message(arbitration_id=0x1ABCDEF, is_extended_id=True, data=b"\x01\x02"))
        tcp.send(can.Message(arbitration_id=0x12, is_extended_id=False, data=b""))
        assert wait_for(lambda: len(got) == 2)
        assert [(cid, ext, data) for cid, ext, _, data in got] == [(0x1ABCDEF, True, b"\x01\x02"), (0x12, False, b"")]
        assert wait_for(lambda: bad.closed)
        assert not port.closed
    finally:
        tcp.shutdown()
        port.shutdown()
    with pytest.raises(ValueError):
        hub.attach("vcan0", lambda w, r: None, on_frames=got.extend)


# ----------------------------------------------------------------------------- serve_until
def test_serve_until_routes_on_the_waiting_thread_and_the_hub_goes_on_after(hub):
    """A waiting thread serves the hub: the frame that sets its event is routed on that thread;
    with nothing to route it returns False at its timeout; afterwards the hub's own thread
    routes again (TCP to TCP) with nobody serving it."""
    done = threading.Event()
    where: list[str] = []

    def on_frames(frames: list) -> None:
        where.append(threading.current_thread().name)
        done.set()

    port = hub.attach("vcan0", on_frames=on_frames)
    a, b = can.Bus(**bus_config(hub)), can.Bus(**bus_config(hub))
    try:
        assert hub.serve_until(done, 0.05) is False  # nothing sent
        a.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=b"\x01"))
        assert hub.serve_until(done, 5.0) is True
        assert where == [threading.current_thread().name]
        assert hub.serve_until(done, 0.0) is True  # set already
        time.sleep(PUMP_PARK_S)
        a.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b"\x02"))
        got = _recv_all(b, 2)  # the first one, then the second: the hub's thread serves again
        assert [m.arbitration_id for m in got] == [0x100, 0x101]
        assert wait_for(lambda: len(where) == 2) and where[1] != threading.current_thread().name
    finally:
        port.shutdown()
        a.shutdown()
        b.shutdown()


def test_a_second_thread_serving_at_the_same_time_only_waits(hub):
    first, second = threading.Event(), threading.Event()
    port = hub.attach("vcan0", on_frames=lambda frames: (first.set(), second.set()))
    a = can.Bus(**bus_config(hub))
    results: list[bool] = []
    t = threading.Thread(target=lambda: results.append(hub.serve_until(first, 5.0)))
    try:
        t.start()
        assert wait_for(lambda: hub._pump_lock.locked())
        timer = threading.Timer(0.1, lambda: a.send(can.Message(arbitration_id=7, is_extended_id=False)))
        timer.start()
        assert hub.serve_until(second, 5.0) is True  # fell back to waiting on its event
        t.join(5)
        timer.join(5)
        assert results == [True]
    finally:
        port.shutdown()
        a.shutdown()


def test_a_canopen_network_on_a_local_bus_has_no_reader_thread(hub):
    bus = open_bus(bus_config(hub))
    net = canopen.Network(bus)
    before = threading.active_count()
    connect(net)
    try:
        assert isinstance(net.notifier, FrameDispatcher) and not isinstance(net.notifier, SocketcandReader)
        assert threading.active_count() == before
        heard: list[tuple[int, bytes]] = []
        net.subscribe(0x701, lambda cid, data, ts: heard.append((cid, bytes(data))))
        tcp = can.Bus(**bus_config(hub))
        tcp.send(can.Message(arbitration_id=0x701, is_extended_id=False, data=b"\x05"))
        assert wait_for(lambda: heard == [(0x701, b"\x05")])
        net.send_message(0x000, bytes((0x01, 0)))  # NMT start all, through the hub
        m = tcp.recv(5.0)
        assert m is not None and (m.arbitration_id, bytes(m.data)) == (0, b"\x01\x00")
        tcp.shutdown()
    finally:
        net.disconnect()


# ----------------------------------------------------------------------------- the hub's fast path
def _spelling(rng: random.Random, cid: int, data: bytes) -> bytes:
    """One legal ``< send >`` of an 11-bit frame as some client might write it: hex in either
    case, with or without leading zeros, any run of spaces."""
    def hx(v: int, width: int) -> str:
        t = f"{v:0{rng.choice([0, width])}x}"
        return t.upper() if rng.random() < 0.5 else t

    sp = lambda: " " * rng.randint(1, 3)  # noqa: E731
    body = "send" + sp() + hx(cid, 3) + sp() + str(len(data)) + "".join(sp() + hx(b, 2) for b in data)
    return f"<{sp()}{body}{sp()}>".encode("ascii")


@pytest.mark.parametrize("seed", [11, 12])
def test_the_hub_delivers_every_spelling_as_socketcand_writes_frames(hub, seed):
    """Reads of send commands in random legal spellings — IDs never seen (checked element by
    element) and the same again (the one-pass path) — come out of the hub as the reference
    ``< frame %03X SECS.USECS DATA >`` (upper-case data, no padding in the ID beyond 3 digits)
    to a TCP client, and as the same frames to an in-process client."""
    rng = random.Random(seed)
    got: list[tuple] = []
    port = hub.attach("vcan0", on_frames=got.extend)
    rx = can.Bus(**bus_config(hub))
    raw, text = _raw(hub), _raw(hub)
    try:
        frames = [(rng.randrange(0x800), bytes(rng.randrange(256) for _ in range(rng.randrange(9))))
                  for _ in range(40)]
        for _ in range(2):  # first unseen IDs, then the same again
            raw.sendall(b"".join(_spelling(rng, cid, d) for cid, d in frames))
        want = [(cid, d) for cid, d in frames] * 2
        msgs = _recv_all(rx, len(want))
        assert [(m.arbitration_id, bytes(m.data)) for m in msgs] == want, f"seed {seed}"
        assert all(not m.is_extended_id for m in msgs)
        assert wait_for(lambda: len(got) == len(want))
        assert [(cid, ext, data) for cid, ext, _, data in got] == [(c, False, d) for c, d in want]
        assert [stamp for _, _, stamp, _ in got] == [m.timestamp for m in msgs]  # the same stamp, to the µs
        assert hub.stats().malformed == 0
        wire = b""
        while wire.count(b">") < len(want):
            wire += text.recv(65536)
        ref = [b"< frame %03X %s %s >" % (m.arbitration_id, f"{m.timestamp:.6f}".encode(), bytes(m.data).hex().upper().encode())
               for m in msgs]
        assert wire == b"".join(ref), f"seed {seed}"
    finally:
        raw.close()
        text.close()
        rx.shutdown()
        port.shutdown()


def _raw(hub) -> socket.socket:
    """A raw socketcand client in raw mode (the handshake as python-can does it)."""
    s = socket.create_connection(("127.0.0.1", hub.port), timeout=5)
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    for send, want in ((None, b"< hi >"), (b"< open vcan0 >", b"< ok >"), (b"< rawmode >", b"< ok >")):
        if send:
            s.sendall(send)
        assert s.recv(64) == want
    return s
