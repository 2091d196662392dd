"""``run(config) -> RunResult``: the named steps of a run, in order.

For now a run is: load the world, simulate the route, record the bag, and write the
summary, trajectories and a top-down picture. Later stages (slam, map, mesh, evaluate,
export, report) append their steps here.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pcslam import PcslamError
from pcslam.config import PcslamConfig, WorldConfig, save_config
from pcslam.datasets import open_dataset, write_bag
from pcslam.evaluation import ate, nees
from pcslam.geometry.lines import unique_lines
from pcslam.io.atomic import write_text
from pcslam.io.trajectory import write_tum
from pcslam.report.figures import plot_topdown, save_figure
from pcslam.simulate import SimulatedRun, simulate
from pcslam.slam import EkfSlam, SlamResult, landmark_geometry, save_slam
from pcslam.worlds import get_world

#: ``progress(step, done, total)``: a step name and how far it is.
Progress = Callable[[str, int, int], None]


@dataclass
class RunResult:
    """What a run produced: its folder, the files by role, and the summary figures."""

    out: Path
    files: dict[str, Path] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)


def simulate_world(cfg: PcslamConfig, progress: Progress | None = None) -> SimulatedRun:
    """Load the configured world and simulate its route."""
    world = get_world(cfg.world, cfg.world_seed)
    cb = None if progress is None else (lambda d, t: progress("simulate", d, t))
    return simulate(world, cfg, progress=cb)


def record(
    sim: SimulatedRun, cfg: PcslamConfig, bag: Path, progress: Progress | None = None
) -> Path:
    """Write a simulated run as a ROS 2 bag."""
    cb = None if progress is None else (lambda d: progress("record", d, len(sim.frames)))
    return write_bag(
        bag,
        sim.frames,
        extrinsics=sim.extrinsics,
        cfg=cfg.dataset,
        metadata=sim.metadata,
        total=len(sim.frames),
        progress=cb,
    )


def truth_features(world) -> tuple[np.ndarray, np.ndarray]:
    """A world's true landmarks: distinct wall lines ``(l, 2)`` and pillar centres ``(p, 2)``."""
    return unique_lines(world.walls), np.asarray(world.pillars, dtype=float).reshape(-1, 3)[:, :2]


def slam_frames(
    cfg: PcslamConfig,
    frames,
    extrinsics: dict,
    *,
    world=None,
    total: int | None = None,
    progress: Progress | None = None,
) -> SlamResult:
    """Run the EKF-SLAM stage on frames. ``world`` only feeds ``association: known``."""
    lines = points = None
    if cfg.slam.association == "known":
        if world is None:
            raise PcslamError(
                "slam.association 'known' needs the simulated world the dataset came from."
            )
        lines, points = truth_features(world)
    slam = EkfSlam.from_config(cfg, extrinsics, truth_lines=lines, truth_points=points)
    cb = None if progress is None else (lambda d, t: progress("slam", d, t))
    return slam.run(frames, total=total, progress=cb)


def slam_summary(result: SlamResult) -> dict[str, Any]:
    """Figures of a SLAM result for the command line (ATE when there is ground truth)."""
    summary: dict[str, Any] = {
        "frames": int(result.stamps.size),
        "landmarks": len(result.landmarks),
        "lines": sum(lm["type"] == "line" for lm in result.landmarks),
        "points": sum(lm["type"] == "point" for lm in result.landmarks),
        "events": len(result.events),
    }
    if result.truth is not None:
        est = ate(result.truth, result.poses)
        dr = ate(result.truth, result.odometry)
        summary["ate_rmse_m"] = round(est["rmse"], 4)
        summary["ate_dead_reckoning_m"] = round(dr["rmse"], 4)
        summary["mean_nees"] = round(float(nees(result.truth, result.poses, result.covs).mean()), 2)
    return summary


def run_slam(cfg: PcslamConfig, dataset: str | Path, out: str | Path, progress=None):
    """``pcslam slam``: open a dataset, run SLAM, write the results into ``out``."""
    ds = open_dataset(dataset, cfg.dataset)
    world = None
    if cfg.slam.association == "known":
        meta = ds.info.metadata or {}
        name = (meta.get("world") or {}).get("name")
        if name is None:
            raise PcslamError(
                f"{dataset}: no world recorded with this dataset, so 'known' association "
                "cannot look up the true landmarks; use --association nn or jcbb."
            )
        wseed = (meta.get("world") or {}).get("seed", cfg.world_seed)
        world = get_world(WorldConfig(name=name), wseed if wseed is not None else 0)
    result = slam_frames(
        cfg, ds.frames(), ds.info.extrinsics, world=world, total=ds.info.n_scans, progress=progress
    )
    files = save_slam(result, out, cfg)
    result.summary = slam_summary(result)
    return result, files


def run(cfg: PcslamConfig, out: str | Path, progress: Progress | None = None) -> RunResult:
    """Run the pipeline into the folder ``out``.

    Returns
    -------
    RunResult — ``files`` has keys config, bag, ground_truth, odometry, trajectory,
    kitti, landmarks, log, events, summary, topdown.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    result = RunResult(out=out)
    result.files["config"] = save_config(cfg, out / "config.yaml")

    sim = simulate_world(cfg, progress)
    result.files["bag"] = record(sim, cfg, out / "run.mcap", progress)
    traj, odo = sim.trajectory, sim.odometry
    n = len(sim.frames)
    result.files["ground_truth"] = write_tum(
        out / "ground_truth.tum", sim.stamps, traj.poses[:n], sim.base_z[:n]
    )
    result.files["odometry"] = write_tum(
        out / "odometry.tum", sim.stamps, odo.poses[:n], sim.base_z[:n]
    )

    # SLAM reads the recorded bag, exactly as it would a real robot's.
    ds = open_dataset(result.files["bag"], cfg.dataset)
    slam = slam_frames(
        cfg,
        ds.frames(),
        ds.info.extrinsics,
        world=sim.world,
        total=ds.info.n_scans,
        progress=progress,
    )
    result.files.update(save_slam(slam, out, cfg))
    segs, pts = landmark_geometry(slam, ds.info.extrinsics, cfg)
    fig = plot_topdown(
        sim.world,
        height=cfg.lasers.horizontal.xyz[2],
        paths={
            "ground truth": traj.poses[:, :2],
            "wheel odometry": odo.poses[:, :2],
            "EKF-SLAM": slam.poses[:, :2],
        },
        landmark_lines=segs,
        landmark_points=pts,
    )
    result.files["topdown"] = save_figure(fig, out / "figures" / "topdown.png")
    result.summary = sim.summary()
    result.summary.update(slam_summary(slam))
    result.summary["files"] = {k: str(v.relative_to(out)) for k, v in result.files.items()}
    result.files["summary"] = write_text(
        out / "summary.json", json.dumps(result.summary, indent=2) + "\n"
    )
    return result
