"""Figures (PNG, matplotlib's Agg renderer), small and general; commands compose them.

Figures are built with :class:`matplotlib.figure.Figure` directly (no pyplot state, no GUI
backend) and matplotlib is imported only when a figure is made, so a command that draws nothing
touches no matplotlib cache.

- :func:`fit_line_axes` — measured points and fitted lines through the origin (paper Fig. 7c–d)
- :func:`endpoints_axes` — measured and model tip positions (paper Fig. 7b)
- :func:`series_axes` — a measured and a model quantity against pressure (e.g. contact force)
- :func:`identification_figure`, :func:`endpoints_figure`, :func:`contact_figure` — the figures
  ``identify --plot`` writes; :func:`save_figure` writes one atomically.
- :func:`residuals_figure`, :func:`tip_paths_figure` — what ``discover`` shows: residuals against
  pressure per sweep before and after, and tip paths measured, base and augmented;
  :func:`step_residuals_figure` — the residuals before and after one selection step.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .atomic import write_atomically

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from ..experiments.discover import Discovery
    from ..experiments.identify import FitResult
    from ..experiments.logs import ExperimentLog
    from ..experiments.predict import RowPrediction


def new_figure(ncols: int = 1, nrows: int = 1, size: tuple[float, float] | None = None) -> tuple[Figure, list[Axes]]:
    """A figure with ``nrows × ncols`` axes (flattened list)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=size or (5.0 * ncols, 4.0 * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, [ax for row in axes for ax in row]


def save_figure(fig: Figure, path: str | os.PathLike[str], dpi: int = 120) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically (a failure leaves an existing file untouched)."""
    return write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format="png"))


def finish_axes(ax: Axes, xlabel: str, ylabel: str, title: str | None = None, *,
                 legend_size: str | float | None = None, title_size: float | None = None) -> None:
    """Labels, optional title, the light grid and the legend every figure here uses."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, **({} if title_size is None else {"fontsize": title_size}))
    ax.grid(True, alpha=0.3)
    ax.legend(**({} if legend_size is None else {"fontsize": legend_size}))


def fit_line_axes(ax: Axes, x: np.ndarray, y: np.ndarray, lines: Sequence[tuple[str, float]],
                  xlabel: str, ylabel: str, title: str | None = None, points_label: str = "measured") -> None:
    """Points ``(x, y)`` and straight lines ``y = slope·x`` over their range, one per ``(label, slope)``."""
    ax.plot(x, y, "o", color="tab:red", label=points_label)
    xs = np.linspace(0.0, float(np.max(x)) if np.size(x) else 1.0, 50)
    for k, (label, slope) in enumerate(lines):
        ax.plot(xs, slope * xs, ("-", "--", ":", "-.")[k % 4], label=label)
    finish_axes(ax, xlabel, ylabel, title)


def endpoints_axes(ax: Axes, groups: Sequence[tuple[str, np.ndarray, np.ndarray]], title: str | None = None) -> None:
    """Per group ``(label, measured_xy, model_xy)`` (N×2 arrays, mm): measured dots, model crosses and lines."""
    for k, (label, meas, model) in enumerate(groups):
        color = f"C{k % 10}"
        if len(meas):
            ax.plot(meas[:, 0], meas[:, 1], "o", color=color, mfc="none", label=f"{label} measured")
        if len(model):
            ax.plot(model[:, 0], model[:, 1], "x-", color=color, lw=0.8, label=f"{label} model")
    ax.set_aspect("equal", adjustable="datalim")
    finish_axes(ax, "x [mm]", "y [mm]", title, legend_size="small")


def series_axes(ax: Axes, groups: Sequence[tuple[str, np.ndarray, np.ndarray, np.ndarray]],
                xlabel: str, ylabel: str, title: str | None = None) -> None:
    """Per group ``(label, x, measured, model)``: measured dots and the model's line against ``x``."""
    for k, (label, x, meas, model) in enumerate(groups):
        color = f"C{k % 10}"
        ax.plot(x, meas, "o", color=color, mfc="none", label=f"{label} measured")
        ax.plot(x, model, "-", color=color, label=f"{label} model")
    finish_axes(ax, xlabel, ylabel, title, legend_size="small")


def identification_figure(p_kpa: np.ndarray, curvature: np.ndarray, strain: np.ndarray,
                          curvature_lines: Sequence[tuple[str, float]],
                          strain_lines: Sequence[tuple[str, float]]) -> Figure:
    """Paper Fig. 7c–d: curvature [1/m] and strain against pressure [kPa], with fitted lines (slopes per kPa)."""
    fig, (a, b) = new_figure(2)
    fit_line_axes(a, p_kpa, strain, strain_lines, "pressure [kPa]", "strain ε", "strain against pressure")
    fit_line_axes(b, p_kpa, curvature, curvature_lines, "pressure [kPa]", "curvature K [1/m]",
                  "curvature against pressure")
    return fig


def _tip_groups(log: ExperimentLog, preds: Sequence[RowPrediction]) -> list[tuple[str, np.ndarray, np.ndarray]]:
    by_index = {p.row.index: p for p in preds}
    groups = []
    for sweep in log.sweeps():
        rows = [r for r in sweep.rows if r.test == "free" and r.has_tip]
        if not rows:
            continue
        meas = np.array([(r.tip_x * 1e3, r.tip_y * 1e3) for r in rows])
        model = np.array([(by_index[r.index].result.tip_x * 1e3, by_index[r.index].result.tip_y * 1e3)
                          for r in rows if by_index[r.index].ok]).reshape(-1, 2)
        groups.append((sweep.label, meas, model))
    return groups


def endpoints_figure(log: ExperimentLog, preds: Sequence[RowPrediction], title: str | None = None) -> Figure:
    """Paper Fig. 7b: measured and model endpoints of every free sweep with a measured tip."""
    fig, (ax,) = new_figure(1, size=(7.0, 6.0))
    endpoints_axes(ax, _tip_groups(log, preds), title)
    return fig


def contact_figure(log: ExperimentLog, preds: Sequence[RowPrediction]) -> Figure | None:
    """Contact force and contact angle against pressure (measured and model), or ``None`` without contact rows."""
    by_index = {p.row.index: p for p in preds}
    forces, angles = [], []
    for sweep in log.sweeps():
        rows = [r for r in sweep.rows if r.test == "contact"]
        if not rows:
            continue
        p = np.array([r.pressure / 1e3 for r in rows])
        res = [by_index[r.index].result for r in rows]
        if any(r.force is not None for r in rows):
            forces.append((sweep.label, p, np.array([np.nan if r.force is None else r.force for r in rows]),
                           np.array([0.0 if e is None or e.force is None else e.force for e in res])))
        if any(r.contact_angle is not None for r in rows):
            angles.append((sweep.label, p,
                           np.array([np.nan if r.contact_angle is None else np.degrees(r.contact_angle) for r in rows]),
                           np.array([np.nan if e is None or e.contact_angle is None else np.degrees(e.contact_angle)
                                     for e in res])))
    if not forces and not angles:
        return None
    fig, (a, b) = new_figure(2)
    if forces:
        series_axes(a, forces, "pressure [kPa]", "contact force [N]", "contact force")
    if angles:
        series_axes(b, angles, "pressure [kPa]", "contact angle [deg]", "contact angle")
    return fig


def residuals_figure(d: Discovery, log: ExperimentLog) -> Figure:
    """Normalized residuals (measured − model, in effective σ) against pressure per sweep, base vs augmented."""
    sweeps = [s.label for s in log.sweeps()]
    effects = ", ".join(d.effects)
    fits = [("base model", d.base)] + ([(f"with {effects}", d.final)] if d.effects else [])
    fig, axes = new_figure(len(fits), 1, size=(6.0 * len(fits), 4.5))
    for ax, (title, fit) in zip(axes, fits):
        _residual_panel(ax, fit, sweeps, title)
    return fig


def _residual_panel(ax: Axes, fit: FitResult, sweeps: Sequence[str], title: str) -> None:
    """One fit's normalized residuals against pressure, a colour per sweep, with the ±2σ band."""
    for k, sweep in enumerate(sweeps):
        res = [r for r in fit.residuals if r.sweep == sweep]
        if res:
            ax.plot([r.pressure / 1e3 for r in res], [r.normalized for r in res], "o", ms=3.5,
                    color=f"C{k % 10}", label=sweep)
    ax.axhspan(-2, 2, color="0.85", zorder=0, label="±2σ (noise)")
    finish_axes(ax, "pressure [kPa]", "residual / effective σ", f"{title}: χ² = {fit.chi2:.4g} on {fit.dof} dof",
                legend_size="x-small")


def step_residuals_figure(before: FitResult, after: FitResult, title: str,
                          outlier_rows: Sequence[int] = ()) -> Figure:
    """Normalized residuals against pressure per sweep before and after one selection step (two panels)."""
    fig, axes = new_figure(2, 1, size=(12.0, 4.5))
    sweeps = list(dict.fromkeys(r.sweep for r in (*before.residuals, *after.residuals)))
    for ax, (label, fit) in zip(axes, (("before", before), ("after", after))):
        _residual_panel(ax, fit, sweeps, f"{title}, {label}")
    if outlier_rows:
        axes[0].text(0.01, 0.01, f"{len(outlier_rows)} outlier rows left out", transform=axes[0].transAxes,
                     fontsize="x-small")
    return fig


def tip_paths_figure(log: ExperimentLog, models: Sequence[tuple[str, Sequence[RowPrediction]]]) -> Figure | None:
    """Tip paths of the free loaded sweeps: measured points and each model's path (mm)."""
    sweeps = [s for s in log.sweeps() if any(r.test == "free" and r.has_tip for r in s.rows)]
    if not sweeps:
        return None
    fig, (ax,) = new_figure(1, size=(7.5, 6.5))
    styles = ["--", "-", ":", "-."]
    for k, sweep in enumerate(sweeps):
        color = f"C{k % 10}"
        rows = [r for r in sweep.rows if r.test == "free" and r.has_tip]
        ax.plot([r.tip_x * 1e3 for r in rows], [r.tip_y * 1e3 for r in rows], "o", mfc="none", color=color,
                label=f"{sweep.label} measured")
        for j, (name, preds) in enumerate(models):
            by_index = {p.row.index: p for p in preds}
            pts = np.array([(by_index[r.index].result.tip_x * 1e3, by_index[r.index].result.tip_y * 1e3)
                            for r in rows if by_index[r.index].ok]).reshape(-1, 2)
            ax.plot(pts[:, 0], pts[:, 1], styles[j % 4], color=color, lw=1.2, label=f"{sweep.label} {name}")
    ax.set_aspect("equal", adjustable="datalim")
    finish_axes(ax, "x [mm]", "y [mm]", legend_size="x-small")
    ax.set_title("tip paths: measured and models")
    return fig

