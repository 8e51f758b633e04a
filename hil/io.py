"""The bench's I/O: the frames exchanged each tick and the backend lifecycle.

A backend plays the servo cabinet and the robot (an FMU in-process, a virtual cabinet over CAN
and RS232, or real drives). Lifecycle::

    open() → power_on() (absolute positions over RS232 + the incremental counters latched with
    them) → per tick: read(sensors) … controller … write(actuators) → close()

``write`` applies the commands and advances the plant by one period (in lockstep backends) or
sends them (real-time backends). Faults surface as values (``Sensors.link_ok``, drive status
codes), not exceptions, inside the loop; ``open``/``power_on`` raise :class:`BackendError`.
"""

from __future__ import annotations

from typing import Protocol, Sequence, runtime_checkable

import numpy as np

from controller.frames import AbsolutePosition, Actuators, DriveStatus, Sensors
from controller.errors import RunError

__all__ = ["AbsolutePosition", "Actuators", "Backend", "BackendError", "DriveStatus", "Sensors"]


class BackendError(RunError):
    """A backend could not start, power on or reach its plant; the message says why.

    Exit code 2: it reaches the command line only when the bench could not start (a failure
    during a run ends that run's step instead)."""

    exit_code = 2


@runtime_checkable
class Backend(Protocol):
    """What the loop needs from a plant. ``monitor_signals`` are extra plant-side signals
    (e.g. true link angles) a backend may offer for recording; empty when it has none."""

    name: str
    monitor_signals: Sequence[tuple[str, str]]

    def open(self) -> None: ...

    def power_on(self) -> tuple[list[AbsolutePosition], np.ndarray]: ...

    def read(self, sensors: Sensors) -> None: ...

    def write(self, actuators: Actuators) -> None: ...

    def monitor(self, out: np.ndarray) -> None: ...

    def close(self) -> None: ...
