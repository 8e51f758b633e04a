"""The MF4 writer in its own process (hil.recording.process): the same file as the writer
thread, bit for bit; a writer killed mid-run fails the run in one line and leaves its file
unfinalised and readable; the helper never outlives its bench, leaves no shared-memory name
behind and runs off the loop's CPU."""

import os
import signal
from pathlib import Path

import numpy as np
import pytest
from asammdf import MDF

from controller.errors import RunError
from hil.bench import Bench
from hil.bench_config import BenchConfig
from hil.recorder import RecordingError, load_recording
from hil.steps import Enable, MoveJoint, Step, Wait


def _moves(b):
    home = b.robot.home
    return [Enable(), MoveJoint(q_goal=home + np.radians([20, -10, 15, 0, 25, 5])), Wait(0.2),
            MoveJoint(q_goal=home), Wait(0.1)]


def _record(tmp_path, writer):
    with Bench(BenchConfig(), ring_s=0.3) as b:   # a small ring: the lossless path is taken
        b.recorder.writer = writer
        b.record_to(tmp_path / writer, "run")
        b.power_on()
        assert b.run(_moves(b)).ok
        b.write_recording(tmp_path / writer, "run")
    return tmp_path / writer / "run.mf4"


def test_process_and_thread_writers_write_bit_identical_data_groups(tmp_path):
    thread, process = _record(tmp_path, "thread"), _record(tmp_path, "process")
    with MDF(str(thread)) as a, MDF(str(process)) as b:
        assert len(a.groups) == len(b.groups) == 2
        for gi, (ga, gb) in enumerate(zip(a.groups, b.groups)):
            names = [c.name for c in ga.channels]
            assert names == [c.name for c in gb.channels]
            if "wall clock" in ga.channel_group.acq_name:
                continue   # lateness and work: wall-clock values
            assert ga.channel_group.cycles_nr > 1000
            for ci, name in enumerate(names):
                sa, sb = a.get(name, gi, ci, raw=True), b.get(name, gi, ci, raw=True)
                assert sa.samples.tobytes() == sb.samples.tobytes(), name
                assert sa.timestamps.tobytes() == sb.timestamps.tobytes(), name
        assert [(e.name, e.value) for e in a.events] == [(e.name, e.value) for e in b.events]
        assert b.header._common_properties["writer"].startswith("process")


class KillWriter(Step):
    """Kill the writer process (SIGKILL) once the run has gone ``after_s``."""

    label = "kill writer"
    keeps_setpoint = True

    def __init__(self, after_s: float) -> None:
        self.after_s = after_s
        self.timeout_s = 10.0

    def start(self, bench) -> None:
        self.at = bench.time_s + self.after_s

    def poll(self, bench) -> bool:
        if bench.time_s >= self.at:
            os.kill(bench.recorder.writer_pid, signal.SIGKILL)
            return True
        return False


def test_a_killed_writer_fails_the_run_in_one_line_and_leaves_the_file_marked_and_readable(tmp_path):
    with Bench(BenchConfig()) as b:
        b.record_to(tmp_path, "run")
        b.power_on()
        assert b.run([Enable(), Wait(0.3)]).ok
        b.recorder.sync()   # these rows are in the file before the writer dies
        written = b.tick
        with pytest.raises(RecordingError) as err:
            b.run([KillWriter(0.2), Wait(60.0)])
        assert b.time_s < 30.0   # stopped by the failure, long before the wait's end
        assert not b.controller.servo.all_enabled   # the safe stop ran before the error
    msg = str(err.value)
    assert isinstance(err.value, RunError) and "\n" not in msg
    assert "killed by signal 9" in msg and "incomplete" in msg and "run.mf4" in msg
    rep = b.recorder.report
    assert rep is not None and not rep.complete
    path = tmp_path / "run.mf4"
    with open(path, "rb") as f:
        assert f.read(8) == b"UnFinMF "   # marked: never finalised
    rec = load_recording(path)            # and readable
    assert written <= rec.ticks <= b.tick
    np.testing.assert_array_equal(rec.column("loop.t_s"), np.arange(rec.ticks) * b.period_s)
    with MDF(str(path)) as mdf:
        assert mdf.get("joint1.enable").samples[written - 1] == 1


def test_the_helper_ends_with_its_bench_and_leaves_no_shared_memory_name(tmp_path, process_gone):
    with Bench(BenchConfig()) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.05)]).ok
        pid = b.recorder.writer_pid
        name = b.recorder._stream._shm.name
        b.recorder.sync()   # the helper answered: it has attached, the name is unlinked
        assert not Path("/dev/shm", name.lstrip("/")).exists()
        assert not process_gone(pid, 0)
    assert process_gone(pid, 0)     # waited for by the bench's close
    assert b.recorder.writer_pid is None
    with open(b.recorder.path, "rb") as f:
        assert f.read(8) == b"MDF     "


@pytest.mark.skipif((os.cpu_count() or 1) < 2 or not hasattr(os, "sched_setaffinity"),
                    reason="pinning needs several CPUs")
def test_the_helper_runs_on_every_cpu_but_the_loops():
    own = os.sched_getaffinity(0)
    loop_cpu = max(own)
    os.sched_setaffinity(0, {loop_cpu})   # as a loop pinned to its core
    try:
        with Bench(BenchConfig()) as b:
            b.power_on()
            assert b.run([Wait(0.01)]).ok
            helper = os.sched_getaffinity(b.recorder.writer_pid)
    finally:
        os.sched_setaffinity(0, own)
    assert loop_cpu not in helper and helper == set(range(os.cpu_count())) - {loop_cpu}


def test_a_bench_dropped_without_close_ends_its_helper(process_gone):
    import gc

    b = Bench(BenchConfig())
    b.open()
    b.power_on()
    assert b.run([Wait(0.02)]).ok
    pid = b.recorder.writer_pid
    del b
    gc.collect()
    assert process_gone(pid)


def test_a_capture_the_selection_cannot_feed_is_refused_before_the_helper_starts(tmp_path):
    from hil.recorder import BenchRecorder
    from hil.recording.captures import CaptureSpec, Trigger
    from hil.signals import SignalError, bench_registry

    rec = BenchRecorder(bench_registry(), period_s=1e-3)
    rec.record_to(tmp_path / "run.mf4", select=["joint*.q_rad"])
    rec.capture(CaptureSpec("c", Trigger("above", "joint1.q_set_rad", 0.1)))
    with pytest.raises(SignalError, match="'joint1.q_set_rad' is not recorded"):
        rec.start()
    assert rec.writer_pid is None and not rec.started


def test_terminal_signals_to_the_process_group_leave_the_closing_to_the_bench(tmp_path):
    """Ctrl-C, a hang-up or ``timeout``'s SIGTERM reach the helper too: it carries on, and the
    bench finalises the file after its safe stop."""
    with Bench(BenchConfig()) as b:
        b.record_to(tmp_path, "run")
        b.power_on()
        assert b.run([Enable(), Wait(0.05)]).ok
        b.recorder.sync()   # the helper is up and has set its handlers
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            os.kill(b.recorder.writer_pid, sig)
        assert b.run([Wait(0.05)]).ok
        assert b.recorder.error is None
    assert b.recorder.report.complete
    with open(tmp_path / "run.mf4", "rb") as f:
        assert f.read(8) == b"MDF     "
    assert load_recording(tmp_path / "run.mf4").ticks == b.tick


def test_the_file_is_valid_from_the_start_even_if_the_helper_dies_before_it_attached(tmp_path):
    from hil.recorder import BenchRecorder
    from hil.signals import bench_registry

    rec = BenchRecorder(bench_registry(), period_s=1e-3, lossless=True)  # no wait for the helper
    rec.record_to(tmp_path / "run.mf4", metadata={"seed": 3})
    rec.start()
    os.kill(rec.writer_pid, signal.SIGKILL)   # most likely before it has even imported numpy
    early = load_recording(tmp_path / "run.mf4")   # the bench wrote the head itself
    assert early.ticks == 0 and early.metadata["seed"] == "3" and "joint1.q_rad" in early.signals
    for k in range(5):
        rec.record(k, np.zeros(len(rec.registry)))
    with pytest.raises(RecordingError, match="killed by signal 9"):
        rec.finish()
    with open(tmp_path / "run.mf4", "rb") as f:
        assert f.read(8) == b"UnFinMF "
    assert load_recording(tmp_path / "run.mf4").ticks == 0


def test_more_events_than_the_mark_ring_holds_are_each_recorded_once(tmp_path):
    """Class: marks that found the shared-memory ring full (a helper still starting, or behind)
    waited in the bench process and were dropped at close ("events_lost"). Truth: every label
    put is in the file once, in order."""
    from hil.recording.process import _MARKS

    with Bench(BenchConfig()) as b:
        b.recorder.chunk_s = 60.0   # the helper drains only when told: the ring fills
        b.record_to(tmp_path, "run")
        b.power_on()
        labels = [f"event {k}" for k in range(3 * _MARKS)]
        for label in labels:
            b.mark(label)
        assert b.run([Wait(0.01)]).ok
        files = b.write_recording(tmp_path, "run")
    recorded = [e.label for e in load_recording(files[0]).events if e.label.startswith("event ")]
    assert recorded == labels
