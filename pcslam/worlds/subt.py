"""Worlds from the DARPA SubT models: tunnel tiles laid into a circuit, the cave junction.

The models are not part of pcslam (the tiles are CC-BY-4.0, "DARPA SubT Challenge tile
models by Open Robotics"): every function here takes the folder that holds them and
reads them from there. What is known about the files themselves (their size, where the
tiles' ends are, where the cave's passages run) lives here, next to the code that uses it.

Both tile files are stored with z up, although the data's notes call them Y-up: loaded
as Y-up, the arch stands on end (``tests/test_worlds.py::test_tunnel_mesh_up_axis``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import trimesh

from pcslam import WorldError
from pcslam.worlds.build import LASER_HEIGHT, box_solid, concatenate
from pcslam.worlds.loading import load_mesh, world_from_mesh
from pcslam.worlds.raycast import RayCaster
from pcslam.worlds.validate import floor_below, validate_world
from pcslam.worlds.world import World

TUNNEL_STRAIGHT = "Tunnel_Straight.obj"
TUNNEL_INTERSECTION = "Tunnel_Intersection.obj"
#: Plan sizes of the tiles, m: a straight runs y = 0 .. 5 about x = 0; the
#: four-way intersection is 15 x 15 m with its centre at (0, 7.5) and its arms' ends on
#: its bounding square. Each file has a 2 cm lip past one end that overlaps the next tile.
STRAIGHT_LENGTH = 5.0
STRAIGHT_WIDTH = 5.6  # across, outside to outside
INTERSECTION_SIZE = 15.0
#: A blind end closing an arm nobody drives into: a slab over the whole cross-section.
CAP = {"thickness": 0.3, "half_width": 3.2, "height": 4.2}

CAVE_3WAY = "cave_3way_20m.ply"
#: Free route through cave_3way_20m.ply (z up, m): from the west end east to the
#: junction, then out and back along the north branch and the east branch.
CAVE_3WAY_START = (-9.0, 0.0, 0.0)
CAVE_3WAY_WEST = ((-4.0, 0.2), (0.0, 1.8))
CAVE_3WAY_NORTH = ((0.0, 9.0), (0.0, 1.8))
CAVE_3WAY_EAST = ((9.0, 0.0), (0.0, 1.8))


def _tile(folder: Path, name: str, extent: tuple[float, float]) -> trimesh.Trimesh:
    """One tile, checked to be the SubT tile it is named after (its plan size)."""
    mesh = load_mesh(folder / name, up="z")
    size = mesh.extents[:2]
    if not np.allclose(size, extent, atol=0.5):
        raise WorldError(
            f"{folder / name}: {size[0]:.2f} x {size[1]:.2f} m in plan, not the SubT tile "
            f"{name} ({extent[0]:g} x {extent[1]:g} m, z up). Pass the folder holding the "
            "DARPA SubT tunnel tiles."
        )
    return mesh


def _placed(mesh: trimesh.Trimesh, x: float, y: float, yaw: float) -> trimesh.Trimesh:
    """``mesh`` turned by ``yaw`` (a multiple of 90 deg) about z, then moved to (x, y)."""
    c, s = np.rint(np.cos(yaw)), np.rint(np.sin(yaw))  # exact quarter turns
    v = np.asarray(mesh.vertices, dtype=float)
    out = np.c_[c * v[:, 0] - s * v[:, 1] + x, s * v[:, 0] + c * v[:, 1] + y, v[:, 2]]
    return trimesh.Trimesh(out, np.asarray(mesh.faces), process=False)


def tunnel_tiles(
    folder: str | os.PathLike,
    *,
    cells: Sequence[int] = (2, 1),
    straights: Sequence[int] = (3, 3),
    seed: int = 0,
) -> World:
    """The SubT tunnel tiles laid out as a lattice of loops: a validated :class:`World`.

    Four-way intersections stand on a ``(cells[0] + 1) x (cells[1] + 1)`` lattice, each
    pair of neighbours joined by ``straights[0]`` (west-east) or ``straights[1]``
    (south-north) straight tiles, so junctions are ``15 + 5 n`` m apart. Every arm on the
    outside of the lattice leads into a blind spur of 0-2 straights (drawn from
    ``seed``) closed by a flat slab, so no laser looks out of the model.

    The route starts in the middle of the first straight east of the south-west junction
    heading east. With ``cells=(2, 1)`` it is a figure of eight over every drift (the
    middle one twice, both times northwards), closing both loops and turning both ways
    at the middle junctions; other lattices drive their outer ring.

    Parameters
    ----------
    folder : the folder holding Tunnel_Straight.obj and Tunnel_Intersection.obj.
    cells : (int, int) — loops west-east and south-north, at least 1 each.
    straights : (int, int) — straight tiles between neighbouring junctions, at least 1.
    seed : int — spur lengths.

    Returns
    -------
    World — ``walls`` are the tiles' faces cut at the horizontal laser's height (the
    tiles are planar there); no pillars.

    Raises
    ------
    WorldError — a tile file is missing or not the SubT tile; a bad ``cells`` or
    ``straights``.
    """
    folder = Path(folder)
    try:
        cx, cy = (int(c) for c in cells)
        nx, ny = (int(n) for n in straights)
    except (TypeError, ValueError):
        cx = cy = nx = ny = 0
    if cx < 1 or cy < 1 or nx < 1 or ny < 1:
        raise WorldError(
            f"tunnel_tiles: cells {cells!r} and straights {straights!r} must be pairs of "
            "whole numbers of at least 1."
        )
    straight = _tile(folder, TUNNEL_STRAIGHT, (STRAIGHT_WIDTH, STRAIGHT_LENGTH))
    cross = _tile(folder, TUNNEL_INTERSECTION, (INTERSECTION_SIZE, INTERSECTION_SIZE))
    rng = np.random.default_rng(seed)
    half = INTERSECTION_SIZE / 2.0
    px = INTERSECTION_SIZE + nx * STRAIGHT_LENGTH  # junction pitch west-east
    py = INTERSECTION_SIZE + ny * STRAIGHT_LENGTH

    parts, caps = [], []

    def run(x0: float, y0: float, yaw: float, n: int) -> tuple[float, float]:
        """``n`` straights from the arm end (x0, y0) along ``yaw``; returns the far end."""
        d = np.array([np.rint(np.cos(yaw)), np.rint(np.sin(yaw))])
        # A straight's own +y is its length: turn it so +y points along ``d``.
        tile_yaw = yaw - np.pi / 2.0
        for k in range(n):
            at = np.array([x0, y0]) + d * (k * STRAIGHT_LENGTH)
            parts.append(_placed(straight, at[0], at[1], tile_yaw))
        end = np.array([x0, y0]) + d * (n * STRAIGHT_LENGTH)
        return float(end[0]), float(end[1])

    for j in range(cy + 1):
        for i in range(cx + 1):
            x, y = i * px, j * py
            parts.append(_placed(cross, x, y - half, 0.0))
            for yaw, inside in (
                (0.0, i < cx),
                (np.pi / 2.0, j < cy),
                (np.pi, i > 0),
                (-np.pi / 2.0, j > 0),
            ):
                d = np.array([np.rint(np.cos(yaw)), np.rint(np.sin(yaw))])
                x0, y0 = np.array([x, y]) + d * half
                if inside:
                    if yaw in (0.0, np.pi / 2.0):  # each drift once, from its west/south end
                        run(x0, y0, yaw, nx if yaw == 0.0 else ny)
                    continue
                xe, ye = run(x0, y0, yaw, int(rng.integers(0, 3)))
                caps.append(_cap(xe, ye, d))

    if cx == 2 and cy == 1:
        tour = [(0, 0), (1, 0), (1, 1), (2, 1), (2, 0), (1, 0), (1, 1), (0, 1), (0, 0)]
    else:
        tour = [(i, 0) for i in range(cx + 1)] + [(cx, j) for j in range(1, cy + 1)]
        tour += [(i, cy) for i in range(cx - 1, -1, -1)] + [(0, j) for j in range(cy - 1, -1, -1)]
    start = np.array([half + nx * STRAIGHT_LENGTH / 2.0, 0.0, 0.0])
    route = np.array([(i * px, j * py) for i, j in tour[1:]] + [tuple(start[:2])])

    mesh = concatenate(parts + [c.mesh() for c in caps])
    caster = RayCaster.from_mesh(mesh)
    floor = floor_below(caster, float(start[0]), float(start[1]), float(mesh.bounds[1, 2]) + 1.0)
    world = World(
        name="tunnel_tiles",
        mesh=mesh,
        start=start,
        route=route,
        walls=_walls_at_laser_height(mesh, 0.0 if floor is None else floor),
        floor_z=0.0 if floor is None else float(floor),
        source={
            "tiles": str(folder),
            "cells": [cx, cy],
            "straights": [nx, ny],
            "seed": int(seed),
        },
    )
    validate_world(world, caster=caster)
    return world


def _cap(x: float, y: float, d: np.ndarray):
    """The slab closing a tunnel end at (x, y) that runs along ``d`` (a unit axis)."""
    t, w, h = CAP["thickness"], CAP["half_width"], CAP["height"]
    a = np.array([x, y]) + d * (t / 2.0)  # centre of the slab, just past the end
    across = np.abs(d[::-1]) * w + np.abs(d) * (t / 2.0)
    return box_solid((*(a - across), -0.3), (*(a + across), h))


def _walls_at_laser_height(mesh: trimesh.Trimesh, floor: float) -> np.ndarray:
    """The mesh cut at the horizontal laser's height: its true wall segments there."""
    segs = trimesh.intersections.mesh_plane(
        mesh, plane_normal=[0.0, 0.0, 1.0], plane_origin=[0.0, 0.0, floor + LASER_HEIGHT]
    )
    segs = np.asarray(segs, dtype=float).reshape(-1, 2, 3)[:, :, :2]
    return segs[np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1) >= 0.05]


def cave_3way_route(route: str = "both") -> tuple[np.ndarray, np.ndarray]:
    """Start pose and waypoints of a free route through ``cave_3way_20m.ply``.

    From the west end (-9, 0) east through (-4, 0.2) to the junction at (0, 1.8); then
    ``"north"``: out to (0, 9) and back; ``"east"``: out to (9, 0) and back; ``"both"``:
    north, then east. Every route comes back to the start, turning in place at the ends.
    For a config: ``world.start`` and ``world.route`` with the mesh file as
    ``world.name``.

    Returns
    -------
    start : (3,) float — x, y (m), theta (rad).
    route : (k, 2) float, m.
    """
    branches = {
        "both": (CAVE_3WAY_NORTH, CAVE_3WAY_EAST),
        "north": (CAVE_3WAY_NORTH,),
        "east": (CAVE_3WAY_EAST,),
    }
    if route not in branches:
        raise WorldError(f"cave_3way: route must be one of {', '.join(branches)}, not {route!r}.")
    west = list(CAVE_3WAY_WEST)
    points = west + [p for b in branches[route] for p in b] + west[::-1][1:]
    points.append(CAVE_3WAY_START[:2])
    return np.array(CAVE_3WAY_START, dtype=float), np.array(points, dtype=float)


def cave_3way(folder: str | os.PathLike, *, route: str = "both") -> World:
    """The SubT cave junction ``cave_3way_20m.ply`` on a free route: a validated World.

    Parameters
    ----------
    folder : the folder holding cave_3way_20m.ply.
    route : "both", "north" or "east" (see :func:`cave_3way_route`).

    Returns
    -------
    World — no ``walls`` or ``pillars``: curved rock has no true lines to score
    landmarks against.
    """
    start, points = cave_3way_route(route)
    world = world_from_mesh(
        Path(folder) / CAVE_3WAY, start, points, up="z", source={"route": route}
    )
    validate_world(world)
    return world
