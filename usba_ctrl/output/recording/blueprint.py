"""How the viewer shows a recording: the sets' styles, the 2-D view's frame and the default blueprint.

Styles: one colour per sweep (a qualitative palette, Tableau 10 without its grey); a model is a
shade of its sweep's colour with a line width of its own (the first model dark and thin, the
last light and thick); measured values are points in the sweep's colour, a marker per sweep.

The 2-D view is in the actuator's frame, in mm with +y up: its origin is ``/<run>``, which
carries ``ViewCoordinates`` (right, up). rerun before 0.46 draws every 2-D view y down and reads
no ``ViewCoordinates`` there, so with such an SDK ``/<run>`` carries a Transform3D of scale
(1, −1, 1) instead and the view's origin is ``/`` (hover positions then read y negated).

The default blueprint (:func:`default_blueprint`):

- a run with sweeps: the 2-D view of shapes, tips, planes and drawings (every row up to the
  time cursor, so a sweep grows into its family of curves) above the summary text, beside one
  time-series tab per quantity, measured and model series together;
- a single state (every set one row: ``solve``, ``inverse``, a grasp at one pressure): the 2-D
  view beside tabs that open on the summary.

Every time-series view spans the whole timeline (its x range and its data range are infinite
at both ends), with its legend in a corner its data leave empty (none if no corner is free:
the summary's colour key tells the series apart); the time panel plays the recording through in
about :data:`PLAYBACK_S` seconds. The rerun 0.46 blueprint has no time
cursor and no play state (0.41 had ``play_state``, which is set to ``following`` there): a
viewer opens a file at the start of the timeline and plays it through, and stops at its end.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .types import MEASURED, SERIES, SUMMARY, unique

PALETTE: tuple[tuple[str, tuple[int, int, int]], ...] = (
    ("blue", (31, 119, 180)), ("orange", (255, 127, 14)), ("green", (44, 160, 44)), ("red", (214, 39, 40)),
    ("purple", (148, 103, 189)), ("brown", (140, 86, 75)), ("pink", (227, 119, 194)), ("olive", (188, 189, 34)),
    ("cyan", (23, 190, 207)),
)
"""The sweeps' colours in turn (name, RGB)."""
NEUTRAL = (127, 127, 127)
PLANE_COLOUR = (105, 105, 105)
MARKERS = ("circle", "diamond", "square", "up", "down", "cross", "plus", "left", "right", "asterisk")
"""The measured points' markers, one per sweep in turn."""
PLAYBACK_S = 10.0
"""How long the time panel takes to play a recording through [s]."""
MEASURED_RADIUS_UI = 5.0
TIP_RADIUS_UI = 3.0
MEASURED_MARKER_SIZE = 4.0
SINGLE_MARKER_SIZE = 10.0
"""The marker size of a series of one point (a single state), which a line would not show."""
HIDDEN_SCALARS = ("pressure_kpa",)
"""Scalars recorded but given no time-series view (the pressure is the timeline itself)."""
_SERIES_FIRST = (
    "holding_force_n", "max_contact_force_n", "normal_force_n", "tangential_force_n", "resistance_n",
    "tip_x_mm", "tip_y_mm", "tip_angle_deg", "force_n", "contact_angle_deg", "length_mm",
    "tip_error_mm", "force_error_n",
)
_CORNERS = ("LeftTop", "RightTop", "LeftBottom", "RightBottom")


@dataclass(frozen=True)
class Style:
    """How one set is drawn: its colour (RGB), line width and point radius [UI points], the
    marker of its points in a plot, and the words the colour key uses for it."""

    colour: tuple[int, int, int]
    line_width: float
    point_radius: float
    marker: str
    words: str


@dataclass(frozen=True)
class Tab:
    """One time-series view: a quantity ``name`` on ``timeline``, the entity paths of its series
    and the legend's corner (``None``: no legend)."""

    name: str
    timeline: str
    paths: tuple[str, ...]
    legend: str | None


@dataclass(frozen=True)
class Layout:
    """What :func:`default_blueprint` lays out.

    Parameters
    ----------
    run_p : the run's entity-path part
    models : the models' parts (their scalars are left out of the 2-D view)
    tabs : the time-series views, in order
    timeline : the timeline the time panel opens on
    timelines : every timeline of the recording (the views' time ranges cover them all)
    fps : the time panel's playback rate [steps per second]
    bounds : the 2-D view's (x min, x max, y min, y max) [mm]
    single_state : every set has one row (the tabs open on the summary)
    summary : whether the recording has a summary text
    """

    run_p: str
    models: tuple[str, ...]
    tabs: tuple[Tab, ...]
    timeline: str
    timelines: tuple[str, ...]
    fps: float
    bounds: tuple[float, float, float, float]
    single_state: bool
    summary: bool


# ---------------------------------------------------------------- styles


def shaded(colour: Sequence[int], amount: float) -> tuple[int, int, int]:
    """``colour`` towards black (``amount`` < 0) or white (> 0), by ``|amount|`` of the way."""
    c = np.asarray(colour, dtype=float)
    out = c * (1.0 + amount) if amount < 0 else c + (255.0 - c) * amount
    r, g, b = (int(round(v)) for v in np.clip(out, 0, 255))
    return (r, g, b)


def model_shades(n: int) -> list[tuple[float, float, str]]:
    """For ``n`` models in order: (shade, line width [UI points], words for the key)."""
    if n == 1:
        return [(0.0, 2.0, "line")]
    out = []
    for i in range(n):
        t = i / (n - 1)
        amount = -0.35 + 0.65 * t
        tone = "dark shade" if amount < -0.1 else "light shade" if amount > 0.1 else "the sweep's colour"
        width = 1.5 + 2.0 * t
        thickness = "thin" if t < 0.34 else "thick" if t > 0.66 else "medium"
        out.append((amount, width, f"{tone}, {thickness} line"))
    return out


def sweep_colours(sweeps: Sequence[str]) -> dict[str, tuple[str, tuple[int, int, int]]]:
    """sweep → (colour name, RGB), the palette in turn over the sweeps in order."""
    return {s: PALETTE[i % len(PALETTE)] for i, s in enumerate(unique(list(sweeps)))}


def set_styles(keys: Sequence[tuple[str, str]]) -> dict[tuple[str, str], Style]:
    """(model part, sweep part) → :class:`Style`, for the sets in recording order."""
    sweeps = unique([s for _, s in keys])
    colours = sweep_colours(sweeps)
    models = unique([m for m, _ in keys if m != MEASURED])
    shades = dict(zip(models, model_shades(len(models)), strict=True)) if models else {}
    out = {}
    for m, s in keys:
        colour = colours[s][1]
        if m == MEASURED:
            marker = MARKERS[sweeps.index(s) % len(MARKERS)]
            out[(m, s)] = Style(colour, 2.0, MEASURED_RADIUS_UI, marker, f"{marker} markers in the sweep's colour")
        else:
            amount, width, words = shades[m]
            out[(m, s)] = Style(shaded(colour, amount), width, TIP_RADIUS_UI, "circle", words)
    return out




# ---------------------------------------------------------------- rerun's capabilities


@functools.cache
def _rerun_at_least(major: int, minor: int) -> bool:
    import rerun as rr

    try:
        v = tuple(int(x) for x in str(rr.__version__).split(".")[:2])
    except ValueError:
        return False
    return v >= (major, minor)


def viewer_draws_y_up() -> bool:
    """Whether this rerun's 2-D views follow ``ViewCoordinates`` (rerun ≥ 0.46): then the view
    shows the actuator's frame as it is, else ``/<run>`` flips y."""
    return _rerun_at_least(0, 46)


def _accepts(cls: Any, name: str) -> bool:
    return name in inspect.signature(cls).parameters


def frame_archetype() -> Any:
    """The static archetype of ``/<run>`` that makes the 2-D view show +y up."""
    import rerun as rr

    if viewer_draws_y_up():
        return rr.ViewCoordinates.RUB
    return rr.Transform3D(scale=[1.0, -1.0, 1.0])


def spatial_origin(run_p: str) -> str:
    """The 2-D view's origin: the run itself, or ``/`` above the flip of old viewers."""
    return f"/{run_p}" if viewer_draws_y_up() else "/"


def playback_fps(lo: int, hi: int) -> float:
    """Sequence steps per second that play ``lo..hi`` through in about :data:`PLAYBACK_S` s."""
    return max(1.0, float(hi - lo) / PLAYBACK_S)


# ---------------------------------------------------------------- the tabs


def legend_corner(series: Sequence[np.ndarray], x_range: tuple[float, float], labels: Sequence[str]) -> str | None:
    """The corner of a plot its ``series`` ((n, 2) arrays of x, y) leave empty for a legend of
    ``labels`` (one line per series), or ``None`` (no legend) when every corner would cover data.

    The plot is taken as about 640 × 700 points (a tab beside the 2-D view), a legend line as
    21 points tall and 6.6 points a character wide; the y range is the data's (as the viewer
    autoscales), the x range ``x_range``; lines between points count as well as the points.
    """
    height = (12 + 21 * len(labels)) / 700
    width = (36 + 6.6 * max((len(t) for t in labels), default=0)) / 640
    if height > 0.9 or width > 0.9:
        return None
    pts = []
    for s in series:
        s = s[np.all(np.isfinite(s), axis=1)]
        if len(s) > 1:  # sample the segments as well as the points
            t = np.linspace(0.0, 1.0, 9)[:-1, None, None]
            seg = s[:-1][None] + t * (s[1:] - s[:-1])[None]
            pts.append(np.concatenate([seg.reshape(-1, 2), s[-1:]]))
        elif len(s):
            pts.append(s)
    if not pts:
        return _CORNERS[0]
    xy = np.concatenate(pts)
    x0, x1 = x_range
    y0, y1 = float(xy[:, 1].min()), float(xy[:, 1].max())
    u = (xy[:, 0] - x0) / (x1 - x0) if x1 > x0 else np.full(len(xy), 0.5)
    v = (xy[:, 1] - y0) / (y1 - y0) if y1 > y0 else np.full(len(xy), 0.5)
    boxes = {
        "LeftTop": (u <= width) & (v >= 1 - height),
        "RightTop": (u >= 1 - width) & (v >= 1 - height),
        "LeftBottom": (u <= width) & (v <= height),
        "RightBottom": (u >= 1 - width) & (v <= height),
    }
    best = min(_CORNERS, key=lambda c: int(np.count_nonzero(boxes[c])))
    return best if np.count_nonzero(boxes[best]) <= 0.005 * len(xy) else None


def order_tabs(names: Sequence[str]) -> list[str]:
    """Quantities in the order of their tabs: forces of a grasp, then tips, angles, forces,
    lengths, then errors, then the rest by name."""
    first = {n: i for i, n in enumerate(_SERIES_FIRST)}
    return sorted(unique(list(names)), key=lambda n: (first.get(n, len(first)), n))


# ---------------------------------------------------------------- the blueprint


def default_blueprint(layout: Layout) -> Any:
    """The blueprint of :class:`Layout` (see the module's docstring)."""
    import rerun as rr
    import rerun.blueprint as rrb

    run = f"/{layout.run_p}"
    inf = rrb.TimeRangeBoundary.infinite()
    x_lo, x_hi, y_lo, y_hi = layout.bounds
    pad = 0.06 * max(x_hi - x_lo, y_hi - y_lo, 1.0)
    y_range = [y_lo - pad, y_hi + pad] if viewer_draws_y_up() else [-(y_hi + pad), -(y_lo - pad)]
    spatial_kw: dict[str, Any] = {}
    if _accepts(rrb.Spatial2DView, "rulers"):
        spatial_kw["rulers"] = rrb.Rulers(True, name_x="x [mm]", name_y="y [mm]")
    spatial = rrb.Spatial2DView(
        name="shapes, tips and contact planes [mm]",
        origin=spatial_origin(layout.run_p),
        contents=[f"+ {run}/**", f"- {run}/{SUMMARY}", f"- {run}/{SERIES}/**"]
        + [f"- {run}/{m}/scalars/**" for m in layout.models],
        visual_bounds=rrb.VisualBounds2D(x_range=[x_lo - pad, x_hi + pad], y_range=y_range),
        time_ranges=[rrb.VisibleTimeRange(t, start=inf, end=rrb.TimeRangeBoundary.cursor_relative())
                     for t in layout.timelines],
        **spatial_kw,
    )
    whole = [rrb.VisibleTimeRange(t, start=inf, end=inf) for t in layout.timelines]
    plots = [
        rrb.TimeSeriesView(
            name=tab.name, origin=run, contents=list(tab.paths),
            axis_x=rrb.TimeAxis(view_range=rr.TimeRange(start=inf, end=inf)),
            time_ranges=whole,
            plot_legend=rrb.PlotLegend(corner=tab.legend) if tab.legend else rrb.PlotLegend(visible=False),
        )
        for tab in layout.tabs
    ]
    text = [rrb.TextDocumentView(name="summary and colour key", origin=f"{run}/{SUMMARY}")] if layout.summary else []
    if layout.single_state:
        tabs = text + plots
        right = [rrb.Tabs(*tabs, active_tab=0, name="summary and plots")] if tabs else []
        root = rrb.Horizontal(spatial, *right, column_shares=[1, 1][: 1 + len(right)])
    else:
        left = rrb.Vertical(spatial, *text, row_shares=[5, 2]) if text else spatial
        right = [rrb.Tabs(*plots, active_tab=0, name="plots")] if plots else []
        root = rrb.Horizontal(left, *right, column_shares=[3, 2][: 1 + len(right)])
    panel_kw: dict[str, Any] = {}
    if _accepts(rrb.TimePanel, "play_state"):  # rerun < 0.46: open at the end
        panel_kw["play_state"] = "following"
    time_panel = rrb.TimePanel(state="collapsed", timeline=layout.timeline, fps=layout.fps, playback_speed=1.0,
                               loop_mode="off", **panel_kw)
    return rrb.Blueprint(root, time_panel, rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"), collapse_panels=False)


def tab_series(scalars: Mapping[str, list[tuple[str, str, np.ndarray]]], timeline: Mapping[str, str],
               x_range: Mapping[str, tuple[float, float]]) -> tuple[Tab, ...]:
    """The tabs of ``scalars`` (quantity → its series as (entity path, label, (n, 2) x–y
    points)), each on ``timeline[name]`` over ``x_range[timeline]``, in :func:`order_tabs` order."""
    out = []
    for name in order_tabs([n for n in scalars if n not in HIDDEN_SCALARS]):
        series = scalars[name]
        t = timeline[name]
        corner = legend_corner([xy for _, _, xy in series], x_range[t], [label for _, label, _ in series])
        out.append(Tab(name, t, tuple(p for p, _, _ in series), corner))
    return tuple(out)
