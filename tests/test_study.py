"""hil.study: a short study through its CLI (one length, f·Tj 0.3 / 0.5 / 1.0, shortened
settle) checked against the physics of docs/EXPERIMENT.md; the time-matched control; grids with a
failing point."""

from __future__ import annotations

import json
from pathlib import Path
import math

import numpy as np
import pytest

from controller.profiles import SCurve, TCurve
from hil.recorder import load_recording
from hil.study import StudyConfig, main, measure_mode, run_grid, sinc_law_pct, time_matched_a_max


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    rc = main(["--out", str(out), "--lengths", "0.30", "--ftj-min", "0.3", "--ftj-max", "1.0",
               "--points", "2", "--errors", "-10", "10", "--settle", "1.0", "--workers", "2",
               "--no-progress"])
    assert rc == 0
    return out, json.loads((out / "study.json").read_text())


@pytest.mark.slow
def test_cli_writes_study_json_report_plots_and_recordings(study):
    out, s = study
    for name in ("study.md", "band_vs_tj.png", "time_matched.png", "shaper_robustness.png", "ring.png",
                 "time_domain.png", "spectrum.png"):
        assert (out / name).is_file(), name
    md = (out / "study.md").read_text()
    for png in ("band_vs_tj.png", "time_matched.png", "shaper_robustness.png"):
        assert f"({png})" in md
    assert "sinc" in md and "Time-matched" in md and "projected on the fixed direction" in md
    assert {"mode", "sweep", "shapers", "robustness", "checks", "runs", "failures", "signal"} <= set(s)
    assert len(list((out / "runs").glob("*.csv"))) == len(s["runs"])
    recs = sorted((out / "recordings").glob("*.mf4"))
    assert len(recs) == 3  # T, paper-like S, S + ZVD, each with its loop timing inside
    for f in recs:
        rec = load_recording(f)
        assert rec.dropped == 0 and rec.column("loop.work_s").size == rec.ticks > 0
    assert s["failures"] == []
    # every run analysed over the same window length, on the same direction
    windows = {round(r["move"]["window_s"], 9) for r in s["runs"].values()}
    dirs = {tuple(r["move"]["direction"]) for r in s["runs"].values()}
    assert len(windows) == 1 and len(dirs) == 1


@pytest.mark.slow
def test_mode_measured_from_the_ring(study):
    md = study[1]["mode"]
    assert 14.0 < md["f_hz"] < 15.5  # the default plant's first mode along the demo move ≈ 14.7 Hz
    assert 0.015 < md["zeta"] < 0.035 and md["zeta_source"].startswith("ring decay fit")


@pytest.mark.slow
def test_band_reduction_follows_the_sinc_law(study):
    sweep = study[1]["sweep"]
    assert [round(p["ftj"], 3) for p in sweep] == [0.3, 0.5, 1.0]
    for p in sweep:
        assert p["law_band_pct"] == pytest.approx(100 * (1 - abs(np.sinc(p["ftj"]))))
        assert abs(p["band_pct"] - p["law_band_pct"]) <= 5.0, p
        # p-p falls by roughly half of the band reduction
        assert 0.3 * p["law_band_pct"] < p["pp_pct"] < 0.8 * p["law_band_pct"], p
    c = study[1]["checks"]
    assert c["sinc_law_within_5_pts"] and c["paper_like_in_paper_range"]
    assert 25 <= c["paper_like_band_pct"] <= 50 and 15 <= c["paper_like_pp_pct"] <= 35


@pytest.mark.slow
def test_s_plus_zvd_removes_the_band(study):
    s = study[1]
    zvd = next(r for r in s["shapers"] if r["kind"] == "S+ZVD")
    assert zvd["nominal"]["vs_t_pct"]["band_10_30_max"] >= 90.0
    assert s["checks"]["zvd_at_least_90"]
    rob = {r["kind"]: r["rows"] for r in s["robustness"]}
    assert [r["err_pct"] for r in rob["S+ZV"]] == [-10.0, 0.0, 10.0]
    zv = {r["err_pct"]: r["vs_t_pct"]["band_10_30_max"] for r in rob["S+ZV"]}
    assert zv[0.0] > zv[-10.0] and zv[0.0] > zv[10.0]  # tuned is best


@pytest.mark.slow
def test_time_matched_control(study):
    s = study[1]
    for p in s["sweep"]:
        e = p["by_length"]["0.300"]
        d, ticks = e["duration_s"], e["move_ticks"]
        assert abs(d["Tm"] - d["S"]) < 1e-3 and abs(ticks["Tm"] - ticks["S"]) <= 1
        assert d["T"] < d["S"] and e["tm_a_max"] < s["config"]["study"]["move"]["a_max"]
        for k in ("equal_limits_pct", "time_matched_pct", "slowing_t_pct"):
            assert e[k] is not None and math.isfinite(e[k]["band_10_30_max"])
        assert p["spread"]["time_matched_pct"]["peak_to_peak"]["n"] == 1


def test_time_matched_a_max_gives_the_s_duration():
    for tj in (0.01, 0.034, 0.1):
        target = SCurve(0.3, 0.8, 5.0, 5.0 / tj).duration
        a = time_matched_a_max(0.3, 0.8, 5.0, target)
        assert a < 5.0 and TCurve(0.3, 0.8, a).duration == pytest.approx(target, abs=1e-9)
    # triangular T-curve (v_max not reached) too
    target = SCurve(0.05, 0.8, 5.0, 100.0).duration
    assert TCurve(0.05, 0.8, time_matched_a_max(0.05, 0.8, 5.0, target)).duration == pytest.approx(target, abs=1e-9)


def test_measure_mode_on_a_synthetic_ring():
    fs, f, zeta = 1000.0, 14.7, 0.025
    wn = 2 * math.pi * f / math.sqrt(1 - zeta**2)
    t = np.arange(int(2.5 * fs)) / fs
    x = np.where(t >= 0.5, 3.0 * np.exp(-zeta * wn * (t - 0.5)) * np.sin(2 * math.pi * f * (t - 0.5)), 0.0)
    x += np.random.default_rng(1).normal(0, 0.005, t.size)
    m = measure_mode(x, fs, 0.5)
    assert m["f_hz"] == pytest.approx(f, abs=0.05)
    assert m["zeta"] == pytest.approx(zeta, rel=0.1)
    assert sinc_law_pct(1.0) == pytest.approx(100.0) and sinc_law_pct(0.0) == pytest.approx(0.0)


@pytest.mark.slow
def test_grid_reports_a_failing_point_with_its_parameters(tmp_path):
    cfg = StudyConfig(settle_s=0.3, pre_settle_s=0.3)
    res = run_grid({"distance_m": [0.30, 3.0], "payload_kg": [0.0, 2.0]}, {"profile": "S", "jerk_time_s": 0.034},
                   config=cfg, out_dir=tmp_path, mode="processes", workers=2, progress=False, log=lambda s: None)
    rows = res["rows"]
    assert [r["ok"] for r in rows] == [True, True, False, False]
    bad = rows[2]
    assert bad["point"] == {"profile": "S", "jerk_time_s": 0.034, "distance_m": 3.0, "payload_kg": 0.0}
    assert "not usable" in bad["error"] and bad["params"]["move"]["goal_xyz_m"][1] == pytest.approx(1.5)
    # the payload reached the plant: it changes the numbers
    assert rows[0]["metrics"] != rows[1]["metrics"]
    assert (tmp_path / "grid.json").is_file() and (tmp_path / "grid.csv").is_file()


@pytest.mark.slow
def test_cli_grid_file(tmp_path):
    g = tmp_path / "grid.toml"
    g.write_text('[fixed]\nprofile = "S"\nsettle_s = 0.3\npre_settle_s = 0.3\n'
                 '[grid]\njerk_time_s = [0.02, 0.068]\n')
    assert main(["--grid", str(g), "--out", str(tmp_path / "out"), "--serial", "--no-progress"]) == 0
    rows = json.loads((tmp_path / "out" / "grid.json").read_text())["rows"]
    assert len(rows) == 2 and all(r["ok"] for r in rows)
    # f·Tj ≈ 1 (68 ms) vibrates much less than f·Tj ≈ 0.3
    assert rows[1]["metrics"]["band_10_30_max"] < 0.3 * rows[0]["metrics"]["band_10_30_max"]
    bad = tmp_path / "bad.toml"
    bad.write_text("[grid]\nwobble = [1, 2]\n")
    assert main(["--grid", str(bad), "--out", str(tmp_path / "o2"), "--serial", "--no-progress"]) == 2


@pytest.mark.slow
def test_grid_on_cabinet_benches_in_parallel_matches_fmu(tmp_path):
    """Runs side by side on a CAN bench get buses of their own (a private hub each, or their own
    virtual channel), none failing. The shipped hub bench boots the drives as CiA 402 (CSV): its
    numbers are the FMU backend's to the DA code / 0x60FF quantisation (the joint angles agree to
    one motor encoder count, tests/test_cabinet.py), i.e. within 0.5 % of each metric (as the demo
    check on the master, ``check_demo_on_the_master``); the cabinet in a thread without a bus file
    speaks the private "analog velocity" PDO set in lockstep: the same numbers, bit for bit."""
    from dataclasses import replace

    from hil.bench_config import BenchConfig, load_bench

    cfg = StudyConfig(settle_s=0.3, pre_settle_s=0.3)
    axes, fixed = {"jerk_time_s": [0.02, 0.05]}, {"profile": "S"}
    quiet = dict(config=cfg, progress=False, log=lambda s: None)
    ref = run_grid(axes, fixed, mode="serial", **quiet)
    hub_bench = load_bench(Path(__file__).resolve().parent.parent / "hil" / "benches" / "cabinet_hub.toml")
    thread_bench = replace(BenchConfig(), backend="cabinet")  # cabinet in a thread on a virtual bus
    assert hub_bench.backend_options["bus"].endswith("cabinet.bus.toml")  # CSV, the standard path
    for bench, bit_identical in ((hub_bench, False), (thread_bench, True)):
        res = run_grid(axes, fixed, bench_config=bench, mode="processes", workers=2, **quiet)
        assert all(r["ok"] for r in res["rows"]), [r["error"] for r in res["rows"]]
        got, want = [r["metrics"] for r in res["rows"]], [r["metrics"] for r in ref["rows"]]
        if bit_identical:
            assert got == want
            continue
        for g, w in zip(got, want):
            assert g.keys() == w.keys()
            for k in ("abs_mean", "peak_to_peak", "rms", "sqrt_amplitude", "band_10_30_max"):
                assert g[k] == pytest.approx(w[k], rel=5e-3), k
