"""Table 2 statistics and band amplitude on analytic signals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.analysis.vibration import (
    TABLE2_KEYS,
    amplitude_spectrum,
    band_amplitude,
    detrend_end_acceleration,
    gravity_in_tool,
    table2_stats,
    vibration_metrics,
)

FS = 1000.0


def sine(a: float, f: float, seconds: float, phase: float = 0.0) -> np.ndarray:
    t = np.arange(int(round(seconds * FS))) / FS
    return a * np.sin(2 * np.pi * f * t + phase)


def test_keys_exact() -> None:
    assert tuple(table2_stats(np.array([1.0, -2.0, 3.0]))) == TABLE2_KEYS


def test_sine_statistics() -> None:
    a = 2.5
    x = sine(a, 20.0, 2.0, phase=0.1)      # 40 whole periods, 50 samples each
    s = table2_stats(x)
    # (mean sqrt|sin|)^2 over a period: (2/pi * int_0^{pi/2} sin^{1/2}) ^2 = (G(3/4)/(sqrt(pi) G(5/4)))^2
    sqrt_amp = a * (math.gamma(0.75) / (math.sqrt(math.pi) * math.gamma(1.25))) ** 2
    assert s["rms"] == pytest.approx(a / math.sqrt(2), rel=1e-9)
    assert s["abs_mean"] == pytest.approx(2 * a / math.pi, rel=2e-3)     # sampled |sin|
    assert s["peak_to_peak"] == pytest.approx(2 * a, rel=2e-3)
    assert s["kurtosis"] == pytest.approx(1.5, rel=1e-9)
    assert s["skewness"] == pytest.approx(0.0, abs=1e-9)
    assert s["sqrt_amplitude"] == pytest.approx(sqrt_amp, rel=2e-3)


def test_gaussian_statistics() -> None:
    x = np.random.default_rng(12345).normal(0.3, 1.7, 400_000)
    s = table2_stats(x)
    assert s["kurtosis"] == pytest.approx(3.0, abs=0.05)
    assert s["skewness"] == pytest.approx(0.0, abs=0.02)
    assert s["rms"] == pytest.approx(math.sqrt(1.7**2 + 0.3**2), rel=5e-3)


def test_constant_signal_moments_nan() -> None:
    s = table2_stats(np.full(10, 4.0))
    assert s["rms"] == 4.0 and s["peak_to_peak"] == 0.0 and s["sqrt_amplitude"] == pytest.approx(4.0)
    assert math.isnan(s["kurtosis"]) and math.isnan(s["skewness"])


def test_band_amplitude_at_bin_frequency() -> None:
    amp, f = band_amplitude(sine(0.7, 20.0, 2.0), FS)
    assert amp == pytest.approx(0.7, rel=2e-3)
    assert f == pytest.approx(20.0, abs=0.1)


@pytest.mark.parametrize("f0, seconds", [(17.3, 3.0), (17.3, 1.37), (23.77, 2.0), (12.05, 1.0)])
def test_band_amplitude_off_bin_within_half_percent(f0: float, seconds: float) -> None:
    """Non-integer number of periods: Hann + 8x zero padding reads A within 0.5 %."""
    amp, f = band_amplitude(sine(1.3, f0, seconds, phase=0.7), FS)
    assert amp == pytest.approx(1.3, rel=5e-3)
    assert f == pytest.approx(f0, abs=0.1)


def test_flattop_window_also_reads_amplitude() -> None:
    amp, _ = band_amplitude(sine(1.0, 17.3, 3.0), FS, window="flattop", pad=1)
    assert amp == pytest.approx(1.0, rel=2e-3)


@pytest.mark.parametrize("f0", [5.0, 40.0, 4.3, 41.7])
def test_out_of_band_sine_reads_near_zero(f0: float) -> None:
    amp, _ = band_amplitude(sine(1.0, f0, 3.0, phase=0.2), FS)
    assert amp < 1e-3


def test_amplitude_spectrum_dc_and_shape() -> None:
    f, a = amplitude_spectrum(np.full(1000, 2.0), FS)
    assert f[0] == 0.0 and f[-1] == pytest.approx(FS / 2)
    assert a[0] == pytest.approx(2.0)
    assert f.shape == a.shape


def test_band_requires_lines_in_band() -> None:
    with pytest.raises(ValueError):
        band_amplitude(sine(1.0, 20.0, 1.0), FS, 10.0, 600.0)


def test_detrend_removes_constant_gravity_exactly() -> None:
    rng = np.random.default_rng(1)
    motion = rng.normal(0.0, 0.1, (500, 3))
    motion -= motion.mean(axis=0)
    g = np.array([0.0, -3.0, 9.3])
    d = detrend_end_acceleration(motion + g)
    np.testing.assert_allclose(d, motion, atol=1e-12)
    d2 = detrend_end_acceleration(motion + g, np.tile(g, (500, 1)))
    np.testing.assert_allclose(d2, motion, atol=1e-12)


def test_detrend_removes_pose_dependent_gravity() -> None:
    n = 400
    ang = np.linspace(0.0, 1.2, n)                      # tool tilting about x
    c, s = np.cos(ang), np.sin(ang)
    r = np.zeros((n, 3, 3))
    r[:, 0, 0] = 1.0
    r[:, 1, 1], r[:, 1, 2], r[:, 2, 1], r[:, 2, 2] = c, -s, s, c
    g_tool = gravity_in_tool(r)
    np.testing.assert_allclose(np.linalg.norm(g_tool, axis=1), 9.80665)
    np.testing.assert_allclose(g_tool[0], [0.0, 0.0, 9.80665])
    vib = np.zeros((n, 3))
    vib[:, 1] = sine(0.05, 20.0, n / FS)
    d = detrend_end_acceleration(vib + g_tool + 0.01, g_tool)
    np.testing.assert_allclose(d, vib - vib.mean(axis=0), atol=1e-12)
    # mean removal alone would leave the tilt in
    assert np.ptp(detrend_end_acceleration(vib + g_tool)[:, 2]) > 1.0


def test_vibration_metrics_principal_axis_and_direction() -> None:
    n = 3000
    u = np.array([1.0, 2.0, -2.0]) / 3.0
    x = sine(0.4, 18.0, n / FS, phase=0.3)
    noise = np.random.default_rng(7).normal(0.0, 1e-4, (n, 3))
    acc = np.outer(x, u) + noise + np.array([0.0, 0.0, 9.81])
    m = vibration_metrics(acc, FS)
    assert m["signal"] == "principal_axis"
    assert abs(abs(np.dot(m["direction"], u)) - 1.0) < 1e-6
    assert m["band_10_30_max"] == pytest.approx(0.4, rel=5e-3)
    assert m["band_10_30_freq_hz"] == pytest.approx(18.0, abs=0.1)
    assert m["rms"] == pytest.approx(0.4 / math.sqrt(2), rel=1e-3)
    assert m["kurtosis"] == pytest.approx(1.5, rel=1e-2)
    for k in TABLE2_KEYS + ("band_10_30_max",):
        assert k in m and all(k in m["per_axis"][ax] for ax in "xyz")
    assert m["per_axis"]["y"]["band_10_30_max"] == pytest.approx(0.4 * 2 / 3, rel=5e-3)
    m2 = vibration_metrics(acc, FS, direction=-u * 5)
    assert m2["signal"] == "direction"
    assert m2["rms"] == pytest.approx(m["rms"], rel=1e-9)
    assert m2["skewness"] == pytest.approx(-m["skewness"], abs=1e-9)
