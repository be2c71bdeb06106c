"""The model's value for every row of an experiment log, and the paper's error measures."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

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


@dataclass(frozen=True)
class ErrorFigure:
    """A mean error and the rows behind it.

    ``value`` is the mean (SI; NaN without a row), ``rows`` the rows it is the mean over and
    ``left_out`` the rows that measured the quantity but where the model could not compute it
    (no solution), so they are not in the mean.
    """

    value: float
    rows: int
    left_out: int

    @classmethod
    def of(cls, errors: Sequence[float]) -> ErrorFigure:
        """From one error per eligible row, NaN where the model could not compute it."""
        e = np.asarray(errors, dtype=float)
        ok = np.isfinite(e)
        return cls(float(np.mean(e[ok])) if ok.any() else math.nan, int(ok.sum()), int(e.size - ok.sum()))

    def public(self, key: str, factor: float = 1.0) -> dict[str, float | int]:
        """JSON keys: ``key`` (the value × ``factor``, e.g. ``"tip_error_mm"``) and, with the unit
        suffix of ``key`` dropped, ``<name>_rows`` and ``<name>_left_out``."""
        name = key.rsplit("_", 1)[0]
        return {key: self.value * factor, f"{name}_rows": self.rows, f"{name}_left_out": self.left_out}

    def text(self, factor: float, spec: str, unit: str) -> str:
        """``"66.6 mm over 42 rows, 1 left out"`` (the value × ``factor`` formatted with ``spec``)."""
        v = format(self.value * factor, spec) + f" {unit}" if math.isfinite(self.value) else "–"
        out = "none left out" if self.left_out == 0 else f"{self.left_out} left out"
        return f"{v} over {self.rows} row{'s' if self.rows != 1 else ''}, {out}"


def tip_error_figure(preds: Sequence[RowPrediction]) -> ErrorFigure:
    """:func:`tip_error` with its rows: free rows with a measured tip; left out: no solution there."""
    return ErrorFigure.of(tip_distances(preds))


def tip_error(preds: Sequence[RowPrediction]) -> float:
    """The paper's measure (docs/cli.md): mean tip distance over free rows with a measured tip [m].

    Rows the model cannot compute are left out (:func:`tip_error_figure` counts them).
    """
    return tip_error_figure(preds).value


def force_error_figure(preds: Sequence[RowPrediction]) -> ErrorFigure:
    """:func:`force_error` with its rows: contact rows with a measured force; left out: rows the
    model could not compute for a reason other than the tip not reaching the plane."""
    errs = [abs((p.result.force if p.ok and p.result.force is not None else 0.0) - p.row.force)
            if p.ok or p.no_solution else math.nan
            for p in preds if p.row.test == "contact" and p.row.force is not None]
    return ErrorFigure.of(errs)


def force_error(preds: Sequence[RowPrediction]) -> float:
    """Mean |model − measured| contact force over contact rows with a measured force [N].

    A row whose model tip does not reach the plane counts with a model force of 0; a row the
    model could not compute for another reason is left out (:func:`force_error_figure` counts them).
    """
    return force_error_figure(preds).value


def angle_error_figure(preds: Sequence[RowPrediction]) -> ErrorFigure:
    """:func:`angle_error` with its rows: contact rows with a measured angle; left out: rows where
    the model has no contact angle (no solution, or the tip off the plane)."""
    errs = [abs(p.result.contact_angle - p.row.contact_angle)
            if p.ok and p.result.contact_angle is not None else math.nan
            for p in preds if p.row.test == "contact" and p.row.contact_angle is not None]
    return ErrorFigure.of(errs)


def angle_error(preds: Sequence[RowPrediction]) -> float:
    """Mean |model − measured| contact angle over contact rows that have both [rad].

    :func:`angle_error_figure` counts the rows left out.
    """
    return angle_error_figure(preds).value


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
