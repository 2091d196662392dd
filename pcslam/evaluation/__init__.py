"""Scores against ground truth: trajectories (ATE), filter consistency (NEES/NIS).

numpy and scipy only.
"""

from pcslam.evaluation.consistency import chi2_band, nees, nees_fraction_inside
from pcslam.evaluation.trajectory import ate, umeyama_2d

__all__ = ["ate", "chi2_band", "nees", "nees_fraction_inside", "umeyama_2d"]
