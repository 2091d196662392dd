"""Sensor models: 2D lasers cast against the world mesh, and wheel odometry."""

from pcslam.sensors.laser2d import Laser2D
from pcslam.sensors.odometry import WheelOdometry

__all__ = ["Laser2D", "WheelOdometry"]
