"""The robot file: kinematics, limits, drive train and dynamics of one robot, in SI units.

A robot file is TOML (see ``robots/er3a_c60.toml``, the default). Angles are written in degrees
in the file (``*_deg`` keys) and held in radians here. Every bad file raises
:class:`RobotFileError` naming the file and the key. Optional keys: ``joints.max_accel_deg_s2``
and ``joints.max_jerk_deg_s3`` (the joint planners' limits; absent: 10 rad/s², 200 rad/s³).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from controller.config_file import did_you_mean, read_toml
from controller.errors import UserError

N_JOINTS = 6


class RobotFileError(UserError):
    """A robot file (or dict) is malformed; the message names the file and the key."""


@dataclass(frozen=True, eq=False)
class Dynamics:
    """Rigid-body and drive-train dynamics used by the plant model (SI units).

    ``link_com_m`` and ``link_inertia_kgm2`` are in link frame i; inertia rows are
    ``(Ixx, Iyy, Izz, Ixy, Ixz, Iyz)`` about the centre of mass. ``payload_com_m`` is in the
    tool frame.
    """

    link_mass_kg: np.ndarray
    link_com_m: np.ndarray
    link_inertia_kgm2: np.ndarray
    payload_kg: float
    payload_com_m: np.ndarray
    motor_inertia_kgm2: np.ndarray
    joint_stiffness_Nm_rad: np.ndarray
    joint_damping_Nms_rad: np.ndarray
    motor_viscous_Nms_rad: np.ndarray
    motor_coulomb_Nm: np.ndarray
    motor_torque_limit_Nm: np.ndarray
    gravity_mps2: np.ndarray


# key -> expected shape ( () for a scalar )
_DYNAMICS_SHAPES: dict[str, tuple[int, ...]] = {
    "link_mass_kg": (6,),
    "link_com_m": (6, 3),
    "link_inertia_kgm2": (6, 6),
    "payload_kg": (),
    "payload_com_m": (3,),
    "motor_inertia_kgm2": (6,),
    "joint_stiffness_Nm_rad": (6,),
    "joint_damping_Nms_rad": (6,),
    "motor_viscous_Nms_rad": (6,),
    "motor_coulomb_Nm": (6,),
    "motor_torque_limit_Nm": (6,),
    "gravity_mps2": (3,),
}
_DYNAMICS_POSITIVE = {"link_mass_kg", "motor_inertia_kgm2", "joint_stiffness_Nm_rad",
                      "motor_torque_limit_Nm"}
_DYNAMICS_NONNEGATIVE = {"payload_kg", "joint_damping_Nms_rad", "motor_viscous_Nms_rad",
                         "motor_coulomb_Nm"}

_SCHEMA: dict[str, dict[str, tuple[int, ...]]] = {
    "kinematics": {"a_m": (6,), "alpha_deg": (6,), "d_m": (6,), "theta_offset_deg": (6,)},
    "base": {"translation_m": (3,), "rotation": (3, 3)},
    "tool": {"translation_m": (3,), "rotation": (3, 3)},
    "joints": {"lower_deg": (6,), "upper_deg": (6,), "max_speed_deg_s": (6,), "home_deg": (6,),
               "max_accel_deg_s2": (6,), "max_jerk_deg_s3": (6,)},
    "drives": {
        "reducer_ratio": (6,),
        "motor_max_speed_rpm": (6,),
        "abs_single_turn_bits": (),
        "abs_multi_turn_bits": (),
        "incremental_counts_per_rev": (),
        "incremental_counter_bits": (),
        "da_bits": (),
        "da_full_scale_V": (),
    },
}
#: optional keys and their value when absent, in the held unit (rad/s², rad/s³): the joint
#: planners' acceleration and jerk limits (``controller.motion``, ``controller.online``)
JOINT_ACCEL_DEFAULT_RAD_S2 = 10.0
JOINT_JERK_DEFAULT_RAD_S3 = 200.0
_OPTIONAL = {"joints.max_accel_deg_s2": JOINT_ACCEL_DEFAULT_RAD_S2, "joints.max_jerk_deg_s3": JOINT_JERK_DEFAULT_RAD_S3}
#: the integer drive-train keys and what they may be: counters and converters that exist in hardware
_INTEGER_RANGES = {"abs_single_turn_bits": (1, 32), "abs_multi_turn_bits": (1, 32),
                   "incremental_counts_per_rev": (4, 2**31), "incremental_counter_bits": (16, 64), "da_bits": (8, 24)}
_INTEGER_KEYS = set(_INTEGER_RANGES)
#: the largest magnitude each real-valued key may have (unit in the key's name): beyond it the
#: number describes no industrial robot (and would overflow the FMU's integration or the plans)
MAGNITUDE_MAX: dict[str, float] = {
    "kinematics.a_m": 20.0, "kinematics.d_m": 20.0, "kinematics.alpha_deg": 360.0,
    "kinematics.theta_offset_deg": 360.0, "base.translation_m": 100.0, "tool.translation_m": 10.0,
    "base.rotation": 1.0, "tool.rotation": 1.0,
    "joints.lower_deg": 720.0, "joints.upper_deg": 720.0, "joints.home_deg": 720.0,
    "joints.max_speed_deg_s": 3600.0, "joints.max_accel_deg_s2": 1e6, "joints.max_jerk_deg_s3": 1e8, "drives.reducer_ratio": 10_000.0, "drives.motor_max_speed_rpm": 100_000.0,
    "drives.da_full_scale_V": 100.0,
    "dynamics.link_mass_kg": 10_000.0, "dynamics.link_com_m": 20.0, "dynamics.link_inertia_kgm2": 10_000.0,
    "dynamics.payload_kg": 10_000.0, "dynamics.payload_com_m": 20.0, "dynamics.motor_inertia_kgm2": 10.0,
    "dynamics.joint_stiffness_Nm_rad": 1e9, "dynamics.joint_damping_Nms_rad": 1e7,
    "dynamics.motor_viscous_Nms_rad": 1e4, "dynamics.motor_coulomb_Nm": 1e4, "dynamics.motor_torque_limit_Nm": 1e5,
    "dynamics.gravity_mps2": 100.0,
}


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Robot:
    """One robot: MDH kinematics (m, rad), limits, drive train and (optional) dynamics.

    ``mdh`` rows are ``(a[i-1], alpha[i-1], d[i], theta_offset[i])``; joint angle
    ``theta[i] = q[i] + theta_offset[i]``. ``base`` is world→frame 0, ``tool`` flange→tool.
    """

    name: str
    mdh: np.ndarray
    base: np.ndarray
    tool: np.ndarray
    joint_limits: np.ndarray
    max_joint_speed: np.ndarray
    home: np.ndarray
    reducer_ratio: np.ndarray
    motor_max_speed_rad_s: np.ndarray
    abs_single_turn_bits: int
    abs_multi_turn_bits: int
    incremental_counts_per_rev: int
    incremental_counter_bits: int
    da_bits: int
    da_full_scale_V: float
    dynamics: Dynamics | None = None
    source: str = "<dict>"
    #: per-joint acceleration (rad/s²) and jerk (rad/s³) limits of the joint planners
    #: (``joints.max_accel_deg_s2`` / ``max_jerk_deg_s3``; absent: 10 rad/s², 200 rad/s³)
    max_joint_accel: np.ndarray = field(default_factory=lambda: _frozen(np.full(N_JOINTS, JOINT_ACCEL_DEFAULT_RAD_S2)))
    max_joint_jerk: np.ndarray = field(default_factory=lambda: _frozen(np.full(N_JOINTS, JOINT_JERK_DEFAULT_RAD_S3)))

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, path: str | Path) -> "Robot":
        """Load a robot TOML file; raises :class:`RobotFileError` naming file and key."""
        return cls.from_dict(read_toml(path, RobotFileError, "robot file"), source=str(path))

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "<dict>") -> "Robot":
        """Build a robot from the parsed TOML structure (same checks as :meth:`load`)."""
        p = _Parser(source)
        known = set(_SCHEMA) | {"name", "dynamics"}
        p.no_unknown(data, known, "")
        name = data.get("name", "robot")
        if not isinstance(name, str):
            p.fail("name", "must be a string")
        sec = {s: p.section(data, s, keys) for s, keys in _SCHEMA.items()}

        k = sec["kinematics"]
        mdh = np.column_stack([k["a_m"], np.radians(k["alpha_deg"]), k["d_m"],
                               np.radians(k["theta_offset_deg"])])
        base = p.transform(sec["base"], "base")
        tool = p.transform(sec["tool"], "tool")

        j = sec["joints"]
        lower, upper = np.radians(j["lower_deg"]), np.radians(j["upper_deg"])
        for i in range(N_JOINTS):
            if not lower[i] < upper[i]:
                p.fail("joints.lower_deg", f"joint {i + 1}: lower limit {j['lower_deg'][i]} must be "
                       f"below upper limit {j['upper_deg'][i]}")
        speed = np.radians(j["max_speed_deg_s"])
        if np.any(speed <= 0):
            p.fail("joints.max_speed_deg_s", "every joint speed limit must be > 0")
        home = np.radians(j["home_deg"])
        accel, jerk = (np.full(N_JOINTS, j[key]) if np.isscalar(j[key]) else np.radians(j[key])
                       for key in ("max_accel_deg_s2", "max_jerk_deg_s3"))
        for key in ("max_accel_deg_s2", "max_jerk_deg_s3"):
            if np.any(j[key] <= 0):
                p.fail(f"joints.{key}", "every value must be > 0")
        for i in range(N_JOINTS):
            if not lower[i] <= home[i] <= upper[i]:
                p.fail("joints.home_deg", f"joint {i + 1}: home {j['home_deg'][i]} deg is outside "
                       f"its limits [{j['lower_deg'][i]}, {j['upper_deg'][i]}] deg")

        d = sec["drives"]
        for key in ("reducer_ratio", "motor_max_speed_rpm"):
            if np.any(d[key] <= 0):
                p.fail(f"drives.{key}", "every value must be > 0")
        for key, (lo, hi) in _INTEGER_RANGES.items():
            if not lo <= d[key] <= hi:
                p.fail(f"drives.{key}", f"must be an integer in [{lo}, {hi}], got {d[key]:g}")
        if not d["da_full_scale_V"] > 0:
            p.fail("drives.da_full_scale_V", "must be > 0")
        # the signed multi-turn counter must tell every joint position apart on the motor side
        turns = np.maximum(np.abs(lower), np.abs(upper)) * d["reducer_ratio"] / (2.0 * math.pi)
        half = 2.0 ** (int(d["abs_multi_turn_bits"]) - 1)
        if np.any(turns >= half):
            i = int(np.argmax(turns / half))
            p.fail("drives.abs_multi_turn_bits", f"{int(d['abs_multi_turn_bits'])} bits count ±{half:g} motor "
                   f"turns, but joint {i + 1} needs ±{turns[i]:.1f} (limit × reducer ratio): the absolute "
                   "reading would alias")

        dynamics = p.dynamics(data["dynamics"]) if data.get("dynamics") else None

        return cls(
            name=name,
            mdh=_frozen(mdh),
            base=_frozen(base),
            tool=_frozen(tool),
            joint_limits=_frozen(np.column_stack([lower, upper])),
            max_joint_speed=_frozen(speed),
            home=_frozen(home),
            reducer_ratio=_frozen(d["reducer_ratio"].copy()),
            motor_max_speed_rad_s=_frozen(d["motor_max_speed_rpm"] * (2.0 * math.pi / 60.0)),
            abs_single_turn_bits=int(d["abs_single_turn_bits"]),
            abs_multi_turn_bits=int(d["abs_multi_turn_bits"]),
            incremental_counts_per_rev=int(d["incremental_counts_per_rev"]),
            incremental_counter_bits=int(d["incremental_counter_bits"]),
            da_bits=int(d["da_bits"]),
            da_full_scale_V=float(d["da_full_scale_V"]),
            dynamics=dynamics,
            source=source,
            max_joint_accel=_frozen(accel),
            max_joint_jerk=_frozen(jerk),
        )

    # ------------------------------------------------------------------ helpers
    def within_limits(self, q: np.ndarray, tol: float = 0.0) -> bool:
        """True when every joint angle (rad) lies within its limits widened by ``tol`` (rad)."""
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.joint_limits[:, 0] - tol) and
                    np.all(q <= self.joint_limits[:, 1] + tol))

    def replace_dynamics(self, **changes: Any) -> "Robot":
        """A copy with some :class:`Dynamics` fields changed (e.g. ``payload_kg=1.0``)."""
        if self.dynamics is None:
            raise RobotFileError(f"{self.source}: robot has no [dynamics] table")
        values = {f.name: getattr(self.dynamics, f.name) for f in fields(Dynamics)}
        unknown = set(changes) - set(values)
        if unknown:
            raise RobotFileError(f"{self.source}: unknown dynamics key(s): {sorted(unknown)}")
        values.update(changes)
        data = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in values.items()}
        dyn = _Parser(self.source).dynamics(data)
        kwargs = {f.name: getattr(self, f.name) for f in fields(self)}
        kwargs["dynamics"] = dyn
        return Robot(**kwargs)


class _Parser:
    """Validation helpers that name the file and the dotted key in every error."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, why: str) -> None:
        raise RobotFileError(f"{self.source}: key '{key}': {why}")

    def no_unknown(self, table: dict[str, Any], known: set[str], prefix: str) -> None:
        for key in table:
            if key not in known:
                self.fail(f"{prefix}{key}", "unknown key" + did_you_mean(key, known).replace("'", f"'{prefix}", 1))

    def section(self, data: dict[str, Any], name: str,
                keys: dict[str, tuple[int, ...]]) -> dict[str, Any]:
        table = data.get(name)
        if table is None:
            self.fail(name, "missing table")
        if not isinstance(table, dict):
            self.fail(name, "must be a table")
        self.no_unknown(table, set(keys), f"{name}.")
        out: dict[str, Any] = {}
        for key, shape in keys.items():
            dotted = f"{name}.{key}"
            if key not in table and dotted in _OPTIONAL:
                out[key] = _OPTIONAL[dotted]  # absent: the default, already in the held unit
                continue
            if key not in table:
                self.fail(dotted, "missing key")
            value = self.array(table[key], shape, dotted)
            self.magnitude(value, dotted)
            if key in _INTEGER_KEYS and float(value) != int(value):
                self.fail(dotted, "must be an integer")
            out[key] = float(value) if shape == () else value
        return out

    def array(self, value: Any, shape: tuple[int, ...], key: str) -> np.ndarray:
        def walk(v: Any, depth: int) -> None:
            if depth == len(shape):
                if isinstance(v, bool) or not isinstance(v, (int, float)):
                    self.fail(key, f"not a number: {v!r}")
                if not math.isfinite(v):
                    self.fail(key, f"not a finite number: {v!r}")
                return
            if not isinstance(v, list):
                what = "a number" if depth == 0 and not shape else f"a list of {shape[depth]}"
                self.fail(key, f"expected {what}, got {v!r}")
            if len(v) != shape[depth]:
                self.fail(key, f"wrong length: expected {shape[depth]} entries, got {len(v)}")
            for item in v:
                walk(item, depth + 1)

        walk(value, 0)
        return np.array(value, dtype=float)

    def magnitude(self, value: np.ndarray, key: str) -> None:
        """Every entry of ``value`` within ±:data:`MAGNITUDE_MAX` of ``key`` (if it has one)."""
        top = MAGNITUDE_MAX.get(key)
        if top is not None and value.size and float(np.abs(value).max()) > top:
            self.fail(key, f"|value| must be at most {top:g} (the unit in the key's name), "
                      f"got {float(value.flat[int(np.argmax(np.abs(value)))]):g}")

    def transform(self, table: dict[str, Any], name: str) -> np.ndarray:
        rot = table["rotation"]
        err = np.abs(rot @ rot.T - np.eye(3)).max()
        if err > 1e-9 or np.linalg.det(rot) < 0:
            self.fail(f"{name}.rotation", f"not a proper orthonormal rotation (|R·Rᵀ − I| = {err:.2e}, "
                      f"det = {np.linalg.det(rot):.6f})")
        t = np.eye(4)
        t[:3, :3] = rot
        t[:3, 3] = table["translation_m"]
        return t

    def dynamics(self, table: Any) -> Dynamics:
        if not isinstance(table, dict):
            self.fail("dynamics", "must be a table")
        self.no_unknown(table, set(_DYNAMICS_SHAPES), "dynamics.")
        values: dict[str, Any] = {}
        for key, shape in _DYNAMICS_SHAPES.items():
            dotted = f"dynamics.{key}"
            if key not in table:
                self.fail(dotted, "missing key")
            arr = self.array(table[key], shape, dotted)
            self.magnitude(arr, dotted)
            if key in _DYNAMICS_POSITIVE and np.any(arr <= 0):
                self.fail(dotted, "every value must be > 0")
            if key in _DYNAMICS_NONNEGATIVE and np.any(arr < 0):
                self.fail(dotted, "every value must be >= 0")
            values[key] = float(arr) if shape == () else _frozen(arr)
        return Dynamics(**values)


def default_robot_path() -> Path:
    """Path of the shipped ER3A-C60 robot file."""
    return Path(str(resources.files("controller.robots") / "er3a_c60.toml"))


def default_robot() -> Robot:
    """The default robot: the Efort ER3A-C60 of docs/ROBOT.md."""
    return Robot.load(default_robot_path())
