"""ICP odometry: accuracy against the truth, covariance shape, determinism, bad scans."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from pcslam.config import (
    FeatureExtractionConfig,
    FusionConfig,
    PcslamConfig,
    ScanMatchingConfig,
    override,
)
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


#: The wheel calibration's prior sigmas (scale, turn, bias), as a run has them.
PRIOR = FusionConfig().wheel_calibration_prior


def _icp(mount, **settings) -> IcpOdometry:
    """The scan matcher with the default config, or these ``ScanMatchingConfig`` settings."""
    range_sigma = FeatureExtractionConfig().range_sigma
    return IcpOdometry(ScanMatchingConfig(**settings), mount=mount, range_sigma=range_sigma)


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


def _every(frames, k: int):
    """``(a, b, guess)`` for the registrations at every ``k``-th frame ``b``: ``a`` the
    previous one (None at the first) and ``guess`` the wheel increment since it."""
    idx = range(0, len(frames), k)
    for a, b in zip([None, *idx[:-1]], idx, strict=True):
        yield a, b, None if a is None else relative(frames[a].odom.pose, frames[b].odom.pose)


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


def test_map_tree_ages_by_the_frames_a_step_spans(monkeypatch):
    # At experimental.slam.schedule.step_every k each registration spans k frames: the
    # map's k-d tree must be rebuilt by the frames it has aged, not by the registrations
    # it served (counted by registrations, a tree at k = 4 served 20 frames and the
    # office's chained error grew 5-10x, README "Throughput").
    import pcslam.odometry.icp as icp_mod

    builds = []
    real = icp_mod.cKDTree
    monkeypatch.setattr(icp_mod, "cKDTree", lambda *a, **kw: builds.append(1) or real(*a, **kw))
    frames, mount = _run("office", 10.0)
    k = 4
    icp = _icp(mount)
    built_at = []
    for n, (a, b, guess) in enumerate(_every(frames, k)):
        before = len(builds)
        inc = icp.step(frames[b].scan_h, guess, k)
        assert a is None or inc.ok
        if a is not None and len(builds) > before:
            built_at.append(n)
    gaps = np.diff(built_at)
    assert len(built_at) > 10
    # A tree serves the registrations within cov_tree_every frames of its build.
    assert gaps.max() * k < icp.cov_tree_every + k
    assert gaps.max() == -(-icp.cov_tree_every // k)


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


@pytest.mark.parametrize(
    ("every", "follow_guess_sigma", "bound"), [(1, 0.02, 0.02), (4, 0.02, 0.02), (4, 0.0, 0.05)]
)
def test_corridor_increments_not_pulled_to_standing_still_and_weak_along_the_axis(
    every, follow_guess_sigma, bound
):
    # Point-to-point ICP against a map made of the same beam pattern was pulled towards
    # "no motion" along a plain corridor (1.2 of 1.7 cm per scan). Point-to-line
    # residuals say nothing along the walls, but lines through a few map points scatter
    # by degrees and the registration still lost motion: 13 % at every scan with the map
    # tree rebuilt every 5 scans, 33 % every 4, 0.8-1.2 % at every 4th scan (the default
    # experimental.slam.schedule.step_period at 40 Hz). Keeping the guess along the
    # direction the covariance leaves unconstrained loses 0.5 % either way. The
    # covariance is far larger along the axis than across it.
    frames, mount = _run("corridor_loop", 6.0)
    icp = _icp(mount, follow_guess_sigma=follow_guess_sigma)
    err, true, ratio = [], [], []
    for a, b, wheel in _every(frames, every):
        inc = icp.step(frames[b].scan_h, wheel, every)
        if b < 40 or not inc.ok:  # the first second accelerates and turns onto the axis
            continue
        t = relative(frames[a].truth.pose, frames[b].truth.pose)
        err.append(inc.delta[0] - t[0])
        true.append(t[0])
        ratio.append(inc.cov[0, 0] / inc.cov[1, 1])
    assert len(err) > 160 / every
    assert abs(np.mean(err)) < bound * np.mean(true)
    assert np.median(ratio) > 1000.0


def test_follow_guess_keeps_the_guess_only_along_unconstrained_directions():
    from pcslam.odometry.icp import _follow_guess

    start = np.array([1.0, 2.0, 0.5])
    change = np.array([0.03, -0.01, 0.002])
    pose = compose(start, change)
    # Well constrained in every direction: the registration stands.
    np.testing.assert_array_equal(_follow_guess(start, pose, np.eye(3) * 1e-6, 0.02), pose)
    # Blind along a direction at 30 degrees in the plane: the change along it goes.
    u = np.array([np.cos(0.5236), np.sin(0.5236), 0.0])
    cov = np.eye(3) * 1e-6 + 0.01 * np.outer(u, u)
    kept = relative(start, _follow_guess(start, pose, cov, 0.02))
    np.testing.assert_allclose(kept @ u, 0.0, atol=1e-12)
    np.testing.assert_allclose(kept - (kept @ u) * u, change - (change @ u) * u, atol=1e-12)


def test_fused_increment_lies_between_the_two_and_nearer_the_surer_per_axis():
    from pcslam.odometry import fuse_increments

    wheels = np.array([0.020, 0.000, 0.010])
    scan = np.array([0.010, 0.004, 0.012])
    # wheels sure along x, the scan sure across (y) and in heading: a corridor
    q_w = np.diag([0.001, 0.004, 0.002]) ** 2
    q_s = np.diag([0.05, 0.0005, 0.0005]) ** 2
    f = fuse_increments(wheels, q_w, scan, q_s)
    lo, hi = np.minimum(wheels, scan), np.maximum(wheels, scan)
    assert np.all(f.delta >= lo) and np.all(f.delta <= hi)
    assert abs(f.delta[0] - wheels[0]) < abs(f.delta[0] - scan[0])
    assert abs(f.delta[1] - scan[1]) < abs(f.delta[1] - wheels[1])
    assert abs(f.delta[2] - scan[2]) < abs(f.delta[2] - wheels[2])
    assert f.weight[0] < 0.01 and f.weight[1] > 0.9 and f.weight[2] > 0.9
    # more certain than either source, on every axis
    assert np.all(np.diag(f.cov) < np.minimum(np.diag(q_w), np.diag(q_s)))
    # the two agree within their covariances here
    assert f.d2 < 11.34  # chi2(3) 99 %
    # angles either side of pi average across it, not through zero
    g = fuse_increments([0, 0, np.pi - 0.01], np.eye(3), [0, 0, -np.pi + 0.01], np.eye(3))
    assert abs(abs(g.delta[2]) - np.pi) < 1e-9


def _calibration_steps(n, rng, scan_sigma):
    """True increments of a robot driving and turning, the wheels' with a 2 % scale
    error, a 3 % turn error and a 1 deg/m heading bias, and scan increments with noise
    of ``scan_sigma`` (x, y, theta)."""
    from pcslam.ekf.models import motion_noise

    true = np.column_stack([rng.uniform(0.0, 0.1, n), np.zeros(n), rng.normal(0.0, 0.03, n)])
    wheels = true.copy()
    wheels[:, 0] *= 1.02
    wheels[:, 2] = 1.03 * true[:, 2] + np.radians(1.0) * true[:, 0]
    scans = true + rng.normal(0.0, 1.0, (n, 3)) * scan_sigma
    q = [motion_noise(w, 0.015, 0.05, 0.02, 1e-4) for w in wheels]
    return true, wheels, scans, q


def test_wheel_calibration_recovers_the_biases_and_removes_them():
    from pcslam.odometry.calibration import WheelCalibration

    rng = np.random.default_rng(3)
    sigma = np.array([0.003, 0.003, np.radians(0.1)])
    true, wheels, scans, q = _calibration_steps(4000, rng, sigma)
    cal = WheelCalibration(PRIOR)
    np.testing.assert_allclose(cal.correct(wheels[0]), wheels[0])  # young: no change
    for w, s, qw in zip(wheels, scans, q, strict=True):
        cal.update(w, qw, s, np.diag(sigma**2))
    scale, turn, bias = cal.params
    assert scale == pytest.approx(0.02, abs=0.002)
    assert turn == pytest.approx(0.03, abs=0.005)
    assert bias == pytest.approx(np.radians(1.0), abs=np.radians(0.1))
    # Over the route, the corrected wheels drift a tenth as far in heading and distance.
    fixed = np.array([cal.correct(w) for w in wheels])
    for axis in (0, 2):
        raw_err = abs(np.sum(wheels[:, axis] - true[:, axis]))
        assert abs(np.sum(fixed[:, axis] - true[:, axis])) < 0.1 * raw_err, axis


def test_wheel_correction_keeps_an_arc_an_arc_and_its_jacobian_is_its_derivative():
    """The wheels integrate arcs: an increment's side offset is its travel times
    tan(turn / 2). Corrected for a wrong turn, it is still an arc (kept as read, the
    side offset the correction moves would be wrong by all of itself: a differential
    drive's motion noise, without side slip, has no room for it). The Jacobian the
    filter predicts the calibration states with is the correction's derivative."""
    from pcslam.geometry.se2 import arc
    from pcslam.odometry.calibration import correct, correct_jacobian

    params = np.array([0.03, 0.03, np.radians(1.0)])
    for travel, turn in ((0.0175, 0.0), (0.0175, 0.0125), (0.07, -0.05), (0.3, 0.2)):
        u = arc(np.zeros(3), travel, turn, 1.0)  # 1 s at (travel, turn) per second
        x, y, theta = correct(u, params)
        moved = x * (np.tan(theta / 2) - np.tan(u[2] / 2))  # what the correction moves
        assert abs(moved) > 1e-7
        assert abs(y - x * np.tan(theta / 2)) < 1e-9 * abs(moved) + 1e-15
        jac, step = correct_jacobian(u, params), 1e-7
        numeric = np.column_stack(
            [
                (correct(u, params + step * e) - correct(u, params - step * e)) / (2 * step)
                for e in np.eye(3)
            ]
        )
        np.testing.assert_allclose(jac, numeric, rtol=1e-6, atol=1e-12)


def test_wheel_calibration_misfit_tells_whether_its_covariances_are_real():
    """Wheels and scans with the noise their covariances say: each kind of row's misfit
    (the variance of unit weight) is near 1 and the estimate is within 3 sigma of the
    wheels' true errors. Taught with a scan covariance 40 times too large (one scan
    increment's, for a sum of them), the misfit says so, and the sigmas are wider."""
    from pcslam.odometry.calibration import WheelCalibration

    rng = np.random.default_rng(5)
    sigma = np.array([0.003, 0.003, np.radians(0.1)])
    true, wheels, scans, q = _calibration_steps(4000, rng, sigma)
    noise = [rng.multivariate_normal(np.zeros(3), qw) for qw in q]
    wheels = wheels + np.array(noise)
    real, wide = WheelCalibration(PRIOR), WheelCalibration(PRIOR)
    for w, s, qw in zip(wheels, scans, q, strict=True):
        real.update(w, qw, s, np.diag(sigma**2))
        wide.update(w, qw, s, 40.0 * np.diag(sigma**2))
    assert np.all((real.misfit > 0.75) & (real.misfit < 1.3)), real.misfit
    assert np.all(np.abs(real.params - [0.02, 0.03, np.radians(1.0)]) < 3.0 * real.sigma)
    assert np.all(wide.misfit < 0.2), wide.misfit
    assert np.all(wide.sigma > 2.0 * real.sigma)
    assert np.all(np.isnan(WheelCalibration(PRIOR).misfit))


def test_wheel_calibration_learns_no_scale_where_the_scans_are_blind_along_the_axis():
    from pcslam.odometry.calibration import WheelCalibration

    rng = np.random.default_rng(4)
    sigma = np.array([0.003, 0.003, np.radians(0.1)])
    true, wheels, scans, q = _calibration_steps(4000, rng, sigma)
    # A corridor: the scan match's variance along the axis is large (its travel there,
    # the true one plus noise, must then not teach the scale); across the axis and in
    # heading it still measures.
    cov = np.diag([10.0**2, sigma[1] ** 2, sigma[2] ** 2])
    cal = WheelCalibration(PRIOR)
    for w, s, qw in zip(wheels, scans, q, strict=True):
        cal.update(w, qw, s, cov)
    assert abs(cal.params[0]) < 1e-3
    assert cal.sigma[0] > 0.5 * PRIOR[0]
    assert cal.params[2] == pytest.approx(np.radians(1.0), abs=np.radians(0.15))


def test_a_replaced_step_is_taken_back_against_the_map():
    """A rejected match replaced by a wrong step (the wheels 5 cm long): the next
    increment is measured from the replaced pose, so it takes the 5 cm back against the
    local map, and the two steps together agree with the unreplaced matcher's; measured
    from the last registration instead (``retry_delta``) it is the unreplaced one's."""
    frames, mount = _run("office", 10.0)
    plain, replaced = _icp(mount), _icp(mount)
    k = 40
    for i, f in enumerate(frames[: k + 2]):
        wheel = relative(frames[i - 1].odom.pose, f.odom.pose) if i else None
        a, b = plain.step(f.scan_h, wheel), replaced.step(f.scan_h, wheel)
        assert a.ok or i == 0
        if i == k:
            wrong = compose(a.delta, [0.05, 0.0, 0.0])
            replaced.replace_last(wrong)
            step_k = a.delta
        if i == k + 1:
            assert b.delta[0] < a.delta[0] - 0.04  # the 5 cm taken back
            assert a.retry_delta is None  # measured from the registration, as before
            np.testing.assert_allclose(b.retry_delta[:2], a.delta[:2], atol=0.005)
            both = compose(step_k, a.delta)
            both_replaced = compose(wrong, b.delta)
            np.testing.assert_allclose(both_replaced[:2], both[:2], atol=0.005)
            np.testing.assert_allclose(replaced.pose[:2], plain.pose[:2], atol=0.005)


def test_a_wrong_deskew_twist_turns_the_registered_pose_as_its_jacobian_says():
    """The same sweep registered against itself: deskewed with its true twist (the map),
    then with one off by ``+e`` and by ``-e``. Half the difference of the two
    registrations (what is odd in ``e``; the registration's own millimetre scatter is
    even) turns by ``pose_deskew_jacobian @ e``, the share of the deskew's error the
    scan matcher's pose carries (``DeskewTwist``), within 10 %. The rigid offset at the
    beams' mean time is more than 10 % short (17-28 % of the Jacobian on these three
    scans): the walls late in the sweep move more. (The
    position's share, a tenth of a millimetre per 0.01 m/s, is lost in that scatter.)"""
    from pcslam.features.deskew import deskew_offset_jacobian, deskew_scan, pose_deskew_jacobian

    frames, mount = _run("office", 6.0)
    err = np.array([0.05, 0.15])  # m/s, rad/s: the twist used minus the true one
    short = []
    for k in (40, 120, 200):
        v, w = frames[k + 1].truth.twist  # the control over the sweep
        got = []
        for sign in (1.0, -1.0):
            icp = _icp(mount)
            icp.step(deskew_scan(frames[k].scan_h, v, w, mount))
            e = sign * err
            inc = icp.step(deskew_scan(frames[k].scan_h, v + e[0], w + e[1], mount), np.zeros(3))
            assert inc.ok
            got.append(inc.delta)
        odd = 0.5 * (got[0] - got[1])
        want = pose_deskew_jacobian(frames[k].scan_h, mount) @ err
        assert abs(want[2]) > 1.5e-3  # 0.15 rad/s over a 19 ms sweep
        assert abs(odd[2] - want[2]) < 0.1 * abs(want[2]), (k, odd, want)
        beams = np.flatnonzero(np.isfinite(frames[k].scan_h.ranges))
        tau = float(np.mean(beams)) * frames[k].scan_h.time_increment
        short.append(abs(odd[2]) - abs((deskew_offset_jacobian(tau, mount) @ err)[2]))
    assert min(short) > 0.1 * abs(want[2])


def _registration_errors(frames, mount, **settings) -> np.ndarray:
    """Each 0.1 s increment's error from the true guess and the true deskew."""
    from pcslam.features.deskew import deskew_scan
    from pcslam.geometry.se2 import wrap_angle

    icp = _icp(mount, **settings)
    errors, prev = [], None
    for k in range(0, len(frames) - 1, 4):
        scan = deskew_scan(frames[k].scan_h, *frames[k + 1].truth.twist, mount)
        if prev is None:
            icp.step(scan)
        else:
            true = relative(frames[prev].truth.pose, frames[k].truth.pose)
            e = icp.step(scan, true, 4).delta - true
            errors.append([e[0], e[1], wrap_angle(e[2])])
        prev = k
    return np.array(errors)


def test_a_narrow_line_kernel_leaves_the_new_surfaces_out_of_the_registration():
    """Noise-free office scans, the true guess and the true deskew: what is left of an
    increment's error is the registration's own against its map. With the threshold's
    kernel (0.3 m, within its 0.9 m gate) the surfaces a scan is the first to see, far
    off the map's lines, still pull it; a 5 cm kernel leaves them out (README,
    Consistency: over 30 s, 1.5 mm / 0.58 mm / 0.34 mrad rms against 0.29 / 0.11 / 0.047)."""
    from pcslam.simulate import simulate
    from pcslam.worlds import get_world

    cfg = override(
        PcslamConfig(),
        world={"name": "office"},
        simulate={"duration": 10.0, "vertical": False},
        lasers={"horizontal": {"noise_sigma": 0.0, "noise_sigma_per_m": 0.0, "dropout_prob": 0.0}},
    )
    run = simulate(get_world(cfg.world, cfg.world_seed), cfg)
    mount = mount_2d(run.extrinsics[cfg.lasers.horizontal.frame_id])
    wide = _registration_errors(run.frames, mount)
    narrow = _registration_errors(run.frames, mount, line_kernel=0.05)
    rms_wide, rms_narrow = np.sqrt(np.mean(wide**2, axis=0)), np.sqrt(np.mean(narrow**2, axis=0))
    assert np.all(rms_narrow < 0.5 * rms_wide), (rms_wide, rms_narrow)


def test_voxel_means_keep_no_range_error_the_first_point_filter_selects():
    """A wall 1.3 m beside the laser, seen from 0.5 to 4 m along it, 1 cm of range noise.
    KISS-ICP's voxel filter keeps the first point in each 5 cm voxel, and which point
    that is depends on where its noise put it: the kept points sit in front of the wall
    on average, by more than 10 standard errors. The voxels' means do not."""
    from kiss_icp.voxelization import voxel_down_sample

    from pcslam.geometry.registration import voxel_means

    rng = np.random.default_rng(0)
    bearing = np.arange(np.arctan2(1.3, 4.0), np.arctan2(1.3, 0.5), np.radians(0.25))
    clean = 1.3 / np.sin(bearing)
    first, means = [], []
    for _ in range(400):
        r = clean + 0.01 * rng.standard_normal(clean.size)
        pts = np.column_stack([r * np.cos(bearing), r * np.sin(bearing), np.zeros(r.size)])
        first.append(np.mean(voxel_down_sample(pts, 0.05)[:, 1] - 1.3))
        kept = voxel_means(pts, 0.05)
        assert kept.shape[0] == voxel_down_sample(pts, 0.05).shape[0]
        means.append(np.mean(kept[:, 1] - 1.3))
    se = np.std(first) / np.sqrt(len(first))
    assert abs(np.mean(first)) > 10.0 * se
    assert abs(np.mean(means)) < 3.0 * np.std(means) / np.sqrt(len(means))
    # Noise-free, the two agree: the same voxels, every point on the wall.
    pts = np.column_stack([clean * np.cos(bearing), clean * np.sin(bearing), 0.0 * clean])
    np.testing.assert_allclose(voxel_means(pts, 0.05)[:, 1], 1.3, atol=1e-12)
