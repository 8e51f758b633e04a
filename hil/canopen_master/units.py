"""Joint units ↔ drive units: rad at the joint ↔ position increments, rad/s ↔ the drive's
velocity unit, through the gear ratio and the polarity.

``increments_per_rev`` counts the drive's position unit per motor revolution, ``gear_ratio``
motor revolutions per joint revolution, ``polarity`` +1 or -1 (the drive counts the other way).
Velocity units: ``inc/s`` (position increments per second) or motor speed in ``rpm``,
``0.1rpm``, ``0.01rpm``, ``0.001rpm``. Drive values are integers (rounded to the nearest);
an integer sent back through both conversions comes out unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: velocity unit → drive units per (motor revolution per second), None: position increments/s
VELOCITY_UNITS: dict[str, float | None] = {
    "inc/s": None, "rpm": 60.0, "0.1rpm": 600.0, "0.01rpm": 6000.0, "0.001rpm": 60000.0,
}


@dataclass(frozen=True)
class Units:
    """Scaling of one axis (see the module docstring)."""

    increments_per_rev: int = 1 << 20
    gear_ratio: float = 1.0
    polarity: int = 1
    velocity_unit: str = "inc/s"

    def __post_init__(self) -> None:
        if self.velocity_unit not in VELOCITY_UNITS:
            raise ValueError(f"velocity_unit must be one of {sorted(VELOCITY_UNITS)}, got {self.velocity_unit!r}")
        if self.polarity not in (1, -1):
            raise ValueError(f"polarity must be 1 or -1, got {self.polarity!r}")
        if self.increments_per_rev < 1 or not math.isfinite(self.gear_ratio) or self.gear_ratio <= 0:
            raise ValueError("increments_per_rev >= 1 and a finite gear_ratio > 0 required")

    @property
    def increments_per_rad(self) -> float:
        """Drive position increments per joint radian (signed by the polarity)."""
        return self.polarity * self.increments_per_rev * self.gear_ratio / (2.0 * math.pi)

    @property
    def velocity_units_per_rad_s(self) -> float:
        """Drive velocity units per joint rad/s (signed by the polarity)."""
        per_rev_s = VELOCITY_UNITS[self.velocity_unit]
        if per_rev_s is None:
            return self.increments_per_rad
        return self.polarity * per_rev_s * self.gear_ratio / (2.0 * math.pi)

    def position_to_drive(self, q_rad: float) -> int:
        """Joint angle (rad) → drive position (increments, nearest integer)."""
        return round(q_rad * self.increments_per_rad)

    def position_from_drive(self, increments: int) -> float:
        """Drive position (increments) → joint angle (rad)."""
        return increments / self.increments_per_rad

    def velocity_to_drive(self, qd_rad_s: float) -> int:
        """Joint speed (rad/s) → drive velocity (its unit, nearest integer)."""
        return round(qd_rad_s * self.velocity_units_per_rad_s)

    def velocity_from_drive(self, value: int) -> float:
        """Drive velocity (its unit) → joint speed (rad/s)."""
        return value / self.velocity_units_per_rad_s
