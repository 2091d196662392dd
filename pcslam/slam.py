"""The SLAM stage: frames in, a trajectory and a landmark map out.

Per frame: predict the EKF with the wheel-odometry increment, extract wall lines (RANSAC)
and round pillars from the horizontal scan, associate them to the map through the χ²
gate (nearest neighbour or JCBB), update, and feed the rest to the tentative list, which
promotes a landmark into the filter after N sightings. Ground truth is never used unless
``slam.association: known`` asks for it (an ablation).
"""

from __future__ import annotations

import functools
import json
import logging
import math
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pcslam import PcslamError
from pcslam.config import PcslamConfig, SlamConfig
from pcslam.ekf import (
    EKFError,
    EkfFilter,
    LineModel,
    PointModel,
    TentativeList,
    UpdateResult,
    chi2_gate,
    jcbb,
    nearest_neighbour,
)
from pcslam.ekf.filter import spd_inverse
from pcslam.ekf.layout import landmark_mean
from pcslam.ekf.models import (
    OdometryFrameModel,
    compound,
    motion,
    motion_jacobians,
    motion_noise,
)
from pcslam.features.deskew import (
    beam_times,
    deskew_by_increment,
    deskew_offset_jacobian,
    line_deskew_jacobian,
    pose_deskew_jacobian,
)
from pcslam.features.pillars import PillarDetector
from pcslam.features.planes import PlaneExtractor, wall_plane_to_line
from pcslam.features.ransac import LineExtractor
from pcslam.geometry.lines import line_in_frame
from pcslam.geometry.se2 import compose, relative, wrap_angle, wrap_scalar
from pcslam.io.atomic import atomic_path, write_text
from pcslam.io.trajectory import write_kitti, write_tum
from pcslam.odometry.calibration import WheelCalibration, correct, correct_jacobian
from pcslam.odometry.fusion import fuse_increments
from pcslam.odometry.icp import IcpIncrement, IcpOdometry
from pcslam.types import Frame, Scan

log = logging.getLogger(__name__)

#: Lines seen from closer than this are skipped: at rho ~ 0 (driving through a doorway
#: in the wall's line) the normal's direction is ill-defined.
MIN_LINE_RHO = 0.3
#: An odometry increment beyond these is a jump (a reset, a glitch), not motion.
JUMP_TRANSLATION = 1.0  # m per frame
JUMP_ROTATION = 0.7  # rad per frame


def wheel_increment(
    cfg: SlamConfig, prev_pose, pose
) -> tuple[np.ndarray, np.ndarray, str | None, bool]:
    """A frame's wheel increment ``u`` and its motion noise ``q``, with the jump handling.

    Returns ``(u, q, note, jump)``: a non-finite increment is zero motion, a jump (beyond
    ``JUMP_TRANSLATION`` / ``JUMP_ROTATION``) is zero motion with a wide covariance;
    ``note`` says which (None: neither), ``jump`` whether it was a jump.
    """
    u = relative(prev_pose, pose)
    q = motion_noise(
        u,
        alpha_trans(cfg),
        cfg.alpha_rot,
        cfg.alpha_trans_rot,
        cfg.alpha_floor,
        cfg.alpha_floor_rot,
        cfg.heading_slip,
        cfg.along_slip,
        cfg.side_slip,
    )
    if not np.all(np.isfinite(u)):
        return np.zeros(3), q, "non-finite odometry", False
    if np.hypot(u[0], u[1]) > JUMP_TRANSLATION or abs(u[2]) > JUMP_ROTATION:
        # A jump is not motion: keep the estimate, widen its uncertainty, and let the
        # landmarks relocate the robot.
        note = f"odometry jump of {np.hypot(u[0], u[1]):.2f} m / {np.degrees(u[2]):.1f} deg ignored"
        return np.zeros(3), np.diag([0.5**2, 0.5**2, np.radians(20) ** 2]), note, True
    return u, q, None, False


@dataclass
class FrameStep:
    """Where a frame sits in the filter's schedule (see :func:`schedule`).

    ``deskew_u`` is the wheel increment over ``deskew_dt`` seconds that deskews the
    frame's scan (``slam.deskew_motion``: the one that spans its sweep, to the next frame,
    or the frame's own, to it; None: no motion known, the scan as it is); ``u``,
    ``q`` the wheel motion since the last filter step, compounded with its covariance
    (None for the first frame); ``note`` / ``jump`` as :func:`wheel_increment` gives them;
    ``step`` whether the filter steps here, over ``span`` frames; ``landmarks`` whether
    that step uses landmarks. ``deskew_q`` is the motion noise of ``deskew_u`` where it is
    the sweep's own increment (``slam.deskew_motion: sweep``; else None), ``first_u`` /
    ``first_q`` the first frame's own increment and noise of the motion since the last
    step (``slam.sweep_slip`` carries the last step's sweep error into it).
    """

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


#: ``slam.step_period: auto`` with scan matching (s): the registration is what it saves.
AUTO_STEP_PERIOD = 0.1


def step_period(cfg: SlamConfig) -> float:
    """The filter's step period in seconds for ``cfg`` (``slam.step_period``; ``auto``:
    :data:`AUTO_STEP_PERIOD` with scan matching, every frame with the wheels alone, whose
    landmarks-only filter lost 2-7x in accuracy at 0.1 s on the office, README)."""
    if cfg.step_period == "auto":
        return 0.0 if cfg.odometry == "wheels" else AUTO_STEP_PERIOD
    return float(cfg.step_period)


#: ``slam.alpha_trans: auto``: with the wheels' calibration running, and without it.
AUTO_ALPHA_TRANS = (0.004, 0.08)


def calibrates_wheels(cfg: SlamConfig) -> bool:
    """Whether a run of ``cfg`` calibrates its wheels (``slam.wheel_calibration`` with
    fused odometry: the scan matches teach it)."""
    return cfg.wheel_calibration and cfg.odometry == "fused"


def calibration_in_state(cfg: SlamConfig) -> bool:
    """Whether a run of ``cfg`` holds the wheels' calibration in the filter's state
    (:class:`WheelStates`: calibrated, fused with the scan matcher as a pose,
    ``slam.wheel_calibration_model: state``)."""
    state = cfg.wheel_calibration_model == "state"
    return calibrates_wheels(cfg) and cfg.icp_model == "pose" and state


def alpha_trans(cfg: SlamConfig) -> float:
    """The wheels' translation sigma per metre for ``cfg`` (``slam.alpha_trans``;
    ``auto``: :data:`AUTO_ALPHA_TRANS`, the first where the wheel calibration runs,
    fused with ``slam.wheel_calibration``, which takes their scale error out; the second
    where that error is left in the increments, which white noise must then cover)."""
    if cfg.alpha_trans == "auto":
        return AUTO_ALPHA_TRANS[0] if calibrates_wheels(cfg) else AUTO_ALPHA_TRANS[1]
    return float(cfg.alpha_trans)


def schedule(cfg: SlamConfig, frames: Iterable[Frame]) -> Iterator[FrameStep]:
    """The frames with their place in the filter's schedule: the filter steps at the
    first frame, then at the first frame at least ``step_every`` frames and, to the
    nearest frame, ``step_period`` seconds after its last step (at 40 Hz and 0.1 s every
    4th frame, at 4 Hz every frame), and uses landmarks at every ``update_every``-th
    step; between steps the wheel increments are compounded. The one schedule of
    :meth:`SlamLoop.run` and of its front-end workers.

    A frame is yielded once the next one is in: with ``slam.deskew_motion: sweep`` the
    wheel increment to the next frame, which spans the frame's sweep (a scan's stamp is
    its first beam's time), deskews it; the last frame's own increment does."""
    prev: Frame | None = None
    acc_u = acc_q = None
    first: tuple[np.ndarray | None, np.ndarray | None] = (None, None)  # the span's first frame
    n_steps = 0
    span = 1  # frames the next step's input spans
    last_step = 0.0  # stamp of the last step
    period = step_period(cfg)
    sweep = cfg.deskew_motion == "sweep"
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
        u, q, note, jump = wheel_increment(cfg, prev.odom.pose, frame.odom.pose)
        deskew = (u, float(frame.stamp - prev.stamp), None)
        if sweep:
            deskew = _sweep_increment(cfg, frame, nxt, fallback=deskew)
        if acc_u is None:
            first = (u, q)
        else:
            u, q = compound(acc_u, acc_q, u, q)
        # The step falls on the frame nearest the period's end: at most half a frame early.
        t = float(frame.stamp)
        step = span >= cfg.step_every and t - last_step + 0.5 * (t - prev.stamp) >= period
        if step:
            last_step = t
            n_steps += 1
            acc_u = acc_q = None
        else:
            acc_u, acc_q = u, q
        landmarks = step and n_steps % cfg.update_every == 0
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
    cfg: SlamConfig, frame: Frame, nxt: Frame | None, fallback=(None, 0.0, None)
) -> tuple[np.ndarray | None, float, np.ndarray | None]:
    """The wheel increment from ``frame`` to ``nxt``, its time and its motion noise,
    which deskew ``frame``'s sweep; ``fallback`` where there is no next frame, it is not
    later, or the wheels jumped or gave no number between the two."""
    if nxt is None or not nxt.stamp > frame.stamp:
        return fallback
    u, q, note, _ = wheel_increment(cfg, frame.odom.pose, nxt.odom.pose)
    if note is not None:
        return fallback
    return u, float(nxt.stamp - frame.stamp), q


def mount_2d(base_T_sensor: np.ndarray, frame_id: str = "laser") -> np.ndarray:
    """Planar mount ``(x, y, yaw)`` of a level 2D laser from its 4x4 extrinsic."""
    m = np.asarray(base_T_sensor, dtype=float)
    if abs(m[2, 2]) < 0.999 or m[2, 2] < 0:
        raise PcslamError(
            f"laser {frame_id} is not mounted level (its scan plane is tilted): the "
            "horizontal scanner must scan the x-y plane of the base."
        )
    return np.array([m[0, 3], m[1, 3], math.atan2(m[1, 0], m[0, 0])])


def horizontal_mount(cfg: PcslamConfig, extrinsics: dict[str, np.ndarray]) -> np.ndarray:
    """Planar mount of the configured horizontal laser; the base origin when the dataset
    gives no extrinsic for it."""
    frame_id = cfg.lasers.horizontal.frame_id
    if frame_id in extrinsics:
        return mount_2d(extrinsics[frame_id], frame_id)
    return np.zeros(3)


_chi2 = functools.cache(chi2_gate)  # gates at fixed quantiles, asked for every frame


def _chi2_2dof(gate: float) -> float:
    return _chi2(gate, 2)


def _inv2(m: np.ndarray) -> np.ndarray:
    det = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    return np.array([[m[1, 1], -m[0, 1]], [-m[1, 0], m[0, 0]]]) / det


def fuse_collinear(lines, gate: float = 0.99) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Fuse the pieces of one wall seen in one scan into one observation.

    RANSAC returns a wall broken by a doorway as several segments of the same line. Fed
    to the filter separately they would each start a landmark — one wall mapped twice.
    Pieces whose ``(rho, alpha)`` agree within the chi-square ``gate`` (2 DoF) are fused
    by their information (they are fits to disjoint readings, so independent).

    Parameters
    ----------
    lines : list of LineObservation (sensor frame).

    Returns
    -------
    list of ``(z (2,), cov (2, 2), extent (2, 2))`` — the extent spans all pieces' ends.
    """
    thr = _chi2_2dof(gate)
    groups: list[list[int]] = []
    for i, a in enumerate(lines):
        for g in groups:
            b = lines[g[0]]
            r = np.array([a.rho - b.rho, wrap_scalar(a.alpha - b.alpha)])
            if r @ _inv2(a.cov + b.cov) @ r < thr:
                g.append(i)
                break
        else:
            groups.append([i])
    out = []
    for g in groups:
        if len(g) == 1:
            ln = lines[g[0]]
            out.append((ln.z, np.array(ln.cov), np.array(ln.endpoints)))
            continue
        ref = lines[g[0]].alpha
        info = np.zeros((2, 2))
        vec = np.zeros(2)
        for i in g:
            # the same branch of the angle for every piece
            z = np.array([lines[i].rho, ref + wrap_scalar(lines[i].alpha - ref)])
            w = _inv2(lines[i].cov)
            info += w
            vec += w @ z
        cov = _inv2(info)
        z = cov @ vec
        z[1] = wrap_scalar(z[1])
        pts = np.vstack([lines[i].endpoints for i in g])
        t = pts @ np.array([-np.sin(z[1]), np.cos(z[1])])  # position along the line
        out.append((z, 0.5 * (cov + cov.T), pts[[int(np.argmin(t)), int(np.argmax(t))]]))
    return out


class FixedMapFilter(EkfFilter):
    """An EKF over the robot pose alone, against a fixed landmark map.

    The landmarks sit in the state with their covariances and no correlation with the
    robot, and :meth:`update` never changes them: the pose is corrected with the gain of
    its own block, ``K = P_rr H_rᵀ S⁻¹``, where ``S = H_r P_rr H_rᵀ + H_l C H_lᵀ + R``
    carries the map's uncertainty ``C`` into the gates and the update (the landmarks are
    "considered", not estimated). Because the robot-landmark block of ``P`` stays zero,
    :meth:`~pcslam.ekf.EkfFilter.innovation` and the association functions see exactly
    that ``S``. O(1) per update.

    Used by :func:`relocalise`: the final map already holds the information of every
    scan of the run, so updating it again with the same scans would count each of them
    twice and make both map and poses overconfident.
    """

    def update(self, lm_id: int, z, R, model, depends=None) -> UpdateResult:
        """Pose-only Joseph update with one observation of the fixed landmark ``lm_id``.

        A scan matcher's odometry frame (``slam.icp_model: pose``) is estimated with the
        robot: its own observations take the full update (the fixed landmarks, not
        correlated with either, stay as they are), and a landmark's corrects it
        through its correlation with the robot. An error shared with other observations
        (``depends``, the deskew's) is not estimated here: its share is noise."""
        if model.kind == OdometryFrameModel.kind:
            return EkfFilter.update(self, lm_id, z, R, model, depends)
        if depends is not None:
            sl, B = self.layout.slice_of(depends[0]), np.asarray(depends[1], dtype=float)
            R = np.asarray(R, dtype=float) + B @ self._P[sl, sl] @ B.T
        inn = self.innovation(lm_id, z, R, model)
        h_r, h_l = inn.H_r, inn.H_l
        m = inn.nu.shape[0]
        z = np.asarray(z, dtype=float)
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(R))):
            self.monitor.record(self.step, "bad_input", "non-finite observation; update skipped")
            return UpdateResult(inn.nu, inn.S, float("nan"), np.zeros((3, m)), False)
        s_inv = spd_inverse(inn.S)
        if s_inv is None:
            self.monitor.record(
                self.step, "numerical", "innovation covariance is not positive definite"
            )
            return UpdateResult(inn.nu, inn.S, float("nan"), np.zeros((3, m)), False)
        sl = self.layout.slice_of(lm_id)
        r_map = h_l @ self._P[sl, sl] @ h_l.T + np.asarray(R, dtype=float)
        # The robot and what is estimated with it (a scan matcher's odometry frame, the
        # wheels' calibration): the observation sees the robot alone.
        framed = PoseOdometry.ID in self.layout
        with_robot = [i for i in (PoseOdometry.ID, WheelStates.ID) if i in self.layout]
        est = self.layout.indices(with_robot, robot=True)
        p_ee = self._P[np.ix_(est, est)]
        gain = p_ee[:, :3] @ h_r.T @ s_inv
        self._x[est] += gain @ inn.nu
        self._x[2] = wrap_scalar(float(self._x[2]))
        a = np.eye(est.size)
        a[:, :3] -= gain @ h_r
        p_new = a @ p_ee @ a.T + gain @ r_map @ gain.T
        self._P[np.ix_(est, est)] = 0.5 * (p_new + p_new.T)
        if framed:
            self._canonical(self.layout.block(PoseOdometry.ID), OdometryFrameModel())
        return UpdateResult(inn.nu, inn.S, float(inn.nu @ s_inv @ inn.nu), gain[:3], True)

    def augment(self, z, R, model, lm_id: int | None = None) -> int:
        """Not allowed for landmarks (the map is fixed); a scan matcher's odometry
        frame is estimated with the robot (and so are the wheels' calibration states,
        added with :meth:`add_landmark`)."""
        if model.kind == OdometryFrameModel.kind:
            return EkfFilter.augment(self, z, R, model, lm_id)
        raise EKFError("a fixed-map filter takes no new landmarks")


@dataclass
class FrameInputs:
    """What one frame gave the filter, independent of the estimate: the motion input
    (after scan matching) and the horizontal scan's observations. Kept in memory by a run
    so that :func:`relocalise` replays them instead of matching and extracting again
    (the same inputs, so the same result, at a fraction of the cost)."""

    u: np.ndarray | None
    q: np.ndarray | None
    scan_weight: np.ndarray
    obs: list | None
    extents: list | None
    icp: IcpPose | None = None  # slam.icp_model "pose": the registration (u, q: wheels')
    deskew: list | None = None  # the observations' Jacobians on the deskew's twist error


@dataclass
class SlamResult:
    """What the SLAM stage produced.

    Attributes
    ----------
    stamps : (k,) float, s
    poses : (k, 3) float — estimated robot poses.
    covs : (k, 3, 3) float — their covariances.
    odometry : (k, 3) float — the dead-reckoned wheel poses of the dataset.
    truth : (k, 3) float or None — ground truth, when the dataset had it.
    z : (k,) float, m — base height (from the odometry).
    landmarks : list of dict — the final map (id, type, params, covariance, times_seen).
    log : dict of arrays — per-frame records for the report (landmark counts, association
        decisions, NIS, the correction applied to the pose and the robot gain, the scan
        matching's weight, ``filter_step``: whether the filter stepped at that frame, see
        ``slam.step_every``), and ``innovations`` (m, 5): frame, landmark id, innovation
        (2), NIS of each update.
    events : list of dict — divergence and input events.
    planes : dict — planes from the vertical scanner: how many were segmented, how many
        wall planes updated a wall line, and the floor/ceiling planes (base frame).
    sightings : (s, 6) float — every matched observation: frame index, landmark id, and
        its extent in the sensor frame (line end points, or a point twice) ``x0 y0 x1 y1``.
    inputs : list of FrameInputs or None — per-frame motion inputs and observations, in
        memory only (not saved), for :func:`relocalise`.
    matches : (m, 3) int — every association the filter applied: frame index, index of
        the observation in that frame's ``inputs[frame].obs``, landmark id (for
        :func:`pcslam.ekf.smoother.smooth_run`).
    """

    stamps: np.ndarray
    poses: np.ndarray
    covs: np.ndarray
    odometry: np.ndarray
    truth: np.ndarray | None
    z: np.ndarray
    landmarks: list[dict[str, Any]]
    log: dict[str, np.ndarray]
    events: list[dict[str, Any]] = field(default_factory=list)
    sightings: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    planes: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    inputs: list[FrameInputs] | None = field(default=None, repr=False)
    matches: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=int))


class SlamLoop:
    """The per-frame loop joining feature extraction, association and the EKF.

    The filter steps (scan matching, prediction, landmark updates every
    ``update_every``-th step) on the schedule of ``step_period`` and ``step_every``
    (:func:`schedule`; every 4th frame at 40 Hz by default); a frame between steps gets
    the last estimate moved by the wheel odometry since it, with the predicted
    covariance, and its wheel increment is compounded into the next step's motion input.

    Parameters
    ----------
    cfg : SlamConfig
    lines : LineExtractor
    pillars : PillarDetector or None
    mount : (3,) float — horizontal laser's planar mount in the base frame.
    seed : int — seed of RANSAC's draws.
    truth_lines : (l, 2) float or None — true world lines, only for ``association: known``.
    truth_points : (p, 2) float or None — true pillar centres, likewise.
    """

    def __init__(
        self,
        *,
        cfg: SlamConfig,
        lines: LineExtractor,
        pillars: PillarDetector | None,
        mount: np.ndarray,
        seed: int = 0,
        truth_lines: np.ndarray | None = None,
        truth_points: np.ndarray | None = None,
        planes: PlaneExtractor | None = None,
        vertical_mount: np.ndarray | None = None,
        plane_window: int = 40,
        icp: IcpOdometry | None = None,
    ) -> None:
        self.cfg = cfg
        self.icp = icp
        if cfg.odometry in ("icp", "fused") and icp is None:
            raise PcslamError(
                f"slam.odometry is '{cfg.odometry}' but no scan matcher was given: build "
                "SlamLoop with from_config, or pass icp=IcpOdometry(...)."
            )
        self.planes = planes if vertical_mount is not None else None
        self.vertical_mount = None if vertical_mount is None else np.asarray(vertical_mount)
        self.plane_window = int(plane_window)
        # Lines from wall planes are in the base frame: a line model with no mount.
        self.base_line_model = LineModel(mount=(0.0, 0.0, 0.0), sided=cfg.line_sides)
        self.lines = lines
        self.pillars = pillars
        self.mount = np.asarray(mount, dtype=float)
        # Separate streams for the scan's lines and the vertical planes: the lines of a
        # frame are then the same whether or not the planes drew first (replay relies on it).
        self.rng, self.plane_rng = np.random.default_rng(seed).spawn(2)
        self.line_model = LineModel(mount=tuple(self.mount), sided=cfg.line_sides)
        self.point_model = PointModel(mount=tuple(self.mount))
        self.truth_lines = truth_lines
        self.truth_points = truth_points
        if cfg.association == "known" and truth_lines is None:
            raise PcslamError(
                "slam.association is 'known' but no true landmarks were given: known "
                "association needs a simulated world (its true walls and pillars)."
            )
        floor = np.asarray(cfg.line_sigma_floor, dtype=float)
        self._line_floor = np.diag(floor**2)
        self._point_floor = np.diag(np.square(np.asarray(cfg.point_sigma_floor, dtype=float)))
        self._known: dict[tuple[str, int], int] = {}
        # How to build a fresh scan matcher like ``icp`` (a KISS-ICP object does not
        # pickle): what a front-end worker process (``slam.workers``) needs.
        self.icp_factory: Callable[[], IcpOdometry] | None = None
        self._pose_model = cfg.odometry == "fused" and cfg.icp_model == "pose"
        self.calibration = self._new_calibration()
        # The wheels' calibration in the filter's state (WheelStates); after a run, its
        # estimate: ((3,) mean, (3, 3) covariance).
        self._wheel_states = calibration_in_state(cfg)
        self.wheel_estimate: tuple[np.ndarray, np.ndarray] | None = None

    def _new_calibration(self) -> WheelCalibration | None:
        """A fresh wheel calibration for a run (``slam.wheel_calibration``, fused only)."""
        if not calibrates_wheels(self.cfg):
            return None
        return WheelCalibration(self.cfg.wheel_calibration_prior)

    @classmethod
    def from_config(
        cls,
        cfg: PcslamConfig,
        extrinsics: dict[str, np.ndarray],
        *,
        truth_lines: np.ndarray | None = None,
        truth_points: np.ndarray | None = None,
    ) -> SlamLoop:
        v_id = cfg.lasers.vertical.frame_id
        vertical = extrinsics.get(v_id) if cfg.features.planes else None
        frame_id = cfg.lasers.horizontal.frame_id
        if frame_id in extrinsics:
            mount = mount_2d(extrinsics[frame_id], frame_id)
        else:
            log.warning(
                "no extrinsic for %s in the dataset; assuming it sits at the base", frame_id
            )
            mount = np.zeros(3)
        # One recipe for the scan matcher, here and in a front-end worker.
        icp_factory = (
            functools.partial(
                IcpOdometry.from_config,
                cfg.icp,
                mount=tuple(mount),
                range_sigma=cfg.features.range_sigma,
                filtered_guess=calibration_in_state(cfg.slam),
            )
            if cfg.slam.odometry in ("icp", "fused")
            else None
        )
        slam = cls(
            cfg=cfg.slam,
            lines=LineExtractor.from_config(cfg.features),
            pillars=PillarDetector.from_config(cfg.features) if cfg.features.pillars else None,
            mount=mount,
            seed=cfg.seed,
            truth_lines=truth_lines,
            truth_points=truth_points,
            planes=PlaneExtractor.from_config(cfg.features) if vertical is not None else None,
            vertical_mount=vertical,
            plane_window=cfg.features.plane_window,
            icp=icp_factory() if icp_factory is not None else None,
        )
        slam.icp_factory = icp_factory
        return slam

    # ------------------------------------------------------------------ observations

    def vertical_points(self, frame: Frame, pose: np.ndarray, step: int = 6) -> np.ndarray:
        """Every ``step``-th echo of the vertical scan, in the world, placed by ``pose``.

        Returns
        -------
        (k, 3) float, m
        """
        scan = frame.scan_v
        if scan is None:
            return np.zeros((0, 3))
        r = np.asarray(scan.ranges, dtype=float)[::step]
        a = scan.angles[::step]
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(r) & (r >= scan.range_min) & (r <= scan.range_max)
        local = np.column_stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok]), np.zeros(ok.sum())])
        m = self.vertical_mount
        base = local @ m[:3, :3].T + m[:3, 3]
        c, s_ = np.cos(pose[2]), np.sin(pose[2])
        world = np.column_stack(
            [
                pose[0] + c * base[:, 0] - s_ * base[:, 1],
                pose[1] + s_ * base[:, 0] + c * base[:, 1],
                base[:, 2] + frame.odom.z,
            ]
        )
        return world

    def plane_observations(self, window: list[np.ndarray], pose: np.ndarray):
        """Wall lines ``(z, R, model)`` in the base frame from a window of vertical scans.

        The window's points (placed by the estimated poses) are brought into the current
        base frame and segmented into planes; each vertical wall plane is a further
        observation of a wall line the horizontal scanner maps (one landmark, two
        sensors). Floor and ceiling planes are returned separately, for the map.
        """
        pts = np.vstack(window)
        if len(pts) < 3:
            return [], []
        c, s_ = np.cos(pose[2]), np.sin(pose[2])
        dx, dy = pts[:, 0] - pose[0], pts[:, 1] - pose[1]
        local = np.column_stack([c * dx + s_ * dy, -s_ * dx + c * dy, pts[:, 2]])
        planes = self.planes.extract(local, self.plane_rng, viewpoint=np.array([0.0, 0.0, 1.0]))
        obs, level = [], []
        for plane in planes:
            if plane.kind != "wall":
                level.append(plane)
                continue
            line = wall_plane_to_line(plane)
            if line.rho < MIN_LINE_RHO:
                continue
            # The window's poses are estimates too: a plane fitted to them is not better
            # than the wall lines the horizontal scans give from the same stretch.
            obs.append((line.z, 4.0 * line.cov + self._line_floor, self.base_line_model))
        return obs, level

    def deskewed(self, frame: Frame, u: np.ndarray | None, dt: float) -> Scan:
        """The frame's horizontal scan deskewed with the wheel increment ``u`` over ``dt``
        (constant velocity over the sweep); the one deskew both the features and the
        scan matcher use."""
        return deskew_by_increment(frame.scan_h, u, dt, self.mount)

    def observe(self, scan: Scan) -> list[tuple[np.ndarray, np.ndarray, Any]]:
        """Landmark observations ``(z, R, model)`` of a (deskewed) horizontal scan."""
        obs = []
        extents = []
        lines = [ln for ln in self.lines.extract(scan, self.rng) if ln.rho >= MIN_LINE_RHO]
        for z, cov, ends in fuse_collinear(lines, self.cfg.gate_associate):
            obs.append((z, cov + self._line_floor, self.line_model))
            extents.append(ends)
        if self.pillars is not None:
            for p in self.pillars.detect(scan):
                obs.append((p.z, p.cov + self._point_floor, self.point_model))
                extents.append(np.vstack([p.xy, p.xy]))
        # Where each observation lay in the sensor frame, for the map's provenance.
        self.last_extents = extents
        return obs

    def _known_decisions(self, filt: EkfFilter, obs, truth_pose) -> list[tuple[int, int | None]]:
        """Ground-truth identities (the ablation): (observation index, true id or None)."""
        out = []
        sensor = compose(truth_pose, self.mount)
        for i, (z, _, model) in enumerate(obs):
            # By kind, not identity: replayed observations carry another run's models.
            if model.kind == "line":
                best, best_d = None, math.inf
                for j, (rho, alpha) in enumerate(self.truth_lines):
                    r, a = line_in_frame(rho, alpha, sensor)
                    d = abs(r - z[0]) / 0.05 + abs(wrap_angle(a - z[1])) / np.radians(2.0)
                    if d < best_d:
                        best, best_d = j, d
                out.append((i, ("line", best) if best_d < 2.0 else None))
            else:
                pts = self.truth_points if self.truth_points is not None else np.zeros((0, 2))
                xy = compose(sensor, [z[0] * np.cos(z[1]), z[0] * np.sin(z[1]), 0.0])[:2]
                d = np.hypot(*(pts - xy).T) if len(pts) else np.array([])
                j = int(np.argmin(d)) if d.size else -1
                out.append((i, ("point", j) if d.size and d[j] < 0.2 else None))
        return out

    # ------------------------------------------------------------------ odometry

    def _scan_matching(
        self, scan: Scan, u: np.ndarray, q: np.ndarray, k: int, events, span: int = 1
    ):
        """The control input from scan matching alone or fused with the wheels.

        Fused: the information-weighted average of the two increments (both in the
        previous base frame), ``Q = (Q_w^-1 + Q_s^-1)^-1``, ``u = Q (Q_w^-1 u_w + Q_s^-1
        u_s)`` — along a featureless corridor the scan's variance is large on the
        corridor axis and the wheels dominate there, across it the scan does. A scan
        increment that is not ok, or that the wheels' contradict beyond the
        ``icp_gate`` chi-square quantile of ``(u_s - u_w)ᵀ (S_s + Q_w)^-1 (u_s - u_w)``
        (3 DoF, ``S_s`` the scan's one-step covariance), is a failed match: the wheels
        alone drive that step (an event says so).

        Returns
        -------
        u : (3,) float — the control input; q : (3, 3) float — its covariance;
        weight : (3,) float — the scan's weight per axis (x, y, theta of the base), the
        diagonal of ``Q Q_s^-1`` (0: wheels only, 1: scan only), for the log.

        ``span`` is the number of frames the increment spans (``slam.step_period``). The
        scan's drift-rate covariance ``Q_s`` is calibrated per frame (its errors summed
        over a second of frames, see ``icp.cov_scale``), so an increment over ``span``
        frames carries ``span`` times it, as the compounded wheel increments do: the
        balance between the two stays the one measured at every frame.

        With ``slam.wheel_calibration`` the wheel increment first has the biases
        learned so far removed (:class:`~pcslam.odometry.calibration.WheelCalibration`),
        and each accepted scan match teaches the calibration with the raw increment.
        """
        raw, raw_q = u, q
        u, q = self._calibrated(u, q)
        inc = self.icp.step(scan, u, span)
        if not inc.ok:
            events.append(
                {"step": k, "kind": "icp", "message": f"scan matching failed ({inc.status})"}
            )
            return u, q, np.zeros(3)
        cov = span * np.asarray(inc.cov)
        if self.cfg.odometry == "icp":
            return np.asarray(inc.delta, dtype=float), cov, np.ones(3)
        # The check compares this one step's errors (the scan's step covariance), not the
        # drift-rate covariance the filter integrates.
        step = inc.cov if inc.step_cov is None else inc.step_cov
        check = fuse_increments(u, q, inc.delta, step)
        delta = inc.delta
        gate = _chi2(self.cfg.icp_gate, 3)
        if check.d2 > gate and inc.retry_delta is not None:
            # The last match was rejected and replaced by the wheels' step; if this one,
            # measured from there, is rejected too, the wheels were the wrong one (a
            # slip): measured from the last registration it may agree again.
            retry = fuse_increments(u, q, inc.retry_delta, step)
            if retry.d2 <= gate:
                check, delta = retry, inc.retry_delta
        if check.d2 > gate:
            events.append(
                {
                    "step": k,
                    "kind": "icp",
                    "message": f"scan matching disagrees with the wheels (d2 {check.d2:.0f} "
                    "on 3 DoF); wheels used",
                }
            )
            if self.cfg.icp_reject_resets:
                self.icp.replace_last(u)
            return u, q, np.zeros(3)
        fused = fuse_increments(u, q, delta, cov)
        if self.calibration is not None:
            self.calibration.update(raw, raw_q, delta, cov)
        return fused.delta, fused.cov, fused.weight

    def _n_landmarks(self, filt: EkfFilter) -> int:
        """How many landmarks the filter holds (its odometry frame and wheel states are
        none)."""
        return len(self._landmark_ids(filt))

    def _landmark_ids(self, filt: EkfFilter) -> list[int]:
        """The filter's landmarks: ids >= 0 (the scan matcher's odometry frame and the
        wheels' calibration states have negative ones)."""
        return [i for i in filt.landmark_ids if i >= 0]

    def _match_pose(
        self, scan: Scan, u, q, span: int = 1
    ) -> tuple[IcpPose, np.ndarray, np.ndarray]:
        """``slam.icp_model: pose``: register ``scan`` (the wheel increment ``u`` over
        ``span`` frames its guess) and keep the increment with the scan matcher's pose
        after it. Returns that and the wheel increment and covariance the filter
        predicts with: ``u`` and ``q`` (also with the calibration in the filter's state,
        :class:`WheelStates`, which corrects them itself), or with
        ``slam.wheel_calibration_model: correction`` ``u`` with the biases learned so far
        removed and ``q`` widened by what the calibration does not know yet (its sigmas on
        the step), so a young calibration does not make the wheels look exact. The guess
        is the corrected ``u`` either way; each registration that is ok teaches the
        least-squares calibration with the raw ``u``."""
        if self._wheel_states:  # the filter corrects the wheels with its own estimate
            guess, u_pred, q_pred = self.calibration.correct(u), u, q
        else:
            guess, q_pred = self._calibrated(u, q)
            u_pred = guess
        inc = self.icp.step(scan, guess, span)
        if self.calibration is not None and inc.ok:
            self.calibration.update(u, q, inc.delta, span * np.asarray(inc.cov))
        shared = None
        if self.cfg.deskew_icp and DeskewTwist.prior(self.cfg) is not None:
            shared = pose_deskew_jacobian(scan, self.mount)
        pose = np.asarray(self.icp.pose, dtype=float).copy()
        return IcpPose(inc, pose, shared), u_pred, q_pred

    def _calibrated(self, u, q) -> tuple[np.ndarray, np.ndarray]:
        """The wheel increment with the calibration's biases removed, and its covariance
        widened by what the calibration does not know yet (its sigmas on this step), so
        a young calibration does not make the wheels look exact (``u``, ``q`` unchanged
        without ``slam.wheel_calibration``)."""
        if self.calibration is None:
            return u, q
        guess = self.calibration.correct(u)
        s_scale, s_turn, s_bias = self.calibration.sigma
        d = abs(float(guess[0]))
        q = np.array(q, dtype=float)
        q[0, 0] += (s_scale * d) ** 2
        q[2, 2] += (s_turn * abs(float(guess[2])) + s_bias * d) ** 2
        return guess, q

    # ------------------------------------------------------------------ the loop

    def run(
        self,
        frames: Iterable[Frame],
        *,
        total: int | None = None,
        progress: Callable[[int, int], None] | None = None,
        fixed_map: list[dict[str, Any]] | None = None,
        replay: list[FrameInputs] | None = None,
    ) -> SlamResult:
        """Run the filter over a sequence of frames (time-ordered).

        Parameters
        ----------
        frames : iterable of Frame
        total : int, optional — number of frames, for ``progress``.
        progress : callable ``(done, total)``, optional
        fixed_map : list of dict, optional — landmarks in the form of
            :attr:`SlamResult.landmarks`. When given, the filter localises against them
            (a :class:`FixedMapFilter`): they are never updated and no landmark is added.
        replay : list of FrameInputs, optional — a previous run's :attr:`SlamResult.inputs`
            over the same frames: its motion inputs and observations are used instead of
            scan matching and feature extraction again.

        With ``slam.workers`` > 1 (and no ``replay``) the scan matching and the feature
        extraction run in worker processes ahead of the filter
        (:class:`pcslam.frontend.ParallelFrontEnd`), with the same result.
        """
        from pcslam.parallel import one_blas_thread

        self.calibration = self._new_calibration()  # before a worker gets a copy
        with one_blas_thread():
            return self._run_workers(frames, total, progress, fixed_map, replay)

    def _run_workers(self, frames, total, progress, fixed_map, replay) -> SlamResult:
        kw = dict(total=total, progress=progress, fixed_map=fixed_map, replay=replay)
        n = total if total is not None or not hasattr(frames, "__len__") else len(frames)
        workers = slam_workers(self.cfg.workers, n)
        if replay is None and workers > 1:
            if self.icp is not None and self.icp_factory is None:
                if self.cfg.workers != "auto":
                    log.warning(
                        "slam.workers is %s but the scan matcher was given ready-made (no "
                        "icp_factory to build one in a worker): running serially",
                        self.cfg.workers,
                    )
            else:
                from pcslam.frontend import ParallelFrontEnd

                with ParallelFrontEnd(self, workers) as front:
                    return self._run(front.feed(frames), **kw, front=front)
        return self._run(frames, **kw)

    def _run(self, frames, *, total, progress, fixed_map, replay, front=None) -> SlamResult:
        """:meth:`run`; with ``front``, the front end comes from its workers."""
        cfg = self.cfg
        defer_icp = cfg.icp_pose_update == "after_landmarks"
        if fixed_map is not None and cfg.association == "known":
            raise PcslamError(
                "localising against a fixed map needs association 'nn' or 'jcbb' (the "
                "map's ids are not the world's)."
            )
        filt: EkfFilter | None = None
        tentative = TentativeList.from_config(cfg)
        assoc = jcbb if cfg.association == "jcbb" else nearest_neighbour
        stamps, poses, covs, odo, truth, zs = [], [], [], [], [], []
        rec: dict[str, list] = {
            k: []
            for k in (
                "n_landmarks",
                "n_observed",
                "n_matched",
                "n_new",
                "n_ambiguous",
                "nis",
                "nis_dof",
                "correction",
                "gain_robot",
                "scan_weight",
                "filter_step",
            )
        }
        times_seen: dict[int, int] = {}
        sightings: list[tuple[int, int, np.ndarray]] = []
        matches: list[tuple[int, int, int]] = []
        window: list[np.ndarray] = []
        innovations: list[tuple[float, ...]] = []
        floor_ceiling: list[dict[str, Any]] = []
        n_planes = n_plane_updates = 0
        events: list[dict[str, Any]] = []
        inputs: list[FrameInputs] = []
        calibration = None  # a worker's wheel calibration: its last (params, steps)
        wheels: WheelStates | None = None

        def keep(frame: Frame, pose, cov, frame_inputs: FrameInputs, values: dict) -> None:
            inputs.append(frame_inputs)
            stamps.append(frame.stamp)
            poses.append(pose)
            covs.append(cov)
            odo.append(np.asarray(frame.odom.pose, dtype=float))
            truth.append(None if frame.truth is None else np.asarray(frame.truth.pose))
            zs.append(frame.odom.z)
            for key in rec:
                rec[key].append(values[key])
            if progress is not None and (frame_k := len(stamps) - 1) % 50 == 0:
                progress(frame_k + 1, total or 0)

        # The sweep's slip is carried into the motion only where the motion is the
        # wheels' own: the scan matcher's increments fused into it (icp_model
        # 'increment', or scan matching alone) are not the wheels' error, and taking the
        # wheels' first-frame noise out of their smaller covariance left it negative (the
        # room: 550 numerical events, the pose kilometres off).
        wheels_motion = self.icp is None or self._pose_model

        def motion_input(u, q, st: FrameStep):
            """The motion since the last step as the filter takes it: ``(u, q, depends)``,
            with the last step's sweep error (:meth:`DeskewTwist.carry`) and the wheels'
            calibration (:class:`WheelStates`) where they are states."""
            deps = []
            if deskew is not None and wheels_motion:
                u, q_moved, dep = deskew.carry(filt, u, q, st.first_u, st.first_q)
                if dep is not None:
                    deps.append(dep)
            else:
                q_moved = q
            if wheels is not None:
                u, dep = wheels.input(filt, u, q)
                deps.append(dep)
            return u, q_moved, deps or None

        for st in schedule(cfg, frames):
            k, frame = st.k, st.frame
            cached = None
            if replay is not None:
                if k >= len(replay):
                    raise PcslamError(
                        f"replay has {len(replay)} frames but the dataset has more: replay "
                        "the inputs of a run over the same frames."
                    )
                cached = replay[k]
            scan_weight = np.zeros(3)
            scan = frame.scan_h
            u = q = meas = None
            ext = None  # this frame's front end from the workers
            if filt is None:
                if front is not None:
                    ext = front.result(k)
                elif self.icp is not None and cached is None:
                    self.icp.step(frame.scan_h)  # the first scan starts the ICP's map
                filt = (EkfFilter if fixed_map is None else FixedMapFilter)(
                    frame.odom.pose,
                    np.diag(np.square(cfg.initial_pose_sigma)),
                    divergence_steps=cfg.divergence_steps,
                )
                pose_odo = None
                if self._pose_model:
                    # The scan matcher's odometry frame starts at the first pose, exactly.
                    pose_odo = PoseOdometry(cfg)
                    pose_odo.start(filt)
                wheels = WheelStates(cfg, filt) if self._wheel_states else None
                deskew = None
                if DeskewTwist.prior(cfg) is not None:
                    deskew = DeskewTwist(cfg, filt, self.mount)
                for lm in fixed_map or ():
                    filt.add_landmark(
                        landmark_mean(lm), np.asarray(lm["covariance"]), lm["type"], int(lm["id"])
                    )
                    times_seen[int(lm["id"])] = 0
            else:
                if st.note is not None:
                    events.append({"step": k, "kind": "odometry", "message": st.note})
                    if st.jump:
                        log.warning("frame %d: %s", k, st.note)
                if not st.step:
                    # Not a filter step: the pose is the last estimate moved by the wheels
                    # (predicted, with its covariance), the filter is left as it is.
                    u_idle, q_idle, depends = motion_input(st.u, st.q, st)
                    if depends is None:
                        pose, cov = compound(filt.pose, filt.pose_cov, u_idle, q_idle)
                    else:
                        pose, cov = filt.preview(u_idle, q_idle, depends)
                    idle = {key: 0 for key in rec} | {
                        "n_landmarks": self._n_landmarks(filt),
                        "nis": 0.0,
                        "correction": np.zeros(3),
                        "gain_robot": 0.0,
                        "scan_weight": np.zeros(3),
                        "filter_step": False,
                    }
                    keep(
                        frame,
                        pose,
                        0.5 * (cov + cov.T),
                        FrameInputs(None, None, np.zeros(3), None, None),
                        idle,
                    )
                    if self.planes is not None:
                        window.append(self.vertical_points(frame, pose))
                    continue
                u, q = st.u, st.q
                if cached is not None:
                    u, q, scan_weight = cached.u, cached.q, cached.scan_weight
                    meas = cached.icp
                elif front is not None:
                    ext = front.result(k)
                    meas = ext.get("icp_pose")
                    calibration = ext.get("calibration", calibration)
                    if "u_pose" in ext:
                        u, q = ext["u_pose"], ext["q_pose"]
                    if "u" in ext:
                        u, q, scan_weight = ext["u"], ext["q"], ext["scan_weight"]
                        events.extend(ext["events"])
                    if st.landmarks and "obs" not in ext:
                        # The workers match scans only: this process extracts the features
                        # from the scan they deskewed.
                        scan = ext["scan"]
                else:
                    scan = self.deskewed(frame, st.deskew_u, st.deskew_dt)
                    if self._pose_model:
                        meas, u, q = self._match_pose(scan, u, q, st.span)
                    elif self.icp is not None:
                        u, q, scan_weight = self._scan_matching(scan, u, q, k, events, st.span)
                # (u, q are kept as the step's inputs: the raw wheels with WheelStates)
                u_pred, q_pred, depends = motion_input(u, q, st)
                filt.predict(u_pred, q_pred, depends)
                if deskew is not None:
                    # This scan's deskew error, shared by its scan matcher's pose and its
                    # landmarks, is not yet known.
                    deskew.start(filt, st)
                if pose_odo is not None and meas is not None:
                    scan_weight = pose_odo.step(
                        filt,
                        meas,
                        q,
                        st.span,
                        k,
                        events,
                        defer=defer_icp,
                        deskew_cov=None if deskew is None else deskew.cov,
                    )
            n_obs = n_match = n_new = n_amb = 0
            nis = 0.0
            dof = 0
            corr = np.zeros(3)
            gain = 0.0
            obs = extents = jac = None
            if st.landmarks:
                if cached is not None:
                    obs, self.last_extents = cached.obs, cached.extents
                elif ext is not None and "obs" in ext:
                    models = (self.line_model, self.point_model)
                    obs = [(z, R, models[tag]) for z, R, tag in ext["obs"]]
                    self.last_extents = ext["extents"]
                else:
                    obs = self.observe(scan)
                extents = self.last_extents
                n_obs = len(obs)
                before = filt.pose.copy()
                unmatched = []
                # What the gates and new landmarks see: each observation with its share of
                # the deskew error as noise; the updates estimate that error instead.
                gated, shared = obs, [None] * n_obs
                if deskew is not None:
                    if cached is not None and cached.deskew is not None:
                        jac = cached.deskew  # a replay: the frames' scans are gone
                    else:
                        jac = deskew.jacobians(frame.scan_h, obs, extents)
                    gated = [
                        (z, deskew.marginal(R, b), m) for (z, R, m), b in zip(obs, jac, strict=True)
                    ]
                    shared = [(DeskewTwist.ID, b) for b in jac]
                if cfg.association == "known":
                    pairs = self._known_decisions(filt, obs, frame.truth.pose)
                    for i, key in pairs:
                        if key is None:
                            n_amb += 1
                            continue
                        z, R, model = obs[i]
                        if key in self._known:
                            lm_id = self._known[key]
                            d2 = filt.innovation(lm_id, *gated[i]).d2
                            if d2 > _chi2(cfg.gate_associate, model.dim):
                                # The true landmark, but an observation the validation
                                # gate rejects: nearest neighbour would not apply it either.
                                n_amb += 1
                                continue
                            res = filt.update(lm_id, z, R, model, shared[i])
                            if res.applied:
                                matches.append((k, i, lm_id))
                            n_match += 1
                            nis += res.nis
                            dof += model.dim
                            gain = max(gain, float(np.linalg.norm(res.K_robot)))
                            times_seen[lm_id] += 1
                        else:
                            self._known[key] = filt.augment(*gated[i])
                            times_seen[self._known[key]] = 1
                            n_new += 1
                else:
                    decisions = assoc(
                        filt, gated, self._landmark_ids(filt), cfg.gate_associate, cfg.gate_new
                    )
                    for d in decisions:
                        z, R, model = obs[d.obs]
                        if d.kind == "match":
                            res = filt.update(d.lm_id, z, R, model, shared[d.obs])
                            sightings.append((k, d.lm_id, self.last_extents[d.obs]))
                            if res.applied:
                                matches.append((k, d.obs, d.lm_id))
                                innovations.append((k, d.lm_id, *res.nu[:2], res.nis))
                                n_match += 1
                                nis += res.nis
                                dof += model.dim
                                gain = max(gain, float(np.linalg.norm(res.K_robot)))
                                times_seen[d.lm_id] = times_seen.get(d.lm_id, 0) + 1
                        elif d.kind == "new":
                            unmatched.append(gated[d.obs])
                            n_new += 1
                        else:
                            n_amb += 1
                    if fixed_map is None:
                        for p in tentative.step(filt.pose, filt.pose_cov, unmatched):
                            lm_id = filt.augment(p.z, p.R, p.model)
                            times_seen[lm_id] = p.sightings
                    # Only matches count as accepted: a diverged filter sees everything as new.
                    filt.record_gating(n_obs - n_amb, n_match)
                if self.planes is not None:
                    window.append(self.vertical_points(frame, filt.pose))
                    if len(window) >= self.plane_window:
                        p_obs, level = self.plane_observations(window, filt.pose)
                        window.clear()
                        n_planes += len(p_obs) + len(level)
                        floor_ceiling.extend(
                            {"step": k, "kind": pl.kind, "normal": pl.normal.tolist(), "d": pl.d}
                            for pl in level
                        )
                        lines_only = [
                            i for i in filt.landmark_ids if filt.layout.kind_of(i) == "line"
                        ]
                        for d in nearest_neighbour(
                            filt, p_obs, lines_only, cfg.gate_associate, cfg.gate_new
                        ):
                            if d.kind == "match":
                                z, R, model = p_obs[d.obs]
                                if filt.update(d.lm_id, z, R, model).applied:
                                    n_plane_updates += 1
                corr = filt.pose - before
                corr[2] = wrap_angle(corr[2])
            if pose_odo is not None and pose_odo.pending is not None:
                scan_weight = pose_odo.update(filt, events)
            values = {
                "n_landmarks": self._n_landmarks(filt),
                "n_observed": n_obs,
                "n_matched": n_match,
                "n_new": n_new,
                "n_ambiguous": n_amb,
                "nis": nis,
                "nis_dof": dof,
                "correction": corr,
                "gain_robot": gain,
                "scan_weight": scan_weight,
                "filter_step": True,
            }
            step_inputs = FrameInputs(
                u=u,
                q=q,
                scan_weight=scan_weight,
                obs=obs,
                extents=extents,
                icp=meas,
                deskew=jac,
            )
            keep(frame, filt.pose.copy(), filt.pose_cov.copy(), step_inputs, values)
        if filt is None:
            raise PcslamError("the dataset yielded no frames: nothing to run SLAM on.")
        if progress is not None:
            progress(len(stamps), total or len(stamps))
        for ev in filt.events:
            events.append({"step": ev.step, "kind": ev.kind, "message": ev.message})
        if front is None and self.calibration is not None:
            calibration = (self.calibration.params, self.calibration.steps)
        message = None
        if wheels is not None:
            self.wheel_estimate = mean, cov = wheels.estimate(filt)
            (scale, turn, bias), sd = mean, np.sqrt(np.diag(cov))
            message = (
                f"wheel calibration estimated with the map: distance scale {100 * scale:+.2f} "
                f"± {100 * sd[0]:.2f} %, turn scale {100 * turn:+.2f} ± {100 * sd[1]:.2f} %, "
                f"heading bias {math.degrees(bias):+.3f} ± {math.degrees(sd[2]):.3f} deg/m"
            )
        elif calibration is not None:
            (scale, turn, bias), used = calibration
            message = (
                f"wheel calibration from {used} scan-matched steps: distance scale "
                f"{100 * scale:+.2f} %, turn scale {100 * turn:+.2f} %, heading bias "
                f"{math.degrees(bias):+.3f} deg/m (removed from the wheel increments)"
            )
        if message is not None:
            log.info(message)
            events.append({"step": len(stamps) - 1, "kind": "odometry", "message": message})
        # A frame between filter steps moved under the next step's motion input: its scan
        # weight is that step's (none after the last step).
        weight = np.zeros(3)
        for i in range(len(stamps) - 1, -1, -1):
            if rec["filter_step"][i]:
                weight = rec["scan_weight"][i]
            else:
                rec["scan_weight"][i] = weight
        has_truth = all(t is not None for t in truth)
        landmarks = []
        for lm_id in self._landmark_ids(filt):
            mean, cov = filt.landmark(lm_id)
            kind = filt.layout.kind_of(lm_id)
            if kind == "line":
                mean, cov = LineModel.hessian_form(mean, cov)
            params = (
                {"rho": float(mean[0]), "alpha": float(mean[1])}
                if kind == "line"
                else {"x": float(mean[0]), "y": float(mean[1])}
            )
            landmarks.append(
                {
                    "id": int(lm_id),
                    "type": kind,
                    "params": params,
                    "covariance": np.asarray(cov).tolist(),
                    "times_seen": int(times_seen.get(lm_id, 0)),
                }
            )
        return SlamResult(
            stamps=np.asarray(stamps),
            poses=np.asarray(poses),
            covs=np.asarray(covs),
            odometry=np.asarray(odo),
            truth=np.asarray(truth, dtype=float) if has_truth else None,
            z=np.asarray(zs),
            landmarks=landmarks,
            log={
                **{k: np.asarray(v) for k, v in rec.items()},
                "innovations": np.array(innovations, dtype=float).reshape(-1, 5),
            },
            events=events,
            planes={
                "segmented": n_planes,
                "wall_updates": n_plane_updates,
                "floor_ceiling": floor_ceiling,
            },
            sightings=np.array(
                [[f, lm, *ext.ravel()] for f, lm, ext in sightings], dtype=float
            ).reshape(-1, 6),
            inputs=inputs,
            matches=np.array(matches, dtype=int).reshape(-1, 3),
        )


@dataclass(frozen=True, eq=False)
class IcpPose:
    """One registration as ``slam.icp_model: pose`` takes it: the scan matcher's
    increment and its pose in its own odometry frame after it."""

    inc: IcpIncrement
    pose: np.ndarray
    #: ``(3, 2)``: the registered pose's share of the deskew's error, per unit error of
    #: the twist (:func:`~pcslam.features.deskew.pose_deskew_jacobian`, base frame);
    #: None without :class:`DeskewTwist`.
    deskew: np.ndarray | None = None


def _mapped(M: np.ndarray, cov: np.ndarray, factors) -> np.ndarray:
    """``M D^1/2 cov D^1/2 Mᵀ``: ``cov`` scaled per axis by ``factors`` (3,), which keeps
    its correlations and its definiteness, then mapped by ``M`` (one factor: exactly
    ``factor * (M cov Mᵀ)``)."""
    f = np.asarray(factors, dtype=float)
    if np.all(f == f[0]):
        return float(f[0]) * (M @ cov @ M.T)
    d = np.sqrt(f)
    return M @ (d[:, None] * cov * d[None, :]) @ M.T


#: The share of the scan matcher's frame drift kept at a standstill
#: (:meth:`PoseOdometry.travel_share`).
STANDSTILL_DRIFT = 0.1


class PoseOdometry:
    """The filter's side of ``slam.icp_model: pose``: the scan matcher's odometry frame
    as three states of the EKF (:class:`~pcslam.ekf.OdometryFrameModel`, id -1).

    Each step predicts with the wheels, lets the frame drift (``icp_pose_drift`` times
    the increment covariance, per axis of the robot frame and per frame the step spans,
    less while it moves slowly, ``icp_pose_drift_travel``: a random walk), then updates
    with the scan matcher's pose, whose own error against its local map is the
    observation noise (the factor :class:`JitterEstimate` gives, times the same
    covariance, in the registered pose's frame). So a registration's
    error counts once; fused as increments, it entered one increment and left with the
    next, which the filter cannot represent once the gate rejects one of the two or the
    weights change between them (corridor_loop, README). A pose the gate (``icp_gate``,
    3 DoF) rejects is skipped; the ``icp_reanchor_after``-th in a row re-anchors the
    frame at the current estimate (the scan matcher jumped). A re-anchoring keeps the
    estimate's error of the moment for good, so it waits for a disagreement that lasts:
    at the second rejection in a row, the mine's rough walls (heavy-tailed registration
    errors) had it re-anchor every few seconds and its heading ratchet to 1 degree off
    while the scan matcher's stayed within 0.03. A failed registration moved the scan
    matcher by the wheels: the frame takes the wheels' noise.
    """

    #: The odometry frame's id in the filter's layout (landmarks have ids >= 0).
    ID = -1

    def __init__(self, cfg: SlamConfig) -> None:
        self.cfg = cfg
        self.model = OdometryFrameModel()
        self.jitter = JitterEstimate(cfg.icp_pose_jitter, cfg.icp_pose_adapt)
        self.rejected = 0
        # (z, R, step, the Jacobian on DeskewTwist's states or None)
        self.pending: tuple[np.ndarray, np.ndarray, int, np.ndarray | None] | None = None
        self.deskew_cov: np.ndarray | None = None  # the deskew states' prior at this step

    def travel_share(self, delta, span: int) -> float:
        """The share of ``icp_pose_drift`` an increment ``delta`` over ``span`` frames
        takes (``icp_pose_drift_travel``; 1 where it is 0). A standing scan matcher
        registers against the map it has, which does not move; driving, it extends the
        map from its own estimate and so drifts. Per scan, the office's first seconds
        (the robot speeding up from rest) gave the map's rotation twice its spread over
        runs (README, Consistency). At a standstill a tenth is kept."""
        per_frame = self.cfg.icp_pose_drift_travel
        if per_frame <= 0.0:
            return 1.0
        moved = math.hypot(float(delta[0]), float(delta[1])) / (per_frame * max(span, 1))
        return min(max(moved, STANDSTILL_DRIFT), 1.0)

    def start(self, filt: EkfFilter) -> None:
        """Add the frame: the scan matcher starts at zero at the filter's first pose."""
        filt.augment(np.zeros(3), np.eye(3) * 1e-12, self.model, lm_id=self.ID)

    def step(
        self,
        filt: EkfFilter,
        meas: IcpPose,
        q,
        span: int,
        k: int,
        events,
        defer: bool = False,
        deskew_cov: np.ndarray | None = None,
    ) -> np.ndarray:
        """Update the filter, predicted to this step by the wheels (``q`` their noise
        since the last step), with ``meas``; with ``defer``, the update waits for
        :meth:`update` (``slam.icp_pose_update: after_landmarks``: the step's landmarks
        update first). ``deskew_cov``: this step's deskew states' prior
        (:attr:`DeskewTwist.cov`; None: no such states, the scan's share is left out).

        Returns
        -------
        (3,) float — the share of the robot's predicted variance per axis that the
        scan's update removed (0: none, and with ``defer``), the scan weight of the log.
        """
        cfg, inc = self.cfg, meas.inc
        self.pending = None
        self.deskew_cov = deskew_cov
        frame = filt.x[filt.layout.slice_of(self.ID)]
        jac = OdometryFrameModel.drift_jacobian(frame, filt.pose)
        if not inc.ok:
            events.append(
                {"step": k, "kind": "icp", "message": f"scan matching failed ({inc.status})"}
            )
            self.jitter.skip()
            filt.diffuse(self.ID, jac @ np.asarray(q) @ jac.T)
            return np.zeros(3)
        cov = np.asarray(inc.cov, dtype=float)
        shared = None if self.deskew_cov is None else meas.deskew
        # The factors learned keep the deskew's share too (it is white from scan to scan,
        # so it is in the increments' second differences): counted twice, with
        # DeskewTwist's. Taken out of them, the heading at the filter's steps was
        # over-confident (README, Consistency).
        jitter = self.jitter.update(inc.delta, cov)
        drift = span * np.asarray(cfg.icp_pose_drift) * self.travel_share(inc.delta, span)
        filt.diffuse(self.ID, _mapped(jac, cov, drift))
        z = meas.pose
        rot = motion_jacobians(z, np.zeros(3))[1]  # the registered pose's frame -> odometry
        R = _mapped(rot, cov, jitter)
        self.pending = (z, 0.5 * (R + R.T), k, None if shared is None else rot @ shared)
        return np.zeros(3) if defer else self.update(filt, events)

    def update(self, filt: EkfFilter, events) -> np.ndarray:
        """The update :meth:`step` left pending (nothing pending: zeros): the gate, a
        skip or a re-anchoring, or the scan matcher's pose; returns the scan weight."""
        if self.pending is None:
            return np.zeros(3)
        (z, R, k, shared), self.pending = self.pending, None
        cfg = self.cfg
        depends = None if shared is None else (DeskewTwist.ID, shared)
        inn = filt.innovation(self.ID, z, R, self.model, depends)
        if inn.d2 > _chi2(cfg.icp_gate, 3):
            self.rejected += 1
            again = self.rejected >= cfg.icp_reanchor_after
            events.append(
                {
                    "step": k,
                    "kind": "icp",
                    "message": f"scan matching disagrees with the estimate (d2 {inn.d2:.0f} "
                    "on 3 DoF); " + ("the odometry frame re-anchored" if again else "skipped"),
                }
            )
            if again:
                if shared is not None:  # re-anchored, the frame keeps the deskew's error too
                    R = DeskewTwist.with_share(R, shared, self.deskew_cov)
                filt.reanchor(self.ID, z, R, self.model)
                self.rejected = 0
            return np.zeros(3)
        self.rejected = 0
        before = np.diag(filt.pose_cov)
        filt.update(self.ID, z, R, self.model, depends)
        return np.clip(1.0 - np.diag(filt.pose_cov) / np.maximum(before, 1e-300), 0.0, 1.0)


class WheelStates:
    """The wheels' calibration ``(scale, turn, bias)`` (see
    :mod:`pcslam.odometry.calibration`) as three states of the EKF (id -2, kind
    ``wheels``; ``slam.wheel_calibration_model: state``).

    Each wheel increment is corrected with their current mean, and the filter predicts
    with the correction's Jacobian (:meth:`~pcslam.ekf.EkfFilter.predict`'s ``depends``),
    so the error an unknown calibration puts into the pose stays correlated with it, and
    with the landmarks mapped meanwhile. They start at zero with
    ``slam.wheel_calibration_prior`` and no correlation, are constant (no process noise),
    and are learned from every observation through those correlations: the scan
    matcher's pose and the landmarks.

    Why not the least-squares estimate removed from the increments (``correction``):
    its uncertainty can only widen the increments' noise, as white noise, and a map
    built meanwhile keeps that width for good. Office, 10 runs (README, *Consistency*):
    with the widening the position's NEES was 0.65 of 2 all along, without it (prior
    sigmas of 0.2 %) 3.3 over the first tenth of the route, where the wheels' 0.5 %
    error was not yet known; as states, 0.77 and flat (0.7-0.9 by tenth), at a mean ATE
    of 0.0023 m against 0.0024 and 0.0029 m.
    """

    ID = -2
    KIND = "wheels"
    #: A turn below this many of its own sigmas teaches no turn scale (see :meth:`input`).
    TURN_SIGMAS = 5.0

    def __init__(self, cfg: SlamConfig, filt: EkfFilter) -> None:
        prior = np.asarray(cfg.wheel_calibration_prior, dtype=float)
        filt.add_landmark(np.zeros(3), np.diag(prior**2), self.KIND, self.ID)

    def input(self, filt: EkfFilter, u, q) -> tuple[np.ndarray, tuple[int, np.ndarray]]:
        """The wheel increment ``u`` (covariance ``q``) corrected with the current
        estimate, and the ``depends`` of :meth:`~pcslam.ekf.EkfFilter.predict` for it.

        The turn scale's column of the Jacobian is the wheels' turn, noise included: where
        the noise is most of it (driving straight), every scan match would pull the
        estimate towards shrinking the noise (errors in the regressor; on the office the
        turn scale ran to +33 % over 25 s of straight driving, the truth 0, and 3 runs of
        10 diverged), so it is left out below ``TURN_SIGMAS`` sigmas of the step's turn
        (at 3, the few noise-only turns above it still took a straight drive's estimate
        to +7 %: tests/test_slam.py)."""
        params = filt.x[filt.layout.slice_of(self.ID)]
        jac = correct_jacobian(u, params)
        if abs(float(u[2])) < self.TURN_SIGMAS * math.sqrt(max(float(q[2, 2]), 0.0)):
            jac[:, 1] = 0.0
        return correct(u, params), (self.ID, jac)

    def estimate(self, filt: EkfFilter) -> tuple[np.ndarray, np.ndarray]:
        """Their mean ``(3,)`` and covariance ``(3, 3)``."""
        return filt.landmark(self.ID)


class DeskewTwist:
    """The error of the twist that deskewed a landmark step's scan, ``(e_v m/s, e_w
    rad/s)``, as two states of the EKF (id -3, kind ``deskew``;
    ``slam.deskew_twist_sigma``).

    The scan is deskewed with a wheel twist (:meth:`SlamLoop.deskewed`; the last frame's
    or, ``slam.deskew_motion: sweep``, the sweep's own); the sweep's true motion differs
    from it by that frame's slip. Every beam of the scan
    is then placed ``tau`` times that error off (``tau`` its time in the sweep), so all
    of the scan's lines turn together, each by its own ``tau``: one error, not one per
    line. Counted as independent, the scan's four or five lines (office) told the
    heading up to 1.5 times more than they knew (README, *Consistency*).

    So each filter step starts the two states afresh (zero, the configured sigma, no
    correlation: :meth:`~pcslam.ekf.EkfFilter.renew`), every observation of the scan
    updates with its Jacobian on them (``depends`` of
    :meth:`~pcslam.ekf.EkfFilter.update`): a line's from its beams
    (:func:`~pcslam.features.deskew.line_deskew_jacobian`), a pillar's from the sensor
    offset at its beam's time (its model's
    :meth:`~pcslam.ekf.models.MeasurementModel.sensor_jacobian` times
    :func:`~pcslam.features.deskew.deskew_offset_jacobian`), and with
    ``slam.deskew_icp`` the scan matcher's pose of the same scan, from the rigid motion
    its registration makes of the beams' offsets
    (:func:`~pcslam.features.deskew.pose_deskew_jacobian`, :class:`PoseOdometry`).
    Without that last one the scan matcher's pose and the lines tell the heading the
    same deskew error twice: at the office's turns the heading NEES at the filter's
    steps is 2.3-3 of 1 (README, *Consistency*).
    The association and the landmarks that enter the map see each observation's own
    share of the error as noise (:meth:`marginal`).
    """

    ID = -3
    KIND = "deskew"
    #: The increment's error per unit error of the twist (forward, turn), per second.
    _TWIST = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])

    def __init__(self, cfg: SlamConfig, filt: EkfFilter, mount) -> None:
        self.configured = self.cov = self.prior(cfg)
        self.mount = mount
        self.sweep_slip = cfg.sweep_slip
        # (dt s) while the states hold the error of the sweep increment the robot moves
        # by first after this step (slam.sweep_slip), else None
        self.carried: float | None = None
        filt.add_landmark(np.zeros(2), self.cov, self.KIND, self.ID)

    def start(self, filt: EkfFilter, st: FrameStep | None = None) -> None:
        """A new scan (``st`` its place in the schedule): the error of its deskewing is
        not yet known. With ``slam.sweep_slip`` and the sweep's own increment deskewing
        it, that error is the increment's slip: its motion noise over its time squared
        (forward and turn) is the prior, and :meth:`carry` takes it into the motion
        after the step."""
        self.cov, self.carried = self.configured, None
        if self.sweep_slip and st is not None and st.deskew_q is not None:
            dt = st.deskew_dt
            q = np.asarray(st.deskew_q, dtype=float)
            self.cov = np.diag([q[0, 0], q[2, 2]]) / dt**2
            self.carried = dt
        filt.renew(self.ID, np.zeros(2), self.cov)

    def carry(self, filt: EkfFilter, u, q, first_u, first_q):
        """The motion since the last step ``u`` (covariance ``q``; ``first_u`` /
        ``first_q`` its first frame's, the last step's sweep) with that first frame's
        slip as the states estimate it: ``(u, q, depends)`` for
        :meth:`~pcslam.ekf.EkfFilter.predict` / ``preview``. The first frame's increment
        is corrected by the states' mean times its time, and its own noise along the
        track and in heading leaves ``q`` (the states carry it, with what the scan told
        of it); ``depends`` is None and ``u``, ``q`` as given when the states hold no
        such error (:meth:`start`)."""
        if self.carried is None or first_u is None or first_q is None:
            return u, q, None
        dt = self.carried
        first_u = np.asarray(first_u, dtype=float)
        first_q = np.asarray(first_q, dtype=float)
        rest = relative(first_u, u)
        fixed = first_u - dt * self._TWIST @ filt.x[filt.layout.slice_of(self.ID)]
        # q = F q1 Fᵀ + (the rest's), compounded at the raw first increment: take out
        # the first frame's along-track and heading noise, keep its lateral one.
        f_raw = motion_jacobians(first_u, rest)[0]
        gone = first_q.copy()
        gone[1, 1] = 0.0
        q = np.asarray(q, dtype=float) - f_raw @ gone @ f_raw.T
        f_x = motion_jacobians(fixed, rest)[0]
        return motion(fixed, rest), 0.5 * (q + q.T), (self.ID, -dt * f_x @ self._TWIST)

    def jacobians(self, scan: Scan, obs, extents) -> list[np.ndarray]:
        """Each observation's ``B (m, 2)``: its change per unit error of the twist.

        ``scan`` gives the beam timing (the frame's horizontal scan); ``extents`` the
        observations' sensor-frame end points, whose beams' mean time is used."""
        out = []
        for (z, _, model), ends in zip(obs, extents, strict=True):
            if model.kind == "line":
                out.append(line_deskew_jacobian(z, ends, scan, self.mount))
            else:
                tau = float(np.mean(beam_times(scan, ends)))
                out.append(model.sensor_jacobian(z) @ deskew_offset_jacobian(tau, self.mount))
        return out

    def marginal(self, R, B) -> np.ndarray:
        """An observation's covariance with its share of the error: ``R + B Σ Bᵀ``."""
        return self.with_share(R, B, self.cov)

    @staticmethod
    def prior(cfg: SlamConfig) -> np.ndarray | None:
        """The two states' covariance at each step (``slam.deskew_twist_sigma``); None
        when both sigmas are 0 (no states)."""
        sigma = np.asarray(cfg.deskew_twist_sigma, dtype=float)
        return np.diag(sigma**2) if np.any(sigma) else None

    @staticmethod
    def with_share(R, B, cov) -> np.ndarray:
        """``R + B cov Bᵀ``: an observation's covariance with its share ``B`` of the
        deskew's error."""
        return np.asarray(R, dtype=float) + B @ cov @ B.T


class JitterEstimate:
    """The scan matcher's registration error as factors on its increment covariance, one
    per axis of the robot frame (along, across, heading), learned online
    (``slam.icp_model: pose``).

    A registration's error ``j`` against its local map is white from scan to scan, so
    the scan matcher's increment carries ``j_t - j_(t-1)``. The robot's own motion is
    taken out by differencing the increments twice, ``e_t = s_t - 2 s_(t-1) +
    s_(t-2)``, which leaves ``j_t - 3 j_(t-1) + 3 j_(t-2) - j_(t-3)``: variance ``20 J``
    where ``J = S C S``, ``S = diag(sqrt(lambda))`` (``C`` the increment covariance;
    :func:`_mapped` maps it).
    Once, as first written, leaves the change of the robot's speed between registrations
    in ``e``: nothing at 40 Hz, but with ``slam.step_every: 4`` (100 ms between
    registrations) it took the office's factor to 29 where the truth gives 5.6 (twice:
    7.0; README). (The change against the wheels' increment would add the wheels' error,
    which is the larger in heading.) Each step gives ``e_i² / (20 C_ii)`` on each axis
    ``C`` constrains (the others follow the wheel guess), an estimate of ``lambda_i``;
    each factor is their running mean over about ``window`` steps, each sample clipped
    at 10 times the current factor (a bad match does not throw it), and starts at
    ``initial`` (worth a tenth of the window in samples). ``window`` 0 keeps
    ``initial``.

    Per axis, because the Hessian's shape is not the error's: office seed 0, 60 s, the
    samples' means were 6.8 along, 1.4 across and 8.1 in heading. One factor for all
    (4.13 on the office, the truth's increments 4.15; 2026-12-17) made the scan
    matcher's poses 3x too uncertain across the track and 2x too certain in heading
    (README, *Consistency*).
    """

    #: Axes of ``C`` with a larger variance (m², m², rad² alike) follow the guess.
    UNCONSTRAINED = 0.01**2
    #: The variance of ``e_t`` in units of ``J`` (the squared binomial weights 1, 3, 3, 1).
    GAIN = 20.0

    def __init__(self, initial: float, window: int) -> None:
        self.value = np.full(3, float(initial))
        self.window = int(window)
        self._last: deque[np.ndarray] = deque(maxlen=2)  # the previous two increments
        self._n = np.full(3, max(1, self.window // 10))

    def skip(self) -> None:
        """A step without a registration: the next ones have no previous to difference."""
        self._last.clear()

    def update(self, scan_delta, cov) -> np.ndarray:
        """Take one registered increment and its covariance; return the factors ``(3,)``
        for it (along, across, heading)."""
        if self.window <= 0:
            return self.value.copy()
        delta = np.asarray(scan_delta, dtype=float)
        last = tuple(self._last)
        self._last.append(delta)
        if len(last) < 2:
            return self.value.copy()
        e = delta - 2.0 * last[1] + last[0]
        e[2] = wrap_scalar(float(e[2]))
        var = self.GAIN * np.diag(np.asarray(cov, dtype=float))
        use = (var > 0.0) & (var < self.GAIN * self.UNCONSTRAINED)
        if not use.any():
            return self.value.copy()
        sample = np.minimum(e[use] ** 2 / var[use], 10.0 * self.value[use])
        self._n[use] = np.minimum(self._n[use] + 1, self.window)
        self.value[use] += (sample - self.value[use]) / self._n[use]
        return self.value.copy()


#: Frames a run needs before ``slam.workers: auto`` starts a worker (its start repays).
AUTO_WORKERS_MIN_FRAMES = 400


def slam_workers(setting: int | str, total: int | None) -> int:
    """The SLAM stage's process count for the ``slam.workers`` setting; ``"auto"``: 2 when
    the run (``total`` frames, when known) has at least :data:`AUTO_WORKERS_MIN_FRAMES`
    and a worker process would run beside this one (:func:`pcslam.parallel.can_spawn`),
    else 1."""
    from pcslam.parallel import wants_worker

    if setting != "auto":
        return int(setting)
    return 2 if wants_worker(setting, total, AUTO_WORKERS_MIN_FRAMES, "slam.workers auto") else 1


def relocalise(
    cfg: PcslamConfig,
    frames: Iterable[Frame],
    extrinsics: dict[str, np.ndarray],
    result: SlamResult,
    *,
    total: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> np.ndarray:
    """Re-estimate every pose of a run against its final landmark map (a second pass).

    The online filter never revises its past poses: the first stretch of a route was
    placed while the map was young and uncertain. This pass runs the same deskewing,
    feature extraction, odometry (``slam.odometry``) and association over the frames
    again (replaying the motion inputs and observations the online run kept in
    :attr:`SlamResult.inputs`, when it has them: the same inputs, without matching and
    extracting twice), from the same start pose, with the map of ``result`` fixed (see
    :class:`FixedMapFilter`: landmarks keep their final means and covariances and are not
    updated, no landmark is added). Ground truth is never used: ``association: known``
    falls back to nearest neighbour.

    Parameters
    ----------
    cfg : PcslamConfig — the configuration of the run that produced ``result``.
    frames : iterable of Frame — the same frames, in the same order.
    extrinsics : dict of (4, 4) float — sensor frames in the base frame.
    result : SlamResult — the online run; its ``landmarks`` are the map.
    total : int, optional — number of frames, for ``progress``.
    progress : callable ``(done, total)``, optional

    Returns
    -------
    (k, 3) float — relocalised poses ``(x, y, theta)`` (m, m, rad), one per frame, at
    the stamps ``result.stamps``.

    Raises
    ------
    PcslamError
        When the frames are not those of ``result`` (other count or stamps).
    """
    if cfg.slam.association == "known":
        cfg = cfg.model_copy(update={"slam": cfg.slam.model_copy(update={"association": "nn"})})
    slam = SlamLoop.from_config(cfg, extrinsics)
    replay = result.inputs if result.inputs and len(result.inputs) == result.stamps.size else None
    second = slam.run(
        frames, total=total, progress=progress, fixed_map=result.landmarks, replay=replay
    )
    if second.stamps.shape != result.stamps.shape or not np.array_equal(
        second.stamps, result.stamps
    ):
        raise PcslamError(
            f"relocalise got {second.stamps.size} frames whose stamps differ from the "
            f"{result.stamps.size} of the SLAM result: pass the frames the result came from."
        )
    return second.poses


def save_slam(result: SlamResult, out: str | Path, cfg: PcslamConfig) -> dict[str, Path]:
    """Write a SLAM result's files into ``out``; every write atomic.

    Returns the paths by role: trajectory (TUM), kitti, landmarks, log, events.
    """
    from pcslam.config import save_config

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = {"config": save_config(cfg, out / "config.yaml")}
    files["trajectory"] = write_tum(out / "trajectory.tum", result.stamps, result.poses, result.z)
    files["kitti"] = write_kitti(out / "trajectory.kitti", result.poses, result.z)
    files["landmarks"] = write_text(
        out / "landmarks.json", json.dumps({"landmarks": result.landmarks}, indent=1) + "\n"
    )
    arrays = {f"log_{k}": v for k, v in result.log.items()}
    arrays.update(
        stamps=result.stamps, poses=result.poses, covs=result.covs, odometry=result.odometry
    )
    arrays["sightings"] = result.sightings
    if result.truth is not None:
        arrays["truth"] = result.truth
    path = out / "slam_log.npz"
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    files["log"] = path
    files["events"] = write_text(
        out / "events.json", json.dumps({"events": result.events}, indent=1) + "\n"
    )
    return files


def landmark_geometry(
    result: SlamResult, extrinsics: dict[str, np.ndarray], cfg: PcslamConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Drawable map: each line landmark as the segment its sightings covered, and points.

    The sightings' end points are placed with the estimated poses and projected onto the
    landmark's line, so a wall is drawn as far as it was seen.

    Returns
    -------
    segments : (l, 2, 2) float, m;  points : (p, 2) float, m.
    """
    mount = horizontal_mount(cfg, extrinsics)
    sight = result.sightings
    segs, pts = [], []
    for lm in result.landmarks:
        if lm["type"] == "point":
            pts.append((lm["params"]["x"], lm["params"]["y"]))
            continue
        rho, alpha = lm["params"]["rho"], lm["params"]["alpha"]
        rows = sight[sight[:, 1] == lm["id"]]
        if not len(rows):
            continue
        sensor = compose(result.poses[rows[:, 0].astype(int)], mount)
        ends = np.vstack(
            [
                compose(
                    sensor, np.column_stack([rows[:, 2 + 2 * e : 4 + 2 * e], np.zeros(len(rows))])
                )
                for e in (0, 1)
            ]
        )[:, :2]
        n = np.array([np.cos(alpha), np.sin(alpha)])
        d = np.array([-n[1], n[0]])
        t = (ends @ d).reshape(2, -1)
        lo, hi = np.minimum(t[0], t[1]), np.maximum(t[0], t[1])
        foot = rho * n
        # One line landmark can be several collinear walls (rooms either side of a
        # corridor): draw the stretches its sightings covered, not their hull.
        order = np.argsort(lo)
        start, stop = lo[order[0]], hi[order[0]]
        for i in order[1:]:
            if lo[i] > stop + 0.3:
                segs.append((foot + start * d, foot + stop * d))
                start, stop = lo[i], hi[i]
            else:
                stop = max(stop, hi[i])
        segs.append((foot + start * d, foot + stop * d))
    return np.array(segs, dtype=float).reshape(-1, 2, 2), np.array(pts, dtype=float).reshape(-1, 2)
