"""Figures and run reports.

:func:`build_figures` makes the figures of a run from its SLAM result (and the world,
occupancy grid and mesh when given); :func:`write_report` writes them as PNGs and one
self-contained ``report.html`` with the metrics table.
"""

from pcslam.report.figures import (
    FIGURE_TITLES,
    build_figures,
    plot_error_bands,
    plot_mesh_error,
    plot_nees,
    plot_nis,
    plot_occupancy,
    plot_position_error,
    plot_scan_weight,
    plot_topdown,
    save_figure,
)
from pcslam.report.html import write_report

__all__ = [
    "FIGURE_TITLES",
    "build_figures",
    "plot_error_bands",
    "plot_mesh_error",
    "plot_nees",
    "plot_nis",
    "plot_occupancy",
    "plot_position_error",
    "plot_scan_weight",
    "plot_topdown",
    "save_figure",
    "write_report",
]
