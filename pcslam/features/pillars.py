"""Round pillars from a 2D scan, as point landmarks (range and bearing to the centre).

The scan is cut into clusters where neighbouring readings jump apart; each cluster small
enough to be a pillar gets a circle fit (the algebraic Kasa fit, refined by Gauss-Newton on
the geometric distances). A cluster is a pillar when the circle explains it to the range
noise, clearly better than one straight line or a corner (two lines) does, has a radius in
bounds, and bulges toward the sensor. The centre's covariance is the first-order
propagation of the range noise through the Gauss-Newton fit, inflated by the residuals'
reduced chi-square when that exceeds 1.
"""

from __future__ import annotations

import math

import numpy as np

from pcslam.config import FeatureExtractionConfig
from pcslam.features.landmarks import PointObservation
from pcslam.features.ransac import fit_line, scan_readings
from pcslam.types import Scan

__all__ = ["PillarDetector", "detect_pillars", "fit_circle"]


def fit_circle(
    x: np.ndarray, y: np.ndarray, iterations: int = 8, max_radius: float = math.inf
) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Least-squares circle through points: Kasa's algebraic fit, then Gauss-Newton.

    Parameters
    ----------
    x, y : (n,) float, m — ``n >= 3``.
    iterations : int — most Gauss-Newton steps (it converges in 2-4 on an arc).
    max_radius : float, m — give up (return None) when the algebraic radius exceeds this:
        a near-straight cluster is no pillar, and refining it is wasted time.

    Returns
    -------
    centre : (2,) float, m
    radius : float, m
    residuals : (n,) float, m — signed distances ``|p - c| - radius``.
    None when no circle is defined (collinear points) or it is beyond ``max_radius``.
    """
    xm, ym = x.mean(), y.mean()
    u, v = x - xm, y - ym
    # Kasa: u^2 + v^2 = 2 a u + 2 b v + c, linear in (a, b, c); centred for conditioning.
    a_mat = np.column_stack([2.0 * u, 2.0 * v, np.ones_like(u)])
    try:
        sol = np.linalg.solve(a_mat.T @ a_mat, a_mat.T @ (u * u + v * v))
    except np.linalg.LinAlgError:
        return None
    c = sol[:2]
    r2 = sol[2] + c @ c
    if not np.isfinite(r2) or r2 <= 0 or r2 > max_radius * max_radius:
        return None
    radius = math.sqrt(r2)
    jac = np.empty((u.size, 3))
    jac[:, 2] = -1.0
    for _ in range(iterations):
        du, dv = u - c[0], v - c[1]
        dist = np.hypot(du, dv)
        if dist.min() < 1e-9:
            return None
        jac[:, 0] = -du / dist
        jac[:, 1] = -dv / dist
        try:
            step = np.linalg.solve(jac.T @ jac, jac.T @ (radius - dist))
        except np.linalg.LinAlgError:
            return None
        c = c + step[:2]
        radius += step[2]
        # 10 micrometres: far below the range noise; a tighter stop only adds steps.
        if abs(step).max() < 1e-5 or not 0.0 < radius < 2.0 * max_radius:
            break
    if not (np.isfinite(radius) and 0 < radius <= max_radius):
        return None
    res = np.hypot(u - c[0], v - c[1]) - radius
    return c + np.array([xm, ym]), float(radius), res


def _line_rss(x: np.ndarray, y: np.ndarray) -> float:
    """Sum of squared orthogonal residuals of the TLS line, m^2."""
    rho, alpha = fit_line(x, y)
    d = x * math.cos(alpha) + y * math.sin(alpha) - rho
    return float(d @ d)


def _prefix_rss(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(n,) float, m^2 — TLS line RSS of the first ``k + 1`` points, for every ``k``.

    The RSS of an orthogonal fit is the small eigenvalue of the scatter matrix, which
    running sums give for all prefixes at once.
    """
    k = np.arange(1, x.size + 1)
    sx, sy = np.cumsum(x), np.cumsum(y)
    sxx = np.cumsum(x * x) - sx * sx / k
    syy = np.cumsum(y * y) - sy * sy / k
    sxy = np.cumsum(x * y) - sx * sy / k
    half = 0.5 * (sxx + syy)
    return np.maximum(half - np.sqrt(0.25 * (sxx - syy) ** 2 + sxy * sxy), 0.0)


def _corner_rss(x: np.ndarray, y: np.ndarray) -> float:
    """Sum of squared residuals of the best two-line (corner) fit, m^2.

    Each arm gets its own line, split between every pair of neighbouring readings with at
    least 3 readings an arm.
    """
    n = x.size
    if n < 6:
        return math.inf
    # Centring first keeps the running sums' cancellation harmless.
    x, y = x - x.mean(), y - y.mean()
    head = _prefix_rss(x, y)  # head[k - 1]: first k points
    tail = _prefix_rss(x[::-1], y[::-1])  # tail[j - 1]: last j points
    k = np.arange(3, n - 2)
    return float(np.min(head[k - 1] + tail[n - k - 1]))


def detect_pillars(
    scan: Scan,
    *,
    radius_min: float,
    radius_max: float,
    range_sigma: tuple[float, float],
    min_points: int,
    max_rms: float,
    cluster_gap: float,
    max_range: float,
    evidence: float = 16.0,
) -> list[PointObservation]:
    """Find round pillars in a 2D scan (the settings are ``experimental.features``':
    :class:`PillarDetector` passes them).

    Parameters
    ----------
    scan : Scan — invalid readings are skipped (a dropout does not split a cluster).
    radius_min, radius_max : float, m — accepted pillar radii.
    range_sigma : (2,) float — range noise ``sigma = s0 + s1 * r`` (m, m per m).
    min_points : int — fewest readings on an arc.
    max_rms : float — largest RMS circle residual, in units of the cluster's mean sigma.
    cluster_gap : float, m — neighbouring readings farther apart start a new cluster (the
        threshold grows with the beam spacing at the range, so far walls stay whole).
    max_range : float, m — ignore readings beyond.
    evidence : float — the circle's chi-square (residuals over range variance) must be this
        much below both the best line's and the best corner's (two lines): a significance
        test that, unlike an RMS ratio, does not fail small arcs whose noise is comparable
        to their sagitta.

    Returns
    -------
    list of PointObservation — centre range and bearing in the sensor frame, with their
    (2, 2) covariance, fitted radius and readings used.
    """
    _, r, theta = scan_readings(scan, max_range)
    if r.size < min_points:
        return []
    x, y = r * np.cos(theta), r * np.sin(theta)
    sigma = range_sigma[0] + range_sigma[1] * r
    step = np.hypot(np.diff(x), np.diff(y))
    # Several beam spacings at that range, so a wall at grazing incidence breaks less.
    gap = np.maximum(cluster_gap, 3.0 * abs(scan.angle_increment) * r[1:])
    cuts = np.flatnonzero(step > gap) + 1
    starts = np.r_[0, cuts]
    stops = np.r_[cuts, r.size]
    out: list[PointObservation] = []
    for a, b in zip(starts, stops, strict=True):
        if b - a < min_points:
            continue
        # A pillar's visible arc is at most its diameter across.
        if math.hypot(x[b - 1] - x[a], y[b - 1] - y[a]) > 2.0 * radius_max * 1.1:
            continue
        obs = _pillar(
            x[a:b], y[a:b], r[a:b], theta[a:b], sigma[a:b],
            radius_min=radius_min, radius_max=radius_max, max_rms=max_rms,
            evidence=evidence,
        )  # fmt: skip
        if obs is not None:
            out.append(obs)
    return out


def _pillar(
    x: np.ndarray,
    y: np.ndarray,
    r: np.ndarray,
    theta: np.ndarray,
    sigma: np.ndarray,
    *,
    radius_min: float,
    radius_max: float,
    max_rms: float,
    evidence: float,
) -> PointObservation | None:
    var = float(np.mean(sigma * sigma))
    line_rss = _line_rss(x, y)
    # A wall piece: the circle could not beat the line by the evidence margin even with a
    # perfect fit, so skip the (costlier) circle fit.
    if line_rss < evidence * var:
        return None
    fit = fit_circle(x, y, max_radius=2.0 * radius_max)
    if fit is None:
        return None
    centre, radius, res = fit
    if not radius_min <= radius <= radius_max:
        return None
    n = x.size
    rss = float(res @ res)
    if rss > n * (max_rms * max_rms) * var:
        return None
    # A straight wall or a box corner can pass the RMS test when short; the circle must
    # explain the cluster significantly better than either.
    if line_rss - rss < evidence * var:
        return None
    if n >= 6 and _corner_rss(x, y) - rss < evidence * var:
        return None
    cr = float(np.hypot(*centre))
    # Convex toward the sensor: every reading is on the near side of the centre, i.e. the
    # outward normal (p - c) points back at the sensor.
    ux, uy = x - centre[0], y - centre[1]
    dist = np.hypot(ux, uy)
    ux, uy = ux / dist, uy / dist
    bx, by = np.cos(theta), np.sin(theta)
    facing = ux * bx + uy * by  # cos of the angle between beam and outward normal
    if cr <= np.mean(r) or np.median(facing) > -0.2:
        return None
    cov_c = _centre_covariance(ux, uy, facing, sigma, res)
    g = np.array([[centre[0] / cr, centre[1] / cr], [-centre[1] / cr**2, centre[0] / cr**2]])
    cov = g @ cov_c @ g.T
    bearing = math.atan2(centre[1], centre[0])
    return PointObservation(cr, bearing, 0.5 * (cov + cov.T), radius, n)


def _centre_covariance(
    ux: np.ndarray, uy: np.ndarray, facing: np.ndarray, sigma: np.ndarray, res: np.ndarray
) -> np.ndarray:
    """(2, 2) covariance of the circle centre from the Gauss-Newton normal matrix.

    The fit is unweighted, so the sandwich ``N^-1 J^T S J N^-1`` (``N = J^T J``) propagates
    each reading's range variance projected on the circle's normal, ``(sigma cos)^2``.
    """
    n = ux.size
    jac = np.column_stack([-ux, -uy, -np.ones_like(ux)])
    var = (sigma * facing) ** 2
    ninv = np.linalg.inv(jac.T @ jac)
    cov = ninv @ (jac.T * var) @ jac @ ninv
    if n > 3:
        chi2 = (res @ res) / max(var.sum(), 1e-30) * n / (n - 3)
        cov *= max(1.0, chi2)
    return cov[:2, :2]


class PillarDetector:
    """Round-pillar detection with a configuration's settings (``experimental.features``:
    its ``pillars``, ``max_range`` and ``range_sigma``); see :func:`detect_pillars`."""

    def __init__(self, cfg: FeatureExtractionConfig) -> None:
        pillars = cfg.pillars
        self.params = dict(
            radius_min=pillars.radius_min,
            radius_max=pillars.radius_max,
            range_sigma=cfg.range_sigma,
            min_points=pillars.min_points,
            max_rms=pillars.max_rms,
            cluster_gap=pillars.cluster_gap,
            max_range=cfg.max_range,
        )

    def detect(self, scan: Scan) -> list[PointObservation]:
        """Pillars of one scan; see :func:`detect_pillars`."""
        return detect_pillars(scan, **self.params)
