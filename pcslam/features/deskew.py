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

from pcslam.geometry.se2 import arc, compose, inverse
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
