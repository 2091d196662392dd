"""The batch smoother: exact recovery, noise reduction, outliers, frames between steps."""

from __future__ import annotations

import numpy as np
import pytest

from pcslam.ekf.models import LineModel, PointModel
from pcslam.ekf.smoother import smooth
from pcslam.geometry.se2 import compose, relative, wrap_angle

#: A 10 x 6 m room (walls as world lines rho, alpha) with two pillars.
WALLS = {1: (5.0, 0.0), 2: (5.0, np.pi), 3: (3.0, np.pi / 2), 4: (3.0, -np.pi / 2)}
PILLARS = {10: (2.0, 1.0), 11: (-2.5, -1.5)}


def loop_path(n: int = 120) -> np.ndarray:
    """Twice round an ellipse inside the room, heading along the path."""
    t = np.linspace(0.0, 4.0 * np.pi, n)
    x, y = 3.0 * np.cos(t), 1.8 * np.sin(t)
    th = np.arctan2(1.8 * np.cos(t), -3.0 * np.sin(t))
    return np.column_stack([x, y, th])


def factors(truth, rng=None, obs_sigma=(0.0, 0.0), motion_sigma=(0.0, 0.0)):
    """Motion and observation factors of the path (noisy when ``rng`` is given)."""
    line, point = LineModel(), PointModel()
    q = np.diag([0.02**2, 0.02**2, 0.01**2])
    motions = []
    for k in range(1, len(truth)):
        u = relative(truth[k - 1], truth[k])
        if rng is not None:
            u = u + rng.normal(0.0, [motion_sigma[0], motion_sigma[0], motion_sigma[1]])
        motions.append((k - 1, k, u, q))
    observations = []
    r_line = np.diag([0.01**2, 0.005**2])
    r_point = np.diag([0.02**2, 0.01**2])
    for k, pose in enumerate(truth):
        for lid, lm in WALLS.items():
            z = line.h(pose, np.array(lm))
            if rng is not None:
                z = z + rng.normal(0.0, obs_sigma)
            observations.append((k, lid, z, r_line, line))
        for lid, lm in PILLARS.items():
            z = point.h(pose, np.array(lm))
            if rng is not None:
                z = z + rng.normal(0.0, obs_sigma)
            observations.append((k, lid, z, r_point, point))
    return motions, observations


def drifted(truth, bias=0.01):
    """Dead reckoning with a heading bias per step: the smoother's poor starting point."""
    out = [truth[0]]
    for k in range(1, len(truth)):
        u = relative(truth[k - 1], truth[k]) + np.array([0.0, 0.0, bias])
        out.append(compose(out[-1], u))
    return np.array(out)


def all_landmarks(offset=0.0):
    lms = {i: np.array(v) + offset for i, v in WALLS.items()}
    lms.update({i: np.array(v) + offset for i, v in PILLARS.items()})
    return lms


def pose_error(a, b):
    return np.hypot(*(a[:, :2] - b[:, :2]).T), np.abs(wrap_angle(a[:, 2] - b[:, 2]))


def test_exact_factors_recover_the_true_path_and_map():
    truth = loop_path()
    motions, observations = factors(truth)
    start = drifted(truth)
    assert pose_error(start, truth)[0].max() > 0.5  # a real correction to make
    out = smooth(start, motions, observations, all_landmarks(0.05))
    d, h = pose_error(out.poses, truth)
    assert d.max() < 1e-6 and h.max() < 1e-8
    for i, v in all_landmarks().items():
        assert out.landmarks[i] == pytest.approx(v, abs=1e-6)
    assert out.cost[1] < 1e-9 < out.cost[0]


def test_noisy_factors_smoothed_below_the_filter_start():
    rng = np.random.default_rng(4)
    truth = loop_path()
    motions, observations = factors(truth, rng, obs_sigma=(0.01, 0.005), motion_sigma=(0.01, 0.005))
    start = drifted(truth, bias=0.004)
    out = smooth(start, motions, observations, all_landmarks(0.03))
    d0, _ = pose_error(start, truth)
    d1, h1 = pose_error(out.poses, truth)
    # Observations of 1 cm on every step pin every pose to about that.
    assert np.sqrt(np.mean(d1**2)) < 0.02 < 0.2 * np.sqrt(np.mean(d0**2))
    assert np.degrees(h1).max() < 1.0


def test_a_wrong_association_is_downweighted_not_followed():
    truth = loop_path()
    motions, observations = factors(truth)
    line = LineModel()
    # At step 60, the observation of wall 3 is filed under wall 1 (a wrong association).
    wrong = (60, 1, line.h(truth[60], np.array(WALLS[3])), np.diag([0.01**2, 0.005**2]), line)
    out = smooth(drifted(truth), motions, [*observations, wrong], all_landmarks(0.05))
    assert out.downweighted >= 1
    d, _ = pose_error(out.poses, truth)
    assert d.max() < 0.01


def test_frames_between_steps_follow_the_steps_around_them():
    truth = loop_path(121)
    steps = np.arange(0, 121, 2)  # a filter step every other frame
    motions = [
        (int(a), int(b), relative(truth[a], truth[b]), np.diag([4e-4, 4e-4, 1e-4]))
        for a, b in zip(steps[:-1], steps[1:], strict=True)
    ]
    _, observations = factors(truth)
    observations = [o for o in observations if o[0] % 2 == 0]
    start = drifted(truth)  # the online path, in-between frames included
    out = smooth(start, motions, observations, all_landmarks(0.05))
    d, _ = pose_error(out.poses, truth)
    assert d[steps].max() < 1e-6
    # The frames between take the interpolated correction of their neighbours: their
    # error is that of a linear blend over one step, against > 0.5 m before.
    assert pose_error(start, truth)[0].max() > 0.5
    assert d.max() < 0.01


# --------------------------------------------------------------------- on a SLAM run


@pytest.fixture(scope="module")
def room_slam():
    import helpers

    from pcslam.config import PcslamConfig, override
    from pcslam.pipeline import slam_frames
    from pcslam.simulate import simulate

    world = helpers.box_room_world()
    cfg = override(PcslamConfig(), simulate={"laps": 2})
    run = simulate(world, cfg)
    out = {}
    for k in (1, 2):
        kcfg = override(cfg, {"experimental.slam.schedule.step_every": k})
        out[k] = slam_frames(kcfg, run.frames, run.extrinsics)
    return world, out, run


@pytest.mark.parametrize("step_every", [1, 2])
def test_smoothing_a_slam_run_uses_every_applied_association(room_slam, step_every):
    from pcslam.ekf.smoother import smooth_run
    from pcslam.evaluation import ate
    from pcslam.geometry.lines import unique_lines

    world, results, _ = room_slam
    res = results[step_every]
    assert len(res.matches) == int(res.log["n_matched"].sum()) > 100
    out = smooth_run(res)
    assert out.poses.shape == res.poses.shape
    assert out.cost[1] < out.cost[0]
    smoothed, dead = ate(res.truth, out.poses)["rmse"], ate(res.truth, res.odometry)["rmse"]
    assert smoothed < 0.03 and smoothed < dead / 3
    # The smoothed walls are the room's walls.
    truth = unique_lines(world.section(0.3))
    kinds = {lm["id"]: lm["type"] for lm in res.landmarks}
    for lid, (rho, alpha) in out.landmarks.items():
        if kinds[lid] != "line":
            continue
        if rho < 0:
            rho, alpha = -rho, alpha + np.pi
        d = np.abs(truth[:, 0] - rho) + np.abs(wrap_angle(truth[:, 1] - alpha))
        j = int(np.argmin(d))
        assert abs(truth[j, 0] - rho) < 0.03 and abs(wrap_angle(truth[j, 1] - alpha)) < 0.01


def test_smoothing_needs_the_runs_inputs(room_slam):
    import dataclasses

    from pcslam import PcslamError
    from pcslam.ekf.smoother import smooth_run

    res = dataclasses.replace(room_slam[1][1], inputs=None)  # (world, results, run)
    with pytest.raises(PcslamError, match="per-frame inputs"):
        smooth_run(res)


@pytest.mark.parametrize("loop_cauchy", [3.0, 10.0])
def test_loop_closures_pull_a_drifting_chain_back(loop_cauchy):
    truth = loop_path(400)  # twice round: frame i and i + 200 are one place
    q = np.diag([1e-4, 1e-4, 1e-4])
    motions = [
        (k - 1, k, relative(truth[k - 1], truth[k]) + np.array([0.0, 0.0, 0.003]), q)
        for k in range(1, len(truth))
    ]
    start = [truth[0]]
    for _, _, u, _ in motions:
        start.append(compose(start[-1], u))
    start = np.array(start)
    loops = [
        (i, i + 200, relative(truth[i], truth[i + 200]), np.diag([1e-4, 1e-4, 1e-6]))
        for i in range(0, 200, 10)
    ]
    # One loop closure that is wrong by a metre: the kernel must not follow it.
    bad = relative(truth[50], truth[250]) + np.array([1.0, 0.0, 0.0])
    loops.append((50, 250, bad, np.diag([1e-4, 1e-4, 1e-6])))
    out = smooth(start, motions, [], {}, loops=loops, loop_cauchy=loop_cauchy)
    d0, _ = pose_error(start, truth)
    d1, _ = pose_error(out.poses, truth)
    # Without landmarks the first lap keeps its drift shape; the second is tied to it.
    assert d1[200:].max() < 0.25 * d0[200:].max()
    assert out.downweighted_loops >= 1


def test_loop_closures_found_in_the_room_match_the_true_motion(room_slam):
    from pcslam.config import LoopsConfig
    from pcslam.mapping.loops import find_loops
    from pcslam.slam import mount_2d

    _, results, run = room_slam
    res = results[1]
    mount = mount_2d(run.extrinsics["laser_h"], "laser_h")
    found = find_loops(run.frames, res.poses, res.stamps, mount, LoopsConfig())
    assert len(found.factors) >= 10
    for a, b, z, cov in found.factors:
        true = relative(res.truth[a], res.truth[b])
        err = relative(true, z)
        assert np.hypot(err[0], err[1]) < 0.03 and abs(err[2]) < np.radians(1.0)
        assert np.all(np.linalg.eigvalsh(cov) > 0)
