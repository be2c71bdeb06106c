"""Building a recording's sets, and the commands' recordings (the layout of :mod:`.types`).

The commands build recordings with :func:`log_predictions` (a log's measurements and each
model's predictions, sweep by sweep) and :func:`log_equilibria` (solved states, e.g. one
``solve``); both end in :func:`~.writer.write_recording` of :class:`CurveSet` s and
:class:`MeasuredSet` s, which :func:`curves_from_equilibria` and :func:`measured_from_rows`
build. Measured and model values go by the same names (``tip_x_mm``, ``tip_angle_deg``,
``force_n``, ...), so that each plot holds both.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .types import CurveSet, MeasuredSet, RunSummary
from .writer import write_recording

if TYPE_CHECKING:
    from ...model.equilibrium import Condition, Equilibrium


# ---------------------------------------------------------------- building sets


def sweep_conditions(cond: Condition, test: str | None = None) -> dict[str, Any]:
    """A sweep's conditions in the log's units (keys :data:`SWEEP_KEYS`) from a ``Condition``."""
    return {
        "test": test if test is not None else ("contact" if cond.contact_dy is not None else "free"),
        "load_n": cond.load,
        "load_dir_deg": math.degrees(cond.load_dir),
        "gravity_dir_deg": None if cond.gravity_dir is None else math.degrees(cond.gravity_dir),
        "contact_dy_mm": None if cond.contact_dy is None else cond.contact_dy * 1e3,
    }


def curves_from_equilibria(
    model: str,
    sweep: str,
    states: Sequence[Equilibrium | BaseException | None],
    *,
    rows: Sequence[int] | None = None,
    pressure_pa: Sequence[float] | None = None,
    scalars: Mapping[str, Sequence[float]] | None = None,
) -> CurveSet:
    """A :class:`CurveSet` from solved states along a sweep.

    Parameters
    ----------
    model, sweep : names
    states : one ``Equilibrium`` per row; ``None`` or an exception where a row has no solution
    rows : row indices (default 0, 1, ...)
    pressure_pa : each row's pressure [Pa]; needed only where a state is missing (by default
        a state's ``condition.pressure``)
    scalars : further scalars per row (e.g. ``tip_error_mm``), merged over the derived ones

    The derived scalars are ``tip_x_mm``, ``tip_y_mm``, ``tip_angle_deg``, ``length_mm`` and,
    when any row is in contact, ``force_n`` and ``contact_angle_deg``.
    """
    k = len(states)
    rows_a = np.arange(k) if rows is None else np.asarray(rows)
    given = None if pressure_pa is None else np.asarray(pressure_pa, dtype=float)
    if given is not None and given.shape != (k,):
        raise ValueError(f"pressure_pa must have one value per state ({k}), got shape {given.shape}")
    nan = math.nan
    pressure, shapes, tips = [], [], []
    derived: dict[str, list[float]] = {n: [] for n in ("tip_x_mm", "tip_y_mm", "tip_angle_deg", "length_mm", "force_n", "contact_angle_deg")}
    for i, eq in enumerate(states):
        ok = eq is not None and not isinstance(eq, BaseException)
        if given is not None:
            pressure.append(float(given[i]))
        elif ok:
            pressure.append(float(eq.condition.pressure))
        else:
            raise ValueError(f"state {i} has no solution: give pressure_pa for every row")
        if not ok:
            shapes.append(np.zeros((0, 2)))
            tips.append((nan, nan))
            for v in derived.values():
                v.append(nan)
            continue
        shapes.append(np.column_stack([np.asarray(eq.x, dtype=float), np.asarray(eq.y, dtype=float)]))
        tips.append((eq.tip_x, eq.tip_y))
        derived["tip_x_mm"].append(eq.tip_x * 1e3)
        derived["tip_y_mm"].append(eq.tip_y * 1e3)
        derived["tip_angle_deg"].append(math.degrees(eq.tip_angle))
        derived["length_mm"].append(eq.length * 1e3)
        derived["force_n"].append(nan if eq.force is None else float(eq.force))
        derived["contact_angle_deg"].append(nan if eq.contact_angle is None else math.degrees(eq.contact_angle))
    out = {n: np.asarray(v) for n, v in derived.items()}
    if not np.any(np.isfinite(out["force_n"])):
        del out["force_n"], out["contact_angle_deg"]
    for n, v in (scalars or {}).items():
        out[n] = np.asarray(v, dtype=float)
    return CurveSet(model, sweep, rows_a, np.asarray(pressure), shapes, np.asarray(tips, dtype=float).reshape(k, 2), out)


def measured_from_rows(sweep: str, rows: Sequence[Any]) -> MeasuredSet:
    """A :class:`MeasuredSet` from log rows (objects with the fields of ``logs.LogRow``, SI).

    Scalars, under the models' names: ``tip_x_mm``, ``tip_y_mm``, ``tip_angle_deg`` (the log's
    ``bend_angle_deg``), ``length_mm``, ``force_n``, ``contact_angle_deg``, where any row
    measured them (``pressure_kpa`` is added on writing).
    """

    def col(name: str, scale: Callable[[float], float]) -> np.ndarray:
        return np.array([math.nan if getattr(r, name) is None else scale(getattr(r, name)) for r in rows], dtype=float)

    mm = lambda v: v * 1e3  # noqa: E731
    scalars = {
        "tip_x_mm": col("tip_x", mm),
        "tip_y_mm": col("tip_y", mm),
        "tip_angle_deg": col("bend_angle", math.degrees),
        "length_mm": col("length", mm),
        "force_n": col("force", float),
        "contact_angle_deg": col("contact_angle", math.degrees),
    }
    tips = np.column_stack([col("tip_x", float), col("tip_y", float)]) if rows else np.zeros((0, 2))
    return MeasuredSet(
        sweep,
        np.array([r.index for r in rows], dtype=np.int64),
        np.array([r.pressure for r in rows], dtype=float),
        tips,
        {n: v for n, v in scalars.items() if np.any(np.isfinite(v))},
    )


# ---------------------------------------------------------------- the commands' recordings


def actuator_properties(act: Any) -> dict[str, float]:
    """An actuator's parameters as run properties, in the actuator file's units."""
    out: dict[str, float] = {}
    for attr, key, scale in (("l0", "l0_mm", 1e3), ("e0", "e0_mm", 1e3), ("a_in", "a_in_mm2", 1e6),
                             ("density", "density_kg_m3", 1.0), ("ei", "ei_nm2", 1.0), ("ea", "ea_n", 1.0)):
        v = getattr(act, attr, None)
        if isinstance(v, (int, float)) and math.isfinite(v):
            out[key] = float(v) * scale
    return out


def log_equilibria(
    path: str | os.PathLike[str],
    run: str,
    states: Mapping[str, Sequence[Equilibrium | BaseException | None]],
    *,
    sweep: str = "steps",
    act: Any = None,
    properties: Mapping[str, str | float | int | bool] | None = None,
    summary: RunSummary | None = None,
) -> Path:
    """Record solved states, model → states in order (row = step index), e.g. one ``solve``.

    Every model's states form one sweep named ``sweep``; a state that is ``None`` or an
    exception (no solution) is left out, its row stays empty. A contact plane of the states'
    conditions is logged as ``contact_plane/dy<Δy>mm``. ``summary`` goes into the summary
    text. Returns the path written.
    """
    curves, planes = [], {}
    first = None
    for model, seq in states.items():
        rows = [i for i, e in enumerate(seq) if e is not None and not isinstance(e, BaseException)]
        ok = [seq[i] for i in rows]
        curves.append(curves_from_equilibria(model, sweep, ok, rows=rows))
        for e in ok:
            first = first or e.condition
            if e.condition.contact_dy is not None:
                planes[f"dy{e.condition.contact_dy * 1e3:g}mm"] = e.condition.contact_dy
    props = {"command": run, **(actuator_properties(act) if act is not None else {}), **dict(properties or {})}
    sweeps = {sweep: sweep_conditions(first)} if first is not None else {}
    return write_recording(path, run, curves, (), planes, sweeps=sweeps, properties=props, timeline="row",
                           summary=summary)


def log_predictions(
    path: str | os.PathLike[str],
    run: str,
    log: Any,
    predictions: Mapping[str, Sequence[Any]],
    act: Any = None,
    *,
    properties: Mapping[str, str | float | int | bool] | None = None,
    summary: RunSummary | None = None,
) -> Path:
    """Record a log's measurements and each model's predictions, sweep by sweep.

    Parameters
    ----------
    log : an ``ExperimentLog`` (its ``sweeps()``; rows with the fields of ``LogRow``)
    predictions : model → one prediction per log row (objects with ``row`` and ``result``, an
        ``Equilibrium`` or ``None``, as ``predict.RowPrediction``), any order
    act : the actuator, recorded as run properties
    summary : the command, its arguments and figures, for the summary text

    Per row the models also get ``tip_error_mm`` (distance to the measured tip, free rows)
    and ``force_error_n`` (|model − measured| force, contact rows), the errors of
    ``experiments.predict`` (``tip_error``, ``force_error``) of that row alone; a row without a
    result counts as a tip off the plane (0 N). Contact sweeps log their plane. Returns the
    path written.
    """
    # predict brings in the solvers (CasADi), which reading a recording does not need
    from ...experiments.predict import RowPrediction, force_error, tip_error

    curves: list[CurveSet] = []
    measured: list[MeasuredSet] = []
    planes: dict[str, float] = {}
    sweeps: dict[str, dict[str, Any]] = {}
    by_model = {m: {p.row.index: p for p in preds} for m, preds in predictions.items()}
    for sw in log.sweeps():
        rows = list(sw.rows)
        name = getattr(sw, "label", None) or f"sweep{len(sweeps)}"
        sweeps[name] = sweep_conditions(rows[0].condition(), test=rows[0].test)
        if rows[0].contact_dy is not None:
            planes[name] = rows[0].contact_dy
        m = measured_from_rows(name, rows)
        if np.any(np.isfinite(m.tips)) or m.scalars:
            measured.append(m)
        for model, preds in by_model.items():
            results = [getattr(preds.get(r.index), "result", None) for r in rows]
            # the mean over one row is that row's error (NaN where the row has none)
            one = [RowPrediction(r, e, no_solution=e is None) for r, e in zip(rows, results)]
            tip_err = [tip_error([p]) * 1e3 for p in one]
            force_err = [force_error([p]) for p in one]
            extra = {n: np.array(v) for n, v in (("tip_error_mm", tip_err), ("force_error_n", force_err))
                     if np.any(np.isfinite(v))}
            curves.append(curves_from_equilibria(model, name, results, rows=[r.index for r in rows],
                                                 pressure_pa=[r.pressure for r in rows], scalars=extra))
    props = {"command": run, "log": str(getattr(log, "path", "")),
             **(actuator_properties(act) if act is not None else {}), **dict(properties or {})}
    return write_recording(path, run, curves, measured, planes, sweeps=sweeps, properties=props, summary=summary)
