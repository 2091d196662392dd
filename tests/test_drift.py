"""The odometry drift models of pcslam.datasets.corrupt: each one's statistics, and chains."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pcslam import SensorError
from pcslam.datasets import corrupt_odometry
from pcslam.datasets.corrupt import (
    SlipBursts,
    StepNoise,
    TurnScale,
    WheelDrift,
    corrupt_with,
)
from pcslam.datasets.protocol import DatasetInfo
from pcslam.evaluation.trajectory import path_length
from pcslam.geometry.se2 import compose, relative
from pcslam.types import Frame, OdomSample, Scan


def path_of(steps: np.ndarray) -> np.ndarray:
    """The path through ``steps`` (k, 3) from the origin."""
    poses = np.zeros((len(steps) + 1, 3))
    for k, s in enumerate(steps):
        poses[k + 1] = compose(poses[k], s)
    return poses


def arcs(n: int, travel: float, turn: float) -> np.ndarray:
    """``n`` equal arc steps of ``travel`` m and ``turn`` rad (chord along half the turn)."""
    chord = travel * (np.sinc(turn / (2 * np.pi)) if turn else 1.0)
    return np.tile([chord * math.cos(turn / 2), chord * math.sin(turn / 2), turn], (n, 1))


def steps_of(poses: np.ndarray) -> np.ndarray:
    return relative(poses[:-1], poses[1:])


def apply(model, poses, seed=0):
    dt = np.full(len(poses) - 1, 0.25)
    out, cov = model.apply(poses, dt, np.random.default_rng(seed))
    return out, cov


class PoseList:
    """A minimal dataset: frames at 4 Hz with the given odometry poses."""

    def __init__(self, poses: np.ndarray) -> None:
        self.poses = np.asarray(poses, dtype=float)
        self.scan = Scan(0.0, np.ones(3, np.float32), -1.0, 1.0, 0.0, 0.25, 0.1, 10.0, "laser_h")
        n = len(self.poses)
        self.info = DatasetInfo(
            Path("list"), "list", {}, {}, 0.0, 0.25 * n, 0.25 * n, n, False, False
        )

    def frames(self):
        for k, p in enumerate(self.poses):
            yield Frame(0.25 * k, self.scan, None, OdomSample(0.25 * k, p.copy()), None)


def wiggly(n: int = 2000, seed: int = 3) -> np.ndarray:
    """A path that drives and turns both ways, with a corrected log's sideways jitter."""
    rng = np.random.default_rng(seed)
    steps = np.column_stack(
        [rng.uniform(0.05, 0.6, n), rng.normal(0, 0.005, n), rng.normal(0, 0.08, n)]
    )
    return path_of(steps)


# ---------------------------------------------------------------------------- turn scale


def test_turn_scale_scales_every_turn_and_leaves_straight_driving_alone():
    true = np.vstack([arcs(200, 0.1, 0.05), arcs(100, 0.2, 0.0), arcs(300, 0.0, -0.02)])
    poses = path_of(true)
    out, cov = apply(TurnScale(0.03), poses)
    got = steps_of(out)
    assert cov is None
    # Every step's turn, left, right and in place, is 3 % larger.
    turning = true[:, 2] != 0
    np.testing.assert_allclose(got[turning, 2] / true[turning, 2], 1.03, rtol=1e-9)
    # The total turn too, and the steps keep their length: only the direction moves.
    assert np.sum(got[:, 2]) / np.sum(true[:, 2]) == pytest.approx(1.03, rel=1e-9)
    np.testing.assert_allclose(np.hypot(*got[:, :2].T), np.hypot(*true[:, :2].T), atol=1e-12)
    # Straight steps are exact; an arc's chord turns with half of its extra turn.
    np.testing.assert_allclose(got[200:300], true[200:300], atol=1e-12)
    chord_dir = np.arctan2(got[:200, 1], got[:200, 0])
    np.testing.assert_allclose(chord_dir, 0.5 * 1.03 * 0.05, rtol=1e-9)


def test_turn_scale_is_deterministic_and_zero_is_the_identity():
    poses = wiggly()
    np.testing.assert_array_equal(
        apply(TurnScale(0.02), poses, 0)[0], apply(TurnScale(0.02), poses, 9)[0]
    )
    np.testing.assert_allclose(apply(TurnScale(0.0), poses)[0], poses, atol=1e-9)
    with pytest.raises(SensorError, match="scale_error"):
        TurnScale(0.7)


# ---------------------------------------------------------------------------- step noise


def test_step_noise_sigma_grows_in_proportion_to_the_step():
    """A step four times as long gets four times the sigma (a random walk would give
    twice): along, across and in heading; turning in place likewise with the turn."""
    n = 20000
    short, long_ = arcs(n, 0.1, 0.0), arcs(n, 0.4, 0.0)
    true = np.empty((2 * n, 3))
    true[0::2], true[1::2] = short, long_
    model = StepNoise(trans_per_m=0.02, rot_per_m=0.01)
    got = steps_of(apply(model, path_of(true), seed=1)[0])
    err = relative(true, got)
    for sel, d in ((slice(0, None, 2), 0.1), (slice(1, None, 2), 0.4)):
        e = err[sel]
        np.testing.assert_allclose(e.std(axis=0), [0.02 * d, 0.02 * d, 0.01 * d], rtol=0.03)
        assert np.all(np.abs(e.mean(axis=0)) < 4 * e.std(axis=0) / math.sqrt(n))
    ratio = err[1::2].std(axis=0) / err[0::2].std(axis=0)
    np.testing.assert_allclose(ratio, 4.0, rtol=0.04)
    # In place: the heading's sigma follows the turn, and there is no travel to add to.
    spins = np.empty((2 * n, 3))
    spins[0::2], spins[1::2] = arcs(n, 0.0, 0.1), arcs(n, 0.0, -0.4)
    turn_model = StepNoise(rot_per_rad=0.05, trans_per_rad=0.01)
    e = relative(spins, steps_of(apply(turn_model, path_of(spins), seed=2)[0]))
    np.testing.assert_allclose(e[0::2].std(axis=0), [0.001, 0.001, 0.005], rtol=0.03)
    np.testing.assert_allclose(e[1::2].std(axis=0), [0.004, 0.004, 0.02], rtol=0.03)


def test_step_noise_is_seeded_and_zero_is_the_identity():
    poses = wiggly()
    model = StepNoise(trans_per_m=0.01, rot_per_rad=0.02)
    a, b, c = (apply(model, poses, s)[0] for s in (4, 4, 5))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3
    np.testing.assert_allclose(apply(StepNoise(), poses)[0], poses, atol=1e-9)
    with pytest.raises(SensorError, match="rot_per_m"):
        StepNoise(rot_per_m=-1.0)


# ---------------------------------------------------------------------------- slip bursts


def burst_runs(changed: np.ndarray) -> list[tuple[int, int]]:
    """(first, last + 1) of each run of True."""
    edges = np.diff(np.concatenate([[0], changed.astype(int), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def test_slip_bursts_come_at_their_rate_and_each_adds_its_spin():
    """10 km straight in 0.1 m steps: bursts of 0.5 m (5 steps) at 2 per 100 m. Each adds
    spin * length / 2 of distance and spin * length / track of heading, either way; every
    step outside a burst is exact."""
    true = arcs(100_000, 0.1, 0.0)
    model = SlipBursts(per_100m=2.0, length=0.5, spin=0.08, track_width=0.5)
    got = steps_of(apply(model, path_of(true), seed=7)[0])
    changed = np.any(np.abs(got - true) > 1e-9, axis=1)
    runs = burst_runs(changed)
    expected = 2.0 * 10_000 / 100
    # Poisson count (overlapping bursts would merge; at this rate few do).
    assert abs(len(runs) - expected) < 4 * math.sqrt(expected)
    turns, extra = [], []
    for a, b in runs:
        if b - a > 6:  # two bursts overlapping (one straddles 5 or 6 steps)
            continue
        turns.append(np.sum(got[a:b, 2]))
        extra.append(np.sum(np.hypot(*got[a:b, :2].T)) - 0.1 * (b - a))
    assert len(turns) > 0.9 * len(runs)
    np.testing.assert_allclose(np.abs(turns), 0.08 * 0.5 / 0.5, rtol=1e-6)
    np.testing.assert_allclose(extra, 0.08 * 0.5 / 2, rtol=1e-3)
    left = np.mean(np.asarray(turns) < 0)  # the left wheel spins: the robot seems to turn right
    assert 0.3 < left < 0.7


def test_slip_bursts_act_on_steps_longer_than_a_burst():
    """A coarse log (1 m steps) still gets every burst's spin, in the step it falls in."""
    true = arcs(5000, 1.0, 0.0)
    model = SlipBursts(per_100m=3.0, length=0.4, spin=0.1)
    got = steps_of(apply(model, path_of(true), seed=3)[0])
    starts, _ = model.bursts(5000.0, np.random.default_rng(3))
    extra = np.sum(np.hypot(*got[:, :2].T)) - 5000.0
    # A burst of 0.4 m adds 0.1 * 0.4 / 2 m however it straddles the steps (the last may
    # run past the end of the path).
    assert extra == pytest.approx(len(starts) * 0.02, abs=0.02)
    assert len(starts) > 100


def test_slip_bursts_are_seeded_and_none_is_the_identity():
    poses = wiggly()
    model = SlipBursts(per_100m=5.0)
    a, b, c = (apply(model, poses, s)[0] for s in (1, 1, 2))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3
    np.testing.assert_allclose(apply(SlipBursts(per_100m=0.0), poses)[0], poses, atol=1e-9)
    with pytest.raises(SensorError, match="spin"):
        SlipBursts(spin=1.5)


# ---------------------------------------------------------------------------- chains


def test_a_chain_applies_each_model_on_its_own_stream():
    poses = wiggly()
    ds = PoseList(poses)
    wheels = WheelDrift.from_drift(scale_error=0.02, heading_bias_deg_per_m=1.0)
    alone = corrupt_with(ds, [wheels], seed=5).odometry()
    # The built-in drift is the wheel model alone, bit for bit.
    builtin = corrupt_odometry(ds, seed=5).odometry()
    for x, y in zip(alone, builtin, strict=True):
        np.testing.assert_array_equal(x, y)
    # A later model of zero size changes nothing; a later model with noise leaves the
    # wheels' own draws (and the covariance they report) as they were.
    zero = corrupt_with(ds, [wheels, StepNoise()], seed=5).odometry()
    np.testing.assert_allclose(zero[1], alone[1], atol=1e-9)
    chain = corrupt_with(ds, [wheels, TurnScale(0.01), StepNoise(trans_per_m=0.01)], seed=5)
    stamps, moved, covs = chain.odometry()
    np.testing.assert_array_equal(covs, alone[2])
    assert np.abs(moved - alone[1]).max() > 0.05
    # Each model acted on the wheels' path: the turns are theirs times 1.01 (the noise
    # here is on the translation only).
    turn = np.sum(steps_of(moved)[:, 2]) / np.sum(steps_of(alone[1])[:, 2])
    assert turn == pytest.approx(1.01, rel=1e-9)
    meta = chain.info.metadata["corrupt_odometry"]
    assert [m["model"] for m in meta["models"]] == ["wheels", "turn_scale", "step_noise"]
    assert meta["seed"] == 5 and "scale_error" not in meta
    again = corrupt_with(ds, [wheels, TurnScale(0.01), StepNoise(trans_per_m=0.01)], seed=5)
    np.testing.assert_array_equal(again.odometry()[1], moved)
    frames = list(chain.frames())
    np.testing.assert_array_equal(frames[-1].odom.pose, moved[-1])
    # Without wheels the odometry reports no covariance (as a CARMEN log).
    assert not np.any(corrupt_with(ds, [TurnScale(0.01)], seed=5).odometry()[2])


def test_a_drift_lengthens_the_path_by_its_scale():
    """The scale of a corrupted path against the reference: the wheels' 2 % (with the
    chain's zero-mean noise on top, which adds no length on average)."""
    poses = wiggly(4000)
    ds = PoseList(poses)
    wheels = WheelDrift.from_drift(scale_error=0.02, heading_bias_deg_per_m=0.0, slip_sigma=0.0,
                                   turn_slip_sigma=0.0)  # fmt: skip
    chain = [wheels, TurnScale(0.05), StepNoise(rot_per_rad=0.05)]
    moved = corrupt_with(ds, chain, seed=0).odometry()[1]
    true_len = np.sum(np.hypot(*steps_of(poses)[:, :2].T))
    got_len = np.sum(np.hypot(*steps_of(moved)[:, :2].T))
    assert got_len / true_len == pytest.approx(1.02, abs=2e-3)
    assert path_length(moved)[-1] > path_length(poses)[-1]
    with pytest.raises(ValueError, match="at least one"):
        corrupt_with(ds, [], seed=0)
