"""The scan matcher's noise-made drift: its path on noisy scans against noise-free ones.

Each seed simulates a run twice, with the horizontal laser's range noise and without it
(the wheels, the dropouts and everything else the same: each sensor draws from its own
generator), integrates :class:`pcslam.odometry.IcpOdometry`'s increments from the true
start on both, and takes the difference of the two paths' errors against the truth. What
is left is the error the range noise alone makes. Its mean over seeds is a bias: the same
scene turns the scan matcher the same way in every run, and a filter that takes the scan
matcher's pose in the first seconds, while its own map is young, builds that turn into
every wall it maps then (README, Consistency).

Prints, at a few times, the mean over seeds of the heading and of the position error
along and across the true track, with its standard error, then the heading's mean over
the whole window.

    python scripts/bench/icp_noise_bias.py [--world office] [--duration 10] [--seeds 20]
                                           [--jobs 2]
                                           [--set experimental.scan_matching.source_means=true]

Example: ``--set experimental.scan_matching.registration=point_to_point`` compares the
point-to-point registration, ``--set experimental.scan_matching.normal_neighbours=12``
wider line fits.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _settings import add_set_option, set_sections  # noqa: E402  (the benches' --set, next to this file)

#: Times (s from the start) at which the mean errors are printed.
TIMES = (0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 7.5, 10.0, 15.0, 20.0, 30.0, 60.0)


def _errors(sections: dict, duration: float, seed: int) -> np.ndarray:
    """(2, k, 4): time (s), along, across (m) and heading (rad) error of the scan
    matcher's path against the truth, on noisy scans [0] and noise-free ones [1]."""
    from pcslam.config import PcslamConfig, override
    from pcslam.evaluation import track_errors
    from pcslam.geometry.se2 import compose, relative
    from pcslam.odometry import IcpOdometry
    from pcslam.simulate import simulate
    from pcslam.slam import mount_2d
    from pcslam.worlds import get_world

    cfg = override(PcslamConfig(), sections)
    cfg = override(cfg, simulate={"duration": duration, "vertical": False}, top={"seed": seed})
    laser = cfg.lasers.horizontal.model_dump(mode="json")
    clean = override(
        cfg, lasers={"horizontal": dict(laser, noise_sigma=0.0, noise_sigma_per_m=0.0)}
    )
    world = get_world(cfg.world, cfg.world_seed)
    out = []
    for run_cfg in (cfg, clean):
        run = simulate(world, run_cfg)
        frames = run.frames
        mount = mount_2d(run.extrinsics[cfg.lasers.horizontal.frame_id])
        icp = IcpOdometry(
            cfg.experimental.scan_matching,
            mount=mount,
            range_sigma=cfg.experimental.features.range_sigma,
        )
        path = [frames[0].truth.pose.copy()]
        icp.step(frames[0].scan_h)
        for prev, f in zip(frames[:-1], frames[1:], strict=True):
            inc = icp.step(f.scan_h, relative(prev.odom.pose, f.odom.pose))
            path.append(compose(path[-1], inc.delta))
        truth = np.array([f.truth.pose for f in frames])
        stamps = np.array([f.stamp - frames[0].stamp for f in frames])
        out.append(np.column_stack([stamps, track_errors(truth, np.array(path))]))
    k = min(len(o) for o in out)
    return np.stack([o[:k] for o in out])


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        epilog="example: python scripts/bench/icp_noise_bias.py --duration 10 --seeds 20",
    )
    ap.add_argument("--world", default="office", help="a bundled world or generator")
    ap.add_argument("--duration", type=float, default=10.0, help="robot s per run")
    ap.add_argument("--seeds", type=int, default=20, help="runs, seeds 0 .. N-1")
    ap.add_argument("--jobs", type=int, default=2, help="processes")
    add_set_option(
        ap,
        "experimental.scan_matching.source_means=true "
        "experimental.scan_matching.normal_neighbours=12",
    )
    args = ap.parse_args()

    from pcslam import ConfigError
    from pcslam.config import PcslamConfig, merge, override

    try:  # a bad override stops here, not in every worker
        sections = {"world": {"name": args.world}}
        merge(sections, set_sections(args.set))
        override(PcslamConfig(), sections)
    except ConfigError as exc:
        raise SystemExit(f"error: {exc}") from None

    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from tqdm import tqdm

    seeds = range(args.seeds)
    with ProcessPoolExecutor(max(args.jobs, 1), mp_context=mp.get_context("spawn")) as ex:
        work = ex.map(_errors, [sections] * len(seeds), [args.duration] * len(seeds), seeds)
        runs = list(tqdm(work, total=len(seeds), desc="runs", leave=False))
    k = min(r.shape[1] for r in runs)
    diff = np.stack([r[0, :k, 1:] - r[1, :k, 1:] for r in runs])  # seeds, k, 3
    t = runs[0][0, :k, 0]
    n = len(runs)
    print(
        f"{args.world}, {args.duration:g} s, {n} seeds, overrides {args.set or 'none'}: "
        "the scan matcher's error on noisy scans minus its error on noise-free ones "
        "(mean over seeds, standard error)\n"
    )
    print("| t s | along mm | across mm | heading urad |")
    print("|---|---|---|---|")
    for tt in TIMES:
        j = int(np.searchsorted(t, tt))
        if j >= k:
            break
        cells = []
        for axis, unit in ((0, 1e3), (1, 1e3), (2, 1e6)):
            x = diff[:, j, axis] * unit
            cells.append(f"{x.mean():+.2f} ± {x.std(ddof=1) / math.sqrt(n):.2f}")
        print(f"| {t[j]:.2f} | " + " | ".join(cells) + " |")
    window = t > 0.5
    h = diff[:, window, 2].mean(axis=1) * 1e6
    print(
        f"\nheading, mean over {t[window][0]:.1f}-{t[-1]:.1f} s: "
        f"{h.mean():+.1f} ± {h.std(ddof=1) / math.sqrt(n):.1f} urad"
    )


if __name__ == "__main__":
    main()
