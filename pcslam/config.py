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

    frame_id: str = "laser_h"
    fov_deg: float = Field(270.0, gt=0, le=360)
    resolution_deg: float = Field(0.25, gt=0)
    range_min: float = Field(0.1, ge=0)
    range_max: float = Field(30.0, gt=0)
    rate_hz: float = Field(40.0, ge=0.01, le=1000)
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
    # The run is held in memory (~0.35 MB of ranges per robot second at the default
    # lasers): the limit is what keeps a typo from allocating gigabytes.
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

    scan_horizontal: str = "/scan/horizontal"
    scan_vertical: str = "/scan/vertical"
    odom: str = "/odom"
    ground_truth: str = "/ground_truth"
    tf_static: str = "/tf_static"
    odom_frame: str = "odom"
    world_frame: str = "world"
    base_frame: str = "base_link"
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
    # Off (2026-12-24, README, Consistency): at 3 the office's far end walls' fits come
    # inside their covariance, but 30 runs give 86.8 % (88.8 %) with more shared error.
    ransac_tolerance_sigmas: NonNegativeFloat = Field(
        0.0,
        description="X grows to this many range-noise sigmas (range_sigma) where that is "
        "wider: far readings are not cut off around a noisy hypothesis (0: X alone)",
    )
    # 20 since 2026-12-18 (40 before): 40 readings are 10 deg of arc at 0.25 deg, so the
    # office's 2 m end walls entered the map only from 11 m (the south corridor's east
    # end at 11 s of the route, 18.75 m away at the start) and the along-track error
    # grew unchecked until then. Office, whole route, 6 runs (seeds 0-5 of the
    # consistency bench), mean ATE: 40 0.0103, 25 0.0055, 20 0.0048, 15 0.0044 m.
    ransac_consensus: int = Field(20, ge=3, description="C: readings to accept a line")
    ransac_consensus_resolution_deg: float | None = Field(
        0.25,
        gt=0,
        description="beam spacing C is meant for, deg: a scan with another spacing needs "
        "C x this / its spacing readings (the same arc of wall); None: C readings always",
    )
    line_max_gap: float = Field(0.5, gt=0, description="split a line's readings at gaps, m")
    line_min_length: float = Field(0.8, gt=0, description="shortest segment kept, m")
    # Off by default (2026-12-22, README, Consistency). At 0.05 the office's line fits
    # against the true walls (60 s, truth-deskewed scans) lose their bias: the corridor
    # walls' pieces beyond a door sat 0.2-0.46 of their sigma behind the wall (their
    # rho errors' mean square 1.4-1.6 of their variance, ~1.0 trimmed; all lines: rho
    # 1.28 -> 0.99, angle 1.27 -> 0.97). But the filter's noise was set with the biased
    # fits: 30 runs, known association, 85.3 % of steps in the band (88.8 % untrimmed).
    # Trimmed, the floors can come down to what the fits need (line_sigma_floor (0.2 mm,
    # 0.2 mrad)): the heading is then in its band (90.3 %, 0.91 at the filter's straight
    # steps, 0.73 before), with along_slip's law and alpha_trans 0 the position along the
    # track too (0.94 of 1); but across it the position is over-confident on the north
    # corridor's first pass and under-confident elsewhere (84.0 %). The mine's 60 s seed
    # 2 is on a knife edge at the defaults (0.009 m): the trim alone loses it (0.30 m),
    # as do those floors alone, to a run of line pulls in its first 2 s.
    line_end_trim: float = Field(
        0.0,
        ge=0,
        description="m: a segment is fitted without its readings this close to its ends "
        "(along the line), where a door jamb's or a corner's other face lies within "
        "ransac_tolerance of it, all to one side",
    )
    # Off by default (2026-12-24, README, Consistency). It takes both biases out of the
    # filter's observations (the walls 10-20 m ahead: -0.22 / -0.47 mm -> -0.02 / -0.03),
    # but not the runs' shared error, which it and the trim make larger: 10 runs, known
    # association, 92.5 % of steps in the band (93.0 % at the defaults), 82.0 % with
    # line_end_trim 0.05 too (over-confident in position).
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
    plane_min_points: int = Field(200, ge=3)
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

    # Fused by default: it beat wheels on office (full route: 0.013 vs 0.019 m ATE) and
    # corridor_loop (90 s: 0.050 vs 0.106 m), scripts/bench/fusion.py.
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
    # Off: measured 2026-12-17 (README, "corridor_loop beyond seeds 0 and 1") it takes
    # the corridor's seed 2 from 0.163 to 0.080 m but its seed 0 from 0.036 to 0.118 m
    # and the mine's seed 1 from 0.035 to 0.127 m.
    icp_reject_resets: bool = Field(
        False,
        description="fused: a rejected scan match's pose is replaced by the wheels' step, "
        "so the next scan increment does not carry its error back (if that one is "
        "rejected too, it is retried from the last registration)",
    )
    # "pose" since 2026-12-17 (README, "The scan matcher as a pose"): office whole
    # route seed 0 0.0055 m against 0.0148 m as increments, the mine's seeds 0-3 mean
    # 0.041 against 0.071 m, corridor_loop's 0.101 against 0.084 m (wheels 0.105 m).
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
    # 0.05 was tried at the 0.1 s step period (2026-12-17, late; README, Consistency): with
    # alpha_trans_rot 0.02 the mine's 60 s seeds 0-3 were 0.010 / 0.016 / 0.016 / 0.010 m
    # against 0.016 / 0.015 / 0.040 / 0.008 m at 0.1 (one-off runs), but 30 office runs put
    # 29.5 % of steps in the band against 49.8 % at 0.1 (position over-confident on the
    # 2nd-3rd and 8th-9th tenths; 27.1 % against 49.5 % with promote_after 5).
    # Per axis since 2026-12-21 (README, Consistency): across the track 0.018 (the truth
    # gives 0.006-0.014 over 1,000 scans), in heading 0.03 (see alpha_trans_rot). Along
    # it stays 0.1: at 0.01 the filter followed the scan matcher's 55 mm wander in the
    # office's north corridor (seed 5, position NEES ~100 for 35 s).
    # (0.1, 0.004, 0.002) since 2026-12-21, late, with the wheel calibration as states:
    # office, 10 runs, 18.8 % of steps in the 30-run band at (0.1, 0.018, 0.03), 38.1 % at
    # (0.1, 0.004, 0.006), 54.5 % at (0.1, 0.004, 0.002); (0.1, 0.003, 0.003) 49.3 %,
    # (0.1, 0.001, 0.004) 48.0 %, (0.03, 0.004, 0.006) 37.5 %. Below the truth's drift:
    # they make up for a map that is better than its covariance (README, Consistency).
    # (0.1, 0.008, 0.01) since 2026-12-21, later, inside the truth's range again: what
    # the map's covariance had too much was the first pose's 1 mm (initial_pose_sigma)
    # and the line angles' floor. 10 runs with those two: 65.4 % at (0.1, 0.008, 0.01),
    # 64.8 % at (0.1, 0.006, 0.01), 58.6 % at (0.1, 0.006, 0.015), 53.9 % at (0.1, 0.01,
    # 0.03); 28.2 % at (0.1, 0.004, 0.002), over-confident (mean NEES 9.4). Over 30 runs
    # it needs icp_pose_update 'after_landmarks' (45.1 % without, 79.0 % with).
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

    # Off (2026-12-24, README, Consistency): with icp.source_means at 0.0175 the main
    # walls' angle sigma comes to 119 urad against their 77 urad spread (142 against 66
    # per scan), but 30 office runs give 87.3 % (the position over-confident).
    icp_pose_drift_travel: NonNegativeFloat = Field(
        0.0,
        description="icp_model 'pose': the scan matcher drifts as its map grows, with "
        "the distance driven, not the scans: below this many metres per frame (0.0175: "
        "0.7 m/s at 40 Hz) icp_pose_drift shrinks in proportion, to a tenth at a "
        "standstill (0: per scan, whatever the motion)",
    )

    # "after_landmarks" since 2026-12-21, late (README, Consistency): the scan matcher's
    # heading can run several mrad off in a few steps where the scene changes (the
    # office's south corridor's end, seed 13: -5 mrad in three steps, each inside its
    # gate), and the filter followed it against the walls it saw; gated against the
    # walls' estimate, such a pose is skipped. Office, 30 runs: see README. The mine
    # pays: 60 s, seeds 0 / 1 (accuracy.py), 0.018 / 0.028 m, 0.005 / 0.007 m before.
    icp_pose_update: Literal["after_landmarks", "before_landmarks"] = Field(
        "after_landmarks",
        description="icp_model 'pose': when in a filter step the scan matcher's pose "
        "updates: after the step's landmarks (its gate then tests it against the map's "
        "estimate) or before them (better where walls are rough and their lines poor, "
        "e.g. the mine)",
    )
    # 10 since 2026-12-17 (README, "The scan matcher as a pose"): re-anchoring at the
    # second rejection in a row locked the estimate's error of the moment into the frame
    # each time, a ratchet (the mine's seed 1, 60 s: 0.076 -> 0.028 m; its scan matcher
    # alone 0.019 m).
    icp_reanchor_after: int = Field(
        10,
        ge=1,
        description="icp_model 'pose': scan poses the gate rejects in a row before the "
        "odometry frame is re-anchored at the current estimate (the scan matcher jumped); "
        "fewer are skipped",
    )
    # Motion noise per step, the classic odometry model: variances grow with the
    # distance and the turn of each increment.
    # Defaults measured on the office route (scripts/bench/consistency.py): they cover the
    # simulated robot's calibration errors as well as its slip, which white noise
    # calibrated on slip alone would leave the filter overconfident about.
    # alpha_trans 'auto' since 2026-12-21 (0.08 before; README, Consistency): 0.006 with
    # the wheel calibration running. The wheels' sigma along the track sets the office
    # position's NEES level, and it could not come down while the wheels' 0.5 % scale
    # error was left in them (not white noise: along corridor_loop, where only the
    # wheels see along the track, 0.012 without the calibration doubled the error); so
    # without the calibration (the wheels alone, or it switched off) it stays 0.08.
    # 0.004 with the calibration since 2026-12-22, the day's very last, with along_slip.
    alpha_trans: AutoOrNonNegative = Field(
        "auto",
        description="translation sigma per metre driven; 'auto': 0.004 where the wheel "
        "calibration runs (odometry fused with wheel_calibration), else 0.08",
    )

    # 0 since 2026-12-22, the day's very last (0.08 before; README, Consistency): the
    # wheels' heading noise is heading_slip's random walk now, the simulated wheels' own
    # law; alpha_rot's linear sigma, cut into 40 Hz frames, could not be right both in
    # turns and between them.
    alpha_rot: float = Field(0.0, ge=0, description="rotation sigma per radian turned")
    # 0.02 since 2026-12-17, late (0.015 before): at the 0.1 s step period the office's
    # heading NEES was 1.28 of 1 all along the route, 1.02 at 0.02 (30 runs; the pose's
    # share of steps in the band 50.0 -> 49.8 %, ATE 0.0103 m both).
    # 0.028 since 2026-12-21, with the odometry frame's heading drift 0.1 -> 0.03 (README,
    # Consistency): the simulated slip turns the heading by 0.7 mrad a 25 ms frame, 0.02
    # gave 0.5; the heading's NEES ran 0.60 at the filter's steps and 1.44 on the third
    # frame after them, 0.77 and 1.08 with both (10 office runs; ATE 4.5 -> 3.9 mm).
    # 0 since 2026-12-22, the day's very last, with alpha_rot (see there and heading_slip).
    alpha_trans_rot: float = Field(0.0, ge=0, description="rotation sigma per metre, rad/m")
    # 5e-5 since 2026-12-22 (README, Consistency): the floor adds to each frame's sigma
    # (40 Hz), and at 1e-4 it doubled the wheels' own position noise at full speed
    # (0.105 mm a frame): with the deskew's error in the state the position's NEES was
    # 1.55 of 2 (office, 30 runs, known association), 1.86 at 5e-5. The heading's floor
    # stays 1e-4: at 5e-5 the heading was over-confident between the filter's steps and
    # corridor_loop's 90 s seed 3 went from 0.025 to 0.069 m (the wheels: 0.061 m).
    alpha_floor: float = Field(5e-5, ge=0, description="position sigma floor per step, m")
    alpha_floor_rot: float = Field(1e-4, ge=0, description="heading sigma floor per step, rad")
    # (3.1e-5, 3.3e-5) since 2026-12-22, the day's very last (off before), with alpha_rot
    # and alpha_trans_rot 0, the sweep deskew, deskew_icp and sweep_slip (README,
    # Consistency): the simulated wheels' law (2 slip^2 / track^2, wheels.slip_sigma and
    # turn_slip_sigma 0.002 on the 0.5 m track, per robot metre and radian). Alone (with
    # deskew_motion "last") it put the heading in its band between the steps but not the
    # pose (30 runs, known: 84.6 -> 83.9 %), and corridor_loop's 90 s seed 3 went 0.025 ->
    # 0.082 m; with the sweep's slip carried into the motion (sweep_slip) the office is
    # 86.2 % and corridor_loop's 8 seeds 0.034 m (0.044 before). On a real robot: its own
    # slip's variances (configs/carmen.yaml keeps the linear sigmas it was measured with).
    heading_slip: tuple[NonNegativeFloat, NonNegativeFloat] = Field(
        (3.1e-5, 3.3e-5),
        description="the wheels' heading slip as a random walk: variance per metre driven "
        "and per radian turned (rad^2/m, rad^2/rad), added to alpha_rot's and "
        "alpha_trans_rot's linear sigma; a differential drive's 2 slip^2 / track^2",
    )
    # (0, 2.1e-6) since 2026-12-22, the day's very last (README, Consistency), with
    # alpha_trans 'auto' 0.006 -> 0.004: the simulated wheels' law per radian turned (the
    # turning wheels' common slip), which the linear sigma per metre missed: the office's
    # position in turns was 1.22-1.23 of 1 per DoF, 1.11-1.12 with it (30 runs, known:
    # 86.2 -> 88.2 %). Per metre it stays 0 and alpha_trans covers it, though a 40 Hz
    # frame's along-track error is 2.7x that variance: the law's 1.94e-6 with alpha_trans
    # 0 put the office's position under-confident (30 runs: 77.4 %; README, Consistency).
    along_slip: tuple[NonNegativeFloat, NonNegativeFloat] = Field(
        (0.0, 2.1e-6),
        description="the wheels' common slip along the track as a random walk: variance "
        "per metre driven and per radian turned (m^2/m, m^2/rad), added to alpha_trans's "
        "linear sigma; a differential drive's track^2 / 4 times heading_slip's",
    )
    # False since 2026-12-24, evening (README, Consistency): the simulated wheels slip
    # only along their rolling direction (a 40 Hz frame's across-track error 7.3 um rms
    # at full speed), and the classic sigma there (0.12 mm) kept the filter's position
    # under-confident across the track on the office's first corridor. Office, 30 runs:
    # known association 88.8 -> 91.6 %, nearest neighbour 87.5 -> 92.2 %. On a real robot
    # that skids sideways: True (configs/carmen.yaml keeps the classic model it was
    # measured with).
    side_slip: bool = Field(
        False,
        description="the wheel increment's error across the track: the classic model's "
        "alpha_trans * d + alpha_floor, as along (True), or a differential drive's, whose "
        "wheels do not slide sideways (False): the heading's slip at half the step's travel",
    )
    # On since 2026-12-21 (README, Consistency): with the scan matcher as a pose too, it
    # takes the wheels' scale error out of the prediction (office whole route, 30 runs:
    # mean ATE 0.0041 -> 0.0028 m with the noise of that day).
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
    # Distance scale 0.02 since 2026-12-22, late (0.05 before; README, Consistency): along
    # corridor_loop's first corridor only the wheels see the motion, and at 5 % the scale
    # state took the scan matcher's blind along-track steps for a measurement (seed 6:
    # -7.6 % by 4 s, the wheels 0.5 % off). corridor_loop 90 s, seeds 0-7, fused: mean
    # 0.068 -> 0.044 m, behind the wheels on 1 of 8 by 1 % (on 2 by up to 1.9x before);
    # the mine's 60 s seeds 0 / 1 0.018 / 0.008 m (0.017 / 0.009); the office's 30 runs
    # 84.7 % (84.6 %). The slow calibration test (the wheels 3 % long) passes.
    # Heading bias 0.02 rad/m since 2026-12-22, later (0.05 before; README, Consistency):
    # 1.1 deg/m, still above the 1 deg/m that corrupt_odometry gives by default. The
    # office's 30 runs, known: 88.8 % (88.2 %), nn 87.5 % (87.4 %); corridor_loop's 8
    # seeds 0.034 m (0.035), each ahead of the wheels; the mine's 4 seeds alike (0.009 m).
    # 0.01 gave the office 89.4 % but corridor_loop's seed 2 0.071 m, behind the wheels.
    wheel_calibration_prior: tuple[PositiveFloat, PositiveFloat, PositiveFloat] = Field(
        (0.02, 0.05, 0.02),
        description="how far the wheels may be off before a scan has measured them: the "
        "prior sigmas of distance scale, turn scale (-) and heading bias (rad/m)",
    )
    # 1e-5 m / 1e-6 rad since 2026-12-21, late (1 mm / 0.1 mrad before): the map's frame
    # is the first pose's, so the first pose is exact. 1 mm was a third of the robot's
    # whole-route position sigma on the office, and every wall mapped from the start
    # kept it (README, Consistency).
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
    # 3, the default, again since 2026-12-18. It was 5 from 2026-12-17, late: at
    # the 0.1 s step, 3 sightings let a glimpse of one face of the office's 15 cm wall at
    # x = 18 m into the map, and its other face, seen from the far side 40 s later, was
    # merged into it on every seed tried (the slow
    # test_whole_office_route_never_merges_two_walls failed). The side test (line_sides)
    # ends that merge, and with RANSAC consensus 20 the two are equally accurate: whole
    # office route, seeds 0 1 5 12 25 27, ATE at 3 / 5 0.0047 / 0.0047, 0.0084 / 0.0081,
    # 0.0058 / 0.0059, 0.0163 / 0.0162, 0.0029 / 0.0033, 0.0038 / 0.0035 m (mean 0.0070
    # both); no merge at 3, one at 5 (seed 27: the lines y = 0.5 and 0.8 m, 16
    # sightings). At consensus 40, 5 was the more accurate (mean 0.0121 / 0.0140 m).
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
    # "auto": 0.1 s with scan matching (fused, icp), every scan with the wheels alone.
    # 0.1 s is every 4th scan at 40 Hz, every scan of a log at 10 Hz or slower (FR079: ~4
    # Hz). Measured 2026-12-17 (README, Throughput): at 40 Hz, against every scan, fused on
    # the office's whole route 0.0094 / 0.0067 / 0.0087 m (0.0055 / 0.0087 / 0.0156),
    # corridor_loop 90 s 0.092 / 0.059 / 0.033 / 0.052 m (0.095 / 0.054 / 0.067 / 0.068),
    # at 1/4 of the time; the wheels alone 0.042 / 0.126 / 0.130 m (0.019 / 0.021 / 0.019).
    step_period: float | Literal["auto"] = Field(
        "auto",
        description="s: the filter steps at the first frame at least this long after its "
        "last step (to the nearest frame; 0: at every step_every-th frame); 'auto': 0.1 "
        "with scan matching (odometry fused or icp), 0 with the wheels alone",
    )

    update_every: int = Field(1, ge=1, description="use landmarks every k-th filter step")
    # "auto": two processes where this one may use two CPUs and the run is long enough
    # to repay a worker's start (~1.5 s). Office, 60 s, seed 0, idle 2-core machine, BLAS
    # on one thread: 13.8 ms wall per frame serially, 8.9 ms with the scan matching in a
    # worker (the two processes then take ~8 and ~7 ms per frame); 200 frames: a tie.
    workers: int | Literal["auto"] = Field(
        "auto",
        description="processes: 1 runs everything in this one; 2 runs the scan matching "
        "in a worker process ahead of the filter (and a run's relocalisation and exports "
        "in workers beside the map stage and the report), 3 or more the scan matching and "
        "the feature extraction in one each; 'auto' is 2 on a machine with two or more "
        "usable CPUs for runs of at least 400 frames (1,000 for the relocalisation and "
        "exports), else 1; the results are the same",
    )
    # rho 0.9 mm and range 1.8 mm since 2026-12-21 (5 mm and 1 cm before; README,
    # Consistency): the fits' own rho errors are about what their covariance says, the
    # 5 mm floor made a wall ~10x noisier than it is. The angles kept theirs then: their
    # errors repeat from scan to scan (the deskew's); both floors at a tenth took the
    # heading's NEES over the office's first 20 s from 1.00 to 1.64 (one run).
    # The angle's floor 0.5 mrad since 2026-12-21, later (2 mrad before): the fits' own
    # sigmas are larger (median 1.5 mrad; their angle errors' mean square 0.77 of theirs,
    # 0.52 at 2 mrad; office 12 s against the true walls). A wall's angle sigma puts
    # millimetres into the position 10 m from its foot point: at 0.5 mrad the office's
    # position sigma was 15 % lower (seed 0), and its heading's NEES 1.13 against 0.92 of
    # 1 (10 runs, mean ATE 0.0023 -> 0.0019 m; README, Consistency). rho 0.6 mm since
    # then too: the fits' rho errors' mean square 0.95 of their sigma (0.85 at 0.9 mm);
    # office, 30 runs: 81.7 % of steps in the band against 79.0 % at 0.9 mm.
    line_sigma_floor: tuple[float, float] = Field(
        (0.0006, 0.0005), description="floor on line observation sigma (rho m, alpha rad)"
    )
    point_sigma_floor: tuple[float, float] = Field(
        (0.0018, math.radians(0.2)),
        description="floor on pillar observation sigma (range m, bearing rad)",
    )
    # Measured against the truth (office, 80 s): the wheel twist that deskews a sweep is
    # off the sweep's true one by 0.009 m/s and 0.033 rad/s rms, mostly the last frame's
    # slip. A line then turns by tau * 0.033 rad (tau its beams' mean time in the 18.75
    # ms sweep): 0.5 of its own sigma rms, the same error in every line of the scan.
    # "last" (2026-12-22, README, Consistency): "sweep" takes out the heading's bias at
    # the office's turn entries (0.24 mrad per rad/s^2, the same in every run) and, with
    # deskew_icp, the filter steps' heading over-confidence (30 runs: 85.4 % inside, 69 ->
    # 83 % at the steps), but it lost corridor_loop's 90 s seed 2 (0.18 m, 0.046 before).
    # "sweep" again since 2026-12-22, the day's very last, with deskew_icp, sweep_slip and
    # the wheels' slip law (heading_slip): corridor_loop's seed 2 0.062 m, the wheels'
    # 0.068 (README, Consistency).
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
    # Off (2026-12-22, README, Consistency): with deskew_motion "last" it left the office
    # where it was (30 runs, known: 84.4 %, 84.6 % without).
    # On since 2026-12-22, the day's very last, with deskew_motion "sweep" (see there).
    deskew_icp: bool = Field(
        True,
        description="the scan matcher's pose carries its share of the deskew's error too "
        "(with the scan's landmarks, through deskew_twist_sigma's two states): its "
        "registration's rigid answer to the beams' offsets",
    )
    # On since 2026-12-22, the day's very last (README, Consistency): with the sweep deskew
    # a step's heading error ran against the next frame's wheel increment error (rho
    # -0.56, office), the same slip counted twice as independent.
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
    max_iterations: int = Field(500, ge=1)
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
    # None kept (2026-12-22, late; README, Consistency): 0.05 cuts the office's noise-free
    # registration error 5x and its noisy heading error by half, and the filter's figures
    # stay where they were; corridor_loop's 90 s seeds 0-3 go 0.040 / 0.045 / 0.046 /
    # 0.025 -> 0.069 / 0.121 / 0.067 / 0.040 m.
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
    # wide_* and range_weighting: off, measured 2026-12-17 on corridor_loop, the office
    # and the mine, none better on all three (README, "corridor_loop beyond seeds 0 and 1").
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
    # Off (2026-12-24, README, Consistency): it takes the noise-made turn of the office's
    # map out (the main walls' mean angle +64 -> -26 urad, seeds 0-9; the runs' shared
    # error along / across 25 / 32 -> 14 / 16 %) and the office's 30-run ATE from 0.0020
    # to 0.0017 m, but its NEES falls to 87.1 % (88.8 %), under-confident where the noise
    # had been set to cover that turn; corridor_loop's 8 seeds 0.038 m (0.034) and the
    # mine's 4 0.0105 m (0.0092).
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
    # Measured 2026-12-17 (README, "Following the guess"): corridor_loop 90 s seeds 0-3
    # 0.095 / 0.054 / 0.067 / 0.068 m at 0.02 (0: 0.108 / 0.107 / 0.142 / 0.069; 0.03:
    # 0.131 / 0.079 / 0.064 / 0.109); 0.01 drops 4 office registrations with a real step
    # of 1-8 mm along x and costs the office 60 s seed 0 0.0083 -> 0.0157 m.
    # 'auto' since 2026-12-21, late (README, Consistency): with the wheel calibration in
    # the filter's state the registered pose along a blind corridor was the wheels' guess,
    # a second copy of the wheels the filter took for a measurement (corridor_loop 90 s
    # seeds 0-3 fused 0.052 / 0.023 / 0.068 / 0.041 m at 0.02, 0.029 / 0.045 / 0.032 /
    # 0.023 m at 0; the office never reaches the threshold: the same to the digit).
    follow_guess_sigma: AutoOrNonNegative = Field(
        "auto",
        description="keep the guess along directions whose increment sigma exceeds this, "
        "m and rad alike (0: never); 'auto': 0 where the filter holds the wheel "
        "calibration in its state (slam.wheel_calibration_model 'state'), else 0.02",
    )

    # 2 halves the covariance's line fits (the scan matcher 7.6 -> 6.9 ms per scan, office
    # 60 s) at no measured cost: ATE with 1 / 2, whole office route seeds 0-2: 1.31 / 1.48,
    # 0.98 / 0.94, 1.01 / 1.11 cm; corridor_loop 90 s seeds 0-1: 4.9 / 3.6, 4.5 / 2.7 cm.
    # 3 broke the corridor's seed 0 (12.6 cm).
    cov_stride: int = Field(
        2, ge=1, description="covariance from every k-th registered point (information x k)"
    )
    min_correspondences: int = Field(30, ge=3, description="fewer: increment not ok")
    # 0.1 (with a halved line floor) centred the pose NEES over the office's first 60 s
    # (mean 3.0 of 3) but not over its whole route (30 runs: mean 7.5, 44 % of steps in the
    # band) and it lost the corridor to the wheels (60 s: 0.13-0.16 m vs 0.10 m): kept at
    # the 1 s summed-error calibration. See README, Consistency.
    cov_scale: float = Field(
        0.3,
        gt=0,
        description="factor on the Hessian covariance given to the filter (errors summed "
        "over 1 s: consecutive increments' errors cancel in part)",
    )
    step_cov_scale: float = Field(
        13.0, gt=0, description="factor for one increment's own error (office NEES 39 / 3)"
    )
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

    # Default measured on the office (scripts/bench/meshing.py): the TSDF meets every
    # surface target in ~15 CPU s on 3.3 M points; Poisson scores a little higher but
    # takes ~9x as long.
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

    seed: int = Field(0, **SEED_RANGE)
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
