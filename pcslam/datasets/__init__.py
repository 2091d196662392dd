"""Datasets: ROS bags and CARMEN logs as streams of :class:`~pcslam.types.Frame`.

``open_dataset(path, cfg)`` opens any supported recording (a bag, or a CARMEN ``.log`` /
``.log.gz`` / ``.clf``); ``corrupt_odometry`` makes any dataset's odometry drift by a seeded
model; ``write_bag`` records a run as a ROS 2 bag (MCAP storage).
"""

from pcslam.datasets.carmen import CARMEN_SUFFIXES, CarmenDataset
from pcslam.datasets.corrupt import CorruptedOdometry, corrupt_from_config, corrupt_odometry
from pcslam.datasets.protocol import Dataset, DatasetInfo, open_dataset
from pcslam.datasets.rosbag import METADATA_FILE, BagDataset, read_metadata, write_bag

__all__ = [
    "CARMEN_SUFFIXES",
    "METADATA_FILE",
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
