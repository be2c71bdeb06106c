"""The discrepancy workflow's result as text, JSON and markdown (docs/cli.md, ``discover``).

:func:`discovery_reason` says in words why the verdict is what it is, step by step;
:func:`discovery_json` is the object ``discover --json`` prints; :func:`discovery_report` the
markdown report ``discover.md``. Each is a pure function of a
:class:`usba_ctrl.experiments.discover.Discovery`, as lmfit keeps ``printfuncs`` apart from
``Minimizer``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from ..model.effects import get_any, to_public
from .discover import MAX_P, MIN_DELTA_BIC, Candidate, Discovery, Step, aic_bic
from .logs import ExperimentLog
from .misfit import PUBLIC_UNIT, SweepBreakdown
from .noise_estimate import noise_json, noise_text
from .predict import ErrorFigure, tip_error_figure


def _describe(b: SweepBreakdown) -> str:
    worst = max(b.bias, key=lambda k: abs(b.bias[k]))
    unit, f = PUBLIC_UNIT[worst]
    way = "above" if b.mean_residual[worst] > 0 else "below"
    trend = ""
    if abs(b.trend) > 0.5:
        trend = ", growing with pressure" if b.trend * b.mean_residual[worst] > 0 else ", shrinking with pressure"
    return (f"'{b.label}' (χ²/n = {b.chi2 / b.n:.3g}): measured {worst} {way} the model by "
            f"{abs(b.mean_residual[worst]) * f:.3g} {unit} on average{trend}")


def _mm(fig: ErrorFigure) -> str:
    return fig.text(1e3, ".3g", "mm")


def _candidate_line(c: Candidate, ref_cv: float | None) -> str:
    cv = f", held-out −2 log L {c.cv_m2ll:.4g} vs {ref_cv:.4g}" if c.cv_m2ll is not None and ref_cv is not None else ""
    params = ", ".join(f"{k} = {v:.4g}" for k, v in c.params_public.items())
    why = c.unconverged_reason
    unconverged = f" Its fit did not converge ({why}): it cannot be named." if why else ""
    return (f"{c.effect} ({params}): Δ(−2 log L) = {c.delta_m2ll:.4g}, ΔBIC = {c.delta_bic:.4g}, "
            f"p = {c.lrt_p:.2g}{cv}; tip error {_mm(c.tip)}.{unconverged}")


def discovery_reason(d: Discovery) -> str:
    """Why the verdict is what it is, a line per finding: the base model against the noise, the
    disagreeing sweeps, the outliers, each step's candidates and decision, and the verdict."""
    base = d.base
    lines = [f"The base model (EI = {base.ei:.4g} N·m², EA = {base.ea:.4g} N) leaves χ² = {base.chi2:.4g} on "
             f"{base.dof} degrees of freedom (p = {base.p_value:.2g}), where the sensor noise and the ±"
             f"{base.sigmas.gauge / 1e3:g} kPa gauge together would give about {base.dof}."]
    lines.append(noise_text(d.noise) + (f" The second differences are {d.dispersion:.3g} times what that noise gives: "
                                         "the evidence for each effect is divided by it." if d.dispersion > 1 else ""))
    if not base.converged:
        lines.append("The base model's fit did not converge (" + "; ".join(base.notes or (base.message,)) + ").")
    bad = [b for b in d.breakdown if b.p_value < 1e-3]
    lines.append(("Disagreeing sweeps: " + "; ".join(_describe(b) for b in bad) + ".") if bad else
                 "No sweep disagrees beyond the noise.")
    if d.outliers:
        lines.append("Outliers (left out of the selection, never an effect): " + "; ".join(
            f"line {o.line} ({', '.join(f'{c} {z:+.3g} σ' for c, z in zip(o.columns, o.z))})" for o in d.outliers) + ".")
    for k, s in enumerate(d.steps, 1):
        given = s.before.free_effects
        ctx = f" given {', '.join(given)}" if given else ""
        if s.action == "add":
            for c in s.candidates:
                lines.append(f"Step {k}{ctx}: " + _candidate_line(c, s.cv_before))
            for name, err in s.failed.items():
                lines.append(f"Step {k}{ctx}: {name}: its fit failed ({err}): it cannot be named.")
            unfitted = [n for n in s.screened if n not in {c.effect for c in s.candidates} and n not in s.failed]
            if unfitted:
                lines.append(f"Step {k}: not refitted (first-order χ² gain too small): " + ", ".join(
                    f"{n} ({s.screened[n]:.3g})" for n in unfitted) + ".")
            if s.effect:
                e = s.evidence
                conv = ("its fit converged" if e.converged else
                        "its fit converged in the optimiser (the weights cannot settle while an effect is still "
                        "missing: provisional until the selection ends on a converged fit)")
                lines.append(f"Step {k}: added {s.effect}. Its improvement is clearly significant (ΔBIC ≥ {MIN_DELTA_BIC:g}, "
                             f"p < {MAX_P:g}, better on held-out sweeps) and {conv}; the tip error falls from "
                             f"{_mm(tip_error_figure(s.before.predictions))} to {_mm(e.tip)}.")
            else:
                best = s.candidates[0] if s.candidates else None
                why = ""
                if best is not None:
                    if best.delta_bic < MIN_DELTA_BIC or best.lrt_p >= MAX_P:
                        tail = ""
                    elif not best.significant(s.cv_before):
                        tail = ", but does worse on held-out sweeps"
                    else:
                        tail = f", but its fit did not converge ({best.unconverged_reason})"
                    why = (f" The best candidate, {best.effect}, gains ΔBIC = {best.delta_bic:.3g} (needs ≥ {MIN_DELTA_BIC:g}) "
                           f"at p = {best.lrt_p:.2g}{tail}.")
                conv = " with a converged fit" if any(c.significant(s.cv_before) for c in s.candidates) else ""
                lines.append(f"Step {k}: no further effect improves the fit clearly beyond what the noise explains{conv}.{why}")
        elif s.note:
            lines.append(f"Step {k}: removed {s.effect}: {s.note}; it cannot be named.")
        else:
            e = s.evidence
            lines.append(f"Step {k} (backward check): removed {s.effect}: given {', '.join(s.effects) or 'the base model'} "
                         f"it is no longer clearly significant (ΔBIC = {e.delta_bic:.4g}, p = {e.lrt_p:.2g}).")
    named = ", ".join(d.physics) or "none"
    if d.measurement:
        named += "; measurement: " + ", ".join(
            f"{e} (" + ", ".join(f"{k} = {v:.4g}" for k, v in d.params_public(e).items()) + ")" for e in d.measurement)
    for t in d.indistinguishable:
        a, b = t["effects"]
        lines.append(f"{a} and {b} cannot be told apart on this log: with {b} instead of {a} the fit's −2 log L "
                     f"changes by {t['delta_neg2_log_likelihood']:+.3g} (a gauge offset and a pressure threshold are "
                     "the same function here); neither is certain.")
    if d.verdict == "unexplained":
        last = next((s for s in reversed(d.steps) if s.action == "add" and s.effect is None), None)
        best = last.candidates[0] if last is not None and last.candidates else None
        tried = (f" The best remaining candidate, {best.effect}, reached ΔBIC = {best.delta_bic:.4g} with a tip error of "
                 f"{_mm(best.tip)}{'' if best.converged else ' (not converged)'}, short of what the criteria need or of "
                 "the noise." if best is not None else " No remaining candidate was worth a refit.")
        lines.append(f"Verdict: unexplained. Named: {named}, but the augmented model does not fit within the noise."
                     f"{tried} " + str(d.misfit.get("where", "")))
    else:
        lines.append(f"Verdict: {d.verdict}. Named: {named}. " + str(d.misfit.get("where", "")))
    return "\n".join(lines)


def _candidate_json(c: Candidate, ref_cv: float | None) -> dict[str, object]:
    return {
        "params": c.params_public,
        "kind": get_any(c.effect).kind,
        "ci95": {p.key: [lo / p.to_si, hi / p.to_si] for p in get_any(c.effect).params
                 for lo, hi in [c.fit.ci95[p.symbol]]},
        "ei_nm2": c.fit.ei, "ea_n": c.fit.ea,
        **c.tip.public("error_mm", 1e3), **c.force.public("force_error_n"),
        "tip_shift_mm": c.tip_shift * 1e3 if math.isfinite(c.tip_shift) else None,
        "neg2_log_likelihood": c.fit.neg2_log_likelihood, "delta_neg2_log_likelihood": c.delta_m2ll,
        "lrt_p": c.lrt_p, "aic": c.aic, "bic": c.bic, "delta_bic": c.delta_bic,
        "cv_neg2_log_likelihood": c.cv_m2ll, "significant": c.significant(ref_cv),
        "converged": c.converged, "optimizer_message": c.fit.message, "fit_notes": list(c.fit.notes),
        "same_rows": c.same_rows, "reference_converged": c.reference_converged,
        "screened_chi2_gain": c.screen, "fitted": True,
    }


def discovery_json(d: Discovery) -> dict[str, object]:
    """The JSON object of ``discover --json`` (docs/cli.md).

    Each error figure ``<name>_<unit>`` comes with ``<name>_rows`` (rows in the mean) and
    ``<name>_left_out`` (measured rows the model could not compute). ``candidates`` holds every
    effect considered at the first step: a fit that raised has only ``error`` (and
    ``converged``/``significant`` false), one not refitted its ``screened_chi2_gain``.
    """
    final = d.final
    first = d.steps[0] if d.steps else None
    candidates, failed = (first.candidates, first.failed) if first else ((), {})
    unfitted = {n: g for n, g in (first.screened.items() if first else ())
                if n not in {c.effect for c in candidates} and n not in failed}
    return {
        "verdict": d.verdict,
        "explains_log": d.explains,
        "effect": d.effect,
        "effects": [{"effect": e, "params": to_public(e, final.effect_params), "kind": get_any(e).kind,
                     "ci95": {p.key: [lo / p.to_si, hi / p.to_si] for p in get_any(e).params
                              for lo, hi in [final.ci95[p.symbol]]}} for e in d.effects],
        "calibration": {e: to_public(e, final.effect_params) for e in d.measurement},
        "indistinguishable": [dict(t) for t in d.indistinguishable],
        "params": to_public(d.effect, final.effect_params) if d.effects else {},
        "ei_nm2": d.augmented.ei,
        "ea_n": d.augmented.ea,
        **d.tip_before.public("error_before_mm", 1e3),
        **d.tip_after.public("error_after_mm", 1e3),
        **d.force_before.public("force_error_before_n"),
        **d.force_after.public("force_error_after_n"),
        "outliers": [{"line": o.line, "columns": list(o.columns), "normalized_residuals": list(o.z)} for o in d.outliers],
        "misfit": d.misfit,
        "steps": [_step_json(s) for s in d.steps],
        "base": {"ei_nm2": d.base.ei, "ea_n": d.base.ea, "chi2": d.base.chi2, "dof": d.base.dof,
                 "p_value": d.base.p_value, "neg2_log_likelihood": d.base.neg2_log_likelihood,
                 "aic": d.base_aic, "bic": d.base_bic, "cv_neg2_log_likelihood": d.base_cv_m2ll,
                 "converged": d.base.converged},
        "noise": {**noise_json(d.noise), "dispersion": d.dispersion},
        "final": {"effects": list(d.effects), "ei_nm2": final.ei, "ea_n": final.ea, "chi2": final.chi2,
                  "dof": final.dof, "p_value": final.p_value, "neg2_log_likelihood": final.neg2_log_likelihood,
                  "bic": aic_bic(final)[1], "converged": final.converged},
        "candidates": {**{c.effect: _candidate_json(c, d.base_cv_m2ll) for c in candidates},
                       **{name: {"error": err, "converged": False, "significant": False} for name, err in failed.items()},
                       **{name: {"screened_chi2_gain": g, "fitted": False, "converged": False, "significant": False}
                          for name, g in unfitted.items()}},
        "sweeps": [{"sweep": b.label, "test": b.test, "rows": b.rows, "chi2": b.chi2, "n": b.n,
                    "p_value": b.p_value, "trend_with_pressure": b.trend} for b in d.breakdown],
        "reason": discovery_reason(d),
        "notes": list(d.notes),
        "elapsed_s": d.elapsed,
    }


def _step_json(s: Step) -> dict[str, object]:
    ev = s.evidence
    return {
        "action": s.action, "effect": s.effect, "effects_after": list(s.effects), "note": s.note,
        "evidence": None if ev is None else {
            "effect": ev.effect, "delta_bic": ev.delta_bic, "lrt_p": ev.lrt_p,
            "delta_neg2_log_likelihood": ev.delta_m2ll, "cv_neg2_log_likelihood": ev.cv_m2ll,
            "cv_neg2_log_likelihood_before": s.cv_before, "converged": ev.converged},
        **tip_error_figure(s.after.predictions).public("error_after_mm", 1e3),
        "chi2_after": s.after.chi2, "dof_after": s.after.dof,
        "screened_chi2_gain": dict(s.screened),
        "candidates": {c.effect: {"params": c.params_public, "delta_bic": c.delta_bic, "lrt_p": c.lrt_p,
                                  "cv_neg2_log_likelihood": c.cv_m2ll, "converged": c.converged,
                                  "significant": c.significant(s.cv_before), **c.tip.public("error_mm", 1e3)}
                       for c in s.candidates},
        "failed": dict(s.failed),
    }


def discovery_report(d: Discovery, log: ExperimentLog, figures: Sequence[str] = (),
                     step_figures: dict[int, str] | None = None) -> str:
    """The markdown report ``discover.md`` of a discovery.

    Parameters
    ----------
    d : the discovery
    log : the log it ran on (its path heads the report)
    figures : file names of the figures to show at the end
    step_figures : per step number, the file name of the residual plot before and after it
    """
    tb, ta, fb, fa = d.tip_before, d.tip_after, d.force_before, d.force_after
    final = d.final
    out = [f"# Discrepancy report: {log.path}", "", f"**Verdict: `{d.verdict}`** — effects: "
           + (", ".join(f"`{e}`" for e in d.effects) or "`none`"), "", f"**Effect: `{d.effect}`**"]
    for e in d.effects:
        out.append(f"- `{e}`: " + "; ".join(f"{k} = {v:.4g}" for k, v in to_public(e, final.effect_params).items()))
    if d.verdict == "unexplained":
        out += ["", "> The augmented model (written with the effects that were significant) does **not** explain "
                "this log within the noise: see *Where the misfit sits*."]
    out += ["", "| | before | after |", "|---|---|---|",
            f"| mean tip error (free rows) | {tb.text(1e3, '.3f', 'mm')} | {ta.text(1e3, '.3f', 'mm')} |",
            f"| mean contact-force error | {fb.text(1.0, '.4f', 'N')} | {fa.text(1.0, '.4f', 'N')} |",
            f"| EI | {d.base.ei:.5g} N·m² | {d.augmented.ei:.5g} N·m² |",
            f"| EA | {d.base.ea:.5g} N | {d.augmented.ea:.5g} N |",
            f"| χ² / dof | {d.base.chi2:.4g} / {d.base.dof} | {final.chi2:.4g} / {final.dof} |",
            "", "## Noise", "", noise_text(d.noise), "",
            "## Why", ""]
    out += [f"- {line}" for line in discovery_reason(d).splitlines()]
    if d.outliers:
        out += ["", "## Outliers (left out)", "", "| line | columns | normalized residual |", "|---|---|---|"]
        out += [f"| {o.line} | {', '.join(o.columns)} | {', '.join(f'{z:+.3g}' for z in o.z)} |" for o in d.outliers]
    out += ["", "## Selection steps", ""]
    for k, s in enumerate(d.steps, 1):
        what = (f"added `{s.effect}`" if s.effect else "nothing added (end of the forward selection)") \
            if s.action == "add" else f"removed `{s.effect}` ({s.note or 'backward check'})"
        out += [f"### Step {k}: {what}", ""]
        if s.screened:
            out.append("First-order χ² gain of each candidate: " + ", ".join(
                f"{n} {g:.4g}" for n, g in sorted(s.screened.items(), key=lambda kv: -kv[1])) + ".")
            out.append("")
        if s.candidates:
            out += ["| effect | parameters | Δ(−2 log L) | ΔBIC | p | held-out −2 log L | tip error | fit |",
                    "|---|---|---|---|---|---|---|---|"]
            for c in s.candidates:
                params = ", ".join(f"{kk} = {v:.4g}" for kk, v in c.params_public.items())
                cv = f"{c.cv_m2ll:.4g}" if c.cv_m2ll is not None else "—"
                state = "converged" if c.converged else f"not converged: {c.unconverged_reason}"
                out.append(f"| {c.effect} | {params} | {c.delta_m2ll:.4g} | {c.delta_bic:.4g} | {c.lrt_p:.2g} | {cv} | "
                           f"{_mm(c.tip)} | {state} |")
            for name, err in s.failed.items():
                out.append(f"| {name} | — | — | — | — | — | — | failed: {err.replace('|', '/')} |")
            out.append("")
        elif s.failed:
            out += ["| effect | fit |", "|---|---|"] + [f"| {n} | failed: {e.replace('|', '/')} |" for n, e in s.failed.items()] + [""]
        if s.action == "remove" and s.evidence is not None:
            out += [f"Evidence for keeping it: ΔBIC = {s.evidence.delta_bic:.4g}, p = {s.evidence.lrt_p:.2g}.", ""]
        if s.cv_before is not None:
            out += [f"Held-out −2 log L before the step: {s.cv_before:.4g}.", ""]
        out += [f"Error after: {_mm(tip_error_figure(s.after.predictions))}; χ² = {s.after.chi2:.4g} on {s.after.dof}.", ""]
        fig = (step_figures or {}).get(k)
        if fig:
            out += [f"![residuals before and after step {k}]({fig})", ""]
    out += ["## Where the misfit sits (final model)", "", str(d.misfit.get("where", "")), "",
            "| sweep | χ² | n | p | worst column | mean residual |", "|---|---|---|---|---|---|"]
    for s in d.misfit.get("sweeps", []):
        out.append(f"| {s['sweep']} | {s['chi2']:.4g} | {s['n']} | {s['p_value']:.2g} | {s['worst_column']} | "
                   f"{s['mean_residual']:+.3g} {s['unit']} |")
    ways = d.misfit.get("pressure_change", {})
    if ways:
        out += ["", "| pressure | rows | χ² | n | p |", "|---|---|---|---|---|"]
        out += [f"| {w} | {v['rows']} | {v['chi2']:.4g} | {v['n']} | {v['p_value']:.2g} |" for w, v in ways.items()]
    out += ["", "## Residuals of the base model by sweep", "",
            "| sweep | rows | χ² | n | p | trend with pressure |", "|---|---|---|---|---|---|"]
    out += [f"| {b.label} | {b.rows} | {b.chi2:.4g} | {b.n} | {b.p_value:.2g} | {b.trend:+.2f} |" for b in d.breakdown]
    if d.base_cv_m2ll is not None:
        out.append(f"\nBase model held-out −2 log L: {d.base_cv_m2ll:.4g}.")
    if d.notes:
        out += ["", "## Notes", ""] + [f"- {n}" for n in d.notes]
    if figures:
        out += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures]
    return "\n".join(out) + "\n"


__all__ = ["discovery_reason", "discovery_json", "discovery_report"]
