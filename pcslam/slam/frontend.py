"""The SLAM stage's front end: what a frame gives the filter, from the frames alone.

Deskewing, scan matching and the horizontal scan's features depend on the frames only,
never on the filter's estimate: the scan matcher's guess is the wheel increment and its
map is its own, RANSAC draws from a stream only the features use, in frame order, and
the pillars are deterministic. So :class:`FrontEnd` gives each frame the filter steps at
a :class:`FrontEndResult` (the motion input and the observations), the same whether it
runs in this process, in workers ahead of the filter
(:class:`~pcslam.slam.workers.ParallelFrontEnd`), or is replayed from a run's kept
:class:`FrameInputs` (:class:`ReplayFrontEnd`).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from pcslam import PcslamError
from pcslam.config import SlamSettings
from pcslam.ekf import LineModel, PointModel, chi2_gate
from pcslam.features.deskew import deskew_by_increment, pose_deskew_jacobian
from pcslam.features.pillars import PillarDetector
from pcslam.features.ransac import LineExtractor
from pcslam.geometry.se2 import wrap_scalar
from pcslam.odometry.calibration import WheelCalibration
from pcslam.odometry.fusion import fuse_increments
from pcslam.odometry.icp import IcpIncrement, IcpOdometry
from pcslam.slam.schedule import FrameStep
from pcslam.types import Frame, Scan

#: An observation: ``(z (m,), R (m, m), MeasurementModel)``.
Observation = tuple[np.ndarray, np.ndarray, Any]

#: Lines seen from closer than this are skipped: at rho ~ 0 (driving through a doorway
#: in the wall's line) the normal's direction is ill-defined.
MIN_LINE_RHO = 0.3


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
    thr = chi2_gate(gate, 2)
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


@dataclass(frozen=True, eq=False)
class IcpPose:
    """One registration as ``experimental.slam.fusion.model: pose`` takes it: the scan matcher's
    increment and its pose in its own odometry frame after it."""

    inc: IcpIncrement
    pose: np.ndarray
    #: ``(3, 2)``: the registered pose's share of the deskew's error, per unit error of
    #: the twist (:func:`~pcslam.features.deskew.pose_deskew_jacobian`, base frame);
    #: None without :class:`~pcslam.slam.states.DeskewTwist`.
    deskew: np.ndarray | None = None


@dataclass
class MotionInput:
    """A filter step's motion input from the front end: the increment ``u`` since the
    last step and its covariance ``q`` that the filter predicts with (the wheels', fused
    with the scan matcher's increment, or with ``experimental.slam.fusion.model: pose`` the wheels'
    alone, and the registration in ``icp``), the scan's weight per axis of the fused
    increment (zeros: none), the scan matching's events, and the wheel calibration's
    ``(params, steps)`` after it (None: no calibration)."""

    u: np.ndarray
    q: np.ndarray
    scan_weight: np.ndarray
    icp: IcpPose | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    calibration: tuple[np.ndarray, int] | None = None


@dataclass
class FrontEndResult:
    """The front end of frame ``k``, a frame the filter steps at. Each part is None
    where it was not made (the first frame has no motion; a step without landmarks no
    observations); a worker makes some parts and leaves the rest to another
    (:meth:`merged`).

    ``obs`` (:data:`Observation` s) and ``extents`` (each observation's end points in
    the sensor frame, ``(2, 2)``: a line's ends, or a point twice) at steps that use
    landmarks; ``scan``, the deskewed scan, for features extracted elsewhere;
    ``deskew``, the observations' Jacobians on the deskew's twist error where they were
    kept (a replay: the frames' scans are gone).
    """

    k: int
    motion: MotionInput | None = None
    obs: list[Observation] | None = None
    extents: list[np.ndarray] | None = None
    scan: Scan | None = None
    deskew: list[np.ndarray] | None = None

    def merged(self, other: FrontEndResult) -> FrontEndResult:
        """This result with the parts ``other`` made (the same frame's, from another
        worker)."""
        if other.k != self.k:
            raise PcslamError(f"front-end results of frames {self.k} and {other.k} mixed")
        made = {f.name: getattr(other, f.name) for f in dataclasses.fields(other)}
        return dataclasses.replace(self, **{k: v for k, v in made.items() if v is not None})


@dataclass
class FrameInputs:
    """What one frame gave the filter, independent of the estimate: the motion input
    (after scan matching) and the horizontal scan's observations. Kept in memory by a run
    so that :func:`~pcslam.slam.relocalise.relocalise` replays them instead of matching
    and extracting again (the same inputs, so the same result, at a fraction of the
    cost)."""

    u: np.ndarray | None
    q: np.ndarray | None
    scan_weight: np.ndarray
    obs: list | None
    extents: list | None
    icp: IcpPose | None = None  # fusion.model "pose": the registration (u, q: wheels')
    deskew: list | None = None  # the observations' Jacobians on the deskew's twist error


class FrontEndSource(Protocol):
    """Where a run's front end comes from: :class:`FrontEnd` in this process,
    :class:`~pcslam.slam.workers.ParallelFrontEnd` from workers, :class:`ReplayFrontEnd`
    from a run's kept inputs. Used as a context manager around the run."""

    def feed(self, frames: Iterable[Frame]) -> Iterable[Frame]:
        """The frames the loop runs over (sent ahead to workers as they pass)."""
        ...

    def result(self, st: FrameStep) -> FrontEndResult | None:
        """Frame ``st.k``'s front end; None between filter steps."""
        ...

    def final_calibration(self) -> tuple[np.ndarray, int] | None:
        """The wheel calibration's ``(params, steps)`` after the run (None: none)."""
        ...


class FrontEnd:
    """The front end of :class:`~pcslam.slam.loop.SlamLoop`: each step's deskew, scan
    matching (with the wheels' calibration) and features.

    Parameters
    ----------
    cfg : SlamSettings
    lines : LineExtractor
    pillars : PillarDetector or None
    mount : (3,) float — the horizontal laser's planar mount in the base frame.
    rng : numpy Generator — RANSAC's draws (its own stream: the lines of a frame are the
        same whatever else draws).
    icp : IcpOdometry or None — the scan matcher (``slam.odometry`` icp or fused).
    icp_factory : callable or None — builds a fresh scan matcher like ``icp`` (a
        KISS-ICP object does not pickle): what a worker process needs.
    """

    def __init__(
        self,
        cfg: SlamSettings,
        lines: LineExtractor,
        pillars: PillarDetector | None,
        mount: np.ndarray,
        rng: np.random.Generator,
        icp: IcpOdometry | None = None,
        icp_factory: Callable[[], IcpOdometry] | None = None,
    ) -> None:
        if cfg.slam.odometry in ("icp", "fused") and icp is None:
            raise PcslamError(
                f"slam.odometry is '{cfg.slam.odometry}' but no scan matcher was given: build "
                "the loop with SlamLoop.from_config, or pass icp=IcpOdometry(...)."
            )
        self.cfg = cfg
        self.lines = lines
        self.pillars = pillars
        self.mount = np.asarray(mount, dtype=float)
        self.rng = rng
        self.icp = icp
        self.icp_factory = icp_factory
        gates = cfg.association
        self.line_model = LineModel(mount=tuple(self.mount), sided=gates.line_sides)
        self.point_model = PointModel(mount=tuple(self.mount))
        floor = np.asarray(gates.line_sigma_floor, dtype=float)
        self.line_floor = np.diag(floor**2)
        self.point_floor = np.diag(np.square(np.asarray(gates.point_sigma_floor, dtype=float)))
        self.pose_model = cfg.pose_model
        # The filter holds the wheels' calibration in its state (WheelStates).
        self._wheel_states = cfg.calibration_in_state
        self.calibration: WheelCalibration | None = None
        self.reset()

    @property
    def feature_range(self) -> float:
        """m: the farthest reading lines and pillars are extracted from."""
        return float(self.lines.params["max_range"])

    def reset(self) -> None:
        """A run starts: a fresh wheel calibration
        (``experimental.slam.fusion.wheel_calibration``, fused only), before any worker
        gets a copy."""
        if self.cfg.calibrates_wheels:
            self.calibration = WheelCalibration(self.cfg.fusion.wheel_calibration_prior)
        else:
            self.calibration = None

    def for_worker(self) -> FrontEnd:
        """A copy to send to a worker process: all but the scan matcher, which the
        worker builds with :attr:`icp_factory`."""
        twin = copy.copy(self)
        twin.icp = None
        return twin

    # ------------------------------------------------------------------ per frame

    def result(
        self,
        st: FrameStep,
        *,
        motion: bool = True,
        features: bool = True,
        send_scan: bool = False,
    ) -> FrontEndResult | None:
        """The front end of ``st``'s frame (None between filter steps): with ``motion``
        the step's :class:`MotionInput` (the first frame's scan starts the scan
        matcher's map instead), with ``features`` at steps that use landmarks the
        observations, with ``send_scan`` the deskewed scan there (features extracted
        elsewhere)."""
        if st.prev is not None and not st.step:
            return None
        out = FrontEndResult(st.k)
        scan = st.frame.scan_h
        if st.prev is None:
            if motion and self.icp is not None:
                self.icp.step(scan)  # the first scan starts the scan matcher's map
        else:
            scan = self.deskewed(st.frame, st.deskew_u, st.deskew_dt)
            if motion:
                out.motion = self.motion(st, scan)
            if send_scan and st.landmarks:
                out.scan = scan
        if features and st.landmarks:
            out.obs, out.extents = self.observe(scan)
        return out

    def final_calibration(self) -> tuple[np.ndarray, int] | None:
        """The wheel calibration's ``(params, steps)`` at the end of a run (None: no
        calibration)."""
        if self.calibration is None:
            return None
        return self.calibration.params, self.calibration.steps

    def deskewed(self, frame: Frame, u: np.ndarray | None, dt: float) -> Scan:
        """The frame's horizontal scan deskewed with the wheel increment ``u`` over ``dt``
        (constant velocity over the sweep); the one deskew both the features and the
        scan matcher use."""
        return deskew_by_increment(frame.scan_h, u, dt, self.mount)

    def observe(self, scan: Scan) -> tuple[list[Observation], list[np.ndarray]]:
        """Landmark observations ``(z, R, model)`` of a (deskewed) horizontal scan, and
        where each lay in the sensor frame (its extent, for the map's provenance)."""
        obs = []
        extents = []
        lines = [ln for ln in self.lines.extract(scan, self.rng) if ln.rho >= MIN_LINE_RHO]
        for z, cov, ends in fuse_collinear(lines, self.cfg.association.gate):
            obs.append((z, cov + self.line_floor, self.line_model))
            extents.append(ends)
        if self.pillars is not None:
            for p in self.pillars.detect(scan):
                obs.append((p.z, p.cov + self.point_floor, self.point_model))
                extents.append(np.vstack([p.xy, p.xy]))
        return obs, extents

    # ------------------------------------------------------------------ odometry

    def motion(self, st: FrameStep, scan: Scan) -> MotionInput:
        """The step's motion input from its wheel motion (``st.u``, ``st.q``) and its
        deskewed ``scan``: the wheels alone without a scan matcher, else
        :meth:`match_pose` (``experimental.slam.fusion.model: pose``) or :meth:`scan_matching`."""
        if self.icp is None:
            return MotionInput(st.u, st.q, np.zeros(3))
        if self.pose_model:
            icp, u, q = self.match_pose(scan, st.u, st.q, st.span)
            out = MotionInput(u, q, np.zeros(3), icp=icp)
        else:
            out = MotionInput(st.u, st.q, np.zeros(3))
            out.u, out.q, out.scan_weight = self.scan_matching(
                scan, st.u, st.q, st.k, out.events, st.span
            )
        out.calibration = self.final_calibration()
        return out

    def scan_matching(
        self, scan: Scan, u: np.ndarray, q: np.ndarray, k: int, events, span: int = 1
    ):
        """The control input from scan matching alone or fused with the wheels.

        Fused: the information-weighted average of the two increments (both in the
        previous base frame), ``Q = (Q_w^-1 + Q_s^-1)^-1``, ``u = Q (Q_w^-1 u_w + Q_s^-1
        u_s)`` — along a featureless corridor the scan's variance is large on the
        corridor axis and the wheels dominate there, across it the scan does. A scan
        increment that is not ok, or that the wheels' contradict beyond the
        ``fusion.gate`` chi-square quantile of ``(u_s - u_w)ᵀ (S_s + Q_w)^-1 (u_s - u_w)``
        (3 DoF, ``S_s`` the scan's one-step covariance), is a failed match: the wheels
        alone drive that step (an event says so).

        Returns
        -------
        u : (3,) float — the control input; q : (3, 3) float — its covariance;
        weight : (3,) float — the scan's weight per axis (x, y, theta of the base), the
        diagonal of ``Q Q_s^-1`` (0: wheels only, 1: scan only), for the log.

        ``span`` is the number of frames the increment spans
        (``experimental.slam.schedule.step_period``). The scan's drift-rate covariance
        ``Q_s`` is calibrated per frame (its errors summed over a second of frames, see
        ``experimental.scan_matching.cov_scale``), so an increment over ``span`` frames
        carries ``span`` times it, as the compounded wheel increments do: the balance
        between the two stays the one measured at every frame.

        With ``experimental.slam.fusion.wheel_calibration`` the wheel increment first has the biases
        learned so far removed (:class:`~pcslam.odometry.calibration.WheelCalibration`),
        and each accepted scan match teaches the calibration with the raw increment.
        """
        raw, raw_q = u, q
        u, q = self.calibrated(u, q)
        inc = self.icp.step(scan, u, span)
        if not inc.ok:
            events.append(
                {"step": k, "kind": "icp", "message": f"scan matching failed ({inc.status})"}
            )
            return u, q, np.zeros(3)
        cov = span * np.asarray(inc.cov)
        if self.cfg.slam.odometry == "icp":
            return np.asarray(inc.delta, dtype=float), cov, np.ones(3)
        # The check compares this one step's errors (the scan's step covariance), not the
        # drift-rate covariance the filter integrates.
        step = inc.cov if inc.step_cov is None else inc.step_cov
        check = fuse_increments(u, q, inc.delta, step)
        delta = inc.delta
        gate = chi2_gate(self.cfg.fusion.gate, 3)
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
            if self.cfg.fusion.reject_resets:
                self.icp.replace_last(u)
            return u, q, np.zeros(3)
        fused = fuse_increments(u, q, delta, cov)
        if self.calibration is not None:
            self.calibration.update(raw, raw_q, delta, cov)
        return fused.delta, fused.cov, fused.weight

    def match_pose(self, scan: Scan, u, q, span: int = 1) -> tuple[IcpPose, np.ndarray, np.ndarray]:
        """``experimental.slam.fusion.model: pose``: register ``scan`` (the wheel
        increment ``u`` over ``span`` frames its guess) and keep the increment with the
        scan matcher's pose after it. Returns that and the wheel increment and
        covariance the filter predicts with: ``u`` and ``q`` (also with the calibration
        in the filter's state, :class:`WheelStates`, which corrects them itself), or
        with ``experimental.slam.fusion.wheel_calibration_model: correction`` ``u`` with
        the biases learned so far removed and ``q`` widened by what the calibration does
        not know yet (its sigmas on the step), so a young calibration does not make the
        wheels look exact. The guess is the corrected ``u`` either way; each
        registration that is ok teaches the least-squares calibration with the raw
        ``u``."""
        if self._wheel_states:  # the filter corrects the wheels with its own estimate
            guess, u_pred, q_pred = self.calibration.correct(u), u, q
        else:
            guess, q_pred = self.calibrated(u, q)
            u_pred = guess
        inc = self.icp.step(scan, guess, span)
        if self.calibration is not None and inc.ok:
            self.calibration.update(u, q, inc.delta, span * np.asarray(inc.cov))
        shared = None
        if self.cfg.deskew.icp and self.cfg.deskew.twist_prior is not None:
            shared = pose_deskew_jacobian(scan, self.mount)
        pose = np.asarray(self.icp.pose, dtype=float).copy()
        return IcpPose(inc, pose, shared), u_pred, q_pred

    def calibrated(self, u, q) -> tuple[np.ndarray, np.ndarray]:
        """The wheel increment with the calibration's biases removed, and its covariance
        widened by what the calibration does not know yet (its sigmas on this step), so
        a young calibration does not make the wheels look exact (``u``, ``q`` unchanged
        without ``experimental.slam.fusion.wheel_calibration``)."""
        if self.calibration is None:
            return u, q
        guess = self.calibration.correct(u)
        s_scale, s_turn, s_bias = self.calibration.sigma
        d = abs(float(guess[0]))
        q = np.array(q, dtype=float)
        q[0, 0] += (s_scale * d) ** 2
        q[2, 2] += (s_turn * abs(float(guess[2])) + s_bias * d) ** 2
        return guess, q

    # ------------------------------------------------------------------ as the loop's

    def feed(self, frames: Iterable[Frame]) -> Iterable[Frame]:
        """The frames the loop runs over (this process makes their front end as they
        come: nothing to send ahead)."""
        return frames

    def __enter__(self) -> FrontEnd:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        return None


class ReplayFrontEnd:
    """A run's kept :class:`FrameInputs` as the front end of the same frames again (no
    scan matching, no feature extraction): :attr:`~pcslam.slam.result.SlamResult.inputs`,
    replayed by :func:`~pcslam.slam.relocalise.relocalise`."""

    def __init__(self, inputs: list[FrameInputs], front: FrontEnd) -> None:
        self.inputs = inputs
        self.front = front  # its wheel calibration, untaught, is the run's

    def feed(self, frames: Iterable[Frame]) -> Iterator[Frame]:
        yield from frames

    def result(self, st: FrameStep) -> FrontEndResult | None:
        """Frame ``st.k``'s kept front end (None between filter steps)."""
        if st.k >= len(self.inputs):
            raise PcslamError(
                f"replay has {len(self.inputs)} frames but the dataset has more: replay "
                "the inputs of a run over the same frames."
            )
        if st.prev is not None and not st.step:
            return None
        kept = self.inputs[st.k]
        out = FrontEndResult(st.k, obs=kept.obs, extents=kept.extents, deskew=kept.deskew)
        if st.prev is not None:
            out.motion = MotionInput(kept.u, kept.q, kept.scan_weight, icp=kept.icp)
        return out

    def final_calibration(self) -> tuple[np.ndarray, int] | None:
        return self.front.final_calibration()

    def __enter__(self) -> ReplayFrontEnd:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        return None
