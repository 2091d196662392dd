"""A truncated signed distance field integrated from laser beams, then marching cubes.

Open3D's TSDF integrates depth images; a 2D laser on a moving robot gives single beams
with known origins instead, so the field is integrated beam by beam (Curless & Levoy 1996):

1. Each beam runs from its sensor origin ``o`` to its echo ``p``. Points along the beam in
   the band ``|t - |p - o|| <= truncation`` fall into voxels.
2. A voxel's observation is the signed distance of its centre ``c`` to the surface the
   beam hit: ``dot(c - p, n)`` with ``n`` the local surface normal turned toward the
   sensor (positive in front, in the free space the beam crossed; negative behind). The
   plain along-the-beam distance would be wrong by ``1 / cos`` of the incidence angle at
   the grazing floor and ceiling hits a 2D laser makes. Distances beyond the truncation
   are not stored.
3. Each voxel keeps the weighted mean of its observations and their total weight (weight
   ``cos`` of the incidence angle: grazing echoes are the noisiest). Rays are processed
   in chunks whose partial sums are merged, which is the running average of Curless &
   Levoy computed in another order.
4. Marching cubes (Lewiner et al. 2003, scikit-image) extracts the zero level in slabs,
   with a cube mask so that only cubes whose eight corners were all observed make
   triangles: no surface is invented in unobserved space. A sign change across an edge
   is only a surface if the two values differ by about a voxel at most; a jump from
   ``+truncation`` to ``-truncation`` is where two beams' bands meet, and is dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from pcslam.meshing._keys import group_sums
from pcslam.meshing.cleanup import merge_vertices
from pcslam.meshing.mesh import MeshingError
from pcslam.meshing.normals import as_cloud, estimate_normals

__all__ = ["TsdfVolume", "extract_surface", "integrate", "tsdf"]

#: Beam samples handled per chunk (memory ~ 100 bytes each).
_SAMPLES_PER_CHUNK = 2_000_000


@dataclass(frozen=True, eq=False)
class TsdfVolume:
    """A sparse voxel grid of truncated signed distances.

    Attributes
    ----------
    origin : (3,) float, m — corner of voxel ``(0, 0, 0)``.
    voxel_size : float, m
    truncation : float, m
    shape : (3,) int — grid size; voxel ``(i, j, k)`` has key ``(i * ny + j) * nz + k``.
    keys : (m,) int64 — observed voxels, sorted.
    sdf : (m,) float32, m — weighted mean signed distance (positive toward the sensor).
    weight : (m,) float32 — total observation weight.
    """

    origin: np.ndarray
    voxel_size: float
    truncation: float
    shape: tuple[int, int, int]
    keys: np.ndarray
    sdf: np.ndarray
    weight: np.ndarray

    def ijk(self) -> np.ndarray:
        """(m, 3) int64 — voxel indices of ``keys``."""
        _, ny, nz = self.shape
        k = self.keys
        return np.column_stack([k // (ny * nz), (k // nz) % ny, k % nz])

    def centres(self) -> np.ndarray:
        """(m, 3) float, m — voxel centres."""
        return self.origin + (self.ijk() + 0.5) * self.voxel_size


def _reduce(keys: np.ndarray, w: np.ndarray, wd: np.ndarray):
    # A chunk of a cloud ordered by voxel spans few x layers: usually no sort needed.
    return group_sums(keys, w, wd)


def integrate(
    points: np.ndarray,
    origins: np.ndarray,
    normals: np.ndarray | None,
    *,
    voxel_size: float,
    truncation: float,
    min_cos: float = 0.1,
) -> TsdfVolume:
    """Integrate beams into a sparse TSDF.

    Parameters
    ----------
    points, origins : (n, 3) float, m — echoes and their sensor origins.
    normals : (n, 3) float or None — unit surface normals facing the sensor; None uses
        the distance along the beam (the projective TSDF).
    voxel_size, truncation : float, m
    min_cos : float — floor on the incidence cosine (weight and normal trust).

    Returns
    -------
    TsdfVolume
    """
    if voxel_size <= 0 or truncation < voxel_size:
        raise MeshingError(
            f"need voxel_size > 0 and truncation >= voxel_size, got {voxel_size} and {truncation}."
        )
    ray = points - origins
    rng = np.linalg.norm(ray, axis=1)
    ok = rng > 0
    points, origins, ray, rng = points[ok], origins[ok], ray[ok], rng[ok]
    u = ray / rng[:, None]
    if normals is None:
        n = -u
        cos = np.ones(len(u))
    else:
        n = np.asarray(normals, dtype=np.float64)[ok]
        cos = -np.einsum("ij,ij->i", n, u)
        # A normal facing away from its own beam is a bad fit: fall back to the beam.
        bad = cos < min_cos
        n[bad] = -u[bad]
        cos = np.where(bad, min_cos, cos)
    half = math.ceil(truncation / voxel_size)
    steps = np.arange(-half, half + 1, dtype=np.float64) * voxel_size
    margin = (half + 2) * voxel_size
    origin = np.floor((points.min(axis=0) - margin) / voxel_size) * voxel_size
    shape = tuple(int(s) for s in np.ceil((points.max(axis=0) + margin - origin) / voxel_size) + 1)
    _, ny, nz = shape

    steps32 = steps.astype(np.float32)
    inv_voxel = np.float32(1.0 / voxel_size)
    parts = []
    per_chunk = max(1, _SAMPLES_PER_CHUNK // len(steps))
    for lo in range(0, len(points), per_chunk):
        sl = slice(lo, lo + per_chunk)
        # float32 relative to the grid corner: micrometres at building scale, half the
        # memory traffic of float64.
        p = (points[sl] - origin).astype(np.float32)
        uu, nn = u[sl].astype(np.float32), n[sl].astype(np.float32)
        rr = rng[sl]
        # Axis by axis on (m, steps) arrays: contiguous broadcasting, several times
        # faster than one (m, steps, 3) expression.
        key = np.zeros((len(p), len(steps)), dtype=np.int64)
        sdf = np.zeros((len(p), len(steps)), dtype=np.float32)
        for j, stride in enumerate((ny * nz, nz, 1)):
            pj = p[:, j, None]
            x = pj + steps32[None, :] * uu[:, j, None]
            x *= inv_voxel
            np.floor(x, out=x)
            key += x.astype(np.int64) * stride
            # voxel centre minus the echo, along this axis
            x += np.float32(0.5)
            x *= np.float32(voxel_size)
            x -= pj
            x *= nn[:, j, None]
            sdf += x
        keep = (np.abs(sdf) <= truncation) & (rr[:, None] + steps[None, :] > 0)
        # A straight beam meets a (convex) voxel in one run of samples: keep one per run.
        keep[:, 1:] &= key[:, 1:] != key[:, :-1]
        w = np.broadcast_to(cos[sl, None], sdf.shape)[keep]
        parts.append(_reduce(key[keep], w.astype(np.float64), (w * sdf[keep]).astype(np.float64)))
    if not parts:
        raise MeshingError("no beams to integrate: every point sits on its own origin.")
    keys, wsum, wdsum = _reduce(
        np.concatenate([q[0] for q in parts]),
        np.concatenate([q[1] for q in parts]),
        np.concatenate([q[2] for q in parts]),
    )
    return TsdfVolume(
        origin=origin,
        voxel_size=float(voxel_size),
        truncation=float(truncation),
        shape=shape,  # type: ignore[arg-type]
        keys=keys,
        sdf=(wdsum / wsum).astype(np.float32),
        weight=wsum.astype(np.float32),
    )


def extract_surface(
    volume: TsdfVolume,
    *,
    min_weight: float = 0.3,
    max_jump: float = 2.0,
    slab: int = 64,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Zero level of a TSDF by marching cubes, observed cubes only.

    Parameters
    ----------
    volume : TsdfVolume
    min_weight : float — voxels with less total weight count as unobserved.
    max_jump : float — largest difference of the two values across a crossed cube edge,
        in voxels, for the crossing to count as surface.
    slab : int — voxel layers per marching-cubes call (memory bound).

    Returns
    -------
    vertices : (v, 3) float64, m
    triangles : (t, 3) int64
    info : dict — voxels observed, faces dropped by the jump test.
    """
    from skimage.measure import marching_cubes

    nx, ny, nz = volume.shape
    seen = volume.weight >= min_weight
    keys, sdf = volume.keys[seen], volume.sdf[seen]
    i_all = keys // (ny * nz)
    j_all, k_all = (keys // nz) % ny, keys % nz
    if not len(keys):
        raise MeshingError("the TSDF has no voxel above min_weight; lower min_weight.")
    j0, k0 = int(j_all.min()), int(k_all.min())
    J, K = int(j_all.max()) - j0 + 1, int(k_all.max()) - k0 + 1
    fill = np.float32(volume.truncation)
    verts, faces, n_verts, dropped = [], [], 0, 0
    limit = max_jump * volume.voxel_size
    i_min, i_max = int(i_all.min()), int(i_all.max())
    for i0 in range(i_min, i_max, slab):
        i1 = min(i0 + slab, i_max)  # layers i0..i1 inclusive: cubes i0..i1-1
        lo, hi = np.searchsorted(i_all, [i0, i1 + 1])
        if hi - lo < 8:
            continue
        vol = np.full((i1 - i0 + 1, J, K), fill, dtype=np.float32)
        obs = np.zeros(vol.shape, dtype=bool)
        idx = (i_all[lo:hi] - i0, j_all[lo:hi] - j0, k_all[lo:hi] - k0)
        vol[idx] = sdf[lo:hi]
        obs[idx] = True
        if not (vol[obs].min() < 0 < vol[obs].max()):
            continue
        # scikit-image tests a cube's mask at its far corner (i+1, j+1, k+1): that entry
        # says "all eight corners observed".
        cube = np.zeros_like(obs)
        cube[1:, 1:, 1:] = (
            obs[1:, 1:, 1:]
            & obs[:-1, 1:, 1:]
            & obs[1:, :-1, 1:]
            & obs[1:, 1:, :-1]
            & obs[:-1, :-1, 1:]
            & obs[:-1, 1:, :-1]
            & obs[1:, :-1, :-1]
            & obs[:-1, :-1, :-1]
        )
        if not cube.any():
            continue
        try:
            v, f, _, _ = marching_cubes(vol, level=0.0, mask=cube, gradient_direction="descent")
        except (RuntimeError, ValueError):  # no crossing among the observed cubes
            continue
        v = v.astype(np.float64)
        # Each vertex lies on one grid edge: the axis with a fractional coordinate.
        base = np.floor(v).astype(np.int64)
        frac = v - base
        axis = np.argmax(frac, axis=1)
        a = np.clip(base, 0, np.array(vol.shape) - 1)
        b = a.copy()
        rows = np.arange(len(v))
        b[rows, axis] = np.minimum(b[rows, axis] + 1, np.array(vol.shape)[axis] - 1)
        jump = np.abs(vol[a[:, 0], a[:, 1], a[:, 2]] - vol[b[:, 0], b[:, 1], b[:, 2]])
        good = (jump <= limit) | (frac.max(axis=1) == 0)
        ok_face = good[f].all(axis=1)
        dropped += int(np.count_nonzero(~ok_face))
        f = f[ok_face]
        verts.append(v + np.array([i0, j0, k0], dtype=np.float64))
        faces.append(f.astype(np.int64) + n_verts)
        n_verts += len(v)
    info = {"voxels": int(len(volume.keys)), "voxels_observed": int(len(keys))}
    info["jump_faces_dropped"] = dropped
    if not faces:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), info
    v = np.concatenate(verts)
    t = np.concatenate(faces)
    # Slabs share a layer of voxels: the vertices there are made twice, bit-identical.
    v, t = merge_vertices(v, t, tol=1e-4)
    return volume.origin + (v + 0.5) * volume.voxel_size, t, info


def tsdf(
    points: np.ndarray,
    origins: np.ndarray,
    *,
    voxel_size: float = 0.04,
    truncation: float | None = None,
    plane_sdf: bool = True,
    normal_neighbours: int = 20,
    normal_cell: float | None = None,
    min_weight: float = 0.3,
    max_jump: float = 2.0,
    slab: int = 64,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Ray-based TSDF surface of a registered cloud.

    Parameters
    ----------
    points, origins : (n, 3) float, m — echoes and their sensor origins.
    voxel_size : float, m
    truncation : float or None, m — band half-width; None: three voxels.
    plane_sdf : bool — signed distance to the local plane fit (True) or along the beam.
    normal_neighbours : int — points per nearest-neighbour normal fit (``plane_sdf``).
    normal_cell : float or None, m — fit normals per grid cell of this size instead
        (much faster on millions of points); None: four voxels.
    min_weight, max_jump, slab : see :func:`extract_surface`.

    Returns
    -------
    vertices : (v, 3) float64, m
    triangles : (t, 3) int64
    info : dict
    """
    p, o = as_cloud(points, origins)
    trunc = 3.0 * voxel_size if truncation is None else float(truncation)
    cell = 4.0 * voxel_size if normal_cell is None else normal_cell
    normals = None
    if plane_sdf:
        normals = estimate_normals(
            p, o, neighbours=normal_neighbours, cell=cell if cell > 0 else None
        )
    vol = integrate(p, o, normals, voxel_size=voxel_size, truncation=trunc)
    v, t, info = extract_surface(vol, min_weight=min_weight, max_jump=max_jump, slab=slab)
    info.update(voxel_size_m=float(voxel_size), truncation_m=trunc, plane_sdf=plane_sdf)
    return v, t, info
