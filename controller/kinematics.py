"""MDH forward kinematics, geometric Jacobian and closed-form inverse kinematics (SI: m, rad).

Convention (Craig's modified DH): ``T(i-1→i) = RotX(alpha[i-1])·TransX(a[i-1])·RotZ(theta[i])·
TransZ(d[i])`` with ``theta[i] = q[i] + theta_offset[i]``; the pose is
``base · T01 · … · T56 · tool``.

The closed-form IK handles the ER3A-C60 class of arm (a 6R arm with a spherical wrist and no
shoulder offset): ``a[0] = alpha[0] = 0``, ``alpha[1] = ±pi/2``, ``alpha[2] = 0``,
``d[2] = d[3] = 0``, ``alpha[3] = alpha[4] = alpha[5] = ±pi/2``, ``a[4] = a[5] = d[5] = 0``
(0-based rows). Derivation, for the row indices of the MDH table:

1. Wrist centre ``c = p06 − d6·z06`` (frames 4, 5, 6 share their origin).
2. The arm lies in the plane of x1 and z0, so ``theta1 = atan2(cy, cx)`` or that ``+ pi``
   (shoulder branch).
3. In frame 1' (after ``RotX(alpha1)·TransX(a1)``) the wrist centre is
   ``Rot(theta2)·[(a2, 0) + Rot(theta3)·(a3, −s3·d4)]`` with ``s3 = sign(alpha3)``. Its length
   gives ``rho·cos(theta3 − phi) = K`` (``rho = |(a3, s3·d4)|``, ``phi = atan2(s3·d4, a3)``,
   ``K = (|c'|² − a2² − rho²)/(2·a2)``): two elbow branches; then ``theta2`` from the angle of c'.
4. ``W = (R03·RotX(alpha3))ᵀ·R06 = Rz(θ4)·RotX(alpha4)·Rz(θ5)·RotX(alpha5)·Rz(θ6)``; with
   ``s4, s5`` the signs of alpha4, alpha5: ``W13 = s5·sinθ5·cosθ4``, ``W23 = s5·sinθ5·sinθ4``,
   ``W33 = −s4·s5·cosθ5``, ``W31 = s4·sinθ5·cosθ6``, ``W32 = −s4·sinθ5·sinθ6`` (wrist flip:
   the sign of sinθ5). At ``sinθ5 = 0`` only θ4 + θ6 is defined: θ4 is kept from a hint.

Plain Python floats are used throughout: for a 6-joint chain they are several times faster than
numpy's small-matrix calls (see ``tools/bench_kinematics.py``).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Sequence

import numpy as np

from controller.robot import Robot
from controller.errors import UserError

TWO_PI = 2.0 * math.pi
#: |sin(theta5)| below which the wrist is reported singular (rad-ish; ~0.06 deg)
WRIST_SINGULAR_TOL = 1e-3
#: wrist-centre distance from the axis of joint 1 below which the shoulder is singular (m)
SHOULDER_SINGULAR_TOL = 1e-6
#: |cos| margin of the elbow below which the arm counts as stretched (singular)
ELBOW_SINGULAR_TOL = 1e-9
# below this |sin(theta5)| the closed form is numerically meaningless: use the degenerate form
_WRIST_DEGENERATE = 1e-10
# below this elbow half-angle (rad) the two elbow branches coincide: keep one
_ELBOW_DEGENERATE = 1e-10


class KinematicsError(UserError):
    """The robot's geometry does not suit the closed-form IK."""


class IkStatus(enum.Enum):
    OK = "ok"
    UNREACHABLE = "unreachable"
    OUT_OF_LIMITS = "out of limits"
    SINGULAR = "singular"


@dataclass(frozen=True, eq=False)
class IkResult:
    """Result of :func:`ik`: joint angles (rad) and a status; never an exception in the loop.

    ``q`` is usable in every case: the chosen solution (OK, SINGULAR), the nearest solution
    ignoring limits (OUT_OF_LIMITS), or ``q_near`` unchanged (UNREACHABLE).
    """

    q: np.ndarray
    status: IkStatus
    n_solutions: int
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status is IkStatus.OK


# ---------------------------------------------------------------------------- the chain
@dataclass(frozen=True)
class _Chain:
    links: tuple[tuple[float, float, float, float, float], ...]  # (a, ca, sa, d, offset)
    base: tuple[float, ...]  # 12 floats: R row-major then p
    tool: tuple[float, ...]
    base_inv: tuple[float, ...] | None  # None where the transform is the identity
    tool_inv: tuple[float, ...] | None
    limits: tuple[tuple[float, float], ...]  # joint limits as floats (numpy indexing is slow)


def _rt(t: np.ndarray) -> tuple[float, ...]:
    r = [float(x) for x in t[:3, :3].ravel()]
    return tuple(r + [float(x) for x in t[:3, 3]])


@lru_cache(maxsize=64)
def _chain(robot: Robot) -> _Chain:
    links = []
    for a, alpha, d, off in robot.mdh:
        ca, sa = math.cos(alpha), math.sin(alpha)
        # snap exact right angles so that cos(pi/2) is 0.0, not 6e-17
        ca = 0.0 if abs(ca) < 1e-15 else ca
        sa = 0.0 if abs(sa) < 1e-15 else sa
        links.append((float(a), ca, sa, float(d), float(off)))
    base, tool = _rt(robot.base), _rt(robot.tool)
    ident = _rt(np.eye(4))
    return _Chain(tuple(links), base, tool, None if base == ident else _inverse(base),
                  None if tool == ident else _inverse(tool),
                  tuple((float(lo), float(hi)) for lo, hi in robot.joint_limits))


def _compose(r: Sequence[float], s: Sequence[float]) -> tuple[float, ...]:
    """(R1, p1)·(R2, p2) for 12-float rigid transforms (row-major R, then p)."""
    r0, r1, r2, r3, r4, r5, r6, r7, r8, px, py, pz = r
    s0, s1, s2, s3, s4, s5, s6, s7, s8, qx, qy, qz = s
    return (r0 * s0 + r1 * s3 + r2 * s6, r0 * s1 + r1 * s4 + r2 * s7, r0 * s2 + r1 * s5 + r2 * s8,
            r3 * s0 + r4 * s3 + r5 * s6, r3 * s1 + r4 * s4 + r5 * s7, r3 * s2 + r4 * s5 + r5 * s8,
            r6 * s0 + r7 * s3 + r8 * s6, r6 * s1 + r7 * s4 + r8 * s7, r6 * s2 + r7 * s5 + r8 * s8,
            r0 * qx + r1 * qy + r2 * qz + px, r3 * qx + r4 * qy + r5 * qz + py,
            r6 * qx + r7 * qy + r8 * qz + pz)


def _inverse(r: Sequence[float]) -> tuple[float, ...]:
    r0, r1, r2, r3, r4, r5, r6, r7, r8, px, py, pz = r
    return (r0, r3, r6, r1, r4, r7, r2, r5, r8,
            -(r0 * px + r3 * py + r6 * pz), -(r1 * px + r4 * py + r7 * pz),
            -(r2 * px + r5 * py + r8 * pz))


def _link(lk: tuple[float, float, float, float, float], q: float) -> tuple[float, ...]:
    a, ca, sa, d, off = lk
    th = q + off
    ct, st = math.cos(th), math.sin(th)
    return (ct, -st, 0.0, st * ca, ct * ca, -sa, st * sa, ct * sa, ca, a, -sa * d, ca * d)


def _frames(ch: _Chain, q: Sequence[float]) -> list[tuple[float, ...]]:
    """World transforms of frames 1..6 (12-float form)."""
    out = []
    t = ch.base
    for lk, qi in zip(ch.links, q):
        t = _compose(t, _link(lk, qi))
        out.append(t)
    return out


def _to_matrix(t: Sequence[float]) -> np.ndarray:
    return np.array([[t[0], t[1], t[2], t[9]], [t[3], t[4], t[5], t[10]],
                     [t[6], t[7], t[8], t[11]], [0.0, 0.0, 0.0, 1.0]])


def _from_matrix(m: np.ndarray) -> tuple[float, ...]:
    m = np.asarray(m, dtype=float)
    if m.shape != (4, 4):
        raise ValueError(f"pose must be a 4x4 homogeneous transform, got shape {m.shape}")
    f = m.ravel().tolist()
    return (f[0], f[1], f[2], f[4], f[5], f[6], f[8], f[9], f[10], f[3], f[7], f[11])


def _check_q(q: Sequence[float]) -> list[float]:
    qs = [float(x) for x in q]
    if len(qs) != 6:
        raise ValueError(f"expected 6 joint angles, got {len(qs)}")
    if not all(map(math.isfinite, qs)):
        raise ValueError(f"joint angles must be finite, got {qs}")
    return qs


# ---------------------------------------------------------------------------- public API
def fk(robot: Robot, q: Sequence[float]) -> np.ndarray:
    """World→tool pose (4x4, m) at joint angles ``q`` (rad)."""
    ch = _chain(robot)
    if len(q) != 6:
        _check_q(q)
    r0, r1, r2, r3, r4, r5, r6, r7, r8, px, py, pz = ch.base
    cos, sin = math.cos, math.sin
    # the product written out per link (hot path: ~2x faster than composing 12-tuples)
    for (a, ca, sa, d, off), qi in zip(ch.links, q):
        th = qi + off
        ct, st = cos(th), sin(th)
        # translation of the link: (a, -sa*d, ca*d)
        px, py, pz = (px + r0 * a - r1 * sa * d + r2 * ca * d,
                      py + r3 * a - r4 * sa * d + r5 * ca * d,
                      pz + r6 * a - r7 * sa * d + r8 * ca * d)
        # rotation of the link: columns (ct, st*ca, st*sa), (-st, ct*ca, ct*sa), (0, -sa, ca)
        stca, stsa, ctca, ctsa = st * ca, st * sa, ct * ca, ct * sa
        r0, r1, r2 = r0 * ct + r1 * stca + r2 * stsa, -r0 * st + r1 * ctca + r2 * ctsa, -r1 * sa + r2 * ca
        r3, r4, r5 = r3 * ct + r4 * stca + r5 * stsa, -r3 * st + r4 * ctca + r5 * ctsa, -r4 * sa + r5 * ca
        r6, r7, r8 = r6 * ct + r7 * stca + r8 * stsa, -r6 * st + r7 * ctca + r8 * ctsa, -r7 * sa + r8 * ca
    t = _compose((r0, r1, r2, r3, r4, r5, r6, r7, r8, px, py, pz), ch.tool)
    return np.array((t[0], t[1], t[2], t[9], t[3], t[4], t[5], t[10],
                     t[6], t[7], t[8], t[11], 0.0, 0.0, 0.0, 1.0)).reshape(4, 4)


def jacobian(robot: Robot, q: Sequence[float]) -> np.ndarray:
    """Geometric Jacobian (6x6) of the tool point in the world frame: rows vx, vy, vz, wx, wy, wz."""
    ch = _chain(robot)
    frames = _frames(ch, _check_q(q))
    tool = _compose(frames[-1], ch.tool)
    px, py, pz = tool[9], tool[10], tool[11]
    jac = np.empty((6, 6))
    for i, f in enumerate(frames):
        zx, zy, zz = f[2], f[5], f[8]
        dx, dy, dz = px - f[9], py - f[10], pz - f[11]
        jac[0, i] = zy * dz - zz * dy
        jac[1, i] = zz * dx - zx * dz
        jac[2, i] = zx * dy - zy * dx
        jac[3, i] = zx
        jac[4, i] = zy
        jac[5, i] = zz
    return jac


def _wrap(x: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    y = math.fmod(x + math.pi, TWO_PI)
    if y <= 0.0:
        y += TWO_PI
    return y - math.pi


@lru_cache(maxsize=64)
def _geometry(robot: Robot) -> tuple[float, ...]:
    """Constants of the closed form; raises :class:`KinematicsError` for other geometries."""
    m = robot.mdh
    a, alpha, d = m[:, 0], m[:, 1], m[:, 2]
    half = math.pi / 2

    def is_right(x: float) -> bool:
        return abs(abs(x) - half) < 1e-12

    bad = []
    if abs(a[0]) > 1e-12 or abs(alpha[0]) > 1e-12:
        bad.append("a0 = alpha0 = 0")
    if not is_right(alpha[1]):
        bad.append("alpha1 = ±90°")
    if abs(alpha[2]) > 1e-12 or abs(d[1]) > 1e-12 or abs(d[2]) > 1e-12:
        bad.append("alpha2 = 0 and d2 = d3 = 0")
    if not (is_right(alpha[3]) and is_right(alpha[4]) and is_right(alpha[5])):
        bad.append("alpha3, alpha4, alpha5 = ±90°")
    if abs(a[4]) > 1e-12 or abs(a[5]) > 1e-12 or abs(d[4]) > 1e-12:
        bad.append("a4 = a5 = d5 = 0 (spherical wrist)")
    if abs(a[2]) < 1e-9:
        bad.append("a2 != 0")
    if bad:
        raise KinematicsError(f"{robot.source}: closed-form IK needs " + ", ".join(bad))
    s1, s3 = math.copysign(1.0, alpha[1]), math.copysign(1.0, alpha[3])
    s4, s5 = math.copysign(1.0, alpha[4]), math.copysign(1.0, alpha[5])
    a1, a2, a3, d1, d4, d6 = a[1], a[2], a[3], d[0], d[3], d[5]
    rho = math.hypot(a3, d4)
    phi = math.atan2(s3 * d4, a3)
    return (s1, s3, s4, s5, a1, a2, a3, d1, d4, d6, rho, phi)


def _rz_rx(c: float, s: float, sa: float) -> tuple[float, ...]:
    """Rotation Rz(theta)·RotX(±pi/2) (sa = ±1), 9 floats row-major."""
    # Rz = [[c,-s,0],[s,c,0],[0,0,1]]; RotX(sa·pi/2) = [[1,0,0],[0,0,-sa],[0,sa,0]]
    return (c, 0.0, s * sa, s, 0.0, -c * sa, 0.0, sa, 0.0)


def _mul3(r: Sequence[float], s: Sequence[float]) -> tuple[float, ...]:
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = r
    s0, s1, s2, s3, s4, s5, s6, s7, s8 = s
    return (r0 * s0 + r1 * s3 + r2 * s6, r0 * s1 + r1 * s4 + r2 * s7, r0 * s2 + r1 * s5 + r2 * s8,
            r3 * s0 + r4 * s3 + r5 * s6, r3 * s1 + r4 * s4 + r5 * s7, r3 * s2 + r4 * s5 + r5 * s8,
            r6 * s0 + r7 * s3 + r8 * s6, r6 * s1 + r7 * s4 + r8 * s7, r6 * s2 + r7 * s5 + r8 * s8)


def _mul3t(r: Sequence[float], s: Sequence[float]) -> tuple[float, ...]:
    """rᵀ·s."""
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = r
    return _mul3((r0, r3, r6, r1, r4, r7, r2, r5, r8), s)


def _wrap_near(x: float) -> float:
    """Wrap an angle within (-3·pi, 3·pi) to (-pi, pi] (cheaper than :func:`_wrap`)."""
    if x > math.pi:
        return x - TWO_PI
    if x <= -math.pi:
        return x + TWO_PI
    return x


def _solve(robot: Robot, pose: np.ndarray, hint: Sequence[float]) -> list[tuple[list[float], bool]]:
    """All distinct closed-form solutions as (q list, singular flag); q1 / q4 hints used at
    singularities. Distinct by construction: the branches differ in q1 by pi, in the elbow by
    2·acos(...) > 1e-10 or in the sign of sin(q5) > 1e-10; closer than that, one branch is kept.

    The rotations are written out row by row (see the module docstring for the algebra):
    ``M = (Rz(θ1)·RotX(alpha1))ᵀ·R06`` once per shoulder branch, then per elbow branch
    ``W = RotX(alpha3)ᵀ·Rz(θ2+θ3)ᵀ·M``.
    """
    s1, s3, s4, s5, a1, a2, a3, d1, d4, d6, rho, phi = _geometry(robot)
    ch = _chain(robot)
    o1, o2, o3, o4, o5, o6 = (lk[4] for lk in ch.links)
    t06 = _from_matrix(pose)
    if not all(map(math.isfinite, t06)):
        return []  # NaN / inf: no pose at all, so no solution (ik reports it unreachable)
    if ch.base_inv is not None:
        t06 = _compose(ch.base_inv, t06)
    if ch.tool_inv is not None:
        t06 = _compose(t06, ch.tool_inv)
    r00, r01, r02, r10, r11, r12, r20, r21, r22, tx, ty, tz = t06
    cx = tx - d6 * r02
    cy = ty - d6 * r12
    cz = tz - d6 * r22 - d1
    shoulder_singular = math.hypot(cx, cy) < SHOULDER_SINGULAR_TOL
    th1_a = hint[0] + o1 if shoulder_singular else math.atan2(cy, cx)
    atan2, cos, sin, acos = math.atan2, math.cos, math.sin, math.acos
    PI, TWO_PI = math.pi, 2.0 * math.pi  # locals: the hot loop below reads them often
    two_a2, a2sq_rho2 = 2.0 * a2, a2 * a2 + rho * rho
    sols: list[tuple[list[float], bool]] = []
    for th1 in (th1_a, th1_a + math.pi):
        c1, sn1 = cos(th1), sin(th1)
        u = c1 * cx + sn1 * cy - a1
        w = s1 * cz
        ratio = (u * u + w * w - a2sq_rho2) / two_a2 / rho
        if ratio > 1.0 + 1e-12 or ratio < -1.0 - 1e-12:
            continue
        ratio = max(-1.0, min(1.0, ratio))
        elbow_singular = 1.0 - abs(ratio) < ELBOW_SINGULAR_TOL
        # M rows: M0 = P0, M1 = s1·P2, M2 = −s1·P1 with P = Rz(θ1)ᵀ·R06
        m00, m01, m02 = c1 * r00 + sn1 * r10, c1 * r01 + sn1 * r11, c1 * r02 + sn1 * r12
        p10, p11, p12 = c1 * r10 - sn1 * r00, c1 * r11 - sn1 * r01, c1 * r12 - sn1 * r02
        m10, m11, m12 = s1 * r20, s1 * r21, s1 * r22
        m22 = -s1 * p12
        q1 = _wrap_near(th1 - o1)
        acs = acos(ratio)
        wu = atan2(w, u)
        for th3 in ((phi + acs, phi - acs) if acs > _ELBOW_DEGENERATE else (phi,)):
            c3, sn3 = cos(th3), sin(th3)
            bx = a2 + a3 * c3 + s3 * d4 * sn3
            by = a3 * sn3 - s3 * d4 * c3
            th2 = wu - atan2(by, bx)
            c23, s23 = cos(th2 + th3), sin(th2 + th3)
            # W0 = c23·M0 + s23·M1; W1 = s3·M2; W2 = −s3·(c23·M1 − s23·M0)
            w13 = c23 * m02 + s23 * m12
            w23 = s3 * m22
            w31 = -s3 * (c23 * m10 - s23 * m00)
            w32 = -s3 * (c23 * m11 - s23 * m01)
            w33 = -s3 * (c23 * m12 - s23 * m02)
            c5 = -s4 * s5 * w33
            sn5_abs = math.hypot(w13, w23)
            q2, q3 = _wrap_near(_wrap_near(th2 - o2)), _wrap_near(_wrap_near(th3 - o3))
            if sn5_abs < _WRIST_DEGENERATE:
                sols.append(([q1, q2, q3] + _degenerate_wrist(
                    (c23 * m00 + s23 * m10, c23 * m01 + s23 * m11, w13,
                     -s3 * s1 * p10, -s3 * s1 * p11, w23, w31, w32, w33),
                    c5, hint[3] + o4, (o4, o5, o6), s4, s5), True))
                continue
            singular = shoulder_singular or elbow_singular or sn5_abs < WRIST_SINGULAR_TOL
            for sn5 in (sn5_abs, -sn5_abs):
                # _wrap_near written out (atan2 - offset lies within (-3·pi, 3·pi)): the hot path
                x4 = atan2(s5 * sn5 * w23, s5 * sn5 * w13) - o4
                x5 = atan2(sn5, c5) - o5
                x6 = atan2(-s4 * sn5 * w32, s4 * sn5 * w31) - o6
                sols.append(([q1, q2, q3,
                              x4 - TWO_PI if x4 > PI else (x4 + TWO_PI if x4 <= -PI else x4),
                              x5 - TWO_PI if x5 > PI else (x5 + TWO_PI if x5 <= -PI else x5),
                              x6 - TWO_PI if x6 > PI else (x6 + TWO_PI if x6 <= -PI else x6)], singular))
    return sols


def _degenerate_wrist(wm: Sequence[float], c5: float, th4: float, offs: Sequence[float],
                      s4: float, s5: float) -> list[float]:
    """Wrist at sin(θ5) = 0: θ4 given, θ5 = 0 or pi, θ6 takes the rest of the rotation ``wm``."""
    th5 = 0.0 if c5 > 0 else math.pi
    m45 = _mul3(_rz_rx(math.cos(th4), math.sin(th4), s4), _rz_rx(math.cos(th5), math.sin(th5), s5))
    mm = _mul3t(m45, wm)
    th6 = math.atan2(mm[3], mm[0])
    return [_wrap(th4 - offs[0]), _wrap(th5 - offs[1]), _wrap(th6 - offs[2])]


def ik_all(robot: Robot, pose: np.ndarray) -> list[np.ndarray]:
    """Every distinct closed-form solution (up to 8), angles wrapped to (-pi, pi], limits NOT applied.

    At a wrist singularity q4 = 0 is chosen (and q6 takes the rest); at a shoulder singularity
    q1 = 0. An unreachable pose gives an empty list.
    """
    array = np.array
    return [array(q) for q, _ in _solve(robot, pose, (0.0,) * 6)]


def limits_equivalent(q: Sequence[float], q_near: Sequence[float],
                      lim: np.ndarray | Sequence[tuple[float, float]]) -> list[float] | None:
    """Per joint, the 2·pi-equivalent of q within limits nearest to q_near; None if none is."""
    out = []
    floor = math.floor
    for x, qn, (lo, hi) in zip(q, q_near, lim):
        diff = qn - x
        if diff > math.pi or diff < -math.pi:
            x += TWO_PI * floor((diff + math.pi) / TWO_PI)
        if x < lo - 1e-12 or x > hi + 1e-12:
            # the nearest equivalent is outside: the next ones on either side may be inside
            below, above = x - TWO_PI, x + TWO_PI
            in_b, in_a = below >= lo - 1e-12, above <= hi + 1e-12
            if in_b and (not in_a or qn - below <= above - qn):
                x = below
            elif in_a:
                x = above
            else:
                return None
        out.append(x)
    return out


_NO_LIMITS = ((-math.inf, math.inf),) * 6


def _nearest(sols: list[tuple[list[float], bool]], qn: Sequence[float],
             lim: Sequence[tuple[float, float]]) -> tuple[float, list[float], bool] | None:
    """(squared distance, q, singular) of the solution within ``lim`` nearest to ``qn``."""
    best = None
    for q, sing in sols:
        qq = limits_equivalent(q, qn, lim)
        if qq is None:
            continue
        dist = sum((x - y) ** 2 for x, y in zip(qq, qn))
        if best is None or dist < best[0]:
            best = (dist, qq, sing)
    return best


def ik(robot: Robot, pose: np.ndarray, q_near: Sequence[float]) -> IkResult:
    """The solution within joint limits nearest to ``q_near`` (rad), with a status.

    Joints may take the 2·pi-equivalent nearest ``q_near`` when it lies within limits. At a
    wrist singularity q4 is kept from ``q_near`` and the rest goes into q6. Never raises for an
    unreachable pose (bad arguments — wrong shapes — still raise ``ValueError``).
    """
    qn = _check_q(q_near)
    sols = _solve(robot, pose, qn)
    if not sols:
        return IkResult(np.array(qn), IkStatus.UNREACHABLE, 0, "pose is outside the workspace")
    lim = _chain(robot).limits
    best = _nearest(sols, qn, lim)
    if best is None:
        any_q = _nearest(sols, qn, _NO_LIMITS)
        assert any_q is not None
        return IkResult(np.array(any_q[1]), IkStatus.OUT_OF_LIMITS, len(sols),
                        "no solution within joint limits")
    _, q, sing = best
    if sing:
        return IkResult(np.array(q), IkStatus.SINGULAR, len(sols), "near a singularity")
    return IkResult(np.array(q), IkStatus.OK, len(sols))


# ---------------------------------------------------------------------------- pose helpers
def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation ``Rz(yaw)·Ry(pitch)·Rx(roll)`` (fixed-axis X-Y-Z roll-pitch-yaw, rad)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


def matrix_to_rpy(r: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rpy_to_matrix`: (roll, pitch, yaw) in rad, pitch in [-pi/2, pi/2]."""
    pitch = math.atan2(-r[2, 0], math.hypot(r[0, 0], r[1, 0]))
    if math.hypot(r[0, 0], r[1, 0]) < 1e-12:  # gimbal lock: put everything into roll
        return math.atan2(-r[1, 2], r[1, 1]), pitch, 0.0
    return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])


def pose_from_xyz_rpy(xyz: Sequence[float], rpy: Sequence[float]) -> np.ndarray:
    """4x4 pose from a position (m) and roll-pitch-yaw angles (rad)."""
    t = np.eye(4)
    t[:3, :3] = rpy_to_matrix(*rpy)
    t[:3, 3] = xyz
    return t


def pose_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(position error in m, rotation error angle in rad) between two poses."""
    dp = float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    r = a[:3, :3].T @ b[:3, :3]
    c = max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0))
    # acos is ill-conditioned near 0: use the skew part for small angles
    s = 0.5 * math.sqrt((r[2, 1] - r[1, 2]) ** 2 + (r[0, 2] - r[2, 0]) ** 2 + (r[1, 0] - r[0, 1]) ** 2)
    return dp, math.atan2(s, c)
