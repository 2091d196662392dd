"""``pcslam batch``: the runs of a spec on Dask, one run folder each, one table of all.

Each run is :func:`pcslam.pipeline.run` into its own folder (written whole, with its
``run.json``), in a worker process with the whole config it was given: the same config
and seed give the same files as ``pcslam run`` one at a time. The table (``batch.csv``,
``batch.json``) has a row per run: its inputs, seed, overrides, the headline metrics from
its folder, and its status (``complete``, ``kept`` from an earlier batch, or ``failed``
with the error). It is written again after every finished run, so a batch cut short
keeps the table of what finished beside the run folders.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import logging
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pcslam import DatasetError, OutputError, __version__
from pcslam.batch.cluster import Outcome, run_tasks
from pcslam.batch.spec import RunTask, expand, read_spec
from pcslam.parallel import usable_cpus

#: The table's schema, in ``batch.json``.
SCHEMA = "pcslam.batch/1"
TABLE_CSV = "batch.csv"
TABLE_JSON = "batch.json"

#: The headline metrics of a row: column -> path in the run's metrics.json.
METRICS = {
    "ate_rmse_m": ("trajectory", "slam", "ate", "rmse"),
    "ate_aligned_rmse_m": ("trajectory", "slam", "ate_aligned", "rmse"),
    "rpe_1m_rmse_m": ("trajectory", "slam", "rpe_1m", "rmse"),
    "rpe_10m_rmse_m": ("trajectory", "slam", "rpe_10m", "rmse"),
    "dead_reckoning_ate_rmse_m": ("trajectory", "dead_reckoning", "ate", "rmse"),
    "nees_mean": ("trajectory", "slam", "nees", "mean"),
    "path_m": ("trajectory", "reference", "path_length_m"),
    "mesh_accuracy_mean_m": ("mesh", "accuracy_mean_m"),
    "mesh_fscore@10cm": ("mesh", "fscore@10cm"),
}
#: From the run's summary.json.
SUMMARY = ("frames", "landmarks")
INPUT_COLUMNS = ("run", "input", "kind", "world", "dataset", "variant", "overrides", "seed")
COLUMNS = (
    *INPUT_COLUMNS,
    "duration",
    "status",
    "error",
    *SUMMARY,
    *METRICS,
    "wall_s",
    "folder",
    "host",
    "worker",
    "warnings",
)

log = logging.getLogger(__name__)


class _Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(" ".join(record.getMessage().split()))


def _dig(data: Any, path: tuple[str, ...]) -> Any:
    for key in path:
        if not isinstance(data, dict):
            return None
        data = data.get(key)
    return data


def headline(folder: str | Path) -> dict[str, Any]:
    """A run folder's headline figures: :data:`SUMMARY` and :data:`METRICS` (None where
    the run has none, e.g. no reference to score against)."""
    folder = Path(folder)
    out: dict[str, Any] = {}
    try:
        metrics = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
        summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise OutputError(
            f"{folder}: its metrics.json or summary.json is unreadable ({exc})."
        ) from None
    for key in SUMMARY:
        out[key] = summary.get(key)
    for key, path in METRICS.items():
        out[key] = _dig(metrics, path)
    return out


def _worker() -> str:
    """The Dask worker this runs on (its address), or ``local`` outside one."""
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return "local"


def run_one(task: RunTask) -> dict[str, Any]:
    """One run of a batch, in a worker: the pipeline into its folder, and its row's
    figures. Its pcslam warnings are collected for the row instead of shown (a worker
    has no terminal; the batch reports them with the run's name)."""
    from pcslam.config import PcslamConfig
    from pcslam.pipeline import run

    if task.dataset is not None and not Path(task.dataset).exists():
        raise DatasetError(f"{task.dataset}: dataset not found (on {socket.gethostname()}).")
    cfg = PcslamConfig.model_validate(task.config)
    logger = logging.getLogger("pcslam")
    collect = _Collect()
    shown = list(logger.handlers)
    for h in shown:
        logger.removeHandler(h)
    logger.addHandler(collect)
    t0 = time.perf_counter()
    try:
        result = run(
            cfg, task.folder, dataset=task.dataset, overwrite=task.overwrite, command=task.command
        )
    finally:
        logger.removeHandler(collect)
        for h in shown:
            logger.addHandler(h)
    return {
        "status": "complete",
        **headline(result.out),
        "wall_s": round(time.perf_counter() - t0, 2),
        "host": socket.gethostname(),
        "worker": _worker(),
        "warnings": collect.messages,
    }


def _kept(task: RunTask) -> dict[str, Any] | None:
    """The row of an earlier, complete run of the same config in the task's folder
    (``--resume``), None when there is none; a folder of another config is refused."""
    from pcslam.config import PcslamConfig, load_config
    from pcslam.io.runfolder import read_manifest, verify

    folder = Path(task.folder)
    manifest = read_manifest(folder)
    if manifest is None or verify(folder):
        return None
    if load_config(folder / "config.yaml") != PcslamConfig.model_validate(task.config):
        raise OutputError(
            f"{folder}: holds a run of another config than the spec's run {task.run}; pass "
            "--overwrite to replace it, or choose another output folder."
        )
    return {
        "status": "kept",
        **headline(folder),
        "wall_s": None,
        "host": None,
        "worker": None,
        "warnings": [],
    }


def _check_targets(tasks: list[RunTask], out: Path, *, overwrite: bool, resume: bool) -> None:
    """Refuse, before any run, to replace what the user did not ask to replace."""
    from pcslam.io.runfolder import read_manifest

    if not (overwrite or resume):
        taken = [p for p in (out / TABLE_CSV, out / TABLE_JSON) if p.exists()]
        taken += [Path(t.folder) for t in tasks if Path(t.folder).exists()]
        if taken:
            shown = ", ".join(str(p) for p in taken[:3]) + (", ..." if len(taken) > 3 else "")
            raise OutputError(
                f"{shown}: already there; pass --resume to keep the complete runs and run "
                "the others, --overwrite to run them all again, or choose another -o."
            )
    for t in tasks:
        folder = Path(t.folder)
        if folder.exists() and (not folder.is_dir() or read_manifest(folder) is None):
            raise OutputError(
                f"{folder}: is there and is not a pcslam run folder, so the batch does not "
                "replace it (also not with --overwrite); move it away or choose another -o."
            )


def _cell(value: Any) -> Any:
    if isinstance(value, (dict, list)):
        return json.dumps(value, sort_keys=True) if value or isinstance(value, dict) else ""
    return "" if value is None else value


def table_csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        r = {k: _cell(row.get(k)) for k in COLUMNS}
        r["warnings"] = " | ".join(row.get("warnings") or [])
        writer.writerow(r)
    return buf.getvalue()


@dataclass
class BatchResult:
    """What a batch produced: a row per run (in the spec's order), the tables' paths."""

    rows: list[dict[str, Any]]
    csv: Path
    json: Path
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def failed(self) -> list[dict[str, Any]]:
        return [r for r in self.rows if r["status"] == "failed"]


def _row(task: RunTask, out: Path, result: dict[str, Any] | None, error: str | None) -> dict:
    """A row of every column (None where it has no value)."""
    row: dict[str, Any] = dict.fromkeys(COLUMNS)
    row.update({k: getattr(task, k) for k in INPUT_COLUMNS})
    row["duration"] = task.duration
    row["folder"] = str(Path(task.folder).relative_to(out))
    row["warnings"] = []
    if error is not None:
        return {**row, "status": "failed", "error": error}
    return {**row, **(result or {})}


def _write_tables(result: BatchResult) -> None:
    from pcslam.evaluation.report import json_ready
    from pcslam.io.atomic import write_text

    doc = {"schema": SCHEMA, **result.info, "columns": list(COLUMNS), "rows": result.rows}
    write_text(result.json, json.dumps(json_ready(doc), indent=1, allow_nan=False) + "\n")
    write_text(result.csv, table_csv(result.rows))


def run_batch(
    spec_path: str | Path,
    output: str | Path,
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    retries: int | None = None,
    overwrite: bool = False,
    resume: bool = False,
    command: list[str] | None = None,
    progress: Callable[[int, int], None] | None = None,
    on_row: Callable[[dict[str, Any]], None] | None = None,
) -> BatchResult:
    """Every run of the spec at ``spec_path`` into ``output``/RUN, and the tables
    ``output``/batch.csv and batch.json; see the module's docstring.

    ``retries`` (default: the spec's) times a failed run is tried again; ``overwrite``
    replaces earlier run folders of pcslam; ``resume`` keeps the complete ones of the same
    config and runs the rest. ``on_row(row)`` is called as each run finishes; a failed run
    is a row with its error, and the others go on.
    """
    if overwrite and resume:
        raise OutputError("give --overwrite or --resume, not both.")
    spec = read_spec(spec_path)
    out = Path(output)
    tasks = expand(spec, spec_path, out, command=command)
    tasks = [dataclasses.replace(t, overwrite=overwrite or resume) for t in tasks]
    _check_targets(tasks, out.resolve(), overwrite=overwrite, resume=resume)
    out.mkdir(parents=True, exist_ok=True)
    out = out.resolve()
    n = usable_cpus() if workers is None else workers
    where = scheduler or (f"local, {n} worker processes" if n > 1 else "local, this process")
    result = BatchResult(
        rows=[_row(t, out, {"status": "pending"}, None) for t in tasks],
        csv=out / TABLE_CSV,
        json=out / TABLE_JSON,
        info={
            "spec": str(Path(spec_path).resolve()),
            "command": command,
            "pcslam_version": __version__,
            "cluster": where,
        },  # fmt: skip
    )
    todo = []
    for i, t in enumerate(tasks):
        kept = _kept(t) if resume and Path(t.folder).exists() else None
        if kept is None:
            todo.append((i, t))
        else:
            result.rows[i] = _row(t, out, kept, None)
    _write_tables(result)

    def done(outcome: Outcome) -> None:
        i, task = todo[outcome.index]
        result.rows[i] = _row(task, out, outcome.value, outcome.error)
        _write_tables(result)
        if on_row is not None:
            on_row(result.rows[i])

    run_tasks(
        run_one,
        [t for _, t in todo],
        scheduler=scheduler,
        workers=workers,
        retries=spec.retries if retries is None else retries,
        progress=progress,
        on_done=done,
        label="pcslam-batch",
    )
    return result
