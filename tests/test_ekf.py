"""EKF-SLAM: Jacobians, Joseph update, augmentation, consistency (NEES), association."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from pcslam.ekf import (
    DivergenceMonitor,
    EKFError,
    EkfFilter,
    LineModel,
    MeasurementModel,
    OdometryFrameModel,
    PointModel,
    StateLayout,
    TentativeList,
    chi2_gate,
    jcbb,
    joint_mahalanobis,
    motion,
    motion_jacobians,
    motion_noise,
    nearest_neighbour,
    sensor_pose,
)
from pcslam.ekf import filter as filter_module
from pcslam.ekf.models import compound
from pcslam.geometry.se2 import compose, inverse, wrap_angle

MOUNT = (0.25, -0.1, 0.3)


def numeric_jacobian(f, x, diff=None, eps=1e-6):
    """Central differences of ``f`` at ``x``; ``diff(a, b)`` wraps angles."""
    x = np.asarray(x, dtype=float)
    diff = diff or (lambda a, b: np.asarray(a) - np.asarray(b))
    cols = []
    for k in range(x.size):
        e = np.zeros_like(x)
        e[k] = eps
        cols.append(diff(f(x + e), f(x - e)) / (2 * eps))
    return np.stack(cols, axis=1)


def pose_diff(a, b):
    d = np.asarray(a) - np.asarray(b)
    d[2] = wrap_angle(d[2])
    return d


# --------------------------------------------------------------------------- layout


def test_layout_slices_and_indices():
    layout = StateLayout()
    a = layout.add("line", 2)
    b = layout.add("point", 2, lm_id=10)
    c = layout.add("point", 2)
    assert (a, b, c) == (0, 10, 11)
    assert layout.slice_of(10) == slice(5, 7)
    assert layout.size == 9 and layout.n_landmarks == 3
    assert layout.contains(11) and not layout.contains(3)
    np.testing.assert_array_equal(layout.indices([11, 0], robot=True), [0, 1, 2, 7, 8, 3, 4])
    with pytest.raises(EKFError):
        layout.add("point", 2, lm_id=10)
    with pytest.raises(EKFError):
        layout.slice_of(99)


def test_named_blocks_are_states_but_no_landmarks():
    """An auxiliary state (a scan matcher's odometry frame, say) is a named block: it has
    its rows in the state, in the order added, but it is not among the landmarks the
    association searches or the map reports, and it takes no landmark id."""
    f = EkfFilter([0.0, 0.0, 0.0], np.eye(3) * 1e-4)
    frame = f.augment(np.zeros(3), np.eye(3) * 1e-6, OdometryFrameModel(), name="frame")
    wall = f.add_landmark([2.0, 0.0], np.eye(2) * 1e-4, "line")
    f.add_landmark(np.zeros(2), np.eye(2), "deskew", name="deskew")
    point = f.augment([1.0, 0.2], np.eye(2) * 1e-4, PointModel())
    assert frame == "frame" and (wall, point) == (0, 1)
    assert f.landmark_ids == [0, 1] and f.n_landmarks == 2
    assert f.layout.names == ["frame", "deskew"]
    assert f.layout.slice_of("frame") == slice(3, 6) and f.layout.slice_of(1) == slice(10, 12)
    assert "deskew" in f.layout and f.layout.kind_of("deskew") == "deskew"
    np.testing.assert_array_equal(f.landmark("deskew")[1], np.eye(2))
    with pytest.raises(EKFError, match="already"):
        f.add_landmark(np.zeros(2), np.eye(2), "deskew", name="deskew")
    with pytest.raises(EKFError, match="not in the state"):
        f.layout.slice_of("wheels")
    with pytest.raises(EKFError, match="not both"):
        f.add_landmark(np.zeros(2), np.eye(2), "line", 7, name="line")
    # a prediction may depend on a named block, given as one (name, B) pair: the robot
    # becomes correlated with it
    rows = f.layout.slice_of("deskew")
    assert not np.any(f.P[:3, rows])
    f.predict([0.1, 0.0, 0.0], np.eye(3) * 1e-6, ("deskew", np.ones((3, 2))))
    assert np.all(f.P[:2, rows] != 0.0)


# --------------------------------------------------------------------------- models


def test_motion_jacobians_match_finite_differences():
    rng = np.random.default_rng(1)
    for _ in range(20):
        pose = rng.uniform([-5, -5, -np.pi], [5, 5, np.pi])
        u = rng.uniform([-0.5, -0.2, -0.5], [0.5, 0.2, 0.5])
        f_x, f_u = motion_jacobians(pose, u)
        np.testing.assert_allclose(motion(pose, u), compose(pose, u))
        np.testing.assert_allclose(
            f_x, numeric_jacobian(lambda p, u=u: motion(p, u), pose, pose_diff), atol=1e-8
        )
        np.testing.assert_allclose(
            f_u, numeric_jacobian(lambda v, p=pose: motion(p, v), u, pose_diff), atol=1e-8
        )


def test_motion_noise_model():
    q = motion_noise([0.3, 0.4, -0.2], 0.1, 0.2, 0.01, 1e-3)
    s_xy = 0.1 * 0.5 + 1e-3
    s_th = 0.2 * 0.2 + 0.01 * 0.5 + 1e-3
    np.testing.assert_allclose(q, np.diag([s_xy**2, s_xy**2, s_th**2]))
    assert np.all(np.diag(motion_noise([0, 0, 0], 0.1, 0.1, 0.1, 1e-3)) > 0)


def test_heading_slip_adds_up_the_same_however_the_motion_is_cut():
    """The heading slip is a random walk: a frame cut into four quarters, compounded,
    has the whole frame's heading variance; alpha_rot's linear sigma gives a quarter."""
    whole = np.array([0.4, 0.0, 0.3])
    quarter = whole / 4
    slip = (3.1e-5, 3.3e-5)

    def compounded(**model):
        u, q = quarter, motion_noise(quarter, **model)
        for _ in range(3):
            u, q = compound(u, q, quarter, motion_noise(quarter, **model))
        return q[2, 2]

    rw = {"alpha_trans": 0.0, "alpha_rot": 0.0, "alpha_trans_rot": 0.0, "floor": 0.0}
    expected = slip[0] * 0.4 + slip[1] * 0.3
    assert motion_noise(whole, **rw, heading_slip=slip)[2, 2] == pytest.approx(expected, rel=1e-12)
    assert compounded(**rw, heading_slip=slip) == pytest.approx(expected, rel=1e-12)
    linear = rw | {"alpha_rot": 0.08}
    assert compounded(**linear) == pytest.approx(motion_noise(whole, **linear)[2, 2] / 4, rel=1e-12)


def test_along_slip_walks_along_the_track_only_and_adds_up_however_cut():
    """The wheels' common slip, along the track: a turn in place gets its variance per
    radian on the robot's x alone (y and the heading keep theirs), and a straight frame
    cut into quarters, compounded, has the whole frame's along-track variance."""
    rw = {"alpha_trans": 0.0, "alpha_rot": 0.0, "alpha_trans_rot": 0.0, "floor": 1e-5}
    along, heading = (1.9e-6, 2.1e-6), (3.1e-5, 3.3e-5)
    turn = np.array([0.0, 0.0, 0.8])
    q0 = motion_noise(turn, **rw, heading_slip=heading)
    q = motion_noise(turn, **rw, heading_slip=heading, along_slip=along)
    assert q[0, 0] - q0[0, 0] == pytest.approx(along[1] * 0.8, rel=1e-12)
    assert q[1, 1] == q0[1, 1] and q[2, 2] == q0[2, 2]
    whole = np.array([0.4, 0.0, 0.0])
    quarter = whole / 4
    no_floor = rw | {"floor": 0.0}
    u, acc = quarter, motion_noise(quarter, **no_floor, along_slip=along)
    for _ in range(3):
        u, acc = compound(u, acc, quarter, motion_noise(quarter, **no_floor, along_slip=along))
    assert acc[0, 0] == pytest.approx(along[0] * 0.4, rel=1e-12)
    assert acc[1, 1] == pytest.approx(0.0, abs=1e-20)


def test_sensor_pose_is_robot_compose_mount():
    robot = np.array([1.0, -2.0, 2.5])
    xs, ys, ths, jac = sensor_pose(robot, MOUNT)
    np.testing.assert_allclose([xs, ys, wrap_angle(ths)], compose(robot, MOUNT))
    num = numeric_jacobian(lambda r: np.array(sensor_pose(r, MOUNT)[:3]), robot)
    np.testing.assert_allclose(jac, num, atol=1e-8)


def _check_model_jacobians(model, robot, lm):
    h_r, h_l = model.jacobians(robot, lm)
    num_r = numeric_jacobian(lambda r: model.h(r, lm), robot, model.residual)
    num_l = numeric_jacobian(lambda v: model.h(robot, v), lm, model.residual)
    np.testing.assert_allclose(h_r, num_r, atol=1e-7)
    np.testing.assert_allclose(h_l, num_l, atol=1e-7)
    z = model.h(robot, lm)
    g_r, g_z = model.inverse_jacobians(robot, z)
    inv_r = numeric_jacobian(lambda r: model.inverse(r, z), robot, model.landmark_residual)
    inv_z = numeric_jacobian(lambda v: model.inverse(robot, v), z, model.landmark_residual)
    np.testing.assert_allclose(g_r, inv_r, atol=1e-7)
    np.testing.assert_allclose(g_z, inv_z, atol=1e-7)
    # The inverse model inverts the observation model.
    np.testing.assert_allclose(model.landmark_residual(model.inverse(robot, z), lm), 0, atol=1e-9)
    return z


@pytest.mark.parametrize("mount", [(0.0, 0.0, 0.0), MOUNT])
def test_point_model_jacobians(mount):
    model = PointModel(mount)
    rng = np.random.default_rng(2)
    for _ in range(20):
        robot = rng.uniform([-3, -3, -np.pi], [3, 3, np.pi])
        lm = rng.uniform(-8, 8, 2)
        z = _check_model_jacobians(model, robot, lm)
        xs, ys, ths, _ = sensor_pose(robot, mount)
        assert z[0] == pytest.approx(math.hypot(lm[0] - xs, lm[1] - ys))
        assert z[1] == pytest.approx(wrap_angle(math.atan2(lm[1] - ys, lm[0] - xs) - ths))


def test_odometry_frame_model_jacobians_and_drift():
    model = OdometryFrameModel()
    rng = np.random.default_rng(5)
    for _ in range(20):
        robot = rng.uniform([-9, -9, -np.pi], [9, 9, np.pi])
        frame = rng.uniform([-9, -9, -np.pi], [9, 9, np.pi])
        z = _check_model_jacobians(model, robot, frame)
        np.testing.assert_allclose(pose_diff(z, compose(frame, robot)), 0, atol=1e-12)
        # An error delta of the scan matcher's step, in the robot frame, moves the frame
        # so that frame' ⊕ robot = frame ⊕ robot ⊕ delta.
        num = numeric_jacobian(
            lambda d, f=frame, r=robot: compose(f, compose(compose(r, d), inverse(r))),
            np.zeros(3),
            pose_diff,
        )
        np.testing.assert_allclose(model.drift_jacobian(frame, robot), num, atol=1e-7)


@pytest.mark.parametrize("mount", [(0.0, 0.0, 0.0), MOUNT])
def test_line_model_jacobians_both_sides(mount):
    model = LineModel(mount)
    rng = np.random.default_rng(3)
    flipped = 0
    for _ in range(40):
        robot = rng.uniform([-4, -4, -np.pi], [4, 4, np.pi])
        lm = np.array([rng.uniform(0.5, 3.0), rng.uniform(-np.pi, np.pi)])
        xs, ys, ths, _ = sensor_pose(robot, mount)
        raw = lm[0] - (xs * math.cos(lm[1]) + ys * math.sin(lm[1]))
        if abs(raw) < 0.05:
            continue  # the flip itself is not differentiable
        flipped += raw < 0
        z = _check_model_jacobians(model, robot, lm)
        assert z[0] >= 0 and -np.pi < z[1] <= np.pi
        assert z[0] == pytest.approx(abs(raw))
    assert 5 < flipped < 35, "both sides of the line (the rho flip) must be exercised"


def test_line_inverse_keeps_a_signed_rho_and_reports_hessian_form():
    model = LineModel()
    # Sensor at (3, 0) facing +x sees a wall 1 m behind the origin side: x = 2.
    robot = np.array([3.0, 0.0, 0.0])
    lm = model.inverse(robot, [1.0, np.pi])
    np.testing.assert_allclose(np.abs(lm[0]), 2.0, atol=1e-12)
    # Sensor at (-3, 0) sees the wall x = -2 ahead: world rho is -2 in the state (no jump
    # of alpha by pi near the origin), and +2 / pi in Hessian normal form.
    robot = np.array([-3.0, 0.0, 0.0])
    lm = model.inverse(robot, [1.0, 0.0])
    np.testing.assert_allclose(lm, [-2.0, 0.0], atol=1e-12)
    cov = np.array([[4e-4, 1e-5], [1e-5, 1e-6]])
    hf, hcov = LineModel.hessian_form(lm, cov)
    np.testing.assert_allclose(hf, [2.0, np.pi], atol=1e-12)
    assert np.all(np.linalg.eigvalsh(hcov) > 0) and hcov[0, 1] == -cov[0, 1]
    # predicting it back gives the observation
    np.testing.assert_allclose(model.h(robot, lm), [1.0, 0.0], atol=1e-12)
    _check_model_jacobians(model, robot, lm)


def test_line_residual_is_continuous_across_charts():
    model = LineModel()
    r = model.residual([0.01, np.pi / 2], [0.02, -np.pi / 2 + 0.01])
    np.testing.assert_allclose(r, [-0.03, -0.01], atol=1e-12)
    r = model.residual([1.0, np.pi - 0.01], [1.0, -np.pi + 0.01])
    np.testing.assert_allclose(r, [0.0, -0.02], atol=1e-12)


# --------------------------------------------------------------------------- filter


def random_filter(n_points: int, n_lines: int, seed: int) -> EkfFilter:
    """A filter with a dense, correlated covariance built by driving and augmenting."""
    rng = np.random.default_rng(seed)
    f = EkfFilter([0.5, -0.3, 0.2], np.diag([0.01, 0.02, 0.003]), capacity=8)
    point, line = PointModel(MOUNT), LineModel(MOUNT)
    kinds = [point] * n_points + [line] * n_lines
    rng.shuffle(kinds)
    for model in kinds:
        u = rng.uniform([0, -0.05, -0.1], [0.3, 0.05, 0.1])
        f.predict(u, motion_noise(u, 0.05, 0.05, 0.01, 1e-3))
        if model is point:
            z = [rng.uniform(1, 6), rng.uniform(-1.5, 1.5)]
            R = np.diag([0.02, 0.001])
        else:
            z = [rng.uniform(1, 5), rng.uniform(-np.pi, np.pi)]
            R = np.diag([0.01, 0.002])
        f.augment(z, R, model)
    return f


def dense_h(f: EkfFilter, lm_id, model):
    h_r, h_l = model.jacobians(f.pose, f.landmark(lm_id)[0])
    H = np.zeros((model.dim, f.size))
    H[:, :3] = h_r
    H[:, f.layout.slice_of(lm_id)] = h_l
    return H


@pytest.mark.parametrize("n_points, n_lines", [(6, 4), (40, 40)])
def test_joseph_update_equals_dense_textbook(n_points, n_lines):
    f = random_filter(n_points, n_lines, seed=n_points)
    rng = np.random.default_rng(7)
    for lm_id in rng.choice(f.landmark_ids, 5, replace=False):
        model = PointModel(MOUNT) if f.layout.kind_of(lm_id) == "point" else LineModel(MOUNT)
        x0, P0 = f.x.copy(), f.P.copy()
        z_hat = model.h(f.pose, f.landmark(lm_id)[0])
        z = z_hat + rng.normal(0, 0.02, 2)
        R = np.diag([0.01, 0.002])
        H = dense_h(f, lm_id, model)
        S = H @ P0 @ H.T + R
        K = P0 @ H.T @ np.linalg.inv(S)
        nu = model.residual(z, z_hat)
        I_KH = np.eye(f.size) - K @ H
        P_dense = I_KH @ P0 @ I_KH.T + K @ R @ K.T
        x_dense = x0 + K @ nu
        res = f.update(lm_id, z, R, model)
        assert res.applied
        np.testing.assert_allclose(res.S, S, atol=1e-12)
        np.testing.assert_allclose(res.K_robot, K[:3], atol=1e-10)
        assert res.nis == pytest.approx(nu @ np.linalg.solve(S, nu), rel=1e-9)
        np.testing.assert_allclose(f.P, P_dense, atol=1e-10)
        np.testing.assert_allclose(pose_diff(f.x[:3], x_dense[:3]), 0, atol=1e-10)
        np.testing.assert_allclose(f.x[3:], x_dense[3:], atol=1e-10)
        assert np.array_equal(f.P, f.P.T), "P must stay exactly symmetric"


def test_held_back_updates_read_and_end_as_updates_applied_one_by_one():
    """A step's updates are added to P together (one pass over it): until then every
    read that does not pass over P (pose, landmark and joint covariances, innovations,
    gating distances) sees them, and the end is the updates applied one at a time."""
    import pcslam.ekf.filter as filter_module

    held, each = random_filter(40, 40, seed=3), random_filter(40, 40, seed=3)
    assert held.size > filter_module._STRIP  # the strip pass as well
    rng = np.random.default_rng(5)
    # More update columns than are held back at once: a pass happens mid-way too.
    ids = rng.choice(held.landmark_ids, filter_module._PENDING_RANK // 2 + 8)
    for lm_id in ids:
        model = PointModel(MOUNT) if held.layout.kind_of(lm_id) == "point" else LineModel(MOUNT)
        z = model.h(held.pose, held.landmark(lm_id)[0]) + rng.normal(0, 0.02, 2)
        R = np.diag([0.01, 0.002])
        a, b = held.update(lm_id, z, R, model), each.update(lm_id, z, R, model)
        assert np.isfinite(each.P).all()  # a full read: the update is added to P now
        assert a.applied and b.applied
        np.testing.assert_allclose(a.S, b.S, rtol=1e-10, atol=1e-15)
        np.testing.assert_allclose(held.pose_cov, each.pose_cov, rtol=1e-10, atol=1e-15)
        other = held.landmark_ids[int(rng.integers(held.n_landmarks))]
        np.testing.assert_allclose(
            held.joint("robot", other)[1], each.joint("robot", other)[1], rtol=1e-9, atol=1e-15
        )
        lines = [i for i in held.landmark_ids if held.layout.kind_of(i) == "line"]
        z_line, r_line = [2.0, 0.3], np.diag([0.01, 0.002])
        np.testing.assert_allclose(
            held.gate_distances(lines, z_line, r_line, LineModel(MOUNT)),
            each.gate_distances(lines, z_line, r_line, LineModel(MOUNT)),
            rtol=1e-9,
        )
    np.testing.assert_allclose(held.P, each.P, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(held.x, each.x, rtol=1e-12, atol=1e-14)
    assert np.array_equal(held.P, held.P.T)


def test_marginalising_blocks_out_leaves_the_joint_of_the_rest():
    f = random_filter(10, 10, seed=4)
    f.clone_robot("clone")
    ids = f.landmark_ids
    gone = [ids[0], ids[7], ids[-1]]
    kept = [k for k in [*ids, "clone"] if k not in gone]
    x0, p0 = f.joint("robot", *kept)
    f.marginalise(gone)
    assert f.landmark_ids == [i for i in ids if i not in gone]
    assert f.size == 3 + sum(f.layout.dim_of(k) for k in kept)
    x1, p1 = f.joint("robot", *kept)
    np.testing.assert_array_equal(x1, x0)
    np.testing.assert_array_equal(p1, p0)
    np.testing.assert_array_equal(f.P, f.P.T)
    with pytest.raises(EKFError):
        f.landmark(gone[0])
    # It goes on as a filter: a landmark added after is a new block at the end.
    model = PointModel(MOUNT)
    new = f.augment([2.0, 0.1], np.diag([0.01, 0.001]), model)
    assert new not in gone and f.layout.slice_of(new).stop == f.size
    z = model.h(f.pose, f.landmark(new)[0])
    assert f.update(new, z, np.diag([0.01, 0.001]), model).applied


def test_gate_distances_equal_each_innovation():
    """The association's vectorised gating distances are each pair's innovation d2: lines
    on both sides of the sensor and in both charts, points all around."""
    f = random_filter(12, 12, seed=3)
    rng = np.random.default_rng(11)
    for model in (PointModel(MOUNT), LineModel(MOUNT)):
        ids = [i for i in f.landmark_ids if f.layout.kind_of(i) == model.kind]
        for _ in range(20):
            lm = f.landmark(ids[rng.integers(len(ids))])[0]
            z = model.h(f.pose, lm) + rng.normal(0, [0.3, 0.5])
            if model.kind == "line" and rng.random() < 0.5:
                z = np.array([-z[0], wrap_angle(z[1] + np.pi)])  # the other chart
            R = np.diag(rng.uniform([1e-4, 1e-5], [0.05, 0.01]))
            got = f.gate_distances(ids, z, R, model)
            want = np.array([f.innovation(i, z, R, model).d2 for i in ids])
            np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
            zh, hr, hl = model.linearize_many(f.pose, [f.landmark(i)[0] for i in ids])
            for j, i in enumerate(ids):
                z1, hr1, hl1 = model.linearize(f.pose, f.landmark(i)[0])
                np.testing.assert_allclose(zh[j], z1, atol=1e-12)
                np.testing.assert_allclose(hr[j], hr1, atol=1e-12)
                np.testing.assert_allclose(hl[j], hl1, atol=1e-12)


def test_nearest_neighbour_same_decisions_batched_or_pair_by_pair(monkeypatch):
    from pcslam.ekf import association

    f = random_filter(10, 10, seed=5)
    rng = np.random.default_rng(2)
    obs = []
    for lm_id in rng.choice(f.landmark_ids, 8, replace=False):
        model = PointModel(MOUNT) if f.layout.kind_of(lm_id) == "point" else LineModel(MOUNT)
        z = model.h(f.pose, f.landmark(lm_id)[0]) + rng.normal(0, [0.02, 0.01])
        obs.append((z, np.diag([0.01, 0.002]), model))
    results = []
    for threshold in (1, 10**9):
        monkeypatch.setattr(association, "BATCH_GATE_MIN", threshold)
        results.append(nearest_neighbour(f, obs, f.landmark_ids))
    (a, b) = results
    assert [(d.kind, d.lm_id) for d in a] == [(d.kind, d.lm_id) for d in b]
    np.testing.assert_allclose([d.d2 for d in a], [d.d2 for d in b], rtol=1e-9)
    assert sum(d.kind == "match" for d in a) >= 6


class LinearOffsetModel(MeasurementModel):
    """Test-only linear model: a point landmark observed as its world offset from the robot."""

    kind = "point"
    dim = 2

    def linearize(self, robot, lm):
        h_r = np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
        return np.asarray(lm, dtype=float) - robot[:2], h_r, np.eye(2)

    def inverse_linearize(self, robot, z):
        g_r = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        return np.asarray(z, dtype=float) + robot[:2], g_r, np.eye(2)

    def residual(self, a, b):
        return np.asarray(a, dtype=float) - np.asarray(b, dtype=float)


def test_update_batch_equals_sequential():
    rng = np.random.default_rng(11)
    # Linear model: batch and sequential updates are the same Kalman update.
    lin = LinearOffsetModel()
    base = random_filter(8, 0, seed=5)
    ids = list(base.landmark_ids[:4])
    zs = [base.landmark(i)[0] - base.pose[:2] + rng.normal(0, 0.1, 2) for i in ids]
    Rs = [np.diag(rng.uniform(0.005, 0.05, 2)) for _ in ids]
    seq, bat = _copy_filter(base), _copy_filter(base)
    for i, z, R in zip(ids, zs, Rs, strict=True):
        seq.update(i, z, R, lin)
    res = bat.update_batch(ids, zs, Rs, lin)
    assert res.applied and res.nu.shape == (8,) and res.K_robot.shape == (3, 8)
    np.testing.assert_allclose(bat.x, seq.x, atol=1e-10)
    np.testing.assert_allclose(bat.P, seq.P, atol=1e-10)
    # Nonlinear range-bearing with tiny noise: equal up to linearisation (second order).
    model = PointModel(MOUNT)
    zs = [model.h(base.pose, base.landmark(i)[0]) + rng.normal(0, [1e-3, 1e-4]) for i in ids]
    Rs = [np.diag([1e-4, 1e-6])] * len(ids)
    seq, bat = _copy_filter(base), _copy_filter(base)
    for i, z, R in zip(ids, zs, Rs, strict=True):
        seq.update(i, z, R, model)
    bat.update_batch(ids, zs, Rs, [model] * len(ids))
    change = np.abs(seq.x - base.x).max()
    assert np.abs(bat.x - seq.x).max() < 0.05 * change
    assert np.abs(bat.P - seq.P).max() < 0.01 * np.abs(seq.P - base.P).max()


def test_an_error_shared_by_observations_as_a_block_equals_the_correlated_update():
    """Observations that share an error ``B_i n`` (``n ~ N(0, Σ)``, e.g. a scan's deskew):
    updating one by one with ``n`` as a block of the state (``depends``) and then
    forgetting it is the one Kalman update with the stacked observations and their
    correlated noise ``blockdiag(R_i) + B Σ Bᵀ`` (exact for a linear model). Counted as
    independent, even with each one's share as noise, they are over-confident in what
    the shared error moves."""
    rng = np.random.default_rng(12)
    lin = LinearOffsetModel()
    base = random_filter(6, 0, seed=9)
    ids = list(base.landmark_ids[:4])
    zs = [base.landmark(i)[0] - base.pose[:2] + rng.normal(0, 0.1, 2) for i in ids]
    Rs = [np.diag(rng.uniform(1e-4, 5e-4, 2)) for _ in ids]
    # As a deskew error does: every observation moves as if the sensor had, by its share.
    Bs = [-rng.uniform(0.3, 1.0) * np.eye(2) for _ in ids]
    sigma = np.diag([0.01, 0.02])  # shared, larger than each one's own noise
    n = base.size
    # The reference: dense Kalman update on the filter without the block.
    H = np.vstack([dense_h(base, i, lin) for i in ids])
    R_all = np.zeros((8, 8))
    for k, R in enumerate(Rs):
        R_all[2 * k : 2 * k + 2, 2 * k : 2 * k + 2] = R
    B = np.vstack(Bs)
    R_all += B @ sigma @ B.T
    nu = np.concatenate(
        [z - (base.landmark(i)[0] - base.pose[:2]) for i, z in zip(ids, zs, strict=True)]
    )
    S = H @ base.P @ H.T + R_all
    K = base.P @ H.T @ np.linalg.inv(S)
    x_ref = base.x + K @ nu
    P_ref = base.P - K @ S @ K.T
    f = _copy_filter(base)
    nid = f.add_landmark([0.3, -0.2], np.eye(2), "deskew", -3)
    f.renew(nid, np.zeros(2), sigma)
    np.testing.assert_array_equal(f.P[n:, :n], 0.0)
    for i, z, R, b in zip(ids, zs, Rs, Bs, strict=True):
        inn = f.innovation(i, z, R, lin, (nid, b))  # what a gate sees: the update's own
        res = f.update(i, z, R, lin, (nid, b))
        assert res.applied
        np.testing.assert_allclose(inn.nu, res.nu, atol=1e-12)
        np.testing.assert_allclose(inn.S, res.S, atol=1e-12)
    np.testing.assert_allclose(f.x[:n], x_ref, atol=1e-10)
    np.testing.assert_allclose(f.P[:n, :n], P_ref, atol=1e-10)
    # Independent: each observation's marginal noise, but no correlation between them.
    ind = _copy_filter(base)
    for i, z, R, b in zip(ids, zs, Rs, Bs, strict=True):
        ind.update(i, z, R + b @ sigma @ b.T, lin)
    # in what the shared error moves: the landmarks' mean offset from the robot.
    mean_offset = H[0::2].mean(axis=0)
    assert mean_offset @ ind.P @ mean_offset < 0.6 * (mean_offset @ P_ref @ mean_offset)
    # The next scan starts afresh: the block forgets what it learned, the rest keeps it.
    f.renew(nid, np.zeros(2), sigma)
    np.testing.assert_array_equal(f.x[n:], 0.0)
    np.testing.assert_array_equal(f.P[n:, :n], 0.0)
    np.testing.assert_array_equal(f.P[n:, n:], sigma)
    np.testing.assert_allclose(f.P[:n, :n], P_ref, atol=1e-10)
    with pytest.raises(EKFError):
        f.update(ids[0], zs[0], Rs[0], lin, (nid, np.eye(3)))


@pytest.mark.parametrize("model", [LineModel(MOUNT), PointModel(MOUNT)], ids=["line", "point"])
def test_sensor_jacobian_is_the_observation_moving_with_the_sensor(model):
    """``sensor_jacobian``: the observation of a fixed landmark from ``S ⊕ δ``."""
    rng = np.random.default_rng(4)
    for _ in range(20):
        robot = rng.uniform([-3, -3, -np.pi], [3, 3, np.pi])
        lm = (
            np.array([rng.uniform(1.0, 4.0), rng.uniform(-np.pi, np.pi)])
            if model.kind == "line"
            else rng.uniform(-6, 6, 2)
        )
        sensor = compose(robot, model.mount)
        z = model.h(robot, lm)
        if model.kind == "line" and z[0] < 0.3 or model.kind == "point" and z[0] < 0.5:
            continue
        num = numeric_jacobian(
            lambda d, s=sensor, lm=lm: model.h(compose(compose(s, d), inverse(model.mount)), lm),
            np.zeros(3),
            model.residual,
        )
        np.testing.assert_allclose(model.sensor_jacobian(z), num, atol=1e-7)


def _copy_filter(f: EkfFilter) -> EkfFilter:
    g = EkfFilter(f.pose, f.pose_cov, capacity=f.capacity)
    for lm_id in f.landmark_ids:
        g.add_landmark(*f.landmark(lm_id), f.layout.kind_of(lm_id), lm_id=lm_id)
    g._P[: f.size, : f.size] = f.P  # the cross-covariances too
    return g


def test_landmark_rows_are_each_blocks():
    """The association's batched look-up gives each block's own kind, first row and dim,
    ids added in any order and beyond the indexed range included; an unknown id raises
    as block() does."""
    from pcslam.ekf.layout import StateLayout

    layout = StateLayout()
    layout.add("line", 2)
    layout.add_named("calibration", "wheels", 3)
    layout.add("point", 2, lm_id=7)
    layout.add("plane", 3, lm_id=3)
    layout.add("line", 2, lm_id=1 << 21)  # a prior map's own numbering
    for ids in ([0, 7, 3], [3, 0], [0, 1 << 21, 7], [7]):
        kinds, starts, dims = layout.landmark_rows(ids)
        blocks = [layout.block(i) for i in ids]
        assert kinds.tolist() == [b.kind for b in blocks]
        assert starts.tolist() == [b.start for b in blocks]
        assert dims.tolist() == [b.dim for b in blocks]
    with pytest.raises(EKFError, match="landmark id 5"):
        layout.landmark_rows([0, 5])


def test_strip_update_equals_adding_both_halves():
    """The strip update copies the increment below the diagonal strips from above them:
    on a symmetric P the very bits of adding the mirrored increment there."""
    rng = np.random.default_rng(5)
    n, m = 3 * filter_module._STRIP + 17, 2
    P = rng.normal(size=(n, n))
    P = P + P.T
    A, B = rng.normal(size=(n, m)) * 1e-3, rng.normal(size=(n, m))
    ab, ba = np.hstack([A, B]), np.hstack([B, A])
    expected = P.copy()
    step = filter_module._STRIP
    for i in range(0, n, step):
        j = min(i + step, n)
        V = A[i:j] @ B[i:j].T
        expected[i:j, i:j] += V + V.T
        if j < n:
            W = ab[i:j] @ ba[j:].T
            expected[i:j, j:] += W
            expected[j:, i:j] += W.T
    EkfFilter._add_sym_rank(P, A, B)
    assert np.array_equal(P, expected)
    assert np.array_equal(P, P.T)


def test_covariance_stays_symmetric_psd_over_1e5_steps():
    rng = np.random.default_rng(0)
    model = PointModel()
    f = EkfFilter([0, 0, 0], np.diag([1e-4, 1e-4, 1e-5]))
    landmarks = np.array([[3.0, 0.0], [0.0, 3.0], [-3.0, 0.0], [0.0, -3.0], [2.0, 2.0]])
    R = np.diag([0.01**2, 0.005**2])
    for lm in landmarks:
        f.augment(model.h(f.pose, lm), R, model)
    u = np.array([0.05, 0.0, 0.02])
    Q = motion_noise(u, 0.05, 0.05, 0.01, 1e-4)
    n_lm = len(landmarks)
    worst = 0.0
    noise = rng.normal(0, [0.01, 0.005], (100_000, 2))
    for k in range(100_000):
        f.predict(u, Q)
        lm_id = k % n_lm
        f.update(lm_id, model.h(f.pose, landmarks[lm_id]) + noise[k], R, model)
        if k % 10_000 == 0:
            eig = np.linalg.eigvalsh(f.P)
            worst = min(worst, eig[0] / eig[-1])
    assert np.array_equal(f.P, f.P.T)
    eig = np.linalg.eigvalsh(f.P)
    assert eig[0] >= -1e-9 * eig[-1] and worst >= -1e-9
    assert not f.events


def test_augment_matches_dense_augmentation():
    f = random_filter(5, 5, seed=3)
    for model, z in [(PointModel(MOUNT), [4.0, 0.3]), (LineModel(MOUNT), [2.0, -2.5])]:
        x0, P0, n = f.x.copy(), f.P.copy(), f.size
        R = np.diag([0.02, 0.003])
        lm, g_r, g_z = model.inverse_linearize(f.pose, z)
        lm_id = f.augment(z, R, model)
        # Dense: y = [x; g(x_r, z)] with Jacobian Y = [[I, 0], [G_r 0...]], plus G_z R G_zᵀ.
        Y = np.zeros((n + 2, n))
        Y[:n, :n] = np.eye(n)
        Y[n:, :3] = g_r
        Gz = np.zeros((n + 2, 2))
        Gz[n:] = g_z
        P_dense = Y @ P0 @ Y.T + Gz @ R @ Gz.T
        np.testing.assert_allclose(f.P, P_dense, atol=1e-14)
        np.testing.assert_allclose(f.x[:n], x0)
        np.testing.assert_allclose(f.landmark(lm_id)[0], lm)
        assert np.array_equal(f.P, f.P.T)


def test_reanchor_equals_a_fresh_augment_and_diffuse_adds_to_the_block():
    model = OdometryFrameModel()
    f = EkfFilter([1.0, 2.0, 0.3], np.diag([0.01, 0.02, 0.003]))
    lm = f.augment([4.0, 0.2], np.diag([0.01, 0.001]), PointModel())
    frame = f.augment([0.5, -0.2, 0.1], np.eye(3) * 1e-4, model)
    f.predict([0.3, 0.0, 0.05], np.diag([1e-3, 1e-3, 1e-4]))
    f.update(lm, [3.8, 0.15], np.diag([0.01, 0.001]), PointModel())
    f.update(frame, [0.9, 0.0, 0.4], np.eye(3) * 1e-3, model)
    before = f.P.copy()
    f.diffuse(frame, np.diag([1.0, 2.0, 3.0]))
    sl = f.layout.slice_of(frame)
    np.testing.assert_allclose(f.P[sl, sl] - before[sl, sl], np.diag([1.0, 2.0, 3.0]))
    np.testing.assert_array_equal(f.P[:5, :5], before[:5, :5])
    # Re-anchoring forgets the block: the same as adding it anew from this observation.
    z, R = np.array([1.1, 0.2, 0.5]), np.eye(3) * 2e-4
    ref = EkfFilter(f.pose, f.pose_cov)
    ref_lm = ref.add_landmark(*f.landmark(lm), "point")
    ref._P[:3, 3:5] = f.P[:3, 3:5]
    ref._P[3:5, :3] = f.P[3:5, :3]
    ref_frame = ref.augment(z, R, model)
    f.reanchor(frame, z, R, model)
    np.testing.assert_allclose(f.x, ref.x, atol=1e-15)
    np.testing.assert_allclose(f.P, ref.P, atol=1e-15)
    assert ref_lm == lm and ref_frame == frame


def test_nees_with_a_drifting_odometry_frame_is_consistent():
    """Wheels predict; a scan matcher's pose in its own drifting frame updates (50 runs).

    The scan matcher's pose is ``T ⊕ robot`` with white noise on it, and ``T`` takes a
    random-walk step every scan: a registration's error against its map counts once,
    as the model says. Its increments alone (the errors of successive poses
    differenced) would be anti-correlated, which a filter fusing increments cannot say.
    """
    model = OdometryFrameModel()
    n_runs, n_steps = 50, 200
    u_true = np.array([0.05, 0.0, 0.02])
    Q = np.diag([0.003, 0.003, 0.002]) ** 2  # the wheels, per step
    D = np.diag([0.0005, 0.0005, 0.0002]) ** 2  # the frame's drift, per step (robot frame)
    J = np.diag([0.01, 0.01, 0.004]) ** 2  # a registration's error (its pose's frame)
    nees = np.zeros((n_runs, n_steps))
    for run in range(n_runs):
        rng = np.random.default_rng(1000 + run)
        truth = np.array([1.0, -2.0, 0.4])
        frame_true = inverse(truth)  # the scan matcher starts at zero
        f = EkfFilter(truth, np.diag([1e-8, 1e-8, 1e-10]))
        fid = f.augment(np.zeros(3), np.eye(3) * 1e-12, model)
        for k in range(n_steps):
            truth = compose(truth, u_true)
            jac = model.drift_jacobian(frame_true, truth)
            frame_true = frame_true + jac @ rng.multivariate_normal(np.zeros(3), D)
            u = u_true + rng.multivariate_normal(np.zeros(3), Q)
            p_true = compose(frame_true, truth)
            z = compose(p_true, rng.multivariate_normal(np.zeros(3), J))
            f.predict(u, Q)
            sl = f.layout.slice_of(fid)
            jac = model.drift_jacobian(f.x[sl], f.pose)
            f.diffuse(fid, jac @ D @ jac.T)
            c, s = math.cos(z[2]), math.sin(z[2])
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            assert f.update(fid, z, rot @ J @ rot.T, model).applied
            e = pose_diff(truth, f.pose)
            nees[run, k] = e @ np.linalg.solve(f.pose_cov, e)
    from scipy.stats import chi2

    lo, hi = chi2.ppf([0.025, 0.975], 3 * n_runs) / n_runs
    mean_nees = nees.mean(axis=0)
    inside = np.mean((mean_nees >= lo) & (mean_nees <= hi))
    assert inside >= 0.9, f"NEES inside the 95% band for {inside:.0%} of steps"
    # The scan matcher helped: the pose is better known than by the wheels alone.
    assert f.pose_cov[0, 0] < 0.5 * (n_steps * Q[0, 0])


def test_predict_with_an_input_depending_on_a_block_matches_dense_propagation():
    """``predict(u, Q, depends=(id, B))``: the block enters as a second input, ``x_r' =
    f(x_r, u(c))`` with ``F_c = G B``: the dense ``F_full P F_fullᵀ + G Q Gᵀ``, the block's
    own rows included; ``preview`` gives the same robot pose and covariance and changes
    nothing."""
    from pcslam.odometry.calibration import correct, correct_jacobian

    f = random_filter(2, 2, seed=8)
    cid = f.add_landmark([0.01, -0.02, 0.005], np.diag([0.02, 0.03, 0.01]) ** 2, "wheels", -2)
    f.predict([0.1, 0.0, 0.05], np.eye(3) * 1e-4)  # correlate the block with the rest
    sl = f.layout.slice_of(cid)
    raw = np.array([0.2, 0.01, -0.1])
    c = f.x[sl].copy()
    u, B = correct(raw, c), correct_jacobian(raw, c)
    Q = motion_noise(u, 0.05, 0.05, 0.01, 1e-3)
    x0, P0, n = f.x.copy(), f.P.copy(), f.size
    F, G = motion_jacobians(x0[:3], u)
    F_full = np.eye(n)
    F_full[:3, :3] = F
    F_full[:3, sl] = G @ B
    P_dense = F_full @ P0 @ F_full.T
    P_dense[:3, :3] += G @ Q @ G.T
    pose, cov = f.preview(u, Q, (cid, B))
    np.testing.assert_array_equal(f.P, P0)
    f.predict(u, Q, (cid, B))
    np.testing.assert_allclose(f.P, P_dense, atol=1e-15)
    np.testing.assert_allclose(f.x[:3], motion(x0[:3], u))
    np.testing.assert_array_equal(f.x[3:], x0[3:])
    np.testing.assert_allclose(pose, f.pose, atol=1e-15)
    np.testing.assert_allclose(cov, f.pose_cov, atol=1e-15)
    assert np.array_equal(f.P, f.P.T)
    with pytest.raises(EKFError):
        f.predict(u, Q, (cid, np.eye(2)))


def test_predict_with_an_input_depending_on_two_blocks_matches_dense_propagation():
    """``depends`` as a list of ``(id, B)``: each block enters as an input of its own
    (the wheels' calibration and the deskew's error, ``experimental.slam.deskew.sweep_slip``), their
    cross-covariance included; the dense propagation with both ``G B`` in ``F``."""
    f = random_filter(2, 2, seed=9)
    a = f.add_landmark([0.01, -0.02, 0.005], np.diag([0.02, 0.03, 0.01]) ** 2, "wheels", -2)
    lm = next(i for i in f.landmark_ids if f.layout.kind_of(i) == "point")
    b = f.add_landmark([0.003, -0.01], np.diag([0.01, 0.03]) ** 2, "deskew", -3)
    f.predict([0.1, 0.0, 0.05], np.eye(3) * 1e-4)
    # Correlate the two blocks with each other and the robot through updates.
    model = PointModel(MOUNT)
    z = model.h(f.pose, f.landmark(lm)[0]) + 0.01
    f.update(lm, z, np.diag([0.02, 0.001]), model, (a, np.full((2, 3), 0.5)))
    f.update(lm, z, np.diag([0.02, 0.001]), model, (b, np.full((2, 2), 0.5)))
    sa, sb = f.layout.slice_of(a), f.layout.slice_of(b)
    assert np.abs(f.P[sa, sb]).max() > 0
    u = np.array([0.2, 0.01, -0.1])
    Q = motion_noise(u, 0.05, 0.05, 0.01, 1e-3)
    Ba = np.arange(9.0).reshape(3, 3) * 0.01
    Bb = -0.025 * np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    x0, P0, n = f.x.copy(), f.P.copy(), f.size
    F, G = motion_jacobians(x0[:3], u)
    F_full = np.eye(n)
    F_full[:3, :3] = F
    F_full[:3, sa] = G @ Ba
    F_full[:3, sb] = G @ Bb
    P_dense = F_full @ P0 @ F_full.T
    P_dense[:3, :3] += G @ Q @ G.T
    pose, cov = f.preview(u, Q, [(a, Ba), (b, Bb)])
    np.testing.assert_array_equal(f.P, P0)
    f.predict(u, Q, [(a, Ba), (b, Bb)])
    np.testing.assert_allclose(f.P, P_dense, atol=1e-15)
    np.testing.assert_allclose(cov, f.pose_cov, atol=1e-15)
    np.testing.assert_allclose(pose, f.pose, atol=1e-15)
    with pytest.raises(EKFError):
        f.predict(u, Q, [(a, Ba), (b, Ba)])


def test_preview_joint_is_the_joint_a_predict_would_leave():
    """``preview_joint(key, ...)``: a block's mean and covariance with the robot's as
    :meth:`predict` with the same input (and its ``depends``) would leave them, the
    cross-covariance included (a clone of the robot: the back end's relative motion)."""
    f = random_filter(2, 2, seed=10)
    a = f.add_landmark([0.01, -0.02, 0.005], np.diag([0.02, 0.03, 0.01]) ** 2, "wheels", -2)
    f.clone_robot("kf")
    f.predict([0.1, 0.0, 0.05], np.eye(3) * 1e-4)
    lm = next(i for i in f.landmark_ids if f.layout.kind_of(i) == "point")
    model = PointModel(MOUNT)
    f.update(lm, model.h(f.pose, f.landmark(lm)[0]) + 0.01, np.diag([0.02, 0.001]), model)
    u = np.array([0.2, 0.01, -0.1])
    Q = motion_noise(u, 0.05, 0.05, 0.01, 1e-3)
    B = np.arange(9.0).reshape(3, 3) * 0.01
    P0 = f.P.copy()
    x, cov = f.preview_joint("kf", u, Q, (a, B))
    np.testing.assert_array_equal(f.P, P0)
    f.predict(u, Q, (a, B))
    want_x, want_cov = f.joint("kf", "robot")
    np.testing.assert_allclose(x, want_x, atol=1e-15)
    np.testing.assert_allclose(cov, want_cov, atol=1e-15)
    assert np.abs(cov[:3, 3:]).max() > 1e-6  # the cross term is not zero


def test_wheel_calibration_as_states_is_consistent_and_learned():
    """Wheels with a scale, turn and heading-bias error drawn from the prior (40 runs):
    the filter predicts with them corrected by its own estimate and the correction's
    Jacobian, and a scan matcher's pose in its drifting frame updates. The pose's and
    the calibration's NEES stay inside their 95 % bands and the calibration is learned
    (its sigma a tenth of the prior's)."""
    from scipy.stats import chi2

    from pcslam.odometry.calibration import correct, correct_jacobian

    model = OdometryFrameModel()
    n_runs, n_steps = 40, 300
    prior = np.array([0.03, 0.03, 0.02])
    Q = np.diag([0.001, 0.001, 0.001]) ** 2
    D = np.diag([0.0005, 0.0005, 0.0002]) ** 2
    J = np.diag([0.003, 0.003, 0.001]) ** 2
    pose_nees = np.zeros((n_runs, n_steps))
    cal_nees = np.zeros(n_runs)
    for run in range(n_runs):
        rng = np.random.default_rng(2000 + run)
        scale, turn, bias = rng.normal(0.0, prior)
        truth = np.zeros(3)
        frame_true = np.zeros(3)
        f = EkfFilter(truth, np.diag([1e-8, 1e-8, 1e-10]))
        fid = f.augment(np.zeros(3), np.eye(3) * 1e-12, model)
        cid = f.add_landmark(np.zeros(3), np.diag(prior**2), "wheels", -2)
        for k in range(n_steps):
            u_true = np.array([0.05, 0.0, 0.1 * math.sin(k / 15.0)])
            truth = compose(truth, u_true)
            jac = model.drift_jacobian(frame_true, truth)
            frame_true = frame_true + jac @ rng.multivariate_normal(np.zeros(3), D)
            # the wheels' reading: the model of pcslam.odometry.calibration, plus noise
            raw = np.array(
                [
                    (1 + scale) * u_true[0],
                    (1 + scale) * u_true[1],
                    (1 + turn) * u_true[2] + bias * u_true[0],
                ]
            ) + rng.multivariate_normal(np.zeros(3), Q)
            c = f.x[f.layout.slice_of(cid)]
            f.predict(correct(raw, c), Q, (cid, correct_jacobian(raw, c)))
            sl = f.layout.slice_of(fid)
            jac = model.drift_jacobian(f.x[sl], f.pose)
            f.diffuse(fid, jac @ D @ jac.T)
            z = compose(compose(frame_true, truth), rng.multivariate_normal(np.zeros(3), J))
            cz, sz = math.cos(z[2]), math.sin(z[2])
            rot = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
            assert f.update(fid, z, rot @ J @ rot.T, model).applied
            e = pose_diff(truth, f.pose)
            pose_nees[run, k] = e @ np.linalg.solve(f.pose_cov, e)
        est, cov = f.landmark(cid)
        e = est - [scale, turn, bias]
        cal_nees[run] = e @ np.linalg.solve(cov, e)
        assert np.all(np.sqrt(np.diag(cov)) < 0.1 * prior)
    lo, hi = chi2.ppf([0.025, 0.975], 3 * n_runs) / n_runs
    mean_nees = pose_nees.mean(axis=0)
    inside = np.mean((mean_nees >= lo) & (mean_nees <= hi))
    assert inside >= 0.9, f"NEES inside the 95% band for {inside:.0%} of steps"
    assert lo <= cal_nees.mean() <= hi, cal_nees.mean()


def test_capacity_doubles_and_keeps_contents():
    f = EkfFilter([0, 0, 0], np.eye(3) * 0.01, capacity=4)
    model = PointModel()
    caps = set()
    for k in range(40):
        f.augment([2.0 + 0.1 * k, 0.05 * k], np.eye(2) * 0.01, model)
        caps.add(f.capacity)
    assert f.size == 83 and caps <= {4, 8, 16, 32, 64, 128}
    mean, cov = f.landmark(0)
    np.testing.assert_allclose(mean, [2.0, 0.0])
    assert cov[0, 0] > 0.01


def test_bad_numbers_are_recorded_not_raised(caplog):
    f = EkfFilter([0, 0, 0], np.eye(3) * 1e-3)
    model = PointModel()
    lm = f.augment([3.0, 0.0], np.eye(2) * 1e-3, model)
    x0 = f.x.copy()
    with caplog.at_level(logging.WARNING, logger="pcslam.ekf.filter"):
        res = f.update(lm, [3.0, 0.0], -np.eye(2), model)  # S not positive definite
        res2 = f.update(lm, [np.nan, 0.0], np.eye(2) * 1e-3, model)
    assert not res.applied and not res2.applied
    np.testing.assert_array_equal(f.x, x0)
    assert [e.kind for e in f.events] == ["numerical", "bad_input"]
    assert len(caplog.records) == 2
    with pytest.raises(EKFError):
        f.update(lm, [3.0, 0.0], np.eye(2), LineModel())  # kind mismatch is a caller bug


# --------------------------------------------------------------------------- consistency


def test_nees_of_simulated_point_world_is_consistent():
    """Robot on a circle among 20 pillars, known association, 50 Monte-Carlo runs."""
    rng_map = np.random.default_rng(100)
    landmarks = rng_map.uniform(-7, 7, (20, 2))
    model = PointModel(MOUNT)
    sigma = np.array([0.01, 0.002])  # range m, bearing rad: a laser pillar detector
    R = np.diag(sigma**2)
    radius, n_steps, n_runs, max_range = 4.0, 120, 50, 5.0
    step_len = 2 * np.pi * radius / 100
    u_true = np.array([step_len, 0.0, step_len / radius])
    alphas = (0.02, 0.02, 0.002, 1e-4)  # the SlamConfig defaults
    Q = motion_noise(u_true, *alphas)
    nees = np.zeros((n_runs, n_steps))
    for run in range(n_runs):
        rng = np.random.default_rng(run)
        truth = np.array([0.0, -radius, 0.0])
        f = EkfFilter(truth, np.diag([1e-8, 1e-8, 1e-10]))
        ids: dict[int, int] = {}
        for k in range(n_steps):
            truth = compose(truth, u_true)
            u = u_true + rng.multivariate_normal(np.zeros(3), Q)
            f.predict(u, motion_noise(u, *alphas))
            seen, zs, new = [], [], []
            for j, lm in enumerate(landmarks):
                z_true = model.h(truth, lm)
                if z_true[0] > max_range:
                    continue
                z = z_true + rng.normal(0, sigma)
                if j in ids:
                    seen.append(ids[j])
                    zs.append(z)
                else:
                    new.append((j, z))
            if seen:
                f.update_batch(seen, zs, [R] * len(seen), model)
            for j, z in new:
                ids[j] = f.augment(z, R, model)
            e = pose_diff(truth, f.pose)
            nees[run, k] = e @ np.linalg.solve(f.pose_cov, e)
    mean_nees = nees.mean(axis=0)
    from scipy.stats import chi2

    lo, hi = chi2.ppf([0.025, 0.975], 3 * n_runs) / n_runs
    inside = np.mean((mean_nees >= lo) & (mean_nees <= hi))
    assert inside >= 0.9, f"NEES inside the 95% band for {inside:.0%} of steps"


# --------------------------------------------------------------------------- association


def test_chi2_gate():
    assert chi2_gate(0.99, 2) == pytest.approx(9.21, abs=0.005)
    assert chi2_gate(0.95, 3) == pytest.approx(7.815, abs=0.001)
    with pytest.raises(EKFError):
        chi2_gate(9.21, 2)


def two_close_landmarks():
    """Two pillars 1 m apart; the pose estimate is 0.7 m off in y (with a large y sigma)."""
    model = PointModel()
    truth = np.array([0.0, 0.0, 0.0])
    f = EkfFilter([0.0, 0.7, 0.0], np.diag([0.01, 1.0, 1e-4]))
    a = f.add_landmark([5.0, 0.0], np.eye(2) * 0.05**2, "point")
    b = f.add_landmark([5.0, 1.0], np.eye(2) * 0.05**2, "point")
    R = np.diag([0.05**2, 0.005**2])
    obs = [
        (model.h(truth, [5.0, 0.0]), R, model),  # really landmark a
        (model.h(truth, [5.0, 1.0]), R, model),  # really landmark b
    ]
    return f, obs, a, b


def test_nearest_neighbour_swaps_and_jcbb_does_not():
    f, obs, a, b = two_close_landmarks()
    nn = nearest_neighbour(f, obs, [a, b])
    assert [d.lm_id for d in nn] == [b, a], "NN should fall for the biased pose"
    assert all(d.matched for d in nn)
    jc = jcbb(f, obs, [a, b])
    assert [d.lm_id for d in jc] == [a, b]
    assert joint_mahalanobis(f, obs, [(0, a), (1, b)]) < chi2_gate(0.99, 4)
    assert joint_mahalanobis(f, obs, [(0, b), (1, a)]) > chi2_gate(0.99, 4)


def test_nearest_neighbour_new_ambiguous_and_conflicts():
    model = PointModel()
    f = EkfFilter([0, 0, 0], np.eye(3) * 1e-6)
    a = f.add_landmark([5.0, 0.0], np.eye(2) * 1e-4, "point")
    R = np.diag([0.01**2, 0.002**2])
    z_a = model.h(f.pose, [5.0, 0.0])
    obs = [
        (z_a, R, model),  # exactly a
        (z_a + [0.015, 0.0], R, model),  # also close to a: loses the conflict
        (z_a + [0.1, 0.0], R, model),  # far: a new landmark
        (z_a + [0.05, 0.0], R, model),  # between the gates
    ]
    d = nearest_neighbour(f, obs, [a], gate_assoc=0.99, gate_new=0.9999)
    assert d[0].kind == "match" and d[0].lm_id == a
    assert d[1].kind == "ambiguous"
    assert d[2].kind == "new" and d[2].d2 > chi2_gate(0.9999, 2)
    assert d[3].kind == "ambiguous" and chi2_gate(0.99, 2) < d[3].d2 < chi2_gate(0.9999, 2)


def _thin_wall(model, pose_sigma):
    """A 15 cm wall at x = 2: its near face (x = 1.925) in the map, seen from the origin;
    the robot now at x = 3 facing -x (past its end, a long stretch later: ``pose_sigma``
    m) sees the far face, x = 2.075, 0.925 m ahead."""
    f = EkfFilter([3.0, 0.0, np.pi], np.diag([pose_sigma**2, pose_sigma**2, 1e-6]))
    near = f.add_landmark([1.925, 0.0], np.diag([1e-6, 1e-8]), "line")
    far = ([0.925, 0.0], np.diag([0.005**2, 0.002**2]), model)
    return f, near, far


def test_a_line_is_seen_only_from_the_side_it_entered_the_map_from():
    model = LineModel(MOUNT)
    robot = np.array([1.0, -2.0, 0.4])
    ahead = model.inverse(robot, [1.5, 0.2])
    assert model.facing(robot, ahead)[0]  # entered the map: the sensor in front
    # The same line from 3 m further along its normal: the sensor is behind it.
    normal = np.array([math.cos(ahead[1]), math.sin(ahead[1]), 0.0])
    assert not model.facing(robot + 3.0 * normal, ahead)[0]
    assert LineModel(MOUNT, sided=False).facing(robot + 3.0 * normal, ahead)[0]
    # Point landmarks have no side.
    assert PointModel(MOUNT).facing(robot, [[5.0, 5.0], [-5.0, 0.0]]).all()


@pytest.mark.parametrize("sided", [True, False])
def test_a_thin_walls_far_face_is_another_landmark(sided):
    f, near, far = _thin_wall(LineModel(sided=sided), 0.1)
    # The gate alone takes the far face for the near one: 15 cm against a 10 cm pose.
    assert f.innovation(near, *far).d2 < chi2_gate(0.99, 2)
    d = nearest_neighbour(f, [far], [near])[0]
    if sided:
        assert d.kind == "new" and d.d2 == math.inf
    else:
        assert d.kind == "match" and d.lm_id == near


@pytest.mark.parametrize("sided", [True, False])
def test_tentatives_of_a_thin_walls_two_faces_stay_apart(sided):
    model = LineModel(sided=sided)
    f, _, far = _thin_wall(model, 0.1)
    tl = TentativeList(promote_after=2, drop_after=5, gate=0.99)
    R = np.diag([0.005**2, 0.002**2])
    assert tl.step(np.zeros(3), np.eye(3) * 1e-6, [([1.925, 0.0], R, model)]) == []
    promoted = tl.step(f.pose, f.pose_cov, [far])
    assert (len(promoted), len(tl)) == ((0, 2) if sided else (1, 0))


def test_jcbb_scan_of_ten_is_fast_and_correct():
    rng = np.random.default_rng(4)
    model = PointModel()
    f = EkfFilter([0.0, 0.0, 0.0], np.diag([0.04, 0.04, 0.002]))
    # Pillars on a tight grid, so that many pairings are individually compatible.
    pts = np.array([[3 + 0.6 * (k % 5), -0.6 + 0.6 * (k // 5)] for k in range(10)])
    ids = [f.add_landmark(p, np.eye(2) * 0.02**2, "point") for p in pts]
    truth = np.array([0.15, -0.1, 0.03])
    R = np.diag([0.02**2, 0.004**2])
    order = rng.permutation(10)
    obs = [(model.h(truth, pts[j]) + rng.normal(0, [0.02, 0.004]), R, model) for j in order]
    decisions = jcbb(f, obs, ids)
    assert [d.lm_id for d in decisions] == [ids[j] for j in order]


# --------------------------------------------------------------------------- tentatives


def test_tentative_promotion_after_n_and_drop_after_m():
    model = PointModel()
    pose, pose_cov = np.zeros(3), np.eye(3) * 1e-6
    R = np.diag([0.02**2, 0.003**2])
    tl = TentativeList(promote_after=3, drop_after=4, gate=0.99)
    z_a, z_b = np.array([4.0, 0.5]), np.array([3.0, -1.0])
    assert tl.step(pose, pose_cov, [(z_a, R, model), (z_b, R, model)]) == []
    assert len(tl) == 2
    assert tl.step(pose, pose_cov, [(z_a + [0.01, 0.0], R, model)]) == []
    promoted = tl.step(pose, pose_cov, [(z_a + [0.02, 0.001], R, model)])
    assert len(promoted) == 1 and promoted[0].sightings == 3
    np.testing.assert_allclose(promoted[0].z, z_a + [0.02, 0.001])  # the latest sighting
    assert len(tl) == 1  # b remains, seen once at frame 1
    assert tl.step(pose, pose_cov, []) == [] and len(tl) == 1  # frame 4: 3 unseen
    tl.step(pose, pose_cov, [])  # frame 5: 4 frames unseen -> dropped
    assert len(tl) == 0 and tl.n_dropped == 1 and tl.n_promoted == 1


def test_tentative_gate_separates_distinct_landmarks():
    model = PointModel()
    R = np.diag([0.02**2, 0.003**2])
    tl = TentativeList(promote_after=2, drop_after=5, gate=0.99)
    tl.step(np.zeros(3), np.eye(3) * 1e-6, [([4.0, 0.5], R, model)])
    # 0.5 m away: a different landmark, so no promotion and a second tentative.
    assert tl.step(np.zeros(3), np.eye(3) * 1e-6, [([4.5, 0.5], R, model)]) == []
    assert len(tl) == 2


def test_divergence_event_after_k_gated_out_steps(caplog):
    model = PointModel()
    f = EkfFilter([0, 0, 0], np.eye(3) * 1e-6, divergence_steps=5)
    a = f.add_landmark([5.0, 0.0], np.eye(2) * 1e-4, "point")
    R = np.diag([0.01**2, 0.002**2])
    far = [(np.array([7.0, 1.0]), R, model)]  # far outside any gate
    with caplog.at_level(logging.WARNING, logger="pcslam.ekf.filter"):
        for _ in range(4):
            f.predict([0, 0, 0], np.eye(3) * 1e-8)
            d = nearest_neighbour(f, far, [a])
            assert f.record_gating(len(far), sum(x.matched for x in d)) is None
        assert not f.events
        f.predict([0, 0, 0], np.eye(3) * 1e-8)
        event = f.record_gating(1, 0)
    assert event is not None and event.kind == "divergence" and event.step == 5
    assert f.events == [event] and f.monitor.diverged
    assert any("diverged" in r.getMessage() for r in caplog.records)
    f.record_gating(1, 0)
    assert len(f.events) == 1  # once per streak
    f.record_gating(1, 1)
    assert not f.monitor.diverged


def test_divergence_monitor_resets_on_success():
    m = DivergenceMonitor(3)
    for step in range(10):
        m.observe(step, 2, 0 if step % 3 else 1)  # two failures, then a success
    m.observe(10, 0, 0)  # no observations: the streak neither grows nor resets
    assert m.events == [] and m.streak == 0


def test_a_cloned_pose_gives_the_motion_since_with_its_covariance():
    """Stochastic cloning: after the clone, predictions move the robot alone, and the
    joint covariance of clone and robot gives the motion between them with the noise of
    the inputs, compounded, whatever the robot's own uncertainty was (to first order)."""
    from pcslam.ekf.models import compound
    from pcslam.geometry.se2 import relative, relative_jacobians

    f = EkfFilter([1.0, 2.0, 0.4], np.diag([0.03, 0.02, 0.01]) ** 2)
    lm = f.augment([4.0, 0.3], np.diag([1e-4, 1e-5]), PointModel())
    f.clone_robot("keyframe")
    us = [np.array([0.5, 0.02, 0.1]), np.array([0.4, -0.01, -0.3])]
    qs = [np.diag([1e-4, 4e-5, 2e-5]), np.diag([2e-4, 1e-5, 5e-5])]
    for u, q in zip(us, qs, strict=True):
        f.predict(u, q)
    x, P = f.joint("keyframe", "robot")
    j_a, j_b = relative_jacobians(x[:3], x[3:])
    jac = np.hstack([j_a, j_b])
    u, q = compound(us[0], qs[0], us[1], qs[1])
    assert np.allclose(relative(x[:3], x[3:]), u, atol=1e-12)
    assert np.allclose(jac @ P @ jac.T, q, atol=1e-12)
    # a landmark seen from both poses tells the motion between: its uncertainty shrinks
    f.update(lm, [3.5, 0.2], np.diag([1e-4, 1e-5]), PointModel())
    x, P = f.joint("keyframe", "robot")
    j_a, j_b = relative_jacobians(x[:3], x[3:])
    jac = np.hstack([j_a, j_b])
    assert np.trace(jac @ P @ jac.T) < 0.9 * np.trace(q)
    # cloning again resets the block to the robot's pose and covariance
    f.clone_robot("keyframe")
    x, P = f.joint("keyframe", "robot")
    assert np.allclose(x[:3], x[3:]) and np.allclose(P[:3, :3], P[3:, 3:])
    assert np.allclose(P[:3, 3:], P[3:, 3:])
    assert f.layout.contains("keyframe") and lm in f.landmark_ids
