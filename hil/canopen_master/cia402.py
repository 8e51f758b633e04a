"""The master's side of the CiA 402 state machine: the drive state from the statusword, and an
enable sequencer stepped once per tick that decides the next controlword.

Sequencer table (state → controlword)::

    enable wanted:   SWITCH ON DISABLED → SHUTDOWN 0x06,
                     READY TO SWITCH ON / SWITCHED ON / OPERATION ENABLED → ENABLE OPERATION 0x0F
                     (from READY TO SWITCH ON the CiA 402 "switch on + enable operation"
                     command: transitions 3 + 4 at once where the drive does both, else 3 now
                     and 4 at the next tick),
                     QUICK STOP ACTIVE → DISABLE VOLTAGE 0x00 (then again from the start),
                     FAULT → fault reset: a rising edge of bit 7 (0x80, then 0x00 to re-arm)
    disable wanted:  SHUTDOWN 0x06 (the drive waits in READY TO SWITCH ON)
    switch off:      DISABLE VOLTAGE 0x00 (SWITCH ON DISABLED)

Ticks spent on the way to OPERATION ENABLED are counted; past ``timeout_ticks`` the sequencer
reports the state it is stuck in.
"""

from __future__ import annotations

from hil.wire.cia402 import Command, state_from_statusword
from hil.wire.cia402 import State as DriveState

SHUTDOWN, SWITCH_ON, ENABLE_OPERATION = Command.SHUTDOWN, Command.SWITCH_ON, Command.ENABLE_OPERATION
DISABLE_VOLTAGE, FAULT_RESET = Command.DISABLE_VOLTAGE, Command.FAULT_RESET

_ENABLE_STEP = {
    DriveState.NOT_READY_TO_SWITCH_ON: DISABLE_VOLTAGE,  # the drive gets there by itself
    DriveState.SWITCH_ON_DISABLED: SHUTDOWN,
    DriveState.READY_TO_SWITCH_ON: ENABLE_OPERATION,  # transitions 3 + 4
    DriveState.SWITCHED_ON: ENABLE_OPERATION,
    DriveState.OPERATION_ENABLED: ENABLE_OPERATION,
    DriveState.QUICK_STOP_ACTIVE: DISABLE_VOLTAGE,
    DriveState.FAULT_REACTION_ACTIVE: DISABLE_VOLTAGE,  # wait for FAULT
}


_BY_LOW_BYTE = tuple(state_from_statusword(b) for b in range(256))  # the table only looks at bits 0-6


def state_of(statusword: int) -> DriveState:
    """The drive state a statusword reports (CiA 402 masks 0x4F / 0x6F, :mod:`hil.wire.cia402`)."""
    return _BY_LOW_BYTE[statusword & 0xFF]


class EnableSequencer:
    """One drive's controlword source (see the module docstring); :meth:`step` once per tick."""

    def __init__(self, timeout_ticks: int) -> None:
        self.timeout_ticks = timeout_ticks
        self.controlword = DISABLE_VOLTAGE
        self.waiting_ticks = 0
        self.timed_out = False
        self.state = DriveState.NOT_READY_TO_SWITCH_ON

    def step(self, statusword: int, enable: bool, fault_reset: bool = False, switch_off: bool = False) -> int:
        """The controlword for this tick, from the drive's latest statusword and the wish to
        enable (or to reset a fault; ``switch_off``: towards SWITCH ON DISABLED)."""
        st = self.state = state_of(statusword)
        if st is DriveState.FAULT:
            cw = DISABLE_VOLTAGE if self.controlword & FAULT_RESET or not fault_reset else FAULT_RESET
        elif switch_off:
            cw = DISABLE_VOLTAGE
        elif not enable:
            cw = SHUTDOWN
        else:
            cw = _ENABLE_STEP[st]
        if enable and st is not DriveState.OPERATION_ENABLED:
            self.waiting_ticks += 1
            self.timed_out = self.waiting_ticks > self.timeout_ticks
        else:
            self.waiting_ticks = 0
            self.timed_out = False
        self.controlword = cw
        return cw
