"""Surface meshes from the registered cloud: Poisson, ball pivoting, alpha shapes and a
ray-based TSDF, each followed by the same clean-up and, in the meshing stage, a
decimation within the cloud's scatter (:mod:`pcslam.meshing.simplify`).

The input is plain arrays: echoes ``points (n, 3)`` in the world frame and the sensor
``origins (n, 3)`` each was measured from (normals are turned toward them, the TSDF
integrates along the beams they define, the clean-up winds triangles to face them).

>>> mesh = reconstruct(points, origins, method="tsdf", voxel_size=0.04)
>>> mesh.info["edge_manifold"]
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from pcslam.meshing.alpha import alpha_shape
from pcslam.meshing.ball_pivoting import ball_pivoting
from pcslam.meshing.cleanup import clean_mesh, edge_report
from pcslam.meshing.mesh import MeshingError, SurfaceMesh
from pcslam.meshing.normals import as_cloud
from pcslam.meshing.poisson import poisson
from pcslam.meshing.simplify import simplify_within_scatter
from pcslam.meshing.tsdf import tsdf

__all__ = [
    "METHODS",
    "Mesher",
    "MeshingError",
    "SurfaceMesh",
    "clean_mesh",
    "edge_report",
    "method_options",
    "reconstruct",
]

#: ``name -> function(points, origins, **options) -> (vertices, triangles, info)``.
METHODS: dict[str, Callable[..., tuple[np.ndarray, np.ndarray, dict[str, Any]]]] = {
    "poisson": poisson,
    "ball_pivoting": ball_pivoting,
    "alpha": alpha_shape,
    "tsdf": tsdf,
}

#: How the clean-up winds each method's triangles: a consistently wound output is flipped
#: piece by piece; the alpha shape's winding follows the Delaunay cells, not the sensor.
#: Marching cubes winds the TSDF's triangles toward positive (free, sensor-side) values
#: already.
_ORIENT = {
    "poisson": "component",
    "ball_pivoting": "component",
    "alpha": "triangle",
    "tsdf": "none",
}


#: The counts of what the clean-up removed: after a simplification they describe that
#: pass, not the reconstruction, and are kept apart.
_REMOVED = (
    "input_triangles",
    "degenerate_removed",
    "duplicates_removed",
    "non_manifold_removed",
    "small_components_removed",
    "small_component_triangles_removed",
    "flipped",
    "unreferenced_vertices_removed",
)


def reconstruct(
    points: np.ndarray,
    origins: np.ndarray,
    *,
    method: str = "tsdf",
    cleanup: bool = True,
    min_component_triangles: int = 50,
    make_manifold: bool = True,
    simplify: bool = False,
    **options: Any,
) -> SurfaceMesh:
    """Triangulate a registered cloud.

    Parameters
    ----------
    points : (n, 3) float, m — echoes in the world frame.
    origins : (n, 3) float, m — the sensor origin of each echo.
    method : a key of :data:`METHODS`.
    cleanup : run :func:`~pcslam.meshing.cleanup.clean_mesh` on the result.
    min_component_triangles : clean-up: drop connected pieces smaller than this.
    make_manifold : clean-up: keep at most two triangles on an edge.
    simplify : after the clean-up, decimate within the cloud's scatter about the mesh
        (:func:`~pcslam.meshing.simplify.simplify_within_scatter`), then clean up again
        (keeping small pieces: a flat one decimates to a handful of triangles).
    **options : passed to the method (e.g. ``voxel_size``, ``depth``).

    Returns
    -------
    SurfaceMesh — ``info`` holds the method, its options, ``seconds``, the method's own
    figures, the clean-up report (``edge_manifold`` etc.) and, when simplified, what the
    decimation did (``simplify``: its bound, the triangles before).
    """
    if method not in METHODS:
        raise MeshingError(
            f"unknown meshing method {method!r}; choose one of {', '.join(METHODS)}."
        )
    p, o = as_cloud(points, origins)
    fn = METHODS[method]
    try:
        bound = inspect.signature(fn).bind(p, o, **options)
    except TypeError as exc:
        known = [k for k in inspect.signature(fn).parameters if k not in ("points", "origins")]
        raise MeshingError(
            f"meshing method {method!r}: bad option ({exc}); it takes {', '.join(known)}."
        ) from None
    start = time.perf_counter()
    v, t, info = fn(p, o, **options)
    info = {"method": method, "options": dict(options), **info, "input_points": len(p)}
    if cleanup:
        v, t, normals, report = clean_mesh(
            v,
            t,
            points=p,
            origins=o,
            min_component_triangles=min_component_triangles,
            make_manifold=make_manifold,
            orient=_ORIENT.get(method, "component"),
        )
        info.update(report)
    else:
        from pcslam.meshing.cleanup import vertex_normals

        normals = vertex_normals(v, t)
        info.update(edge_report(t))
    if simplify and len(t):
        bound.apply_defaults()  # the method's voxel, given or its default
        v, t, info["simplify"] = simplify_within_scatter(v, t, p, bound.arguments.get("voxel_size"))
        v, t, normals, report = clean_mesh(
            v, t, min_component_triangles=0, make_manifold=make_manifold, orient="none"
        )
        info["simplify"]["cleanup"] = {k: report[k] for k in _REMOVED}
        info.update({k: val for k, val in report.items() if k not in _REMOVED})
    info["seconds"] = time.perf_counter() - start
    if not len(t):
        raise MeshingError(
            f"meshing method {method!r} made no surface from {len(p)} points; check the "
            "cloud (too sparse for the voxel size?) or try another method."
        )
    return SurfaceMesh(vertices=v, triangles=t, vertex_normals=normals, info=info)


class Mesher:
    """The meshing stage: a method and its options, applied to registered clouds.

    Parameters
    ----------
    cfg : :class:`pcslam.config.MeshingConfig` — the method (a key of :data:`METHODS`)
        and its voxel.
    surface : :class:`pcslam.config.SurfaceConfig` — the methods' internals
        (``experimental.meshing``: the clean-up threshold and each method's options).
    """

    def __init__(self, cfg, surface) -> None:
        if cfg.method not in METHODS:
            raise MeshingError(
                f"unknown meshing method {cfg.method!r}; choose one of {', '.join(METHODS)}."
            )
        self.method = cfg.method
        self.min_component_triangles = int(surface.min_component_triangles)
        self.simplify = bool(surface.simplify)
        self.options = method_options(cfg, surface)

    def __call__(self, points: np.ndarray, origins: np.ndarray) -> SurfaceMesh:
        """Triangulate ``points (n, 3)`` seen from ``origins (n, 3)``; see :func:`reconstruct`."""
        return reconstruct(
            points,
            origins,
            method=self.method,
            min_component_triangles=self.min_component_triangles,
            simplify=self.simplify,
            **self.options,
        )


def method_options(cfg, surface, method: str | None = None) -> dict[str, Any]:
    """The options of ``method`` (default ``cfg.method``) from a ``MeshingConfig`` and
    the ``experimental.meshing`` internals.

    Parameters
    ----------
    cfg : :class:`pcslam.config.MeshingConfig`
    surface : :class:`pcslam.config.SurfaceConfig`
    method : a key of :data:`METHODS`, or None for ``cfg.method``.

    Returns
    -------
    dict — keyword arguments for the method's function.
    """
    method = cfg.method if method is None else method
    if method == "tsdf":
        return {
            "voxel_size": cfg.voxel_size,
            "truncation": surface.truncation,
            "min_weight": surface.min_weight,
        }
    if method == "poisson":
        return {
            "voxel_size": cfg.voxel_size,
            "depth": surface.poisson_depth,
            "density_quantile": surface.density_quantile,
            "trim_distance": surface.trim_distance,
        }
    if method == "ball_pivoting":
        return {"voxel_size": cfg.voxel_size}
    if method == "alpha":
        return {"voxel_size": surface.alpha_voxel_size, "alpha": surface.alpha}
    raise MeshingError(f"unknown meshing method {method!r}; choose one of {', '.join(METHODS)}.")
