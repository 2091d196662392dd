"""A bag's IMU (``--imu-topic``): the gyro's yaw rate, turned into the base frame by the
IMU's mount in /tf_static, gives the odometry's heading (gyrodometry), its noise reaches
the filter's motion model, and the bad inputs are said.

The bag is built as a TurtleBot3's ROS 2 drivers name things (``/scan``, ``/odom``,
``/imu`` in frame ``imu_link``), from a simulated run whose wheels turn 5 % too far, with
a gyro sampled from the true turn rate plus white noise.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from helpers import LIGHT, bag_offset_ns, rewrite_bag, robot_bag, truth_tum

from pcslam import DatasetError
from pcslam.cli import main
from pcslam.config import DatasetConfig, PcslamConfig, SlamSettings, override
from pcslam.datasets import BagDataset
from pcslam.datasets import rosbag as rb
from pcslam.datasets.gyro import Gyro, gyrodometry
from pcslam.ekf.models import motion_noise
from pcslam.geometry import matrix_from_xyz_rpy, wrap_angle
from pcslam.pipeline import simulate_world
from pcslam.slam.schedule import gyro_heading_var, wheel_increment
from pcslam.types import OdomSample

SEED = 1
#: The simulated wheels' track is this much wider than the odometry assumes: every turn
#: reads this much too far.
TURN_SCALE_ERROR = 0.05
GYRO_HZ = 200.0
GYRO_SIGMA = 0.005  # rad/s, white noise per sample
#: base_footprint -> imu_link: upside down and turned a quarter, so a reader that ignored
#: the mount would integrate the turn backwards.
IMU_MOUNT = matrix_from_xyz_rpy((-0.032, 0.0, 0.068), (math.pi, 0.0, math.pi / 2))
TB3 = {"scan_horizontal": "/scan", "scan_vertical": "/scan_vertical", "odom": "/odom"}
TB3_FLAGS = ["--scan-topic", "/scan", "--vertical-topic", "/scan_vertical"]
TB3_FLAGS += ["--odom-topic", "/odom", "--base-frame", "base_footprint"]


def cli(*args: str | Path) -> int:
    return main([str(a) for a in args])


def tb3(**topics) -> DatasetConfig:
    return DatasetConfig(topics={**TB3, **topics}, frames={"base": "base_footprint"})


@pytest.fixture(scope="module")
def sim_run():
    cfg = override(
        PcslamConfig(),
        {
            "world.name": "random",
            # Just before the world's first corner: the run turns through it.
            "world.start": (13.0, 4.0, 0.0),
            "simulate.duration": 6.0,
            "wheels.track_error": TURN_SCALE_ERROR,
        },
        top={"seed": SEED},
    )
    return cfg, simulate_world(cfg)


def true_rate(sim, t: np.ndarray) -> np.ndarray:
    """The true yaw rate at simulated times ``t`` (s from 0): the step's held control."""
    traj = sim.trajectory
    k = np.floor(np.asarray(t) / traj.dt).astype(np.int64)
    inside = (k >= 0) & (k < traj.n_steps)
    return np.where(inside, traj.controls[np.clip(k, 0, traj.n_steps - 1), 1], 0.0)


def imu_messages(sim, offset_ns: int, *, start=-0.02, end=None, covariance=True, seed=SEED):
    """``(ns, CDR bytes)`` of a 200 Hz gyro from ``start`` to ``end`` (s of the run),
    stamped off the scans' grid, its rate the truth's plus white noise, in ``imu_link``,
    serialized by rosbags."""
    ts = rb._ros2_typestore()
    t = ts.types
    end = sim.stamps[-1] + 0.02 if end is None else end
    times = np.arange(start + 0.0013, end, 1.0 / GYRO_HZ)
    rng = np.random.default_rng(seed)
    rate = true_rate(sim, times) + GYRO_SIGMA * rng.standard_normal(times.size)
    imu_r_base = IMU_MOUNT[:3, :3].T
    cov = np.diag([GYRO_SIGMA**2] * 3).ravel() if covariance else np.zeros(9)
    out = []
    for ti, w in zip(times, rate, strict=True):
        ns = round(ti * 1e9) + offset_ns
        omega = imu_r_base @ np.array([0.0, 0.0, w])
        msg = t["sensor_msgs/msg/Imu"](
            header=t["std_msgs/msg/Header"](
                stamp=t["builtin_interfaces/msg/Time"](*divmod(ns, 1_000_000_000)),
                frame_id="imu_link",
            ),
            orientation=t["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0),
            orientation_covariance=np.array([-1.0] + [0.0] * 8),
            angular_velocity=t["geometry_msgs/msg/Vector3"](*omega),
            angular_velocity_covariance=cov,
            linear_acceleration=t["geometry_msgs/msg/Vector3"](0.0, 0.0, 9.81),
            linear_acceleration_covariance=np.zeros(9),
        )
        out.append((ns, bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/Imu"))))
    return out


def with_imu(src: Path, dst: Path, imu, *, topic="/imu", drop=()) -> Path:
    """``src``'s messages (without the topics ``drop``) and ``imu`` on ``topic``, in time
    order, as another recorder writes them."""
    add = [(ns, topic, "sensor_msgs/msg/Imu", raw) for ns, raw in imu]
    return rewrite_bag(src, dst, drop=drop, add=add)


@pytest.fixture(scope="module")
def bags(sim_run, tmp_path_factory):
    """The run as a TurtleBot3 records it: without and with /imu, the truth as TUM."""
    cfg, sim = sim_run
    root = tmp_path_factory.mktemp("imu")
    gt = truth_tum(sim, cfg, root / "gt.tum")
    ext = {
        "base_scan": ("base_footprint", sim.extrinsics["laser_h"]),
        "vertical_scan": ("base_footprint", sim.extrinsics["laser_v"]),
        "imu_link": ("base_footprint", IMU_MOUNT),
    }
    wheels = robot_bag(sim, cfg, root / "wheels", ("base_scan", "vertical_scan"), ext, tb3())
    offset = bag_offset_ns(cfg)
    imu = imu_messages(sim, offset)
    return {
        "wheels": wheels,
        "imu": with_imu(wheels, root / "imu", imu),
        "gt": gt,
        "offset": offset,
        "root": root,
    }


def heading_errors(frames, sim) -> np.ndarray:
    truth = sim.trajectory.poses[: len(frames), 2]
    return np.abs(wrap_angle(np.array([f.odom.pose[2] for f in frames]) - truth))


# --------------------------------------------------------------------------------------
# reading the gyro
# --------------------------------------------------------------------------------------


def test_the_gyro_gives_the_heading_the_wheels_turn_wrong(sim_run, bags):
    cfg, sim = sim_run
    wheels = list(BagDataset(bags["imu"], tb3()).frames())
    ds = BagDataset(bags["imu"], tb3(imu="/imu"))
    assert ds.info.gyro == "/imu"
    np.testing.assert_allclose(ds.info.extrinsics["imu_link"], IMU_MOUNT, atol=1e-12)
    gyro = list(ds.frames())
    assert len(gyro) == len(wheels) == len(sim.frames)
    turned = np.abs(np.diff(sim.trajectory.poses[:, 2])).sum()
    assert turned > 1.0  # the run turns enough for the wheels' turn scale to show
    off, on = heading_errors(wheels, sim), heading_errors(gyro, sim)
    # The wheels' error is their turn scale's share of the turn; the gyro's a small
    # fraction of it.
    assert off.max() > 0.5 * TURN_SCALE_ERROR * turned
    assert on.max() < 0.1 * off.max()

    # The translation the wheels', turned by the gyro: the position drifts less too.
    def end_error(frames):
        return np.hypot(*(frames[-1].odom.pose[:2] - sim.trajectory.poses[len(frames) - 1, :2]))

    assert end_error(gyro) < 0.5 * end_error(wheels)

    # The distance driven is the wheels' (the gyro does not change the step lengths).
    def length(frames):
        xy = np.array([f.odom.pose[:2] for f in frames])
        return np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()

    assert length(gyro) == pytest.approx(length(wheels), rel=1e-3)


def test_the_heading_variance_is_the_gyros_random_walk(sim_run, bags):
    _, sim = sim_run
    frames = list(BagDataset(bags["imu"], tb3(imu="/imu")).frames())
    var = np.array([f.odom.heading_var for f in frames])
    assert var[0] == 0.0 and np.all(np.diff(var) >= 0)
    assert all(f.odom.wheel_time == 0.0 for f in frames)  # the gyro covers the whole run
    span = frames[-1].stamp - frames[0].stamp
    # The message's variance, integrated at the gyro's period: s2 * dt per second.
    assert var[-1] == pytest.approx(GYRO_SIGMA**2 / GYRO_HZ * span, rel=0.02)
    # The twist's turn rate is the gyro's.
    rate = np.array([f.odom.twist[1] for f in frames])
    assert np.abs(rate - true_rate(sim, sim.stamps[: len(frames)])).mean() < 4 * GYRO_SIGMA


def test_without_covariance_the_default_rate_variance(sim_run, bags, tmp_path):
    cfg, sim = sim_run
    imu = imu_messages(sim, bags["offset"], covariance=False)
    bag = with_imu(bags["wheels"], tmp_path / "nocov", imu)
    frames = list(BagDataset(bag, tb3(imu="/imu")).frames())
    span = frames[-1].stamp - frames[0].stamp
    assert frames[-1].odom.heading_var == pytest.approx(
        rb.DEFAULT_GYRO_RATE_VAR / GYRO_HZ * span, rel=0.02
    )


def test_the_fast_imu_reader_matches_rosbags(sim_run, bags):
    _, sim = sim_run
    ts = rb._ros2_typestore()
    for _, raw in imu_messages(sim, bags["offset"], end=0.05):
        ns, frame, body = rb._imu_from_cdr(raw)
        want = rb._imu_from_msg(ts.deserialize_cdr(raw, "sensor_msgs/msg/Imu"))
        assert (ns, frame) == want[:2]
        np.testing.assert_array_equal(body, want[2])


def test_the_same_bag_as_ros1_gives_the_same_odometry(bags, tmp_path):
    """rosbags' converter writes the bag as ROS 1, read through rosbags' deserializer
    (not the CDR fast path): the very same odometry."""
    from rosbags.convert import convert
    from rosbags.typesys import Stores, get_typestore

    ros1 = tmp_path / "imu.bag"
    ts = get_typestore(Stores.ROS2_HUMBLE)
    convert([bags["imu"]], ros1, "mcap", 8, None, "file", ts, None, [], [], [], [])
    ds = BagDataset(ros1, tb3(imu="/imu"))
    assert ds.info.format == "rosbag1" and ds.info.gyro == "/imu"
    got, want = list(ds.frames()), list(BagDataset(bags["imu"], tb3(imu="/imu")).frames())
    assert len(got) == len(want)
    for a, b in zip(got, want, strict=True):
        assert np.array_equal(a.odom.pose, b.odom.pose)
        assert a.odom.heading_var == b.odom.heading_var


def test_gyro_steps_beyond_its_samples_keep_the_wheels_heading():
    """Steps the gyro does not cover (before, after, across a gap) turn as the wheels
    say and count as wheel time; the others as the gyro integrates."""
    ns = np.arange(0, 11) * 100_000_000  # wheels at 10 Hz over 1 s
    yaw = np.linspace(0.0, 1.0, 11)  # the wheels say 0.1 rad a step
    xy = np.column_stack([np.linspace(0, 1, 11), np.zeros(11)])
    # The gyro at 100 Hz says 0.5 rad/s, from 0.2 s to 0.8 s, with a gap 0.45-0.55 s.
    t = np.arange(0.2, 0.8001, 0.01)
    t = t[(t < 0.449) | (t > 0.551)]
    g = gyrodometry(ns, xy, yaw, np.ones(11), Gyro.of(np.round(t * 1e9), 0.5 + 0 * t, 1e-4 + 0 * t))
    d = np.diff(np.unwrap(g.yaw))
    wheel_steps = [0, 1, 4, 5, 8, 9]  # before 0.2 s (a period's hold), the gap, after
    np.testing.assert_allclose(d[wheel_steps], 0.1, atol=1e-12)
    np.testing.assert_allclose(np.delete(d, wheel_steps), 0.05, atol=1e-12)
    assert g.uncovered == len(wheel_steps)
    np.testing.assert_allclose(g.wheel_time[-1], 0.1 * len(wheel_steps), atol=1e-9)
    assert g.heading_var[-1] == pytest.approx(1e-4 * 0.01 * 0.1 * 4, rel=1e-6)


# --------------------------------------------------------------------------------------
# the filter's motion noise
# --------------------------------------------------------------------------------------


def test_the_gyros_variance_replaces_the_wheels_heading_noise():
    cfg = SlamSettings.resolve(PcslamConfig())
    m = cfg.motion
    u = np.array([0.05, 0.0, 0.2])
    wheels = motion_noise(u, 0.01, 0.0, 0.0, 5e-5, 1e-4, m.heading_slip, side_slip=False)
    gyro = motion_noise(
        u, 0.01, 0.0, 0.0, 5e-5, 1e-4, m.heading_slip, side_slip=False, heading_var=1e-7
    )
    assert gyro[2, 2] == pytest.approx(1e-7 + 1e-4**2)
    assert gyro[2, 2] < 0.1 * wheels[2, 2]
    assert gyro[0, 0] == wheels[0, 0]  # the translation keeps the wheels' model
    assert gyro[1, 1] == pytest.approx(0.25 * 0.05**2 * gyro[2, 2] + 1e-12)

    def sample(var, wheel_time=0.0):
        return OdomSample(0.0, np.zeros(3), heading_var=var, wheel_time=wheel_time)

    assert gyro_heading_var(sample(1e-7), sample(3e-7)) == pytest.approx(2e-7)
    assert gyro_heading_var(sample(None), sample(3e-7)) is None
    assert gyro_heading_var(sample(1e-7), sample(3e-7, wheel_time=0.1)) is None
    q = wheel_increment(cfg, np.zeros(3), u, 0.1, 2e-7)[1]
    assert q[2, 2] == pytest.approx(2e-7 + m.alpha_floor_rot**2)


# --------------------------------------------------------------------------------------
# runs
# --------------------------------------------------------------------------------------


def _ate(run: Path, gt: Path) -> float:
    assert cli("evaluate", run, "-r", gt) == 0
    return json.loads((run / "evaluation.json").read_text())["slam"]["ate"]["rmse"]


def test_pcslam_run_on_a_bag_with_an_imu(bags, tmp_path, capsys):
    light = tmp_path / "light.yaml"
    light.write_text(LIGHT)
    out = tmp_path / "run"
    args = ["run", "--dataset", bags["imu"], "-o", out, "--seed", SEED, "-c", light]
    assert cli(*args, *TB3_FLAGS, "--imu-topic", "/imu", "--formats", "mesh_ply,map") == 0
    assert "warning" not in capsys.readouterr().err
    used = yaml.safe_load((out / "config.yaml").read_text())
    assert used["dataset"]["topics"]["imu"] == "/imu"
    assert (out / "mesh.ply").is_file() and (out / "map.yaml").is_file()
    assert _ate(out, bags["gt"]) < 0.05


def test_wheels_only_slam_predicts_with_the_gyros_turn(bags, tmp_path):
    """The filter predicting with the wheels alone: with the gyro, the motion it predicts
    with (its dead reckoning) loses the wheels' turn error; the estimate holds either way,
    the walls correcting the heading the wheels get wrong."""
    runs = {}
    for name, extra in (("wheels", []), ("gyro", ["--imu-topic", "/imu"])):
        out = tmp_path / name
        args = ["slam", bags["imu"], "-o", out, "--seed", SEED, "--odometry", "wheels"]
        assert cli(*args, *TB3_FLAGS, *extra) == 0
        assert cli("evaluate", out, "-r", bags["gt"]) == 0
        runs[name] = json.loads((out / "evaluation.json").read_text())
    dead = {k: v["dead_reckoning"]["ate"]["rmse"] for k, v in runs.items()}
    assert dead["gyro"] < 0.5 * dead["wheels"]
    for run in runs.values():
        assert run["slam"]["ate"]["rmse"] < 0.1 * dead["wheels"]


def test_a_bag_of_scans_and_an_imu_runs_with_icp_turned_by_the_gyro(sim_run, bags, tmp_path):
    _, sim = sim_run
    imu = imu_messages(sim, bags["offset"])
    bag = with_imu(bags["wheels"], tmp_path / "scans_imu", imu, drop={"/odom", "/tf"})
    ds = BagDataset(bag, tb3(imu="/imu"))
    assert not ds.info.has_odometry and ds.info.gyro == "/imu"
    frames = list(ds.frames())
    # The heading is the gyro's (from 0: nothing says where the robot faced), no travel.
    start = sim.trajectory.poses[0, 2]
    truth = sim.trajectory.poses[: len(frames), 2] - start
    got = np.array([f.odom.pose[2] for f in frames])
    assert np.abs(wrap_angle(got - truth)).max() < 0.01
    assert all(np.array_equal(f.odom.pose[:2], [0.0, 0.0]) for f in frames)
    out = tmp_path / "icp"
    flags = ["--scan-topic", "/scan", "--vertical-topic", "/scan_vertical"]
    flags += ["--base-frame", "base_footprint", "--imu-topic", "/imu"]
    assert cli("slam", bag, "-o", out, "--odometry", "icp", "--seed", SEED, *flags) == 0
    used = yaml.safe_load((out / "config.yaml").read_text())
    assert used["experimental"]["scan_matching"]["initial_guess"] == "gyro"
    assert cli("evaluate", out, "-r", bags["gt"]) == 0
    slam = json.loads((out / "evaluation.json").read_text())["slam"]
    assert slam["ate_aligned"]["rmse"] < 0.05


# --------------------------------------------------------------------------------------
# bad input
# --------------------------------------------------------------------------------------


def test_a_missing_or_mistyped_imu_topic_names_the_imu_topics(bags):
    with pytest.raises(DatasetError) as err:
        BagDataset(bags["imu"], tb3(imu="/imu/data"))
    msg = str(err.value)
    assert "/imu/data" in msg and "--imu-topic" in msg and "Imu topics: /imu (" in msg
    with pytest.raises(DatasetError) as err:
        BagDataset(bags["imu"], tb3(imu="/odom"))
    msg = str(err.value)
    assert "/odom" in msg and "nav_msgs/msg/Odometry" in msg and "Imu topics: /imu (" in msg
    with pytest.raises(DatasetError, match="Imu topics: none"):
        BagDataset(bags["wheels"], tb3(imu="/imu"))


def test_an_imu_not_named_is_said_not_guessed(bags, caplog):
    with caplog.at_level(logging.WARNING, logger="pcslam"):
        ds = BagDataset(bags["imu"], tb3())
    assert ds.info.gyro is None
    text = " ".join(caplog.text.split())
    assert "Imu topics (/imu (" in text and "--imu-topic /imu" in text


def test_a_gyro_that_starts_late_leaves_the_wheels_heading_before(sim_run, bags, tmp_path, caplog):
    _, sim = sim_run
    late = 2.0
    bag = with_imu(bags["wheels"], tmp_path / "late", imu_messages(sim, bags["offset"], start=late))
    with caplog.at_level(logging.WARNING, logger="pcslam"):
        frames = list(BagDataset(bag, tb3(imu="/imu")).frames())
    text = " ".join(caplog.text.split())
    assert "the gyro on /imu has no samples over" in text and "the heading is the wheels'" in text
    wheels = list(BagDataset(bags["wheels"], tb3()).frames())
    before = [k for k, f in enumerate(frames) if f.stamp - frames[0].stamp < late - 0.05]
    for k in before:  # the wheels' odometry exactly
        np.testing.assert_allclose(frames[k].odom.pose, wheels[k].odom.pose, atol=1e-9)
        assert frames[k].odom.wheel_time > 0 or k == 0
    # After: the gyro's increments (the heading error stops growing).
    err = heading_errors(frames, sim)
    after = err[before[-1] + 2 :]
    assert np.ptp(after) < 0.1 * heading_errors(wheels, sim).max()


def test_an_imu_without_angular_velocity_is_refused(sim_run, bags, tmp_path):
    ts = rb._ros2_typestore()
    raw = imu_messages(sim_run[1], bags["offset"], end=0.1)
    msgs = []
    for ns, data in raw:
        msg = ts.deserialize_cdr(data, "sensor_msgs/msg/Imu")
        none = np.array([-1.0] + [0.0] * 8)
        msg = dataclasses.replace(msg, angular_velocity_covariance=none)
        msgs.append((ns, bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/Imu"))))
    bag = with_imu(bags["wheels"], tmp_path / "nogyro", msgs)
    with pytest.raises(DatasetError, match=r"no angular velocity.*drop --imu-topic"):
        BagDataset(bag, tb3(imu="/imu"))


def test_the_imu_topic_flag_on_a_wrong_topic_fails_on_the_terminal(bags, tmp_path, capsys):
    args = ["slam", bags["imu"], "-o", tmp_path / "x", *TB3_FLAGS, "--imu-topic", "/gyro"]
    assert cli(*args) == 1
    err = " ".join(capsys.readouterr().err.split())
    assert "/gyro" in err and "Imu topics: /imu (" in err
