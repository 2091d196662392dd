"""Surface scores: surface sampling, accuracy / completeness / Chamfer-L1 / precision,
recall and F-score at distance thresholds, from point-to-surface distances computed
elsewhere (:mod:`pcslam.scoring` queries them with Open3D and puts the scores together).

The protocol is the one of the neural and TSDF mapping literature (e.g. the F-score of
Knapitsch et al., Tanks and Temples 2017, as used by iMAP, NICE-SLAM and VoxFusion):

- *accuracy*: distance from points sampled uniformly on the reconstruction to the true
  surface (mean and median), and *precision@tau* the share of them within ``tau``;
- *completeness*: distance from the observed true surface (the noise-free hits of the
  beams, thinned to an even density) to the reconstruction, and *recall@tau* (also called
  completeness ratio) the share within ``tau``;
- *Chamfer-L1*: the mean of the two mean distances; *F@tau* the harmonic mean of
  precision and recall.

Recall is measured against the *observed* surface rather than the whole world mesh: parts
no beam reached cannot be reconstructed, and the world mesh also holds hidden faces (wall
backs, the outside of the shell).

numpy and scipy only.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from pcslam import PcslamError

__all__ = [
    "MeshEvaluationError",
    "check_mesh",
    "check_points",
    "cloud_completeness",
    "cloud_score_points",
    "mesh_score_points",
    "sample_surface",
    "surface_scores",
    "thin_points",
    "triangle_areas",
]


def _tree(points: np.ndarray) -> cKDTree:
    """A k-d tree built for a few queries: sliding-midpoint splits without shrinking the
    node boxes build 2.5x faster on millions of points; the answers are the same."""
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


class MeshEvaluationError(PcslamError):
    """A mesh or point set given to the evaluation is unusable."""


def check_mesh(vertices, triangles, what: str) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (v, 3) float64, triangles (t, 3) int64)``, or a
    :class:`MeshEvaluationError` naming ``what`` and the fault."""
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshEvaluationError(f"{what}: vertices must be (v, 3), got shape {v.shape}.")
    if t.size == 0:
        raise MeshEvaluationError(
            f"{what}: the mesh has no triangles; reconstruct a surface before scoring it."
        )
    if t.ndim != 2 or t.shape[1] != 3 or not np.issubdtype(t.dtype, np.integer):
        raise MeshEvaluationError(
            f"{what}: triangles must be (t, 3) integer indices, got {t.dtype} {t.shape}."
        )
    t = t.astype(np.int64, copy=False)
    if t.min() < 0 or t.max() >= len(v):
        raise MeshEvaluationError(
            f"{what}: triangle indices must lie in [0, {len(v)}); got {t.min()}..{t.max()}."
        )
    return v, t


def check_points(points, what: str) -> np.ndarray:
    """``points`` as ``(n, 3) float64``, or a :class:`MeshEvaluationError`."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise MeshEvaluationError(f"{what}: points must be (n, 3), got shape {p.shape}.")
    return p


def triangle_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(t,) float, m² — area of each triangle."""
    v, t = check_mesh(vertices, triangles, "mesh")
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def sample_surface(
    vertices: np.ndarray, triangles: np.ndarray, n: int, *, seed: int = 0
) -> np.ndarray:
    """Points drawn uniformly by area on a triangle mesh.

    Parameters
    ----------
    vertices : (v, 3) float, m
    triangles : (t, 3) int
    n : int — number of samples.
    seed : int — the draws come from ``numpy.random.default_rng(seed)``.

    Returns
    -------
    (n, 3) float, m
    """
    v, t = check_mesh(vertices, triangles, "mesh")
    area = triangle_areas(v, t)
    total = float(area.sum())
    if not total > 0:
        raise MeshEvaluationError("mesh: all triangles have zero area; nothing to sample.")
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(area) / total
    tri = np.minimum(np.searchsorted(cdf, rng.random(n), side="right"), len(t) - 1)
    uv = rng.random((n, 2))
    flip = uv.sum(axis=1) > 1.0
    uv[flip] = 1.0 - uv[flip]
    a, b, c = v[t[tri, 0]], v[t[tri, 1]], v[t[tri, 2]]
    return a + (b - a) * uv[:, :1] + (c - a) * uv[:, 1:]


def thin_points(points: np.ndarray, voxel: float | None) -> np.ndarray:
    """Keep one point per cube of side ``voxel`` (the first in input order).

    Beams crowd the surface near the robot; thinning to an even density makes a share of
    points a share of surface area.

    Parameters
    ----------
    points : (n, 3) float, m
    voxel : float, m, or None (no thinning).

    Returns
    -------
    (k, 3) float, m — in input order.
    """
    p = check_points(points, "points")
    if voxel is None or voxel <= 0 or len(p) == 0:
        return p
    ijk = np.floor((p - p.min(axis=0)) / voxel).astype(np.int64)
    dims = ijk.max(axis=0) + 1
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    _, first = np.unique(key, return_index=True)
    return p[np.sort(first)]


def _subsample(points: np.ndarray, n: int | None, rng: np.random.Generator) -> np.ndarray:
    if n is None or len(points) <= n:
        return points
    return points[np.sort(rng.choice(len(points), size=n, replace=False))]


def surface_scores(acc: np.ndarray, comp: np.ndarray, taus: Sequence[float]) -> dict:
    """The scores of a surface from its two sets of distances.

    Parameters
    ----------
    acc : (n,) float, m — from points on the reconstruction to the true surface.
    comp : (k,) float, m — from the observed true surface to the reconstruction.
    taus : distance thresholds, m.

    Returns
    -------
    dict — ``accuracy_mean_m``, ``accuracy_median_m``, ``completeness_mean_m``,
    ``completeness_median_m``, ``chamfer_l1_m``, ``n_accuracy_samples``,
    ``n_completeness_samples`` and per threshold (``5cm``, ``10cm``) ``precision@…``,
    ``recall@…`` (= ``completeness@…``) and ``fscore@…``.
    """
    acc, comp = np.asarray(acc, dtype=float), np.asarray(comp, dtype=float)
    out: dict = {
        "accuracy_mean_m": float(acc.mean()),
        "accuracy_median_m": float(np.median(acc)),
        "completeness_mean_m": float(comp.mean()),
        "completeness_median_m": float(np.median(comp)),
        "chamfer_l1_m": float(0.5 * (acc.mean() + comp.mean())),
        "n_accuracy_samples": int(acc.size),
        "n_completeness_samples": int(comp.size),
    }
    for tau in taus:
        key = f"{round(float(tau) * 100):g}cm"
        p = float((acc <= tau).mean())
        r = float((comp <= tau).mean())
        out[f"precision@{key}"] = p
        out[f"recall@{key}"] = r
        out[f"completeness@{key}"] = r
        out[f"fscore@{key}"] = 0.0 if p + r == 0 else 2 * p * r / (p + r)
    return out


def mesh_score_points(
    rec_vertices: np.ndarray,
    rec_triangles: np.ndarray,
    observed_points: np.ndarray,
    *,
    n_samples: int = 200_000,
    observed_voxel: float | None = 0.02,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """The points a mesh is scored by: ``n_samples`` drawn on the reconstruction (their
    distance to the true surface is its accuracy) and the observed true surface, thinned
    to ``observed_voxel`` and at most ``n_samples`` of it (their distance to the
    reconstruction is its completeness). Seeded by ``seed``; see ``pcslam.scoring``."""
    rec_v, rec_t = check_mesh(rec_vertices, rec_triangles, "reconstruction")
    obs = thin_points(check_points(observed_points, "observed_points"), observed_voxel)
    if len(obs) == 0:
        raise MeshEvaluationError("observed_points is empty: no surface to be complete about.")
    rng_sample, rng_obs = np.random.default_rng(seed).spawn(2)
    samples = sample_surface(rec_v, rec_t, n_samples, seed=int(rng_sample.integers(2**63)))
    return samples, _subsample(obs, n_samples, rng_obs)


def cloud_score_points(
    points: np.ndarray,
    observed_points: np.ndarray,
    *,
    n_samples: int = 200_000,
    voxel: float | None = 0.02,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """The points a cloud is scored by: its own, thinned to ``voxel`` and at most
    ``n_samples`` (accuracy), and the observed true surface likewise (completeness)."""
    cloud = check_points(points, "points")
    if len(cloud) == 0:
        raise MeshEvaluationError("points is empty: no cloud to score.")
    obs = thin_points(check_points(observed_points, "observed_points"), voxel)
    if len(obs) == 0:
        raise MeshEvaluationError("observed_points is empty: no surface to be complete about.")
    rng_cloud, rng_obs = np.random.default_rng(seed).spawn(2)
    samples = _subsample(thin_points(cloud, voxel), n_samples, rng_cloud)
    return samples, _subsample(obs, n_samples, rng_obs)


def cloud_completeness(cloud: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """(k,) float, m — distance from each observed point to its nearest cloud point."""
    return _tree(check_points(cloud, "points")).query(check_points(observed, "observed"), k=1)[0]
