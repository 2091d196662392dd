"""SLAM accuracy: trajectory and landmark-map error of the EKF-SLAM on simulated worlds.

For each world and seed (default parameters, the whole route): simulate, run SLAM and print
one markdown row — frames, ATE RMSE of SLAM and of dead reckoning and their ratio, the
mapped lines / points, the map error against the world's true walls and pillars (rho,
alpha and point RMSE of the matched landmarks), association merges (landmarks fed by two
different true walls, judged with the true poses; in brackets near merges, of parallel
surfaces too close for any sighting to tell apart), duplicates (a true wall mapped twice),
spurious landmarks and the SLAM speed in frames per wall second (simulation not counted),
then the ATE of the two after-the-run pose sets the mapping step can place the map with:
the second pass against the final map (``relocalise``) and the batch smoother
(``pcslam.ekf.smoother.smooth_run``).

    python scripts/bench/slam_accuracy.py [--worlds office random mine] [--seeds 0 1 2]
                                          [--jcbb] [--duration S]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _peers  # noqa: E402  (the benches' shared helpers, next to this file)
from _settings import association_sections  # noqa: E402  (the benches' --set, next to this file)

HEADER = (
    "| world | seed | assoc | frames | ATE slam m | ATE dead rec. m | ratio | lines | points "
    "| rho RMSE m | alpha RMSE deg | point RMSE m | merges (near) | duplicates | spurious "
    "| unassigned | SLAM frames/s | ATE relocalised m | ATE smoothed m |"
)


def bench_world(
    world_name: str, seed: int, associations: list[str], duration: float | None
) -> list[str]:
    """Simulate one world and seed, run SLAM per association, return markdown rows."""
    from pcslam.config import PcslamConfig, override
    from pcslam.simulate import simulate
    from pcslam.worlds import get_world

    base = override(
        PcslamConfig(),
        world={"name": world_name},
        simulate={"duration": duration},
        top={"seed": seed},
    )
    world = get_world(base.world, base.world_seed)
    run = simulate(world, base)
    return [_row(override(base, association_sections(a)), world, run) for a in associations]


def _row(cfg, world, run) -> str:
    from pcslam.ekf.smoother import smooth_run
    from pcslam.evaluation import ate, map_error, merged_landmarks
    from pcslam.pipeline import slam_frames, truth_features
    from pcslam.slam import mount_2d, relocalise

    t0 = time.perf_counter()
    res = slam_frames(cfg, run.frames, run.extrinsics)
    t_slam = time.perf_counter() - t0

    est = ate(res.truth, res.poses)["rmse"]
    dr = ate(res.truth, res.odometry)["rmse"]
    relocalised = ate(res.truth, relocalise(cfg, run.frames, run.extrinsics, res))["rmse"]
    smoothed = ate(res.truth, smooth_run(res).poses)["rmse"]
    true_lines, true_points = truth_features(world)
    me = map_error(res.landmarks, true_lines, true_points)
    # Rough rock (the mine) is off its nominal walls by up to its roughness.
    tol = 0.05 + float((world.source.get("params") or {}).get("roughness", 0.0))
    mount = mount_2d(run.extrinsics[cfg.lasers.horizontal.frame_id])
    mg = merged_landmarks(res.sightings, res.truth, mount, world.walls, world.pillars, line_tol=tol)
    ml, mp = me["lines"], me["points"]
    n_s = max(mg["lines"]["sightings"] + mg["points"]["sightings"], 1)
    unassigned = mg["lines"]["unassigned"] + mg["points"]["unassigned"]

    def f(v: float, d: int) -> str:
        return "–" if np.isnan(v) else f"{v:.{d}f}"

    cells = [
        world.name,
        str(cfg.seed),
        cfg.slam.association,
        str(len(run.frames)),
        f"{est:.3f}",
        f"{dr:.3f}",
        f"{est / dr:.3f}" if dr > 0 else "–",
        str(ml["estimated"]),
        str(mp["estimated"]),
        f(ml["rho_rmse_m"], 3),
        f(ml["alpha_rmse_deg"], 2),
        f(mp["rmse_m"], 3),
        f"{mg['merged']} ({mg['lines']['near_merged'] + mg['points']['near_merged']})",
        str(ml["duplicates"] + mp["duplicates"]),
        str(ml["spurious"] + mp["spurious"]),
        f"{unassigned} ({100 * unassigned / n_s:.1f} %)",
        f"{len(run.frames) / t_slam:.0f}",
        f"{relocalised:.4f}",
        f"{smoothed:.4f}",
    ]
    return "| " + " | ".join(cells) + " |"


def main() -> None:
    parser = _peers.parser(__doc__)
    parser.add_argument(
        "--worlds", nargs="+", default=["office", "random", "mine"], help="world names"
    )
    parser.add_argument(
        "--seeds", nargs="+", type=int, default=[0, 1, 2], help="seeds (default: 0 1 2)"
    )
    parser.add_argument(
        "--jcbb", action="store_true", help="also run joint-compatibility association"
    )
    parser.add_argument(
        "--duration", type=float, default=None, help="robot seconds (default: the route)"
    )
    args = parser.parse_args()

    assocs = ["nn", "jcbb"] if args.jcbb else ["nn"]
    print(HEADER)
    print("|" + "---|" * HEADER.count(" | ") + "---|")
    for world_name in args.worlds:
        for seed in args.seeds:
            for row in bench_world(world_name, seed, assocs, args.duration):
                print(row, flush=True)


if __name__ == "__main__":
    main()
