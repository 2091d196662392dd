"""``run(config) -> RunResult``: the named steps of a run, in order.

simulate (for a world) -> record the bag -> slam (on the bag, as on a real robot's) ->
map (registered cloud, occupancy grid) -> mesh -> evaluate -> export -> report.
Each step is a function here taking plain data, so each can run alone; ``run`` calls them
in order and writes one folder. Ground truth is optional after ``simulate``: a dataset
without it gets every product, and the metrics that need truth are left out.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from pcslam import PcslamError
from pcslam.config import PcslamConfig, WorldConfig, save_config
from pcslam.datasets import open_dataset, write_bag
from pcslam.evaluation import ate, nees
from pcslam.evaluation.report import evaluate_run, json_ready
from pcslam.geometry.lines import unique_lines
from pcslam.io.atomic import write_text
from pcslam.io.runfolder import MANIFEST, RunFolder, updating
from pcslam.io.trajectory import write_tum
from pcslam.simulate import SimulatedRun, simulate
from pcslam.slam import SlamLoop, SlamResult, save_slam
from pcslam.types import ns_from_stamp, stamp_from_ns
from pcslam.worlds import get_world

log = logging.getLogger(__name__)

#: ``progress(step, done, total)``: a step name and how far it is.
Progress = Callable[[str, int, int], None]


@contextlib.contextmanager
def _ticked(progress: Progress | None, step: str):
    """Report a step without progress of its own as one tick: 0/1 on entry, 1/1 on exit."""
    if progress is not None:
        progress(step, 0, 1)
    yield
    if progress is not None:
        progress(step, 1, 1)


@dataclass
class RunResult:
    """What a run produced: its folder, the files by role, and the summary figures."""

    out: Path
    files: dict[str, Path] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)


def simulate_world(cfg: PcslamConfig, progress: Progress | None = None) -> SimulatedRun:
    """Load the configured world and simulate its route."""
    world = get_world(cfg.world, cfg.world_seed)
    cb = None if progress is None else (lambda d, t: progress("simulate", d, t))
    return simulate(world, cfg, progress=cb)


def is_own_bag(folder: Path) -> bool:
    """Whether ``folder`` is a bag pcslam recorded (the one kind of folder ``record`` may
    replace): ``metadata.yaml`` and our ``pcslam.yaml`` beside the storage files that
    ``metadata.yaml`` lists, and nothing else, so replacing it loses nothing of anyone's.
    """
    import yaml

    from pcslam.datasets.rosbag import METADATA_FILE

    folder = Path(folder)
    try:
        info = yaml.safe_load((folder / "metadata.yaml").read_text(encoding="utf-8"))
        listed = info["rosbag2_bagfile_information"]["relative_file_paths"]
        names = {p.name for p in folder.iterdir()}
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError):
        return False
    if not isinstance(listed, list) or not (folder / METADATA_FILE).is_file():
        return False
    return names <= {"metadata.yaml", METADATA_FILE, *map(str, listed)}


def check_bag_target(bag: Path) -> Path:
    """Raise :class:`~pcslam.OutputError` before recording unless ``bag`` can be written:
    a new path, an empty folder or a bag pcslam recorded (:func:`is_own_bag`)."""
    from pcslam.io.atomic import check_target

    return check_target(bag, kind="folder", may_replace=is_own_bag, what="pcslam")


def record(
    sim: SimulatedRun, cfg: PcslamConfig, bag: Path, progress: Progress | None = None
) -> Path:
    """Write a simulated run as a ROS 2 bag (:func:`check_bag_target` says where), its
    stamps from ``experimental.recording.start_time`` on."""
    check_bag_target(bag)
    cb = None if progress is None else (lambda d: progress("record", d, len(sim.frames)))
    rec = cfg.experimental.recording
    return write_bag(
        bag,
        sim.frames,
        extrinsics=sim.extrinsics,
        cfg=cfg.dataset,
        metadata=sim.metadata,
        total=len(sim.frames),
        progress=cb,
        stamp_offset_ns=rec.start_time * 1_000_000_000,
        compression=rec.compression,
    )


def recorded_stamps(stamps, cfg: PcslamConfig) -> np.ndarray:
    """Simulated stamps (s from 0) as :func:`record` writes them and a dataset reads them
    back: from ``experimental.recording.start_time`` on, through integer ns."""
    offset = cfg.experimental.recording.start_time * 1_000_000_000
    return np.array([stamp_from_ns(ns_from_stamp(t) + offset) for t in stamps], dtype=float)


def for_dataset(cfg: PcslamConfig, ds) -> PcslamConfig:
    """The configuration a dataset runs with: the lasers' frames named as its scans are
    stamped (the SLAM stage looks their mounts up under those names), after a check that
    the dataset has the motion input the configuration asks for; without odometry, the
    scan matcher's guess is its own last motion (there are no wheels to guess from),
    turned by the gyro's rotation where the dataset has one.

    Raises
    ------
    PcslamError — a dataset without odometry (a scan-only bag) with ``slam.odometry``
    other than ``icp``, or with ``dataset.corrupt`` (no odometry to drift).
    """
    from pcslam.config import override

    info = ds.info
    if not info.has_odometry:
        what = (
            f"{info.path}: the bag has no odometry (no Odometry topic; "
            f"dataset.topics.odom is {cfg.dataset.topics.odom})"
        )
        if cfg.dataset.corrupt.enabled:
            raise PcslamError(f"{what}, so there is none to corrupt; drop --corrupt-odometry.")
        if cfg.slam.odometry != "icp":
            raise PcslamError(
                f"{what}: only scan matching can tell its motion. Run it with --odometry "
                "icp (slam.odometry: icp), or name its odometry topic with --odom-topic."
            )
    changes: dict = {}
    if not info.has_odometry:  # each registration starts from the last one's motion
        guess = "gyro" if info.gyro else "constant_velocity"  # turned by a gyro's rotation
        changes["experimental.scan_matching.initial_guess"] = guess
    for role in ("horizontal", "vertical"):
        frame = info.scan_frames.get(role)
        ours = getattr(cfg.lasers, role).frame_id
        if frame is not None and frame != ours:
            log.info(
                "%s: the %s scans are in frame %r: their mount is looked up under that name "
                "(lasers.%s.frame_id was %r)",
                info.path,
                role,
                frame,
                role,
                ours,
            )
            changes[f"lasers.{role}.frame_id"] = frame
    return override(cfg, changes) if changes else cfg


def truth_features(world) -> tuple[np.ndarray, np.ndarray]:
    """A world's true landmarks: distinct wall lines ``(l, 2)`` and pillar centres ``(p, 2)``."""
    return unique_lines(world.walls), np.asarray(world.pillars, dtype=float).reshape(-1, 3)[:, :2]


def slam_frames(
    cfg: PcslamConfig,
    frames,
    extrinsics: dict,
    *,
    world=None,
    total: int | None = None,
    progress: Progress | None = None,
    observer=None,
) -> SlamResult:
    """Run the EKF-SLAM stage on frames. ``world`` only feeds the known association
    (``experimental.slam.association.known``); ``observer`` is handed each frame once
    estimated (:mod:`pcslam.slam.observe`: a live view)."""
    lines = points = None
    if cfg.experimental.slam.association.known:
        if world is None:
            raise PcslamError(
                "experimental.slam.association.known needs the simulated world the dataset "
                "came from."
            )
        lines, points = truth_features(world)
    slam = SlamLoop.from_config(cfg, extrinsics, truth_lines=lines, truth_points=points)
    cb = None if progress is None else (lambda d, t: progress("slam", d, t))
    return slam.run(frames, total=total, progress=cb, observer=observer)


def slam_summary(result: SlamResult) -> dict[str, Any]:
    """Figures of a SLAM result for the command line (ATE when there is ground truth)."""
    summary: dict[str, Any] = {
        "frames": int(result.stamps.size),
        "landmarks": len(result.landmarks),
        "lines": sum(lm["type"] == "line" for lm in result.landmarks),
        "points": sum(lm["type"] == "point" for lm in result.landmarks),
        "events": len(result.events),
    }
    if result.truth is not None:
        est = ate(result.truth, result.poses)
        dr = ate(result.truth, result.odometry)
        summary["ate_rmse_m"] = round(est["rmse"], 4)
        summary["ate_dead_reckoning_m"] = round(dr["rmse"], 4)
        summary["mean_nees"] = round(float(nees(result.truth, result.poses, result.covs).mean()), 2)
    return summary


def run_slam(
    cfg: PcslamConfig,
    dataset: str | Path,
    out: str | Path,
    progress=None,
    *,
    overwrite: bool = False,
    command: list[str] | None = None,
    viz=None,
):
    """``pcslam slam``: open a dataset, run SLAM, write the results into the folder ``out``.

    A dataset with a reference trajectory (a CARMEN log's laser poses) also gets
    ``reference.tum`` beside the estimate, for ``pcslam evaluate OUT -r OUT/reference.tum``.
    The folder is written as :func:`run`'s is (whole, with ``run.json``; ``overwrite``
    replaces an earlier one of pcslam). ``viz`` (:class:`pcslam.viz.Viz`) is shown the
    run as it goes. Returns the result and the files by role.
    """
    ds = open_dataset(dataset, cfg.dataset, seed=cfg.seed)
    cfg = for_dataset(cfg, ds)
    world = None
    if cfg.experimental.slam.association.known:
        world = dataset_world(ds, cfg)
        if world is None:
            raise PcslamError(
                f"{dataset}: no world recorded with this dataset, so 'known' association "
                "cannot look up the true landmarks; use --association nn or jcbb."
            )
    with RunFolder(out, overwrite=overwrite, command=command, what="pcslam slam") as folder:
        folder.info["dataset"] = str(dataset)
        folder.info["world"] = json_ready((ds.info.metadata or {}).get("world"))
        folder.stage("slam")
        result = slam_frames(
            cfg,
            ds.frames(),
            ds.info.extrinsics,
            world=world,
            total=ds.info.n_scans,
            progress=progress,
            observer=None if viz is None else viz.attach(cfg, ds.info.extrinsics),
        )
        if viz is not None:
            viz.products(result)
        files = save_slam(result, folder.path, cfg)
        if "results_mcap" in cfg.export.formats:
            files["results"] = write_results(folder.path, result, cfg, ds)
        if result.truth is None and hasattr(ds, "reference"):
            ref_stamps, ref_poses = ds.reference()
            files["reference"] = write_tum(folder.path / "reference.tum", ref_stamps, ref_poses)
    files = {k: folder.final_path(v) for k, v in files.items()}
    files["manifest"] = folder.final / MANIFEST
    result.summary = slam_summary(result)
    return result, files


def write_results(out: Path, slam: SlamResult, cfg: PcslamConfig, ds, maps=None) -> Path:
    """``results.mcap`` in a run folder: the estimate, its map, cloud and landmarks as
    ROS 2 messages (:func:`pcslam.io.results_bag.write_results_bag`)."""
    from pcslam.io.results_bag import write_results_bag

    return write_results_bag(out / "results.mcap", slam, cfg, ds.info.extrinsics, maps=maps)


def dataset_world(ds, cfg: PcslamConfig):
    """The simulated world a dataset was recorded in (from its metadata), or None."""
    meta = ds.info.metadata or {}
    spec = meta.get("world") or {}
    name = spec.get("name")
    if name is None:
        return None
    seed = spec.get("seed", cfg.world_seed)
    try:
        return get_world(WorldConfig(name=name), seed if seed is not None else 0)
    except PcslamError:
        return None


@dataclass
class MapProducts:
    """What the mapping step made.

    Attributes
    ----------
    cloud : RegisteredCloud — the cloud placed by ``poses`` (voxel-downsampled).
    poses : (k, 3) float — the poses that placed it (``choice``).
    choice : str — ``"online"``, ``"relocalised"`` or ``"smoothed"``.
    candidates : dict name -> (k, 3) float — every pose set that was computed.
    clouds : dict name -> RegisteredCloud — the cloud of each candidate that was built.
    occupancy : OccupancyGrid — from the horizontal scans placed by ``poses``.
    observed : RegisteredCloud or None — the observed true surface (noise-free hits from
        the true poses), when the dataset has truth and the world is known.
    """

    cloud: Any
    poses: np.ndarray
    choice: str
    candidates: dict[str, np.ndarray]
    clouds: dict[str, Any]
    occupancy: Any
    observed: Any = None


def build_map(
    cfg: PcslamConfig,
    ds,
    slam: SlamResult,
    *,
    world=None,
    progress: Progress | None = None,
    frames: list | None = None,
) -> MapProducts:
    """The mapping step: relocalise or smooth (as configured), register the cloud(s), build
    the grid.

    With ground truth and a known world and ``experimental.mapping.score_both``, the online and the
    relocalised pose sets (and the configured one) are registered so the evaluation can
    score them; the configured one is the product.
    The dataset's frames are held in memory (up to five passes use them: relocalisation,
    the clouds, the observed surface, the grid; ~60 MB for the office route): ``frames``
    when given (those the SLAM stage read), else the dataset is read here.
    """
    from pcslam.mapping import register_from_config
    from pcslam.mapping.occupancy import occupancy_from_config

    mcfg, grid = cfg.mapping, cfg.experimental.mapping
    frames = list(ds.frames()) if frames is None else frames
    ext = ds.info.extrinsics
    have_truth = slam.truth is not None and world is not None
    # The graph back end's path already holds what was seen after each pose (its loop
    # closures); a second pass against the filter's landmark map would place the scans
    # in the filter's own, drifting frame again.
    choice = "online" if cfg.slam.backend == "graph" else mcfg.poses
    wanted = {choice}
    if have_truth and grid.score_both and choice != "online":
        wanted |= {"online", "relocalised"}
    candidates = {"online": slam.poses}

    def cloud(name: str):
        with _ticked(progress, f"cloud {name[:5]}"):
            return register_from_config(cfg, frames, candidates[name], slam.stamps, ext, z=slam.z)

    # The relocalisation (a Python-bound filter pass) runs in a worker process where the
    # machine has a core for it, while this process casts the observed surface and places
    # the online cloud, which need nothing re-estimated; the grid then runs in a thread
    # beside the product's cloud. The same functions on the same inputs: the products do
    # not depend on where they ran.
    job = None
    if "relocalised" in wanted:
        cb = None if progress is None else (lambda d, t: progress("relocalise", d, t))
        job = _relocalisation(cfg, frames, ext, slam, cb)
    observed = None
    if have_truth:
        with _ticked(progress, "observed surface"):
            observed = observed_surface(cfg, world, frames, slam.truth, slam.stamps, slam.z, ext)
    clouds = {"online": cloud("online")} if "online" in wanted else {}
    if "smoothed" in wanted:
        candidates["smoothed"] = smoothed_poses(cfg, frames, ext, slam, progress)
    if job is not None:
        candidates["relocalised"] = job()
    poses = candidates[choice]

    def grid_of():
        with _ticked(progress, "occupancy"):
            return occupancy_from_config(cfg, frames, poses, ext, stamps=slam.stamps)

    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="pcslam-map") as pool:
        grid_job = pool.submit(grid_of)
        clouds.update({name: cloud(name) for name in sorted(wanted - set(clouds))})
        grid = grid_job.result()
    return MapProducts(
        cloud=clouds[choice],
        poses=poses,
        choice=choice,
        candidates=candidates,
        clouds=clouds,
        occupancy=grid,
        observed=observed,
    )


def _lean_result(slam: SlamResult, *, inputs: bool) -> SlamResult:
    """``slam`` without its per-frame records (covariances, log, sightings, matches; and
    its kept inputs unless ``inputs``): what a worker process is sent."""
    return dataclasses.replace(
        slam,
        covs=slam.covs[:0],
        log={},
        sightings=slam.sightings[:0],
        matches=slam.matches[:0],
        inputs=slam.inputs if inputs else None,
    )


def _relocalisation(cfg: PcslamConfig, frames, extrinsics, slam: SlamResult, progress):
    """Start the relocalisation of ``slam`` (:func:`pcslam.slam.relocalise`); returns a
    function giving its poses. In a worker process (:class:`pcslam.parallel.ProcessJob`)
    when ``slam.workers`` allows more than one process (``auto``: a usable second core,
    a guarded main script, :data:`~pcslam.config.AUTO_SIDE_WORKERS_MIN_FRAMES` frames:
    its start and the frames' transfer then cost less than the overlap gains), else here
    when called."""
    from pcslam.parallel import ProcessJob
    from pcslam.slam import relocalise

    n = len(frames)
    if not cfg.slam.side_worker(n, "relocalisation"):
        return lambda: relocalise(cfg, frames, extrinsics, slam, total=n, progress=progress)
    # The worker gets what relocalise reads: the frames without the horizontal scans and
    # the truth (their replayed inputs stand for the scans), the result's map and inputs.
    sent = [dataclasses.replace(f, scan_h=None, truth=None) for f in frames]
    lean = _lean_result(slam, inputs=True)
    job = ProcessJob(
        relocalise,
        cfg,
        sent,
        extrinsics,
        lean,
        total=len(frames),
        progress=progress,
        name="relocalisation",
    )
    return job.result


def smoothed_poses(
    cfg: PcslamConfig, frames, extrinsics, slam: SlamResult, progress: Progress | None = None
) -> np.ndarray:
    """The run smoothed (:func:`pcslam.ekf.smoother.smooth_run`), with the scans' loop
    closures (:func:`pcslam.mapping.loops.find_loops`, found again from each smoothed
    path ``loops.rounds`` times) when ``loops.enabled``; what each pass did is logged."""
    from pcslam.ekf.smoother import smooth_run

    loops = cfg.experimental.loops
    if not loops.enabled:
        with _ticked(progress, "smooth"):
            out = smooth_run(slam)
        log.info("smoothed: %s", out.summary())
        return out.poses
    from pcslam.mapping.loops import find_loops
    from pcslam.slam import horizontal_mount

    mount = horizontal_mount(cfg, extrinsics)
    poses = slam.poses
    for r in range(loops.rounds):
        step = f"loops {r + 1}/{loops.rounds}"
        cb = None if progress is None else (lambda d, t, s=step: progress(s, d, t))
        found = find_loops(frames, poses, slam.stamps, mount, loops, progress=cb)
        with _ticked(progress, f"smooth {r + 1}/{loops.rounds}"):
            out = smooth_run(slam, loops=found.factors, loop_cauchy=loops.cauchy)
        log.info("%s: %s; smoothed: %s", step, found.summary(), out.summary())
        poses = out.poses
    return poses


def observed_surface(cfg: PcslamConfig, world, frames, truth, stamps, z, extrinsics):
    """The observed true surface the cloud and mesh are scored against: the frames' beams
    cast noise-free on the world from the true poses (``mapping`` scanners and voxel)."""
    from pcslam.mapping import truth_hits

    return truth_hits(
        world,
        truth,
        stamps,
        frames,
        extrinsics,
        z=z,
        horizontal=cfg.experimental.mapping.horizontal,
        vertical=True,
        voxel_size=cfg.mapping.voxel_size,
    )


def build_mesh(cfg: PcslamConfig, cloud, progress: Progress | None = None):
    """The meshing step: the configured method on a registered cloud -> SurfaceMesh."""
    from pcslam.meshing import Mesher

    with _ticked(progress, "mesh"):
        return Mesher(cfg.meshing, cfg.experimental.meshing)(cloud.points, cloud.origins)


def evaluate_products(
    cfg: PcslamConfig,
    out: Path,
    slam: SlamResult,
    maps: MapProducts | None,
    mesh,
    *,
    world=None,
    reference: Path | None = None,
    shown_as: Path | None = None,
) -> dict[str, Any]:
    """The evaluation step: every metric the available truth allows.

    Trajectory (against the truth in the log, or ``reference``), landmark map, both
    clouds and the mesh (against ``world`` and the observed true surface). ``shown_as``:
    the folder's name in the metrics (its final one, when ``out`` is temporary).
    """
    from pcslam.evaluation.landmarks import map_error
    from pcslam.scoring import cloud_metrics, mesh_metrics

    ecfg = cfg.evaluation
    samples = cfg.experimental.evaluation.samples
    metrics: dict[str, Any] = {}
    if slam.truth is not None or reference is not None:
        metrics["trajectory"] = evaluate_run(out, reference, shown_as=shown_as)
    if world is not None:
        wv, wt = _world_arrays(world)
        lines, points = truth_features(world)
        metrics["landmarks"] = map_error(slam.landmarks, lines, points)
        if maps is not None and maps.observed is not None:
            obs = maps.observed.points
            opts = {"taus": ecfg.taus, "n_samples": samples, "seed": cfg.seed}
            metrics["cloud"] = {
                name: cloud_metrics(c.points, wv, wt, obs, **opts)
                for name, c in sorted(maps.clouds.items())
            }
            metrics["cloud"]["used"] = maps.choice
            if mesh is not None:
                metrics["mesh"] = mesh_metrics(mesh.vertices, mesh.triangles, wv, wt, obs, **opts)
    if mesh is not None:
        # (its time is in summary.json: the metrics of one config and seed are the same
        # on every run)
        info = mesh.info
        metrics.setdefault("mesh", {}).update(
            method=info.get("method"),
            vertices=mesh.n_vertices,
            triangles=mesh.n_triangles,
            edge_manifold=info.get("edge_manifold"),
        )
        if "simplify" in info:  # what it was decimated from, and within what
            simp = info["simplify"]
            metrics["mesh"]["simplify"] = {
                "input_triangles": simp["input_triangles"],
                "scatter_rms_m": simp["scatter_rms_m"],
            }
    if maps is not None and slam.truth is not None:
        for name in ("relocalised", "smoothed"):
            if name in maps.candidates:
                metrics[f"{name}_ate"] = ate(slam.truth, maps.candidates[name])
    return metrics


def _world_arrays(world) -> tuple[np.ndarray, np.ndarray]:
    return (
        np.asarray(world.mesh.vertices, dtype=float),
        np.asarray(world.mesh.faces, dtype=np.int64),
    )


def mesh_view(mesh, world, max_triangles: int):
    """The mesh as the report draws it: decimated, each vertex coloured by the mean exact
    distance to the world mesh of the vertices merged into it (the distance of a merged
    vertex itself would show where decimation cut corners, not where the mesh is wrong).
    ``(vertices, triangles, errors)``, or None without a world.
    """
    if mesh is None or world is None:
        return None
    from pcslam.report.figures import decimate_mesh
    from pcslam.scoring import point_mesh_distance

    err = point_mesh_distance(np.asarray(mesh.vertices, dtype=float), *_world_arrays(world))
    return decimate_mesh(mesh.vertices, mesh.triangles, err, max_triangles)


@dataclass
class ExportInputs:
    """What the export writers read: the run's products and, to colour the mesh by its
    error, the true surface (``(vertices, triangles)``, or None without one)."""

    out: Path
    slam: SlamResult
    maps: MapProducts | None
    mesh: Any
    cfg: PcslamConfig
    truth_mesh: tuple[np.ndarray, np.ndarray] | None = None


def mesh_colours(
    vertices: np.ndarray, truth_mesh: tuple[np.ndarray, np.ndarray] | None
) -> tuple[np.ndarray, dict[str, Any]]:
    """Vertex colours for a mesh file, ``((v, 3) uint8, what they mean)``: viridis over
    each vertex's distance to the true surface where there is one (0 to its 95th
    percentile, the scale of the report's mesh figure), else over its height (2nd to
    98th percentile)."""
    import matplotlib

    v = np.asarray(vertices, dtype=float)
    if truth_mesh is not None:
        from pcslam.scoring import point_mesh_distance

        value = point_mesh_distance(v, *truth_mesh)
        lo, hi = 0.0, float(np.quantile(value, 0.95)) if len(value) else 1.0
        what = "distance to the true surface, m"
    else:
        value = v[:, 2]
        lo, hi = (float(x) for x in np.quantile(value, [0.02, 0.98])) if len(v) else (0, 1)
        what = "height (z), m"
    t = np.clip((value - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
    rgb = matplotlib.colormaps["viridis"](t)[:, :3]
    extras = {"colour": what, "colour_map": "viridis", "colour_range": [lo, hi]}
    return np.round(rgb * 255.0).astype(np.uint8), extras


def _mesh_file(ext: str) -> Callable[[ExportInputs], dict[str, Path]]:
    def write(job: ExportInputs) -> dict[str, Path]:
        from pcslam.io.mesh import write_mesh

        if job.mesh is None:
            return {}
        colours = extras = None
        if ext == "glb":  # the format people look at: coloured, and told what by
            colours, extras = mesh_colours(job.mesh.vertices, job.truth_mesh)
        path = write_mesh(
            job.out / f"mesh.{ext}",
            job.mesh.vertices,
            job.mesh.triangles,
            vertex_colors=colours,
            extras=extras,
        )
        return {f"mesh_{ext}": path}

    return write


def _cloud_file(ext: str) -> Callable[[ExportInputs], dict[str, Path]]:
    def write(job: ExportInputs) -> dict[str, Path]:
        from pcslam.io.cloud import write_registered_cloud

        if job.maps is None:
            return {}
        return {f"cloud_{ext}": write_registered_cloud(job.out / f"cloud.{ext}", job.maps.cloud)}

    return write


def _map_files(job: ExportInputs) -> dict[str, Path]:
    from pcslam.io.rosmap import write_ros_map

    if job.maps is None:
        return {}
    pgm, yml = write_ros_map(
        job.out / "map.pgm",
        job.maps.occupancy,
        occupied_thresh=job.cfg.experimental.mapping.occupied_thresh,
        free_thresh=job.cfg.experimental.mapping.free_thresh,
    )
    return {"map_pgm": pgm, "map_yaml": yml}


def _mesh_name(name: str) -> str:
    """``mesh_glb`` -> ``mesh.glb``."""
    return name.replace("_", ".", 1)


def _landmarks_csv(job: ExportInputs) -> dict[str, Path]:
    from pcslam.io.landmarks import write_landmarks_csv

    return {"landmarks_csv": write_landmarks_csv(job.out / "landmarks.csv", job.slam.landmarks)}


#: The writer of each name of ``export.formats`` (:data:`pcslam.config.EXPORT_FORMATS`):
#: ``writer(ExportInputs) -> {role: path}``. A format named in the config with no writer
#: here is skipped; ``results_mcap`` is written by :func:`write_results` after the report
#: (it needs the run's dataset for the mounts).
EXPORTERS: dict[str, Callable[[ExportInputs], dict[str, Path]]] = {
    **{f"mesh_{ext}": _mesh_file(ext) for ext in ("ply", "glb", "obj", "stl")},
    **{f"cloud_{ext}": _cloud_file(ext) for ext in ("laz", "ply", "las", "pcd")},
    "map": _map_files,
    "landmarks_csv": _landmarks_csv,
}


def export_products(
    out: Path,
    slam: SlamResult,
    maps: MapProducts | None,
    mesh,
    cfg: PcslamConfig,
    truth_mesh: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict[str, Path]:
    """The export step: the files ``cfg.export.formats`` names, each by its writer in
    :data:`EXPORTERS`; ``truth_mesh`` colours the GLB by error. Returns them by role."""
    job = ExportInputs(out, slam, maps, mesh, cfg, truth_mesh)
    files: dict[str, Path] = {}
    for name in cfg.export.formats:
        writer = EXPORTERS.get(name)
        if writer is None:
            log.debug("export format %s has no writer in this installation; skipped", name)
            continue
        files.update(writer(job))
    return files


def _timed_export(out, slam, maps, mesh, cfg, truth_mesh) -> tuple[dict[str, Path], float]:
    """:func:`export_products` and its duration, s (a worker process's job)."""
    start = time.perf_counter()
    files = export_products(out, slam, maps, mesh, cfg, truth_mesh)
    return files, time.perf_counter() - start


def _start_export(out, slam: SlamResult, maps, mesh, cfg: PcslamConfig, world=None):
    """Start the exports; returns a function giving ``(files, seconds)``.

    They need nothing the evaluation and the report make, and neither of those reads
    them, so on a long run they go to a worker process (numpy, trimesh and laspy writers:
    Python-bound in part, so a thread would wait for the report's matplotlib) while this
    process evaluates and reports; otherwise they run here when the function is called.
    ``world``: the true world the mesh is coloured against, or None.
    """
    from pcslam.parallel import ProcessJob

    truth_mesh = None if world is None else _world_arrays(world)
    if not cfg.slam.side_worker(slam.stamps.size, "exports"):
        return lambda: _timed_export(out, slam, maps, mesh, cfg, truth_mesh)
    # What export_products reads: the map, the landmarks, the mesh.
    lean_slam = _lean_result(slam, inputs=False)
    lean_maps = None
    if maps is not None:
        lean_maps = dataclasses.replace(maps, candidates={}, clouds={}, observed=None)
    return ProcessJob(
        _timed_export, out, lean_slam, lean_maps, mesh, cfg, truth_mesh, name="export"
    ).result


def write_run_report(
    out: Path,
    cfg: PcslamConfig,
    slam: SlamResult,
    metrics: dict[str, Any],
    *,
    title: str,
    world=None,
    maps: MapProducts | None = None,
    mesh=None,
    extrinsics: dict | None = None,
) -> tuple[Path, list[str]]:
    """The report step: figures (PNGs in ``figures/``) and one self-contained report.html.

    Returns the report's path and its figures' names in page order (what
    :func:`refresh_report` needs to draw the page again from the files).
    """
    from pcslam.config import dump_config
    from pcslam.report.figures import build_figures
    from pcslam.report.html import write_report

    view = mesh_view(mesh, world, cfg.experimental.evaluation.view_triangles)
    if view is None and mesh is not None:  # no world to score it: the 3D view shows it
        view = (mesh.vertices, mesh.triangles)
    names: list[str] = []

    def figures():
        figs = build_figures(
            slam,
            world=world,
            occupancy=None if maps is None else maps.occupancy,
            mesh=view,
            cloud=None if maps is None else maps.cloud.points,
            extrinsics=extrinsics,
            cfg=cfg,
        )
        names.extend(figs)
        return figs

    # The page shows what metrics.json holds (NaN as n/a), so refresh_report draws it again
    # from the files alike.
    page = write_report(
        out,
        title=title,
        metrics=json_ready(metrics),
        config_text=dump_config(cfg, experimental=True),
        figures=figures,
    )
    return page, names


#: What ``pcslam evaluate`` writes into a run folder (beside the run's own metrics.json).
EVALUATION_FILE = "evaluation.json"


def report_metrics(folder: Path) -> dict[str, Any]:
    """The metrics a run folder's report shows: its ``metrics.json``, and the latest
    ``pcslam evaluate`` (``evaluation.json``) as the section ``evaluation``."""
    metrics: dict[str, Any] = {}
    for name, key in (("metrics.json", None), (EVALUATION_FILE, "evaluation")):
        path = folder / name
        if path.is_file():
            try:
                data = json.loads(path.read_text(encoding="utf-8"))
            except (UnicodeDecodeError, ValueError) as exc:
                raise PcslamError(
                    f"{path}: not valid JSON ({exc}); the run folder is damaged, run it again."
                ) from None
            if key is None:
                metrics.update(data)
            else:
                metrics[key] = data
    return metrics


def evaluate_folder(
    run_dir: str | Path, reference: str | Path | None = None, *, max_dt: float = 0.01
) -> tuple[dict[str, Any], dict[str, Path]]:
    """``pcslam evaluate``: score a run folder (:func:`~pcslam.evaluation.report.evaluate_run`)
    and add the scores to it, removing nothing: ``evaluation.json`` (the latest
    evaluation; the run's own ``metrics.json`` is kept as the run wrote it), its report
    drawn again with the evaluation, its ``run.json`` updated.

    Returns the metrics and the files written by role.
    """
    from pcslam.io.atomic import check_target

    run_dir = Path(run_dir)
    target = run_dir / EVALUATION_FILE
    if run_dir.is_dir():
        check_target(target, kind="file", what="pcslam evaluate")
    metrics = evaluate_run(run_dir, reference, max_dt=max_dt)
    with updating(run_dir, "evaluate") as written:
        files = {"evaluation": write_text(target, json.dumps(metrics, indent=1) + "\n")}
        page = refresh_report(run_dir)
        if page is not None:
            files["report"] = page
        written.extend(files.values())
    return metrics, files


def refresh_report(folder: Path) -> Path | None:
    """Draw a run folder's report.html again from its files (metrics, evaluation, the
    figures' PNGs, config.yaml), after a command changed them; returns its path, or None
    when the folder has no report to refresh (or its manifest does not say how)."""
    from pcslam.io.runfolder import read_manifest
    from pcslam.report.html import read_report_figures, render_html

    folder = Path(folder)
    page = folder / "report.html"
    info = (read_manifest(folder) or {}).get("report")
    if not page.is_file() or not isinstance(info, dict):
        return None
    images, views = read_report_figures(folder, [str(n) for n in info.get("figures") or []])
    config = folder / "config.yaml"
    text = render_html(
        title=str(info.get("title", "pcslam run")),
        metrics=report_metrics(folder),
        images=images,
        views=views,
        config_text=config.read_text(encoding="utf-8") if config.is_file() else None,
    )
    return write_text(page, text)


def run(
    cfg: PcslamConfig,
    out: str | Path,
    progress: Progress | None = None,
    *,
    dataset: str | Path | None = None,
    overwrite: bool = False,
    unique: bool = False,
    command: list[str] | None = None,
    viz=None,
) -> RunResult:
    """Run the whole pipeline into the folder ``out``.

    The folder is written under a temporary name and renamed into place at the end with
    its manifest (:class:`pcslam.io.runfolder.RunFolder`): a run that fails leaves nothing
    under ``out``, and one that is killed leaves only a temporary folder (marked
    ``running`` at its stage), removed by the next write there.

    Parameters
    ----------
    cfg : PcslamConfig
    out : the run folder (created). An existing one is used if empty, replaced if it is
        a run folder of pcslam and ``overwrite``, refused otherwise (before any work).
    progress : ``progress(step, done, total)`` or None.
    dataset : a recorded dataset (bag, CARMEN log) to run on instead of simulating the
        configured world. A simulated bag of ours brings its world (for scoring); any
        other dataset is mapped without truth, and a reference trajectory it carries
        (CARMEN laser poses) is scored as such.
    overwrite : replace an existing run folder of pcslam at ``out``.
    unique : ``out`` is a default name; a free variant is used if it is taken.
    command : the command line, recorded in ``run.json``.
    viz : a live view (:class:`pcslam.viz.Viz`) shown the SLAM stage as it goes and the
        map, cloud and final estimate at the end; None for none.

    Returns
    -------
    RunResult — ``out`` the folder written, ``files`` by role (config, bag, trajectories,
    landmarks, log, events, cloud_*, mesh_*, map_*, metrics, report, summary, manifest
    ...), ``summary`` the headline figures.
    """
    ds = None
    if dataset is not None:  # a dataset that cannot be read stops the run before a write
        ds = open_dataset(dataset, cfg.dataset, seed=cfg.seed)
        cfg = for_dataset(cfg, ds)
    with RunFolder(out, overwrite=overwrite, unique=unique, command=command) as folder:
        result = _run_into(folder, cfg, progress, dataset, ds, viz)
    result.out = folder.final
    result.files = {k: folder.final_path(v) for k, v in result.files.items()}
    result.files["manifest"] = folder.final / MANIFEST
    return result


def _run_into(folder: RunFolder, cfg: PcslamConfig, progress, dataset, ds, viz=None) -> RunResult:
    """The steps of :func:`run`, writing into ``folder.path``."""
    out = folder.path
    result = RunResult(out=out)
    result.files["config"] = save_config(cfg, out / "config.yaml")

    timings: dict[str, float] = {}
    clock = _Clock(timings, progress, folder.stage)
    sim = None
    summary: dict[str, Any] = {"dataset": str(dataset)}
    if dataset is None:
        sim, ds, cfg, summary = _simulated_dataset(folder, cfg, result, clock, progress)
        dataset = result.files["bag"]
    else:
        folder.info["dataset"] = str(dataset)
    world = sim.world if sim is not None else dataset_world(ds, cfg)
    folder.info["world"] = json_ready((ds.info.metadata or {}).get("world"))
    read: list = []  # the frames as SLAM streams them: the map stage needs them again

    def streamed():
        for frame in ds.frames():
            read.append(frame)
            yield frame

    with clock("slam", report=False):
        slam = slam_frames(
            cfg,
            streamed(),
            ds.info.extrinsics,
            world=world,
            total=ds.info.n_scans,
            progress=progress,
            observer=None if viz is None else viz.attach(cfg, ds.info.extrinsics),
        )
    result.files.update(save_slam(slam, out, cfg))

    reference = None
    if slam.truth is None and hasattr(ds, "reference"):
        ref_stamps, ref_poses = ds.reference()
        reference = write_tum(out / "reference.tum", ref_stamps, ref_poses)
        result.files["reference"] = reference

    with clock("map", report=False):
        maps = build_map(cfg, ds, slam, world=world, progress=progress, frames=read)
    read.clear()  # the frames are not needed past the map stage
    if viz is not None:
        viz.products(slam, maps)
    if maps.choice != "online":  # the poses that placed the map, scored beside the online
        result.files[f"trajectory_{maps.choice}"] = write_tum(
            out / f"trajectory_{maps.choice}.tum", slam.stamps, maps.poses, slam.z
        )
    mesh = None
    if len(maps.cloud) and ds.info.has_vertical:
        with clock("mesh", report=False):
            mesh = build_mesh(cfg, maps.cloud, progress)
    scored_world = world if slam.truth is not None else None
    exported = _start_export(out, slam, maps, mesh, cfg, scored_world)
    name = sim.world.name if sim is not None else Path(dataset).name
    _evaluate_and_report(
        folder, cfg, result, clock, slam, maps, mesh, ds, scored_world, reference, name
    )
    result.summary = {**summary, **result.summary}
    if "results_mcap" in cfg.export.formats:
        with clock("results"):  # (while a worker may still be exporting)
            result.files["results"] = write_results(out, slam, cfg, ds, maps)
    with clock("export"):  # (the wait for a worker's exports, reported as a step)
        files, seconds = exported()
    result.files.update(files)
    timings["export"] = seconds  # the exports' own time, wherever they ran
    result.summary["seconds"] = {k: round(v, 2) for k, v in timings.items()}
    result.summary["files"] = {k: str(v.relative_to(out)) for k, v in result.files.items()}
    result.files["summary"] = write_text(
        out / "summary.json", json.dumps(json_ready(result.summary), indent=2) + "\n"
    )
    return result


def _simulated_dataset(folder: RunFolder, cfg: PcslamConfig, result: RunResult, clock, progress):
    """A run's simulate and record steps: the bag, its truth and odometry as TUM, and the
    bag opened as the run's dataset (SLAM reads it exactly as it would a real robot's).
    Returns ``(sim, ds, cfg, summary)``: the config as it reads that dataset, and the
    simulation's summary (taken before its frames are let go)."""
    out = folder.path
    with clock("simulate", report=False):
        sim = simulate_world(cfg, progress)
    with clock("record", report=False):
        result.files["bag"] = record(sim, cfg, out / "run.mcap", progress)
    n = len(sim.frames)
    stamps = recorded_stamps(sim.stamps, cfg)  # as the bag has them
    result.files["ground_truth"] = write_tum(
        out / "ground_truth.tum", stamps, sim.trajectory.poses[:n], sim.base_z[:n]
    )
    result.files["odometry"] = write_tum(
        out / "odometry.tum", stamps, sim.odometry.poses[:n], sim.base_z[:n]
    )
    summary = sim.summary()
    del sim.frames[:]
    ds = open_dataset(result.files["bag"], cfg.dataset, seed=cfg.seed)
    folder.info["dataset"] = "run.mcap"
    return sim, ds, for_dataset(cfg, ds), summary


def _evaluate_and_report(
    folder: RunFolder, cfg, result: RunResult, clock, slam, maps, mesh, ds, world, reference, name
) -> None:
    """A run's evaluate and report steps: metrics.json, the summary's headline figures
    (into ``result.summary``), report.html."""
    out = folder.path
    with clock("evaluate"):
        metrics = evaluate_products(
            cfg, out, slam, maps, mesh, world=world, reference=reference, shown_as=folder.final
        )
    result.files["metrics"] = write_text(
        out / "metrics.json", json.dumps(json_ready(metrics), indent=1) + "\n"
    )
    result.summary = {**slam_summary(slam), **_headline(metrics)}
    with clock("report"):
        result.files["report"], figures = write_run_report(
            out,
            cfg,
            slam,
            metrics,
            title=f"pcslam run: {name}",
            world=world,
            maps=maps,
            mesh=mesh,
            extrinsics=ds.info.extrinsics,
        )
    folder.info["report"] = {"title": f"pcslam run: {name}", "figures": figures}


class _Clock:
    """Times the named steps of a run into ``timings``; reports the untracked ones as a
    one-tick progress step (the tracked ones report their own progress), and each step's
    start to ``on_stage`` (the run folder's manifest)."""

    def __init__(
        self,
        timings: dict[str, float],
        progress: Progress | None,
        on_stage: Callable[[str], None] | None = None,
    ) -> None:
        self.timings, self.progress, self.on_stage = timings, progress, on_stage

    @contextlib.contextmanager
    def __call__(self, step: str, *, report: bool = True):
        if self.on_stage is not None:
            self.on_stage(step)
        start = time.perf_counter()
        with _ticked(self.progress if report else None, step):
            yield
        self.timings[step] = self.timings.get(step, 0.0) + time.perf_counter() - start


def _headline(metrics: dict[str, Any]) -> dict[str, Any]:
    """The figures a person looks at first, flat, for the command line."""
    h: dict[str, Any] = {}
    traj = metrics.get("trajectory", {})
    if "rpe_10m" in traj.get("slam", {}):
        h["rpe_10m_rmse_m"] = traj["slam"]["rpe_10m"].get("rmse")
    mesh = metrics.get("mesh", {})
    for key in ("accuracy_mean_m", "completeness@5cm", "fscore@5cm", "fscore@10cm"):
        if key in mesh:
            h[f"mesh_{key}"] = round(float(mesh[key]), 4)
    if "triangles" in mesh:
        h["mesh_triangles"] = mesh["triangles"]
    return h


def remesh(
    run_dir: str | Path,
    *,
    method: str | None = None,
    config: str | Path | None = None,
    output: str | Path | None = None,
) -> RunResult:
    """``pcslam mesh``: re-mesh a run folder's registered cloud with other options.

    Parameters
    ----------
    run_dir : a folder ``pcslam run`` wrote (``config.yaml``, a cloud with its sensor
        origins: ``cloud.laz`` or ``cloud.las``, or an earlier version's ``cloud.ply``).
    method : meshing method overriding the config's.
    config : YAML whose sections override the run's own config (e.g. ``meshing:``).
    output : one mesh file to write; default: replace the run's mesh files (those
        ``export.formats`` names and any ``mesh.*`` already there) and the mesh scores in
        ``metrics.json`` (scored again when the run was simulated), and draw its report
        again; its ``run.json`` says ``running`` meanwhile.
    """
    import yaml

    from pcslam.config import load_config, migrate, override
    from pcslam.io.atomic import check_target
    from pcslam.io.cloud import read_cloud

    run_dir = Path(run_dir)
    clouds = [run_dir / f"cloud.{ext}" for ext in ("laz", "las", "ply")]
    cloud_file = next((c for c in clouds if c.is_file()), None)
    if cloud_file is None:
        raise PcslamError(
            f"{run_dir}: no cloud.laz, cloud.las or cloud.ply in the folder; re-mesh the "
            "folder of a `pcslam run` (with cloud_laz in export.formats)."
        )
    if output is not None:  # before the work: a place the mesh cannot go fails now
        check_target(output, kind="file", what="pcslam mesh")
    cfg = load_config(run_dir / "config.yaml")
    if config is not None:
        load_config(config)  # validated (and its errors reported) as a whole first
        data = yaml.safe_load(Path(config).read_text(encoding="utf-8")) or {}
        data = migrate(data, str(config), warn=False)  # load_config said what moved
        cfg = override(cfg, {k: v for k, v in data.items() if isinstance(v, dict)})
    if method is not None:
        cfg = override(cfg, meshing={"method": method})
    cloud = read_cloud(cloud_file)
    if cloud.get("origins") is None:
        raise PcslamError(
            f"{cloud_file}: the cloud has no sensor origins (origin_x/y/z), which meshing "
            "needs: a run keeps them in cloud.laz (export.formats: cloud_laz)."
        )
    mesh = build_mesh(cfg, SimpleNamespace(points=cloud["points"], origins=cloud["origins"]))
    result = RunResult(out=run_dir)
    result.summary = {
        "method": cfg.meshing.method,
        "vertices": mesh.n_vertices,
        "triangles": mesh.n_triangles,
        "seconds": round(float(mesh.info.get("seconds", 0.0)), 2),
        "edge_manifold": mesh.info.get("edge_manifold"),
    }
    if output is not None:
        from pcslam.io.mesh import write_mesh

        result.files["mesh"] = write_mesh(output, mesh.vertices, mesh.triangles)
        return result
    metrics = report_metrics(run_dir)  # (a damaged metrics.json stops it before a write)
    metrics.pop("evaluation", None)
    # The mesh files the config asks for, and any other left by the run: none stale.
    names = [n for n in EXPORTERS if n.startswith("mesh_")]
    kinds = [n for n in names if n in cfg.export.formats or (run_dir / _mesh_name(n)).is_file()]
    with updating(run_dir, "mesh") as written:
        scores, world = _rescore_mesh(run_dir, cfg, mesh)
        truth = None if world is None else _world_arrays(world)
        job = ExportInputs(run_dir, None, None, mesh, cfg, truth)
        for name in kinds:
            result.files.update(EXPORTERS[name](job))
        timeless = {k: v for k, v in result.summary.items() if k != "seconds"}
        metrics["mesh"] = {**scores, **timeless}
        result.summary.update({k: round(float(v), 4) for k, v in scores.items() if "@" in k})
        result.files["metrics"] = write_text(
            run_dir / "metrics.json", json.dumps(json_ready(metrics), indent=1) + "\n"
        )
        figure = _redraw_mesh_figure(run_dir, cfg, mesh, world)
        if figure is not None:
            result.files["mesh_figure"] = figure
        view = _redraw_view3d(run_dir, cfg, mesh, world)
        if view is not None:
            result.files["view3d"] = view
        page = refresh_report(run_dir)
        if page is not None:
            result.files["report"] = page
        written.extend(result.files.values())
    return result


def _redraw_mesh_figure(run_dir: Path, cfg: PcslamConfig, mesh, world) -> Path | None:
    """Draw the report's mesh figure of a run folder again for a new mesh (when the
    report has one and the world is known to colour it)."""
    from pcslam.report.figures import mesh_error_figure, save_figure

    png = run_dir / "figures" / "mesh_error.png"
    fig = (
        None
        if world is None
        else mesh_error_figure(mesh_view(mesh, world, cfg.experimental.evaluation.view_triangles))
    )
    if fig is None or not png.is_file():
        return None
    return save_figure(fig, png)


def _redraw_view3d(run_dir: Path, cfg: PcslamConfig, mesh, world) -> Path | None:
    """Put a new mesh into the report's 3D view of a run folder (when it has one)."""
    from pcslam.report.view3d import replace_view_mesh

    path = run_dir / "figures" / "view3d.json"
    if not path.is_file():
        return None
    view = mesh_view(mesh, world, cfg.experimental.evaluation.view_triangles)
    spec = replace_view_mesh(
        path.read_text(encoding="utf-8"),
        view if view is not None else (mesh.vertices, mesh.triangles, None),
        tolerance=float(min(cfg.evaluation.taus)),
    )
    return write_text(path, spec)


def _rescore_mesh(run_dir: Path, cfg: PcslamConfig, mesh) -> tuple[dict[str, Any], Any]:
    """Mesh scores for a simulated run folder (its bag has truth and names its world),
    and the world; ``({}, None)`` for any other."""
    from pcslam.scoring import mesh_metrics

    bag = run_dir / "run.mcap"
    if not bag.exists():
        return {}, None
    ds = open_dataset(bag, cfg.dataset)
    world = dataset_world(ds, cfg)
    if world is None or not ds.info.has_truth:
        return {}, None
    frames = list(ds.frames())
    stamps = np.array([f.stamp for f in frames])
    truth = np.array([f.truth.pose[:3] for f in frames])
    z = np.array([f.truth.z for f in frames])
    obs = observed_surface(cfg, world, frames, truth, stamps, z, ds.info.extrinsics)
    wv, wt = _world_arrays(world)
    opts = {
        "taus": cfg.evaluation.taus,
        "n_samples": cfg.experimental.evaluation.samples,
        "seed": cfg.seed,
    }
    return mesh_metrics(mesh.vertices, mesh.triangles, wv, wt, obs.points, **opts), world
