"""Ray casting on a world mesh with Open3D's ``RaycastingScene``.

The one wrapper around the scene: lasers, floor contact and route validation all cast
through it.
"""

from __future__ import annotations

import numpy as np

from pcslam._open3d import open3d


class RayCaster:
    """Cast rays against a triangle mesh.

    Parameters
    ----------
    vertices : (n, 3) float, m
    faces : (m, 3) int
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        o3d = open3d()
        self._o3c = o3d.core
        vertices = np.ascontiguousarray(vertices, dtype=np.float32)
        faces = np.ascontiguousarray(faces, dtype=np.uint32)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(
            o3d.core.Tensor.from_numpy(vertices), o3d.core.Tensor.from_numpy(faces)
        )

    @classmethod
    def from_mesh(cls, mesh) -> RayCaster:
        """Build from a ``trimesh.Trimesh`` (or anything with ``vertices``/``faces``)."""
        return cls(np.asarray(mesh.vertices), np.asarray(mesh.faces))

    def cast_rays(self, rays: np.ndarray) -> np.ndarray:
        """Distances only, for many rays at once (the laser's hot path).

        Parameters
        ----------
        rays : (k, 6) float32 — origin and unit direction per ray.

        Returns
        -------
        (k,) float32, m — distance to the first hit, ``inf`` for a miss.
        """
        rays = np.ascontiguousarray(rays, dtype=np.float32)
        return self._scene.cast_rays(self._o3c.Tensor.from_numpy(rays))["t_hit"].numpy()

    def cast(
        self, origins: np.ndarray, directions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cast rays; return the first hit of each.

        Parameters
        ----------
        origins : (k, 3) float, m
        directions : (k, 3) float — unit vectors, so ``t`` is a distance in metres.

        Returns
        -------
        t : (k,) float64, m — distance to the first hit, ``inf`` for a miss.
        normals : (k, 3) float64 — unit normal of the hit triangle (as wound).
        face : (k,) int64 — index of the hit triangle, -1 for a miss.
        """
        origins = np.asarray(origins, dtype=np.float32).reshape(-1, 3)
        directions = np.asarray(directions, dtype=np.float32).reshape(-1, 3)
        rays = np.ascontiguousarray(np.hstack([origins, directions]))
        ans = self._scene.cast_rays(self._o3c.Tensor.from_numpy(rays))
        t = ans["t_hit"].numpy().astype(np.float64)
        normals = ans["primitive_normals"].numpy().astype(np.float64)
        face = ans["primitive_ids"].numpy().astype(np.int64)
        miss = ~np.isfinite(t)
        face[miss] = -1
        return t, normals, face
