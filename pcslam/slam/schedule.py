"""The filter's schedule: which frames the filter steps at, which steps use landmarks,
and the wheel motion (with its noise and jump handling) between them."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from pcslam import PcslamError
from pcslam.config import SlamSettings
from pcslam.ekf.models import compound, motion_noise
from pcslam.geometry.se2 import relative
from pcslam.types import Frame, OdomSample

#: An odometry increment faster than these is a jump (a reset, a glitch), not motion:
#: no ground robot drives or turns so fast (the speed is also the bound on
#: ``robot.max_speed``). Judged by time, not per frame: a sparse log's scans lie a metre
#: and tens of degrees apart, a 40 Hz scanner's a few millimetres.
JUMP_SPEED = 10.0  # m/s
JUMP_TURN_RATE = 2.0 * np.pi  # rad/s


def gyro_heading_var(prev: OdomSample, odom: OdomSample) -> float | None:
    """The gyro's heading variance over the odometry increment from ``prev`` to ``odom``
    (rad²), or None where the wheels' heading model applies: the heading is not a
    gyro's, or over some of the increment the gyro had no samples and the wheels turned
    it (:attr:`OdomSample.wheel_time`)."""
    if prev.heading_var is None or odom.heading_var is None:
        return None
    if odom.wheel_time - prev.wheel_time > 0.0:
        return None
    return max(float(odom.heading_var - prev.heading_var), 0.0)


def wheel_increment(
    cfg: SlamSettings, prev_pose, pose, dt: float, heading_var: float | None = None
) -> tuple[np.ndarray, np.ndarray, str | None, bool]:
    """A frame's wheel increment ``u`` over ``dt`` seconds and its motion noise ``q``,
    with the jump handling; ``heading_var`` is a gyro's heading variance over it
    (:func:`gyro_heading_var`), which replaces the wheels' heading noise.

    Returns ``(u, q, note, jump)``: a non-finite increment is zero motion, a jump (faster
    than ``JUMP_SPEED`` / ``JUMP_TURN_RATE``) is zero motion with a wide covariance;
    ``note`` says which (None: neither), ``jump`` whether it was a jump.
    """
    u = relative(prev_pose, pose)
    m = cfg.motion
    q = motion_noise(
        u,
        m.alpha_trans,
        m.alpha_rot,
        m.alpha_trans_rot,
        m.alpha_floor,
        m.alpha_floor_rot,
        m.heading_slip,
        m.along_slip,
        m.side_slip,
        heading_var,
    )
    if not np.all(np.isfinite(u)):
        return np.zeros(3), q, "non-finite odometry", False
    dt = max(float(dt), 1e-9)
    if np.hypot(u[0], u[1]) > JUMP_SPEED * dt or abs(u[2]) > JUMP_TURN_RATE * dt:
        # A jump is not motion: keep the estimate, widen its uncertainty, and let the
        # landmarks relocate the robot.
        note = f"odometry jump of {np.hypot(u[0], u[1]):.2f} m / {np.degrees(u[2]):.1f} deg ignored"
        return np.zeros(3), np.diag([0.5**2, 0.5**2, np.radians(20) ** 2]), note, True
    return u, q, None, False


@dataclass
class FrameStep:
    """Where a frame sits in the filter's schedule (see :func:`schedule`).

    ``deskew_u`` is the wheel increment over ``deskew_dt`` seconds that deskews the
    frame's scan (``experimental.slam.deskew.motion``: the one that spans its sweep, to
    the next frame, or the frame's own, to it; None: no motion known, the scan as it
    is); ``u``, ``q`` the wheel motion since the last filter step, compounded with its
    covariance (None for the first frame); ``note`` / ``jump`` as
    :func:`wheel_increment` gives them; ``step`` whether the filter steps here, over
    ``span`` frames; ``landmarks`` whether that step uses landmarks. ``deskew_q`` is the
    motion noise of ``deskew_u`` where it is the sweep's own increment
    (``experimental.slam.deskew.motion: sweep``; else None), ``first_u`` / ``first_q``
    the first frame's own increment and noise of the motion since the last step
    (``experimental.slam.deskew.sweep_slip`` carries the last step's sweep error into
    it)."""

    k: int
    frame: Frame
    prev: Frame | None
    deskew_u: np.ndarray | None
    deskew_dt: float
    u: np.ndarray | None
    q: np.ndarray | None
    note: str | None
    jump: bool
    step: bool
    span: int
    landmarks: bool
    deskew_q: np.ndarray | None = None
    first_u: np.ndarray | None = None
    first_q: np.ndarray | None = None


def schedule(cfg: SlamSettings, frames: Iterable[Frame]) -> Iterator[FrameStep]:
    """The frames with their place in the filter's schedule: the filter steps at the
    first frame, then at the first frame at least ``step_every`` frames and, to the
    nearest frame, ``step_period`` seconds after its last step (at 40 Hz and 0.1 s every
    4th frame, at 4 Hz every frame), and uses landmarks at every ``update_every``-th
    step; between steps the wheel increments are compounded. The one schedule of
    :meth:`SlamLoop.run` and of its front-end workers.

    A frame is yielded once the next one is in: with ``experimental.slam.deskew.motion: sweep`` the
    wheel increment to the next frame, which spans the frame's sweep (a scan's stamp is
    its first beam's time), deskews it; the last frame's own increment does."""
    prev: Frame | None = None
    acc_u = acc_q = None
    first: tuple[np.ndarray | None, np.ndarray | None] = (None, None)  # the span's first frame
    n_steps = 0
    span = 1  # frames the next step's input spans
    last_step = 0.0  # stamp of the last step
    period = cfg.schedule.step_period
    sweep = cfg.deskew.motion == "sweep"
    it = iter(frames)
    nxt = next(it, None)
    k = -1
    while nxt is not None:
        # One frame ahead: the next frame's odometry deskews this one's sweep.
        k, frame, nxt = k + 1, nxt, next(it, None)
        if prev is None:
            yield FrameStep(k, frame, None, None, 0.0, None, None, None, False, True, 1, True)
            prev = frame
            last_step = float(frame.stamp)
            continue
        if not frame.stamp > prev.stamp:
            raise PcslamError(
                f"frame {k}: time stamp {frame.stamp:.9f} s is not after the previous "
                f"one ({prev.stamp:.9f} s): the dataset's scans are out of order."
            )
        dt = float(frame.stamp - prev.stamp)
        u, q, note, jump = wheel_increment(
            cfg, prev.odom.pose, frame.odom.pose, dt, gyro_heading_var(prev.odom, frame.odom)
        )
        deskew = (u, float(frame.stamp - prev.stamp), None)
        if sweep:
            deskew = _sweep_increment(cfg, frame, nxt, fallback=deskew)
        if acc_u is None:
            first = (u, q)
        else:
            u, q = compound(acc_u, acc_q, u, q)
        # The step falls on the frame nearest the period's end: at most half a frame early.
        t = float(frame.stamp)
        step = span >= cfg.schedule.step_every and t - last_step + 0.5 * (t - prev.stamp) >= period
        if step:
            last_step = t
            n_steps += 1
            acc_u = acc_q = None
        else:
            acc_u, acc_q = u, q
        landmarks = step and n_steps % cfg.schedule.update_every == 0
        yield FrameStep(
            k,
            frame,
            prev,
            *deskew[:2],
            u,
            q,
            note,
            jump,
            step,
            span,
            landmarks,
            deskew_q=deskew[2],
            first_u=first[0],
            first_q=first[1],
        )
        span = 1 if step else span + 1
        prev = frame


def _sweep_increment(
    cfg: SlamSettings, frame: Frame, nxt: Frame | None, fallback=(None, 0.0, None)
) -> tuple[np.ndarray | None, float, np.ndarray | None]:
    """The wheel increment from ``frame`` to ``nxt``, its time and its motion noise,
    which deskew ``frame``'s sweep; ``fallback`` where there is no next frame, it is not
    later, or the wheels jumped or gave no number between the two."""
    if nxt is None or not nxt.stamp > frame.stamp:
        return fallback
    dt = float(nxt.stamp - frame.stamp)
    u, q, note, _ = wheel_increment(
        cfg, frame.odom.pose, nxt.odom.pose, dt, gyro_heading_var(frame.odom, nxt.odom)
    )
    if note is not None:
        return fallback
    return u, float(nxt.stamp - frame.stamp), q
