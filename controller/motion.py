"""Motion generators: one joint setpoint (rad) and velocity (rad/s) per tick ``dt`` (s).

Every generator is planned and validated before it starts: the whole path is sampled at every
tick (reachable, within joint limits and joint speed limits, away from singularities); a bad
path is refused with :class:`MotionError` naming the first bad point, so a move never fails
half-way. Path moves (:class:`JointMove`, :class:`LinearMove`, :class:`Homing` — a joint
move — planned by :func:`joint_move`, :func:`linear_move`, :func:`homing`) move a path
parameter ``s`` from 0 to 1 with a T- or S-curve; their setpoints are precomputed at plan time
(the per-tick cost is an array lookup). A jerk-limited stop along the path is available at any
tick (:meth:`PathMove.request_stop`).

Every generator's ``step(q_out, qd_out, ticks=1)`` writes the setpoint ``ticks`` periods after
the previous one: more than 1 after slots skipped in real time, whose setpoints are passed over
(a path move indexes its precomputed arrays; the others advance through them), so the setpoint
is the one planned for that time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Literal, Sequence

import numpy as np

from controller.checks import positive
from controller.kinematics import IkStatus, fk, ik, pose_error
from controller.profiles import ProfileError, SCurve, SCurveStop, TCurve, s_stop
from controller.robot import Robot
from controller.shaping import Shaper, shape_samples
from controller.errors import UserError

ProfileKind = Literal["T", "S"]

#: the longest move planned ahead (s): beyond it the per-tick plan would take unbounded memory
MAX_MOVE_S = 300.0
#: the most ticks one move is planned for (its setpoint arrays: 2 × 6 floats per tick)
MAX_PLAN_TICKS = 1_000_000
#: jog speed limits (m/s along an axis, rad/s about one): a faster jog is refused, not clamped
JOG_MAX_SPEED_M_S = 2.0
JOG_MAX_SPEED_RAD_S = math.pi
#: upper bounds of the Cartesian limits (m/s, m/s², m/s³, rad/s, rad/s², rad/s³)
CARTESIAN_LIMIT_MAX = {"v_max": 10.0, "a_max": 1000.0, "j_max": 1e5, "w_max": 100.0, "alpha_max": 1e5,
                       "jerk_rot_max": 1e7}
_LIMIT_UNITS = {"v_max": "m/s", "a_max": "m/s^2", "j_max": "m/s^3", "w_max": "rad/s", "alpha_max": "rad/s^2",
                "jerk_rot_max": "rad/s^3"}


class MotionError(UserError):
    """A motion that cannot be executed safely; the message names the first bad point."""


@dataclass(frozen=True)
class CartesianLimits:
    """Limits along a Cartesian path: translation (m/s, m/s², m/s³), rotation (rad/s, ...)."""

    v_max: float = 0.5
    a_max: float = 2.0
    j_max: float = 40.0
    w_max: float = 1.5
    alpha_max: float = 6.0
    jerk_rot_max: float = 120.0

    def __post_init__(self) -> None:
        for name, hi in CARTESIAN_LIMIT_MAX.items():
            positive(getattr(self, name), f"limit '{name}'", hi, _LIMIT_UNITS[name], error=MotionError)


def _profile(kind: ProfileKind, v: float, a: float, j: float):
    """Unit-distance profile of the path parameter s with limits v (1/s), a (1/s²), j (1/s³)."""
    if kind == "T":
        return TCurve(1.0, v, a)
    if kind == "S":
        return SCurve(1.0, v, a, j)
    raise MotionError(f"profile must be 'T' or 'S', got {kind!r}")


def _stop(v0: float, a0: float, a_max: float, j_max: float) -> SCurveStop | None:
    """Jerk-limited stop from (v0, a0); None when the state already brakes harder than a
    jerk-limited stop could undo (its own planned continuation is then the stop)."""
    try:
        return s_stop(v0, a0, a_max, j_max)
    except ProfileError:
        return None


class PathMove:
    """A path ``q(s)``, s in [0, 1], timed by a unit profile; setpoints precomputed per tick."""

    def __init__(self, name: str, robot: Robot, dt: float, profile, path: Callable[[float, np.ndarray], np.ndarray],
                 q_start: np.ndarray, limits_s: tuple[float, float], describe: Callable[[float], str],
                 shaper: Shaper | None = None) -> None:
        self.name = name
        self.robot = robot
        self.dt = dt
        self.q_start = np.array(q_start, dtype=float)  # the setpoint it was planned from
        self.profile = profile
        self.shaper = shaper
        self._path = path
        self._a_s, self._j_s = limits_s
        self._describe = describe
        total = profile.duration + (shaper.duration_s if shaper is not None else 0.0)
        if not total <= MAX_MOVE_S or not total / dt <= MAX_PLAN_TICKS:
            raise MotionError(f"{name}: the move would last {total:.4g} s ({total / dt:.4g} ticks of {dt:g} s), "
                              f"more than the {MAX_MOVE_S:g} s / {MAX_PLAN_TICKS} ticks a move is planned for "
                              "(raise the speed, acceleration or jerk limits, or split the move)")
        n = max(1, int(math.ceil(profile.duration / dt - 1e-9)))
        t = np.minimum(np.arange(n + 1) * dt, profile.duration)
        s, sd, sdd, _ = profile.sample(t)
        state = np.column_stack([s, sd, sdd]).astype(float)
        state[-1] = (1.0, 0.0, 0.0)
        if shaper is not None:
            # the shaper is linear: shaping s, its speed and acceleration alike keeps them consistent
            state = shape_samples(state, dt, shaper)
            n = len(state) - 1
        self._state = state  # path parameter, speed (1/s), acceleration (1/s²) per tick
        s = state[:, 0]
        self.s = s
        self.q = np.empty((n + 1, 6))
        prev = np.asarray(q_start, dtype=float)
        for k in range(n + 1):
            prev = path(float(s[k]), prev)
            if prev is None:
                raise MotionError(f"{name}: {self._bad_point(k, 'unreachable or singular')}")
            self.q[k] = prev
        self.qd = np.gradient(self.q, dt, axis=0) if n >= 2 else np.zeros_like(self.q)
        self.qd[0] = 0.0
        self.qd[-1] = 0.0
        self._validate()
        self.k = 0
        self._stop: SCurveStop | None = None
        self._stop_k0 = 0
        self._stop_s0 = 0.0
        self._q_prev = self.q[0].copy()
        self.done = False

    @property
    def duration(self) -> float:
        """Duration of the move (s), the shaper's delay included."""
        return (len(self.q) - 1) * self.dt if self.shaper is not None else self.profile.duration

    @property
    def goal(self) -> np.ndarray:
        return self.q[-1]

    def _bad_point(self, k: int, why: str) -> str:
        return f"at tick {k} (t = {k * self.dt:.3f} s, s = {self.s[k]:.4f}, {self._describe(self.s[k])}): {why}"

    def _validate(self) -> None:
        lim = self.robot.joint_limits
        vmax = self.robot.max_joint_speed
        for k in range(len(self.q)):
            q = self.q[k]
            bad = np.nonzero((q < lim[:, 0] - 1e-12) | (q > lim[:, 1] + 1e-12))[0]
            if bad.size:
                i = int(bad[0])
                raise MotionError(f"{self.name}: {self._bad_point(k, f'joint {i + 1} at {math.degrees(q[i]):.2f} deg is outside its limits')}")
        steps = np.abs(np.diff(self.q, axis=0)) / self.dt
        over = steps > vmax * (1 + 1e-9)
        if over.any():
            k, i = map(int, np.argwhere(over)[0])
            raise MotionError(f"{self.name}: {self._bad_point(k + 1, f'joint {i + 1} speed {steps[k, i]:.3f} rad/s exceeds its limit {vmax[i]:.3f} rad/s (slow the move down)')}")

    def request_stop(self) -> None:
        """Begin a jerk-limited stop along the path at the next tick (no-op when done)."""
        if self.done or self._stop is not None:
            return
        s, v, a = self._state[min(self.k, len(self._state) - 1)]
        ramp = _stop(float(v), float(a), self._a_s, self._j_s)
        if ramp is None or float(s) + ramp.distance >= 1.0:
            return  # the planned continuation already stops at least as soon
        self._stop = ramp
        self._stop_k0 = self.k
        self._stop_s0 = float(s)

    @property
    def stopping(self) -> bool:
        return self._stop is not None

    def step(self, q_out: np.ndarray, qd_out: np.ndarray, ticks: int = 1) -> bool:
        """Write the setpoint planned ``ticks`` periods after the previous one (1: this tick's);
        returns False once the move has finished (holding the end)."""
        if ticks > 1:
            if self._stop is None:
                self.k += ticks - 1  # the plan is indexed by time: skipped slots are passed over
            else:
                for _ in range(ticks - 1):
                    if not self.step(q_out, qd_out):
                        return False
        if self._stop is None:
            k = min(self.k, len(self.q) - 1)
            q_out[:] = self.q[k]
            qd_out[:] = self.qd[k]
            self.done = k >= len(self.q) - 1
        else:
            t = (self.k - self._stop_k0) * self.dt
            ds = self._stop.sample(t)[0]
            q = self._path(self._stop_s0 + ds, self._q_prev)
            if q is None:  # cannot happen for s inside the validated range; hold to be safe
                q = self._q_prev
            qd_out[:] = (q - self._q_prev) / self.dt if self.k > self._stop_k0 else self.qd[self._stop_k0]
            q_out[:] = q
            self.done = t >= self._stop.duration
            if self.done:
                qd_out[:] = 0.0
        self._q_prev[:] = q_out
        self.k += 1
        return not self.done


def _check_dt(dt: float) -> None:
    if not (math.isfinite(dt) and dt > 0):
        raise MotionError(f"tick dt must be > 0, got {dt!r}")


class JointMove(PathMove):
    """A planned synchronised joint-space move (made by :func:`joint_move`)."""


class Homing(JointMove):
    """A planned joint move to the robot file's home pose (made by :func:`homing`)."""


class LinearMove(PathMove):
    """A planned Cartesian straight line with orientation interpolation (made by :func:`linear_move`)."""


def joint_move(robot: Robot, q_start: Sequence[float], q_goal: Sequence[float], dt: float,
               profile: ProfileKind = "S", speed_scale: float = 0.5, accel_rad_s2: float | Sequence[float] | None = None,
               jerk_rad_s3: float | Sequence[float] | None = None, shaper: Shaper | None = None) -> JointMove:
    """Synchronised joint-space move: all joints start and finish together on a straight joint line.

    Each joint's limits are ``speed_scale·max_joint_speed``, ``accel_rad_s2``, ``jerk_rad_s3``
    (None: the robot file's ``max_joint_accel`` / ``max_joint_jerk``); one unit profile with the
    tightest scaled limits times the common path parameter.
    """
    return _joint_move(JointMove, "joint move", robot, q_start, q_goal, dt, profile, speed_scale,
                       accel_rad_s2, jerk_rad_s3, shaper)


def _joint_move(kind: type[JointMove], name: str, robot: Robot, q_start: Sequence[float],
                q_goal: Sequence[float], dt: float, profile: ProfileKind, speed_scale: float,
                accel_rad_s2: float | Sequence[float] | None, jerk_rad_s3: float | Sequence[float] | None,
                shaper: Shaper | None) -> JointMove:
    _check_dt(dt)
    qa = np.asarray(q_start, dtype=float)
    qb = np.asarray(q_goal, dtype=float)
    if qb.shape != (6,) or not np.all(np.isfinite(qb)):
        raise MotionError(f"joint goal must be 6 finite angles, got {q_goal!r}")
    if not 0 < speed_scale <= 1:
        raise MotionError(f"speed_scale must be within (0, 1], got {speed_scale}")
    lim = robot.joint_limits
    bad = np.nonzero((qb < lim[:, 0]) | (qb > lim[:, 1]))[0]
    if bad.size:
        i = int(bad[0])
        raise MotionError(f"joint goal: joint {i + 1} at {math.degrees(qb[i]):.2f} deg is outside "
                          f"[{math.degrees(lim[i, 0]):.1f}, {math.degrees(lim[i, 1]):.1f}] deg")
    dq = qb - qa
    span = np.abs(dq)
    amax = np.broadcast_to(np.asarray(robot.max_joint_accel if accel_rad_s2 is None else accel_rad_s2,
                                      dtype=float), (6,))
    jmax = np.broadcast_to(np.asarray(robot.max_joint_jerk if jerk_rad_s3 is None else jerk_rad_s3,
                                      dtype=float), (6,))
    vmax = speed_scale * robot.max_joint_speed
    moving = span > 1e-15
    if not moving.any():
        v_s = a_s = j_s = 1.0
        prof = _ZeroProfile()
    else:
        v_s = float(np.min(vmax[moving] / span[moving]))
        a_s = float(np.min(amax[moving] / span[moving]))
        j_s = float(np.min(jmax[moving] / span[moving]))
        prof = _profile(profile, v_s, a_s, j_s)

    def path(s: float, _prev: np.ndarray) -> np.ndarray:
        return qa + dq * s

    def describe(s: float) -> str:
        return "q = [" + ", ".join(f"{math.degrees(x):.2f}" for x in qa + dq * s) + "] deg"

    return kind(name, robot, dt, prof, path, qa, (a_s, j_s), describe, shaper)


def homing(robot: Robot, q_start: Sequence[float], dt: float, profile: ProfileKind = "S",
           speed_scale: float = 0.25) -> Homing:
    """Synchronised joint move to the robot file's home pose (the robot file's joint limits)."""
    return _joint_move(Homing, "homing", robot, q_start, robot.home, dt, profile, speed_scale, None, None, None)


def _axis_angle(r: np.ndarray) -> tuple[np.ndarray, float]:
    """Unit axis and angle (rad, in [0, pi]) of a rotation matrix."""
    c = max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0))
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    s = 0.5 * np.linalg.norm(w)
    angle = math.atan2(s, c)
    if angle < 1e-12:
        return np.array([0.0, 0.0, 1.0]), 0.0
    if math.pi - angle < 1e-6:  # near pi: axis from the symmetric part
        m = (r + np.eye(3)) / 2.0
        i = int(np.argmax(np.diag(m)))
        axis = m[:, i] / math.sqrt(m[i, i])
        return axis, angle
    return w / (2.0 * s), angle


def _rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def linear_move(robot: Robot, q_start: Sequence[float], goal_pose: np.ndarray, dt: float,
                profile: ProfileKind = "S", limits: CartesianLimits = CartesianLimits(),
                shaper: Shaper | None = None) -> LinearMove:
    """Cartesian straight line from the pose at ``q_start`` to ``goal_pose`` (4x4, m).

    Position along the line and orientation about the fixed axis of R0ᵀ·R1 (axis-angle, i.e.
    slerp) follow the same unit profile; the longer of translation and rotation (under their own
    limits) sets the duration. Joint setpoints come from ``ik`` nearest the previous tick.
    With a ``shaper`` the path parameter is convolved with its impulses: the tool stays on the
    line (a positive-weight average of points of the line), arrives exactly, later by the
    shaper's duration.
    """
    _check_dt(dt)
    goal = np.asarray(goal_pose, dtype=float)
    if goal.shape != (4, 4) or not np.all(np.isfinite(goal)):
        raise MotionError("goal pose must be a finite 4x4 transform")
    qa = np.asarray(q_start, dtype=float)
    start = fk(robot, qa)
    p0, p1 = start[:3, 3].copy(), goal[:3, 3].copy()
    r0 = start[:3, :3].copy()
    axis, angle = _axis_angle(r0.T @ goal[:3, :3])
    length = float(np.linalg.norm(p1 - p0))
    if length < 1e-12 and angle < 1e-12:
        prof = _ZeroProfile()
        a_s = j_s = 1.0
    else:
        cand = []
        if length >= 1e-12:
            cand.append((limits.v_max / length, limits.a_max / length, limits.j_max / length))
        if angle >= 1e-12:
            cand.append((limits.w_max / angle, limits.alpha_max / angle, limits.jerk_rot_max / angle))
        v_s, a_s, j_s = (min(c[i] for c in cand) for i in range(3))
        prof = _profile(profile, v_s, a_s, j_s)
    first = ik(robot, goal, qa)
    if first.status is IkStatus.UNREACHABLE:
        raise MotionError(f"linear move: goal position {np.round(p1, 4).tolist()} m is outside the workspace")

    def pose_at(s: float) -> np.ndarray:
        t = np.eye(4)
        t[:3, :3] = r0 @ _rodrigues(axis, angle * s)
        t[:3, 3] = p0 + (p1 - p0) * s
        return t

    def path(s: float, prev: np.ndarray) -> np.ndarray | None:
        res = ik(robot, pose_at(s), prev)
        return res.q if res.status is IkStatus.OK else None

    def describe(s: float) -> str:
        p = p0 + (p1 - p0) * s
        return "tool at [" + ", ".join(f"{x:.4f}" for x in p) + "] m"

    mv = LinearMove("linear move", robot, dt, prof, path, qa, (a_s, j_s), describe, shaper)
    mv.start_pose = start
    mv.goal_pose = goal
    mv.pose_at = pose_at
    return mv


class _ZeroProfile:
    """Zero-length profile (start equals goal)."""

    duration = 0.0

    def sample(self, t):
        z = np.zeros_like(np.asarray(t, dtype=float))
        return z, z, z, z


JOG_AXES = {"x": 0, "y": 1, "z": 2, "rx": 3, "ry": 4, "rz": 5}  # along / about base or tool axes


class CartesianJog:
    """Jog along or about a base- or tool-frame axis at a set speed with jerk-limited start/stop.

    The speed follows a jerk-limited ramp (acceleration ``a_max``, jerk ``j_max``). Each tick the
    generator looks one stopping distance ahead; where that pose is unreachable, singular or
    outside joint limits, it brakes (and stops smoothly short of the obstacle).
    """

    def __init__(self, robot: Robot, q_start: Sequence[float], dt: float, axis: str, speed: float,
                 frame: Literal["base", "tool"] = "base", a_max: float | None = None,
                 j_max: float | None = None) -> None:
        _check_dt(dt)
        axes = JOG_AXES
        if axis not in axes:
            raise MotionError(f"jog axis must be one of {list(axes)}, got {axis!r}")
        if frame not in ("base", "tool"):
            raise MotionError(f"jog frame must be 'base' or 'tool', got {frame!r}")
        if isinstance(speed, bool) or not isinstance(speed, (int, float)) or not math.isfinite(speed) or speed == 0:
            raise MotionError(f"jog speed must be a non-zero finite number, got {speed!r}")
        top, unit = ((JOG_MAX_SPEED_RAD_S, "rad/s") if axes[axis] >= 3 else (JOG_MAX_SPEED_M_S, "m/s"))
        if abs(speed) > top:
            raise MotionError(f"jog speed {speed!r} {unit} is above the jog limit {top:g} {unit} (refused, not clamped)")
        self.robot = robot
        self.dt = dt
        self.rotational = axes[axis] >= 3
        idx = axes[axis] % 3
        start = fk(robot, np.asarray(q_start, dtype=float))
        unit = np.zeros(3)
        unit[idx] = 1.0
        self.direction = start[:3, :3] @ unit if frame == "tool" else unit
        self.speed = abs(speed)
        self.sign = math.copysign(1.0, speed)
        self.a_max = a_max if a_max is not None else (4.0 if self.rotational else 1.0)
        self.j_max = j_max if j_max is not None else (80.0 if self.rotational else 20.0)
        self._start = start
        self.q = np.asarray(q_start, dtype=float).copy()
        self.x = 0.0  # distance (m) or angle (rad) travelled
        self.v = 0.0
        self.a = 0.0
        self._stop: SCurveStop | None = None
        self._stop_t = 0.0
        self._stop_x0 = 0.0
        self.done = False
        self.stopped_by: str | None = None

    def _pose(self, x: float) -> np.ndarray:
        t = self._start.copy()
        d = self.sign * x
        if self.rotational:
            t[:3, :3] = _rodrigues(self.direction, d) @ self._start[:3, :3]
        else:
            t[:3, 3] = self._start[:3, 3] + self.direction * d
        return t

    def request_stop(self, why: str = "stop requested") -> None:
        if self._stop is None and not self.done:
            # the speed ramp never brakes (a >= 0), so a jerk-limited stop always exists
            self._stop, self._stop_t, self._stop_x0 = s_stop(self.v, self.a, self.a_max, self.j_max), 0.0, self.x
            self.stopped_by = why

    @property
    def stopping(self) -> bool:
        return self._stop is not None

    def _speed_ramp(self) -> None:
        """Jerk-limited approach of the set speed (per tick)."""
        dt, j, am = self.dt, self.j_max, self.a_max
        dv = self.speed - self.v
        # braking distance of the acceleration: a²/(2j) of speed still gained while a ramps down
        if dv > 0 and dv > self.a * self.a / (2 * j) + 1e-12:
            a = min(self.a + j * dt, am)
        else:
            a = max(self.a - j * dt, 0.0)
        self.v = min(self.v + 0.5 * (self.a + a) * dt, self.speed)
        self.x += self.v * dt
        self.a = a

    def step(self, q_out: np.ndarray, qd_out: np.ndarray, ticks: int = 1) -> bool:
        """Write the setpoint ``ticks`` periods on (the skipped ones passed over); False when done."""
        while ticks > 1:
            if not self.step(q_out, qd_out):
                return False
            ticks -= 1
        if self.done:
            q_out[:] = self.q
            qd_out[:] = 0.0
            return False
        if self._stop is None:
            self._speed_ramp()
            # look ahead one stopping distance: brake where the path ahead is not executable
            ahead = self.x + s_stop(self.v, self.a, self.a_max, self.j_max).distance + 2 * self.v * self.dt
            res = ik(self.robot, self._pose(ahead), self.q)
            too_fast = self._too_fast(res.q, ahead - self.x) if res.status is IkStatus.OK else None
            if res.status is not IkStatus.OK or too_fast is not None:
                self.x -= self.v * self.dt
                if too_fast is None:
                    why = res.status.value
                elif abs(res.q[too_fast] - self.q[too_fast]) > math.pi / 2:
                    # only a far branch is left: a joint limit blocks the near one (the joint
                    # closest to one of its limits)
                    lim = self.robot.joint_limits
                    room = np.minimum(self.q - lim[:, 0], lim[:, 1] - self.q)
                    why = f"the limit of joint {int(np.argmin(room)) + 1}"
                else:
                    why = f"the speed limit of joint {too_fast + 1}"
                self.request_stop(f"jog stopped short of: {why}")
                return self.step(q_out, qd_out)
        else:
            self._stop_t += self.dt
            ds, self.v, self.a, _ = self._stop.sample(self._stop_t)
            self.x = self._stop_x0 + ds
            if self._stop_t >= self._stop.duration:
                self.done = True
        res = ik(self.robot, self._pose(self.x), self.q)
        q = res.q if res.status in (IkStatus.OK, IkStatus.SINGULAR) else self.q
        qd_out[:] = (q - self.q) / self.dt
        self.q = q
        q_out[:] = q
        if self.done:
            qd_out[:] = 0.0
        return not self.done

    def _too_fast(self, q_ahead: np.ndarray, dx: float) -> int | None:
        """The joint (index) that would need more than its speed limit to cover the look-ahead
        stretch, or None."""
        if dx <= 0:
            return None
        t_needed = dx / max(self.v, 1e-9)
        excess = np.abs(q_ahead - self.q) / t_needed / self.robot.max_joint_speed
        i = int(np.argmax(excess))
        return i if excess[i] > 1.0 else None


def line_deviation(robot: Robot, move: PathMove, q: np.ndarray) -> float:
    """Distance (m) of the tool at ``q`` from the straight line of a linear move."""
    p0, p1 = move.start_pose[:3, 3], move.goal_pose[:3, 3]
    p = fk(robot, q)[:3, 3]
    d = p1 - p0
    n = float(np.dot(d, d))
    if n == 0.0:
        return float(np.linalg.norm(p - p0))
    s = min(max(float(np.dot(p - p0, d)) / n, 0.0), 1.0)
    return float(np.linalg.norm(p - (p0 + s * d)))


__all__ = ["MotionError", "CartesianLimits", "PathMove", "JointMove", "LinearMove", "Homing", "joint_move", "homing",
           "linear_move", "CartesianJog", "line_deviation", "pose_error"]
