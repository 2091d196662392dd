"""A live view of a run in Rerun (https://rerun.io): ``--viz``, ``--viz-url``, ``--viz-save``.

The Rerun SDK is an optional extra (``pip install 'pcslam[viz]'``): its wheel carries the
viewer, a few hundred MB, so it is imported only here and only when a view is asked for
(:func:`open_viz`); without one the SLAM loop is handed no observer at all.

What is logged, in the estimate's map frame (z up), on the timelines ``stamp`` (the
frames' stamps) and ``frame`` (their index), one frame per :data:`PERIOD` seconds of the
dataset's time (so the cost is bounded whatever the scan rate):

- ``world/robot``: the estimated pose (a transform; ``world/robot/heading`` an arrow),
  ``world/pose_ellipse`` its 95 % position ellipse;
- ``world/robot/laser_h/scan``, ``world/robot/laser_v/scan``: the frame's scans in their
  lasers' frames (the mounts are static transforms under ``world/robot``);
- ``world/path/NNNN``: the estimated path, :data:`CHUNK` logged frames per entity (so
  the path so far is drawn without sending all of it again each frame);
- ``world/cloud_live/NNNN``: the vertical scans placed by the pose at the time, one
  entity per :data:`CHUNK` logged frames;
- ``world/landmarks/walls`` (as far as seen) with ``wall_bands`` (95 % of the offset
  along the normal, at both ends), ``world/landmarks/pillars`` with ``pillar_ellipses``
  (95 %), every :data:`LANDMARKS_EVERY` logged frames; ``stats/landmarks`` (their
  count, as often) and ``stats/pose_sigma_m`` (the position's 1-sigma);
- at the last frame, what the run made: ``world/estimate`` (the final poses, after the
  back end), ``world/landmarks/*`` (the final map), ``world/cloud`` (the registered
  cloud, thinned to :data:`CLOUD_VOXEL`) and ``world/map`` (the occupancy grid as a
  textured quad: white free, black occupied, grey unknown); the live cloud is cleared.

The view only reads the run (:class:`pcslam.slam.observe.FrameView` copies what it hands
out) and draws nothing at random: a run's outputs are the same with and without it.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import shutil
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from pcslam import OutputError, PcslamError
from pcslam.geometry.se2 import compose

log = logging.getLogger(__name__)

__all__ = [
    "APP_ID",
    "CHUNK",
    "CLOUD_VOXEL",
    "LANDMARKS_EVERY",
    "PERIOD",
    "Viz",
    "import_rerun",
    "open_viz",
]

#: The recordings' application id (the viewer groups them under it).
APP_ID = "pcslam"
#: Seconds of the dataset's time between two logged frames.
PERIOD = 0.2
#: Logged frames per ``world/path/NNNN`` and ``world/cloud_live/NNNN`` entity.
CHUNK = 20
#: The landmark map is drawn at every this many logged frames: it moves only at the
#: filter's landmark steps, and drawing it is most of a logged frame's cost.
LANDMARKS_EVERY = 5
#: Voxel edge (m) the registered cloud is thinned to for the view.
CLOUD_VOXEL = 0.05
#: The oldest Rerun SDK whose API this module is written against.
MIN_VERSION = (0, 47)
INSTALL = "pip install 'pcslam[viz]' (or `make viz` in a checkout)"

# 95 % of a 2-D Gaussian lies within this many standard deviations (chi-square, 2 dof:
# -2 ln 0.05), of a 1-D one within 1.96.
_K2 = math.sqrt(-2.0 * math.log(0.05))
_K1 = 1.959963984540054
_WALL = (31, 119, 180)
_PILLAR = (255, 127, 14)
_SIGMA = (214, 39, 40)
_PATH = (44, 160, 44)
_ELLIPSE_POINTS = 33


def import_rerun(option: str = "--viz"):
    """The ``rerun`` module, or a :class:`~pcslam.PcslamError` saying how to install it."""
    try:
        import rerun as rr
    except ImportError:
        raise PcslamError(
            f"{option} needs the Rerun SDK (rerun-sdk), which is not installed: {INSTALL}."
        ) from None
    version = tuple(int(p) for p in rr.__version__.split(".")[:2] if p.isdigit())
    if version < MIN_VERSION:
        raise PcslamError(
            f"{option} needs rerun-sdk >= {'.'.join(map(str, MIN_VERSION))}, but "
            f"{rr.__version__} is installed: {INSTALL}."
        )
    return rr


def _has_display() -> bool:
    """Whether a viewer window can open here (Linux needs an X or Wayland display)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _viewer_executable() -> str:
    """The ``rerun`` viewer the SDK installed (beside this Python when in a venv, which
    need not be on PATH)."""
    exe = Path(sys.executable).with_name("rerun")
    found = str(exe) if exe.is_file() else shutil.which("rerun")
    if found is None:
        raise PcslamError(
            f"--viz: the Rerun viewer (rerun) is not installed beside {sys.executable} nor "
            f"on PATH: {INSTALL}; or stream to a running viewer with --viz-url."
        )
    return found


def _grpc_sink(rr, url: str):
    """A sink streaming to ``url``, checked first: a URL Rerun refuses, or one where
    nothing listens, is an error now rather than a silent loss at the run's end."""
    import socket
    from urllib.parse import urlsplit

    try:
        sink = rr.GrpcSink(url)
    except RuntimeError as exc:
        raise PcslamError(
            f"--viz-url {url}: {exc}. A Rerun URL looks like rerun+http://HOST:9876/proxy."
        ) from None
    parts = urlsplit(url)
    if parts.hostname and parts.port:
        try:
            socket.create_connection((parts.hostname, parts.port), timeout=3.0).close()
        except OSError as exc:
            raise PcslamError(
                f"--viz-url {url}: nothing answers there ({exc.strerror or exc}); start a "
                "Rerun viewer (`rerun`) or relay (`rerun --serve-relay`) there first."
            ) from None
    return sink


@contextlib.contextmanager
def open_viz(
    *,
    live: bool = False,
    url: str | None = None,
    save: str | os.PathLike | None = None,
    period: float = PERIOD,
) -> Iterator[Viz | None]:
    """A Rerun recording for one run, or None when no view is asked for.

    Parameters
    ----------
    live : spawn a Rerun viewer (or use the one already listening on its default port)
        and stream to it.
    url : stream to the viewer or relay at this gRPC URL instead
        (``rerun+http://HOST:9876/proxy``).
    save : write the recording to this ``.rrd`` file too (atomically: it appears when
        the run ends, and not at all when the run fails).
    period : s of the dataset's time between logged frames.

    Raises
    ------
    PcslamError — rerun-sdk missing or too old, no display to open a viewer on, a
    ``url`` that is not Rerun's or where nothing listens, or ``save`` not a ``.rrd``
    path that can be written.
    """
    if not (live or url or save):
        yield None
        return
    rr = import_rerun("--viz-save" if save and not (live or url) else "--viz")
    if live and url is None and not _has_display():
        raise PcslamError(
            "--viz opens the Rerun viewer, which needs a display (neither DISPLAY nor "
            "WAYLAND_DISPLAY is set): use --viz-save FILE.rrd and open it with `rerun "
            "FILE.rrd` where there is one, or --viz-url to stream to a viewer elsewhere."
        )
    if save is not None and Path(save).suffix != ".rrd":
        raise OutputError(f"{save}: --viz-save writes a Rerun recording; name a .rrd file.")
    from pcslam.io.atomic import atomic_path

    target = (
        contextlib.nullcontext(None)
        if save is None
        else atomic_path(save, kind="file", what="pcslam --viz-save")
    )
    with target as tmp:
        # Batches of a quarter of a second: a viewer still sees the run as it goes, and
        # the logging costs the loop a fraction of what Rerun's default small batches do.
        batches = rr.ChunkBatcherConfig(flush_tick=0.25, flush_num_bytes=4 << 20)
        rec = rr.RecordingStream(APP_ID, recording_id=uuid.uuid4(), batcher_config=batches)
        sinks: list[Any] = []
        if url is not None:
            sinks.append(_grpc_sink(rr, url))
        elif live:
            rr.spawn(connect=False, executable_path=_viewer_executable(), recording=rec)
            sinks.append(rr.GrpcSink())
        if tmp is not None:
            sinks.append(rr.FileSink(str(tmp)))
        rec.set_sinks(*sinks, default_blueprint=_blueprint())
        viz = Viz(rr, rec, period, url=url or ("the spawned viewer" if live else None))
        try:
            yield viz
        finally:
            viz.close()


def _blueprint():
    """The default layout: the 3-D view beside the figures over time."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="map"),
            rrb.TimeSeriesView(origin="/stats", name="stats"),
            column_shares=[4, 1],
        ),
        collapse_panels=False,
    )


def _ellipse(centre, cov: np.ndarray, z: float) -> np.ndarray:
    """(m, 3) float — the 95 % ellipse of a 2-D covariance around ``centre``, closed."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    axes = vecs * (_K2 * np.sqrt(np.clip(vals, 0.0, None)))
    t = np.linspace(0.0, 2.0 * np.pi, _ELLIPSE_POINTS)
    xy = np.asarray(centre, dtype=float)[:2] + np.column_stack([np.cos(t), np.sin(t)]) @ axes.T
    return np.column_stack([xy, np.full(len(t), z)])


def _on_plane(points: np.ndarray, z: float = 0.0) -> np.ndarray:
    """(n, 2) points as (n, 3) at height ``z``."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    return np.column_stack([points, np.full(len(points), z)])


def _base_matrix(pose: np.ndarray, z: float) -> np.ndarray:
    """(4, 4) ``world_T_base`` of a planar pose at height ``z``."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    m = np.eye(4)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = pose[0], pose[1], z
    return m


def wall_drawing(lm: dict, segments: np.ndarray) -> tuple[list, list]:
    """A line landmark's seen stretches ``segments`` (s, 2, 2) and their 95 % band: two
    lists of (2, 2) strips, the band's along the line's normal at both ends.

    The line ``n(alpha) . p = rho`` moved by ``(d rho, d alpha)`` shifts along its normal
    by ``d rho - s d alpha`` at the point ``s`` along ``d = dn / d alpha`` from its foot:
    a variance of ``J C J^T`` with ``J = (1, -s)``, so the band widens away from the foot.
    """
    cov = np.asarray(lm["covariance"], dtype=float)
    rho, alpha = lm["params"]["rho"], lm["params"]["alpha"]
    n = np.array([math.cos(alpha), math.sin(alpha)])
    d = np.array([-n[1], n[0]])
    walls, band = [], []
    for seg in np.asarray(segments, dtype=float).reshape(-1, 2, 2):
        walls.append(seg)
        s = seg @ d
        sigma = np.sqrt(np.clip(cov[0, 0] - 2.0 * s * cov[0, 1] + s * s * cov[1, 1], 0.0, None))
        ends = rho * n + s[:, None] * d
        for sign in (1.0, -1.0):
            band.append(ends + sign * _K1 * sigma[:, None] * n)
    return walls, band


class Viz:
    """One run's Rerun recording: :meth:`attach` before the SLAM stage gives the loop
    its observer (:meth:`frame`), :meth:`products` logs what the run made at its end."""

    def __init__(self, rr, rec, period: float = PERIOD, url: str | None = None) -> None:
        self.rr, self.rec, self.period, self.url = rr, rec, float(period), url
        self.cfg = None
        self.extrinsics: dict[str, np.ndarray] = {}
        self.mount = np.zeros(3)
        self.vertical: np.ndarray | None = None
        self.height = 0.0
        self.logged = 0  # frames logged
        self._last = -math.inf
        self._epoch: bool | None = None
        self._chunk_start = 0  # first frame of the current path chunk
        self._cloud: list[np.ndarray] = []
        self._live: list[str] = []  # the live cloud's entities
        self._ends: dict[int, np.ndarray] = {}  # line id -> its farthest seen end points
        self._sighted = 0

    # ------------------------------------------------------------------ set-up

    def attach(self, cfg, extrinsics: dict[str, np.ndarray]):
        """Ready the view for a run with configuration ``cfg`` (its lasers' frames as the
        dataset names them) on a dataset with ``extrinsics`` (sensor frame ->
        ``base_T_sensor``); returns the observer for :meth:`SlamLoop.run`."""
        from pcslam.slam.settings import horizontal_mount

        rr, rec = self.rr, self.rec
        self.cfg, self.extrinsics = cfg, dict(extrinsics)
        self.mount = horizontal_mount(cfg, extrinsics)
        lasers = {
            "laser_h": cfg.lasers.horizontal.frame_id,
            "laser_v": cfg.lasers.vertical.frame_id,
        }
        horizontal = extrinsics.get(lasers["laser_h"])
        self.height = 0.0 if horizontal is None else float(np.asarray(horizontal)[2, 3])
        vertical = extrinsics.get(lasers["laser_v"])
        self.vertical = None if vertical is None else np.asarray(vertical, dtype=float)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(
            "world/robot/heading",
            rr.Arrows3D(origins=[[0.0, 0.0, 0.0]], vectors=[[0.5, 0.0, 0.0]], colors=[_PATH]),
            static=True,
        )
        for entity, frame_id in lasers.items():
            m = extrinsics.get(frame_id)
            if m is not None:
                m = np.asarray(m, dtype=float)
                rec.log(
                    f"world/robot/{entity}",
                    rr.Transform3D(translation=m[:3, 3], mat3x3=m[:3, :3]),
                    static=True,
                )
        return self.frame

    def _time(self, k: int, stamp: float) -> None:
        """Set the timelines: ``stamp`` as a date when the stamps are epoch times (a
        recorded bag's), else as a duration from 0; ``frame`` the index."""
        if self._epoch is None:
            self._epoch = stamp > 1e8
        if self._epoch:
            self.rec.set_time("stamp", timestamp=stamp)
        else:
            self.rec.set_time("stamp", duration=stamp)
        self.rec.set_time("frame", sequence=int(k))

    # ------------------------------------------------------------------ per frame

    def frame(self, view) -> None:
        """The loop's observer: log the frame when :attr:`period` has passed since the
        last one logged (the first frame always)."""
        if view.stamp - self._last < self.period - 1e-6:  # (stamps from sums of periods)
            return
        self._last = view.stamp
        self.logged += 1
        rr, rec = self.rr, self.rec
        self._time(view.k, view.stamp)
        pose, cov, z = view.pose, view.cov, float(view.frame.odom.z)
        rec.log(
            "world/robot",
            rr.Transform3D(
                translation=[pose[0], pose[1], z],
                rotation=rr.RotationAxisAngle(axis=[0.0, 0.0, 1.0], radians=float(pose[2])),
            ),
        )
        rec.log("world/pose_ellipse", rr.LineStrips3D([_ellipse(pose, cov[:2, :2], z)]))
        rec.log("stats/pose_sigma_m", rr.Scalars(math.sqrt(max(np.trace(cov[:2, :2]), 0.0))))
        self._scans(view, pose, z)
        self._path(view, z)
        if (self.logged - 1) % LANDMARKS_EVERY == 0:
            landmarks = view.landmarks()
            self._sightings(view)
            self._landmarks(landmarks, self._live_segments(landmarks), z + self.height)

    def _scans(self, view, pose: np.ndarray, z: float) -> None:
        """The frame's scans in their lasers' frames; the vertical one kept for the live
        cloud, placed in the world."""
        rr, rec, frame = self.rr, self.rec, view.frame
        rec.log("world/robot/laser_h/scan", rr.Points3D(_on_plane(frame.scan_h.points())))
        if frame.scan_v is None or self.vertical is None:
            return
        pts = _on_plane(frame.scan_v.points())
        rec.log("world/robot/laser_v/scan", rr.Points3D(pts, colors=[_PILLAR]))
        m = _base_matrix(pose, z) @ self.vertical
        self._cloud.append(pts @ m[:3, :3].T + m[:3, 3])

    def _path(self, view, z: float) -> None:
        """The path since the chunk's first frame; every :data:`CHUNK` logged frames the
        chunk (with its live cloud) is left as it is and the next one starts here."""
        rr, rec = self.rr, self.rec
        chunk = (self.logged - 1) // CHUNK
        path = _on_plane(view.poses(self._chunk_start)[:, :2], z)
        rec.log(f"world/path/{chunk:04d}", rr.LineStrips3D([path], colors=[_PATH]))
        if self.logged % CHUNK == 0:
            self._flush_cloud(chunk)
            self._chunk_start = view.k

    def _flush_cloud(self, chunk: int) -> None:
        if self._cloud:
            points = np.vstack(self._cloud)
            entity = f"world/cloud_live/{chunk:04d}"
            self.rec.log(entity, self.rr.Points3D(points, radii=0.01))
            self._live.append(entity)
        self._cloud = []

    def _sightings(self, view) -> None:
        """Each line's farthest seen end points so far, from the sightings since the last
        logged frame placed by the poses of their frames (projected on the line as it is
        estimated when drawn)."""
        new = view.sightings(self._sighted)
        self._sighted += len(new)
        if not new:
            return
        first = min(k for k, _, _ in new)
        poses = view.poses(first)
        for k, lm_id, ext in new:
            sensor = compose(poses[k - first], self.mount)
            ends = compose(sensor, np.column_stack([ext, np.zeros(2)]))[:, :2]
            seen = self._ends.get(lm_id)
            self._ends[lm_id] = ends if seen is None else np.vstack([seen, ends])

    def _landmarks(self, landmarks: list[dict], segments: dict, z: float) -> None:
        """The landmark map: walls along ``segments`` (line id -> its stretches (s, 2, 2))
        with their bands, pillars with their ellipses, at height ``z``."""
        rr, rec = self.rr, self.rec
        walls, bands, pillars, ellipses = [], [], [], []
        for lm in landmarks:
            if lm["type"] == "point":
                xy = (lm["params"]["x"], lm["params"]["y"])
                pillars.append((*xy, z))
                ellipses.append(_ellipse(xy, np.asarray(lm["covariance"], dtype=float), z))
                continue
            segs = segments.get(int(lm["id"]))
            if segs is None or not len(segs):
                continue
            w, b = wall_drawing(lm, segs)
            walls += [_on_plane(s, z) for s in w]
            bands += [_on_plane(s, z) for s in b]
        rec.log("world/landmarks/walls", rr.LineStrips3D(walls, colors=[_WALL], radii=0.02))
        rec.log("world/landmarks/wall_bands", rr.LineStrips3D(bands, colors=[_SIGMA]))
        rec.log("world/landmarks/pillars", rr.Points3D(pillars, colors=[_PILLAR], radii=0.05))
        rec.log("world/landmarks/pillar_ellipses", rr.LineStrips3D(ellipses, colors=[_SIGMA]))
        rec.log("stats/landmarks", rr.Scalars(float(len(landmarks))))

    def _live_segments(self, landmarks: list[dict]) -> dict[int, np.ndarray]:
        """Each seen line's stretch (1, 2, 2) between its two farthest end points along the
        line as it is now estimated, projected on it; only those two are kept."""
        out = {}
        for lm in landmarks:
            pts = self._ends.get(int(lm["id"])) if lm["type"] == "line" else None
            if pts is None:
                continue
            rho, alpha = lm["params"]["rho"], lm["params"]["alpha"]
            n = np.array([math.cos(alpha), math.sin(alpha)])
            d = np.array([-n[1], n[0]])
            s = pts @ d
            ends = pts[[int(np.argmin(s)), int(np.argmax(s))]]
            self._ends[int(lm["id"])] = ends
            out[int(lm["id"])] = (rho * n + np.outer(ends @ d, d))[None]
        return out

    # ------------------------------------------------------------------ the run's end

    def products(self, slam, maps=None) -> None:
        """What the run made, at its last frame: the final poses and landmark map and,
        from the map stage (``maps``: :class:`pcslam.pipeline.MapProducts`), the cloud and
        the occupancy grid."""
        from pcslam.slam.result import landmark_geometry

        if not len(slam.stamps):
            return
        rr, rec = self.rr, self.rec
        self._time(len(slam.stamps) - 1, float(slam.stamps[-1]))
        z = float(slam.z[-1]) if len(slam.z) else 0.0
        rec.log("world/estimate", rr.LineStrips3D([_on_plane(slam.poses[:, :2], z)]))
        if maps is not None and maps.choice != "online":
            strip = _on_plane(maps.poses[:, :2], z)
            rec.log(f"world/estimate_{maps.choice}", rr.LineStrips3D([strip]))
        segments = {}
        for lm in slam.landmarks:
            if lm["type"] == "line":
                one = landmark_geometry(_with_landmarks(slam, [lm]), self.extrinsics, self.cfg)
                segments[int(lm["id"])] = one[0]
        self._landmarks(slam.landmarks, segments, z + self.height)
        if maps is None:
            return
        self._flush_cloud((self.logged - 1) // CHUNK)
        for entity in self._live:  # the registered cloud takes its place
            rec.log(entity, rr.Clear(recursive=False))
        cloud = maps.cloud.voxel_down(CLOUD_VOXEL) if len(maps.cloud) else maps.cloud
        rec.log("world/cloud", rr.Points3D(cloud.points, colors=_height_colours(cloud.points)))
        if maps.occupancy is not None:
            self._grid(maps.occupancy)

    def _grid(self, grid) -> None:
        """The occupancy grid as a textured quad on the floor, its cells as ``map.pgm``
        draws them (by the configured thresholds)."""
        from pcslam.io.results_bag import grid_cells

        h, w = grid.shape
        cells = grid_cells(grid, self.cfg).reshape(h, w)  # row 0: the lowest y
        shade = np.full((h, w), 128, dtype=np.uint8)
        shade[cells == 0] = 255
        shade[cells == 100] = 0
        image = np.repeat(shade[::-1, :, None], 3, axis=2)  # row 0 at the top: the highest y
        x0, y0, yaw = (float(v) for v in grid.origin)
        r = grid.resolution
        corners = np.array([[0.0, 0.0], [w * r, 0.0], [w * r, h * r], [0.0, h * r]])
        c, s = math.cos(yaw), math.sin(yaw)
        xy = corners @ np.array([[c, s], [-s, c]]) + (x0, y0)
        self.rec.log(
            "world/map",
            self.rr.Mesh3D(
                vertex_positions=_on_plane(xy, -0.01),
                triangle_indices=[[0, 1, 2], [0, 2, 3]],
                vertex_texcoords=[[0.0, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]],
                albedo_texture=image,
            ),
        )

    def close(self) -> None:
        """Send what is buffered and close the sinks (the ``.rrd`` gets its footer)."""
        try:
            self.rec.flush(timeout_sec=10.0)
        except RuntimeError as exc:  # a viewer that went away must not fail the run
            log.warning("the Rerun viewer (%s) did not take all of the view: %s", self.url, exc)
        self.rec.disconnect()


def _with_landmarks(slam, landmarks: list[dict]):
    import dataclasses

    return dataclasses.replace(slam, landmarks=landmarks)


def _height_colours(points: np.ndarray) -> np.ndarray:
    """(n, 3) uint8 — a colour per point by its height (viridis over the cloud's range)."""
    from matplotlib import colormaps

    if not len(points):
        return np.zeros((0, 3), dtype=np.uint8)
    z = points[:, 2]
    span = float(np.ptp(z)) or 1.0
    rgba = colormaps["viridis"]((z - z.min()) / span)
    return (255 * rgba[:, :3]).astype(np.uint8)
