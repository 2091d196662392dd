"""File formats and safe writing."""

from pcslam.io.atomic import atomic_path, write_text
from pcslam.io.trajectory import read_tum, write_kitti, write_tum

__all__ = ["atomic_path", "read_tum", "write_kitti", "write_text", "write_tum"]
