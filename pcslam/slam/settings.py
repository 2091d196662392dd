"""What a run's SLAM settings come to: the ``auto`` values of ``slam.step_period``,
``slam.alpha_trans`` and ``slam.workers``, the wheel calibration's mode, and the
horizontal laser's planar mount."""

from __future__ import annotations

import math

import numpy as np

from pcslam import PcslamError
from pcslam.config import PcslamConfig, SlamConfig


def mount_2d(base_T_sensor: np.ndarray, frame_id: str = "laser") -> np.ndarray:
    """Planar mount ``(x, y, yaw)`` of a level 2D laser from its 4x4 extrinsic."""
    m = np.asarray(base_T_sensor, dtype=float)
    if abs(m[2, 2]) < 0.999 or m[2, 2] < 0:
        raise PcslamError(
            f"laser {frame_id} is not mounted level (its scan plane is tilted): the "
            "horizontal scanner must scan the x-y plane of the base."
        )
    return np.array([m[0, 3], m[1, 3], math.atan2(m[1, 0], m[0, 0])])


def horizontal_mount(cfg: PcslamConfig, extrinsics: dict[str, np.ndarray]) -> np.ndarray:
    """Planar mount of the configured horizontal laser; the base origin when the dataset
    gives no extrinsic for it."""
    frame_id = cfg.lasers.horizontal.frame_id
    if frame_id in extrinsics:
        return mount_2d(extrinsics[frame_id], frame_id)
    return np.zeros(3)


#: ``slam.step_period: auto`` with scan matching (s): the registration is what it saves.
AUTO_STEP_PERIOD = 0.1


def step_period(cfg: SlamConfig) -> float:
    """The filter's step period in seconds for ``cfg`` (``slam.step_period``; ``auto``:
    :data:`AUTO_STEP_PERIOD` with scan matching, every frame with the wheels alone, whose
    landmarks-only filter lost 2-7x in accuracy at 0.1 s on the office, README)."""
    if cfg.step_period == "auto":
        return 0.0 if cfg.odometry == "wheels" else AUTO_STEP_PERIOD
    return float(cfg.step_period)


#: ``slam.alpha_trans: auto``: with the wheels' calibration running, and without it.
AUTO_ALPHA_TRANS = (0.004, 0.08)


def calibrates_wheels(cfg: SlamConfig) -> bool:
    """Whether a run of ``cfg`` calibrates its wheels (``slam.wheel_calibration`` with
    fused odometry: the scan matches teach it)."""
    return cfg.wheel_calibration and cfg.odometry == "fused"


def calibration_in_state(cfg: SlamConfig) -> bool:
    """Whether a run of ``cfg`` holds the wheels' calibration in the filter's state
    (:class:`WheelStates`: calibrated, fused with the scan matcher as a pose,
    ``slam.wheel_calibration_model: state``)."""
    state = cfg.wheel_calibration_model == "state"
    return calibrates_wheels(cfg) and cfg.icp_model == "pose" and state


def alpha_trans(cfg: SlamConfig) -> float:
    """The wheels' translation sigma per metre for ``cfg`` (``slam.alpha_trans``;
    ``auto``: :data:`AUTO_ALPHA_TRANS`, the first where the wheel calibration runs,
    fused with ``slam.wheel_calibration``, which takes their scale error out; the second
    where that error is left in the increments, which white noise must then cover)."""
    if cfg.alpha_trans == "auto":
        return AUTO_ALPHA_TRANS[0] if calibrates_wheels(cfg) else AUTO_ALPHA_TRANS[1]
    return float(cfg.alpha_trans)


#: Frames a run needs before ``slam.workers: auto`` starts a worker (its start repays).
AUTO_WORKERS_MIN_FRAMES = 400


def slam_workers(setting: int | str, total: int | None) -> int:
    """The SLAM stage's process count for the ``slam.workers`` setting; ``"auto"``: 2 when
    the run (``total`` frames, when known) has at least :data:`AUTO_WORKERS_MIN_FRAMES`
    and a worker process would run beside this one (:func:`pcslam.parallel.can_spawn`),
    else 1."""
    from pcslam.parallel import wants_worker

    if setting != "auto":
        return int(setting)
    return 2 if wants_worker(setting, total, AUTO_WORKERS_MIN_FRAMES, "slam.workers auto") else 1


def deskew_twist_prior(cfg: SlamConfig) -> np.ndarray | None:
    """The covariance :class:`~pcslam.slam.states.DeskewTwist`'s two states start each
    step with (``slam.deskew_twist_sigma``); None when both sigmas are 0 (no states)."""
    sigma = np.asarray(cfg.deskew_twist_sigma, dtype=float)
    return np.diag(sigma**2) if np.any(sigma) else None
