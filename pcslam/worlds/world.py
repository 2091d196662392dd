"""The :class:`World`: an interior mesh with a start pose, a route and its true features."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh


@dataclass(frozen=True, eq=False)
class World:
    """An interior to drive through.

    Attributes
    ----------
    name : str — registry name, or the file it came from.
    mesh : trimesh.Trimesh — the geometry in the ``world`` frame, z up, metres.
    start : (3,) float — start pose ``(x, y, theta)``, m and rad, on the floor.
    route : (k, 2) float, m — waypoints; a closed loop ends where it starts.
    walls : (w, 2, 2) float, m — true wall segments in the horizontal laser's plane
        (end points ``(x, y)``), for scoring line landmarks; empty when unknown.
    pillars : (p, 3) float, m — true round pillars ``(x, y, radius)``; empty when unknown.
    floor_z : float, m — floor height at the start.
    source : dict — how to make it again: generator or mesh path, params, seed.
    """

    name: str
    mesh: trimesh.Trimesh
    start: np.ndarray
    route: np.ndarray
    walls: np.ndarray = field(default_factory=lambda: np.zeros((0, 2, 2)))
    pillars: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    floor_z: float = 0.0
    source: dict[str, Any] = field(default_factory=dict)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float, m — axis-aligned bounds of the mesh."""
        return np.asarray(self.mesh.bounds, dtype=float)

    def route_length(self) -> float:
        """Length of the polyline start → waypoints, m."""
        pts = np.vstack([self.start[None, :2], self.route])
        return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())

    def section(self, z: float) -> np.ndarray:
        """The mesh cut by the horizontal plane at height ``z``: what a planar laser sees.

        Returns
        -------
        (m, 2, 2) float, m — line segments ``(x, y)``.
        """
        segs = trimesh.intersections.mesh_plane(
            self.mesh, plane_normal=[0.0, 0.0, 1.0], plane_origin=[0.0, 0.0, float(z)]
        )
        return np.asarray(segs, dtype=float).reshape(-1, 2, 3)[:, :, :2]
