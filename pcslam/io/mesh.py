"""Mesh files: PLY, OBJ, GLB and STL, chosen by the file's suffix, written atomically.

pcslam's frame is z up; glTF's is +Y up, so a GLB is written turned -90° about x
(x -> x, z -> y, y -> -z: a rotation, nothing mirrored) with unit vertex normals, and read
back turned up again. The other formats keep z up.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pcslam import PcslamError
from pcslam.io.atomic import atomic_path

__all__ = ["MESH_FORMATS", "Z_UP_TO_Y_UP", "MeshFileError", "read_mesh", "write_mesh"]

#: suffix -> trimesh file type. PLY (binary), GLB and STL store float32 positions (a
#: micrometre at building scale), OBJ the shortest decimals that read back exactly; STL
#: keeps no shared vertices and no colours.
MESH_FORMATS: dict[str, str] = {".ply": "ply", ".obj": "obj", ".glb": "glb", ".stl": "stl"}

#: pcslam's z-up frame to glTF's +Y up (rows: the glTF axes in pcslam's).
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


class MeshFileError(PcslamError):
    """A mesh file cannot be written or read."""


def _file_type(path: Path) -> str:
    kind = MESH_FORMATS.get(path.suffix.lower())
    if kind is None:
        raise MeshFileError(
            f"{path}: unknown mesh format {path.suffix or '(no suffix)'!r}; name the file "
            f"with one of {', '.join(MESH_FORMATS)}."
        )
    return kind


def _colors(vertex_colors, n: int) -> np.ndarray | None:
    if vertex_colors is None:
        return None
    c = np.asarray(vertex_colors)
    if c.ndim != 2 or c.shape[0] != n or c.shape[1] not in (3, 4):
        raise MeshFileError(
            f"vertex_colors must be (v, 3) or (v, 4) for {n} vertices, got {c.shape}."
        )
    if np.issubdtype(c.dtype, np.floating):
        c = np.round(np.clip(c, 0.0, 1.0) * 255.0)
    c = c.astype(np.uint8)
    if c.shape[1] == 3:
        c = np.column_stack([c, np.full(n, 255, dtype=np.uint8)])
    return c


def _int_rows(prefix: bytes, rows: np.ndarray) -> bytes:
    """``prefix`` and the non-negative integers of each row, space-separated, one line a
    row: the text of ``"%d"`` per value, built from digit arrays at numpy speed."""
    rows = np.asarray(rows, dtype=np.int64)
    n, k = rows.shape
    if n == 0:
        return b""
    top = int(rows.max())
    width = max(1, len(str(top)))
    x = rows.astype(np.int32 if top < 2**31 else np.int64)
    # cell[i, j]: a space, then the digits of rows[i, j] right-aligned in ``width``.
    cell = np.empty((n, k, width + 1), dtype=np.uint8)
    cell[:, :, 0] = ord(" ")
    for w in range(width, 0, -1):
        cell[:, :, w] = x % 10
        x //= 10
    cell[:, :, 1:] += ord("0")
    # Digits of each value: 1 + the powers of ten it reaches.
    length = np.ones((n, k), dtype=np.int8)
    for e in range(1, width):
        length += rows >= 10**e
    keep = np.empty((n, k, width + 1), dtype=bool)
    keep[:, :, 0] = True
    keep[:, :, 1:] = np.arange(width, 0, -1, dtype=np.int8) <= length[:, :, None]
    line = np.empty((n, len(prefix) + k * (width + 1) + 1), dtype=np.uint8)
    line[:, : len(prefix)] = np.frombuffer(prefix, dtype=np.uint8)
    line[:, len(prefix) : -1] = cell.reshape(n, -1)
    line[:, -1] = ord("\n")
    mask = np.ones(line.shape, dtype=bool)
    mask[:, len(prefix) : -1] = keep.reshape(n, -1)
    return line[mask].tobytes()


def _write_obj(fh, vertices: np.ndarray, triangles: np.ndarray) -> None:
    """Positions and faces only: OBJ's per-corner normals would let readers split
    vertices. Positions are written as the shortest decimal that reads back to the same
    float64 (Python's ``repr``), so they are exact; faces are 1-based."""
    fh.write(b"# pcslam\n")
    fh.write("".join(map("v {!r} {!r} {!r}\n".format, *vertices.T.tolist())).encode("ascii"))
    fh.write(_int_rows(b"f", triangles + 1))


def write_mesh(
    path: str | Path,
    vertices: np.ndarray,
    triangles: np.ndarray,
    *,
    vertex_colors: np.ndarray | None = None,
    extras: dict | None = None,
) -> Path:
    """Write a triangle mesh; the format follows the suffix (.ply, .obj, .glb, .stl).

    The file is produced under a temporary name and renamed, so a failed write leaves
    no file under ``path``. A GLB is turned to glTF's +Y up and carries vertex normals.

    Parameters
    ----------
    path : file to write.
    vertices : (v, 3) float, m, z up.
    triangles : (t, 3) int
    vertex_colors : (v, 3|4) uint8, or float in [0, 1]; optional (not kept by STL).
    extras : JSON-able facts for a GLB's mesh ``extras`` (what the colours mean); other
        formats ignore them.

    Returns
    -------
    Path — ``path``.
    """
    import trimesh

    path = Path(path)
    kind = _file_type(path)
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or t.ndim != 2 or t.shape[1] != 3:
        raise MeshFileError(
            f"{path}: need vertices (v, 3) and triangles (t, 3), got {v.shape} and {t.shape}."
        )
    if t.size and (t.min() < 0 or t.max() >= len(v)):
        raise MeshFileError(f"{path}: triangle indices out of range for {len(v)} vertices.")
    if kind == "glb":
        v = v @ Z_UP_TO_Y_UP.T
    mesh = trimesh.Trimesh(
        vertices=v, faces=t, vertex_colors=_colors(vertex_colors, len(v)), process=False
    )
    if kind == "glb":
        mesh.metadata.update(extras or {})
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            if kind == "obj" and vertex_colors is None:
                _write_obj(fh, v, t)
            elif kind == "obj":
                # Positions and faces only: OBJ's per-corner normals would let readers
                # split vertices, and 17 digits keep the float64 positions exact.
                data = trimesh.exchange.obj.export_obj(
                    mesh,
                    include_normals=False,
                    include_texture=False,
                    include_color=True,
                    digits=17,
                )
                fh.write(data.encode("utf-8"))
            elif kind == "glb":
                _with_normals(mesh)
                mesh.export(file_obj=fh, file_type=kind, include_normals=True)
            else:
                mesh.export(file_obj=fh, file_type=kind)
    return path


def _with_normals(mesh) -> None:
    """Give ``mesh`` its vertex normals (area-weighted, unit length); a vertex no triangle
    uses gets +Y, as glTF wants every normal of unit length."""
    normals = np.array(mesh.vertex_normals, dtype=np.float64)
    unset = ~(np.linalg.norm(normals, axis=1) > 0.5)
    normals[unset] = (0.0, 1.0, 0.0)
    mesh.vertex_normals = normals


def read_mesh(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a mesh file's vertices ``(v, 3) float64`` and triangles ``(t, 3) int64``.

    Any format trimesh reads; a scene's geometries are concatenated. A glTF file (.glb,
    .gltf) is turned from its +Y up to z up.
    """
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise MeshFileError(f"{path}: mesh file not found.")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds on a bad file
        raise MeshFileError(f"{path}: cannot read as a mesh ({exc}).") from None
    v = np.asarray(mesh.vertices, dtype=np.float64)
    if path.suffix.lower() in (".glb", ".gltf"):
        v = v @ Z_UP_TO_Y_UP  # the inverse of a rotation: its transpose
    return v, np.asarray(mesh.faces, dtype=np.int64)
