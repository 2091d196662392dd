"""Scaling: the SLAM stage's cost per frame and memory against route length.

Generates room-and-pillar mines of growing size (the ``mine`` generator, its
``pillars_x`` x ``pillars_y`` chosen for each length asked) and drives each once along a
serpentine through every east-west drift and back up the west drift to the start, as
``scripts/demo_mine.py`` drives the bundled mine (the 275 m row is that route). Each
length runs in its own process, so its memory is its own: the simulation first (not
timed), then ``pcslam.pipeline.slam_frames`` with the default config and ``slam.workers:
1`` (one process: its CPU time is the stage's whole cost).

Printed per length: frames, robot seconds, the SLAM stage's CPU ms per frame over the
whole run and over its last tenth (the cost once the map is large), its real-time factor
(40 Hz scans: 25 ms of robot time each) and frames per second, the ATE against the
truth (the price of the speed), the landmarks mapped (in brackets those the filter let
go of out of the laser's reach, :mod:`pcslam.slam.reach`) and the keyframes, and
memory: the peak resident set of the process after the simulation (the simulated frames
held in memory, the SLAM stage's input) and at the end (``ru_maxrss``), and the SLAM
stage's own growth of the peak (the second less the first).
The targets (issue 40): the SLAM stage >= 10x real time, peak memory <= 2 GB.

The simulated frames are held in memory (about 100 kB each with the vertical scanner, 40
a second): ``--no-vertical`` leaves the vertical scanner out, so the input of a 2 km route
(an hour of robot time) fits; the SLAM stage then has no wall planes to segment.

examples:
    python scripts/bench/scaling.py                          # 100 m, 300 m, 1 km
    python scripts/bench/scaling.py --lengths 100 300 1000 2000 --no-vertical
    python scripts/bench/scaling.py --lengths 100 --json /tmp/scaling.json
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import resource
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _peers  # noqa: E402  (the benches' shared helpers, next to this file)

#: The bundled mine's geometry (meshes/mine.yaml): pillar side, drift width, m.
PILLAR, DRIFT = 8.0, 4.5
PITCH = PILLAR + DRIFT

HEADER = (
    "| route m | pillars | frames | robot s | CPU ms / frame | last tenth ms / frame "
    "| × real time | frames / s | ATE m | landmarks (retired) | keyframes "
    "| RSS after simulation MB | peak RSS MB | SLAM growth MB |"
)


def serpentine(nx: int, ny: int) -> list[tuple[float, float]]:
    """Waypoints through every east-west drift of an ``nx`` x ``ny`` pillar mine, in
    turn east and west, ending back at the start (the south-west corner) up the west
    drift (``ny`` odd: the last drift ends in the west)."""
    x0, x1 = DRIFT / 2, DRIFT / 2 + nx * PITCH
    route = [(x1, DRIFT / 2)]
    for j in range(1, ny + 1):
        y = DRIFT / 2 + j * PITCH
        route.append((route[-1][0], y))
        route.append((x0 if route[-1][0] == x1 else x1, y))
    route.append((x0, DRIFT / 2))
    return route


def route_length(route: list[tuple[float, float]]) -> float:
    """Length of the route from the start, m (its legs run along x or y)."""
    pts = [(DRIFT / 2, DRIFT / 2), *route]
    legs = zip(pts[:-1], pts[1:], strict=True)
    return float(sum(abs(a[0] - b[0]) + abs(a[1] - b[1]) for a, b in legs))


def layout_for(length: float) -> tuple[int, int]:
    """The pillar counts (``ny`` odd) of the squarest mine whose serpentine is within a
    tenth of ``length`` m (nearest in length among equals), or else the nearest."""
    options = []
    for ny in range(1, 40, 2):
        for nx in range(1, 60):
            off = abs(route_length(serpentine(nx, ny)) - length) / length
            options.append((off > 0.1, abs(nx - ny) if off <= 0.1 else 0, off, nx, ny))
    best = min(options)
    return best[3], best[4]


def run_one(length: float, seed: int, vertical: bool, backend: str | None = None) -> dict:
    """One length, in this process: simulate, then time the SLAM stage (``slam.backend``
    as configured, or ``backend``)."""
    from pcslam.config import PcslamConfig, WorldConfig, override
    from pcslam.evaluation import ate
    from pcslam.pipeline import slam_frames
    from pcslam.simulate import simulate
    from pcslam.worlds import get_world

    nx, ny = layout_for(length)
    route = serpentine(nx, ny)
    world_cfg = WorldConfig(
        name="mine",
        params={"pillars_x": nx, "pillars_y": ny},
        start=(DRIFT / 2, DRIFT / 2, 0.0),
        route=route,
    )
    cfg = override(
        PcslamConfig(),
        simulate={"vertical": vertical, "max_duration": 86400.0},
        slam={"workers": 1, **({} if backend is None else {"backend": backend})},
        top={"seed": seed},
    )
    _peers.log(f"{route_length(route):.0f} m: simulating a {nx} x {ny} pillar mine")
    run = simulate(get_world(world_cfg, seed), cfg)
    frames = run.frames
    rss_sim = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    marks: list[tuple[int, float]] = []

    def progress(stage, done, total):
        marks.append((int(done), time.process_time()))

    _peers.log(f"{len(frames)} frames: SLAM")
    c0, w0 = time.process_time(), time.perf_counter()
    res = slam_frames(cfg, frames, run.extrinsics, total=len(frames), progress=progress)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    n = len(frames)
    robot = float(frames[-1].stamp - frames[0].stamp + frames[-1].scan_h.scan_time)
    tail = [m for m in marks if m[0] >= 0.9 * n]
    last = None
    if len(tail) >= 2 and tail[-1][0] > tail[0][0]:
        last = 1e3 * (tail[-1][1] - tail[0][1]) / (tail[-1][0] - tail[0][0])
    keyframes, retired = None, 0
    for e in res.events:  # the back end's closing event: "pose graph: {...}"
        if e.get("kind") == "graph" and e["message"].startswith("pose graph: "):
            summary = ast.literal_eval(e["message"][len("pose graph: ") :])
            keyframes = summary.get("keyframes")
            retired = summary.get("landmarks_retired", 0)
    return {
        "route_m": route_length(route),
        "pillars": [nx, ny],
        "frames": n,
        "robot_seconds": robot,
        "slam_cpu_s": cpu,
        "slam_wall_s": wall,
        "cpu_ms_per_frame": 1e3 * cpu / n,
        "last_tenth_ms_per_frame": last,
        "x_real_time_cpu": robot / cpu,
        "frames_per_s_cpu": n / cpu,
        "ate_m": ate(res.truth, res.poses)["rmse"],
        "landmarks": len(res.landmarks),
        "landmarks_retired": retired,
        "keyframes": keyframes,
        "rss_after_simulation_mb": rss_sim,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
        "vertical": vertical,
        "backend": cfg.slam.backend,
    }


def child(length: float, seed: int, vertical: bool, backend: str | None = None) -> dict:
    """:func:`run_one` in a process of its own: its peak memory is that length's."""
    args = ["--one", str(length), "--seed", str(seed)]
    args += [] if vertical else ["--no-vertical"]
    args += [] if backend is None else ["--backend", backend]
    return _peers.child_json(__file__, args)


def _fmt(v, spec: str) -> str:
    return "–" if v is None else format(v, spec)


def main() -> None:
    ap = _peers.parser(__doc__)
    ap.add_argument(
        "--lengths", type=float, nargs="+", default=[100.0, 300.0, 1000.0], help="route m"
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-vertical", action="store_true", help="leave the vertical scanner out")
    ap.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    ap.add_argument("--one", type=float, help=argparse.SUPPRESS)  # a child's length
    ap.add_argument("--backend", help=argparse.SUPPRESS)  # a child's slam.backend
    args = ap.parse_args()
    vertical = not args.no_vertical
    if args.one is not None:
        print(json.dumps(run_one(args.one, args.seed, vertical, args.backend)))
        return

    rows = []
    for length in args.lengths:
        rows.append(child(length, args.seed, vertical))
        r = rows[-1]
        _peers.log(
            f"{r['route_m']:.0f} m: {r['cpu_ms_per_frame']:.2f} ms/frame, "
            f"{r['x_real_time_cpu']:.1f}x real time, peak {r['peak_rss_mb']:.0f} MB"
        )
    print(
        f"mine serpentines, seed {args.seed}, vertical scanner {'on' if vertical else 'off'}. "
        f"Commit {_peers.commit()}; {_peers.machine()}.\n"
    )
    print(HEADER)
    print("|" + "---|" * (HEADER.count("|") - 1))
    for r in rows:
        growth = r["peak_rss_mb"] - r["rss_after_simulation_mb"]
        print(
            f"| {r['route_m']:.0f} | {r['pillars'][0]} x {r['pillars'][1]} | {r['frames']} "
            f"| {r['robot_seconds']:.0f} | {r['cpu_ms_per_frame']:.2f} "
            f"| {_fmt(r['last_tenth_ms_per_frame'], '.2f')} | {r['x_real_time_cpu']:.1f}× "
            f"| {r['frames_per_s_cpu']:.0f} | {r['ate_m']:.3f} "
            f"| {r['landmarks']} ({r.get('landmarks_retired', 0)}) | {_fmt(r['keyframes'], 'd')} "
            f"| {r['rss_after_simulation_mb']:.0f} | {r['peak_rss_mb']:.0f} | {growth:.0f} |"
        )
    print("\nTargets (issue 40): SLAM >= 10× real time; peak memory <= 2 GB.")
    load = os.getloadavg()[0]
    print(f"Load average at the end: {load:.1f} on {os.cpu_count()} cores.")
    if args.json is not None:
        doc = {
            "seed": args.seed,
            "vertical": vertical,
            "rows": rows,
        }
        _peers.write_figures(args.json, doc, load)


if __name__ == "__main__":
    main()
