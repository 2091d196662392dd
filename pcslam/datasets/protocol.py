"""The dataset protocol: what the SLAM stage needs from any recording, and the dispatcher.

A dataset yields time-ordered :class:`~pcslam.types.Frame` objects and describes itself
in a :class:`DatasetInfo`. The SLAM stage sees only this protocol, so it does not know
whether the recording came from the simulator or from a real robot.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from pcslam import DatasetError
from pcslam.config import DatasetConfig
from pcslam.types import Frame

#: File suffixes of single-file bags that :func:`open_dataset` hands to the bag reader.
BAG_SUFFIXES = (".mcap", ".db3", ".bag")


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


def open_dataset(
    path: str | Path, cfg: DatasetConfig | None = None, *, seed: int | None = None
) -> Dataset:
    """Open a recording by what the path is.

    Parameters
    ----------
    path : a ROS 2 bag folder (with ``metadata.yaml``), a ``.mcap`` or ``.db3`` file, a
        ROS 1 ``.bag`` file, or a CARMEN log (``.log``, ``.log.gz``, ``.clf``).
    cfg : topic and frame names; default :class:`~pcslam.config.DatasetConfig`. With
        ``cfg.corrupt_odometry`` the dataset comes wrapped in
        :func:`~pcslam.datasets.corrupt.corrupt_odometry` (the drift of ``cfg.corrupt_*``).
    seed : the run's seed, for the odometry drift when ``cfg.corrupt_seed`` is None.

    Returns
    -------
    Dataset

    Raises
    ------
    DatasetError
        The path does not exist, is of an unknown kind, or cannot be read.
    """
    cfg = cfg if cfg is not None else DatasetConfig()
    ds = _open(Path(path), cfg)
    if cfg.corrupt_odometry:
        from pcslam.datasets.corrupt import corrupt_from_config

        ds = corrupt_from_config(ds, cfg, seed=seed)
    return ds


def _open(path: Path, cfg: DatasetConfig) -> Dataset:
    # Deferred so that importing the protocol does not pull in rosbags.
    from pcslam.datasets.carmen import CarmenDataset, is_carmen_path
    from pcslam.datasets.rosbag import BagDataset

    if not path.exists():
        raise DatasetError(f"{path}: no such file or folder.")
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return BagDataset(path, cfg)
        inside = sorted(p.name for p in path.iterdir() if p.suffix in BAG_SUFFIXES)
        hint = f" It contains {', '.join(inside)}; open that file instead." if inside else ""
        raise DatasetError(f"{path}: a folder without metadata.yaml is not a ROS 2 bag.{hint}")
    if path.suffix.lower() in BAG_SUFFIXES:
        return BagDataset(path, cfg)
    if is_carmen_path(path):
        return CarmenDataset(path, cfg)
    raise DatasetError(
        f"{path}: unknown dataset kind {path.suffix or '(no suffix)'!r}. Expected a ROS 2 "
        "bag folder (with metadata.yaml), a .mcap or .db3 file, a ROS 1 .bag file, or a "
        "CARMEN log (.log, .log.gz, .clf)."
    )
