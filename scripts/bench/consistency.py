"""Filter consistency: average NEES of the robot pose over Monte-Carlo runs.

Each run simulates the route with its own seed (slip noise, laser noise, dropouts) and runs
the EKF-SLAM; the NEES of the pose, averaged over the runs at each step, is compared with
the two-sided 95 % chi-square band for 3 degrees of freedom and that many runs.

    python scripts/bench/consistency.py                       # 30 runs, office, nn and known
    python scripts/bench/consistency.py --runs 10 --duration 60 --association known
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--world", default="office")
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--duration", type=float, default=None, help="robot s (default: route)")
    parser.add_argument(
        "--association", nargs="+", default=["known", "nn"], choices=["known", "nn", "jcbb"]
    )
    parser.add_argument(
        "--save", default=None, help="write the averaged NEES curves to this .npz file"
    )
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="config overrides, e.g. slam.alpha_trans=0.05 wheels.track_error=0",
    )
    args = parser.parse_args()

    import yaml

    from pcslam.config import PcslamConfig, override
    from pcslam.evaluation import ate, nees, nees_fraction_inside
    from pcslam.pipeline import slam_frames
    from pcslam.simulate import simulate
    from pcslam.worlds import get_world

    sections: dict[str, dict] = {"world": {"name": args.world}}
    if args.duration:
        sections["simulate"] = {"duration": args.duration}
    for item in args.set:
        key, value = item.split("=", 1)
        sec, field = key.split(".", 1)
        sections.setdefault(sec, {})[field] = yaml.safe_load(value)
    base = override(PcslamConfig(), **sections)
    world = get_world(base.world, base.world_seed)
    print(f"world {world.name}, {args.runs} runs, overrides {args.set or 'none'}")
    curves = {}
    for assoc in args.association:
        cfg0 = override(base, slam={"association": assoc})
        runs, ates = [], []
        t0 = time.perf_counter()
        for seed in range(args.runs):
            cfg = override(cfg0, top={"seed": seed}, world={"seed": base.world_seed})
            sim = simulate(world, cfg)
            res = slam_frames(cfg, sim.frames, sim.extrinsics, world=world)
            runs.append(nees(res.truth, res.poses, res.covs))
            ates.append(ate(res.truth, res.poses)["rmse"])
        k = min(len(r) for r in runs)
        arr = np.array([r[:k] for r in runs])
        frac, (lo, hi) = nees_fraction_inside(arr, dof=3)
        avg = arr.mean(axis=0)
        curves[assoc] = avg
        # The first seconds start on the true pose with a tiny covariance: their NEES is
        # near zero by construction, so the share after 10 s is printed too.
        late = avg[400:]
        frac_late = float(np.mean((late >= lo) & (late <= hi))) if late.size else float("nan")
        print(
            f"{assoc:>6}: inside 95% band [{lo:.2f}, {hi:.2f}] for {100 * frac:.1f}% of "
            f"{k} steps; mean of avg NEES {avg.mean():.2f}, median {np.median(avg):.2f}; "
            f"below band {100 * np.mean(avg < lo):.1f}%, above {100 * np.mean(avg > hi):.1f}%; "
            f"ATE RMSE mean {np.mean(ates):.4f} m; after 10 s: {100 * frac_late:.1f}% inside; "
            f"{time.perf_counter() - t0:.0f} s"
        )
    if args.save:
        np.savez_compressed(args.save, **curves)


if __name__ == "__main__":
    main()
