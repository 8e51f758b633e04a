"""Excitation signals added to one joint's position setpoint while the others hold (issue 21).

Pure: no I/O, no clock. A signal is a sequence of offsets ``u[k]`` (rad) sampled at the
controller's period ``dt`` (s): sample ``k`` is the offset of the ``k``-th tick after the
excitation starts, so a run is sample-exact and, for the seeded signals (PRBS), the same for the
same ``seed``. Kinds (:data:`SIGNALS`):

* ``chirp`` — swept sine ``A·sin(φ(t))`` from ``f0_hz`` to ``f1_hz`` over ``duration_s``,
  ``sweep = "linear"`` (``φ = 2π(f0·t + (f1 − f0)·t²/2T)``) or ``"log"``
  (``φ = 2π·f0·T/ln(f1/f0)·((f1/f0)^(t/T) − 1)``);
* ``multisine`` — tones on the grid ``m/period`` (``period_s``, default the whole duration)
  between ``f0_hz`` and ``f1_hz``, Schroeder phases ``φ_m = −π·m(m−1)/M``, scaled to peak ``A``;
* ``step`` — ``A`` for the whole duration (a true step unless ``ramp_s`` is given);
* ``prbs`` — a maximum-length pseudo-random binary sequence ``±A`` (Fibonacci LFSR, register
  seeded by ``seed``), bit time ``0.44/f1_hz`` rounded to whole ticks (−3 dB at ``f1_hz``);
* ``table`` — given offsets (rad): at the period, or at the times ``table_t_s`` (s, from the
  table's start; interpolated linearly onto the period; the file is read by the caller).

Every signal but ``step`` is ramped in and out by a raised-cosine window of ``ramp_s``
(default :data:`DEFAULT_RAMP_S`), so there is no step in the setpoint unless asked
(``ramp_s = 0``); after the last sample one zero sample returns the joint to its pose.
:func:`check_excitation` checks the amplitude and the joint's limits — position (pose ± the
signal), speed and acceleration of the sampled signal (the acceleration against the motor's
peak torque over its own inertia, ``τ_max/(J_m·N)`` on the joint side: a bound no load can
raise) — and the Nyquist frequency, before anything moves; a violation is
:class:`ExcitationError` naming the key.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from controller.checks import integer, number
from controller.errors import UserError

SIGNALS = ("chirp", "multisine", "step", "prbs", "table")
SWEEPS = ("linear", "log")
#: default raised-cosine ramp in and out (s), clipped to a quarter of the duration
DEFAULT_RAMP_S = 0.5
#: the largest excitation amplitude (deg): beyond it this is a move, not an excitation
AMPLITUDE_MAX_DEG = 10.0
#: the longest excitation (s)
DURATION_MAX_S = 600.0


class ExcitationError(UserError):
    """An excitation that cannot run (key, range, joint limit, Nyquist); names the key."""


@dataclass(frozen=True)
class ExcitationSpec:
    """One excitation of joint ``joint`` (1..6). Units in the names; ``table_rad`` for
    ``signal = "table"`` (offsets, rad: at the period, or at the times ``table_t_s``, s)."""

    joint: int
    signal: str = "chirp"
    amplitude_deg: float = 0.3
    f0_hz: float = 1.0
    f1_hz: float = 50.0
    duration_s: float = 5.0
    sweep: str = "linear"
    ramp_s: float | None = None  # None: DEFAULT_RAMP_S (0 for a step)
    period_s: float | None = None  # multisine grid period (None: the duration)
    seed: int = 1
    table_rad: tuple[float, ...] = ()
    table_t_s: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        e = ExcitationError
        integer(self.joint, "joint", 1, 6, error=e)
        if self.signal not in SIGNALS:
            raise e(f"signal must be one of {', '.join(SIGNALS)}, got {self.signal!r}")
        if self.sweep not in SWEEPS:
            raise e(f"sweep must be one of {', '.join(SWEEPS)}, got {self.sweep!r}")
        number(self.amplitude_deg, "amplitude_deg", 0.0, AMPLITUDE_MAX_DEG, "deg", lo_open=True, error=e)
        integer(self.seed, "seed", 1, 2**31 - 1, error=e)
        if self.signal == "table":
            if len(self.table_rad) < 2 or not all(math.isfinite(x) for x in self.table_rad):
                raise e("table: needs at least 2 finite offsets")
            t = self.table_t_s
            if t and (len(t) != len(self.table_rad) or not all(math.isfinite(x) for x in t)
                      or t[0] != 0.0 or any(b <= a for a, b in zip(t, t[1:]))):
                raise e("table: the times must start at 0, increase and be one per offset")
            return
        number(self.duration_s, "duration_s", 0.0, DURATION_MAX_S, "s", lo_open=True, error=e)
        if self.signal in ("chirp", "multisine", "prbs"):
            number(self.f1_hz, "f1_hz", 0.0, 1e6, "Hz", lo_open=True, error=e)
        if self.signal in ("chirp", "multisine"):
            number(self.f0_hz, "f0_hz", 0.0, self.f1_hz, "Hz", lo_open=True, error=e)
            if self.f0_hz >= self.f1_hz:
                raise e(f"f0_hz must be below f1_hz ({self.f1_hz:g} Hz), got {self.f0_hz!r}")
        if self.ramp_s is not None:
            number(self.ramp_s, "ramp_s", 0.0, 0.5 * self.duration_s, "s", error=e)
        if self.period_s is not None:
            number(self.period_s, "period_s", 0.0, self.duration_s, "s", lo_open=True, error=e)

    @property
    def index(self) -> int:
        """The joint's index 0..5."""
        return self.joint - 1

    @property
    def highest_hz(self) -> float:
        """The highest frequency the signal is meant to carry (Hz)."""
        return 0.0 if self.signal in ("step", "table") else float(self.f1_hz)


def _window(n: int, ramp: int) -> np.ndarray:
    w = np.ones(n)
    if ramp > 0:
        r = 0.5 - 0.5 * np.cos(np.pi * np.arange(ramp) / ramp)
        w[:ramp] = r
        w[n - ramp:] = r[::-1]
    return w


def _prbs(nbits: int, seed: int) -> np.ndarray:
    """A maximum-length ±1 sequence of ``nbits`` bits (LFSR taps for orders 5..20)."""
    taps = {5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4), 9: (9, 5), 10: (10, 7), 11: (11, 9),
            12: (12, 11, 10, 4), 13: (13, 12, 11, 8), 14: (14, 13, 12, 2), 15: (15, 14), 16: (16, 15, 13, 4),
            17: (17, 14), 18: (18, 11), 19: (19, 18, 17, 14), 20: (20, 17)}
    order = min(20, max(5, int(math.ceil(math.log2(nbits + 1)))))
    state = (seed % (2**order - 1)) + 1  # never the all-zero register
    out = np.empty(nbits)
    for k in range(nbits):
        bit = 0
        for t in taps[order]:
            bit ^= (state >> (t - 1)) & 1
        out[k] = 1.0 if state & 1 else -1.0
        state = (state >> 1) | (bit << (order - 1))
    return out


def excitation_samples(spec: ExcitationSpec, dt: float) -> np.ndarray:
    """The offsets ``u[k]`` (rad) at period ``dt`` (s), ramps applied, one zero sample appended."""
    a = math.radians(spec.amplitude_deg)
    if spec.signal == "table":
        u = np.asarray(spec.table_rad, dtype=float)
        if spec.table_t_s:
            u = np.interp(np.arange(0.0, spec.table_t_s[-1] + 0.5 * dt, dt), spec.table_t_s, u)
        ramp_s = 0.0 if spec.ramp_s is None else spec.ramp_s
        return np.append(u * _window(u.size, int(round(ramp_s / dt))), 0.0)
    n = int(round(spec.duration_s / dt))
    if n < 2:
        raise ExcitationError(f"duration_s: {spec.duration_s:g} s is less than two periods of {dt:g} s")
    t = np.arange(n) * dt
    T = n * dt
    if spec.signal == "chirp":
        f0, f1 = spec.f0_hz, spec.f1_hz
        if spec.sweep == "linear":
            phase = 2 * np.pi * (f0 * t + 0.5 * (f1 - f0) * t * t / T)
        else:
            k = f1 / f0
            phase = 2 * np.pi * f0 * T / math.log(k) * (np.power(k, t / T) - 1.0)
        u = a * np.sin(phase)
    elif spec.signal == "multisine":
        period = spec.period_s or T
        p = max(2, int(round(period / dt)))
        df = 1.0 / (p * dt)
        m = np.arange(int(math.ceil(spec.f0_hz / df - 1e-9)), int(math.floor(spec.f1_hz / df + 1e-9)) + 1)
        m = m[m > 0]
        if m.size == 0:
            raise ExcitationError(f"f0_hz/f1_hz: no tone of the {df:g} Hz grid (period_s) lies in "
                                  f"[{spec.f0_hz:g}, {spec.f1_hz:g}] Hz")
        idx = np.arange(1, m.size + 1)
        phases = -np.pi * idx * (idx - 1) / m.size
        k = np.arange(p)
        one = np.sum(np.cos(2 * np.pi * np.outer(m, k) / p + phases[:, None]), axis=0)
        one *= a / np.max(np.abs(one))
        u = np.resize(one, n)
    elif spec.signal == "step":
        u = np.full(n, a)
    else:  # prbs
        bit = max(1, int(round(0.44 / (spec.f1_hz * dt))))
        bits = _prbs(int(math.ceil(n / bit)), spec.seed)
        u = a * np.repeat(bits, bit)[:n]
    ramp_s = (0.0 if spec.signal == "step" else min(DEFAULT_RAMP_S, 0.25 * T)) if spec.ramp_s is None else spec.ramp_s
    return np.append(u * _window(n, int(round(ramp_s / dt))), 0.0)


def acceleration_bound(robot) -> np.ndarray | None:
    """Per joint, the highest joint acceleration its motor can give at all (rad/s²): peak torque
    over the rotor's own inertia, ``τ_max/(J_m·N)``; None without a ``[dynamics]`` table."""
    dyn = robot.dynamics
    if dyn is None:
        return None
    return np.asarray(dyn.motor_torque_limit_Nm) / (np.asarray(dyn.motor_inertia_kgm2)
                                                    * np.asarray(robot.reducer_ratio))


def check_excitation(spec: ExcitationSpec, robot, dt: float, q_base: Sequence[float] | None = None,
                     samples: np.ndarray | None = None) -> np.ndarray:
    """The samples of ``spec`` after every check (limits of ``robot``, period ``dt`` s); with
    ``q_base`` (rad, the pose it starts at) also the position limits. Raises
    :class:`ExcitationError` naming the key."""
    e = ExcitationError
    j = spec.index
    nyq = 0.5 / dt
    if spec.highest_hz >= nyq:
        raise e(f"f1_hz: {spec.highest_hz:g} Hz is not below the Nyquist frequency {nyq:g} Hz of the "
                f"{dt * 1e3:g} ms period")
    u = excitation_samples(spec, dt) if samples is None else samples
    key = "table" if spec.signal == "table" else "amplitude_deg"
    speed = np.abs(np.diff(u)) / dt
    vmax = float(robot.max_joint_speed[j])
    if speed.size and speed.max() > vmax:
        raise e(f"{key}: joint {spec.joint} would reach {math.degrees(speed.max()):.1f} deg/s, above its "
                f"speed limit {math.degrees(vmax):.1f} deg/s (lower the amplitude or f1_hz, or ramp it)")
    amax = acceleration_bound(robot)
    if amax is not None and u.size > 2:
        acc = np.abs(np.diff(u, 2)) / (dt * dt)
        if acc.max() > amax[j]:
            raise e(f"{key}: joint {spec.joint} would need {acc.max():.1f} rad/s^2, more than its motor can "
                    f"give ({amax[j]:.1f} rad/s^2 = torque limit / (motor inertia x ratio))")
    if q_base is not None:
        q = float(q_base[j])
        lo, hi = robot.joint_limits[j]
        top, bottom = q + float(u.max()), q + float(u.min())
        if top > hi or bottom < lo:
            past, lim, side = (top, hi, "upper") if top > hi else (bottom, lo, "lower")
            raise e(f"{key}: joint {spec.joint} would reach {math.degrees(past):.3f} deg, past its {side} "
                    f"limit {math.degrees(lim):.3f} deg")
    return u


class ExcitationSource:
    """A motion source for :class:`controller.modes.ModeSwitch`: holds the pose ``q_start``
    (rad) and adds ``u[k]`` to one joint at the ``k``-th tick. ``excitation_rad`` (6,) is the
    offset now (recorded as ``jointN.excitation_rad``). A stop fades the offset out over
    ``fade`` ticks (raised cosine), then ends at the pose."""

    def __init__(self, q_start: Sequence[float], joint_index: int, samples: np.ndarray, dt: float,
                 fade_ticks: int = 100) -> None:
        self.q_start = np.asarray(q_start, dtype=float).copy()
        self.goal = self.q_start
        self.j = int(joint_index)
        self.u = np.asarray(samples, dtype=float)
        self.dt = dt
        self.k = 0
        self.excitation_rad = np.zeros(6)
        self._fade = max(1, int(fade_ticks))
        self._stop_at: int | None = None
        self._stop_u = 0.0

    def request_stop(self) -> None:
        if self._stop_at is None:
            self._stop_at = self.k
            self._stop_u = float(self.u[min(self.k, self.u.size - 1)]) if self.k else 0.0

    def _value(self, k: int) -> float:
        if self._stop_at is not None:
            i = k - self._stop_at
            return 0.0 if i >= self._fade else self._stop_u * (0.5 + 0.5 * math.cos(math.pi * i / self._fade))
        return float(self.u[k]) if k < self.u.size else 0.0

    @property
    def done(self) -> bool:
        end = self.u.size if self._stop_at is None else min(self.u.size, self._stop_at + self._fade + 1)
        return self.k >= end

    def step(self, q_out: np.ndarray, qd_out: np.ndarray, ticks: int = 1) -> bool:
        """Write the setpoint ``ticks`` periods on (skipped samples passed over); False when done."""
        self.k += ticks - 1
        k = self.k
        v = self._value(k)
        q_out[:] = self.q_start
        q_out[self.j] += v
        qd_out[:] = 0.0
        qd_out[self.j] = 0.5 * (self._value(k + 1) - self._value(k - 1)) / self.dt if k > 0 else \
            (self._value(1) - v) / self.dt
        self.excitation_rad[self.j] = v
        self.k += 1
        return not self.done
