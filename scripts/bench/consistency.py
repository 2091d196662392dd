"""Filter consistency: average NEES of the robot pose over Monte-Carlo runs.

Each run simulates the route with its own seed (slip noise, laser noise, dropouts) and runs
the EKF-SLAM; the NEES of the pose, averaged over the runs at each step, is compared with
the two-sided 95 % chi-square band for 3 degrees of freedom and that many runs. The
position (2 DoF) and heading (1 DoF) parts are printed against their own bands too: they
tell which part of the covariance is off, and so do the position's two axes in the true
robot frame, along the track and across it (1 DoF each). Under them, each part's share
by where a step sits: the filter's own steps or the frames between them (wheels only),
driving straight, in slow turns or in turns, with the points of the whole share each of
them loses. Last, how much of the error along, across and in heading all the runs share
(:func:`pcslam.evaluation.common_share`): a bias of the measurements at a place.

    python scripts/bench/consistency.py                       # 30 runs, office, nn and known
    python scripts/bench/consistency.py --runs 10 --duration 60 --association known
    python scripts/bench/consistency.py --jobs 2              # two runs at a time
    python scripts/bench/consistency.py --scheduler tcp://10.0.0.5:8786   # on a Dask cluster
    python scripts/bench/consistency.py --runs 10 --first-seed 10   # seeds 10-19
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _settings import add_set_option, association_sections, set_sections  # noqa: E402  (the benches' --set, next to this file)

#: The parts of the pose whose NEES is printed: name -> state indices.
PARTS = {"pose": [0, 1, 2], "position": [0, 1], "heading": [2]}
#: The position's axes in the true robot frame (:func:`pcslam.evaluation.nees_track`).
TRACK = ("along", "across")
#: Degrees of freedom of every part printed.
DOF = {**{name: len(idx) for name, idx in PARTS.items()}, **{name: 1 for name in TRACK}}


def one_run(sections: dict, seed: int) -> tuple[dict[str, np.ndarray], float]:
    """Simulate and run SLAM for one seed: NEES per step of each of :data:`DOF`, ATE."""
    from pcslam.config import PcslamConfig, override
    from pcslam.evaluation import ate, nees, nees_track, track_errors
    from pcslam.pipeline import slam_frames
    from pcslam.simulate import simulate
    from pcslam.worlds import get_world

    base = override(PcslamConfig(), sections)
    world = get_world(base.world, base.world_seed)
    cfg = override(base, top={"seed": seed}, world={"seed": base.world_seed})
    sim = simulate(world, cfg)
    res = slam_frames(cfg, sim.frames, sim.extrinsics, world=world)
    out = {name: nees(res.truth, res.poses, res.covs, dims) for name, dims in PARTS.items()}
    out.update(zip(TRACK, nees_track(res.truth, res.poses, res.covs).T, strict=True))
    out["errors"] = track_errors(res.truth, res.poses)
    # Where the steps sit: the filter's own steps or the frames between them, and the
    # true turn rate (the breakdown printed under the bands).
    out["filter_step"] = np.asarray(res.log["filter_step"], dtype=bool)
    out["turn_rate"] = np.abs(np.gradient(np.unwrap(res.truth[:, 2]), res.stamps))
    return out, float(ate(res.truth, res.poses)["rmse"])


def _one(task: tuple[dict, int]) -> tuple[dict[str, np.ndarray], float]:
    """:func:`one_run` of one ``(sections, seed)``: a task as the Dask layer hands it."""
    return one_run(*task)


def _runs(sections: dict, runs: int, jobs: int, first: int = 0, scheduler: str | None = None):
    """:func:`one_run` for seeds ``first .. first + runs - 1``, yielded in seed order as
    they finish: ``jobs`` at a time on a local Dask cluster when ``jobs`` > 1, on the
    cluster of ``scheduler`` when given (:func:`pcslam.batch.map_tasks`), else here. A
    run's error ends the bench, as a run here would."""
    from pcslam.batch import ScriptTask, map_tasks

    tasks = [(sections, seed) for seed in range(first, first + runs)]
    here = jobs <= 1 and scheduler is None
    # On workers, this file's function, loaded by path (no module they could import).
    fn = _one if here else ScriptTask(__file__, "_one")
    for outcome in map_tasks(
        fn, tasks, scheduler=scheduler, workers=max(jobs, 1), ordered=True, label="consistency"
    ):
        if not outcome.ok:
            raise outcome.exception
        yield outcome.value


#: True turn rates (rad/s) that split the breakdown: straight, slow turns, turns.
TURN_CLASSES = {"straight": (0.0, 0.02), "slow turn": (0.02, 0.2), "turn": (0.2, np.inf)}


def _print_breakdown(assoc: str, name: str, results, k: int, band) -> None:
    """The share of part ``name`` (of :data:`DOF`) inside ``band`` by where a step sits
    (the filter's steps or the frames between them; straight, slow turns or turns, by the
    first run's true turn rate), and the points of the whole share each class loses."""
    lo, hi = band
    avg = np.stack([r[name][:k] for r, _ in results]).mean(axis=0)
    step, rate = results[0][0]["filter_step"][:k], results[0][0]["turn_rate"][:k]
    for turn, (a, b) in TURN_CLASSES.items():
        for where, at in (("steps", step), ("between", ~step)):
            sel = at & (rate >= a) & (rate < b)
            if not sel.any():
                continue
            x = avg[sel]
            inside = (x >= lo) & (x <= hi)
            print(
                f"{assoc:>6} {name}, {turn:>9}, {where:>7} ({100 * sel.mean():4.1f}% of steps): "
                f"inside {100 * inside.mean():5.1f}%, below {100 * np.mean(x < lo):4.1f}%, "
                f"above {100 * np.mean(x > hi):4.1f}%, mean {x.mean():.2f}; "
                f"{100 * (sel.mean() - np.mean(sel & ((avg >= lo) & (avg <= hi)))):.1f} points lost"
            )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--world", default="office")
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--duration", type=float, default=None, help="robot s (default: route)")
    parser.add_argument(
        "--association", nargs="+", default=["known", "nn"], choices=["known", "nn", "jcbb"]
    )
    parser.add_argument(
        "--jobs", type=int, default=1, help="runs at a time, in worker processes (default 1)"
    )
    parser.add_argument(
        "--scheduler",
        default=None,
        metavar="tcp://HOST:PORT",
        help="run on the Dask cluster of this scheduler instead of --jobs local processes "
        "(its workers need this checkout at the same path)",
    )
    parser.add_argument(
        "--first-seed",
        type=int,
        default=0,
        help="seed of the first run (default 0): another set of seeds tells a bias every "
        "run makes at a place from the chance mean of one set",
    )
    parser.add_argument(
        "--save", default=None, help="write the NEES curves (averaged and per run) to this .npz"
    )
    add_set_option(parser, "experimental.slam.motion.alpha_trans=0.05 wheels.track_error=0")
    args = parser.parse_args()

    from pcslam.config import merge
    from pcslam.evaluation import chi2_band, common_share

    sections: dict[str, dict] = {"world": {"name": args.world}}
    if args.duration:
        sections["simulate"] = {"duration": args.duration}
    merge(sections, set_sections(args.set))
    print(
        f"world {args.world}, {args.runs} runs from seed {args.first_seed}, "
        f"overrides {args.set or 'none'}"
    )
    curves = {}
    for assoc in args.association:
        run_sections = copy.deepcopy(sections)
        merge(run_sections, association_sections(assoc))
        t0 = time.perf_counter()
        results = []
        for nees_run, ate_run in _runs(
            run_sections, args.runs, args.jobs, args.first_seed, args.scheduler
        ):
            # A line per finished run: the whole route takes minutes a run.
            results.append((nees_run, ate_run))
            print(
                f"{assoc:>6} run {len(results)}/{args.runs}: mean pose NEES "
                f"{np.mean(nees_run['pose']):.2f}, ATE {ate_run:.4f} m, "
                f"{time.perf_counter() - t0:.0f} s",
                flush=True,
            )
        k = min(len(r["pose"]) for r, _ in results)
        ates = [a for _, a in results]
        for name, dof in DOF.items():
            per_run = np.stack([r[name][:k] for r, _ in results])
            avg = per_run.mean(axis=0)
            lo, hi = chi2_band(dof, args.runs)
            inside = (avg >= lo) & (avg <= hi)
            # The first seconds start on the true pose with a tiny covariance: their NEES
            # is near zero by construction, so the share after 10 s is printed too.
            late = inside[400:]
            line = (
                f"{assoc:>6} {name:>8} ({dof} DoF): inside 95% band [{lo:.2f}, {hi:.2f}] "
                f"for {100 * inside.mean():.1f}% of {k} steps (after 10 s "
                f"{100 * late.mean() if late.size else float('nan'):.1f}%); mean of avg NEES "
                f"{avg.mean():.2f}, median {np.median(avg):.2f}; below band "
                f"{100 * np.mean(avg < lo):.1f}%, above {100 * np.mean(avg > hi):.1f}%"
            )
            print(line)
            # Where along the route it is off: the average per tenth of the steps.
            tenths = " ".join(f"{c.mean():.1f}" for c in np.array_split(avg, 10))
            print(f"{assoc:>6} {name:>8} by tenth of the route: {tenths}")
            curves[assoc if name == "pose" else f"{assoc}_{name}"] = avg
            # Per run too: what a change of the covariances' scale would do is read off them.
            curves[f"{assoc}_{name}_runs"] = per_run
        for name, dof in DOF.items():
            _print_breakdown(assoc, name, results, k, chi2_band(dof, args.runs))
        # What the runs share: an error made at the same place in every run does not
        # average out over them, whatever the filter's noise is set to.
        errors = np.stack([r["errors"][:k] for r, _ in results])
        curves[f"{assoc}_errors"] = errors
        for j, (name, unit) in enumerate((("along", "mm"), ("across", "mm"), ("heading", "mrad"))):
            rms, common, share = common_share(errors[:, :, j])
            print(
                f"{assoc:>6} {name:>8} error: rms {1e3 * rms:.2f} {unit}, the runs' mean "
                f"{1e3 * common:.2f} {unit} rms: {100 * share:.0f} % of the mean square "
                f"(independent runs: {100 / args.runs:.0f} %)"
            )
        print(
            f"{assoc:>6}: ATE RMSE mean {np.mean(ates):.4f} m over {args.runs} runs; "
            f"{time.perf_counter() - t0:.0f} s"
        )
    if args.save:
        np.savez_compressed(args.save, **curves)


if __name__ == "__main__":
    main()
