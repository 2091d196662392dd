"""Output safety: what the user named is never removed, runs are whole or marked, and
every refusal is one line on stderr with exit code 1."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pcslam import OutputError
from pcslam.io.atomic import TEMP_TAG, atomic_path, clean_stale, temp_entry, write_text

LIGHT = """
mapping: {voxel_size: 0.05}
meshing: {voxel_size: 0.06}
evaluation: {samples: 5000, view_triangles: 2000}
"""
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
