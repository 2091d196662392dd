"""Occupancy grids as ROS ``map_server`` maps: a PGM image and its YAML description.

The image is binary PGM (P5, 8 bit) with the values ``map_saver`` writes in trinary
mode: 0 (black) occupied, 254 (white) free, 205 (grey) unknown. Its first row is the
*top* of the map (the highest y), so the grid's rows are flipped on the way out. The YAML
gives the image file (relative to the YAML), the cell size, the origin (the lower-left
pixel's corner, ``[x, y, yaw]``), ``negate: 0``, the two thresholds and ``mode: trinary``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import yaml

from pcslam.io.atomic import atomic_path, write_text
from pcslam.io.cloud import ExportError

#: Pixel values of ``map_saver``'s trinary images.
OCCUPIED, FREE, UNKNOWN = 0, 254, 205


def ros_map_image(grid, *, occupied_thresh: float = 0.65, free_thresh: float = 0.196):
    """The map image of an occupancy grid, top row first.

    Parameters
    ----------
    grid : OccupancyGrid (anything with ``probabilities()``).
    occupied_thresh, free_thresh : float — probability above which a cell is occupied,
        below which it is free.

    Returns
    -------
    (h, w) uint8 — 0 occupied, 254 free, 205 unknown; row 0 is the highest y.
    """
    if not 0.0 < free_thresh < occupied_thresh < 1.0:
        raise ExportError(
            f"need 0 < free_thresh < occupied_thresh < 1, got free_thresh {free_thresh} and "
            f"occupied_thresh {occupied_thresh}."
        )
    p = np.asarray(grid.probabilities(), dtype=float)
    img = np.full(p.shape, UNKNOWN, dtype=np.uint8)
    img[p < free_thresh] = FREE
    img[p > occupied_thresh] = OCCUPIED
    return np.ascontiguousarray(img[::-1])


def write_ros_map(
    path_pgm: str | os.PathLike,
    grid,
    *,
    occupied_thresh: float = 0.65,
    free_thresh: float = 0.196,
) -> tuple[Path, Path]:
    """Write ``grid`` as ``NAME.pgm`` and ``NAME.yaml`` for ROS ``map_server``.

    Both files are written atomically, the image first, so the YAML never names a
    missing image.

    Parameters
    ----------
    path_pgm : the image path, ending in ``.pgm``; the YAML goes beside it.
    grid : OccupancyGrid — with ``probabilities()``, ``resolution`` and ``origin``.
    occupied_thresh, free_thresh : float — written to the YAML and used to classify.

    Returns
    -------
    (pgm, yaml) : Path, Path

    Raises
    ------
    ExportError — the path does not end in ``.pgm``, or the thresholds are inverted.
    """
    pgm = Path(path_pgm)
    if pgm.suffix.lower() != ".pgm":
        raise ExportError(
            f"{pgm}: a ROS map image must be a .pgm file (the YAML is written beside it)."
        )
    img = ros_map_image(grid, occupied_thresh=occupied_thresh, free_thresh=free_thresh)
    h, w = img.shape
    header = f"P5\n# pcslam occupancy grid, {grid.resolution} m/cell\n{w} {h}\n255\n"
    with atomic_path(pgm) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(header.encode("ascii"))
            fh.write(img.tobytes())
    origin = np.asarray(grid.origin, dtype=float).reshape(-1)
    meta = {
        "image": pgm.name,
        "resolution": float(grid.resolution),
        "origin": [
            float(origin[0]),
            float(origin[1]),
            float(origin[2]) if origin.size > 2 else 0.0,
        ],
        "negate": 0,
        "occupied_thresh": float(occupied_thresh),
        "free_thresh": float(free_thresh),
        "mode": "trinary",
    }
    yml = write_text(pgm.with_suffix(".yaml"), yaml.safe_dump(meta, sort_keys=False))
    return pgm, yml


__all__ = ["FREE", "OCCUPIED", "UNKNOWN", "ros_map_image", "write_ros_map"]
