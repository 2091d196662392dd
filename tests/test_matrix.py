"""The benchmark matrix (scripts/bench/matrix.py): its verdicts, its refusals, and (slow, on
the shared real data) a quick matrix whose JSON and odometry rows are checked directly."""

from __future__ import annotations

import importlib.util
import itertools
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
SEATTLE = DATA / "carmen" / "seattle-corrected.log.gz"
CAVE = DATA / "meshes" / "cave_3way_20m.ply"


def load_bench():
    path = REPO / "scripts" / "bench" / "matrix.py"
    spec = importlib.util.spec_from_file_location("bench_matrix", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules["bench_matrix"] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def bench():
    return load_bench()


def fake_run(bench, kind="log", pcslam=(0.04, 0.08, 0.2), odometry=(0.05, 0.9, 5.0),
             scan=(0.5, 3.0, 4.0), path=100.0, seed=0, seconds=500.0, wall=10.0):  # fmt: skip
    """A run record as run_log / run_world make them, with chosen figures."""

    def method(fig, w=0.0):
        rpe1, rpe10, ate_al = fig
        return {"rpe1": rpe1, "rpe10": rpe10, "ate_aligned": ate_al, "ate": 2 * ate_al,
                "wall_s": w, "cpu_s": w}  # fmt: skip

    out = {
        "input": "seattle" if kind == "log" else "office",
        "level": "L",
        "model": "M",
        "seed": seed,
        "kind": kind,
        "frames": 100,
        "path_m": path,
        "seconds": seconds,
        "methods": {
            "odometry": method(odometry),
            "kiss_icp": method(scan, 2.0),
            "scan_matching": method(scan, wall),
            "pcslam": method(pcslam, wall),
        },
        "mesh_fscore_10cm": None,
        "notes": [],
    }
    entry = bench.LOGS["seattle"] if kind == "log" else bench.WORLDS["office"]
    return bench._verdicts(out, entry)


def test_verdicts_per_run_and_per_row(bench):
    good = fake_run(bench)
    assert good["verdicts"] == {
        "rpe1": True, "rpe10": True, "ate": True, "speed": True, "inputs": True
    }  # fmt: skip
    assert good["rtf"] == pytest.approx(50.0) and good["kiss_time_ratio"] == pytest.approx(5.0)
    # Worse than scan matching alone over 10 m: not "never worse", whatever the targets.
    worse = fake_run(bench, pcslam=(0.04, 0.09, 0.2), scan=(0.5, 0.085, 4.0), seed=1)
    assert worse["verdicts"]["inputs"] is False and worse["verdicts"]["rpe10"] is True
    slow = fake_run(bench, wall=30.0, seed=2)
    assert slow["verdicts"]["speed"] is False
    rows = bench.aggregate([good, worse, slow])
    assert len(rows) == 1
    row = rows[0]
    assert row["verdicts"]["inputs"] == {"met": 2, "of": 3}
    assert row["verdicts"]["speed"] == {"met": 2, "of": 3}
    assert row["targets_met"] is False and row["never_worse"] is False
    stats = row["metrics"]["pcslam"]["rpe10"]
    assert stats == pytest.approx({"mean": (0.08 + 0.09 + 0.08) / 3, "min": 0.08, "max": 0.09})
    assert "✗ RPE1 3/3 · RPE10 3/3 · ATE 3/3 · speed 2/3" in bench.row_md(row)


def test_a_short_path_is_not_judged(bench):
    """A log the reader cut to a few scans (no pair 10 m apart) gets no accuracy verdicts,
    and a log without time (stamps all equal) no real-time factor."""
    short = fake_run(bench, odometry=(0.05, math.nan, 0.1), pcslam=(0.01, math.nan, 0.0),
                     seconds=0.0)  # fmt: skip
    assert short["verdicts"] == {
        "rpe1": None, "rpe10": None, "ate": None, "speed": None, "inputs": None
    }  # fmt: skip
    assert math.isnan(short["rtf"])
    row = bench.aggregate([short])[0]
    assert row["targets_met"] is None and row["never_worse"] is None
    assert "n/a (path < 10 m)" in bench.row_md(row)


def test_world_ate_target_is_the_tighter_of_path_share_and_dead_reckoning(bench):
    # 1 % of 100 m is 1 m; half of dead reckoning's ATE (2 x 0.5) is 0.5 m: 0.5 m holds.
    ok = fake_run(bench, kind="world", odometry=(0.01, 0.2, 0.5), pcslam=(0.001, 0.01, 0.24))
    assert ok["ate_limit"] == pytest.approx(0.5) and ok["verdicts"]["ate"] is True
    bad = fake_run(bench, kind="world", odometry=(0.01, 0.2, 0.5), pcslam=(0.001, 0.01, 0.26))
    assert bad["verdicts"]["ate"] is False
    assert bad["verdicts"]["mesh"] is None  # the office has no mesh target
    assert fake_run(bench, kind="world", wall=60.0)["verdicts"]["speed"] is False  # < 10x


def test_the_bench_refuses_to_replace_a_table_and_bad_overrides(bench, tmp_path, capsys):
    out = tmp_path / "matrix.md"
    out.write_text("an earlier table\n")
    with pytest.raises(SystemExit) as err:
        bench.main(["--inputs", "seattle", "--out", str(out)])
    assert err.value.code == 2 and "--overwrite" in capsys.readouterr().err
    assert out.read_text() == "an earlier table\n"
    with pytest.raises(SystemExit) as err:
        bench.main(["--out", str(tmp_path / "x.md"), "--set", "slam.no_such_key=1"])
    assert err.value.code == 2 and "no_such_key" in capsys.readouterr().err
    with pytest.raises(SystemExit) as err:
        bench.main(["--out", str(tmp_path / "x.md"), "--set", "dataset.corrupt.enabled=true"])
    assert err.value.code == 2 and "drifts the logs' odometry itself" in capsys.readouterr().err
    assert not (tmp_path / "x.md").exists() and not (tmp_path / "x.json").exists()


def test_merge_makes_one_table_of_runs_made_apart(bench, tmp_path, capsys):
    """Seeds run apart (two --json files) give the table one run would: each row the mean
    over all its seeds, the short table the mean over a log's models too; a file that is
    not the bench's is refused by name."""
    import json

    a = [fake_run(bench, seed=0, pcslam=(0.02, 0.06, 0.1))]
    b = [fake_run(bench, seed=1, pcslam=(0.04, 0.10, 0.3))]
    b.append({**fake_run(bench, seed=1, pcslam=(0.06, 0.20, 0.5)), "model": "N"})
    paths = []
    for name, runs in (("a", a), ("b", b)):
        paths.append(tmp_path / f"{name}.json")
        paths[-1].write_text(json.dumps({"schema": bench.SCHEMA, "commit": name, "runs": runs}))
    out = tmp_path / "merged.md"
    assert bench.main(["--merge", *map(str, paths), "--out", str(out)]) == 0
    doc = json.loads(out.with_suffix(".json").read_text())
    rows = {r["model"]: r for r in doc["rows"]}
    assert rows["M"]["seeds"] == [0, 1] and rows["N"]["seeds"] == [1]
    assert rows["M"]["metrics"]["pcslam"]["rpe10"]["mean"] == pytest.approx(0.08)
    # The short table: seattle at level L, the mean of the rows of M and N.
    assert "| seattle | L | 2 | 0.900 | 3.000 | 0.045 | 0.140 | 0.350 |" in out.read_text()
    assert "commits a b" in out.read_text()
    bad = tmp_path / "other.json"
    bad.write_text("{}")
    with pytest.raises(SystemExit) as err:
        bench.main(["--merge", str(bad), "--out", str(tmp_path / "x.md")])
    assert err.value.code == 2 and "other.json" in capsys.readouterr().err


def test_every_drift_model_builds_at_every_level(bench):
    from pcslam.datasets.corrupt import WheelDrift

    for level, model in itertools.product(bench.DRIFTS.values(), bench.MODELS):
        models = bench.drift_models(model, **level)
        assert isinstance(models[0], WheelDrift)
        assert models[0].params["scale_error"] == level["scale_error"]
    with pytest.raises(ValueError, match="unknown drift model"):
        bench.drift_models("nope", 0.02, 1.0)


# ------------------------------------------------------------------ the quick matrix (slow)


needs_data = pytest.mark.skipif(
    not (SEATTLE.is_file() and CAVE.is_file()),
    reason=f"{DATA} absent (the shared real-data folder)",
)


@pytest.fixture(scope="module")
def quick(bench, tmp_path_factory):
    """The quick matrix on a real log and the real cave mesh, once for the module."""
    folder = tmp_path_factory.mktemp("matrix")
    out = folder / "matrix.md"
    code = bench.main(["--quick", "--inputs", "seattle", "cave_3way_20m", "--out", str(out)])
    assert code == 0
    return json.loads((folder / "matrix.json").read_text()), out.read_text()


def stats_ok(s) -> bool:
    return set(s) == {"mean", "min", "max"} and all(v is None or np.isfinite(v) for v in s.values())


@pytest.mark.slow
@needs_data
def test_quick_matrix_json_schema(bench, quick):
    doc, table = quick
    assert doc["schema"] == bench.SCHEMA and doc["quick"] is True and doc["seeds"] == [0]
    for key in ("commit", "machine", "command", "targets", "drifts", "wheels", "kiss_icp"):
        assert key in doc
    assert doc["table"] == table
    level = next(iter(bench.DRIFTS))
    assert list(doc["drifts"]) == [level] and list(doc["drifts"][level]) == list(bench.MODELS)
    rows = doc["rows"]
    # One row per model for the log, one (the default wheels) for the world; one run each.
    assert [(r["input"], r["model"]) for r in rows] == [
        *(("seattle", m) for m in bench.MODELS),
        ("cave_3way_20m", "simulated wheels"),
    ]
    assert len(doc["runs"]) == len(rows)
    for row in rows:
        assert set(row["metrics"]) == set(bench.METHODS)
        for method in row["metrics"].values():
            assert set(method) == {*bench.METRICS, "ate"}
            assert all(stats_ok(s) for s in method.values())
        for key in ("frames", "path_m", "seconds", "fps", "rtf", "kiss_time_ratio", "rtf_cpu"):
            assert stats_ok(row[key])
        for v in row["verdicts"].values():
            assert set(v) == {"met", "of"} and 0 <= v["met"] <= v["of"] == 1
        assert row["targets_met"] in (True, False) and row["never_worse"] in (True, False)
        assert f"| {row['input']} | {row['level']} | {row['model']} | 1 |" in table
    log, cave = rows[0], rows[-1]
    assert log["frames"]["mean"] == bench.LOGS["seattle"].quick_scans
    assert set(log["verdicts"]) == {"rpe1", "rpe10", "ate", "speed", "inputs"}
    assert set(cave["verdicts"]) == {"ate", "mesh", "inputs"}
    assert 0 <= cave["mesh_fscore_10cm"]["mean"] <= 1
    assert not any("failed" in note for run in doc["runs"] for note in run["notes"])
    run = doc["runs"][-1]
    assert run["ate_limit"] == pytest.approx(
        min(0.01 * run["path_m"], 0.5 * run["methods"]["odometry"]["ate"])
    )


class FirstFrames:
    """The first ``n`` frames of a dataset, as a dataset: for the direct computation."""

    def __init__(self, ds, n):
        import dataclasses

        self.ds, self.n = ds, n
        self.info = dataclasses.replace(ds.info, n_scans=n)

    def frames(self):
        return itertools.islice(self.ds.frames(), self.n)


@pytest.mark.slow
@needs_data
def test_quick_matrix_odometry_rows_agree_with_a_direct_computation(quick):
    """Each log row's odometry figures are those of the drift its JSON records, rebuilt
    here from the recorded parameters and scored directly."""
    from pcslam.datasets import CarmenDataset
    from pcslam.datasets.corrupt import SlipBursts, StepNoise, TurnScale, WheelDrift, corrupt_with
    from pcslam.evaluation import ate, rpe
    from pcslam.geometry.se2 import compose, relative

    doc, _ = quick
    build = {
        "wheels": lambda p: WheelDrift.from_drift(**p),
        "turn_scale": lambda p: TurnScale(**p),
        "step_noise": lambda p: StepNoise(**p),
        "slip_bursts": lambda p: SlipBursts(**p),
    }
    raw = CarmenDataset(SEATTLE)
    logs = [r for r in doc["runs"] if r["kind"] == "log"]
    assert len(logs) == 3
    for run in logs:
        specs = doc["drifts"][run["level"]][run["model"]]
        models = [build[s["model"]]({k: v for k, v in s.items() if k != "model"}) for s in specs]
        n = run["frames"]
        drifted = corrupt_with(FirstFrames(raw, n), models, seed=run["seed"])
        odo = drifted.odometry()[1]
        ref = raw.reference()[1][:n]
        odo = compose(ref[0], relative(odo[0], odo))
        got = run["methods"]["odometry"]
        assert got["rpe1"] == pytest.approx(rpe(ref, odo, delta=1.0)["rmse"], rel=1e-9)
        assert got["rpe10"] == pytest.approx(rpe(ref, odo, delta=10.0)["rmse"], rel=1e-9)
        assert got["ate_aligned"] == pytest.approx(ate(ref, odo, align=True)["rmse"], rel=1e-9)
        # The drift is real: the odometry is metres off after the first hundred metres.
        assert got["ate_aligned"] > 1.0
    # The three models drift differently.
    assert len({r["methods"]["odometry"]["rpe1"] for r in logs}) == 3


@pytest.mark.slow
@needs_data
# strict: a non-strict xfail passes whatever the rows say; once the targets are met
# the XPASS fails the suite, so that the marker comes off and the check guards them.
@pytest.mark.xfail(strict=True, reason="the estimator misses issue 40's targets today")
def test_quick_matrix_targets(quick):
    doc, _ = quick
    assert all(r["targets_met"] for r in doc["rows"])


@pytest.mark.slow
@needs_data
@pytest.mark.xfail(strict=True, reason="today the estimate is worse than its inputs on some rows")
def test_quick_matrix_never_worse_than_its_inputs(quick):
    doc, _ = quick
    assert all(r["never_worse"] for r in doc["rows"])


def test_a_run_that_raises_costs_its_row_not_the_bench(bench, monkeypatch):
    ok = fake_run(bench)
    ok["job_s"] = 1.0

    def run_job(job):
        if job["seed"] == 1:
            raise RuntimeError("boom")
        return {**ok, "seed": job["seed"]}

    monkeypatch.setattr(bench, "run_job", run_job)
    todo = [{"input": "seattle", "level": "L", "model": "M", "seed": s} for s in (0, 1, 2)]
    runs, failed = bench.run_all(todo, 1)
    assert [r["seed"] for r in runs] == [0, 2]
    assert failed == [
        {"input": "seattle", "level": "L", "model": "M", "seed": 1, "error": "RuntimeError: boom"}
    ]
