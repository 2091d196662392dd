"""Motion compensation of a 2D scan: every echo moved to where the sensor was at the
scan's stamp.

A sweep lasts a large part of the scan period (18.75 ms of 25 ms for a 270° scanner at
40 Hz); turning at 1 rad/s, the last beam fires from a sensor turned by 1° — far more
than the 0.02° a wall's fitted direction is good to. Lines fitted to an uncompensated scan
are therefore biased, and the filter's gate rejects them on every turn.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from pcslam.geometry.registration import scatter_lines
from pcslam.geometry.se2 import adjoint, arc, compose, inverse, wrap_angle
from pcslam.types import Scan


def deskew_by_increment(scan: Scan, u, dt: float, mount=(0.0, 0.0, 0.0)) -> Scan:
    """:func:`deskew_scan` with the constant twist of the base increment ``u`` (3,) over
    ``dt`` seconds (forward speed signed by the increment's x); the scan as it is when
    there is no increment or no time."""
    if u is None or dt <= 0:
        return scan
    v = math.copysign(math.hypot(u[0], u[1]), u[0]) / dt
    return deskew_scan(scan, v, float(u[2]) / dt, mount)


def deskew_scan(scan: Scan, v: float, w: float, mount=(0.0, 0.0, 0.0)) -> Scan:
    """The scan as if every beam had fired at ``scan.stamp``.

    The base is assumed to move with a constant twist ``(v, w)`` during the sweep (in
    practice: the latest odometry increment over its time).

    Parameters
    ----------
    scan : Scan
    v, w : float, m/s and rad/s — base velocity during the sweep.
    mount : (3,) float — the sensor's planar pose in the base frame.

    Returns
    -------
    Scan — same beams, with ``ranges`` and per-beam ``bearings`` of the compensated
    echoes (invalid beams keep their value and grid bearing).
    """
    if v == 0.0 and w == 0.0:
        return scan
    mount = np.asarray(mount, dtype=float)
    n = scan.ranges.size
    tau = scan.time_increment * np.arange(n)
    base = arc(np.zeros((n, 3)), np.full(n, v), np.full(n, w), tau)
    # Sensor at each beam's time, seen from the sensor at the stamp: M^-1 + B(tau) + M.
    sensor = compose(compose(inverse(mount), base), np.broadcast_to(mount, (n, 3)))
    r = np.asarray(scan.ranges, dtype=float)
    grid = scan.angle_min + scan.angle_increment * np.arange(n)
    ok = np.isfinite(r)
    local = np.column_stack(
        [r[ok] * np.cos(grid[ok]), r[ok] * np.sin(grid[ok]), np.zeros(ok.sum())]
    )
    moved = compose(sensor[ok], local)
    ranges = r.copy()
    bearings = grid.copy()
    ranges[ok] = np.hypot(moved[:, 0], moved[:, 1])
    bearings[ok] = np.arctan2(moved[:, 1], moved[:, 0])
    return dataclasses.replace(scan, ranges=ranges, bearings=bearings)


def _beam_index(scan: Scan, points) -> np.ndarray:
    """The grid beam nearest the bearing of each sensor-frame point ``(n, 2)`` (float);
    a point just outside the field of view belongs to the beam at its nearer end."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    n = scan.ranges.size
    half = 0.5 * (n - 1) * scan.angle_increment
    offset = wrap_angle(np.arctan2(p[:, 1], p[:, 0]) - (scan.angle_min + half)) + half
    return np.clip(np.rint(offset / scan.angle_increment), 0, n - 1)


def _timed(scan: Scan) -> bool:
    return scan.time_increment > 0 and scan.angle_increment != 0 and scan.ranges.size > 0


def beam_times(scan: Scan, points) -> np.ndarray:
    """Time after ``scan.stamp`` at which the beam towards each sensor-frame point fired,
    ``(n,)`` s (the nearest beam of the grid; 0 for a scan without beam timing).

    Parameters
    ----------
    scan : Scan — gives the grid (``angle_min``, ``angle_increment``) and
        ``time_increment``.
    points : (n, 2) float — points in the sensor frame (e.g. a segment's end points).
    """
    if not _timed(scan):
        return np.zeros(np.asarray(points, dtype=float).reshape(-1, 2).shape[0])
    return _beam_index(scan, points) * scan.time_increment


def deskew_offset_jacobian(tau: float, mount=(0.0, 0.0, 0.0)) -> np.ndarray:
    """``(3, 2)``: where a beam deskewed with a wrong base twist seems to come from.

    A beam fired ``tau`` seconds after the stamp, deskewed with the base twist ``(v, w)``
    while the base truly moved with ``(v - e_v, w - e_w)``, lands where the true sensor
    at ``S ⊕ δ`` would have seen it, ``δ ≈ J (e_v, e_w)`` (to first order, in the
    sensor's own frame at the stamp): this returns ``J``. With
    :meth:`pcslam.ekf.models.MeasurementModel.sensor_jacobian` it gives what the
    error of the deskewing twist does to an observation made from one beam's time (a
    pillar); a line spans many, see :func:`line_deskew_jacobian`. One error, shared by
    all of a scan's observations.

    Parameters
    ----------
    tau : float, s — time after the scan's stamp.
    mount : (3,) float — the sensor's planar pose in the base frame.
    """
    mx, my, mphi = (float(v) for v in mount)
    c, s = math.cos(mphi), math.sin(mphi)
    # The sensor's twist in its own frame per unit base twist (v, 0, w): linear part
    # Rot(-mphi) (v - w my, w mx), angular part w. The beam is placed tau * twist too far.
    twist = np.array([[c, c * -my + s * mx], [-s, -s * -my + c * mx], [0.0, 1.0]])
    return -float(tau) * twist


def pose_deskew_jacobian(
    scan: Scan, mount=(0.0, 0.0, 0.0), window: int = 7, max_gap: float = 0.3
) -> np.ndarray:
    """``(3, 2)``: how the base pose registered from a sweep moves per unit error of the
    twist that deskewed it, ``d(x, y, theta) / d(e_v, e_w)`` as a perturbation in the
    base's own frame (``X ⊕ δ``).

    Every beam seems to come from the sensor at ``S ⊕ J(tau) e`` (its own time,
    :func:`deskew_offset_jacobian`), which moves its point across the surface it lies
    on by ``n · dp``. A point-to-line registration takes the rigid motion that best
    explains those moves (least squares over the beams, each weighted by its range as
    the registration's voxels weigh it, the normals ``n`` from each beam's ``2 window +
    1`` neighbours): not one offset at the beams' mean time, since the walls late in
    the sweep move more than the early ones. The sensor's error is
    then the base's ``M δ M⁻¹`` (``M`` the mount). Zeros for a scan without beam timing
    or too few surfaces.

    Parameters
    ----------
    scan : Scan — the grid, its ranges (and bearings, when deskewed) and the timing.
    mount : (3,) float — the sensor's planar pose in the base frame.
    window : int — beams on each side a normal is fitted over.
    max_gap : float, m — neighbours farther from a beam's point than ``window`` times
        this do not count (another surface).
    """
    r = np.asarray(scan.ranges, dtype=float)
    n = r.size
    if not _timed(scan) or n < 2 * window + 1:
        return np.zeros((3, 2))
    ok = np.isfinite(r) & (r > 0)
    bearing = scan.angles
    pts = np.where(ok[:, None], np.column_stack([r * np.cos(bearing), r * np.sin(bearing)]), 0.0)
    # Each beam's normal: the line through its neighbours' points (a straight stretch:
    # the minor scatter under a hundredth of the major).
    offsets = np.arange(-window, window + 1)
    idx = np.clip(np.arange(n)[:, None] + offsets[None, :], 0, n - 1)
    near = ok[idx] & (np.hypot(*(pts[idx] - pts[:, None, :]).transpose(2, 0, 1)) < window * max_gap)
    _, normals, flat, _ = scatter_lines(pts[idx], 0.01, near)
    use = ok & (near.sum(axis=1) >= window + 1) & flat
    if use.sum() < 10:
        return np.zeros((3, 2))
    normal = normals[use]
    p = pts[use]
    perp = np.column_stack([-p[:, 1], p[:, 0]])  # d(R(th) p)/d th
    tau = np.arange(n)[use] * scan.time_increment
    unit = deskew_offset_jacobian(1.0, mount)  # (3, 2); the offset at tau is tau * unit
    # A point seen from S ⊕ δ moves by -(δxy + δθ perp(p)); along its normal:
    a = np.column_stack([normal, np.einsum("ij,ij->i", normal, perp)])  # (k, 3)
    moves = -tau[:, None] * (a @ unit)  # (k, 2): n · dp per unit error
    # The registration's points are voxels, as many per metre of wall near and far: a
    # beam counts by the stretch of wall it covers, its range.
    wt = np.sqrt(r[use])[:, None]
    sensor = -np.linalg.lstsq(wt * a, wt * moves, rcond=None)[0]  # the sensor's offset
    return adjoint(mount) @ sensor  # M ⊕ δ ⊖ M to first order


def line_deskew_jacobian(z, ends, scan: Scan, mount=(0.0, 0.0, 0.0)) -> np.ndarray:
    """``(2, 2)``: how a line fitted to a sweep's beams moves per unit error of the twist
    that deskewed them, ``d(rho, alpha) / d(e_v, e_w)``.

    Each beam between the line's end points is off by its own
    :func:`deskew_offset_jacobian` (its own time): the offset's component along the
    line's normal, fitted over the beams by least squares against the position along
    the line, gives the line's shift (intercept) and turn (slope). A line's beams span
    much of the sweep, so it is not one rigid offset at their mean time: turning, the
    late end moves more than the early one, which shifts rho as well.

    Parameters
    ----------
    z : (2,) float — the line ``(rho, alpha)`` in the sensor frame.
    ends : (2, 2) float — its end points in the sensor frame.
    scan : Scan — the grid and beam timing (zeros without ``time_increment``).
    mount : (3,) float — the sensor's planar pose in the base frame.
    """
    if not _timed(scan):
        return np.zeros((2, 2))
    rho, alpha = float(z[0]), float(z[1])
    lo, hi = np.sort(_beam_index(scan, ends))
    beams = np.arange(lo, hi + 1)
    ang = wrap_angle(scan.angle_min + scan.angle_increment * beams - alpha)
    keep = np.abs(ang) < 1.45  # not the beams that run along the line
    if keep.sum() >= 2:
        t = rho * np.tan(ang[keep])  # position along the line (from the normal's foot)
        tau = beams[keep] * scan.time_increment
    else:
        # Too short for the grid: its two end points.
        ends = np.asarray(ends, dtype=float).reshape(2, 2)
        t = ends @ np.array([-math.sin(alpha), math.cos(alpha)])
        tau = beam_times(scan, ends)
    unit = deskew_offset_jacobian(1.0, mount)  # (3, 2); the offset at tau is tau * unit
    normal = np.array([math.cos(alpha), math.sin(alpha)])
    # A point p seen from S ⊕ d moves by -(dx, dy) - dtheta z × p; along the normal,
    # -normal . (dx, dy) + dtheta t (normal . (z × p) = -t on the line).
    rows = tau[:, None] * (-(normal @ unit[:2])[None, :] + t[:, None] * unit[2][None, :])
    # The fitted line: shift s = d_rho - d_alpha t.
    design = np.column_stack([np.ones_like(t), -t])
    return np.linalg.lstsq(design, rows, rcond=None)[0]
