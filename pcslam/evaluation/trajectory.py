"""Trajectory error: absolute trajectory error (ATE), unaligned or Umeyama-aligned."""

from __future__ import annotations

import numpy as np

from pcslam.geometry.se2 import wrap_angle


def umeyama_2d(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rigid transform (no scale) taking ``src`` points onto ``dst``.

    Parameters
    ----------
    src, dst : (k, 2) float, m — corresponding points.

    Returns
    -------
    R : (2, 2) rotation, t : (2,) translation with ``dst ≈ src @ R.T + t``.
    """
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    cov = (dst - mu_d).T @ (src - mu_s) / len(src)
    u, _, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt))
    rot = u @ np.diag([1.0, d]) @ vt
    return rot, mu_d - rot @ mu_s


def ate(reference: np.ndarray, estimate: np.ndarray, *, align: bool = False) -> dict[str, float]:
    """Absolute trajectory error of planar poses matched one to one.

    Parameters
    ----------
    reference, estimate : (k, 3) float — poses ``(x, y, theta)`` at the same times.
    align : bool — first align the estimate to the reference with an SE(2) Umeyama fit
        (as ``evo_ape -a``); unaligned is the right figure when the start pose is known.

    Returns
    -------
    dict with ``rmse``, ``mean``, ``median``, ``max`` (m) of the position error and
    ``rot_rmse_deg`` of the heading error.
    """
    reference = np.asarray(reference, dtype=float)
    estimate = np.asarray(estimate, dtype=float)
    if reference.shape != estimate.shape or reference.ndim != 2 or reference.shape[1] < 3:
        raise ValueError("reference and estimate must both be (k, 3) with the same k")
    xy = estimate[:, :2]
    th = estimate[:, 2]
    if align:
        rot, t = umeyama_2d(xy, reference[:, :2])
        xy = xy @ rot.T + t
        th = th + np.arctan2(rot[1, 0], rot[0, 0])
    e = np.hypot(*(xy - reference[:, :2]).T)
    dth = wrap_angle(th - reference[:, 2])
    return {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "mean": float(e.mean()),
        "median": float(np.median(e)),
        "max": float(e.max()),
        "rot_rmse_deg": float(np.degrees(np.sqrt(np.mean(dth**2)))),
    }
