"""Streamed motion on the bench: the ``stream`` step, retargets from Python and parameters.

A :class:`Stream` step (a :class:`hil.steps.Step`; its dataclass fields are its scenario keys)
switches the controller to the online source
(:class:`controller.online.OnlineSource`, ``Source.STREAM``) and feeds it timed targets
(``at_s`` after the step's start; joint ``to_deg``, or Cartesian ``to_xyz_m`` with the
orientation held or ``rpy_deg``; or ``stop = true``: a quick stop, jerk-limited from any state,
that ends the stream). While it runs, more targets come from
:meth:`hil.bench.Bench.retarget` (any thread; the ``hil_bench`` fixture's ``retarget``) and from
the parameters ``motion.stream.target_deg.j1`` … ``j6`` / ``motion.stream.target_xyz_m.x|y|z``
(``robot-hil param set``, Foxglove's parameter panel; registered by :func:`hil.params.bench_params`
on the bench's :class:`StreamState`). Every target goes through one queue
(:class:`StreamState`, one per bench) that the running step drains once per tick, after the
tick: a target due at slot ``k`` is in effect from the tick of slot ``k`` on (a parameter
write, applied at the start of a tick, from the tick after).

Each change is an event (the bench's event stream, :mod:`hil.events`) in the recording at the row it takes effect: ``stream: target …
(Ruckig: T s)`` with Ruckig's duration from the setpoint of the row before, or ``stream: target
refused: <reason>`` (the motion then goes on unchanged); ``stream: target reached`` marks the
row after the one where the setpoint arrived (at rest, exactly on the target); ``stream: quick
stop``. A bench built with ``stream=True`` records the signals of
:func:`hil.signals.stream_signals` (targets, setpoint acceleration, target tool position), its
columns bound by name in the bench's row.

The step is done when every target of its own and every queued retarget is applied, the last is
reached, ``hold_s`` after the start has passed (targets may still come until then), the source
has ended and ``settle_s`` more has passed; its ``timeout_s`` as for other steps.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Any, Mapping, Protocol, Sequence

import numpy as np

from controller.checks import number, numbers, positive
from controller.errors import UserError
from controller.kinematics import fk
from controller.modes import Source
from controller.online import OnlineSource, joint_target, outside_limits
from hil.steps import DEG_SPAN, M_SPAN, SETTLE_MAX_S, STEP_TIMEOUT_MAX_S, Step, StepError
from hil.steps import Bench as StepBench

__all__ = ["Stream", "StreamState", "StreamError", "Target", "TARGET_KEYS", "check_targets"]


class StreamError(UserError):
    """A streamed target was refused (not finite, outside the joint limits, no IK solution)."""


#: the keys of one target table of a ``stream`` step (its ``targets``)
TARGET_KEYS: tuple[str, ...] = ("at_s", "to_deg", "to_xyz_m", "rpy_deg", "stop")
AT_S_MAX = 86400.0
#: a target's vectors: length, bound (beyond any joint range / reach, as the other steps') and unit
_VECTORS = {"to_deg": (6, DEG_SPAN, "deg"), "to_xyz_m": (3, M_SPAN, "m"), "rpy_deg": (3, DEG_SPAN, "deg")}
#: a step's own timeout beyond its last target, hold and settling (s)
_TIMEOUT_MARGIN_S = 30.0


class Bench(StepBench, Protocol):
    """What the stream uses of the bench (:class:`hil.bench.Bench` has it): a step's bench
    (:class:`hil.steps.Bench`) with its signal ``registry`` (the row's columns) and its
    streamed motion ``stream`` (:class:`StreamState`)."""

    registry: Any
    stream: "StreamState"


@dataclass(frozen=True)
class Target:
    """One target: joint angles (rad, 6) or a tool position (m, 3) with an optional orientation
    (roll-pitch-yaw, rad; None: held), due at loop slot ``due_slot``."""

    due_slot: int
    q_rad: tuple[float, ...] | None = None
    xyz_m: tuple[float, ...] | None = None
    rpy_rad: tuple[float, ...] | None = None
    refused: str = ""  # a target refused when it was given: only its event is left to write
    stop: bool = False  # a quick stop (jerk-limited, from any state) instead of a target


def check_targets(targets: Any, space: str, error: type[Exception] = StepError) -> None:
    """Check a ``stream`` step's ``space`` and ``targets`` (tables of :data:`TARGET_KEYS`:
    types, finite, ``at_s`` not decreasing); ``error`` names the key (``targets[1].to_deg``)."""
    if space not in ("joint", "cartesian"):
        raise error(f"space: 'joint' or 'cartesian', got {space!r}")
    if not isinstance(targets, (list, tuple)) or not targets:
        raise error("targets: at least one target table { at_s = ..., to_deg = [...] }")
    want = "to_deg" if space == "joint" else "to_xyz_m"
    other = {"to_deg"} if space == "cartesian" else {"to_xyz_m", "rpy_deg"}
    last = 0.0
    for k, t in enumerate(targets):
        w = f"targets[{k}]"
        if not isinstance(t, Mapping):
            raise error(f"{w}: must be a table")
        for key in t:
            if key not in TARGET_KEYS:
                raise error(f"{w}.{key}: unknown key; known: {', '.join(TARGET_KEYS)}")
        if "stop" in t:
            if t["stop"] is not True or set(t) - {"at_s", "stop"}:
                raise error(f"{w}.stop: a quick stop is {{ at_s = ..., stop = true }} (no target with it)")
        elif want not in t:
            raise error(f"{w}.{want}: required for a {space} target")
        if other & set(t):
            raise error(f"{w}.{sorted(other & set(t))[0]}: not a key of a {space} target")
        at = number(t.get("at_s", 0.0), f"{w}.at_s", 0.0, AT_S_MAX, "s", error=error)
        if at < last:
            raise error(f"{w}.at_s: {at:g} s is before the previous target's {last:g} s")
        last = at
        for key, (n, span, unit) in _VECTORS.items():
            if key in t:
                numbers(t[key], f"{w}.{key}", n, -span, span, unit, error=error)


class StreamState:
    """A bench's streamed motion: the queue of targets (thread-safe :meth:`put` /
    :meth:`retarget`; the rest runs in the loop thread), the target in effect and the stream
    columns of the bench's row (``record``: bound by name from the bench's registry).

    The ``motion.stream.*`` parameters (:func:`hil.params.bench_params`) read and write it
    through :attr:`running`, :meth:`target_q`, :meth:`target_xyz` and :meth:`write`."""

    def __init__(self, bench: "Bench", record: bool) -> None:
        self.bench = bench
        self._lock = threading.Lock()
        self._queue: list[Target] = []
        self.source: OnlineSource | None = None  # the running stream's source
        self.requested: np.ndarray | None = None  # the last joint target given (rad), queued ones included
        self.requested_xyz: np.ndarray | None = None  # its tool position (m)
        self._xyz = np.full(3, math.nan)
        if record:
            reg, J = bench.registry, range(1, 7)
            self._c_target = reg.span([f"stream.joint{i}.target_rad" for i in J])
            self._c_acc = reg.span([f"stream.joint{i}.qdd_set_rad_s2" for i in J])
            self._c_xyz = reg.span([f"stream.target.{a}_m" for a in "xyz"])

    # -------------------------------------------------------------- any thread
    def put(self, target: Target) -> None:
        with self._lock:
            self._queue.append(target)

    @property
    def pending(self) -> int:
        return len(self._queue)

    @property
    def running(self) -> bool:
        """A ``stream`` step's source is running (its target may be written)."""
        return self.source is not None

    def target_q(self) -> np.ndarray:
        """The joint target in effect or last given (rad); the setpoint while no stream runs."""
        if self.source is not None and self.requested is not None:
            return self.requested
        return self.bench.controller.q_set

    def target_xyz(self) -> np.ndarray:
        """The tool position of :meth:`target_q` (m, base frame)."""
        if self.source is not None and self.requested_xyz is not None:
            return self.requested_xyz
        return fk(self.bench.robot, self.bench.controller.q_set)[:3, 3]

    def write(self, **target: Any) -> None:
        """A parameter's retarget (:meth:`retarget` without its own refusal event: the
        parameter write marks its refusal)."""
        self.retarget(**target, event=False)

    def due(self, slot: int) -> list[Target]:
        """The queued targets due at or before ``slot``, in order (removed from the queue)."""
        with self._lock:
            now = [t for t in self._queue if t.due_slot <= slot]
            if now:
                self._queue = [t for t in self._queue if t.due_slot > slot]
        return now

    def retarget(self, to_deg: Sequence[float] | None = None, *, to_xyz_m: Sequence[float] | None = None,
                 rpy_deg: Sequence[float] | None = None, after_s: float = 0.0, stop: bool = False,
                 event: bool = True) -> None:
        """Queue a target for the streamed motion (see :meth:`hil.bench.Bench.retarget`);
        ``event`` False: a refusal raises without its own event."""
        bench = self.bench
        number(after_s, "retarget: after_s", 0.0, AT_S_MAX, "s", error=StreamError)
        due = bench.slot + int(round(after_s / bench.period_s))
        if stop:
            if to_deg is not None or to_xyz_m is not None:
                raise StreamError("retarget: a quick stop (stop=True) takes no target")
            self.put(Target(due, stop=True))
            return
        if (to_deg is None) == (to_xyz_m is None):
            raise StreamError("retarget: give exactly one of to_deg (6 joint angles) or to_xyz_m (3 coordinates)")
        try:
            if to_deg is not None:
                q = np.radians(numbers(to_deg, "retarget: to_deg", 6, -DEG_SPAN, DEG_SPAN, "deg", error=StreamError))
                why = outside_limits(bench.robot, q)
                if why:
                    raise StreamError(f"retarget: {why}")
                target = Target(due, q_rad=tuple(q))
            else:
                xyz = numbers(to_xyz_m, "retarget: to_xyz_m", 3, -M_SPAN, M_SPAN, "m", error=StreamError)
                rpy = None if rpy_deg is None else tuple(np.radians(
                    numbers(rpy_deg, "retarget: rpy_deg", 3, -DEG_SPAN, DEG_SPAN, "deg", error=StreamError)))
                near = self.requested if self.requested is not None else bench.controller.q_set.copy()
                q, why = joint_target(bench.robot, xyz, near, rpy)
                if q is None:
                    raise StreamError(f"retarget: {why}")
                target = Target(due, xyz_m=xyz, rpy_rad=rpy)
        except StreamError as exc:  # refused now; its event is written by the running stream
            if event:
                self.put(Target(due, refused=str(exc).removeprefix("retarget: ")))
            raise
        self.requested = q
        self.requested_xyz = fk(bench.robot, q)[:3, 3].copy()
        self.put(target)

    # -------------------------------------------------------------- loop thread
    def apply(self, target: Target) -> None:
        """Give ``target`` to the running source now; its event (change or refusal) put."""
        bench, src = self.bench, self.source
        put = bench.events.put
        if target.refused:
            why = target.refused
        elif src is None:
            why = "no streamed motion is running"
        elif target.stop:
            src.request_stop()
            put(bench.tick, "stream: quick stop")
            return
        elif target.q_rad is not None:
            why = src.set_target(target.q_rad)
        else:
            q, why = joint_target(bench.robot, target.xyz_m, src.target, target.rpy_rad)
            if q is not None:
                why = src.set_target(q)
        if src is not None and not self._queue:  # what the parameters read: the target in effect
            self.requested = src.target.copy()
            self.requested_xyz = fk(bench.robot, self.requested)[:3, 3].copy()
        if why:
            put(bench.tick, f"stream: target refused: {why}")
            return
        self._xyz = fk(bench.robot, src.target)[:3, 3].copy()
        deg = ", ".join(f"{math.degrees(x):.3f}" for x in src.target)
        put(bench.tick, f"stream: target [{deg}] deg (Ruckig: {src.duration_s:.6f} s)")

    def fill(self, row: np.ndarray) -> None:
        """This tick's stream columns of the bench's row (NaN while no stream runs)."""
        src = self.source
        if src is None:
            row[self._c_target] = math.nan
            row[self._c_acc] = math.nan
            row[self._c_xyz] = math.nan
            return
        row[self._c_target] = src.target
        row[self._c_acc] = src.acc
        row[self._c_xyz] = self._xyz


@dataclass
class Stream(Step):
    """The ``stream`` step (see the module doc). ``targets``: tables with ``at_s`` (s after
    the step's start) and ``to_deg`` (joint space, 6 angles) or ``to_xyz_m`` (m, 3) [+
    ``rpy_deg``] (``space = "cartesian"``), or ``stop = true``; ``speed_scale`` None: the
    bench's ``motion.joint.speed_scale``; ``hold_s`` (s): stream (accept targets) at least that
    long after the start; ``settle_s`` (s) recorded after the source ended. ``timeout_s`` None:
    the last ``at_s`` + ``hold_s`` + ``settle_s`` + 30 s."""

    targets: Sequence[Mapping[str, Any]] = ()
    space: str = "joint"
    speed_scale: float | None = None
    hold_s: float = 0.0
    settle_s: float = 0.0

    action = "stream"
    moves = True
    table_keys = ("space", "targets", "speed_scale", "hold_s", "settle_s", "timeout_s")
    required = ("targets",)

    def __post_init__(self) -> None:
        check_targets(self.targets, self.space)
        self.targets = tuple(dict(t) for t in self.targets)
        number(self.hold_s, "hold_s", 0.0, AT_S_MAX, "s", error=StepError)
        number(self.settle_s, "settle_s", 0.0, SETTLE_MAX_S, "s", error=StepError)
        if self.speed_scale is not None:
            positive(self.speed_scale, "speed_scale", 1.0, error=StepError)
        if self.timeout_s is None:
            last = max(float(t.get("at_s", 0.0)) for t in self.targets)
            self.timeout_s = min(STEP_TIMEOUT_MAX_S, last + self.hold_s + self.settle_s + _TIMEOUT_MARGIN_S)
        super().__post_init__()

    def preflight(self, robot: Any, period_s: float = 0.0, q_from: np.ndarray | None = None) -> tuple[str, str] | None:
        """A joint target outside ``robot``'s joint limits (before the bench starts)."""
        for k, t in enumerate(self.targets):
            if "to_deg" in t and not robot.within_limits(np.radians(t["to_deg"])):
                return f"targets[{k}].to_deg", f"outside the joint limits of {robot.name}"
        return None

    def _own(self, bench: "Bench", s0: int) -> list[Target]:
        out = []
        for t in self.targets:
            due = s0 + int(round(float(t.get("at_s", 0.0)) / bench.period_s))
            if t.get("stop"):
                out.append(Target(due, stop=True))
            elif self.space == "joint":
                out.append(Target(due, q_rad=tuple(np.radians(t["to_deg"]))))
            else:
                rpy = t.get("rpy_deg")
                out.append(Target(due, xyz_m=tuple(float(x) for x in t["to_xyz_m"]),
                                  rpy_rad=None if rpy is None else tuple(np.radians(rpy))))
        return out

    def start(self, bench: "Bench") -> None:
        ctl = bench.controller
        ctl._require_enabled("stream")
        scale = bench.defaults.joint_speed_scale if self.speed_scale is None else self.speed_scale
        robot, dt = bench.robot, bench.period_s
        joints = [t["to_deg"] for t in self.targets if "to_deg" in t]
        if joints and not self.targets[-1].get("stop"):  # the goal of expect.final_position_tol_m
            self.goal = fk(robot, np.radians(joints[-1]))
        ctl.modes.command(Source.STREAM, lambda q: OnlineSource(robot, q, dt, scale), "stream", "queue")
        self._s0 = bench.slot
        self._todo = self._own(bench, self._s0)
        self._last_due = max(t.due_slot for t in self._todo)
        self._hold_end = self._s0 + int(round(self.hold_s / dt))
        self._settle_ticks = int(round(self.settle_s / dt))
        self._ended_tick: int | None = None
        self._reached = True
        self._bench = bench
        if self._source() is not None:
            self._apply_due(bench.slot)

    def _source(self) -> OnlineSource | None:
        """The running stream's source (None before it started or after it ended)."""
        bench = self._bench
        modes = bench.controller.modes
        src = modes.active if modes.source is Source.STREAM else None
        bench.stream.source = src if isinstance(src, OnlineSource) else None
        return bench.stream.source

    def _apply_due(self, slot: int) -> None:
        """Apply this step's and the queue's targets due at ``slot`` (in effect from its tick)."""
        st = self._bench.stream
        mine = [t for t in self._todo if t.due_slot <= slot]
        self._todo = self._todo[len(mine):]
        for t in sorted(mine + st.due(slot), key=lambda t: t.due_slot):
            st.apply(t)
        if st.source is not None and not st.source.at_target:
            self._reached = False

    def poll(self, bench: "Bench") -> bool:
        src = self._source()
        if src is not None:
            if not self._reached and src.at_target:
                self._reached = True
                bench.events.put(bench.tick, "stream: target reached")  # the row after its arrival
            if self._ended_tick is None:
                self._apply_due(bench.slot)
                if (not self._todo and bench.stream.pending == 0 and src.at_target and bench.slot >= self._hold_end
                        and bench.slot > self._last_due):
                    src.finish()
            return False
        if not bench.controller.idle:
            return False  # queued behind another motion
        if self._ended_tick is None:
            self._ended_tick = bench.tick
        return bench.tick - self._ended_tick >= self._settle_ticks
