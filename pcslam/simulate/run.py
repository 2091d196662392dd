"""Simulating a run: drive the route, fire both lasers, count the wheel ticks."""

from __future__ import annotations

import math
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import pcslam
from pcslam import ConfigError, WorldError
from pcslam.config import PcslamConfig
from pcslam.geometry.se2 import wrap_angle
from pcslam.sensors.laser2d import Laser2D
from pcslam.sensors.odometry import OdometryTrack, WheelOdometry
from pcslam.simulate.robot import PurePursuit, Trajectory
from pcslam.types import Frame, OdomSample, stamp_from_ns
from pcslam.worlds.raycast import RayCaster
from pcslam.worlds.world import World

#: Scans ray-cast per batch: large enough to amortise Open3D's call, small enough to
#: report progress often.
CHUNK = 200


@dataclass(frozen=True, eq=False)
class SimulatedRun:
    """Everything the simulator produced.

    Attributes
    ----------
    world : World
    trajectory : Trajectory — the true motion.
    stamps : (k,) float, s — frame (scan) time stamps.
    base_z : (k + 1,) float, m — floor contact height of the base at each step.
    odometry : OdometryTrack — wheel odometry at the step boundaries.
    frames : list of Frame — one per horizontal scan, with truth.
    extrinsics : dict frame id -> (4, 4) base_T_sensor.
    metadata : dict — world source, seed and config, to go with the recording.
    """

    world: World
    trajectory: Trajectory
    stamps: np.ndarray
    base_z: np.ndarray
    odometry: OdometryTrack
    frames: list[Frame]
    extrinsics: dict[str, np.ndarray]
    metadata: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """Plain figures for the command line and ``summary.json``."""
        end_err = self.odometry.poses[-1] - self.trajectory.poses[-1]
        n_h = sum(int(f.scan_h.valid.sum()) for f in self.frames)
        n_beams = sum(f.scan_h.ranges.size for f in self.frames)
        return {
            "world": self.world.name,
            "seed": self.metadata.get("seed"),
            "frames": len(self.frames),
            "duration_s": round(float(self.trajectory.duration), 3),
            "distance_m": round(self.trajectory.length(), 3),
            "route_finished": bool(self.trajectory.finished),
            "odometry_end_error_m": round(float(np.hypot(end_err[0], end_err[1])), 4),
            "odometry_end_heading_error_deg": round(math.degrees(wrap_angle(float(end_err[2]))), 3),
            "horizontal_valid_fraction": round(n_h / max(n_beams, 1), 4),
        }


def floor_heights(caster: RayCaster, poses: np.ndarray, z0: float) -> np.ndarray:
    """Height of the floor under each planar pose (terrain contact), m.

    Parameters
    ----------
    poses : (k, 3) float
    z0 : float, m — floor height at the start; rays start 1 m above it.
    """
    origins = np.column_stack([poses[:, 0], poses[:, 1], np.full(len(poses), z0 + 1.0)])
    down = np.tile([0.0, 0.0, -1.0], (len(poses), 1))
    t, _, _ = caster.cast(origins, down)
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise WorldError(
            f"the robot left the floor at ({poses[i, 0]:.2f}, {poses[i, 1]:.2f}) m: "
            "the route leaves the mesh; move the waypoints (world.route) inside the floor."
        )
    return z0 + 1.0 - t


def simulate(
    world: World,
    cfg: PcslamConfig,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> SimulatedRun:
    """Drive ``world``'s route and record both lasers and the wheel odometry.

    Parameters
    ----------
    world : World — validated world with start and route.
    cfg : PcslamConfig — robot, wheels, lasers, simulate sections and the seed.
    progress : callable ``(done, total)`` called as scans are cast.

    Returns
    -------
    SimulatedRun
    """
    lh_cfg, lv_cfg = cfg.lasers.horizontal, cfg.lasers.vertical
    if cfg.simulate.vertical and lv_cfg.rate_hz != lh_cfg.rate_hz:
        raise ConfigError(
            "lasers.vertical.rate_hz must equal lasers.horizontal.rate_hz: the simulator "
            "fires both scanners on the same clock."
        )
    if lh_cfg.frame_id == lv_cfg.frame_id:
        raise ConfigError("lasers.horizontal.frame_id and lasers.vertical.frame_id must differ.")
    rng_odom, rng_h, rng_v = np.random.default_rng(cfg.seed).spawn(3)
    dt_ns = round(1e9 / lh_cfg.rate_hz)
    dt = dt_ns / 1e9

    traj = PurePursuit(cfg.robot, cfg.experimental.robot).drive(
        world.start,
        world.route,
        dt=dt,
        laps=cfg.simulate.laps,
        duration=cfg.simulate.duration,
        max_duration=cfg.simulate.max_duration,
    )
    caster = RayCaster.from_mesh(world.mesh)
    base_z = floor_heights(caster, traj.poses, world.floor_z)

    wheels = WheelOdometry.from_config(cfg.robot, cfg.wheels)
    odo = wheels.simulate(traj.poses, rng_odom, dt)

    lasers = [(Laser2D.from_config(lh_cfg), rng_h)]
    if cfg.simulate.vertical:
        lasers.append((Laser2D.from_config(lv_cfg), rng_v))

    n = traj.n_steps  # one sweep starts at every step boundary but the last
    stamps = np.array([stamp_from_ns(k * dt_ns) for k in range(n)])
    ranges = _cast_sweeps(traj, caster, base_z, lasers, dt, progress)
    frames = [
        _frame(k, float(stamps[k]), [laser for laser, _ in lasers], ranges, odo, traj, base_z)
        for k in range(n)
    ]
    extrinsics = {laser.frame_id: laser.base_T_sensor.copy() for laser, _ in lasers}
    metadata = {
        "pcslam_version": pcslam.__version__,
        "world": {"name": world.name, **world.source},
        "seed": cfg.seed,
        "config": cfg.model_dump(mode="json"),
    }
    return SimulatedRun(
        world=world,
        trajectory=traj,
        stamps=stamps,
        base_z=base_z,
        odometry=odo,
        frames=frames,
        extrinsics=extrinsics,
        metadata=metadata,
    )


def _cast_sweeps(
    traj: Trajectory,
    caster: RayCaster,
    base_z: np.ndarray,
    lasers: list[tuple[Laser2D, np.random.Generator]],
    dt: float,
    progress: Callable[[int, int], None] | None,
) -> list[np.ndarray]:
    """Each laser's ranges, ``(steps, beams)``: one sweep from every step boundary but the
    last, cast in chunks on two threads."""
    n = traj.n_steps
    ranges = [np.empty((n, laser.n_beams), dtype=np.float32) for laser, _ in lasers]
    for laser, _ in lasers:
        if laser.beam_offsets[-1] >= dt:
            raise ConfigError(
                f"laser {laser.frame_id}: a sweep lasts longer than the time between sweeps; "
                "check its rate_hz, fov_deg and resolution_deg."
            )
    # Each chunk of sweeps draws its noise from its own child generator, so the result
    # is the same whatever order the worker threads finish in. Open3D releases the GIL
    # while casting, so one chunk's numpy work overlaps another's ray casting.
    chunks = [(lo, min(lo + CHUNK, n)) for lo in range(0, n, CHUNK)]
    chunk_rngs = [rng.spawn(len(chunks)) for _, rng in lasers]

    def sweep(i: int) -> int:
        lo, hi = chunks[i]
        cache: dict[bytes, np.ndarray] = {}
        for j, (laser, _) in enumerate(lasers):
            # Both scanners usually fire on the same beam clock: interpolate poses once.
            key = laser.beam_offsets.tobytes()
            if key not in cache:
                cache[key] = traj.sweep_poses(np.arange(lo, hi), laser.beam_offsets)
            r, _ = laser.measure(caster, cache[key], base_z[lo:hi], chunk_rngs[j][i])
            ranges[j][lo:hi] = r
        return hi

    with ThreadPoolExecutor(max_workers=2) as pool:
        done = 0
        for hi in pool.map(sweep, range(len(chunks))):
            done = max(done, hi)
            if progress is not None:
                progress(done, n)
    return ranges


def _frame(k, stamp, lasers, ranges, odo: OdometryTrack, traj: Trajectory, base_z) -> Frame:
    """Frame ``k``: its scans (horizontal, then vertical if cast), odometry and truth."""
    scans = [laser.make_scan(stamp, ranges[j][k]) for j, laser in enumerate(lasers)]
    return Frame(
        stamp=stamp,
        scan_h=scans[0],
        scan_v=scans[1] if len(scans) > 1 else None,
        odom=OdomSample(
            stamp=stamp,
            pose=odo.poses[k].copy(),
            covariance=odo.covariance[k].copy(),
            twist=odo.twist[k].copy(),
            z=float(base_z[k]),
        ),
        truth=OdomSample(
            stamp=stamp,
            pose=traj.poses[k].copy(),
            twist=traj.controls[max(k - 1, 0)].copy() if k else np.zeros(2),
            z=float(base_z[k]),
        ),
    )
