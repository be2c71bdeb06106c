"""The layout of a recording and the sets it holds (docs/recordings.md).

A recording holds one *run* (one command invocation). Shapes and tips are logged in
millimetres in the actuator frame of docs/frame-and-units.md (base at the origin, bending toward +y);
scalars carry the unit their name says. Entity layout (``<model>`` is e.g. ``base``,
``augmented``, ``proposed``, ``cbt``, ``pcc``, so a comparison logs models side by side)::

    /<run>                                    ViewCoordinates (right, up), static: the 2-D view's
                                              frame, +y up (Transform3D scale (1, −1, 1) for
                                              viewers before rerun 0.46, see :mod:`.blueprint`)
    /<run>/<model>/shape/<sweep>              LineStrips2D: the neutral axis, one strip per row
    /<run>/<model>/tip/<sweep>                Points2D: the model's tip, one point per row
    /<run>/<model>/scalars/<sweep>/<name>     Scalars: pressure_kpa (always), tip_x_mm, tip_y_mm,
                                              tip_angle_deg, force_n, length_mm, tip_error_mm, ...
    /<run>/measured/tip/<sweep>               Points2D: the measured tip
    /<run>/measured/scalars/<sweep>/<name>    Scalars: measured values under the models' names
                                              (tip_x_mm, tip_y_mm, tip_angle_deg, force_n, ...)
    /<run>/contact_plane/<name>               LineStrips2D, static: the plane y = Δy over the
                                              actuator's reach, labelled
    /<run>/sweep/<sweep>                      AnyValues, static: the sweep's conditions in the
                                              log's units (test, load_n, load_dir_deg,
                                              gravity_dir_deg, contact_dy_mm)
    /<run>/summary                            TextDocument (markdown), static: the run's summary
                                              and colour key
    /<run>/<drawing path>                     LineStrips2D / Points2D: further geometry
                                              (:class:`Drawing`, e.g. a gripper and its object)
    /<run>/series/<sweep>/<name>/<label>      Scalars on a timeline of their own (:class:`Series`)
    /__properties/usba_ctrl                   AnyValues, static: free-form run properties

Names: ``run``, ``model``, ``sweep`` and plane names are turned into entity-path parts by
:func:`entity_part` (``free load=0.49N dir=-90°`` → ``free_load0.49N_dir-90deg``); scalar
names must already be plain (letters, digits, ``_ . -``). ``measured``, ``contact_plane`` and
``sweep`` (and the other names of :data:`RESERVED`) are reserved and cannot be model names.

:class:`CurveSet` (a model's states along a sweep) and :class:`MeasuredSet` (a log's
measurements) are what is written, with :class:`Drawing` s, :class:`Series` and a
:class:`RunSummary`; :class:`RecordingContents` is what is read back.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

APPLICATION_ID = "usba-ctrl"
TIMELINES: tuple[str, ...] = ("row", "pressure_pa")
"""The sequence timelines every temporal row is logged on."""

MEASURED = "measured"
SUMMARY = "summary"
SERIES = "series"
RESERVED: tuple[str, ...] = (MEASURED, "contact_plane", "sweep", SUMMARY, SERIES, "gripper", "object")
"""Second-level names of the layout that are not models."""

SWEEP_KEYS: tuple[str, ...] = ("test", "load_n", "load_dir_deg", "gravity_dir_deg", "contact_dy_mm")
"""Keys of a sweep's conditions (the log's columns that are constant along a sweep)."""

_SCALAR_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_.\-]*")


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


def _optional_rows(obj: Any, k: int) -> None:
    """Check ``rows`` and ``pressure_pa`` of a per-row object (both ``None``: static)."""
    if (obj.rows is None) != (obj.pressure_pa is None):
        raise ValueError("rows and pressure_pa go together: give both, or neither for static geometry")
    if obj.rows is None:
        return
    rows = _rows_array(obj.rows)
    pressure = _float_array("pressure_pa", obj.pressure_pa, ())
    if rows.shape != (k,) or pressure.shape != (k,):
        raise ValueError(f"rows and pressure_pa must have one value per batch ({k})")
    if not np.all(np.isfinite(pressure)):
        raise ValueError("pressure_pa must be finite (it is a timeline)")
    object.__setattr__(obj, "rows", rows)
    object.__setattr__(obj, "pressure_pa", pressure)


@dataclass(frozen=True, eq=False)
class Drawing:
    """Further 2-D geometry of a run, drawn with its sets (e.g. a gripper's axis, the mirrored
    fingers, the grasped object), at ``/<run>/<path>``.

    Parameters
    ----------
    path : the entity path below the run, parts separated by ``/`` (e.g. ``gripper/axis``); its
        first part must be one of :data:`RESERVED` or not a model's name
    label : what the viewer shows beside its lines (static geometry, or one row) or at
        ``label_at``, on hovering (geometry on many rows), and what the colour key says
    strips : one list of (n, 2) polylines [m] per batch
    discs : one (m, 3) array of filled discs (x, y, radius) [m] per batch (or empty)
    label_at : where the label goes (x, y) [m], instead of beside the lines
    behind : draw the discs below every line, in a light shade (an object behind the fingers)
    sweep : the sweep whose colour it takes; ``None``: neutral grey
    shade : -1 (black) … 0 (the sweep's colour) … 1 (white)
    rows, pressure_pa : (k,) row indices and pressures [Pa] of the k batches, as in
        :class:`CurveSet`; both ``None`` for static geometry (one batch)
    """

    path: str
    label: str
    strips: Sequence[Sequence[np.ndarray]] = ()
    discs: Sequence[np.ndarray] = ()
    label_at: tuple[float, float] | None = None
    behind: bool = False
    sweep: str | None = None
    shade: float = 0.0
    rows: np.ndarray | None = None
    pressure_pa: np.ndarray | None = None

    def __post_init__(self) -> None:
        k = max(len(self.strips), len(self.discs))
        if self.label_at is not None:
            object.__setattr__(self, "label_at", tuple(_float_array("label_at", [self.label_at], (2,))[0]))
        if self.strips and self.discs and len(self.strips) != len(self.discs):
            raise ValueError("strips and discs must have one entry per batch each")
        if self.rows is None and k > 1:
            raise ValueError("static geometry has one batch: give rows and pressure_pa for more")
        _optional_rows(self, k)
        parts = [p for p in str(self.path).split("/") if p]
        if not parts:
            raise ValueError("a drawing needs a path below the run")
        object.__setattr__(self, "path", "/".join(entity_part(p) for p in parts))
        strips = tuple(tuple(_float_array(f"{self.path} strip", s, (2,)) for s in batch) for batch in self.strips)
        discs = tuple(_float_array(f"{self.path} discs", d, (3,)) for d in self.discs)
        object.__setattr__(self, "strips", strips)
        object.__setattr__(self, "discs", discs)
        if not -1.0 <= float(self.shade) <= 1.0:
            raise ValueError(f"shade must be within -1..1, got {self.shade}")


@dataclass(frozen=True, eq=False)
class Series:
    """A scalar against a timeline of its own (e.g. a pull test's resistance against the object's
    travel), at ``/<run>/series/<sweep>/<name>/<label>``; one time-series tab per ``name``.

    Parameters
    ----------
    name : the quantity, with its unit (``resistance_n``)
    sweep : the sweep whose colour it takes
    label : the series' own name within the sweep (e.g. its pressure, ``12kPa``)
    timeline : the sequence timeline it is on (e.g. ``pull_um``); not one of :data:`TIMELINES`
    index : (k,) integer positions on ``timeline``
    values : (k,) values (NaN: none)
    shade : as in :class:`Drawing`
    """

    name: str
    sweep: str
    label: str
    timeline: str
    index: np.ndarray
    values: np.ndarray
    shade: float = 0.0

    def __post_init__(self) -> None:
        if not _SCALAR_NAME.fullmatch(str(self.name)):
            raise ValueError(f"series name {self.name!r} must be letters, digits, '_', '.', '-'")
        if self.timeline in TIMELINES or not _SCALAR_NAME.fullmatch(str(self.timeline)):
            raise ValueError(f"a series' timeline must be a plain name other than {', '.join(TIMELINES)}")
        index = _rows_array(self.index)
        values = _float_array("series values", self.values, ())
        if values.shape != index.shape:
            raise ValueError(f"series values must have one value per index ({len(index)})")
        object.__setattr__(self, "index", index)
        object.__setattr__(self, "values", values)
        if not -1.0 <= float(self.shade) <= 1.0:
            raise ValueError(f"shade must be within -1..1, got {self.shade}")


@dataclass(frozen=True)
class RunSummary:
    """What the recording's summary text says about its run (besides the actuator and the colour
    key): the command, its arguments and the figures it printed.

    Parameters
    ----------
    command : the command's name (``discover``)
    arguments : argument → value, as the command was given them
    figures : figure → value, the command's results (a number, text, or one level of nesting)
    """

    command: str
    arguments: Mapping[str, Any] = field(default_factory=dict)
    figures: Mapping[str, Any] = field(default_factory=dict)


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
    (log units); ``summary`` is the run's summary text (markdown, ``None`` if none); ``blueprint``
    the default blueprint read back (:func:`~.read_blueprint.read_blueprint`, ``None`` if
    none); ``notes`` are the reader's warnings.
    """

    path: Path
    application_id: str
    recording_id: str
    entities: tuple[EntityInfo, ...]
    timelines: dict[str, tuple[int, int]]
    properties: dict[str, Any]
    run: str | None
    curves: tuple[CurveSet, ...]
    measured: tuple[MeasuredSet, ...]
    planes: dict[str, float]
    sweeps: dict[str, dict[str, Any]]
    summary: str | None = None
    blueprint: dict[str, Any] | None = None
    notes: tuple[str, ...] = ()

    @property
    def has_blueprint(self) -> bool:
        """Whether the file holds a default blueprint."""
        return self.blueprint is not None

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
                for s in unique([c.sweep for c in self.curves] + [m.sweep for m in self.measured] + list(self.sweeps))
            },
            "contact_planes_dy_mm": {k: v * 1e3 for k, v in self.planes.items()},
            "summary": self.summary,
            "blueprint": self.blueprint,
            "entities": [e.public() for e in self.entities],
            "notes": list(self.notes),
        }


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


def unique(items: Sequence[Any]) -> list[Any]:
    """``items`` without repeats, in order of first appearance."""
    return list(dict.fromkeys(items))
