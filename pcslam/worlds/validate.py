"""Checks that a world can be driven: a floor under the start, free space around it, and a
route that does not pass through geometry.

All checks cast rays with :class:`~pcslam.worlds.raycast.RayCaster`: a few per check or
route segment, so validating a world costs little next to simulating it.
"""

from __future__ import annotations

import numpy as np

from pcslam import WorldError
from pcslam.worlds.raycast import RayCaster
from pcslam.worlds.world import World

#: Heights above the floor at which route segments are swept, m: wheel level, the
#: horizontal laser, the robot's body.
SWEEP_HEIGHTS = (0.1, 0.3, 0.6)


def _xy(p) -> str:
    return f"({p[0]:.2f}, {p[1]:.2f})"


def floor_below(caster: RayCaster, x: float, y: float, z_top: float, max_hits: int = 16):
    """Height of the lowest upward-facing surface under ``(x, y)``, or ``None``.

    Walks a vertical ray down from ``z_top`` through every surface it meets (ceiling slabs,
    lintels, table tops) so that a mesh whose floor lies under other geometry still gives
    its floor.

    Parameters
    ----------
    caster : RayCaster
    x, y : float, m.
    z_top : float, m — start of the ray, above the mesh.
    max_hits : int — surfaces to step through at most.

    Returns
    -------
    float or None, m.
    """
    z = float(z_top)
    down = np.array([[0.0, 0.0, -1.0]])
    found = None
    for _ in range(max_hits):
        t, n, _face = caster.cast(np.array([[x, y, z]]), down)
        if not np.isfinite(t[0]):
            break
        z -= float(t[0])
        if n[0, 2] > 0.5:
            found = z
        z -= 1e-4
    return found


def validate_world(world: World, *, clearance: float = 0.3, caster: RayCaster | None = None):
    """Raise :class:`WorldError` if the world cannot be driven as given.

    Checks, in order:

    1. the start pose is in free space: of 64 horizontal rays at ``floor_z + 0.3 m``, most
       must hit front faces, and the nearest hit must be at least ``clearance`` away;
    2. a floor under the start pose: a ray cast down from ``floor_z + 1 m`` hits an
       upward-facing surface within 1.5 m;
    3. every route segment (start → first waypoint, then waypoint to waypoint) is free:
       rays along it at 0.1, 0.3 and 0.6 m above the floor, on its centre line and offset
       sideways by ±``clearance / 2``, hit nothing before its end.

    Parameters
    ----------
    world : World
    clearance : float, m — free space the robot needs around its centre line.
    caster : RayCaster, optional — reuse one already built on ``world.mesh``.

    Raises
    ------
    WorldError — naming the failing pose or segment and where it hits.
    """
    if caster is None:
        caster = RayCaster.from_mesh(world.mesh)
    start = np.asarray(world.start, dtype=float)
    route = np.asarray(world.route, dtype=float).reshape(-1, 2)
    fz = float(world.floor_z)
    sx, sy = float(start[0]), float(start[1])

    n_rays = 64
    ang = np.linspace(-np.pi, np.pi, n_rays, endpoint=False)
    dirs = np.c_[np.cos(ang), np.sin(ang), np.zeros(n_rays)]
    origins = np.tile([sx, sy, fz + 0.3], (n_rays, 1))
    t, n, _ = caster.cast(origins, dirs)
    hit = np.isfinite(t)
    back = hit & (np.einsum("ij,ij->i", n, dirs) > 0.0)
    if hit.any() and back.sum() > 0.5 * hit.sum():
        raise WorldError(
            f"the start pose {_xy(start)} is inside geometry ({int(back.sum())} of "
            f"{int(hit.sum())} rays from it hit the inside of a surface). Move the start "
            "(world.start) into free space."
        )
    if hit.any() and t[hit].min() < clearance:
        i = int(np.argmin(np.where(hit, t, np.inf)))
        where = origins[i] + t[i] * dirs[i]
        raise WorldError(
            f"the start pose {_xy(start)} is {t[i]:.2f} m from geometry at {_xy(where)}, "
            f"closer than the clearance {clearance:.2f} m. Move the start (world.start) "
            "into free space."
        )

    t, n, _ = caster.cast(np.array([[sx, sy, fz + 1.0]]), np.array([[0.0, 0.0, -1.0]]))
    if not np.isfinite(t[0]) or t[0] > 1.5 or n[0, 2] <= 0.5:
        what = (
            "nothing below it"
            if not np.isfinite(t[0])
            else f"the surface below is {t[0] - 1.0:.2f} m under the floor height {fz:.2f} m"
            if n[0, 2] > 0.5
            else "the surface below faces down (the start is inside or under a solid)"
        )
        raise WorldError(
            f"no floor under the start pose {_xy(start)} ({what}). Move the start (world.start) "
            "onto the floor of the mesh, or check the mesh's up axis (world.up) and scale."
        )

    pts = np.vstack([start[None, :2], route])
    offsets = (0.0, -clearance / 2.0, clearance / 2.0)
    for i in range(len(pts) - 1):
        p0, p1 = pts[i], pts[i + 1]
        d = p1 - p0
        length = float(np.linalg.norm(d))
        if length < 1e-9:
            continue
        u = d / length
        side = np.array([-u[1], u[0]])
        o = np.array([[*(p0 + off * side), fz + h] for h in SWEEP_HEIGHTS for off in offsets])
        dirs = np.tile([u[0], u[1], 0.0], (len(o), 1))
        t, _, _ = caster.cast(o, dirs)
        blocked = t < length
        if blocked.any():
            k = int(np.argmin(t))
            where = o[k] + t[k] * dirs[k]
            name = "start -> waypoint 0" if i == 0 else f"waypoint {i - 1} -> waypoint {i}"
            raise WorldError(
                f"route segment {i} ({name}) from {_xy(p0)} to {_xy(p1)} runs into geometry "
                f"at ({where[0]:.2f}, {where[1]:.2f}, {where[2]:.2f}), {t[k]:.2f} m along it "
                f"(swept at {', '.join(f'{h:g}' for h in SWEEP_HEIGHTS)} m above the floor, "
                f"±{clearance / 2:.2f} m sideways). Move or add waypoints (world.route) so "
                "the robot stays in free space."
            )
