"""DA output: motor speed command (rad/s) → analog volts (± full scale) → signed DA code.

``code = round(w / w_max · (2**(bits-1) − 1))`` clamped to ``[−2**(bits-1), 2**(bits-1) − 1]``;
``volts = code / (2**(bits-1) − 1) · full_scale``. Saturated ticks and the largest
quantisation error are counted per axis.
"""

from __future__ import annotations

from math import isfinite

import numpy as np

from controller.frames import as_list
from controller.robot import Robot


def code_to_volts(code, bits: int, full_scale_V: float):
    """Inverse of the DA mapping (what the converter outputs), volts."""
    return np.asarray(code, dtype=float) * (full_scale_V / ((1 << (bits - 1)) - 1))


class DaOutput:
    def __init__(self, robot: Robot) -> None:
        self.bits = robot.da_bits
        self.full_scale_V = robot.da_full_scale_V
        self.code_max = (1 << (self.bits - 1)) - 1
        self.code_min = -(1 << (self.bits - 1))
        # codes per motor rad/s, as plain floats (the per-tick work is on six plain numbers)
        self._scale = (self.code_max / np.asarray(robot.motor_max_speed_rad_s, dtype=float)).tolist()
        self.saturated_ticks = np.zeros(len(self._scale), dtype=np.int64)
        self.max_quantisation_error = np.zeros(len(self._scale))  # in codes (<= 0.5 unsaturated)
        self._worst = [0.0] * len(self._scale)  # the same, as plain floats (read every tick)

    def step(self, speed_cmd_rad_s, code_out: np.ndarray) -> np.ndarray:
        """Write the DA codes for a motor speed command (rad/s: an array or a list of floats)
        into ``code_out`` (int array)."""
        hi, lo = self.code_max, self.code_min
        worst = self._worst
        codes = []
        for i, (w, scale) in enumerate(zip(as_list(speed_cmd_rad_s), self._scale)):
            x = w * scale
            if not isfinite(x):  # NaN/inf is no speed: output 0 and count it saturated
                self.saturated_ticks[i] += 1
                x = 0.0
            r = round(x)  # to the nearest code, ties to even (as np.rint)
            if r > hi or r < lo:
                self.saturated_ticks[i] += 1
                r = hi if r > hi else lo
            else:
                e = abs(r - x)
                if e > worst[i]:
                    worst[i] = e
                    self.max_quantisation_error[i] = e
            codes.append(r)
        code_out[:] = codes
        return code_out
