"""Shared plain data of the flow: scans, odometry samples and frames.

These are what a dataset yields, whether it came from the simulator or a real robot.
Ground truth is optional everywhere after ``simulate``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: A planar pose ``(x, y, theta)`` in metres and radians, as a ``(3,)`` float array.
Pose2 = np.ndarray


@dataclass(frozen=True, eq=False)
class Scan:
    """One sweep of a 2D laser scanner, in the ``sensor_msgs/LaserScan`` convention.

    Attributes
    ----------
    stamp : float, s — time of the first beam.
    ranges : (n,) float32, m — ``+inf`` where no echo came back (or the echo was
        dropped), ``-inf`` where the target was closer than ``range_min`` (REP 117).
    angle_min, angle_increment : float, rad — beam ``i`` points at
        ``angle_min + i * angle_increment`` in the sensor's x-y plane.
    time_increment : float, s — time between beams; beam ``i`` is measured at
        ``stamp + i * time_increment``.
    scan_time : float, s — time between sweeps.
    range_min, range_max : float, m.
    frame_id : str — the sensor frame (``laser_h``, ``laser_v``).
    bearings : (n,) float or None, rad — per-beam bearings that replace the uniform grid
        (set by deskewing, which moves each echo to where the sensor was at ``stamp``).
    """

    stamp: float
    ranges: np.ndarray
    angle_min: float
    angle_increment: float
    time_increment: float
    scan_time: float
    range_min: float
    range_max: float
    frame_id: str
    bearings: np.ndarray | None = None

    @property
    def angles(self) -> np.ndarray:
        """(n,) float, rad — bearing of each beam in the sensor frame."""
        if self.bearings is not None:
            return self.bearings
        return self.angle_min + self.angle_increment * np.arange(self.ranges.size)

    @property
    def beam_times(self) -> np.ndarray:
        """(n,) float, s — time stamp of each beam."""
        return self.stamp + self.time_increment * np.arange(self.ranges.size)

    @property
    def valid(self) -> np.ndarray:
        """(n,) bool — beams with a usable echo."""
        r = self.ranges
        return np.isfinite(r) & (r >= self.range_min) & (r <= self.range_max)

    def points(self) -> np.ndarray:
        """(k, 2) float, m — the valid echoes as points in the sensor's x-y plane."""
        ok = self.valid
        r = self.ranges[ok].astype(float)
        a = self.angles[ok]
        return np.column_stack([r * np.cos(a), r * np.sin(a)])


@dataclass(frozen=True, eq=False)
class OdomSample:
    """A pose reading from an odometry source (wheels, or ground truth).

    Attributes
    ----------
    stamp : float, s
    pose : (3,) float — ``(x, y, theta)`` in the odometry frame, m and rad.
    covariance : (3, 3) float — covariance of ``pose`` over ``(x, y, theta)``.
    twist : (2,) float — ``(v, omega)`` in the base frame, m/s and rad/s.
    z : float, m — height of the base frame (0 for planar robots).
    heading_var : float or None, rad^2 — where the heading is a gyro's (gyrodometry,
        :mod:`pcslam.datasets.gyro`): the gyro's heading variance accumulated since the
        odometry's first sample, so an increment's is the difference of its ends'; None:
        the heading is the wheels' (their noise is the motion model's).
    wheel_time : float, s — with ``heading_var``: the time since the first sample over
        which the heading was the wheels' after all (the gyro had no samples there).
    """

    stamp: float
    pose: np.ndarray
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    twist: np.ndarray = field(default_factory=lambda: np.zeros(2))
    z: float = 0.0
    heading_var: float | None = None
    wheel_time: float = 0.0


@dataclass(frozen=True, eq=False)
class Frame:
    """What the SLAM stage consumes for one horizontal scan.

    Attributes
    ----------
    stamp : float, s — the horizontal scan's stamp.
    scan_h : Scan — the horizontal scan.
    scan_v : Scan or None — the vertical scan taken at the same time, if any.
    odom : OdomSample — wheel odometry at ``stamp`` (interpolated between readings).
    truth : OdomSample or None — ground-truth pose at ``stamp``, when the dataset has it.
    """

    stamp: float
    scan_h: Scan
    scan_v: Scan | None
    odom: OdomSample
    truth: OdomSample | None = None


def stamp_from_ns(ns: int) -> float:
    """Seconds from integer nanoseconds; with :func:`ns_from_stamp`, an exact round trip."""
    return int(ns) / 1e9


def ns_from_stamp(stamp: float) -> int:
    """Integer nanoseconds (as ROS ``Time``) from seconds."""
    return round(float(stamp) * 1e9)
