"""Surface scores: exact point-to-mesh distance, surface sampling, accuracy / completeness /
Chamfer-L1 / precision, recall and F-score at distance thresholds.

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

import math
from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from pcslam import PcslamError

__all__ = [
    "TriangleIndex",
    "closest_point_on_triangles",
    "cloud_metrics",
    "mesh_metrics",
    "point_mesh_distance",
    "sample_surface",
    "thin_points",
    "triangle_areas",
]

#: Candidate point-triangle pairs evaluated per batch (memory: ~40 floats each).
_PAIRS_PER_BATCH = 1 << 21
#: Meshes of at most this many triangles are searched by cells of the query points
#: (the office world: 1.7k, 8x faster than the groups; the mine's 47k are best left to
#: the groups); a chunk whose cells would pair up more than _CELL_MAX_PAIRS candidates
#: at one level goes to the groups too.
_CELL_SEARCH_TRIANGLES = 5_000
_CELL_MAX_PAIRS = 1 << 23
#: Levels of the query-point octree (each halves the cell) and the candidate count at
#: which a cell solves its points.
_CELL_LEVELS = 12
_CELL_LEAF = 8


def _tree(points: np.ndarray) -> cKDTree:
    """A k-d tree built for a few queries: sliding-midpoint splits without shrinking the
    node boxes build 2.5x faster on millions of points; the answers are the same."""
    return cKDTree(points, balanced_tree=False, compact_nodes=False)


class MeshEvaluationError(PcslamError):
    """A mesh or point set given to the evaluation is unusable."""


def check_mesh(vertices, triangles, what: str) -> tuple[np.ndarray, np.ndarray]:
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
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise MeshEvaluationError(f"{what}: points must be (n, 3), got shape {p.shape}.")
    return p


def _dot(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return np.einsum("ij,ij->i", x, y)


def _closest_on_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    denom = _dot(ab, ab)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(denom > 0, _dot(p - a, ab) / np.where(denom > 0, denom, 1.0), 0.0)
    return a + np.clip(s, 0.0, 1.0)[:, None] * ab


def closest_point_on_triangles(
    p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
) -> np.ndarray:
    """Closest point of triangle ``(a[i], b[i], c[i])`` to ``p[i]``, row by row.

    The query's projection is classified into the Voronoi regions of the triangle's
    vertices, edges and face by the signs of dot products (Ericson, *Real-Time Collision
    Detection*, 2005, section 5.1.5), all rows at once.

    Parameters
    ----------
    p, a, b, c : (m, 3) float, m — query points and triangle corners.

    Returns
    -------
    (m, 3) float, m — closest points. Degenerate (zero-area) triangles are treated as
    their three edges.
    """
    ab, ac = b - a, c - a
    ap, bp, cp = p - a, p - b, p - c
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    with np.errstate(invalid="ignore", divide="ignore"):
        denom = va + vb + vc
        v = vb / denom
        w = vc / denom
        out = a + ab * v[:, None] + ac * w[:, None]  # face region
        # Later assignments win, so the regions go in reverse order of precedence.
        e = d4 - d3
        f = d5 - d6
        sel = (va <= 0) & (e >= 0) & (f >= 0)  # edge bc
        t = e[sel] / (e[sel] + f[sel])
        out[sel] = b[sel] + (c[sel] - b[sel]) * t[:, None]
        sel = (vb <= 0) & (d2 >= 0) & (d6 <= 0)  # edge ac
        t = d2[sel] / (d2[sel] - d6[sel])
        out[sel] = a[sel] + ac[sel] * t[:, None]
        sel = (d6 >= 0) & (d5 <= d6)  # vertex c
        out[sel] = c[sel]
        sel = (vc <= 0) & (d1 >= 0) & (d3 <= 0)  # edge ab
        t = d1[sel] / (d1[sel] - d3[sel])
        out[sel] = a[sel] + ab[sel] * t[:, None]
        sel = (d3 >= 0) & (d4 <= d3)  # vertex b
        out[sel] = b[sel]
        sel = (d1 <= 0) & (d2 <= 0)  # vertex a
        out[sel] = a[sel]

    bad = ~np.isfinite(out).all(axis=1)
    if bad.any():
        # A sliver with no area: the closest of its three edges.
        pb, ab_, bb, cb = p[bad], a[bad], b[bad], c[bad]
        cands = np.stack(
            [
                _closest_on_segment(pb, ab_, bb),
                _closest_on_segment(pb, bb, cb),
                _closest_on_segment(pb, cb, ab_),
            ]
        )
        d = ((cands - pb[None]) ** 2).sum(axis=2)
        out[bad] = cands[np.argmin(d, axis=0), np.arange(len(pb))]
    return out


class TriangleIndex:
    """A spatial index over a triangle mesh for exact closest-point queries.

    Triangles are grouped by their bounding radius ``r`` (centroid to farthest corner),
    one k-d tree of centroids per group with ``r`` within a factor of two. A triangle
    whose centroid is ``s`` away from a query is at least ``s - r_max(group)`` away, so
    the nearest few centroids of every group bound the answer; the queries whose bound
    is not yet tight ask for more neighbours. Large floor/wall triangles and small
    reconstructed ones are therefore both cheap, and the answer is exact.

    Parameters
    ----------
    vertices : (v, 3) float, m
    triangles : (t, 3) int
    """

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray) -> None:
        v, t = check_mesh(vertices, triangles, "mesh")
        self.vertices, self.triangles = v, t
        self._a, self._b, self._c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
        centroids = (self._a + self._b + self._c) / 3.0
        radius = np.sqrt(
            np.max(
                [((x - centroids) ** 2).sum(axis=1) for x in (self._a, self._b, self._c)],
                axis=0,
            )
        )
        self._radius = radius
        floor = max(float(radius.max()) * 1e-6, 1e-12)
        level = np.floor(np.log2(np.maximum(radius, floor) / floor)).astype(np.int64)
        self._centroids = centroids
        self._level = level
        # Small meshes (a world of walls and floors: few, large triangles) are searched
        # by cells of query points (see _query_cells); big ones by the groups, built on
        # first use.
        self._groups: list[tuple[cKDTree, np.ndarray, float]] = []
        self._use_cells = len(t) <= _CELL_SEARCH_TRIANGLES
        if not self._use_cells:
            self._build_groups()

    def _build_groups(self) -> None:
        if self._groups:
            return
        level, radius, centroids = self._level, self._radius, self._centroids
        # A group of few triangles costs a tree query per chunk all the same: fold groups
        # smaller than a share of the mesh into the next larger radius (its bound holds,
        # being the larger).
        levels = np.unique(level)
        minimum = max(1, len(level) // 50)
        kept: list[np.ndarray] = []
        carry = np.zeros(0, dtype=np.int64)
        for i, lv in enumerate(levels):
            ids = np.concatenate([carry, np.flatnonzero(level == lv)])
            if ids.size < minimum and i + 1 < len(levels):
                carry = ids
                continue
            carry = np.zeros(0, dtype=np.int64)
            kept.append(np.sort(ids))
        for ids in kept:
            self._groups.append((_tree(centroids[ids]), ids, float(radius[ids].max())))
        # Biggest groups first: they most often hold the nearest triangle.
        self._groups.sort(key=lambda g: -len(g[1]))

    @property
    def n_triangles(self) -> int:
        return len(self.triangles)

    def _exact(self, q: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cp = closest_point_on_triangles(q, self._a[tri], self._b[tri], self._c[tri])
        return np.sqrt(((cp - q) ** 2).sum(axis=1)), cp

    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact closest points on the mesh.

        Parameters
        ----------
        points : (n, 3) float, m

        Returns
        -------
        distance : (n,) float, m
        closest : (n, 3) float, m — the nearest point on the surface.
        triangle : (n,) int64 — the triangle it lies on.
        """
        p = check_points(points, "query")
        n = len(p)
        best = np.full(n, np.inf)
        best_tri = np.zeros(n, dtype=np.int64)
        chunk = max(1024, _PAIRS_PER_BATCH // 16)
        for lo in range(0, n, chunk):
            hi = min(lo + chunk, n)
            found = self._query_cells(p[lo:hi]) if self._use_cells else None
            if found is None:
                self._build_groups()
                found = self._query_chunk(p[lo:hi])
            best[lo:hi], best_tri[lo:hi] = found
        closest = np.empty((n, 3))
        for lo in range(0, n, _PAIRS_PER_BATCH):
            hi = min(lo + _PAIRS_PER_BATCH, n)
            _, closest[lo:hi] = self._exact(p[lo:hi], best_tri[lo:hi])
        return best, closest, best_tri

    def _query_cells(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        # Octree of the query points, coarse to fine. For a cell of centre c and half
        # diagonal r, any point p in it has |d(p, T) - d(c, T)| <= r for every triangle T
        # (distance to a set is 1-Lipschitz), so the nearest triangle of every p in the
        # cell is among those with d(c, T) - r <= min_T d(c, T) + r. Each cell inherits
        # its parent's candidates and prunes them; a cell with few candidates left (or at
        # the finest level) solves its points exactly against them. None when a level
        # would pair up more than _CELL_MAX_PAIRS candidates.
        m = len(q)
        best = np.full(m, np.inf)
        best_tri = np.zeros(m, dtype=np.int64)
        if m == 0:
            return best, best_tri
        lo = q.min(axis=0)
        extent = float((q.max(axis=0) - lo).max())
        size = max(extent, 1e-6) / 2.0
        n_tri = len(self.triangles)
        # Candidates per parent cell, as CSR: one root cell holding every triangle.
        start = np.zeros(1, dtype=np.int64)
        count = np.array([n_tri], dtype=np.int64)
        cand = np.arange(n_tri, dtype=np.int64)
        active = np.arange(m)
        parent = np.zeros(m, dtype=np.int64)
        for level in range(_CELL_LEVELS):
            last = level == _CELL_LEVELS - 1
            ijk = np.floor((q[active] - lo) / size).astype(np.int64)
            dims = ijk.max(axis=0) + 1
            key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
            _, first, inv = np.unique(key, return_index=True, return_inverse=True)
            inv = inv.ravel()
            cell_parent = parent[first]
            centre = lo + (ijk[first] + 0.5) * size
            radius = 0.5 * math.sqrt(3.0) * size
            # Every cell's pairs: its parent's candidates.
            n_cells = len(first)
            cnt = count[cell_parent]
            if int(cnt.sum()) > _CELL_MAX_PAIRS:
                return None
            pair_cell = np.repeat(np.arange(n_cells), cnt)
            offs = np.cumsum(cnt) - cnt
            pos = np.arange(int(cnt.sum())) - np.repeat(offs, cnt)
            pair_tri = cand[np.repeat(start[cell_parent], cnt) + pos]
            d = self._distances(centre, pair_cell, pair_tri)
            upper = np.minimum.reduceat(d, offs) + radius
            keep = d - radius <= upper[pair_cell] * (1.0 + 1e-9) + 1e-12
            pair_cell, pair_tri = pair_cell[keep], pair_tri[keep]
            count = np.bincount(pair_cell, minlength=n_cells)
            start = np.cumsum(count) - count
            cand = pair_tri
            done = count <= _CELL_LEAF
            if last:
                done[:] = True
            solve = done[inv]
            if solve.any():
                rows = active[solve]
                cells = inv[solve]
                c = count[cells]
                pair_row = np.repeat(np.arange(rows.size), c)
                offs_r = np.cumsum(c) - c
                pos = np.arange(int(c.sum())) - np.repeat(offs_r, c)
                tri = cand[np.repeat(start[cells], c) + pos]
                dd = self._distances(q[rows], pair_row, tri)
                dmin = np.minimum.reduceat(dd, offs_r)
                # The first candidate (lowest triangle index) at the minimum.
                at = np.flatnonzero(dd == dmin[pair_row])
                head = np.ones(at.size, dtype=bool)
                head[1:] = pair_row[at[1:]] != pair_row[at[:-1]]
                best[rows] = dmin
                best_tri[rows] = tri[at[head]]
            active, parent = active[~solve], inv[~solve]
            if active.size == 0:
                break
            size *= 0.5
        return best, best_tri

    def _distances(self, x: np.ndarray, row: np.ndarray, tri: np.ndarray) -> np.ndarray:
        """Exact distance of ``x[row[i]]`` to triangle ``tri[i]``, in batches."""
        out = np.empty(row.size)
        for lo in range(0, row.size, _PAIRS_PER_BATCH):
            sl = slice(lo, lo + _PAIRS_PER_BATCH)
            out[sl] = self._exact(x[row[sl]], tri[sl])[0]
        return out

    def _consider(self, q, rows, tri, lower, best, best_tri) -> None:
        # rows: (m,) query rows; tri: (m, k) candidate triangles of each; lower: (m, k)
        # lower bounds on their distances. Only pairs that could beat the best are solved.
        m, k = tri.shape
        sel = lower < best[rows][:, None]
        if not sel.any():
            return
        r_i, c_i = np.nonzero(sel)
        d = np.full((m, k), np.inf)
        d[r_i, c_i], _ = self._exact(q[rows[r_i]], tri[r_i, c_i])
        j = np.argmin(d, axis=1)
        dj = d[np.arange(m), j]
        better = dj < best[rows]
        best[rows[better]] = dj[better]
        best_tri[rows[better]] = tri[better, j[better]]

    def _query_chunk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = len(q)
        best = np.full(m, np.inf)
        best_tri = np.zeros(m, dtype=np.int64)
        everyone = np.arange(m)
        # A first upper bound from the nearest centroid of each smaller group, so that the
        # big group's candidates can be pruned against it.
        for tree, ids, _ in self._groups[1:]:
            _, i = tree.query(q, k=1)
            tri = ids[i][:, None]
            self._consider(q, everyone, tri, np.full(tri.shape, -np.inf), best, best_tri)
        for tree, ids, r in self._groups:
            ng = len(ids)
            rows = everyone
            k = min(8, ng)
            while rows.size:
                dk, ik = tree.query(q[rows], k=k)
                if k == 1:
                    dk, ik = dk[:, None], ik[:, None]
                tri = ids[ik]
                step = max(1, _PAIRS_PER_BATCH // k)
                for lo in range(0, rows.size, step):
                    sl = slice(lo, lo + step)
                    lower = dk[sl] - self._radius[tri[sl]]
                    self._consider(q, rows[sl], tri[sl], lower, best, best_tri)
                if k >= ng:
                    break
                # Centroids not returned are at least dk[:, -1] away.
                rows = rows[dk[:, -1] - r < best[rows]]
                k = min(4 * k, ng)
        return best, best_tri


def point_mesh_distance(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray):
    """Exact unsigned distance from each point to a triangle mesh.

    Parameters
    ----------
    points : (n, 3) float, m
    vertices : (v, 3) float, m
    triangles : (t, 3) int

    Returns
    -------
    (n,) float, m
    """
    return TriangleIndex(vertices, triangles).query(points)[0]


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
    ``n_accuracy_samples``, ``n_completeness_samples``.
    """
    rec_v, rec_t = check_mesh(rec_vertices, rec_triangles, "reconstruction")
    world = TriangleIndex(world_vertices, world_triangles)
    obs = thin_points(check_points(observed_points, "observed_points"), observed_voxel)
    if len(obs) == 0:
        raise MeshEvaluationError("observed_points is empty: no surface to be complete about.")
    rng_sample, rng_obs = np.random.default_rng(seed).spawn(2)
    samples = sample_surface(rec_v, rec_t, n_samples, seed=int(rng_sample.integers(2**63)))
    obs = _subsample(obs, n_samples, rng_obs)
    acc = world.query(samples)[0]
    comp = TriangleIndex(rec_v, rec_t).query(obs)[0]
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
    if len(cloud) == 0:
        raise MeshEvaluationError("points is empty: no cloud to score.")
    world = TriangleIndex(world_vertices, world_triangles)
    obs = thin_points(check_points(observed_points, "observed_points"), voxel)
    if len(obs) == 0:
        raise MeshEvaluationError("observed_points is empty: no surface to be complete about.")
    rng_cloud, rng_obs = np.random.default_rng(seed).spawn(2)
    samples = _subsample(thin_points(cloud, voxel), n_samples, rng_cloud)
    obs = _subsample(obs, n_samples, rng_obs)
    acc = world.query(samples)[0]
    comp = _tree(cloud).query(obs, k=1)[0]
    return surface_scores(acc, comp, taus)
