"""The registered 3D cloud: every echo placed in the world by the estimated path.

Each beam is placed by the planar pose *at its own firing time*: the poses given at the
frame stamps are interpolated along the SE(2) geodesic (constant body twist between two
stamps, which is exactly how a differential-drive base moves over a short interval). A
270° sweep lasts 19 ms at 40 Hz; turning at 1 rad/s, placing a whole sweep at its stamp
would smear a wall 10 m away by 19 cm.

A building's route yields millions of echoes. Frames are streamed in chunks, and with a voxel size
each chunk is reduced to per-voxel sums at once, so memory follows the size of the output
cloud, not of the input.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from pcslam import PcslamError
from pcslam.geometry.se2 import relative, wrap_angle
from pcslam.types import Frame, Scan

if TYPE_CHECKING:
    from pcslam.config import PcslamConfig

#: Sensor ids of :attr:`RegisteredCloud.sensor`.
HORIZONTAL, VERTICAL = 0, 1

#: Frames placed together: enough beams (~70 k per sensor at 1,081 beams) for numpy's
#: per-call overhead to vanish, few enough for the working arrays to stay in cache.
CHUNK_FRAMES = 64

#: Voxel indices are packed into one int64 key: 21 bits per axis.
_KEY_BITS = 21
_KEY_HALF = 1 << (_KEY_BITS - 1)


class MappingError(PcslamError):
    """The mapping stage was given inconsistent inputs (frames, poses, extrinsics)."""


# ---------------------------------------------------------------------- pose interpolation


def _se2_log(d: np.ndarray) -> np.ndarray:
    """Body twist ``(vx, vy, w)`` (per unit time) whose exponential is the increment ``d``."""
    th = d[..., 2]
    small = np.abs(th) < 1e-6
    t = np.where(small, 1.0, th)
    # V(th) = [[a, -b], [b, a]] maps the twist's velocity to the chord; invert it.
    a = np.where(small, 1.0 - th * th / 6.0, np.sin(t) / t)
    b = np.where(small, th / 2.0, (1.0 - np.cos(t)) / t)
    det = a * a + b * b
    vx = (a * d[..., 0] + b * d[..., 1]) / det
    vy = (-b * d[..., 0] + a * d[..., 1]) / det
    return np.stack([vx, vy, th], axis=-1)


class PoseInterpolator:
    """Planar poses at any time, from poses at frame stamps.

    Between two stamps the base is taken to move with a constant body twist (the SE(2)
    geodesic), so a constant ``(v, w)`` arc is reproduced exactly. Times before the first
    stamp or after the last clamp to the end poses.

    Parameters
    ----------
    stamps : (k,) float, s — non-decreasing.
    poses : (k, 3) float — ``(x, y, theta)`` at each stamp, m and rad.
    """

    def __init__(self, stamps: np.ndarray, poses: np.ndarray) -> None:
        stamps = np.asarray(stamps, dtype=float).reshape(-1)
        poses = np.asarray(poses, dtype=float)
        if poses.ndim != 2 or poses.shape[1] != 3 or len(poses) != stamps.size:
            raise MappingError(
                f"poses must be (k, 3) with one row per stamp; got poses {poses.shape} "
                f"and {stamps.size} stamps."
            )
        if stamps.size == 0:
            raise MappingError("no poses given: the mapping stage needs at least one pose.")
        if not np.all(np.isfinite(poses)) or not np.all(np.isfinite(stamps)):
            raise MappingError("poses and stamps must be finite (found NaN or inf).")
        if np.any(np.diff(stamps) < 0):
            raise MappingError(
                "pose stamps must be non-decreasing; sort the trajectory by time first."
            )
        self.stamps = stamps
        self.poses = np.ascontiguousarray(poses)
        k = stamps.size
        # Per segment (the last pose gets a zero-length one): 1/dt, cos/sin of the start
        # heading, the turn, and the twist's velocity in world axes (V(th) commutes with
        # rotations, so the increment is added without a rotation per beam). Separate
        # contiguous arrays: gathering columns of one table is several times slower.
        self._px, self._py, self._pth = (np.ascontiguousarray(poses[:, j]) for j in range(3))
        self._inv_dt = np.zeros(k)
        self._cos = np.cos(poses[:, 2])
        self._sin = np.sin(poses[:, 2])
        self._turn = np.zeros(k)
        self._vx = np.zeros(k)
        self._vy = np.zeros(k)
        if k > 1:
            dt = np.diff(stamps)
            np.divide(1.0, dt, out=self._inv_dt[:-1], where=dt > 0)
            xi = _se2_log(relative(poses[:-1], poses[1:]))
            c, s = self._cos[:-1], self._sin[:-1]
            self._turn[:-1] = xi[:, 2]
            self._vx[:-1] = c * xi[:, 0] - s * xi[:, 1]
            self._vy[:-1] = s * xi[:, 0] + c * xi[:, 1]
        self._max_turn = float(np.abs(self._turn).max(initial=0.0))

    def heading_terms(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """Positions and heading cos/sin at times ``t``, without trigonometry per time.

        Parameters
        ----------
        t : (m,) float, s

        Returns
        -------
        x, y : (m,) float, m;  cos_theta, sin_theta : (m,) float;  theta : (m,) float,
        rad (not wrapped).
        """
        t = np.asarray(t, dtype=float).reshape(-1)
        i = np.searchsorted(self.stamps, t, side="right") - 1
        np.clip(i, 0, self.stamps.size - 1, out=i)
        f = t - self.stamps.take(i)
        f *= self._inv_dt.take(i)
        np.clip(f, 0.0, 1.0, out=f)
        th = f * self._turn.take(i)
        if self._max_turn < 0.05:
            # Turns below 0.05 rad per segment (3 rad/s at 60 Hz): Taylor terms, exact to
            # ~1e-10 — much cheaper than sin and cos per beam.
            h2 = th * th
            a = 1.0 - h2 * (1.0 / 6.0) * (1.0 - h2 * (1.0 / 20.0))
            b = th * (0.5 - h2 * (1.0 / 24.0))
            cd = 1.0 - h2 * 0.5 * (1.0 - h2 * (1.0 / 12.0))
            sd = th * a
        else:
            small = np.abs(th) < 1e-6
            tt = np.where(small, 1.0, th)
            a = np.where(small, 1.0 - th * th / 6.0, np.sin(tt) / tt)
            b = np.where(small, th / 2.0, (1.0 - np.cos(tt)) / tt)
            cd, sd = np.cos(th), np.sin(th)
        fx = f * self._vx.take(i)
        fy = f * self._vy.take(i)
        x = self._px.take(i) + a * fx - b * fy
        y = self._py.take(i) + b * fx + a * fy
        c0, s0 = self._cos.take(i), self._sin.take(i)
        return x, y, c0 * cd - s0 * sd, s0 * cd + c0 * sd, self._pth.take(i) + th

    def __call__(self, t: np.ndarray) -> np.ndarray:
        """Poses at times ``t``.

        Parameters
        ----------
        t : (m,) float, s

        Returns
        -------
        (m, 3) float — ``(x, y, theta)``, theta wrapped to (-pi, pi].
        """
        x, y, _, _, th = self.heading_terms(t)
        return np.column_stack([x, y, wrap_angle(th)])


def interpolate_poses(stamps: np.ndarray, poses: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Planar poses at times ``t`` (SE(2) geodesic between stamps, clamped at the ends).

    A one-call form of :class:`PoseInterpolator`.

    Parameters
    ----------
    stamps : (k,) float, s;  poses : (k, 3) float;  t : (m,) float, s

    Returns
    -------
    (m, 3) float
    """
    return PoseInterpolator(stamps, poses)(t)


# ---------------------------------------------------------------------- beams in the world


@dataclass
class Beams:
    """A chunk of beams of one sensor, placed in the world at their firing times.

    Attributes
    ----------
    frame : (n,) int32 — frame index of each beam.
    ranges : (n,) float64, m — as measured (``inf``/``-inf`` kept).
    valid : (n,) bool — a usable echo (finite, within the scan's range limits).
    origins : (n, 3) float, m — sensor origin in the world.
    directions : (n, 3) float — unit beam direction in the world.
    range_min, range_max : (n,) float, m — the limits of each beam's scan.
    index : (n,) int32 — the beam's index within its scan.
    increment : (n,) float, rad — its scan's angle increment.
    """

    frame: np.ndarray
    ranges: np.ndarray
    valid: np.ndarray
    origins: np.ndarray
    directions: np.ndarray
    range_min: np.ndarray
    range_max: np.ndarray
    index: np.ndarray
    increment: np.ndarray

    def hits(self) -> np.ndarray:
        """(n, 3) float, m — ``origin + range * direction`` (meaningful where valid)."""
        return self.origins + self.ranges[:, None] * self.directions


class _AngleCache:
    """A scan's per-beam constants — cos/sin of the bearing, firing time after the
    stamp, beam index — computed once per distinct beam grid."""

    def __init__(self) -> None:
        self._grids: dict[tuple[float, float, float, int], tuple[np.ndarray, ...]] = {}

    def get(self, scan: Scan) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``cos, sin, offset (s), index`` of each beam."""
        n = int(scan.ranges.size)
        if scan.bearings is not None:
            # A deskewed scan (per-beam bearings) shows every echo as seen at its stamp.
            a = np.asarray(scan.bearings, dtype=float)
            return np.cos(a), np.sin(a), np.zeros(n), np.arange(n, dtype=np.int32)
        key = (float(scan.angle_min), float(scan.angle_increment), float(scan.time_increment), n)
        if key not in self._grids:
            a = scan.angles
            offsets = scan.time_increment * np.arange(n)
            self._grids[key] = (np.cos(a), np.sin(a), offsets, np.arange(n, dtype=np.int32))
        return self._grids[key]


def _extrinsic(extrinsics: dict[str, np.ndarray], frame_id: str) -> np.ndarray:
    if frame_id not in extrinsics:
        raise MappingError(
            f"no extrinsic (base_T_sensor) for laser frame {frame_id!r}; the dataset gives "
            f"{sorted(extrinsics)}. Pass the dataset's extrinsics (its /tf_static)."
        )
    m = np.asarray(extrinsics[frame_id], dtype=float)
    if m.shape != (4, 4):
        raise MappingError(f"extrinsic of {frame_id!r} must be a 4x4 matrix, got {m.shape}.")
    return m


def _frame_heights(z, n_poses: int):
    if z is None:
        return None
    z = np.asarray(z, dtype=float)
    if z.ndim == 0:
        return np.full(n_poses, float(z))
    z = z.reshape(-1)
    if z.size < n_poses:
        raise MappingError(f"z has {z.size} heights for {n_poses} poses; give one per pose.")
    return z[:n_poses]


def iter_beams(
    frames: Iterable[Frame],
    poses: np.ndarray,
    stamps: np.ndarray,
    extrinsics: dict[str, np.ndarray],
    *,
    z: float | np.ndarray | None = None,
    horizontal: bool = True,
    vertical: bool = True,
    valid_only: bool = False,
    chunk_frames: int = CHUNK_FRAMES,
) -> Iterator[tuple[int, Beams]]:
    """Stream the frames' beams, placed in the world by the poses at each beam's time.

    The one place a beam meets a pose: the registered cloud, the observed surface and
    the occupancy grid all read their beams from here.

    Parameters
    ----------
    frames : iterable of Frame — frame ``k`` is placed by ``poses[k]`` and its neighbours.
    poses : (k, 3) float — planar base poses at ``stamps``.
    stamps : (k,) float, s
    extrinsics : dict frame id -> (4, 4) ``base_T_sensor``.
    z : float, (k,) float or None, m — base height per frame; None: each frame's
        ``odom.z``.
    horizontal, vertical : which scanners.
    valid_only : drop beams without a usable echo before placing them.
    chunk_frames : frames per yielded chunk.

    Yields
    ------
    (sensor, Beams) — sensor is :data:`HORIZONTAL` or :data:`VERTICAL`; each chunk of
    frames yields at most one Beams per sensor.

    Raises
    ------
    MappingError — fewer poses than frames (or more), a scan without an extrinsic.
    """
    interp = PoseInterpolator(stamps, poses)
    n_poses = len(interp.poses)
    heights = _frame_heights(z, n_poses)
    cache = _AngleCache()
    mounts: dict[str, np.ndarray] = {}
    wanted = [(HORIZONTAL, "scan_h")] * horizontal + [(VERTICAL, "scan_v")] * vertical
    pending: list[tuple[int, Frame]] = []
    count = 0

    def flush() -> Iterator[tuple[int, Beams]]:
        for sensor, attr in wanted:
            parts = []
            for k, frame in pending:
                scan = getattr(frame, attr)
                if scan is None:
                    continue
                zk = frame.odom.z if heights is None else heights[k]
                parts.append((k, scan, zk))
            if parts:
                beams = _place(parts, interp, extrinsics, mounts, cache, valid_only)
                if beams.frame.size:
                    yield sensor, beams

    for k, frame in enumerate(frames):
        if k >= n_poses:
            raise MappingError(
                f"more frames than poses ({n_poses}): the poses must be the ones estimated "
                "for these frames, one per frame."
            )
        pending.append((k, frame))
        count = k + 1
        if len(pending) >= chunk_frames:
            yield from flush()
            pending = []
    if pending:
        yield from flush()
    if count != n_poses:
        raise MappingError(
            f"{count} frames but {n_poses} poses: the poses must be the ones estimated for "
            "these frames, one per frame."
        )


def _place(parts, interp, extrinsics, mounts, cache, valid_only) -> Beams:
    ranges, cos, sin, offsets, index, counts, per_scan = [], [], [], [], [], [], []
    for k, scan, zk in parts:
        c, s, off, idx = cache.get(scan)
        if scan.frame_id not in mounts:
            mounts[scan.frame_id] = _extrinsic(extrinsics, scan.frame_id)
        ranges.append(scan.ranges)
        cos.append(c)
        sin.append(s)
        offsets.append(off)
        index.append(idx)
        counts.append(c.size)
        per_scan.append(
            (
                k,
                zk,
                scan.range_min,
                scan.range_max,
                scan.angle_increment,
                scan.stamp,
                scan.frame_id,
            )
        )
    info = np.array([p[:6] for p in per_scan], dtype=float)
    scan_of = np.repeat(np.arange(len(per_scan)), counts)
    r = np.concatenate(ranges).astype(float)
    rmin, rmax = info[scan_of, 2], info[scan_of, 3]
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(r) & (r >= rmin) & (r <= rmax)
    c = np.concatenate(cos)
    s = np.concatenate(sin)
    times = np.concatenate(offsets)
    idx = np.concatenate(index)
    if valid_only:
        r, c, s, times, idx, scan_of = (v[valid] for v in (r, c, s, times, idx, scan_of))
        rmin, rmax = rmin[valid], rmax[valid]
        valid = np.ones(r.size, dtype=bool)
    times += info[scan_of, 5]
    ids = {p[-1] for p in per_scan}
    # Direction and origin in the base frame: R @ (cos a, sin a, 0) and t; one mount per
    # chunk as a rule, a column per beam otherwise.
    if len(ids) == 1:
        m = mounts[ids.pop()]
        col0, col1, o_b = m[:3, 0], m[:3, 1], m[:3, 3]
    else:
        ms = np.array([mounts[p[-1]] for p in per_scan])[scan_of]
        col0, col1, o_b = ms[:, :3, 0], ms[:, :3, 1], ms[:, :3, 3]
    d_b = [c * col0[..., i] + s * col1[..., i] for i in range(3)]
    o = [o_b[..., i] for i in range(3)]
    x, y, ct, st, _ = interp.heading_terms(times)
    n = r.size
    origins = np.empty((n, 3))
    origins[:, 0] = x + ct * o[0] - st * o[1]
    origins[:, 1] = y + st * o[0] + ct * o[1]
    origins[:, 2] = info[scan_of, 1] + o[2]
    directions = np.empty((n, 3))
    directions[:, 0] = ct * d_b[0] - st * d_b[1]
    directions[:, 1] = st * d_b[0] + ct * d_b[1]
    directions[:, 2] = d_b[2]
    return Beams(
        frame=info[scan_of, 0].astype(np.int32),
        ranges=r,
        valid=valid,
        origins=origins,
        directions=directions,
        range_min=rmin,
        range_max=rmax,
        index=idx,
        increment=info[scan_of, 4],
    )


# ---------------------------------------------------------------------- the cloud


@dataclass
class RegisteredCloud:
    """Points in the world with where each was measured from.

    Attributes
    ----------
    points : (n, 3) float, m — in the world frame.
    origins : (n, 3) float, m — sensor origin each point was measured from (a voxel's:
        the mean origin of its echoes), for normal orientation and visibility.
    sensor : (n,) uint8 — :data:`HORIZONTAL` (0) or :data:`VERTICAL` (1); a voxel's: the
        sensor of most of its echoes (horizontal on a tie).
    frame : (n,) int32 — frame index (a voxel's: the earliest frame that saw it).
    """

    points: np.ndarray
    origins: np.ndarray
    sensor: np.ndarray
    frame: np.ndarray

    def __post_init__(self) -> None:
        self.points = np.asarray(self.points, dtype=float).reshape(-1, 3)
        self.origins = np.asarray(self.origins, dtype=float).reshape(-1, 3)
        self.sensor = np.asarray(self.sensor, dtype=np.uint8).reshape(-1)
        self.frame = np.asarray(self.frame, dtype=np.int32).reshape(-1)
        n = len(self.points)
        if not (len(self.origins) == self.sensor.size == self.frame.size == n):
            raise MappingError(
                f"cloud arrays differ in length: points {n}, origins {len(self.origins)}, "
                f"sensor {self.sensor.size}, frame {self.frame.size}."
            )

    def __len__(self) -> int:
        return len(self.points)

    @classmethod
    def empty(cls) -> RegisteredCloud:
        """A cloud without points."""
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0), np.zeros(0))

    def select(self, mask: np.ndarray) -> RegisteredCloud:
        """The points where ``mask`` (bool (n,) or indices) holds."""
        return RegisteredCloud(
            self.points[mask], self.origins[mask], self.sensor[mask], self.frame[mask]
        )

    def of_sensor(self, sensor: int) -> RegisteredCloud:
        """The points of one sensor (:data:`HORIZONTAL` or :data:`VERTICAL`)."""
        return self.select(self.sensor == sensor)

    def voxel_down(self, size: float) -> RegisteredCloud:
        """One point per occupied voxel of edge ``size``: the mean of its points.

        Deterministic (same cloud, same result). The voxel's origin is the mean origin,
        its sensor the sensor of most of its points, its frame the earliest.

        Parameters
        ----------
        size : float, m — voxel edge; voxels are aligned to multiples of ``size``.
        """
        acc = VoxelAccumulator(size)
        acc.add(self.points, self.origins, self.sensor, self.frame)
        return acc.result()

    @staticmethod
    def concatenate(clouds: Iterable[RegisteredCloud]) -> RegisteredCloud:
        """All points of several clouds, in order."""
        clouds = list(clouds)
        if not clouds:
            return RegisteredCloud.empty()
        return RegisteredCloud(
            np.vstack([c.points for c in clouds]),
            np.vstack([c.origins for c in clouds]),
            np.concatenate([c.sensor for c in clouds]),
            np.concatenate([c.frame for c in clouds]),
        )


class VoxelAccumulator:
    """Per-voxel sums of points and origins, added chunk by chunk.

    Each chunk is reduced to its voxels at once; reduced chunks are merged whenever they
    outgrow the merged part, so the work stays O(n log n) and the memory a few times the
    output size. Same input, same chunks ⇒ identical output.

    Parameters
    ----------
    size : float, m — voxel edge; voxels are aligned to multiples of ``size``.
    """

    def __init__(self, size: float) -> None:
        if not size > 0:
            raise MappingError(f"voxel size must be positive, got {size!r}.")
        self.size = float(size)
        # keys (n,) int64; sums (8, n): point (3), origin (3), count, vertical count;
        # first (n,) int32: earliest frame.
        self._merged: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._pending: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._pending_n = 0

    def _keys(self, points: np.ndarray) -> np.ndarray:
        idx = np.floor(points * (1.0 / self.size))
        if idx.size and (idx.min() < -_KEY_HALF or idx.max() >= _KEY_HALF):
            raise MappingError(
                f"points lie more than {_KEY_HALF * self.size:.0f} m from the world origin "
                f"for {self.size} m voxels; use a larger voxel size or recentre the world."
            )
        idx = idx.astype(np.int64) + _KEY_HALF
        return (idx[:, 0] << (2 * _KEY_BITS)) | (idx[:, 1] << _KEY_BITS) | idx[:, 2]

    @staticmethod
    def _reduce(keys, sums, first, runs: bool = False):
        """Sum entries of equal key. ``runs``: ``keys`` is a concatenation of sorted
        runs, which a stable (merging) sort orders in O(n log runs)."""
        if keys.size == 0:
            return keys, sums, first
        order = np.argsort(keys, kind="stable" if runs else None)
        ks = keys[order]
        head = np.empty(ks.size, dtype=bool)
        head[0] = True
        np.not_equal(ks[1:], ks[:-1], out=head[1:])
        starts = np.flatnonzero(head)
        if starts.size == ks.size:
            return ks, sums[:, order], first[order]
        # Group sums by bincount on contiguous rows: far faster than reduceat along an
        # axis of a 2D array.
        group = np.empty(ks.size, dtype=np.intp)
        group[order] = np.cumsum(head) - 1
        ng = starts.size
        out = np.empty((sums.shape[0], ng))
        for row in range(sums.shape[0]):
            out[row] = np.bincount(group, weights=sums[row], minlength=ng)
        return ks[starts], out, np.minimum.reduceat(first[order], starts)

    def add(
        self, points: np.ndarray, origins: np.ndarray, sensor: np.ndarray, frame: np.ndarray
    ) -> None:
        """Add points ``(n, 3)`` m, their origins ``(n, 3)`` m, sensor ``(n,)`` and frame
        ``(n,)``."""
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        n = len(points)
        if n == 0:
            return
        sums = np.empty((8, n))
        sums[:3] = points.T
        sums[3:6] = np.asarray(origins, dtype=float).reshape(-1, 3).T
        sums[6] = 1.0
        sums[7] = np.asarray(sensor).reshape(-1) == VERTICAL
        part = self._reduce(self._keys(points), sums, np.asarray(frame, np.int32).reshape(-1))
        self._pending.append(part)
        self._pending_n += part[0].size
        merged_n = 0 if self._merged is None else self._merged[0].size
        if self._pending_n > max(2 * merged_n, 1 << 22):
            self._merge()

    def _merge(self) -> None:
        parts = ([self._merged] if self._merged is not None else []) + self._pending
        self._pending, self._pending_n = [], 0
        if not parts:
            return
        if len(parts) == 1:
            self._merged = parts[0]
            return
        self._merged = self._reduce(
            np.concatenate([p[0] for p in parts]),
            np.concatenate([p[1] for p in parts], axis=1),
            np.concatenate([p[2] for p in parts]),
            runs=True,
        )

    def __len__(self) -> int:
        self._merge()
        return 0 if self._merged is None else int(self._merged[0].size)

    def result(self) -> RegisteredCloud:
        """The cloud of voxel means, ordered by voxel."""
        self._merge()
        if self._merged is None:
            return RegisteredCloud.empty()
        _, sums, first = self._merged
        count = sums[6]
        sensor = np.where(2 * sums[7] > count, VERTICAL, HORIZONTAL)
        return RegisteredCloud((sums[:3] / count).T, (sums[3:6] / count).T, sensor, first)


class _Collector:
    """Gathers chunks either whole or voxel-reduced."""

    def __init__(self, voxel_size: float | None) -> None:
        self._acc = None if voxel_size is None else VoxelAccumulator(voxel_size)
        self._parts: list[RegisteredCloud] = []

    def add(self, points, origins, sensor: int, frame) -> None:
        sensor_arr = np.full(len(points), sensor, dtype=np.uint8)
        if self._acc is not None:
            self._acc.add(points, origins, sensor_arr, frame)
        else:
            self._parts.append(RegisteredCloud(points, origins, sensor_arr, frame))

    def result(self) -> RegisteredCloud:
        if self._acc is not None:
            return self._acc.result()
        return RegisteredCloud.concatenate(self._parts)


def register_scans(
    frames: Iterable[Frame],
    poses: np.ndarray,
    stamps: np.ndarray,
    extrinsics: dict[str, np.ndarray],
    *,
    z: float | np.ndarray | None = None,
    horizontal: bool = True,
    vertical: bool = True,
    voxel_size: float | None = None,
) -> RegisteredCloud:
    """Place every valid echo of the frames in the world by the estimated poses.

    Each beam is placed by the planar pose at its own firing time (SE(2) interpolation
    between the stamps, clamped before the first and after the last), lifted to 3D at
    the base height ``z`` and through the sensor's ``base_T_sensor``.

    Parameters
    ----------
    frames : iterable of Frame — streamed once; frame ``k`` belongs to ``poses[k]``.
    poses : (k, 3) float — estimated base poses ``(x, y, theta)``, m and rad.
    stamps : (k,) float, s — the poses' times (the frame stamps).
    extrinsics : dict frame id -> (4, 4) float ``base_T_sensor``, keyed by the scans'
        ``frame_id`` (``laser_h``, ``laser_v``).
    z : float, (k,) float or None, m — base height; None: each frame's ``odom.z``.
    horizontal, vertical : include the horizontal / vertical scanner's echoes.
    voxel_size : float or None, m — reduce to one point per voxel (the mean) while
        streaming; None keeps every echo (memory: ~60 bytes per echo).

    Returns
    -------
    RegisteredCloud — without a voxel size, in chunks of :data:`CHUNK_FRAMES` frames,
    horizontal before vertical within a chunk, by frame within a sensor; with one,
    ordered by voxel.

    Raises
    ------
    MappingError — frames and poses differ in number, a scan has no extrinsic.
    """
    out = _Collector(voxel_size)
    for sensor, beams in iter_beams(
        frames,
        poses,
        stamps,
        extrinsics,
        z=z,
        horizontal=horizontal,
        vertical=vertical,
        valid_only=True,
    ):
        out.add(beams.hits(), beams.origins, sensor, beams.frame)
    return out.result()


def truth_hits(
    world: Any,
    truth_poses: np.ndarray,
    stamps: np.ndarray,
    frames: Iterable[Frame],
    extrinsics: dict[str, np.ndarray],
    *,
    z: float | np.ndarray | None = None,
    horizontal: bool = False,
    vertical: bool = True,
    echoes_only: bool = False,
    voxel_size: float | None = None,
) -> RegisteredCloud:
    """The observed world surface: noise-free hits of the frames' beams on the true mesh.

    The same beams as the recorded scans (directions, firing times), cast on the world
    mesh from the true sensor poses. What the sensors could have seen of the world —
    the reference for a reconstructed mesh's completeness (unseen rooms do not count).

    Parameters
    ----------
    world : World, ``trimesh.Trimesh`` or :class:`~pcslam.worlds.raycast.RayCaster`.
    truth_poses : (k, 3) float — true base poses at ``stamps``.
    stamps : (k,) float, s
    frames : iterable of Frame — the recorded frames (their scans give the beams).
    extrinsics : dict frame id -> (4, 4) ``base_T_sensor``.
    z : base height as for :func:`register_scans`; None: each frame's ``truth.z`` (or
        ``odom.z`` without truth).
    horizontal, vertical : which scanners' beams.
    echoes_only : keep only beams that returned a valid echo in the recording; default
        every beam whose true hit lies within the scanner's range limits.
    voxel_size : float or None, m — voxel-downsample while streaming.

    Returns
    -------
    RegisteredCloud — hit points and the true sensor origins.
    """
    from pcslam.worlds.raycast import RayCaster

    if isinstance(world, RayCaster):
        caster = world
    else:
        caster = RayCaster.from_mesh(getattr(world, "mesh", world))
    frames = list(frames) if z is None else frames
    if z is None:
        z = np.array([(f.truth if f.truth is not None else f.odom).z for f in frames])
    out = _Collector(voxel_size)
    for sensor, beams in iter_beams(
        frames,
        truth_poses,
        stamps,
        extrinsics,
        z=z,
        horizontal=horizontal,
        vertical=vertical,
        valid_only=echoes_only,
    ):
        # Distances only (no hit normals or face ids to convert), float32 rays as the
        # caster takes them.
        rays = np.empty((len(beams.origins), 6), dtype=np.float32)
        rays[:, :3] = beams.origins
        rays[:, 3:] = beams.directions
        t = caster.cast_rays(rays).astype(np.float64)
        ok = np.isfinite(t) & (t >= beams.range_min) & (t <= beams.range_max)
        pts = beams.origins[ok] + t[ok, None] * beams.directions[ok]
        out.add(pts, beams.origins[ok], sensor, beams.frame[ok])
    return out.result()


def register_from_config(
    cfg: PcslamConfig,
    frames: Iterable[Frame],
    poses: np.ndarray,
    stamps: np.ndarray,
    extrinsics: dict[str, np.ndarray],
    *,
    z: float | np.ndarray | None = None,
) -> RegisteredCloud:
    """:func:`register_scans` with ``mapping.voxel_size`` and
    ``experimental.mapping.horizontal``."""
    return register_scans(
        frames,
        poses,
        stamps,
        extrinsics,
        z=z,
        horizontal=cfg.experimental.mapping.horizontal,
        vertical=True,
        voxel_size=cfg.mapping.voxel_size,
    )


__all__ = [
    "HORIZONTAL",
    "VERTICAL",
    "Beams",
    "MappingError",
    "PoseInterpolator",
    "RegisteredCloud",
    "VoxelAccumulator",
    "interpolate_poses",
    "iter_beams",
    "register_from_config",
    "register_scans",
    "truth_hits",
]
