"""The summary text of a recording (markdown, ``/<run>/summary``): the command, the figures it
printed, the colour key of the views, then the command's arguments and the actuator."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .types import RunSummary

ACTUATOR_KEYS: tuple[tuple[str, str], ...] = (
    ("l0_mm", "L0 [mm]"), ("e0_mm", "e0 [mm]"), ("a_in_mm2", "A_in [mm²]"), ("density_kg_m3", "density [kg/m³]"),
    ("ei_nm2", "EI [N·m²]"), ("ea_n", "EA [N]"),
)
"""The actuator's run properties (:func:`~.write.actuator_properties`) and how the key names them."""


@dataclass(frozen=True)
class KeyEntry:
    """One line of the colour key: what is drawn (``name``), its colour name and RGB (``None``:
    it varies, e.g. with the sweep), and how."""

    name: str
    colour: str
    rgb: tuple[int, int, int] | None
    how: str


def value_text(v: Any) -> str:
    """A figure as text: floats to 6 significant digits, short lists joined, ``-`` for none."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (list, tuple)):
        if len(v) <= 8 and all(not isinstance(x, (list, tuple, dict)) for x in v):
            return ", ".join(value_text(x) for x in v) or "-"
        return f"({len(v)} items)"
    if isinstance(v, dict):
        return f"({len(v)} entries)"
    return str(v).replace("|", "\\|").replace("\n", " ")


def flat_figures(figures: Mapping[str, Any]) -> list[tuple[str, str]]:
    """(name, text) of ``figures``, a nested mapping flattened one level (``params.w_n_per_m``)."""
    out = []
    for k, v in figures.items():
        if isinstance(v, dict) and v and all(not isinstance(x, (dict, list, tuple)) for x in v.values()):
            out.extend((f"{k}.{kk}", value_text(vv)) for kk, vv in v.items())
        else:
            out.append((str(k), value_text(v)))
    return out


def _table(head: tuple[str, str], rows: Sequence[tuple[str, str]]) -> list[str]:
    return [f"| {head[0]} | {head[1]} |", "|---|---|"] + [f"| {a} | {b} |" for a, b in rows]


def summary_markdown(
    run: str,
    summary: RunSummary | None,
    properties: Mapping[str, Any],
    key: Sequence[KeyEntry],
    notes: Sequence[str] = (),
) -> str:
    """The summary text of ``run``: its command and the figures it printed (from ``summary``),
    the colour key (``key``) and ``notes`` on reading the views, then the command's arguments
    (from ``summary``) and the actuator (from ``properties``)."""
    command = summary.command if summary is not None else str(properties.get("command", run))
    lines = [f"## usba-ctrl {command}", ""]
    if summary is not None and summary.figures:
        lines += ["### Results", ""] + _table(("figure", "value"), flat_figures(summary.figures)) + [""]
    if key:
        lines += ["### Colour key", "", "| drawn | colour |", "|---|---|"]
        lines += [f"| {e.name} | {e.colour}{'' if e.rgb is None else f' `{_hex(e.rgb)}`'}"
                  f"{', ' + e.how if e.how else ''} |" for e in key]
        lines.append("")
    lines += [f"- {n}" for n in notes] + ([""] if notes else [])
    if summary is not None and summary.arguments:
        lines += ["### Arguments", ""]
        lines += _table(("argument", "value"), [(f"`{k}`", value_text(v)) for k, v in summary.arguments.items()]) + [""]
    act = [(label, value_text(properties[k])) for k, label in ACTUATOR_KEYS if k in properties]
    if act:
        lines += ["### Actuator", ""] + _table(("parameter", "value"), act) + [""]
    return "\n".join(lines).rstrip() + "\n"


def _hex(c: Sequence[int]) -> str:
    return "#" + "".join(f"{int(v):02x}" for v in c[:3])
