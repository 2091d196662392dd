"""A 2D scanning laser (defaults: Hokuyo UTM-30LX) cast against a world mesh.

The scanner spins at ``rate_hz``; a full turn takes ``scan_time``, of which the field of
view covers ``fov / 360``. Beam ``i`` therefore fires at ``stamp + i * time_increment``
from wherever the robot is at that instant, which is what makes real scans skewed
while driving.
"""

from __future__ import annotations

import math

import numpy as np

from pcslam import SensorError
from pcslam.config import LaserConfig
from pcslam.geometry.se3 import matrix_from_xyz_rpy
from pcslam.types import Scan
from pcslam.worlds.raycast import RayCaster

#: The range step a simulated scanner reports in, m: Hokuyo's and SICK's scanners send
#: whole millimetres. Noisy ranges carried at float32's full precision are also noise in
#: their low bits, which no compression takes out of a recorded bag (a fifth larger).
RANGE_STEP = 0.001


def _f32(x: float) -> float:
    # LaserScan stores these fields as float32; holding the float32 value from the start
    # makes a recorded scan read back bit-identical.
    return float(np.float32(x))


class Laser2D:
    """A planar scanning laser mounted on the robot base.

    Parameters
    ----------
    frame_id : str — name of the sensor frame.
    base_T_sensor : (4, 4) float — mounting pose of the sensor in the base frame.
    fov : float, rad — field of view, centred on the sensor's +x axis.
    resolution : float, rad — angle between beams.
    range_min, range_max : float, m.
    rate_hz : float — sweeps per second.
    noise_sigma : float, m — range noise standard deviation at 0 m.
    noise_sigma_per_m : float — added standard deviation per metre of range.
    dropout_prob : float — chance that a beam returns nothing (``+inf``).
    """

    def __init__(
        self,
        *,
        frame_id: str = "laser",
        base_T_sensor: np.ndarray | None = None,
        fov: float = math.radians(270.0),
        resolution: float = math.radians(0.25),
        range_min: float = 0.1,
        range_max: float = 30.0,
        rate_hz: float = 40.0,
        noise_sigma: float = 0.01,
        noise_sigma_per_m: float = 0.0005,
        dropout_prob: float = 0.002,
    ) -> None:
        if not (0 < fov <= 2 * math.pi) or resolution <= 0 or rate_hz <= 0:
            raise SensorError(
                f"laser {frame_id}: need 0 < fov <= 360 deg, resolution > 0 and rate > 0 "
                f"(got fov={math.degrees(fov):.3g} deg, resolution="
                f"{math.degrees(resolution):.3g} deg, rate={rate_hz:.3g} Hz)."
            )
        if not 0 <= range_min < range_max:
            raise SensorError(
                f"laser {frame_id}: need 0 <= range_min < range_max "
                f"(got {range_min} and {range_max})."
            )
        self.frame_id = frame_id
        self.base_T_sensor = np.eye(4) if base_T_sensor is None else np.asarray(base_T_sensor)
        self.n_beams = int(math.floor(fov / resolution + 1e-9)) + 1
        self.angle_increment = _f32(resolution)
        self.angle_min = _f32(-0.5 * (self.n_beams - 1) * resolution)
        self.scan_time = _f32(1.0 / rate_hz)
        self.time_increment = _f32(resolution / (2 * math.pi) / rate_hz)
        self.range_min = _f32(range_min)
        self.range_max = _f32(range_max)
        self.noise_sigma = float(noise_sigma)
        self.noise_sigma_per_m = float(noise_sigma_per_m)
        self.dropout_prob = float(dropout_prob)

    @classmethod
    def from_config(cls, cfg: LaserConfig) -> Laser2D:
        return cls(
            frame_id=cfg.frame_id,
            base_T_sensor=matrix_from_xyz_rpy(cfg.xyz, np.radians(cfg.rpy_deg)),
            fov=math.radians(cfg.fov_deg),
            resolution=math.radians(cfg.resolution_deg),
            range_min=cfg.range_min,
            range_max=cfg.range_max,
            rate_hz=cfg.rate_hz,
            noise_sigma=cfg.noise_sigma,
            noise_sigma_per_m=cfg.noise_sigma_per_m,
            dropout_prob=cfg.dropout_prob,
        )

    @property
    def angles(self) -> np.ndarray:
        """(n,) float, rad — beam bearings in the sensor frame."""
        return self.angle_min + self.angle_increment * np.arange(self.n_beams)

    @property
    def beam_offsets(self) -> np.ndarray:
        """(n,) float, s — firing time of each beam after the scan stamp."""
        return self.time_increment * np.arange(self.n_beams)

    def rays(self, base_poses: np.ndarray, base_z: np.ndarray | float = 0.0) -> np.ndarray:
        """World-frame rays of each beam, the base at a planar pose per beam.

        Parameters
        ----------
        base_poses : (k, n, 3) float — base pose ``(x, y, theta)`` at each beam's time.
        base_z : float or (k,) float, m — base height (floor contact) per sweep.

        Returns
        -------
        (k, n, 6) float32 — origin and unit direction per beam, as Open3D takes rays.
        """
        base_poses = np.asarray(base_poses, dtype=float)
        rot, trans = self.base_T_sensor[:3, :3], self.base_T_sensor[:3, 3]
        a = self.angles
        d_base = np.column_stack([np.cos(a), np.sin(a), np.zeros_like(a)]) @ rot.T  # (n, 3)
        # Open3D casts float32 rays, so the rays are built in float32 from the start
        # (float64 trigonometry per beam would cost more than the ray casting saves).
        f32 = np.float32
        th = base_poses[..., 2].astype(f32)
        c, s = np.cos(th), np.sin(th)
        d = d_base.astype(f32)
        out = np.empty(base_poses.shape[:-1] + (6,), dtype=f32)
        out[..., 0] = base_poses[..., 0] + (c * f32(trans[0]) - s * f32(trans[1]))
        out[..., 1] = base_poses[..., 1] + (s * f32(trans[0]) + c * f32(trans[1]))
        out[..., 2] = np.asarray(base_z, dtype=float).reshape(-1, 1) + trans[2]
        out[..., 3] = c * d[:, 0] - s * d[:, 1]
        out[..., 4] = s * d[:, 0] + c * d[:, 1]
        out[..., 5] = d[:, 2]
        return out

    def measure(
        self,
        caster: RayCaster,
        base_poses: np.ndarray,
        base_z: np.ndarray | float = 0.0,
        rng: np.random.Generator | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Simulate the ranges of one or more sweeps.

        Parameters
        ----------
        caster : RayCaster on the world mesh.
        base_poses : (k, n, 3) float — base pose at each beam's firing time.
        base_z : float or (k,) float, m.
        rng : numpy Generator for noise and dropouts; ``None`` gives noiseless ranges.

        Returns
        -------
        ranges : (k, n) float32, m — as a LaserScan carries them (``+inf`` no return,
            ``-inf`` closer than ``range_min``).
        true_ranges : (k, n) float64, m — noiseless distance to the first hit (``inf``
            for a miss), before range limits.
        """
        base_poses = np.asarray(base_poses, dtype=float)
        if base_poses.ndim == 2:
            base_poses = base_poses[None]
        t = caster.cast_rays(self.rays(base_poses, base_z).reshape(-1, 6))
        t = t.reshape(base_poses.shape[:2]).astype(np.float64)
        r = t.copy()
        if rng is not None:
            hit = np.isfinite(r)
            sigma = self.noise_sigma + self.noise_sigma_per_m * np.where(hit, r, 0.0)
            r = r + sigma * rng.standard_normal(r.shape, dtype=np.float32)
            # What the scanner reports: whole range steps (below the noise by far).
            r = np.round(r / RANGE_STEP) * RANGE_STEP
            if self.dropout_prob > 0:
                r[rng.random(r.shape) < self.dropout_prob] = np.inf
        r[r > self.range_max] = np.inf
        r[r < self.range_min] = -np.inf
        return r.astype(np.float32), t

    def make_scan(self, stamp: float, ranges: np.ndarray) -> Scan:
        """Wrap one sweep's ranges in a :class:`~pcslam.types.Scan`."""
        return Scan(
            stamp=stamp,
            ranges=np.asarray(ranges, dtype=np.float32),
            angle_min=self.angle_min,
            angle_increment=self.angle_increment,
            time_increment=self.time_increment,
            scan_time=self.scan_time,
            range_min=self.range_min,
            range_max=self.range_max,
            frame_id=self.frame_id,
        )
