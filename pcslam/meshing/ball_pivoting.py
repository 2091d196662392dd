"""Ball pivoting (Bernardini et al. 1999) through Open3D.

A ball rolled over the oriented points makes a triangle wherever it rests on three of
them. It interpolates the points (no smoothing, so range noise stays in the surface) and
leaves holes wherever the spacing exceeds the largest ball; the radii are set from the
cloud's mean nearest-neighbour spacing.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pcslam._open3d import open3d
from pcslam.meshing.normals import as_cloud, estimate_normals, mean_spacing, o3d_cloud, voxel_thin

__all__ = ["ball_pivoting"]


def ball_pivoting(
    points: np.ndarray,
    origins: np.ndarray,
    *,
    voxel_size: float | None = 0.04,
    radii_factors: tuple[float, ...] = (1.5, 3.0, 6.0),
    normal_neighbours: int = 20,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Ball-pivoting surface of a registered cloud.

    Parameters
    ----------
    points, origins : (n, 3) float, m
    voxel_size : float or None, m — thin the cloud to one point per cube first (BPA is
        single-threaded and its time grows with the point count); None keeps all.
    radii_factors : ball radii as multiples of the mean nearest-neighbour spacing.
    normal_neighbours : int — points per normal fit.

    Returns
    -------
    vertices : (v, 3) float64, m
    triangles : (t, 3) int64
    info : dict — spacing, radii, points used.
    """
    p, o = as_cloud(points, origins)
    keep = voxel_thin(p, voxel_size)
    p, o = p[keep], o[keep]
    normals = estimate_normals(p, o, neighbours=normal_neighbours)
    spacing = mean_spacing(p)
    radii = [float(f * spacing) for f in radii_factors]
    o3d = open3d()
    mesh = o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(
        o3d_cloud(p, normals), o3d.utility.DoubleVector(radii)
    )
    info = {"points_used": int(len(p)), "spacing_m": spacing, "radii_m": radii}
    return (
        np.asarray(mesh.vertices, dtype=np.float64),
        np.asarray(mesh.triangles, dtype=np.int64),
        info,
    )
