"""What the report's figures and its 3D view draw alike: the paths' colours, the
mesh's decimation, the cut that keeps a ceiling from hiding an interior."""

from __future__ import annotations

import math

import numpy as np

_PATH_COLORS = ("tab:green", "tab:red", "tab:purple", "tab:orange", "tab:cyan")
#: One colour per kind of path in every figure.
_NAMED_COLORS = {
    "ground truth": "tab:green",
    "truth": "tab:green",
    "wheel odometry": "tab:red",
    "dead reckoning": "tab:red",
    "odometry": "tab:red",
    "ekf-slam": "tab:purple",
    "ekf": "tab:purple",
    "scan matching": "tab:orange",
    "icp": "tab:orange",
}


def _path_colors(labels) -> list[str]:
    """Colours for paths: the named kinds keep their colour, the rest take free ones."""
    labels = [str(lb) for lb in labels]
    named = [_NAMED_COLORS.get(lb.lower()) for lb in labels]
    free = iter([c for c in _PATH_COLORS + ("tab:olive", "tab:pink", "tab:gray") if c not in named])
    return [c if c is not None else next(free, "0.4") for c in named]


def decimate_mesh(
    vertices: np.ndarray,
    triangles: np.ndarray,
    values: np.ndarray,
    max_triangles: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vertex-clustering decimation to at most ``max_triangles`` triangles (for drawing).

    Vertices are merged per cubic cell (the mean position and mean value of each cell's
    vertices); triangles that collapse are dropped and duplicates removed. The cell size
    starts where a surface of the mesh's area would have about ``max_triangles`` triangles
    and grows until the budget is met. Deterministic.

    Parameters
    ----------
    vertices : (v, 3) float, m;  triangles : (t, 3) int;  values : (v,) float.
    max_triangles : int

    Returns
    -------
    vertices (v', 3), triangles (t', 3), values (v',) — unchanged if already small enough.
    """
    v = np.asarray(vertices, dtype=float)
    f = np.asarray(triangles, dtype=np.int64)
    val = np.asarray(values, dtype=float)
    if len(f) <= max_triangles:
        return v, f, val
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * float(np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())
    cell = max(math.sqrt(2.0 * area / max_triangles), 1e-9)
    lo = v.min(axis=0)
    for _ in range(30):
        cells = np.floor((v - lo) / cell).astype(np.int64)
        dims = cells.max(axis=0) + 1
        # one integer per cell: a 1-D unique is much faster than a row-wise one
        if float(np.prod(dims.astype(float))) < 2.0**62:
            keys = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]
            _, inv = np.unique(keys, return_inverse=True)
        else:
            _, inv = np.unique(cells, axis=0, return_inverse=True)
        inv = inv.ravel()
        n = int(inv.max()) + 1
        cnt = np.bincount(inv, minlength=n).astype(float)
        nv = np.column_stack([np.bincount(inv, v[:, k], minlength=n) for k in range(3)])
        nv /= cnt[:, None]
        nval = np.bincount(inv, np.nan_to_num(val), minlength=n) / cnt
        nf = inv[f]
        keep = (nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 0] != nf[:, 2])
        nf = nf[keep]
        sf = np.sort(nf, axis=1)
        if float(n) ** 3 < 2.0**62:
            _, first = np.unique((sf[:, 0] * n + sf[:, 1]) * n + sf[:, 2], return_index=True)
        else:
            _, first = np.unique(sf, axis=0, return_index=True)
        nf = nf[np.sort(first)]
        if len(nf) <= max_triangles:
            return nv, nf, nval
        cell *= 1.25
    return nv, nf, nval


def ceiling_cut(z: np.ndarray) -> float | None:
    """Height above which a view from above drops what it draws: the top 15 % of
    something over 1 m tall (an interior's ceiling would hide the rest), else None."""
    z = np.asarray(z, dtype=float)
    z = z[np.isfinite(z)]
    if not len(z):
        return None
    z0, z1 = float(z.min()), float(z.max())
    return z0 + 0.85 * (z1 - z0) if z1 - z0 > 1.0 else None
