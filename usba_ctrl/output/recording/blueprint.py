"""How the viewer shows a recording: the default blueprint and the sets' colours and widths.

The default blueprint opens a 2-D view of shapes, tips and planes (showing every row up to
the time cursor, so a sweep appears as its family of curves) beside one time-series view per
scalar name, on the ``pressure_pa`` timeline (``row`` for a single solve).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from .types import MEASURED, TIMELINES, unique

_PALETTE = {
    "base": (31, 119, 180),
    "augmented": (255, 127, 14),
    "proposed": (214, 39, 40),
    "cbt": (148, 103, 189),
    "pcc": (44, 160, 44),
    MEASURED: (235, 235, 235),
}
_EXTRA_COLOURS = ((227, 119, 194), (188, 189, 34), (23, 190, 207), (140, 86, 75), (127, 127, 127))
PLANE_COLOUR = (150, 150, 150)
_SERIES_FIRST = ("tip_error_mm", "force_n", "force_error_n", "tip_y_mm", "tip_x_mm", "tip_angle_deg", "contact_angle_deg")
LINE_RADIUS_UI = 1.5
TIP_RADIUS_UI = 4.0
"""Line width and tip size in UI points (logged as negative radii)."""


def model_colours(models: Iterable[str]) -> dict[str, tuple[int, int, int]]:
    """model → its colour: the palette's for known models, then the extra colours in turn."""
    out: dict[str, tuple[int, int, int]] = {}
    extra = 0
    for m in unique(list(models)):
        if m in _PALETTE:
            out[m] = _PALETTE[m]
        else:
            out[m] = _EXTRA_COLOURS[extra % len(_EXTRA_COLOURS)]
            extra += 1
    return out


def default_blueprint(run_p: str, sets: Sequence[tuple[str, str, Any]], bounds: tuple[float, float, float, float],
                      plane_x: tuple[float, float], timeline: str) -> Any:
    """The blueprint of a run: a 2-D view of the run's entities and one time-series tab per scalar.

    ``sets`` are (model part, sweep part, set) as :func:`~.write.write_recording` logs them,
    ``bounds`` the data's (x min, x max, y min, y max) [mm], ``plane_x`` the planes' x-extent
    [mm] and ``timeline`` the one the time panel opens on.
    """
    import rerun.blueprint as rrb

    x_lo, x_hi = min(bounds[0], plane_x[0]), max(bounds[1], plane_x[1])
    y_lo, y_hi = bounds[2], bounds[3]
    pad = 0.08 * max(x_hi - x_lo, y_hi - y_lo, 1.0)
    # the run's root flips y (the 2-D view draws y down), so the view's bounds are in −y
    spatial = rrb.Spatial2DView(
        name="shapes, tips and contact planes [mm]",
        origin="/",
        contents=[f"+ /{run_p}/**"] + [f"- /{run_p}/{m}/scalars/**" for m in unique([m for m, _, _ in sets])],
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
