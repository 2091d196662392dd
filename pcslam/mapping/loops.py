"""Loop closures from the scans: keyframe submaps matched where the path comes back.

The filter closes a loop only when it re-associates an old landmark; after a long
stretch of drift it often makes a new one instead, and the map keeps the wall twice. This
step finds the places the path revisits and measures, from the scans alone, where the
robot was relative to its earlier visit:

1. *Keyframes* every ``keyframe_distance`` of travel (or ``keyframe_angle`` of turn),
   each with a *submap*: the horizontal scans within ``submap_travel`` of it on the path,
   deskewed and placed in the keyframe's frame by the path, voxel-thinned.
2. *Candidates*: keyframes within ``search_radius`` of an earlier one at least
   ``min_separation`` of travel before it, with headings at most
   ``max_heading_difference`` apart; the nearest ``candidates`` per keyframe.
3. *Matching*: the later submap registered onto the earlier one by point-to-line
   Gauss-Newton (:func:`pcslam.geometry.registration.align_point_to_line`, the scan
   matcher's) from the path's relative pose, in rounds of shrinking gates. A match
   counts when enough of the source lies on the target's lines; its covariance is the
   registration's (along a corridor it does not constrain the axis).

Each accepted match is a relative-pose factor between two frames for the smoother
(:func:`pcslam.ekf.smoother.smooth`), which weighs it against everything else with a
Cauchy kernel. No ground truth is used.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from pcslam import PcslamError
from pcslam.evaluation.mesh import thin_points
from pcslam.evaluation.trajectory import path_length
from pcslam.features.deskew import deskew_by_increment
from pcslam.geometry.registration import (
    align_point_to_line,
    point_to_line_terms,
    residual_covariance,
)
from pcslam.geometry.se2 import relative, transform_points, wrap_angle
from pcslam.types import Frame

if TYPE_CHECKING:
    from pcslam.config import LoopsConfig


@dataclass
class LoopClosures:
    """The accepted loop closures and what was tried.

    Attributes
    ----------
    factors : list of ``(a, b, z, cov)`` — frame ``b``'s pose seen from frame ``a``'s
        (``z`` (3,)) and its covariance (3, 3): relative-pose factors.
    keyframes : (n,) int — frame index of each keyframe.
    tried : int — candidates matched.
    rejected : dict — candidates not used, by reason.
    """

    factors: list[tuple[int, int, np.ndarray, np.ndarray]]
    keyframes: np.ndarray
    tried: int
    rejected: dict[str, int] = field(default_factory=dict)

    def summary(self) -> dict:
        return {
            "keyframes": int(self.keyframes.size),
            "loop_candidates": int(self.tried),
            "loop_closures": len(self.factors),
            "rejected": dict(self.rejected),
        }


def keyframe_indices(poses: np.ndarray, distance: float, angle: float) -> np.ndarray:
    """Frame indices of keyframes: the first, then each after ``distance`` of travel or
    ``angle`` of turn since the last one, and the last frame."""
    poses = np.asarray(poses, dtype=float)
    if len(poses) == 0:
        return np.zeros(0, dtype=int)
    keep = [0]
    last = poses[0]
    for i in range(1, len(poses)):
        p = poses[i]
        if (
            math.hypot(p[0] - last[0], p[1] - last[1]) >= distance
            or abs(wrap_angle(p[2] - last[2])) >= angle
        ):
            keep.append(i)
            last = p
    if keep[-1] != len(poses) - 1:
        keep.append(len(poses) - 1)
    return np.asarray(keep, dtype=int)


def _base_points(frames: Sequence[Frame], poses: np.ndarray, stamps, mount) -> list:
    """Each frame's horizontal echoes in its base frame, deskewed by the path's twist."""
    out = []
    n = len(frames)
    for i, frame in enumerate(frames):
        j = min(i + 1, n - 1)
        h = i if j != i else max(i - 1, 0)
        u = relative(poses[h], poses[j])
        scan = deskew_by_increment(frame.scan_h, u, float(stamps[j] - stamps[h]), mount)
        out.append(transform_points(mount, scan.points()))
    return out


def _thin2d(xy: np.ndarray, voxel: float) -> np.ndarray:
    if len(xy) == 0:
        return xy
    return thin_points(np.column_stack([xy, np.zeros(len(xy))]), voxel)[:, :2]


class _Submaps:
    """Keyframe submaps, built on first use."""

    #: A robot standing still adds scans but no view: at most this many per submap.
    MAX_SCANS = 60

    def __init__(self, points, poses, keyframes, travel, cfg: LoopsConfig) -> None:
        self.points, self.poses, self.keyframes, self.travel = points, poses, keyframes, travel
        self.cfg = cfg
        self._cache: dict[int, tuple[np.ndarray, cKDTree | None]] = {}
        self._source: dict[int, np.ndarray] = {}

    def target(self, k: int) -> tuple[np.ndarray, cKDTree | None]:
        """Keyframe ``k``'s submap in its frame and the submap's k-d tree."""
        if k not in self._cache:
            f = int(self.keyframes[k])
            s = self.travel
            lo = np.searchsorted(s, s[f] - self.cfg.submap_travel, side="left")
            hi = np.searchsorted(s, s[f] + self.cfg.submap_travel, side="right")
            idx = np.arange(lo, hi)
            if idx.size > self.MAX_SCANS:
                idx = idx[np.linspace(0, idx.size - 1, self.MAX_SCANS).round().astype(int)]
            rel = relative(self.poses[f], self.poses[idx])
            parts = [transform_points(r, self.points[i]) for r, i in zip(rel, idx, strict=True)]
            xy = _thin2d(np.concatenate(parts), self.cfg.voxel_size)
            self._cache[k] = (xy, cKDTree(xy) if len(xy) >= 3 else None)
        return self._cache[k]

    def source(self, k: int) -> np.ndarray:
        """The submap thinned to ``source_voxel_size``: the points that are matched."""
        if k not in self._source:
            self._source[k] = _thin2d(self.target(k)[0], self.cfg.source_voxel_size)
        return self._source[k]


def match_submaps(source, target, tree, start, cfg: LoopsConfig):
    """Register ``source`` onto ``target`` from ``start`` (the pose of the source's frame
    in the target's).

    Returns
    -------
    pose : (3,) float; cov : (3, 3) float or None (too few terms); inliers : int;
    fraction : float — inliers over the source's points.
    """
    pose = np.asarray(start, dtype=float)
    weak = np.full(3, 1e-4)  # 100 m / 100 rad: only bounds the steps
    for gate in cfg.gates:
        pose = align_point_to_line(
            source,
            pose,
            target,
            tree,
            gate=gate,
            kernel=gate / 3.0,
            iterations=cfg.iterations,
            k=cfg.neighbours,
            radius=max(gate, 3.0 * cfg.voxel_size),
            max_flatness=cfg.max_flatness,
            prior_information=weak,
            prior_variance=1e-4,
            convergence=1e-5,
        )
    gate = 3.0 * cfg.inlier_distance
    jac, resid = point_to_line_terms(
        source,
        pose,
        target,
        tree,
        gate=gate,
        k=cfg.neighbours,
        radius=max(gate, 3.0 * cfg.voxel_size),
        max_flatness=cfg.max_flatness,
    )
    inl = np.abs(resid) < cfg.inlier_distance
    cov, _ = residual_covariance(jac[inl], resid[inl], 0.01)
    n_in = int(inl.sum())
    return pose, cov, n_in, n_in / max(len(source), 1)


def find_loops(
    frames: Sequence[Frame],
    poses: np.ndarray,
    stamps: np.ndarray,
    mount: np.ndarray,
    cfg: LoopsConfig,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> LoopClosures:
    """Loop closures along the path ``poses`` (one per frame, at ``stamps``).

    Parameters
    ----------
    frames : the frames the path was estimated from (their horizontal scans are used).
    mount : (3,) float — the horizontal laser's planar mount in the base frame.
    progress : ``(done, total)`` over the candidates, optional.

    Raises
    ------
    PcslamError — frames and poses of different lengths.
    """
    poses = np.asarray(poses, dtype=float)
    if len(frames) != len(poses):
        raise PcslamError(
            f"loop closures: {len(frames)} frames but {len(poses)} poses; pass the frames "
            "the path was estimated from."
        )
    kf = keyframe_indices(poses, cfg.keyframe_distance, cfg.keyframe_angle)
    rejected = {"few_inliers": 0, "too_far": 0}
    if kf.size < 3:
        return LoopClosures([], kf, 0, rejected)
    travel = path_length(poses)
    x0 = poses[kf]
    pts = _base_points(frames, poses, np.asarray(stamps, float), np.asarray(mount, float))
    submaps = _Submaps(pts, poses, kf, travel, cfg)
    tree = cKDTree(x0[:, :2])
    pairs = []
    for j in range(kf.size):
        near = [
            i
            for i in tree.query_ball_point(x0[j, :2], cfg.search_radius)
            if travel[kf[j]] - travel[kf[i]] >= cfg.min_separation
            and abs(wrap_angle(x0[j, 2] - x0[i, 2])) <= cfg.max_heading_difference
        ]
        near.sort(key=lambda i: float(np.hypot(*(x0[i, :2] - x0[j, :2]))))
        pairs.extend((i, j) for i in near[: cfg.candidates])
    factors = []
    for done, (i, j) in enumerate(pairs, 1):
        if progress is not None:
            progress(done, len(pairs))
        target, ttree = submaps.target(i)
        source = submaps.source(j)
        if ttree is None or len(source) < cfg.min_inliers:
            rejected["few_inliers"] += 1
            continue
        start = relative(x0[i], x0[j])
        sol, cov, n_in, frac = match_submaps(source, target, ttree, start, cfg)
        if cov is None or n_in < cfg.min_inliers or frac < cfg.min_inlier_fraction:
            rejected["few_inliers"] += 1
            continue
        moved = relative(start, sol)
        if (
            math.hypot(moved[0], moved[1]) > cfg.max_correction[0]
            or abs(moved[2]) > (cfg.max_correction[1])
        ):
            rejected["too_far"] += 1
            continue
        # The registration's covariance is in the solved pose's body frame, as the
        # relative-pose factor's error is (to first order).
        factors.append((int(kf[i]), int(kf[j]), sol, cfg.cov_scale * cov))
    return LoopClosures(factors, kf, len(pairs), rejected)
