"""Identification and calibration end to end on the emulated plant, against independent truth:
the closed-loop modes at home from the robot file (numpy mass matrix and gravity stiffness of
test_plant, the drive's PI speed loop and the sampled P position loop as the plant and the
controller model them), and robot files with changed stiffness and damping."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

from controller.robot import default_robot_path
from hil.cli import main
from hil.analysis.modal import fit_modes
from hil.identify import identify
from hil.recorder import load_recording
from plant_fmu.parameters import fmu_start_values
from test_plant import gravity_stiffness, mass_matrix

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "hil" / "scenarios" / "identify.scenario.toml"


def closed_loop_discrete(robot, kp_pos: float = 40.0, dt: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """``(A_cl, B)`` of the linearised closed loop at home sampled every ``dt``: links M(q) with
    gravity stiffness, springs K/D to the motors (J_m N^2, viscous friction), each motor in its
    drive's PI speed loop (gains as the plant computes them), the P position loop on the motor
    encoder with a zero-order hold; ``x+ = A_cl x + B q_set``, the link angles are ``x[:6]``."""
    sv = fmu_start_values(robot)
    q = robot.home
    M, Kg = mass_matrix(robot, sv, q), gravity_stiffness(robot, sv, q)
    d, N = robot.dynamics, np.asarray(robot.reducer_ratio)
    K, D = np.diag(d.joint_stiffness_Nm_rad), np.diag(d.joint_damping_Nms_rad)
    Jm = np.diag(d.motor_inertia_kgm2 * N ** 2)
    kp = np.diag([sv[f"drive{i + 1}.kp_Nms_rad"] for i in range(6)] * N ** 2)
    ki = np.diag([sv[f"drive{i + 1}.ki_Nm_rad"] for i in range(6)] * N ** 2)
    Bv = np.diag(d.motor_viscous_Nms_rad * N ** 2)
    Z, One = np.zeros((6, 6)), np.eye(6)
    Mi, Ji = np.linalg.inv(M), np.linalg.inv(Jm)
    # states q, dq, s (motor, joint side), ds, e = integral of the speed error; input: speed reference
    A = np.block([[Z, One, Z, Z, Z], [-Mi @ (K + Kg), -Mi @ D, Mi @ K, Mi @ D, Z], [Z, Z, Z, One, Z],
                  [Ji @ K, Ji @ D, -Ji @ K, -Ji @ (D + kp + Bv), Ji @ ki], [Z, Z, Z, -One, Z]])
    B = np.vstack([Z, Z, Z, Ji @ kp, One])
    C = np.hstack([Z, Z, One, Z, Z])
    E = expm(np.block([[A, B], [np.zeros((6, 36))]]) * dt)
    phi, gam = E[:30, :30], E[:30, 30:]
    return phi - gam @ (kp_pos * C), gam * kp_pos


def closed_loop_modes(robot, kp_pos: float = 40.0, dt: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """(f Hz, zeta) of :func:`closed_loop_discrete`'s eigenvalues, mapped back by ln z / dt."""
    a_cl, _ = closed_loop_discrete(robot, kp_pos, dt)
    lam = np.log(np.linalg.eigvals(a_cl).astype(complex)) / dt
    lam = lam[lam.imag > 1e-6]
    o = np.argsort(np.abs(lam))
    return np.abs(lam[o]) / (2 * np.pi), -lam[o].real / np.abs(lam[o])


def _check_band_modes(modes, f_true, z_true, f_rel: float, z_rel: float, what: object = None) -> None:
    """Every true mode inside the fit band 3 ... 76 Hz (3 % off its edges) has a fitted mode
    within ``f_rel`` in frequency and ``z_rel`` in damping."""
    for ft, zt in zip(f_true, z_true):
        if 3.0 * 1.03 < ft < 76.0 * 0.97:
            near = min(modes, key=lambda m: abs(m.f_hz - ft))
            assert near.f_hz == pytest.approx(ft, rel=f_rel) and near.zeta == pytest.approx(zt, rel=z_rel), \
                (what, ft, zt, modes)


def test_modal_fit_recovers_the_closed_loop_modes_from_its_exact_frf(robot):
    """The estimator alone, on the exact (noise-free, sampled) FRF of the closed-loop model from
    one joint's setpoint to the link accelerations: every mode of the band within 0.1 % in
    frequency and 1 % in damping (the bench recording's remaining error is the plant's, not the fit's)."""
    dt = 1e-3
    f_true, z_true = closed_loop_modes(robot, dt=dt)
    a_cl, b = closed_loop_discrete(robot, dt=dt)
    f = np.arange(3.0, 76.0, 1 / 9.0)
    for joint in (2, 4):
        h = np.empty((6, f.size), dtype=complex)
        for i, fi in enumerate(f):
            z = np.exp(2j * np.pi * fi * dt)
            x = np.linalg.solve(z * np.eye(30) - a_cl, b[:, joint - 1])
            h[:, i] = x[:6] * (z - 1) ** 2 / (z * dt * dt)   # link angle -> acceleration (central difference)
        _check_band_modes(fit_modes(f, h, 3.0, 76.0), f_true, z_true, 1e-3, 0.01, joint)


def test_chirp_through_the_linear_closed_loop_gives_its_modes(robot):
    """The identification path (one rectangular segment over the chirp and its ring, the modal
    fit) on the shipped joint-2 chirp played through the closed-loop model, velocity
    feed-forward included as the controller sends it: every mode of the band within 0.2 % in
    frequency and 2 % in damping. So a bench recording that misses the truth is not linear (see
    the torque-saturation test), not a weakness of the method."""
    from controller.excitation import ExcitationSpec, excitation_samples
    from hil.analysis.frf import frf

    dt, kp_pos = 1e-3, 40.0
    f_true, z_true = closed_loop_modes(robot, kp_pos, dt)
    a_cl, b = closed_loop_discrete(robot, kp_pos, dt)
    e = excitation_samples(ExcitationSpec(joint=2, amplitude_deg=0.04, f0_hz=3.0, f1_hz=80.0, duration_s=8.0), dt)
    x = np.concatenate([e, np.zeros(5000)])
    qd = np.gradient(x, dt)  # the central difference the excitation source sends as qd_set
    state, links = np.zeros(30), np.empty((6, x.size))
    for k in range(x.size):
        links[:, k] = state[:6]
        state = a_cl @ state + b[:, 1] * (x[k] + qd[k] / kp_pos)
    acc = np.gradient(np.gradient(links, dt, axis=1), dt, axis=1)
    h = frf(x, acc, 1 / dt, nperseg=x.size, window="boxcar")
    _check_band_modes(fit_modes(h.f_hz, h.h1, 3.0, 76.0), f_true, z_true, 2e-3, 0.02)


def _linear_plant_scenario(tmp_path: Path) -> Path:
    """The shipped identification scenario on the plant without Coulomb friction (a
    nonlinearity no linear eigenproblem holds; docs/EXPERIMENT.md gives its effect)."""
    text = SHIPPED.read_text(encoding="utf-8").replace(
        'backend = { name = "fmu" }',
        'backend = { name = "fmu", parameters = { motor_coulomb_Nm = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0] } }')
    p = tmp_path / "identify.scenario.toml"
    p.write_text(text, encoding="utf-8")
    return p


@pytest.mark.slow
def test_identified_modes_match_the_closed_loop_eigenproblem(tmp_path, robot):
    f_true, z_true = closed_loop_modes(robot)
    assert main(["run", str(_linear_plant_scenario(tmp_path)), "--out", str(tmp_path)]) == 0
    out = tmp_path / "id"
    assert main(["identify", str(tmp_path / "identify" / "recording.mf4"), "--out", str(out)]) == 0
    res = json.loads((out / "identify.json").read_text())
    assert {p.name for p in out.iterdir()} >= {"identify.json", "identify.md", "frf_joint2.png", "frf_joint4.png"}
    got = res["modes"]
    for k in range(3):
        near = min(got, key=lambda m: abs(m["f_hz"] - f_true[k]))
        assert near["f_hz"] == pytest.approx(f_true[k], rel=0.01), (k, near, f_true[:3])
        assert near["zeta"] == pytest.approx(z_true[k], rel=0.15), (k, near, z_true[:3])
    assert res["frf"]["joint2"]["input"] == "joint2.q_set_rad"
    # the shipped amplitudes keep every drive below its torque limit, so the plant stays linear
    assert [w["saturated_s"] for w in res["windows"]] == [{}, {}]


def _recording(tmp_path: Path, robot_text: str | None = None, name: str = "cal") -> Path:
    robot = tmp_path / f"{name}.robot.toml"
    robot.write_text(robot_text or default_robot_path().read_text(encoding="utf-8"), encoding="utf-8")
    sc = tmp_path / f"{name}.scenario.toml"
    sc.write_text(f"""[scenario]
name = "{name}"
[bench]
robot = "{robot.name}"
[[steps]]
do = "enable"
[[steps]]
do = "wait"
seconds = 0.2
[[steps]]
do = "excite"
joint = 2
signal = "chirp"
amplitude_deg = 0.2
f0_hz = 5.0
f1_hz = 40.0
duration_s = 2.0
settle_s = 0.5
""", encoding="utf-8")
    assert main(["run", str(sc), "--out", str(tmp_path)]) == 0
    return tmp_path / name / "recording.mf4"


def test_torque_use_is_recorded_and_a_window_at_the_torque_limit_is_named(tmp_path, capsys, robot):
    """plant.driveN.torque_ratio: at rest the motor torques hold gravity (N x limit x ratio
    equals dV/dq of the independent numpy model); a 0.2 deg chirp of joint 2 through its 15 Hz
    mode drives the motors to their clamp, never past it, and identify names those drives."""
    from test_plant import potential

    rec = _recording(tmp_path, name="sat")
    r = load_recording(rec)
    ratio = np.array([r.column(f"plant.drive{i}.torque_ratio") for i in range(1, 7)])
    rest = slice(150, 200)  # the end of the 0.2 s wait after the enable, before the excitation
    q = np.array([r.column(f"plant.joint{i}.link_rad")[rest].mean() for i in range(1, 7)])
    sv, h = fmu_start_values(robot), 1e-6
    g = [(potential(robot, sv, q + h * e) - potential(robot, sv, q - h * e)) / (2 * h) for e in np.eye(6)]
    d = robot.dynamics
    held = ratio[:, rest].mean(axis=1) * np.asarray(d.motor_torque_limit_Nm) * np.asarray(robot.reducer_ratio)
    np.testing.assert_allclose(held, g, rtol=1e-6, atol=1e-6)
    assert np.abs(ratio).max() <= 1.0 + 1e-12
    at = (np.abs(ratio) >= 0.999).sum(axis=1)
    assert at[1] > 0
    res = identify(r)
    (win,) = res["windows"]
    assert win["saturated_s"] == {f"drive{i + 1}": n / 1000.0 for i, n in enumerate(at) if n}
    assert main(["identify", str(rec), "--out", str(tmp_path / "id")]) == 0
    err = capsys.readouterr().err
    assert "warning: joint 2 window: at the torque limit: drive2 " in err
    assert "Warning." in (tmp_path / "id" / "identify.md").read_text(encoding="utf-8")


@pytest.mark.slow
def test_calibration_recovers_changed_stiffness_and_damping(tmp_path, capsys):
    shipped = default_robot_path().read_text(encoding="utf-8")
    changed = shipped.replace("joint_stiffness_Nm_rad = [12000.0, 20000.0,", "joint_stiffness_Nm_rad = [12000.0, 21600.0,")
    changed = changed.replace("joint_damping_Nms_rad = [6.0, 11.1,", "joint_damping_Nms_rad = [6.0, 13.875,")
    assert changed.count("21600.0") == 1 and changed.count("13.875") == 1
    rec = _recording(tmp_path, changed)
    out = tmp_path / "cal"
    k2, d2 = "dynamics.joint_stiffness_Nm_rad.j2", "dynamics.joint_damping_Nms_rad.j2"
    assert main(["calibrate", "--measured", str(rec), "--fit", k2, "--fit", d2, "--out", str(out),
                 "--serial", "--max-evals", "8"]) == 0
    res = json.loads((out / "calibration.json").read_text())
    assert res["initial"] == {k2: 20000.0, d2: 11.1}
    assert res["fitted"][k2] == pytest.approx(21600.0, rel=0.02)
    assert res["fitted"][d2] == pytest.approx(13.875, rel=0.10)
    assert res["residual"] < res["residual_initial"]
    # the calibrated file: the shipped text with only those two numbers changed
    new = (out / "robot.toml").read_text(encoding="utf-8")
    diff = [(a, b) for a, b in zip(shipped.splitlines(), new.splitlines()) if a != b]
    assert len(diff) == 2 and len(shipped.splitlines()) == len(new.splitlines())
    assert all(line.startswith(("joint_stiffness_Nm_rad", "joint_damping_Nms_rad")) for line, _ in diff)
    assert (out / "calibration.md").exists() and (out / "calibration_joint2.png").exists()
    from hil.bench_config import load_bench

    assert Path(load_bench(out / "bench.toml").load_robot().source) == out / "robot.toml"
    # joint 6's stiffness hardly moves the tool accelerometer in a joint-2 excitation: refused by name
    rc = main(["calibrate", "--measured", str(rec), "--fit", "dynamics.joint_stiffness_Nm_rad.j6", "--fit", k2,
               "--out", str(tmp_path / "cal6"), "--serial"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and "cannot determine dynamics.joint_stiffness_Nm_rad.j6" in err[-1]
    assert not (tmp_path / "cal6").exists()


def test_bad_inputs_one_line_naming_the_key(tmp_path, capsys):
    # --fit of an unknown key: refused before anything is read
    assert main(["calibrate", "--measured", "nope.mf4", "--fit", "dynamics.joint_stifness_Nm_rad.j2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "dynamics.joint_stifness_Nm_rad.j2" in err and "did you mean" in err
    # scenario: an excitation above Nyquist and one past a joint limit, before the bench starts
    for extra, key in (('f1_hz = 600.0', "f1_hz"), ('f1_hz = 20.0\namplitude_deg = 0.3', "amplitude_deg")):
        sc = tmp_path / f"{key}.scenario.toml"
        pose = "to_deg = [0.0, 84.9, 0.0, 0.0, 90.0, 0.0]" if key == "amplitude_deg" else "to_deg = [0, 0, 0, 0, 90, 0]"
        sc.write_text(f"""[scenario]
name = "bad"
[[steps]]
do = "enable"
[[steps]]
do = "move_joint"
{pose}
[[steps]]
do = "excite"
joint = 2
f0_hz = 3.0
{extra}
duration_s = 1.0
""", encoding="utf-8")
        assert main(["run", str(sc), "--out", str(tmp_path)]) == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert f"steps[2].{key}" in err, err
        assert not (tmp_path / "bad").exists()  # nothing ran, nothing recorded


def test_identify_refuses_a_missing_signal_and_imports_a_logger_csv(tmp_path, capsys):
    rec = _recording(tmp_path, name="imp")
    assert main(["identify", str(rec), "--output", "tool.accel_w_m_s2", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "tool.accel_w_m_s2" in err
    # the same recording through an external logger's CSV with its own column names and units
    r = load_recording(rec)
    t = r.time_s
    cmd = np.degrees(r.column("joint2.q_set_rad"))
    acc = [r.column(f"tool.accel_{a}_m_s2") / 9.80665 for a in "xyz"]
    csv = tmp_path / "logger.csv"
    rows = ["Time,J2_cmd,AccX,AccY,AccZ"] + [",".join(repr(float(v)) for v in (t[k], cmd[k], acc[0][k], acc[1][k], acc[2][k]))
                                             for k in range(t.size)]
    csv.write_text("\n".join(rows) + "\n", encoding="utf-8")
    mapping = tmp_path / "map.toml"
    mapping.write_text('joint = 2\nband_hz = [6.0, 38.0]\n[columns]\ntime = "Time"\ncommand = "J2_cmd"\n'
                       'accel_x = "AccX"\naccel_y = "AccY"\naccel_z = "AccZ"\n[units]\ncommand = "deg"\naccel = "g"\n',
                       encoding="utf-8")
    from hil.measurement_import import import_measurement

    imp = import_measurement(csv, mapping)
    np.testing.assert_allclose(imp.column("joint2.q_set_rad"), r.column("joint2.q_set_rad"), rtol=0, atol=1e-9)
    np.testing.assert_allclose(imp.column("tool.accel_z_m_s2"), r.column("tool.accel_z_m_s2"), rtol=0, atol=1e-9)
    a = identify(imp)["modes"]  # one window over the whole file, band from the mapping
    assert a and all(6.0 <= m["f_hz"] <= 38.0 and 0 < m["zeta"] < 0.3 for m in a)
    bad = tmp_path / "bad.toml"
    bad.write_text('joint = 9\n[columns]\n', encoding="utf-8")
    with pytest.raises(ValueError, match=r"bad.toml: key 'joint'"):
        import_measurement(csv, bad)


@pytest.mark.slow
def test_candidate_runs_in_worker_processes_equal_serial_runs(tmp_path):
    """The calibration's candidate runs through the sweep engine: worker processes give the
    serial runs' accelerations bit for bit (each run builds its own bench and plant)."""
    from hil.calibrate import Problem

    rec = load_recording(_recording(tmp_path, name="par"))
    p = Problem(rec, None, ["dynamics.joint_stiffness_Nm_rad.j2", "dynamics.payload_kg"], mode="processes",
                workers=2)
    xs = [np.ones(2), np.array([1.05, 0.9])]
    par, ser = p.simulate(xs), p.simulate(xs, "serial")
    for a, b in zip(par, ser):
        np.testing.assert_array_equal(a[0], b[0])
    assert not np.array_equal(par[0][0], par[1][0])  # the candidates differ


@pytest.mark.slow
def test_candidate_runs_on_a_dask_cluster_equal_serial_runs(tmp_path):
    """``robot-hil calibrate --dask ADDRESS``: the candidate runs go to the scheduler at that
    address (a local cluster of two worker processes here) and give the serial runs' numbers."""
    distributed = pytest.importorskip("distributed")
    from hil.calibrate import Problem

    rec = load_recording(_recording(tmp_path, name="dask"))
    names = ["dynamics.joint_stiffness_Nm_rad.j2", "dynamics.payload_kg"]
    xs = [np.ones(2), np.array([1.05, 0.9])]
    ser = Problem(rec, None, names, mode="serial").simulate(xs)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None, processes=True) as cluster:
        p = Problem(rec, None, names, mode="dask", dask=cluster.scheduler_address)
        got = p.simulate(xs)
        ran = {k: dict(v.state_counts) for k, v in cluster.scheduler.task_prefixes.items()}
    # every candidate run (candidates x windows) was processed by the cluster, once
    assert {k: c.get("processing") for k, c in ran.items()} == {"run_one": len(xs) * len(p.windows)}, ran
    for a, b in zip(got, ser):
        np.testing.assert_array_equal(a[0], b[0])
    assert not np.array_equal(got[0][0], got[1][0])  # the candidates differ
