"""Input checks, oriented normals and point spacing shared by the reconstruction methods."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from pcslam._open3d import open3d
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


def estimate_normals(
    points: np.ndarray, origins: np.ndarray, *, neighbours: int = 20
) -> np.ndarray:
    """Unit normals by local plane fits, turned to face each point's sensor origin.

    A plane fit leaves the sign open; the sensor saw the surface from its origin, so the
    normal is flipped wherever ``dot(n, origin - p) < 0``.

    Parameters
    ----------
    points, origins : (n, 3) float, m
    neighbours : int — points per plane fit.

    Returns
    -------
    (n, 3) float
    """
    o3d = open3d()
    pcd = o3d_cloud(points)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=int(neighbours)))
    n = np.asarray(pcd.normals).copy()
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
