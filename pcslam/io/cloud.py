"""Point-cloud files: PLY, PCD and LAS/LAZ, chosen by the file's suffix.

Every file is written under a temporary name and renamed into place
(:func:`pcslam.io.atomic.atomic_path`), so an interrupted export never leaves a half file.

What each format carries:

- **PLY** (binary little-endian): ``x y z`` as float (float32 keeps 2 µm within 30 m of
  the origin, 0.1 mm within 1 km, well under the 2 cm voxels), optional ``nx ny nz``
  (float), ``red green blue`` (uchar), the sensor origin ``origin_x origin_y origin_z``
  (float) and ``sensor`` (uchar: 0 horizontal, 1 vertical scanner). Open3D, CloudCompare
  and MeshLab read it; the extra properties are ignored by readers that do not know them.
- **PCD** (v0.7, binary): the same fields under PCL's names (``normal_x``..., a packed
  ``rgb``), origins and sensor as extra fields; every float is 4 bytes (``F 4``), as PCL
  and Open3D's legacy reader require.
- **LAS / LAZ** (1.2, point format 0, or 2 with colours): coordinates at 1 mm scale with
  the offset at the cloud's minimum corner; the sensor id in ``point_source_id`` (0
  horizontal, 1 vertical); normals as float32 extra-bytes dimensions (``normal_x``...),
  origins as extra bytes of the points' own 1 mm scale and offset (``origin_x``...:
  integers compress to 60 % of the floats' size in LAZ). LAZ is compressed with lazrs.

:func:`write_registered_cloud` leaves the origins out of a PLY: it is the cloud for
viewers, and they would double its size; the LAZ (or LAS, PCD) keeps them for re-meshing.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pcslam import PcslamError
from pcslam.io.atomic import atomic_path

#: Suffixes :func:`write_cloud` understands.
CLOUD_FORMATS = (".ply", ".pcd", ".las", ".laz")

#: LAS coordinates are integers of this many metres.
LAS_SCALE = 0.001


class ExportError(PcslamError):
    """A result cannot be written in the asked format (bad suffix, bad arrays)."""


def _as_rows(name: str, a, n: int, cols: int) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 2 or a.shape != (n, cols):
        raise ExportError(f"{name} must be ({n}, {cols}) to go with {n} points, got {a.shape}.")
    return a


def _colors_u8(colors, n: int) -> np.ndarray:
    c = _as_rows("colors", colors, n, 3)
    if np.issubdtype(c.dtype, np.integer):
        if c.size and (c.min() < 0 or c.max() > 255):
            raise ExportError("integer colors must lie in 0..255.")
        return c.astype(np.uint8)
    c = np.asarray(c, dtype=float)
    if c.size and (not np.all(np.isfinite(c)) or c.min() < 0 or c.max() > 1):
        raise ExportError("float colors must lie in [0, 1] (or give uint8 0..255).")
    return np.round(c * 255.0).astype(np.uint8)


def write_cloud(
    path: str | os.PathLike,
    points: np.ndarray,
    *,
    origins: np.ndarray | None = None,
    colors: np.ndarray | None = None,
    normals: np.ndarray | None = None,
    sensor: np.ndarray | None = None,
) -> Path:
    """Write a point cloud; the format follows the suffix (see the module notes).

    Parameters
    ----------
    path : output file, ``.ply``, ``.pcd``, ``.las`` or ``.laz``.
    points : (n, 3) float, m
    origins : (n, 3) float or None, m — sensor origin of each point.
    colors : (n, 3) float in [0, 1], or uint8, or None.
    normals : (n, 3) float or None — unit normals.
    sensor : (n,) int or None — 0 horizontal, 1 vertical scanner.

    Returns
    -------
    Path — ``path``.

    Raises
    ------
    ExportError — unknown suffix (the message lists the supported ones), arrays of the
    wrong shape, non-finite points.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in CLOUD_FORMATS:
        raise ExportError(
            f"{path}: unknown point-cloud format {path.suffix or '(no suffix)'!r}; "
            f"use one of {', '.join(CLOUD_FORMATS)}."
        )
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ExportError(f"{path}: points must be (n, 3), got {pts.shape}.")
    if not np.all(np.isfinite(pts)):
        raise ExportError(f"{path}: points contain NaN or inf; drop them before writing.")
    n = len(pts)
    fields = {
        "origins": None if origins is None else _as_rows("origins", origins, n, 3).astype(float),
        "colors": None if colors is None else _colors_u8(colors, n),
        "normals": None if normals is None else _as_rows("normals", normals, n, 3).astype(float),
        "sensor": None,
    }
    if sensor is not None:
        s = np.asarray(sensor).reshape(-1)
        if s.size != n:
            raise ExportError(f"sensor must have one id per point ({n}), got {s.size}.")
        fields["sensor"] = s.astype(np.uint8)
    writer = {".ply": _write_ply, ".pcd": _write_pcd, ".las": _write_las, ".laz": _write_las}
    with atomic_path(path) as tmp:
        writer[suffix](tmp, pts, compress=suffix == ".laz", **fields)
    return path


def write_registered_cloud(
    path: str | os.PathLike,
    cloud,
    *,
    colors: np.ndarray | None = None,
    normals: np.ndarray | None = None,
) -> Path:
    """Write a :class:`~pcslam.mapping.cloud.RegisteredCloud` with its sensor ids, and its
    origins except in a PLY (see the module notes; :func:`write_cloud`)."""
    origins = None if Path(path).suffix.lower() == ".ply" else cloud.origins
    return write_cloud(
        path, cloud.points, origins=origins, colors=colors, normals=normals,
        sensor=cloud.sensor,
    )  # fmt: skip


def _record(pts, origins, colors, normals, sensor, names) -> np.ndarray:
    """A packed little-endian record array with the present fields."""
    real = names.get("real", "<f8")
    dtype = [(names["x"][i], real) for i in range(3)]
    if normals is not None:
        dtype += [(names["n"][i], "<f4") for i in range(3)]
    if colors is not None:
        dtype += names["rgb_dtype"]
    if origins is not None:
        dtype += [(names["o"][i], real) for i in range(3)]
    if sensor is not None:
        dtype += [("sensor", "u1")]
    rec = np.empty(len(pts), dtype=dtype)
    for i in range(3):
        rec[names["x"][i]] = pts[:, i]
        if normals is not None:
            rec[names["n"][i]] = normals[:, i]
        if origins is not None:
            rec[names["o"][i]] = origins[:, i]
    if colors is not None:
        names["set_rgb"](rec, colors)
    if sensor is not None:
        rec["sensor"] = sensor
    return rec


def _write_ply(tmp: Path, pts, *, origins, colors, normals, sensor, compress) -> None:
    def set_rgb(rec, c):
        rec["red"], rec["green"], rec["blue"] = c[:, 0], c[:, 1], c[:, 2]

    names = {
        "x": ("x", "y", "z"),
        "n": ("nx", "ny", "nz"),
        "o": ("origin_x", "origin_y", "origin_z"),
        "rgb_dtype": [("red", "u1"), ("green", "u1"), ("blue", "u1")],
        "set_rgb": set_rgb,
    }
    rec = _record(pts, origins, colors, normals, sensor, {**names, "real": "<f4"})
    ply_type = {"<f8": "double", "<f4": "float", "|u1": "uchar"}
    lines = [
        "ply",
        "format binary_little_endian 1.0",
        "comment pcslam registered cloud (m, world frame)",
        f"element vertex {len(rec)}",
    ]
    lines += [f"property {ply_type[rec.dtype[name].str]} {name}" for name in rec.dtype.names]
    lines.append("end_header")
    with open(tmp, "wb") as fh:
        fh.write(("\n".join(lines) + "\n").encode("ascii"))
        fh.write(rec.tobytes())


def _write_pcd(tmp: Path, pts, *, origins, colors, normals, sensor, compress) -> None:
    def set_rgb(rec, c):
        packed = (c[:, 0].astype(np.uint32) << 16) | (c[:, 1].astype(np.uint32) << 8) | c[:, 2]
        rec["rgb"] = packed.astype("<u4").view("<f4")

    names = {
        "x": ("x", "y", "z"),
        "n": ("normal_x", "normal_y", "normal_z"),
        "o": ("origin_x", "origin_y", "origin_z"),
        # PCL's packed colour: the bytes of 0x00RRGGBB read as a float.
        "rgb_dtype": [("rgb", "<f4")],
        "set_rgb": set_rgb,
        # PCL and Open3D's legacy reader take 4-byte floats only.
        "real": "<f4",
    }
    rec = _record(pts, origins, colors, normals, sensor, names)
    kinds = {"<f8": ("8", "F"), "<f4": ("4", "F"), "|u1": ("1", "U")}
    cols = [kinds[rec.dtype[name].str] for name in rec.dtype.names]
    header = [
        "# .PCD v0.7 - Point Cloud Data file format (pcslam)",
        "VERSION 0.7",
        "FIELDS " + " ".join(rec.dtype.names),
        "SIZE " + " ".join(c[0] for c in cols),
        "TYPE " + " ".join(c[1] for c in cols),
        "COUNT " + " ".join("1" for _ in cols),
        f"WIDTH {len(rec)}",
        "HEIGHT 1",
        "VIEWPOINT 0 0 0 1 0 0 0",
        f"POINTS {len(rec)}",
        "DATA binary",
    ]
    with open(tmp, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(rec.tobytes())


def _write_las(tmp: Path, pts, *, origins, colors, normals, sensor, compress) -> None:
    import laspy

    las = laspy.create(point_format=2 if colors is not None else 0, file_version="1.2")
    lo = np.floor(pts.min(axis=0)) if len(pts) else np.zeros(3)
    span = (pts.max(axis=0) - lo) if len(pts) else np.zeros(3)
    if np.any(span / LAS_SCALE >= 2**31 - 1):
        raise ExportError(
            f"{tmp.name}: the cloud spans {span.max():.0f} m, more than LAS stores at 1 mm; "
            "write PLY or PCD instead."
        )
    las.header.offsets = lo
    las.header.scales = np.full(3, LAS_SCALE)
    extra = []
    if normals is not None:
        extra += [laspy.ExtraBytesParams(name=f"normal_{a}", type=np.float32) for a in "xyz"]
    if origins is not None:
        if len(pts) and np.abs(origins - lo).max() / LAS_SCALE >= 2**31 - 1:
            raise ExportError(
                f"{tmp.name}: the sensor origins lie farther from the cloud than LAS stores "
                "at 1 mm; write PLY or PCD instead."
            )
        extra += [
            laspy.ExtraBytesParams(
                name=f"origin_{a}",
                type=np.int32,
                scales=np.array([LAS_SCALE]),
                offsets=np.array([lo[i]]),
            )
            for i, a in enumerate("xyz")
        ]
    if extra:
        las.add_extra_dims(extra)
    las.x, las.y, las.z = pts[:, 0], pts[:, 1], pts[:, 2]
    if sensor is not None:
        las.point_source_id = sensor.astype(np.uint16)
    if colors is not None:
        # LAS colours are 16-bit: 0..255 maps to 0..65535.
        c16 = colors.astype(np.uint16) * np.uint16(257)
        las.red, las.green, las.blue = c16[:, 0], c16[:, 1], c16[:, 2]
    for i, a in enumerate("xyz"):
        if normals is not None:
            las[f"normal_{a}"] = normals[:, i].astype(np.float32)
        if origins is not None:
            las[f"origin_{a}"] = origins[:, i]
    with open(tmp, "wb") as fh:
        las.write(fh, do_compress=compress)


__all__ = ["CLOUD_FORMATS", "ExportError", "write_cloud", "write_registered_cloud"]


#: PLY property types -> numpy little-endian dtypes (binary_little_endian files).
_PLY_DTYPES = {
    "double": "<f8", "float64": "<f8", "float": "<f4", "float32": "<f4",
    "uchar": "u1", "uint8": "u1", "char": "i1", "int8": "i1", "ushort": "<u2",
    "uint16": "<u2", "short": "<i2", "int16": "<i2", "uint": "<u4", "uint32": "<u4",
    "int": "<i4", "int32": "<i4",
}  # fmt: skip


def read_cloud(path: str | os.PathLike) -> dict[str, np.ndarray | None]:
    """Read a cloud with its pcslam fields (as written here): a binary little-endian PLY,
    or a LAS/LAZ file.

    Other readers (Open3D, CloudCompare) drop the sensor origins; re-meshing needs them.

    Parameters
    ----------
    path : a ``.ply`` file with one ``vertex`` element (``x y z`` and optionally
        ``origin_x origin_y origin_z``, ``sensor``, normals, colours), or a ``.las`` /
        ``.laz`` file (origins in ``origin_x``... extra bytes, the sensor in
        ``point_source_id``).

    Returns
    -------
    dict — ``points (n, 3)`` float, ``origins (n, 3)`` float or None, ``sensor (n,)``
    uint8 or None.

    Raises
    ------
    ExportError — missing, or not a binary little-endian PLY with a vertex element and
    x, y, z, or not a LAS file laspy reads.
    """
    path = Path(path)
    if not path.is_file():
        raise ExportError(f"{path}: cloud file not found.")
    if path.suffix.lower() in (".las", ".laz"):
        return _read_las(path)
    with open(path, "rb") as fh:
        if fh.readline().strip() != b"ply":
            raise ExportError(f"{path}: not a PLY file (no 'ply' magic line).")
        fields: list[tuple[str, str]] = []
        n = None
        fmt = None
        element = None
        while True:
            line = fh.readline()
            if not line:
                raise ExportError(f"{path}: PLY header has no end_header line.")
            words = line.decode("ascii", errors="replace").split()
            if not words or words[0] in ("comment", "obj_info"):
                continue
            if words[0] == "end_header":
                break
            if words[0] == "format":
                fmt = words[1]
            elif words[0] == "element":
                element = words[1]
                if element == "vertex":
                    n = int(words[2])
                elif n is not None:
                    raise ExportError(f"{path}: only a single vertex element is supported.")
            elif words[0] == "property" and element == "vertex":
                if words[1] == "list" or words[1] not in _PLY_DTYPES:
                    raise ExportError(f"{path}: unsupported vertex property {' '.join(words)}.")
                fields.append((words[2], _PLY_DTYPES[words[1]]))
        if fmt != "binary_little_endian":
            raise ExportError(
                f"{path}: PLY format {fmt!r}; read_cloud reads the binary little-endian "
                "clouds pcslam writes (convert others with Open3D)."
            )
        names = [f[0] for f in fields]
        if n is None or not {"x", "y", "z"} <= set(names):
            raise ExportError(f"{path}: PLY has no vertex element with x, y, z.")
        dtype = np.dtype(fields)
        data = fh.read(n * dtype.itemsize)
    if len(data) < n * dtype.itemsize:
        raise ExportError(f"{path}: file is truncated ({len(data)} of {n * dtype.itemsize} bytes).")
    rec = np.frombuffer(data, dtype=dtype, count=n)
    points = np.column_stack([rec["x"], rec["y"], rec["z"]]).astype(float)
    origins = None
    if {"origin_x", "origin_y", "origin_z"} <= set(names):
        origins = np.column_stack([rec["origin_x"], rec["origin_y"], rec["origin_z"]]).astype(float)
    sensor = np.array(rec["sensor"], dtype=np.uint8) if "sensor" in names else None
    return {"points": points, "origins": origins, "sensor": sensor}


def _read_las(path: Path) -> dict[str, np.ndarray | None]:
    import laspy

    try:
        las = laspy.read(path)
    except Exception as exc:  # laspy raises several kinds on a bad file
        raise ExportError(f"{path}: cannot read as LAS/LAZ ({exc}).") from None
    points = np.column_stack([las.x, las.y, las.z]).astype(float)
    dims = set(las.point_format.extra_dimension_names)
    origins = None
    if {"origin_x", "origin_y", "origin_z"} <= dims:
        origins = np.column_stack([np.asarray(las[f"origin_{a}"]) for a in "xyz"]).astype(float)
    sensor = np.asarray(las.point_source_id).astype(np.uint8)
    return {"points": points, "origins": origins, "sensor": sensor}
