"""Input checks, oriented normals and point spacing shared by the reconstruction methods."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from pcslam._open3d import open3d
from pcslam.meshing._keys import group
from pcslam.meshing.mesh import MeshingError

__all__ = ["as_cloud", "estimate_normals", "mean_spacing", "o3d_cloud", "voxel_thin"]


def as_cloud(points, origins) -> tuple[np.ndarray, np.ndarray]:
    """Validate a registered cloud.

    Parameters
    ----------
    points : (n, 3) float, m — echoes in the world frame.
    origins : (n, 3) float, m — the sensor origin each echo was measured from.

    Returns
    -------
    points, origins : (n, 3) float64 contiguous copies.
    """
    p = np.ascontiguousarray(points, dtype=np.float64)
    o = np.ascontiguousarray(origins, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise MeshingError(f"points must be (n, 3), got shape {p.shape}.")
    if o.shape != p.shape:
        raise MeshingError(
            f"origins must match points: one sensor origin per point, got {o.shape} for "
            f"{p.shape} points."
        )
    if len(p) < 4:
        raise MeshingError(
            f"a surface needs at least 4 points, got {len(p)}; check that the scans were "
            "registered (and not all filtered out)."
        )
    if not (np.isfinite(p).all() and np.isfinite(o).all()):
        raise MeshingError("points and origins must be finite; drop the no-return beams first.")
    return p, o


def o3d_cloud(points: np.ndarray, normals: np.ndarray | None = None):
    """An Open3D ``PointCloud`` of ``points`` (and ``normals``)."""
    o3d = open3d()
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if normals is not None:
        pcd.normals = o3d.utility.Vector3dVector(normals)
    return pcd


def _cell_planes(points: np.ndarray, cell: float, shift: float):
    # Plane fit per grid cell from per-cell moment sums: normal (smallest eigenvector),
    # flatness (smallest eigenvalue over the trace; 0 for a perfect plane) per point.
    ijk = np.floor((points - points.min(axis=0)) / cell + shift).astype(np.int64)
    dims = ijk.max(axis=0) + 1
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    _, inv, count = group(key)
    centre = np.column_stack([np.bincount(inv, points[:, j]) for j in range(3)]) / count[:, None]
    local = points - centre[inv]  # centred per cell: no cancellation in the moments
    cov = np.empty((len(count), 3, 3))
    for a in range(3):
        for b in range(a, 3):
            cov[:, a, b] = cov[:, b, a] = np.bincount(inv, local[:, a] * local[:, b])
    w, vec = np.linalg.eigh(cov)
    flat = w[:, 0] / np.maximum(w.sum(axis=1), 1e-30)
    flat[count < 5] = np.inf  # too few points to say
    return vec[:, :, 0][inv], flat[inv]


def estimate_normals(
    points: np.ndarray,
    origins: np.ndarray,
    *,
    neighbours: int = 20,
    cell: float | None = None,
) -> np.ndarray:
    """Unit normals by local plane fits, turned to face each point's sensor origin.

    A plane fit leaves the sign open; the sensor saw the surface from its origin, so the
    normal is flipped wherever ``dot(n, origin - p) < 0``.

    Two fits: the ``neighbours`` nearest points of each point (Open3D), or, when
    ``cell`` is given, all points of the grid cell a point falls in, on two grids offset
    by half a cell, each point taking the flatter of its two cells (a cell across a
    corner is not flat; the shifted one usually is). The grid fit is a few bincounts and
    one batched 3x3 eigensolve, several times faster than the neighbour search on
    millions of points.

    Parameters
    ----------
    points, origins : (n, 3) float, m
    neighbours : int — points per nearest-neighbour fit.
    cell : float or None, m — grid cell of the grid fit.

    Returns
    -------
    (n, 3) float
    """
    if cell is None:
        o3d = open3d()
        pcd = o3d_cloud(points)
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=int(neighbours)))
        n = np.asarray(pcd.normals).copy()
    else:
        n, flat = _cell_planes(points, cell, 0.0)
        n2, flat2 = _cell_planes(points, cell, 0.5)
        use2 = flat2 < flat
        n[use2] = n2[use2]
        # No cell had enough points: the beam direction is the best guess left.
        lost = ~np.isfinite(np.minimum(flat, flat2))
        if lost.any():
            ray = origins[lost] - points[lost]
            n[lost] = ray / np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-12)
    flip = np.einsum("ij,ij->i", n, origins - points) < 0
    n[flip] *= -1.0
    return n


def mean_spacing(points: np.ndarray, *, sample: int = 100_000, seed: int = 0) -> float:
    """Mean distance from a point to its nearest neighbour, m (on a seeded subset)."""
    tree = cKDTree(points)
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(points), size=min(sample, len(points)), replace=False)
    d, _ = tree.query(points[np.sort(idx)], k=2)
    return float(d[:, 1].mean())


def voxel_thin(points: np.ndarray, voxel: float | None) -> np.ndarray:
    """Indices of one point per cube of side ``voxel`` (m): the first in input order."""
    if voxel is None or voxel <= 0:
        return np.arange(len(points))
    ijk = np.floor((points - points.min(axis=0)) / voxel).astype(np.int64)
    dims = ijk.max(axis=0) + 1
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    _, first = np.unique(key, return_index=True)
    return np.sort(first)
