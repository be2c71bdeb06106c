"""Writing a recording: :func:`write_recording` of sets, drawings, series and a summary (the
layout of :mod:`.types`, the styles and blueprint of :mod:`.blueprint`).

Every temporal row of a set or drawing is on two sequence timelines: ``row`` (the row index in
the log, or the step index of a single solve) and ``pressure_pa`` (the pressure rounded to an
integer Pa; rerun has no float timelines); a :class:`~.types.Series` is on a timeline of its
own. A row without a value (a model that failed, a tip not measured, a NaN scalar) is logged as
an empty batch, so the viewer shows nothing there. Style (colours, line widths, series names,
labels) is logged statically on the same entities. Bulk data goes through ``send_columns``.

A recording is written to a temporary file in the target's directory, checked to read back,
then moved over the target with :func:`os.replace`: a failure never leaves a half-written
recording over an existing one.
"""

from __future__ import annotations

import math
import os
import uuid
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import write_atomically
from .blueprint import (
    MEASURED_MARKER_SIZE,
    NEUTRAL,
    PLANE_COLOUR,
    SINGLE_MARKER_SIZE,
    Layout,
    Style,
    default_blueprint,
    frame_archetype,
    playback_fps,
    set_styles,
    shaded,
    sweep_colours,
    tab_series,
)
from .key import KeyEntry, summary_markdown
from .types import (
    APPLICATION_ID,
    MEASURED,
    RESERVED,
    SERIES,
    SUMMARY,
    SWEEP_KEYS,
    TIMELINES,
    CurveSet,
    Drawing,
    MeasuredSet,
    RunSummary,
    Series,
    entity_part,
)

PROPERTY_DIGITS = 7
"""Significant digits of the float run properties (the viewer shows them as given)."""
DISC_SHADE = 0.6
"""How much lighter than its drawing's colour a disc drawn behind the lines is."""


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
    drawings: Sequence[Drawing] = (),
    series: Sequence[Series] = (),
    summary: RunSummary | None = None,
    also_at: Mapping[str, int] | None = None,
) -> Path:
    """Write a rerun recording of ``curves`` (and ``measured``, ``planes``, ...) to ``path``.

    Parameters
    ----------
    path : the ``.rrd`` file; its directory is created if needed; an existing file is replaced
        only once the new recording is complete
    run : the run's name (the root entity)
    curves : the models' sets; at most one per (model, sweep)
    measured : measured sets; at most one per sweep
    planes : contact planes, name → Δy [m]; a plane named like a sweep spans that sweep's reach
    sweeps : sweep name → its conditions in the log's units (keys :data:`SWEEP_KEYS`, see
        :func:`~.write.sweep_conditions`); logged statically and used by ``export_csv``
    properties : free-form run properties (command, version, stiffness, ...); floats are
        kept to :data:`PROPERTY_DIGITS` significant digits
    timeline : the timeline the time panel opens on (``pressure_pa``, ``row``, or a series' own)
    plane_x : x-extent of every plane segment [m] (default: the reach of the plane's sweep, or
        of all the shapes)
    drawings : further 2-D geometry (e.g. a gripper), drawn in the shape view
    series : scalars on timelines of their own (e.g. a pull test), one tab per name
    summary : the command, its arguments and figures for the summary text (which always holds
        the actuator's properties and the colour key)
    also_at : timeline → a position at which every temporal row is also logged, so that a
        single state shows on a series' timeline too; only for sets of at most one row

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

    planes = dict(planes or {})
    sweeps = {str(k): dict(v) for k, v in (sweeps or {}).items()}
    also = {str(k): int(v) for k, v in (also_at or {}).items()}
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
        if also and len(s.rows) > 1:
            raise ValueError("also_at shows a single state on another timeline: every set must have at most one row")
    models = [m for m, _, s in sets if isinstance(s, CurveSet)]
    _check_extras(drawings, series, models, also)
    series_timelines = sorted({s.timeline for s in series} | set(also))
    if timeline not in TIMELINES and timeline not in series_timelines:
        raise ValueError(f"timeline must be one of {', '.join(TIMELINES + tuple(series_timelines))}, got {timeline!r}")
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

    raw_sweeps = _raw_sweep_names(sets, drawings, series, names)
    styles = set_styles([(m, sw) for m, sw, _ in sets])
    colours = sweep_colours(list(raw_sweeps))
    bounds = _bounds_mm(sets, drawings, planes)
    plane_segments = {name: _plane_x(name, sets, names, bounds, plane_x) for name in planes}
    layout = _layout(run_p, models, sets, series, names, timeline, series_timelines, also, bounds, summary is not None
                     or bool(properties) or bool(sets))
    text = summary_markdown(run, summary, dict(properties or {}),
                            _key_entries(sets, drawings, planes, styles, colours, raw_sweeps, names),
                            _notes(layout))

    def write(tmp: Path) -> None:
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=str(uuid.uuid4()), make_default=False, make_thread_default=False)
        rec.save(str(tmp), default_blueprint=default_blueprint(layout))
        try:
            rec.send_recording_name(run_p)
            if properties:
                rec.send_property("usba_ctrl", rr.AnyValues(**{str(k): _rounded(v) for k, v in properties.items()}))
            rec.log(f"/{run_p}", frame_archetype(), static=True)
            rec.log(f"/{run_p}/{SUMMARY}", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
            for name, info in sweeps.items():
                values = {k: v for k, v in info.items() if v is not None}
                if values:
                    rec.log(f"/{run_p}/sweep/{names.part(name)}", rr.AnyValues(**values), static=True)
            for name, dy in planes.items():
                x0, x1 = plane_segments[name]
                rec.log(
                    f"/{run_p}/contact_plane/{plane_parts.part(name)}",
                    rr.LineStrips2D([[[x0, dy * 1e3], [x1, dy * 1e3]]], colors=[PLANE_COLOUR], radii=[-1.5],
                                    labels=[f"contact plane y = {dy * 1e3:.4g} mm"], show_labels=True),
                    static=True,
                )
            for model_p, sweep_p, s in sets:
                _log_set(rec, rr, f"/{run_p}/{model_p}", sweep_p, s, styles[(model_p, sweep_p)], also)
            for d in drawings:
                colour = NEUTRAL if d.sweep is None else colours[names.part(d.sweep)][1]
                _log_drawing(rec, rr, f"/{run_p}/{d.path}", d, shaded(colour, d.shade), also)
            for sr in series:
                colour = shaded(colours[names.part(sr.sweep)][1], sr.shade)
                _log_series(rec, rr, f"/{run_p}/{SERIES}/{names.part(sr.sweep)}/{sr.name}/{entity_part(sr.label)}", sr,
                            colour)
            rec.flush()
        finally:
            rec.disconnect()

    return write_atomically(Path(path), write, check=_check_readable, make_dirs=True)


# ---------------------------------------------------------------- what the views show


def _check_extras(drawings: Sequence[Drawing], series: Sequence[Series], models: Sequence[str],
                  also: Mapping[str, int]) -> None:
    taken = set(models) | {MEASURED, "contact_plane", "sweep", SUMMARY, SERIES}
    for d in drawings:
        if not isinstance(d, Drawing):
            raise ValueError(f"expected Drawing, got {type(d).__name__}")
        if d.path.split("/")[0] in taken:
            raise ValueError(f"drawing path {d.path!r} clashes with the layout (a model or a reserved name)")
        if also and d.rows is not None and len(d.rows) > 1:
            raise ValueError("also_at shows a single state on another timeline: every drawing must have at most one row")
    for s in series:
        if not isinstance(s, Series):
            raise ValueError(f"expected Series, got {type(s).__name__}")
    for t in also:
        if t in TIMELINES:
            raise ValueError(f"also_at names another timeline than {', '.join(TIMELINES)}, got {t!r}")


def _raw_sweep_names(sets: Sequence[tuple[str, str, CurveSet | MeasuredSet]], drawings: Sequence[Drawing],
                     series: Sequence[Series], names: _NameMap) -> dict[str, str]:
    """sweep part → its name as given, in order of first appearance."""
    out: dict[str, str] = {}
    raw = [s.sweep for _, _, s in sets] + [d.sweep for d in drawings if d.sweep is not None] + [s.sweep for s in series]
    for r in raw:
        out.setdefault(names.part(r), str(r))
    return out


def _layout(run_p: str, models: Sequence[str], sets: Sequence[tuple[str, str, CurveSet | MeasuredSet]],
            series: Sequence[Series], names: _NameMap, timeline: str, series_timelines: Sequence[str],
            also: Mapping[str, int], bounds: tuple[float, float, float, float], summary: bool) -> Layout:
    set_timeline = timeline if timeline in TIMELINES or timeline in also else "pressure_pa"
    scalars: dict[str, list[tuple[str, str, np.ndarray]]] = {}
    tab_timeline: dict[str, str] = {}
    xs: dict[str, list[np.ndarray]] = {}
    for model_p, sweep_p, s in sets:
        if len(s.rows) == 0:
            continue
        x = _positions(s, set_timeline, also)
        xs.setdefault(set_timeline, []).append(x)
        for name, values in s.scalars.items():
            scalars.setdefault(name, []).append((f"/{run_p}/{model_p}/scalars/{sweep_p}/{name}", _label(s),
                                                 np.column_stack([x, values])))
            tab_timeline.setdefault(name, set_timeline)
    for sr in series:
        path = f"/{run_p}/{SERIES}/{names.part(sr.sweep)}/{sr.name}/{entity_part(sr.label)}"
        if tab_timeline.setdefault(sr.name, sr.timeline) != sr.timeline:
            raise ValueError(f"quantity {sr.name!r} is recorded on two timelines")
        scalars.setdefault(sr.name, []).append((path, _label(sr), np.column_stack([sr.index, sr.values])))
        xs.setdefault(sr.timeline, []).append(sr.index.astype(float))
    x_range = {t: (float(np.min(np.concatenate(v))), float(np.max(np.concatenate(v)))) for t, v in xs.items() if v}
    tabs = tab_series(scalars, tab_timeline, x_range)
    lo, hi = x_range.get(timeline, (0.0, 0.0))
    return Layout(
        run_p=run_p, models=tuple(dict.fromkeys(models)), tabs=tabs, timeline=timeline,
        timelines=tuple(TIMELINES) + tuple(series_timelines), fps=playback_fps(int(lo), int(hi)), bounds=bounds,
        single_state=bool(sets) and all(len(s.rows) <= 1 for _, _, s in sets), summary=summary,
    )


def _label(s: CurveSet | MeasuredSet | Series) -> str:
    """A series' name in the legend: model and sweep (a :class:`Series`: sweep and label)."""
    return f"{s.sweep} {s.label}" if isinstance(s, Series) else f"{s.model} {s.sweep}"


def _positions(s: CurveSet | MeasuredSet, timeline: str, also: Mapping[str, int]) -> np.ndarray:
    if timeline == "row":
        return s.rows.astype(float)
    if timeline == "pressure_pa":
        return np.rint(s.pressure_pa)
    return np.full(len(s.rows), float(also[timeline]))


def _key_entries(sets: Sequence[tuple[str, str, CurveSet | MeasuredSet]], drawings: Sequence[Drawing],
                 planes: Mapping[str, float], styles: Mapping[tuple[str, str], Style],
                 colours: Mapping[str, tuple[str, tuple[int, int, int]]], raw_sweeps: Mapping[str, str],
                 names: _NameMap) -> list[KeyEntry]:
    out = []
    markers = {sw: styles[(m, sw)].marker for m, sw, _ in sets if m == MEASURED}
    for sweep_p, raw in raw_sweeps.items():
        cname, rgb = colours[sweep_p]
        how = f"measured: {markers[sweep_p]} markers" if sweep_p in markers else ""
        out.append(KeyEntry(f"sweep `{raw}`", cname, rgb, how))
    done = set()
    for model_p, sweep_p, s in sets:
        if model_p in done:
            continue
        done.add(model_p)
        if model_p == MEASURED:
            out.append(KeyEntry("measured", "the sweep's colour", None, "points (tips) and markers (plots)"))
        else:
            out.append(KeyEntry(f"model `{s.model}`", "the sweep's colour", None,
                                f"{styles[(model_p, sweep_p)].words}; its tips are points"))
    labels = set()
    for d in drawings:
        if d.label in labels:
            continue
        labels.add(d.label)
        how = "labelled" if d.label_at is not None or (d.strips and _one_batch(d)) else "named on hovering"
        if d.sweep is None:
            out.append(KeyEntry(d.label, "grey", NEUTRAL, how))
        else:
            tone = "" if d.shade == 0 else " (darker)" if d.shade < 0 else " (lighter)"
            out.append(KeyEntry(d.label, f"the sweep's colour{tone}", None, how))
    if planes:
        out.append(KeyEntry("contact planes", "grey", PLANE_COLOUR, "labelled lines over the actuator's reach"))
    return out


def _notes(layout: Layout) -> list[str]:
    notes = []
    for tab in layout.tabs:
        if tab.timeline != layout.timeline:
            notes.append(f"The plot `{tab.name}` is against the timeline `{tab.timeline}`: choose it in the time panel.")
    return notes


# ---------------------------------------------------------------- logging


def _indexes(rr: Any, rows: np.ndarray, pressure_pa: np.ndarray, also: Mapping[str, int]) -> list[Any]:
    k = len(rows)
    out = [
        rr.TimeColumn("row", sequence=rows),
        rr.TimeColumn("pressure_pa", sequence=np.rint(pressure_pa).astype(np.int64)),
    ]
    out += [rr.TimeColumn(t, sequence=np.full(k, v, dtype=np.int64)) for t, v in also.items()]
    return out


def _log_set(rec: Any, rr: Any, base: str, sweep_p: str, s: CurveSet | MeasuredSet, style: Style,
             also: Mapping[str, int]) -> None:
    k = len(s.rows)
    if k == 0:
        return
    indexes = _indexes(rr, s.rows, s.pressure_pa, also)
    label = _label(s)
    if isinstance(s, CurveSet):
        path = f"{base}/shape/{sweep_p}"
        keep = [len(sh) > 0 for sh in s.shapes]
        strips = [sh * 1e3 for sh, ok in zip(s.shapes, keep, strict=True) if ok]
        rec.log(path, rr.LineStrips2D.from_fields(colors=[style.colour], radii=[-style.line_width / 2]), static=True)
        rec.send_columns(path, indexes=indexes, columns=rr.LineStrips2D.columns(strips=strips).partition([int(x) for x in keep]))
    path = f"{base}/tip/{sweep_p}"
    keep = np.all(np.isfinite(s.tips), axis=1)
    rec.log(path, rr.Points2D.from_fields(colors=[style.colour], radii=[-style.point_radius]), static=True)
    rec.send_columns(path, indexes=indexes, columns=rr.Points2D.columns(positions=s.tips[keep] * 1e3).partition(keep.astype(int)))
    scalars = dict(s.scalars)
    scalars.setdefault("pressure_kpa", s.pressure_pa / 1e3)
    for name, values in scalars.items():
        path = f"{base}/scalars/{sweep_p}/{name}"
        keep = np.isfinite(values)
        for style_arch in _series_style(rr, style, label, points=isinstance(s, MeasuredSet) or k == 1,
                                        line=isinstance(s, CurveSet), size=SINGLE_MARKER_SIZE if k == 1 else None):
            rec.log(path, style_arch, static=True)
        rec.send_columns(path, indexes=indexes, columns=rr.Scalars.columns(scalars=values[keep]).partition(keep.astype(int)))


def _series_style(rr: Any, style: Style, label: str, *, points: bool, line: bool, size: float | None = None) -> list[Any]:
    """The static styles of a plotted series: a line, points with markers (a one-point series
    draws nothing as a line), or both."""
    out = []
    if line:
        out.append(rr.SeriesLines(colors=[style.colour], names=[label], widths=[style.line_width]))
    if points:
        out.append(rr.SeriesPoints(colors=[style.colour], names=[label], markers=[style.marker],
                                   marker_sizes=[size or MEASURED_MARKER_SIZE]))
    return out


def _log_drawing(rec: Any, rr: Any, path: str, d: Drawing, colour: tuple[int, int, int], also: Mapping[str, int]) -> None:
    beside = d.label_at is None
    if d.strips:  # a label on every row of a sweep would crowd the view: those show on hover only
        rec.log(path, rr.LineStrips2D.from_fields(colors=[colour], radii=[-1.0], labels=[d.label],
                                                  show_labels=beside and _one_batch(d)), static=True)
    if d.discs:  # rerun draws 2-D points above lines unless told otherwise
        fill = shaded(colour, DISC_SHADE) if d.behind else colour
        rec.log(path, rr.Points2D.from_fields(colors=[fill], labels=[d.label], show_labels=False,
                                              draw_order=1.0 if d.behind else None), static=True)
    if not beside:
        rec.log(f"{path}/label", rr.Points2D([np.asarray(d.label_at) * 1e3], radii=[0.0], colors=[colour],
                                             labels=[d.label], show_labels=True), static=True)
    if d.rows is None:
        if d.strips:
            rec.log(path, rr.LineStrips2D.from_fields(strips=[np.asarray(s) * 1e3 for s in d.strips[0]]), static=True)
        if d.discs:
            disc = np.asarray(d.discs[0]) * 1e3
            rec.log(path, rr.Points2D.from_fields(positions=disc[:, :2], radii=disc[:, 2]), static=True)
        return
    indexes = _indexes(rr, d.rows, d.pressure_pa, also)
    if d.strips:
        strips = [np.asarray(s) * 1e3 for batch in d.strips for s in batch]
        rec.send_columns(path, indexes=indexes,
                         columns=rr.LineStrips2D.columns(strips=strips).partition([len(b) for b in d.strips]))
    if d.discs:
        disc = np.concatenate([np.asarray(b).reshape(-1, 3) for b in d.discs]) * 1e3
        columns = rr.Points2D.columns(positions=disc[:, :2], radii=disc[:, 2])
        rec.send_columns(path, indexes=indexes, columns=columns.partition([len(b) for b in d.discs]))


def _one_batch(d: Drawing) -> bool:
    return d.rows is None or len(d.rows) <= 1


def _log_series(rec: Any, rr: Any, path: str, s: Series, colour: tuple[int, int, int]) -> None:
    style = Style(colour, 2.0, 0.0, "circle", "")
    for arch in _series_style(rr, style, _label(s), points=len(s.index) == 1, line=True, size=SINGLE_MARKER_SIZE):
        rec.log(path, arch, static=True)
    keep = np.isfinite(s.values)
    rec.send_columns(path, indexes=[rr.TimeColumn(s.timeline, sequence=s.index[keep])],
                     columns=rr.Scalars.columns(scalars=s.values[keep]))


# ---------------------------------------------------------------- geometry and names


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


def _set_points(s: CurveSet | MeasuredSet) -> list[np.ndarray]:
    pts = [s.tips[np.all(np.isfinite(s.tips), axis=1)]]
    if isinstance(s, CurveSet):
        pts.extend(sh for sh in s.shapes if len(sh))
    return pts


def _bounds_mm(sets: Sequence[tuple[str, str, CurveSet | MeasuredSet]], drawings: Sequence[Drawing],
               planes: Mapping[str, float]) -> tuple[float, float, float, float]:
    pts = [np.zeros((1, 2))]
    for _, _, s in sets:
        pts.extend(_set_points(s))
    for d in drawings:
        pts.extend(np.asarray(s) for batch in d.strips for s in batch if len(s))
        for disc in d.discs:
            disc = np.asarray(disc).reshape(-1, 3)
            for sign in (-1.0, 1.0):
                pts.append(disc[:, :2] + sign * disc[:, 2:3])
    xy = np.concatenate(pts) * 1e3
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    ys = list(xy[:, 1]) + [dy * 1e3 for dy in planes.values()]
    return float(xy[:, 0].min()), float(xy[:, 0].max()), float(min(ys)), float(max(ys))


def _plane_x(name: str, sets: Sequence[tuple[str, str, CurveSet | MeasuredSet]], names: _NameMap,
             bounds: tuple[float, float, float, float], plane_x: tuple[float, float] | None) -> tuple[float, float]:
    """A plane's x-extent [mm]: ``plane_x``, else the reach of its sweep's shapes and tips (all
    the shapes' if no sweep has its name), with a margin beyond the tips."""
    if plane_x is not None:
        return plane_x[0] * 1e3, plane_x[1] * 1e3
    own = [p for _, sw, s in sets if sw == names.part(name) for p in _set_points(s)]
    own = [p for p in own if len(p)]
    if own:
        x = np.concatenate(own)[:, 0] * 1e3
        x = x[np.isfinite(x)]
        lo, hi = float(x.min()), float(x.max())
    else:
        lo, hi = bounds[0], bounds[1]
    return lo, hi + 0.08 * max(hi - lo, 10.0)


def _rounded(v: Any) -> Any:
    if isinstance(v, float) and math.isfinite(v) and v != 0.0:
        return float(f"{v:.{PROPERTY_DIGITS}g}")
    return v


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
