"""Figures: matplotlib only, no screen needed (Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

from pcslam.io.atomic import atomic_path  # noqa: E402


def plot_topdown(
    world,
    *,
    height: float = 0.3,
    paths: dict[str, np.ndarray] | None = None,
    landmark_lines: np.ndarray | None = None,
    landmark_points: np.ndarray | None = None,
    title: str | None = None,
):
    """Top-down picture of a world: its walls and obstacles cut at ``height``, the route,
    the start pose, and any paths.

    Parameters
    ----------
    world : World
    height : float, m — cut height above the floor (the horizontal laser's).
    paths : mapping label -> (k, 2+) float, m — trajectories to draw (x, y columns).
    landmark_lines : (l, 2, 2) float, m — estimated wall segments to overlay.
    landmark_points : (p, 2) float, m — estimated point landmarks.

    Returns
    -------
    matplotlib.figure.Figure
    """
    segs = world.section(world.floor_z + height)
    lo, hi = world.bounds[0, :2], world.bounds[1, :2]
    span = np.maximum(hi - lo, 1.0)
    width = 10.0
    fig, ax = plt.subplots(figsize=(width, max(3.0, min(14.0, width * span[1] / span[0]))))
    ax.add_collection(LineCollection(segs, colors="0.15", linewidths=1.0, label="walls"))
    if len(world.pillars):
        for x, y, r in world.pillars:
            ax.add_patch(plt.Circle((x, y), r, fill=False, color="tab:brown", lw=1.0))
    route = np.vstack([world.start[None, :2], world.route])
    ax.plot(route[:, 0], route[:, 1], "--", color="tab:blue", lw=1.0, label="route")
    ax.plot(world.route[:, 0], world.route[:, 1], ".", color="tab:blue", ms=5)
    colors = iter(["tab:green", "tab:red", "tab:purple", "tab:orange", "tab:cyan"])
    for label, p in (paths or {}).items():
        p = np.asarray(p)
        ax.plot(p[:, 0], p[:, 1], "-", lw=1.2, color=next(colors), label=label)
    if landmark_lines is not None and len(landmark_lines):
        ax.add_collection(
            LineCollection(
                landmark_lines,
                colors="tab:orange",
                linewidths=2.5,
                alpha=0.7,
                label="line landmarks",
            )
        )
    if landmark_points is not None and len(landmark_points):
        ax.plot(
            landmark_points[:, 0],
            landmark_points[:, 1],
            "x",
            color="tab:orange",
            ms=8,
            mew=2,
            label="point landmarks",
        )
    x, y, th = world.start
    ax.annotate(
        "",
        xy=(x + 0.8 * np.cos(th), y + 0.8 * np.sin(th)),
        xytext=(x, y),
        arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 2},
    )
    ax.plot([x], [y], "o", color="tab:red", ms=6, label="start")
    ax.set_aspect("equal")
    pad = 0.03 * span
    ax.set_xlim(lo[0] - pad[0], hi[0] + pad[0])
    ax.set_ylim(lo[1] - pad[1], hi[1] + pad[1])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(
        title or f"{world.name}: top view at {height:g} m, route {world.route_length():.0f} m"
    )
    ax.legend(loc="upper right", fontsize=8, framealpha=0.8)
    ax.grid(True, lw=0.3, alpha=0.5)
    fig.tight_layout()
    return fig


def save_figure(fig, path: str | Path, dpi: int = 120) -> Path:
    """Save a figure atomically (PNG unless the suffix says otherwise) and close it."""
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=path.suffix.lstrip(".") or "png")
    plt.close(fig)
    return path
