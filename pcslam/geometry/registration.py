"""Planar point-to-line registration: Gauss-Newton on distances to locally fitted lines.

The one implementation behind the scan-matching odometry (a scan against KISS-ICP's
local map, :mod:`pcslam.odometry.icp`) and the loop closures of the pose graph (a
submap against another, :mod:`pcslam.mapping.posegraph`). numpy/scipy only.

Each source point, placed by the current pose, is matched to a line fitted to its
nearest target points (the minor axis of their scatter is the normal). Neighbourhoods
that are not line-like (a corner, clutter: minor over major scatter above
``max_flatness``) give no correspondence. Residuals carry no information along a wall,
so along a featureless corridor the solution stays where it started and the Hessian's
inverse says so.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from pcslam.geometry.se2 import compose, relative


def voxel_means(points: np.ndarray, voxel: float) -> np.ndarray:
    """The mean of the points in each cube of side ``voxel`` (m), one row per occupied
    cube, in the order of each cube's first point. ``points`` (n, d) float.

    Keeping one point per cube instead (KISS-ICP's voxel filter, the first in input
    order) selects by the points' noisy positions: a range error that carries a point
    across a cube's face decides whether it is kept, so the kept points' errors have a
    mean that depends on how the wall crosses the grid.
    """
    points = np.asarray(points, dtype=float)
    if len(points) == 0:
        return points.copy()
    key = np.floor(points / voxel).astype(np.int64)
    _, first, inverse, count = np.unique(
        key, axis=0, return_index=True, return_inverse=True, return_counts=True
    )
    inverse = inverse.ravel()
    sums = np.zeros((first.size, points.shape[1]))
    np.add.at(sums, inverse, points)
    order = np.argsort(first)
    return (sums / count[:, None])[order]


def scatter_lines(
    nb: np.ndarray, max_flatness: float, mask: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Lines through neighbourhoods ``nb`` (c, k, 2): centres (c, 2), unit normals (the
    scatter's minor axis, closed form; (c, 2)), whether each is line-like (c,): minor
    over major scatter at most ``max_flatness``, and the minor scatter itself (c,): the
    sum of the points' squared distances from their line, m^2. ``mask`` (c, k) bool,
    optional: only those points of each neighbourhood count."""
    if mask is None:
        centre = nb.mean(axis=1)
        d = nb - centre[:, None, :]
    else:
        count = np.maximum(mask.sum(axis=1), 1)[:, None]
        centre = np.einsum("ck,ckd->cd", mask, nb) / count
        d = np.where(mask[:, :, None], nb - centre[:, None, :], 0.0)
    sxx = np.einsum("mk,mk->m", d[..., 0], d[..., 0])
    syy = np.einsum("mk,mk->m", d[..., 1], d[..., 1])
    sxy = np.einsum("mk,mk->m", d[..., 0], d[..., 1])
    half_tr = 0.5 * (sxx + syy)
    root = np.sqrt(np.maximum(0.25 * (sxx - syy) ** 2 + sxy**2, 0.0))
    phi = 0.5 * np.arctan2(2.0 * sxy, sxx - syy) + 0.5 * np.pi
    minor = half_tr - root
    flat = minor <= max_flatness * (half_tr + root)
    return centre, np.column_stack([np.cos(phi), np.sin(phi)]), flat, minor


def point_to_line_terms(
    source: np.ndarray,
    pose: np.ndarray,
    target: np.ndarray,
    tree: cKDTree,
    *,
    gate: float,
    k: int,
    radius: float,
    max_flatness: float,
    wide_k: int = 0,
    wide_rms: float = 0.0,
    scale: np.ndarray | None = None,
    min_k: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Point-to-line correspondences of ``source`` placed at ``pose``.

    Parameters
    ----------
    source : (n, 2) float, m — points in the moving frame.
    pose : (3,) float — the moving frame in the target's frame.
    target : (m, 2) float, m — the points lines are fitted to; ``tree`` is their k-d tree.
    gate : float, m — the nearest target point and the residual must be within it.
    k : int — target points per line fit.
    radius : float, m — all ``k`` neighbours within it (they may lie beyond ``gate``).
    max_flatness : float — minor over major scatter of a line-like neighbourhood.
    wide_k, wide_rms : int, float m — with ``wide_k > k`` and ``wide_rms > 0``, a line
        is also fitted to the ``wide_k`` nearest points (all within ``radius``); where
        they lie on it within ``wide_rms`` (RMS distance), that line replaces the
        ``k``-point one. A few points' normals scatter by degrees, and along a wall
        that scatter claims information along the wall that no wall gives (on
        corridor_loop the scan matcher was biased along the axis with 6-point fits;
        README); a straight wall is fitted wide, corners and clutter stay narrow.
    scale : (n,) float or None — each source point's noise relative to the others'
        (e.g. growing with its range); its residual and Jacobian row are divided by it,
        so a noisier point weighs less in a solve and in the Hessian. The gates apply
        to the unscaled distances.
    min_k : int or None — where fewer than ``k`` target points lie within ``radius`` (a
        sparse scanner's map: its beams lie far apart at range), the line is fitted to
        those that do, if there are at least ``min_k`` (>= 3); None: ``k`` are needed.

    Returns
    -------
    jac : (c, 3) float — d residual / d body-frame pose perturbation ``(x, y, theta)``.
    resid : (c,) float, m — signed point-to-line distances (all within ``gate``).
    """
    k = min(k, target.shape[0])
    if k < 3:
        return np.zeros((0, 3)), np.zeros(0)
    kq = min(max(k, wide_k), target.shape[0]) if wide_rms > 0.0 else k
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rot = np.array([[c, -s], [s, c]])
    world = source @ rot.T + pose[:2]
    dist, idx = tree.query(world, k=kq, distance_upper_bound=radius)
    least = k if min_k is None else max(3, min(int(min_k), k))
    keep = np.isfinite(dist[:, least - 1]) & (dist[:, 0] < gate)
    if keep.sum() < 3:
        return np.zeros((0, 3)), np.zeros(0)
    idx = idx[keep]
    near = np.isfinite(dist[keep, :k])
    if near.all():
        centre, normal, flat, _ = scatter_lines(target[idx[:, :k]], max_flatness)
    else:
        # A missing neighbour's index is the tree's size: masked out of its line's fit.
        nb = target[np.where(near, idx[:, :k], 0)]
        centre, normal, flat, _ = scatter_lines(nb, max_flatness, near)
    if kq > k:
        full = np.flatnonzero(np.isfinite(dist[keep, -1]))
        if full.size:
            w_centre, w_normal, w_flat, w_minor = scatter_lines(target[idx[full]], max_flatness)
            use = w_flat & (w_minor <= kq * wide_rms * wide_rms)
            rows = full[use]
            centre[rows], normal[rows], flat[rows] = w_centre[use], w_normal[use], True
    resid = np.einsum("md,md->m", world[keep] - centre, normal)
    ok = flat & (np.abs(resid) < gate)
    resid = resid[ok]
    n_body = normal[ok] @ rot  # R^T n, row-wise
    p = source[keep][ok]
    jac = np.column_stack(
        [n_body[:, 0], n_body[:, 1], n_body[:, 1] * p[:, 0] - n_body[:, 0] * p[:, 1]]
    )
    if scale is not None:
        f = 1.0 / np.asarray(scale, dtype=float)[keep][ok]
        jac, resid = jac * f[:, None], resid * f
    return jac, resid


def align_point_to_line(
    source: np.ndarray,
    start: np.ndarray,
    target: np.ndarray,
    tree: cKDTree,
    *,
    gate: float,
    kernel: float,
    iterations: int,
    k: int,
    radius: float,
    max_flatness: float,
    prior_information: np.ndarray,
    prior_variance: float,
    convergence: float,
    wide_k: int = 0,
    wide_rms: float = 0.0,
    scale: np.ndarray | None = None,
) -> np.ndarray:
    """Point-to-line Gauss-Newton from ``start``.

    Residuals are weighted by a Geman-McClure kernel of scale ``kernel`` (as KISS-ICP's).
    A weak prior on the change from ``start`` (``prior_information``, the inverse
    variances of ``(x, y, theta)``, in units of ``prior_variance``, the residual variance)
    keeps the steps bounded in directions no line constrains. ``wide_k``,
    ``wide_rms`` and ``scale``: see :func:`point_to_line_terms`.

    Returns
    -------
    (3,) float — the solved pose of the moving frame in the target's frame.
    """
    pose = np.asarray(start, dtype=float).copy()
    prior = np.asarray(prior_information, dtype=float)
    for _ in range(iterations):
        jac, resid = point_to_line_terms(
            source,
            pose,
            target,
            tree,
            gate=gate,
            k=k,
            radius=radius,
            max_flatness=max_flatness,
            wide_k=wide_k,
            wide_rms=wide_rms,
            scale=scale,
        )
        if resid.size < 3:
            break
        w = (kernel * kernel / (kernel * kernel + resid * resid)) ** 2
        jw = jac * w[:, None]
        # The prior is on the total change from the start, in residual-variance units.
        off = relative(start, pose)
        hess = jw.T @ jac + prior_variance * np.diag(prior)
        grad = jw.T @ resid + prior_variance * prior * off
        step = -np.linalg.solve(hess, grad)
        pose = compose(pose, step)
        if np.all(np.abs(step) < convergence):
            break
    return pose


def residual_covariance(
    jac: np.ndarray, resid: np.ndarray, sigma_floor: float
) -> tuple[np.ndarray | None, float]:
    """Body-frame pose covariance from point-to-line terms at the solution.

    The inverse Gauss-Newton Hessian scaled by the residual variance (at least
    ``sigma_floor`` squared); a direction no line constrains gets a huge variance.

    Returns
    -------
    cov : (3, 3) float, or None with fewer than 3 residuals; rms : float, m
    """
    m = int(resid.size)
    if m < 3:
        return None, float("nan")
    hess = jac.T @ jac
    rms = float(np.sqrt(np.mean(resid**2)))
    var = max(float(resid @ resid) / max(m - 3, 1), sigma_floor**2)
    w, v = np.linalg.eigh(hess)
    w = np.maximum(w, max(float(w[-1]), 1e-12) * 1e-12)
    return var * (v / w) @ v.T, rms
