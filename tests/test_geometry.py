import numpy as np
import pytest
from scipy.stats import chi2

from pcslam.geometry import (
    compose,
    inverse,
    matrix_from_xyz_rpy,
    quaternion_from_yaw,
    relative,
    se3_from_pose2,
    wrap_angle,
    yaw_from_quaternion,
)
from pcslam.geometry.se3 import quaternion_from_matrix


def test_wrap_angle_range_and_convention():
    a = np.linspace(-20, 20, 4001)
    w = wrap_angle(a)
    assert np.all(w > -np.pi) and np.all(w <= np.pi)
    assert np.allclose(np.sin(w), np.sin(a)) and np.allclose(np.cos(w), np.cos(a))
    assert wrap_angle(np.pi) == np.pi
    assert wrap_angle(-np.pi) == np.pi
    assert wrap_angle(3 * np.pi) == np.pi


def test_compose_inverse_relative():
    rng = np.random.default_rng(1)
    a = rng.uniform(-5, 5, (50, 3))
    b = rng.uniform(-5, 5, (50, 3))
    ident = compose(a, inverse(a))
    assert np.allclose(ident, 0, atol=1e-12)
    assert np.allclose(compose(a, relative(a, b))[:, :2], b[:, :2])
    assert np.allclose(wrap_angle(compose(a, relative(a, b))[:, 2] - b[:, 2]), 0, atol=1e-12)
    # compose agrees with 4x4 matrix products
    m = se3_from_pose2(a) @ se3_from_pose2(b)
    c = compose(a, b)
    assert np.allclose(m[:, :2, 3], c[:, :2])
    assert np.allclose(np.arctan2(m[:, 1, 0], m[:, 0, 0]), c[:, 2])


def test_single_pose_path_gives_the_broadcast_bits():
    # compose / inverse / relative take a faster path for one pose each; it must give the
    # same bits as the broadcast forms (runs are compared bit for bit), wrap at +-pi the
    # same way, and keep numpy's nan for non-finite input instead of math's error.
    rng = np.random.default_rng(3)
    a = rng.uniform(-20, 20, (3000, 3))
    b = rng.uniform(-20, 20, (3000, 3))
    a[:40, 2], b[20:60, 2], a[60:80, 2] = np.pi, -np.pi, 1e-12
    a[80, 2], b[81, 2], a[82, 0], a[83] = np.inf, -np.inf, np.nan, np.inf
    with np.errstate(invalid="ignore"):
        batch = {f: f(a, b) for f in (compose, relative)} | {inverse: inverse(a)}
        for i in range(a.shape[0]):
            for f, ref in batch.items():
                got = f(a[i]) if f is inverse else f(a[i], b[i])
                assert got.shape == (3,) and np.array_equal(got, ref[i], equal_nan=True), (f, i)
            assert np.array_equal(
                wrap_angle(float(a[i, 2])), wrap_angle(a[i : i + 1, 2])[0], equal_nan=True
            )


def test_quaternion_yaw_round_trip_and_matrix():
    yaw = np.linspace(-np.pi + 1e-9, np.pi, 101)
    q = quaternion_from_yaw(yaw)
    assert np.allclose(np.linalg.norm(q, axis=1), 1)
    assert np.allclose(yaw_from_quaternion(q), yaw, atol=1e-12)
    for y in yaw[::10]:
        m = matrix_from_xyz_rpy((0, 0, 0), (0, 0, y))
        assert np.allclose(quaternion_from_matrix(m[:3, :3]), quaternion_from_yaw(y), atol=1e-12)


def test_rpy_pitch_minus_90_maps_x_to_up():
    m = matrix_from_xyz_rpy((1, 2, 3), np.radians((0, -90, 0)))
    assert np.allclose(m[:3, :3] @ [1, 0, 0], [0, 0, 1])
    assert np.allclose(m[:3, :3] @ [0, 1, 0], [0, 1, 0])
    assert np.allclose(m[:3, 3], [1, 2, 3])


def test_wrap_scalar_matches_wrap_angle():
    for a in np.linspace(-20, 20, 2001).tolist() + [np.pi, -np.pi, 3 * np.pi, 0.0]:
        from pcslam.geometry import wrap_scalar

        assert wrap_scalar(a) == pytest.approx(wrap_angle(a), abs=1e-12)
        assert -np.pi < wrap_scalar(a) <= np.pi


def _corner_map(seed=0):
    """Noisy map points (1 cm) of a wall y = 0 for x in [0, 3) meeting a wall x = 3."""
    rng = np.random.default_rng(seed)
    xa = np.arange(0.0, 3.0, 0.03)
    yb = np.arange(0.03, 2.0, 0.03)
    return np.vstack(
        [
            np.column_stack([xa, rng.normal(0.0, 0.01, xa.size)]),
            np.column_stack([3.0 + rng.normal(0.0, 0.01, yb.size), yb]),
        ]
    )


def _normal_tilt_deg(p, target, tree, **kw):
    """Tilt from the true normal (0, 1) of the line matched to each point of ``p`` (nan
    where none); each point is queried on its own so rows stay aligned."""
    from pcslam.geometry.registration import point_to_line_terms

    out = []
    for q in p:
        jac, r = point_to_line_terms(
            np.repeat(q[None], 3, axis=0), np.zeros(3), target, tree, gate=0.3, radius=0.3,
            max_flatness=0.1, **kw,
        )  # fmt: skip
        out.append(np.degrees(np.arctan2(jac[0, 0], abs(jac[0, 1]))) if r.size else np.nan)
    return np.array(out)


def test_wide_line_fits_steady_normals_on_a_wall_and_stay_narrow_at_a_corner():
    from scipy.spatial import cKDTree

    target = _corner_map()
    tree = cKDTree(target)
    wide = {"k": 6, "wide_k": 12, "wide_rms": 0.015}
    # Along the wall, 12 points tilt the normal about 2.8x less than 6 (slope error
    # ~ k^-1.5): information along a wall that no wall gives.
    xs = np.arange(0.3, 2.5, 0.011)
    wall = np.column_stack([xs, np.zeros(xs.size)])
    narrow_tilt = _normal_tilt_deg(wall, target, tree, k=6)
    wide_tilt = _normal_tilt_deg(wall, target, tree, **wide)
    assert np.all(np.isfinite(wide_tilt))
    assert np.std(wide_tilt) < 0.6 * np.std(narrow_tilt)
    # Near the corner a 12-point neighbourhood takes in the other wall and bends; the
    # wide fit is refused there and the 6-point line (on one wall) is kept.
    xs = np.arange(2.84, 2.95, 0.02)
    near = np.column_stack([xs, np.zeros(xs.size)])
    _, idx = tree.query(near, k=12)
    spans = (target[idx, 0] > 2.97).sum(axis=1) >= 2
    assert spans.sum() >= 3
    k12 = _normal_tilt_deg(near, target, tree, k=12)
    narrow = _normal_tilt_deg(near, target, tree, k=6)
    adaptive = _normal_tilt_deg(near, target, tree, **wide)
    assert np.nanmax(np.abs(k12[spans])) > 4.0
    np.testing.assert_allclose(adaptive[spans], narrow[spans])
    np.testing.assert_allclose(adaptive[~spans], _normal_tilt_deg(near[~spans], target, tree, k=12))


def test_range_weighted_registration_covariance_is_consistent_where_noise_grows():
    """Noise growing with range (1 cm + 2 mm/m), a noise-free map of a 2 m corridor
    ending 27 m ahead: unweighted, the Hessian covariance takes the far wall's points
    (the only ones saying where along the corridor the scan is) as precise as the near
    ones, and the pose NEES is far above 3; weighted by the relative noise it is
    inside its chi-square band."""
    from scipy.spatial import cKDTree

    from pcslam.geometry.registration import (
        align_point_to_line,
        point_to_line_terms,
        residual_covariance,
    )

    xs = np.arange(-2.0, 30.0, 0.01)
    ys = np.arange(-1.0, 1.0, 0.01)
    target = np.vstack(
        [
            np.column_stack([xs, np.full(xs.size, 1.0)]),
            np.column_stack([xs, np.full(xs.size, -1.0)]),
            np.column_stack([np.full(ys.size, 30.0), ys]),
        ]
    )
    tree = cKDTree(target)
    a = np.radians(np.arange(-135.0, 135.0, 0.25))
    with np.errstate(divide="ignore"):
        side = np.where(np.abs(np.sin(a)) > 1e-9, 1.0 / np.abs(np.sin(a)), np.inf)
        end = np.where(np.cos(a) > 1e-9, 27.0 / np.cos(a), np.inf)
    r_true = np.minimum(side, end)
    seen = r_true < 30.0
    a, r_true = a[seen], r_true[seen]
    truth = np.array([3.0, 0.0, 0.0])
    kw = {"gate": 0.3, "k": 12, "radius": 0.5, "max_flatness": 0.1}
    rng = np.random.default_rng(0)
    nees = {False: [], True: []}
    for _ in range(100):
        r = r_true + rng.normal(size=r_true.size) * (0.01 + 0.002 * r_true)
        src = np.column_stack([r * np.cos(a), r * np.sin(a)])
        for weighted in (False, True):
            scale = 1.0 + 0.2 * r if weighted else None
            pose = align_point_to_line(
                src, truth + [0.02, 0.01, 0.002], target, tree, kernel=1.0, iterations=10,
                prior_information=np.zeros(3), prior_variance=1e-4, convergence=1e-8,
                scale=scale, **kw,
            )  # fmt: skip
            jac, res = point_to_line_terms(src, pose, target, tree, scale=scale, **kw)
            cov, _ = residual_covariance(jac, res, 0.0)
            e = pose - truth
            nees[weighted].append(e @ np.linalg.solve(cov, e))
    lo, hi = chi2.ppf([0.025, 0.975], 3 * 100) / 100
    assert lo < np.mean(nees[True]) < hi
    assert np.mean(nees[False]) > 3.0 * hi


def test_se2_adjoint_maps_a_body_perturbation_into_the_outer_frame():
    from pcslam.geometry.se2 import adjoint, compose, inverse

    pose = np.array([0.7, -1.2, 2.1])
    delta = np.array([2e-6, -3e-6, 1.5e-6])
    seen = compose(compose(pose, delta), inverse(pose))
    np.testing.assert_allclose(seen, adjoint(pose) @ delta, atol=1e-11)


def test_relative_jacobians_match_finite_differences():
    from pcslam.geometry.se2 import relative, relative_jacobians

    rng = np.random.default_rng(5)
    for _ in range(5):
        a = rng.uniform([-5, -5, -3], [5, 5, 3])
        b = rng.uniform([-5, -5, -3], [5, 5, 3])
        j_a, j_b = relative_jacobians(a, b)
        for jac, which in ((j_a, 0), (j_b, 1)):
            num = np.zeros((3, 3))
            for k in range(3):
                d = np.zeros(3)
                d[k] = 1e-6
                args_p = [a, b]
                args_m = [a, b]
                args_p[which] = args_p[which] + d
                args_m[which] = args_m[which] - d
                diff = relative(*args_p) - relative(*args_m)
                diff[2] = wrap_angle(diff[2])
                num[:, k] = diff / 2e-6
            assert np.allclose(jac, num, atol=1e-6)
