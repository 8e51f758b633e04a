"""CAN bus traffic in the run's MF4 (ASAM MDF 4 bus logging) and the ``[recording]`` table.

Truth: asammdf reads the file (an independent MDF reader) and a plain python-can listener on
the same virtual bus sees the same frames; the selection is the registry's glob match."""

import time
from dataclasses import replace

import can
import numpy as np
import pytest
from asammdf import MDF

from hil.bench import Bench
from hil.bench_config import BenchConfig, BenchFileError, load_bench, override
from hil.steps import Enable, MoveJoint, Wait
from hil.recorder import load_recording
from hil.recording.convert import read_can_frames
from hil.recording.table import RecordingSpec
from hil.scenario import ScenarioError, ScenarioRunner, load_scenario, scenario_from_dict

CAN_MEMBERS = {"CAN_DataFrame", "CAN_DataFrame.BusChannel", "CAN_DataFrame.ID", "CAN_DataFrame.IDE",
               "CAN_DataFrame.DLC", "CAN_DataFrame.DataLength", "CAN_DataFrame.Dir",
               "CAN_DataFrame.DataBytes"}


def _move(b):
    return [Enable(), MoveJoint(q_goal=b.robot.home + np.radians([5, -3, 3, 0, 5, 0])), Wait(0.05)]


def _run(cfg, tmp_path, stem, after_run=lambda: None):
    with Bench(cfg) as b:
        b.record_to(tmp_path, stem)
        b.power_on()
        assert b.run(_move(b)).ok
        after_run()
        (path,) = b.write_recording(tmp_path, stem)
        return b, path


def _can_groups(mdf):
    return [i for i, g in enumerate(mdf.groups) if g.channel_group.flags & 0x2]


def test_can_frames_in_the_file_equal_a_plain_listener_on_the_same_bus(cabinet_config, tmp_path):
    cfg = cabinet_config()
    listener = can.Bus(**cfg.backend_options["can"])
    frames = []
    at_end = []

    def run_ended():   # every frame of the run has reached both connections
        time.sleep(0.2)
        at_end.append(len(frames))

    notifier = can.Notifier(listener, [frames.append], timeout=0.05)
    try:
        b, path = _run(cfg, tmp_path, "run", run_ended)
        time.sleep(0.2)
    finally:
        notifier.stop()
        listener.shutdown()
    assert len(frames) > 10 * b.tick   # SYNC, RPDOs, TPDOs every tick, plus the boot
    with MDF(str(path)) as mdf:
        (gi,) = _can_groups(mdf)
        grp = mdf.groups[gi]
        assert grp.channel_group.acq_source.bus_type == 2        # SI: bus type CAN
        assert grp.channel_group.acq_source.source_type == 2     # SI: a bus
        assert CAN_MEMBERS <= {c.name for c in grp.channels}
        assert 1 in mdf.bus_logging_map["CAN"]                   # asammdf sees CAN bus logging
        ids = mdf.get("CAN_DataFrame.ID", group=gi).samples
        dlc = mdf.get("CAN_DataFrame.DLC", group=gi).samples
        n = mdf.get("CAN_DataFrame.DataLength", group=gi).samples
        data = mdf.get("CAN_DataFrame.DataBytes", group=gi).samples
        dirs = mdf.get("CAN_DataFrame.Dir", group=gi).samples
        ide = mdf.get("CAN_DataFrame.IDE", group=gi).samples
        t = mdf.get("CAN_DataFrame.ID", group=gi).timestamps
    # the monitor stops before the backend's close frames: the file is a prefix of what the
    # listener saw, holding at least every frame of the run
    # (python-can's virtual bus delivers the frames of two sending threads to two receivers in
    # either order: each identifier's own sequence is what both must agree on)
    assert at_end[0] <= ids.size <= len(frames)
    got: dict[int, list] = {}
    for i, d, k, e, r in zip(ids.tolist(), dlc.tolist(), (bytes(d[:k]) for d, k in zip(data, n)), ide.tolist(),
                             dirs.tolist()):
        got.setdefault(i, []).append((d, k, e, r))
    seen: dict[int, list] = {}
    for m in frames:
        seen.setdefault(m.arbitration_id, []).append((m.dlc, bytes(m.data), int(m.is_extended_id),
                                                      0 if m.is_rx else 1))
    assert set(got) <= set(seen)
    for i, seq in got.items():
        assert seq == seen[i][:len(seq)], hex(i)   # the file: a prefix of each identifier's frames
    # virtual time: a frame's time is the bench slot current at receipt
    assert np.all(np.diff(t) >= 0) and t[-1] <= b.slot * b.period_s + 1e-12
    np.testing.assert_allclose(t / b.period_s, np.rint(t / b.period_s), atol=1e-9)
    # our own reader agrees with asammdf
    own = read_can_frames(path)
    assert own["ID"].tolist() == ids.tolist() and own["time"].tolist() == t.tolist()
    # asammdf's bus-logging decoder (a DBC) decodes the frames of one identifier
    cob = max((i for i, seq in got.items() if seq[0][0] == 8), key=lambda i: len(got[i]))
    dbc = tmp_path / "one.dbc"
    dbc.write_text(f'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: N\n\nBO_ {cob} F: 8 N\n'
                   ' SG_ lo : 0|32@1+ (1,0) [0|0] "" Vector__XXX\n'
                   ' SG_ hi : 32|32@1+ (1,0) [0|0] "" Vector__XXX\n\n')
    with MDF(str(path)) as mdf:
        out = mdf.extract_bus_logging({"CAN": [(str(dbc), 0)]})
        lo, hi = out.get("lo").samples, out.get("hi").samples
    want = [d for _, d, _, _ in got[cob]]
    assert lo.tolist() == [int.from_bytes(d[:4], "little") for d in want]
    assert hi.tolist() == [int.from_bytes(d[4:], "little") for d in want]


def test_the_data_group_is_the_same_with_and_without_the_can_group(cabinet_config, tmp_path):
    channel = f"test-{time.monotonic_ns()}"
    base = cabinet_config(can={"interface": "virtual", "channel": channel})
    _, with_can = _run(base, tmp_path, "with")
    _, without = _run(override(base, recording=RecordingSpec(can=False)), tmp_path, "without")
    with MDF(str(without)) as mdf:
        assert _can_groups(mdf) == []
    a, b = load_recording(with_can), load_recording(without)
    assert a.signals == b.signals and a.ticks == b.ticks
    assert a.data.tobytes() == b.data.tobytes()   # bit-identical: the CAN group is separate


def test_a_run_on_the_fmu_backend_has_no_can_group(tmp_path):
    _, path = _run(BenchConfig(), tmp_path, "fmu")
    with MDF(str(path)) as mdf:
        assert _can_groups(mdf) == []
        assert not {c.name for g in mdf.groups for c in g.channels} & CAN_MEMBERS
    assert read_can_frames(path) is None


def test_recording_table_of_a_scenario_selects_exactly_the_globbed_signals(tmp_path):
    sc = scenario_from_dict({"steps": [{"do": "enable"}, {"do": "wait", "seconds": 0.02}],
                             "recording": {"signals": ["joint*.q_rad", "tool.*"],
                                           "decimation": {"tool": 5}}})
    res = ScenarioRunner(sc, out_dir=tmp_path, log=None).run()
    assert res.ok
    with Bench(BenchConfig()) as b:
        want = {s.name for s in b.registry.select(["joint*.q_rad", "tool.*"]).signals}
    with MDF(str(tmp_path / "recording.mf4")) as mdf:
        names = {c.name for g in mdf.groups for c in g.channels} - {"time"}
        assert names == want and len(want) == 6 + 3
        acc = mdf.get("tool.accel_x_m_s2")
        q = mdf.get("joint1.q_rad")
        np.testing.assert_array_equal(acc.timestamps, q.timestamps[::5])


@pytest.mark.parametrize("table, key", [
    ('signals = ["joint*.nope"]', "recording.signals"),
    ('signals = "joint1.q_rad"', "recording.signals"),
    ("decimation = {tool = 0}", "recording.decimation.tool"),
    ("decimation = {toool = 2}", "recording.decimation.toool"),
    ("can = 1", "recording.can"),
    ("signal = []", "recording.signal"),
])
def test_a_bad_recording_table_is_one_line_naming_file_and_key(tmp_path, table, key):
    sc = tmp_path / "bad.scenario.toml"
    sc.write_text(f'[[steps]]\ndo = "enable"\n\n[recording]\n{table}\n')
    with pytest.raises(ScenarioError) as exc:
        load_scenario(sc)
    msg = str(exc.value)
    assert "\n" not in msg and str(sc) in msg and f"key '{key}'" in msg
    bench = tmp_path / "bad.bench.toml"
    bench.write_text(f"[recording]\n{table}\n")
    with pytest.raises(BenchFileError) as exc:
        load_bench(bench)
    msg = str(exc.value)
    assert "\n" not in msg and str(bench) in msg and f"key '{key}'" in msg


def test_recording_table_of_a_bench_file_is_the_default_selection(tmp_path):
    f = tmp_path / "b.toml"
    f.write_text('[recording]\nsignals = ["joint2.*"]\ncan = false\n')
    cfg = load_bench(f)
    assert cfg.recording == RecordingSpec(("joint2.*",), (), False)
    _, path = _run(cfg, tmp_path, "b")
    rec = load_recording(path)
    assert set(rec.signals) == {n for n in Bench(cfg).registry.names if n.startswith("joint2.")}


def _seq(ids, data, n):
    return [(int(i), bytes(d[:k])) for i, d, k in zip(ids, data, n)]


def test_socketcand_hub_a_second_client_logs_the_traffic(hub_config, tmp_path):
    cfg = hub_config(channel="vcan-rec")
    c = cfg.backend_options["can"]
    listener = can.Bus(interface="socketcand", host=c["host"], port=c["port"], channel=c["channel"])
    frames = []
    notifier = can.Notifier(listener, [frames.append], timeout=0.05)
    try:
        b, path = _run(cfg, tmp_path, "hub", lambda: time.sleep(0.3))
        time.sleep(0.2)
    finally:
        notifier.stop()
        listener.shutdown()
    got = read_can_frames(path)
    assert got is not None and got["ID"].size > 10 * b.tick
    mine = _seq(got["ID"], got["DataBytes"], got["DataLength"])
    theirs = [(m.arbitration_id, bytes(m.data)) for m in frames]
    # the monitor joins the hub after the backend started it: a contiguous part of the traffic
    starts = [k for k in range(len(theirs) - len(mine) + 1) if theirs[k:k + len(mine)] == mine]
    assert starts, "the logged frames are not a contiguous run of the listener's"
    # virtual time: a frame has the slot of its receipt. The k-th SYNC goes out on the run's k-th
    # tick, so its slot is that tick or a little later, never a hold's length later (the hub
    # holds a new passive client's frames until it speaks: a frame logged at the run's end)
    sync_t = got["time"][got["ID"] == 0x080]
    lag = np.rint(sync_t / b.period_s) - np.arange(sync_t.size)
    assert sync_t.size == b.tick and lag.min() >= 0 and np.percentile(lag, 90) <= 20, lag


@pytest.mark.parametrize("cabinet", [
    "process",  # the cabinet in its own process over the hub, the monitor the hub's tap
    pytest.param("thread", marks=pytest.mark.xfail(strict=False, reason=(
        "open (issue 20): in real time the thread cabinet's threads get too little time beside the "
        "pinned loop on two cores and the link may be lost; then the monitor's frames arrive after the "
        "run and are stamped with its end")))])
def test_real_time_frames_are_on_the_run_time_axis(cabinet, cabinet_config, hub_config, tmp_path):
    base = hub_config(channel=f"rt{time.monotonic_ns()}") if cabinet == "process" else cabinet_config()
    cfg = replace(base, realtime=True, period_s=4e-3)   # a bus that fits
    with Bench(cfg) as b:   # the run's result is not the point (a loaded machine may fault it)
        b.record_to(tmp_path, "rt")
        b.power_on()
        b.run(_move(b))
        (path,) = b.write_recording(tmp_path, "rt")
    assert b.tick > 20
    got = read_can_frames(path)
    t, ids = got["time"], got["ID"]
    end = b.slot * b.period_s
    run = t > 0
    assert run.sum() > 5 * b.tick
    # the run's cyclic traffic (SYNC, PDOs) is stamped inside the run; heartbeats, EMCYs and the
    # fault reaction's frames may follow its end until the monitor stops (real frames, real times)
    cyclic = run & ((ids == 0x80) | ((ids >= 0x180) & (ids < 0x580)))
    late = cyclic & (t > end + 0.05)
    assert not late.any(), (end, [(hex(i), round(float(x), 4)) for i, x in zip(ids[late], t[late])][:10])
    # SYNC (0x80) goes out once a tick: its times advance with the loop's
    sync = t[(ids == 0x80) & run]
    assert sync.size >= 0.5 * b.tick
    assert np.median(np.diff(sync)) == pytest.approx(b.period_s, rel=0.25)
