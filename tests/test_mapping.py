"""The mapping stage: per-beam pose interpolation, the registered cloud, the occupancy grid
and the occupancy agreement metric, on the analytic box room."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import ROOM, box_room_mesh

from pcslam import PcslamError
from pcslam.config import LaserConfig, PcslamConfig, override
from pcslam.evaluation.maps import MapComparisonError, occupancy_agreement
from pcslam.geometry.se2 import arc
from pcslam.mapping import (
    HORIZONTAL,
    VERTICAL,
    MappingError,
    PoseInterpolator,
    RegisteredCloud,
    interpolate_poses,
    register_from_config,
    register_scans,
    truth_hits,
)
from pcslam.mapping.occupancy import OccupancyGrid, build_occupancy, occupancy_from_config
from pcslam.sensors.laser2d import Laser2D
from pcslam.types import Frame, OdomSample
from pcslam.worlds.raycast import RayCaster

HX, HY, HZ = ROOM[0] / 2, ROOM[1] / 2, ROOM[2]  # walls at x = ±5, y = ±3; floor 0, ceiling 3


def surface_distance(p: np.ndarray) -> np.ndarray:
    """Distance of points inside the box room to its nearest wall, floor or ceiling."""
    return np.min(
        np.abs(
            np.column_stack(
                [p[:, 0] - HX, p[:, 0] + HX, p[:, 1] - HY, p[:, 1] + HY, p[:, 2], p[:, 2] - HZ]
            )
        ),
        axis=1,
    )


@pytest.fixture(scope="module")
def caster() -> RayCaster:
    return RayCaster.from_mesh(box_room_mesh())


def spin_and_drive(t: np.ndarray) -> np.ndarray:
    """An analytic motion: a constant arc (0.5 m/s, 1 rad/s) from (-1, -0.5, 0.3)."""
    t = np.asarray(t, dtype=float)
    start = np.broadcast_to([-1.0, -0.5, 0.3], t.shape + (3,))
    return arc(start, np.full(t.shape, 0.5), np.full(t.shape, 1.0), t)


def make_frames(
    caster, motion, n_frames: int, *, lasers=None, rng=None, rate=40.0, blind_last=False
):
    """Frames of the box room measured along ``motion(t)`` (every beam at its own time).

    ``blind_last``: the last frame sees nothing, so every echo lies between two stamps
    (after the last stamp beams are placed by the last pose)."""
    cfg = PcslamConfig().lasers
    lasers = lasers or [Laser2D.from_config(cfg.horizontal), Laser2D.from_config(cfg.vertical)]
    stamps = np.arange(n_frames) / rate
    scans = []
    for laser in lasers:
        times = stamps[:, None] + laser.beam_offsets[None, :]
        ranges, _ = laser.measure(caster, motion(times), 0.0, rng)
        if blind_last:
            ranges[-1] = np.inf
        scans.append([laser.make_scan(float(s), r) for s, r in zip(stamps, ranges, strict=True)])
    poses = motion(stamps)
    frames = [
        Frame(
            stamp=float(stamps[k]),
            scan_h=scans[0][k],
            scan_v=scans[1][k] if len(scans) > 1 else None,
            odom=OdomSample(stamp=float(stamps[k]), pose=poses[k]),
            truth=OdomSample(stamp=float(stamps[k]), pose=poses[k]),
        )
        for k in range(n_frames)
    ]
    extrinsics = {laser.frame_id: laser.base_T_sensor for laser in lasers}
    return frames, poses, stamps, extrinsics


@pytest.fixture(scope="module")
def arc_run(caster):
    """20 noiseless frames of both scanners along the analytic arc."""
    return make_frames(caster, spin_and_drive, 20)


@pytest.fixture(scope="module")
def noisy_run(caster):
    """The same arc with the default range noise and dropouts."""
    return make_frames(caster, spin_and_drive, 20, rng=np.random.default_rng(4))


# ---------------------------------------------------------------- pose interpolation


@pytest.mark.parametrize("w", [1.0, 9.0])  # Taylor path, and turns > 0.05 rad per step
def test_interpolation_follows_an_analytic_arc(w):
    def motion(t):
        t = np.asarray(t, dtype=float)
        return arc(np.broadcast_to([2.0, -1.0, 3.0], t.shape + (3,)), 0.7 + 0 * t, w + 0 * t, t)

    stamps = np.arange(11) * 0.025
    t = np.linspace(0.0, 0.25, 997)
    got = interpolate_poses(stamps, motion(stamps), t)
    want = motion(t)
    assert np.abs(got[:, :2] - want[:, :2]).max() < 1e-9
    assert np.abs(np.angle(np.exp(1j * (got[:, 2] - want[:, 2])))).max() < 1e-9
    assert np.all(got[:, 2] <= np.pi) and np.all(got[:, 2] > -np.pi)


def test_interpolation_clamps_outside_the_stamps():
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.5]])
    interp = PoseInterpolator([1.0, 2.0], poses)
    got = interp(np.array([0.0, 1.0, 2.0, 5.0]))
    assert np.allclose(got, poses[[0, 0, 1, 1]])
    with pytest.raises(MappingError, match="non-decreasing"):
        PoseInterpolator([2.0, 1.0], poses)
    one = PoseInterpolator([1.0], poses[1:])
    assert np.array_equal(one(np.array([0.0, 3.0])), poses[[1, 1]])


# ---------------------------------------------------------------- the registered cloud


def test_noiseless_beams_land_on_the_room_at_their_own_time(arc_run):
    frames, poses, stamps, ext = arc_run
    cloud = register_scans(frames, poses, stamps, ext)
    assert len(cloud) > 30_000
    assert set(np.unique(cloud.sensor)) == {HORIZONTAL, VERTICAL}
    # Ranges are float32: a few micrometres of rounding, nothing more — except in the
    # last sweep, whose beams after the last stamp are placed by the last pose (clamped).
    d = surface_distance(cloud.points)
    last = cloud.frame == len(frames) - 1
    assert d[~last].max() < 1e-4
    assert d[last].max() > 1e-3
    # Teeth: placing every beam of a sweep at its stamp (turning at 1 rad/s) misses.
    stamped = [
        dataclasses.replace(
            f,
            scan_h=dataclasses.replace(f.scan_h, time_increment=0.0),
            scan_v=dataclasses.replace(f.scan_v, time_increment=0.0),
        )
        for f in frames
    ]
    wrong = register_scans(stamped, poses, stamps, ext)
    assert surface_distance(wrong.points[wrong.frame < len(frames) - 1]).max() > 0.03


def test_vertical_points_lie_on_walls_floor_and_ceiling_within_the_noise(noisy_run):
    frames, poses, stamps, ext = noisy_run
    cloud = register_scans(frames, poses, stamps, ext, horizontal=False)
    assert np.all(cloud.sensor == VERTICAL)
    d = surface_distance(cloud.points)
    sigma = 0.01 + 0.0005 * 6.0  # default range noise at the room's farthest reach
    assert np.median(d) < sigma
    assert np.quantile(d, 0.999) < 5 * sigma
    # every echo's origin is the vertical scanner, 0.8 m above the floor
    assert np.allclose(cloud.origins[:, 2], 0.8)
    # the vertical scan plane sees all three kinds of surface
    assert (np.abs(cloud.points[:, 2]) < 0.05).sum() > 100  # floor
    assert (np.abs(cloud.points[:, 2] - HZ) < 0.05).sum() > 100  # ceiling


def test_a_shifted_path_shifts_the_cloud_by_exactly_that(arc_run):
    frames, poses, stamps, ext = arc_run
    base = register_scans(frames, poses, stamps, ext)
    shift = np.array([0.37, -1.25, 0.0])
    moved = register_scans(frames, poses + shift, stamps, ext, z=0.5)
    assert np.abs(moved.points - base.points - [0.37, -1.25, 0.5]).max() < 1e-9
    assert np.abs(moved.origins - base.origins - [0.37, -1.25, 0.5]).max() < 1e-9
    assert np.array_equal(moved.frame, base.frame)


def test_voxel_down_keeps_one_point_per_voxel():
    rng = np.random.default_rng(1)
    size = 0.25
    # points well inside 64 voxels of a 1 m cube, several per voxel
    centres = (np.indices((4, 4, 4)).reshape(3, -1).T + 0.5) * size
    pts = centres[rng.integers(0, 64, 2000)] + rng.uniform(-0.1, 0.1, (2000, 3))
    cloud = RegisteredCloud(pts, pts + 1.0, rng.integers(0, 2, 2000), rng.integers(0, 9, 2000))
    down = cloud.voxel_down(size)
    assert len(down) == 64
    keys_in = np.floor(pts / size)
    keys_out = np.floor(down.points / size)
    assert len(np.unique(keys_out, axis=0)) == 64
    rows = zip(keys_out, down.points, down.origins, down.sensor, down.frame, strict=True)
    for key, p, o, s, f in rows:
        inside = np.all(keys_in == key, axis=1)
        assert np.allclose(p, pts[inside].mean(axis=0), atol=1e-12)
        assert np.allclose(o, p + 1.0, atol=1e-12)  # the mean origin
        assert f == cloud.frame[inside].min()  # the earliest frame
        assert s == int(2 * cloud.sensor[inside].sum() > inside.sum())  # the majority


def test_streamed_voxel_reduction_equals_voxel_down(noisy_run):
    frames, poses, stamps, ext = noisy_run
    full = register_scans(frames, poses, stamps, ext)
    size = 0.1
    down = full.voxel_down(size)
    assert len(down) == len(np.unique(np.floor(full.points / size), axis=0)) < len(full)
    streamed = register_scans(frames, poses, stamps, ext, voxel_size=size)
    assert len(streamed) == len(down)
    assert np.allclose(streamed.points, down.points, atol=1e-12)
    assert np.array_equal(streamed.sensor, down.sensor)
    assert np.array_equal(streamed.frame, down.frame)
    # deterministic
    again = register_scans(frames, poses, stamps, ext, voxel_size=size)
    assert np.array_equal(again.points, streamed.points)
    assert np.array_equal(again.origins, streamed.origins)


def test_cloud_from_config_and_subsets(noisy_run):
    frames, poses, stamps, ext = noisy_run
    cfg = override(
        PcslamConfig(), {"mapping.voxel_size": 0.05, "experimental.mapping.horizontal": False}
    )
    cloud = register_from_config(cfg, frames, poses, stamps, ext)
    assert np.all(cloud.sensor == VERTICAL)
    assert len(cloud.of_sensor(HORIZONTAL)) == 0
    both = RegisteredCloud.concatenate([cloud, cloud])
    assert len(both) == 2 * len(cloud)


def test_observed_surface_is_on_the_mesh(caster, noisy_run):
    frames, poses, stamps, ext = noisy_run
    truth = truth_hits(caster, poses, stamps, frames, ext, horizontal=True)
    assert surface_distance(truth.points).max() < 1e-4
    # every beam that could hit within range, not only the recorded echoes
    n_valid = sum(int(f.scan_h.valid.sum() + f.scan_v.valid.sum()) for f in frames)
    assert len(truth) >= n_valid
    only = truth_hits(caster, poses, stamps, frames, ext, echoes_only=True, vertical=True)
    assert len(only) == sum(int(f.scan_v.valid.sum()) for f in frames)
    # a mesh (or a World with one) works as well as a ready caster
    again = truth_hits(box_room_mesh(), poses, stamps, frames, ext, echoes_only=True)
    assert np.array_equal(again.points, only.points)


def test_scans_may_change_frame_id(arc_run):
    frames, poses, stamps, ext = arc_run
    renamed = [
        dataclasses.replace(f, scan_v=dataclasses.replace(f.scan_v, frame_id="laser_v2"))
        if k % 2
        else f
        for k, f in enumerate(frames)
    ]
    both = {**ext, "laser_v2": ext["laser_v"]}
    a = register_scans(frames, poses, stamps, ext, horizontal=False)
    b = register_scans(renamed, poses, stamps, both, horizontal=False)
    assert np.array_equal(a.points, b.points)


def test_inconsistent_inputs_are_errors(arc_run):
    frames, poses, stamps, ext = arc_run
    with pytest.raises(MappingError, match="20 frames but 19 poses|more frames than poses"):
        register_scans(frames, poses[:19], stamps[:19], ext)
    with pytest.raises(MappingError, match="19 frames but 20 poses"):
        register_scans(frames[:19], poses, stamps, ext)
    with pytest.raises(PcslamError, match="laser_v"):
        register_scans(frames, poses, stamps, {"laser_h": ext["laser_h"]})


# ---------------------------------------------------------------- the occupancy grid

#: Scanner and turn rate (rad/s) of the square-room grids.
SCANNERS = {
    "hokuyo 270/0.25": (LaserConfig(), 3.0),
    "sick 180/1": (LaserConfig(fov_deg=180.0, resolution_deg=1.0, rate_hz=5.0), 1.0),
}


def in_place(t, w=0.6):
    """Standing at (0.4, -0.3), turning at ``w`` rad/s."""
    t = np.asarray(t, dtype=float)
    return arc(np.broadcast_to([0.4, -0.3, 0.0], t.shape + (3,)), 0 * t, w + 0 * t, t)


@pytest.fixture(scope="module", params=list(SCANNERS))
def room_grid(request, caster):
    cfg, w = SCANNERS[request.param]
    laser = Laser2D.from_config(cfg)
    # a little over a full turn, so every direction is seen
    n = int(np.ceil(1.2 * 2 * np.pi / w * cfg.rate_hz))
    frames, poses, stamps, ext = make_frames(
        caster, lambda t: in_place(t, w), n, lasers=[laser], rate=cfg.rate_hz, blind_last=True
    )
    grid = build_occupancy(frames, poses, ext, resolution=0.05, margin=0.5)
    return grid, (frames, poses, stamps, ext)


def test_square_room_walls_occupied_inside_free_outside_unknown(room_grid):
    grid, _ = room_grid
    assert isinstance(grid, OccupancyGrid)
    xc, yc = grid.cell_centres()
    X, Y = np.meshgrid(xc, yc)  # [iy, ix], row 0 the lowest y
    to_wall = np.minimum(HX - np.abs(X), HY - np.abs(Y))  # > 0 inside the room
    occ, free, unknown = grid.occupied(), grid.free(), grid.unknown()
    r = grid.resolution
    # occupied cells hug the walls
    assert occ.sum() > 0.9 * 2 * (ROOM[0] + ROOM[1]) / r
    assert np.all(np.abs(to_wall[occ]) < 1.5 * r)
    # every stretch of wall (away from the corners) has an occupied cell next to it
    for x in np.arange(-HX + 0.3, HX - 0.3, r):
        for y in (-HY, HY):
            near = (np.abs(X - x) < r) & (np.abs(Y - y) < 1.5 * r)
            assert occ[near].any(), (x, y)
    for y in np.arange(-HY + 0.3, HY - 0.3, r):
        for x in (-HX, HX):
            near = (np.abs(Y - y) < r) & (np.abs(X - x) < 1.5 * r)
            assert occ[near].any(), (x, y)
    inside = to_wall > 2 * r
    assert free[inside].mean() > 0.98
    outside = to_wall < -2 * r
    assert outside.sum() > 1000 and np.all(unknown[outside])
    # the margin of unknown cells around the room
    assert grid.bounds[0] == pytest.approx(-HX - 0.5, abs=2 * r)
    assert grid.bounds[3] == pytest.approx(HY + 0.5, abs=2 * r)


def test_grids_on_common_bounds_agree(room_grid):
    grid, (frames, poses, stamps, ext) = room_grid
    again = build_occupancy(frames, poses, ext, stamps=stamps, bounds=grid.bounds)
    assert again.shape == grid.shape
    assert np.allclose(again.origin, grid.origin)
    assert occupancy_agreement(grid, again) == 1.0
    # a path 2.5 cells off in x and y: no wall within one cell, all within three
    off = build_occupancy(frames, poses + [0.125, 0.125, 0.0], ext, bounds=grid.bounds)
    assert occupancy_agreement(off, grid, tolerance_cells=1) < 0.2
    assert occupancy_agreement(off, grid, tolerance_cells=3) > 0.95
    cfg = override(PcslamConfig(), {"mapping.grid_resolution": 0.05})
    from_cfg = occupancy_from_config(cfg, frames, poses, ext, bounds=grid.bounds)
    assert np.array_equal(from_cfg.log_odds, again.log_odds)


def test_agreement_aligns_grids_and_masks():
    a = np.zeros((20, 30), dtype=bool)
    a[10, 5:25] = True
    g_a = OccupancyGrid(np.where(a, 5.0, -5.0), 0.1, (0.0, 0.0, 0.0))
    # the same wall on a grid whose origin lies 3 cells further left and 2 lower
    b = np.zeros((25, 40), dtype=bool)
    b[12, 8:28] = True
    g_b = OccupancyGrid(np.where(b, 5.0, -5.0), 0.1, (-0.3, -0.2, 0.0))
    assert occupancy_agreement(g_a, g_b, tolerance_cells=0) == 1.0
    # one row off: only with tolerance
    c = np.roll(a, 1, axis=0)
    assert occupancy_agreement(a, c, tolerance_cells=0) == 0.0
    assert occupancy_agreement(a, c, tolerance_cells=1) == 1.0
    assert np.isnan(occupancy_agreement(np.zeros_like(a), a))
    with pytest.raises(MapComparisonError, match="aligned"):
        occupancy_agreement(g_a, OccupancyGrid(b * 5.0, 0.1, (0.05, 0.0, 0.0)))
    with pytest.raises(MapComparisonError, match="resolution"):
        occupancy_agreement(g_a, OccupancyGrid(b * 5.0, 0.05, (0.0, 0.0, 0.0)))


def test_log_odds_are_clamped_and_no_return_does_not_clear(caster):
    laser = Laser2D.from_config(LaserConfig())
    frames, poses, stamps, ext = make_frames(caster, in_place, 10, lasers=[laser])
    grid = build_occupancy(frames, poses, ext, log_odds_clamp=2.0)
    assert grid.log_odds.max() <= 2.0 and grid.log_odds.min() >= -2.0
    p = grid.probabilities(unknown=np.nan)
    assert np.array_equal(np.isnan(p), grid.unknown()) and grid.unknown().any()
    # all beams dropped: nothing known without clear_no_return, free space with it
    dropped = [
        dataclasses.replace(f, scan_h=dataclasses.replace(f.scan_h, ranges=np.full(1081, np.inf)))
        for f in frames
    ]
    with pytest.raises(MappingError, match="no beam"):
        build_occupancy(dropped, poses, ext)
    cleared = build_occupancy(dropped, poses, ext, clear_no_return=True, max_range=2.0)
    assert cleared.free().sum() > 0 and cleared.occupied().sum() == 0
