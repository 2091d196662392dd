"""Mesh files: each format read back by trimesh, errors, atomic writes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pcslam import PcslamError
from pcslam.io import mesh as mesh_io
from pcslam.io.mesh import MESH_FORMATS, Z_UP_TO_Y_UP, read_mesh, write_mesh


@pytest.fixture
def shape():
    m = trimesh.creation.icosphere(2)
    return np.asarray(m.vertices) + [10.123456789, -3.5, 1.25], np.asarray(m.faces)


@pytest.mark.parametrize("suffix", sorted(MESH_FORMATS))
def test_round_trip_through_trimesh(tmp_path, shape, suffix):
    v, f = shape
    colours = np.random.default_rng(0).random((len(v), 3))
    path = write_mesh(tmp_path / f"mesh{suffix}", v, f, vertex_colors=colours)
    assert path.is_file() and list(tmp_path.iterdir()) == [path]
    # STL keeps no shared vertices: let trimesh weld them to compare.
    back = trimesh.load(path, force="mesh", process=suffix == ".stl")
    assert len(back.vertices) == len(v) and len(back.faces) == len(f)
    tol = 1e-12 if suffix == ".obj" else 1e-5  # float32 positions elsewhere
    if suffix == ".stl":
        got = np.sort(np.asarray(back.vertices[back.faces]).reshape(-1, 3), axis=0)
        want = np.sort(v[f].reshape(-1, 3), axis=0)
        np.testing.assert_allclose(got, want, atol=tol)
    else:
        stored = v @ Z_UP_TO_Y_UP.T if suffix == ".glb" else v  # glTF is +Y up
        np.testing.assert_allclose(back.vertices, stored, atol=tol)
        np.testing.assert_array_equal(back.faces, f)
        rv, rf = read_mesh(path)
        np.testing.assert_allclose(rv, v, atol=tol)
        assert rf.dtype == np.int64 and rv.dtype == np.float64


def test_colours_survive_ply(tmp_path, shape):
    v, f = shape
    colours = np.tile([255, 0, 10], (len(v), 1)).astype(np.uint8)
    back = trimesh.load(write_mesh(tmp_path / "c.ply", v, f, vertex_colors=colours))
    np.testing.assert_array_equal(back.visual.vertex_colors[:, :3], colours)


def test_unknown_suffix_names_file_and_formats(tmp_path, shape):
    with pytest.raises(PcslamError, match=r"mesh\.xyz.*\.ply, \.obj, \.glb, \.stl"):
        write_mesh(tmp_path / "mesh.xyz", *shape)
    assert not list(tmp_path.iterdir())


def test_bad_arrays(tmp_path, shape):
    v, f = shape
    with pytest.raises(PcslamError, match="out of range"):
        write_mesh(tmp_path / "m.ply", v, f + len(v))
    with pytest.raises(PcslamError, match="vertex_colors"):
        write_mesh(tmp_path / "m.ply", v, f, vertex_colors=np.zeros((3, 3)))
    with pytest.raises(PcslamError, match="not found"):
        read_mesh(tmp_path / "missing.ply")


def test_failed_write_leaves_no_file(tmp_path, shape, monkeypatch):
    v, f = shape
    final = tmp_path / "mesh.ply"
    write_mesh(final, v, f)
    before = final.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(trimesh.Trimesh, "export", boom)
    with pytest.raises(OSError, match="disk full"):
        write_mesh(final, v, f[:2])
    with pytest.raises(OSError, match="disk full"):
        write_mesh(tmp_path / "new.glb", v, f)
    # The old file is untouched, no new file and no temporary is left behind.
    assert final.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mesh.ply"]
    assert mesh_io.MESH_FORMATS[".ply"] == "ply"


@pytest.mark.parametrize("top", [0, 9, 10, 99, 100, 123_456_789, 2**31 + 5])
def test_obj_face_text_is_printf_d(top):
    # The OBJ writer builds its face lines from digit arrays; the text must be "%d".
    rows = np.random.default_rng(top).integers(0, top + 1, (300, 3))
    rows[0] = [0, top, 10]
    want = "".join(f"f {a:d} {b:d} {c:d}\n" for a, b, c in rows.tolist()).encode()
    assert mesh_io._int_rows(b"f", rows) == want


def test_obj_positions_read_back_exactly(tmp_path):
    v = np.random.default_rng(2).normal(0.0, 30.0, (500, 3))
    f = np.arange(498)[:, None] + np.arange(3)[None, :]
    rv, rf = read_mesh(write_mesh(tmp_path / "m.obj", v, f))
    np.testing.assert_array_equal(rv, v)
    np.testing.assert_array_equal(rf, f)
