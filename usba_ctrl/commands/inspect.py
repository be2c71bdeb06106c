"""``usba-ctrl inspect RUN.rrd``: what a rerun recording holds, read back from the file."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from ..errors import UsageError
from .common import emit_json, progress

if TYPE_CHECKING:
    from ..output.recording import RecordingContents

HELP = ("report the entities, archetypes, row counts and timeline ranges of a rerun recording (.rrd), "
        "and the views of its blueprint")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """``RUN.rrd``, ``--export OUT.csv``, ``--json``."""
    p.add_argument("recording", metavar="RUN.rrd", help="a rerun recording (e.g. written by --log)")
    p.add_argument(
        "--export", metavar="OUT.csv",
        help="write the recording's tips, forces and scalars as CSV: model,sweep,row then the experiment-log columns",
    )
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")


def summary(contents: RecordingContents) -> dict[str, object]:
    """The JSON object of ``inspect --json`` (without ``export_csv``, which ``run`` adds)."""
    return contents.public()


def run(args: argparse.Namespace) -> int:
    """Read the recording, print the report, optionally export CSV."""
    from ..output.recording import export_csv, read_recording

    try:
        contents = read_recording(args.recording)
    except FileNotFoundError:
        raise UsageError(f"{args.recording}: no such file") from None

    exported = None
    if args.export:
        if contents.run is None or not (contents.curves or contents.measured):
            raise UsageError(f"{args.recording} holds no usba-ctrl curves or measurements to export")
        try:
            exported = export_csv(contents, args.export)
        except OSError as exc:
            raise UsageError(f"cannot write {args.export}: {exc.strerror or exc}") from None

    if args.json:
        out = summary(contents)
        out["export_csv"] = None if exported is None else str(exported)
        emit_json(out)
    else:
        print(format_report(contents))
        if exported is not None:
            progress(f"wrote {exported}")
    return 0


def format_report(c: RecordingContents) -> str:
    """The readable report: a header, then one line per entity."""
    lines = [
        f"{c.path}: rerun recording (application {c.application_id}, recording {c.recording_id}), "
        f"default blueprint: {'yes' if c.has_blueprint else 'no'}",
    ]
    if c.run is not None:
        lines.append(f"run: {c.run}")
    if c.properties:
        lines.append("properties: " + ", ".join(f"{k}={v}" for k, v in c.properties.items()))
    if c.timelines:
        lines.append("timelines: " + ", ".join(f"{k} {lo}..{hi}" for k, (lo, hi) in c.timelines.items()))
    if c.curves or c.measured:
        models = sorted({s.model for s in c.curves})
        sweeps = list(dict.fromkeys([s.sweep for s in c.curves] + [m.sweep for m in c.measured]))
        lines.append(f"models: {', '.join(models) or '-'}; measured sweeps: {len(c.measured)}; sweeps: {', '.join(sweeps)}")
    if c.planes:
        lines.append("contact planes: " + ", ".join(f"{k} (dy {v * 1e3:g} mm)" for k, v in c.planes.items()))
    for note in c.notes:
        lines.append(f"note: {note}")
    if c.blueprint is not None:
        panel = c.blueprint["time_panel"]
        lines.append(f"blueprint: opens on {panel['timeline']} at {panel['fps']} steps/s; views:")
        for v in c.blueprint["views"]:
            span = {True: ", whole timeline", False: ", part of the timeline", None: ""}[v["whole_timeline"]]
            where = f" (tab of {v['container']})" if v["tab"] else ""
            lines.append(f"  {v['class']} {v['name']!r} at {v['origin']}{span}{where}")
    lines.append("")
    tl = list(c.timelines)
    head = ["entity", "archetypes", "rows", "static", *tl]
    table = [head]
    for e in c.entities:
        ranges = [f"{e.timelines[t][0]}..{e.timelines[t][1]}" if t in e.timelines else "-" for t in tl]
        table.append([e.path, ", ".join(e.archetypes) or "(untyped)", str(e.rows), str(e.static_rows), *ranges])
    widths = [max(len(r[i]) for r in table) for i in range(len(head))]
    right = {2, 3}
    for r in table:
        cells = [r[i].rjust(widths[i]) if i in right else r[i].ljust(widths[i]) for i in range(len(head))]
        lines.append("  ".join(cells).rstrip())
    lines.append(f"{len(c.entities)} entities")
    return "\n".join(lines)
