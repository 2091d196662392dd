"""Peer runners shared by the accuracy and throughput benches: one world/seed simulated and
recorded once, and each method run on the same frames read back from that bag.

Methods (each returns a :class:`Track` of planar base poses, one per frame):

- ``dead reckoning``: the wheel odometry of the bag, from the true start pose.
- ``KISS-ICP``: ``kiss_icp.kiss_icp.KissICP.register_frame`` — KISS-ICP's own pipeline
  (its deskewing, voxelisation, adaptive threshold, constant-velocity guess) on the
  horizontal scans as 3D points with z = 0 in the laser frame and per-beam time stamps.
- ``KISS-SLAM``: ``kiss_slam.slam.KissSLAM.process_scan`` (KISS-ICP + MapClosures loop
  closure + pose graph) on the same points, then its ``fine_grained_optimization``.
- ``pcslam wheels`` / ``pcslam fused``: :func:`pcslam.pipeline.slam_frames` with
  ``slam.odometry`` set.

KISS-ICP's poses are the laser's, in its own frame (identity at the first scan), and
refer to the *last* beam of each sweep (its deskewing moves every point there). They are
put in the world by the laser mount and the true pose at that first scan's last beam, and
scored against the ground truth interpolated at each scan's last-beam time. The only
information given to every method is the same: the known start pose.
"""

from __future__ import annotations

import contextlib
import io
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: KISS-ICP for a 30 m, 0.25 deg, 40 Hz planar scanner (the rest is KISS-ICP's default,
#: adaptive threshold and deskewing included): max range 30 m, min range 0.1 m, voxel
#: 0.05 m (its max_range / 100 = 0.3 m drifts 0.9 m in the office's first minute) and one
#: point per voxel (its 20 stacks a wall's points in a thin strip of each voxel; 1 halved
#: the drift again). Chosen by the best ATE of a 13-setting sweep on the first 60 s of
#: office and mine, seed 0 — the peer's best, tuned on the evaluation data itself.
#: ``max_num_threads=1``: repeatable runs and the same budget as pcslam's adapter.
KISS_ICP_SETTINGS = {
    "data": {"max_range": 30.0, "min_range": 0.1, "deskew": True},
    "mapping": {"voxel_size": 0.05, "max_points_per_voxel": 1},
    "registration": {"max_num_threads": 1},
}

#: KISS-SLAM on top of the same odometry, scaled for rooms instead of city blocks: a new
#: local map every 10 m (default 100 m: the office route is 124 m), local-map voxels and
#: MapClosures density maps at 0.1 m (default 0.5 m: a 2 m corridor would be 4 cells).
KISS_SLAM_SETTINGS = {
    "local_mapper": {"voxel_size": 0.1, "splitting_distance": 10.0},
    "loop_closer": {"detector": {"density_map_resolution": 0.1}},
}

METHODS = ("dead reckoning", "KISS-ICP", "KISS-SLAM", "pcslam wheels", "pcslam fused")
#: On request only: KISS-ICP out of the box for a 30 m sensor (voxel = max_range / 100,
#: 20 points per voxel), to show what the settings above are worth.
EXTRA_METHODS = ("KISS-ICP defaults",)
KISS_ICP_DEFAULTS = {"data": {"max_range": 30.0}, "registration": {"max_num_threads": 1}}


@dataclass
class Track:
    """One method's trajectory on a run.

    poses : (k, 3) base poses in the world; reference : (k, 3) ground truth at the times
    those poses refer to; wall_s : processing time (s); note : why it failed, if it did.
    """

    poses: np.ndarray | None
    reference: np.ndarray | None
    wall_s: float = float("nan")
    note: str = ""
    extra: dict = field(default_factory=dict)


@dataclass
class Recording:
    """A world/seed simulated once, recorded once, and its frames read back from the bag."""

    cfg: object
    world: object
    frames: list
    extrinsics: dict
    mount: np.ndarray
    bag: Path

    @property
    def truth(self) -> np.ndarray:
        return np.array([f.truth.pose for f in self.frames], dtype=float)

    @property
    def stamps(self) -> np.ndarray:
        return np.array([f.stamp for f in self.frames], dtype=float)

    @property
    def robot_seconds(self) -> float:
        f = self.frames
        return float(f[-1].stamp - f[0].stamp + f[-1].scan_h.scan_time)


def log(msg: str) -> None:
    """A progress line on stderr (stdout carries only the tables)."""
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def record_run(
    world_name: str, seed: int, duration: float | None, folder: Path, vertical: bool = True
) -> Recording:
    """Simulate ``world_name`` with ``seed`` (default config), write the bag, read it back."""
    from pcslam.config import PcslamConfig, override
    from pcslam.datasets import open_dataset
    from pcslam.pipeline import record, simulate_world
    from pcslam.slam import mount_2d

    cfg = override(
        PcslamConfig(),
        world={"name": world_name},
        simulate={"duration": duration, "vertical": vertical},
        top={"seed": seed},
    )
    sim = simulate_world(cfg)
    bag = record(sim, cfg, Path(folder) / f"{world_name}_{seed}.mcap")
    ds = open_dataset(bag, cfg.dataset)
    frames = list(ds.frames())
    fid = cfg.lasers.horizontal.frame_id
    return Recording(
        cfg=cfg,
        world=sim.world,
        frames=frames,
        extrinsics=ds.info.extrinsics,
        mount=mount_2d(ds.info.extrinsics[fid], fid),
        bag=bag,
    )


# ------------------------------------------------------------------------- helpers


def laser_points(scan) -> tuple[np.ndarray, np.ndarray]:
    """Valid echoes as (n, 3) points, z = 0, in the laser frame, and each beam's time
    since the stamp (s): what a LaserScan driver hands a 3D odometry. A scan without beam
    timing (``time_increment`` 0, as a CARMEN log's) gets no times, which KISS-ICP takes
    as "do not deskew" (equal times would divide by zero in its deskewing and abort)."""
    ok = scan.valid
    r = scan.ranges[ok].astype(np.float64)
    a = scan.angles[ok]
    pts = np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(r.size)])
    if scan.time_increment == 0:
        return pts, np.zeros(0)
    return pts, scan.time_increment * np.flatnonzero(ok).astype(np.float64)


def _last_beam_times(frames) -> np.ndarray:
    out = np.empty(len(frames))
    for i, f in enumerate(frames):
        idx = np.flatnonzero(f.scan_h.valid)
        out[i] = f.stamp + (f.scan_h.time_increment * idx[-1] if idx.size else 0.0)
    return out


def truth_at(frames, times: np.ndarray) -> np.ndarray:
    """Ground truth linearly interpolated (heading unwrapped) at ``times`` (s)."""
    stamps = np.array([f.stamp for f in frames])
    truth = np.array([f.truth.pose for f in frames], dtype=float)
    th = np.unwrap(truth[:, 2])
    out = np.column_stack([np.interp(times, stamps, truth[:, i]) for i in (0, 1)])
    yaw = np.interp(times, stamps, th)
    return np.column_stack([out, np.arctan2(np.sin(yaw), np.cos(yaw))])


def _planar(m: np.ndarray) -> np.ndarray:
    return np.array([m[0, 3], m[1, 3], math.atan2(m[1, 0], m[0, 0])])


def laser_track_to_base(laser: list, mount: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Base poses in the world from laser poses (4x4, first = identity) in the odometry's
    own frame, given the true base pose ``start`` at the first of them."""
    from pcslam.geometry.se2 import compose, inverse

    planar = np.array([_planar(m) for m in laser])
    world_laser = compose(compose(start, mount), planar)
    return compose(world_laser, inverse(mount))


# ------------------------------------------------------------------------- methods


def kiss_icp_config(settings: dict | None = None):
    """KISS-ICP's own config object with ``settings`` (default :data:`KISS_ICP_SETTINGS`)
    applied, and its loader's rule for an unset voxel (max_range / 100)."""
    from kiss_icp.config import KISSConfig

    cfg = KISSConfig()
    for section, values in (KISS_ICP_SETTINGS if settings is None else settings).items():
        for key, val in values.items():
            setattr(getattr(cfg, section), key, val)
    if cfg.mapping.voxel_size is None:
        cfg.mapping.voxel_size = float(cfg.data.max_range / 100.0)
    return cfg


def prepare_scans(frames) -> list[tuple[np.ndarray, np.ndarray]]:
    """Every frame's horizontal scan as KISS-ICP input (points, per-beam times)."""
    return [laser_points(f.scan_h) for f in frames]


def run_dead_reckoning(rec: Recording) -> Track:
    from pcslam.geometry.se2 import compose, relative

    t0 = time.perf_counter()
    odom = np.array([f.odom.pose for f in rec.frames], dtype=float)
    truth = rec.truth
    poses = compose(truth[0], relative(odom[0], odom))
    return Track(poses, truth, time.perf_counter() - t0)


def kiss_icp_laser(scans, settings: dict | None = None) -> tuple[list[np.ndarray], float]:
    """KISS-ICP's laser poses (4x4, first = identity) over ``scans`` (:func:`prepare_scans`)
    and the wall seconds it took: ``register_frame`` on every scan, its own initial guess."""
    from kiss_icp.kiss_icp import KissICP

    t0 = time.perf_counter()
    kiss = KissICP(kiss_icp_config(settings))
    laser = []
    for pts, tau in scans:
        kiss.register_frame(pts, tau)
        laser.append(kiss.last_pose.copy())
    return laser, time.perf_counter() - t0


def run_kiss_icp(rec: Recording, scans=None, settings: dict | None = None) -> Track:
    """KISS-ICP alone (:func:`kiss_icp_laser`), scored at each sweep's last beam."""
    scans = prepare_scans(rec.frames) if scans is None else scans
    laser, wall = kiss_icp_laser(scans, settings)
    ref = truth_at(rec.frames, _last_beam_times(rec.frames))
    return Track(laser_track_to_base(laser, rec.mount, ref[0]), ref, wall)


def kiss_slam_config():
    """KISS-SLAM's config: the same odometry as :func:`kiss_icp_config` plus
    :data:`KISS_SLAM_SETTINGS`."""
    from kiss_slam.config import KissSLAMConfig

    cfg = KissSLAMConfig()
    icp = kiss_icp_config()
    cfg.odometry.preprocessing = icp.data  # KISS-SLAM's name for KISS-ICP's "data"
    cfg.odometry.mapping = icp.mapping
    cfg.odometry.registration = icp.registration
    cfg.odometry.adaptive_threshold = icp.adaptive_threshold
    for key, val in KISS_SLAM_SETTINGS["local_mapper"].items():
        setattr(cfg.local_mapper, key, val)
    for key, val in KISS_SLAM_SETTINGS["loop_closer"]["detector"].items():
        setattr(cfg.loop_closer.detector, key, val)
    return cfg


def run_kiss_slam(rec: Recording, scans=None) -> Track:
    """KISS-SLAM as its own pipeline runs it: ``process_scan`` per scan, then the closing
    node and ``fine_grained_optimization`` over every scan's pose."""
    from pcslam._open3d import open3d

    open3d()  # kiss_slam imports Open3D, which needs pcslam's libusb preload
    try:
        from kiss_slam.slam import KissSLAM
    except ImportError as exc:  # the bench extra
        return Track(None, None, note=f"kiss-slam not installed ({exc})")

    scans = prepare_scans(rec.frames) if scans is None else scans
    chatter = io.StringIO()  # KISS-SLAM prints its closures to stdout, g2o its iterations
    t0 = time.perf_counter()
    try:
        with _stdout_to_stderr(), contextlib.redirect_stdout(chatter):
            slam = KissSLAM(kiss_slam_config())
            for pts, tau in scans:
                slam.process_scan(pts, tau)
            slam.generate_new_node()
            slam.local_map_graph.erase_last_local_map()
            laser, _ = slam.fine_grained_optimization()
    except Exception as exc:  # a peer's failure is a result, not a crash of the bench
        return Track(None, None, time.perf_counter() - t0, note=f"{type(exc).__name__}: {exc}")
    wall = time.perf_counter() - t0
    text = chatter.getvalue()
    extra = {
        "closures_detected": text.count("Closure Detected"),
        "closures_accepted": len(slam.closures),
        "local_maps": len(list(slam.local_map_graph.local_maps())),
    }
    if len(laser) != len(rec.frames):
        return Track(
            None, None, wall, note=f"{len(laser)} poses for {len(rec.frames)} scans", extra=extra
        )
    ref = truth_at(rec.frames, _last_beam_times(rec.frames))
    return Track(laser_track_to_base(list(laser), rec.mount, ref[0]), ref, wall, extra=extra)


@contextlib.contextmanager
def _stdout_to_stderr():
    """Send what native code writes to file descriptor 1 to stderr (keeps tables clean)."""
    import os

    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def run_pcslam(rec: Recording, odometry: str) -> Track:
    """pcslam's EKF-SLAM with ``slam.odometry`` = ``odometry`` on the same frames."""
    from pcslam.config import override
    from pcslam.pipeline import slam_frames

    cfg = override(rec.cfg, slam={"odometry": odometry})
    t0 = time.perf_counter()
    res = slam_frames(cfg, rec.frames, rec.extrinsics, world=rec.world, total=len(rec.frames))
    wall = time.perf_counter() - t0
    extra = {}
    if "scan_weight" in res.log and odometry != "wheels":
        extra["mean_scan_weight"] = np.asarray(res.log["scan_weight"]).mean(axis=0).tolist()
    return Track(res.poses, res.truth, wall, extra=extra)


def run_method(name: str, rec: Recording, scans=None) -> Track:
    """Run one of :data:`METHODS` on a recording."""
    if name == "dead reckoning":
        return run_dead_reckoning(rec)
    if name == "KISS-ICP":
        return run_kiss_icp(rec, scans)
    if name == "KISS-ICP defaults":
        return run_kiss_icp(rec, scans, KISS_ICP_DEFAULTS)
    if name == "KISS-SLAM":
        return run_kiss_slam(rec, scans)
    if name.startswith("pcslam "):
        return run_pcslam(rec, name.split()[1])
    raise ValueError(f"unknown method {name!r}; one of {METHODS + EXTRA_METHODS}")


def score(track: Track) -> dict[str, float]:
    """ATE RMSE unaligned and SE(2)-aligned, RPE per 10 m (translation %), from
    :mod:`pcslam.evaluation`."""
    from pcslam.evaluation import ate, rpe

    nan = float("nan")
    if track.poses is None:
        return {"ate": nan, "ate_aligned": nan, "rpe10_pct": nan}
    return {
        "ate": ate(track.reference, track.poses)["rmse"],
        "ate_aligned": ate(track.reference, track.poses, align=True)["rmse"],
        "rpe10_pct": rpe(track.reference, track.poses, delta=10.0, unit="m")["drift_pct"],
    }


def commit() -> str:
    """Short HEAD commit, with ``+dirty(...)`` when pcslam/ has uncommitted edits."""
    import subprocess

    root = Path(__file__).resolve().parents[2]

    def git(*args: str) -> str:
        try:
            out = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True)
        except OSError:
            return ""
        return out.stdout.strip()

    head = git("rev-parse", "--short", "HEAD") or "unknown"
    if not git("status", "--porcelain", "--", "pcslam"):
        return head
    # Others edit the shared tree: name the uncommitted state of pcslam/ by its diff.
    import hashlib

    diff = git("diff", "HEAD", "--", "pcslam") + git(
        "ls-files", "--others", "--exclude-standard", "--", "pcslam"
    )
    return f"{head}+dirty(pcslam diff {hashlib.sha1(diff.encode()).hexdigest()[:8]})"


def machine() -> str:
    import os
    import platform

    return (
        f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
    )


def write_figures(path, doc: dict, load: float) -> None:
    """A bench's figures as JSON at ``path`` (atomically), with the commit, the machine
    and the load average they were measured at."""
    import json

    from pcslam.io.atomic import write_text

    doc = {**doc, "commit": commit(), "machine": machine(), "load_average": load}
    write_text(path, json.dumps(doc, indent=1) + "\n")
    log(f"figures written to {path}")


def parser(doc: str):
    """A bench's argument parser: its docstring's first line the description, the rest
    (the method and its examples) the epilog, as written."""
    import argparse

    lines = doc.splitlines()
    return argparse.ArgumentParser(
        description=lines[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n".join(lines[2:]),
    )


def child_json(script, args: list[str]) -> dict:
    """Run ``python script args`` in a process of its own (its peak memory its own) and
    return the JSON of the last line it prints."""
    import json
    import subprocess
    import sys

    cmd = [sys.executable, str(script), *args]
    out = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])
