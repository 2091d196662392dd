"""Landmark-map scores against the true world: map error and association merges.

Two questions a trajectory error cannot answer:

- :func:`map_error` — is each mapped line / pillar one of the world's, and how far off?
  Every estimate is matched to its nearest true feature within a gate; several estimates
  of one true feature are *duplicates* (the map holds a wall twice), estimates near no true
  feature are *spurious*.
- :func:`merged_landmarks` — did data association ever feed one landmark with sightings of
  two different walls? Each sighting's extent is placed in the world with the TRUE pose
  of its frame and assigned to the true wall line it lies on; a landmark whose sightings
  lie on two or more true lines merged different walls.

numpy only (the geometry helpers are numpy only too).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pcslam.geometry.lines import unique_lines
from pcslam.geometry.se2 import compose, transform_points, wrap_angle

#: Length scale turning an angle error into metres in the line distance, m: an angle error
#: of da rad moves a wall by about r0 * da at r0 from the robot.
LINE_R0 = 5.0


def _line_delta(rho: float, alpha: float, true_lines: np.ndarray) -> tuple[np.ndarray, ...]:
    """Signed ``(drho, dalpha)`` of one line to each true line, taking the nearer of the
    two Hessian forms ``(rho, alpha)`` and ``(-rho, alpha + pi)`` (they matter at rho ~ 0).
    """
    d1 = rho - true_lines[:, 0], wrap_angle(alpha - true_lines[:, 1])
    d2 = -rho - true_lines[:, 0], wrap_angle(alpha + np.pi - true_lines[:, 1])
    c1 = np.abs(d1[0]) + LINE_R0 * np.abs(d1[1])
    c2 = np.abs(d2[0]) + LINE_R0 * np.abs(d2[1])
    use2 = c2 < c1
    drho = np.where(use2, d2[0], d1[0])
    dalpha = np.where(use2, d2[1], d1[1])
    return drho, np.atleast_1d(dalpha)


def _as_points(points: np.ndarray | None) -> np.ndarray:
    """(p, 2) pillar centres from None, (p, 2) or (p, 3) with radii (p may be 0)."""
    if points is None or np.size(points) == 0:
        return np.zeros((0, 2))
    points = np.asarray(points, dtype=float)
    return points.reshape(len(points), -1)[:, :2]


def _rmse(v: list[float]) -> float:
    return float(np.sqrt(np.mean(np.square(v)))) if v else float("nan")


def _counts(matched_to: list[int], n_true: int) -> dict[str, int]:
    hits = [j for j in matched_to if j >= 0]
    observed = len(set(hits))
    return {
        "estimated": len(matched_to),
        "matched": len(hits),
        "spurious": len(matched_to) - len(hits),
        "true_total": int(n_true),
        "true_observed": observed,
        "duplicates": len(hits) - observed,
    }


def map_error(
    landmarks: list[dict[str, Any]],
    true_lines: np.ndarray,
    true_points: np.ndarray | None = None,
    *,
    rho_gate: float = 0.3,
    alpha_gate: float = np.radians(5.0),
    point_gate: float = 0.5,
) -> dict[str, Any]:
    """Match a landmark map to the true features and score it.

    Each estimated line goes to the true line nearest in ``|drho| + r0 |dalpha|``
    (``r0`` = :data:`LINE_R0` = 5 m), if within the gate ``|drho| < rho_gate`` and
    ``|dalpha| < alpha_gate``; each point to the nearest true pillar centre within
    ``point_gate``. Of several estimates matched to one true feature, the nearest is the
    match and the others are duplicates; errors are over every matched estimate
    (duplicates included).

    Parameters
    ----------
    landmarks : list of dict — the map, as :attr:`pcslam.slam.SlamResult.landmarks`:
        ``id``, ``type`` ("line" / "point"), ``params`` (``{rho, alpha}``, m and rad,
        Hessian form, or ``{x, y}``, m), optional ``times_seen``.
    true_lines : (l, 2) float — true wall lines ``(rho, alpha)`` in the world frame, m, rad.
    true_points : (p, 2) float, m, or None — true pillar centres (a ``(p, 3)`` array with
        radii is accepted).
    rho_gate : float, m
    alpha_gate : float, rad
    point_gate : float, m

    Returns
    -------
    dict with
        ``lines`` and ``points``: counts ``estimated``, ``matched``, ``spurious``,
        ``true_total``, ``true_observed``, ``duplicates``; for lines ``rho_rmse_m``,
        ``alpha_rmse_deg``, ``rho_max_m``, ``alpha_max_deg``; for points ``rmse_m`` and
        ``max_m`` (NaN when nothing matched);
        ``rows``: one dict per landmark — ``id``, ``type``, ``true_index`` (-1 when
        spurious), ``duplicate`` (bool), ``times_seen`` and its errors (``drho_m``,
        ``dalpha_deg`` or ``dx_m``, ``dy_m``, ``dist_m``).
    """
    true_lines = np.asarray(true_lines, dtype=float).reshape(-1, 2)
    true_points = _as_points(true_points)
    rows: list[dict[str, Any]] = []
    for lm in landmarks:
        row: dict[str, Any] = {
            "id": int(lm["id"]),
            "type": lm["type"],
            "true_index": -1,
            "duplicate": False,
            "times_seen": int(lm.get("times_seen", 0)),
        }
        p = lm["params"]
        if lm["type"] == "line":
            if len(true_lines):
                drho, dalpha = _line_delta(float(p["rho"]), float(p["alpha"]), true_lines)
                cost = np.abs(drho) + LINE_R0 * np.abs(dalpha)
                j = int(np.argmin(cost))
                if abs(drho[j]) < rho_gate and abs(dalpha[j]) < alpha_gate:
                    row.update(true_index=j, cost=float(cost[j]))
                    row.update(drho_m=float(drho[j]), dalpha_deg=float(np.degrees(dalpha[j])))
        elif lm["type"] == "point":
            if len(true_points):
                dxy = np.array([float(p["x"]), float(p["y"])]) - true_points
                dist = np.hypot(dxy[:, 0], dxy[:, 1])
                j = int(np.argmin(dist))
                if dist[j] < point_gate:
                    row.update(true_index=j, cost=float(dist[j]), dist_m=float(dist[j]))
                    row.update(dx_m=float(dxy[j, 0]), dy_m=float(dxy[j, 1]))
        else:
            raise ValueError(f"landmark {lm['id']}: unknown type {lm['type']!r}")
        rows.append(row)

    # The nearest estimate of a true feature is its match; the rest are duplicates.
    for kind in ("line", "point"):
        best: dict[int, dict[str, Any]] = {}
        for row in rows:
            j = row["true_index"]
            if row["type"] != kind or j < 0:
                continue
            if j in best and best[j]["cost"] <= row["cost"]:
                row["duplicate"] = True
            else:
                if j in best:
                    best[j]["duplicate"] = True
                best[j] = row
    for row in rows:
        row.pop("cost", None)

    lrows = [r for r in rows if r["type"] == "line"]
    prows = [r for r in rows if r["type"] == "point"]
    lines = _counts([r["true_index"] for r in lrows], len(true_lines))
    drho = [r["drho_m"] for r in lrows if r["true_index"] >= 0]
    dal = [r["dalpha_deg"] for r in lrows if r["true_index"] >= 0]
    lines.update(
        rho_rmse_m=_rmse(drho),
        alpha_rmse_deg=_rmse(dal),
        rho_max_m=float(np.max(np.abs(drho))) if drho else float("nan"),
        alpha_max_deg=float(np.max(np.abs(dal))) if dal else float("nan"),
    )
    points = _counts([r["true_index"] for r in prows], len(true_points))
    dist = [r["dist_m"] for r in prows if r["true_index"] >= 0]
    points.update(rmse_m=_rmse(dist), max_m=float(np.max(dist)) if dist else float("nan"))
    return {"lines": lines, "points": points, "rows": rows}


def _as_lines(true_walls: np.ndarray) -> np.ndarray:
    walls = np.asarray(true_walls, dtype=float)
    if walls.ndim == 3 or (walls.ndim == 2 and walls.shape[1] == 4):
        return unique_lines(walls.reshape(-1, 2, 2))
    return walls.reshape(-1, 2)


def merged_landmarks(
    sightings: np.ndarray,
    true_poses: np.ndarray,
    mount: np.ndarray,
    true_walls: np.ndarray,
    true_points: np.ndarray | None = None,
    *,
    line_tol: float = 0.05,
    point_tol: float = 0.3,
) -> dict[str, Any]:
    """Landmarks whose sightings came from two or more different true walls (or pillars).

    Each sighting's extent is mapped to the world with the true sensor pose of its frame,
    ``compose(true_poses[frame], mount)``. A line sighting (distinct end points) is
    assigned to the true infinite line both its end points lie within ``line_tol`` of (the
    nearest, if several); collinear true segments are one line (:func:`unique_lines`).
    A point sighting (equal end points) is assigned to the nearest true pillar centre
    within ``point_tol``. Sightings that fit no true feature are counted as unassigned,
    not as merges.

    A landmark whose sightings are nearest to two or more true features is a *merge* when
    no single true feature lies within tolerance of all of them; when one does (two
    parallel surfaces a centimetre or two apart, which a line landmark cannot tell apart)
    it is a *near merge*, reported separately.

    Parameters
    ----------
    sightings : (s, 6) float — ``frame, landmark id, x0, y0, x1, y1``, the extent in the
        horizontal laser's sensor frame, m (:attr:`pcslam.slam.SlamResult.sightings`).
    true_poses : (k, 3) float — true base poses ``(x, y, theta)`` per frame, m and rad.
    mount : (3,) float — the laser's planar mount in the base frame, m and rad.
    true_walls : (w, 2, 2) float, m — true wall segments; or (l, 2) true lines
        ``(rho, alpha)`` in the world frame.
    true_points : (p, 2) float, m, or None — true pillar centres (``(p, 3)`` with radii
        accepted).
    line_tol : float, m
    point_tol : float, m

    Returns
    -------
    dict with
        ``merged``: number of landmarks fed by two or more true features;
        ``lines`` / ``points``: ``landmarks`` (distinct ids sighted), ``sightings``,
        ``unassigned`` (sightings on no true feature), ``merged``, ``near_merged``;
        ``merges``: one dict per merged landmark — ``id``, ``type``, ``sources``
        ``{true index: sightings}`` (index into the distinct true lines, or the pillars),
        ``frames`` (first frame of each source);
        ``near_merges``: likewise, plus ``common``: the true features fitting all sightings;
        ``assignment``: (s,) int, the true index of each sighting (-1 unassigned);
        ``max_residual_m``: the largest end-point distance of an assigned line sighting
        to its true line (how tight ``line_tol`` is).
    """
    s = np.asarray(sightings, dtype=float).reshape(-1, 6)
    true_poses = np.asarray(true_poses, dtype=float).reshape(-1, 3)
    lines = _as_lines(true_walls)
    pts = _as_points(true_points)
    frames = s[:, 0].astype(int)
    if len(s) and (frames.min() < 0 or frames.max() >= len(true_poses)):
        raise ValueError(
            f"sightings refer to frame {frames.max()} but only {len(true_poses)} true poses "
            "were given: pass the true pose of every frame the SLAM run saw."
        )
    sensor = compose(true_poses[frames], np.asarray(mount, dtype=float))
    ext = s[:, 2:].reshape(-1, 2, 2)
    world_ext = np.empty_like(ext)
    for i in range(len(s)):
        world_ext[i] = transform_points(sensor[i], ext[i])
    is_point = np.hypot(*(ext[:, 1] - ext[:, 0]).T) < 1e-9
    assign, compatible, max_res = _assign_sightings(
        world_ext, is_point, lines, pts, line_tol, point_tol
    )
    out: dict[str, Any] = {
        "merges": [],
        "near_merges": [],
        "assignment": assign,
        "max_residual_m": max_res,
    }
    for kind, mask, off in (("line", ~is_point, 0), ("point", is_point, len(lines))):
        merges, near = _merges(kind, mask, off, s[:, 1], frames, assign, compatible)
        out["merges"] += merges
        out["near_merges"] += near
        out[kind + "s"] = {
            "landmarks": len(np.unique(s[mask, 1])),
            "sightings": int(mask.sum()),
            "unassigned": int((mask & (assign < 0)).sum()),
            "merged": len(merges),
            "near_merged": len(near),
        }
    out["merged"] = len(out["merges"])
    return out


def _assign_sightings(world_ext, is_point, lines, pts, line_tol, point_tol):
    """Each sighting's true feature (an index into ``lines`` for a line sighting, into
    ``pts`` for a point; -1: none), the true features (lines, then pillars) each sighting
    is within tolerance of, and the largest residual of an assigned line sighting."""
    n = len(world_ext)
    assign = np.full(n, -1, dtype=int)
    # (s, l + p): which true features each sighting is within tolerance of
    compatible = np.zeros((n, len(lines) + len(pts)), dtype=bool)
    max_res = 0.0
    if len(lines):
        normals = np.column_stack([np.cos(lines[:, 1]), np.sin(lines[:, 1])])
        # (s, 2, l): distance of each end point to each true line
        dist = np.abs(world_ext @ normals.T - lines[:, 0])
        worst = dist.max(axis=1)
        compatible[:, : len(lines)] = ~is_point[:, None] & (worst < line_tol)
        j = np.argmin(worst, axis=1)
        ok = ~is_point & (worst[np.arange(n), j] < line_tol)
        assign[ok] = j[ok]
        if ok.any():
            max_res = float(worst[np.arange(n), j][ok].max())
    if len(pts) and is_point.any():
        d = np.hypot(*(world_ext[:, 0, None, :] - pts[None]).transpose(2, 0, 1))
        compatible[:, len(lines) :] = is_point[:, None] & (d < point_tol)
        j = np.argmin(d, axis=1)
        ok = is_point & (d[np.arange(n), j] < point_tol)
        assign[ok] = j[ok]
    return assign, compatible, max_res


def _merges(kind, mask, off, ids_of, frames, assign, compatible):
    """The merges and near merges among the landmarks of one kind (sightings ``mask``;
    ``off``: where its true features start among ``compatible``'s columns)."""
    merges, near = [], []
    for lm in np.unique(ids_of[mask]).astype(int):
        sel = mask & (ids_of == lm) & (assign >= 0)
        src, cnt = np.unique(assign[sel], return_counts=True)
        if len(src) < 2:
            continue
        # Nearest features differ; if one true feature still fits every sighting, the
        # features are too close to tell apart (a near merge), not a merge.
        common = np.flatnonzero(compatible[sel].all(axis=0))
        entry = {
            "id": int(lm),
            "type": kind,
            "sources": {int(a): int(c) for a, c in zip(src, cnt, strict=True)},
            "frames": {int(a): int(frames[sel][assign[sel] == a].min()) for a in src},
        }
        if len(common):
            entry["common"] = [int(c) - off for c in common]
            near.append(entry)
        else:
            merges.append(entry)
    return merges, near
