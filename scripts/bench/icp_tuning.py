"""ICP odometry tuning: speed and drift of :class:`pcslam.odometry.IcpOdometry` per setting.

Simulates one run (default: office, 60 s, horizontal scanner only), then integrates the
scan-matching increments of each configuration from the true start pose and prints one
markdown row per configuration: ms per scan (mean and 95th percentile, ICP step only),
end / max / RMS position error against the ground truth, end error as a percentage of the
distance driven, end heading error, the mean NEES of single increments against the true
increments with their one-step covariance ``step_cov`` (3 for a consistent 3-DoF
covariance), the mean NEES of the error summed over 40 increments (1 s) against the
summed filter covariances ``cov`` (what ``cov_scale`` is set by: consecutive errors
cancel in part, so this is the rate at which the error really grows), and the fraction of
increments ok. The first row is the wheel odometry (dead reckoning) on the same run.

    python scripts/bench/icp_tuning.py [--world office] [--duration 60] [--seed 0]
                                       [--sweep voxel source points threshold guess deskew]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

HEADER = (
    "| setting | ms/scan | p95 ms | end err m | max err m | RMSE m | drift % | yaw end deg "
    "| NEES step | NEES 1 s | ok % |"
)
#: Increments per window of the summed-error NEES (1 s at 40 Hz).
WINDOW = 40

#: One-factor-at-a-time sweeps around the defaults.
SWEEPS = {
    "voxel": [{"voxel_size": v} for v in (0.05, 0.1, 0.2, 0.3, 0.5)],
    "source": [{"source_voxel_factor": f} for f in (0.5, 1.0, 1.5)],
    "points": [{"max_points_per_voxel": n} for n in (1, 3, 5, 20)],
    "threshold": [{"threshold": t} for t in (0.03, 0.1, 0.3, 0.5, 1.0)]
    + [{"threshold": None, "initial_threshold": 0.5, "min_motion_th": 0.01}, {"threshold": None}],
    "guess": [{"initial_guess": "constant_velocity"}, {"initial_guess": "wheels"}],
    "registration": [{"registration": r} for r in ("point_to_line", "point_to_point")],
    "neighbours": [{"normal_neighbours": n} for n in (4, 6, 12)]
    + [{"cov_neighbours": n} for n in (6, 12, 20, 40)],
    "deskew": [{"deskew": d} for d in ("stamp", "kiss", "off")],
    "combo": [
        {"threshold": 0.3, "initial_guess": "constant_velocity"},
        {"threshold": 0.3, "voxel_size": 0.2},
        {"threshold": 0.3, "max_points_per_voxel": 1},
        {"threshold": 0.3, "deskew": "off"},
    ],
    "kiss": [
        # KISS-ICP's own 3D defaults for a 30 m sensor: voxel = max_range / 100, source at
        # 1.5 voxels, 20 points per voxel, adaptive threshold from 2 m.
        {
            "voxel_size": 0.3,
            "source_voxel_factor": 1.5,
            "max_points_per_voxel": 20,
            "threshold": None,
            "initial_threshold": 2.0,
            "min_motion_th": 0.1,
            "deskew": "kiss",
            "initial_guess": "constant_velocity",
        }
    ],
}


def _row(name: str, ms: np.ndarray, path: np.ndarray, truth: np.ndarray, nees, nees_w, ok) -> str:
    from pcslam.geometry.se2 import wrap_angle

    dist = float(np.sum(np.hypot(*np.diff(truth[:, :2], axis=0).T)))
    err = np.hypot(*(path[:, :2] - truth[:, :2]).T)
    yaw = math.degrees(wrap_angle(float(path[-1, 2] - truth[-1, 2])))
    ms_s = f"{ms.mean():.2f} | {np.percentile(ms, 95):.2f}" if ms.size else "- | -"
    nees_s = f"{np.mean(nees):.1f}" if len(nees) else "-"
    nees_w_s = f"{np.mean(nees_w):.2f}" if len(nees_w) else "-"
    return (
        f"| {name} | {ms_s} | {err[-1]:.3f} | {err.max():.3f} | {np.sqrt(np.mean(err**2)):.3f} "
        f"| {100 * err[-1] / max(dist, 1e-9):.2f} | {yaw:.3f} | {nees_s} | {nees_w_s} "
        f"| {100 * ok:.1f} |"
    )


def run_icp(frames, mount, settings: dict):
    """Integrate the ICP increments of one configuration from the true start pose.

    Returns (ms per scan, path (k, 3), NEES per ok increment, NEES per 40-increment
    window of ok increments, ok fraction).
    """
    from pcslam.config import FeatureExtractionConfig, ScanMatchingConfig
    from pcslam.geometry.se2 import compose, relative, wrap_angle
    from pcslam.odometry import IcpOdometry

    cfg = ScanMatchingConfig(**settings)
    icp = IcpOdometry(cfg, mount=mount, range_sigma=FeatureExtractionConfig().range_sigma)
    pose = frames[0].truth.pose.copy()
    path, ms, nees, n_ok = [pose], [], [], 0
    errs, covs = [], []
    for i, f in enumerate(frames):
        wheel = relative(frames[i - 1].odom.pose, f.odom.pose) if i else None
        t0 = time.perf_counter()
        inc = icp.step(f.scan_h, wheel)
        if i:
            ms.append(1e3 * (time.perf_counter() - t0))
            pose = compose(pose, inc.delta)
            path.append(pose)
            n_ok += inc.ok
            if inc.ok:
                e = inc.delta - relative(frames[i - 1].truth.pose, f.truth.pose)
                e[2] = wrap_angle(e[2])
                step = inc.cov if inc.step_cov is None else inc.step_cov
                nees.append(float(e @ np.linalg.solve(step, e)))
                errs.append(e)
                covs.append(inc.cov)
    # Summed errors of consecutive increments (first order: small increments).
    nees_w = []
    for j in range(0, len(errs) - WINDOW + 1, WINDOW):
        e = np.sum(errs[j : j + WINDOW], axis=0)
        nees_w.append(float(e @ np.linalg.solve(np.sum(covs[j : j + WINDOW], axis=0), e)))
    return np.array(ms), np.array(path), nees, nees_w, n_ok / max(len(frames) - 1, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", default="office")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sweep", nargs="*", default=list(SWEEPS), choices=list(SWEEPS))
    args = ap.parse_args()

    from pcslam.config import PcslamConfig, override
    from pcslam.geometry.se2 import compose, relative
    from pcslam.simulate import simulate
    from pcslam.slam import mount_2d
    from pcslam.worlds import get_world

    cfg = override(
        PcslamConfig(),
        world={"name": args.world},
        simulate={"duration": args.duration, "vertical": False},
        top={"seed": args.seed},
    )
    run = simulate(get_world(cfg.world, cfg.world_seed), cfg)
    frames = run.frames
    mount = mount_2d(run.extrinsics[cfg.lasers.horizontal.frame_id])
    truth = np.array([f.truth.pose for f in frames])
    odom = np.array([f.odom.pose for f in frames])
    print(f"{args.world}, {args.duration:g} s, seed {args.seed}: {len(frames)} scans\n")
    print(HEADER)
    print("|" + "---|" * (HEADER.count("|") - 1))
    dead = compose(truth[0], relative(odom[0], odom))
    print(_row("wheels (dead reckoning)", np.array([]), dead, truth, [], [], 1))
    for sweep in args.sweep:
        for settings in SWEEPS[sweep]:
            name = f"{sweep}: " + ", ".join(f"{k}={v}" for k, v in settings.items())
            ms, path, nees, nees_w, ok = run_icp(frames, mount, settings)
            print(_row(name, ms, path, truth, nees, nees_w, ok), flush=True)


if __name__ == "__main__":
    main()
