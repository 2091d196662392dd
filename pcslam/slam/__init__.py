"""The SLAM stage: frames in, a trajectory and a landmark map out.

Per frame: predict the EKF with the wheel-odometry increment, extract wall lines (RANSAC)
and round pillars from the horizontal scan, associate them to the map through the χ²
gate (nearest neighbour or JCBB), update, and feed the rest to the tentative list, which
promotes a landmark into the filter after N sightings. Ground truth is never used unless
``experimental.slam.association.known`` asks for it (an ablation).

The modules, in the order a frame meets them:

- :mod:`~pcslam.slam.settings`: the laser's mount (the settings themselves, ``auto``
  resolved, are :class:`pcslam.config.SlamSettings`);
- :mod:`~pcslam.slam.schedule`: which frames the filter steps at (:class:`FrameStep`);
- :mod:`~pcslam.slam.frontend`: deskew, scan matching, features: a
  :class:`FrontEndResult` per step, from this process, a replay, or
  :mod:`~pcslam.slam.workers` (the same front end in worker processes);
- :mod:`~pcslam.slam.loop`: :class:`SlamLoop` and its :class:`SlamRun`, whose ``step``
  is predict, associate (:mod:`~pcslam.slam.data_association`), update, record
  (:mod:`~pcslam.slam.record`), with the filter's auxiliary states
  (:mod:`~pcslam.slam.states`) and the vertical scanner's planes
  (:mod:`~pcslam.slam.planes`);
- :mod:`~pcslam.slam.backend`: the pose graph beside the filter (``slam.backend:
  graph``), which lets go of the landmarks out of reach (:mod:`~pcslam.slam.reach`);
- :mod:`~pcslam.slam.result`: :class:`SlamResult` and its files;
- :mod:`~pcslam.slam.relocalise`: the second pass against the fixed map
  (:mod:`~pcslam.slam.fixed_map`).
"""

from pcslam.slam.fixed_map import FixedMapFilter
from pcslam.slam.frontend import (
    MIN_LINE_RHO,
    FrameInputs,
    FrontEnd,
    FrontEndResult,
    IcpPose,
    MotionInput,
    ReplayFrontEnd,
    fuse_collinear,
)
from pcslam.slam.loop import SlamLoop, SlamRun
from pcslam.slam.relocalise import relocalise
from pcslam.slam.result import SlamResult, landmark_geometry, save_slam
from pcslam.slam.schedule import (
    JUMP_SPEED,
    JUMP_TURN_RATE,
    FrameStep,
    schedule,
    wheel_increment,
)
from pcslam.slam.settings import horizontal_mount, mount_2d
from pcslam.slam.states import (
    STANDSTILL_DRIFT,
    DeskewTwist,
    JitterEstimate,
    PoseOdometry,
    WheelStates,
)

__all__ = [
    "JUMP_SPEED",
    "JUMP_TURN_RATE",
    "MIN_LINE_RHO",
    "STANDSTILL_DRIFT",
    "DeskewTwist",
    "FixedMapFilter",
    "FrameInputs",
    "FrameStep",
    "FrontEnd",
    "FrontEndResult",
    "IcpPose",
    "JitterEstimate",
    "MotionInput",
    "PoseOdometry",
    "ReplayFrontEnd",
    "SlamLoop",
    "SlamResult",
    "SlamRun",
    "WheelStates",
    "fuse_collinear",
    "horizontal_mount",
    "landmark_geometry",
    "mount_2d",
    "relocalise",
    "save_slam",
    "schedule",
    "wheel_increment",
]
