"""ICP odometry: accuracy against the truth, covariance shape, determinism, bad scans."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from pcslam.config import IcpConfig, PcslamConfig, override
from pcslam.geometry.se2 import compose, relative
from pcslam.odometry import IcpIncrement, IcpOdometry
from pcslam.slam import mount_2d


@functools.cache
def _run(world: str, duration: float):
    from pcslam.simulate import simulate
    from pcslam.worlds import get_world

    cfg = override(
        PcslamConfig(),
        world={"name": world},
        simulate={"duration": duration, "vertical": False},
    )
    run = simulate(get_world(cfg.world, cfg.world_seed), cfg)
    return run.frames, mount_2d(run.extrinsics[cfg.lasers.horizontal.frame_id])


def _icp(mount) -> IcpOdometry:
    return IcpOdometry.from_config(IcpConfig(), mount=mount)


def _integrate(frames, mount, wheel=None) -> tuple[np.ndarray, list[IcpIncrement]]:
    """ICP path from the true start; ``wheel(i)`` gives the initial-guess increments."""
    icp = _icp(mount)
    pose = frames[0].truth.pose.copy()
    path, incs = [pose], []
    for i, f in enumerate(frames):
        inc = icp.step(f.scan_h, None if wheel is None or i == 0 else wheel(i))
        incs.append(inc)
        if i:
            pose = compose(pose, inc.delta)
            path.append(pose)
    return np.array(path), incs


def _distance(truth: np.ndarray) -> float:
    return float(np.sum(np.hypot(*np.diff(truth[:, :2], axis=0).T)))


def test_icp_beats_biased_wheels_and_drifts_under_one_percent():
    frames, mount = _run("office", 10.0)
    truth = np.array([f.truth.pose for f in frames])

    # Wheels with a 3 % scale error and a 0.02 rad/m heading bias: the initial guess.
    def biased(i):
        d = relative(frames[i - 1].odom.pose, frames[i].odom.pose)
        return np.array([1.03 * d[0], 1.03 * d[1], d[2] + 0.02 * np.hypot(d[0], d[1])])

    wheel_path = [truth[0]]
    for i in range(1, len(frames)):
        wheel_path.append(compose(wheel_path[-1], biased(i)))
    wheel_err = np.hypot(*(np.array(wheel_path)[-1, :2] - truth[-1, :2]))

    path, incs = _integrate(frames, mount, wheel=biased)
    icp_err = np.hypot(*(path[-1, :2] - truth[-1, :2]))
    dist = _distance(truth)
    assert dist > 4.0
    assert all(inc.ok for inc in incs[1:])
    assert icp_err < 0.01 * dist
    assert icp_err < 0.2 * wheel_err
    # Without wheels (constant-velocity guess, no deskewing), the same bound.
    path_cv, _ = _integrate(frames, mount)
    assert np.hypot(*(path_cv[-1, :2] - truth[-1, :2])) < 0.01 * dist


def _axis_ratio(incs) -> np.ndarray:
    """Per ok increment: variance along the base x axis over the variance across."""
    return np.array([inc.cov[0, 0] / inc.cov[1, 1] for inc in incs if inc.ok])


def test_covariance_large_along_a_corridor_not_in_the_office():
    frames, mount = _run("corridor_loop", 6.0)
    _, incs = _integrate(frames, mount)
    ratio = _axis_ratio(incs)
    # Along a straight plain corridor the base x axis is the corridor's.
    assert np.median(ratio) > 10.0

    frames, mount = _run("office", 10.0)
    _, incs = _integrate(frames, mount)
    cond = [np.linalg.cond(inc.cov[:2, :2]) for inc in incs if inc.ok]
    assert np.median(cond) < 10.0
    # A 1,081-beam scan registers to well under a centimetre per step.
    sig = np.sqrt([inc.cov[0, 0] for inc in incs if inc.ok])
    assert np.median(sig) < 0.01


def test_increments_are_deterministic():
    frames, mount = _run("office", 10.0)
    icp1, icp2 = _icp(mount), _icp(mount)
    a = [icp1.step(f.scan_h) for f in frames[:60]]
    b = [icp2.step(f.scan_h) for f in frames[:60]]
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.delta, y.delta)
        assert np.array_equal(x.cov, y.cov)
        assert x.n_correspondences == y.n_correspondences


@pytest.mark.parametrize("kind", ["inf", "empty", "few"])
def test_bad_scan_is_not_ok_with_a_large_covariance(kind):
    frames, mount = _run("office", 10.0)
    icp = _icp(mount)
    for f in frames[:5]:
        assert icp.step(f.scan_h).status in ("ok", "first")
    scan = frames[5].scan_h
    if kind == "inf":
        bad = dataclasses.replace(scan, ranges=np.full(scan.ranges.size, np.inf, np.float32))
    elif kind == "empty":
        bad = dataclasses.replace(scan, ranges=np.zeros(0, np.float32))
    else:
        r = np.full(scan.ranges.size, np.inf, np.float32)
        r[:5] = scan.ranges[:5]
        bad = dataclasses.replace(scan, ranges=r)
    wheel = relative(frames[4].odom.pose, frames[5].odom.pose)
    inc = icp.step(bad, wheel)
    assert not inc.ok
    assert np.all(np.diag(inc.cov) >= 1.0)
    np.testing.assert_allclose(inc.delta, wheel)
    # The odometry carries on with the next good scan.
    nxt = icp.step(frames[6].scan_h, relative(frames[5].odom.pose, frames[6].odom.pose))
    assert nxt.ok
    true = relative(frames[5].truth.pose, frames[6].truth.pose)
    assert np.hypot(*(nxt.delta[:2] - true[:2])) < 0.01


def test_first_scan_has_no_increment():
    frames, mount = _run("office", 10.0)
    inc = _icp(mount).step(frames[0].scan_h)
    assert inc.status == "first" and not inc.ok
    np.testing.assert_array_equal(inc.delta, np.zeros(3))
