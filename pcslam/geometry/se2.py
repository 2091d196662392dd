"""SE(2) poses as ``(x, y, theta)`` arrays (metres, radians). numpy only.

All functions broadcast over leading dimensions: a pose is ``(..., 3)``.
"""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(a):
    """Wrap angles to (-pi, pi]. The one angle-wrapping helper of pcslam.

    Parameters
    ----------
    a : float or ndarray, rad

    Returns
    -------
    float or ndarray, rad, in (-pi, pi]
    """
    if isinstance(a, float) and math.isfinite(a):
        return wrap_scalar(a)
    w = np.mod(np.asarray(a, dtype=float) + np.pi, 2.0 * np.pi) - np.pi
    # mod maps +pi to -pi; the convention here keeps +pi and excludes -pi.
    w = np.where(w <= -np.pi, w + 2.0 * np.pi, w)
    return float(w) if np.ndim(w) == 0 else w


def wrap_scalar(a: float) -> float:
    """:func:`wrap_angle` for one Python float, for per-step loops (same result)."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w < 0.0:
        w += 2.0 * math.pi
    w -= math.pi
    return w + 2.0 * math.pi if w <= -math.pi else w


def compose(a, b):
    """Return ``a ⊕ b``: pose ``b`` (given in frame ``a``) expressed in a's parent frame.

    Parameters
    ----------
    a, b : (..., 3) float, (m, m, rad)
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.shape == (3,) and b.shape == (3,) and (one := _compose_one(a, b)) is not None:
        return one
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    th = wrap_angle(a[..., 2] + b[..., 2])
    return np.stack([x, y, np.asarray(th)], axis=-1)


def inverse(a):
    """Return ``⊖a``, the inverse pose, shape ``(..., 3)``."""
    a = np.asarray(a, dtype=float)
    if a.shape == (3,) and math.isfinite(a[2]):
        return _inverse_one(a)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -c * a[..., 0] - s * a[..., 1]
    y = s * a[..., 0] - c * a[..., 1]
    return np.stack([x, y, np.asarray(wrap_angle(-a[..., 2]))], axis=-1)


def relative(a, b):
    """Return ``⊖a ⊕ b``: pose ``b`` seen from pose ``a`` (the odometry increment a→b)."""
    return compose(inverse(a), b)


# One pose each: the filter composes a few poses per frame, where numpy's per-call
# overhead is most of the cost. The same operations in the same order as the broadcast
# forms above (and ``wrap_scalar`` is ``wrap_angle``'s float path), so the same bits.
# Non-finite headings take the broadcast forms (math raises where numpy gives nan).


def _compose_one(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    ax, ay, at = a.tolist()
    bx, by, bt = b.tolist()
    th = at + bt
    if not (math.isfinite(at) and math.isfinite(th)):
        return None
    c, s = math.cos(at), math.sin(at)
    return np.array([ax + c * bx - s * by, ay + s * bx + c * by, wrap_scalar(th)])


def _inverse_one(a: np.ndarray) -> np.ndarray:
    ax, ay, at = a.tolist()
    c, s = math.cos(at), math.sin(at)
    return np.array([-c * ax - s * ay, s * ax - c * ay, wrap_scalar(-at)])


def adjoint(pose) -> np.ndarray:
    """``(3, 3)``: the adjoint of ``pose``, to first order ``pose ⊕ delta ⊖ pose =
    adjoint(pose) @ delta`` (a body-frame perturbation of the frame ``pose`` is in,
    seen in the frame it is given in)."""
    x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
    c, s = math.cos(th), math.sin(th)
    return np.array([[c, -s, y], [s, c, -x], [0.0, 0.0, 1.0]])


def relative_jacobians(a, b) -> tuple[np.ndarray, np.ndarray]:
    """``(J_a, J_b)``, each (3, 3): the derivatives of :func:`relative` ``(a, b)`` with
    respect to ``a`` and to ``b`` (perturbations added to the ``(x, y, theta)`` vectors)."""
    ax, ay, at = float(a[0]), float(a[1]), float(a[2])
    c, s = math.cos(at), math.sin(at)
    dx, dy = float(b[0]) - ax, float(b[1]) - ay
    j_b = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    j_a = np.array([[-c, -s, -s * dx + c * dy], [s, -c, -c * dx - s * dy], [0.0, 0.0, -1.0]])
    return j_a, j_b


def transform_points(pose, points):
    """Map 2D points from the frame of ``pose`` into its parent frame.

    Parameters
    ----------
    pose : (3,) float
    points : (n, 2) float, m

    Returns
    -------
    (n, 2) float, m
    """
    pose = np.asarray(pose, dtype=float)
    points = np.asarray(points, dtype=float)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    rot = np.array([[c, -s], [s, c]])
    return points @ rot.T + pose[:2]


def arc(poses: np.ndarray, v: np.ndarray, w: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """Poses after driving ``(v, w)`` for ``tau`` seconds from ``poses`` (exact arcs).

    Parameters
    ----------
    poses : (..., 3) float
    v, w : (...,) float, m/s and rad/s
    tau : (...,) float, s

    Returns
    -------
    (..., 3) float
    """
    half = np.asarray(0.5 * w * tau, dtype=float)
    # sin(h)/h, exact at h = 0 (straight driving); the same formula as the scalar
    # step of simulate.robot's control loop.
    sinc = np.ones_like(half)
    np.divide(np.sin(half), half, out=sinc, where=half != 0.0)
    dist = v * tau * sinc
    mid = poses[..., 2] + half
    return np.stack(
        [
            poses[..., 0] + dist * np.cos(mid),
            poses[..., 1] + dist * np.sin(mid),
            wrap_angle(poses[..., 2] + w * tau),
        ],
        axis=-1,
    )
