"""Mesh-building helpers shared by every world generator.

One place for the pieces interiors are made of: axis-aligned and rotated boxes, wall slabs
with door openings and lintels, cylinders, rough (noise-displaced) rock surfaces, and the
2D footprint of the solids at the horizontal laser's height (the true wall segments).

Every solid is closed and wound outward, so a ray from free space hits a front face.
Solids may overlap: ray casting only needs the first surface, never a clean union.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh

from pcslam import WorldError

#: Height of the horizontal laser above the floor at which true walls are measured, m.
LASER_HEIGHT = 0.3


@dataclass(frozen=True)
class Solid:
    """A convex vertical prism: a 2D footprint polygon extruded from ``z0`` to ``z1``.

    Attributes
    ----------
    footprint : (k, 2) float, m — convex polygon, counter-clockwise corners.
    z0, z1 : float, m — bottom and top.
    wall : bool — whether its vertical faces count as true wall segments.
    """

    footprint: np.ndarray
    z0: float
    z1: float
    wall: bool = True

    def mesh(self) -> trimesh.Trimesh:
        """The closed, outward-wound prism."""
        return prism(self.footprint, self.z0, self.z1)


def check_params(name: str, given: dict[str, Any], defaults: dict[str, Any]) -> dict[str, Any]:
    """Merge generator parameters over their defaults, rejecting unknown names.

    Parameters
    ----------
    name : generator name, for the message.
    given : parameters the caller passed.
    defaults : every valid parameter with its default.

    Returns
    -------
    dict — ``defaults`` updated with ``given``.

    Raises
    ------
    WorldError — a parameter is not one of ``defaults``.
    """
    unknown = sorted(set(given) - set(defaults))
    if unknown:
        valid = ", ".join(f"{k}={defaults[k]!r}" for k in sorted(defaults))
        raise WorldError(
            f"world generator {name!r}: unknown parameter(s) {', '.join(unknown)}. "
            f"Valid parameters (with defaults): {valid}."
        )
    out = dict(defaults)
    out.update(given)
    return out


def box_solid(lo: Sequence[float], hi: Sequence[float], *, wall: bool = True) -> Solid:
    """Axis-aligned box from corner ``lo = (x0, y0, z0)`` to ``hi = (x1, y1, z1)``, m."""
    x0, y0, z0 = (float(v) for v in lo)
    x1, y1, z1 = (float(v) for v in hi)
    if not (x1 > x0 and y1 > y0 and z1 > z0):
        raise WorldError(f"box with empty extent {lo} .. {hi}: corners must increase.")
    fp = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    return Solid(fp, z0, z1, wall)


def rotated_box_solid(
    center: Sequence[float],
    size: Sequence[float],
    yaw: float,
    z0: float,
    z1: float,
    *,
    wall: bool = True,
) -> Solid:
    """Box of footprint ``size = (sx, sy)`` m centred at ``center = (x, y)``, turned by ``yaw``
    rad about z, from ``z0`` to ``z1`` m."""
    sx, sy = size[0] / 2.0, size[1] / 2.0
    local = np.array([[-sx, -sy], [sx, -sy], [sx, sy], [-sx, sy]])
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    return Solid(local @ rot.T + np.asarray(center, float)[:2], float(z0), float(z1), wall)


def prism(footprint: np.ndarray, z0: float, z1: float) -> trimesh.Trimesh:
    """Closed prism over a convex counter-clockwise polygon, wound outward.

    Parameters
    ----------
    footprint : (k, 2) float, m — convex, counter-clockwise.
    z0, z1 : float, m.
    """
    fp = np.asarray(footprint, dtype=float)
    k = len(fp)
    verts = np.vstack([np.c_[fp, np.full(k, z0)], np.c_[fp, np.full(k, z1)]])
    faces = []
    for i in range(k):
        j = (i + 1) % k
        # Side quad i -> j, seen from outside (polygon is CCW, so outside is to the right).
        faces += [[i, j, k + j], [i, k + j, k + i]]
    for i in range(1, k - 1):
        faces.append([k, k + i, k + i + 1])  # top, normal +z
        faces.append([0, i + 1, i])  # bottom, normal -z
    return trimesh.Trimesh(verts, np.asarray(faces, dtype=np.int64), process=False)


def wall_slab(
    p0: Sequence[float],
    p1: Sequence[float],
    *,
    thickness: float,
    height: float,
    doors: Iterable[tuple[float, float]] = (),
    door_height: float = 2.1,
    z0: float = 0.0,
) -> list[Solid]:
    """An axis-aligned wall from ``p0`` to ``p1`` (centre line), cut by door openings.

    Parameters
    ----------
    p0, p1 : (2,) float, m — end points of the centre line; the wall runs along x or y.
    thickness : float, m.
    height : float, m — top of the wall (its bottom is ``z0``).
    doors : iterable of ``(centre, width)`` — position along the wall measured from
        ``p0`` and opening width, m. Above each opening a lintel fills ``door_height``
        .. ``height``.
    door_height : float, m.
    z0 : float, m — bottom of the wall; slightly below the floor top closes any crack.

    Returns
    -------
    list of :class:`Solid` — the wall pieces and lintels.
    """
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    d = p1 - p0
    if abs(d[0]) > 1e-9 and abs(d[1]) > 1e-9:
        raise WorldError(f"wall {p0} -> {p1}: wall slabs must run along x or along y.")
    length = float(np.abs(d).sum())
    axis = 0 if abs(d[0]) > 1e-9 else 1
    sign = np.sign(d[axis])
    h = thickness / 2.0

    def piece(a: float, b: float, lo_z: float, hi_z: float) -> Solid:
        # a, b: distances along the wall from p0.
        q0, q1 = p0.copy(), p0.copy()
        q0[axis] += sign * a
        q1[axis] += sign * b
        lo = np.minimum(q0, q1)
        hi = np.maximum(q0, q1)
        lo[1 - axis] -= h
        hi[1 - axis] += h
        return box_solid((lo[0], lo[1], lo_z), (hi[0], hi[1], hi_z))

    cuts = sorted((float(c) - w / 2.0, float(c) + w / 2.0) for c, w in doors)
    solids: list[Solid] = []
    pos = 0.0
    for a, b in cuts:
        if a < pos - 1e-9 or b > length + 1e-9:
            raise WorldError(
                f"wall {p0.tolist()} -> {p1.tolist()}: door {a:.2f}..{b:.2f} m overlaps "
                "another door or leaves the wall."
            )
        if a > pos + 1e-9:
            solids.append(piece(pos, a, z0, height))
        solids.append(piece(a, b, door_height, height))  # lintel
        pos = b
    if pos < length - 1e-9:
        solids.append(piece(pos, length, z0, height))
    return solids


def cylinder(x: float, y: float, r: float, z0: float, z1: float, sections: int = 32):
    """Closed vertical cylinder, wound outward.

    Parameters
    ----------
    x, y, r : float, m — centre and radius.
    z0, z1 : float, m — bottom and top.
    sections : int — facets around.
    """
    tf = np.eye(4)
    tf[:3, 3] = [x, y, (z0 + z1) / 2.0]
    return trimesh.creation.cylinder(radius=r, height=z1 - z0, sections=sections, transform=tf)


def concatenate(meshes: Iterable[trimesh.Trimesh]) -> trimesh.Trimesh:
    """One mesh from many, with no vertex merging (so the result is bit-reproducible)."""
    meshes = list(meshes)
    verts, faces, off = [], [], 0
    for m in meshes:
        verts.append(np.asarray(m.vertices, dtype=np.float64))
        faces.append(np.asarray(m.faces, dtype=np.int64) + off)
        off += len(m.vertices)
    return trimesh.Trimesh(np.vstack(verts), np.vstack(faces), process=False)


# --------------------------------------------------------------------------- rough rock


class SmoothNoise:
    """Smooth, seeded 3D noise: a sum of random plane waves, values roughly in ±amplitude.

    Cheap and band-limited (wavelengths ``wavelengths[0]`` .. ``wavelengths[1]`` m), which is
    what rock ribs look like at a laser's scale; every draw comes from ``rng``.

    Parameters
    ----------
    rng : numpy.random.Generator
    amplitude : float, m — about the largest displacement.
    wavelengths : (2,) float, m.
    n_waves : int.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        amplitude: float,
        wavelengths: tuple[float, float] = (0.6, 4.0),
        n_waves: int = 24,
    ) -> None:
        dirs = rng.normal(size=(n_waves, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        lam = np.exp(rng.uniform(np.log(wavelengths[0]), np.log(wavelengths[1]), n_waves))
        self._k = dirs * (2.0 * np.pi / lam)[:, None]
        self._phase = rng.uniform(0.0, 2.0 * np.pi, n_waves)
        # Longer waves carry more energy (a rougher-at-large-scale, 1/f-like surface).
        w = lam / lam.sum()
        # Sum of n sinusoids with weights w has std sqrt(sum w^2 / 2); scale so that the
        # std is amplitude / 2, which keeps nearly all values within ±amplitude.
        self._w = w * (amplitude / 2.0) / np.sqrt((w**2).sum() / 2.0)

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Noise at ``points`` ((n, 3) float, m); returns (n,) float, m."""
        return np.sin(np.asarray(points) @ self._k.T + self._phase) @ self._w


def _grid_faces(n_rows: int, n_cols: int, *, closed_cols: bool, flip: bool) -> np.ndarray:
    """Triangles of an ``n_rows × n_cols`` vertex grid (row-major), optionally wrapping columns."""
    cols = n_cols if closed_cols else n_cols - 1
    r, c = np.meshgrid(np.arange(n_rows - 1), np.arange(cols), indexing="ij")
    r, c = r.ravel(), c.ravel()
    c1 = (c + 1) % n_cols
    a = r * n_cols + c
    b = r * n_cols + c1
    d = (r + 1) * n_cols + c
    e = (r + 1) * n_cols + c1
    tri = np.vstack([np.c_[a, b, e], np.c_[a, e, d]])
    return tri[:, ::-1] if flip else tri


def _perimeter_samples(lo: np.ndarray, hi: np.ndarray, step: float):
    """Points around a rectangle (CCW, corners included) with their outward normals."""
    corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    out_n = np.array([[0.0, -1.0], [1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    pts, nrm = [], []
    for i in range(4):
        a, b = corners[i], corners[(i + 1) % 4]
        n_seg = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        s = np.arange(n_seg) / n_seg
        pts.append(a + s[:, None] * (b - a))
        nn = np.repeat(out_n[i][None], n_seg, axis=0)
        # The corner vertex moves along the bisector so neighbouring sides stay joined.
        bis = out_n[i] + out_n[i - 1]
        nn[0] = bis / np.linalg.norm(bis)
        nrm.append(nn)
    return np.vstack(pts), np.vstack(nrm)


def rough_ring(
    lo: Sequence[float],
    hi: Sequence[float],
    z0: float,
    z1: float,
    noise: SmoothNoise,
    *,
    step: float = 0.35,
    inward: bool = False,
) -> trimesh.Trimesh:
    """The four vertical sides of a rectangle as one rough surface (no caps).

    Vertices on a ``step`` grid are pushed along the side's normal by ``noise`` (positive
    = into free space). With ``inward=False`` it is a pillar (free space outside, normals
    out); with ``inward=True`` a ring of ribs around a room (free space inside, normals in).
    The open top and bottom are meant to sit under a roof and on a floor that cover them.

    Parameters
    ----------
    lo, hi : (2,) float, m — rectangle corners.
    z0, z1 : float, m — bottom and top of the sides.
    noise : SmoothNoise — displacement field, m.
    step : float, m — grid spacing.
    inward : bool.
    """
    lo = np.asarray(lo, float)[:2]
    hi = np.asarray(hi, float)[:2]
    p2, n2 = _perimeter_samples(lo, hi, step)
    if inward:
        n2 = -n2
    n_rows = max(2, int(np.ceil((z1 - z0) / step)) + 1)
    zs = np.linspace(z0, z1, n_rows)
    base = np.stack(
        [
            np.repeat(p2[None, :, 0], n_rows, 0),
            np.repeat(p2[None, :, 1], n_rows, 0),
            np.repeat(zs[:, None], len(p2), 1),
        ],
        axis=-1,
    ).reshape(-1, 3)
    nrm = np.tile(np.c_[n2, np.zeros(len(n2))], (n_rows, 1))
    verts = base + noise(base)[:, None] * nrm
    # The CCW perimeter with rows going up winds outward; an inward ring flips it.
    faces = _grid_faces(n_rows, len(p2), closed_cols=True, flip=inward)
    return trimesh.Trimesh(verts, faces, process=False)


def rough_plane(
    lo: Sequence[float],
    hi: Sequence[float],
    z: float,
    noise: SmoothNoise,
    *,
    step: float = 0.5,
    facing_up: bool,
) -> trimesh.Trimesh:
    """A horizontal rectangle at height ``z`` m on a ``step`` grid, displaced in z by ``noise``.

    ``facing_up`` picks the winding: a floor faces up, a roof faces down (displacement is
    always along the face normal, into free space).
    """
    lo = np.asarray(lo, float)[:2]
    hi = np.asarray(hi, float)[:2]
    nx = max(2, int(np.ceil((hi[0] - lo[0]) / step)) + 1)
    ny = max(2, int(np.ceil((hi[1] - lo[1]) / step)) + 1)
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], nx), np.linspace(lo[1], hi[1], ny))
    base = np.c_[gx.ravel(), gy.ravel(), np.full(gx.size, float(z))]
    sign = 1.0 if facing_up else -1.0
    verts = base.copy()
    verts[:, 2] += sign * noise(base)
    # Row-major grid with rows along +y and columns along +x winds with normal +z.
    faces = _grid_faces(ny, nx, closed_cols=False, flip=not facing_up)
    return trimesh.Trimesh(verts, faces, process=False)


# --------------------------------------------------------------------------- true walls


def _clip_inside(a: np.ndarray, b: np.ndarray, poly: np.ndarray) -> tuple[float, float] | None:
    """Cyrus–Beck: parameter interval of segment ``a → b`` strictly inside a convex CCW polygon."""
    t0, t1 = 0.0, 1.0
    d = b - a
    k = len(poly)
    for i in range(k):
        p, q = poly[i], poly[(i + 1) % k]
        e = q - p
        n_in = np.array([-e[1], e[0]])  # inward normal of a CCW edge
        num = float(n_in @ (a - p))
        den = float(n_in @ d)
        if abs(den) < 1e-15:
            if num <= 0.0:
                return None
            continue
        t = -num / den
        if den > 0:
            t0 = max(t0, t)
        else:
            t1 = min(t1, t)
        if t0 >= t1:
            return None
    return (t0, t1)


def wall_segments(
    solids: Sequence[Solid],
    z: float = LASER_HEIGHT,
    *,
    interior: tuple[Sequence[float], Sequence[float]] | None = None,
    min_length: float = 0.05,
) -> np.ndarray:
    """The visible vertical faces of ``solids`` cut at height ``z``: the true wall lines.

    A face piece is visible when the space just in front of it is free, i.e. it is not
    buried in (or pressed flush against) another solid. Only solids with ``wall=True``
    contribute faces; every solid that spans ``z`` can hide them.

    Parameters
    ----------
    solids : sequence of :class:`Solid`.
    z : float, m — the horizontal laser's height above the floor.
    interior : ((2,), (2,)) float, m, optional — corners of the interior; faces outside it
        (the far side of the outer walls) cannot be seen and are dropped.
    min_length : float, m — drop pieces shorter than this.

    Returns
    -------
    (w, 2, 2) float, m — segment end points, in a deterministic order.
    """
    cut = [s for s in solids if s.z0 < z < s.z1]
    eps = 1e-6
    box_lo = np.array([s.footprint.min(axis=0) for s in cut]).reshape(-1, 2)
    box_hi = np.array([s.footprint.max(axis=0) for s in cut]).reshape(-1, 2)
    out = []
    for i, s in enumerate(cut):
        if not s.wall:
            continue
        fp = s.footprint
        for j in range(len(fp)):
            a, b = fp[j], fp[(j + 1) % len(fp)]
            e = b - a
            length = float(np.linalg.norm(e))
            if length < min_length:
                continue
            n_out = np.array([e[1], -e[0]]) / length
            a_off, b_off = a + eps * n_out, b + eps * n_out
            hidden = []
            seg_lo = np.minimum(a_off, b_off)
            seg_hi = np.maximum(a_off, b_off)
            # Only solids whose bounding box touches the face can hide part of it.
            near = np.flatnonzero(
                np.all(box_lo <= seg_hi, axis=1) & np.all(box_hi >= seg_lo, axis=1)
            )
            for k in near:
                if k == i:
                    continue
                iv = _clip_inside(a_off, b_off, cut[k].footprint)
                if iv is not None:
                    hidden.append(iv)
            hidden.sort()
            pos = 0.0
            pieces = []
            for t0, t1 in hidden:
                if t0 > pos:
                    pieces.append((pos, t0))
                pos = max(pos, t1)
            if pos < 1.0:
                pieces.append((pos, 1.0))
            for t0, t1 in pieces:
                if (t1 - t0) * length >= min_length:
                    out.append([a + t0 * e, a + t1 * e])
    segs = np.asarray(out, dtype=float).reshape(-1, 2, 2)
    if interior is not None and len(segs):
        mid = segs.mean(axis=1)
        lo = np.asarray(interior[0], float) - 1e-6
        hi = np.asarray(interior[1], float) + 1e-6
        segs = segs[np.all((mid >= lo) & (mid <= hi), axis=1)]
    return segs


def rounded(values: Any, digits: int = 6) -> Any:
    """Plain nested Python lists of floats rounded to ``digits`` (for YAML and ``source``)."""
    return np.round(np.asarray(values, dtype=float), digits).tolist()
