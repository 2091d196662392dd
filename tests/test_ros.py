"""ROS tools: the bags pcslam writes (rosbag2 folder, /tf, real stamps, zstd chunks with
CRCs), results.mcap read back by rosbags and by the mcap library, and a real robot's bag
(TurtleBot3 names, its mount as a chain in /tf_static, or scans only) run through the CLI.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import LIGHT, rewrite_bag, robot_bag, truth_tum
from rosbags.highlevel import AnyReader

from pcslam.cli import main
from pcslam.config import DatasetConfig, PcslamConfig, override
from pcslam.datasets import BagDataset
from pcslam.datasets import rosbag as rb
from pcslam.geometry import matrix_from_xyz_rpy, yaw_from_quaternion
from pcslam.geometry.se2 import compose
from pcslam.io import read_tum
from pcslam.pipeline import record, recorded_stamps, simulate_world
from pcslam.types import ns_from_stamp

mcap_reader = pytest.importorskip("mcap.reader")
mcap_stream = pytest.importorskip("mcap.stream_reader")
mcap_records = pytest.importorskip("mcap.records")

SEED = 1
#: A TurtleBot3 as its ROS 2 driver and robot_state_publisher name things.
TB3 = DatasetConfig(
    topics={"scan_horizontal": "/scan", "scan_vertical": "/scan_vertical", "odom": "/odom"},
    frames={"base": "base_footprint"},
)
TB3_FLAGS = ["--scan-topic", "/scan", "--vertical-topic", "/scan_vertical", "--odom-topic"]
TB3_FLAGS += ["/odom", "--base-frame", "base_footprint"]
TB3_LASERS = {"laser_h": "base_scan", "laser_v": "vertical_scan"}
# base_footprint -> base_link: dyadic offsets, so the chain composes back to pcslam's own
# mounts bit for bit (and the two runs can be compared for equality, not closeness).
FOOTPRINT_T_LINK = matrix_from_xyz_rpy((0.125, 0.0, 0.0625), (0.0, 0.0, 0.0))


def cli(*args: str | Path) -> int:
    return main([str(a) for a in args])


@pytest.fixture(scope="module")
def sim_run():
    cfg = override(
        PcslamConfig(), {"world.name": "random", "simulate.duration": 4.0}, top={"seed": SEED}
    )
    return cfg, simulate_world(cfg)


@pytest.fixture(scope="module")
def bags(sim_run, tmp_path_factory):
    """pcslam's own bag of the run, the same run as a TurtleBot3 records it (no truth),
    the TurtleBot bag with its odometry and /tf left out (a lidar-only robot), and the
    truth as a TUM file in the bags' time."""
    cfg, sim = sim_run
    root = tmp_path_factory.mktemp("bags")
    ours = record(sim, cfg, root / "ours")
    gt = truth_tum(sim, cfg, root / "gt.tum")
    ext = {"base_link": ("base_footprint", FOOTPRINT_T_LINK)}
    for ours_frame, theirs in TB3_LASERS.items():
        m = sim.extrinsics[ours_frame].copy()
        m[:3, 3] -= FOOTPRINT_T_LINK[:3, 3]
        ext[theirs] = ("base_link", m)
    lasers = (TB3_LASERS["laser_h"], TB3_LASERS["laser_v"])
    tb3 = robot_bag(sim, cfg, root / "tb3", lasers, ext, TB3)
    scans = rewrite_bag(tb3, root / "scans", drop={"/odom", "/tf"})
    return {"ours": ours, "tb3": tb3, "scans": scans, "gt": gt}


def evaluate(run: Path, gt: Path) -> dict:
    assert cli("evaluate", run, "-r", gt) == 0
    return json.loads((run / "evaluation.json").read_text())["slam"]


# --------------------------------------------------------------------------------------
# the bag pcslam records
# --------------------------------------------------------------------------------------


def test_recorded_bag_has_tf_real_stamps_and_zstd_chunks_with_crcs(sim_run, bags):
    cfg, sim = sim_run
    bag = bags["ours"]
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "ours.mcap", "pcslam.yaml"]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    start_ns = cfg.experimental.recording.start_time * 1_000_000_000
    assert info["starting_time"]["nanoseconds_since_epoch"] == start_ns
    counts = {
        t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]
    }
    n = len(sim.frames)
    assert counts["/tf"] == counts["/odom"] == counts["/scan/horizontal"] == n
    # Every chunk zstd-compressed, its CRC (of the uncompressed records) filled in, and
    # the mcap library's reader checks them all.
    with open(bag / "ours.mcap", "rb") as fh:
        recs = list(mcap_stream.StreamReader(fh, emit_chunks=True, validate_crcs=True).records)
    chunks = [r for r in recs if isinstance(r, mcap_records.Chunk)]
    assert chunks and {c.compression for c in chunks} == {"zstd"}
    assert all(c.uncompressed_crc for c in chunks)
    assert sum(len(c.data) for c in chunks) < sum(c.uncompressed_size for c in chunks)
    # /tf: odom -> base_link from the wheel odometry, at the frames' stamps exactly.
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/tf"]
        tfs = [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(conns)]
    want_ns = [ns_from_stamp(t) + start_ns for t in sim.stamps]
    assert [t for t, _ in tfs] == want_ns
    for (t, msg), frame in zip(tfs, sim.frames, strict=True):
        (tf,) = msg.transforms
        assert (tf.header.frame_id, tf.child_frame_id) == ("odom", "base_link")
        assert tf.header.stamp.sec * 1_000_000_000 + tf.header.stamp.nanosec == t
        r, q = tf.transform.translation, tf.transform.rotation
        assert (r.x, r.y) == tuple(frame.odom.pose[:2])
        assert yaw_from_quaternion(np.array([q.x, q.y, q.z, q.w])) == pytest.approx(
            frame.odom.pose[2], abs=1e-12
        )


def test_same_config_and_seed_record_the_same_bag_from_its_start_time(sim_run, tmp_path):
    cfg, sim = sim_run
    a, b = record(sim, cfg, tmp_path / "a" / "run"), record(sim, cfg, tmp_path / "b" / "run")
    for name in ("run.mcap", "metadata.yaml", "pcslam.yaml"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    later = override(cfg, {"experimental.recording.start_time": 1_800_000_000})
    c = record(sim, later, tmp_path / "c")
    first = BagDataset(c).info.start
    assert first == pytest.approx(1_800_000_000 + sim.stamps[0], abs=1e-6)


def test_a_frame_reads_back_the_odometry_at_its_own_nanosecond(sim_run, bags):
    """A real date's seconds do not survive a float to the nanosecond: the reader pairs
    a scan with the odometry by the messages' integer stamps, so none is dropped or
    interpolated."""
    cfg, sim = sim_run
    frames = list(BagDataset(bags["ours"]).frames())
    assert len(frames) == len(sim.frames)
    assert np.array_equal([f.stamp for f in frames], recorded_stamps(sim.stamps, cfg))
    for got, want in zip(frames, sim.frames, strict=True):
        for a, b in ((got.odom, want.odom), (got.truth, want.truth)):
            # The very sample (an interpolated one would mix its neighbours'); the yaw
            # through a quaternion.
            assert np.array_equal(a.pose[:2], b.pose[:2])
            assert np.array_equal(a.covariance, b.covariance)
            assert a.pose[2] == pytest.approx(b.pose[2], abs=1e-15)


def test_hand_written_tf_message_matches_rosbags():
    ts = rb._ros2_typestore()
    t = ts.types
    items = [
        (
            1_700_000_000_123_456_789,
            "odom",
            "base_footprint",
            (1.5, -2.0, 0.01),
            (0.0, 0.0, 0.6, 0.8),
        ),
        (1_700_000_000_123_456_789, "map", "o", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
    ]
    msg = t["tf2_msgs/msg/TFMessage"](
        transforms=[
            t["geometry_msgs/msg/TransformStamped"](
                header=t["std_msgs/msg/Header"](
                    stamp=t["builtin_interfaces/msg/Time"](*divmod(ns, 1_000_000_000)), frame_id=p
                ),
                child_frame_id=c,
                transform=t["geometry_msgs/msg/Transform"](
                    translation=t["geometry_msgs/msg/Vector3"](*xyz),
                    rotation=t["geometry_msgs/msg/Quaternion"](*q),
                ),
            )
            for ns, p, c, xyz, q in items
        ]
    )
    assert rb.cdr_tf_message(items) == bytes(ts.serialize_cdr(msg, "tf2_msgs/msg/TFMessage"))


# --------------------------------------------------------------------------------------
# a real robot's bag
# --------------------------------------------------------------------------------------


def test_a_turtlebot_bag_gives_the_same_trajectory_as_pcslams_own(sim_run, bags, tmp_path, capsys):
    """Other topic names, frames and a base_footprint -> base_link -> base_scan chain in
    /tf_static: the mounts are looked up by the scans' own frame_id, chained to the base,
    and the run is the one on pcslam's own bag, pose for pose."""
    cfg, sim = sim_run
    ds = BagDataset(bags["tb3"], TB3)
    assert ds.info.scan_frames == {"horizontal": "base_scan", "vertical": "vertical_scan"}
    for ours_frame, theirs in TB3_LASERS.items():
        assert np.array_equal(
            ds.info.extrinsics[theirs], BagDataset(bags["ours"]).info.extrinsics[ours_frame]
        )
    ours, theirs = tmp_path / "ours", tmp_path / "tb3"
    assert cli("slam", bags["ours"], "-o", ours, "--seed", SEED) == 0
    capsys.readouterr()
    assert cli("slam", bags["tb3"], "-o", theirs, "--seed", SEED, *TB3_FLAGS) == 0
    assert "warning" not in capsys.readouterr().err
    assert (theirs / "trajectory.tum").read_text() == (ours / "trajectory.tum").read_text()
    a, b = evaluate(ours, bags["gt"]), evaluate(theirs, bags["gt"])
    assert a["ate"]["rmse"] == b["ate"]["rmse"] < 0.05
    # pcslam slam's results.mcap: the estimate and the landmarks, in the bag's frames.
    with AnyReader([theirs / "results.mcap"]) as reader:
        assert set(reader.topics) == {"/tf", "/tf_static", "/path", "/landmarks"}
        conn = next(c for c in reader.connections if c.topic == "/tf")
        _, _, raw = next(reader.messages([conn]))
        frames = [
            (tf.header.frame_id, tf.child_frame_id)
            for tf in reader.deserialize(raw, conn.msgtype).transforms
        ]
    assert frames == [("map", "odom"), ("odom", "base_footprint")]


def test_mount_and_frame_mistakes_are_said_on_the_terminal(bags, tmp_path, capsys):
    # The chain ends at base_footprint, not at the base frame given: an error naming it.
    args = ["--scan-topic", "/scan", "--vertical-topic", "/scan_vertical"]
    assert cli("slam", bags["tb3"], "-o", tmp_path / "a", *args, "--base-frame", "odom") == 1
    err = " ".join(capsys.readouterr().err.split())
    assert "base_scan" in err and "--base-frame base_footprint" in err
    # No mount for the laser at all (no /tf_static), and odometry of another frame than
    # the default base_link: warnings on stderr through the CLI's log handler (-q hides
    # them), and the laser placed at the base as they say.
    short = rewrite_bag(bags["tb3"], tmp_path / "short", drop={"/tf_static"}, frames=40)
    assert cli("slam", short, "-o", tmp_path / "b", *args) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert (
        "warning: " in err
        and "no transform from the base frame base_link to frame 'base_scan'" in err
    )
    assert "odometry on /odom is of frame 'base_footprint'" in err
    assert cli("-q", "slam", short, "-o", tmp_path / "c", *args) == 0
    assert "warning" not in capsys.readouterr().err


def test_a_scan_only_bag_runs_with_icp(bags, tmp_path, capsys):
    scans = bags["scans"]
    assert cli("slam", scans, "-o", tmp_path / "wheels", *TB3_FLAGS) == 1
    assert "--odometry icp" in " ".join(capsys.readouterr().err.split())
    out = tmp_path / "icp"
    assert cli("slam", scans, "-o", out, "--odometry", "icp", "--seed", SEED, *TB3_FLAGS) == 0
    slam = evaluate(out, bags["gt"])
    # It starts at the origin (nothing says where the robot is); the shape is the run's.
    assert slam["ate_aligned"]["rmse"] < 0.05
    stamps, poses = read_tum(out / "trajectory.tum")
    _, truth = read_tum(bags["gt"])
    length = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1).sum()
    assert length == pytest.approx(
        np.linalg.norm(np.diff(truth[:, :2], axis=0), axis=1).sum(), rel=0.1
    )
    used = yaml.safe_load((out / "config.yaml").read_text())
    assert used["experimental"]["scan_matching"]["initial_guess"] == "constant_velocity"


# --------------------------------------------------------------------------------------
# results.mcap
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("results")
    light = root / "light.yaml"
    light.write_text(LIGHT)
    out = root / "run"
    assert cli("run", "random", "-o", out, "--duration", 4, "--seed", SEED, "-c", light) == 0
    return out


def _messages(path: Path) -> dict[str, list]:
    with AnyReader([path]) as reader:
        out: dict[str, list] = {}
        for c, t, raw in reader.messages():
            out.setdefault(c.topic, []).append((t, reader.deserialize(raw, c.msgtype)))
    return out


def test_results_bag_reads_back_with_the_mcap_library(run_dir):
    path = run_dir / "results.mcap"
    manifest = json.loads((run_dir / "run.json").read_text())
    assert "results.mcap" in manifest["files"]
    from pcslam.io.results_bag import CLOUD_CHUNK

    with open(path, "rb") as fh:
        reader = mcap_reader.make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        topics = {
            c.id: (c.topic, summary.schemas[c.schema_id].name) for c in summary.channels.values()
        }
        counts = {topics[i][0]: n for i, n in summary.statistics.channel_message_counts.items()}
        log_times = [(topics[m.channel_id][0], m.log_time) for _, _, m in reader.iter_messages()]
        chunks = {ix.compression for ix in summary.chunk_indexes}
    assert chunks == {"zstd"}
    assert {s.encoding for s in schemas.values()} == {"ros2msg"}
    assert "geometry_msgs/PoseStamped[] poses" in schemas["nav_msgs/msg/Path"].data.decode()
    expected = {
        "/tf": "tf2_msgs/msg/TFMessage",
        "/tf_static": "tf2_msgs/msg/TFMessage",
        "/path": "nav_msgs/msg/Path",
        "/map": "nav_msgs/msg/OccupancyGrid",
        "/cloud": "sensor_msgs/msg/PointCloud2",
        "/landmarks": "visualization_msgs/msg/MarkerArray",
    }
    if (run_dir / "trajectory_relocalised.tum").exists():  # (the poses that placed the map)
        expected["/path/relocalised"] = "nav_msgs/msg/Path"
    assert dict(topics.values()) == expected
    stamps, _ = read_tum(run_dir / "trajectory.tum")
    from pcslam.io.cloud import read_cloud

    n_points = len(read_cloud(run_dir / "cloud.laz")["points"])
    assert counts["/tf"] == stamps.size
    assert counts["/cloud"] <= math.ceil(n_points / CLOUD_CHUNK)
    assert all(counts[t] == 1 for t in ("/path", "/map", "/landmarks", "/tf_static"))
    # rosbags reads the same messages at the same times.
    with AnyReader([path]) as r:
        assert sorted((c.topic, t) for c, t, _ in r.messages()) == sorted(log_times)


def test_results_bag_holds_the_runs_estimate_map_cloud_and_landmarks(run_dir):
    msgs = _messages(run_dir / "results.mcap")
    stamps, poses = read_tum(run_dir / "trajectory.tum")
    # /tf: map -> odom -> base_link is the estimate, at the trajectory's stamps.
    tf_times, map_base = [], []
    for t, msg in msgs["/tf"]:
        a, b = msg.transforms
        assert (a.header.frame_id, a.child_frame_id, b.child_frame_id) == (
            "map",
            "odom",
            "base_link",
        )
        planar = [
            (x.transform.translation.x, x.transform.translation.y,
             yaw_from_quaternion(np.array([x.transform.rotation.x, x.transform.rotation.y,
                                           x.transform.rotation.z, x.transform.rotation.w])))
            for x in (a, b)
        ]  # fmt: skip
        map_base.append(compose(np.array(planar[0]), np.array(planar[1])))
        tf_times.append(t)
    assert np.allclose(np.array(tf_times) / 1e9, stamps, atol=1e-6, rtol=0)
    assert np.allclose(map_base, poses, atol=1e-9)
    # /path: every pose of trajectory.tum, stamped as there.
    ((_, path),) = msgs["/path"]
    got = np.array([(p.pose.position.x, p.pose.position.y) for p in path.poses])
    got_t = np.array([p.header.stamp.sec + p.header.stamp.nanosec / 1e9 for p in path.poses])
    assert path.header.frame_id == "map" and np.array_equal(got, poses[:, :2])
    assert np.allclose(got_t, stamps, atol=1e-6, rtol=0)
    if (run_dir / "trajectory_relocalised.tum").exists():
        ((_, reloc),) = msgs["/path/relocalised"]
        _, rel = read_tum(run_dir / "trajectory_relocalised.tum")
        placed = [(p.pose.position.x, p.pose.position.y) for p in reloc.poses]
        assert np.array_equal(placed, rel[:, :2])
    else:
        assert "/path/relocalised" not in msgs
    # /map: map.pgm's cells (its rows flipped: the image's top row is the highest y).
    ((_, grid),) = msgs["/map"]
    meta = yaml.safe_load((run_dir / "map.yaml").read_text())
    pgm = (run_dir / "map.pgm").read_bytes()
    h, w = grid.info.height, grid.info.width
    img = np.frombuffer(pgm[-h * w :], dtype=np.uint8).reshape(h, w)[::-1]
    cells = np.asarray(grid.data).reshape(h, w)
    assert np.array_equal(cells == 100, img == 0) and np.array_equal(cells == 0, img == 254)
    assert np.array_equal(cells == -1, img == 205)
    assert grid.info.resolution == pytest.approx(meta["resolution"])
    assert (grid.info.origin.position.x, grid.info.origin.position.y) == tuple(meta["origin"][:2])
    # /cloud: the registered cloud thinned to the meshing voxel, x y z float32, in chunks
    # stamped in time order: one point per voxel, each the mean of cloud.laz's points there.
    from scipy.spatial import cKDTree

    from pcslam.io.cloud import read_cloud

    parts = [m for _, m in msgs["/cloud"]]
    assert [f.name for f in parts[0].fields] == ["x", "y", "z"] and parts[0].point_step == 12
    pts = np.concatenate([np.frombuffer(bytes(m.data), dtype="<f4").reshape(-1, 3) for m in parts])
    full = read_cloud(run_dir / "cloud.laz")["points"]
    voxel = yaml.safe_load((run_dir / "config.yaml").read_text())["meshing"]["voxel_size"]
    cells = np.unique(np.floor(full / voxel).astype(np.int64), axis=0)
    # (cloud.laz is at 1 mm: a point that close to a voxel's face may sit in the next one)
    assert len(pts) == pytest.approx(len(cells), rel=0.02) and len(pts) < 0.8 * len(full)
    assert cKDTree(full).query(pts)[0].max() < voxel * math.sqrt(3)
    t_cloud = [t for t, _ in msgs["/cloud"]]
    assert t_cloud == sorted(t_cloud) and stamps[0] * 1e9 <= t_cloud[0] <= t_cloud[-1]
    # /landmarks: each pillar with its 95 % ellipse, each wall line as seen with its band.
    lms = json.loads((run_dir / "landmarks.json").read_text())["landmarks"]
    ((_, arr),) = msgs["/landmarks"]
    by_ns: dict[str, dict[int, object]] = {}
    for mk in arr.markers[1:]:
        by_ns.setdefault(mk.ns, {})[mk.id] = mk
    assert arr.markers[0].action == 3  # DELETEALL
    points = {lm["id"]: lm for lm in lms if lm["type"] == "point"}
    lines = {lm["id"] for lm in lms if lm["type"] == "line"}
    assert set(by_ns["pillars"]) == set(by_ns["pillar_ellipses"]) == set(points)
    assert set(by_ns["walls"]) == set(by_ns["wall_bands"]) and set(by_ns["walls"]) <= lines
    assert len(by_ns["walls"]) >= 0.5 * len(lines)
    for lm_id, lm in points.items():
        ell = by_ns["pillar_ellipses"][lm_id]
        axes = 2 * math.sqrt(-2 * math.log(0.05)) * np.sqrt(np.linalg.eigvalsh(lm["covariance"]))
        assert sorted([ell.scale.x, ell.scale.y]) == pytest.approx(sorted(axes), rel=1e-6)
        assert (ell.pose.position.x, ell.pose.position.y) == (lm["params"]["x"], lm["params"]["y"])


CLOUD_VOXEL = {"meshing.voxel_size": 0.25, "experimental.recording.cloud_voxel": 0.5}


def test_results_bag_of_a_small_map_draws_the_landmarks_uncertainty(tmp_path):
    """A wall line y = 2 seen from x = -1 to 3 and a pillar: the wall's marker spans what
    was seen, its 95 % band is 1.96 sigma of rho wide at the line's foot and widens with
    the heading's variance away from it; /cloud is thinned to the meshing voxel, or to
    experimental.recording.cloud_voxel."""
    from pcslam.io.results_bag import write_results_bag
    from pcslam.mapping.cloud import RegisteredCloud
    from pcslam.mapping.occupancy import OccupancyGrid
    from pcslam.pipeline import MapProducts
    from pcslam.slam import SlamResult

    k = 5
    stamps = 1_700_000_000 + 0.1 * np.arange(k)
    poses = np.column_stack([np.zeros(k), np.zeros(k), np.zeros(k)])
    cov_line = np.array([[0.01**2, 0.0], [0.0, 0.02**2]])
    wall = {"rho": 2.0, "alpha": math.pi / 2}
    pillar = {"x": 1.0, "y": -1.0}
    lms = [
        {"id": 3, "type": "line", "params": wall, "covariance": cov_line.tolist()},
        {"id": 7, "type": "point", "params": pillar, "covariance": [[0.04, 0.01], [0.01, 0.01]]},
    ]
    # Sightings of the wall from the base (the laser at the base): its ends x = -1 and 3.
    sightings = np.array([[0, 3, -1.0, 2.0, 3.0, 2.0]])
    slam = SlamResult(
        stamps,
        poses,
        np.zeros((k, 3, 3)),
        poses.copy(),
        None,
        np.zeros(k),
        lms,
        {},
        sightings=sightings,
    )
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (5000, 3))
    cloud = RegisteredCloud(pts, np.zeros_like(pts), np.zeros(5000), rng.integers(0, k, 5000))
    grid = OccupancyGrid(np.zeros((4, 6), np.float32), 0.5, (-1.0, -1.0, 0.0))
    maps = MapProducts(cloud, poses, "online", {}, {}, grid)
    # By default /cloud is thinned to the meshing voxel; cloud_voxel sets another.
    for changes, voxel in (({"meshing.voxel_size": 0.25}, 0.25), (CLOUD_VOXEL, 0.5)):
        cfg = override(PcslamConfig(), changes)
        path = write_results_bag(tmp_path / f"r{voxel}.mcap", slam, cfg, {}, maps=maps)
        msgs = _messages(path)
        n = sum(m.width for _, m in msgs["/cloud"])
        assert n == len(cloud.voxel_down(voxel)) < len(cloud)
    assert "/path/online" not in msgs
    ((_, arr),) = msgs["/landmarks"]
    mk = {(m.ns, m.id): m for m in arr.markers[1:]}
    seen = [(p.x, p.y) for p in mk["walls", 3].points]
    assert np.allclose(sorted(seen), [(-1.0, 2.0), (3.0, 2.0)], atol=1e-12)
    band = np.array([(p.x, p.y) for p in mk["wall_bands", 3].points])
    # At s along the wall from its foot (0, 2) the band is 1.96 sqrt(s_rho^2 + s^2 s_a^2).
    half = 1.959963984540054 * np.sqrt(0.01**2 + band[:, 0] ** 2 * 0.02**2)
    assert np.allclose(np.abs(band[:, 1] - 2.0), half, atol=1e-12)
    assert {round(v, 9) for v in band[:, 0]} == {-1.0, 3.0}
    ell = mk["pillar_ellipses", 7]
    evals, evecs = np.linalg.eigh(np.array(lms[1]["covariance"]))
    assert ell.scale.x == pytest.approx(2 * math.sqrt(-2 * math.log(0.05) * evals[1]))
    yaw = yaw_from_quaternion(
        np.array(
            [
                ell.pose.orientation.x,
                ell.pose.orientation.y,
                ell.pose.orientation.z,
                ell.pose.orientation.w,
            ]
        )
    )
    assert abs(math.sin(yaw - math.atan2(evecs[1, 1], evecs[0, 1]))) < 1e-9
