"""The survey bench (scripts/bench/survey.py): its rows over seeds and its side-by-side
table."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import chi2

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def survey():
    path = REPO / "scripts" / "bench" / "survey.py"
    spec = importlib.util.spec_from_file_location("bench_survey", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_survey"] = module
    spec.loader.exec_module(module)
    return module


def _run(backend, seed, ate, nees, filter_nees=None):
    return {
        "spec": "office:60", "input": "office", "limit": 60.0, "seed": seed,
        "backend": backend, "kind": "world", "frames": 2400, "path_m": 40.0, "ate": ate,
        "rpe10": 0.5 * ate, "ms_per_frame": 4.0 + seed, "rss_input_mb": 300.0,
        "peak_rss_mb": 310.0 + seed, "nees": nees, "nees_filter_covs": filter_nees,
    }  # fmt: skip


def test_rows_are_means_over_seeds_side_by_side(survey):
    runs = [
        _run("ekf", 0, 0.002, {"mean": 4.0, "inside": 0.9}),
        _run("ekf", 1, 0.004, {"mean": 2.0, "inside": 1.0}),
        _run("graph", 0, 0.001, {"mean": 1.0, "inside": 0.5}, {"mean": 6.0, "inside": 0.7}),
        _run("graph", 1, 0.003, {"mean": 3.0, "inside": 0.7}, {"mean": 8.0, "inside": 0.9}),
    ]
    rows = survey.aggregate(runs)
    assert [(r["input"], r["backend"]) for r in rows] == [
        ("office:60", "ekf"),
        ("office:60", "graph"),
    ]
    ekf, graph = rows
    assert ekf["ate"] == {"mean": pytest.approx(0.003), "min": 0.002, "max": 0.004}
    assert ekf["nees_filter_covs"] is None and graph["nees_filter_covs"]["mean"] == 7.0
    assert graph["slam_growth_mb"]["max"] == 11.0
    line = survey.survey_md(rows)[2]
    assert line.startswith("| office:60 | 2 | 2400 | 40 | 0.003 / 0.002 |")
    assert "| 3 / 2 | 0.95 / 0.60 | 7, 0.80 | 4.50 / 4.50 | 310 / 310 |" in line


def test_nees_stats_band_share(survey):
    """The share inside the band counts the frames between the chi-square quantiles."""
    lo, hi = chi2.ppf([0.025, 0.975], 3)
    truth = np.zeros((4, 3))
    cov = np.broadcast_to(np.eye(3), (4, 3, 3))
    est = np.zeros((4, 3))
    est[:, 0] = np.sqrt([0.5 * lo, 0.5 * (lo + hi), hi * 0.99, hi * 1.01])
    s = survey.nees_stats(truth, est, cov)
    assert s["inside"] == pytest.approx(0.5)
    assert s["mean"] == pytest.approx(np.mean(est[:, 0] ** 2))
