"""Scan-matching odometry: KISS-ICP on the planar horizontal scans, with a covariance for
each increment (fusion with the wheels is the filter's business)."""

from pcslam.odometry.icp import IcpIncrement, IcpOdometry

__all__ = ["IcpIncrement", "IcpOdometry"]
