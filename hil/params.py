"""Tunable parameters by name, changed while a run goes on, applied at a tick boundary.

One registry per bench (:func:`bench_params`): each :class:`Param` has a name
(``position_loop.kp_1_s.j1``), a unit, a range, a type and whether it may change while the
robot moves. A write from any thread (:meth:`ParamRegistry.request`, the param server, the
Foxglove parameter panel, a scenario step) is validated at once — type, range, "not during
motion" — and refused with a :class:`ParamError` naming the reason, or queued; the bench applies
the queue atomically at the start of its next tick (:meth:`ParamRegistry.apply_pending`), and
every change becomes an event ``param NAME old → new`` in the recording at that tick (writes
queued between runs are applied at the start of the next run, before it plans and records).

Besides the position loop, the registry holds the bench's defaults — it owns them, the bench
reads them (:attr:`ParamRegistry.defaults`, :attr:`ParamRegistry.fault_defaults`): what a step
or a fault injection uses when it does not name its own value (:class:`MotionDefaults`,
``fault.*``; a write changes the next step that reads it, never the running one) — and
``record.signals``, the recording's selection (a list parameter, before the recording starts) —
and the streamed motion's target (``motion.stream.target_deg.j1`` … ``j6``,
``motion.stream.target_xyz_m.x|y|z``, :mod:`hil.stream_step`; written while a ``stream`` step
runs, each write a retarget).

The registry never sees the bench: :func:`bench_params` is given the objects it tunes (the
controller, whose position loop takes a write through ``PositionLoop.reconfigure``, the robot
for the ranges, the recorder for ``record.signals``, the streamed motion for ``motion.stream.*``), and :meth:`ParamRegistry.apply_pending`
reports each change to a function (the bench's event stream).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, replace
from typing import Any, Callable, Protocol

import numpy as np

from controller.errors import UserError
from controller.motion import JOG_MAX_SPEED_M_S, JOG_MAX_SPEED_RAD_S, CartesianLimits

__all__ = ["FAULT_PARAMS", "PARAM_NAMES", "STREAM_PARAM_NAMES", "MotionDefaults", "Param", "ParamError",
           "ParamRegistry", "Streamed", "bench_params", "motion_bounds", "value_text"]


class ParamError(UserError):
    """A parameter write was refused (unknown name, wrong type, out of range, during motion)."""


@dataclass(frozen=True)
class Param:
    """One tunable parameter. ``get()`` reads the live value; ``set(v)`` applies it (loop thread
    only, at a tick boundary). ``lo``/``hi``: the closed range, in ``unit`` (a ``str``
    parameter, a comma-separated list, has none: its ``check`` says what it accepts)."""

    name: str
    unit: str
    lo: float
    hi: float
    get: Callable[[], float]
    set: Callable[[float], None]
    kind: type = float
    during_motion: bool = True
    doc: str = ""
    #: an extra check of the converted value (raises :class:`ParamError`), e.g. a fault's own
    check: Callable[[Any], None] | None = None

    def describe(self) -> dict[str, Any]:
        """Plain-data description (for ``param list`` and clients)."""
        ranged = self.kind is not str
        return {"name": self.name, "unit": self.unit, "min": self.lo if ranged else None,
                "max": self.hi if ranged else None,
                "type": self.kind.__name__, "during_motion": self.during_motion,
                "value": self.get(), "doc": self.doc}


class ParamRegistry:
    """Named parameters + a queue of validated writes, applied by the loop thread."""

    def __init__(self, moving: Callable[[], bool] = lambda: False) -> None:
        self._params: dict[str, Param] = {}
        self._pending: list[tuple[Param, float]] = []
        self._lock = threading.Lock()
        self._moving = moving
        #: every applied change: (tick, name, old, new)
        self.changes: list[tuple[int, str, float, float]] = []
        #: the step defaults in force (replaced, a new object, by every write of one)
        self.defaults = MotionDefaults()
        #: fault -> {key: value}: the defaults of the next injections (hil.faults)
        self.fault_defaults: dict[str, dict[str, Any]] = {}

    def add(self, p: Param) -> Param:
        if p.name in self._params:
            raise ValueError(f"parameter '{p.name}' registered twice")
        self._params[p.name] = p
        return p

    def names(self) -> list[str]:
        return sorted(self._params)

    def __contains__(self, name: str) -> bool:
        return name in self._params

    def param(self, name: str) -> Param:
        try:
            return self._params[name]
        except KeyError:
            from controller.config_file import did_you_mean

            raise ParamError(f"unknown parameter '{name}'{did_you_mean(name, self._params)}") from None

    def get(self, name: str) -> float:
        return self.param(name).get()

    def describe(self) -> list[dict[str, Any]]:
        return [self._params[n].describe() for n in self.names()]

    def validate(self, name: str, value: Any) -> tuple[Param, float]:
        """The parameter and the value converted to its type, or :class:`ParamError`."""
        p = self.param(name)
        if p.kind is str:
            return p, self._validate_text(p, value)
        if isinstance(value, str):
            try:
                value = int(value) if p.kind is int else float(value)
            except ValueError:
                raise ParamError(f"{name}: must be {'an integer' if p.kind is int else 'a number'}, "
                                 f"got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamError(f"{name}: must be a number, got {type(value).__name__} {value!r}")
        if p.kind is int and float(value) != int(value):
            raise ParamError(f"{name}: must be an integer, got {value!r}")
        v = p.kind(value)
        if not math.isfinite(v) or not p.lo <= v <= p.hi:
            raise ParamError(f"{name}: {v:g} {p.unit} is outside [{p.lo:g}, {p.hi:g}] {p.unit}")
        if p.check is not None:
            p.check(v)
        if not p.during_motion and self._moving():
            raise ParamError(f"{name}: may not change during motion (the robot is moving); "
                             "set it while the robot stands still")
        return p, v

    def _validate_text(self, p: Param, value: Any) -> str:
        """A list parameter: a string ``"a, b"`` or a list of strings, as ``"a,b"``."""
        items = value.split(",") if isinstance(value, str) else value
        if not isinstance(items, (list, tuple)) or not all(isinstance(x, str) for x in items):
            raise ParamError(f"{p.name}: must be a comma-separated string or a list of strings, "
                             f"got {type(value).__name__} {value!r}")
        text = ",".join(x.strip() for x in items if x.strip())
        if not text:
            raise ParamError(f"{p.name}: must name at least one item")
        if not p.during_motion and self._moving():
            raise ParamError(f"{p.name}: may not change during motion (the robot is moving); "
                             "set it while the robot stands still")
        if p.check is not None:
            p.check(text)
        return text

    def request(self, name: str, value: Any) -> float:
        """Validate and queue a write (any thread); returns the value that will be applied."""
        p, v = self.validate(name, value)
        with self._lock:
            self._pending.append((p, v))
        return v

    def pending_value(self, name: str) -> float | None:
        """The last queued value of ``name`` not yet applied (None: nothing queued)."""
        with self._lock:
            for p, v in reversed(self._pending):
                if p.name == name:
                    return v
        return None

    @property
    def pending(self) -> int:
        return len(self._pending)

    def apply_pending(self, tick: int, emit: Callable[[int, str], None]) -> None:
        """Apply the queued writes (loop thread, start of tick ``tick``); each change (or a
        refusal) is an event ``emit(tick, text)``."""
        if not self._pending:  # the hot path: one attribute read when nothing is queued
            return
        with self._lock:
            todo, self._pending = self._pending, []
        marks = []  # after every write: a mark may start the recording (record.signals first)
        for p, v in todo:
            if not p.during_motion and self._moving():  # it started moving since the request
                marks.append(f"param {p.name} refused: may not change during motion")
                continue
            old = p.get()
            try:
                p.set(v)
            except ParamError as exc:  # its state changed since the request (e.g. recording)
                marks.append(f"param {p.name} refused: {exc}")
                continue
            self.changes.append((tick, p.name, old, v))
            marks.append(f"param {p.name} {value_text(old)} → {value_text(v)}")
        for label in marks:
            emit(tick, label)


def value_text(v: Any) -> str:
    """A parameter value as text (``%g`` for numbers)."""
    return v if isinstance(v, str) else f"{v:g}"


# ---------------------------------------------------------------------------- bench defaults
@dataclass(frozen=True)
class MotionDefaults:
    """What a bench step uses when it does not name its own value (SI units).

    ``v_max_mps``/``a_max_mps2``/``j_max_mps3``: translation limits of line moves without
    their own (rotation limits stay :class:`CartesianLimits`'); ``joint_speed_scale`` /
    ``home_speed_scale``: fraction of each joint's speed limit for joint moves / homing without
    their own ``speed_scale``; ``shaper_hz`` / ``shaper_zeta``: tuning of a move that names a
    shaper kind but not its frequency / damping (``shaper_hz`` 0: none, the move must name it);
    ``jog_speed_mps`` / ``jog_speed_rad_s``: speed of a jog without its own (translation /
    rotation axes)."""

    v_max_mps: float = CartesianLimits.v_max
    a_max_mps2: float = CartesianLimits.a_max
    j_max_mps3: float = CartesianLimits.j_max
    joint_speed_scale: float = 0.5
    home_speed_scale: float = 0.25
    shaper_hz: float = 0.0
    shaper_zeta: float = 0.0
    jog_speed_mps: float = 0.05
    jog_speed_rad_s: float = 0.2

    def cartesian_limits(self) -> CartesianLimits:
        """The line-move limits of these defaults."""
        return CartesianLimits(v_max=self.v_max_mps, a_max=self.a_max_mps2, j_max=self.j_max_mps3)

    def shaper_tuning(self, shaper: str | None, hz: float | None, zeta: float | None
                      ) -> tuple[float | None, float]:
        """``(shaper_hz, shaper_zeta)`` of a move: its own where named, else these defaults."""
        if hz is None and shaper is not None and self.shaper_hz > 0:
            hz = self.shaper_hz
        return hz, (self.shaper_zeta if zeta is None else zeta)


def motion_bounds(robot: Any) -> dict[str, float]:
    """Upper bounds of the tool's motion from the robot file (SI): joint j moves the tool at
    most ``ω_j·r_j``, ``r_j`` ≤ the link lengths (|a|, |d|) beyond joint j plus the tool offset;
    ``v_mps`` = Σ ω_j·r_j with the joint speed limits, ``a_mps2`` / ``j_mps3`` the same with the
    joint planners' acceleration / jerk limits of the robot file, ``w_rad_s`` = Σ ω_j."""
    mdh = np.asarray(robot.mdh, dtype=float)
    tool = float(np.linalg.norm(np.asarray(robot.tool, dtype=float)[:3, 3]))
    lengths = np.abs(mdh[:, 0]) + np.abs(mdh[:, 2])
    r = np.array([lengths[j:].sum() + tool for j in range(6)])
    w = np.asarray(robot.max_joint_speed, dtype=float)
    acc = np.asarray(robot.max_joint_accel, dtype=float)
    jerk = np.asarray(robot.max_joint_jerk, dtype=float)
    return {"v_mps": float(w @ r), "a_mps2": float(acc @ r), "j_mps3": float(jerk @ r), "w_rad_s": float(w.sum())}


# fault parameters with a numeric default (hil.faults.PARAMETERS): the bench's defaults for the
# next injection of that fault that does not name its own value
FAULT_PARAMS: tuple[tuple[str, str, str], ...] = (
    ("encoder_glitch", "counts", "counts"), ("encoder_freeze", "ticks", "ticks"),
    ("drive_fault", "ticks", "ticks"), ("overrun_burst", "ticks", "ticks"),
    ("overrun_burst", "stall_ms", "ms"), ("can_drop", "axis", "1"), ("can_drop", "frames", "frames"),
    ("can_delay", "us", "us"), ("serial_checksum", "count", "frames"))


def _fault_check(fault: str, key: str) -> Callable[[float], None]:
    from hil.faults import PARAMETERS, FaultError

    check = PARAMETERS[fault][key][1]

    def run(v: float) -> None:
        try:
            check(key, v)
        except FaultError as exc:
            raise ParamError(f"fault.{fault}.{key}: {exc}") from None
    return run


# ---------------------------------------------------------------------------- the bench's set
class Tuned(Protocol):
    """What :func:`bench_params` tunes of a controller: ``idle`` (not moving) and ``loop``, a
    position loop with ``config`` and ``reconfigure(config)``."""

    idle: bool
    loop: Any


class Recorded(Protocol):
    """What ``record.signals`` needs of a recorder: its ``registry`` (the row's signals),
    ``started`` and the ``selection`` it will record."""

    registry: Any
    started: bool
    selection: Any


class Streamed(Protocol):
    """What the ``motion.stream.*`` parameters need of a bench's streamed motion
    (:class:`hil.stream_step.StreamState`): ``running`` (a ``stream`` step runs), the joint
    target in effect ``target_q()`` (rad; the setpoint while none runs), its tool position
    ``target_xyz()`` (m) and ``write(to_deg=...)`` / ``write(to_xyz_m=...)``, a retarget
    (a refusal: a :class:`~controller.errors.UserError`)."""

    running: bool

    def target_q(self) -> Any: ...

    def target_xyz(self) -> Any: ...

    def write(self, **target: Any) -> None: ...


def _loop_setter(ctl: Tuned, key: str, index: int | None) -> Callable[[float], None]:
    def set_(v: float) -> None:
        loop = ctl.loop
        cur = getattr(loop.config, key)
        new = v if index is None else tuple(v if i == index else c for i, c in enumerate(cur))
        loop.reconfigure(replace(loop.config, **{key: new}))  # validated by the config itself
    return set_


def _defaults_param(reg: ParamRegistry, name: str, key: str, unit: str, lo: float, hi: float,
                    doc: str) -> Param:
    def set_(v: float) -> None:
        reg.defaults = replace(reg.defaults, **{key: v})
    return Param(name, unit, lo, hi, lambda: float(getattr(reg.defaults, key)), set_, doc=doc)


def _fault_param(reg: ParamRegistry, fault: str, key: str, unit: str) -> Param:
    from hil.faults import PARAMETERS

    default = PARAMETERS[fault][key][0]
    if key == "axis":
        lo, hi = 1.0, 6.0
    elif key == "stall_ms":
        lo, hi = 0.0, 1e4
    else:
        lo, hi = (-(1 << 31) if key == "counts" else 0.0), float((1 << 31) - 1)

    def get() -> float:
        return reg.fault_defaults.get(fault, {}).get(key, default)

    def set_(v: float) -> None:
        reg.fault_defaults = {**reg.fault_defaults, fault: {**reg.fault_defaults.get(fault, {}), key: v}}
    kind = float if isinstance(default, float) else int
    return Param(f"fault.{fault}.{key}", unit, float(lo), hi, get, set_, kind=kind,
                 check=_fault_check(fault, key),
                 doc=f"{fault}'s '{key}' at its next injection that does not name it")


def bench_params(ctl: Tuned, robot: Any, recorder: Recorded, stream: Streamed | None = None) -> ParamRegistry:
    """The tunable parameters of a bench: its controller ``ctl``'s position loop, the defaults
    of its steps (:class:`MotionDefaults`, ranges within ``robot``'s :func:`motion_bounds`), of
    its fault injections, the signals its ``recorder`` records and (given) the target of its
    streamed motion ``stream``."""
    reg = ParamRegistry(moving=lambda: not ctl.idle)
    for j in range(6):
        reg.add(Param(f"position_loop.kp_1_s.j{j + 1}", "1/s", 0.1, 1000.0,
                      (lambda j=j: float(ctl.loop.config.kp_1_s[j])), _loop_setter(ctl, "kp_1_s", j),
                      doc=f"position-loop proportional gain, joint {j + 1}"))
    reg.add(Param("position_loop.velocity_feedforward", "1", 0.0, 1.0,
                  lambda: float(ctl.loop.config.velocity_feedforward),
                  _loop_setter(ctl, "velocity_feedforward", None), doc="velocity feed-forward factor"))
    for j in range(6):
        reg.add(Param(f"position_loop.following_error_limit_rad.j{j + 1}", "rad", 1e-4, 1.0,
                      (lambda j=j: float(ctl.loop.config.following_error_limit_rad[j])),
                      _loop_setter(ctl, "following_error_limit_rad", j), during_motion=False,
                      doc=f"following-error fault limit, joint {j + 1}"))
    b = motion_bounds(robot)
    for name, key, unit, lo, hi, doc in (
            ("motion.cartesian.v_max_mps", "v_max_mps", "m/s", 1e-3, b["v_mps"],
             "line-move speed limit of moves without their own v_max"),
            ("motion.cartesian.a_max_mps2", "a_max_mps2", "m/s^2", 1e-2, b["a_mps2"],
             "line-move acceleration limit of moves without their own a_max"),
            ("motion.cartesian.j_max_mps3", "j_max_mps3", "m/s^3", 1e-1, b["j_mps3"],
             "line-move jerk limit of moves without their own j_max"),
            ("motion.joint.speed_scale", "joint_speed_scale", "1", 0.01, 1.0,
             "fraction of the joint speed limits of joint moves without their own speed_scale"),
            ("motion.home.speed_scale", "home_speed_scale", "1", 0.01, 1.0,
             "fraction of the joint speed limits of homing"),
            ("shaper.hz", "shaper_hz", "Hz", 0.0, 200.0,
             "frequency of a move's shaper when it names none (0: none, the move must)"),
            ("shaper.zeta", "shaper_zeta", "1", 0.0, 0.99,
             "damping ratio of a move's shaper when it names none"),
            ("jog.speed_mps", "jog_speed_mps", "m/s", 1e-3, min(b["v_mps"], JOG_MAX_SPEED_M_S),
             "speed of a jog along x/y/z without its own speed"),
            ("jog.speed_rad_s", "jog_speed_rad_s", "rad/s", 1e-3, min(b["w_rad_s"], JOG_MAX_SPEED_RAD_S),
             "speed of a jog about rx/ry/rz without its own speed")):
        reg.add(_defaults_param(reg, name, key, unit, lo, hi, doc))
    for fault, key, unit in FAULT_PARAMS:
        reg.add(_fault_param(reg, fault, key, unit))
    reg.add(_record_param(recorder))
    if stream is not None:
        for p in _stream_params(robot, stream):
            reg.add(p)
    return reg


def _stream_params(robot: Any, stream: Streamed) -> list[Param]:
    """``motion.stream.target_deg.j1`` … ``j6`` (deg, within the joint's limits) and
    ``motion.stream.target_xyz_m.x|y|z`` (m, within the robot's reach): read the target in
    effect (the setpoint while no stream runs); a write, while a ``stream`` step runs, is a
    retarget of that one coordinate (applied at the tick boundary, an event there)."""
    def running(name: str) -> None:
        if not stream.running:
            raise ParamError(f"{name}: no streamed motion is running (it is written while a 'stream' step runs)")

    def write(name: str, **target: Any) -> None:
        running(name)
        try:
            stream.write(**target)
        except UserError as exc:
            raise ParamError(f"{name}: {exc}") from None

    out = []
    lim = np.degrees(robot.joint_limits)
    for j in range(6):
        name = STREAM_PARAM_NAMES[j]

        def set_j(v: float, j: int = j, name: str = name) -> None:
            q = np.degrees(stream.target_q()).copy()
            q[j] = v
            write(name, to_deg=q)
        out.append(Param(name, "deg", float(lim[j, 0]), float(lim[j, 1]),
                         (lambda j=j: float(math.degrees(stream.target_q()[j]))), set_j,
                         check=(lambda _v, name=name: running(name)),
                         doc=f"streamed joint target, joint {j + 1} (while a stream step runs)"))
    mdh = np.asarray(robot.mdh, dtype=float)
    reach = float(np.abs(mdh[:, 0]).sum() + np.abs(mdh[:, 2]).sum() + np.linalg.norm(robot.tool[:3, 3])
                  + np.linalg.norm(robot.base[:3, 3]))
    for k, a in enumerate("xyz"):
        name = STREAM_PARAM_NAMES[6 + k]

        def set_x(v: float, k: int = k, name: str = name) -> None:
            p = np.array(stream.target_xyz(), dtype=float)
            p[k] = v
            write(name, to_xyz_m=p)
        out.append(Param(name, "m", -reach, reach, (lambda k=k: float(stream.target_xyz()[k])), set_x,
                         check=(lambda _v, name=name: running(name)),
                         doc=f"streamed tool target, {a} (base frame, orientation held; while a stream step runs)"))
    return out


def _record_param(recorder: Recorded) -> Param:
    """``record.signals``: the signals the bench's recording will hold (names / globs of
    ``robot-hil signals``), for a recording not started yet."""
    state = {"globs": "*"}

    def check(text: str) -> None:
        if recorder.started:
            raise ParamError("record.signals: the recording has started and keeps its signals to "
                             "the end; set it before the bench's first run")
        try:
            recorder.registry.select(text.split(","))
        except ValueError as exc:
            raise ParamError(f"record.signals: {exc}") from None

    def set_(text: str) -> None:
        check(text)
        recorder.selection = recorder.registry.select(text.split(","))
        state["globs"] = text
    return Param("record.signals", "", math.nan, math.nan, lambda: state["globs"], set_, kind=str,
                 during_motion=False, check=check,
                 doc="signals the recording holds (globs); before the first run")


#: the streamed motion's target parameters (registered when the bench has a streamed motion)
STREAM_PARAM_NAMES: tuple[str, ...] = tuple([f"motion.stream.target_deg.j{j}" for j in range(1, 7)]
                                            + [f"motion.stream.target_xyz_m.{a}" for a in "xyz"])

#: the names :func:`bench_params` registers (for checking scenario files before a bench exists)
PARAM_NAMES: tuple[str, ...] = tuple(
    [f"position_loop.kp_1_s.j{j}" for j in range(1, 7)] + ["position_loop.velocity_feedforward"]
    + [f"position_loop.following_error_limit_rad.j{j}" for j in range(1, 7)]
    + ["motion.cartesian.v_max_mps", "motion.cartesian.a_max_mps2", "motion.cartesian.j_max_mps3",
       "motion.joint.speed_scale", "motion.home.speed_scale", "shaper.hz", "shaper.zeta",
       "jog.speed_mps", "jog.speed_rad_s"]
    + [f"fault.{f}.{k}" for f, k, _ in FAULT_PARAMS] + ["record.signals"] + list(STREAM_PARAM_NAMES))
