"""pcslam: 3D point-cloud SLAM from a horizontal and a vertical 2D laser scanner.

The package is laid out one folder per stage of the flow (see docs/architecture.md):
worlds -> sensors/simulate -> datasets -> features/odometry/ekf -> mapping -> meshing
-> evaluation -> io/report. The library never prints and never exits; it raises the
errors below, and ``pcslam.cli`` alone turns them into exit codes.
"""

import logging

__version__ = "0.1.0"

__all__ = [
    "ConfigError",
    "DatasetError",
    "OutputError",
    "PcslamError",
    "SensorError",
    "WorldError",
    "__version__",
]

logging.getLogger(__name__).addHandler(logging.NullHandler())


class PcslamError(Exception):
    """Base of every error pcslam raises on purpose.

    The message says what was wrong (naming the file or field) and what to do.
    """


class ConfigError(PcslamError):
    """A configuration file or value is invalid."""


class WorldError(PcslamError):
    """A world mesh, world spec or route is unusable."""


class SensorError(PcslamError):
    """A sensor model was given impossible parameters."""


class DatasetError(PcslamError):
    """A dataset (bag, log) cannot be read or written."""


class OutputError(PcslamError):
    """An output path cannot be written, or holds what pcslam may not replace."""
