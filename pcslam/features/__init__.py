"""Landmark extraction: RANSAC wall lines and round pillars from 2D scans, planes from 3D
windows of points.

``LineExtractor``, ``PillarDetector`` and ``PlaneExtractor`` are built from their
configuration section (``experimental.features``); the free functions do the work.
"""

from pcslam.features.landmarks import (
    LineObservation,
    PlaneObservation,
    PointObservation,
    plane_tangent_basis,
)
from pcslam.features.pillars import PillarDetector, detect_pillars, fit_circle
from pcslam.features.planes import (
    PlaneExtractor,
    fit_plane,
    segment_planes,
    wall_plane_to_line,
)
from pcslam.features.ransac import (
    LineExtractor,
    extract_lines,
    fit_line,
    line_covariance,
    scan_readings,
)

__all__ = [
    "LineExtractor",
    "LineObservation",
    "PillarDetector",
    "PlaneExtractor",
    "PlaneObservation",
    "PointObservation",
    "detect_pillars",
    "extract_lines",
    "fit_circle",
    "fit_line",
    "fit_plane",
    "line_covariance",
    "plane_tangent_basis",
    "scan_readings",
    "segment_planes",
    "wall_plane_to_line",
]
