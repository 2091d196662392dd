"""Where each landmark, and each auxiliary state, lives in the EKF state vector.

The state is ``[x, y, theta, block_1, block_2, ...]``: the robot pose in rows ``0:3``,
then one contiguous block per landmark or auxiliary state in the order they were added.
A block's slice is fixed until blocks before it are taken out (:meth:`StateLayout.remove`,
the filter's marginalisation); look it up by key, never keep it.

A block's key is a landmark's id (an int) or, for a state estimated beside the robot
and the landmarks that is no landmark (a scan matcher's odometry frame, the wheels'
calibration), its name (a str): :attr:`StateLayout.ids` are the landmarks alone,
:attr:`StateLayout.names` the named blocks.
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


#: Landmark ids up to this are indexed in arrays (:meth:`StateLayout.landmark_rows`);
#: larger ones (a prior map's own numbering) are looked up one by one.
_MAX_INDEXED_ID = 1 << 20

#: A block's key: a landmark's id, or a named auxiliary block's name.
BlockKey = int | str


class EKFError(PcslamError):
    """The EKF was asked something impossible (unknown landmark id, wrong shapes or kind)."""


def _check_dim(dim: int) -> None:
    if dim < 1:
        raise EKFError(f"landmark dim must be >= 1, got {dim}")


@dataclass(frozen=True)
class StateBlock:
    """One block of the state: its key (a landmark's id or an auxiliary block's name),
    kind (``"line"``, ``"point"``, ...), first row and size."""

    key: BlockKey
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
    """Map landmark ids (ints) and auxiliary blocks' names (strs) to their slice of the
    state vector.

    The robot always occupies rows ``0:3``; :meth:`add` appends a landmark's block after
    the last block, :meth:`add_named` an auxiliary one.

    Examples
    --------
    >>> layout = StateLayout()
    >>> layout.add("point", 2)
    0
    >>> layout.slice_of(0), layout.size
    (slice(3, 5, None), 5)
    """

    def __init__(self) -> None:
        self._blocks: dict[BlockKey, StateBlock] = {}
        self._ids: list[int] = []
        self._size = ROBOT_DIM
        self._next_id = 0
        # Per landmark id (-1: none), for looking many up at once (the association asks
        # for every landmark at every step): first row, dim and kind (an index into
        # _kinds).
        self._id_start = np.full(0, -1, dtype=np.intp)
        self._id_dim = np.zeros(0, dtype=np.intp)
        self._id_kind = np.zeros(0, dtype=np.intp)
        self._kinds: list[str] = []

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
        _check_dim(dim)
        if lm_id is None:
            lm_id = self._next_id
        lm_id = int(lm_id)
        if lm_id in self._blocks:
            raise EKFError(f"landmark id {lm_id} is already in the state; pick another id")
        self._append(lm_id, kind, dim)
        self._ids.append(lm_id)
        self._next_id = max(self._next_id, lm_id + 1)
        self._index_id(self._blocks[lm_id])
        return lm_id

    def _index_id(self, block: StateBlock) -> None:
        lm_id = block.key
        if lm_id < 0 or lm_id > _MAX_INDEXED_ID:
            return  # looked up one by one (landmark_rows falls back)
        if lm_id >= self._id_start.size:
            size = max(2 * self._id_start.size, lm_id + 1, 64)
            grow = size - self._id_start.size
            self._id_start = np.concatenate([self._id_start, np.full(grow, -1, dtype=np.intp)])
            self._id_dim = np.concatenate([self._id_dim, np.zeros(grow, dtype=np.intp)])
            self._id_kind = np.concatenate([self._id_kind, np.zeros(grow, dtype=np.intp)])
        if block.kind not in self._kinds:
            self._kinds.append(block.kind)
        self._id_start[lm_id] = block.start
        self._id_dim[lm_id] = block.dim
        self._id_kind[lm_id] = self._kinds.index(block.kind)

    def add_named(self, name: str, kind: str, dim: int) -> str:
        """Append an auxiliary block (no landmark: not among :attr:`ids`) and return its
        name.

        Raises
        ------
        EKFError
            If ``name`` is already in the layout or ``dim < 1``.
        """
        _check_dim(dim)
        if not isinstance(name, str) or name in self._blocks:
            raise EKFError(f"block {name!r} is already in the state, or is not a name")
        self._append(name, kind, dim)
        return name

    def remove(self, keys: Iterable[BlockKey]) -> None:
        """Take blocks ``keys`` out; the blocks after them move up to close the gaps
        (their order kept). Raises :class:`EKFError` for an unknown key."""
        gone = {self.block(k).key for k in keys}
        if not gone:
            return
        blocks = [b for b in self._blocks.values() if b.key not in gone]
        self._blocks = {}
        self._size = ROBOT_DIM
        self._id_start[:] = -1
        for b in blocks:
            self._append(b.key, b.kind, b.dim)
            if not isinstance(b.key, str):
                self._index_id(self._blocks[b.key])
        self._ids = [i for i in self._ids if i not in gone]

    def _append(self, key: BlockKey, kind: str, dim: int) -> None:
        self._blocks[key] = StateBlock(key, kind, self._size, int(dim))
        self._size += int(dim)

    def contains(self, key: BlockKey) -> bool:
        """Whether ``key`` (a landmark's id or a block's name) is a block of the state."""
        return key in self._blocks

    __contains__ = contains

    def block(self, key: BlockKey) -> StateBlock:
        """The :class:`StateBlock` of ``key`` (raises :class:`EKFError` if unknown)."""
        try:
            return self._blocks[key]
        except KeyError:
            if isinstance(key, str):
                raise EKFError(f"block {key!r} is not in the state; add it first") from None
            raise EKFError(
                f"landmark id {key} is not in the state (known: {len(self._ids)} ids); "
                "augment it first"
            ) from None

    def slice_of(self, key: BlockKey) -> slice:
        """Rows of ``key`` in the state vector."""
        return self.block(key).slice

    def kind_of(self, key: BlockKey) -> str:
        return self.block(key).kind

    def dim_of(self, key: BlockKey) -> int:
        return self.block(key).dim

    def landmark_rows(self, lm_ids) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Kinds ``(k,)`` str, first rows ``(k,)`` int and dims ``(k,)`` int of the
        blocks ``lm_ids``, looked up at once (raises :class:`EKFError` for an unknown
        one, as :meth:`block` does)."""
        keys = list(lm_ids)
        ids = np.array(keys) if keys else np.zeros(0, dtype=np.intp)
        if ids.dtype.kind in "iu" and ids.size:
            inside = (ids >= 0) & (ids < self._id_start.size)
            if inside.all():
                starts = self._id_start[ids]
                if (starts >= 0).all():
                    kinds = np.array(self._kinds)[self._id_kind[ids]]
                    return kinds, starts, self._id_dim[ids]
        blocks = [self.block(k) for k in keys]
        return (
            np.array([b.kind for b in blocks]),
            np.array([b.start for b in blocks], dtype=np.intp),
            np.array([b.dim for b in blocks], dtype=np.intp),
        )

    def indices(self, lm_ids: Iterable[BlockKey], robot: bool = False) -> np.ndarray:
        """State rows of several blocks, concatenated in the order given.

        Parameters
        ----------
        lm_ids : iterable of block keys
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
        """Landmark ids in the order of their blocks (no auxiliary block)."""
        return list(self._ids)

    @property
    def names(self) -> list[str]:
        """The auxiliary blocks' names in the order of their blocks."""
        return [key for key in self._blocks if isinstance(key, str)]

    @property
    def n_landmarks(self) -> int:
        return len(self._ids)

    @property
    def size(self) -> int:
        """Length of the state vector: 3 + the sum of the block sizes."""
        return self._size

    def __len__(self) -> int:
        return len(self._ids)

    def __repr__(self) -> str:
        return f"StateLayout(n_landmarks={self.n_landmarks}, size={self.size})"
