"""The metrics of a run folder: its trajectory (and filter log) scored against a reference.

This is the file-reading side of :mod:`pcslam.evaluation`: it reads ``OUT/trajectory.tum``,
``OUT/slam_log.npz`` and the reference (a dataset's ground truth, a TUM file, or the truth
saved in the log) and hands plain arrays to the numpy-only functions of
:mod:`pcslam.evaluation.trajectory` and :mod:`pcslam.evaluation.consistency`. The dataset
reader is imported only when a dataset is the reference.
"""

from __future__ import annotations

import contextlib
import math
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from pcslam import PcslamError
from pcslam.evaluation.consistency import chi2_band, nees
from pcslam.evaluation.trajectory import associate, ate, path_length, rpe
from pcslam.io.trajectory import read_tum

#: RPE spacings reported, m of travelled reference path.
RPE_DELTAS = (1.0, 10.0)
#: Suffixes read as TUM trajectory files; anything else is opened as a dataset.
TUM_SUFFIXES = (".tum", ".txt")
#: Least share of the poses that could be matched (the fewer of the run's and the
#: reference's) that must find a partner within ``max_dt``: fewer means another time
#: base (another dataset), and scores over a sliver of the run would not describe it.
MIN_MATCHED_SHARE = 0.1
#: m and rad: a dataset's ground truth and the truth a run saved from that dataset agree
#: to rounding (both are the bag's float64 poses).
TRUTH_TOLERANCE = 1e-6


def read_log(path: Path, steps: int | None = None) -> dict[str, np.ndarray]:
    """The arrays of a run's ``slam_log.npz`` (no pickles), checked for what the
    evaluation reads: one row per step (``steps``: the trajectory's poses), poses of three
    finite numbers, covariances 3 x 3.

    Raises :class:`PcslamError` naming the file when it is damaged or from another run.
    """
    try:
        with np.load(path, allow_pickle=False) as npz:
            log = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, KeyError) as exc:
        raise PcslamError(
            f"{path}: cannot be read as the log of a run ({type(exc).__name__}: {exc}); it "
            "is damaged or not pcslam's. Run the SLAM stage again, or remove it to score "
            "only the trajectory against --reference."
        ) from None
    n = len(log["stamps"]) if "stamps" in log else steps
    if steps is not None and n != steps:
        raise PcslamError(
            f"{path}: {n} steps but trajectory.tum has {steps} poses; the two files are "
            "from different runs."
        )
    for key, shape in (("truth", (3,)), ("odometry", (3,)), ("covs", (3, 3))):
        if key not in log:
            continue
        a = log[key]
        if a.dtype.kind not in "fiu" or a.shape != (n, *shape):
            raise PcslamError(
                f"{path}: {key!r} has shape {a.shape} ({a.dtype}), not {(n, *shape)}; the "
                "log is damaged or from another version. Run the SLAM stage again."
            )
        if key != "covs" and not np.all(np.isfinite(a)):  # (covariances are screened)
            raise PcslamError(
                f"{path}: {key!r} holds values that are not finite; the log is damaged. "
                "Run the SLAM stage again."
            )
    return log


def _world_of_run(out_dir: Path) -> dict[str, Any] | None:
    """The world a run folder's dataset was recorded in: its manifest's (what the run
    read from the dataset), else its config's (a folder written without one)."""
    from pcslam.io.runfolder import read_manifest

    manifest = read_manifest(out_dir)
    if manifest is not None:
        world = manifest.get("world")
        return world if isinstance(world, dict) else None
    cfg_file = out_dir / "config.yaml"
    if not cfg_file.is_file():
        return None
    from pcslam.config import load_config

    cfg = load_config(cfg_file)
    return {"name": Path(cfg.world.name).stem, "seed": cfg.world_seed}


def _same_world(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Whether two world descriptions (a bag's metadata ``world``) name the same world:
    the same name, and the same generator, seed and parameters where both give them
    (file paths are left out: the same mesh lies elsewhere on another machine)."""
    if a.get("name") != b.get("name"):
        return False
    return all(a[k] == b[k] for k in ("generator", "seed", "params") if k in a and k in b)


def _check_same_truth(path: Path, ref: np.ndarray, truth: np.ndarray, log_file: Path) -> None:
    """A dataset reference of a run whose log saved its ground truth must be that truth
    (the run read it from the same dataset): anything else is another run's dataset."""
    d = np.hypot(*(ref[:, :2] - truth[:, :2]).T)
    turn = np.abs(np.angle(np.exp(1j * (ref[:, 2] - truth[:, 2]))))
    if d.size and (d.max() > TRUTH_TOLERANCE or turn.max() > TRUTH_TOLERANCE):
        raise PcslamError(
            f"{path}: its ground truth differs from the truth {log_file.name} saved with "
            f"the run by up to {d.max():.3g} m, so it is not the dataset this run was made "
            "from. Pass that dataset (the run's own run.mcap), or evaluate without "
            "--reference to use the saved truth."
        )


def _reference_from_dataset(path: Path, out_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth stamps ``(k,)`` and poses ``(k, 3)`` of a dataset's frames.

    A dataset that names the world it was recorded in (a simulated bag) must name the
    world of the run.
    """
    from pcslam.config import DatasetConfig, load_config
    from pcslam.datasets import open_dataset

    # The run's own config names the topics it read; fall back to the defaults.
    cfg_file = out_dir / "config.yaml"
    cfg = load_config(cfg_file).dataset if cfg_file.is_file() else DatasetConfig()
    ds = open_dataset(path, cfg)
    theirs = (ds.info.metadata or {}).get("world")
    ours = _world_of_run(out_dir)
    if isinstance(theirs, dict) and ours is not None and not _same_world(theirs, ours):
        raise PcslamError(
            f"{path}: recorded in the world {theirs.get('name')!r}, but the run "
            f"{out_dir} was made in {ours.get('name')!r}"
            + (f" (seed {ours['seed']})" if ours.get("seed") is not None else "")
            + "; pass the dataset of this run (its run.mcap) as --reference."
        )
    if not ds.info.has_truth:
        raise PcslamError(
            f"{path}: the dataset has no ground-truth topic ({cfg.topics.ground_truth!r}), so it "
            "cannot be the reference; pass a TUM file of the true poses as --reference."
        )
    stamps, poses = [], []
    for frame in ds.frames():
        if frame.truth is not None:
            stamps.append(frame.stamp)
            poses.append(np.asarray(frame.truth.pose, dtype=float)[:3])
    if not stamps:
        raise PcslamError(f"{path}: no frame of the dataset carries a ground-truth pose.")
    return np.array(stamps), np.array(poses)


def json_ready(value: Any) -> Any:
    """JSON-ready: numpy scalars, booleans and arrays to Python, NaN / inf to None, paths
    to strings (nested dicts and lists too)."""
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float | np.floating):
        v = float(value)
        return v if math.isfinite(v) else None
    return value


def _trajectory_metrics(reference: np.ndarray, estimate: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {
        "ate": ate(reference, estimate),
        "ate_aligned": ate(reference, estimate, align=True),
    }
    for d in RPE_DELTAS:
        out[f"rpe_{d:g}m"] = rpe(reference, estimate, delta=d, unit="m")
    return out


def _nees_metrics(
    reference: np.ndarray, estimate: np.ndarray, covs: np.ndarray, confidence: float = 0.95
) -> dict[str, Any]:
    """Single-run NEES (3 dof) over the steps whose covariance is positive definite."""
    eig = np.linalg.eigvalsh(0.5 * (covs + np.swapaxes(covs, 1, 2)))
    ok = np.all(np.isfinite(covs), axis=(1, 2)) & (eig.min(axis=1) > 0)
    lo, hi = chi2_band(3, 1, confidence)
    out: dict[str, Any] = {
        "dof": 3,
        "confidence": confidence,
        "band": [lo, hi],
        "steps": int(ok.sum()),
        "skipped": int((~ok).sum()),
    }
    if not ok.any():
        return {**out, "mean": float("nan"), "inside_pct": float("nan")}
    e = nees(reference[ok], estimate[ok], covs[ok])
    out["mean"] = float(e.mean())
    out["median"] = float(np.median(e))
    out["inside_pct"] = float(100 * np.mean((e >= lo) & (e <= hi)))
    out["above_pct"] = float(100 * np.mean(e > hi))
    return out


def _nis_metrics(innovations: np.ndarray, confidence: float = 0.95) -> dict[str, Any]:
    """NIS of the landmark updates (2 dof each), from the log's ``innovations``."""
    lo, hi = chi2_band(2, 1, confidence)
    nis = np.asarray(innovations, dtype=float).reshape(-1, 5)[:, 4]
    out: dict[str, Any] = {"dof": 2, "confidence": confidence, "band": [lo, hi]}
    out["updates"] = int(nis.size)
    if not nis.size:
        return {**out, "mean": float("nan"), "inside_pct": float("nan")}
    out["mean"] = float(nis.mean())
    out["inside_pct"] = float(100 * np.mean((nis >= lo) & (nis <= hi)))
    return out


def evaluate_run(
    out_dir: str | Path,
    reference: str | Path | None = None,
    *,
    max_dt: float = 0.01,
    shown_as: str | Path | None = None,
) -> dict[str, Any]:
    """Score a SLAM run folder against a reference trajectory.

    Parameters
    ----------
    out_dir : the folder ``pcslam slam`` wrote: ``trajectory.tum`` (required) and
        ``slam_log.npz`` (optional: covariances, dead-reckoned odometry, ground truth).
    reference : a dataset (bag folder, ``.mcap``, ``.db3``, ``.bag``: its ground-truth
        poses), a TUM file (``.tum`` / ``.txt``), or None for the truth saved in
        ``slam_log.npz``.
    max_dt : float, s — largest time difference when matching the estimate's stamps to an
        external reference's (as evo's ``--t_max_diff``).
    shown_as : the folder's name in the result (default ``out_dir``): a run written under
        a temporary name gives its final one; a reference inside the folder is named
        below it.

    Returns
    -------
    dict (JSON-ready: NaN written as None) with
        ``run``, ``reference`` (``source``, ``poses``, ``matched``, ``max_dt``,
        ``path_length_m`` of the matched reference);
        ``slam``: ``ate``, ``ate_aligned`` (SE(2) Umeyama), ``rpe_1m``, ``rpe_10m`` (see
        :func:`~pcslam.evaluation.trajectory.ate` and
        :func:`~pcslam.evaluation.trajectory.rpe`), and when the log has covariances
        ``nees`` (single run, 3 dof: ``mean``, ``inside_pct`` of the 95 % chi-square
        band) and ``nis`` (landmark updates, 2 dof);
        ``dead_reckoning``: the same trajectory figures for the wheel odometry, when the
        log has it; ``relocalised`` / ``smoothed``: the same for the mapping step's
        ``trajectory_relocalised.tum`` / ``trajectory_smoothed.tum``, when there is one.

    Raises
    ------
    PcslamError
        No ``trajectory.tum`` in ``out_dir``; no reference (none given and no truth in the
        log); a reference that cannot be read or shares no time stamps with the run.
    """
    out_dir = Path(out_dir)
    traj = out_dir / "trajectory.tum"
    if not out_dir.is_dir():
        raise PcslamError(f"{out_dir}: no such run folder.")
    if not traj.is_file():
        raise PcslamError(
            f"{out_dir}: no trajectory.tum in the folder; evaluate the output folder of "
            "`pcslam slam DATASET -o OUT` or `pcslam run`."
        )
    stamps, poses = read_tum(traj)
    log_file = out_dir / "slam_log.npz"
    log = read_log(log_file, len(stamps)) if log_file.is_file() else {}
    shown = Path(out_dir if shown_as is None else shown_as)

    if reference is None:
        if "truth" not in log:
            why = "its slam_log.npz has no ground truth" if log else "it has no slam_log.npz"
            raise PcslamError(
                f"{out_dir}: no reference trajectory: {why}. Pass --reference with the "
                "dataset (run.mcap) or a TUM file of the true poses."
            )
        ref_stamps, ref_poses = stamps, np.asarray(log["truth"], dtype=float)
        source = f"{log_file.name} (truth)"
        idx_est = idx_ref = np.arange(len(stamps))
    else:
        ref_path = Path(reference)
        if not ref_path.exists():
            raise PcslamError(f"{ref_path}: reference not found.")
        from_dataset = not (ref_path.is_file() and ref_path.suffix.lower() in TUM_SUFFIXES)
        if from_dataset:
            ref_stamps, ref_poses = _reference_from_dataset(ref_path, out_dir)
        else:
            ref_stamps, ref_poses = read_tum(ref_path)
        source = str(ref_path)
        with contextlib.suppress(ValueError):  # inside the run folder: named below it
            source = str(shown / ref_path.resolve().relative_to(out_dir.resolve()))
        idx_est, idx_ref = associate(stamps, ref_stamps, max_dt)
        need = max(2, math.ceil(MIN_MATCHED_SHARE * min(len(stamps), len(ref_stamps))))
        if len(idx_est) < need:
            raise PcslamError(
                f"{ref_path}: only {len(idx_est)} of the run's {len(stamps)} time stamps "
                f"have a reference pose within {max_dt} s (at least {need} needed); is it "
                "the dataset of this run? Pass the reference recorded with the run's "
                "dataset, or a wider --max-dt if its clock is coarser."
            )
        if from_dataset and "truth" in log:
            _check_same_truth(ref_path, ref_poses[idx_ref], log["truth"][idx_est], log_file)

    ref = ref_poses[idx_ref]
    result: dict[str, Any] = {
        "run": str(shown),
        "reference": {
            "source": source,
            "poses": len(ref_stamps),
            "matched": len(idx_est),
            "max_dt": max_dt,
            "path_length_m": float(path_length(ref)[-1]),
        },
        "slam": _trajectory_metrics(ref, poses[idx_est]),
    }
    if "covs" in log:
        covs = np.asarray(log["covs"], dtype=float)[idx_est]
        result["slam"]["nees"] = _nees_metrics(ref, poses[idx_est], covs)
    if "log_innovations" in log:
        result["slam"]["nis"] = _nis_metrics(log["log_innovations"])
    if "odometry" in log:
        odom = np.asarray(log["odometry"], dtype=float)[idx_est]
        result["dead_reckoning"] = _trajectory_metrics(ref, odom)
    for name in ("relocalised", "smoothed"):
        # The mapping step's pose set, when it wrote one (same stamps as the run's).
        other = out_dir / f"trajectory_{name}.tum"
        if other.is_file():
            o_stamps, o_poses = read_tum(other)
            if len(o_stamps) == len(stamps):
                result[name] = _trajectory_metrics(ref, o_poses[idx_est])
    return json_ready(result)


#: The estimates a headline table compares, in column order, with their column titles.
HEADLINE_SOURCES = (("slam", "slam"), ("dead_reckoning", "dead reckoning"))


def _headline_specs() -> list[tuple[str, str, str, int, bool]]:
    """``(label with unit, group, key, digits, slam only)`` of each headline row."""
    rows = [("ATE rmse (m)", "ate", "rmse"), ("ATE mean (m)", "ate", "mean")]
    rows += [("ATE max (m)", "ate", "max"), ("ATE heading rmse (deg)", "ate", "rot_rmse_deg")]
    rows += [("ATE aligned rmse (m)", "ate_aligned", "rmse")]
    for d in RPE_DELTAS:
        key = f"rpe_{d:g}m"
        rows += [
            (f"RPE {d:g}m rmse (m)", key, "rmse"),
            (f"RPE {d:g}m heading rmse (deg)", key, "rot_rmse_deg"),
            (f"RPE {d:g}m drift (%)", key, "drift_pct"),
            (f"RPE {d:g}m pairs", key, "pairs"),
        ]
    specs = [(label, group, key, 4, False) for label, group, key in rows]
    specs += [
        ("NEES mean (3 dof)", "nees", "mean", 2, True),
        ("NEES inside 95% band (%)", "nees", "inside_pct", 2, True),
        ("NIS mean (2 dof)", "nis", "mean", 2, True),
        ("NIS inside 95% band (%)", "nis", "inside_pct", 2, True),
    ]
    return specs


def headline_table(evaluation: dict[str, Any]) -> tuple[list[str], list[tuple[str, list, int]]]:
    """The figures a person reads first of an evaluation (:func:`evaluate_run`'s result):
    what ``pcslam evaluate`` prints and the report's headline shows, from this one place.

    Returns
    -------
    columns : list of str — the estimates compared (``slam``, ``dead reckoning`` when the
        log had the odometry).
    rows : list of ``(label, values, digits)`` — the label names the unit; ``values`` has
        one entry per column (a number, or None where that estimate lacks the figure,
        e.g. NEES of dead reckoning); ``digits`` after the point to show.
    """
    sources = [(key, title) for key, title in HEADLINE_SOURCES if key in evaluation]
    rows = []
    for label, group, key, digits, slam_only in _headline_specs():
        if slam_only and group not in evaluation.get("slam", {}):
            continue
        values = [
            None if slam_only and s != "slam" else (evaluation[s].get(group) or {}).get(key)
            for s, _ in sources
        ]
        rows.append((label, values, digits))
    return [title for _, title in sources], rows
