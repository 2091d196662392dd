"""The live view (pcslam.viz): read back with Rerun's own reader, the runs' outputs the
same with and without it, and a one-line error when the optional extra is missing."""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import helpers
import numpy as np
import pytest
import yaml

from pcslam.cli import main

LIGHT = (
    helpers.LIGHT
    + """\
export: {formats: [cloud_ply, map]}
"""
)


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("viz") / "run.mcap"
    assert main(["simulate", "random", "-o", str(path), "--duration", "4", "--seed", "3"]) == 0
    return path


def _read(rrd: Path) -> dict[str, list[dict]]:
    """Every row of the recording by entity: its timelines and components, as Python."""
    import rerun as rr

    rows: dict[str, list[dict]] = {}
    for chunk in rr.chunk.RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        cols = {n: _values(batch.column(n)) for n in batch.schema.names}
        for i in range(batch.num_rows):
            rows.setdefault(chunk.entity_path, []).append({n: v[i] for n, v in cols.items()})
    for entity in rows:
        rows[entity].sort(key=lambda r: r.get("frame", -1))
    return rows


def _ns(stamps: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(stamps) * 1e9).astype(np.int64)


def _values(column) -> list:
    """A column as Python values; times (timestamps, durations) as integer ns."""
    import pyarrow as pa

    if pa.types.is_timestamp(column.type) or pa.types.is_duration(column.type):
        column = column.cast(pa.int64())
    return column.to_pylist()


# ------------------------------------------------------------------ without rerun


@pytest.mark.parametrize("flag", [["--viz"], ["--viz-save", "v.rrd"]])
@pytest.mark.parametrize("command", ["slam", "run"])
def test_asking_for_the_view_without_rerun_is_one_line(
    command, flag, tmp_path, monkeypatch, capsys
):
    monkeypatch.setitem(sys.modules, "rerun", None)  # as if not installed
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    if command == "slam":
        argv = ["slam", str(tmp_path / "nope.mcap"), "-o", str(out), *flag]
    else:
        argv = ["run", "random", "--duration", "1", "-o", str(out), *flag]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert flag[0] in err and "pcslam[viz]" in err and "rerun-sdk" in err
    assert not out.exists() and not (tmp_path / "v.rrd").exists()


def test_the_view_file_may_not_go_into_the_run_folder(tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["slam", str(tmp_path / "nope.mcap"), "-o", str(out)]
    assert main([*argv, "--viz-save", str(out / "view.rrd")]) == 1
    err = capsys.readouterr().err
    assert "--viz-save" in err and "beside" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_a_wall_band_is_its_95_percent_offset_along_the_normal():
    from pcslam.viz import wall_drawing

    cov = np.array([[0.01, 0.002], [0.002, 0.004]])
    alpha = 0.3
    lm = {"params": {"rho": 2.0, "alpha": alpha}, "covariance": cov.tolist()}
    n = np.array([math.cos(alpha), math.sin(alpha)])
    d = np.array([-n[1], n[0]])
    seg = np.array([2.0 * n - 1.0 * d, 2.0 * n + 3.0 * d])
    walls, band = wall_drawing(lm, seg[None])
    assert len(walls) == 1 and len(band) == 2
    for sign, side in zip((1.0, -1.0), band, strict=True):
        offset = (side - seg) @ n  # along the normal at each end
        assert np.allclose((side - seg) @ d, 0.0)
        for s, off in zip((-1.0, 3.0), offset, strict=True):
            jac = np.array([1.0, -s])
            assert off == pytest.approx(sign * 1.959964 * math.sqrt(jac @ cov @ jac), rel=1e-5)


# ------------------------------------------------------------------ with rerun


def test_slam_view_reads_back_and_leaves_the_outputs_alone(bag, tmp_path):
    pytest.importorskip("rerun")
    from pcslam.config import DatasetConfig
    from pcslam.datasets import BagDataset
    from pcslam.io import read_tum
    from pcslam.viz import APP_ID, LANDMARKS_EVERY, PERIOD

    rrd = tmp_path / "view.rrd"
    assert main(["slam", str(bag), "-o", str(tmp_path / "a"), "--viz-save", str(rrd)]) == 0
    assert main(["slam", str(bag), "-o", str(tmp_path / "b")]) == 0
    for name in ("trajectory.tum", "landmarks.json", "events.json"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries

    import rerun as rr

    (recording,) = rr.chunk.RrdReader(rrd).recordings()
    assert recording.application_id == APP_ID
    assert len(rr.chunk.RrdReader(rrd).store())  # a whole file: its footer indexes the chunks
    rows = _read(rrd)
    stamps, poses = read_tum(tmp_path / "a" / "trajectory.tum")
    ns = _ns(stamps)
    final = poses
    # Live, the view shows the filter's estimate; the graph back end's path (the
    # trajectory) comes at the end.
    log = np.load(tmp_path / "a" / "slam_log.npz")
    if "log_filter_poses" in log.files:
        poses = log["log_filter_poses"]

    robot = rows["/world/robot"]
    frames = np.array([r["frame"] for r in robot])
    assert frames[0] == 0 and np.all(np.diff(frames) > 0)
    assert np.array_equal([r["stamp"] for r in robot], ns[frames])
    # One frame a period: none closer, and none of the period's frames skipped.
    gaps = np.diff(stamps[frames])
    step = float(np.median(np.diff(stamps)))
    assert gaps.min() >= PERIOD - 1e-6 and gaps.max() < PERIOD + step + 1e-6
    xyz = np.array([r["Transform3D:translation"][0] for r in robot])
    assert np.allclose(xyz[:, :2], poses[frames, :2], atol=1e-4)
    angle = np.array([r["Transform3D:rotation_axis_angle"][0]["angle"] for r in robot])
    axis = np.array([r["Transform3D:rotation_axis_angle"][0]["axis"] for r in robot])
    yaw = angle * axis[:, 2]
    assert np.allclose(np.angle(np.exp(1j * (yaw - poses[frames, 2]))), 0.0, atol=1e-5)

    # The scans as the bag has them, in their lasers' frames.
    scans = {round(f.stamp * 1e9): f for f in BagDataset(bag, DatasetConfig()).frames()}
    for r in rows["/world/robot/laser_h/scan"]:
        got = np.array(r["Points3D:positions"])
        want = scans[r["stamp"]].scan_h.points()
        assert got.shape == (len(want), 3) and np.allclose(got[:, :2], want, atol=1e-4)
    assert len(rows["/world/robot/laser_v/scan"]) == len(robot)
    assert len(rows["/world/pose_ellipse"]) == len(robot)
    drawn = [r["frame"] for r in rows["/world/landmarks/walls"][:-1]]  # (the last: the end's)
    assert drawn == list(frames[::LANDMARKS_EVERY])

    # The path drawn so far and, at the end, the estimate and the final map.
    # Each chunk's last drawing holds its frames; the next chunk starts where it ends.
    chunks = sorted(k for k in rows if k.startswith("/world/path/"))
    drawn = [np.array(rows[k][-1]["LineStrips3D:strips"][0])[:, :2] for k in chunks]
    joined = np.vstack([drawn[0]] + [c[1:] for c in drawn[1:]])
    assert np.allclose(joined, poses[: len(joined), :2], atol=1e-4)
    assert len(joined) == frames[-1] + 1
    (estimate,) = rows["/world/estimate"]
    assert np.allclose(np.array(estimate["LineStrips3D:strips"][0])[:, :2], final[:, :2], atol=1e-4)
    lms = json.loads((tmp_path / "a" / "landmarks.json").read_text())["landmarks"]
    pillars = [lm for lm in lms if lm["type"] == "point"]
    last = rows["/world/landmarks/pillars"][-1]
    assert last["stamp"] == ns[-1]
    got = np.array(last["Points3D:positions"] or np.zeros((0, 3))).reshape(-1, 3)
    want = np.array([[p["params"]["x"], p["params"]["y"]] for p in pillars]).reshape(-1, 2)
    assert np.allclose(got[:, :2], want, atol=1e-4)
    ellipses = rows["/world/landmarks/pillar_ellipses"][-1]["LineStrips3D:strips"] or []
    for strip, p in zip(ellipses, pillars, strict=True):
        radius = np.linalg.norm(np.array(strip)[:, :2] - want[pillars.index(p)], axis=1)
        major = math.sqrt(-2 * math.log(0.05)) * math.sqrt(np.linalg.eigvalsh(p["covariance"])[-1])
        assert radius.max() == pytest.approx(major, rel=0.02)
    walls = rows["/world/landmarks/walls"][-1]["LineStrips3D:strips"]
    assert len(walls) >= sum(lm["type"] == "line" for lm in lms) > 0
    counts = [r["Scalars:scalars"][0] for r in rows["/stats/landmarks"]]
    assert counts[-1] == len(lms)


def test_run_view_has_the_cloud_and_the_map(tmp_path):
    pytest.importorskip("rerun")
    from PIL import Image
    from scipy.spatial import cKDTree

    from pcslam.io.cloud import read_cloud
    from pcslam.io.rosmap import FREE, OCCUPIED
    from pcslam.viz import CLOUD_VOXEL

    config = tmp_path / "light.yaml"
    config.write_text(LIGHT)
    rrd, out = tmp_path / "run.rrd", tmp_path / "run"
    argv = ["run", "random", "--duration", "4", "--seed", "1", "-o", str(out)]
    assert main([*argv, "--config", str(config), "--viz-save", str(rrd)]) == 0
    plain = tmp_path / "plain"
    assert main([*argv[:-1], str(plain), "--config", str(config)]) == 0
    for name in ("trajectory.tum", "trajectory_relocalised.tum", "map.pgm", "cloud.ply"):
        if (plain / name).exists() or (out / name).exists():
            assert (out / name).read_bytes() == (plain / name).read_bytes(), name
    rows = _read(rrd)
    stamps = np.loadtxt(out / "trajectory.tum")[:, 0]

    (cloud,) = rows["/world/cloud"]
    assert cloud["stamp"] == _ns(stamps)[-1]
    points = np.array(cloud["Points3D:positions"])
    ply = read_cloud(out / "cloud.ply")["points"]
    assert 0 < len(points) <= len(ply)
    dist, _ = cKDTree(ply).query(points)  # each voxel's mean lies among its points
    assert dist.max() < CLOUD_VOXEL * math.sqrt(3)
    assert len(cloud["Points3D:colors"]) == len(points)
    live = [k for k in rows if k.startswith("/world/cloud_live/")]
    assert live and all(rows[k][-1].get("Clear:is_recursive") is not None for k in live)

    (grid,) = rows["/world/map"]
    texture = grid["Mesh3D:albedo_texture_buffer"][0]
    fmt = grid["Mesh3D:albedo_texture_format"][0]
    pgm = np.asarray(Image.open(out / "map.pgm"))
    h, w = pgm.shape
    assert (fmt["height"], fmt["width"]) == (h, w)
    shade = np.array(texture, dtype=np.uint8).reshape(h, w, 3)[:, :, 0]
    assert np.array_equal(shade == 0, pgm == OCCUPIED) and np.array_equal(shade == 255, pgm == FREE)
    corners = np.array(grid["Mesh3D:vertex_positions"])[:, :2]
    meta = yaml.safe_load((out / "map.yaml").read_text())
    size = (w * meta["resolution"], h * meta["resolution"])
    assert np.allclose(corners.min(axis=0), meta["origin"][:2], atol=1e-4)
    assert np.allclose(corners.max(axis=0) - corners.min(axis=0), size, atol=1e-4)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# (the relay's file is read while it writes it: no footer yet)
@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_the_live_stream_reaches_a_relay(bag, tmp_path):
    """``--viz-url``: what a viewer is sent, as Rerun's own relay saves it."""
    pytest.importorskip("rerun")
    from pcslam.io import read_tum

    exe = Path(sys.executable).with_name("rerun")
    if not exe.is_file() or not hasattr(os, "killpg"):
        pytest.skip("no rerun command beside this Python, or no process groups to end it")
    port, saved = _free_port(), tmp_path / "relay.rrd"
    relay = subprocess.Popen(
        [str(exe), "--serve-relay", "--port", str(port), "--save", str(saved)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # the rerun command runs the relay as its child: end both
    )
    try:
        for _ in range(200):  # until it listens
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            time.sleep(0.05)
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        assert main(["slam", str(bag), "-o", str(tmp_path / "out"), "--viz-url", url]) == 0
        stamps, poses = read_tum(tmp_path / "out" / "trajectory.tum")
        for _ in range(200):  # until the relay has written the estimate
            if saved.is_file() and "/world/estimate" in _read(saved):
                break
            time.sleep(0.05)
    finally:
        os.killpg(relay.pid, signal.SIGTERM)
        relay.wait(timeout=20)
    rows = _read(saved)
    (estimate,) = rows["/world/estimate"]
    assert np.allclose(np.array(estimate["LineStrips3D:strips"][0])[:, :2], poses[:, :2], atol=1e-4)
    assert rows["/world/robot"][0]["stamp"] == _ns(stamps)[0]


def test_bad_view_targets_are_refused_in_one_line(tmp_path, monkeypatch, capsys):
    pytest.importorskip("rerun")
    out = tmp_path / "out"
    argv = ["slam", str(tmp_path / "nope.mcap"), "-o", str(out)]
    assert main([*argv, "--viz-save", str(tmp_path / "view.txt")]) == 1
    assert ".rrd" in capsys.readouterr().err
    for url in ("http://127.0.0.1:9876", f"rerun+http://127.0.0.1:{_free_port()}/proxy"):
        assert main([*argv, "--viz-url", url]) == 1
        err = capsys.readouterr().err
        assert url in err and "rerun+http://" in err and len(err.strip().splitlines()) == 1
    if sys.platform.startswith("linux"):
        monkeypatch.delenv("DISPLAY", raising=False)
        monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
        assert main([*argv, "--viz"]) == 1
        err = capsys.readouterr().err
        assert "display" in err and "--viz-save" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
