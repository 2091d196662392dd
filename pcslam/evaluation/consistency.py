"""Filter consistency: normalised estimation error squared (NEES) and its chi-square band."""

from __future__ import annotations

import math

import numpy as np
from scipy.stats import chi2

from pcslam.geometry.se2 import wrap_angle


def nees(truth: np.ndarray, estimate: np.ndarray, cov: np.ndarray, dims=None) -> np.ndarray:
    """NEES of planar poses: ``eᵀ P⁻¹ e`` per step, heading error wrapped.

    Parameters
    ----------
    truth, estimate : (k, 3) float
    cov : (k, 3, 3) float — the estimate's covariance.
    dims : sequence of int, optional — the pose components to score (e.g. ``[0, 1]``
        for the position, ``[2]`` for the heading, with their marginal covariance);
        all three by default.

    Returns
    -------
    (k,) float
    """
    e = np.asarray(estimate, dtype=float) - np.asarray(truth, dtype=float)
    e[:, 2] = wrap_angle(e[:, 2])
    cov = np.asarray(cov, dtype=float)
    if dims is not None:
        idx = list(dims)
        e, cov = e[:, idx], cov[:, idx][:, :, idx]
    sol = np.linalg.solve(cov, e[:, :, None])[:, :, 0]
    return np.einsum("ij,ij->i", e, sol)


def track_errors(truth: np.ndarray, estimate: np.ndarray) -> np.ndarray:
    """The pose error in the true robot frame: along the track (its x, the direction of
    travel), across it, and the heading (wrapped).

    Parameters
    ----------
    truth, estimate : (k, 3) float

    Returns
    -------
    (k, 3) float — along (m), across (m), heading (rad), each signed (estimate − truth).
    """
    truth = np.asarray(truth, dtype=float)
    estimate = np.asarray(estimate, dtype=float)
    ex, ey = (estimate[:, :2] - truth[:, :2]).T
    c, s = np.cos(truth[:, 2]), np.sin(truth[:, 2])
    heading = wrap_angle(estimate[:, 2] - truth[:, 2])
    return np.stack([c * ex + s * ey, c * ey - s * ex, heading], axis=-1)


def nees_track(truth: np.ndarray, estimate: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """The position's NEES per axis of the true robot frame: along the track (its x, the
    direction of travel) and across it, each error² over its own marginal variance.

    The position's 2-DoF NEES can sit in its band while one axis is over-confident and the
    other under-confident; these two show the shape.

    Parameters
    ----------
    truth, estimate : (k, 3) float
    cov : (k, 3, 3) float — the estimate's covariance (its position block is used).

    Returns
    -------
    (k, 2) float — along, across; each chi-square with 1 DoF for a consistent filter.
    """
    truth = np.asarray(truth, dtype=float)
    err = track_errors(truth, estimate)
    cov = np.asarray(cov, dtype=float)
    pxx, pxy, pyy = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
    c, s = np.cos(truth[:, 2]), np.sin(truth[:, 2])
    along = err[:, 0] ** 2 / (c * c * pxx + 2 * c * s * pxy + s * s * pyy)
    across = err[:, 1] ** 2 / (s * s * pxx - 2 * c * s * pxy + c * c * pyy)
    return np.stack([along, across], axis=-1)


def common_share(errors: np.ndarray) -> tuple[float, float, float]:
    """How much of Monte-Carlo runs' error they all share, step by step.

    Runs of one route and world with independent noise have errors whose mean over the
    runs shrinks as ``1 / runs`` of their mean square; an error every run makes at the
    same place (a bias of the measurements there) does not average out, and keeps the
    average NEES out of its band there whatever the noise is set to.

    Parameters
    ----------
    errors : (runs, k) float — one signed error per run and step (e.g. a column of
        :func:`track_errors`).

    Returns
    -------
    rms, common_rms, share : the errors' rms, the rms over the steps of their mean over
        the runs, and ``common_rms² / rms²`` (about ``1 / runs`` when independent).
    """
    errors = np.asarray(errors, dtype=float)
    ms = float(np.mean(errors**2))
    common = float(np.mean(errors.mean(axis=0) ** 2))
    return math.sqrt(ms), math.sqrt(common), common / ms if ms > 0 else float("nan")


def chi2_band(dof: int, runs: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided band for the NEES averaged over ``runs`` Monte-Carlo runs.

    ``runs * mean NEES`` is chi-square with ``runs * dof`` degrees of freedom, so the band
    of the average is that quantile pair divided by ``runs`` (Bar-Shalom).
    """
    lo = (1 - confidence) / 2
    return (
        float(chi2.ppf(lo, runs * dof) / runs),
        float(chi2.ppf(1 - lo, runs * dof) / runs),
    )


def nees_fraction_inside(
    nees_runs: np.ndarray, dof: int = 3, confidence: float = 0.95
) -> tuple[float, tuple[float, float]]:
    """Share of steps whose NEES averaged over runs lies inside the chi-square band.

    Parameters
    ----------
    nees_runs : (runs, k) float — NEES per run and step.

    Returns
    -------
    fraction inside, and the band ``(low, high)``.
    """
    nees_runs = np.atleast_2d(nees_runs)
    avg = nees_runs.mean(axis=0)
    lo, hi = chi2_band(dof, nees_runs.shape[0], confidence)
    return float(np.mean((avg >= lo) & (avg <= hi))), (lo, hi)
