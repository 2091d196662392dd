"""Seeded odometry drift for any dataset: a real log with perfect odometry becomes a test.

The dataset's odometry poses are taken as the true motion of the base and corrupted by a
chain of explicit error models, each seeded and applied in order to the path the previous
one left:

* :class:`WheelDrift` — the simulator's wheel-error model
  (:class:`~pcslam.sensors.odometry.WheelOdometry`): wheel radii miscalibrated to give a
  distance scale error and a heading bias per metre, plus slip noise on each wheel
  (what ``pcslam run --corrupt-odometry`` applies, alone);
* :class:`TurnScale` — a scale error of the measured turn of its own, as a gyro's or a
  wrong track width's (the built-in drift's radii scale the turns only as they scale the
  distance);
* :class:`StepNoise` — zero-mean noise on each step whose sigma grows in proportion to
  the step's length and turn (the classic odometry motion model's form), so coarse logs
  drift more per metre than fine ones, unlike the wheels' random walk;
* :class:`SlipBursts` — short episodes where one wheel spins: over a few decimetres of
  travel that wheel over-reports its travel, which adds a jump of heading and a little
  distance, and nothing elsewhere.

The built-in drift's scale and heading bias are exactly what the filter's
wheel-calibration states estimate, so a benchmark also drifts by errors of other shapes:
a turn scale apart from the distance's (a calibration state covers it too, but the
built-in drift never sets it apart), noise per step and slip bursts (no state covers
those).

The frames keep their scans, stamps and ground truth; only ``Frame.odom`` (pose,
covariance, twist) is rewritten. Same dataset + models + seed ⇒ the same drifting
odometry.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Sequence
from typing import Any, Protocol

import numpy as np

from pcslam import DatasetError, SensorError
from pcslam.config import DatasetConfig
from pcslam.datasets.protocol import Dataset, DatasetInfo
from pcslam.geometry.se2 import compose, relative
from pcslam.sensors.odometry import OdometryTrack, WheelOdometry
from pcslam.types import Frame, OdomSample

__all__ = [
    "CorruptedOdometry",
    "DriftModel",
    "SlipBursts",
    "StepNoise",
    "TurnScale",
    "WheelDrift",
    "corrupt_from_config",
    "corrupt_odometry",
    "corrupt_with",
]


class DriftModel(Protocol):
    """One error model of a drift chain.

    ``apply(poses, dt, rng)`` takes the path so far ``(k, 3)`` and the step lengths
    ``(k - 1,)`` s, and returns the corrupted path (same first pose) and the covariance
    ``(k, 3, 3)`` an odometry with this error would report, or None when it reports none.
    ``spec()`` is the model's name and parameters, for the dataset's metadata.
    """

    def apply(
        self, poses: np.ndarray, dt: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray | None]: ...

    def spec(self) -> dict[str, Any]: ...


def _integrate(start: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """The path from ``start`` (3,) through ``steps`` (k, 3), each in the previous pose."""
    poses = np.empty((steps.shape[0] + 1, 3))
    poses[0] = start
    for k, step in enumerate(steps):
        poses[k + 1] = compose(poses[k], step)
    return poses


def _steps(poses: np.ndarray) -> np.ndarray:
    """Each pose seen from the one before: ``(k - 1, 3)``, turns wrapped."""
    return relative(poses[:-1], poses[1:])


def _edit_steps(steps: np.ndarray, extra_travel: np.ndarray, extra_turn: np.ndarray):
    """Steps with ``extra_travel`` (m) along their chords and ``extra_turn`` (rad) added.

    An odometry integrates its travel at its mid-step heading, so an extra turn also turns
    the step's translation by half of itself; the extra travel lies along the chord of the
    true arc (the start heading plus half the true turn). A sideways offset of the true
    step (a corrected log's jitter) is kept, turned with the rest.
    """
    half = 0.5 * steps[:, 2]
    tx = steps[:, 0] + extra_travel * np.cos(half)
    ty = steps[:, 1] + extra_travel * np.sin(half)
    c, s = np.cos(0.5 * extra_turn), np.sin(0.5 * extra_turn)
    return np.column_stack([c * tx - s * ty, s * tx + c * ty, steps[:, 2] + extra_turn])


@dataclasses.dataclass(frozen=True)
class WheelDrift:
    """The wheels' own error (see :func:`corrupt_odometry`): miscalibrated radii and slip.

    The wheel model drives arcs, so it cannot reproduce a sideways step (a corrected log's
    pose jitter). What it contributes is its error on each step: the step it reports
    relative to the step the same, error-free wheels report. That error is applied to the
    path's own step, so zero errors give the path back. The covariance is the wheels'
    slip propagated along the path (what a wheel odometry reports: not its calibration).
    """

    wheels: WheelOdometry
    params: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def from_drift(
        cls,
        *,
        scale_error: float = 0.02,
        heading_bias_deg_per_m: float = 1.0,
        slip_sigma: float = 0.002,
        turn_slip_sigma: float = 0.002,
        track_width: float = 0.5,
        wheel_radius: float = 0.1,
    ) -> WheelDrift:
        """Wheels giving a distance ``scale_error`` and ``heading_bias_deg_per_m`` driving
        straight (:meth:`WheelOdometry.from_drift`), with per-wheel slip."""
        wheels = WheelOdometry.from_drift(
            scale_error=scale_error,
            heading_bias=math.radians(heading_bias_deg_per_m),
            slip_sigma=slip_sigma,
            turn_slip_sigma=turn_slip_sigma,
            wheel_radius=wheel_radius,
            track_width=track_width,
        )
        params = {
            "scale_error": float(scale_error),
            "heading_bias_deg_per_m": float(heading_bias_deg_per_m),
            "slip_sigma": float(slip_sigma),
            "turn_slip_sigma": float(turn_slip_sigma),
            "track_width": float(track_width),
            "wheel_radius": float(wheel_radius),
        }
        return cls(wheels, params)

    def spec(self) -> dict[str, Any]:
        return {"model": "wheels", **self.params}

    def apply(self, poses, dt, rng):
        noisy = self.wheels.simulate(poses, rng, dt=dt)
        exact = WheelOdometry(
            wheel_radius=self.wheels.wheel_radius,
            track_width=self.wheels.track_width,
            ticks_per_rev=self.wheels.ticks_per_rev,
        ).simulate(poses, np.random.default_rng(0), dt=dt)
        err = relative(_steps(exact.poses), _steps(noisy.poses))
        return _integrate(poses[0], compose(_steps(poses), err)), noisy.covariance


@dataclasses.dataclass(frozen=True)
class TurnScale:
    """A scale error of the measured turn: every step reports ``1 + scale_error`` times
    its true turn, as a gyro with a wrong scale factor does (straight driving is exact;
    a full turn in place reports ``360 (1 + scale_error)`` deg). After a
    :class:`WheelDrift` it multiplies the wheels' own turn scale. Deterministic."""

    scale_error: float

    def __post_init__(self) -> None:
        if not -0.5 < self.scale_error < 0.5:
            raise SensorError(f"turn scale: scale_error={self.scale_error} is not plausible.")

    def spec(self) -> dict[str, Any]:
        return {"model": "turn_scale", "scale_error": float(self.scale_error)}

    def apply(self, poses, dt, rng):
        steps = _steps(poses)
        extra = self.scale_error * steps[:, 2]
        return _integrate(poses[0], _edit_steps(steps, np.zeros(len(steps)), extra)), None


@dataclasses.dataclass(frozen=True)
class StepNoise:
    """Zero-mean Gaussian noise on each step, its sigma in proportion to the step.

    The form of the classic odometry motion model (the ``alpha`` parameters of Thrun,
    Burgard & Fox's *Probabilistic Robotics*, here as sigmas linear in the step): a step
    of travel ``d`` (m) and turn ``a`` (rad) gets independent errors along and across its
    start heading of sigma ``trans_per_m d + trans_per_rad |a|`` (m) and of heading of
    sigma ``rot_per_m d + rot_per_rad |a|`` (rad). The sigma (not the variance) grows
    with the step: a step twice as long gets twice the error, so a log that keeps a scan
    every metre drifts more per metre than one that keeps one every 10 cm (the wheels'
    random walk does not depend on how often it is sampled).
    """

    trans_per_m: float = 0.0
    trans_per_rad: float = 0.0
    rot_per_m: float = 0.0
    rot_per_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in ("trans_per_m", "trans_per_rad", "rot_per_m", "rot_per_rad"):
            if not getattr(self, name) >= 0:
                raise SensorError(f"step noise: {name}={getattr(self, name)} must be >= 0.")

    def spec(self) -> dict[str, Any]:
        return {"model": "step_noise", **dataclasses.asdict(self)}

    def sigmas(self, steps: np.ndarray) -> np.ndarray:
        """``(k, 3)``: the sigma along, across and of heading of each step."""
        d = np.hypot(steps[:, 0], steps[:, 1])
        a = np.abs(steps[:, 2])
        trans = self.trans_per_m * d + self.trans_per_rad * a
        return np.column_stack([trans, trans, self.rot_per_m * d + self.rot_per_rad * a])

    def apply(self, poses, dt, rng):
        steps = _steps(poses)
        noise = self.sigmas(steps) * rng.standard_normal(steps.shape)
        return _integrate(poses[0], steps + noise), None


@dataclasses.dataclass(frozen=True)
class SlipBursts:
    """Short bursts of one wheel spinning, at random places along the path.

    Bursts start as a Poisson process in travelled distance (``per_100m`` per 100 m on
    average) and last ``length`` m of travel each; in a burst one wheel, left or right at
    random, reports ``1 + spin`` times its true travel. A burst on a straight path thus
    adds ``spin length / 2`` m of distance and ``spin length / track_width`` rad of
    heading (towards the other wheel); outside the bursts the steps are exact. A step
    partly inside a burst slips for the part inside (so bursts shorter than a coarse
    log's steps still act). Turning in place travels no distance and does not slip.
    """

    per_100m: float = 2.0
    length: float = 0.5
    spin: float = 0.05
    track_width: float = 0.5

    def __post_init__(self) -> None:
        if not (self.per_100m >= 0 and self.length > 0 and self.track_width > 0):
            raise SensorError(
                "slip bursts: per_100m must be >= 0 and length, track_width > 0 "
                f"(got {self.per_100m}, {self.length}, {self.track_width})."
            )
        if not -1.0 < self.spin < 1.0:
            raise SensorError(f"slip bursts: spin={self.spin} is not plausible.")

    def spec(self) -> dict[str, Any]:
        return {"model": "slip_bursts", **dataclasses.asdict(self)}

    def bursts(self, total: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Start distances (m) and slipping wheels (-1 left, +1 right) over ``total`` m."""
        starts: list[float] = []
        if self.per_100m > 0:
            mean_gap = 100.0 / self.per_100m
            s = rng.exponential(mean_gap)
            while s < total:
                starts.append(s)
                s += rng.exponential(mean_gap)
        sides = rng.choice(np.array([-1.0, 1.0]), size=len(starts))
        return np.asarray(starts, dtype=float), sides

    def apply(self, poses, dt, rng):
        steps = _steps(poses)
        travel = np.hypot(steps[:, 0], steps[:, 1])
        s1 = np.cumsum(travel)
        s0 = s1 - travel
        starts, sides = self.bursts(float(s1[-1]) if len(s1) else 0.0, rng)
        extra_travel = np.zeros(len(steps))
        extra_turn = np.zeros(len(steps))
        half_b = 0.5 * self.track_width
        for start, side in zip(starts.tolist(), sides.tolist(), strict=True):
            inside = np.clip(np.minimum(s1, start + self.length) - np.maximum(s0, start), 0, None)
            share = np.divide(inside, travel, out=np.zeros_like(travel), where=travel > 0)
            # The slipping wheel's own true travel over the step: the arc's travel plus or
            # minus half the track times the turn.
            wheel = travel + side * half_b * steps[:, 2]
            excess = self.spin * share * wheel
            extra_travel += 0.5 * excess
            extra_turn += side * excess / self.track_width
        return _integrate(poses[0], _edit_steps(steps, extra_travel, extra_turn)), None


class CorruptedOdometry:
    """A dataset whose frames carry drifting odometry; see :func:`corrupt_with`.

    Attributes not defined here (``reference``, ``skipped``, ``params``, ...) are the
    wrapped dataset's.

    Attributes
    ----------
    dataset : the wrapped dataset.
    models : tuple of DriftModel — the error models, applied in order.
    wheels : WheelOdometry or None — the first :class:`WheelDrift`'s wheels.
    seed : int
    """

    def __init__(self, dataset: Dataset, models: Sequence[DriftModel], seed: int) -> None:
        self.dataset = dataset
        self.models = tuple(models)
        if not self.models:
            raise ValueError("a drift needs at least one error model")
        self.wheels = next((m.wheels for m in self.models if isinstance(m, WheelDrift)), None)
        self.seed = int(seed)
        self._track: OdometryTrack | None = None
        self._stamps: np.ndarray | None = None
        self._source: np.ndarray | None = None
        base = dataset.info
        meta = dict(base.metadata or {})
        specs = [m.spec() for m in self.models]
        # A one-model drift also lists its parameters at the top, as it always has.
        flat = {k: v for k, v in specs[0].items() if k != "model"} if len(specs) == 1 else {}
        meta["corrupt_odometry"] = {**flat, "models": specs, "seed": self.seed}
        self._info = dataclasses.replace(base, metadata=meta)

    def __getattr__(self, name: str) -> Any:
        # Only reached for names this class lacks: the wrapped dataset's extras.
        if name.startswith("_") or name == "dataset":
            raise AttributeError(name)
        return getattr(self.dataset, name)

    def __repr__(self) -> str:
        specs = [m.spec() for m in self.models]
        return f"CorruptedOdometry({self.dataset!r}, {specs}, seed={self.seed})"

    @property
    def info(self) -> DatasetInfo:
        """The wrapped dataset's info; ``metadata["corrupt_odometry"]`` holds the drift."""
        return self._info

    def rngs(self) -> list[np.random.Generator]:
        """One generator per model. The first draws from the seed's own stream, so a
        one-model drift is what it was before chains existed; each later model has its
        own stream, so adding a model changes none of the others' draws."""
        return [
            np.random.default_rng(self.seed if i == 0 else [self.seed, i])
            for i in range(len(self.models))
        ]

    def _build(self) -> None:
        stamps, poses = [], []
        for f in self.dataset.frames():
            stamps.append(f.stamp)
            poses.append(np.asarray(f.odom.pose, dtype=float))
        if not stamps:
            raise DatasetError(f"{self._info.path}: no frames, no odometry to corrupt.")
        self._stamps = np.asarray(stamps, dtype=float)
        self._source = np.asarray(poses, dtype=float).reshape(-1, 3)
        dt = np.diff(self._stamps)
        poses = self._source
        # What an odometry reports as its uncertainty is its wheels' slip; the other
        # errors are the kind it cannot know about. Without wheels it reports none.
        covariance = np.zeros((poses.shape[0], 3, 3))
        for model, rng in zip(self.models, self.rngs(), strict=True):
            poses, cov = model.apply(poses, dt, rng)
            if cov is not None:
                covariance = cov
        steps = _steps(poses)
        twist = np.zeros((poses.shape[0], 2))
        with np.errstate(divide="ignore", invalid="ignore"):
            twist[1:, 0] = np.where(dt > 0, np.hypot(steps[:, 0], steps[:, 1]) / dt, 0.0)
            twist[1:, 0] *= np.sign(steps[:, 0] + (steps[:, 0] == 0))
            twist[1:, 1] = np.where(dt > 0, steps[:, 2] / dt, 0.0)
        ticks = np.zeros((len(poses), 2), dtype=np.int64)  # no encoders behind the chain
        self._track = OdometryTrack(poses=poses, covariance=covariance, twist=twist, ticks=ticks)

    def source_odometry(self) -> tuple[np.ndarray, np.ndarray]:
        """The wrapped dataset's own odometry: stamps ``(k,)`` s, poses ``(k, 3)``."""
        if self._track is None:
            self._build()
        return self._stamps.copy(), self._source.copy()

    def odometry(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The drifting odometry: stamps ``(k,)`` s, poses ``(k, 3)``, covariances
        ``(k, 3, 3)`` (propagated from the slip noise, as the wheels would report)."""
        if self._track is None:
            self._build()
        return self._stamps.copy(), self._track.poses.copy(), self._track.covariance.copy()

    def frames(self) -> Iterator[Frame]:
        """The wrapped dataset's frames with ``odom`` replaced by the drifting odometry.

        Raises
        ------
        DatasetError
            The wrapped dataset yields different frames on a second pass.
        """
        if self._track is None:
            self._build()
        track, stamps = self._track, self._stamps
        k = -1
        for k, f in enumerate(self.dataset.frames()):
            if k >= stamps.size or f.stamp != stamps[k]:
                raise DatasetError(
                    f"{self._info.path}: the dataset yielded different frames on a second "
                    "pass, so its odometry cannot be corrupted consistently."
                )
            odom = OdomSample(
                stamp=f.stamp,
                pose=track.poses[k].copy(),
                covariance=track.covariance[k].copy(),
                twist=track.twist[k].copy(),
                z=f.odom.z,
            )
            yield dataclasses.replace(f, odom=odom)
        if k + 1 != stamps.size:
            raise DatasetError(
                f"{self._info.path}: the dataset yielded {k + 1} frames on a second pass, "
                f"{stamps.size} on the first."
            )

    def __iter__(self) -> Iterator[Frame]:
        return self.frames()


def corrupt_with(dataset: Dataset, models: Sequence[DriftModel], *, seed: int = 0):
    """Wrap a dataset so that its odometry drifts by a chain of seeded error models.

    Parameters
    ----------
    dataset : any :class:`~pcslam.datasets.Dataset`; its odometry poses are the "true"
        motion.
    models : the error models (:class:`WheelDrift`, :class:`TurnScale`,
        :class:`StepNoise`, :class:`SlipBursts`, ...), applied in this order, each to the
        path the previous one left.
    seed : int — seeds every model's noise (each its own stream, see
        :meth:`CorruptedOdometry.rngs`).

    Returns
    -------
    CorruptedOdometry — a dataset; its frames are built lazily (the wrapped dataset is
    read once for its odometry, then again for each :meth:`~CorruptedOdometry.frames`).
    """
    return CorruptedOdometry(dataset, models, seed)


def corrupt_odometry(
    dataset: Dataset,
    *,
    scale_error: float = 0.02,
    heading_bias_deg_per_m: float = 1.0,
    slip_sigma: float = 0.002,
    turn_slip_sigma: float = 0.002,
    seed: int = 0,
    track_width: float = 0.5,
    wheel_radius: float = 0.1,
) -> CorruptedOdometry:
    """Wrap a dataset so that its odometry drifts by the wheels' model alone
    (:class:`WheelDrift`): the built-in drift of ``--corrupt-odometry``.

    Wheel odometry with miscalibrated radii (:meth:`WheelOdometry.from_drift`) and
    per-wheel slip is simulated along the dataset's odometry poses.

    Parameters
    ----------
    dataset : any :class:`~pcslam.datasets.Dataset`.
    scale_error : float — reported distance / true distance - 1 (0.02: 2 % too long).
    heading_bias_deg_per_m : float, deg/m — heading drift per metre driven straight.
    slip_sigma : float, m / sqrt(m) — per-wheel slip per distance.
    turn_slip_sigma : float, m / sqrt(rad) — per-wheel slip per angle turned.
    seed : int — seed of the slip noise.
    track_width, wheel_radius : float, m — the nominal base the model drives (the heading
        noise of the slip scales with ``1 / track_width``).

    Returns
    -------
    CorruptedOdometry — as :func:`corrupt_with`.
    """
    wheels = WheelDrift.from_drift(
        scale_error=scale_error,
        heading_bias_deg_per_m=heading_bias_deg_per_m,
        slip_sigma=slip_sigma,
        turn_slip_sigma=turn_slip_sigma,
        track_width=track_width,
        wheel_radius=wheel_radius,
    )
    return corrupt_with(dataset, [wheels], seed=seed)


def corrupt_from_config(
    dataset: Dataset, cfg: DatasetConfig, *, seed: int | None = None
) -> CorruptedOdometry:
    """:func:`corrupt_odometry` with the config's ``dataset.corrupt`` section.

    ``seed`` (the run's) is used when ``dataset.corrupt.seed`` is None; 0 without either.
    """
    c = cfg.corrupt
    s = c.seed if c.seed is not None else (seed if seed is not None else 0)
    return corrupt_odometry(
        dataset,
        scale_error=c.scale_error,
        heading_bias_deg_per_m=c.heading_bias_deg_per_m,
        slip_sigma=c.slip_sigma,
        turn_slip_sigma=c.turn_slip_sigma,
        seed=s,
    )
