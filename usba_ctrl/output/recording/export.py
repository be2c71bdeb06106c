"""A recording read back as CSV: tips, forces and scalars in the experiment log's columns.

:func:`export_csv` writes the columns of docs/log-format.md after ``model,sweep,row``.
"""

from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from ...experiments.logs import HEADER as LOG_HEADER
from ..atomic import write_atomically
from .types import MEASURED, SWEEP_KEYS, CurveSet, MeasuredSet, RecordingContents

EXPORT_HEADER: tuple[str, ...] = ("model", "sweep", "row", *LOG_HEADER)
"""Columns of :func:`export_csv`: ``model,sweep,row`` then the experiment-log header (§5)."""


def export_rows(contents: RecordingContents) -> list[dict[str, Any]]:
    """The rows :func:`export_csv` writes, as mappings column → value (``None`` = empty cell).

    One row per (model, sweep, row): ordered by row, then measured first, then the models in
    recording order. The log columns (docs/log-format.md) are filled where the recording has them:
    ``pressure_kpa`` from the scalar (else the timeline), ``tip_x_mm``/``tip_y_mm`` from the
    tips, a scalar named like a column into that column (``bend_angle_deg`` from the measured
    ``tip_angle_deg``, and from a model's on free rows), and ``test``, ``load_n``, ``load_dir_deg``,
    ``gravity_dir_deg``, ``contact_dy_mm`` from the sweep's conditions (``test`` defaults to
    ``contact`` when the set has a ``contact_dy_mm`` or ``force_n`` value, else ``free``).
    Scalars with no log column (``tip_error_mm``, ...) are not exported. Rows of one model,
    without the first three columns, form a log in the format of §5.
    """
    sets: list[CurveSet | MeasuredSet] = list(contents.measured) + list(contents.curves)
    out: list[tuple[int, int, dict[str, Any]]] = []
    for order, s in enumerate(sets):
        cond = contents.sweeps.get(s.sweep, {})
        for i, r in enumerate(s.rows):
            sc = {n: (None if not math.isfinite(v[i]) else float(v[i])) for n, v in s.scalars.items()}
            row: dict[str, Any] = {c: None for c in EXPORT_HEADER}
            row.update(model=s.model, sweep=s.sweep, row=int(r))
            for c in LOG_HEADER:
                if c in sc:
                    row[c] = sc[c]
            for c in SWEEP_KEYS:
                if cond.get(c) is not None:
                    row[c] = cond[c]
            if row["test"] is None:
                row["test"] = "contact" if (row["contact_dy_mm"] is not None or row["force_n"] is not None) else "free"
            if row["pressure_kpa"] is None:
                row["pressure_kpa"] = float(s.pressure_pa[i]) / 1e3
            if np.all(np.isfinite(s.tips[i])):
                row["tip_x_mm"], row["tip_y_mm"] = _f32(s.tips[i, 0] * 1e3), _f32(s.tips[i, 1] * 1e3)
            if row["bend_angle_deg"] is None and (s.model == MEASURED or row["test"] == "free"):
                row["bend_angle_deg"] = sc.get("tip_angle_deg")
            out.append((int(r), order, row))
    out.sort(key=lambda t: (t[0], t[1]))
    return [row for _, _, row in out]


def export_csv(contents: RecordingContents, path: str | os.PathLike[str]) -> Path:
    """Write :func:`export_rows` as CSV (header :data:`EXPORT_HEADER`) atomically; returns the path."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(EXPORT_HEADER)
    for row in export_rows(contents):
        w.writerow([_cell(row[c]) for c in EXPORT_HEADER])
    text = buf.getvalue()

    def write(tmp: Path) -> None:
        tmp.write_text(text, encoding="utf-8")

    return write_atomically(Path(path), write, make_dirs=True)


def _f32(v: float) -> float:
    """A value stored as float32 (positions), with float32's shortest decimal form."""
    return float(str(np.float32(v)))


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "" if not math.isfinite(v) else repr(float(v))
    return str(v)
