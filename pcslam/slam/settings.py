"""The horizontal laser's planar mount, which the SLAM stage's front end and filter
share. (What the ``auto`` settings come to is the configuration's:
:class:`pcslam.config.SlamSettings`.)"""

from __future__ import annotations

import math

import numpy as np

from pcslam import PcslamError
from pcslam.config import PcslamConfig


def mount_2d(base_T_sensor: np.ndarray, frame_id: str = "laser") -> np.ndarray:
    """Planar mount ``(x, y, yaw)`` of a level 2D laser from its 4x4 extrinsic."""
    m = np.asarray(base_T_sensor, dtype=float)
    if abs(m[2, 2]) < 0.999 or m[2, 2] < 0:
        raise PcslamError(
            f"laser {frame_id} is not mounted level (its scan plane is tilted): the "
            "horizontal scanner must scan the x-y plane of the base."
        )
    return np.array([m[0, 3], m[1, 3], math.atan2(m[1, 0], m[0, 0])])


def horizontal_mount(cfg: PcslamConfig, extrinsics: dict[str, np.ndarray]) -> np.ndarray:
    """Planar mount of the configured horizontal laser; the base origin when the dataset
    gives no extrinsic for it."""
    frame_id = cfg.lasers.horizontal.frame_id
    if frame_id in extrinsics:
        return mount_2d(extrinsics[frame_id], frame_id)
    return np.zeros(3)
