"""Per-joint P position loop with optional velocity feed-forward, output a motor speed command.

``w_motor[i] = ratio[i] · (kp[i]·(q_set[i] − q[i]) + kff·qd_set[i])`` (rad/s at the motor),
clamped to ± motor max speed. A following error above the limit on any joint raises the
``following_fault`` flag (the task then quick-stops).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controller.checks import number, numbers
from controller.frames import as_list
from controller.errors import UserError
from controller.robot import Robot

#: gains above this (1/s) ask more bandwidth than any 1 kHz position loop has
KP_MAX_1_S = 1000.0
#: a following-error limit above this (rad, ~29 deg) no longer protects anything
FOLLOWING_ERROR_MAX_RAD = 0.5


class PositionLoopConfigError(UserError):
    """A position-loop setting outside its range (gain, feed-forward, following-error limit)."""


@dataclass(frozen=True)
class PositionLoopConfig:
    kp_1_s: tuple[float, ...] = (40.0,) * 6  # proportional gain, 1/s (joint error rad -> rad/s)
    velocity_feedforward: float = 1.0  # 0 .. 1
    following_error_limit_rad: tuple[float, ...] = (0.05,) * 6

    def __post_init__(self) -> None:
        err = PositionLoopConfigError
        numbers(self.kp_1_s, "kp_1_s", 6, 0.0, KP_MAX_1_S, "1/s", lo_open=True, error=err)
        number(self.velocity_feedforward, "velocity_feedforward", 0.0, 1.0, error=err)
        numbers(self.following_error_limit_rad, "following_error_limit_rad", 6, 0.0, FOLLOWING_ERROR_MAX_RAD,
                "rad", lo_open=True, error=err)


@dataclass(eq=False)
class PositionLoop:
    robot: Robot
    config: PositionLoopConfig = PositionLoopConfig()
    speed_cmd: np.ndarray = field(default_factory=lambda: np.zeros(6))  # motor rad/s, in place
    error: np.ndarray = field(default_factory=lambda: np.zeros(6))  # joint rad
    following_fault: bool = False
    following_axis: int = -1

    def __post_init__(self) -> None:
        # plain floats: for six values several times cheaper than numpy calls (same IEEE results)
        self.reconfigure(self.config)
        self._ratio = [float(x) for x in self.robot.reducer_ratio]
        self._wmax = [float(x) for x in self.robot.motor_max_speed_rad_s]
        #: False when the last :meth:`step` gave a non-finite command (a NaN setpoint or feedback)
        self.finite = True
        self.speed_list = [0.0] * len(self.speed_cmd)

    def reconfigure(self, config: PositionLoopConfig) -> None:
        """Use ``config`` (gains, feed-forward, following-error limits) from the next
        :meth:`step` on; the caller applies it between ticks (the bench: at the start of one)."""
        if not isinstance(config, PositionLoopConfig):
            raise TypeError(f"a PositionLoopConfig, got {type(config).__name__}")
        self.config = config
        self._kp = [float(x) for x in config.kp_1_s]
        self._kff = float(config.velocity_feedforward)
        self._lim = [float(x) for x in config.following_error_limit_rad]

    def step(self, q_set: np.ndarray, qd_set: np.ndarray, q: np.ndarray) -> np.ndarray:
        """Motor speed command (rad/s) for setpoint ``q_set``/``qd_set`` and feedback ``q``."""
        kff = self._kff
        err = []
        speed = []
        finite = True
        over = -1
        for qs, qd, qi, kp, r, w, lim in zip(as_list(q_set), as_list(qd_set), as_list(q), self._kp,
                                             self._ratio, self._wmax, self._lim):
            e = qs - qi
            x = (kp * e + qd * kff) * r
            if x > w:  # clamped to ± the motor's top speed (NaN passes: it is caught below)
                x = w
            elif x < -w:
                x = -w
            elif x != x:
                finite = False
            if over < 0 and abs(e) > lim:
                over = len(err)
            err.append(e)
            speed.append(x)
        self.error[:] = err
        self.speed_cmd[:] = speed
        #: the last command as plain floats (the same values as :attr:`speed_cmd`)
        self.speed_list = speed
        self.finite = finite
        if over >= 0 and not self.following_fault:
            self.following_fault = True
            self.following_axis = over
        return self.speed_cmd

    def zero(self) -> np.ndarray:
        """Command zero speed (quick stop / disabled)."""
        self.speed_cmd[:] = 0.0
        self.speed_list = [0.0] * len(self.speed_cmd)
        return self.speed_cmd
