"""Scan-matching odometry: KISS-ICP on the planar horizontal scans, with a covariance for
each increment, and its fusion with the wheel increment by their covariances."""

from pcslam.odometry.fusion import FusedIncrement, fuse_increments
from pcslam.odometry.icp import IcpIncrement, IcpOdometry

__all__ = ["FusedIncrement", "IcpIncrement", "IcpOdometry", "fuse_increments"]
