"""The discrepancy workflow: where model and measurements disagree, which effect is missing.

1. Fit the base model (EI, EA) to the whole log (:func:`usba_ctrl.experiments.identify.fit`), with the
   effective variance of each residual: sensor noise plus the gauge's ±0.25 kPa carried through
   ``∂output/∂P``. A correct model then leaves χ² ≈ its degrees of freedom.
2. Break the whitened residuals down by sweep (test kind, load, plane) and pressure: χ² per sweep
   and its probability under the noise, the mean signed residual of each kind, and its trend with
   pressure.
3. For each effect of the registry, refit EI, EA and the effect's parameters together. Score by
   the likelihood-ratio statistic Δ(−2 log L), the information criteria (AIC, BIC) and the
   held-out −2 log L of leave-one-sweep-out refits (linearised at the optimum: one Gauss–Newton
   step per held-out sweep, so no refits are needed).
4. Name the effect only if its fit converged (the optimiser converged and the effective-variance
   weights settled: :attr:`usba_ctrl.experiments.identify.FitResult.converged`) and it is clearly
   significant: ΔBIC ≥ :data:`MIN_DELTA_BIC` (very strong evidence on Kass & Raftery's scale),
   likelihood-ratio p < :data:`MAX_P` and a better held-out score than the base model. Otherwise
   the answer is ``none``. A candidate whose fit raised is reported with its error.

Every error figure comes with its rows: the mean over ``*_rows`` rows, ``*_left_out`` measured
rows left out because the model could not compute them (:class:`usba_ctrl.experiments.predict.ErrorFigure`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np
from scipy import stats

from ..model.actuator import Actuator
from ..model.effects import EFFECT_NAMES, get_effect, to_public
from .identify import FitResult, Sigmas, fit
from .logs import ExperimentLog
from .predict import ErrorFigure, RowPrediction, force_error_figure, predict_log, tip_error_figure

MIN_DELTA_BIC = 10.0
MAX_P = 1e-3
CANDIDATE_NFEV = 60  # a candidate that explains the log converges in far fewer; one that does not need not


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


@dataclass(frozen=True)
class Candidate:
    """One effect's refit and its evidence (``tip``/``force``: the refit's errors with their rows)."""

    effect: str
    fit: FitResult
    delta_m2ll: float
    lrt_p: float
    aic: float
    bic: float
    delta_bic: float
    cv_m2ll: float | None
    tip: ErrorFigure
    force: ErrorFigure
    tip_shift: float
    sweeps_chi2: dict[str, float]

    @property
    def tip_error(self) -> float:
        """Mean tip error of the refit [m]."""
        return self.tip.value

    @property
    def force_error(self) -> float:
        """Mean contact-force error of the refit [N]."""
        return self.force.value

    @property
    def converged(self) -> bool:
        """Whether the refit converged (:attr:`FitResult.converged`)."""
        return self.fit.converged

    @property
    def unconverged_reason(self) -> str | None:
        """Why the refit has not converged, or ``None``."""
        if not self.fit.success:
            return f"the optimiser stopped before converging ({' '.join(self.fit.message.split())})"
        if not self.fit.settled:
            return "the effective-variance weights did not settle"
        return None

    @property
    def params_public(self) -> dict[str, float]:
        """The fitted effect parameters with their public keys (docs/effects.md)."""
        return to_public(self.effect, self.fit.effect_params)

    def significant(self, base_cv: float | None) -> bool:
        """Whether the improvement over the base model is clearly significant (the evidence alone)."""
        cv_ok = base_cv is None or (self.cv_m2ll is not None and self.cv_m2ll < base_cv)
        return self.delta_bic >= MIN_DELTA_BIC and self.lrt_p < MAX_P and cv_ok

    def nameable(self, base_cv: float | None) -> bool:
        """Whether the effect may be named: clearly significant, from a converged fit."""
        return self.converged and self.significant(base_cv)


@dataclass(frozen=True)
class Discovery:
    """The outcome of :func:`discover`.

    ``failed`` maps each candidate whose fit raised to its error; ``tip_before`` … ``force_after``
    are the errors with their rows (``error_before`` etc. their values).
    """

    effect: str
    base: FitResult
    base_bic: float
    base_aic: float
    base_cv_m2ll: float | None
    candidates: tuple[Candidate, ...]
    breakdown: tuple[SweepBreakdown, ...]
    reason: str
    augmented: Actuator
    error_before: float
    error_after: float
    force_error_before: float
    force_error_after: float
    predictions_before: tuple[RowPrediction, ...]
    predictions_after: tuple[RowPrediction, ...]
    tip_before: ErrorFigure
    tip_after: ErrorFigure
    force_before: ErrorFigure
    force_after: ErrorFigure
    elapsed: float
    notes: tuple[str, ...] = field(default_factory=tuple)
    failed: dict[str, str] = field(default_factory=dict)

    @property
    def chosen(self) -> Candidate | None:
        """The named effect's candidate, or ``None``."""
        return next((c for c in self.candidates if c.effect == self.effect), None)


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


def _bic(result: FitResult) -> tuple[float, float]:
    k = len(result.names)
    m2ll = result.neg2_log_likelihood
    return m2ll + 2 * k, m2ll + k * math.log(result.n_data)


def cross_validate(result: FitResult) -> float:
    """Leave-one-sweep-out −2 log L, summed over sweeps, by the linearised refit of :func:`fit`'s optimum.

    Holding sweep ``s`` out moves the estimate by ``Δθ = (J₋ₛᵀJ₋ₛ)⁻¹ Jₛᵀ rₛ`` (one Gauss–Newton
    step of the fit on the other sweeps, since ``Jᵀr = 0`` at the optimum); the held-out score is
    ``‖rₛ + Jₛ Δθ‖² + log det(2π Cₛ)``. No refits are needed, and it is exact for a model linear in
    its parameters near the optimum.
    """
    r, J = result.whitened, result.whitened_jacobian
    labels = np.repeat([b[0] for b in result.blocks], [b[1] for b in result.blocks])
    logdet = {}
    for label, _, ld in result.blocks:
        logdet[label] = logdet.get(label, 0.0) + ld
    if len(logdet) < 2:
        return math.nan
    total = 0.0
    for label, ld in logdet.items():
        held = labels == label
        Jt, Js, rs = J[~held], J[held], r[held]
        step = np.linalg.lstsq(Jt.T @ Jt, Js.T @ rs, rcond=None)[0]
        e = rs + Js @ step
        total += float(e @ e) + ld
    return total


def _sweep_chi2(result: FitResult) -> dict[str, float]:
    out: dict[str, float] = {}
    for r in result.residuals:
        out[r.sweep] = out.get(r.sweep, 0.0) + r.normalized**2
    return out


def _tip_shift(aug: Actuator, effect: str, log: ExperimentLog, preds: Sequence[RowPrediction]) -> float:
    """RMS tip shift [m] the fitted effect causes on the free rows with a measured tip."""
    off = replace(aug, effects={k: v for k, v in aug.effects.items() if k != effect})
    without = predict_log(off, log)
    shifts = [math.hypot(a.result.tip_x - b.result.tip_x, a.result.tip_y - b.result.tip_y)
              for a, b in zip(preds, without)
              if a.row.test == "free" and a.row.tip_x is not None and a.ok and b.ok]
    return float(np.sqrt(np.mean(np.square(shifts)))) if shifts else 0.0


def discover(act: Actuator, log: ExperimentLog, *, sigmas: Sigmas = Sigmas(),
             candidates: Sequence[str] = EFFECT_NAMES, progress: Callable[[str], None] | None = None,
             cross_validation: bool = True) -> Discovery:
    """Find which effect of the registry the base model is missing on ``log`` (or ``none``).

    Parameters
    ----------
    act : geometry (and the starting EI, EA); effects already in ``act`` are kept fixed
    log : the experiment log
    sigmas : sensor noise and gauge half-width
    candidates : effect names to try (default: the whole registry)
    progress : called with a line of text per step
    cross_validation : score every model on held-out sweeps (linearised leave-one-sweep-out)
    """
    t0 = time.perf_counter()
    say = progress or (lambda m: None)
    for name in candidates:
        get_effect(name)
    say("discover: fitting the base model (EI, EA)")
    base = fit(act, log, None, sigmas=sigmas)
    base_aic, base_bic = _bic(base)
    parts = breakdown(base, log)
    scored: list[Candidate] = []
    failed: dict[str, str] = {}
    for name in candidates:
        if name in act.effects:
            continue
        say(f"discover: trying {name}")
        try:
            res = fit(act, log, name, sigmas=sigmas, start={"ei": base.ei, "ea": base.ea}, max_nfev=CANDIDATE_NFEV)
        except Exception as exc:  # an effect the log cannot constrain is reported, not fatal
            failed[name] = " ".join(str(exc).split()) or type(exc).__name__
            say(f"discover: {name} could not be fitted ({failed[name]})")
            continue
        aic, bic = _bic(res)
        dm = base.neg2_log_likelihood - res.neg2_log_likelihood
        k = len(res.names) - len(base.names)
        scored.append(Candidate(
            effect=name, fit=res, delta_m2ll=dm, lrt_p=float(stats.chi2.sf(max(dm, 0.0), k)),
            aic=aic, bic=bic, delta_bic=base_bic - bic, cv_m2ll=None,
            tip=tip_error_figure(res.predictions), force=force_error_figure(res.predictions),
            tip_shift=_tip_shift(res.actuator, name, log, res.predictions), sweeps_chi2=_sweep_chi2(res)))
    scored.sort(key=lambda c: -c.delta_bic)
    base_cv = cross_validate(base) if cross_validation else None
    if base_cv is not None and not math.isfinite(base_cv):
        base_cv = None  # a single sweep: nothing to hold out
    if base_cv is not None:
        scored = [replace(c, cv_m2ll=cross_validate(c.fit)) for c in scored]
    passing = [c for c in scored if c.nameable(base_cv)]
    chosen = passing[0] if passing else None
    before, after = base.predictions, (chosen.fit.predictions if chosen else base.predictions)
    reason = _reason(base, parts, scored, chosen, base_cv, failed)
    tb, ta, fb, fa = (tip_error_figure(before), tip_error_figure(after),
                      force_error_figure(before), force_error_figure(after))
    return Discovery(
        effect=chosen.effect if chosen else "none", base=base, base_bic=base_bic, base_aic=base_aic,
        base_cv_m2ll=base_cv, candidates=tuple(scored), breakdown=parts, reason=reason,
        augmented=chosen.fit.actuator if chosen else base.actuator,
        error_before=tb.value, error_after=ta.value, force_error_before=fb.value, force_error_after=fa.value,
        predictions_before=tuple(before), predictions_after=tuple(after),
        elapsed=time.perf_counter() - t0, failed=failed, tip_before=tb, tip_after=ta, force_before=fb, force_after=fa,
    )


_UNIT = {"tip_x": ("mm", 1e3), "tip_y": ("mm", 1e3), "length": ("mm", 1e3), "bend_angle": ("deg", 180 / math.pi),
         "contact_angle": ("deg", 180 / math.pi), "force": ("N", 1.0)}


def _describe(b: SweepBreakdown) -> str:
    worst = max(b.bias, key=lambda k: abs(b.bias[k]))
    unit, f = _UNIT[worst]
    way = "above" if b.mean_residual[worst] > 0 else "below"
    trend = ""
    if abs(b.trend) > 0.5:
        trend = ", growing with pressure" if b.trend * b.mean_residual[worst] > 0 else ", shrinking with pressure"
    return (f"'{b.label}' (χ²/n = {b.chi2 / b.n:.3g}): measured {worst} {way} the model by "
            f"{abs(b.mean_residual[worst]) * f:.3g} {unit} on average{trend}")


def _mm(fig: ErrorFigure) -> str:
    return fig.text(1e3, ".3g", "mm")


def _reason(base: FitResult, parts, scored: list[Candidate], chosen: Candidate | None, base_cv,
            failed: dict[str, str] | None = None) -> str:
    noise = (f"The base model (EI = {base.ei:.4g} N·m², EA = {base.ea:.4g} N) leaves χ² = {base.chi2:.4g} on "
             f"{base.dof} degrees of freedom (p = {base.p_value:.2g}), where the sensor noise and the ±"
             f"{base.sigmas.gauge / 1e3:g} kPa gauge together would give about {base.dof}.")
    bad = [b for b in parts if b.p_value < 1e-3]
    where = ("Disagreeing sweeps: " + "; ".join(_describe(b) for b in bad) + ".") if bad else \
        "No sweep disagrees beyond the noise."
    lines = [noise, where]
    for c in scored:
        cv = f", held-out −2 log L {c.cv_m2ll:.4g} vs {base_cv:.4g}" if c.cv_m2ll is not None and base_cv is not None else ""
        params = ", ".join(f"{k} = {v:.4g}" for k, v in c.params_public.items())
        why = c.unconverged_reason
        unconverged = f" Its fit did not converge ({why}): it cannot be named." if why else ""
        lines.append(f"{c.effect} ({params}): Δ(−2 log L) = {c.delta_m2ll:.4g}, ΔBIC = {c.delta_bic:.4g}, "
                     f"p = {c.lrt_p:.2g}{cv}; tip error {_mm(c.tip)}.{unconverged}")
    for name, err in (failed or {}).items():
        lines.append(f"{name}: its fit failed ({err}): it cannot be named.")
    if chosen:
        others = [c for c in scored if c is not chosen and c.delta_bic <= chosen.delta_bic]
        runner = f" The next best, {others[0].effect}, explains less (ΔBIC {others[0].delta_bic:.4g})." if others else ""
        lines.append(f"Named: {chosen.effect}. Its improvement is clearly significant (ΔBIC ≥ {MIN_DELTA_BIC:g}, "
                     f"p < {MAX_P:g}, better on held-out sweeps) and its fit converged; the tip error falls from "
                     f"{_mm(tip_error_figure(base.predictions))} to {_mm(chosen.tip)}.{runner}")
    else:
        best = scored[0] if scored else None
        why = ""
        if best is not None:
            if best.delta_bic < MIN_DELTA_BIC or best.lrt_p >= MAX_P:
                tail = ""
            elif not best.significant(base_cv):
                tail = ", but does worse on held-out sweeps"
            else:
                tail = f", but its fit did not converge ({best.unconverged_reason})"
            why = (f" The best candidate, {best.effect}, gains ΔBIC = {best.delta_bic:.3g} (needs ≥ {MIN_DELTA_BIC:g}) "
                   f"at p = {best.lrt_p:.2g}{tail}.")
        lines.append("Named: none. No effect improves the fit clearly beyond what the noise explains"
                     + (" with a converged fit" if any(c.significant(base_cv) for c in scored) else "") + "." + why)
    return "\n".join(lines)


def discovery_json(d: Discovery) -> dict[str, object]:
    """The JSON object of ``discover --json`` (docs/cli.md).

    Each error figure ``<name>_<unit>`` comes with ``<name>_rows`` (rows in the mean) and
    ``<name>_left_out`` (measured rows the model could not compute). ``candidates`` holds every
    effect tried: a fit that raised has only ``error`` (and ``converged``/``significant`` false).
    """
    chosen = d.chosen
    return {
        "effect": d.effect,
        "params": chosen.params_public if chosen else {},
        "ei_nm2": d.augmented.ei,
        "ea_n": d.augmented.ea,
        **d.tip_before.public("error_before_mm", 1e3),
        **d.tip_after.public("error_after_mm", 1e3),
        **d.force_before.public("force_error_before_n"),
        **d.force_after.public("force_error_after_n"),
        "base": {"ei_nm2": d.base.ei, "ea_n": d.base.ea, "chi2": d.base.chi2, "dof": d.base.dof,
                 "p_value": d.base.p_value, "neg2_log_likelihood": d.base.neg2_log_likelihood,
                 "aic": d.base_aic, "bic": d.base_bic, "cv_neg2_log_likelihood": d.base_cv_m2ll},
        "candidates": {**{
            c.effect: {
                "params": c.params_public,
                "ci95": {p.key: [lo / p.to_si, hi / p.to_si] for p in get_effect(c.effect).params
                         for lo, hi in [c.fit.ci95[p.symbol]]},
                "ei_nm2": c.fit.ei, "ea_n": c.fit.ea,
                **c.tip.public("error_mm", 1e3), **c.force.public("force_error_n"),
                "tip_shift_mm": c.tip_shift * 1e3,
                "neg2_log_likelihood": c.fit.neg2_log_likelihood, "delta_neg2_log_likelihood": c.delta_m2ll,
                "lrt_p": c.lrt_p, "aic": c.aic, "bic": c.bic, "delta_bic": c.delta_bic,
                "cv_neg2_log_likelihood": c.cv_m2ll, "significant": c.significant(d.base_cv_m2ll),
                "converged": c.converged, "optimizer_message": c.fit.message, "fit_notes": list(c.fit.notes),
            }
            for c in d.candidates
        }, **{name: {"error": err, "converged": False, "significant": False} for name, err in d.failed.items()}},
        "sweeps": [{"sweep": b.label, "test": b.test, "rows": b.rows, "chi2": b.chi2, "n": b.n,
                    "p_value": b.p_value, "trend_with_pressure": b.trend} for b in d.breakdown],
        "reason": d.reason,
        "elapsed_s": d.elapsed,
    }


def discovery_report(d: Discovery, log: ExperimentLog, figures: Sequence[str] = ()) -> str:
    """A markdown report of the discovery, with the figures' file names."""
    tb, ta, fb, fa = d.tip_before, d.tip_after, d.force_before, d.force_after
    out = [f"# Discrepancy report: {log.path}", "", f"**Effect: `{d.effect}`**"]
    if d.chosen:
        out.append("; ".join(f"{k} = {v:.4g}" for k, v in d.chosen.params_public.items()))
    out += ["", "| | before | after |", "|---|---|---|",
            f"| mean tip error (free rows) | {tb.text(1e3, '.3f', 'mm')} | {ta.text(1e3, '.3f', 'mm')} |",
            f"| mean contact-force error | {fb.text(1.0, '.4f', 'N')} | {fa.text(1.0, '.4f', 'N')} |",
            f"| EI | {d.base.ei:.5g} N·m² | {d.augmented.ei:.5g} N·m² |",
            f"| EA | {d.base.ea:.5g} N | {d.augmented.ea:.5g} N |", "", "## Why", ""]
    out += [f"- {line}" for line in d.reason.splitlines()]
    out += ["", "## Residuals of the base model by sweep", "",
            "| sweep | rows | χ² | n | p | trend with pressure |", "|---|---|---|---|---|---|"]
    out += [f"| {b.label} | {b.rows} | {b.chi2:.4g} | {b.n} | {b.p_value:.2g} | {b.trend:+.2f} |" for b in d.breakdown]
    out += ["", "## Candidates", "",
            "| effect | parameters | Δ(−2 log L) | ΔBIC | p | held-out −2 log L | tip error | fit |",
            "|---|---|---|---|---|---|---|---|"]
    for c in d.candidates:
        params = ", ".join(f"{k} = {v:.4g}" for k, v in c.params_public.items())
        cv = f"{c.cv_m2ll:.4g}" if c.cv_m2ll is not None else "—"
        state = "converged" if c.converged else f"not converged: {c.unconverged_reason}"
        out.append(f"| {c.effect} | {params} | {c.delta_m2ll:.4g} | {c.delta_bic:.4g} | {c.lrt_p:.2g} | {cv} | "
                   f"{_mm(c.tip)} | {state} |")
    for name, err in d.failed.items():
        out.append(f"| {name} | — | — | — | — | — | — | failed: {err.replace('|', '/')} |")
    if d.base_cv_m2ll is not None:
        out.append(f"\nBase model held-out −2 log L: {d.base_cv_m2ll:.4g}.")
    if figures:
        out += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures]
    return "\n".join(out) + "\n"
