"""The run report: one self-contained ``report.html`` (figures embedded, metrics table,
configuration) and the figures as PNGs beside it.

Nothing is fetched from elsewhere when the page is opened: the PNGs are base64 data URIs
and the style sheet is inline. Every string that comes from the run (title, metric names
and values, the configuration) is HTML-escaped.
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
from pcslam.report.figures import FIGURE_TITLES, PNG_METADATA

#: Figures by name, or a builder called with no arguments that returns them.
FigureSource = Mapping[str, Any] | Callable[[], Mapping[str, Any]]

_STYLE = """
body { font-family: sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.6em; } h2 { font-size: 1.3em; border-bottom: 1px solid #ccc; }
h3 { font-size: 1.05em; margin-bottom: 0.3em; }
table.metrics { border-collapse: collapse; margin-bottom: 1em; }
table.metrics td, table.metrics th { border: 1px solid #ddd; padding: 2px 8px; }
table.metrics td.v { text-align: right; font-family: monospace; }
figure { margin: 1.5em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-weight: bold; margin-bottom: 0.3em; }
pre { background: #f6f6f6; padding: 0.8em; overflow-x: auto; font-size: 0.85em; }
nav a { margin-right: 1em; }
"""

_SAFE_NAME = re.compile(r"[^A-Za-z0-9_.-]+")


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


def _flatten(metrics: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    rows: list[tuple[str, Any]] = []
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            rows.extend(_flatten(value, name + "."))
        else:
            rows.append((name, value))
    return rows


def metrics_html(metrics: Mapping[str, Any]) -> str:
    """The metrics as HTML tables: top-level values in one, each top-level section (a
    nested dict) in its own, with dotted names for deeper levels."""
    esc = html.escape
    scalars = [(str(k), v) for k, v in metrics.items() if not isinstance(v, Mapping)]
    sections = [(str(k), v) for k, v in metrics.items() if isinstance(v, Mapping)]
    parts = []

    def table(rows: list[tuple[str, Any]]) -> str:
        body = "".join(
            f'<tr><td>{esc(name)}</td><td class="v">{esc(format_value(v))}</td></tr>\n'
            for name, v in rows
        )
        return f'<table class="metrics">\n{body}</table>\n'

    if scalars:
        parts.append(table(scalars))
    for name, sub in sections:
        parts.append(f"<h3>{esc(name)}</h3>\n")
        rows = _flatten(sub)
        parts.append(table(rows) if rows else "<p>(empty)</p>\n")
    return "".join(parts) or "<p>No metrics.</p>\n"


def figure_png(fig, dpi: int = 120) -> bytes:
    """A figure rendered as PNG bytes (no software metadata: same figure, same bytes)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata=PNG_METADATA)
    return buf.getvalue()


def render_html(
    *,
    title: str,
    metrics: Mapping[str, Any],
    images: Mapping[str, bytes],
    config_text: str | None = None,
    captions: Mapping[str, str] | None = None,
) -> str:
    """The report page as a string.

    Parameters
    ----------
    title : str
    metrics : nested dict of metric name -> value (numbers, strings, lists, dicts).
    images : figure name -> PNG bytes, in the order to show them.
    config_text : str or None — the run's configuration (YAML), shown collapsed.
    captions : figure name -> caption; default :data:`FIGURE_TITLES` or the name.
    """
    import pcslam

    esc = html.escape
    caps = {**FIGURE_TITLES, **(captions or {})}
    figs = []
    for name, png in images.items():
        data = base64.b64encode(png).decode("ascii")
        cap = esc(caps.get(name, name))
        figs.append(
            f'<figure id="fig-{esc(name)}"><figcaption>{cap}</figcaption>'
            f'<img alt="{esc(name)}" src="data:image/png;base64,{data}"></figure>\n'
        )
    nav = " ".join(f'<a href="#fig-{esc(name)}">{esc(caps.get(name, name))}</a>' for name in images)
    config = (
        "<h2>Configuration</h2>\n<details><summary>config.yaml</summary>"
        f"<pre>{esc(config_text)}</pre></details>\n"
        if config_text is not None
        else ""
    )
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        f"<title>{esc(title)}</title>\n<style>{_STYLE}</style>\n</head>\n<body>\n"
        f"<h1>{esc(title)}</h1>\n"
        f"<p>pcslam {esc(pcslam.__version__)}</p>\n"
        f"<h2>Metrics</h2>\n{metrics_html(metrics)}"
        f"<h2>Figures</h2>\n<nav>{nav}</nav>\n{''.join(figs)}"
        f"{config}</body>\n</html>\n"
    )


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
    """Write ``out_dir/figures/NAME.png`` for every figure and ``out_dir/report.html``.

    All figures are rendered before anything is written, so a figure that fails leaves
    no report (and no new PNGs); each file is written under a temporary name and renamed.
    The figures are closed afterwards, whatever happens.

    Parameters
    ----------
    out_dir : the run folder.
    title : str — the page's title.
    metrics : nested dict — rendered as tables (see :func:`metrics_html`).
    figures : mapping name -> matplotlib Figure, or a callable returning one (e.g.
        ``lambda: build_figures(slam, world=world)``). Names become file names (characters
        other than letters, digits, ``_ . -`` are replaced by ``_``).
    config_text : str or None — the configuration, shown in a collapsed section.
    captions : name -> caption overrides.
    dpi : int — resolution of the PNGs.

    Returns
    -------
    Path of ``report.html``.
    """
    import matplotlib.pyplot as plt
    from matplotlib.figure import Figure

    out_dir = Path(out_dir)
    figs: Mapping[str, Any] = {}
    images: dict[str, bytes] = {}
    try:
        figs = figures() if callable(figures) else figures
        for name, fig in figs.items():
            safe = _SAFE_NAME.sub("_", str(name)).strip(".") or "figure"
            if safe in images:
                raise ValueError(f"two figures are both named {safe!r} once made file-safe")
            images[safe] = figure_png(fig, dpi)
    finally:
        for fig in figs.values():
            if isinstance(fig, Figure):
                plt.close(fig)
    page = render_html(
        title=title,
        metrics=metrics,
        images=images,
        config_text=config_text,
        captions={_SAFE_NAME.sub("_", str(k)): v for k, v in (captions or {}).items()},
    )
    fig_dir = out_dir / "figures"
    for name, png in images.items():
        with atomic_path(fig_dir / f"{name}.png") as tmp:
            tmp.write_bytes(png)
    return write_text(out_dir / "report.html", page)
