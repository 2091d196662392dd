"""Peers on the same data: trajectory error of pcslam and of KISS-ICP / KISS-SLAM per world.

For each world and seed (default config): simulate once, record the bag once
(``pcslam.pipeline.record``), read its frames back, and run every method on those same
frames — dead reckoning (the wheel odometry), KISS-ICP alone (its own ``KissICP``
pipeline on the horizontal scans as z = 0 points with per-beam time stamps), KISS-SLAM
(KISS-ICP + loop closure + pose graph, same scans), pcslam wheels + landmarks and pcslam
fused (``slam.odometry``). Peer settings are in ``scripts/bench/_peers.py``.

Columns: ATE RMSE unaligned (every method starts from the known start pose: the peers'
own frame, identity at the first scan, is placed there through the laser mount) and
SE(2)-aligned (Umeyama over the whole run, as ``evo_ape -a``: the figure for a method whose
frame is arbitrary), RPE per 10 m (mean translation error per pair 10 m apart, % of the
distance), wall and CPU time of the method alone (simulation and bag reading not
counted; CPU = this process's, the better figure on a shared machine) and its real-time
factor (robot seconds / wall seconds). The peers' poses refer to each sweep's last beam
and are scored against the ground truth interpolated there. All figures come from
``pcslam.evaluation``.

examples:
    python scripts/bench/accuracy.py --duration 60 --seeds 0 --worlds office
    python scripts/bench/accuracy.py --worlds office --seeds 0 1 2 --out results.md
    python scripts/bench/accuracy.py                  # 4 worlds x 3 seeds, whole routes
    python scripts/bench/accuracy.py --methods KISS-ICP "pcslam fused"
"""

from __future__ import annotations

import math
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _peers  # noqa: E402  (the benches' shared runners, next to this file)

WORLDS = ["office", "corridor_loop", "mine", "random"]
HEADER = (
    "| world | seed | method | frames | ATE RMSE m | ATE RMSE SE(2)-aligned m "
    "| RPE / 10 m % | wall s | CPU s | × real time | note |"
)
SUMMARY = (
    "| world | method | runs | ATE RMSE m (mean) | aligned m (mean) | RPE / 10 m % (mean) "
    "| × real time (mean) |"
)


def _f(v: float, d: int = 3) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{d}f}"


def _note(track: _peers.Track) -> str:
    if track.note:
        return track.note.replace("|", "/")
    ex = track.extra
    if "closures_accepted" in ex:
        return (
            f"{ex['local_maps']} local maps, closures {ex['closures_accepted']} accepted "
            f"/ {ex['closures_detected']} detected"
        )
    if "mean_scan_weight" in ex:
        w = ex["mean_scan_weight"]
        return "mean scan weight x/y/θ " + "/".join(f"{v:.2f}" for v in w)
    return ""


def bench(world: str, seed: int, duration, methods, folder: Path) -> list[dict]:
    """All methods on one world/seed; a result dict per method."""
    t0 = time.perf_counter()
    rec = _peers.record_run(world, seed, duration, folder)
    secs = rec.robot_seconds
    _peers.log(
        f"{world} seed {seed}: {len(rec.frames)} frames, {secs:.0f} s simulated and "
        f"recorded in {time.perf_counter() - t0:.1f} s"
    )
    scans = _peers.prepare_scans(rec.frames)
    rows = []
    for name in methods:
        cpu0 = time.process_time()
        track = _peers.run_method(name, rec, scans)
        cpu = time.process_time() - cpu0
        sc = _peers.score(track)
        rows.append(
            {
                "world": world,
                "seed": seed,
                "method": name,
                "frames": len(rec.frames),
                **sc,
                "wall_s": track.wall_s,
                "cpu_s": cpu,
                "rtf": secs / track.wall_s if track.wall_s > 0 else math.nan,
                "note": _note(track),
            }
        )
        _peers.log(
            f"  {name}: ATE {_f(sc['ate'])} m (aligned {_f(sc['ate_aligned'])}), "
            f"RPE {_f(sc['rpe10_pct'], 2)} %, {track.wall_s:.1f} s {rows[-1]['note']}"
        )
    shutil.rmtree(rec.bag, ignore_errors=True)  # a bag is a folder
    return rows


def row_md(r: dict) -> str:
    rtf = r["rtf"]
    cells = [
        r["world"],
        str(r["seed"]),
        r["method"],
        str(r["frames"]),
        _f(r["ate"]),
        _f(r["ate_aligned"]),
        _f(r["rpe10_pct"], 2),
        _f(r["wall_s"], 1) if r["wall_s"] >= 0.05 else "< 0.1",
        _f(r["cpu_s"], 1) if r["cpu_s"] >= 0.05 else "< 0.1",
        "–" if r["method"] == "dead reckoning" else f"{rtf:.1f}×",
        r["note"],
    ]
    return "| " + " | ".join(cells) + " |"


def summary_md(rows: list[dict], methods) -> list[str]:
    out = [SUMMARY, "|" + "---|" * (SUMMARY.count("|") - 1)]
    for world in dict.fromkeys(r["world"] for r in rows):
        for m in methods:
            rs = [r for r in rows if r["world"] == world and r["method"] == m]
            if not rs:
                continue

            def mean(key: str, rs=rs) -> float:
                v = np.array([r[key] for r in rs], dtype=float)
                return float(np.mean(v)) if np.all(np.isfinite(v)) else math.nan

            rtf = "–" if m == "dead reckoning" else f"{mean('rtf'):.1f}×"
            out.append(
                f"| {world} | {m} | {len(rs)} | {_f(mean('ate'))} | {_f(mean('ate_aligned'))} "
                f"| {_f(mean('rpe10_pct'), 2)} | {rtf} |"
            )
    return out


def main() -> None:
    ap = _peers.parser(__doc__)
    ap.add_argument("--worlds", nargs="+", default=WORLDS, help=f"default: {' '.join(WORLDS)}")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="default: 0 1 2")
    ap.add_argument(
        "--duration", type=float, default=None, help="robot seconds per run (default: route)"
    )
    ap.add_argument(
        "--methods",
        nargs="+",
        default=list(_peers.METHODS),
        choices=list(_peers.METHODS + _peers.EXTRA_METHODS),
        help="default: all but 'KISS-ICP defaults' (KISS-ICP out of the box, on request)",
    )
    ap.add_argument("--out", type=Path, default=None, help="also write the tables here (.md)")
    args = ap.parse_args()

    head = _peers.commit()
    route = "whole routes" if args.duration is None else f"first {args.duration:g} s of each route"
    caption = (
        f"Worlds {', '.join(args.worlds)}; seeds {' '.join(map(str, args.seeds))}; {route}; "
        f"default config and noise. Commit {head}; {_peers.machine()}."
    )
    lines = [caption, "", HEADER, "|" + "---|" * (HEADER.count("|") - 1)]
    print("\n".join(lines), flush=True)
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="pcslam-accuracy-") as tmp:
        for world in args.worlds:
            for seed in args.seeds:
                for r in bench(world, seed, args.duration, args.methods, Path(tmp)):
                    rows.append(r)
                    lines.append(row_md(r))
                    print(lines[-1], flush=True)
    summary = summary_md(rows, args.methods)
    print("\n" + "\n".join(summary), flush=True)
    lines += [""] + summary
    if args.out is not None:
        from pcslam.io.atomic import write_text

        write_text(args.out, "\n".join(lines) + "\n")
        _peers.log(f"wrote {args.out}")


if __name__ == "__main__":
    main()
