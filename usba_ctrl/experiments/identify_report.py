"""Identification's results as text and JSON parts, in the spirit of lmfit's ``fit_report``.

:func:`fit_report` renders a :class:`usba_ctrl.experiments.identify.FitResult`, :func:`paper_report`
a :class:`usba_ctrl.experiments.paper_method.PaperResult`; :func:`error_figures` and
:func:`sweep_errors` are the error figures of ``identify --json`` (docs/cli.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from ..model.effects import get_effect
from .logs import ExperimentLog
from .noise import KINDS
from .predict import RowPrediction, angle_error_figure, force_error_figure, tip_error_figure

if TYPE_CHECKING:
    from .identify import FitResult
    from .paper_method import PaperResult


def error_figures(preds: Sequence[RowPrediction]) -> dict[str, object]:
    """The model's tip [mm], force [N] and contact-angle [deg] errors, each with ``_rows`` (the rows
    it is the mean over) and ``_left_out`` (measured rows the model could not compute)."""
    return {**tip_error_figure(preds).public("tip_error_mm", 1e3),
            **force_error_figure(preds).public("force_error_n"),
            **angle_error_figure(preds).public("contact_angle_error_deg", 180 / math.pi)}


def sweep_errors(log: ExperimentLog, preds: Sequence[RowPrediction]) -> list[dict[str, object]]:
    """Per sweep: label, test, rows, and the model's errors with their rows (:func:`error_figures`)."""
    by_index = {p.row.index: p for p in preds}
    out = []
    for sweep in log.sweeps():
        ps = [by_index[r.index] for r in sweep.rows]
        out.append({"sweep": sweep.label, "test": sweep.test, "rows": len(ps), **error_figures(ps)})
    return out


def _fmt_ci(ci: tuple[float, float]) -> str:
    return f"[{ci[0]:.6g}, {ci[1]:.6g}]"


def _figure_parts(preds: Sequence[RowPrediction]) -> list[tuple[str, str]]:
    """(quantity, "12.3 mm over 10 rows, none left out") for each error the rows measure."""
    figs = (("tip", tip_error_figure(preds), 1e3, ".3f", "mm"), ("force", force_error_figure(preds), 1.0, ".4f", "N"),
            ("angle", angle_error_figure(preds), 180 / math.pi, ".3f", "deg"))
    return [(name, fig.text(f, spec, unit)) for name, fig, f, spec, unit in figs if fig.rows or fig.left_out]


def _errors_block(log: ExperimentLog, preds: Sequence[RowPrediction]) -> list[str]:
    lines = ["[[Errors]] (model at the logged pressures)"]
    label = {"tip": "tip error (free rows with a measured tip):", "force": "contact force error:",
             "angle": "contact angle error:"}
    lines += [f"    {label[name]:<42} {text}" for name, text in _figure_parts(preds)]
    by_index = {p.row.index: p for p in preds}
    for sweep in log.sweeps():
        ps = [by_index[r.index] for r in sweep.rows]
        parts = [f"{name} {text}" for name, text in _figure_parts(ps)]
        lines.append(f"    {sweep.label:<36} {len(ps):3d} rows  " + "; ".join(parts or ["(nothing measured)"]))
    return lines


_PUBLIC = {"ei": ("EI", 1.0, "N·m²"), "ea": ("EA", 1.0, "N")}


def _public_name(name: str, free_effects: tuple[str, ...]) -> tuple[str, float, str]:
    if name in _PUBLIC:
        return _PUBLIC[name]
    for effect in free_effects:
        for p in get_effect(effect).params:
            if p.symbol == name:
                return p.key, 1 / p.to_si, p.unit
    return name, 1.0, ""


def fit_report(result: FitResult, log: ExperimentLog | None = None) -> str:
    """A text report of a full fit: values ± stderr, intervals, correlations, χ², errors per sweep.

    Parameters
    ----------
    result : a result of :func:`usba_ctrl.experiments.identify.fit`
    log : the fitted log; with it, the errors of the model per sweep are added
    """
    r = result
    lines = [
        "[[Fit Statistics]]",
        "    method             = full (rod model, least squares, effective variance)",
        f"    free effect        = {', '.join(r.free_effects) or 'none'}",
        f"    rows / residuals   = {r.n_rows} / {r.n_data}",
        f"    parameters         = {len(r.names)}",
        f"    degrees of freedom = {r.dof}",
        f"    chi-square         = {r.chi2:.4g}",
        f"    reduced chi-square = {r.reduced_chi2:.4g} (p = {r.p_value:.3g})",
        f"    noise              = {r.sigmas.position * 1e3:g} mm, {math.degrees(r.sigmas.angle):g} deg, "
        f"{r.sigmas.force:g} N, gauge ±{r.sigmas.gauge / 1e3:g} kPa",
        f"    evaluations        = {r.nfev} ({r.n_outer} reweighting passes, {r.elapsed:.1f} s)",
        f"    converged          = {r.success} ({r.message})",
        "[[Variables]]",
    ]
    for n in r.names:
        label, f, unit = _public_name(n, r.free_effects)
        v, s = r.values[n] * f, r.stderr[n] * abs(f)
        lo, hi = sorted((r.ci95[n][0] * f, r.ci95[n][1] * f))
        rel = f" ({100 * s / abs(v):.2f}%)" if v else ""
        lines.append(f"    {label + ':':<14} {v:.6g} +/- {s:.3g} {unit}{rel}   95%: {_fmt_ci((lo, hi))}")
    corr = r.correlations()
    if corr:
        lines.append("[[Correlations]]")
        for (a, b), c in sorted(corr.items(), key=lambda kv: -abs(kv[1])):
            lines.append(f"    C({_public_name(a, r.free_effects)[0]}, {_public_name(b, r.free_effects)[0]}) = {c:+.4f}")
    lines.append("[[Residuals]] (rms of normalized residuals, by kind)")
    for kind in KINDS:
        a = r.residual_array(kind)
        if a.size:
            lines.append(f"    {kind:<14} {a.size:4d}  rms {math.sqrt(float(a @ a) / a.size):.3f}")
    if log is not None:
        lines += _errors_block(log, r.predictions)
    if r.notes:
        lines.append("[[Notes]]")
        lines += [f"    {n}" for n in r.notes]
    return "\n".join(lines)


def paper_report(result: PaperResult, log: ExperimentLog | None = None) -> str:
    """A text report of the paper's identification: slopes, EI and EA with intervals, the endpoint error.

    Parameters
    ----------
    result : a result of :func:`usba_ctrl.experiments.paper_method.identify_paper`
    log : the log; with it, the errors of the model per sweep are added
    """
    r = result
    lines = [
        "[[Fit Statistics]]",
        "    method             = paper (linear fits of curvature and strain against pressure, eqs. 32-37)",
        f"    identification rows = {len(r.rows)}",
        f"    curvature slope    = {r.curvature.slope * 1e3:.6g} +/- {r.curvature.stderr * 1e3:.3g} 1/(m·kPa)",
        f"    strain slope       = {r.strain.slope * 1e3:.6g} +/- {r.strain.stderr * 1e3:.3g} 1/kPa",
        "[[Variables]]",
        f"    EI:            {r.ei:.6g} +/- {r.ei_stderr:.3g} N·m² ({100 * r.ei_stderr / r.ei:.2f}%)   95%: {_fmt_ci(r.ei_ci95)}",
        f"    EA:            {r.ea:.6g} +/- {r.ea_stderr:.3g} N ({100 * r.ea_stderr / r.ea:.2f}%)   95%: {_fmt_ci(r.ea_ci95)}",
        "[[Correlations]]",
        f"    C(EI, EA) = {r.correlation:+.4f}",
        "[[Endpoint error]] identification sweep, model at the logged pressures: "
        + r.endpoint.text(1e3, ".3f", "mm"),
    ]
    if log is not None:
        lines += _errors_block(log, r.predictions)
    return "\n".join(lines)



__all__ = ["error_figures", "sweep_errors", "fit_report", "paper_report"]
