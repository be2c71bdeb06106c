"""A recording's default blueprint read back from the file: its layout, views and time panel.

:func:`read_blueprint` turns the blueprint store that ``RrdReader`` gives into plain data, so
that tests (and ``inspect --json``) see what the viewer will show without a viewer: each view's
class, name, origin and contents (its entity-path queries), its visible time ranges and x range
(time-series views), its legend, and where it sits in the layout.
"""

from __future__ import annotations

import uuid
from typing import Any

_CORNERS = {1: "LeftTop", 2: "RightTop", 3: "LeftBottom", 4: "RightBottom"}
_CONTAINERS = {1: "Tabs", 2: "Horizontal", 3: "Vertical", 4: "Grid"}
_PANELS = {1: "Hidden", 2: "Collapsed", 3: "Expanded"}
_LOOPS = {1: "Off", 2: "Selection", 3: "All"}
_PLAY = {1: "Paused", 2: "Playing", 3: "Following"}


def read_blueprint(reader: Any, store: Any) -> dict[str, Any]:
    """The blueprint ``store`` of ``reader`` (a ``rerun.chunk.RrdReader``) as plain data.

    Returns
    -------
    ``{"layout": <node>, "views": [<view>, ...], "time_panel": {...}, "panels": {...}}``: a
    node is ``{"container": kind, "name", "shares", "active_tab", "contents": [<node>]}`` or
    ``{"view": id}``; views are in layout order, each ``{"id", "class", "name", "origin",
    "contents", "time_ranges", "x_range", "whole_timeline", "legend", "container", "tab",
    "active"}``, where a time range is ``{"start", "end"}`` of ``"infinite"``, ``"cursor"``
    (``"cursor+N"``) or an absolute time, ``x_range`` the time axis' range (time-series views)
    and ``whole_timeline`` whether the view spans the whole timeline; ``time_panel`` has the
    panel's ``timeline``, ``fps``, ``playback_speed``, ``loop_mode`` and ``state``.
    """
    ents: dict[str, dict[str, Any]] = {}
    for chunk in reader.stream(store=store):
        rb = chunk.to_record_batch()
        path = (rb.schema.metadata or {}).get(b"rerun:entity_path", b"/").decode()
        for f, col in zip(rb.schema, rb.columns, strict=True):
            if (f.metadata or {}).get(b"rerun:kind", b"").decode() != "data" or len(col) == 0:
                continue
            value = _last_cell(col)
            if value is not None:
                ents.setdefault(path, {})[f.name] = value
    views: list[dict[str, Any]] = []
    root = _first(ents.get("/viewport", {}).get("ViewportBlueprint:root_container"))
    layout = _node(ents, f"container/{_uuid(root)}", views, None) if root is not None else None
    panel = ents.get("/time_panel", {})
    time_panel = {
        "timeline": _first(panel.get("TimePanelBlueprint:timeline")),
        "fps": _first(panel.get("TimePanelBlueprint:fps")),
        "playback_speed": _first(panel.get("TimePanelBlueprint:playback_speed")),
        "loop_mode": _LOOPS.get(_first(panel.get("TimePanelBlueprint:loop_mode"))),
        "play_state": _PLAY.get(_first(panel.get("TimePanelBlueprint:play_state"))),
        "state": _PANELS.get(_first(panel.get("TimePanelBlueprint:state"))),
    }
    panels = {name: _PANELS.get(_first(ents.get(f"/{name}", {}).get("PanelBlueprint:state")))
              for name in ("blueprint_panel", "selection_panel")}
    return {"layout": layout, "views": views, "time_panel": time_panel, "panels": panels}


def _node(ents: dict[str, dict[str, Any]], ref: str, views: list[dict[str, Any]], parent: dict[str, Any] | None
          ) -> dict[str, Any]:
    kind, _, ident = ref.partition("/")
    if kind == "view":
        views.append(_view(ents, ident, parent))
        return {"view": ident}
    c = ents.get(f"/container/{ident}", {})
    node: dict[str, Any] = {
        "container": _CONTAINERS.get(_first(c.get("ContainerBlueprint:container_kind"))),
        "name": _first(c.get("ContainerBlueprint:display_name")),
        "shares": c.get("ContainerBlueprint:col_shares") or c.get("ContainerBlueprint:row_shares"),
        "active_tab": _first(c.get("ContainerBlueprint:active_tab")),
    }
    node["contents"] = [_node(ents, r, views, node) for r in c.get("ContainerBlueprint:contents") or []]
    return node


def _view(ents: dict[str, dict[str, Any]], ident: str, parent: dict[str, Any] | None) -> dict[str, Any]:
    base = f"/view/{ident}"
    v = ents.get(base, {})
    ranges = {r["timeline"]: {"start": r["start"], "end": r["end"]}
              for r in ents.get(f"{base}/VisibleTimeRanges", {}).get("VisibleTimeRanges:ranges") or []}
    axis = ents.get(f"{base}/TimeAxis", {}).get("TimeAxis:view_range")
    x_range = axis[0] if axis else None
    legend = ents.get(f"{base}/PlotLegend", {})
    cls = _first(v.get("ViewBlueprint:class_identifier"))
    whole = None
    if cls == "TimeSeries":
        infinite = {"start": "infinite", "end": "infinite"}
        whole = x_range == infinite and all(r == infinite for r in ranges.values())
    in_tabs = parent is not None and parent["container"] == "Tabs"
    return {
        "id": ident,
        "class": cls,
        "name": _first(v.get("ViewBlueprint:display_name")),
        "origin": _first(v.get("ViewBlueprint:space_origin")),
        "contents": list(ents.get(f"{base}/ViewContents", {}).get("ViewContents:query") or []),
        "time_ranges": ranges,
        "x_range": x_range,
        "whole_timeline": whole,
        "legend": None if not legend else {
            "corner": _CORNERS.get(_first(legend.get("PlotLegend:corner"))),
            "visible": _first(legend.get("PlotLegend:visible"), True),
        },
        "container": None if parent is None else parent["name"],
        "tab": in_tabs,
        "active": (not in_tabs) or parent["active_tab"] == f"view/{ident}",
    }


def _last_cell(col: Any) -> Any:
    """The last row of a component column: a list of values, time ranges decoded."""
    import pyarrow as pa

    if isinstance(col, pa.ChunkedArray):
        col = col.combine_chunks()
    row = col[len(col) - 1]
    if not row.is_valid:
        return None
    values = row.values
    t = values.type
    if pa.types.is_struct(t) and {f.name for f in t} >= {"start", "end"}:
        return [_time_range(values, i) for i in range(len(values))]
    if pa.types.is_struct(t) and {f.name for f in t} >= {"timeline", "range"}:
        ranges = values.field("range")
        names = values.field("timeline").to_pylist()
        return [{"timeline": n, **_time_range(ranges, i)} for i, n in enumerate(names)]
    return values.to_pylist()


def _time_range(struct: Any, i: int) -> dict[str, Any]:
    return {"start": _boundary(struct.field("start"), i), "end": _boundary(struct.field("end"), i)}


def _boundary(union: Any, i: int) -> Any:
    code = union.type_codes[i].as_py()
    child = list(union.type.type_codes).index(code)
    kind = union.type[child].name
    if kind == "Infinite":
        return "infinite"
    value = union.field(child)[union.offsets[i].as_py()].as_py()
    if kind == "CursorRelative":
        return "cursor" if value == 0 else f"cursor{value:+d}"
    return value


def _first(v: Any, default: Any = None) -> Any:
    if isinstance(v, list):
        return v[0] if v else default
    return default if v is None else v


def _uuid(raw: Any) -> str:
    return str(uuid.UUID(bytes=bytes(raw)))
