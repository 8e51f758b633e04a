"""The physics the vibration study is checked against (docs/EXPERIMENT.md), and the mode measurement.

* :func:`sinc_law_pct` — band reduction (%) of an S-curve against the T-curve of the same limits,
  ``100·(1 − |sinc(f·Tj)|)``;
* :func:`shaper_gain` — a shaper's residual-vibration ratio at a frequency;
* :func:`time_matched_a_max` — the T-curve ``a_max`` that makes it as long as a given move;
* :func:`linear_mode_signal` — one linear second-order mode driven by a move's acceleration
  (the study's "model" column);
* :func:`measure_mode` — dominant mode ``f`` (Hz), ``f_n`` and damping ``ζ`` from a residual ring.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from controller.profiles import SCurve, TCurve
from controller.shaping import make_shaper, shape_samples
from controller.errors import RunError
from hil.analysis.vibration import amplitude_spectrum, band_amplitude, table2_stats

if TYPE_CHECKING:  # a move description only (distance, limits, profile, shaper); no bench
    from hil.demo import LineMove

__all__ = ["StudyError", "sinc_law_pct", "shaper_gain", "time_matched_a_max", "linear_mode_signal", "model_metrics",
           "measure_mode"]


class StudyError(RunError):
    """The study could not run (reference run failed, mode not found, bad parameters)."""


def sinc_law_pct(ftj: float | np.ndarray) -> float | np.ndarray:
    """Expected band reduction (%) of an S-curve vs the T-curve: ``100·(1 − |sinc(f·Tj)|)``."""
    return 100.0 * (1.0 - np.abs(np.sinc(ftj)))


def shaper_gain(kind: str, design_hz: float, zeta: float, f_hz: float) -> float:
    """``|Σ A_i·exp(−j2πf·t_i)|`` of the shaper designed for ``design_hz`` (Hz), ``zeta``, at
    ``f_hz``: the factor a shaper puts on the spectrum at the mode (dimensionless)."""
    s = make_shaper(kind, design_hz, zeta)
    t, a = np.asarray(s.times_s), np.asarray(s.amplitudes)
    return float(abs(np.sum(a * np.exp(-2j * np.pi * f_hz * t))))


def time_matched_a_max(distance_m: float, v_max: float, a_max: float, duration_s: float,
                       *, tol_s: float = 1e-12) -> float:
    """The T-curve ``a_max'`` (m/s², ``<= a_max``) with ``v_max`` fixed whose duration over
    ``distance_m`` equals ``duration_s`` (s, >= the T-curve's own): bisection on
    ``TCurve.duration``, which decreases monotonically with ``a_max``."""
    def dur(a: float) -> float:
        return TCurve(distance_m, v_max, a).duration

    if duration_s < dur(a_max) - tol_s:
        raise StudyError(f"cannot speed a T-curve up to {duration_s:.6f} s (it takes {dur(a_max):.6f} s)")
    hi, lo = a_max, a_max
    while dur(lo) < duration_s:
        lo /= 2.0
        if lo < 1e-9 * a_max:
            raise StudyError(f"no T-curve a_max reaches {duration_s} s (v_max {v_max} m/s too high?)")
    for _ in range(200):  # [lo, hi] brackets: dur(lo) >= duration_s >= dur(hi)
        mid = 0.5 * (lo + hi)
        if dur(mid) >= duration_s:
            lo = mid
        else:
            hi = mid
        if abs(dur(lo) - duration_s) <= tol_s or hi - lo <= 4e-16 * hi:
            break
    return lo


def _envelope_decay(ring: np.ndarray, fs_hz: float, f_hz: float) -> tuple[float, float]:
    """Decay rate σ (1/s) of the ring's envelope near ``f_hz`` and the fit's R² (a straight line
    through ``ln|envelope|`` over 10–80 % of the ring, where it is above 3 % of its peak)."""
    n = ring.size
    nfft = 1 << math.ceil(math.log2(4 * n))
    spec = np.fft.fft(ring, nfft)
    fr = np.fft.fftfreq(nfft, 1.0 / fs_hz)
    half_bw = max(2.0, 0.15 * f_hz)
    spec *= np.where((fr > 0) & (np.abs(fr - f_hz) <= half_bw), 2.0, 0.0)
    env = np.abs(np.fft.ifft(spec)[:n])
    t = np.arange(n) / fs_hz
    idx = np.arange(int(0.1 * n), int(0.8 * n))
    idx = idx[env[idx] > 0.03 * env.max()]  # above the floor the ring decays into
    if idx.size < 3:
        return math.nan, 0.0
    y = np.log(env[idx])
    p = np.polyfit(t[idx], y, 1)
    resid = y - np.polyval(p, t[idx])
    r2 = 1.0 - float(resid @ resid) / max(float(((y - y.mean()) ** 2).sum()), 1e-300)
    return -float(p[0]), r2


def linear_mode_signal(move: LineMove, f_n_hz: float, zeta: float, n: int, dt: float) -> np.ndarray:
    """The analysis chain's reference: an ideal linear single mode driven by the move.

    The commanded acceleration along the line (m/s², the move's profile sampled every ``dt``
    s, shaped like the controller does if the move has a shaper) through
    ``ω²/(s² + 2ζωs + ω²)`` (``ω = 2π·f_n_hz``; exact zero-order-hold discretisation), ``n``
    samples from the move's start, mean removed. Analysed like a bench run it shows what the
    law + the window + the band maximum give without the plant's other dynamics.
    """
    d, v, a = move.distance_m, move.v_max, move.a_max
    prof = TCurve(d, v, a) if move.profile == "T" else SCurve(d, v, a, move.j_max)
    k = np.arange(int(math.ceil(prof.duration / dt - 1e-9)) + 1)
    acc = np.asarray(prof.sample(np.minimum(k * dt, prof.duration))[2], dtype=float)
    acc[-1] = 0.0
    if move.shaper is not None:
        acc = shape_samples(acc, dt, make_shaper(move.shaper, move.shaper_hz, move.shaper_zeta))
    u = np.zeros(n)
    u[:min(n, acc.size)] = acc[:n]
    w = 2.0 * math.pi * f_n_hz
    A = np.array([[0.0, 1.0], [-w * w, -2.0 * zeta * w]])
    lam, vec = np.linalg.eig(A)
    phi = (vec @ np.diag(np.exp(lam * dt)) @ np.linalg.inv(vec)).real
    gam = np.linalg.solve(A, (phi - np.eye(2)) @ np.array([0.0, w * w]))
    x = np.zeros(2)
    y = np.empty(n)
    for i in range(n):
        y[i] = x[0]
        x = phi @ x + gam * u[i]
    return y - y.mean()


def model_metrics(move: LineMove, mode: Mapping[str, Any], n: int, dt: float) -> dict[str, float]:
    y = linear_mode_signal(move, mode["f_n_hz"], mode["zeta"], n, dt)
    m = table2_stats(y)
    m["band_10_30_max"], m["band_10_30_freq_hz"] = band_amplitude(y, 1.0 / dt)
    return m


def measure_mode(signal: Sequence[float], fs_hz: float, ring_start_s: float, *,
                 search_hz: tuple[float, float] = (5.0, 60.0),
                 zeta_default: float = 0.025) -> dict[str, Any]:
    """Dominant mode from a residual ring: ``signal`` (m/s²) from ``ring_start_s`` (s) on.

    Returns ``{f_hz (damped, spectral peak), f_n_hz (undamped), zeta, zeta_source,
    sigma_1_s, fit_r2, ring_amplitude (m/s², spectrum peak), ring_s (length, s)}``.
    """
    x = np.asarray(signal, dtype=float)
    i0 = int(round(ring_start_s * fs_hz))
    ring = x[i0:] - x[i0:].mean()
    if ring.size < int(0.2 * fs_hz):
        raise StudyError(f"ring too short ({ring.size} samples) to measure the mode")
    f, a = amplitude_spectrum(ring, fs_hz, window="hann", pad=16)
    sel = np.flatnonzero((f >= search_hz[0]) & (f <= search_hz[1]))
    k = int(sel[np.argmax(a[sel])])
    # parabolic interpolation of the log spectrum around the peak
    la, lb, lc = np.log(a[k - 1:k + 2])
    shift = 0.5 * (la - lc) / (la - 2 * lb + lc) if (la - 2 * lb + lc) != 0 else 0.0
    f_d = float(f[k] + shift * (f[1] - f[0]))
    sigma, r2 = _envelope_decay(ring, fs_hz, f_d)
    wd = 2.0 * math.pi * f_d
    zeta = sigma / math.hypot(sigma, wd)
    source = "ring decay fit (envelope)"
    if not (math.isfinite(zeta) and 0.0 < zeta < 0.3 and r2 >= 0.8):
        zeta, source = zeta_default, f"default {zeta_default} (decay fit not credible: ζ {zeta:.4f}, R² {r2:.2f})"
        sigma = zeta * wd / math.sqrt(1.0 - zeta * zeta)
    return {"f_hz": f_d, "f_n_hz": math.hypot(wd, sigma) / (2.0 * math.pi), "zeta": zeta,
            "zeta_source": source, "sigma_1_s": sigma, "fit_r2": r2,
            "ring_amplitude": float(a[k]), "ring_s": ring.size / fs_hz, "ring_start_s": ring_start_s}
