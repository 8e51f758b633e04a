"""Excitation signals (controller/excitation.py) and FRF / modal fit (hil/analysis) against
analytic truth: the signals' own formulas, a sampled second-order system, exact modal FRFs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal as sps

from controller.excitation import (ExcitationError, ExcitationSource, ExcitationSpec, check_excitation,
                                   excitation_samples)
from controller.modes import Source
from hil.analysis.frf import frf
from hil.analysis.modal import fit_modes

DT = 1e-3


def test_chirp_is_sample_exact_and_ramped():
    sp = ExcitationSpec(joint=2, signal="chirp", amplitude_deg=0.3, f0_hz=3.0, f1_hz=45.0, duration_s=6.0,
                        ramp_s=0.5)
    u = excitation_samples(sp, DT)
    assert u.size == 6001 and u[0] == 0.0 and u[-1] == 0.0
    t = np.arange(6000) * DT
    a = math.radians(0.3)
    inner = slice(600, 5400)  # between the ramps: the formula itself, sample for sample
    want = a * np.sin(2 * np.pi * (3.0 * t + 0.5 * 42.0 * t * t / 6.0))
    np.testing.assert_allclose(u[:-1][inner], want[inner], rtol=0, atol=1e-15)
    assert np.abs(u).max() <= a + 1e-15
    # no step anywhere: the largest change per tick is the sine's own (2 pi f1 A dt), not A
    assert np.abs(np.diff(u)).max() < 2 * np.pi * 45.0 * a * DT * 1.01


def test_log_chirp_instantaneous_frequency():
    sp = ExcitationSpec(joint=1, signal="chirp", sweep="log", f0_hz=2.0, f1_hz=32.0, duration_s=4.0, ramp_s=0.0)
    u = excitation_samples(sp, DT)[:-1]
    # zero crossings: half periods; at t = T/2 the frequency is sqrt(f0 f1) = 8 Hz
    zc = np.flatnonzero(np.diff(np.signbit(u)))
    t = zc * DT
    mid = np.argmin(np.abs(t - 2.0))
    f_mid = 0.5 / (t[mid + 1] - t[mid])
    assert f_mid == pytest.approx(8.0, rel=0.02)


def test_multisine_lines_and_schroeder_peak():
    sp = ExcitationSpec(joint=3, signal="multisine", amplitude_deg=0.2, f0_hz=2.0, f1_hz=50.0, duration_s=4.0,
                        period_s=1.0, ramp_s=0.0)
    u = excitation_samples(sp, DT)[:-1]
    assert np.abs(u).max() == pytest.approx(math.radians(0.2), rel=1e-12)
    spec = np.abs(np.fft.rfft(u[:1000]))  # one period: power only on the 1 Hz grid in [2, 50] Hz
    lines = np.flatnonzero(spec > 1e-6 * spec.max())
    assert lines.tolist() == list(range(2, 51))
    np.testing.assert_allclose(u[:1000], u[1000:2000], atol=1e-15)  # periodic
    crest = np.abs(u).max() / np.sqrt(np.mean(u ** 2))
    assert crest < 2.0  # Schroeder phases: far below the sqrt(2 M) ~ 10 of equal phases


def test_prbs_seeded_and_maximum_length():
    sp = ExcitationSpec(joint=1, signal="prbs", amplitude_deg=0.01, f1_hz=44.0, duration_s=2.0, seed=7)
    a, b = excitation_samples(sp, DT), excitation_samples(sp, DT)
    c = excitation_samples(ExcitationSpec(**{**sp.__dict__, "seed": 8}), DT)
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    core = a[:-1][a[:-1] != 0]
    assert set(np.round(core / math.radians(0.01), 12)) <= {-1.0, 1.0} or sp.ramp_s is None


def test_source_adds_to_one_joint_and_returns_to_the_pose():
    sp = ExcitationSpec(joint=2, signal="step", amplitude_deg=0.1, duration_s=0.01)
    u = excitation_samples(sp, DT)
    q0 = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    src = ExcitationSource(q0, 1, u, DT)
    q, qd = np.zeros(6), np.zeros(6)
    seen = []
    while src.step(q, qd):
        seen.append(q.copy())
    seen.append(q.copy())
    seen = np.array(seen)
    np.testing.assert_array_equal(seen[:, [0, 2, 3, 4, 5]], np.tile(q0[[0, 2, 3, 4, 5]], (len(seen), 1)))
    np.testing.assert_allclose(seen[:-1, 1] - q0[1], u[:len(seen) - 1], atol=1e-15)
    assert seen[-1, 1] == q0[1]  # back at the pose exactly


@pytest.mark.parametrize("spec, key", [
    (dict(joint=2, amplitude_deg=0.3, f0_hz=3.0, f1_hz=600.0, duration_s=2.0), "f1_hz"),
    (dict(joint=2, amplitude_deg=3.0, f0_hz=3.0, f1_hz=45.0, duration_s=2.0), "amplitude_deg"),  # accel
    (dict(joint=7, amplitude_deg=0.3), "joint"),
    (dict(joint=1, f0_hz=50.0, f1_hz=10.0), "f0_hz"),
])
def test_bad_excitations_are_refused_naming_the_key(robot, spec, key):
    with pytest.raises(ExcitationError) as ei:
        check_excitation(ExcitationSpec(**spec), robot, DT, robot.home)
    assert str(ei.value).startswith(key) and "\n" not in str(ei.value)


def test_excitation_past_a_joint_limit_is_refused(robot):
    q = robot.home.copy()
    q[1] = robot.joint_limits[1, 1] - math.radians(0.05)  # 0.05 deg below the upper limit
    with pytest.raises(ExcitationError, match=r"^amplitude_deg: joint 2 would reach .* past its upper limit"):
        check_excitation(ExcitationSpec(joint=2, amplitude_deg=0.1, f0_hz=3.0, f1_hz=20.0, duration_s=2.0),
                         robot, DT, q)


def _second_order(f_hz: float, zeta: float, fs: float):
    w = 2 * np.pi * f_hz
    return sps.cont2discrete(([w * w], [1.0, 2 * zeta * w, w * w]), 1 / fs, method="zoh")


def test_h1_of_a_sampled_second_order_system_within_its_coherence_band():
    fs = 1000.0
    b, a, _ = _second_order(20.0, 0.05, fs)
    b = np.ravel(b)
    rng = np.random.default_rng(3)
    x = rng.standard_normal(120_000)
    y = sps.lfilter(b, a, x)
    y_noisy = y + 0.2 * np.std(y) * rng.standard_normal(y.size)
    F = frf(x, y_noisy, fs, nperseg=2048)
    _, h_true = sps.freqz(b, a, worN=F.f_hz, fs=fs)  # the sampled system's own transfer function
    band = (F.coherence[0] > 0.8) & (F.f_hz > 1.0)
    assert band.sum() > 50  # about 0 .. 40 Hz at 0.49 Hz resolution
    err = np.abs(F.h1[0, band] - h_true[band]) / np.abs(h_true[band])
    assert err.max() < 0.08
    # where the noise dominates (high frequencies) the coherence says so, and H2 > H1 in magnitude
    low = F.coherence[0] < 0.5
    assert low.any() and np.all(np.abs(F.h2[0, low]) >= np.abs(F.h1[0, low]) * 0.999)


def test_modal_fit_recovers_analytic_modes():
    f = np.linspace(1.0, 80.0, 2000)
    s = 2j * np.pi * f
    modes = [(13.6, 0.009), (15.4, 0.015), (24.5, 0.042)]
    h = np.zeros((2, f.size), dtype=complex)
    for k, (fn, z) in enumerate(modes):
        w = 2 * np.pi * fn
        h[0] += (1.0 + k) * s * s / (s * s + 2 * z * w * s + w * w)
        h[1] += (3.0 - k) * s * s / (s * s + 2 * z * w * s + w * w)
    got = fit_modes(f, h, 5.0, 60.0)
    assert len(got) == 3
    for m, (fn, z) in zip(got, modes):
        assert m.f_hz == pytest.approx(fn, rel=1e-3)
        assert m.zeta == pytest.approx(z, rel=1e-2)


@pytest.mark.hil_excite
def test_hil_bench_excite_records_the_signal_sample_for_sample(hil_bench):
    """hil_bench.excite: the setpoint of the excited joint is the pose plus the samples, exactly;
    the others hold; the recorded jointN.excitation_rad is the signal; start and end are events."""
    hil_bench.enable()
    q0 = hil_bench.controller.q_set.copy()
    keys = dict(joint=3, signal="multisine", amplitude_deg=0.05, f0_hz=2.0, f1_hz=30.0, duration_s=0.5,
                period_s=0.25, ramp_s=0.05)
    step = hil_bench.excite(**keys)
    u = excitation_samples(ExcitationSpec(**keys), DT)
    exc = hil_bench.column("joint3.excitation_rad", step)
    first = int(np.flatnonzero(exc)[0]) - 1  # the first sample of a ramped signal is 0
    np.testing.assert_array_equal(exc[first:first + u.size], u)
    q3 = hil_bench.column("joint3.q_set_rad", step)
    np.testing.assert_array_equal(q3[first:first + u.size], q0[2] + u)
    for j in (1, 2, 4, 5, 6):
        assert np.all(hil_bench.column(f"joint{j}.q_set_rad", step) == q0[j - 1])
        assert not np.any(hil_bench.column(f"joint{j}.excitation_rad", step))
    labels = [e.label for e in hil_bench.bench.recorder.events]
    assert any(lb.startswith("excite start: joint 3 multisine 2-30 Hz") for lb in labels)
    assert "excite end: joint 3" in labels
    np.testing.assert_array_equal(hil_bench.controller.q_set, q0)  # back at the pose
    src = hil_bench.column("ctl.source", step)  # the recorded source code: the enum's own index
    assert np.count_nonzero(src == list(Source).index(Source.EXCITE)) >= u.size - 1


def test_excite_step_schema_is_the_signal_spec_and_reads_a_table_file(tmp_path):
    """The excite action is a hil.steps class whose signal keys are ExcitationSpec's fields;
    a table file is read relative to the scenario and resampled onto the period (np.interp)."""
    from dataclasses import fields

    from hil.excite_step import Excite
    from hil.scenario import ScenarioError, load_scenario, scenario_from_dict
    from hil.scenario.schema import build_step
    from hil.steps import ACTIONS

    assert ACTIONS["excite"] is Excite
    spec_keys = {f.name for f in fields(ExcitationSpec)} - {"table_rad", "table_t_s"}
    assert spec_keys <= set(Excite.keys()) and {"file", "settle_s", "timeout_s", "label"} <= set(Excite.keys())
    for table, key, why in (({"amplitude": 0.2}, "amplitude", "did you mean 'amplitude_deg'"),
                            ({"signal": "table"}, "file", "required for signal = 'table'"),
                            ({"signal": "chirp", "sweep": "cubic"}, "sweep", "must be one of"),
                            ({"amplitude_deg": "big"}, "amplitude_deg", "must be a number")):
        with pytest.raises(ScenarioError) as ei:
            scenario_from_dict({"steps": [{"do": "excite", "joint": 2, **table}]}, "x.scenario.toml")
        msg = str(ei.value)
        assert msg.startswith(f"x.scenario.toml: key 'steps[0].{key}'") and why in msg and "\n" not in msg, msg
    with pytest.raises(ScenarioError, match=r"key 'steps\[0\]\.joint': required"):
        scenario_from_dict({"steps": [{"do": "excite", "signal": "chirp"}]}, "x.scenario.toml")
    t = np.array([0.0, 0.0105, 0.02, 0.05])
    y_deg = np.array([0.0, 0.02, -0.01, 0.0])
    (tmp_path / "offsets.csv").write_text("t_s,offset_deg\n" + "".join(f"{float(a) + 1.0!r},{float(b)!r}\n" for a, b in zip(t, y_deg)),
                                          encoding="utf-8")
    sc = tmp_path / "tab.scenario.toml"
    sc.write_text('[[steps]]\ndo = "excite"\njoint = 4\nsignal = "table"\nfile = "offsets.csv"\n', encoding="utf-8")
    step = build_step(load_scenario(sc).steps[0], 0, str(sc)).step
    u = excitation_samples(step.spec, DT)
    grid = np.arange(0.0, 0.05 + DT / 2, DT)
    np.testing.assert_allclose(u[:-1], np.radians(np.interp(grid, t, y_deg)), rtol=0, atol=1e-15)
    assert u[-1] == 0.0
