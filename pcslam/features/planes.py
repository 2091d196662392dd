"""Planes (walls, floor, ceiling) from a window of 3D points, as plane landmarks.

The caller places a window of vertical-scan points by the estimated poses; this module
only sees the point set. A seeded three-point RANSAC (numpy: Open3D's ``segment_plane``
samples on several threads and is not reproducible for a seed) finds the largest plane,
which is refitted by total least squares on its inliers and removed; this repeats on the
rest.
Each plane is classified by its normal (walls vertical, floor and ceiling level) and
oriented toward the side it was seen from.
"""

from __future__ import annotations

import math

import numpy as np

from pcslam.config import PlanesConfig
from pcslam.features.landmarks import LineObservation, PlaneObservation, plane_tangent_basis
from pcslam.geometry import wrap_scalar

__all__ = ["PlaneExtractor", "fit_plane", "segment_planes", "wall_plane_to_line"]


def fit_plane(
    points: np.ndarray, sigma_floor: float = 0.0
) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """Total-least-squares plane through points, with its covariance.

    Parameters
    ----------
    points : (n, 3) float, m — ``n >= 4``.
    sigma_floor : float, m — lower bound on the per-point noise used for the covariance
        (the residual spread is used when larger).

    Returns
    -------
    normal : (3,) float — unit normal (sign arbitrary).
    d : float, m — ``normal . p = d``.
    cov : (3, 3) float — over ``(delta1, delta2, d)`` in ``plane_tangent_basis(normal)``.
    residuals : (n,) float, m — signed distances to the plane.
    """
    centroid = points.mean(axis=0)
    q = points - centroid
    _, _, vt = np.linalg.svd(q, full_matrices=False)
    normal = vt[2]
    d = float(normal @ centroid)
    res = points @ normal - d
    n = points.shape[0]
    s2 = max(float(res @ res) / max(n - 3, 1), sigma_floor * sigma_floor)
    # Linearised model: res_i(delta, dd) = res_i + delta1 e1.p_i + delta2 e2.p_i - dd;
    # Gauss-Markov gives cov = s^2 (A^T A)^-1 with rows A_i = (e1.p_i, e2.p_i, -1).
    t = plane_tangent_basis(normal)
    a = np.column_stack([points @ t[0], points @ t[1], -np.ones(n)])
    cov = s2 * np.linalg.inv(a.T @ a)
    return normal, d, 0.5 * (cov + cov.T), res


def _orient(normal: np.ndarray, d: float, viewpoint: np.ndarray, level: bool) -> bool:
    """Whether ``(normal, d)`` must flip sign for the normal to point toward the viewpoint."""
    side = float(normal @ viewpoint - d)
    if abs(side) < 1e-6:
        # The viewpoint lies on the plane: level planes point up (a floor seen from above
        # is the common case), others keep d >= 0 (normal pointing away from the origin).
        return bool(normal[2] < 0) if level else d < 0
    return side < 0


def _flipped_cov(cov: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """A ``(delta1, delta2, d)`` covariance of ``(-normal, -d)`` re-expressed for ``normal``.

    ``-n0 - (delta1 e1 + delta2 e2)`` is ``n + delta'`` with ``delta' = -T_new T_old^T
    delta`` and ``d' = -d``; the common sign cancels in the covariance.
    """
    m = np.eye(3)
    m[:2, :2] = plane_tangent_basis(normal) @ plane_tangent_basis(-normal).T
    return m @ cov @ m.T


def ransac_plane(
    points: np.ndarray, tolerance: float, iterations: int, rng: np.random.Generator
) -> np.ndarray:
    """Inlier indices of the best three-point plane (RANSAC), vectorised and seeded.

    Open3D's ``segment_plane`` draws its samples on several threads, so the same seed can
    give a different plane from run to run; this one is reproducible, which keeps the
    same config and seed giving the same map.

    Parameters
    ----------
    points : (n, 3) float, m
    tolerance : float, m — inlier distance.
    iterations : int — three-point samples tried.

    Returns
    -------
    (k,) int — indices of the winning plane's inliers.
    """
    n = points.shape[0]
    # Score candidates on a subsample: the winner is then rescored on every point.
    probe = points if n <= 2000 else points[rng.choice(n, 2000, replace=False)]
    best_count, best = -1, None
    for lo in range(0, int(iterations), 100):
        k = min(100, int(iterations) - lo)
        tri = points[rng.integers(0, n, size=(k, 3))]
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        norm = np.linalg.norm(normal, axis=1)
        ok = norm > 1e-9
        if not ok.any():
            continue
        normal = normal[ok] / norm[ok, None]
        d = np.einsum("ij,ij->i", normal, tri[ok, 0])
        counts = (np.abs(probe @ normal.T - d) <= tolerance).sum(axis=0)
        j = int(np.argmax(counts))
        if counts[j] > best_count:
            best_count, best = int(counts[j]), (normal[j], d[j])
    if best is None:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(np.abs(points @ best[0] - best[1]) <= tolerance)


def segment_planes(
    points: np.ndarray,
    *,
    tolerance: float,
    min_points: int,
    max_planes: int,
    iterations: int,
    level_tol_deg: float,
    seed: int | None = None,
    rng: np.random.Generator | None = None,
    viewpoint: np.ndarray | None = None,
    sigma_floor: float = 0.002,
) -> list[PlaneObservation]:
    """Segment planes out of a point set, biggest first (the settings are
    ``experimental.features.planes``': :class:`PlaneExtractor` passes them).

    Parameters
    ----------
    points : (n, 3) float, m — in any frame with z up (world, or a base frame); rows with
        a non-finite coordinate are dropped.
    tolerance : float, m — RANSAC inlier distance.
    min_points : int — fewest inliers of a plane; also stops when fewer points remain.
    max_planes : int — most planes returned.
    seed : int, optional — seeds the RANSAC when ``rng`` is not given.
    rng : numpy Generator, optional — every random draw; with neither, the seed is 0, so
        the result is always reproducible.
    iterations : int — RANSAC iterations per plane.
    level_tol_deg : float, deg — a wall's normal is within this of horizontal, a floor's
        or ceiling's within this of vertical; planes between (ramps, clutter) are removed
        from the set but not returned.
    viewpoint : (3,) float, m, optional — where the points were seen from (e.g. the mean
        sensor position of the window); normals point toward it. Default: the centroid of
        all points, which lies inside a room seen from within.
    sigma_floor : float, m — lower bound of the point noise in the covariances.

    Returns
    -------
    list of PlaneObservation — floor normals point up (+z), ceiling normals down, wall
    normals horizontal toward the viewpoint; ``normal . p = d`` in the frame of ``points``.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if pts.shape[0] < max(min_points, 4):
        return []
    if rng is None:
        rng = np.random.default_rng(0 if seed is None else int(seed))
    vp = pts.mean(axis=0) if viewpoint is None else np.asarray(viewpoint, dtype=float)
    sin_tol = math.sin(math.radians(level_tol_deg))
    cos_tol = math.cos(math.radians(level_tol_deg))
    out: list[PlaneObservation] = []
    rest = pts
    # Slanted planes also cost an iteration, so bound the loop by more than max_planes.
    for _ in range(3 * max_planes):
        if len(out) >= max_planes or rest.shape[0] < max(min_points, 4):
            break
        idx = ransac_plane(rest, tolerance, iterations, rng)
        if idx.size < min_points:
            break
        # Refit by least squares, regather the inliers of the refined plane and refit once
        # more: RANSAC's three-point plane is only as good as its three points.
        normal, d, _, _ = fit_plane(rest[idx])
        mask = np.abs(rest @ normal - d) <= tolerance
        if mask.sum() >= min_points:
            normal, d, cov, _ = fit_plane(rest[mask], sigma_floor)
        else:
            mask = np.zeros(rest.shape[0], dtype=bool)
            mask[idx] = True
            normal, d, cov, _ = fit_plane(rest[mask], sigma_floor)
        n_in = int(mask.sum())
        rest = rest[~mask]
        nz = abs(normal[2])
        level = nz >= cos_tol
        if not level and nz > sin_tol:
            continue
        if _orient(normal, d, vp, level):
            normal, d = -normal, -d
            cov = _flipped_cov(cov, normal)
        if level:
            kind = "floor" if normal[2] > 0 else "ceiling"
        else:
            kind = "wall"
        out.append(PlaneObservation(normal, d, cov, kind, n_in))
    return out


def wall_plane_to_line(plane: PlaneObservation) -> LineObservation:
    """The line where a vertical wall plane cuts the frame's ``z = 0`` plane.

    Parameters
    ----------
    plane : PlaneObservation — a wall (normal within a few degrees of horizontal).

    Returns
    -------
    LineObservation — ``(rho, alpha)`` with ``rho >= 0`` in the frame's x-y plane, the
    covariance propagated to first order from the plane's; ``endpoints`` are the foot of
    the normal from the origin (both rows: a plane carries no extent) and ``n_points`` the
    plane's inliers.
    """
    n = plane.normal
    h = math.hypot(n[0], n[1])
    if h < 1e-6:
        raise ValueError("wall_plane_to_line needs a non-horizontal plane (a wall)")
    rho = plane.d / h
    alpha = math.atan2(n[1], n[0])
    sign = 1.0
    if rho < 0:
        rho, alpha, sign = -rho, alpha + math.pi, -1.0
    alpha = wrap_scalar(alpha)
    # z = 0 cut: (nx, ny) . p = d  =>  rho = d / h, alpha = atan2(ny, nx) (flipped when
    # rho < 0). The normal moves by dn = delta1 e1 + delta2 e2 (first order).
    t = plane.tangents
    # d h / d delta_k = (nx e_kx + ny e_ky) / h;  d alpha / d delta_k = (nx e_ky - ny e_kx) / h^2
    dh = (n[0] * t[:, 0] + n[1] * t[:, 1]) / h
    dalpha = (n[0] * t[:, 1] - n[1] * t[:, 0]) / (h * h)
    j = np.zeros((2, 3))
    j[0, :2] = -sign * plane.d * dh / (h * h)
    j[0, 2] = sign / h
    j[1, :2] = dalpha
    cov = j @ plane.cov @ j.T
    foot = rho * np.array([math.cos(alpha), math.sin(alpha)])
    return LineObservation(rho, alpha, 0.5 * (cov + cov.T), np.vstack([foot, foot]), plane.n_points)


class PlaneExtractor:
    """Plane segmentation with a configuration's settings
    (``experimental.features.planes``); see :func:`segment_planes`."""

    def __init__(self, cfg: PlanesConfig) -> None:
        self.params = dict(
            tolerance=cfg.tolerance,
            min_points=cfg.min_points,
            max_planes=cfg.max_planes,
            iterations=cfg.iterations,
            level_tol_deg=cfg.level_tol_deg,
        )

    def extract(
        self,
        points: np.ndarray,
        rng: np.random.Generator | None = None,
        viewpoint: np.ndarray | None = None,
    ) -> list[PlaneObservation]:
        """Planes of one window of points; see :func:`segment_planes`."""
        return segment_planes(points, rng=rng, viewpoint=viewpoint, **self.params)
