"""One emulated velocity-mode servo drive: the CiA 402 state machine, stepped once per SYNC.

The controlword received with a cycle is applied before the plant step, then the plant's own
drive status (``drive{i}.status`` of the plant FMU: ready / enabled / fault code) is folded in.
Transition table (CiA 402 numbers)::

    NOT READY TO SWITCH ON --plant ready (1)--> SWITCH ON DISABLED
    SWITCH ON DISABLED --shutdown (2)--> READY TO SWITCH ON
    READY TO SWITCH ON --switch on (3)--> SWITCHED ON
    READY TO SWITCH ON --enable operation (3+4)--> OPERATION ENABLED
    SWITCHED ON --enable operation (4)--> OPERATION ENABLED;  --shutdown (6)--> READY
    OPERATION ENABLED --switch on (5)--> SWITCHED ON;  --shutdown (8)--> READY
    OPERATION ENABLED --quick stop (11)--> QUICK STOP ACTIVE --zero speed held (12)--> SWITCH ON DISABLED
    any but FAULT --disable voltage (7, 9, 10, 12)--> SWITCH ON DISABLED
    READY TO SWITCH ON / SWITCHED ON --quick stop (7, 10)--> SWITCH ON DISABLED
    any --plant or injected fault (13, 14)--> FAULT
    FAULT --fault reset, rising edge of bit 7, plant fault cleared (15)--> SWITCH ON DISABLED

The plant's enable input is on in OPERATION ENABLED and QUICK STOP ACTIVE (where the command is
forced to zero speed so the drive brakes the motor before dropping the enable). The statusword
has the voltage-enabled and remote bits set once the drive is out of NOT READY TO SWITCH ON.
"""

from __future__ import annotations

from hil.wire.cia402 import Command, ErrorCode, State, command_of, statusword

#: the plant FMU's ``drive{i}.status`` codes (plant_fmu/src/robot_model.h): 0 not ready,
#: 1 ready, 2 enabled, from 10 a fault; the fault codes it names, with the drive's error code
PLANT_NOT_READY = 0
PLANT_FIRST_FAULT = 10
PLANT_FAULT_CODES: dict[int, ErrorCode] = {
    11: ErrorCode.VELOCITY_SPEED_CONTROLLER,  # over-speed
    12: ErrorCode.CONTINUOUS_OVER_CURRENT,  # torque saturated
    13: ErrorCode.FOLLOWING_ERROR,
}

TRANSITIONS: dict[tuple[State, Command], State] = {
    (State.SWITCH_ON_DISABLED, Command.SHUTDOWN): State.READY_TO_SWITCH_ON,
    (State.READY_TO_SWITCH_ON, Command.SWITCH_ON): State.SWITCHED_ON,
    (State.READY_TO_SWITCH_ON, Command.ENABLE_OPERATION): State.OPERATION_ENABLED,
    (State.SWITCHED_ON, Command.ENABLE_OPERATION): State.OPERATION_ENABLED,
    (State.SWITCHED_ON, Command.SHUTDOWN): State.READY_TO_SWITCH_ON,
    (State.OPERATION_ENABLED, Command.SWITCH_ON): State.SWITCHED_ON,
    (State.OPERATION_ENABLED, Command.SHUTDOWN): State.READY_TO_SWITCH_ON,
    (State.OPERATION_ENABLED, Command.QUICK_STOP): State.QUICK_STOP_ACTIVE,
    (State.READY_TO_SWITCH_ON, Command.DISABLE_VOLTAGE): State.SWITCH_ON_DISABLED,
    (State.SWITCHED_ON, Command.DISABLE_VOLTAGE): State.SWITCH_ON_DISABLED,
    (State.OPERATION_ENABLED, Command.DISABLE_VOLTAGE): State.SWITCH_ON_DISABLED,
    (State.QUICK_STOP_ACTIVE, Command.DISABLE_VOLTAGE): State.SWITCH_ON_DISABLED,
    (State.READY_TO_SWITCH_ON, Command.QUICK_STOP): State.SWITCH_ON_DISABLED,  # (7): not moving, nothing to brake
    (State.SWITCHED_ON, Command.QUICK_STOP): State.SWITCH_ON_DISABLED,  # (10)
}
ENABLE_ON = frozenset({State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE})


def plant_error_code(plant_status: int) -> int:
    """The drive's error code for a plant drive status (0: no fault; a fault code the plant does
    not name: the generic error)."""
    if plant_status < PLANT_FIRST_FAULT:
        return 0
    return PLANT_FAULT_CODES.get(plant_status, ErrorCode.GENERIC)


class DriveEmulator:
    """CiA 402 state of one axis; :meth:`command` before the plant step, :meth:`update` after."""

    def __init__(self, node_id: int, quick_stop_cycles: int = 200) -> None:
        self.node_id = node_id
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.error_code = 0
        self.quick_stop_cycles = quick_stop_cycles
        self._qs_count = 0
        self._last_cw = 0
        self.forced_fault = 0  # error code injected by a test (0: none)
        self.new_fault = False  # set for one cycle when the drive enters FAULT (EMCY due)

    @property
    def enable(self) -> bool:
        return self.state in ENABLE_ON

    @property
    def zero_command(self) -> bool:
        """True when the DA command must be ignored (quick stop: brake at zero speed)."""
        return self.state is State.QUICK_STOP_ACTIVE

    @property
    def statusword(self) -> int:
        powered = self.state is not State.NOT_READY_TO_SWITCH_ON
        return statusword(self.state, voltage_enabled=powered, remote=powered)

    def command(self, controlword: int) -> None:
        """Apply the controlword of this cycle (before the plant step)."""
        cmd = command_of(controlword)
        rising_reset = bool(controlword & 0x80) and not (self._last_cw & 0x80)
        self._last_cw = controlword
        if self.state is State.FAULT:
            if rising_reset and not self.forced_fault:
                self.state = State.SWITCH_ON_DISABLED
                self.error_code = 0
            return
        nxt = TRANSITIONS.get((self.state, cmd))
        if nxt is not None:
            if nxt is State.QUICK_STOP_ACTIVE:
                self._qs_count = 0
            self.state = nxt

    def update(self, plant_status: int) -> None:
        """Fold in the plant drive's status after the step (ready, fault codes)."""
        self.new_fault = False
        code = self.forced_fault or plant_error_code(plant_status)
        if code and self.state is not State.FAULT:
            self.state = State.FAULT
            self.error_code = int(code)
            self.new_fault = True
            return
        if self.state is State.NOT_READY_TO_SWITCH_ON and plant_status != PLANT_NOT_READY:
            self.state = State.SWITCH_ON_DISABLED
        elif self.state is State.QUICK_STOP_ACTIVE:
            self._qs_count += 1
            if self._qs_count >= self.quick_stop_cycles:
                self.state = State.SWITCH_ON_DISABLED
