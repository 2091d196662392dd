"""Trajectory evaluation: ATE / RPE against evo on the same TUM files, time association,
an analytic RPE, and ``evaluate_run`` / ``pcslam evaluate`` on a tiny SLAM run folder."""

import inspect
import json
import shutil

import numpy as np
import pytest

from pcslam import PcslamError
from pcslam.cli import main
from pcslam.evaluation import associate, ate, path_length, rpe
from pcslam.evaluation.report import evaluate_run
from pcslam.geometry.se2 import compose
from pcslam.io.trajectory import read_tum, write_tum

# ---------------------------------------------------------------------- TUM file pair


def _planar_pair(tmp_path, *, offset=True):
    """A curvy reference and an estimate with drift, noise, missing poses and time jitter.

    Returns the paths of the reference and the estimate TUM files.
    """
    rng = np.random.default_rng(0)
    k = 600
    stamps = 100.0 + 0.05 * np.arange(k)
    inc = np.column_stack([np.full(k, 0.06), np.zeros(k), 0.03 * np.sin(0.01 * np.arange(k))])
    ref = np.zeros((k, 3))
    est = np.zeros((k, 3))
    est[0] = (0.3, -0.2, 0.1) if offset else 0.0
    for i in range(1, k):
        ref[i] = compose(ref[i - 1], inc[i])
        noisy = inc[i] * (1.02, 1.0, 1.0) + rng.normal(0, [0.003, 0.003, 0.002]) + (0, 0, 4e-4)
        est[i] = compose(est[i - 1], noisy)
    keep = np.sort(rng.choice(k, size=int(0.9 * k), replace=False))
    est_stamps = stamps[keep] + rng.uniform(-0.004, 0.004, keep.size)
    ref_file = write_tum(tmp_path / "ref.tum", stamps, ref)
    est_file = write_tum(tmp_path / "est.tum", est_stamps, est[keep])
    return ref_file, est_file


def _ours(ref_file, est_file, max_dt=0.01):
    rs, rp = read_tum(ref_file)
    es, ep = read_tum(est_file)
    i_ref, i_est = associate(rs, es, max_dt)
    return rp[i_ref], ep[i_est]


def _evo(ref_file, est_file, max_dt=0.01):
    from evo.core import sync
    from evo.tools import file_interface

    ref = file_interface.read_tum_trajectory_file(str(ref_file))
    est = file_interface.read_tum_trajectory_file(str(est_file))
    return sync.associate_trajectories(ref, est, max_diff=max_dt)


def _evo_ape(ref, est, align=False):
    import copy

    from evo.core import metrics

    est = copy.deepcopy(est)
    if align:
        est.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, est))
    return ape.get_statistic(metrics.StatisticsType.rmse)


def _evo_rpe(ref, est, relation, delta=1.0, from_reference=False):
    from evo.core import metrics

    kw = {"pairs_from_reference": True} if from_reference else {}
    r = metrics.RPE(relation, delta=delta, delta_unit=metrics.Unit.meters, all_pairs=False, **kw)
    r.process_data((ref, est))
    return r.get_statistic(metrics.StatisticsType.rmse), len(r.error)


def test_ate_matches_evo_ape(tmp_path):
    pytest.importorskip("evo")
    ref_file, est_file = _planar_pair(tmp_path)
    ref, est = _ours(ref_file, est_file)
    evo_ref, evo_est = _evo(ref_file, est_file)
    assert len(ref) == evo_ref.num_poses == evo_est.num_poses
    assert np.allclose(ref[:, :2], evo_ref.positions_xyz[:, :2], atol=0)
    unaligned = ate(ref, est)["rmse"]
    aligned = ate(ref, est, align=True)["rmse"]
    assert aligned < unaligned / 2  # the start offset is what alignment removes
    assert unaligned == pytest.approx(_evo_ape(evo_ref, evo_est), abs=1e-6)
    assert aligned == pytest.approx(_evo_ape(evo_ref, evo_est, align=True), abs=1e-6)


def test_rpe_matches_evo_rpe(tmp_path):
    pytest.importorskip("evo")
    from evo.core.metrics import PoseRelation

    ref_file, est_file = _planar_pair(tmp_path, offset=False)
    ref, est = _ours(ref_file, est_file)
    evo_ref, evo_est = _evo(ref_file, est_file)
    # evo spaces the pairs along the estimate unless told to use the reference
    ours = rpe(ref, est, delta=1.0, unit="m", pairs_from="estimate")
    rmse, n = _evo_rpe(evo_ref, evo_est, PoseRelation.translation_part)
    assert ours["pairs"] == n > 20
    assert ours["rmse"] == pytest.approx(rmse, abs=1e-6)
    rot, _ = _evo_rpe(evo_ref, evo_est, PoseRelation.rotation_angle_deg)
    assert ours["rot_rmse_deg"] == pytest.approx(rot, abs=1e-5)
    if (
        "pairs_from_reference"
        in inspect.signature(__import__("evo.core.metrics", fromlist=["RPE"]).RPE).parameters
    ):
        ours = rpe(ref, est, delta=1.0, unit="m")
        rmse, n = _evo_rpe(evo_ref, evo_est, PoseRelation.translation_part, from_reference=True)
        assert ours["pairs"] == n
        assert ours["rmse"] == pytest.approx(rmse, abs=1e-6)


def test_associate_matches_evo(tmp_path):
    pytest.importorskip("evo")
    from evo.core.sync import matching_time_indices

    rng = np.random.default_rng(3)
    a = np.sort(rng.uniform(0, 10, 300))
    b = np.sort(rng.uniform(0, 10, 500))
    ia, ib = associate(a, b, 0.01)
    ea, eb = matching_time_indices(a, b, 0.01)
    assert ia.tolist() == ea and ib.tolist() == eb


# ---------------------------------------------------------------------- associate / rpe


def test_associate_nearest_within_max_dt():
    a = np.array([0.0, 0.1, 0.2, 0.3])
    b = np.array([0.004, 0.105, 0.26, 0.3009, 0.5])
    ia, ib = associate(a, b, 0.01)
    assert ia.tolist() == [0, 1, 3] and ib.tolist() == [0, 1, 3]
    ib2, ia2 = associate(b, a, 0.01)  # symmetric: the shorter one leads either way
    assert ia2.tolist() == [0, 1, 3] and ib2.tolist() == [0, 1, 3]
    # a tie takes the earlier stamp; unsorted input maps back to the caller's indices
    assert associate([0.5], [0.6, 0.4], 0.2)[1].tolist() == [1]
    perm = np.array([4, 2, 0, 3, 1])
    ia, ib = associate(a, b[perm], 0.01)
    assert ia.tolist() == [0, 1, 3] and perm[ib].tolist() == [0, 1, 3]
    assert associate(a, b + 5.0, 0.01)[0].size == 0
    assert associate([], b, 0.01)[0].size == 0


def test_rpe_of_a_constant_heading_drift():
    # 0.125 m steps (exact in binary: 8 steps are exactly 1 m), the estimate turning by
    # c per step where the reference runs straight: every 1 m pair has the same error.
    d, c, k = 0.125, np.radians(0.5), 81
    ref = np.column_stack([d * np.arange(k), np.zeros(k), np.zeros(k)])
    est = np.zeros((k, 3))
    for i in range(1, k):
        est[i] = compose(est[i - 1], (d, 0.0, c))
    m = np.arange(8)
    px, py = d * np.cos(m * c).sum(), d * np.sin(m * c).sum()
    expected = np.hypot(px - 1.0, py)
    out = rpe(ref, est, delta=1.0)
    assert out["pairs"] == 10
    assert out["rmse"] == pytest.approx(expected, rel=1e-9)
    assert out["max"] == pytest.approx(expected, rel=1e-9)
    assert out["rot_rmse_deg"] == pytest.approx(np.degrees(8 * c), rel=1e-9)
    assert out["length_m"] == pytest.approx(1.0)
    assert out["drift_pct"] == pytest.approx(100 * expected, rel=1e-9)
    assert out["rot_drift_deg_per_m"] == pytest.approx(np.degrees(8 * c), rel=1e-9)
    # the same pairs by frame count and by time (1 s per metre here)
    assert rpe(ref, est, delta=8, unit="frames")["rmse"] == pytest.approx(expected, rel=1e-9)
    stamps = d * np.arange(k)
    assert rpe(ref, est, stamps, delta=1.0, unit="s")["pairs"] == 10
    # per 10 m: one pair; a path shorter than delta has none
    assert rpe(ref, est, delta=10.0)["pairs"] == 1
    short = rpe(ref, est, delta=11.0)
    assert short["pairs"] == 0 and np.isnan(short["rmse"])
    assert rpe(ref, ref, delta=1.0)["rmse"] == 0.0
    assert path_length(ref)[-1] == pytest.approx(10.0)


def test_rpe_rejects_bad_arguments():
    p = np.zeros((5, 3))
    with pytest.raises(ValueError, match="delta"):
        rpe(p, p, delta=0.0)
    with pytest.raises(ValueError, match="unit"):
        rpe(p, p, delta=1.0, unit="km")
    with pytest.raises(ValueError, match="stamps"):
        rpe(p, p, delta=1.0, unit="s")
    with pytest.raises(ValueError, match="same k"):
        rpe(p, p[:3], delta=1.0)


# ---------------------------------------------------------------------- a run folder


@pytest.fixture(scope="module")
def slam_run(tmp_path_factory):
    """A 5 s SLAM run on the random world from its bag (as ``pcslam run`` reads it: the
    bag's real-date stamps): its folder, the result, and the bag."""
    from pcslam.config import PcslamConfig, override
    from pcslam.datasets import open_dataset
    from pcslam.pipeline import record, simulate_world, slam_frames
    from pcslam.slam import save_slam

    root = tmp_path_factory.mktemp("evalrun")
    cfg = override(PcslamConfig(), world={"name": "random"}, simulate={"duration": 5.0})
    bag = record(simulate_world(cfg), cfg, root / "run.mcap")
    ds = open_dataset(bag, cfg.dataset)
    res = slam_frames(cfg, ds.frames(), ds.info.extrinsics)
    save_slam(res, root / "out", cfg)
    return root / "out", res, bag


def test_evaluate_run_from_the_saved_truth(slam_run):
    out, res, _ = slam_run
    m = evaluate_run(out)
    assert m["reference"]["matched"] == res.stamps.size
    assert m["slam"]["ate"]["rmse"] == pytest.approx(ate(res.truth, res.poses)["rmse"], abs=1e-9)
    assert m["slam"]["ate_aligned"]["rmse"] <= m["slam"]["ate"]["rmse"]
    assert m["dead_reckoning"]["ate"]["rmse"] == pytest.approx(
        ate(res.truth, res.odometry)["rmse"], abs=1e-9
    )
    assert m["slam"]["rpe_1m"]["pairs"] >= 1
    assert m["slam"]["rpe_10m"]["pairs"] == 0 and m["slam"]["rpe_10m"]["rmse"] is None
    nees = m["slam"]["nees"]
    assert nees["steps"] + nees["skipped"] == res.stamps.size
    assert 0 < nees["mean"] and 0 <= nees["inside_pct"] <= 100
    assert nees["band"][0] < 3 < nees["band"][1]
    assert m["slam"]["nis"]["updates"] > 0
    json.dumps(m, allow_nan=False)  # JSON-ready: no NaN


def test_evaluate_run_against_a_bag_or_tum_reference(slam_run, tmp_path):
    out, res, bag = slam_run
    base = evaluate_run(out)
    from_bag = evaluate_run(out, bag)
    assert from_bag["reference"]["matched"] == res.stamps.size
    assert from_bag["slam"]["ate"]["rmse"] == pytest.approx(base["slam"]["ate"]["rmse"], abs=1e-6)
    tum = write_tum(tmp_path / "truth.tum", res.stamps, res.truth)
    from_tum = evaluate_run(out, tum)
    assert from_tum["slam"]["rpe_1m"] == pytest.approx(base["slam"]["rpe_1m"], abs=1e-9)
    with pytest.raises(PcslamError, match="within 0.01 s"):
        evaluate_run(out, write_tum(tmp_path / "late.tum", res.stamps + 1e3, res.truth))
    with pytest.raises(PcslamError, match="not found"):
        evaluate_run(out, tmp_path / "missing.mcap")


def test_evaluate_run_errors_say_what_to_do(slam_run, tmp_path):
    out, _, _ = slam_run
    with pytest.raises(PcslamError, match="no trajectory.tum"):
        evaluate_run(tmp_path)
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(out / "trajectory.tum", bare / "trajectory.tum")
    with pytest.raises(PcslamError, match="--reference"):
        evaluate_run(bare)


def test_cli_evaluate_writes_evaluation_json(slam_run, tmp_path, capsys):
    out, _, bag = slam_run
    run = tmp_path / "out"
    shutil.copytree(out, run)
    (run / "metrics.json").write_text('{"mesh": {"triangles": 7}}\n')  # the run's own
    assert main(["evaluate", str(run), "--reference", str(bag)]) == 0
    text = capsys.readouterr().out
    assert "ATE rmse" in text and "NEES" in text and "evaluation.json" in text
    written = json.loads((run / "evaluation.json").read_text())
    assert written["slam"]["ate"]["rmse"] == pytest.approx(
        evaluate_run(run, bag)["slam"]["ate"]["rmse"]
    )
    assert (run / "metrics.json").read_text() == '{"mesh": {"triangles": 7}}\n'
    assert not list(run.glob(".*pcslam-tmp*"))  # atomic: no temporary left behind
    # errors: exit 1 with the message, no traceback, no evaluation.json
    bare = tmp_path / "bare"
    bare.mkdir()
    shutil.copy(out / "trajectory.tum", bare / "trajectory.tum")
    assert main(["evaluate", str(bare)]) == 1
    err = capsys.readouterr().err
    assert "--reference" in err and "Traceback" not in err and err.count("\n") == 1
    assert not (bare / "evaluation.json").exists()
    assert main(["evaluate", str(tmp_path / "nothing")]) == 1
    assert "no such run folder" in " ".join(capsys.readouterr().err.split())


def test_nees_of_a_part_uses_the_marginal_covariance():
    from pcslam.evaluation import nees

    rng = np.random.default_rng(3)
    truth = rng.normal(size=(5, 3))
    est = truth + rng.normal(scale=0.1, size=(5, 3))
    a = rng.normal(size=(5, 3, 3))
    cov = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(3)
    e = est - truth
    pos = nees(truth, est, cov, dims=[0, 1])
    want = [e[i, :2] @ np.linalg.solve(cov[i, :2, :2], e[i, :2]) for i in range(5)]
    assert np.allclose(pos, want)
    assert np.allclose(nees(truth, est, cov, dims=[2]), e[:, 2] ** 2 / cov[:, 2, 2])
    # All three dims is the default.
    assert np.allclose(nees(truth, est, cov), nees(truth, est, cov, dims=[0, 1, 2]))


def test_nees_track_splits_the_position_along_and_across_the_true_heading():
    from pcslam.evaluation import nees_track

    # A robot heading 30 deg whose covariance is long along its track: errors drawn from
    # it score 1 per axis on average; an error along the track alone scores 0 across.
    rng = np.random.default_rng(4)
    k, th = 20000, np.radians(30.0)
    c, s = np.cos(th), np.sin(th)
    to_world = np.array([[c, -s], [s, c]])
    p_robot = np.diag([4e-6, 1e-6])
    p_world = to_world @ p_robot @ to_world.T
    truth = np.tile([1.0, 2.0, th], (k, 1))
    cov = np.zeros((k, 3, 3))
    cov[:, :2, :2] = p_world
    cov[:, 2, 2] = 1e-6
    est = truth.copy()
    est[:, :2] += rng.multivariate_normal([0, 0], p_world, size=k)
    per_axis = nees_track(truth, est, cov)
    assert per_axis.shape == (k, 2)
    np.testing.assert_allclose(per_axis.mean(axis=0), [1.0, 1.0], atol=0.05)
    # Inflate the across sigma 2x in the estimate's covariance: only 'across' drops, to 1/4.
    wide = cov.copy()
    wide[:, :2, :2] = to_world @ np.diag([4e-6, 4e-6]) @ to_world.T
    np.testing.assert_allclose(nees_track(truth, est, wide).mean(axis=0), [1.0, 0.25], atol=0.03)
    along = truth[:1].copy()
    along[0, :2] += 0.002 * to_world[:, 0]
    np.testing.assert_allclose(nees_track(truth[:1], along, cov[:1])[0], [1.0, 0.0], atol=1e-12)


def test_track_errors_are_signed_in_the_true_robot_frame():
    from pcslam.evaluation import track_errors

    # Heading 120 deg, the estimate 3 mm ahead, 1 mm to the left and 2 mrad to the left,
    # across the +-pi seam too (heading error wrapped).
    th = np.radians(120.0)
    fwd, left = np.array([np.cos(th), np.sin(th)]), np.array([-np.sin(th), np.cos(th)])
    truth = np.array([[1.0, -2.0, th], [0.0, 0.0, np.pi - 0.001]])
    est = truth.copy()
    est[0, :2] += 0.003 * fwd + 0.001 * left
    est[0, 2] += 0.002
    est[1, 2] = -np.pi + 0.001
    want = [[0.003, 0.001, 0.002], [0.0, 0.0, 0.002]]
    np.testing.assert_allclose(track_errors(truth, est), want, atol=1e-12)


def test_common_share_is_one_over_the_runs_for_independent_errors_and_one_for_a_bias():
    from pcslam.evaluation import common_share

    rng = np.random.default_rng(8)
    runs, k = 10, 20000
    noise = rng.normal(0.0, 1e-3, (runs, k))
    rms, common, share = common_share(noise)
    assert rms == pytest.approx(1e-3, rel=0.02)
    assert share == pytest.approx(1 / runs, rel=0.05)
    assert common == pytest.approx(1e-3 / np.sqrt(runs), rel=0.03)
    # The same bias in every run (1 mm, as big as the noise) keeps half the mean square.
    bias = 1e-3 * np.sin(np.linspace(0.0, 20.0, k)) * np.sqrt(2.0)
    _, _, share = common_share(noise + bias)
    assert share == pytest.approx((1 + 1 / runs) / 2, rel=0.05)
    assert common_share(np.tile(bias, (runs, 1)))[2] == pytest.approx(1.0)


def test_umeyama_2d_recovers_a_similarity_and_a_rotation():
    from pcslam.evaluation.trajectory import umeyama_2d

    rng = np.random.default_rng(5)
    src = rng.uniform(-10, 10, (50, 2))
    c, s = np.cos(0.4), np.sin(0.4)
    rot = np.array([[c, -s], [s, c]])
    dst = 0.995 * src @ rot.T + [3.0, -1.0]
    m, t = umeyama_2d(src, dst, with_scale=True)
    np.testing.assert_allclose(m, 0.995 * rot, atol=1e-12)
    np.testing.assert_allclose(t, [3.0, -1.0], atol=1e-10)
    assert np.sqrt(np.linalg.det(m)) == pytest.approx(0.995)
    # Without the scale: the rotation alone, still right.
    r, _ = umeyama_2d(src, dst)
    np.testing.assert_allclose(r, rot, atol=1e-12)
