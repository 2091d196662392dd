"""A differential-drive robot following waypoints with pure pursuit.

The robot is driven on its true pose (the controller is not what is being tested); the
motion is a sequence of constant ``(v, omega)`` steps, i.e. exact circular arcs, so the
true pose is known in closed form at any instant — each laser beam's time included.
"""

from __future__ import annotations

import bisect
import logging
import math
from dataclasses import dataclass

import numpy as np

from pcslam import PcslamError, WorldError
from pcslam.config import FollowerConfig, RobotConfig
from pcslam.geometry.se2 import arc, wrap_scalar

log = logging.getLogger(__name__)


@dataclass(frozen=True, eq=False)
class Trajectory:
    """The true motion: constant controls over steps of ``dt``.

    Attributes
    ----------
    dt : float, s — step length.
    poses : (k + 1, 3) float — true poses at ``t = i * dt``.
    controls : (k, 2) float — ``(v, omega)`` held over step ``i``.
    finished : bool — the route's end was reached (not cut by a duration).
    """

    dt: float
    poses: np.ndarray
    controls: np.ndarray
    finished: bool = True

    @property
    def n_steps(self) -> int:
        return int(self.controls.shape[0])

    @property
    def duration(self) -> float:
        return self.n_steps * self.dt

    def length(self) -> float:
        """Distance driven, m."""
        return float(np.sum(np.abs(self.controls[:, 0])) * self.dt)

    def sweep_poses(self, steps: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """Poses at ``steps * dt + offsets``: one row per step, one column per offset.

        The fast path of :meth:`poses_at` for laser sweeps, each of which lies inside one
        step (offsets in ``[0, dt)``). Same arcs, but the trigonometry of each beam's small
        turn is a short Taylor series around the step's start (exact to ~1e-15 for the
        turns a sweep spans), because per-element float64 ``sin``/``cos`` would dominate
        the simulator's time.

        Parameters
        ----------
        steps : (k,) int — step indices.
        offsets : (n,) float, s — times after each step's start.

        Returns
        -------
        (k, n, 3) float
        """
        steps = np.asarray(steps, dtype=np.int64)
        p = self.poses[steps]
        u = self.controls[steps]
        tau = np.asarray(offsets, dtype=float)[None, :]
        half = (0.5 * u[:, 1:2]) * tau  # (k, n): half the turn since the step began
        if np.abs(half).max(initial=0.0) > 0.05:
            return arc(p[:, None, :], u[:, 0:1], u[:, 1:2], tau)
        h2 = half * half
        sinc = 1.0 - h2 / 6.0 * (1.0 - h2 / 20.0 * (1.0 - h2 / 42.0))
        sin_h = half * sinc
        cos_h = 1.0 - h2 / 2.0 * (1.0 - h2 / 12.0 * (1.0 - h2 / 30.0))
        c0, s0 = np.cos(p[:, 2:3]), np.sin(p[:, 2:3])
        dist = (u[:, 0:1] * tau) * sinc
        out = np.empty(half.shape + (3,))
        out[..., 0] = p[:, 0:1] + dist * (c0 * cos_h - s0 * sin_h)
        out[..., 1] = p[:, 1:2] + dist * (s0 * cos_h + c0 * sin_h)
        th = p[:, 2:3] + 2.0 * half
        # |2 * half| < 0.1, so one conditional shift wraps to (-pi, pi].
        th[th > np.pi] -= 2.0 * np.pi
        th[th <= -np.pi] += 2.0 * np.pi
        out[..., 2] = th
        return out

    def poses_at(self, times: np.ndarray) -> np.ndarray:
        """True poses at arbitrary times in ``[0, duration]`` (exact, not interpolated).

        Parameters
        ----------
        times : (...,) float, s — from the start of the drive.

        Returns
        -------
        (..., 3) float
        """
        times = np.asarray(times, dtype=float)
        idx = np.clip(np.floor(times / self.dt).astype(np.int64), 0, self.n_steps - 1)
        tau = times - idx * self.dt
        return arc(self.poses[idx], self.controls[idx, 0], self.controls[idx, 1], tau)


class PurePursuit:
    """Pure-pursuit waypoint follower with speed, acceleration and turn-rate limits.

    Parameters
    ----------
    cfg : RobotConfig — the limits (``max_speed`` m/s, ``max_turn_rate`` rad/s).
    follower : FollowerConfig — ``lookahead``, the distance ahead along the path the
        robot steers toward, and ``goal_tolerance``, the distance to the path's end that
        counts as arrived (m), and ``max_accel`` (m/s^2) and ``max_turn_accel`` (rad/s^2;
        ``experimental.robot``).
    """

    def __init__(self, cfg: RobotConfig, follower: FollowerConfig) -> None:
        self.max_speed = cfg.max_speed
        self.max_accel = follower.max_accel
        self.max_turn_rate = cfg.max_turn_rate
        self.max_turn_accel = follower.max_turn_accel
        self.lookahead = follower.lookahead
        self.goal_tolerance = follower.goal_tolerance

    def drive(
        self,
        start: np.ndarray,
        route: np.ndarray,
        *,
        dt: float,
        laps: int = 1,
        duration: float | None = None,
        max_duration: float = 3600.0,
    ) -> Trajectory:
        """Drive from ``start`` through the waypoints.

        Parameters
        ----------
        start : (3,) float — start pose.
        route : (k, 2) float, m — waypoints. A closed route (ending at the start) is
            driven ``laps`` times, or as often as ``duration`` needs.
        dt : float, s — control and integration step.
        duration : float, s — stop after this long (``None``: at the route's end).
        max_duration : float, s — an error if the end is not reached by then.
        """
        start = np.asarray(start, dtype=float)
        path = _Path(self._laid_out(start, route, laps, duration, max_duration))
        limit = duration if duration is not None else max_duration
        n_max = int(math.ceil(limit / dt - 1e-9))
        poses = [start.copy()]
        controls = []
        x, y, th = (float(c) for c in start)
        v = w = 0.0
        progress = 0.0
        finished = False
        for _ in range(n_max):
            progress = path.closest(x, y, progress, 2.0 * self.lookahead)
            remaining = path.total - progress
            if remaining < self.goal_tolerance and abs(v) < 0.05:
                finished = True
                break
            target = path.point_at(progress + self.lookahead)
            v, w = self._rate_limited(v, w, *self._steer(x, y, th, target, remaining), dt)
            x, y, th = _arc(x, y, th, v, w, dt)
            poses.append((x, y, th))
            controls.append((v, w))
        else:
            if duration is None:
                raise PcslamError(
                    f"the robot did not reach the route's end within {max_duration:g} s "
                    f"({progress:.1f} of {path.total:.1f} m done): the route may be blocked "
                    "or too long; raise simulate.max_duration or check world.route."
                )
        if not controls:
            raise PcslamError("the route is empty: the start is already at its end.")
        if finished and duration is not None:
            log.warning(
                "the route ends after %.3f s, before simulate.duration (%g s): "
                "recorded the %.3f s to its end",
                len(controls) * dt,
                duration,
                len(controls) * dt,
            )
        return Trajectory(
            dt=dt, poses=np.array(poses), controls=np.array(controls), finished=finished
        )

    def _laid_out(self, start, route, laps, duration, max_duration) -> np.ndarray:
        """The polyline to drive, start first: the route once, or ``laps`` times when it
        is closed (more when ``duration`` outlasts them)."""
        route = np.asarray(route, dtype=float).reshape(-1, 2)
        if route.shape[0] == 0:
            raise PcslamError("the route has no waypoints: give world.route in the config.")
        # Decided before anything is allocated: the laps laid out below grow with it.
        if duration is not None and not 0 < duration <= max_duration:
            raise PcslamError(
                f"simulate.duration {duration:g} s is not within (0, {max_duration:g}] s "
                "(simulate.max_duration): shorten it or raise simulate.max_duration."
            )
        closed = np.linalg.norm(route[-1] - start[:2]) < max(self.goal_tolerance, 0.5)
        if duration is not None and closed:
            per_lap = _polyline_length(np.vstack([start[:2], route]))
            if per_lap < self.goal_tolerance:
                raise WorldError(
                    f"the closed route is {per_lap:.3g} m long, shorter than the goal "
                    f"tolerance ({self.goal_tolerance:g} m): there is no lap to drive for "
                    f"{duration:g} s; give world.route waypoints away from the start."
                )
            laps = max(laps, int(math.ceil(duration * self.max_speed / per_lap)) + 1)
        return np.vstack([start[None, :2]] + [route] * (laps if closed else 1))

    def _steer(self, x, y, th, target, remaining) -> tuple[float, float]:
        """Pure pursuit: the ``(v, omega)`` wanted toward ``target``, braking so as to stop
        at the path's end (``remaining`` m away), not overshoot it."""
        dx, dy = target[0] - x, target[1] - y
        c, s = math.cos(th), math.sin(th)
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        dist = math.hypot(lx, ly)
        alpha = math.atan2(ly, lx)
        if dist < 1e-6:
            return 0.0, 0.0
        if abs(alpha) > math.radians(60):
            return 0.0, math.copysign(self.max_turn_rate, alpha)
        kappa = 2.0 * math.sin(alpha) / max(dist, 1e-6)
        v_des = self.max_speed
        if abs(kappa) > 1e-9:
            v_des = min(v_des, self.max_turn_rate / abs(kappa))
        v_des = min(v_des, math.sqrt(2.0 * self.max_accel * max(remaining - 0.05, 0.0)))
        return v_des, v_des * kappa

    def _rate_limited(self, v, w, v_des, w_des, dt) -> tuple[float, float]:
        """The controls one step of the acceleration and turn-rate limits away."""
        dv, dw = self.max_accel * dt, self.max_turn_accel * dt
        v = min(max(v_des, v - dv), v + dv)
        w_des = min(max(w_des, -self.max_turn_rate), self.max_turn_rate)
        return v, min(max(w_des, w - dw), w + dw)


class _Path:
    """The polyline to follow, arc-length parametrised, in plain lists: the control loop
    runs per step, where numpy's call overhead dominates."""

    def __init__(self, path: np.ndarray) -> None:
        seg = np.diff(path, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        keep = seg_len > 1e-9
        path = np.vstack([path[:1], path[1:][keep]])
        seg, seg_len = seg[keep], seg_len[keep]
        cum = np.concatenate([[0.0], np.cumsum(seg_len)])
        self.total = cum[-1]
        self.points, self.seg = path.tolist(), seg.tolist()
        self.seg_len, self.cum, self.n_seg = seg_len.tolist(), cum.tolist(), len(seg)

    def point_at(self, s: float) -> tuple[float, float]:
        """The point ``s`` m along the path (clamped to its ends)."""
        s = min(max(s, 0.0), self.total)
        i = min(bisect.bisect_right(self.cum, s) - 1, self.n_seg - 1)
        f = (s - self.cum[i]) / self.seg_len[i]
        return self.points[i][0] + self.seg[i][0] * f, self.points[i][1] + self.seg[i][1] * f

    def closest(self, x: float, y: float, progress: float, window: float) -> float:
        """Arc length of the path point closest to ``(x, y)`` within ``window`` m ahead of
        ``progress``: a window, so a loop that passes its own start does not jump laps."""
        cum, seg_len = self.cum, self.seg_len
        hi = min(progress + window, self.total)
        best_d, best_s = math.inf, progress
        i = bisect.bisect_right(cum, progress) - 1
        while i < self.n_seg and cum[i] <= hi:
            i = max(i, 0)
            px, py = self.points[i]
            sx, sy = self.seg[i]
            u = ((x - px) * sx + (y - py) * sy) / seg_len[i]
            sc = min(max(cum[i] + min(max(u, 0.0), seg_len[i]), progress), hi)
            f = (sc - cum[i]) / seg_len[i]
            d = math.hypot(px + sx * f - x, py + sy * f - y)
            if d < best_d:
                best_d, best_s = d, sc
            i += 1
        return best_s


def _arc(x: float, y: float, th: float, v: float, w: float, tau: float):
    """Scalar :func:`pcslam.geometry.se2.arc`, for the control loop."""
    half = 0.5 * w * tau
    sinc = math.sin(half) / half if half != 0.0 else 1.0
    dist = v * tau * sinc
    mid = th + half
    return x + dist * math.cos(mid), y + dist * math.sin(mid), wrap_scalar(th + w * tau)


def _polyline_length(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())
