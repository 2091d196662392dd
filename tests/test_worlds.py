"""Worlds: generators, loading, name resolution, validation and the bundled meshes."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from scipy.spatial import cKDTree

from pcslam import WorldError
from pcslam.config import FollowerConfig, WorldConfig
from pcslam.evaluation.landmarks import map_error
from pcslam.pipeline import truth_features
from pcslam.worlds import (
    WORLDS,
    World,
    bundled_dir,
    cave_3way,
    cave_3way_route,
    get_world,
    list_worlds,
    load_mesh,
    load_world_spec,
    office,
    tunnel_tiles,
    validate_world,
)
from pcslam.worlds.build import SmoothNoise, box_solid, concatenate, rough_ring
from pcslam.worlds.cave import CENTRE_STEP, cave_layout
from pcslam.worlds.raycast import RayCaster
from pcslam.worlds.validate import floor_below

REPO = Path(__file__).resolve().parents[1]
TUNNEL = Path(__file__).resolve().parents[2] / "shared" / "data" / "meshes" / "Tunnel_Straight.obj"
GOAL_TOLERANCE = FollowerConfig().goal_tolerance  # m


@pytest.fixture(scope="module")
def defaults() -> dict[str, World]:
    return {name: gen() for name, gen in WORLDS.items()}


def room_mesh(extra=()) -> trimesh.Trimesh:
    """A 10 x 6 m room, 2.5 m high, with 0.2 m walls, floor and ceiling slabs."""
    solids = [
        box_solid((-0.2, -0.2, -0.2), (10.2, 6.2, 0.0)),
        box_solid((-0.2, -0.2, 2.5), (10.2, 6.2, 2.7)),
        box_solid((-0.2, -0.2, 0), (10.2, 0, 2.5)),
        box_solid((-0.2, 6, 0), (10.2, 6.2, 2.5)),
        box_solid((-0.2, 0, 0), (0, 6, 2.5)),
        box_solid((10, 0, 0), (10.2, 6, 2.5)),
        *extra,
    ]
    return concatenate([s.mesh() for s in solids])


def room_world(start=(2.0, 3.0, 0.0), route=((8.0, 3.0), (2.0, 3.0)), extra=()) -> World:
    return World("room", room_mesh(extra), np.array(start, float), np.array(route, float))


# --------------------------------------------------------------------------- generators


#: Parameters that make a generator quick to build three times (the cave's default grid
#: is checked once, in the slow tests).
QUICK = {"cave": {"grid": 0.5}}


@pytest.mark.parametrize("name", list(WORLDS))
def test_generator_is_deterministic(name):
    quick = QUICK.get(name, {})
    a, b = WORLDS[name](seed=3, **quick), WORLDS[name](seed=3, **quick)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert np.array_equal(a.mesh.faces, b.mesh.faces)
    assert np.array_equal(a.route, b.route) and np.array_equal(a.walls, b.walls)
    c = WORLDS[name](seed=4, **quick)
    same = c.mesh.vertices.shape == a.mesh.vertices.shape and np.array_equal(
        c.mesh.vertices, a.mesh.vertices
    )
    # The corridor has nothing random by design; every other generator depends on seed.
    assert same == (name == "corridor_loop")
    assert a.source == {"generator": name, "params": a.source["params"], "seed": 3}


@pytest.mark.parametrize("name", list(WORLDS))
def test_default_route_is_closed(defaults, name):
    w = defaults[name]
    assert np.linalg.norm(w.route[-1] - w.start[:2]) < GOAL_TOLERANCE
    assert w.floor_z == 0.0 and w.walls.shape[1:] == (2, 2) and w.pillars.shape[1:] == (3,)
    if name in ("office", "mine", "corridor_loop"):
        assert w.route_length() >= 100.0


@pytest.mark.parametrize("name", list(WORLDS))
def test_default_world_validates(defaults, name):
    validate_world(defaults[name])


def test_mine_scales_to_a_long_route():
    w = WORLDS["mine"](pillars_x=6, pillars_y=4)
    assert w.route_length() >= 250.0
    validate_world(w)


def test_mine_walls_are_rough_and_small():
    w = WORLDS["mine"]()
    assert len(w.mesh.faces) <= 60_000
    # Cast at a pillar's nominal face from the drift: the hit scatters around it.
    cx = 4.5 / 2  # first crosscut centre line
    ys = np.linspace(5.0, 12.0, 200)
    o = np.c_[np.full_like(ys, cx), ys, np.full_like(ys, 1.5)]
    t, _, _ = RayCaster.from_mesh(w.mesh).cast(o, np.tile([1.0, 0, 0], (len(ys), 1)))
    depth = t - (4.5 - cx)  # nominal pillar face at x = drift_width
    assert np.all(np.isfinite(t))
    assert 0.02 < depth.std() < 0.1 and np.abs(depth).max() < 0.25


def test_rough_ring_winding_faces_free_space():
    noise = SmoothNoise(np.random.default_rng(0), 0.1)
    pillar = rough_ring((0, 0), (2, 2), 0, 2, noise)
    ribs = rough_ring((0, 0), (2, 2), 0, 2, noise, inward=True)
    assert pillar.is_winding_consistent and ribs.is_winding_consistent
    # A pillar's normals point away from its centre, a rib ring's towards it.
    radial = pillar.triangles_center[:, :2] - 1.0
    assert np.mean(np.einsum("ij,ij->i", pillar.face_normals[:, :2], radial) > 0) > 0.99
    assert np.mean(np.einsum("ij,ij->i", ribs.face_normals[:, :2], radial) < 0) > 0.99


@pytest.mark.parametrize("name", list(WORLDS))
def test_route_keeps_clearance(defaults, name):
    w = defaults[name]
    caster = RayCaster.from_mesh(w.mesh)
    pts = np.vstack([w.start[:2], w.route])
    for p0, p1 in zip(pts[:-1], pts[1:], strict=True):
        d = p1 - p0
        length = np.linalg.norm(d)
        if length < 1e-9:
            continue
        u = d / length
        side = np.array([-u[1], u[0]])
        o = np.array([[*(p0 + s * side), h] for s in (-0.3, 0.0, 0.3) for h in (0.1, 0.3, 1.0)])
        t, _, _ = caster.cast(o, np.tile([u[0], u[1], 0.0], (len(o), 1)))
        assert np.all(t > length), f"{name}: segment {p0} -> {p1} sees geometry at {t.min()}"


@pytest.mark.parametrize("name", ["office", "corridor_loop", "random"])
def test_walls_lie_on_visible_mesh_faces(defaults, name):
    w = defaults[name]
    caster = RayCaster.from_mesh(w.mesh)
    a, b = w.walls[:, 0], w.walls[:, 1]
    mid = (a + b) / 2
    e = b - a
    n = np.c_[e[:, 1], -e[:, 0]] / np.linalg.norm(e, axis=1, keepdims=True)  # outward
    origins = np.c_[mid + 0.05 * n, np.full(len(mid), 0.3)]
    t, _, _ = caster.cast(origins, np.c_[-n, np.zeros(len(n))])
    # From 5 cm in front of each wall's midpoint, the first surface is that wall.
    assert np.allclose(t, 0.05, atol=1e-4)


@pytest.mark.parametrize("name", ["office", "random"])
def test_pillars_match_mesh(defaults, name):
    w = defaults[name]
    assert len(w.pillars) > 0
    caster = RayCaster.from_mesh(w.mesh)
    x, y, r = w.pillars.T
    o = np.c_[x - r - 0.1, y, np.full(len(x), 0.3)]
    t, _, _ = caster.cast(o, np.tile([1.0, 0, 0], (len(o), 1)))
    assert np.allclose(t, 0.1, atol=0.01)


def test_office_layout_and_speed(defaults):
    w = defaults["office"]
    assert 1000 < len(w.mesh.faces) < 5000
    size = w.bounds[1] - w.bounds[0]
    assert 29 < size[0] < 31 and 19 < size[1] < 21 and 2.8 <= size[2] < 3.3
    caster = RayCaster.from_mesh(w.mesh)
    t, n, _ = caster.cast([[w.start[0], w.start[1], 0.3]], [[0, 0, 1.0]])
    assert abs(t[0] - 2.5) < 1e-4 and n[0, 2] < 0  # ceiling at 2.8 m, facing down
    validate_world(w)


def test_random_obstacles_avoid_route():
    for seed in range(5):
        validate_world(WORLDS["random"](seed=seed, clearance=0.8), clearance=0.5)
    with pytest.raises(WorldError, match="n_obstacles"):
        WORLDS["random"](n_obstacles=20, clearance=8.0)


def test_unknown_param_names_valid_ones():
    with pytest.raises(WorldError, match=r"unknown parameter\(s\) wdth.*width=30\.0"):
        office(wdth=10)


# --------------------------------------------------------------------------- the cave


def _cave_profile(world: World, layout, keep_off: float = 8.0, step: float = 0.5):
    """Rock either side of every drift, by ray casting at the lasers' height.

    From centre-line points at least ``keep_off`` m from any junction or dead end, rays
    go square to the centre line both ways at 0.3 m above the floor found there.

    Returns
    -------
    list of (w, left, right) per drift — nominal width and the distances to the rock, m.
    """
    caster = RayCaster.from_mesh(world.mesh)
    ends = [layout.nodes[e] for d in layout.drifts for e in d.ends if e >= 0]
    ends += [d.points[-1] for d in layout.drifts if d.ends[1] < 0]
    out = []
    for d in layout.drifts:
        idx = np.arange(1, len(d.points) - 1, int(round(step / CENTRE_STEP)))
        far = np.min(np.linalg.norm(d.points[idx, None] - np.array(ends)[None], axis=2), axis=1)
        idx = idx[far > keep_off]
        p = d.points[idx]
        tangent = d.points[idx + 1] - d.points[idx - 1]
        tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
        side = np.c_[-tangent[:, 1], tangent[:, 0], np.zeros(len(p))]
        down, _, _ = caster.cast(np.c_[p, np.full(len(p), 1.5)], np.tile([0, 0, -1.0], (len(p), 1)))
        o = np.c_[p, 1.5 - down + 0.3]
        left, _, _ = caster.cast(o, side)
        right, _, _ = caster.cast(o, -side)
        out.append((d.width[idx], left, right))
    return out


def _windows(values: np.ndarray, n: int = 12) -> np.ndarray:
    """Consecutive runs of ``n`` samples (6 m at 0.5 m) as rows."""
    k = len(values) // n
    return values[: k * n].reshape(k, n)


def test_cave_route_graph_has_loops_and_junctions():
    for seed in range(5):
        lay = cave_layout(seed)
        assert lay.loops() >= 1
        junctions = np.flatnonzero(lay.degree() >= 3)
        assert len(junctions) >= 2
        route = np.vstack([lay.start[:2], lay.route])
        assert np.linalg.norm(route[-1] - route[0]) < 1e-9  # closed
        assert np.linalg.norm(np.diff(route, axis=0), axis=1).sum() >= 300.0
        # The route drives through a junction twice, from different drifts: a loop closes.
        near = np.linalg.norm(route[:, None] - lay.nodes[None, junctions], axis=2) < 1.0
        passes = [
            np.flatnonzero(np.diff(np.r_[0, near[:, j].astype(int)]) == 1)
            for j in range(len(junctions))
        ]
        assert max(len(p) for p in passes) >= 2


def test_cave_mesh_is_closed_and_small(defaults):
    w = defaults["cave"]
    assert w.mesh.is_watertight and w.mesh.is_winding_consistent
    assert w.mesh.volume < 0  # normals face the open space inside the rock
    assert len(w.mesh.faces) < 300_000
    assert w.walls.shape == (0, 2, 2) and w.pillars.shape == (0, 3)
    # The floor is flat around the start, so floor_z = 0 is the mesh's own floor there.
    caster = RayCaster.from_mesh(w.mesh)
    assert floor_below(caster, w.start[0], w.start[1], 1.0) == pytest.approx(0.0, abs=1e-6)
    lines, points = truth_features(w)
    # A cave has no true lines: every line landmark is unmatched, and nothing breaks.
    lms = [{"id": 0, "type": "line", "params": {"rho": 2.0, "alpha": 0.3}}]
    err = map_error(lms, lines, points)
    assert err["lines"]["true_total"] == 0 and err["lines"]["spurious"] == 1


def test_cave_widths_and_roughness_measured_by_ray_casting(defaults):
    w = defaults["cave"]
    p = w.source["params"]
    prof = _cave_profile(w, cave_layout(w.source["seed"], **p))
    width = np.concatenate([left + right for _, left, right in prof])
    dev = np.concatenate([np.r_[left - nom / 2, right - nom / 2] for nom, left, right in prof])
    assert np.all(np.isfinite(width))
    # The free width, averaged over 6 m (longer than the rock's waves), stays in the
    # stated range and uses most of it.
    mean6 = np.concatenate([_windows(left + right).mean(axis=1) for _, left, right in prof])
    tol = 0.15  # marching cubes' facets and the centre line's curvature, m
    assert p["width_min"] - tol < mean6.min() < p["width_min"] + 1.0
    assert p["width_max"] - 1.0 < mean6.max() < p["width_max"] + tol
    # The rock's relief around the nominal wall: unbiased, bounded by roughness_max, and
    # smooth in some places, rough in others.
    assert abs(dev.mean()) < 0.05
    assert np.abs(dev).max() < p["roughness_max"] + tol
    amp6 = np.concatenate(
        [
            np.maximum(
                np.abs(_windows(left - nom / 2)).max(axis=1),
                np.abs(_windows(right - nom / 2)).max(axis=1),
            )
            for nom, left, right in prof
        ]
    )
    assert np.percentile(amp6, 10) < 0.25 < 0.35 < np.percentile(amp6, 90)
    assert amp6.min() > p["roughness_min"] / 2.0


def test_cave_junctions_leave_every_drift_open(defaults):
    # Where drifts meet, no rock stands inside any of them: around every centre-line
    # point the nearest rib (up to the robot's body, below the arch of the roof) is no
    # nearer than its nominal half-width less the relief.
    w = defaults["cave"]
    p = w.source["params"]
    lay = cave_layout(w.source["seed"], **p)
    v = np.asarray(w.mesh.vertices)
    ribs = cKDTree(v[(v[:, 2] > p["floor_relief"] + 0.05) & (v[:, 2] < 0.6), :2])
    for d in lay.drifts:
        dist, _ = ribs.query(d.points)
        assert np.all(dist > d.width / 2.0 - p["roughness_max"] - 0.05)


def test_cave_rejects_undrivable_params():
    with pytest.raises(WorldError, match=r"width_min 1 m less twice roughness_max 0\.5 m"):
        cave_layout(width_min=1.0)
    with pytest.raises(WorldError, match=r"width_min \(5\) and width_max \(3\) must satisfy"):
        cave_layout(width_min=5.0, width_max=3.0)
    with pytest.raises(WorldError, match="spacing_y must be a number, not 'wide'"):
        cave_layout(spacing_y="wide")
    with pytest.raises(WorldError, match="spurs must be a whole number 0 to 4"):
        cave_layout(spurs=1.5)
    with pytest.raises(WorldError, match="grid 0.01 m must be between"):
        cave_layout(grid=0.01)
    with pytest.raises(WorldError, match="spacing_x and spacing_y must be at least"):
        cave_layout(spacing_x=15.0)
    with pytest.raises(WorldError, match="floor_relief must be at least 0 and below 0.09 m"):
        cave_layout(floor_relief=0.2)


@pytest.mark.slow
def test_cave_is_byte_identical_for_a_seed(defaults):
    again = WORLDS["cave"](seed=0)
    a = defaults["cave"].mesh.export(file_type="ply", encoding="binary")
    assert again.mesh.export(file_type="ply", encoding="binary") == a
    assert np.array_equal(again.route, defaults["cave"].route)


@pytest.mark.slow
def test_cave_roughness_follows_its_parameters():
    stds = []
    for rough in (0.1, 0.4):
        w = WORLDS["cave"](seed=1, roughness_min=rough, roughness_max=rough)
        validate_world(w)
        prof = _cave_profile(w, cave_layout(1, roughness_min=rough, roughness_max=rough))
        dev = np.concatenate([np.r_[left - nom / 2, right - nom / 2] for nom, left, right in prof])
        assert np.abs(dev).max() < rough + 0.15
        assert np.percentile(np.abs(dev), 90) > rough / 2.0
        stds.append(dev.std())
    assert stds[1] > 2.5 * stds[0]


@pytest.mark.slow
def test_cave_other_seeds_validate():
    for seed in range(1, 4):
        w = WORLDS["cave"](seed=seed)
        validate_world(w)
        assert w.route_length() >= 300.0 and len(w.mesh.faces) < 300_000


# --------------------------------------------------------------------------- loading


def test_y_up_mesh_comes_back_z_up(tmp_path):
    # 1 m along x, 3 m tall (Y in the file), 2 m along the file's z.
    box = trimesh.creation.box(bounds=[[0, 0, 0], [1, 3, 2]])
    path = tmp_path / "y_up.obj"
    box.export(path)
    m = load_mesh(path, up="y")
    assert np.allclose(m.bounds, [[0, -2, 0], [1, 0, 3]], atol=1e-6)  # +Y -> +Z, +Z -> -Y
    assert m.volume == pytest.approx(6.0)  # a rotation: not mirrored, still outward
    z = load_mesh(path, up="z")
    assert np.allclose(z.extents, [1, 3, 2])


def test_scale_and_scene_concatenation(tmp_path):
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(extents=(1000, 1000, 1000)))
    moved = np.eye(4)
    moved[0, 3] = 3000.0
    scene.add_geometry(trimesh.creation.box(extents=(1000, 1000, 1000)), transform=moved)
    path = tmp_path / "two_boxes_mm.glb"
    scene.export(path)
    m = load_mesh(path, scale=0.001)
    assert len(m.faces) == 24
    assert np.allclose(m.bounds, [[-0.5, -0.5, -0.5], [3.5, 0.5, 0.5]], atol=1e-6)


@pytest.mark.skipif(not TUNNEL.is_file(), reason="shared tunnel mesh not present")
def test_tunnel_mesh_up_axis():
    # The file's arch profile lies in its x-z plane with z up (3.66 m) and 5.0 m along y.
    z_up = load_mesh(TUNNEL, up="z")
    assert z_up.extents[2] == pytest.approx(3.7, abs=0.1)
    # Loaded as Y-up it turns about x: the 5.0 m length goes up and the height lies on y.
    y_up = load_mesh(TUNNEL, up="y")
    assert y_up.extents[2] == pytest.approx(z_up.extents[1], abs=1e-6)
    assert y_up.extents[1] == pytest.approx(3.7, abs=0.1)


@pytest.mark.skipif(not TUNNEL.is_file(), reason="shared tunnel mesh not present")
def test_tunnel_mesh_as_a_world():
    cfg = WorldConfig(name=str(TUNNEL), start=(0.0, 0.8, np.pi / 2), route=[(0.0, 4.2)])
    w = get_world(cfg, seed=0)
    assert abs(w.floor_z) < 1e-3 and w.name == "Tunnel_Straight"


MESHES = TUNNEL.parent
needs_tiles = pytest.mark.skipif(
    not (MESHES / "Tunnel_Intersection.obj").is_file(), reason="shared tunnel tiles not present"
)


@pytest.fixture(scope="module")
def tiles() -> World:
    return tunnel_tiles(MESHES)


@needs_tiles
def test_tunnel_tiles_make_a_closed_circuit(tiles):
    w = tiles
    assert abs(w.floor_z) < 1e-3 and w.route_length() >= 200.0
    route = np.vstack([w.start[:2], w.route])
    assert np.linalg.norm(route[-1] - route[0]) < GOAL_TOLERANCE
    # The figure of eight drives through the middle junctions twice each.
    for junction in ((30.0, 0.0), (30.0, 30.0)):
        assert np.sum(np.all(np.isclose(w.route, junction), axis=1)) == 2
    # Capped spurs close the model: no ray from the route escapes it, at the horizontal
    # laser's height or under the roof.
    caster = RayCaster.from_mesh(w.mesh)
    pts = np.vstack([np.linspace(p, q, 8) for p, q in zip(route[:-1], route[1:], strict=True)])
    ang = np.linspace(-np.pi, np.pi, 72, endpoint=False)
    for h in (0.3, 2.0):
        o = np.repeat(np.c_[pts, np.full(len(pts), h)], len(ang), axis=0)
        d = np.tile(np.c_[np.cos(ang), np.sin(ang), np.zeros(len(ang))], (len(pts), 1))
        t, _, _ = caster.cast(o, d)
        assert np.all(np.isfinite(t))
    # The true walls are the tiles' faces at the laser's height, seen from the route.
    assert len(w.walls) > 100 and np.all(np.linalg.norm(w.walls[:, 1] - w.walls[:, 0], axis=1) > 0)


@needs_tiles
def test_tunnel_tiles_seeded_layouts(tiles):
    again = tunnel_tiles(MESHES, seed=0)
    assert np.array_equal(again.mesh.vertices, tiles.mesh.vertices)
    other = tunnel_tiles(MESHES, seed=1)  # other blind spurs, same circuit
    assert len(other.mesh.faces) != len(tiles.mesh.faces) or not np.array_equal(
        other.mesh.vertices, tiles.mesh.vertices
    )
    assert np.array_equal(other.route, tiles.route)
    ring = tunnel_tiles(MESHES, cells=(1, 1), straights=(2, 4))
    corners = [(25.0, 0.0), (25.0, 35.0), (0.0, 35.0), (0.0, 0.0)]
    assert np.allclose(ring.route[:-1], corners) and ring.route_length() == pytest.approx(120.0)


@needs_tiles
def test_tunnel_tiles_bad_input(tmp_path):
    with pytest.raises(WorldError, match="straights .* must be pairs of whole numbers of at least"):
        tunnel_tiles(MESHES, straights=(0, 3))
    with pytest.raises(WorldError, match=r"cells 3 and straights \(3, 3\) must be pairs"):
        tunnel_tiles(MESHES, cells=3)
    with pytest.raises(WorldError, match="Tunnel_Straight.obj: mesh file not found"):
        tunnel_tiles(tmp_path)
    trimesh.creation.box(extents=(2, 2, 2)).export(tmp_path / "Tunnel_Straight.obj")
    with pytest.raises(WorldError, match=r"2\.00 x 2\.00 m in plan, not the SubT tile"):
        tunnel_tiles(tmp_path)


@pytest.mark.skipif(not (MESHES / "cave_3way_20m.ply").is_file(), reason="shared cave not present")
def test_cave_3way_routes():
    both = cave_3way(MESHES)
    north = cave_3way(MESHES, route="north")
    east = cave_3way(MESHES, route="east")
    assert both.walls.shape == (0, 2, 2) and both.source["route"] == "both"
    for w in (both, north, east):
        assert np.allclose(w.route[-1], w.start[:2]) and -0.4 < w.floor_z < 0.3
    assert north.route_length() + east.route_length() > both.route_length() > east.route_length()
    assert np.any(np.all(np.isclose(north.route, (0.0, 9.0)), axis=1))
    with pytest.raises(WorldError, match="route must be one of both, north, east"):
        cave_3way(MESHES, route="south")
    # The same route through a config, as `pcslam run` takes a mesh file.
    start, route = cave_3way_route("north")
    cfg = WorldConfig(name=str(MESHES / "cave_3way_20m.ply"), start=start, route=route.tolist())
    assert np.array_equal(get_world(cfg, seed=0).route, north.route)


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def test_missing_file(tmp_path):
    with pytest.raises(WorldError, match="mesh file not found"):
        load_mesh(tmp_path / "nope.ply")


def test_not_a_mesh(tmp_path):
    with pytest.raises(WorldError, match="not a mesh trimesh can read"):
        load_mesh(_write(tmp_path / "notes.txt", "hello\n"))
    cloud = tmp_path / "cloud.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((20, 3))).export(cloud)
    with pytest.raises(WorldError, match="PointCloud with no faces"):
        load_mesh(cloud)


def test_empty_mesh(tmp_path):
    header = (
        "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
        "property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n"
    )
    with pytest.raises(WorldError, match="empty.ply: the mesh is empty"):
        load_mesh(_write(tmp_path / "empty.ply", header))


def test_nan_vertices(tmp_path):
    obj = "v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"
    with pytest.raises(WorldError, match="1 vertices have NaN or infinite"):
        load_mesh(_write(tmp_path / "nan.obj", obj))


# --------------------------------------------------------------------------- validation


def test_tiny_room_validates():
    validate_world(room_world())


def test_no_floor_under_start():
    with pytest.raises(WorldError, match=r"no floor under the start pose \(50\.00, 3\.00\)"):
        validate_world(room_world(start=(50.0, 3.0, 0.0)))


def test_start_inside_geometry():
    crate = box_solid((4, 2, 0), (6, 4, 1.5))
    with pytest.raises(WorldError, match=r"start pose \(5\.00, 3\.00\) is inside geometry"):
        validate_world(room_world(start=(5.0, 3.0, 0.0), extra=[crate]))


def test_start_too_close():
    with pytest.raises(WorldError, match="closer than the clearance"):
        validate_world(room_world(start=(0.15, 3.0, 0.0)))


def test_waypoint_through_wall():
    partition = box_solid((5, 0, 0), (5.1, 6, 2.5))
    w = room_world(route=((3.0, 3.0), (8.0, 3.0)), extra=[partition])
    msg = r"route segment 1 \(waypoint 0 -> waypoint 1\) from \(3\.00, 3\.00\) to \(8\.00, 3\.00\)"
    with pytest.raises(WorldError, match=msg + r" runs into geometry at \(5\.00"):
        validate_world(w)


def test_route_too_close_to_wall_sideways():
    # The centre line passes 0.1 m beside a post: the ±clearance/2 rays catch it.
    post = box_solid((5, 3.1, 0), (5.2, 3.3, 2.5))
    with pytest.raises(WorldError, match="route segment 0"):
        validate_world(room_world(start=(2.0, 3.0, 0.0), route=((8.0, 3.0),), extra=[post]))


# --------------------------------------------------------------------------- resolution


def test_unknown_world_name_lists_choices():
    with pytest.raises(WorldError, match=r"unknown world 'nope'.*office.*generators: .*random"):
        get_world(WorldConfig(name="nope"), seed=0)


def test_unknown_param_through_config():
    with pytest.raises(WorldError, match="unknown parameter.*bogus"):
        get_world(WorldConfig(name="corridor_loop", params={"bogus": 1}), seed=0)


def test_mesh_file_needs_start_and_route(tmp_path):
    path = tmp_path / "room.ply"
    room_mesh().export(path)
    with pytest.raises(WorldError, match=r"world\.start.*world\.route"):
        get_world(WorldConfig(name=str(path)), seed=0)
    w = get_world(WorldConfig(name=str(path), start=(2, 3, 0), route=[(8, 3), (2, 3)]), seed=0)
    assert w.name == "room" and abs(w.floor_z) < 1e-6 and w.route.shape == (2, 2)


def test_spec_with_mesh_and_overrides(tmp_path):
    room_mesh().export(tmp_path / "room.ply")
    spec = _write(
        tmp_path / "room.yaml",
        "mesh: room.ply\nstart: [2, 3, 0]\nroute: [[8, 3]]\nwalls: [[[0, 0], [10, 0]]]\n",
    )
    w = get_world(WorldConfig(name=str(spec), route=[(8, 3), (2, 3)]), seed=0)
    assert w.walls.shape == (1, 2, 2) and np.allclose(w.route, [[8, 3], [2, 3]])


def test_spec_errors(tmp_path):
    room_mesh().export(tmp_path / "room.ply")
    bad_key = _write(tmp_path / "a.yaml", "mesh: room.ply\nstart: [2, 3, 0]\nrout: [[8, 3]]\n")
    with pytest.raises(WorldError, match=r"unknown key\(s\) rout"):
        load_world_spec(bad_key)
    no_route = _write(tmp_path / "b.yaml", "mesh: room.ply\nstart: [2, 3, 0]\n")
    with pytest.raises(WorldError, match="no route"):
        load_world_spec(no_route)
    bad_start = _write(tmp_path / "c.yaml", "mesh: room.ply\nstart: [2, 3]\nroute: [[8, 3]]\n")
    with pytest.raises(WorldError, match=r"`start` must be finite numbers shaped \[x, y, theta\]"):
        load_world_spec(bad_start)


@pytest.mark.parametrize(
    ("text", "what"),
    [
        ("mesh: room.ply\nscale: 1/0\nstart: [2, 3, 0]\nroute: [[8, 3]]\n", "`scale` must"),
        ("mesh: room.ply\nscale: [1]\nstart: [2, 3, 0]\nroute: [[8, 3]]\n", "`scale` must"),
        ("generator: corridor_loop\nseed: x\n", "`seed` must be a whole number"),
        ("generator: corridor_loop\nseed: -1\n", "`seed` must be a whole number"),
        ("generator: corridor_loop\nparams: [40]\n", "`params` must be a mapping"),
        ("generator: [corridor_loop]\n", "unknown generator"),
        ("generator: corridor_loop\nparams: {length: abc}\n", "cannot build a world"),
    ],
)
def test_spec_values_of_the_wrong_kind_are_world_errors(tmp_path, text, what):
    # These were ValueError / TypeError tracebacks; the scale's was found by
    # tests/test_fuzz.py's world-spec target ('scale: 1/0'), the others are its kin.
    room_mesh().export(tmp_path / "room.ply")
    spec = _write(tmp_path / "spec.yaml", text)
    with pytest.raises(WorldError, match=what) as info:
        load_world_spec(spec)
    assert "\n" not in str(info.value) and str(spec) in str(info.value)


def test_generator_params_of_the_wrong_kind_in_the_config_are_world_errors():
    with pytest.raises(WorldError, match="world.params: generator 'corridor_loop'"):
        get_world(WorldConfig(name="corridor_loop", params={"length": "abc"}), seed=0)


def test_spec_with_generator(tmp_path):
    spec = _write(tmp_path / "short.yaml", "generator: corridor_loop\nparams: {length: 40}\n")
    w = get_world(WorldConfig(name=str(spec)), seed=0)
    assert w.name == "short" and w.bounds[1, 0] < 41


def test_bundled_worlds_load():
    names = {(n, kind) for n, kind, _ in list_worlds()}
    assert {("office", "bundled"), ("mine", "bundled"), ("random", "generator")} <= names
    w = get_world(WorldConfig(), seed=0)  # the project's default world
    assert w.source["spec"].endswith("office.yaml")
    gen = office()
    assert np.allclose(w.mesh.vertices, gen.mesh.vertices, atol=1e-5)
    assert np.allclose(w.route, gen.route) and w.walls.shape == gen.walls.shape
    # Another seed is not what the bundled file holds: the generator makes it.
    other = get_world(WorldConfig(), seed=1)
    assert other.source == {"generator": "office", "params": gen.source["params"], "seed": 1}
    mine = get_world(WorldConfig(name="mine"), seed=0)
    assert mine.source["spec"].endswith("mine.yaml") and mine.route_length() >= 100


def test_bundled_files_match_regeneration(tmp_path):
    script = REPO / "scripts" / "make_meshes.py"
    spec = importlib.util.spec_from_file_location("make_meshes", script)
    make_meshes = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make_meshes)
    files = make_meshes.render_bundle()
    assert set(files) == {"office.ply", "office.yaml", "mine.ply", "mine.yaml", "README.md"}
    folder = bundled_dir()
    for name, data in files.items():
        assert (folder / name).read_bytes() == data, f"meshes/{name} is stale: run make_meshes"
        assert len(data) < 2_000_000
    made = yaml.safe_load(files["office.yaml"])["generated_by"]
    assert made["generator"] == "office" and made["seed"] == 0
    assert make_meshes.check_bundle(folder) == []
    assert make_meshes.check_bundle(tmp_path) == sorted(files, key=list(files).index)
    assert make_meshes.main(["--check", "--out", str(tmp_path)]) == 1
    make_meshes.write_bundle(tmp_path)
    assert make_meshes.main(["--check", "--out", str(tmp_path)]) == 0
