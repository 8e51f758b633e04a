"""The passive socketcand tap (hil.transport.socketcand_tap) and the bus monitor on it.

Truth: python-can's own socketcand client — its parser for the same bytes, and a python-can
client on the same hub channel seeing the same frames. All traffic is TCP on 127.0.0.1."""

from __future__ import annotations

import threading

import can
import pytest
from can.interfaces.socketcand.socketcand import convert_ascii_message_to_can_message
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.recording.canbus import READ_BYTES, CanMonitor, frames_of_reads, read_records
from hil.transport.canhub import CanHub, bus_config, quiet_socketcand_logger
from hil.transport.socketcand_tap import SocketcandTap, TapError, parse_elements, parse_frames
from waiting import wait_for

quiet_socketcand_logger()

frame_st = st.tuples(st.booleans(), st.integers(0, 0x1FFFFFFF), st.binary(max_size=8),
                     st.integers(0, 2_000_000_000), st.integers(0, 999_999))


def _element(ext: bool, cid: int, data: bytes, secs: int, usecs: int) -> str:
    """A socketcand ``< frame >`` as the hub writes it (11-bit: 3 digits, 29-bit: 8)."""
    ident = f"{cid:08X}" if ext else f"{cid & 0x7FF:03X}"
    return f"< frame {ident} {secs}.{usecs:06d} {data.hex().upper()} >"


@settings(max_examples=200, deadline=None)
@given(st.lists(frame_st, max_size=12), st.sampled_from(["", "< ok >", "< echo >", "< error 1 2.0 >"]))
def test_parse_frames_reads_what_python_can_reads(frames, other):
    elements = [_element(*f) for f in frames]
    raw = (other + "".join(elements)).encode("ascii")
    mine = parse_frames(raw)
    theirs = [convert_ascii_message_to_can_message(e) for e in elements]
    assert [(i, x, d) for i, x, _, d in mine] == [(m.arbitration_id, m.is_extended_id, bytes(m.data))
                                                for m in theirs]
    assert [s for _, _, s, _ in mine] == [m.timestamp for m in theirs]


@settings(max_examples=50, deadline=None)
@given(st.lists(st.lists(frame_st, max_size=120), max_size=4))
def test_reads_split_for_shared_memory_keep_every_frame(reads):
    """A read longer than a record is split at element ends; the frames and their times come
    back as the whole reads give them (the writer process parses what the bench packed)."""
    raws = [("".join(_element(*f) for f in frames) + "< echo >").encode("ascii") for frames in reads]
    recs = read_records([(float(k), 1e9 + k, raw) for k, raw in enumerate(raws)])
    assert all(len(r) <= READ_BYTES for r in recs["raw"])
    got = frames_of_reads(recs, 8, wire_stamps=False)
    want = [(i, x, d, float(k)) for k, raw in enumerate(raws) for i, x, _, d in parse_frames(raw)]
    assert [(int(r["id"]), bool(r["ide"]), bytes(r["data"][:r["len"]]), float(r["t"])) for r in got] == want


@pytest.fixture
def hub():
    with CanHub("127.0.0.1", 0, join_grace_s=60.0) as h:  # a hold no test waits out
        yield h


def test_the_tap_sees_a_clients_frames_at_once_and_in_order(hub):
    reads: list[bytes] = []
    tap = SocketcandTap("127.0.0.1", hub.port, "vcan0", lambda wall_s, raw: reads.append(raw)).start()
    sender = can.Bus(**bus_config(hub, "vcan0"))
    other = can.Bus(**bus_config(hub, "vcan1"))
    try:
        sent = [(0x080, b""), (0x181, bytes(range(8))), (0x1ABCDEF0, b"\x01\x02")]
        for cid, d in sent:
            sender.send(can.Message(arbitration_id=cid, data=d, is_extended_id=cid > 0x7FF))
        other.send(can.Message(arbitration_id=0x123, data=b"\x09", is_extended_id=False))
        # the hub holds frames for a new raw client until it sends something: the tap's echo
        # ended the hold, so the frames come long before the 60 s grace
        assert wait_for(lambda: len(parse_frames(b"".join(reads))) >= len(sent), 10.0)
    finally:
        tap.shutdown()
        sender.shutdown()
        other.shutdown()
    assert [(i, d) for i, _, _, d in parse_frames(b"".join(reads))] == sent  # another channel: nothing
    assert all(r.endswith(b">") for r in reads)  # whole elements only


def test_the_tap_refuses_a_server_that_does_not_speak_socketcand():
    srv = __import__("socket").create_server(("127.0.0.1", 0))
    port = srv.getsockname()[1]

    def answer():
        c, _ = srv.accept()
        c.sendall(b"HTTP/1.0 400 Bad Request\r\n\r\n>")
        c.close()

    threading.Thread(target=answer, daemon=True).start()
    with pytest.raises(TapError, match="expected < hi >"):
        SocketcandTap("127.0.0.1", port, "vcan0", lambda *_: None).start()
    srv.close()


def test_the_tap_refuses_an_unknown_channel():
    with CanHub("127.0.0.1", 0, channels={"vcan0"}) as h:
        with pytest.raises(TapError, match="expected < ok >"):
            SocketcandTap("127.0.0.1", h.port, "can9", lambda *_: None).start()


@pytest.mark.parametrize("wire_stamps", [False, True])
def test_the_monitor_on_socketcand_logs_what_a_python_can_client_sees(wire_stamps):
    reads: list[float] = []

    def clock(wall_s: float) -> float:   # called once per read, at receipt
        reads.append(wall_s)
        return wall_s + 1000.0 if wire_stamps else float(len(reads))

    with CanHub("127.0.0.1", 0) as hub:   # the default hold: python-can's client never sends
        mon = CanMonitor(bus_config(hub, "vcan0"), clock, wire_stamps=wire_stamps).start()
        watch = can.Bus(**bus_config(hub, "vcan0"))
        sender = can.Bus(**bus_config(hub, "vcan0"))
        seen: list[can.Message] = []
        try:
            for k in range(50):
                sender.send(can.Message(arbitration_id=0x200 + k % 7, data=bytes([k] * (k % 9)),
                                        is_extended_id=False))
            while len(seen) < 50 and (m := watch.recv(10.0)) is not None:
                seen.append(m)
        finally:
            sender.shutdown()
            watch.shutdown()
            mon.stop()   # what the tap's socket still holds is kept
    rec = mon.drain()
    assert len(seen) == 50
    assert [(int(r["id"]), bytes(r["data"][:r["len"]]), int(r["dlc"]), int(r["dir"]), int(r["ide"])) for r in rec] == \
        [(m.arbitration_id, bytes(m.data), m.dlc, 0, 0) for m in seen]
    if wire_stamps:   # each frame at its hub time stamp on the clock's axis
        assert list(rec["t"]) == pytest.approx([m.timestamp + 1000.0 for m in seen], abs=1e-6)
    else:             # each frame at its read's time
        assert set(rec["t"]) <= set(range(1, len(reads) + 1)) and list(rec["t"]) == sorted(rec["t"])


def test_parse_elements_sorts_frames_errors_replies_and_junk():
    """Frames in order, an error frame with its place among them, replies dropped, anything
    else (an odd number of data digits among it) kept as not understood."""
    raw = (b"< ok >< frame 123 1.5 0102 >< error 1 2.0 >< echo >< frame 1ABCDEF0 2.5  >"
           b"< frame 7FF 3.0 012 >< bogus >")
    frames, errors, bad = parse_elements(raw)
    assert frames == [(0x123, False, 1.5, b"\x01\x02"), (0x1ABCDEF0, True, 2.5, b"")]
    assert errors == [(1, 1, 2.0)]
    assert bad == [b"frame 7FF 3.0 012", b" bogus "]
    assert parse_frames(raw) == frames
