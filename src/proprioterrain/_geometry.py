"""Quaternions in one convention, (x, y, z, w) as ROS and the Spot SDK write them.

MuJoCo's (w, x, y, z) order is converted where the simulator reads or writes its state, never here.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["quat_inverse", "quat_matrix", "quat_mul", "quat_rotate", "rotate_inverse", "yaw_quat"]


def quat_mul(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """The Hamilton product ``a ⊗ b`` of two quaternions (rotation ``b`` first, then ``a``)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_inverse(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """The inverse of unit quaternion(s) ``q`` (``(..., 4)``): the conjugate."""
    out: NDArray[np.float64] = np.concatenate([-q[..., :3], q[..., 3:]], axis=-1)
    return out


def quat_rotate(q: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``v`` (``(..., 3)``) rotated by unit quaternion(s) ``q`` (``(..., 4)``, row by row when both are 2-D)."""
    u, w = q[..., :3], q[..., 3:]
    t = 2.0 * np.cross(u, v)
    out: NDArray[np.float64] = v + w * t + np.cross(u, t)
    return out


def rotate_inverse(q: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``v`` (world frame) expressed in the frame whose orientation in the world is ``q`` (normalised first)."""
    return quat_rotate(quat_inverse(q / np.linalg.norm(q, axis=-1, keepdims=True)), v)


def yaw_quat(yaw: float) -> NDArray[np.float64]:
    """The rotation by ``yaw`` radians about z."""
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def quat_matrix(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """The 3×3 rotation matrix of unit quaternion ``q``."""
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
