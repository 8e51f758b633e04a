"""Signals by name: one registry of every signal the bench can see.

Naming scheme (one for every signal; recordings, captures, scenarios and the CLI use it)::

    <owner>[<index>].<quantity>[_<unit suffix>]

``owner`` says where the value lives: ``joint1`` .. ``joint6`` (controller view of a joint),
``drive1`` .. (a servo drive as seen by the backend), ``tool`` (the tool accelerometer),
``ctl`` (controller state), ``plant`` (the plant model's own ports, e.g.
``plant.joint1.link_rad``, ``plant.tcp.x_m``), ``loop`` (loop timing), ``stream`` (the
streamed motion's targets, on a bench that streams: ``stream.joint1.target_rad``). The quantity carries its
SI unit as a suffix (``_rad``, ``_rad_s`` for rad/s, ``_m_s2`` for m/s^2, ``_s``); integer and
state signals have none (``joint1.da_code``, ``drive1.status``, ``ctl.source``).
Examples: ``joint1.q_rad``, ``joint1.q_set_rad``, ``joint1.qd_set_rad_s``, ``joint1.enable``,
``joint1.counts``, ``tool.accel_x_m_s2``, ``loop.lateness_s``.

Each signal has a unit, a description, a storage data type (NumPy dtype string: ``f8`` for
floats, ``u1``/``u2``/``i4``/``i8`` for integer and state values; recorders store the value
with that type, so integer signals must hold integer values) and a group (the owner without its
index: ``joint``, ``drive``, ``tool``, ``ctl``, ``plant``, ``loop``, ``stream``). Decimation is per group.

Selection (:meth:`Registry.select`) takes exact names and :mod:`fnmatch` globs
(``joint*.q_rad``, ``plant.*``); an unknown name is an error with a did-you-mean hint.
"""

from __future__ import annotations

from controller.errors import UserError
import fnmatch
import re
from dataclasses import dataclass, field
from typing import Iterable, Iterator, Mapping, Sequence

import numpy as np

from controller.config_file import did_you_mean

__all__ = ["Signal", "Registry", "Selection", "SignalError", "bench_registry", "stream_signals", "N_JOINTS"]

N_JOINTS = 6
_NAME = re.compile(r"^[a-z][a-z0-9_]*(\.[a-z0-9_]+)+$")
_DTYPES = ("f8", "f4", "u1", "u2", "u4", "u8", "i1", "i2", "i4", "i8")


class SignalError(UserError):
    """A bad signal name, pattern, dtype or decimation."""


@dataclass(frozen=True)
class Signal:
    """One named signal.

    Attributes:
        name: name in the scheme of the module doc (``joint1.q_rad``).
        unit: SI unit text (``rad``, ``rad/s``, ``m/s^2``, ``s``; empty for counts/states).
        description: one line.
        dtype: storage type as a NumPy dtype string (``f8``, ``u1``, ``u2``, ``i4``, ``i8`` ...).
        group: decimation group; default the owner without its index (``joint1.q_rad`` → ``joint``).
    """

    name: str
    unit: str
    description: str
    dtype: str = "f8"
    group: str = ""

    def __post_init__(self) -> None:
        if not _NAME.match(self.name):
            raise SignalError(f"signal name {self.name!r} does not follow 'owner.quantity' "
                              "(lower case, digits, '_' and '.')")
        if self.dtype not in _DTYPES:
            raise SignalError(f"signal {self.name}: dtype {self.dtype!r} is not one of {_DTYPES}")
        if not self.group:
            object.__setattr__(self, "group", re.sub(r"\d+$", "", self.name.split(".", 1)[0]))


@dataclass(frozen=True)
class Selection:
    """Signals chosen from a registry, with their column in the registry's row.

    Attributes:
        signals: the chosen signals, in registry order.
        columns: their column indices in the registry's row (int64 array).
        decimation: per signal, record every ``decimation``-th tick (>= 1).
        row_width: length of the registry's row the columns index.
    """

    signals: tuple[Signal, ...]
    columns: np.ndarray
    decimation: tuple[int, ...]
    row_width: int = 0

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.signals)

    def by_rate(self) -> dict[int, list[int]]:
        """Positions (into :attr:`signals`) grouped by decimation, rates in increasing order."""
        out: dict[int, list[int]] = {}
        for i, d in enumerate(self.decimation):
            out.setdefault(d, []).append(i)
        return dict(sorted(out.items()))


@dataclass(frozen=True)
class Registry:
    """An ordered set of signals; the order is the column order of the row the bench fills."""

    signals: tuple[Signal, ...]
    _index: Mapping[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        index: dict[str, int] = {}
        for i, s in enumerate(self.signals):
            if s.name in index:
                raise SignalError(f"signal {s.name!r} registered twice")
            index[s.name] = i
        object.__setattr__(self, "_index", index)

    def __len__(self) -> int:
        return len(self.signals)

    def __iter__(self) -> Iterator[Signal]:
        return iter(self.signals)

    def __contains__(self, name: object) -> bool:
        return name in self._index

    def __getitem__(self, name: str) -> Signal:
        return self.signals[self.index(name)]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.signals)

    @property
    def groups(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(s.group for s in self.signals))

    def index(self, name: str) -> int:
        """Column of ``name``; unknown name → :class:`SignalError` with a did-you-mean hint."""
        try:
            return self._index[name]
        except KeyError:
            raise SignalError(f"unknown signal {name!r}{did_you_mean(name, self._index)}") from None

    def span(self, names: Sequence[str]) -> slice:
        """The columns of ``names`` as one slice (for binding a row's blocks once, by name);
        :class:`SignalError` unless they are adjacent and in that order."""
        cols = [self.index(n) for n in names]
        if not cols:
            return slice(0, 0)
        if cols != list(range(cols[0], cols[0] + len(cols))):
            raise SignalError(f"signals {names[0]!r}..{names[-1]!r} are not adjacent columns")
        return slice(cols[0], cols[0] + len(cols))

    def match(self, pattern: str) -> list[int]:
        """Columns of the signals an exact name or a glob (``*``, ``?``, ``[...]``) names.
        A glob that matches nothing and an unknown exact name are errors."""
        if not any(c in pattern for c in "*?["):
            return [self.index(pattern)]
        hits = [i for i, s in enumerate(self.signals) if fnmatch.fnmatchcase(s.name, pattern)]
        if not hits:
            raise SignalError(f"pattern {pattern!r} matches no signal"
                              f"{did_you_mean(pattern, self._index)}")
        return hits

    def select(self, patterns: Iterable[str] | str = ("*",), *,
               decimation: Mapping[str, int] | None = None) -> Selection:
        """The signals the patterns name (union, registry order).

        Args:
            patterns: exact names and globs; one string is one pattern.
            decimation: per group, record every N-th tick (unknown group → error).
        """
        if isinstance(patterns, str):
            patterns = (patterns,)
        chosen: set[int] = set()
        for p in patterns:
            chosen.update(self.match(str(p)))
        dec = dict(decimation or {})
        known = self.groups
        for g, n in dec.items():
            if g not in known:
                raise SignalError(f"decimation: unknown group {g!r}{did_you_mean(g, known)}")
            if not (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
                raise SignalError(f"decimation of group {g!r} must be an integer >= 1, got {n!r}")
        cols = sorted(chosen)
        sigs = tuple(self.signals[i] for i in cols)
        return Selection(sigs, np.asarray(cols, dtype=np.int64),
                         tuple(int(dec.get(s.group, 1)) for s in sigs), len(self.signals))

    def describe(self) -> str:
        """A table for ``robot-hil signals``: name, unit, dtype, group, description."""
        w = max((len(s.name) for s in self.signals), default=4)
        u = max((len(s.unit) for s in self.signals), default=4)
        lines = [f"{'name':<{w}}  {'unit':<{u}}  dtype  group  description"]
        lines += [f"{s.name:<{w}}  {s.unit:<{u}}  {s.dtype:<5}  {s.group:<5}  {s.description}"
                  for s in self.signals]
        return "\n".join(lines)


def _joint_signals() -> list[Signal]:
    per_joint = (
        ("q_set_rad", "rad", "f8", "joint angle setpoint"),
        ("qd_set_rad_s", "rad/s", "f8", "joint velocity setpoint"),
        ("q_rad", "rad", "f8", "measured joint angle (controller's view)"),
        ("da_code", "", "i4", "DA converter code commanded to the drive"),
        ("enable", "", "u1", "drive enable commanded (0/1)"),
    )
    out = [Signal(f"joint{i}.{q}", u, f"joint {i}: {d}", t)
           for q, u, t, d in per_joint for i in range(1, N_JOINTS + 1)]
    return out


def stream_signals() -> list[Signal]:
    """The streamed motion's signals (group ``stream``; NaN while no stream runs): the joint
    target in effect, the setpoint's acceleration and the tool position of the target."""
    out = [Signal(f"stream.joint{i}.target_rad", "rad", f"joint {i}: streamed target in effect")
           for i in range(1, N_JOINTS + 1)]
    out += [Signal(f"stream.joint{i}.qdd_set_rad_s2", "rad/s^2", f"joint {i}: acceleration of the streamed setpoint")
            for i in range(1, N_JOINTS + 1)]
    out += [Signal(f"stream.target.{a}_m", "m", f"tool position of the streamed target (FK), {a}") for a in "xyz"]
    return out


def bench_registry(monitor_signals: Sequence[tuple[str, str]] = (), *,
                   extras: bool = False, stream: bool = False, excite: bool = False) -> Registry:
    """The bench's registry, in the column order of the row ``hil.bench.Bench._tick`` fills today
    (``t``, ``source``, 7 per-joint blocks, 3 accelerations, then the backend's monitor signals).

    Args:
        monitor_signals: the backend's ``(name, unit)`` pairs (``backend.monitor_signals``), named
            in the scheme (e.g. ``plant.joint1.link_rad``).
        extras: also append the columns the bench fills last in its row (``hil.bench.Bench``
            uses them): ``joint{i}.follow_err_rad`` (setpoint − measured), ``loop.lateness_s``
            (NaN in virtual time and outside a loop run) and ``loop.work_s``.
        stream: also append :func:`stream_signals` after those (a bench that streams targets;
            without it the registry is exactly what it was).
        excite: also append ``joint{i}.excitation_rad`` after those (the offset of a running
            excitation, :mod:`hil.excite_step`; a bench that excites; without it the registry is
            exactly what it was).
    """
    sig = [Signal("loop.t_s", "s", "bench time of the tick (tick index x period)"),
           Signal("ctl.source", "", "motion source (index into controller.modes.Source)", "u1")]
    per_joint = _joint_signals()
    sig += per_joint
    sig += [Signal(f"drive{i}.status", "", f"drive {i}: status word", "u2")
            for i in range(1, N_JOINTS + 1)]
    sig += [Signal(f"joint{i}.counts", "", f"joint {i}: incremental encoder counter (32-bit, wraps)",
                   "i8") for i in range(1, N_JOINTS + 1)]
    sig += [Signal(f"tool.accel_{a}_m_s2", "m/s^2", f"tool accelerometer, {a} axis")
            for a in "xyz"]
    for name, unit in monitor_signals:
        sig.append(Signal(name, unit, _MONITOR_DESCRIPTIONS.get(name, f"plant port {name}")))
    if extras:
        sig += [Signal(f"joint{i}.follow_err_rad", "rad", f"joint {i}: following error "
                       "(setpoint - measured)") for i in range(1, N_JOINTS + 1)]
        sig += [Signal("loop.lateness_s", "s", "how late the tick started after its slot"),
                Signal("loop.work_s", "s", "time the tick's work took")]
    if stream:
        sig += stream_signals()
    if excite:
        sig += [Signal(f"joint{i}.excitation_rad", "rad", f"joint {i}: excitation added to the setpoint "
                       "(0 when none runs)") for i in range(1, N_JOINTS + 1)]
    return Registry(tuple(sig))


_MONITOR_DESCRIPTIONS = {
    **{f"plant.joint{i}.link_rad": f"plant: joint {i} link angle (behind the gear elasticity)"
       for i in range(1, N_JOINTS + 1)},
    **{f"plant.tcp.{a}_m": f"plant: tool centre point, {a} (base frame)" for a in "xyz"},
    **{f"plant.drive{i}.torque_ratio": f"plant: drive {i} motor torque over its torque limit (+-1: at the limit)"
       for i in range(1, N_JOINTS + 1)},
}
