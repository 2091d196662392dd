"""The whole chain on a short simulated run: every product present, readable and right."""

from __future__ import annotations

import json

import helpers
import numpy as np
import pytest

from pcslam.cli import main

#: Coarser than the defaults so the whole chain runs in seconds; the defaults are
#: measured by scripts/bench/ (meshing.py, the demos).
LIGHT = (
    helpers.LIGHT
    + """\
export: {formats: [mesh_ply, mesh_glb, mesh_obj, mesh_stl, cloud_laz, cloud_ply, cloud_las,
                   cloud_pcd, map, landmarks_csv, results_mcap]}
"""
)


@pytest.fixture(scope="module")
def light_config(tmp_path_factory):
    path = tmp_path_factory.mktemp("cfg") / "light.yaml"
    path.write_text(LIGHT)
    return path


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, light_config):
    out = tmp_path_factory.mktemp("pipeline") / "run"
    args = ["run", "random", "-o", str(out), "--duration", "4", "--seed", "1"]
    assert main([*args, "--config", str(light_config)]) == 0
    return out


def test_summary_holds_the_simulation_s_figures(run_dir):
    """The simulation's summary is taken before its frames are let go (SLAM reads the
    bag): the lasers' valid share is that of the scans, not of none."""
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["frames"] > 0 and summary["distance_m"] > 0
    assert 0.3 < summary["horizontal_valid_fraction"] <= 1.0


def test_run_folder_has_every_product(run_dir):
    for name in (
        "config.yaml", "run.mcap", "ground_truth.tum", "odometry.tum", "trajectory.tum",
        "trajectory.kitti", "landmarks.json", "landmarks.csv", "cloud.ply", "cloud.pcd",
        "cloud.las", "cloud.laz", "mesh.ply", "mesh.obj", "mesh.glb", "mesh.stl", "map.pgm",
        "map.yaml",
        "metrics.json", "report.html", "summary.json", "figures/topdown.png",
        "figures/occupancy.png", "figures/mesh_error.png",
    ):  # fmt: skip
        assert (run_dir / name).exists(), name
    assert not list(run_dir.rglob("*.tmp*")), "temporary files left behind"


def test_cloud_lies_on_the_world_and_mesh_is_scored(run_dir):
    """The registered cloud sits on the true surfaces; the mesh scores are those of a good
    reconstruction of what was seen (4 s of a drive with a near-exact pose)."""
    metrics = json.loads((run_dir / "metrics.json").read_text())
    cloud = metrics["cloud"][metrics["cloud"]["used"]]
    assert cloud["accuracy_median_m"] < 0.02
    mesh = metrics["mesh"]
    assert mesh["triangles"] > 1000
    assert mesh["accuracy_mean_m"] < 0.03
    assert mesh["fscore@10cm"] > 0.9
    traj = metrics["trajectory"]
    assert traj["slam"]["ate"]["rmse"] < 0.05
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["frames"] == 160
    from pcslam.io import read_tum

    stamps, _ = read_tum(run_dir / "ground_truth.tum")
    assert stamps.size == 160 and np.all(np.diff(stamps) > 0)


def test_exports_agree_with_each_other(run_dir):
    import trimesh

    from pcslam._open3d import open3d

    o3d = open3d()
    ply = np.asarray(o3d.io.read_point_cloud(str(run_dir / "cloud.ply")).points)
    pcd = np.asarray(o3d.io.read_point_cloud(str(run_dir / "cloud.pcd")).points)
    assert len(ply) == len(pcd) > 1000
    assert np.allclose(ply, pcd, atol=1e-4)
    # cloud.laz (the default cloud file) holds the same points, in the same order, to
    # within half its scale: what leaving cloud.ply out of the defaults loses.
    import laspy

    las = laspy.read(run_dir / "cloud.laz")
    assert np.all(las.header.scales == 0.001)
    laz = np.column_stack([las.x, las.y, las.z])
    assert laz.shape == ply.shape
    assert np.abs(laz - ply).max() <= 0.0005 + 1e-5  # (+ the PLY's float32 rounding)
    meshes = [trimesh.load(run_dir / f"mesh.{e}", force="mesh") for e in ("ply", "obj", "glb")]
    assert len({len(m.faces) for m in meshes}) == 1
    assert np.allclose(meshes[0].bounds, meshes[1].bounds, atol=1e-5)


def test_replaying_the_bag_gives_the_same_trajectory(run_dir, tmp_path, light_config):
    """`pcslam run --dataset` on the run's own bag: same config + seed, same estimate."""
    out = tmp_path / "replay"
    args = ["run", "--dataset", str(run_dir / "run.mcap"), "-o", str(out), "--seed", "1"]
    args += ["--config", str(light_config)]
    assert main(args) == 0
    a = (run_dir / "trajectory.tum").read_text()
    b = (out / "trajectory.tum").read_text()
    assert a == b
    # The bag names its world, so the replay is scored against it too.
    assert "mesh" in json.loads((out / "metrics.json").read_text())


@pytest.mark.parametrize("backend", ["graph", "ekf"])
def test_worker_processes_give_the_same_products(run_dir, tmp_path, light_config, backend):
    """slam.workers: 2 (the scan matching, the exports and, with the filter's map, the
    relocalisation each in a worker process): every product as the serial run's, byte
    for byte."""
    serial_cfg, cfg = tmp_path / "serial.yaml", tmp_path / "workers.yaml"
    serial_cfg.write_text(light_config.read_text() + f"slam: {{backend: {backend}}}\n")
    cfg.write_text(light_config.read_text() + f"slam: {{workers: 2, backend: {backend}}}\n")
    serial, par = tmp_path / "serial", tmp_path / "par"
    for out, c in ((serial, serial_cfg), (par, cfg)):
        args = ["run", "--dataset", str(run_dir / "run.mcap"), "-o", str(out), "--seed", "1"]
        assert main([*args, "--config", str(c)]) == 0
    placed = sorted(p.name for p in serial.glob("trajectory_*.tum"))
    assert placed == sorted(p.name for p in par.glob("trajectory_*.tum"))
    assert (backend == "ekf") == ("trajectory_relocalised.tum" in placed)
    names = ["trajectory.tum", *placed, "map.pgm", "landmarks.csv"]
    names += ["results.mcap"]
    names += ["cloud.ply", "cloud.laz", "mesh.ply", "mesh.glb"]  # exported by a worker
    for name in names:
        assert (serial / name).read_bytes() == (par / name).read_bytes(), name


def test_remesh_with_another_method(run_dir, tmp_path):
    target = tmp_path / "tsdf.ply"
    assert main(["mesh", str(run_dir), "--method", "tsdf", "-o", str(target)]) == 0
    import trimesh

    m = trimesh.load(target, force="mesh")
    assert len(m.faces) > 500


def test_run_with_world_and_dataset_is_refused(run_dir, capsys):
    assert main(["run", "office", "--dataset", str(run_dir / "run.mcap")]) == 1
    assert "not both" in capsys.readouterr().err


def test_cloud_ply_reads_back_with_origins(tmp_path):
    from pcslam import PcslamError
    from pcslam.io.cloud import read_cloud, write_cloud

    rng = np.random.default_rng(0)
    pts, org = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    sensor = rng.integers(0, 2, 50)
    write_cloud(tmp_path / "c.ply", pts, origins=org, sensor=sensor)
    back = read_cloud(tmp_path / "c.ply")
    f32 = np.float32  # the PLY's positions and origins
    assert np.array_equal(back["points"], pts.astype(f32)) and np.array_equal(
        back["origins"], org.astype(f32)
    )
    assert np.array_equal(back["sensor"], sensor)
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat ascii 1.0\nend_header\n")
    with pytest.raises(PcslamError, match="binary little-endian"):
        read_cloud(tmp_path / "bad.ply")


def test_scan_to_mesh_script_meshes_the_bag_without_truth(run_dir, tmp_path, light_config):
    """scripts/scan_to_mesh.py: the mesh it makes from the bag alone lies on the world."""
    import importlib.util
    from pathlib import Path

    import trimesh

    from pcslam.config import WorldConfig
    from pcslam.scoring import point_mesh_distance
    from pcslam.worlds import get_world

    script = Path(__file__).resolve().parents[1] / "scripts" / "scan_to_mesh.py"
    spec = importlib.util.spec_from_file_location("scan_to_mesh", script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    target = tmp_path / "m.ply"
    args = [str(run_dir / "run.mcap"), "-o", str(target), "-c", str(light_config)]
    assert mod.main([*args, "--seed", "1", "--cloud", str(tmp_path / "c.las")]) == 0
    mesh = trimesh.load(target, force="mesh")
    world = get_world(WorldConfig(name="random"), 1)
    d = point_mesh_distance(np.asarray(mesh.vertices), world.mesh.vertices, world.mesh.faces)
    assert len(mesh.faces) > 500 and np.median(d) < 0.03
    assert (tmp_path / "c.las").is_file()
    assert mod.main([str(tmp_path / "missing.mcap"), "-o", str(target)]) == 1


def test_mine_demo_drives_at_least_250_m_and_ends_with_a_report(tmp_path, light_config):
    """scripts/demo_mine.py: its route is the >= 250 m drive the issue asks for; a few
    seconds of it run the whole chain to a report."""
    import importlib.util
    from pathlib import Path

    from pcslam.config import load_config
    from pcslam.worlds import get_world

    script = Path(__file__).resolve().parents[1] / "scripts" / "demo_mine.py"
    spec = importlib.util.spec_from_file_location("demo_mine", script)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "mine"
    args = ["-o", str(out), "--duration", "2", "-c", str(light_config)]
    assert mod.main(args) == 0
    assert (out / "report.html").is_file() and (out / "mesh.ply").is_file()
    cfg = load_config(out / "config.yaml")
    world = get_world(cfg.world, cfg.world_seed)
    assert world.route_length() >= 250.0
    assert np.allclose(world.route[-1], world.start[:2])  # a closed loop


def test_corrupt_odometry_drifts_the_dataset_once(run_dir, tmp_path):
    """`pcslam slam --corrupt-odometry` sees the drift model applied once, exactly as
    open_dataset with the corruption switched on gives it."""
    from pcslam.config import PcslamConfig, override
    from pcslam.datasets import open_dataset
    from pcslam.pipeline import run_slam

    cfg = override(
        PcslamConfig(),
        {"dataset.corrupt.enabled": True, "slam.odometry": "wheels", "features.planes": False},
        top={"seed": 1},
    )
    bag = run_dir / "run.mcap"
    expected = np.array([f.odom.pose for f in open_dataset(bag, cfg.dataset, seed=1).frames()])
    result, _ = run_slam(cfg, bag, tmp_path / "slam")
    np.testing.assert_array_equal(result.odometry, expected)
    plain = np.array([f.odom.pose for f in open_dataset(bag).frames()])
    assert not np.allclose(result.odometry, plain)
