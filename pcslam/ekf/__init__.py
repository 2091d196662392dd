"""EKF-SLAM: state layout, motion and measurement models, the filter and data association.

Imports only numpy and scipy (and :mod:`pcslam.geometry`). The pieces, in the order a
frame uses them::

    f.predict(u, motion_noise(u, ...))                  # odometry
    decisions = jcbb(f, observations, f.landmark_ids)   # or nearest_neighbour
    f.update_batch(...)                                 # the matched ones
    f.record_gating(len(observations), n_matched)       # divergence monitor
    for p in tentatives.step(f.pose, f.pose_cov, new_ones):
        f.augment(p.z, p.R, p.model)
"""

from pcslam.ekf.association import (
    Decision,
    Promotion,
    Tentative,
    TentativeList,
    chi2_gate,
    jcbb,
    joint_mahalanobis,
    nearest_neighbour,
)
from pcslam.ekf.filter import (
    DivergenceMonitor,
    EkfFilter,
    FilterEvent,
    Innovation,
    UpdateResult,
    mahalanobis2,
)
from pcslam.ekf.layout import BlockKey, EKFError, StateBlock, StateLayout
from pcslam.ekf.models import (
    LineModel,
    MeasurementModel,
    OdometryFrameModel,
    PointModel,
    motion,
    motion_jacobians,
    motion_noise,
    sensor_pose,
)

__all__ = [
    "BlockKey",
    "Decision",
    "DivergenceMonitor",
    "EKFError",
    "EkfFilter",
    "FilterEvent",
    "Innovation",
    "LineModel",
    "MeasurementModel",
    "OdometryFrameModel",
    "PointModel",
    "Promotion",
    "StateBlock",
    "StateLayout",
    "Tentative",
    "TentativeList",
    "UpdateResult",
    "chi2_gate",
    "jcbb",
    "joint_mahalanobis",
    "mahalanobis2",
    "motion",
    "motion_jacobians",
    "motion_noise",
    "nearest_neighbour",
    "sensor_pose",
]
