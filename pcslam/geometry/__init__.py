"""Rigid-body geometry in SE(2) and SE(3). numpy only."""

from pcslam.geometry.se2 import (
    compose,
    inverse,
    relative,
    transform_points,
    wrap_angle,
    wrap_scalar,
)
from pcslam.geometry.se3 import (
    matrix_from_xyz_rpy,
    quaternion_from_yaw,
    se3_from_pose2,
    yaw_from_quaternion,
)

__all__ = [
    "compose",
    "inverse",
    "matrix_from_xyz_rpy",
    "quaternion_from_yaw",
    "relative",
    "se3_from_pose2",
    "transform_points",
    "wrap_angle",
    "wrap_scalar",
    "yaw_from_quaternion",
]
