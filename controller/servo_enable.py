"""Per-axis servo enable sequence: an enum state table stepped once per tick.

States follow the CiA 402 idea reduced to what a velocity-mode drive with an enable input needs::

    NOT_READY --drive ready--> READY --request--> ENABLING --drive enabled--> ENABLED
    ENABLING --timeout (ticks)--> FAULT          any --drive fault--> FAULT
    ENABLED --quick stop--> QUICK_STOP --hold ticks elapsed--> READY (enable dropped)
    FAULT --reset request, drive no longer in fault--> NOT_READY

In QUICK_STOP the enable stays on while the position loop commands zero speed, so the drive
brakes the motor; then the enable drops and the holding brake engages. Motion is permitted
only while every axis is ENABLED.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Sequence

from controller.checks import integer
from controller.errors import UserError
from controller.frames import N_AXES, DriveStatus, as_list

#: the longest counted timeout (ticks): 60 s at 1 kHz; a longer one switches the check off
MAX_TIMEOUT_TICKS = 60_000


class ServoEnableConfigError(UserError):
    """A servo-enable timeout outside its range."""


class AxisState(enum.Enum):
    NOT_READY = "not ready"
    READY = "ready"
    ENABLING = "enabling"
    ENABLED = "enabled"
    QUICK_STOP = "quick stop"
    FAULT = "fault"


class Event(enum.Enum):
    DRIVE_FAULT = "drive fault"
    DRIVE_READY = "drive ready"
    DRIVE_ENABLED = "drive enabled"
    DRIVE_DROPPED = "drive dropped enable"
    REQUEST_ON = "enable requested"
    REQUEST_OFF = "disable requested"
    QUICK_STOP = "quick stop requested"
    TIMEOUT = "timeout"
    RESET = "fault reset requested"


S, E = AxisState, Event
#: (state, event) -> next state; pairs not listed leave the state unchanged
TRANSITIONS: dict[tuple[AxisState, Event], AxisState] = {
    (S.NOT_READY, E.DRIVE_READY): S.READY,
    (S.NOT_READY, E.DRIVE_FAULT): S.FAULT,
    (S.READY, E.REQUEST_ON): S.ENABLING,
    (S.READY, E.DRIVE_FAULT): S.FAULT,
    (S.ENABLING, E.DRIVE_ENABLED): S.ENABLED,
    (S.ENABLING, E.TIMEOUT): S.FAULT,
    (S.ENABLING, E.DRIVE_FAULT): S.FAULT,
    (S.ENABLING, E.REQUEST_OFF): S.READY,
    (S.ENABLED, E.DRIVE_FAULT): S.FAULT,
    (S.ENABLED, E.DRIVE_DROPPED): S.FAULT,
    (S.ENABLED, E.QUICK_STOP): S.QUICK_STOP,
    (S.ENABLED, E.REQUEST_OFF): S.QUICK_STOP,
    (S.QUICK_STOP, E.TIMEOUT): S.READY,
    (S.QUICK_STOP, E.DRIVE_FAULT): S.FAULT,
    (S.FAULT, E.RESET): S.NOT_READY,
}
#: states in which the drive's enable input is on
ENABLE_ON = frozenset({S.ENABLING, S.ENABLED, S.QUICK_STOP})


@dataclass(frozen=True)
class ServoEnableConfig:
    enable_timeout_ticks: int = 500  # ENABLING -> FAULT when the drive does not answer
    quick_stop_ticks: int = 300  # enable held at zero speed before dropping it
    reset_ticks: int = 100  # a fault reset stays pending this long for the drives to clear

    def __post_init__(self) -> None:
        for name in ("enable_timeout_ticks", "quick_stop_ticks", "reset_ticks"):
            integer(getattr(self, name), name, 1, MAX_TIMEOUT_TICKS, "ticks", error=ServoEnableConfigError)


class ServoEnable:
    """Six axis state machines stepped together once per tick."""

    def __init__(self, config: ServoEnableConfig = ServoEnableConfig(), n_axes: int = N_AXES) -> None:
        self.config = config
        self.states = [S.NOT_READY] * n_axes
        self._ticks_in_state = [0] * n_axes
        self._request_on = False
        self._quick_stop = False
        self._reset = 0  # ticks a fault reset stays pending
        self.fault_reason: list[str | None] = [None] * n_axes
        self._last: list[tuple | None] = [None] * n_axes  # (state, status, requests) of a quiet tick
        #: (status codes, requests) of the last tick if then every axis was quiet (no change, no
        #: timeout running): the same again is a quiet tick for all axes at once
        self._quiet: tuple[list[int], tuple] | None = None
        self._summarise()

    # commands (take effect at the next step)
    def request_enable(self) -> None:
        self._request_on, self._quick_stop = True, False

    def request_disable(self) -> None:
        self._request_on = False

    def quick_stop(self) -> None:
        self._request_on, self._quick_stop = False, True

    def reset_faults(self) -> None:
        self._reset = self.config.reset_ticks

    @property
    def all_enabled(self) -> bool:
        return self._all_enabled

    @property
    def any_fault(self) -> bool:
        return self._any_fault

    @property
    def resetting(self) -> bool:
        """A fault reset is pending (the drives are given time to leave FAULT)."""
        return self._reset > 0

    @property
    def stopping(self) -> bool:
        return self._stopping

    def _summarise(self) -> None:
        """The flags of :attr:`states` (kept, since the states change only in :meth:`step`)."""
        states = self.states
        self._all_enabled = all(s is S.ENABLED for s in states)
        self._any_fault = any(s is S.FAULT for s in states)
        self._stopping = any(s is S.QUICK_STOP for s in states)

    def _events(self, i: int, code: int) -> list[Event]:
        st = self.states[i]
        ev: list[Event] = []
        if DriveStatus.is_fault(code):
            ev.append(E.DRIVE_FAULT)
        elif code == DriveStatus.ENABLED:
            ev.append(E.DRIVE_ENABLED)
        elif code == DriveStatus.READY:
            ev.append(E.DRIVE_READY if st is not S.ENABLED else E.DRIVE_DROPPED)
        elif code == DriveStatus.NOT_READY and st is S.ENABLED:
            ev.append(E.DRIVE_DROPPED)
        if self._quick_stop:
            ev.append(E.QUICK_STOP)
        ev.append(E.REQUEST_ON if self._request_on else E.REQUEST_OFF)
        limit = (self.config.enable_timeout_ticks if st is S.ENABLING else
                 self.config.quick_stop_ticks if st is S.QUICK_STOP else None)
        if limit is not None and self._ticks_in_state[i] >= limit:
            ev.append(E.TIMEOUT)
        if self._reset > 0 and not DriveStatus.is_fault(code):
            ev.append(E.RESET)
        return ev

    def step(self, status: Sequence[int], enable_out) -> None:
        """Advance every axis one tick from the drive ``status`` codes; writes ``enable_out``."""
        flags = (self._request_on, self._quick_stop, self._reset > 0)
        codes = as_list(status)
        ticks = self._ticks_in_state
        if self._quiet is not None and self._quiet[1] == flags and self._quiet[0] == codes:
            # every axis: the same state, status and requests as last tick, no timeout running
            for i in range(len(ticks)):
                ticks[i] += 1
        else:
            self._step_axes(codes, flags, enable_out)
        if self._reset:
            self._reset = 0 if not self._any_fault else self._reset - 1
        if self._quick_stop and not self._stopping:
            self._quick_stop = False

    def _step_axes(self, codes: list, flags: tuple, enable_out) -> None:
        """Step each axis through the state table (the tick after a change)."""
        states, ticks, last = self.states, self._ticks_in_state, self._last
        changed = False
        for i, code in enumerate(codes):
            code = int(code)
            st = states[i]
            # fast path: the same state, status and requests as last tick, no timeout running
            if (st, code, flags) == last[i] and st is not S.ENABLING and st is not S.QUICK_STOP:
                ticks[i] += 1
                continue
            for ev in self._events(i, code):
                nxt = TRANSITIONS.get((st, ev))
                if nxt is not None:
                    if nxt is S.FAULT:
                        self.fault_reason[i] = (f"axis {i + 1}: {ev.value} in state {st.value}"
                                                f" (drive status {DriveStatus(code).name})"
                                                if code in DriveStatus._value2member_map_
                                                else f"axis {i + 1}: {ev.value} (status {code})")
                    st = nxt
                    break
            if st is states[i]:
                ticks[i] += 1
                last[i] = (st, code, flags)
            else:
                states[i] = st
                ticks[i] = 0
                last[i] = None
                changed = True
            enable_out[i] = st in ENABLE_ON
        if changed:
            self._summarise()
        quiet = all(x is not None for x in last) and not any(
            st is S.ENABLING or st is S.QUICK_STOP for st in states)
        self._quiet = ([int(c) for c in codes], flags) if quiet else None
