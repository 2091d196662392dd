"""The ``office`` world: a corridor ring with rooms off it, a pillared hall, furniture."""

from __future__ import annotations

import numpy as np

from pcslam.worlds.build import (
    Solid,
    box_solid,
    check_params,
    concatenate,
    cylinder,
    wall_segments,
    wall_slab,
)
from pcslam.worlds.world import World

DEFAULTS = {
    "width": 30.0,  # building interior along x, m
    "depth": 20.0,  # building interior along y, m
    "height": 2.8,  # floor to ceiling, m
    "corridor_width": 2.0,  # clear width of the corridor ring, m
    "room_depth": 3.0,  # depth of the rooms along the outer walls, m
    "wall_thickness": 0.15,  # m
    "door_width": 1.0,  # m
    "door_height": 2.1,  # underside of the lintels, m
    "hall_opening": 2.0,  # width of the openings the route drives through into the hall, m
    "pillar_radius": 0.25,  # m
    "rooms_per_side": 5,  # rooms along each long (x) side
    "furniture": True,  # desks and cabinets in the rooms
}


def _furniture(rng: np.random.Generator, lo, hi, back: str, height: float) -> list[Solid]:
    """A cabinet in a back corner and a desk along the back wall of room ``lo``..``hi``.

    ``back`` is the side ('S', 'N', 'W', 'E') of the wall away from the door, so the
    doorway stays clear.
    """
    lo = np.asarray(lo, float)
    hi = np.asarray(hi, float)
    along = 0 if back in "SN" else 1  # axis running along the back wall
    u0, u1 = lo[along], hi[along]
    if u1 - u0 < 3.2:
        return []
    v_back = {"S": lo[1], "N": hi[1], "W": lo[0], "E": hi[0]}[back]
    v_sign = 1.0 if back in "SW" else -1.0

    def rect(ua: float, ub: float, depth: float, top: float) -> Solid:
        va, vb = sorted((v_back, v_back + v_sign * depth))
        lo3 = [0.0, 0.0, 0.0]
        hi3 = [0.0, 0.0, top]
        lo3[along], hi3[along] = ua, ub
        lo3[1 - along], hi3[1 - along] = va, vb
        return box_solid(lo3, hi3)

    cab_w, desk_w = 1.0, 1.6
    if rng.random() < 0.5:
        cab = rect(u0, u0 + cab_w, 0.5, min(1.9, height - 0.2))
        d0 = rng.uniform(u0 + cab_w + 0.2, u1 - desk_w - 0.1)
    else:
        cab = rect(u1 - cab_w, u1, 0.5, min(1.9, height - 0.2))
        d0 = rng.uniform(u0 + 0.1, u1 - cab_w - 0.2 - desk_w)
    return [cab, rect(d0, d0 + desk_w, 0.8, 0.75)]


def office(seed: int = 0, **params) -> World:
    """An office floor: a corridor ring, rooms inside and along the outer walls, a hall.

    The corridor ring (clear width ``corridor_width``) runs ``room_depth`` m inside the
    outer walls. Rooms line the outside of the ring; inside it lie a hall with four round
    pillars (reached through two wide openings) and two rooms. Every room has a door
    (``door_width``, lintel from ``door_height`` to the ceiling). Furniture positions and
    small pillar offsets are drawn from ``seed``.

    The default route drives the ring once anticlockwise, then crosses the hall between the
    pillars and drives the north, east and south corridors again back to the start: a
    closed loop of about 126 m.

    Parameters
    ----------
    seed : int — furniture and pillar jitter.
    **params : see ``DEFAULTS`` (lengths in m).

    Returns
    -------
    World
    """
    p = check_params("office", params, DEFAULTS)
    rng = np.random.default_rng(seed)
    W, D, H = float(p["width"]), float(p["depth"]), float(p["height"])
    t, cw, rd = float(p["wall_thickness"]), float(p["corridor_width"]), float(p["room_depth"])
    dw, dh = float(p["door_width"]), float(p["door_height"])
    a = rd + t  # corridor outer face
    b = a + cw  # corridor inner face
    ib = b + t  # inner block clear edge
    c = a + cw / 2.0  # corridor centre line
    n_rooms = int(p["rooms_per_side"])

    def slab(p0, p1, doors=()):
        return wall_slab(p0, p1, thickness=t, height=H, doors=doors, door_height=dh)

    solids: list[Solid] = []
    # Outer walls, outside the interior, overlapping at the corners.
    solids += [
        box_solid((-t, -t, 0), (W + t, 0, H)),
        box_solid((-t, D, 0), (W + t, D + t, H)),
        box_solid((-t, 0, 0), (0, D, H)),
        box_solid((W, 0, 0), (W + t, D, H)),
    ]
    # Corridor outer walls, with a door into each perimeter room. Corner rooms get their
    # door pulled in so it opens onto the corridor, not onto the crossing wall.
    margin = dw / 2.0 + 0.3
    room_x = np.linspace(0.0, W, n_rooms + 1)
    door_x = np.clip((room_x[:-1] + room_x[1:]) / 2.0, a + margin, W - a - margin)
    solids += slab((0, rd + t / 2), (W, rd + t / 2), [(x, dw) for x in door_x])
    solids += slab((0, D - rd - t / 2), (W, D - rd - t / 2), [(x, dw) for x in door_x])
    side_y = np.array([(a + D / 2) / 2, (D / 2 + D - a) / 2])
    solids += slab((rd + t / 2, rd), (rd + t / 2, D - rd), [(y - rd, dw) for y in side_y])
    solids += slab((W - rd - t / 2, rd), (W - rd - t / 2, D - rd), [(y - rd, dw) for y in side_y])
    # Partitions between perimeter rooms.
    for x in room_x[1:-1]:
        solids.append(box_solid((x - t / 2, 0, 0), (x + t / 2, rd, H)))
        solids.append(box_solid((x - t / 2, D - rd, 0), (x + t / 2, D, H)))
    for x0, x1 in ((0.0, rd), (W - rd, W)):
        solids.append(box_solid((x0, D / 2 - t / 2, 0), (x1, D / 2 + t / 2, H)))

    # Inner block: hall (west) and two rooms (east) behind the corridor's inner walls.
    hx = ib + 0.5 * (W - 2 * ib)  # partition between hall and inner rooms
    xc = (ib + hx) / 2.0  # where the route crosses the hall
    rx = (hx + t + W - ib) / 2.0  # inner room doors
    inner_doors = [(xc - b, float(p["hall_opening"])), (rx - b, dw)]
    solids += slab((b, b + t / 2), (W - b, b + t / 2), inner_doors)
    solids += slab((b, D - b - t / 2), (W - b, D - b - t / 2), inner_doors)
    solids += slab((b + t / 2, b), (b + t / 2, D - b))
    solids += slab((W - b - t / 2, b), (W - b - t / 2, D - b))
    solids += slab((hx + t / 2, b), (hx + t / 2, D - b), [((ib + D / 2) / 2 - b, dw)])
    solids.append(box_solid((hx, D / 2 - t / 2, 0), (W - b, D / 2 + t / 2, H)))

    if p["furniture"]:
        for k in range(n_rooms):
            x0 = room_x[k] + (t / 2 if k > 0 else 0.0)
            x1 = room_x[k + 1] - (t / 2 if k < n_rooms - 1 else 0.0)
            solids += _furniture(rng, (x0, 0.0), (x1, rd), "S", H)
            solids += _furniture(rng, (x0, D - rd), (x1, D), "N", H)
        for y0, y1 in ((a, D / 2 - t / 2), (D / 2 + t / 2, D - a)):
            solids += _furniture(rng, (0.0, y0), (rd, y1), "W", H)
            solids += _furniture(rng, (W - rd, y0), (W, y1), "E", H)
        for y0, y1 in ((ib, D / 2 - t / 2), (D / 2 + t / 2, D - ib)):
            solids += _furniture(rng, (hx + t, y0), (W - ib, y1), "E", H)

    r = float(p["pillar_radius"])
    # Pillars 2.2 m either side of the route (less in a small hall), clear of the walls.
    off = min(2.2, (hx - ib) / 2.0 - 1.0)
    base = np.array(
        [
            [xc - off, D / 2 - off],
            [xc + off, D / 2 - off],
            [xc - off, D / 2 + off],
            [xc + off, D / 2 + off],
        ]
    )
    centres = base + rng.uniform(-0.2, 0.2, size=base.shape)
    pillars = np.c_[centres, np.full(len(centres), r)]

    floor = box_solid((-t, -t, -0.2), (W + t, D + t, 0.0), wall=False)
    ceiling = box_solid((-t, -t, H), (W + t, D + t, H + 0.2), wall=False)
    meshes = [floor.mesh(), ceiling.mesh()] + [s.mesh() for s in solids]
    meshes += [cylinder(x, y, r, 0.0, H) for x, y, _ in pillars]

    xs = 0.27 * W
    route = np.array(
        [
            [W - c, c],
            [W - c, D - c],
            [c, D - c],
            [c, c],  # first lap
            [xc, c],
            [xc, D - c],  # through the hall, between the pillars
            [W - c, D - c],
            [W - c, c],
            [xs, c],  # back along north, east, south
        ]
    )
    return World(
        name="office",
        mesh=concatenate(meshes),
        start=np.array([xs, c, 0.0]),
        route=route,
        walls=wall_segments(solids, interior=((0.0, 0.0), (W, D))),
        pillars=pillars,
        floor_z=0.0,
        source={"generator": "office", "params": dict(p), "seed": int(seed)},
    )
