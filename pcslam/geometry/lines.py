"""2D lines in Hessian normal form ``(rho, alpha)``: ``p · (cos alpha, sin alpha) = rho``,
``rho >= 0``, ``alpha`` in (-pi, pi]. numpy only."""

from __future__ import annotations

import numpy as np

from pcslam.geometry.se2 import wrap_angle


def canonical_line(rho: float, alpha: float) -> tuple[float, float]:
    """The same line with ``rho >= 0`` and ``alpha`` wrapped."""
    if rho < 0:
        rho, alpha = -rho, alpha + np.pi
    return float(rho), float(wrap_angle(alpha))


def line_from_points(p: np.ndarray, q: np.ndarray) -> tuple[float, float]:
    """The line through two distinct points ``p``, ``q`` (each ``(2,)``, m)."""
    d = np.asarray(q, dtype=float) - np.asarray(p, dtype=float)
    n = np.array([-d[1], d[0]]) / np.hypot(d[0], d[1])
    return canonical_line(float(n @ np.asarray(p, dtype=float)), float(np.arctan2(n[1], n[0])))


def line_in_frame(rho: float, alpha: float, pose: np.ndarray) -> tuple[float, float]:
    """A line given in the parent frame, expressed in the frame of ``pose`` (x, y, theta)."""
    x, y, th = (float(v) for v in pose)
    return canonical_line(rho - (x * np.cos(alpha) + y * np.sin(alpha)), alpha - th)


def line_to_parent(rho: float, alpha: float, pose: np.ndarray) -> tuple[float, float]:
    """Inverse of :func:`line_in_frame`: a line seen from ``pose``, in the parent frame."""
    x, y, th = (float(v) for v in pose)
    a = alpha + th
    return canonical_line(rho + x * np.cos(a) + y * np.sin(a), a)


def unique_lines(
    segments: np.ndarray, rho_tol: float = 0.02, alpha_tol: float = np.radians(1.0)
) -> np.ndarray:
    """Distinct infinite lines of a set of segments; collinear segments share one line.

    Parameters
    ----------
    segments : (w, 2, 2) float, m

    Returns
    -------
    (l, 2) float — ``(rho, alpha)`` per distinct line, in the order first met.
    """
    lines: list[tuple[float, float]] = []
    for p, q in np.asarray(segments, dtype=float).reshape(-1, 2, 2):
        if np.hypot(*(q - p)) < 1e-9:
            continue
        rho, alpha = line_from_points(p, q)
        if not any(
            abs(rho - r) < rho_tol and abs(wrap_angle(alpha - a)) < alpha_tol for r, a in lines
        ):
            lines.append((rho, alpha))
    return np.array(lines, dtype=float).reshape(-1, 2)
