"""The filter's auxiliary states beside the robot and the landmarks: the scan matcher's
odometry frame, the wheels' calibration and the deskew's twist error."""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from pcslam.config import DeskewConfig, FusionConfig
from pcslam.ekf import EkfFilter, chi2_gate
from pcslam.ekf.models import OdometryFrameModel, motion, motion_jacobians
from pcslam.features.deskew import beam_times, deskew_offset_jacobian, line_deskew_jacobian
from pcslam.geometry.se2 import relative, wrap_scalar
from pcslam.odometry.calibration import correct, correct_jacobian
from pcslam.slam.frontend import IcpPose
from pcslam.slam.schedule import FrameStep
from pcslam.types import Scan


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
    """The filter's side of ``experimental.slam.fusion.model: pose``: the scan matcher's
    odometry frame as three states of the EKF (:class:`~pcslam.ekf.OdometryFrameModel`,
    the named block ``odometry_frame``; its settings are ``experimental.slam.fusion``).

    Each step predicts with the wheels, lets the frame drift (``pose_drift`` times the
    increment covariance, per axis of the robot frame and per frame the step spans, less
    while it moves slowly, ``pose_drift_travel``: a random walk), then updates with the
    scan matcher's pose, whose own error against its local map is the observation noise
    (the factor :class:`JitterEstimate` gives, times the same covariance, in the
    registered pose's frame). So a registration's error counts once; fused as
    increments, it entered one increment and left with the next, which the filter cannot
    represent once the gate rejects one of the two or the weights change between them. A
    pose the gate (``gate``, 3 DoF) rejects is skipped; the ``reanchor_after``-th in a
    row re-anchors the frame at the current estimate (the scan matcher jumped). A
    re-anchoring keeps the estimate's error of the moment for good, so it waits for a
    disagreement that lasts: re-anchoring at the second rejection in a row, rough walls
    (heavy-tailed registration errors) made the heading ratchet away from the scan
    matcher's. A failed registration moved the scan matcher by the wheels: the frame
    takes the wheels' noise.
    """

    #: The odometry frame's block in the filter's layout.
    BLOCK = "odometry_frame"

    def __init__(self, cfg: FusionConfig) -> None:
        self.cfg = cfg
        self.model = OdometryFrameModel()
        self.jitter = JitterEstimate(cfg.pose_jitter, cfg.pose_adapt)
        self.rejected = 0
        # (z, R, step, the Jacobian on DeskewTwist's states or None)
        self.pending: tuple[np.ndarray, np.ndarray, int, np.ndarray | None] | None = None
        self.deskew_cov: np.ndarray | None = None  # the deskew states' prior at this step

    def travel_share(self, delta, span: int) -> float:
        """The share of ``pose_drift`` an increment ``delta`` over ``span`` frames takes
        (``pose_drift_travel``; 1 where it is 0). A standing scan matcher registers
        against the map it has, which does not move; driving, it extends the map from
        its own estimate and so drifts; per scan, the first seconds (the robot speeding
        up from rest) would weigh too much. At a standstill a tenth is kept."""
        per_frame = self.cfg.pose_drift_travel
        if per_frame <= 0.0:
            return 1.0
        moved = math.hypot(float(delta[0]), float(delta[1])) / (per_frame * max(span, 1))
        return min(max(moved, STANDSTILL_DRIFT), 1.0)

    def start(self, filt: EkfFilter) -> None:
        """Add the frame: the scan matcher starts at zero at the filter's first pose."""
        filt.augment(np.zeros(3), np.eye(3) * 1e-12, self.model, name=self.BLOCK)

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
        :meth:`update` (``experimental.slam.fusion.pose_update: after_landmarks``: the
        step's landmarks update first). ``deskew_cov``: this step's deskew states' prior
        (:attr:`DeskewTwist.cov`; None: no such states, the scan's share is left out).

        Returns
        -------
        (3,) float — the share of the robot's predicted variance per axis that the
        scan's update removed (0: none, and with ``defer``), the scan weight of the log.
        """
        cfg, inc = self.cfg, meas.inc
        self.pending = None
        self.deskew_cov = deskew_cov
        frame = filt.x[filt.layout.slice_of(self.BLOCK)]
        jac = OdometryFrameModel.drift_jacobian(frame, filt.pose)
        if not inc.ok:
            events.append(
                {"step": k, "kind": "icp", "message": f"scan matching failed ({inc.status})"}
            )
            self.jitter.skip()
            filt.diffuse(self.BLOCK, jac @ np.asarray(q) @ jac.T)
            return np.zeros(3)
        cov = np.asarray(inc.cov, dtype=float)
        shared = None if self.deskew_cov is None else meas.deskew
        # The factors learned keep the deskew's share too (it is white from scan to scan,
        # so it is in the increments' second differences): counted twice, with
        # DeskewTwist's. Taken out of them, the heading at the filter's steps was
        # over-confident.
        jitter = self.jitter.update(inc.delta, cov)
        drift = span * np.asarray(cfg.pose_drift) * self.travel_share(inc.delta, span)
        filt.diffuse(self.BLOCK, _mapped(jac, cov, drift))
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
        depends = None if shared is None else (DeskewTwist.BLOCK, shared)
        inn = filt.innovation(self.BLOCK, z, R, self.model, depends)
        if inn.d2 > chi2_gate(cfg.gate, 3):
            self.rejected += 1
            again = self.rejected >= cfg.reanchor_after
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
                filt.reanchor(self.BLOCK, z, R, self.model)
                self.rejected = 0
            return np.zeros(3)
        self.rejected = 0
        before = np.diag(filt.pose_cov)
        filt.update(self.BLOCK, z, R, self.model, depends)
        return np.clip(1.0 - np.diag(filt.pose_cov) / np.maximum(before, 1e-300), 0.0, 1.0)


class WheelStates:
    """The wheels' calibration ``(scale, turn, bias)`` (see
    :mod:`pcslam.odometry.calibration`) as three states of the EKF (the named block
    and kind ``wheels``; ``experimental.slam.fusion.wheel_calibration_model: state``).

    Each wheel increment is corrected with their current mean, and the filter predicts
    with the correction's Jacobian (:meth:`~pcslam.ekf.EkfFilter.predict`'s
    ``depends``), so the error an unknown calibration puts into the pose stays
    correlated with it, and with the landmarks mapped meanwhile. They start at zero with
    ``experimental.slam.fusion.wheel_calibration_prior`` and no correlation, are
    constant (no process noise), and are learned from every observation through those
    correlations: the scan matcher's pose and the landmarks.

    Why not the least-squares estimate removed from the increments (``correction``):
    its uncertainty can only widen the increments' noise, as white noise, and a map
    built meanwhile keeps that width for good: with the widening the position was
    under-confident all along, without it over-confident while the wheels' error was
    not yet known; as states it is consistent throughout.
    """

    BLOCK = KIND = "wheels"
    #: A turn below this many of its own sigmas teaches no turn scale (see :meth:`input`).
    TURN_SIGMAS = 5.0

    def __init__(self, cfg: FusionConfig, filt: EkfFilter) -> None:
        prior = np.asarray(cfg.wheel_calibration_prior, dtype=float)
        filt.add_landmark(np.zeros(3), np.diag(prior**2), self.KIND, name=self.BLOCK)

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
        params = filt.x[filt.layout.slice_of(self.BLOCK)]
        jac = correct_jacobian(u, params)
        if abs(float(u[2])) < self.TURN_SIGMAS * math.sqrt(max(float(q[2, 2]), 0.0)):
            jac[:, 1] = 0.0
        return correct(u, params), (self.BLOCK, jac)

    def estimate(self, filt: EkfFilter) -> tuple[np.ndarray, np.ndarray]:
        """Their mean ``(3,)`` and covariance ``(3, 3)``."""
        return filt.landmark(self.BLOCK)


class DeskewTwist:
    """The error of the twist that deskewed a landmark step's scan, ``(e_v m/s, e_w
    rad/s)``, as two states of the EKF (the named block and kind ``deskew``;
    ``experimental.slam.deskew.twist_sigma``).

    The scan is deskewed with a wheel twist (:meth:`SlamLoop.deskewed`; the last frame's
    or, ``experimental.slam.deskew.motion: sweep``, the sweep's own); the sweep's true
    motion differs from it by that frame's slip. Every beam of the scan is then placed
    ``tau`` times that error off (``tau`` its time in the sweep), so all of the scan's
    lines turn together, each by its own ``tau``: one error, not one per line. Counted
    as independent, the scan's lines told the heading more than they knew.

    So each filter step starts the two states afresh (zero, the configured sigma, no
    correlation: :meth:`~pcslam.ekf.EkfFilter.renew`), every observation of the scan
    updates with its Jacobian on them (``depends`` of
    :meth:`~pcslam.ekf.EkfFilter.update`): a line's from its beams
    (:func:`~pcslam.features.deskew.line_deskew_jacobian`), a pillar's from the sensor
    offset at its beam's time (its model's
    :meth:`~pcslam.ekf.models.MeasurementModel.sensor_jacobian` times
    :func:`~pcslam.features.deskew.deskew_offset_jacobian`), and with
    ``experimental.slam.deskew.icp`` the scan matcher's pose of the same scan, from the rigid motion
    its registration makes of the beams' offsets
    (:func:`~pcslam.features.deskew.pose_deskew_jacobian`, :class:`PoseOdometry`).
    Without that last one the scan matcher's pose and the lines tell the heading the
    same deskew error twice: at the office's turns the heading NEES at the filter's
    steps is 2.3-3 of 1 (README, *Consistency*).
    The association and the landmarks that enter the map see each observation's own
    share of the error as noise (:meth:`marginal`).
    """

    BLOCK = KIND = "deskew"
    #: The increment's error per unit error of the twist (forward, turn), per second.
    _TWIST = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])

    def __init__(self, cfg: DeskewConfig, filt: EkfFilter, mount) -> None:
        self.configured = self.cov = cfg.twist_prior
        self.mount = mount
        self.sweep_slip = cfg.sweep_slip
        # (dt s) while the states hold the error of the sweep increment the robot moves
        # by first after this step (experimental.slam.deskew.sweep_slip), else None
        self.carried: float | None = None
        filt.add_landmark(np.zeros(2), self.cov, self.KIND, name=self.BLOCK)

    def start(
        self, filt: EkfFilter, st: FrameStep | None = None, noise: WheelNoise | None = None
    ) -> None:
        """A new scan (``st`` its place in the schedule): the error of its deskewing is
        not yet known. With ``experimental.slam.deskew.sweep_slip`` and the sweep's own
        increment deskewing it, that error is the increment's slip: its motion noise
        over its time squared (forward and turn; widened as ``noise`` finds the wheels,
        as for the motion it is carried into) is the prior, and :meth:`carry` takes it
        into the motion after the step."""
        self.cov, self.carried = self.configured, None
        if self.sweep_slip and st is not None and st.deskew_q is not None:
            dt = st.deskew_dt
            q = np.asarray(st.deskew_q, dtype=float)
            if noise is not None:
                q = noise.scaled(q)
            self.cov = np.diag([q[0, 0], q[2, 2]]) / dt**2
            self.carried = dt
        filt.renew(self.BLOCK, np.zeros(2), self.cov)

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
        fixed = first_u - dt * self._TWIST @ filt.x[filt.layout.slice_of(self.BLOCK)]
        # q = F q1 Fᵀ + (the rest's), compounded at the raw first increment: take out
        # the first frame's along-track and heading noise, keep its lateral one.
        f_raw = motion_jacobians(first_u, rest)[0]
        gone = first_q.copy()
        gone[1, 1] = 0.0
        q = np.asarray(q, dtype=float) - f_raw @ gone @ f_raw.T
        f_x = motion_jacobians(fixed, rest)[0]
        return motion(fixed, rest), 0.5 * (q + q.T), (self.BLOCK, -dt * f_x @ self._TWIST)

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
    def with_share(R, B, cov) -> np.ndarray:
        """``R + B cov Bᵀ``: an observation's covariance with its share ``B`` of the
        deskew's error."""
        return np.asarray(R, dtype=float) + B @ cov @ B.T


class WheelNoise:
    """How much noisier the wheels are than the motion model says, per axis of the robot
    frame (along, across, heading), learned online from the scan matcher.

    The model's noise (``experimental.slam.motion``) is a fair guess for good wheels; worse
    ones (worn tyres, a slippery floor, a skid-steer) slip several times more, and a filter
    that believes its wheels too much rejects the scans that would correct them and
    drifts with them. Between two registrations the wheels' increment, corrected by the
    filter's calibration, and the scan matcher's differ by the wheels' slip and the
    registration's own error: ``e = u_w - u_s`` with variance ``lambda Q + C`` per axis.
    Each step gives ``(e_i² - C_ii) / Q_ii``, an estimate of ``lambda_i``; the factor is
    their running mean over about ``window`` steps (each sample clipped at 10 times the
    current factor, so a bad match does not throw it), and never below 1: the model is
    the least noise the wheels have. Axes the scan matcher leaves unconstrained teach
    nothing.
    """

    #: As :data:`JitterEstimate.UNCONSTRAINED`: an axis with a larger variance is blind.
    UNCONSTRAINED = 0.01**2

    def __init__(self, window: int) -> None:
        self.value = np.ones(3)
        self.window = int(window)
        # No weight on the start: where the wheels are bad the filter must learn it
        # within a few steps, before it has rejected the scans that say so.
        self._n = np.zeros(3, dtype=int)

    def scaled(self, q: np.ndarray) -> np.ndarray:
        """``q`` (3, 3), in the increment's frame, widened by the factors."""
        s = np.sqrt(self.value)
        return q * np.outer(s, s)

    def update(self, u_wheels, q_wheels, scan_delta, scan_cov) -> None:
        """Take one step's calibrated wheel increment and noise and the scan matcher's
        increment over the same frames with its covariance (of that increment alone)."""
        if self.window <= 0:
            return
        e = np.asarray(u_wheels, dtype=float) - np.asarray(scan_delta, dtype=float)
        e[2] = wrap_scalar(float(e[2]))
        q = np.diag(np.asarray(q_wheels, dtype=float))
        c = np.diag(np.asarray(scan_cov, dtype=float))
        use = (q > 0.0) & (c < self.UNCONSTRAINED)
        if not use.any():
            return
        sample = np.minimum((e[use] ** 2 - c[use]) / q[use], 10.0 * self.value[use])
        n = np.minimum(self._n[use] + 1, self.window)
        self.value[use] = np.maximum(self.value[use] + (sample - self.value[use]) / n, 1.0)
        self._n[use] = n


class JitterEstimate:
    """The scan matcher's registration error as factors on its increment covariance, one
    per axis of the robot frame (along, across, heading), learned online
    (``experimental.slam.fusion.model: pose``).

    A registration's error ``j`` against its local map is white from scan to scan, so
    the scan matcher's increment carries ``j_t - j_(t-1)``. The robot's own motion is
    taken out by differencing the increments twice, ``e_t = s_t - 2 s_(t-1) + s_(t-2)``,
    which leaves ``j_t - 3 j_(t-1) + 3 j_(t-2) - j_(t-3)``: variance ``20 J`` where
    ``J = S C S``, ``S = diag(sqrt(lambda))`` (``C`` the increment covariance;
    :func:`_mapped` maps it). Once, as first written, leaves the change of the robot's
    speed between registrations in ``e``: nothing at 40 Hz, but with
    ``experimental.slam.schedule.step_every: 4`` (100 ms between registrations) it took
    the factor several times above the truth's. (The change against the wheels'
    increment would add the wheels' error, which is the larger in heading.) Each step
    gives ``e_i² / (20 C_ii)`` on each axis ``C`` constrains (the others follow the
    wheel guess), an estimate of ``lambda_i``; each factor is their running mean over
    about ``window`` steps, each sample clipped at 10 times the current factor (a bad
    match does not throw it), and starts at ``initial`` (worth a tenth of the window in
    samples). ``window`` 0 keeps ``initial``.

    Per axis, because the Hessian's shape is not the error's: the samples' means differ
    several-fold between the axes, and one factor for all made the scan matcher's poses
    too uncertain across the track and too certain in heading.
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
