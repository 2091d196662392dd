"""The dataset protocol: what the SLAM stage needs from any recording.

A dataset yields time-ordered :class:`~pcslam.types.Frame` objects and describes itself
in a :class:`DatasetInfo`. The SLAM stage sees only this protocol, so it does not know
whether the recording came from the simulator or from a real robot. The readers import
this module; :func:`pcslam.datasets.open_dataset` picks among them.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from pcslam.types import Frame


@dataclass(frozen=True, eq=False)
class DatasetInfo:
    """Summary of a dataset, available without iterating its frames.

    Attributes
    ----------
    path : Path — the file or folder the dataset was opened from.
    format : str — ``"rosbag2"``, ``"rosbag1"`` or ``"carmen"``.
    topics : dict[str, str] — topic (or log record kind) -> message type.
    counts : dict[str, int] — topic -> number of messages.
    start, end : float, s — stamps of the first and the last message.
    duration : float, s — ``end - start``.
    n_scans : int — horizontal scans, an upper bound on the number of frames.
    has_truth : bool — the dataset carries a ground-truth pose stream.
    has_vertical : bool — the dataset carries a vertical scanner.
    extrinsics : dict[str, (4, 4) float] — sensor frame id -> ``base_T_sensor`` (m).
    metadata : dict or None — what the producer stored with the dataset (the world spec,
        the seed, the config), ``None`` when there is none.
    has_odometry : bool — the dataset carries odometry; without it (a scan-only bag) each
        frame's ``odom`` is the origin, standing still, and only scan matching
        (``slam.odometry: icp``) can tell the motion.
    scan_frames : dict[str, str] — ``"horizontal"`` (and ``"vertical"``) -> the frame id
        the scans are stamped in, the key of their mount in ``extrinsics``.
    gyro : str or None — the IMU topic whose gyro gives the odometry's heading
        (``dataset.topics.imu``; with no odometry, the heading alone, the translation
        zero); None: the heading is the wheels'.
    """

    path: Path
    format: str
    topics: dict[str, str]
    counts: dict[str, int]
    start: float
    end: float
    duration: float
    n_scans: int
    has_truth: bool
    has_vertical: bool
    extrinsics: dict[str, np.ndarray] = field(default_factory=dict)
    metadata: dict[str, Any] | None = None
    has_odometry: bool = True
    scan_frames: dict[str, str] = field(default_factory=dict)
    gyro: str | None = None


@runtime_checkable
class Dataset(Protocol):
    """Anything the SLAM stage can consume."""

    @property
    def info(self) -> DatasetInfo:
        """Counts, time span, topics, ground-truth availability and extrinsics."""
        ...

    def frames(self) -> Iterator[Frame]:
        """Yield the frames in time order, one per horizontal scan. May be called again."""
        ...
