"""The steps of a bench sequence: one class per action, the one vocabulary of scenarios
(``do = "move_joint"``), the demo, the pytest plugin's ``hil_bench`` and the tools.

A step is a dataclass: started once (:meth:`Step.start`, at the tick it begins), then polled
once per tick after that tick (:meth:`Step.poll`) until it says it is done; the bench stops the
run when it times out (``timeout_s``, counted in slots: time) or a fault comes. Motion steps
may also ``prepare(bench, q_from) -> q_end``: plan ahead of the loop from the setpoint they will
start at (the plan is used when the setpoint at their start is that one).

Each class is its own schema: its dataclass fields are its keys (those a file may set:
:attr:`Step.table_keys`; ``label`` is always allowed), their type hints the types and its
``__post_init__`` the values (ranges, which keys go together); :meth:`Step.preflight` what only the
robot can tell (a goal outside its joint limits), before a bench starts. A scenario table becomes a step
through :meth:`Step.from_table` (:func:`controller.checks.checked_dataclass`: one line naming the
file and key); Python code builds the same classes directly (a bad value: :class:`StepError`).

Adding an action: one subclass with ``action = "name"`` (its ``do``), its fields, ``table_keys``
and checks, ``start``/``poll`` (and ``prepare`` when it moves from a known setpoint). Defining it
registers it in :data:`ACTIONS`; a module that defines steps is imported by :mod:`hil.scenario`
so that scenario files know its action.

Time: :class:`Wait`, settling (``settle_s``), a jog's ``seconds`` and the timeouts count slots
(time: a slot skipped in real time counts); an injection that expects a fault within N ticks
stays N executed ticks (the ticks the expectation is about).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Mapping, Protocol, Sequence

import numpy as np

from controller.checks import checked_dataclass, number, numbers, positive
from controller.errors import UserError
from controller.modes import Source
from controller.motion import CartesianLimits

__all__ = ["ACTIONS", "STEP_TIMEOUT_MAX_S", "Capture", "Compare", "Disable", "Enable", "Home", "Inject", "Jog",
           "Mark", "MoveJoint", "MoveLinear", "ResetFault", "SetParam", "Step", "StepError", "Stop", "Wait",
           "DEG_SPAN", "M_SPAN", "SETTLE_MAX_S", "Settling", "capture_event", "check_settle", "step_deadline_slots"]


class StepError(UserError):
    """A step built with a value outside its range or with keys that do not go together."""


#: the longest step timeout (s): one day; a longer one is no timeout
STEP_TIMEOUT_MAX_S = 86400.0
#: the longest settling time after a motion (s)
SETTLE_MAX_S = 3600.0

#: every action by its ``do`` name: filled by the :class:`Step` subclasses as they are defined
ACTIONS: dict[str, type["Step"]] = {}


class Bench(Protocol):
    """What a step uses of the bench it runs on (:class:`hil.bench.Bench` has it; steps never
    import the runtime). ``slot``: the loop slot (time = slot · period_s); ``tick``: executed
    ticks (= recorded rows); ``defaults``: the tunable step defaults (:mod:`hil.params`);
    ``events``: the event stream (:mod:`hil.events`)."""

    robot: Any
    controller: Any
    period_s: float
    slot: int
    tick: int
    defaults: Any
    events: Any
    params: Any

    def inject(self, name: str, **params: Any) -> None: ...

    def reset_fault(self) -> None: ...


def step_deadline_slots(timeout_s: float, period_s: float) -> int:
    """Slots a step may take before it times out (``timeout_s`` checked: finite, in (0, 1 day])."""
    t = positive(timeout_s, "step timeout_s", STEP_TIMEOUT_MAX_S, "s", error=StepError)
    return int(math.ceil(t / period_s))


def _slots(seconds: float, period_s: float) -> int:
    return int(round(float(seconds) / period_s))


@dataclass
class Step:
    """One step of a bench sequence (see the module doc). ``label`` names it in the recording
    (``"done: <label>"``) and the results (default: its action); ``timeout_s`` None: the
    class's :attr:`default_timeout_s`."""

    label: str = field(default="", kw_only=True)
    timeout_s: float | None = field(default=None, kw_only=True)

    #: the ``do`` name of the action (subclasses set it; "" : not an action of files)
    action: ClassVar[str] = ""
    #: the keys a scenario table may give (besides ``label``)
    table_keys: ClassVar[tuple[str, ...]] = ()
    default_timeout_s: ClassVar[float] = 60.0
    #: False for a step the scenario runner evaluates between loop runs (:class:`Compare`)
    in_loop: ClassVar[bool] = True
    #: True for steps that leave the joint setpoint where it is (enable, wait, mark)
    keeps_setpoint: ClassVar[bool] = False
    #: True for steps that move the robot (a scenario measures their vibration)
    moves: ClassVar[bool] = False
    #: keys a table must give
    required: ClassVar[tuple[str, ...]] = ()
    #: keys whose values must be labels of earlier steps (checked by the scenario's schema)
    refers_to: ClassVar[tuple[str, ...]] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        name = cls.__dict__.get("action")
        if name:
            if name in ACTIONS and ACTIONS[name].__qualname__ != cls.__qualname__:
                raise TypeError(f"step action {name!r} defined twice ({ACTIONS[name].__qualname__}, {cls.__qualname__})")
            ACTIONS[name] = cls

    def __post_init__(self) -> None:
        cls = type(self)  # a plain subclass may set ``label`` / ``timeout_s`` as class attributes
        if not self.label:
            self.label = getattr(cls, "label", "") or self.action or cls.__name__.lower()
        if self.timeout_s is None:
            self.timeout_s = getattr(cls, "timeout_s", None) or self.default_timeout_s
        positive(self.timeout_s, "timeout_s", STEP_TIMEOUT_MAX_S, "s", error=StepError)

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The keys of this action's table (``label`` included)."""
        return ("label", *cls.table_keys)

    @classmethod
    def from_table(cls, table: Mapping[str, Any], where: str, source: str,
                   error: type[Exception] = StepError) -> "Step":
        """The step of a scenario table (``do``/``expect`` taken out), every key checked: one
        ``error`` line ``"{source}: key '{where}.{key}': ..."``."""
        for k in cls.required:
            if isinstance(table, Mapping) and k not in table:
                raise error(f"{source}: key '{where}.{k}': required for {cls.action}")
        return checked_dataclass(cls, table, where, source, error, keys=cls.keys())

    def preflight(self, robot: Any, period_s: float, q_from: np.ndarray | None) -> tuple[str, str] | None:
        """What makes the step impossible on a bench of ``robot`` and ``period_s`` (s), found
        before any bench starts (the scenario runner refuses the file there): ``(key, reason)``,
        or None. ``q_from``: the setpoint (rad) it will start at where the steps before fix it
        (None: not known)."""
        return None

    def setpoint_after(self, robot: Any, q_from: np.ndarray | None) -> np.ndarray | None:
        """The setpoint (rad) the step ends at, started at ``q_from``, where that is known
        without running it (None: not known)."""
        return q_from if self.keeps_setpoint else None

    def start(self, bench: "Bench") -> None:
        """Begin the step (the tick it starts, before that tick runs)."""

    def poll(self, bench: "Bench") -> bool:
        """True when the step has finished (called every tick after start)."""
        return True


def check_settle(step: Any) -> None:
    """A moving step's ``settle_s`` (s) in its range (a step class of another module calls it too)."""
    number(step.settle_s, "settle_s", 0.0, SETTLE_MAX_S, "s", error=StepError)


class Settling:
    """A motion's end: the controller idle, then ``settle_s`` more (slots)."""

    settle_s: float
    _settle_end: int | None

    def _begin_settle(self) -> None:
        self._settle_end = None

    def _settled(self, bench: "Bench") -> bool:
        if not bench.controller.idle:
            return False
        if self._settle_end is None:
            self._settle_end = bench.slot + _slots(self.settle_s, bench.period_s)
        return bench.slot >= self._settle_end


def _prepared(step: Any, key: Any) -> Any:
    """The plan ``step`` made ahead with the same values ``key`` (None: plan again at start,
    e.g. a bench default changed since)."""
    return getattr(step, "_plan", None) if getattr(step, "_key", None) == key else None


def _plan_key(values: tuple) -> tuple:
    """What a move's plan depends on — its goal (as bytes: comparable) and the rest of
    ``values`` — to tell whether a plan made ahead still fits at the start."""
    goal, *rest = values
    return (np.asarray(goal, dtype=float).tobytes(), *rest)


def _check_profile(profile: Any) -> None:
    if profile not in ("T", "S"):
        raise StepError(f"profile: 'T' or 'S', got {profile!r}")


def _check_shaper(shaper: str | None, hz: float | None, zeta: float | None) -> None:
    from controller.shaping import KINDS, SHAPER_HZ_MAX, SHAPER_HZ_MIN

    if shaper is not None and (not isinstance(shaper, str) or shaper.upper() not in KINDS):
        raise StepError(f"shaper: one of {', '.join(KINDS)}, got {shaper!r}")
    if hz is not None:
        number(hz, "shaper_hz", SHAPER_HZ_MIN, SHAPER_HZ_MAX, "Hz", error=StepError)
    if zeta is not None and not (isinstance(zeta, (int, float)) and 0 <= zeta < 1):
        raise StepError(f"shaper_zeta: a damping ratio in [0, 1), got {zeta!r}")


# ---------------------------------------------------------------------------- drive state
@dataclass
class Enable(Step):
    """Enable the drives; done when the controller reports them enabled."""

    action = "enable"
    default_timeout_s = 10.0
    keeps_setpoint = True

    def start(self, bench: "Bench") -> None:
        bench.controller.enable()

    def poll(self, bench: "Bench") -> bool:
        return bench.controller.enabled


@dataclass
class Disable(Step):
    """Disable the drives; done when they are disabled (or in fault)."""

    action = "disable"
    default_timeout_s = 10.0

    def start(self, bench: "Bench") -> None:
        bench.controller.disable()

    def poll(self, bench: "Bench") -> bool:
        from controller.task import State

        return bench.controller.state in (State.DISABLED, State.FAULT)


@dataclass
class ResetFault(Step):
    """Reset the controller's and the drives' faults (after an encoder fault the joints are
    re-latched from the absolute encoder, :meth:`hil.bench.Bench.reset_fault`)."""

    action = "reset_fault"

    def start(self, bench: "Bench") -> None:
        bench.reset_fault()


# ---------------------------------------------------------------------------- motion
@dataclass
class Home(Step, Settling):
    """Synchronised joint move to the robot's home pose; ``speed_scale`` (fraction of the joint
    speed limits; None: the bench's ``motion.home.speed_scale``); ``settle_s`` (s) recorded
    after the motion ends, part of the step."""

    profile: str = "S"
    speed_scale: float | None = None
    settle_s: float = 0.0

    action = "home"
    moves = True
    table_keys = ("profile", "speed_scale", "settle_s", "timeout_s")

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_profile(self.profile)
        if self.speed_scale is not None:
            positive(self.speed_scale, "speed_scale", 1.0, error=StepError)
        check_settle(self)

    def setpoint_after(self, robot: Any, q_from: np.ndarray | None) -> np.ndarray:
        return robot.home.copy()

    def _scale(self, bench: "Bench") -> float:
        return bench.defaults.home_speed_scale if self.speed_scale is None else self.speed_scale

    def prepare(self, bench: "Bench", q_from: np.ndarray) -> np.ndarray:
        from controller.motion import homing

        self._key = self._scale(bench)
        self._plan = homing(bench.robot, q_from, bench.period_s, self.profile, self._key)
        return self._plan.goal

    def start(self, bench: "Bench") -> None:
        from controller.kinematics import fk
        from controller.motion import homing

        self._begin_settle()
        ctl, scale, robot, dt, profile = bench.controller, self._scale(bench), bench.robot, bench.period_s, self.profile
        self.goal = fk(robot, robot.home)
        if scale == 0.25:  # the controller's own homing speed
            ctl.home(profile, prepared=_prepared(self, scale))
            return
        ctl._require_enabled("home")
        ctl.modes.command(Source.HOMING, lambda q: homing(robot, q, dt, profile, scale), "home",
                          "queue", _prepared(self, scale))

    def poll(self, bench: "Bench") -> bool:
        return self._settled(bench)


#: the largest joint angle a file may name (deg): beyond any joint range
DEG_SPAN = 720.0
#: the largest Cartesian coordinate a file may name (m): beyond any reach
M_SPAN = 10.0


@dataclass
class MoveJoint(Step, Settling):
    """Synchronised joint move to ``q_goal`` (rad), or (files) to ``to_deg`` / by ``by_deg``
    from the setpoint at its start (6 joint angles, deg); ``speed_scale`` None: the bench's
    ``motion.joint.speed_scale``; optional input shaper as :class:`MoveLinear`."""

    q_goal: Sequence[float] | None = None
    profile: str = "S"
    speed_scale: float | None = None
    shaper: str | None = None
    shaper_hz: float | None = None  # None: the bench's shaper.hz
    shaper_zeta: float | None = None  # None: the bench's shaper.zeta
    to_deg: tuple[float, ...] | None = None
    by_deg: tuple[float, ...] | None = None
    settle_s: float = 0.0

    action = "move_joint"
    moves = True
    table_keys = ("to_deg", "by_deg", "profile", "speed_scale", "shaper", "shaper_hz", "shaper_zeta",
                  "settle_s", "timeout_s")

    def __post_init__(self) -> None:
        super().__post_init__()
        given = [k for k in ("q_goal", "to_deg", "by_deg") if getattr(self, k) is not None]
        if len(given) != 1:
            raise StepError(f"{given[-1] if given else 'to_deg'}: give exactly one of 'to_deg' or 'by_deg'"
                            + (" (or q_goal)" if "q_goal" in given else ""))
        for k in ("to_deg", "by_deg"):
            if getattr(self, k) is not None:
                numbers(getattr(self, k), k, 6, -DEG_SPAN, DEG_SPAN, "deg", error=StepError)
        _check_profile(self.profile)
        if self.speed_scale is not None:
            positive(self.speed_scale, "speed_scale", 1.0, error=StepError)
        _check_shaper(self.shaper, self.shaper_hz, self.shaper_zeta)
        check_settle(self)

    def preflight(self, robot: Any, period_s: float, q_from: np.ndarray | None) -> tuple[str, str] | None:
        if self.to_deg is not None and not robot.within_limits(np.radians(self.to_deg)):
            return "to_deg", f"outside the joint limits of {robot.name}"
        return None

    def goal_q(self, q_from: np.ndarray) -> Any:
        """The goal (rad) of the move started at the setpoint ``q_from`` (rad)."""
        if self.q_goal is not None:
            return self.q_goal
        if self.to_deg is not None:
            return np.radians(self.to_deg)
        return q_from + np.radians(self.by_deg)

    def setpoint_after(self, robot: Any, q_from: np.ndarray | None) -> np.ndarray | None:
        if q_from is None and self.to_deg is None and self.q_goal is None:
            return None  # by_deg from an unknown setpoint
        return np.asarray(self.goal_q(q_from), dtype=float)

    def _values(self, bench: "Bench", q_from: np.ndarray) -> tuple[Any, float, float | None, float]:
        d = bench.defaults
        hz, zeta = d.shaper_tuning(self.shaper, self.shaper_hz, self.shaper_zeta)
        return (self.goal_q(q_from), d.joint_speed_scale if self.speed_scale is None else self.speed_scale,
                hz, zeta)

    def prepare(self, bench: "Bench", q_from: np.ndarray) -> np.ndarray:
        from controller.motion import joint_move
        from controller.task import make_shaper_or_none

        values = goal, scale, hz, zeta = self._values(bench, q_from)
        self._key = _plan_key(values)
        shaper = make_shaper_or_none(self.shaper, hz, zeta)
        self._plan = joint_move(bench.robot, q_from, goal, bench.period_s, self.profile, scale, shaper=shaper)
        return self._plan.goal

    def start(self, bench: "Bench") -> None:
        from controller.kinematics import fk

        self._begin_settle()
        values = goal, scale, hz, zeta = self._values(bench, bench.controller.q_set)
        self.goal = fk(bench.robot, np.asarray(goal, dtype=float))
        bench.controller.move_joint(goal, self.profile, scale, shaper=self.shaper, shaper_hz=hz,
                                    shaper_zeta=zeta, prepared=_prepared(self, _plan_key(values)))

    def poll(self, bench: "Bench") -> bool:
        return self._settled(bench)


@dataclass
class MoveLinear(Step, Settling):
    """Cartesian line to ``goal_pose`` (4x4, m), or (files) to ``to_xyz_m`` / by ``by_xyz_m``
    from the tool's pose at its start with the tool orientation ``rpy_deg`` (default:
    unchanged). Limits: ``limits``, or ``v_max``/``a_max``/``j_max`` (m/s, m/s², m/s³) with
    the bench's ``motion.cartesian.*`` for those not named (rotation limits
    :class:`CartesianLimits`'). Optional input shaper (``shaper`` "ZV"/"ZVD"/..., tuned to
    ``shaper_hz`` Hz and ``shaper_zeta``; None: the bench's ``shaper.hz`` / ``shaper.zeta``)."""

    goal_pose: np.ndarray | None = None
    profile: str = "S"
    limits: CartesianLimits | None = None
    shaper: str | None = None
    shaper_hz: float | None = None
    shaper_zeta: float | None = None
    to_xyz_m: tuple[float, ...] | None = None
    by_xyz_m: tuple[float, ...] | None = None
    rpy_deg: tuple[float, ...] | None = None
    v_max: float | None = None
    a_max: float | None = None
    j_max: float | None = None
    settle_s: float = 0.0

    action = "move_linear"
    moves = True
    table_keys = ("to_xyz_m", "by_xyz_m", "rpy_deg", "profile", "v_max", "a_max", "j_max", "shaper",
                  "shaper_hz", "shaper_zeta", "settle_s", "timeout_s")

    def __post_init__(self) -> None:
        from controller.motion import CARTESIAN_LIMIT_MAX

        super().__post_init__()
        given = [k for k in ("goal_pose", "to_xyz_m", "by_xyz_m") if getattr(self, k) is not None]
        if len(given) != 1:
            raise StepError(f"{given[-1] if given else 'to_xyz_m'}: give exactly one of 'to_xyz_m' or 'by_xyz_m'"
                            + (" (or goal_pose)" if "goal_pose" in given else ""))
        for k, unit, span in (("to_xyz_m", "m", M_SPAN), ("by_xyz_m", "m", M_SPAN), ("rpy_deg", "deg", DEG_SPAN)):
            if getattr(self, k) is not None:
                numbers(getattr(self, k), k, 3, -span, span, unit, error=StepError)
        for k, unit in (("v_max", "m/s"), ("a_max", "m/s^2"), ("j_max", "m/s^3")):
            if getattr(self, k) is not None:
                positive(getattr(self, k), k, CARTESIAN_LIMIT_MAX[k], unit, error=StepError)
        _check_profile(self.profile)
        _check_shaper(self.shaper, self.shaper_hz, self.shaper_zeta)
        check_settle(self)

    def preflight(self, robot: Any, period_s: float, q_from: np.ndarray | None) -> tuple[str, str] | None:
        if self.to_xyz_m is None or self.rpy_deg is None:
            return None  # the goal depends on the pose the line starts at
        from controller.kinematics import ik, pose_from_xyz_rpy

        res = ik(robot, pose_from_xyz_rpy(self.to_xyz_m, np.radians(self.rpy_deg)), robot.home)
        if res.status.value in ("unreachable", "out of limits"):
            return "to_xyz_m", f"goal is {res.status.value} for {robot.name}"
        return None

    def goal_of(self, robot: Any, q_from: np.ndarray) -> np.ndarray:
        """The goal pose (4x4) of the line started at the setpoint ``q_from`` (rad)."""
        if self.goal_pose is not None:
            return self.goal_pose
        from controller.kinematics import fk, pose_from_xyz_rpy

        current = fk(robot, q_from)
        goal = current.copy()
        if self.rpy_deg is not None:
            goal = pose_from_xyz_rpy(current[:3, 3], np.radians(self.rpy_deg))
        goal[:3, 3] = self.to_xyz_m if self.to_xyz_m is not None else current[:3, 3] + np.asarray(self.by_xyz_m)
        return goal

    def _limits(self, bench: "Bench") -> CartesianLimits:
        if self.limits is not None:
            return self.limits
        d = bench.defaults
        if self.v_max is None and self.a_max is None and self.j_max is None:
            return d.cartesian_limits()
        return CartesianLimits(v_max=d.v_max_mps if self.v_max is None else float(self.v_max),
                               a_max=d.a_max_mps2 if self.a_max is None else float(self.a_max),
                               j_max=d.j_max_mps3 if self.j_max is None else float(self.j_max))

    def _values(self, bench: "Bench", q_from: np.ndarray) -> tuple[np.ndarray, CartesianLimits, float | None, float]:
        hz, zeta = bench.defaults.shaper_tuning(self.shaper, self.shaper_hz, self.shaper_zeta)
        return self.goal_of(bench.robot, q_from), self._limits(bench), hz, zeta

    def prepare(self, bench: "Bench", q_from: np.ndarray) -> np.ndarray:
        from controller.motion import linear_move
        from controller.task import make_shaper_or_none

        values = goal, lim, hz, zeta = self._values(bench, q_from)
        self._key = _plan_key(values)
        shaper = make_shaper_or_none(self.shaper, hz, zeta)
        self._plan = linear_move(bench.robot, q_from, goal, bench.period_s, self.profile, lim, shaper)
        return self._plan.goal

    def start(self, bench: "Bench") -> None:
        self._begin_settle()
        values = goal, lim, hz, zeta = self._values(bench, bench.controller.q_set)
        self.goal = goal
        self.move = bench.controller.move_linear(goal, self.profile, lim, shaper=self.shaper, shaper_hz=hz,
                                                 shaper_zeta=zeta, prepared=_prepared(self, _plan_key(values)))

    def poll(self, bench: "Bench") -> bool:
        return self._settled(bench)


@dataclass
class Jog(Step):
    """Jog the tool along/about ``axis`` (x y z rx ry rz) at ``speed`` (m/s or rad/s; None: the
    bench's ``jog.speed_mps`` / ``jog.speed_rad_s``) in the ``frame`` ("base"/"tool") for
    ``seconds``, then stop; done when the stop ramp has ended."""

    axis: str = ""
    speed: float | None = None
    seconds: float = 0.0
    frame: str = "base"

    action = "jog"
    moves = True
    table_keys = ("axis", "speed", "seconds", "frame")
    required = ("axis", "seconds")

    def __post_init__(self) -> None:
        from controller.motion import JOG_AXES, JOG_MAX_SPEED_M_S, JOG_MAX_SPEED_RAD_S

        super().__post_init__()
        if self.axis not in JOG_AXES:
            raise StepError(f"axis: one of {', '.join(JOG_AXES)}, got {self.axis!r}")
        if self.frame not in ("base", "tool"):
            raise StepError(f"frame: 'base' or 'tool', got {self.frame!r}")
        top, unit = (JOG_MAX_SPEED_RAD_S, "rad/s") if self.axis.startswith("r") else (JOG_MAX_SPEED_M_S, "m/s")
        if self.speed is not None:  # else the bench's default jog speed (itself within these bounds)
            if number(self.speed, "speed", -top, top, unit, error=StepError) == 0:
                raise StepError("speed: a jog needs a non-zero speed")
        positive(self.seconds, "seconds", SETTLE_MAX_S, "s", error=StepError)

    def start(self, bench: "Bench") -> None:
        speed = self.speed
        if speed is None:
            d = bench.defaults
            speed = d.jog_speed_rad_s if self.axis.startswith("r") else d.jog_speed_mps
        bench.controller.jog(self.axis, float(speed), self.frame)
        self._end = bench.slot + _slots(self.seconds, bench.period_s)
        self._stopped = False

    def poll(self, bench: "Bench") -> bool:
        ctl = bench.controller
        if bench.slot >= self._end and not self._stopped:  # once, also for a jog shorter than a tick
            ctl.stop()
            self._stopped = True
        return bench.slot >= self._end and ctl.idle


@dataclass
class Stop(Step, Settling):
    """Stop the motion (a ramp to standstill); done when the controller is idle + ``settle_s``."""

    settle_s: float = 0.0

    action = "stop"
    table_keys = ("settle_s",)

    def __post_init__(self) -> None:
        super().__post_init__()
        check_settle(self)

    def start(self, bench: "Bench") -> None:
        self._begin_settle()
        bench.controller.stop()

    def poll(self, bench: "Bench") -> bool:
        return self._settled(bench)


# ---------------------------------------------------------------------------- time and marks
@dataclass
class Wait(Step):
    """Let ``seconds`` of bench time pass (slots: a slot skipped in real time counts)."""

    seconds: float = 1.0

    action = "wait"
    table_keys = ("seconds",)
    required = ("seconds",)
    keeps_setpoint = True

    def __post_init__(self) -> None:
        super().__post_init__()
        number(self.seconds, "seconds", 0.0, STEP_TIMEOUT_MAX_S - 1.0, "s", error=StepError)

    def start(self, bench: "Bench") -> None:
        self._end = bench.slot + _slots(self.seconds, bench.period_s)
        self.timeout_s = self.seconds + 1.0

    def poll(self, bench: "Bench") -> bool:
        return bench.slot >= self._end


@dataclass
class Mark(Step):
    """Put a labelled event into the recording (e.g. the start of an analysis window)."""

    label: str = "mark"

    action = "mark"
    keeps_setpoint = True

    def start(self, bench: "Bench") -> None:
        bench.events.put(bench.tick, self.label)


def capture_event(name: str) -> str:
    """The event a :class:`Capture` step marks (its capture triggers on it)."""
    return f"capture: {name}"


@dataclass
class Capture(Step):
    """Mark where the triggered capture ``name`` starts (the capture itself, with ``pre_s``,
    ``post_s``, ``signals``, ``decimation``, is set up with the recording: the scenario's schema
    makes it from this step's keys)."""

    name: str = ""
    pre_s: float = 0.0
    post_s: float = 0.0
    signals: tuple[str, ...] = ("*",)
    decimation: int = 1

    action = "capture"
    table_keys = ("name", "pre_s", "post_s", "signals", "decimation")
    required = ("name",)
    keeps_setpoint = True

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.name:
            raise StepError("name: required for capture")

    def start(self, bench: "Bench") -> None:
        bench.events.put(bench.tick, capture_event(self.name))


# ---------------------------------------------------------------------------- faults, parameters
@dataclass
class Inject(Step):
    """Arm the fault ``fault`` (:mod:`hil.faults`) with ``params`` (a fault parameter not named:
    the bench's ``fault.NAME.KEY``). ``hold_ticks`` (set by a scenario expecting the fault within
    N ticks): stay in the step N + 1 executed ticks, until the fault may have come."""

    fault: str = ""
    params: Mapping[str, Any] = field(default_factory=dict)
    hold_ticks: int | None = None

    action = "inject"
    table_keys = ("fault", "params")
    required = ("fault",)

    def __post_init__(self) -> None:
        from hil.faults import ALL_FAULTS, FaultError, check_params

        super().__post_init__()
        if self.fault not in ALL_FAULTS:
            raise StepError(f"fault: one of {', '.join(ALL_FAULTS)}, got {self.fault!r}")
        try:
            check_params(self.fault, dict(self.params))
        except FaultError as exc:
            raise StepError(f"params: {exc}") from None

    def start(self, bench: "Bench") -> None:
        self._first = bench.tick
        bench.inject(self.fault, **dict(self.params))

    def poll(self, bench: "Bench") -> bool:
        n = self.hold_ticks
        return n is None or bench.tick - self._first >= n + 1


@dataclass
class SetParam(Step):
    """Write the tunable parameter ``name`` (:mod:`hil.params`) = ``value``: validated now,
    applied at the next tick (an event there)."""

    name: str = ""
    value: float | None = None

    action = "set_param"
    table_keys = ("name", "value")
    required = ("name", "value")

    def __post_init__(self) -> None:
        from controller.config_file import did_you_mean
        from hil.params import PARAM_NAMES

        super().__post_init__()
        if not self.name:
            raise StepError("name: required for set_param")
        if self.value is None:
            raise StepError("value: required for set_param")
        if self.name not in PARAM_NAMES:
            raise StepError(f"name: unknown parameter {self.name!r}{did_you_mean(self.name, PARAM_NAMES)}")
        number(self.value, "value", error=StepError)

    def start(self, bench: "Bench") -> None:
        bench.params.request(self.name, self.value)


@dataclass
class Compare(Step):
    """Compare a vibration ``metric`` of two earlier moves (labels ``baseline``, ``candidate``):
    ``100·(baseline − candidate)/baseline`` must be at least ``min_reduction_pct`` %. Evaluated
    by the scenario runner between loop runs (from the recording), not in the loop."""

    metric: str = ""
    baseline: str = ""
    candidate: str = ""
    min_reduction_pct: float | None = None

    action = "compare"
    table_keys = ("metric", "baseline", "candidate", "min_reduction_pct")
    required = table_keys
    in_loop = False
    refers_to = ("baseline", "candidate")

    def __post_init__(self) -> None:
        from hil.analysis.report import REPORT_KEYS

        super().__post_init__()
        for k in ("metric", "baseline", "candidate", "min_reduction_pct"):
            if getattr(self, k) in ("", None):
                raise StepError(f"{k}: required for compare")
        if self.metric not in REPORT_KEYS:
            raise StepError(f"metric: one of {', '.join(REPORT_KEYS)}")
        number(self.min_reduction_pct, "min_reduction_pct", -1000.0, 100.0, "%", error=StepError)

    def start(self, bench: "Bench") -> None:
        raise StepError(f"step '{self.label}': a compare is evaluated by the scenario runner, not in a bench run")
