"""The controller task: feedback → servo enable → command switching → P loop → DA, once per tick.

Pure: time and period arrive as arguments; the same inputs give bit-identical outputs. The
command API (:meth:`Controller.enable`, :meth:`~Controller.move_linear`, …) queues work for the
coming ticks.

Time contract: ``step(t, dt, sensors)`` is given the task's time ``t`` (s; the loop's, which
follows the wall clock in real time) and its period ``dt`` (s, the controller's own). The motion
setpoint is the one planned for ``t``: when ``t`` jumps by more than ``dt`` (slots the loop
skipped in real time), the setpoints of the skipped slots are never sent — the motion goes on
where its plan is at ``t``, as on a real controller whose task time is its timer's — and the
encoder plausibility bound allows for the elapsed periods. Counted timeouts (the servo-enable
``*_ticks``, :attr:`Controller.tick`, the event ticks) count executed ticks, not time. A ``t``
that does not advance by a whole period counts as one period.

Order inside :meth:`Controller.step`:

1. joint feedback from the incremental counters (after the power-on absolute read);
2. the servo-enable state table (drive status in, enables out);
3. fault handling: a drive fault or a following error quick-stops every axis;
4. the active motion source gives the setpoint planned for ``t`` (only while all six axes are enabled; otherwise
   the setpoint tracks the measured joints so that enabling is bumpless);
5. the P position loop gives the motor speed command, the DA converter its code.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from controller.da_output import DaOutput
from controller.feedback import Feedback
from controller.frames import AbsolutePosition, Actuators, DriveStatus, Sensors
from controller.kinematics import fk
from controller.modes import ModeSwitch, Policy, Source
from controller.motion import (CartesianJog, CartesianLimits, MotionError, ProfileKind, homing,
                               joint_move, linear_move)
from controller.position_loop import PositionLoop, PositionLoopConfig
from controller.robot import Robot
from controller.servo_enable import AxisState, ServoEnable, ServoEnableConfig
from controller.errors import RunError


class ControllerError(RunError):
    """A command the controller cannot accept in its present state."""


def make_shaper_or_none(kind: str | None, freq_hz: float | None, zeta: float = 0.0):
    """The input shaper of a move command, or None (errors as :class:`MotionError`)."""
    if kind is None:
        return None
    from controller.shaping import ShaperError, make_shaper

    if freq_hz is None:
        raise MotionError("shaper_hz is required with a shaper (the mode frequency, Hz)")
    try:
        return make_shaper(kind, freq_hz, zeta)
    except ShaperError as exc:
        raise MotionError(str(exc)) from None


class State(enum.Enum):
    OFF = "off"  # no absolute position yet
    DISABLED = "disabled"
    ENABLING = "enabling"
    ENABLED = "enabled"
    STOPPING = "stopping"
    FAULT = "fault"


@dataclass(frozen=True)
class ControllerConfig:
    position_loop: PositionLoopConfig = field(default_factory=PositionLoopConfig)
    servo_enable: ServoEnableConfig = field(default_factory=ServoEnableConfig)


class Controller:
    """The robot control task of the bench (see the module docstring)."""

    def __init__(self, robot: Robot, dt: float, config: ControllerConfig | None = None) -> None:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        self.robot = robot
        self.dt = dt
        self.config = config or ControllerConfig()
        # a counter cannot move faster than 1.5x the motor's top speed: above that it is a glitch
        max_counts = int(1.5 * float(robot.motor_max_speed_rad_s.max()) * dt
                         * robot.incremental_counts_per_rev / (2 * math.pi)) + 1
        self.feedback = Feedback(robot, max_counts_per_tick=max_counts)
        self.servo = ServoEnable(self.config.servo_enable)
        self.loop = PositionLoop(robot, self.config.position_loop)
        self.da = DaOutput(robot)
        self.modes = ModeSwitch(np.zeros(6), dt, robot.joint_limits, robot.max_joint_speed)
        self.actuators = Actuators()
        self._reducer = np.asarray(robot.reducer_ratio, dtype=float)  # motor rad per joint rad
        self.q = self.feedback.q  # measured joint angles (rad), updated in place
        self.fault: str | None = None
        self.fault_tick: int | None = None
        self.events: list[tuple[int, str]] = []
        self.tick = 0  # executed ticks
        self._t_last: float | None = None  # time of the last step (s)
        self._reset_pulse = False
        self._pulse_out = False  # the fault-reset value last written into the actuators
        #: a feedback fault was reset: enable only after :meth:`relatch` (the absolute read)
        self.needs_absolute = False

    # ------------------------------------------------------------------ lifecycle
    def power_on(self, absolute: Sequence[AbsolutePosition], counts: Sequence[int]) -> np.ndarray:
        """Latch the RS232 absolute read; the setpoint starts at the measured joints."""
        q = self.feedback.power_on(absolute, counts)
        self.modes.q_set[:] = q
        self.needs_absolute = False
        self._t_last = None  # the counters were latched now: the next step is one period on
        self.events.append((self.tick, "power on: absolute position read"))
        return q.copy()

    @property
    def state(self) -> State:
        if self.fault is not None or self.servo.any_fault:
            return State.FAULT
        if not self.feedback.ready:
            return State.OFF
        if self.servo.stopping:
            return State.STOPPING
        if self.servo.all_enabled:
            return State.ENABLED
        if any(s is AxisState.ENABLING for s in self.servo.states):
            return State.ENABLING
        return State.DISABLED

    @property
    def enabled(self) -> bool:
        return self.state is State.ENABLED

    @property
    def idle(self) -> bool:
        """Enabled (or not) and no motion running or queued."""
        return self.modes.idle

    @property
    def q_set(self) -> np.ndarray:
        return self.modes.q_set

    @property
    def qd_set(self) -> np.ndarray:
        return self.modes.qd_set

    # ------------------------------------------------------------------ commands
    def relatch(self, absolute: Sequence[AbsolutePosition], counts: Sequence[int]) -> np.ndarray:
        """Re-latch the joints from a new absolute read (after a feedback fault was reset);
        the setpoint takes over the re-latched joints. Only while the drives are off."""
        if self.servo.all_enabled:
            raise ControllerError("cannot re-latch the joints while the drives are enabled")
        q = self.feedback.power_on(absolute, counts)
        self.modes.q_set[:] = q
        self.modes.qd_set[:] = 0.0
        self._t_last = None
        self.needs_absolute = False
        self.events.append((self.tick, "re-latched from the absolute encoder"))
        return q.copy()

    def enable(self) -> None:
        if not self.feedback.ready:
            raise ControllerError("cannot enable: no absolute position read yet (power on first)")
        if self.needs_absolute:
            raise ControllerError("cannot enable: an encoder fault was reset but the joints were not re-latched "
                                  "from the absolute encoder yet (the incremental reading is not trusted)")
        if self.fault is not None:
            raise ControllerError(f"cannot enable while faulted ({self.fault}); reset first")
        self.servo.request_enable()

    def disable(self) -> None:
        """Stop any motion (jerk-limited) then quick-stop and disable the drives."""
        self.modes.stop()
        self.servo.request_disable()

    def reset_fault(self) -> None:
        """Clear the controller's fault and send the drives a fault reset (next tick).

        After a feedback fault (an implausible encoder jump) the incremental reading is no
        longer trusted: the joints must be re-latched from the absolute encoder
        (:meth:`relatch`, the RS232 read) before the drives can be enabled again
        (:attr:`needs_absolute`; :meth:`enable` refuses until then)."""
        if self.feedback.fault is not None:
            self.needs_absolute = True
            self.events.append((self.tick, "fault reset: joints must be re-latched from the absolute encoder"))
        self.fault = None
        self.feedback.fault = None
        self._reset_pulse = True
        self.fault_tick = None
        self.loop.following_fault = False
        self.servo.reset_faults()

    def _require_enabled(self, what: str) -> None:
        if not self.feedback.ready:
            raise ControllerError(f"{what}: no absolute position read yet (power on first)")
        if self.state is not State.ENABLED:
            raise ControllerError(f"{what}: all six drives must be enabled first (state: {self.state.value})")

    def home(self, profile: ProfileKind = "S", policy: Policy = "queue", prepared=None):
        self._require_enabled("home")
        return self.modes.command(Source.HOMING, lambda q: homing(self.robot, q, self.dt, profile),
                                  "home", policy, prepared)

    def move_joint(self, q_goal: Sequence[float], profile: ProfileKind = "S", speed_scale: float = 0.5,
                   accel_rad_s2: float | Sequence[float] | None = None, jerk_rad_s3: float | Sequence[float] | None = None,
                   policy: Policy = "queue", shaper: str | None = None, shaper_hz: float | None = None,
                   shaper_zeta: float = 0.0, prepared=None):
        """Synchronised joint move (rad); limits None: the robot file's (``max_joint_accel`` /
        ``max_joint_jerk``); optional input shaper (``"ZV"``, ``"ZVD"``, ...).
        ``prepared``: the same move planned ahead (see :meth:`ModeSwitch.command`)."""
        self._require_enabled("move_joint")
        goal = np.asarray(q_goal, dtype=float).copy()
        shp = make_shaper_or_none(shaper, shaper_hz, shaper_zeta)
        return self.modes.command(
            Source.JOINT, lambda q: joint_move(self.robot, q, goal, self.dt, profile, speed_scale,
                                               accel_rad_s2, jerk_rad_s3, shp), "move_joint", policy,
            prepared)

    def move_linear(self, goal_pose: np.ndarray, profile: ProfileKind = "S",
                    limits: CartesianLimits | None = None, policy: Policy = "queue",
                    shaper: str | None = None, shaper_hz: float | None = None, shaper_zeta: float = 0.0,
                    prepared=None, **limit_kw: float):
        """Cartesian line to ``goal_pose`` (4x4, m); limits as a :class:`CartesianLimits` or
        keywords (``v_max``, ``a_max``, ``j_max``, ...); optional input shaper tuned to
        ``shaper_hz`` (Hz) and ``shaper_zeta``."""
        self._require_enabled("move_linear")
        lim = limits if limits is not None else CartesianLimits(**limit_kw)
        goal = np.asarray(goal_pose, dtype=float).copy()
        shp = make_shaper_or_none(shaper, shaper_hz, shaper_zeta)
        return self.modes.command(Source.LINEAR,
                                  lambda q: linear_move(self.robot, q, goal, self.dt, profile, lim, shp),
                                  "move_linear", policy, prepared)

    def jog(self, axis: str, speed: float, frame: str = "base", policy: Policy = "preempt"):
        self._require_enabled("jog")
        return self.modes.command(Source.JOG, lambda q: CartesianJog(self.robot, q, self.dt, axis, speed, frame),
                                  f"jog {axis}", policy)

    def set_joint_velocity(self, qd: Sequence[float]) -> None:
        self._require_enabled("set_joint_velocity")
        self.modes.velocity(np.asarray(qd, dtype=float))

    def stop(self) -> None:
        """Jerk-limited stop of the running motion; queued commands are dropped."""
        self.modes.stop()

    def pose(self) -> np.ndarray:
        """Tool pose (4x4, m) from the measured joints."""
        return fk(self.robot, self.q)

    def pose_setpoint(self) -> np.ndarray:
        """Tool pose (4x4, m) of the joint setpoint (where the next move starts)."""
        return fk(self.robot, self.modes.q_set)

    # ------------------------------------------------------------------ the tick
    def _raise_fault(self, why: str) -> None:
        if self.fault is None:
            self.fault = why
            self.fault_tick = self.tick
            self.events.append((self.tick, f"FAULT: {why}"))
        self.modes.stop()
        self.servo.quick_stop()

    def step(self, t: float, dt: float, sensors: Sensors) -> Actuators:
        """One control period at time ``t`` (s), period ``dt`` (s, the controller's): sensors
        in, actuators out (the same object every tick). See the module doc for the time."""
        if dt != self.dt:
            raise ValueError(f"dt = {dt!r} s is not the controller's period {self.dt!r} s")
        act = self.actuators
        t_last, self._t_last = self._t_last, t
        periods = 1 if t_last is None else max(1, int(round((t - t_last) / dt)))
        if not self.feedback.ready:
            act.enable[:] = False
            act.da_code[:] = 0
            act.qd_cmd_rad_s[:] = 0.0
            self.tick += 1
            return act
        fb, servo, loop, modes = self.feedback, self.servo, self.loop, self.modes
        q = fb.step(sensors.counts, max(periods, sensors.counts_periods))
        servo.step(sensors.status, act.enable)
        pulse = self._reset_pulse
        if pulse or self._pulse_out:  # the one-tick pulse: written when it starts and ends
            act.fault_reset[:] = pulse
            self._pulse_out = pulse
        self._reset_pulse = False
        if fb.fault is not None:
            self._raise_fault(fb.fault)
        if not sensors.link_ok:
            self._raise_fault(f"backend lost the plant (link lost: {sensors.link_why or 'timeout'})")
        elif servo.any_fault and self.fault is None and not servo.resetting:
            i, reason = next((i, r) for i, r in enumerate(servo.fault_reason) if r)
            if sensors.drive_why[i]:
                reason += f" ({sensors.drive_why[i]})"
            self._raise_fault(reason)
        if servo.all_enabled and self.fault is None:
            modes.step(t)
            speed = loop.step(modes.q_set, modes.qd_set, fb.q_list)
            if not loop.finite:  # never drive on bad numbers
                self._raise_fault("non-finite speed command (setpoint or feedback is NaN/inf)")
                speed = loop.zero()
            elif loop.following_fault:
                i = loop.following_axis
                self._raise_fault(f"following error on joint {i + 1}: "
                                  f"{abs(loop.error[i]):.4f} rad > "
                                  f"{loop.config.following_error_limit_rad[i]} rad")
                speed = loop.zero()
        else:
            # not in motion: the setpoint follows the measurement (bumpless enable) — except
            # after a fault, where the measurement may be the faulty part: the setpoint holds
            if self.fault is None:
                modes.q_set[:] = q
            modes.qd_set[:] = 0.0
            if not servo.all_enabled:
                modes.abort()  # a motion cannot go on with a drive off
            speed = loop.zero()
        self.da.step(loop.speed_list, act.da_code)
        np.divide(speed, self._reducer, out=act.qd_cmd_rad_s)
        act.q_set_rad[:] = modes.q_set
        self.tick += 1
        return act


__all__ = ["Controller", "ControllerConfig", "ControllerError", "State", "MotionError",
           "DriveStatus", "Sensors", "Actuators", "AbsolutePosition"]
