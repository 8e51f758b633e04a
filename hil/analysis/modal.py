"""Modes from FRFs: a least-squares fit of a modal model (LSCF poles, LSFD residues, then a
nonlinear least-squares refinement of the whole model).

Model, for outputs ``o`` over the band (``s = j·2π·f``)::

    H_o(s) = Σ_r [ R_or/(s − λ_r) + conj(R_or)/(s − conj(λ_r)) ] + c0_o + c1_o·s + c2_o·s²

with poles ``λ_r = −ζ_r·ω_r + j·ω_r·sqrt(1 − ζ_r²)`` shared by every output (one system) and
complex residues ``R_or`` (how strongly output ``o`` sees mode ``r``); the polynomial takes up
modes and dynamics outside the band (and the rigid-body ``s²`` of a setpoint → acceleration FRF).

1. **LSCF** (least-squares complex frequency domain; Guillaume, Verboven et al. 2003): a common
   denominator with real coefficients in ``z = exp(s·Ts)`` (``Ts = 1/(2·f_hi)``), linearised
   ``B_o(z) − H_o·A(z) ≈ 0`` and solved in the least-squares sense per model order;
   the poles of orders 2·n_modes … ``max_order`` are kept when they are *stable* (within 1 % in
   frequency and 10 % in damping of a pole of the order below, 0 < ζ < 0.5) and grouped; the
   groups seen at most orders are the modes.
2. **LSFD**: given the poles, the residues and the polynomial are linear: one complex
   least-squares solve per output.
3. **Refinement**: ``scipy.optimize.least_squares`` on (f_r, ζ_r) with the residues solved
   linearly inside (variable projection), the residual ``w·(H − model)`` weighted by the
   coherence, normalised per output.

Why not sdypy-EMA (installed): its LSCF and LSFD are the same methods, but pole selection is
interactive (a stabilisation chart GUI) or needs the natural frequencies given in advance
(``select_closest_poles``), and importing it pulls matplotlib's GUI backends, pyuff and tqdm into
a headless bench process. The tests check this module against analytic systems instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from controller.errors import UserError


class ModalError(UserError):
    """A modal fit that cannot be made (band, order, no mode found)."""


@dataclass(frozen=True)
class Mode:
    """One mode: natural frequency (Hz), damping ratio, and the magnitude of its residue per
    output (how strongly each output sees it, same order as the FRF's outputs)."""

    f_hz: float
    zeta: float
    residue_abs: tuple[float, ...] = ()

    @property
    def pole(self) -> complex:
        w = 2 * math.pi * self.f_hz
        return complex(-self.zeta * w, w * math.sqrt(max(0.0, 1 - self.zeta ** 2)))


def _pole(f_hz: float, zeta: float) -> complex:
    return Mode(f_hz, zeta).pole


def lscf_poles(f_hz: np.ndarray, h: np.ndarray, order: int, weight: np.ndarray | None = None) -> np.ndarray:
    """Continuous poles (rad/s) of an LSCF common-denominator fit of ``order`` to ``h`` ((m, nf))."""
    h = np.atleast_2d(h)
    ts = 1.0 / (2.0 * f_hz[-1])
    z = np.exp(1j * 2 * np.pi * f_hz * ts)
    X = np.power(z[:, None], np.arange(order + 1)[None, :])  # (nf, n+1)
    w = np.ones_like(h.real) if weight is None else np.atleast_2d(weight)
    M = np.zeros((order + 1, order + 1))
    for o in range(h.shape[0]):
        Xw = X * w[o][:, None]
        Y = -Xw * h[o][:, None]
        R = np.real(Xw.conj().T @ Xw)
        S = np.real(Xw.conj().T @ Y)
        T = np.real(Y.conj().T @ Y)
        M += T - S.T @ np.linalg.solve(R, S)
    a = np.ones(order + 1)
    a[:order] = np.linalg.solve(M[:order, :order], -M[:order, order])
    roots = np.roots(a[::-1])
    return np.log(roots.astype(complex)) / ts


def _basis(s: np.ndarray, poles: np.ndarray) -> np.ndarray:
    cols = []
    for lam in poles:
        cols += [1.0 / (s - lam), 1.0 / (s - np.conj(lam))]
    cols += [np.ones_like(s), s, s * s]
    return np.column_stack(cols)


def lsfd(f_hz: np.ndarray, h: np.ndarray, poles: np.ndarray, weight: np.ndarray | None = None
         ) -> tuple[np.ndarray, np.ndarray]:
    """Residues ``(m, n_poles)`` and the fitted model ``(m, nf)`` for given poles (rad/s)."""
    h = np.atleast_2d(h)
    s = 1j * 2 * np.pi * f_hz
    s_n = s / (2 * np.pi * f_hz[-1])  # the polynomial on a scaled variable: conditioning
    A = _basis(s, poles)
    A[:, -2:] = np.column_stack([s_n, s_n * s_n])
    w = np.ones_like(h.real) if weight is None else np.atleast_2d(weight)
    res = np.zeros((h.shape[0], len(poles)), dtype=complex)
    model = np.zeros_like(h, dtype=complex)
    for o in range(h.shape[0]):
        coef, *_ = np.linalg.lstsq(A * w[o][:, None], h[o] * w[o], rcond=None)
        res[o] = coef[0:2 * len(poles):2]
        model[o] = A @ coef
    return res, model


def _stable_groups(f_hz: np.ndarray, h: np.ndarray, w: np.ndarray, max_order: int, f_lo: float, f_hi: float,
                   tol_f: float = 0.01, tol_z: float = 0.10) -> list[tuple[float, float, int]]:
    """(f, ζ, count) of pole groups stable across the orders of the stabilisation diagram."""
    prev: list[tuple[float, float]] = []
    stable: list[tuple[float, float]] = []
    for order in range(4, max_order + 1, 2):
        try:
            lam = lscf_poles(f_hz, h, order, w)
        except np.linalg.LinAlgError:
            continue
        cur = []
        for p in lam:
            if p.imag <= 0 or not np.isfinite(p):
                continue
            f = abs(p) / (2 * np.pi)
            z = -p.real / abs(p)
            if f_lo <= f <= f_hi and 0.0 < z < 0.5:
                cur.append((f, z))
        for f, z in cur:
            if any(abs(f - pf) <= tol_f * f and abs(z - pz) <= tol_z * z for pf, pz in prev):
                stable.append((f, z))
        prev = cur
    stable.sort()
    groups: list[list[tuple[float, float]]] = []
    for f, z in stable:
        if groups and abs(f - np.median([g[0] for g in groups[-1]])) <= tol_f * f:
            groups[-1].append((f, z))
        else:
            groups.append([(f, z)])
    return [(float(np.median([g[0] for g in grp])), float(np.median([g[1] for g in grp])), len(grp))
            for grp in groups]


def fit_modes(f_hz: np.ndarray, h: np.ndarray, f_lo: float, f_hi: float, *, coherence: np.ndarray | None = None,
              n_modes: int | None = None, max_order: int = 40, min_share: float = 0.25) -> list[Mode]:
    """Modes of the FRFs ``h`` ((m, nf) or (nf,)) in ``[f_lo, f_hi]`` Hz (see the module doc).

    ``n_modes``: how many to keep (the groups stable at most orders; None: every group stable in
    at least ``min_share`` of the orders). ``coherence`` weights the fit (None: 1)."""
    h = np.atleast_2d(np.asarray(h, dtype=complex))
    m = (f_hz >= f_lo) & (f_hz <= f_hi)
    if m.sum() < 10:
        raise ModalError(f"the band [{f_lo:g}, {f_hi:g}] Hz holds {int(m.sum())} FRF bins: too few to fit modes")
    f, hb = f_hz[m], h[:, m]
    coh = np.ones_like(hb.real) if coherence is None else np.atleast_2d(coherence)[:, m]
    scale = np.sqrt(np.mean(np.abs(hb) ** 2, axis=1, keepdims=True))
    scale[scale == 0] = 1.0
    hn = hb / scale
    w = np.sqrt(coh)
    edge = 0.03 * (f_hi - f_lo)  # poles at the band's edges fit what lies outside it
    groups = [g for g in _stable_groups(f, hn, w, max_order, f_lo, f_hi) if f_lo + edge < g[0] < f_hi - edge]
    n_orders = len(range(4, max_order + 1, 2))
    if n_modes is None:
        groups = [g for g in groups if g[2] >= min_share * n_orders]
    else:
        groups = sorted(groups, key=lambda g: -g[2])[:n_modes]
    if not groups:
        raise ModalError(f"no stable mode found in [{f_lo:g}, {f_hi:g}] Hz")
    groups.sort()
    x0 = np.array([v for g in groups for v in (math.log(g[0]), math.log(g[1]))])
    def poles_of(x: np.ndarray) -> np.ndarray:
        return np.array([_pole(math.exp(x[2 * i]), math.exp(x[2 * i + 1])) for i in range(len(groups))])

    def residual(x: np.ndarray) -> np.ndarray:
        _, model = lsfd(f, hn, poles_of(x), w)
        r = (hn - model) * w
        return np.concatenate([r.real.ravel(), r.imag.ravel()])

    sol = least_squares(residual, x0, method="lm", x_scale=1.0)
    poles = poles_of(sol.x)
    res, _ = lsfd(f, hn, poles, w)
    res = res * scale
    modes = sorted((Mode(math.exp(sol.x[2 * i]), math.exp(sol.x[2 * i + 1]),
                         tuple(float(abs(r)) for r in res[:, i])) for i in range(len(groups))),
                   key=lambda md: md.f_hz)
    out: list[Mode] = []
    for md in modes:  # two groups that refined onto one pole are one mode; keep physical ones
        if not (f_lo <= md.f_hz <= f_hi and 0.0 < md.zeta < 0.3):
            continue
        if out and abs(md.f_hz - out[-1].f_hz) <= 0.01 * md.f_hz:
            if max(md.residue_abs) > max(out[-1].residue_abs):
                out[-1] = md
            continue
        out.append(md)
    return out


def modal_model(f_hz: np.ndarray, h: np.ndarray, modes: list[Mode], coherence: np.ndarray | None = None
                ) -> np.ndarray:
    """The fitted model of ``h`` over ``f_hz`` with the modes' poles (residues by LSFD)."""
    h = np.atleast_2d(h)
    w = None if coherence is None else np.sqrt(np.atleast_2d(coherence))
    _, model = lsfd(f_hz, h, np.array([md.pole for md in modes]), w)
    return model
