"""Frequency response functions from a recording: H1, H2 and coherence by Welch averaging.

For an input ``x`` and outputs ``y`` sampled at ``fs`` (Hz), split into segments of
``nperseg`` samples (overlap ``overlap``, a Hann window, the mean of each segment removed):

* ``H1 = Sxy / Sxx`` — unbiased by noise on the output (the usual choice: the input here is
  the commanded excitation, known exactly);
* ``H2 = Syy / Syx`` — unbiased by noise on the input;
* coherence ``γ² = |Sxy|² / (Sxx·Syy) = H1/H2`` in [0, 1]: the share of the output's power
  that is linear in the input; where it is low the FRF is not to be trusted.

Spectra are the averaged cross/auto spectra of :func:`scipy.signal.csd` (``Sxy = E[X*·Y]``).
The resolution is ``fs/nperseg``; a lightly damped mode of half-power bandwidth ``2·ζ·f``
needs segments long enough to hold its ring (``nperseg/fs ≫ 1/(ζ·2π·f)``), or its damping
reads high (leakage). Units: the output's over the input's (e.g. (m/s²)/rad).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import signal as sps

from controller.errors import UserError


class FrfError(UserError):
    """Signals an FRF cannot be computed from (too short, not finite, no input power)."""


@dataclass(frozen=True, eq=False)
class Frf:
    """FRFs of one input to ``n`` outputs: ``h1``, ``h2`` and ``coherence`` are ``(n, len(f_hz))``."""

    f_hz: np.ndarray
    h1: np.ndarray
    h2: np.ndarray
    coherence: np.ndarray
    n_averages: int
    nperseg: int
    fs_hz: float
    input_name: str = "input"
    output_names: tuple[str, ...] = ()
    meta: dict = field(default_factory=dict)

    def band(self, f_lo: float, f_hi: float) -> np.ndarray:
        """Boolean mask of the bins in ``[f_lo, f_hi]`` Hz."""
        return (self.f_hz >= f_lo) & (self.f_hz <= f_hi)

    def to_dict(self, f_lo: float = 0.0, f_hi: float = np.inf) -> dict:
        """Plain data (JSON): frequency, |H1|, phase (deg), coherence per output within the band."""
        m = self.band(f_lo, f_hi)
        return {"input": self.input_name, "outputs": list(self.output_names), "nperseg": self.nperseg,
                "n_averages": self.n_averages, "fs_hz": self.fs_hz, "f_hz": self.f_hz[m].tolist(),
                "h1_abs": np.abs(self.h1[:, m]).tolist(),
                "h1_phase_deg": np.degrees(np.angle(self.h1[:, m])).tolist(),
                "coherence": self.coherence[:, m].tolist()}


def segments_for(n: int, longest: int = 8192, averages: int = 4) -> int:
    """A segment length for ``n`` samples: a power of two giving at least ``averages`` averages
    at 50 % overlap where that allows at least 256 samples, at most ``longest``."""
    seg = 1 << int(np.floor(np.log2(max(2 * n / (averages + 1), 2))))
    return int(min(longest, max(min(256, n), seg)))


def frf(x: np.ndarray, y: np.ndarray, fs_hz: float, nperseg: int | None = None, overlap: float = 0.5, *,
        window: str = "hann",
        input_name: str = "input", output_names: tuple[str, ...] = ()) -> Frf:
    """H1/H2/coherence of input ``x`` (n,) to outputs ``y`` ((n,) or (m, n)) sampled at ``fs_hz``."""
    x = np.asarray(x, dtype=float)
    y = np.atleast_2d(np.asarray(y, dtype=float))
    if x.ndim != 1 or y.shape[1] != x.size:
        raise FrfError(f"input and outputs must have the same length, got {x.shape} and {y.shape}")
    if x.size < 16:
        raise FrfError(f"{x.size} samples are too few for an FRF")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise FrfError("the signals are not finite")
    if not 0.0 <= overlap < 1.0:
        raise FrfError(f"overlap must be in [0, 1), got {overlap!r}")
    seg = segments_for(x.size) if nperseg is None else int(nperseg)
    if not 16 <= seg <= x.size:
        raise FrfError(f"nperseg must be in [16, {x.size}] samples, got {seg}")
    kw = {"fs": fs_hz, "window": window, "nperseg": seg, "noverlap": int(overlap * seg), "detrend": "constant"}
    f, sxx = sps.welch(x, **kw)
    if not np.any(sxx > 0):
        raise FrfError(f"the input '{input_name}' has no power (all constant)")
    _, syy = sps.welch(y, axis=-1, **kw)
    _, sxy = sps.csd(x[None, :], y, axis=-1, **kw)
    with np.errstate(divide="ignore", invalid="ignore"):
        h1 = sxy / sxx[None, :]
        h2 = syy / np.conj(sxy)
        coh = np.clip(np.abs(sxy) ** 2 / (sxx[None, :] * syy), 0.0, 1.0)
    coh = np.nan_to_num(coh)
    step = seg - int(overlap * seg)
    n_avg = 1 + (x.size - seg) // step
    names = tuple(output_names) or tuple(f"output{i}" for i in range(y.shape[0]))
    return Frf(f, h1, h2, coh, n_avg, seg, float(fs_hz), input_name, names)


def principal_axis(acc: np.ndarray) -> np.ndarray:
    """Unit vector of the largest variance of ``acc`` ((3, n), mean removed), sign fixed so
    that its largest component is positive."""
    a = acc - acc.mean(axis=1, keepdims=True)
    w, v = np.linalg.eigh(a @ a.T)
    d = v[:, int(np.argmax(w))]
    return d if d[np.argmax(np.abs(d))] > 0 else -d
