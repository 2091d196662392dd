"""Figures of a run: matplotlib only, no screen needed (Agg backend).

Each ``plot_*`` function takes plain arrays and returns a :class:`matplotlib.figure.Figure`;
:func:`build_figures` makes every figure a :class:`~pcslam.slam.SlamResult` (and whatever
else is at hand: the world, the occupancy grid, the mesh) allows. Figures without ground
truth are made where they can be (the map, the occupancy grid, the scan weight, NIS).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection, PatchCollection  # noqa: E402
from matplotlib.patches import Ellipse, Polygon  # noqa: E402

from pcslam.evaluation.consistency import chi2_band, nees  # noqa: E402
from pcslam.geometry.se2 import wrap_angle  # noqa: E402
from pcslam.io.atomic import atomic_path  # noqa: E402
from pcslam.report.drawing import _path_colors, ceiling_cut, decimate_mesh  # noqa: E402

#: PNG metadata that makes identical figures byte-identical files (no software version).
PNG_METADATA = {"Software": None}

#: Titles of the figures :func:`build_figures` makes, by name (the report's captions).
FIGURE_TITLES = {
    "position_error": "Position error over time",
    "error_bands": "Pose errors inside their ±3σ bands",
    "nees": "NEES with its χ² band",
    "scan_weight": "Weight of scan matching vs wheel odometry",
    "nis": "NIS of the landmark updates",
    "topdown": "Top-down map",
    "occupancy": "Occupancy grid",
    "mesh_error": "Mesh coloured by its distance to the world",
    "view3d": "3D view: mesh, cloud, paths and landmarks",
}

# ---------------------------------------------------------------------- geometry helpers


def covariance_ellipse(cov: np.ndarray, n_sigma: float = 3.0) -> tuple[float, float, float]:
    """Axes of the ``n_sigma`` ellipse of a 2x2 covariance.

    Parameters
    ----------
    cov : (2, 2) float, m²
    n_sigma : float — Mahalanobis radius of the ellipse.

    Returns
    -------
    width, height : float, m — full axis lengths; angle : float, degrees — of the width axis.
    """
    cov = 0.5 * (np.asarray(cov, dtype=float) + np.asarray(cov, dtype=float).T)
    vals, vecs = np.linalg.eigh(cov)
    vals = np.clip(vals, 0.0, None)
    angle = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
    return 2 * n_sigma * math.sqrt(vals[1]), 2 * n_sigma * math.sqrt(vals[0]), angle


def line_band(
    rho: float,
    alpha: float,
    cov: np.ndarray,
    t0: float,
    t1: float,
    n_sigma: float = 3.0,
    scale: float = 1.0,
    n: int = 16,
) -> np.ndarray:
    """Polygon of a line landmark's ``n_sigma`` band between two positions along it.

    A point at position ``t`` along the line (from its foot ``rho n``) is displaced across
    the line by ``d rho - t d alpha`` when the line moves by ``(d rho, d alpha)``, so the
    band's half-width there is ``n_sigma * sqrt([1, -t] cov [1, -t]ᵀ)`` — narrowest at the
    line's foot, widening with distance from it.

    Parameters
    ----------
    rho, alpha : float, m and rad — the line in Hessian normal form.
    cov : (2, 2) float — covariance of ``(rho, alpha)``.
    t0, t1 : float, m — ends of the stretch along the line.
    scale : float — exaggeration of the half-width (1 = true size).
    n : int — samples along the stretch.

    Returns
    -------
    (2 n, 2) float, m — the polygon's corners.
    """
    nrm = np.array([math.cos(alpha), math.sin(alpha)])
    dirn = np.array([-nrm[1], nrm[0]])
    t = np.linspace(t0, t1, n)
    j = np.column_stack([np.ones(n), -t])
    var = np.einsum("ij,jk,ik->i", j, np.asarray(cov, dtype=float), j)
    half = scale * n_sigma * np.sqrt(np.clip(var, 0.0, None))
    centre = rho * nrm + t[:, None] * dirn
    return np.vstack([centre + half[:, None] * nrm, (centre - half[:, None] * nrm)[::-1]])


def _segment_landmark(seg: np.ndarray, lines: list[dict]) -> dict | None:
    """The line landmark a drawn segment lies on (segments are built on their line)."""
    mid = seg.mean(axis=0)
    u = seg[1] - seg[0]
    u = u / max(np.linalg.norm(u), 1e-12)
    best, best_d = None, 0.05
    for lm in lines:
        a = lm["params"]["alpha"]
        nrm = np.array([math.cos(a), math.sin(a)])
        d = abs(mid @ nrm - lm["params"]["rho"]) + abs(u @ nrm)
        if d < best_d:
            best, best_d = lm, d
    return best


def _clip_line(rho: float, alpha: float, lo: np.ndarray, hi: np.ndarray):
    """Positions ``(t0, t1)`` along a line where it crosses the box ``[lo, hi]``, or None."""
    nrm = np.array([math.cos(alpha), math.sin(alpha)])
    dirn = np.array([-nrm[1], nrm[0]])
    foot = rho * nrm
    t0, t1 = -np.inf, np.inf
    for k in range(2):
        if abs(dirn[k]) < 1e-12:
            if not lo[k] <= foot[k] <= hi[k]:
                return None
            continue
        a, b = (lo[k] - foot[k]) / dirn[k], (hi[k] - foot[k]) / dirn[k]
        t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
    return (t0, t1) if t1 > t0 else None


def auto_sigma_scale(sizes: np.ndarray, span: float, visible: float = 0.004) -> float:
    """Power-of-ten exaggeration that makes typical uncertainty drawings visible.

    Parameters
    ----------
    sizes : (n,) float, m — typical ``n_sigma`` half-widths of what is drawn.
    span : float, m — extent of the map.
    visible : float — the median size should reach this share of ``span``.

    Returns
    -------
    float — 1, 10 or 100 (never more: beyond that the picture would mislead).
    """
    sizes = np.asarray(sizes, dtype=float)
    sizes = sizes[np.isfinite(sizes) & (sizes > 0)]
    if not len(sizes) or span <= 0:
        return 1.0
    need = visible * span / float(np.median(sizes))
    if need <= 1.0:
        return 1.0
    return float(min(100.0, 10.0 ** math.ceil(math.log10(need))))


def _sigma_label(n_sigma: float, scale: float) -> str:
    return f"{n_sigma:g}σ" + (f" (×{scale:g})" if scale != 1 else "")


# ---------------------------------------------------------------------- the map


def _topdown_extent(world, drawn: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Corners ``lo, hi`` (m) of the top-down picture: the world's bounds, else what is
    drawn with half a metre around it."""
    if world is not None:
        return world.bounds[0, :2].astype(float), world.bounds[1, :2].astype(float)
    if not drawn:
        return np.zeros(2), np.ones(2)
    allp = np.vstack(drawn)
    allp = allp[np.all(np.isfinite(allp), axis=1)]
    if not len(allp):
        return np.zeros(2), np.ones(2)
    return allp.min(axis=0) - 0.5, allp.max(axis=0) + 0.5


def _draw_world(ax, world, height: float) -> None:
    """The true walls cut at ``height``, the pillars and the route's waypoints."""
    segs = world.section(world.floor_z + height)
    ax.add_collection(LineCollection(segs, colors="0.15", linewidths=1.0, label="walls"))
    for x, y, r in world.pillars if len(world.pillars) else ():
        ax.add_patch(plt.Circle((x, y), r, fill=False, color="tab:brown", lw=1.0))
    route = np.vstack([world.start[None, :2], world.route])
    ax.plot(route[:, 0], route[:, 1], "--", color="tab:blue", lw=1.0, label="route")
    ax.plot(world.route[:, 0], world.route[:, 1], ".", color="tab:blue", ms=5)


def _draw_start(ax, world) -> None:
    """The start pose as a dot and an arrow along its heading."""
    x, y, th = world.start
    ax.annotate(
        "",
        xy=(x + 0.8 * np.cos(th), y + 0.8 * np.sin(th)),
        xytext=(x, y),
        arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 2},
    )
    ax.plot([x], [y], "o", color="tab:red", ms=6, label="start")


def _line_bands(
    ax, lm_lines: list[dict], segments, lo, hi, n_sigma: float, scale: float
) -> list[np.ndarray]:
    """The polygons of the line landmarks' bands: along each drawn segment's stretch of its
    line when there are segments, else across the picture (the line drawn too)."""
    bands = []
    if segments is not None and len(segments):
        for seg in np.asarray(segments, dtype=float):
            lm = _segment_landmark(seg, lm_lines)
            if lm is None:
                continue
            rho, alpha = lm["params"]["rho"], lm["params"]["alpha"]
            t = seg @ np.array([-math.sin(alpha), math.cos(alpha)])
            bands.append(line_band(rho, alpha, lm["covariance"], t.min(), t.max(), n_sigma, scale))
        return bands
    for lm in lm_lines:
        rho, alpha = lm["params"]["rho"], lm["params"]["alpha"]
        ts = _clip_line(rho, alpha, lo, hi)
        if ts is None:
            continue
        band = line_band(rho, alpha, lm["covariance"], *ts, n_sigma, scale)
        bands.append(band)
        k = len(band) // 2
        mid = 0.5 * (band[:k] + band[::-1][:k])
        ax.plot(mid[:, 0], mid[:, 1], "-", color="tab:orange", lw=0.8, alpha=0.7)
    return bands


def _draw_landmarks(ax, landmarks, segments, points, lo, hi, n_sigma: float, scale: float) -> None:
    """The landmark map: wall segments with their bands, points with their ellipses."""
    slabel = _sigma_label(n_sigma, scale)
    lm_lines = [lm for lm in landmarks or [] if lm["type"] == "line"]
    lm_points = [lm for lm in landmarks or [] if lm["type"] == "point"]
    bands = _line_bands(ax, lm_lines, segments, lo, hi, n_sigma, scale) if lm_lines else []
    if bands:
        polys = [Polygon(b, closed=True) for b in bands]
        ax.add_collection(
            PatchCollection(
                polys,
                facecolor="tab:orange",
                edgecolor="none",
                alpha=0.35,
                label=f"line {slabel} band",
            )
        )
    if segments is not None and len(segments):
        ax.add_collection(
            LineCollection(
                segments, colors="tab:orange", linewidths=2.5, alpha=0.7, label="line landmarks"
            )
        )
    if points is None and lm_points:
        points = np.array([[lm["params"]["x"], lm["params"]["y"]] for lm in lm_points])
    if points is not None and len(points):
        ax.plot(
            points[:, 0],
            points[:, 1],
            "x",
            color="tab:orange",
            ms=8,
            mew=2,
            label="point landmarks",
        )
    ellipses = []
    for lm in lm_points:
        w, h, ang = covariance_ellipse(np.asarray(lm["covariance"])[:2, :2], n_sigma)
        xy = (lm["params"]["x"], lm["params"]["y"])
        ellipses.append(Ellipse(xy, scale * w, scale * h, angle=ang))
    if ellipses:
        ax.add_collection(
            PatchCollection(
                ellipses,
                facecolor="none",
                edgecolor="tab:orange",
                linewidth=1.2,
                label=f"point {slabel} ellipse",
            )
        )


def _draw_pose_ellipses(ax, poses, covs, n_sigma: float, scale: float) -> None:
    """The position ellipses of some poses of the path."""
    pe = []
    for p, c in zip(np.asarray(poses, dtype=float), np.asarray(covs, dtype=float), strict=True):
        w, h, ang = covariance_ellipse(c[:2, :2], n_sigma)
        pe.append(Ellipse(tuple(p[:2]), scale * w, scale * h, angle=ang))
    ax.add_collection(
        PatchCollection(
            pe,
            facecolor="none",
            edgecolor="tab:purple",
            linewidth=0.8,
            alpha=0.8,
            label=f"pose {_sigma_label(n_sigma, scale)} ellipse",
        )
    )


def plot_topdown(
    world=None,
    *,
    height: float = 0.3,
    paths: dict[str, np.ndarray] | None = None,
    landmark_lines: np.ndarray | None = None,
    landmark_points: np.ndarray | None = None,
    title: str | None = None,
    landmarks: list[dict[str, Any]] | None = None,
    n_sigma: float = 3.0,
    sigma_scale: float = 1.0,
    pose_ellipses: tuple[np.ndarray, np.ndarray] | None = None,
    pose_sigma_scale: float | None = None,
):
    """Top-down picture: the world's walls and obstacles cut at ``height``, its route and
    start pose, any paths, and the estimated landmark map with its uncertainty.

    Parameters
    ----------
    world : World or None — without it only the estimates are drawn.
    height : float, m — cut height above the floor (the horizontal laser's).
    paths : mapping label -> (k, 2+) float, m — trajectories to draw (x, y columns).
    landmark_lines : (l, 2, 2) float, m — estimated wall segments to overlay.
    landmark_points : (p, 2) float, m — estimated point landmarks.
    landmarks : list of dict or None — the landmark map (``SlamResult.landmarks``: type,
        params, covariance). Given, each line gets its ``n_sigma`` band (along the
        segments of ``landmark_lines`` that lie on it, or across the whole picture when
        no segments are given) and each point its ``n_sigma`` ellipse.
    n_sigma : float — size of the bands and ellipses.
    sigma_scale : float — exaggeration of the bands and ellipses (the legend says so).
    pose_ellipses : ((m, 3), (m, 3, 3)) or None — poses and their covariances whose
        position ellipses to draw.
    pose_sigma_scale : float or None — exaggeration of the pose ellipses; default
        ``sigma_scale``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    paths = paths or {}
    drawn = [np.asarray(p, dtype=float)[:, :2] for p in paths.values()]
    for extra in (landmark_lines, landmark_points):
        if extra is not None and len(extra):
            drawn.append(np.asarray(extra, dtype=float).reshape(-1, 2))
    lo, hi = _topdown_extent(world, drawn)
    span = np.maximum(hi - lo, 1.0)
    fig, ax = plt.subplots(figsize=(10.0, max(3.0, min(14.0, 10.0 * span[1] / span[0]))))
    if world is not None:
        _draw_world(ax, world, height)
    for (label, p), color in zip(paths.items(), _path_colors(paths), strict=True):
        ax.plot(np.asarray(p)[:, 0], np.asarray(p)[:, 1], "-", lw=1.2, color=color, label=label)
    _draw_landmarks(ax, landmarks, landmark_lines, landmark_points, lo, hi, n_sigma, sigma_scale)
    if pose_ellipses is not None and len(pose_ellipses[0]):
        pscale = sigma_scale if pose_sigma_scale is None else pose_sigma_scale
        _draw_pose_ellipses(ax, *pose_ellipses, n_sigma, pscale)
    if world is not None:
        _draw_start(ax, world)
    ax.set_aspect("equal")
    pad = 0.03 * span
    ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
    ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title is None:
        title = (
            f"{world.name}: top view at {height:g} m, route {world.route_length():.0f} m"
            if world is not None
            else "estimated map, top view"
        )
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8, framealpha=0.8)
    ax.grid(True, lw=0.3, alpha=0.5)
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------- trajectories


def _time(stamps: np.ndarray) -> np.ndarray:
    stamps = np.asarray(stamps, dtype=float)
    return stamps - stamps[0] if len(stamps) else stamps


def position_errors(truth: np.ndarray, estimate: np.ndarray) -> np.ndarray:
    """Position error per step, ``(k,)`` m, of ``(k, 2+)`` poses against ``(k, 2+)`` truth."""
    d = np.asarray(estimate, dtype=float)[:, :2] - np.asarray(truth, dtype=float)[:, :2]
    return np.hypot(d[:, 0], d[:, 1])


def length_label(metres: float) -> str:
    """A length as a person reads it on an axis: ``0.5 mm``, ``2 cm``, ``1.5 m``."""
    m = float(metres)
    if not math.isfinite(m):
        return "n/a"
    if m <= 0:
        return "0 m"
    for unit, f in (("m", 1.0), ("cm", 1e-2), ("mm", 1e-3), ("µm", 1e-6)):
        if m >= f * (1 - 1e-9):
            return f"{m / f:.3g} {unit}"
    return f"{m / 1e-6:.3g} µm"


def _log_length_axis(ax, values: list[np.ndarray]) -> float:
    """Put ``ax``'s y axis on a log scale of lengths (ticks in mm / cm / m), its floor the
    decade under the smallest errors that matter (the 5th percentile of each curve's
    non-zero values: a path starts at its true pose, error 0, and the first steps' errors
    would stretch the axis over decades no one reads). Returns the floor, m."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    lows = [float(np.quantile(v[v > 0], 0.05)) for v in values if np.any(v > 0)]
    floor = 10.0 ** math.floor(math.log10(min(lows))) if lows else 1e-3
    top = max((float(np.max(v)) for v in values if len(v)), default=1.0)
    ax.set_yscale("log")
    ax.set_ylim(floor, max(top * 1.5, floor * 10))
    ax.yaxis.set_major_locator(LogLocator(base=10.0))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda y, _pos: length_label(y)))
    ax.yaxis.set_minor_formatter(NullFormatter())
    return floor


def plot_position_error(stamps: np.ndarray, truth: np.ndarray, estimates: Mapping[str, np.ndarray]):
    """Position error over time of several estimates of the same path, on a log scale:
    SLAM is often a hundred times closer to the truth than dead reckoning, and on a linear
    axis its curve would lie flat on zero.

    Parameters
    ----------
    stamps : (k,) float, s
    truth : (k, 2+) float, m — true poses at ``stamps``.
    estimates : mapping label -> (k, 2+) float, m — e.g. EKF-SLAM, dead reckoning, scan
        matching, each at ``stamps``.

    Returns
    -------
    matplotlib.figure.Figure — one line per estimate, labelled with its RMSE; errors
    below the axis's floor (a decade under the smallest that matter) are drawn on it.
    """
    t = _time(stamps)
    errors = {label: position_errors(truth, est) for label, est in estimates.items()}
    fig, ax = plt.subplots(figsize=(10, 4))
    floor = _log_length_axis(ax, list(errors.values()))
    for (label, e), color in zip(errors.items(), _path_colors(errors), strict=True):
        rmse = float(np.sqrt(np.mean(e**2))) if len(e) else float("nan")
        shown = np.clip(e, floor, None)
        ax.plot(t, shown, lw=1.0, color=color, label=f"{label} (RMSE {length_label(rmse)})")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("position error (log scale)")
    ax.set_title(FIGURE_TITLES["position_error"])
    ax.legend(loc="lower right", fontsize=8, framealpha=0.8)
    ax.grid(True, which="major", lw=0.4, alpha=0.6)
    ax.grid(True, which="minor", lw=0.2, alpha=0.3)
    fig.tight_layout()
    return fig


def pose_errors(truth: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Per-axis error ``poses - truth``, ``(k, 3)`` (m, m, rad), the heading wrapped."""
    e = np.asarray(poses, dtype=float)[:, :3] - np.asarray(truth, dtype=float)[:, :3]
    e[:, 2] = wrap_angle(e[:, 2])
    return e


def plot_error_bands(
    stamps: np.ndarray,
    truth: np.ndarray,
    poses: np.ndarray,
    covs: np.ndarray,
    *,
    n_sigma: float = 3.0,
):
    """x, y and θ errors of the estimate inside their ``±n_sigma`` bands.

    Parameters
    ----------
    stamps : (k,) float, s
    truth, poses : (k, 3) float — true and estimated poses (m, m, rad).
    covs : (k, 3, 3) float — the estimate's covariances.
    n_sigma : float

    Returns
    -------
    matplotlib.figure.Figure — three axes (x [m], y [m], θ [deg]); on each the line
    labelled ``"error"`` is ``poses - truth`` (θ wrapped, in degrees) and the shaded band
    is ``±n_sigma`` standard deviations from ``covs``.
    """
    t = _time(stamps)
    e = pose_errors(truth, poses)
    sd = np.sqrt(np.clip(np.diagonal(np.asarray(covs, dtype=float), axis1=1, axis2=2), 0, None))
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    names = (("x", "m", 1.0), ("y", "m", 1.0), ("θ", "deg", 180.0 / math.pi))
    for i, (ax, (name, unit, f)) in enumerate(zip(axes, names, strict=True)):
        b = n_sigma * sd[:, i] * f
        ax.fill_between(t, -b, b, color="tab:blue", alpha=0.2, lw=0, label=f"±{n_sigma:g}σ")
        ax.plot(t, e[:, i] * f, color="tab:purple", lw=0.9, label="error")
        inside = float(np.mean(np.abs(e[:, i] * f) <= b)) if len(b) else float("nan")
        ax.set_ylabel(f"{name} error [{unit}]")
        ax.text(
            0.01,
            0.95,
            f"{100 * inside:.1f} % inside",
            transform=ax.transAxes,
            va="top",
            fontsize=8,
        )
        ax.grid(True, lw=0.3, alpha=0.5)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[0].set_title(FIGURE_TITLES["error_bands"].replace("3", f"{n_sigma:g}"))
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    return fig


def plot_nees(
    stamps: np.ndarray,
    values: np.ndarray,
    *,
    dof: int = 3,
    confidence: float = 0.95,
):
    """NEES over time with the ``confidence`` χ² band of a single run.

    Parameters
    ----------
    stamps : (k,) float, s
    values : (k,) float — NEES per step (:func:`pcslam.evaluation.nees`).
    dof : int — degrees of freedom of the error (3 for a planar pose).
    confidence : float — two-sided probability of the band.

    Returns
    -------
    matplotlib.figure.Figure
    """
    t = _time(stamps)
    values = np.asarray(values, dtype=float)
    lo, hi = chi2_band(dof, 1, confidence)
    ok = np.isfinite(values)
    inside = float(np.mean((values[ok] >= lo) & (values[ok] <= hi))) if ok.any() else float("nan")
    fig, ax = plt.subplots(figsize=(10, 4))
    ax.axhspan(lo, hi, color="tab:green", alpha=0.15, lw=0, label=f"{100 * confidence:g} % band")
    ax.axhline(dof, color="tab:green", lw=0.8, ls="--", label=f"expected ({dof})")
    ax.plot(t, np.clip(values, 1e-3, None), color="tab:purple", lw=0.8, label="NEES")
    ax.set_yscale("log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"NEES ({dof} dof)")
    ax.set_title(
        f"{FIGURE_TITLES['nees']}: {100 * inside:.1f} % of steps inside, "
        f"mean {np.nanmean(values):.2f}"
    )
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(True, lw=0.3, alpha=0.5)
    fig.tight_layout()
    return fig


def plot_nis(
    values: np.ndarray,
    *,
    dof: int = 2,
    confidence: float = 0.95,
    times: np.ndarray | None = None,
):
    """NIS of the landmark updates: histogram against the χ² density, and over time.

    Parameters
    ----------
    values : (m,) float — NIS of each update (``log['innovations'][:, 4]``).
    dof : int — the innovation's dimension (2 for lines and points).
    confidence : float — two-sided probability of the band.
    times : (m,) float, s or None — when each update happened; given, a second panel
        shows the NIS over time with the band.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from scipy.stats import chi2

    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    lo, hi = chi2_band(dof, 1, confidence)
    ncols = 2 if times is not None else 1
    fig, axes = plt.subplots(1, ncols, figsize=(10 if ncols == 2 else 6, 4), squeeze=False)
    ax = axes[0, 0]
    top = max(float(chi2.ppf(0.999, dof)), float(np.quantile(values, 0.99)) if len(values) else 1)
    bins = np.linspace(0.0, top, 50)
    inside = float(np.mean((values >= lo) & (values <= hi))) if len(values) else float("nan")
    ax.hist(np.clip(values, 0, top), bins=bins, density=True, color="tab:purple", alpha=0.6)
    x = np.linspace(1e-3, top, 200)
    ax.plot(x, chi2.pdf(x, dof), color="tab:green", lw=1.5, label=f"χ²({dof}) density")
    ax.axvline(hi, color="tab:green", ls="--", lw=0.8, label=f"{100 * confidence:g} % band")
    ax.axvline(lo, color="tab:green", ls="--", lw=0.8)
    ax.set_xlabel(f"NIS ({dof} dof)")
    ax.set_ylabel("density")
    ax.set_title(f"{len(values)} updates, mean {np.mean(values) if len(values) else np.nan:.2f}")
    ax.legend(fontsize=8)
    if times is not None:
        ax = axes[0, 1]
        times = np.asarray(times, dtype=float)
        ax.axhspan(lo, hi, color="tab:green", alpha=0.15, lw=0)
        ax.plot(times, np.asarray(values, dtype=float), ".", ms=1.5, color="tab:purple")
        ax.set_yscale("log")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("NIS")
        ax.set_title(f"{100 * inside:.1f} % inside the band")
        ax.grid(True, lw=0.3, alpha=0.5)
    fig.suptitle(FIGURE_TITLES["nis"])
    fig.tight_layout()
    return fig


def plot_scan_weight(stamps: np.ndarray, weight: np.ndarray):
    """Weight of scan matching against wheel odometry, per axis.

    Parameters
    ----------
    stamps : (k,) float, s
    weight : (k, 3) float in [0, 1] — ``log['scan_weight']`` per axis (x, y, θ): with
        ``experimental.slam.fusion.model: pose`` the share of the wheels' predicted
        variance that the scan matcher's update removed at each step, as increments the
        scan's share of the fused increment; the wheels' share is ``1 - weight``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    t = _time(stamps)
    w = np.asarray(weight, dtype=float).reshape(len(t), -1)
    fig, axes = plt.subplots(w.shape[1], 1, figsize=(10, 6), sharex=True, squeeze=False)
    names = ("x", "y", "θ")
    for i, ax in enumerate(axes[:, 0]):
        ax.fill_between(t, 0, w[:, i], color="tab:cyan", alpha=0.5, lw=0, step="post")
        ax.fill_between(t, w[:, i], 1, color="tab:red", alpha=0.25, lw=0, step="post")
        ax.plot(t, w[:, i], color="tab:blue", lw=0.6, drawstyle="steps-post")
        ax.set_ylim(0, 1)
        ax.set_ylabel(f"{names[i] if i < 3 else i}: scan share")
        ax.text(
            0.01, 0.9, f"mean {np.mean(w[:, i]):.2f}", transform=ax.transAxes, fontsize=8, va="top"
        )
    axes[0, 0].set_title(f"{FIGURE_TITLES['scan_weight']} (blue: scan, red: wheels)")
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------- maps


def plot_occupancy(
    probability: np.ndarray,
    resolution: float,
    origin,
    *,
    paths: dict[str, np.ndarray] | None = None,
    title: str | None = None,
):
    """An occupancy grid: occupied black, free white, unknown grey.

    Parameters
    ----------
    probability : (h, w) float in [0, 1] — occupancy probability; NaN or negative means
        unknown. Cell ``[i, j]`` covers ``x = origin_x + [j, j+1] * resolution``,
        ``y = origin_y + [i, i+1] * resolution`` (row 0 at the bottom, as ROS map_server's
        origin is the lower-left corner).
    resolution : float, m per cell.
    origin : (2,) or (3,) float — world position of the grid's lower-left corner (a yaw,
        if given, must be 0).
    paths : mapping label -> (k, 2+) float, m — trajectories to overlay.

    Returns
    -------
    matplotlib.figure.Figure
    """
    p = np.array(probability, dtype=float)
    p[~np.isfinite(p) | (p < 0)] = 0.5
    ox, oy = float(origin[0]), float(origin[1])
    h, w = p.shape
    extent = (ox, ox + w * resolution, oy, oy + h * resolution)
    span = max(extent[1] - extent[0], 1e-6), max(extent[3] - extent[2], 1e-6)
    fig, ax = plt.subplots(figsize=(10, max(3.0, min(14.0, 10 * span[1] / span[0]))))
    im = ax.imshow(
        p,
        origin="lower",
        extent=extent,
        cmap="gray_r",
        vmin=0.0,
        vmax=1.0,
        interpolation="nearest",
    )
    paths = paths or {}
    for (label, path), color in zip(paths.items(), _path_colors(paths), strict=True):
        path = np.asarray(path, dtype=float)
        ax.plot(path[:, 0], path[:, 1], "-", lw=1.0, color=color, label=label)
    if paths:
        ax.legend(loc="upper right", fontsize=8, framealpha=0.8)
    fig.colorbar(im, ax=ax, shrink=0.7, label="occupancy probability")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or f"{FIGURE_TITLES['occupancy']} ({w}×{h} cells of {resolution:g} m)")
    fig.tight_layout()
    return fig


def _facing_side(v: np.ndarray, f: np.ndarray, normals: np.ndarray) -> float:
    """+1 if the floor's triangles face up (normals into an interior), -1 if down, 0 if
    the floor cannot tell (no floor, or mixed winding)."""
    z = v[f, 2].mean(axis=1)
    z0, z1 = float(z.min()), float(z.max())
    area = np.linalg.norm(normals, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        nz = normals[:, 2] / area
    floor = (z <= z0 + 0.1 * max(z1 - z0, 1e-9)) & (np.abs(nz) > 0.9)
    total = float(area[floor].sum())
    if total <= 0:
        return 0.0
    up = float(area[floor & (nz > 0)].sum()) / total
    return 1.0 if up > 0.8 else (-1.0 if up < 0.2 else 0.0)


def plot_mesh_error(
    vertices: np.ndarray,
    triangles: np.ndarray,
    errors: np.ndarray,
    *,
    max_triangles: int = 50_000,
    z_clip: float | None = None,
    vmax: float | None = None,
    elev: float = 55.0,
    azim: float = -60.0,
    cull_backfaces: bool | None = None,
    title: str | None = None,
):
    """A rendered view of a mesh coloured by per-vertex error, with a colour bar in cm.

    Parameters
    ----------
    vertices : (v, 3) float, m;  triangles : (t, 3) int.
    errors : (v,) float, m — e.g. each vertex's distance to the world mesh.
    max_triangles : int — drawing budget; larger meshes are decimated by vertex
        clustering (:func:`decimate_mesh`) — matplotlib's 3D drawing is slow beyond it.
    z_clip : float or None, m — drop triangles entirely above this height (a ceiling
        hides an interior from above).
    vmax : float or None, m — top of the colour scale; default the 95th percentile.
    elev, azim : float, degrees — the view direction.
    cull_backfaces : bool or None — drop triangles facing away from the viewer, so the
        near walls of an interior do not hide it (a cut-away "doll's house" view). None:
        cull when the triangles' winding is consistent enough to tell which side is the
        inside (from the floor's normals), else draw everything.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib import colors as mcolors
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    v = np.asarray(vertices, dtype=float)
    f = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    err = np.asarray(errors, dtype=float).ravel()
    if err.shape[0] != v.shape[0]:
        raise ValueError(f"errors has {err.shape[0]} values for {v.shape[0]} vertices")
    n_in = len(f)
    if z_clip is not None:
        f = f[~np.all(v[f, 2] > z_clip, axis=1)]
    used = np.unique(f)
    remap = np.full(len(v), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    v, err, f = v[used], err[used], remap[f]
    v, f, err = decimate_mesh(v, f, err, max_triangles)
    if len(f):
        normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        side = _facing_side(v, f, normals) if cull_backfaces is None else float(cull_backfaces)
        if side:
            el, az = math.radians(elev), math.radians(azim)
            eye = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
            # only clearly back-facing triangles: a few on the floor flip when clustered
            cos = side * (normals @ eye) / np.maximum(np.linalg.norm(normals, axis=1), 1e-12)
            f = f[cos >= -0.3]
    finite = err[np.isfinite(err)]
    if vmax is None:
        vmax = float(np.quantile(finite, 0.95)) if len(finite) else 1.0
    vmax = max(vmax, 1e-6)
    norm = mcolors.Normalize(vmin=0.0, vmax=100.0 * vmax)
    cmap = plt.get_cmap("viridis")
    face_err = np.nanmean(err[f], axis=1) if len(f) else np.zeros(0)
    fig = plt.figure(figsize=(10, 7))
    ax = fig.add_subplot(projection="3d")
    if len(f):
        coll = Poly3DCollection(
            v[f], facecolors=cmap(norm(100.0 * face_err)), edgecolors="none", linewidths=0
        )
        ax.add_collection3d(coll)
        lo, hi = v.min(axis=0), v.max(axis=0)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
        ax.set_box_aspect(np.maximum(hi - lo, 1e-3))
        # the height is small beside the floor plan: two ticks stay readable
        ax.set_zticks([round(float(lo[2]), 1), round(float(hi[2]), 1)])
    ax.view_init(elev=elev, azim=azim)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, shrink=0.6, pad=0.08, extend="max", label="error [cm]")
    stats = (
        f"mean {100 * np.mean(finite):.1f} cm, median {100 * np.median(finite):.1f} cm"
        if len(finite)
        else "no finite errors"
    )
    note = f"{n_in} triangles, {len(f)} drawn" + (
        f", cut above z = {z_clip:.2f} m" if z_clip is not None else ""
    )
    ax.set_title(title or f"{FIGURE_TITLES['mesh_error']}\n{stats} ({note})", fontsize=10)
    fig.tight_layout()
    return fig


def vertex_errors(vertices: np.ndarray, world_mesh) -> np.ndarray:
    """Distance of each vertex to a reference mesh, ``(v,)`` m — the evaluation's
    point-to-mesh distance (:func:`pcslam.scoring.point_mesh_distance`).

    Parameters
    ----------
    vertices : (v, 3) float, m
    world_mesh : trimesh.Trimesh (or anything with ``vertices`` and ``faces``).
    """
    from pcslam.scoring import point_mesh_distance

    return point_mesh_distance(
        np.asarray(vertices, dtype=float),
        np.asarray(world_mesh.vertices, dtype=float),
        np.asarray(world_mesh.faces, dtype=np.int64),
    )


# ---------------------------------------------------------------------- a run's figures


def _get(obj, *names):
    """First present attribute or key of ``obj`` among ``names`` (None if none); a method
    (``OccupancyGrid.probabilities()``) is called."""
    for name in names:
        if isinstance(obj, Mapping) and name in obj:
            return obj[name]
        if hasattr(obj, name):
            value = getattr(obj, name)
            return value() if callable(value) else value
    return None


def _unpack_occupancy(occ) -> tuple[np.ndarray, float, np.ndarray]:
    if isinstance(occ, tuple | list):
        prob, res, origin = occ
    else:
        prob = _get(occ, "probability", "prob", "probabilities")
        res = _get(occ, "resolution")
        origin = _get(occ, "origin")
        if prob is None or res is None or origin is None:
            raise ValueError(
                "occupancy must be (probability, resolution, origin) or have those attributes/keys"
            )
    return np.asarray(prob, dtype=float), float(res), np.asarray(origin, dtype=float)


def _unpack_mesh(mesh):
    if isinstance(mesh, tuple | list):
        v, f, *rest = mesh
        err = rest[0] if rest else None
    else:
        v = _get(mesh, "vertices")
        f = _get(mesh, "triangles", "faces")
        err = _get(mesh, "errors", "vertex_errors", "error")
        if v is None or f is None:
            raise ValueError("mesh must be (vertices, triangles[, errors]) or have those")
    return np.asarray(v, dtype=float), np.asarray(f, dtype=np.int64), err


def _nees_or_nan(truth: np.ndarray, poses: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """NEES per step, NaN where the covariance is not positive definite."""
    covs = np.asarray(covs, dtype=float)
    ok = np.linalg.eigvalsh(0.5 * (covs + np.swapaxes(covs, 1, 2))).min(axis=1) > 0
    out = np.full(len(covs), np.nan)
    if ok.any():
        out[ok] = nees(np.asarray(truth)[ok], np.asarray(poses)[ok], covs[ok])
    return out


def _error_figures(slam, stamps: np.ndarray, scan_matching, n_sigma: float) -> dict[str, Any]:
    """The figures of the filter's errors and consistency the result allows."""
    figs: dict[str, Any] = {}
    truth = slam.truth
    if truth is not None:
        est = {"EKF-SLAM": slam.poses, "dead reckoning": slam.odometry}
        if scan_matching is not None:
            est["scan matching"] = scan_matching
        figs["position_error"] = plot_position_error(stamps, truth, est)
        figs["error_bands"] = plot_error_bands(
            stamps, truth, slam.poses, slam.covs, n_sigma=n_sigma
        )
        figs["nees"] = plot_nees(stamps, _nees_or_nan(truth, slam.poses, slam.covs))
    weight = np.asarray(slam.log.get("scan_weight", np.zeros((0, 3))), dtype=float)
    if weight.size and len(weight) == len(stamps) and np.any(weight != 0):
        figs["scan_weight"] = plot_scan_weight(stamps, weight)
    inn = np.asarray(slam.log.get("innovations", np.zeros((0, 5))), dtype=float)
    if len(inn):
        frames = inn[:, 0].astype(int)
        figs["nis"] = plot_nis(inn[:, 4], dof=2, times=_time(stamps)[frames])
    return figs


def _run_paths(slam, scan_matching) -> dict[str, np.ndarray]:
    """The paths a run's maps draw, by label (truth first, the estimate last on top)."""
    paths = {}
    if slam.truth is not None:
        paths["ground truth"] = slam.truth
    paths["wheel odometry"] = slam.odometry
    paths["EKF-SLAM"] = slam.poses
    if scan_matching is not None:
        paths["scan matching"] = scan_matching
    return paths


def _topdown_figure(slam, world, paths, segs, pts, height, n_sigma, sigma_scale):
    """The top-down map of a run, its uncertainty drawings exaggerated to be seen
    (:func:`auto_sigma_scale`) unless ``sigma_scale`` is given."""
    stamps = np.asarray(slam.stamps, dtype=float)
    pick = np.arange(0, len(stamps), max(1, len(stamps) // 25))
    if world is not None:
        span = float(np.max(world.bounds[1, :2] - world.bounds[0, :2]))
    else:
        xy = np.asarray(slam.poses, dtype=float)[:, :2]
        span = float(np.max(np.ptp(xy, axis=0))) if len(xy) else 1.0
    covs = np.asarray(slam.covs, dtype=float)[pick]
    pose_scale = sigma_scale
    if sigma_scale is None:
        sizes = [
            n_sigma * math.sqrt(max(float(np.asarray(lm["covariance"])[0, 0]), 0.0))
            for lm in slam.landmarks
        ]
        sigma_scale = auto_sigma_scale(np.array(sizes), span)
        pose_scale = auto_sigma_scale(
            n_sigma * np.sqrt(np.clip(covs[:, [0, 1], [0, 1]].max(axis=1), 0, None)), span
        )
    return plot_topdown(
        world,
        height=height,
        paths=paths,
        landmark_lines=segs,
        landmark_points=pts,
        landmarks=slam.landmarks,
        n_sigma=n_sigma,
        sigma_scale=sigma_scale,
        pose_ellipses=(np.asarray(slam.poses)[pick], covs),
        pose_sigma_scale=pose_scale,
    )


def close_figures(figs: Mapping[str, Any]) -> None:
    """Close the matplotlib figures among ``figs`` (a Plotly figure holds no window)."""
    from matplotlib.figure import Figure

    for fig in figs.values():
        if isinstance(fig, Figure):
            plt.close(fig)


def build_figures(
    slam,
    *,
    world=None,
    occupancy=None,
    mesh=None,
    cloud: np.ndarray | None = None,
    extrinsics: dict[str, np.ndarray] | None = None,
    cfg=None,
    scan_matching: np.ndarray | None = None,
    height: float | None = None,
    n_sigma: float = 3.0,
    sigma_scale: float | None = None,
    mesh_max_triangles: int = 50_000,
) -> dict[str, Any]:
    """Every figure the inputs allow, by name (see :data:`FIGURE_TITLES`).

    Parameters
    ----------
    slam : SlamResult
    world : World or None — draws the true walls on the map; scores the mesh when the
        mesh comes without errors.
    occupancy : ``(probability (h, w), resolution m, origin (2|3,))``, or an object / dict
        with ``probability`` (or ``probabilities``, attribute or method), ``resolution``
        and ``origin`` — a :class:`pcslam.mapping.OccupancyGrid` — or None.
    mesh : ``(vertices (v, 3), triangles (t, 3)[, errors (v,) m])`` or an object / dict
        with ``vertices``, ``triangles`` (or ``faces``) and ``errors``, or None. Without
        errors and without a world the error figure is not drawn (the 3D view colours
        the mesh by height).
    cloud : (n, 3) float, m, or None — the registered cloud, for the 3D view.
    extrinsics : sensor frame -> (4, 4) base_T_sensor — places the sightings that give
        each wall's drawn extent (the horizontal laser is taken at the base without it).
    cfg : PcslamConfig or None — the run's config (laser frame names and height).
    scan_matching : (k, 3) float or None — an ICP-only path at ``slam.stamps``.
    height : float or None, m — section height for the true walls; default the
        horizontal laser's mounting height.
    n_sigma : float — size of the bands and ellipses.
    sigma_scale : float or None — exaggeration of the map's uncertainty drawings;
        default :func:`auto_sigma_scale` (1, 10 or 100, stated in the legend).
    mesh_max_triangles : int — drawing budget of the mesh views.

    Returns
    -------
    dict name -> Figure: ``position_error``, ``error_bands`` and ``nees`` when the result
    has ground truth; ``scan_weight`` when scan matching fed the motion input; ``nis``
    when there were updates; ``topdown`` always; ``occupancy`` and ``mesh_error`` when
    given; ``view3d`` (a Plotly figure, :func:`pcslam.report.view3d.plot_view3d`) when a
    mesh or a cloud is given. The caller closes them (:func:`close_figures`;
    :func:`pcslam.report.write_report` does).
    """
    from pcslam.config import PcslamConfig
    from pcslam.report.view3d import plot_view3d
    from pcslam.slam import landmark_geometry

    cfg = cfg if cfg is not None else PcslamConfig()
    if height is None:
        height = float(cfg.lasers.horizontal.xyz[2])
    figs: dict[str, Any] = {}
    try:
        figs.update(_error_figures(slam, np.asarray(slam.stamps, float), scan_matching, n_sigma))
        segs, pts = landmark_geometry(slam, extrinsics or {}, cfg)
        paths = _run_paths(slam, scan_matching)
        figs["topdown"] = _topdown_figure(
            slam, world, paths, segs, pts, height, n_sigma, sigma_scale
        )
        if occupancy is not None:
            prob, res, origin = _unpack_occupancy(occupancy)
            figs["occupancy"] = plot_occupancy(prob, res, origin, paths={"EKF-SLAM": slam.poses})
        scored = None if mesh is None else scored_mesh(mesh, world)
        if scored is not None and scored[2] is not None:
            figs["mesh_error"] = _mesh_error_plot(*scored, max_triangles=mesh_max_triangles)
        if scored is not None or cloud is not None:
            floor = float(world.floor_z) if world is not None else 0.0
            figs["view3d"] = plot_view3d(
                mesh=scored,
                cloud=cloud,
                paths=paths,
                path_z=floor + height,
                landmarks=(segs, pts),
                tolerance=float(min(cfg.evaluation.taus)),
                max_triangles=mesh_max_triangles,
            )
    except BaseException:
        close_figures(figs)
        raise
    return figs


def scored_mesh(mesh, world=None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(vertices, triangles, errors)`` of ``mesh`` as :func:`build_figures` takes it,
    the errors scored against ``world`` when the mesh comes without them (None when
    neither gives them)."""
    v, f, err = _unpack_mesh(mesh)
    if err is None and world is not None:
        err = vertex_errors(v, world.mesh)
    return v, f, None if err is None else np.asarray(err, dtype=float)


def _mesh_error_plot(v, f, err, *, max_triangles: int):
    zc = ceiling_cut(v[:, 2]) if len(v) else None
    return plot_mesh_error(v, f, err, z_clip=zc, max_triangles=max_triangles)


def mesh_error_figure(mesh, world=None, *, max_triangles: int = 50_000):
    """The report's ``mesh_error`` figure: ``mesh`` as :func:`build_figures` takes it,
    scored against ``world`` when it comes without errors; None when neither gives them.
    A mesh over 1 m tall is drawn without its top 15 % (:func:`ceiling_cut`).
    """
    v, f, err = scored_mesh(mesh, world)
    return None if err is None else _mesh_error_plot(v, f, err, max_triangles=max_triangles)


def save_figure(fig, path: str | Path, dpi: int = 120) -> Path:
    """Save a figure atomically (PNG unless the suffix says otherwise) and close it.

    PNGs carry no software-version metadata, so the same figure gives the same bytes.
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=dpi, format=fmt, metadata=PNG_METADATA if fmt == "png" else None)
    finally:
        plt.close(fig)
    return path
