"""The correlative matcher, the pose graph and its loop closures."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pcslam.geometry.correlative import LikelihoodField, _placed, correlative_match
from pcslam.geometry.se2 import compose, relative


def _room(step: float = 0.02) -> np.ndarray:
    """Wall points of an L-shaped room with a pillar-like box: no symmetry to alias on."""
    segs = [
        ((0, 0), (8, 0)),
        ((8, 0), (8, 3)),
        ((8, 3), (4, 3)),
        ((4, 3), (4, 6)),
        ((4, 6), (0, 6)),
        ((0, 6), (0, 0)),
        ((2, 2), (2.6, 2)),
        ((2.6, 2), (2.6, 2.5)),
    ]
    pts = []
    for a, b in segs:
        a, b = np.asarray(a, float), np.asarray(b, float)
        n = max(int(np.linalg.norm(b - a) / step), 2)
        pts.append(a + np.linspace(0, 1, n)[:, None] * (b - a))
    return np.vstack(pts)


def _seen_from(world: np.ndarray, pose, rng, keep: float = 0.5, noise: float = 0.005):
    """The world points in the frame of ``pose``, a random share kept, with noise."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    local = (world - pose[:2]) @ np.array([[c, -s], [s, c]])
    local = local[rng.random(len(local)) < keep]
    return local + rng.normal(0.0, noise, local.shape)


def _brute(points, field, guess, window):
    res = field.resolution
    reach = max(float(np.percentile(np.hypot(*points.T), 90)), res)
    d_theta = res / reach
    n_theta = int(window[2] / d_theta)
    nx, ny = (int(math.ceil(w / res)) for w in window[:2])
    h, w = field.values.shape
    best = -1.0
    for a in range(-n_theta, n_theta + 1):
        th = guess[2] + a * d_theta
        for ox in range(-nx, nx + 1):
            for oy in range(-ny, ny + 1):
                ij = field.cells(_placed(points, th, guess[:2] + res * np.array([ox, oy])))
                ok = (ij[:, 0] >= 0) & (ij[:, 0] < h) & (ij[:, 1] >= 0) & (ij[:, 1] < w)
                v = np.zeros(len(ij))
                v[ok] = field.values[ij[ok, 0], ij[ok, 1]]
                best = max(best, float(v.mean()))
    return best


def test_correlative_match_is_the_grid_optimum():
    """Branch and bound returns the exhaustive search's best score."""
    rng = np.random.default_rng(0)
    world = _room()
    field = LikelihoodField.from_points(world, 0.05, 0.1, 1.0)
    true = np.array([5.0, 1.5, 0.4])
    source = _seen_from(world, true, rng, keep=0.2)
    guess = true + np.array([0.17, -0.12, math.radians(3)])
    window = np.array([0.25, 0.25, math.radians(4)])
    m = correlative_match(source, field, guess, window)
    assert m.score == pytest.approx(_brute(source, field, guess, window), abs=1e-6)


def test_correlative_match_finds_the_pose_gauss_newton_would_miss():
    """Half a metre and 15 degrees off: the search lands within a cell and a step."""
    rng = np.random.default_rng(1)
    world = _room()
    field = LikelihoodField.from_points(world, 0.05, 0.1, 1.0)
    true = np.array([2.0, 4.0, -0.3])
    source = _seen_from(world, true, rng)
    guess = true + np.array([0.45, 0.3, math.radians(15)])
    m = correlative_match(source, field, guess, np.array([0.6, 0.6, math.radians(20)]))
    err = relative(true, m.pose)
    assert math.hypot(err[0], err[1]) <= 0.05 * math.sqrt(2) + 1e-9
    assert abs(err[2]) <= 0.05 / np.percentile(np.hypot(*source.T), 90) + 1e-9
    assert m.score > 0.9 > m.score_at_guess


def test_correlative_match_min_score_refuses_a_scan_from_elsewhere():
    rng = np.random.default_rng(2)
    field = LikelihoodField.from_points(_room(), 0.05, 0.1, 1.0)
    elsewhere = rng.uniform(-3, 3, (300, 2))  # clutter that matches no wall
    window = np.array([0.3, 0.3, 0.1])
    assert correlative_match(elsewhere, field, np.array([4, 3, 0.0]), window, min_score=0.6) is None


gtsam = pytest.importorskip("gtsam")


def _square_loop(rng, n_side: int = 10, step: float = 1.0):
    """True poses around a square, and odometry increments with a heading bias."""
    true = [np.zeros(3)]
    for k in range(4 * n_side):
        turn = math.pi / 2 if (k + 1) % n_side == 0 else 0.0
        true.append(compose(true[-1], [step, 0.0, turn]))
    true = np.array(true)
    incs = [relative(true[k], true[k + 1]) for k in range(len(true) - 1)]
    drift = [
        inc + np.array([0.0, 0.0, 0.01]) + rng.normal(0, [0.005, 0.005, 0.002]) for inc in incs
    ]
    return true, drift


def test_pose_graph_loop_closure_takes_out_the_drift():
    from pcslam.graph import PoseGraph

    rng = np.random.default_rng(3)
    true, odo = _square_loop(rng)
    cov = np.diag([0.01**2, 0.01**2, 0.01**2])
    g = PoseGraph(true[0], np.eye(3) * 1e-12)
    for z in odo:
        g.add(compose(g.pose(len(g) - 1), z), z, cov)
    g.update()
    before = np.linalg.norm(g.poses()[:, :2] - true[:, :2], axis=1)
    # (A kernel scaled to the closure's own sigma would call it an outlier: the drift is
    # many of its sigmas. LoopCloser scales it by the graph's uncertainty.)
    g.close(0, len(g) - 1, relative(true[0], true[-1]), cov, cauchy=1e6)
    g.update(5)
    after = np.linalg.norm(g.poses()[:, :2] - true[:, :2], axis=1)
    assert before[-1] > 1.0
    assert after[-1] < 0.05 * before[-1]
    assert after.mean() < 0.5 * before.mean()


def test_pose_graph_relative_covariance_compounds_a_chain():
    """Without loops, the relative covariance of two keyframes is the factors' chain."""
    from pcslam.ekf.models import compound
    from pcslam.graph import PoseGraph

    g = PoseGraph(np.zeros(3), np.eye(3) * 1e-12)
    zs = [np.array([1.0, 0.2, 0.3]), np.array([0.5, -0.1, -0.6]), np.array([0.8, 0.0, 0.1])]
    covs = [np.diag([1e-4, 4e-4, 1e-4]), np.diag([2e-4, 1e-4, 3e-4]), np.diag([1e-4, 1e-4, 1e-4])]
    for z, c in zip(zs, covs, strict=True):
        g.add(compose(g.pose(len(g) - 1), z), z, c)
    g.update()
    z, cov = g.relative(1, 3)

    # Each factor's covariance is in its end pose's frame (GTSAM's tangent space);
    # compound() takes increments' covariances in their start frames.
    def start_frame(u, c):
        r = np.eye(3)
        r[:2, :2] = [[math.cos(u[2]), -math.sin(u[2])], [math.sin(u[2]), math.cos(u[2])]]
        return r @ c @ r.T

    u, q = compound(zs[1], start_frame(zs[1], covs[1]), zs[2], start_frame(zs[2], covs[2]))
    assert np.allclose(z, u, atol=1e-9)
    r = np.eye(3)
    r[:2, :2] = [[math.cos(u[2]), math.sin(u[2])], [-math.sin(u[2]), math.cos(u[2])]]
    assert np.allclose(cov, r @ q @ r.T, rtol=1e-6, atol=1e-12)


def test_a_wrong_closure_moves_the_graph_less_behind_the_robust_kernel():
    from pcslam.graph import PoseGraph

    rng = np.random.default_rng(4)
    true, odo = _square_loop(rng)
    cov = np.diag([0.01**2, 0.01**2, 0.005**2])
    moved = {}
    for cauchy in (1e9, 1.0):
        g = PoseGraph(true[0], np.eye(3) * 1e-12)
        for z in odo:
            g.add(compose(g.pose(len(g) - 1), z), z, cov)
        g.update()
        ref = g.poses().copy()
        g.close(5, 25, np.array([0.0, 0.0, 0.0]), cov, cauchy=cauchy)  # not the same place
        g.update(5)
        moved[cauchy] = np.linalg.norm(g.poses()[:, :2] - ref[:, :2], axis=1).max()
    assert moved[1.0] < 0.5 * moved[1e9]


def test_scan_matching_alone_on_a_sparse_log_keeps_the_graph_solvable():
    """Seattle's first scans, scan matching alone, wheel drift with slip bursts: the
    graph's chain of tight scan-matched factors was called indeterminate by a Cholesky
    iSAM2 (and the run raised); the QR factorisation solves it."""
    import dataclasses
    import itertools

    from helpers import SHARED_DATA

    from pcslam.config import PcslamConfig, override
    from pcslam.datasets import open_dataset
    from pcslam.datasets.corrupt import SlipBursts, WheelDrift, corrupt_with
    from pcslam.pipeline import slam_frames

    log = SHARED_DATA / "carmen" / "seattle-corrected.log.gz"
    if not log.is_file():
        pytest.skip(f"{log} absent (the shared real-data folder)")
    cfg = override(PcslamConfig(), slam={"odometry": "icp", "backend": "graph", "workers": 1})
    raw = open_dataset(log, cfg.dataset)
    models = [
        WheelDrift.from_drift(scale_error=0.02, heading_bias_deg_per_m=1.0),
        SlipBursts(per_100m=4.0, length=0.5, spin=0.05),
    ]

    class First:  # the log's first scans, drifted as a log of their own
        info = dataclasses.replace(raw.info, n_scans=150)

        def frames(self):
            return itertools.islice(raw.frames(), 150)

    ds = corrupt_with(First(), models, seed=0)
    frames = list(ds.frames())
    res = slam_frames(cfg, frames, ds.info.extrinsics, total=len(frames))
    assert np.all(np.isfinite(res.poses))
    assert [e for e in res.events if e["kind"] == "graph"]


def test_loop_candidates_are_the_earlier_keyframes_in_reach_nearest_first():
    """Candidates: every keyframe before the first one within the local travel of ``j``
    whose distance to it is below both reaches, nearest first (ties by index), as a
    walk over the keyframes finds them."""
    from pcslam.graph import PoseGraph
    from pcslam.graph.closures import LoopCloser

    rng = np.random.default_rng(4)
    closer = LoopCloser(resolution=0.05, gate=0.999, cauchy=1.0, max_window=(2.0, 2.0, 0.5))
    graph = PoseGraph(np.zeros(3), np.eye(3) * 1e-6)
    travel = 0.0
    for k in range(60):
        pts = rng.uniform(-rng.uniform(2.0, 8.0), 8.0, size=(200, 2))
        closer.add(k, pts, travel)
        if k:
            graph.add(rng.uniform(-6.0, 6.0, 3), np.zeros(3), np.eye(3) * 1e-4)
        travel += rng.uniform(0.0, 1.0)
    graph.update()
    poses = graph.poses()
    local = float(np.median([kf.reach for kf in closer.keyframes]))
    seen = 0
    for j in range(len(closer.keyframes)):
        kj = closer.keyframes[j]
        expected = []
        for i in range(j):
            ki = closer.keyframes[i]
            if kj.travel - ki.travel < local:
                break
            d = float(np.hypot(*(poses[i, :2] - poses[j, :2])))
            if d < min(ki.reach, kj.reach):
                expected.append((d, i))
        want = [i for _, i in sorted(expected)]
        assert closer.candidates(graph, j) == want
        seen += len(want)
    assert seen > 20  # the walk found some: the comparison is not of empty lists


def _dead_reckoning_run(rng, n_frames: int = 240, every: int = 4):
    """A filter on wheels alone, stepping every ``every``-th frame (the frames between
    previewed, as the loop records them), with the graph back end beside it: the true
    poses, the filter's recorded poses and the back end."""
    from pcslam.ekf import EkfFilter
    from pcslam.ekf.models import compound, motion_noise
    from pcslam.slam.backend import GraphBackend

    filt = EkfFilter(np.zeros(3), np.diag([1e-8, 1e-8, 1e-10]))
    # A few points round the robot: no keyframe is in another's reach, so no loop.
    ring = 0.05 * np.column_stack([np.cos(np.arange(8)), np.sin(np.arange(8))])
    backend = GraphBackend(keyframe_distance=0.5, keyframe_angle=0.35)
    backend.start(0, filt, ring)
    truth, recorded = [np.zeros(3)], [filt.pose.copy()]
    u_acc, q_acc = np.zeros(3), np.zeros((3, 3))
    for k in range(1, n_frames):
        u_true = np.array([0.04, 0.0, 0.03 * math.sin(k / 30.0)])
        q = motion_noise(u_true, 0.05, 0.05, 0.05, 1e-4, 1e-4)
        truth.append(compose(truth[-1], u_true))
        u_acc, q_acc = compound(u_acc, q_acc, u_true + rng.multivariate_normal(np.zeros(3), q), q)
        if k % every:
            pose, _ = filt.preview(u_acc, q_acc)
            recorded.append(pose)
            backend.between(filt, u_acc, q_acc, None)
            continue
        filt.predict(u_acc, q_acc)
        recorded.append(filt.pose.copy())
        backend.step(k, filt, lambda: ring)
        u_acc, q_acc = np.zeros(3), np.zeros((3, 3))
    return np.array(truth), np.array(recorded), backend


def test_graph_covariances_are_consistent_where_its_factors_are_independent():
    """Dead reckoning: the filter's motions between keyframes are independent, as the
    graph takes its factors to be, so the keyframes' marginals composed with the motion
    since them (:meth:`GraphBackend.covariances`) describe the graph's poses' errors: the
    NEES averaged over runs stays in its band. The heading wanders, so a marginal moved
    from GTSAM's tangent space to the world at the wrong heading puts the long axis of
    the uncertainty the wrong way."""
    from pcslam.evaluation.consistency import nees, nees_fraction_inside

    rng = np.random.default_rng(12)
    n_runs, values = 40, []
    for _ in range(n_runs):
        truth, recorded, backend = _dead_reckoning_run(rng)
        assert len(backend.frames) >= 10 and not backend.graph.loops
        poses = backend.corrected(recorded)
        values.append(nees(truth[1:], poses[1:], backend.covariances(recorded)[1:]))
    inside, _ = nees_fraction_inside(np.array(values), dof=3)
    assert inside >= 0.9, f"mean NEES inside its 95 % band at {inside:.0%} of frames"


def test_graph_covariance_of_a_frame_is_its_keyframe_marginal_and_motion_since():
    """Keyframe frames get the keyframe's marginal (moved to the world), the frames after
    it that composed with the clone's covariance of the motion since: larger, and the
    same at the keyframe as GTSAM's marginal rotated by the pose's heading."""
    rng = np.random.default_rng(13)
    truth, recorded, backend = _dead_reckoning_run(rng, n_frames=120)
    covs = backend.covariances(recorded)
    graph_poses = backend.graph.poses()
    for i, f in enumerate(backend.frames):
        c, s = math.cos(graph_poses[i, 2]), math.sin(graph_poses[i, 2])
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        assert np.allclose(covs[f], rot @ backend.graph.marginal(i) @ rot.T, rtol=1e-9, atol=1e-15)
    a, b = backend.frames[2], backend.frames[3]
    grow = [np.trace(covs[f][:2, :2]) for f in range(a, b)]
    assert np.all(np.diff(grow) > 0)
