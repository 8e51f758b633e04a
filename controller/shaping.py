"""Input shapers for one lightly damped mode: ZV, ZVD, ZVDD and EI.

Pure math: no I/O, no clock, no threads; numpy only.  Units: frequencies in Hz (``freq_hz``
is the *undamped natural* frequency ``f`` of the mode, ``ω = 2π·f``), times in s, damping
ratio ``ζ`` dimensionless, setpoints in whatever unit the caller streams (m, rad, ...).

An input shaper is a train of positive impulses ``Σ A_i·δ(t − t_i)`` (``t_0 = 0``,
``Σ A_i = 1``) convolved with the command.  For a second-order mode
``y'' + 2ζω·y' + ω²·y = ω²·u`` with damped frequency ``ω_d = ω·sqrt(1 − ζ²)``, damped period
``Td = 2π/ω_d = 1/(f·sqrt(1 − ζ²))`` and ``K = exp(−ζπ/sqrt(1 − ζ²))``:

    ZV    A = (1, K)/(1 + K)                   t = (0, Td/2)
    ZVD   A = (1, 2K, K²)/(1 + K)²             t = (0, Td/2, Td)
    ZVDD  A = (1, 3K, 3K², K³)/(1 + K)³        t = (0, Td/2, Td, 3Td/2)
    EI    3 impulses, see below                t ≈ (0, Td/2, Td)

Residual vibration (``residual_vibration``): the amplitude of the ringing left after the last
impulse, relative to the ringing of a single unit impulse (unshaped command)::

    V(ω, ζ) = e^{−ζω t_n} · sqrt(C² + S²),
    C = Σ A_i e^{ζω t_i} cos(ω_d t_i),    S = Σ A_i e^{ζω t_i} sin(ω_d t_i).

``V`` is a *fraction* (1.0 = as much vibration as the unshaped command, 0.05 = 5 %); it is
the same for any command that starts and ends at rest (a step, a T- or S-curve), because
the shaped response is the sum of delayed, scaled copies of the unshaped one.  Note the
standard normalisation ``e^{−ζω t_n}``: it compares the shaped ringing with the unshaped
ringing *started at the last impulse*; at equal absolute time the amplitude ratio is
``V·e^{ζω t_n}``.

EI (extra-insensitive, Singhose): instead of zero vibration at the modelled frequency, the
vibration there is the tolerance ``Vtol`` at a hump of zero slope, with exact zeros of ``V``
at one lower and one higher frequency; that widens the band where ``V ≤ Vtol``.  Undamped
it has the closed form ``A = ((1+Vtol)/4, (1−Vtol)/2, (1+Vtol)/4)``, ``t = (0, Td/2, Td)``
(zeros where ``cos(π·ω'/ω) = −(1−Vtol)/(1+Vtol)``).  For ``ζ > 0`` this module does *not* use
the published curve fits; it solves the same design equations numerically at construction:
unknowns ``A_1..A_3``, ``t_2, t_3`` and the two zero frequencies ``ω_a < ω < ω_b``; equations
``ΣA = 1``, ``V(ω) = Vtol``, ``∂V/∂ω(ω) = 0``, ``C = S = 0`` at ``ω_a`` and at ``ω_b``
(7 equations, 7 unknowns).  Method: Newton's method with a central-difference Jacobian and a
step limit, by continuation in ζ from the undamped closed form (steps of ≤ 0.01 in ζ), each
step iterated to machine precision (residual < 1e-12).  It converges for the practical range
(e.g. ζ ≤ 0.3 with Vtol ≤ 0.2, ζ ≤ 0.5 with Vtol ≤ 0.1); outside it the EI shaper has no such
solution (the two zeros merge) and ``make_shaper`` raises ``ShaperError``.

Amplitudes are rounded to multiples of 2^-53 with their integer sum fixed to 2^53, so that
they are positive and ``sum(amplitudes) == 1.0`` exactly, in any order (changes ≤ 2^-54).

Sampled streams (``shape_samples``, ``ShaperStream``): ``y(t) = Σ A_i·x(t − t_i)`` evaluated
at the ticks ``t_k = k·dt``.  An impulse time that is not a multiple of ``dt`` (``t_i =
(n_i + α_i)·dt``) is realised by **linear interpolation** between the two neighbouring
samples: weights ``A_i(1 − α_i)`` on delay ``n_i`` and ``A_i·α_i`` on delay ``n_i + 1``.
Why this and not the alternative:

* It is exact, sample by sample, for streams that are linear between ticks, and keeps the
  shaper a continuous-time design: the discrete filter's effect on a mode at ``ω`` differs
  from the closed-form ``V`` by at most ``α(1−α)(ω·dt)²/2 ≤ (ω·dt)²/8`` per unit amplitude
  (at 18 Hz and 1 kHz: bound 1.6e-3 of the unshaped vibration; at the tuned mode the
  simulation gives 5.5e-4 for ZV, 1.6e-4 for ZVD, 4e-6 for ZVDD, the impulses' errors
  partly cancelling; it grows as (f·dt)²), far below what a ±10 % mode error costs (ZV: 16 %).  So
  ``residual_vibration`` and ``sensitivity_curve`` describe what the sampled shaper does.
* All weights stay positive and sum to one: the output is a convex combination of input
  samples, so it never leaves ``[min(x), max(x)]`` and a monotone stream stays monotone.
* Rounding the impulse times to ticks costs up to ``ω·dt/2`` of phase, i.e. a residual of
  up to ``A_i·ω·dt/2`` (≈ 2.8 % for ZV at 18 Hz / 1 kHz).  Rounding *and re-tuning* the
  amplitudes on the tick grid (solving ``Σ h_m·z_p^{−m} = 0`` at the sampled pole) can zero
  the nominal mode exactly, but needs an extra impulse (two impulses at whole ticks cannot
  cancel a mode unless ``Td/2`` is a whole number of ticks), makes the amplitudes depend on
  ``dt``, changes the sensitivity curve away from the closed form, and does not guarantee
  positive amplitudes for the derivative (ZVD/ZVDD/EI) constraints.  Its only gain, the
  last ~1e-3, is below the mode's uncertainty, so it is not done here.

A fractional delay within 1e-9 tick of a whole tick is snapped onto it (so ``Td/2 = 50 ms``
at ``dt = 1 ms`` is 50 ticks despite binary rounding); hence the stream's extra length is
``ceil(duration/dt)`` up to that tolerance.  Floating point: the output is evaluated in the
direct form ``y = Σ_l w_l·u_l`` over the taps ``u_l`` (ascending delay, fixed order), then
clipped to ``[min_l u_l, max_l u_l]`` (a no-op in exact arithmetic).  Every rounded operation
used (product with a positive weight, sum, min, max, clip) is monotone in its inputs, so a
monotone stream gives a monotone output *exactly*, not just up to rounding; when all taps
see the same value the clip makes the output that value exactly (a stream at rest at
``x[0]`` starts exactly at ``x[0]`` and ends exactly at ``x[-1]``), and no rounding can push
the output outside the input's range.  (The tempting "exact at rest" telescoping form
``u_0 + Σ H_l(u_l − u_{l−1})`` is not monotone under rounding: 1-ulp steps break it.)
``ShaperStream`` performs the same floating-point operations in the same order, hence is
bit-identical to ``shape_samples``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from controller.errors import UserError

__all__ = [
    "KINDS",
    "Shaper",
    "ShaperError",
    "ShaperStream",
    "fir_taps",
    "make_shaper",
    "residual_vibration",
    "sensitivity_curve",
    "shape_samples",
]

KINDS: tuple[str, ...] = ("ZV", "ZVD", "ZVDD", "EI")

_GRID = 2**53  # amplitudes/weights are multiples of 1/_GRID
_SNAP_TICKS = 1e-9  # fractional delays this close to a whole tick are snapped onto it
_TWO_PI = 2.0 * math.pi


class ShaperError(UserError):
    """Invalid shaper parameter or input; the message names the parameter."""


# --------------------------------------------------------------------------------------
# validation helpers


def _real(name: str, value: object) -> float:
    if isinstance(value, bool):
        raise ShaperError(f"{name} must be a real number, got {value!r}")
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ShaperError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(v):
        raise ShaperError(f"{name} must be finite, got {value!r}")
    return v


def _check_freq(name: str, value: object) -> float:
    f = _real(name, value)
    if f <= 0.0:
        raise ShaperError(f"{name} must be > 0 Hz, got {f!r}")
    return f


def _check_zeta(name: str, value: object) -> float:
    z = _real(name, value)
    if not 0.0 <= z < 1.0:
        raise ShaperError(f"{name} (damping ratio) must be in [0, 1), got {z!r}")
    return z


def _check_dt(value: object) -> float:
    dt = _real("dt", value)
    if dt <= 0.0:
        raise ShaperError(f"dt must be > 0 s, got {dt!r}")
    return dt


def _exact_unit_sum(values: ArrayLike, name: str) -> tuple[float, ...]:
    """Positive values scaled to sum to 1, rounded to multiples of 2^-53 so that the float
    sum is exactly 1.0 in any order (each value moves by at most 2^-54; a value below 2^-53
    becomes 2^-53 so that it stays positive)."""
    v = np.asarray(values, dtype=float)
    total = math.fsum(v.tolist())
    if v.size == 0 or not np.all(np.isfinite(v)) or np.any(v <= 0.0) or total <= 0.0:
        raise ShaperError(f"{name} must be positive and finite, got {v.tolist()!r}")
    q = [max(1, round(x / total * _GRID)) for x in v.tolist()]
    q[int(np.argmax(q))] += _GRID - sum(q)
    if min(q) < 1:  # cannot happen for sensible inputs
        raise ShaperError(f"{name} cannot be normalised: {v.tolist()!r}")
    return tuple(n / _GRID for n in q)


# --------------------------------------------------------------------------------------
# the shaper


@dataclass(frozen=True)
class Shaper:
    """An impulse train: ``times_s`` (s, ``times_s[0] == 0``, strictly increasing) and
    positive ``amplitudes`` (sum 1).  ``freq_hz`` (Hz, undamped natural frequency) and
    ``zeta`` record the mode it was tuned to; ``kind`` its design ("ZV", "ZVD", "ZVDD",
    "EI", or any label for a hand-made train); ``vtol`` the EI vibration tolerance
    (fraction), ``None`` for other kinds.  Build it with ``make_shaper``."""

    kind: str
    freq_hz: float
    zeta: float
    times_s: tuple[float, ...]
    amplitudes: tuple[float, ...]
    vtol: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.kind, str) or not self.kind:
            raise ShaperError(f"kind must be a non-empty string, got {self.kind!r}")
        object.__setattr__(self, "freq_hz", _check_freq("freq_hz", self.freq_hz))
        object.__setattr__(self, "zeta", _check_zeta("zeta", self.zeta))
        if self.vtol is not None:
            object.__setattr__(self, "vtol", _real("vtol", self.vtol))
        times = tuple(float(t) for t in self.times_s)
        amps = tuple(float(a) for a in self.amplitudes)
        if not times or len(times) != len(amps):
            raise ShaperError(
                f"times_s and amplitudes must be non-empty and of equal length, got "
                f"{len(times)} and {len(amps)}")
        if times[0] != 0.0 or any(not math.isfinite(t) for t in times) or any(
                b <= a for a, b in zip(times, times[1:])):
            raise ShaperError(
                f"times_s must start at 0 and be finite and strictly increasing, got {times!r}")
        if any(not (a > 0.0 and math.isfinite(a)) for a in amps):
            raise ShaperError(f"amplitudes must be positive and finite, got {amps!r}")
        if abs(math.fsum(amps) - 1.0) > 1e-9:
            raise ShaperError(f"amplitudes must sum to 1, got sum {math.fsum(amps)!r}")
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "amplitudes", amps)

    @property
    def duration_s(self) -> float:
        """Time of the last impulse (s): how much the shaper lengthens a move."""
        return self.times_s[-1]


#: tuning range of a shaper (Hz): a robot's structural modes lie well inside it; 1e-9 Hz would
#: make a shaper (and its delay line) last for years
SHAPER_HZ_MIN = 0.1
SHAPER_HZ_MAX = 1000.0
#: the longest shaper (s, time of its last impulse), e.g. a ZVDD at 0.1 Hz is 15 s
SHAPER_MAX_S = 60.0


def make_shaper(kind: str, freq_hz: float, zeta: float = 0.0, *,
                ei_vtol: float = 0.05) -> Shaper:
    """Shaper of ``kind`` ("ZV", "ZVD", "ZVDD", "EI"; case-insensitive) tuned to a mode of
    undamped natural frequency ``freq_hz`` (Hz, > 0) and damping ratio ``zeta`` (in [0, 1)).
    ``ei_vtol`` (fraction in (0, 1), default 5 %) is the EI vibration tolerance; it is
    validated for every kind but only used by EI.  Raises ``ShaperError`` naming the bad
    parameter."""
    if not isinstance(kind, str):
        raise ShaperError(f"kind must be one of {KINDS}, got {kind!r}")
    k = kind.strip().upper()
    if k not in KINDS:
        raise ShaperError(f"kind must be one of {KINDS} (case-insensitive), got {kind!r}")
    f = _check_freq("freq_hz", freq_hz)
    if not SHAPER_HZ_MIN <= f <= SHAPER_HZ_MAX:
        raise ShaperError(f"freq_hz must be in [{SHAPER_HZ_MIN:g}, {SHAPER_HZ_MAX:g}] Hz (a structural mode), "
                          f"got {f!r}")
    z = _check_zeta("zeta", zeta)
    vtol = _real("ei_vtol", ei_vtol)
    if not 0.0 < vtol < 1.0:
        raise ShaperError(f"ei_vtol must be in (0, 1) (a fraction), got {vtol!r}")

    root = math.sqrt(1.0 - z * z)
    td = 1.0 / (f * root)
    kk = math.exp(-z * math.pi / root)
    if k == "ZV":
        raw, tau = (1.0, kk), (0.0, 0.5)
    elif k == "ZVD":
        raw, tau = (1.0, 2.0 * kk, kk * kk), (0.0, 0.5, 1.0)
    elif k == "ZVDD":
        raw, tau = (1.0, 3.0 * kk, 3.0 * kk * kk, kk ** 3), (0.0, 0.5, 1.0, 1.5)
    else:
        raw, tau = _ei_design(z, vtol)
    times = tuple(t * td for t in tau)
    if not times[-1] <= SHAPER_MAX_S:
        raise ShaperError(f"the {k} shaper at {f:g} Hz, zeta {z:g} would last {times[-1]:.4g} s, more than "
                          f"the {SHAPER_MAX_S:g} s limit (a damping ratio this close to 1 needs no shaper)")
    return Shaper(kind=k, freq_hz=f, zeta=z, times_s=times,
                  amplitudes=_exact_unit_sum(raw, "amplitudes"),
                  vtol=vtol if k == "EI" else None)


def _ei_equations(u: np.ndarray, c: float, vtol: float) -> np.ndarray:
    """EI design equations in normalised units: times in damped periods (``τ = t/Td``),
    frequencies as ratios to the design frequency; ``c = ζ/sqrt(1 − ζ²)``.  With
    ``σ = 2π(c + j)``, the vector sum at frequency ratio ``r`` is ``Z(r) = Σ A_i e^{rστ_i}``
    and ``V(r) = e^{−2πc·r·τ_3}|Z(r)|`` (same damping ratio at every frequency)."""
    a = u[0:3]
    tau = np.array([0.0, u[3], u[4]])
    sig = _TWO_PI * complex(c, 1.0)
    e1 = a * np.exp(sig * tau)
    z1 = complex(e1.sum())
    dz1 = complex((e1 * sig * tau).sum())  # dZ/dr at r = 1
    decay = math.exp(-_TWO_PI * c * u[4])
    v1 = abs(z1) * decay
    # dV/dr = decay·(Re(conj(Z)·Z')/|Z| − 2πc·τ3·|Z|)
    dv1 = decay * ((z1.conjugate() * dz1).real / abs(z1) - _TWO_PI * c * u[4] * abs(z1))
    za = complex((a * np.exp(u[5] * sig * tau)).sum())
    zb = complex((a * np.exp(u[6] * sig * tau)).sum())
    return np.array([a.sum() - 1.0, v1 - vtol, dv1, za.real, za.imag, zb.real, zb.imag])


def _ei_design(zeta: float, vtol: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """EI amplitudes and normalised times (``t/Td``) for damping ``zeta`` and tolerance
    ``vtol`` (see the module docstring for the equations and the method)."""
    if zeta == 0.0:
        return ((1.0 + vtol) / 4.0, (1.0 - vtol) / 2.0, (1.0 + vtol) / 4.0), (0.0, 0.5, 1.0)
    r0 = math.acos(-(1.0 - vtol) / (1.0 + vtol)) / math.pi  # undamped zero, ratio < 1
    u = np.array([(1 + vtol) / 4, (1 - vtol) / 2, (1 + vtol) / 4, 0.5, 1.0, r0, 2.0 - r0])
    steps = max(1, math.ceil(zeta / 0.01))
    h = 1e-7
    eye = np.eye(7) * h
    fail = ShaperError(
        f"zeta={zeta!r}, ei_vtol={vtol!r}: no EI shaper solution (the design converges for "
        f"e.g. zeta <= 0.3 with ei_vtol <= 0.2; use ZVD/ZVDD for heavier damping)")
    for s in range(1, steps + 1):
        zs = zeta * s / steps
        c = zs / math.sqrt(1.0 - zs * zs)
        for _ in range(60):
            res = _ei_equations(u, c, vtol)
            jac = np.empty((7, 7))
            for j in range(7):
                jac[:, j] = (_ei_equations(u + eye[j], c, vtol)
                             - _ei_equations(u - eye[j], c, vtol)) / (2.0 * h)
            try:
                du = np.linalg.solve(jac, -res)
            except np.linalg.LinAlgError:
                raise fail from None
            big = float(np.max(np.abs(du)))
            if not math.isfinite(big):
                raise fail
            if big > 0.05:  # step limit: stay in the basin of the continued solution
                du *= 0.05 / big
            u = u + du
            if big < 1e-14:
                break
        if float(np.max(np.abs(_ei_equations(u, c, vtol)))) > 1e-12:
            raise fail
    a1, a2, a3, t2, t3, ra, rb = u.tolist()
    if not (min(a1, a2, a3) > 0.0 and 0.0 < t2 < t3 and 0.0 < ra < 1.0 < rb):
        raise fail
    return (a1, a2, a3), (0.0, t2, t3)


# --------------------------------------------------------------------------------------
# residual vibration


def sensitivity_curve(shaper: Shaper, freqs_hz: ArrayLike, zeta: float) -> np.ndarray:
    """Residual vibration ``V`` (fraction, see ``residual_vibration``) of ``shaper`` on modes
    of undamped natural frequencies ``freqs_hz`` (Hz, each > 0; any shape) and damping ratio
    ``zeta``; returns an array of the shape of ``freqs_hz``."""
    z = _check_zeta("zeta", zeta)
    f = np.asarray(freqs_hz, dtype=float)
    if not np.all(np.isfinite(f)) or np.any(f <= 0.0):
        raise ShaperError("freqs_hz must be finite and > 0 Hz")
    t = np.asarray(shaper.times_s)
    a = np.asarray(shaper.amplitudes)
    w = _TWO_PI * f.reshape(-1, 1)
    wd = w * math.sqrt(1.0 - z * z)
    # e^{−ζω t_n}·e^{ζω t_i} folded into one (non-overflowing) factor
    g = a * np.exp(z * w * (t - t[-1]))
    c = (g * np.cos(wd * t)).sum(axis=1)
    s = (g * np.sin(wd * t)).sum(axis=1)
    return np.hypot(c, s).reshape(f.shape)


def residual_vibration(shaper: Shaper, freq_hz: float, zeta: float) -> float:
    """Closed-form residual vibration of ``shaper`` on a mode of undamped natural frequency
    ``freq_hz`` (Hz) and damping ratio ``zeta``: ``V = e^{−ζω t_n}·sqrt(C² + S²)`` (module
    docstring), as a fraction of the unshaped vibration (×100 for percent)."""
    f = _check_freq("freq_hz", freq_hz)
    return float(sensitivity_curve(shaper, np.array([f]), zeta)[0])


# --------------------------------------------------------------------------------------
# sampled streams


def fir_taps(shaper: Shaper, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The sampled shaper as an FIR filter at tick ``dt`` (s): ``(delays, weights)`` with
    ``delays`` strictly increasing whole ticks (``delays[0] == 0``, ``delays[-1]`` =
    ``ceil(duration/dt)`` up to a 1e-9-tick snap) and positive ``weights`` summing to
    exactly 1.0 (impulse ``i`` at ``(n + α)·dt`` → ``A_i(1 − α)`` at ``n``, ``A_i·α`` at
    ``n + 1``)."""
    if not isinstance(shaper, Shaper):
        raise ShaperError(f"shaper must be a Shaper, got {type(shaper).__name__}")
    step = _check_dt(dt)
    acc: dict[int, float] = {}
    for t, a in zip(shaper.times_s, shaper.amplitudes):
        s = t / step
        n = math.floor(s)
        frac = s - n
        if frac <= _SNAP_TICKS:
            frac = 0.0
        elif frac >= 1.0 - _SNAP_TICKS:
            n, frac = n + 1, 0.0
        acc[n] = acc.get(n, 0.0) + a * (1.0 - frac)
        if frac > 0.0:
            acc[n + 1] = acc.get(n + 1, 0.0) + a * frac
    delays = sorted(acc)
    weights = _exact_unit_sum([acc[d] for d in delays], "weights")
    return np.array(delays, dtype=np.intp), np.array(weights)


def shape_samples(x: ArrayLike, dt: float, shaper: Shaper) -> np.ndarray:
    """Shape a setpoint stream sampled every ``dt`` s: ``y(t) = Σ A_i·x(t − t_i)``.

    ``x``: shape ``(N,)`` or ``(N, n)`` (time along axis 0), at rest at ``x[0]`` before the
    start and at ``x[-1]`` after the end (it is held there).  Returns ``N + M`` samples,
    ``M = ceil(duration_s/dt)`` (1e-9-tick snap), on the same tick grid; ``y[0] == x[0]`` and
    ``y[-1] == x[-1]`` exactly, every ``y`` lies in ``[min(x), max(x)]``, a monotone ``x``
    gives a monotone ``y``.  Fractional impulse times: linear interpolation (module
    docstring)."""
    delays, weights = fir_taps(shaper, dt)
    arr = np.asarray(x, dtype=float)
    if arr.ndim not in (1, 2) or arr.shape[0] < 1 or (arr.ndim == 2 and arr.shape[1] < 1):
        raise ShaperError(f"x must have shape (N,) or (N, n) with N, n >= 1, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ShaperError("x must be finite")
    n_in = arr.shape[0]
    x2 = arr.reshape(n_in, -1)
    k = np.arange(n_in + int(delays[-1]))
    acc = np.zeros((len(k), x2.shape[1]))
    lo = np.full_like(acc, np.inf)
    hi = np.full_like(acc, -np.inf)
    for d, w in zip(delays.tolist(), weights.tolist()):
        cur = x2[np.clip(k - d, 0, n_in - 1)]
        np.minimum(lo, cur, out=lo)
        np.maximum(hi, cur, out=hi)
        np.multiply(cur, w, out=cur)
        np.add(acc, cur, out=acc)
    np.clip(acc, lo, hi, out=acc)
    return acc.reshape((len(k),) + arr.shape[1:])


class ShaperStream:
    """Per-tick version of ``shape_samples`` (pure; a preallocated ring buffer of the last
    ``delay_ticks + 1`` inputs; no allocation per tick except the returned array).

    ``ShaperStream(shaper, dt, x0)``: tick ``dt`` (s), at rest at ``x0`` (a float, or an
    array of shape ``(n,)``).  Each ``push(x)`` takes the current tick's input and returns
    the current tick's shaped value (a float for a scalar stream, a new ``(n,)`` array
    otherwise).  Pushing ``x[0..N−1]`` and then ``x[-1]`` for ``delay_ticks`` more ticks
    reproduces ``shape_samples(x, dt, shaper)`` bit for bit (for ``x0 == x[0]``)."""

    __slots__ = ("shaper", "dt", "_scalar", "_shape", "_ring", "_head", "_index", "_weights",
                 "_taps", "_prod", "_acc", "_lo", "_hi", "_last", "_same", "_depth")

    def __init__(self, shaper: Shaper, dt: float, x0: float | ArrayLike) -> None:
        delays, weights = fir_taps(shaper, dt)
        self.shaper = shaper
        self.dt = float(dt)
        start = np.asarray(x0, dtype=float)
        if start.ndim > 1 or start.size < 1:
            raise ShaperError(f"x0 must be a float or an array of shape (n,), got {start.shape}")
        if not np.all(np.isfinite(start)):
            raise ShaperError("x0 must be finite")
        self._scalar = start.ndim == 0
        self._shape = start.shape
        n = 1 if self._scalar else start.shape[0]
        depth = int(delays[-1]) + 1
        self._depth = depth
        self._ring = np.empty((depth, n))
        self._ring[:] = start.reshape(1, n)
        self._head = 0
        # _index[h, l]: ring row of the input delayed by delays[l] when the newest is row h
        self._index = (np.arange(depth).reshape(-1, 1) - delays.reshape(1, -1)) % depth
        self._weights = weights.reshape(-1, 1)
        self._taps = np.empty((len(delays), n))
        self._prod = np.empty((len(delays), n))
        self._acc = np.empty(n)
        self._lo = np.empty(n)
        self._hi = np.empty(n)
        self._last = start.reshape(n).copy()
        self._same = depth - 1  # ticks the input has been unchanged: at rest

    @property
    def delay_ticks(self) -> int:
        """Ticks by which the shaped stream lags (``ceil(duration/dt)``)."""
        return self._depth - 1

    @property
    def settled(self) -> bool:
        """True when the last ``delay_ticks + 1`` inputs are equal: the output equals the
        input exactly and stays so while the input is held."""
        return self._same >= self._depth - 1

    def push(self, x: float | ArrayLike) -> float | np.ndarray:
        """Input of the current tick → shaped value of the current tick."""
        val = np.asarray(x, dtype=float)
        if val.shape != self._shape:
            raise ShaperError(f"x must have shape {self._shape}, got {val.shape}")
        flat = val.reshape(-1)
        if not np.all(np.isfinite(flat)):
            raise ShaperError("x must be finite")
        if np.array_equal(flat, self._last):
            if self._same < self._depth:
                self._same += 1
        else:
            self._same = 0
            self._last[:] = flat
        head = self._head + 1
        if head == self._depth:
            head = 0
        self._head = head
        ring = self._ring
        ring[head] = flat
        taps = self._taps
        np.take(ring, self._index[head], axis=0, out=taps)
        prod, acc, lo, hi = self._prod, self._acc, self._lo, self._hi
        # the same elementwise operations, in the same order, as shape_samples
        np.multiply(taps, self._weights, out=prod)
        acc[:] = 0.0
        for row in prod:
            np.add(acc, row, out=acc)
        np.min(taps, axis=0, out=lo)
        np.max(taps, axis=0, out=hi)
        np.clip(acc, lo, hi, out=acc)
        if self._scalar:
            return float(acc[0])
        return acc.copy()
