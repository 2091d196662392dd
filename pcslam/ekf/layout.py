"""Where each landmark lives in the EKF state vector.

The state is ``[x, y, theta, block_1, block_2, ...]``: the robot pose in rows ``0:3``,
then one contiguous block per landmark in the order they were added. Blocks are never
moved, so a landmark's slice is fixed for its whole life in the filter.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from pcslam import PcslamError

#: Rows of the robot pose ``(x, y, theta)`` in the state.
ROBOT = slice(0, 3)
ROBOT_DIM = 3


def landmark_mean(lm: dict) -> np.ndarray:
    """The state vector of a landmark as runs write it (``landmarks.json``): a line's
    ``(rho, alpha)``, a point's ``(x, y)``."""
    par = lm["params"]
    if lm["type"] == "line":
        return np.array([par["rho"], par["alpha"]], dtype=float)
    return np.array([par["x"], par["y"]], dtype=float)


class EKFError(PcslamError):
    """The EKF was asked something impossible (unknown landmark id, wrong shapes or kind)."""


@dataclass(frozen=True)
class LandmarkBlock:
    """One landmark's block: its id, kind (``"line"``, ``"point"``), first row and size."""

    lm_id: int
    kind: str
    start: int
    dim: int

    @property
    def stop(self) -> int:
        return self.start + self.dim

    @property
    def slice(self) -> slice:
        return slice(self.start, self.start + self.dim)


class StateLayout:
    """Map landmark ids (ints) to their slice of the state vector.

    The robot always occupies rows ``0:3``; :meth:`add` appends a block after the last one.

    Examples
    --------
    >>> layout = StateLayout()
    >>> layout.add("point", 2)
    0
    >>> layout.slice_of(0), layout.size
    (slice(3, 5, None), 5)
    """

    def __init__(self) -> None:
        self._blocks: dict[int, LandmarkBlock] = {}
        self._size = ROBOT_DIM
        self._next_id = 0

    def add(self, kind: str, dim: int, lm_id: int | None = None) -> int:
        """Append a landmark block and return its id.

        Parameters
        ----------
        kind : str
            Landmark kind, e.g. ``"line"`` or ``"point"``; checked against the
            measurement model on every update.
        dim : int
            Size of the block (2 for lines and points).
        lm_id : int, optional
            Id to use; default: one more than the largest id so far.

        Raises
        ------
        EKFError
            If ``lm_id`` is already in the layout or ``dim < 1``.
        """
        if dim < 1:
            raise EKFError(f"landmark dim must be >= 1, got {dim}")
        if lm_id is None:
            lm_id = self._next_id
        lm_id = int(lm_id)
        if lm_id in self._blocks:
            raise EKFError(f"landmark id {lm_id} is already in the state; pick another id")
        self._blocks[lm_id] = LandmarkBlock(lm_id, kind, self._size, int(dim))
        self._size += int(dim)
        self._next_id = max(self._next_id, lm_id + 1)
        return lm_id

    def contains(self, lm_id: int) -> bool:
        """Whether ``lm_id`` is a landmark of the state."""
        return lm_id in self._blocks

    __contains__ = contains

    def block(self, lm_id: int) -> LandmarkBlock:
        """The :class:`LandmarkBlock` of ``lm_id`` (raises :class:`EKFError` if unknown)."""
        try:
            return self._blocks[lm_id]
        except KeyError:
            raise EKFError(
                f"landmark id {lm_id} is not in the state (known: {len(self._blocks)} ids); "
                "augment it first"
            ) from None

    def slice_of(self, lm_id: int) -> slice:
        """Rows of ``lm_id`` in the state vector."""
        return self.block(lm_id).slice

    def kind_of(self, lm_id: int) -> str:
        return self.block(lm_id).kind

    def dim_of(self, lm_id: int) -> int:
        return self.block(lm_id).dim

    def indices(self, lm_ids: Iterable[int], robot: bool = False) -> np.ndarray:
        """State rows of several landmarks, concatenated in the order given.

        Parameters
        ----------
        lm_ids : iterable of int
        robot : bool
            Prepend the robot rows ``0, 1, 2``.

        Returns
        -------
        (k,) int ndarray
        """
        parts = [np.arange(ROBOT_DIM)] if robot else []
        for lm_id in lm_ids:
            b = self.block(lm_id)
            parts.append(np.arange(b.start, b.start + b.dim))
        return np.concatenate(parts) if parts else np.zeros(0, dtype=int)

    @property
    def ids(self) -> list[int]:
        """Landmark ids in the order of their blocks."""
        return list(self._blocks)

    @property
    def n_landmarks(self) -> int:
        return len(self._blocks)

    @property
    def size(self) -> int:
        """Length of the state vector: 3 + the sum of the block sizes."""
        return self._size

    def __len__(self) -> int:
        return len(self._blocks)

    def __repr__(self) -> str:
        return f"StateLayout(n_landmarks={self.n_landmarks}, size={self.size})"
