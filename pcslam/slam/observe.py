"""What an observer of the SLAM loop is handed after each frame: a read-only view.

:meth:`SlamLoop.run` calls ``observer(view)`` once a frame has been estimated (a live
viewer, :mod:`pcslam.viz`). The view reads the run's record and filter on demand and
copies what it hands out, so an observer cannot change the run, and one that looks at
a frame only now and then costs the loop nothing more than the call.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from pcslam.slam.record import map_landmarks
from pcslam.types import Frame

if TYPE_CHECKING:
    from pcslam.slam.loop import SlamRun

__all__ = ["FrameObserver", "FrameView"]


class FrameView:
    """Frame ``k`` of a run just after the loop estimated it.

    Attributes
    ----------
    k : int — the frame's index in the run.
    frame : Frame — its scans, odometry (and truth, when the dataset has it).
    """

    __slots__ = ("_run", "frame", "k")

    def __init__(self, k: int, frame: Frame, run: SlamRun) -> None:
        self.k, self.frame, self._run = k, frame, run

    @property
    def stamp(self) -> float:
        """The frame's stamp, s (the horizontal scan's)."""
        return self.frame.stamp

    @property
    def pose(self) -> np.ndarray:
        """(3,) float — the estimated ``(x, y, theta)`` of the base at this frame."""
        return np.array(self._run.rec.poses[-1], dtype=float)

    @property
    def cov(self) -> np.ndarray:
        """(3, 3) float — its covariance."""
        return np.array(self._run.rec.covs[-1], dtype=float)

    @property
    def filter_step(self) -> bool:
        """Whether the filter stepped at this frame (else the pose is a prediction)."""
        return bool(self._run.rec.rows[-1].filter_step)

    def poses(self, start: int = 0) -> np.ndarray:
        """(n, 3) float — the estimated poses of frames ``start .. k``."""
        return np.array(self._run.rec.poses[start:], dtype=float).reshape(-1, 3)

    def landmarks(self) -> list[dict[str, Any]]:
        """The filter's landmarks now, in the form of :attr:`SlamResult.landmarks`."""
        run = self._run
        return [] if run.filt is None else map_landmarks(run.filt, run.rec.times_seen)

    def sightings(self, start: int = 0) -> list[tuple[int, int, np.ndarray]]:
        """The run's sightings from the ``start``-th on: ``(frame, landmark id, extent)``,
        the extent the observation's two end points (2, 2) in the horizontal laser's
        frame (as :attr:`SlamResult.sightings` keeps them)."""
        return [(k, lm, np.array(ext)) for k, lm, ext in self._run.rec.sightings[start:]]


#: ``observer(view)``: called by :meth:`SlamLoop.run` after each frame.
FrameObserver = Callable[[FrameView], None]
