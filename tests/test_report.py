"""The run report: figures from a short SLAM run, and the self-contained report.html."""

import base64
import dataclasses
import json
from html.parser import HTMLParser

import matplotlib.pyplot as plt
import numpy as np
import pytest

from pcslam.config import PcslamConfig, override
from pcslam.evaluation import nees
from pcslam.pipeline import slam_frames
from pcslam.report import build_figures, plot_mesh_error, plot_occupancy, write_report
from pcslam.report.figures import (
    close_figures,
    decimate_mesh,
    length_label,
    line_band,
    plot_position_error,
    plot_topdown,
    vertex_errors,
)
from pcslam.report.html import format_value, read_report_figures, render_html
from pcslam.simulate import simulate

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def short_run():
    """A few seconds of driving in the box room: a real SlamResult, cheaply."""
    import helpers

    world = helpers.box_room_world(route=[[-1.5, -1.5], [-1.5, -0.5]])
    cfg = override(
        PcslamConfig(),
        simulate={"laps": 1},
        features={"planes": False},
        slam={"odometry": "wheels"},
    )
    run = simulate(world, cfg)
    res = slam_frames(cfg, run.frames[:80], run.extrinsics)
    return world, cfg, run, res


class _Page(HTMLParser):
    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.imgs: list[dict] = []
        self.scripts = 0
        self.text: list[str] = []
        self.details = 0
        self.depth = self.max_depth = 0  # tables inside tables
        self.ids: list[str] = []  # the id attributes, in page order
        self.tables: list[list[list[str]]] = []  # each table's rows of cell texts
        self._open: list[list[list[str]]] = []
        self._in_cell = False

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if "id" in attrs:
            self.ids.append(attrs["id"])
        if tag == "img":
            self.imgs.append(attrs)
        elif tag == "script":
            self.scripts += 1
        elif tag == "details":
            self.details += 1
        elif tag == "table":
            self.depth += 1
            self.max_depth = max(self.max_depth, self.depth)
            self._open.append([])
        elif tag == "tr" and self._open:
            self._open[-1].append([])
        elif tag in ("td", "th") and self._open and self._open[-1]:
            self._open[-1][-1].append("")
            self._in_cell = True

    def handle_endtag(self, tag):
        if tag in ("td", "th"):
            self._in_cell = False
        elif tag == "table":
            self.depth -= 1
            self.tables.append(self._open.pop())

    def handle_data(self, data):
        self.text.append(data)
        if self._in_cell and self._open and self._open[-1] and self._open[-1][-1]:
            self._open[-1][-1][-1] += data.strip()


def _parse(path) -> _Page:
    page = _Page()
    page.feed(path.read_text(encoding="utf-8"))
    page.close()
    return page


def _tiny_figure(label="x"):
    fig, ax = plt.subplots(figsize=(2, 1.5))
    ax.plot([0, 1], [0, 1], label=label)
    return fig


def test_figures_with_and_without_truth(short_run):
    world, cfg, run, res = short_run
    figs = build_figures(res, world=world, extrinsics=run.extrinsics, cfg=cfg)
    try:
        assert {"position_error", "error_bands", "nees", "topdown", "nis"} <= set(figs)
        assert "scan_weight" not in figs  # wheels only: the log's weights are zeros
        assert "mesh_error" not in figs and "occupancy" not in figs
        # the ±3σ figure shows the true error and the band from the covariances
        axes = figs["error_bands"].axes
        err = res.poses - res.truth
        err[:, 2] = (err[:, 2] + np.pi) % (2 * np.pi) - np.pi
        sd = np.sqrt(np.diagonal(res.covs, axis1=1, axis2=2))
        for i, f in enumerate((1.0, 1.0, 180 / np.pi)):
            (line,) = [ln for ln in axes[i].lines if ln.get_label() == "error"]
            np.testing.assert_allclose(line.get_xdata(), res.stamps - res.stamps[0])
            np.testing.assert_allclose(line.get_ydata(), err[:, i] * f, atol=1e-12)
            band = axes[i].collections[0].get_paths()[0].vertices
            np.testing.assert_allclose(band[:, 1].max(), 3 * sd[:, i].max() * f, rtol=1e-9)
        # NEES plotted is the evaluation's NEES
        (nl,) = [ln for ln in figs["nees"].axes[0].lines if ln.get_label() == "NEES"]
        np.testing.assert_allclose(
            nl.get_ydata(), np.clip(nees(res.truth, res.poses, res.covs), 1e-3, None)
        )
    finally:
        close_figures(figs)

    # no truth (a real robot's bag): no error figures, the map still drawn; scan
    # weights present: their figure appears
    log = dict(res.log)
    log["scan_weight"] = np.tile([0.2, 0.5, 0.8], (len(res.stamps), 1))
    blind = dataclasses.replace(res, truth=None, log=log)
    mesh = world.mesh.subdivide()

    class Grid:  # the shape of an occupancy grid: probabilities() and its placement
        resolution = 0.2
        origin = np.array([-5.0, -3.0, 0.0])

        def probabilities(self):
            return np.full((30, 50), 0.5)

    occ = Grid()
    figs = build_figures(
        blind, occupancy=occ, mesh=(mesh.vertices, mesh.faces, np.zeros(len(mesh.vertices)))
    )
    try:
        assert {"topdown", "scan_weight", "occupancy", "mesh_error", "view3d"} <= set(figs)
        assert not {"position_error", "error_bands", "nees"} & set(figs)
        # the 3D view: the mesh coloured by the errors given, the paths, then the landmarks
        data = figs["view3d"].data
        plain = [t for t in data if t.legendgroup != "landmarks"]
        assert [t.type for t in plain] == ["mesh3d", "scatter3d", "scatter3d"]
        assert [t.name for t in plain[1:]] == ["wheel odometry", "EKF-SLAM"]
        assert list(data[: len(plain)]) == plain and 1 <= len(data) - len(plain) <= 2
    finally:
        close_figures(figs)


def test_report_html_is_self_contained_and_escaped(tmp_path):
    metrics = {
        "frames": 123,
        "ate": {"rmse": 0.0123, "max": 0.5, "deep": {"value": 7.25}},
        "name": "<script>alert(1)</script>",
        "nan": float("nan"),
        "list": [1.5, 2.5],
    }
    figs = {"one": _tiny_figure(), "two <b>": _tiny_figure()}
    path = write_report(
        tmp_path,
        title="run <script>alert('t')</script>",
        metrics=metrics,
        figures=figs,
        config_text="seed: 1\nnote: '</pre><script>x</script>'",
    )
    assert path == tmp_path / "report.html"
    assert not plt.get_fignums() or all(
        n not in plt.get_fignums() for n in (f.number for f in figs.values())
    )
    text = path.read_text(encoding="utf-8")
    assert "<script" not in text
    page = _parse(path)
    assert page.scripts == 0 and page.details == 2  # every metric, the configuration
    assert len(page.imgs) == 2
    for img in page.imgs:
        head, data = img["src"].split(",", 1)
        assert head == "data:image/png;base64"
        png = base64.b64decode(data, validate=True)
        assert png.startswith(PNG_SIGNATURE) and len(png) > 100
    shown = "".join(page.text)
    for value in ("123", "0.0123", "0.5", "7.25", "n/a", "[1.5, 2.5]"):
        assert value in shown
    assert "<script>alert(1)</script>" in shown  # the text survives, escaped
    # nested sections are tables in their parent's cell, not dotted names
    assert "deep.value" not in shown and page.max_depth == 2
    cells = [[c.strip() for c in sum(rows, [])] for rows in page.tables]
    assert ["value", "7.25"] in cells  # (the inner table closes first)
    assert ["rmse", "0.0123", "max", "0.5", "deep", ""] in cells
    # the PNGs beside the report are the embedded ones
    files = sorted(p.name for p in (tmp_path / "figures").iterdir())
    assert files == ["one.png", "two_b_.png"]
    embedded = {base64.b64decode(i["src"].split(",", 1)[1]) for i in page.imgs}
    assert {(tmp_path / "figures" / n).read_bytes() for n in files} == embedded


def test_report_is_reproducible(tmp_path):
    def make():
        return {"a": _tiny_figure()}

    a = write_report(tmp_path / "a", title="t", metrics={"x": 1.0}, figures=make)
    b = write_report(tmp_path / "b", title="t", metrics={"x": 1.0}, figures=make)
    assert a.read_bytes() == b.read_bytes()
    assert (tmp_path / "a/figures/a.png").read_bytes() == (
        tmp_path / "b/figures/a.png"
    ).read_bytes()


def test_failing_figure_writes_nothing(tmp_path):
    def cannot_draw(*args, **kwargs):
        raise RuntimeError("cannot draw")

    good, bad = _tiny_figure(), _tiny_figure()
    bad.savefig = cannot_draw
    with pytest.raises(RuntimeError, match="cannot draw"):
        write_report(tmp_path, title="t", metrics={}, figures={"good": good, "bad": bad})
    assert not (tmp_path / "report.html").exists()
    assert not (tmp_path / "figures").exists()
    assert good.number not in plt.get_fignums() and bad.number not in plt.get_fignums()

    def builder():
        raise ValueError("no figures")

    with pytest.raises(ValueError):
        write_report(tmp_path, title="t", metrics={}, figures=builder)
    assert list(tmp_path.iterdir()) == []


def test_format_value():
    assert format_value(None) == "n/a"
    assert format_value(np.float64(0.1 + 0.2)) == "0.3"
    assert format_value(np.int64(3)) == "3"
    assert format_value(True) == "yes"
    assert format_value(list(range(20))).startswith("[20 values: 0, 1")


def test_line_band_widens_away_from_the_foot():
    cov = np.diag([0.01**2, 0.001**2])
    band = line_band(2.0, 0.0, cov, -5.0, 5.0, n_sigma=3.0, n=11)
    # the line x = 2: at the foot (t = 0) the half-width is 3 σ_ρ
    upper = band[:11]
    np.testing.assert_allclose(upper[:, 1], np.linspace(-5, 5, 11))
    half = upper[:, 0] - 2.0
    assert half[5] == pytest.approx(0.03)
    assert half[0] == pytest.approx(3 * np.sqrt(0.01**2 + 25 * 0.001**2))


def test_topdown_without_world_draws_landmark_uncertainty():
    lms = [
        {
            "id": 0,
            "type": "line",
            "params": {"rho": 1.0, "alpha": 0.0},
            "covariance": np.eye(2) * 1e-4,
        },
        {"id": 1, "type": "point", "params": {"x": 0.5, "y": 0.5}, "covariance": np.eye(2) * 1e-4},
    ]
    fig = plot_topdown(paths={"p": np.array([[0, 0], [1, 1.0]])}, landmarks=lms)
    labels = [c.get_label() for c in fig.axes[0].collections]
    assert "line 3σ band" in labels and "point 3σ ellipse" in labels
    plt.close(fig)


def test_occupancy_figure_extent():
    prob = np.full((20, 40), 0.5)
    prob[0, :] = 1.0
    fig = plot_occupancy(prob, 0.1, (-1.0, 2.0, 0.0))
    (im,) = fig.axes[0].images
    assert im.get_extent() == pytest.approx([-1.0, 3.0, 2.0, 4.0])
    plt.close(fig)


def test_mesh_view_decimates_large_meshes():
    # a finely triangulated unit square grid: 2 * 150² = 45 000 triangles
    n = 151
    x, y = np.meshgrid(np.linspace(0, 3, n), np.linspace(0, 3, n))
    v = np.column_stack([x.ravel(), y.ravel(), 0.01 * np.sin(x.ravel())])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = (
        idx[:-1, :-1].ravel(),
        idx[:-1, 1:].ravel(),
        idx[1:, :-1].ravel(),
        idx[1:, 1:].ravel(),
    )
    tri = np.vstack([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
    err = np.abs(v[:, 2])
    dv, df, de = decimate_mesh(v, tri, err, 5000)
    assert 500 < len(df) <= 5000
    assert de.min() >= err.min() - 1e-12 and de.max() <= err.max() + 1e-12
    assert np.all(dv.min(axis=0) >= v.min(axis=0) - 1e-9)
    fig = plot_mesh_error(v, tri, err, max_triangles=5000)
    cbar_label = fig.axes[-1].get_ylabel()
    assert "cm" in cbar_label
    plt.close(fig)
    with pytest.raises(ValueError):
        plot_mesh_error(v, tri, err[:-1])


def test_vertex_errors_are_distances_to_the_world(box_room):
    v = np.array([[0.0, 0.0, 0.05], [4.9, 0.0, 1.0], [0.0, 0.0, 1.5]])
    np.testing.assert_allclose(vertex_errors(v, box_room.mesh), [0.05, 0.1, 1.5], atol=1e-5)


# ---------------------------------------------------------------------- the headline


@pytest.fixture(scope="module")
def evaluation(short_run, tmp_path_factory):
    """The evaluation of the short run, as `pcslam evaluate` scores its folder."""
    from pcslam.evaluation.report import evaluate_run
    from pcslam.slam import save_slam

    _, cfg, _, res = short_run
    folder = tmp_path_factory.mktemp("evaluated") / "out"
    save_slam(res, folder, cfg)
    return evaluate_run(folder)


def test_headline_is_what_evaluate_prints_and_comes_first(evaluation, tmp_path, capsys):
    from pcslam.cli import _print_metrics
    from pcslam.evaluation.report import headline_table

    columns, rows = headline_table(evaluation)
    assert columns == ["slam", "dead reckoning"]
    assert all(label.endswith(")") or label.endswith("pairs") for label, _, _ in rows)
    _print_metrics(evaluation)
    printed = capsys.readouterr().out
    metrics = {
        "trajectory": evaluation,
        "mesh": {"accuracy_mean_m": 0.0123, "fscore@5cm": 0.9, "triangles": 7},
    }
    path = write_report(tmp_path, title="t", metrics=metrics, figures={"a": _tiny_figure()})
    page = _parse(path)
    # the page's order: headline, figures, every metric (collapsed)
    ids = page.ids
    assert ids.index("headline") < ids.index("fig-a") < ids.index("metrics")
    trajectory, reconstruction = page.tables[:2]
    assert [c.strip() for c in trajectory[0]] == ["trajectory", *columns]
    assert len(trajectory) == len(rows) + 1
    ate = evaluation["slam"]["ate"]["rmse"]
    for (label, values, digits), shown in zip(rows, trajectory[1:], strict=True):
        assert shown[0] == label and label in printed  # the same rows as the terminal's
        v = values[0]
        assert shown[1] == (
            "–" if v is None else f"{v:.{digits}f}" if isinstance(v, float) else str(v)
        )
    assert ["ATE rmse (m)", f"{ate:.4f}"] == trajectory[1][:2]
    assert f"{ate:.4f}" in printed
    # the reconstruction in cm and %
    recon = {r[0]: r[1:] for r in reconstruction[1:]}
    assert recon["accuracy mean (cm)"] == ["1.23"]
    assert recon["F-score at 5cm (%)"] == ["90.0"]
    assert recon["triangles"] == ["7"]
    # the latest `pcslam evaluate` wins over the run's own scores
    later = json.loads(json.dumps(evaluation))
    later["slam"]["ate"]["rmse"] = 12.5
    text = render_html(title="t", metrics={**metrics, "evaluation": later}, images={})
    assert "12.5000" in text and "latest pcslam evaluate" in text
    blind = render_html(title="t", metrics={"mesh": {"triangles": 7}}, images={})
    assert "No ground truth" in blind


def test_sections_alike_are_side_by_side(tmp_path):
    metrics = {
        "trajectory": {
            "slam": {"ate": {"rmse": 0.25, "max": 0.5}, "nees": {"mean": 3.5}},
            "dead_reckoning": {"ate": {"rmse": 8.25, "max": 9.5}},
        },
        "landmarks": {"rows": [{"id": i, "type": "line", "x": i / 4} for i in range(12)]},
    }
    page = _parse(write_report(tmp_path, title="t", metrics=metrics, figures={}))
    side = next(
        t for t in page.tables if t and [c.strip() for c in t[0]][1:] == ["slam", "dead_reckoning"]
    )
    rows = [[c.strip() for c in r] for r in side[1:]]
    assert rows == [
        ["ate"],
        ["rmse", "0.25", "8.25"],
        ["max", "0.5", "9.5"],
        ["nees"],
        ["mean", "3.5", ""],
    ]
    records = next(t for t in page.tables if t and [c.strip() for c in t[0]] == ["id", "type", "x"])
    assert len(records) == 13 and [c.strip() for c in records[-1]] == ["11", "line", "2.75"]
    assert page.details == 2  # every metric; the long record list inside it


# ---------------------------------------------------------------------- the figures


def test_position_error_is_readable_when_slam_is_far_better():
    t = np.linspace(0, 20, 401)
    truth = np.column_stack([t, np.zeros_like(t), np.zeros_like(t)])
    slam = truth + np.column_stack([1e-3 * np.abs(np.sin(t)), 0 * t, 0 * t])
    odom = truth + np.column_stack([0 * t, 0.01 * t, 0 * t])  # 100x worse, growing
    fig = plot_position_error(t, truth, {"EKF-SLAM": slam, "dead reckoning": odom})
    ax = fig.axes[0]
    assert ax.get_yscale() == "log"
    lo, hi = ax.get_ylim()
    lines = {ln.get_label().split(" (")[0]: ln for ln in ax.lines}
    s = lines["EKF-SLAM"].get_ydata()
    # both curves span visible decades: SLAM's millimetres are not squashed onto zero
    assert lo <= np.quantile(s, 0.05) and s.max() < 1e-2 * hi * 10
    assert np.log10(hi / lo) >= np.log10(odom[:, 1].max() / np.quantile(s[s > 0], 0.05))
    assert np.all(s >= lo)  # a zero error (the start) sits on the floor, not off the axis
    labels = [tk.get_text() for tk in ax.get_yticklabels()]
    assert "1 mm" in labels and "1 cm" in labels
    assert "RMSE" in lines["EKF-SLAM"].get_label()
    plt.close(fig)


def test_length_label():
    assert length_label(0.0123) == "1.23 cm"
    assert length_label(1.5) == "1.5 m"
    assert length_label(2e-4) == "200 µm"
    assert length_label(0.0) == "0 m"
    assert length_label(float("nan")) == "n/a"


def _grid_mesh(n=151, size=3.0):
    x, y = np.meshgrid(np.linspace(0, size, n), np.linspace(0, size, n))
    v = np.column_stack([x.ravel(), y.ravel(), 0.01 * np.sin(x.ravel())])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = (
        idx[:-1, :-1].ravel(),
        idx[:-1, 1:].ravel(),
        idx[1:, :-1].ravel(),
        idx[1:, 1:].ravel(),
    )
    return v, np.vstack([np.column_stack([a, b, d]), np.column_stack([a, d, c])])


def _plotly_array(a) -> np.ndarray:
    """An array of a figure read back: Plotly keeps numpy arrays as base64 typed arrays."""
    if isinstance(a, dict) and "bdata" in a:
        return np.frombuffer(base64.b64decode(a["bdata"]), dtype=np.dtype(a["dtype"]))
    return np.asarray(a)


def test_view3d_is_decimated_and_read_back_by_plotly(tmp_path):
    import plotly.io as pio

    from pcslam.report.view3d import VIEW_POINTS, plot_view3d

    v, f = _grid_mesh()  # 45 000 triangles
    rng = np.random.default_rng(3)
    cloud = rng.uniform(0, 3, size=(3 * VIEW_POINTS, 3))
    path = np.column_stack([np.linspace(0, 3, 50), np.full(50, 1.5), np.zeros(50)])
    walls = np.array([[[0.0, 0.0], [3.0, 0.0]], [[0.0, 3.0], [1.0, 3.0]]])
    pillars = np.array([[1.5, 2.0]])
    view = {
        "mesh": (v, f, np.abs(v[:, 2])),
        "cloud": cloud,
        "paths": {"EKF-SLAM </script>": path},
        "landmarks": (walls, pillars),
        "path_z": 0.4,
        "max_triangles": 5000,
    }
    fig = plot_view3d(**view)
    mesh, pts, line, lines, marks = fig.data
    again = plot_view3d(**view)
    assert again.to_json() == fig.to_json()  # same inputs, same bytes
    assert mesh.type == "mesh3d" and 500 < len(mesh.i) <= 5000
    assert max(mesh.i.max(), mesh.j.max(), mesh.k.max()) < len(mesh.x)
    assert pts.type == "scatter3d" and len(pts.x) == VIEW_POINTS
    assert pts.visible == "legendonly"  # the mesh is shown first; the cloud one click away
    assert line.mode == "lines" and len(line.x) == 50
    # The landmarks, in one legend group: each wall a stretch of its own, the pillars.
    assert {lines.legendgroup, marks.legendgroup} == {"landmarks"}
    assert fig.layout.legend.groupclick == "togglegroup"
    assert list(lines.x) == [0.0, 3.0, None, 0.0, 1.0, None]
    assert list(lines.y) == [0.0, 0.0, None, 3.0, 3.0, None] and lines.connectgaps is False
    assert set(lines.z) == {0.4, None}
    assert marks.mode == "markers" and (marks.x[0], marks.y[0], marks.z[0]) == (1.5, 2.0, 0.4)
    assert fig.layout.scene.aspectratio.x > 0  # the gaps left the box finite
    path_html = write_report(tmp_path, title="t", metrics={}, figures={"view3d": fig})
    text = path_html.read_text(encoding="utf-8")
    # the one script of plotly.js, the view's data, and the line that draws it
    assert text.count("<script") == 3 and text.count("</script>") == 3
    back = pio.read_json(tmp_path / "figures" / "view3d.json")
    assert [t.type for t in back.data] == ["mesh3d"] + ["scatter3d"] * 4
    np.testing.assert_allclose(_plotly_array(back.data[0].x), np.asarray(mesh.x))
    assert back.data[2].name == "EKF-SLAM </script>"
    # drawn again from the folder's files, the page carries the same view
    images, views = read_report_figures(tmp_path, ["view3d", "missing"])
    assert images == {} and list(views) == ["view3d"]
    again = render_html(title="t", metrics={}, images=images, views=views)
    assert again == text


def test_view3d_json_that_is_damaged_is_named(tmp_path):
    from pcslam import PcslamError

    (tmp_path / "figures").mkdir()
    (tmp_path / "figures" / "view3d.json").write_text("{not json")
    with pytest.raises(PcslamError, match="view3d.json"):
        read_report_figures(tmp_path, ["view3d"])


# ---------------------------------------------------------------------- in a browser


class _Chromium:
    """Headless Chromium driven over the DevTools protocol: what the page logs, throws
    and requests is recorded; the process is ended when done (ours, by its handle)."""

    FLAGS = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        # WebGL in software (SwiftShader) on a machine without a GPU: trusted local pages
        "--enable-unsafe-swiftshader",
        "--hide-scrollbars",
        "--remote-debugging-port=0",
    ]

    def __init__(self, binary: str, user_dir, websocket):
        import subprocess
        import time
        import urllib.request

        self.proc = subprocess.Popen(
            [binary, *self.FLAGS, f"--user-data-dir={user_dir}", "--window-size=900,700"]
            + ["about:blank"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        port_file = user_dir / "DevToolsActivePort"
        deadline = time.monotonic() + 30
        while not (port_file.is_file() and len(port_file.read_text().split()) >= 2):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.close()
                pytest.skip(f"{binary} did not start a DevTools endpoint")
            time.sleep(0.05)
        port = port_file.read_text().split()[0]
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
            pages = json.load(r)
        url = next(p["webSocketDebuggerUrl"] for p in pages if p["type"] == "page")
        self.ws = websocket.create_connection(url, timeout=60, suppress_origin=True)
        self.n, self.events = 0, []
        for domain in ("Runtime", "Log", "Page", "Network"):
            self.call(f"{domain}.enable")

    def call(self, method: str, **params):
        self.n += 1
        self.ws.send(json.dumps({"id": self.n, "method": method, "params": params}))
        while True:
            msg = json.loads(self.ws.recv())
            if msg.get("id") == self.n:
                assert "error" not in msg, msg
                return msg.get("result", {})
            self.events.append(msg)

    def evaluate(self, expression: str):
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        return result.get("result", {}).get("value")

    def wait_for(self, expression: str, seconds: float = 60.0):
        import time

        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            value = self.evaluate(expression)
            if value:
                return value
            time.sleep(0.1)
        return None

    def errors(self) -> list[str]:
        """Exceptions, console errors and error log entries (a failed request too)."""
        out = []
        for e in self.events:
            method, p = e.get("method"), e.get("params", {})
            if method == "Runtime.exceptionThrown":
                d = p["exceptionDetails"]
                out.append(d.get("exception", {}).get("description") or d.get("text", ""))
            elif method == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
                out.append(" ".join(str(a.get("value", a.get("description"))) for a in p["args"]))
            elif method == "Log.entryAdded" and p["entry"].get("level") == "error":
                out.append(p["entry"].get("text", ""))
        return out

    def requested(self) -> list[str]:
        return [
            e["params"]["request"]["url"]
            for e in self.events
            if e.get("method") == "Network.requestWillBeSent"
        ]

    def screenshot(self, clip: dict) -> bytes:
        shot = self.call("Page.captureScreenshot", format="png", clip={**clip, "scale": 1})
        return base64.b64decode(shot["data"])

    def close(self):
        import subprocess

        if getattr(self, "ws", None) is not None:
            self.ws.close()
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=10)


@pytest.fixture
def chromium(tmp_path):
    import shutil

    binary = shutil.which("chromium") or shutil.which("chromium-browser")
    if binary is None:
        pytest.skip("Chromium is not installed (Debian: apt-get install chromium)")
    websocket = pytest.importorskip(
        "websocket", reason="websocket-client is not installed (pip install -e '.[test]')"
    )
    user_dir = tmp_path / "chromium-profile"
    user_dir.mkdir()
    browser = _Chromium(binary, user_dir, websocket)
    yield browser
    browser.close()


def test_report_in_chromium_draws_the_3d_view_offline(short_run, box_room, tmp_path, chromium):
    """The report of a short run, opened from its file: plotly.js (inline) draws the 3D
    view on a WebGL canvas, nothing is fetched from elsewhere, and nothing is logged as
    an error."""
    from PIL import Image

    world, cfg, run, res = short_run
    mesh = world.mesh.subdivide()
    rng = np.random.default_rng(0)
    cloud = rng.uniform(world.bounds[0], world.bounds[1], size=(5000, 3))

    built = {}

    def figures():
        built.update(
            build_figures(res, world=world, mesh=(mesh.vertices, mesh.faces), cloud=cloud, cfg=cfg)
        )
        return built

    page = write_report(tmp_path / "run", title="browser", metrics={}, figures=figures)
    chromium.events.clear()
    chromium.call("Page.navigate", url=page.resolve().as_uri())
    drawn = chromium.wait_for(
        "(() => { const el = document.querySelector('#view-view3d');"
        " const c = el && el.querySelector('canvas');"
        " return c && c.width > 0 && el.data && el._fullLayout ? el.data.length : 0; })()"
    )
    # mesh, cloud, 3 paths and the landmarks (wall lines, pillars: the run's)
    landmarks = [t for t in built["view3d"].data if t.legendgroup == "landmarks"]
    assert 1 <= len(landmarks) <= 2 and drawn == 5 + len(landmarks), (
        "the 3D view was not drawn: " + repr(chromium.errors())
    )
    grouped = "document.querySelector('#view-view3d').data.filter(t => t.legendgroup"
    assert chromium.evaluate(grouped + " === 'landmarks').length") == len(landmarks)
    assert chromium.evaluate("typeof Plotly") == "object"
    assert not chromium.evaluate("document.body.innerText.includes('WebGL is not supported')")
    assert chromium.evaluate("document.querySelectorAll('figure img').length") >= 4
    chromium.wait_for("document.readyState === 'complete'")
    assert chromium.errors() == []
    assert all(u.startswith(("file:", "data:")) for u in chromium.requested()), chromium.requested()
    # the canvas shows the scene: many colours, not a blank box
    box = chromium.evaluate(
        "(() => { const r = document.querySelector('#view-view3d').getBoundingClientRect();"
        " return {x: r.x + window.scrollX, y: r.y + window.scrollY,"
        " width: r.width, height: r.height}; })()"
    )
    png = tmp_path / "view3d.png"
    png.write_bytes(chromium.screenshot(box))
    colours = Image.open(png).convert("RGB").getcolors(maxcolors=1 << 20)
    assert colours is not None and len(colours) > 50


def test_view3d_cuts_the_ceiling_of_a_tall_interior(box_room):
    from pcslam.report.view3d import plot_view3d

    m = box_room.mesh.subdivide().subdivide()
    v = np.asarray(m.vertices)
    fig = plot_view3d(mesh=(v, m.faces, None), cloud=v)
    mesh, cloud = fig.data[:2]
    top = v[:, 2].min() + 0.85 * np.ptp(v[:, 2])
    zs, tri = np.asarray(mesh.z), np.column_stack([mesh.i, mesh.j, mesh.k])
    assert np.all(zs[tri].min(axis=1) <= top)  # no triangle wholly above the cut: no ceiling
    assert np.array_equal(np.unique(tri), np.arange(len(zs)))  # every vertex drawn is used
    assert zs.max() > top - 0.5  # the walls keep their height
    assert np.asarray(cloud.z).max() <= top
    assert mesh.colorbar.title.text == "height [m]"  # no errors: coloured by height
