"""End-vibration statistics of the paper (Table 2) and the 10–30 Hz band amplitude.

Definitions (the paper's, see docs/EXPERIMENT.md; population moments, all over the samples of one
scalar signal ``x``):

* absolute mean ``mean(|x|)``; peak-to-peak ``max(x) − min(x)``; RMS ``sqrt(mean(x²))``;
* square-root amplitude ``(mean(sqrt(|x|)))²``;
* kurtosis ``mean((x−μ)⁴)/σ⁴`` (non-excess: 3 for a Gaussian, 1.5 for a sine);
* skewness ``mean((x−μ)³)/σ³``; ``σ² = mean((x−μ)²)`` (ddof 0).

Amplitude spectrum (:func:`amplitude_spectrum`): single-sided, scaled so that a sine of
amplitude ``A`` reads ``A`` at its frequency. Default window: periodic Hann with coherent-gain
correction (divide by ``sum(w)`` instead of ``n``), zero-padded to the next power of two
``>= 8·n`` so the spectrum is sampled every ≤ 1/8 of a bin: the peak of a sine at *any*
frequency (integer number of periods or not) reads ``A`` within ≈ 0.2 % (scalloping of Hann
at ≤ 1/16 bin offset, measured 0.13 % for 3 s at 1 kHz). Hann rather than flat-top because its
main lobe is 2.5× narrower (the 10–30 Hz band of a 1–3 s move is only 20–60 bins wide) and its
side lobes fall off fast (18 dB/octave), so the large low-frequency commanded acceleration does
not leak into the band; ``window="flattop"`` (≤ 0.01 dB scalloping without padding, wide lobe)
and ``window="rect"`` (no window, for transients that decay inside the record) are available.
The value of a transient's spectrum depends on the record length and window: compare runs only
with the same ``fs``, length and window.

Detrending (:func:`detrend_end_acceleration`, docs/EXPERIMENT.md): the accelerometer measures
gravity + motion. Subtract the gravity reading at the current pose if given (from the encoder
angles, see :func:`gravity_in_tool`), then each axis's mean (sensor bias, residual gravity).

Scalar signal for the Table 2 numbers (:func:`vibration_metrics`): the norm of the detrended
vector is biased (it is ≥ 0, so its mean is the noise/vibration level, not 0, and it rectifies
the oscillation to twice its frequency), so the statistics are computed on the projection of
the detrended 3-axis signal onto one direction: the given ``direction`` (e.g. the direction of
motion in the tool frame) or, by default, the principal axis (largest variance, from the SVD).
For a T- vs S-curve comparison use the same direction for both runs (pass the ``direction``
returned for the first run to the second). Per-axis values are returned too.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "TABLE2_KEYS",
    "table2_stats",
    "amplitude_spectrum",
    "band_amplitude",
    "gravity_in_tool",
    "detrend_end_acceleration",
    "vibration_metrics",
    "STANDARD_GRAVITY",
]

TABLE2_KEYS = ("abs_mean", "peak_to_peak", "rms", "sqrt_amplitude", "kurtosis", "skewness")
STANDARD_GRAVITY = 9.80665  # m/s²


def _signal_1d(x: np.ndarray) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1:
        raise ValueError(f"expected a 1-D signal, got shape {a.shape}")
    if a.size == 0:
        raise ValueError("empty signal")
    if not np.all(np.isfinite(a)):
        raise ValueError("signal contains NaN or inf")
    return a


def table2_stats(x: np.ndarray) -> dict[str, float]:
    """Table 2 statistics of a 1-D signal (units of ``x``, e.g. m/s²; kurtosis, skewness: 1).

    Returns:
        ``{abs_mean, peak_to_peak, rms, sqrt_amplitude, kurtosis, skewness}`` as floats.
        Kurtosis and skewness are NaN for a constant signal (σ = 0).
    """
    a = _signal_1d(x)
    mu = a.mean()
    d = a - mu
    var = float(np.mean(d * d))
    if var > 0.0:
        sigma = math.sqrt(var)
        kurt = float(np.mean(d**4)) / var**2
        skew = float(np.mean(d**3)) / sigma**3
    else:
        kurt = skew = math.nan
    return {
        "abs_mean": float(np.mean(np.abs(a))),
        "peak_to_peak": float(a.max() - a.min()),
        "rms": float(math.sqrt(np.mean(a * a))),
        "sqrt_amplitude": float(np.mean(np.sqrt(np.abs(a))) ** 2),
        "kurtosis": kurt,
        "skewness": skew,
    }


def _window(name: str, n: int) -> np.ndarray:
    """Periodic (DFT-even) window of length n."""
    ph = 2.0 * np.pi * np.arange(n) / n
    if name == "hann":
        return 0.5 - 0.5 * np.cos(ph)
    if name == "flattop":  # 5-term flat-top (SRS / MATLAB flattopwin coefficients)
        c = (0.21557895, 0.41663158, 0.277263158, 0.083578947, 0.006947368)
        return (c[0] - c[1] * np.cos(ph) + c[2] * np.cos(2 * ph)
                - c[3] * np.cos(3 * ph) + c[4] * np.cos(4 * ph))
    if name in ("rect", "boxcar", "none"):
        return np.ones(n)
    raise ValueError(f"unknown window {name!r} (hann, flattop, rect)")


def amplitude_spectrum(x: np.ndarray, fs_hz: float, *, window: str = "hann",
                       pad: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Single-sided amplitude spectrum (a sine of amplitude A reads A).

    Args:
        x: 1-D signal (any unit U); not detrended here.
        fs_hz: sampling rate (Hz).
        window: ``"hann"`` (default), ``"flattop"`` or ``"rect"``; coherent gain corrected.
        pad: zero-pad to the next power of two ``>= pad * len(x)`` (1: no padding beyond
            the next power of two).

    Returns:
        ``(freqs_hz, amps)``: frequencies (Hz) from 0 to fs/2 and amplitudes (U).
    """
    a = _signal_1d(x)
    if not fs_hz > 0:
        raise ValueError(f"fs_hz must be > 0, got {fs_hz}")
    if pad < 1:
        raise ValueError(f"pad must be >= 1, got {pad}")
    n = a.size
    w = _window(window, n)
    nfft = 1 << max(1, math.ceil(math.log2(pad * n)))
    spec = np.abs(np.fft.rfft(a * w, nfft)) * (2.0 / w.sum())
    spec[0] *= 0.5                       # DC is not doubled
    if nfft % 2 == 0:
        spec[-1] *= 0.5                  # nor is Nyquist
    return np.fft.rfftfreq(nfft, 1.0 / fs_hz), spec


def band_amplitude(x: np.ndarray, fs_hz: float, f_lo: float = 10.0, f_hi: float = 30.0, *,
                   window: str = "hann", pad: int = 8) -> tuple[float, float]:
    """Largest amplitude-spectrum value with ``f_lo <= f <= f_hi``.

    Returns:
        ``(amplitude, freq_hz)`` (amplitude in the unit of ``x``).
    """
    if not 0 <= f_lo < f_hi:
        raise ValueError(f"need 0 <= f_lo < f_hi, got {f_lo}, {f_hi}")
    if f_hi > fs_hz / 2:
        raise ValueError(f"f_hi {f_hi} Hz above Nyquist {fs_hz / 2} Hz")
    f, amp = amplitude_spectrum(x, fs_hz, window=window, pad=pad)
    sel = np.flatnonzero((f >= f_lo) & (f <= f_hi))
    if sel.size == 0:
        raise ValueError(f"no spectrum line in [{f_lo}, {f_hi}] Hz (record too short)")
    i = sel[np.argmax(amp[sel])]
    return float(amp[i]), float(f[i])


def gravity_in_tool(r_world_tool: np.ndarray, g: float = STANDARD_GRAVITY,
                    up_world: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """Static accelerometer reading due to gravity, in the tool (sensor) frame (m/s²).

    An accelerometer measures specific force ``a − g_vec``; at rest it reads ``−g_vec``, i.e.
    ``+g`` along the world's up axis. Expressed in the tool frame: ``R_world_toolᵀ · (g·up)``.
    (If a sensor model uses the opposite sign convention, negate the result.)

    Args:
        r_world_tool: ``(3, 3)`` or ``(n, 3, 3)`` rotation matrices tool → world (columns
            n, o, a of the forward kinematics), e.g. from the encoder angles.
        g: gravity magnitude (m/s²).
        up_world: unit vector of the world's up direction.

    Returns:
        ``(3,)`` or ``(n, 3)`` readings (m/s²).
    """
    r = np.asarray(r_world_tool, dtype=np.float64)
    gv = g * np.asarray(up_world, dtype=np.float64)
    return np.einsum("...ji,j->...i", r, gv)


def detrend_end_acceleration(acc_xyz: np.ndarray, gravity_tool: np.ndarray | None = None) -> np.ndarray:
    """Remove gravity (if given) and then the per-axis mean from a 3-axis end acceleration.

    Args:
        acc_xyz: ``(n, 3)`` accelerometer samples in the tool frame (m/s²).
        gravity_tool: ``(n, 3)`` (or ``(3,)``) static gravity reading at each sample's pose in
            the same frame and sign convention as the sensor (see :func:`gravity_in_tool`);
            ``None``: only the mean is removed (right when the sensor does not tilt).

    Returns:
        ``(n, 3)`` detrended acceleration (m/s²), each column of zero mean.
    """
    a = np.asarray(acc_xyz, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"acc_xyz must be (n, 3), got {a.shape}")
    if gravity_tool is not None:
        g = np.asarray(gravity_tool, dtype=np.float64)
        if g.shape not in ((3,), a.shape):
            raise ValueError(f"gravity_tool must be (3,) or {a.shape}, got {g.shape}")
        a = a - g
    return a - a.mean(axis=0)


def _principal_direction(d: np.ndarray) -> np.ndarray:
    """Unit vector of largest variance; sign fixed so its largest-|.| component is > 0."""
    _, _, vt = np.linalg.svd(d, full_matrices=False)
    v = vt[0]
    if v[np.argmax(np.abs(v))] < 0:
        v = -v
    return v


def vibration_metrics(acc_xyz: np.ndarray, fs_hz: float, *, gravity_tool: np.ndarray | None = None,
                      direction: np.ndarray | None = None, f_lo: float = 10.0, f_hi: float = 30.0,
                      window: str = "hann", pad: int = 8) -> dict[str, Any]:
    """Table 2 statistics + band amplitude of the end acceleration (m/s²).

    The signal is detrended (:func:`detrend_end_acceleration`) and projected onto
    ``direction`` (tool frame, normalised here) or, if None, onto its principal axis.

    Returns:
        dict with the six :data:`TABLE2_KEYS`, ``band_10_30_max`` (m/s², over
        ``[f_lo, f_hi]`` whatever they are) and ``band_10_30_freq_hz`` of the projected
        signal; ``signal`` (``"direction"`` or ``"principal_axis"``), ``direction`` (list of
        3), ``band_hz`` ``[f_lo, f_hi]``, ``fs_hz``, ``n``, and ``per_axis``:
        ``{"x"|"y"|"z": same 8 values for that detrended axis}``.
    """
    d = detrend_end_acceleration(acc_xyz, gravity_tool)
    if direction is None:
        u = _principal_direction(d)
        kind = "principal_axis"
    else:
        u = np.asarray(direction, dtype=np.float64).reshape(3)
        nrm = float(np.linalg.norm(u))
        if not nrm > 0:
            raise ValueError("direction must be a non-zero 3-vector")
        u = u / nrm
        kind = "direction"

    def metrics(x: np.ndarray) -> dict[str, float]:
        m: dict[str, float] = table2_stats(x)
        amp, f = band_amplitude(x, fs_hz, f_lo, f_hi, window=window, pad=pad)
        m["band_10_30_max"] = amp
        m["band_10_30_freq_hz"] = f
        return m

    out: dict[str, Any] = metrics(d @ u)
    out.update(
        signal=kind,
        direction=[float(c) for c in u],
        band_hz=[float(f_lo), float(f_hi)],
        fs_hz=float(fs_hz),
        n=int(d.shape[0]),
        window=window,
        per_axis={ax: metrics(d[:, i]) for i, ax in enumerate("xyz")},
    )
    return out
