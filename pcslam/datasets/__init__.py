"""Datasets: ROS bags (and later CARMEN logs) as streams of :class:`~pcslam.types.Frame`.

``open_dataset(path, cfg)`` opens any supported recording; ``write_bag`` records a run as a
ROS 2 bag (MCAP storage).
"""

from pcslam.datasets.protocol import Dataset, DatasetInfo, open_dataset
from pcslam.datasets.rosbag import METADATA_FILE, BagDataset, read_metadata, write_bag

__all__ = [
    "METADATA_FILE",
    "BagDataset",
    "Dataset",
    "DatasetInfo",
    "open_dataset",
    "read_metadata",
    "write_bag",
]
