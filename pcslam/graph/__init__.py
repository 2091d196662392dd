"""The global back end: a pose graph over keyframes with loop closures (GTSAM).

Kept apart from :mod:`pcslam.ekf` so that the filter stays numpy/scipy only.
"""

from pcslam.graph.posegraph import PoseGraph

__all__ = ["PoseGraph"]
