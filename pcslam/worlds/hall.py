"""The ``random`` world: a hall with random boxes and cylinders around a waypoint loop.

The environment of the classic EKF-SLAM simulators (a square arena, scattered landmarks,
a closed loop of waypoints), made 3D: obstacles are solids the lasers see as lines and
round poles.
"""

from __future__ import annotations

import numpy as np

from pcslam import WorldError
from pcslam.worlds.build import (
    Solid,
    box_solid,
    check_params,
    concatenate,
    cylinder,
    rotated_box_solid,
    wall_segments,
)
from pcslam.worlds.world import World

DEFAULTS = {
    "size": 20.0,  # hall is size × size, m
    "height": 3.0,  # floor to ceiling, m
    "n_obstacles": 15,  # boxes and cylinders
    "cylinder_fraction": 0.4,  # share of obstacles that are cylinders
    "box_size": [0.4, 1.5],  # box side range, m
    "cylinder_radius": [0.1, 0.4],  # m
    "obstacle_height": [0.6, 2.5],  # m; all taller than the horizontal laser
    "route_inset": 4.0,  # distance of the loop's straight parts from the walls, m
    "corner_radius": 2.0,  # rounding of the loop's corners, m
    "clearance": 1.0,  # free space between the route and any obstacle, m
    "wall_thickness": 0.2,  # m
}


def _loop(size: float, inset: float, radius: float, per_corner: int = 6) -> np.ndarray:
    """Rounded-rectangle waypoints, anticlockwise, starting mid-way along the south side."""
    lo, hi = inset, size - inset
    r = min(radius, (hi - lo) / 2.0)
    centres = [
        (hi - r, lo + r, -np.pi / 2),
        (hi - r, hi - r, 0.0),
        (lo + r, hi - r, np.pi / 2),
        (lo + r, lo + r, np.pi),
    ]
    pts = []
    for cx, cy, a0 in centres:
        a = a0 + np.linspace(0.0, np.pi / 2, per_corner + 1)
        pts.append(np.c_[cx + r * np.cos(a), cy + r * np.sin(a)])
    pts.append([[size / 2.0, lo]])
    return np.vstack(pts)


def _dist_to_polyline(p: np.ndarray, poly: np.ndarray) -> float:
    a, b = poly[:-1], poly[1:]
    ab = b - a
    s = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + s[:, None] * ab - p, axis=1)))


def random_hall(seed: int = 0, **params) -> World:
    """A square hall with ``n_obstacles`` random boxes and cylinders off a closed loop.

    Obstacles are placed uniformly in the hall and rejected when they come within
    ``clearance`` of the route (a rounded rectangle ``route_inset`` from the walls), within
    0.5 m of a wall, or within 0.3 m of another obstacle. All draws come from ``seed``.

    Parameters
    ----------
    seed : int — obstacle shapes and places.
    **params : see ``DEFAULTS`` (m).

    Returns
    -------
    World — walls include the boxes' sides; pillars are the cylinders.

    Raises
    ------
    WorldError — the obstacles do not fit (ask for fewer, or a smaller clearance).
    """
    p = check_params("random", params, DEFAULTS)
    rng = np.random.default_rng(seed)
    S, H, t = float(p["size"]), float(p["height"]), float(p["wall_thickness"])
    n = int(p["n_obstacles"])
    clearance = float(p["clearance"])
    loop = _loop(S, float(p["route_inset"]), float(p["corner_radius"]))
    start_xy = loop[-1]
    closed = np.vstack([start_xy[None], loop])

    solids: list[Solid] = [
        box_solid((-t, -t, 0), (S + t, 0, H)),
        box_solid((-t, S, 0), (S + t, S + t, H)),
        box_solid((-t, 0, 0), (0, S, H)),
        box_solid((S, 0, 0), (S + t, S, H)),
    ]
    placed: list[tuple[float, float, float]] = []  # x, y, bounding radius
    cylinders: list[tuple[float, float, float, float]] = []  # x, y, r, height
    tries = 0
    while len(placed) < n:
        tries += 1
        if tries > 100 * n + 1000:
            raise WorldError(
                f"world generator 'random': placed only {len(placed)} of {n} obstacles "
                f"with clearance {clearance} m from the route. Ask for fewer obstacles "
                "(params.n_obstacles) or a smaller clearance (params.clearance)."
            )
        is_cyl = rng.random() < float(p["cylinder_fraction"])
        h = rng.uniform(*p["obstacle_height"])
        if is_cyl:
            r = rng.uniform(*p["cylinder_radius"])
            size, yaw, bound = None, 0.0, r
        else:
            size = rng.uniform(*p["box_size"], size=2)
            yaw = rng.uniform(-np.pi, np.pi)
            bound = 0.5 * float(np.hypot(*size))
        xy = rng.uniform(0.0, S, size=2)
        if np.any(xy < bound + 0.5) or np.any(xy > S - bound - 0.5):
            continue
        if _dist_to_polyline(xy, closed) < clearance + bound:
            continue
        if any(np.hypot(xy[0] - q[0], xy[1] - q[1]) < bound + q[2] + 0.3 for q in placed):
            continue
        placed.append((float(xy[0]), float(xy[1]), bound))
        if is_cyl:
            cylinders.append((float(xy[0]), float(xy[1]), float(r), float(h)))
        else:
            solids.append(rotated_box_solid(xy, size, yaw, 0.0, h))

    floor = box_solid((-t, -t, -0.2), (S + t, S + t, 0.0), wall=False)
    ceiling = box_solid((-t, -t, H), (S + t, S + t, H + 0.2), wall=False)
    meshes = [floor.mesh(), ceiling.mesh()] + [s.mesh() for s in solids]
    meshes += [cylinder(x, y, r, 0.0, h) for x, y, r, h in cylinders]
    d = loop[0] - start_xy
    return World(
        name="random",
        mesh=concatenate(meshes),
        start=np.array([start_xy[0], start_xy[1], float(np.arctan2(d[1], d[0]))]),
        route=loop,
        walls=wall_segments(solids, interior=((0.0, 0.0), (S, S))),
        pillars=np.array([c[:3] for c in cylinders], dtype=float).reshape(-1, 3),
        floor_z=0.0,
        source={"generator": "random", "params": dict(p), "seed": int(seed)},
    )
