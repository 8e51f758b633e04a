"""Tests of the plant FMU (physics against independent numpy truth), its build and FmuPlant.

Every physics test runs the real FMU built by ``plant_fmu.build`` through ``FmuPlant``, with the
parameters of ``controller.robot.default_robot()`` mapped by ``plant_fmu.parameters``.  The
reference values come from an independent numpy model written here (MDH forward kinematics,
mass matrix from link Jacobians, potential energy from the centres of mass), not from the C code.
"""

from __future__ import annotations

import math
import os
import zipfile
from pathlib import Path

import numpy as np
import pytest

from plant_fmu.build import BuildError, build_fmu, parse_variables
from plant_fmu.parameters import drive_gains, fmu_start_values
from plant_fmu.plant import FmuPlant, PlantError, load_port_map

DATA = Path(__file__).resolve().parent / "data"
PORTS = load_port_map()
INPUTS = PORTS.input_ports
OUTPUTS = PORTS.output_ports
N_AX = 6


# ------------------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fmu")


@pytest.fixture(scope="module")
def robot_fmu(fmu_dir: Path) -> Path:
    return build_fmu(fmu_dir)


def make_plant(fmu: Path, robot, step_s: float = 1e-3, **overrides) -> FmuPlant:
    sv = fmu_start_values(robot, **overrides)
    return FmuPlant(fmu, inputs=INPUTS, outputs=OUTPUTS, step_s=step_s, start_values=sv)


def col(name: str) -> int:
    return OUTPUTS.index(name)


def cols(pattern: str) -> list[int]:
    return [OUTPUTS.index(pattern.format(i + 1)) for i in range(N_AX)]


def run(plant: FmuPlant, n: int, u: np.ndarray | None = None, inputs=None) -> np.ndarray:
    """Step n times with constant inputs u (or inputs(k) -> array); return outputs (n, m)."""
    out = np.empty((n, len(OUTPUTS)))
    for k in range(n):
        plant.set_inputs(inputs(k) if inputs is not None else u)
        plant.step()
        out[k] = plant.outputs()
    return out


def enable_all(cmd_V: np.ndarray | None = None) -> np.ndarray:
    u = np.zeros(2 * N_AX)
    u[N_AX:] = 1.0
    if cmd_V is not None:
        u[:N_AX] = cmd_V
    return u


# ------------------------------------------------------------------------------ numpy reference model


def mdh_T(a: float, alpha: float, d: float, theta: float) -> np.ndarray:
    ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
    rx = np.array([[1, 0, 0, 0], [0, ca, -sa, 0], [0, sa, ca, 0], [0, 0, 0, 1.0]])
    tx = np.eye(4)
    tx[0, 3] = a
    rz = np.array([[ct, -st, 0, 0], [st, ct, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    tz = np.eye(4)
    tz[2, 3] = d
    return rx @ tx @ rz @ tz


def link_frames(robot, q: np.ndarray) -> list[np.ndarray]:
    """World poses of frames 1..6 (base included)."""
    T = robot.base.copy()
    out = []
    for i in range(N_AX):
        a, alpha, d, off = robot.mdh[i]
        T = T @ mdh_T(a, alpha, d, q[i] + off)
        out.append(T)
    return out


def inertia(row) -> np.ndarray:
    xx, yy, zz, xy, xz, yz = row
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


def bodies(robot, sv: dict) -> list[tuple[int, float, np.ndarray, np.ndarray]]:
    """(link index, mass, COM in link frame, inertia about COM in link frame); payload on link 6."""
    dyn = robot.dynamics
    out = [(i, dyn.link_mass_kg[i], dyn.link_com_m[i], inertia(dyn.link_inertia_kgm2[i])) for i in range(N_AX)]
    tool = robot.tool
    pc = tool[:3, :3] @ dyn.payload_com_m + tool[:3, 3]
    pI = inertia([sv[f"payload.{c}_kgm2"] for c in ("Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz")])
    out.append((5, dyn.payload_kg, pc, tool[:3, :3] @ pI @ tool[:3, :3].T))
    return out


def mass_matrix(robot, sv: dict, q: np.ndarray) -> np.ndarray:
    """M(q) = sum m Jv^T Jv + Jw^T I Jw (geometric Jacobians of each body's COM)."""
    Ts = link_frames(robot, q)
    M = np.zeros((N_AX, N_AX))
    for i, m, c, Ic in bodies(robot, sv):
        R, o = Ts[i][:3, :3], Ts[i][:3, 3]
        p = R @ c + o
        Jv = np.zeros((3, N_AX))
        Jw = np.zeros((3, N_AX))
        for j in range(i + 1):
            z, oj = Ts[j][:3, 2], Ts[j][:3, 3]
            Jv[:, j] = np.cross(z, p - oj)
            Jw[:, j] = z
        M += m * Jv.T @ Jv + Jw.T @ (R @ Ic @ R.T) @ Jw
    return M


def potential(robot, sv: dict, q: np.ndarray) -> float:
    g = robot.dynamics.gravity_mps2
    Ts = link_frames(robot, q)
    return float(sum(-m * g @ (Ts[i][:3, :3] @ c + Ts[i][:3, 3]) for i, m, c, _ in bodies(robot, sv)))


def gravity_stiffness(robot, sv: dict, q: np.ndarray, h: float = 1e-4) -> np.ndarray:
    """Hessian of the potential energy (central second differences)."""
    H = np.zeros((N_AX, N_AX))
    E = np.eye(N_AX) * h
    for a in range(N_AX):
        for b in range(N_AX):
            H[a, b] = (potential(robot, sv, q + E[a] + E[b]) - potential(robot, sv, q + E[a] - E[b])
                       - potential(robot, sv, q - E[a] + E[b]) + potential(robot, sv, q - E[a] - E[b])) / (4 * h * h)
    return H


def energy_from_outputs(robot, sv: dict, y: np.ndarray) -> float:
    q = y[cols("joint{}.angle_rad")]
    qd = y[cols("joint{}.speed_rad_s")]
    N = robot.reducer_ratio
    s = y[cols("motor{}.angle_rad")] / N
    sd = y[cols("motor{}.speed_rad_s")] / N
    dyn = robot.dynamics
    T = 0.5 * qd @ mass_matrix(robot, sv, q) @ qd + 0.5 * np.sum(dyn.motor_inertia_kgm2 * N ** 2 * sd ** 2)
    return T + potential(robot, sv, q) + 0.5 * np.sum(dyn.joint_stiffness_Nm_rad * (s - q) ** 2)


def peak_frequency(x: np.ndarray, dt: float, fmin: float = 2.0) -> float:
    """Dominant frequency (Hz) of x: Hann window, 16x zero padding, parabolic interpolation."""
    x = (x - x.mean()) * np.hanning(len(x))
    n = 16 * len(x)
    spec = np.abs(np.fft.rfft(x, n))
    f = np.fft.rfftfreq(n, dt)
    spec[f < fmin] = 0.0
    k = int(np.argmax(spec))
    a, b, c = np.log(spec[k - 1: k + 2])
    return float(f[k] + 0.5 * (a - c) / (a - 2 * b + c) * (f[1] - f[0]))


# ------------------------------------------------------------------------------ build


def test_build_cache_and_validation(robot_fmu: Path, fmu_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import fmpy
    from fmpy.validation import validate_fmu

    import plant_fmu.build as build

    def no_compile(*a, **k):  # the cache must answer: nothing is compiled a second time
        raise AssertionError("build_fmu compiled although a cached FMU with the same hash exists")

    mtime = robot_fmu.stat().st_mtime_ns
    monkeypatch.setattr(build.subprocess, "run", no_compile)
    again = build_fmu(fmu_dir)
    assert again == robot_fmu and robot_fmu.suffix == ".fmu"
    assert robot_fmu.stat().st_mtime_ns == mtime
    monkeypatch.undo()
    assert validate_fmu(str(robot_fmu)) == []
    res = fmpy.simulate_fmu(str(robot_fmu), stop_time=0.02, output=["joint2.torque_Nm", "accel.z_mps2"])
    assert len(res) > 10 and np.all(np.isfinite(res["joint2.torque_Nm"]))


def test_build_without_compiler_is_clear(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PATH", str(tmp_path))
    monkeypatch.delenv("CC", raising=False)
    with pytest.raises(BuildError, match="no C compiler found"):
        build_fmu(tmp_path / "out", force=True)


def test_cli_main_prints_path(robot_fmu: Path, fmu_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from plant_fmu.build import main

    assert main(["--out", str(fmu_dir)]) == 0
    assert capsys.readouterr().out.strip() == str(robot_fmu)
    assert main(["build", "--out", str(fmu_dir)]) == 0          # as 'robot-hil plant build' passes it
    assert capsys.readouterr().out.strip() == str(robot_fmu)
    assert main(["bild"]) == 2


# ------------------------------------------------------------------------------ physics


def test_parameters_from_robot_file(robot) -> None:
    sv = fmu_start_values(robot)
    names = {v.name: v for v in parse_variables()}
    assert set(sv) <= set(names)
    assert sv["mdh4.d_m"] == pytest.approx(0.299) and sv["mdh2.theta_offset_rad"] == pytest.approx(math.pi / 2)
    assert sv["joint5.q0_rad"] == pytest.approx(robot.home[4])
    assert sv["motor2.ratio"] == 101.0 and sv["joint2.stiffness_Nm_rad"] == robot.dynamics.joint_stiffness_Nm_rad[1]
    kp, ki = drive_gains(robot.dynamics.motor_inertia_kgm2)
    assert sv["drive1.kp_Nms_rad"] == pytest.approx(kp[0]) and sv["drive6.ki_Nm_rad"] == pytest.approx(ki[5])
    # the robot file's values are the FMU defaults
    for name, value in sv.items():
        assert float(value) == pytest.approx(float(names[name].start), rel=1e-9, abs=1e-12), name
    assert fmu_start_values(robot, payload_kg=1.0)["payload.mass_kg"] == 1.0
    with pytest.raises(ValueError, match="payload_kg"):
        fmu_start_values(robot, payload_kgg=1.0)


def test_rest_holds_and_accelerometer_reads_gravity(robot_fmu: Path, robot) -> None:
    with make_plant(robot_fmu, robot, noise_std_mps2=0.0, accel_resolution_mps2=0.0) as p:
        y0 = p.outputs().copy()
        assert np.all(y0[cols("drive{}.status")] == 0)          # not ready right after init
        y1 = run(p, 1, np.zeros(2 * N_AX))
        assert np.all(y1[0, cols("drive{}.status")] == 1)        # ready (disabled) at 1 ms
        y = run(p, 1000, enable_all())
    status = y[:, cols("drive{}.status")]
    assert np.all(status == 2)
    q = y[:, cols("joint{}.angle_rad")]
    assert np.max(np.abs(q - robot.home)) < 1e-5                  # holds: no drift over 1 s
    assert np.max(np.abs(y[:, cols("motor{}.speed_rad_s")])) < 1e-3
    T = link_frames(robot, q[-1])[-1] @ robot.tool
    expect = 9.81 * T[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    acc = y[-1, [col("accel.x_mps2"), col("accel.y_mps2"), col("accel.z_mps2")]]
    assert np.linalg.norm(acc) == pytest.approx(9.81, abs=1e-6)
    np.testing.assert_allclose(acc, expect, atol=1e-6)
    np.testing.assert_allclose(y[-1, [col("tcp.x_m"), col("tcp.y_m"), col("tcp.z_m")]], T[:3, 3], atol=1e-9)
    # gravity torques carried by the springs = numpy gradient of the potential energy
    sv = fmu_start_values(robot)
    grad = [(potential(robot, sv, robot.home + h) - potential(robot, sv, robot.home - h)) / 2e-6
            for h in np.eye(N_AX) * 1e-6]
    np.testing.assert_allclose(y[-1, cols("joint{}.torque_Nm")], grad, atol=1e-5)


def test_accelerometer_noise_and_resolution(robot_fmu: Path, robot) -> None:
    with make_plant(robot_fmu, robot, noise_std_mps2=0.01, accel_resolution_mps2=0.001, noise_seed=7) as p:
        y = run(p, 2000, np.zeros(2 * N_AX))
    acc = y[:, [col("accel.x_mps2"), col("accel.y_mps2"), col("accel.z_mps2")]]
    assert np.allclose(acc / 0.001, np.round(acc / 0.001), atol=1e-6)  # quantised
    assert np.std(acc, axis=0) == pytest.approx(np.full(3, 0.01), rel=0.1)
    T = link_frames(robot, robot.home)[-1] @ robot.tool
    np.testing.assert_allclose(acc.mean(axis=0), 9.81 * T[:3, :3].T @ [0, 0, 1], atol=1e-3)


def test_energy_conserved_without_losses(robot_fmu: Path, robot) -> None:
    lossless = dict(brake_enabled=False, joint_damping_Nms_rad=np.zeros(6), motor_viscous_Nms_rad=np.zeros(6),
                    motor_coulomb_Nm=np.zeros(6), noise_std_mps2=0.0)
    sv = fmu_start_values(robot, **lossless)
    with make_plant(robot_fmu, robot, **lossless) as p:
        y = run(p, 1000, np.zeros(2 * N_AX))          # drives disabled, no brakes: the arm falls
    e = y[:, col("energy_J")]
    q = y[:, cols("joint{}.angle_rad")]
    assert np.ptp(q[:, 1]) > 0.5                       # it really moved
    qd = y[:, cols("joint{}.speed_rad_s")]
    kinetic = [0.5 * v @ mass_matrix(robot, sv, a) @ v for a, v in zip(q[::100], qd[::100])]
    assert max(kinetic) > 5.0
    assert np.max(np.abs(e - e[0])) < 1e-6 * max(kinetic)
    # the FMU's energy output equals the energy computed independently from its outputs
    for k in (0, 250, 500, 999):
        assert energy_from_outputs(robot, sv, y[k]) == pytest.approx(e[k], abs=1e-6)


def test_energy_conserved_rigid_joints(robot_fmu: Path, robot) -> None:
    """Rigid joints (link = motor / N, motor inertia reflected), no brakes, no losses."""
    lossless = dict(brake_enabled=False, rigid=[True] * 6, motor_viscous_Nms_rad=np.zeros(6),
                    motor_coulomb_Nm=np.zeros(6), noise_std_mps2=0.0)
    sv = fmu_start_values(robot, **lossless)
    with make_plant(robot_fmu, robot, **lossless) as p:
        y = run(p, 1000, np.zeros(2 * N_AX))
    e = y[:, col("energy_J")]
    assert np.ptp(y[:, col("joint2.angle_rad")]) > 0.1
    assert np.max(np.abs(e - e[0])) < 1e-6
    for k in (0, 500, 999):
        assert energy_from_outputs(robot, sv, y[k]) == pytest.approx(e[k], abs=1e-6)


def test_accelerometer_matches_tcp_motion(robot_fmu: Path, robot) -> None:
    """Moving arm: accel = R_tool^T (d2/dt2 tcp - g), tcp differentiated numerically here."""
    h = 1e-4
    phases = np.arange(6)

    def inputs(k: int) -> np.ndarray:
        return enable_all(0.6 * np.sin(2 * np.pi * 8.0 * k * h + phases))

    with make_plant(robot_fmu, robot, step_s=h, noise_std_mps2=0.0, accel_resolution_mps2=0.0) as p:
        y = run(p, 3000, inputs=inputs)
    tcp = y[:, [col("tcp.x_m"), col("tcp.y_m"), col("tcp.z_m")]]
    acc = y[:, [col("accel.x_mps2"), col("accel.y_mps2"), col("accel.z_mps2")]]
    q = y[:, cols("joint{}.angle_rad")]
    g = robot.dynamics.gravity_mps2
    worst = 0.0
    for k in range(500, 2999, 97):
        a = (tcp[k + 1] - 2 * tcp[k] + tcp[k - 1]) / h ** 2
        R = (link_frames(robot, q[k])[-1] @ robot.tool)[:3, :3]
        expect = R.T @ (a - g)
        assert np.linalg.norm(a) > 0.05
        worst = max(worst, float(np.linalg.norm(acc[k] - expect) / (1e-3 + np.linalg.norm(a))))
    assert worst < 2e-3


def test_single_joint_mode_matches_sqrt_k_over_j(robot_fmu: Path, robot) -> None:
    """Joint 1 flexible, joints 2-6 rigid and braked: f = sqrt(K1 / M11) / 2 pi; zeta = D / (2 sqrt(K M))."""
    sv = fmu_start_values(robot)
    M11 = mass_matrix(robot, sv, robot.home)[0, 0]
    K1, D1 = robot.dynamics.joint_stiffness_Nm_rad[0], robot.dynamics.joint_damping_Nms_rad[0]
    f_expect = math.sqrt(K1 / M11) / (2 * math.pi)
    rigid = [False, True, True, True, True, True]

    def pulse(k: int) -> np.ndarray:  # 10 ms speed pulse on drive 1, then disable (brake engages)
        u = np.zeros(2 * N_AX)
        if 1 <= k < 11:
            u[0], u[N_AX] = 0.2, 1.0
        return u

    damping = np.array(robot.dynamics.joint_damping_Nms_rad)
    damping[0] = 0.0
    with make_plant(robot_fmu, robot, rigid=rigid, joint_damping_Nms_rad=damping) as p:
        y = run(p, 2000, inputs=pulse)
    q1 = y[20:, col("joint1.angle_rad")]
    assert np.ptp(q1) > 1e-4
    assert np.all(y[20:, cols("joint{}.angle_rad")][:, 1:] == y[20, cols("joint{}.angle_rad")][1:])  # locked
    assert peak_frequency(q1, 1e-3) == pytest.approx(f_expect, rel=0.005)

    with make_plant(robot_fmu, robot, rigid=rigid) as p:
        y = run(p, 1000, inputs=pulse)
    x = y[20:, col("joint1.angle_rad")]
    x = x - np.mean(y[-200:, col("joint1.angle_rad")])
    peaks = [k for k in range(1, len(x) - 1) if x[k] > x[k - 1] and x[k] >= x[k + 1] and x[k] > 0]
    delta = np.log(x[peaks[0]] / x[peaks[5]]) / 5
    zeta = delta / math.sqrt(4 * math.pi ** 2 + delta ** 2)
    assert zeta == pytest.approx(D1 / (2 * math.sqrt(K1 * M11)), rel=0.1)


def test_coupled_modes_match_linearisation(robot_fmu: Path, robot) -> None:
    """All joints flexible, brakes holding the motors: ring peaks at sqrt(eig(M^-1 (K + dG/dq))) / 2 pi."""
    sv = fmu_start_values(robot)
    M = mass_matrix(robot, sv, robot.home)
    Kt = np.diag(robot.dynamics.joint_stiffness_Nm_rad) + gravity_stiffness(robot, sv, robot.home)
    f_modes = np.sort(np.sqrt(np.linalg.eigvals(np.linalg.solve(M, Kt)).real)) / (2 * math.pi)
    assert 10.0 <= f_modes[0] and f_modes[2] <= 30.0              # first modes in the 10-30 Hz band

    def pulses(k: int) -> np.ndarray:
        u = np.zeros(2 * N_AX)
        for ax in range(3):
            if 1 + 10 * ax <= k < 6 + 10 * ax:
                u[ax], u[N_AX + ax] = 0.3, 1.0
        return u

    with make_plant(robot_fmu, robot, joint_damping_Nms_rad=np.zeros(6)) as p:
        y = run(p, 4000, inputs=pulses)
    q = y[40:, cols("joint{}.angle_rad")]
    x = (q - q.mean(axis=0)) * np.hanning(len(q))[:, None]
    n = 8 * len(x)
    spec = np.sum(np.abs(np.fft.rfft(x, n, axis=0)) / np.ptp(q, axis=0), axis=1)
    f = np.fft.rfftfreq(n, 1e-3)
    for fm in f_modes[:3]:
        win = (f > 0.97 * fm) & (f < 1.03 * fm)
        k = np.flatnonzero(win)[np.argmax(spec[win])]
        assert spec[k - 1] < spec[k] > spec[k + 1]                 # a real peak inside the window
        assert f[k] == pytest.approx(fm, rel=0.01)


def test_speed_loop_step_response(robot_fmu: Path, robot) -> None:
    """Small speed step on axis 2: 10-90 % rise time of a ~200 Hz loop (first order: 2.2 / w_bw)."""
    h = 1e-4
    w_step = 10.0                                                    # motor rad/s (no torque saturation)
    volts = w_step / robot.motor_max_speed_rad_s[1] * robot.da_full_scale_V
    with make_plant(robot_fmu, robot, step_s=h, noise_std_mps2=0.0) as p:
        run(p, 20, enable_all())
        y = run(p, 2000, enable_all(np.array([0, volts, 0, 0, 0, 0])))
    w = y[:, col("motor2.speed_rad_s")]
    t = np.arange(1, len(w) + 1) * h
    t10 = t[np.argmax(w >= 0.1 * w_step)]
    t90 = t[np.argmax(w >= 0.9 * w_step)]
    rise = t90 - t10
    design = 2.2 / (2 * math.pi * 200.0)
    assert 0.4 * design < rise < 1.3 * design, rise
    assert np.max(np.abs(y[:, col("drive2.torque_Nm")])) < robot.dynamics.motor_torque_limit_Nm[1]
    # follows the command; the link modes (14-16 Hz) react on the motor as a few % ripple
    assert np.mean(w[-1000:]) == pytest.approx(w_step, rel=0.02)
    assert np.max(np.abs(w[-1000:] - w_step)) < 0.1 * w_step


def test_drive_faults_latch_until_disable(robot_fmu: Path, robot) -> None:
    full = enable_all(np.array([10.0, 0, 0, 0, 0, 0]))
    # following error: tiny torque limit, full-speed command
    with make_plant(robot_fmu, robot, **{"motor1.torque_limit_Nm": 0.01}) as p:
        y = run(p, 300, full)
        assert y[-1, col("drive1.status")] == 13 and y[-1, col("drive1.torque_Nm")] == 0.0
        assert y[-1, col("drive2.status")] == 2
        y = run(p, 5, enable_all())          # still latched while enabled
        assert y[-1, col("drive1.status")] == 13
        y = run(p, 5, np.zeros(2 * N_AX))
        assert y[-1, col("drive1.status")] == 1
        assert y[-1, col("motor1.speed_rad_s")] == 0.0                # brake holds
    # torque saturated too long (following check switched off)
    with make_plant(robot_fmu, robot, **{"motor1.torque_limit_Nm": 0.01, "drive.following_error_rad_s": 1e9}) as p:
        y = run(p, 600, full)
        assert y[490, col("drive1.status")] == 2 and y[-1, col("drive1.status")] == 12
    # over-speed
    with make_plant(robot_fmu, robot, **{"drive.overspeed_factor": 0.3}) as p:
        y = run(p, 200, full)
        assert y[-1, col("drive1.status")] == 11


def test_determinism_two_instances(robot_fmu: Path, robot) -> None:
    rng = np.random.default_rng(3)
    cmds = rng.uniform(-0.3, 0.3, size=(300, N_AX))

    def inputs(k: int) -> np.ndarray:
        return enable_all(cmds[k])

    with make_plant(robot_fmu, robot, noise_seed=11) as a, make_plant(robot_fmu, robot, noise_seed=11) as b:
        ya, yb = run(a, 300, inputs=inputs), run(b, 300, inputs=inputs)
    assert np.array_equal(ya, yb)
    with make_plant(robot_fmu, robot, noise_seed=12) as c:
        yc = run(c, 300, inputs=inputs)
    assert not np.array_equal(ya[:, col("accel.x_mps2")], yc[:, col("accel.x_mps2")])
    np.testing.assert_array_equal(ya[:, col("joint2.angle_rad")], yc[:, col("joint2.angle_rad")])


def test_inputs_read_in_place_and_outputs_in_any_order(robot_fmu: Path, robot) -> None:
    """The hot path's two ways agree bit for bit: an input array passed every tick (read in
    place by the FMU's setter) and a fresh array per tick (copied); outputs in another port
    order (float64 runs split by integer ports, read straight into the result) give the same
    values by name."""
    rng = np.random.default_rng(7)
    cmds = rng.uniform(-0.3, 0.3, size=(200, N_AX))
    shuffled = [OUTPUTS[i] for i in rng.permutation(len(OUTPUTS))]
    u = np.zeros(2 * N_AX)
    with make_plant(robot_fmu, robot) as a, make_plant(robot_fmu, robot) as b, \
            FmuPlant(robot_fmu, inputs=INPUTS, outputs=shuffled, start_values=fmu_start_values(robot)) as c:
        for k in range(200):
            u[:] = enable_all(cmds[k])
            u[N_AX + k % N_AX] = 0.0 if k % 50 > 40 else 1.0   # enables change now and then
            a.set_inputs(u)                  # the same array every tick
            b.set_inputs(u.copy())           # a new one every tick
            c.set_inputs(u.copy() if k % 2 else u)
            for p in (a, b, c):
                p.step()
            ya, yb, yc = a.outputs(), b.outputs(), c.outputs()
            assert ya.tobytes() == yb.tobytes()
            assert [yc[shuffled.index(n)] for n in OUTPUTS] == ya.tolist()
        assert a._in_src is u and b._in_src is None  # the in-place path was taken, and not taken


def test_fmu_state_get_set_and_serialize(robot_fmu: Path) -> None:
    """canGetAndSetFMUstate / canSerializeFMUstate: restoring a state replays bit-identically."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(robot_fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzip = extract(str(robot_fmu))
    cwd = os.getcwd()
    try:
        s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier)
    finally:
        os.chdir(cwd)
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.setBoolean([vr[f"drive{i}.enable"] for i in range(1, 7)], [True] * 6)
    s.setReal([vr["drive2.command_V"]], [0.2])
    h = 1e-3
    out = [vr["joint2.angle_rad"], vr["accel.x_mps2"], vr["energy_J"]]

    def steps(k0: int, n: int) -> list[list[float]]:
        res = []
        for k in range(k0, k0 + n):
            s.doStep(currentCommunicationPoint=k * h, communicationStepSize=h)
            res.append(s.getReal(out))
        return res

    steps(0, 50)
    state = s.getFMUstate()
    blob = s.serializeFMUstate(state)
    first = steps(50, 30)
    s.setFMUstate(state)
    assert steps(50, 30) == first
    s.setFMUstate(s.deSerializeFMUstate(blob))
    assert steps(50, 30) == first
    s.freeFMUstate(state)
    s.terminate()
    s.freeInstance()


# ------------------------------------------------------------------------------ FmuPlant with another FMU


# massspring_fmu: tests/conftest.py (one build per session)


MS_PORTS = {"inputs": {"force": "F"}, "outputs": {"position": "x", "velocity": "v", "steps": "counter"}}


def test_any_fmu_massspring_analytic(massspring_fmu: Path, tmp_path: Path) -> None:
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(massspring_fmu)) == []
    port_file = tmp_path / "ms_ports.toml"
    port_file.write_text('[inputs]\nforce = "F"\n[outputs]\nposition = "x"\nvelocity = "v"\nsteps = "counter"\n')
    k, m, x0 = 400.0, 2.0, 0.05
    w = math.sqrt(k / m)
    with FmuPlant(massspring_fmu, port_file, inputs=["force"], outputs=["position", "steps", "velocity"],
                  step_s=1e-3, start_values={"k": k, "m": m, "x0": x0}, instance_name="ms") as p:
        assert p.outputs()[0] == x0
        y = run_generic(p, 1000, np.zeros(1))
        assert p.time_s == pytest.approx(1.0)
    t = np.arange(1, 1001) * 1e-3
    np.testing.assert_allclose(y[:, 0], x0 * np.cos(w * t), atol=1e-9)
    np.testing.assert_allclose(y[:, 2], -x0 * w * np.sin(w * t), atol=1e-8)
    assert y[-1, 1] == 1000 * 5                                   # 5 internal steps of 0.2 ms per 1 ms
    # a constant force shifts the equilibrium: x = F/k + (x0 - F/k) cos(w t)
    with FmuPlant(massspring_fmu, MS_PORTS, inputs=["force"], outputs=["position"], step_s=2e-4) as p:
        y = run_generic(p, 500, np.array([50.0]))
    t = np.arange(1, 501) * 2e-4
    np.testing.assert_allclose(y[:, 0], 0.5 + (0.1 - 0.5) * np.cos(10.0 * t), atol=1e-9)
    # FmuPlant(fmu_path, port_map): the ports are the map's [inputs] / [outputs], in file order
    with FmuPlant(massspring_fmu, port_file, step_s=1e-3, start_values={"k": k, "m": m, "x0": x0}) as p:
        assert p.input_names == ("force",) and p.output_names == ("position", "velocity", "steps")
        y2 = run_generic(p, 1000, np.zeros(1))
    np.testing.assert_allclose(y2[:, 0], x0 * np.cos(w * np.arange(1, 1001) * 1e-3), atol=1e-9)


def test_any_fmu_fmi3_massspring(fmu_dir: Path) -> None:
    """An FMI 3.0 co-simulation FMU (Float64 / Int32 / Boolean ports, fixedInternalStepSize)."""
    from fmpy.validation import validate_fmu

    fmu = build_fmu(fmu_dir, src_dir=DATA / "massspring" / "fmi3")
    assert validate_fmu(str(fmu)) == []
    ports = {"inputs": {"hold": "hold", "force": "F"}, "outputs": {"position": "x", "steps": "counter"}}
    with FmuPlant(fmu, ports, inputs=["force", "hold"], outputs=["position", "steps"], step_s=1e-3,
                  start_values={"k": 400.0, "m": 4.0}) as p:
        y = run_generic(p, 300, np.array([0.0, 0.0]))
        held = run_generic(p, 50, np.array([0.0, 1.0]))           # hold = True freezes the mass
    t = np.arange(1, 301) * 1e-3
    np.testing.assert_allclose(y[:, 0], 0.1 * np.cos(10.0 * t), atol=1e-9)
    assert np.all(held[:, 0] == y[-1, 0]) and held[-1, 1] == 350 * 5
    with pytest.raises(PlantError, match="fixed step 0.0002"):
        FmuPlant(fmu, ports, inputs=["force"], outputs=["position"], step_s=3e-4)


def run_generic(p: FmuPlant, n: int, u: np.ndarray) -> np.ndarray:
    out = []
    for _ in range(n):
        p.set_inputs(u)
        p.step()
        out.append(p.outputs().copy())
    return np.array(out)


# ------------------------------------------------------------------------------ errors


def test_bad_port_maps_and_failing_calls(robot_fmu: Path, massspring_fmu: Path, robot, tmp_path: Path) -> None:
    with pytest.raises(PlantError, match=r"drive1\.comand_V.*did you mean 'drive1\.command_V'"):
        FmuPlant(robot_fmu, inputs=["drive1.comand_V"], outputs=[])
    with pytest.raises(PlantError, match=r"maps to 'joint1.angle'.*did you mean 'joint1\.angle_rad'"):
        FmuPlant(robot_fmu, {"q1": "joint1.angle"}, inputs=[], outputs=["q1"])
    with pytest.raises(PlantError, match="causality 'output'; an input port needs causality 'input'"):
        FmuPlant(robot_fmu, {"cmd": "joint1.angle_rad"}, inputs=["cmd"], outputs=[])
    with pytest.raises(PlantError, match="causality 'input'; an output port needs"):
        FmuPlant(robot_fmu, inputs=[], outputs=["drive1.enable"])
    with pytest.raises(PlantError, match="not an integer multiple of the FMU's fixed step 0.0001"):
        FmuPlant(robot_fmu, inputs=INPUTS, outputs=OUTPUTS, step_s=1.5e-4)
    with pytest.raises(PlantError, match="start value for 'payload.mas_kg'.*payload.mass_kg"):
        FmuPlant(robot_fmu, inputs=[], outputs=[], start_values={"payload.mas_kg": 1.0})

    # the FMU rejects a step that is no multiple of its (changed) sub-step: its log is quoted
    cwd = os.getcwd()
    with FmuPlant(robot_fmu, inputs=INPUTS, outputs=OUTPUTS, step_s=1e-3,
                  start_values={"solver.substep_s": 3e-4}) as p:
        assert os.getcwd() == cwd
        with pytest.raises(PlantError, match=r"fmi2DoStep failed with status Error.*not a positive integer "
                                             r"multiple of the internal step solver\.substep_s"):
            p.step()
    # injected failure parameter
    with FmuPlant(robot_fmu, inputs=INPUTS, outputs=OUTPUTS, start_values={"fault.fail_at_s": 0.0045}) as p:
        u = np.zeros(len(INPUTS))
        for _ in range(4):
            p.set_inputs(u)
            p.step()
        with pytest.raises(PlantError, match="injected failure"):
            p.step()
    # invalid parameters are reported at initialisation, with the FMU's message
    with pytest.raises(PlantError, match="motor3.ratio = -1 must be > 0"):
        FmuPlant(robot_fmu, inputs=[], outputs=[], start_values={"motor3.ratio": -1.0})
    # an FMU that cannot co-simulate
    me = tmp_path / "me_only.fmu"
    with zipfile.ZipFile(massspring_fmu) as zin, zipfile.ZipFile(me, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = data.replace(b"<CoSimulation", b"<ModelExchange")
            zout.writestr(item, data)
    with pytest.raises(PlantError, match="cannot co-simulate"):
        FmuPlant(me, inputs=[], outputs=[])
    # closed plants refuse to step
    p = FmuPlant(massspring_fmu, MS_PORTS, inputs=["force"], outputs=["position"])
    p.close()
    p.close()
    with pytest.raises(PlantError, match="closed"):
        p.step()
