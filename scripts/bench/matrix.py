"""The benchmark matrix: every input, drift and error model, each row against its targets.

A change to the estimator counts only when it holds on the whole matrix (issue 40). Rows:

- the real CARMEN logs of the shared data folder (``../shared/data/carmen``), their
  odometry drifted at two levels (2 %/1°/m and 5 %/3°/m of scale and heading bias) by
  three error models of :mod:`pcslam.datasets.corrupt` (see :data:`MODELS`), scored
  against the logs' corrected poses (a reference, not ground truth);
- the simulated worlds of :data:`WORLDS` (a registry: name -> how to build the World and
  its route, the duration, the targets that apply), each driven with the default wheels
  and with wheels four times worse (:data:`WHEELS`), scored against the ground truth.

On each run the same frames go to every method: the odometry itself (the drifting or
simulated wheels), KISS-ICP alone on the horizontal scans (``_peers.kiss_icp_laser``, its
own constant-velocity guess, no wheels), pcslam's scan matching alone
(``slam.odometry: icp``) and pcslam as configured (the defaults, with ``--set``). Each
row is the mean over the seeds with the spread (min-max) of: RPE over 1 m and over 10 m
(translation RMSE, m), ATE after an SE(2) alignment (m), from :mod:`pcslam.evaluation`;
pcslam's frames per second, real-time factor (log or robot seconds per wall second of the
SLAM loop) and its time over KISS-ICP's in the same run, both also by CPU seconds (this
process's and its workers': on a shared machine the wall clock measures the others' load
too, so the caption gives the load average); and the verdicts (targets met, as seeds met
of seeds run; speed by the wall clock):

- real logs: RPE 1 m <= 0.05 m, RPE 10 m <= 0.10 m, aligned ATE <= 0.25 m; >= 20x real
  time;
- worlds: ATE (unaligned: the start pose is known) <= 1 % of the path and <= 1/2 of dead
  reckoning's; the office >= 10x real time; the caves' mesh F-score at 10 cm >= 0.9;
- every row: never worse than its inputs: pcslam's RPE over 10 m below both the
  odometry's and scan matching alone's.

A path shorter than 10 m (no RPE 10 m pair) gets no accuracy verdicts ("n/a"). The real
logs are read as the CARMEN reader reads them: where it skips scans (stamps that do not
increase), the row has fewer frames and says so.

examples:
    python scripts/bench/matrix.py --quick                       # a few minutes
    python scripts/bench/matrix.py --inputs seattle office --seeds 0
    nice -n 10 python scripts/bench/matrix.py --jobs 2 --out runs/bench/matrix.md
    python scripts/bench/matrix.py --scheduler tcp://10.0.0.5:8786   # on a Dask cluster
    python scripts/bench/matrix.py --quick --set slam.odometry=wheels
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import shutil
import sys
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _peers  # noqa: E402  (the benches' shared runners, next to this file)

REPO = Path(__file__).resolve().parents[2]
#: The shared real data beside the checkout (``--data`` to look elsewhere).
DATA = REPO.parent / "shared" / "data"
SCHEMA = "pcslam.bench.matrix/1"

# --------------------------------------------------------------------------- registry


@dataclasses.dataclass(frozen=True)
class LogInput:
    """A CARMEN log of the data folder: ``carmen/FILE``; ``quick_scans`` with --quick."""

    file: str
    quick_scans: int = 150
    kind: str = "log"

    def needs(self) -> str:
        return f"carmen/{self.file}"


@dataclasses.dataclass(frozen=True)
class WorldInput:
    """A simulated world: ``build(data, seed) -> World`` (validated), the robot seconds
    to drive (None: the whole route; ``quick_duration`` with --quick), the real-time
    factor it must reach (None: no speed target), whether its mesh is scored (caves:
    F-score at 10 cm), and the data file it needs (None: none; absent: the row is left
    out with a line on stderr)."""

    build: Callable[[Path, int], Any]
    duration: float | None = None
    quick_duration: float = 30.0
    speed_target: float | None = None
    mesh: bool = False
    data_file: str | None = None
    kind: str = "world"

    def needs(self) -> str | None:
        return self.data_file


def generator(name: str) -> Callable[[Path, int], Any]:
    """A world of :func:`pcslam.worlds.get_world` by name (a generator or bundled world)."""

    def build(data: Path, seed: int):
        from pcslam.config import WorldConfig
        from pcslam.worlds import get_world

        return get_world(WorldConfig(name=name), seed)

    return build


def cave_3way(data: Path, seed: int):
    """The DARPA SubT cave junction on its free route (:func:`pcslam.worlds.subt.cave_3way`)."""
    from pcslam.worlds.subt import cave_3way as build

    return build(data / "meshes")


def tunnel_tiles(data: Path, seed: int):
    """The SubT tunnel tiles as a lattice of loops (:func:`pcslam.worlds.subt.tunnel_tiles`)."""
    from pcslam.worlds.subt import tunnel_tiles as build

    return build(data / "meshes", seed=seed)


LOGS: dict[str, LogInput] = {
    "fr079": LogInput("fr079-corrected.log.gz", quick_scans=500),
    "csail": LogInput("csail-corrected.log.gz"),
    "fr101": LogInput("freiburg-101-corrected.log.gz"),
    "belgioioso": LogInput("belgioioso-corrected.log.gz"),
    "orebro": LogInput("orebro-corrected.log.gz"),
    "seattle": LogInput("seattle-corrected.log.gz"),
}

#: One line per world. A generator of :data:`pcslam.worlds.WORLDS` is
#: ``generator("NAME")``; a world built from the data folder is a function
#: ``(data, seed) -> World`` (as :func:`cave_3way`).
WORLDS: dict[str, WorldInput] = {
    "office": WorldInput(generator("office"), speed_target=10.0),
    "mine": WorldInput(generator("mine")),
    "corridor_loop": WorldInput(generator("corridor_loop")),
    "random": WorldInput(generator("random")),
    "cave": WorldInput(generator("cave"), mesh=True),
    "cave_3way_20m": WorldInput(cave_3way, mesh=True, data_file="meshes/cave_3way_20m.ply"),
    "tunnel_tiles": WorldInput(tunnel_tiles, mesh=True, data_file="meshes/Tunnel_Intersection.obj"),
}

INPUTS: dict[str, LogInput | WorldInput] = {**LOGS, **WORLDS}

#: The two drift levels of the real logs: the wheels' scale error and heading bias.
DRIFTS = {
    "2%/1°/m": {"scale_error": 0.02, "heading_bias_deg_per_m": 1.0},
    "5%/3°/m": {"scale_error": 0.05, "heading_bias_deg_per_m": 3.0},
}

#: The simulated worlds' two levels: the default wheels, and four times worse.
WHEELS = {
    "default wheels": {},
    "wheels x4": {
        "left_radius_error": 0.02,
        "right_radius_error": 0.03,
        "track_error": 0.02,
        "slip_sigma": 0.01,
        "turn_slip_sigma": 0.01,
    },
}

#: Error models of the real logs' drift (:mod:`pcslam.datasets.corrupt`), each built from
#: a level's scale error ``s`` and heading bias ``h`` (deg/m):
#: ``wheels``: the built-in model (``--corrupt-odometry``): miscalibrated radii and slip;
#: ``gyro``: the wheels' bias without slip, a turn scale error of ``s / 2`` (1 %, 2.5 %)
#: and per-step noise in proportion to the step (sigma ``s / 2`` of its travel and turn,
#: ``h / 5`` deg per metre of it);
#: ``bursts``: the built-in model plus one-wheel slip bursts of 0.5 m at ``s x 200`` per
#: 100 m (4, 10) with a spin of ``s x 2.5`` (5 %, 12.5 %: 2.9 and 7.2 deg a burst).
MODELS = ("wheels", "gyro", "bursts")


def drift_models(model: str, scale_error: float, heading_bias_deg_per_m: float) -> list:
    """The error models of ``model`` (:data:`MODELS`) at one drift level."""
    from pcslam.datasets.corrupt import SlipBursts, StepNoise, TurnScale, WheelDrift

    s, h = scale_error, heading_bias_deg_per_m
    if model == "wheels":
        return [WheelDrift.from_drift(scale_error=s, heading_bias_deg_per_m=h)]
    if model == "gyro":
        return [
            WheelDrift.from_drift(
                scale_error=s, heading_bias_deg_per_m=h, slip_sigma=0.0, turn_slip_sigma=0.0
            ),
            TurnScale(0.5 * s),
            StepNoise(
                trans_per_m=0.5 * s,
                rot_per_rad=0.5 * s,
                rot_per_m=math.radians(h / 5.0),
            ),
        ]
    if model == "bursts":
        return [
            WheelDrift.from_drift(scale_error=s, heading_bias_deg_per_m=h),
            SlipBursts(per_100m=200.0 * s, length=0.5, spin=2.5 * s),
        ]
    raise ValueError(f"unknown drift model {model!r}; one of {MODELS}")


# --------------------------------------------------------------------------- targets

REAL_RPE1 = 0.05
REAL_RPE10 = 0.10
REAL_ATE = 0.25
REAL_SPEED = 20.0
WORLD_ATE_SHARE = 0.01
WORLD_ATE_OF_DR = 0.5
MESH_FSCORE = 0.9

TARGETS = {
    "log": {
        "rpe1": f"RPE 1 m <= {REAL_RPE1} m",
        "rpe10": f"RPE 10 m <= {REAL_RPE10} m",
        "ate": f"SE(2)-aligned ATE <= {REAL_ATE} m",
        "speed": f">= {REAL_SPEED:g}x real time",
    },
    "world": {
        "ate": f"ATE <= {100 * WORLD_ATE_SHARE:g} % of the path and <= {WORLD_ATE_OF_DR} "
        "of dead reckoning's",
        "mesh": f"mesh F-score at 10 cm >= {MESH_FSCORE} (caves)",
        "speed": "its real-time factor (office: >= 10x)",
    },
    "all": {"inputs": "RPE 10 m below the odometry's and scan matching alone's"},
}

METHODS = {
    "odometry": "odometry",
    "kiss_icp": "KISS-ICP alone",
    "scan_matching": "pcslam scan matching alone",
    "pcslam": "pcslam",
}
METRICS = ("rpe1", "rpe10", "ate_aligned")

# --------------------------------------------------------------------------- jobs


class FirstScans:
    """A dataset's first ``n`` frames (and reference poses): what --quick runs on."""

    def __init__(self, dataset, n: int) -> None:
        self.dataset = dataset
        self.n = int(n)
        self.info = dataclasses.replace(dataset.info, n_scans=min(self.n, dataset.info.n_scans))

    def frames(self) -> Iterator:
        return itertools.islice(self.dataset.frames(), self.n)

    def reference(self):
        stamps, poses = self.dataset.reference()
        return stamps[: self.n], poses[: self.n]

    def __getattr__(self, name: str):
        if name.startswith("_") or name == "dataset":
            raise AttributeError(name)
        return getattr(self.dataset, name)


def scores(reference: np.ndarray, poses: np.ndarray | None) -> dict[str, float]:
    """RPE over 1 m and 10 m (translation RMSE), ATE aligned and unaligned, m; none on
    fewer than three poses (an SE(2) fit of one or two is exact: no figure at all)."""
    from pcslam.evaluation import ate, rpe

    nan = math.nan
    if poses is None or len(reference) < 3:
        return {"rpe1": nan, "rpe10": nan, "ate_aligned": nan, "ate": nan}
    return {
        "rpe1": rpe(reference, poses, delta=1.0)["rmse"],
        "rpe10": rpe(reference, poses, delta=10.0)["rmse"],
        "ate_aligned": ate(reference, poses, align=True)["rmse"],
        "ate": ate(reference, poses)["rmse"],
    }


def _cpu() -> float:
    """CPU seconds of this process and of its finished children (``slam.workers`` runs
    the scan matching in a worker process, which has ended when the SLAM stage returns)."""
    import resource

    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + kids.ru_utime + kids.ru_stime


def _timed_slam(cfg, frames, extrinsics, world=None):
    from pcslam.pipeline import slam_frames

    wall0, cpu0 = time.perf_counter(), _cpu()
    res = slam_frames(cfg, frames, extrinsics, world=world, total=len(frames))
    return res, time.perf_counter() - wall0, _cpu() - cpu0


def _kiss(frames, mount, start) -> tuple[np.ndarray, float, float]:
    cpu0 = _cpu()
    laser, wall = _peers.kiss_icp_laser(_peers.prepare_scans(frames))
    return _peers.laser_track_to_base(laser, mount, start), wall, _cpu() - cpu0


def _method(name: str, fn, notes: list[str]) -> tuple[Any, float, float]:
    """``fn()`` -> (poses, wall, cpu); a method's failure is a result (a note and no
    poses), not the end of the bench."""
    try:
        return fn()
    except Exception as exc:  # any failure of one method
        notes.append(f"{METHODS[name]} failed: {type(exc).__name__}: {exc}".replace("|", "/"))
        _peers.log("".join(traceback.format_exception_only(exc)).strip())
        return None, math.nan, math.nan


def run_log(job: dict) -> dict:
    """One real log, drift level, model and seed: the four methods on the same frames."""
    from pcslam.config import PcslamConfig, override
    from pcslam.datasets import open_dataset
    from pcslam.datasets.corrupt import corrupt_with
    from pcslam.evaluation import path_length
    from pcslam.geometry.se2 import compose, relative
    from pcslam.slam import mount_2d

    entry = LOGS[job["input"]]
    cfg = override(PcslamConfig(), top={"seed": job["seed"]}, **job["sections"])
    raw = open_dataset(Path(job["data"]) / entry.needs(), cfg.dataset)
    full = raw.info.n_scans
    ds = FirstScans(raw, job["scans"]) if job["scans"] else raw
    level = DRIFTS[job["level"]]
    drifted = corrupt_with(ds, drift_models(job["model"], **level), seed=job["seed"])
    stamps, reference = drifted.reference()
    _, odo, _ = drifted.odometry()
    frames = list(drifted.frames())
    ext = drifted.info.extrinsics
    fid = next(iter(ext))
    notes: list[str] = []
    # What the reader says it did: scans it dropped, and (where it retimes) scans it kept
    # in line order with stamps of its own making, whose "real time" is then its estimate.
    skipped = dict(getattr(raw, "skipped", {}))
    retimed = dict(getattr(raw, "retimed", {}))
    scan_skips = {k: v for k, v in skipped.items() if not k.startswith("odom")}
    if scan_skips:
        lost = ", ".join(f"{k} {v}" for k, v in sorted(scan_skips.items()))
        notes.append(f"the reader kept {full} of {full + sum(scan_skips.values())} scans ({lost})")
    scan_retimed = {k: v for k, v in retimed.items() if not k.startswith("odom")}
    if scan_retimed:
        what = ", ".join(f"{k} {v}" for k, v in sorted(scan_retimed.items()))
        notes.append(f"the reader retimed scans ({what}): real time is its estimate")
    out = _result(job, entry.kind, len(frames), float(path_length(reference)[-1]))
    out["seconds"] = float(stamps[-1] - stamps[0]) if len(stamps) > 1 else 0.0
    out["reader_skipped"] = skipped
    out["reader_retimed"] = retimed
    start = reference[0]
    odo = compose(start, relative(odo[0], odo))
    out["methods"]["odometry"] = {**scores(reference, odo), "wall_s": 0.0}

    def kiss():
        return _kiss(frames, mount_2d(ext[fid], fid), start)

    def pcslam(mode: str | None):
        run_cfg = cfg if mode is None else override(cfg, slam={"odometry": mode})
        res, wall, cpu = _timed_slam(run_cfg, frames, ext)
        return res.poses, wall, cpu

    for name, fn in (
        ("kiss_icp", kiss),
        ("scan_matching", lambda: pcslam("icp")),
        ("pcslam", lambda: pcslam(None)),
    ):
        poses, wall, cpu = _method(name, fn, notes)
        out["methods"][name] = {**scores(reference, poses), "wall_s": wall, "cpu_s": cpu}
    out["notes"] = notes
    return _verdicts(out, entry)


def run_world(job: dict) -> dict:
    """One world, wheels level and seed: simulated, recorded as a bag and read back (as a
    real robot's), then the four methods on those frames."""
    from pcslam.config import PcslamConfig, override
    from pcslam.datasets import open_dataset
    from pcslam.evaluation import path_length
    from pcslam.geometry.se2 import compose, relative
    from pcslam.pipeline import record
    from pcslam.simulate import simulate
    from pcslam.slam import mount_2d

    entry = WORLDS[job["input"]]
    sections = {k: dict(v) for k, v in job["sections"].items()}
    sections.setdefault("wheels", {}).update(WHEELS[job["level"]])
    sections.setdefault("simulate", {})["duration"] = job["duration"]
    cfg = override(PcslamConfig(), top={"seed": job["seed"]}, **sections)
    world = entry.build(Path(job["data"]), cfg.world_seed)
    notes: list[str] = []
    folder = Path(tempfile.mkdtemp(prefix="pcslam-matrix-"))
    try:
        sim = simulate(world, cfg)
        bag = record(sim, cfg, folder / "run.mcap")
        del sim.frames[:]
        ds = open_dataset(bag, cfg.dataset)
        frames = list(ds.frames())
        ext = ds.info.extrinsics
        fid = cfg.lasers.horizontal.frame_id
        rec = _peers.Recording(cfg, world, frames, ext, mount_2d(ext[fid], fid), bag)
        truth = rec.truth
        out = _result(job, entry.kind, len(frames), float(path_length(truth)[-1]))
        out["seconds"] = rec.robot_seconds
        odo = np.array([f.odom.pose for f in frames], dtype=float)
        dead = compose(truth[0], relative(odo[0], odo))
        out["methods"]["odometry"] = {**scores(truth, dead), "wall_s": 0.0}
        refs = {}

        def kiss():
            cpu0 = _cpu()
            track = _peers.run_kiss_icp(rec)
            refs["kiss_icp"] = track.reference  # the truth at each sweep's last beam
            return track.poses, track.wall_s, _cpu() - cpu0

        results = {}

        def pcslam(mode: str | None, key: str):
            run_cfg = cfg if mode is None else override(cfg, slam={"odometry": mode})
            res, wall, cpu = _timed_slam(run_cfg, frames, ext, world=world)
            results[key] = res
            return res.poses, wall, cpu

        for name, fn in (
            ("kiss_icp", kiss),
            ("scan_matching", lambda: pcslam("icp", "scan_matching")),
            ("pcslam", lambda: pcslam(None, "pcslam")),
        ):
            poses, wall, cpu = _method(name, fn, notes)
            ref = refs.get(name, truth)
            out["methods"][name] = {**scores(ref, poses), "wall_s": wall, "cpu_s": cpu}
        out["mesh_fscore_10cm"] = None
        if entry.mesh and "pcslam" in results:
            try:
                out["mesh_fscore_10cm"] = _mesh_fscore(cfg, ds, results["pcslam"], world, frames)
            except Exception as exc:  # the mesh's failure is a result
                notes.append(f"mesh failed: {type(exc).__name__}: {exc}".replace("|", "/"))
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    out["notes"] = notes
    return _verdicts(out, entry)


def _mesh_fscore(cfg, ds, slam, world, frames) -> float:
    """The F-score at 10 cm of the mesh ``pcslam run`` makes (the configured
    ``mapping.poses``; the other pose sets' clouds, which only its report scores, are not
    built), against the observed true surface."""
    from pcslam.config import override
    from pcslam.pipeline import build_map, build_mesh
    from pcslam.scoring import mesh_metrics

    mcfg = override(cfg, mapping={"score_both": False})
    maps = build_map(mcfg, ds, slam, world=world, frames=frames)
    mesh = build_mesh(mcfg, maps.cloud)
    ecfg = cfg.evaluation
    m = mesh_metrics(
        mesh.vertices,
        mesh.triangles,
        np.asarray(world.mesh.vertices, dtype=float),
        np.asarray(world.mesh.faces, dtype=np.int64),
        maps.observed.points,
        taus=tuple(sorted({*ecfg.taus, 0.10})),
        n_samples=cfg.experimental.evaluation.samples,
        seed=cfg.seed,
    )
    return float(m["fscore@10cm"])


def _result(job: dict, kind: str, frames: int, path_m: float) -> dict:
    keys = ("input", "level", "model", "seed")
    return {
        **{k: job[k] for k in keys},
        "kind": kind,
        "frames": frames,
        "path_m": path_m,
        "methods": {},
    }


def _le(value: float, limit: float) -> bool:
    return bool(np.isfinite(value) and value <= limit)


def _verdicts(out: dict, entry) -> dict:
    """Each target of the run met (True), missed (False), or not judged (None: a path
    shorter than 10 m, or no target of that kind for this input)."""
    m = out["methods"]
    est = m["pcslam"]
    wall = est["wall_s"]
    out["fps"] = out["frames"] / wall if wall > 0 else math.nan
    # A log without usable stamps has no real time to compare with.
    out["rtf"] = out["seconds"] / wall if wall > 0 and out["seconds"] > 0 else math.nan
    kiss = m["kiss_icp"]["wall_s"]
    out["kiss_time_ratio"] = wall / kiss if kiss > 0 else math.nan
    # The same by CPU seconds (the SLAM stage's worker process included): on a shared
    # machine, what the run cost rather than what the other users left it.
    cpu = est["cpu_s"]
    out["rtf_cpu"] = out["seconds"] / cpu if cpu > 0 and out["seconds"] > 0 else math.nan
    kiss_cpu = m["kiss_icp"]["cpu_s"]
    out["kiss_cpu_ratio"] = cpu / kiss_cpu if kiss_cpu > 0 else math.nan
    judged = bool(np.isfinite(m["odometry"]["rpe10"]))
    v: dict[str, bool | None] = {}
    if out["kind"] == "log":
        v["rpe1"] = _le(est["rpe1"], REAL_RPE1) if judged else None
        v["rpe10"] = _le(est["rpe10"], REAL_RPE10) if judged else None
        v["ate"] = _le(est["ate_aligned"], REAL_ATE) if judged else None
        v["speed"] = out["rtf"] >= REAL_SPEED if np.isfinite(out["rtf"]) else None
    else:
        limit = min(WORLD_ATE_SHARE * out["path_m"], WORLD_ATE_OF_DR * m["odometry"]["ate"])
        out["ate_limit"] = limit
        v["ate"] = _le(est["ate"], limit) if judged else None
        v["mesh"] = (
            bool(out["mesh_fscore_10cm"] is not None and out["mesh_fscore_10cm"] >= MESH_FSCORE)
            if entry.mesh
            else None
        )
        v["speed"] = (
            bool(np.isfinite(out["rtf"]) and out["rtf"] >= entry.speed_target)
            if entry.speed_target
            else None
        )
    inputs = None
    if judged:
        e = est["rpe10"]
        inputs = bool(
            np.isfinite(e) and e < m["odometry"]["rpe10"] and e < m["scan_matching"]["rpe10"]
        )
    v["inputs"] = inputs
    out["verdicts"] = v
    return out


def run_job(job: dict) -> dict:
    """A job of :func:`jobs` in this process (a pool's worker calls this)."""
    t0 = time.perf_counter()
    out = run_log(job) if job["kind"] == "log" else run_world(job)
    out["job_s"] = time.perf_counter() - t0
    return out


def jobs(
    inputs: list[str],
    seeds: list[int],
    levels: list[int],
    models: list[str],
    quick: bool,
    sections: dict,
    data: Path,
) -> list[dict]:
    """Every run of the matrix, in table order."""
    out = []
    for name in inputs:
        entry = INPUTS[name]
        if entry.kind == "log":
            names = [list(DRIFTS)[i] for i in levels]
            combos = [(lv, m) for lv in names for m in models]
            extra = {"scans": entry.quick_scans if quick else None}
        else:
            names = [list(WHEELS)[i] for i in levels]
            combos = [(lv, "simulated wheels") for lv in names]
            extra = {"duration": entry.quick_duration if quick else entry.duration}
        for (level, model), seed in itertools.product(combos, seeds):
            out.append(
                {
                    "input": name,
                    "kind": entry.kind,
                    "level": level,
                    "model": model,
                    "seed": seed,
                    "sections": sections,
                    "data": str(data),
                    **extra,
                }
            )
    return out


# --------------------------------------------------------------------------- the table


def _stats(values: list[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    if not v.size or not np.all(np.isfinite(v)):
        return {"mean": math.nan, "min": math.nan, "max": math.nan}
    return {"mean": float(v.mean()), "min": float(v.min()), "max": float(v.max())}


def aggregate(runs: list[dict]) -> list[dict]:
    """One row per (input, level, model): the mean and spread over its seeds."""
    rows: dict[tuple, list[dict]] = {}
    for r in runs:
        rows.setdefault((r["input"], r["level"], r["model"]), []).append(r)
    out = []
    for (name, level, model), rs in rows.items():
        rs = sorted(rs, key=lambda r: r["seed"])
        metrics = {
            meth: {k: _stats([r["methods"][meth][k] for r in rs]) for k in (*METRICS, "ate")}
            for meth in METHODS
        }
        verdicts = {}
        for key in rs[0]["verdicts"]:
            vals = [r["verdicts"][key] for r in rs]
            if all(x is None for x in vals):
                continue
            verdicts[key] = {"met": sum(bool(x) for x in vals), "of": len(vals)}
        notes = list(dict.fromkeys(n for r in rs for n in r["notes"]))
        mesh = [r.get("mesh_fscore_10cm") for r in rs]
        out.append(
            {
                "input": name,
                "kind": rs[0]["kind"],
                "level": level,
                "model": model,
                "seeds": [r["seed"] for r in rs],
                "frames": _stats([r["frames"] for r in rs]),
                "path_m": _stats([r["path_m"] for r in rs]),
                "seconds": _stats([r["seconds"] for r in rs]),
                "metrics": metrics,
                "mesh_fscore_10cm": _stats(mesh) if any(x is not None for x in mesh) else None,
                "ate_limit": _stats([r.get("ate_limit", math.nan) for r in rs]),
                "fps": _stats([r["fps"] for r in rs]),
                "rtf": _stats([r["rtf"] for r in rs]),
                "kiss_time_ratio": _stats([r["kiss_time_ratio"] for r in rs]),
                "rtf_cpu": _stats([r["rtf_cpu"] for r in rs]),
                "kiss_cpu_ratio": _stats([r["kiss_cpu_ratio"] for r in rs]),
                "verdicts": verdicts,
                # Not judged (None) when no seed's path reached 10 m: a speed alone is no
                # verdict on the estimator.
                "targets_met": (
                    all(v["met"] == v["of"] for k, v in verdicts.items() if k != "inputs")
                    if "ate" in verdicts
                    else None
                ),
                "never_worse": verdicts.get("inputs", {}).get("met", 0) == len(rs)
                if "inputs" in verdicts
                else None,
                "notes": notes,
            }
        )
    return out


def _num(x: float | None) -> str:
    """Three significant digits; whole numbers from 100 up."""
    if x is None or not np.isfinite(x):
        return "n/a"
    return f"{x:.0f}" if abs(x) >= 100 else f"{x:.3g}"


def _cell(s: dict | None) -> str:
    """Mean, and (min–max) when the seeds differ at the digits shown."""
    if s is None or not np.isfinite(s["mean"]):
        return "n/a"
    text = _num(s["mean"])
    lo, hi = _num(s["min"]), _num(s["max"])
    return text if lo == hi else f"{text} ({lo}–{hi})"


VERDICT_NAMES = {"rpe1": "RPE1", "rpe10": "RPE10", "ate": "ATE", "mesh": "mesh", "speed": "speed"}

METHOD_LABELS = ("odometry", "KISS-ICP", "scan match", "pcslam")
HEADER = [
    "input",
    "drift",
    "model",
    "seeds",
    "frames",
    "path m",
    *(f"{label} {m}" for label in METHOD_LABELS for m in ("RPE 1 m", "RPE 10 m", "ATE al.")),
    "pcslam ATE / limit (worlds)",
    "pcslam frames/s",
    "× real time",
    "× KISS-ICP time",
    "× real time (CPU s)",
    "× KISS-ICP CPU s",
    "targets (seeds met)",
    "never worse (10 m)",
    "notes",
]


def row_md(row: dict) -> str:
    cells = [
        row["input"],
        row["level"],
        row["model"],
        str(len(row["seeds"])),
        _cell(row["frames"]),
        _cell(row["path_m"]),
    ]
    for meth in METHODS:
        cells += [_cell(row["metrics"][meth][k]) for k in METRICS]
    if row["kind"] == "world":
        cells.append(f"{_cell(row['metrics']['pcslam']['ate'])} / {_cell(row['ate_limit'])}")
    else:
        cells.append("–")
    cells += [_cell(row[k]) for k in ("fps", "rtf", "kiss_time_ratio", "rtf_cpu", "kiss_cpu_ratio")]
    v = row["verdicts"]
    parts = [f"{VERDICT_NAMES[k]} {x['met']}/{x['of']}" for k, x in v.items() if k != "inputs"]
    if row["mesh_fscore_10cm"] is not None:
        parts.append(f"F@10cm {_cell(row['mesh_fscore_10cm'])}")
    if row["targets_met"] is None:
        cells.append("n/a (path < 10 m)")
    else:
        cells.append(("✓ " if row["targets_met"] else "✗ ") + " · ".join(parts))
    if "inputs" in v:
        nw = v["inputs"]
        cells.append(f"{'✓' if nw['met'] == nw['of'] else '✗'} {nw['met']}/{nw['of']}")
    else:
        cells.append("n/a")
    cells.append("; ".join(row["notes"]))
    return "| " + " | ".join(c.replace("|", "/") for c in cells) + " |"


def table_md(rows: list[dict], caption: str) -> str:
    head = "| " + " | ".join(HEADER) + " |"
    lines = [caption, "", head, "|" + "---|" * len(HEADER)]
    lines += [row_md(r) for r in rows]
    judged = [r for r in rows if r["targets_met"] is not None]
    met = sum(bool(r["targets_met"]) for r in judged)
    worse = sum(r["never_worse"] is False for r in rows)
    lines += [
        "",
        f"Targets met on every seed: {met} of {len(judged)} rows judged ({len(rows)} rows); "
        f"worse than an input over 10 m on some seed: {worse} rows.",
    ]
    return "\n".join(lines) + "\n"


def _mean_of(rows: list[dict], method: str, key: str) -> float:
    vals = [r["metrics"][method][key]["mean"] for r in rows]
    vals = [v for v in vals if v is not None and math.isfinite(v)]
    return float(np.mean(vals)) if vals else math.nan


def summary_md(rows: list[dict]) -> str:
    """The short tables (the README's): per real log and drift level the mean over its
    error models and seeds; per world and wheels the row itself. Odometry, scan matching
    alone and pcslam side by side; the wide table has every method, spread and verdict."""
    logs: dict[tuple[str, str], list[dict]] = {}
    worlds = []
    for r in rows:
        if r["kind"] == "log":
            logs.setdefault((r["input"], r["level"]), []).append(r)
        else:
            worlds.append(r)
    out = []
    if logs:
        out += [
            "| log | drift | seeds | odometry RPE 10 m | scan matching RPE 10 m "
            "| pcslam RPE 1 m | pcslam RPE 10 m | pcslam ATE al. |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for (name, level), rs in logs.items():
            cells = [
                _mean_of(rs, "odometry", "rpe10"),
                _mean_of(rs, "scan_matching", "rpe10"),
                *(_mean_of(rs, "pcslam", k) for k in METRICS),
            ]
            seeds = len(rs[0]["seeds"])
            out.append(
                f"| {name} | {level} | {seeds} | " + " | ".join(f"{c:.3f}" for c in cells) + " |"
            )
    if worlds:
        out += ["", "| world | wheels | seeds | dead reckoning ATE | scan matching RPE 10 m "]
        out[-1] += "| pcslam RPE 10 m | pcslam ATE | ATE target | mesh F@10cm |"
        out.append("|---|---|---|---|---|---|---|---|---|")
        for r in worlds:
            mesh = "–" if r["mesh_fscore_10cm"] is None else f"{r['mesh_fscore_10cm']['mean']:.3f}"
            cells = [
                _mean_of([r], "odometry", "ate"),
                _mean_of([r], "scan_matching", "rpe10"),
                _mean_of([r], "pcslam", "rpe10"),
                _mean_of([r], "pcslam", "ate"),
                r["ate_limit"]["mean"] if r["ate_limit"]["mean"] is not None else math.nan,
            ]
            out.append(
                f"| {r['input']} | {r['level']} | {len(r['seeds'])} | "
                + " | ".join(f"{c:.3f}" for c in cells)
                + f" | {mesh} |"
            )
    return "\n".join(out).lstrip("\n") + "\n"


def merged_runs(paths: list[Path]) -> tuple[list[dict], list[str]]:
    """The runs of earlier JSON files of this bench (seeds or inputs run apart, on other
    machines), one per (input, level, model, seed): a later file's run replaces an
    earlier's. Returns them and the files' commits."""
    import json

    from pcslam import PcslamError

    runs: dict[tuple, dict] = {}
    commits = []
    for path in paths:
        try:
            doc = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise PcslamError(f"{path}: cannot read a matrix JSON ({exc})") from exc
        if not isinstance(doc, dict) or doc.get("schema") != SCHEMA:
            raise PcslamError(f"{path}: not a {SCHEMA} file (written by matrix.py --json)")
        commits.append(str(doc.get("commit")))
        for r in doc["runs"]:
            runs[(r["input"], r["level"], r["model"], r["seed"])] = r
    return list(runs.values()), commits


# --------------------------------------------------------------------------- main


def _drift_specs(models: list[str], levels: list[int]) -> dict:
    return {
        level: {m: [x.spec() for x in drift_models(m, **DRIFTS[level])] for m in models}
        for level in (list(DRIFTS)[i] for i in levels)
    }


def run_all(
    todo: list[dict], n_jobs: int, scheduler: str | None = None
) -> tuple[list[dict], list[dict]]:
    """Every job, on a local Dask cluster of ``n_jobs`` worker processes or on the cluster
    of ``scheduler`` (:func:`pcslam.batch.run_tasks`; here, one after the other, for one
    job and no scheduler).

    Returns the runs that finished, in the order of ``todo``, and the jobs that raised
    (each with its error): one broken run costs its row, not the hours of the others.
    """
    from pcslam.batch import ScriptTask, run_tasks

    results: list[dict | None] = [None] * len(todo)
    failed: dict[int, dict] = {}
    t0 = time.perf_counter()

    def done(i: int, r: dict) -> None:
        results[i] = r
        m = r["methods"]
        left = len(todo) - len(failed) - sum(x is not None for x in results)
        _peers.log(
            f"{r['input']} {r['level']} {r['model']} seed {r['seed']}: {r['frames']} frames, "
            f"RPE 10 m odometry {_num(m['odometry']['rpe10'])} / KISS-ICP "
            f"{_num(m['kiss_icp']['rpe10'])} / scan matching {_num(m['scan_matching']['rpe10'])}"
            f" / pcslam {_num(m['pcslam']['rpe10'])} m, ATE al. {_num(m['pcslam']['ate_aligned'])}"
            f" m, {_num(r['rtf'])}x real time ({r['job_s']:.0f} s; {left} runs left, "
            f"{time.perf_counter() - t0:.0f} s so far)"
        )

    def finished(outcome) -> None:
        i = outcome.index
        if outcome.ok:
            done(i, outcome.value)
            return
        # A worker's error, a dead worker, or (one job) this process's: reported, and the
        # bench goes on.
        job = {k: todo[i][k] for k in ("input", "level", "model", "seed")}
        failed[i] = {**job, "error": outcome.error}
        _peers.log(f"FAILED {job}: {(outcome.traceback or outcome.error).strip()}")

    # Run here, the job function is this module's (as a test may have replaced it); on
    # workers, this file's, loaded by path (it is no module they could import).
    here = n_jobs <= 1 and scheduler is None
    fn = run_job if here else ScriptTask(__file__, "run_job")
    run_tasks(
        fn, todo, scheduler=scheduler, workers=max(n_jobs, 1), on_done=finished, label="matrix"
    )
    return [r for r in results if r is not None], [failed[i] for i in sorted(failed)]


def present(names: list[str], data: Path) -> list[str]:
    """The inputs of ``names`` whose data is in ``data`` (the worlds need none); each left
    out is said."""
    out = []
    for name in names:
        need = INPUTS[name].needs()
        if need is not None and not (data / need).is_file():
            _peers.log(f"{name}: {data / need} absent, left out")
            continue
        out.append(name)
    return out


#: What a row of the table is, in its caption.
ROWS_ARE = (
    "Each row: the mean over its seeds (min–max). RPE: translation RMSE over 1 m and 10 m; "
    "ATE al.: after an SE(2) alignment; real logs against their corrected poses."
)


def _run(args, sections: dict, seeds: list[int], levels: list[int], head: str):
    """The runs ``args`` ask for (the inputs whose data is present): ``(runs, failed,
    caption)``."""
    inputs = present(args.inputs, args.data)
    todo = jobs(inputs, seeds, levels, args.models, args.quick, sections, args.data)
    _peers.log(f"{len(todo)} runs: {', '.join(inputs)}")
    load0 = os.getloadavg()[1]
    runs, failed = run_all(todo, args.jobs, args.scheduler)
    caption = (
        f"Benchmark matrix{' (--quick)' if args.quick else ''}: seeds "
        f"{' '.join(map(str, seeds))}; overrides {' '.join(args.set) or 'none'}; commit {head}; "
        f"{_peers.machine()}; --jobs {args.jobs}"
        + (" (the runs' timings share the cores)" if args.jobs > 1 else "")
        + (f"; on the Dask cluster at {args.scheduler}" if args.scheduler else "")
        + f". {ROWS_ARE} Load average (5 min) {load0:.1f} at the start, "
        f"{os.getloadavg()[1]:.1f} at the end on {os.cpu_count()} cores."
    )
    return runs, failed, caption


def main(argv: list[str] | None = None) -> int:
    ap = _peers.parser(__doc__)
    ap.add_argument(
        "--inputs", nargs="+", default=list(INPUTS), choices=list(INPUTS), metavar="NAME",
        help=f"a subset of: {' '.join(INPUTS)} (default: all)",
    )  # fmt: skip
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2], help="default: 0 1 2")
    ap.add_argument(
        "--levels", nargs="+", type=int, default=[0, 1], choices=[0, 1],
        help="drift levels: 0 = 2%%/1°/m and the default wheels, 1 = 5%%/3°/m and wheels x4",
    )  # fmt: skip
    ap.add_argument(
        "--models", nargs="+", default=list(MODELS), choices=list(MODELS),
        help="the real logs' drift models (default: all)",
    )  # fmt: skip
    ap.add_argument(
        "--quick", action="store_true",
        help="one seed (the first), one level (the first), the logs' first scans and the "
        "worlds' first seconds: a few minutes",
    )  # fmt: skip
    ap.add_argument("--jobs", type=int, default=1, help="runs at a time, in worker processes")
    ap.add_argument(
        "--scheduler", default=None, metavar="tcp://HOST:PORT",
        help="run on the Dask cluster of this scheduler instead of --jobs local processes "
        "(its workers need this checkout at the same path, and --data)",
    )  # fmt: skip
    ap.add_argument(
        "--out", type=Path, default=REPO / "runs" / "bench" / "matrix.md",
        help="the table (.md; default runs/bench/matrix.md)",
    )  # fmt: skip
    ap.add_argument("--json", type=Path, default=None, help="default: beside --out, .json")
    ap.add_argument("--overwrite", action="store_true", help="replace --out / --json if they exist")
    ap.add_argument(
        "--set", nargs="*", default=[], metavar="SECTION.KEY=VALUE",
        help="config overrides for every run, e.g. slam.wheel_calibration=false",
    )  # fmt: skip
    ap.add_argument("--data", type=Path, default=DATA, help=f"real data folder (default {DATA})")
    ap.add_argument(
        "--merge", nargs="+", type=Path, default=None, metavar="JSON",
        help="run nothing: the tables of the runs in these earlier --json files (e.g. seeds "
        "run apart or on other machines); --inputs, --seeds, ... are then ignored",
    )  # fmt: skip
    args = ap.parse_args(argv)

    from pcslam import ConfigError, PcslamError
    from pcslam.config import PcslamConfig, override, parse_assignments
    from pcslam.io.atomic import write_text

    json_path = args.json if args.json is not None else args.out.with_suffix(".json")
    for path in (args.out, json_path):
        if path.exists() and not args.overwrite:
            ap.exit(2, f"error: {path} exists; pass --overwrite to replace it or another --out\n")
    try:  # a bad override stops here, not in every run
        sections = parse_assignments(args.set)
        checked = override(PcslamConfig(), **sections)
    except ConfigError as exc:
        ap.exit(2, f"error: {exc}\n")
    if checked.dataset.corrupt.enabled:
        ap.exit(
            2, "error: the bench drifts the logs' odometry itself; drop dataset.corrupt.enabled\n"
        )
    levels = sorted(set(args.levels))[:1] if args.quick else sorted(set(args.levels))
    head = _peers.commit()
    if args.merge:
        try:
            runs, commits = merged_runs(args.merge)
        except PcslamError as exc:
            ap.exit(2, f"error: {exc}\n")
        failed = []
        seeds = sorted({r["seed"] for r in runs})
        caption = (
            f"Benchmark matrix, merged from {' '.join(map(str, args.merge))} (commits "
            f"{' '.join(dict.fromkeys(commits))}): seeds {' '.join(map(str, seeds))}. " + ROWS_ARE
        )
    else:
        seeds = args.seeds[:1] if args.quick else args.seeds
        runs, failed, caption = _run(args, sections, seeds, levels, head)
    rows = aggregate(runs)
    table = table_md(rows, caption) + "\nIn short:\n\n" + summary_md(rows)
    if failed:
        table += (
            "\nFailed runs (no figures): "
            + "; ".join(
                f"{f['input']} {f['level']} {f['model']} seed {f['seed']}: {f['error']}"
                for f in failed
            ).replace("|", "/")
            + "\n"
        )
    print(table, end="", flush=True)
    doc = {
        "schema": SCHEMA,
        "commit": head,
        "machine": _peers.machine(),
        "command": ["scripts/bench/matrix.py", *(sys.argv[1:] if argv is None else argv)],
        "quick": args.quick,
        "seeds": seeds,
        "overrides": list(args.set),
        "jobs": args.jobs,
        "targets": TARGETS,
        "drifts": _drift_specs(args.models, levels),
        "wheels": {list(WHEELS)[i]: WHEELS[list(WHEELS)[i]] for i in levels},
        "kiss_icp": _peers.KISS_ICP_SETTINGS,
        "rows": rows,
        "runs": runs,
        "failed": failed,
        "table": table,
    }
    import json

    args.out.parent.mkdir(parents=True, exist_ok=True)
    json_path.parent.mkdir(parents=True, exist_ok=True)
    write_text(json_path, json.dumps(_plain(doc), indent=1, allow_nan=False) + "\n")
    write_text(args.out, table)
    _peers.log(f"wrote {args.out} and {json_path}")
    return 1 if failed else 0


def _plain(x):
    """JSON-ready: NaN and infinities as null, numpy scalars as Python numbers."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


if __name__ == "__main__":
    sys.exit(main())
