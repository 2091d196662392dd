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

from pcslam.config import PcslamConfig, save_config
from pcslam.datasets import write_bag
from pcslam.io.atomic import write_text
from pcslam.io.trajectory import write_tum
from pcslam.report.figures import plot_topdown, save_figure
from pcslam.simulate import SimulatedRun, simulate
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


def run(cfg: PcslamConfig, out: str | Path, progress: Progress | None = None) -> RunResult:
    """Run the pipeline into the folder ``out``.

    Returns
    -------
    RunResult — ``files`` has keys config, bag, ground_truth, odometry, summary, topdown.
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
    fig = plot_topdown(
        sim.world,
        height=cfg.lasers.horizontal.xyz[2],
        paths={"ground truth": traj.poses[:, :2], "wheel odometry": odo.poses[:, :2]},
    )
    result.files["topdown"] = save_figure(fig, out / "figures" / "topdown.png")
    result.summary = sim.summary()
    result.summary["files"] = {k: str(v.relative_to(out)) for k, v in result.files.items()}
    result.files["summary"] = write_text(
        out / "summary.json", json.dumps(result.summary, indent=2) + "\n"
    )
    return result
