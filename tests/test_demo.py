"""The demo end to end (shortened settling), through the CLI as a user runs it."""

import json

import pytest

from hil.cli import main
from hil.recorder import load_recording
from hil.analysis.report import REPORT_KEYS


@pytest.fixture(scope="module")
def demo_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    assert main(["demo", "--out", str(out), "--settle", "0.6", "--no-progress"]) == 0
    return out


@pytest.mark.slow
def test_report_json_has_exactly_the_contract_keys(demo_out):
    rep = json.loads((demo_out / "report.json").read_text())
    assert set(rep) == {"t_curve", "s_curve", "reduction_pct", "loop", "run", "config"}
    for k in ("t_curve", "s_curve", "reduction_pct"):
        assert set(rep[k]) == set(REPORT_KEYS)
    assert set(rep["run"]) == {"simulated_s", "wall_s", "realtime_factor"}
    assert {"robot", "move", "limits", "backend"} <= set(rep["config"])
    loop = rep["loop"]
    for k in ("period_s", "ticks", "overruns", "skipped", "lateness_us", "work_us"):
        assert k in loop
    assert set(loop["work_us"]) == {"p50", "p99", "p99_9", "max"}
    # reduction is 100·(T − S)/T of the reported numbers
    t, s = rep["t_curve"]["peak_to_peak"], rep["s_curve"]["peak_to_peak"]
    assert rep["reduction_pct"]["peak_to_peak"] == pytest.approx(100 * (t - s) / t)


@pytest.mark.slow
def test_s_curve_lowers_vibration(demo_out):
    rep = json.loads((demo_out / "report.json").read_text())
    assert rep["s_curve"]["peak_to_peak"] < rep["t_curve"]["peak_to_peak"]
    assert rep["s_curve"]["band_10_30_max"] < rep["t_curve"]["band_10_30_max"]
    assert rep["reduction_pct"]["band_10_30_max"] > 10.0


@pytest.mark.slow
def test_report_files_and_recording(demo_out):
    for name in ("report.md", "time_domain.png", "spectrum.png", "recording.mf4"):
        assert (demo_out / name).is_file(), name
    md = (demo_out / "report.md").read_text()
    assert "paper" in md and "spectrum.png" in md
    rec = load_recording(demo_out / "recording.mf4")
    labels = [e.label for e in rec.events]
    assert "T-curve move" in labels and "S-curve move" in labels
    assert rec.metadata["backend"] == "fmu" and "demo" in rec.metadata
    assert rec.dropped == 0 and rec.ticks == json.loads((demo_out / "report.json").read_text())["loop"]["ticks"] - 1


@pytest.mark.slow
def test_secondary_vibration_only_metric(demo_out):
    """docs/EXPERIMENT.md: with the commanded acceleration removed as well, the p-p reduction is
    larger than on the paper's signal (the rigid-body part is common to both curves)."""
    rep = json.loads((demo_out / "report.json").read_text())
    sec = json.loads((demo_out / "vibration_only.json").read_text())
    assert set(sec) == {"t_curve", "s_curve", "reduction_pct"}
    assert sec["reduction_pct"]["peak_to_peak"] > rep["reduction_pct"]["peak_to_peak"] + 5.0
    assert sec["t_curve"]["peak_to_peak"] < rep["t_curve"]["peak_to_peak"]  # the rigid part is gone
    assert "Secondary (vibration only" in (demo_out / "report.md").read_text()


def test_commanded_acceleration_is_the_profile_along_the_line():
    """On a T-curve line the commanded tool acceleration is the profile's a(t) along the line
    (rotated into the tool frame): an analytic reference."""
    import numpy as np

    from controller.kinematics import fk
    from controller.motion import CartesianLimits
    from controller.profiles import TCurve
    from hil.bench import Bench
    from hil.bench_config import BenchConfig
    from hil.steps import Enable, Mark, MoveLinear
    from hil.demo import commanded_acceleration

    with Bench(BenchConfig()) as b:
        b.power_on()
        start = fk(b.robot, b.robot.home)
        goal = start.copy()
        goal[:3, 3] += (0.0, 0.2, 0.0)
        lim = CartesianLimits(v_max=0.5, a_max=2.0)
        assert b.run([Enable(), Mark("go"), MoveLinear(goal, "T", lim)]).ok
        first = next(e.row for e in b.recorder.events if e.label == "go")
        prof = TCurve(0.2, 0.5, 2.0)
        n = int(prof.duration / b.period_s) - 2
        a = commanded_acceleration(b, first + 1, n)
        q_set = np.column_stack([b.recorder.column(f"joint{i}.q_set_rad") for i in range(1, 7)])
        t0, t1 = fk(b.robot, q_set[first]), fk(b.robot, q_set[-1])
        r = t0[:3, :3]  # the tool orientation is constant on this line
        u_tool = r.T @ ((t1[:3, 3] - t0[:3, 3]) / np.linalg.norm(t1[:3, 3] - t0[:3, 3]))
        along = a @ u_tool
        t = (np.arange(n) + 1) * b.period_s
        ref = prof.sample(t)[2]
        inside = np.ones(n, dtype=bool)  # away from the steps of a(t) (and the very start)
        for k in np.flatnonzero(np.diff(ref) != 0).tolist() + [0]:
            inside[max(k - 2, 0):k + 3] = False
        assert inside.sum() > 0.9 * n
        assert np.abs(along - ref)[inside].max() < 0.02
        # nothing across the line (the orientation turns by the start's few mrad of sag: 1e-4)
        assert np.linalg.norm(a - np.outer(along, u_tool), axis=1).max() < 1e-4
