"""The I/O frames exchanged each tick between the controller task and a backend.

Both are preallocated once and mutated in place (no per-tick allocation). ``hil.io`` re-exports
them; they live here because the controller is pure and imports nothing from ``hil``.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

N_AXES = 6


def as_list(values) -> list:
    """The values of a frame array (or any sequence) as a list of Python scalars: the hot paths
    compute on plain floats and ints, several times cheaper than numpy calls on six values."""
    return values.tolist() if type(values) is np.ndarray else list(values)


class DriveStatus(enum.IntEnum):
    """Drive status as reported by every backend (the plant FMU's ``drive{i}.status`` codes)."""

    NOT_READY = 0
    READY = 1
    ENABLED = 2
    FAULT = 10  # unspecified fault (e.g. from a CiA 402 drive without a known error code)
    FAULT_OVERSPEED = 11
    FAULT_TORQUE = 12
    FAULT_FOLLOWING = 13

    @staticmethod
    def is_fault(code: int) -> bool:
        return code >= DriveStatus.FAULT


@dataclass(eq=False)
class AbsolutePosition:
    """Power-on absolute encoder reading of one motor: whole turns and the position in the turn."""

    multi_turn: int  # signed whole motor turns
    single_turn: int  # counts within the turn, 0 .. 2**single_turn_bits - 1


@dataclass(eq=False)
class Sensors:
    """What a backend delivers each tick.

    ``counts``: raw incremental encoder counters (unsigned, wrapping at 2**bits);
    ``status``: :class:`DriveStatus` codes; ``accel_mps2``: end accelerometer in the tool frame
    (specific force, m/s²); ``link_ok``: False when the backend lost its plant (timeout, crash).
    """

    counts: np.ndarray = field(default_factory=lambda: np.zeros(N_AXES, dtype=np.int64))
    status: np.ndarray = field(default_factory=lambda: np.zeros(N_AXES, dtype=np.int64))
    accel_mps2: np.ndarray = field(default_factory=lambda: np.zeros(3))
    link_ok: bool = True
    link_why: str = ""  # the backend's reason when link_ok is False
    #: per axis, the drive's own words for its fault (e.g. a decoded CiA 402 EMCY), '' if none
    drive_why: list[str] = field(default_factory=lambda: [""] * N_AXES)


@dataclass(eq=False)
class Actuators:
    """What the controller commands each tick: DA converter codes (signed), drive enables, a
    one-tick fault-reset pulse per drive (CiA 402 controlword bit 7), and the same command for
    digital drives: ``qd_cmd_rad_s`` the speed command at the joint (rad/s, the DA code's speed
    divided by the reducer ratio; CSV → 0x60FF) and ``q_set_rad`` the joint position setpoint
    (rad; CSP → 0x607A)."""

    da_code: np.ndarray = field(default_factory=lambda: np.zeros(N_AXES, dtype=np.int64))
    enable: np.ndarray = field(default_factory=lambda: np.zeros(N_AXES, dtype=bool))
    fault_reset: np.ndarray = field(default_factory=lambda: np.zeros(N_AXES, dtype=bool))
    qd_cmd_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(N_AXES))
    q_set_rad: np.ndarray = field(default_factory=lambda: np.zeros(N_AXES))
