"""Correlative scan matching: an exhaustive search over a window of poses, coarse to fine.

Gauss-Newton from a guess (:func:`pcslam.geometry.registration.align_point_to_line`) finds
the nearest optimum; when the guess is off by more than the spacing of the walls' features
— a metre and tens of degrees between the scans of a sparse log, or a loop closed after
drift — that optimum is the wrong one. Olson's correlative matcher ("Real-time correlative
scan matching", ICRA 2009) instead scores every pose of a window on a likelihood field of
the target points and keeps the best; Karto, slam_toolbox and Cartographer match so.

The field holds ``exp(-d^2 / 2 sigma^2)`` per cell, ``d`` the distance to the nearest
target point. The search is exhaustive over angles (a step at which the farthest points
move about one cell) and branch-and-bound over translations: for each angle the window is
scored first on a field max-pooled over blocks of cells, which bounds the score of every
fine offset inside a block, and blocks are refined best first until none can beat the
best fine score. The result is the exact optimum of the grid search.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

__all__ = ["CorrelativeMatch", "LikelihoodField", "correlative_match"]


@dataclass(frozen=True, eq=False)
class LikelihoodField:
    """A likelihood field over a grid of square cells.

    Attributes
    ----------
    origin : (2,) float, m — the world position of cell ``(0, 0)``'s centre.
    resolution : float, m — the cells' side.
    values : (h, w) float32 — ``exp(-d^2 / 2 sigma^2)``, ``d`` the distance from the
        cell's centre to the nearest target point's cell.
    sigma : float, m
    """

    origin: np.ndarray
    resolution: float
    values: np.ndarray
    sigma: float

    @classmethod
    def from_points(
        cls, points: np.ndarray, resolution: float, sigma: float, margin: float
    ) -> LikelihoodField:
        """The field of ``points`` (n, 2) over their bounding box grown by ``margin`` (m)."""
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(points) == 0:
            raise ValueError("a likelihood field needs at least one point")
        lo = points.min(axis=0) - margin
        shape = np.floor((points.max(axis=0) + margin - lo) / resolution).astype(int) + 1
        occupied = np.zeros(shape, dtype=bool)
        ij = np.floor((points - lo) / resolution + 0.5).astype(int)
        occupied[ij[:, 0], ij[:, 1]] = True
        d = ndimage.distance_transform_edt(~occupied) * resolution
        values = np.exp(-0.5 * (d / sigma) ** 2).astype(np.float32)
        return cls(lo, float(resolution), values, float(sigma))

    def cells(self, points: np.ndarray) -> np.ndarray:
        """The cell index ``(i, j)`` of each world point (n, 2) -> (n, 2) int."""
        return np.floor((points - self.origin) / self.resolution + 0.5).astype(np.int64)

    def pooled(self, block: int) -> np.ndarray:
        """``out[i, j] = max(values[i:i + block, j:j + block])``: a bound over a block."""
        if block <= 1:
            return self.values
        # maximum_filter centres its window; shift it so the block starts at (i, j).
        return ndimage.maximum_filter(
            self.values, size=block, mode="constant", cval=0.0, origin=-(block // 2)
        )


@dataclass(frozen=True, eq=False)
class CorrelativeMatch:
    """The best pose of a correlative search.

    Attributes
    ----------
    pose : (3,) float — the moving frame's pose in the field's frame.
    score : float — the mean field value at the source points there (0 to 1).
    scores_at_guess : float — the same at the guess, for comparison.
    evaluated : int — fine poses scored.
    """

    pose: np.ndarray
    score: float
    score_at_guess: float
    evaluated: int


def _placed(points: np.ndarray, theta: float, xy: np.ndarray) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return points @ np.array([[c, s], [-s, c]]) + xy


def correlative_match(
    points: np.ndarray,
    field: LikelihoodField,
    guess: np.ndarray,
    window: np.ndarray,
    *,
    min_score: float = 0.0,
) -> CorrelativeMatch | None:
    """The pose in ``guess`` ± ``window`` that puts ``points`` best on ``field``.

    Branch and bound over translations, for every angle at once: a node is a square block
    of offsets at one angle, bounded by the field max-pooled over blocks of its size;
    the best-bounded node is split into its four quarters until the best is a single
    offset, whose score then beats every bound left.

    Parameters
    ----------
    points : (n, 2) float, m — the source, in its own frame.
    field : LikelihoodField — of the target, in the frame the pose is sought in.
    guess : (3,) float — centre of the search.
    window : (3,) float — half-widths in x, y (m) and heading (rad).
    min_score : float — poses that cannot reach this score are not searched (a match
        that would be refused anyway costs little then).

    Returns
    -------
    CorrelativeMatch — the best pose on the search grid (translations at the field's
    resolution, angles at the resolution divided by the source's 90th-percentile range);
    None when no pose reaches ``min_score``.
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    guess = np.asarray(guess, dtype=float)
    res = field.resolution
    reach = max(float(np.percentile(np.hypot(points[:, 0], points[:, 1]), 90)), res)
    d_theta = res / reach
    n_theta = int(window[2] / d_theta)
    thetas = guess[2] + d_theta * np.arange(-n_theta, n_theta + 1)
    nx, ny = (int(math.ceil(w / res)) for w in window[:2])
    top = 1
    while top < 2 * max(nx, ny) + 1:
        top *= 2
    # Each level's bound, padded so that every offset of the window lands inside: a point
    # off the field is sent to a cell of the pad from which every offset reads zero.
    pad = 2 * (max(nx, ny) + top)
    h, w = field.values.shape
    grid = np.zeros((h + 2 * pad, w + 2 * pad), dtype=np.float32)
    grid[pad : pad + h, pad : pad + w] = field.values
    levels = {1: grid.ravel()}
    b = 1
    while b < top:
        # A block of 2b cells is four blocks of b: its bound the largest of theirs.
        nxt = grid.copy()
        nxt[:-b, :] = np.maximum(nxt[:-b, :], grid[b:, :])
        nxt[:, :-b] = np.maximum(nxt[:, :-b], nxt[:, b:])
        b *= 2
        grid = nxt
        levels[b] = grid.ravel()
    stride = w + 2 * pad
    inv_n = 1.0 / max(len(points), 1)
    flat = []
    for t in thetas:
        ij = field.cells(_placed(points, t, guess[:2]))
        out = (ij[:, 0] < 0) | (ij[:, 0] >= h) | (ij[:, 1] < 0) | (ij[:, 1] >= w)
        ij = ij + pad
        ij[out] = pad // 2
        flat.append(ij[:, 0] * stride + ij[:, 1])

    def bound(a: int, size: int, ox: int, oy: int) -> float:
        return float(levels[size][flat[a] + (ox * stride + oy)].sum()) * inv_n

    heap = []

    def push(a: int, size: int, ox: int, oy: int) -> None:
        b = bound(a, size, ox, oy)
        if b >= min_score:
            heapq.heappush(heap, (-b, a, size, ox, oy))

    for a in range(len(thetas)):
        for ox in range(-nx, nx + 1, top):
            for oy in range(-ny, ny + 1, top):
                push(a, top, ox, oy)
    evaluated = 0
    while True:
        if not heap:
            return None
        neg, a, size, ox, oy = heapq.heappop(heap)
        if size == 1:
            break
        half = size // 2
        for dx in (0, half):
            for dy in (0, half):
                cx, cy = ox + dx, oy + dy
                if cx > nx or cy > ny:
                    continue
                if half == 1:
                    evaluated += 1
                push(a, half, cx, cy)
    best = np.array([guess[0] + ox * res, guess[1] + oy * res, thetas[a]])
    return CorrelativeMatch(best, -neg, bound(n_theta, 1, 0, 0), evaluated)
