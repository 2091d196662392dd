"""Exports: point clouds (PLY, PCD, LAS/LAZ), the ROS map (PGM + YAML), the landmark CSV;
read back with the libraries a user would open them with."""

from __future__ import annotations

import csv
import math

import laspy
import numpy as np
import pytest
import yaml
from PIL import Image

import pcslam.io.cloud as cloud_io
from pcslam import PcslamError
from pcslam._open3d import open3d
from pcslam.io.cloud import write_cloud, write_registered_cloud
from pcslam.io.landmarks import write_landmarks_csv
from pcslam.io.rosmap import write_ros_map
from pcslam.mapping import RegisteredCloud
from pcslam.mapping.occupancy import OccupancyGrid


@pytest.fixture(scope="module")
def cloud():
    rng = np.random.default_rng(7)
    n = 500
    pts = rng.uniform([-20, -10, 0], [30, 15, 3], (n, 3))
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return {
        "points": pts,
        "origins": pts + rng.uniform(-1, 1, (n, 3)),
        "colors": rng.uniform(0, 1, (n, 3)),
        "normals": normals,
        "sensor": rng.integers(0, 2, n),
    }


def no_leftovers(folder):
    return [p.name for p in folder.iterdir() if p.name.startswith(".")]


@pytest.mark.parametrize("suffix", [".ply", ".pcd"])
def test_ply_and_pcd_read_back_with_open3d(tmp_path, cloud, suffix):
    o3d = open3d()
    path = write_cloud(tmp_path / f"cloud{suffix}", **cloud)
    pc = o3d.io.read_point_cloud(str(path))
    tol = 1e-5  # 4-byte floats in both
    assert np.abs(np.asarray(pc.points) - cloud["points"]).max() < tol
    assert np.abs(np.asarray(pc.normals) - cloud["normals"]).max() < 1e-6
    want = np.round(cloud["colors"] * 255) / 255
    assert np.abs(np.asarray(pc.colors) - want).max() < 1e-6
    # the extra fields survive too (Open3D's tensor reader keeps unknown attributes)
    tp = o3d.t.io.read_point_cloud(str(path))
    assert np.allclose(tp.point["origin_x"].numpy().ravel(), cloud["origins"][:, 0], atol=tol)
    assert np.array_equal(tp.point["sensor"].numpy().ravel(), cloud["sensor"])
    assert no_leftovers(tmp_path) == []


def test_points_only_ply(tmp_path, cloud):
    path = write_cloud(tmp_path / "plain.PLY", cloud["points"])
    pc = open3d().io.read_point_cloud(str(path))
    assert np.array_equal(np.asarray(pc.points), cloud["points"].astype(np.float32))
    assert not pc.has_normals() and not pc.has_colors()


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_and_laz_read_back_with_laspy(tmp_path, cloud, suffix):
    path = write_cloud(tmp_path / f"cloud{suffix}", **cloud)
    las = laspy.read(path)
    assert las.header.are_points_compressed == (suffix == ".laz")
    xyz = np.column_stack([las.x, las.y, las.z])
    assert np.abs(xyz - cloud["points"]).max() <= 0.0005 + 1e-9  # 1 mm grid
    assert np.allclose(las.header.scales, 0.001)
    assert np.array_equal(np.asarray(las.point_source_id), cloud["sensor"])
    rgb = np.column_stack([las.red, las.green, las.blue]) // 257
    assert np.array_equal(rgb, np.round(cloud["colors"] * 255))
    assert np.abs(np.asarray(las.origin_y) - cloud["origins"][:, 1]).max() <= 0.0005 + 1e-9
    assert np.allclose(np.asarray(las.normal_z), cloud["normals"][:, 2], atol=1e-6)


def test_registered_cloud_writes_origins_and_sensor(tmp_path, cloud):
    rc = RegisteredCloud(cloud["points"], cloud["origins"], cloud["sensor"], np.arange(500))
    las = laspy.read(write_registered_cloud(tmp_path / "rc.las", rc))
    assert np.array_equal(np.asarray(las.point_source_id), rc.sensor)
    # The PLY is the viewers' cloud: positions and sensor, no origins (half the bytes).
    tp = open3d().t.io.read_point_cloud(str(write_registered_cloud(tmp_path / "rc.ply", rc)))
    assert "origin_x" not in tp.point and tp.point["positions"].dtype == open3d().core.float32
    assert np.array_equal(tp.point["sensor"].numpy().ravel(), rc.sensor)


@pytest.mark.parametrize("suffix", [".ply", ".laz"])
def test_read_cloud_gives_back_points_origins_and_sensor(tmp_path, cloud, suffix):
    from pcslam.io.cloud import read_cloud

    path = write_cloud(tmp_path / f"c{suffix}", cloud["points"], origins=cloud["origins"],
                       sensor=cloud["sensor"])  # fmt: skip
    back = read_cloud(path)
    tol = 1e-5 if suffix == ".ply" else 0.0005 + 1e-9  # float32, or the 1 mm grid
    assert np.abs(back["points"] - cloud["points"]).max() <= tol
    assert np.abs(back["origins"] - cloud["origins"]).max() <= tol
    assert np.array_equal(back["sensor"], cloud["sensor"])
    (tmp_path / "bad.laz").write_bytes(b"LASF but not really")
    with pytest.raises(PcslamError, match="bad.laz"):
        read_cloud(tmp_path / "bad.laz")


def test_bad_suffix_names_the_file_and_the_formats(tmp_path, cloud):
    with pytest.raises(PcslamError) as err:
        write_cloud(tmp_path / "cloud.xyz", cloud["points"])
    msg = str(err.value)
    assert "cloud.xyz" in msg and all(s in msg for s in (".ply", ".pcd", ".las", ".laz"))
    with pytest.raises(PcslamError, match="colors must be"):
        write_cloud(tmp_path / "c.ply", cloud["points"], colors=np.zeros((3, 3)))
    with pytest.raises(PcslamError, match="NaN"):
        write_cloud(tmp_path / "c.ply", np.full((2, 3), np.nan))
    assert list(tmp_path.iterdir()) == []


def test_a_failing_writer_leaves_no_file(tmp_path, cloud, monkeypatch):
    final = tmp_path / "cloud.ply"

    def half_then_fail(tmp, pts, **kw):
        tmp.write_bytes(b"ply\nformat binary_little_endian 1.0\n")
        raise OSError("disk full")

    monkeypatch.setattr(cloud_io, "_write_ply", half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        write_cloud(final, cloud["points"])
    assert not final.exists()
    assert list(tmp_path.iterdir()) == []
    # an existing file is left as it was
    final.write_bytes(b"old")
    with pytest.raises(OSError):
        write_cloud(final, cloud["points"])
    assert final.read_bytes() == b"old"


# ---------------------------------------------------------------- ROS map


def test_ros_map_round_trip(tmp_path):
    # 4 rows (y) x 6 columns (x); row 0 is the lowest y
    lo = np.zeros((4, 6), dtype=np.float32)  # unknown
    lo[0, :] = -5.0  # free along the bottom
    lo[0, 1] = 5.0  # one occupied cell at the bottom, second column
    lo[3, 5] = 5.0  # and one at the top right
    grid = OccupancyGrid(lo, 0.05, (-1.25, 2.5, 0.0))
    pgm, yml = write_ros_map(tmp_path / "map.pgm", grid, occupied_thresh=0.65, free_thresh=0.196)
    assert pgm.read_bytes().startswith(b"P5\n")
    img = np.asarray(Image.open(pgm))
    assert img.shape == (4, 6) and img.dtype == np.uint8
    # the image's top row is the grid's highest y: not flipped by mistake
    assert img[3, 1] == 0 and img[0, 5] == 0
    assert np.all(img[3, [0, 2, 3, 4, 5]] == 254)
    assert img[1, 2] == 205
    meta = yaml.safe_load(yml.read_text())
    assert meta["image"] == "map.pgm"
    assert meta["resolution"] == 0.05
    assert meta["origin"] == [-1.25, 2.5, 0.0]
    assert meta["negate"] == 0 and meta["mode"] == "trinary"
    assert meta["occupied_thresh"] == 0.65 and meta["free_thresh"] == 0.196
    # map_server's trinary reading of the written values gives the same classes
    p = (255 - img.astype(float)) / 255.0
    assert np.array_equal(p > meta["occupied_thresh"], grid.occupied(0.65)[::-1])
    assert np.array_equal(p < meta["free_thresh"], grid.free(0.196)[::-1])
    assert no_leftovers(tmp_path) == []


def test_ros_map_refuses_other_suffixes_and_inverted_thresholds(tmp_path):
    grid = OccupancyGrid(np.zeros((2, 2)), 0.1, (0, 0, 0))
    with pytest.raises(PcslamError, match="pgm"):
        write_ros_map(tmp_path / "map.png", grid)
    with pytest.raises(PcslamError, match="free_thresh"):
        write_ros_map(tmp_path / "map.pgm", grid, occupied_thresh=0.2, free_thresh=0.6)
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------- landmarks CSV


def test_landmarks_csv(tmp_path):
    landmarks = [
        {
            "id": 3,
            "type": "line",
            "params": {"rho": 2.5, "alpha": math.pi / 2},
            "covariance": [[1e-4, 2e-6], [2e-6, 4e-6]],
            "times_seen": 41,
        },
        {
            "id": 8,
            "type": "point",
            "params": {"x": -1.0, "y": 0.25},
            "covariance": [[9e-4, 0.0], [0.0, 4e-4]],
            "times_seen": 5,
        },
    ]
    path = write_landmarks_csv(tmp_path / "landmarks.csv", landmarks)
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["id"] for r in rows] == ["3", "8"]
    line, point = rows
    assert line["type"] == "line" and line["times_seen"] == "41"
    assert float(line["rho_m"]) == 2.5 and float(line["alpha_deg"]) == pytest.approx(90.0)
    assert float(line["sigma_rho_m"]) == pytest.approx(0.01)
    assert float(line["sigma_alpha_deg"]) == pytest.approx(math.degrees(0.002))
    assert float(line["correlation"]) == pytest.approx(2e-6 / (0.01 * 0.002))
    assert line["x_m"] == "" and point["rho_m"] == ""
    assert float(point["x_m"]) == -1.0 and float(point["y_m"]) == 0.25
    assert float(point["sigma_x_m"]) == pytest.approx(0.03)
    assert float(point["sigma_y_m"]) == pytest.approx(0.02)
    with pytest.raises(PcslamError, match="unknown type 'plane'"):
        write_landmarks_csv(tmp_path / "bad.csv", [{**landmarks[0], "type": "plane"}])
    assert not (tmp_path / "bad.csv").exists()
