"""The mapping stage: the registered 3D cloud and the 2D occupancy grid.

Both place each beam by the estimated planar pose at the beam's own firing time
(:class:`~pcslam.mapping.cloud.PoseInterpolator`, one helper for both).
"""

from pcslam.mapping.cloud import (
    HORIZONTAL,
    VERTICAL,
    MappingError,
    PoseInterpolator,
    RegisteredCloud,
    interpolate_poses,
    register_from_config,
    register_scans,
    truth_hits,
)

__all__ = [
    "HORIZONTAL",
    "VERTICAL",
    "MappingError",
    "PoseInterpolator",
    "RegisteredCloud",
    "interpolate_poses",
    "register_from_config",
    "register_scans",
    "truth_hits",
]
