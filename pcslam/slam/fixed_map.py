"""The filter of the second pass: the robot localised against a fixed landmark map."""

from __future__ import annotations

import numpy as np

from pcslam.ekf import EKFError, EkfFilter, UpdateResult
from pcslam.ekf.filter import spd_inverse
from pcslam.ekf.models import OdometryFrameModel
from pcslam.geometry.se2 import wrap_scalar
from pcslam.slam.states import PoseOdometry, WheelStates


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

        A scan matcher's odometry frame (``experimental.slam.fusion.model: pose``) is
        estimated with the robot: its own observations take the full update (the fixed
        landmarks, not correlated with either, stay as they are), and a landmark's
        corrects it through its correlation with the robot. An error shared with other
        observations (``depends``, the deskew's) is not estimated here: its share is
        noise."""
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
        framed = PoseOdometry.BLOCK in self.layout
        with_robot = [i for i in (PoseOdometry.BLOCK, WheelStates.BLOCK) if i in self.layout]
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
            self._canonical(self.layout.block(PoseOdometry.BLOCK), OdometryFrameModel())
        return UpdateResult(inn.nu, inn.S, float(inn.nu @ s_inv @ inn.nu), gain[:3], True)

    def augment(self, z, R, model, lm_id: int | None = None, *, name: str | None = None):
        """Not allowed for landmarks (the map is fixed); a scan matcher's odometry
        frame is estimated with the robot (and so are the wheels' calibration states,
        added with :meth:`add_landmark`)."""
        if model.kind == OdometryFrameModel.kind:
            return EkfFilter.augment(self, z, R, model, lm_id, name=name)
        raise EKFError("a fixed-map filter takes no new landmarks")
