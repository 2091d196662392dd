"""File formats and safe writing."""

from pcslam.io.atomic import atomic_path, write_text

__all__ = ["atomic_path", "write_text"]
