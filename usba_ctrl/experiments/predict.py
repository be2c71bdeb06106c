"""The model's value for every row of an experiment log, and the paper's error measures."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import NoSolutionError
from ..model.actuator import Actuator
from ..model.equilibrium import Equilibrium
from ..solvers.solve import solve_sweep
from .logs import ExperimentLog, LogRow


@dataclass(frozen=True)
class RowPrediction:
    """The model at one log row: its :class:`Equilibrium`, or ``None`` with a ``reason``."""

    row: LogRow
    result: Equilibrium | None
    reason: str | None = None
    no_solution: bool = False  # the state does not exist (e.g. the tip does not reach the plane)

    @property
    def ok(self) -> bool:
        """Whether the row has a solution."""
        return self.result is not None

    def summary(self) -> dict[str, object]:
        """The row as ``predict --json`` prints it: the keys of ``solve`` and ``ok``."""
        out: dict[str, object] = {"row": self.row.index, "test": self.row.test,
                                  "pressure_kpa": self.row.pressure / 1e3, "ok": self.ok}
        if self.result is not None:
            out.update(self.result.summary())
        else:
            out["reason"] = self.reason
        return out


def predict_log(act: Actuator, log: ExperimentLog, method: str = "rod") -> list[RowPrediction]:
    """Run the model at every row (sweeps followed row by row), returned in file order."""
    by_index: dict[int, RowPrediction] = {}
    for sweep in log.sweeps():
        results = solve_sweep(act, [r.condition() for r in sweep.rows], method=method)
        for row, res in zip(sweep.rows, results):
            if isinstance(res, Exception):
                by_index[row.index] = RowPrediction(row, None, " ".join(str(res).split()),
                                                    isinstance(res, NoSolutionError))
            else:
                by_index[row.index] = RowPrediction(row, res)
    return [by_index[r.index] for r in log.rows]


def tip_distances(preds: Sequence[RowPrediction]) -> np.ndarray:
    """Distance measured↔model tip [m] on every ``free`` row with a measured tip (NaN: no solution)."""
    out = []
    for p in preds:
        if p.row.test == "free" and p.row.tip_x is not None and p.row.tip_y is not None:
            out.append(math.hypot(p.result.tip_x - p.row.tip_x, p.result.tip_y - p.row.tip_y) if p.ok else math.nan)
    return np.array(out)


def tip_error(preds: Sequence[RowPrediction]) -> float:
    """The paper's measure (docs/cli.md): mean tip distance over free rows with a measured tip [m]."""
    d = tip_distances(preds)
    return float(np.nanmean(d)) if d.size and np.any(np.isfinite(d)) else math.nan


def force_error(preds: Sequence[RowPrediction]) -> float:
    """Mean |model − measured| contact force over contact rows with a measured force [N].

    A row whose model tip does not reach the plane counts with a model force of 0; a row the
    model could not compute for another reason is left out.
    """
    errs = [abs((p.result.force if p.ok and p.result.force is not None else 0.0) - p.row.force)
            for p in preds if p.row.test == "contact" and p.row.force is not None and (p.ok or p.no_solution)]
    return float(np.mean(errs)) if errs else math.nan


def angle_error(preds: Sequence[RowPrediction]) -> float:
    """Mean |model − measured| contact angle over contact rows that have both [rad]."""
    errs = [abs(p.result.contact_angle - p.row.contact_angle) for p in preds
            if p.row.test == "contact" and p.row.contact_angle is not None and p.ok and p.result.contact_angle is not None]
    return float(np.mean(errs)) if errs else math.nan


def prediction_rows(preds: Sequence[RowPrediction]) -> list[dict[str, object]]:
    """The predictions as log rows in CSV units (model values in the measured columns)."""
    rows = []
    for p in preds:
        r = p.row.public()
        for k in ("tip_x_mm", "tip_y_mm", "length_mm", "bend_angle_deg", "force_n", "contact_angle_deg"):
            r[k] = None
        if p.ok:
            e = p.result
            if p.row.test == "free":
                r.update(tip_x_mm=e.tip_x * 1e3, tip_y_mm=e.tip_y * 1e3, length_mm=e.length * 1e3,
                         bend_angle_deg=math.degrees(e.tip_angle))
            else:
                r.update(force_n=e.force, contact_angle_deg=math.degrees(e.contact_angle))
        rows.append(r)
    return rows
