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
with a prior at zero (``PRIOR_SIGMA``), so a young calibration changes nothing. No ground
truth is used.
"""

from __future__ import annotations

import numpy as np

from pcslam.geometry.se2 import wrap_scalar

__all__ = ["WheelCalibration"]

#: Prior standard deviations of (scale, turn, bias): 5 %, 5 %, 0.05 rad/m (~3 deg/m).
PRIOR_SIGMA = np.array([0.05, 0.05, 0.05])
#: Increments summed before they enter the estimate (see :meth:`WheelCalibration.update`).
WINDOW = 20


class WheelCalibration:
    """Weighted least-squares estimate of the wheels' ``(scale, turn, bias)``.

    Attributes
    ----------
    info : (3, 3) float — the information (normal matrix) accumulated, prior included.
    vector : (3,) float — the information vector.
    params : (3,) float — the current ``(scale, turn, bias)`` (-, -, rad/m), solved
        again each time a window enters (not at every step).
    steps : int — increments used (whole windows).
    """

    def __init__(self) -> None:
        self.info = np.diag(1.0 / PRIOR_SIGMA**2)
        self.vector = np.zeros(3)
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

    def correct(self, u) -> np.ndarray:
        """A wheel increment ``(dx, dy, dtheta)`` with the estimated biases removed."""
        u = np.asarray(u, dtype=float).reshape(3)
        scale, turn, bias = self.params
        xy = u[:2] / (1.0 + scale)
        theta = (u[2] - bias * xy[0]) / (1.0 + turn)
        return np.array([xy[0], xy[1], theta])

    def update(self, wheel, wheel_cov, scan, scan_cov) -> None:
        """Add one increment measured by both: the raw (uncorrected) wheel increment and
        its covariance, the scan matcher's increment and its covariance (the same frame,
        (3,) and (3, 3) each).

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
        self.info += np.outer(h_x, h_x) / var_x + np.outer(h_t, h_t) / var_t
        self.vector += h_x * r_x / var_x + h_t * r_t / var_t
        self.params = np.linalg.solve(self.info, self.vector)
        self.steps += self._count
        self._window[:] = 0.0
        self._count = 0
