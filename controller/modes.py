"""Position-command logic switching: which source feeds the position loop.

Sources: HOLD, HOMING, JOINT, LINEAR, JOG, VELOCITY (external joint-velocity command), STREAM
(the online source, :class:`controller.online.OnlineSource`: its target changes while it runs), EXCITE
(an excitation signal on one joint, :mod:`controller.excitation`). Switching
is bumpless: every new source starts from the current setpoint, at rest (a running source is
first brought to rest). A command arriving while a source runs is handled by its ``policy``:

* ``"queue"`` (default): it waits until the running motion has finished, then starts;
* ``"preempt"``: the running motion is stopped with a jerk-limited stop along its path, then the
  new command starts from where it came to rest.

A command is planned (and validated) as soon as it can start: at once when the switch is
holding — so :class:`~controller.motion.MotionError` reaches the caller before any motion — or,
for a queued command, at the tick it starts; a queued command that fails validation then is
dropped, the switch keeps holding, and the error is reported in :attr:`ModeSwitch.errors`.

Time: :meth:`ModeSwitch.step` is given the task's time ``t`` (s). The active source writes the
setpoint it plans for ``t``: when ``t`` is more than one period after the previous tick (slots
skipped in real time), the setpoints of the skipped slots are passed over, not sent — the same
setpoint a run without skips sends at ``t``. A source starts at the tick after the one it was
switched in (a command accepted at once: at the next :meth:`~ModeSwitch.step`). A stop or a new
velocity given to a running source just before a tick that follows skipped slots applies over
those slots too (the switch learns of the skip only at that tick).
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass
from typing import Callable, Literal

import numpy as np

from controller.motion import MotionError

Policy = Literal["queue", "preempt"]


class Source(enum.Enum):
    HOLD = "hold"
    HOMING = "homing"
    JOINT = "joint"
    LINEAR = "linear"
    JOG = "jog"
    VELOCITY = "velocity"
    STREAM = "stream"  # the online (Ruckig) source; appended, so the codes before it stay
    EXCITE = "excite"  # an excitation on one joint (controller.excitation); appended after STREAM


@dataclass
class _Pending:
    source: Source
    plan: Callable[[np.ndarray], object]  # q_start -> generator
    label: str


class _VelocityFollower:
    """External joint-velocity command: each joint's speed follows the command jerk-limited
    (``a_max`` rad/s², ``j_max`` rad/s³ per joint), clamped at the joint speed limits; it brakes
    (jerk-limited) before a joint limit and on a stop request, and ends when at rest.

    Per joint, with speed error ``e = v_cmd − v`` and acceleration ``a``, the acceleration is
    steered toward the jerk-limited approach curve (the ``a`` from which a ramp to zero at
    ``j_max`` lands on the command), capped at ``a_max``, by at most ``j_max·dt`` per tick: no
    step in speed or acceleration, and an exact landing on the command.
    """

    def __init__(self, q: np.ndarray, dt: float, limits: np.ndarray, vmax: np.ndarray,
                 a_max: np.ndarray, j_max: np.ndarray) -> None:
        self.dt = dt
        self.qd_cmd = np.zeros(6)
        self._q = [float(x) for x in q]
        self._v = [0.0] * 6
        self._a = [0.0] * 6
        self._lo = [float(x) for x in limits[:, 0]]
        self._hi = [float(x) for x in limits[:, 1]]
        self._vmax = [float(x) for x in vmax]
        self._am = [float(x) for x in a_max]
        self._jm = [float(x) for x in j_max]
        self._block_hi = [False] * 6
        self._block_lo = [False] * 6
        self.done = False
        self.stopping = False

    def request_stop(self) -> None:
        self.qd_cmd[:] = 0.0
        self.stopping = True

    def step(self, q_out: np.ndarray, qd_out: np.ndarray, ticks: int = 1) -> bool:
        """Write the setpoint ``ticks`` periods on (the skipped ones passed over); False when done."""
        while ticks > 1:
            if not self.step(q_out, qd_out):
                return False
            ticks -= 1
        # plain floats per joint: for six values, several times cheaper than numpy calls
        dt = self.dt
        sqrt = math.sqrt
        moving = False
        for i in range(6):
            am, jm = self._am[i], self._jm[i]
            v, a, q = self._v[i], self._a[i], self._q[i]
            cmd = self.qd_cmd[i]
            vmax = self._vmax[i]
            target = vmax if cmd > vmax else (-vmax if cmd < -vmax else float(cmd))
            # brake for a joint limit: the jerk-limited stopping distance from the current speed
            # and acceleration (a toward the limit first adds a²/2j of speed), plus two ticks
            speed = abs(v)
            a_on = a if v > 0.0 else -a
            a_on = a_on if a_on > 0.0 else 0.0
            v_eff = speed + a_on * a_on / (2.0 * jm)
            if v_eff * jm >= am * am:
                stop = v_eff * v_eff / (2.0 * am) + v_eff * am / (2.0 * jm)
            else:
                stop = v_eff * sqrt(v_eff / jm)
            stop += speed * (a_on / jm + 2.0 * dt)
            lo, hi = self._lo[i], self._hi[i]
            # latched until the command turns away from that limit (no creeping at it)
            self._block_hi[i] = (self._block_hi[i] or (v > 0.0 and hi - q <= stop)) and cmd > 0.0
            self._block_lo[i] = (self._block_lo[i] or (v < 0.0 and q - lo <= stop)) and cmd < 0.0
            if self._block_hi[i] and target > 0.0:
                target = 0.0
            if self._block_lo[i] and target < 0.0:
                target = 0.0
            # the acceleration x after this tick from which a jerk-limited ramp to a = 0 lands
            # on the command: e − (a + x)·dt/2 − x·|x|/(2·j) = 0, solved per sign; then the
            # jerk and acceleration limits
            c = target - v - 0.5 * a * dt
            x = jm * (sqrt(0.25 * dt * dt + 2.0 * abs(c) / jm) - 0.5 * dt)
            x = x if c > 0.0 else (-x if c < 0.0 else 0.0)
            step = jm * dt
            x = a + step if x > a + step else (a - step if x < a - step else x)
            x = am if x > am else (-am if x < -am else x)
            v_new = v + 0.5 * (a + x) * dt
            # land on the command once within one jerk step (no limit cycle around it)
            if abs(target - v_new) <= 0.5 * step * dt and abs(x) <= step and abs(a) <= step:
                v_new, x = target, 0.0
            q_new = q + 0.5 * (v + v_new) * dt
            q_new = hi if q_new > hi else (lo if q_new < lo else q_new)
            qd_out[i] = (q_new - q) / dt
            q_out[i] = q_new
            self._q[i], self._v[i], self._a[i] = q_new, v_new, x
            moving = moving or v_new != 0.0 or x != 0.0
        if self.stopping and not moving:
            self.done = True
        return not self.done


class ModeSwitch:
    """Feeds ``q_set`` / ``qd_set`` (rad, rad/s) from one source at a time, once per tick."""

    def __init__(self, q_initial: np.ndarray, dt: float, limits: np.ndarray, vmax: np.ndarray,
                 velocity_accel_rad_s2: np.ndarray | None = None,
                 velocity_jerk_rad_s3: np.ndarray | None = None) -> None:
        """``velocity_accel_rad_s2`` / ``velocity_jerk_rad_s3``: limits of the external
        joint-velocity source (default: full speed in 0.25 s, jerk 10x that per second)."""
        self.dt = dt
        vm = np.asarray(vmax, dtype=float)
        self._v_accel = np.asarray(velocity_accel_rad_s2 if velocity_accel_rad_s2 is not None else 4.0 * vm,
                                   dtype=float)
        self._v_jerk = np.asarray(velocity_jerk_rad_s3 if velocity_jerk_rad_s3 is not None
                                  else 10.0 * self._v_accel, dtype=float)
        self.q_set = np.asarray(q_initial, dtype=float).copy()
        self.qd_set = np.zeros(6)
        self.source = Source.HOLD
        self.active = None
        self._queue: deque[_Pending] = deque()
        self._limits = limits
        self._vmax = vmax
        self.errors: list[str] = []
        self.history: list[tuple[int, Source, str]] = []  # (tick, source, label) at each switch
        self.tick = 0  # executed ticks
        self._t_last: float | None = None  # time of the last step (s); None: count one period

    @property
    def idle(self) -> bool:
        return self.active is None and not self._queue

    def command(self, source: Source, plan: Callable[[np.ndarray], object], label: str,
                policy: Policy = "queue", prepared: object | None = None) -> object | None:
        """Submit a motion; returns the generator when it was planned at once (switch idle).

        ``prepared``: a generator planned ahead of time (outside the loop) from the setpoint it
        will start at; used when that is exactly the setpoint at the start, else planned anew.
        """
        if policy not in ("queue", "preempt"):
            raise MotionError(f"policy must be 'queue' or 'preempt', got {policy!r}")
        if prepared is not None:
            build = plan

            def plan(q: np.ndarray) -> object:
                return prepared if np.array_equal(getattr(prepared, "q_start", None), q) else build(q)

        if self.active is None and not self._queue:
            gen = plan(self.q_set.copy())  # raises MotionError to the caller: nothing moves
            self._start(source, gen, label)
            self._t_last = None  # its first setpoint is the next step's, whenever that is
            return gen
        if policy == "preempt":
            self._queue.clear()
            if self.active is not None:
                self.active.request_stop()
        self._queue.append(_Pending(source, plan, label))
        return None

    def velocity(self, qd: np.ndarray, policy: Policy = "preempt") -> None:
        """External joint-velocity command (rad/s, six finite values; clamped at the joint speed
        limits); switches to VELOCITY bumplessly (from rest, jerk-limited)."""
        qd = np.asarray(qd, dtype=float)
        if qd.shape != (6,) or not np.isfinite(qd).all():
            raise MotionError(f"joint-velocity command must be six finite values (rad/s), got {qd.tolist()}")
        if self.source is Source.VELOCITY and self.active is not None and not self.active.stopping:
            self.active.qd_cmd[:] = qd
            return

        def plan(q: np.ndarray) -> _VelocityFollower:
            f = _VelocityFollower(q, self.dt, self._limits, self._vmax, self._v_accel, self._v_jerk)
            f.qd_cmd[:] = qd
            return f

        self.command(Source.VELOCITY, plan, "velocity", policy)

    def stop(self) -> None:
        """Drop queued commands and bring the running source to rest (jerk-limited)."""
        self._queue.clear()
        if self.active is not None:
            self.active.request_stop()

    def abort(self) -> None:
        """Drop the running source and the queue at once, holding the setpoint (drives off)."""
        self._queue.clear()
        if self.active is not None:
            self.active = None
            self.source = Source.HOLD
            self.qd_set[:] = 0.0
            self.history.append((self.tick, Source.HOLD, "aborted"))

    def _start(self, source: Source, gen: object, label: str) -> None:
        self.active = gen
        self.source = source
        self.history.append((self.tick, source, label))

    def step(self, t: float | None = None) -> None:
        """Advance to time ``t`` (s; None: one period on): run the active source, switch to the
        next when it has finished (see the module doc for skipped slots)."""
        ticks = 1
        if t is not None and self._t_last is not None:
            ticks = max(1, int(round((t - self._t_last) / self.dt)))
        self._t_last = t
        if self.active is not None:
            running = self.active.step(self.q_set, self.qd_set, ticks)
            if not running:
                self.active = None
                self.source = Source.HOLD
                self.qd_set[:] = 0.0
                self.history.append((self.tick, Source.HOLD, "done"))
        if self.active is None and self._queue:
            pending = self._queue.popleft()
            try:
                gen = pending.plan(self.q_set.copy())
            except MotionError as exc:
                self.errors.append(f"{pending.label}: {exc}")
                self._queue.clear()
            else:
                self._start(pending.source, gen, pending.label)
        self.tick += 1
