"""Agreement of two occupancy maps (numpy and scipy only).

Grids are taken by duck typing — anything with ``occupied(thresh)``, ``resolution`` and
``origin`` (a :class:`pcslam.mapping.occupancy.OccupancyGrid`) — or as plain boolean
masks of the same shape, so this module never imports the mapping stage.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import ndimage

from pcslam import PcslamError


class MapComparisonError(PcslamError):
    """Two maps cannot be compared (different cells, shapes or resolutions)."""


def _mask_and_frame(occ: Any, thresh: float) -> tuple[np.ndarray, np.ndarray | None, float]:
    if hasattr(occ, "occupied"):
        mask = np.asarray(occ.occupied(thresh), dtype=bool)
        origin = np.asarray(occ.origin, dtype=float).reshape(-1)[:2]
        return mask, origin, float(occ.resolution)
    mask = np.asarray(occ)
    if mask.ndim != 2:
        raise MapComparisonError(
            f"an occupancy map must be a grid or a 2D boolean mask, got shape {mask.shape}."
        )
    return mask.astype(bool), None, math.nan


def _b_in_a_cells(mask_b, origin_a, origin_b, res, shape_a) -> np.ndarray:
    """B's mask re-indexed onto A's cells (False where B has no cell)."""
    shift = (origin_b - origin_a) / res
    cell = np.round(shift)
    if np.any(np.abs(shift - cell) > 1e-3):
        raise MapComparisonError(
            "the two grids' cells are not aligned (origins differ by a fraction of a cell); "
            "build the second with bounds=first.bounds."
        )
    dx, dy = int(cell[0]), int(cell[1])
    out = np.zeros(shape_a, dtype=bool)
    hb, wb = mask_b.shape
    ha, wa = shape_a
    # B's cell [i, j] is A's cell [i + dy, j + dx].
    r0, r1 = max(0, dy), min(ha, hb + dy)
    c0, c1 = max(0, dx), min(wa, wb + dx)
    if r1 > r0 and c1 > c0:
        out[r0:r1, c0:c1] = mask_b[r0 - dy : r1 - dy, c0 - dx : c1 - dx]
    return out


def occupancy_agreement(
    occ_a: Any,
    occ_b: Any,
    tolerance_cells: int = 1,
    *,
    occupied_thresh: float = 0.65,
) -> float:
    """Share of A's occupied cells that have an occupied cell of B within a tolerance.

    "Within ``t`` cells" is the ``(2t + 1) x (2t + 1)`` square around the cell (the
    8-neighbourhood for one cell), by dilating B's occupied cells.

    Parameters
    ----------
    occ_a, occ_b : occupancy grids (cell-aligned: same resolution, origins a whole number
        of cells apart — build B with ``bounds=a.bounds``), or boolean masks ``(h, w)`` of
        the same shape.
    tolerance_cells : int — ``t`` above; 0 asks for the same cell.
    occupied_thresh : float — probability above which a grid's cell is occupied.

    Returns
    -------
    float in [0, 1] — NaN when A has no occupied cell.

    Raises
    ------
    MapComparisonError — different resolutions, misaligned cells, or mask shapes.
    """
    if tolerance_cells < 0:
        raise MapComparisonError(f"tolerance_cells must be >= 0, got {tolerance_cells}.")
    mask_a, origin_a, res_a = _mask_and_frame(occ_a, occupied_thresh)
    mask_b, origin_b, res_b = _mask_and_frame(occ_b, occupied_thresh)
    if origin_a is None or origin_b is None:
        if mask_a.shape != mask_b.shape:
            raise MapComparisonError(
                f"masks of different shapes {mask_a.shape} and {mask_b.shape}: give grids "
                "(with origin and resolution) or masks of the same cells."
            )
    else:
        if not math.isclose(res_a, res_b, rel_tol=1e-9):
            raise MapComparisonError(
                f"grids of different resolution ({res_a} m and {res_b} m): build both at "
                "the same cell size."
            )
        mask_b = _b_in_a_cells(mask_b, origin_a, origin_b, res_a, mask_a.shape)
    n = int(mask_a.sum())
    if n == 0:
        return math.nan
    t = int(tolerance_cells)
    near_b = (
        ndimage.binary_dilation(mask_b, structure=np.ones((2 * t + 1, 2 * t + 1), dtype=bool))
        if t > 0
        else mask_b
    )
    return float((mask_a & near_b).sum() / n)


__all__ = ["MapComparisonError", "occupancy_agreement"]
