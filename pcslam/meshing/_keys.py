"""Grouping of non-negative integer keys (voxel and cell indices) without a sort when
their range is small.

``np.unique(..., return_inverse=True)`` sorts. Voxel keys of a building-sized grid, or of
a chunk of a cloud ordered by voxel, often span a range not much larger than their
count; then a bincount over the range finds the same groups in the same (ascending)
order several times faster. Sums taken with the inverse are identical either way
(bincount adds in input order).
"""

from __future__ import annotations

import numpy as np

#: Use the dense path when the key range is at most this many times the key count
#: (plus a floor for small inputs).
_DENSE_FACTOR = 4
_DENSE_FLOOR = 1 << 20


def _dense(keys: np.ndarray) -> tuple[int, int] | None:
    if keys.size == 0:
        return None
    lo, hi = int(keys.min()), int(keys.max())
    span = hi - lo + 1
    if span > _DENSE_FACTOR * keys.size + _DENSE_FLOOR:
        return None
    return lo, span


def group(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``np.unique(keys, return_inverse=True, return_counts=True)`` for int keys.

    Returns
    -------
    uniq : (g,) int64 — the distinct keys, ascending.
    inverse : (n,) intp — index into ``uniq`` of each key.
    counts : (g,) int64
    """
    keys = np.asarray(keys).ravel()
    dense = _dense(keys)
    if dense is None:
        uniq, inv, counts = np.unique(keys, return_inverse=True, return_counts=True)
        return uniq, inv.ravel(), counts
    lo, span = dense
    local = keys - lo
    full = np.bincount(local, minlength=span)
    present = np.flatnonzero(full)
    lut = np.empty(span, dtype=np.intp)
    lut[present] = np.arange(present.size)
    return present + lo, lut[local], full[present]


def group_sums(keys: np.ndarray, *weights: np.ndarray) -> tuple[np.ndarray, ...]:
    """Distinct keys (ascending) and the sum of each weight array per key, like
    ``np.unique`` + ``np.bincount`` on its inverse (bit-identical sums)."""
    keys = np.asarray(keys).ravel()
    dense = _dense(keys)
    if dense is None:
        uniq, inv = np.unique(keys, return_inverse=True)
        inv = inv.ravel()
        return (uniq, *(np.bincount(inv, w, minlength=len(uniq)) for w in weights))
    lo, span = dense
    local = keys - lo
    present = np.flatnonzero(np.bincount(local, minlength=span))
    return (present + lo, *(np.bincount(local, w, minlength=span)[present] for w in weights))
