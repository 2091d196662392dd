"""Simulation speed: simulated seconds per wall second on the default office route.

Prints one table: the world, robot time and distance, wall time of each stage (drive +
sensors, bag writing) and the real-time factors. The Open3D import and the world load are
timed separately and left out of the factor (they are paid once per process).

    python scripts/bench/simulate.py [--world office] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="office", help="world name (default: office)")
    parser.add_argument("--repeat", type=int, default=3, help="runs; the best is reported")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    t0 = time.perf_counter()
    from pcslam._open3d import open3d

    open3d()
    t_import = time.perf_counter() - t0

    from pcslam.config import PcslamConfig, override
    from pcslam.datasets import write_bag
    from pcslam.simulate import simulate
    from pcslam.worlds import get_world
    from pcslam.worlds.raycast import RayCaster

    cfg = override(PcslamConfig(), world={"name": args.world}, top={"seed": args.seed})
    t0 = time.perf_counter()
    world = get_world(cfg.world, cfg.world_seed)
    t_world = time.perf_counter() - t0

    best_sim = best_bag = float("inf")
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        run = simulate(world, cfg)
        best_sim = min(best_sim, time.perf_counter() - t0)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            write_bag(
                Path(tmp) / "run.mcap",
                run.frames,
                extrinsics=run.extrinsics,
                cfg=cfg.dataset,
                metadata=run.metadata,
            )
            best_bag = min(best_bag, time.perf_counter() - t0)

    # Ray casting alone, on the very rays of the run's sweeps, to show the floor of the
    # simulator's cost.
    from pcslam.sensors.laser2d import Laser2D

    caster = RayCaster.from_mesh(world.mesh)
    t_cast = 0.0
    n_rays = 0
    for laser_cfg in (cfg.lasers.horizontal, cfg.lasers.vertical):
        laser = Laser2D.from_config(laser_cfg)
        for lo in range(0, run.trajectory.n_steps, 200):
            steps = list(range(lo, min(lo + 200, run.trajectory.n_steps)))
            rays = laser.rays(run.trajectory.sweep_poses(steps, laser.beam_offsets), 0.0)
            rays = rays.reshape(-1, 6)
            t0 = time.perf_counter()
            caster.cast_rays(rays)
            t_cast += time.perf_counter() - t0
            n_rays += len(rays)

    robot_s = run.trajectory.duration
    rows = [
        ("machine", f"{platform.machine()}, {os.cpu_count()} cores, {platform.python_version()}"),
        ("world", f"{world.name} ({len(world.mesh.faces)} faces)"),
        (
            "robot time",
            f"{robot_s:.1f} s, {run.trajectory.length():.1f} m, {len(run.frames)} frames",
        ),
        ("rays", f"{n_rays / 1e6:.2f} M (2 lasers x 1081 beams x 40 Hz)"),
        ("open3d import", f"{t_import:.2f} s (once per process)"),
        ("world load", f"{t_world:.2f} s"),
        ("simulate", f"{best_sim:.2f} s  -> {robot_s / best_sim:.0f}x real time"),
        ("cast_rays alone", f"{t_cast:.2f} s ({t_cast / n_rays * 1e9:.0f} ns/ray)"),
        ("write bag", f"{best_bag:.2f} s  -> {robot_s / best_bag:.0f}x real time"),
        (
            "simulate + write",
            f"{best_sim + best_bag:.2f} s  -> {robot_s / (best_sim + best_bag):.0f}x real time",
        ),
        ("cast-only bound", f"{robot_s / t_cast:.0f}x real time"),
    ]
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")


if __name__ == "__main__":
    main()
