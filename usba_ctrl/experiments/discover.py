"""The discrepancy workflow: where model and measurements disagree, which effects are missing, and
whether what remains is noise (docs/identification.md#the-discrepancy-workflow).

1. Fit the base model (EI, EA) to the whole log (:func:`usba_ctrl.experiments.identify.fit`), with the
   effective variance of each residual: sensor noise plus the gauge's ±0.25 kPa carried through
   the model. A correct model then leaves χ² ≈ its degrees of freedom.
2. Outliers: under the final model of a selection, cells whose normalized residual is beyond
   :data:`OUTLIER_Z` robust σ of the median (σ from the MAD, never below 1) are flagged
   (:func:`find_outliers`); their rows are left out and the selection rerun while the flagged set
   changes.
3. Forward selection. At each step every remaining effect of the registry is screened by the χ²
   it would remove to first order (:func:`usba_ctrl.experiments.identify.linearised_gains`); the best
   few are refitted with everything already named (EI, EA and every named effect free). The best
   refit that is clearly significant against the current model — ΔBIC ≥ :data:`MIN_DELTA_BIC`,
   likelihood-ratio p < :data:`MAX_P`, a better held-out score (leave-one-sweep-out, linearised) —
   and converged is added. Repeat until none passes.
4. Backward check: an effect no longer clearly significant given the others is removed (refit).
5. Verdict: χ² of the final model against its degrees of freedom, overall and per sweep. Beyond
   the noise (p < :data:`UNEXPLAINED_P`) the verdict is ``unexplained``, with where the misfit
   sits; else ``named`` (effects were added) or ``none``.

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

from ..errors import UsageError
from ..model.actuator import Actuator
from ..model.effects import EFFECT_NAMES, get_effect, to_public
from .identify import FitResult, Residual, evaluate, fit, linearised_gains
from .logs import ExperimentLog
from .noise import Sigmas
from .predict import (
    ErrorFigure,
    RowPrediction,
    force_error_figure,
    predict_log,
    tip_error_figure,
)

MIN_DELTA_BIC = 10.0
MAX_P = 1e-3
CANDIDATE_NFEV = 60  # a candidate that explains the log converges in far fewer; one that does not need not
QUICK_NFEV = 12  # where several candidates are refitted, each first gets one pass of this many evaluations
SCREEN_MIN = 5.0  # a candidate whose first-order χ² gain is below this is not refitted (ΔBIC ≥ 10 needs far more)
SCREEN_SHARE = 0.25  # ... nor one below this share of the best candidate's gain
SCREEN_FITS = 3  # at most this many candidates refitted per step, best screened first
UNEXPLAINED_P = 1e-3  # χ² upper-tail probability (overall or of a sweep) below which the log is unexplained
OUTLIER_Z = 5.0  # robust σ beyond the median normalized residual that make a cell an outlier
OUTLIER_SHARE = 0.1  # more outlier rows than this share (and than 3) is misfit, not outliers
MAX_OUTLIER_PASSES = 3
REPEAT_Z = 4.0  # rows at the same pressure and load whose measurements differ by more σ disagree

COLUMN = {"tip_x": "tip_x_mm", "tip_y": "tip_y_mm", "length": "length_mm", "bend_angle": "bend_angle_deg",
          "force": "force_n", "contact_angle": "contact_angle_deg"}
_UNIT = {"tip_x": ("mm", 1e3), "tip_y": ("mm", 1e3), "length": ("mm", 1e3), "bend_angle": ("deg", 180 / math.pi),
         "contact_angle": ("deg", 180 / math.pi), "force": ("N", 1.0)}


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
    """One effect's refit against a reference model and its evidence.

    ``fit`` has EI, EA, every effect already named and this one free; ``delta_*`` are against the
    reference (the model before the step; for the backward check, the model without this effect);
    ``tip``/``force`` the refit's errors with their rows; ``screen`` the first-order χ² gain that
    selected it for a refit.
    """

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
    screen: float | None = None
    short_fit: bool = False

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
        if self.short_fit:
            return (f"a short fit ({QUICK_NFEV} evaluations, one pass) to rank it: another candidate led, "
                    "and only the leader is fitted to convergence")
        if not self.fit.success:
            return f"the optimiser stopped before converging ({' '.join(self.fit.message.split())})"
        if not self.fit.settled:
            return "the effective-variance weights did not settle"
        return None

    @property
    def params_public(self) -> dict[str, float]:
        """The fitted parameters of this effect with their public keys (docs/effects.md)."""
        return to_public(self.effect, self.fit.effect_params)

    def significant(self, base_cv: float | None) -> bool:
        """Whether the improvement over the reference is clearly significant (the evidence alone)."""
        cv_ok = base_cv is None or (self.cv_m2ll is not None and self.cv_m2ll < base_cv)
        return self.delta_bic >= MIN_DELTA_BIC and self.lrt_p < MAX_P and cv_ok

    def nameable(self, base_cv: float | None) -> bool:
        """Whether the effect may be named: clearly significant, from a converged fit."""
        return self.converged and self.significant(base_cv)


@dataclass(frozen=True)
class Step:
    """One step of the selection.

    ``action`` is ``"add"`` (forward: ``effect`` added; ``None`` when no candidate passed and the
    forward selection ended) or ``"remove"`` (backward check). ``before``/``after`` are the models
    around it (equal when nothing changed), ``effects`` the named effects after it; ``screened``
    the first-order χ² gain of every candidate considered, ``candidates`` those refitted (with
    their evidence against ``before``), ``failed`` those whose refit raised; ``evidence`` the
    deciding candidate (for a removal: the evidence *for* keeping the effect, which fell short).
    """

    action: str
    effect: str | None
    effects: tuple[str, ...]
    before: FitResult
    after: FitResult
    cv_before: float | None
    cv_after: float | None
    screened: dict[str, float]
    candidates: tuple[Candidate, ...]
    failed: dict[str, str]
    evidence: Candidate | None
    note: str = ""

    @property
    def tip_after(self) -> ErrorFigure:
        """The tip error of the model after the step."""
        return tip_error_figure(self.after.predictions)


@dataclass(frozen=True)
class Outlier:
    """A row left out as an outlier: its CSV line, the flagged columns and their normalized residuals."""

    row: int
    line: int
    columns: tuple[str, ...]
    z: tuple[float, ...]


@dataclass(frozen=True)
class Discovery:
    """The outcome of :func:`discover`.

    ``verdict`` is ``"none"``, ``"named"`` or ``"unexplained"``; ``effects`` the named effects in the
    order they were added; ``effect`` the first (or ``"none"``). ``final`` is the augmented model's
    fit (outliers left out), ``augmented`` its actuator, written even when it does not explain the
    log (``explains`` false). ``candidates``/``failed`` are the first step's (against the base
    model); ``steps`` every step; ``misfit`` where the final model's misfit sits
    (:func:`misfit_summary`). ``tip_before`` … ``force_after`` are the errors of the base and the
    final model with their rows, outliers left out (``error_before`` etc. their values).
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
    verdict: str = "none"
    effects: tuple[str, ...] = ()
    final: FitResult | None = None
    steps: tuple[Step, ...] = ()
    outliers: tuple[Outlier, ...] = ()
    misfit: dict[str, object] = field(default_factory=dict)
    final_breakdown: tuple[SweepBreakdown, ...] = ()
    named: tuple[Candidate, ...] = ()

    @property
    def explains(self) -> bool:
        """Whether the augmented model explains the log within the noise."""
        return self.verdict != "unexplained"

    @property
    def chosen(self) -> Candidate | None:
        """The first named effect's evidence in the final model (``named``: the final fit against the
        same model without it), or ``None``."""
        return next((c for c in self.named if c.effect == self.effect),
                    next((c for c in self.candidates if c.effect == self.effect), None))

    def params_public(self, effect: str) -> dict[str, float]:
        """A named effect's parameters in the final model, public keys."""
        return to_public(effect, (self.final or self.base).effect_params)


# ---------------------------------------------------------------- evidence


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


def _cv(result: FitResult, enabled: bool) -> float | None:
    if not enabled:
        return None
    v = cross_validate(result)
    return v if math.isfinite(v) else None  # a single sweep: nothing to hold out


def _evidence(effect: str, with_it: FitResult, without: FitResult, cv_enabled: bool,
              screen: float | None = None) -> Candidate:
    """The evidence for ``effect``: the model ``with_it`` against the same model ``without`` it."""
    aic, bic = _bic(with_it)
    dm = without.neg2_log_likelihood - with_it.neg2_log_likelihood
    k = len(with_it.names) - len(without.names)
    return Candidate(
        effect=effect, fit=with_it, delta_m2ll=dm, lrt_p=float(stats.chi2.sf(max(dm, 0.0), k)),
        aic=aic, bic=bic, delta_bic=_bic(without)[1] - bic, cv_m2ll=_cv(with_it, cv_enabled),
        tip=tip_error_figure(with_it.predictions), force=force_error_figure(with_it.predictions),
        tip_shift=math.nan, sweeps_chi2=_sweep_chi2(with_it), screen=screen)


# ---------------------------------------------------------------- outliers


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


def without_rows(log: ExperimentLog, rows: Sequence[int]) -> ExperimentLog:
    """``log`` with the measurements of ``rows`` (indices) blanked: they still shape the loading path."""
    if not rows:
        return log
    drop = set(rows)
    blank = dict.fromkeys(COLUMN, None)
    return ExperimentLog(log.path, tuple(replace(r, **blank) if r.index in drop else r for r in log.rows))


# ---------------------------------------------------------------- selection


def _start(result: FitResult, effects: Sequence[str]) -> dict[str, float]:
    keep = {"ei", "ea"} | {p.symbol for e in effects for p in get_effect(e).params}
    return {k: v for k, v in result.values.items() if k in keep}


def _fit_job(args: tuple, raise_errors: bool = False) -> FitResult | Exception:
    """One candidate fit (module level, so that a process pool can run it)."""
    act, log, effects, sigmas, start, extra = args
    try:
        return fit(act, log, effects, sigmas=sigmas, start=start, **extra)
    except Exception as exc:
        if raise_errors:
            raise
        return exc


class _Selector:
    """Forward selection and the backward check on one (outlier-free) log; refits are cached by effect set."""

    def __init__(self, act: Actuator, log: ExperimentLog, base: FitResult, pool: Sequence[str], sigmas: Sigmas,
                 cv: bool, say: Callable[[str], None], jobs: int = 1):
        self.act, self.log, self.base, self.pool, self.sigmas, self.cv, self.say = act, log, base, pool, sigmas, cv, say
        self.jobs = jobs
        self.fits: dict[frozenset, FitResult] = {frozenset(): base}
        self.quick: dict[frozenset, FitResult] = {}
        self.errors: dict[tuple[frozenset, bool], Exception] = {}

    def _fit_args(self, effects: tuple[str, ...], start_from: FitResult, quick: bool) -> tuple:
        extra = dict(max_nfev=QUICK_NFEV, max_outer=1) if quick else dict(max_nfev=CANDIDATE_NFEV)
        return self.act, self.log, effects, self.sigmas, _start(start_from, effects), extra

    def refit(self, effects: tuple[str, ...], start_from: FitResult, quick: bool = False) -> FitResult:
        key = (frozenset(effects), quick)
        cache = self.fits if not quick else self.quick
        if frozenset(effects) in self.fits:
            return self.fits[frozenset(effects)]
        if key in self.errors:
            raise self.errors.pop(key)
        if key[0] not in cache:
            cache[key[0]] = _fit_job(self._fit_args(effects, start_from, quick), raise_errors=True)
        return cache[key[0]]

    def prefetch(self, sets: Sequence[tuple[str, ...]], start_from: FitResult, quick: bool) -> None:
        """Fit the effect sets not yet fitted side by side, in up to ``jobs`` processes (the results
        and errors are those :meth:`refit` would give, in any order)."""
        cache = self.fits if not quick else self.quick
        todo = [e for e in sets if frozenset(e) not in self.fits and frozenset(e) not in cache]
        if self.jobs <= 1 or len(todo) <= 1:
            return
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self.say(f"discover: fitting {len(todo)} candidates in {min(self.jobs, len(todo))} processes")
        ctx = multiprocessing.get_context("fork" if "fork" in multiprocessing.get_all_start_methods() else None)
        with ProcessPoolExecutor(max_workers=min(self.jobs, len(todo)), mp_context=ctx) as pool:
            results = list(pool.map(_fit_job, [self._fit_args(e, start_from, quick) for e in todo]))
        for effects, res in zip(todo, results):
            if isinstance(res, Exception):
                self.errors[(frozenset(effects), quick)] = res
            else:
                cache[frozenset(effects)] = res

    @staticmethod
    def _passes(c: Candidate, ref_cv: float | None) -> bool:
        return c.significant(ref_cv) and c.fit.success and not c.short_fit

    def _finish(self, c: Candidate, effects: tuple[str, ...], current: FitResult, cur_cv: float | None) -> Candidate:
        """A clearly significant refit stopped by the evaluation budget continues once from where it got to."""
        if c.fit.success or c.short_fit or not c.significant(cur_cv) or "evaluations" not in c.fit.message:
            return c
        self.say(f"discover: continuing the fit of {c.effect} (stopped by its evaluation budget)")
        key = frozenset(effects + (c.effect,))
        try:
            more = fit(self.act, self.log, effects + (c.effect,), sigmas=self.sigmas,
                       start=_start(c.fit, effects + (c.effect,)), max_nfev=CANDIDATE_NFEV)
        except Exception:
            return c
        self.fits[key] = more
        return _evidence(c.effect, more, current, self.cv, c.screen)

    def _fit_batch(self, batch: list[str], effects: tuple[str, ...], current: FitResult, cur_cv: float | None,
                   screened: dict[str, float], failed: dict[str, str]) -> list[Candidate]:
        """Refit each candidate of ``batch`` with everything named; several get a short fit each, then
        the leaders (by ΔBIC) are fitted to convergence from where they got to until one passes."""
        quick = len(batch) > 1
        scored: list[Candidate] = []
        self.prefetch([effects + (name,) for name in batch], current, quick)
        for name in batch:
            self.say(f"discover: trying {name}" + (f" with {', '.join(effects)}" if effects else "")
                     + (" (short fit)" if quick else ""))
            try:
                res = self.refit(effects + (name,), current, quick)
            except Exception as exc:  # an effect the log cannot constrain is reported, not fatal
                failed[name] = " ".join(str(exc).split()) or type(exc).__name__
                self.say(f"discover: {name} could not be fitted ({failed[name]})")
                continue
            scored.append(replace(_evidence(name, res, current, self.cv, screened[name]), short_fit=quick))
        scored.sort(key=lambda c: -c.delta_bic)
        if not quick:
            return [self._finish(c, effects, current, cur_cv) for c in scored]
        # the short fits' leaders are fitted to convergence, from where they got to, until no short
        # fit promises more than the best finished one that passes
        while True:
            best = max((c.delta_bic for c in scored if self._passes(c, cur_cv)), default=-math.inf)
            lead = next((c for c in scored if c.short_fit and c.significant(cur_cv) and c.delta_bic > best), None)
            if lead is None and not any(self._passes(c, cur_cv) for c in scored):
                lead = next((c for c in scored if c.short_fit), None) if scored and scored[0].short_fit else None
            if lead is None:
                break
            self.say(f"discover: fitting {lead.effect} to convergence")
            try:
                full = self.refit(effects + (lead.effect,), lead.fit)
            except Exception as exc:
                failed[lead.effect] = " ".join(str(exc).split()) or type(exc).__name__
                scored = [c for c in scored if c.effect != lead.effect]
                continue
            done = self._finish(_evidence(lead.effect, full, current, self.cv, lead.screen), effects, current, cur_cv)
            scored = sorted((done if c.effect == lead.effect else c for c in scored), key=lambda c: -c.delta_bic)
        return scored

    def run(self) -> tuple[FitResult, tuple[str, ...], list[Step]]:
        current, effects = self.base, ()
        cur_cv = _cv(current, self.cv)
        remaining = list(self.pool)
        steps: list[Step] = []
        while remaining:
            self.say(f"discover: screening {', '.join(remaining)}" + (f" given {', '.join(effects)}" if effects else ""))
            try:
                screened = linearised_gains(self.act, self.log, effects, remaining, current.values, sigmas=self.sigmas)
            except Exception as exc:  # the screen is only a ranking: without it every candidate is refitted
                self.say(f"discover: the screen failed ({' '.join(str(exc).split())}); refitting every candidate")
                screened = {c: math.inf for c in remaining}
            order = sorted(remaining, key=lambda c: -screened[c] if math.isfinite(screened[c]) else -math.inf)
            top = max((screened[c] for c in order if not math.isnan(screened[c])), default=0.0)
            eligible = [c for c in order if screened[c] >= SCREEN_MIN or math.isinf(screened[c])]
            first = [c for c in eligible if screened[c] >= SCREEN_SHARE * top or math.isinf(top)][:SCREEN_FITS]
            rest = [c for c in eligible if c not in first]
            # the best screened first; if none of them passes, the next ones (the screen is only first order)
            batches = [first] + [rest[i:i + SCREEN_FITS] for i in range(0, len(rest), SCREEN_FITS)]
            scored: list[Candidate] = []
            failed: dict[str, str] = {}
            passing: list[Candidate] = []
            for batch in (b for b in batches if b):
                part = self._fit_batch(batch, effects, current, cur_cv, screened, failed)
                scored += part
                # while effects are still missing the model misfits and its weights cannot settle: such a
                # step is provisional, and the selection must end on a converged fit (checked below)
                passing = sorted((c for c in scored if self._passes(c, cur_cv)), key=lambda c: -c.delta_bic)
                if passing:
                    break
            scored.sort(key=lambda c: -c.delta_bic)
            if not passing:
                steps.append(Step("add", None, effects, current, current, cur_cv, cur_cv, screened,
                                  tuple(scored), failed, scored[0] if scored else None))
                break
            best = passing[0]
            best = replace(best, tip_shift=_tip_shift(best.fit.actuator, best.effect, self.log, best.fit.predictions))
            scored = [best if c.effect == best.effect else c for c in scored]
            effects = effects + (best.effect,)
            steps.append(Step("add", best.effect, effects, current, best.fit, cur_cv, best.cv_m2ll, screened,
                              tuple(scored), failed, best))
            self.say(f"discover: added {best.effect} (ΔBIC {best.delta_bic:.4g}); tip error "
                     f"{best.tip.value * 1e3:.3g} mm" + ("" if best.converged else " (provisional: not converged)"))
            current, cur_cv = best.fit, best.cv_m2ll
            remaining.remove(best.effect)
        # an effect is named only from a converged fit: undo provisional steps from the end until the model converges
        while effects and not current.converged:
            last = next(s for s in reversed(steps) if s.action == "add" and s.effect == effects[-1])
            steps.append(Step("remove", effects[-1], effects[:-1], current, last.before, cur_cv, last.cv_before,
                              {}, (), {}, last.evidence,
                              note=f"the selection ended on a fit that did not converge "
                                   f"({last.evidence.unconverged_reason if last.evidence else 'not converged'}): "
                                   "an effect is named only from a converged fit"))
            self.say(f"discover: removed {effects[-1]} (the model with it did not converge)")
            current, cur_cv, effects = last.before, last.cv_before, effects[:-1]
        # backward check: every named effect must stay clearly significant given the others
        while len(effects) >= 2:
            weakest: Candidate | None = None
            for name in effects:
                others = tuple(e for e in effects if e != name)
                self.say(f"discover: backward check of {name} given {', '.join(others)}")
                try:
                    without = self.refit(others, current)
                except Exception:
                    continue
                ev = _evidence(name, current, without, self.cv)
                if not ev.significant(_cv(without, self.cv)) and (weakest is None or ev.delta_bic < weakest.delta_bic):
                    weakest = ev
            if weakest is None:
                break
            others = tuple(e for e in effects if e != weakest.effect)
            without = self.fits[frozenset(others)]
            steps.append(Step("remove", weakest.effect, others, current, without, cur_cv, _cv(without, self.cv),
                              {}, (), {}, weakest))
            self.say(f"discover: removed {weakest.effect} (no longer significant: ΔBIC {weakest.delta_bic:.4g})")
            current, effects, cur_cv = without, others, _cv(without, self.cv)
        self.named = tuple(_evidence(e, current, self.fits[key], self.cv) for e in effects
                           if (key := frozenset(x for x in effects if x != e)) in self.fits)
        return current, effects, steps


# ---------------------------------------------------------------- misfit


def _direction(log: ExperimentLog) -> dict[int, str]:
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


def _chi2_part(res: Sequence[Residual]) -> dict[str, object]:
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
    way = _direction(log)
    sweeps = []
    for b in breakdown(result, log):
        worst = max(b.bias, key=lambda k: abs(b.bias[k]))
        unit, f = _UNIT[worst]
        sweeps.append({"sweep": b.label, "test": b.test, "chi2": b.chi2, "n": b.n, "p_value": b.p_value,
                       "worst_column": COLUMN[worst], "mean_residual": b.mean_residual[worst] * f, "unit": unit,
                       "direction": "measured above the model" if b.mean_residual[worst] > 0 else "measured below the model",
                       "beyond_noise": b.p_value < UNEXPLAINED_P})
    kinds = {}
    for kind in dict.fromkeys(r.kind for r in res):
        rk = [r for r in res if r.kind == kind]
        unit, f = _UNIT[kind]
        mean = float(np.mean([r.residual for r in rk]))
        kinds[COLUMN[kind]] = {**_chi2_part(rk), "mean_residual": mean * f, "unit": unit,
                               "direction": "measured above the model" if mean > 0 else "measured below the model"}
    far = [r for r in res if abs(r.normalized) > 3]
    p_far = [index[r.row].pressure / 1e3 for r in far]
    by_way = {w: _chi2_part([r for r in res if way[r.row] == w]) for w in ("rising", "falling")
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
    out["where"] = _where_text(out)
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
                            unit, f = _UNIT[kind]
                            out.append({"sweep": sweep.label, "lines": [lines[a], lines[b]], "pressure_kpa": p / 1e3,
                                        "column": COLUMN[kind], "difference": (rb.measured - ra.measured) * f,
                                        "unit": unit, "sigmas": abs(z)})
    return out


def _against_the_way_up(act: Actuator, log: ExperimentLog, final: FitResult, effects: tuple[str, ...],
                        sigmas: Sigmas, misfit: dict[str, object], say: Callable[[str], None]) -> dict[str, object]:
    """Where a log has rows of falling pressure: the final model refitted to the rising rows alone
    (the loading path the model describes, docs/model.md) and scored on every row, so that a way
    down that disagrees with the way up is placed on the falling rows (``misfit["way_up_reference"]``)."""
    way = _direction(log)
    measured = {r.row for r in final.residuals}
    falling = [i for i in measured if way[i] == "falling"]
    if not falling or len(falling) == len(measured):
        return misfit
    say("discover: refitting the final model to the rows of rising pressure, to place the misfit")
    try:
        up = fit(act, without_rows(log, falling), effects, sigmas=sigmas, start=_start(final, effects),
                 max_nfev=CANDIDATE_NFEV)
        scored = evaluate(up.actuator, log, sigmas)
    except Exception as exc:  # the placement is extra evidence; without it the summary stands
        return {**misfit, "way_up_reference": {"error": " ".join(str(exc).split())}}
    if not scored.residuals:
        return misfit
    parts = {w: _chi2_part([r for r in scored.residuals if way[r.row] == w]) for w in ("rising", "falling")}
    on = [w for w, v in parts.items() if v["p_value"] < UNEXPLAINED_P]
    ref = {**parts, "misfit_on": on[0] if len(on) == 1 else "both" if on else "neither"}
    out = {**misfit, "way_up_reference": ref}
    out["where"] = _where_text(out)
    return out


def _where_text(m: dict[str, object]) -> str:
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


# ---------------------------------------------------------------- the workflow


def discover(act: Actuator, log: ExperimentLog, *, sigmas: Sigmas = Sigmas(),
             candidates: Sequence[str] = EFFECT_NAMES, progress: Callable[[str], None] | None = None,
             cross_validation: bool = True, jobs: int = 1) -> Discovery:
    """Find which effects of the registry the base model is missing on ``log`` (or ``none``), and
    whether the augmented model then explains the log.

    Parameters
    ----------
    act : geometry (and the starting EI, EA); effects already in ``act`` are kept fixed
    log : the experiment log
    sigmas : sensor noise and gauge half-width
    candidates : effect names to try (default: the whole registry)
    progress : called with a line of text per step
    cross_validation : score every model on held-out sweeps (linearised leave-one-sweep-out)
    jobs : processes that fit a step's candidates side by side (1: one after the other; the result
        is the same either way)
    """
    if jobs < 1:
        raise UsageError(f"jobs must be at least 1, got {jobs}")
    t0 = time.perf_counter()
    say = progress or (lambda m: None)
    for name in candidates:
        get_effect(name)
    pool = [c for c in dict.fromkeys(candidates) if c not in act.effects]
    say("discover: fitting the base model (EI, EA)")
    base_all = fit(act, log, (), sigmas=sigmas)
    # outliers are judged under the selected model, never the base one: a missing effect can leave a few
    # rows far off (a weight sweep near its swing-over) that the effect then explains
    outliers: tuple[Outlier, ...] = ()
    seen: list[tuple[int, ...]] = []
    notes: list[str] = []
    for attempt in range(MAX_OUTLIER_PASSES):
        key = tuple(o.row for o in outliers)
        seen.append(key)
        work = without_rows(log, key)
        if key:
            say(f"discover: {len(key)} outlier rows left out (lines {', '.join(str(o.line) for o in outliers)})")
            base = fit(act, work, (), sigmas=sigmas, start=_start(base_all, ()))
        else:
            base = base_all
        selector = _Selector(act, work, base, pool, sigmas, cross_validation, say, jobs)
        final, effects, steps = selector.run()
        scored = evaluate(final.actuator, log, sigmas)
        again = find_outliers(scored.residuals, log) if scored.residuals else outliers
        if tuple(o.row for o in again) == key:
            outliers = again
            break
        if tuple(o.row for o in again) in seen:
            notes.append("the outlier set alternates between selections; the last selection is kept")
            break
        outliers = again
    else:
        notes.append(f"the outlier set still changed after {MAX_OUTLIER_PASSES} selections; the last is kept")
    parts = breakdown(base, work)
    final_parts = breakdown(final, work)
    misfit = misfit_summary(final, work)
    verdict = "unexplained" if misfit["beyond_noise"] else "named" if effects else "none"
    if verdict == "unexplained":
        misfit = _against_the_way_up(act, work, final, effects, sigmas, misfit, say)
    first = steps[0] if steps else None
    first_cands = first.candidates if first else ()
    first_failed = first.failed if first else {}
    before, after = base.predictions, final.predictions
    tb, ta, fb, fa = (tip_error_figure(before), tip_error_figure(after),
                      force_error_figure(before), force_error_figure(after))
    base_aic, base_bic = _bic(base)
    d = Discovery(
        effect=effects[0] if effects else "none", base=base, base_bic=base_bic, base_aic=base_aic,
        base_cv_m2ll=_cv(base, cross_validation), candidates=tuple(first_cands), breakdown=parts, reason="",
        augmented=final.actuator, error_before=tb.value, error_after=ta.value, force_error_before=fb.value,
        force_error_after=fa.value, predictions_before=tuple(before), predictions_after=tuple(after),
        tip_before=tb, tip_after=ta, force_before=fb, force_after=fa, elapsed=0.0, notes=tuple(notes),
        failed=dict(first_failed), verdict=verdict, effects=effects, final=final, steps=tuple(steps),
        outliers=outliers, misfit=misfit, final_breakdown=final_parts, named=selector.named,
    )
    return replace(d, reason=_reason(d), elapsed=time.perf_counter() - t0)


# ---------------------------------------------------------------- text, JSON and report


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


def _candidate_line(c: Candidate, ref_cv: float | None) -> str:
    cv = f", held-out −2 log L {c.cv_m2ll:.4g} vs {ref_cv:.4g}" if c.cv_m2ll is not None and ref_cv is not None else ""
    params = ", ".join(f"{k} = {v:.4g}" for k, v in c.params_public.items())
    why = c.unconverged_reason
    unconverged = f" Its fit did not converge ({why}): it cannot be named." if why else ""
    return (f"{c.effect} ({params}): Δ(−2 log L) = {c.delta_m2ll:.4g}, ΔBIC = {c.delta_bic:.4g}, "
            f"p = {c.lrt_p:.2g}{cv}; tip error {_mm(c.tip)}.{unconverged}")


def _reason(d: Discovery) -> str:
    base = d.base
    lines = [f"The base model (EI = {base.ei:.4g} N·m², EA = {base.ea:.4g} N) leaves χ² = {base.chi2:.4g} on "
             f"{base.dof} degrees of freedom (p = {base.p_value:.2g}), where the sensor noise and the ±"
             f"{base.sigmas.gauge / 1e3:g} kPa gauge together would give about {base.dof}."]
    bad = [b for b in d.breakdown if b.p_value < 1e-3]
    lines.append(("Disagreeing sweeps: " + "; ".join(_describe(b) for b in bad) + ".") if bad else
                 "No sweep disagrees beyond the noise.")
    if d.outliers:
        lines.append("Outliers (left out of the selection, never an effect): " + "; ".join(
            f"line {o.line} ({', '.join(f'{c} {z:+.3g} σ' for c, z in zip(o.columns, o.z))})" for o in d.outliers) + ".")
    for k, s in enumerate(d.steps, 1):
        given = _effects_of(s.before)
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
    named = ", ".join(d.effects) or "none"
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


def _effects_of(result: FitResult) -> tuple[str, ...]:
    return result.free_effects


def _candidate_json(c: Candidate, ref_cv: float | None) -> dict[str, object]:
    return {
        "params": c.params_public,
        "ci95": {p.key: [lo / p.to_si, hi / p.to_si] for p in get_effect(c.effect).params
                 for lo, hi in [c.fit.ci95[p.symbol]]},
        "ei_nm2": c.fit.ei, "ea_n": c.fit.ea,
        **c.tip.public("error_mm", 1e3), **c.force.public("force_error_n"),
        "tip_shift_mm": c.tip_shift * 1e3 if math.isfinite(c.tip_shift) else None,
        "neg2_log_likelihood": c.fit.neg2_log_likelihood, "delta_neg2_log_likelihood": c.delta_m2ll,
        "lrt_p": c.lrt_p, "aic": c.aic, "bic": c.bic, "delta_bic": c.delta_bic,
        "cv_neg2_log_likelihood": c.cv_m2ll, "significant": c.significant(ref_cv),
        "converged": c.converged, "optimizer_message": c.fit.message, "fit_notes": list(c.fit.notes),
        "screened_chi2_gain": c.screen, "fitted": True,
    }


def discovery_json(d: Discovery) -> dict[str, object]:
    """The JSON object of ``discover --json`` (docs/cli.md).

    Each error figure ``<name>_<unit>`` comes with ``<name>_rows`` (rows in the mean) and
    ``<name>_left_out`` (measured rows the model could not compute). ``candidates`` holds every
    effect considered at the first step: a fit that raised has only ``error`` (and
    ``converged``/``significant`` false), one not refitted its ``screened_chi2_gain``.
    """
    final = d.final or d.base
    first = d.steps[0] if d.steps else None
    unfitted = {n: g for n, g in (first.screened.items() if first else ())
                if n not in {c.effect for c in d.candidates} and n not in d.failed}
    return {
        "verdict": d.verdict,
        "explains_log": d.explains,
        "effect": d.effect,
        "effects": [{"effect": e, "params": to_public(e, final.effect_params)} for e in d.effects],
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
                 "aic": d.base_aic, "bic": d.base_bic, "cv_neg2_log_likelihood": d.base_cv_m2ll},
        "final": {"effects": list(d.effects), "ei_nm2": final.ei, "ea_n": final.ea, "chi2": final.chi2,
                  "dof": final.dof, "p_value": final.p_value, "neg2_log_likelihood": final.neg2_log_likelihood,
                  "bic": _bic(final)[1], "converged": final.converged},
        "candidates": {**{c.effect: _candidate_json(c, d.base_cv_m2ll) for c in d.candidates},
                       **{name: {"error": err, "converged": False, "significant": False} for name, err in d.failed.items()},
                       **{name: {"screened_chi2_gain": g, "fitted": False, "converged": False, "significant": False}
                          for name, g in unfitted.items()}},
        "sweeps": [{"sweep": b.label, "test": b.test, "rows": b.rows, "chi2": b.chi2, "n": b.n,
                    "p_value": b.p_value, "trend_with_pressure": b.trend} for b in d.breakdown],
        "reason": d.reason,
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
    """A markdown report of the discovery, with the figures' file names (``step_figures``: per step
    number, the residual plot before/after it)."""
    tb, ta, fb, fa = d.tip_before, d.tip_after, d.force_before, d.force_after
    final = d.final or d.base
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
            "", "## Why", ""]
    out += [f"- {line}" for line in d.reason.splitlines()]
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
