"""Output safety: what the user named is never removed, runs are whole or marked, and
every refusal is one line on stderr with exit code 1."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import helpers
import numpy as np
import pytest

from pcslam import OutputError
from pcslam.cli import main
from pcslam.io.atomic import TEMP_TAG, atomic_path, clean_stale, temp_entry, write_text
from pcslam.io.runfolder import MANIFEST, RunFolder, read_manifest, verify

LIGHT = helpers.LIGHT
#: The short office run of these tests: `pcslam run` with these arguments and LIGHT.
RUN_ARGS = ["run", "office", "--duration", "4", "--seed", "0"]


def _user_folder(path: Path) -> Path:
    """A folder of the user's: one file in it, to check it is never removed."""
    path.mkdir(parents=True)
    (path / "notes.txt").write_text("mine\n")
    return path


def _intact(path: Path) -> bool:
    return (path / "notes.txt").read_text() == "mine\n"


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.count("\n") == 1 and err.startswith("error: "), err
    return err


def _temps(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if TEMP_TAG in p.name)


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


@pytest.fixture(scope="module")
def light(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("cfg") / "light.yaml"
    path.write_text(LIGHT)
    return path


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory, light) -> Path:
    """The short office run, written as `-o run` from its own folder (so the paths it
    records are those of every other run made the same way)."""
    where = tmp_path_factory.mktemp("clean")
    old = os.getcwd()
    os.chdir(where)
    try:
        assert main([*RUN_ARGS, "-o", "run", "-c", str(light)]) == 0
    finally:
        os.chdir(old)
    return where / "run"


# --------------------------------------------------------------------------------------
# the atomic writer
# --------------------------------------------------------------------------------------


def test_a_file_never_replaces_a_folder(tmp_path):
    folder = _user_folder(tmp_path / "project")
    with pytest.raises(OutputError, match="is a folder"):
        write_text(folder, "x")
    assert _intact(folder)
    with pytest.raises(OutputError, match="is a folder"):  # found only at the end
        with atomic_path(folder) as tmp:
            tmp.write_text("x")
    assert _intact(folder) and _temps(tmp_path) == []


def test_a_folder_replaces_a_folder_only_when_nothing_is_lost(tmp_path):
    folder = _user_folder(tmp_path / "bag")
    with pytest.raises(OutputError, match="notes.txt"):
        with atomic_path(folder) as tmp:
            tmp.mkdir()
            (tmp / "metadata.yaml").write_text("new\n")
    assert _intact(folder) and not (folder / "metadata.yaml").exists()
    with atomic_path(folder) as tmp:  # every old entry written again: replaced
        tmp.mkdir()
        (tmp / "notes.txt").write_text("new\n")
    assert (folder / "notes.txt").read_text() == "new\n" and _temps(tmp_path) == []
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="is a file"):
        with atomic_path(tmp_path / "f", kind="folder"):
            raise AssertionError("the check comes before the work")


def test_leftovers_of_killed_writers_are_cleaned_and_nothing_else(tmp_path):
    dead = _dead_pid()
    stale = temp_entry(tmp_path / "mesh.glb")
    stale = stale.with_name(stale.name.replace(f"-{os.getpid()}-", f"-{dead}-"))
    (stale / "mesh.glb").mkdir(parents=True)
    live = temp_entry(tmp_path / "cloud.ply")  # this process: still writing
    live.mkdir()
    other_host = tmp_path / f".a.ply{TEMP_TAG}000000-{dead}-0123abcd"
    other_host.mkdir()
    lookalike = tmp_path / ".notes.txt.tmp"
    lookalike.write_text("mine\n")
    write_text(tmp_path / "x.txt", "x")
    left = {p.name for p in tmp_path.iterdir()}
    assert stale.name not in left
    assert {live.name, other_host.name, lookalike.name, "x.txt"} <= left


def test_a_folder_swap_cut_by_a_kill_is_completed(tmp_path):
    """Killed between moving the old folder aside and the new one in: the next write
    there puts the finished new folder in place (nothing is lost)."""
    final = tmp_path / "run"
    entry = temp_entry(final)
    entry = entry.with_name(entry.name.replace(f"-{os.getpid()}-", f"-{_dead_pid()}-"))
    (entry / "run").mkdir(parents=True)
    (entry / "run" / "new.txt").write_text("new\n")
    (entry / ".pcslam-old").mkdir()
    clean_stale(tmp_path)
    assert (final / "new.txt").read_text() == "new\n" and _temps(tmp_path) == []


def test_two_runs_given_the_same_default_name_get_two_folders(tmp_path):
    a = RunFolder(tmp_path / "20250101-120000", unique=True)
    b = RunFolder(tmp_path / "20250101-120000", unique=True)
    with a, b:  # both open at once, as two runs started in the same second
        (a.path / "a.txt").write_text("a")
        (b.path / "b.txt").write_text("b")
    assert a.final.name == "20250101-120000" and b.final.name == "20250101-120000-2"
    assert (a.final / "a.txt").is_file() and (b.final / "b.txt").is_file()
    assert verify(a.final) == [] and verify(b.final) == []
    assert _temps(tmp_path) == []


def test_a_failed_run_leaves_nothing_and_an_old_run_survives(tmp_path):
    with pytest.raises(RuntimeError):
        with RunFolder(tmp_path / "run") as folder:
            (folder.path / "config.yaml").write_text("seed: 0\n")
            raise RuntimeError("crashed")
    assert list(tmp_path.iterdir()) == []
    with RunFolder(tmp_path / "run") as folder:
        (folder.path / "a.txt").write_text("first")
    with pytest.raises(RuntimeError):
        with RunFolder(tmp_path / "run", overwrite=True) as folder:
            (folder.path / "a.txt").write_text("second")
            raise RuntimeError("crashed")
    assert (tmp_path / "run" / "a.txt").read_text() == "first"
    assert verify(tmp_path / "run") == [] and _temps(tmp_path) == []


def test_run_folder_rules_for_an_existing_folder(tmp_path):
    mine = _user_folder(tmp_path / "mine")
    with pytest.raises(OutputError, match="without pcslam's run.json"):
        RunFolder(mine, overwrite=True).__enter__()
    assert _intact(mine)
    empty = tmp_path / "empty"
    empty.mkdir()
    with RunFolder(empty) as folder:  # an empty folder is fine to use
        (folder.path / "a.txt").write_text("a")
    with pytest.raises(OutputError, match="--overwrite"):
        RunFolder(empty).__enter__()
    (empty / "notes.txt").write_text("mine\n")  # the user's file in a run folder
    with pytest.raises(OutputError, match="notes.txt"):
        RunFolder(empty, overwrite=True).__enter__()
    assert (empty / "notes.txt").is_file() and (empty / "a.txt").is_file()
    assert _temps(tmp_path) == []


def test_a_run_into_dot_fills_the_empty_folder_it_names(tmp_path, monkeypatch):
    (tmp_path / "out").mkdir()
    monkeypatch.chdir(tmp_path / "out")
    with RunFolder(".") as folder:  # (its temporary sibling goes beside it, named "out")
        (folder.path / "a.txt").write_text("a")
    assert folder.final == tmp_path / "out" and verify(tmp_path / "out") == []
    assert sorted(os.listdir(tmp_path)) == ["out"]


# --------------------------------------------------------------------------------------
# the command line refuses, in one line, before the work
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv",
    [
        ["config", "dump", "-o", "{dir}"],
        ["world", "show", "random", "-o", "{dir}"],
        ["world", "export", "random", "-o", "{dir}.glb"],
        ["simulate", "random", "--duration", "1", "-o", "{dir}"],
        ["run", "random", "--duration", "1", "-o", "{dir}"],
        ["run", "random", "--duration", "1", "-o", "{dir}", "--overwrite"],
        ["slam", "{bag}", "-o", "{dir}", "--overwrite"],
    ],
    ids=["config-dump", "world-show", "world-export", "simulate", "run", "run-overwrite", "slam"],
)
def test_an_existing_folder_of_the_user_is_refused(argv, tmp_path, capsys, monkeypatch):
    folder = _user_folder(tmp_path / "project")
    if "{dir}.glb" in argv:
        folder = _user_folder(tmp_path / "project.glb")
    bag = tmp_path / "run.mcap"
    if "{bag}" in argv:
        assert main(["simulate", "random", "--duration", "1", "-o", str(bag)]) == 0
        capsys.readouterr()
    work = []
    import pcslam.pipeline

    real = pcslam.pipeline.simulate_world
    monkeypatch.setattr(pcslam.pipeline, "simulate_world", lambda *a: work.append(1) or real(*a))
    args = [a.format(dir=tmp_path / "project", bag=bag) for a in argv]
    assert main(args) == 1
    err = _one_error_line(capsys)
    assert "project" in err
    assert _intact(folder) and sorted(os.listdir(folder)) == ["notes.txt"]
    assert work == []  # refused before simulating
    assert _temps(tmp_path) == []


def test_a_file_is_not_replaced_by_a_bag_or_a_run(tmp_path, capsys):
    mine = tmp_path / "run.mcap"
    mine.write_text("mine\n")
    for argv in (["simulate", "random", "--duration", "1"], ["run", "random", "--duration", "1"]):
        assert main([*argv, "-o", str(mine)]) == 1
        assert "is a file" in _one_error_line(capsys)
        assert mine.read_text() == "mine\n"


@pytest.mark.parametrize("where", ["under-a-file", "proc"])
@pytest.mark.parametrize(
    "argv",
    [
        ["config", "dump", "-o"],
        ["world", "show", "random", "-o"],
        ["world", "export", "random", "-o"],
        ["simulate", "random", "--duration", "1", "-o"],
        ["run", "random", "--duration", "1", "-o"],
    ],
    ids=["config-dump", "world-show", "world-export", "simulate", "run"],
)
def test_an_unwritable_location_is_refused_before_the_work(
    argv, where, tmp_path, capsys, monkeypatch
):
    if where == "proc":
        if not Path("/proc/self").is_dir():
            pytest.skip("no /proc here")
        target = "/proc/pcslam-out/x.ply"
    else:
        (tmp_path / "afile").write_text("mine\n")
        target = str(tmp_path / "afile" / "x.ply")
    import pcslam.pipeline

    work = []
    monkeypatch.setattr(pcslam.pipeline, "simulate_world", lambda *a: work.append(1))
    assert main([*argv, target]) == 1
    err = _one_error_line(capsys)
    assert "afile is a file" in err or "cannot write in /proc" in err
    assert work == []
    if where != "proc":
        assert (tmp_path / "afile").read_text() == "mine\n"


def test_simulate_replaces_its_own_bag(tmp_path, capsys):
    bag = tmp_path / "run.mcap"
    assert main(["simulate", "random", "--duration", "1", "-o", str(bag)]) == 0
    assert main(["simulate", "random", "--duration", "2", "-o", str(bag)]) == 0
    from pcslam.datasets import open_dataset

    assert open_dataset(bag).info.n_scans == 80
    (bag / "notes.txt").write_text("mine\n")  # now it holds something of the user's
    capsys.readouterr()
    assert main(["simulate", "random", "--duration", "1", "-o", str(bag)]) == 1
    _one_error_line(capsys)
    assert (bag / "notes.txt").is_file() and open_dataset(bag).info.n_scans == 80


def test_run_on_a_bad_dataset_leaves_no_folder(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x00not a bag\xff" * 10)
    out = tmp_path / "out"
    assert main(["run", "--dataset", str(bad), "-o", str(out)]) == 1
    _one_error_line(capsys)
    assert sorted(os.listdir(tmp_path)) == ["bad.mcap"]


def test_both_verbose_and_quiet_is_an_error(capsys):
    assert main(["-v", "-q", "worlds"]) == 1
    _one_error_line(capsys)


def test_library_warnings_reach_stderr_unless_quiet(tmp_path, capsys, monkeypatch):
    import logging

    import pcslam.pipeline

    def warn(*a, **k):
        logging.getLogger("pcslam.datasets.carmen").warning("3 scans skipped: %s", "test")
        logging.getLogger("pcslam.pipeline").info("what a step did")
        raise pcslam.PcslamError("stop here")

    monkeypatch.setattr(pcslam.pipeline, "simulate_world", warn)
    args = ["simulate", "random", "-o", str(tmp_path / "b.mcap")]
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "warning: 3 scans skipped: test" in err and "what a step did" not in err
    assert main(["-v", *args]) == 1
    assert "info: what a step did" in capsys.readouterr().err
    assert main(["-q", *args]) == 1
    assert capsys.readouterr().err.splitlines() == ["error: stop here"]


# --------------------------------------------------------------------------------------
# run folders: manifest, overwrite, latest, no writes outside
# --------------------------------------------------------------------------------------


def test_a_run_is_complete_with_its_manifest_and_writes_nothing_beside(clean_run):
    assert verify(clean_run) == []
    m = read_manifest(clean_run)
    assert m["status"] == "complete" and m["world"]["name"] == "office"
    assert "trajectory.tum" in m["files"] and "run.mcap/metadata.yaml" in m["files"]
    assert m["command"][:2] == ["pcslam", "run"]
    assert sorted(os.listdir(clean_run.parent)) == ["run"]  # nothing outside the folder
    metrics = json.loads((clean_run / "metrics.json").read_text())
    assert metrics["trajectory"]["run"] == "run"  # its final name, not the temporary one
    for name in m["files"]:
        assert TEMP_TAG not in (clean_run / name).read_bytes().decode("latin-1"), name


def test_latest_is_a_link_or_left_alone(clean_run, tmp_path, capsys, monkeypatch, light):
    monkeypatch.chdir(tmp_path)
    latest = _user_folder(tmp_path / "runs" / "latest")
    import pcslam.pipeline

    def fake_run(cfg, out, progress=None, **kw):  # (the run itself is tested elsewhere)
        with RunFolder(out, unique=kw["unique"]) as folder:
            shutil.copy(clean_run / "config.yaml", folder.path / "config.yaml")
        return pcslam.pipeline.RunResult(out=folder.final)

    monkeypatch.setattr(pcslam.pipeline, "run", fake_run)
    import datetime
    from types import SimpleNamespace

    import pcslam.cli

    frozen = SimpleNamespace(now=lambda: datetime.datetime(2025, 1, 1, 12, 0, 0))
    monkeypatch.setattr(pcslam.cli, "_dt", SimpleNamespace(datetime=frozen))  # one second
    assert main(["run"]) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "latest" in err and "not a symbolic link" in err
    assert _intact(latest)
    latest.joinpath("notes.txt").unlink()
    latest.rmdir()
    latest.symlink_to("elsewhere")  # a link is ours to move
    assert main(["run"]) == 0 and main(["run"]) == 0
    runs = sorted(p.name for p in (tmp_path / "runs").iterdir() if p.name != "latest")
    assert runs == ["20250101-120000", "20250101-120000-2", "20250101-120000-3"]
    assert os.readlink(latest) == "20250101-120000-3"


# --------------------------------------------------------------------------------------
# evaluate adds, never removes
# --------------------------------------------------------------------------------------


@pytest.fixture()
def run_copy(clean_run, tmp_path) -> Path:
    out = tmp_path / "run"
    shutil.copytree(clean_run, out, symlinks=True)
    return out


def test_evaluate_keeps_every_section_and_refreshes_the_report(run_copy, capsys):
    metrics_before = (run_copy / "metrics.json").read_bytes()
    sections = set(json.loads(metrics_before))
    assert {"trajectory", "cloud", "landmarks", "mesh"} <= sections
    page_before = (run_copy / "report.html").read_text()
    assert main(["evaluate", str(run_copy), "-r", str(run_copy / "run.mcap")]) == 0
    assert (run_copy / "metrics.json").read_bytes() == metrics_before
    evaluation = json.loads((run_copy / "evaluation.json").read_text())
    assert evaluation["reference"]["matched"] == 160
    page = (run_copy / "report.html").read_text()
    assert "<h3>evaluation</h3>" in page and "<h3>evaluation</h3>" not in page_before
    assert verify(run_copy) == []
    assert "evaluation.json" in read_manifest(run_copy)["files"]


def test_refreshing_an_unchanged_report_draws_the_same_page(run_copy):
    from pcslam.pipeline import refresh_report

    before = (run_copy / "report.html").read_bytes()
    refresh_report(run_copy)
    assert (run_copy / "report.html").read_bytes() == before


def test_evaluate_refuses_a_reference_from_another_world(run_copy, tmp_path, capsys):
    other = tmp_path / "other.mcap"
    assert main(["simulate", "corridor_loop", "--duration", "4", "-o", str(other)]) == 0
    capsys.readouterr()
    before = {p: p.read_bytes() for p in run_copy.rglob("*") if p.is_file()}
    assert main(["evaluate", str(run_copy), "-r", str(other)]) == 1
    err = _one_error_line(capsys)
    assert "corridor_loop" in err and "office" in err
    assert {p: p.read_bytes() for p in run_copy.rglob("*") if p.is_file()} == before


def test_evaluate_refuses_a_bag_whose_truth_is_not_the_runs(run_copy, tmp_path, capsys, light):
    """The same world and stamps, another route speed: another truth."""
    faster = tmp_path / "fast.yaml"
    faster.write_text("robot: {max_speed: 0.9}\n")
    other = tmp_path / "fast.mcap"
    args = ["simulate", "office", "--duration", "4", "-c", str(faster), "-o", str(other)]
    assert main(args) == 0
    capsys.readouterr()
    assert main(["evaluate", str(run_copy), "-r", str(other)]) == 1
    assert "differs from the truth" in _one_error_line(capsys)
    assert not (run_copy / "evaluation.json").exists()


def test_evaluate_refuses_a_reference_sharing_too_few_stamps(run_copy, capsys):
    from pcslam.io import read_tum, write_tum

    stamps, poses = read_tum(run_copy / "ground_truth.tum")
    ref = write_tum(run_copy.parent / "few.tum", stamps + np.where(stamps < 0.2, 0, 1e3), poses)
    assert main(["evaluate", str(run_copy), "-r", str(ref)]) == 1
    assert "time stamps" in _one_error_line(capsys)


@pytest.mark.parametrize("damage", ["nan-trajectory", "binary-tum", "corrupt-log", "short"])
def test_evaluate_on_damaged_inputs_is_one_line(damage, run_copy, capsys):
    ref = None
    if damage == "nan-trajectory":
        lines = (run_copy / "trajectory.tum").read_text().splitlines()
        lines[5] = " ".join(["nan"] * 8)
        (run_copy / "trajectory.tum").write_text("\n".join(lines) + "\n")
    elif damage == "binary-tum":
        ref = run_copy.parent / "ref.tum"
        ref.write_bytes(bytes(range(256)) * 4)
    elif damage == "corrupt-log":
        data = bytearray((run_copy / "slam_log.npz").read_bytes())
        data[100:4000] = b"\xff" * 3900
        (run_copy / "slam_log.npz").write_bytes(bytes(data))
    else:
        ref = run_copy.parent / "ref.tum"
        ref.write_text("0 1 2 3\n")
    argv = ["evaluate", str(run_copy)] + (["-r", str(ref)] if ref else [])
    assert main(argv) == 1
    err = _one_error_line(capsys)
    assert ("slam_log.npz" in err) == (damage == "corrupt-log")
    assert not (run_copy / "evaluation.json").exists()


def test_remesh_updates_the_manifest_and_refuses_a_folder_as_output(run_copy, capsys):
    folder = _user_folder(run_copy.parent / "meshes")
    assert main(["mesh", str(run_copy), "--method", "alpha", "-o", str(folder)]) == 1
    _one_error_line(capsys)
    assert _intact(folder)
    before = read_manifest(run_copy)["files"]["mesh.ply"]
    row = '<th>method</th><td class="s">alpha</td>'
    assert row not in (run_copy / "report.html").read_text()
    view_before = json.loads((run_copy / "figures" / "view3d.json").read_text())["data"]
    assert main(["mesh", str(run_copy), "--method", "alpha"]) == 0
    m = read_manifest(run_copy)
    assert verify(run_copy) == [] and m["files"]["mesh.ply"] != before
    metrics = json.loads((run_copy / "metrics.json").read_text())
    assert metrics["mesh"]["method"] == "alpha" and "cloud" in metrics
    assert row in (run_copy / "report.html").read_text()
    # the 3D view shows the new mesh; its cloud and paths stay
    view = json.loads((run_copy / "figures" / "view3d.json").read_text())["data"]
    assert view[0]["type"] == "mesh3d" and view[0]["i"] != view_before[0]["i"]
    assert view[1:] == view_before[1:]


# --------------------------------------------------------------------------------------
# kills: `pcslam run` killed in each stage
# --------------------------------------------------------------------------------------

STAGES = ["simulate", "record", "slam", "map", "mesh", "evaluate", "report", "export"]
#: The stages the default suite kills in (the rest run with -m slow).
QUICK = {("record", "fresh"), ("export", "overwrite")}


def _parses(path: Path) -> None:
    """Read a file of a run by its kind; raise if it is damaged."""
    import yaml

    suffix = path.suffix.lower()
    if suffix == ".json":
        json.loads(path.read_text())
    elif suffix == ".yaml":
        yaml.safe_load(path.read_text())
    elif suffix == ".tum":
        from pcslam.io import read_tum

        read_tum(path)
    elif suffix == ".kitti":
        assert np.loadtxt(path).shape[1] == 12
    elif suffix == ".csv":
        import csv

        rows = list(csv.reader(path.read_text().splitlines()))
        assert len({len(r) for r in rows}) == 1
    elif suffix == ".npz":
        with np.load(path, allow_pickle=False) as npz:
            [npz[k] for k in npz.files]
    elif suffix in (".png", ".pgm"):
        from PIL import Image

        with Image.open(path) as im:
            im.load()
    elif suffix == ".ply" and path.name.startswith("cloud"):
        from pcslam.io.cloud import read_cloud

        assert len(read_cloud(path)["points"])
    elif suffix in (".ply", ".obj", ".glb", ".stl"):
        import trimesh

        assert len(trimesh.load(path, force="mesh").vertices)
    elif suffix == ".las":
        import laspy

        assert laspy.read(path).header.point_count > 0
    elif suffix == ".pcd":
        from pcslam._open3d import open3d

        assert len(open3d().io.read_point_cloud(str(path)).points)
    elif suffix == ".html":
        assert path.read_text().rstrip().endswith("</html>")
    elif suffix == ".mcap":
        if path.parent.suffix == ".mcap":  # (the storage file inside the bag folder)
            from pcslam.datasets import open_dataset

            assert open_dataset(path.parent).info.n_scans > 0


def _check_partial(entry: Path, name: str, stage: str) -> None:
    """A killed run's temporary folder: marked running (at the stage or later), every
    file in it whole."""
    work = entry / name
    m = read_manifest(work)
    assert m is not None and m["status"] == "running"
    assert STAGES.index(m["stage"]) >= STAGES.index(stage)
    for p in work.rglob("*"):
        inner = p.relative_to(work).parts
        if p.is_file() and not any(TEMP_TAG in part for part in inner):
            _parses(p)


def _kill_at(stage: str, cwd: Path, light: Path, extra=()) -> None:
    """Start the short office run in ``cwd`` (``-o run``) and SIGKILL it as soon as its
    manifest names ``stage``."""
    import signal
    import time

    repo = Path(__file__).resolve().parents[1]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(repo), os.environ.get("PYTHONPATH", "")]),
    }
    cmd = [sys.executable, "-m", "pcslam.cli", *RUN_ARGS, "-o", "run", "-c", str(light), *extra]
    proc = subprocess.Popen(
        cmd, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    seen = None
    try:
        while proc.poll() is None:
            for manifest in cwd.glob(f".run{TEMP_TAG}*/run/{MANIFEST}"):
                m = read_manifest(manifest.parent)
                if m is not None and m.get("stage") == stage:
                    os.kill(proc.pid, signal.SIGKILL)
                    seen = stage
                    break
            if seen:
                break
            time.sleep(0.005)
    finally:
        if proc.poll() is None and not seen:
            proc.kill()
        proc.wait()
    assert seen == stage, f"the run ended before its stage {stage!r}: {proc.stderr.read()!r}"


@pytest.mark.parametrize(
    ("stage", "mode"),
    [
        pytest.param(s, m, marks=() if (s, m) in QUICK else pytest.mark.slow, id=f"{s}-{m}")
        for s in STAGES
        for m in ("fresh", "overwrite")
    ],
)
def test_a_run_killed_in_a_stage_is_whole_or_marked(
    stage, mode, clean_run, light, tmp_path, monkeypatch
):
    """SIGKILL in a stage: the folder is the earlier complete run or absent, the killed
    run's temporary folder says where it stopped and holds only whole files, and a re-run
    (--overwrite) cleans it away and gives the clean run's results to the bit."""
    if mode == "overwrite":
        shutil.copytree(clean_run, tmp_path / "run", symlinks=True)
    _kill_at(stage, tmp_path, light, ["--overwrite"] if mode == "overwrite" else [])
    entries = _temps(tmp_path)
    assert len(entries) == 1
    _check_partial(entries[0], "run", stage)
    if mode == "overwrite":  # the earlier run is still there, whole
        assert verify(tmp_path / "run") == []
    else:
        assert not (tmp_path / "run").exists()
    monkeypatch.chdir(tmp_path)
    assert main([*RUN_ARGS, "-o", "run", "-c", str(light), "--overwrite"]) == 0
    assert _temps(tmp_path) == [] and verify(tmp_path / "run") == []
    for name in ("trajectory.tum", "metrics.json", "landmarks.json"):
        assert (tmp_path / "run" / name).read_bytes() == (clean_run / name).read_bytes(), name
