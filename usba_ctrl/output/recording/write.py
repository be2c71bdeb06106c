"""Building a recording's sets and writing them (the layout of :mod:`.types`).

Every temporal row is on two sequence timelines: ``row`` (the row index in the log, or the
step index of a single solve) and ``pressure_pa`` (the pressure rounded to an integer Pa;
rerun has no float timelines). A row without a value (a model that failed, a tip not
measured, a NaN scalar) is logged as an empty batch, so the viewer shows nothing there.
Style (colours, line widths, series names, :mod:`.blueprint`) is logged statically on the same
entities. Bulk data goes through ``send_columns``.

A recording is written to a temporary file in the target's directory, checked to read back,
then moved over the target with :func:`os.replace`: a failure never leaves a half-written
recording over an existing one.

The commands build recordings with :func:`log_predictions` (a log's measurements and each
model's predictions, sweep by sweep) and :func:`log_equilibria` (solved states, e.g. one
``solve``); both end in :func:`write_recording` of :class:`CurveSet` s and
:class:`MeasuredSet` s, which :func:`curves_from_equilibria` and :func:`measured_from_rows`
build.
"""

from __future__ import annotations

import math
import os
import uuid
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..atomic import write_atomically
from .blueprint import LINE_RADIUS_UI, PLANE_COLOUR, TIP_RADIUS_UI, default_blueprint, model_colours
from .types import APPLICATION_ID, RESERVED, SWEEP_KEYS, TIMELINES, CurveSet, MeasuredSet, entity_part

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

    Scalars: ``length_mm``, ``bend_angle_deg``, ``force_n``, ``contact_angle_deg`` where any
    row measured them (``pressure_kpa`` is added on writing).
    """

    def col(name: str, scale: Callable[[float], float]) -> np.ndarray:
        return np.array([math.nan if getattr(r, name) is None else scale(getattr(r, name)) for r in rows], dtype=float)

    mm = lambda v: v * 1e3  # noqa: E731
    scalars = {
        "length_mm": col("length", mm),
        "bend_angle_deg": col("bend_angle", math.degrees),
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
) -> Path:
    """Record solved states, model → states in order (row = step index), e.g. one ``solve``.

    Every model's states form one sweep named ``sweep``; a state that is ``None`` or an
    exception (no solution) is left out, its row stays empty. A contact plane of the states'
    conditions is logged as ``contact_plane/dy<Δy>mm``. Returns the path written.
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
    return write_recording(path, run, curves, (), planes, sweeps=sweeps, properties=props, timeline="row")


def log_predictions(
    path: str | os.PathLike[str],
    run: str,
    log: Any,
    predictions: Mapping[str, Sequence[Any]],
    act: Any = None,
    *,
    properties: Mapping[str, str | float | int | bool] | None = None,
) -> Path:
    """Record a log's measurements and each model's predictions, sweep by sweep.

    Parameters
    ----------
    log : an ``ExperimentLog`` (its ``sweeps()``; rows with the fields of ``LogRow``)
    predictions : model → one prediction per log row (objects with ``row`` and ``result``, an
        ``Equilibrium`` or ``None``, as ``predict.RowPrediction``), any order
    act : the actuator, recorded as run properties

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
    return write_recording(path, run, curves, measured, planes, sweeps=sweeps, properties=props)


# ---------------------------------------------------------------- writing


def write_recording(
    path: str | os.PathLike[str],
    run: str,
    curves: Sequence[CurveSet] = (),
    measured: Sequence[MeasuredSet] = (),
    planes: Mapping[str, float] | None = None,
    *,
    sweeps: Mapping[str, Mapping[str, Any]] | None = None,
    properties: Mapping[str, str | float | int | bool] | None = None,
    timeline: str = "pressure_pa",
    plane_x: tuple[float, float] | None = None,
) -> Path:
    """Write a rerun recording of ``curves`` (and ``measured``, ``planes``) to ``path``.

    Parameters
    ----------
    path : the ``.rrd`` file; its directory is created if needed; an existing file is replaced
        only once the new recording is complete
    run : the run's name (the root entity)
    curves : the models' sets; at most one per (model, sweep)
    measured : measured sets; at most one per sweep
    planes : contact planes, name → Δy [m]
    sweeps : sweep name → its conditions in the log's units (keys :data:`SWEEP_KEYS`, see
        :func:`sweep_conditions`); logged statically and used by :func:`export_csv`
    properties : free-form run properties (command, version, stiffness, ...)
    timeline : the timeline the default blueprint opens on (``pressure_pa`` or ``row``)
    plane_x : x-extent of the plane segments [m] (default: the data's extent with a margin)

    Returns
    -------
    The path written.

    Raises
    ------
    ValueError
        For inconsistent input (nothing is written then); ``OSError`` if the file cannot be
        written (an existing file is left untouched).
    """
    import rerun as rr

    if timeline not in TIMELINES:
        raise ValueError(f"timeline must be one of {', '.join(TIMELINES)}, got {timeline!r}")
    planes = dict(planes or {})
    sweeps = {str(k): dict(v) for k, v in (sweeps or {}).items()}
    run_p = entity_part(run)
    names = _NameMap()
    sets: list[tuple[str, str, CurveSet | MeasuredSet]] = []
    seen: set[tuple[str, str]] = set()
    for s in list(curves) + list(measured):
        if not isinstance(s, (CurveSet, MeasuredSet)):
            raise ValueError(f"expected CurveSet or MeasuredSet, got {type(s).__name__}")
        model_p = entity_part(s.model)
        if isinstance(s, CurveSet) and model_p in RESERVED:
            raise ValueError(f"{s.model!r} is reserved and cannot be a model name")
        key = (model_p, names.part(s.sweep))
        if key in seen:
            raise ValueError(f"two sets for model {s.model!r} on sweep {s.sweep!r}")
        seen.add(key)
        sets.append((*key, s))
    for name, info in sweeps.items():
        unknown = set(info) - set(SWEEP_KEYS)
        if unknown:
            raise ValueError(f"unknown sweep condition {sorted(unknown)[0]!r}; expected {', '.join(SWEEP_KEYS)}")
        names.part(name)
    plane_parts = _NameMap()
    for name, dy in planes.items():
        if not isinstance(dy, (int, float)) or not math.isfinite(dy):
            raise ValueError(f"contact plane {name!r} must have a finite Δy, got {dy!r}")
        plane_parts.part(name)
    bounds = _bounds_mm(sets, planes)
    if plane_x is not None:
        x0, x1 = (plane_x[0] * 1e3, plane_x[1] * 1e3)
    else:
        pad = 0.05 * max(bounds[1] - bounds[0], 1.0)
        x0, x1 = bounds[0] - pad, bounds[1] + pad
    colours = model_colours([m for m, _, _ in sets])

    def write(tmp: Path) -> None:
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=str(uuid.uuid4()), make_default=False, make_thread_default=False)
        rec.save(str(tmp), default_blueprint=default_blueprint(run_p, sets, bounds, (x0, x1), timeline))
        try:
            rec.send_recording_name(run_p)
            if properties:
                rec.send_property("usba_ctrl", rr.AnyValues(**{str(k): v for k, v in properties.items()}))
            rec.log(f"/{run_p}", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
            for name, info in sweeps.items():
                values = {k: v for k, v in info.items() if v is not None}
                if values:
                    rec.log(f"/{run_p}/sweep/{names.part(name)}", rr.AnyValues(**values), static=True)
            for name, dy in planes.items():
                rec.log(
                    f"/{run_p}/contact_plane/{plane_parts.part(name)}",
                    rr.LineStrips2D([[[x0, dy * 1e3], [x1, dy * 1e3]]], colors=[PLANE_COLOUR], radii=[-LINE_RADIUS_UI]),
                    static=True,
                )
            for model_p, sweep_p, s in sets:
                _log_set(rec, rr, f"/{run_p}/{model_p}", sweep_p, s, colours[model_p])
            rec.flush()
        finally:
            rec.disconnect()

    return write_atomically(Path(path), write, check=_check_readable, make_dirs=True)


def _log_set(rec: Any, rr: Any, base: str, sweep_p: str, s: CurveSet | MeasuredSet, colour: tuple[int, int, int]) -> None:
    k = len(s.rows)
    if k == 0:
        return
    indexes = [
        rr.TimeColumn("row", sequence=s.rows),
        rr.TimeColumn("pressure_pa", sequence=np.rint(s.pressure_pa).astype(np.int64)),
    ]
    label = f"{s.model} {sweep_p}"
    if isinstance(s, CurveSet):
        path = f"{base}/shape/{sweep_p}"
        keep = [len(sh) > 0 for sh in s.shapes]
        strips = [sh * 1e3 for sh, ok in zip(s.shapes, keep) if ok]
        rec.log(path, rr.LineStrips2D.from_fields(colors=[colour], radii=[-LINE_RADIUS_UI]), static=True)
        rec.send_columns(path, indexes=indexes, columns=rr.LineStrips2D.columns(strips=strips).partition([int(x) for x in keep]))
    path = f"{base}/tip/{sweep_p}"
    keep = np.all(np.isfinite(s.tips), axis=1)
    rec.log(path, rr.Points2D.from_fields(colors=[colour], radii=[-TIP_RADIUS_UI]), static=True)
    rec.send_columns(path, indexes=indexes, columns=rr.Points2D.columns(positions=s.tips[keep] * 1e3).partition(keep.astype(int)))
    scalars = dict(s.scalars)
    scalars.setdefault("pressure_kpa", s.pressure_pa / 1e3)
    for name, values in scalars.items():
        path = f"{base}/scalars/{sweep_p}/{name}"
        keep = np.isfinite(values)
        if isinstance(s, MeasuredSet):
            style = rr.SeriesPoints(colors=[colour], names=[label], markers=["circle"], marker_sizes=[3.0])
        else:
            style = rr.SeriesLines(colors=[colour], names=[label])
        rec.log(path, style, static=True)
        rec.send_columns(path, indexes=indexes, columns=rr.Scalars.columns(scalars=values[keep]).partition(keep.astype(int)))


class _NameMap:
    """Raw names → distinct entity-path parts (a clash gets ``_2``, ``_3``, ...)."""

    def __init__(self) -> None:
        self._map: dict[str, str] = {}

    def part(self, raw: str) -> str:
        raw = str(raw)
        if raw not in self._map:
            part, n = entity_part(raw), 1
            taken = set(self._map.values())
            candidate = part
            while candidate in taken:
                n += 1
                candidate = f"{part}_{n}"
            self._map[raw] = candidate
        return self._map[raw]


def _bounds_mm(sets: Sequence[tuple[str, str, CurveSet | MeasuredSet]], planes: Mapping[str, float]) -> tuple[float, float, float, float]:
    pts = [np.zeros((1, 2))]
    for _, _, s in sets:
        pts.append(s.tips[np.all(np.isfinite(s.tips), axis=1)])
        if isinstance(s, CurveSet):
            pts.extend(sh for sh in s.shapes if len(sh))
    xy = np.concatenate(pts) * 1e3
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    ys = list(xy[:, 1]) + [dy * 1e3 for dy in planes.values()]
    return float(xy[:, 0].min()), float(xy[:, 0].max()), float(min(ys)), float(max(ys))


def _check_readable(tmp: Path) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from rerun.chunk import RrdReader

        try:
            ok = bool(RrdReader(tmp).recordings())
        except (RuntimeError, ValueError) as exc:
            raise OSError(f"the recording written to {tmp} does not read back ({exc})") from None
        if not ok:
            raise OSError(f"the recording written to {tmp} holds no recording")
