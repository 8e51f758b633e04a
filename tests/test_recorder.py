"""Recorder: bit-exact round trip, write on exceptions, events, capacity policy."""

from __future__ import annotations

import json
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest

from hil.recorder import Event, Recorder

SIGNALS = [("k", ""), ("t", "s"), ("q1", "rad"), ("acc_x", "m/s^2")]


def filled(n: int = 200, capacity: int | None = None) -> Recorder:
    rec = Recorder(SIGNALS, capacity if capacity is not None else n, period_s=1e-3)
    rng = np.random.default_rng(3)
    row = np.zeros(len(SIGNALS))
    for k in range(n):
        row[0] = k
        row[1] = k * 1e-3
        row[2] = rng.normal() * 10.0 ** rng.integers(-300, 300)
        row[3] = np.nextafter(rng.normal(), np.inf)
        rec.record(row)
    return rec


def test_data_and_column_views() -> None:
    rec = filled(50, capacity=80)
    assert rec.ticks == 50 and rec.data.shape == (50, 4) and rec.capacity == 80
    np.testing.assert_array_equal(rec.column("k"), np.arange(50.0))
    assert np.shares_memory(rec.data, rec.column("t"))


def test_round_trip_bit_exact(tmp_path: Path) -> None:
    rec = filled(300)
    special = np.array([-0.0, np.inf, -np.inf, 5e-324, np.finfo(float).max, 0.1 + 0.2])
    rec.reserve(rec.capacity + len(special))
    for v in special:
        rec.record(np.array([1.0, v, -v, 1 / 3]))
    rec.mark(7, "fault: following error axis 2")
    paths = rec.write(tmp_path / "out", "run1")
    assert [p.suffix for p in paths] == [".csv", ".json", ".npz"]
    assert all(p.exists() for p in paths)
    header = paths[0].read_text().splitlines()[0]
    assert header == "k [],t [s],q1 [rad],acc_x [m/s^2]"

    back = Recorder.load(paths[0])
    assert back.signals == ("k", "t", "q1", "acc_x")
    assert back.units == ("", "s", "rad", "m/s^2")
    assert back.period_s == 1e-3
    assert back.data.dtype == np.float64
    assert back.data.tobytes() == rec.data.tobytes()      # bit-exact, -0.0 included
    assert back.events == (Event(7, "fault: following error axis 2", 300 + len(special)),)
    np.testing.assert_array_equal(back.column("q1"), rec.column("q1"))
    npz = np.load(paths[2])
    assert npz["data"].tobytes() == rec.data.tobytes()
    side = json.loads(paths[1].read_text())
    assert side["ticks"] == rec.ticks and side["signals"] == list(back.signals)


def test_nan_round_trips(tmp_path: Path) -> None:
    rec = Recorder([("a", "V")], 3, period_s=0.5)
    for v in (np.nan, 1.0, -np.nan):
        rec.record(np.array([v]))
    back = Recorder.load(rec.write(tmp_path, "n")[0])
    assert np.isnan(back.data[0, 0]) and back.data[1, 0] == 1.0 and np.isnan(back.data[2, 0])


def test_empty_recording_round_trip(tmp_path: Path) -> None:
    rec = Recorder(SIGNALS, 10, period_s=1e-3)
    back = Recorder.load(rec.write(tmp_path, "empty")[0])
    assert back.data.shape == (0, 4) and back.ticks == 0


def test_load_without_sidecar(tmp_path: Path) -> None:
    rec = filled(5)
    csv, side, _ = rec.write(tmp_path, "x")
    side.unlink()
    back = Recorder.load(csv)
    assert back.units == ("", "s", "rad", "m/s^2") and back.period_s is None
    assert back.data.tobytes() == rec.data.tobytes()


def test_write_on_exception(tmp_path: Path) -> None:
    rec = Recorder(SIGNALS, 100, period_s=1e-3)

    class Boom(RuntimeError):
        pass

    with pytest.raises(Boom):
        with rec.write_on_exit(tmp_path, "crash"):
            for k in range(10):
                rec.record(np.array([k, k * 1e-3, 0.5 * k, -k]))
                if k == 3:
                    rec.mark(k, "drive 4 fault")
            exc = Boom("tick 9 failed")
            exc.loop_report = type("R", (), {"to_dict": lambda self: {"ticks": 9, "stopped_by": "exception"}})()
            raise exc
    back = Recorder.load(tmp_path / "crash.csv")
    assert back.ticks == 10
    np.testing.assert_array_equal(back.column("q1"), 0.5 * np.arange(10))
    assert back.events[0] == Event(3, "drive 4 fault", 4)
    assert back.events[1].tick is None and back.events[1].label == "Boom: tick 9 failed"
    assert back.metadata["loop_report"] == {"ticks": 9, "stopped_by": "exception"}


def test_write_on_keyboard_interrupt(tmp_path: Path) -> None:
    rec = filled(20)
    with pytest.raises(KeyboardInterrupt):
        with rec.write_on_exit(tmp_path, "ctrlc"):
            raise KeyboardInterrupt
    back = Recorder.load(tmp_path / "ctrlc.csv")
    assert back.data.tobytes() == rec.data.tobytes()
    assert back.events[-1].label.startswith("KeyboardInterrupt")


def test_write_on_normal_exit(tmp_path: Path) -> None:
    rec = filled(4)
    with rec.write_on_exit(tmp_path, "ok", metadata={"scenario": "demo"}):
        pass
    back = Recorder.load(tmp_path / "ok.csv")
    assert back.ticks == 4 and back.events == () and back.metadata == {"scenario": "demo"}


def test_capacity_drop_is_counted_and_warned(tmp_path: Path) -> None:
    rec = filled(12, capacity=10)
    assert rec.ticks == 10 and rec.dropped == 2
    np.testing.assert_array_equal(rec.column("k"), np.arange(10.0))   # the first rows are kept
    with pytest.warns(RuntimeWarning, match="2 rows dropped"):
        _, side, _ = rec.write(tmp_path, "full")
    assert json.loads(side.read_text())["dropped_rows"] == 2
    assert Recorder.load(tmp_path / "full.csv").dropped == 2


def test_record_does_not_allocate() -> None:
    """N record() calls copy into the preallocated buffer: the memory they allocate at peak
    (tracemalloc, numpy's buffers included) stays below a small bound that does not grow with N;
    a row kept per call would take at least 32 bytes x N."""
    row = np.ones(4)
    peaks = {}
    for n in (1_000, 50_000):
        rec = Recorder(SIGNALS, n, period_s=1e-3)
        buf_before = rec.data.base if rec.data.base is not None else rec.data
        rec.record(row)  # first call outside the measurement
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            tracemalloc.start()
            try:
                start, _ = tracemalloc.get_traced_memory()
                for _ in range(n - 1):
                    rec.record(row)
                _, peak = tracemalloc.get_traced_memory()
            finally:
                tracemalloc.stop()
        peaks[n] = peak - start
        assert rec.ticks == n and rec.dropped == 0
        assert np.shares_memory(rec.data, buf_before)
        np.testing.assert_array_equal(rec.data, np.ones((n, 4)))
    assert max(peaks.values()) < 1024, peaks


@pytest.mark.parametrize("bad", [[("a,b", "")], [("a", "m]")], [("a", ""), ("a", "")], []])
def test_bad_signal_names_rejected(bad: list[tuple[str, str]]) -> None:
    with pytest.raises(ValueError):
        Recorder(bad, 1, period_s=1e-3)
