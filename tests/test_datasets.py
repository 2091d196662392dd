"""Datasets: ROS 2 bag writing, reading any bag as Frames, and the error messages."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from pcslam import DatasetError
from pcslam.config import DatasetConfig
from pcslam.datasets import (
    BagDataset,
    Dataset,
    open_dataset,
    read_metadata,
    write_bag,
)
from pcslam.datasets import rosbag as rb
from pcslam.geometry import matrix_from_xyz_rpy, wrap_angle
from pcslam.types import Frame, OdomSample, Scan, ns_from_stamp, stamp_from_ns

CFG = DatasetConfig()
PERIOD = 0.025  # s, 40 Hz
EXTRINSICS = {
    "laser_h": matrix_from_xyz_rpy((0.25, 0.0, 0.3), (0.0, 0.0, 0.1)),
    "laser_v": matrix_from_xyz_rpy((0.0, -0.05, 0.8), (0.2, -math.pi / 2, 0.3)),
}
METADATA = {"seed": 7, "world": {"name": "office", "params": {"rooms": 3}}, "note": "ü"}


def make_scan(stamp: float, i: int, frame_id: str = "laser_h", n: int = 181) -> Scan:
    ranges = (1.0 + 0.5 * np.sin(0.1 * np.arange(n) + i)).astype(np.float32)
    ranges[(i + np.arange(0, n, 17)) % n] = np.inf  # no echo
    ranges[(i + 5) % n] = -np.inf  # closer than range_min
    return Scan(
        stamp=stamp,
        ranges=ranges,
        angle_min=-2.356194490192345,
        angle_increment=0.004363323129985824 * 6,
        time_increment=1.0 / 40 / 1440,
        scan_time=PERIOD,
        range_min=0.1,
        range_max=30.0,
        frame_id=frame_id,
    )


def trajectory(t: float) -> np.ndarray:
    """Analytic planar path: x, y linear in t, yaw linear in t and crossing +-pi."""
    return np.array([0.3 * t - 1.0, -0.2 * t + 0.5, wrap_angle(2.9 + 1.5 * (t - 100.0))])


def make_odom(t: float, i: int) -> OdomSample:
    cov = np.array([[1e-4, 2e-5, 3e-6], [2e-5, 2e-4, 4e-6], [3e-6, 4e-6, 5e-5]]) * (1 + i)
    return OdomSample(
        stamp=t, pose=trajectory(t), covariance=cov, twist=np.array([0.36, 1.5]), z=0.01 * i
    )


def ns_exact(t: float) -> float:
    """``t`` as a stamp that survives the trip through integer nanoseconds."""
    return stamp_from_ns(ns_from_stamp(t))


def make_frames(n=12, t0=1700000000.123456789, vertical=True, truth=True, odom_dt=0.0):
    frames = []
    for i in range(n):
        t = ns_exact(t0 + i * PERIOD)
        truth_s = OdomSample(stamp=t, pose=trajectory(t) + 0.01) if truth else None
        frames.append(
            Frame(
                stamp=t,
                scan_h=make_scan(t, i),
                scan_v=make_scan(t, i + 100, "laser_v", n=97) if vertical else None,
                odom=make_odom(ns_exact(t + odom_dt), i),
                truth=truth_s,
            )
        )
    return frames


@pytest.fixture
def bag(tmp_path) -> tuple[Path, list[Frame]]:
    frames = make_frames()
    path = write_bag(tmp_path / "run", frames, extrinsics=EXTRINSICS, cfg=CFG, metadata=METADATA)
    return path, frames


def f32(x: float) -> float:
    return float(np.float32(x))


def assert_scan_equal(got: Scan, want: Scan) -> None:
    assert got.stamp == want.stamp
    assert got.frame_id == want.frame_id
    assert got.ranges.dtype == np.float32
    # Bit-exact, +inf and -inf included.
    assert got.ranges.tobytes() == np.asarray(want.ranges, np.float32).tobytes()
    for name in ("angle_min", "angle_increment", "time_increment", "scan_time"):
        assert getattr(got, name) == f32(getattr(want, name)), name
    assert (got.range_min, got.range_max) == (f32(want.range_min), f32(want.range_max))


def messages(path: Path) -> list[tuple[str, int, bytes]]:
    with AnyReader([path]) as reader:
        return [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]


# --------------------------------------------------------------------------------------
# writing and reading back
# --------------------------------------------------------------------------------------


def test_bag_layout_is_a_ros2_mcap_folder(bag):
    path, _ = bag
    assert sorted(p.name for p in path.iterdir()) == ["metadata.yaml", "pcslam.yaml", "run.mcap"]
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == ["run.mcap"]
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert topics["/scan/horizontal"]["topic_metadata"]["type"] == "sensor_msgs/msg/LaserScan"
    assert topics["/tf_static"]["message_count"] == 1
    assert "durability: 1" in topics["/tf_static"]["topic_metadata"]["offered_qos_profiles"]
    assert yaml.safe_load(info["custom_data"]["pcslam"]) == METADATA
    # No temporary siblings left behind.
    assert [p.name for p in path.parent.iterdir()] == ["run"]


def test_round_trip_frames(bag):
    path, frames = bag
    ds = open_dataset(path, CFG)
    assert isinstance(ds, Dataset)
    got = list(ds.frames())
    assert len(got) == len(frames)
    for g, w in zip(got, frames, strict=True):
        assert g.stamp == w.stamp
        assert_scan_equal(g.scan_h, w.scan_h)
        assert_scan_equal(g.scan_v, w.scan_v)
        assert g.odom.stamp == w.odom.stamp
        np.testing.assert_allclose(g.odom.pose, w.odom.pose, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(g.odom.covariance, w.odom.covariance)
        np.testing.assert_array_equal(g.odom.twist, w.odom.twist)
        assert g.odom.z == w.odom.z
        assert g.truth.stamp == w.truth.stamp
        np.testing.assert_allclose(g.truth.pose, w.truth.pose, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(g.truth.covariance, np.zeros((3, 3)))
    # Frames can be iterated again.
    assert len(list(ds.frames())) == len(frames)


def test_info_extrinsics_and_metadata(bag):
    path, frames = bag
    info = open_dataset(path, CFG).info
    assert info.format == "rosbag2"
    assert info.counts == {
        "/ground_truth": 12,
        "/odom": 12,
        "/scan/horizontal": 12,
        "/scan/vertical": 12,
        "/tf": 12,
        "/tf_static": 1,
    }
    assert info.topics["/odom"] == "nav_msgs/msg/Odometry"
    assert info.has_truth and info.has_vertical
    assert info.n_scans == 12
    assert info.start == frames[0].stamp and info.end == frames[-1].stamp
    assert info.duration == pytest.approx(11 * PERIOD, abs=1e-6)  # stamps near 1.7e9 s
    assert sorted(info.extrinsics) == ["laser_h", "laser_v"]
    for k, m in EXTRINSICS.items():
        np.testing.assert_allclose(info.extrinsics[k], m, rtol=0, atol=1e-12)
    assert info.metadata == METADATA
    assert read_metadata(path) == METADATA
    assert read_metadata(path / "run.mcap") == METADATA


def test_metadata_from_custom_data_without_sidecar(bag):
    path, _ = bag
    (path / "pcslam.yaml").unlink()
    assert read_metadata(path) == METADATA


def test_same_frames_give_identical_messages(tmp_path):
    a = write_bag(tmp_path / "a", make_frames(), extrinsics=EXTRINSICS, cfg=CFG)
    b = write_bag(tmp_path / "b", make_frames(), extrinsics=EXTRINSICS, cfg=CFG)
    ma, mb = messages(a), messages(b)
    assert len(ma) == 12 * 5 + 1  # scans, odometry, /tf, truth; /tf_static
    assert ma == mb
    # Log times are the header stamps.
    first = open_dataset(a).info.start
    assert ma[0][1] == round(first * 1e9)


def test_overwrite_replaces_and_progress_reports(tmp_path):
    path = tmp_path / "run"
    write_bag(path, make_frames(3), extrinsics={}, cfg=CFG)
    done = []
    write_bag(path, make_frames(8), extrinsics={}, cfg=CFG, total=8, progress=done.append)
    assert done[-1] == 8 and done == sorted(done)
    info = open_dataset(path).info
    assert info.n_scans == 8 and info.metadata is None
    # No /tf_static: the lasers are taken to sit at the base (with a warning).
    assert set(info.extrinsics) == {"laser_h", "laser_v"}
    assert all(np.array_equal(m, np.eye(4)) for m in info.extrinsics.values())


def test_optional_streams_absent(tmp_path):
    path = write_bag(
        tmp_path / "bare", make_frames(5, vertical=False, truth=False), extrinsics={}, cfg=CFG
    )
    ds = open_dataset(path)
    assert not ds.info.has_truth and not ds.info.has_vertical
    got = list(ds.frames())
    assert len(got) == 5
    assert all(f.scan_v is None and f.truth is None for f in got)


# --------------------------------------------------------------------------------------
# the hand-written CDR against rosbags
# --------------------------------------------------------------------------------------


def _rosbags_laserscan(ts, scan: Scan):
    t = ts.types
    n = scan.ranges.size
    sec, nsec = divmod(round(scan.stamp * 1e9), 10**9)
    return t["sensor_msgs/msg/LaserScan"](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=scan.frame_id
        ),
        angle_min=scan.angle_min,
        angle_max=scan.angle_min + (n - 1) * scan.angle_increment if n else scan.angle_min,
        angle_increment=scan.angle_increment,
        time_increment=scan.time_increment,
        scan_time=scan.scan_time,
        range_min=scan.range_min,
        range_max=scan.range_max,
        ranges=np.asarray(scan.ranges, np.float32),
        intensities=np.zeros(0, np.float32),
    )


@pytest.mark.parametrize("frame_id", ["", "l", "la", "las", "lase", "laser_h", "laser_v12"])
@pytest.mark.parametrize("n", [0, 1, 181, 1081])
def test_cdr_laserscan_matches_rosbags(frame_id, n):
    ts = get_typestore(Stores.ROS2_HUMBLE)
    scan = make_scan(12.000000001, 3, frame_id, n=max(n, 1))
    if n == 0:
        scan = Scan(**{**scan.__dict__, "ranges": np.zeros(0, np.float32)})
    ours = rb.cdr_laserscan(scan)
    theirs = bytes(ts.serialize_cdr(_rosbags_laserscan(ts, scan), "sensor_msgs/msg/LaserScan"))
    assert ours == theirs
    back = rb._scan_from_cdr(ours)
    ref = rb._scan_from_msg(ts.deserialize_cdr(theirs, "sensor_msgs/msg/LaserScan"))
    assert_scan_equal(back, ref)


@pytest.mark.parametrize("frame_id", ["", "o", "od", "odo", "odom", "world"])
@pytest.mark.parametrize("child", ["", "b", "base_link", "base_footprint"])
def test_cdr_odometry_matches_rosbags(frame_id, child):
    ts = get_typestore(Stores.ROS2_HUMBLE)
    t = ts.types
    s = make_odom(5.5, 2)
    cov = np.zeros((6, 6))
    cov[2, 2] = cov[3, 3] = cov[4, 4] = rb._TINY_VAR
    cov[np.ix_([0, 1, 5], [0, 1, 5])] = s.covariance
    half = 0.5 * s.pose[2]
    msg = t["nav_msgs/msg/Odometry"](
        header=t["std_msgs/msg/Header"](
            stamp=t["builtin_interfaces/msg/Time"](sec=5, nanosec=500000000), frame_id=frame_id
        ),
        child_frame_id=child,
        pose=t["geometry_msgs/msg/PoseWithCovariance"](
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=s.pose[0], y=s.pose[1], z=s.z),
                orientation=t["geometry_msgs/msg/Quaternion"](
                    x=0.0, y=0.0, z=math.sin(half), w=math.cos(half)
                ),
            ),
            covariance=cov.ravel(),
        ),
        twist=t["geometry_msgs/msg/TwistWithCovariance"](
            twist=t["geometry_msgs/msg/Twist"](
                linear=t["geometry_msgs/msg/Vector3"](x=s.twist[0], y=0.0, z=0.0),
                angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=s.twist[1]),
            ),
            covariance=np.zeros(36),
        ),
    )
    theirs = bytes(ts.serialize_cdr(msg, "nav_msgs/msg/Odometry"))
    ours = rb.cdr_odometry(s, frame_id, child)
    assert ours == theirs
    ns, body = rb._odom_from_cdr(ours)
    ns2, body2 = rb._odom_from_msg(ts.deserialize_cdr(theirs, "nav_msgs/msg/Odometry"))
    assert ns == ns2 == 5_500_000_000
    np.testing.assert_array_equal(body, body2)


def test_generic_decoder_agrees_with_fast_path(bag, monkeypatch):
    path, _ = bag
    fast = list(open_dataset(path).frames())
    monkeypatch.setattr(BagDataset, "_fast", staticmethod(lambda reader, raw: False))
    slow = list(open_dataset(path).frames())
    assert len(fast) == len(slow)
    for a, b in zip(fast, slow, strict=True):
        assert_scan_equal(a.scan_h, b.scan_h)
        assert_scan_equal(a.scan_v, b.scan_v)
        np.testing.assert_array_equal(a.odom.pose, b.odom.pose)
        np.testing.assert_array_equal(a.odom.covariance, b.odom.covariance)


# --------------------------------------------------------------------------------------
# interpolation and pairing
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("odom_dt", [-0.0093, 0.0093])
def test_odometry_interpolated_at_scan_stamps(tmp_path, odom_dt):
    frames = make_frames(20, t0=100.0, odom_dt=odom_dt)
    path = write_bag(tmp_path / "interp", frames, extrinsics={}, cfg=CFG)
    got = list(open_dataset(path).frames())
    # Odometry late: the first scan precedes every odometry sample and is skipped.
    # Odometry early: the last scan follows every sample and cannot be interpolated.
    want = frames[1:] if odom_dt > 0 else frames[:-1]
    assert [g.stamp for g in got] == [w.stamp for w in want]
    for g in got:
        assert g.odom.stamp == g.stamp
        expect = trajectory(g.stamp)
        np.testing.assert_allclose(g.odom.pose[:2], expect[:2], rtol=0, atol=1e-9)
        assert abs(wrap_angle(g.odom.pose[2] - expect[2])) < 1e-9
        assert -math.pi < g.odom.pose[2] <= math.pi
        np.testing.assert_allclose(g.odom.twist, [0.36, 1.5])
        # Ground truth coincides with the scans here: exact samples.
        np.testing.assert_allclose(g.truth.pose, trajectory(g.stamp) + 0.01, atol=1e-12)
    # The test path does wrap through +-pi between two scans.
    yaws = np.array([g.odom.pose[2] for g in got])
    assert np.any((yaws[:-1] > 3.0) & (yaws[1:] < -3.0))


def test_vertical_pairing_nearest_within_half_period(tmp_path):
    frames = []
    expected = []
    for i in range(12):
        t = ns_exact(50.0 + i * PERIOD)
        if i == 3:
            # Just beyond half a period from scan 3; nearer to scan 4, which has its own.
            v_stamp = ns_exact(t + 0.0126)
            expected.append(None)
        elif i % 3 == 0:
            v_stamp = None
            expected.append(None)
        else:
            v_stamp = ns_exact(t + (0.004 if i % 3 == 1 else -0.006))
            expected.append(v_stamp)
        v = make_scan(v_stamp, i, "laser_v") if v_stamp is not None else None
        frames.append(Frame(t, make_scan(t, i), v, make_odom(t, i)))
    path = write_bag(tmp_path / "pair", frames, extrinsics={}, cfg=CFG)
    got = list(open_dataset(path).frames())
    assert [None if g.scan_v is None else g.scan_v.stamp for g in got] == expected


# --------------------------------------------------------------------------------------
# atomic writing
# --------------------------------------------------------------------------------------


def test_failed_write_leaves_nothing(tmp_path):
    def broken():
        yield from make_frames(5)
        raise RuntimeError("simulator crashed")

    with pytest.raises(RuntimeError, match="simulator crashed"):
        write_bag(tmp_path / "run", broken(), extrinsics=EXTRINSICS, cfg=CFG)
    assert list(tmp_path.iterdir()) == []

    # An existing bag survives a failed overwrite.
    write_bag(tmp_path / "run", make_frames(4), extrinsics={}, cfg=CFG)
    with pytest.raises(RuntimeError):
        write_bag(tmp_path / "run", broken(), extrinsics={}, cfg=CFG)
    assert [p.name for p in tmp_path.iterdir()] == ["run"]
    assert open_dataset(tmp_path / "run").info.n_scans == 4


def test_bad_metadata_and_extrinsics_rejected(tmp_path):
    with pytest.raises(DatasetError, match="metadata is not plain YAML"):
        write_bag(tmp_path / "x", [], extrinsics={}, cfg=CFG, metadata={"a": np.zeros(2)})
    with pytest.raises(DatasetError, match="'laser_h' must be a finite 4x4"):
        write_bag(tmp_path / "x", [], extrinsics={"laser_h": np.eye(3)}, cfg=CFG)
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------------------
# ROS 1
# --------------------------------------------------------------------------------------


def write_ros1_bag(path: Path, n: int = 6) -> list[Frame]:
    from rosbags.rosbag1 import Writer as Writer1

    ts = get_typestore(Stores.ROS1_NOETIC)
    t = ts.types
    frames = make_frames(n, t0=10.0, vertical=False, truth=False)
    with Writer1(path) as w:
        cs = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        co = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        for i, f in enumerate(frames):
            ns = round(f.stamp * 1e9)
            stamp = t["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            s = f.scan_h
            n_beams = s.ranges.size
            scan = t["sensor_msgs/msg/LaserScan"](
                header=t["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id=s.frame_id),
                angle_min=s.angle_min,
                angle_max=s.angle_min + (n_beams - 1) * s.angle_increment,
                angle_increment=s.angle_increment,
                time_increment=s.time_increment,
                scan_time=s.scan_time,
                range_min=s.range_min,
                range_max=s.range_max,
                ranges=s.ranges,
                intensities=np.zeros(0, np.float32),
            )
            w.write(cs, ns, ts.serialize_ros1(scan, "sensor_msgs/msg/LaserScan"))
            o = f.odom
            cov = np.zeros((6, 6))
            cov[np.ix_([0, 1, 5], [0, 1, 5])] = o.covariance
            half = 0.5 * o.pose[2]
            odom = t["nav_msgs/msg/Odometry"](
                header=t["std_msgs/msg/Header"](seq=i, stamp=stamp, frame_id="odom"),
                child_frame_id="base_link",
                pose=t["geometry_msgs/msg/PoseWithCovariance"](
                    pose=t["geometry_msgs/msg/Pose"](
                        position=t["geometry_msgs/msg/Point"](x=o.pose[0], y=o.pose[1], z=o.z),
                        orientation=t["geometry_msgs/msg/Quaternion"](
                            x=0.0, y=0.0, z=math.sin(half), w=math.cos(half)
                        ),
                    ),
                    covariance=cov.ravel(),
                ),
                twist=t["geometry_msgs/msg/TwistWithCovariance"](
                    twist=t["geometry_msgs/msg/Twist"](
                        linear=t["geometry_msgs/msg/Vector3"](x=o.twist[0], y=0.0, z=0.0),
                        angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=o.twist[1]),
                    ),
                    covariance=np.zeros(36),
                ),
            )
            w.write(co, ns, ts.serialize_ros1(odom, "nav_msgs/msg/Odometry"))
    return frames


def test_ros1_bag_with_topic_options(tmp_path):
    path = tmp_path / "robot.bag"
    frames = write_ros1_bag(path)
    with pytest.raises(DatasetError) as err:
        open_dataset(path)  # default topic names are not in this bag
    msg = str(err.value)
    assert (
        str(path) in msg and "/scan/horizontal" in msg and "dataset.topics.scan_horizontal" in msg
    )
    assert "/scan (6 msgs)" in msg and "/odom (6 msgs)" in msg

    ds = open_dataset(path, DatasetConfig(topics={"scan_horizontal": "/scan", "odom": "/odom"}))
    assert ds.info.format == "rosbag1"
    assert (ds.info.start, ds.info.end) == (frames[0].stamp, frames[-1].stamp)
    assert not ds.info.has_truth and not ds.info.has_vertical
    got = list(ds.frames())
    assert len(got) == len(frames)
    for g, w in zip(got, frames, strict=True):
        assert_scan_equal(g.scan_h, w.scan_h)
        np.testing.assert_allclose(g.odom.pose, w.odom.pose, rtol=0, atol=1e-12)
        np.testing.assert_array_equal(g.odom.covariance, w.odom.covariance)
        np.testing.assert_array_equal(g.odom.twist, w.odom.twist)
        assert g.scan_v is None and g.truth is None


# --------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------


def _clean(msg: str) -> None:
    assert "Traceback" not in msg and "\n" not in msg


def test_missing_path(tmp_path):
    for opener in (open_dataset, BagDataset, read_metadata):
        with pytest.raises(DatasetError, match="no such file or folder") as err:
            opener(tmp_path / "nope.mcap")
        assert str(tmp_path / "nope.mcap") in str(err.value)


def test_empty_bags(tmp_path):
    empty = write_bag(tmp_path / "empty", [], extrinsics={}, cfg=CFG)
    with pytest.raises(DatasetError, match=r"empty \(no messages\)") as err:
        open_dataset(empty)
    assert str(empty) in str(err.value)
    _clean(str(err.value))

    # Messages on the topic, but not one horizontal scan.
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = get_typestore(Stores.ROS2_HUMBLE)
    path = tmp_path / "noscans"
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        w.add_connection(CFG.topics.scan_horizontal, "sensor_msgs/msg/LaserScan", typestore=ts)
        c = w.add_connection(CFG.topics.odom, "nav_msgs/msg/Odometry", typestore=ts)
        w.write(c, 1, rb.cdr_odometry(make_odom(0.0, 0), "odom", "base_link"))
    with pytest.raises(DatasetError, match="no messages on /scan/horizontal"):
        open_dataset(path)


def test_truncated_mcap(bag, tmp_path):
    path, _ = bag
    mcap = path / "run.mcap"
    data = mcap.read_bytes()
    mcap.write_bytes(data[: len(data) // 2])
    for target in (path, mcap):
        with pytest.raises(DatasetError, match="truncated or corrupt") as err:
            open_dataset(target)
        assert str(target) in str(err.value)
        _clean(str(err.value))
    tiny = tmp_path / "tiny.mcap"
    tiny.write_bytes(data[:20])
    with pytest.raises(DatasetError, match="truncated or corrupt"):
        open_dataset(tiny)


def test_garbage_metadata_yaml(bag):
    path, _ = bag
    for garbage in ("just some words", "{{{: [", "rosbag2_bagfile_information: 3\n"):
        (path / "metadata.yaml").write_text(garbage)
        with pytest.raises(DatasetError, match="not a readable bag") as err:
            open_dataset(path)
        assert str(path) in str(err.value)
        _clean(str(err.value))


@pytest.mark.parametrize("name", ["notes.mcap", "picture.bag", "data.db3"])
@pytest.mark.parametrize(
    "content", [b"hello, this is a text file\n" * 10, b"\x89PNG\r\n\x1a\n" + bytes(200)]
)
def test_foreign_files(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(DatasetError, match="not a readable bag") as err:
        open_dataset(path)
    assert str(path) in str(err.value)
    _clean(str(err.value))


def test_unknown_kinds(tmp_path):
    png = tmp_path / "map.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n")
    with pytest.raises(DatasetError, match=r"unknown dataset kind '\.png'"):
        open_dataset(png)
    folder = tmp_path / "folder"
    folder.mkdir()
    (folder / "x.mcap").write_bytes(b"")
    with pytest.raises(DatasetError, match="without metadata.yaml.*x.mcap"):
        open_dataset(folder)


def test_missing_topic_lists_available(bag):
    path, _ = bag
    with pytest.raises(DatasetError) as err:
        open_dataset(path, DatasetConfig(topics={"odom": "/wheel_odom"}))
    msg = str(err.value)
    assert str(path) in msg and "no topic /wheel_odom" in msg and "dataset.topics.odom" in msg
    assert "LaserScan topics: /scan/horizontal (12 msgs), /scan/vertical (12 msgs)" in msg
    assert "Odometry topics: /ground_truth (12 msgs), /odom (12 msgs)" in msg
    _clean(msg)
    with pytest.raises(DatasetError, match="has type sensor_msgs/msg/LaserScan, expected nav"):
        open_dataset(path, DatasetConfig(topics={"odom": "/scan/vertical"}))


# --------------------------------------------------------------------------------------
# checksums and counted drops
# --------------------------------------------------------------------------------------


def long_bag(tmp_path, n=600):
    """A bag of several MCAP chunks (rosbags closes one at 1 MB)."""
    path = write_bag(tmp_path / "long", make_frames(n), extrinsics=EXTRINSICS, cfg=CFG)
    return path, path / "long.mcap"


def test_written_bags_carry_crcs_that_an_independent_reader_accepts(tmp_path):
    stream = pytest.importorskip("mcap.stream_reader")
    records = pytest.importorskip("mcap.records")
    _, mcap = long_bag(tmp_path)
    with open(mcap, "rb") as fh:
        recs = list(stream.StreamReader(fh, emit_chunks=True).records)
    chunks = [r for r in recs if isinstance(r, records.Chunk)]
    assert len(chunks) > 1 and all(c.uncompressed_crc != 0 for c in chunks)
    (end,) = [r for r in recs if isinstance(r, records.DataEnd)]
    (footer,) = [r for r in recs if isinstance(r, records.Footer)]
    assert end.data_section_crc != 0 and footer.summary_crc != 0
    with open(mcap, "rb") as fh:  # every CRC checked, chunks', data section's, summary's
        assert sum(1 for _ in stream.StreamReader(fh, validate_crcs=True).records)


@pytest.mark.parametrize("where", [1 / 3, 1 / 2, 2 / 3])
def test_a_bag_overwritten_mid_chunk_is_an_error(tmp_path, where):
    path, mcap = long_bag(tmp_path)
    data = bytearray(mcap.read_bytes())
    chunks = [r for r in mcap_records(bytes(data)) if r[0] == 0x06]
    _, at, length = chunks[int(len(chunks) * where)]
    at += 9 + length // 2  # inside the chunk's (compressed) records
    data[at : at + 256] = np.random.default_rng(0).bytes(256)
    mcap.write_bytes(bytes(data))
    # A CRC that does not match, or a zstd chunk that no longer decompresses.
    with pytest.raises(DatasetError, match="checksum|corrupt") as err:
        list(open_dataset(path).frames())
    assert str(path) in str(err.value)
    _clean(str(err.value))


def test_a_damaged_summary_is_an_error_on_opening(tmp_path):
    path, mcap = long_bag(tmp_path)
    data = bytearray(mcap.read_bytes())
    data[-200] ^= 0x01  # inside the summary: the statistics or the index
    mcap.write_bytes(bytes(data))
    for target in (path, mcap):
        with pytest.raises(DatasetError, match="summary .* does not match its checksum"):
            open_dataset(target)


def test_bags_without_crcs_still_read(tmp_path):
    # Other writers (and rosbags itself) may leave the CRCs 0: "not available".
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = get_typestore(Stores.ROS2_HUMBLE)
    frames = make_frames(5, vertical=False, truth=False)
    path = tmp_path / "plain"
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        cs = w.add_connection(CFG.topics.scan_horizontal, "sensor_msgs/msg/LaserScan", typestore=ts)
        co = w.add_connection(CFG.topics.odom, "nav_msgs/msg/Odometry", typestore=ts)
        for f in frames:
            w.write(cs, ns_from_stamp(f.stamp), rb.cdr_laserscan(f.scan_h))
            w.write(co, ns_from_stamp(f.stamp), rb.cdr_odometry(f.odom, "odom", "base_link"))
    assert len(list(open_dataset(path).frames())) == 5


def test_scans_outside_the_odometry_are_counted_and_warned(tmp_path, caplog):
    frames = make_frames(20, t0=100.0, odom_dt=0.0093)
    path = write_bag(tmp_path / "late", frames, extrinsics=EXTRINSICS, cfg=CFG)
    ds = open_dataset(path)
    with caplog.at_level("WARNING", logger="pcslam.datasets.rosbag"):
        assert len(list(ds.frames())) == 19
    assert ds.skipped == {"scan_outside_odometry": 1} and ds.reordered == 0
    (w,) = caplog.records
    assert "dropped 1 of 20 scans" in w.getMessage() and "odometry" in w.getMessage()


def write_out_of_order(path, stamps, vertical=False):
    """Horizontal scans written (log time) in line order with the header ``stamps``;
    odometry over the whole span; with ``vertical``, a vertical scan at each stamp."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        cs = w.add_connection(CFG.topics.scan_horizontal, "sensor_msgs/msg/LaserScan", typestore=ts)
        cv = w.add_connection(CFG.topics.scan_vertical, "sensor_msgs/msg/LaserScan", typestore=ts)
        co = w.add_connection(CFG.topics.odom, "nav_msgs/msg/Odometry", typestore=ts)
        for i, t in enumerate(sorted(stamps) + [max(stamps) + PERIOD]):
            w.write(co, ns_from_stamp(t) - 1, rb.cdr_odometry(make_odom(t, i), "odom", "base_link"))
        w.write(
            co,
            ns_from_stamp(min(stamps)) - 2,
            rb.cdr_odometry(make_odom(0, 0), "odom", "base_link"),
        )
        for k, t in enumerate(stamps):
            log_ns = ns_from_stamp(100.0 + k * PERIOD)
            w.write(cs, log_ns, rb.cdr_laserscan(make_scan(t, k)))
            if vertical:
                w.write(
                    cv, log_ns + 1, rb.cdr_laserscan(make_scan(100.0 + k * PERIOD, k, "laser_v"))
                )


def test_scans_stamped_out_of_order_are_dropped_and_counted(tmp_path, caplog):
    stamps = [ns_exact(100.0 + k * PERIOD) for k in range(10)]
    stamps[6] = stamps[2]  # a stale stamp: not after the scan before
    write_out_of_order(tmp_path / "stale", stamps)
    ds = open_dataset(tmp_path / "stale")
    with caplog.at_level("WARNING", logger="pcslam.datasets.rosbag"):
        got = [f.stamp for f in ds.frames()]
    assert got == stamps[:6] + stamps[7:]
    assert ds.skipped == {"scan_stamp_not_after": 1}
    assert any(
        "dropped 1 of 10 scans stamped at or before" in r.getMessage() for r in caplog.records
    )


def test_scans_put_back_in_order_are_counted(tmp_path, caplog):
    stamps = [ns_exact(100.0 + k * PERIOD) for k in range(10)]
    stamps[4], stamps[5] = stamps[5], stamps[4]
    write_out_of_order(tmp_path / "swapped", stamps, vertical=True)
    ds = open_dataset(tmp_path / "swapped")
    with caplog.at_level("WARNING", logger="pcslam.datasets.rosbag"):
        got = [f.stamp for f in ds.frames()]
    assert got == sorted(stamps) and ds.reordered == 1
    assert any(
        "1 of 10 scans arrived after a later-stamped one" in r.getMessage() for r in caplog.records
    )


def mcap_records(data: bytes) -> list[tuple[int, int, int]]:
    """``(opcode, offset, length)`` of an MCAP file's top-level records."""
    out, pos = [], 8
    while pos + 9 <= len(data) - 8:
        op, length = struct.unpack_from("<BQ", data, pos)
        out.append((op, pos, length))
        pos += 9 + length
    return out


@pytest.mark.parametrize(
    ("size", "what"), [(2**60, "damaged length field"), (2**64 - 1, "truncated or corrupt")]
)
def test_a_damaged_length_that_asks_for_terabytes_is_an_error(tmp_path, monkeypatch, size, what):
    # Found by tests/test_fuzz.py: rosbags allocates what a length field says; without
    # CRCs (as other writers leave them) nothing else notices the damage first.
    monkeypatch.setattr(rb, "write_mcap_crcs", lambda path: None)
    # Uncompressed and without /tf, so the chunk index is laid out as counted below.
    path = write_bag(
        tmp_path / "run",
        make_frames(20),
        extrinsics=EXTRINSICS,
        cfg=CFG,
        compression="none",
        tf=False,
    )
    mcap = path / "run.mcap"
    data = bytearray(mcap.read_bytes())
    (_, at, _), *_ = [r for r in mcap_records(bytes(data)) if r[0] == 0x08]  # chunk index
    # Its compressed_size: after the times, offset, length (32), the message index map
    # (4 + 5 channels x 10), its length (8) and the empty compression string (4).
    struct.pack_into("<Q", data, at + 9 + 32 + 4 + 50 + 8 + 4, size)
    mcap.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=what):
        list(open_dataset(path).frames())
