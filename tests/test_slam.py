"""The SLAM stage on simulated runs: accuracy against truth, and bad input."""

import dataclasses

import numpy as np
import pytest

from pcslam import PcslamError
from pcslam.config import (
    DeskewConfig,
    FusionConfig,
    MotionConfig,
    PcslamConfig,
    SlamConfig,
    override,
)
from pcslam.evaluation import ate
from pcslam.geometry.lines import unique_lines
from pcslam.geometry.se2 import wrap_angle
from pcslam.pipeline import slam_frames
from pcslam.simulate import simulate
from pcslam.slam.backend import PRIOR_WIDENING


@pytest.fixture(scope="module")
def room_run():
    import helpers

    world = helpers.box_room_world()
    cfg = override(PcslamConfig(), simulate={"laps": 2})
    return world, cfg, simulate(world, cfg)


def test_slam_beats_dead_reckoning_and_maps_the_walls(room_run):
    world, cfg, run = room_run
    res = slam_frames(cfg, run.frames, run.extrinsics)
    est, dr = ate(res.truth, res.poses), ate(res.truth, res.odometry)
    assert est["rmse"] < dr["rmse"] / 3
    assert est["rmse"] < 0.05
    lines = [lm for lm in res.landmarks if lm["type"] == "line"]
    truth = unique_lines(world.section(0.3))
    # every landmark is one of the four walls, and no wall is mapped twice
    matched = []
    for lm in lines:
        rho, alpha = lm["params"]["rho"], lm["params"]["alpha"]
        d = np.abs(truth[:, 0] - rho) + np.abs(wrap_angle(truth[:, 1] - alpha))
        j = int(np.argmin(d))
        assert abs(truth[j, 0] - rho) < 0.05 and abs(wrap_angle(truth[j, 1] - alpha)) < 0.02
        matched.append(j)
    assert sorted(matched) == list(range(len(truth)))
    for lm in res.landmarks:
        assert np.all(np.linalg.eigvalsh(np.asarray(lm["covariance"])) > 0)
    # the vertical scanner's wall planes updated the same wall landmarks, and its floor
    # and ceiling planes are where the room has them
    assert res.planes["wall_updates"] > 0
    level = res.planes["floor_ceiling"]
    floors = [p for p in level if p["kind"] == "floor"]
    ceilings = [p for p in level if p["kind"] == "ceiling"]
    assert floors and ceilings
    assert all(abs(p["d"]) < 0.02 and p["normal"][2] > 0.999 for p in floors)
    assert all(abs(p["d"] + 3.0) < 0.02 and p["normal"][2] < -0.999 for p in ceilings)


def _replace_scans(frames, fn):
    return [dataclasses.replace(f, scan_h=fn(f)) for f in frames]


def test_bad_scans_keep_the_filter_alive(room_run):
    _, cfg, run = room_run
    frames = run.frames[:400]

    def garbage(f):
        k = int(round(f.stamp / 0.025))
        r = f.scan_h.ranges.copy()
        if 50 <= k < 100:
            r[:] = np.nan
        elif 100 <= k < 150:
            r[:] = np.inf
        elif 150 <= k < 200:
            r = r[:0]
        return dataclasses.replace(f.scan_h, ranges=r)

    res = slam_frames(cfg, _replace_scans(frames, garbage), run.extrinsics)
    assert np.all(np.isfinite(res.poses)) and np.all(np.isfinite(res.covs))
    # no landmarks while blind: the covariance grows, then shrinks again once walls return
    sig = res.covs[:, 0, 0]
    assert sig[199] > sig[49]
    assert sig[-1] < sig[199]
    assert res.log["n_observed"][60:200].sum() == 0
    assert ate(res.truth, res.poses)["rmse"] < 0.1


def test_odometry_jump_is_survived(room_run):
    _, cfg, run = room_run
    frames = run.frames[:600]
    jumped = []
    for k, f in enumerate(frames):
        if k >= 300:
            pose = f.odom.pose + np.array([3.0, -2.0, 0.0])
            f = dataclasses.replace(f, odom=dataclasses.replace(f.odom, pose=pose))
        jumped.append(f)
    res = slam_frames(cfg, jumped, run.extrinsics)
    assert any(e["kind"] == "odometry" for e in res.events)
    err = np.hypot(*(res.poses[-50:, :2] - res.truth[-50:, :2]).T)
    assert err.max() < 0.2  # the estimate did not follow the 3.6 m jump


def test_out_of_order_time_stamps_are_a_clear_error(room_run):
    _, cfg, run = room_run
    frames = list(run.frames[:20])
    frames[10], frames[11] = frames[11], frames[10]
    with pytest.raises(PcslamError, match="out of order"):
        slam_frames(cfg, frames, run.extrinsics)


def test_no_frames_is_a_clear_error(room_run):
    _, cfg, run = room_run
    with pytest.raises(PcslamError, match="no frames"):
        slam_frames(cfg, [], run.extrinsics)


def test_same_seed_same_result(room_run):
    _, cfg, run = room_run
    a = slam_frames(cfg, run.frames[:300], run.extrinsics)
    b = slam_frames(cfg, run.frames[:300], run.extrinsics)
    assert np.array_equal(a.poses, b.poses) and np.array_equal(a.covs, b.covs)


def test_fused_odometry_trusts_wheels_along_a_featureless_corridor():
    from pcslam.worlds import get_world

    cfg = override(
        PcslamConfig(),
        world={"name": "corridor_loop"},
        simulate={"duration": 8},
        slam={"odometry": "fused"},
    )
    world = get_world(cfg.world, 0)
    run = simulate(world, cfg)
    res = slam_frames(cfg, run.frames, run.extrinsics)
    w = res.log["scan_weight"][40:]  # driving straight along the corridor (robot x)
    assert w.shape[1] == 3
    along, across = w[:, 0].mean(), w[:, 1].mean()
    assert along < 0.1 and across > 3 * along
    assert np.all(np.isfinite(res.poses))


@pytest.fixture(scope="module")
def small_loop():
    """The office's smallest corridor loop, driven past its start, online and relocalised:
    the last stretch sees the first landmarks again, so the final map knows them better
    than the filter did when it drove by them first."""
    from pcslam.slam import relocalise
    from pcslam.worlds import get_world

    cfg = override(
        PcslamConfig(),
        world={
            "name": "office",
            "route": [[10.15, 4.15], [10.15, 15.85], [4.15, 15.85], [4.15, 4.15], [12.0, 4.15]],
        },
        simulate={"vertical": False},
        features={"planes": False},
    )
    run = simulate(get_world(cfg.world, cfg.world_seed), cfg)
    res = slam_frames(cfg, run.frames, run.extrinsics)
    return cfg, run, res, relocalise(cfg, run.frames, run.extrinsics, res)


@pytest.mark.slow
def test_relocalised_poses_are_causal_and_need_the_same_frames(small_loop):
    from pcslam.slam import relocalise

    cfg, run, res, poses = small_loop
    k = len(run.frames)
    assert poses.shape == res.poses.shape == (k, 3)
    assert np.all(np.isfinite(poses))
    # Same inputs, same poses (the pass is causal: a prefix of the frames gives a prefix).
    # The full pass replayed the online run's kept inputs; the prefix has none that fit,
    # so it matches and extracts again: replaying changes nothing but the cost.
    assert res.inputs is not None and len(res.inputs) == k
    head = dataclasses.replace(res, stamps=res.stamps[:100])
    np.testing.assert_array_equal(
        poses[:100], relocalise(cfg, run.frames[:100], run.extrinsics, head)
    )
    with pytest.raises(PcslamError, match="stamps"):
        relocalise(cfg, run.frames[:50], run.extrinsics, head)


@pytest.mark.slow
@pytest.mark.xfail(
    reason="at the scan matcher's millimetre accuracy the second pass is not better "
    "than the online one where the map was young (with the wheels alone it is)",
    strict=False,
)
def test_relocalised_poses_not_worse_where_the_online_map_was_young(small_loop):
    _, run, res, poses = small_loop

    def rmse(est, a, b):
        return float(np.sqrt(np.mean(np.sum((est[a:b, :2] - res.truth[a:b, :2]) ** 2, axis=1))))

    k = len(run.frames)
    first = k // 3
    assert rmse(poses, 0, first) <= rmse(res.poses, 0, first)
    # and no worse over the whole route
    assert rmse(poses, 0, k) <= rmse(res.poses, 0, k)


def test_relocalise_replays_the_online_inputs_exactly(room_run):
    """The second pass replays the online run's motion inputs and observations; matching
    and extracting again instead gives bit-identical poses (the default suite's
    relocalisation test; the accuracy one is slow)."""
    from pcslam.slam import relocalise

    world, cfg, run = room_run
    frames = run.frames[:200]
    res = slam_frames(cfg, frames, run.extrinsics)
    assert res.inputs is not None and len(res.inputs) == len(frames)
    replayed = relocalise(cfg, frames, run.extrinsics, res)
    again = relocalise(cfg, frames, run.extrinsics, dataclasses.replace(res, inputs=None))
    np.testing.assert_array_equal(replayed, again)
    assert replayed.shape == res.poses.shape and np.all(np.isfinite(replayed))
    # against the map it built, the pass stays on the true path
    assert ate(res.truth, replayed)["rmse"] < 0.05


def test_known_association_replays_through_another_filter_exactly(room_run):
    """Kept inputs carry the models of the run that made them: a second SlamLoop (the
    consistency study replays so) must still tell its walls from its pillars."""
    from pcslam.slam import SlamLoop

    world, cfg, run = room_run
    cfg = override(cfg, {"experimental.slam.association.known": True, "slam.workers": 1})
    frames = run.frames[:120]
    lines, points = unique_lines(world.section(0.3)), np.zeros((0, 2))

    def fresh():
        return SlamLoop.from_config(cfg, run.extrinsics, truth_lines=lines, truth_points=points)

    res = fresh().run(frames)
    again = fresh().run(frames, replay=res.inputs)
    assert res.log["n_matched"].sum() > 100
    np.testing.assert_array_equal(again.log["n_matched"], res.log["n_matched"])
    np.testing.assert_array_equal(again.poses, res.poses)


def test_known_association_still_gates_outlying_observations(room_run, monkeypatch):
    """Known association gives the identities, not a licence: observations handed
    another wall's id for ten filter steps fail the validation gate and are not
    applied, so the estimate stays on the truth (without the gate it leaves it)."""
    from pcslam.slam import SlamLoop
    from pcslam.slam.data_association import KnownAssociation

    world, cfg, run = room_run
    cfg = override(cfg, {"experimental.slam.association.known": True, "slam.workers": 1})
    truth = KnownAssociation.identities
    steps = {"n": 0, "swapped": 0}

    def swapped(self, obs, truth_pose):
        out = truth(self, obs, truth_pose)
        steps["n"] += 1
        known = sorted(k for k in self.ids if k[0] == "line")
        if not 30 <= steps["n"] < 40 or len(known) < 2:
            return out
        steps["swapped"] += 1
        other = {key: next(k for k in known if k != key) for key in known}
        return [(i, other.get(key, key)) for i, key in out]

    monkeypatch.setattr(KnownAssociation, "identities", swapped)
    lines, points = unique_lines(world.section(0.3)), np.zeros((0, 2))
    slam = SlamLoop.from_config(cfg, run.extrinsics, truth_lines=lines, truth_points=points)
    res = slam.run(run.frames[:240])
    assert steps["swapped"] >= 5
    err = np.hypot(*(res.poses[100:, :2] - res.truth[100:, :2]).T)
    assert err.max() < 0.01, f"{err.max():.3f} m"


@pytest.mark.parametrize(
    ("settings", "n"),
    [({"step_every": 2, "step_period": 0.0}, 2), ({}, 4)],
    ids=["2", "default"],
)
def test_frames_between_filter_steps_are_predicted_by_the_wheels(room_run, settings, n):
    """experimental.slam.schedule.step_every = 2 (the filter steps at every other frame)
    and the default step_period 0.1 s (every 4th frame at 40 Hz): the frames between get
    the last estimate moved by the wheel increment since it, with a grown covariance:
    exactly the raw one with the wheels' calibration as a correction (its estimate is
    removed only from the filter's inputs), corrected by the filter's estimate with the
    calibration as states. With ``experimental.slam.deskew.sweep_slip`` (the default)
    the first frame after a step is also corrected by the deskew states' estimate of its
    slip (a frame's, a few mm or mrad); the raw run checked exactly has it off."""
    from pcslam.ekf.models import motion
    from pcslam.geometry.se2 import relative

    _, cfg, run = room_run
    frames = run.frames[:400]
    cfg2 = override(cfg, slam={"backend": "ekf"}, experimental={"slam": {"schedule": settings}})
    res = slam_frames(cfg2, frames, run.extrinsics)
    assert res.poses.shape == (len(frames), 3)
    stepped = np.asarray(res.log["filter_step"], dtype=bool)
    np.testing.assert_array_equal(np.flatnonzero(stepped), np.arange(0, len(frames), n))
    raw_cfg = override(cfg2, {"experimental.slam.fusion.wheel_calibration_model": "correction"})
    raw = slam_frames(
        override(raw_cfg, {"experimental.slam.deskew.sweep_slip": False}), frames, run.extrinsics
    )
    carried = slam_frames(raw_cfg, frames, run.extrinsics)
    first = np.zeros(len(frames), dtype=bool)
    first[1:] = stepped[:-1] & ~stepped[1:]
    off = [
        np.abs(
            carried.poses[k]
            - motion(carried.poses[k - 1], relative(frames[k - 1].odom.pose, frames[k].odom.pose))
        )
        for k in np.flatnonzero(~stepped)
    ]
    moved = np.array([np.any(o > 1e-12) for o in off])
    assert np.all(first[~stepped] | ~moved) and moved.sum() > 20
    assert np.max(off) < 5e-3  # one frame's slip: at most a few mm, mrad
    corrected = 0
    for k in np.flatnonzero(~stepped)[:100]:
        u = relative(frames[k - 1].odom.pose, frames[k].odom.pose)
        np.testing.assert_allclose(raw.poses[k], motion(raw.poses[k - 1], u), atol=1e-12)
        # a young calibration's correction (a few per cent, deg/m): under 1 mm, 1 mrad;
        # on the first frame after a step the carried slip's too (see above)
        tol = 5e-3 if first[k] else 1e-3
        np.testing.assert_allclose(res.poses[k], motion(res.poses[k - 1], u), atol=tol)
        corrected += np.any(res.poses[k] != motion(res.poses[k - 1], u))
        # The covariance grows, except where sweep_slip carries the step's knowledge of
        # the first frame's slip into it (correlated with the pose, it may shrink it).
        for covs in (raw.covs,) if first[k] else (raw.covs, res.covs):
            grown = covs[k] - covs[k - 1]
            assert np.linalg.eigvalsh(0.5 * (grown + grown.T)).min() > -1e-15
        assert np.linalg.eigvalsh(res.covs[k]).min() > 0
    assert corrected > 20  # once the filter has learned something
    full = slam_frames(
        override(
            cfg,
            {
                "experimental.slam.schedule.step_every": 1,
                "experimental.slam.schedule.step_period": 0.0,
            },
        ),
        frames,
        run.extrinsics,
    )
    assert np.asarray(full.log["filter_step"], dtype=bool).all()
    est, dr = ate(res.truth, res.poses)["rmse"], ate(res.truth, res.odometry)["rmse"]
    assert est < 0.05 and est < dr / 3
    assert est < 3 * ate(full.truth, full.poses)["rmse"] + 0.01
    # the skipped frames' scan weight is that of the step whose input covered them
    w = np.asarray(res.log["scan_weight"])
    for k in np.flatnonzero(~stepped):
        nxt = k + n - k % n
        if nxt < len(w):
            np.testing.assert_array_equal(w[k], w[nxt])


def test_schedule_steps_by_time_to_the_nearest_frame():
    from helpers import slam_settings

    from pcslam.slam import schedule
    from pcslam.types import Frame, OdomSample

    def steps(stamps, odometry="fused", **schedule_settings):
        cfg = slam_settings(
            slam={"odometry": odometry}, experimental={"slam": {"schedule": schedule_settings}}
        )
        still = [OdomSample(float(t), np.zeros(3)) for t in stamps]
        frames = [Frame(o.stamp, None, None, o) for o in still]
        return [st.k for st in schedule(cfg, frames) if st.step]

    at40 = 1e9 + np.arange(41) * 0.025
    assert steps(at40) == list(range(0, 41, 4))  # 0.1 s at 40 Hz
    assert steps(at40, step_period=0.0) == list(range(41))
    assert steps(at40, step_period=0.0, step_every=3) == list(range(0, 41, 3))
    assert steps(at40, step_every=5) == list(range(0, 41, 5))  # both must hold
    assert steps(1e9 + np.arange(10) * 0.25) == list(range(10))  # 4 Hz: every scan
    assert steps(at40, odometry="wheels") == list(range(41))  # auto: no scan matching
    assert steps(at40, odometry="wheels", step_period=0.1) == list(range(0, 41, 4))
    # Jittered stamps: the step lands on the frame nearest 0.1 s after the last step.
    jittered = [0.0, 0.03, 0.06, 0.095, 0.12, 0.15, 0.17, 0.205, 0.23]
    assert steps(jittered) == [0, 3, 7]


def test_a_differential_drive_slips_sideways_only_through_its_heading():
    """``experimental.slam.motion.side_slip`` False: the simulated wheels slip along
    their rolling direction
    only, so a 40 Hz frame's across-track error is its heading's slip at half the
    frame's travel, and its variance is what the filter's motion noise says; the
    classic model's isotropic sigma there is hundreds of times too large."""
    from pcslam.config import RobotConfig, WheelOdometryConfig
    from pcslam.geometry.se2 import arc, relative
    from pcslam.sensors.odometry import WheelOdometry
    from pcslam.slam import wheel_increment

    odo = WheelOdometry.from_config(RobotConfig(), WheelOdometryConfig())  # with its biases
    # 0.7 m/s at 40 Hz: 5 s straight, 5 s on a 0.5 rad/s arc, 5 s straight.
    dt, n = 0.025, 600
    turn_rate = np.r_[np.zeros(200), np.full(200, 0.5), np.zeros(200)]
    truth = np.zeros((n + 1, 3))
    for k, w in enumerate(turn_rate):
        truth[k + 1] = arc(truth[k], 0.7, w, dt)
    true_inc = relative(truth[:-1], truth[1:])
    from helpers import slam_settings

    models = {
        side: slam_settings({"experimental.slam.motion.side_slip": side}) for side in (False, True)
    }
    err, q_across = [], {False: [], True: []}
    for seed in range(40):
        poses = odo.simulate(truth, np.random.default_rng(seed)).poses
        e = relative(poses[:-1], poses[1:]) - true_inc
        e[:, 2] = wrap_angle(e[:, 2])
        err.append(e)
        for k in range(0, n, 7):
            for side_slip, cfg in models.items():
                q_across[side_slip].append(
                    wheel_increment(cfg, poses[k], poses[k + 1], dt)[1][1, 1]
                )
    e = np.concatenate(err)
    travel = np.tile(np.hypot(true_inc[:, 0], true_inc[:, 1]), 40)
    across, half_turn = e[:, 1], 0.5 * travel * e[:, 2]
    model_var, classic_var = q_across[False], q_across[True]
    rms = float(np.sqrt(np.mean(across**2)))
    assert rms > 1e-6  # there is an error to explain
    # It is the heading's: what is left is the wheels' biases and the encoder's ticks.
    assert np.sqrt(np.mean((across - half_turn) ** 2)) < 0.25 * rms
    # The model's variance is the error's (30,000 frames: a few % sampling error).
    assert 0.8 < np.mean(across**2) / np.mean(model_var) < 1.25
    assert np.mean(classic_var) > 100 * np.mean(across**2)


def test_scan_matcher_as_increments_keeps_the_covariance_a_covariance(room_run):
    """``experimental.slam.fusion.model: increment`` with the sweep's deskew: the step's
    motion is the fused one, not the wheels', so the sweep's slip
    (``experimental.slam.deskew.sweep_slip``) is not taken out of it. Taken out, the
    wheels' first-frame noise left the smaller fused covariance negative: hundreds of
    numerical events and the pose kilometres off."""
    _, cfg, run = room_run
    cfg = override(cfg, {"experimental.slam.fusion.model": "increment", "slam.workers": 1})
    deskew = cfg.experimental.slam.deskew
    assert deskew.sweep_slip and deskew.motion == "sweep"
    res = slam_frames(cfg, run.frames[:600], run.extrinsics)
    assert not [e for e in res.events if e["kind"] == "numerical"]
    assert np.all(np.linalg.eigvalsh(np.asarray(res.covs)) > 0)
    assert ate(res.truth, res.poses)["rmse"] < 0.005


def _sweep_slip_setup(info: float | None):
    """A filter at a pose, its deskew states started for a step whose sweep increment
    ``u1`` (noise ``q1``, over ``dt``) is the first of the motion to the next step,
    ``u1`` then ``rest``; ``info``: the states then known to this sigma (None: as
    started)."""
    from pcslam.ekf import EkfFilter
    from pcslam.ekf.models import compound, motion_noise
    from pcslam.slam import DeskewTwist, FrameStep

    cfg = DeskewConfig(motion="sweep", sweep_slip=True)
    filt = EkfFilter([1.0, 2.0, 0.3], np.diag([1e-4, 2e-4, 1e-6]))
    twist = DeskewTwist(cfg, filt, np.zeros(3))
    dt = 0.025
    u1, rest = np.array([0.0175, 0.0002, 0.012]), np.array([0.0524, 0.001, 0.035])
    q1 = motion_noise(u1, 0.006, 0.0, 0.0, 5e-5, 1e-4, (3.1e-5, 3.3e-5))
    q_rest = motion_noise(rest, 0.006, 0.0, 0.0, 5e-5, 1e-4, (3.1e-5, 3.3e-5))
    u, q = compound(u1, q1, rest, q_rest)
    st = FrameStep(0, None, None, u1, dt, None, None, None, False, True, 1, True, deskew_q=q1)
    twist.start(filt, st)
    np.testing.assert_allclose(twist.cov, np.diag([q1[0, 0], q1[2, 2]]) / dt**2)
    if info is not None:
        filt.renew(DeskewTwist.BLOCK, np.array([0.004, -0.03]), np.eye(2) * info**2)
    return filt, twist, (u1, q1, rest, q_rest, u, q, dt)


def test_sweep_slip_carried_into_the_motion_changes_nothing_while_the_scan_told_nothing():
    """``experimental.slam.deskew.sweep_slip``: the states start from the sweep
    increment's own noise, so
    before any observation the prediction through them (the first frame's along-track
    and heading noise out of ``q``, the states in through ``depends``) equals the plain
    compounding of the wheels', pose and covariance."""
    from pcslam.ekf.models import compound

    filt, twist, (u1, q1, rest, q_rest, u, q, dt) = _sweep_slip_setup(None)
    u_c, q_c, dep = twist.carry(filt, u, q, u1, q1)
    np.testing.assert_allclose(u_c, u, atol=1e-15)
    # the states carry the first frame's along-track and heading noise
    assert q_c[0, 0] < q[0, 0] - 0.9 * q1[0, 0] and q_c[2, 2] < q[2, 2] - 0.9 * q1[2, 2]
    pose, cov = filt.preview(u_c, q_c, dep)
    pose0, cov0 = compound(filt.pose, filt.pose_cov, u, q)
    np.testing.assert_allclose(pose, pose0, atol=1e-15)
    np.testing.assert_allclose(cov, cov0, rtol=1e-9, atol=1e-18)


def test_sweep_slip_known_from_the_scan_corrects_the_motion_and_takes_its_noise_out():
    """The states known (to 1e-9): the first increment moves by their mean times its
    time, and the prediction's covariance is the compounding of the first increment's
    lateral noise alone with the rest's."""
    from pcslam.ekf.models import compound, motion
    from pcslam.geometry.se2 import compose

    filt, twist, (u1, q1, rest, q_rest, u, q, dt) = _sweep_slip_setup(1e-9)
    u_c, q_c, dep = twist.carry(filt, u, q, u1, q1)
    e = filt.x[filt.layout.slice_of(twist.BLOCK)]
    np.testing.assert_allclose(
        u_c, compose(u1 - dt * np.array([e[0], 0.0, e[1]]), rest), atol=1e-15
    )
    lateral = np.zeros((3, 3))
    lateral[1, 1] = q1[1, 1]
    np.testing.assert_allclose(q_c, compound(u1, lateral, rest, q_rest)[1], rtol=1e-9, atol=1e-18)
    pose, cov = filt.preview(u_c, q_c, dep)
    np.testing.assert_allclose(pose, motion(filt.pose, u_c), atol=1e-15)
    np.testing.assert_allclose(cov, compound(filt.pose, filt.pose_cov, u_c, q_c)[1], rtol=1e-6)
    # Without sweep_slip, or a step whose scan the sweep did not deskew: nothing carried.
    twist.start(filt, None)
    assert twist.carry(filt, u, q, u1, q1) == (u, q, None)


def test_the_sweep_increment_is_the_next_spans_first_and_only_it_is_carried():
    """The schedule: a step's sweep increment (``deskew_u``, ``deskew_q``) is the first
    frame's own increment of the motion to the next step (``first_u``, ``first_q``),
    which :meth:`DeskewTwist.carry` takes it to be; with ``deskew.motion: last`` no
    step has a sweep increment, so ``sweep_slip`` has nothing to carry."""
    from helpers import slam_settings

    from pcslam.slam import schedule
    from pcslam.types import Frame, OdomSample

    stamps = 1e9 + np.arange(21) * 0.025
    poses = np.column_stack(
        [0.7 * (stamps - stamps[0]), 0.01 * np.sin(stamps), 0.3 * (stamps - stamps[0]) ** 2]
    )
    frames = [
        Frame(float(t), None, None, OdomSample(float(t), p))
        for t, p in zip(stamps, poses, strict=True)
    ]
    sts = list(
        schedule(slam_settings(experimental={"slam": {"deskew": {"motion": "sweep"}}}), frames)
    )
    steps = [st for st in sts if st.step]
    assert len(steps) == 6
    for st in steps[1:-1]:
        after = sts[st.k + 1]
        np.testing.assert_array_equal(st.deskew_u, after.first_u)
        np.testing.assert_array_equal(st.deskew_q, after.first_q)
        assert all(sts[j].first_u is after.first_u for j in range(st.k + 1, st.k + 5))
    assert steps[-1].deskew_q is None  # the last frame: no next one, its own increment
    last = slam_settings(experimental={"slam": {"deskew": {"motion": "last", "sweep_slip": True}}})
    assert all(st.deskew_q is None for st in schedule(last, frames))


def _assert_same_result(a, b):
    assert np.array_equal(a.stamps, b.stamps)
    assert np.array_equal(a.poses, b.poses) and np.array_equal(a.covs, b.covs)
    assert a.log.keys() == b.log.keys()
    for key in a.log:
        assert np.array_equal(a.log[key], b.log[key]), key
    assert a.landmarks == b.landmarks
    assert a.events == b.events
    assert np.array_equal(a.sightings, b.sightings)
    assert a.planes == b.planes


def test_parallel_front_end_is_bit_identical(room_run):
    import multiprocessing

    _, cfg, run = room_run
    frames = []
    for k, f in enumerate(run.frames[:300]):
        if k >= 200:  # an odometry jump: the workers must handle it as the filter does
            pose = f.odom.pose + np.array([2.0, 0.0, 0.0])
            f = dataclasses.replace(f, odom=dataclasses.replace(f.odom, pose=pose))
        frames.append(f)
    serial = slam_frames(override(cfg, slam={"workers": 1}), frames, run.extrinsics)
    done = []
    par = slam_frames(
        override(cfg, slam={"workers": 2}),
        iter(frames),  # consumed lazily
        run.extrinsics,
        total=len(frames),
        progress=lambda stage, d, t: done.append(d),
    )
    assert any(e["kind"] == "odometry" for e in par.events)
    _assert_same_result(serial, par)
    assert done and done[-1] == len(frames)
    assert not multiprocessing.active_children()
    # the kept inputs replay the same way
    from pcslam.slam import relocalise

    assert np.array_equal(
        relocalise(cfg, frames, run.extrinsics, serial),
        relocalise(cfg, frames, run.extrinsics, par),
    )


@pytest.mark.parametrize("workers", [2, 3])
def test_parallel_front_end_on_a_corridor_with_fused_odometry_and_skipped_steps(workers):
    from pcslam.worlds import get_world

    cfg = override(
        PcslamConfig(),
        {
            "slam.odometry": "fused",
            "experimental.slam.schedule.step_every": 2,
            "experimental.slam.schedule.update_every": 2,
        },
        world={"name": "corridor_loop"},
        simulate={"duration": 6},
    )
    run = simulate(get_world(cfg.world, 0), cfg)
    serial = slam_frames(override(cfg, slam={"workers": 1}), run.frames, run.extrinsics)
    # 2: the scan matching in a worker, the features here; 3: the features in a second one
    par = slam_frames(override(cfg, slam={"workers": workers}), run.frames, run.extrinsics)
    _assert_same_result(serial, par)
    assert par.log["filter_step"].sum() < len(run.frames)


def test_auto_workers_follow_the_cpus_and_the_run_length(monkeypatch):
    import os

    from pcslam.config import AUTO_WORKERS_MIN_FRAMES

    def slam_workers(setting, frames):
        return SlamConfig(workers=setting).processes(frames)

    assert slam_workers(3, 10) == 3 and slam_workers(1, None) == 1
    from pcslam import parallel

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    monkeypatch.setattr(parallel, "main_is_guarded", lambda: True)
    assert slam_workers("auto", None) == 2
    assert slam_workers("auto", AUTO_WORKERS_MIN_FRAMES) == 2
    assert slam_workers("auto", AUTO_WORKERS_MIN_FRAMES - 1) == 1
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0}, raising=False)
    assert slam_workers("auto", 10_000) == 1


def test_auto_workers_stay_serial_under_an_unguarded_main_script(monkeypatch, tmp_path):
    import sys
    import types

    from pcslam.parallel import main_is_guarded

    main = types.ModuleType("__main__")
    monkeypatch.setitem(sys.modules, "__main__", main)
    assert main_is_guarded()  # interactive: nothing to re-run
    script = tmp_path / "run_slam.py"
    script.write_text("from pcslam.pipeline import slam_frames\nslam_frames(...)\n")
    main.__file__ = str(script)
    assert not main_is_guarded()
    script.write_text("def main(): ...\n\nif __name__ == '__main__':\n    main()\n")
    assert main_is_guarded()
    main.__file__ = str(tmp_path / "gone.py")
    assert not main_is_guarded()


def test_front_end_parts_from_two_workers_make_one_result():
    """With slam.workers 3 one worker matches the scans and one extracts the features:
    the frame's result has the parts each made, and results of two frames never mix."""
    from pcslam.slam.frontend import FrontEndResult, MotionInput

    motion = MotionInput(np.ones(3), np.eye(3), np.zeros(3))
    obs = [(np.array([2.0, 0.1]), np.eye(2), None)]
    both = FrontEndResult(4, motion=motion).merged(FrontEndResult(4, obs=obs, extents=[None]))
    assert both.motion is motion and both.obs is obs and both.scan is None
    assert FrontEndResult(4, obs=obs).merged(FrontEndResult(4)).obs is obs  # nothing made
    with pytest.raises(PcslamError, match="frames 4 and 5"):
        FrontEndResult(4).merged(FrontEndResult(5))


def test_parallel_front_end_worker_failure_is_a_clear_error(room_run):
    import multiprocessing

    _, cfg, run = room_run
    frames = list(run.frames[:30])
    frames[8] = dataclasses.replace(frames[8], scan_h=None)  # a filter step; the worker chokes
    with pytest.raises(PcslamError, match="front-end worker"):
        slam_frames(override(cfg, slam={"workers": 2}), frames, run.extrinsics)
    assert not multiprocessing.active_children()


def test_office_observations_are_calibrated_against_the_true_walls():
    # What the filter is told about each observation (fit covariance + floor) against what
    # it is: scans deskewed with the true motion, lines and pillars compared with the true
    # walls and pillars seen from the true pose. A unit slip in the floor or the fit
    # covariance moves the mean NEES by orders of magnitude; a calibrated one sits near
    # its DoF (2), and the floor makes it conservative by a small factor (the same wall is
    # seen again and again from nearly the same pose: its errors are not independent).
    from pcslam.geometry.se2 import relative
    from pcslam.pipeline import truth_features
    from pcslam.slam import SlamLoop
    from pcslam.worlds import get_world

    cfg = override(
        PcslamConfig(), world={"name": "office"}, simulate={"duration": 12.0, "vertical": False}
    )
    world = get_world(cfg.world, cfg.world_seed)
    run = simulate(world, cfg)
    slam = SlamLoop.from_config(cfg, run.extrinsics)
    lines, points = truth_features(world)
    nees = {"line": [], "point": []}
    for prev, frame in zip(run.frames[:-1:4], run.frames[1::4], strict=True):
        u = relative(prev.truth.pose, frame.truth.pose)
        scan = slam.front.deskewed(frame, u, frame.stamp - prev.stamp)
        for z, R, model in slam.front.observe(scan)[0]:
            truths = lines if model is slam.front.line_model else points
            res = [model.residual(z, model.linearize(frame.truth.pose, t)[0]) for t in truths]
            r = min(res, key=lambda v: abs(v[0]) + 5.0 * abs(v[1]))
            if abs(r[0]) + 5.0 * abs(r[1]) < 0.3:
                nees[model.kind].append(float(r @ np.linalg.solve(R, r)))
    assert len(nees["line"]) > 200 and len(nees["point"]) > 10
    line, point = np.mean(nees["line"]), np.mean(nees["point"])
    assert 0.25 < line < 2.0, f"line observations' mean NEES {line:.2f} (2 DoF)"
    assert 0.1 < point < 2.0, f"pillar observations' mean NEES {point:.2f} (2 DoF)"


@pytest.mark.slow  # three SLAM runs, one with a worker: ~80 s (the estimator's unit
# tests, in test_icp.py, run in the default suite)
@pytest.mark.parametrize("icp_model", ["increment", "pose"])
def test_wheel_calibration_learns_the_simulated_wheels_errors(room_run, icp_model):
    """Wheels 3 % long and turning 1 deg per metre (the radii set as from_drift sets them,
    the track exact, so turns on the spot read 3 % long too): scan matching measures
    them, and the fused filter, using what it learned, ends nearer the truth than
    without (with the scan matcher as a pose; as increments, within 5 mm); serial and
    worker runs agree. With the scan matcher as increments (it
    teaches with the fused step) and as a pose (the filter predicts with the corrected
    wheels)."""
    from pcslam.sensors.odometry import WheelOdometry
    from pcslam.slam import SlamLoop

    world, cfg, _ = room_run
    scale, bias = 0.03, np.radians(1.0)
    drift = WheelOdometry.from_drift(
        scale_error=scale, heading_bias=bias, track_width=cfg.robot.track_width
    )
    cfg2 = override(
        cfg,
        {
            "experimental.slam.fusion.wheel_calibration": True,
            "experimental.slam.fusion.model": icp_model,
            "slam.workers": 1,
        },
        wheels={
            "left_radius_error": drift.left_radius_error,
            "right_radius_error": drift.right_radius_error,
            "track_error": 0.0,
        },
        simulate={"laps": 1},
    )
    run = simulate(world, cfg2)
    slam = SlamLoop.from_config(cfg2, run.extrinsics)
    res = slam.run(run.frames)
    # The least-squares estimate (the scan matcher's guess) and, with the scan matcher as
    # a pose, the filter's own, the calibration in its state.
    estimates = [slam.front.calibration.params]
    if icp_model == "pose":
        assert slam.wheel_estimate is not None
        estimates.append(slam.wheel_estimate[0])
    for got_scale, got_turn, got_bias in estimates:
        assert got_scale == pytest.approx(scale, abs=0.006)
        assert got_bias == pytest.approx(bias, abs=np.radians(0.3))
        # Both wheels 3 % long turn 3 % too far on the spot as well.
        assert got_turn == pytest.approx(scale, abs=0.01)
    assert any("wheel calibration" in ev["message"] for ev in res.events)
    plain = slam_frames(
        override(cfg2, {"experimental.slam.fusion.wheel_calibration": False}),
        run.frames,
        run.extrinsics,
    )
    est = ate(res.truth, res.poses)["rmse"]
    if icp_model == "pose":
        assert est < ate(plain.truth, plain.poses)["rmse"]
    else:
        # As increments the scans carry the room's motion: the calibration moves the ATE
        # by a few tenths of a millimetre either way; the bound is where a covariance
        # gone negative (the sweep's slip taken out of the fused motion) lands far off.
        assert est < 0.005
    par = slam_frames(override(cfg2, slam={"workers": 2}), run.frames, run.extrinsics)
    np.testing.assert_array_equal(par.poses, res.poses)


def test_jitter_estimate_recovers_a_white_registration_error():
    """Increments of a pose with white error J = S C S (S = diag(sqrt(lambda)), a factor
    per axis): their change from scan to scan gives each lambda back, and a direction the
    scans do not constrain (C huge, the error zero there, as a registration that stays at
    the wheel guess) keeps its initial factor and biases nothing. Nor does the robot's
    own motion changing from one registration to the next (here a sway across of 5 cm per
    step at its fastest, as registrations 100 ms apart see it: differenced once, it alone
    would add ~50 % at lambda = 2)."""
    from pcslam.slam.states import JitterEstimate, _mapped

    rng = np.random.default_rng(3)
    cov = np.diag([1.0, 2e-6, 1e-7])  # x unconstrained (1 m sd per step): left out
    for lam in ((2.0, 25.0), (25.0, 2.0), (4.0, 4.0)):
        est = JitterEstimate(initial=5.0, window=500)
        j_cov = np.diag([0.0, lam[0] * cov[1, 1], lam[1] * cov[2, 2]])
        err = rng.multivariate_normal(np.zeros(3), j_cov, size=3001)
        t = np.linspace(0, 30, 3001)
        sway = 0.05 * np.sin(2.0 * np.pi * np.arange(3001) / 60.0)
        true = np.column_stack([0.02 + 0.001 * np.sin(t), sway, 0.01 * np.cos(0.3 * t)])
        for k in range(1, 3001):
            value = est.update(true[k] + err[k] - err[k - 1], cov)
        assert value[0] == 5.0
        assert value[1:] == pytest.approx(lam, rel=0.15)
        np.testing.assert_allclose(
            _mapped(np.eye(3), cov, value), np.sqrt(np.outer(value, value)) * cov
        )
    fixed = JitterEstimate(initial=7.0, window=0)
    np.testing.assert_array_equal(fixed.update(np.ones(3), cov), 7.0)


def _pose_odometry_run(cfg, offsets):
    """A robot standing still at the origin, the scan matcher's pose there plus
    ``offsets[k]`` (m along x) at step k; returns the odometry frame's x offset and the
    robot's x estimate after each step, and the re-anchoring events."""
    from pcslam.ekf import EkfFilter
    from pcslam.odometry.icp import IcpIncrement
    from pcslam.slam import IcpPose, PoseOdometry

    filt = EkfFilter(np.zeros(3), np.diag([1e-6, 1e-6, 1e-8]))
    odo = PoseOdometry(cfg)
    odo.start(filt)
    cov = np.diag([1e-6, 1e-6, 1e-8])
    q = np.diag([1e-6, 1e-6, 1e-8])
    frames, robots, events = [], [], []
    for k, off in enumerate(offsets):
        inc = IcpIncrement(np.zeros(3), cov, 500, 0.01, 1.0, "ok", np.zeros(3))
        filt.predict(np.zeros(3), q)
        odo.step(filt, IcpPose(inc, np.array([off, 0.0, 0.0])), q, 1, k, events)
        frames.append(float(filt.x[filt.layout.slice_of(PoseOdometry.BLOCK)][0]))
        robots.append(float(filt.pose[0]))
    return np.array(frames), np.array(robots), [e for e in events if "re-anchored" in e["message"]]


def test_pose_model_drift_is_per_axis_of_the_robot_frame():
    """experimental.slam.fusion.pose_drift (along x, across, heading): the odometry
    frame's random walk
    is the increment covariance scaled per axis of the robot frame, so with the robot
    turned a quarter from where the scan matcher started, the frame's x takes the
    across factor and its y the along one; one number scales all three alike."""
    from pcslam.ekf import EkfFilter
    from pcslam.odometry.icp import IcpIncrement
    from pcslam.slam import IcpPose, PoseOdometry

    cov = np.diag([4e-6, 1e-6, 1e-8])
    seen = {}
    for drift in ((0.2, 0.01, 0.1), 0.1):
        filt = EkfFilter(np.zeros(3), np.diag([1e-6, 1e-6, 1e-8]))
        odo = PoseOdometry(FusionConfig(pose_drift=drift, pose_adapt=0))
        odo.start(filt)
        diffused = []
        filt.diffuse = lambda lm_id, Q, d=diffused: d.append(np.array(Q))
        inc = IcpIncrement(np.zeros(3), cov, 500, 0.01, 1.0, "ok", np.zeros(3))
        turn = np.array([0.0, 0.0, np.pi / 2])  # the wheels turn the robot to face +y
        filt.predict(turn, np.eye(3) * 1e-8)
        odo.step(filt, IcpPose(inc, turn), np.eye(3) * 1e-8, 2, 0, [])
        seen[drift if isinstance(drift, float) else "axes"] = np.diag(diffused[0])
    # the frame sits at the start (zero), the robot at the origin facing its +y: the
    # frame's x is the robot's across, its y the robot's along; two frames spanned
    np.testing.assert_allclose(seen["axes"], 2 * np.array([0.01 * 1e-6, 0.2 * 4e-6, 0.1 * 1e-8]))
    np.testing.assert_allclose(seen[0.1], 2 * 0.1 * np.array([1e-6, 4e-6, 1e-8]))


def test_pose_model_drift_follows_the_distance_driven_when_asked():
    """experimental.slam.fusion.pose_drift_travel: the frame's random walk per step is
    pose_drift's times the distance the scan matcher moved over the metres per frame
    given, at most all of it and at a standstill a tenth; 0 (the default) keeps it per
    scan."""
    from pcslam.ekf import EkfFilter
    from pcslam.odometry.icp import IcpIncrement
    from pcslam.slam import STANDSTILL_DRIFT, IcpPose, PoseOdometry

    cov = np.diag([4e-6, 1e-6, 1e-8])

    def diffused(travel: float, moved: float) -> np.ndarray:
        filt = EkfFilter(np.zeros(3), np.diag([1e-6, 1e-6, 1e-8]))
        odo = PoseOdometry(FusionConfig(pose_drift_travel=travel, pose_adapt=0))
        odo.start(filt)
        out = []
        filt.diffuse = lambda lm_id, Q: out.append(np.diag(Q))
        step = np.array([moved, 0.0, 0.0])  # 4 frames' motion, along the robot's x
        inc = IcpIncrement(step, cov, 500, 0.01, 1.0, "ok", step)
        filt.predict(step, np.eye(3) * 1e-8)
        odo.step(filt, IcpPose(inc, step), np.eye(3) * 1e-8, 4, 0, [])
        return out[0]

    at_rest = diffused(0.0, 0.0)
    np.testing.assert_allclose(at_rest, 4 * np.array([0.1 * 4e-6, 0.008 * 1e-6, 0.01 * 1e-8]))
    # 2 cm a frame is full speed; beyond it the drift stays per scan
    rest = STANDSTILL_DRIFT
    for moved, share in ((0.2, 1.0), (0.08, 1.0), (0.04, 0.5), (0.004, rest), (0.0, rest)):
        np.testing.assert_allclose(diffused(0.02, moved), share * diffused(0.0, moved))
    with pytest.raises(Exception, match="pose_drift_travel"):
        FusionConfig(pose_drift_travel=-0.01)


@pytest.mark.parametrize("order", ["after_landmarks", "before_landmarks"])
def test_scan_pose_is_gated_against_the_walls_when_it_updates_after_them(order):
    """experimental.slam.fusion.pose_update: the scan matcher's pose, 6 mrad off in
    heading, enters a
    step whose heading the wheels leave 3 mrad uncertain, beside a wall the map knows
    well. Gated before the wall's update it passes (d2 ~ 4 on 3 DoF) and pulls the
    heading off; after it, the wall has pinned the heading and the gate skips the pose."""
    from pcslam.ekf import EkfFilter
    from pcslam.ekf.models import LineModel
    from pcslam.odometry.icp import IcpIncrement
    from pcslam.slam import IcpPose, PoseOdometry

    cfg = FusionConfig(pose_update=order, pose_adapt=0, pose_jitter=1.0)
    filt = EkfFilter(np.zeros(3), np.diag([1e-10, 1e-10, 1e-12]))
    odo = PoseOdometry(cfg)
    odo.start(filt)
    wall = filt.add_landmark([2.0, 0.0], np.diag([1e-8, 1e-10]), "line")  # x = 2
    inc = IcpIncrement(
        np.zeros(3), np.diag([1e-8, 1e-8, 0.0005**2]), 500, 0.01, 1.0, "ok", np.zeros(3)
    )
    q = np.diag([1e-10, 1e-10, 0.003**2])
    events = []
    defer = order == "after_landmarks"
    filt.predict(np.zeros(3), q)
    odo.step(filt, IcpPose(inc, np.array([0.0, 0.0, 0.006])), q, 1, 0, events, defer=defer)
    assert (abs(filt.pose[2]) < 1e-9) == defer  # deferred: nothing applied yet
    filt.update(wall, np.array([2.0, 0.0]), np.diag([1e-6, 0.0003**2]), LineModel())
    odo.update(filt, events)
    skipped = [e for e in events if "skipped" in e["message"]]
    if defer:
        assert len(skipped) == 1 and abs(filt.pose[2]) < 0.5e-3
    else:
        assert not skipped and filt.pose[2] > 1e-3


def test_pose_model_reanchors_only_on_a_lasting_disagreement():
    """Scan poses the gate rejects are skipped; the frame is re-anchored (the estimate's
    error of the moment kept for good) only at experimental.slam.fusion.reanchor_after
    rejections in a row: outliers in twos and threes, as rough walls give, leave it
    where it was, and a real jump of the scan matcher (1 m, from then on) is taken up
    once it lasts."""
    cfg = FusionConfig(pose_adapt=0, pose_jitter=1.0)
    assert cfg.reanchor_after == 10
    blips = np.zeros(60)
    blips[[10, 11, 12, 30, 31]] = 0.5  # outliers, three and two in a row
    frame, robot, anchored = _pose_odometry_run(cfg, blips)
    assert not anchored
    assert np.abs(frame).max() < 1e-3 and np.abs(robot).max() < 1e-3
    # The old rule (the second rejection in a row) took the first pair in: the frame
    # jumped by the outlier and the robot stayed, so the next good poses disagree.
    frame2, _, anchored2 = _pose_odometry_run(
        FusionConfig(pose_adapt=0, pose_jitter=1.0, reanchor_after=2), blips
    )
    assert anchored2 and abs(frame2[11] - 0.5) < 1e-3
    jump = np.where(np.arange(60) >= 20, 1.0, 0.0)
    frame, robot, anchored = _pose_odometry_run(cfg, jump)
    # the jump starts at step 20; its reanchor_after-th rejection re-anchors
    assert len(anchored) == 1 and anchored[0]["step"] == 20 + cfg.reanchor_after - 1
    assert abs(frame[-1] - 1.0) < 1e-3 and np.abs(robot).max() < 1e-3


def test_pose_model_runs_the_same_serially_in_workers_and_in_relocalisation(room_run):
    """experimental.slam.fusion.model 'pose': the scan matcher's odometry frame is three
    states of the
    filter, never a landmark; a worker process gives the same result; the relocalisation
    estimates the frame with the robot against the fixed map."""
    from pcslam.slam import relocalise

    _, cfg, run = room_run
    cfg = override(
        cfg, {"experimental.slam.fusion.model": "pose", "experimental.slam.fusion.pose_adapt": 200}
    )
    frames = run.frames[:500]
    serial = slam_frames(override(cfg, slam={"workers": 1}), frames, run.extrinsics)
    par = slam_frames(override(cfg, slam={"workers": 2}), frames, run.extrinsics)
    _assert_same_result(serial, par)
    assert all(lm["type"] in ("line", "point") and lm["id"] >= 0 for lm in serial.landmarks)
    assert serial.log["n_landmarks"][-1] == len(serial.landmarks)
    # Better than the wheels with the landmarks over the two laps. In the first 500
    # frames, with the walls all in view, both are within 2 % of 1 mm either way.
    one = override(cfg, slam={"workers": 1})
    whole = slam_frames(one, run.frames, run.extrinsics)
    wheels = slam_frames(override(one, slam={"odometry": "wheels"}), run.frames, run.extrinsics)
    est = ate(whole.truth, whole.poses)["rmse"]
    assert est < 0.03 and est < 0.9 * ate(wheels.truth, wheels.poses)["rmse"]
    # the scan matcher took part: the weight of the scans on the robot is logged
    assert np.asarray(serial.log["scan_weight"])[:, 2].mean() > 0.1
    again = relocalise(cfg, frames, run.extrinsics, dataclasses.replace(serial, inputs=None))
    np.testing.assert_array_equal(relocalise(cfg, frames, run.extrinsics, serial), again)
    assert ate(serial.truth, again)["rmse"] < 0.05


def test_follow_guess_auto_is_off_only_where_the_filter_holds_the_calibration():
    """experimental.scan_matching.follow_guess_sigma 'auto': where the filter predicts
    with the wheels and holds
    their calibration in its state, a registered pose that follows the wheel guess along
    a blind direction would be the wheels counted twice, so the scan matcher does not;
    elsewhere (the scan matcher alone, the calibration as a correction) it does; a
    number is kept."""
    from pcslam.config import AUTO_FOLLOW_GUESS_SIGMA
    from pcslam.slam import SlamLoop

    def sigma(changes=None):
        slam = SlamLoop.from_config(override(PcslamConfig(), changes), {})
        return slam.front.icp_factory().follow_guess_sigma

    fusion = "experimental.slam.fusion."
    assert sigma() == 0.0
    assert sigma({fusion + "wheel_calibration_model": "correction"}) == AUTO_FOLLOW_GUESS_SIGMA
    assert sigma({fusion + "model": "increment"}) == AUTO_FOLLOW_GUESS_SIGMA
    assert sigma({"slam.odometry": "icp"}) == AUTO_FOLLOW_GUESS_SIGMA
    assert sigma({"experimental.scan_matching.follow_guess_sigma": 0.05}) == 0.05
    with pytest.raises(PcslamError):
        override(PcslamConfig(), {"experimental.scan_matching.follow_guess_sigma": -1.0})


@pytest.mark.parametrize("sigma", [None, (0.02, 0.03, 0.004)], ids=["default", "set"])
def test_first_pose_covariance_is_the_configured_initial_sigma(room_run, sigma):
    """experimental.slam.motion.initial_pose_sigma is the first pose's sigma: near zero
    by default (the map's
    frame is the first pose's), and what a config sets otherwise."""
    world, cfg, run = room_run
    if sigma is not None:
        cfg = override(cfg, {"experimental.slam.motion.initial_pose_sigma": list(sigma)})
    want = np.square(cfg.experimental.slam.motion.initial_pose_sigma)
    res = slam_frames(cfg, run.frames[:3], run.extrinsics)
    if cfg.slam.backend == "graph":  # the graph's poses: its prior on the first
        want = want + np.diag(PRIOR_WIDENING)
    np.testing.assert_allclose(np.diag(res.covs[0]), want, rtol=1e-12)
    np.testing.assert_allclose(res.covs[0] - np.diag(want), 0.0, atol=1e-18)
    assert np.all(np.sqrt(want) < 1e-4) == (sigma is None)
    with pytest.raises(ValueError):
        MotionConfig(initial_pose_sigma=(0.0, 0.01, 0.01))


def test_alpha_trans_auto_is_small_only_where_the_wheels_are_calibrated():
    """experimental.slam.motion.alpha_trans 'auto': the wheels' white noise is small
    only where the wheel
    calibration takes their scale error out (fused with wheel_calibration); with the
    wheels alone, or the calibration off, it must cover that error; a number is kept."""
    from helpers import slam_settings

    from pcslam.config import AUTO_ALPHA_TRANS

    def alpha_trans(changes=None):
        return slam_settings(changes).motion.alpha_trans

    small, large = AUTO_ALPHA_TRANS
    assert small < large
    assert alpha_trans() == small
    assert alpha_trans({"slam.odometry": "wheels"}) == large
    assert alpha_trans({"experimental.slam.fusion.wheel_calibration": False}) == large
    assert alpha_trans({"experimental.slam.motion.alpha_trans": 0.015}) == 0.015
    with pytest.raises(ValueError):
        MotionConfig(alpha_trans=-0.1)


@pytest.mark.parametrize("turn_sigmas", [None, 0.0], ids=["default", "no-deadband"])
def test_wheel_states_learn_no_turn_scale_from_straight_driving(monkeypatch, turn_sigmas):
    """Straight driving with the wheels' heading noise, a scan matcher's pose updating:
    the turn-scale state has nothing to learn and stays near zero. Its Jacobian column is
    the noisy turn itself; used below its own noise (no deadband), every update pulls the
    estimate towards shrinking that noise and it runs away (errors in the regressor)."""
    import math

    from pcslam.ekf import EkfFilter, OdometryFrameModel
    from pcslam.ekf.models import motion_noise
    from pcslam.geometry.se2 import compose
    from pcslam.slam import WheelStates

    if turn_sigmas is not None:
        monkeypatch.setattr(WheelStates, "TURN_SIGMAS", turn_sigmas)
    rng = np.random.default_rng(11)
    cfg = FusionConfig()
    model = OdometryFrameModel()
    f = EkfFilter(np.zeros(3), np.diag([1e-8, 1e-8, 1e-10]))
    fid = f.augment(np.zeros(3), np.eye(3) * 1e-12, model)
    wheels = WheelStates(cfg, f)
    truth = np.zeros(3)
    J = np.diag([0.002, 0.002, 0.0005]) ** 2
    for _ in range(600):
        u_true = np.array([0.05, 0.0, 0.0])
        truth = compose(truth, u_true)
        q = motion_noise(u_true, 0.006, 0.08, 0.028, 1e-4)
        raw = u_true + rng.multivariate_normal(np.zeros(3), q)
        u, depends = wheels.input(f, raw, q)
        f.predict(u, q, depends)
        f.diffuse(fid, 1e-10 * np.eye(3))
        z = compose(truth, rng.multivariate_normal(np.zeros(3), J))
        c, s = math.cos(z[2]), math.sin(z[2])
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        assert f.update(fid, z, rot @ J @ rot.T, model).applied
    mean, cov = wheels.estimate(f)
    turn, sd = mean[1], math.sqrt(cov[1, 1])
    if turn_sigmas is None:
        assert abs(turn) < 0.01, (turn, sd)
    else:
        assert turn > 0.1, (turn, sd)  # what the deadband prevents


def test_graph_back_end_closes_the_room_s_second_lap(room_run):
    """slam.backend 'graph': the filter's keyframes in a pose graph; the second lap closes
    loops onto the first, and the graph's path is as good as the filter's."""
    _, cfg, run = room_run
    ekf = slam_frames(
        override(cfg, slam={"workers": 1, "backend": "ekf"}), run.frames, run.extrinsics
    )
    res = slam_frames(
        override(cfg, slam={"workers": 1, "backend": "graph"}), run.frames, run.extrinsics
    )
    graph = [e for e in res.events if e["kind"] == "graph"]
    assert len(graph) == 1 and "'loop_closures': 0" not in graph[0]["message"]
    # The graph feeds nothing back: the filter's estimate is the filter alone's, to the
    # rounding of its covariance passes (whose sums the clone's rows regroup).
    np.testing.assert_allclose(res.log["filter_poses"], ekf.poses, rtol=0, atol=1e-12)
    np.testing.assert_allclose(res.log["filter_covs"], ekf.covs, rtol=1e-9, atol=1e-18)
    assert np.all(np.isfinite(res.poses))
    # The run's covariances are the graph's own (the keyframes' marginals composed with
    # the motion since them), not the filter's.
    assert res.covs.shape == ekf.covs.shape and not np.allclose(res.covs, ekf.covs)
    assert np.all(np.linalg.eigvalsh(res.covs) > 0)
    graph_ate, ekf_ate = ate(res.truth, res.poses)["rmse"], ate(ekf.truth, ekf.poses)["rmse"]
    assert graph_ate < max(1.5 * ekf_ate, 0.005)


def test_reach_is_the_distance_from_the_laser_to_all_a_landmark_was_seen_over():
    from pcslam.slam.reach import Reach

    reach = Reach(mount=(0.5, 0.0, np.pi / 2))  # the laser 0.5 m ahead, facing left
    # The laser's (2, -1)..(2, 1) is the base's x 1.5 ... -0.5 at y 2: seen from x = 0
    # and from x = 10, the wall's box spans x -0.5 ... 11.5.
    reach.seen(7, np.zeros(3), np.array([[2.0, -1.0], [2.0, 1.0]]))
    reach.seen(7, np.array([10.0, 0.0, 0.0]), np.array([[2.0, -1.0], [2.0, 1.0]]))
    reach.seen(8, np.zeros(3), np.array([[1.0, 0.0], [1.0, 0.5]]))  # x 0 ... 0.5 at y 1
    # From the base at (5, 0) the laser is 2 m from the wall's nearest part.
    assert reach.beyond(np.array([5.0, 0.0, 0.0]), 2.0) == [8]
    assert reach.beyond(np.array([5.0, 0.0, 0.0]), 1.9) == [7, 8]
    # The laser, not the base, must be within reach: the base at (-1.5, 0) is 1.8 m from
    # landmark 8, its laser 1.41 m.
    assert 8 not in reach.beyond(np.array([-1.5, 0.0, 0.0]), 1.5)
    reach.forget([7])
    assert reach.beyond(np.array([100.0, 0.0, 0.0]), 1.0) == [8]


def test_graph_back_end_lets_landmarks_out_of_reach_go(room_run):
    """Beside the graph the filter is local: a wall seen nowhere within the features'
    reach of the robot leaves the filter for the map, and is mapped again when the robot
    comes back; the map keeps both, each where the wall is, and the path stays good."""
    import ast

    world, cfg, run = room_run
    near = override(cfg, slam={"workers": 1}, experimental={"features": {"max_range": 3.5}})
    res = slam_frames(override(near, slam={"backend": "graph"}), run.frames, run.extrinsics)
    ekf = slam_frames(override(near, slam={"backend": "ekf"}), run.frames, run.extrinsics)
    (graph,) = [e["message"] for e in res.events if e["kind"] == "graph"]
    retired = ast.literal_eval(graph[len("pose graph: ") :])["landmarks_retired"]
    # The room's end walls are 8 m from the far end of the route: gone on each lap.
    assert retired >= 2
    ids = [lm["id"] for lm in res.landmarks]
    assert len(ids) == len(set(ids)) and len(ids) > len(ekf.landmarks)
    truth = unique_lines(world.section(0.3))
    for lm in res.landmarks:
        assert lm["type"] == "line"
        rho, alpha = lm["params"]["rho"], lm["params"]["alpha"]
        d = np.abs(truth[:, 0] - rho) + np.abs(wrap_angle(truth[:, 1] - alpha))
        j = int(np.argmin(d))
        assert abs(truth[j, 0] - rho) < 0.05 and abs(wrap_angle(truth[j, 1] - alpha)) < 0.02
    graph_ate, ekf_ate = ate(res.truth, res.poses)["rmse"], ate(ekf.truth, ekf.poses)["rmse"]
    assert graph_ate < max(1.5 * ekf_ate, 0.005)
    # The filter alone keeps every landmark: each wall once.
    assert len(ekf.landmarks) == len(truth)


def test_a_metre_between_scans_is_motion_and_a_teleport_is_a_jump():
    """The odometry-jump gate is by time: 1.5 m between scans a second apart is driving,
    the same 1.5 m in 25 ms is not."""
    from helpers import slam_settings

    from pcslam.slam.schedule import wheel_increment

    cfg = slam_settings()
    step = np.array([1.5, 0.1, 0.4])
    u, _, note, jump = wheel_increment(cfg, np.zeros(3), step, 1.0)
    assert not jump and note is None and np.allclose(u, step)
    u, _, note, jump = wheel_increment(cfg, np.zeros(3), step, 0.025)
    assert jump and "jump" in note and np.allclose(u, 0.0)


def test_wheel_noise_learns_how_much_noisier_the_wheels_are():
    """The wheels slip three times the model's sigma along the track and in heading, as
    modelled across it: the scan matcher's increments tell, axis by axis; an axis the
    scans leave blind teaches nothing."""
    from pcslam.slam.states import WheelNoise

    rng = np.random.default_rng(3)
    q = np.diag([4e-6, 1e-8, 2e-6])  # the model's noise of one step
    c = np.diag([1e-8, 1e-10, 1e-8])  # the registration's
    truth = np.array([9.0, 1.0, 9.0])
    noise = WheelNoise(400)
    for _ in range(3000):
        scan = rng.normal(size=3) * 0.01
        wheels = scan + rng.normal(size=3) * np.sqrt(truth * np.diag(q) + np.diag(c))
        noise.update(wheels, q, scan, c)
    assert np.allclose(noise.value[[0, 2]], 9.0, rtol=0.25), noise.value
    assert 1.0 <= noise.value[1] < 1.3, noise.value
    widened = noise.scaled(q)
    assert np.allclose(np.diag(widened), np.diag(q) * noise.value)
    blind = WheelNoise(400)
    for _ in range(200):
        blind.update(np.array([0.1, 0.0, 0.0]), q, np.zeros(3), np.diag([1.0, 1e-10, 1.0]))
    assert blind.value[0] == 1.0 and blind.value[2] == 1.0
