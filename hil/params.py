"""Tunable parameters by name, changed while a run goes on, applied at a tick boundary.

One registry per bench (:func:`bench_params`): each :class:`Param` has a name
(``position_loop.kp_1_s.j1``), a unit, a range, a type and whether it may change while the
robot moves. A write from any thread (:meth:`ParamRegistry.request`, the param server, the
Foxglove parameter panel, a scenario step) is validated at once — type, range, "not during
motion" — and refused with a :class:`ParamError` naming the reason, or queued; the bench applies
the queue atomically at the start of its next tick (:meth:`ParamRegistry.apply_pending`), and
every change becomes an event ``param NAME old → new`` in the recording at that tick.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Callable

from controller.errors import UserError

if TYPE_CHECKING:  # pragma: no cover
    from hil.bench import Bench

__all__ = ["PARAM_NAMES", "Param", "ParamError", "ParamRegistry", "bench_params"]


class ParamError(UserError):
    """A parameter write was refused (unknown name, wrong type, out of range, during motion)."""


@dataclass(frozen=True)
class Param:
    """One tunable parameter. ``get()`` reads the live value; ``set(v)`` applies it (loop thread
    only, at a tick boundary). ``lo``/``hi``: the closed range, in ``unit``."""

    name: str
    unit: str
    lo: float
    hi: float
    get: Callable[[], float]
    set: Callable[[float], None]
    kind: type = float
    during_motion: bool = True
    doc: str = ""

    def describe(self) -> dict[str, Any]:
        """Plain-data description (for ``param list`` and clients)."""
        return {"name": self.name, "unit": self.unit, "min": self.lo, "max": self.hi,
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
        if not p.during_motion and self._moving():
            raise ParamError(f"{name}: may not change during motion (the robot is moving); "
                             "set it while the robot stands still")
        return p, v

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

    def apply_pending(self, bench: "Bench") -> None:
        """Apply the queued writes (loop thread, start of a tick); each change is an event."""
        if not self._pending:  # the hot path: one attribute read when nothing is queued
            return
        with self._lock:
            todo, self._pending = self._pending, []
        for p, v in todo:
            if not p.during_motion and self._moving():  # it started moving since the request
                bench.recorder.mark(bench.tick, f"param {p.name} refused: may not change during motion")
                continue
            old = p.get()
            p.set(v)
            self.changes.append((bench.tick, p.name, old, v))
            bench.recorder.mark(bench.tick, f"param {p.name} {old:g} → {v:g}")


# ---------------------------------------------------------------------------- the bench's set
def _loop_setter(ctl: Any, key: str, index: int | None) -> Callable[[float], None]:
    def set_(v: float) -> None:
        loop = ctl.loop
        cur = getattr(loop.config, key)
        new = v if index is None else tuple(v if i == index else c for i, c in enumerate(cur))
        loop.config = replace(loop.config, **{key: new})  # validated by the config itself
        loop.__post_init__()  # refresh the loop's arrays from the new config (between ticks)
    return set_


def bench_params(bench: "Bench") -> ParamRegistry:
    """The tunable parameters of ``bench``'s controller (position loop)."""
    ctl = bench.controller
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
    return reg


#: the names :func:`bench_params` registers (for checking scenario files before a bench exists)
PARAM_NAMES: tuple[str, ...] = tuple(
    [f"position_loop.kp_1_s.j{j}" for j in range(1, 7)] + ["position_loop.velocity_feedforward"]
    + [f"position_loop.following_error_limit_rad.j{j}" for j in range(1, 7)])
