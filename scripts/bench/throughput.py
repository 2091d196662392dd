"""Throughput: the whole pcslam fused SLAM against KISS-ICP alone on the same scans.

Simulates and records one run (default: office, 60 s, seed 0), reads its frames back into
memory, then times in this one process, on those same frames: KISS-ICP alone
(``KissICP.register_frame``, settings in ``scripts/bench/_peers.py``, 1 thread), pcslam's
ICP adapter alone (``pcslam.odometry.IcpOdometry.step`` with the wheel increment, as the
fused SLAM calls it) and the whole pcslam SLAM (``pcslam.pipeline.slam_frames``) with
``slam.odometry: fused`` at each ``--step-period`` (the filter, scan matching included,
steps at the first scan at least that long after its last step: 0.1 s is every 4th scan
at 40 Hz, 0 every scan; the default config's value is marked) — and ``wheels`` with
``--wheels``. These run in this one process (``slam.workers: 1``); the last rows run
each step with ``slam.workers: 2`` (the scan matching in a worker process, what the
default ``auto`` does on two or more CPUs; leave them out with ``--serial-only``). Each
SLAM row also gives its ATE against the truth, the price of its speed. Bag reading and
simulation are not counted. Each method runs ``--repeat`` times; the fastest run is
reported (the machine is shared: the minimum is the least disturbed figure).

Printed per method: wall and CPU ms per scan (this process's and its finished workers'),
the CPU ratio to KISS-ICP alone and the real-time factors (robot seconds / wall or CPU
seconds; 40 Hz scans: 25 ms of robot time each). The serial rows are single-threaded
(numpy's BLAS on one thread), so on a shared, loaded machine their CPU time is the figure
an idle machine's wall clock would show; the targets are judged on the serial default's
CPU time. Issue 4's target: pcslam fused >= 10x real time and <= 1.5x KISS-ICP's time; issue 40's:
the office >= 10x and the real logs >= 20x their real time.

``--log`` times a recorded log instead (a CARMEN log read as ``pcslam run --dataset LOG
--corrupt-odometry`` reads it; ``--scans`` its first scans): its real time is the span of
its time stamps, and it has no ground truth, so no ATE. ``--json`` also writes the figures
(per method: ms per scan, frames per second, real-time factors, ratio to KISS-ICP) to a
JSON file, for comparing runs.

examples:
    python scripts/bench/throughput.py
    python scripts/bench/throughput.py --world office --duration 180 --repeat 3 --wheels
    python scripts/bench/throughput.py --step-period 0 0.05 0.1 0.2
    python scripts/bench/throughput.py --log ../shared/data/carmen/seattle-corrected.log.gz \\
        --scans 300 --serial-only --json /tmp/throughput_seattle.json
"""

from __future__ import annotations

import dataclasses
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _peers  # noqa: E402  (the benches' shared runners, next to this file)

HEADER = (
    "| method | wall ms / scan | CPU ms / scan | frames / s (CPU) | × KISS-ICP (CPU) "
    "| × real time (wall) | × real time (CPU) | ATE RMSE m |"
)
KISS = "KISS-ICP alone (register_frame)"


def _log_recording(path: Path, seed: int, scans: int | None) -> tuple[_peers.Recording, float]:
    """A recorded log's frames (its odometry drifted as ``--corrupt-odometry`` drifts it)
    as a Recording, and its real time: the span of its time stamps."""
    from pcslam.config import PcslamConfig, override
    from pcslam.datasets import open_dataset
    from pcslam.slam import mount_2d

    cfg = override(PcslamConfig(), dataset={"corrupt": {"enabled": True}}, top={"seed": seed})
    ds = open_dataset(path, cfg.dataset, seed=seed)
    frames = list(ds.frames())[: scans or None]
    fid = cfg.lasers.horizontal.frame_id
    rec = _peers.Recording(
        cfg=cfg,
        world=None,
        frames=frames,
        extrinsics=ds.info.extrinsics,
        mount=mount_2d(ds.info.extrinsics[fid], fid),
        bag=Path(path),
    )
    return rec, float(frames[-1].stamp - frames[0].stamp)


def _pcslam_icp_alone(rec) -> float:
    """Wall seconds of pcslam's ICP adapter over the run, as the fused SLAM drives it."""
    from pcslam.geometry.se2 import relative
    from pcslam.odometry import IcpOdometry

    icp = IcpOdometry(
        rec.cfg.experimental.scan_matching,
        mount=tuple(rec.mount),
        range_sigma=rec.cfg.experimental.features.range_sigma,
    )
    frames = rec.frames
    t0 = time.perf_counter()
    for i, f in enumerate(frames):
        icp.step(f.scan_h, relative(frames[i - 1].odom.pose, f.odom.pose) if i else None)
    return time.perf_counter() - t0


def _cpu_seconds() -> float:
    """CPU seconds of this process and of its finished worker processes."""
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + kids.ru_utime + kids.ru_stime


def main() -> None:
    ap = _peers.parser(__doc__)
    ap.add_argument("--world", default="office")
    ap.add_argument("--log", type=Path, help="time this recorded log instead of a world")
    ap.add_argument("--scans", type=int, default=None, help="with --log: its first scans only")
    ap.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=60.0, help="robot seconds (default 60)")
    ap.add_argument("--repeat", type=int, default=1, help="runs per method; the fastest counts")
    ap.add_argument("--wheels", action="store_true", help="also time pcslam wheels+landmarks")
    ap.add_argument(
        "--step-period",
        type=float,
        nargs="+",
        default=None,
        help="experimental.slam.schedule.step_period values to time, s (default: the "
        "config's; 0: every scan)",
    )
    ap.add_argument(
        "--serial-only",
        action="store_true",
        help="leave out the run with the scan matching in a worker process (workers 2)",
    )
    args = ap.parse_args()

    if args.log is not None:
        rec, secs = _log_recording(args.log, args.seed, args.scans)
        source = args.log.name
    else:
        with tempfile.TemporaryDirectory(prefix="pcslam-throughput-") as tmp:
            rec = _peers.record_run(args.world, args.seed, args.duration, Path(tmp))
        secs = rec.robot_seconds
        source = args.world
    n = len(rec.frames)
    _peers.log(f"{source} seed {args.seed}: {n} scans, {secs:.0f} s of robot time")

    from pcslam.config import SlamSettings, override

    # the fused default's period, s
    default_step = SlamSettings.resolve(rec.cfg).schedule.step_period
    steps = args.step_period or [default_step]
    scans = _peers.prepare_scans(rec.frames)  # KISS-ICP's input, built outside the timing
    tracks: dict[str, object] = {}

    def slam(name: str, odometry: str, step: float, workers: int = 1):
        def fn() -> float:
            schedule = {"step_period": step, "step_every": 1}
            cfg = override(
                rec.cfg, slam={"workers": workers}, experimental={"slam": {"schedule": schedule}}
            )
            stepped = dataclasses.replace(rec, cfg=cfg)
            track = _peers.run_pcslam(stepped, odometry)
            tracks[name] = track
            return track.wall_s

        return fn

    runs = {
        KISS: lambda: _peers.kiss_icp_laser(scans)[1],
        "pcslam ICP adapter alone (IcpOdometry.step)": lambda: _pcslam_icp_alone(rec),
    }
    fused_name = {}
    for step in steps:
        mark = " (default)" if step == default_step else ""
        name = f"pcslam fused (whole SLAM, step_period {step:g} s{mark})"
        runs[name] = slam(name, "fused", step)
        fused_name[step] = name
    workers_name = {}
    if not args.serial_only:
        for step in steps:
            name = f"pcslam fused (whole SLAM, step_period {step:g} s, workers 2)"
            runs[name] = slam(name, "fused", step, workers=2)
            workers_name[step] = name
    if args.wheels:
        wheels = override(rec.cfg, slam={"odometry": "wheels"})
        wheels_step = SlamSettings.resolve(wheels).schedule.step_period
        name = f"pcslam wheels (whole SLAM, step_period {wheels_step:g} s, its default)"
        runs[name] = slam(name, "wheels", wheels_step)
    wall, cpu = {}, {}
    for name, fn in runs.items():
        times, cpus = [], []
        for i in range(max(args.repeat, 1)):
            c0 = _cpu_seconds()
            times.append(fn())
            cpus.append(_cpu_seconds() - c0)
            _peers.log(
                f"{name}, run {i + 1}: {1e3 * times[-1] / n:.2f} ms/scan wall, "
                f"{1e3 * cpus[-1] / n:.2f} CPU"
            )
        wall[name], cpu[name] = min(times), min(cpus)

    kiss = cpu[KISS]
    print(
        f"{source}, seed {args.seed}, {secs:g} s ({n} scans at "
        f"{n / secs:.1f} Hz), fastest of {max(args.repeat, 1)}. Commit {_peers.commit()}; "
        f"{_peers.machine()}.\n"
    )
    print(HEADER)
    print("|" + "---|" * (HEADER.count("|") - 1))
    figures = {}
    for name, w in wall.items():
        c = cpu[name]
        track = tracks.get(name)
        ate = None
        if track is not None and track.reference is not None:
            ate = _peers.score(track)["ate"]
        figures[name] = {
            "wall_ms_per_scan": 1e3 * w / n,
            "cpu_ms_per_scan": 1e3 * c / n,
            "frames_per_s_cpu": n / c,
            "frames_per_s_wall": n / w,
            "x_kiss_icp_cpu": c / kiss,
            "x_real_time_wall": secs / w,
            "x_real_time_cpu": secs / c,
            "ate_rmse_m": ate,
        }
        err = "–" if ate is None else f"{ate:.4f}"
        print(
            f"| {name} | {1e3 * w / n:.2f} | {1e3 * c / n:.2f} | {n / c:.0f} | {c / kiss:.2f} "
            f"| {secs / w:.1f}× | {secs / c:.1f}× | {err} |"
        )
    target = 20.0 if args.log is not None else 10.0
    print(
        f"\nTargets: pcslam fused >= {target:g}× real time (issue 40), "
        "<= 1.5× KISS-ICP alone (issue 4)."
    )
    for step in steps:
        mark = " (default)" if step == default_step else ""
        fused = cpu[fused_name[step]]
        line = (
            f"- step_period {step:g} s{mark}, serial CPU time: {secs / fused:.1f}× real time "
            f"({'met' if secs / fused >= target else 'not met'}), {fused / kiss:.2f}× KISS-ICP "
            f"({'met' if fused / kiss <= 1.5 else 'not met'})"
        )
        if step in workers_name:
            line += f"; workers 2, wall clock: {secs / wall[workers_name[step]]:.1f}× real time"
        print(line)
    load = os.getloadavg()[0]
    print(f"Load average at the end: {load:.1f} on {os.cpu_count()} cores.")
    if args.json is not None:
        doc = {
            "input": source,
            "seed": args.seed,
            "scans": n,
            "robot_seconds": secs,
            "repeat": max(args.repeat, 1),
            "default_step_period": default_step,
            "methods": figures,
            "target_x_real_time": target,
        }
        _peers.write_figures(args.json, doc, load)


if __name__ == "__main__":
    main()
