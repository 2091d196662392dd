"""Configuration: one pydantic model per concern, nested in :class:`PcslamConfig`.

Every field has a default that runs out of the box and a description; a YAML file
overrides any subset. The top-level sections are what a user sets (``pcslam config
dump``); ``experimental`` holds the algorithms' internals, the off-by-default
experiments and the ground-truth ablation (``pcslam config dump --all``). Classes are
built from their section (``IcpOdometry(cfg.experimental.scan_matching, ...)``), so each
default lives here once. The settings that are ``'auto'`` are resolved here too
(:class:`SlamSettings`, :meth:`ScanMatchingConfig.guess_sigma`), and a file in the
keys of an earlier version loads through :data:`MOVED` with a warning per key.
"""

from __future__ import annotations

import copy
import difflib
import logging
import math
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    NonNegativeFloat,
    PositiveFloat,
    ValidationError,
    field_validator,
    model_validator,
)

from pcslam import ConfigError
from pcslam.io.atomic import write_text

log = logging.getLogger(__name__)


def _auto_or_at_least_0(value):
    if value != "auto" and value < 0:
        raise ValueError("must be 'auto' or at least 0")
    return value


#: A setting that is a number >= 0 or ``"auto"`` (resolved by its section's model).
AutoOrNonNegative = Annotated[float | Literal["auto"], AfterValidator(_auto_or_at_least_0)]


#: Seeds are non-negative (numpy's generators take no others) and fit an int64, as they
#: are stored with a run.
SEED_RANGE = {"ge": 0, "le": 2**63 - 1}

#: ``experimental.slam.schedule.step_period: auto`` with scan matching (s): the
#: registrations it saves are the stage's cost; the wheels alone step at every frame.
AUTO_STEP_PERIOD = 0.1
#: ``experimental.slam.motion.alpha_trans: auto``: where the wheel calibration takes the
#: wheels' scale error out of their increments, and where white noise must cover it.
AUTO_ALPHA_TRANS = (0.004, 0.08)
#: ``experimental.scan_matching.follow_guess_sigma: auto`` where the registered pose is
#: not a measurement of a filter that predicts with the same wheels (m and rad alike).
AUTO_FOLLOW_GUESS_SIGMA = 0.02
#: ``slam.workers: auto``: frames a run needs before the SLAM stage starts a worker (its
#: start must repay), and before the relocalisation and the exports get one each.
AUTO_WORKERS_MIN_FRAMES = 400
AUTO_SIDE_WORKERS_MIN_FRAMES = 1000


class _Model(BaseModel):
    # A misspelt key is an error, not a silently ignored default; no number is inf or nan.
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


# ======================================================================== user sections


class WorldConfig(_Model):
    """Which interior to drive through, and the route."""

    name: str = Field(
        "office",
        description="a bundled world (meshes/NAME.yaml), a generator in the registry, "
        "a world spec YAML or a mesh file (OBJ, PLY, STL, GLB/GLTF, OFF)",
    )
    params: dict[str, Any] = Field(default_factory=dict, description="generator parameters")
    seed: int | None = Field(
        None, **SEED_RANGE, description="generator seed; default: the top-level seed"
    )
    up: Literal["y", "z"] = Field("z", description="up axis of a mesh file")
    scale: float = Field(1.0, gt=0, description="factor from mesh units to metres")
    start: tuple[float, float, float] | None = Field(
        None, description="start pose x, y (m), theta (rad); default: the world's"
    )
    route: list[tuple[float, float]] | None = Field(
        None, description="waypoints x, y (m); default: the world's closed loop"
    )


class RobotConfig(_Model):
    """Differential-drive base: its wheels' nominal size and its motion limits."""

    wheel_radius: float = Field(0.1, gt=0, description="nominal wheel radius, m")
    track_width: float = Field(0.5, gt=0, description="nominal distance between wheels, m")
    # An indoor robot's range; the route is laid out for as many laps as the top speed
    # could drive in the duration.
    max_speed: float = Field(0.7, gt=0, le=10, description="top speed, m/s")
    max_turn_rate: float = Field(1.0, gt=0, description="turn-rate limit, rad/s")


class WheelOdometryConfig(_Model):
    """Wheel encoders and their errors.

    Systematic: the true wheels differ from the nominal ones the odometry assumes.
    Non-systematic: each wheel slips with variance ``slip_sigma^2 |d| +
    turn_slip_sigma^2 |dtheta|`` over a step of wheel travel ``d`` and turn ``dtheta``.
    """

    ticks_per_rev: int = Field(16384, gt=0, description="encoder ticks per wheel turn")
    left_radius_error: float = Field(0.0045, description="true/nominal - 1, left wheel")
    right_radius_error: float = Field(0.005, description="true/nominal - 1, right wheel")
    track_error: float = Field(0.005, description="true/nominal - 1, track width")
    slip_sigma: float = Field(0.002, ge=0, description="per-wheel slip, m per sqrt(m)")
    turn_slip_sigma: float = Field(0.002, ge=0, description="per-wheel slip, m per sqrt(rad)")


class LaserConfig(_Model):
    """A 2D scanning laser; defaults are a Hokuyo UTM-30LX."""

    frame_id: str = Field(
        "laser_h", description="sensor frame: the name of its extrinsic in the dataset's tf"
    )
    fov_deg: float = Field(270.0, gt=0, le=360, description="field of view, deg")
    resolution_deg: float = Field(0.25, gt=0, description="angle between beams, deg")
    range_min: float = Field(0.1, ge=0, description="closest echo, m")
    range_max: float = Field(30.0, gt=0, description="farthest echo, m")
    rate_hz: float = Field(40.0, ge=0.01, le=1000, description="scans per second")
    noise_sigma: float = Field(0.01, ge=0, description="range noise at 0 m, m")
    noise_sigma_per_m: float = Field(0.0005, ge=0, description="added range noise per metre")
    dropout_prob: float = Field(0.002, ge=0, le=1, description="chance a beam returns nothing")
    xyz: tuple[float, float, float] = Field((0.25, 0.0, 0.3), description="mount in base, m")
    rpy_deg: tuple[float, float, float] = Field((0.0, 0.0, 0.0), description="mount, degrees")

    @model_validator(mode="after")
    def _ranges(self) -> LaserConfig:
        if self.range_min >= self.range_max:
            raise ValueError("range_min must be below range_max")
        return self

    @property
    def n_beams(self) -> int:
        return int(math.floor(self.fov_deg / self.resolution_deg + 1e-9)) + 1


def _vertical_default() -> LaserConfig:
    # Scan plane across the driving direction (base y-z): beam 0 points up, +90 deg left,
    # the 90 deg blind sector points down into the robot.
    return LaserConfig(frame_id="laser_v", xyz=(0.0, 0.0, 0.8), rpy_deg=(0.0, -90.0, 0.0))


class LasersConfig(_Model):
    """The two lasers: the horizontal one (the SLAM's) and the vertical one (the cloud's)."""

    horizontal: LaserConfig = Field(default_factory=LaserConfig)
    vertical: LaserConfig = Field(default_factory=_vertical_default)


class SimulateConfig(_Model):
    """Driving the route and recording."""

    duration: float | None = Field(
        None,
        gt=0,
        description="robot seconds to record (at most max_duration); default: until the "
        "route is done",
    )
    laps: int = Field(1, ge=1, le=10_000, description="times to drive the closed route")
    # The run is held in memory: the limit keeps a typo from allocating gigabytes.
    max_duration: float = Field(
        3600.0, gt=0, le=86_400, description="give up after this long, s (at most a day)"
    )
    vertical: bool = Field(True, description="record the vertical scanner")

    @model_validator(mode="after")
    def _within_max_duration(self) -> SimulateConfig:
        if self.duration is not None and self.duration > self.max_duration:
            raise ValueError(
                f"duration {self.duration:g} s is beyond max_duration "
                f"{self.max_duration:g} s: shorten the duration or raise "
                "simulate.max_duration (at most 86400 s)"
            )
        return self


class TopicsConfig(_Model):
    """A bag's topics (any bag with LaserScan + Odometry)."""

    scan_horizontal: str = Field("/scan/horizontal", description="horizontal LaserScan topic")
    scan_vertical: str = Field("/scan/vertical", description="vertical LaserScan topic")
    odom: str = Field("/odom", description="wheel Odometry topic")
    # None: a gyro is used only when named (a bag's IMU may be mounted or calibrated in
    # ways the user knows and the bag does not say).
    imu: str | None = Field(
        None,
        description="sensor_msgs/Imu topic whose gyro gives the odometry's heading, the "
        "wheels' translation turned by it (gyrodometry); none: not used",
    )
    ground_truth: str = Field("/ground_truth", description="true-pose Odometry topic, if any")
    tf_static: str = Field("/tf_static", description="static transforms (the extrinsics)")


class FramesConfig(_Model):
    """A bag's frame names."""

    odom: str = Field("odom", description="frame of the wheel odometry's poses")
    world: str = Field("world", description="frame of the true poses")
    base: str = Field("base_link", description="the robot's base frame")


class CarmenConfig(_Model):
    """CARMEN text logs (.log, .log.gz, .clf): which laser and which odometry to use."""

    laser: Literal["front", "rear"] = Field(
        "front", description="FLASER (front) or RLASER (rear) lines as the scans"
    )
    odometry: Literal["laser", "odom"] = Field(
        "laser",
        description="the odometry pose logged on each laser line, or the ODOM lines "
        "interpolated to the scan stamps",
    )
    fov_deg: float = Field(180.0, gt=0, le=360, description="field of view of FLASER/RLASER, deg")
    max_range: float = Field(
        80.0,
        gt=0,
        description="readings at or beyond are 'no echo' (+inf), m, unless the log's "
        "robot_front_laser_max / robot_rear_laser_max says otherwise",
    )
    # No CARMEN PARAM states the scan period, and a corrected log keeps one scan in
    # many: a nominal second per scan, which every step_period up to 1 s steps at.
    scan_period: float = Field(
        1.0,
        gt=0,
        le=3600,
        allow_inf_nan=False,
        description="s between scans where the log's stamps give no time (all equal or "
        "0); the scans are then timed this far apart in line order",
    )


class CorruptConfig(_Model):
    """A seeded drift applied to any dataset's odometry: the simulator's wheel-error model
    run along the dataset's odometry as if it were the true motion."""

    enabled: bool = Field(False, description="corrupt the odometry with a drift")
    scale_error: float = Field(
        0.02, gt=-0.5, lt=0.5, description="odometry distance / true distance - 1"
    )
    heading_bias_deg_per_m: float = Field(
        1.0, description="heading drift while driving, deg per m (positive: to the left)"
    )
    slip_sigma: float = Field(0.002, ge=0, description="per-wheel slip, m/sqrt(m)")
    turn_slip_sigma: float = Field(
        0.002, ge=0, description="per-wheel slip when turning, m/sqrt(rad)"
    )
    seed: int | None = Field(None, **SEED_RANGE, description="drift seed; default: the run's seed")


class DatasetConfig(_Model):
    """Reading a recorded dataset: a bag's topics and frames, a CARMEN log's choices, and
    an optional drift on its odometry."""

    topics: TopicsConfig = Field(default_factory=TopicsConfig)
    frames: FramesConfig = Field(default_factory=FramesConfig)
    carmen: CarmenConfig = Field(default_factory=CarmenConfig)
    corrupt: CorruptConfig = Field(default_factory=CorruptConfig)


class FeaturesConfig(_Model):
    """Which landmarks besides the horizontal scan's wall lines."""

    pillars: bool = Field(True, description="detect round pillars as point landmarks")
    planes: bool = Field(True, description="plane landmarks from the vertical scanner")


class SlamConfig(_Model):
    """The SLAM stage: its motion input, back end, association and processes."""

    # Fused: more accurate than the wheels alone (scripts/bench/fusion.py).
    odometry: Literal["wheels", "icp", "fused"] = Field(
        "fused",
        description="control input: wheel odometry, KISS-ICP scan matching, or the two "
        "fused by their covariances (information-weighted)",
    )
    # The graph: on the real logs' sparse scans it holds where the filter alone drifts
    # (scripts/bench/matrix.py), and on the simulated worlds it is as good.
    backend: Literal["ekf", "graph"] = Field(
        "graph",
        description="'ekf': the filter's estimate; 'graph': the filter's keyframes in a pose "
        "graph with loop closures from the scans (GTSAM), the graph's path as the result",
    )
    association: Literal["nn", "jcbb"] = Field(
        "nn",
        description="data association: nearest neighbour or joint compatibility (JCBB)",
    )
    # 3: experimental.slam.association.line_sides keeps a thin wall's far face from
    # merging into its near one.
    promote_after: int = Field(3, ge=1, description="N sightings before a landmark enters")
    # 'auto': a worker repays its start only on long runs.
    workers: int | Literal["auto"] = Field(
        "auto",
        description="processes: 1 runs everything in this one; 2 runs the scan matching "
        "in a worker process ahead of the filter (and a run's relocalisation and exports "
        "in workers beside the map stage and the report), 3 or more the scan matching and "
        "the feature extraction in one each; 'auto' is 2 on a machine with two or more "
        f"usable CPUs for runs of at least {AUTO_WORKERS_MIN_FRAMES:,} frames "
        f"({AUTO_SIDE_WORKERS_MIN_FRAMES:,} for the relocalisation and exports), else 1; "
        "the results are the same",
    )

    def processes(self, frames: int | None) -> int:
        """The SLAM stage's process count for a run of ``frames`` (when known):
        ``workers``, or for ``auto`` 2 where a worker pays
        (:data:`AUTO_WORKERS_MIN_FRAMES`, :func:`pcslam.parallel.can_spawn`), else 1."""
        if self.workers != "auto":
            return int(self.workers)
        return 2 if self.side_worker(frames, "slam.workers auto", AUTO_WORKERS_MIN_FRAMES) else 1

    def side_worker(
        self, frames: int | None, why: str, min_frames: int = AUTO_SIDE_WORKERS_MIN_FRAMES
    ) -> bool:
        """Whether a stage beside the filter (the relocalisation, the exports) runs in a
        worker process for a run of ``frames``: ``workers`` above 1, or ``auto`` with
        at least ``min_frames`` where a worker would run (``why`` names it in the log)."""
        from pcslam.parallel import wants_worker

        return wants_worker(self.workers, frames, min_frames, why)


class MappingConfig(_Model):
    """Registered cloud and occupancy grid (``pcslam.mapping``)."""

    voxel_size: float = Field(0.02, gt=0, description="cloud voxel-downsampling size, m")
    poses: Literal["online", "relocalised", "smoothed"] = Field(
        "relocalised",
        description="poses that place the scans: the filter's online estimate, a second "
        "pass against the final landmark map, or every pose re-solved with every "
        "observation the filter associated (batch smoothing; with "
        "experimental.loops.enabled, loop closures too)",
    )
    grid_resolution: float = Field(0.05, gt=0, description="occupancy cell size, m")


class MeshingConfig(_Model):
    """Surface reconstruction of the registered cloud (``pcslam.meshing``)."""

    # TSDF: every surface target met at a fraction of Poisson's time (scripts/bench/meshing.py).
    method: Literal["poisson", "ball_pivoting", "alpha", "tsdf"] = Field(
        "tsdf", description="surface reconstruction method"
    )
    voxel_size: float = Field(
        0.04,
        gt=0,
        description="TSDF voxel; Poisson's finest octree cell; ball pivoting thins the "
        "cloud to one point per voxel first, m",
    )


class EvaluationConfig(_Model):
    """Scoring the cloud and the mesh against the world (``pcslam.scoring``)."""

    taus: tuple[float, ...] = Field((0.05, 0.10), description="F-score thresholds, m")


#: What ``export.formats`` may name, and the files each writes into a run folder.
#: ``results_mcap`` is written by pcslam.pipeline.write_results (ROS 2 messages).
EXPORT_FORMATS: dict[str, str] = {
    "mesh_ply": "mesh.ply",
    "mesh_glb": "mesh.glb (glTF, +Y up, normals, colours by error or height)",
    "mesh_obj": "mesh.obj",
    "mesh_stl": "mesh.stl",
    "cloud_laz": "cloud.laz (compressed LAS, with each point's sensor origin)",
    "cloud_ply": "cloud.ply (float32)",
    "cloud_las": "cloud.las",
    "cloud_pcd": "cloud.pcd",
    "map": "map.pgm + map.yaml",
    "landmarks_csv": "landmarks.csv",
    "results_mcap": "results.mcap",
}


def _format_list(value):
    # One string (a `--formats` or `key=value` option) is a comma-separated list.
    if isinstance(value, str):
        return [part.strip() for part in value.split(",") if part.strip()]
    return value


class ExportConfig(_Model):
    """The result files a run writes beside its record (the trajectories in TUM and
    KITTI, landmarks.json, metrics.json, report.html: always written)."""

    # No cloud_ply by default: cloud.laz holds the same points (to half its 1 mm scale)
    # in a fraction of the bytes, with their sensor origins.
    formats: tuple[str, ...] = Field(
        ("mesh_ply", "mesh_glb", "cloud_laz", "map", "landmarks_csv", "results_mcap"),
        description="result files to write: any of " + ", ".join(EXPORT_FORMATS),
    )

    @field_validator("formats", mode="before")
    @classmethod
    def _split(cls, value):
        return _format_list(value)

    @field_validator("formats")
    @classmethod
    def _known(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        unknown = [name for name in value if name not in EXPORT_FORMATS]
        if unknown:
            raise ValueError(
                f"unknown format {', '.join(map(repr, unknown))}; choose from "
                f"{', '.join(EXPORT_FORMATS)} (the trajectories, landmarks.json, metrics and "
                "report are always written)"
            )
        return tuple(dict.fromkeys(value))  # each once, in the order given


class GraphConfig(_Model):
    """The pose-graph back end (``slam.backend: graph``)."""

    keyframe_distance: float = Field(
        0.5, gt=0, description="travel between the graph's keyframes, m"
    )
    keyframe_angle: float = Field(0.35, gt=0, description="or turn between keyframes, rad")


# ================================================================ experimental sections


class FollowerConfig(_Model):
    """The simulated robot's waypoint follower (pure pursuit)."""

    lookahead: float = Field(0.7, gt=0, description="pure-pursuit look-ahead distance, m")
    goal_tolerance: float = Field(0.15, gt=0, description="distance that reaches the end, m")
    max_accel: float = Field(0.5, gt=0, description="acceleration limit, m/s^2")
    max_turn_accel: float = Field(3.0, gt=0, description="turn acceleration limit, rad/s^2")


class LinesConfig(_Model):
    """RANSAC wall lines, the classic algorithm: N trials, S samples within D degrees,
    X metres to count as on the line, C readings of consensus; then the pieces a line's
    readings split into, each fitted by total least squares."""

    trials: int = Field(400, ge=1, description="N: trials per scan")
    samples: int = Field(8, ge=2, description="S: readings sampled around the seed")
    window_deg: float = Field(5.0, gt=0, description="D: sampling window, degrees")
    tolerance: float = Field(0.03, gt=0, description="X: distance to the line, m")
    # Off: a wider tolerance fits far walls inside their covariance but makes the runs'
    # shared error larger.
    tolerance_sigmas: NonNegativeFloat = Field(
        0.0,
        description="X grows to this many range-noise sigmas "
        "(experimental.features.range_sigma) where that is wider: far readings are not "
        "cut off around a noisy hypothesis (0: X alone)",
    )
    # 20 readings (5 deg of arc at 0.25 deg): short end walls enter the map early, before
    # the error along the track grows unchecked.
    consensus: int = Field(20, ge=3, description="C: readings to accept a line")
    consensus_resolution_deg: float | None = Field(
        0.25,
        gt=0,
        description="beam spacing C is meant for, deg: a scan with another spacing needs "
        "C x this / its spacing readings (the same arc of wall); None: C readings always",
    )
    batch: int = Field(16, ge=1, description="RANSAC trials scored together")
    confidence: float = Field(
        0.999, gt=0, le=1, description="stop early when no line is likely left; 1: N trials"
    )
    max_gap: float = Field(0.5, gt=0, description="split a line's readings at gaps, m")
    min_length: float = Field(0.8, gt=0, description="shortest segment kept, m")
    # Off: trimmed fits lose their bias, but the filter's noise is set for untrimmed ones.
    end_trim: float = Field(
        0.0,
        ge=0,
        description="m: a segment is fitted without its readings this close to its ends "
        "(along the line), where a door jamb's or a corner's other face lies within "
        "tolerance of it, all to one side",
    )
    # Off: it takes the fits' biases out but not the runs' shared error, which it makes larger.
    unbiased: bool = Field(
        False,
        description="take the line fits' second-order biases out: the tilt plain TLS "
        "takes from a wall seen obliquely from one side (the noise lies along the rays), "
        "and rho's pull towards the sensor by rho var_alpha / 2 (far walls)",
    )


class PillarsConfig(_Model):
    """Round pillars: clusters of readings on an arc, fitted by a circle."""

    radius_min: float = Field(0.05, gt=0, description="smallest pillar radius, m")
    radius_max: float = Field(0.6, gt=0, description="largest pillar radius, m")
    min_points: int = Field(6, ge=4, description="readings on an arc to fit a pillar")
    max_rms: float = Field(2.0, gt=0, description="circle fit RMS limit, in sigmas")
    cluster_gap: float = Field(0.15, gt=0, description="split clusters at jumps, m")


class PlanesConfig(_Model):
    """Planes (walls, floor) in windows of the vertical scanner's points, by RANSAC."""

    window: int = Field(40, ge=2, description="vertical scans per plane window")
    tolerance: float = Field(0.03, gt=0, description="distance that counts on a plane, m")
    min_points: int = Field(200, ge=3, description="points on a plane to accept it")
    max_planes: int = Field(6, ge=1, description="most planes per window")
    iterations: int = Field(300, ge=1, description="RANSAC iterations per plane")
    level_tol_deg: float = Field(5.0, gt=0, description="wall/floor tilt limit, deg")


class FeatureExtractionConfig(_Model):
    """Landmark extraction from the scans (defaults for a 30 m / 0.25 deg scanner)."""

    max_range: float = Field(20.0, gt=0, description="lines and pillars: ignore readings beyond, m")
    range_sigma: tuple[float, float] = Field(
        (0.01, 0.0005),
        description="range noise sigma for the fits' covariances (and the scan matcher's "
        "range_weighting): m, and m per m",
    )
    lines: LinesConfig = Field(default_factory=LinesConfig)
    pillars: PillarsConfig = Field(default_factory=PillarsConfig)
    planes: PlanesConfig = Field(default_factory=PlanesConfig)


class MotionConfig(_Model):
    """The wheels' motion noise per step, the classic odometry model (variances grow with
    the distance and the turn of each increment) with the simulated wheels' slip laws."""

    # The defaults cover the simulated robot's calibration errors as well as its slip
    # (scripts/bench/consistency.py).
    alpha_trans: AutoOrNonNegative = Field(
        "auto",
        description="translation sigma per metre driven; 'auto': "
        f"{AUTO_ALPHA_TRANS[0]:g} where the wheel calibration runs (slam.odometry fused with "
        f"experimental.slam.fusion.wheel_calibration), else {AUTO_ALPHA_TRANS[1]:g}",
    )
    # 0: the wheels' heading noise is heading_slip's random walk, the simulated wheels' law.
    alpha_rot: float = Field(0.0, ge=0, description="rotation sigma per radian turned")
    # 0: see alpha_rot.
    alpha_trans_rot: float = Field(0.0, ge=0, description="rotation sigma per metre, rad/m")
    # Low: the floor adds to each frame's sigma, and higher it would double the wheels' own
    # position noise at full speed.
    alpha_floor: float = Field(5e-5, ge=0, description="position sigma floor per step, m")
    alpha_floor_rot: float = Field(1e-4, ge=0, description="heading sigma floor per step, rad")
    # The simulated wheels' law (wheels.slip_sigma and turn_slip_sigma on the 0.5 m track);
    # on a real robot, its own slip's variances.
    heading_slip: tuple[NonNegativeFloat, NonNegativeFloat] = Field(
        (3.1e-5, 3.3e-5),
        description="the wheels' heading slip as a random walk: variance per metre driven "
        "and per radian turned (rad^2/m, rad^2/rad), added to alpha_rot's and "
        "alpha_trans_rot's linear sigma; a differential drive's 2 slip^2 / track^2",
    )
    # The simulated wheels' law per radian turned; per metre, alpha_trans covers it.
    along_slip: tuple[NonNegativeFloat, NonNegativeFloat] = Field(
        (0.0, 2.1e-6),
        description="the wheels' common slip along the track as a random walk: variance "
        "per metre driven and per radian turned (m^2/m, m^2/rad), added to alpha_trans's "
        "linear sigma; a differential drive's track^2 / 4 times heading_slip's",
    )
    # False: the simulated wheels slip only along their rolling direction; a real robot
    # that skids sideways wants True.
    side_slip: bool = Field(
        False,
        description="the wheel increment's error across the track: the classic model's "
        "alpha_trans * d + alpha_floor, as along (True), or a differential drive's, whose "
        "wheels do not slide sideways (False): the heading's slip at half the step's travel",
    )
    # Near zero: the map's frame is the first pose's, so the first pose is exact.
    initial_pose_sigma: tuple[PositiveFloat, PositiveFloat, PositiveFloat] = Field(
        (1e-5, 1e-5, 1e-6),
        description="sigma of the first pose (x m, y m, heading rad), which defines the "
        "map's frame: near zero, as the trajectory is evaluated in that frame",
    )

    def translation_sigma(self, calibrated: bool) -> float:
        """``alpha_trans``, ``auto`` resolved for a run that does (``calibrated``) or does
        not calibrate its wheels (:data:`AUTO_ALPHA_TRANS`)."""
        if self.alpha_trans == "auto":
            return AUTO_ALPHA_TRANS[0] if calibrated else AUTO_ALPHA_TRANS[1]
        return float(self.alpha_trans)


class FusionConfig(_Model):
    """How ``slam.odometry: fused`` joins the scan matcher to the wheels, and the wheels'
    calibration from the scan matches."""

    gate: float = Field(
        0.9999,
        gt=0,
        lt=1,
        description="chi2 quantile (3 DoF) of the scan increment's distance from the "
        "wheels' beyond which the scan match counts as failed",
    )
    # Off: it helped some runs and hurt others as much.
    reject_resets: bool = Field(
        False,
        description="a rejected scan match's pose is replaced by the wheels' step, so the "
        "next scan increment does not carry its error back (if that one is rejected too, "
        "it is retried from the last registration)",
    )
    # 'pose': a registration's error against its map then counts once, not in every
    # increment.
    model: Literal["increment", "pose"] = Field(
        "pose",
        description="how the filter takes the scan matcher: 'pose' predicts with the "
        "wheels and updates with the scan matcher's pose in its own odometry frame, whose "
        "offset from the world (3 states) drifts as a random walk, so a registration's "
        "error against its map counts once; 'increment' fuses its increments with the "
        "wheels' as the motion input (the error then enters one increment and leaves "
        "with the next)",
    )
    pose_jitter: float = Field(
        4.0,
        gt=0,
        description="model 'pose': a registration's error against its map, as a factor on "
        "the increment covariance (experimental.scan_matching.cov_scale times the "
        "Hessian's); the start of the estimate, one per axis (along, across, heading), "
        "when pose_adapt > 0",
    )
    pose_adapt: int = Field(
        400,
        ge=0,
        description="model 'pose': learn pose_jitter per axis online over about this many "
        "scans (0: keep it fixed) from the scan matcher's increments differenced twice "
        "(its registration errors show there, the robot's motion barely does); and, over "
        "as many steps, how much noisier the wheels are than experimental.slam.motion "
        "says, from their disagreement with the scan matcher",
    )
    # Within the scan matcher's own drift per scan; along the track larger, so the filter
    # does not follow its wander along a blind corridor.
    pose_drift: tuple[float, float, float] = Field(
        (0.1, 0.008, 0.01),
        description="model 'pose': the odometry frame's random walk per scan, as factors "
        "on the increment covariance along the robot's x (the direction of travel), "
        "across it and in heading; one number: the same on all three",
    )

    @field_validator("pose_drift", mode="before")
    @classmethod
    def _drift_per_axis(cls, value):
        if isinstance(value, (int, float)):
            value = (value, value, value)
        if not isinstance(value, (list, tuple)) or any(
            not isinstance(v, (int, float)) or not v > 0 for v in value
        ):
            raise ValueError("must be a positive number or three (along, across, heading)")
        return value

    # Off: it made the position over-confident.
    pose_drift_travel: NonNegativeFloat = Field(
        0.0,
        description="model 'pose': the scan matcher drifts as its map grows, with the "
        "distance driven, not the scans: below this many metres per frame (0.0175: 0.7 "
        "m/s at 40 Hz) pose_drift shrinks in proportion, to a tenth at a standstill (0: "
        "per scan, whatever the motion)",
    )
    # After the landmarks: a pose that jumps where the scene changes is then gated against
    # the walls' estimate (where walls are rough, before is better).
    pose_update: Literal["after_landmarks", "before_landmarks"] = Field(
        "after_landmarks",
        description="model 'pose': when in a filter step the scan matcher's pose updates: "
        "after the step's landmarks (its gate then tests it against the map's estimate) or "
        "before them (better where walls are rough and their lines poor, e.g. the mine)",
    )
    # Re-anchoring after a rejection or two locked the estimate's error of the moment into
    # the frame each time, a ratchet.
    reanchor_after: int = Field(
        10,
        ge=1,
        description="model 'pose': scan poses the gate rejects in a row before the "
        "odometry frame is re-anchored at the current estimate (the scan matcher jumped); "
        "fewer are skipped",
    )
    # On: it takes the wheels' scale error out of the prediction.
    wheel_calibration: bool = Field(
        True,
        description="estimate the wheels' distance scale, turn scale and heading bias per "
        "metre from the scan matches (pcslam.odometry.calibration) and remove them from "
        "the wheel increments",
    )
    wheel_calibration_model: Literal["state", "correction"] = Field(
        "state",
        description="wheel_calibration with model 'pose': 'state' estimates the wheels' "
        "(scale, turn, bias) in the filter's state, correlated with the pose and the map, "
        "the scan matcher's guess corrected by the least-squares estimate; 'correction' "
        "removes that estimate from the wheel increments and widens their noise by its "
        "sigmas (what model 'increment' always does)",
    )
    # Tight enough that the scale state does not take the scan matcher's blind steps along
    # a corridor for a measurement.
    wheel_calibration_prior: tuple[PositiveFloat, PositiveFloat, PositiveFloat] = Field(
        (0.02, 0.05, 0.02),
        description="how far the wheels may be off before a scan has measured them: the "
        "prior sigmas of distance scale, turn scale (-) and heading bias (rad/m)",
    )


class DeskewConfig(_Model):
    """The wheel motion that deskews each scan, and its error as states of the filter."""

    # 'sweep' takes out the heading's bias at the entries of turns (with icp, sweep_slip
    # and the wheels' slip law).
    motion: Literal["sweep", "last"] = Field(
        "sweep",
        description="the wheel motion that deskews a scan: 'sweep', the increment from its "
        "stamp (the first beam) to the next frame's, which spans the sweep (a frame's "
        "latency); 'last', the increment that ended at its stamp (constant velocity)",
    )
    twist_sigma: tuple[NonNegativeFloat, NonNegativeFloat] = Field(
        (0.01, 0.035),
        description="sigma of the error of the twist that deskews a scan (forward m/s, "
        "turn rad/s): two states of the filter each step, shared by the scan's "
        "observations (with icp its scan matcher's pose too), dropped after it; (0, 0) "
        "leaves them out",
    )
    # On, with motion 'sweep'.
    icp: bool = Field(
        True,
        description="the scan matcher's pose carries its share of the deskew's error too "
        "(with the scan's landmarks, through twist_sigma's two states): its registration's "
        "rigid answer to the beams' offsets",
    )
    # On: the sweep's slip and the next increment's are one error, not two independent ones.
    sweep_slip: bool = Field(
        True,
        description="with motion 'sweep': the sweep's wheel increment is also the first "
        "increment the robot moves by after the step, so its slip is one error: the deskew "
        "states start from that increment's motion noise (not twist_sigma), the scan's "
        "observations update them, and the prediction to the next step (and the frames "
        "between) takes the increment corrected by their estimate, with their covariance "
        "in place of its own noise along the track and in heading; no effect with motion "
        "'last' or without the deskew states",
    )

    @property
    def twist_prior(self) -> np.ndarray | None:
        """The covariance the deskew's two states start each step with (``twist_sigma``
        squared); None when both sigmas are 0 (no states)."""
        sigma = np.asarray(self.twist_sigma, dtype=float)
        return np.diag(sigma**2) if np.any(sigma) else None


class AssociationConfig(_Model):
    """The gates between observations and the map, the landmarks' life cycle, and the
    ground-truth ablation."""

    known: bool = Field(
        False,
        description="an ablation: ground-truth identities instead of slam.association "
        "(needs the world's true features and the dataset's ground truth)",
    )
    line_sides: bool = Field(
        True,
        description="a wall line is matched only from the side it entered the map from "
        "(walls are opaque: the far side of a thin wall is another face, another "
        "landmark); false: from both sides",
    )
    gate: float = Field(0.99, gt=0, lt=1, description="chi2 quantile to match")
    gate_new: float = Field(0.9999, gt=0, lt=1, description="chi2 quantile beyond which new")
    tentative_drop_after: int = Field(
        10, ge=1, description="landmark-using filter steps unseen before dropping"
    )
    divergence_steps: int = Field(20, ge=1, description="K: gate failures in a row to log")
    # Near the line fits' own sigmas: a higher floor makes a wall noisier than it is.
    line_sigma_floor: tuple[float, float] = Field(
        (0.0006, 0.0005), description="floor on line observation sigma (rho m, alpha rad)"
    )
    point_sigma_floor: tuple[float, float] = Field(
        (0.0018, math.radians(0.2)),
        description="floor on pillar observation sigma (range m, bearing rad)",
    )


class ScheduleConfig(_Model):
    """Which frames the filter steps at, and which of its steps use landmarks."""

    step_every: int = Field(
        1,
        ge=1,
        description="filter step (scan matching, prediction, landmarks) at most every k-th "
        "frame (and step_period); the frames between get the last estimate moved by the "
        "wheels",
    )
    step_period: float | Literal["auto"] = Field(
        "auto",
        description="s: the filter steps at the first frame at least this long after its "
        "last step (to the nearest frame; 0: at every step_every-th frame); 'auto': "
        f"{AUTO_STEP_PERIOD:g} with scan matching (slam.odometry fused or icp), 0 with the "
        "wheels alone",
    )
    update_every: int = Field(1, ge=1, description="use landmarks every k-th filter step")

    def period(self, odometry: str) -> float:
        """``step_period`` in seconds, ``auto`` resolved for ``slam.odometry``
        (:data:`AUTO_STEP_PERIOD`)."""
        if self.step_period == "auto":
            return 0.0 if odometry == "wheels" else AUTO_STEP_PERIOD
        return float(self.step_period)


class ExperimentalSlamConfig(_Model):
    """The SLAM stage's internals, by concern."""

    motion: MotionConfig = Field(default_factory=MotionConfig)
    fusion: FusionConfig = Field(default_factory=FusionConfig)
    deskew: DeskewConfig = Field(default_factory=DeskewConfig)
    association: AssociationConfig = Field(default_factory=AssociationConfig)
    schedule: ScheduleConfig = Field(default_factory=ScheduleConfig)


class ScanMatchingConfig(_Model):
    """Scan-matching odometry: KISS-ICP on the horizontal scans as planar points (z = 0).

    Defaults measured on the office route for a 30 m / 0.25 deg / 40 Hz scanner
    (scripts/bench/icp_tuning.py), not KISS-ICP's 3D-lidar defaults.
    """

    voxel_size: float = Field(0.1, gt=0, description="local-map voxel, m")
    map_voxel_factor: float = Field(0.5, gt=0, description="map points: voxel x this, m")
    source_voxel_factor: float = Field(
        0.5, gt=0, description="registered points: voxel x this (KISS-ICP: 1.5), m"
    )
    max_points_per_voxel: int = Field(
        3, ge=1, description="map points kept per voxel (KISS-ICP: 20)"
    )
    min_range: float = Field(0.1, ge=0, description="closest echo used, m")
    max_range: float = Field(30.0, gt=0, description="farthest echo used (and map radius), m")
    threshold: float | None = Field(
        0.3, gt=0, description="fixed correspondence kernel sigma, m; None: KISS adaptive"
    )
    initial_threshold: float = Field(0.5, gt=0, description="adaptive threshold start, m")
    min_motion_th: float = Field(0.01, ge=0, description="adaptive threshold: motion, m")
    max_iterations: int = Field(500, ge=1, description="most ICP iterations per scan")
    convergence: float = Field(1e-4, gt=0, description="ICP stops below this update")
    threads: int = Field(1, ge=0, description="KISS-ICP threads; 1 keeps runs bitwise equal")
    deskew: Literal["stamp", "kiss", "off"] = Field(
        "stamp",
        description="stamp: every beam moved to the scan stamp by the predicted motion; "
        "kiss: KISS-ICP's own (to the end of the sweep, over a whole frame period)",
    )
    initial_guess: Literal["wheels", "constant_velocity", "gyro"] = Field(
        "wheels",
        description="ICP start when a wheel increment is given: the wheels' increment, "
        "the last registration's motion, or its translation with the given increment's "
        "rotation (a gyro without wheels; a bag with scans and an IMU sets it)",
    )
    registration: Literal["point_to_line", "point_to_point"] = Field(
        "point_to_line",
        description="point_to_line: Gauss-Newton on point-to-line residuals from the guess "
        "(no pull along walls); point_to_point: KISS-ICP's own registration",
    )
    line_iterations: int = Field(10, ge=1, description="point-to-line Gauss-Newton iterations")
    # None: a narrower kernel lost accuracy on corridor_loop.
    line_kernel: float | None = Field(
        None,
        gt=0,
        description="point-to-line registration's Geman-McClure scale, m (None: the "
        "threshold's); the correspondence gate stays at 3 x the threshold",
    )
    line_prior_sigma: tuple[float, float] = Field(
        (0.05, 0.05), description="weak prior on the change from the guess: m, rad"
    )
    line_max_flatness: float = Field(
        0.1, gt=0, le=1, description="minor / major scatter of a neighbourhood to be a line"
    )
    normal_neighbours: int = Field(6, ge=3, description="map points per local line fit")
    # wide_* and range_weighting: off, none better on all of the office, corridor_loop and
    # the mine.
    wide_neighbours: int = Field(
        0, ge=0, description="map points per wide line fit, used where straight (0: off)"
    )
    wide_max_rms: float = Field(
        0.0, ge=0, description="a wide fit is used where its RMS distance is at most this, m"
    )
    range_weighting: bool = Field(
        False,
        description="weigh points by their range noise (experimental.features.range_sigma) "
        "in the registration and its covariance",
    )
    # Off: it straightens the map, but the filter's noise was set to cover that error.
    source_means: bool = Field(
        False,
        description="register the mean of the scan's points in each source voxel, not "
        "the first (KISS-ICP's)",
    )
    cov_neighbours: int = Field(
        20, ge=3, description="map points per line fit for the covariance (wider: truer normals)"
    )
    cov_tree_every: int = Field(
        4,
        ge=1,
        description="rebuild the map k-d tree once it is n frames old (not scans "
        "registered: a registration k frames after the last ages it by k)",
    )
    # Along a blind corridor the registration's step comes from no wall: keep the guess
    # there, except where the filter predicts with the same wheels itself.
    follow_guess_sigma: AutoOrNonNegative = Field(
        "auto",
        description="keep the guess along directions whose increment sigma exceeds this, "
        "m and rad alike (0: never); 'auto': 0 where the filter holds the wheel "
        "calibration in its state (experimental.slam.fusion.wheel_calibration_model "
        f"'state'), else {AUTO_FOLLOW_GUESS_SIGMA:g}",
    )
    # 2 halves the covariance's line fits at no measured cost.
    cov_stride: int = Field(
        2, ge=1, description="covariance from every k-th registered point (information x k)"
    )
    min_correspondences: int = Field(
        30,
        ge=4,
        description="fewer: increment not ok, where scan matching stands alone "
        "(slam.odometry icp); fused, the filter's gate against the wheels judges a weak "
        "match and takes down to 4",
    )
    # Calibrated on the error summed over a second of increments.
    cov_scale: float = Field(
        0.3,
        gt=0,
        description="factor on the Hessian covariance given to the filter (errors summed "
        "over 1 s: consecutive increments' errors cancel in part)",
    )
    step_cov_scale: float = Field(13.0, gt=0, description="factor for one increment's own error")
    sigma_floor: float = Field(0.005, ge=0, description="residual sigma floor, m")
    failed_sigma: tuple[float, float] = Field(
        (10.0, 3.0), description="sigma of a failed increment: m, rad"
    )

    def guess_sigma(self, filtered_guess: bool) -> float:
        """``follow_guess_sigma``, ``auto`` resolved: 0 where the registered pose is a
        measurement of a filter that predicts with the same wheels (``filtered_guess``:
        along a blind direction the pose would be the wheels again), else
        :data:`AUTO_FOLLOW_GUESS_SIGMA`."""
        if self.follow_guess_sigma == "auto":
            return 0.0 if filtered_guess else AUTO_FOLLOW_GUESS_SIGMA
        return float(self.follow_guess_sigma)


class CloudGridConfig(_Model):
    """The registered cloud's and the occupancy grid's internals."""

    horizontal: bool = Field(True, description="add the horizontal scanner's points")
    score_both: bool = Field(
        True,
        description="with ground truth, also build and score the online and relocalised "
        "clouds beside the configured one",
    )
    grid_margin: float = Field(1.0, ge=0, description="grid border around the hits, m")
    log_odds_hit: float = Field(0.85, gt=0, description="log-odds added at an echo")
    log_odds_miss: float = Field(0.4, gt=0, description="log-odds removed along a beam")
    log_odds_clamp: float = Field(10.0, gt=0, description="|log-odds| limit")
    max_range: float | None = Field(
        None, gt=0, description="ignore echoes beyond this for the grid, m (default: all)"
    )
    occupied_thresh: float = Field(0.65, gt=0, lt=1, description="map.yaml occupied_thresh")
    free_thresh: float = Field(0.196, gt=0, lt=1, description="map.yaml free_thresh")


class LoopsConfig(_Model):
    """Loop closures for the smoother (``pcslam.mapping.loops``; used with
    ``mapping.poses: smoothed`` when ``enabled``).

    Keyframes along the path, each with a submap of the horizontal scans around it;
    keyframes the path brings close again after a long stretch are matched submap to
    submap (point-to-line), and each match becomes a relative-pose factor of the
    smoother. Measured on the FR079 log (scripts/bench/carmen.py).
    """

    enabled: bool = Field(False, description="find loop closures for the smoother")
    rounds: int = Field(
        2, ge=1, description="find and smooth again from the smoothed path, this many times"
    )
    keyframe_distance: float = Field(0.5, gt=0, description="travel between keyframes, m")
    keyframe_angle: float = Field(0.35, gt=0, description="or turn between keyframes, rad")
    submap_travel: float = Field(
        1.5, gt=0, description="a keyframe's submap: scans within this travel of it, m"
    )
    voxel_size: float = Field(0.05, gt=0, description="submap voxel, m")
    source_voxel_size: float = Field(
        0.1, gt=0, description="the matched (source) submap thinned further, m"
    )
    search_radius: float = Field(
        4.0, gt=0, description="candidates: keyframes this close on the path, m"
    )
    min_separation: float = Field(
        8.0, gt=0, description="candidates: at least this much travel apart, m"
    )
    candidates: int = Field(1, ge=1, description="candidates tried per keyframe")
    max_heading_difference: float = Field(
        math.radians(90.0),
        gt=0,
        description="candidates: headings at most this far apart, rad (a 180 deg scanner "
        "sees little of a place from the other way)",
    )
    gates: tuple[float, ...] = Field(
        (1.5, 0.8, 0.4, 0.2, 0.1), description="correspondence gates of the rounds, m"
    )
    iterations: int = Field(10, ge=1, description="Gauss-Newton iterations per round")
    neighbours: int = Field(8, ge=3, description="target points per line fit")
    max_flatness: float = Field(0.3, gt=0, le=1, description="minor / major line scatter")
    inlier_distance: float = Field(0.05, gt=0, description="a matched point's residual, m")
    min_inliers: int = Field(80, ge=3, description="fewer inliers: no loop closure")
    min_inlier_fraction: float = Field(
        0.2, gt=0, le=1, description="inliers over the source submap's points"
    )
    max_correction: tuple[float, float] = Field(
        (1.5, 0.35), description="a closure may move the guess at most this far: m, rad"
    )
    cov_scale: float = Field(
        10.0,
        gt=0,
        description="factor on a closure's Hessian covariance (a submap's residuals are "
        "not independent)",
    )
    cauchy: float = Field(
        10.0,
        gt=0,
        description="Cauchy scale of the closures in the smoother, in standard deviations "
        "(looser than the observations' 3: a closure that corrects a long drift starts "
        "far from the path)",
    )


class SurfaceConfig(_Model):
    """The meshing methods' internals (``pcslam.meshing``)."""

    min_component_triangles: int = Field(
        50, ge=0, description="clean-up: drop connected pieces smaller than this"
    )
    simplify: bool = Field(
        True,
        description="decimate the mesh by quadric edge collapses, none moving the surface "
        "by more than the RMS scatter of the cloud's points about it (off: every voxel's "
        "triangles, for ablation)",
    )
    truncation: float | None = Field(
        None, gt=0, description="TSDF band half-width, m (default: 3 voxels)"
    )
    min_weight: float = Field(
        0.3, ge=0, description="TSDF: voxels with less total observation weight are unseen"
    )
    poisson_depth: int | None = Field(
        None, ge=1, le=16, description="Poisson octree depth (default: from voxel_size)"
    )
    density_quantile: float = Field(
        0.02, ge=0, lt=1, description="Poisson: drop vertices below this density quantile"
    )
    trim_distance: float | None = Field(
        None,
        gt=0,
        description="Poisson: drop triangles this far from the cloud, m "
        "(default: two octree cells)",
    )
    alpha: float | None = Field(
        None, gt=0, description="alpha-shape radius, m (default: 2.5 x point spacing)"
    )
    alpha_voxel_size: float = Field(
        0.05, gt=0, description="alpha shape: thin the cloud to one point per voxel, m"
    )


class ScoringConfig(_Model):
    """The evaluation's sampling and its report view."""

    samples: int = Field(
        50_000, ge=1000, description="points sampled on each reconstruction to score it"
    )
    view_triangles: int = Field(
        50_000, ge=100, description="triangles of the report's error-coloured mesh view"
    )


#: Latest ``experimental.recording.start_time``: ROS 2 stamps keep seconds in an int32,
#: and a day-long run (``simulate.max_duration``) must still fit.
MAX_START_TIME = 2**31 - 1 - 86_400


class RecordingConfig(_Model):
    """The bags pcslam writes: the simulated run's and a run's results.mcap."""

    # A fixed time, not the clock: the same config and seed write the same bag, byte for
    # byte; a real date keeps ROS tools from showing 1970.
    start_time: int = Field(
        1_700_000_000,
        ge=0,
        le=MAX_START_TIME,
        description="Unix time, s, of a simulated run's first message: every stamp of its "
        "bag (and of the run's files) is the simulated time plus this",
    )
    compression: Literal["zstd", "none"] = Field(
        "zstd",
        description="compression of the bags' MCAP chunks (zstd, as ros2 bag record's "
        "zstd presets write them, read by Foxglove and rosbag2; none: larger, faster)",
    )
    # The cloud is most of results.mcap's size, and a viewer's copy needs no finer points
    # than the surface the run made of them keeps.
    cloud_voxel: float | None = Field(
        None,
        gt=0,
        description="results.mcap's /cloud, a viewer's copy, thinned to one point per voxel "
        "of this size, m (None: meshing.voxel_size, the finest detail the run's own surface "
        "keeps; mapping.voxel_size keeps every point). The full cloud is cloud.laz",
    )


class ExperimentalConfig(_Model):
    """The algorithms' internals, the off-by-default experiments and the ground-truth
    ablation: what the benches tune, not what a run needs set."""

    robot: FollowerConfig = Field(default_factory=FollowerConfig)
    features: FeatureExtractionConfig = Field(default_factory=FeatureExtractionConfig)
    slam: ExperimentalSlamConfig = Field(default_factory=ExperimentalSlamConfig)
    scan_matching: ScanMatchingConfig = Field(default_factory=ScanMatchingConfig)
    mapping: CloudGridConfig = Field(default_factory=CloudGridConfig)
    loops: LoopsConfig = Field(default_factory=LoopsConfig)
    meshing: SurfaceConfig = Field(default_factory=SurfaceConfig)
    evaluation: ScoringConfig = Field(default_factory=ScoringConfig)
    recording: RecordingConfig = Field(default_factory=RecordingConfig)


class PcslamConfig(_Model):
    """Everything a run needs. ``seed`` drives every random draw."""

    seed: int = Field(0, **SEED_RANGE, description="seed of every random draw")
    world: WorldConfig = Field(default_factory=WorldConfig)
    robot: RobotConfig = Field(default_factory=RobotConfig)
    wheels: WheelOdometryConfig = Field(default_factory=WheelOdometryConfig)
    lasers: LasersConfig = Field(default_factory=LasersConfig)
    simulate: SimulateConfig = Field(default_factory=SimulateConfig)
    dataset: DatasetConfig = Field(default_factory=DatasetConfig)
    features: FeaturesConfig = Field(default_factory=FeaturesConfig)
    slam: SlamConfig = Field(default_factory=SlamConfig)
    mapping: MappingConfig = Field(default_factory=MappingConfig)
    meshing: MeshingConfig = Field(default_factory=MeshingConfig)
    evaluation: EvaluationConfig = Field(default_factory=EvaluationConfig)
    export: ExportConfig = Field(default_factory=ExportConfig)
    graph: GraphConfig = Field(default_factory=GraphConfig)
    experimental: ExperimentalConfig = Field(default_factory=ExperimentalConfig)

    @property
    def world_seed(self) -> int:
        return self.seed if self.world.seed is None else self.world.seed


@dataclass(frozen=True)
class SlamSettings:
    """What the SLAM stage runs with: the ``slam`` section and ``experimental.slam``'s
    sections of one configuration, each ``auto`` among them resolved (:meth:`resolve`:
    ``motion.alpha_trans`` and ``schedule.step_period`` hold numbers here)."""

    slam: SlamConfig
    motion: MotionConfig
    fusion: FusionConfig
    deskew: DeskewConfig
    association: AssociationConfig
    schedule: ScheduleConfig

    @classmethod
    def resolve(cls, cfg: PcslamConfig) -> SlamSettings:
        """The settings of a run of ``cfg``."""
        x = cfg.experimental.slam
        plain = cls(cfg.slam, x.motion, x.fusion, x.deskew, x.association, x.schedule)
        motion = x.motion.model_copy(
            update={"alpha_trans": x.motion.translation_sigma(plain.calibrates_wheels)}
        )
        schedule = x.schedule.model_copy(
            update={"step_period": x.schedule.period(cfg.slam.odometry)}
        )
        return cls(cfg.slam, motion, x.fusion, x.deskew, x.association, schedule)

    @property
    def calibrates_wheels(self) -> bool:
        """Whether the run calibrates its wheels (``fusion.wheel_calibration`` with fused
        odometry: the scan matches teach it)."""
        return self.fusion.wheel_calibration and self.slam.odometry == "fused"

    @property
    def pose_model(self) -> bool:
        """Whether the filter takes the scan matcher as a pose (fused, ``fusion.model:
        pose``)."""
        return self.slam.odometry == "fused" and self.fusion.model == "pose"

    @property
    def calibration_in_state(self) -> bool:
        """Whether the run holds the wheels' calibration in the filter's state
        (:class:`~pcslam.slam.states.WheelStates`: calibrated, the scan matcher as a pose,
        ``fusion.wheel_calibration_model: state``)."""
        state = self.fusion.wheel_calibration_model == "state"
        return self.calibrates_wheels and self.fusion.model == "pose" and state


# ============================================================ keys of earlier versions


def _moved(old_section: str, new_section: str, names: str) -> dict[str, str]:
    """``old_section.OLD -> new_section.NEW`` for each ``OLD`` or ``OLD:NEW`` in
    ``names``."""
    out = {}
    for item in names.split():
        old, _, new = item.partition(":")
        out[f"{old_section}.{old}"] = f"{new_section}.{new or old}"
    return out


#: Where each key of an earlier version lives now (old dotted key -> new dotted key; a
#: section moves with every key in it). A file or an override with an old key loads
#: with a warning naming both.
MOVED: dict[str, str] = {
    **_moved("robot", "experimental.robot", "lookahead goal_tolerance max_accel max_turn_accel"),
    **_moved(
        "dataset",
        "dataset.topics",
        "scan_horizontal scan_vertical odom ground_truth tf_static",
    ),
    **_moved("dataset", "dataset.frames", "odom_frame:odom world_frame:world base_frame:base"),
    **_moved(
        "dataset",
        "dataset.carmen",
        "carmen_laser:laser carmen_odometry:odometry carmen_fov_deg:fov_deg "
        "carmen_max_range:max_range carmen_scan_period:scan_period",
    ),
    **_moved(
        "dataset",
        "dataset.corrupt",
        "corrupt_odometry:enabled corrupt_scale_error:scale_error "
        "corrupt_heading_bias_deg_per_m:heading_bias_deg_per_m corrupt_slip_sigma:slip_sigma "
        "corrupt_turn_slip_sigma:turn_slip_sigma corrupt_seed:seed",
    ),
    **_moved("features", "experimental.features", "line_max_range:max_range range_sigma"),
    **_moved(
        "features",
        "experimental.features.lines",
        "ransac_trials:trials ransac_samples:samples ransac_window_deg:window_deg "
        "ransac_tolerance:tolerance ransac_tolerance_sigmas:tolerance_sigmas "
        "ransac_consensus:consensus ransac_consensus_resolution_deg:consensus_resolution_deg "
        "ransac_batch:batch ransac_confidence:confidence line_max_gap:max_gap "
        "line_min_length:min_length line_end_trim:end_trim line_fit_unbiased:unbiased",
    ),
    **_moved(
        "features",
        "experimental.features.pillars",
        "pillar_radius_min:radius_min pillar_radius_max:radius_max "
        "pillar_min_points:min_points pillar_max_rms:max_rms pillar_cluster_gap:cluster_gap",
    ),
    **_moved(
        "features",
        "experimental.features.planes",
        "plane_window:window plane_tolerance:tolerance plane_min_points:min_points "
        "plane_max:max_planes plane_iterations:iterations plane_level_tol_deg:level_tol_deg",
    ),
    **_moved(
        "slam",
        "experimental.slam.motion",
        "alpha_trans alpha_rot alpha_trans_rot alpha_floor alpha_floor_rot heading_slip "
        "along_slip side_slip initial_pose_sigma",
    ),
    **_moved(
        "slam",
        "experimental.slam.fusion",
        "icp_gate:gate icp_reject_resets:reject_resets icp_model:model "
        "icp_pose_jitter:pose_jitter icp_pose_adapt:pose_adapt icp_pose_drift:pose_drift "
        "icp_pose_drift_travel:pose_drift_travel icp_pose_update:pose_update "
        "icp_reanchor_after:reanchor_after wheel_calibration wheel_calibration_model "
        "wheel_calibration_prior",
    ),
    **_moved(
        "slam",
        "experimental.slam.deskew",
        "deskew_motion:motion deskew_twist_sigma:twist_sigma deskew_icp:icp sweep_slip",
    ),
    **_moved(
        "slam",
        "experimental.slam.association",
        "line_sides gate_associate:gate gate_new tentative_drop_after divergence_steps "
        "line_sigma_floor point_sigma_floor",
    ),
    **_moved("slam", "experimental.slam.schedule", "step_every step_period update_every"),
    "icp": "experimental.scan_matching",
    **_moved(
        "mapping",
        "experimental.mapping",
        "horizontal score_both grid_margin log_odds_hit log_odds_miss log_odds_clamp "
        "max_range occupied_thresh free_thresh",
    ),
    "loops": "experimental.loops",
    **_moved(
        "meshing",
        "experimental.meshing",
        "min_component_triangles truncation min_weight poisson_depth density_quantile "
        "trim_distance alpha alpha_voxel_size",
    ),
    **_moved("evaluation", "experimental.evaluation", "samples view_triangles"),
}

#: Old settings whose value moved to another key: ``(old key, value) -> (new key, value)``.
MOVED_VALUES: dict[tuple[str, Any], tuple[str, Any]] = {
    ("slam.association", "known"): ("experimental.slam.association.known", True),
}

#: Moved keys named one by one in the warnings; the rest of a file's are counted.
_MOVES_SHOWN = 10


def _field_at(path: str):
    """The pydantic field at dotted ``path`` of :class:`PcslamConfig`, or None."""
    model: Any = PcslamConfig
    info = None
    for part in path.split("."):
        fields = getattr(model, "model_fields", None)
        if fields is None or part not in fields:
            return None
        info = fields[part]
        model = info.annotation
    return info


def _is_section(path: str) -> bool:
    """Whether dotted ``path`` names a section (a nested model) of the configuration."""
    if not path:
        return True
    info = _field_at(path)
    return (
        info is not None
        and isinstance(info.annotation, type)
        and issubclass(info.annotation, BaseModel)
    )


def _leaf_keys(model: type[BaseModel] = None, prefix: str = "") -> list[str]:
    """Every leaf key of ``model`` (default :class:`PcslamConfig`), dotted."""
    model = PcslamConfig if model is None else model
    out = []
    for name, info in model.model_fields.items():
        ann = info.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            out += _leaf_keys(ann, f"{prefix}{name}.")
        else:
            out.append(f"{prefix}{name}")
    return out


def _pop(data: dict, path: str) -> tuple[bool, Any]:
    """Remove dotted ``path`` from nested ``data``: ``(found, value)``."""
    *parents, key = path.split(".")
    node = data
    for part in parents:
        node = node.get(part) if isinstance(node, dict) else None
        if not isinstance(node, dict):
            return False, None
    if key not in node:
        return False, None
    return True, node.pop(key)


def _put(data: dict, path: str, value: Any, old: str, source: str) -> None:
    """Set dotted ``path`` in nested ``data`` to ``value`` (moved from ``old``)."""
    *parents, key = path.split(".")
    node = data
    for i, part in enumerate(parents):
        nxt = node.setdefault(part, {})
        if nxt is None:
            nxt = node[part] = {}
        if not isinstance(nxt, dict):
            where = ".".join(parents[: i + 1])
            raise ConfigError(f"{source}: {old} is now {path}, but {where} is not a section there.")
        node = nxt
    if key in node:
        raise ConfigError(
            f"{source}: {old} is now {path}, and both are given: keep {path} only (delete {old})."
        )
    node[key] = value


def migrate(
    data: dict[str, Any] | None, source: str, what: str = "file", *, warn: bool = True
) -> dict[str, Any]:
    """``data`` (nested sections, as read from YAML) with every key of an earlier version
    (:data:`MOVED`, :data:`MOVED_VALUES`) moved to its new place, each move logged as a
    warning naming both keys (unless not ``warn``); ``what`` the user should update (the
    file, the option). Raises :class:`ConfigError` where an old key and its new one are
    both given."""
    if not isinstance(data, dict):
        return data
    out = copy.deepcopy(data)
    moves = []
    for (old, value), (new, new_value) in MOVED_VALUES.items():
        found, got = _pop(out, old)
        if not found:
            continue
        if got != value:
            _put(out, old, got, old, source)  # the key itself has not moved
            continue
        _put(out, new, new_value, old, source)
        moves.append(f"{old}: {value} is now {new}: {str(new_value).lower()}")
    for old, new in MOVED.items():
        found, value = _pop(out, old)
        if not found:
            continue
        if _is_section(new) and isinstance(value, dict):
            for key, v in value.items():
                _put(out, f"{new}.{key}", v, f"{old}.{key}", source)
                moves.append(f"{old}.{key} is now {new}.{key}")
        else:
            _put(out, new, value, old, source)
            moves.append(f"{old} is now {new}")
    if not warn:
        return out
    for note in moves[:_MOVES_SHOWN]:
        log.warning("%s: %s: read it there; update the %s", source, note, what)
    if len(moves) > _MOVES_SHOWN:
        log.warning(
            "%s: %d more keys of an earlier version moved; `pcslam config dump --all -c "
            "FILE -o NEW.yaml` writes a file in the new keys",
            source,
            len(moves) - _MOVES_SHOWN,
        )
    return out


# ====================================================================== reading files


def yaml_problem(exc: Exception) -> str:
    """A YAML parser's error as one line (``line L, column C: problem``): PyYAML's own
    text spans several, quoting the input around the problem."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc)
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return " ".join(f"{where}{problem}".split())


def read_yaml_mapping(
    path: Path, error: type[Exception], *, missing: str, expected: str, empty_ok: bool = False
) -> dict | None:
    """A YAML file that must hold a mapping, with errors of class ``error`` naming the
    file: ``missing`` when it is not there, ``expected`` when it holds no mapping (an
    empty file is None with ``empty_ok``), a parser's error as one line."""
    if not path.is_file():
        raise error(f"{path}: {missing}")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise error(f"{path}: not valid YAML ({yaml_problem(exc)}).") from None
    if data is None and empty_ok:
        return None
    if not isinstance(data, dict):
        raise error(f"{path}: {expected}")
    return data


def _number(v) -> str:
    return str(v) if isinstance(v, int) else f"{v:g}"


def valid_range(loc: tuple) -> str | None:
    """``'> 0 and <= 10'`` for the number field at ``loc`` in :class:`PcslamConfig`, or
    None when it has no bounds (or ``loc`` is not such a field)."""
    model: Any = PcslamConfig
    info = None
    for part in loc:
        fields = getattr(model, "model_fields", None)
        if fields is None or part not in fields:
            break
        info = fields[part]
        model = info.annotation
    if info is None:
        return None
    ops = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
    bounds = [
        f"{sign} {_number(getattr(m, op))}"
        for m in info.metadata
        for op, sign in ops.items()
        if getattr(m, op, None) is not None
    ]
    return " and ".join(bounds) or None


def _unknown_key(loc: tuple) -> str:
    """What to say of a key at ``loc`` that is neither a setting nor an old one: the
    section's keys, and the setting its name is closest to."""
    section = ".".join(str(p) for p in loc[:-1])
    model: Any = PcslamConfig
    for part in loc[:-1]:
        model = model.model_fields[part].annotation
    keys = ", ".join(model.model_fields)
    where = f"{section}'s" if section else "the top level's"
    text = f"not a setting ({where} keys: {keys})"
    name = str(loc[-1])
    leaves = _leaf_keys()
    close = difflib.get_close_matches(name, [k.rsplit(".", 1)[-1] for k in leaves], n=1)
    if close:
        full = [k for k in leaves if k.rsplit(".", 1)[-1] == close[0]]
        text += f"; did you mean {' or '.join(full[:2])}?"
    return text


def _format_validation(exc: ValidationError, source: str) -> str:
    # One line, as the command line prints it: each bad field with its valid range.
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err["loc"]) or "(top level)"
        if err["type"] == "extra_forbidden":
            parts.append(f"{where}: {_unknown_key(err['loc'])}")
            continue
        valid = valid_range(err["loc"]) if err["type"] != "missing" else None
        parts.append(f"{where}: {err['msg']}" + (f" (valid: {valid})" if valid else ""))
    return (
        f"{source}: invalid configuration: {'; '.join(parts)}. "
        "Run `pcslam config dump --all` to see every field with its default."
    )


def config_from_dict(
    data: dict[str, Any] | None, source: str = "config", what: str = "file"
) -> PcslamConfig:
    """Validate a plain dict (nested sections) into a :class:`PcslamConfig`, keys of an
    earlier version moved first (:func:`migrate`); raises :class:`ConfigError`."""
    try:
        return PcslamConfig.model_validate(migrate(data, source, what) or {})
    except ValidationError as exc:
        raise ConfigError(_format_validation(exc, source)) from None


def load_config(path: str | Path | None) -> PcslamConfig:
    """Read a YAML config file (any subset of fields); ``None`` gives the defaults."""
    if path is None:
        return PcslamConfig()
    path = Path(path)
    data = read_yaml_mapping(
        path,
        ConfigError,
        missing="config file not found. Write one with `pcslam config dump`.",
        expected="expected a mapping of sections at the top level.",
        empty_ok=True,
    )
    return config_from_dict(data, str(path))


def parse_assignments(items: list[str]) -> dict[str, Any]:
    """``["experimental.slam.motion.alpha_trans=0.05", "slam.odometry=wheels"]`` as the
    nested sections :func:`override` takes (each value read as YAML: numbers, lists,
    booleans)."""
    out: dict[str, Any] = {}
    for item in items:
        key, eq, value = item.partition("=")
        parts = key.split(".")
        if not eq or not all(parts):
            raise ConfigError(
                f"{item!r}: expected KEY=VALUE with a dotted key, e.g. "
                "slam.odometry=wheels or experimental.slam.motion.alpha_trans=0.05"
            )
        try:
            parsed = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise ConfigError(
                f"{item!r}: the value is not valid YAML ({yaml_problem(exc)})."
            ) from None
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"{item!r}: {part} is given a value and keys.")
        node[parts[-1]] = parsed
    return out


def merge(into: dict[str, Any], changes: dict[str, Any], prefix: str = "") -> None:
    """Merge nested ``changes`` into ``into``, section by section (a value that is not a
    section, such as ``world.params``, is replaced whole)."""
    for key, value in changes.items():
        path = f"{prefix}{key}"
        if isinstance(value, dict) and isinstance(into.get(key), dict) and _is_section(path):
            merge(into[key], value, f"{path}.")
        else:
            into[key] = copy.deepcopy(value)


def override(
    cfg: PcslamConfig, changes: dict[str, Any] | None = None, /, **sections: Any
) -> PcslamConfig:
    """Return ``cfg`` with the given fields replaced (validated again; keys of an earlier
    version moved as in a file, with a warning).

    Example: ``override(cfg, world={"name": "mine"}, simulate={"duration": 60})``, or
    ``changes`` as one dict of nested sections or dotted keys,
    ``override(cfg, {"slam.odometry": "icp", "experimental.slam.fusion.gate": 0.99})``.
    Top-level scalars go in as ``override(cfg, top={"seed": 3})``.
    """
    patch: dict[str, Any] = {}
    for key, value in (changes or {}).items():
        *parents, name = key.split(".")
        for part in reversed(parents):
            value = {name: value}
            name = part
        merge(patch, {name: value})
    for name, values in sections.items():
        merge(patch, values if name == "top" else {name: values})
    patch = migrate(patch, "command-line options", "option")
    data = cfg.model_dump(mode="json")
    merge(data, patch)
    try:
        return PcslamConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format_validation(exc, "command-line options")) from None


# ====================================================================== writing files

_WIDTH = 88


def yaml_value(value: Any) -> str:
    """``value`` as one line of YAML (lists and mappings in flow style)."""
    text = yaml.safe_dump(value, default_flow_style=True, sort_keys=False, width=10**6)
    return text.removesuffix("\n...\n").strip()


def _comment(text: str, indent: str) -> list[str]:
    width = max(_WIDTH - len(indent) - 2, 40)
    return [f"{indent}# {line}" for line in textwrap.wrap(" ".join(text.split()), width)]


def _dump_section(model: type[BaseModel], data: dict[str, Any], indent: str) -> list[str]:
    lines = []
    for name, info in model.model_fields.items():
        ann = info.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            if not indent:
                lines.append("")
            lines += _comment((ann.__doc__ or "").strip().split("\n\n")[0], indent)
            lines.append(f"{indent}{name}:")
            lines += _dump_section(ann, data[name], indent + "  ")
        else:
            lines += _comment(info.description or "", indent)
            lines.append(f"{indent}{name}: {yaml_value(data[name])}")
    return lines


def dump_config(cfg: PcslamConfig, *, experimental: bool = False) -> str:
    """The config as YAML text, each field with its value and its description as a
    comment: the user-facing sections, with ``experimental`` the internals too."""
    data = cfg.model_dump(mode="json")
    if not experimental:
        del data["experimental"]
    fields = {k: v for k, v in PcslamConfig.model_fields.items() if k in data}
    model = type("PcslamConfig", (), {"model_fields": fields})
    head = [
        "# pcslam configuration: any subset of these keys overrides the defaults.",
        "# `pcslam config dump --all` adds the experimental section: the internals.",
    ]
    return "\n".join(head + _dump_section(model, data, "")) + "\n"


def save_config(cfg: PcslamConfig, path: str | Path) -> Path:
    """Write the whole config (``experimental`` too) to ``path`` atomically."""
    return write_text(path, dump_config(cfg, experimental=True))
