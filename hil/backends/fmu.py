"""The in-process FMU backend: plays the servo cabinet and the robot, in lockstep with the loop.

Each tick: DA codes → volts → ``drive{i}.command_V``; enables → ``drive{i}.enable``; one FMU
communication step of the loop period; the motor angles come back as quantised incremental
encoder counts (the 32-bit counter starts at an arbitrary offset and wraps) and, once at power-on,
as the absolute encoder reading (multi-turn + single-turn counts) that the RS232 link would give
(both encoders emulated by :mod:`hil.emulator.encoders`).
Deterministic: the same inputs give bit-identical outputs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from controller.checks import integer, numbers
from controller.errors import UserError
from controller.frames import AbsolutePosition, Actuators, Sensors
from controller.robot import Robot
from hil.emulator.encoders import AbsoluteEncoder, IncrementalEncoder
from hil.io import BackendABC, BackendError

N = 6
INPUTS = tuple(f"drive{i}.command_V" for i in range(1, N + 1)) + tuple(
    f"drive{i}.enable" for i in range(1, N + 1))
OUTPUTS = (tuple(f"motor{i}.angle_rad" for i in range(1, N + 1))
           + tuple(f"drive{i}.status" for i in range(1, N + 1))
           + ("accel.x_mps2", "accel.y_mps2", "accel.z_mps2")
           + tuple(f"joint{i}.angle_rad" for i in range(1, N + 1))
           + ("tcp.x_m", "tcp.y_m", "tcp.z_m"))
MONITOR_SIGNALS = tuple((f"plant.joint{i}_rad", "rad") for i in range(1, N + 1)) + (
    ("plant.tcp_x_m", "m"), ("plant.tcp_y_m", "m"), ("plant.tcp_z_m", "m"))


@dataclass(frozen=True)
class FmuBackendOptions:
    """Options of the ``fmu`` backend (the ``[backend]`` table of a bench file).

    ``fmu``: path of a plant FMU (default: build the robot FMU from ``plant_fmu/src``);
    ``port_map``: TOML file or table mapping the bench's port names to the FMU's variables;
    ``q0_deg``: joint angles the robot starts at (default: the robot file's home);
    ``counter_offset``: the incremental counters' value at motor angle 0 (arbitrary; default
    close to the 32-bit wrap so that every run crosses it); ``parameters``: FMU parameter
    overrides by the plant's own names (e.g. ``payload_kg``, ``noise_std_mps2``).
    """

    fmu: str | None = None
    port_map: str | Mapping[str, str] | None = None
    q0_deg: tuple[float, ...] | None = None
    counter_offset: int = 2**32 - 40_000
    parameters: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.q0_deg is not None:
            numbers(self.q0_deg, "q0_deg", N, -720.0, 720.0, "deg", error=FmuOptionsError)
        integer(self.counter_offset, "counter_offset", 0, 2**64 - 1, "counts", error=FmuOptionsError)
        for name in ("fmu", "port_map"):
            v = getattr(self, name)
            if isinstance(v, str) and (not v or "\0" in v):
                raise FmuOptionsError(f"{name} must be a file path, got {v!r}")


class FmuOptionsError(UserError):
    """A bad ``[backend]`` option of the ``fmu`` backend."""


class FmuBackend(BackendABC):
    """Backend ``fmu``: :class:`plant_fmu.plant.FmuPlant` stepped once per tick.

    In real time (``lockstep`` False) the plant is also stepped over the slots the loop skipped,
    with the actuators of the last tick held (as a real plant sees a held DA output), so that
    its time stays the loop's (:meth:`advance_to`); in lockstep it is stepped by ``write`` only.
    """

    name = "fmu"
    options_class = FmuBackendOptions
    #: False (the bench): a plant error is reported as a lost link by the next :meth:`read`
    #: (the controller faults with the plant's message, the bench safe-stops and records);
    #: True (the cabinet emulator): :meth:`write` raises :class:`BackendError`
    plant_error_raises = False
    monitor_signals = MONITOR_SIGNALS
    supported_faults = ("plant_error",)

    def __init__(self, robot: Robot, period_s: float, options: FmuBackendOptions | None = None) -> None:
        self.robot = robot
        self.period_s = period_s
        self.options = options or FmuBackendOptions()
        q0 = self.options.q0_deg
        self.q0 = robot.home.copy() if q0 is None else np.radians(np.asarray(q0, dtype=float))
        if self.q0.shape != (N,):
            raise BackendError(f"backend q0_deg: expected 6 joint angles, got {list(q0 or [])}")
        if not robot.within_limits(self.q0):
            raise BackendError("backend q0_deg: start pose is outside the joint limits")
        self.absolute_encoder = AbsoluteEncoder(robot.abs_single_turn_bits, robot.abs_multi_turn_bits)
        self.incremental_encoder = IncrementalEncoder(robot.incremental_counts_per_rev,
                                                      robot.incremental_counter_bits, self.options.counter_offset)
        self._u = np.zeros(len(INPUTS))
        self._volts_per_code = robot.da_full_scale_V / ((1 << (robot.da_bits - 1)) - 1)
        self._y: np.ndarray | None = None
        self.plant = None
        #: the plant's error message once a step failed (the link is then lost), else None
        self.plant_failure: str | None = None

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        from plant_fmu.parameters import fmu_start_values
        from plant_fmu.plant import FmuPlant, PlantError

        self._plant_error = PlantError
        fmu = self.options.fmu
        if fmu is None:
            from plant_fmu.build import build_fmu

            if self.robot.dynamics is None:
                raise BackendError(
                    f"{self.robot.source}: the robot file has no [dynamics] table, which the robot plant "
                    "FMU takes its masses, inertias and stiffnesses from (copy and adapt the table of "
                    "controller/robots/er3a_c60.toml), or give your own plant FMU (backend fmu = ...)")

            try:
                fmu_path = build_fmu()
            except OSError as exc:  # the build cache: the plant's files, not an output of the run
                raise BackendError(f"cannot build the robot plant FMU: {exc.strerror or exc}"
                                   + (f" ({exc.filename})" if exc.filename else "")) from None
        else:
            fmu_path = Path(fmu)
            if not fmu_path.is_file():
                raise BackendError(f"backend fmu: no FMU file at {fmu_path}")
        try:
            start = fmu_start_values(self.robot, q0=self.q0, **dict(self.options.parameters))
        except (TypeError, ValueError) as exc:
            raise BackendError(f"backend parameters: {exc}") from None
        try:
            self.plant = FmuPlant(fmu_path, self.options.port_map, inputs=INPUTS, outputs=OUTPUTS,
                                  step_s=self.period_s, start_values=start)
        except PlantError as exc:
            raise BackendError(f"cannot start the plant FMU {fmu_path}: {exc}") from None
        except OSError as exc:  # extracting or loading the FMU: the plant's I/O, not an output file
            where = f" ({exc.filename})" if exc.filename else ""
            raise BackendError(f"cannot start the plant FMU {fmu_path}: {exc.strerror or exc}{where}") from None
        self._y = self.plant.outputs()
        self.plant_failure = None

    def power_on(self) -> tuple[list[AbsolutePosition], np.ndarray]:
        """The absolute encoder read (what RS232 would deliver) and the counters latched with it."""
        y = self._outputs()
        absolute = [AbsolutePosition(*self.absolute_encoder.words(float(y[i]))) for i in range(N)]
        counts = np.zeros(N, dtype=np.int64)
        self._counts(y, counts)
        return absolute, counts

    def _outputs(self) -> np.ndarray:
        if self.plant is None:
            raise BackendError("fmu backend: open() first")
        return self._y

    def _counts(self, y: np.ndarray, out: np.ndarray) -> None:
        count = self.incremental_encoder.count
        for i in range(N):
            out[i] = count(y[i])

    def read(self, sensors: Sensors) -> None:
        """The sensors from the plant's last outputs; after a plant error the link is reported
        lost with the plant's own message (the controller faults, the bench safe-stops)."""
        y = self._outputs()
        self._counts(y, sensors.counts)
        for i in range(N):
            sensors.status[i] = int(round(y[N + i]))
        sensors.accel_mps2[:] = y[2 * N:2 * N + 3]
        sensors.link_ok = self.plant_failure is None
        sensors.link_why = self.plant_failure or ""

    def write(self, actuators: Actuators) -> None:
        """Apply DA codes and enables, then advance the plant one period (not after it failed:
        its outputs are held, as a dead cabinet's last values)."""
        if self.plant_failure is not None:
            return
        np.multiply(actuators.da_code, self._volts_per_code, out=self._u[:N])  # = code_to_volts
        self._u[N:] = actuators.enable
        self.plant.set_inputs(self._u)
        self._step_plant(1)

    def _step_plant(self, n: int) -> None:
        try:
            for _ in range(n):
                self.plant.step()
        except self._plant_error as exc:
            self.plant_failure = f"plant FMU error at t = {self.plant.time_s:.3f} s: {exc}"
            if self.plant_error_raises:
                raise BackendError(self.plant_failure) from None
            return
        self._y = self.plant.outputs()

    def advance_to(self, t_s: float) -> None:
        """Real time: step the plant, inputs held, up to the loop's time ``t_s`` (s)."""
        if self.lockstep or self.plant is None:
            return
        behind = round(t_s / self.period_s) - round(self.plant.time_s / self.period_s)
        if behind <= 0 or self.plant_failure is not None:
            return
        self._step_plant(behind)

    def inject_fault(self, name: str, **params: object) -> None:
        """``plant_error``: the next step is called at a communication point the FMU did not
        reach, which the plant FMU itself rejects (fmi2Error with its own log message)."""
        if name != "plant_error":
            super().inject_fault(name, **params)
        self.plant._k += 7

    def monitor(self, out: np.ndarray) -> None:
        y = self._outputs()
        out[:] = y[2 * N + 3:]

    def close(self) -> None:
        if self.plant is not None:
            self.plant.close()
            self.plant = None
