"""The plain result of surface reconstruction: vertices, triangles and what was done."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pcslam import PcslamError


class MeshingError(PcslamError):
    """Surface reconstruction was given unusable input or produced no surface."""


@dataclass(frozen=True, eq=False)
class SurfaceMesh:
    """A triangle mesh in the ``world`` frame.

    Attributes
    ----------
    vertices : (v, 3) float64, m
    triangles : (t, 3) int64 — vertex indices, counter-clockwise seen from the side the
        sensor looked from (the normal points into observed free space).
    vertex_normals : (v, 3) float64 or None — unit, area-weighted.
    info : dict — the method, its parameters, timings and the clean-up report
        (``edge_manifold``, ``boundary_edges``, ``non_manifold_edges``, ``components``...).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    vertex_normals: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        t = np.ascontiguousarray(self.triangles, dtype=np.int64).reshape(-1, 3)
        if t.size and (t.min() < 0 or t.max() >= len(v)):
            raise MeshingError(
                f"triangle indices must lie in [0, {len(v)}); got {t.min()}..{t.max()}."
            )
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "triangles", t)
        if self.vertex_normals is not None:
            n = np.ascontiguousarray(self.vertex_normals, dtype=np.float64).reshape(-1, 3)
            object.__setattr__(self, "vertex_normals", n)

    @property
    def n_vertices(self) -> int:
        return int(len(self.vertices))

    @property
    def n_triangles(self) -> int:
        return int(len(self.triangles))

    @property
    def area(self) -> float:
        """Total surface area, m²."""
        if not self.n_triangles:
            return 0.0
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        return float(0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())

    @property
    def face_normals(self) -> np.ndarray:
        """(t, 3) float — unit normal of each triangle (zero for a degenerate one)."""
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, norm, out=np.zeros_like(n), where=norm > 0)
