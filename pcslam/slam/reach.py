"""Landmarks beyond the laser's reach leave the filter (``slam.backend: graph``).

With the pose graph holding the run's global shape, the filter is the local estimator
between keyframes (:mod:`pcslam.slam.backend`). A landmark whose every part seen so far
lies farther from the robot than the laser reaches cannot be observed from here: kept,
it still costs every update a pass over its rows of the covariance and every
association a gate, and both grow with the route. At each keyframe such landmarks are
marginalised out of the filter (exact for a Gaussian: their rows and columns dropped)
and their estimate then goes to the run's map. Coming back, the filter maps the place
anew, and the graph's loop closures tie the two visits together.
"""

from __future__ import annotations

import numpy as np

from pcslam.geometry.se2 import compose, transform_points

__all__ = ["Reach"]


class Reach:
    """Where each landmark has been seen, in the filter's frame: the box around the end
    points of its sightings.

    Parameters
    ----------
    mount : (3,) float — the horizontal laser's planar pose in the base frame (the
        sightings' extents are in its frame).
    """

    def __init__(self, mount) -> None:
        self.mount = np.asarray(mount, dtype=float).reshape(3)
        self._lo: dict[int, np.ndarray] = {}
        self._hi: dict[int, np.ndarray] = {}

    def seen(self, lm_id: int, pose, extent) -> None:
        """Landmark ``lm_id`` seen over ``extent`` ((2, 2) end points, sensor frame) from
        the robot at ``pose``."""
        pts = transform_points(compose(np.asarray(pose, float), self.mount), extent)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        if lm_id in self._lo:
            lo, hi = np.minimum(lo, self._lo[lm_id]), np.maximum(hi, self._hi[lm_id])
        self._lo[lm_id], self._hi[lm_id] = lo, hi

    def beyond(self, pose, reach: float) -> list[int]:
        """The landmarks (ids, in the order first seen) whose every sighting lies farther
        than ``reach`` (m) from the laser at ``pose``."""
        if not self._lo:
            return []
        ids = list(self._lo)
        sensor = compose(np.asarray(pose, float), self.mount)[:2]
        lo, hi = np.array([self._lo[i] for i in ids]), np.array([self._hi[i] for i in ids])
        gap = np.maximum(np.maximum(lo - sensor, sensor - hi), 0.0)
        far = np.hypot(gap[:, 0], gap[:, 1]) > reach
        return [i for i, f in zip(ids, far, strict=True) if f]

    def forget(self, ids) -> None:
        for i in ids:
            self._lo.pop(i, None)
            self._hi.pop(i, None)
