"""Streamed motion on the bench: the ``stream`` step, retargets from Python and parameters.

A :class:`Stream` step switches the controller to the online source
(:class:`controller.online.OnlineSource`, ``Source.STREAM``) and feeds it timed targets
(``at_s`` after the step's start; joint ``to_deg``, or Cartesian ``to_xyz_m`` with the
orientation held or ``rpy_deg``; or ``stop = true``: a quick stop, jerk-limited from any state,
that ends the stream). While it runs, more targets come from
:meth:`hil.bench.Bench.retarget` (any thread; the ``hil_bench`` fixture's ``retarget``) and from
the parameters ``motion.stream.target_deg.j1`` … ``j6`` / ``motion.stream.target_xyz_m.x|y|z``
(``robot-hil param set``, Foxglove's parameter panel). Every target goes through one queue
(:class:`StreamState`, one per bench) that the running step drains once per tick, after the
tick: a target due at slot ``k`` is in effect from the tick of slot ``k`` on (a parameter
write, applied at the start of a tick, from the tick after).

Each change is an event in the recording at the row it takes effect: ``stream: target …
(Ruckig: T s)`` with Ruckig's duration from the setpoint of the row before, or ``stream: target
refused: <reason>`` (the motion then goes on unchanged); ``stream: target reached`` marks the
row after the one where the setpoint arrived (at rest, exactly on the target); ``stream: quick
stop``. A bench built with ``stream=True`` records the signals of
:func:`hil.signals.stream_signals` (targets, setpoint acceleration, target tool position).

The step is done when every target of its own and every queued retarget is applied, the last is
reached, ``hold_s`` after the start has passed (targets may still come until then), the source
has ended and ``settle_s`` more has passed; its ``timeout_s`` as for other steps.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping, Sequence

import numpy as np

from controller.checks import number, numbers
from controller.kinematics import fk
from controller.modes import Source
from controller.online import OnlineSource, joint_target
from controller.errors import UserError
from hil.bench import Step

if TYPE_CHECKING:  # pragma: no cover
    from hil.bench import Bench

__all__ = ["Stream", "StreamState", "StreamError", "Target", "STREAM_KEYS", "TARGET_KEYS", "stream_params",
           "STREAM_PARAM_NAMES", "targets_from_spec"]


class StreamError(UserError):
    """A streamed target was refused (not finite, outside the joint limits, no IK solution)."""


#: the keys of a ``stream`` step (the scenario schema, ``hil.scenario.ACTIONS``) and of one target
STREAM_KEYS: dict[str, type] = {"space": str, "targets": list, "speed_scale": float, "hold_s": float,
                                "settle_s": float, "timeout_s": float}
TARGET_KEYS: dict[str, type] = {"at_s": float, "to_deg": list, "to_xyz_m": list, "rpy_deg": list, "stop": bool}
AT_S_MAX = 86400.0
#: a target's vectors: length, bound (beyond any joint range / reach) and unit
_VECTORS = {"to_deg": (6, 720.0, "deg"), "to_xyz_m": (3, 10.0, "m"), "rpy_deg": (3, 720.0, "deg")}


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


def targets_from_spec(spec: Mapping[str, Any], where: str, error: type[UserError]) -> list[dict[str, Any]]:
    """Check a ``stream`` step's ``space`` and ``targets`` (types, finite, ``at_s`` rising);
    ``error`` names ``where`` and the key. Returns the targets."""
    space = spec.get("space", "joint")
    if space not in ("joint", "cartesian"):
        raise error(f"{where}.space': 'joint' or 'cartesian', got {space!r}")
    targets = spec.get("targets")
    if not isinstance(targets, list) or not targets:
        raise error(f"{where}.targets': at least one target table {{ at_s = ..., to_deg = [...] }}")
    want = "to_deg" if space == "joint" else "to_xyz_m"
    last = 0.0
    for k, t in enumerate(targets):
        w = f"{where}.targets[{k}]"
        if not isinstance(t, dict):
            raise error(f"{w}': must be a table")
        for key in t:
            if key not in TARGET_KEYS:
                raise error(f"{w}.{key}': unknown key; known: {', '.join(TARGET_KEYS)}")
        if "stop" in t:
            if t["stop"] is not True or set(t) - {"at_s", "stop"}:
                raise error(f"{w}.stop': a quick stop is {{ at_s = ..., stop = true }} (no target with it)")
        elif want not in t:
            raise error(f"{w}.{want}': required for a {space} target")
        other = {"to_deg"} if space == "cartesian" else {"to_xyz_m", "rpy_deg"}
        if other & set(t):
            raise error(f"{w}.{sorted(other & set(t))[0]}': not a key of a {space} target")
        at = number(t.get("at_s", 0.0), f"{w}.at_s' (after the step's start)", 0.0, AT_S_MAX, "s", error=error)
        if at < last:
            raise error(f"{w}.at_s': {at:g} s is before the previous target's {last:g} s")
        last = at
        for key, (n, span, unit) in _VECTORS.items():
            if key in t:
                numbers(t[key], f"{w}.{key}'", n, -span, span, unit, error=error)
    return targets


class StreamState:
    """A bench's stream queue and recorded values (thread-safe :meth:`put`; the rest runs in
    the loop thread)."""

    def __init__(self, bench: "Bench", record: bool) -> None:
        self.bench = bench
        self._lock = threading.Lock()
        self._queue: list[Target] = []
        self.source: OnlineSource | None = None  # the running stream's source
        self.requested: np.ndarray | None = None  # the last joint target given (rad), queued ones included
        self.requested_xyz: np.ndarray | None = None  # its tool position (m)
        self._col = bench.registry.index("stream.joint1.target_rad") if record else -1
        self._xyz = np.full(3, math.nan)

    # -------------------------------------------------------------- any thread
    def put(self, target: Target) -> None:
        with self._lock:
            self._queue.append(target)

    @property
    def pending(self) -> int:
        return len(self._queue)

    def due(self, slot: int) -> list[Target]:
        """The queued targets due at or before ``slot``, in order (removed from the queue)."""
        with self._lock:
            now = [t for t in self._queue if t.due_slot <= slot]
            if now:
                self._queue = [t for t in self._queue if t.due_slot > slot]
        return now

    # -------------------------------------------------------------- loop thread
    def apply(self, target: Target) -> None:
        """Give ``target`` to the running source now; its event (change or refusal) marked."""
        bench, src = self.bench, self.source
        if target.refused:
            why = target.refused
        elif src is None:
            why = "no streamed motion is running"
        elif target.stop:
            src.request_stop()
            bench.recorder.mark(bench.tick, "stream: quick stop")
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
            bench.recorder.mark(bench.tick, f"stream: target refused: {why}")
            return
        self._xyz = fk(bench.robot, src.target)[:3, 3].copy()
        deg = ", ".join(f"{math.degrees(x):.3f}" for x in src.target)
        bench.recorder.mark(bench.tick, f"stream: target [{deg}] deg (Ruckig: {src.duration_s:.6f} s)")

    def fill(self, row: np.ndarray) -> None:
        """This tick's stream columns of the bench's row (NaN while no stream runs)."""
        c, src = self._col, self.source
        if src is None:
            row[c:c + 15] = math.nan
            return
        row[c:c + 6] = src.target
        row[c + 6:c + 12] = src.acc
        row[c + 12:c + 15] = self._xyz


def retarget(bench: "Bench", to_deg: Sequence[float] | None = None, *, to_xyz_m: Sequence[float] | None = None,
             rpy_deg: Sequence[float] | None = None, after_s: float = 0.0, stop: bool = False,
             event: bool = True) -> None:
    """Queue a target for the streamed motion (see :meth:`hil.bench.Bench.retarget`); ``event``
    False: a refusal raises without its own event (a parameter write marks its refusal)."""
    st: StreamState = bench.stream
    number(after_s, "retarget: after_s", 0.0, AT_S_MAX, "s", error=StreamError)
    if stop:
        if to_deg is not None or to_xyz_m is not None:
            raise StreamError("retarget: a quick stop (stop=True) takes no target")
        st.put(Target(bench.slot + int(round(after_s / bench.period_s)), stop=True))
        return
    if (to_deg is None) == (to_xyz_m is None):
        raise StreamError("retarget: give exactly one of to_deg (6 joint angles) or to_xyz_m (3 coordinates)")
    due = bench.slot + int(round(after_s / bench.period_s))
    try:
        if to_deg is not None:
            q = np.radians(numbers(to_deg, "retarget: to_deg", 6, -720.0, 720.0, "deg", error=StreamError))
            lim = bench.robot.joint_limits
            bad = np.nonzero((q < lim[:, 0]) | (q > lim[:, 1]))[0]
            if bad.size:
                i = int(bad[0])
                raise StreamError(f"retarget: joint {i + 1} target {math.degrees(q[i]):.2f} deg is outside "
                                  f"[{math.degrees(lim[i, 0]):.1f}, {math.degrees(lim[i, 1]):.1f}] deg")
            target = Target(due, q_rad=tuple(q))
            st.requested = q
        else:
            xyz = numbers(to_xyz_m, "retarget: to_xyz_m", 3, -10.0, 10.0, "m", error=StreamError)
            rpy = None if rpy_deg is None else tuple(np.radians(numbers(rpy_deg, "retarget: rpy_deg", 3, -720.0, 720.0,
                                                                        "deg", error=StreamError)))
            near = st.requested if st.requested is not None else bench.controller.q_set.copy()
            q, why = joint_target(bench.robot, xyz, near, rpy)
            if q is None:
                raise StreamError(f"retarget: {why}")
            target = Target(due, xyz_m=xyz, rpy_rad=rpy)
            st.requested = q
    except StreamError as exc:  # refused now; its event is written by the running stream
        if event:
            st.put(Target(due, refused=str(exc).removeprefix("retarget: ")))
        raise
    st.requested_xyz = fk(bench.robot, st.requested)[:3, 3].copy()
    st.put(target)


class Stream(Step):
    """The ``stream`` step (see the module doc). ``targets``: dicts with ``at_s`` and ``to_deg``
    (joint space) or ``to_xyz_m`` (+ ``rpy_deg``) (``space = "cartesian"``); ``speed_scale``
    None: the bench's ``motion.joint.speed_scale``."""

    def __init__(self, targets: Sequence[Mapping[str, Any]], space: str = "joint", speed_scale: float | None = None,
                 hold_s: float = 0.0, settle_s: float = 0.0, timeout_s: float | None = None,
                 label: str = "stream") -> None:
        targets_from_spec({"space": space, "targets": list(targets)}, "key 'stream", StreamError)
        self.targets = [dict(t) for t in targets]
        self.space = space
        self.speed_scale = speed_scale
        self.hold_s = float(hold_s)
        self.settle_s = float(settle_s)
        self.label = label
        last = max(float(t.get("at_s", 0.0)) for t in self.targets)
        self.timeout_s = float(timeout_s) if timeout_s is not None else last + self.hold_s + self.settle_s + 30.0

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
                bench.recorder.mark(bench.tick, "stream: target reached")  # the row after its arrival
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


# ---------------------------------------------------------------------------- parameters
STREAM_PARAM_NAMES = tuple([f"motion.stream.target_deg.j{j}" for j in range(1, 7)]
                           + [f"motion.stream.target_xyz_m.{a}" for a in "xyz"])


def stream_params(bench: "Bench") -> list:
    """``motion.stream.target_deg.j1`` … ``j6`` (deg, within the joint's limits) and
    ``motion.stream.target_xyz_m.x|y|z`` (m, within the robot's reach): read the target in
    effect (the setpoint while no stream runs); a write, while a ``stream`` step runs, is a
    retarget of that one coordinate (applied at the tick boundary, an event there)."""
    from hil.params import Param, ParamError

    robot, st = bench.robot, bench.stream

    def running(name: str) -> None:
        if st.source is None:
            raise ParamError(f"{name}: no streamed motion is running (it is written while a 'stream' step runs)")

    def joint_now() -> np.ndarray:
        return st.requested if st.source is not None and st.requested is not None else bench.controller.q_set

    def xyz_now() -> np.ndarray:
        if st.source is not None and st.requested_xyz is not None:
            return st.requested_xyz
        return fk(robot, bench.controller.q_set)[:3, 3]

    def write(name: str, **target: Any) -> None:
        running(name)
        try:
            retarget(bench, **target, event=False)
        except StreamError as exc:
            raise ParamError(f"{name}: {exc}") from None

    out = []
    lim = np.degrees(robot.joint_limits)
    for j in range(6):
        name = f"motion.stream.target_deg.j{j + 1}"

        def set_j(v: float, j: int = j, name: str = name) -> None:
            q = np.degrees(joint_now()).copy()
            q[j] = v
            write(name, to_deg=q)
        out.append(Param(name, "deg", float(lim[j, 0]), float(lim[j, 1]),
                         (lambda j=j: float(math.degrees(joint_now()[j]))), set_j,
                         check=(lambda _v, name=name: running(name)),
                         doc=f"streamed joint target, joint {j + 1} (while a stream step runs)"))
    mdh = np.asarray(robot.mdh, dtype=float)
    reach = float(np.abs(mdh[:, 0]).sum() + np.abs(mdh[:, 2]).sum() + np.linalg.norm(robot.tool[:3, 3])
                  + np.linalg.norm(robot.base[:3, 3]))
    for k, a in enumerate("xyz"):
        name = f"motion.stream.target_xyz_m.{a}"

        def set_x(v: float, k: int = k, name: str = name) -> None:
            p = np.array(xyz_now(), dtype=float)
            p[k] = v
            write(name, to_xyz_m=p)
        out.append(Param(name, "m", -reach, reach, (lambda k=k: float(xyz_now()[k])), set_x,
                         check=(lambda _v, name=name: running(name)),
                         doc=f"streamed tool target, {a} (base frame, orientation held; while a stream step runs)"))
    return out
