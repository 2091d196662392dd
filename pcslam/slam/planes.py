"""The vertical scanner's part in the loop: its wall planes as further observations of
the wall lines the horizontal scanner maps, its floor and ceiling planes for the map."""

from __future__ import annotations

from typing import Any

import numpy as np

from pcslam.ekf import EkfFilter, LineModel, nearest_neighbour
from pcslam.features.planes import PlaneExtractor, wall_plane_to_line
from pcslam.slam.frontend import MIN_LINE_RHO, Observation
from pcslam.types import Frame


class VerticalPlanes:
    """A window of vertical scans, placed by the estimated poses, segmented into planes
    every ``window`` landmark steps: each wall plane updates the wall line it matches
    (nearest neighbour; one landmark, two sensors).

    Parameters
    ----------
    extractor : PlaneExtractor
    mount : (4, 4) float — the vertical laser's ``base_T_sensor``.
    window : int — landmark steps per segmentation (``experimental.features.planes.window``).
    rng : numpy Generator — the planes' own draws (the scan's lines stay the same
        whether or not the planes drew first: a replay relies on it).
    line_floor : (2, 2) float — the wall lines' covariance floor.
    sided : bool — ``experimental.slam.association.line_sides``.
    """

    def __init__(
        self,
        extractor: PlaneExtractor,
        mount: np.ndarray,
        window: int,
        rng: np.random.Generator,
        line_floor: np.ndarray,
        sided: bool,
    ) -> None:
        self.extractor = extractor
        self.mount = np.asarray(mount)
        self.window_size = int(window)
        self.rng = rng
        self.line_floor = line_floor
        # Lines from wall planes are in the base frame: a line model with no mount.
        self.line_model = LineModel(mount=(0.0, 0.0, 0.0), sided=sided)
        self.start()

    def start(self) -> None:
        """A run starts: an empty window, nothing segmented yet."""
        self.window: list[np.ndarray] = []
        self.segmented = 0
        self.wall_updates = 0
        self.floor_ceiling: list[dict[str, Any]] = []

    def summary(self) -> dict[str, Any]:
        """:attr:`~pcslam.slam.result.SlamResult.planes` of the run."""
        return self.counts(self.segmented, self.wall_updates, self.floor_ceiling)

    @staticmethod
    def counts(
        segmented: int = 0, wall_updates: int = 0, floor_ceiling: list | None = None
    ) -> dict[str, Any]:
        """:attr:`~pcslam.slam.result.SlamResult.planes`: planes segmented, wall planes
        that updated a wall line, the floor and ceiling planes (none: no vertical
        scanner)."""
        return {
            "segmented": segmented,
            "wall_updates": wall_updates,
            "floor_ceiling": [] if floor_ceiling is None else floor_ceiling,
        }

    def add(self, frame: Frame, pose: np.ndarray) -> None:
        """A frame's vertical scan into the window, placed by ``pose``."""
        self.window.append(self.points(frame, pose))

    def step(self, k: int, frame: Frame, filt: EkfFilter, gate: float, gate_new: float) -> None:
        """A landmark step ``k``: its scan into the window at the filter's pose; a full
        window is segmented and its wall planes update their lines (``gate``,
        ``gate_new``: the association's quantiles)."""
        self.add(frame, filt.pose)
        if len(self.window) < self.window_size:
            return
        p_obs, level = self.observations(self.window, filt.pose)
        self.window.clear()
        self.segmented += len(p_obs) + len(level)
        self.floor_ceiling.extend(
            {"step": k, "kind": pl.kind, "normal": pl.normal.tolist(), "d": pl.d} for pl in level
        )
        lines_only = [i for i in filt.landmark_ids if filt.layout.kind_of(i) == "line"]
        for d in nearest_neighbour(filt, p_obs, lines_only, gate, gate_new):
            if d.kind == "match":
                z, R, model = p_obs[d.obs]
                if filt.update(d.lm_id, z, R, model).applied:
                    self.wall_updates += 1

    def points(self, frame: Frame, pose: np.ndarray, step: int = 6) -> np.ndarray:
        """Every ``step``-th echo of the vertical scan, in the world, placed by ``pose``.

        Returns
        -------
        (k, 3) float, m
        """
        scan = frame.scan_v
        if scan is None:
            return np.zeros((0, 3))
        r = np.asarray(scan.ranges, dtype=float)[::step]
        a = scan.angles[::step]
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(r) & (r >= scan.range_min) & (r <= scan.range_max)
        local = np.column_stack([r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok]), np.zeros(ok.sum())])
        m = self.mount
        base = local @ m[:3, :3].T + m[:3, 3]
        c, s_ = np.cos(pose[2]), np.sin(pose[2])
        world = np.column_stack(
            [
                pose[0] + c * base[:, 0] - s_ * base[:, 1],
                pose[1] + s_ * base[:, 0] + c * base[:, 1],
                base[:, 2] + frame.odom.z,
            ]
        )
        return world

    def observations(self, window: list[np.ndarray], pose: np.ndarray):
        """Wall lines ``(z, R, model)`` in the base frame from a window of vertical scans.

        The window's points (placed by the estimated poses) are brought into the current
        base frame and segmented into planes; each vertical wall plane is a further
        observation of a wall line the horizontal scanner maps (one landmark, two
        sensors). Floor and ceiling planes are returned separately, for the map.
        """
        pts = np.vstack(window)
        if len(pts) < 3:
            return [], []
        c, s_ = np.cos(pose[2]), np.sin(pose[2])
        dx, dy = pts[:, 0] - pose[0], pts[:, 1] - pose[1]
        local = np.column_stack([c * dx + s_ * dy, -s_ * dx + c * dy, pts[:, 2]])
        planes = self.extractor.extract(local, self.rng, viewpoint=np.array([0.0, 0.0, 1.0]))
        obs: list[Observation] = []
        level = []
        for plane in planes:
            if plane.kind != "wall":
                level.append(plane)
                continue
            line = wall_plane_to_line(plane)
            if line.rho < MIN_LINE_RHO:
                continue
            # The window's poses are estimates too: a plane fitted to them is not better
            # than the wall lines the horizontal scans give from the same stretch.
            obs.append((line.z, 4.0 * line.cov + self.line_floor, self.line_model))
        return obs, level
