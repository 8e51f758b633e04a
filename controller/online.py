"""Online command source: the joint target may change at any tick; Ruckig plans from the setpoint.

:class:`OnlineSource` is a motion source of :class:`controller.modes.ModeSwitch`
(``Source.STREAM``) built on Ruckig (community version): one ``Ruckig(6, dt)`` per source,
the control period ``dt`` (s) as its cycle. Each tick it is fed the *previous setpoint's*
position, velocity and acceleration (Ruckig's own output of the tick before, never the
measurement), so the commanded path stays continuous whatever the plant does; a new target
(:meth:`OnlineSource.set_target`) takes effect at the next tick, time-optimal and jerk-limited
from whatever state the setpoint has.

Limits (per joint, from the robot file): velocity ``speed_scale·max_joint_speed`` (rad/s; the
fraction as for joint moves), acceleration ``max_joint_accel`` (rad/s², robot-file key
``joints.max_accel_deg_s2``), jerk ``max_joint_jerk`` (rad/s³, ``joints.max_jerk_deg_s3``).

Synchronisation: **phase** (``Synchronization.Phase``): from rest, or whenever the state and
the target are collinear, all joints move on the straight joint line and arrive together (the
same path as :func:`controller.motion.joint_move`); otherwise Ruckig falls back to **time**
synchronisation (all joints arrive together, each on its own time-optimal profile stretched to
the common duration). Either way the duration is that of the slowest joint's time-optimal
profile.

A target is refused, with a one-line reason, and the running motion goes on unchanged, when it
is not six finite angles, lies outside the joint limits, or when the time-optimal trajectory to
it from the present state would pass a joint limit (Ruckig community does not bound positions:
its trajectory's position extrema are checked before the target is taken). Cartesian targets
are turned into a joint target by the closed-form IK, the branch nearest the present joint
target (:func:`joint_target`), refused where it has no solution within limits or is singular.

Quick stop (:meth:`OnlineSource.request_stop`): Ruckig's velocity interface to zero velocity
and acceleration from the present state — jerk-limited, time-optimal, from any state; the
source ends when at rest.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, Synchronization, Trajectory

from controller.kinematics import IkStatus, fk, ik, rpy_to_matrix
from controller.robot import Robot

__all__ = ["OnlineSource", "joint_target", "outside_limits", "LIMIT_TOL_RAD"]

#: slack on the joint limits for a trajectory's position extrema (rad): rounding only
LIMIT_TOL_RAD = 1e-9
_RUNNING = (Result.Working, Result.Finished)


def _deg(q: Sequence[float]) -> str:
    return "[" + ", ".join(f"{math.degrees(x):.2f}" for x in q) + "] deg"


def outside_limits(robot: Robot, q: np.ndarray) -> str:
    """The one-line reason the joint target ``q`` (rad) lies outside ``robot``'s joint limits
    (the first joint that does), or "" when it is inside."""
    lim = robot.joint_limits
    bad = np.nonzero((q < lim[:, 0]) | (q > lim[:, 1]))[0]
    if not bad.size:
        return ""
    i = int(bad[0])
    return (f"joint {i + 1} target {math.degrees(q[i]):.2f} deg is outside "
            f"[{math.degrees(lim[i, 0]):.1f}, {math.degrees(lim[i, 1]):.1f}] deg")


def joint_target(robot: Robot, xyz_m: Sequence[float], q_near: Sequence[float],
                 rpy_rad: Sequence[float] | None = None) -> tuple[np.ndarray | None, str]:
    """Joint target (rad) of a tool position ``xyz_m`` (m, base frame) with the orientation of
    the pose at ``q_near`` held (or ``rpy_rad``): the closed-form IK solution nearest
    ``q_near``. Returns ``(q, "")`` or ``(None, reason)`` (unreachable, out of limits,
    singular, not finite)."""
    p = np.asarray(xyz_m, dtype=float)
    if p.shape != (3,) or not np.isfinite(p).all():
        return None, f"cartesian target must be 3 finite coordinates (m), got {np.asarray(xyz_m).tolist()}"
    pose = fk(robot, q_near)
    if rpy_rad is not None:
        r = np.asarray(rpy_rad, dtype=float)
        if r.shape != (3,) or not np.isfinite(r).all():
            return None, f"cartesian orientation must be 3 finite angles, got {r.tolist()}"
        pose[:3, :3] = rpy_to_matrix(*r)
    pose[:3, 3] = p
    res = ik(robot, pose, q_near)
    if res.status is not IkStatus.OK:
        return None, (f"cartesian target [{', '.join(f'{x:.4f}' for x in p)}] m has no IK solution: "
                      f"{res.status.value}{f' ({res.message})' if res.message else ''}")
    return res.q, ""


class OnlineSource:
    """Ruckig online source for six joints (see the module doc); ``step`` as every source."""

    def __init__(self, robot: Robot, q_start: Sequence[float], dt: float, speed_scale: float = 0.5,
                 qd_start: Sequence[float] | None = None, qdd_start: Sequence[float] | None = None) -> None:
        """From the setpoint ``q_start`` (rad), at rest or moving (``qd_start`` rad/s,
        ``qdd_start`` rad/s²; the mode switch starts every source at rest); its target is
        ``q_start`` until :meth:`set_target`."""
        if not 0 < speed_scale <= 1:
            raise ValueError(f"speed_scale must be within (0, 1], got {speed_scale}")
        self.robot = robot
        self.dt = dt
        self._lo = robot.joint_limits[:, 0] - LIMIT_TOL_RAD
        self._hi = robot.joint_limits[:, 1] + LIMIT_TOL_RAD
        q0 = [float(x) for x in q_start]
        zeros = [0.0] * 6
        inp = InputParameter(6)
        inp.current_position = q0
        inp.current_velocity = zeros if qd_start is None else [float(x) for x in qd_start]
        inp.current_acceleration = zeros if qdd_start is None else [float(x) for x in qdd_start]
        inp.target_position, inp.target_velocity, inp.target_acceleration = q0, zeros, zeros
        inp.max_velocity = [float(v) for v in speed_scale * np.asarray(robot.max_joint_speed)]
        inp.max_acceleration = [float(a) for a in robot.max_joint_accel]
        inp.max_jerk = [float(j) for j in robot.max_joint_jerk]
        inp.synchronization = Synchronization.Phase
        self._inp = inp
        self._out = OutputParameter(6)
        self._otg = Ruckig(6, dt)
        self._calc = Ruckig(6)  # offline: a candidate target's trajectory, before it is taken
        cand = self._cand = InputParameter(6)
        cand.max_velocity, cand.max_acceleration, cand.max_jerk = inp.max_velocity, inp.max_acceleration, inp.max_jerk
        cand.target_velocity = cand.target_acceleration = zeros
        cand.synchronization = inp.synchronization
        self._traj = Trajectory(6)
        self.q_start = np.array(q0)
        self.target = np.array(q0)  # the joint target in effect (rad)
        self.acc = np.zeros(6)  # the setpoint's acceleration (rad/s²)
        self.duration_s = 0.0  # Ruckig's duration from the last accepted change (s)
        self.at_target = True
        self.stopping = False
        self.done = False
        self._ending = False

    @property
    def limits(self) -> tuple[list[float], list[float], list[float]]:
        """Velocity, acceleration and jerk limits per joint (rad/s, rad/s², rad/s³)."""
        return list(self._inp.max_velocity), list(self._inp.max_acceleration), list(self._inp.max_jerk)

    def state(self) -> tuple[list[float], list[float], list[float]]:
        """The previous setpoint: position, velocity, acceleration (the input of the next tick)."""
        i = self._inp
        return list(i.current_position), list(i.current_velocity), list(i.current_acceleration)

    def check_target(self, q_target: Sequence[float]) -> tuple[np.ndarray | None, Trajectory | None, str]:
        """``(q, trajectory, "")`` for an acceptable target, else ``(None, None, reason)`` (the
        trajectory is the source's own, overwritten by the next check)."""
        q = np.asarray(q_target, dtype=float)
        if q.shape != (6,) or not np.isfinite(q).all():
            return None, None, f"joint target must be 6 finite angles, got {np.asarray(q_target).tolist()}"
        if self.stopping or self._ending:
            return None, None, "the streamed motion is stopping"
        why = outside_limits(self.robot, q)
        if why:
            return None, None, why
        cand, i, traj = self._cand, self._inp, self._traj
        cand.current_position, cand.current_velocity = i.current_position, i.current_velocity
        cand.current_acceleration = i.current_acceleration
        cand.target_position = q.tolist()
        try:
            res = self._calc.calculate(cand, traj)
        except RuntimeError as exc:  # ruckig raises on invalid input
            return None, None, f"Ruckig refused the target: {exc}"
        if res not in _RUNNING:
            return None, None, f"Ruckig found no trajectory to it ({res.name})"
        for k, ext in enumerate(traj.position_extrema):
            if ext.min < self._lo[k] or ext.max > self._hi[k]:
                x = ext.min if ext.min < self._lo[k] else ext.max
                return None, None, (f"joint {k + 1} would pass its limit (to {math.degrees(x):.2f} deg) "
                                    "braking from its present speed")
        return q, traj, ""

    def set_target(self, q_target: Sequence[float]) -> str:
        """Take a new joint target (rad) from the next tick; returns "" or the one-line reason
        it was refused (the motion then goes on unchanged)."""
        q, traj, why = self.check_target(q_target)
        if q is None:
            return why
        self._inp.target_position = q.tolist()
        self.target = q
        self.duration_s = float(traj.duration)
        self.at_target = False
        return ""

    def request_stop(self) -> None:
        """Jerk-limited quick stop from the present state (velocity and acceleration to zero)."""
        if self.stopping or self.done:
            return
        i = self._inp
        i.control_interface = ControlInterface.Velocity
        i.target_velocity = i.target_acceleration = [0.0] * 6
        self.stopping = True
        self.at_target = False

    def finish(self) -> None:
        """End the stream once the target is reached (the source then reports done)."""
        self._ending = True

    def step(self, q_out: np.ndarray, qd_out: np.ndarray, ticks: int = 1) -> bool:
        """Write the setpoint ``ticks`` periods on (the skipped ones passed over); False when done."""
        if self.done:
            return False
        inp, out, otg = self._inp, self._out, self._otg
        res = Result.Finished
        for _ in range(ticks):
            res = otg.update(inp, out)
            if res not in _RUNNING:  # cannot happen for checked targets; hold the last setpoint
                break
            out.pass_to_input(inp)
        q_out[:] = inp.current_position
        qd_out[:] = inp.current_velocity
        self.acc[:] = inp.current_acceleration
        if res is Result.Finished:
            self.at_target = not self.stopping
            if self.at_target:  # arrived: exactly the target, at rest (Ruckig's ends within 1e-15)
                q_out[:] = self.target
                qd_out[:] = 0.0
                self.acc[:] = 0.0
            if self.stopping or self._ending:
                self.done = True
                qd_out[:] = 0.0
        elif res not in _RUNNING:
            self.done = True
            qd_out[:] = 0.0
        return not self.done
