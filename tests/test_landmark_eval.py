"""Landmark-map scores: map error against true features, and association merges."""

import numpy as np
import pytest

from pcslam.config import PcslamConfig, override
from pcslam.evaluation import ate, map_error, merged_landmarks
from pcslam.geometry.lines import line_from_points, unique_lines
from pcslam.geometry.se2 import compose, inverse, transform_points
from pcslam.pipeline import slam_frames, truth_features
from pcslam.simulate import simulate
from pcslam.slam import mount_2d

TRUE_LINES = np.array([[5.0, 0.0], [3.0, np.pi / 2], [5.0, np.pi], [3.0, -np.pi / 2]])
TRUE_POINTS = np.array([[1.0, 1.0], [-2.0, 0.5]])


def _line(i, rho, alpha, seen=5):
    return {"id": i, "type": "line", "params": {"rho": rho, "alpha": alpha}, "times_seen": seen}


def _point(i, x, y):
    return {"id": i, "type": "point", "params": {"x": x, "y": y}, "times_seen": 5}


def test_exact_map_has_zero_error():
    lms = [_line(i, r, a) for i, (r, a) in enumerate(TRUE_LINES)]
    lms += [_point(10 + i, x, y) for i, (x, y) in enumerate(TRUE_POINTS)]
    out = map_error(lms, TRUE_LINES, TRUE_POINTS)
    assert out["lines"]["matched"] == 4 and out["lines"]["true_observed"] == 4
    assert out["lines"]["spurious"] == 0 and out["lines"]["duplicates"] == 0
    assert out["lines"]["rho_rmse_m"] == pytest.approx(0.0, abs=1e-12)
    assert out["lines"]["alpha_rmse_deg"] == pytest.approx(0.0, abs=1e-9)
    assert out["points"]["matched"] == 2 and out["points"]["rmse_m"] == pytest.approx(0.0)
    assert [r["true_index"] for r in out["rows"]] == [0, 1, 2, 3, 0, 1]


def test_perturbed_duplicate_and_spurious_landmarks_are_scored():
    lms = [
        _line(0, 5.03, 0.0),  # 3 cm off
        _line(1, 3.0, np.pi / 2 + np.radians(0.5)),  # 0.5 deg off
        _line(2, 5.0, np.pi),
        _line(3, 5.1, np.pi),  # a second, worse estimate of line 2: the duplicate
        _line(4, 1.0, np.radians(45.0)),  # no such wall: spurious
        _point(5, 1.0, 1.04),
        _point(6, 8.0, 8.0),  # no pillar there
    ]
    out = map_error(lms, TRUE_LINES, TRUE_POINTS)
    lines, points = out["lines"], out["points"]
    assert lines["estimated"] == 5 and lines["matched"] == 4 and lines["spurious"] == 1
    assert lines["true_observed"] == 3 and lines["duplicates"] == 1
    rows = {r["id"]: r for r in out["rows"]}
    assert rows[3]["duplicate"] and not rows[2]["duplicate"]
    assert rows[4]["true_index"] == -1
    assert rows[0]["drho_m"] == pytest.approx(0.03)
    assert rows[1]["dalpha_deg"] == pytest.approx(0.5)
    assert lines["rho_rmse_m"] == pytest.approx(np.sqrt((0.03**2 + 0.1**2) / 4))
    assert lines["alpha_rmse_deg"] == pytest.approx(np.sqrt(0.5**2 / 4))
    assert points["matched"] == 1 and points["spurious"] == 1
    assert points["rmse_m"] == pytest.approx(0.04)


def test_a_world_without_pillars_makes_every_point_spurious():
    out = map_error([_point(0, 1.0, 1.0)], TRUE_LINES, np.zeros((0, 3)))
    assert out["points"]["spurious"] == 1 and np.isnan(out["points"]["rmse_m"])


def test_a_line_near_the_origin_matches_in_either_hessian_form():
    # rho ~ 0: (0.01, a) and (0.01, a + pi) are the same wall 2 cm apart, not 180 deg.
    out = map_error([_line(0, 0.01, np.pi / 3 + np.pi)], np.array([[0.01, np.pi / 3]]))
    assert out["lines"]["matched"] == 1
    assert out["rows"][0]["drho_m"] == pytest.approx(-0.02)


# ----------------------------------------------------------------------- merges

MOUNT = np.array([0.25, 0.0, 0.0])
# A 10 x 6 room; the south wall is split by a doorway into two collinear segments.
WALLS = np.array(
    [
        [[-5.0, -3.0], [-1.0, -3.0]],
        [[1.0, -3.0], [5.0, -3.0]],
        [[5.0, -3.0], [5.0, 3.0]],
        [[5.0, 3.0], [-5.0, 3.0]],
        [[-5.0, 3.0], [-5.0, -3.0]],
    ]
)
POSES = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 0.3], [-2.0, -1.0, -1.2], [0.5, 0.0, 2.0]])


def _sighting(frame, lm, p, q):
    """A sighting of the world segment p-q from the true pose of ``frame``."""
    sensor_inv = inverse(compose(POSES[frame], MOUNT))
    ext = transform_points(sensor_inv, np.array([p, q], dtype=float))
    return [frame, lm, *ext.ravel()]


def test_a_landmark_fed_by_two_walls_is_a_merge():
    s = np.array(
        [
            _sighting(0, 7, (4.0, -3.0), (2.0, -3.0)),  # south wall
            _sighting(1, 7, (4.0, -3.0), (2.5, -3.0)),
            _sighting(2, 7, (5.0, -1.0), (5.0, 1.0)),  # east wall, same landmark: merge
            _sighting(3, 8, (5.0, -1.0), (5.0, 2.0)),
            _sighting(0, 9, (1.0, 1.0), (1.0, 1.0)),  # a pillar
            _sighting(2, 9, (-2.0, 0.5), (-2.0, 0.5)),  # another pillar, same id: merge
        ]
    )
    out = merged_landmarks(s, POSES, MOUNT, WALLS, TRUE_POINTS)
    assert out["merged"] == 2
    assert out["lines"] == {
        "landmarks": 2,
        "sightings": 4,
        "unassigned": 0,
        "merged": 1,
        "near_merged": 0,
    }
    assert out["points"]["merged"] == 1
    line_merge = next(m for m in out["merges"] if m["type"] == "line")
    assert line_merge["id"] == 7 and sorted(line_merge["sources"].values()) == [1, 2]
    assert out["max_residual_m"] < 1e-9


def test_collinear_segments_are_one_wall_not_a_merge():
    s = np.array(
        [
            _sighting(0, 3, (-4.0, -3.0), (-2.0, -3.0)),  # west of the doorway
            _sighting(1, 3, (2.0, -3.0), (4.5, -3.0)),  # east of it: the same line
            _sighting(2, 3, (-4.5, -3.02), (4.5, -3.03)),  # across it, 3 cm of noise
        ]
    )
    out = merged_landmarks(s, POSES, MOUNT, WALLS)
    assert out["merged"] == 0 and out["lines"]["unassigned"] == 0
    assert len(set(out["assignment"])) == 1


def test_parallel_surfaces_closer_than_the_tolerance_are_a_near_merge():
    # A cabinet front 2.5 cm proud of the east wall: both fit every sighting within 5 cm.
    walls = np.vstack([WALLS, [[[4.975, -1.0], [4.975, 1.0]]]])
    s = np.array(
        [
            _sighting(0, 4, (5.0, -2.5), (5.0, -1.5)),  # the wall
            _sighting(1, 4, (4.975, -0.5), (4.975, 0.5)),  # the cabinet
        ]
    )
    out = merged_landmarks(s, POSES, MOUNT, walls)
    assert out["merged"] == 0 and out["lines"]["near_merged"] == 1
    assert len(out["near_merges"][0]["sources"]) == 2
    # 10 cm proud: no single line fits both, a merge
    walls[-1, :, 0] = 4.9
    s[1] = _sighting(1, 4, (4.9, -0.5), (4.9, 0.5))
    out = merged_landmarks(s, POSES, MOUNT, walls)
    assert out["merged"] == 1 and out["lines"]["near_merged"] == 0


def test_a_sighting_off_every_wall_is_unassigned_not_merged():
    s = np.array(
        [
            _sighting(0, 1, (4.0, -3.0), (2.0, -3.0)),
            _sighting(1, 1, (4.0, -2.8), (2.0, -2.8)),  # 20 cm in front of the wall
        ]
    )
    out = merged_landmarks(s, POSES, MOUNT, WALLS)
    assert out["merged"] == 0 and out["lines"]["unassigned"] == 1
    assert list(out["assignment"]) == [0, -1]


def test_true_lines_can_be_given_instead_of_segments():
    lines = np.array([line_from_points(p, q) for p, q in WALLS[[0, 2]]])
    s = np.array([_sighting(0, 1, (4.0, -3.0), (2.0, -3.0)), _sighting(1, 1, (5, 0), (5, 1))])
    assert merged_landmarks(s, POSES, MOUNT, lines)["merged"] == 1


def test_frames_beyond_the_true_poses_are_a_clear_error():
    s = np.array([_sighting(0, 1, (4.0, -3.0), (2.0, -3.0))])
    s[0, 0] = 10
    with pytest.raises(ValueError, match="true poses"):
        merged_landmarks(s, POSES, MOUNT, WALLS)


# ----------------------------------------------------------------------- simulated runs


def _score(cfg, world, run, walls, pillars):
    res = slam_frames(cfg, run.frames, run.extrinsics)
    mount = mount_2d(run.extrinsics[cfg.lasers.horizontal.frame_id])
    merges = merged_landmarks(res.sightings, res.truth, mount, walls, pillars)
    return res, merges


def test_short_run_in_a_box_room_maps_true_walls_without_merges(box_room):
    cfg = override(PcslamConfig(), simulate={"duration": 20})
    run = simulate(box_room, cfg)
    walls = box_room.section(cfg.lasers.horizontal.xyz[2])
    res, merges = _score(cfg, box_room, run, walls, None)
    assert len(res.sightings) > 100
    assert merges["merged"] == 0 and merges["lines"]["unassigned"] == 0
    me = map_error(res.landmarks, unique_lines(walls))
    assert me["lines"]["estimated"] >= 3 and me["lines"]["spurious"] == 0
    for row in me["rows"]:
        assert abs(row["drho_m"]) < 0.05 and abs(row["dalpha_deg"]) < 1.0
    assert ate(res.truth, res.poses)["rmse"] < ate(res.truth, res.odometry)["rmse"]


@pytest.mark.slow
@pytest.mark.parametrize("promote_after", [3, 5])  # the default (the issue's) and 5
def test_whole_office_route_never_merges_two_walls(promote_after):
    from pcslam.worlds import get_world

    # At 3 without the side test (experimental.slam.association.line_sides) the far face
    # of the 15 cm wall at x = 18 m was merged into its near face, seen briefly 40 s
    # before.
    cfg = override(PcslamConfig(), slam={"promote_after": promote_after})
    world = get_world(cfg.world, cfg.world_seed)
    run = simulate(world, cfg)
    res, merges = _score(cfg, world, run, world.walls, world.pillars)
    est, dr = ate(res.truth, res.poses)["rmse"], ate(res.truth, res.odometry)["rmse"]
    me = map_error(res.landmarks, *truth_features(world))
    print(
        f"\noffice: {len(run.frames)} frames, ATE {est:.4f} m vs dead reckoning {dr:.4f} m; "
        f"merges {merges['merged']} {merges['lines']} {merges['points']}; "
        f"map lines {me['lines']}, points {me['points']}"
    )
    assert merges["merged"] == 0, merges["merges"]
    assert merges["lines"]["unassigned"] == 0
    assert est < dr / 5
