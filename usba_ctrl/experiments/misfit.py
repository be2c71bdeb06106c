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
from dataclasses import dataclass, replace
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
MIN_BLOCK = 3  # this many consecutive flagged rows of one sweep with one sign are a misfit, not outliers
STRUCTURE_MIN = 8  # residuals of one kind in a sweep that the runs and correlation tests need
LOW_P = 1e-3  # χ² lower-tail probability below which the noise model is too large for the log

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


_CLASS = {"tip_x": "position", "tip_y": "position", "length": "position", "bend_angle": "angle",
          "contact_angle": "angle", "force": "force"}


def _size_p(res: Sequence[Residual], n: int, scale: dict[str, tuple[float, float]] | None) -> float:
    """The size test of some residuals on ``n`` degrees of freedom: χ²'s upper tail against the
    stated noise, or with ``scale`` (per sensor class ``(λ², n_eff)``) the F-test of their χ² against
    ``Σ n_k·λ_k²`` (classes without a scale at ``λ² = 1`` on many terms)."""
    if n <= 0 or not res:
        return math.nan
    chi2 = float(sum(r.normalized**2 for r in res))
    if not scale:
        return float(stats.chi2.sf(chi2, n))
    counts: dict[str, int] = {}
    for r in res:
        counts[_CLASS[r.kind]] = counts.get(_CLASS[r.kind], 0) + 1
    good = {k: v for k, v in scale.items() if math.isfinite(v[0]) and v[0] > 0 and v[1] >= 1}
    expected = sum(c * (good[k][0] if k in good else 1.0) for k, c in counts.items()) / len(res)
    n_eff = sum(good[k][1] for k in counts if k in good)
    if n_eff < 1:
        return float(stats.chi2.sf(chi2, n))
    return float(stats.f.sf(chi2 / n / expected, n, n_eff))


def misfit_summary(result: FitResult, log: ExperimentLog,
                   scale: dict[str, tuple[float, float]] | None = None) -> dict[str, object]:
    """Where the model's misfit sits (the JSON ``misfit`` of ``discover``, docs/cli.md).

    Overall χ² against the degrees of freedom; per sweep; the rows beyond 3 σ (their pressure
    range); per kind of measurement (χ², mean residual in public units, above/below); rising
    against falling pressure; and rows at the same pressure and load (same sweep) whose measured
    values disagree with each other beyond :data:`REPEAT_Z` σ of their effective noise, which no
    model of the pressure alone can fit. With ``scale`` (the noise's scale from second differences,
    :func:`usba_ctrl.experiments.noise_estimate.difference_scale`) the size tests are F-tests
    against it instead of χ² tests against the stated noise.
    """
    res = list(result.residuals)
    index = {r.index: r for r in log.rows}
    way = pressure_direction(log)
    sweeps = []
    for b in breakdown(result, log):
        if scale is not None:
            b = replace(b, p_value=_size_p([r for r in res if r.sweep == b.label], b.n, scale))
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
    overall_p = result.p_value if scale is None else _size_p(res, result.dof, scale)
    out: dict[str, object] = {
        "chi2": result.chi2, "dof": result.dof, "p_value": overall_p,
        "noise_scale": None if scale is None else {k: {"lambda2": v[0], "n_eff": v[1]} for k, v in scale.items()},
        "beyond_noise": bool(overall_p < UNEXPLAINED_P or any(s["beyond_noise"] for s in sweeps)),
        "sweeps": sweeps, "columns": kinds,
        "rows_beyond_3_sigma": len({r.row for r in far}),
        "pressure_kpa": [min(p_far), max(p_far)] if p_far else None,
        "pressure_change": by_way, "disagreeing_repeats": repeats,
    }
    out["where"] = where_text(out)
    return out


def _norm_sf(z: float) -> float:
    return float(stats.norm.sf(z))


def structure_tests(result: FitResult, log: ExperimentLog) -> dict[str, object]:
    """What noise does not do, tested on ``result``'s normalized residuals (docs/identification.md).

    Per sweep and kind of measurement with at least :data:`STRUCTURE_MIN` residuals, in file order:
    too few runs of one sign (Wald–Wolfowitz, one-sided) and a positive lag-1 correlation
    (``r₁·√n`` against N(0, 1), one-sided); per kind, rising against falling rows (Welch's t,
    two-sided). The smallest p, Bonferroni-adjusted by the number of tests, below
    :data:`UNEXPLAINED_P` is structure beyond the noise. ``chi2_low_p`` is χ²'s lower tail on the
    degrees of freedom: below :data:`LOW_P` the stated noise is too large for this log.
    """
    cells = {(r.row, r.kind): r.normalized for r in result.residuals}
    kinds = list(dict.fromkeys(r.kind for r in result.residuals))
    tests: list[dict[str, object]] = []
    for sweep in log.sweeps():
        for kind in kinds:
            z = np.array([cells[(r.index, kind)] for r in sweep.rows if (r.index, kind) in cells])
            if z.size < STRUCTURE_MIN:
                continue
            sign = z > 0
            n1, n2 = int(sign.sum()), int((~sign).sum())
            n = n1 + n2
            if n1 and n2:
                runs = 1 + int(np.sum(sign[1:] != sign[:-1]))
                mu = 2 * n1 * n2 / n + 1
                var = 2 * n1 * n2 * (2 * n1 * n2 - n) / (n * n * (n - 1))
                p_runs = float(stats.norm.cdf((runs - mu) / math.sqrt(var))) if var > 0 else 1.0
            else:
                runs, p_runs = 1, 2.0 ** (1 - n)  # every residual of one sign
            tests.append({"test": "runs", "sweep": sweep.label, "column": COLUMN[kind], "n": n, "runs": runs,
                          "expected_runs": 2 * n1 * n2 / n + 1, "p_value": p_runs})
            r1 = float(z[1:] @ z[:-1] / (z @ z)) if z @ z > 0 else 0.0
            tests.append({"test": "lag1_correlation", "sweep": sweep.label, "column": COLUMN[kind], "n": n,
                          "r1": r1, "p_value": _norm_sf(r1 * math.sqrt(n))})
    way = pressure_direction(log)
    for kind in kinds:
        up = np.array([z for (row, k), z in cells.items() if k == kind and way[row] == "rising"])
        down = np.array([z for (row, k), z in cells.items() if k == kind and way[row] == "falling"])
        if up.size >= 3 and down.size >= 3:
            t = stats.ttest_ind(down, up, equal_var=False)
            tests.append({"test": "rising_vs_falling", "column": COLUMN[kind], "n": int(up.size + down.size),
                          "mean_difference_sigma": float(down.mean() - up.mean()), "p_value": float(t.pvalue)})
    p_min = min((float(t["p_value"]) for t in tests), default=1.0)
    p_adj = min(1.0, p_min * max(len(tests), 1))
    worst = min(tests, key=lambda t: t["p_value"]) if tests else None
    low = float(stats.chi2.cdf(result.chi2, result.dof)) if result.dof > 0 else math.nan
    return {"tests": len(tests), "p_min": p_min, "p_adjusted": p_adj, "beyond_noise": bool(p_adj < UNEXPLAINED_P),
            "worst": worst, "failing": [t for t in tests if t["p_value"] * len(tests) < UNEXPLAINED_P],
            "chi2_low_p": low, "noise_too_large": bool(low < LOW_P)}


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
    low = (m.get("structure") or {}).get("noise_too_large")
    too_large = (f" χ² = {m['chi2']:.4g} is far below its {m['dof']} degrees of freedom: the stated noise is too "
                 "large for this log." if low else "")
    if not m["beyond_noise"]:
        return "The model fits within the noise (overall and in every sweep, with no structure noise does not have)." + too_large
    parts = [f"χ² = {m['chi2']:.4g} on {m['dof']} degrees of freedom (p = {m['p_value']:.2g})."]
    st = m.get("structure")
    if st and st["beyond_noise"]:
        w = st["worst"]
        what = {"runs": f"{w.get('runs')} runs of one sign where noise gives about {w.get('expected_runs', 0):.3g}",
                "lag1_correlation": f"neighbouring residuals correlated (r₁ = {w.get('r1', 0):.2f})",
                "rising_vs_falling": f"falling rows {w.get('mean_difference_sigma', 0):+.3g} σ from the rising ones"}[w["test"]]
        where = f" in sweep '{w['sweep']}'" if "sweep" in w else ""
        parts.append(f"The residuals have structure noise does not have: {what} in {w['column']}{where} "
                     f"(p = {w['p_value']:.2g}, {st['p_adjusted']:.2g} over the {st['tests']} tests).")
    for b in m.get("blocks") or ():
        parts.append(f"A block of {b['rows']} consecutive rows of sweep '{b['sweep']}' (lines {b['lines'][0]}–"
                     f"{b['lines'][-1]}, {b['pressure_kpa'][0]:g}–{b['pressure_kpa'][1]:g} kPa) is "
                     f"{b['direction']} in {', '.join(b['columns'])}: a misfit, not outliers.")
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
    return " ".join(parts) + too_large


# ---------------------------------------------------------------- outliers


@dataclass(frozen=True)
class Outlier:
    """A row left out as an outlier: its CSV line, the flagged columns and their normalized residuals."""

    row: int
    line: int
    columns: tuple[str, ...]
    z: tuple[float, ...]


def _flagged(residuals: Sequence[Residual], unreachable: dict[tuple[int, str], float] | None
             ) -> dict[int, list[tuple[str, float]]]:
    """Per row, its cells beyond the noise: the robust-z rule or no admissible pressure explains them."""
    z = np.array([r.normalized for r in residuals])
    m = float(np.median(z))
    s = max(1.4826 * float(np.median(np.abs(z - m))), 1.0)
    by_row: dict[int, list[tuple[str, float]]] = {}
    for r, zi in zip(residuals, z):
        far = (unreachable or {}).get((r.row, r.kind), 0.0) > OUTLIER_Z
        if abs(zi - m) > OUTLIER_Z * s or far:
            by_row.setdefault(r.row, []).append((r.kind, float(zi)))
    return by_row


def _runs(flagged: dict[int, list[tuple[str, float]]], residuals: Sequence[Residual], log: ExperimentLog) -> list[list[int]]:
    """Runs of flagged rows that are consecutive among a sweep's measured rows, with one sign."""
    measured = {r.row for r in residuals}
    out: list[list[int]] = []
    for sweep in log.sweeps():
        run: list[int] = []
        sign = 0
        for r in sweep.rows:
            if r.index not in measured:
                continue
            cells = flagged.get(r.index)
            here = 0 if not cells else int(np.sign(max(cells, key=lambda c: abs(c[1]))[1]))
            if here and here == sign:
                run.append(r.index)
                continue
            if run:
                out.append(run)
            run, sign = ([r.index], here) if here else ([], 0)
        if run:
            out.append(run)
    return out


def find_outliers(residuals: Sequence[Residual], log: ExperimentLog,
                  unreachable: dict[tuple[int, str], float] | None = None) -> tuple[Outlier, ...]:
    """Rows with a cell beyond the noise even under the model of ``residuals`` (docs/identification.md).

    With ``z`` the normalized residuals (effective σ) of every cell, ``m`` their median and
    ``s = 1.4826·median|z − m|`` (the MAD as a σ), a cell is flagged where
    ``|z − m| > OUTLIER_Z·max(s, 1)`` (never closer than 5 noise σ, farther where the model leaves a
    broad misfit), or where ``unreachable`` (per cell, its sensor-σ distance from every output the
    gauge's bound admits: :func:`usba_ctrl.experiments.identify.gauge_reach`) exceeds
    ``OUTLIER_Z``: no admissible pressure explains it, whatever the local slope. A run of at least
    :data:`MIN_BLOCK` consecutive flagged rows of one sweep with one sign is a misfit
    (:func:`misfit_blocks`), not outliers. More outlier rows than ``max(3, OUTLIER_SHARE·rows)`` are
    a misfit too (a model still wrong near steep rows leaves them beyond the bound): then the rows
    are flagged by the size rule alone, and if those are still too many, none is.
    """
    if not residuals:
        return ()
    n_rows = len({r.row for r in residuals})
    for bound in (unreachable, None):  # too many by either rule: by the size alone, then none
        by_row = _flagged(residuals, bound)
        for run in _runs(by_row, residuals, log):
            if len(run) >= MIN_BLOCK:
                for i in run:
                    by_row.pop(i)
        if len(by_row) <= max(3, OUTLIER_SHARE * n_rows):
            break
    else:
        return ()
    line = {r.index: r.line for r in log.rows}
    return tuple(Outlier(i, line[i], tuple(COLUMN[k] for k, _ in cells), tuple(v for _, v in cells))
                 for i, cells in sorted(by_row.items()))


def misfit_blocks(residuals: Sequence[Residual], log: ExperimentLog,
                  unreachable: dict[tuple[int, str], float] | None = None) -> list[dict[str, object]]:
    """The runs of :func:`find_outliers`'s flagged rows that are a misfit: at least :data:`MIN_BLOCK`
    consecutive rows of one sweep with one sign (their lines, pressures, columns and sign)."""
    if not residuals:
        return []
    by_row = _flagged(residuals, unreachable)
    index = {r.index: r for r in log.rows}
    label = {r.index: s.label for s in log.sweeps() for r in s.rows}
    out = []
    for run in _runs(by_row, residuals, log):
        if len(run) < MIN_BLOCK:
            continue
        cols = sorted({COLUMN[k] for i in run for k, _ in by_row[i]})
        sign = np.sign(max(by_row[run[0]], key=lambda c: abs(c[1]))[1])
        out.append({"sweep": label[run[0]], "lines": [index[i].line for i in run], "rows": len(run),
                    "pressure_kpa": [min(index[i].pressure for i in run) / 1e3, max(index[i].pressure for i in run) / 1e3],
                    "columns": cols, "direction": "measured above the model" if sign > 0 else "measured below the model"})
    return out


__all__ = ["UNEXPLAINED_P", "REPEAT_Z", "OUTLIER_Z", "OUTLIER_SHARE", "COLUMN", "PUBLIC_UNIT", "SweepBreakdown",
           "breakdown", "pressure_direction", "chi2_part", "misfit_summary", "where_text", "Outlier", "find_outliers",
           "misfit_blocks", "structure_tests", "MIN_BLOCK", "STRUCTURE_MIN", "LOW_P"]
