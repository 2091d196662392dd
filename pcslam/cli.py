"""The ``pcslam`` command: a thin shell over the library.

It loads, calls and saves; the one place a :class:`~pcslam.PcslamError` becomes a message
on stderr and exit code 1.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import logging
import os
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from pcslam import PcslamError, __version__

app = typer.Typer(
    name="pcslam",
    help=(
        "3D point-cloud SLAM from a horizontal and a vertical 2D laser.\n\n"
        "Examples:\n\n"
        "  pcslam worlds\n\n"
        "  pcslam world show office -o office.png\n\n"
        "  pcslam simulate office -o run.mcap --duration 60\n\n"
        "  pcslam run office -o runs/office\n\n"
        "  pcslam run --dataset fr079.log.gz --corrupt-odometry\n\n"
        "  pcslam mesh runs/office --method poisson\n\n"
        "  pcslam slam run.mcap -o out/\n\n"
        "  pcslam evaluate out/ --reference run.mcap\n\n"
        "  pcslam config dump -o my.yaml   # edit, then: pcslam run --config my.yaml"
    ),
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode=None,
    context_settings={"help_option_names": ["-h", "--help"]},
)
world_app = typer.Typer(help="Look at a world: picture, mesh export.", no_args_is_help=True)
config_app = typer.Typer(help="Configuration files.", no_args_is_help=True)
app.add_typer(world_app, name="world")
app.add_typer(config_app, name="config")

err = Console(stderr=True)
out = Console()
log = logging.getLogger(__name__)

OverwriteOpt = Annotated[
    bool,
    typer.Option(
        "--overwrite",
        help="replace an existing run folder that pcslam wrote (one with its run.json); "
        "without it such a folder is refused. Other folders are never replaced.",
    ),
]


def _print_error(exc: BaseException) -> None:
    """An error as one line on stderr (never wrapped, so it stays one line in a log)."""
    text = " ".join(str(exc).split())
    err.print(f"[bold red]error:[/] {escape(text)}", highlight=False, soft_wrap=True)


class _ConsoleLog(logging.Handler):
    """pcslam's log records on stderr through the rich console, one line each, above any
    progress bars (the library logs; only the command line shows them)."""

    _STYLE = {"WARNING": "yellow", "ERROR": "bold red", "CRITICAL": "bold red"}

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = " ".join(self.format(record).split())
            level = record.levelname.lower()
            style = self._STYLE.get(record.levelname, "dim")
            err.print(f"[{style}]{level}:[/] {escape(text)}", highlight=False, soft_wrap=True)
        except Exception:  # pragma: no cover - logging must never raise
            self.handleError(record)


def _setup_logging(level: int) -> None:
    """Show pcslam's log records of ``level`` and above on stderr (replacing an earlier
    set-up, so a second :func:`main` in one process does not print twice)."""
    root = logging.getLogger("pcslam")
    for h in list(root.handlers):
        if isinstance(h, _ConsoleLog):
            root.removeHandler(h)
    handler = _ConsoleLog()
    handler.setFormatter(logging.Formatter("%(message)s"))
    root.addHandler(handler)
    root.setLevel(level)


ConfigOpt = Annotated[
    Path | None,
    typer.Option("--config", "-c", help="YAML config (any subset of `pcslam config dump`)."),
]
SeedOpt = Annotated[int | None, typer.Option("--seed", help="seed of every random draw.")]
WorldArg = Annotated[
    str | None,
    typer.Argument(
        help="bundled world, generator (see `pcslam worlds`), world spec YAML or mesh file; "
        "default: the config's world (office)."
    ),
]
UpOpt = Annotated[str | None, typer.Option("--up", help="up axis of a mesh file: y or z.")]
ScaleOpt = Annotated[float | None, typer.Option("--scale", help="mesh units to metres.")]


def _config(path: Path | None, *, world=None, seed=None, up=None, scale=None, sim=None):
    from pcslam.config import load_config, override

    cfg = load_config(path)
    w = {}
    if world is not None:
        w["name"] = world
    if up is not None:
        w["up"] = up
    if scale is not None:
        w["scale"] = scale
    sections = {}
    if w:
        sections["world"] = w
    if seed is not None:
        sections["top"] = {"seed": seed}
    if sim:
        sections["simulate"] = sim
    return override(cfg, **sections) if sections else cfg


@contextlib.contextmanager
def progress_bars():
    """A rich progress bar per pipeline step; yields the callback the library takes."""
    bars = Progress(
        TextColumn("{task.description:>10}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err,
        transient=False,
        disable=not err.is_terminal and os.environ.get("PCSLAM_PROGRESS") != "1",
    )
    tasks: dict[str, int] = {}

    def update(step: str, done: int, total: int) -> None:
        if step not in tasks:
            tasks[step] = bars.add_task(step, total=total)
        bars.update(tasks[step], completed=done, total=total)

    with bars:
        yield update


def _print_summary(summary: dict) -> None:
    table = Table(show_header=False, box=None)
    for k, v in summary.items():
        if k != "files":
            table.add_row(k, str(v))
    out.print(table)


@app.command("worlds")
def worlds_cmd() -> None:
    """List the bundled worlds and the procedural generators.

    Example: pcslam worlds
    """
    from pcslam.worlds import list_worlds

    table = Table("name", "kind", "description")
    for name, kind, desc in list_worlds():
        table.add_row(name, kind, desc)
    out.print(table)


@world_app.command("show")
def world_show(
    name: WorldArg = None,
    output: Annotated[Path, typer.Option("-o", "--output", help="PNG to write.")] = Path(
        "world.png"
    ),
    config: ConfigOpt = None,
    seed: SeedOpt = None,
    up: UpOpt = None,
    scale: ScaleOpt = None,
) -> None:
    """Top-down picture of a world: walls and obstacles at laser height, route, start.

    Example: pcslam world show mine -o mine.png
    """
    from pcslam.io.atomic import check_target
    from pcslam.report.figures import plot_topdown, save_figure
    from pcslam.worlds import get_world

    cfg = _config(config, world=name, seed=seed, up=up, scale=scale)
    check_target(output, kind="file", what="world show")
    world = get_world(cfg.world, cfg.world_seed)
    save_figure(plot_topdown(world, height=cfg.lasers.horizontal.xyz[2]), output)
    out.print(
        f"{world.name}: {len(world.mesh.faces)} faces, route {world.route_length():.1f} m "
        f"-> {output}"
    )


@world_app.command("export")
def world_export(
    name: WorldArg = None,
    output: Annotated[
        Path, typer.Option("-o", "--output", help="mesh file: .ply .obj .glb .stl .off")
    ] = Path("world.ply"),
    config: ConfigOpt = None,
    seed: SeedOpt = None,
    up: UpOpt = None,
    scale: ScaleOpt = None,
) -> None:
    """Write a world's mesh (metres; z up, a glTF file +Y up) to a file.

    Example: pcslam world export office -o office.glb
    """
    from pcslam.io.atomic import atomic_path, check_target
    from pcslam.worlds import get_world

    suffix = output.suffix.lower().lstrip(".")
    if suffix not in {"ply", "obj", "glb", "gltf", "stl", "off"}:
        raise PcslamError(f"{output}: unknown mesh format; use .ply, .obj, .glb, .stl or .off.")
    cfg = _config(config, world=name, seed=seed, up=up, scale=scale)
    check_target(output, kind="file", what="world export")
    world = get_world(cfg.world, cfg.world_seed)
    mesh = world.mesh
    if suffix in ("glb", "gltf"):  # glTF is +Y up
        from pcslam.io.mesh import Z_UP_TO_Y_UP

        mesh = mesh.copy()
        mesh.vertices = mesh.vertices @ Z_UP_TO_Y_UP.T
    with atomic_path(output, kind="file", what="world export") as tmp:
        mesh.export(tmp, file_type=suffix)
    out.print(f"{world.name}: {len(world.mesh.faces)} faces -> {output}")


@app.command("simulate")
def simulate_cmd(
    world: WorldArg = None,
    output: Annotated[
        Path, typer.Option("-o", "--output", help="bag folder to write (ROS 2, MCAP).")
    ] = Path("run.mcap"),
    duration: Annotated[
        float | None, typer.Option("--duration", help="robot seconds; default: the whole route.")
    ] = None,
    config: ConfigOpt = None,
    seed: SeedOpt = None,
    up: UpOpt = None,
    scale: ScaleOpt = None,
) -> None:
    """Drive a world's route and record the lasers and odometry as a ROS 2 bag.

    Examples:

      pcslam simulate office -o run.mcap

      pcslam simulate mine -o mine.mcap --seed 3 --duration 120

      pcslam simulate my_building.obj --up y --config route.yaml -o run.mcap

    An existing OUTPUT is replaced only when it is a bag pcslam recorded.
    """
    from pcslam.pipeline import check_bag_target, record, simulate_world

    sim = {"duration": duration} if duration is not None else None
    cfg = _config(config, world=world, seed=seed, up=up, scale=scale, sim=sim)
    check_bag_target(output)
    with progress_bars() as cb:
        run = simulate_world(cfg, cb)
        bag = record(run, cfg, output, cb)
    _print_summary(run.summary())
    out.print(f"bag -> {bag}")


OdometryOpt = Annotated[
    str | None,
    typer.Option("--odometry", help="motion input: wheels | icp | fused; default: the config's."),
]
CorruptOpt = Annotated[
    bool,
    typer.Option(
        "--corrupt-odometry",
        help="drift the dataset's odometry by the seeded model of the config's "
        "dataset.corrupt section (default ~2 % of distance, ~1 deg/m): turns a log with "
        "corrected poses into a test of SLAM.",
    ),
]


ScanTopicOpt = Annotated[
    str | None,
    typer.Option(
        "--scan-topic",
        help="the bag's horizontal LaserScan topic (e.g. /scan); default: the config's "
        "dataset.topics.scan_horizontal.",
    ),
]
VerticalTopicOpt = Annotated[
    str | None,
    typer.Option(
        "--vertical-topic",
        help="the bag's vertical LaserScan topic, if it has one (dataset.topics.scan_vertical).",
    ),
]
OdomTopicOpt = Annotated[
    str | None,
    typer.Option(
        "--odom-topic",
        help="the bag's wheel Odometry topic (e.g. /odom, /wheel/odometry; "
        "dataset.topics.odom). A bag with no Odometry topic at all runs with --odometry icp.",
    ),
]
ImuTopicOpt = Annotated[
    str | None,
    typer.Option(
        "--imu-topic",
        help="the bag's sensor_msgs/Imu topic (e.g. /imu; dataset.topics.imu): its gyro "
        "gives the odometry's heading, the wheels the translation. With scans and an IMU "
        "only (--odometry icp), the scan matcher's turn guess.",
    ),
]
BaseFrameOpt = Annotated[
    str | None,
    typer.Option(
        "--base-frame",
        help="the robot's base frame: the one its odometry describes, to which the lasers' "
        "mounts in /tf_static are chained (e.g. base_footprint; dataset.frames.base).",
    ),
]


VizOpt = Annotated[
    bool,
    typer.Option(
        "--viz",
        help="show the run live in the Rerun viewer (spawned, or the one already open): "
        "scans, poses, landmarks with their ellipses, then the cloud and the map. Needs "
        "pip install 'pcslam[viz]'.",
    ),
]
VizUrlOpt = Annotated[
    str | None,
    typer.Option(
        "--viz-url",
        help="stream the live view to the Rerun viewer or relay at this gRPC URL instead "
        "of spawning one (e.g. rerun+http://HOST:9876/proxy).",
    ),
]
VizSaveOpt = Annotated[
    Path | None,
    typer.Option(
        "--viz-save",
        help="write the live view to this .rrd file (open it with `rerun FILE.rrd`); "
        "with or without --viz.",
    ),
]


def _viz(live: bool, url: str | None, save: Path | None, output: Path):
    """The run's live view (a context; None inside when none is asked for). Its file may
    not go into the run folder, which is written whole and then renamed into place."""
    from pcslam.viz import open_viz

    if save is not None and output.resolve() in save.resolve().parents:
        raise PcslamError(
            f"--viz-save {save}: inside the output folder {output}, which is written whole "
            f"and renamed into place; save the view beside it (e.g. {output.name}.rrd)."
        )
    return open_viz(live=live, url=url, save=save)


def _dataset_overrides(
    cfg, *, scan_topic=None, vertical_topic=None, odom_topic=None, imu_topic=None, base=None
):
    """A bag's names from the command line: its topics and its base frame."""
    from pcslam.config import override

    changes = {
        "dataset.topics.scan_horizontal": scan_topic,
        "dataset.topics.scan_vertical": vertical_topic,
        "dataset.topics.odom": odom_topic,
        "dataset.topics.imu": imu_topic,
        "dataset.frames.base": base,
    }
    changes = {k: v for k, v in changes.items() if v is not None}
    return override(cfg, changes) if changes else cfg


def _slam_overrides(cfg, *, odometry=None, association=None, corrupt=False):
    from pcslam.config import override

    slam = {}
    if odometry is not None:
        slam["odometry"] = odometry
    if association == "known":  # the ablation: an experimental switch
        known = {"slam": {"association": {"known": True}}}
    elif association is not None:
        slam["association"] = association
        known = {"slam": {"association": {"known": False}}}
    else:
        known = None
    sections = {}
    if slam:
        sections["slam"] = slam
    if known:
        sections["experimental"] = known
    if corrupt:
        sections["dataset"] = {"corrupt": {"enabled": True}}
    return override(cfg, **sections) if sections else cfg


def _run_folder(output: Path | None) -> tuple[Path, Path | None]:
    """The run folder and the ``latest`` link to point at it: ``-o`` as given, or
    ``runs/<timestamp>`` (made unique by the run) and ``runs/latest``."""
    if output is not None:
        return output, None
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / stamp, Path("runs") / "latest"


def _link_latest(link: Path | None, target: Path) -> None:
    """Point the symbolic link ``link`` at ``target``; anything else there is the user's
    and is left alone with a warning (the run itself is complete either way)."""
    from pcslam.io.atomic import temp_entry

    if link is None:
        return
    if link.exists() and not link.is_symlink():
        log.warning(
            "%s is not a symbolic link, so it was left alone and does not point at the "
            "new run %s; remove or rename it for the next run to update it.",
            link,
            target,
        )
        return
    tmp = temp_entry(link)
    try:
        tmp.symlink_to(target.name)
        os.replace(tmp, link)
    except OSError as exc:
        with contextlib.suppress(OSError):
            tmp.unlink()
        log.warning("%s: could not point it at %s (%s).", link, target, exc.strerror or exc)


@app.command("run")
def run_cmd(
    world: WorldArg = None,
    output: Annotated[
        Path | None,
        typer.Option("-o", "--output", help="run folder; default runs/<timestamp>/"),
    ] = None,
    dataset: Annotated[
        Path | None,
        typer.Option(
            "--dataset",
            "-d",
            help="run on a recorded dataset instead of simulating: a bag (ROS 2 folder, "
            ".mcap, .db3, ROS 1 .bag) or a CARMEN log (.log, .log.gz, .clf).",
        ),
    ] = None,
    duration: Annotated[
        float | None, typer.Option("--duration", help="robot seconds; default: the whole route.")
    ] = None,
    odometry: OdometryOpt = None,
    corrupt_odometry: CorruptOpt = False,
    scan_topic: ScanTopicOpt = None,
    vertical_topic: VerticalTopicOpt = None,
    odom_topic: OdomTopicOpt = None,
    imu_topic: ImuTopicOpt = None,
    base_frame: BaseFrameOpt = None,
    formats: Annotated[
        str | None,
        typer.Option(
            "--formats",
            help="result files to write, comma-separated (export.formats): mesh_ply, "
            "mesh_glb, mesh_obj, mesh_stl, cloud_laz, cloud_ply, cloud_las, cloud_pcd, map, "
            "landmarks_csv, results_mcap.",
        ),
    ] = None,
    overwrite: OverwriteOpt = False,
    viz: VizOpt = False,
    viz_url: VizUrlOpt = None,
    viz_save: VizSaveOpt = None,
    config: ConfigOpt = None,
    seed: SeedOpt = None,
    up: UpOpt = None,
    scale: ScaleOpt = None,
) -> None:
    """The whole pipeline: simulate -> slam -> map -> mesh -> evaluate -> export -> report.

    Writes config.yaml, run.mcap (the simulated bag), trajectory.tum/.kitti,
    landmarks.json, metrics.json, figures/, report.html, the result files export.formats
    (or --formats) names (by default mesh.ply, mesh.glb, cloud.laz, map.pgm + map.yaml,
    landmarks.csv, results.mcap: path, /tf, map, cloud, landmarks for Foxglove or RViz;
    cloud_ply adds cloud.ply) and, last, run.json (the manifest: status, files with their
    hashes). With no -o the run goes to runs/<timestamp>/ and runs/latest points at it.

    The folder is filled under a temporary name and appears when complete: a failed run
    leaves nothing, a killed one a hidden .NAME.pcslam-tmp-* folder (its run.json says
    where it stopped) that the next run there removes. An existing -o folder is used
    when empty, replaced with --overwrite when it is a pcslam run folder, else refused.

    Examples:

      pcslam run                      # the bundled office world

      pcslam run mine -o runs/mine --seed 2

      pcslam run --dataset run.mcap -o runs/replay

      pcslam run --dataset fr079-corrected.log.gz --corrupt-odometry -o runs/fr079

      pcslam run --dataset tb3_bag --scan-topic /scan --base-frame base_footprint

      pcslam run --dataset tb3_bag --scan-topic /scan --imu-topic /imu
    """
    from pcslam.pipeline import run

    if dataset is not None and (world is not None or duration is not None):
        raise PcslamError(
            "give either a WORLD to simulate or --dataset to replay, not both "
            "(--duration applies to simulation only)."
        )
    if dataset is not None and not dataset.exists():
        raise PcslamError(f"{dataset}: dataset not found.")
    sim = {"duration": duration} if duration is not None else None
    cfg = _config(config, world=world, seed=seed, up=up, scale=scale, sim=sim)
    cfg = _slam_overrides(cfg, odometry=odometry, corrupt=corrupt_odometry)
    cfg = _dataset_overrides(
        cfg,
        scan_topic=scan_topic,
        vertical_topic=vertical_topic,
        odom_topic=odom_topic,
        imu_topic=imu_topic,
        base=base_frame,
    )
    if formats is not None:
        from pcslam.config import override

        cfg = override(cfg, export={"formats": formats})
    output, link = _run_folder(output)
    with _viz(viz, viz_url, viz_save, output) as view, progress_bars() as cb:
        result = run(
            cfg,
            output,
            cb,
            dataset=dataset,
            overwrite=overwrite,
            unique=link is not None,
            command=_command(),
            viz=view,
        )
    _link_latest(link, result.out)
    print_run(result)


def _command() -> list[str]:
    """The command line of this process, for a run's manifest."""
    return ["pcslam", *(_ARGV if _ARGV is not None else sys.argv[1:])]


#: The arguments :func:`main` was called with (None: the process's own).
_ARGV: list[str] | None = None


def print_run(result) -> None:
    """Print a :class:`~pcslam.pipeline.RunResult`: its summary and its files by role."""
    _print_summary(result.summary)
    out.print(f"run folder -> {result.out}")
    for role, path in result.files.items():
        out.print(f"  {role:>22}: {path}")


def demo_main(argv: list[str] | None, *, doc: str, world: dict, output: Path, example: str) -> int:
    """The demo scripts' shared body: parse ``-o/--seed/--duration/--config``, run the
    whole pipeline on ``world`` (``WorldConfig`` fields), print the run. Returns the exit
    code (1 with a one-line message for a :class:`~pcslam.PcslamError`)."""
    import argparse

    from pcslam.config import load_config, override
    from pcslam.pipeline import run

    ap = argparse.ArgumentParser(
        description=doc.split("\n\n")[0],
        epilog=f"example: {example}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("-o", "--output", type=Path, default=output)
    ap.add_argument("--seed", type=int, default=0, help="seed of every random draw")
    ap.add_argument("--duration", type=float, default=None, help="robot seconds (default: all)")
    ap.add_argument("-c", "--config", type=Path, default=None, help="YAML config overrides")
    ap.add_argument(
        "--overwrite", action="store_true", help="replace an earlier run in the output folder"
    )
    args = ap.parse_args(argv)
    _setup_logging(logging.WARNING)
    try:
        cfg = override(
            load_config(args.config),
            top={"seed": args.seed},
            world=world,
            simulate={"duration": args.duration},
        )
        with progress_bars() as cb:
            command = [Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]
            result = run(cfg, args.output, cb, overwrite=args.overwrite, command=command)
    except PcslamError as exc:
        _print_error(exc)
        return 1
    print_run(result)
    return 0


@app.command("mesh")
def mesh_cmd(
    run_dir: Annotated[Path, typer.Argument(help="a run folder (with cloud.laz).")],
    method: Annotated[
        str | None,
        typer.Option("--method", "-m", help="poisson | ball_pivoting | alpha | tsdf."),
    ] = None,
    output: Annotated[
        Path | None,
        typer.Option(
            "-o", "--output", help="mesh file (.ply .obj .glb .stl); default: the run's mesh files"
        ),
    ] = None,
    config: ConfigOpt = None,
) -> None:
    """Re-mesh an existing run's registered cloud with another method or options.

    The run's own config.yaml is the base; --config overrides it (e.g. a meshing section),
    --method the method. Without -o the run's mesh.* files and mesh metrics are replaced
    and its report drawn again (its run.json says "running" meanwhile).

    Examples:

      pcslam mesh runs/latest --method tsdf

      pcslam mesh runs/office --method ball_pivoting -o office_bpa.ply
    """
    from pcslam.pipeline import remesh

    result = remesh(run_dir, method=method, config=config, output=output)
    _print_summary(result.summary)
    for role, path in result.files.items():
        out.print(f"  {role:>10}: {path}")


@app.command("slam")
def slam_cmd(
    dataset: Annotated[
        Path,
        typer.Argument(help="a bag (ROS 2 folder/.mcap/.db3, ROS 1 .bag) or a CARMEN log."),
    ],
    output: Annotated[Path, typer.Option("-o", "--output", help="folder for the results.")] = Path(
        "slam_out"
    ),
    odometry: OdometryOpt = None,
    association: Annotated[
        str | None,
        typer.Option("--association", help="nn | jcbb | known (ground truth: an ablation)."),
    ] = None,
    corrupt_odometry: CorruptOpt = False,
    scan_topic: ScanTopicOpt = None,
    vertical_topic: VerticalTopicOpt = None,
    odom_topic: OdomTopicOpt = None,
    imu_topic: ImuTopicOpt = None,
    base_frame: BaseFrameOpt = None,
    overwrite: OverwriteOpt = False,
    viz: VizOpt = False,
    viz_url: VizUrlOpt = None,
    viz_save: VizSaveOpt = None,
    config: ConfigOpt = None,
    seed: SeedOpt = None,
) -> None:
    """EKF-SLAM on a dataset: trajectory (TUM, KITTI), landmarks.json, per-step log,
    results.mcap (the path, /tf and the landmarks for Foxglove or RViz).

    A real robot's bag: name its topics and base frame (--scan-topic, --odom-topic,
    --vertical-topic, --imu-topic, --base-frame); the lasers' and the IMU's mounts come
    from its /tf_static, looked up by each message's frame_id. A bag with scans only (or
    scans and an IMU) runs with --odometry icp.

    The output folder is written as `pcslam run`'s is: whole, with run.json, and an
    existing one only replaced with --overwrite when pcslam wrote it.

    Examples:

      pcslam slam run.mcap -o out/

      pcslam slam run.mcap -o out_jcbb/ --association jcbb

      pcslam slam fr079-corrected.log.gz --corrupt-odometry -o out_fr079/

      pcslam slam tb3_bag --scan-topic /scan --base-frame base_footprint -o out_tb3/

      pcslam slam scans_only.mcap --scan-topic /scan --odometry icp -o out_icp/
    """
    from pcslam.pipeline import run_slam

    cfg = _slam_overrides(
        _config(config, seed=seed),
        odometry=odometry,
        association=association,
        corrupt=corrupt_odometry,
    )
    cfg = _dataset_overrides(
        cfg,
        scan_topic=scan_topic,
        vertical_topic=vertical_topic,
        odom_topic=odom_topic,
        imu_topic=imu_topic,
        base=base_frame,
    )
    with _viz(viz, viz_url, viz_save, output) as view, progress_bars() as cb:
        result, files = run_slam(
            cfg, dataset, output, cb, overwrite=overwrite, command=_command(), viz=view
        )
    _print_summary(result.summary)
    for role, path in files.items():
        out.print(f"  {role:>11}: {path}")


@app.command("batch")
def batch_cmd(
    spec: Annotated[
        Path, typer.Argument(help="batch spec YAML: inputs, seeds, variants (docs/batch.md).")
    ],
    output: Annotated[
        Path | None,
        typer.Option(
            "-o", "--output", help="folder of the run folders and the tables; default runs/SPEC/"
        ),
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            help="a Dask scheduler's address (tcp://HOST:PORT) to run on; default: a local "
            "cluster of worker processes.",
        ),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option("--workers", min=1, help="local worker processes; default: the usable CPUs."),
    ] = None,
    retries: Annotated[
        int | None,
        typer.Option("--retries", min=0, help="tries again of a failed run; default: the spec's."),
    ] = None,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume",
            help="keep the complete run folders of the same config from an earlier batch "
            "and run only the others.",
        ),
    ] = False,
    overwrite: OverwriteOpt = False,
) -> None:
    """Run a grid of worlds/datasets x seeds x config variants on Dask, one run folder
    each, and one table of them all (batch.csv, batch.json: inputs, seed, overrides,
    headline metrics, status and error per run).

    Each run is what `pcslam run` makes with the same config and seed. A run that fails
    is tried again (--retries; not when its input is bad), then recorded as failed with
    its error; the others go on, and the command exits 1. On a cluster, the workers need
    pcslam installed and the spec's datasets at the same paths.

    Examples:

      pcslam batch configs/batch_example.yaml

      pcslam batch grid.yaml -o runs/grid --workers 2

      pcslam batch grid.yaml --scheduler tcp://10.0.0.5:8786 --resume
    """
    from rich.table import Column

    from pcslam.batch import run_batch

    if scheduler is not None and workers is not None:
        raise PcslamError(
            "give --workers (a local cluster) or --scheduler (a cluster's), not both: a "
            "cluster's workers are its own."
        )
    output = output if output is not None else Path("runs") / spec.stem

    def finished(row: dict) -> None:
        for text in row.get("warnings") or []:
            log.warning("%s: %s", row["run"], text)
        if row["status"] == "failed":
            _print_error(f"{row['run']} failed: {row['error']}")

    with progress_bars() as cb:
        result = run_batch(
            spec,
            output,
            scheduler=scheduler,
            workers=workers,
            retries=retries,
            overwrite=overwrite,
            resume=resume,
            command=_command(),
            progress=lambda done, total: cb("runs", done, total),
            on_row=finished,
        )
    table = Table("status", "ATE rmse (m)", "RPE 1 m rmse (m)", "mesh F@10cm", "wall s")
    table.columns.insert(0, Column("run", overflow="fold"))  # names are long: never cut
    for row in result.rows:
        table.add_row(
            row["run"],
            row["status"],
            *(_fmt(row.get(k)) for k in ("ate_rmse_m", "rpe_1m_rmse_m", "mesh_fscore@10cm")),
            _fmt(row.get("wall_s"), 1),
        )
    out.print(table)
    out.print(f"table -> {result.csv}, {result.json}", soft_wrap=True)
    if result.failed:
        n, total = len(result.failed), len(result.rows)
        others = f"; the other {total - n} are complete" if total > n else ""
        raise PcslamError(
            f"{n} of {total} runs failed (their errors are in {result.csv.name}){others}. "
            "Fix their input and run the batch again with --resume to run only those."
        )


def _fmt(value, digits: int = 4) -> str:
    if value is None:
        return "-"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def _print_metrics(metrics: dict) -> None:
    from pcslam.evaluation.report import headline_table

    ref = metrics["reference"]
    out.print(
        f"reference: {ref['source']} ({ref['matched']} of {ref['poses']} poses matched, "
        f"path {_fmt(ref['path_length_m'], 1)} m)"
    )
    columns, rows = headline_table(metrics)
    table = Table("metric", *columns)
    for label, values, digits in rows:
        table.add_row(label, *[_fmt(v, digits) for v in values])
    out.print(table)


@app.command("evaluate")
def evaluate_cmd(
    run: Annotated[Path, typer.Argument(help="a SLAM output folder (with trajectory.tum).")],
    reference: Annotated[
        Path | None,
        typer.Option(
            "--reference",
            "-r",
            help="ground truth: the dataset (bag) or a TUM file; default: the truth in "
            "slam_log.npz.",
        ),
    ] = None,
    max_dt: Annotated[
        float, typer.Option("--max-dt", min=0.0, help="time-matching tolerance, s.")
    ] = 0.01,
) -> None:
    """Score a run: ATE, RPE per 1 m and 10 m, NEES/NIS; writes RUN/evaluation.json.

    Adds to the run and removes nothing: the run's own metrics.json stays as it was,
    evaluation.json holds the latest evaluation, and a run's report.html is drawn again
    with it. A reference from another dataset (another world, other stamps, another
    truth) is refused.

    Examples:

      pcslam evaluate out/

      pcslam evaluate out/ --reference run.mcap
    """
    from pcslam.pipeline import evaluate_folder

    metrics, files = evaluate_folder(run, reference, max_dt=max_dt)
    _print_metrics(metrics)
    for role, path in files.items():
        out.print(f"{role} -> {path}", soft_wrap=True)


@config_app.command("dump")
def config_dump(
    output: Annotated[
        Path | None, typer.Option("-o", "--output", help="file to write; default: stdout.")
    ] = None,
    config: ConfigOpt = None,
    all_: Annotated[
        bool,
        typer.Option("--all", help="add the experimental section: the internals, the ablations."),
    ] = False,
) -> None:
    """Print (or write) the configuration with every default filled in, each key with
    its description as a comment: the user-facing sections, with --all the
    experimental ones too. With -c, the file's values (an older file's keys moved to
    their new places).

    Examples:

      pcslam config dump -o my.yaml

      pcslam config dump --all -c old.yaml -o new.yaml
    """
    from pcslam.config import dump_config
    from pcslam.io.atomic import check_target, write_text

    cfg = _config(config)
    if output is not None:
        check_target(output, kind="file", what="config dump")
    text = dump_config(cfg, experimental=all_)
    if output is None:
        sys.stdout.write(text)
    else:
        write_text(output, text)
        out.print(f"config -> {output}")


def _version(value: bool) -> None:
    if value:
        out.print(f"pcslam {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="show version")
    ] = False,
    verbose: Annotated[
        bool, typer.Option("--verbose", "-v", help="also show what each step did (info).")
    ] = False,
    quiet: Annotated[
        bool, typer.Option("--quiet", "-q", help="show errors only, no warnings.")
    ] = False,
) -> None:
    """Options before the command: pcslam -v run ..."""
    if verbose and quiet:
        raise PcslamError("give -v/--verbose or -q/--quiet, not both.")
    _setup_logging(logging.INFO if verbose else logging.ERROR if quiet else logging.WARNING)


def main(argv: list[str] | None = None) -> int:
    """Entry point: run the app, map errors to exit codes (1 for a PcslamError).

    Usage errors and ``--help`` are handled by the command parser in standalone mode
    (exit 2 and 0); a :class:`PcslamError` from the library becomes a one-paragraph
    message on stderr and exit code 1, never a traceback.
    """
    global _ARGV
    command = typer.main.get_command(app)
    _ARGV = None if argv is None else list(argv)
    try:
        command.main(args=argv, prog_name="pcslam", standalone_mode=True)
    except SystemExit as exc:
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    except PcslamError as exc:
        _print_error(exc)
        return 1
    except OSError as exc:
        # The system refused a read or write the checks could not foresee (a disk that
        # filled up, a permission changed meanwhile): its message names the path.
        _print_error(f"{exc} (check the path, its permissions and the free space).")
        return 1
    finally:
        _ARGV = None
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())


def entry() -> None:
    """Console-script entry: exit with :func:`main`'s code."""
    sys.exit(main())
