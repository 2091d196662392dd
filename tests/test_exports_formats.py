"""export.formats: what a run writes, the names it takes, the GLB a glTF viewer gets."""

from __future__ import annotations

import json
from types import SimpleNamespace

import helpers
import numpy as np
import pytest
import trimesh
from helpers import box_room_mesh

from pcslam import ConfigError
from pcslam.cli import main
from pcslam.config import EXPORT_FORMATS, PcslamConfig, load_config, override
from pcslam.mapping import RegisteredCloud
from pcslam.mapping.occupancy import OccupancyGrid
from pcslam.meshing import SurfaceMesh

DEFAULT_FILES = {
    "mesh.ply", "mesh.glb", "cloud.laz", "map.pgm", "map.yaml", "landmarks.csv",
}  # fmt: skip
EVERY_FILE = DEFAULT_FILES | {"mesh.obj", "mesh.stl", "cloud.ply", "cloud.las", "cloud.pcd"}

LIGHT = helpers.LIGHT


def read_glb(path):
    """The mesh of a GLB by pygltflib: positions, normals, colours (None if absent),
    triangles and the mesh's extras, each accessor decoded from the binary chunk."""
    from pygltflib import GLTF2

    gltf = GLTF2().load(str(path))
    assert gltf.asset.version == "2.0" and len(gltf.meshes) == 1
    blob = gltf.binary_blob()
    kinds = {5126: np.float32, 5125: np.uint32, 5121: np.uint8}
    widths = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}

    def accessor(i):
        if i is None:
            return None
        acc = gltf.accessors[i]
        view = gltf.bufferViews[acc.bufferView]
        assert view.byteStride in (None, 0)  # tightly packed
        start = (view.byteOffset or 0) + (acc.byteOffset or 0)
        n = acc.count * widths[acc.type]
        a = np.frombuffer(blob, dtype=kinds[acc.componentType], count=n, offset=start)
        return a.reshape(acc.count, widths[acc.type])

    prim = gltf.meshes[0].primitives[0]
    att = prim.attributes
    return SimpleNamespace(
        positions=accessor(att.POSITION).astype(float),
        normals=None if att.NORMAL is None else accessor(att.NORMAL).astype(float),
        colours=accessor(att.COLOR_0),
        triangles=accessor(prim.indices).reshape(-1, 3),
        extras=gltf.meshes[0].extras or {},
    )


# ---------------------------------------------------------------------- the config key


def test_default_formats_and_their_names():
    cfg = PcslamConfig()
    assert set(cfg.export.formats) <= set(EXPORT_FORMATS)
    assert "results_mcap" in cfg.export.formats  # written where its writer is installed
    assert {"mesh_obj", "mesh_stl", "cloud_las", "cloud_pcd"}.isdisjoint(cfg.export.formats)
    # cloud.laz holds the cloud's points (and their origins); cloud.ply only when asked.
    assert "cloud_laz" in cfg.export.formats and "cloud_ply" not in cfg.export.formats


def test_formats_from_a_file_a_comma_list_and_unknown_names(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("export: {formats: [mesh_glb, cloud_laz, mesh_glb]}\n")
    assert load_config(path).export.formats == ("mesh_glb", "cloud_laz")
    cfg = override(PcslamConfig(), {"export.formats": "cloud_ply, map"})
    assert cfg.export.formats == ("cloud_ply", "map")
    assert override(PcslamConfig(), {"export.formats": []}).export.formats == ()
    path.write_text("export: {formats: [mesh_glb, tum, mesh.ply]}\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert "c.yaml" in msg and "export.formats" in msg and "'tum'" in msg and "'mesh.ply'" in msg
    assert all(name in msg for name in EXPORT_FORMATS)


# ---------------------------------------------------------------------- the export step


@pytest.fixture
def products():
    """A small room's products, as the export step gets them."""
    room = box_room_mesh((4.0, 3.0, 2.5)).subdivide().subdivide().subdivide()
    v, f = np.asarray(room.vertices), np.asarray(room.faces)
    n = 2000
    rng = np.random.default_rng(1)
    pts = room.sample(n, seed=2)
    cloud = RegisteredCloud(pts, np.zeros((n, 3)) + [0, 0, 0.3], rng.integers(0, 2, n),
                            np.arange(n))  # fmt: skip
    grid = OccupancyGrid(np.zeros((30, 40)), 0.1, (-2.0, -1.5, 0.0))
    maps = SimpleNamespace(cloud=cloud, occupancy=grid)
    slam = SimpleNamespace(landmarks=[])
    return slam, maps, SurfaceMesh(v, f), (v, f)


@pytest.mark.parametrize(
    ("formats", "files"),
    [
        (None, DEFAULT_FILES),
        (list(EXPORT_FORMATS), EVERY_FILE),
        (["mesh_glb", "cloud_laz"], {"mesh.glb", "cloud.laz"}),
        ([], set()),
    ],
)
def test_only_the_chosen_formats_are_written(tmp_path, products, formats, files):
    from pcslam.pipeline import export_products

    slam, maps, mesh, _ = products
    cfg = (
        PcslamConfig() if formats is None else override(PcslamConfig(), {"export.formats": formats})
    )
    written = export_products(tmp_path, slam, maps, mesh, cfg)
    assert {p.name for p in tmp_path.iterdir()} == files
    assert {p.name for p in written.values()} == files


def test_a_registered_writer_is_called_for_its_name(tmp_path, products, monkeypatch):
    # results_mcap is skipped while no writer is registered, and written once one is.
    from pcslam import pipeline

    slam, maps, mesh, _ = products
    cfg = override(PcslamConfig(), {"export.formats": ["results_mcap"]})
    assert pipeline.export_products(tmp_path, slam, maps, mesh, cfg) == {}
    calls = []

    def write(job):
        calls.append(job.out)
        return {"results_mcap": job.out / "results.mcap"}

    monkeypatch.setitem(pipeline.EXPORTERS, "results_mcap", write)
    files = pipeline.export_products(tmp_path, slam, maps, mesh, cfg)
    assert calls == [tmp_path] and files == {"results_mcap": tmp_path / "results.mcap"}


@pytest.mark.parametrize("truth", [False, True])
def test_glb_is_y_up_with_unit_normals_and_colours(tmp_path, products, truth):
    from pcslam.pipeline import export_products

    slam, maps, mesh, truth_mesh = products
    cfg = override(PcslamConfig(), {"export.formats": ["mesh_glb"]})
    # The x > 0 half raised 1 cm off the true room: an error to colour by.
    raised = mesh.vertices[:, 0:1] > 0
    bumped = SurfaceMesh(mesh.vertices + [0.0, 0.0, 0.01] * raised, mesh.triangles)
    export_products(tmp_path, slam, maps, bumped, cfg, truth_mesh if truth else None)
    glb = read_glb(tmp_path / "mesh.glb")
    p, nrm = glb.positions, glb.normals
    # glTF's +Y up: the room's 2.5 m height along Y, its 4 x 3 m floor in X and Z.
    np.testing.assert_allclose(np.ptp(p, axis=0), [4.0, 2.51, 3.0], atol=1e-5)
    np.testing.assert_array_equal(glb.triangles, bumped.triangles)
    np.testing.assert_allclose(p, bumped.vertices @ np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]]).T,
                               atol=1e-5)  # fmt: skip
    assert nrm is not None and np.allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-5)
    # The floor (of the unraised half, away from the walls and the step) is horizontal in
    # Y and faces up into the room.
    floor = (p[:, 1] < p[:, 1].min() + 0.005) & (p[:, 0] > -1.5) & (p[:, 0] < -0.3)
    floor &= np.abs(p[:, 2]) < 1.0
    assert floor.sum() >= 4
    np.testing.assert_allclose(nrm[floor], np.tile([0.0, 1.0, 0.0], (floor.sum(), 1)), atol=1e-6)
    assert np.ptp(p[floor, 1]) < 1e-6
    # Colours on every vertex; by error, the raised half stands out; by height, the floor.
    c = glb.colours
    assert c is not None and c.shape == (len(p), 4) and len(np.unique(c[:, :3], axis=0)) > 1
    if truth:
        assert glb.extras["colour"].startswith("distance")
        up_floor = (np.abs(p[:, 1] - 0.01) < 1e-4) & (p[:, 0] > 0.3) & (p[:, 0] < 1.5)
        up_floor &= np.abs(p[:, 2]) < 1.0  # (the foot of a wall, raised, is still on it)
        assert up_floor.sum() >= 4
        assert len(np.unique(c[floor], axis=0)) == len(np.unique(c[up_floor], axis=0)) == 1
        assert not np.array_equal(c[floor][0], c[up_floor][0])
    else:
        assert glb.extras["colour"].startswith("height")
        ceiling = p[:, 1] > p[:, 1].max() - 0.02
        assert not np.array_equal(c[floor][0], c[ceiling][0])
    # trimesh (another reader) gets the same geometry and normals.
    back = trimesh.load(tmp_path / "mesh.glb", force="mesh", process=False)
    np.testing.assert_allclose(back.vertices, p, atol=1e-7)


# ---------------------------------------------------------------------- a whole run


@pytest.fixture(scope="module")
def chosen_run(tmp_path_factory):
    light = tmp_path_factory.mktemp("cfg") / "light.yaml"
    light.write_text(LIGHT)
    out = tmp_path_factory.mktemp("formats") / "run"
    args = ["run", "office", "--duration", "4", "--seed", "0", "-c", str(light)]
    assert main([*args, "-o", str(out), "--formats", "mesh_glb,cloud_laz"]) == 0
    return out


def test_a_run_writes_the_formats_it_is_given(chosen_run):
    names = {p.name for p in chosen_run.iterdir()}
    assert {"mesh.glb", "cloud.laz"} <= names and not (
        names & (EVERY_FILE - {"mesh.glb", "cloud.laz"})
    )
    files = json.loads((chosen_run / "run.json").read_text())["files"]
    assert "mesh.glb" in files and "cloud.laz" in files and "mesh.ply" not in files
    assert load_config(chosen_run / "config.yaml").export.formats == ("mesh_glb", "cloud_laz")


def test_a_runs_glb_stands_on_its_floor_in_y(chosen_run):
    glb = read_glb(chosen_run / "mesh.glb")
    up = glb.normals[:, 1] > 0.95  # facing up: the floor
    assert up.mean() > 0.1
    floor_y = np.median(glb.positions[up, 1])
    assert abs(floor_y) < 0.05  # the office floor lies at z = 0
    assert glb.extras["colour"].startswith("distance")  # a simulated run: by its error


def test_remesh_reads_the_laz_and_rewrites_the_chosen_mesh_only(chosen_run, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(chosen_run, run, symlinks=True)
    before = (run / "mesh.glb").read_bytes()
    assert main(["mesh", str(run), "--method", "ball_pivoting"]) == 0
    assert (run / "mesh.glb").read_bytes() != before
    assert not (run / "mesh.ply").exists()


def test_world_export_to_glb_is_y_up(tmp_path):
    from pcslam.worlds import get_world

    world = get_world(PcslamConfig().world, 0)
    assert main(["world", "export", "office", "-o", str(tmp_path / "office.glb")]) == 0
    back = trimesh.load(tmp_path / "office.glb", force="mesh", process=False)
    lo, hi = world.mesh.bounds
    np.testing.assert_allclose(back.bounds, [[lo[0], lo[2], -hi[1]], [hi[0], hi[2], -lo[1]]],
                               atol=1e-5)  # fmt: skip
