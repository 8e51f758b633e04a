"""Tests for controller.profiles: time-optimal monotone T-curve and S-curve profiles.

The S-curve durations are checked against Ruckig (independent C++ time-optimal planner);
the T-curve against an independent bisection on the peak velocity.  All random inputs are
seeded; a failure prints a reproducer ``SCurve(distance=..., ...)``.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from controller.profiles import (
    S_CASES,
    S_PHASE_NAMES,
    T_CASES,
    ProfileError,
    SCurve,
    SCurveStop,
    SPhase,
    TCurve,
    TPhase,
    s_stop,
)

try:
    import ruckig
except ImportError:  # pragma: no cover - ruckig is in the test extra
    ruckig = None

needs_ruckig = pytest.mark.skipif(ruckig is None, reason="ruckig not installed")

REL = 1e-9  # contract tolerance (relative)


# ------------------------------------------------------------------ independent helpers
def t_change(dv: float, am: float, jm: float) -> float:
    """Min time of a velocity change dv >= 0 with zero end accelerations (own formula)."""
    if dv * jm >= am * am:
        return dv / am + am / jm
    return 2.0 * math.sqrt(dv / jm)


def s_direct_and_stop(v0: float, v1: float, am: float, jm: float) -> tuple[float, float]:
    """Distances of the direct change v0->v1 and of v0->0->v1."""
    return (0.5 * (v0 + v1) * t_change(abs(v1 - v0), am, jm),
            0.5 * v0 * t_change(v0, am, jm) + 0.5 * v1 * t_change(v1, am, jm))


def integrate_phases(phases, v0: float) -> tuple[float, float, float, float, float, float]:
    """Integrate a phase table exactly: (s, v, a, v_min, v_max, |a|_max) along the motion.

    Works for both SPhase (jerk) and TPhase (acceleration) tables; v0 in the world frame.
    """
    s, v, a = 0.0, v0, 0.0
    vmin = vmax = v0
    amax = 0.0
    for ph in phases:
        T = ph.duration
        assert T >= 0.0
        if isinstance(ph, TPhase):
            a = ph.acceleration
            j = 0.0
        else:
            j = ph.jerk
        if T > 0.0:
            amax = max(amax, abs(a), abs(a + j * T))
            if j != 0.0:  # interior velocity extremum where a(t) = 0
                tau = -a / j
                if 0.0 < tau < T:
                    ve = v + a * tau + 0.5 * j * tau * tau
                    vmin, vmax = min(vmin, ve), max(vmax, ve)
        s += T * (v + T * (0.5 * a + T * j / 6.0))
        v += T * (a + 0.5 * T * j)
        a += T * j
        vmin, vmax = min(vmin, v), max(vmax, v)
        if isinstance(ph, TPhase):
            a = 0.0
    return s, v, a, vmin, vmax, amax


def random_s_inputs(seed: int, n: int) -> list[tuple[float, float, float, float, float, float]]:
    """Seeded (distance, v_max, a_max, j_max, v0, v1) covering every regime.

    Distances: just above the shortest feasible one (relative excess 1e-5..1e2), inside the
    dip band (between via-rest and direct distances), or log-uniform (often infeasible).
    """
    rng = np.random.default_rng(seed)
    vm = 10 ** rng.uniform(-1.3, 1.3, n)
    am = 10 ** rng.uniform(-1.3, 1.7, n)
    jm = 10 ** rng.uniform(-1.0, 3.0, n)

    def speeds() -> np.ndarray:
        kind = rng.random(n)
        return np.where(kind < 0.2, 0.0, np.where(kind < 0.35, vm, vm * rng.random(n)))

    v0, v1 = speeds(), speeds()
    mode = rng.random(n)
    u = rng.random(n)
    excess = 10 ** rng.uniform(-5.0, 2.0, n)
    absd = 10 ** rng.uniform(-3.0, 2.0, n)
    out = []
    for i in range(n):
        a, b, A, Jm = float(v0[i]), float(v1[i]), float(am[i]), float(jm[i])
        fd, fs = s_direct_and_stop(a, b, A, Jm)
        dmin = min(fd, fs)
        if mode[i] < 0.15 and fs < fd:
            D = fs + (fd - fs) * (0.001 + 0.998 * u[i])
        elif mode[i] < 0.6 and dmin > 0.0:
            D = dmin * (1.0 + excess[i])
        else:
            D = float(absd[i])
        out.append((D, float(vm[i]), A, Jm, a, b))
    return out


def ruckig_solver():
    otg = ruckig.Ruckig(1)
    inp = ruckig.InputParameter(1)
    traj = ruckig.Trajectory(1)
    inp.current_position = [0.0]
    inp.current_acceleration = [0.0]
    inp.target_acceleration = [0.0]

    def solve(D, vm, am, jm, v0, v1, min_velocity=None):
        """(duration, min velocity over the trajectory) or None if Ruckig fails."""
        inp.target_position = [D]
        inp.current_velocity = [v0]
        inp.target_velocity = [v1]
        inp.max_velocity = [vm]
        inp.max_acceleration = [am]
        inp.max_jerk = [jm]
        inp.min_velocity = [-vm if min_velocity is None else min_velocity]
        try:
            res = otg.calculate(inp, traj)
        except Exception:  # RuckigError: no solution found
            return None
        if res not in (ruckig.Result.Working, ruckig.Result.Finished):
            return None
        p = traj.profiles[0][0]
        ts, vs, accs, js = p.t, p.v, p.a, p.j
        vmin = min(vs)
        for k in range(7):
            if ts[k] > 0.0 and js[k] != 0.0:
                tau = -accs[k] / js[k]
                if 0.0 < tau < ts[k]:
                    vmin = min(vmin, vs[k] + accs[k] * tau + 0.5 * js[k] * tau * tau)
        return traj.duration, vmin, p.p[-1]

    return solve


# ------------------------------------------------------------------ S-curve: random bulk
# 100 000 seeded cases: the same 13 of the 17 S-curve cases as 200 000 (each >= 800 times), the
# dips (~1 500) and the refusals (~19 000) above the bounds asserted below; the other four cases
# and each case from chosen inputs: test_each_scurve_case (CASE_INPUTS)
N_BULK = 100_000


@pytest.mark.slow  # N_BULK seeded cases
@needs_ruckig
def test_scurve_random_bulk_against_ruckig():
    solve = ruckig_solver()
    fails: list[str] = []
    n_feasible = n_compared = n_nonmono = n_rk_fail = n_infeasible = n_dip = 0
    max_rel = 0.0
    cases: set[str] = set()
    for D, vm, am, jm, v0, v1 in random_s_inputs(12345, N_BULK):
        rep = (f"SCurve(distance={D!r}, v_max={vm!r}, a_max={am!r}, j_max={jm!r}, "
               f"v0={v0!r}, v1={v1!r})")
        fd, fs = s_direct_and_stop(v0, v1, am, jm)
        dmin = min(fd, fs)
        try:
            p = SCurve(D, vm, am, jm, v0, v1)
        except ProfileError as e:
            n_infeasible += 1
            if D >= dmin * (1.0 + 1e-12):
                fails.append(f"refused a feasible move: {rep}: {e}")
            m = re.search(r"shortest feasible distance is ([0-9.eE+-]+)", str(e))
            if not m or abs(float(m.group(1)) - dmin) > 1e-12 * dmin:
                fails.append(f"bad message {e!s} (expected dmin {dmin!r}): {rep}")
            continue
        n_feasible += 1
        if D < dmin * (1.0 - 1e-9):
            fails.append(f"accepted an infeasible move (dmin={dmin!r}): {rep}")
            continue
        cases.add(p.case)
        # endpoints (sampled) and the phase table (integrated independently)
        s, v, a, j = p.sample(p.duration)
        if abs(s - D) > REL * D or abs(v - v1) > REL * vm or a != 0.0:
            fails.append(f"end state {(s, v, a)} != {(D, v1, 0.0)}: {rep}")
        si, vi, ai, vlo, vhi, amx = integrate_phases(p.phases, v0)
        tsum = sum(ph.duration for ph in p.phases)
        if (abs(si - D) > REL * max(D, vm * p.duration) or abs(vi - v1) > REL * vm
                or abs(ai) > REL * am or abs(tsum - p.duration) > REL * p.duration):
            fails.append(f"phase table integrates to {(si, vi, ai, tsum)}: {rep}")
        if vlo < -REL * vm or vhi > vm * (1 + REL) or amx > am * (1 + REL):
            fails.append(f"limits/monotonicity violated v in [{vlo}, {vhi}], |a| <= {amx}: {rep}")
        if any(abs(ph.jerk) > jm * (1 + 1e-12) for ph in p.phases):
            fails.append(f"jerk limit violated: {rep}")
        if abs(p.peak_velocity - vhi) > REL * vm:
            fails.append(f"peak_velocity {p.peak_velocity} != {vhi}: {rep}")
        n_dip += p.phases[0].jerk < 0.0
        # Ruckig (allows velocity reversal): equal wherever its optimum is monotone.
        if D == 0.0:
            continue  # Ruckig does not return the zero-length solution for v0 = v1 > 0
        r = solve(D, vm, am, jm, v0, v1)
        if r is None:
            n_rk_fail += 1
            continue
        rd, rvmin, _ = r
        rel = abs(p.duration - rd) / rd
        if rvmin >= -1e-12 * vm:
            n_compared += 1
            max_rel = max(max_rel, rel)
            if rel > REL:
                fails.append(f"duration {p.duration!r} != Ruckig {rd!r} (rel {rel:.2e}): {rep}")
        else:
            n_nonmono += 1
            if p.duration < rd * (1 - REL):
                fails.append(f"faster than Ruckig's unconstrained optimum {rd!r}: {rep}")
    print(f"\nS bulk: feasible {n_feasible}, infeasible {n_infeasible}, dips {n_dip}, "
          f"compared {n_compared} (max rel diff {max_rel:.2e}), Ruckig non-monotone "
          f"{n_nonmono}, Ruckig failures {n_rk_fail}, cases {sorted(cases)}")
    assert not fails, f"{len(fails)} failures, first:\n" + "\n".join(fails[:10])
    assert n_compared > 0.9 * n_feasible > 0
    assert n_rk_fail < 1e-3 * n_feasible  # Ruckig's own numerical failures stay rare
    assert n_dip > 1000 and n_infeasible > 1000


@needs_ruckig
def test_scurve_infeasible_agrees_with_monotone_ruckig():
    """Where we refuse clearly, Ruckig with min_velocity = 0 finds no exact monotone profile."""
    solve = ruckig_solver()
    fails = []
    n = 0
    for D, vm, am, jm, v0, v1 in random_s_inputs(777, 20_000):
        dmin = min(s_direct_and_stop(v0, v1, am, jm))
        if not D < dmin * (1 - 1e-4) or dmin - D < 1e-6:
            continue
        with pytest.raises(ProfileError):
            SCurve(D, vm, am, jm, v0, v1)
        n += 1
        r = solve(D, vm, am, jm, v0, v1, min_velocity=0.0)
        # Ruckig accepts ~1e-8 absolute end-position error; demand an exact hit here.
        if r is not None and r[1] >= -1e-12 and abs(r[2] - D) <= 1e-12 * D:
            fails.append(f"Ruckig found a monotone profile ({r}): SCurve(distance={D!r}, "
                         f"v_max={vm!r}, a_max={am!r}, j_max={jm!r}, v0={v0!r}, v1={v1!r})")
    assert n > 1000
    assert not fails, "\n".join(fails[:10])


def test_scurve_dense_sampling_continuity_and_limits():
    """Dense array sampling: v >= 0, limits, a continuous (Lipschitz by j_max), s monotone."""
    fails = []
    grid = np.linspace(0.0, 1.0, 513)
    for D, vm, am, jm, v0, v1 in random_s_inputs(99, 4000):
        try:
            p = SCurve(D, vm, am, jm, v0, v1)
        except ProfileError:
            continue
        rep = repr(p)
        knots = np.cumsum([0.0] + [ph.duration for ph in p.phases])
        t = np.sort(np.concatenate([grid * p.duration, knots, knots * (1 - 1e-12)]))
        s, v, a, j = p.sample(t)
        dt = np.diff(t) + 1e-15 * p.duration  # + rounding of the sample times themselves
        if (v < -REL * vm).any() or (np.abs(v) > vm * (1 + REL)).any():
            fails.append(f"velocity out of [0, v_max]: {rep}")
        if (np.abs(a) > am * (1 + REL)).any() or (np.abs(j) > jm * (1 + 1e-12)).any():
            fails.append(f"a/j limit: {rep}")
        if (np.abs(np.diff(a)) > jm * dt * (1 + 1e-6) + 1e-12 * am).any():
            fails.append(f"acceleration discontinuous: {rep}")
        if (np.abs(np.diff(v)) > am * dt * (1 + 1e-6) + 1e-12 * vm).any():
            fails.append(f"velocity discontinuous: {rep}")
        if (np.diff(s) < -1e-12 * max(D, 1e-300)).any():
            fails.append(f"position not monotone: {rep}")
        # scalar path agrees with the array path
        for tk in (0.0, 0.37 * p.duration, 0.81 * p.duration, p.duration):
            sc = p.sample(float(tk))
            ar = p.sample(np.array([tk]))
            if any(abs(x - y[0]) > 1e-12 * (1 + abs(x)) for x, y in zip(sc, ar)):
                fails.append(f"scalar/array mismatch at {tk}: {rep}")
    assert not fails, "\n".join(fails[:10])


# ------------------------------------------------------------------ T-curve: random bulk
@pytest.mark.slow  # 200 000 seeded cases
def test_tcurve_random_bulk_against_bisection():
    n = 200_000
    rng = np.random.default_rng(4242)
    vm = 10 ** rng.uniform(-1.3, 1.3, n)
    am = 10 ** rng.uniform(-1.3, 1.7, n)
    kind0, kind1 = rng.random(n), rng.random(n)
    v0 = np.where(kind0 < 0.2, 0.0, np.where(kind0 < 0.35, vm, vm * rng.random(n)))
    v1 = np.where(kind1 < 0.2, 0.0, np.where(kind1 < 0.35, vm, vm * rng.random(n)))
    dmin = np.abs(v1 ** 2 - v0 ** 2) / (2 * am)
    D = np.where((rng.random(n) < 0.5) & (dmin > 0), dmin * (1 + 10 ** rng.uniform(-6, 2, n)),
                 10 ** rng.uniform(-3, 2, n))
    # independent answer: bisection on the peak velocity vp in [max(v0, v1), v_max]
    lo, hi = np.maximum(v0, v1), vm.copy()

    def dist(vp):
        return (2 * vp ** 2 - v0 ** 2 - v1 ** 2) / (2 * am)

    cruise = dist(hi) <= D
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        over = dist(mid) > D
        hi = np.where(over, mid, hi)
        lo = np.where(over, lo, mid)
    vp = np.where(cruise, vm, 0.5 * (lo + hi))
    t_ref = (2 * vp - v0 - v1) / am + np.where(cruise, (D - dist(vm)) / vm, 0.0)
    feasible = D >= dmin * (1 - 1e-12)
    fails = []
    durations = np.full(n, np.nan)
    for i in range(n):
        args = (float(D[i]), float(vm[i]), float(am[i]), float(v0[i]), float(v1[i]))
        try:
            p = TCurve(*args)
        except ProfileError as e:
            if feasible[i] or "shortest feasible distance" not in str(e):
                fails.append(f"unexpected {e}: TCurve{args}")
            continue
        if not feasible[i]:
            fails.append(f"accepted infeasible TCurve{args}")
            continue
        durations[i] = p.duration
        s, v, a, _ = p.sample(p.duration)
        if abs(s - args[0]) > REL * args[0] or abs(v - args[4]) > REL * args[1]:
            fails.append(f"end state ({s}, {v}): TCurve{args}")
        si, vi, _, vlo, vhi, amx = integrate_phases(p.phases, args[3])
        if (abs(si - args[0]) > REL * max(args[0], args[1] * p.duration)
                or abs(vi - args[4]) > REL * args[1] or vlo < -REL * args[1]
                or vhi > args[1] * (1 + REL) or amx > args[2] * (1 + REL)):
            fails.append(f"phase table/limits: TCurve{args}")
    ok = feasible & np.isfinite(durations)
    rel = np.abs(durations[ok] - t_ref[ok]) / t_ref[ok]
    bad = np.flatnonzero(ok)[rel > REL]
    for i in bad[:10]:
        fails.append(f"duration {durations[i]!r} != {float(t_ref[i])!r}: TCurve("
                     + ", ".join(repr(float(x[i])) for x in (D, vm, am, v0, v1)) + ")")
    print(f"\nT bulk: feasible {ok.sum()}, max rel diff {rel.max():.2e}")
    assert not fails, "\n".join(fails[:10])
    assert ok.sum() > 0.5 * n


def test_tcurve_dense_sampling():
    rng = np.random.default_rng(5)
    for _ in range(300):
        vm, am = 10 ** rng.uniform(-1, 1, 2)
        v0, v1 = vm * rng.random(2)
        D = TCurve.min_distance(v0, v1, vm, am) * (1 + 10 ** rng.uniform(-3, 2))
        p = TCurve(D, vm, am, v0, v1)
        t = np.linspace(0, p.duration, 1001)
        s, v, a, j = p.sample(t)
        assert (v >= -1e-12).all() and (v <= vm * (1 + REL)).all()
        assert (np.abs(a) <= am).all() and (j == 0).all()
        assert (np.abs(np.diff(v)) <= am * np.diff(t) * (1 + 1e-6) + 1e-12).all()
        assert np.all(np.diff(s) >= -1e-12)


# ------------------------------------------------------------------ the 17 S-curve cases
# a_max = j_max = 1 (a_max reached iff a velocity change exceeds a_max²/j_max = 1).
CASE_INPUTS = {
    # case: (distance, v_max, v0, v1)  (distance None = SCurve.min_distance)
    "0V0": (3.0, 2.0, 2.0, 2.0),
    "JV0": (10.0, 0.5, 0.0, 0.5),
    "AV0": (100.0, 4.0, 0.0, 4.0),
    "0VJ": (10.0, 0.5, 0.5, 0.0),
    "0VA": (100.0, 4.0, 4.0, 0.0),
    "JVJ": (10.0, 0.5, 0.0, 0.0),
    "JVA": (100.0, 4.0, 3.5, 0.0),
    "AVJ": (100.0, 4.0, 0.0, 3.5),
    "AVA": (100.0, 4.0, 0.0, 0.0),
    "J-0": (None, 4.0, 0.0, 0.5),
    "A-0": (None, 4.0, 0.0, 3.0),
    "0-J": (None, 4.0, 0.5, 0.0),
    "0-A": (None, 4.0, 3.0, 0.0),
    "J-J": (0.1, 4.0, 0.0, 0.0),
    "J-A": (5.0, 4.0, 2.5, 0.0),
    "A-J": (5.0, 4.0, 0.0, 2.5),
    "A-A": (12.0, 10.0, 0.0, 0.0),
}


def test_case_table_is_17():
    assert len(S_CASES) == 17 and set(S_CASES) == set(CASE_INPUTS)
    assert len(T_CASES) == 8 and len(set(T_CASES)) == 8


@pytest.mark.parametrize("case", S_CASES)
def test_each_scurve_case(case):
    D, vm, v0, v1 = CASE_INPUTS[case]
    if D is None:
        D = SCurve.min_distance(v0, v1, vm, 1.0, 1.0)
    p = SCurve(D, vm, 1.0, 1.0, v0, v1)
    assert p.case == case
    ph = p.phases
    assert [x.name for x in ph] == list(S_PHASE_NAMES) and all(isinstance(x, SPhase) for x in ph)
    has = {k: ph[k].duration > 0 for k in range(7)}
    assert has[0] == (case[0] != "0") and has[2] == has[0]
    assert has[1] == (case[0] == "A")
    assert has[3] == (case[1] == "V" and D > 0)
    assert has[4] == (case[2] != "0") and has[6] == has[4]
    assert has[5] == (case[2] == "A")
    s, v, a, _ = p.sample(p.duration)
    assert s == pytest.approx(D, rel=1e-12) and v == pytest.approx(v1, abs=1e-12) and a == 0.0
    if case[1] == "V":
        assert p.peak_velocity == vm


def test_zero_length_is_case_0V0():
    p = SCurve(0.0, 1.0, 1.0, 1.0)
    assert p.case == "0V0" and p.duration == 0.0 and p.peak_velocity == 0.0
    assert p.sample(0.0) == (0.0, 0.0, 0.0, 0.0) and p.sample(5.0) == (0.0, 0.0, 0.0, 0.0)
    s, v, a, j = p.sample(np.linspace(-1, 1, 5))
    assert not (s.any() or v.any() or a.any() or j.any())
    assert TCurve(0.0, 1.0, 1.0).case == "none" and TCurve(0.0, 1.0, 1.0).duration == 0.0
    moving = SCurve(0.0, 2.0, 1.0, 1.0, 1.5, 1.5)  # zero length at speed 1.5
    assert moving.duration == 0.0 and moving.sample(0.0) == (0.0, 1.5, 0.0, 0.0)


# Dips: distance shorter than the direct change v0 -> v1 (but not than v0 -> 0 -> v1).
DIP_INPUTS = [  # (case, distance, v0, v1) with v_max = 10, a_max = j_max = 1
    ("J-J", 0.75, 0.1, 0.8),
    ("J-A", 1.53, 0.1, 1.3),
    ("A-J", 7.907, 3.5, 0.1),
]


@pytest.mark.parametrize("case,D,v0,v1", DIP_INPUTS)
def test_dip_cases(case, D, v0, v1):
    fd, fs = s_direct_and_stop(v0, v1, 1.0, 1.0)
    assert fs < D < fd
    p = SCurve(D, 10.0, 1.0, 1.0, v0, v1)
    assert p.case == case
    assert p.phases[0].jerk < 0 < p.phases[4].jerk  # decelerate first, then accelerate
    t = np.linspace(0, p.duration, 2001)
    _, v, _, _ = p.sample(t)
    assert 0.0 <= v.min() < min(v0, v1)
    assert p.peak_velocity == max(v0, v1)
    if ruckig is not None:
        rd, rvmin, _ = ruckig_solver()(D, 10.0, 1.0, 1.0, v0, v1)
        assert rvmin >= 0.0 and p.duration == pytest.approx(rd, rel=REL)


def test_dip_to_rest_is_the_shortest_distance():
    v0, v1 = 0.01, 1.0
    fd, fs = s_direct_and_stop(v0, v1, 10.0, 1.0)
    assert fs < fd
    assert SCurve.min_distance(v0, v1, 2.0, 10.0, 1.0) == pytest.approx(fs, rel=1e-15)
    p = SCurve(fs, 2.0, 10.0, 1.0, v0, v1)
    assert p.case == "J-J" and p.sample(p.phases[0].duration * 2)[1] == pytest.approx(0, abs=1e-12)
    with pytest.raises(ProfileError):
        SCurve(fs * (1 - 1e-6), 2.0, 10.0, 1.0, v0, v1)


def test_boundary_direct_change_is_the_analytic_minimum():
    """At distance = direct change, duration = the minimum time of that velocity change."""
    for v0, v1, am, jm in [(0.0, 0.5, 1.0, 1.0), (3.0, 0.0, 1.0, 1.0), (0.3, 2.2, 0.7, 3.0)]:
        fd, fs = s_direct_and_stop(v0, v1, am, jm)
        p = SCurve(fd, 10.0, am, jm, v0, v1)
        assert p.duration == pytest.approx(t_change(abs(v1 - v0), am, jm), rel=1e-14)
        # rounding of a caller's distance just below the bound is snapped onto it
        q = SCurve(fd * (1 - 1e-13), 10.0, am, jm, v0, v1)
        assert q.case == p.case and q.duration == pytest.approx(p.duration, rel=1e-12)


# ------------------------------------------------------------------ paper eqs. 11-16
@pytest.mark.parametrize("vm,am", [(1.0, 1.0), (0.4, 2.5), (3.0, 0.5)])
def test_paper_tcurve_cruise_condition_and_triangular_peak(vm, am):
    s_star = vm * vm / am
    assert TCurve(s_star * 1.001, vm, am).case == "acc-cruise-dec"
    tri = TCurve(s_star * 0.999, vm, am)
    assert tri.case == "acc-dec"
    assert tri.peak_velocity == pytest.approx(math.sqrt(s_star * 0.999 * am), rel=1e-14)
    edge = TCurve(s_star, vm, am)  # s = vm²/am: the peak just reaches vm, cruise of 0 s
    assert edge.peak_velocity == pytest.approx(vm, rel=1e-14)
    assert edge.phases[1].duration == pytest.approx(0.0, abs=1e-12)
    assert edge.duration == pytest.approx(2 * vm / am, rel=1e-14)


@pytest.mark.parametrize("vm,am,J", [(1.0, 1.0, 4.0), (2.0, 1.0, 1.0), (0.5, 2.0, 2.0),
                                     (3.0, 2.0, 10.0)])
def test_paper_scurve_conditions(vm, am, J):
    const_acc = vm / am - am / J > 0  # constant-acceleration phase exists
    if const_acc:
        s_cruise = vm * (vm / am + am / J)
    else:  # a_max not reached: the jerk-only threshold 2 vm sqrt(vm/J)
        s_cruise = 2 * vm * math.sqrt(vm / J)
    long = SCurve(s_cruise * 1.001, vm, am, J)
    assert long.case == ("AVA" if const_acc else "JVJ")
    if const_acc:
        assert long.phases[0].duration == pytest.approx(am / J, rel=1e-14)  # t1 = am/J
        assert long.phases[1].duration == pytest.approx(vm / am - am / J, rel=1e-12)
    short = SCurve(s_cruise * 0.999, vm, am, J)
    assert short.phases[3].duration == 0.0 and short.peak_velocity < vm
    edge = SCurve(s_cruise, vm, am, J)
    assert edge.peak_velocity == pytest.approx(vm, rel=1e-12)
    assert edge.phases[3].duration == pytest.approx(0.0, abs=1e-12 * edge.duration)
    # symmetric rest-to-rest profile
    ph = edge.phases
    for k in range(3):
        assert ph[k].duration == pytest.approx(ph[6 - k].duration, rel=1e-12)


def test_paper_scurve_short_move_neither_limit_reached():
    """Rest to rest, short: peak velocity from J·t³ = s/2 ... exact, no a_max shrinking."""
    vm, am, J, s = 1.0, 1.0, 1.0, 0.2
    p = SCurve(s, vm, am, J)
    tj = (s / (2 * J)) ** (1 / 3)
    assert p.case == "J-J"
    assert p.duration == pytest.approx(4 * tj, rel=1e-14)
    assert p.peak_velocity == pytest.approx(J * tj * tj, rel=1e-14)


# ------------------------------------------------------------------ errors
@pytest.mark.parametrize("kwargs,name", [
    (dict(distance=math.nan), "distance"),
    (dict(distance=math.inf), "distance"),
    (dict(distance="x"), "distance"),
    (dict(v_max=0.0), "v_max"),
    (dict(v_max=-1.0), "v_max"),
    (dict(v_max=math.inf), "v_max"),
    (dict(v_max=math.nan), "v_max"),
    (dict(a_max=0.0), "a_max"),
    (dict(a_max=math.nan), "a_max"),
    (dict(a_max=-math.inf), "a_max"),
    (dict(j_max=0.0), "j_max"),
    (dict(j_max=math.inf), "j_max"),
    (dict(j_max=None), "j_max"),
    (dict(v0=-0.1), "v0"),
    (dict(v0=1.1), "v0"),
    (dict(v0=math.nan), "v0"),
    (dict(v1=-0.1), "v1"),
    (dict(v1=2.0), "v1"),
    (dict(v1=math.inf), "v1"),
])
def test_bad_parameters_named(kwargs, name):
    args = dict(distance=1.0, v_max=1.0, a_max=1.0, j_max=1.0, v0=0.0, v1=0.0)
    args.update(kwargs)
    with pytest.raises(ProfileError, match=rf"^{name} "):
        SCurve(**args)
    if name != "j_max":
        del args["j_max"]
        with pytest.raises(ProfileError, match=rf"^{name} "):
            TCurve(**args)
    assert issubclass(ProfileError, ValueError)


def test_infeasible_message_gives_shortest_distance():
    dmin = SCurve.min_distance(1.0, 0.0, 1.0, 1.0, 1.0)  # braking 1 m/s -> 0: 1 m
    assert dmin == pytest.approx(1.0, rel=1e-15)
    with pytest.raises(ProfileError, match=r"shortest feasible distance is 1\.0") as e:
        SCurve(0.5, 1.0, 1.0, 1.0, v0=1.0)
    assert "reversal" in str(e.value)
    td = TCurve.min_distance(2.0, 1.0, 2.0, 1.5)
    assert td == pytest.approx(1.0, rel=1e-15)
    with pytest.raises(ProfileError, match=r"shortest feasible distance is 1\.0"):
        TCurve(0.9, 2.0, 1.5, v0=2.0, v1=1.0)
    with pytest.raises(ProfileError, match="shortest feasible distance"):
        SCurve(-0.5, 1.0, 1.0, 1.0, v0=1.0)  # mirrored
    TCurve(td, 2.0, 1.5, 2.0, 1.0)  # exactly the bound is feasible
    SCurve(dmin, 1.0, 1.0, 1.0, 1.0)


# ------------------------------------------------------------------ mirror, sampling API
@pytest.mark.parametrize("make", [
    lambda d: SCurve(d, 2.0, 1.5, 3.0, 0.4, 0.9),
    lambda d: SCurve(d / 20, 2.0, 1.5, 3.0, 0.0, 0.0),
    lambda d: TCurve(d, 2.0, 1.5, 0.4, 0.9),
])
def test_negative_distance_mirrors_exactly(make):
    pos, neg = make(3.0), make(-3.0)
    assert neg.duration == pos.duration and neg.case == pos.case
    assert neg.distance == -pos.distance and neg.peak_velocity == pos.peak_velocity
    t = np.linspace(-0.5, pos.duration + 0.5, 777)
    for x, y in zip(pos.sample(t), neg.sample(t)):
        assert np.array_equal(-x, y)
    for x, y in zip(pos.sample(0.3), neg.sample(0.3)):
        assert -x == y
    for a, b in zip(pos.phases, neg.phases):
        assert a.duration == b.duration
        if isinstance(a, SPhase):
            assert b.jerk == -a.jerk
        else:
            assert b.acceleration == -a.acceleration


def test_sample_types_shapes_and_clipping():
    p = SCurve(2.0, 1.0, 2.0, 5.0, 0.3, 0.1)
    out = p.sample(0.5)
    assert len(out) == 4 and all(type(x) is float for x in out)
    assert p.sample(np.float64(0.5)) == out and p.sample(np.array(0.5)) == out
    assert all(type(x) is float for x in p.sample(np.array(0.5)))
    arr = p.sample(np.full((3, 4), 0.5))
    assert all(isinstance(x, np.ndarray) and x.shape == (3, 4) for x in arr)
    assert all(np.all(x == y) for x, y in zip(arr, out))
    lst = p.sample([0.5, 0.5])
    assert lst[0].shape == (2,)
    assert p.sample(-1.0) == p.sample(0.0)
    assert p.sample(p.duration + 1.0) == p.sample(p.duration) == (2.0, 0.1, 0.0, 0.0)
    s0, v0, a0, j0 = p.sample(0.0)
    assert (s0, v0, a0) == (0.0, 0.3, 0.0) and j0 == p.phases[0].jerk
    assert all(math.isnan(x) for x in p.sample(math.nan))
    assert p.distance == 2.0 and p.v_max == 1.0 and p.a_max == 2.0 and p.j_max == 5.0
    assert p.v0 == 0.3 and p.v1 == 0.1
    assert repr(p) == "SCurve(distance=2.0, v_max=1.0, a_max=2.0, j_max=5.0, v0=0.3, v1=0.1)"
    assert eval(repr(p)).duration == p.duration  # reproducer round-trips
    tp = TCurve(2.0, 1.0, 2.0, 0.3, 0.1)
    assert all(type(x) is float for x in tp.sample(0.5))
    assert tp.sample(tp.duration) == (2.0, 0.1, 0.0, 0.0)
    assert [x.name for x in tp.phases] == ["accel", "cruise", "decel"]


def test_profiles_are_read_only():
    p = SCurve(1.0, 1.0, 1.0, 1.0)
    with pytest.raises(AttributeError):
        p.duration = 3.0  # type: ignore[misc]
    with pytest.raises(AttributeError):
        p.phases[0].duration = 3.0  # type: ignore[misc]


def test_tcurve_cases():
    assert TCurve(10.0, 1.0, 1.0).case == "acc-cruise-dec"
    assert TCurve(0.5, 1.0, 1.0).case == "acc-dec"
    assert TCurve(5.0, 1.0, 1.0, 0.0, 1.0).case == "acc-cruise"
    assert TCurve(5.0, 1.0, 1.0, 1.0, 0.0).case == "cruise-dec"
    assert TCurve(0.5, 1.0, 1.0, 0.0, 1.0).case == "acc"
    assert TCurve(0.5, 1.0, 1.0, 1.0, 0.0).case == "dec"
    assert TCurve(5.0, 1.0, 1.0, 1.0, 1.0).case == "cruise"
    assert TCurve(0.0, 1.0, 1.0, 0.5, 0.5).case == "none"


def test_module_is_pure():
    import controller.profiles as mod

    src = open(mod.__file__, encoding="utf-8").read()
    for banned in ("time", "threading", "can", "serial", "fmpy"):
        assert not re.search(rf"^\s*(import|from)\s+{banned}\b", src, re.M), banned


# ------------------------------------------------------------------ stopping profile
def test_s_stop_basic_and_mirrored():
    st = s_stop(2.0, 0.5, 1.0, 2.0)
    assert isinstance(st, SCurveStop)
    s, v, a, j = st.sample(st.duration)
    assert (v, a) == (0.0, 0.0) and s == st.distance > 0
    t = np.linspace(0, st.duration, 4001)
    ss, vv, aa, jj = st.sample(t)
    assert vv.min() >= -1e-12 and np.abs(aa).max() <= 1.0 + 1e-12 and np.abs(jj).max() <= 2.0
    assert np.abs(np.diff(aa)).max() <= 2.0 * np.diff(t).max() * (1 + 1e-9)
    assert ss[0] == 0.0 and vv[0] == 2.0 and aa[0] == 0.5
    neg = s_stop(-2.0, -0.5, 1.0, 2.0)
    assert neg.duration == st.duration and neg.distance == -st.distance
    assert sum(ph.duration for ph in st.phases) == pytest.approx(st.duration, rel=1e-15)
    z = s_stop(0.0, 0.0, 1.0, 1.0)
    assert z.duration == 0.0 and z.distance == 0.0
    with pytest.raises(ProfileError, match="crosses zero"):
        s_stop(0.1, -1.0, 1.0, 1.0)  # braking too hard to end without reversal
    with pytest.raises(ProfileError, match="^a0"):
        s_stop(1.0, 2.0, 1.0, 1.0)


@needs_ruckig
def test_s_stop_matches_ruckig_velocity_interface():
    otg, inp, traj = ruckig.Ruckig(1), ruckig.InputParameter(1), ruckig.Trajectory(1)
    inp.control_interface = ruckig.ControlInterface.Velocity
    rng = np.random.default_rng(8)
    n = 0
    for _ in range(3000):
        am, J = 10 ** rng.uniform(-1, 1), 10 ** rng.uniform(-1, 2)
        v0, a0 = rng.uniform(-5, 5), am * rng.uniform(-1, 1)
        try:
            st = s_stop(v0, a0, am, J)
        except ProfileError:
            assert v0 * a0 < 0 and abs(v0) < a0 * a0 / (2 * J)
            continue
        inp.current_velocity, inp.current_acceleration = [v0], [a0]
        inp.target_velocity, inp.target_acceleration = [0.0], [0.0]
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [1e3], [am], [J]
        otg.calculate(inp, traj)
        assert st.duration == pytest.approx(traj.duration, rel=REL), repr(st)
        assert st.distance == pytest.approx(traj.at_time(traj.duration)[0][0], rel=REL, abs=1e-12)
        n += 1
    assert n > 2000
