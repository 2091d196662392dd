"""The report's interactive 3D view: the mesh, the registered cloud, the paths and the
landmark map in one Plotly figure, to turn and zoom in a browser with nothing but the
report file.

Everything is decimated to a drawing budget (a browser's WebGL turns a few hundred
thousand triangles smoothly, but the page carries every coordinate as text), stored as
float32 / int32 (Plotly writes numpy arrays as base64 typed arrays), and taken in a
fixed order, so the same run gives the same figure, byte for byte.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from pcslam.report.drawing import _path_colors, ceiling_cut, decimate_mesh

#: Points of the registered cloud drawn, at most.
VIEW_POINTS = 40_000
#: Triangles of the mesh drawn, at most.
VIEW_TRIANGLES = 50_000
#: Vertices of each path drawn, at most.
VIEW_PATH_VERTICES = 4_000
#: Size of the scene's longest side in Plotly's units (its own fit is 1 and crops).
BOX_SCALE = 1.6
#: The mesh's error colours: light grey (right: the shading shows the shape) to red.
ERROR_COLOURS = [[0.0, "#ececec"], [0.25, "#fdd49e"], [0.6, "#fc8d59"], [1.0, "#b30000"]]


def _thin(n: int, budget: int) -> np.ndarray:
    """Indices of at most ``budget`` of ``n`` items, evenly spread, first and last kept."""
    if n <= budget:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, budget).round().astype(np.int64))


def _mesh_trace(
    v: np.ndarray, f: np.ndarray, err: np.ndarray | None, z_clip: float | None, tolerance: float
):
    """The mesh coloured by its error (cm) when given, else by height, ceiling cut."""
    import plotly.graph_objects as go

    if z_clip is not None:
        f = f[~np.all(v[f, 2] > z_clip, axis=1)]
        used = np.unique(f)  # the page carries only the vertices still drawn
        remap = np.zeros(len(v), dtype=np.int64)
        remap[used] = np.arange(len(used))
        v, f = v[used], remap[f]
        err = None if err is None else err[used]
    if err is not None:
        colour = np.nan_to_num(100.0 * err, nan=0.0)
        # Pale where the mesh is right, so its shading shows the shape; red from the
        # tolerance on, the same colours on every run (a scale stretched to a good run's
        # millimetres would paint its noise).
        scale = {"cmin": 0.0, "cmax": 100.0 * tolerance, "colorscale": ERROR_COLOURS}
        bar, hover = f"error [cm], red ≥ {100 * tolerance:g}", "error %{intensity:.2f} cm"
    else:
        colour = v[:, 2]
        scale = {"colorscale": "Blues"}
        bar, hover = "height [m]", "z %{z:.2f} m"
    return go.Mesh3d(
        x=v[:, 0].astype(np.float32),
        y=v[:, 1].astype(np.float32),
        z=v[:, 2].astype(np.float32),
        i=f[:, 0].astype(np.int32),
        j=f[:, 1].astype(np.int32),
        k=f[:, 2].astype(np.int32),
        intensity=colour.astype(np.float32),
        intensitymode="vertex",
        colorbar={"title": {"text": bar}, "len": 0.6, "thickness": 14, "x": 1.0},
        lighting={"ambient": 0.75, "diffuse": 0.45, "specular": 0.0, "fresnel": 0.0},
        flatshading=False,
        name=f"mesh ({len(f)} triangles)",
        showlegend=True,
        hovertemplate=hover + "<extra>mesh</extra>",
        **scale,
    )


def _cloud_trace(points: np.ndarray, z_clip: float | None, budget: int, visible: bool):
    """The registered cloud, thinned to ``budget`` points, ceiling cut, grey."""
    import plotly.graph_objects as go

    p = points[np.all(np.isfinite(points), axis=1)]
    if z_clip is not None:
        p = p[p[:, 2] <= z_clip]
    n = len(p)
    p = p[_thin(n, budget)].astype(np.float32)
    return go.Scatter3d(
        x=p[:, 0],
        y=p[:, 1],
        z=p[:, 2],
        mode="markers",
        marker={"size": 1.5, "color": "#505a64", "opacity": 0.6},
        name=f"cloud ({len(p)} of {n} points)",
        hoverinfo="skip",
        visible=True if visible else "legendonly",
    )


def _path_traces(paths: Mapping[str, np.ndarray], z: float):
    """Each path as a line at height ``z``, in the colours of the 2D figures."""
    import plotly.graph_objects as go
    from matplotlib.colors import to_hex

    traces = []
    for (label, path), colour in zip(paths.items(), _path_colors(paths), strict=True):
        xy = np.asarray(path, dtype=float)[:, :2]
        xy = xy[_thin(len(xy), VIEW_PATH_VERTICES)].astype(np.float32)
        traces.append(
            go.Scatter3d(
                x=xy[:, 0],
                y=xy[:, 1],
                z=np.full(len(xy), z, dtype=np.float32),
                mode="lines",
                line={"color": to_hex(colour), "width": 5},
                name=str(label),
                hovertemplate="x %{x:.2f} m, y %{y:.2f} m<extra>" + str(label) + "</extra>",
            )
        )
    return traces


#: Landmarks share one legend group: a click on any of its entries hides them all.
LANDMARK_GROUP = "landmarks"
#: The landmarks' colour: dark orange, apart from the mesh's greys and reds and the paths.
LANDMARK_COLOUR = "#d95f02"


def _landmark_traces(segments: np.ndarray, points: np.ndarray, z: float):
    """Wall lines as the stretches their sightings covered, pillars as markers, at the
    laser's height ``z``, in one legend group."""
    import plotly.graph_objects as go

    segments = np.asarray(segments, dtype=float).reshape(-1, 2, 2)
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    group = {"legendgroup": LANDMARK_GROUP, "legendgrouptitle": {"text": "landmarks"}}
    traces = []
    if len(segments):
        # One trace for every wall: the segments apart by a gap (None) in the lists.
        xs, ys = [], []
        for (x0, y0), (x1, y1) in segments.round(4).tolist():
            xs += [x0, x1, None]
            ys += [y0, y1, None]
        traces.append(
            go.Scatter3d(
                x=xs,
                y=ys,
                z=[None if x is None else z for x in xs],
                mode="lines",
                connectgaps=False,
                line={"color": LANDMARK_COLOUR, "width": 7},
                name=f"wall lines ({len(segments)} stretches)",
                hoverinfo="skip",
                **group,
            )
        )
    if len(points):
        traces.append(
            go.Scatter3d(
                x=points[:, 0].astype(np.float32),
                y=points[:, 1].astype(np.float32),
                z=np.full(len(points), z, dtype=np.float32),
                mode="markers",
                marker={"size": 6, "symbol": "diamond", "color": LANDMARK_COLOUR},
                name=f"pillars ({len(points)})",
                hovertemplate="pillar x %{x:.2f} m, y %{y:.2f} m<extra></extra>",
                **group,
            )
        )
    return traces


def _scene_box(traces) -> dict:
    """True proportions (a metre is a metre on every axis), the box a little smaller
    than Plotly's own fit so that its corners stay in the frame at the opening angle."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for t in traces:
        xyz = np.column_stack([np.asarray(t[a], dtype=float) for a in "xyz"])
        xyz = xyz[np.all(np.isfinite(xyz), axis=1)]  # (a line's gaps)
        if len(xyz):
            lo, hi = np.minimum(lo, xyz.min(axis=0)), np.maximum(hi, xyz.max(axis=0))
    if not np.all(np.isfinite(lo)):
        return {"aspectmode": "data"}
    r = np.maximum(hi - lo, 1e-3)
    r = BOX_SCALE * r / r.max()
    return {"aspectmode": "manual", "aspectratio": dict(zip("xyz", map(float, r), strict=True))}


def plot_view3d(
    *,
    mesh: tuple[np.ndarray, np.ndarray, np.ndarray | None] | None = None,
    cloud: np.ndarray | None = None,
    paths: Mapping[str, np.ndarray] | None = None,
    path_z: float = 0.3,
    landmarks: tuple[np.ndarray, np.ndarray] | None = None,
    tolerance: float = 0.05,
    max_points: int = VIEW_POINTS,
    max_triangles: int = VIEW_TRIANGLES,
):
    """The interactive 3D view of a run.

    Parameters
    ----------
    mesh : ``(vertices (v, 3) m, triangles (t, 3), errors (v,) m or None)`` or None —
        coloured by its error (each vertex's distance to the world) when given, else by
        height; decimated to ``max_triangles`` (:func:`~pcslam.report.drawing.decimate_mesh`).
    cloud : (n, 3) float, m, or None — the registered cloud; thinned to ``max_points``.
        Hidden at first when there is a mesh (one click on its legend entry shows it).
    paths : mapping label -> (k, 2+) float, m — e.g. ground truth, EKF-SLAM, dead
        reckoning; drawn as lines at height ``path_z``.
    path_z : float, m — the height of the path lines (the laser's, above the floor).
    landmarks : ``(segments (l, 2, 2) m, points (p, 2) m)`` or None — the wall lines as
        far as they were seen and the pillars
        (:func:`~pcslam.slam.result.landmark_geometry`), drawn at ``path_z`` in one
        legend group (one click hides them).
    tolerance : float, m — the error the mesh's colour scale saturates at (the F-score's
        first threshold, ``evaluation.taus[0]``: red is what the score counts as wrong).

    Returns
    -------
    plotly.graph_objects.Figure — a tall interior's top 15 % cut away (the ceiling
    would hide the rest from above), as in the static mesh figure.
    """
    import plotly.graph_objects as go

    traces = []
    zs = []
    v = f = err = None
    if mesh is not None:
        v, f, err = mesh
        v = np.asarray(v, dtype=float).reshape(-1, 3)
        f = np.asarray(f, dtype=np.int64).reshape(-1, 3)
        err = None if err is None else np.asarray(err, dtype=float).ravel()
        v, f, val = decimate_mesh(v, f, np.zeros(len(v)) if err is None else err, max_triangles)
        err = None if err is None else val
        zs.append(v[:, 2])
    if cloud is not None:
        cloud = np.asarray(cloud, dtype=float).reshape(-1, 3)
        if mesh is None:
            zs.append(cloud[:, 2])
    z_clip = ceiling_cut(np.concatenate(zs)) if zs else None
    if v is not None and len(f):
        traces.append(_mesh_trace(v, f, err, z_clip, tolerance))
    if cloud is not None and len(cloud):
        traces.append(_cloud_trace(cloud, z_clip, max_points, visible=mesh is None))
    traces.extend(_path_traces(paths or {}, path_z))
    if landmarks is not None:
        traces.extend(_landmark_traces(*landmarks, path_z))
    fig = go.Figure(traces)
    axis = {"showbackground": False, "gridcolor": "#ddd", "zerolinecolor": "#bbb"}
    fig.update_layout(
        template="plotly_white",
        height=640,
        margin={"l": 0, "r": 0, "t": 10, "b": 0},
        legend={
            "x": 0.01,
            "y": 0.99,
            "bgcolor": "rgba(255,255,255,0.75)",
            "groupclick": "togglegroup",
        },
        scene={
            **_scene_box(traces),
            "xaxis": {**axis, "title": {"text": "x [m]"}},
            "yaxis": {**axis, "title": {"text": "y [m]"}},
            "zaxis": {**axis, "title": {"text": "z [m]"}},
            # Orthographic, from above and to the south: the whole interior in the frame,
            # nothing clipped by the camera's near plane.
            "camera": {
                "eye": {"x": 0.3, "y": -0.85, "z": 1.9},
                "projection": {"type": "orthographic"},
            },
        },
        uirevision="view3d",
    )
    return fig


def replace_view_mesh(
    spec: str,
    mesh: tuple[np.ndarray, np.ndarray, np.ndarray | None],
    *,
    tolerance: float = 0.05,
    max_triangles: int = VIEW_TRIANGLES,
) -> str:
    """A saved view's JSON (``figures/view3d.json``) with its mesh replaced by ``mesh``
    (as :func:`plot_view3d` takes it), for a run folder re-meshed by ``pcslam mesh``;
    the cloud, the paths and the camera stay. The ceiling cut is the new mesh's own."""
    import plotly.io as pio

    fig = pio.from_json(spec)
    v, f, err = mesh
    v = np.asarray(v, dtype=float).reshape(-1, 3)
    f = np.asarray(f, dtype=np.int64).reshape(-1, 3)
    err = None if err is None else np.asarray(err, dtype=float).ravel()
    v, f, val = decimate_mesh(v, f, np.zeros(len(v)) if err is None else err, max_triangles)
    trace = _mesh_trace(v, f, None if err is None else val, ceiling_cut(v[:, 2]), tolerance)
    others = [t for t in fig.data if t.type != "mesh3d"]
    fig.data = []
    fig.add_traces([trace, *others])
    return fig.to_json()
