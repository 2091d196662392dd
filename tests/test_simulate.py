"""The simulator: route following, determinism, and recorded bags."""

import hashlib

import numpy as np
import pytest

from pcslam.config import PcslamConfig, override
from pcslam.datasets import BagDataset, write_bag
from pcslam.simulate import simulate


def short_cfg(**sim):
    return override(PcslamConfig(), simulate={"duration": 6.0, **sim})


def test_route_is_followed_within_limits(box_room):
    cfg = PcslamConfig()
    run = simulate(box_room, cfg)
    traj = run.trajectory
    assert traj.finished
    # closed route: ends where it started
    assert (
        np.hypot(*(traj.poses[-1, :2] - box_room.start[:2]))
        < 2 * cfg.experimental.robot.goal_tolerance
    )
    v, w = traj.controls.T
    assert v.max() <= cfg.robot.max_speed + 1e-9
    assert np.abs(w).max() <= cfg.robot.max_turn_rate + 1e-9
    assert np.abs(np.diff(v)).max() <= cfg.experimental.robot.max_accel * traj.dt + 1e-9
    # the path passes close to every waypoint
    for wp in box_room.route:
        assert np.hypot(*(traj.poses[:, :2] - wp).T).min() < 0.5
    assert traj.length() == pytest.approx(box_room.route_length(), rel=0.1)
    # one frame per scan at 40 Hz, with truth equal to the trajectory
    assert len(run.frames) == traj.n_steps
    assert np.allclose(np.diff(run.stamps), 0.025)
    f = run.frames[100]
    assert np.array_equal(f.truth.pose, traj.poses[100])
    assert f.scan_h.ranges.size == 1081 and f.scan_v.ranges.size == 1081
    assert f.scan_h.frame_id == "laser_h" and f.scan_v.frame_id == "laser_v"
    # floor contact: the box room's floor is at z = 0
    assert np.allclose(run.base_z, 0.0, atol=1e-5)


def test_wheel_odometry_drifts_but_starts_on_truth(box_room):
    run = simulate(box_room, PcslamConfig())
    assert np.array_equal(run.odometry.poses[0], box_room.start)
    err = np.hypot(*(run.odometry.poses[:, :2] - run.trajectory.poses[:, :2]).T)
    assert 0 < err[-1] < 0.05 * run.trajectory.length()
    cov = run.odometry.covariance
    assert np.all(np.diff(cov[:, 2, 2]) >= -1e-15)  # uncertainty only grows


def test_same_seed_same_output_and_different_seed_differs(box_room):
    a = simulate(box_room, short_cfg())
    b = simulate(box_room, short_cfg())
    c = simulate(box_room, override(short_cfg(), top={"seed": 1}))
    for fa, fb in zip(a.frames, b.frames, strict=True):
        assert np.array_equal(fa.scan_h.ranges, fb.scan_h.ranges)
        assert np.array_equal(fa.scan_v.ranges, fb.scan_v.ranges)
        assert np.array_equal(fa.odom.pose, fb.odom.pose)
    assert not np.array_equal(a.frames[10].scan_h.ranges, c.frames[10].scan_h.ranges)
    assert not np.array_equal(a.odometry.poses[-1], c.odometry.poses[-1])


def _message_digest(bag):
    from rosbags.highlevel import AnyReader

    h = hashlib.sha256()
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            h.update(conn.topic.encode())
            h.update(t.to_bytes(8, "little"))
            h.update(bytes(raw))
    return h.hexdigest()


def test_same_seed_gives_identical_bag_contents(box_room, tmp_path):
    cfg = short_cfg()
    digests = []
    for name in ("a.mcap", "b.mcap"):
        run = simulate(box_room, cfg)
        bag = write_bag(
            tmp_path / name,
            run.frames,
            extrinsics=run.extrinsics,
            cfg=cfg.dataset,
            metadata=run.metadata,
        )
        digests.append(_message_digest(bag))
    assert digests[0] == digests[1]


def test_simulate_write_read_round_trip(box_room, tmp_path):
    cfg = short_cfg()
    run = simulate(box_room, cfg)
    bag = write_bag(
        tmp_path / "run.mcap",
        run.frames,
        extrinsics=run.extrinsics,
        cfg=cfg.dataset,
        metadata=run.metadata,
    )
    ds = BagDataset(bag, cfg.dataset)
    frames = list(ds.frames())
    assert len(frames) == len(run.frames)
    for a, b in zip(run.frames, frames, strict=True):
        assert a.stamp == b.stamp
        for sa, sb in ((a.scan_h, b.scan_h), (a.scan_v, b.scan_v)):
            assert np.array_equal(sa.ranges, sb.ranges)
            assert (sa.angle_min, sa.angle_increment, sa.time_increment) == (
                sb.angle_min,
                sb.angle_increment,
                sb.time_increment,
            )
            assert sa.frame_id == sb.frame_id
        np.testing.assert_allclose(b.odom.pose, a.odom.pose, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.odom.covariance, a.odom.covariance, rtol=0, atol=0)
        np.testing.assert_allclose(b.truth.pose, a.truth.pose, rtol=0, atol=1e-12)
    for frame_id, m in run.extrinsics.items():
        np.testing.assert_allclose(ds.info.extrinsics[frame_id], m, atol=1e-12)
    assert ds.info.metadata["seed"] == cfg.seed
    assert ds.info.metadata["world"]["name"] == "box_room"
