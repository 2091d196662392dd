"""Scores against ground truth: trajectories (ATE), filter consistency (NEES/NIS), and the
landmark map (map error, association merges).

numpy and scipy only.
"""

from pcslam.evaluation.consistency import chi2_band, nees, nees_fraction_inside
from pcslam.evaluation.landmarks import map_error, merged_landmarks
from pcslam.evaluation.trajectory import ate, umeyama_2d

__all__ = [
    "ate",
    "chi2_band",
    "map_error",
    "merged_landmarks",
    "nees",
    "nees_fraction_inside",
    "umeyama_2d",
]
