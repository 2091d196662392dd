import numpy as np
import pytest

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
