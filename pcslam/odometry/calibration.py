"""Online calibration of the wheel odometry against scan matching (numpy only).

Wheel odometry drifts systematically, not only randomly: a wheel radius a fraction too
large reads every metre a fraction long, two radii that differ turn every metre by the
same small angle, a track width off scales every turn. The filter's motion noise is
white, so it cannot represent such a bias, and where the wheels carry weight in the fused
increment (along a corridor, where scan matching is blind) the bias passes straight into
the estimate: on FR079, with odometry corrupted by 2 % of distance and 1 deg/m, the
fused online path came out 1.2 % longer than the reference over 20-scan windows.

Scan matching measures the same motion without those biases, so the biases can be
estimated from the two: with ``x`` the forward travel and ``theta`` the turn of one
increment (wheels ``w``, scan ``s``, the truth ``t``), the wheel model is

    x_w     = (1 + scale) x_t
    theta_w = (1 + turn) theta_t + bias x_t

and each scan increment gives a linear measurement of ``(scale, turn, bias)`` with the
scan's own variance along that axis (plus the wheels'): along a corridor the scan's
forward variance is large and the step says nothing about the scale, across a room it
says much. The estimate is the weighted least-squares solution over every step so far
with a prior at zero (``experimental.slam.fusion.wheel_calibration_prior``), so a young
calibration changes nothing. No ground truth is used.

With the scan matcher as a pose (``experimental.slam.fusion.model: pose``) the filter
estimates the same three numbers in its own state by default
(:class:`pcslam.slam.WheelStates`, with :func:`correct` and :func:`correct_jacobian`);
this estimate then only corrects the scan matcher's guess."""

from __future__ import annotations

import numpy as np

from pcslam.geometry.se2 import wrap_scalar

__all__ = ["WheelCalibration", "correct", "correct_jacobian"]

#: Increments summed before they enter the estimate (see :meth:`WheelCalibration.update`).
WINDOW = 20


def correct(u, params) -> np.ndarray:
    """A wheel increment ``(dx, dy, dtheta)`` with the biases ``params`` = ``(scale, turn,
    bias)`` removed: the model above inverted (``x_t = x_w / (1 + scale)``,
    ``theta_t = (theta_w - bias x_t) / (1 + turn)``). The wheels integrate an arc, whose
    side offset is ``dx tan(dtheta / 2)``, so the turn's correction moves ``dy`` with
    it: a wheel that turns 1 deg/m too far is 0.15 mm/m off to the side as well, at 40
    Hz and 0.7 m/s, which a differential drive's motion noise, without side slip, has
    no room for."""
    u = np.asarray(u, dtype=float).reshape(3)
    scale, turn, bias = np.asarray(params, dtype=float).reshape(3)
    x, y = u[:2] / (1.0 + scale)
    theta = (u[2] - bias * x) / (1.0 + turn)
    return np.array([x, y + x * (np.tan(0.5 * theta) - np.tan(0.5 * u[2])), theta])


def correct_jacobian(u, params) -> np.ndarray:
    """(3, 3) float — the Jacobian of :func:`correct` with respect to ``params``."""
    u = np.asarray(u, dtype=float).reshape(3)
    scale, turn, bias = np.asarray(params, dtype=float).reshape(3)
    a, b = 1.0 / (1.0 + scale), 1.0 / (1.0 + turn)
    x = u[0] * a
    theta = (u[2] - bias * x) * b
    d_xy = -u[:2] * a * a  # d(x, y) / d scale, before the side offset
    d_theta = np.array([-bias * d_xy[0] * b, -(u[2] - bias * x) * b * b, -x * b])
    d_y = 0.5 * x * d_theta / np.cos(0.5 * theta) ** 2
    d_y[0] += d_xy[1] + d_xy[0] * (np.tan(0.5 * theta) - np.tan(0.5 * u[2]))
    return np.array([[d_xy[0], 0.0, 0.0], d_y, d_theta])


class WheelCalibration:
    """Weighted least-squares estimate of the wheels' ``(scale, turn, bias)``, from a
    prior at zero with sigmas ``prior_sigma``
    (``experimental.slam.fusion.wheel_calibration_prior``).

    Attributes
    ----------
    info : (3, 3) float — the information (normal matrix) accumulated, prior included.
    vector : (3,) float — the information vector.
    params : (3,) float — the current ``(scale, turn, bias)`` (-, -, rad/m), solved
        again each time a window enters (not at every step).
    steps : int — increments used (whole windows).
    """

    def __init__(self, prior_sigma) -> None:
        prior = np.asarray(prior_sigma, dtype=float).reshape(3)
        if not np.all(np.isfinite(prior) & (prior > 0)):
            raise ValueError(f"prior sigmas must be finite and > 0, got {prior.tolist()}")
        self.info = np.diag(1.0 / prior**2)
        self.vector = np.zeros(3)
        # Each kind of row's (distance, heading) share of the information, of the
        # information vector, and its sum of y' W y: what misfit needs.
        self._row_info = np.zeros((2, 3, 3))
        self._row_vector = np.zeros((2, 3))
        self._row_yy = np.zeros(2)
        self.params = np.zeros(3)
        self.steps = 0
        # The window being summed: x_s, theta_s, x_w - x_s, theta_w - theta_s, and the
        # variances of the two differences.
        self._window = np.zeros(6)
        self._count = 0

    @property
    def sigma(self) -> np.ndarray:
        """(3,) float — their standard deviations."""
        return np.sqrt(np.diag(np.linalg.inv(self.info)))

    @property
    def misfit(self) -> np.ndarray:
        """(2,) float — the weighted squared residual per window at the current estimate,
        of the distance rows and of the heading rows (each one's variance of unit
        weight): near 1 where the covariances passed to :meth:`update` are the summed
        increments' real ones, below 1 where they overstate them, and :attr:`sigma` with
        them. NaN before the first window."""
        windows = self.steps // WINDOW
        if windows == 0:
            return np.full(2, np.nan)
        p = self.params
        quad = np.einsum("i,kij,j->k", p, self._row_info, p)
        return (self._row_yy - 2.0 * self._row_vector @ p + quad) / windows

    def correct(self, u) -> np.ndarray:
        """A wheel increment ``(dx, dy, dtheta)`` with the estimated biases removed."""
        return correct(u, self.params)

    def update(self, wheel, wheel_cov, scan, scan_cov) -> None:
        """Add one increment measured by both: the raw (uncorrected) wheel increment and
        its covariance, the scan matcher's increment and its covariance (the same frame,
        (3,) and (3, 3) each). Both covariances must be ones that add up over increments
        (a sum of ``WINDOW`` increments has their summed covariance): for scan matching
        the drift-rate covariance (:attr:`~pcslam.odometry.icp.IcpIncrement.cov`), not
        one increment's alone, whose errors the next increment takes back
        (``step_cov``, 43 times larger: on the office it made :attr:`sigma` of the
        distance scale five times too wide, :attr:`misfit` 0.04).

        Increments are summed over windows of ``WINDOW`` before they enter the
        estimate (the model is linear, so sums obey it too): a single scan increment's
        noise is comparable to its few centimetres of travel, and as the regressor of a
        least-squares fit it would bias the estimate towards zero; over a window the
        travel grows as ``WINDOW``, its noise as the root.
        """
        w = np.asarray(wheel, dtype=float).reshape(3)
        s = np.asarray(scan, dtype=float).reshape(3)
        qw = np.asarray(wheel_cov, dtype=float)
        qs = np.asarray(scan_cov, dtype=float)
        var = np.array([qw[0, 0] + qs[0, 0], qw[2, 2] + qs[2, 2]])
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(s)) and np.all(var > 0)):
            return
        d_theta = wrap_scalar(float(w[2] - s[2]))
        self._window += np.array([s[0], s[2], w[0] - s[0], d_theta, var[0], var[1]])
        self._count += 1
        if self._count < WINDOW:
            return
        x_s, t_s, r_x, r_t, var_x, var_t = self._window
        # x_w - x_s = scale * x_s; theta_w - theta_s = turn * theta_s + bias * x_s.
        h_x = np.array([x_s, 0.0, 0.0])
        h_t = np.array([0.0, t_s, x_s])
        for row, (h, r, var) in enumerate(((h_x, r_x, var_x), (h_t, r_t, var_t))):
            self._row_info[row] += np.outer(h, h) / var
            self._row_vector[row] += h * r / var
            self._row_yy[row] += r * r / var
            self.info += np.outer(h, h) / var
            self.vector += h * r / var
        self.params = np.linalg.solve(self.info, self.vector)
        self.steps += self._count
        self._window[:] = 0.0
        self._count = 0
