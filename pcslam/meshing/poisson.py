"""Screened Poisson reconstruction (Kazhdan & Hoppe 2013) through Open3D.

Poisson fits one closed implicit surface to oriented points, so it also invents surface
where no beam went (doorways, the space above the scanner's reach). Two trims remove that:
vertices whose octree density is in the lowest ``density_quantile`` (the solver had few
samples there), and triangles farther than ``trim_distance`` from any input point.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from pcslam._open3d import open3d
from pcslam.meshing.mesh import MeshingError
from pcslam.meshing.normals import as_cloud, estimate_normals, o3d_cloud

__all__ = ["poisson"]


def poisson(
    points: np.ndarray,
    origins: np.ndarray,
    *,
    voxel_size: float = 0.04,
    depth: int | None = None,
    scale: float = 1.1,
    point_weight: float = 4.0,
    samples_per_node: float = 1.5,
    density_quantile: float = 0.02,
    trim_distance: float | None = None,
    normal_neighbours: int = 20,
    threads: int = 1,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Poisson surface of a registered cloud.

    Parameters
    ----------
    points, origins : (n, 3) float, m — echoes and their sensor origins (normals are
        turned to face the origins).
    voxel_size : float, m — finest octree cell wanted (to within a factor sqrt(2)); sets
        ``depth`` when it is None.
    depth : int or None — octree depth (cells of ``extent * scale / 2**depth``).
    scale, point_weight, samples_per_node : PoissonRecon's parameters (bounding-cube
        scale, screening weight, samples per leaf).
    density_quantile : float in [0, 1) — drop vertices below this quantile of density.
    trim_distance : float or None, m — drop triangles whose centroid is farther than this
        from every input point; None: twice the finest cell.
    normal_neighbours : int — points per normal fit.
    threads : int — PoissonRecon threads (1 keeps runs bit-identical).

    Returns
    -------
    vertices : (v, 3) float64, m
    triangles : (t, 3) int64
    info : dict — depth, cell size, trimmed counts.
    """
    p, o = as_cloud(points, origins)
    if not 0 <= density_quantile < 1:
        raise MeshingError(f"density_quantile must be in [0, 1), got {density_quantile}.")
    extent = float(np.max(p.max(axis=0) - p.min(axis=0))) * scale
    if depth is None:
        # The nearest power of two: the finest cell within a factor sqrt(2) of voxel_size.
        depth = max(1, round(math.log2(max(extent / voxel_size, 2.0))))
    cell = extent / 2**depth
    normals = estimate_normals(p, o, neighbours=normal_neighbours)
    o3d = open3d()
    mesh, densities = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
        o3d_cloud(p, normals),
        depth=int(depth),
        scale=float(scale),
        linear_fit=False,
        n_threads=int(threads),
        samples_per_node=float(samples_per_node),
        point_weight=float(point_weight),
    )
    v = np.asarray(mesh.vertices, dtype=np.float64)
    t = np.asarray(mesh.triangles, dtype=np.int64)
    dens = np.asarray(densities, dtype=np.float64)
    info: dict[str, Any] = {"depth": int(depth), "cell_m": cell, "raw_triangles": len(t)}
    keep_v = np.ones(len(v), dtype=bool)
    if density_quantile > 0 and len(dens):
        keep_v = dens >= np.quantile(dens, density_quantile)
    keep_t = keep_v[t].all(axis=1)
    info["density_trimmed"] = int(np.count_nonzero(~keep_t))
    limit = 2.0 * cell if trim_distance is None else float(trim_distance)
    if limit > 0 and keep_t.any():
        centroid = v[t[keep_t]].mean(axis=1)
        d, _ = cKDTree(p).query(centroid, k=1, distance_upper_bound=limit)
        far = np.zeros(len(t), dtype=bool)
        far[np.flatnonzero(keep_t)[~np.isfinite(d)]] = True
        info["distance_trimmed"] = int(np.count_nonzero(far))
        keep_t &= ~far
    info["trim_distance_m"] = limit
    return v, t[keep_t], info
