"""Rerun recordings of every computed curve: write, read back, export (docs/recordings.md).

A recording holds one *run* (one command invocation). Shapes and tips are logged in
millimetres in the actuator frame of docs/frame-and-units.md (base at the origin, bending toward +y);
scalars carry the unit their name says. Entity layout (``<model>`` is e.g. ``base``,
``augmented``, ``proposed``, ``cbt``, ``pcc``, so a comparison logs models side by side)::

    /<run>                                    Transform3D, static: scale (1, −1, 1), so that the
                                              viewer's 2-D view (y down) shows +y up
    /<run>/<model>/shape/<sweep>              LineStrips2D: the neutral axis, one strip per row
    /<run>/<model>/tip/<sweep>                Points2D: the model's tip, one point per row
    /<run>/<model>/scalars/<sweep>/<name>     Scalars: pressure_kpa (always), force_n,
                                              tip_angle_deg, length_mm, tip_error_mm, ...
    /<run>/measured/tip/<sweep>               Points2D: the measured tip
    /<run>/measured/scalars/<sweep>/<name>    Scalars: measured values (force_n, ...)
    /<run>/contact_plane/<name>               LineStrips2D, static: the plane y = Δy as a segment
    /<run>/sweep/<sweep>                      AnyValues, static: the sweep's conditions in the
                                              log's units (test, load_n, load_dir_deg,
                                              gravity_dir_deg, contact_dy_mm)
    /__properties/usba_ctrl                   AnyValues, static: free-form run properties

Every temporal row is on two sequence timelines: ``row`` (the row index in the log, or the
step index of a single solve) and ``pressure_pa`` (the pressure rounded to an integer Pa;
rerun has no float timelines). A row without a value (a model that failed, a tip not
measured, a NaN scalar) is logged as an empty batch, so the viewer shows nothing there.
Style (colours, line widths, series names) is logged statically on the same entities.

Names: ``run``, ``model``, ``sweep`` and plane names are turned into entity-path parts by
:func:`entity_part` (``free load=0.49N dir=-90°`` → ``free_load0.49N_dir-90deg``); scalar
names must already be plain (letters, digits, ``_ . -``). ``measured``, ``contact_plane`` and
``sweep`` are reserved and cannot be model names.

The default blueprint opens a 2-D view of shapes, tips and planes (showing every row up to
the time cursor, so a sweep appears as its family of curves) beside one time-series view per
scalar name, on the ``pressure_pa`` timeline. Bulk data goes through ``send_columns``.

A recording is written to a temporary file in the target's directory, checked to read back,
then moved over the target with :func:`os.replace`: a failure never leaves a half-written
recording over an existing one. :func:`read_recording` reads a file back with
``rerun.chunk.RrdReader`` (rerun-sdk 0.41 has no ``rerun.dataframe``) and returns what it
holds, including the arrays in SI; :func:`export_csv` writes tips, forces and scalars as CSV
with the experiment-log columns of docs/log-format.md.

The commands build recordings with :func:`log_predictions` (a log's measurements and each
model's predictions, sweep by sweep) and :func:`log_equilibria` (solved states, e.g. one
``solve``); both end in :func:`write_recording` of :class:`CurveSet` s and
:class:`MeasuredSet` s, which :func:`curves_from_equilibria` and :func:`measured_from_rows`
build.
"""

from __future__ import annotations

import csv
import io
import math
import os
import re
import uuid
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import UsageError
from ..experiments.logs import HEADER as LOG_HEADER
from .atomic import write_atomically

if TYPE_CHECKING:
    from ..model.equilibrium import Condition, Equilibrium

APPLICATION_ID = "usba-ctrl"
TIMELINES: tuple[str, ...] = ("row", "pressure_pa")
"""The sequence timelines every temporal row is logged on."""

MEASURED = "measured"
RESERVED: tuple[str, ...] = (MEASURED, "contact_plane", "sweep")
"""Second-level names of the layout that are not models."""

EXPORT_HEADER: tuple[str, ...] = ("model", "sweep", "row", *LOG_HEADER)
"""Columns of :func:`export_csv`: ``model,sweep,row`` then the experiment-log header (§5)."""

SWEEP_KEYS: tuple[str, ...] = ("test", "load_n", "load_dir_deg", "gravity_dir_deg", "contact_dy_mm")
"""Keys of a sweep's conditions (the log's columns that are constant along a sweep)."""

_SCALAR_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_.\-]*")
_PALETTE = {
    "base": (31, 119, 180),
    "augmented": (255, 127, 14),
    "proposed": (214, 39, 40),
    "cbt": (148, 103, 189),
    "pcc": (44, 160, 44),
    MEASURED: (235, 235, 235),
}
_EXTRA_COLOURS = ((227, 119, 194), (188, 189, 34), (23, 190, 207), (140, 86, 75), (127, 127, 127))
_PLANE_COLOUR = (150, 150, 150)
_SERIES_FIRST = ("tip_error_mm", "force_n", "force_error_n", "tip_y_mm", "tip_x_mm", "tip_angle_deg", "contact_angle_deg")
_LINE_RADIUS_UI = 1.5
_TIP_RADIUS_UI = 4.0


# ---------------------------------------------------------------- data


def _float_array(name: str, v: Any, shape_tail: tuple[int, ...]) -> np.ndarray:
    a = np.array(v, dtype=float)
    if a.ndim == 1 + len(shape_tail) and a.shape[1:] == shape_tail:
        return a
    if a.size == 0:
        return a.reshape((0, *shape_tail))
    raise ValueError(f"{name} must have shape (k{''.join(f', {n}' for n in shape_tail)}), got {a.shape}")


def _rows_array(v: Any) -> np.ndarray:
    a = np.asarray(v)
    if a.size == 0:
        return np.zeros(0, dtype=np.int64)
    if a.ndim != 1:
        raise ValueError(f"rows must be one-dimensional, got shape {a.shape}")
    if a.dtype.kind not in "iu":
        if a.dtype.kind != "f" or not np.all(np.isfinite(a)) or not np.all(a == np.round(a)):
            raise ValueError("rows must be integers")
    a = a.astype(np.int64)
    if len(np.unique(a)) != len(a):
        raise ValueError("rows must be unique within a set")
    return a


def _check_common(obj: Any) -> int:
    rows = _rows_array(obj.rows)
    k = len(rows)
    pressure = _float_array("pressure_pa", obj.pressure_pa, ())
    if pressure.shape != (k,):
        raise ValueError(f"pressure_pa must have one value per row ({k}), got shape {pressure.shape}")
    if not np.all(np.isfinite(pressure)):
        raise ValueError("pressure_pa must be finite (it is a timeline)")
    tips = _float_array("tips", obj.tips, (2,))
    if tips.shape != (k, 2):
        raise ValueError(f"tips must have shape ({k}, 2), got {tips.shape}")
    scalars: dict[str, np.ndarray] = {}
    for name, values in dict(obj.scalars).items():
        if not isinstance(name, str) or not _SCALAR_NAME.fullmatch(name):
            raise ValueError(f"scalar name {name!r} must be letters, digits, '_', '.', '-' (starting with a letter)")
        a = _float_array(f"scalar {name}", values, ())
        if a.shape != (k,):
            raise ValueError(f"scalar {name} must have one value per row ({k}), got shape {a.shape}")
        scalars[name] = a
    for name in ("model", "sweep"):
        v = getattr(obj, name)
        if not isinstance(v, str) or not v.strip():
            raise ValueError(f"{name} must be a non-empty string, got {v!r}")
    object.__setattr__(obj, "rows", rows)
    object.__setattr__(obj, "pressure_pa", pressure)
    object.__setattr__(obj, "tips", tips)
    object.__setattr__(obj, "scalars", scalars)
    return k


@dataclass(frozen=True, eq=False)
class CurveSet:
    """One model's computed states along one sweep (SI).

    Parameters
    ----------
    model : the model's name (``base``, ``augmented``, ``proposed``, ``cbt``, ``pcc``, ...)
    sweep : the sweep's name (any text; see :func:`entity_part`)
    rows : (k,) unique integer row indices (the ``row`` timeline)
    pressure_pa : (k,) pressure of each row [Pa] (the ``pressure_pa`` timeline, rounded)
    shapes : k arrays of shape (n_i, 2): the neutral axis from base to tip [m]; an empty
        array where the model has no solution
    tips : (k, 2) tip positions [m]; NaN where there is none
    scalars : name → (k,) values, in the unit the name says (``force_n``, ``tip_error_mm``);
        NaN = no value. ``pressure_kpa`` is added on writing if absent.
    """

    model: str
    sweep: str
    rows: np.ndarray
    pressure_pa: np.ndarray
    shapes: Sequence[np.ndarray]
    tips: np.ndarray
    scalars: Mapping[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        k = _check_common(self)
        shapes = [_float_array(f"shapes[{i}]", s, (2,)) for i, s in enumerate(self.shapes)]
        if len(shapes) != k:
            raise ValueError(f"shapes must have one array per row ({k}), got {len(shapes)}")
        object.__setattr__(self, "shapes", tuple(shapes))


@dataclass(frozen=True, eq=False)
class MeasuredSet:
    """Measured values along one sweep (SI): tips (NaN = not measured) and scalars.

    Parameters are those of :class:`CurveSet` without ``model`` (it is ``measured``) and
    ``shapes``.
    """

    sweep: str
    rows: np.ndarray
    pressure_pa: np.ndarray
    tips: np.ndarray
    scalars: Mapping[str, np.ndarray] = field(default_factory=dict)

    model = MEASURED

    def __post_init__(self) -> None:
        _check_common(self)


@dataclass(frozen=True)
class EntityInfo:
    """What one entity of a recording holds.

    Parameters
    ----------
    path : the entity path
    archetypes : short archetype names (``LineStrips2D``), in order of first appearance
    components : component names (``LineStrips2D:strips``; bare names for ``AnyValues``)
    rows : number of temporal rows
    static_rows : number of static rows
    timelines : timeline name → (min, max) over the temporal rows
    """

    path: str
    archetypes: tuple[str, ...]
    components: tuple[str, ...]
    rows: int
    static_rows: int
    timelines: dict[str, tuple[int, int]]

    def public(self) -> dict[str, Any]:
        """As ``inspect --json`` prints it."""
        return {
            "path": self.path,
            "archetypes": list(self.archetypes),
            "components": list(self.components),
            "rows": self.rows,
            "static_rows": self.static_rows,
            "timelines": {k: list(v) for k, v in self.timelines.items()},
        }


@dataclass(frozen=True)
class RecordingContents:
    """A recording read back: its entities and, where it follows the layout, the arrays (SI).

    ``run`` is ``None`` when the file does not hold exactly one run of this module's layout;
    ``curves``, ``measured``, ``planes`` and ``sweeps`` are empty then. Read-back sets have
    their rows in increasing order and their entity-path names (see :func:`entity_part`);
    ``planes`` maps a plane's name to its Δy [m]; ``sweeps`` maps a sweep to its conditions
    (log units); ``notes`` are the reader's warnings.
    """

    path: Path
    application_id: str
    recording_id: str
    has_blueprint: bool
    entities: tuple[EntityInfo, ...]
    timelines: dict[str, tuple[int, int]]
    properties: dict[str, Any]
    run: str | None
    curves: tuple[CurveSet, ...]
    measured: tuple[MeasuredSet, ...]
    planes: dict[str, float]
    sweeps: dict[str, dict[str, Any]]
    notes: tuple[str, ...] = ()

    def curve(self, model: str, sweep: str) -> CurveSet:
        """The read-back :class:`CurveSet` of ``model`` on ``sweep`` (names as given on writing)."""
        m, s = entity_part(model), entity_part(sweep)
        for c in self.curves:
            if c.model == m and c.sweep == s:
                return c
        raise KeyError(f"no curves of model {model!r} on sweep {sweep!r}")

    def measurement(self, sweep: str) -> MeasuredSet:
        """The read-back :class:`MeasuredSet` of ``sweep``."""
        s = entity_part(sweep)
        for m in self.measured:
            if m.sweep == s:
                return m
        raise KeyError(f"no measurements on sweep {sweep!r}")

    def public(self) -> dict[str, Any]:
        """A JSON-ready summary, as ``inspect --json`` prints it."""
        return {
            "path": str(self.path),
            "application_id": self.application_id,
            "recording_id": self.recording_id,
            "has_blueprint": self.has_blueprint,
            "run": self.run,
            "properties": self.properties,
            "timelines": {k: list(v) for k, v in self.timelines.items()},
            "models": sorted({c.model for c in self.curves}),
            "sweeps": {
                s: {"conditions": self.sweeps.get(s, {}), "models": [c.model for c in self.curves if c.sweep == s],
                    "measured_rows": sum(len(m.rows) for m in self.measured if m.sweep == s)}
                for s in _unique([c.sweep for c in self.curves] + [m.sweep for m in self.measured] + list(self.sweeps))
            },
            "contact_planes_dy_mm": {k: v * 1e3 for k, v in self.planes.items()},
            "entities": [e.public() for e in self.entities],
            "notes": list(self.notes),
        }


# ---------------------------------------------------------------- building sets


def entity_part(name: str) -> str:
    """``name`` as one entity-path part: ``°`` → ``deg``, ``=`` dropped, other characters
    outside letters, digits, ``_ . -`` → ``_`` (``free load=0.49N dir=-90°`` →
    ``free_load0.49N_dir-90deg``)."""
    text = str(name).strip().replace("°", "deg").replace("=", "")
    text = re.sub(r"\s+", "_", text)
    text = re.sub(r"[^A-Za-z0-9_.\-]", "_", text)
    if not text or set(text) <= {"."}:
        text = "_" + text
    return text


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
    and ``force_error_n`` (|model − measured| force, contact rows; a tip off the plane counts
    as 0 N). Contact sweeps log their plane. Returns the path written.
    """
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
            tip_err, force_err = [], []
            for r, e in zip(rows, results):
                ok = e is not None
                tip_err.append(math.hypot(e.tip_x - r.tip_x, e.tip_y - r.tip_y) * 1e3
                               if ok and r.test == "free" and r.tip_x is not None and r.tip_y is not None else math.nan)
                force_err.append(abs((e.force if ok and e.force is not None else 0.0) - r.force)
                                 if r.test == "contact" and r.force is not None else math.nan)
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
    colours = _colours([m for m, _, _ in sets])

    def write(tmp: Path) -> None:
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=str(uuid.uuid4()), make_default=False, make_thread_default=False)
        rec.save(str(tmp), default_blueprint=_blueprint(run_p, sets, bounds, (x0, x1), timeline))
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
                    rr.LineStrips2D([[[x0, dy * 1e3], [x1, dy * 1e3]]], colors=[_PLANE_COLOUR], radii=[-_LINE_RADIUS_UI]),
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
        rec.log(path, rr.LineStrips2D.from_fields(colors=[colour], radii=[-_LINE_RADIUS_UI]), static=True)
        rec.send_columns(path, indexes=indexes, columns=rr.LineStrips2D.columns(strips=strips).partition([int(x) for x in keep]))
    path = f"{base}/tip/{sweep_p}"
    keep = np.all(np.isfinite(s.tips), axis=1)
    rec.log(path, rr.Points2D.from_fields(colors=[colour], radii=[-_TIP_RADIUS_UI]), static=True)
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


def _colours(models: Iterable[str]) -> dict[str, tuple[int, int, int]]:
    out: dict[str, tuple[int, int, int]] = {}
    extra = 0
    for m in _unique(list(models)):
        if m in _PALETTE:
            out[m] = _PALETTE[m]
        else:
            out[m] = _EXTRA_COLOURS[extra % len(_EXTRA_COLOURS)]
            extra += 1
    return out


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


def _blueprint(run_p: str, sets: Sequence[tuple[str, str, Any]], bounds: tuple[float, float, float, float],
               plane_x: tuple[float, float], timeline: str) -> Any:
    import rerun.blueprint as rrb

    x_lo, x_hi = min(bounds[0], plane_x[0]), max(bounds[1], plane_x[1])
    y_lo, y_hi = bounds[2], bounds[3]
    pad = 0.08 * max(x_hi - x_lo, y_hi - y_lo, 1.0)
    # the run's root flips y (the 2-D view draws y down), so the view's bounds are in −y
    spatial = rrb.Spatial2DView(
        name="shapes, tips and contact planes [mm]",
        origin="/",
        contents=[f"+ /{run_p}/**"] + [f"- /{run_p}/{m}/scalars/**" for m in _unique([m for m, _, _ in sets])],
        visual_bounds=rrb.VisualBounds2D(x_range=[x_lo - pad, x_hi + pad], y_range=[-(y_hi + pad), -(y_lo - pad)]),
        time_ranges=[
            rrb.VisibleTimeRange(t, start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.cursor_relative())
            for t in TIMELINES
        ],
    )
    by_name: dict[str, list[str]] = {}
    for model_p, sweep_p, s in sets:
        if len(s.rows) == 0:
            continue
        for name in list(s.scalars) + ([] if "pressure_kpa" in s.scalars else ["pressure_kpa"]):
            by_name.setdefault(name, []).append(f"/{run_p}/{model_p}/scalars/{sweep_p}/{name}")
    first = {n: i for i, n in enumerate(_SERIES_FIRST)}
    order = sorted(by_name, key=lambda n: (n == "pressure_kpa", first.get(n, len(first)), n))
    series = [rrb.TimeSeriesView(name=n, origin="/", contents=by_name[n]) for n in order]
    parts: list[Any] = [spatial]
    if series:
        parts.append(rrb.Tabs(*series, active_tab=0, name="scalars"))
    layout = rrb.Horizontal(*parts, column_shares=[3, 2][: len(parts)])
    return rrb.Blueprint(layout, rrb.TimePanel(state="expanded", timeline=timeline), collapse_panels=False)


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


# ---------------------------------------------------------------- reading


def read_recording(path: str | os.PathLike[str]) -> RecordingContents:
    """Read a recording back with ``rerun.chunk.RrdReader``.

    Raises
    ------
    FileNotFoundError
        If there is no such file.
    UsageError
        If the file is not a rerun recording (or holds no recording store).
    """
    import pyarrow as pa
    import pyarrow.compute as pc
    from rerun.chunk import RrdReader

    p = Path(path)
    if p.is_dir():
        raise UsageError(f"{p} is a directory, not a rerun recording")
    if not p.is_file():
        raise FileNotFoundError(f"no such file: {p}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            reader = RrdReader(p)
            stores = reader.recordings()
            has_blueprint = bool(reader.blueprints())
            if not stores:
                raise UsageError(f"{p} holds no rerun recording")
            chunks = [ch.to_record_batch() for ch in reader.stream(store=stores[0])]
        except (RuntimeError, OSError) as exc:
            raise UsageError(f"{p} is not a readable rerun recording ({' '.join(str(exc).split())})") from None
    notes = tuple(_unique([" ".join(str(w.message).split()) for w in caught]))

    ents: dict[str, dict[str, Any]] = {}
    # per entity, per component: list of (row-timeline values or None for static, pressure values, arrow column)
    data: dict[str, dict[str, list[tuple[np.ndarray | None, np.ndarray | None, Any]]]] = {}
    for rb in chunks:
        meta = rb.schema.metadata or {}
        epath = meta.get(b"rerun:entity_path", b"/").decode()
        e = ents.setdefault(epath, {"archetypes": [], "components": [], "rows": 0, "static": 0, "timelines": {}})
        idx: dict[str, np.ndarray] = {}
        comps = []
        for f, col in zip(rb.schema, rb.columns):
            fm = f.metadata or {}
            kind = fm.get(b"rerun:kind", b"").decode()
            if kind == "index":
                name = fm.get(b"rerun:index_name", f.name.encode()).decode()
                if pa.types.is_integer(col.type):
                    idx[name] = np.asarray(col.to_numpy(zero_copy_only=False), dtype=np.int64)
                else:
                    idx[name] = np.asarray(pc.cast(col, pa.int64()).to_numpy(zero_copy_only=False))
            elif kind == "data":
                comp = fm.get(b"rerun:component", f.name.encode()).decode()
                arch = fm.get(b"rerun:archetype", b"").decode()
                if arch:
                    short = arch.rsplit(".", 1)[-1]
                    if short not in e["archetypes"]:
                        e["archetypes"].append(short)
                if comp not in e["components"]:
                    e["components"].append(comp)
                comps.append((comp, col))
        if idx:
            e["rows"] += rb.num_rows
            for name, v in idx.items():
                if len(v):
                    lo, hi = int(v.min()), int(v.max())
                    old = e["timelines"].get(name)
                    e["timelines"][name] = (lo, hi) if old is None else (min(old[0], lo), max(old[1], hi))
        else:
            e["static"] += rb.num_rows
        for comp, col in comps:
            data.setdefault(epath, {}).setdefault(comp, []).append((idx.get("row") if idx else None, idx.get("pressure_pa"), col))

    entities = tuple(
        EntityInfo(k, tuple(v["archetypes"]), tuple(v["components"]), v["rows"], v["static"], dict(sorted(v["timelines"].items())))
        for k, v in sorted(ents.items())
    )
    timelines: dict[str, tuple[int, int]] = {}
    for e in entities:
        for name, (lo, hi) in e.timelines.items():
            old = timelines.get(name)
            timelines[name] = (lo, hi) if old is None else (min(old[0], lo), max(old[1], hi))

    properties: dict[str, Any] = {}
    for epath in ("/__properties", "/__properties/usba_ctrl"):
        for comp, parts in data.get(epath, {}).items():
            v = _first_value(parts[-1][2])
            if v is not None:
                properties[comp.split(":", 1)[-1] if epath == "/__properties" else comp] = v
    properties.pop("start_time", None)

    runs = _unique([k.split("/")[1] for k in ents if k.count("/") >= 1 and k.split("/")[1] and not k.startswith("/__")])
    run = runs[0] if len(runs) == 1 else None
    curves: list[CurveSet] = []
    measured: list[MeasuredSet] = []
    planes: dict[str, float] = {}
    sweeps: dict[str, dict[str, Any]] = {}
    if run is not None:
        _parse_layout(run, list(ents), data, curves, measured, planes, sweeps)
    return RecordingContents(
        path=p,
        application_id=stores[0].application_id,
        recording_id=stores[0].recording_id,
        has_blueprint=has_blueprint,
        entities=entities,
        timelines=dict(sorted(timelines.items())),
        properties=properties,
        run=run,
        curves=tuple(curves),
        measured=tuple(measured),
        planes=planes,
        sweeps=sweeps,
        notes=notes,
    )


def _parse_layout(run: str, order: list[str], data: dict, curves: list, measured: list, planes: dict, sweeps: dict) -> None:
    groups: dict[tuple[str, str], dict[str, Any]] = {}
    for epath in order:
        parts = epath.split("/")[1:]
        if parts[0] != run or len(parts) < 3:
            continue
        comps = data.get(epath, {})
        if parts[1] == "contact_plane" and len(parts) == 3:
            chunks = comps.get("LineStrips2D:strips", [])
            batches = _rows_of(chunks[-1][2]) if chunks else []
            if batches and batches[-1] and len(batches[-1][0]):
                planes[parts[2]] = float(batches[-1][0][0, 1]) / 1e3
        elif parts[1] == "sweep" and len(parts) == 3:
            sweeps[parts[2]] = {c: _first_value(v[-1][2]) for c, v in comps.items()}
        elif len(parts) == 4 and parts[2] in ("shape", "tip"):
            g = groups.setdefault((parts[1], parts[3]), {"scalars": {}})
            comp = "LineStrips2D:strips" if parts[2] == "shape" else "Points2D:positions"
            g[parts[2]] = _series(comps.get(comp, []))
        elif len(parts) == 5 and parts[2] == "scalars":
            g = groups.setdefault((parts[1], parts[3]), {"scalars": {}})
            g["scalars"][parts[4]] = _series(comps.get("Scalars:scalars", []))
    for (model, sweep), g in groups.items():
        series = [g[k] for k in ("shape", "tip") if k in g] + list(g["scalars"].values())
        rows = np.array(sorted({r for s in series for r in s}), dtype=np.int64)
        k = len(rows)
        pressure = np.full(k, math.nan)
        for s in series:
            for i, r in enumerate(rows):
                if math.isnan(pressure[i]) and r in s:
                    pressure[i] = s[r][0]
        scalars: dict[str, np.ndarray] = {}
        for name, s in g["scalars"].items():
            scalars[name] = np.array([_scalar(s.get(r)) for r in rows])
        if "pressure_kpa" in scalars:
            p_kpa = scalars["pressure_kpa"] * 1e3
            pressure = np.where(np.isfinite(p_kpa), p_kpa, pressure)
        tip_s = g.get("tip", {})
        tips = np.array([_point(tip_s.get(r)) for r in rows], dtype=float).reshape(k, 2) / 1e3
        if model == MEASURED:
            measured.append(MeasuredSet(sweep, rows, pressure, tips, scalars))
        else:
            shape_s = g.get("shape", {})
            shapes = [_strip(shape_s.get(r)) / 1e3 for r in rows]
            curves.append(CurveSet(model, sweep, rows, pressure, shapes, tips, scalars))


def _series(parts: list) -> dict[int, tuple[float, list[np.ndarray]]]:
    """row → (pressure_pa timeline value, that row's batch as a list of arrays)."""
    out: dict[int, tuple[float, list[np.ndarray]]] = {}
    for rows, pressure, col in parts:
        if rows is None:
            continue
        values = _rows_of(col)
        for i, r in enumerate(rows):
            p = float(pressure[i]) if pressure is not None else math.nan
            out[int(r)] = (p, values[i])
    return out


def _rows_of(col: Any) -> list[list[np.ndarray]]:
    """One list of arrays per row of a rerun component column (lists of scalars, points or strips)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    counts = np.asarray(pc.list_value_length(col).fill_null(0).to_numpy(zero_copy_only=False), dtype=np.int64)
    items = pc.list_flatten(col)
    t = items.type
    if pa.types.is_list(t) or pa.types.is_large_list(t):  # strips: list of points
        n_pts = np.asarray(pc.list_value_length(items).fill_null(0).to_numpy(zero_copy_only=False), dtype=np.int64)
        flat = np.asarray(pc.list_flatten(pc.list_flatten(items)).to_numpy(zero_copy_only=False), dtype=float).reshape(-1, 2)
        per_item = np.split(flat, np.cumsum(n_pts)[:-1]) if len(n_pts) else []
    elif pa.types.is_fixed_size_list(t):  # points
        width = t.list_size
        flat = np.asarray(pc.list_flatten(items).to_numpy(zero_copy_only=False), dtype=float).reshape(-1, width)
        per_item = list(flat)
    elif pa.types.is_floating(t) or pa.types.is_integer(t):
        per_item = list(np.asarray(items.to_numpy(zero_copy_only=False), dtype=float))
    else:
        per_item = items.to_pylist()
    out, start = [], 0
    for c in counts:
        out.append(per_item[start : start + c])
        start += c
    return out


def _first_value(col: Any) -> Any:
    try:
        v = col.to_pylist()[-1]
    except Exception:  # noqa: BLE001 - an empty column or one pyarrow cannot turn into Python
        return None
    while isinstance(v, list):
        if not v:
            return None
        v = v[0]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _scalar(entry: tuple[float, list] | None) -> float:
    if entry is None or not entry[1]:
        return math.nan
    return float(entry[1][0])


def _point(entry: tuple[float, list] | None) -> tuple[float, float]:
    if entry is None or not entry[1]:
        return (math.nan, math.nan)
    p = np.asarray(entry[1][0], dtype=float)
    return (float(p[0]), float(p[1]))


def _strip(entry: tuple[float, list] | None) -> np.ndarray:
    if entry is None or not entry[1]:
        return np.zeros((0, 2))
    return np.asarray(entry[1][0], dtype=float).reshape(-1, 2)


def _unique(items: Sequence[Any]) -> list[Any]:
    return list(dict.fromkeys(items))


# ---------------------------------------------------------------- export


def export_rows(contents: RecordingContents) -> list[dict[str, Any]]:
    """The rows :func:`export_csv` writes, as mappings column → value (``None`` = empty cell).

    One row per (model, sweep, row): ordered by row, then measured first, then the models in
    recording order. The log columns (docs/log-format.md) are filled where the recording has them:
    ``pressure_kpa`` from the scalar (else the timeline), ``tip_x_mm``/``tip_y_mm`` from the
    tips, a scalar named like a column into that column (``bend_angle_deg`` falls back to a
    model's ``tip_angle_deg`` on free rows), and ``test``, ``load_n``, ``load_dir_deg``,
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
            if row["bend_angle_deg"] is None and s.model != MEASURED and row["test"] == "free":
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
