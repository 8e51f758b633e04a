"""Robot file -> start values of the robot plant FMU's parameters.

``fmu_start_values(robot)`` maps a :class:`controller.robot.Robot` (MDH table, base/tool,
reducer ratios, motor speeds, home pose, DA full scale and the ``[dynamics]`` table) onto the FMU
parameter names declared in ``plant_fmu/src/model_vars.h``; the result goes straight into
``FmuPlant(..., start_values=...)``.

Derived defaults (documented here because they are not in the robot file):

* drive PI gains from the motor inertia and a speed-loop bandwidth ``f_bw`` (default 200 Hz):
  ``Kp = 2 pi f_bw Jm`` [N.m.s/rad], ``Ki = Kp * 2 pi f_bw / 4`` [N.m/rad] (PI zero at f_bw/4).
  Above the first antiresonance (< 40 Hz here) the motor sees only its own inertia, so the loop
  crosses over at ~f_bw; the link inertia is deliberately *not* added (it is decoupled by the
  joint spring at those frequencies).
* payload inertia (not in the robot file): a solid cylinder of radius 40 mm and length 100 mm
  along tool z, scaled with the payload mass: ``(1.23e-3, 1.23e-3, 0.8e-3) kg.m2 per kg``.
* initial joint angles: the robot's home pose.
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

import numpy as np

from controller.config_file import did_you_mean

__all__ = ["fmu_start_values", "drive_gains", "PAYLOAD_INERTIA_PER_KG", "SHORT_OVERRIDES"]

#: Payload inertia per kg about its COM (tool axes): cylinder r = 40 mm, length 100 mm along z.
PAYLOAD_INERTIA_PER_KG = (0.0148 / 12.0, 0.0148 / 12.0, 0.0008)

#: Short override names (besides any ``Dynamics`` field name and any raw FMU variable name).
SHORT_OVERRIDES = {
    "q0": "initial joint angles (6,), rad (default: robot.home)",
    "noise_std_mps2": "accelerometer noise standard deviation, m/s2",
    "noise_seed": "accelerometer noise seed (int)",
    "accel_resolution_mps2": "accelerometer quantisation step, m/s2 (0 = none)",
    "substep_s": "internal fixed step, s",
    "brake_enabled": "holding brakes present (bool)",
    "rigid": "rigid joints (6,) bool",
    "speed_loop_bandwidth_hz": "drive speed-loop bandwidth used for the default gains, Hz",
    "kp_Nms_rad": "drive proportional gains (6,), N.m.s/rad",
    "ki_Nm_rad": "drive integral gains (6,), N.m/rad",
    "payload_inertia_kgm2": "payload inertia about its COM, tool axes: (3,) diagonal or (6,) xx yy zz xy xz yz",
    "coulomb_speed_rad_s": "Coulomb smoothing speed (6,) or scalar, rad/s",
}


def drive_gains(motor_inertia_kgm2: np.ndarray, bandwidth_hz: float = 200.0) -> tuple[np.ndarray, np.ndarray]:
    """Default PI speed-loop gains ``(Kp [N.m.s/rad], Ki [N.m/rad])`` for a bandwidth in Hz."""
    jm = np.asarray(motor_inertia_kgm2, dtype=float)
    w = 2.0 * math.pi * float(bandwidth_hz)
    kp = w * jm
    return kp, kp * w / 4.0


def _vec(value: Any, n: int, name: str) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise ValueError(f"override {name}: expected {n} values, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"override {name}: values must be finite")
    return a


def _fmu_variables() -> dict[str, Any]:
    from plant_fmu.build import parse_variables

    return {v.name: v for v in parse_variables()}


def fmu_start_values(robot: Any, **overrides: Any) -> dict[str, float | bool | int]:
    """FMU parameter start values for ``robot`` (a ``controller.robot.Robot``).

    Overrides (keyword arguments): any ``controller.robot.Dynamics`` field name (e.g.
    ``payload_kg=1.0``, ``joint_damping_Nms_rad=np.zeros(6)``), the short names in
    :data:`SHORT_OVERRIDES` (``q0``, ``noise_std_mps2``, ``noise_seed``, ``brake_enabled``,
    ``rigid``, ``kp_Nms_rad``, ...), or raw FMU variable names via ``**{"joint1.rigid": True}``.

    Returns:
        FMU variable name -> value (float for Real, bool for Boolean, int for Integer).

    Raises:
        ValueError: an unknown override (with the closest names) or a badly shaped value.
    """
    fmu_vars = _fmu_variables()
    dyn = getattr(robot, "dynamics", None)
    dyn_fields = [f.name for f in fields(dyn)] if dyn is not None else []
    dyn_values: dict[str, Any] = {k: getattr(dyn, k) for k in dyn_fields}

    raw: dict[str, Any] = {}
    short: dict[str, Any] = {}
    for key, value in overrides.items():
        number = isinstance(value, (int, float, bool, np.ndarray))
        numbers = isinstance(value, (list, tuple)) and all(isinstance(v, (int, float, bool)) for v in value)
        if not (number or numbers):
            raise ValueError(f"override '{key}' must be a number or boolean (or a list of them), got {value!r}")
        if not np.isfinite(np.asarray(value, dtype=float)).all():
            raise ValueError(f"override '{key}' must be finite, got {value!r}")
        if key in fmu_vars:
            raw[key] = value
        elif key in SHORT_OVERRIDES:
            short[key] = value
        elif key in dyn_values:
            dyn_values[key] = value
        else:
            known = sorted(set(fmu_vars) | set(SHORT_OVERRIDES) | set(dyn_fields))
            raise ValueError(f"unknown override '{key}'{did_you_mean(key, known, n=5)}")

    changed = {k: v for k, v in overrides.items() if k in dyn_fields}
    if changed and hasattr(robot, "replace_dynamics"):  # the robot file's own checks (sign, magnitude)
        dyn = robot.replace_dynamics(**{k: (v.tolist() if isinstance(v, np.ndarray) else v)
                                        for k, v in changed.items()}).dynamics
        dyn_values.update({k: getattr(dyn, k) for k in changed})

    out: dict[str, float | bool | int] = {}

    mdh = np.asarray(robot.mdh, dtype=float)
    if mdh.shape != (6, 4):
        raise ValueError(f"robot.mdh must have shape (6, 4), got {mdh.shape}")
    for i in range(6):
        out[f"mdh{i + 1}.a_m"] = float(mdh[i, 0])
        out[f"mdh{i + 1}.alpha_rad"] = float(mdh[i, 1])
        out[f"mdh{i + 1}.d_m"] = float(mdh[i, 2])
        out[f"mdh{i + 1}.theta_offset_rad"] = float(mdh[i, 3])
    for which in ("base", "tool"):
        t = np.asarray(getattr(robot, which), dtype=float)
        if t.shape != (4, 4):
            raise ValueError(f"robot.{which} must be a 4x4 transform, got {t.shape}")
        for r in range(3):
            for c in range(4):
                out[f"{which}.T{r + 1}{c + 1}"] = float(t[r, c])

    ratio = _vec(robot.reducer_ratio, 6, "reducer_ratio")
    wmax = _vec(robot.motor_max_speed_rad_s, 6, "motor_max_speed_rad_s")
    for i in range(6):
        out[f"motor{i + 1}.ratio"] = float(ratio[i])
        out[f"motor{i + 1}.max_speed_rad_s"] = float(wmax[i])
    if getattr(robot, "da_full_scale_V", None) is not None:
        out["drive.full_scale_V"] = float(robot.da_full_scale_V)

    q0 = _vec(short.get("q0", robot.home), 6, "q0")
    for i in range(6):
        out[f"joint{i + 1}.q0_rad"] = float(q0[i])

    jm = None
    if dyn is not None:
        d = dyn_values
        m = _vec(d["link_mass_kg"], 6, "link_mass_kg")
        com = np.asarray(d["link_com_m"], dtype=float).reshape(6, 3)
        inertia = np.asarray(d["link_inertia_kgm2"], dtype=float).reshape(6, 6)
        for i in range(6):
            k = i + 1
            out[f"link{k}.mass_kg"] = float(m[i])
            for a, axis in enumerate("xyz"):
                out[f"link{k}.com_{axis}_m"] = float(com[i, a])
            for a, comp in enumerate(("Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz")):
                out[f"link{k}.{comp}_kgm2"] = float(inertia[i, a])
        mp = float(d["payload_kg"])
        out["payload.mass_kg"] = mp
        cp = _vec(d["payload_com_m"], 3, "payload_com_m")
        for a, axis in enumerate("xyz"):
            out[f"payload.com_{axis}_m"] = float(cp[a])
        jm = _vec(d["motor_inertia_kgm2"], 6, "motor_inertia_kgm2")
        per_axis = {
            "motor{}.inertia_kgm2": jm,
            "joint{}.stiffness_Nm_rad": _vec(d["joint_stiffness_Nm_rad"], 6, "joint_stiffness_Nm_rad"),
            "joint{}.damping_Nms_rad": _vec(d["joint_damping_Nms_rad"], 6, "joint_damping_Nms_rad"),
            "motor{}.viscous_Nms_rad": _vec(d["motor_viscous_Nms_rad"], 6, "motor_viscous_Nms_rad"),
            "motor{}.coulomb_Nm": _vec(d["motor_coulomb_Nm"], 6, "motor_coulomb_Nm"),
            "motor{}.torque_limit_Nm": _vec(d["motor_torque_limit_Nm"], 6, "motor_torque_limit_Nm"),
        }
        for pattern, values in per_axis.items():
            for i in range(6):
                out[pattern.format(i + 1)] = float(values[i])
        g = _vec(d["gravity_mps2"], 3, "gravity_mps2")
        for a, axis in enumerate("xyz"):
            out[f"gravity.{axis}_mps2"] = float(g[a])
    else:
        mp = float(fmu_vars["payload.mass_kg"].start)

    # payload inertia (see the module docstring)
    if "payload_inertia_kgm2" in short:
        pi_ = np.asarray(short["payload_inertia_kgm2"], dtype=float).ravel()
        if pi_.shape == (3,):
            pi_ = np.concatenate([pi_, np.zeros(3)])
        if pi_.shape != (6,):
            raise ValueError("override payload_inertia_kgm2: expected 3 (diagonal) or 6 values")
    else:
        pi_ = np.array([*(mp * np.array(PAYLOAD_INERTIA_PER_KG)), 0.0, 0.0, 0.0])
    for a, comp in enumerate(("Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz")):
        out[f"payload.{comp}_kgm2"] = float(pi_[a])

    # drive gains
    if jm is None:
        jm = np.array([float(fmu_vars[f"motor{i + 1}.inertia_kgm2"].start) for i in range(6)])
    kp, ki = drive_gains(jm, float(short.get("speed_loop_bandwidth_hz", 200.0)))
    if "kp_Nms_rad" in short:
        kp = _vec(short["kp_Nms_rad"], 6, "kp_Nms_rad")
    if "ki_Nm_rad" in short:
        ki = _vec(short["ki_Nm_rad"], 6, "ki_Nm_rad")
    for i in range(6):
        out[f"drive{i + 1}.kp_Nms_rad"] = float(kp[i])
        out[f"drive{i + 1}.ki_Nm_rad"] = float(ki[i])

    if "coulomb_speed_rad_s" in short:
        ws = _vec(short["coulomb_speed_rad_s"], 6, "coulomb_speed_rad_s")
        for i in range(6):
            out[f"motor{i + 1}.coulomb_speed_rad_s"] = float(ws[i])
    if "rigid" in short:
        rigid = np.asarray(short["rigid"], dtype=bool).reshape(-1)
        if rigid.size == 1:
            rigid = np.repeat(rigid, 6)
        if rigid.shape != (6,):
            raise ValueError("override rigid: expected 6 booleans")
        for i in range(6):
            out[f"joint{i + 1}.rigid"] = bool(rigid[i])
    simple = {"noise_std_mps2": "accel.noise_std_mps2", "noise_seed": "accel.noise_seed",
              "accel_resolution_mps2": "accel.resolution_mps2", "substep_s": "solver.substep_s",
              "brake_enabled": "brake.enabled"}
    for key, name in simple.items():
        if key in short:
            out[name] = short[key]

    out.update(raw)
    # coerce to the FMU variable types
    for name, value in list(out.items()):
        v = fmu_vars.get(name)
        if v is None:  # pragma: no cover - names above are all in the table
            raise ValueError(f"internal: {name} is not an FMU variable")
        if v.causality != "parameter":
            raise ValueError(f"'{name}' is an FMU {v.causality}, not a parameter")
        if v.type == "Boolean":
            out[name] = bool(value)
        elif v.type == "Integer":
            if float(value) != int(value):
                raise ValueError(f"'{name}' must be an integer, got {value!r}")
            out[name] = int(value)
        else:
            x = float(value)
            if not math.isfinite(x):
                raise ValueError(f"'{name}' must be finite, got {value!r}")
            out[name] = x
    return out

