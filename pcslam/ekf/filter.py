"""The EKF-SLAM filter: state = robot pose ``(x, y, theta)`` + landmark blocks.

Costs, with ``n`` the length of the state vector:

- :meth:`EkfFilter.predict` changes only the robot rows and columns of ``P``: O(n).
- :meth:`EkfFilter.update` is the Joseph-form update written with the sparse ``H`` (only the
  robot and the observed landmark's columns are non-zero): O(n² m), no n×n inverse and no
  n×n by n×n product.
- :meth:`EkfFilter.augment` fills the new landmark's cross-covariances: O(n), amortised,
  because the state and covariance live in preallocated arrays that double when full.

The filter never raises on bad numbers: a non-positive-definite innovation covariance, a
non-finite observation or a run of gated-out steps is recorded as a :class:`FilterEvent`
and logged as a warning, and the offending update is skipped.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from pcslam.ekf.layout import ROBOT_DIM, BlockKey, EKFError, StateLayout
from pcslam.ekf.models import MeasurementModel, motion, motion_jacobians
from pcslam.geometry.se2 import wrap_scalar

#: What a prediction's increment depends on besides the pose: ``(block id, B (3, m))``,
#: or a list of such pairs (see :meth:`EkfFilter.predict`).
Depends = tuple[BlockKey, np.ndarray] | list[tuple[BlockKey, np.ndarray]] | None

if TYPE_CHECKING:
    from collections.abc import Iterable, Sequence

__all__ = [
    "DivergenceMonitor",
    "EkfFilter",
    "FilterEvent",
    "Innovation",
    "UpdateResult",
]

logger = logging.getLogger(__name__)

#: Above this state size the rank-2m covariance update runs in row strips, which keeps
#: the temporaries small and the transposed writes in cache.
_STRIP = 64
#: Columns of held-back updates that trigger their pass over P (see _joseph).
_PENDING_RANK = 64
#: The robot pose's rows of the state.
_ROBOT_ROWS = np.arange(ROBOT_DIM)


@dataclass(frozen=True)
class FilterEvent:
    """Something the filter could not do or noticed going wrong.

    Attributes
    ----------
    step : int — the filter's step counter (number of predicts so far).
    kind : str — ``"divergence"``, ``"numerical"`` or ``"bad_input"``.
    message : str — what happened, for a log or a report.
    """

    step: int
    kind: str
    message: str


class DivergenceMonitor:
    """Flag a filter whose observations keep falling outside the validation gate.

    A step in which observations were made but none passed the gate extends a streak; a
    step with at least one accepted observation ends it (steps without observations leave
    it as it is). When a streak reaches ``steps`` an event is recorded and a warning logged,
    once per streak: the estimate has probably diverged (or the map is wrong) and what comes
    out next should not be trusted silently.

    Parameters
    ----------
    steps : int
        K, the number of gated-out steps in a row that counts as divergence.
    """

    def __init__(self, steps: int = 20) -> None:
        if steps < 1:
            raise EKFError(f"divergence steps must be >= 1, got {steps}")
        self.steps = int(steps)
        self.streak = 0
        self.events: list[FilterEvent] = []

    @property
    def diverged(self) -> bool:
        """Whether the current streak of gated-out steps has reached ``steps``."""
        return self.streak >= self.steps

    def record(self, step: int, kind: str, message: str) -> FilterEvent:
        """Append an event and log it as a warning."""
        event = FilterEvent(int(step), kind, message)
        self.events.append(event)
        logger.warning("EKF step %d: %s", event.step, message)
        return event

    def observe(self, step: int, n_observed: int, n_accepted: int) -> FilterEvent | None:
        """Account one step's gating outcome; return the event if one was recorded now.

        Parameters
        ----------
        step : int
        n_observed : int — observations that were tested against the map.
        n_accepted : int — how many of them passed the association gate.
        """
        if n_observed <= 0:
            return None
        if n_accepted > 0:
            self.streak = 0
            return None
        self.streak += 1
        if self.streak == self.steps:
            return self.record(
                step,
                "divergence",
                f"no observation passed the gate for {self.steps} steps in a row "
                f"({n_observed} this step): the estimate has probably diverged",
            )
        return None


class Innovation(NamedTuple):
    """Innovation of one observation (no state change).

    Attributes
    ----------
    nu : (m,) float — ``z - h(x)``, angle wrapped.
    S : (m, m) float — ``H P Hᵀ + R``.
    H_r : (m, 3) float — Jacobian w.r.t. the robot pose.
    H_l : (m, m) float — Jacobian w.r.t. the landmark.
    """

    nu: np.ndarray
    S: np.ndarray
    H_r: np.ndarray
    H_l: np.ndarray

    @property
    def d2(self) -> float:
        """Squared Mahalanobis distance ``nuᵀ S⁻¹ nu`` (inf if S is not invertible)."""
        return mahalanobis2(self.nu, self.S)


class UpdateResult(NamedTuple):
    """What an update did, for gating statistics and NIS tests.

    Attributes
    ----------
    nu : (m,) float — innovation (stacked for a batch).
    S : (m, m) float — innovation covariance.
    nis : float — normalised innovation squared ``nuᵀ S⁻¹ nu``; nan if not applied.
    K_robot : (3, m) float — the robot rows of the Kalman gain.
    applied : bool — False when the update was skipped (an event says why).
    """

    nu: np.ndarray
    S: np.ndarray
    nis: float
    K_robot: np.ndarray
    applied: bool = True


def spd_inverse(S: np.ndarray) -> np.ndarray | None:
    """Inverse of a small symmetric positive definite ``(m, m)`` matrix; None if it is not.

    ``S`` is an innovation covariance (m = 2 or 3), never an n×n matrix. The 2×2 case is in
    closed form because it runs for every observation of every frame.
    """
    if S.shape == (2, 2):
        a, b, c = float(S[0, 0]), float(S[0, 1]), float(S[1, 1])
        det = a * c - b * b
        # Sylvester's criterion; the relative floor rejects numerically singular S.
        if not (a > 0.0 and det > 1e-14 * a * c):
            return None
        return np.array([[c, -b], [-b, a]]) / det
    try:
        chol = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        return None
    l_inv = np.linalg.inv(chol)
    return l_inv.T @ l_inv


def mahalanobis2(nu, S) -> float:
    """``nuᵀ S⁻¹ nu`` via a Cholesky factor; ``inf`` if ``S`` is not positive definite."""
    s_inv = spd_inverse(np.asarray(S, dtype=float))
    if s_inv is None:
        return float("inf")
    return float(nu @ s_inv @ nu)


class EkfFilter:
    """Extended Kalman Filter SLAM over a planar robot pose and 2-D landmarks.

    Parameters
    ----------
    initial_pose : (3,) float, (m, m, rad)
    initial_cov : (3, 3) float, (m², rad²)
    capacity : int
        Initial length of the preallocated state (grown by doubling).
    divergence_steps : int
        K of the :class:`DivergenceMonitor`.

    Attributes
    ----------
    layout : StateLayout — landmark id -> rows of the state.
    step : int — number of :meth:`predict` calls so far.
    monitor : DivergenceMonitor — gating streaks and every recorded event.

    Examples
    --------
    >>> from pcslam.ekf import EkfFilter, PointModel
    >>> f = EkfFilter([0, 0, 0], np.eye(3) * 1e-4)
    >>> model = PointModel()
    >>> lm = f.augment([5.0, 0.1], np.diag([0.01, 0.001]), model)
    >>> f.predict([0.1, 0, 0], np.eye(3) * 1e-4)
    >>> result = f.update(lm, [4.9, 0.1], np.diag([0.01, 0.001]), model)
    """

    def __init__(
        self, initial_pose, initial_cov, *, capacity: int = 64, divergence_steps: int = 20
    ) -> None:
        pose = np.asarray(initial_pose, dtype=float).reshape(-1)
        cov = np.asarray(initial_cov, dtype=float)
        if pose.shape != (3,) or cov.shape != (3, 3):
            raise EKFError(
                f"initial pose must be (3,) and covariance (3, 3), got {pose.shape} and {cov.shape}"
            )
        cap = max(int(capacity), ROBOT_DIM)
        self._x = np.zeros(cap)
        self._Ps = np.zeros((cap, cap))
        # Updates not yet added to the stored P: P = _Ps + U Wᵀ + W Uᵀ with U, W the
        # first _pending_rank columns of _pu, _pw (see _joseph).
        self._pu = np.zeros((0, _PENDING_RANK))
        self._pw = np.zeros((0, _PENDING_RANK))
        self._pending_rank = self._pending_n = 0
        self._x[:3] = pose
        self._x[2] = wrap_scalar(float(pose[2]))
        self._P[:3, :3] = 0.5 * (cov + cov.T)
        self.layout = StateLayout()
        self.step = 0
        self.monitor = DivergenceMonitor(divergence_steps)
        self._idx_cache: dict[int, np.ndarray] = {}

    # ------------------------------------------------------------------ accessors

    @property
    def _P(self) -> np.ndarray:
        """The covariance, the held-back updates added first (see :meth:`_hold`). Every
        method reads and writes ``P`` through this but the update itself and the reads
        that take the held-back updates into account on their own rows."""
        if self._pending_rank:
            self._flush()
        return self._Ps

    def _flush(self) -> None:
        """Add the pending updates to the stored ``P``: one pass over it for all of them."""
        if not self._pending_rank:
            return
        u, w = self._pending()
        self._pending_rank = 0
        n = u.shape[0]
        self._add_sym_rank(self._Ps[:n, :n], u, w)

    def _pending(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The held-back updates as ``(U, W)``, each (n, r) (views); None when none."""
        r = self._pending_rank
        if not r:
            return None
        n = self._pending_n  # the state grows only after a pass (augment reads P first)
        return self._pu[:n, :r], self._pw[:n, :r]

    def _hold(self, u: np.ndarray, w: np.ndarray) -> None:
        """Hold back the update ``P += u wᵀ + w uᵀ`` (each (n, m)), passing over ``P``
        with those held before once they are :data:`_PENDING_RANK` columns."""
        n, m = u.shape
        if self._pending_rank + m > _PENDING_RANK:
            self._flush()
        if m > _PENDING_RANK:
            self._add_sym_rank(self._Ps[:n, :n], u, w)
            return
        if self._pu.shape[0] < n:
            cap = self._Ps.shape[0]
            self._pu, self._pw = np.zeros((cap, _PENDING_RANK)), np.zeros((cap, _PENDING_RANK))
        r = self._pending_rank
        self._pending_n = n
        self._pu[:n, r : r + m] = u
        self._pw[:n, r : r + m] = w
        self._pending_rank = r + m

    def cov_block(self, idx) -> np.ndarray:
        """The covariance of state rows ``idx`` (a copy, ``(k, k)``), without a pass over
        the whole of ``P``."""
        idx = np.asarray(idx, dtype=np.intp)
        out = self._Ps[np.ix_(idx, idx)]
        pending = self._pending()
        if pending is not None:
            u, w = pending[0][idx], pending[1][idx]
            t = u @ w.T
            out += t + t.T
        return out

    @property
    def size(self) -> int:
        """Length ``n`` of the state vector."""
        return self.layout.size

    @property
    def capacity(self) -> int:
        """Length of the preallocated state (>= :attr:`size`)."""
        return self._x.shape[0]

    @property
    def x(self) -> np.ndarray:
        """The state vector, ``(n,)``, a read-only view."""
        v = self._x[: self.size]
        v.flags.writeable = False
        return v

    @property
    def P(self) -> np.ndarray:
        """The state covariance, ``(n, n)``, a read-only view."""
        n = self.size
        v = self._P[:n, :n]
        v.flags.writeable = False
        return v

    @property
    def pose(self) -> np.ndarray:
        """Robot pose ``(3,)``: m, m, rad (a copy)."""
        return self._x[:3].copy()

    @property
    def pose_cov(self) -> np.ndarray:
        """Robot pose covariance ``(3, 3)`` (a copy)."""
        return self.cov_block(_ROBOT_ROWS)

    def landmark(self, lm_id: BlockKey) -> tuple[np.ndarray, np.ndarray]:
        """Mean ``(m,)`` and covariance ``(m, m)`` of one landmark, or of a named block
        (copies)."""
        sl = self.layout.slice_of(lm_id)
        return self._x[sl].copy(), self.cov_block(np.arange(sl.start, sl.stop))

    @property
    def landmark_ids(self) -> list[int]:
        """The landmarks' ids, in the order of their blocks (no named block)."""
        return self.layout.ids

    @property
    def n_landmarks(self) -> int:
        return self.layout.n_landmarks

    @property
    def events(self) -> list[FilterEvent]:
        """Every event recorded so far (divergence, numerical trouble, bad input)."""
        return self.monitor.events

    def record_gating(self, n_observed: int, n_accepted: int) -> FilterEvent | None:
        """Tell the divergence monitor how this step's observations fared at the gate."""
        return self.monitor.observe(self.step, n_observed, n_accepted)

    # ------------------------------------------------------------------ predict

    def predict(self, u, Q, depends: Depends = None) -> None:
        """Propagate the robot pose by an odometry increment.

        ``P_rr <- F P_rr Fᵀ + G Q Gᵀ`` and ``P_rl <- F P_rl``; landmarks do not move. O(n).

        Parameters
        ----------
        u : (3,) float, (m, m, rad) — increment in the robot frame (see
            :func:`pcslam.ekf.models.motion`).
        Q : (3, 3) float — covariance of ``u`` in the same frame (see
            :func:`pcslam.ekf.models.motion_noise`).
        depends : (block id, B (3, m)), optional — ``u`` is a function of that block of
            the state (e.g. the wheels' calibration), evaluated at its mean, and ``B`` its
            Jacobian there: the block then enters the prediction as a second input with
            ``F_c = G B``, ``P_r· <- F P_r· + F_c P_c·`` (the block's own rows included),
            so the increment's error due to the block stays correlated with it; a list of
            such pairs for several blocks (the wheels' calibration and the deskew's
            error, :class:`pcslam.slam.DeskewTwist`). O(n).
        """
        u, Q, depends = self._predict_args(u, Q, depends)
        self.step += 1
        if not math.isfinite(float(u.sum()) + float(Q.sum())):
            self.monitor.record(self.step, "bad_input", "non-finite odometry; predict skipped")
            return
        n = self.size
        P = self._P
        F, G = motion_jacobians(self._x[:3], u)
        prr = self._predicted_robot_cov(F, G, Q, depends)
        self._x[:3] = motion(self._x[:3], u)
        if n > ROBOT_DIM:
            prl = F @ P[:3, 3:n]
            if depends is not None:
                sl, B = depends
                prl += (G @ B) @ P[sl, 3:n]
            P[:3, 3:n] = prl
            P[3:n, :3] = prl.T
        P[:3, :3] = prr

    def preview(self, u, Q, depends: Depends = None):
        """The robot pose ``(3,)`` and covariance ``(3, 3)`` that :meth:`predict` with the
        same arguments would give; the state is not changed. O(m²)."""
        u, Q, depends = self._predict_args(u, Q, depends)
        F, G = motion_jacobians(self._x[:3], u)
        return motion(self._x[:3], u), self._predicted_robot_cov(F, G, Q, depends)

    def preview_joint(self, key: BlockKey, u, Q, depends: Depends = None):
        """Block ``key``'s mean and the robot pose :meth:`preview` gives, stacked ``(m + 3,)``,
        and their joint covariance: the cross-covariance is what :meth:`predict` would
        leave between them (``P_k· Fᵀ`` plus the ``depends`` blocks' share). The state is
        not changed. O(m²)."""
        u, Q, depends = self._predict_args(u, Q, depends)
        F, G = motion_jacobians(self._x[:3], u)
        sl = self.layout.slice_of(key)
        P = self._P
        cross = P[sl, :3] @ F.T
        if depends is not None:
            idx, B = depends
            cross = cross + P[sl, idx] @ (G @ B).T
        prr = self._predicted_robot_cov(F, G, Q, depends)
        cov = np.block([[P[sl, sl], cross], [cross.T, prr]])
        return np.concatenate([self._x[sl], motion(self._x[:3], u)]), 0.5 * (cov + cov.T)

    def _predicted_robot_cov(self, F, G, Q, depends) -> np.ndarray:
        """``P_rr`` after a prediction (symmetrised), from the current ``P``:
        ``F P_rr Fᵀ + G Q Gᵀ``, with ``depends`` plus the block's terms (``F_c = G B``)."""
        P = self._P
        prr = F @ P[:3, :3] @ F.T + G @ Q @ G.T
        if depends is not None:
            sl, B = depends
            f_c = G @ B
            cross = F @ P[:3, sl] @ f_c.T
            prr = prr + cross + cross.T + f_c @ P[np.ix_(sl, sl)] @ f_c.T
        return 0.5 * (prr + prr.T)

    def _predict_args(self, u, Q, depends):
        u = np.asarray(u, dtype=float).reshape(-1)
        Q = np.asarray(Q, dtype=float)
        if u.shape != (3,) or Q.shape != (3, 3):
            raise EKFError(f"predict needs u (3,) and Q (3, 3), got {u.shape} and {Q.shape}")
        if depends is None:
            return u, Q, None
        pairs = [depends] if isinstance(depends[0], (int, np.integer, str)) else list(depends)
        idx, cols = [], []
        for lm_id, B in pairs:
            sl = self.layout.slice_of(lm_id)
            B = np.asarray(B, dtype=float)
            m = sl.stop - sl.start
            if B.shape != (3, m):
                raise EKFError(
                    f"predict's Jacobian for block {lm_id} must be (3, {m}), got {B.shape}"
                )
            idx.append(np.arange(sl.start, sl.stop))
            cols.append(B)
        if not idx:
            return u, Q, None
        return u, Q, (np.concatenate(idx), np.hstack(cols))

    # ------------------------------------------------------------------ update

    def _check(self, lm_id: BlockKey, z, R, model: MeasurementModel):
        block = self.layout.block(lm_id)
        if block.kind != model.kind or block.dim != model.dim:
            raise EKFError(
                f"landmark {lm_id} is a {block.kind!r} of dim {block.dim}; "
                f"it cannot be observed with {model!r}"
            )
        z = np.asarray(z, dtype=float).reshape(-1)
        R = np.asarray(R, dtype=float)
        m = block.dim
        if z.shape != (m,) or R.shape != (m, m):
            raise EKFError(
                f"observation of landmark {lm_id} must be z ({m},) and R ({m}, {m}), "
                f"got {z.shape} and {R.shape}"
            )
        return block, z, R

    def innovation(
        self,
        lm_id: BlockKey,
        z,
        R,
        model: MeasurementModel,
        depends: tuple[BlockKey, np.ndarray] | None = None,
    ) -> Innovation:
        """Innovation of observing landmark ``lm_id`` as ``z``; the state is not changed.

        Costs O(m²): only the robot and landmark blocks of ``P`` are read.

        Parameters
        ----------
        lm_id : int
        z : (m,) float — the observation (units of the model).
        R : (m, m) float — its covariance.
        model : MeasurementModel — of the landmark's kind.
        depends : (block id, B (m, k)), optional — as :meth:`update` takes it: ``S``
            and ``nu`` then hold that block's part too.

        Returns
        -------
        Innovation ``(nu, S, H_r, H_l)``; ``.d2`` is the squared Mahalanobis distance.
        """
        block, z, R = self._check(lm_id, z, R, model)
        if depends is None:
            return self._innovation(block, z, R, model)
        idx, H, nu, h_r, h_l = self._linearized(block, z, model, depends)
        S = H @ self.cov_block(idx) @ H.T + R
        return Innovation(nu, 0.5 * (S + S.T), h_r, h_l)

    def gate_distances(self, lm_ids, z, R, model: MeasurementModel) -> np.ndarray:
        """``innovation(i, z, R, model).d2`` for every landmark ``i`` of ``lm_ids`` at once.

        The association's gating distances (vectorised over the candidates, the same
        ``S`` as :meth:`innovation`; inf where ``S`` is not positive definite). The
        landmarks must be of the model's kind; 2-dimensional models only. O(C).

        Returns
        -------
        (C,) float
        """
        ids = list(lm_ids)
        if not ids:
            return np.zeros(0)
        if model.dim != 2:
            raise EKFError(f"gate_distances needs a 2-D model, got {model!r}")
        starts = self.layout.landmark_rows(ids)[1]
        rows = starts[:, None] + np.arange(2)  # (C, 2)
        x, P = self._x, self._Ps
        z_hat, h_r, h_l = model.linearize_many(x[:3], x[rows])
        nu = model.residual_many(np.asarray(z, dtype=float), z_hat)
        p_rl = np.moveaxis(P[:3][:, rows], 0, 1)  # (C, 3, 2)
        p_ll = P[rows[:, :, None], rows[:, None, :]]  # (C, 2, 2)
        p_rr = P[:3, :3]
        pending = self._pending()
        if pending is not None:  # the held-back updates, on these blocks only: O(C r)
            u, w = pending
            ur, wr, ul, wl = u[:3], w[:3], u[rows], w[rows]  # (3, r), (C, 2, r)
            p_rl = p_rl + np.einsum("ir,cjr->cij", ur, wl) + np.einsum("ir,cjr->cij", wr, ul)
            t = np.einsum("cir,cjr->cij", ul, wl)
            p_ll = p_ll + t + np.swapaxes(t, 1, 2)
            t = ur @ wr.T
            p_rr = p_rr + t + t.T
        cross = np.einsum("cij,cjk,clk->cil", h_r, p_rl, h_l)
        S = (
            np.einsum("cij,jk,clk->cil", h_r, p_rr, h_r)
            + cross
            + np.swapaxes(cross, 1, 2)
            + np.einsum("cij,cjk,clk->cil", h_l, p_ll, h_l)
            + np.asarray(R, dtype=float)
        )
        a, c = S[:, 0, 0], S[:, 1, 1]
        b = 0.5 * (S[:, 0, 1] + S[:, 1, 0])
        det = a * c - b * b
        # The positive-definiteness test of spd_inverse, row by row.
        ok = (a > 0.0) & (det > 1e-14 * a * c)
        n0, n1 = nu[:, 0], nu[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            d2 = (c * n0 * n0 - 2.0 * b * n0 * n1 + a * n1 * n1) / det
        return np.where(ok, d2, np.inf)

    def _innovation(self, block, z, R, model: MeasurementModel) -> Innovation:
        sl = block.slice
        z_hat, h_r, h_l = model.linearize(self._x[:3], self._x[sl])
        nu = model.residual(z, z_hat)
        H = np.concatenate([h_r, h_l], axis=1)
        S = H @ self.cov_block(self._robot_and(block)) @ H.T + R
        return Innovation(nu, 0.5 * (S + S.T), h_r, h_l)

    def update(
        self,
        lm_id: BlockKey,
        z,
        R,
        model: MeasurementModel,
        depends: tuple[BlockKey, np.ndarray] | None = None,
    ) -> UpdateResult:
        """Joseph-form EKF update with one observation of landmark ``lm_id``.

        ``P' = (I - K H) P (I - K H)ᵀ + K R Kᵀ`` expanded with the sparse ``H`` (robot and
        landmark columns only) into ``P - K (P Hᵀ)ᵀ - (P Hᵀ) Kᵀ + K S Kᵀ``, a symmetric
        rank-2m correction: O(n² m), exactly symmetric.

        Parameters
        ----------
        lm_id : int
        z : (m,) float
        R : (m, m) float
        model : MeasurementModel
        depends : (block id, B (m, k)), optional — the observation's error also holds
            ``B`` times that block of the state (e.g. an error several observations
            share, estimated with them): its columns join ``H``. O(n² m) still.

        Returns
        -------
        UpdateResult ``(nu, S, nis, K_robot, applied)``.
        """
        block, z, R = self._check(lm_id, z, R, model)
        idx, H, nu, _, _ = self._linearized(block, z, model, depends)
        result = self._joseph(idx, H, nu, None, z, R)
        if result.applied:
            self._canonical(block, model)
        return result

    def _linearized(self, block, z, model: MeasurementModel, depends):
        """``(idx, H, nu, H_r, H_l)`` of an observation of ``block``: the state indices
        ``H`` acts on (robot, landmark, and ``depends``' block), ``H`` and the innovation."""
        z_hat, h_r, h_l = model.linearize(self._x[:3], self._x[block.slice])
        idx = self._robot_and(block)
        H = np.concatenate([h_r, h_l], axis=1)
        if depends is not None:
            other, B = depends
            sl = self.layout.slice_of(other)
            B = np.asarray(B, dtype=float)
            if other == block.key or B.shape != (model.dim, sl.stop - sl.start):
                raise EKFError(
                    f"the Jacobian for block {other} must be "
                    f"({model.dim}, {sl.stop - sl.start}) and another block than {block.key}"
                )
            # The block's current estimate of the error is part of the prediction.
            z_hat = z_hat + B @ self._x[sl]
            idx = np.concatenate([idx, np.arange(sl.start, sl.stop)])
            H = np.concatenate([H, B], axis=1)
        return idx, H, model.residual(z, z_hat), h_r, h_l

    def update_batch(
        self,
        ids: Sequence[int],
        zs: Sequence,
        Rs: Sequence,
        models: Sequence[MeasurementModel] | MeasurementModel,
    ) -> UpdateResult:
        """One Joseph-form update with several observations stacked (O(n² M), M rows).

        The observations are linearised at the same prior state, so the result equals
        sequential updates exactly for linear models and to first order otherwise. A
        landmark may appear more than once.

        Parameters
        ----------
        ids : sequence of int, length k
        zs : sequence of (m_i,) float
        Rs : sequence of (m_i, m_i) float — observations are independent of each other.
        models : a MeasurementModel per observation, or one for all.

        Returns
        -------
        UpdateResult with the stacked ``nu`` (M,), ``S`` (M, M) and ``K_robot`` (3, M).
        """
        k = len(ids)
        if isinstance(models, MeasurementModel):
            models = [models] * k
        if not (len(zs) == len(Rs) == len(models) == k):
            raise EKFError("update_batch needs as many observations, covariances and models as ids")
        if k == 0:
            return UpdateResult(np.zeros(0), np.zeros((0, 0)), 0.0, np.zeros((3, 0)), False)
        checked = [
            self._check(i, z, R, mod) for i, z, R, mod in zip(ids, zs, Rs, models, strict=True)
        ]
        cols: dict[int, int] = {}
        width = ROBOT_DIM
        for block, _, _ in checked:
            if block.key not in cols:
                cols[block.key] = width
                width += block.dim
        rows = sum(block.dim for block, _, _ in checked)
        H = np.zeros((rows, width))
        nu = np.zeros(rows)
        R_all = np.zeros((rows, rows))
        r = 0
        pose = self._x[:3]
        for (block, z, R), model in zip(checked, models, strict=True):
            m = block.dim
            z_hat, h_r, h_l = model.linearize(pose, self._x[block.slice])
            nu[r : r + m] = model.residual(z, z_hat)
            H[r : r + m, :3] = h_r
            c = cols[block.key]
            H[r : r + m, c : c + m] += h_l
            R_all[r : r + m, r : r + m] = R
            r += m
        idx = self.layout.indices(cols, robot=True)
        S = H @ self.cov_block(idx) @ H.T + R_all
        result = self._joseph(
            idx, H, nu, 0.5 * (S + S.T), np.concatenate([c[1] for c in checked]), R_all
        )
        if result.applied:
            seen = set()
            for (block, _, _), model in zip(checked, models, strict=True):
                if block.key not in seen:
                    seen.add(block.key)
                    self._canonical(block, model)
        return result

    def _robot_and(self, block) -> np.ndarray:
        """State rows ``[0, 1, 2, block...]`` (cached until :meth:`marginalise` moves blocks)."""
        idx = self._idx_cache.get(block.key)
        if idx is None:
            idx = np.concatenate([np.arange(ROBOT_DIM), np.arange(block.start, block.stop)])
            self._idx_cache[block.key] = idx
        return idx

    def _joseph(self, idx, H, nu, S, z, R) -> UpdateResult:
        """Apply the update with sparse ``H`` (m × len(idx)) acting on state rows ``idx``.

        ``S`` may be None: it is then formed from ``P Hᵀ`` (which the update needs anyway).
        """
        m = nu.shape[0]
        n = self.size
        P = self._Ps[:n, :n]
        pht = P[:, idx] @ H.T  # P Hᵀ, (n, m): only the observed columns of P take part
        pending = self._pending()
        if pending is not None:
            # The updates since the last pass over P, on the observed columns only: O(n r m).
            u, w = pending
            pht += u @ (w[idx].T @ H.T) + w @ (u[idx].T @ H.T)
        if S is None:
            S = H @ pht[idx] + R
            S = 0.5 * (S + S.T)
        if not math.isfinite(float(z.sum()) + float(R.sum())):
            self.monitor.record(self.step, "bad_input", "non-finite observation; update skipped")
            return UpdateResult(nu, S, float("nan"), np.zeros((3, m)), False)
        s_inv = spd_inverse(S)
        if s_inv is None:
            self.monitor.record(
                self.step,
                "numerical",
                "innovation covariance is not positive definite; update skipped "
                "(check R and the state covariance)",
            )
            return UpdateResult(nu, S, float("nan"), np.zeros((3, m)), False)
        gain = pht @ s_inv  # K = P Hᵀ S⁻¹, (n, m)
        nis = float(nu @ s_inv @ nu)
        self._x[:n] += gain @ nu
        self._x[2] = wrap_scalar(float(self._x[2]))
        # Joseph: P - K PHtᵀ - PHt Kᵀ + K S Kᵀ = P + K Bᵀ + B Kᵀ with B = K S / 2 - PHt.
        # Held back and added with the next ones in one pass over P: a step's updates
        # each touch all of P, and on a large map reading and writing it is their cost.
        self._hold(gain, 0.5 * (gain @ S) - pht)
        robot = self.cov_block(_ROBOT_ROWS)
        if not (robot[0, 0] >= 0.0 and robot[1, 1] >= 0.0 and robot[2, 2] >= 0.0):
            self.monitor.record(
                self.step, "numerical", "robot pose variance became negative or NaN"
            )
        return UpdateResult(nu, S, nis, gain[:3].copy(), True)

    @staticmethod
    def _add_sym_rank(P: np.ndarray, A: np.ndarray, B: np.ndarray) -> None:
        """``P += A Bᵀ + B Aᵀ`` in place, keeping ``P`` exactly symmetric.

        Mirrored entries receive bit-identical increments, so a symmetric ``P`` stays
        symmetric without a separate (transposing) symmetrisation pass. Every write to
        the filter's ``P`` is symmetric, so below the diagonal strips the sum is not
        formed again but copied from above it: the same bits, and the transposed
        read-add-write (most of this update's time on a large map) becomes a copy.
        """
        n = P.shape[0]
        if n <= _STRIP:
            U = A @ B.T
            U += U.T
            P += U
            return
        ab = np.hstack([A, B])
        ba = np.hstack([B, A])
        for i in range(0, n, _STRIP):
            j = min(i + _STRIP, n)
            V = A[i:j] @ B[i:j].T
            V += V.T
            P[i:j, i:j] += V
            if j < n:
                upper = P[i:j, j:]
                upper += ab[i:j] @ ba[j:].T  # (A Bᵀ + B Aᵀ)[i:j, j:]
                P[j:, i:j] = upper.T

    def _canonical(self, block, model: MeasurementModel) -> None:
        sl = block.slice
        lm, J = model.canonical(self._x[sl])
        self._x[sl] = lm
        if J is not None:
            # A chart change of the landmark (e.g. a line's rho sign): rotate its rows and
            # columns of P by J. O(n m).
            n = self.size
            rows = J @ self._P[sl, :n]
            self._P[sl, :n] = rows
            self._P[:n, sl] = rows.T
            blk = J @ self._P[sl, sl] @ J.T
            self._P[sl, sl] = 0.5 * (blk + blk.T)

    def diffuse(self, lm_id: BlockKey, Q) -> None:
        """Process noise on one block: ``P_ll += Q`` (a block that drifts as a random
        walk, e.g. a scan matcher's odometry frame). O(m²)."""
        sl = self.layout.slice_of(lm_id)
        Q = np.asarray(Q, dtype=float)
        self._P[sl, sl] += 0.5 * (Q + Q.T)

    def renew(self, lm_id: BlockKey, mean, cov) -> None:
        """Forget block ``lm_id`` and enter it again as :meth:`add_landmark` would, in its
        place: the given mean and covariance, no correlation with the rest (marginalising
        the old block out and adding a fresh one, without moving the others). O(n)."""
        sl = self.layout.slice_of(lm_id)
        mean = np.asarray(mean, dtype=float).reshape(-1)
        cov = np.asarray(cov, dtype=float)
        m = sl.stop - sl.start
        if mean.shape != (m,) or cov.shape != (m, m):
            raise EKFError(f"renew needs a mean ({m},) and covariance ({m}, {m}) for {lm_id}")
        n = self.size
        self._P[sl, :n] = 0.0
        self._P[:n, sl] = 0.0
        self._P[sl, sl] = 0.5 * (cov + cov.T)
        self._x[sl] = mean

    def reanchor(self, lm_id: BlockKey, z, R, model: MeasurementModel) -> None:
        """Forget what block ``lm_id`` knew: re-initialise it from the observation ``z``
        as :meth:`augment` would, in its place (its mean, cross-covariances and
        covariance). O(n)."""
        block, z, R = self._check(lm_id, z, R, model)
        lm, g_r, g_z = model.inverse_linearize(self._x[:3], z)
        n = self.size
        sl = block.slice
        P = self._P
        cross = g_r @ P[:3, :n]
        P[sl, :n] = cross
        P[:n, sl] = cross.T
        pll = cross[:, :3] @ g_r.T + g_z @ R @ g_z.T
        P[sl, sl] = 0.5 * (pll + pll.T)
        self._x[sl] = lm
        self._canonical(block, model)

    # ------------------------------------------------------------------ augment

    def reserve(self, size: int) -> None:
        """Make room for a state of length ``size`` (doubling), so later augments do not copy."""
        cap = self._x.shape[0]
        if size <= cap:
            return
        while cap < size:
            cap *= 2
        n = self.size
        x = np.zeros(cap)
        x[:n] = self._x[:n]
        P = np.zeros((cap, cap))
        P[:n, :n] = self._P[:n, :n]  # the held-back updates added first
        self._x, self._Ps = x, P

    def augment(
        self, z, R, model: MeasurementModel, lm_id: int | None = None, *, name: str | None = None
    ) -> BlockKey:
        """Add a landmark from its first observation (the inverse observation model).

        ``l = g(x_r, z)``, ``P_l,all = G_r P_r,all`` and ``P_ll = G_r P_rr G_rᵀ + G_z R G_zᵀ``:
        O(n), amortised over the doubling of the arrays.

        Parameters
        ----------
        z : (m,) float — observation from the current pose.
        R : (m, m) float — its covariance.
        model : MeasurementModel — gives the kind, the inverse and its Jacobians.
        lm_id : int, optional — id to use (default: the next free one).
        name : str, optional — instead a named auxiliary block, no landmark (see
            :mod:`pcslam.ekf.layout`): e.g. a scan matcher's odometry frame.

        Returns
        -------
        The new landmark's id (the block's name with ``name``).
        """
        z = np.asarray(z, dtype=float).reshape(-1)
        R = np.asarray(R, dtype=float)
        m = model.dim
        if z.shape != (m,) or R.shape != (m, m):
            raise EKFError(f"augment needs z ({m},) and R ({m}, {m}), got {z.shape}, {R.shape}")
        lm, g_r, g_z = model.inverse_linearize(self._x[:3], z)
        lm, J = model.canonical(lm)
        if J is not None:
            g_r, g_z = J @ g_r, J @ g_z
        n = self.size
        self.reserve(n + m)
        new_id = self._add_block(model.kind, m, lm_id, name)
        P = self._P
        cross = g_r @ P[:3, :n]  # (m, n)
        P[n : n + m, :n] = cross
        P[:n, n : n + m] = cross.T
        pll = cross[:, :3] @ g_r.T + g_z @ R @ g_z.T
        P[n : n + m, n : n + m] = 0.5 * (pll + pll.T)
        self._x[n : n + m] = lm
        return new_id

    def add_landmark(
        self, mean, cov, kind: str, lm_id: int | None = None, *, name: str | None = None
    ) -> BlockKey:
        """Add a landmark with a given mean and covariance, uncorrelated with the rest.

        For a prior map (surveyed landmarks), for a named auxiliary block (``name``: its
        prior, e.g. the wheels' calibration) and for tests.

        Parameters
        ----------
        mean : (m,) float
        cov : (m, m) float
        kind : str — ``"line"`` or ``"point"`` (a named block's own kind).
        lm_id : int, optional
        name : str, optional — a named auxiliary block instead of a landmark.

        Returns
        -------
        The new landmark's id (the block's name with ``name``).
        """
        mean = np.asarray(mean, dtype=float).reshape(-1)
        cov = np.asarray(cov, dtype=float)
        m = mean.shape[0]
        if cov.shape != (m, m):
            raise EKFError(f"landmark covariance must be ({m}, {m}), got {cov.shape}")
        n = self.size
        self.reserve(n + m)
        new_id = self._add_block(kind, m, lm_id, name)
        self._P[n : n + m, : n + m] = 0.0
        self._P[:n, n : n + m] = 0.0
        self._P[n : n + m, n : n + m] = 0.5 * (cov + cov.T)
        self._x[n : n + m] = mean
        return new_id

    def marginalise(self, keys: Iterable[BlockKey]) -> None:
        """Take blocks ``keys`` out of the state: for a Gaussian, marginalising a block
        out is dropping its rows and columns, so what remains is exactly the joint of
        the rest. The blocks after them move up (their keys stay). O(n²)."""
        keys = list(keys)
        if not keys:
            return
        n = self.size
        drop = np.zeros(n, dtype=bool)
        for key in keys:
            drop[self.layout.slice_of(key)] = True
        keep = np.flatnonzero(~drop)
        P = self._P
        m = keep.size
        self._x[:m] = self._x[keep]
        P[:m, :m] = P[np.ix_(keep, keep)]
        self._x[m:n] = 0.0
        P[m:n, :n] = 0.0
        P[:m, m:n] = 0.0
        self.layout.remove(keys)
        self._idx_cache.clear()

    def clone_robot(self, name: str) -> None:
        """Hold a copy of the robot pose in the named block ``name`` (added on first use):
        its mean, and the robot's rows and columns of ``P`` (stochastic cloning). The
        copy then stays where the robot was while the robot moves on, correlated with it
        through every later prediction and update, so the two blocks' joint covariance
        is the filter's own uncertainty of the motion between. O(n)."""
        if not self.layout.contains(name):
            n = self.size
            self.reserve(n + ROBOT_DIM)
            self.layout.add_named(name, "pose", ROBOT_DIM)
        sl = self.layout.slice_of(name)
        n = self.size
        P = self._P
        P[sl, :n] = P[:3, :n]
        P[:n, sl] = P[:n, :3]
        P[sl, sl] = P[:3, :3]
        self._x[sl] = self._x[:3]

    def joint(self, *keys: BlockKey) -> tuple[np.ndarray, np.ndarray]:
        """The mean and covariance of the robot pose (key ``"robot"``) and named or
        landmark blocks, stacked in the order given."""
        idx = np.concatenate(
            [
                np.arange(ROBOT_DIM)
                if k == "robot"
                else np.arange(self.layout.slice_of(k).start, self.layout.slice_of(k).stop)
                for k in keys
            ]
        )
        return self._x[idx].copy(), self.cov_block(idx)

    def _add_block(self, kind: str, dim: int, lm_id: int | None, name: str | None) -> BlockKey:
        """A new block in the layout: landmark ``lm_id`` (None: the next id), or the
        auxiliary block ``name``."""
        if name is None:
            return self.layout.add(kind, dim, lm_id)
        if lm_id is not None:
            raise EKFError(f"a block is a landmark (id {lm_id}) or named ({name!r}), not both")
        return self.layout.add_named(name, kind, dim)

    def __repr__(self) -> str:
        return (
            f"EkfFilter(pose={np.array2string(self._x[:3], precision=3)}, "
            f"n_landmarks={self.n_landmarks}, size={self.size}, step={self.step})"
        )
