"""The SLAM stage: frames in, a trajectory and a landmark map out.

Per frame: predict the EKF with the wheel-odometry increment, extract wall lines (RANSAC)
and round pillars from the horizontal scan, associate them to the map through the χ²
gate (nearest neighbour or JCBB), update, and feed the rest to the tentative list, which
promotes a landmark into the filter after N sightings. Ground truth is never used unless
``slam.association: known`` asks for it (an ablation).
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from pcslam import PcslamError
from pcslam.config import PcslamConfig, SlamConfig
from pcslam.ekf import (
    EkfFilter,
    LineModel,
    TentativeList,
    chi2_gate,
    jcbb,
    nearest_neighbour,
)
from pcslam.ekf.layout import landmark_mean
from pcslam.ekf.models import compound
from pcslam.features.pillars import PillarDetector
from pcslam.features.planes import PlaneExtractor, wall_plane_to_line
from pcslam.features.ransac import LineExtractor
from pcslam.geometry.lines import line_in_frame
from pcslam.geometry.se2 import compose, wrap_angle
from pcslam.odometry.icp import IcpOdometry
from pcslam.parallel import one_blas_thread
from pcslam.slam.fixed_map import FixedMapFilter
from pcslam.slam.frontend import MIN_LINE_RHO, FrameInputs, FrontEnd, ReplayFrontEnd
from pcslam.slam.record import Recorder, StepStats, build_result
from pcslam.slam.result import SlamResult
from pcslam.slam.schedule import FrameStep, schedule
from pcslam.slam.settings import (
    calibration_in_state,
    deskew_twist_prior,
    mount_2d,
    slam_workers,
)
from pcslam.slam.states import DeskewTwist, PoseOdometry, WheelStates
from pcslam.slam.workers import ParallelFrontEnd
from pcslam.types import Frame

log = logging.getLogger(__name__)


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
        icp_factory: Callable[[], IcpOdometry] | None = None,
    ) -> None:
        self.cfg = cfg
        if cfg.odometry in ("icp", "fused") and icp is None:
            raise PcslamError(
                f"slam.odometry is '{cfg.odometry}' but no scan matcher was given: build "
                "SlamLoop with from_config, or pass icp=IcpOdometry(...)."
            )
        # Separate streams for the scan's lines and the vertical planes: the lines of a
        # frame are then the same whether or not the planes drew first (replay relies on it).
        line_rng, self.plane_rng = np.random.default_rng(seed).spawn(2)
        self.front = FrontEnd(cfg, lines, pillars, mount, line_rng, icp, icp_factory)
        self.mount = self.front.mount
        self.planes = planes if vertical_mount is not None else None
        self.vertical_mount = None if vertical_mount is None else np.asarray(vertical_mount)
        self.plane_window = int(plane_window)
        # Lines from wall planes are in the base frame: a line model with no mount.
        self.base_line_model = LineModel(mount=(0.0, 0.0, 0.0), sided=cfg.line_sides)
        self._line_floor = self.front._line_floor
        self.truth_lines = truth_lines
        self.truth_points = truth_points
        if cfg.association == "known" and truth_lines is None:
            raise PcslamError(
                "slam.association is 'known' but no true landmarks were given: known "
                "association needs a simulated world (its true walls and pillars)."
            )
        self._known: dict[tuple[str, int], int] = {}
        self._pose_model = self.front.pose_model
        # The wheels' calibration in the filter's state (WheelStates); after a run, its
        # estimate: ((3,) mean, (3, 3) covariance).
        self._wheel_states = calibration_in_state(cfg)
        self.wheel_estimate: tuple[np.ndarray, np.ndarray] | None = None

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
        return cls(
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
            icp_factory=icp_factory,
        )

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
        (:class:`pcslam.slam.workers.ParallelFrontEnd`), with the same result.
        """
        self.front.reset()  # before a worker gets a copy
        with one_blas_thread(), self._front_end(frames, total, replay) as front:
            return self._run(
                front.feed(frames), total=total, progress=progress, fixed_map=fixed_map, front=front
            )

    def _front_end(self, frames, total: int | None, replay: list[FrameInputs] | None):
        """Where the run's front end comes from: a replay of ``replay``, worker processes
        (``slam.workers``) or this process."""
        n = total if total is not None or not hasattr(frames, "__len__") else len(frames)
        workers = slam_workers(self.cfg.workers, n)
        if replay is not None:
            return ReplayFrontEnd(replay, self.front)
        if workers > 1:
            if self.front.icp is not None and self.front.icp_factory is None:
                if self.cfg.workers != "auto":
                    log.warning(
                        "slam.workers is %s but the scan matcher was given ready-made (no "
                        "icp_factory to build one in a worker): running serially",
                        self.cfg.workers,
                    )
            else:
                return ParallelFrontEnd(self.front, workers)
        return self.front

    def _run(self, frames, *, total, progress, fixed_map, front) -> SlamResult:
        """:meth:`run` on ``frames``, their front end from ``front``."""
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
        rec = Recorder(total, progress)
        times_seen, events = rec.times_seen, rec.events
        window: list[np.ndarray] = []
        floor_ceiling: list[dict[str, Any]] = []
        n_planes = n_plane_updates = 0
        wheels: WheelStates | None = None

        # The sweep's slip is carried into the motion only where the motion is the
        # wheels' own: the scan matcher's increments fused into it (icp_model
        # 'increment', or scan matching alone) are not the wheels' error, and taking the
        # wheels' first-frame noise out of their smaller covariance left it negative (the
        # room: 550 numerical events, the pose kilometres off).
        wheels_motion = self.front.icp is None or self._pose_model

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
            fe = front.result(st)
            scan_weight = np.zeros(3)
            u = q = meas = None
            if filt is None:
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
                if deskew_twist_prior(cfg) is not None:
                    deskew = DeskewTwist(cfg, filt, self.mount)
                for lm in fixed_map or ():
                    filt.add_landmark(
                        landmark_mean(lm), np.asarray(lm["covariance"]), lm["type"], int(lm["id"])
                    )
                    times_seen[int(lm["id"])] = 0
            else:
                if st.note is not None:
                    rec.event(k, "odometry", st.note)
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
                    rec.frame(
                        frame,
                        pose,
                        0.5 * (cov + cov.T),
                        FrameInputs(None, None, np.zeros(3), None, None),
                        StepStats(filt.n_landmarks, filter_step=False),
                    )
                    if self.planes is not None:
                        window.append(self.vertical_points(frame, pose))
                    continue
                # (u, q are kept as the step's inputs: the raw wheels with WheelStates)
                u, q, scan_weight, meas = (
                    fe.motion.u,
                    fe.motion.q,
                    fe.motion.scan_weight,
                    fe.motion.icp,
                )
                events.extend(fe.motion.events)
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
                obs, extents = fe.obs, fe.extents
                n_obs = len(obs)
                before = filt.pose.copy()
                unmatched = []
                # What the gates and new landmarks see: each observation with its share of
                # the deskew error as noise; the updates estimate that error instead.
                gated, shared = obs, [None] * n_obs
                if deskew is not None:
                    if fe.deskew is not None:
                        jac = fe.deskew  # a replay: the frames' scans are gone
                    else:
                        jac = deskew.jacobians(frame.scan_h, obs, extents)
                    gated = [
                        (z, deskew.marginal(R, b), m) for (z, R, m), b in zip(obs, jac, strict=True)
                    ]
                    shared = [(DeskewTwist.BLOCK, b) for b in jac]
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
                            if d2 > chi2_gate(cfg.gate_associate, model.dim):
                                # The true landmark, but an observation the validation
                                # gate rejects: nearest neighbour would not apply it either.
                                n_amb += 1
                                continue
                            res = filt.update(lm_id, z, R, model, shared[i])
                            if res.applied:
                                rec.match(k, i, lm_id)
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
                        filt, gated, filt.landmark_ids, cfg.gate_associate, cfg.gate_new
                    )
                    for d in decisions:
                        z, R, model = obs[d.obs]
                        if d.kind == "match":
                            res = filt.update(d.lm_id, z, R, model, shared[d.obs])
                            rec.sighting(k, d.lm_id, extents[d.obs])
                            if res.applied:
                                rec.match(k, d.obs, d.lm_id)
                                rec.innovation(k, d.lm_id, res)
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
            stats = StepStats(
                filt.n_landmarks, n_obs, n_match, n_new, n_amb, nis, dof, corr, gain, scan_weight
            )
            step_inputs = FrameInputs(
                u=u,
                q=q,
                scan_weight=scan_weight,
                obs=obs,
                extents=extents,
                icp=meas,
                deskew=jac,
            )
            rec.frame(frame, filt.pose.copy(), filt.pose_cov.copy(), step_inputs, stats)
        if filt is None:
            raise PcslamError("the dataset yielded no frames: nothing to run SLAM on.")
        if progress is not None:
            progress(len(rec), total or len(rec))
        for ev in filt.events:
            rec.event(ev.step, ev.kind, ev.message)
        calibration = front.final_calibration()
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
            rec.event(len(rec) - 1, "odometry", message)
        planes = {"segmented": n_planes, "wall_updates": n_plane_updates}
        return build_result(rec, filt, planes | {"floor_ceiling": floor_ceiling})
