"""The seed's survey: EKF-SLAM alone against the pose-graph back end, measured.

``slam.backend: ekf`` (the filter's own estimate) against ``slam.backend: graph`` (the
filter's keyframes in a GTSAM pose graph with loop closures, :mod:`pcslam.slam.backend`)
on a small set of the benchmark matrix's inputs (``scripts/bench/matrix.py``: its worlds,
its logs, its drift models and scores), and how the cost of each grows with route length
on the mine serpentines of ``scripts/bench/scaling.py``.

Every run is a process of its own (``--jobs 1``: one after the other), so its peak memory
(``ru_maxrss``) is its own: the input first (simulated, or a log read and its odometry
drifted at 2 %/1°/m by the built-in wheel model), then ``pcslam.pipeline.slam_frames``
with the default config, ``slam.workers: 1`` and the back end set. Per input and back
end, the mean over the seeds (min-max) of:

- ATE RMSE (worlds: unaligned, against the truth; logs: after an SE(2) alignment, against
  the corrected poses, a reference and not ground truth) and RPE over 10 m (translation
  RMSE), m;
- where there is truth (the worlds): the mean NEES (3 DoF: a consistent estimate's is
  about 3) and the share of frames inside its 95 % band; for the graph also the NEES of
  the same poses against the filter's covariances, which the run wrote before the graph
  had covariances of its own;
- the SLAM stage's CPU ms per frame, and memory: the peak resident set of the run's
  process and its growth during the SLAM stage (the peak less the peak once the input
  was in memory).

Then the route-length ladder (``--lengths``; none: no ladder): scaling.py's runs, each
back end: CPU ms per frame over the run and over its last tenth, peak RSS, landmarks and
keyframes.

examples:
    python scripts/bench/survey.py --seeds 0 --lengths 100 300 --no-vertical
    python scripts/bench/survey.py --inputs office office:60 mine --seeds 0 1 2 --lengths
    python scripts/bench/survey.py --json runs/bench/survey.json
    python scripts/bench/survey.py --tables runs/bench/survey.json   # print them again
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _peers  # noqa: E402  (the benches' shared helpers, next to this file)
import matrix  # noqa: E402  (the inputs, drift models and scores of the matrix)
import scaling  # noqa: E402  (the route-length ladder)

BACKENDS = ("ekf", "graph")
#: The inputs by default: ``NAME`` (the matrix's whole world or log) or ``NAME:N`` (a
#: world's first N robot seconds, a log's first N scans).
DEFAULT_INPUTS = (
    "office",
    "office:60",
    "mine",
    "corridor_loop",
    "cave_3way_20m",
    "fr101",
    "seattle",
)
#: The logs' drift: the matrix's first level, by its built-in wheel model.
LEVEL, MODEL = "2%/1°/m", "wheels"
#: The NEES band: 95 % of a chi-square with 3 degrees of freedom.
DOF, BAND = 3, 0.95


def parse_input(spec: str) -> tuple[str, float | None]:
    """``NAME`` or ``NAME:N`` -> (name, N or None), the name one of the matrix's."""
    name, _, limit = spec.partition(":")
    if name not in matrix.INPUTS:
        raise SystemExit(f"error: unknown input {name!r}; one of {' '.join(matrix.INPUTS)}")
    return name, float(limit) if limit else None


def nees_stats(truth: np.ndarray, poses: np.ndarray, covs: np.ndarray) -> dict[str, float]:
    """Mean NEES and the share of frames inside its 95 % band."""
    from pcslam.evaluation.consistency import nees, nees_fraction_inside

    e = nees(truth, poses, covs)
    inside, _ = nees_fraction_inside(e[None, :], DOF, BAND)
    return {"mean": float(e.mean()), "inside": inside}


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _world_frames(name: str, limit: float | None, seed: int, cfg, data: Path):
    """A world's frames (simulated, held in memory), its truth and extrinsics."""
    from pcslam.simulate import simulate

    entry = matrix.WORLDS[name]
    world = entry.build(data, cfg.world_seed)
    run = simulate(world, cfg)
    truth = np.array([f.truth.pose for f in run.frames], dtype=float)
    return run.frames, run.extrinsics, truth, world


def _log_frames(name: str, limit: float | None, seed: int, cfg, data: Path):
    """A log's frames, its odometry drifted as the matrix drifts it, and its reference."""
    from pcslam.datasets import open_dataset
    from pcslam.datasets.corrupt import corrupt_with

    raw = open_dataset(data / matrix.LOGS[name].needs(), cfg.dataset)
    ds = matrix.FirstScans(raw, int(limit)) if limit else raw
    drifted = corrupt_with(ds, matrix.drift_models(MODEL, **matrix.DRIFTS[LEVEL]), seed=seed)
    _, reference = drifted.reference()
    return list(drifted.frames()), drifted.info.extrinsics, reference, None


def run_one(job: dict) -> dict:
    """One input, back end and seed, in this process."""
    from pcslam.config import PcslamConfig, override
    from pcslam.evaluation import path_length
    from pcslam.pipeline import slam_frames

    name, limit, seed = job["input"], job["limit"], job["seed"]
    kind = matrix.INPUTS[name].kind
    sections = {"slam": {"workers": 1, "backend": job["backend"]}}
    if kind == "world":
        sections["simulate"] = {"duration": limit}
    cfg = override(PcslamConfig(), top={"seed": seed}, **sections)
    make = _world_frames if kind == "world" else _log_frames
    frames, extrinsics, reference, world = make(name, limit, seed, cfg, Path(job["data"]))
    rss_input = _rss_mb()
    c0 = time.process_time()
    res = slam_frames(cfg, frames, extrinsics, world=world, total=len(frames))
    cpu = time.process_time() - c0
    s = matrix.scores(reference, res.poses)
    out = {
        **job,
        "kind": kind,
        "frames": len(frames),
        "path_m": float(path_length(reference)[-1]),
        "ate": s["ate"] if kind == "world" else s["ate_aligned"],
        "rpe10": s["rpe10"],
        "ms_per_frame": 1e3 * cpu / len(frames),
        "rss_input_mb": rss_input,
        "peak_rss_mb": _rss_mb(),
        "nees": None,
        "nees_filter_covs": None,
    }
    if kind == "world":
        out["nees"] = nees_stats(reference, res.poses, res.covs)
        if "filter_covs" in res.log:
            out["nees_filter_covs"] = nees_stats(reference, res.poses, res.log["filter_covs"])
    return out


# --------------------------------------------------------------------------- tables


def _stats(values) -> dict[str, float] | None:
    v = [x for x in values if x is not None]
    if not v or not all(math.isfinite(x) for x in v):
        return None
    return {"mean": float(np.mean(v)), "min": float(min(v)), "max": float(max(v))}


def _nees_of(rs: list[dict], key: str, part: str) -> dict | None:
    return _stats([None if r[key] is None else r[key][part] for r in rs])


def aggregate(runs: list[dict]) -> list[dict]:
    """One row per (input, back end): the mean and spread over its seeds."""
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        groups.setdefault((r["spec"], r["backend"]), []).append(r)
    rows = []
    for (spec, backend), rs in groups.items():
        growth = [r["peak_rss_mb"] - r["rss_input_mb"] for r in rs]

        rows.append(
            {
                "input": spec,
                "backend": backend,
                "seeds": [r["seed"] for r in rs],
                **{k: _stats([r[k] for r in rs]) for k in ("frames", "path_m", "ate", "rpe10")},
                "ms_per_frame": _stats([r["ms_per_frame"] for r in rs]),
                "peak_rss_mb": _stats([r["peak_rss_mb"] for r in rs]),
                "slam_growth_mb": _stats(growth),
                "nees": _nees_of(rs, "nees", "mean"),
                "nees_inside": _nees_of(rs, "nees", "inside"),
                "nees_filter_covs": _nees_of(rs, "nees_filter_covs", "mean"),
                "nees_filter_covs_inside": _nees_of(rs, "nees_filter_covs", "inside"),
            }
        )
    return rows


def _pair(rows: dict, key: str, spec: str) -> str:
    """``ekf / graph``: each back end's mean over the seeds (– where it has none)."""
    out = []
    for backend in BACKENDS:
        r = rows.get(backend)
        v = None if r is None or r[key] is None else r[key]["mean"]
        out.append("–" if v is None else format(v, spec))
    return " / ".join(out)


SURVEY_HEADER = (
    "| input | seeds | frames | path m | ATE m | RPE 10 m | mean NEES | in 95 % band "
    "| graph's poses, filter's covs: NEES, in band | CPU ms / frame | peak RSS MB |"
)


def survey_md(rows: list[dict]) -> list[str]:
    """One line per input, each cell ``ekf / graph`` (means over the seeds; the spread
    is in the JSON)."""
    by_input: dict[str, dict] = {}
    for r in rows:
        by_input.setdefault(r["input"], {})[r["backend"]] = r
    lines = [SURVEY_HEADER, "|" + "---|" * (SURVEY_HEADER.count("|") - 1)]
    for name, pair in by_input.items():
        any_row = next(iter(pair.values()))
        graph = pair.get("graph")
        filt = "–"
        if graph is not None and graph["nees_filter_covs"] is not None:
            filt = (
                f"{graph['nees_filter_covs']['mean']:.3g}, "
                f"{graph['nees_filter_covs_inside']['mean']:.2f}"
            )
        cells = [
            name,
            str(len(any_row["seeds"])),
            f"{any_row['frames']['mean']:.0f}",
            f"{any_row['path_m']['mean']:.0f}",
            _pair(pair, "ate", ".3g"),
            _pair(pair, "rpe10", ".3g"),
            _pair(pair, "nees", ".3g"),
            _pair(pair, "nees_inside", ".2f"),
            filt,
            _pair(pair, "ms_per_frame", ".2f"),
            _pair(pair, "peak_rss_mb", ".0f"),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


SCALING_HEADER = (
    "| route m | frames | CPU ms / frame | last tenth ms / frame | landmarks | keyframes "
    "| peak RSS MB | SLAM growth MB |"
)


def scaling_md(ladder: list[dict]) -> list[str]:
    """One line per route length, each cell ``ekf / graph``."""
    by_length: dict[float, dict] = {}
    for r in ladder:
        by_length.setdefault(round(r["route_m"]), {})[r["backend"]] = r

    def pair(rs: dict, fn) -> str:
        return " / ".join("–" if b not in rs else fn(rs[b]) for b in BACKENDS)

    lines = [SCALING_HEADER, "|" + "---|" * (SCALING_HEADER.count("|") - 1)]
    for length, rs in by_length.items():
        cells = [
            str(length),
            str(next(iter(rs.values()))["frames"]),
            pair(rs, lambda r: f"{r['cpu_ms_per_frame']:.2f}"),
            pair(rs, lambda r: scaling._fmt(r["last_tenth_ms_per_frame"], ".2f")),
            pair(rs, lambda r: str(r["landmarks"])),
            pair(rs, lambda r: scaling._fmt(r["keyframes"], "d")),
            pair(rs, lambda r: f"{r['peak_rss_mb']:.0f}"),
            pair(rs, lambda r: f"{r['peak_rss_mb'] - r['rss_after_simulation_mb']:.0f}"),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def print_tables(doc: dict) -> None:
    """The survey's tables from its figures (a run's, or ``--tables``' JSON)."""
    if "caption" in doc:
        print(doc["caption"] + "\n")
    if doc["rows"]:
        print("\n".join(survey_md(doc["rows"])))
    if doc["ladder"]:
        print(f"\n{doc.get('ladder_caption', 'Route length, each cell `ekf / graph`:')}\n")
        print("\n".join(scaling_md(doc["ladder"])))


# --------------------------------------------------------------------------- main


def main() -> None:
    ap = _peers.parser(__doc__)
    ap.add_argument(
        "--inputs", nargs="*", default=list(DEFAULT_INPUTS), metavar="NAME[:N]",
        help="matrix inputs, N: a world's first robot seconds or a log's first scans "
        f"(default: {' '.join(DEFAULT_INPUTS)})",
    )  # fmt: skip
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="default: 0 1 2")
    ap.add_argument("--backends", nargs="+", default=list(BACKENDS), choices=BACKENDS)
    ap.add_argument(
        "--lengths", type=float, nargs="*", default=[100.0, 300.0],
        help="the ladder's route lengths, m (none: no ladder; default 100 300)",
    )  # fmt: skip
    ap.add_argument(
        "--no-vertical", action="store_true", help="the ladder without the vertical scanner"
    )
    ap.add_argument("--data", type=Path, default=matrix.DATA, help="the shared real data folder")
    ap.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    ap.add_argument(
        "--tables", type=Path, help="print the tables of an earlier --json, run nothing"
    )
    ap.add_argument("--child", help=argparse.SUPPRESS)  # one run's job, as JSON
    args = ap.parse_args()
    if args.tables is not None:
        print_tables(json.loads(args.tables.read_text()))
        return
    if args.child is not None:
        print(json.dumps(run_one(json.loads(args.child))))
        return

    runs = []
    for spec in args.inputs:
        name, limit = parse_input(spec)
        if not matrix.present([name], args.data):
            continue
        for seed in args.seeds:
            for backend in args.backends:
                job = {"spec": spec, "input": name, "limit": limit, "seed": seed,
                       "backend": backend, "data": str(args.data)}  # fmt: skip
                r = _peers.child_json(__file__, ["--child", json.dumps(job)])
                runs.append(r)
                nees = "" if r["nees"] is None else f", NEES {r['nees']['mean']:.2f}"
                _peers.log(
                    f"{spec} seed {seed} {backend}: ATE {r['ate']:.4f} m{nees}, "
                    f"{r['ms_per_frame']:.2f} ms/frame, peak {r['peak_rss_mb']:.0f} MB"
                )
    ladder = []
    for length in args.lengths:
        for backend in args.backends:
            r = scaling.child(length, args.seeds[0], not args.no_vertical, backend)
            ladder.append(r)
            _peers.log(
                f"{r['route_m']:.0f} m {backend}: {r['cpu_ms_per_frame']:.2f} ms/frame, "
                f"peak {r['peak_rss_mb']:.0f} MB"
            )
    load = os.getloadavg()[0]
    vertical = "off" if args.no_vertical else "on"
    doc = {
        "command": ["scripts/bench/survey.py", *sys.argv[1:]],
        "caption": (
            "EKF-SLAM alone against the pose graph: each cell `ekf / graph`, the mean over "
            f"seeds {' '.join(map(str, args.seeds))}. Worlds: ATE unaligned against the "
            "truth; logs (their odometry drifted "
            f"{LEVEL}, {MODEL} model): ATE SE(2)-aligned against the corrected poses. NEES "
            f"of 3 DoF (worlds). Commit {_peers.commit()}; {_peers.machine()}; load "
            f"average {load:.1f}."
        ),
        "ladder_caption": (
            f"Route length (scaling.py's mine serpentines, seed {args.seeds[0]}, vertical "
            f"scanner {vertical}), each cell `ekf / graph`:"
        ),
        "seeds": args.seeds,
        "logs_drift": {"level": LEVEL, "model": MODEL},
        "rows": aggregate(runs),
        "runs": runs,
        "ladder": ladder,
    }
    print_tables(doc)
    if args.json is not None:
        _peers.write_figures(args.json, doc, load)


if __name__ == "__main__":
    main()
