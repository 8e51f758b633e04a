"""The robot's frames for a 3D panel: one transform per joint frame from the robot file's
modified DH table (world → base → link1 … link6 → tool), as a quaternion and a translation (m)."""

from __future__ import annotations

import math

import numpy as np

from controller.robot import Robot

FRAMES = ("base",) + tuple(f"link{i}" for i in range(1, 7)) + ("tool",)


def mdh_link(a: float, alpha: float, d: float, theta: float) -> np.ndarray:
    """Modified DH link transform Rx(alpha)·Tx(a)·Rz(theta)·Tz(d) (m, rad)."""
    ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
    return np.array([[ct, -st, 0.0, a],
                     [st * ca, ct * ca, -sa, -sa * d],
                     [st * sa, ct * sa, ca, ca * d],
                     [0.0, 0.0, 0.0, 1.0]])


def quaternion(r: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        return ((r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s)
    i = int(np.argmax([r[0, 0], r[1, 1], r[2, 2]]))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * math.sqrt(max(1.0 + r[i, i] - r[j, j] - r[k, k], 1e-300))
    q = [0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (r[j, i] + r[i, j]) / s
    q[k] = (r[k, i] + r[i, k]) / s
    w = (r[k, j] - r[j, k]) / s
    return q[0], q[1], q[2], w


def link_transforms(robot: Robot, q: np.ndarray) -> list[tuple[str, str, np.ndarray]]:
    """(parent, child, 4x4 parent→child) for every frame at joint angles ``q`` (rad)."""
    out = [("world", "base", np.asarray(robot.base, dtype=float))]
    parent = "base"
    for i, (a, alpha, d, off) in enumerate(robot.mdh):
        child = f"link{i + 1}"
        out.append((parent, child, mdh_link(float(a), float(alpha), float(d), float(q[i]) + float(off))))
        parent = child
    out.append((parent, "tool", np.asarray(robot.tool, dtype=float)))
    return out


def link_points(robot: Robot, q: np.ndarray) -> np.ndarray:
    """World positions (m) of the frame origins world, base, link1 … link6, tool at ``q``:
    the arm drawn as a line through them (its simple link geometry)."""
    t = np.eye(4)
    pts = [t[:3, 3].copy()]
    for _parent, _child, m in link_transforms(robot, q):
        t = t @ m
        pts.append(t[:3, 3].copy())
    return np.array(pts)
