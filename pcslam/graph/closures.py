"""Loop closures for the pose graph: where the path comes back, match the scans.

For a new keyframe ``j``, an earlier keyframe ``i`` is a *candidate* when the robot is
back where it was: far enough along the path that ``i`` is not in the local map the scan
matcher already holds, and close enough, as the graph places the two, that their scans
can overlap. The graph's own uncertainty of ``j`` seen from ``i`` (the joint marginal)
then sets everything else:

1. *Search.* ``j``'s scan is matched onto the submap of ``i`` and its neighbours by the
   correlative matcher (:func:`pcslam.geometry.correlative.correlative_match`) over the
   3-sigma window of that uncertainty, which finds the right basin after metres of drift,
   then refined by point-to-line Gauss-Newton with the registration's covariance.
2. *Verification.* The match must explain the scan (most of its points on the submap's
   lines), and agree with the graph's prediction within the chi-square gate of their
   summed covariances: a corridor's look-alike place a few metres off is rejected there.
   What passes still enters the graph behind a robust kernel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import chi2

from pcslam.geometry.correlative import LikelihoodField, correlative_match
from pcslam.geometry.registration import (
    align_point_to_line,
    point_to_line_terms,
    residual_covariance,
    voxel_means,
)
from pcslam.geometry.se2 import relative, transform_points
from pcslam.graph.posegraph import PoseGraph

__all__ = ["Keyframe", "LoopCloser", "LoopStats"]

#: The registration's residuals along one wall are not independent (its relief, the
#: submap's own placement): its Hessian covariance is scaled by this to stand for the
#: closure's error (the smoother's loop closures took the same).
CORRELATED_RESIDUALS = 10.0
#: A match must put at least this share of the scan's points on the submap's lines: a
#: scan that mostly sees what the submap does not is not at the same place.
MIN_EXPLAINED = 0.5
#: Neighbouring keyframes on either side of a candidate that make up its submap.
SUBMAP_HALF = 3
#: Point-to-line neighbourhood of the refinement (target points per line fit, the
#: flatness of a line, the fit's radius in cells).
LINE_K, LINE_FLATNESS, LINE_RADIUS_CELLS = 6, 0.3, 10


@dataclass(frozen=True, eq=False)
class Keyframe:
    """A keyframe's scan: ``points`` (n, 2) in its base frame, thinned; ``travel`` (m)
    along the path at it; ``frame`` the frame index it was taken at."""

    frame: int
    points: np.ndarray
    travel: float
    reach: float


@dataclass
class LoopStats:
    """What the search did, by outcome."""

    candidates: int = 0
    accepted: int = 0
    rejected: dict[str, int] = field(
        default_factory=lambda: {"unexplained": 0, "inconsistent": 0, "sparse": 0}
    )

    def summary(self) -> dict:
        return {
            "loop_candidates": self.candidates,
            "loop_closures": self.accepted,
            "loop_rejected": dict(self.rejected),
        }


class LoopCloser:
    """Finds, verifies and adds loop closures to a :class:`PoseGraph`.

    Parameters
    ----------
    resolution : float, m — the likelihood field's cells and the scans' thinning.
    local_travel : float or None, m — keyframes closer than this along the path are the
        local map's, not loops; None: the keyframes' typical reach (the median of their
        scans' 90th-percentile ranges), beyond which the scans no longer see the same
        place.
    gate : float — chi-square quantile (3 DoF) a closure must pass against the graph.
    cauchy : float — the closures' Cauchy kernel scale, as a share of the verification
        gate (in the innovation's standard deviations).
    max_window : (3,) float — the widest search (m, m, rad), however uncertain the graph.
    """

    def __init__(
        self,
        *,
        resolution: float,
        local_travel: float | None = None,
        gate: float,
        cauchy: float,
        max_window: tuple[float, float, float],
    ) -> None:
        self.resolution = float(resolution)
        self.local_travel = None if local_travel is None else float(local_travel)
        self.gate = float(chi2.ppf(gate, 3))
        self.cauchy = float(cauchy)
        self.max_window = np.asarray(max_window, dtype=float)
        self.keyframes: list[Keyframe] = []
        # The keyframes' travel and reach as arrays, for the candidates' search.
        self._travel = np.zeros(0)
        self._reach = np.zeros(0)
        self.stats = LoopStats()

    def add(self, frame: int, points: np.ndarray, travel: float) -> Keyframe:
        """Keep a new keyframe's scan (points in its base frame)."""
        pts = voxel_means(np.asarray(points, dtype=float).reshape(-1, 2), self.resolution)
        reach = float(np.percentile(np.hypot(pts[:, 0], pts[:, 1]), 90)) if len(pts) else 0.0
        kf = Keyframe(int(frame), pts, float(travel), reach)
        self.keyframes.append(kf)
        self._travel = np.append(self._travel, kf.travel)
        self._reach = np.append(self._reach, kf.reach)
        return kf

    def candidates(self, graph: PoseGraph, j: int) -> list[int]:
        """Earlier keyframes ``j`` may close a loop with, nearest first."""
        kj = self.keyframes[j]
        poses = graph.poses()
        local = self.local_travel
        if local is None:
            local = float(np.median(self._reach))
        # Keyframes are in travel order: those before the first within ``local`` of j.
        travel = self._travel[:j]
        near = np.flatnonzero(kj.travel - travel < local)
        n = int(near[0]) if near.size else j
        diff = poses[:n, :2] - poses[j, :2]
        d = np.hypot(diff[:, 0], diff[:, 1])
        ok = np.flatnonzero(d < np.minimum(self._reach[:n], kj.reach))
        # nearest first, ties by index (as sorting (d, i) pairs)
        return [int(i) for i in ok[np.lexsort((ok, d[ok]))]]

    def _submap(self, graph: PoseGraph, i: int) -> np.ndarray:
        poses = graph.poses()
        lo, hi = max(0, i - SUBMAP_HALF), min(len(self.keyframes) - 1, i + SUBMAP_HALF)
        parts = [
            transform_points(relative(poses[i], poses[k]), self.keyframes[k].points)
            for k in range(lo, hi + 1)
        ]
        return voxel_means(np.vstack(parts), self.resolution)

    def match(self, graph: PoseGraph, i: int, j: int):
        """Keyframe ``j`` matched onto ``i``'s submap: ``(z, cov)`` or ``(None, reason)``."""
        source = self.keyframes[j].points
        target = self._submap(graph, i)
        if len(source) < 3 * LINE_K or len(target) < 3 * LINE_K:
            return None, "sparse"
        predicted, s_pred = graph.relative(i, j)
        sd = np.sqrt(np.maximum(np.diag(s_pred), 0.0))
        res = self.resolution
        floor = np.array([res, res, res / max(self.keyframes[j].reach, res)])
        window = np.clip(3.0 * sd, floor, self.max_window)
        lf = LikelihoodField.from_points(target, res, 2.0 * res, 6.0 * res)
        # A point within one cell of the submap scores exp(-1/8) on the field: a scan the
        # submap explains by MIN_EXPLAINED scores at least about that share.
        coarse = correlative_match(source, lf, predicted, window, min_score=0.8 * MIN_EXPLAINED)
        if coarse is None:
            return None, "unexplained"
        tree = cKDTree(target)
        radius = LINE_RADIUS_CELLS * res
        gate = 4.0 * res
        pose = align_point_to_line(
            source,
            coarse.pose,
            target,
            tree,
            gate=gate,
            kernel=res,
            iterations=15,
            k=LINE_K,
            radius=radius,
            max_flatness=LINE_FLATNESS,
            prior_information=np.full(3, 1e-6),
            prior_variance=res * res,
            convergence=1e-5,
        )
        jac, resid = point_to_line_terms(
            source,
            pose,
            target,
            tree,
            gate=2.0 * res,
            k=LINE_K,
            radius=radius,
            max_flatness=LINE_FLATNESS,
        )
        inlier = np.abs(resid) < res
        if inlier.sum() < MIN_EXPLAINED * len(source):
            return None, "unexplained"
        cov, _ = residual_covariance(jac[inlier], resid[inlier], 0.5 * res)
        cov = CORRELATED_RESIDUALS * cov
        err = relative(predicted, pose)
        err[2] = math.remainder(err[2], 2.0 * math.pi)
        innovation = s_pred + cov
        d2 = float(err @ np.linalg.solve(innovation, err))
        if d2 > self.gate:
            return None, "inconsistent"
        # The kernel's scale in the closure's own sigmas: the gate, stretched by how much
        # wider the innovation is than the closure (a true closure after long drift is
        # many of its own sigmas from the graph, and must not be taken for an outlier).
        white = np.linalg.cholesky(np.linalg.inv(cov))
        stretch = float(np.linalg.eigvalsh(white.T @ innovation @ white).max())
        return (pose, cov, self.cauchy * math.sqrt(self.gate * stretch)), None

    def close(self, graph: PoseGraph, j: int) -> int:
        """Try keyframe ``j`` against its nearest candidate; returns closures added (0/1)."""
        cands = self.candidates(graph, j)
        if not cands:
            return 0
        i = cands[0]
        self.stats.candidates += 1
        found, reason = self.match(graph, i, j)
        if found is None:
            self.stats.rejected[reason] += 1
            return 0
        pose, cov, scale = found
        graph.close(i, j, pose, cov, cauchy=scale)
        self.stats.accepted += 1
        return 1
