"""Triggered captures: exact pre/post windows around a trigger, several per run, trigger marked."""

import numpy as np
import pytest
from asammdf import MDF

from hil.recording.captures import CaptureSpec, Trigger
from hil.recording.stream import StreamRecorder
from hil.signals import Registry, Signal, SignalError

P = 0.001
REG = Registry((Signal("sig.x", "", "synthetic"), Signal("sig.y", "", "other"),
                Signal("loop.t_s", "s", "t")))


def _run(tmp_path, specs, n=5000, chunk=137, marks=(), x=None):
    """Feed a synthetic signal through the recorder in odd-sized chunks (drained by hand)."""
    sel = REG.select("*")
    rec = StreamRecorder(tmp_path / "run.mf4", sel, period_s=P, captures=specs)
    k_all = np.arange(n)
    xs = np.where((k_all % 1000) >= 600, 1.0, 0.0) if x is None else x   # high 600..999 each second
    for k in range(n):
        if k in marks:
            rec.mark(k, marks[k])
        rec.record(k, np.array([xs[k], -float(k), k * P]))
        if k % chunk == chunk - 1:
            rec.drain()
    return rec.close(), xs


def _read(path):
    with MDF(str(path)) as mdf:
        y = mdf.get("sig.y")
        return np.rint(-y.samples).astype(int), [(e.name, e.value, e.event_type) for e in mdf.events]


def test_level_trigger_window_is_exact_and_repeats(tmp_path):
    spec = CaptureSpec("hi", Trigger("above", "sig.x", 0.5), pre_s=0.05, post_s=0.1, max_count=3)
    rep, _ = _run(tmp_path, [spec])
    assert len(rep.captures) == 3
    for i, p in enumerate(rep.captures):
        ticks, events = _read(p)
        trig = 1000 * i + 600
        assert list(ticks) == list(range(trig - 50, trig + 100 + 1))
        assert events == [("trigger: hi", pytest.approx(trig * P, abs=0), 5)]


def test_stop_trigger_post_time_and_decimation(tmp_path):
    spec = CaptureSpec("pulse", Trigger("rising", "sig.x", 0.5), stop=Trigger("falling", "sig.x", 0.5),
                       pre_s=0.01, post_s=0.02, decimation=5, max_count=10)
    rep, _ = _run(tmp_path, [spec], n=2500)
    assert len(rep.captures) == 2
    for i, p in enumerate(rep.captures):
        ticks, _ = _read(p)
        trig, fall = 1000 * i + 600, 1000 * (i + 1)
        want = [k for k in range(trig - 10, fall + 20 + 1) if (k - trig) % 5 == 0]
        assert list(ticks) == want


def test_event_trigger_and_several_captures_per_run(tmp_path):
    specs = [CaptureSpec("fault", Trigger("event", event="FAULT*"), pre_s=0.2, post_s=0.3),
             CaptureSpec("low", Trigger("below", "sig.x", 0.5), post_s=0.001, signals=("sig.y",))]
    rep, _ = _run(tmp_path, specs, n=3000, marks={1234: "FAULT INJECTED: can_drop", 100: "note"})
    fault, low = rep.captures
    ticks, events = _read(fault)
    assert list(ticks) == list(range(1034, 1535))
    assert events[0][0] == "trigger: fault" and events[0][1] == 1234 * P
    with MDF(str(low)) as mdf:
        assert [c.name for c in mdf.groups[0].channels] == ["time", "sig.y"]
        assert list(np.rint(-mdf.get("sig.y").samples)) == [0, 1]
    with MDF(str(tmp_path / "run.mf4")) as mdf:    # the recording has both marks
        assert [e.name for e in mdf.events] == ["note", "FAULT INJECTED: can_drop"]


def test_a_trigger_on_an_unrecorded_signal_is_an_error(tmp_path):
    with pytest.raises(SignalError, match="'sig.xx' is not recorded .did you mean 'sig.x'"):
        _run(tmp_path, [CaptureSpec("c", Trigger("above", "sig.xx", 0))], n=1)
    with pytest.raises(SignalError, match="kind"):
        Trigger("level", "sig.x")
