"""The ``mine`` world: room-and-pillar workings with rough rock ribs and roof."""

from __future__ import annotations

import numpy as np

from pcslam.worlds.build import (
    SmoothNoise,
    box_solid,
    check_params,
    concatenate,
    rough_plane,
    rough_ring,
    wall_segments,
)
from pcslam.worlds.world import World

DEFAULTS = {
    "pillars_x": 4,  # pillars along x
    "pillars_y": 3,  # pillars along y
    "pillar_size": 8.0,  # nominal pillar side, m
    "drift_width": 4.5,  # nominal clear width of drifts and crosscuts, m
    "height": 3.0,  # nominal floor-to-roof, m
    "roughness": 0.1,  # largest displacement of ribs and roof, m
    "rock_grid": 0.35,  # spacing of the rib mesh, m
    "roof_grid": 0.6,  # spacing of the roof mesh, m
}


def mine(seed: int = 0, **params) -> World:
    """Room-and-pillar workings: a grid of rectangular pillars inside outer ribs.

    ``pillars_x × pillars_y`` pillars of side ``pillar_size`` leave drifts (along x) and
    crosscuts (along y) ``drift_width`` wide; outer ribs bound the workings. Pillar and
    rib surfaces are ``rock_grid`` meshes pushed along their normals by smooth noise
    (up to about ``roughness``); the roof is rough too, the floor is flat at z = 0.
    The noise is drawn from ``seed``.

    The default route is a closed loop: along the south drift, up the east one, back
    along the north drift to the middle crosscut, down it and west along the south drift to
    the start — 175 m by default; it grows with the pillar counts (6 × 4 gives 268 m).

    Parameters
    ----------
    seed : int — rock roughness.
    **params : see ``DEFAULTS`` (m).

    Returns
    -------
    World — walls are the nominal (un-displaced) rib and pillar lines.
    """
    p = check_params("mine", params, DEFAULTS)
    rng = np.random.default_rng(seed)
    nx, ny = int(p["pillars_x"]), int(p["pillars_y"])
    ps, dw, H = float(p["pillar_size"]), float(p["drift_width"]), float(p["height"])
    rough, step = float(p["roughness"]), float(p["rock_grid"])
    pitch = ps + dw
    X, Y = nx * pitch + dw, ny * pitch + dw  # clear extent inside the ribs
    ribs_noise = SmoothNoise(rng, rough)
    roof_noise = SmoothNoise(rng, rough)

    meshes = []
    # Ribs run from below the floor into the roof so no crack opens at either edge.
    z0, z1 = -0.1, H + 2.0 * rough
    meshes.append(rough_ring((0.0, 0.0), (X, Y), z0, z1, ribs_noise, step=step, inward=True))
    nominal = [  # nominal ribs as solids outside the workings, for the true wall lines
        box_solid((-1.0, -1.0, 0), (X + 1.0, 0, H)),
        box_solid((-1.0, Y, 0), (X + 1.0, Y + 1.0, H)),
        box_solid((-1.0, 0, 0), (0, Y, H)),
        box_solid((X, 0, 0), (X + 1.0, Y, H)),
    ]
    for i in range(nx):
        for j in range(ny):
            lo = (dw + i * pitch, dw + j * pitch)
            hi = (lo[0] + ps, lo[1] + ps)
            meshes.append(rough_ring(lo, hi, z0, z1, ribs_noise, step=step))
            nominal.append(box_solid((*lo, 0.0), (*hi, H)))
    margin = 2.0 * rough + 0.2  # the floor and roof reach past the displaced ribs
    meshes.append(box_solid((-margin, -margin, -0.2), (X + margin, Y + margin, 0.0)).mesh())
    meshes.append(
        rough_plane(
            (-margin, -margin),
            (X + margin, Y + margin),
            H,
            roof_noise,
            step=float(p["roof_grid"]),
            facing_up=False,
        )
    )

    c = dw / 2.0
    cols = c + pitch * np.arange(nx + 1)  # crosscut centre lines (x)
    rows = c + pitch * np.arange(ny + 1)  # drift centre lines (y)
    xm = cols[(nx + 1) // 2]
    start = np.array([cols[0], rows[0], 0.0])
    route = np.array(
        [
            [cols[-1], rows[0]],
            [cols[-1], rows[-1]],
            [xm, rows[-1]],
            [xm, rows[0]],
            [cols[0], rows[0]],
        ]
    )
    walls = wall_segments(nominal, interior=((0.0, 0.0), (X, Y)))
    return World(
        name="mine",
        mesh=concatenate(meshes),
        start=start,
        route=route,
        walls=walls,
        pillars=np.zeros((0, 3)),
        floor_z=0.0,
        source={"generator": "mine", "params": dict(p), "seed": int(seed)},
    )
