"""Odometry input of the EKF-SLAM: wheels, scan matching, and the two fused, side by side.

Simulates each world once (the same frames for every mode), runs the SLAM with
``slam.odometry`` = wheels, icp and fused, and prints one markdown row per world and mode:
ATE RMSE (unaligned: the start pose is known) of the SLAM estimate and of dead reckoning,
the mean NEES of the pose (3 for a consistent filter), the mean weight the fused input
gave the scan increment per base axis — x (along the robot's travel: along a corridor
when driving one), y (across it) and theta — over all steps and over the steps driving
straight (|turn| < 0.1 deg per scan), how the weight along x splits (the share of steps
where it is above 0.1, its mean there and elsewhere: along a plain corridor it is
near 0, while an end wall is in range it is not), the scan matches rejected, and the
wall time.

    python scripts/bench/fusion.py [--worlds office corridor_loop] [--duration 90] [--seed 0]
                                   [--modes wheels icp fused]
                                   [--set experimental.scan_matching.cov_scale=1]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _settings import add_set_option, set_sections  # noqa: E402  (the benches' --set, next to this file)

HEADER = (
    "| world | s | mode | ATE RMSE m | DR ATE m | NEES | scan weight x / y / θ "
    "| straight: x / y / θ | x > 0.1: share, mean / mean else | rejected | wall s |"
)


def _mean(a: np.ndarray):
    """Mean over the first axis; nan (per column) when there are no rows."""
    return a.mean(axis=0) if len(a) else np.full(a.shape[1:], np.nan)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", nargs="+", default=["office", "corridor_loop"])
    ap.add_argument("--duration", type=float, default=None, help="robot s (default: route)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--modes", nargs="+", default=["wheels", "icp", "fused"])
    add_set_option(ap, "experimental.scan_matching.cov_scale=1")
    args = ap.parse_args()

    from pcslam.config import PcslamConfig, override
    from pcslam.evaluation import ate, nees
    from pcslam.geometry.se2 import relative
    from pcslam.pipeline import slam_frames
    from pcslam.simulate import simulate
    from pcslam.worlds import get_world

    extra = set_sections(args.set)
    print(f"seed {args.seed}, overrides {args.set or 'none'}\n")
    print(HEADER)
    print("|" + "---|" * (HEADER.count("|") - 1))
    for name in args.worlds:
        sections = {"world": {"name": name}}
        if args.duration:
            sections["simulate"] = {"duration": args.duration}
        base = override(PcslamConfig(), extra, top={"seed": args.seed}, **sections)
        run = simulate(get_world(base.world, base.world_seed), base)
        odo = np.array([f.odom.pose for f in run.frames])
        turn = np.abs([relative(a, b)[2] for a, b in zip(odo[:-1], odo[1:], strict=True)])
        straight = np.concatenate([[False], turn < np.radians(0.1)])
        secs = run.frames[-1].stamp - run.frames[0].stamp
        for mode in args.modes:
            cfg = override(base, slam={"odometry": mode})
            t0 = time.perf_counter()
            res = slam_frames(cfg, run.frames, run.extrinsics)
            wall = time.perf_counter() - t0
            w = res.log["scan_weight"]
            w_all = w[1:].mean(axis=0)
            w_st = _mean(w[straight])
            rejected = sum(e["kind"] == "icp" for e in res.events)
            wx = w[1:, 0]
            high = wx > 0.1
            split = f"{high.mean():.2f}, {_mean(wx[high]):.3f} / {_mean(wx[~high]):.3f}"
            print(
                f"| {name} | {secs:.0f} | {mode} | {ate(res.truth, res.poses)['rmse']:.4f} "
                f"| {ate(res.truth, res.odometry)['rmse']:.4f} "
                f"| {np.mean(nees(res.truth, res.poses, res.covs)):.2f} "
                f"| {' / '.join(f'{v:.3f}' for v in w_all)} "
                f"| {' / '.join(f'{v:.3f}' for v in w_st)} | {split} | {rejected} "
                f"| {wall:.0f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
