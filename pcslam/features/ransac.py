"""Wall lines from a 2D scan: the RANSAC of the EKF-SLAM tutorial (Riisgaard & Blas).

While unassociated readings remain, there are more of them than the consensus ``C`` and
fewer than ``N`` trials have run: pick a random unassociated reading, sample ``S`` readings
within ``D`` degrees of it, fit a least-squares line, count the unassociated readings within
``X`` metres of it; above the consensus, refit on all of them, keep the line and remove its
readings. Trials run in small vectorised batches on the same set of unassociated readings;
of a batch the trial with the largest consensus wins (so long walls come out first and a
seed straddling a corner rarely does), and the whole batch counts against ``N``.

A kept line's readings are split at gaps wider than ``max_gap``; each piece with enough
readings and length is its own :class:`LineObservation` (two collinear walls on either side
of a door are two observations of the same line). With ``end_trim`` a piece is fitted
without the readings near its two ends, where a door jamb's or a corner's other face
lies within ``X`` of the line, all on one side of it.

Line fits are weighted total least squares (orthogonal regression) with each reading's
range noise ``sigma = s0 + s1 * r``; the ``(rho, alpha)`` covariance is the first-order
propagation of those range variances through the fit (the normal equations' implicit
function), inflated by the residuals' chi-square when the wall is rougher than the noise,
and by their lag-1 correlation when its bumps span many readings (rock: they do not
average out).
"""

from __future__ import annotations

import math

import numpy as np

from pcslam.config import FeatureExtractionConfig
from pcslam.features.landmarks import LineObservation
from pcslam.geometry import wrap_scalar
from pcslam.types import Scan

__all__ = [
    "LineExtractor",
    "extract_lines",
    "fit_line",
    "line_covariance",
    "scaled_consensus",
    "scan_readings",
]


def scan_readings(
    scan: Scan, max_range: float | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The usable readings of a scan, in beam order.

    Parameters
    ----------
    scan : Scan
    max_range : float, m, optional — drop readings beyond (in addition to ``range_max``).

    Returns
    -------
    index : (k,) int — beam indices of the usable readings (increasing).
    ranges : (k,) float, m
    bearings : (k,) float, rad
    """
    r = np.asarray(scan.ranges, dtype=float)
    # NaN and +-inf fail isfinite; comparisons with NaN are False, so the mask is safe.
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(r) & (r >= scan.range_min) & (r <= scan.range_max)
        if max_range is not None:
            ok &= r <= max_range
    index = np.flatnonzero(ok)
    return index, r[index], scan.angles[index]


def fit_line(
    x: np.ndarray,
    y: np.ndarray,
    w: np.ndarray | None = None,
    *,
    range_var: np.ndarray | None = None,
) -> tuple[float, float]:
    """Weighted total-least-squares line through points.

    Plain TLS treats each point's noise as round, but a scanner's noise lies along its
    ray. Seen at oblique incidence from one side, the rays' noise adds a skewed scatter
    that tilts the fit, always the same way for the same view: about a sixth of the
    fit's own standard deviation for the wall 1 m away seen from 0.5 m to 4 m beside
    the sensor (``tests/test_features.py``). One scan does not notice; a landmark
    updated from hundreds of scans of the same view does. ``range_var`` takes that
    scatter's expectation out of the moments before the fit (its first-order noise,
    and so :func:`line_covariance`, are unchanged).

    Parameters
    ----------
    x, y : (n,) float, m — point coordinates, ``n >= 2``.
    w : (n,) float, optional — weights (``1 / sigma^2``); equal weights by default.
    range_var : (n,) float, m^2, optional — variance of each point's noise along its ray
        from the origin (a scanner's points in its own frame). None: round noise.

    Returns
    -------
    rho : float, m, ``>= 0``
    alpha : float, rad, in (-pi, pi] — the line ``x cos(alpha) + y sin(alpha) = rho``
        minimising the weighted sum of squared orthogonal distances.
    """
    if w is None:
        w = np.ones_like(x)
    # Raw weighted moments in few calls (this runs for every kept line); centring them
    # afterwards is accurate to ~1e-12 m^2 for scan-sized coordinates.
    wx, wy = w * x, w * y
    sw, sx, sy = w.sum(), wx.sum(), wy.sum()
    xm, ym = sx / sw, sy / sw
    sxx = wx @ x - sx * xm
    syy = wy @ y - sy * ym
    sxy = wx @ y - sx * ym
    if range_var is not None:
        # E[centred weighted scatter] = true scatter + sum w C - sum w^2 C / sum w, with
        # C = var * u u^T for the unit ray u of each point.
        k = w * range_var * (1.0 - w / sw) / np.maximum(x * x + y * y, 1e-300)
        sxx -= k @ (x * x)
        syy -= k @ (y * y)
        sxy -= k @ (x * y)
    alpha = 0.5 * math.atan2(-2.0 * sxy, syy - sxx)
    rho = xm * math.cos(alpha) + ym * math.sin(alpha)
    if rho < 0.0:
        rho, alpha = -rho, alpha + math.pi
    return float(rho), wrap_scalar(alpha)


def line_covariance(
    ranges: np.ndarray,
    bearings: np.ndarray,
    sigma: np.ndarray,
    rho: float,
    alpha: float,
    *,
    inflate: bool = True,
) -> np.ndarray:
    """Covariance of a weighted TLS line fit from the range noise of its readings.

    The fit (weights ``1 / sigma^2``) solves ``g(rho, alpha; r) = 0`` (its normal
    equations); to first order ``d(rho, alpha) = -H^-1 (dg/dr) dr`` with ``H`` the Hessian
    of the weighted squared residuals, so ``cov = H^-1 B diag(sigma^2) B^T H^-1`` with
    ``B = dg/dr``. This is exact to first order for any geometry, including readings seen
    at grazing incidence, where a range error moves a point mostly along the line.

    Parameters
    ----------
    ranges, bearings : (n,) float, m and rad — the readings of the fit.
    sigma : (n,) float, m — range noise standard deviation of each reading.
    rho, alpha : float — the fitted line.
    inflate : bool — scale by the residuals' reduced chi-square when above 1, so a wall
        rougher than the range noise (rock, clutter) gets an honest, larger covariance;
        and by ``(1 + r1) / (1 - r1)`` when the residuals' lag-1 autocorrelation ``r1``
        (readings in bearing order) is above ``3 / sqrt(n)``: a wall's bumps span many
        readings, so they do not average out as independent noise would (the variance
        of a mean of AR(1) residuals). Range noise alone leaves ``r1`` near 0.

    Returns
    -------
    (2, 2) float — covariance over ``(rho, alpha)``.
    """
    n = ranges.size
    var = sigma * sigma
    w = 1.0 / var
    delta = bearings - alpha
    cd, sd = np.cos(delta), np.sin(delta)
    d = ranges * cd - rho  # signed orthogonal residual
    t = ranges * sd  # coordinate along the line
    h00, h01, h11 = w.sum(), -(w @ t), w @ (t * t - d * (d + rho))
    b = np.stack([-w * cd, w * (cd * t + d * sd)])  # (2, n): dg/dr
    m = (b * var) @ b.T
    det = h00 * h11 - h01 * h01
    hinv = np.array([[h11, -h01], [-h01, h00]]) / det
    cov = hinv @ m @ hinv
    if inflate and n > 2:
        # Expected orthogonal variance of a reading is (sigma cos delta)^2; summing before
        # dividing keeps grazing readings (cos delta ~ 0) from dominating the ratio.
        expected = var @ (cd * cd)
        chi2 = (d @ d) / max(expected, 1e-30) * n / (n - 2)
        cov *= max(1.0, chi2)
        if n > 9:
            e = d - d.mean()
            r1 = float(e[1:] @ e[:-1]) / max(float(e @ e), 1e-300)
            if 3.0 / math.sqrt(n) < r1 < 1.0:
                cov *= (1.0 + r1) / (1.0 - r1)
    return 0.5 * (cov + cov.T)


def _batch_fit(xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unweighted TLS lines through each row of ``(b, s)`` samples: ``(cos, sin, rho)``."""
    k = xs.shape[1]
    xm, ym = xs.sum(axis=1) / k, ys.sum(axis=1) / k
    dx, dy = xs - xm[:, None], ys - ym[:, None]
    sxx, syy, sxy = (dx * dx).sum(1), (dy * dy).sum(1), (dx * dy).sum(1)
    alpha = 0.5 * np.arctan2(-2.0 * sxy, syy - sxx)
    c, s = np.cos(alpha), np.sin(alpha)
    return c, s, xm * c + ym * s


def extract_lines(
    scan: Scan,
    *,
    rng: np.random.Generator,
    trials: int,
    samples: int,
    window_deg: float,
    tolerance: float,
    consensus: int,
    max_gap: float,
    min_length: float,
    max_range: float,
    range_sigma: tuple[float, float],
    batch: int,
    confidence: float,
    consensus_resolution_deg: float | None,
    end_trim: float,
    unbiased: bool,
    tolerance_sigmas: float,
) -> list[LineObservation]:
    """Extract wall lines from a 2D scan with the tutorial's RANSAC (the settings are
    ``experimental.features.lines``': :class:`LineExtractor` passes them).

    Parameters
    ----------
    scan : Scan — one sweep; invalid readings (``+-inf``, NaN, outside the range limits)
        and readings beyond ``max_range`` are ignored.
    rng : numpy Generator — every random draw; same generator state, same lines.
    trials : int — N, the most trials per scan.
    samples : int — S, readings sampled around a seed (the seed included).
    window_deg : float, deg — D, sampling window either side of the seed's bearing.
    tolerance : float, m — X, orthogonal distance that counts a reading on a line.
    consensus : int — C, a line needs more readings than this (and each piece at least as
        many).
    max_gap : float, m — split a line's readings where neighbours are farther apart.
    min_length : float, m — shortest piece kept.
    max_range : float, m — ignore readings beyond.
    range_sigma : (2,) float — range noise ``sigma = s0 + s1 * r`` (m, m per m).
    batch : int — trials drawn and scored together (vectorised); the best one is kept.
    confidence : float — stop before ``N`` trials once the failures since the last line
        make it this unlikely that a line of ``C`` readings is still hidden among the
        unassociated ones (adaptive RANSAC termination, assuming a seed on such a line
        yields its consensus half the time). Readings of clutter then cost a few batches,
        not all ``N`` trials; ``1.0`` gives the classic fixed budget.
    consensus_resolution_deg : float, deg, optional — the beam spacing ``consensus`` is
        meant for. A scan with another spacing needs ``consensus * this / spacing``
        readings instead (the same arc of wall), but never fewer than ``2 * samples``:
        a 0.5 deg scanner sees a wall with half the readings of a 0.25 deg one. None:
        ``consensus`` readings whatever the scan.
    end_trim : float, m — a piece is fitted without its readings this close (along the
        line) to its two ends. Where a wall ends at a door jamb or a corner, the first
        centimetres of the other face lie within ``tolerance`` of the line, all behind
        it (or before it) at one end, and pull the fit off; its end points and reading
        count stay the whole piece's. 0: fit every reading.
    unbiased : bool — take the fits' two second-order biases out of each piece. Its
        noise lies along the rays (``range_var`` of :func:`fit_line`), so plain TLS
        tilts a wall seen obliquely from one side; and a line pivoting about its
        centroid by a random ``d alpha`` has ``rho (1 - var_alpha / 2)`` on average
        (``rho`` is biased towards the sensor: 0.2 mm, 0.06 sigma, for 2 m of wall
        15 m ahead), which ``rho (1 + var_alpha / 2)`` undoes.
    tolerance_sigmas : float — a reading counts on a line within ``max(tolerance,
        tolerance_sigmas * sigma)`` of it (0: ``tolerance`` alone). Where the range
        noise nears ``tolerance`` (1.9 cm at 18 m against 3 cm), the readings kept are
        those within 1.6 sigma of a hypothesis line that is itself noisy, and the refit
        leans towards it: far walls then vary more than their covariance says.

    Returns
    -------
    list of LineObservation — in the sensor frame, in the order found.
    """
    consensus = scaled_consensus(consensus, scan, consensus_resolution_deg, samples)
    index, r, theta = scan_readings(scan, max_range)
    m = r.size
    if m <= consensus or m < max(samples, 2):
        return []
    x, y = r * np.cos(theta), r * np.sin(theta)
    sigma = range_sigma[0] + range_sigma[1] * r
    weight = 1.0 / (sigma * sigma)
    tol = np.maximum(tolerance, tolerance_sigmas * sigma)  # per reading
    window = math.radians(window_deg)
    free = np.ones(m, dtype=bool)
    lines: list[LineObservation] = []
    done = 0
    failed = 0  # trials since the last kept line
    log_miss = math.log1p(-confidence) if confidence < 1.0 else -math.inf
    while done < trials:
        fidx = np.flatnonzero(free)
        nf = fidx.size
        if nf <= consensus or nf < samples:
            break
        if failed and failed * math.log1p(-0.5 * (consensus + 1) / nf) < log_miss:
            break
        b = min(batch, trials - done)
        done += b
        failed += b
        trial = _best_of_batch(rng, x, y, theta, tol, fidx, b, samples, window)
        if trial is None or trial[1] <= consensus:
            continue
        failed = 0
        core = _claim(fidx[trial[0]], fidx, x, y, tol, sigma, weight, free)
        lines.extend(
            _pieces(
                core, x, y, r, theta, sigma, weight,
                consensus=consensus, max_gap=max_gap, min_length=min_length,
                end_trim=end_trim, unbiased=unbiased,
            )
        )  # fmt: skip
    return lines


def _best_of_batch(rng, x, y, theta, tol, fidx, b, samples, window):
    """``b`` trials on the free readings ``fidx``: the inlier mask (over ``fidx``) and
    vote count of the trial with the most votes, or None when no trial's window holds
    ``samples`` readings."""
    nf = fidx.size
    th_f = theta[fidx]
    seeds = rng.integers(nf, size=b)
    lo = np.searchsorted(th_f, th_f[seeds] - window, side="left")
    hi = np.searchsorted(th_f, th_f[seeds] + window, side="right")
    count = hi - lo
    wmax = int(count.max())
    if wmax < samples:
        return None
    # S distinct readings per trial from its window: the S smallest of random keys,
    # with keys beyond the window's end pushed out of reach.
    keys = rng.random((b, wmax))
    keys[np.arange(wmax)[None, :] >= count[:, None]] = 2.0
    pick = np.argpartition(keys, samples - 1, axis=1)[:, :samples]
    pos = fidx[np.minimum(lo[:, None] + pick, nf - 1)]
    c, s, rho = _batch_fit(x[pos], y[pos])
    fx, fy = x[fidx], y[fidx]
    inl = np.abs(fx[None, :] * c[:, None] + fy[None, :] * s[:, None] - rho[:, None])
    inl = inl <= tol[fidx][None, :]
    votes = inl.sum(axis=1)
    votes[count < samples] = 0
    best = int(np.argmax(votes))
    return inl[best], votes[best]


def _claim(members, fidx, x, y, tol, sigma, weight, free) -> np.ndarray:
    """Refit a winning trial's ``members``, take the free readings ``fidx`` on the refit
    line out of ``free``, and return those to fit its pieces on."""
    rho1, alpha1 = fit_line(x[members], y[members], weight[members])
    fx, fy = x[fidx], y[fidx]
    res = np.abs(fx * math.cos(alpha1) + fy * math.sin(alpha1) - rho1)
    on = res <= tol[fidx]
    members = fidx[on]
    free[members] = False
    # The pieces are fitted on the readings within 3 sigma too, where that is tighter
    # than X: a stray reading of a crossing wall then cannot tilt a piece.
    return members[res[on] <= np.minimum(tol[members], 3.0 * sigma[members])]


def scaled_consensus(
    consensus: int, scan: Scan, resolution_deg: float | None, samples: int = 2
) -> int:
    """The consensus for a scan's beam spacing; see ``consensus_resolution_deg`` of
    :func:`extract_lines`. Unchanged when the spacing is the reference one."""
    step = abs(float(scan.angle_increment))
    if resolution_deg is None or step <= 0:
        return consensus
    ratio = resolution_deg / math.degrees(step)
    if abs(ratio - 1.0) < 1e-6:
        return consensus
    return max(round(consensus * ratio), 2 * samples, 3)


def _pieces(
    core: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    r: np.ndarray,
    theta: np.ndarray,
    sigma: np.ndarray,
    weight: np.ndarray,
    *,
    consensus: int,
    max_gap: float,
    min_length: float,
    end_trim: float = 0.0,
    unbiased: bool = False,
) -> list[LineObservation]:
    """Split a line's readings (in bearing order) at gaps and fit each piece (without
    the readings within ``end_trim`` of its ends, and ``unbiased``: see
    :func:`extract_lines`)."""
    if core.size < consensus:
        return []
    # Readings of a line not through the sensor are ordered along it by bearing, so a gap
    # is a jump between neighbours in this order.
    jump = np.hypot(np.diff(x[core]), np.diff(y[core])) > max_gap
    cuts = np.flatnonzero(jump) + 1
    out = []
    for piece in np.split(core, cuts):
        if piece.size < consensus:
            continue
        px, py = x[piece], y[piece]
        var = sigma[piece] ** 2 if unbiased else None
        rho, alpha = fit_line(px, py, weight[piece], range_var=var)
        nrm = np.array([math.cos(alpha), math.sin(alpha)])
        ends = np.array([[px[0], py[0]], [px[-1], py[-1]]])
        ends = ends - (ends @ nrm - rho)[:, None] * nrm[None, :]
        if np.linalg.norm(ends[1] - ends[0]) < min_length:
            continue
        fit = piece
        if end_trim > 0.0:
            along = px * -nrm[1] + py * nrm[0]
            lo, hi = along.min() + end_trim, along.max() - end_trim
            fit = piece[(along > lo) & (along < hi)]
            if fit.size < consensus:
                fit = piece
            else:
                var = sigma[fit] ** 2 if unbiased else None
                rho, alpha = fit_line(x[fit], y[fit], weight[fit], range_var=var)
        cov = line_covariance(r[fit], theta[fit], sigma[fit], rho, alpha)
        if unbiased:
            rho *= 1.0 + 0.5 * cov[1, 1]
        out.append(LineObservation(rho, alpha, cov, ends, piece.size))
    return out


class LineExtractor:
    """RANSAC wall-line extraction with a configuration's settings
    (``experimental.features``: its ``lines``, ``max_range`` and ``range_sigma``); see
    :func:`extract_lines`."""

    def __init__(self, cfg: FeatureExtractionConfig) -> None:
        lines = cfg.lines
        self.params = dict(
            trials=lines.trials,
            samples=lines.samples,
            window_deg=lines.window_deg,
            tolerance=lines.tolerance,
            consensus=lines.consensus,
            max_gap=lines.max_gap,
            min_length=lines.min_length,
            max_range=cfg.max_range,
            range_sigma=tuple(cfg.range_sigma),
            batch=lines.batch,
            confidence=lines.confidence,
            consensus_resolution_deg=lines.consensus_resolution_deg,
            end_trim=lines.end_trim,
            unbiased=lines.unbiased,
            tolerance_sigmas=lines.tolerance_sigmas,
        )

    def extract(self, scan: Scan, rng: np.random.Generator) -> list[LineObservation]:
        """Lines of one scan; see :func:`extract_lines`."""
        return extract_lines(scan, rng=rng, **self.params)
