"""Mesh clean-up: degenerate and duplicate triangles, loose vertices, small detached pieces,
over-shared edges, and an orientation that faces the sensor.

Everything here is plain numpy/scipy on ``(vertices, triangles)`` arrays so it behaves the
same for every reconstruction method, and the same input always gives the same output.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

__all__ = [
    "clean_mesh",
    "component_labels",
    "edge_report",
    "face_normals",
    "merge_vertices",
    "orient_towards_origins",
    "remove_degenerate_triangles",
    "remove_duplicate_triangles",
    "remove_non_manifold_edges",
    "remove_small_components",
    "remove_unreferenced_vertices",
    "vertex_normals",
]


def unique_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First occurrence and inverse of each distinct row of an integer ``(m, k)`` array.

    ``np.unique(axis=0)`` compares rows as structured records, which is slow; a lexsort
    and a comparison of neighbours gives the same answer much faster.

    Returns
    -------
    first : (u,) int — index of the first occurrence of each distinct row, sorted by row.
    inverse : (m,) int — the distinct row each row is.
    """
    m = len(rows)
    if m == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    lo = rows.min(axis=0)
    span = (rows.max(axis=0) - lo + 1).astype(object)  # Python ints: no overflow
    if np.prod(span) < 2**62:
        # The rows fit one int64 key (mixed radix): one argsort instead of a lexsort.
        key = np.zeros(m, dtype=np.int64)
        for j in range(rows.shape[1]):
            key = key * int(span[j]) + (rows[:, j] - lo[j])
        _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
        return first, inverse.ravel()
    # Stable sort on the columns (last key first) plus the index: ties keep input order.
    order = np.lexsort((np.arange(m),) + tuple(rows[:, j] for j in reversed(range(rows.shape[1]))))
    s = rows[order]
    new = np.ones(m, dtype=bool)
    new[1:] = np.any(s[1:] != s[:-1], axis=1)
    group = np.cumsum(new) - 1
    inverse = np.empty(m, dtype=np.int64)
    inverse[order] = group
    return order[new], inverse


def face_normals(vertices: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals and areas of the triangles.

    Returns
    -------
    normals : (t, 3) float — zero for a degenerate triangle.
    areas : (t,) float, m²
    """
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    unit = np.divide(n, norm[:, None], out=np.zeros_like(n), where=norm[:, None] > 0)
    return unit, 0.5 * norm


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(v, 3) float — area-weighted unit vertex normals (zero at a loose vertex)."""
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    n = np.cross(b - a, c - a)  # length = twice the area: area weighting for free
    acc = np.zeros_like(vertices, dtype=float)
    for i in range(3):
        for axis in range(3):
            acc[:, axis] += np.bincount(triangles[:, i], n[:, axis], minlength=len(vertices))
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.divide(acc, norm, out=np.zeros_like(acc), where=norm > 0)


def remove_degenerate_triangles(
    vertices: np.ndarray, triangles: np.ndarray, *, min_area: float = 0.0
) -> np.ndarray:
    """Triangles without a repeated vertex and with area above ``min_area`` (m²)."""
    t = triangles
    distinct = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])
    _, area = face_normals(vertices, t)
    return t[distinct & (area > min_area)]


def remove_duplicate_triangles(triangles: np.ndarray) -> np.ndarray:
    """Drop triangles on the same three vertices as an earlier one (either winding)."""
    if not len(triangles):
        return triangles
    first, _ = unique_rows(np.sort(triangles, axis=1))
    return triangles[np.sort(first)]


def remove_unreferenced_vertices(
    vertices: np.ndarray, triangles: np.ndarray, *extra: np.ndarray
) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Drop vertices no triangle uses; per-vertex arrays in ``extra`` follow along.

    Returns
    -------
    vertices, triangles, [extra arrays]
    """
    used = np.zeros(len(vertices), dtype=bool)
    used[triangles.ravel()] = True
    remap = np.cumsum(used) - 1
    return vertices[used], remap[triangles], [e[used] for e in extra]


def merge_vertices(
    vertices: np.ndarray, triangles: np.ndarray, *, tol: float
) -> tuple[np.ndarray, np.ndarray]:
    """Weld vertices that fall in the same cell of a grid of side ``tol`` (m).

    Meant for exactly coincident copies (marching-cubes blocks meeting at a face), so
    ``tol`` is tiny; the kept position is the first copy's.
    """
    if not len(vertices):
        return vertices, triangles
    key = np.round(vertices / tol).astype(np.int64)
    first, inverse = unique_rows(key)
    order = np.argsort(first)  # keep first-appearance order: stable output
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return vertices[first[order]], rank[inverse.ravel()][triangles]


def _edges(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # Undirected edge ids of the 3 t half-edges, and the direction each runs in.
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    forward = e[:, 0] < e[:, 1]
    lo, hi = np.minimum(e[:, 0], e[:, 1]), np.maximum(e[:, 0], e[:, 1])
    key = lo * (int(hi.max()) + 1) + hi
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    return inverse.ravel(), counts, forward


def edge_report(triangles: np.ndarray) -> dict[str, Any]:
    """Edge counts that say whether a mesh is edge-manifold and consistently oriented.

    Returns
    -------
    dict — ``edges``, ``boundary_edges`` (one triangle), ``non_manifold_edges`` (more
    than two), ``edge_manifold`` (no such edge), ``misoriented_edges`` (two triangles
    that run the edge the same way), ``oriented`` (none), ``watertight`` (manifold and
    no boundary).
    """
    if not len(triangles):
        return {
            "edges": 0,
            "boundary_edges": 0,
            "non_manifold_edges": 0,
            "edge_manifold": True,
            "misoriented_edges": 0,
            "oriented": True,
            "watertight": False,
        }
    inverse, counts, forward = _edges(triangles)
    fwd = np.bincount(inverse, forward.astype(np.int64), minlength=len(counts))
    two = counts == 2
    misoriented = int(np.count_nonzero(two & (fwd != 1)))
    non_manifold = int(np.count_nonzero(counts > 2))
    boundary = int(np.count_nonzero(counts == 1))
    return {
        "edges": int(len(counts)),
        "boundary_edges": boundary,
        "non_manifold_edges": non_manifold,
        "edge_manifold": non_manifold == 0,
        "misoriented_edges": misoriented,
        "oriented": misoriented == 0,
        "watertight": non_manifold == 0 and boundary == 0,
    }


def remove_non_manifold_edges(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Keep at most two triangles on each edge: the two largest; the others go.

    Dropping triangles only lowers the counts of the other edges, so one pass leaves the
    mesh edge-manifold.
    """
    if not len(triangles):
        return triangles
    inverse, counts, _ = _edges(triangles)
    if not np.any(counts > 2):
        return triangles
    t = len(triangles)
    tri_of = np.tile(np.arange(t), 3)
    _, area = face_normals(vertices, triangles)
    # Rank the triangles on each edge by area (ties: lower index first).
    order = np.lexsort((tri_of, -area[tri_of], inverse))
    e_sorted = inverse[order]
    starts = np.searchsorted(e_sorted, e_sorted, side="left")
    rank = np.arange(len(order)) - starts
    drop = np.zeros(t, dtype=bool)
    drop[tri_of[order][rank >= 2]] = True
    return triangles[~drop]


def component_labels(triangles: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Connected pieces (triangles sharing a vertex are connected).

    Returns
    -------
    labels : (t,) int — component of each triangle.
    sizes : (c,) int — triangles per component.
    """
    if not len(triangles):
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    rows = np.concatenate([triangles[:, 0], triangles[:, 1]])
    cols = np.concatenate([triangles[:, 1], triangles[:, 2]])
    graph = sparse.coo_matrix(
        (np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(n_vertices, n_vertices)
    )
    _, vlabel = connected_components(graph, directed=False)
    labels = vlabel[triangles[:, 0]]
    _, labels = np.unique(labels, return_inverse=True)
    return labels.ravel(), np.bincount(labels.ravel())


def remove_small_components(
    triangles: np.ndarray, n_vertices: int, min_triangles: int
) -> tuple[np.ndarray, int]:
    """Drop connected pieces of fewer than ``min_triangles`` triangles.

    Returns
    -------
    triangles : (t', 3) int
    removed : int — number of pieces dropped.
    """
    if min_triangles <= 1 or not len(triangles):
        return triangles, 0
    labels, sizes = component_labels(triangles, n_vertices)
    small = sizes < min_triangles
    return triangles[~small[labels]], int(np.count_nonzero(small))


def orient_towards_origins(
    vertices: np.ndarray,
    triangles: np.ndarray,
    points: np.ndarray,
    origins: np.ndarray,
    *,
    per_triangle: bool = False,
    max_points: int = 200_000,
) -> tuple[np.ndarray, int]:
    """Wind triangles so their normals face the sensor that saw them.

    Each triangle votes with the sensor origin of the cloud point nearest its centroid
    (area-weighted). By default whole connected pieces are flipped on the majority vote,
    which keeps a consistently wound method's output consistent; ``per_triangle`` flips
    each triangle on its own vote instead (for methods with no winding of their own).

    Parameters
    ----------
    vertices : (v, 3) float, m
    triangles : (t, 3) int
    points : (n, 3) float, m — the cloud the mesh came from.
    origins : (n, 3) float, m — each point's sensor origin.
    per_triangle : bool
    max_points : int — vote with at most this many evenly spread cloud points.

    Returns
    -------
    triangles : (t, 3) int — rewound.
    flipped : int — triangles whose winding changed.
    """
    if not len(triangles) or not len(points):
        return triangles, 0
    normal, area = face_normals(vertices, triangles)
    centroid = vertices[triangles].mean(axis=1)
    if len(points) > max_points:
        # A vote needs the nearest sensor roughly, not exactly: a spread-out subset.
        keep = np.linspace(0, len(points) - 1, max_points).astype(np.int64)
        points, origins = points[keep], origins[keep]
    _, nearest = cKDTree(points).query(centroid, k=1)
    facing = np.einsum("ij,ij->i", normal, origins[nearest] - centroid)
    if per_triangle:
        flip = facing < 0
    else:
        labels, _ = component_labels(triangles, len(vertices))
        vote = np.bincount(labels, np.sign(facing) * area)
        flip = vote[labels] < 0
    out = triangles.copy()
    out[flip] = out[flip][:, ::-1]
    return out, int(np.count_nonzero(flip))


def clean_mesh(
    vertices: np.ndarray,
    triangles: np.ndarray,
    *,
    points: np.ndarray | None = None,
    origins: np.ndarray | None = None,
    min_component_triangles: int = 50,
    make_manifold: bool = True,
    orient: str = "component",
    min_area: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
    """The clean-up every method's output goes through.

    Steps: drop degenerate triangles (repeated vertex, area <= ``min_area``) and duplicate
    ones; optionally keep at most two triangles per edge (edge-manifold); drop pieces of
    fewer than ``min_component_triangles``; wind toward the sensor origins (when given);
    drop unreferenced vertices; area-weighted vertex normals.

    Parameters
    ----------
    vertices : (v, 3) float, m
    triangles : (t, 3) int
    points, origins : (n, 3) float, m — the cloud and its sensor origins, for winding.
    min_component_triangles : int
    make_manifold : bool
    orient : ``"component"`` (flip whole pieces), ``"triangle"`` (each on its own) or
        ``"none"``.
    min_area : float, m²

    Returns
    -------
    vertices : (v', 3) float64
    triangles : (t', 3) int64
    vertex_normals : (v', 3) float64
    report : dict — counts of what was removed, ``components`` left, and
        :func:`edge_report` of the result.
    """
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    report: dict[str, Any] = {"input_triangles": int(len(t))}
    n0 = len(t)
    t = remove_degenerate_triangles(v, t, min_area=min_area)
    report["degenerate_removed"] = n0 - len(t)
    n0 = len(t)
    t = remove_duplicate_triangles(t)
    report["duplicates_removed"] = n0 - len(t)
    n0 = len(t)
    if make_manifold:
        t = remove_non_manifold_edges(v, t)
    report["non_manifold_removed"] = n0 - len(t)
    n0 = len(t)
    t, pieces = remove_small_components(t, len(v), min_component_triangles)
    report["small_components_removed"] = pieces
    report["small_component_triangles_removed"] = n0 - len(t)
    flipped = 0
    if orient != "none" and points is not None and origins is not None:
        t, flipped = orient_towards_origins(
            v,
            t,
            np.asarray(points, float),
            np.asarray(origins, float),
            per_triangle=orient == "triangle",
        )
    report["flipped"] = flipped
    n_v = len(v)
    v, t, _ = remove_unreferenced_vertices(v, t)
    report["unreferenced_vertices_removed"] = n_v - len(v)
    report["components"] = int(len(component_labels(t, len(v))[1]))
    report.update(edge_report(t))
    return v, t, vertex_normals(v, t), report
