"""Alpha shapes (Edelsbrunner & Mücke 1994) through Open3D.

The boundary of the union of Delaunay simplices whose circumradius is below ``alpha``. On a
noisy laser cloud a wall is a thin slab of points, so the alpha shape tends to wrap both
of its sides; the Delaunay tetrahedralisation also makes it the slowest method per point,
so the cloud is thinned first.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pcslam._open3d import open3d
from pcslam.meshing.normals import as_cloud, mean_spacing, o3d_cloud, voxel_thin

__all__ = ["alpha_shape"]


def alpha_shape(
    points: np.ndarray,
    origins: np.ndarray,
    *,
    voxel_size: float | None = 0.05,
    alpha: float | None = None,
    alpha_factor: float = 2.5,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Alpha-shape surface of a registered cloud.

    Parameters
    ----------
    points, origins : (n, 3) float, m — origins are only used by the clean-up's winding.
    voxel_size : float or None, m — thin the cloud to one point per cube first.
    alpha : float or None, m — the alpha radius; None: ``alpha_factor`` times the mean
        nearest-neighbour spacing of the thinned cloud.
    alpha_factor : float

    Returns
    -------
    vertices : (v, 3) float64, m
    triangles : (t, 3) int64
    info : dict — alpha and points used.
    """
    p, _ = as_cloud(points, origins)
    p = p[voxel_thin(p, voxel_size)]
    a = float(alpha) if alpha is not None else alpha_factor * mean_spacing(p)
    o3d = open3d()
    mesh = o3d.geometry.TriangleMesh.create_from_point_cloud_alpha_shape(o3d_cloud(p), a)
    info = {"points_used": int(len(p)), "alpha_m": a}
    return (
        np.asarray(mesh.vertices, dtype=np.float64),
        np.asarray(mesh.triangles, dtype=np.int64),
        info,
    )
