"""Fusion of two estimates of one odometry increment: the wheels' and the scan matcher's.

Both increments are the base's motion since the previous scan, expressed in the previous
base frame, each with its covariance in that frame; they are independent measurements of
the same quantity (the scan matcher's initial guess is the wheel increment, but along
directions the scans do not constrain its solution stays there and its covariance is
large, so the wheels' information is not counted twice).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pcslam.geometry.se2 import wrap_scalar


class FusedIncrement(NamedTuple):
    """The information-weighted average of two increments.

    Attributes
    ----------
    delta : (3,) float — ``(dx, dy, dtheta)`` (m, m, rad), previous base frame.
    cov : (3, 3) float — its covariance, ``(Q_a^-1 + Q_b^-1)^-1``.
    weight : (3,) float — the weight of ``b`` per axis, the diagonal of ``cov Q_b^-1``
        (0: ``a`` alone, 1: ``b`` alone).
    d2 : float — ``(b - a)ᵀ (Q_a + Q_b)^-1 (b - a)``, chi-square with 3 DoF when the two
        agree within their covariances.
    """

    delta: np.ndarray
    cov: np.ndarray
    weight: np.ndarray
    d2: float


def fuse_increments(a, cov_a, b, cov_b) -> FusedIncrement:
    """Information-weighted average of increments ``a`` and ``b`` (angles wrapped).

    ``cov = (Q_a^-1 + Q_b^-1)^-1`` and ``delta = a + cov Q_b^-1 (b - a)``, which equals
    ``cov (Q_a^-1 a + Q_b^-1 b)`` but stays right when the two angles straddle ±pi.

    Parameters
    ----------
    a, b : (3,) float — increments (m, m, rad) in the same frame.
    cov_a, cov_b : (3, 3) float — their covariances, symmetric positive definite.

    Returns
    -------
    FusedIncrement
    """
    a = np.asarray(a, dtype=float).reshape(3)
    b = np.asarray(b, dtype=float).reshape(3)
    cov_a = np.asarray(cov_a, dtype=float)
    cov_b = np.asarray(cov_b, dtype=float)
    d = b - a
    d[2] = wrap_scalar(float(d[2]))
    w_a = np.linalg.inv(cov_a)
    w_b = np.linalg.inv(cov_b)
    cov = np.linalg.inv(w_a + w_b)
    cov = 0.5 * (cov + cov.T)
    delta = a + cov @ (w_b @ d)
    delta[2] = wrap_scalar(float(delta[2]))
    weight = np.clip(np.diag(cov @ w_b), 0.0, 1.0)
    d2 = float(d @ np.linalg.solve(cov_a + cov_b, d))
    return FusedIncrement(delta, cov, weight, d2)
