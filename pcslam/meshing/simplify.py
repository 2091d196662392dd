"""Quadric decimation of a reconstructed mesh, bounded by the cloud's own scatter about it.

A TSDF surface is as fine as its voxel everywhere: about a million triangles for an
office floor that is mostly planes. Edge collapses (Garland & Heckbert 1997) remove what
a flat wall does not need; how far a collapse may move the surface is taken from the
data, not from a triangle budget: the cloud's points scatter about the mesh fitted
through them with an RMS distance ``sigma`` (range noise plus registration error), and
a move within that scatter is one the points themselves cannot tell from the
unsimplified surface.

The collapses are Fast Quadric Mesh Simplification's (``pyfqmr``) in its fixed-threshold
mode: an edge collapses when its quadric error is below ``epsilon``. The error of a
vertex placed at ``v`` is ``sum_t (n_t . v + d_t)^2`` over the planes of the original
triangles its merged vertices touched (unit normals, unweighted; a triangle counts once
per vertex of it merged), so a sum of squared distances that grows with what was merged.
``epsilon = sigma^2 * N0``, ``N0`` the median number of planes in an edge's first
collapse (the triangles around its two ends): a collapse over ``N >= N0`` planes keeps
its vertex within ``sigma * sqrt(N0 / N) <= sigma`` RMS of the planes it replaces, and
later collapses, over more planes, are held tighter still. Open borders (holes, the
edges of what was seen) are kept as they are.

Open3D's ``simplify_quadric_decimation(maximum_error=...)`` bounds the same kind of sum,
area-weighted (m^4), but collapses one edge at a time from a priority queue: on a
million-triangle floor it took several times as long as a whole meshing stage.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

from pcslam.meshing.cleanup import unique_rows

__all__ = ["cloud_scatter", "first_collapse_planes", "simplify_within_scatter"]

#: The median absolute value of a zero-mean normal variable, in standard deviations.
_MAD_TO_SIGMA = 0.6744897501960817

#: Points beyond this many robust standard deviations from the mesh are not its scatter:
#: echoes where the clean-up took the surface away, stray hits on thin things.
_CLIP_SIGMAS = 3.0

#: pyfqmr keeps the mesh it works on in C++ globals: one simplification at a time.
_FQMR_LOCK = threading.Lock()


def cloud_scatter(
    vertices: np.ndarray,
    triangles: np.ndarray,
    points: np.ndarray,
    reach: float | None,
    *,
    max_points: int = 200_000,
) -> dict[str, Any]:
    """RMS distance of the cloud's points to the mesh fitted through them.

    Only the points within ``reach`` (the reconstruction's voxel) of the mesh were fitted
    through: the others lie where it made no surface (cubes never seen whole, pieces the
    clean-up dropped). Of those, the ones beyond three robust standard deviations (from
    their median distance) are where the surface is wrong rather than the points noisy
    (rounded corners, thin things), and a plain RMS would be theirs; the RMS of the rest
    is the scatter.

    Parameters
    ----------
    vertices : (v, 3) float, m
    triangles : (t, 3) int
    points : (n, 3) float, m — the cloud the mesh was made from.
    reach : m — the reconstruction's voxel; None: every point.
    max_points : an evenly spread subset of at most this many points is used (the RMS of
        200 000 is known to a fraction of a per cent).

    Returns
    -------
    dict — ``rms_m`` (the scatter), ``points`` (used), ``near`` (their fraction within
    ``reach``), ``clipped`` (the fraction of those beyond the clip), ``clip_m``.
    """
    from pcslam.scoring import MeshDistance

    p = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(p) > max_points:
        p = p[np.linspace(0, len(p) - 1, max_points).astype(np.int64)]
    d = MeshDistance(vertices, triangles, "reconstruction")(p)
    near = d if reach is None else d[d <= reach]
    clip = _CLIP_SIGMAS * float(np.median(near)) / _MAD_TO_SIGMA if len(near) else 0.0
    kept = near[near <= clip]
    return {
        "rms_m": float(np.sqrt(np.mean(kept**2))) if len(kept) else 0.0,
        "points": int(len(p)),
        "near": float(len(near) / max(len(d), 1)),
        "clipped": float(1.0 - len(kept) / max(len(near), 1)),
        "clip_m": clip,
    }


def first_collapse_planes(triangles: np.ndarray, n_vertices: int) -> float:
    """Median over the edges of the number of planes in the edge's first collapse.

    Each vertex's quadric starts as the planes of its triangles; an edge's collapse sums
    its two ends', so the count is the two ends' triangle counts added.
    """
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    if not len(t):
        return 0.0
    degree = np.bincount(t.ravel(), minlength=n_vertices)
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    e = e[unique_rows(e)[0]]  # each edge once, however many triangles share it
    return float(np.median(degree[e[:, 0]] + degree[e[:, 1]]))


def simplify_within_scatter(
    vertices: np.ndarray, triangles: np.ndarray, points: np.ndarray, reach: float | None
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Decimate a mesh with no collapse moving it by more than the cloud's scatter.

    Parameters
    ----------
    vertices : (v, 3) float, m
    triangles : (t, 3) int
    points : (n, 3) float, m — the cloud the mesh was made from.
    reach : m — the reconstruction's voxel (:func:`cloud_scatter`).

    Returns
    -------
    vertices : (v', 3) float64
    triangles : (t', 3) int64 — wound as the input (a collapse that would flip a triangle
        is refused); may hold duplicate or over-shared triangles for the clean-up to drop.
    info : dict — ``scatter_rms_m`` (``sigma``), ``first_collapse_planes`` (``N0``),
        ``epsilon`` (``sigma^2 N0``, m^2), ``input_triangles``, the scatter's ``points``
        and its ``near`` and ``clipped`` fractions.
    """
    import pyfqmr

    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    scatter = cloud_scatter(v, t, points, reach)
    planes = first_collapse_planes(t, len(v))
    epsilon = scatter["rms_m"] ** 2 * planes
    info = {
        "scatter_rms_m": scatter["rms_m"],
        "scatter_points": scatter["points"],
        "scatter_near": scatter["near"],
        "scatter_clipped": scatter["clipped"],
        "first_collapse_planes": planes,
        "epsilon": epsilon,
        "input_triangles": int(len(t)),
    }
    if not len(t) or epsilon <= 0.0:
        return v, t, info
    # Relative to the mesh's centre: the quadrics' squares lose nothing far from the origin.
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    with _FQMR_LOCK:
        fqmr = pyfqmr.Simplify()
        fqmr.setMesh(v - centre, t.astype(np.int32))
        fqmr.simplify_mesh_lossless(verbose=False, epsilon=epsilon, preserve_border=True)
        out_v, out_t, _ = fqmr.getMesh()
    return (
        np.asarray(out_v, dtype=np.float64) + centre,
        np.asarray(out_t, dtype=np.int64),
        info,
    )
