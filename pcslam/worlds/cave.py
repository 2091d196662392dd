"""The ``cave`` world: natural-rock drifts on a graph with junctions and two loops.

A natural cave has no straight walls, so this world is built as rock, not as walls: a
signed field over a voxel grid (positive in rock, negative in the open) whose zero level
marching cubes turns into one closed surface of floor, ribs and roof. Each drift is a
curved centre line with a cross-section (a super-ellipse: near-vertical ribs at the
lasers' height, an arched roof); the open space is the union of the drifts, so where
drifts meet they merge into one junction with no rock left inside either. Rough rock is
seeded noise on that field, bounded by a roughness that itself varies over the cave.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree
from scipy.special import ndtr

from pcslam import WorldError
from pcslam.worlds.build import SmoothNoise, check_params
from pcslam.worlds.world import World

DEFAULTS = {
    "spacing_x": 50.0,  # nominal distance between junctions west to east, m
    "spacing_y": 36.0,  # nominal distance between junctions south to north, m
    "jitter": 0.15,  # junctions moved by up to this fraction of the spacing
    "meander": 0.3,  # sideways swing of a drift's bends, fraction of the bend spacing
    "spurs": 2,  # dead-end side drifts off the corners (0-4)
    "width_min": 2.0,  # clear width of the drifts at the lasers' height, m
    "width_max": 6.0,
    "height_min": 2.5,  # floor to crown, m
    "height_max": 4.0,
    "roughness_min": 0.1,  # largest displacement of the rock surface, m (varies over the cave)
    "roughness_max": 0.5,
    "wavelength_min": 0.5,  # shortest and longest wavelengths of the rock relief, m
    "wavelength_max": 3.0,
    "floor_relief": 0.08,  # largest rise or dip of the floor, m (long, gentle waves)
    "grid": 0.25,  # voxel size of the surface, m
}

#: Junction lattice: 3 x 2 junctions, every neighbouring pair joined (two loops side by
#: side sharing the middle drift).
NODES_X, NODES_Y = 3, 2
#: Exponent of the super-ellipse cross-section: 2 is an ellipse; higher keeps the ribs
#: upright for longer before the roof arches over.
PROFILE_EXPONENT = 3.0
#: Sampling step of the centre lines, m: distances to the samples are within a
#: millimetre of those to the curve for any point of a rib.
CENTRE_STEP = 0.1
#: Spacing of the route's waypoints along the centre lines, m: close enough that a chord
#: stays on the curve to a few centimetres.
ROUTE_STEP = 1.5
#: The start lies this far along the first drift, m, on a floor kept flat around it.
START_OFFSET = 5.0
#: Lengths of a dead-end spur, m.
SPUR_LENGTH = (8.0, 15.0)
#: Wavelengths of the slowly varying fields (width, height, roughness; floor), m.
SLOW_WAVELENGTHS = (15.0, 50.0)
FLOOR_WAVELENGTHS = (6.0, 20.0)
#: floor_relief must stay below this, m (less than the lowest height validation sweeps).
MAX_FLOOR_RELIEF = 0.09
#: Rock to keep between two drifts that do not meet, m.
MIN_PILLAR = 1.0


@dataclass(frozen=True, eq=False)
class Drift:
    """One drift: its centre line and cross-section along it.

    Attributes
    ----------
    ends : (int, int) — junction indices at the first and last point; -1 for a dead end.
    points : (n, 2) float, m — centre line, every ~``CENTRE_STEP``.
    s : (n,) float, m — arc length along it.
    width : (n,) float, m — nominal clear width at the lasers' height.
    height : (n,) float, m — nominal floor-to-crown height.
    """

    ends: tuple[int, int]
    points: np.ndarray
    s: np.ndarray
    width: np.ndarray
    height: np.ndarray


@dataclass(frozen=True, eq=False)
class CaveLayout:
    """The plan of a cave before any rock is made: junctions, drifts and the route.

    Attributes
    ----------
    nodes : (m, 2) float, m — junction (and bend) positions.
    drifts : tuple of Drift.
    walk : tuple of (drift index, forward) — the closed tour the route follows.
    start : (3,) float — start pose.
    route : (k, 2) float, m — waypoints along the walk, back to the start.
    params : dict — the merged parameters.
    """

    nodes: np.ndarray
    drifts: tuple[Drift, ...]
    walk: tuple[tuple[int, bool], ...]
    start: np.ndarray
    route: np.ndarray
    params: dict

    def degree(self) -> np.ndarray:
        """(m,) int — drifts meeting at each node (3 or more: a junction)."""
        deg = np.zeros(len(self.nodes), dtype=int)
        for d in self.drifts:
            for e in d.ends:
                if e >= 0:
                    deg[e] += 1
        return deg

    def loops(self) -> int:
        """Independent loops of the drift graph (edges - nodes + components)."""
        edges = [d.ends for d in self.drifts if min(d.ends) >= 0]
        parent = list(range(len(self.nodes)))

        def find(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        cycles = 0
        for a, b in edges:
            ra, rb = find(a), find(b)
            if ra == rb:
                cycles += 1
            else:
                parent[ra] = rb
        return cycles


def _check(p: dict) -> None:
    """Reject parameters that cannot make a drivable cave, naming them."""
    for key, value in p.items():
        try:
            number = float(value)
        except (TypeError, ValueError):
            number = float("nan")
        if not np.isfinite(number):
            raise WorldError(f"world generator 'cave': {key} must be a number, not {value!r}.")
    pairs = (("width", 0.5), ("height", 1.5), ("roughness", 0.0), ("wavelength", 0.05))
    for name, least in pairs:
        lo, hi = float(p[f"{name}_min"]), float(p[f"{name}_max"])
        if not least <= lo <= hi:
            raise WorldError(
                f"world generator 'cave': {name}_min ({lo:g}) and {name}_max ({hi:g}) must "
                f"satisfy {least:g} <= {name}_min <= {name}_max."
            )
    clear = float(p["width_min"]) - 2.0 * float(p["roughness_max"])
    if clear < 1.0:
        raise WorldError(
            f"world generator 'cave': width_min {p['width_min']:g} m less twice "
            f"roughness_max {p['roughness_max']:g} m leaves {clear:.2f} m where the rock "
            "bulges on both sides; the robot needs 1 m. Raise width_min or lower roughness_max."
        )
    if float(p["height_min"]) - float(p["roughness_max"]) < 1.5:
        raise WorldError(
            "world generator 'cave': height_min less roughness_max must leave 1.5 m of "
            "headroom for the robot and its vertical laser."
        )
    grid = float(p["grid"])
    if not (0.05 <= grid <= 0.5 * float(p["width_min"])):
        raise WorldError(
            f"world generator 'cave': grid {grid:g} m must be between 0.05 m and half of "
            "width_min (smaller grids make many more faces)."
        )
    if not (0.0 <= float(p["floor_relief"]) < MAX_FLOOR_RELIEF):
        # validate_world sweeps the route from 0.1 m above the start's floor: a floor
        # rising that far would read as an obstacle.
        raise WorldError(
            f"world generator 'cave': floor_relief must be at least 0 and below "
            f"{MAX_FLOOR_RELIEF:g} m (the route is checked for obstacles from 0.1 m above "
            "the floor at the start)."
        )
    if not (0.0 <= float(p["jitter"]) <= 0.3 and 0.0 <= float(p["meander"]) <= 0.4):
        raise WorldError("world generator 'cave': jitter must be 0-0.3 and meander 0-0.4.")
    if float(p["spurs"]) not in (0, 1, 2, 3, 4):
        raise WorldError("world generator 'cave': spurs must be a whole number 0 to 4.")
    span = min(float(p["spacing_x"]), float(p["spacing_y"]))
    if span < 2.0 * float(p["width_max"]) + 10.0:
        raise WorldError(
            f"world generator 'cave': spacing_x and spacing_y must be at least twice "
            f"width_max plus 10 m ({2.0 * float(p['width_max']) + 10.0:g} m) so drifts that "
            "do not meet stay apart."
        )


def _slow_field(rng: np.random.Generator, lo: float, hi: float):
    """A smooth 2D field with values spread evenly over ``[lo, hi]``."""
    noise = SmoothNoise(rng, 1.0, SLOW_WAVELENGTHS, n_waves=12)

    def field(xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        # SmoothNoise(1.0) has standard deviation 1/2: 2N is near standard normal, and its
        # normal CDF is near uniform on [0, 1].
        u = ndtr(2.0 * noise(np.c_[xy, np.zeros(len(xy))]))
        return lo + (hi - lo) * u

    return field


def _curve(ctrl: np.ndarray) -> np.ndarray:
    """A smooth curve through control points, resampled every ~``CENTRE_STEP``."""
    chord = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(ctrl, axis=0), axis=1))]
    spline = CubicSpline(chord, ctrl, bc_type="natural")
    dense = spline(np.linspace(0.0, chord[-1], max(8, int(np.ceil(chord[-1] / 0.02)))))
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))]
    n = max(2, int(np.ceil(s[-1] / CENTRE_STEP)) + 1)
    t = np.linspace(0.0, s[-1], n)
    return np.c_[np.interp(t, s, dense[:, 0]), np.interp(t, s, dense[:, 1])]


def _bends(rng: np.random.Generator, a: np.ndarray, b: np.ndarray, meander: float) -> np.ndarray:
    """Control points from ``a`` to ``b`` with seeded sideways bends every ~12 m."""
    d = b - a
    length = float(np.linalg.norm(d))
    k = max(1, int(round(length / 12.0)))
    side = np.array([-d[1], d[0]]) / length
    t = (np.arange(1, k + 1) + rng.uniform(-0.2, 0.2, k)) / (k + 1)
    off = rng.uniform(-1.0, 1.0, k) * meander * length / (k + 1)
    return np.vstack([a, a + t[:, None] * d + off[:, None] * side, b])


def cave_layout(seed: int = 0, **params) -> CaveLayout:
    """The plan of :func:`cave` for ``seed``: junctions, drift centre lines, widths, route.

    Parameters and seed as for :func:`cave`; the same seed gives the same plan, which
    :func:`cave` then turns into rock.
    """
    p = check_params("cave", params, DEFAULTS)
    _check(p)
    rng = np.random.default_rng(seed)
    sx, sy = float(p["spacing_x"]), float(p["spacing_y"])
    jit = float(p["jitter"])
    ij = np.array([(i, j) for j in range(NODES_Y) for i in range(NODES_X)], dtype=float)
    nodes = ij * [sx, sy] + rng.uniform(-jit, jit, ij.shape) * [sx, sy]

    def node(i: int, j: int) -> int:
        return j * NODES_X + i

    edges = [(node(i, j), node(i + 1, j)) for j in range(NODES_Y) for i in range(NODES_X - 1)]
    edges += [(node(i, 0), node(i, 1)) for i in range(NODES_X)]
    width = _slow_field(rng, float(p["width_min"]), float(p["width_max"]))
    height = _slow_field(rng, float(p["height_min"]), float(p["height_max"]))
    lines = [
        (_curve(_bends(rng, nodes[a], nodes[b], float(p["meander"]))), (a, b)) for a, b in edges
    ]

    # Spurs leave a corner into the widest gap between its drifts, so they stay apart.
    corners = [
        node(0, 0),
        node(NODES_X - 1, 0),
        node(NODES_X - 1, NODES_Y - 1),
        node(0, NODES_Y - 1),
    ]
    for c in sorted(rng.choice(4, size=int(p["spurs"]), replace=False).tolist()):
        at = nodes[corners[c]]
        ang = np.sort(
            [_leaving(pts, ends, corners[c]) for pts, ends in lines if corners[c] in ends]
        )
        gaps = np.diff(np.r_[ang, ang[0] + 2.0 * np.pi])
        k = int(np.argmax(gaps))
        heading = ang[k] + gaps[k] / 2.0 + rng.uniform(-0.4, 0.4)
        tip = at + rng.uniform(*SPUR_LENGTH) * np.array([np.cos(heading), np.sin(heading)])
        ctrl = _bends(rng, at, tip, float(p["meander"]))
        lines.append((_curve(ctrl), (corners[c], -1)))

    drifts = []
    for pts, ends in lines:
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
        drifts.append(Drift(ends, pts, s, width(pts), height(pts)))
    _check_apart(drifts, nodes, float(p["roughness_max"]))

    # The tour: a figure of eight through both loops, the middle drift twice (both times
    # northwards), so it turns both ways at both middle junctions and never U-turns.
    by_ends = {d.ends: k for k, d in enumerate(drifts)}

    def leg(a: int, b: int) -> tuple[int, bool]:
        return (by_ends[(a, b)], True) if (a, b) in by_ends else (by_ends[(b, a)], False)

    tour = [node(0, 0), node(1, 0), node(1, 1), node(2, 1), node(2, 0)]
    tour += [node(1, 0), node(1, 1), node(0, 1), node(0, 0)]
    walk = tuple(leg(a, b) for a, b in zip(tour[:-1], tour[1:], strict=True))
    path = [drifts[k].points if fwd else drifts[k].points[::-1] for k, fwd in walk]
    loop = np.vstack([path[0]] + [q[1:] for q in path[1:]])
    start, route = _route(loop)
    return CaveLayout(nodes, tuple(drifts), walk, start, route, dict(p))


def _leaving(points: np.ndarray, ends: tuple[int, int], n: int) -> float:
    """Heading, rad, in which a centre line leaves node ``n`` (towards a point ~6 m along)."""
    pts = points if ends[0] == n else points[::-1]
    k = min(len(pts) - 1, int(round(6.0 / CENTRE_STEP)))
    d = pts[k] - pts[0]
    return float(np.arctan2(d[1], d[0]))


def _check_apart(drifts: list[Drift], nodes_at: np.ndarray, rough: float) -> None:
    """Drifts that do not meet must keep rock between them (else they would merge)."""
    trees = [cKDTree(d.points) for d in drifts]
    for i in range(len(drifts)):
        for j in range(i + 1, len(drifts)):
            a, b = drifts[i], drifts[j]
            dist, k = trees[j].query(a.points)
            need = (a.width + b.width[k]) / 2.0 + 2.0 * rough + MIN_PILLAR
            ok = dist >= need
            for n in set(a.ends) & set(b.ends) - {-1}:
                # Drifts leaving a shared junction at 30 degrees or more are this far apart
                # once ``2 need`` from it; nearer, they are meant to merge.
                ok |= np.linalg.norm(a.points - nodes_at[n], axis=1) < 2.0 * need
            if not ok.all():
                raise WorldError(
                    "world generator 'cave': two drifts come too close to keep rock between "
                    "them; raise spacing_x/spacing_y or lower jitter/meander (or try another "
                    "seed)."
                )


def _route(loop: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start pose and waypoints: the closed tour from ``START_OFFSET`` m along it, back there."""
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(loop, axis=0), axis=1))]
    total = s[-1]
    n = int(np.ceil(total / ROUTE_STEP))
    t = (START_OFFSET + np.linspace(0.0, total, n + 1)) % total
    t[-1] = t[0]  # exactly back at the start
    pts = np.c_[np.interp(t, s, loop[:, 0]), np.interp(t, s, loop[:, 1])]
    ahead = (
        np.interp(START_OFFSET + 0.5, s, loop[:, 0]),
        np.interp(START_OFFSET + 0.5, s, loop[:, 1]),
    )
    theta = float(np.arctan2(ahead[1] - pts[0, 1], ahead[0] - pts[0, 0]))
    return np.array([pts[0, 0], pts[0, 1], theta]), pts[1:]


def _floor(rng: np.random.Generator, relief: float, start: np.ndarray):
    """Floor height: gentle bounded waves, exactly flat within 1 m of the start."""
    noise = SmoothNoise(rng, 1.0, FLOOR_WAVELENGTHS, n_waves=12)

    def floor(xy: np.ndarray) -> np.ndarray:
        z = relief * np.tanh(2.0 * noise(np.c_[xy, np.zeros(len(xy))]))
        r = np.linalg.norm(xy - start[:2], axis=1)
        u = np.clip((r - 1.0) / 2.0, 0.0, 1.0)
        return z * u * u * (3.0 - 2.0 * u)  # smoothstep: the floor_z of 0 is exact

    return floor


def _section(d: np.ndarray, h: np.ndarray, half: np.ndarray, crown: np.ndarray) -> np.ndarray:
    """Signed distance (first order) to the super-ellipse cross-section, positive outside.

    ``d``: distance from the centre line, ``h``: height above the floor (>= 0), ``half``:
    half the width, ``crown``: floor-to-crown height; all m, broadcasting.
    """
    pe = PROFILE_EXPONENT
    u, v = d / half, h / crown
    g = (u**pe + v**pe) ** (1.0 / pe)
    gs = np.maximum(g, 1e-9)
    # |grad g| is constant along rays from the centre; evaluate it on the unit curve.
    uu, vv = np.where(g > 1e-9, u / gs, 1.0), v / gs
    grad = np.sqrt((uu ** (pe - 1) / half) ** 2 + (vv ** (pe - 1) / crown) ** 2)
    return (g - 1.0) / grad


def cave(seed: int = 0, **params) -> World:
    """A natural-rock cave: curved drifts of varying width, two loops, junctions, spurs.

    Six junctions on a jittered 3 x 2 lattice (``spacing_x`` by ``spacing_y``) are joined
    by curved drifts (splines through seeded bends); ``spurs`` dead-end drifts leave the
    corners. Along every drift the clear width (``width_min`` .. ``width_max``), the
    crown height and the roughness of the rock (``roughness_min`` .. ``roughness_max``,
    relief of ``wavelength_min`` .. ``wavelength_max``) vary smoothly over tens of metres,
    so one cave holds narrow rough squeezes and wide smooth galleries. The floor rises
    and dips by up to ``floor_relief`` in long waves. Everything is drawn from ``seed``.

    The route is a figure of eight over every drift between junctions (the middle one
    twice), closing both loops and passing every junction, about 4 (spacing_x +
    spacing_y) long — over 300 m by default.

    Parameters
    ----------
    seed : int
    **params : see ``DEFAULTS``.

    Returns
    -------
    World — ``walls`` and ``pillars`` are empty: rock has no true lines or circles to
    score landmarks against. :func:`cave_layout` gives the drifts' centre lines and
    nominal widths.
    """
    layout = cave_layout(seed, **params)
    mesh = cave_mesh(layout, seed)
    return World(
        name="cave",
        mesh=mesh,
        start=layout.start,
        route=layout.route,
        walls=np.zeros((0, 2, 2)),
        pillars=np.zeros((0, 3)),
        floor_z=0.0,
        source={"generator": "cave", "params": dict(layout.params), "seed": int(seed)},
    )


def cave_mesh(layout: CaveLayout, seed: int) -> trimesh.Trimesh:
    """The rock surface of ``layout``: floor, ribs and roof as one closed mesh.

    The noise is drawn from its own stream of ``seed`` (after the layout's), so a change
    to the plan's draws does not reshuffle the rock.
    """
    from skimage.measure import marching_cubes

    p = layout.params
    rng = np.random.default_rng([int(seed), 1])
    grid = float(p["grid"])
    a_lo, a_hi = float(p["roughness_min"]), float(p["roughness_max"])
    relief = SmoothNoise(rng, 1.0, (float(p["wavelength_min"]), float(p["wavelength_max"])), 48)
    amp = SmoothNoise(rng, 1.0, SLOW_WAVELENGTHS, n_waves=12)
    floor = _floor(rng, float(p["floor_relief"]), layout.start)

    w_max = max(float(d.width.max()) for d in layout.drifts)
    h_max = max(float(d.height.max()) for d in layout.drifts)
    fr = float(p["floor_relief"])
    reach = w_max / 2.0 + a_hi + 3.0 * grid  # widest the open space gets from a centre line
    allp = np.vstack([d.points for d in layout.drifts])
    lo = np.floor((allp.min(axis=0) - reach - grid) / grid) * grid
    hi = allp.max(axis=0) + reach + grid
    nx, ny = (int(np.ceil((hi - lo)[k] / grid)) + 1 for k in range(2))
    z0 = -fr - 3.0 * grid
    nz = int(np.ceil((fr + h_max + a_hi + 3.0 * grid - z0) / grid)) + 1
    xs = lo[0] + grid * np.arange(nx)
    ys = lo[1] + grid * np.arange(ny)
    zs = z0 + grid * np.arange(nz)
    cols = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1).reshape(-1, 2)
    zf = floor(cols)

    # Open space: the union of the drifts (the least of their fields), column by column
    # over the band each drift can reach.
    field = np.full((len(cols), nz), reach + h_max)
    for d in layout.drifts:
        dist, k = cKDTree(d.points).query(cols, distance_upper_bound=reach)
        idx = np.flatnonzero(np.isfinite(dist))
        k = k[idx]
        h = np.maximum(zs[None, :] - zf[idx, None], 0.0)
        f = _section(dist[idx, None], h, d.width[k, None] / 2.0, d.height[k, None])
        field[idx] = np.minimum(field[idx], f)

    # Rough rock: bounded relief, only where it can move the surface (not deep in rock or
    # in the open, nor under the floor, which stays smooth).
    below = zf[:, None] - zs[None, :]
    ci, zi = np.nonzero((np.abs(field) < a_hi + 2.0 * grid) & (below < grid))
    pts = np.c_[cols[ci], zs[zi]]
    a = a_lo + (a_hi - a_lo) * ndtr(2.0 * amp(pts))
    near = np.abs(field[ci, zi]) < a + 2.0 * grid
    ci, zi, pts, a = ci[near], zi[near], pts[near], a[near]
    field[ci, zi] -= a * np.tanh(2.0 * relief(pts))
    rock = np.maximum(field, below)
    rock[:, [0, -1]] = grid  # closed top and bottom
    vol = rock.reshape(nx, ny, nz)
    verts, faces, _, _ = marching_cubes(vol, level=0.0, spacing=(grid, grid, grid))
    verts = verts.astype(np.float64) + np.array([lo[0], lo[1], z0])
    # marching_cubes winds faces towards increasing values (into rock); flip them so
    # normals face the open space, as every world's surfaces do.
    return trimesh.Trimesh(verts, faces[:, ::-1].astype(np.int64), process=False)
