"""The in-process FMU backend: plays the servo cabinet and the robot, in lockstep with the loop.

A thin adapter of the bench's backend interface over :class:`hil.emulator.plant_host.PlantHost`
(the same plant host the emulated cabinet steps): each tick the DA codes and enables go in, one
FMU communication step of the loop period, the incremental encoder counts, drive statuses and
tool acceleration come back; at power-on the absolute encoder reading the RS232 link would give.
A plant error is reported as a lost link by the next :meth:`FmuBackend.read` (the controller
faults with the plant's message, the bench safe-stops and records).
Deterministic: the same inputs give bit-identical outputs.
"""

from __future__ import annotations

import numpy as np

from controller.frames import AbsolutePosition, Actuators, Sensors
from controller.robot import Robot
from hil.emulator.plant_host import MONITOR_SIGNALS, PlantHost, PlantOptions, PlantOptionsError, PlantStartError
from hil.io import BackendABC, BackendError

class FmuBackend(BackendABC):
    """Backend ``fmu``: :class:`plant_fmu.plant.FmuPlant` stepped once per tick.

    In real time (``lockstep`` False) the plant is also stepped over the slots the loop skipped,
    with the actuators of the last tick held (as a real plant sees a held DA output), so that
    its time stays the loop's (:meth:`advance_to`); in lockstep it is stepped by ``write`` only.
    """

    name = "fmu"
    options_class = PlantOptions  # the plant's options are the backend's
    monitor_signals = MONITOR_SIGNALS
    supported_faults = ("plant_error",)

    def __init__(self, robot: Robot, period_s: float, options: PlantOptions | None = None) -> None:
        self.robot = robot
        self.period_s = period_s
        self.options = options or PlantOptions()
        try:
            self.plant = PlantHost(robot, period_s, self.options)
        except PlantOptionsError as exc:
            raise BackendError(f"backend {exc}") from None

    @classmethod
    def start_pose_rad(cls, options, robot: Robot) -> np.ndarray:
        """The plant starts at ``q0_deg`` (the robot's home when not given)."""
        q0 = dict(options).get("q0_deg")
        return robot.home.copy() if q0 is None else np.radians(np.asarray(q0, dtype=float))

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        try:
            self.plant.open()
        except PlantStartError as exc:
            raise BackendError(str(exc)) from None

    def power_on(self) -> tuple[list[AbsolutePosition], np.ndarray]:
        """The absolute encoder read (what RS232 would deliver) and the counters latched with it."""
        return self._open().power_on()

    def _open(self) -> PlantHost:
        if not self.plant.is_open:
            raise BackendError("fmu backend: open() first")
        return self.plant

    def read(self, sensors: Sensors) -> None:
        """The sensors from the plant's last outputs; after a plant error the link is reported
        lost with the plant's own message (the controller faults, the bench safe-stops)."""
        plant = self._open()
        plant.read(sensors)
        sensors.link_ok = plant.failure is None
        sensors.link_why = plant.failure or ""

    def write(self, actuators: Actuators) -> None:
        """Apply DA codes and enables, then advance the plant one period (not after it failed:
        its outputs are held, as a dead cabinet's last values)."""
        plant = self.plant
        if plant.failure is not None:
            return
        plant.apply(actuators.da_code, actuators.enable)
        plant.step(1)

    def advance_to(self, t_s: float) -> None:
        """Real time: step the plant, inputs held, up to the loop's time ``t_s`` (s)."""
        plant = self.plant
        if self.lockstep or not plant.is_open:
            return
        behind = round(t_s / self.period_s) - round(plant.time_s / self.period_s)
        if behind > 0:
            plant.step(behind)

    def inject_fault(self, name: str, **params: object) -> None:
        """``plant_error``: the plant FMU rejects its next step (fmi2Error with its own log message)."""
        if name != "plant_error":
            super().inject_fault(name, **params)
        self.plant.fail_next_step()

    def monitor(self, out: np.ndarray) -> None:
        self._open().monitor(out)

    def close(self) -> None:
        self.plant.close()
