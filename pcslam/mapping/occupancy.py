"""The 2D occupancy grid: log-odds of the horizontal scans, free space traced per beam.

Each beam adds ``log_odds_hit`` at the cell of its echo and subtracts ``log_odds_miss``
from the cells it crossed on the way (sampled one cell apart, stopping half a cell before
the echo). Beams are placed by the pose at their firing time, with the same
:class:`~pcslam.mapping.cloud.PoseInterpolator` as the 3D cloud.

Near the sensor a fine scanner's beams are far denser than the cells (0.25° beams are a
cell apart only at 11 m for 5 cm cells), so tracing all of them there would update each
cell many times per scan and cost most of the time. Beams are therefore thinned near the
sensor in powers of two: beam ``i``, with ``2**k`` the largest power of two dividing it,
starts tracing at the distance where beams ``2**(k+1)`` apart are one cell apart (closer
in, the beams of the coarser levels alone are less than a cell apart). Every cell a full
scan crosses is still crossed by about one beam per scan — the classic inverse sensor
model's "one update per cell per scan" — and each beam still traces its whole far part.

Beams without an echo (``+inf``) do not clear free space by default: a dropout or a dark
or glass surface also returns nothing, and clearing to the maximum range through a wall
would punch holes in it. ``clear_no_return`` traces them to the usable range instead, for
scanners whose "no return" reliably means open space. Echoes beyond ``max_range`` are not
marked but clear the free space up to ``max_range``.

Updates are summed per chunk of frames and clamped to ``±log_odds_clamp`` after each
chunk (fixed chunk size, so the result depends only on the input).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from pcslam.mapping.cloud import MappingError, iter_beams
from pcslam.types import Frame

if TYPE_CHECKING:
    from pcslam.config import PcslamConfig

#: Frames whose updates are summed before clamping.
CHUNK_FRAMES = 128
#: Spare cells added on each side when a growing grid must grow.
_GROW = 64


@dataclass
class OccupancyGrid:
    """A log-odds occupancy grid in the world's x-y plane.

    Cell ``[iy, ix]`` covers ``x in origin_x + [ix, ix + 1) * resolution`` and likewise in
    y: row 0 is the *lowest* y (a ROS map image, whose top row is the highest y, is this
    array flipped upside down).

    Attributes
    ----------
    log_odds : (h, w) float32 — 0 is unknown (never observed), > 0 occupied.
    resolution : float, m — cell edge.
    origin : (3,) float — ``(x, y, yaw)`` of the lower-left corner of cell ``[0, 0]``,
        m and rad (yaw is always 0 here).
    """

    log_odds: np.ndarray
    resolution: float
    origin: np.ndarray

    def __post_init__(self) -> None:
        self.log_odds = np.asarray(self.log_odds, dtype=np.float32)
        if self.log_odds.ndim != 2:
            raise MappingError(f"log_odds must be a 2D array, got {self.log_odds.shape}.")
        self.resolution = float(self.resolution)
        if not self.resolution > 0:
            raise MappingError(f"grid resolution must be positive, got {self.resolution}.")
        origin = np.zeros(3)
        given = np.asarray(self.origin, dtype=float).reshape(-1)
        origin[: given.size] = given[:3]
        self.origin = origin

    @property
    def shape(self) -> tuple[int, int]:
        """``(h, w)``: rows (y) and columns (x)."""
        return self.log_odds.shape

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)``, m — pass to :func:`build_occupancy` to build
        another grid on exactly these cells."""
        h, w = self.shape
        x0, y0 = float(self.origin[0]), float(self.origin[1])
        return (x0, y0, x0 + w * self.resolution, y0 + h * self.resolution)

    def probabilities(self, unknown: float = 0.5) -> np.ndarray:
        """(h, w) float64 — occupancy probability ``1 / (1 + exp(-l))``.

        Parameters
        ----------
        unknown : float — value of never-updated cells (0.5 is "no information"; NaN
            marks them for plotting).
        """
        p = 1.0 / (1.0 + np.exp(-self.log_odds.astype(float)))
        if unknown != 0.5:
            p[self.log_odds == 0] = unknown
        return p

    def occupied(self, thresh: float = 0.65) -> np.ndarray:
        """(h, w) bool — probability above ``thresh``."""
        return self.probabilities() > thresh

    def free(self, thresh: float = 0.196) -> np.ndarray:
        """(h, w) bool — probability below ``thresh``."""
        return self.probabilities() < thresh

    def unknown(self) -> np.ndarray:
        """(h, w) bool — never updated (log-odds exactly 0)."""
        return self.log_odds == 0

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """(n, 2) int — ``(ix, iy)`` of world points ``(n, 2)`` m (may lie outside)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        return np.floor((xy - self.origin[:2]) / self.resolution).astype(np.int64)

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """x ``(w,)`` and y ``(h,)`` of the cell centres, m."""
        h, w = self.shape
        r = self.resolution
        return self.origin[0] + (np.arange(w) + 0.5) * r, self.origin[1] + (np.arange(h) + 0.5) * r


class _Canvas:
    """Log-odds on a window of an infinite grid anchored at ``anchor``, grown on demand
    (or fixed when bounds are given)."""

    def __init__(self, resolution: float, bounds) -> None:
        self.res = resolution
        self.fixed = bounds is not None
        if self.fixed:
            x0, y0, x1, y1 = (float(v) for v in bounds)
            if not (x1 > x0 and y1 > y0):
                raise MappingError(
                    f"bounds must be (x_min, y_min, x_max, y_max) with max > min, got {bounds}."
                )
            self.anchor = np.array([x0, y0])
            w = max(1, int(np.ceil((x1 - x0) / resolution - 1e-9)))
            h = max(1, int(np.ceil((y1 - y0) / resolution - 1e-9)))
            self.lo = np.array([0, 0], dtype=np.int64)
            self.grid = np.zeros((h, w), dtype=np.float32)
            self.seen = np.zeros((h, w), dtype=bool)
        else:
            self.anchor = np.zeros(2)
            self.lo = None
            self.grid = np.zeros((0, 0), dtype=np.float32)
            self.seen = np.zeros((0, 0), dtype=bool)

    def cells(self, xy: np.ndarray) -> np.ndarray:
        return np.floor((xy - self.anchor) * (1.0 / self.res)).astype(np.int64)

    def ensure(self, cmin: np.ndarray, cmax: np.ndarray) -> None:
        """Grow so the cells ``cmin..cmax`` (``(ix, iy)``, inclusive) are inside."""
        if self.fixed:
            return
        cmin, cmax = np.asarray(cmin, dtype=np.int64), np.asarray(cmax, dtype=np.int64)
        if self.lo is None:
            self.lo = cmin - _GROW
            shape = (int(cmax[1] - cmin[1]) + 1 + 2 * _GROW, int(cmax[0] - cmin[0]) + 1 + 2 * _GROW)
            self.grid = np.zeros(shape, dtype=np.float32)
            self.seen = np.zeros(shape, dtype=bool)
            return
        h, w = self.grid.shape
        hi = self.lo + np.array([w, h]) - 1
        if np.all(cmin >= self.lo) and np.all(cmax <= hi):
            return
        new_lo = np.where(cmin < self.lo, cmin - _GROW, self.lo)
        new_hi = np.where(cmax > hi, cmax + _GROW, hi)
        shape = (int(new_hi[1] - new_lo[1]) + 1, int(new_hi[0] - new_lo[0]) + 1)
        grid = np.zeros(shape, dtype=np.float32)
        seen = np.zeros(shape, dtype=bool)
        ox, oy = int(self.lo[0] - new_lo[0]), int(self.lo[1] - new_lo[1])
        grid[oy : oy + h, ox : ox + w] = self.grid
        seen[oy : oy + h, ox : ox + w] = self.seen
        self.grid, self.seen, self.lo = grid, seen, new_lo

    def add_cells(self, ix: np.ndarray, iy: np.ndarray, weight: float) -> None:
        """Add ``weight`` once per entry at canvas cells ``(ix, iy)`` (whole-numbered
        floats, relative to the canvas); cells outside the canvas are dropped."""
        h, w = self.grid.shape
        if ix.size == 0:
            return
        # Four reductions say whether all are inside (the rule for a grown canvas) more
        # cheaply than a mask over every sample.
        if not (ix.min() >= 0 and ix.max() < w and iy.min() >= 0 and iy.max() < h):
            ok = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
            ix, iy = ix[ok], iy[ok]
            if ix.size == 0:
                return
        if h * w < 2**31:
            flat = iy.astype(np.int32)
            flat *= np.int32(w)
            flat += ix.astype(np.int32)
        else:
            flat = iy.astype(np.int64) * w + ix.astype(np.int64)
        # Count on the window the chunk touches, not the whole grid.
        f0 = int(flat.min())
        flat -= f0
        counts = np.bincount(flat)
        n = counts.size
        self.grid.reshape(-1)[f0 : f0 + n] += counts.astype(np.float32) * np.float32(weight)
        self.seen.reshape(-1)[f0 : f0 + n] |= counts > 0

    def clamp(self, limit: float) -> None:
        np.clip(self.grid, -limit, limit, out=self.grid)

    def result(self, margin_cells: int) -> OccupancyGrid:
        if self.fixed:
            return OccupancyGrid(self.grid, self.res, (*self.anchor, 0.0))
        if self.lo is None or not self.seen.any():
            raise MappingError(
                "no beam reached the grid: the frames have no horizontal echoes to map."
            )
        rows = np.flatnonzero(self.seen.any(axis=1))
        cols = np.flatnonzero(self.seen.any(axis=0))
        r0, r1 = rows[0] - margin_cells, rows[-1] + 1 + margin_cells
        c0, c1 = cols[0] - margin_cells, cols[-1] + 1 + margin_cells
        h, w = self.grid.shape
        out = np.zeros((r1 - r0, c1 - c0), dtype=np.float32)
        sr0, sc0 = max(r0, 0), max(c0, 0)
        sr1, sc1 = min(r1, h), min(c1, w)
        out[sr0 - r0 : sr1 - r0, sc0 - c0 : sc1 - c0] = self.grid[sr0:sr1, sc0:sc1]
        origin = self.anchor + (self.lo + np.array([c0, r0])) * self.res
        return OccupancyGrid(out, self.res, (*origin, 0.0))


def _thinned_start(index: np.ndarray, increment: np.ndarray, resolution: float) -> np.ndarray:
    """Distance (m) from which each beam is traced (see the module notes).

    Parameters
    ----------
    index : (n,) int — beam index within its scan.
    increment : (n,) float, rad — the scan's angle increment.
    resolution : float, m
    """
    i = np.asarray(index, dtype=np.int64)
    # Largest power of two dividing i; beam 0 belongs to every level.
    low = np.where(i == 0, 1 << 30, i & -i).astype(float)
    inc = np.abs(np.asarray(increment, dtype=float))
    start = np.zeros(i.size)
    np.divide(0.5 * resolution, low * inc, out=start, where=inc > 0)
    start[start < resolution] = 0.0
    return start


def build_occupancy(
    frames: Iterable[Frame],
    poses: np.ndarray,
    extrinsics: dict[str, np.ndarray],
    *,
    stamps: np.ndarray | None = None,
    resolution: float = 0.05,
    bounds: tuple[float, float, float, float] | None = None,
    margin: float = 1.0,
    log_odds_hit: float = 0.85,
    log_odds_miss: float = 0.4,
    log_odds_clamp: float = 10.0,
    max_range: float | None = None,
    clear_no_return: bool = False,
) -> OccupancyGrid:
    """Build a log-odds occupancy grid from the frames' horizontal scans.

    Parameters
    ----------
    frames : iterable of Frame — frame ``k`` belongs to ``poses[k]``.
    poses : (k, 3) float — base poses ``(x, y, theta)``, m and rad.
    extrinsics : dict frame id -> (4, 4) ``base_T_sensor`` (the horizontal scan's).
    stamps : (k,) float or None, s — the poses' times; None: the frames' stamps (the
        frames are then read into a list first).
    resolution : float, m — cell edge.
    bounds : ``(x_min, y_min, x_max, y_max)`` m or None — fixed extent (beams outside are
        cut off), to build grids cell-aligned with another (``other.bounds``); None: the
        extent of everything observed plus ``margin``.
    margin : float, m — border of unknown cells around the observed ones (no bounds).
    log_odds_hit, log_odds_miss : float — added at an echo, removed along a beam.
    log_odds_clamp : float — ``|log-odds|`` limit.
    max_range : float or None, m — echoes beyond are not marked (they clear up to it).
    clear_no_return : trace beams without an echo to the usable range (see the module
        notes for why this is off by default).

    Returns
    -------
    OccupancyGrid

    Raises
    ------
    MappingError — frames and poses differ in number, no extrinsic for the scans, or no
    horizontal echo at all.
    """
    if not resolution > 0:
        raise MappingError(f"grid resolution must be positive, got {resolution}.")
    if stamps is None:
        frames = list(frames)
        stamps = np.array([f.stamp for f in frames], dtype=float)
    res = float(resolution)
    canvas = _Canvas(res, bounds)
    for _, beams in iter_beams(
        frames,
        poses,
        stamps,
        extrinsics,
        horizontal=True,
        vertical=False,
        chunk_frames=CHUNK_FRAMES,
    ):
        start = _thinned_start(beams.index, beams.increment, res)
        _update(canvas, beams, start, res, log_odds_hit, log_odds_miss, max_range, clear_no_return)
        canvas.clamp(float(log_odds_clamp))
    return canvas.result(int(np.ceil(margin / res - 1e-9)))


def _update(canvas, beams, start, res, hit, miss, max_range, clear_no_return) -> None:
    r = beams.ranges
    limit = beams.range_max if max_range is None else np.minimum(beams.range_max, max_range)
    dx, dy = beams.directions[:, 0], beams.directions[:, 1]
    # A tilted scanner's beam covers less ground than its range.
    scale = np.hypot(dx, dy)
    with np.errstate(invalid="ignore"):
        marked = beams.valid & (r <= limit)
        beyond = beams.valid & (r > limit)
        if clear_no_return:
            beyond |= np.isposinf(r)
    ground = np.zeros(r.size)
    ground[marked] = r[marked] * scale[marked]
    free_end = np.zeros(r.size)
    free_end[marked] = ground[marked] - 0.5 * res
    free_end[beyond] = limit[beyond] * scale[beyond]
    ok = scale > 1e-9
    ux = np.zeros(r.size)
    uy = np.zeros(r.size)
    ux[ok], uy[ok] = dx[ok] / scale[ok], dy[ok] / scale[ok]
    counts = np.zeros(r.size, dtype=np.int64)
    go = free_end > start
    counts[go] = np.floor((free_end[go] - start[go]) / res).astype(np.int64) + 1
    # The grid must hold every start and end point of the chunk's beams.
    ox, oy = beams.origins[:, 0], beams.origins[:, 1]
    reach = np.maximum(free_end, ground)
    ex, ey = ox + reach * ux, oy + reach * uy
    lo = canvas.cells(np.array([[min(ox.min(), ex.min()), min(oy.min(), ey.min())]]))[0]
    hi = canvas.cells(np.array([[max(ox.max(), ex.max()), max(oy.max(), ey.max())]]))[0]
    canvas.ensure(lo, hi)
    # Samples a cell apart from each beam's start to its free end, in cell units of the
    # canvas: x = x0 + j * ux per sample, with per-beam x0 and ux.
    inv = 1.0 / res
    gx = (ox + start * ux - canvas.anchor[0]) * inv - canvas.lo[0]
    gy = (oy + start * uy - canvas.anchor[1]) * inv - canvas.lo[1]
    sel = counts > 0
    cnt = counts[sel]
    total = int(cnt.sum())
    if total:
        j = np.arange(total, dtype=np.float32)
        j -= np.repeat((np.cumsum(cnt) - cnt).astype(np.float32), cnt)
        x = np.repeat(ux[sel].astype(np.float32), cnt)
        x *= j
        x += np.repeat(gx[sel].astype(np.float32), cnt)
        y = np.repeat(uy[sel].astype(np.float32), cnt)
        y *= j
        y += np.repeat(gy[sel].astype(np.float32), cnt)
        canvas.add_cells(np.floor(x, out=x), np.floor(y, out=y), -float(miss))
    if marked.any():
        hx = (ox[marked] + ground[marked] * ux[marked] - canvas.anchor[0]) * inv - canvas.lo[0]
        hy = (oy[marked] + ground[marked] * uy[marked] - canvas.anchor[1]) * inv - canvas.lo[1]
        canvas.add_cells(np.floor(hx), np.floor(hy), float(hit))


def occupancy_from_config(
    cfg: PcslamConfig,
    frames: Iterable[Frame],
    poses: np.ndarray,
    extrinsics: dict[str, np.ndarray],
    *,
    stamps: np.ndarray | None = None,
    bounds: tuple[float, float, float, float] | None = None,
) -> OccupancyGrid:
    """:func:`build_occupancy` with ``mapping.grid_resolution`` and the grid's
    ``experimental.mapping`` settings."""
    grid = cfg.experimental.mapping
    return build_occupancy(
        frames,
        poses,
        extrinsics,
        stamps=stamps,
        resolution=cfg.mapping.grid_resolution,
        bounds=bounds,
        margin=grid.grid_margin,
        log_odds_hit=grid.log_odds_hit,
        log_odds_miss=grid.log_odds_miss,
        log_odds_clamp=grid.log_odds_clamp,
        max_range=grid.max_range,
    )


__all__ = ["OccupancyGrid", "build_occupancy", "occupancy_from_config"]
