"""CARMEN text logs (``.log``, ``.log.gz``, ``.clf``): the classic 2D SLAM benchmark format.

One record per line, the keyword first::

    PARAM name value [ipc_ts host logger_ts]
    ODOM x y theta tv rv accel ipc_ts host logger_ts
    FLASER n r_1 .. r_n x y theta odom_x odom_y odom_theta ipc_ts host logger_ts
    RLASER (as FLASER, the rear laser)

Other records (``NEFF``, ``SYNC``, ``TRUEPOS``, ...) are counted and ignored; ``#`` lines
are comments. A laser line's ``x y theta`` is the pose the logger (or a SLAM program that
rewrote the log, like GMapping for the "corrected" logs) gave the robot at the scan; its
``odom_*`` triple is the odometry pose at the scan. The ``n`` readings span the laser's
field of view (``dataset.carmen.fov_deg``, 180 deg) counter-clockwise from ``-fov / 2``
as CARMEN's laser interface lays them out (``carmen_laser_get_angle_increment``): an odd
count spans the whole field (181 readings: 1 deg apart, both ends included), an even one
is the odd count with its last beam dropped (360 readings: 0.5 deg apart, the last at
+89.5 deg, not 180/359 deg apart). Readings at the laser's maximum
(``robot_front_laser_max``, e.g. 81.91 m from a SICK LMS) mean "no echo" and become
``+inf``.

Real logs have quirks, which the reader tolerates, counts and reports (a warning with the
count wherever a scan is dropped or retimed, or an ODOM line dropped):

- The order of the lines is the order of the records; the stamps are not always usable.
  Old logs print them with six significant digits (``1.01893e+09``: every scan of a log
  shows the same stamp), some are all 0, a damaged one may go backwards or jump. The
  scans are taken in line order whatever their stamps say. Where the stamps of a laser's
  lines are not strictly increasing, the longest strictly increasing run of them (in
  line order, each at the first line that shows it) is kept, and every other scan is
  timed by interpolating between those, and beyond them at their mean period; where
  they give no period (at most one distinct stamp), at ``dataset.carmen.scan_period``.
  The ODOM lines are then timed by their place between the scans. These scans are
  counted in :attr:`CarmenDataset.retimed`.
- ODOM lines stamped 0 (or with any stamp not after the previous ODOM) that repeat the
  pose of the scan before them (the "corrected" logs), and a last line cut short by an
  interrupted logger, are dropped and counted in :attr:`CarmenDataset.skipped`.

Any other malformed line (a missing or non-numeric field, a non-finite or negative
reading) is a :class:`~pcslam.DatasetError` naming the file and line.
"""

from __future__ import annotations

import gzip
import io
import logging
import math
import os
import zlib
from bisect import bisect_left
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pcslam import DatasetError
from pcslam.config import DatasetConfig
from pcslam.datasets.protocol import DatasetInfo
from pcslam.geometry import matrix_from_xyz_rpy, wrap_angle
from pcslam.types import Frame, OdomSample, Scan

__all__ = ["CARMEN_SUFFIXES", "CarmenDataset", "is_carmen_path"]

log = logging.getLogger(__name__)

#: File name endings :func:`~pcslam.datasets.open_dataset` hands to the CARMEN reader.
CARMEN_SUFFIXES = (".log", ".log.gz", ".clf", ".clf.gz")

#: The frame id given to the scans (and their extrinsic), whichever laser they come from.
SCAN_FRAME = "laser_h"

# Fields after the readings of a laser line: x y theta odom_x odom_y odom_theta ts host lts.
_LASER_TAIL = 9
# Fields after the keyword of an ODOM line.
_ODOM_FIELDS = 9
_LASERS = {"FLASER": "front", "RLASER": "rear"}
_KNOWN = ("PARAM", "ODOM", "FLASER", "RLASER")
#: Stamps a ROS time (int64 ns since the epoch) can hold; others are not times, s.
_STAMP_RANGE = (0.0, (2**63 - 1) / 1e9)
#: s: CARMEN's logger prints its stamps to the microsecond, so no two records of a log
#: are closer; retimed records are kept at least this far apart.
_MIN_STEP = 1e-6


def is_carmen_path(path: str | os.PathLike) -> bool:
    """Whether a file name ends like a CARMEN log (case-insensitive)."""
    name = Path(path).name.lower()
    return any(name.endswith(s) for s in CARMEN_SUFFIXES)


def beam_increment(fov: float, n: int) -> float:
    """The angle between a CARMEN laser line's ``n`` readings over ``fov`` (rad).

    As CARMEN's laser interface has it: an odd ``n`` includes both ends of the field
    (``fov / (n - 1)``); an even ``n`` is the odd count with the last beam ignored
    (``fov / n``): 360 readings of a 180 deg SICK are 0.5 deg apart. Taking 360 as
    ``180 / 359`` deg apart instead stretches every scan by 0.28 % in bearing.
    """
    if n < 2:
        return 0.0
    return fov / (n - 1) if n % 2 else fov / n


def increasing_anchors(stamps: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Line indices of the longest strictly increasing subsequence of ``stamps``.

    Among the ``valid`` entries (default: all), in O(n log n). Each index is moved back
    to the first line of the run of equal stamps it ends, so that a coarse stamp marks
    the scan where it first showed (where the clock crossed it).

    Returns
    -------
    (m,) int, increasing — empty when no entry is valid.
    """
    stamps = np.asarray(stamps, dtype=float)
    cand = np.flatnonzero(valid) if valid is not None else np.arange(stamps.size)
    tail_vals: list[float] = []
    tail_idx: list[int] = []
    prev = np.full(stamps.size, -1, dtype=np.int64)
    for i in cand.tolist():
        v = float(stamps[i])
        j = bisect_left(tail_vals, v)
        if j == len(tail_vals):
            tail_vals.append(v)
            tail_idx.append(i)
        else:
            tail_vals[j], tail_idx[j] = v, i
        prev[i] = tail_idx[j - 1] if j else -1
    out: list[int] = []
    i = tail_idx[-1] if tail_idx else -1
    while i >= 0:
        out.append(i)
        i = int(prev[i])
    out.reverse()
    ok = np.ones(stamps.size, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    floor = -1
    for n, i in enumerate(out):
        while i - 1 > floor and ok[i - 1] and stamps[i - 1] == stamps[i]:
            i -= 1
        out[n] = floor = i
    return np.asarray(out, dtype=np.int64)


def interpolate_times(stamps: np.ndarray, anchors: np.ndarray, period: float) -> np.ndarray:
    """Strictly increasing times for records ``0..k-1`` in line order: ``stamps`` at the
    ``anchors``, linear in the line index between them, ``period`` apart beyond them (from
    0 when there are none); at least :data:`_MIN_STEP` apart throughout."""
    k = np.asarray(stamps).size
    idx = np.arange(k, dtype=float)
    if anchors.size == 0:
        times = idx * period
    else:
        a = anchors.astype(float)
        s = np.asarray(stamps, dtype=float)[anchors]
        times = np.interp(idx, a, s)
        times = np.where(idx < a[0], s[0] - (a[0] - idx) * period, times)
        times = np.where(idx > a[-1], s[-1] + (idx - a[-1]) * period, times)
    return _strictly_increasing(times)


def _strictly_increasing(times: np.ndarray) -> np.ndarray:
    # Interpolating over many records between close or large stamps can round to ties.
    if times.size < 2 or np.all(np.diff(times) >= _MIN_STEP):
        return times
    out = times.copy()
    for i in range(1, out.size):
        floor = max(out[i - 1] + _MIN_STEP, float(np.nextafter(out[i - 1], math.inf)))
        out[i] = max(out[i], floor)
    return out


def _time_by_line(lines: np.ndarray, scan_lines: np.ndarray, scan_times: np.ndarray):
    """Times of records at ``lines`` placed by line number between the scans (at
    ``scan_lines``, timed ``scan_times``), and beyond them at the scans' time per line."""
    if lines.size == 0:
        return np.zeros(0)
    x, t = scan_lines.astype(float), scan_times
    if x.size >= 2:
        lo = (t[1] - t[0]) / (x[1] - x[0])
        hi = (t[-1] - t[-2]) / (x[-1] - x[-2])
    else:
        lo = hi = _MIN_STEP
    q = lines.astype(float)
    times = np.interp(q, x, t)
    times = np.where(q < x[0], t[0] - (x[0] - q) * lo, times)
    times = np.where(q > x[-1], t[-1] + (q - x[-1]) * hi, times)
    return _strictly_increasing(times)


@dataclass
class _Laser:
    """The parsed laser lines of one laser, in line order (stamps as logged, or retimed)."""

    stamps: np.ndarray  # (k,) s
    ranges: np.ndarray  # (k, n) float32, m, as logged
    poses: np.ndarray  # (k, 3) the line's x y theta
    odom: np.ndarray  # (k, 3) the line's odom_x odom_y odom_theta
    lines: np.ndarray  # (k,) int, 1-based line numbers


def _stored_laser(d: dict[str, list]) -> _Laser:
    """A laser's parsed lines as arrays."""
    return _Laser(
        stamps=np.asarray(d["stamps"], dtype=float),
        ranges=(
            np.vstack(d["ranges"]).astype(np.float32)
            if d["ranges"]
            else np.zeros((0, 0), np.float32)
        ),
        poses=np.asarray(d["poses"], dtype=float).reshape(-1, 3),
        odom=np.asarray(d["odom"], dtype=float).reshape(-1, 3),
        lines=np.asarray(d["lines"], dtype=int),
    )


class CarmenDataset:
    """A CARMEN log as a :class:`~pcslam.datasets.Dataset`: one frame per laser line.

    The whole log is parsed when the dataset is opened; :meth:`frames` then builds the
    frames from memory.

    Parameters
    ----------
    path : a CARMEN text log, plain or gzip-compressed (detected from the content).
    cfg : which laser (``carmen.laser``) and which odometry (``carmen.odometry``) to use,
        the field of view and the no-echo range; default :class:`DatasetConfig`.

    Attributes
    ----------
    params : dict[str, str] — the log's PARAM lines, name -> value (the last one wins).
    skipped : dict[str, int] — records dropped as a quirk, by reason.
    retimed : dict[str, int] — records read in line order whose logged stamp was not
        used (their time interpolated, see the module docstring), by reason.
    ignored : dict[str, int] — records of kinds the reader does not use, by keyword.

    Raises
    ------
    DatasetError
        The file does not exist or is not readable; a line is malformed (the message names
        the file and the line number); the log has no lines of the chosen laser; with
        ``carmen.odometry: odom``, it has no usable ODOM lines.
    """

    def __init__(self, path: str | os.PathLike, cfg: DatasetConfig | None = None) -> None:
        self.path = Path(path)
        self.cfg = cfg if cfg is not None else DatasetConfig()
        if not self.path.is_file():
            raise DatasetError(f"{self.path}: no such file.")
        self.params: dict[str, str] = {}
        self.skipped: dict[str, int] = {}
        self.retimed: dict[str, int] = {}
        self.ignored: dict[str, int] = {}
        self._counts: dict[str, int] = {}
        self._parse()
        self._info = self._summarize()

    # -- parsing -----------------------------------------------------------------------

    def _open_text(self) -> io.TextIOBase:
        with open(self.path, "rb") as fh:
            magic = fh.read(2)
        if magic == b"\x1f\x8b":
            return io.TextIOWrapper(gzip.open(self.path, "rb"), encoding="utf-8", errors="replace")
        return open(self.path, encoding="utf-8", errors="replace")  # noqa: SIM115

    def _bad(self, lineno: int, what: str) -> DatasetError:
        return DatasetError(
            f"{self.path}:{lineno}: {what}. Fix or delete that line (CARMEN format: "
            "'FLASER n r1..rn x y theta odom_x odom_y odom_theta ts host logger_ts', "
            "'ODOM x y theta tv rv accel ts host logger_ts', 'PARAM name value ...')."
        )

    def _skip(self, reason: str) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + 1

    def _parse(self) -> None:
        lasers: dict[str, dict[str, list]] = {
            k: {"stamps": [], "ranges": [], "poses": [], "odom": [], "lines": []} for k in _LASERS
        }
        odom_rows: list[tuple[float, ...]] = []
        odom_lines: list[int] = []
        lines = self._read_lines()
        # A file that ends with a newline splits into a last empty string.
        unterminated = bool(lines) and lines[-1] != ""
        last = len(lines)
        for lineno, text in enumerate(lines, start=1):
            tok = text.split()
            if not tok or tok[0].startswith("#"):
                continue
            kind = tok[0]
            self._counts[kind] = self._counts.get(kind, 0) + 1
            if kind not in _KNOWN:
                self.ignored[kind] = self.ignored.get(kind, 0) + 1
                continue
            try:
                if kind == "ODOM":
                    odom_rows.append(self._odom_line(tok))
                    odom_lines.append(lineno)
                else:
                    self._record(kind, tok, lineno, lasers)
            except ValueError as exc:
                if unterminated and lineno == last:
                    self._counts[kind] -= 1
                    self._skip("truncated_last_line")
                    continue
                raise self._bad(lineno, f"malformed {kind} line ({exc})") from None
        if self.ignored:
            log.info(
                "%s: ignored %s",
                self.path,
                ", ".join(f"{n} {k}" for k, n in sorted(self.ignored.items())),
            )
        if self.skipped.get("truncated_last_line"):
            log.warning("%s: dropped the last line, cut short (an interrupted logger)", self.path)
        self._lasers = {kind: _stored_laser(d) for kind, d in lasers.items()}
        rows = np.asarray(odom_rows, dtype=float).reshape(-1, 7)
        rows, stamps = self._time_records(rows, np.asarray(odom_lines, dtype=int))
        self._odom_stamps = stamps
        self._odom_poses = rows[:, 0:3].copy()
        self._odom_twist = rows[:, 3:5].copy()

    def _read_lines(self) -> list[str]:
        """The log's lines (a gzip file uncompressed), or a DatasetError naming it."""
        try:
            with self._open_text() as fh:
                return fh.read().split("\n")
        except (OSError, EOFError, zlib.error, gzip.BadGzipFile) as exc:
            raise DatasetError(
                f"{self.path}: cannot read the log ({exc}); is it a complete CARMEN log?"
            ) from None

    def _record(self, kind: str, tok: list[str], lineno: int, lasers) -> None:
        """File a PARAM or laser line (ValueError when malformed)."""
        if kind == "PARAM":
            if len(tok) < 3:
                raise ValueError("a PARAM line needs a name and a value")
            self.params[tok[1]] = tok[2]
            return
        n, ranges, tail = self._laser_line(tok)
        store = lasers[kind]
        if store["ranges"] and n != store["ranges"][0].size:
            raise ValueError(
                f"{n} readings where the first {kind} line had {store['ranges'][0].size}"
            )
        store["stamps"].append(tail[6])
        store["ranges"].append(ranges)
        store["poses"].append(tail[0:3])
        store["odom"].append(tail[3:6])
        store["lines"].append(lineno)

    def _time_records(self, odom: np.ndarray, odom_lines: np.ndarray):
        """Settle the chosen laser's stamps and the ODOM lines' (see the module docstring).

        Returns the ODOM rows kept and their stamps (strictly increasing); the laser's
        stamps are replaced by its retimed ones where they had to be.
        """
        laser = self._lasers[self.laser_kind]
        raw = odom[:, 6]
        if laser.stamps.size == 0 or np.all(np.diff(laser.stamps) > 0):
            # The stamps are usable: the ODOM lines keep theirs, dropping those not after
            # the previous (corrected logs repeat the scan's pose in an ODOM line stamped
            # 0, and near the end of FR079 with a stale stamp).
            keep = np.zeros(raw.size, dtype=bool)
            latest = -math.inf
            for i, stamp in enumerate(raw.tolist()):
                if stamp > latest:
                    keep[i], latest = True, stamp
                else:
                    self._skip("odom_stamp_zero" if stamp == 0 else "odom_stamp_not_after")
            self._report_odom_skips()
            return odom[keep], raw[keep].copy()
        laser.stamps = self._retime_scans(laser.stamps)
        # Every ODOM line is kept, timed by its place between the scans: the lines a
        # corrected log stamps 0 repeat the scan's pose and so fall where they belong.
        if raw.size:
            self.retimed["odom_line_order"] = int(raw.size)
        return odom, _time_by_line(odom_lines, laser.lines, laser.stamps)

    def _report_odom_skips(self) -> None:
        if self.skipped.get("odom_stamp_zero"):
            # Nothing is lost: each repeats the pose of the scan before it.
            log.info(
                "%s: skipped %d ODOM lines stamped 0 (repeats of a scan's pose)",
                self.path,
                self.skipped["odom_stamp_zero"],
            )
        if self.skipped.get("odom_stamp_not_after"):
            log.warning(
                "%s: dropped %d ODOM lines whose stamp is not after the previous ODOM line's",
                self.path,
                self.skipped["odom_stamp_not_after"],
            )

    def _retime_scans(self, stamps: np.ndarray) -> np.ndarray:
        """Times for scans whose logged stamps are not strictly increasing: the longest
        increasing run of valid stamps kept, the others interpolated (module docstring)."""
        k = stamps.size
        valid = (stamps >= _STAMP_RANGE[0]) & (stamps < _STAMP_RANGE[1])
        anchors = increasing_anchors(stamps, valid)
        if (~valid).any():
            self.retimed["scan_stamp_out_of_range"] = int((~valid).sum())
        if k - anchors.size - int((~valid).sum()):
            self.retimed["scan_stamp_not_increasing"] = k - anchors.size - int((~valid).sum())
        if anchors.size >= 2:
            period = (stamps[anchors[-1]] - stamps[anchors[0]]) / (anchors[-1] - anchors[0])
            how = (
                f"their times interpolated between the {anchors.size} increasing stamps "
                f"(beyond them {period:.4g} s apart, their mean period)"
            )
        else:
            period = self.cfg.carmen.scan_period
            how = (
                "the stamps give no time, so the scans are timed "
                f"{period:g} s apart (dataset.carmen.scan_period)"
            )
        times = interpolate_times(stamps, anchors, period)
        log.warning(
            "%s: stamps of %d of %d %s scans are not increasing%s: scans are taken in "
            "line order and %s",
            self.path,
            k - anchors.size,
            k,
            self.laser_kind,
            f" ({int((~valid).sum())} not a time at all)" if (~valid).any() else "",
            how,
        )
        return times

    @staticmethod
    def _floats(tokens: list[str]) -> list[float]:
        vals = [float(t) for t in tokens]
        if not all(math.isfinite(v) for v in vals):
            raise ValueError("a number is not finite")
        return vals

    def _odom_line(self, tok: list[str]) -> tuple[float, ...]:
        if len(tok) != 1 + _ODOM_FIELDS:
            raise ValueError(f"{len(tok) - 1} fields after ODOM, expected {_ODOM_FIELDS}")
        x, y, th, tv, rv, _accel, ts = self._floats(tok[1:8])
        return (x, y, th, tv, rv, 0.0, ts)

    def _laser_line(self, tok: list[str]) -> tuple[int, np.ndarray, list[float]]:
        if len(tok) < 2:
            raise ValueError("no reading count")
        n = int(tok[1])
        if n <= 0:
            raise ValueError(f"reading count {n}")
        expected = 2 + n + _LASER_TAIL
        if len(tok) != expected:
            raise ValueError(f"{len(tok)} fields, expected {expected} for {n} readings")
        ranges = np.array(tok[2 : 2 + n], dtype=float)
        if not np.all(np.isfinite(ranges)):
            raise ValueError("a reading is not finite")
        if (ranges < 0).any():
            i = int(np.argmax(ranges < 0))
            raise ValueError(f"reading {i + 1} is negative ({tok[2 + i]} m)")
        tail = self._floats(tok[2 + n : 2 + n + 7])
        return n, ranges, tail

    # -- description -------------------------------------------------------------------

    @property
    def laser_kind(self) -> str:
        """``"FLASER"`` or ``"RLASER"``: the lines the scans come from."""
        return "RLASER" if self.cfg.carmen.laser == "rear" else "FLASER"

    def _param(self, name: str) -> float | None:
        value = self.params.get(name)
        if value is None:
            return None
        try:
            out = float(value)
        except ValueError:
            log.warning("%s: PARAM %s=%r is not a number; ignored", self.path, name, value)
            return None
        return out if math.isfinite(out) else None

    def laser_mount(self) -> np.ndarray:
        """``base_T_sensor`` (4, 4) of the chosen laser from the log's offset PARAMs.

        ``robot_{front,rear}laser_offset`` (forward, m), ``..._side_offset`` (left, m) and
        ``..._angular_offset`` (rad); the rear laser looks backwards. Missing: zero.
        """
        side = "front" if self.cfg.carmen.laser == "front" else "rear"
        fwd = self._param(f"robot_{side}laser_offset") or 0.0
        left = self._param(f"robot_{side}laser_side_offset") or 0.0
        yaw = self._param(f"robot_{side}laser_angular_offset") or 0.0
        if side == "rear":
            yaw += math.pi
        return matrix_from_xyz_rpy((fwd, left, 0.0), (0.0, 0.0, wrap_angle(yaw)))

    @property
    def range_max(self) -> float:
        """m — readings at or beyond are 'no echo' (``+inf``)."""
        side = "front" if self.cfg.carmen.laser == "front" else "rear"
        value = self._param(f"robot_{side}_laser_max")
        return value if value is not None and value > 0 else self.cfg.carmen.max_range

    def _summarize(self) -> DatasetInfo:
        kind = self.laser_kind
        laser = self._lasers[kind]
        if laser.stamps.size == 0:
            other = "RLASER" if kind == "FLASER" else "FLASER"
            hint = (
                f" It has {self._lasers[other].stamps.size} {other} lines: set "
                f"dataset.carmen.laser to {_LASERS[other]!r}."
                if self._lasers[other].stamps.size
                else ""
            )
            raise DatasetError(f"{self.path}: no {kind} lines, nothing to scan.{hint}")
        if self.cfg.carmen.odometry == "odom" and self._odom_stamps.size < 2:
            raise DatasetError(
                f"{self.path}: dataset.carmen.odometry is 'odom' but the log has "
                f"{self._odom_stamps.size} usable ODOM lines; use 'laser' (the odometry "
                "logged on each laser line)."
            )
        stamps = [laser.stamps]
        if self._odom_stamps.size:
            stamps.append(self._odom_stamps)
        allst = np.concatenate(stamps)
        start, end = float(allst.min()), float(allst.max())
        topics = {k: f"carmen/{k}" for k in self._counts}
        self._keep = self._usable(laser)
        return DatasetInfo(
            path=self.path,
            format="carmen",
            topics=topics,
            counts=dict(self._counts),
            start=start,
            end=end,
            duration=end - start,
            n_scans=int(self._keep.sum()),
            has_truth=False,
            has_vertical=False,
            extrinsics={SCAN_FRAME: self.laser_mount()},
            metadata={
                "carmen": {
                    "params": dict(self.params),
                    "laser": kind,
                    "odometry": self.cfg.carmen.odometry,
                    "skipped": dict(self.skipped),
                    "retimed": dict(self.retimed),
                    "ignored": dict(self.ignored),
                }
            },
        )

    def _usable(self, laser: _Laser) -> np.ndarray:
        keep = np.ones(laser.stamps.size, dtype=bool)
        if self.cfg.carmen.odometry == "odom":
            keep = (laser.stamps >= self._odom_stamps[0]) & (laser.stamps <= self._odom_stamps[-1])
            if (~keep).any():
                self.skipped["scan_outside_odometry"] = int((~keep).sum())
                log.warning(
                    "%s: dropped %d scans outside the span of the ODOM lines "
                    "(dataset.carmen.odometry 'odom'; 'laser' keeps them)",
                    self.path,
                    int((~keep).sum()),
                )
            if not keep.any():
                raise DatasetError(
                    f"{self.path}: none of the {keep.size} {self.laser_kind} scans lies within "
                    "the span of the ODOM lines; set dataset.carmen.odometry to 'laser' (the "
                    "odometry logged on each laser line)."
                )
        return keep

    # -- the protocol --------------------------------------------------------------------

    @property
    def info(self) -> DatasetInfo:
        """Line counts by record kind, time span, extrinsics; ``format`` is ``"carmen"``."""
        return self._info

    def __repr__(self) -> str:
        return f"CarmenDataset({str(self.path)!r}, {self._info.n_scans} scans)"

    def __iter__(self) -> Iterator[Frame]:
        return self.frames()

    def frames(self) -> Iterator[Frame]:
        """Yield one frame per laser line, in time order.

        ``scan_h`` holds the readings (``+inf`` at and beyond :attr:`range_max`),
        ``scan_v`` and ``truth`` are None. ``odom`` is the laser line's odometry triple
        (``carmen.odometry: laser``) or the ODOM lines interpolated to the scan stamp
        (``odom``), with zero covariance (CARMEN logs none) and the ODOM lines' ``tv, rv``
        as twist.
        """
        laser = self._lasers[self.laser_kind]
        n = laser.ranges.shape[1]
        fov = math.radians(self.cfg.carmen.fov_deg)
        increment = beam_increment(fov, n)
        rmax = self.range_max
        dts = np.diff(laser.stamps)
        scan_time = float(np.median(dts)) if dts.size else 0.0
        idx = np.flatnonzero(self._keep)
        ranges = laser.ranges.copy()
        ranges[ranges >= rmax] = np.inf
        ranges[ranges <= 0] = -np.inf
        if self.cfg.carmen.odometry == "odom":
            odom = self._interpolate(laser.stamps[idx])
        else:
            odom = laser.odom[idx]
        twist = self._twist(laser.stamps[idx])
        for j, i in enumerate(idx.tolist()):
            stamp = float(laser.stamps[i])
            scan = Scan(
                stamp=stamp,
                ranges=ranges[i],
                angle_min=-0.5 * fov,
                angle_increment=increment,
                time_increment=0.0,
                scan_time=scan_time,
                range_min=0.0,
                range_max=rmax,
                frame_id=SCAN_FRAME,
            )
            sample = OdomSample(stamp=stamp, pose=odom[j].copy(), twist=twist[j].copy())
            yield Frame(stamp=stamp, scan_h=scan, scan_v=None, odom=sample, truth=None)

    def reference(self) -> tuple[np.ndarray, np.ndarray]:
        """The laser lines' poses as a reference trajectory (not ground truth).

        For a corrected log these are the poses the SLAM program that rewrote it found.

        Returns
        -------
        stamps : (k,) float, s — the frames' stamps.
        poses : (k, 3) float — ``(x, y, theta)``, m and rad, one per frame.
        """
        laser = self._lasers[self.laser_kind]
        idx = np.flatnonzero(self._keep)
        return laser.stamps[idx].copy(), laser.poses[idx].copy()

    def _interpolate(self, stamps: np.ndarray) -> np.ndarray:
        t, p = self._odom_stamps, self._odom_poses
        j = np.clip(np.searchsorted(t, stamps, side="right"), 1, t.size - 1)
        i = j - 1
        f = np.clip((stamps - t[i]) / (t[j] - t[i]), 0.0, 1.0)[:, None]
        xy = (1 - f) * p[i, :2] + f * p[j, :2]
        yaw = wrap_angle(p[i, 2] + f[:, 0] * wrap_angle(p[j, 2] - p[i, 2]))
        return np.column_stack([xy, yaw])

    def _twist(self, stamps: np.ndarray) -> np.ndarray:
        t = self._odom_stamps
        if t.size == 0:
            return np.zeros((stamps.size, 2))
        k = np.clip(np.searchsorted(t, stamps, side="right") - 1, 0, t.size - 1)
        return self._odom_twist[k]
