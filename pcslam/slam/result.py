"""What the SLAM stage produces, and its files."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pcslam.config import PcslamConfig
from pcslam.geometry.se2 import compose
from pcslam.io.atomic import atomic_path, write_text
from pcslam.io.trajectory import write_kitti, write_tum
from pcslam.slam.frontend import FrameInputs
from pcslam.slam.settings import horizontal_mount


@dataclass
class SlamResult:
    """What the SLAM stage produced.

    Attributes
    ----------
    stamps : (k,) float, s
    poses : (k, 3) float — estimated robot poses.
    covs : (k, 3, 3) float — their covariances.
    odometry : (k, 3) float — the dead-reckoned wheel poses of the dataset.
    truth : (k, 3) float or None — ground truth, when the dataset had it.
    z : (k,) float, m — base height (from the odometry).
    landmarks : list of dict — the final map (id, type, params, covariance, times_seen).
    log : dict of arrays — per-frame records for the report (landmark counts, association
        decisions, NIS, the correction applied to the pose and the robot gain, the scan
        matching's weight, ``filter_step``: whether the filter stepped at that frame,
        see ``experimental.slam.schedule.step_every``), and ``innovations`` (m, 5):
        frame, landmark id, innovation (2), NIS of each update.
    events : list of dict — divergence and input events.
    planes : dict — planes from the vertical scanner: how many were segmented, how many
        wall planes updated a wall line, and the floor/ceiling planes (base frame).
    sightings : (s, 6) float — every matched observation: frame index, landmark id, and
        its extent in the sensor frame (line end points, or a point twice) ``x0 y0 x1 y1``.
    inputs : list of FrameInputs or None — per-frame motion inputs and observations, in
        memory only (not saved), for :func:`relocalise`.
    matches : (m, 3) int — every association the filter applied: frame index, index of
        the observation in that frame's ``inputs[frame].obs``, landmark id (for
        :func:`pcslam.ekf.smoother.smooth_run`).
    """

    stamps: np.ndarray
    poses: np.ndarray
    covs: np.ndarray
    odometry: np.ndarray
    truth: np.ndarray | None
    z: np.ndarray
    landmarks: list[dict[str, Any]]
    log: dict[str, np.ndarray]
    events: list[dict[str, Any]] = field(default_factory=list)
    sightings: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    planes: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    inputs: list[FrameInputs] | None = field(default=None, repr=False)
    matches: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=int))


def save_slam(result: SlamResult, out: str | Path, cfg: PcslamConfig) -> dict[str, Path]:
    """Write a SLAM result's files into ``out``; every write atomic.

    Returns the paths by role: trajectory (TUM), kitti, landmarks, log, events.
    """
    from pcslam.config import save_config

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = {"config": save_config(cfg, out / "config.yaml")}
    files["trajectory"] = write_tum(out / "trajectory.tum", result.stamps, result.poses, result.z)
    files["kitti"] = write_kitti(out / "trajectory.kitti", result.poses, result.z)
    files["landmarks"] = write_text(
        out / "landmarks.json", json.dumps({"landmarks": result.landmarks}, indent=1) + "\n"
    )
    arrays = {f"log_{k}": v for k, v in result.log.items()}
    arrays.update(
        stamps=result.stamps, poses=result.poses, covs=result.covs, odometry=result.odometry
    )
    arrays["sightings"] = result.sightings
    if result.truth is not None:
        arrays["truth"] = result.truth
    path = out / "slam_log.npz"
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    files["log"] = path
    files["events"] = write_text(
        out / "events.json", json.dumps({"events": result.events}, indent=1) + "\n"
    )
    return files


def landmark_geometry(
    result: SlamResult, extrinsics: dict[str, np.ndarray], cfg: PcslamConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Drawable map: each line landmark as the segment its sightings covered, and points.

    The sightings' end points are placed with the estimated poses and projected onto the
    landmark's line, so a wall is drawn as far as it was seen.

    Returns
    -------
    segments : (l, 2, 2) float, m;  points : (p, 2) float, m.
    """
    mount = horizontal_mount(cfg, extrinsics)
    sight = result.sightings
    segs, pts = [], []
    for lm in result.landmarks:
        if lm["type"] == "point":
            pts.append((lm["params"]["x"], lm["params"]["y"]))
            continue
        rho, alpha = lm["params"]["rho"], lm["params"]["alpha"]
        rows = sight[sight[:, 1] == lm["id"]]
        if not len(rows):
            continue
        sensor = compose(result.poses[rows[:, 0].astype(int)], mount)
        ends = np.vstack(
            [
                compose(
                    sensor, np.column_stack([rows[:, 2 + 2 * e : 4 + 2 * e], np.zeros(len(rows))])
                )
                for e in (0, 1)
            ]
        )[:, :2]
        n = np.array([np.cos(alpha), np.sin(alpha)])
        d = np.array([-n[1], n[0]])
        t = (ends @ d).reshape(2, -1)
        lo, hi = np.minimum(t[0], t[1]), np.maximum(t[0], t[1])
        foot = rho * n
        # One line landmark can be several collinear walls (rooms either side of a
        # corridor): draw the stretches its sightings covered, not their hull.
        order = np.argsort(lo)
        start, stop = lo[order[0]], hi[order[0]]
        for i in order[1:]:
            if lo[i] > stop + 0.3:
                segs.append((foot + start * d, foot + stop * d))
                start, stop = lo[i], hi[i]
            else:
                stop = max(stop, hi[i])
        segs.append((foot + start * d, foot + stop * d))
    return np.array(segs, dtype=float).reshape(-1, 2, 2), np.array(pts, dtype=float).reshape(-1, 2)
