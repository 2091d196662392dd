"""The landmark map as a CSV table a spreadsheet opens directly.

One row per landmark, one column per quantity, units in the column names. Wall lines in
Hessian normal form fill ``rho_m``, ``alpha_deg`` (the normal's direction) and their
standard deviations; points (pillars) fill ``x_m``, ``y_m`` and theirs. ``correlation``
is the correlation coefficient of the two parameters (from the 2x2 covariance). Cells
that do not apply to a row are empty. Numbers are written in full precision.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from pcslam.io.atomic import write_text
from pcslam.io.cloud import ExportError

COLUMNS = (
    "id",
    "type",
    "times_seen",
    "rho_m",
    "alpha_deg",
    "sigma_rho_m",
    "sigma_alpha_deg",
    "x_m",
    "y_m",
    "sigma_x_m",
    "sigma_y_m",
    "correlation",
)


def _num(v: float) -> str:
    return repr(float(v))


def landmark_rows(landmarks: Iterable[dict[str, Any]]) -> list[dict[str, str]]:
    """The CSV rows (column -> text) of ``SlamResult.landmarks``.

    Parameters
    ----------
    landmarks : iterable of dict — keys ``id``, ``type`` (``"line"`` or ``"point"``),
        ``params`` (``rho``/``alpha`` or ``x``/``y``), ``covariance`` (2x2),
        ``times_seen``.

    Raises
    ------
    ExportError — a landmark misses a key or has an unknown type.
    """
    rows = []
    for lm in landmarks:
        try:
            kind, params = lm["type"], lm["params"]
            cov = np.asarray(lm["covariance"], dtype=float)
            row = {c: "" for c in COLUMNS}
            row["id"] = str(int(lm["id"]))
            row["type"] = str(kind)
            row["times_seen"] = str(int(lm.get("times_seen", 0)))
        except (KeyError, TypeError, ValueError) as exc:
            raise ExportError(
                f"landmark {lm!r} lacks id/type/params/covariance ({exc}); expected the "
                "dicts of SlamResult.landmarks."
            ) from None
        if cov.shape != (2, 2):
            raise ExportError(f"landmark {row['id']}: covariance must be 2x2, got {cov.shape}.")
        s0, s1 = math.sqrt(max(cov[0, 0], 0.0)), math.sqrt(max(cov[1, 1], 0.0))
        if kind == "line":
            row["rho_m"] = _num(params["rho"])
            row["alpha_deg"] = _num(math.degrees(params["alpha"]))
            row["sigma_rho_m"] = _num(s0)
            row["sigma_alpha_deg"] = _num(math.degrees(s1))
        elif kind == "point":
            row["x_m"] = _num(params["x"])
            row["y_m"] = _num(params["y"])
            row["sigma_x_m"] = _num(s0)
            row["sigma_y_m"] = _num(s1)
        else:
            raise ExportError(
                f"landmark {row['id']}: unknown type {kind!r}; the CSV knows 'line' and 'point'."
            )
        if s0 > 0 and s1 > 0:
            row["correlation"] = _num(cov[0, 1] / (s0 * s1))
        rows.append(row)
    return rows


def write_landmarks_csv(path: str | os.PathLike, landmarks: Iterable[dict[str, Any]]) -> Path:
    """Write the landmark map as CSV (see the module notes for the columns).

    Parameters
    ----------
    path : output ``.csv`` file.
    landmarks : ``SlamResult.landmarks``.

    Returns
    -------
    Path — ``path``, written atomically.
    """
    rows = landmark_rows(landmarks)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return write_text(path, buf.getvalue())


__all__ = ["COLUMNS", "landmark_rows", "write_landmarks_csv"]
