"""Scores against ground truth: trajectories (ATE, RPE), filter consistency (NEES/NIS), and
the landmark map (map error, association merges).

numpy and scipy only; :mod:`pcslam.evaluation.report` is the file-reading side (a run
folder and its reference in, the metrics dict out) and is imported on its own.
"""

from pcslam.evaluation.consistency import (
    chi2_band,
    common_share,
    nees,
    nees_fraction_inside,
    nees_track,
    track_errors,
)
from pcslam.evaluation.landmarks import map_error, merged_landmarks
from pcslam.evaluation.trajectory import associate, ate, path_length, rpe, umeyama_2d

__all__ = [
    "associate",
    "ate",
    "chi2_band",
    "common_share",
    "map_error",
    "merged_landmarks",
    "nees",
    "nees_fraction_inside",
    "nees_track",
    "path_length",
    "rpe",
    "track_errors",
    "umeyama_2d",
]
