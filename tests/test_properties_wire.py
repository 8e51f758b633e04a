"""Property-based tests (hypothesis) on the wire: generated CAN frames into the emulated cabinet
and into the CiA 402 master's receive path, generated RS232 byte streams into the controller's
absolute-position reader and into the cabinet's responder, each over the real transport
(python-can ``virtual`` bus, a real pty). Never a traceback out of a receive path, never a hang,
never a value from a bad frame, never motion without a command."""

from __future__ import annotations

import logging
import os
import select
import threading
import time
import tty
from dataclasses import replace
from pathlib import Path

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.robot import default_robot
from hil.backends.rs232_client import SerialLinkError, read_absolute
from hil.emulator.virtual_cabinet import Cabinet
from hil.emulator.cabinet_config import CabinetConfig
from hil.emulator.rs232_responder import PtyResponder
from hil.wire import canopen_frames as P
from hil.wire import rs232 as R
from waiting import wait_for

EXAMPLES = int(os.environ.get("WIRE_EXAMPLES", "25"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
NODES = (1, 2, 3, 4, 5, 6)
ACCEL = 7


# ---------------------------------------------------------------------------- CAN frames
def _bench_ids() -> list[int]:
    """The COB-IDs the bench uses: NMT, SYNC, EMCY, PDOs, SDO, heartbeat of every node."""
    ids = [P.NMT, P.SYNC]
    for n in NODES + (ACCEL,):
        ids += [0x080 + n, P.SDO_RX_BASE + n, P.SDO_TX_BASE + n, 0x700 + n]
        ids += [b + n for b in P.RPDO_BASES + P.TPDO_BASES]
    return ids


@st.composite
def frames(draw) -> can.Message:
    """One CAN frame: 11- or 29-bit, an ID of the bench's or any, DLC 0..8, data or remote."""
    extended = draw(st.booleans()) if draw(st.integers(0, 3)) == 0 else False
    if draw(st.booleans()):
        can_id = draw(st.sampled_from(_bench_ids()))
    else:
        can_id = draw(st.integers(0, (1 << 29) - 1 if extended else 0x7FF))
    remote = draw(st.integers(0, 7)) == 0
    dlc = draw(st.integers(0, 8))
    data = b"" if remote else draw(st.binary(min_size=dlc, max_size=dlc))
    return can.Message(arbitration_id=can_id, is_extended_id=extended, is_remote_frame=remote,
                       dlc=dlc, data=data)


def _commands_a_drive(m: can.Message) -> bool:
    """A frame that can carry a controlword to a drive: a standard data frame on a drive's RPDO
    or SDO request COB-ID (the only ways a controlword reaches the cabinet's drives)."""
    if m.is_extended_id or m.is_remote_frame:
        return False
    return any(m.arbitration_id in (b + n for b in P.RPDO_BASES + (P.SDO_RX_BASE,)) for n in NODES)


class _Errors(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@pytest.fixture(scope="module")
def cabinet_on_bus():
    """(cabinet, a plain bus on its channel, error log records): the drives as they boot (the
    CiA 402 default PDO set)."""
    cfg = {"interface": "virtual", "channel": f"wire-{time.monotonic_ns()}"}
    errors = _Errors()
    logging.getLogger("robot_hil.cabinet").addHandler(errors)
    cab = Cabinet(default_robot(), CabinetConfig(can=cfg, pace_serial=False)).start()
    bus = can.Bus(**cfg)
    try:
        yield cab, bus, errors
    finally:
        bus.shutdown()
        cab.stop()
        logging.getLogger("robot_hil.cabinet").removeHandler(errors)


def _drain(bus: can.BusABC) -> None:
    while bus.recv(0.0) is not None:
        pass


def _reset_and_wait_boot(bus: can.BusABC, nodes) -> None:
    """NMT reset node (all); wait for every node's boot-up (0x700 + n, data 0x00): the cabinet's
    receive thread has then handled every frame sent before."""
    _drain(bus)
    bus.send(can.Message(arbitration_id=P.NMT, is_extended_id=False, data=bytes((0x81, 0))))
    seen: set[int] = set()
    deadline = time.monotonic() + 5.0
    while seen != set(nodes) and time.monotonic() < deadline:
        m = bus.recv(0.1)
        if m is not None and 0x701 <= m.arbitration_id <= 0x77F and bytes(m.data) == b"\x00":
            seen.add(m.arbitration_id - 0x700)
    assert seen == set(nodes), f"boot-up missing from {set(nodes) - seen}"


def _answers_sync(bus: can.BusABC) -> bool:
    """After NMT start: a well-formed SYNC (DLC 0) is answered with every drive's TPDO1 (a
    SYNC counter left by the stream makes the first one a second producer's: up to 3 tries)."""
    bus.send(can.Message(arbitration_id=P.NMT, is_extended_id=False, data=bytes((P.NMT_START, 0))))
    time.sleep(0.02)
    _drain(bus)
    want = {P.TPDO_BASES[0] + n for n in NODES}
    for _ in range(3):
        bus.send(can.Message(arbitration_id=P.SYNC, is_extended_id=False, data=b""))
        seen: set[int] = set()
        deadline = time.monotonic() + 1.0
        while seen != want and time.monotonic() < deadline:
            m = bus.recv(0.05)
            if m is not None and m.arbitration_id in want:
                seen.add(m.arbitration_id)
        if seen == want:
            return True
    return False


def _joints(cab: Cabinet) -> np.ndarray:
    with cab._lock:
        return np.array(cab.plant.outputs()[:6], dtype=float)


@SETTINGS
@given(stream=st.lists(frames(), max_size=40), commands=st.booleans(), started=st.booleans())
def test_random_can_frames_into_the_cabinet(cabinet_on_bus, stream, commands, started):
    """Random frames (with or, when ``commands`` is false, without any standard data frame on a
    drive's RPDO / SDO-request COB-ID) into a running cabinet: nothing is logged as an error out
    of its receive path, it still boots on NMT reset and answers a well-formed SYNC, and when no
    frame could carry a controlword to a drive the plant's joint angles (motor side, rad) are
    exactly unchanged. ``started``: the stream begins with NMT start (all nodes) and ends with
    three SYNCs (DLC 0), so that the SYNCs in it step the drives and the plant."""
    cab, bus, errors = cabinet_on_bus
    if not commands:
        stream = [m for m in stream if not _commands_a_drive(m)]
    _reset_and_wait_boot(bus, NODES + (ACCEL,))
    q0 = _joints(cab)
    n_err = len(errors.records)
    if started:
        stream = [can.Message(arbitration_id=P.NMT, is_extended_id=False, data=bytes((P.NMT_START, 0)))] + stream
        stream += [can.Message(arbitration_id=P.SYNC, is_extended_id=False, data=b"") for _ in range(3)]
    for m in stream:
        bus.send(m)
    _reset_and_wait_boot(bus, NODES + (ACCEL,))
    if not commands:
        assert np.array_equal(_joints(cab), q0), (q0, _joints(cab))
    assert [r.getMessage() for r in errors.records[n_err:]] == []
    assert _answers_sync(bus), "no TPDO1 answer to a well-formed SYNC after the stream"


# ---------------------------------------------------------------------------- RS232: the reader
def _valid_readings(stream: bytes, axis: int) -> set[tuple[int, int]]:
    """Every (multi_turn, single_turn) of a well-formed response for ``axis`` with status 0
    anywhere in ``stream`` (independent of how the reader frames the bytes)."""
    out = set()
    for i in range(len(stream) - R.RESPONSE_LEN + 1):
        try:
            ax, mt, st_, status = R.decode_response(stream[i:i + R.RESPONSE_LEN])
        except R.FrameError:
            continue
        if ax == axis and status == 0:
            out.add((mt, st_))
    return out


@st.composite
def reader_streams(draw) -> bytes:
    """Garbage, corrupted and well-formed responses, concatenated."""
    parts = []
    for _ in range(draw(st.integers(0, 4))):
        kind = draw(st.integers(0, 3))
        if kind == 0:
            parts.append(draw(st.binary(max_size=20)))
        else:
            frame = bytearray(R.encode_response(draw(st.integers(0, 7)), draw(st.integers(-2**15, 2**15 - 1)),
                                                draw(st.integers(0, 2**24 - 1)), draw(st.sampled_from([0, 0, 1]))))
            if kind == 1:  # one byte flipped or the frame cut
                if draw(st.booleans()):
                    k = draw(st.integers(0, len(frame) - 1))
                    frame[k] ^= draw(st.integers(1, 255))
                else:
                    frame = frame[:draw(st.integers(0, len(frame) - 1))]
            parts.append(bytes(frame))
    return b"".join(parts)


TIMEOUT_S = 0.1


@settings(max_examples=EXAMPLES, deadline=None, derandomize=True)
@given(stream=reader_streams(), axis=st.integers(1, 6))
def test_random_rs232_bytes_into_the_reader(stream, axis):
    """A peer on a real pty answers each request with ``stream``: the reader returns a value
    only of a well-formed response for that axis with status 0 in the stream, else raises
    :class:`SerialLinkError` with a one-line message; it always returns (no hang)."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    stop = threading.Event()

    def peer() -> None:
        while not stop.is_set():
            r, _, _ = select.select([master], [], [], 0.02)
            if r:
                try:
                    os.read(master, 64)
                except OSError:
                    return
                os.write(master, stream)

    t = threading.Thread(target=peer, daemon=True)
    t.start()
    result: list = []

    def read() -> None:
        try:
            result.append(read_absolute(os.ttyname(slave), [axis], retries=1, timeout_s=TIMEOUT_S))
        except SerialLinkError as exc:
            result.append(exc)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(20 * TIMEOUT_S + 5.0)  # a hang detector, not a speed bound
    stop.set()
    t.join(1.0)
    os.close(master)
    os.close(slave)
    assert not reader.is_alive(), "read_absolute hung"
    assert len(result) == 1, "read_absolute raised something else than SerialLinkError"
    (res,) = result
    if isinstance(res, SerialLinkError):
        msg = str(res)
        assert msg and "\n" not in msg and f"axis {axis}" in msg
    else:
        (pos,), _used = res
        # (two answers back to back: a frame may straddle them)
        assert (pos.multi_turn, pos.single_turn) in _valid_readings(stream + stream, axis)


# ---------------------------------------------------------------------------- RS232: the responder
def _answer(axis: int) -> tuple[int, int] | None:
    return (axis * 7 - 20, axis * 100003) if 1 <= axis <= 6 else None


def _expected_answers(stream: bytes) -> bytes:
    """The responder's answers by an independent scan: left to right, a well-formed request at
    an STX is answered and skipped, anything else skips one byte; an unfinished tail waits."""
    out = bytearray()
    i = 0
    while i + R.REQUEST_LEN <= len(stream):
        try:
            axis = R.decode_request(stream[i:i + R.REQUEST_LEN])
        except R.FrameError:
            i += 1
            continue
        pos = _answer(axis)
        out += R.encode_response(axis, 0, 0, status=1) if pos is None else R.encode_response(axis, *pos)
        i += R.REQUEST_LEN
    return bytes(out)


@st.composite
def responder_streams(draw) -> bytes:
    parts = []
    for _ in range(draw(st.integers(0, 5))):
        kind = draw(st.integers(0, 2))
        if kind == 0:
            parts.append(draw(st.binary(max_size=12)))
        else:
            frame = bytearray(R.encode_request(draw(st.integers(0, 9))))
            if kind == 1:
                k = draw(st.integers(0, len(frame) - 1))
                frame[k] ^= draw(st.integers(1, 255))
            parts.append(bytes(frame))
    return b"".join(parts)


@pytest.fixture(scope="module")
def responder():
    r = PtyResponder(_answer, pace=False).start()
    yield r
    r.close()


@SETTINGS
@given(stream=responder_streams())
def test_random_rs232_bytes_into_the_responder(responder, stream):
    """The cabinet's responder on a real pty answers exactly the well-formed requests in a random
    stream (an independent scan of it), in order, and nothing else."""
    fd = os.open(responder.path, os.O_RDWR | os.O_NOCTTY)
    try:
        tty.setraw(fd)
        before = responder.requests
        os.write(fd, stream + b"\x00" * R.REQUEST_LEN)  # the pad closes an unfinished tail
        want = _expected_answers(stream + b"\x00" * R.REQUEST_LEN)
        got = bytearray()
        deadline = time.monotonic() + 5.0
        while len(got) < len(want) and time.monotonic() < deadline:
            r, _, _ = select.select([fd], [], [], 0.05)
            if r:
                got += os.read(fd, 256)
        r, _, _ = select.select([fd], [], [], 0.05)  # nothing more comes
        if r:
            got += os.read(fd, 256)
        assert bytes(got) == want
        assert responder.requests - before == len(want) // R.RESPONSE_LEN
    finally:
        os.close(fd)


# ---------------------------------------------------------------------------- CAN: the master's receive path
BUS_CSV = str(Path(__file__).resolve().parents[1] / "hil" / "benches" / "cabinet.bus.toml")


@pytest.fixture(scope="module")
def master_on_bus():
    """(bench, a plain bus on its channel): the cabinet backend on its bus-file CiA 402 master
    (the cabinet in a thread on a virtual bus), booted and powered on, no cycle running."""
    from hil.bench import Bench
    from hil.bench_config import BenchConfig

    can_cfg = {"interface": "virtual", "channel": f"wire-master-{time.monotonic_ns()}"}
    cfg = replace(BenchConfig(), backend="cabinet",
                  backend_options={"can": can_cfg, "cabinet": "thread", "bus": BUS_CSV})
    errors = _Errors()
    loggers = [logging.getLogger(n) for n in ("canopen.network", "robot_hil.canopen_master")]
    for lg in loggers:  # canopen's listener logs a callback's exception as an error
        lg.addHandler(errors)
    b = Bench(cfg)
    b.open()
    b.power_on()
    bus = can.Bus(**can_cfg)
    try:
        yield b, bus, errors
    finally:
        bus.shutdown()
        b.close()
        for lg in loggers:
            lg.removeHandler(errors)


def _quiet_cabinet(m: can.Message) -> bool:
    """Frames that leave the cabinet silent on the TPDO IDs: no standard NMT or SYNC data frame
    (those would make it send TPDOs, or be a second SYNC producer, which loses the link)."""
    return m.is_extended_id or m.is_remote_frame or m.arbitration_id not in (P.NMT, P.SYNC)


@SETTINGS
@given(stream=st.lists(frames().filter(_quiet_cabinet), max_size=40))
def test_random_can_frames_into_the_master(master_on_bus, stream):
    """Random frames into the master's bus (through its python-can bus and 11-bit filter): no
    callback raises (canopen's listener would log it as an error), and the TPDO-mapped feedback (``master.inputs``) ends exactly
    as an independent model says: only standard data frames on a configured TPDO COB-ID with at
    least the mapped length (CiA 301: surplus bytes ignored) set it, last one wins."""
    b, bus, errors = master_on_bus
    n_err = len(errors.records)
    m = b.backend.client.master
    by_cob = {p.cob_id: (i, p) for i, nd in enumerate(m.nodes) for p in nd.tpdo}
    want = {k: list(v) for k, v in m.inputs.items()}
    for f in stream:
        if f.is_extended_id or f.is_remote_frame or f.arbitration_id not in by_cob:
            continue
        i, p = by_cob[f.arbitration_id]
        if len(f.data) < p.layout.size:
            continue
        for o, v in zip(p.objects, p.layout.unpack_from(bytes(f.data))):
            want[o.key][i] = v
    # a last well-formed TPDO with fresh values: once it is in, every earlier frame is too
    i, p = by_cob[min(by_cob)]
    last = p.layout.pack(*(((want[o.key][i] + 1) & 0x7FFF) for o in p.objects))
    stream.append(can.Message(arbitration_id=p.cob_id, is_extended_id=False, data=last))
    for o, v in zip(p.objects, p.layout.unpack_from(last)):
        want[o.key][i] = v
    for f in stream:
        bus.send(f)
    assert wait_for(lambda: {k: list(v) for k, v in m.inputs.items()} == want, 3.0), \
        ({k: list(v) for k, v in m.inputs.items()}, want)
    assert [r.getMessage() for r in errors.records[n_err:]] == []
