"""The master's side of the CiA 402 state machine: the drive state from the statusword, and an
enable sequencer stepped once per tick that decides the next controlword.

Sequencer table (state → controlword)::

    enable wanted:   SWITCH ON DISABLED → SHUTDOWN 0x06,  READY TO SWITCH ON → SWITCH ON 0x07,
                     SWITCHED ON / OPERATION ENABLED → ENABLE OPERATION 0x0F,
                     QUICK STOP ACTIVE → DISABLE VOLTAGE 0x00 (then again from the start),
                     FAULT → fault reset: a rising edge of bit 7 (0x80, then 0x00 to re-arm)
    disable wanted:  SHUTDOWN 0x06 (the drive waits in READY TO SWITCH ON)
    switch off:      DISABLE VOLTAGE 0x00 (SWITCH ON DISABLED)

Ticks spent on the way to OPERATION ENABLED are counted; past ``timeout_ticks`` the sequencer
reports the state it is stuck in.
"""

from __future__ import annotations

import enum

SHUTDOWN, SWITCH_ON, ENABLE_OPERATION, DISABLE_VOLTAGE, FAULT_RESET = 0x06, 0x07, 0x0F, 0x00, 0x80


class DriveState(enum.Enum):
    """CiA 402 drive states."""

    NOT_READY_TO_SWITCH_ON = "not ready to switch on"
    SWITCH_ON_DISABLED = "switch on disabled"
    READY_TO_SWITCH_ON = "ready to switch on"
    SWITCHED_ON = "switched on"
    OPERATION_ENABLED = "operation enabled"
    QUICK_STOP_ACTIVE = "quick stop active"
    FAULT_REACTION_ACTIVE = "fault reaction active"
    FAULT = "fault"


#: (mask, value, state) of the CiA 402 statusword table, first match wins
STATUSWORD_TABLE = (
    (0x4F, 0x00, DriveState.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, DriveState.SWITCH_ON_DISABLED),
    (0x6F, 0x21, DriveState.READY_TO_SWITCH_ON),
    (0x6F, 0x23, DriveState.SWITCHED_ON),
    (0x6F, 0x27, DriveState.OPERATION_ENABLED),
    (0x6F, 0x07, DriveState.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, DriveState.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, DriveState.FAULT),
)

_ENABLE_STEP = {
    DriveState.NOT_READY_TO_SWITCH_ON: DISABLE_VOLTAGE,  # the drive gets there by itself
    DriveState.SWITCH_ON_DISABLED: SHUTDOWN,
    DriveState.READY_TO_SWITCH_ON: SWITCH_ON,
    DriveState.SWITCHED_ON: ENABLE_OPERATION,
    DriveState.OPERATION_ENABLED: ENABLE_OPERATION,
    DriveState.QUICK_STOP_ACTIVE: DISABLE_VOLTAGE,
    DriveState.FAULT_REACTION_ACTIVE: DISABLE_VOLTAGE,  # wait for FAULT
}


def _decode(statusword: int) -> DriveState:
    for mask, value, state in STATUSWORD_TABLE:
        if statusword & mask == value:
            return state
    return DriveState.NOT_READY_TO_SWITCH_ON


_BY_LOW_BYTE = tuple(_decode(b) for b in range(256))  # the table only looks at bits 0-6


def state_of(statusword: int) -> DriveState:
    """The drive state a statusword reports (CiA 402 masks 0x4F / 0x6F)."""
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
