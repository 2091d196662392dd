"""Laser and odometry models against geometry and their own error models."""

import math

import numpy as np
import pytest
import trimesh
from helpers import ROOM, box_room_mesh

from pcslam import SensorError
from pcslam.config import LasersConfig
from pcslam.geometry.se2 import arc as arc_step
from pcslam.sensors.laser2d import Laser2D
from pcslam.sensors.odometry import WheelOdometry
from pcslam.simulate.robot import Trajectory
from pcslam.worlds.raycast import RayCaster


def noiseless(cfg):
    laser = Laser2D.from_config(cfg)
    laser.noise_sigma = laser.noise_sigma_per_m = laser.dropout_prob = 0.0
    return laser


def analytic_box_ranges(origins, dirs, size=ROOM):
    """Distance from points inside the room to its walls, floor and ceiling along dirs."""
    hx, hy, hz = size[0] / 2, size[1] / 2, size[2]
    lo = np.array([-hx, -hy, 0.0])
    hi = np.array([hx, hy, hz])
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = (hi - origins) / dirs
        t_lo = (lo - origins) / dirs
    t = np.where(dirs > 0, t_hi, np.where(dirs < 0, t_lo, np.inf))
    return t.min(axis=-1)


@pytest.mark.parametrize("which", ["horizontal", "vertical"])
def test_noiseless_ranges_equal_analytic_box(which):
    laser = noiseless(getattr(LasersConfig(), which))
    caster = RayCaster.from_mesh(box_room_mesh())
    poses = np.array([[0.0, 0.0, 0.0], [1.3, -0.7, 0.4], [-3.2, 2.0, -2.9], [4.0, -2.0, 3.1]])
    base = np.repeat(poses[:, None, :], laser.n_beams, axis=1)
    ranges, _ = laser.measure(caster, base, 0.0, rng=None)
    rays = laser.rays(base, 0.0).astype(float)
    expected = analytic_box_ranges(rays[..., :3], rays[..., 3:])
    assert laser.n_beams == 1081
    ok = expected >= laser.range_min
    assert np.abs(ranges[ok] - expected[ok]).max() < 1e-4
    if which == "vertical":
        # the vertical scanner sees ceiling and floor, not only walls
        pts = rays[..., :3] + ranges[..., None] * rays[..., 3:]
        assert np.any(np.abs(pts[..., 2] - ROOM[2]) < 1e-3)
        assert np.any(np.abs(pts[..., 2]) < 1e-3)


def test_every_noiseless_hit_lies_on_the_mesh():
    room = box_room_mesh((16.0, 12.0, 3.0))
    pillar = trimesh.creation.cylinder(radius=0.3, height=3.0, sections=32)
    pillar.apply_translation((2.0, 1.0, 1.5))
    crate = trimesh.creation.box((1.0, 0.6, 0.8))
    crate.apply_transform(trimesh.transformations.rotation_matrix(0.5, (0, 0, 1)))
    crate.apply_translation((-2.0, 2.5, 0.4))
    mesh = trimesh.util.concatenate([room, pillar, crate])
    caster = RayCaster.from_mesh(mesh)
    rng = np.random.default_rng(4)
    for cfg in LasersConfig().horizontal, LasersConfig().vertical:
        laser = noiseless(cfg)
        poses = np.column_stack(
            [rng.uniform(-6, 6, 5), rng.uniform(-4, 0, 5), rng.uniform(-3, 3, 5)]
        )
        base = np.repeat(poses[:, None, :], laser.n_beams, axis=1)
        rays = laser.rays(base, 0.0).reshape(-1, 6).astype(np.float64)
        t, _, face = caster.cast(rays[:, :3], rays[:, 3:])
        hit = np.isfinite(t)
        assert hit.mean() > 0.99
        pts = rays[hit, :3] + t[hit, None] * rays[hit, 3:]
        tri = mesh.triangles[face[hit]]
        normal = mesh.face_normals[face[hit]]
        plane_dist = np.abs(np.einsum("ij,ij->i", pts - tri[:, 0], normal))
        assert plane_dist.max() < 1e-5
        bary = trimesh.triangles.points_to_barycentric(tri, pts)
        assert bary.min() > -1e-4  # inside the triangle it names


def test_range_limits_dropouts_and_noise_statistics():
    cfg = LasersConfig().horizontal
    laser = Laser2D.from_config(cfg)
    # A far room: walls 40 m away are beyond the 30 m range -> +inf; a near wall at
    # 5 cm is closer than range_min -> -inf.
    caster = RayCaster.from_mesh(box_room_mesh((80.0, 80.0, 3.0)))
    base = np.zeros((1, laser.n_beams, 3))
    r, t = laser.measure(caster, base, 0.0, rng=np.random.default_rng(0))
    assert r.dtype == np.float32
    assert np.all(np.isposinf(r))
    near = RayCaster.from_mesh(box_room_mesh((0.6, 8.0, 3.0)))  # walls at x = +-0.3 m
    base = np.zeros((1, laser.n_beams, 3))  # sensor 0.25 m ahead: 5 cm from the +x wall
    r, _ = laser.measure(near, base, 0.0, rng=None)
    assert np.isneginf(r[0, laser.n_beams // 2])

    # Noise: many sweeps at a known range; std grows with range as configured.
    caster = RayCaster.from_mesh(box_room_mesh())
    k = 400
    base = np.zeros((k, laser.n_beams, 3))
    r, t = laser.measure(caster, base, 0.0, rng=np.random.default_rng(1))
    beam = laser.n_beams // 2  # straight ahead: wall at 5 - 0.25 m
    finite = np.isfinite(r[:, beam])
    err = r[finite, beam] - t[finite, beam]
    sigma = cfg.noise_sigma + cfg.noise_sigma_per_m * t[0, beam]
    assert abs(err.mean()) < 4 * sigma / math.sqrt(finite.sum())
    assert abs(err.std() / sigma - 1) < 0.15
    drop = np.isposinf(r).mean()
    n = r.size
    assert abs(drop - cfg.dropout_prob) < 5 * math.sqrt(cfg.dropout_prob / n) + 1e-4


def test_per_beam_time_stamps_follow_the_moving_robot():
    laser = noiseless(LasersConfig().horizontal)
    caster = RayCaster.from_mesh(box_room_mesh())
    dt = 0.025
    # Driving while turning fast: the sweep is visibly skewed.
    start = np.zeros(3)
    traj = Trajectory(
        dt=dt,
        poses=np.vstack([start, arc_step(start, 0.5, 1.0, dt)]),
        controls=np.array([[0.5, 1.0]]),
    )
    moving = traj.sweep_poses(np.array([0]), laser.beam_offsets)
    r, _ = laser.measure(caster, moving, 0.0, rng=None)
    rays = laser.rays(moving, 0.0).astype(float)
    assert np.abs(r - analytic_box_ranges(rays[..., :3], rays[..., 3:])).max() < 1e-4
    # poses_at agrees with the sweep fast path
    exact = traj.poses_at(laser.beam_offsets)
    assert np.allclose(exact, moving[0], atol=1e-12)
    still = np.repeat(traj.poses[:1, None, :], laser.n_beams, axis=1)
    r_still, _ = laser.measure(caster, still, 0.0, rng=None)
    assert np.abs(r - r_still).max() > 5e-3  # the skew a static model would miss
    assert laser.beam_offsets[-1] == pytest.approx(0.75 * dt, rel=1e-3)  # 270 of 360 deg


def test_bad_laser_parameters_raise():
    with pytest.raises(SensorError, match="range_min < range_max"):
        Laser2D(range_min=5.0, range_max=1.0)
    with pytest.raises(SensorError, match="fov"):
        Laser2D(fov=0.0)


def straight(n=400, length=10.0):
    poses = np.zeros((n + 1, 3))
    poses[:, 0] = np.linspace(0, length, n + 1)
    return poses


def test_odometry_error_statistics_match_the_model():
    odo = WheelOdometry(
        left_radius_error=0.004,
        right_radius_error=0.006,
        track_error=0.01,
        slip_sigma=0.004,
        turn_slip_sigma=0.003,
    )
    b, r, n_runs, length = odo.track_width, odo.wheel_radius, 400, 10.0
    truth = straight(400, length)
    heading, dist, y, rep_var_th, rep_var_y = [], [], [], [], []
    for seed in range(n_runs):
        tr = odo.simulate(truth, np.random.default_rng(seed))
        heading.append(tr.poses[-1, 2])
        y.append(tr.poses[-1, 1])
        dist.append(tr.ticks[-1].mean() * 2 * np.pi * r / odo.ticks_per_rev)
        rep_var_th.append(tr.covariance[-1, 2, 2])
        rep_var_y.append(tr.covariance[-1, 1, 1])
    heading, dist, y = map(np.asarray, (heading, dist, y))
    inv_l, inv_r = 1 / (1 + odo.left_radius_error), 1 / (1 + odo.right_radius_error)
    k2l = odo.slip_sigma**2 * length
    # systematic part: the means
    mean_th = length * (inv_r - inv_l) / b
    mean_d = length * (inv_r + inv_l) / 2
    var_th = k2l * (inv_r**2 + inv_l**2) / b**2
    var_d = k2l * (inv_r**2 + inv_l**2) / 4
    se = lambda var: 4 * math.sqrt(var / n_runs)  # noqa: E731
    assert abs(heading.mean() - mean_th) < se(var_th)
    assert abs(dist.mean() - mean_d) < se(var_d) + 1e-4  # + encoder quantisation
    # non-systematic part: the spreads (sampling error of a variance ~ sqrt(2/n) = 7 %)
    assert abs(heading.var() / var_th - 1) < 0.25
    assert abs(dist.var() / var_d - 1) < 0.25
    # the reported covariance is consistent with the spread it reports
    assert abs(np.mean(rep_var_th) / heading.var() - 1) < 0.25
    assert abs(np.mean(rep_var_y) / y.var() - 1) < 0.3


def test_odometry_track_width_error_scales_turns():
    odo = WheelOdometry(track_error=0.02, left_radius_error=0.01, right_radius_error=0.01)
    n = 400
    truth = np.zeros((n + 1, 3))
    truth[:, 2] = np.unwrap(np.linspace(0, 2 * np.pi, n + 1))
    truth[:, 2] = np.angle(np.exp(1j * truth[:, 2]))
    tr = odo.simulate(truth, np.random.default_rng(0))
    turned = np.sum(np.angle(np.exp(1j * np.diff(tr.poses[:, 2]))))
    expected = 2 * np.pi * (1 + odo.track_error) / (1 + odo.left_radius_error)
    assert turned == pytest.approx(expected, abs=2e-4)
    assert abs(turned - 2 * np.pi) > 0.05  # the systematic error is visible


def test_default_odometry_drift_is_indoor_realistic():
    from pcslam.config import RobotConfig, WheelOdometryConfig

    odo = WheelOdometry.from_config(RobotConfig(), WheelOdometryConfig())
    truth = straight(800, 20.0)
    errs = []
    for seed in range(40):
        tr = odo.simulate(truth, np.random.default_rng(seed))
        errs.append(np.hypot(*(tr.poses[-1, :2] - truth[-1, :2])))
    rel = np.mean(errs) / 20.0
    assert 0.003 < rel < 0.03  # ~1-2 % of distance
