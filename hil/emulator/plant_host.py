"""The plant host: the robot plant FMU as the emulated cabinet (and the in-process ``fmu``
backend) drive it — built or loaded, started at the robot's start pose, its DA inputs and
encoder outputs scaled, its faults injected.

Inputs per step: DA codes → volts (``code × da_full_scale_V / (2^(da_bits−1) − 1)``) on
``drive{i}.command_V``, enables on ``drive{i}.enable``; one FMU communication step of
``step_s``. Outputs: the motor angles as quantised incremental encoder counts (the 32-bit
counter starts at ``counter_offset`` and wraps) and, at power-on, as the absolute encoder reading
(multi-turn + single-turn counts) the RS232 link gives (:mod:`hil.emulator.encoders`); the drive
statuses, the tool acceleration (m/s²) and the monitor signals (link angles, rad; TCP, m).

A failed step (``fmi2Error``) is not raised: :attr:`PlantHost.failure` holds the plant's message
from then on and the outputs stay those of the last good step (a dead cabinet's last values);
the caller decides what a failure means (the bench: a lost link; the cabinet: EMCY 0x6100).
Deterministic: the same inputs give bit-identical outputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from controller.checks import integer, numbers
from controller.errors import RunError, UserError
from controller.frames import AbsolutePosition, Sensors
from controller.robot import Robot
from hil.emulator.cia402_drive import wrap32
from hil.emulator.encoders import AbsoluteEncoder, IncrementalEncoder

N = 6
#: the FMU's input ports, in the order of :attr:`PlantHost.inputs`
INPUTS = tuple(f"drive{i}.command_V" for i in range(1, N + 1)) + tuple(
    f"drive{i}.enable" for i in range(1, N + 1))
#: the FMU's output ports read each step
OUTPUTS = (tuple(f"motor{i}.angle_rad" for i in range(1, N + 1))
           + tuple(f"drive{i}.status" for i in range(1, N + 1))
           + ("accel.x_mps2", "accel.y_mps2", "accel.z_mps2")
           + tuple(f"joint{i}.angle_rad" for i in range(1, N + 1))
           + ("tcp.x_m", "tcp.y_m", "tcp.z_m")
           + tuple(f"drive{i}.torque_Nm" for i in range(1, N + 1)))
#: the plant-side signals :meth:`PlantHost.monitor` writes, ``(name in the scheme, unit)``
MONITOR_SIGNALS = tuple((f"plant.joint{i}.link_rad", "rad") for i in range(1, N + 1)) + (
    ("plant.tcp.x_m", "m"), ("plant.tcp.y_m", "m"), ("plant.tcp.z_m", "m")) + tuple(
    (f"plant.drive{i}.torque_ratio", "") for i in range(1, N + 1))
#: where the monitor's two blocks sit in :data:`OUTPUTS`: link angles and tool, drive torques
_LINK_TOOL = slice(OUTPUTS.index("joint1.angle_rad"), OUTPUTS.index("tcp.z_m") + 1)
_TORQUE = slice(OUTPUTS.index("drive1.torque_Nm"), OUTPUTS.index(f"drive{N}.torque_Nm") + 1)
_N_LINK_TOOL = _LINK_TOOL.stop - _LINK_TOOL.start


class PlantOptionsError(UserError):
    """A bad plant option (``fmu``, ``port_map``, ``q0_deg``, ``counter_offset``)."""


class PlantStartError(RunError):
    """The plant FMU cannot be built, loaded or started."""


@dataclass(frozen=True)
class PlantOptions:
    """The plant's options (keys of the ``fmu`` backend's table and of the cabinet's).

    ``fmu``: path of a plant FMU (default: build the robot FMU from ``plant_fmu/src``);
    ``port_map``: TOML file or table mapping the bench's port names to the FMU's variables;
    ``q0_deg``: joint angles the robot starts at (deg; default: the robot file's home);
    ``counter_offset``: the incremental counters' value at motor angle 0 (counts; arbitrary,
    default close to the 32-bit wrap so that every run crosses it); ``parameters``: FMU parameter
    overrides by the plant's own names (e.g. ``payload_kg``, ``noise_std_mps2``).
    """

    fmu: str | None = None
    port_map: str | Mapping[str, str] | None = None
    q0_deg: tuple[float, ...] | None = None
    counter_offset: int = 2**32 - 40_000
    parameters: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.q0_deg is not None:
            numbers(self.q0_deg, "q0_deg", N, -720.0, 720.0, "deg", error=PlantOptionsError)
        integer(self.counter_offset, "counter_offset", 0, 2**64 - 1, "counts", error=PlantOptionsError)
        for name in ("fmu", "port_map"):
            v = getattr(self, name)
            if isinstance(v, str) and (not v or "\0" in v):
                raise PlantOptionsError(f"{name} must be a file path, got {v!r}")


class PlantHost:
    """One plant FMU stepped by its owner (see the module docstring); :meth:`open` /
    :meth:`close`."""

    def __init__(self, robot: Robot, step_s: float, options: PlantOptions | None = None) -> None:
        self.robot = robot
        self.step_s = step_s
        self.options = options or PlantOptions()
        q0 = self.options.q0_deg
        self.q0 = robot.home.copy() if q0 is None else np.radians(np.asarray(q0, dtype=float))
        if self.q0.shape != (N,):
            raise PlantOptionsError(f"q0_deg: expected 6 joint angles, got {list(q0 or [])}")
        if not robot.within_limits(self.q0):
            raise PlantOptionsError("q0_deg: start pose is outside the joint limits")
        self.absolute_encoder = AbsoluteEncoder(robot.abs_single_turn_bits, robot.abs_multi_turn_bits)
        self.incremental_encoder = IncrementalEncoder(robot.incremental_counts_per_rev,
                                                      robot.incremental_counter_bits, self.options.counter_offset)
        #: volts per DA code (the DA converter's step)
        self.volts_per_code = robot.da_full_scale_V / ((1 << (robot.da_bits - 1)) - 1)
        rad_per_inc = 2 * math.pi / robot.incremental_counts_per_rev
        #: per axis: DA code per motor speed of 1 increment/s (motor_max_speed ↔ full scale)
        self.code_per_inc_s = [rad_per_inc / float(w) * robot.da_full_scale_V / self.volts_per_code
                               for w in robot.motor_max_speed_rad_s]
        self._counter_mod = 1 << robot.incremental_counter_bits
        self.inputs = np.zeros(len(INPUTS))
        self._volts, self._enables = self.inputs[:N], self.inputs[N:]  # views, bound once
        self._y: np.ndarray | None = None
        self.fmu = None
        #: the plant's error message once a step failed, else None
        self.failure: str | None = None

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        """Build (or load) and start the FMU at the start pose; :class:`PlantStartError`."""
        from plant_fmu.parameters import fmu_start_values
        from plant_fmu.plant import FmuPlant, PlantError

        self._plant_error = PlantError
        fmu = self.options.fmu
        if fmu is None:
            from plant_fmu.build import build_fmu

            if self.robot.dynamics is None:
                raise PlantStartError(
                    f"{self.robot.source}: the robot file has no [dynamics] table, which the robot plant "
                    "FMU takes its masses, inertias and stiffnesses from (copy and adapt the table of "
                    "controller/robots/er3a_c60.toml), or give your own plant FMU (backend fmu = ...)")
            try:
                fmu_path = build_fmu()
            except OSError as exc:  # the build cache: the plant's files, not an output of the run
                raise PlantStartError(f"cannot build the robot plant FMU: {exc.strerror or exc}"
                                      + (f" ({exc.filename})" if exc.filename else "")) from None
        else:
            fmu_path = Path(fmu)
            if not fmu_path.is_file():
                raise PlantStartError(f"backend fmu: no FMU file at {fmu_path}")
        try:
            start = fmu_start_values(self.robot, q0=self.q0, **dict(self.options.parameters))
        except (TypeError, ValueError) as exc:
            raise PlantStartError(f"backend parameters: {exc}") from None
        try:
            self.fmu = FmuPlant(fmu_path, self.options.port_map, inputs=INPUTS, outputs=OUTPUTS,
                                step_s=self.step_s, start_values=start)
        except PlantError as exc:
            raise PlantStartError(f"cannot start the plant FMU {fmu_path}: {exc}") from None
        except OSError as exc:  # extracting or loading the FMU: the plant's I/O, not an output file
            where = f" ({exc.filename})" if exc.filename else ""
            raise PlantStartError(f"cannot start the plant FMU {fmu_path}: {exc.strerror or exc}{where}") from None
        self._y = self.fmu.outputs()
        self._per_limit = 1.0 / np.array([float(start[f"motor{i}.torque_limit_Nm"]) for i in range(1, N + 1)])
        self.failure = None

    def close(self) -> None:
        if self.fmu is not None:
            self.fmu.close()
            self.fmu = None

    @property
    def is_open(self) -> bool:
        return self.fmu is not None

    @property
    def time_s(self) -> float:
        """The plant's time (s)."""
        return self.fmu.time_s

    # ------------------------------------------------------------------ outputs
    def outputs(self) -> np.ndarray:
        """The last good step's outputs (:data:`OUTPUTS` order)."""
        if self._y is None:
            raise PlantStartError("plant: open() first")
        return self._y

    def power_on(self) -> tuple[list[AbsolutePosition], np.ndarray]:
        """The absolute encoder read (what RS232 delivers) and the counters latched with it."""
        y = self.outputs()
        absolute = [AbsolutePosition(*self.absolute_encoder.words(float(y[i]))) for i in range(N)]
        counts = np.zeros(N, dtype=np.int64)
        self.counts(counts)
        return absolute, counts

    def counts(self, out: np.ndarray) -> None:
        """The incremental encoder counters into ``out`` (six)."""
        count = self.incremental_encoder.count
        out[:] = [count(v) for v in self.outputs()[:N].tolist()]  # plain floats: cheaper than numpy scalars

    def read(self, sensors: Sensors) -> None:
        """Counters, drive statuses and the tool acceleration into ``sensors`` (not the link)."""
        y = self.outputs()
        self.counts(sensors.counts)
        sensors.status[:] = [round(v) for v in y[N:2 * N].tolist()]
        sensors.accel_mps2[:] = y[2 * N:2 * N + 3]

    def monitor(self, out: np.ndarray) -> None:
        """The :data:`MONITOR_SIGNALS` into ``out`` (link angles, tool, torque / torque limit)."""
        y = self.outputs()
        out[:_N_LINK_TOOL] = y[_LINK_TOOL]
        np.multiply(y[_TORQUE], self._per_limit, out=out[_N_LINK_TOOL:])

    def position_increments(self, counts: int) -> int:
        """A drive's 0x6064 (increments from motor angle 0, signed 32-bit) of a counter value."""
        return wrap32((counts - self.options.counter_offset) % self._counter_mod)

    # ------------------------------------------------------------------ inputs, steps, faults
    def apply(self, da_code: np.ndarray, enable: np.ndarray) -> None:
        """The DA codes (fractional codes allowed) and enables for the next steps."""
        np.multiply(da_code, self.volts_per_code, out=self._volts)  # = code_to_volts
        self._enables[:] = enable
        self.fmu.set_inputs(self.inputs)

    def step(self, n: int = 1) -> bool:
        """Advance ``n`` steps (none once failed); False when a step failed (:attr:`failure`)."""
        if self.failure is not None:
            return False
        try:
            for _ in range(n):
                self.fmu.step()
        except self._plant_error as exc:
            self.failure = f"plant FMU error at t = {self.fmu.time_s:.3f} s: {exc}"
            return False
        self._y = self.fmu.outputs()
        return True

    def fail_next_step(self) -> None:
        """Fault ``plant_error``: the next step is called at a communication point the FMU did
        not reach, which the plant FMU itself rejects (fmi2Error with its own log message)."""
        self.fmu._k += 7
