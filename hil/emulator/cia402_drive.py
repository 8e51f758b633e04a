"""One emulated servo drive's CiA 402 application: the device control state machine, the modes
of operation and the drive's own loops, stepped once per SYNC (no I/O: the node feeds it).

The controlword (0x6040) is acted on whenever it arrives (:meth:`DriveEmulator.set_controlword`:
an SDO write at once, an RPDO at the SYNC that applies it); the time-driven parts (quick stop
ramp, fault reaction, following error, actual values) run in :meth:`DriveEmulator.step` /
:meth:`DriveEmulator.update`, before and after the plant's bus cycle. Transitions (CiA 402
numbers)::

    NOT READY TO SWITCH ON --plant ready (1)--> SWITCH ON DISABLED
    SWITCH ON DISABLED --shutdown (2)--> READY TO SWITCH ON
    READY TO SWITCH ON --switch on (3)--> SWITCHED ON;  --enable operation (3+4)--> OPERATION ENABLED
    SWITCHED ON --enable operation (4)--> OPERATION ENABLED;  --shutdown (6)--> READY
    OPERATION ENABLED --switch on (5)--> SWITCHED ON;  --shutdown (8)--> READY
    OPERATION ENABLED --quick stop (11)--> QUICK STOP ACTIVE
    QUICK STOP ACTIVE --stopped, option 1/2 (12)--> SWITCH ON DISABLED; --enable operation, option 5/6 (16)--> OE
    any but FAULT --disable voltage (7, 9, 10, 12)--> SWITCH ON DISABLED
    READY TO SWITCH ON / SWITCHED ON --quick stop (7, 10)--> SWITCH ON DISABLED
    any --fault (13)--> FAULT REACTION ACTIVE --one cycle, drive disabled (14)--> FAULT
    FAULT --fault reset: rising edge of bit 7, no injected fault (15)--> SWITCH ON DISABLED

(a plant fault still present faults the drive again after the next plant step).

Modes of operation (0x6060 → 0x6061 at once; 0x6502 = CSP bit 7 | CSV bit 8):

* 9 cyclic synchronous velocity: the plant's velocity command is 0x60FF (increments/s at the motor);
* 8 cyclic synchronous position: the drive closes the position loop, command = (0x607A − the
  previous 0x607A) / cycle (feed-forward) + 0x2003 × (0x607A − 0x6064) (1/s); a setpoint further
  than 0x6065 from the position faults the drive (EMCY 0x8611, following error);
* −1 analog velocity (manufacturer-specific, the paper's interface; a negative 0x6060 value is a
  manufacturer-specific mode in CiA 402, documented in ``drive.eds``): the DA code 0x2001 is the
  command, the same device control state machine as every mode (a fault passes FAULT REACTION
  ACTIVE for one cycle); a quick stop ignores the DA code (zero command) and, by 0x605A, disables
  at once (0), holds zero for ``quick_stop_cycles`` then SWITCH ON DISABLED (1, 2), or stays in
  QUICK STOP ACTIVE (5, 6);
* 0 (no mode, the power-on value): an enabled drive holds zero speed.

Quick stop (0x605A): 0 disable at once; 1, 2 ramp the velocity command to zero with 0x6085
(increments/s²) then SWITCH ON DISABLED; 5, 6 ramp down and stay in QUICK STOP ACTIVE.
"""

from __future__ import annotations

from typing import Callable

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

MODE_ANALOG_VELOCITY = -1  # manufacturer-specific: the DA code 0x2001
MODE_NONE, MODE_CSP, MODE_CSV = 0, 8, 9
SUPPORTED_MODES = frozenset({MODE_ANALOG_VELOCITY, MODE_NONE, MODE_CSP, MODE_CSV})
SUPPORTED_DRIVE_MODES = 1 << 7 | 1 << 8  # 0x6502: CSP, CSV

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
    (State.READY_TO_SWITCH_ON, Command.QUICK_STOP): State.SWITCH_ON_DISABLED,  # (7)
    (State.SWITCHED_ON, Command.QUICK_STOP): State.SWITCH_ON_DISABLED,  # (10)
}
ENABLE_ON = frozenset({State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE})


def plant_error_code(plant_status: int) -> int:
    """The drive's error code for a plant drive status (0: no fault; a fault code the plant does
    not name: the generic error)."""
    if plant_status < PLANT_FIRST_FAULT:
        return 0
    return PLANT_FAULT_CODES.get(plant_status, ErrorCode.GENERIC)


def wrap32(v: int) -> int:
    """``v`` as a signed 32-bit integer (modulo 2**32)."""
    return (v + (1 << 31)) % (1 << 32) - (1 << 31)


class DriveEmulator:
    """One axis's CiA 402 application. ``on_fault(code)``: called once when a fault is raised
    (the node's EMCY, 0x1001, 0x1003); ``on_fault_reset()``: after a fault reset."""

    def __init__(self, node_id: int, quick_stop_cycles: int = 200,
                 on_fault: Callable[[int], None] | None = None,
                 on_fault_reset: Callable[[], None] | None = None) -> None:
        self.node_id = node_id
        self.quick_stop_cycles = quick_stop_cycles
        self.on_fault = on_fault or (lambda code: None)
        self.on_fault_reset = on_fault_reset or (lambda: None)
        self.reset_application()

    def reset_application(self) -> None:
        """Power-on / NMT reset node values of every application object."""
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.controlword = 0
        self._last_cw = 0
        self.error_code = 0
        self.forced_fault = 0  # error code injected by a test (0: none)
        self.new_fault = False  # set for one cycle when the drive enters FAULT (EMCY due; legacy view)
        self.mode = MODE_NONE  # 0x6060
        self.mode_display = MODE_NONE  # 0x6061
        self.target_velocity = 0  # 0x60FF, increments/s
        self.target_position = 0  # 0x607A, increments
        self._prev_target: int | None = None
        self.da_code = 0  # 0x2001
        self.cycle_counter = 0  # 0x2002
        self.position = 0  # 0x6064, increments
        self.velocity = 0  # 0x606C, increments/s
        self.torque = 0  # 0x6077, per mille (the plant reports no torque: 0)
        self.quick_stop_option = 2  # 0x605A
        self.quick_stop_decel = 1_000_000  # 0x6085, increments/s²
        self.following_window = 100_000  # 0x6065, increments
        self.position_gain = 50.0  # 0x2003, 1/s
        self.command_inc_s = 0.0  # the velocity command to the plant (standard modes)
        self._qs_count = 0
        self._qs_v = 0.0

    # ------------------------------------------------------------------ the words
    @property
    def enable(self) -> bool:
        return self.state in ENABLE_ON

    @property
    def analog(self) -> bool:
        """True in the manufacturer-specific analog velocity mode (command: the DA code)."""
        return self.mode_display == MODE_ANALOG_VELOCITY

    @property
    def zero_command(self) -> bool:
        """True when the analog DA command must be ignored (quick stop: brake at zero speed)."""
        return self.state is State.QUICK_STOP_ACTIVE

    @property
    def statusword(self) -> int:
        powered = self.state is not State.NOT_READY_TO_SWITCH_ON
        return statusword(self.state, voltage_enabled=powered, remote=powered)

    def set_mode(self, mode: int) -> None:
        """0x6060 written; 0x6061 follows at once (ValueError: not a supported mode)."""
        if mode not in SUPPORTED_MODES:
            raise ValueError(f"mode of operation {mode} not supported")
        self.mode = self.mode_display = mode
        self._prev_target = None

    def set_controlword(self, controlword: int) -> None:
        """Act on a controlword (transitions, fault reset on the rising edge of bit 7)."""
        self.controlword = controlword
        cmd = command_of(controlword)
        rising_reset = bool(controlword & 0x80) and not (self._last_cw & 0x80)
        self._last_cw = controlword
        if self.state is State.FAULT:
            if rising_reset and not self.forced_fault:
                self.state = State.SWITCH_ON_DISABLED
                self.error_code = 0
                self.on_fault_reset()
            return
        if self.state in (State.FAULT_REACTION_ACTIVE, State.NOT_READY_TO_SWITCH_ON):
            return
        if self.state is State.QUICK_STOP_ACTIVE and cmd is Command.ENABLE_OPERATION \
                and self.quick_stop_option in (5, 6, 7, 8):
            self.state = State.OPERATION_ENABLED  # (16)
            return
        nxt = TRANSITIONS.get((self.state, cmd))
        if nxt is None:
            return
        if nxt is State.QUICK_STOP_ACTIVE:
            self._qs_count = 0
            self._qs_v = self.command_inc_s
            if self.quick_stop_option == 0:
                nxt = State.SWITCH_ON_DISABLED
        if nxt is State.OPERATION_ENABLED:
            self._prev_target = None
        self.state = nxt

    _plant_fault = 0

    def fault(self, code: int) -> None:
        """Raise a fault with this error code (no-op while already in fault)."""
        if self.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            return
        self.error_code = int(code)
        self.new_fault = True
        self.state = State.FAULT_REACTION_ACTIVE
        self.command_inc_s = 0.0
        self.on_fault(int(code))

    # ------------------------------------------------------------------ the cycle
    def step(self, dt_s: float) -> None:
        """Before the plant's bus cycle (``dt_s`` s): the controlword of this cycle is applied
        (RPDO), compute the velocity command (increments/s) of the mode."""
        self.new_fault = False
        if self.state is State.FAULT_REACTION_ACTIVE:
            self.state = State.FAULT  # (14): the drive is disabled
        if self.state is State.QUICK_STOP_ACTIVE:
            if self.analog:
                self.command_inc_s = 0.0
                return
            dv = self.quick_stop_decel * dt_s
            v = self._qs_v
            self._qs_v = v - dv if v > dv else v + dv if v < -dv else 0.0
            self.command_inc_s = self._qs_v
            return
        if self.state is not State.OPERATION_ENABLED:
            self.command_inc_s = 0.0
            self._prev_target = None
            return
        mode = self.mode_display
        if mode == MODE_CSV:
            self.command_inc_s = float(self.target_velocity)
        elif mode == MODE_CSP:
            target = self.target_position
            prev = target if self._prev_target is None else self._prev_target
            self._prev_target = target
            err = wrap32(target - self.position)
            if abs(err) > self.following_window:
                self.fault(ErrorCode.FOLLOWING_ERROR)
                return
            self.command_inc_s = wrap32(target - prev) / dt_s + self.position_gain * err
        else:
            self.command_inc_s = 0.0

    def update(self, plant_status: int, position_inc: int, dt_s: float) -> None:
        """After the plant's bus cycle: actual values, the plant's ready / fault status."""
        self.velocity = wrap32(round(wrap32(position_inc - self.position) / dt_s))
        self.position = position_inc
        self._plant_fault = plant_error_code(plant_status)
        code = self.forced_fault or self._plant_fault
        if code and self.state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            self.fault(code)
            return
        if self.state is State.NOT_READY_TO_SWITCH_ON and plant_status != PLANT_NOT_READY:
            self.state = State.SWITCH_ON_DISABLED
        elif self.state is State.QUICK_STOP_ACTIVE:
            if self.analog:
                self._qs_count += 1
                if self._qs_count >= self.quick_stop_cycles and self.quick_stop_option not in (5, 6, 7, 8):
                    self.state = State.SWITCH_ON_DISABLED
            elif self._qs_v == 0.0 and self.quick_stop_option not in (5, 6, 7, 8):
                self.state = State.SWITCH_ON_DISABLED  # (12): stopped
