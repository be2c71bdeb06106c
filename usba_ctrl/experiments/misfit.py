"""Where a fit's misfit sits against the noise (docs/identification.md#the-discrepancy-workflow).

:func:`breakdown` gives each sweep's χ² of the whitened residuals, its biases and its trend with
pressure; :func:`misfit_summary` the whole picture the discrepancy workflow
(:mod:`usba_ctrl.experiments.discover`) judges a model by and ``discover --json`` prints as
``misfit`` (docs/cli.md): overall and per sweep, per kind of measurement, rising against falling
pressure, and repeated rows that disagree with each other beyond the noise, with a sentence
(``where``, :func:`where_text`) that says it. :func:`find_outliers` flags the rows with a cell
beyond the noise even under a model that fits the rest.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy import stats

from .logs import ExperimentLog

if TYPE_CHECKING:
    from .identify import FitResult, Residual

UNEXPLAINED_P = 1e-3  # χ² upper-tail probability (overall or of a sweep) below which the log is unexplained
REPEAT_Z = 4.0  # rows at the same pressure and load whose measurements differ by more σ disagree
OUTLIER_Z = 5.0  # robust σ beyond the median normalized residual that make a cell an outlier
OUTLIER_SHARE = 0.1  # more outlier rows than this share (and than 3) is misfit, not outliers

COLUMN = {"tip_x": "tip_x_mm", "tip_y": "tip_y_mm", "length": "length_mm", "bend_angle": "bend_angle_deg",
          "force": "force_n", "contact_angle": "contact_angle_deg"}
"""The log column of each residual kind."""
PUBLIC_UNIT = {"tip_x": ("mm", 1e3), "tip_y": ("mm", 1e3), "length": ("mm", 1e3), "bend_angle": ("deg", 180 / math.pi),
               "contact_angle": ("deg", 180 / math.pi), "force": ("N", 1.0)}
"""Per residual kind: its public unit and the factor from SI."""


@dataclass(frozen=True)
class SweepBreakdown:
    """How one sweep's residuals compare with the noise.

    ``chi2``/``n`` are the whitened sum of squares and its number of residuals; ``p_value`` the
    probability of a χ² at least that large from noise alone; ``bias`` the mean normalized residual
    (measured − model, in σ) of each kind; ``trend`` the correlation of the normalized residuals
    with pressure.
    """

    label: str
    test: str
    rows: int
    n: int
    chi2: float
    p_value: float
    bias: dict[str, float]
    mean_residual: dict[str, float]
    trend: float


def breakdown(result: FitResult, log: ExperimentLog) -> tuple[SweepBreakdown, ...]:
    """Per sweep: χ² of the whitened residuals against the noise, biases and the pressure trend."""
    out = []
    for sweep in log.sweeps():
        res = [r for r in result.residuals if r.sweep == sweep.label]
        if not res:
            continue
        z = np.array([r.normalized for r in res])
        chi2 = float(z @ z)
        kinds = sorted({r.kind for r in res}, key=[*dict.fromkeys(r.kind for r in res)].index)
        bias = {k: float(np.mean([r.normalized for r in res if r.kind == k])) for k in kinds}
        mean = {k: float(np.mean([r.residual for r in res if r.kind == k])) for k in kinds}
        p = np.array([r.pressure for r in res])
        trend = float(np.corrcoef(p, z)[0, 1]) if len(res) > 2 and np.std(p) > 0 and np.std(z) > 0 else 0.0
        out.append(SweepBreakdown(sweep.label, sweep.test, len(sweep.rows), len(res), chi2,
                                  float(stats.chi2.sf(chi2, len(res))), bias, mean, trend))
    return tuple(out)


def pressure_direction(log: ExperimentLog) -> dict[int, str]:
    """Per row: ``"rising"`` or ``"falling"`` pressure against the previous row of its sweep (the first: rising)."""
    out: dict[int, str] = {}
    for sweep in log.sweeps():
        prev, way = None, "rising"
        for r in sweep.rows:
            if prev is not None and r.pressure != prev:
                way = "rising" if r.pressure > prev else "falling"
            out[r.index] = way
            prev = r.pressure
    return out


def chi2_part(res: Sequence[Residual]) -> dict[str, object]:
    """The rows, residuals (``n``), χ² and its upper-tail probability of some residuals."""
    z = np.array([r.normalized for r in res])
    chi2 = float(z @ z)
    return {"rows": len({r.row for r in res}), "n": int(z.size), "chi2": chi2,
            "p_value": float(stats.chi2.sf(chi2, z.size)) if z.size else math.nan}


def misfit_summary(result: FitResult, log: ExperimentLog) -> dict[str, object]:
    """Where the model's misfit sits (the JSON ``misfit`` of ``discover``, docs/cli.md).

    Overall χ² against the degrees of freedom; per sweep; the rows beyond 3 σ (their pressure
    range); per kind of measurement (χ², mean residual in public units, above/below); rising
    against falling pressure; and rows at the same pressure and load (same sweep) whose measured
    values disagree with each other beyond :data:`REPEAT_Z` σ of their effective noise, which no
    model of the pressure alone can fit.
    """
    res = list(result.residuals)
    index = {r.index: r for r in log.rows}
    way = pressure_direction(log)
    sweeps = []
    for b in breakdown(result, log):
        worst = max(b.bias, key=lambda k: abs(b.bias[k]))
        unit, f = PUBLIC_UNIT[worst]
        sweeps.append({"sweep": b.label, "test": b.test, "chi2": b.chi2, "n": b.n, "p_value": b.p_value,
                       "worst_column": COLUMN[worst], "mean_residual": b.mean_residual[worst] * f, "unit": unit,
                       "direction": "measured above the model" if b.mean_residual[worst] > 0 else "measured below the model",
                       "beyond_noise": b.p_value < UNEXPLAINED_P})
    kinds = {}
    for kind in dict.fromkeys(r.kind for r in res):
        rk = [r for r in res if r.kind == kind]
        unit, f = PUBLIC_UNIT[kind]
        mean = float(np.mean([r.residual for r in rk]))
        kinds[COLUMN[kind]] = {**chi2_part(rk), "mean_residual": mean * f, "unit": unit,
                               "direction": "measured above the model" if mean > 0 else "measured below the model"}
    far = [r for r in res if abs(r.normalized) > 3]
    p_far = [index[r.row].pressure / 1e3 for r in far]
    by_way = {w: chi2_part([r for r in res if way[r.row] == w]) for w in ("rising", "falling")
              if any(way[r.row] == w for r in res)}
    for w, part in by_way.items():
        part["share_of_chi2"] = part["chi2"] / result.chi2 if result.chi2 > 0 else math.nan
        part["rows_beyond_3_sigma"] = len({r.row for r in far if way[r.row] == w})
    repeats = _disagreeing_repeats(res, log)
    overall_p = result.p_value
    out: dict[str, object] = {
        "chi2": result.chi2, "dof": result.dof, "p_value": overall_p,
        "beyond_noise": bool(overall_p < UNEXPLAINED_P or any(s["beyond_noise"] for s in sweeps)),
        "sweeps": sweeps, "columns": kinds,
        "rows_beyond_3_sigma": len({r.row for r in far}),
        "pressure_kpa": [min(p_far), max(p_far)] if p_far else None,
        "pressure_change": by_way, "disagreeing_repeats": repeats,
    }
    out["where"] = where_text(out)
    return out


def _disagreeing_repeats(res: Sequence[Residual], log: ExperimentLog) -> list[dict[str, object]]:
    """Pairs of rows of one sweep at the same logged pressure whose measurements differ beyond the noise."""
    by_cell = {(r.row, r.kind): r for r in res}
    lines = {r.index: r.line for r in log.rows}
    out = []
    for sweep in log.sweeps():
        groups: dict[float, list[int]] = {}
        for r in sweep.rows:
            groups.setdefault(r.pressure, []).append(r.index)
        for p, idx in groups.items():
            for a_i, a in enumerate(idx):
                for b in idx[a_i + 1:]:
                    for kind in COLUMN:
                        ra, rb = by_cell.get((a, kind)), by_cell.get((b, kind))
                        if ra is None or rb is None:
                            continue
                        z = (ra.measured - rb.measured) / math.hypot(ra.sigma, rb.sigma)
                        if abs(z) > REPEAT_Z:
                            unit, f = PUBLIC_UNIT[kind]
                            out.append({"sweep": sweep.label, "lines": [lines[a], lines[b]], "pressure_kpa": p / 1e3,
                                        "column": COLUMN[kind], "difference": (rb.measured - ra.measured) * f,
                                        "unit": unit, "sigmas": abs(z)})
    return out


def where_text(m: dict[str, object]) -> str:
    """The sentence ``where`` of a :func:`misfit_summary` ``m``: where the misfit sits, in words."""
    if not m["beyond_noise"]:
        return "The model fits within the noise (overall and in every sweep)."
    parts = [f"χ² = {m['chi2']:.4g} on {m['dof']} degrees of freedom (p = {m['p_value']:.2g})."]
    bad = [s for s in m["sweeps"] if s["beyond_noise"]]
    if bad:
        parts.append("Sweeps beyond the noise: " + "; ".join(
            f"'{s['sweep']}' (χ²/n = {s['chi2'] / s['n']:.3g}, {s['worst_column']} {s['direction']} by "
            f"{abs(s['mean_residual']):.3g} {s['unit']} on average)" for s in bad) + ".")
    if m["pressure_kpa"]:
        lo, hi = m["pressure_kpa"]
        parts.append(f"{m['rows_beyond_3_sigma']} rows beyond 3 σ, at {lo:g}–{hi:g} kPa.")
    cols = sorted(m["columns"].items(), key=lambda kv: -kv[1]["chi2"])
    if cols:
        name, c = cols[0]
        parts.append(f"Most of it in {name} (χ² = {c['chi2']:.4g} on {c['n']}; {c['direction']} by "
                     f"{abs(c['mean_residual']):.3g} {c['unit']} on average).")
    ways = m["pressure_change"]
    if "falling" in ways and "rising" in ways and "misfit_on" not in (m.get("way_up_reference") or {}):
        worst = max(ways, key=lambda w: ways[w]["chi2"] / max(ways[w]["n"], 1))
        parts.append(f"Rows of {worst} pressure carry {100 * ways[worst]['share_of_chi2']:.0f} % of the χ² "
                     f"(χ²/n {ways[worst]['chi2'] / ways[worst]['n']:.3g} against "
                     + ", ".join(f"{ways[w]['chi2'] / ways[w]['n']:.3g} {w}" for w in ways if w != worst) + ").")
    ref = m.get("way_up_reference")
    if ref and "misfit_on" in ref:
        r, f = ref["rising"], ref["falling"]
        placed = {"falling": "the misfit sits on the rows of falling pressure (the way down)",
                  "rising": "the misfit sits on the rows of rising pressure",
                  "both": "both the rising and the falling rows stay beyond the noise",
                  "neither": "both then fit within the noise"}[ref["misfit_on"]]
        parts.append(f"Fitted to the rows of rising pressure alone (the loading path the model describes), the model "
                     f"leaves χ²/n = {r['chi2'] / r['n']:.3g} on them (p = {r['p_value']:.2g}) and "
                     f"{f['chi2'] / f['n']:.3g} on the {f['rows']} rows of falling pressure (p = {f['p_value']:.2g}): "
                     f"{placed}.")
    if m["disagreeing_repeats"]:
        reps = m["disagreeing_repeats"]
        parts.append(f"{len(reps)} pairs of rows at the same pressure and load disagree with each other beyond "
                     f"{REPEAT_Z:g} σ (e.g. lines {reps[0]['lines'][0]} and {reps[0]['lines'][1]} at "
                     f"{reps[0]['pressure_kpa']:g} kPa: {reps[0]['column']} differs by {abs(reps[0]['difference']):.3g} "
                     f"{reps[0]['unit']}): no model of the pressure and load alone can fit both (hysteresis, drift, "
                     "or a change between them).")
    return " ".join(parts)


# ---------------------------------------------------------------- outliers


@dataclass(frozen=True)
class Outlier:
    """A row left out as an outlier: its CSV line, the flagged columns and their normalized residuals."""

    row: int
    line: int
    columns: tuple[str, ...]
    z: tuple[float, ...]


def find_outliers(residuals: Sequence[Residual], log: ExperimentLog) -> tuple[Outlier, ...]:
    """Rows with a cell beyond the noise even under the model of ``residuals`` (docs/identification.md).

    With ``z`` the normalized residuals (effective σ) of every cell, ``m`` their median and
    ``s = 1.4826·median|z − m|`` (the MAD as a σ), a cell is an outlier where
    ``|z − m| > OUTLIER_Z·max(s, 1)``: never closer than 5 noise σ, and farther where the model
    leaves a broad misfit. More outlier rows than ``max(3, OUTLIER_SHARE·rows)`` are a misfit,
    not outliers: then none is flagged.
    """
    if not residuals:
        return ()
    z = np.array([r.normalized for r in residuals])
    m = float(np.median(z))
    s = max(1.4826 * float(np.median(np.abs(z - m))), 1.0)
    by_row: dict[int, list[tuple[str, float]]] = {}
    for r, zi in zip(residuals, z):
        if abs(zi - m) > OUTLIER_Z * s:
            by_row.setdefault(r.row, []).append((r.kind, float(zi)))
    n_rows = len({r.row for r in residuals})
    if len(by_row) > max(3, OUTLIER_SHARE * n_rows):
        return ()
    line = {r.index: r.line for r in log.rows}
    return tuple(Outlier(i, line[i], tuple(COLUMN[k] for k, _ in cells), tuple(v for _, v in cells))
                 for i, cells in sorted(by_row.items()))


__all__ = ["UNEXPLAINED_P", "REPEAT_Z", "OUTLIER_Z", "OUTLIER_SHARE", "COLUMN", "PUBLIC_UNIT", "SweepBreakdown",
           "breakdown", "pressure_direction", "chi2_part", "misfit_summary", "where_text", "Outlier", "find_outliers"]
