"""Reading a recording back: its entities and, where it follows the layout, the sets (SI),
its summary text and its default blueprint (:mod:`.read_blueprint`).

:func:`read_recording` reads a file with ``rerun.chunk.RrdReader`` (rerun-sdk 0.41 has no
``rerun.dataframe``) and returns a :class:`~.types.RecordingContents`.
"""

from __future__ import annotations

import math
import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import UsageError
from .read_blueprint import read_blueprint
from .types import MEASURED, SUMMARY, CurveSet, EntityInfo, MeasuredSet, RecordingContents, unique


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
            blueprints = reader.blueprints()
            if not stores:
                raise UsageError(f"{p} holds no rerun recording")
            chunks = [ch.to_record_batch() for ch in reader.stream(store=stores[0])]
            blueprint = read_blueprint(reader, blueprints[0]) if blueprints else None
        except (RuntimeError, OSError) as exc:
            raise UsageError(f"{p} is not a readable rerun recording ({' '.join(str(exc).split())})") from None
    notes = tuple(unique([" ".join(str(w.message).split()) for w in caught]))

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

    runs = unique([k.split("/")[1] for k in ents if k.count("/") >= 1 and k.split("/")[1] and not k.startswith("/__")])
    run = runs[0] if len(runs) == 1 else None
    curves: list[CurveSet] = []
    measured: list[MeasuredSet] = []
    planes: dict[str, float] = {}
    sweeps: dict[str, dict[str, Any]] = {}
    summary = None
    if run is not None:
        _parse_layout(run, list(ents), data, curves, measured, planes, sweeps)
        text = data.get(f"/{run}/{SUMMARY}", {}).get("TextDocument:text")
        summary = _first_value(text[-1][2]) if text else None
    return RecordingContents(
        path=p,
        application_id=stores[0].application_id,
        recording_id=stores[0].recording_id,
        entities=entities,
        timelines=dict(sorted(timelines.items())),
        properties=properties,
        run=run,
        curves=tuple(curves),
        measured=tuple(measured),
        planes=planes,
        sweeps=sweeps,
        summary=summary,
        blueprint=blueprint,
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
