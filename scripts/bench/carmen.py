"""Real-log benchmark: EKF-SLAM on a CARMEN log with corrupted odometry, against its reference.

Opens the log (default: the Freiburg 079 log of the shared data folder), corrupts its
odometry with the seeded drift of ``dataset.corrupt_*`` (default 2 % of distance, 1 deg/m,
wheel slip), runs SLAM once per odometry mode and prints a markdown table: frames, wall
seconds and scans per second of the SLAM loop, RPE over 1 m and 10 m windows (translation
RMSE and heading RMSE) and ATE after an SE(2) alignment, each also for the run smoothed
afterwards (``pcslam.ekf.smoother``, with the scans' loop closures when the config's
``experimental.loops.enabled``; its seconds include the SLAM's), all against the
log's FLASER poses (GMapping's corrected path: a reference, not ground truth), with the
corrupted odometry itself as the first row. With ``--occupancy``, the agreement of the
occupancy grids built from the estimated and from the reference poses is added (5 cm
cells, one-cell tolerance); with ``--aligned`` also after moving the smoothed path onto the
reference by SE(2) and by Sim(2) (a diagnostic of frame and scale; the target is unaligned);
with ``--sharpness`` also, for the reference and each smoothed path, the scale about its
first pose at which the grid its poses build is sharpest (fewest occupied cells): the
scale the scans themselves say the path has (1: the path is true to the scans' ranges).
``--corrupt-scale`` sets the drift's distance error (``dataset.corrupt.scale_error``),
to see how much of the wheels' scale error reaches the map.

    python scripts/bench/carmen.py [--log PATH] [--config FILE]
                                   [--modes wheels fused icp] [--scans N] [--seed 0]
                                   [--occupancy [--ceiling] [--aligned] [--sharpness]]
                                   [--corrupt-scale 0.02]
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np

FR079 = (
    Path(__file__).resolve().parents[3] / "shared" / "data" / "carmen" / "fr079-corrected.log.gz"
)

HEADER = (
    "| input | frames | s | scans/s | RPE 1 m | RPE 1 m deg | RPE 10 m | RPE 10 m deg "
    "| ATE aligned m | occupancy agreement |"
)


def figures(reference: np.ndarray, poses: np.ndarray) -> dict[str, float]:
    """RPE (1 m, 10 m) and aligned ATE of ``poses`` against ``reference`` (both (k, 3))."""
    from pcslam.evaluation.trajectory import ate, rpe

    out = {}
    for delta in (1.0, 10.0):
        r = rpe(reference, poses, delta=delta)
        out[f"rpe{delta:g}"] = r["rmse"]
        out[f"rot{delta:g}"] = r["rot_rmse_deg"]
    out["ate"] = ate(reference, poses, align=True)["rmse"]
    return out


def occupancy_agreement(frames, extrinsics, poses, ref_grid) -> float | None:
    """Share of the occupied cells of the grid from ``poses`` that have an occupied cell
    of ``ref_grid`` (the reference poses' grid, built once) within one cell
    (``pcslam.evaluation.maps.occupancy_agreement``); None without a reference grid
    (no ``--occupancy``)."""
    if ref_grid is None:
        return None
    from pcslam.evaluation.maps import occupancy_agreement as agree
    from pcslam.mapping.occupancy import build_occupancy

    est = build_occupancy(
        frames, poses, extrinsics, resolution=ref_grid.resolution, bounds=ref_grid.bounds
    )
    return float(agree(est, ref_grid))


def jittered(reference: np.ndarray, sigma_xy: float, sigma_deg: float, seed: int):
    """The reference path with smooth random errors: white noise averaged over 50 scans
    (about 12 s of the log) and scaled to ``sigma_xy`` (m) and ``sigma_deg`` per axis."""
    rng = np.random.default_rng(seed)
    kernel = np.ones(50) / np.sqrt(50)  # keeps unit variance
    noise = rng.normal(size=reference.shape)
    smooth = np.column_stack([np.convolve(noise[:, i], kernel, mode="same") for i in range(3)])
    return reference + smooth * np.array([sigma_xy, sigma_xy, np.radians(sigma_deg)])


SCALES = (0.99, 0.995, 1.0, 1.005, 1.01)


def sharpest_scale(frames, extrinsics, poses, cfg) -> tuple[float, list[int]]:
    """The scale about the first pose at which ``poses`` build the sharpest grid.

    Scaling a path about its start moves every scan by a share of its distance from the
    start but leaves the scans' own size alone, so a path true to the ranges the scans
    measure builds its sharpest map (fewest occupied cells) at scale 1; a path ``s``
    times too long builds it at about ``1 / s``. Returns the vertex of a parabola through
    the fewest count and its two neighbours among :data:`SCALES` (the end scale itself
    when the fewest is at an end: the sharpest then lies at or beyond it), and the counts.
    """
    from pcslam.mapping.occupancy import build_occupancy

    poses = np.asarray(poses, dtype=float)
    counts = []
    for s in SCALES:
        moved = poses.copy()
        moved[:, :2] = poses[0, :2] + s * (poses[:, :2] - poses[0, :2])
        grid = build_occupancy(frames, moved, extrinsics, resolution=cfg.mapping.grid_resolution)
        counts.append(int(grid.occupied().sum()))
    i = int(np.argmin(counts))
    if i in (0, len(SCALES) - 1):
        return SCALES[i], counts
    # b is the fewest of a, b, c, so the vertex lies within half a step of the middle.
    a, b, c = counts[i - 1 : i + 2]
    curve = a - 2 * b + c
    offset = 0.5 * (a - c) / curve if curve > 0 else 0.0
    return SCALES[i] + offset * (SCALES[i + 1] - SCALES[i]), counts


def sharpness_line(name: str, best: float, counts: list[int]) -> str:
    cells = ", ".join(f"x{s:g}: {n:,}" for s, n in zip(SCALES, counts, strict=True))
    at = {SCALES[0]: "<= ", SCALES[-1]: ">= "}.get(best, "")
    return f"  sharpest at x{at}{best:.4f} about the start: {name} (occupied cells {cells})"


def row(name: str, n: int, seconds: float | None, fig: dict, agree: float | None) -> str:
    speed = f"{n / seconds:.1f}" if seconds else "–"
    secs = f"{seconds:.0f}" if seconds else "–"
    occ = f"{100 * agree:.1f} %" if agree is not None else "–"
    return (
        f"| {name} | {n} | {secs} | {speed} | {fig['rpe1']:.3f} | {fig['rot1']:.2f} "
        f"| {fig['rpe10']:.3f} | {fig['rot10']:.2f} | {fig['ate']:.3f} | {occ} |"
    )


def main() -> None:
    from pcslam.config import load_config, override
    from pcslam.datasets import open_dataset
    from pcslam.evaluation.trajectory import align_poses
    from pcslam.mapping.occupancy import build_occupancy
    from pcslam.pipeline import slam_frames, smoothed_poses

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--log", type=Path, default=FR079)
    ap.add_argument("--config", type=Path, default=None, help="default: the defaults")
    ap.add_argument("--modes", nargs="+", default=["wheels", "fused", "icp"])
    ap.add_argument("--scans", type=int, default=None, help="first N scans (default: all)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--occupancy", action="store_true", help="also compare occupancy grids")
    ap.add_argument(
        "--ceiling",
        action="store_true",
        help="with --occupancy: also score the reference path with smooth errors of 3 cm / "
        "0.3 deg and 5 cm / 0.5 deg (what agreement a path that good gets)",
    )
    ap.add_argument(
        "--aligned",
        action="store_true",
        help="with --occupancy: also the smoothed paths' agreement after aligning them to "
        "the reference by SE(2) and by Sim(2) (a diagnostic; the target is unaligned)",
    )
    ap.add_argument(
        "--sharpness",
        action="store_true",
        help="with --occupancy: also the scale about the start at which the reference's "
        "and each smoothed path's grid is sharpest (1: the path is true to the scans)",
    )
    ap.add_argument(
        "--corrupt-scale",
        type=float,
        default=None,
        help="the drift's distance error, e.g. 0.02 (2 %% long; default: the config's)",
    )
    args = ap.parse_args()

    drift = {"enabled": True}
    if args.corrupt_scale is not None:
        drift["scale_error"] = args.corrupt_scale
    cfg = override(load_config(args.config), dataset={"corrupt": drift}, top={"seed": args.seed})
    ds = open_dataset(args.log, cfg.dataset, seed=cfg.seed)
    n = args.scans or ds.info.n_scans
    _, reference = ds.reference()
    reference = reference[:n]
    _, odometry, _ = ds.odometry()
    print(f"{args.log.name}: {n} scans, config {args.config}, seed {cfg.seed}, drift "
          f"{ds.info.metadata['corrupt_odometry']}")  # fmt: skip
    print(HEADER)
    print("|" + "---|" * (HEADER.count("|") - 1))
    frames = list(itertools.islice(ds.frames(), n)) if args.occupancy else None
    ext = ds.info.extrinsics
    # The reference poses' grid, once: every agreement below is scored against it.
    ref_grid = (
        build_occupancy(frames, reference, ext, resolution=cfg.mapping.grid_resolution)
        if args.occupancy
        else None
    )
    odo_agree = occupancy_agreement(frames, ext, odometry[:n], ref_grid)
    print(row("corrupted odometry", n, None, figures(reference, odometry[:n]), odo_agree))
    notes = []
    if args.occupancy and args.sharpness:
        notes.append(sharpness_line("reference", *sharpest_scale(frames, ext, reference, cfg)))
    if args.occupancy and args.ceiling:
        for sxy, sdeg in ((0.03, 0.3), (0.05, 0.5)):
            poses = jittered(reference, sxy, sdeg, cfg.seed)
            agree = occupancy_agreement(frames, ext, poses, ref_grid)
            name = f"reference + smooth errors {100 * sxy:.0f} cm / {sdeg} deg"
            print(row(name, n, None, figures(reference, poses), agree), flush=True)
    for mode in args.modes:
        mcfg = override(cfg, slam={"odometry": mode})
        t0 = time.perf_counter()
        res = slam_frames(mcfg, itertools.islice(ds.frames(), n), ext, total=n)
        seconds = time.perf_counter() - t0
        agree = occupancy_agreement(frames, ext, res.poses, ref_grid)
        fig = figures(reference, res.poses)
        print(row(f"pcslam ({mode})", len(res.poses), seconds, fig, agree), flush=True)
        # The batch smoother over the same run (its inputs and associations, and the
        # scans' loop closures when experimental.loops.enabled): the poses the mapping step places
        # the scans with under mapping.poses: smoothed.
        t0 = time.perf_counter()
        listed = frames if frames is not None else list(itertools.islice(ds.frames(), n))
        smoothed = smoothed_poses(mcfg, listed, ext, res)
        s_seconds = seconds + time.perf_counter() - t0
        agree = occupancy_agreement(frames, ext, smoothed, ref_grid)
        fig = figures(reference, smoothed)
        label = "smoothed + loops" if mcfg.experimental.loops.enabled else "smoothed"
        print(row(f"pcslam ({mode}) {label}", len(smoothed), s_seconds, fig, agree), flush=True)
        if args.occupancy and args.aligned:
            for with_scale, name in ((False, "SE(2)"), (True, "Sim(2)")):
                moved, scale = align_poses(smoothed, reference, with_scale=with_scale)
                agree = occupancy_agreement(frames, ext, moved, ref_grid)
                tag = f"{label}, {name}-aligned" + (f" (x{scale:.4f})" if with_scale else "")
                fig = figures(reference, moved)
                print(row(f"pcslam ({mode}) {tag}", len(moved), None, fig, agree), flush=True)
        if args.occupancy and args.sharpness:
            best, counts = sharpest_scale(frames, ext, smoothed, mcfg)
            notes.append(sharpness_line(f"pcslam ({mode}) {label}", best, counts))
    for line in notes:
        print(line)


if __name__ == "__main__":
    main()
