"""Streaming MF4 recording: bit-exact through asammdf (an independent reader), ring drops,
flat memory, decimation, events/metadata, unfinalised files, conversion."""

import os
import shutil
import threading
import tracemalloc
from xml.etree import ElementTree

import numpy as np
import pytest
from asammdf import MDF

from hil.backends.fmu import MONITOR_SIGNALS
from hil.recording.convert import convert, read_groups
from hil.recording.mf4 import ChannelGroup, Mf4Stream
from hil.recording.ring import RowRing
from hil.recording.stream import StreamRecorder
from hil.signals import Signal, bench_registry
from memory_probe import live_blocks, rss_bytes

PERIOD = 0.001


def _rows(reg, n, seed=0):
    """Rows as the bench would fill them: floats anywhere (with -0, inf, nan, subnormals),
    integers in the integer signals."""
    rng = np.random.default_rng(seed)
    rows = rng.standard_normal((n, len(reg))) * 10.0 ** rng.integers(-300, 300, (n, len(reg)))
    for j, s in enumerate(reg):
        if s.dtype != "f8":
            info = np.iinfo(np.dtype(s.dtype))
            rows[:, j] = rng.integers(max(info.min, -2**40), min(info.max, 2**40), n)
    j = reg.index("joint1.q_rad")
    rows[:4, j] = [-0.0, np.inf, -np.inf, 5e-324]
    rows[4, j] = np.nan
    return rows


def _record(path, sel, rows, **kw):
    rec = StreamRecorder(path, sel, period_s=PERIOD, ring_s=len(rows) * PERIOD + 1, **kw)
    for k, r in enumerate(rows):
        assert rec.record(k, r)
    return rec


def test_round_trip_through_asammdf_is_bit_exact(tmp_path):
    reg = bench_registry(MONITOR_SIGNALS, extras=True)
    rows = _rows(reg, 3000)
    sel = reg.select("*")
    rec = _record(tmp_path / "r.mf4", sel, rows, metadata={"robot": "r6", "seed": 7, 'a "<key>" & more': "<R&D>"},
                  comment="a test run <1 & 2>")
    rec.mark(17, "FAULT INJECTED: can_drop")
    rep = rec.close()
    assert rep.rows == 3000 and rep.dropped == 0 and rep.inexact == 0
    with MDF(str(tmp_path / "r.mf4")) as mdf:
        assert mdf.version == "4.10"
        for j, s in enumerate(reg):
            got = mdf.get(s.name)
            assert got.unit == s.unit and got.comment == s.description
            assert got.samples.dtype == np.dtype(s.dtype)
            want = rows[:, j].astype(s.dtype)
            assert got.samples.tobytes() == want.tobytes(), s.name   # bit-exact, -0 and nan too
            assert np.array_equal(got.timestamps, np.arange(3000) * PERIOD)
        assert [(e.name, e.value) for e in mdf.events] == [("FAULT INJECTED: can_drop", 17 * PERIOD)]
        # XML in the header: markup characters escaped, read back as written
        assert mdf.header._common_properties == {"robot": "r6", "seed": "7", 'a "<key>" & more': "<R&D>"}
        assert ElementTree.fromstring(mdf.header.comment).findtext("TX") == "a test run <1 & 2>"


def test_convert_csv_and_npz_are_exact(tmp_path):
    reg = bench_registry()
    rows = _rows(reg, 500, seed=3)
    sel = reg.select(["joint*.q_rad", "drive*.status"], decimation={"drive": 3})
    _record(tmp_path / "r.mf4", sel, rows).close()
    files = convert(tmp_path / "r.mf4", "csv")
    assert [f.name for f in files] == ["r.g0.csv", "r.g1.csv"]
    for f, names, keep in ((files[0], [f"joint{i}.q_rad" for i in range(1, 7)], slice(None)),
                           (files[1], [f"drive{i}.status" for i in range(1, 7)], slice(0, None, 3))):
        header = f.read_text().splitlines()[0].split(",")
        assert header[0] == "time [s]"
        assert header[1:] == [f"{n} [{reg[n].unit}]" for n in names]
        data = np.loadtxt(f, delimiter=",", skiprows=1)
        want = rows[keep][:, [reg.index(n) for n in names]].astype(np.float64)
        want_t = (np.arange(500) * PERIOD)[keep]
        assert np.array_equal(data[:, 0], want_t)
        assert np.array_equal(data[:, 1:], np.array([r.astype(reg[n].dtype).astype(float)
                                                     for r, n in zip(want.T, names)]).T,
                              equal_nan=True)
    (npz,) = convert(tmp_path / "r.mf4", "npz")
    z = np.load(npz)
    j = reg.index("joint1.q_rad")
    assert z["joint1.q_rad"].tobytes() == rows[:, j].tobytes()
    assert np.array_equal(z["drive1.status@time"], np.arange(0, 500, 3) * PERIOD)


def test_decimated_groups_keep_every_nth_tick(tmp_path):
    reg = bench_registry(MONITOR_SIGNALS)
    rows = _rows(reg, 1000, seed=5)
    sel = reg.select(["joint1.q_rad", "plant.*"], decimation={"plant": 10})
    _record(tmp_path / "d.mf4", sel, rows).close()
    with MDF(str(tmp_path / "d.mf4")) as mdf:
        p = mdf.get("plant.tcp.x_m")
        assert np.array_equal(p.timestamps, np.arange(0, 1000, 10) * PERIOD)
        assert p.samples.tobytes() == rows[::10, reg.index("plant.tcp.x_m")].tobytes()
        assert len(mdf.get("joint1.q_rad").samples) == 1000


def test_ring_full_is_counted_and_never_blocks():
    ring = RowRing(3, 8)
    out_t, out_r = np.zeros(8, dtype=np.int64), np.zeros((8, 3))
    done = threading.Event()
    results = []

    def producer():  # the consumer is stalled on purpose: nothing drains while this runs
        for k in range(20):
            results.append(ring.push(k, np.full(3, k, dtype=float)))
        done.set()

    th = threading.Thread(target=producer)
    th.start()
    th.join(timeout=30)
    assert done.is_set()
    assert results == [True] * 8 + [False] * 12
    assert ring.dropped == 12 and ring.first_drop_tick == 8
    assert ring.drain(out_t, out_r) == 8
    assert list(out_t) == list(range(8)) and np.array_equal(out_r[:, 0], np.arange(8.0))
    # wrap-around keeps order
    for k in range(100, 105):
        ring.push(k, np.full(3, k, dtype=float))
    assert ring.drain(out_t[:3], out_r[:3]) == 3
    for k in range(105, 111):
        ring.push(k, np.full(3, k, dtype=float))
    n = ring.drain(out_t, out_r)
    assert list(out_t[:n]) == list(range(103, 111))
    assert np.array_equal(out_r[:n, 2], np.arange(103.0, 111.0))


def test_shared_memory_ring_read_by_another_process():
    """A producer on a SharedMemory block, its consumer attached in a child process: the rows
    come out in order, a full ring's drops are counted in the shared header."""
    import multiprocessing as mp
    from multiprocessing.shared_memory import SharedMemory

    from hil.recording.ring import ring_bytes, row_dtype

    shm = SharedMemory(create=True, size=ring_bytes(row_dtype(3), 8))
    try:
        ring = RowRing(3, 8, buffer=shm.buf)
        pushed = [ring.push(k, np.full(3, k * 0.5)) for k in range(10)]
        assert pushed == [True] * 8 + [False] * 2
        ctx = mp.get_context("spawn")
        with ctx.Pool(1) as pool:
            ticks, rows, dropped, first = pool.apply(_drain_in_child, (shm.name,))
        assert ticks == list(range(8)) and rows == [k * 0.5 for k in range(8)]
        assert (dropped, first) == (2, 8)
        assert len(ring) == 0 and ring.push(10, np.full(3, 5.0))   # the child's tail is seen
        ring.release()
    finally:
        shm.close()
        shm.unlink()


def _drain_in_child(name):
    from multiprocessing.shared_memory import SharedMemory

    shm = SharedMemory(name)
    ring = RowRing.attach(shm.buf, 3, 8)
    t, r = np.zeros(8, dtype=np.int64), np.zeros((8, 3))
    n = ring.drain(t, r)
    out = (t[:n].tolist(), r[:n, 1].tolist(), ring.dropped, ring.first_drop_tick)
    ring.release()
    shm.close()
    return out


def test_full_ring_drop_is_written_into_the_file(tmp_path):
    reg = bench_registry()
    sel = reg.select("joint1.q_rad")
    rec = StreamRecorder(tmp_path / "f.mf4", sel, period_s=PERIOD, ring_s=0.1)  # 100 rows
    row = np.zeros(len(reg))
    pushed = [rec.record(k, row) for k in range(250)]  # writer not started: stalled
    assert pushed.count(False) == 150
    rep = rec.close()
    assert rep.dropped == 150 and rep.first_drop_tick == 100 and rep.rows == 100
    with MDF(str(tmp_path / "f.mf4")) as mdf:
        assert len(mdf.get("joint1.q_rad").samples) == 100
        assert [e.name for e in mdf.events] == ["ring full: 150 rows dropped"]


def test_columns_select_from_the_full_row():
    ring = RowRing(2, 4, columns=np.array([3, 1]))
    ring.push(0, np.array([10.0, 11.0, 12.0, 13.0]))
    t, r = np.zeros(4, dtype=np.int64), np.zeros((4, 2))
    assert ring.drain(t, r) == 1 and list(r[0]) == [13.0, 11.0]


def test_memory_stays_flat_over_a_million_rows(tmp_path):
    """A million rows of ~60 signals (~490 MB if held): after a warm-up of 200k rows, the next
    800k add no live allocator block per row and no resident megabytes, and the last 200k (traced:
    tracemalloc doubles the cost, so only there) peak at a chunk's worth; the file holds them all."""
    reg = bench_registry(MONITOR_SIGNALS, extras=True)   # ~60 signals
    sel = reg.select("*")
    rec = StreamRecorder(tmp_path / "m.mf4", sel, period_s=PERIOD, ring_s=2.0)
    row = np.arange(len(reg), dtype=float)

    def rows(start: int, stop: int) -> None:
        for k in range(start, stop):
            row[0] = k
            rec.record(k, row)
            if k % 1000 == 999:
                rec.drain()

    rows(0, 200_000)
    blocks0, rss0 = live_blocks(), rss_bytes()
    rows(200_000, 800_000)
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        rows(800_000, 1_000_000)
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    blocks1, rss1 = live_blocks(), rss_bytes()
    rep = rec.close()
    data_mb = 1_000_000 * len(reg) * 8 / 1e6      # ~490 MB if it were all held
    assert rep.rows == 1_000_000 and rep.dropped == 0
    assert peak < 5e6, peak                        # a chunk's worth, not the run
    assert blocks1 - blocks0 < 10_000, (blocks0, blocks1)   # a block a row would be 800 000
    assert rss1 - rss0 < 16e6, (rss0, rss1)        # 8 bytes a row kept would be 6.4 MB, a row 390 MB
    assert os.path.getsize(tmp_path / "m.mf4") > data_mb * 0.2 * 1e6
    with MDF(str(tmp_path / "m.mf4")) as mdf:
        t = mdf.get("loop.t_s").samples
        assert np.array_equal(t, np.arange(1_000_000, dtype=float))


def test_unfinalised_file_reads_back_up_to_the_last_whole_record(tmp_path):
    sigs = (Signal("a.x_m", "m", "x"), Signal("a.n", "", "n", "i4"))
    p = tmp_path / "u.mf4"
    f = Mf4Stream(p, [ChannelGroup("g", sigs)])
    t = np.arange(100) * PERIOD
    v = np.column_stack([np.sin(t), np.arange(100.0)])
    f.append(0, t, v)          # flushed, never finalised: as after SIGKILL
    size = os.path.getsize(p)
    for cut, n in ((0, 100), (5, 99), (20, 99), (25, 98)):   # a record is 8 + 8 + 4 bytes
        q = tmp_path / f"cut{cut}.mf4"
        shutil.copy(p, q)
        os.truncate(q, size - cut)
        with MDF(str(q)) as mdf:
            assert mdf.get("a.x_m").samples.tobytes() == v[:n, 0].tobytes()
            assert np.array_equal(mdf.get("a.n").samples, np.arange(n))
    f.close()
    with open(p, "rb") as fh:
        assert fh.read(8) == b"MDF     "


def test_integer_channels_count_non_integer_values(tmp_path):
    reg = bench_registry()
    sel = reg.select("ctl.source")
    rec = StreamRecorder(tmp_path / "i.mf4", sel, period_s=PERIOD)
    for k, v in enumerate([1.0, 2.5, 3.0]):
        rec.record(k, np.full(len(reg), v))
    assert rec.close().inexact == 1


def test_read_groups_needs_only_asammdf(tmp_path):
    reg = bench_registry()
    _record(tmp_path / "g.mf4", reg.select("joint1.*"), _rows(reg, 10)).close()
    ((names, units, t, cols),) = read_groups(tmp_path / "g.mf4")
    assert names == list(reg.select("joint1.*").names)
    with pytest.raises(ValueError, match="unknown format"):
        convert(tmp_path / "g.mf4", "xls")
