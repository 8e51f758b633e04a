"""CiA 402 (IEC 61800-7-201) drive words: controlword commands, statusword bits and states,
error codes — as published in the profile, for both the drive and its controller.

Controlword (0x6040) bits: 0 switch on, 1 enable voltage, 2 quick stop (active low), 3 enable
operation, 7 fault reset (on its rising edge). Command table (bits 7 3 2 1 0, x: any)::

    shutdown                          0 x 1 1 0
    switch on / disable operation     0 0 1 1 1
    enable operation (+ switch on)    0 1 1 1 1
    disable voltage                   0 x x 0 x
    quick stop                        0 x 0 1 x
    fault reset                       0 → 1 x x x x

Statusword (0x6041) bits: 0 ready to switch on, 1 switched on, 2 operation enabled, 3 fault,
4 voltage enabled, 5 quick stop (active low), 6 switch on disabled, 7 warning, 9 remote,
10 target reached. State table (bits 6 5 3 2 1 0 under the masks 0x4F / 0x6F)::

    not ready to switch on   x 0 0 0 0   mask 0x4F  value 0x00
    switch on disabled       1 x 0 0 0 0 mask 0x4F  value 0x40
    ready to switch on       0 1 0 0 0 1 mask 0x6F  value 0x21
    switched on              0 1 0 0 1 1 mask 0x6F  value 0x23
    operation enabled        0 1 0 1 1 1 mask 0x6F  value 0x27
    quick stop active        0 0 0 1 1 1 mask 0x6F  value 0x07
    fault reaction active    0 x 1 1 1 1 mask 0x4F  value 0x0F
    fault                    0 x 1 0 0 0 mask 0x4F  value 0x08
"""

from __future__ import annotations

import enum


class Command(enum.IntEnum):
    """Controlword commands, with the value a master sends for each."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007  # also "disable operation" from OPERATION ENABLED
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080


class State(enum.Enum):
    """Drive states, each with the statusword pattern of its bits 0-3, 5, 6 (see the table)."""

    NOT_READY_TO_SWITCH_ON = 0x0000
    SWITCH_ON_DISABLED = 0x0040
    READY_TO_SWITCH_ON = 0x0021
    SWITCHED_ON = 0x0023
    OPERATION_ENABLED = 0x0027
    QUICK_STOP_ACTIVE = 0x0007
    FAULT_REACTION_ACTIVE = 0x000F
    FAULT = 0x0008

    # members are singletons compared by identity: hashed by identity too, in C (Enum's own
    # __hash__ is Python code, and the drives look their state up in tables on every cycle)
    __hash__ = object.__hash__


class Status(enum.IntFlag):
    """Statusword bits."""

    READY_TO_SWITCH_ON = 0x0001
    SWITCHED_ON = 0x0002
    OPERATION_ENABLED = 0x0004
    FAULT = 0x0008
    VOLTAGE_ENABLED = 0x0010
    QUICK_STOP = 0x0020  # active low: 0 while a quick stop is active
    SWITCH_ON_DISABLED = 0x0040
    WARNING = 0x0080
    REMOTE = 0x0200
    TARGET_REACHED = 0x0400


#: (mask, value, state) rows of the statusword state table, in the order they are tried
STATE_TABLE: tuple[tuple[int, int, State], ...] = (
    (0x4F, 0x00, State.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, State.SWITCH_ON_DISABLED),
    (0x6F, 0x21, State.READY_TO_SWITCH_ON),
    (0x6F, 0x23, State.SWITCHED_ON),
    (0x6F, 0x27, State.OPERATION_ENABLED),
    (0x6F, 0x07, State.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, State.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, State.FAULT),
)


def state_from_statusword(sw: int) -> State:
    """The drive state a statusword reports (NOT READY TO SWITCH ON for a pattern outside the table)."""
    for mask, value, state in STATE_TABLE:
        if sw & mask == value:
            return state
    return State.NOT_READY_TO_SWITCH_ON


def statusword(state: State, voltage_enabled: bool = True, remote: bool = True) -> int:
    """The statusword a drive in ``state`` reports, with the voltage-enabled (4) and remote (9) bits."""
    return state.value | (Status.VOLTAGE_ENABLED if voltage_enabled else 0) | (Status.REMOTE if remote else 0)


def command_of(cw: int) -> Command:
    """The command a controlword encodes by the table above (bit 7 set: FAULT_RESET, which the
    drive acts on at its rising edge only)."""
    if cw & 0x80:
        return Command.FAULT_RESET
    if cw & 0x02 == 0x00:
        return Command.DISABLE_VOLTAGE
    if cw & 0x06 == 0x02:
        return Command.QUICK_STOP
    if cw & 0x07 == 0x06:
        return Command.SHUTDOWN
    if cw & 0x08:
        return Command.ENABLE_OPERATION
    return Command.SWITCH_ON


class ErrorCode(enum.IntEnum):
    """Error codes (0x603F, EMCY) of the CiA 301 / 402 error code classes used by the drives."""

    GENERIC = 0x1000
    CONTINUOUS_OVER_CURRENT = 0x2310  # the drive's torque saturated
    INTERNAL_SOFTWARE = 0x6100
    VELOCITY_SPEED_CONTROLLER = 0x8400  # over-speed
    FOLLOWING_ERROR = 0x8611
