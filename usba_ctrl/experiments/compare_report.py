"""What ``compare`` shows: the tables, the markdown report, the figures like the paper's Figs. 13
and 18, and the rerun recording of every model side by side (:mod:`usba_ctrl.experiments.compare` computes
the comparison)."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import UsageError
from ..model.effects import to_public
from ..output.atomic import atomic_directory, write_text_atomic
from ..output.plots import finish_axes, new_figure, save_figure
from .compare import ComparisonResult
from .predict import ErrorFigure

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from ..output.recording import RunSummary
    from .logs import Sweep

__all__ = ["format_table", "lowest", "effects_note", "report_markdown", "write_report",
           "write_comparison_recording", "comparison_endpoints_figure", "comparison_forces_figure"]


def _fmt(v: float, spec: str) -> str:
    return format(v, spec) if math.isfinite(v) else "–"


def _cell(fig: ErrorFigure, factor: float, spec: str) -> str:
    """``"66.60 (42 rows)"``, or with rows left out ``"66.60 (41 rows, 1 left out)"``."""
    out = f" ({fig.rows} rows" + (f", {fig.left_out} left out)" if fig.left_out else ")")
    return _fmt(fig.value * factor, spec) + out


def _sweep_rows(result: ComparisonResult) -> list[tuple[str, str, str, list[str]]]:
    """(sweep label, quantity, measured rows, one cell per model) for the per-sweep table."""
    out = []
    names = list(result.models)
    for label, sw in result.sweeps():
        errs = [result.models[n].sweeps[label] for n in names]
        if sw.test == "free":
            if errs[0].tip_rows:
                out.append((label, "tip error [mm]", str(errs[0].tip_rows), [_cell(e.tip, 1e3, ".2f") for e in errs]))
        else:
            if errs[0].force_rows:
                out.append((label, "force error [N]", str(errs[0].force_rows),
                            [_cell(e.force, 1.0, ".4f") + (f" ({e.no_contact_rows} off)" if e.no_contact_rows else "")
                             for e in errs]))
            n_angle = errs[0].angle.rows + errs[0].angle.left_out
            if any(e.angle.rows for e in errs):
                out.append((label, "angle error [deg]", str(n_angle),
                            [_cell(e.angle, 180 / math.pi, ".2f") for e in errs]))
    return out


def format_table(result: ComparisonResult) -> str:
    """The human-readable tables of ``compare``: one line per model, then one per sweep.

    Every error shows the rows it is the mean over and the measured rows left out (no solution).
    """
    head = ["model", "EI N·m²", "EA N", "tip err mm", "force err N", "angle err deg", "no contact", "failed"]
    body = []
    for name, m in result.models.items():
        o = m.overall
        ea = f"{m.ea:.4g}" + ("*" if "ea" in m.fit.at_bound else "")
        ei = f"{m.ei:.4g}" + ("*" if "ei" in m.fit.at_bound else "")
        body.append([name, ei, ea, _cell(o.tip, 1e3, ".2f"), _cell(o.force, 1.0, ".4f"),
                     _cell(o.angle, 180 / math.pi, ".2f"), f"{o.no_contact_rows}/{o.force_rows}", str(o.failed_rows)])
    widths = [max(len(r[i]) for r in [head] + body) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))).rstrip()
             for r in [head] + body]
    rows = _sweep_rows(result)
    if rows:
        names = list(result.models)
        w = max(len(r[0]) for r in rows)
        cw = max([14] + [len(c) for r in rows for c in r[3]])
        lines.append("")
        lines.append(f"{'sweep':<{w}}  {'quantity':<17} {'rows':>8}  " + "  ".join(f"{n:>{cw}}" for n in names))
        for label, q, n, cells in rows:
            lines.append(f"{label:<{w}}  {q:<17} {n:>8}  " + "  ".join(f"{c:>{cw}}" for c in cells))
    notes = _notes(result)
    if notes:
        lines.append("")
        lines.extend(notes)
    return "\n".join(lines)


def lowest(result: ComparisonResult, measure: str) -> str | None:
    """The model with the lowest ``measure`` (``"tip_error"``, ``"force_error"``, ``"angle_error"``), or
    ``None`` if no model has a finite value."""
    finite = [(getattr(m, measure), n) for n, m in result.models.items() if math.isfinite(getattr(m, measure))]
    return min(finite)[1] if finite else None


def _ranking(result: ComparisonResult) -> str:
    parts = []
    for measure, text in (("tip_error", "tip error"), ("force_error", "force error"), ("angle_error", "angle error")):
        best = lowest(result, measure)
        if best is not None:
            parts.append(f"{text}: {best}")
    return "lowest " + ", ".join(parts) if parts else ""


def effects_note(result: ComparisonResult) -> str:
    """One line on the physics the proposed model carries beyond the paper's base model."""
    if "proposed" not in result.models:
        return ""
    if not result.proposed_effects:
        d = result.discovery
        return ("proposed: the base model (the discrepancy workflow names no missing effect on this log)"
                if d is not None else "proposed: the base model (no effect; discovery not run)")
    parts = ", ".join(f"{n} ({', '.join(f'{k} = {v:.4g}' for k, v in to_public(n, dict(p)).items())})"
                      for n, p in result.proposed_effects.items())
    where = "named by the discrepancy workflow on this log" if result.effects_source == "discover" else "given with the actuator"
    d = result.discovery
    if result.effects_source == "discover" and d is not None and d.verdict == "unexplained":
        where += " (verdict unexplained: even with them the model does not fit this log within the noise)"
    return f"proposed: base model + {parts}, {where}"


def _notes(result: ComparisonResult) -> list[str]:
    ranking, effects = _ranking(result), effects_note(result)
    notes = [ranking] if len(result.models) > 1 and ranking else []
    if effects:
        notes.append(effects)
    for name, m in result.models.items():
        if m.fit.at_bound:
            which = " and ".join(p.upper() for p in m.fit.at_bound)
            notes.append(f"* {name}: {which} ended on the bound of the search: the model cannot fit the "
                         "zero-load sweep with a finite value there")
        if not m.fit.success:
            notes.append(f"{name}: the stiffness fit did not converge ({m.fit.message})")
        o = m.overall
        if o.no_contact_rows:
            notes.append(f"{name}: the tip does not reach the plane at {o.no_contact_rows} of {o.force_rows} "
                         "contact rows; they count a force of 0 N")
        if o.failed_rows:
            out = [f"{fig.left_out} of the {what} error's {fig.rows + fig.left_out}"
                   for fig, what in ((o.tip, "tip"), (o.force, "force"), (o.angle, "angle")) if fig.left_out]
            notes.append(f"{name}: no solution at {o.failed_rows} row(s)"
                         + (f"; left out: {', '.join(out)} rows" if out else ""))
    return notes


PAPER_TIP_ERRORS_MM = {"50 g": {"cbt": 116.2, "pcc": 63.5, "proposed": 21.4},
                       "100 g": {"cbt": 94.0, "pcc": 82.8, "proposed": 22.1}}
"""Mean end-point errors the paper reports (§6.2; its own bench, for reference only)."""


def report_markdown(result: ComparisonResult, figures: Sequence[str] = ()) -> str:
    """The markdown report (``compare.md``): definitions, the tables, the figures."""
    names = list(result.models)
    out = [
        "# Proposed model vs CBT and PCC",
        "",
        f"Log: `{result.log.path}` ({len(result.log)} rows, {len(result.sweep_labels)} sweeps). "
        f"Each model identifies its own EI and EA on the {result.identification_rows} zero-load rows in a horizontal "
        "plane by weighted least squares (tip x, y, length: σ = 1 mm; bend angle: σ = 0.5°), then runs at the "
        "logged pressures." + (" The proposed model also carries the effect named by the discrepancy workflow, at "
                               "the value it fits on this whole log (in-sample)." if result.effects_source == "discover"
                               else ""),
        "",
        "Tip error: mean distance between measured and model tip over the free rows with a measured tip. "
        "Force error: mean |model − measured| force over the contact rows with a measured force; a model "
        "whose tip does not reach the plane counts 0 N there. Angle error: mean |model − measured| contact "
        "angle over the rows where the model is in contact. Each error gives the rows it is the mean over and "
        "the measured rows left out because the model could not compute them.",
        "",
        "| model | EI [N·m²] | EA [N] | tip error [mm] | force error [N] | angle error [deg] | rows off the plane | failed rows |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, m in result.models.items():
        o = m.overall
        ei = f"{m.ei:.4g}" + (" (bound)" if "ei" in m.fit.at_bound else "")
        ea = f"{m.ea:.4g}" + (" (bound)" if "ea" in m.fit.at_bound else "")
        out.append(f"| {name} | {ei} | {ea} | {_cell(o.tip, 1e3, '.2f')} | {_cell(o.force, 1.0, '.4f')} | "
                   f"{_cell(o.angle, 180 / math.pi, '.2f')} | {o.no_contact_rows}/{o.force_rows} | {o.failed_rows} |")
    rows = _sweep_rows(result)
    if rows:
        out += ["", "## Per sweep", "", "| sweep | quantity | rows | " + " | ".join(names) + " |",
                "|---|---|---:|" + "---:|" * len(names)]
        out += [f"| {label} | {q} | {n} | " + " | ".join(cells) + " |" for label, q, n, cells in rows]
    notes = _notes(result)
    if notes:
        out += ["", "## Notes", ""] + [f"- {n.removeprefix('* ')}" for n in notes]
    if figures:
        out += ["", "## Figures", ""] + [f"![{Path(f).stem}]({Path(f).name})" for f in figures]
    out += ["", "For reference, the paper (§6.2, its own bench) reports mean end-point errors of "
            "CBT 116.2 mm and PCC 63.5 mm (50 g), CBT 94 mm and PCC 82.8 mm (100 g), and 21.4 mm / 22.1 mm "
            "for its model.", ""]
    return "\n".join(out)


def write_report(result: ComparisonResult, directory: str | os.PathLike[str]) -> list[Path]:
    """Write ``fig13_endpoints.png``, ``fig18_forces.png`` (where the log has such sweeps) and
    ``compare.md`` as the folder ``directory``. Returns the paths.

    The folder is built aside and replaces an existing one whole only once complete
    (:func:`~usba_ctrl.output.atomic.atomic_directory`): a failed run leaves the old report as it
    was. Inside an enclosing ``atomic_directory`` the files join that folder instead."""
    final = Path(directory)
    if final.exists() and not final.is_dir():
        raise UsageError(f"{final}: exists and is not a directory")
    names: list[str] = []
    with atomic_directory(final) as d:
        for fname, make in (("fig13_endpoints.png", comparison_endpoints_figure),
                            ("fig18_forces.png", comparison_forces_figure)):
            fig = make(result)
            if fig is not None:
                save_figure(fig, d / fname)
                names.append(fname)
        write_text_atomic(d / "compare.md", report_markdown(result, list(names)))
        names.append("compare.md")
    return [final / n for n in names]


# --------------------------------------------------------------------------------------------
# recording
# --------------------------------------------------------------------------------------------


def write_comparison_recording(result: ComparisonResult, path: str | os.PathLike[str], run: str = "compare", *,
                               summary: RunSummary | None = None) -> Path:
    """A rerun recording of every model's shapes side by side (``/<run>/<model>/...``), with the
    measured values and the contact planes: one ``CurveSet`` per (model, sweep); ``summary``
    goes into its summary text."""
    from ..output.recording import (
        CurveSet,
        MeasuredSet,
        actuator_properties,
        curves_from_equilibria,
        measured_from_rows,
        sweep_conditions,
        write_recording,
    )

    curves: list[CurveSet] = []
    measured: list[MeasuredSet] = []
    planes: dict[str, float] = {}
    sweeps: dict[str, dict[str, Any]] = {}
    for label, sw in result.sweeps():
        rows = list(sw.rows)
        sweeps[label] = sweep_conditions(rows[0].condition(), test=sw.test)
        if rows[0].contact_dy is not None:
            planes[label] = rows[0].contact_dy
        m = measured_from_rows(label, rows)
        if np.any(np.isfinite(m.tips)) or m.scalars:
            measured.append(m)
        for name, mc in result.models.items():
            preds = [mc.predictions[r.index] for r in rows]
            tip_err = [math.hypot(p.result.tip_x - r.tip_x, p.result.tip_y - r.tip_y) * 1e3
                       if p.ok and r.test == "free" and r.has_tip else math.nan for p, r in zip(preds, rows)]
            force_err = [abs((p.result.force if p.ok and p.result.force is not None else 0.0) - r.force)
                         if r.test == "contact" and r.force is not None and (p.ok or p.no_solution) else math.nan
                         for p, r in zip(preds, rows)]
            extra = {n: np.array(v) for n, v in (("tip_error_mm", tip_err), ("force_error_n", force_err))
                     if np.any(np.isfinite(v))}
            curves.append(curves_from_equilibria(name, label, [p.result for p in preds], rows=[r.index for r in rows],
                                                 pressure_pa=[r.pressure for r in rows], scalars=extra))
    props: dict[str, Any] = {"command": "compare", "log": str(result.log.path)}
    props.update({k: v for k, v in actuator_properties(result.actuator).items() if k not in ("ei_nm2", "ea_n")})
    if result.proposed_effects:
        props["proposed_effects"] = effects_note(result)
    for name, mc in result.models.items():
        props[f"{name}_ei_nm2"] = mc.ei
        props[f"{name}_ea_n"] = mc.ea
        for key, fig, f in (("tip_error_mm", mc.overall.tip, 1e3), ("force_error_n", mc.overall.force, 1.0)):
            if math.isfinite(fig.value):
                props.update({f"{name}_{k}": v for k, v in fig.public(key, f).items()})
    return write_recording(path, run, curves, measured, planes, sweeps=sweeps, properties=props, summary=summary)


# ---------------------------------------------------------------- compare (paper Figs. 13 and 18)

_MODEL_COLOURS = {"proposed": "#d62728", "pcc": "#2ca02c", "cbt": "#9467bd", "measured": "black"}
_LINESTYLES = ("-", "--", ":", "-.")
_LETTERS = "abcdefghijklmnopqrstuvwxyz"


def _model_label(result: ComparisonResult, name: str) -> str:
    if name == "proposed" and result.proposed_effects:
        return "proposed + " + " + ".join(result.proposed_effects)
    return name


def _comparison_axes(n_panels: int) -> tuple[Figure, list[Axes]]:
    ncols = min(n_panels, 3)
    nrows = -(-n_panels // ncols)
    fig, axes = new_figure(ncols, nrows, size=(4.6 * ncols, 4.0 * nrows))
    for ax in axes[n_panels:]:
        ax.set_visible(False)
    return fig, axes[:n_panels]


def _endpoint_sweeps(result: ComparisonResult) -> list[tuple[str, Sweep]]:
    """The free sweeps with a measured tip: the loaded ones (all free ones if none is loaded)."""
    free = [(label, sw) for label, sw in result.sweeps() if sw.test == "free" and any(r.has_tip for r in sw.rows)]
    loaded = [(label, sw) for label, sw in free if sw.rows[0].load > 0 or sw.rows[0].gravity_dir is not None]
    return loaded or free


def comparison_endpoints_figure(result: ComparisonResult) -> Figure | None:
    """Fig. 13: each model's end points against the measured ones per free loaded sweep, and the
    tip error against pressure; ``None`` without such sweeps."""
    from .predict import tip_distances

    sweeps = _endpoint_sweeps(result)
    if not sweeps:
        return None
    fig, axes = _comparison_axes(len(sweeps) + 1)
    for k, (label, sw) in enumerate(sweeps):
        ax = axes[k]
        rows = [r for r in sw.rows if r.has_tip]
        ax.plot([r.tip_x * 1e3 for r in rows], [r.tip_y * 1e3 for r in rows], "o",
                color=_MODEL_COLOURS["measured"], mfc="none", label="measured")
        for name, m in result.models.items():
            preds = [m.predictions[r.index] for r in sw.rows]
            xy = np.array([(p.result.tip_x * 1e3, p.result.tip_y * 1e3) if p.ok else (np.nan, np.nan)
                           for p in preds], dtype=float).reshape(-1, 2)
            ax.plot(xy[:, 0], xy[:, 1], ".-", color=_MODEL_COLOURS.get(name), label=_model_label(result, name))
        ax.set_aspect("equal", adjustable="datalim")
        finish_axes(ax, "tip x [mm]", "tip y [mm]", f"({_LETTERS[k % 26]}) {label}", legend_size=8, title_size=9)
    ax = axes[-1]
    for j, (label, sw) in enumerate(sweeps):
        rows = [r for r in sw.rows if r.has_tip]
        short = f"{sw.rows[0].load:.4g} N" if sw.rows[0].load > 0 else label
        for name, m in result.models.items():
            d = tip_distances([m.predictions[r.index] for r in rows]) * 1e3
            ax.plot([r.pressure / 1e3 for r in rows], d, marker=".", ls=_LINESTYLES[j % len(_LINESTYLES)],
                    color=_MODEL_COLOURS.get(name), label=f"{_model_label(result, name)} — {short}")
    finish_axes(ax, "logged pressure [kPa]", "tip error [mm]", f"({_LETTERS[len(sweeps) % 26]}) tip error",
                 legend_size=6, title_size=9)
    return fig


def comparison_forces_figure(result: ComparisonResult) -> Figure | None:
    """Fig. 18: contact force against pressure per model and measured, a panel per contact sweep
    (a model off the plane is drawn at 0 N, as it is scored); ``None`` without contact rows."""
    sweeps = [(label, sw) for label, sw in result.sweeps()
              if sw.test == "contact" and any(r.force is not None for r in sw.rows)]
    if not sweeps:
        return None
    fig, axes = _comparison_axes(len(sweeps))
    for k, (label, sw) in enumerate(sweeps):
        ax = axes[k]
        rows = [r for r in sw.rows if r.force is not None]
        p_kpa = np.array([r.pressure / 1e3 for r in rows])
        ax.plot(p_kpa, [r.force for r in rows], "o", color=_MODEL_COLOURS["measured"], mfc="none", label="measured")
        for name, m in result.models.items():
            preds = [m.predictions[r.index] for r in rows]
            f = np.array([p.result.force if p.ok and p.result.force is not None else 0.0 for p in preds])
            ax.plot(p_kpa, f, ".-", color=_MODEL_COLOURS.get(name), label=_model_label(result, name))
        finish_axes(ax, "logged pressure [kPa]", "contact force [N]", f"({_LETTERS[k % 26]}) {label}",
                     legend_size=8, title_size=9)
    return fig
