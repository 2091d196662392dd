"""A planar pose graph solved incrementally by GTSAM's iSAM2.

Nodes are keyframe poses ``(x, y, theta)``; factors are relative poses between two of
them, each with its covariance: the motion between consecutive keyframes, and the loop
closures found between a keyframe and an earlier one. Loop closures carry a robust kernel,
so one wrong closure that slipped through verification bends the graph a little instead
of folding it.
"""

from __future__ import annotations

import gtsam
import numpy as np

from pcslam import PcslamError

__all__ = ["PoseGraph"]


def _pose2(p) -> gtsam.Pose2:
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def _vec(p: gtsam.Pose2) -> np.ndarray:
    return np.array([p.x(), p.y(), p.theta()])


def _gaussian(cov: np.ndarray) -> gtsam.noiseModel.Base:
    cov = 0.5 * (np.asarray(cov, dtype=float) + np.asarray(cov, dtype=float).T)
    w, v = np.linalg.eigh(cov)
    if not np.all(np.isfinite(w)) or w[0] <= 0.0:
        raise PcslamError(
            "pose graph: a factor's covariance is not positive definite; its source "
            "(scan matching or odometry) gave an unusable covariance."
        )
    return gtsam.noiseModel.Gaussian.Covariance(cov)


class PoseGraph:
    """Keyframes and the relative-pose factors between them.

    GTSAM's ``BetweenFactorPose2`` measures the pose of ``j`` in the frame of ``i``, and
    takes the covariance in ``j``'s tangent space (a right perturbation), as the scan
    matcher's registration covariance is given.

    Parameters
    ----------
    first : (3,) float — the first keyframe's pose; it defines the map's frame.
    first_cov : (3, 3) float — its prior covariance (tiny: the frame is fixed there).
    relinearize : float — iSAM2's relinearisation threshold (on the tangent-space delta).
    """

    def __init__(self, first, first_cov, *, relinearize: float = 0.01) -> None:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(relinearize)
        # QR, not Cholesky: a chain of millimetre-tight scan-matched factors under a
        # fixed first pose squares into a system Cholesky calls indeterminate.
        params.setFactorization("QR")
        self._isam = gtsam.ISAM2(params)
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._estimate: gtsam.Values | None = None
        self._poses = np.zeros((0, 3))
        self._n = 0
        self.loops: list[tuple[int, int]] = []
        self._graph.add(gtsam.PriorFactorPose2(0, _pose2(first), _gaussian(first_cov)))
        self._values.insert(0, _pose2(first))
        self._n = 1
        self.update()

    def __len__(self) -> int:
        return self._n

    def add(self, guess, z, cov) -> int:
        """A new keyframe at ``guess`` (world), ``z`` (its pose seen from the last one) with
        covariance ``cov``; returns its index."""
        i = self._n
        self._graph.add(gtsam.BetweenFactorPose2(i - 1, i, _pose2(z), _gaussian(cov)))
        self._values.insert(i, _pose2(guess))
        self._poses = np.vstack([self._poses, np.asarray(guess, dtype=float).reshape(1, 3)])
        self._n += 1
        return i

    def close(self, i: int, j: int, z, cov, *, cauchy: float) -> None:
        """A loop closure: keyframe ``j``'s pose seen from ``i`` (``z``, ``cov``), weighted
        by a Cauchy kernel of scale ``cauchy`` (in standard deviations)."""
        if not (0 <= i < self._n and 0 <= j < self._n):
            raise PcslamError(f"pose graph: loop closure {i} -> {j} names a missing keyframe.")
        kernel = gtsam.noiseModel.mEstimator.Cauchy.Create(float(cauchy))
        noise = gtsam.noiseModel.Robust.Create(kernel, _gaussian(cov))
        self._graph.add(gtsam.BetweenFactorPose2(int(i), int(j), _pose2(z), noise))
        self.loops.append((int(i), int(j)))

    def update(self, iterations: int = 1) -> None:
        """Fold the new keyframes and factors in (one iSAM2 step, then ``iterations - 1``
        more relinearisations, which a loop closure wants)."""
        self._isam.update(self._graph, self._values)
        for _ in range(max(int(iterations), 1) - 1):
            self._isam.update()
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._estimate = est = self._isam.calculateEstimate()
        # All at once in C++ (the same x, y, theta() as each atPose2's, in key order): read
        # one by one, every keyframe cost as much as the whole path so far.
        self._poses = np.ascontiguousarray(gtsam.utilities.extractPose2(est)).reshape(-1, 3)

    def pose(self, i: int) -> np.ndarray:
        """Keyframe ``i``'s estimated pose (3,) (as of the last :meth:`update`; its guess
        if it was added since)."""
        return self._poses[int(i)].copy()

    def poses(self) -> np.ndarray:
        """Every keyframe's estimated pose, (n, 3) (as of the last :meth:`update`)."""
        return self._poses

    def marginal(self, i: int) -> np.ndarray:
        """Keyframe ``i``'s marginal covariance (3, 3), in its tangent space."""
        return np.asarray(self._isam.marginalCovariance(int(i)))

    def relative(self, i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
        """Keyframe ``j``'s pose seen from ``i`` and its covariance (3, 3) in ``j``'s
        tangent space, from the joint marginal of the two."""
        pi, pj = self._estimate.atPose2(int(i)), self._estimate.atPose2(int(j))
        rel = pi.between(pj)
        keys = gtsam.KeyVector([int(i), int(j)])
        joint = self._isam.jointMarginalCovariance(keys)
        full = np.block(
            [
                [joint.at(int(i), int(i)), joint.at(int(i), int(j))],
                [joint.at(int(j), int(i)), joint.at(int(j), int(j))],
            ]
        )
        # z = inv(pi) pj; perturbations xi_i, xi_j (right): dz = -Ad(inv(z)) xi_i + xi_j.
        jac = np.hstack([-np.asarray(rel.inverse().AdjointMap()), np.eye(3)])
        cov = jac @ full @ jac.T
        return _vec(rel), 0.5 * (cov + cov.T)
