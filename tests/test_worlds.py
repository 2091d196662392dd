"""Worlds: generators, loading, name resolution, validation and the bundled meshes."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

from pcslam import WorldError
from pcslam.config import WorldConfig
from pcslam.worlds import (
    WORLDS,
    World,
    bundled_dir,
    get_world,
    list_worlds,
    load_mesh,
    load_world_spec,
    office,
    validate_world,
)
from pcslam.worlds.build import SmoothNoise, box_solid, concatenate, rough_ring
from pcslam.worlds.raycast import RayCaster

REPO = Path(__file__).resolve().parents[1]
TUNNEL = Path(__file__).resolve().parents[2] / "shared" / "data" / "meshes" / "Tunnel_Straight.obj"
GOAL_TOLERANCE = 0.15  # RobotConfig.goal_tolerance, m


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


@pytest.mark.parametrize("name", list(WORLDS))
def test_generator_is_deterministic(name):
    a, b = WORLDS[name](seed=3), WORLDS[name](seed=3)
    assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    assert np.array_equal(a.mesh.faces, b.mesh.faces)
    assert np.array_equal(a.route, b.route) and np.array_equal(a.walls, b.walls)
    c = WORLDS[name](seed=4)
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
