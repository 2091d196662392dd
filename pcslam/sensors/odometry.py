"""Wheel odometry of a differential-drive base, from simulated encoder ticks.

Two kinds of error, as in Borenstein & Feng's UMBmark taxonomy:

* systematic — the true wheel radii and track width differ from the nominal values the
  odometry computes with (``left_radius_error`` etc.), so every metre adds the same bias;
* non-systematic — each wheel slips: its rotation differs from its ground travel by
  zero-mean noise with variance ``slip_sigma^2 |d| + turn_slip_sigma^2 |dtheta|`` per
  step, growing with distance and with turning.

The reported covariance is propagated with the non-systematic model only (the odometry
cannot know its calibration errors), the classic first-order propagation of the wheel
increments' variances through the differential-drive update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pcslam import SensorError
from pcslam.config import RobotConfig, WheelOdometryConfig
from pcslam.geometry.se2 import relative, wrap_angle, wrap_scalar


@dataclass(frozen=True, eq=False)
class OdometryTrack:
    """Odometry at the step boundaries of a simulated drive.

    Attributes
    ----------
    poses : (k + 1, 3) float — odometry pose ``(x, y, theta)``, starting at the true start.
    covariance : (k + 1, 3, 3) float — propagated covariance of ``poses``.
    twist : (k + 1, 2) float — ``(v, omega)`` measured over the step ending there.
    ticks : (k + 1, 2) int — cumulative encoder ticks (left, right).
    """

    poses: np.ndarray
    covariance: np.ndarray
    twist: np.ndarray
    ticks: np.ndarray


class WheelOdometry:
    """Encoder-based odometry with systematic and slip errors.

    Parameters
    ----------
    wheel_radius, track_width : float, m — nominal values the odometry computes with.
    ticks_per_rev : int — encoder resolution.
    left_radius_error, right_radius_error, track_error : float — true/nominal - 1.
    slip_sigma : float, m / sqrt(m) — per-wheel slip per distance travelled.
    turn_slip_sigma : float, m / sqrt(rad) — per-wheel slip per angle turned.
    """

    def __init__(
        self,
        *,
        wheel_radius: float = 0.1,
        track_width: float = 0.5,
        ticks_per_rev: int = 16384,
        left_radius_error: float = 0.0,
        right_radius_error: float = 0.0,
        track_error: float = 0.0,
        slip_sigma: float = 0.0,
        turn_slip_sigma: float = 0.0,
    ) -> None:
        if wheel_radius <= 0 or track_width <= 0 or ticks_per_rev <= 0:
            raise SensorError(
                "wheel odometry: wheel_radius, track_width and ticks_per_rev must be > 0."
            )
        for name, e in (
            ("left_radius_error", left_radius_error),
            ("right_radius_error", right_radius_error),
            ("track_error", track_error),
        ):
            if not -0.5 < e < 0.5:
                raise SensorError(f"wheel odometry: {name}={e} is not a plausible error.")
        self.wheel_radius = float(wheel_radius)
        self.track_width = float(track_width)
        self.ticks_per_rev = int(ticks_per_rev)
        self.left_radius_error = float(left_radius_error)
        self.right_radius_error = float(right_radius_error)
        self.track_error = float(track_error)
        self.slip_sigma = float(slip_sigma)
        self.turn_slip_sigma = float(turn_slip_sigma)

    @classmethod
    def from_config(cls, robot: RobotConfig, wheels: WheelOdometryConfig) -> WheelOdometry:
        return cls(
            wheel_radius=robot.wheel_radius,
            track_width=robot.track_width,
            ticks_per_rev=wheels.ticks_per_rev,
            left_radius_error=wheels.left_radius_error,
            right_radius_error=wheels.right_radius_error,
            track_error=wheels.track_error,
            slip_sigma=wheels.slip_sigma,
            turn_slip_sigma=wheels.turn_slip_sigma,
        )

    @classmethod
    def from_drift(
        cls,
        *,
        scale_error: float = 0.0,
        heading_bias: float = 0.0,
        slip_sigma: float = 0.0,
        turn_slip_sigma: float = 0.0,
        wheel_radius: float = 0.1,
        track_width: float = 0.5,
        ticks_per_rev: int = 16384,
    ) -> WheelOdometry:
        """Odometry whose calibration errors give a wanted drift while driving straight.

        The systematic errors are set on the wheel radii: a wheel of true radius
        ``r (1 + e)`` that the odometry takes for ``r`` reports ``1 / (1 + e)`` of its
        travel. With left/right reporting factors ``m_l, m_r``, a straight metre reads as
        ``(m_l + m_r) / 2`` m and turns the heading by ``(m_r - m_l) / b`` rad, so

        ``m_l = 1 + scale_error - heading_bias * b / 2``,
        ``m_r = 1 + scale_error + heading_bias * b / 2``.

        Parameters
        ----------
        scale_error : float — reported distance / true distance - 1 (0.02: 2 % long).
        heading_bias : float, rad/m — heading drift per metre driven (positive: left).
        slip_sigma, turn_slip_sigma : float — the slip noise, as in the constructor.
        wheel_radius, track_width : float, m;  ticks_per_rev : int.

        Raises
        ------
        SensorError
            The drift needs a radius error outside (-0.5, 0.5).
        """
        half = 0.5 * heading_bias * track_width
        errors = []
        for m in (1.0 + scale_error - half, 1.0 + scale_error + half):
            if m <= 0:
                raise SensorError(
                    f"wheel odometry: scale_error={scale_error} with heading_bias="
                    f"{heading_bias} rad/m makes a wheel report no travel; use smaller errors."
                )
            errors.append(1.0 / m - 1.0)
        return cls(
            wheel_radius=wheel_radius,
            track_width=track_width,
            ticks_per_rev=ticks_per_rev,
            left_radius_error=errors[0],
            right_radius_error=errors[1],
            slip_sigma=slip_sigma,
            turn_slip_sigma=turn_slip_sigma,
        )

    def wheel_variance(self, d_wheel: np.ndarray, d_theta: np.ndarray) -> np.ndarray:
        """Slip variance of a wheel increment, m^2.

        Parameters
        ----------
        d_wheel : (...,) float, m — wheel travel over the step.
        d_theta : (...,) float, rad — heading change over the step.
        """
        return self.slip_sigma**2 * np.abs(d_wheel) + self.turn_slip_sigma**2 * np.abs(d_theta)

    def simulate(
        self, true_poses: np.ndarray, rng: np.random.Generator, dt: float | None = None
    ) -> OdometryTrack:
        """Run the encoders along a true trajectory sampled at step boundaries.

        Parameters
        ----------
        true_poses : (k + 1, 3) float — true base poses; between samples the robot moves
            on a circular arc (constant wheel speeds), as the simulator drives it.
        rng : Generator for the slip noise.
        dt : float or (k,) float, s — step length(s); gives the published twist (zeros
            without it).

        Returns
        -------
        OdometryTrack
        """
        true_poses = np.asarray(true_poses, dtype=float)
        inc = relative(true_poses[:-1], true_poses[1:])
        dth = wrap_angle(inc[:, 2])
        # Arc length of the constant-curvature step between the samples.
        chord = np.hypot(inc[:, 0], inc[:, 1])
        half = 0.5 * dth
        sinc = np.where(np.abs(half) > 1e-9, np.sin(half) / np.where(half == 0, 1, half), 1.0)
        ds = chord / sinc * np.sign(inc[:, 0] + (inc[:, 0] == 0))
        b_true = self.track_width * (1 + self.track_error)
        ground = np.column_stack([ds - 0.5 * b_true * dth, ds + 0.5 * b_true * dth])  # L, R
        slip = np.sqrt(self.wheel_variance(ground, dth[:, None])) * rng.standard_normal(
            ground.shape
        )
        r_true = self.wheel_radius * (
            1 + np.array([self.left_radius_error, self.right_radius_error])
        )
        turns = np.cumsum((ground + slip) / (2 * np.pi * r_true), axis=0)
        ticks = np.vstack([np.zeros((1, 2), dtype=np.int64), np.floor(turns * self.ticks_per_rev)])
        ticks = ticks.astype(np.int64)
        d_meas = np.diff(ticks, axis=0) * (2 * np.pi * self.wheel_radius / self.ticks_per_rev)
        return self.integrate(true_poses[0], d_meas, ticks, dt)

    def integrate(
        self,
        start: np.ndarray,
        d_wheels: np.ndarray,
        ticks: np.ndarray | None = None,
        dt: float | None = None,
    ) -> OdometryTrack:
        """Dead-reckon from measured wheel increments (left, right), with covariance.

        Parameters
        ----------
        start : (3,) float — initial pose.
        d_wheels : (k, 2) float, m — measured left/right wheel travel per step.
        dt : float or (k,) float, s — step length(s), for the twist (the measured wheel
            speeds); zeros without it.
        """
        b = self.track_width
        k = d_wheels.shape[0]
        poses = np.empty((k + 1, 3))
        cov = np.zeros((k + 1, 3, 3))
        poses[0] = start
        d_s = d_wheels.mean(axis=1)
        d_th = (d_wheels[:, 1] - d_wheels[:, 0]) / b
        var = self.wheel_variance(d_wheels, d_th[:, None])  # (k, 2)
        # Plain floats: this recursion runs once per step and numpy's per-call overhead
        # would dominate. P is symmetric; its six entries are carried by hand.
        x, y, th = (float(v) for v in start)
        p00 = p01 = p02 = p11 = p12 = p22 = 0.0
        for i, (ds, dth, q_l, q_r) in enumerate(
            zip(d_s.tolist(), d_th.tolist(), var[:, 0].tolist(), var[:, 1].tolist(), strict=True)
        ):
            mid = th + 0.5 * dth
            c, s = math.cos(mid), math.sin(mid)
            # F = [[1, 0, fa], [0, 1, fb], [0, 0, 1]]: Jacobian of the midpoint update.
            fa, fb = -ds * s, ds * c
            p00, p01, p02, p11, p12 = (
                p00 + 2 * fa * p02 + fa * fa * p22,
                p01 + fa * p12 + fb * p02 + fa * fb * p22,
                p02 + fa * p22,
                p11 + 2 * fb * p12 + fb * fb * p22,
                p12 + fb * p22,
            )
            # G: Jacobian w.r.t. the (left, right) wheel increments.
            for q, sign in ((q_l, -1.0), (q_r, 1.0)):
                gt = sign / b
                gx = 0.5 * c - 0.5 * ds * s * gt
                gy = 0.5 * s + 0.5 * ds * c * gt
                p00 += q * gx * gx
                p01 += q * gx * gy
                p02 += q * gx * gt
                p11 += q * gy * gy
                p12 += q * gy * gt
                p22 += q * gt * gt
            x += ds * c
            y += ds * s
            th = wrap_scalar(th + dth)
            poses[i + 1] = (x, y, th)
            cov[i + 1] = ((p00, p01, p02), (p01, p11, p12), (p02, p12, p22))
        twist = np.zeros((k + 1, 2))
        if dt is not None:
            # The loop above used to reuse the name ``dt`` for the heading increment, so the
            # twist was divided by the last turn instead of the step length.
            step = np.broadcast_to(np.asarray(dt, dtype=float), (k,))
            with np.errstate(divide="ignore", invalid="ignore"):
                twist[1:, 0] = np.where(step > 0, d_s / step, 0.0)
                twist[1:, 1] = np.where(step > 0, d_th / step, 0.0)
        if ticks is None:
            ticks = np.zeros((k + 1, 2), dtype=np.int64)
        return OdometryTrack(poses=poses, covariance=cov, twist=twist, ticks=ticks)
