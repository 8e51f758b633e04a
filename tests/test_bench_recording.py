"""The bench's streaming MF4 recording end to end: names, bit-exact reload through asammdf,
lost rows reported, captures, and crash safety (SIGKILL, a crashing process, SIGTERM/SIGHUP)."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import replace

import numpy as np
import pytest
from asammdf import MDF

from hil.bench import Bench
from hil.bench_config import BenchConfig
from hil.steps import Enable, MoveJoint, Wait
from hil.recorder import load_recording
from hil.scenario import ScenarioRunner, scenario_from_dict, write_junit


def _move(b):
    return [Enable(), MoveJoint(q_goal=b.robot.home + np.radians([10, -5, 5, 0, 10, 0])), Wait(0.1)]


def test_file_reads_back_bit_exact_in_asammdf_with_names_units_and_metadata(tmp_path):
    with Bench(BenchConfig()) as b:
        b.record_to(tmp_path, "run", metadata={"seed": 7})
        b.power_on()
        assert b.run(_move(b)).ok
        b.write_recording(tmp_path, "run")
        rec = b.recorder.recording()
    path = tmp_path / "run.mf4"
    with open(path, "rb") as f:
        assert f.read(8) == b"MDF     "  # finalised
    with MDF(str(path)) as mdf:
        for name in ("joint2.q_rad", "joint3.follow_err_rad", "drive1.status", "tool.accel_z_m_s2"):
            s = mdf.get(name)
            assert s.unit == b.registry[name].unit and s.comment == b.registry[name].description
            assert s.samples.astype(np.float64).tobytes() == rec.column(name).tobytes()
        meta = mdf.header._common_properties
        assert meta["backend"] == "fmu" and meta["seed"] == "7" and meta["robot"] == b.robot.name
        assert {"bench_file", "git_revision", "robot_file"} <= set(meta)
        assert any(e.name == "done: move_joint" for e in mdf.events)
    # every tick is a row, the following error is setpoint - measured of the same row
    assert rec.ticks == b.tick
    np.testing.assert_array_equal(rec.column("loop.t_s"), np.arange(rec.ticks) * b.period_s)
    np.testing.assert_array_equal(rec.column("joint2.follow_err_rad"),
                                  rec.column("joint2.q_set_rad") - rec.column("joint2.q_rad"))


def test_memory_of_a_long_virtual_run_is_the_ring_not_the_run(tmp_path):
    """Virtual time never drops (the loop drains a half-full ring itself) and holds no more
    than the ring: 12 s of ticks through a 0.5 s ring."""
    with Bench(BenchConfig(), ring_s=0.5) as b:
        b.power_on()
        assert b.run([Enable(), Wait(12.0)]).ok
        assert b.recorder.dropped == 0
        assert b.recorder._stream.ring.capacity == 500
        assert b.recorder.ticks == b.tick


def _stall_writer(b, seconds):
    """Stop the writer process (SIGSTOP, as a disk that does not answer would hold its write)
    for ``seconds``, from a thread."""
    import threading

    pid = b.recorder.writer_pid
    assert pid is not None
    os.kill(pid, signal.SIGSTOP)

    def hold():
        time.sleep(seconds)
        os.kill(pid, signal.SIGCONT)

    th = threading.Thread(target=hold)
    th.start()
    return th


def test_full_ring_in_real_time_drops_counted_and_marked_never_stalls(tmp_path):
    cfg = replace(BenchConfig(), realtime=True)
    with Bench(cfg, ring_s=0.05) as b:
        b.power_on()
        assert b.run([Enable()]).ok
        th = _stall_writer(b, 0.4)
        res = b.run([Wait(0.3)])
        th.join()
        assert res.ok and res.dropped_rows > 0
        first = b.recorder.first_drop_tick
        files = b.write_recording(tmp_path, "rt")
    rec = load_recording(files[0])
    assert rec.dropped == res.dropped_rows
    assert rec.ticks + rec.dropped == b.tick  # every tick is either in the file or counted
    labels = [e.label for e in rec.events]
    assert any(lab.startswith("ring full:") for lab in labels), labels
    assert first is not None and first < b.tick


def test_lost_rows_fail_a_scenario_unless_allowed(tmp_path):
    def run(allow):
        data = {"bench": {"realtime": True}, "steps": [{"do": "enable"}, {"do": "wait", "seconds": 0.3}]}
        if allow:
            data["expect"] = {"allow_data_loss": True}
        sc = scenario_from_dict(data)
        runner = ScenarioRunner(sc, out_dir=tmp_path / str(allow), log=None, ring_s=0.02)
        orig = runner._run_segment

        def stalled(bench, pending):   # the disk stalls while the run goes
            bench.recorder.start()
            th = _stall_writer(bench, 0.3)
            try:
                return orig(bench, pending)
            finally:
                th.join()

        runner._run_segment = stalled
        return runner.run()

    bad = run(False)
    assert not bad.ok
    (check,) = [c for c in bad.run_checks if c.name == "data_loss"]
    assert not check.ok and "rows lost" in check.message
    junit = write_junit([bad], tmp_path / "j.xml").read_text()
    assert "rows lost" in junit
    good = run(True)
    assert good.ok
    assert [c for c in good.run_checks if c.name == "data_loss"][0].ok


def test_scenario_captures_fault_window_and_ring_down(tmp_path):
    data = {
        "bench": {"controller": {"position_loop": {"following_error_limit_rad": [1.25e-4] + [0.5] * 5}}},
        "capture": [
            {"name": "ferr", "start": {"kind": "event", "event": "FAULT: following error*"},
             "pre_s": 0.1, "post_s": 0.1, "signals": ["joint*.follow_err_rad", "joint*.enable"]},
            {"name": "ringdown", "start": {"kind": "event", "event": "done: small move"},
             "post_s": 0.3, "signals": ["tool.accel_*"], "max_count": 2},
        ],
        "steps": [
            {"do": "enable"},
            {"do": "move_joint", "label": "small move", "by_deg": [0.5, 0, 0, 0, 0, 0]},
            {"do": "capture", "name": "manual", "post_s": 0.05, "signals": ["loop.t_s"]},
            {"do": "move_joint", "label": "fast move", "by_deg": [60, 0, 0, 0, 0, 0], "speed_scale": 1.0,
             "expect": {"fault_within_ticks": 5000}},
        ],
    }
    res = ScenarioRunner(scenario_from_dict(data), out_dir=tmp_path, log=None).run()
    assert res.ok, [s.failure_text() for s in res.steps if not s.ok]
    rec = load_recording(tmp_path / "recording.mf4")
    fault_tick = next(e.tick for e in rec.events if e.label.startswith("FAULT: following error"))
    with MDF(str(tmp_path / "recording.ferr.1.mf4")) as mdf:
        s = mdf.get("joint1.follow_err_rad")
        ticks = np.rint(s.timestamps / 1e-3).astype(int)
        assert fault_tick > 100 and ticks[0] == fault_tick - 100 and ticks[-1] == fault_tick + 100
        np.testing.assert_array_equal(s.samples, rec.column("joint1.follow_err_rad")[ticks])
        assert [e.value for e in mdf.events] == pytest.approx([fault_tick * 1e-3])
    done = next(e.tick for e in rec.events if e.label == "done: small move")
    with MDF(str(tmp_path / "recording.ringdown.1.mf4")) as mdf:
        t = np.rint(mdf.get("tool.accel_x_m_s2").timestamps / 1e-3).astype(int)
        assert t[0] == done and t[-1] == done + 300
    assert (tmp_path / "recording.manual.1.mf4").is_file()


def test_hil_bench_capture_in_python(hil_bench, tmp_path):
    hil_bench.capture("after_enable", {"kind": "rising", "signal": "joint1.enable", "level": 0.5},
                      post_s=0.02, signals=["joint*.enable"])
    hil_bench.enable()
    hil_bench.wait(seconds=0.05)
    rep = hil_bench.bench.recorder.finish()   # the fixture finalises it too, in its finally
    assert rep.path == tmp_path / "test_hil_bench_capture_in_python.mf4"
    (cap,) = rep.captures
    with MDF(str(cap)) as mdf:
        en = mdf.get("joint1.enable").samples
        assert en[0] == 1 and en.size == 21 and en.all()
    assert load_recording(rep.path).column("joint1.enable")[-1] == 1


CHILD = textwrap.dedent("""
    import ctypes, sys, time
    from dataclasses import replace
    from hil.bench import Bench
    from hil.bench_config import BenchConfig
    from hil.steps import Enable, Wait, Step

    class Crash(Step):   # a native plant library that crashes the process (SIGSEGV)
        label = "crash"
        def poll(self, bench):
            if bench.time_s >= float(sys.argv[3]):
                ctypes.string_at(0)
            return False

    class Started(Step):   # said at the loop's first tick
        label = "started"
        keeps_setpoint = True
        def poll(self, bench):
            print("started", bench.recorder.writer_pid, flush=True)
            return True

    cfg = replace(BenchConfig(), realtime=True)
    with Bench(cfg) as b:
        b.record_to(sys.argv[1], "run")
        b.power_on()
        b.run([Started(), Enable(), Wait(60.0) if sys.argv[2] == "wait" else Crash()])
""")


def _reads_back(path, elapsed_s):
    with open(path, "rb") as f:
        assert f.read(8) == b"UnFinMF "   # never finalised: the process died
    with MDF(str(path)) as mdf:
        t = mdf.get("loop.t_s")
        ticks = np.rint(t.timestamps / 1e-3).astype(np.int64)
        assert ticks.size > 0 and np.all(np.diff(t.timestamps) > 0)
        # the master time is the row's own loop.t_s (it jumps over skipped slots), exactly
        assert t.samples.tobytes() == t.timestamps.tobytes()
        assert t.samples.size == mdf.get("joint1.q_rad").samples.size
        assert ticks[-1] * 1e-3 >= elapsed_s - 1.0, (ticks[-1], elapsed_s)
        assert mdf.get("joint1.enable").samples.max() == 1   # the enable was recorded


def _child(tmp_path, mode, arg="0"):
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    return subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path), mode, arg],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env, text=True)


@pytest.mark.slow
def test_sigkill_of_a_real_time_run_keeps_all_but_the_last_second(tmp_path, process_gone):
    p = _child(tmp_path, "wait")
    try:
        word, pid = p.stdout.readline().split()
        assert word == "started"
        t0 = time.monotonic()
        time.sleep(2.5)
        elapsed = time.monotonic() - t0
        p.send_signal(signal.SIGKILL)
    finally:
        p.wait(timeout=30)
    assert p.returncode == -signal.SIGKILL
    # the writer process writes what the ring held and ends with its bench (no orphan)
    assert process_gone(int(pid))
    _reads_back(tmp_path / "run.mf4", elapsed)


@pytest.mark.slow
def test_a_crashing_plant_process_keeps_all_but_the_last_second(tmp_path, process_gone):
    p = _child(tmp_path, "crash", "2.0")
    word, pid = p.stdout.readline().split()
    assert word == "started"
    p.wait(timeout=60)
    assert p.returncode == -signal.SIGSEGV
    assert process_gone(int(pid))
    _reads_back(tmp_path / "run.mf4", 2.0)


SCENARIO = """
[bench]
realtime = true
[[steps]]
do = "enable"
[[steps]]
do = "move_joint"
by_deg = [30, 0, 0, 0, 0, 0]
speed_scale = 0.05
"""


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_sigterm_and_sighup_stop_safely_and_close_the_file(tmp_path, sig):
    sc = tmp_path / "long.scenario.toml"
    sc.write_text(SCENARIO)
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    p = subprocess.Popen([sys.executable, "-m", "hil.cli", "run", str(sc), "--out", str(tmp_path / "out")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True)
    try:
        for line in p.stdout:
            if "move_joint" in line:   # the move has started
                break
        time.sleep(0.5)
        p.send_signal(sig)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 128 + sig, err
    assert f"stopped by signal {int(sig)}" in err
    path = next((tmp_path / "out").rglob("recording.mf4"))
    with open(path, "rb") as f:
        assert f.read(8) == b"MDF     "   # finalised
    rec = load_recording(path)
    en = np.column_stack([rec.column(f"joint{i}.enable") for i in range(1, 7)])
    assert en.max() == 1 and not en[-1].any()   # drives disabled at the end
    qd = np.column_stack([rec.column(f"joint{i}.qd_set_rad_s") for i in range(1, 7)])
    assert np.abs(qd).max() > 0 and not qd[-1].any()   # it was moving, it stopped
    assert any(e.label == "stopped: interrupted" for e in rec.events)


def test_cli_signals_lists_the_registry_and_convert_exports_bit_exact(tmp_path, capsys):
    from hil.cli import main

    assert main(["signals"]) == 0
    out = capsys.readouterr().out
    for name in ("joint1.q_rad", "joint6.follow_err_rad", "loop.work_s", "plant.tcp.x_m"):
        assert f"\n{name} " in out
    with Bench(BenchConfig()) as b:
        b.power_on()
        assert b.run([Enable(), Wait(0.05)]).ok
        (path,) = b.write_recording(tmp_path, "r")
    rec = load_recording(path)
    assert main(["convert", str(path), "--to", "csv"]) == 0
    csv0 = tmp_path / "r.g0.csv"
    header = csv0.read_text().splitlines()[0].split(",")
    assert header[0] == "time [s]" and header[1:] == [f"{n} [{u}]" for n, u in zip(rec.signals, rec.units)]
    back = np.loadtxt(csv0, delimiter=",", skiprows=1)
    assert back[:, 1:].tobytes() == rec.data.tobytes()
    assert main(["convert", str(path), "--to", "npz"]) == 0
    with np.load(tmp_path / "r.npz") as z:
        assert z["joint2.q_rad"].tobytes() == rec.column("joint2.q_rad").tobytes()


def test_selection_by_glob_and_per_group_decimation(tmp_path):
    def run(**sel):
        with Bench(BenchConfig()) as b:
            b.record_to(tmp_path, "sel" if sel else "all", **sel)
            b.power_on()
            assert b.run(_move(b)).ok
            (path,) = b.write_recording(tmp_path, "sel" if sel else "all")
            return b, path

    _, full = run()
    b, part = run(select=["joint*.q_rad", "plant.*"], decimation={"plant": 10})
    ref = load_recording(full)
    with MDF(str(part)) as mdf:
        names = {c.name for g in mdf.groups for c in g.channels} - {"time"}
        assert names == {f"joint{i}.q_rad" for i in range(1, 7)} | {
            n for n in b.registry.names if n.startswith("plant.")}
        q = mdf.get("joint3.q_rad")
        assert q.samples.tobytes() == ref.column("joint3.q_rad").tobytes()   # every tick
        tcp = mdf.get("plant.tcp.x_m")
        ticks = np.rint(tcp.timestamps / 1e-3).astype(int)
        np.testing.assert_array_equal(ticks, np.arange(0, ref.ticks, 10))
        assert tcp.samples.tobytes() == ref.column("plant.tcp.x_m")[::10].tobytes()
