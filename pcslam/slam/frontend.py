"""The SLAM stage's front end: what a frame gives the filter, from the frames alone."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pcslam.ekf import chi2_gate
from pcslam.geometry.se2 import wrap_scalar
from pcslam.odometry.icp import IcpIncrement

#: Lines seen from closer than this are skipped: at rho ~ 0 (driving through a doorway
#: in the wall's line) the normal's direction is ill-defined.
MIN_LINE_RHO = 0.3


def _inv2(m: np.ndarray) -> np.ndarray:
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    return np.array([[m[1, 1], -m[0, 1]], [-m[1, 0], m[0, 0]]]) / det


def fuse_collinear(lines, gate: float = 0.99) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Fuse the pieces of one wall seen in one scan into one observation.

    RANSAC returns a wall broken by a doorway as several segments of the same line. Fed
    to the filter separately they would each start a landmark — one wall mapped twice.
    Pieces whose ``(rho, alpha)`` agree within the chi-square ``gate`` (2 DoF) are fused
    by their information (they are fits to disjoint readings, so independent).

    Parameters
    ----------
    lines : list of LineObservation (sensor frame).

    Returns
    -------
    list of ``(z (2,), cov (2, 2), extent (2, 2))`` — the extent spans all pieces' ends.
    """
    thr = chi2_gate(gate, 2)
    groups: list[list[int]] = []
    for i, a in enumerate(lines):
        for g in groups:
            b = lines[g[0]]
            r = np.array([a.rho - b.rho, wrap_scalar(a.alpha - b.alpha)])
            if r @ _inv2(a.cov + b.cov) @ r < thr:
                g.append(i)
                break
        else:
            groups.append([i])
    out = []
    for g in groups:
        if len(g) == 1:
            ln = lines[g[0]]
            out.append((ln.z, np.array(ln.cov), np.array(ln.endpoints)))
            continue
        ref = lines[g[0]].alpha
        info = np.zeros((2, 2))
        vec = np.zeros(2)
        for i in g:
            # the same branch of the angle for every piece
            z = np.array([lines[i].rho, ref + wrap_scalar(lines[i].alpha - ref)])
            w = _inv2(lines[i].cov)
            info += w
            vec += w @ z
        cov = _inv2(info)
        z = cov @ vec
        z[1] = wrap_scalar(z[1])
        pts = np.vstack([lines[i].endpoints for i in g])
        t = pts @ np.array([-np.sin(z[1]), np.cos(z[1])])  # position along the line
        out.append((z, 0.5 * (cov + cov.T), pts[[int(np.argmin(t)), int(np.argmax(t))]]))
    return out


@dataclass(frozen=True, eq=False)
class IcpPose:
    """One registration as ``slam.icp_model: pose`` takes it: the scan matcher's
    increment and its pose in its own odometry frame after it."""

    inc: IcpIncrement
    pose: np.ndarray
    #: ``(3, 2)``: the registered pose's share of the deskew's error, per unit error of
    #: the twist (:func:`~pcslam.features.deskew.pose_deskew_jacobian`, base frame);
    #: None without :class:`DeskewTwist`.
    deskew: np.ndarray | None = None
