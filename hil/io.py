"""The bench's I/O: the frames exchanged each tick and the backend contract.

A backend plays the servo cabinet and the robot (an FMU in-process, a virtual cabinet over CAN
and RS232, or real drives). Every backend subclasses :class:`BackendABC` (python-can's
``BusABC`` is the model: a small abstract core, optional capabilities declared here with their
defaults). Lifecycle::

    open() → power_on() (absolute positions over RS232 + the incremental counters latched with
    them) → per tick: advance_to(t_s) → read(sensors) … controller … write(actuators) → close()

``write`` applies the commands and advances the plant by one period (in lockstep backends) or
sends them (real-time backends). Faults surface as values (``Sensors.link_ok``, drive status
codes), not exceptions, inside the loop; ``open``/``power_on`` raise :class:`BackendError`.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar, Mapping, Sequence

import numpy as np

from controller.frames import AbsolutePosition, Actuators, DriveStatus, Sensors
from controller.errors import RunError

__all__ = ["AbsolutePosition", "Actuators", "BackendABC", "BackendError", "DriveStatus",
           "Sensors"]


class BackendError(RunError):
    """A backend could not start, power on or reach its plant; the message says why.

    Exit code 2: it reaches the command line only when the bench could not start (a failure
    during a run ends that run's step instead)."""

    exit_code = 2


class BackendABC(abc.ABC):
    """What the bench needs from a plant: subclass it and implement the abstract core.

    The bench constructs a backend as ``cls(robot, period_s, options)`` (``options``: an
    instance of :attr:`options_class`, or a plain dict when that is None).

    Required: :meth:`open`, :meth:`power_on`, :meth:`read`, :meth:`write`, :meth:`close`.

    Optional capabilities, declared here with their defaults (override what the backend has):

    * :attr:`name` (default: the class name), :attr:`options_class` (None: a plain dict);
    * :attr:`monitor_signals` ``(name, unit)`` pairs + :meth:`monitor`: extra plant-side
      signals for recording (default none);
    * :attr:`lockstep`: the bench sets it (True in virtual time, False in real time); a backend
      that is always in lockstep with the loop may ignore it;
    * :meth:`advance_to`: the loop's time before each tick (default: nothing to do);
    * :attr:`supported_faults` + :meth:`inject_fault`: faults the backend produces itself
      (default none; the default ``inject_fault`` refuses, naming what is offered);
    * :meth:`isolated_options`: options giving a run a bus of its own (default: the options
      as they are, no isolation needed);
    * :meth:`can_bus_config`: the CAN bus it talks on, for the recording's bus monitor
      (default None: no CAN bus);
    * :meth:`start_pose_rad`: the joint angles the robot starts at, where the options fix them
      (checks before a run; default None: not known before power-on, e.g. real drives).

    A backend is a context manager: ``with cls(...) as be`` opens and closes it.
    """

    name: ClassVar[str] = "backend"
    options_class: ClassVar[type | None] = None
    monitor_signals: Sequence[tuple[str, str]] = ()
    supported_faults: Sequence[str] = ()
    #: set by the bench: True waits for the plant each tick (virtual time), False paces on the
    #: wall clock (real time)
    lockstep: bool = True

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.name == BackendABC.name:  # neither it nor a parent named it
            cls.name = cls.__name__

    # ------------------------------------------------------------------ the required core
    @abc.abstractmethod
    def open(self) -> None:
        """Connect to / start the plant; :class:`BackendError` with the reason if it cannot."""

    @abc.abstractmethod
    def power_on(self) -> tuple[list[AbsolutePosition], np.ndarray]:
        """The absolute encoder read (one per axis) and the incremental counters latched with it."""

    @abc.abstractmethod
    def read(self, sensors: Sensors) -> None:
        """Fill this tick's sensor frame in place."""

    @abc.abstractmethod
    def write(self, actuators: Actuators) -> None:
        """Apply this tick's commands (lockstep: and advance the plant one period)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release everything ``open`` took; safe to call twice."""

    # ------------------------------------------------------------------ optional capabilities
    def advance_to(self, t_s: float) -> None:  # noqa: B027 - optional capability, a no-op by default
        """Called before each tick's :meth:`read` with the loop's time of that tick (s). A
        backend whose plant only moves when stepped catches up here on the slots the loop
        skipped in real time; default: nothing to do."""

    def monitor(self, out: np.ndarray) -> None:  # noqa: B027 - optional capability, a no-op by default
        """Write the :attr:`monitor_signals` of this tick into ``out``; default: none."""

    def inject_fault(self, name: str, **params: Any) -> None:
        """Produce the fault ``name`` (one of :attr:`supported_faults`) with its checked
        parameters; the default offers none and says so."""
        offered = ", ".join(self.supported_faults) or "none"
        raise BackendError(f"backend '{self.name}' cannot inject fault {name!r} (it offers: {offered})")

    @classmethod
    def isolated_options(cls, options: Mapping[str, Any], tag: str) -> dict[str, Any] | None:
        """Backend options for a run side by side with others (sweeps): a bus of its own named
        after ``tag``, or None when the bus is a real one the runs would share. Default: the
        options as they are (no bus, nothing to isolate)."""
        return dict(options)

    @classmethod
    def start_pose_rad(cls, options: Mapping[str, Any], robot: Any) -> np.ndarray | None:
        """The joint angles (rad) a bench with ``options`` starts at, known before it runs
        (None: only the power-on read tells)."""
        return None

    def can_bus_config(self) -> Mapping[str, Any] | None:
        """``can.Bus`` kwargs of the backend's CAN bus, for a second, passive connection (the
        recording's bus monitor); asked before :meth:`open` (to log the boot) and, for a
        ``socketcand`` hub the backend may start, after it. Default None: no CAN bus."""
        return None

    # ------------------------------------------------------------------ context manager
    def __enter__(self) -> "BackendABC":
        self.open()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

