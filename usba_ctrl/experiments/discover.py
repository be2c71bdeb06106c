"""The discrepancy workflow: where model and measurements disagree, which effects are missing, and
whether what remains is noise (docs/identification.md#the-discrepancy-workflow).

1. Fit the base model (EI, EA) to the whole log (:func:`usba_ctrl.experiments.identify.fit`), with the
   effective variance of each residual: sensor noise plus the gauge's ±0.25 kPa carried through
   the model. A correct model then leaves χ² ≈ its degrees of freedom.
2. Outliers: under the final model of a selection, cells whose normalized residual is beyond
   :data:`usba_ctrl.experiments.misfit.OUTLIER_Z` robust σ of the median (σ from the MAD, never
   below 1) are flagged (:func:`usba_ctrl.experiments.misfit.find_outliers`); their rows are left
   out and the selection rerun while the flagged set changes. Where the selection undid effects
   whose fits did not settle, the rows are judged under its last model before the undoing. Rows
   left out that the model selected without them explains are put back, and that selection
   refitted with them.
3. Forward selection. At each step every remaining effect of the registry is screened by the χ²
   it would remove to first order (:func:`usba_ctrl.experiments.identify.linearised_gains`); the best
   few are refitted with everything already named (EI, EA and every named effect free). The best
   refit that is clearly significant against the current model — ΔBIC ≥ :data:`MIN_DELTA_BIC`,
   likelihood-ratio p < :data:`MAX_P`, a better held-out score (leave-one-sweep-out, linearised) —
   and converged is added. Repeat until none passes.
4. Backward check: an effect no longer clearly significant given the others is removed (refit).
5. Verdict: χ² of the final model against its degrees of freedom, overall and per sweep. Beyond
   the noise (p < :data:`usba_ctrl.experiments.misfit.UNEXPLAINED_P`) the verdict is
   ``unexplained``, with where the misfit sits (:mod:`usba_ctrl.experiments.misfit`); else
   ``named`` (effects were added) or ``none``.

Every error figure comes with its rows: the mean over ``*_rows`` rows, ``*_left_out`` measured
rows left out because the model could not compute them (:class:`usba_ctrl.experiments.predict.ErrorFigure`).
:mod:`usba_ctrl.experiments.discover_report` renders a :class:`Discovery` as text, JSON and markdown.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
from scipy import stats

from ..errors import UsageError
from ..model.actuator import Actuator
from ..model.effects import ALL_NAMES, get_any, is_measurement, to_public
from .identify import FitResult, evaluate, fit, gauge_reach, linearised_gains
from .logs import ExperimentLog
from .misfit import (
    COLUMN,
    UNEXPLAINED_P,
    Outlier,
    SweepBreakdown,
    breakdown,
    chi2_part,
    find_outliers,
    misfit_blocks,
    misfit_summary,
    pressure_direction,
    structure_tests,
    where_text,
)
from .noise import Sigmas
from .noise_estimate import NoiseEstimate, difference_scale, estimate_noise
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
MAX_OUTLIER_PASSES = 3
INDISTINGUISHABLE: tuple[tuple[str, str], ...] = (("gauge_offset", "pressure_threshold"),)
"""Pairs of a measurement and a physical effect that can be the same function on a log (a gauge
reading high by ``dp`` and a threshold ``P0 = −dp``)."""


@dataclass(frozen=True)
class Candidate:
    """One effect's refit against a reference model and its evidence.

    ``fit`` has EI, EA, every effect already named and this one free; ``delta_*`` are against the
    reference (the model before the step; for the backward check, the model without this effect);
    ``tip``/``force`` the refit's errors with their rows; ``screen`` the first-order χ² gain that
    selected it for a refit; ``same_rows`` whether both fits kept the same rows (else the evidence
    is on the rows both kept) and ``reference_converged`` whether the reference fit converged.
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
    same_rows: bool = True
    reference_converged: bool = True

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
class Discovery:
    """The outcome of :func:`discover`.

    ``verdict`` is ``"none"``, ``"named"`` or ``"unexplained"``; ``effects`` the named effects in the
    order they were added (:attr:`effect` the first). ``base`` is the base model's fit (EI, EA) and
    ``final`` the augmented model's (outliers left out); ``augmented`` its actuator, written even
    when it does not explain the log (:attr:`explains` false). ``steps`` are every step of the
    selection (the first one's candidates are those against the base model); ``named`` the evidence
    for each named effect in the final model; ``breakdown``/``final_breakdown`` the base and final
    model per sweep; ``misfit`` where the final model's misfit sits
    (:func:`usba_ctrl.experiments.misfit.misfit_summary`). ``tip_before`` … ``force_after`` are the
    errors of the base and the final model with their rows, outliers left out; ``notes`` say how
    the outlier passes ended; ``indistinguishable`` the named effects that an effect of the other
    kind explains as well (:data:`INDISTINGUISHABLE`: ``effects``, ``delta_neg2_log_likelihood``);
    ``dispersion`` what the evidence's χ² differences were divided by (:func:`_dispersion`).
    ``noise`` is the noise estimated from the log and ``sigmas`` the noise
    model every fit used (:meth:`usba_ctrl.experiments.noise_estimate.NoiseEstimate.sigmas`: the
    estimates, the declared values where the log is too small).
    """

    verdict: str
    effects: tuple[str, ...]
    base: FitResult
    base_bic: float
    base_aic: float
    base_cv_m2ll: float | None
    final: FitResult
    augmented: Actuator
    steps: tuple[Step, ...]
    named: tuple[Candidate, ...]
    outliers: tuple[Outlier, ...]
    breakdown: tuple[SweepBreakdown, ...]
    final_breakdown: tuple[SweepBreakdown, ...]
    misfit: dict[str, object]
    predictions_before: tuple[RowPrediction, ...]
    predictions_after: tuple[RowPrediction, ...]
    tip_before: ErrorFigure
    tip_after: ErrorFigure
    force_before: ErrorFigure
    force_after: ErrorFigure
    notes: tuple[str, ...]
    elapsed: float
    noise: NoiseEstimate
    sigmas: Sigmas
    indistinguishable: tuple[dict[str, object], ...] = ()
    dispersion: float = 1.0

    @property
    def physics(self) -> tuple[str, ...]:
        """The named physical effects (written to ``[effects]``)."""
        return tuple(e for e in self.effects if not is_measurement(e))

    @property
    def measurement(self) -> tuple[str, ...]:
        """The named effects of the measurement chain (written to ``[calibration]``)."""
        return tuple(e for e in self.effects if is_measurement(e))

    @property
    def effect(self) -> str:
        """The first named effect, or ``"none"``."""
        return self.effects[0] if self.effects else "none"

    @property
    def explains(self) -> bool:
        """Whether the augmented model explains the log within the noise."""
        return self.verdict != "unexplained"

    @property
    def chosen(self) -> Candidate | None:
        """The first named effect's evidence in the final model (``named``: the final fit against the
        same model without it), or ``None``."""
        first = self.steps[0].candidates if self.steps else ()
        return next((c for c in self.named if c.effect == self.effect),
                    next((c for c in first if c.effect == self.effect), None))

    def params_public(self, effect: str) -> dict[str, float]:
        """A named effect's parameters in the final model, public keys."""
        return to_public(effect, self.final.effect_params)


# ---------------------------------------------------------------- evidence


def aic_bic(result: FitResult) -> tuple[float, float]:
    """The Akaike and the Bayesian information criteria of a fit, from its −2 log L and its parameters."""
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
    """RMS tip shift [m] the fitted effect causes on the free rows with a measured tip (a measurement
    effect moves no tip: ``nan``)."""
    if is_measurement(effect):
        return math.nan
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


def _on_rows(result: FitResult, rows: set[int]) -> tuple[float, int]:
    """−2 log L and the number of residuals of ``result`` on its fitted rows in ``rows``."""
    r = result.whitened
    m2ll, n, at = 0.0, 0, 0
    for row, (_, k, ld) in zip(result.row_ids, result.blocks):
        if row in rows:
            seg = r[at:at + k]
            m2ll += float(seg @ seg) + ld
            n += k
        at += k
    return m2ll, n


def _evidence(effect: str, with_it: FitResult, without: FitResult, cv_enabled: bool,
              screen: float | None = None, dispersion: float = 1.0) -> Candidate:
    """The evidence for ``effect``: the model ``with_it`` against the same model ``without`` it, on the
    rows both fitted (a row one of them could not solve is left out of both). With ``dispersion``
    ``ĉ > 1`` (the noise larger than the fits' noise model says) the likelihood ratio and ΔBIC are
    quasi-likelihood ones, Δ(−2 log L)/ĉ."""
    k = len(with_it.names) - len(without.names)
    same = set(with_it.row_ids) == set(without.row_ids)
    if same:
        aic, bic = aic_bic(with_it)
        dm = without.neg2_log_likelihood - with_it.neg2_log_likelihood
        dbic = aic_bic(without)[1] - bic
    else:
        common = set(with_it.row_ids) & set(without.row_ids)
        (m_with, n), (m_without, _) = _on_rows(with_it, common), _on_rows(without, common)
        dm = m_without - m_with
        aic = m_with + 2 * len(with_it.names)
        bic = m_with + len(with_it.names) * math.log(max(n, 1))
        dbic = dm - k * math.log(max(n, 1))
    if dispersion > 1.0:
        dbic -= dm - dm / dispersion
        dm /= dispersion
    return Candidate(
        effect=effect, fit=with_it, delta_m2ll=dm, lrt_p=float(stats.chi2.sf(max(dm, 0.0), k)),
        aic=aic, bic=bic, delta_bic=dbic, cv_m2ll=_cv(with_it, cv_enabled),
        tip=tip_error_figure(with_it.predictions), force=force_error_figure(with_it.predictions),
        tip_shift=math.nan, sweeps_chi2=_sweep_chi2(with_it), screen=screen, same_rows=same,
        reference_converged=without.converged)


# ---------------------------------------------------------------- rows left out


def without_rows(log: ExperimentLog, rows: Sequence[int]) -> ExperimentLog:
    """``log`` with the measurements of ``rows`` (indices) blanked: they still shape the loading path."""
    if not rows:
        return log
    drop = set(rows)
    blank = dict.fromkeys(COLUMN, None)
    return ExperimentLog(log.path, tuple(replace(r, **blank) if r.index in drop else r for r in log.rows))


# ---------------------------------------------------------------- selection


def _start(result: FitResult, effects: Sequence[str]) -> dict[str, float]:
    keep = {"ei", "ea"} | {p.symbol for e in effects for p in get_any(e).params}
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


class _Current(NamedTuple):
    """The selection's current model: its fit, its named effects and its held-out score."""

    fit: FitResult
    effects: tuple[str, ...]
    cv: float | None


class _Selection(NamedTuple):
    """What :meth:`_Selector.run` returns: the final fit, its effects, every step, and the evidence
    for each named effect in the final model (against the same model without it)."""

    final: FitResult
    effects: tuple[str, ...]
    steps: list[Step]
    named: tuple[Candidate, ...]
    provisional: FitResult | None = None  # the forward selection's last model where it was undone unconverged


class _Selector:
    """Forward selection and the backward check on one (outlier-free) log; refits are cached by effect set."""

    def __init__(self, act: Actuator, log: ExperimentLog, base: FitResult, pool: Sequence[str], sigmas: Sigmas,
                 cv: bool, say: Callable[[str], None], jobs: int = 1, dispersion: float = 1.0):
        self.act, self.log, self.base, self.pool, self.sigmas, self.cv, self.say = act, log, base, pool, sigmas, cv, say
        self.jobs, self.dispersion = jobs, dispersion
        self.fits: dict[frozenset, FitResult] = {frozenset(): base}
        self.quick: dict[frozenset, FitResult] = {}
        self.errors: dict[tuple[frozenset, bool], Exception] = {}
    def _fit_args(self, effects: tuple[str, ...], start_from: FitResult, quick: bool,
                  start: dict[str, float] | None = None) -> tuple:
        extra = dict(max_nfev=QUICK_NFEV, max_outer=1) if quick else dict(max_nfev=CANDIDATE_NFEV)
        return self.act, self.log, effects, self.sigmas, {**_start(start_from, effects), **(start or {})}, extra

    def refit(self, effects: tuple[str, ...], start_from: FitResult, quick: bool = False,
              start: dict[str, float] | None = None) -> FitResult:
        """The fit of ``effects`` (cached by effect set), from ``start_from``'s values overridden by ``start``."""
        key = (frozenset(effects), quick)
        cache = self.fits if not quick else self.quick
        if frozenset(effects) in self.fits:
            return self.fits[frozenset(effects)]
        if key in self.errors:
            raise self.errors.pop(key)
        if key[0] not in cache:
            cache[key[0]] = _fit_job(self._fit_args(effects, start_from, quick, start), raise_errors=True)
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
        return _evidence(c.effect, more, current, self.cv, c.screen, self.dispersion)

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
            scored.append(replace(_evidence(name, res, current, self.cv, screened[name], self.dispersion), short_fit=quick))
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
            done = self._finish(_evidence(lead.effect, full, current, self.cv, lead.screen, self.dispersion), effects, current,
                               cur_cv)
            scored = sorted((done if c.effect == lead.effect else c for c in scored), key=lambda c: -c.delta_bic)
        return scored

    def run(self) -> _Selection:
        """The forward selection, then the undoing of unconverged additions, then the backward check."""
        current, steps = self._forward()
        last = current.fit
        current, undone = self._undo_unconverged(current, steps)
        return self._checked(current, steps + undone)._replace(provisional=last if undone else None)

    def refit_selection(self, effects: tuple[str, ...], start_from: FitResult) -> _Selection | None:
        """A selection made on another log refitted on this one (same effects, from ``start_from``),
        then the backward check; ``None`` if the refit raises or does not converge."""
        try:
            fitted = self.refit(effects, start_from)
        except Exception:
            return None
        if not fitted.converged:
            return None
        return self._checked(_Current(fitted, effects, _cv(fitted, self.cv)), [])

    def _checked(self, current: _Current, steps: list[Step]) -> _Selection:
        """The backward check of ``current`` and the evidence for each effect it keeps."""
        current, removed = self._backward(current)
        named = tuple(_evidence(e, current.fit, self.fits[key], self.cv, dispersion=self.dispersion) for e in current.effects
                      if (key := frozenset(x for x in current.effects if x != e)) in self.fits)
        return _Selection(current.fit, current.effects, steps + removed, named)

    def _forward(self) -> tuple[_Current, list[Step]]:
        """Add the best clearly significant effect while one passes; the last step adds none."""
        current = _Current(self.base, (), _cv(self.base, self.cv))
        remaining = list(self.pool)
        steps: list[Step] = []
        while remaining:
            step = self._forward_step(current, remaining)
            steps.append(step)
            if step.effect is None:
                break
            current = _Current(step.after, step.effects, step.cv_after)
            remaining.remove(step.effect)
        return current, steps

    def _screen(self, current: _Current, remaining: list[str]) -> tuple[dict[str, float], list[list[str]]]:
        """The first-order χ² gain of each remaining candidate and the batches to refit, best first."""
        effects = current.effects
        self.say(f"discover: screening {', '.join(remaining)}" + (f" given {', '.join(effects)}" if effects else ""))
        try:
            screened = linearised_gains(self.act, self.log, effects, remaining, current.fit.values, sigmas=self.sigmas)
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
        return screened, [b for b in batches if b]

    def _forward_step(self, current: _Current, remaining: list[str]) -> Step:
        """Screen the remaining candidates, refit them batch by batch until one passes, and add the best."""
        effects, cur_fit, cur_cv = current.effects, current.fit, current.cv
        screened, batches = self._screen(current, remaining)
        scored: list[Candidate] = []
        failed: dict[str, str] = {}
        passing: list[Candidate] = []
        for batch in batches:
            scored += self._fit_batch(batch, effects, cur_fit, cur_cv, screened, failed)
            # while effects are still missing the model misfits and its weights cannot settle: such a
            # step is provisional, and the selection must end on a converged fit (see _undo_unconverged)
            passing = sorted((c for c in scored if self._passes(c, cur_cv)), key=lambda c: -c.delta_bic)
            if passing:
                break
        scored.sort(key=lambda c: -c.delta_bic)
        if not passing:
            return Step(action="add", effect=None, effects=effects, before=cur_fit, after=cur_fit,
                        cv_before=cur_cv, cv_after=cur_cv, screened=screened, candidates=tuple(scored),
                        failed=failed, evidence=scored[0] if scored else None)
        best = passing[0]
        best = replace(best, tip_shift=_tip_shift(best.fit.actuator, best.effect, self.log, best.fit.predictions))
        scored = [best if c.effect == best.effect else c for c in scored]
        self.say(f"discover: added {best.effect} (ΔBIC {best.delta_bic:.4g}); tip error "
                 f"{best.tip.value * 1e3:.3g} mm" + ("" if best.converged else " (provisional: not converged)"))
        return Step(action="add", effect=best.effect, effects=effects + (best.effect,), before=cur_fit,
                    after=best.fit, cv_before=cur_cv, cv_after=best.cv_m2ll, screened=screened,
                    candidates=tuple(scored), failed=failed, evidence=best)

    def _undo_unconverged(self, current: _Current, steps: list[Step]) -> tuple[_Current, list[Step]]:
        """An effect is named only from a converged fit: undo additions from the end until the model converges."""
        undone: list[Step] = []
        while current.effects and not current.fit.converged:
            effects = current.effects
            last = next(s for s in reversed(steps) if s.action == "add" and s.effect == effects[-1])
            why = last.evidence.unconverged_reason if last.evidence else "not converged"
            undone.append(Step(action="remove", effect=effects[-1], effects=effects[:-1], before=current.fit,
                               after=last.before, cv_before=current.cv, cv_after=last.cv_before, screened={},
                               candidates=(), failed={}, evidence=last.evidence,
                               note=f"the selection ended on a fit that did not converge ({why}): "
                                    "an effect is named only from a converged fit"))
            self.say(f"discover: removed {effects[-1]} (the model with it did not converge)")
            current = _Current(last.before, effects[:-1], last.cv_before)
        return current, undone

    def _backward(self, current: _Current) -> tuple[_Current, list[Step]]:
        """Remove, one at a time, the weakest named effect that is no longer clearly significant given the others."""
        removed: list[Step] = []
        while len(current.effects) >= 2:
            weakest: Candidate | None = None
            for name in current.effects:
                others = tuple(e for e in current.effects if e != name)
                self.say(f"discover: backward check of {name} given {', '.join(others)}")
                try:
                    without = self.refit(others, current.fit)
                except Exception:
                    continue
                ev = _evidence(name, current.fit, without, self.cv, dispersion=self.dispersion)
                if not without.converged:
                    self.say(f"discover: the fit without {name} did not converge; it cannot decide its removal")
                    continue
                if not ev.significant(_cv(without, self.cv)) and (weakest is None or ev.delta_bic < weakest.delta_bic):
                    weakest = ev
            if weakest is None:
                break
            others = tuple(e for e in current.effects if e != weakest.effect)
            without = self.fits[frozenset(others)]
            without_cv = _cv(without, self.cv)
            removed.append(Step(action="remove", effect=weakest.effect, effects=others, before=current.fit,
                                after=without, cv_before=current.cv, cv_after=without_cv, screened={},
                                candidates=(), failed={}, evidence=weakest))
            self.say(f"discover: removed {weakest.effect} (no longer significant: ΔBIC {weakest.delta_bic:.4g})")
            current = _Current(without, others, without_cv)
        return current, removed


def _against_the_way_up(act: Actuator, log: ExperimentLog, final: FitResult, effects: tuple[str, ...],
                        sigmas: Sigmas, misfit: dict[str, object], say: Callable[[str], None]) -> dict[str, object]:
    """Where a log has rows of falling pressure: the final model refitted to the rising rows alone
    (the loading path the model describes, docs/model.md) and scored on every row, so that a way
    down that disagrees with the way up is placed on the falling rows (``misfit["way_up_reference"]``)."""
    way = pressure_direction(log)
    measured = {r.row for r in final.residuals}
    falling = [i for i in measured if way[i] == "falling"]
    if not falling or len(falling) == len(measured):
        return misfit
    say("discover: refitting the final model to the rows of rising pressure, to place the misfit")
    try:
        up = fit(act, without_rows(log, falling), effects, sigmas=sigmas, start=_start(final, effects),
                 max_nfev=CANDIDATE_NFEV)
        scored = evaluate(up.actuator, log, sigmas, up.calibration)
    except Exception as exc:  # the placement is extra evidence; without it the summary stands
        return {**misfit, "way_up_reference": {"error": " ".join(str(exc).split())}}
    if not scored.residuals:
        return misfit
    parts = {w: chi2_part([r for r in scored.residuals if way[r.row] == w]) for w in ("rising", "falling")}
    on = [w for w, v in parts.items() if v["p_value"] < UNEXPLAINED_P]
    ref = {**parts, "misfit_on": on[0] if len(on) == 1 else "both" if on else "neither"}
    out = {**misfit, "way_up_reference": ref}
    out["where"] = where_text(out)
    return out


def _dispersion(base: FitResult, log: ExperimentLog) -> float:
    """The base model's second differences' scale ``λ²`` (pooled over the sensor classes by their
    terms), at least 1: where the noise is larger than the noise model says, what the fits' χ²
    differences are divided by (quasi-likelihood)."""
    scale = difference_scale(base, log)
    n = sum(v[1] for v in scale.values() if math.isfinite(v[0]))
    if n < 1:
        return 1.0
    return max(1.0, sum(v[0] * v[1] for v in scale.values() if math.isfinite(v[0])) / n)


def _twin_start(other: str, final: FitResult) -> dict[str, float]:
    """The start of ``other`` where it stands for its :data:`INDISTINGUISHABLE` twin in ``final``: the
    same function of the logged pressure (``P0 = −dp``), so that the swapped fit starts at the fit."""
    v = final.values
    if other == "pressure_threshold" and "gauge_dp" in v:
        return {"p0": max(-v["gauge_dp"], 0.0)}
    if other == "gauge_offset" and "p0" in v:
        return {"gauge_dp": -v["p0"]}
    return {}


def _indistinguishable(selector: _Selector, final: FitResult, effects: tuple[str, ...], pool: Sequence[str],
                       say: Callable[[str], None]) -> tuple[dict[str, object], ...]:
    """The named effects of :data:`INDISTINGUISHABLE` pairs whose partner, swapped in, fits as well
    (−2 log L within :data:`MIN_DELTA_BIC`)."""
    out = []
    for a, b in INDISTINGUISHABLE:
        for named, other in ((a, b), (b, a)):
            if named not in effects or other in effects or other not in pool:
                continue
            swapped = tuple(other if e == named else e for e in effects)
            say(f"discover: can {other} stand for {named}?")
            try:
                alt = selector.refit(swapped, final, start=_twin_start(other, final))
            except Exception:
                continue
            dm = alt.neg2_log_likelihood - final.neg2_log_likelihood
            if alt.converged and set(alt.row_ids) == set(final.row_ids) and dm < MIN_DELTA_BIC:
                out.append({"effects": [named, other], "delta_neg2_log_likelihood": dm,
                            "params": {other: to_public(other, alt.params_of(other))}})
    return tuple(out)


def _unreachable(final: FitResult, log: ExperimentLog, sigmas: Sigmas, residuals,
                 declared: Sigmas) -> dict[tuple[int, str], float]:
    """Per cell, how many sensor σ its measurement lies beyond every output the gauge's bound admits
    (the larger of the declared and the estimated σ: a flag by construction must not rest on a
    small estimate)."""
    try:
        reach = gauge_reach(final.actuator, log, sigmas, final.calibration)
    except Exception:  # the bound is extra evidence; without it the robust-z rule stands
        return {}
    out = {}
    for r in residuals:
        lo_hi = reach.get((r.row, r.kind))
        if lo_hi is not None:
            sigma = max(sigmas.of(r.kind), declared.of(r.kind))
            out[(r.row, r.kind)] = max(lo_hi[0] - r.measured, r.measured - lo_hi[1], 0.0) / sigma
    return out


# ---------------------------------------------------------------- the workflow


def discover(act: Actuator, log: ExperimentLog, *, sigmas: Sigmas = Sigmas(),
             candidates: Sequence[str] = ALL_NAMES, progress: Callable[[str], None] | None = None,
             cross_validation: bool = True, jobs: int = 1) -> Discovery:
    """Find which effects of the registry the base model is missing on ``log`` (or ``none``), and
    whether the augmented model then explains the log.

    Parameters
    ----------
    act : geometry (and the starting EI, EA); effects and a ``[calibration]`` already in ``act`` are kept fixed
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
        get_any(name)
    pool = [c for c in dict.fromkeys(candidates) if c not in act.effects and c not in act.calibration]
    say("discover: fitting the base model (EI, EA)")
    base_all = fit(act, log, (), sigmas=sigmas)
    noise = estimate_noise(base_all, log, sigmas)
    declared, sigmas = sigmas, noise.sigmas(sigmas)
    if sigmas != declared:
        say("discover: refitting the base model under the noise estimated from the log")
        base_all = fit(act, log, (), sigmas=sigmas, start=_start(base_all, ()))
    dispersion = _dispersion(base_all, log)
    if dispersion > 1.0:
        say(f"discover: the noise is {dispersion:.3g} times the noise model's variance; evidence is scaled by it")
    # outliers are judged under the selected model, never the base one: a missing effect can leave a few
    # rows far off (a weight sweep near its swing-over) that the effect then explains
    outliers: tuple[Outlier, ...] = ()
    seen: list[tuple[int, ...]] = []
    notes: list[str] = []
    for _ in range(MAX_OUTLIER_PASSES):
        key = tuple(o.row for o in outliers)
        seen.append(key)
        work = without_rows(log, key)
        if key:
            say(f"discover: {len(key)} outlier rows left out (lines {', '.join(str(o.line) for o in outliers)})")
            base = fit(act, work, (), sigmas=sigmas, start=_start(base_all, ()))
        else:
            base = base_all
        selector = _Selector(act, work, base, pool, sigmas, cross_validation, say, jobs, dispersion)
        final, effects, steps, named, provisional = selector.run()
        scored = evaluate(final.actuator, log, sigmas, final.calibration)
        unreachable = _unreachable(final, log, sigmas, scored.residuals, declared)
        if provisional is None:
            again = find_outliers(scored.residuals, log, unreachable) if scored.residuals else outliers
        else:
            # effects undone because their fits did not settle (gross errors keep effective-variance weights
            # from settling) still describe the log better than the model without them: judge the rows there
            judged = evaluate(provisional.actuator, log, sigmas, provisional.calibration)
            far = _unreachable(provisional, log, sigmas, judged.residuals, declared)
            again = find_outliers(judged.residuals, log, far) if judged.residuals else outliers
        if tuple(o.row for o in again) == key:
            outliers = again
            break
        kept = {o.row for o in again}
        if kept < set(key):
            # rows left out that the model selected without them explains are no outliers (judged as
            # deletion residuals): they rejoin the log, and that selection is refitted with them
            back = [o.line for o in outliers if o.row not in kept]
            work_back = without_rows(log, tuple(o.row for o in again))
            base_back = fit(act, work_back, (), sigmas=sigmas, start=_start(base, ())) if kept else base_all
            selector_back = _Selector(act, work_back, base_back, pool, sigmas, cross_validation, say, jobs, dispersion)
            say(f"discover: lines {', '.join(map(str, back))} are explained by the model selected without them; "
                "refitting it with them")
            refitted = selector_back.refit_selection(effects, final)
            if refitted is not None:
                scored_back = evaluate(refitted.final.actuator, log, sigmas, refitted.final.calibration)
                unreachable_back = _unreachable(refitted.final, log, sigmas, scored_back.residuals, declared)
                now = find_outliers(scored_back.residuals, log, unreachable_back) if scored_back.residuals else again
                if {o.row for o in now} == kept:  # the refitted model flags what the selection did: settled
                    notes.append(f"lines {', '.join(map(str, back))}, outliers under an earlier selection, are explained "
                                 "by the model selected without them: they were put back and that model refitted with them")
                    selector, work, base, outliers = selector_back, work_back, base_back, now
                    final, effects, named = refitted.final, refitted.effects, refitted.named
                    steps = steps + refitted.steps
                    scored, unreachable = scored_back, unreachable_back
                    break
        if tuple(o.row for o in again) in seen:
            notes.append("the outlier set alternates between selections; the last selection is kept")
            break
        outliers = again
    else:
        notes.append(f"the outlier set still changed after {MAX_OUTLIER_PASSES} selections; the last is kept")
    twins = _indistinguishable(selector, final, effects, pool, say)
    parts = breakdown(base, work)
    final_parts = breakdown(final, work)
    misfit = misfit_summary(final, work, difference_scale(final, work))
    structure = structure_tests(final, work)
    blocks = misfit_blocks(scored.residuals, log, unreachable) if scored.residuals else []
    size = bool(misfit["beyond_noise"])
    misfit = {**misfit, "size_beyond_noise": size, "structure": structure, "blocks": blocks,
              "beyond_noise": size or structure["beyond_noise"] or bool(blocks)}
    misfit["where"] = where_text(misfit)
    verdict = "unexplained" if misfit["beyond_noise"] else "named" if effects else "none"
    if verdict == "unexplained":
        misfit = _against_the_way_up(act, work, final, effects, sigmas, misfit, say)
    before, after = base.predictions, final.predictions
    base_aic, base_bic = aic_bic(base)
    return Discovery(
        verdict=verdict, effects=effects, base=base, base_bic=base_bic, base_aic=base_aic,
        base_cv_m2ll=_cv(base, cross_validation), final=final, augmented=final.actuator, steps=tuple(steps),
        named=named, outliers=outliers, breakdown=parts, final_breakdown=final_parts, misfit=misfit,
        predictions_before=tuple(before), predictions_after=tuple(after),
        tip_before=tip_error_figure(before), tip_after=tip_error_figure(after),
        force_before=force_error_figure(before), force_after=force_error_figure(after),
        notes=tuple(notes), elapsed=time.perf_counter() - t0, noise=noise, sigmas=sigmas, indistinguishable=twins,
        dispersion=dispersion,
    )
