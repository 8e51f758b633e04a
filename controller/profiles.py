"""Time-optimal 1-D velocity profiles: T-curve (trapezoidal) and S-curve (7-segment).

Pure math: no I/O, no clock. SI units throughout (m or rad, s, m/s, m/s², m/s³).

Both profiles move a scalar coordinate by ``distance`` (negative = motion in the negative
sense, the exact mirror image of the positive move), starting at speed ``v0`` and ending at
speed ``v1`` (speeds along the motion, ``0 <= v0, v1 <= v_max``), and are *monotone*: the
velocity never reverses (``v >= 0`` along the motion).  Among the monotone profiles they are
the **exact minimum-time** ones under the limits:

* ``TCurve``: ``|v| <= v_max``, ``|a| <= a_max`` (acceleration jumps at phase boundaries).
* ``SCurve``: ``|v| <= v_max``, ``|a| <= a_max``, ``|j| <= j_max``; acceleration continuous
  and zero at both ends.

Structure of the S-curve (paper, section "Velocity profiles").  Every minimum-time
monotone profile with zero end accelerations is: one *velocity change* ``v0 -> vp`` (part 1),
a cruise at ``vp`` (only if ``vp == v_max``), one velocity change ``vp -> v1`` (part 2).
A minimum-time velocity change by ``dv`` (a = 0 at both ends) is jerk ``±J`` for ``tj``,
constant acceleration ``±a_max`` for ``ta``, jerk ``∓J`` for ``tj``, with

    dv >= a_max²/J:  tj = a_max/J,  ta = dv/a_max - a_max/J       (a_max reached)
    dv <  a_max²/J:  tj = sqrt(dv/J), ta = 0                      (jerk-only)

and, its acceleration being symmetric in time, covers ``(v_start + v_end)/2 · (2 tj + ta)``.
Usually ``vp >= max(v0, v1)`` (part 1 accelerates, part 2 decelerates: a *peak*).  When the
distance is shorter than the direct change ``v0 -> v1`` needs, the only monotone way is a
*dip*: part 1 decelerates to ``vp < min(v0, v1)`` and part 2 accelerates to ``v1``; with
``vp = 0`` this gives the shortest distance at all (see ``SCurve.min_distance``).

The phase table always has 7 entries (fixed names/indices; absent phases have zero
duration and zero jerk):

    0 "jerk1"   1 "accel"   2 "jerk2"   3 "cruise"   4 "jerk3"   5 "decel"   6 "jerk4"

S-curve cases (``SCurve.case``) — exactly these 17.  The name is three characters: part 1,
cruise, part 2; a part is ``0`` absent, ``J`` jerk-only (no constant-acceleration phase:
a_max not reached), ``A`` with a constant-acceleration phase (a_max reached); the middle is
``V`` when there is a cruise at v_max (positive duration), ``-`` when there is none.

    ====  ======  ===========================================================
    #     case    shape
    ====  ======  ===========================================================
    1     0V0     no velocity change: v0 == v1 and either zero length
                  (distance 0, duration 0) or a pure cruise at v0 = v1 = v_max
    2     JV0     accel (jerk-only), cruise; ends at v1 = v_max
    3     AV0     accel (a_max reached), cruise; ends at v1 = v_max
    4     0VJ     starts at v0 = v_max, cruise, decel (jerk-only)
    5     0VA     starts at v0 = v_max, cruise, decel (a_max reached)
    6     JVJ     accel J, cruise, decel J   (short 7-segment, t2 = t6 = 0)
    7     JVA     accel J, cruise, decel A
    8     AVJ     accel A, cruise, decel J
    9     AVA     full 7-segment profile (the paper's case)
    10    J-0     a single acceleration v0 -> v1 (jerk-only); distance exactly the
                  one it covers (the shortest feasible when v0 = 0)
    11    A-0     a single acceleration (a_max reached)
    12    0-J     a single deceleration v0 -> v1 (jerk-only): "deceleration only"
    13    0-A     a single deceleration (a_max reached): "deceleration only"
    14    J-J     two parts without cruise, both jerk-only: a peak (accel then decel,
                  v_max not reached) or a dip (decel then accel)
    15    J-A     as 14, part 2 reaches a_max (peak or dip)
    16    A-J     as 14, part 1 reaches a_max (peak or dip)
    17    A-A     as 14, both reach a_max (always a peak: in a dip the part on the
                  min(v0, v1) side never reaches a_max)
    ====  ======  ===========================================================

Peak or dip in cases 14-17 is given by the sign of the jerk of phase 0 (negative along
the motion: dip).  Cases 10-13 are boundary cases (distance exactly the direct change);
a distance below such a bound by less than 1e-12 (relative) is snapped onto it rather
than turned into a dip or an error, so caller rounding cannot flip the profile shape.

T-curve cases (``TCurve.case``, ``T_CASES``): the present phases among
``acc``/``cruise``/``dec`` joined by ``-`` (``"acc-cruise-dec"``, ``"acc-dec"``
(triangular), ``"acc-cruise"``, ``"cruise-dec"``, ``"acc"``, ``"dec"``, ``"cruise"``), or
``"none"`` for the zero-length profile.  A T-curve never needs a dip (braking first never
shortens a trapezoidal move), so its shortest distance is ``|v1² - v0²| / (2 a_max)``.

How the S-curve is solved (exact, no iterative shrinking of a_max): with ``M = max(v0,v1)``,
``m = min(v0,v1)``, the distance ``F(vp)`` covered without cruise is, for ``vp >= M``,
strictly increasing in ``vp``; for a dip it is *concave* in the dip depth ``x = m - vp``
(product of a decreasing linear factor and the concave, increasing change time).  Hence:
cruise iff ``distance >= F(v_max)``; otherwise ``vp`` is the unique root of ``F(vp) =
distance`` on ``[M, v_max]`` (peak) or, if ``distance < F(M)`` (the direct change), the
unique root on ``[0, m]`` (dip; concavity gives a single sign change).  On the peak side
the root is located in one of three regimes (both parts reach a_max: a quadratic, solved
in closed form; one part: a quartic; none: two square roots) by evaluating F at the regime
boundaries; in the two non-closed regimes F is a *convex increasing* function of
``u = sqrt((vp - M)/J)`` and the dip F is concave, so Newton's method started on the far
side of the root converges monotonically (no overshoot, no bracketing failure) and is
iterated until it stops decreasing, i.e. to machine precision (typically 2-6 steps; the
start is the root of a cubic lower bound of F, resp. the zero of the tangent at the
regime's lower end).  Peaks always beat dips when both fit (at equal duration a peak
covers more distance), which makes this the global minimum among monotone profiles; the
tests confirm the durations against Ruckig (which may also reverse) to ~1e-13.

Also provided: ``s_stop(v0, a0, a_max, j_max)`` -> ``SCurveStop``, the minimum-time
jerk-limited stop from a state ``(v0, a0)`` to rest (no position target, no reversal).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass
from operator import attrgetter, itemgetter

import numpy as np
from numpy.typing import ArrayLike
from controller.errors import UserError

__all__ = [
    "ProfileError",
    "TPhase",
    "SPhase",
    "TCurve",
    "SCurve",
    "SCurveStop",
    "s_stop",
    "S_CASES",
    "T_CASES",
    "S_PHASE_NAMES",
    "T_PHASE_NAMES",
]

S_CASES: tuple[str, ...] = (
    "0V0", "JV0", "AV0", "0VJ", "0VA", "JVJ", "JVA", "AVJ", "AVA",
    "J-0", "A-0", "0-J", "0-A", "J-J", "J-A", "A-J", "A-A",
)
T_CASES: tuple[str, ...] = (
    "none", "acc", "dec", "cruise", "acc-dec", "acc-cruise", "cruise-dec", "acc-cruise-dec",
)
S_PHASE_NAMES = ("jerk1", "accel", "jerk2", "cruise", "jerk3", "decel", "jerk4")
T_PHASE_NAMES = ("accel", "cruise", "decel")

# Relative tolerance by which a distance (or a speed vs v_max) may fall short of a bound
# and still be snapped onto it (rounding of a caller's arithmetic).  The resulting endpoint
# error is below this, far inside the 1e-9 contract.
_SNAP = 1e-12
_sqrt = math.sqrt
_NAN4 = (math.nan, math.nan, math.nan, math.nan)
_first = itemgetter(0)


class ProfileError(UserError):
    """Invalid parameters or an infeasible (non-monotone) motion request."""


@dataclass(frozen=True, slots=True)
class TPhase:
    """One T-curve phase: ``duration`` (s) at constant ``acceleration`` (m/s², signed, world)."""

    name: str
    duration: float
    acceleration: float


@dataclass(frozen=True, slots=True)
class SPhase:
    """One S-curve phase: ``duration`` (s) at constant ``jerk`` (m/s³, signed, world frame)."""

    name: str
    duration: float
    jerk: float


# ----------------------------------------------------------------------------- validation
def _limit(name: str, x: object) -> float:
    try:
        f = float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ProfileError(f"{name} must be a finite number > 0, got {x!r}") from None
    if not 0.0 < f < math.inf:
        raise ProfileError(f"{name} must be finite and > 0, got {x!r}")
    return f


def _finite(name: str, x: object) -> float:
    try:
        f = float(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ProfileError(f"{name} must be a finite number, got {x!r}") from None
    if not -math.inf < f < math.inf:
        raise ProfileError(f"{name} must be finite, got {x!r}")
    return f


def _speed(name: str, x: object, vm: float) -> float:
    f = _finite(name, x)
    if f < 0.0:
        if f < -_SNAP * vm:
            raise ProfileError(f"{name} must be >= 0 (speed along the motion), got {x!r}")
        return 0.0
    if f > vm:
        if f > vm * (1.0 + _SNAP):
            raise ProfileError(f"{name} must be <= v_max = {vm!r}, got {x!r}")
        return vm
    return f


# ------------------------------------------------------------------------ shared sampling
class _Piecewise:
    """Piecewise-polynomial 1-D motion: constant jerk per phase, sampled in closed form.

    Knots ``(t, s, v, a, j)`` at the start of every phase of positive duration are computed
    once at plan time, in the world frame (mirror already applied); numpy copies of them
    are made on the first array sample.
    """

    __slots__ = ("_dur", "_rows", "_end", "_arr")

    _dur: float
    _rows: list[tuple[float, float, float, float, float]]
    _end: tuple[float, float, float, float]
    _arr: tuple[np.ndarray, ...] | None

    duration = property(attrgetter("_dur"), doc="Total duration (s).")

    def sample(self, t: float | ArrayLike
               ) -> tuple[float, float, float, float] | tuple[np.ndarray, ...]:
        """State ``(s, v, a, j)`` at time ``t`` (s), clipped to ``[0, duration]``.

        ``t`` scalar -> four floats; array-like -> four arrays of ``t``'s shape.  The
        piecewise-constant quantity (jerk; acceleration for the T-curve) is
        right-continuous; at ``t >= duration`` the exact end state is returned, with jerk
        (T-curve: acceleration) 0.
        """
        tt = type(t)
        if tt is float or tt is int or isinstance(t, np.generic):
            return self._sample1(float(t))
        arr = np.asarray(t, dtype=float)
        if arr.ndim == 0:
            return self._sample1(float(arr))
        return self._sample_array(arr)

    def _sample1(self, t: float) -> tuple[float, float, float, float]:
        if t < self._dur:
            rows = self._rows
            if t > 0.0:
                t0, s, v, a, j = rows[bisect_right(rows, t, key=_first) - 1]
                tau = t - t0
            else:
                return rows[0][1:]
            return (
                s + tau * (v + tau * (0.5 * a + tau * j * (1.0 / 6.0))),
                v + tau * (a + 0.5 * tau * j),
                a + tau * j,
                j,
            )
        if t != t:
            return _NAN4
        return self._end

    def _arrays(self) -> tuple[np.ndarray, ...]:
        arr = self._arr
        if arr is None:
            kt, ks, kv, ka, kj = np.array(self._rows, dtype=float).T.copy()
            arr = (kt, ks, kv, ka, 0.5 * ka, kj, 0.5 * kj, kj * (1.0 / 6.0))
            self._arr = arr
        return arr

    def _sample_array(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        dur = self._dur
        es, ev, ea, ej = self._end
        if not self._rows:  # zero-length profile
            nan = np.isnan(t)
            out = [np.full(t.shape, x) for x in (es, ev, ea, ej)]
            for o in out:
                o[nan] = np.nan
            return out[0], out[1], out[2], out[3]
        kt, ks, kv, ka, ka2, kj, kj2, kj6 = self._arrays()
        tc = np.clip(t, 0.0, dur)
        k = np.searchsorted(kt, tc, side="right") - 1
        np.maximum(k, 0, out=k)
        tau = tc - kt[k]
        v0 = kv[k]
        a0 = ka[k]
        j = kj[k]
        s = ks[k] + tau * (v0 + tau * (ka2[k] + tau * kj6[k]))
        v = v0 + tau * (a0 + tau * kj2[k])
        a = a0 + tau * j
        end = tc >= dur
        if end.any():
            s[end] = es
            v[end] = ev
            a[end] = ea
            j[end] = ej
        return s, v, a, j

    def _set_knots(self, rows: list[tuple[float, float, float, float, float]], sg: float,
                   t_end: float, s_end: float, v_end: float) -> None:
        """Store knots (motion-frame rows ``(t, s, v, a, j)``) mirrored by ``sg``."""
        self._dur = t_end
        self._arr = None
        if sg > 0.0:
            self._rows = rows
            self._end = (s_end, v_end, 0.0, 0.0)
        else:
            self._rows = [(r[0], -r[1], -r[2], -r[3], -r[4]) for r in rows]
            self._end = (-s_end, -v_end, 0.0, 0.0)


# ------------------------------------------------------------------------------- T-curve
class TCurve(_Piecewise):
    """Minimum-time monotone trapezoidal profile under ``|v| <= v_max``, ``|a| <= a_max``.

    ``TCurve(distance, v_max, a_max, v0=0.0, v1=0.0)``: distance in m (signed), speeds in
    m/s along the motion, a_max in m/s².  Rest to rest a cruise exists iff
    ``|distance| >= v_max²/a_max``; otherwise the peak is ``sqrt(|distance|·a_max)``
    (paper eq. 11).  In general the peak is ``sqrt(a_max·|distance| + (v0² + v1²)/2)``.
    Speeds outside ``[0, v_max]`` by less than 1e-12·v_max are clamped, and a |distance|
    short of ``min_distance`` by less than 1e-12 (relative) is snapped onto it.
    """

    __slots__ = ("_distance", "_vm", "_am", "_v0", "_v1", "_vp", "_ph", "_case")

    distance = property(attrgetter("_distance"), doc="Signed distance (m).")
    v_max = property(attrgetter("_vm"), doc="Velocity limit (m/s).")
    a_max = property(attrgetter("_am"), doc="Acceleration limit (m/s²).")
    v0 = property(attrgetter("_v0"), doc="Start speed along the motion (m/s).")
    v1 = property(attrgetter("_v1"), doc="End speed along the motion (m/s).")
    peak_velocity = property(attrgetter("_vp"), doc="Largest |v| reached (m/s).")
    case = property(attrgetter("_case"), doc="Which phases exist (see T_CASES).")

    def __init__(self, distance: float, v_max: float, a_max: float,
                 v0: float = 0.0, v1: float = 0.0) -> None:
        dist = _finite("distance", distance)
        vm = _limit("v_max", v_max)
        am = _limit("a_max", a_max)
        v0 = _speed("v0", v0, vm)
        v1 = _speed("v1", v1, vm)
        self._distance, self._vm, self._am, self._v0, self._v1 = dist, vm, am, v0, v1
        sg = -1.0 if dist < 0.0 else 1.0
        D = abs(dist)
        if v0 >= v1:
            M, m = v0, v1
        else:
            M, m = v1, v0
        dmin = (M - m) * (M + m) / (2.0 * am)
        if D < dmin:
            if D < dmin * (1.0 - _SNAP):
                raise ProfileError(_infeasible("TCurve", dist, v0, v1, dmin))
            D = dmin
        # Peak speed vp: (vp² - v0²)/2am + (vp² - v1²)/2am = D, capped at v_max.
        excess = D - dmin  # distance beyond the direct change, >= 0
        vp2 = am * D + 0.5 * (v0 * v0 + v1 * v1)
        if vp2 >= vm * vm:
            vp = vm
            dM = vm - M
            dm = vm - m
            tc = (D - ((dM * (vm + M) + dm * (vm + m)) / (2.0 * am))) / vm
            if tc < 0.0:
                tc = 0.0
        else:
            vp = _sqrt(vp2)
            # vp - M and vp - m without cancellation (vp = 0 only for the empty profile):
            dM = am * excess / (vp + M) if vp > 0.0 else 0.0
            dm = (am * D + 0.5 * (M - m) * (M + m)) / (vp + m) if vp > 0.0 else 0.0
            tc = 0.0
        if v0 >= v1:
            d1, d2 = dM, dm
        else:
            d1, d2 = dm, dM
        t1 = d1 / am
        t3 = d2 / am
        self._vp = vp if vp > M else M
        self._ph = (t1, tc, t3, sg * am)
        names = []
        if t1 > 0.0:
            names.append("acc")
        if tc > 0.0:
            names.append("cruise")
        if t3 > 0.0:
            names.append("dec")
        self._case = "-".join(names) if names else "none"
        rows = []
        t = 0.0
        s = 0.0
        if t1 > 0.0:
            rows.append((0.0, 0.0, v0, am, 0.0))
            s = t1 * (v0 + 0.5 * am * t1)
            t = t1
        vk = v0 + d1  # speed at the end of the acceleration
        if tc > 0.0:
            rows.append((t, s, vk, 0.0, 0.0))
            s += vk * tc
            t += tc
        if t3 > 0.0:
            rows.append((t, s, vk, -am, 0.0))
            t += t3
        self._set_knots(rows, sg, t, D, v1)

    @property
    def phases(self) -> tuple[TPhase, TPhase, TPhase]:
        """``(accel, cruise, decel)`` phases; accelerations signed in the world frame."""
        t1, tc, t3, a = self._ph
        return (TPhase("accel", t1, a if t1 > 0.0 else 0.0), TPhase("cruise", tc, 0.0),
                TPhase("decel", t3, -a if t3 > 0.0 else 0.0))

    @staticmethod
    def min_distance(v0: float, v1: float, v_max: float, a_max: float) -> float:
        """Shortest |distance| (m) of a monotone T-curve from speed v0 to v1: ``|v1²-v0²|/2a``."""
        vm = _limit("v_max", v_max)
        am = _limit("a_max", a_max)
        v0 = _speed("v0", v0, vm)
        v1 = _speed("v1", v1, vm)
        return abs((v1 - v0) * (v1 + v0)) / (2.0 * am)

    def __repr__(self) -> str:
        return (f"TCurve(distance={self._distance!r}, v_max={self._vm!r}, a_max={self._am!r}, "
                f"v0={self._v0!r}, v1={self._v1!r})")


def _infeasible(kind: str, dist: float, v0: float, v1: float, dmin: float) -> str:
    return (f"{kind} infeasible: going from v0={v0!r} to v1={v1!r} within |distance|="
            f"{abs(dist)!r} would need a velocity reversal (overshoot); the shortest feasible "
            f"distance is {dmin!r}")


# ------------------------------------------------------------------------------- S-curve
def _tchange(dv: float, am: float, J: float, dva: float) -> float:
    """Minimum time (s) of a velocity change by ``dv >= 0`` with a = 0 at both ends."""
    if dv >= dva:
        return dv / am + am / J
    return 2.0 * _sqrt(dv / J)


def _s_min_distances(v0: float, v1: float, am: float, J: float) -> tuple[float, float]:
    """(direct, via-rest) distances: the single change v0->v1, and v0->0->v1."""
    dva = am * am / J
    f_direct = 0.5 * (v0 + v1) * _tchange(abs(v1 - v0), am, J, dva)
    f_stop = 0.5 * (v0 * _tchange(v0, am, J, dva) + v1 * _tchange(v1, am, J, dva))
    return f_direct, f_stop


def _fa(x: float, M: float, m: float, d: float, am: float, J: float, dva: float) -> float:
    """Distance without cruise of a peak ``vp = M + x`` (x >= 0)."""
    return (0.5 * (2.0 * M + x) * _tchange(x, am, J, dva)
            + 0.5 * (M + m + x) * _tchange(x + d, am, J, dva))


def _cubic_root(p: float, q: float) -> float:
    """Real root of ``u³ + p u = q`` (p >= 0, q >= 0), cancellation-free Cardano."""
    if q <= 0.0:
        return 0.0
    A = (0.5 * q + _sqrt(0.25 * q * q + p * p * p / 27.0)) ** (1.0 / 3.0)
    B = p / (3.0 * A)
    return q / (A * A + A * B + B * B)


def _solve_peak(D: float, M: float, m: float, d: float, x_max: float,
                am: float, J: float, dva: float) -> float:
    """x = vp - M with F(x) = D, for f_direct < D < F(x_max). Returns x >= 0."""
    if x_max > dva and D >= _fa(dva, M, m, d, am, J, dva):
        # Both changes reach a_max: (2vp² - v0² - v1²)/2am + am/2J (2vp + v0 + v1) = D,
        # i.e. vp²/am + (am/J) vp + c = 0, c < 0: stable form of the positive root.
        B = am / J
        c = -(M * M + m * m) / (2.0 * am) + 0.5 * B * (M + m) - D
        vp = -2.0 * c / (B + _sqrt(B * B - 4.0 * c / am))
        x = vp - M
        return x if x > 0.0 else 0.0
    xb = dva - d  # x where the larger change (x + d) reaches a_max
    twoM = 2.0 * M
    Mm = M + m
    if xb > 0.0 and D <= _fa(min(xb, x_max), M, m, d, am, J, dva):
        # Neither reaches a_max. u = sqrt(x/J), w = sqrt((x + d)/J):
        #   F(u) = (2M + J u²) u + (M + m + J u²) w,  convex and increasing in u.
        # Start: root of the lower bound F0 + c1 u + 2J u³ (>= the true root).
        dJ = d / J
        w0 = _sqrt(dJ)
        c1 = twoM if d > 0.0 else 2.0 * twoM
        u = _cubic_root(c1 / (2.0 * J), (D - Mm * w0) / (2.0 * J))
        uh = _sqrt(min(xb, x_max) / J)
        if u > uh:
            u = uh
        for it in range(100):
            q = J * u * u
            w = _sqrt(u * u + dJ)
            g = (twoM + q) * u + (Mm + q) * w - D
            if g <= 0.0:
                if it == 0 and g < -1e-12 * D and u < uh:
                    u = uh  # start not above the root (cannot happen but for rounding)
                    continue
                break
            dg = twoM + 3.0 * q + 2.0 * J * u * w + ((Mm + q) * u / w if w > 0.0 else 0.0)
            un = u - g / dg
            if not un < u:
                break
            u = un
        return J * u * u
    # The larger change reaches a_max, the smaller (x) does not:
    #   F(u) = (2M + q) u + (M + m + q)(q + d + dva)/(2 am),  q = J u²: quartic, convex
    #   and increasing in u.  Start from the tangent at the regime's lower end (convexity:
    #   its zero lies at or above the root), capped at the regime's upper end.
    K = 0.5 / am
    e = d + dva
    ul = _sqrt(xb / J) if xb > 0.0 else 0.0
    uh = _sqrt(min(dva, x_max) / J)
    q = J * ul * ul
    g = (twoM + q) * ul + (Mm + q) * (q + e) * K - D
    dg = twoM + 3.0 * q + 2.0 * J * ul * (2.0 * q + Mm + e) * K
    u = ul - g / dg if dg > 0.0 else uh
    if not u < uh:
        u = uh
    for it in range(100):
        q = J * u * u
        g = (twoM + q) * u + (Mm + q) * (q + e) * K - D
        if g <= 0.0:
            if it == 0 and g < -1e-12 * D and u < uh:
                u = uh  # start not above the root (cannot happen but for rounding)
                continue
            break
        dg = twoM + 3.0 * q + 2.0 * J * u * (2.0 * q + Mm + e) * K
        un = u - g / dg
        if not un < u:
            break
        u = un
    return J * u * u


def _solve_dip(D: float, M: float, m: float, d: float, am: float, J: float, dva: float) -> float:
    """Dip depth x = m - vp in (0, m] with F(x) = D, for f_stop <= D < f_direct.

    F(x) = (2m - x)/2 T(x) + (M + m - x)/2 T(x + d) is concave with F(0) > D >= F(m), so it
    decreases through the root; Newton from x = m (F <= D) moves monotonically left to it.
    """
    x = m
    inv_am = 1.0 / am
    for _ in range(200):
        y = x + d
        if x >= dva:
            T1 = x * inv_am + am / J
            dT1 = inv_am
        else:
            r = _sqrt(x / J)
            T1 = 2.0 * r
            dT1 = 1.0 / (J * r) if r > 0.0 else math.inf
        if y >= dva:
            T2 = y * inv_am + am / J
            dT2 = inv_am
        else:
            r = _sqrt(y / J)
            T2 = 2.0 * r
            dT2 = 1.0 / (J * r)
        g = 0.5 * ((2.0 * m - x) * T1 + (M + m - x) * T2) - D
        if g >= 0.0:
            break
        dg = 0.5 * ((2.0 * m - x) * dT1 - T1 + (M + m - x) * dT2 - T2)
        if not dg < 0.0:
            break
        xn = x - g / dg
        if not xn < x:
            break
        x = xn if xn > 0.0 else 0.0
    return x


def _part_rows(rows: list, t: float, s: float, v: float, dv: float, sgn: float,
               am: float, J: float, dva: float) -> tuple[float, float, tuple]:
    """Append knots of one velocity change ``v -> vend`` (|dv|, direction sgn) at (t, s).

    Returns (t, s) at its end and its (tj, ta, jerk) triple.
    """
    if dv >= dva:
        tj = am / J
        ta = dv / am - tj
        ap = am
    else:
        tj = _sqrt(dv / J)
        ta = 0.0
        ap = J * tj
    js = sgn * J
    a = sgn * ap
    rows.append((t, s, v, 0.0, js))
    s += tj * (v + tj * tj * js * (1.0 / 6.0))
    v += 0.5 * a * tj
    t += tj
    if ta > 0.0:
        rows.append((t, s, v, a, 0.0))
        s += ta * (v + 0.5 * a * ta)
        v += a * ta
        t += ta
    rows.append((t, s, v, a, -js))
    s += tj * (v + tj * (0.5 * a - tj * js * (1.0 / 6.0)))
    t += tj
    return t, s, (tj, ta, js)


class SCurve(_Piecewise):
    """Minimum-time monotone 7-segment profile under v/a/j limits, a = 0 at both ends.

    ``SCurve(distance, v_max, a_max, j_max, v0=0.0, v1=0.0)``: distance in m (signed),
    speeds m/s along the motion, a_max m/s², j_max m/s³.  See the module docstring for the
    17 cases and the solution method.  Rest to rest, symmetric (paper): t1 = a_max/j_max,
    a constant-acceleration phase exists iff v_max/a_max - a_max/j_max > 0, a cruise iff
    |distance| > v_max (v_max/a_max + a_max/j_max) (when a_max is reached).  Speeds outside
    ``[0, v_max]`` by less than 1e-12·v_max are clamped; a |distance| short of a bound by
    less than 1e-12 (relative) is snapped onto it.  ``phases`` is built on each access.
    """

    __slots__ = ("_distance", "_vm", "_am", "_jm", "_v0", "_v1", "_vp", "_parts", "_case")

    distance = property(attrgetter("_distance"), doc="Signed distance (m).")
    v_max = property(attrgetter("_vm"), doc="Velocity limit (m/s).")
    a_max = property(attrgetter("_am"), doc="Acceleration limit (m/s²).")
    j_max = property(attrgetter("_jm"), doc="Jerk limit (m/s³).")
    v0 = property(attrgetter("_v0"), doc="Start speed along the motion (m/s).")
    v1 = property(attrgetter("_v1"), doc="End speed along the motion (m/s).")
    case = property(attrgetter("_case"), doc="One of S_CASES (see module docstring).")

    def __init__(self, distance: float, v_max: float, a_max: float, j_max: float,
                 v0: float = 0.0, v1: float = 0.0) -> None:
        dist = _finite("distance", distance)
        vm = _limit("v_max", v_max)
        am = _limit("a_max", a_max)
        J = _limit("j_max", j_max)
        v0 = _speed("v0", v0, vm)
        v1 = _speed("v1", v1, vm)
        self._distance, self._vm, self._am, self._jm, self._v0, self._v1 = (
            dist, vm, am, J, v0, v1)
        sg = -1.0 if dist < 0.0 else 1.0
        D = abs(dist)
        dva = am * am / J
        if v0 >= v1:
            M, m, first_is_M = v0, v1, True
        else:
            M, m, first_is_M = v1, v0, False
        d = M - m
        f_direct = 0.5 * (M + m) * _tchange(d, am, J, dva)
        tc = 0.0
        if D >= f_direct * (1.0 - _SNAP):
            # Peak (vp >= M): part 1 accelerates, part 2 decelerates.
            x_max = vm - M
            Fmax = _fa(x_max, M, m, d, am, J, dva)
            if D >= Fmax:
                x = x_max
                tc = (D - Fmax) / vm
                vp = vm
            elif D <= f_direct:
                x = 0.0
                vp = M
            else:
                x = _solve_peak(D, M, m, d, x_max, am, J, dva)
                vp = M + x
            dM, dm = x, x + d
            s1, s2 = 1.0, -1.0
            peak = vp
        else:
            f_stop = 0.5 * (v0 * _tchange(v0, am, J, dva) + v1 * _tchange(v1, am, J, dva))
            if D < f_stop:
                if D < f_stop * (1.0 - _SNAP):
                    raise ProfileError(_infeasible("SCurve", dist, v0, v1, min(f_stop, f_direct)))
                x = m
            else:
                x = _solve_dip(D, M, m, d, am, J, dva)
            vp = m - x
            if vp < 0.0:
                vp = 0.0
            dM, dm = x + d, x
            s1, s2 = -1.0, 1.0
            peak = M
        if first_is_M:
            d1, d2 = dM, dm
        else:
            d1, d2 = dm, dM
        rows: list[tuple[float, float, float, float, float]] = []
        t = 0.0
        s = 0.0
        p1 = p2 = (0.0, 0.0, 0.0)
        if d1 > 0.0:
            t, s, p1 = _part_rows(rows, t, s, v0, d1, s1, am, J, dva)
        if tc > 0.0:
            rows.append((t, s, vp, 0.0, 0.0))
            s += vp * tc
            t += tc
        if d2 > 0.0:
            t, s, p2 = _part_rows(rows, t, s, vp, d2, s2, am, J, dva)
        self._vp = peak
        self._parts = (p1, tc, p2, sg)
        c1 = "0" if d1 <= 0.0 else ("A" if p1[1] > 0.0 else "J")
        c2 = "0" if d2 <= 0.0 else ("A" if p2[1] > 0.0 else "J")
        if c1 == "0" and c2 == "0":
            self._case = "0V0"
        else:
            self._case = c1 + ("V" if tc > 0.0 else "-") + c2
        self._set_knots(rows, sg, t, D, v1)

    @property
    def peak_velocity(self) -> float:
        """Largest |v| reached (m/s)."""
        return self._vp

    @property
    def phases(self) -> tuple[SPhase, ...]:
        """The 7 phases (names ``S_PHASE_NAMES``), jerks signed in the world frame."""
        (tj1, ta1, j1), tc, (tj2, ta2, j2), sg = self._parts
        j1 *= sg
        j2 *= sg
        return (SPhase("jerk1", tj1, j1), SPhase("accel", ta1, 0.0), SPhase("jerk2", tj1, -j1),
                SPhase("cruise", tc, 0.0),
                SPhase("jerk3", tj2, j2), SPhase("decel", ta2, 0.0), SPhase("jerk4", tj2, -j2))

    @staticmethod
    def min_distance(v0: float, v1: float, v_max: float, a_max: float, j_max: float) -> float:
        """Shortest |distance| (m) of a monotone S-curve from speed v0 to v1 (a = 0 at ends).

        The smaller of the direct change v0 -> v1 and the change via rest v0 -> 0 -> v1.
        """
        vm = _limit("v_max", v_max)
        am = _limit("a_max", a_max)
        J = _limit("j_max", j_max)
        v0 = _speed("v0", v0, vm)
        v1 = _speed("v1", v1, vm)
        return min(_s_min_distances(v0, v1, am, J))

    def __repr__(self) -> str:
        return (f"SCurve(distance={self._distance!r}, v_max={self._vm!r}, a_max={self._am!r}, "
                f"j_max={self._jm!r}, v0={self._v0!r}, v1={self._v1!r})")


# ---------------------------------------------------------------------------- stopping
class SCurveStop(_Piecewise):
    """Minimum-time jerk-limited stop from ``(v0, a0)`` to rest (v = a = 0), no reversal.

    Jerk ``-J`` until the acceleration reaches ``-ap``, hold ``-ap`` (only if ``ap = a_max``),
    jerk ``+J`` to zero, with ``ap = min(a_max, sqrt(J v0 + a0²/2))`` (motion frame).  Signs
    follow the motion: the sense is that of ``v0`` (of ``a0`` if ``v0 == 0``).  Note that a
    positive ``a0`` first raises the speed by ``a0²/2J`` (no v_max is applied here).
    """

    __slots__ = ("_v0", "_a0", "_am", "_jm", "_distance", "_ph")

    v0 = property(attrgetter("_v0"), doc="Start velocity (m/s, signed).")
    a0 = property(attrgetter("_a0"), doc="Start acceleration (m/s², signed).")
    a_max = property(attrgetter("_am"), doc="Acceleration limit (m/s²).")
    j_max = property(attrgetter("_jm"), doc="Jerk limit (m/s³).")
    distance = property(attrgetter("_distance"), doc="Signed stopping distance (m).")

    def __init__(self, v0: float, a0: float, a_max: float, j_max: float) -> None:
        v0 = _finite("v0", v0)
        a0 = _finite("a0", a0)
        am = _limit("a_max", a_max)
        J = _limit("j_max", j_max)
        if abs(a0) > am:
            if abs(a0) > am * (1.0 + _SNAP):
                raise ProfileError(f"a0 must satisfy |a0| <= a_max = {am!r}, got {a0!r}")
            a0 = math.copysign(am, a0)
        self._v0, self._a0, self._am, self._jm = v0, a0, am, J
        sg = -1.0 if (v0 < 0.0 or (v0 == 0.0 and a0 < 0.0)) else 1.0
        v = abs(v0)
        a = sg * a0
        need = J * v - 0.5 * a * a  # >= 0 iff a stop without reversal exists (when a < 0)
        if a < 0.0 and need < 0.0:
            if need < -_SNAP * 0.5 * a * a:
                raise ProfileError(
                    f"s_stop infeasible: from v0={v0!r}, a0={a0!r} the speed crosses zero "
                    f"before the acceleration can be brought back to 0 (needs |v0| >= "
                    f"a0²/(2 j_max) = {0.5 * a * a / J!r})")
            need = 0.0
        ap = _sqrt(J * v + 0.5 * a * a)
        if ap > am:
            t1 = (a + am) / J
            t2 = (v + 0.5 * a * a / J - am * am / J) / am
            ap = am
        else:
            # (a + ap) without cancellation when a < 0: (ap² - a²) / (ap - a)
            t1 = (a + ap) / J if a >= 0.0 else need / (J * (ap - a))
            t2 = 0.0
        t3 = ap / J
        self._ph = (t1, t2, t3, sg * J)
        rows = []
        t = s = 0.0
        if t1 > 0.0:
            rows.append((0.0, 0.0, v, a, -J))
            s = t1 * (v + t1 * (0.5 * a - t1 * J / 6.0))
            v = v + t1 * (a - 0.5 * J * t1)
            t = t1
        a = -ap
        if t2 > 0.0:
            rows.append((t, s, v, a, 0.0))
            s += t2 * (v + 0.5 * a * t2)
            v += a * t2
            t += t2
        if t3 > 0.0:
            rows.append((t, s, v, a, J))
            s += t3 * (v + t3 * (0.5 * a + t3 * J / 6.0))
            t += t3
        self._distance = sg * s
        self._set_knots(rows, sg, t, s, 0.0)

    @property
    def phases(self) -> tuple[SPhase, SPhase, SPhase]:
        """``(jerk-down, constant decel, jerk-up)``; jerks signed in the world frame."""
        t1, t2, t3, j = self._ph
        return (SPhase("jerk1", t1, -j if t1 > 0.0 else 0.0), SPhase("decel", t2, 0.0),
                SPhase("jerk2", t3, j if t3 > 0.0 else 0.0))

    def __repr__(self) -> str:
        return f"s_stop(v0={self._v0!r}, a0={self._a0!r}, a_max={self._am!r}, j_max={self._jm!r})"


def s_stop(v0: float, a0: float, a_max: float, j_max: float) -> SCurveStop:
    """Minimum-time jerk-limited stop from velocity v0 (m/s), acceleration a0 (m/s²)."""
    return SCurveStop(v0, a0, a_max, j_max)
