"""The run report: figures from a short SLAM run, and the self-contained report.html."""

import base64
import dataclasses
from html.parser import HTMLParser

import matplotlib.pyplot as plt
import numpy as np
import pytest

from pcslam.config import PcslamConfig, override
from pcslam.evaluation import nees
from pcslam.pipeline import slam_frames
from pcslam.report import build_figures, plot_mesh_error, plot_occupancy, write_report
from pcslam.report.figures import decimate_mesh, line_band, plot_topdown, vertex_errors
from pcslam.report.html import format_value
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

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.imgs.append(dict(attrs))
        elif tag == "script":
            self.scripts += 1
        elif tag == "details":
            self.details += 1

    def handle_data(self, data):
        self.text.append(data)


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
        for f in figs.values():
            plt.close(f)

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
        assert {"topdown", "scan_weight", "occupancy", "mesh_error"} <= set(figs)
        assert not {"position_error", "error_bands", "nees"} & set(figs)
    finally:
        for f in figs.values():
            plt.close(f)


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
    assert page.scripts == 0 and page.details == 1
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
    assert "ate.deep.value" not in shown and "deep.value" in shown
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
