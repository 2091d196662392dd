"""Datasets: ROS bags and CARMEN logs as streams of :class:`~pcslam.types.Frame`.

``open_dataset(path, cfg)`` opens any supported recording (a bag, or a CARMEN ``.log`` /
``.log.gz`` / ``.clf``) with the first of :data:`READERS` that takes the path;
``corrupt_odometry`` makes any dataset's odometry drift by a seeded model; ``write_bag``
records a run as a ROS 2 bag (MCAP storage). The readers know only the protocol
(:mod:`pcslam.datasets.protocol`); this package, which knows them all, picks one.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from pcslam import DatasetError
from pcslam.config import DatasetConfig
from pcslam.datasets.carmen import CARMEN_SUFFIXES, CarmenDataset, is_carmen_path
from pcslam.datasets.corrupt import CorruptedOdometry, corrupt_from_config, corrupt_odometry
from pcslam.datasets.protocol import Dataset, DatasetInfo
from pcslam.datasets.rosbag import METADATA_FILE, BagDataset, read_metadata, write_bag

__all__ = [
    "BAG_SUFFIXES",
    "CARMEN_SUFFIXES",
    "METADATA_FILE",
    "READERS",
    "BagDataset",
    "CarmenDataset",
    "CorruptedOdometry",
    "Dataset",
    "DatasetInfo",
    "corrupt_from_config",
    "corrupt_odometry",
    "open_dataset",
    "read_metadata",
    "write_bag",
]

#: File suffixes of single-file bags that :func:`open_dataset` hands to the bag reader.
BAG_SUFFIXES = (".mcap", ".db3", ".bag")


def is_bag_path(path: Path) -> bool:
    """Whether ``path`` is a bag: a ROS 2 bag folder (one without ``metadata.yaml`` is
    refused before the readers are asked) or a single-file bag by its suffix."""
    return path.is_dir() or path.suffix.lower() in BAG_SUFFIXES


#: The readers :func:`open_dataset` asks, in order: (does it take this existing path,
#: open it with the dataset config).
READERS: tuple[tuple[Callable[[Path], bool], Callable[[Path, DatasetConfig], Dataset]], ...] = (
    (is_bag_path, BagDataset),
    (is_carmen_path, CarmenDataset),
)


def open_dataset(
    path: str | Path, cfg: DatasetConfig | None = None, *, seed: int | None = None
) -> Dataset:
    """Open a recording by what the path is.

    Parameters
    ----------
    path : a ROS 2 bag folder (with ``metadata.yaml``), a ``.mcap`` or ``.db3`` file, a
        ROS 1 ``.bag`` file, or a CARMEN log (``.log``, ``.log.gz``, ``.clf``).
    cfg : topic and frame names; default :class:`~pcslam.config.DatasetConfig`. With
        ``cfg.corrupt.enabled`` the dataset comes wrapped in
        :func:`~pcslam.datasets.corrupt.corrupt_odometry` (the drift of ``cfg.corrupt``).
    seed : the run's seed, for the odometry drift when ``cfg.corrupt.seed`` is None.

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
    if cfg.corrupt.enabled:
        ds = corrupt_from_config(ds, cfg, seed=seed)
    return ds


def _open(path: Path, cfg: DatasetConfig) -> Dataset:
    if not path.exists():
        raise DatasetError(f"{path}: no such file or folder.")
    if path.is_dir() and not (path / "metadata.yaml").is_file():
        inside = sorted(p.name for p in path.iterdir() if p.suffix in BAG_SUFFIXES)
        hint = f" It contains {', '.join(inside)}; open that file instead." if inside else ""
        raise DatasetError(f"{path}: a folder without metadata.yaml is not a ROS 2 bag.{hint}")
    for accepts, reader in READERS:
        if accepts(path):
            return reader(path, cfg)
    raise DatasetError(
        f"{path}: unknown dataset kind {path.suffix or '(no suffix)'!r}. Expected a ROS 2 "
        "bag folder (with metadata.yaml), a .mcap or .db3 file, a ROS 1 .bag file, or a "
        "CARMEN log (.log, .log.gz, .clf)."
    )
