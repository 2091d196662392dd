"""Gyrodometry: a planar robot's odometry with the heading from a gyro (an IMU's yaw rate)
and the translation from the wheels, as robot_localization or a TurtleBot's driver fuse
them.

Wheels turn wrong in proportion to how much the robot turns (a track width off by 5 %
turns every corner 5 % too far) and slip in turns; a gyro measures the turn itself. Between
two wheel-odometry samples the heading increment is the gyro's integral (the trapezoid
over the gyro samples in between, the rate interpolated linearly to the ends), the
translation the wheels' increment, kept at the same angle to the step's mid heading as
the wheels had it, so it turns with the gyro's mid heading.

The gyro's white rate noise of variance ``s2`` per sample, integrated over samples
``dt`` apart, adds ``s2 * dt`` to the heading's variance per second: a random walk, kept
here as its variance accumulated since the first sample (:attr:`Gyrodometry.heading_var`),
so the variance of any increment is a difference, wherever the increment is cut. A bias
(a gyro's slow drift) is not in that model: the heading then drifts faster than the
variance says.

Where the gyro has no samples (before its first sample, after its last, or in a gap of
more than :data:`GAP_PERIODS` sample periods) the heading increment is the wheels', and
:attr:`Gyrodometry.wheel_time` counts those seconds (the filter's motion noise then keeps
the wheels' heading model for an increment that spans them).

Only numpy (and :mod:`pcslam.geometry`): arithmetic on arrays of stamps, poses and rates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pcslam.geometry.se2 import wrap_angle

__all__ = ["GAP_PERIODS", "Gyro", "Gyrodometry", "gyrodometry"]

#: A step between gyro samples longer than this many median sample periods is a gap
#: (a dropped stream, a paused driver): the rate is not interpolated across it.
GAP_PERIODS = 5.0


@dataclass(frozen=True, eq=False)
class Gyro:
    """Yaw-rate samples of a gyro, already in the robot's base frame.

    Attributes
    ----------
    ns : (m,) int64 — stamps, strictly increasing, ns.
    rate : (m,) float — yaw rate about the base frame's z, rad/s.
    var : (m,) float — the variance of each rate sample, (rad/s)^2.
    """

    ns: np.ndarray
    rate: np.ndarray
    var: np.ndarray

    @classmethod
    def of(cls, ns, rate, var) -> Gyro:
        """Samples in stamp order, one per stamp (the first of equal stamps) and finite."""
        ns = np.asarray(ns, dtype=np.int64)
        rate, var = np.asarray(rate, dtype=float), np.asarray(var, dtype=float)
        ok = np.isfinite(rate) & np.isfinite(var)
        ns, rate, var = ns[ok], rate[ok], var[ok]
        order = np.argsort(ns, kind="stable")
        ns, rate, var = ns[order], rate[order], var[order]
        keep = np.ones(ns.size, dtype=bool)
        keep[1:] = np.diff(ns) > 0
        return cls(ns[keep], rate[keep], var[keep])

    @property
    def period(self) -> float:
        """The median time between samples, s (0 with fewer than two)."""
        return float(np.median(np.diff(self.ns))) / 1e9 if self.ns.size > 1 else 0.0


@dataclass(frozen=True, eq=False)
class Gyrodometry:
    """Odometry samples with the gyro's heading.

    Attributes
    ----------
    xy : (n, 2) float, m; yaw : (n,) float, rad (wrapped) — the poses.
    rate : (n,) float, rad/s — the gyro's yaw rate at each stamp (the wheels' where the
        gyro has no samples).
    heading_var : (n,) float, rad^2 — the gyro's heading variance accumulated since the
        first sample.
    wheel_time : (n,) float, s — time since the first sample over which the heading was
        the wheels' (no gyro samples there).
    uncovered : int — wheel steps (of ``n - 1``) whose heading is the wheels'.
    """

    xy: np.ndarray
    yaw: np.ndarray
    rate: np.ndarray
    heading_var: np.ndarray
    wheel_time: np.ndarray
    uncovered: int


class _Integral:
    """The gyro's heading and heading variance as functions of time (s from ``ref``)."""

    def __init__(self, gyro: Gyro, ref: int):
        self.t = (gyro.ns - ref) / 1e9
        self.w, period = gyro.rate, gyro.period
        self.period = period
        dt = np.diff(self.t)
        # A gap's step adds nothing: the heading across it is the wheels'.
        self.gap = dt > GAP_PERIODS * period
        step = np.where(self.gap, 0.0, 0.5 * (self.w[:-1] + self.w[1:]) * dt)
        self.angle = np.concatenate([[0.0], np.cumsum(step)])
        # A trapezoid step's variance: each end's sample weighs dt / 2 (its other half
        # belongs to the neighbouring step), so over many steps s2 * dt per second.
        var = np.where(self.gap, 0.0, 0.5 * (gyro.var[:-1] + gyro.var[1:]) * dt * dt)
        self.var = np.concatenate([[0.0], np.cumsum(var)])
        self.gaps = np.concatenate([[0], np.cumsum(self.gap)])
        self.s2 = gyro.var

    def covers(self, ta: np.ndarray, tb: np.ndarray) -> np.ndarray:
        """Whether the gyro has samples over each ``[ta, tb]``: within its span, widened
        by a sample period at each end (a sample's rate holds over its own period), and
        across no gap."""
        t = self.t
        inside = (ta >= t[0] - self.period) & (tb <= t[-1] + self.period)
        # The steps that [ta, tb] overlaps: from the one holding ta to the one holding tb.
        ka = np.clip(np.searchsorted(t, ta, side="right") - 1, 0, t.size - 1)
        kb = np.clip(np.searchsorted(t, tb, side="left"), 0, t.size - 1)
        crossed = self.gaps[kb] - self.gaps[ka]
        return inside & (crossed == 0)

    def at(self, tq: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(angle, variance, rate)`` at times ``tq``: the exact integral of the rate
        interpolated linearly between samples, held at the end samples' rate beyond them
        (``covers`` says where that is meant)."""
        t, w = self.t, self.w
        if t.size == 1:
            tau = tq - t[0]
            return w[0] * tau, self.s2[0] * self.period * tau, np.full(tq.shape, w[0])
        k = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.size - 2)
        tau = tq - t[k]
        dt = t[k + 1] - t[k]
        slope = np.where(self.gap[k], 0.0, (w[k + 1] - w[k]) / dt)
        rate0 = np.where(self.gap[k], 0.0, w[k])
        angle = self.angle[k] + rate0 * tau + 0.5 * slope * tau * tau
        var = self.var[k] + (self.var[k + 1] - self.var[k]) * tau / dt
        rate = rate0 + slope * tau
        # Beyond the ends: the end sample's rate held, the variance growing at s2 dt per
        # second (before the first sample it is negative: what the later time adds).
        before, after = tq < t[0], tq > t[-1]
        early = tq - t[0]
        angle = np.where(before, w[0] * early, angle)
        var = np.where(before, self.s2[0] * self.period * early, var)
        rate = np.where(before, w[0], rate)
        late = tq - t[-1]
        angle = np.where(after, self.angle[-1] + w[-1] * late, angle)
        var = np.where(after, self.var[-1] + self.s2[-1] * self.period * late, var)
        rate = np.where(after, w[-1], rate)
        return angle, var, rate


def gyrodometry(ns, xy, yaw, wheel_rate, gyro: Gyro) -> Gyrodometry:
    """The wheel odometry ``(ns, xy, yaw)`` with its heading from ``gyro``.

    Parameters
    ----------
    ns : (n,) int64, ns — the wheel samples' stamps, increasing.
    xy : (n, 2) float, m; yaw : (n,) float, rad — the wheel odometry's poses.
    wheel_rate : (n,) float, rad/s — the wheels' yaw rate (their twist), kept where the
        gyro has no samples.
    gyro : the gyro's samples in the base frame (at least one).

    Returns
    -------
    Gyrodometry — starting at the wheels' first pose; each heading increment the gyro's
    where it :meth:`covers <_Integral.covers>` the step, else the wheels'.
    """
    ns = np.asarray(ns, dtype=np.int64)
    xy, yaw = np.asarray(xy, dtype=float), np.asarray(yaw, dtype=float)
    n = ns.size
    if n == 0:
        empty = np.zeros(0)
        return Gyrodometry(np.zeros((0, 2)), empty, empty, empty, empty, 0)
    ref = int(ns[0])
    t = (ns - ref) / 1e9
    gi = _Integral(gyro, ref)
    angle, var, rate = gi.at(t)
    covered = gi.covers(t[:-1], t[1:])
    d_wheel = wrap_angle(np.diff(yaw))
    d_gyro = np.diff(angle)
    d_th = np.where(covered, d_gyro, d_wheel)
    heading = yaw[0] + np.concatenate([[0.0], np.cumsum(d_th)])
    # The wheels' step in their own start frame, turned from their mid heading to the
    # gyro's: the same angle to the direction of travel, the gyro's direction.
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    dxy = np.diff(xy, axis=0)
    local = np.column_stack([c * dxy[:, 0] + s * dxy[:, 1], -s * dxy[:, 0] + c * dxy[:, 1]])
    turn = heading[:-1] + 0.5 * d_th - 0.5 * d_wheel
    ct, st = np.cos(turn), np.sin(turn)
    step = np.column_stack(
        [ct * local[:, 0] - st * local[:, 1], st * local[:, 0] + ct * local[:, 1]]
    )
    out_xy = xy[0] + np.vstack([np.zeros((1, 2)), np.cumsum(step, axis=0)])
    d_var = np.where(covered, np.diff(var), 0.0)
    d_time = np.where(covered, 0.0, np.diff(t))
    # A sample's rate is the gyro's where a step next to it has the gyro.
    has_gyro = np.zeros(n, dtype=bool)
    has_gyro[:-1] |= covered
    has_gyro[1:] |= covered
    if n == 1:
        has_gyro[0] = bool(gi.covers(t, t)[0])
    return Gyrodometry(
        xy=out_xy,
        yaw=wrap_angle(heading),
        rate=np.where(has_gyro, rate, np.asarray(wheel_rate, dtype=float)),
        heading_var=np.concatenate([[0.0], np.cumsum(d_var)]),
        wheel_time=np.concatenate([[0.0], np.cumsum(d_time)]),
        uncovered=int(np.count_nonzero(~covered)),
    )
