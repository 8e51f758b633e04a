"""Input shapers (controller/shaping.py) against independent truth.

Truth used here, none of it taken from the module under test:
* the closed-form impulse trains, written out again from the textbook formulas;
* a linear second-order mode ``y'' + 2ζω y' + ω² y = ω² u`` simulated by its exact
  zero-order-hold discretisation (2x2 matrix exponential in closed form, numpy only), and
  cross-checked against ``scipy.signal`` when scipy is installed (it is not in the
  ``[test]`` extra, so those checks skip rather than fail there);
* the residual ring measured from that simulation: once the input is constant the error
  obeys the homogeneous equation exactly, so a least-squares fit on the two modal basis
  functions ``e^{−ζωt}cos(ω_d t)``, ``e^{−ζωt}sin(ω_d t)`` gives its amplitude exactly;
* the undamped sensitivity curves in closed form (ZV ``|cos(πr/2)|``, ZVD ``cos²(πr/2)``,
  ZVDD ``|cos³(πr/2)|``, EI ``|(1+V)/2·cos(πr) + (1−V)/2|``, ``r`` = actual/design freq);
* a direct, slow implementation of ``y(t) = Σ A_i x(t − t_i)`` with ``np.interp``.
"""

from __future__ import annotations

import ast
import math
from pathlib import Path

import numpy as np
import pytest

from controller import shaping
from controller.shaping import (
    KINDS,
    Shaper,
    ShaperError,
    ShaperStream,
    fir_taps,
    make_shaper,
    residual_vibration,
    sensitivity_curve,
    shape_samples,
)

DT = 1e-3  # 1 kHz, the bench's tick
F_MODE = 18.0  # Hz, the mode of docs/EXPERIMENT.md


# --------------------------------------------------------------------------------------
# independent helpers


def textbook_train(kind: str, f: float, zeta: float, vtol: float = 0.05):
    """Impulse train from the textbook formulas (EI only undamped)."""
    root = math.sqrt(1 - zeta**2)
    td = 1 / (f * root)
    k = math.exp(-zeta * math.pi / root)
    if kind == "ZV":
        return [0, td / 2], [1 / (1 + k), k / (1 + k)]
    if kind == "ZVD":
        return [0, td / 2, td], [1 / (1 + k) ** 2, 2 * k / (1 + k) ** 2, k**2 / (1 + k) ** 2]
    if kind == "ZVDD":
        d = (1 + k) ** 3
        return [0, td / 2, td, 1.5 * td], [1 / d, 3 * k / d, 3 * k**2 / d, k**3 / d]
    assert kind == "EI" and zeta == 0
    return [0, td / 2, td], [(1 + vtol) / 4, (1 - vtol) / 2, (1 + vtol) / 4]


def v_formula(times, amps, f: float, zeta: float) -> float:
    """V = e^{−ζωt_n}·sqrt(C² + S²), written out literally."""
    w = 2 * math.pi * f
    wd = w * math.sqrt(1 - zeta**2)
    c = sum(a * math.exp(zeta * w * t) * math.cos(wd * t) for t, a in zip(times, amps))
    s = sum(a * math.exp(zeta * w * t) * math.sin(wd * t) for t, a in zip(times, amps))
    return math.exp(-zeta * w * times[-1]) * math.hypot(c, s)


def zoh_model(f: float, zeta: float, dt: float):
    """Exact ZOH discretisation of x' = A x + B u, x = (y, y'), y'' + 2ζωy' + ω²y = ω²u:
    e^{At} = e^{−ζωt}[cos(ω_d t) I + sin(ω_d t)/ω_d (A + ζω I)], Γ = A^{-1}(e^{A dt} − I) B."""
    w = 2 * math.pi * f
    wd = w * math.sqrt(1 - zeta**2)
    a = np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]])
    b = np.array([0.0, w * w])
    phi = math.exp(-zeta * w * dt) * (
        math.cos(wd * dt) * np.eye(2) + math.sin(wd * dt) / wd * (a + zeta * w * np.eye(2)))
    gam = np.linalg.solve(a, (phi - np.eye(2)) @ b)
    return a, b, phi, gam


def simulate(u: np.ndarray, f: float, zeta: float, dt: float = DT) -> np.ndarray:
    """Mode output at the ticks for the ZOH input ``u`` (starting at rest at u[0])."""
    _, _, phi, gam = zoh_model(f, zeta, dt)
    p00, p01, p10, p11 = phi.ravel().tolist()
    g0, g1 = gam.tolist()
    y, v = float(u[0]), 0.0
    out = []
    for uk in u.tolist():
        out.append(y)
        y, v = p00 * y + p01 * v + g0 * uk, p10 * y + p11 * v + g1 * uk
    return np.array(out)


def ring_amplitude(y: np.ndarray, y_end: float, k0: int, f: float, zeta: float,
                   dt: float = DT) -> float:
    """Decay-free amplitude ``a`` of the residual ring ``y − y_end = a·e^{−ζωt}cos(ω_d t + φ)``
    from tick ``k0`` on (where the input is already constant), by exact least squares."""
    w = 2 * math.pi * f
    wd = w * math.sqrt(1 - zeta**2)
    t = np.arange(k0, len(y)) * dt
    env = np.exp(-zeta * w * t)
    basis = np.column_stack([env * np.cos(wd * t), env * np.sin(wd * t)])
    err = y[k0:] - y_end
    coef, *_ = np.linalg.lstsq(basis, err, rcond=None)
    # the ring really is a free mode (the input had ended): the fit is exact
    assert np.max(np.abs(basis @ coef - err)) <= 1e-12 * max(1.0, abs(y_end))
    return float(np.hypot(*coef))


def measured_v(shaper: Shaper, x: np.ndarray, f_plant: float, zeta_plant: float,
               dt: float = DT, settle: int = 600) -> tuple[float, float]:
    """(same-time amplitude ratio shaped/unshaped, V from simulation) on a plant mode."""
    y_cmd = shape_samples(x, dt, shaper)
    pad = np.full(settle, x[-1])
    raw = simulate(np.r_[x, np.full(len(y_cmd) - len(x), x[-1]), pad], f_plant, zeta_plant, dt)
    shp = simulate(np.r_[y_cmd, pad], f_plant, zeta_plant, dt)
    a_raw = ring_amplitude(raw, x[-1], len(y_cmd), f_plant, zeta_plant, dt)
    a_shp = ring_amplitude(shp, x[-1], len(y_cmd), f_plant, zeta_plant, dt)
    ratio = a_shp / a_raw
    w = 2 * math.pi * f_plant
    return ratio, ratio * math.exp(-zeta_plant * w * shaper.duration_s)


def interp_tol(f_plant: float, dt: float = DT) -> float:
    """Bound on |V_sampled − V_closed form| of the linear-interpolation realisation:
    max α(1−α)(ω·dt)²/2 = (ω·dt)²/8 (plus 10 % for the third-order term)."""
    return 1.1 * (2 * math.pi * f_plant * dt) ** 2 / 8 + 1e-9


def step_input(n_pre: int = 10, n_post: int = 10) -> np.ndarray:
    return np.r_[np.zeros(n_pre), np.ones(n_post)]


def t_curve(distance: float = 0.3, v_max: float = 0.8, a_max: float = 5.0,
            dt: float = DT, pre: int = 20, post: int = 20) -> np.ndarray:
    """Trapezoidal-velocity position ramp (0 → distance), sampled, at rest at both ends."""
    ta = v_max / a_max
    if a_max * ta * ta > distance:
        ta = math.sqrt(distance / a_max)
        v_max = a_max * ta
    da = 0.5 * a_max * ta * ta
    tc = (distance - 2 * da) / v_max
    total = 2 * ta + tc
    t = np.arange(math.ceil(total / dt) + 1) * dt
    p = np.where(t < ta, 0.5 * a_max * t * t,
                 np.where(t < ta + tc, da + v_max * (t - ta),
                          distance - 0.5 * a_max * (total - t) ** 2))
    p = np.where(t >= total, distance, p)
    return np.r_[np.zeros(pre), p, np.full(post, distance)]


def direct_shape(x: np.ndarray, dt: float, shaper: Shaper) -> np.ndarray:
    """Slow reference: y[k] = Σ A_i x(k·dt − t_i), x linear between ticks, held outside."""
    tx = np.arange(len(x)) * dt
    m = math.ceil(shaper.duration_s / dt - 1e-9)
    tk = np.arange(len(x) + m) * dt
    cols = x.reshape(len(x), -1)
    out = np.zeros((len(tk), cols.shape[1]))
    for t, a in zip(shaper.times_s, shaper.amplitudes):
        for j in range(cols.shape[1]):
            out[:, j] += a * np.interp(tk - t, tx, cols[:, j])
    return out.reshape((len(tk),) + x.shape[1:])


def push_all(stream: ShaperStream, x: np.ndarray) -> np.ndarray:
    extra = stream.delay_ticks
    seq = list(x) + [x[-1]] * extra
    return np.array([stream.push(v) for v in seq])


# --------------------------------------------------------------------------------------
# impulse trains


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("freq, zeta", [(18.0, 0.0), (18.0, 0.03), (14.7, 0.05), (3.0, 0.2)])
def test_impulse_sums_signs_times(kind, freq, zeta):
    s = make_shaper(kind, freq, zeta)
    assert s.kind == kind and s.freq_hz == freq and s.zeta == zeta
    assert len(s.times_s) == len(s.amplitudes) == {"ZV": 2, "ZVD": 3, "ZVDD": 4, "EI": 3}[kind]
    assert sum(s.amplitudes) == 1.0 and math.fsum(s.amplitudes) == 1.0
    assert sum(reversed(s.amplitudes)) == 1.0 and float(np.sum(s.amplitudes)) == 1.0
    assert all(a > 0 for a in s.amplitudes)
    assert s.times_s[0] == 0.0 and all(b > a for a, b in zip(s.times_s, s.times_s[1:]))
    assert s.duration_s == s.times_s[-1]
    td = 1 / (freq * math.sqrt(1 - zeta**2))
    want = {"ZV": td / 2, "ZVD": td, "ZVDD": 1.5 * td}.get(kind)
    if want is not None:
        assert s.duration_s == pytest.approx(want, rel=1e-15)
    if kind != "EI" or zeta == 0:
        times, amps = textbook_train(kind, freq, zeta)
        np.testing.assert_allclose(s.times_s, times, rtol=1e-15, atol=0)
        np.testing.assert_allclose(s.amplitudes, amps, rtol=0, atol=2.0**-52)


def test_kind_is_case_insensitive_and_shaper_is_frozen():
    a = make_shaper("zvd", 18.0, 0.03)
    assert a == make_shaper(" ZvD ", 18.0, 0.03) and a.kind == "ZVD"
    with pytest.raises(AttributeError):
        a.freq_hz = 3.0  # type: ignore[misc]
    assert make_shaper("ei", 18.0, ei_vtol=0.1).vtol == 0.1 and a.vtol is None


def test_undamped_sensitivity_closed_forms():
    """residual_vibration vs the textbook undamped curves, incl. ±10 % / ±20 % errors."""
    zv, zvd, zvdd = (make_shaper(k, F_MODE) for k in ("ZV", "ZVD", "ZVDD"))
    ei = make_shaper("EI", F_MODE, ei_vtol=0.05)
    for r in np.linspace(0.5, 1.5, 41):
        c = math.cos(math.pi * r / 2)
        f = F_MODE * r
        assert residual_vibration(zv, f, 0.0) == pytest.approx(abs(c), abs=1e-13)
        assert residual_vibration(zvd, f, 0.0) == pytest.approx(c * c, abs=1e-13)
        assert residual_vibration(zvdd, f, 0.0) == pytest.approx(abs(c) ** 3, abs=1e-13)
        e = abs(1.05 / 2 * math.cos(math.pi * r) + 0.95 / 2)
        assert residual_vibration(ei, f, 0.0) == pytest.approx(e, abs=1e-13)
    # the numbers that matter for the demo
    assert residual_vibration(zv, 0.9 * F_MODE, 0.0) == pytest.approx(math.cos(0.45 * math.pi))
    assert residual_vibration(zvd, 0.8 * F_MODE, 0.0) == pytest.approx(math.cos(0.4 * math.pi) ** 2)
    assert residual_vibration(zvd, 1.2 * F_MODE, 0.0) == pytest.approx(math.cos(0.6 * math.pi) ** 2)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("zeta", [0.0, 0.05])
def test_residual_vibration_matches_literal_formula(kind, zeta):
    s = make_shaper(kind, F_MODE, zeta)
    freqs = F_MODE * np.linspace(0.3, 2.5, 23)
    for z_plant in (0.0, zeta, 0.1):
        curve = sensitivity_curve(s, freqs, z_plant)
        assert curve.shape == freqs.shape
        for f, v in zip(freqs, curve):
            ref = v_formula(s.times_s, s.amplitudes, f, z_plant)
            assert v == pytest.approx(ref, rel=1e-12, abs=1e-15)
            assert residual_vibration(s, f, z_plant) == pytest.approx(v, rel=1e-14, abs=1e-16)
    assert sensitivity_curve(s, freqs.reshape(-1, 1), zeta).shape == (23, 1)
    v0 = residual_vibration(s, F_MODE, zeta)
    assert v0 == (pytest.approx(0.05, abs=1e-12) if kind == "EI" else pytest.approx(0, abs=1e-14))


@pytest.mark.parametrize("zeta, vtol", [(0.03, 0.05), (0.05, 0.05), (0.1, 0.1), (0.2, 0.02)])
def test_damped_ei_meets_its_design_equations(zeta, vtol):
    s = make_shaper("EI", F_MODE, zeta, ei_vtol=vtol)
    v = lambda f: v_formula(s.times_s, s.amplitudes, f, zeta)  # noqa: E731
    assert v(F_MODE) == pytest.approx(vtol, abs=1e-10)
    h = 1e-4
    assert (v(F_MODE + h) - v(F_MODE - h)) / (2 * h) == pytest.approx(0, abs=1e-6)  # hump
    # a zero below and a zero above the design frequency
    grid = F_MODE * np.linspace(0.55, 1.6, 105001)
    curve = sensitivity_curve(s, grid, zeta)
    lo, hi = grid < F_MODE, grid > F_MODE
    assert curve[lo].min() < 2e-4 and curve[hi].min() < 2e-4
    assert np.all(np.diff(np.sign(np.diff(curve[lo]))) != -2)  # single dip below: no hump
    td = 1 / (F_MODE * math.sqrt(1 - zeta**2))
    assert 0.45 * td < s.times_s[1] < 0.6 * td and 0.9 * td < s.duration_s < 1.05 * td


def test_undamped_ei_band():
    """Undamped EI: V <= Vtol exactly on the band where cos(πr) >= (3V−1)/(1+V) (≈ ±20 %)."""
    vt = 0.05
    s = make_shaper("EI", F_MODE, 0.0, ei_vtol=vt)
    edge = math.acos((3 * vt - 1) / (1 + vt)) / math.pi
    r = np.linspace(edge, 2 - edge, 2001)[1:-1]
    assert np.all(sensitivity_curve(s, F_MODE * r, 0.0) <= vt + 1e-12)
    assert 0.19 < 1 - edge < 0.2


# --------------------------------------------------------------------------------------
# against the simulated mode


def test_zoh_model_is_exact():
    """The numpy discretisation against a brute-force matrix exponential (Taylor, scaled and
    squared) and, if present, scipy's."""
    a, b, phi, gam = zoh_model(F_MODE, 0.05, DT)
    m = np.zeros((3, 3))
    m[:2, :2], m[:2, 2] = a * DT / 1024, b * DT / 1024
    e, term = np.eye(3), np.eye(3)
    for n in range(1, 25):
        term = term @ m / n
        e = e + term
    for _ in range(10):
        e = e @ e
    np.testing.assert_allclose(phi, e[:2, :2], rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(gam, e[:2, 2], rtol=1e-11, atol=1e-14)
    signal = pytest.importorskip("scipy.signal")
    ad, bd, *_ = signal.cont2discrete((a, b.reshape(2, 1), np.eye(2), np.zeros((2, 1))), DT)
    np.testing.assert_allclose(phi, ad, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(gam, bd.ravel(), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("kind", ["ZV", "ZVD", "ZVDD"])
@pytest.mark.parametrize("zeta", [0.0, 0.05])
@pytest.mark.parametrize("signal_name", ["step", "t_curve"])
def test_cancels_the_tuned_mode(kind, zeta, signal_name):
    x = step_input() if signal_name == "step" else t_curve()
    s = make_shaper(kind, F_MODE, zeta)
    ratio, v_sim = measured_v(s, x, F_MODE, zeta)
    assert ratio < 1e-3  # residual after the shaper, vs unshaped residual at the same time
    assert v_sim <= interp_tol(F_MODE)


@pytest.mark.parametrize("kind", ["ZV", "ZVD", "ZVDD"])
def test_cancellation_is_exact_when_impulses_fall_on_ticks(kind):
    """10 Hz undamped at 1 kHz: every impulse on a tick, no interpolation, cancellation to
    rounding."""
    s = make_shaper(kind, 10.0, 0.0)
    delays, weights = fir_taps(s, DT)
    assert delays.tolist() == [0, 50, 100, 150][: len(s.times_s)]
    np.testing.assert_array_equal(weights, s.amplitudes)
    ratio, _ = measured_v(s, t_curve(), 10.0, 0.0)
    assert ratio < 1e-9


@pytest.mark.parametrize("zeta", [0.0, 0.05])
def test_ei_leaves_vtol_at_the_tuned_mode(zeta):
    for vt in (0.05, 0.1):
        s = make_shaper("EI", F_MODE, zeta, ei_vtol=vt)
        _, v_sim = measured_v(s, t_curve(), F_MODE, zeta)
        assert v_sim <= vt + interp_tol(F_MODE)
        assert v_sim == pytest.approx(vt, abs=interp_tol(F_MODE))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("zeta", [0.0, 0.03])
def test_sensitivity_from_simulation_matches_closed_form(kind, zeta):
    s = make_shaper(kind, F_MODE, zeta)
    x = step_input()
    for err in (-0.2, -0.15, -0.1, -0.05, 0.05, 0.1, 0.15, 0.2):
        f = F_MODE * (1 + err)
        _, v_sim = measured_v(s, x, f, zeta)
        assert v_sim == pytest.approx(residual_vibration(s, f, zeta), abs=interp_tol(f))


@pytest.mark.parametrize("zeta", [0.0, 0.03])
def test_zvd_at_20_percent_and_zv_at_minus_10_percent(zeta):
    zv, zvd = make_shaper("ZV", F_MODE, zeta), make_shaper("ZVD", F_MODE, zeta)
    x = t_curve()
    for shaper, err in ((zvd, -0.2), (zvd, 0.2), (zv, -0.1)):
        f = F_MODE * (1 + err)
        _, v_sim = measured_v(shaper, x, f, zeta)
        closed = residual_vibration(shaper, f, zeta)
        assert v_sim == pytest.approx(closed, abs=interp_tol(f))
        if zeta == 0:
            ref = math.cos(math.pi * (1 + err) / 2) ** (2 if shaper is zvd else 1)
            assert closed == pytest.approx(abs(ref), abs=1e-13)


def test_interpolation_error_shrinks_with_the_tick():
    """At 10 kHz the sampled shaper is 100x closer to the closed form."""
    s = make_shaper("ZV", F_MODE, 0.03)
    for err in (-0.1, 0.2):
        f = F_MODE * (1 + err)
        _, v_sim = measured_v(s, step_input(20, 20), f, 0.03, dt=1e-4, settle=3000)
        assert v_sim == pytest.approx(residual_vibration(s, f, 0.03), abs=interp_tol(f, 1e-4))


def test_lsim_cross_check():
    """The same check through scipy.signal.lsim (first-order hold between samples)."""
    signal = pytest.importorskip("scipy.signal")
    sys = lambda f, z: signal.lti([(2 * math.pi * f) ** 2],  # noqa: E731
                                  [1, 2 * z * 2 * math.pi * f, (2 * math.pi * f) ** 2])
    x = t_curve()
    for kind, err, zeta in (("ZVD", -0.2, 0.03), ("ZV", -0.1, 0.03), ("ZVDD", 0.0, 0.05)):
        s = make_shaper(kind, F_MODE, zeta)
        f = F_MODE * (1 + err)
        y_cmd = shape_samples(x, DT, s)
        pad = np.full(600, x[-1])
        u_raw = np.r_[x, np.full(len(y_cmd) - len(x), x[-1]), pad]
        u_shp = np.r_[y_cmd, pad]
        t = np.arange(len(u_raw)) * DT
        _, y_raw, _ = signal.lsim(sys(f, zeta), u_raw, t)
        _, y_shp, _ = signal.lsim(sys(f, zeta), u_shp, t)
        k0 = len(y_cmd) + 1
        a_raw = ring_amplitude(y_raw, x[-1], k0, f, zeta)
        a_shp = ring_amplitude(y_shp, x[-1], k0, f, zeta)
        v_sim = a_shp / a_raw * math.exp(-zeta * 2 * math.pi * f * s.duration_s)
        assert v_sim == pytest.approx(residual_vibration(s, f, zeta), abs=interp_tol(f))


# --------------------------------------------------------------------------------------
# sampled streams


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("freq, zeta, dt", [(18.0, 0.03, 1e-3), (10.0, 0.0, 1e-3),
                                             (14.7, 0.05, 2.5e-4), (7.3, 0.0, 4e-3)])
def test_reaches_goal_exactly_and_stays_monotone(kind, freq, zeta, dt):
    s = make_shaper(kind, freq, zeta)
    m = math.ceil(s.duration_s / dt - 1e-9)
    x = t_curve(dt=dt)
    assert np.all(np.diff(x) >= 0)
    y = shape_samples(x, dt, s)
    assert len(y) == len(x) + m
    assert y[0] == x[0] and y[-1] == x[-1]
    assert np.all(np.diff(y) >= 0) and y.min() >= x.min() and y.max() <= x.max()
    # 2-D: increasing, decreasing, random monotone with plateaus and tiny steps, constant
    rng = np.random.default_rng(7)
    steps = rng.exponential(size=len(x)) * (rng.random(len(x)) < 0.6)
    steps[rng.random(len(x)) < 0.1] = 1e-13
    steps[0] = 0.0
    cols = np.column_stack([x - 0.1, 2.5 - 3 * x, 1e3 + np.cumsum(steps), np.full(len(x), -4.2)])
    y2 = shape_samples(cols, dt, s)
    assert y2.shape == (len(x) + m, 4)
    np.testing.assert_array_equal(y2[0], cols[0])
    np.testing.assert_array_equal(y2[-1], cols[-1])
    d = np.diff(y2, axis=0)
    assert np.all(d[:, 0] >= 0) and np.all(d[:, 1] <= 0) and np.all(d[:, 2] >= 0)
    assert np.all(d[:, 3] == 0)
    assert np.all(y2.min(axis=0) >= cols.min(axis=0)) and np.all(y2.max(axis=0) <= cols.max(axis=0))
    np.testing.assert_array_equal(y2[:, 0], shape_samples(cols[:, 0], dt, s))


def test_monotone_and_exact_under_rounding_stress():
    """Steps of 0 and of 1-2 ulp on large offsets, odd constants at rest: monotone, in range
    and exact at both ends bit for bit (not merely up to rounding)."""
    rng = np.random.default_rng(5)
    for trial in range(12):
        kind = KINDS[trial % 4]
        s = make_shaper(kind, float(rng.uniform(5, 40)), float(rng.uniform(0, 0.1)))
        base = float(rng.choice([0.1, 1e3 + 0.7, -4.2, 123.456]))
        ulp = np.spacing(abs(base) * 2)
        steps = rng.choice([0.0, ulp, 2 * ulp, 1e-9, 1e-3], size=(400, 3))
        x = base + np.cumsum(steps, axis=0) * np.array([1.0, -1.0, 1.0])
        x[:5], x[-5:] = x[5], x[-6]
        y = shape_samples(x, DT, s)
        d = np.diff(y, axis=0)
        assert np.all(d[:, [0, 2]] >= 0) and np.all(d[:, 1] <= 0)
        np.testing.assert_array_equal(y[0], x[0])
        np.testing.assert_array_equal(y[-1], x[-1])
        assert np.all(y >= x.min(axis=0)) and np.all(y <= x.max(axis=0))


@pytest.mark.parametrize("kind", KINDS)
def test_shape_samples_is_the_interpolated_convolution(kind):
    """Against the direct Σ A_i·x(t − t_i) (x linear between ticks: np.interp), for any
    stream, including a non-monotone one, which still stays inside [min(x), max(x)]."""
    s = make_shaper(kind, 17.3, 0.04)
    rng = np.random.default_rng(3)
    x = np.r_[np.zeros(5), rng.normal(size=200).cumsum(), np.full(5, 0.0)]
    x[-5:] = x[-6]
    y = shape_samples(x, DT, s)
    np.testing.assert_allclose(y, direct_shape(x, DT, s), rtol=0, atol=1e-12 * np.abs(x).max())
    assert y.min() >= x.min() and y.max() <= x.max()
    x2 = np.column_stack([x, -2 * x + 1, rng.normal(size=len(x))])
    np.testing.assert_allclose(shape_samples(x2, DT, s), direct_shape(x2, DT, s),
                               rtol=0, atol=1e-11)


def test_fir_taps():
    s = make_shaper("ZVD", F_MODE, 0.03)
    delays, weights = fir_taps(s, DT)
    assert delays[0] == 0 and delays[-1] == math.ceil(s.duration_s / DT)
    assert np.all(np.diff(delays) > 0) and np.all(weights > 0) and weights.sum() == 1.0
    # first moment (mean delay) is preserved by linear interpolation
    assert np.dot(delays, weights) * DT == pytest.approx(np.dot(s.times_s, s.amplitudes),
                                                         rel=1e-13)
    single = Shaper("none", 10.0, 0.0, (0.0,), (1.0,))
    x = t_curve()
    np.testing.assert_array_equal(shape_samples(x, DT, single), x)


@pytest.mark.parametrize("kind", KINDS)
def test_stream_equals_shape_samples(kind):
    rng = np.random.default_rng(11)
    for freq, zeta, dt in ((18.0, 0.03, 1e-3), (10.0, 0.0, 1e-3), (23.1, 0.05, 5e-4)):
        s = make_shaper(kind, freq, zeta)
        x = np.r_[t_curve(dt=dt)[:300], 0.3 + rng.normal(size=100) * 1e-3, np.full(3, 0.25)]
        ref = shape_samples(x, dt, s)
        st = ShaperStream(s, dt, x[0])
        out = push_all(st, x)
        assert all(isinstance(v, float) for v in out.tolist())
        np.testing.assert_array_equal(out, ref)
        x2 = np.column_stack([x, -x, rng.normal(size=len(x)), np.full(len(x), 3.0),
                              x * 1e3, x[::-1]])
        x2[-3:] = x2[-4]  # at rest at the end
        ref2 = shape_samples(x2, dt, s)
        st2 = ShaperStream(s, dt, x2[0])
        out2 = push_all(st2, x2)
        assert out2.shape == ref2.shape
        np.testing.assert_array_equal(out2, ref2)


def test_stream_settled():
    s = make_shaper("ZVD", F_MODE, 0.03)
    st = ShaperStream(s, DT, np.zeros(2))
    m = st.delay_ticks
    assert m == math.ceil(s.duration_s / DT) and st.settled
    y = st.push(np.array([1.0, -1.0]))
    assert not st.settled and y[0] < 1.0
    for k in range(m):
        y = st.push(np.array([1.0, -1.0]))
        assert st.settled == (k == m - 1)
        assert np.array_equal(y, [1.0, -1.0]) == st.settled
    y = st.push(np.array([1.0, -1.0]))
    assert st.settled and np.array_equal(y, [1.0, -1.0])
    st.push(np.array([1.0, -0.5]))
    assert not st.settled
    scalar = ShaperStream(s, DT, 2.0)
    assert scalar.settled and scalar.push(2.0) == 2.0 and isinstance(scalar.push(2.0), float)


# --------------------------------------------------------------------------------------
# errors and purity


@pytest.mark.parametrize("call, name", [
    (lambda: make_shaper("ZV", 0.0), "freq_hz"),
    (lambda: make_shaper("ZV", -3.0), "freq_hz"),
    (lambda: make_shaper("ZV", math.nan), "freq_hz"),
    (lambda: make_shaper("ZV", "fast"), "freq_hz"),
    (lambda: make_shaper("ZV", 18.0, -0.01), "zeta"),
    (lambda: make_shaper("ZV", 18.0, 1.0), "zeta"),
    (lambda: make_shaper("ZV", 18.0, math.inf), "zeta"),
    (lambda: make_shaper("ZX", 18.0), "kind"),
    (lambda: make_shaper(3, 18.0), "kind"),
    (lambda: make_shaper("EI", 18.0, ei_vtol=0.0), "ei_vtol"),
    (lambda: make_shaper("EI", 18.0, ei_vtol=1.0), "ei_vtol"),
    (lambda: make_shaper("EI", 18.0, 0.6, ei_vtol=0.2), "zeta"),
    (lambda: residual_vibration(make_shaper("ZV", 18.0), 0.0, 0.0), "freq_hz"),
    (lambda: residual_vibration(make_shaper("ZV", 18.0), 18.0, 1.5), "zeta"),
    (lambda: sensitivity_curve(make_shaper("ZV", 18.0), [10.0, -1.0], 0.0), "freqs_hz"),
    (lambda: shape_samples(np.zeros(5), 0.0, make_shaper("ZV", 18.0)), "dt"),
    (lambda: shape_samples(np.zeros((2, 2, 2)), 1e-3, make_shaper("ZV", 18.0)), "x"),
    (lambda: shape_samples(np.zeros(0), 1e-3, make_shaper("ZV", 18.0)), "x"),
    (lambda: shape_samples([0.0, math.nan], 1e-3, make_shaper("ZV", 18.0)), "x"),
    (lambda: shape_samples([0.0, 1.0], 1e-3, "ZV"), "shaper"),
    (lambda: ShaperStream(make_shaper("ZV", 18.0), -1e-3, 0.0), "dt"),
    (lambda: ShaperStream(make_shaper("ZV", 18.0), 1e-3, np.zeros((2, 2))), "x0"),
    (lambda: ShaperStream(make_shaper("ZV", 18.0), 1e-3, np.zeros(3)).push(np.zeros(2)), "x"),
    (lambda: ShaperStream(make_shaper("ZV", 18.0), 1e-3, 0.0).push(math.inf), "x"),
    (lambda: Shaper("ZV", 18.0, 0.0, (0.0, 0.01), (0.5, -0.5)), "amplitudes"),
    (lambda: Shaper("ZV", 18.0, 0.0, (0.01, 0.02), (0.5, 0.5)), "times_s"),
    (lambda: Shaper("ZV", 18.0, 0.0, (0.0, 0.01), (0.5, 0.6)), "amplitudes"),
])
def test_errors_name_the_parameter(call, name):
    with pytest.raises(ShaperError, match=name) as info:
        call()
    assert isinstance(info.value, ValueError)


def test_module_is_pure():
    tree = ast.parse(Path(shaping.__file__).read_text())
    imported, project = set(), set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            imported |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            imported.add((node.module or "").split(".")[0])
            if (node.module or "").startswith("controller"):
                project.add(node.module)
    assert not imported & {"time", "threading", "can", "serial", "fmpy", "scipy", "os", "io"}
    assert imported <= {"__future__", "math", "dataclasses", "numpy", "controller"}
    assert project <= {"controller.errors"}  # the error tree: a leaf without dependencies
