"""Loading worlds: mesh files, world spec YAML files, bundled worlds, and name resolution.

A world spec is a small YAML file next to (or pointing at) a mesh::

    mesh: office.ply          # relative to the spec file; or `generator: office`
    up: z                     # up axis of the mesh file: z or y
    scale: 1.0                # mesh units to metres
    start: [8.1, 4.15, 0.0]   # x, y (m), theta (rad)
    route: [[25.85, 4.15], [25.85, 15.85]]
    walls: [[[0, 0], [30, 0]]]        # optional true wall segments, m
    pillars: [[7.8, 7.9, 0.25]]       # optional true round pillars x, y, r, m

Only ``yaml.safe_load`` reads it, and a misspelt key is an error.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
import yaml

import pcslam
from pcslam import WorldError
from pcslam.config import read_yaml_mapping
from pcslam.worlds.raycast import RayCaster
from pcslam.worlds.registry import DESCRIPTIONS, WORLDS
from pcslam.worlds.validate import floor_below, validate_world
from pcslam.worlds.world import World

#: File endings :func:`load_mesh` accepts (anything trimesh reads as triangles).
MESH_SUFFIXES = (".obj", ".ply", ".stl", ".glb", ".gltf", ".off")
SPEC_SUFFIXES = (".yaml", ".yml")
#: Keys a world spec may have.
SPEC_KEYS = (
    "description",
    "generated_by",
    "generator",
    "mesh",
    "params",
    "pillars",
    "route",
    "scale",
    "seed",
    "start",
    "up",
    "walls",
)

# Right-handed rotation of +90 deg about x: +Y becomes +Z (and +Z becomes -Y).
_Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def bundled_dir() -> Path:
    """The folder of bundled worlds: ``pcslam/_bundled_meshes`` in a wheel, else the
    checkout's ``meshes/`` next to the package."""
    pkg = Path(pcslam.__file__).parent
    wheel = pkg / "_bundled_meshes"
    return wheel if wheel.is_dir() else pkg.parent / "meshes"


def load_mesh(path: str | os.PathLike, up: str = "z", scale: float = 1.0) -> trimesh.Trimesh:
    """Read a triangle mesh (OBJ, PLY, STL, GLB/GLTF, OFF) into the ``world`` frame.

    Scenes are flattened (each part placed by its transform) and concatenated.

    Parameters
    ----------
    path : mesh file.
    up : "z" or "y" — the file's up axis; Y-up meshes are turned +90° about x, so
        +Y becomes +Z (right-handed, nothing mirrored).
    scale : float — factor from file units to metres, applied after the rotation.

    Returns
    -------
    trimesh.Trimesh — z up, metres.

    Raises
    ------
    WorldError — the file is missing, not a mesh, has no triangles, or has non-finite
        vertices.
    """
    path = Path(path)
    if up not in ("y", "z"):
        raise WorldError(f"{path}: up axis must be 'z' or 'y', not {up!r}.")
    if not (np.isfinite(scale) and scale > 0):
        raise WorldError(f"{path}: scale must be a positive number, not {scale!r}.")
    if not path.is_file():
        raise WorldError(
            f"{path}: mesh file not found. Check the path (relative paths start in "
            f"{Path.cwd()}, or in the spec file's folder for a world spec)."
        )
    what_to_do = "Give a triangle mesh: OBJ, PLY, STL, GLB/GLTF or OFF."
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise WorldError(f"{path}: not a mesh trimesh can read ({exc}). {what_to_do}") from None

    if isinstance(loaded, trimesh.Scene):
        parts = []
        for node in loaded.graph.nodes_geometry:
            transform, geom_name = loaded.graph[node]
            geom = loaded.geometry[geom_name]
            if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
                parts.append(geom.copy().apply_transform(transform))
        if not parts:
            kinds = sorted({type(g).__name__ for g in loaded.geometry.values()})
            if kinds:
                raise WorldError(
                    f"{path}: the file holds only {', '.join(kinds)} with no faces (a point "
                    f"cloud or lines), not a surface. {what_to_do}"
                )
            raise WorldError(f"{path}: the mesh is empty (no triangles). {what_to_do}")
        mesh = trimesh.util.concatenate(parts)
    elif isinstance(loaded, trimesh.Trimesh):
        mesh = loaded
    else:
        raise WorldError(
            f"{path}: the file holds a {type(loaded).__name__} with no faces (a point cloud "
            f"or lines), not a surface. {what_to_do}"
        )
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(faces) == 0 or len(vertices) == 0:
        raise WorldError(f"{path}: the mesh is empty (no triangles). {what_to_do}")
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        raise WorldError(
            f"{path}: {int(bad.sum())} vertices have NaN or infinite coordinates. Repair the "
            "mesh (remove or fix those vertices in a mesh editor) and export it again."
        )
    if up == "y":
        vertices = vertices @ _Y_UP_TO_Z_UP.T
    return trimesh.Trimesh(vertices * float(scale), faces, process=False)


def _array(value: Any, shape: tuple[int, ...], key: str, where: str) -> np.ndarray:
    """``value`` as a float array of ``shape`` (-1 = any length), or a WorldError."""
    try:
        arr = np.asarray(value, dtype=float)
        if arr.size == 0 and -1 in shape:
            arr = arr.reshape([0 if s == -1 else s for s in shape])
        elif arr.ndim == len(shape):
            arr = arr.reshape(shape)
        else:
            arr = None
    except (TypeError, ValueError):
        arr = None
    if arr is None or not np.isfinite(arr).all():
        want = {
            "start": "[x, y, theta]",
            "route": "[[x, y], ...]",
            "walls": "[[[x0, y0], [x1, y1]], ...]",
            "pillars": "[[x, y, r], ...]",
        }[key]
        raise WorldError(f"{where}: `{key}` must be finite numbers shaped {want}, got {value!r}.")
    return arr


def _floor_z(mesh: trimesh.Trimesh, start: np.ndarray) -> float:
    """Floor height under the start: the lowest upward surface there, else the mesh bottom."""
    caster = RayCaster.from_mesh(mesh)
    z = floor_below(caster, float(start[0]), float(start[1]), float(mesh.bounds[1, 2]) + 1.0)
    return float(mesh.bounds[0, 2]) if z is None else z


def world_from_mesh(
    path: str | os.PathLike,
    start: Any,
    route: Any,
    *,
    up: str = "z",
    scale: float = 1.0,
    walls: Any = None,
    pillars: Any = None,
    name: str | None = None,
    source: dict[str, Any] | None = None,
) -> World:
    """A :class:`World` from a mesh file and a start pose and route (not validated).

    Parameters
    ----------
    path : mesh file (see :func:`load_mesh`).
    start : (3,) float — x, y (m), theta (rad).
    route : (k, 2) float, m.
    up, scale : as for :func:`load_mesh`.
    walls : (w, 2, 2) float, m, optional.
    pillars : (p, 3) float, m, optional.
    name : str, optional — default: the file's stem.
    source : dict, optional — extra provenance to record.
    """
    path = Path(path)
    mesh = load_mesh(path, up=up, scale=scale)
    where = str(path)
    start_a = _array(start, (3,), "start", where)
    route_a = _array(route, (-1, 2), "route", where)
    if len(route_a) == 0:
        raise WorldError(f"{where}: the route is empty; give at least one waypoint [x, y].")
    return World(
        name=name or path.stem,
        mesh=mesh,
        start=start_a,
        route=route_a,
        walls=np.zeros((0, 2, 2)) if walls is None else _array(walls, (-1, 2, 2), "walls", where),
        pillars=np.zeros((0, 3)) if pillars is None else _array(pillars, (-1, 3), "pillars", where),
        floor_z=_floor_z(mesh, start_a),
        source={"mesh": str(path), "up": up, "scale": float(scale), **(source or {})},
    )


def _read_spec(path: Path) -> dict[str, Any]:
    data = read_yaml_mapping(
        path,
        WorldError,
        missing="world spec not found. Check the path.",
        expected="a world spec must be a mapping of keys (mesh, start, ...).",
    )
    unknown = sorted(str(k) for k in data if k not in SPEC_KEYS)
    if unknown:
        raise WorldError(
            f"{path}: unknown key(s) {', '.join(unknown)} in the world spec. "
            f"Valid keys: {', '.join(SPEC_KEYS)}."
        )
    if ("mesh" in data) == ("generator" in data):
        raise WorldError(f"{path}: a world spec needs exactly one of `mesh` or `generator`.")
    return data


def load_world_spec(
    path: str | os.PathLike, seed: int = 0, params: dict[str, Any] | None = None
) -> World:
    """A :class:`World` from a world spec YAML (not validated; :func:`get_world` does).

    Parameters
    ----------
    path : the spec file; its ``mesh`` path is relative to the spec's folder.
    seed : int — generator seed when the spec names a ``generator`` and no ``seed``.
    params : dict, optional — generator parameters over the spec's ``params``.

    Raises
    ------
    WorldError — missing or malformed spec, unknown keys, missing start/route for a mesh.
    """

    path = Path(path)
    data = _read_spec(path)
    where = str(path)
    if "generator" in data:
        gen = data["generator"]
        if not isinstance(gen, str) or gen not in WORLDS:
            raise WorldError(
                f"{where}: unknown generator {gen!r}. Generators: {', '.join(WORLDS)}."
            )
        own = data.get("params") or {}
        if not isinstance(own, dict):
            raise WorldError(f"{where}: `params` must be a mapping of generator parameters.")
        spec_seed = data.get("seed", seed)
        if isinstance(spec_seed, bool) or not isinstance(spec_seed, int) or spec_seed < 0:
            raise WorldError(f"{where}: `seed` must be a whole number >= 0, got {spec_seed!r}.")
        world = generate(gen, spec_seed, {**own, **(params or {})}, where)
        changes: dict[str, Any] = {"name": path.stem}
        for key, shape in (
            ("start", (3,)),
            ("route", (-1, 2)),
            ("walls", (-1, 2, 2)),
            ("pillars", (-1, 3)),
        ):
            if key in data:
                changes[key] = _array(data[key], shape, key, where)
        return dataclasses.replace(world, **changes)
    if params:
        raise WorldError(
            f"{where}: world parameters {sorted(params)} only apply to generators; this spec "
            "names a mesh. Remove world.params from the config."
        )
    missing = [k for k in ("start", "route") if k not in data]
    if missing:
        raise WorldError(
            f"{where}: the spec gives a mesh but no {' or '.join(missing)}. Add "
            "`start: [x, y, theta]` and `route: [[x, y], ...]` to the spec."
        )
    source = {"spec": where}
    if "generated_by" in data:
        source["generated_by"] = data["generated_by"]
    scale = data.get("scale", 1.0)
    if isinstance(scale, bool) or not isinstance(scale, int | float):
        raise WorldError(f"{where}: `scale` must be a positive number, got {scale!r}.")
    return world_from_mesh(
        path.parent / str(data["mesh"]),
        data["start"],
        data["route"],
        up=str(data.get("up", "z")),
        scale=float(scale),
        walls=data.get("walls"),
        pillars=data.get("pillars"),
        name=path.stem,
        source=source,
    )


def generate(name: str, seed: int, params: dict[str, Any], where: str) -> World:
    """``WORLDS[name](seed=seed, **params)``, a generator's complaint about its parameters
    (an unknown name, a wrong type or value) as a :class:`WorldError` naming ``where``."""

    try:
        return WORLDS[name](seed=seed, **params)
    except (TypeError, ValueError, OverflowError) as exc:
        raise WorldError(
            f"{where}: generator {name!r} cannot build a world from parameters "
            f"{params!r} ({' '.join(str(exc).split())}). See its parameters in "
            f"pcslam.worlds.{name}."
        ) from None


def _use_bundled(spec: Path, params: dict[str, Any], seed: int) -> bool:
    """A bundled world stands in for its generator only when asked for what it was made of."""
    if params:
        return False
    try:
        made = (yaml.safe_load(spec.read_text(encoding="utf-8")) or {}).get("generated_by")
    except (yaml.YAMLError, UnicodeDecodeError, AttributeError):
        return True  # let load_world_spec report the broken file
    if not isinstance(made, dict) or "seed" not in made:
        return True
    return int(made["seed"]) == int(seed)


def get_world(cfg, seed: int) -> World:
    """Resolve ``cfg.name`` into a validated :class:`World`.

    ``cfg.name`` is tried as, in order:

    1. a world spec (``*.yaml`` / ``*.yml``) path;
    2. a mesh file path (``*.obj``, ``*.ply``, ...): ``cfg.start`` and ``cfg.route`` are
       then required, and ``cfg.up`` / ``cfg.scale`` apply;
    3. a bundled world ``meshes/NAME.yaml`` — used when ``cfg.params`` is empty and
       ``seed`` is the one it was generated with (its ``generated_by.seed``); otherwise
    4. a generator in :data:`pcslam.worlds.WORLDS`, called with ``seed`` and ``cfg.params``.

    ``cfg.start`` and ``cfg.route``, when set, replace the world's own.

    Parameters
    ----------
    cfg : pcslam.config.WorldConfig
    seed : int — the world seed (``PcslamConfig.world_seed``).

    Raises
    ------
    WorldError — unknown name, unreadable file, or a world that fails
        :func:`~pcslam.worlds.validate.validate_world`.
    """

    name = str(cfg.name)
    path = Path(name)
    suffix = path.suffix.lower()
    params = dict(cfg.params or {})
    if suffix in SPEC_SUFFIXES:
        world = load_world_spec(path, seed=seed, params=params)
    elif suffix in MESH_SUFFIXES:
        if cfg.start is None or cfg.route is None:
            raise WorldError(
                f"{path}: a bare mesh file has no start pose or route. Pass start and route "
                "in the config (world.start: [x, y, theta], world.route: [[x, y], ...]), or "
                "write a world spec YAML next to the mesh."
            )
        if params:
            raise WorldError(
                f"{path}: world.params only apply to generators; remove them for a mesh file."
            )
        world = world_from_mesh(path, cfg.start, cfg.route, up=cfg.up, scale=cfg.scale)
    else:
        spec = bundled_dir() / f"{name}.yaml"
        if spec.is_file() and (name not in WORLDS or _use_bundled(spec, params, seed)):
            world = load_world_spec(spec, seed=seed, params=params)
        elif name in WORLDS:
            world = generate(name, seed, params, "world.params")
        else:
            bundled = [n for n, kind, _ in list_worlds() if kind == "bundled"]
            raise WorldError(
                f"unknown world {name!r}. Bundled worlds: {', '.join(bundled) or '(none)'}; "
                f"generators: {', '.join(WORLDS)}; or give a path to a world spec "
                f"({'/'.join(SPEC_SUFFIXES)}) or a mesh file ({', '.join(MESH_SUFFIXES)})."
            )
    changes: dict[str, Any] = {}
    if cfg.start is not None:
        changes["start"] = _array(cfg.start, (3,), "start", "world.start")
    if cfg.route is not None:
        changes["route"] = _array(cfg.route, (-1, 2), "route", "world.route")
    if changes:
        world = dataclasses.replace(world, **changes)
    validate_world(world)
    return world


def list_worlds() -> list[tuple[str, str, str]]:
    """Every world :func:`get_world` knows by name.

    Returns
    -------
    list of ``(name, kind, description)`` — kind is ``"bundled"`` (``meshes/NAME.yaml``)
    or ``"generator"``; bundled first, each group sorted as shown.
    """

    out = []
    folder = bundled_dir()
    if folder.is_dir():
        for spec in sorted(folder.glob("*.yaml")):
            try:
                data = yaml.safe_load(spec.read_text(encoding="utf-8")) or {}
                desc = str(data.get("description", f"mesh {data.get('mesh', '?')}"))
            except (yaml.YAMLError, UnicodeDecodeError, AttributeError):
                desc = "(unreadable spec)"
            out.append((spec.stem, "bundled", desc))
    out += [(name, "generator", DESCRIPTIONS.get(name, "")) for name in WORLDS]
    return out
