"""What a run of the loop keeps, frame by frame, and the :class:`SlamResult` made of it."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pcslam.ekf import EkfFilter, LineModel, UpdateResult
from pcslam.slam.frontend import FrameInputs
from pcslam.slam.result import SlamResult
from pcslam.types import Frame


@dataclass
class StepStats:
    """One frame's row of :attr:`SlamResult.log` (the fields are its keys): landmarks
    in the filter, observations made, matched (applied), new and ambiguous, their NIS
    summed over ``nis_dof`` degrees of freedom, the landmarks' correction of the pose
    and the largest robot gain of their updates, the scan matching's weight per axis,
    and whether the filter stepped (a frame between steps has zeros)."""

    n_landmarks: int
    n_observed: int = 0
    n_matched: int = 0
    n_new: int = 0
    n_ambiguous: int = 0
    nis: float = 0.0
    nis_dof: int = 0
    correction: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gain_robot: float = 0.0
    scan_weight: np.ndarray = field(default_factory=lambda: np.zeros(3))
    filter_step: bool = True

    def add_update(self, res: UpdateResult, dim: int) -> None:
        """A landmark update of ``dim`` degrees of freedom: counted, its NIS summed, its
        robot gain's norm the largest so far or not."""
        self.n_matched += 1
        self.nis += res.nis
        self.nis_dof += dim
        self.gain_robot = max(self.gain_robot, float(np.linalg.norm(res.K_robot)))


class Recorder:
    """A run's record: each frame's pose and covariance, inputs (:class:`FrameInputs`,
    for a replay and the smoother) and :class:`StepStats`, and the run's events,
    sightings, applied associations, innovations and how often each landmark was seen.
    Calls ``progress(done, total)`` every 50 frames.

    What a step hands the recorder (:meth:`frame`: the frame, the filter's pose and
    covariance, the front end's inputs) is what a back end beside the filter takes too.
    """

    def __init__(
        self, total: int | None = None, progress: Callable[[int, int], None] | None = None
    ) -> None:
        self.total = total
        self.progress = progress
        self.stamps: list[float] = []
        self.poses: list[np.ndarray] = []
        self.covs: list[np.ndarray] = []
        self.odometry: list[np.ndarray] = []
        self.truth: list[np.ndarray | None] = []
        self.z: list[float] = []
        self.rows: list[StepStats] = []
        self.inputs: list[FrameInputs] = []
        self.events: list[dict[str, Any]] = []
        self.sightings: list[tuple[int, int, np.ndarray]] = []
        self.matches: list[tuple[int, int, int]] = []
        self.innovations: list[tuple[float, ...]] = []
        self.times_seen: dict[int, int] = {}

    def __len__(self) -> int:
        return len(self.stamps)

    def frame(self, frame: Frame, pose, cov, inputs: FrameInputs, stats: StepStats) -> None:
        """One frame's estimate, inputs and statistics."""
        self.inputs.append(inputs)
        self.stamps.append(frame.stamp)
        self.poses.append(pose)
        self.covs.append(cov)
        self.odometry.append(np.asarray(frame.odom.pose, dtype=float))
        self.truth.append(None if frame.truth is None else np.asarray(frame.truth.pose))
        self.z.append(frame.odom.z)
        self.rows.append(stats)
        if self.progress is not None and (k := len(self.stamps) - 1) % 50 == 0:
            self.progress(k + 1, self.total or 0)

    def event(self, step: int, kind: str, message: str) -> None:
        self.events.append({"step": step, "kind": kind, "message": message})

    def sighting(self, k: int, lm_id: int, extent: np.ndarray) -> None:
        """Frame ``k`` saw landmark ``lm_id`` over ``extent`` (sensor frame, (2, 2))."""
        self.sightings.append((k, lm_id, extent))

    def match(self, k: int, i: int, lm_id: int) -> None:
        """Frame ``k``'s observation ``i`` updated landmark ``lm_id``."""
        self.matches.append((k, i, lm_id))

    def innovation(self, k: int, lm_id: int, res: UpdateResult) -> None:
        self.innovations.append((k, lm_id, *res.nu[:2], res.nis))

    def seen(self, lm_id: int) -> None:
        self.times_seen[lm_id] = self.times_seen.get(lm_id, 0) + 1

    def log(self) -> dict[str, np.ndarray]:
        """:attr:`SlamResult.log`: the rows as arrays, and the innovations.

        A frame between filter steps moved under the next step's motion input: its scan
        weight is that step's (none after the last step)."""
        weight = np.zeros(3)
        for row in reversed(self.rows):
            if row.filter_step:
                weight = row.scan_weight
            else:
                row.scan_weight = weight
        columns = {
            f.name: np.asarray([getattr(row, f.name) for row in self.rows])
            for f in dataclasses.fields(StepStats)
        }
        return columns | {"innovations": np.array(self.innovations, dtype=float).reshape(-1, 5)}


def map_landmarks(
    filt: EkfFilter, times_seen: dict[int, int], ids: list[int] | None = None
) -> list[dict[str, Any]]:
    """The filter's landmarks (or those of ``ids``) as :attr:`SlamResult.landmarks`
    (lines in Hessian form: ``rho >= 0``)."""
    landmarks = []
    for lm_id in filt.landmark_ids if ids is None else ids:
        mean, cov = filt.landmark(lm_id)
        kind = filt.layout.kind_of(lm_id)
        if kind == "line":
            mean, cov = LineModel.hessian_form(mean, cov)
        params = (
            {"rho": float(mean[0]), "alpha": float(mean[1])}
            if kind == "line"
            else {"x": float(mean[0]), "y": float(mean[1])}
        )
        landmarks.append(
            {
                "id": int(lm_id),
                "type": kind,
                "params": params,
                "covariance": np.asarray(cov).tolist(),
                "times_seen": int(times_seen.get(lm_id, 0)),
            }
        )
    return landmarks


def build_result(rec: Recorder, filt: EkfFilter, planes: dict[str, Any]) -> SlamResult:
    """The run's :class:`SlamResult` from its record, its filter's final map and the
    vertical scanner's ``planes``."""
    has_truth = all(t is not None for t in rec.truth)
    return SlamResult(
        stamps=np.asarray(rec.stamps),
        poses=np.asarray(rec.poses),
        covs=np.asarray(rec.covs),
        odometry=np.asarray(rec.odometry),
        truth=np.asarray(rec.truth, dtype=float) if has_truth else None,
        z=np.asarray(rec.z),
        landmarks=map_landmarks(filt, rec.times_seen),
        log=rec.log(),
        events=rec.events,
        planes=planes,
        sightings=np.array(
            [[f, lm, *ext.ravel()] for f, lm, ext in rec.sightings], dtype=float
        ).reshape(-1, 6),
        inputs=rec.inputs,
        matches=np.array(rec.matches, dtype=int).reshape(-1, 3),
    )
