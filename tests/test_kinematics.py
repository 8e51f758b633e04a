"""Kinematics against independent truth: a numpy chain built from the MDH definition,
finite differences, round trips through IK."""

import math

import numpy as np
import pytest

from controller.kinematics import (IkStatus, fk, ik, ik_all, jacobian, matrix_to_rpy, pose_error,
                                   pose_from_xyz_rpy, rpy_to_matrix)

SEED = 20261212


def _rotx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _rotz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _trans(x, y, z):
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def reference_fk(robot, q):
    """The MDH chain written out literally, with 4x4 numpy products."""
    t = robot.base.copy()
    for (a, alpha, d, off), qi in zip(robot.mdh, q):
        t = t @ _rotx(alpha) @ _trans(a, 0, 0) @ _rotz(qi + off) @ _trans(0, 0, d)
    return t @ robot.tool


def random_q(rng, robot, n):
    lo, hi = robot.joint_limits[:, 0], robot.joint_limits[:, 1]
    return rng.uniform(lo, hi, size=(n, 6))


def _wrapdiff(a, b):
    return np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))))


def test_zero_pose_flange_position(robot):
    # docs/ROBOT.md: flange at q = 0 is (427.5, 0, 661.5) mm
    np.testing.assert_allclose(fk(robot, np.zeros(6))[:3, 3], [0.4275, 0.0, 0.6615], atol=1e-12)


def test_fk_matches_reference_chain(robot):
    rng = np.random.default_rng(SEED)
    for q in random_q(rng, robot, 2000):
        np.testing.assert_allclose(fk(robot, q), reference_fk(robot, q), rtol=0, atol=1e-12)


def test_fk_with_base_and_tool(robot):
    from dataclasses import replace

    base = pose_from_xyz_rpy([0.1, -0.2, 0.3], [0.1, 0.2, 0.3])
    tool = pose_from_xyz_rpy([0.0, 0.01, 0.12], [0.0, 0.5, -0.2])
    r2 = replace(robot, base=base, tool=tool)
    rng = np.random.default_rng(SEED + 1)
    for q in random_q(rng, robot, 200):
        np.testing.assert_allclose(fk(r2, q), reference_fk(r2, q), atol=1e-12)
        sols = ik_all(r2, fk(r2, q))
        assert min(_wrapdiff(s, q).max() for s in sols) < 1e-9


def test_fk_matches_roboticstoolbox_if_installed(robot):
    rtb = pytest.importorskip("roboticstoolbox")
    links = [rtb.RevoluteMDH(a=a, alpha=al, d=d, offset=off) for a, al, d, off in robot.mdh]
    arm = rtb.DHRobot(links)
    rng = np.random.default_rng(SEED + 2)
    for q in random_q(rng, robot, 200):
        np.testing.assert_allclose(fk(robot, q), arm.fkine(q).A, atol=1e-12)


def test_jacobian_matches_finite_differences(robot):
    rng = np.random.default_rng(SEED + 3)
    h = 1e-6
    for q in random_q(rng, robot, 200):
        jac = jacobian(robot, q)
        t0 = fk(robot, q)
        num = np.empty((6, 6))
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = h
            tp, tm = fk(robot, q + dq), fk(robot, q - dq)
            num[:3, i] = (tp[:3, 3] - tm[:3, 3]) / (2 * h)
            dr = (tp[:3, :3] - tm[:3, :3]) / (2 * h) @ t0[:3, :3].T  # skew(w)
            num[3:, i] = [dr[2, 1], dr[0, 2], dr[1, 0]]
        np.testing.assert_allclose(jac, num, atol=1e-7)


def _away_from_singularities(robot, q, margin=1e-3):
    if abs(math.sin(q[4] + robot.mdh[4, 3])) < margin:
        return False
    t = fk(robot, q)
    c = t[:3, 3] - robot.mdh[5, 2] * t[:3, 2]
    if math.hypot(c[0], c[1]) < margin:
        return False
    # elbow: joint 3 away from the stretched / folded configurations
    a3, d4 = robot.mdh[3, 0], robot.mdh[3, 2]
    phi = math.atan2(d4, a3)
    return abs(math.sin(q[2] + robot.mdh[2, 3] - phi)) > margin


@pytest.mark.slow  # 10 000 seeded poses
def test_ik_all_round_trip_property(robot):
    rng = np.random.default_rng(SEED + 4)
    checked = 0
    for q in random_q(rng, robot, 12000):
        if not _away_from_singularities(robot, q):
            continue
        checked += 1
        pose = fk(robot, q)
        sols = ik_all(robot, pose)
        repro = f"q={q.tolist()!r}"
        assert 1 <= len(sols) <= 8, repro
        assert min(_wrapdiff(s, q).max() for s in sols) < 1e-9, repro
        for s in sols:
            assert np.all(s > -math.pi) and np.all(s <= math.pi), repro
            dp, dr = pose_error(fk(robot, s), pose)
            assert dp < 1e-9 and dr < 1e-9, repro
        if checked >= 10000:
            break
    assert checked == 10000


def test_ik_all_generic_pose_has_eight_distinct(robot):
    q = np.radians([10, 10, 20, 40, 50, 60])  # wrist centre close enough for the shoulder flip
    sols = ik_all(robot, fk(robot, q))
    assert len(sols) == 8
    for i in range(8):
        for j in range(i):
            assert _wrapdiff(sols[i], sols[j]).max() > 1e-6


def test_ik_nearest_within_limits(robot):
    rng = np.random.default_rng(SEED + 5)
    for q in random_q(rng, robot, 2000):
        if not _away_from_singularities(robot, q, 1e-2):
            continue
        near = q + rng.normal(0, 0.02, 6)
        res = ik(robot, fk(robot, q), near)
        assert res.status is IkStatus.OK, (q.tolist(), res)
        # the true q (not wrapped: J4/J6 may exceed pi) is within limits and nearest
        np.testing.assert_allclose(res.q, q, atol=1e-9, err_msg=repr(q.tolist()))
        assert robot.within_limits(res.q, 1e-12)


def test_ik_takes_two_pi_equivalent_for_wide_joint(robot):
    q = np.radians([10, -20, 30, 40, 50, 300])  # joint 6 beyond pi, allowed by its ±360 deg range
    res = ik(robot, fk(robot, q), q + 0.01)
    assert res.ok
    np.testing.assert_allclose(res.q, q, atol=1e-9)


def test_ik_unreachable_returns_q_near(robot):
    pose = pose_from_xyz_rpy([2.0, 0, 0.5], [math.pi, 0, 0])
    near = robot.home.copy()
    res = ik(robot, pose, near)
    assert res.status is IkStatus.UNREACHABLE and res.n_solutions == 0
    np.testing.assert_array_equal(res.q, near)
    assert ik_all(robot, pose) == []


def test_ik_out_of_limits(robot):
    # joint 2 at -150 deg is beyond its -135 deg limit; no other branch reaches this pose inside
    q = np.radians([0, -150, 60, 0, 45, 0])
    pose = fk(robot, q)
    res = ik(robot, pose, q)
    assert res.status is IkStatus.OUT_OF_LIMITS
    assert not robot.within_limits(res.q)
    dp, dr = pose_error(fk(robot, res.q), pose)
    assert dp < 1e-9 and dr < 1e-9


def test_ik_wrist_singularity_keeps_q4(robot):
    q = np.radians([20, -10, 40, 0, 0, 0])  # q5 = 0: axes 4 and 6 aligned
    pose = fk(robot, q)
    near = np.radians([20, -10, 40, 35, 0.5, 10])
    res = ik(robot, pose, near)
    assert res.status is IkStatus.SINGULAR
    assert res.q[3] == pytest.approx(near[3], abs=1e-12)
    dp, dr = pose_error(fk(robot, res.q), pose)
    assert dp < 1e-9 and dr < 1e-9


def test_rpy_round_trip():
    rng = np.random.default_rng(SEED + 6)
    for _ in range(500):
        rpy = rng.uniform([-math.pi, -math.pi / 2 + 1e-3, -math.pi], [math.pi, math.pi / 2 - 1e-3, math.pi])
        np.testing.assert_allclose(matrix_to_rpy(rpy_to_matrix(*rpy)), rpy, atol=1e-9)


def test_bad_q_length(robot):
    with pytest.raises(ValueError, match="6 joint angles"):
        fk(robot, [0, 0, 0])
