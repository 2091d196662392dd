"""SE(3) helpers: 4x4 homogeneous matrices and quaternions ``(x, y, z, w)``. numpy only."""

from __future__ import annotations

import numpy as np


def matrix_from_xyz_rpy(xyz, rpy):
    """Homogeneous transform from a translation and roll-pitch-yaw (fixed axes X, Y, Z).

    Parameters
    ----------
    xyz : (3,) float, m
    rpy : (3,) float, rad — ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)`` as in ROS/URDF.

    Returns
    -------
    (4, 4) float
    """
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rot = np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = np.asarray(xyz, dtype=float)
    return m


def quaternion_from_matrix(rot):
    """Unit quaternion ``(x, y, z, w)`` with ``w >= 0`` from a 3x3 rotation matrix."""
    m = np.asarray(rot, dtype=float)
    t = np.trace(m)
    if t > 0.0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = np.array(
            [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
        )
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = np.empty(4)
        q[i] = s / 4
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
        q[3] = (m[k, j] - m[j, k]) / s
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def quaternion_from_yaw(yaw):
    """Quaternion(s) ``(..., 4)`` ``(x, y, z, w)`` of a rotation by ``yaw`` about +z."""
    yaw = np.asarray(yaw, dtype=float)
    half = 0.5 * yaw
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=-1)


def yaw_from_quaternion(q):
    """Yaw (rad) of quaternion(s) ``(..., 4)`` ``(x, y, z, w)``; exact inverse of
    :func:`quaternion_from_yaw` up to rounding."""
    q = np.asarray(q, dtype=float)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def se3_from_pose2(pose, z=0.0):
    """Lift planar pose(s) ``(..., 3)`` to homogeneous matrices ``(..., 4, 4)`` at height z."""
    pose = np.asarray(pose, dtype=float)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    m = np.zeros(pose.shape[:-1] + (4, 4))
    m[..., 0, 0] = c
    m[..., 0, 1] = -s
    m[..., 1, 0] = s
    m[..., 1, 1] = c
    m[..., 2, 2] = 1.0
    m[..., 3, 3] = 1.0
    m[..., 0, 3] = pose[..., 0]
    m[..., 1, 3] = pose[..., 1]
    m[..., 2, 3] = z
    return m
