"""Configuration: one pydantic model per stage, nested in :class:`PcslamConfig`.

Every field has a default that runs out of the box; a YAML file overrides any subset.
Classes take explicit keyword arguments and offer ``from_config`` to unpack these models,
so tests can build them without a file.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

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


def _auto_or_at_least_0(value):
    if value != "auto" and value < 0:
        raise ValueError("must be 'auto' or at least 0")
    return value


#: A setting that is a number >= 0 or ``"auto"`` (resolved where it is used).
AutoOrNonNegative = Annotated[float | Literal["auto"], AfterValidator(_auto_or_at_least_0)]


#: Seeds are non-negative (numpy's generators take no others) and fit an int64, as they
#: are stored with a run.
SEED_RANGE = {"ge": 0, "le": 2**63 - 1}


class _Model(BaseModel):
    # A misspelt key is an error, not a silently ignored default; no number is inf or nan.
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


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
    """Differential-drive base and its waypoint follower (pure pursuit)."""

    wheel_radius: float = Field(0.1, gt=0, description="nominal wheel radius, m")
    track_width: float = Field(0.5, gt=0, description="nominal distance between wheels, m")
    # An indoor robot's range; the route is laid out for as many laps as the top speed
    # could drive in the duration.
    max_speed: float = Field(0.7, gt=0, le=10, description="m/s")
    max_accel: float = Field(0.5, gt=0, description="m/s^2")
    max_turn_rate: float = Field(1.0, gt=0, description="rad/s")
    max_turn_accel: float = Field(3.0, gt=0, description="rad/s^2")
    lookahead: float = Field(0.7, gt=0, description="pure-pursuit look-ahead distance, m")
    goal_tolerance: float = Field(0.15, gt=0, description="distance that reaches the end, m")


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


class DatasetConfig(_Model):
    """Topic and frame names of a dataset (any bag with LaserScan + Odometry)."""

    scan_horizontal: str = Field("/scan/horizontal", description="horizontal LaserScan topic")
    scan_vertical: str = Field("/scan/vertical", description="vertical LaserScan topic")
    odom: str = Field("/odom", description="wheel Odometry topic")
    ground_truth: str = Field("/ground_truth", description="true-pose Odometry topic, if any")
    tf_static: str = Field("/tf_static", description="static transforms (the extrinsics)")
    odom_frame: str = Field("odom", description="frame of the wheel odometry's poses")
    world_frame: str = Field("world", description="frame of the true poses")
    base_frame: str = Field("base_link", description="the robot's base frame")
    # CARMEN text logs (.log, .log.gz, .clf): which laser and which odometry to use.
    carmen_laser: Literal["front", "rear"] = Field(
        "front", description="CARMEN: FLASER (front) or RLASER (rear) lines as the scans"
    )
    carmen_odometry: Literal["laser", "odom"] = Field(
        "laser",
        description="CARMEN: the odometry pose logged on each laser line, or the ODOM "
        "lines interpolated to the scan stamps",
    )
    carmen_fov_deg: float = Field(
        180.0, gt=0, le=360, description="CARMEN: field of view of FLASER/RLASER, deg"
    )
    carmen_max_range: float = Field(
        80.0,
        gt=0,
        description="CARMEN: readings at or beyond are 'no echo' (+inf), m, unless the "
        "log's robot_front_laser_max / robot_rear_laser_max says otherwise",
    )
    # No CARMEN PARAM states the scan period, and a corrected log keeps one scan in
    # many: a nominal second per scan, which every step_period up to 1 s steps at.
    carmen_scan_period: float = Field(
        1.0,
        gt=0,
        le=3600,
        allow_inf_nan=False,
        description="CARMEN: s between scans where the log's stamps give no time (all "
        "equal or 0); the scans are then timed this far apart in line order",
    )
    # A seeded drift applied to any dataset's odometry: the simulator's wheel-error model
    # run along the dataset's odometry as if it were the true motion.
    corrupt_odometry: bool = Field(False, description="corrupt the odometry with a drift")
    corrupt_scale_error: float = Field(
        0.02, gt=-0.5, lt=0.5, description="odometry distance / true distance - 1"
    )
    corrupt_heading_bias_deg_per_m: float = Field(
        1.0, description="heading drift while driving, deg per m (positive: to the left)"
    )
    corrupt_slip_sigma: float = Field(0.002, ge=0, description="per-wheel slip, m/sqrt(m)")
    corrupt_turn_slip_sigma: float = Field(
        0.002, ge=0, description="per-wheel slip when turning, m/sqrt(rad)"
    )
    corrupt_seed: int | None = Field(
        None, **SEED_RANGE, description="drift seed; default: the run's seed"
    )


class FeaturesConfig(_Model):
    """Landmark extraction from the scans (defaults for a 30 m / 0.25 deg scanner)."""

    # RANSAC lines, the classic algorithm: N trials, S samples within D degrees,
    # X metres to count as on the line, C readings of consensus.
    ransac_trials: int = Field(400, ge=1, description="N: trials per scan")
    ransac_samples: int = Field(8, ge=2, description="S: readings sampled around the seed")
    ransac_window_deg: float = Field(5.0, gt=0, description="D: sampling window, degrees")
    ransac_tolerance: float = Field(0.03, gt=0, description="X: distance to the line, m")
    # Off: a wider tolerance fits far walls inside their covariance but makes the runs'
    # shared error larger.
    ransac_tolerance_sigmas: NonNegativeFloat = Field(
        0.0,
        description="X grows to this many range-noise sigmas (range_sigma) where that is "
        "wider: far readings are not cut off around a noisy hypothesis (0: X alone)",
    )
    # 20 readings (5 deg of arc at 0.25 deg): short end walls enter the map early, before
    # the error along the track grows unchecked.
    ransac_consensus: int = Field(20, ge=3, description="C: readings to accept a line")
    ransac_consensus_resolution_deg: float | None = Field(
        0.25,
        gt=0,
        description="beam spacing C is meant for, deg: a scan with another spacing needs "
        "C x this / its spacing readings (the same arc of wall); None: C readings always",
    )
    line_max_gap: float = Field(0.5, gt=0, description="split a line's readings at gaps, m")
    line_min_length: float = Field(0.8, gt=0, description="shortest segment kept, m")
    # Off: trimmed fits lose their bias, but the filter's noise is set for untrimmed ones.
    line_end_trim: float = Field(
        0.0,
        ge=0,
        description="m: a segment is fitted without its readings this close to its ends "
        "(along the line), where a door jamb's or a corner's other face lies within "
        "ransac_tolerance of it, all to one side",
    )
    # Off: it takes the fits' biases out but not the runs' shared error, which it makes larger.
    line_fit_unbiased: bool = Field(
        False,
        description="take the line fits' second-order biases out: the tilt plain TLS "
        "takes from a wall seen obliquely from one side (the noise lies along the rays), "
        "and rho's pull towards the sensor by rho var_alpha / 2 (far walls)",
    )
    line_max_range: float = Field(20.0, gt=0, description="ignore readings beyond, m")
    pillars: bool = Field(True, description="detect round pillars as point landmarks")
    pillar_radius_min: float = Field(0.05, gt=0, description="m")
    pillar_radius_max: float = Field(0.6, gt=0, description="m")
    planes: bool = Field(True, description="plane landmarks from the vertical scanner")
    plane_window: int = Field(40, ge=2, description="vertical scans per plane window")
    plane_tolerance: float = Field(0.03, gt=0, description="m")
    plane_min_points: int = Field(200, ge=3, description="points on a plane to accept it")
    range_sigma: tuple[float, float] = Field(
        (0.01, 0.0005), description="range noise sigma for fit covariances: m, and m per m"
    )
    ransac_batch: int = Field(16, ge=1, description="RANSAC trials scored together")
    ransac_confidence: float = Field(
        0.999, gt=0, le=1, description="stop early when no line is likely left; 1: N trials"
    )
    pillar_min_points: int = Field(6, ge=4, description="readings on an arc to fit a pillar")
    pillar_max_rms: float = Field(2.0, gt=0, description="circle fit RMS limit, in sigmas")
    pillar_cluster_gap: float = Field(0.15, gt=0, description="split clusters at jumps, m")
    plane_max: int = Field(6, ge=1, description="most planes per window")
    plane_iterations: int = Field(300, ge=1, description="RANSAC iterations per plane")
    plane_level_tol_deg: float = Field(5.0, gt=0, description="wall/floor tilt limit, deg")


class SlamConfig(_Model):
    """The EKF-SLAM stage: motion noise, gates, landmark life cycle."""

    # Fused: more accurate than the wheels alone (scripts/bench/fusion.py).
    odometry: Literal["wheels", "icp", "fused"] = Field(
        "fused",
        description="control input: wheel odometry, KISS-ICP scan matching, or the two "
        "fused by their covariances (information-weighted)",
    )
    backend: Literal["ekf", "graph"] = Field(
        "ekf",
        description="'ekf': the filter's estimate; 'graph': the filter's keyframes in a pose "
        "graph with loop closures from the scans (GTSAM), the graph's path as the result",
    )
    icp_gate: float = Field(
        0.9999,
        gt=0,
        lt=1,
        description="fused: chi2 quantile (3 DoF) of the scan increment's distance from "
        "the wheels' beyond which the scan match counts as failed",
    )
    # Off: it helped some runs and hurt others as much.
    icp_reject_resets: bool = Field(
        False,
        description="fused: a rejected scan match's pose is replaced by the wheels' step, "
        "so the next scan increment does not carry its error back (if that one is "
        "rejected too, it is retried from the last registration)",
    )
    # 'pose': a registration's error against its map then counts once, not in every
    # increment.
    icp_model: Literal["increment", "pose"] = Field(
        "pose",
        description="fused: how the filter takes the scan matcher: 'pose' predicts with "
        "the wheels and updates with the scan matcher's pose in its own odometry frame, "
        "whose offset from the world (3 states) drifts as a random walk, so a "
        "registration's error against its map counts once; 'increment' fuses its "
        "increments with the wheels' as the motion input (the error then enters one "
        "increment and leaves with the next)",
    )
    icp_pose_jitter: float = Field(
        4.0,
        gt=0,
        description="icp_model 'pose': a registration's error against its map, as a "
        "factor on the increment covariance (icp.cov_scale times the Hessian's); the "
        "start of the estimate, one per axis (along, across, heading), when "
        "icp_pose_adapt > 0",
    )
    icp_pose_adapt: int = Field(
        400,
        ge=0,
        description="icp_model 'pose': learn icp_pose_jitter per axis online over about this many "
        "scans (0: keep it fixed) from the scan matcher's increments differenced twice "
        "(its registration errors show there, the robot's motion barely does)",
    )
    # Within the scan matcher's own drift per scan; along the track larger, so the filter
    # does not follow its wander along a blind corridor.
    icp_pose_drift: tuple[float, float, float] = Field(
        (0.1, 0.008, 0.01),
        description="icp_model 'pose': the odometry frame's random walk per scan, as "
        "factors on the increment covariance along the robot's x (the direction of "
        "travel), across it and in heading; one number: the same on all three",
    )

    @field_validator("icp_pose_drift", mode="before")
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
    icp_pose_drift_travel: NonNegativeFloat = Field(
        0.0,
        description="icp_model 'pose': the scan matcher drifts as its map grows, with "
        "the distance driven, not the scans: below this many metres per frame (0.0175: "
        "0.7 m/s at 40 Hz) icp_pose_drift shrinks in proportion, to a tenth at a "
        "standstill (0: per scan, whatever the motion)",
    )

    # After the landmarks: a pose that jumps where the scene changes is then gated against
    # the walls' estimate (where walls are rough, before is better).
    icp_pose_update: Literal["after_landmarks", "before_landmarks"] = Field(
        "after_landmarks",
        description="icp_model 'pose': when in a filter step the scan matcher's pose "
        "updates: after the step's landmarks (its gate then tests it against the map's "
        "estimate) or before them (better where walls are rough and their lines poor, "
        "e.g. the mine)",
    )
    # Re-anchoring after a rejection or two locked the estimate's error of the moment into
    # the frame each time, a ratchet.
    icp_reanchor_after: int = Field(
        10,
        ge=1,
        description="icp_model 'pose': scan poses the gate rejects in a row before the "
        "odometry frame is re-anchored at the current estimate (the scan matcher jumped); "
        "fewer are skipped",
    )
    # Motion noise per step, the classic odometry model: variances grow with the distance
    # and the turn of each increment. The defaults cover the simulated robot's calibration
    # errors as well as its slip (scripts/bench/consistency.py).
    alpha_trans: AutoOrNonNegative = Field(
        "auto",
        description="translation sigma per metre driven; 'auto': 0.004 where the wheel "
        "calibration runs (odometry fused with wheel_calibration), else 0.08",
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
    # On: it takes the wheels' scale error out of the prediction.
    wheel_calibration: bool = Field(
        True,
        description="fused: estimate the wheels' distance scale, turn scale and heading "
        "bias per metre from the scan matches (pcslam.odometry.calibration) and remove "
        "them from the wheel increments",
    )
    wheel_calibration_model: Literal["state", "correction"] = Field(
        "state",
        description="wheel_calibration with icp_model 'pose': 'state' estimates the "
        "wheels' (scale, turn, bias) in the filter's state, correlated with the pose and "
        "the map, the scan matcher's guess corrected by the least-squares estimate; "
        "'correction' removes that estimate from the wheel increments and widens their "
        "noise by its sigmas (what icp_model 'increment' always does)",
    )
    # Tight enough that the scale state does not take the scan matcher's blind steps along
    # a corridor for a measurement.
    wheel_calibration_prior: tuple[PositiveFloat, PositiveFloat, PositiveFloat] = Field(
        (0.02, 0.05, 0.02),
        description="how far the wheels may be off before a scan has measured them: the "
        "prior sigmas of distance scale, turn scale (-) and heading bias (rad/m)",
    )
    # Near zero: the map's frame is the first pose's, so the first pose is exact.
    initial_pose_sigma: tuple[PositiveFloat, PositiveFloat, PositiveFloat] = Field(
        (1e-5, 1e-5, 1e-6),
        description="sigma of the first pose (x m, y m, heading rad), which defines the "
        "map's frame: near zero, as the trajectory is evaluated in that frame",
    )
    association: Literal["nn", "jcbb", "known"] = Field(
        "nn",
        description="nn / jcbb, or 'known': ground-truth identities (an ablation; needs "
        "the world's true features and the dataset's ground truth)",
    )
    line_sides: bool = Field(
        True,
        description="a wall line is matched only from the side it entered the map from "
        "(walls are opaque: the far side of a thin wall is another face, another "
        "landmark); false: from both sides",
    )
    gate_associate: float = Field(0.99, gt=0, lt=1, description="chi2 quantile to match")
    gate_new: float = Field(0.9999, gt=0, lt=1, description="chi2 quantile beyond which new")
    # 3: line_sides keeps a thin wall's far face from merging into its near one.
    promote_after: int = Field(3, ge=1, description="N sightings before a landmark enters")
    tentative_drop_after: int = Field(
        10, ge=1, description="landmark-using filter steps unseen before dropping"
    )
    divergence_steps: int = Field(20, ge=1, description="K: gate failures in a row to log")
    step_every: int = Field(
        1,
        ge=1,
        description="filter step (scan matching, prediction, landmarks) at most every k-th "
        "frame (and step_period); the frames between get the last estimate moved by the "
        "wheels",
    )
    # 'auto': the period saves scan registrations; the wheels alone need every scan.
    step_period: float | Literal["auto"] = Field(
        "auto",
        description="s: the filter steps at the first frame at least this long after its "
        "last step (to the nearest frame; 0: at every step_every-th frame); 'auto': 0.1 "
        "with scan matching (odometry fused or icp), 0 with the wheels alone",
    )

    update_every: int = Field(1, ge=1, description="use landmarks every k-th filter step")
    # 'auto': a worker repays its start only on long runs.
    workers: int | Literal["auto"] = Field(
        "auto",
        description="processes: 1 runs everything in this one; 2 runs the scan matching "
        "in a worker process ahead of the filter (and a run's relocalisation and exports "
        "in workers beside the map stage and the report), 3 or more the scan matching and "
        "the feature extraction in one each; 'auto' is 2 on a machine with two or more "
        "usable CPUs for runs of at least 400 frames (1,000 for the relocalisation and "
        "exports), else 1; the results are the same",
    )
    # Near the line fits' own sigmas: a higher floor makes a wall noisier than it is.
    line_sigma_floor: tuple[float, float] = Field(
        (0.0006, 0.0005), description="floor on line observation sigma (rho m, alpha rad)"
    )
    point_sigma_floor: tuple[float, float] = Field(
        (0.0018, math.radians(0.2)),
        description="floor on pillar observation sigma (range m, bearing rad)",
    )
    # 'sweep' takes out the heading's bias at the entries of turns (with deskew_icp,
    # sweep_slip and the wheels' slip law).
    deskew_motion: Literal["sweep", "last"] = Field(
        "sweep",
        description="the wheel motion that deskews a scan: 'sweep', the increment from its "
        "stamp (the first beam) to the next frame's, which spans the sweep (a frame's "
        "latency); 'last', the increment that ended at its stamp (constant velocity)",
    )
    deskew_twist_sigma: tuple[NonNegativeFloat, NonNegativeFloat] = Field(
        (0.01, 0.035),
        description="sigma of the error of the twist that deskews a scan (forward m/s, "
        "turn rad/s): two states of the filter each step, shared by the scan's "
        "observations (with deskew_icp its scan matcher's pose too), dropped after it; "
        "(0, 0) leaves them out",
    )
    # On, with deskew_motion 'sweep'.
    deskew_icp: bool = Field(
        True,
        description="the scan matcher's pose carries its share of the deskew's error too "
        "(with the scan's landmarks, through deskew_twist_sigma's two states): its "
        "registration's rigid answer to the beams' offsets",
    )
    # On: the sweep's slip and the next increment's are one error, not two independent ones.
    sweep_slip: bool = Field(
        True,
        description="with deskew_motion 'sweep': the sweep's wheel increment is also the "
        "first increment the robot moves by after the step, so its slip is one error: the "
        "deskew states start from that increment's motion noise (not deskew_twist_sigma), "
        "the scan's observations update them, and the prediction to the next step (and "
        "the frames between) takes the increment corrected by their estimate, with their "
        "covariance in place of its own noise along the track and in heading; no effect "
        "with deskew_motion 'last' or without the deskew states",
    )


class IcpConfig(_Model):
    """Scan-matching odometry: KISS-ICP on the horizontal scans as planar points (z = 0).

    Defaults measured on the office route for a 30 m / 0.25 deg / 40 Hz scanner
    (scripts/bench/icp_tuning.py), not KISS-ICP's 3D-lidar defaults.
    """

    voxel_size: float = Field(0.1, gt=0, description="local-map voxel, m")
    map_voxel_factor: float = Field(0.5, gt=0, description="map points: voxel x this, m")
    source_voxel_factor: float = Field(
        0.5, gt=0, description="registered points: voxel x this (KISS-ICP: 1.5), m"
    )
    max_points_per_voxel: int = Field(3, ge=1, description="KISS-ICP: 20")
    min_range: float = Field(0.1, ge=0, description="m")
    max_range: float = Field(30.0, gt=0, description="m")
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
    initial_guess: Literal["wheels", "constant_velocity"] = Field(
        "wheels", description="ICP start when a wheel increment is given"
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
        description="weigh points by their range noise (features.range_sigma) in the "
        "registration and its covariance",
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
        "calibration in its state (slam.wheel_calibration_model 'state'), else 0.02",
    )

    # 2 halves the covariance's line fits at no measured cost.
    cov_stride: int = Field(
        2, ge=1, description="covariance from every k-th registered point (information x k)"
    )
    min_correspondences: int = Field(30, ge=3, description="fewer: increment not ok")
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


class MappingConfig(_Model):
    """Registered cloud and occupancy grid (``pcslam.mapping``)."""

    voxel_size: float = Field(0.02, gt=0, description="cloud voxel-downsampling size, m")
    horizontal: bool = Field(True, description="add the horizontal scanner's points")
    poses: Literal["online", "relocalised", "smoothed"] = Field(
        "relocalised",
        description="poses that place the scans: the filter's online estimate, a second "
        "pass against the final landmark map, or every pose re-solved with every "
        "observation the filter associated (batch smoothing) (see README)",
    )
    score_both: bool = Field(
        True,
        description="with ground truth, also build and score the online and relocalised "
        "clouds beside the configured one",
    )
    grid_resolution: float = Field(0.05, gt=0, description="occupancy cell size, m")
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


class MeshingConfig(_Model):
    """Surface reconstruction of the registered cloud (``pcslam.meshing``)."""

    # TSDF: every surface target met at a fraction of Poisson's time (scripts/bench/meshing.py).
    method: Literal["poisson", "ball_pivoting", "alpha", "tsdf"] = Field(
        "tsdf", description="surface reconstruction method"
    )
    min_component_triangles: int = Field(
        50, ge=0, description="clean-up: drop connected pieces smaller than this"
    )
    voxel_size: float = Field(
        0.04,
        gt=0,
        description="TSDF voxel; Poisson's finest octree cell; ball pivoting thins the "
        "cloud to one point per voxel first, m",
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


class EvaluationConfig(_Model):
    """Scoring the cloud and the mesh against the world (``pcslam.evaluation.mesh``)."""

    samples: int = Field(
        50_000, ge=1000, description="points sampled on each reconstruction to score it"
    )
    taus: tuple[float, ...] = Field((0.05, 0.10), description="F-score thresholds, m")
    view_triangles: int = Field(
        50_000, ge=100, description="triangles of the report's error-coloured mesh view"
    )


class GraphConfig(_Model):
    """The pose-graph back end (``slam.backend: graph``)."""

    keyframe_distance: float = Field(
        0.5, gt=0, description="travel between the graph's keyframes, m"
    )
    keyframe_angle: float = Field(0.35, gt=0, description="or turn between keyframes, rad")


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
    icp: IcpConfig = Field(default_factory=IcpConfig)
    mapping: MappingConfig = Field(default_factory=MappingConfig)
    loops: LoopsConfig = Field(default_factory=LoopsConfig)
    graph: GraphConfig = Field(default_factory=GraphConfig)
    meshing: MeshingConfig = Field(default_factory=MeshingConfig)
    evaluation: EvaluationConfig = Field(default_factory=EvaluationConfig)

    @property
    def world_seed(self) -> int:
        return self.seed if self.world.seed is None else self.world.seed


def yaml_problem(exc: Exception) -> str:
    """A YAML parser's error as one line (``line L, column C: problem``): PyYAML's own
    text spans several, quoting the input around the problem."""
    mark = getattr(exc, "problem_mark", None)
    problem = getattr(exc, "problem", None) or str(exc)
    where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
    return " ".join(f"{where}{problem}".split())


def _number(v) -> str:
    return str(v) if isinstance(v, int) else f"{v:g}"


def _valid_range(loc: tuple) -> str | None:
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


def _format_validation(exc: ValidationError, source: str) -> str:
    # One line, as the command line prints it: each bad field with its valid range.
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err["loc"]) or "(top level)"
        valid = _valid_range(err["loc"]) if err["type"] != "missing" else None
        parts.append(f"{where}: {err['msg']}" + (f" (valid: {valid})" if valid else ""))
    return (
        f"{source}: invalid configuration: {'; '.join(parts)}. "
        "Run `pcslam config dump` to see every field with its default."
    )


def config_from_dict(data: dict[str, Any] | None, source: str = "config") -> PcslamConfig:
    """Validate a plain dict into a :class:`PcslamConfig`, raising :class:`ConfigError`."""
    try:
        return PcslamConfig.model_validate(data or {})
    except ValidationError as exc:
        raise ConfigError(_format_validation(exc, source)) from None


def load_config(path: str | Path | None) -> PcslamConfig:
    """Read a YAML config file (any subset of fields); ``None`` gives the defaults."""
    if path is None:
        return PcslamConfig()
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found. Write one with `pcslam config dump`.")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid YAML ({yaml_problem(exc)}).") from None
    if data is not None and not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of sections at the top level.")
    return config_from_dict(data, str(path))


def parse_assignments(items: list[str]) -> dict[str, dict[str, Any]]:
    """``["slam.alpha_trans=0.05", "icp.source_means=true"]`` as the sections
    :func:`override` takes (each value read as YAML: numbers, lists, booleans)."""
    sections: dict[str, dict[str, Any]] = {}
    for item in items:
        key, eq, value = item.partition("=")
        sec, dot, field = key.partition(".")
        if not eq or not dot or not sec or not field:
            raise ConfigError(f"{item!r}: expected SECTION.KEY=VALUE, e.g. slam.alpha_trans=0.05")
        try:
            sections.setdefault(sec, {})[field] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise ConfigError(
                f"{item!r}: the value is not valid YAML ({yaml_problem(exc)})."
            ) from None
    return sections


def override(cfg: PcslamConfig, **sections: dict[str, Any]) -> PcslamConfig:
    """Return ``cfg`` with fields of the named sections replaced (validated again).

    Example: ``override(cfg, world={"name": "mine"}, simulate={"duration": 60})``.
    Top-level scalars go in as ``override(cfg, top={"seed": 3})``.
    """
    data = cfg.model_dump(mode="json")
    for section, values in sections.items():
        if section == "top":
            data.update(values)
        else:
            data.setdefault(section, {}).update(values)
    return config_from_dict(data, "command-line options")


def dump_config(cfg: PcslamConfig) -> str:
    """The full config as YAML text (every field, defaults included)."""
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)


def save_config(cfg: PcslamConfig, path: str | Path) -> Path:
    """Write the full config to ``path`` atomically."""
    return write_text(path, dump_config(cfg))
