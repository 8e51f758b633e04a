"""Joint feedback: absolute position read once at power-on, then incremental encoder counts.

``q[i] = (abs_turns[i]·2π + inc_delta[i]·2π / counts_per_rev) / reducer_ratio[i]`` where
``inc_delta`` is the wrap-safe sum of counter differences since power-on (exact integers, no
drift). No joint angle exists until :meth:`Feedback.power_on` succeeded.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from controller.frames import AbsolutePosition, as_list
from controller.robot import Robot
from controller.errors import UserError


class FeedbackError(UserError):
    """Bad absolute-position data at power-on."""


class Feedback:
    """Joint angles (rad, reducer output) from the robot's encoders."""

    def __init__(self, robot: Robot, max_counts_per_tick: int | None = None) -> None:
        """``max_counts_per_tick``: plausibility bound of one tick's counter difference (a larger
        jump is an encoder fault: a glitch, a broken line); None disables the check."""
        n = len(robot.reducer_ratio)
        self.max_counts_per_tick = max_counts_per_tick
        self.fault: str | None = None
        self.ratio = [float(x) for x in robot.reducer_ratio]
        self.cpr = robot.incremental_counts_per_rev
        self._rad_per_count = 2 * math.pi / self.cpr  # motor rad per incremental count
        self.single_turn_range = 1 << robot.abs_single_turn_bits
        self.multi_turn_half = 1 << (robot.abs_multi_turn_bits - 1)
        self._mod = 1 << robot.incremental_counter_bits
        self._half = self._mod >> 1
        self._abs_motor_rad = [0.0] * n
        self._last = [0] * n
        self._delta = [0] * n
        self.ready = False
        self.q = np.zeros(n)  # updated in place by step()
        self.q_list = [0.0] * n
        src = getattr(robot, "source", "robot")  # named in a power-on range error
        self._bits = (f"{src}: drives.abs_single_turn_bits = {robot.abs_single_turn_bits}, "
                      f"abs_multi_turn_bits = {robot.abs_multi_turn_bits}")

    def power_on(self, absolute: Sequence[AbsolutePosition], counts: Sequence[int]) -> np.ndarray:
        """Latch the absolute reading (one per axis) and the incremental counters read with it."""
        if len(absolute) != len(self.ratio) or len(counts) != len(self.ratio):
            raise FeedbackError(f"expected {len(self.ratio)} absolute positions and counters")
        for i, a in enumerate(absolute):
            if not 0 <= a.single_turn < self.single_turn_range:
                raise FeedbackError(f"axis {i + 1}: single-turn value {a.single_turn} outside "
                                    f"0..{self.single_turn_range - 1} ({self._bits})")
            if not -self.multi_turn_half <= a.multi_turn < self.multi_turn_half:
                raise FeedbackError(f"axis {i + 1}: multi-turn value {a.multi_turn} outside the "
                                    f"{2 * self.multi_turn_half}-turn range ({self._bits})")
            self._abs_motor_rad[i] = (a.multi_turn + a.single_turn / self.single_turn_range) * 2 * math.pi
            self._last[i] = int(counts[i]) % self._mod
            self._delta[i] = 0
        self.ready = True
        self._update()
        return self.q

    def step(self, counts: Sequence[int], periods: int = 1) -> np.ndarray:
        """Add this tick's counter differences (32-bit wrap-safe); returns joint angles (rad).
        ``periods``: periods since the last read (more than 1 after skipped slots: the
        plausibility bound scales with them)."""
        if not self.ready:
            raise FeedbackError("no absolute position read yet: power on first")
        mod, half = self._mod, self._half
        bound = self.max_counts_per_tick
        if bound is not None and periods > 1:
            bound *= periods
        last, delta = self._last, self._delta
        for i, c in enumerate(as_list(counts)):
            c = int(c) % mod
            d = (c - last[i]) % mod
            if d >= half:
                d -= mod
            if bound is not None and (d > bound or d < -bound) and self.fault is None:
                span = "one tick" if periods <= 1 else f"{periods} periods"
                self.fault = (f"encoder of axis {i + 1}: counter jumped {d:+d} counts in {span} "
                              f"(plausible at most ±{bound})")
            delta[i] += d
            last[i] = c
        self._update()
        return self.q

    def motor_angle(self, i: int) -> float:
        """Motor shaft angle of axis i (rad, multi-turn)."""
        return self._abs_motor_rad[i] + self._delta[i] * self._rad_per_count

    def _update(self) -> None:
        # motor_angle(i) / ratio[i] for every axis, one write into the array
        k = self._rad_per_count
        #: the joint angles as plain floats (the same values as :attr:`q`)
        self.q_list = [(a + d * k) / r for a, d, r in zip(self._abs_motor_rad, self._delta, self.ratio)]
        self.q[:] = self.q_list


def encode_absolute(motor_angle_rad: float, single_turn_bits: int) -> AbsolutePosition:
    """The absolute encoder's reading of a motor angle (rad): floor to whole counts."""
    total = math.floor(motor_angle_rad / (2 * math.pi) * (1 << single_turn_bits))
    turns, st = divmod(total, 1 << single_turn_bits)
    return AbsolutePosition(multi_turn=int(turns), single_turn=int(st))
