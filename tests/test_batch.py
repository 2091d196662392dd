"""`pcslam batch` and its Dask layer: specs checked before any run, tasks on a 2-worker
LocalCluster (values, retries, errors kept), and a batch whose runs are the files
`pcslam run` makes one at a time, with a failing run recorded and the others kept."""

from __future__ import annotations

import csv
import json
import textwrap

import helpers
import pytest

from pcslam import ConfigError, OutputError, PcslamError
from pcslam.batch import ScriptTask, read_spec, run_tasks
from pcslam.batch.spec import expand
from pcslam.cli import main
from pcslam.io.runfolder import read_manifest, verify

#: Coarse and short, so that a run takes seconds (as tests/test_pipeline.py's).
LIGHT = (
    helpers.LIGHT
    + """\
export: {formats: [mesh_ply, cloud_laz]}
"""
)


def write(path, text):
    path.write_text(textwrap.dedent(text))
    return path


# ------------------------------------------------------------------ the spec


def test_a_grid_expands_to_inputs_times_variants_times_seeds(tmp_path):
    spec = write(
        tmp_path / "grid.yaml",
        """
        inputs: [office, {world: random, duration: 2, name: rnd}]
        seeds: [3, 4]
        duration: 5
        variants:
          wheels: {slam.odometry: wheels}
          icp: {slam: {odometry: icp}}
        grid: {slam.association: [nn, jcbb]}
        """,
    )
    tasks = expand(read_spec(spec), spec, tmp_path / "out")
    assert len(tasks) == 2 * 4 * 2
    names = [t.run for t in tasks]
    assert len(set(names)) == len(names)
    assert names[0] == "office-wheels-association_nn-seed3"
    by_name = {t.run: t for t in tasks}
    t = by_name["rnd-icp-association_jcbb-seed4"]
    assert t.config["slam"]["odometry"] == "icp"
    assert t.config["slam"]["association"] == "jcbb"
    assert t.config["seed"] == 4 and t.config["world"]["name"] == "random"
    assert t.config["simulate"]["duration"] == 2.0  # the input's own duration
    assert by_name["office-wheels-association_nn-seed3"].config["simulate"]["duration"] == 5.0
    assert t.folder == str((tmp_path / "out" / t.run).resolve())


def test_one_variant_runs_are_named_by_input_and_seed(tmp_path):
    spec = write(tmp_path / "s.yaml", "inputs: [random]\n")
    (task,) = expand(read_spec(spec), spec, tmp_path / "out")
    assert task.run == "random-seed0" and task.variant == "default"


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("inputs: [office]\nseed: [1]\n", ["seed", "not a field", "seeds"]),
        ("inputs: [{world: office, dataset: x.mcap}]\n", ["inputs.0", "either world or dataset"]),
        ("inputs: [{dataset: x.mcap, duration: 3}]\n", ["inputs.0", "duration"]),
        ("inputs: []\n", ["inputs"]),
        ("inputs: [office]\nseeds: [1, 1]\n", ["seeds", "twice"]),
        ("inputs: [office]\nretries: -1\n", ["retries"]),
        ("inputs: [office]\nvariants: {'a/b': {}}\n", ["variants", "cannot name a folder"]),
        ("inputs: [office]\ngrid: {slam.odometry: []}\n", ["grid", "at least one value"]),
        ("- office\n", ["expected a mapping"]),
        ("inputs: [office\n", ["not valid YAML", "line"]),
    ],
)
def test_a_bad_spec_is_a_config_error_naming_the_field(tmp_path, text, words):
    spec = write(tmp_path / "bad.yaml", text)
    with pytest.raises(ConfigError) as err:
        read_spec(spec)
    msg = str(err.value)
    assert str(spec) in msg
    for w in words:
        assert w in msg


def test_a_bad_override_stops_the_batch_before_any_run(tmp_path, capsys):
    spec = write(
        tmp_path / "s.yaml",
        """
        inputs: [random]
        variants:
          ok: {slam.odometry: icp}
          typo: {slam.odometryy: icp}
        """,
    )
    out = tmp_path / "out"
    assert main(["batch", str(spec), "-o", str(out), "--workers", "1"]) == 1
    err = capsys.readouterr().err
    assert "run random-typo-seed0" in err and "slam.odometryy" in err and "did you mean" in err
    assert not out.exists()
    args = ["batch", str(spec), "--workers", "2", "--scheduler", "tcp://127.0.0.1:9"]
    assert main(args) == 1 and "not both" in capsys.readouterr().err
    spec = write(tmp_path / "w.yaml", "inputs: [random]\nvariants: {two: {slam.workers: 2}}\n")
    with pytest.raises(ConfigError, match="slam.workers"):
        expand(read_spec(spec), spec, out)
    spec = write(tmp_path / "d.yaml", "inputs: [random, {world: random, duration: 1}]\n")
    with pytest.raises(ConfigError, match="both named 'random'"):
        expand(read_spec(spec), spec, out)


# ------------------------------------------------------------------ the Dask layer

SCRIPT = """
import os
from pathlib import Path

from pcslam import PcslamError


def square(task):
    return task * task, os.getpid()


def flaky(task):
    # Fails on its first try: a marker file says it was tried.
    marker = Path(task["folder"]) / f"tried-{task['n']}"
    tries = int(marker.read_text()) + 1 if marker.exists() else 1
    marker.write_text(str(tries))
    if task["kind"] == "bad input":
        raise PcslamError(f"task {task['n']}: bad input")
    if task["kind"] == "broken" or tries == 1:
        raise OSError(f"task {task['n']}: try {tries} failed")
    return tries
"""


@pytest.fixture(scope="module")
def script(tmp_path_factory):
    path = tmp_path_factory.mktemp("script") / "tasks_script.py"
    path.write_text(SCRIPT)
    return path


def test_tasks_run_on_two_worker_processes_in_order(script):
    seen = []
    outs = run_tasks(
        ScriptTask(script, "square"),
        range(6),
        workers=2,
        progress=lambda d, t: seen.append((d, t)),
    )
    assert [o.value[0] for o in outs] == [i * i for i in range(6)]
    assert all(o.ok for o in outs)
    import os

    pids = {o.value[1] for o in outs}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    assert seen[0] == (0, 6) and seen[-1] == (6, 6)


def test_a_failed_task_is_retried_and_bad_input_is_not(script, tmp_path):
    tasks = [
        {"n": 0, "kind": "flaky", "folder": str(tmp_path)},
        {"n": 1, "kind": "bad input", "folder": str(tmp_path)},
        {"n": 2, "kind": "broken", "folder": str(tmp_path)},
    ]
    outs = run_tasks(ScriptTask(script, "flaky"), tasks, workers=2, retries=2)
    flaky, bad, broken = outs
    assert flaky.ok and flaky.value == 2  # failed once, then passed
    assert bad.error == "PcslamError: task 1: bad input" and isinstance(bad.exception, PcslamError)
    assert (tmp_path / "tried-1").read_text() == "1"  # not tried again
    assert broken.error == "OSError: task 2: try 3 failed"  # 1 + 2 retries
    assert "flaky" in broken.traceback


def test_one_worker_runs_here_with_the_same_outcomes(script, tmp_path):
    tasks = [
        {"n": 0, "kind": "flaky", "folder": str(tmp_path)},
        {"n": 1, "kind": "bad input", "folder": str(tmp_path)},
    ]
    flaky, bad = run_tasks(ScriptTask(script, "flaky"), tasks, workers=1, retries=1)
    assert flaky.value == 2 and bad.error == "PcslamError: task 1: bad input"


def test_tasks_go_to_a_scheduler_by_its_address(script):
    from distributed import LocalCluster

    quiet = {"dashboard_address": "127.0.0.1:0"}  # (as pcslam's own: no port 8787 wanted)
    with LocalCluster(
        n_workers=2, threads_per_worker=1, dashboard_address=None, scheduler_kwargs=quiet
    ) as cluster:
        outs = run_tasks(ScriptTask(script, "square"), [2, 3], scheduler=cluster.scheduler_address)
        workers = set(cluster.scheduler_info["workers"])
    import os

    assert [o.value[0] for o in outs] == [4, 9]
    assert len(workers) == 2 and os.getpid() not in {o.value[1] for o in outs}


def test_a_second_local_cluster_does_not_ask_for_a_taken_port():
    """The scheduler's HTTP server (there even without a dashboard) took Dask's port 8787,
    so a second cluster on the machine (two `pcslam batch` at once) warned that it was in
    use; each now takes a free port of its own."""
    import socket
    import warnings

    from pcslam.batch.cluster import dask_client

    holder = socket.socket()
    try:
        holder.bind(("127.0.0.1", 8787))  # as a first cluster would hold it
        holder.listen()
    except OSError:
        pass  # someone holds it already: the same test
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with dask_client(workers=1) as first, dask_client(workers=1) as second:
                assert first.submit(abs, -2).result() == second.submit(abs, -3).result() - 1
                ports = {c.cluster.scheduler.http_server.port for c in (first, second)}
    finally:
        holder.close()
    assert not [w for w in caught if "already in use" in str(w.message)]
    assert len(ports) == 2 and 8787 not in ports


def test_an_unreachable_scheduler_is_a_clear_error(script, monkeypatch):
    from pcslam.batch import cluster

    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 1.0)
    with pytest.raises(PcslamError, match="tcp://127.0.0.1:9: no Dask scheduler answered"):
        run_tasks(ScriptTask(script, "square"), [1], scheduler="tcp://127.0.0.1:9")


# ------------------------------------------------------------------ a batch


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    """A batch of two short runs and one on a dataset that is not one, on two workers."""
    folder = tmp_path_factory.mktemp("batch")
    (folder / "light.yaml").write_text(LIGHT)
    (folder / "broken.mcap").write_bytes(b"not a bag")
    spec = write(
        folder / "spec.yaml",
        """
        inputs:
          - {world: random}
          - {dataset: broken.mcap, name: broken}
        seeds: [1, 2]
        duration: 3
        config: light.yaml
        retries: 1
        """,
    )
    out = folder / "out"
    code = main(["batch", str(spec), "-o", str(out), "--workers", "2"])
    return folder, spec, out, code


def rows(out):
    with open(out / "batch.csv", newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_a_batch_keeps_every_finished_run_and_records_the_failed(batch):
    folder, _, out, code = batch
    assert code == 1  # a run failed
    table = rows(out)
    assert [r["run"] for r in table] == [
        "random-seed1", "random-seed2", "broken-seed1", "broken-seed2"
    ]  # fmt: skip
    doc = json.loads((out / "batch.json").read_text())
    assert [r["run"] for r in doc["rows"]] == [r["run"] for r in table]
    for r, j in zip(table[:2], doc["rows"][:2], strict=True):
        assert r["status"] == "complete" and r["error"] == ""
        assert verify(out / r["folder"]) == []  # complete, every file as hashed
        assert int(r["frames"]) == 120 and r["kind"] == "world" and r["world"] == "random"
        assert 0 < float(r["ate_rmse_m"]) < 0.05
        assert j["worker"].startswith("tcp://")  # ran on a Dask worker
        metrics = json.loads((out / r["folder"] / "metrics.json").read_text())
        assert j["ate_rmse_m"] == metrics["trajectory"]["slam"]["ate"]["rmse"]
    for r, j in zip(table[2:], doc["rows"][2:], strict=True):
        assert set(j) == set(table[0]) and j["ate_rmse_m"] is None
        assert r["status"] == "failed" and r["kind"] == "dataset"
        assert r["error"].startswith("DatasetError: ") and "broken.mcap" in r["error"]
        assert not (out / r["folder"]).exists()
    assert table[0]["ate_rmse_m"] != table[1]["ate_rmse_m"]  # the seeds differ


def _content(folder):
    """A run folder's files by hash, and its metrics/summary without what names the
    folder or times the run."""
    m = read_manifest(folder)
    files = {k: v["sha256"] for k, v in m["files"].items()}
    for name in ("metrics.json", "summary.json", "report.html"):
        files.pop(name)
    metrics = json.loads((folder / "metrics.json").read_text())
    metrics["trajectory"].pop("run")
    summary = json.loads((folder / "summary.json").read_text())
    summary.pop("seconds")
    return files, metrics, summary


@pytest.mark.slow
def test_a_batch_run_is_the_run_made_alone(batch, tmp_path):
    folder, _, out, _ = batch
    alone = tmp_path / "alone"
    args = ["run", "random", "--duration", "3", "--seed", "2", "-c", str(folder / "light.yaml")]
    assert main([*args, "-o", str(alone)]) == 0
    assert _content(alone) == _content(out / "random-seed2")


@pytest.mark.slow
def test_a_second_batch_refuses_then_resumes(batch, capsys):
    folder, spec, out, _ = batch
    before = (out / "random-seed1" / "run.json").read_text()
    table = (out / "batch.csv").read_text()
    assert main(["batch", str(spec), "-o", str(out), "--workers", "2"]) == 1
    assert "--resume" in capsys.readouterr().err
    assert (out / "batch.csv").read_text() == table
    # --resume keeps the complete runs (not run again) and tries the failed ones again.
    assert main(["batch", str(spec), "-o", str(out), "--workers", "2", "--resume"]) == 1
    again = rows(out)
    assert [r["status"] for r in again] == ["kept", "kept", "failed", "failed"]
    assert (out / "random-seed1" / "run.json").read_text() == before
    assert again[0]["ate_rmse_m"] == rows_before(table)[0]["ate_rmse_m"]


def rows_before(text):
    return list(csv.DictReader(text.splitlines()))


def test_a_folder_that_is_not_a_run_is_never_replaced(tmp_path):
    spec = write(tmp_path / "s.yaml", "inputs: [random]\nduration: 1\n")
    out = tmp_path / "out"
    (out / "random-seed0").mkdir(parents=True)
    (out / "random-seed0" / "notes.txt").write_text("mine")
    from pcslam.batch import run_batch

    with pytest.raises(OutputError, match="not a pcslam run folder"):
        run_batch(spec, out, workers=1, overwrite=True)
    assert (out / "random-seed0" / "notes.txt").read_text() == "mine"
    assert not (out / "batch.csv").exists()


def test_the_example_spec_is_valid():
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "configs" / "batch_example.yaml"
    tasks = expand(read_spec(path), path, "runs/batch_example")
    assert len(tasks) == 8 and {t.config["slam"]["odometry"] for t in tasks} == {
        "wheels",
        "fused",
    }


# ------------------------------------------------------------------ the benches on it


def load_script(name):
    import importlib.util
    import sys
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "bench" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"bench_{name}_batch", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_the_matrix_bench_runs_its_jobs_on_dask_workers(tmp_path):
    """Its jobs go to two worker processes (the bench file loaded there by path); a job
    whose log is not there is a failed run with its error, not the end of the bench."""
    bench = load_script("matrix")
    job = {"input": "seattle", "kind": "log", "level": list(bench.DRIFTS)[0], "model": "wheels",
           "sections": {}, "data": str(tmp_path), "scans": 10}  # fmt: skip
    runs, failed = bench.run_all([{**job, "seed": 0}, {**job, "seed": 1}], 2)
    assert runs == []
    assert [f["seed"] for f in failed] == [0, 1]
    assert all(f["error"].startswith("DatasetError: ") for f in failed)
    assert all("seattle-corrected.log.gz" in f["error"] for f in failed)


@pytest.mark.slow
def test_the_consistency_bench_gives_the_same_runs_on_two_workers():
    import numpy as np

    bench = load_script("consistency")
    sections = {"world": {"name": "random"}, "simulate": {"duration": 1.0}}
    here = list(bench._runs(sections, 2, 1))
    there = list(bench._runs(sections, 2, 2))
    assert [a for _, a in here] == [a for _, a in there]
    for (a, _), (b, _) in zip(here, there, strict=True):
        assert set(a) == set(b)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    assert here[0][1] != here[1][1]  # the seeds differ


def test_the_docs_name_every_spec_field_and_column():
    from pathlib import Path

    from pcslam.batch.runner import COLUMNS
    from pcslam.batch.spec import BatchSpec, InputSpec

    text = (Path(__file__).resolve().parents[1] / "docs" / "batch.md").read_text()
    for name in BatchSpec.model_fields:
        assert f"| `{name}` |" in text, name
    for name in InputSpec.model_fields:
        assert f"| `inputs[].{name}` |" in text, name
    for name in COLUMNS:
        assert f"`{name}`" in text, name
