"""The run report: one self-contained ``report.html`` — the headline table, a live 3D
view, the figures, then every metric and the configuration collapsed — and the figures
beside it (PNGs, and the 3D view as Plotly JSON).

Nothing is fetched from elsewhere when the page is opened: the PNGs are base64 data URIs,
the style sheet is inline and so is plotly.js (once, only on a page with a live view).
Every string that comes from the run (title, metric names and values, the configuration)
is HTML-escaped, and the views' JSON sits in data elements that no ``<`` can close.
"""

from __future__ import annotations

import base64
import html
import io
import math
import re
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pcslam.io.atomic import atomic_path, write_text
from pcslam.report.figures import FIGURE_TITLES, PNG_METADATA, close_figures

#: Figures by name, or a builder called with no arguments that returns them.
FigureSource = Mapping[str, Any] | Callable[[], Mapping[str, Any]]

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1100px;
  color: #222; padding: 0 1em; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; } .sub { color: #555; margin-top: 0; }
h2 { font-size: 1.3em; border-bottom: 1px solid #ccc; margin-top: 1.6em; }
h3 { font-size: 1.05em; margin: 1em 0 0.3em; }
nav { margin: 0.8em 0; line-height: 1.8; } nav a { margin-right: 1em; white-space: nowrap; }
table { border-collapse: collapse; }
table.headline { margin: 0.5em 2em 1em 0; display: inline-table; vertical-align: top; }
table.headline th, table.headline td { border-bottom: 1px solid #e4e4e4; padding: 3px 12px; }
table.headline thead th { border-bottom: 2px solid #999; text-align: right; }
table.headline thead th:first-child, table.headline tbody th { text-align: left; }
table.headline tbody th { font-weight: normal; }
table.headline td { text-align: right; font-family: ui-monospace, monospace; }
table.metrics { margin: 0.2em 0 0.6em; font-size: 0.92em; }
table.metrics th, table.metrics td { border: 1px solid #ddd; padding: 2px 8px;
  vertical-align: top; }
table.metrics th { text-align: left; font-weight: normal; background: #fafafa; }
table.metrics thead th { font-weight: bold; background: #f0f0f0; }
table.metrics td.v { text-align: right; font-family: ui-monospace, monospace; }
table.metrics td.s { font-family: ui-monospace, monospace; }
table.metrics tr.group th { font-weight: bold; background: #f0f0f0; }
table.metrics table.metrics { margin: 0; }
figure { margin: 1.5em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-weight: bold; margin-bottom: 0.3em; }
figcaption .hint { font-weight: normal; color: #666; font-size: 0.9em; }
div.plotly-view { width: 100%; height: 640px; border: 1px solid #eee; }
details { margin: 0.5em 0; } summary { cursor: pointer; color: #236; }
pre { background: #f6f6f6; padding: 0.8em; overflow-x: auto; font-size: 0.85em; }
"""

_SAFE_NAME = re.compile(r"[^A-Za-z0-9_.-]+")
#: Record lists longer than this are shown collapsed.
_LONG_RECORDS = 10
#: Share of keys two sibling sections must have in common to be shown side by side.
_SIDE_BY_SIDE = 0.5


def format_value(value: Any) -> str:
    """The text a metric value shows in the table (before escaping).

    Floats with 6 significant digits, NaN / None as ``n/a``, sequences comma-separated
    (long ones shortened to their length and first values).
    """
    if value is None:
        return "n/a"
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        v = float(value)
        return f"{v:.6g}" if math.isfinite(v) else ("n/a" if math.isnan(v) else str(v))
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, list | tuple):
        if len(value) > 12:
            head = ", ".join(format_value(v) for v in value[:6])
            return f"[{len(value)} values: {head}, …]"
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    return str(value)


# ---------------------------------------------------------------------- the headline


def _evaluation_of(metrics: Mapping[str, Any]) -> tuple[Mapping[str, Any] | None, str]:
    """The trajectory evaluation the headline shows, and where it comes from: the latest
    ``pcslam evaluate`` (``evaluation``) before the run's own (``trajectory``)."""
    if "slam" in metrics and "reference" in metrics:
        return metrics, ""
    for key, origin in (("evaluation", "the latest pcslam evaluate"), ("trajectory", "")):
        ev = metrics.get(key)
        if isinstance(ev, Mapping) and isinstance(ev.get("slam"), Mapping):
            return ev, origin
    return None, ""


def _fixed(value: Any, digits: int) -> str:
    """A headline number as ``pcslam evaluate`` prints it."""
    if value is None:
        return "–"
    if isinstance(value, float) and not math.isfinite(value):
        return "n/a"
    return f"{value:.{digits}f}" if isinstance(value, float) else str(value)


def _headline_table(columns: list[str], rows: list[tuple[str, list, int]], what: str) -> str:
    esc = html.escape
    head = "".join(f"<th>{esc(c)}</th>" for c in [what, *columns])
    body = "".join(
        f"<tr><th>{esc(label)}</th>"
        + "".join(f"<td>{esc(_fixed(v, digits))}</td>" for v in values)
        + "</tr>\n"
        for label, values, digits in rows
    )
    return (
        f'<table class="headline"><thead><tr>{head}</tr></thead>\n<tbody>{body}</tbody></table>\n'
    )


def _scaled(value: Any, factor: float) -> float | None:
    return float(value) * factor if isinstance(value, int | float) else None


def reconstruction_rows(metrics: Mapping[str, Any]) -> tuple[list[str], list[tuple]]:
    """The headline of the reconstruction: the cloud's and the mesh's distances to the
    world (cm) and the shares within each threshold (%), and the mesh's size."""
    cols: dict[str, Mapping[str, Any]] = {}
    cloud = metrics.get("cloud")
    if isinstance(cloud, Mapping):
        used = cloud.get(str(cloud.get("used")))
        cols["cloud"] = used if isinstance(used, Mapping) else cloud
    if isinstance(metrics.get("mesh"), Mapping):
        cols["mesh"] = metrics["mesh"]
    keys = [k for c in cols.values() for k in c]
    taus = sorted(
        {k.split("@", 1)[1] for k in keys if k.startswith("fscore@")},
        key=lambda t: float(re.sub(r"[^0-9.]", "", t) or 0),
    )
    specs = [
        ("accuracy mean (cm)", "accuracy_mean_m", 100.0, 2),
        ("accuracy median (cm)", "accuracy_median_m", 100.0, 2),
        ("completeness mean (cm)", "completeness_mean_m", 100.0, 2),
    ]
    for t in taus:
        specs += [(f"completeness within {t} (%)", f"completeness@{t}", 100.0, 1)]
        specs += [(f"F-score at {t} (%)", f"fscore@{t}", 100.0, 1)]
    specs += [("vertices", "vertices", 1, 0), ("triangles", "triangles", 1, 0)]
    rows = []
    for label, key, factor, digits in specs:
        values = [c.get(key) for c in cols.values()]
        if any(v is not None for v in values):
            shown = [v if factor == 1 else _scaled(v, factor) for v in values]
            rows.append((label, shown, digits))
    return list(cols), rows


def headline_html(metrics: Mapping[str, Any]) -> str:
    """The headline: what ``pcslam evaluate`` prints (the same rows, from
    :func:`pcslam.evaluation.report.headline_table`), and the reconstruction's scores."""
    from pcslam.evaluation.report import headline_table

    esc = html.escape
    parts = []
    ev, origin = _evaluation_of(metrics)
    if ev is not None:
        ref = ev.get("reference") or {}
        path = ref.get("path_length_m")
        length = f", path {path:.1f} m" if isinstance(path, int | float) else ""
        by = f" (by {origin})" if origin else ""
        parts.append(
            f'<p class="sub">Trajectory scored{esc(by)} against '
            f"{esc(str(ref.get('source', '?')))}: "
            f"{esc(str(ref.get('matched', '?')))} of {esc(str(ref.get('poses', '?')))} "
            f"poses matched{esc(length)}.</p>\n"
        )
        parts.append(_headline_table(*headline_table(dict(ev)), "trajectory"))
    else:
        parts.append('<p class="sub">No ground truth: the trajectory is not scored.</p>\n')
    columns, rows = reconstruction_rows(metrics)
    if rows:
        parts.append(_headline_table(columns, rows, "reconstruction"))
    return "".join(parts)


# ---------------------------------------------------------------------- all the metrics


def _is_records(value: Any) -> bool:
    return (
        isinstance(value, list | tuple)
        and len(value) > 0
        and all(isinstance(v, Mapping) for v in value)
    )


def _records_html(records: list[Mapping[str, Any]]) -> str:
    """A list of records (e.g. the landmarks' rows) as one table, a column per field."""
    esc = html.escape
    cols = list(dict.fromkeys(k for r in records for k in r))
    head = "".join(f"<th>{esc(str(c))}</th>" for c in cols)
    body = "".join("<tr>" + "".join(_cell(r.get(c, "")) for c in cols) + "</tr>\n" for r in records)
    table = f'<table class="metrics"><thead><tr>{head}</tr></thead>\n{body}</table>\n'
    if len(records) > _LONG_RECORDS:
        return f"<details><summary>{len(records)} rows</summary>{table}</details>"
    return table


def _cell(value: Any) -> str:
    if isinstance(value, Mapping):
        return f"<td>{_dict_html(value)}</td>"
    if _is_records(value):
        return f"<td>{_records_html(list(value))}</td>"
    kind = "s" if isinstance(value, str) else "v"  # numbers align right, words left
    return f'<td class="{kind}">{html.escape(format_value(value))}</td>'


def _alike(a: Mapping, b: Mapping) -> bool:
    ka, kb = set(a), set(b)
    return bool(ka | kb) and len(ka & kb) / len(ka | kb) >= _SIDE_BY_SIDE


def _side_by_side_rows(names: list[str], dicts: list[Mapping], depth: int) -> str:
    """Rows of sections with the same keys, one column each; a nested key is a group
    heading with its own rows under it."""
    esc = html.escape
    rows = []
    pad = f' style="padding-left: {0.5 + 1.2 * depth:.1f}em"' if depth else ""
    for key in dict.fromkeys(k for d in dicts for k in d):
        values = [d.get(key) for d in dicts]
        if any(isinstance(v, Mapping) for v in values):
            rows.append(
                f'<tr class="group"><th colspan="{len(dicts) + 1}"{pad}>{esc(key)}</th></tr>'
            )
            subs = [v if isinstance(v, Mapping) else {} for v in values]
            rows.append(_side_by_side_rows(names, subs, depth + 1))
        else:
            cells = "".join("<td></td>" if key not in d else _cell(d[key]) for d in dicts)
            rows.append(f"<tr><th{pad}>{esc(str(key))}</th>{cells}</tr>")
    return "\n".join(rows)


def _side_by_side(group: list[tuple[str, Mapping]]) -> str:
    esc = html.escape
    names = [n for n, _ in group]
    head = "<th></th>" + "".join(f"<th>{esc(n)}</th>" for n in names)
    body = _side_by_side_rows(names, [d for _, d in group], 0)
    return f'<table class="metrics"><thead><tr>{head}</tr></thead>\n{body}\n</table>\n'


def _dict_html(d: Mapping[str, Any]) -> str:
    """A section as a table of name and value, nested sections as tables in the value
    cell; sibling sections with the same keys (the estimates of a run, its two clouds)
    side by side in one table, a column each."""
    esc = html.escape
    sections = [(str(k), v) for k, v in d.items() if isinstance(v, Mapping)]
    groups: list[list[tuple[str, Mapping]]] = []
    for name, sub in sections:
        for g in groups:
            if _alike(g[0][1], sub):
                g.append((name, sub))
                break
        else:
            groups.append([(name, sub)])
    first = {g[0][0]: g for g in groups}
    rows = []
    for key, value in d.items():
        key = str(key)
        if not isinstance(value, Mapping):
            rows.append(f"<tr><th>{esc(key)}</th>{_cell(value)}</tr>")
        elif key in first and len(first[key]) > 1:
            label = " · ".join(n for n, _ in first[key])
            rows.append(f"<tr><th>{esc(label)}</th><td>{_side_by_side(first[key])}</td></tr>")
        elif key in first:
            rows.append(
                f"<tr><th>{esc(key)}</th><td>{_dict_html(value) if value else '(empty)'}</td></tr>"
            )
    return '<table class="metrics">\n' + "\n".join(rows) + "\n</table>\n"


def metrics_html(metrics: Mapping[str, Any]) -> str:
    """Every metric, as nested HTML tables: the top-level values in one table, each
    top-level section under its own heading (see :func:`_dict_html`)."""
    esc = html.escape
    scalars = {str(k): v for k, v in metrics.items() if not isinstance(v, Mapping)}
    parts = [_dict_html(scalars)] if scalars else []
    for name, sub in metrics.items():
        if isinstance(sub, Mapping):
            parts.append(f"<h3>{esc(str(name))}</h3>\n")
            parts.append(_dict_html(sub) if sub else "<p>(empty)</p>\n")
    return "".join(parts) or "<p>No metrics.</p>\n"


def figure_png(fig, dpi: int = 120) -> bytes:
    """A figure rendered as PNG bytes (no software metadata: same figure, same bytes)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata=PNG_METADATA)
    return buf.getvalue()


def is_plotly(fig: Any) -> bool:
    """Whether ``fig`` is a Plotly figure (shown live on the page, kept as JSON)."""
    return type(fig).__module__.startswith("plotly.") and hasattr(fig, "to_json")


# ---------------------------------------------------------------------- the page

_VIEW_HINT = (
    "drag to turn, right-drag to pan, scroll to zoom; click a legend entry to show or hide it"
)

#: Draws every view from its JSON (kept beside it as data, never as code).
_VIEW_SCRIPT = """
document.querySelectorAll("div.plotly-view").forEach(function (el) {
  var spec = JSON.parse(document.getElementById(el.id + "-data").textContent);
  Plotly.newPlot(el, spec.data, spec.layout,
    {responsive: true, displaylogo: false, scrollZoom: true});
});
"""


def _script_json(text: str) -> str:
    """JSON text safe inside a ``<script>`` element: no ``<`` can close it (JSON reads
    ``\\u003c`` back as ``<``)."""
    return text.replace("<", "\\u003c")


def _views_html(views: Mapping[str, str], caps: Mapping[str, str]) -> str:
    esc = html.escape
    parts = []
    for name, spec in views.items():
        parts.append(
            f'<figure id="fig-{esc(name)}"><figcaption>{esc(caps.get(name, name))} '
            f'<span class="hint">({esc(_VIEW_HINT)})</span></figcaption>\n'
            f'<div class="plotly-view" id="view-{esc(name)}"></div>\n'
            f'<script type="application/json" id="view-{esc(name)}-data">'
            f"{_script_json(spec)}</script></figure>\n"
        )
    return "".join(parts)


def _plotly_js() -> str:
    """plotly.js itself, inline once: the page works offline, from the one file."""
    from plotly.offline import get_plotlyjs

    return f"<script>{get_plotlyjs()}</script>\n<script>{_VIEW_SCRIPT}</script>\n"


def render_html(
    *,
    title: str,
    metrics: Mapping[str, Any],
    images: Mapping[str, bytes],
    config_text: str | None = None,
    captions: Mapping[str, str] | None = None,
    views: Mapping[str, str] | None = None,
) -> str:
    """The report page as a string: the headline, the live views, the figures, then
    every metric and the configuration collapsed.

    Parameters
    ----------
    title : str
    metrics : nested dict of metric name -> value (numbers, strings, lists, dicts).
    images : figure name -> PNG bytes, in the order to show them.
    config_text : str or None — the run's configuration (YAML), shown collapsed.
    captions : figure name -> caption; default :data:`FIGURE_TITLES` or the name.
    views : figure name -> a Plotly figure's JSON (``fig.to_json()``), drawn live with
        plotly.js embedded in the page (only when there are views: a page without them
        carries no script).
    """
    import pcslam

    esc = html.escape
    caps = {**FIGURE_TITLES, **(captions or {})}
    views = views or {}
    figs = []
    for name, png in images.items():
        data = base64.b64encode(png).decode("ascii")
        figs.append(
            f'<figure id="fig-{esc(name)}"><figcaption>{esc(caps.get(name, name))}</figcaption>'
            f'<img alt="{esc(name)}" src="data:image/png;base64,{data}"></figure>\n'
        )
    links = [("headline", "Headline")]
    links += [(f"fig-{n}", caps.get(n, n)) for n in [*views, *images]]
    links += [("metrics", "All metrics")]
    if config_text is not None:
        links += [("config", "Configuration")]
    nav = " ".join(f'<a href="#{esc(a)}">{esc(t)}</a>' for a, t in links)
    config = (
        '<h2 id="config">Configuration</h2>\n<details><summary>config.yaml</summary>'
        f"<pre>{esc(config_text)}</pre></details>\n"
        if config_text is not None
        else ""
    )
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{esc(title)}</title>\n<style>{_STYLE}</style>\n</head>\n<body>\n"
        f'<h1>{esc(title)}</h1>\n<p class="sub">pcslam {esc(pcslam.__version__)}</p>\n'
        f"<nav>{nav}</nav>\n"
        f'<h2 id="headline">Headline</h2>\n{headline_html(metrics)}'
        f"{'<h2>3D view</h2>' + chr(10) + _views_html(views, caps) if views else ''}"
        f"{'<h2>Figures</h2>' + chr(10) + ''.join(figs) if figs else ''}"
        '<h2 id="metrics">All metrics</h2>\n'
        "<details><summary>every figure of the run, by section</summary>\n"
        f"{metrics_html(metrics)}</details>\n"
        f"{config}{_plotly_js() if views else ''}</body>\n</html>\n"
    )


def read_report_figures(
    folder: str | Path, names: list[str]
) -> tuple[dict[str, bytes], dict[str, str]]:
    """The figures :func:`write_report` left in ``folder/figures``, by name in the given
    order: PNGs as images and Plotly JSON as views (for drawing the page again). A name
    with neither file is left out.

    Raises :class:`pcslam.PcslamError` naming a view whose JSON is damaged.
    """
    import json

    from pcslam import PcslamError

    fig_dir = Path(folder) / "figures"
    images: dict[str, bytes] = {}
    views: dict[str, str] = {}
    for name in names:
        png, spec = fig_dir / f"{name}.png", fig_dir / f"{name}.json"
        if png.is_file():
            images[name] = png.read_bytes()
        elif spec.is_file():
            text = spec.read_text(encoding="utf-8")
            try:
                if not isinstance(json.loads(text), dict):
                    raise ValueError("not a JSON object")
            except ValueError as exc:
                raise PcslamError(
                    f"{spec}: not a Plotly figure's JSON ({exc}); the run folder is "
                    "damaged: remove the file (the page is drawn without that view) or run "
                    "again."
                ) from None
            views[name] = text
    return images, views


def write_report(
    out_dir: str | Path,
    *,
    title: str,
    metrics: Mapping[str, Any],
    figures: FigureSource,
    config_text: str | None = None,
    captions: Mapping[str, str] | None = None,
    dpi: int = 120,
) -> Path:
    """Write ``out_dir/figures/NAME.png`` for every matplotlib figure,
    ``out_dir/figures/NAME.json`` for every Plotly figure, and ``out_dir/report.html``.

    All figures are rendered before anything is written, so a figure that fails leaves
    no report (and no new files); each file is written under a temporary name and
    renamed. The matplotlib figures are closed afterwards, whatever happens.

    Parameters
    ----------
    out_dir : the run folder.
    title : str — the page's title.
    metrics : nested dict — the headline (:func:`headline_html`) and every metric
        (:func:`metrics_html`).
    figures : mapping name -> matplotlib or Plotly Figure, or a callable returning one
        (e.g. ``lambda: build_figures(slam, world=world)``). Names become file names
        (characters other than letters, digits, ``_ . -`` are replaced by ``_``).
    config_text : str or None — the configuration, shown in a collapsed section.
    captions : name -> caption overrides.
    dpi : int — resolution of the PNGs.

    Returns
    -------
    Path of ``report.html``.
    """
    out_dir = Path(out_dir)
    figs: Mapping[str, Any] = {}
    images: dict[str, bytes] = {}
    views: dict[str, str] = {}
    try:
        figs = figures() if callable(figures) else figures
        for name, fig in figs.items():
            safe = _SAFE_NAME.sub("_", str(name)).strip(".") or "figure"
            if safe in images or safe in views:
                raise ValueError(f"two figures are both named {safe!r} once made file-safe")
            if is_plotly(fig):
                views[safe] = fig.to_json()
            else:
                images[safe] = figure_png(fig, dpi)
    finally:
        close_figures(figs)
    page = render_html(
        title=title,
        metrics=metrics,
        images=images,
        views=views,
        config_text=config_text,
        captions={_SAFE_NAME.sub("_", str(k)): v for k, v in (captions or {}).items()},
    )
    fig_dir = out_dir / "figures"
    for name, png in images.items():
        with atomic_path(fig_dir / f"{name}.png") as tmp:
            tmp.write_bytes(png)
    for name, spec in views.items():
        write_text(fig_dir / f"{name}.json", spec)
    return write_text(out_dir / "report.html", page)
