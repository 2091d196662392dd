"""Feature extraction: RANSAC lines, pillars and planes against analytic geometry."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import trimesh
from helpers import ROOM, box_room_mesh, slam_settings

from pcslam.config import FeatureExtractionConfig, PcslamConfig
from pcslam.ekf import LineModel
from pcslam.features import (
    LineExtractor,
    LineObservation,
    PillarDetector,
    PlaneExtractor,
    fit_line,
    line_covariance,
    segment_planes,
    wall_plane_to_line,
)
from pcslam.features.deskew import (
    beam_times,
    deskew_offset_jacobian,
    deskew_scan,
    line_deskew_jacobian,
)
from pcslam.geometry import wrap_angle
from pcslam.geometry.se2 import arc
from pcslam.sensors.laser2d import Laser2D
from pcslam.simulate.robot import Trajectory
from pcslam.slam import fuse_collinear
from pcslam.types import Scan
from pcslam.worlds.build import concatenate, cylinder
from pcslam.worlds.raycast import RayCaster

CFG = PcslamConfig()
FEAT = FeatureExtractionConfig()
LASER = Laser2D.from_config(CFG.lasers.horizontal)


def _lines(scan, rng, range_sigma=None, max_range=None, **lines):
    """The lines of ``scan`` by the default extraction, or with these
    ``experimental.features.lines`` settings (and its shared ``range_sigma``,
    ``max_range``)."""
    shared = {"range_sigma": range_sigma, "max_range": max_range}
    cfg = FeatureExtractionConfig(lines=lines, **{k: v for k, v in shared.items() if v})
    return LineExtractor(cfg).extract(scan, rng)


def _planes(points, **settings):
    """:func:`segment_planes` with the tests' RANSAC (more iterations than a run's window
    gets) and these settings."""
    return segment_planes(
        points, **{"max_planes": 6, "iterations": 1000, "level_tol_deg": 5.0, **settings}
    )


HX, HY = ROOM[0] / 2, ROOM[1] / 2
#: The box room's walls as world lines n . p = d.
WALLS = {
    "east": ((1.0, 0.0), HX),
    "west": ((-1.0, 0.0), HX),
    "north": ((0.0, 1.0), HY),
    "south": ((0.0, -1.0), HY),
}
POSES = [
    np.array([0.0, 0.0, 0.0]),
    np.array([1.0, -0.5, 0.3]),
    np.array([-3.0, 1.5, -2.0]),
    np.array([3.5, -2.0, 2.6]),
]


@pytest.fixture(scope="module")
def room_caster() -> RayCaster:
    return RayCaster.from_mesh(box_room_mesh())


def simulate(caster: RayCaster, pose: np.ndarray, k: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """``k`` scans from a standing base pose: noisy ranges (k, n) and noiseless ones."""
    return LASER.measure(caster, np.broadcast_to(pose, (k, LASER.n_beams, 3)), 0.0, rng)


def sensor_pose(base: np.ndarray) -> np.ndarray:
    """(x, y, theta) of the horizontal laser in the world for a base pose."""
    tx, ty = LASER.base_T_sensor[:2, 3]
    c, s = math.cos(base[2]), math.sin(base[2])
    yaw = base[2] + math.atan2(LASER.base_T_sensor[1, 0], LASER.base_T_sensor[0, 0])
    return np.array([base[0] + c * tx - s * ty, base[1] + s * tx + c * ty, yaw])


def line_in_sensor(normal, d, sensor) -> tuple[float, float]:
    """(rho, alpha) of the world line ``normal . p = d`` seen from a sensor pose."""
    nw = np.asarray(normal, dtype=float)
    rho = d - nw @ sensor[:2]
    c, s = math.cos(sensor[2]), math.sin(sensor[2])
    ns = np.array([c * nw[0] + s * nw[1], -s * nw[0] + c * nw[1]])
    if rho < 0:
        rho, ns = -rho, -ns
    return float(rho), float(math.atan2(ns[1], ns[0]))


def wall_beams(true_ranges: np.ndarray, sensor: np.ndarray) -> dict[str, int]:
    """Beams of one noiseless sweep ending on each wall (within the line range limit)."""
    a = LASER.angles + sensor[2]
    ok = np.isfinite(true_ranges) & (true_ranges <= FEAT.max_range)
    px = sensor[0] + true_ranges * np.cos(a)
    py = sensor[1] + true_ranges * np.sin(a)
    out = {}
    for name, (n, d) in WALLS.items():
        on = ok & (np.abs(n[0] * px + n[1] * py - d) < 1e-3)
        # Corners belong to both walls; they are a beam or two, far below the consensus.
        out[name] = int(on.sum())
    return out


def make_scan(ranges: np.ndarray, angle_min: float = LASER.angle_min) -> Scan:
    return Scan(
        stamp=0.0,
        ranges=np.asarray(ranges, dtype=np.float32),
        angle_min=angle_min,
        angle_increment=LASER.angle_increment,
        time_increment=0.0,
        scan_time=LASER.scan_time,
        range_min=LASER.range_min,
        range_max=LASER.range_max,
        frame_id="laser_h",
    )


def match(obs, truth: dict[str, tuple[float, float]]) -> tuple[str, float, float]:
    """The true wall nearest an observed line: (name, rho error m, alpha error rad)."""
    best = None
    for name, (rho, alpha) in truth.items():
        err = (obs.rho - rho, float(wrap_angle(obs.alpha - alpha)))
        score = abs(err[0]) + abs(err[1])
        if best is None or score < best[0]:
            best = (score, name, *err)
    return best[1], best[2], best[3]


# ----------------------------------------------------------------------------- lines


def test_ransac_recovers_box_room_walls(room_caster):
    extractor = LineExtractor(FEAT)
    rng = np.random.default_rng(1)
    for pose in POSES:
        ranges, true = simulate(room_caster, pose, 5, rng)
        sensor = sensor_pose(pose)
        truth = {k: line_in_sensor(n, d, sensor) for k, (n, d) in WALLS.items()}
        beams = wall_beams(true[0], sensor)
        must = {k for k, b in beams.items() if b >= 2 * FEAT.lines.consensus}
        may = {k for k, b in beams.items() if b > FEAT.lines.consensus}
        assert must, "the test poses should see walls"
        for i in range(ranges.shape[0]):
            lines = extractor.extract(LASER.make_scan(0.0, ranges[i]), rng)
            names = []
            for obs in lines:
                name, drho, dalpha = match(obs, truth)
                assert abs(drho) < 0.01, (pose, name, drho)
                assert abs(dalpha) < math.radians(0.5), (pose, name, dalpha)
                assert obs.rho >= 0 and -math.pi < obs.alpha <= math.pi
                names.append(name)
            # Each visible wall once, nothing else: a wall seen on both sides of the blind
            # sector comes as two pieces, which the pipeline fuses into one observation.
            fused = [
                match(LineObservation(z[0], z[1], cov, ends, 2), truth)[0]
                for z, cov, ends in fuse_collinear(lines)
            ]
            assert len(fused) == len(set(fused)) == len(set(names)), (pose, names, fused)
            assert must <= set(names) <= may, (pose, names, beams)


def test_line_endpoints_lie_on_the_wall(room_caster):
    pose = POSES[1]
    ranges, _ = simulate(room_caster, pose, 1, np.random.default_rng(2))
    sensor = sensor_pose(pose)
    c, s = math.cos(sensor[2]), math.sin(sensor[2])
    lines = _lines(LASER.make_scan(0.0, ranges[0]), np.random.default_rng(0))
    assert lines
    for obs in lines:
        world = sensor[:2] + obs.endpoints @ np.array([[c, s], [-s, c]])
        # Each end point is on a wall and inside the room (projection of a reading).
        assert np.all(np.abs(world[:, 0]) <= HX + 0.02) and np.all(np.abs(world[:, 1]) <= HY + 0.02)
        nrm = np.array([math.cos(obs.alpha), math.sin(obs.alpha)])
        np.testing.assert_allclose(obs.endpoints @ nrm, obs.rho, atol=1e-9)
        assert obs.length >= FEAT.lines.min_length


def test_line_covariance_matches_empirical_spread(room_caster):
    pose = POSES[1]
    k = 200
    ranges, _ = simulate(room_caster, pose, k, np.random.default_rng(3))
    sensor = sensor_pose(pose)
    truth = {name: line_in_sensor(n, d, sensor) for name, (n, d) in WALLS.items()}
    extractor = LineExtractor(FEAT)
    rng = np.random.default_rng(4)
    seen: dict[str, list] = {}
    for i in range(k):
        for obs in extractor.extract(LASER.make_scan(0.0, ranges[i]), rng):
            seen.setdefault(match(obs, truth)[0], []).append(obs)
    checked = 0
    for name, obs_list in seen.items():
        if len(obs_list) < 0.9 * k:
            continue
        z = np.array([[o.rho, o.alpha] for o in obs_list])
        z[:, 1] = truth[name][1] + wrap_angle(z[:, 1] - truth[name][1])
        emp = np.var(z, axis=0, ddof=1)
        rep = np.mean([np.diag(o.cov) for o in obs_list], axis=0)
        # Sample variances of ~200 draws scatter by ~10 %; 30 % is a real mismatch.
        np.testing.assert_allclose(emp, rep, rtol=0.3, err_msg=name)
        checked += 1
    assert checked >= 2


def test_line_covariance_covers_a_rough_walls_bumps():
    """A wall whose surface wanders by 5 mm with bumps many readings wide (AR(1), 0.95
    from one reading to the next), seen with 1 mm range noise: the bumps do not average
    out over the readings as noise would. The fits' spread over 300 walls against their
    mean covariance: the residuals' chi-square alone covers 2 % of it, with the lag-1
    correlation 35 % (the fit itself takes the slowest bumps out of the residuals).
    Within a factor 4, where it was 50."""
    rng = np.random.default_rng(6)
    theta = np.radians(np.arange(-25.0, 25.0, 0.25))
    n = theta.size
    fits, covs, white = [], [], []
    for _ in range(300):
        bump = np.zeros(n)
        bump[0] = rng.normal(0.0, 0.005)
        for i in range(1, n):
            bump[i] = 0.95 * bump[i - 1] + rng.normal(0.0, 0.005 * math.sqrt(1 - 0.95**2))
        r = (3.0 + bump) / np.cos(theta) + rng.normal(0.0, 0.001, n)
        sig = np.full(n, 0.001)
        rho, alpha = fit_line(r * np.cos(theta), r * np.sin(theta), 1.0 / sig**2)
        fits.append((rho, alpha))
        covs.append(np.diag(line_covariance(r, theta, sig, rho, alpha)))
        # The chi-square inflation alone: readings in a random order have no lag-1 trend.
        order = rng.permutation(n)
        white.append(np.diag(line_covariance(r[order], theta[order], sig, rho, alpha)))
    emp = np.var(np.array(fits), axis=0, ddof=1)
    ratio, alone = np.mean(covs, axis=0) / emp, np.mean(white, axis=0) / emp
    assert np.all((ratio > 0.25) & (ratio < 2.0)), ratio
    assert np.all(alone < 0.05), alone


def test_ray_noise_takes_the_oblique_tilt_out_of_a_line_fit():
    """The wall x = 1 m seen from y = 0.5 m to 4 m (one side, ever more oblique), with
    the scanner's range noise along its rays. Over 3000 scans plain TLS tilts the line by
    about a sixth of its own standard deviation, always the same way, and pulls rho
    towards the sensor; fitted knowing the noise lies along the rays, both stay within
    three standard errors of 0, with the same spread (the covariance still holds)."""
    rng = np.random.default_rng(11)
    phi = np.radians(np.arange(-90.0, 90.0, 0.25))
    phi = phi[(np.tan(phi) > 0.5) & (np.tan(phi) < 4.0)]
    r0 = 1.0 / np.cos(phi)
    sig = 0.01 + 0.0005 * r0
    cov = line_covariance(r0, phi, sig, 1.0, 0.0, inflate=False)
    sd = np.sqrt(np.diag(cov))
    plain, aware = [], []
    for _ in range(3000):
        r = r0 + sig * rng.standard_normal(phi.size)
        x, y, w = r * np.cos(phi), r * np.sin(phi), 1.0 / sig**2
        for out, var in ((plain, None), (aware, sig**2)):
            rho, alpha = fit_line(x, y, w, range_var=var)
            out.append((rho - 1.0, wrap_angle(alpha)))
    for errs, biased in ((np.array(plain), True), (np.array(aware), False)):
        z = errs.mean(axis=0) / (errs.std(axis=0) / math.sqrt(len(errs)))  # standard errors
        assert np.all(z < -4.0) if biased else np.all(np.abs(z) < 3.0), (biased, z)
        np.testing.assert_allclose(errs.var(axis=0) / sd**2, 1.0, atol=0.12)
    assert np.mean(plain, axis=0)[1] / sd[1] < -0.1


def test_line_covariance_is_data_driven():
    sigma_model = (0.01, 0.0005)

    def wall_cov(distance: float, n: int) -> np.ndarray:
        # n readings of the same 2 m of the wall x = distance.
        theta = np.arctan2(np.linspace(-1.0, 1.0, n), distance)
        r = distance / np.cos(theta)
        sig = sigma_model[0] + sigma_model[1] * r
        return line_covariance(r, theta, sig, distance, 0.0, inflate=False)

    near, far = wall_cov(2.0, 200), wall_cov(8.0, 200)
    few, many = wall_cov(4.0, 50), wall_cov(4.0, 400)
    assert near[0, 0] < far[0, 0] and near[1, 1] < far[1, 1]
    assert many[0, 0] < few[0, 0] and many[1, 1] < few[1, 1]
    # More readings of equal noise: variance about inversely proportional to their number.
    assert few[0, 0] / many[0, 0] == pytest.approx(8.0, rel=0.1)
    for cov in (near, far, few, many):
        assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_ransac_is_deterministic_for_a_seed(room_caster):
    ranges, _ = simulate(room_caster, POSES[2], 1, np.random.default_rng(5))
    scan = LASER.make_scan(0.0, ranges[0])
    a = _lines(scan, np.random.default_rng(7))
    b = _lines(scan, np.random.default_rng(7))
    assert len(a) == len(b) > 0
    for x, y in zip(a, b, strict=True):
        assert (x.rho, x.alpha, x.n_points) == (y.rho, y.alpha, y.n_points)
        np.testing.assert_array_equal(x.cov, y.cov)


def test_collinear_walls_split_at_a_door():
    # The wall x = 3 m seen over +-40 deg with a 1 m doorway in it (no echoes there).
    angles = LASER.angles
    r = np.full(angles.shape, np.inf)
    front = np.abs(angles) < math.radians(40)
    r[front] = 3.0 / np.cos(angles[front])
    y = r * np.sin(angles)
    r[np.abs(y - 0.5) < 0.5] = np.inf
    lines = _lines(make_scan(r), np.random.default_rng(0), consensus=40)
    assert len(lines) == 2
    for obs in lines:
        assert obs.rho == pytest.approx(3.0, abs=1e-6)
        assert obs.alpha == pytest.approx(0.0, abs=1e-6)
    ys = sorted(tuple(sorted(o.endpoints[:, 1])) for o in lines)
    assert ys[0][1] <= 0.0 + 1e-2 and ys[1][0] >= 1.0 - 1e-2


def _door_jamb_ranges() -> np.ndarray:
    """Noiseless ranges from the origin: the wall x = 1 m with a doorway for 2 < y < 3,
    the door's far jamb (the wall's 15 cm thick end face, y = 3, 1 <= x <= 1.15) and a
    room's back wall at x = 4 seen through it; nothing elsewhere."""
    a = LASER.angles
    c, s = np.cos(a), np.sin(a)
    r = np.full(a.shape, np.inf)
    fwd = c > 1e-9
    t_wall = np.where(fwd, 1.0 / np.where(fwd, c, 1.0), np.inf)
    y_wall = t_wall * s
    on_wall = fwd & (s > 0) & ((y_wall <= 2.0) | (y_wall >= 3.0)) & (y_wall < 8.0)
    r[on_wall] = t_wall[on_wall]
    door = fwd & (y_wall > 2.0) & (y_wall < 3.0)
    t_jamb = 3.0 / np.where(s > 1e-9, s, 1.0)
    x_jamb = t_jamb * c
    jamb = door & (x_jamb >= 1.0) & (x_jamb <= 1.15)
    r[jamb] = t_jamb[jamb]
    back = door & ~jamb
    r[back] = 4.0 / c[back]
    return r


def test_end_trim_takes_a_door_jambs_face_out_of_the_wall_line():
    """The jamb's first centimetres lie within the tolerance of the wall's line, all
    behind it at the piece's end: fitted with them, the piece beyond the door is biased
    away from the sensor and its errors exceed its covariance; without the readings
    within 5 cm of its ends (``lines.end_trim``) it is unbiased and its covariance holds."""
    rng = np.random.default_rng(11)
    truth = _door_jamb_ranges()
    sigma = FEAT.range_sigma[0] + FEAT.range_sigma[1] * np.nan_to_num(truth, posinf=0.0)
    errors = {0.0: [], 0.05: []}
    for k in range(400):
        scan = make_scan(truth + sigma * rng.standard_normal(truth.shape))
        for trim in errors:
            for obs in _lines(scan, np.random.default_rng(k), consensus=20, end_trim=trim):
                if (
                    abs(obs.alpha) < 0.05
                    and abs(obs.rho - 1.0) < 0.1
                    and obs.endpoints[:, 1].min() > 2.9
                ):
                    z = np.array([obs.rho - 1.0, obs.alpha])
                    errors[trim].append((z[0], z @ np.linalg.solve(obs.cov, z)))
    for trim, rows in errors.items():
        assert len(rows) > 380, trim  # the piece beyond the door, found in nearly every scan
    e0, e5 = np.array(errors[0.0]), np.array(errors[0.05])
    se0 = e0[:, 0].std() / math.sqrt(len(e0))
    se5 = e5[:, 0].std() / math.sqrt(len(e5))
    assert e0[:, 0].mean() > 4.0 * se0  # behind the wall: rho too long
    assert abs(e5[:, 0].mean()) < 3.0 * se5
    assert e0[:, 1].mean() > 1.3 * 2  # NEES of (rho, alpha) over its 2 DoF
    assert 0.75 * 2 < e5[:, 1].mean() < 1.25 * 2


@pytest.mark.parametrize("fill", [np.inf, -np.inf, np.nan, None])
def test_invalid_scans_give_nothing(fill):
    ranges = np.zeros(0) if fill is None else np.full(LASER.n_beams, fill)
    scan = make_scan(ranges)
    assert _lines(scan, np.random.default_rng(0)) == []
    assert PillarDetector(FEAT).detect(scan) == []
    assert LineExtractor(FEAT).extract(scan, np.random.default_rng(0)) == []


def test_lines_ignore_readings_beyond_max_range():
    angles = LASER.angles
    r = np.full(angles.shape, np.inf)
    front = np.abs(angles) < math.radians(30)
    r[front] = 12.0 / np.cos(angles[front])
    assert _lines(make_scan(r), np.random.default_rng(0), max_range=10.0) == []
    assert len(_lines(make_scan(r), np.random.default_rng(0), max_range=20.0)) == 1


def test_unbiased_lines_undo_rhos_pull_towards_the_sensor_on_a_far_wall():
    """2 m of wall 15 m ahead, 5 cm range noise (31 readings): a fitted line pivots about
    its centroid by its own angle error, so its rho is ``rho (1 - var_alpha / 2)`` on
    average, 1.8 mm short here (0.2 of its standard deviation). Over 1000 scans the plain
    fit is short by more than 4 standard errors; ``unbiased`` is within 3 of the wall."""
    rng = np.random.default_rng(12)
    angles = LASER.angles
    wall = np.abs(15.0 * np.tan(angles)) < 1.0
    r0 = np.full(angles.shape, np.inf)
    r0[wall] = 15.0 / np.cos(angles[wall])
    params = dict(tolerance=0.2, consensus=20, min_length=1.5, range_sigma=(0.05, 0.0))
    errs = {False: [], True: []}
    for _ in range(1000):
        r = r0 + 0.05 * rng.standard_normal(r0.size)
        for unbiased in errs:
            lines = _lines(make_scan(r), np.random.default_rng(0), unbiased=unbiased, **params)
            assert len(lines) == 1
            errs[unbiased].append(lines[0].rho - 15.0)
    for unbiased, e in errs.items():
        z = np.mean(e) / (np.std(e) / math.sqrt(len(e)))
        assert (abs(z) < 3.0) if unbiased else (z < -4.0), (unbiased, z, np.mean(e))


def test_a_tolerance_in_sigmas_keeps_a_far_walls_fit_inside_its_covariance():
    """2 m of wall 18 m ahead, the laser's own noise (1.9 cm there). With RANSAC's 3 cm
    tolerance alone the readings kept are those within 1.6 sigma of a noisy hypothesis,
    the refit leans towards it, and over 1000 scans its (rho, alpha) NEES is 1.3 per DoF;
    some scans lose the wall. With the tolerance at 3 sigma where that is wider, every
    scan finds it and the NEES is at most 1 (the fit's chi-square inflation)."""
    rng = np.random.default_rng(3)
    angles = LASER.angles
    wall = np.abs(18.0 * np.tan(angles)) < 1.0
    r0 = np.full(angles.shape, np.inf)
    r0[wall] = 18.0 / np.cos(angles[wall])
    sigma = 0.01 + 0.0005 * np.where(wall, r0, 0.0)
    params = dict(tolerance=0.03, consensus=20, min_length=1.5, range_sigma=(0.01, 0.0005))
    nees = {0.0: [], 3.0: []}
    for _ in range(1000):
        r = r0 + sigma * rng.standard_normal(r0.size)
        for k in nees:
            lines = _lines(make_scan(r), np.random.default_rng(0), tolerance_sigmas=k, **params)
            if len(lines) != 1:
                nees[k].append(np.nan)
                continue
            e = np.array([lines[0].rho - 18.0, math.remainder(lines[0].alpha, 2 * math.pi)])
            nees[k].append(0.5 * e @ np.linalg.solve(lines[0].cov, e))
    plain, wide = np.array(nees[0.0]), np.array(nees[3.0])
    assert np.isnan(plain).mean() > 0.01 and np.nanmean(plain) > 1.2
    assert not np.isnan(wide).any() and 0.8 < wide.mean() < 1.05


# --------------------------------------------------------------------------- deskew


def test_a_wrong_deskew_twist_moves_every_line_as_its_jacobian_says(room_caster):
    """A sweep from a base driving and turning, deskewed with its true twist and with one
    off by ``e``: each wall's line moves by ``line_deskew_jacobian @ e``, the one error
    shared by all of them that ``experimental.slam.deskew.twist_sigma`` models."""
    v, w, dt = 0.6, 0.8, 0.025
    start = np.array([0.4, -0.3, 0.5])
    traj = Trajectory(
        dt=dt, poses=np.vstack([start, arc(start, v, w, dt)]), controls=np.array([[v, w]])
    )
    moving = traj.sweep_poses(np.array([0]), LASER.beam_offsets)
    ranges, _ = LASER.measure(room_caster, moving, 0.0, rng=None)
    scan = dataclasses.replace(
        make_scan(ranges[0]), time_increment=float(LASER.beam_offsets[1] - LASER.beam_offsets[0])
    )
    mount = sensor_pose(np.zeros(3))
    err = np.array([0.05, 0.15])  # m/s, rad/s: the twist used minus the true one
    extractor = LineExtractor(FEAT)
    true = extractor.extract(deskew_scan(scan, v, w, mount), np.random.default_rng(3))
    off = extractor.extract(
        deskew_scan(scan, v + err[0], w + err[1], mount), np.random.default_rng(3)
    )
    model = LineModel(mount)
    moved, rigid = [], []
    for a in true:
        b = min(off, key=lambda o, a=a: abs(o.rho - a.rho) + abs(wrap_angle(o.alpha - a.alpha)))
        got = np.array([b.rho - a.rho, wrap_angle(b.alpha - a.alpha)])
        want = line_deskew_jacobian(a.z, a.endpoints, scan, mount) @ err
        assert abs(got[1] - want[1]) < 0.05 * abs(want[1]) + 5e-5, (a.z, got, want)
        assert abs(got[0] - want[0]) < 0.1 * abs(want[0]) + 5e-5, (a.z, got, want)
        moved.append(want)
        # One rigid offset at the beams' mean time gets the turn, not the shift.
        tau = float(np.mean(beam_times(scan, a.endpoints)))
        rigid.append(model.sensor_jacobian(a.z) @ deskew_offset_jacobian(tau, mount) @ err - got)
    moved, rigid = np.array(moved), np.array(rigid)
    assert len(moved) >= 3
    # The walls late in the sweep turn the most: up to tau_max * 0.15 rad/s = 2.8 mrad.
    assert np.abs(moved[:, 1]).max() > 1.5e-3
    # One rigid offset is off by more than half a millimetre and 0.2 mrad: a line's late
    # beams move more than its early ones.
    assert np.abs(rigid[:, 0]).max() > 5e-4 and np.abs(rigid[:, 1]).max() > 2e-4


@pytest.mark.parametrize("motion", ["sweep", "last"])
def test_a_turn_starting_at_the_stamp_is_deskewed_by_the_sweeps_own_increment(room_caster, motion):
    """The base drives straight, then turns from a scan's stamp (its first beam) on. The
    schedule's ``experimental.slam.deskew.motion: sweep`` deskews that scan with the
    wheel increment to the next frame, which spans the sweep: the walls come out where
    they are (noise-free wheels and ranges). ``last``, the increment that ended at the
    stamp, deskews it as if the base had not turned: each wall turns by its beams' tau *
    w (up to 15 mrad here)."""
    from pcslam.features.deskew import deskew_by_increment
    from pcslam.slam import schedule
    from pcslam.types import Frame, OdomSample

    v, w, dt = 0.6, 0.8, 0.025
    p0 = np.array([0.4, -0.3, 0.5])
    before = arc(p0, -v, 0.0, dt)  # where the base was a frame earlier, driving straight
    controls = np.array([[v, 0.0], [v, w]])
    traj = Trajectory(dt=dt, poses=np.vstack([before, p0, arc(p0, v, w, dt)]), controls=controls)
    ranges, _ = LASER.measure(room_caster, traj.sweep_poses(np.array([1]), LASER.beam_offsets), 0.0)
    scan = dataclasses.replace(
        LASER.make_scan(1.0, ranges[0]),
        time_increment=float(LASER.beam_offsets[1] - LASER.beam_offsets[0]),
    )
    frames = [
        Frame(t, scan if i == 1 else None, None, OdomSample(t, pose))
        for i, (t, pose) in enumerate(zip(1.0 + dt * np.arange(-1, 2), traj.poses, strict=True))
    ]
    st = list(schedule(slam_settings({"experimental.slam.deskew.motion": motion}), frames))[1]
    np.testing.assert_allclose(st.deskew_dt, dt)
    mount = sensor_pose(np.zeros(3))
    lines = LineExtractor(FEAT).extract(
        deskew_by_increment(scan, st.deskew_u, st.deskew_dt, mount), np.random.default_rng(0)
    )
    truth = {k: line_in_sensor(n, d, sensor_pose(p0)) for k, (n, d) in WALLS.items()}
    errors = np.array([match(obs, truth)[1:] for obs in lines])
    assert len(errors) >= 3
    if motion == "sweep":
        assert np.abs(errors[:, 0]).max() < 2e-4 and np.abs(errors[:, 1]).max() < 2e-4
    else:
        assert np.abs(errors[:, 1]).max() > 5e-3


def test_beam_times_follow_the_grid():
    scan = dataclasses.replace(make_scan(np.ones(LASER.n_beams)), time_increment=1e-5)
    n = LASER.n_beams
    bearings = LASER.angle_min + LASER.angle_increment * np.array([0, 10, n - 1])
    # Just outside the field of view on either side: the nearer end beam.
    bearings = np.concatenate([bearings, [LASER.angle_min - 0.01, -LASER.angle_min + 0.01]])
    pts = np.column_stack([np.cos(bearings), np.sin(bearings)]) * 2.0
    np.testing.assert_allclose(beam_times(scan, pts), [0, 1e-4, (n - 1) * 1e-5, 0, (n - 1) * 1e-5])
    assert not beam_times(make_scan(np.ones(n)), pts).any()  # no beam timing: no time


# --------------------------------------------------------------------------- pillars

PILLAR = (2.0, 1.0, 0.25)


def test_pillar_found_at_its_centre():
    mesh = concatenate([box_room_mesh(), cylinder(*PILLAR, 0.0, 3.0, sections=96)])
    caster = RayCaster.from_mesh(mesh)
    detector = PillarDetector(FEAT)
    rng = np.random.default_rng(8)
    for pose in (POSES[0], POSES[1], np.array([-0.5, -2.0, 1.0]), POSES[3]):
        sensor = sensor_pose(pose)
        ranges, _ = simulate(caster, pose, 3, rng)
        c, s = math.cos(sensor[2]), math.sin(sensor[2])
        for i in range(ranges.shape[0]):
            found = detector.detect(LASER.make_scan(0.0, ranges[i]))
            assert len(found) == 1, (pose, found)
            p = found[0]
            xy = sensor[:2] + np.array([[c, -s], [s, c]]) @ p.xy
            assert np.hypot(*(xy - PILLAR[:2])) < 0.02, (pose, xy)
            assert abs(p.radius - PILLAR[2]) < 0.02
            # Range to the centre is known to mm-cm, bearing to a fraction of a degree.
            assert 0 < p.cov[0, 0] < 0.02**2 and 0 < p.cov[1, 1] < math.radians(0.5) ** 2


def test_no_pillar_on_walls_or_box_corners():
    box = trimesh.creation.box((0.6, 0.6, 2.0))
    tf = trimesh.transformations.rotation_matrix(math.pi / 4, [0, 0, 1])
    tf[:3, 3] = [-2.0, -1.0, 1.0]
    box.apply_transform(tf)
    small = trimesh.creation.box((0.4, 0.4, 2.0))
    small.apply_translation([1.5, 1.5, 1.0])
    caster = RayCaster.from_mesh(concatenate([box_room_mesh(), box, small]))
    detector = PillarDetector(FEAT)
    rng = np.random.default_rng(9)
    for pose in POSES + [np.array([-0.5, -2.0, 1.0])]:
        ranges, _ = simulate(caster, pose, 5, rng)
        for i in range(ranges.shape[0]):
            assert detector.detect(LASER.make_scan(0.0, ranges[i])) == [], pose


# ---------------------------------------------------------------------------- planes


def room_window(rng, yaw: float = 0.3, noise: float = 0.005):
    """Points of floor, ceiling and two walls, in a frame turned by ``yaw`` from the room.

    Returns the points (n, 3) and the true planes {kind-or-wall-name: (normal, d)} in that
    frame, normals pointing into the room.
    """
    h = ROOM[2]
    u = rng.uniform(-1, 1, (3000, 2))
    floor = np.c_[3 * u[:, 0], 2 * u[:, 1], np.zeros(3000)]
    ceil = np.c_[3 * u[:, 0], 2 * u[:, 1], np.full(3000, h)]
    v = rng.uniform(0, 1, (1500, 2))
    east = np.c_[np.full(1500, HX), -2 + 4 * v[:, 0], h * v[:, 1]]
    south = np.c_[-3 + 6 * v[:, 0], np.full(1500, -HY), h * v[:, 1]]
    pts = np.vstack([floor, ceil, east, south])
    pts += noise * rng.standard_normal(pts.shape)
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])  # room -> frame
    origin = np.array([0.7, -0.4, 0.0])
    frame_pts = (pts - origin) @ rot  # rot^T (p - origin)
    true_room = {
        "floor": ((0, 0, 1.0), 0.0),
        "ceiling": ((0, 0, -1.0), -h),
        "east": ((-1.0, 0, 0), -HX),
        "south": ((0, 1.0, 0), -HY),
    }
    truth = {}
    for k, (n, d) in true_room.items():
        n = np.asarray(n)
        truth[k] = (rot.T @ n, d - n @ origin)
    return frame_pts, truth


def test_planes_of_an_analytic_room():
    pts, truth = room_window(np.random.default_rng(10))
    planes = _planes(pts, tolerance=0.03, min_points=200, seed=3)
    assert sorted(p.kind for p in planes) == ["ceiling", "floor", "wall", "wall"]
    used = set()
    for p in planes:
        name = min(truth, key=lambda k: np.linalg.norm(p.normal - truth[k][0]))
        n, d = truth[name]
        assert name not in used
        used.add(name)
        assert p.kind == name or (p.kind == "wall" and name in ("east", "south"))
        angle = math.degrees(math.acos(min(1.0, float(p.normal @ n))))
        assert angle < 1.0, (name, angle)
        assert abs(p.d - d) < 0.01, (name, p.d, d)
        assert p.n_points >= 1400
        assert np.all(np.linalg.eigvalsh(p.cov) > 0)
        if p.kind == "wall":
            line = wall_plane_to_line(p)
            rho, alpha = line_in_sensor(n[:2] / np.linalg.norm(n[:2]), d, np.zeros(3))
            assert line.rho == pytest.approx(rho, abs=0.01)
            assert abs(wrap_angle(line.alpha - alpha)) < math.radians(1.0)
            assert np.all(np.linalg.eigvalsh(line.cov) > 0)


def test_planes_deterministic_and_config():
    pts, _ = room_window(np.random.default_rng(11))
    ext = PlaneExtractor(FEAT.planes)
    a = ext.extract(pts, rng=np.random.default_rng(1))
    b = ext.extract(pts, rng=np.random.default_rng(1))
    assert len(a) == len(b) == 4
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.normal, y.normal)
        assert x.d == y.d and x.kind == y.kind
    assert _planes(np.zeros((0, 3)), tolerance=0.03, min_points=10) == []
    assert _planes(np.full((500, 3), np.nan), tolerance=0.03, min_points=10) == []


def test_wall_line_covariance_follows_the_plane():
    # A wall seen through a sparse, noisy window has a larger line covariance.
    rng = np.random.default_rng(12)
    dense, _ = room_window(rng, noise=0.005)
    sparse, _ = room_window(rng, noise=0.02)
    lines = []
    for pts in (dense, sparse):
        walls = [p for p in _planes(pts, tolerance=0.08, min_points=200) if p.kind == "wall"]
        assert walls
        lines.append(min((wall_plane_to_line(p) for p in walls), key=lambda ln: ln.rho))
    assert lines[0].cov[0, 0] < lines[1].cov[0, 0]
    assert lines[0].cov[1, 1] < lines[1].cov[1, 1]
