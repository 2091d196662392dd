"""The ``office`` world: a corridor ring with rooms off it, a pillared hall, furniture."""

from __future__ import annotations

from dataclasses import dataclass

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


@dataclass(frozen=True)
class _Plan:
    """The floor plan's dimensions (m), from the parameters: the building, the corridor
    ring's faces, the inner block's partition and where the route crosses the hall."""

    W: float  # interior along x
    D: float  # interior along y
    H: float  # floor to ceiling
    t: float  # wall thickness
    cw: float  # corridor clear width
    rd: float  # perimeter room depth
    dw: float  # door width
    dh: float  # door (lintel underside) height
    n_rooms: int  # rooms along each long side

    @property
    def a(self) -> float:
        """Corridor outer face."""
        return self.rd + self.t

    @property
    def b(self) -> float:
        """Corridor inner face."""
        return self.a + self.cw

    @property
    def ib(self) -> float:
        """Inner block clear edge."""
        return self.b + self.t

    @property
    def c(self) -> float:
        """Corridor centre line."""
        return self.a + self.cw / 2.0

    @property
    def hx(self) -> float:
        """Partition between the hall (west) and the inner rooms (east)."""
        return self.ib + 0.5 * (self.W - 2 * self.ib)

    @property
    def xc(self) -> float:
        """Where the route crosses the hall."""
        return (self.ib + self.hx) / 2.0

    @property
    def room_x(self) -> np.ndarray:
        """Partitions of the perimeter rooms along x, the building's ends included."""
        return np.linspace(0.0, self.W, self.n_rooms + 1)

    def slab(self, p0, p1, doors=()) -> list[Solid]:
        """A full-height wall from ``p0`` to ``p1`` with ``(offset, width)`` doors."""
        return wall_slab(p0, p1, thickness=self.t, height=self.H, doors=doors, door_height=self.dh)


def _perimeter(q: _Plan) -> list[Solid]:
    """Outer walls, the corridor ring's outer walls with a door into each perimeter room,
    and the partitions between those rooms."""
    W, D, H, t, rd, a, dw = q.W, q.D, q.H, q.t, q.rd, q.a, q.dw
    # Outer walls, outside the interior, overlapping at the corners.
    solids = [
        box_solid((-t, -t, 0), (W + t, 0, H)),
        box_solid((-t, D, 0), (W + t, D + t, H)),
        box_solid((-t, 0, 0), (0, D, H)),
        box_solid((W, 0, 0), (W + t, D, H)),
    ]
    # Corner rooms get their door pulled in so it opens onto the corridor, not onto the
    # crossing wall.
    margin = dw / 2.0 + 0.3
    room_x = q.room_x
    door_x = np.clip((room_x[:-1] + room_x[1:]) / 2.0, a + margin, W - a - margin)
    solids += q.slab((0, rd + t / 2), (W, rd + t / 2), [(x, dw) for x in door_x])
    solids += q.slab((0, D - rd - t / 2), (W, D - rd - t / 2), [(x, dw) for x in door_x])
    side_y = np.array([(a + D / 2) / 2, (D / 2 + D - a) / 2])
    solids += q.slab((rd + t / 2, rd), (rd + t / 2, D - rd), [(y - rd, dw) for y in side_y])
    solids += q.slab((W - rd - t / 2, rd), (W - rd - t / 2, D - rd), [(y - rd, dw) for y in side_y])
    for x in room_x[1:-1]:
        solids.append(box_solid((x - t / 2, 0, 0), (x + t / 2, rd, H)))
        solids.append(box_solid((x - t / 2, D - rd, 0), (x + t / 2, D, H)))
    for x0, x1 in ((0.0, rd), (W - rd, W)):
        solids.append(box_solid((x0, D / 2 - t / 2, 0), (x1, D / 2 + t / 2, H)))
    return solids


def _inner_block(q: _Plan, hall_opening: float) -> list[Solid]:
    """The hall (west) and two rooms (east) behind the corridor's inner walls."""
    W, D, H, t, b, ib, hx, dw = q.W, q.D, q.H, q.t, q.b, q.ib, q.hx, q.dw
    rx = (hx + t + W - ib) / 2.0  # inner room doors
    inner_doors = [(q.xc - b, hall_opening), (rx - b, dw)]
    solids = q.slab((b, b + t / 2), (W - b, b + t / 2), inner_doors)
    solids += q.slab((b, D - b - t / 2), (W - b, D - b - t / 2), inner_doors)
    solids += q.slab((b + t / 2, b), (b + t / 2, D - b))
    solids += q.slab((W - b - t / 2, b), (W - b - t / 2, D - b))
    solids += q.slab((hx + t / 2, b), (hx + t / 2, D - b), [((ib + D / 2) / 2 - b, dw)])
    solids.append(box_solid((hx, D / 2 - t / 2, 0), (W - b, D / 2 + t / 2, H)))
    return solids


def _rooms_furniture(rng: np.random.Generator, q: _Plan) -> list[Solid]:
    """Furniture in every room: the perimeter rooms south, north, west and east, then the
    inner rooms (the draws in this order)."""
    W, D, H, t, rd, a, ib, hx = q.W, q.D, q.H, q.t, q.rd, q.a, q.ib, q.hx
    room_x, n_rooms = q.room_x, q.n_rooms
    solids: list[Solid] = []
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
    return solids


def _pillars(rng: np.random.Generator, q: _Plan, r: float) -> np.ndarray:
    """The hall's four pillars ``(x, y, radius)``: 2.2 m either side of the route (less
    in a small hall), clear of the walls, jittered."""
    xc, D = q.xc, q.D
    off = min(2.2, (q.hx - q.ib) / 2.0 - 1.0)
    base = np.array(
        [
            [xc - off, D / 2 - off],
            [xc + off, D / 2 - off],
            [xc - off, D / 2 + off],
            [xc + off, D / 2 + off],
        ]
    )
    centres = base + rng.uniform(-0.2, 0.2, size=base.shape)
    return np.c_[centres, np.full(len(centres), r)]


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
    q = _Plan(
        W=float(p["width"]),
        D=float(p["depth"]),
        H=float(p["height"]),
        t=float(p["wall_thickness"]),
        cw=float(p["corridor_width"]),
        rd=float(p["room_depth"]),
        dw=float(p["door_width"]),
        dh=float(p["door_height"]),
        n_rooms=int(p["rooms_per_side"]),
    )
    W, D, H, t, c, xc = q.W, q.D, q.H, q.t, q.c, q.xc
    solids = _perimeter(q) + _inner_block(q, float(p["hall_opening"]))
    if p["furniture"]:
        solids += _rooms_furniture(rng, q)
    r = float(p["pillar_radius"])
    pillars = _pillars(rng, q, r)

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
