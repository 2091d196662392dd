"""Seeded odometry drift for any dataset: a real log with perfect odometry becomes a test.

The dataset's odometry poses are taken as the true motion of the base and driven through
the simulator's wheel-error model (:class:`~pcslam.sensors.odometry.WheelOdometry`): wheel
radii miscalibrated to give a distance scale error and a heading bias per metre, plus slip
noise on each wheel. The frames keep their scans, stamps and ground truth; only
``Frame.odom`` (pose, covariance, twist) is rewritten. Same dataset + parameters + seed ⇒
the same drifting odometry.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from typing import Any

import numpy as np

from pcslam import DatasetError
from pcslam.config import DatasetConfig
from pcslam.datasets.protocol import Dataset, DatasetInfo
from pcslam.geometry.se2 import compose, relative
from pcslam.sensors.odometry import OdometryTrack, WheelOdometry
from pcslam.types import Frame, OdomSample

__all__ = ["CorruptedOdometry", "corrupt_from_config", "corrupt_odometry"]


class CorruptedOdometry:
    """A dataset whose frames carry drifting odometry; see :func:`corrupt_odometry`.

    Attributes not defined here (``reference``, ``skipped``, ``params``, ...) are the
    wrapped dataset's.

    Attributes
    ----------
    dataset : the wrapped dataset.
    wheels : WheelOdometry — the error model that makes the drift.
    seed : int
    """

    def __init__(self, dataset: Dataset, wheels: WheelOdometry, seed: int, spec: dict) -> None:
        self.dataset = dataset
        self.wheels = wheels
        self.seed = int(seed)
        self._spec = dict(spec)
        self._track: OdometryTrack | None = None
        self._stamps: np.ndarray | None = None
        self._source: np.ndarray | None = None
        base = dataset.info
        meta = dict(base.metadata or {})
        meta["corrupt_odometry"] = {**self._spec, "seed": self.seed}
        self._info = dataclasses.replace(base, metadata=meta)

    def __getattr__(self, name: str) -> Any:
        # Only reached for names this class lacks: the wrapped dataset's extras.
        if name.startswith("_") or name == "dataset":
            raise AttributeError(name)
        return getattr(self.dataset, name)

    def __repr__(self) -> str:
        return f"CorruptedOdometry({self.dataset!r}, {self._spec}, seed={self.seed})"

    @property
    def info(self) -> DatasetInfo:
        """The wrapped dataset's info; ``metadata["corrupt_odometry"]`` holds the drift."""
        return self._info

    def _build(self) -> None:
        stamps, poses = [], []
        for f in self.dataset.frames():
            stamps.append(f.stamp)
            poses.append(np.asarray(f.odom.pose, dtype=float))
        if not stamps:
            raise DatasetError(f"{self._info.path}: no frames, no odometry to corrupt.")
        self._stamps = np.asarray(stamps, dtype=float)
        self._source = np.asarray(poses, dtype=float).reshape(-1, 3)
        rng = np.random.default_rng(self.seed)
        dt = np.diff(self._stamps)
        noisy = self.wheels.simulate(self._source, rng, dt=dt)
        # The wheel model drives arcs, so it cannot reproduce a sideways step (a corrected
        # log's pose jitter). What it contributes is its error on each step: the step it
        # reports relative to the step the same, error-free wheels report. That error is
        # applied to the dataset's own step, so zero errors give the odometry back.
        exact = WheelOdometry(
            wheel_radius=self.wheels.wheel_radius,
            track_width=self.wheels.track_width,
            ticks_per_rev=self.wheels.ticks_per_rev,
        ).simulate(self._source, np.random.default_rng(0), dt=dt)
        err = relative(
            relative(exact.poses[:-1], exact.poses[1:]),
            relative(noisy.poses[:-1], noisy.poses[1:]),
        )
        steps = compose(relative(self._source[:-1], self._source[1:]), err)
        poses = np.empty_like(self._source)
        poses[0] = self._source[0]
        for k, step in enumerate(steps):
            poses[k + 1] = compose(poses[k], step)
        twist = np.zeros((poses.shape[0], 2))
        with np.errstate(divide="ignore", invalid="ignore"):
            twist[1:, 0] = np.where(dt > 0, np.hypot(steps[:, 0], steps[:, 1]) / dt, 0.0)
            twist[1:, 0] *= np.sign(steps[:, 0] + (steps[:, 0] == 0))
            twist[1:, 1] = np.where(dt > 0, steps[:, 2] / dt, 0.0)
        self._track = OdometryTrack(
            poses=poses, covariance=noisy.covariance, twist=twist, ticks=noisy.ticks
        )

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
    """Wrap a dataset so that its odometry drifts by a known, seeded model.

    The dataset's odometry poses are the "true" motion; wheel odometry with miscalibrated
    radii (:meth:`WheelOdometry.from_drift`) and per-wheel slip is simulated along it.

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
    CorruptedOdometry — a dataset; its frames are built lazily (the wrapped dataset is
    read once for its odometry, then again for each :meth:`~CorruptedOdometry.frames`).
    """
    wheels = WheelOdometry.from_drift(
        scale_error=scale_error,
        heading_bias=math.radians(heading_bias_deg_per_m),
        slip_sigma=slip_sigma,
        turn_slip_sigma=turn_slip_sigma,
        wheel_radius=wheel_radius,
        track_width=track_width,
    )
    spec = {
        "scale_error": float(scale_error),
        "heading_bias_deg_per_m": float(heading_bias_deg_per_m),
        "slip_sigma": float(slip_sigma),
        "turn_slip_sigma": float(turn_slip_sigma),
        "track_width": float(track_width),
        "wheel_radius": float(wheel_radius),
    }
    return CorruptedOdometry(dataset, wheels, seed, spec)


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
