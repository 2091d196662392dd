"""The SLAM loop: a run's frames through the front end and the filter, step by step.

:class:`SlamLoop` holds what lasts from run to run (the configuration, the front end,
the vertical planes' extractor, the true landmarks of the ablation); each
:meth:`SlamLoop.run` makes a :class:`SlamRun`, whose :meth:`~SlamRun.step` takes one
frame of the schedule (:func:`~pcslam.slam.schedule.schedule`) through named steps:

- :meth:`~SlamRun.predict`: the front end's motion input (:class:`FrontEndResult`)
  moves the filter, with the auxiliary states it depends on (the deskew's sweep error,
  the wheels' calibration) and the scan matcher's pose (``experimental.slam.fusion.model: pose``);
- :meth:`~SlamRun.associate`: the step's observations meet the map
  (:mod:`pcslam.slam.data_association`);
- :meth:`~SlamRun.update`: each decision applied, by one update path;
- :meth:`~SlamRun.record`: the frame's estimate, inputs and statistics to the
  :class:`~pcslam.slam.record.Recorder`, which :func:`~pcslam.slam.record.build_result`
  turns into the :class:`SlamResult`.

A frame between filter steps is only predicted (:meth:`~SlamRun.between`). A back end
beside the filter (a pose graph over the scan-matched steps) is one more component
:meth:`~SlamRun.record` hands the same frame, inputs and filter estimate to.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pcslam import PcslamError
from pcslam.config import GraphConfig, PcslamConfig, SlamSettings
from pcslam.ekf import Decision, EkfFilter
from pcslam.ekf.layout import landmark_mean
from pcslam.ekf.models import compound
from pcslam.features.pillars import PillarDetector
from pcslam.features.planes import PlaneExtractor
from pcslam.features.ransac import LineExtractor
from pcslam.geometry.se2 import transform_points, wrap_angle
from pcslam.odometry.icp import IcpOdometry
from pcslam.parallel import one_blas_thread
from pcslam.slam.backend import GraphBackend
from pcslam.slam.data_association import Association, GatedAssociation, KnownAssociation
from pcslam.slam.fixed_map import FixedMapFilter
from pcslam.slam.frontend import (
    FrameInputs,
    FrontEnd,
    FrontEndResult,
    FrontEndSource,
    MotionInput,
    Observation,
    ReplayFrontEnd,
)
from pcslam.slam.observe import FrameObserver, FrameView
from pcslam.slam.planes import VerticalPlanes
from pcslam.slam.reach import Reach
from pcslam.slam.record import Recorder, StepStats, build_result, map_landmarks
from pcslam.slam.result import SlamResult
from pcslam.slam.schedule import FrameStep, schedule
from pcslam.slam.settings import horizontal_mount
from pcslam.slam.states import DeskewTwist, PoseOdometry, WheelNoise, WheelStates
from pcslam.slam.workers import ParallelFrontEnd
from pcslam.types import Frame

log = logging.getLogger(__name__)


class SlamLoop:
    """The SLAM stage's loop, joining the front end (deskew, scan matching, features),
    the association and the EKF.

    The filter steps (scan matching, prediction, landmark updates every
    ``update_every``-th step) on the schedule of ``step_period`` and ``step_every``
    (:func:`schedule`; every 4th frame at 40 Hz by default); a frame between steps gets
    the last estimate moved by the wheel odometry since it, with the predicted
    covariance, and its wheel increment is compounded into the next step's motion input.

    Parameters
    ----------
    cfg : SlamSettings
    front : FrontEnd — the front end (a run in worker processes sends them copies).
    planes : VerticalPlanes or None — the vertical scanner's wall planes.
    truth_lines : (l, 2) float or None — true world lines, only for ``association: known``.
    truth_points : (p, 2) float or None — true pillar centres, likewise.
    graph : GraphConfig or None — the pose-graph back end's keyframes
        (``slam.backend: graph``; default: the section's defaults).
    """

    def __init__(
        self,
        cfg: SlamSettings,
        front: FrontEnd,
        *,
        planes: VerticalPlanes | None = None,
        truth_lines: np.ndarray | None = None,
        truth_points: np.ndarray | None = None,
        graph: GraphConfig | None = None,
    ) -> None:
        if cfg.association.known and truth_lines is None:
            raise PcslamError(
                "experimental.slam.association.known is set but no true landmarks were "
                "given: known association needs a simulated world (its true walls and "
                "pillars)."
            )
        self.cfg = cfg
        self.front = front
        self.planes = planes
        self.truth_lines = truth_lines
        self.truth_points = truth_points
        self.graph = GraphConfig() if graph is None else graph
        # After a run with the wheels' calibration in the filter's state (WheelStates),
        # its estimate: ((3,) mean, (3, 3) covariance).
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
        """The loop of a run of ``cfg`` on a dataset with ``extrinsics`` (sensor frame id
        -> ``base_T_sensor``); ``truth_lines`` / ``truth_points`` for ``association:
        known`` only."""
        frame_id = cfg.lasers.horizontal.frame_id
        if frame_id not in extrinsics:
            log.warning(
                "no extrinsic for %s in the dataset; assuming it sits at the base", frame_id
            )
        mount = horizontal_mount(cfg, extrinsics)
        settings = SlamSettings.resolve(cfg)
        features = cfg.experimental.features
        # One recipe for the scan matcher, here and in a front-end worker.
        icp_factory = (
            functools.partial(
                IcpOdometry,
                cfg.experimental.scan_matching,
                mount=tuple(mount),
                range_sigma=features.range_sigma,
                filtered_guess=settings.calibration_in_state,
                gated=cfg.slam.odometry == "fused",
            )
            if cfg.slam.odometry in ("icp", "fused")
            else None
        )
        # Separate streams for the scan's lines and the vertical planes: the lines of a
        # frame are then the same whether or not the planes drew first (replay relies on it).
        line_rng, plane_rng = np.random.default_rng(cfg.seed).spawn(2)
        front = FrontEnd(
            settings,
            LineExtractor(features),
            PillarDetector(features) if cfg.features.pillars else None,
            mount,
            line_rng,
            icp=icp_factory() if icp_factory is not None else None,
            icp_factory=icp_factory,
        )
        vertical = extrinsics.get(cfg.lasers.vertical.frame_id) if cfg.features.planes else None
        planes = None
        if vertical is not None:
            planes = VerticalPlanes(
                PlaneExtractor(features.planes),
                vertical,
                features.planes.window,
                plane_rng,
                front.line_floor,
                settings.association.line_sides,
            )
        return cls(
            settings,
            front,
            planes=planes,
            truth_lines=truth_lines,
            truth_points=truth_points,
            graph=cfg.graph,
        )

    def run(
        self,
        frames: Iterable[Frame],
        *,
        total: int | None = None,
        progress: Callable[[int, int], None] | None = None,
        fixed_map: list[dict[str, Any]] | None = None,
        replay: list[FrameInputs] | None = None,
        observer: FrameObserver | None = None,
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
        observer : callable ``(FrameView)``, optional — called after each frame with a
            read-only view of it (:mod:`pcslam.slam.observe`), e.g. a live viewer.

        With ``slam.workers`` > 1 (and no ``replay``) the scan matching and the feature
        extraction run in worker processes ahead of the filter
        (:class:`pcslam.slam.workers.ParallelFrontEnd`), with the same result.
        """
        if fixed_map is not None and self.cfg.association.known:
            raise PcslamError(
                "localising against a fixed map needs association 'nn' or 'jcbb' (the "
                "map's ids are not the world's)."
            )
        self.front.reset()  # before a worker gets a copy
        with one_blas_thread(), self._front_end(frames, total, replay) as front:
            run = SlamRun(self, front, Recorder(total, progress), fixed_map)
            for st in schedule(self.cfg, front.feed(frames)):
                run.step(st)
                if observer is not None:
                    observer(FrameView(st.k, st.frame, run))
            return run.finish()

    def _front_end(self, frames, total: int | None, replay: list[FrameInputs] | None):
        """Where the run's front end comes from: a replay of ``replay``, worker processes
        (``slam.workers``) or this process."""
        n = total if total is not None or not hasattr(frames, "__len__") else len(frames)
        workers = self.cfg.slam.processes(n)
        if replay is not None:
            return ReplayFrontEnd(replay, self.front)
        if workers > 1:
            if self.front.icp is not None and self.front.icp_factory is None:
                if self.cfg.slam.workers != "auto":
                    log.warning(
                        "slam.workers is %s but the scan matcher was given ready-made (no "
                        "icp_factory to build one in a worker): running serially",
                        self.cfg.slam.workers,
                    )
            else:
                return ParallelFrontEnd(self.front, workers)
        return self.front

    def association(self, fixed_map: bool) -> Association:
        """A run's association: by ground truth (``experimental.slam.association.known``)
        or through the gates."""
        if self.cfg.association.known:
            return KnownAssociation(
                self.truth_lines, self.truth_points, self.front.mount, self.cfg.association.gate
            )
        return GatedAssociation(self.cfg, fixed_map=fixed_map)


@dataclass
class StepObservations:
    """A landmark step's observations as the filter takes them: as the front end made
    them (``obs``, with their sensor-frame ``extents``), with each one's share of the
    deskew's error as noise (``gated``: what the gates and new landmarks see), and that
    share as ``(block, Jacobian)`` for the update to estimate instead (``shared``; None
    without deskew states, ``deskew`` the Jacobians)."""

    obs: list[Observation]
    extents: list[np.ndarray]
    gated: list[Observation]
    shared: list[tuple[str, np.ndarray] | None]
    deskew: list[np.ndarray] | None = None


class SlamRun:
    """One run of :class:`SlamLoop` over a dataset: the filter (started at the first
    frame), its auxiliary states, the association and the record; :meth:`step` per
    frame, :meth:`finish` for the result."""

    def __init__(
        self,
        loop: SlamLoop,
        front: FrontEndSource,
        rec: Recorder,
        fixed_map: list[dict[str, Any]] | None = None,
    ) -> None:
        self.loop = loop
        self.cfg = loop.cfg
        self.front = front
        self.rec = rec
        self.fixed_map = fixed_map
        self.association = loop.association(fixed_map is not None)
        self.planes = loop.planes
        if self.planes is not None:
            self.planes.start()
        self.filt: EkfFilter | None = None
        self.odometry_frame: PoseOdometry | None = None
        self.wheels: WheelStates | None = None
        self.deskew: DeskewTwist | None = None
        # Where the filter predicts with the wheels and the scan matcher registers every
        # step, the two tell how noisy the wheels really are.
        self.wheel_noise: WheelNoise | None = None
        if loop.front.pose_model:
            self.wheel_noise = WheelNoise(self.cfg.fusion.pose_adapt)
        # A localisation against a fixed map (the relocalisation) has no back end: the
        # map it localises in is already the run's.
        self.backend: GraphBackend | None = None
        if self.cfg.slam.backend == "graph" and fixed_map is None:
            self.backend = GraphBackend.from_config(loop.graph)
        # Beside the graph the filter is local: landmarks out of the laser's reach leave
        # it (their estimates then are in the map), where sightings say where they are.
        self.reach: Reach | None = None
        if self.backend is not None and self.association.logs_sightings:
            self.reach = Reach(loop.front.mount)
        self.retired: list[dict[str, Any]] = []
        # The sweep's slip is carried into the motion only where the motion is the
        # wheels' own: the scan matcher's increments fused into it (fusion.model
        # 'increment', or scan matching alone) are not the wheels' error, and taking the
        # wheels' first-frame noise out of their smaller covariance left it negative (the
        # room: 550 numerical events, the pose kilometres off).
        self.wheels_motion = loop.front.icp is None or loop.front.pose_model

    # ------------------------------------------------------------------ per frame

    def step(self, st: FrameStep) -> None:
        """One frame of the schedule: the first starts the filter; a frame between
        filter steps is predicted only (:meth:`between`); a filter step is
        :meth:`predict`, at a landmark step :meth:`associate` and :meth:`update`, then
        :meth:`record`."""
        fe = self.front.result(st)
        if self.filt is None:
            self.start(st.frame)
            if self.backend is not None:
                self.backend.start(st.k, self.filt, self.keyframe_points(st, fe))
            motion, scan_weight = None, np.zeros(3)
        else:
            self.odometry_note(st)
            if not st.step:
                self.between(st)
                return
            motion = fe.motion
            scan_weight = self.predict(st, motion)
        stats = StepStats(0)
        obs = self.observations(st, fe) if st.landmarks else None
        if obs is not None:
            before = self.filt.pose.copy()
            self.update(st, obs, self.associate(st, obs), stats)
            if self.planes is not None:
                gates = self.cfg.association
                self.planes.step(st.k, st.frame, self.filt, gates.gate, gates.gate_new)
            stats.correction = self.filt.pose - before
            stats.correction[2] = wrap_angle(stats.correction[2])
        if self.odometry_frame is not None and self.odometry_frame.pending is not None:
            scan_weight = self.odometry_frame.update(self.filt, self.rec.events)
        stats.scan_weight = scan_weight
        self.record(st, motion, obs, stats)
        if self.backend is not None and motion is not None:
            if self.backend.step(st.k, self.filt, lambda: self.keyframe_points(st, fe)):
                self.retire(min(st.frame.scan_h.range_max, self.loop.front.feature_range))

    def retire(self, reach: float) -> None:
        """At a keyframe: the landmarks seen nowhere within ``reach`` (m: the laser's,
        or the features' if shorter) of the laser leave the filter for the map
        (:mod:`pcslam.slam.reach`)."""
        if self.reach is None:
            return
        gone = self.reach.beyond(self.filt.pose, reach)
        if gone:
            self.retired.extend(map_landmarks(self.filt, self.rec.times_seen, gone))
            self.filt.marginalise(gone)
            self.reach.forget(gone)

    def keyframe_points(self, st: FrameStep, fe: FrontEndResult) -> np.ndarray:
        """The step's horizontal scan as points (n, 2) in the base frame, deskewed where
        the front end deskewed it."""
        scan = fe.scan
        if scan is None:
            scan = self.loop.front.deskewed(st.frame, st.deskew_u, st.deskew_dt)
        return transform_points(self.loop.front.mount, scan.points())

    def start(self, frame: Frame) -> None:
        """The first frame: the filter at its odometry pose
        (``experimental.slam.motion.initial_pose_sigma``) with its auxiliary states and,
        localising, the fixed map."""
        cfg = self.cfg
        filt = (EkfFilter if self.fixed_map is None else FixedMapFilter)(
            frame.odom.pose,
            np.diag(np.square(cfg.motion.initial_pose_sigma)),
            divergence_steps=cfg.association.divergence_steps,
        )
        self.filt = filt
        if self.loop.front.pose_model:
            # The scan matcher's odometry frame starts at the first pose, exactly.
            self.odometry_frame = PoseOdometry(cfg.fusion)
            self.odometry_frame.start(filt)
        self.wheels = WheelStates(cfg.fusion, filt) if cfg.calibration_in_state else None
        if cfg.deskew.twist_prior is not None:
            self.deskew = DeskewTwist(cfg.deskew, filt, self.loop.front.mount)
        for lm in self.fixed_map or ():
            filt.add_landmark(
                landmark_mean(lm), np.asarray(lm["covariance"]), lm["type"], int(lm["id"])
            )
            self.rec.times_seen[int(lm["id"])] = 0

    def odometry_note(self, st: FrameStep) -> None:
        """The schedule's note on the frame's wheel increment (not finite, or a jump) as
        an event; a jump is logged too."""
        if st.note is not None:
            self.rec.event(st.k, "odometry", st.note)
            if st.jump:
                log.warning("frame %d: %s", st.k, st.note)

    def between(self, st: FrameStep) -> None:
        """A frame between filter steps: its pose is the last estimate moved by the
        wheels (predicted, with its covariance); the filter is left as it is."""
        filt = self.filt
        u, q, depends = self.motion_input(st.u, st.q, st)
        if depends is None:
            pose, cov = compound(filt.pose, filt.pose_cov, u, q)
        else:
            pose, cov = filt.preview(u, q, depends)
        stats = StepStats(filt.n_landmarks, filter_step=False)
        inputs = FrameInputs(None, None, np.zeros(3), None, None)
        self.rec.frame(st.frame, pose, 0.5 * (cov + cov.T), inputs, stats)
        if self.backend is not None:
            self.backend.between(filt, u, q, depends)
        if self.planes is not None:
            self.planes.add(st.frame, pose)

    def predict(self, st: FrameStep, motion: MotionInput) -> np.ndarray:
        """The filter predicted with the step's motion input; with
        ``experimental.slam.fusion.model: pose`` the scan matcher's pose updates it (or
        waits for the landmarks, ``experimental.slam.fusion.pose_update``). Returns the
        scan's weight per axis, for the log."""
        filt, rec = self.filt, self.rec
        rec.events.extend(motion.events)
        # (motion.u, .q are kept as the step's inputs: the raw wheels with WheelStates)
        u, q, depends = self.motion_input(motion.u, motion.q, st)
        filt.predict(u, q, depends)
        icp = motion.icp
        if self.wheel_noise is not None and icp is not None and icp.inc.ok:
            self.wheel_noise.update(u, motion.q, icp.inc.delta, icp.inc.step_cov)
        if self.deskew is not None:
            # This scan's deskew error, shared by its scan matcher's pose and its
            # landmarks, is not yet known.
            self.deskew.start(filt, st)
        if self.odometry_frame is None or motion.icp is None:
            return motion.scan_weight
        return self.odometry_frame.step(
            filt,
            motion.icp,
            motion.q,
            st.span,
            st.k,
            rec.events,
            defer=self.cfg.fusion.pose_update == "after_landmarks",
            deskew_cov=None if self.deskew is None else self.deskew.cov,
        )

    def motion_input(self, u, q, st: FrameStep):
        """The motion since the last step as the filter takes it: ``(u, q, depends)``,
        with the last step's sweep error (:meth:`DeskewTwist.carry`) and the wheels'
        calibration (:class:`WheelStates`) where they are states."""
        deps = []
        first_q = st.first_q
        if self.wheel_noise is not None:
            # (also what the calibration's turn test takes the wheels' noise to be; the
            # sweep's slip, carried out of q below, stays the model's: the factor is
            # learned over whole steps, and widening both ends left q indefinite)
            q = self.wheel_noise.scaled(q)
        if self.deskew is not None and self.wheels_motion:
            u, q_moved, dep = self.deskew.carry(self.filt, u, q, st.first_u, first_q)
            if dep is not None:
                deps.append(dep)
        else:
            q_moved = q
        if self.wheels is not None:
            u, dep = self.wheels.input(self.filt, u, q)
            deps.append(dep)
        return u, q_moved, deps or None

    def observations(self, st: FrameStep, fe: FrontEndResult) -> StepObservations:
        """The step's observations with their shares of the deskew's error."""
        obs, extents = fe.obs, fe.extents
        if self.deskew is None:
            return StepObservations(obs, extents, obs, [None] * len(obs))
        deskew = self.deskew
        # A replay keeps the Jacobians: the frames' scans are gone.
        jac = fe.deskew
        if jac is None:
            jac = deskew.jacobians(st.frame.scan_h, obs, extents)
        gated = [(z, deskew.marginal(R, b), m) for (z, R, m), b in zip(obs, jac, strict=True)]
        shared = [(DeskewTwist.BLOCK, b) for b in jac]
        return StepObservations(obs, extents, gated, shared, jac)

    def associate(self, st: FrameStep, obs: StepObservations) -> Iterable[Decision]:
        """The step's decisions: which observation matches which landmark, which is new
        and which ambiguous."""
        return self.association.decisions(self.filt, obs.obs, obs.gated, st.frame)

    def update(
        self, st: FrameStep, obs: StepObservations, decisions: Iterable[Decision], stats: StepStats
    ) -> None:
        """Apply the decisions in turn: a match updates its landmark, a new one goes to
        the association (a tentative, or a true landmark entering), an ambiguous one is
        left out; then the association's end of the step (promotions, the gating)."""
        assoc, filt, rec = self.association, self.filt, self.rec
        stats.n_observed = len(obs.obs)
        for d in decisions:
            if d.kind == "match":
                self.apply_match(st.k, d, obs, stats)
            elif d.kind == "new":
                assoc.new(filt, d.obs, obs.gated[d.obs], rec)
                stats.n_new += 1
            else:
                stats.n_ambiguous += 1
        assoc.finish(filt, stats, rec)

    def apply_match(self, k: int, d: Decision, obs: StepObservations, stats: StepStats) -> None:
        """The update of landmark ``d.lm_id`` with observation ``d.obs`` (its share of
        the deskew's error estimated with it), and its record."""
        z, R, model = obs.obs[d.obs]
        res = self.filt.update(d.lm_id, z, R, model, obs.shared[d.obs])
        rec = self.rec
        if res.applied:
            rec.match(k, d.obs, d.lm_id)
        if self.association.logs_sightings:
            rec.sighting(k, d.lm_id, obs.extents[d.obs])
            if not res.applied:
                return
            rec.innovation(k, d.lm_id, res)
            if self.reach is not None:
                self.reach.seen(d.lm_id, self.filt.pose, obs.extents[d.obs])
        stats.add_update(res, model.dim)
        rec.seen(d.lm_id)

    def record(
        self,
        st: FrameStep,
        motion: MotionInput | None,
        obs: StepObservations | None,
        stats: StepStats,
    ) -> None:
        """The step's estimate, its inputs (what a replay needs) and statistics."""
        filt = self.filt
        stats.n_landmarks = filt.n_landmarks
        inputs = FrameInputs(
            u=None if motion is None else motion.u,
            q=None if motion is None else motion.q,
            scan_weight=stats.scan_weight,
            obs=None if obs is None else obs.obs,
            extents=None if obs is None else obs.extents,
            icp=None if motion is None else motion.icp,
            deskew=None if obs is None else obs.deskew,
        )
        self.rec.frame(st.frame, filt.pose.copy(), filt.pose_cov.copy(), inputs, stats)

    # ------------------------------------------------------------------ the run's end

    def finish(self) -> SlamResult:
        """The run's result: its record, the filter's events and final map, and the
        wheel calibration's estimate."""
        filt, rec = self.filt, self.rec
        if filt is None:
            raise PcslamError("the dataset yielded no frames: nothing to run SLAM on.")
        if rec.progress is not None:
            rec.progress(len(rec), rec.total or len(rec))
        for ev in filt.events:
            rec.event(ev.step, ev.kind, ev.message)
        message = self.calibration_message()
        if message is not None:
            log.info(message)
            rec.event(len(rec) - 1, "odometry", message)
        planes = self.planes.summary() if self.planes is not None else VerticalPlanes.counts()
        result = build_result(rec, filt, planes)
        result.landmarks = self.retired + result.landmarks
        if self.backend is not None:
            summary = self.backend.summary()
            if self.reach is not None:
                summary["landmarks_retired"] = len(self.retired)
            log.info("pose graph: %s", summary)
            result.events.append(
                {"step": len(rec) - 1, "kind": "graph", "message": f"pose graph: {summary}"}
            )
            result.log["filter_poses"] = result.poses
            result.log["filter_covs"] = result.covs
            result.covs = self.backend.covariances(result.poses)
            result.poses = self.backend.corrected(result.poses)
        return result

    def calibration_message(self) -> str | None:
        """What the run learned of the wheels' calibration (None: nothing), the
        filter's estimate kept in :attr:`SlamLoop.wheel_estimate`."""
        if self.wheels is not None:
            self.loop.wheel_estimate = mean, cov = self.wheels.estimate(self.filt)
            (scale, turn, bias), sd = mean, np.sqrt(np.diag(cov))
            return (
                f"wheel calibration estimated with the map: distance scale {100 * scale:+.2f} "
                f"± {100 * sd[0]:.2f} %, turn scale {100 * turn:+.2f} ± {100 * sd[1]:.2f} %, "
                f"heading bias {math.degrees(bias):+.3f} ± {math.degrees(sd[2]):.3f} deg/m"
            )
        calibration = self.front.final_calibration()
        if calibration is None:
            return None
        (scale, turn, bias), used = calibration
        return (
            f"wheel calibration from {used} scan-matched steps: distance scale "
            f"{100 * scale:+.2f} %, turn scale {100 * turn:+.2f} %, heading bias "
            f"{math.degrees(bias):+.3f} deg/m (removed from the wheel increments)"
        )
