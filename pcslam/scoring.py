"""Point-to-mesh distances by Open3D's ``RaycastingScene``, and the surface scores made of
them.

:mod:`pcslam.evaluation.mesh` holds the scoring itself (what is sampled, the seeded
subsets, accuracy, completeness and F-scores from distances); it imports only numpy and
scipy, so the distance query, which needs Open3D, lives here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pcslam._open3d import open3d
from pcslam.evaluation.mesh import (
    check_mesh,
    check_points,
    cloud_completeness,
    cloud_score_points,
    mesh_score_points,
    surface_scores,
)

__all__ = ["MAX_EDGE", "MeshDistance", "cloud_metrics", "mesh_metrics", "point_mesh_distance"]

#: Longest triangle edge handed to Open3D, m. Its closest-point test runs in float32, and
#: on a long sliver (a world's wall strip, 30 m by 0.2 m) it errs by millimetres; split
#: into pieces of this size (the same surface), the error is the float32 rounding of the
#: coordinates, a few micrometres at building scale.
MAX_EDGE = 1.0


def _split_long_triangles(
    v: np.ndarray, t: np.ndarray, max_edge: float
) -> tuple[np.ndarray, np.ndarray]:
    """The same surface with no edge longer than ``max_edge``: only the triangles that
    have a longer edge are split (a distance needs no shared vertices between the parts)."""
    import trimesh

    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    longest = np.sqrt(
        np.max([((a - b) ** 2).sum(1), ((b - c) ** 2).sum(1), ((c - a) ** 2).sum(1)], axis=0)
    )
    long = longest > max_edge
    if not long.any():
        return v, t
    rounds = math.ceil(math.log2(float(longest.max()) / max_edge)) + 1
    sv, st = trimesh.remesh.subdivide_to_size(v, t[long], max_edge=max_edge, max_iter=rounds)
    return np.vstack([v, sv]), np.vstack([t[~long], st + len(v)])


class MeshDistance:
    """Unsigned distance from points to one triangle mesh (the scene built once).

    Coordinates are taken relative to the mesh's centre before Open3D's float32, so a
    mesh far from the origin loses nothing.

    Parameters
    ----------
    vertices : (v, 3) float, m
    triangles : (t, 3) int
    what : the mesh's name in error messages.
    """

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, what: str = "mesh") -> None:
        v, t = check_mesh(vertices, triangles, what)
        self.centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
        v, t = _split_long_triangles(v - self.centre, t, MAX_EDGE)
        o3d = open3d()
        self._tensor = o3d.core.Tensor.from_numpy
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            self._tensor(np.ascontiguousarray(v, dtype=np.float32)),
            self._tensor(np.ascontiguousarray(t, dtype=np.uint32)),
        )

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(n,) float64, m — distance of each of ``points (n, 3)`` to the surface."""
        p = check_points(points, "query points")
        if len(p) == 0:
            return np.zeros(0)
        q = np.ascontiguousarray(p - self.centre, dtype=np.float32)
        return self._scene.compute_distance(self._tensor(q)).numpy().astype(np.float64)


def point_mesh_distance(
    points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray
) -> np.ndarray:
    """Unsigned distance from each point to a triangle mesh.

    Parameters
    ----------
    points : (n, 3) float, m
    vertices : (v, 3) float, m
    triangles : (t, 3) int

    Returns
    -------
    (n,) float, m
    """
    return MeshDistance(vertices, triangles)(points)


def mesh_metrics(
    rec_vertices: np.ndarray,
    rec_triangles: np.ndarray,
    world_vertices: np.ndarray,
    world_triangles: np.ndarray,
    observed_points: np.ndarray,
    *,
    taus: Sequence[float] = (0.05, 0.10),
    n_samples: int = 200_000,
    observed_voxel: float | None = 0.02,
    seed: int = 0,
) -> dict:
    """Score a reconstructed mesh against the true surface.

    Parameters
    ----------
    rec_vertices : (v, 3) float, m — the reconstruction.
    rec_triangles : (t, 3) int
    world_vertices : (w, 3) float, m — the true (world) mesh.
    world_triangles : (u, 3) int
    observed_points : (k, 3) float, m — the observed true surface: noise-free hits of the
        beams that made the cloud.
    taus : distance thresholds, m.
    n_samples : points sampled on the reconstruction; also the most observed points
        used (a seeded subset after thinning).
    observed_voxel : thin the observed points to one per cube of this side first (m);
        None keeps them all.
    seed : int — for the surface samples and the subset.

    Returns
    -------
    dict — ``accuracy_mean_m``, ``accuracy_median_m``, ``completeness_mean_m``,
    ``completeness_median_m``, ``chamfer_l1_m`` and per threshold (``5cm``, ``10cm``)
    ``precision@…``, ``recall@…`` (= ``completeness@…``) and ``fscore@…``; plus
    ``n_accuracy_samples``, ``n_completeness_samples``
    (:func:`pcslam.evaluation.mesh.surface_scores`).
    """
    check_mesh(rec_vertices, rec_triangles, "reconstruction")
    world = MeshDistance(world_vertices, world_triangles, "world mesh")
    samples, obs = mesh_score_points(
        rec_vertices,
        rec_triangles,
        observed_points,
        n_samples=n_samples,
        observed_voxel=observed_voxel,
        seed=seed,
    )
    acc = world(samples)
    comp = MeshDistance(rec_vertices, rec_triangles, "reconstruction")(obs)
    return surface_scores(acc, comp, taus)


def cloud_metrics(
    points: np.ndarray,
    world_vertices: np.ndarray,
    world_triangles: np.ndarray,
    observed_points: np.ndarray,
    *,
    taus: Sequence[float] = (0.05, 0.10),
    n_samples: int = 200_000,
    voxel: float | None = 0.02,
    seed: int = 0,
) -> dict:
    """Score a registered point cloud the way :func:`mesh_metrics` scores a mesh.

    Accuracy uses the cloud's points (thinned to ``voxel``, then at most ``n_samples``)
    against the world mesh; completeness the observed points against their nearest cloud
    point.

    Parameters
    ----------
    points : (n, 3) float, m — the registered cloud.
    world_vertices, world_triangles : the true mesh.
    observed_points : (k, 3) float, m — noise-free hits of the same beams.
    taus, n_samples, seed : as in :func:`mesh_metrics`.
    voxel : thinning of both point sets, m; None keeps them all.

    Returns
    -------
    dict — the keys of :func:`mesh_metrics`.
    """
    cloud = check_points(points, "points")
    world = MeshDistance(world_vertices, world_triangles, "world mesh")
    samples, obs = cloud_score_points(
        cloud, observed_points, n_samples=n_samples, voxel=voxel, seed=seed
    )
    return surface_scores(world(samples), cloud_completeness(cloud, obs), taus)
