"""The ``corridor_loop`` world: a long, plain rectangular corridor ring.

Built to make scan matching degenerate: along the straights every horizontal scan looks
the same, so only the wheels (and the corners) constrain motion along the corridor.
"""

from __future__ import annotations

import numpy as np

from pcslam.worlds.build import box_solid, check_params, concatenate, wall_segments
from pcslam.worlds.world import World

DEFAULTS = {
    "length": 80.0,  # outer clear size along x, m
    "width": 12.0,  # outer clear size along y, m
    "corridor_width": 2.0,  # clear width, m
    "height": 2.5,  # floor to ceiling, m
    "wall_thickness": 0.2,  # m
}


def corridor_loop(seed: int = 0, **params) -> World:
    """A rectangular corridor ring with plain walls and no doors.

    The corridor's outer faces bound ``0..length × 0..width``; the ring is
    ``corridor_width`` wide, with a solid block inside. Nothing is random: ``seed`` is
    accepted (and recorded) so every generator has the same signature.

    Parameters
    ----------
    seed : int — unused.
    **params : see ``DEFAULTS`` (m).

    Returns
    -------
    World — route: the ring's centre line, anticlockwise, closed (176 m by default).
    """
    p = check_params("corridor_loop", params, DEFAULTS)
    L, Wd = float(p["length"]), float(p["width"])
    cw, H, t = float(p["corridor_width"]), float(p["height"]), float(p["wall_thickness"])
    solids = [
        box_solid((-t, -t, 0), (L + t, 0, H)),
        box_solid((-t, Wd, 0), (L + t, Wd + t, H)),
        box_solid((-t, 0, 0), (0, Wd, H)),
        box_solid((L, 0, 0), (L + t, Wd, H)),
        box_solid((cw, cw, 0), (L - cw, Wd - cw, H)),  # the block the ring runs around
    ]
    floor = box_solid((-t, -t, -0.2), (L + t, Wd + t, 0.0), wall=False)
    ceiling = box_solid((-t, -t, H), (L + t, Wd + t, H + 0.2), wall=False)
    c = cw / 2.0
    start = np.array([L / 2.0, c, 0.0])
    route = np.array([[L - c, c], [L - c, Wd - c], [c, Wd - c], [c, c], [L / 2.0, c]])
    return World(
        name="corridor_loop",
        mesh=concatenate([floor.mesh(), ceiling.mesh()] + [s.mesh() for s in solids]),
        start=start,
        route=route,
        walls=wall_segments(solids, interior=((0.0, 0.0), (L, Wd))),
        pillars=np.zeros((0, 3)),
        floor_z=0.0,
        source={"generator": "corridor_loop", "params": dict(p), "seed": int(seed)},
    )
