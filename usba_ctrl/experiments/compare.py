"""The proposed model against the paper's baselines, CBT and PCC (paper §6.2–6.3, Figs. 13 and 18).

Three models are compared on one experiment log (docs/cli.md ``compare``):

- ``proposed``: the rod model of :mod:`usba_ctrl.solvers.solve` (the paper's model), each sweep followed
  row by row (docs/solvers.md), with the physics the base model lacks on this log: the actuator's
  effects if it has any, otherwise the effect the discrepancy workflow
  (:func:`usba_ctrl.experiments.discover.discover`) names on the log, if any, at the value it fits;
- ``pcc`` and ``cbt``: :func:`usba_ctrl.experiments.baselines.pcc` and
  :func:`usba_ctrl.experiments.baselines.cbt`, one call per row (each follows its own loading path
  from the unloaded state).

Fairness: every model identifies its own ``EI`` and ``EA`` from the log's zero-load sweep
(:meth:`usba_ctrl.experiments.logs.ExperimentLog.identification_rows`) by the same procedure,
:func:`fit_model_stiffness`: weighted nonlinear least squares (``scipy.optimize.least_squares``,
trust-region reflective, in ``log EI``, ``log EA`` from ``EI = 0.08 N·m²``, ``EA = 300 N``) of the
model's tip x, tip y, deformed length and tip angle against the measured tip x, y, length and
bend angle, with ``σ = 1 mm, 1 mm, 1 mm, 0.5°``. The model runs at the logged pressures. With no
load the proposed model and PCC are the same exact arc, so they identify the same stiffness
(unless an effect acts on the zero-load sweep). An effect's own parameters stay at the values
discovery fitted; only EI and EA are identified again. Those values are fitted on the whole
log, the data every model is scored on (in-sample); discovery names an effect only on clear
evidence, held-out sweeps included (:mod:`usba_ctrl.experiments.discover`), and ``discover_effects=False``
(``--no-discover``) compares the paper's model exactly as CBT and PCC are compared.

Error measures (those of :mod:`usba_ctrl.experiments.predict`, docs/cli.md), per sweep and over the log:

- tip error: mean distance between measured and model tip over the ``free`` rows with a measured
  tip;
- force error: mean ``|model − measured|`` contact force over the ``contact`` rows with a measured
  force; a model whose tip does not reach the plane at such a row counts a force of 0 (the counts
  are reported: ``no_contact_rows``, ``failed_rows``);
- angle error: mean ``|model − measured|`` contact angle over the contact rows where the model is
  in contact and the angle was measured.

Each figure comes with the rows it is the mean over and the measured rows left out because the
model could not compute them (``tip_error_rows``, ``tip_error_left_out``, likewise ``force_error_*``
and ``angle_error_*``; :class:`usba_ctrl.experiments.predict.ErrorFigure`).

The tables, the markdown report, the figures (like the paper's Figs. 13 and 18) and the
recording are in :mod:`usba_ctrl.experiments.compare_report`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.optimize import least_squares

from ..errors import ConvergenceError, NoSolutionError, UsageError
from ..model.actuator import Actuator
from ..model.effects import to_public
from ..model.equilibrium import Condition, Equilibrium
from ..solvers.solve import solve_sweep
from .baselines import BaselineResult, cbt, pcc
from .logs import ExperimentLog, LogRow, Sweep, sweep_key
from .predict import (
    ErrorFigure,
    RowPrediction,
    angle_error_figure,
    force_error_figure,
    tip_error_figure,
)

if TYPE_CHECKING:
    from .discover import Discovery

__all__ = [
    "MODELS",
    "StiffnessFit",
    "SweepErrors",
    "ModelComparison",
    "ComparisonResult",
    "model_states",
    "fit_model_stiffness",
    "identify_model_stiffness",
    "compare_models",
    "sweep_labels",
]

MODELS: tuple[str, ...] = ("proposed", "pcc", "cbt")
"""The compared models, in the order they are reported."""

START_EI = 0.08  # N·m², the fit's starting point
START_EA = 300.0  # N
EI_BOUNDS = (1e-5, 10.0)  # N·m², bounds of the fit (a fit that ends on one says so)
EA_BOUNDS = (1.0, 1e6)  # N
SIGMA_POSITION = 1e-3  # m: tip x and y
SIGMA_LENGTH = 1e-3  # m
SIGMA_ANGLE = math.radians(0.5)  # rad
FAIL_RESIDUAL = 1e3  # normalised residual of each measurement of a row without a solution
_BOUND_RTOL = 1e-6  # relative distance to a bound that counts as "on the bound"

# measured attribute of LogRow → (model attribute, σ)
_FIT_COLUMNS: tuple[tuple[str, str, float], ...] = (
    ("tip_x", "tip_x", SIGMA_POSITION),
    ("tip_y", "tip_y", SIGMA_POSITION),
    ("length", "length", SIGMA_LENGTH),
    ("bend_angle", "tip_angle", SIGMA_ANGLE),
)

State = Equilibrium | BaselineResult


# --------------------------------------------------------------------------------------------
# running a model
# --------------------------------------------------------------------------------------------


def _check_model(model: str) -> None:
    if model not in MODELS:
        raise UsageError(f"unknown model {model!r} (choose from {', '.join(MODELS)})")


def model_states(model: str, act: Actuator, conds: Sequence[Condition]) -> list[State | Exception]:
    """Run ``model`` along one sweep: one state per condition, or the exception of a row without one.

    ``proposed`` follows the sweep row by row (:func:`usba_ctrl.solvers.solve.solve_sweep`); its
    :class:`NoSolutionError` on a contact row means the tip does not reach the plane. The
    baselines are called per row (each follows its own loading path) and return the free state,
    with ``force = None``, where the tip does not reach the plane; an exception from them is a
    failure.
    """
    _check_model(model)
    if model == "proposed":
        return solve_sweep(act, list(conds), method="rod")
    fn = pcc if model == "pcc" else cbt
    out: list[State | Exception] = []
    for cond in conds:
        try:
            out.append(fn(act, cond))
        except (NoSolutionError, ConvergenceError, ValueError) as exc:  # ValueError: a load that
            out.append(exc)  # compresses the bar to zero length (the conditions come from a valid log)
    return out


def _not_reached(model: str, row: LogRow, res: State | Exception) -> bool:
    """Whether ``res`` at a contact row means "the tip does not reach the plane" (not a failure)."""
    if row.test != "contact":
        return False
    if isinstance(res, Exception):
        return model == "proposed" and isinstance(res, NoSolutionError)
    return res.force is None


def _group(rows: Sequence[LogRow]) -> list[list[LogRow]]:
    """Rows grouped into sweeps (docs/log-format.md), each in the given order."""
    groups: dict[tuple, list[LogRow]] = {}
    for r in rows:
        groups.setdefault(sweep_key(r), []).append(r)
    return list(groups.values())


# --------------------------------------------------------------------------------------------
# identification
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class StiffnessFit:
    """One model's stiffness identified from zero-load rows (SI).

    Attributes
    ----------
    model : the model's name
    ei, ea : the stiffness [N·m²], [N]
    identified : which of ``"ei"``, ``"ea"`` were fitted (the others were given)
    rows : rows used; residuals : measurements used (normalised residuals)
    chi2 : sum of squared normalised residuals at the solution
    rms_tip : root-mean-square tip distance on the rows with a measured tip [m]
    failed_rows : rows without a solution at the solution
    at_bound : parameters that ended on a bound of the search (``"ei"``, ``"ea"``): the model
        cannot fit these rows with a finite value there
    success, message, nfev : from ``scipy.optimize.least_squares``
    """

    model: str
    ei: float
    ea: float
    identified: tuple[str, ...]
    rows: int
    residuals: int
    chi2: float
    rms_tip: float
    failed_rows: int
    at_bound: tuple[str, ...]
    success: bool
    message: str
    nfev: int

    def public(self) -> dict[str, Any]:
        """JSON-ready, in the CLI's units."""
        return {
            "identified": [f"{p}_{'nm2' if p == 'ei' else 'n'}" for p in self.identified],
            "rows": self.rows,
            "residuals": self.residuals,
            "chi2": self.chi2,
            "rms_tip_mm": self.rms_tip * 1e3,
            "failed_rows": self.failed_rows,
            "at_bound": [f"{p}_{'nm2' if p == 'ei' else 'n'}" for p in self.at_bound],
            "success": self.success,
        }


def _residual_vector(model: str, act: Actuator, groups: list[list[LogRow]]) -> tuple[np.ndarray, int, float]:
    """Normalised residuals, number of rows without a solution, rms tip distance [m]."""
    res: list[float] = []
    failed = 0
    tips: list[float] = []
    for rows in groups:
        states = model_states(model, act, [r.condition() for r in rows])
        for row, st in zip(rows, states):
            present = [(m, getattr(row, a), s) for a, m, s in _FIT_COLUMNS if getattr(row, a) is not None]
            if isinstance(st, Exception):
                failed += 1
                res.extend([FAIL_RESIDUAL] * len(present))
                continue
            res.extend((getattr(st, m) - v) / s for m, v, s in present)
            if row.has_tip:
                tips.append(math.hypot(st.tip_x - row.tip_x, st.tip_y - row.tip_y))
    rms = math.sqrt(float(np.mean(np.square(tips)))) if tips else math.nan
    return np.asarray(res, dtype=float), failed, rms


def _check_identifiable(rows: Sequence[LogRow], fix_ei: float | None, fix_ea: float | None) -> tuple[str, ...]:
    """The stiffnesses to identify; a :class:`UsageError` if ``rows`` cannot identify them."""
    n_meas = sum(getattr(r, a) is not None for r in rows for a, _, _ in _FIT_COLUMNS)
    free = tuple(p for p, fixed in (("ei", fix_ei), ("ea", fix_ea)) if fixed is None)
    if free and n_meas == 0:
        raise UsageError(
            "the log has no zero-load sweep in a horizontal plane with measured tips, lengths or "
            "bend angles to identify EI and EA from (give --ei-nm2 and --ea-n to compare at a fixed stiffness)"
        )
    if free and n_meas < len(free):
        raise UsageError(f"{n_meas} measurement(s) cannot identify {len(free)} parameters")
    return free


def fit_model_stiffness(
    model: str,
    act: Actuator,
    rows: Sequence[LogRow],
    *,
    fix_ei: float | None = None,
    fix_ea: float | None = None,
) -> StiffnessFit:
    """Identify ``model``'s ``EI`` and ``EA`` from ``rows`` (the procedure of the module docstring).

    Parameters
    ----------
    model : ``"proposed"``, ``"pcc"`` or ``"cbt"``
    act : the actuator (geometry; its own ``ei``/``ea`` are not used unless fixed)
    rows : log rows, normally the zero-load horizontal sweep (``identification_rows()``); each
        contributes its measured tip x, tip y, length and bend angle (empty cells are skipped);
        rows are run sweep by sweep in the given order
    fix_ei, fix_ea : a value to hold fixed instead of identifying it [N·m²], [N]

    Raises
    ------
    UsageError
        If something is to be identified and the rows hold no measurement.
    """
    _check_model(model)
    groups = _group(rows)
    free = _check_identifiable(rows, fix_ei, fix_ea)
    start = {"ei": START_EI, "ea": START_EA}
    bounds = {"ei": EI_BOUNDS, "ea": EA_BOUNDS}

    def actuator_at(z: np.ndarray) -> Actuator:
        values = {"ei": fix_ei, "ea": fix_ea}
        for p, zi in zip(free, z):
            values[p] = math.exp(float(zi))
        return replace(act, ei=values["ei"], ea=values["ea"])

    def fun(z: np.ndarray) -> np.ndarray:
        return _residual_vector(model, actuator_at(z), groups)[0]

    at_bound: tuple[str, ...] = ()
    if free:
        z0 = np.log([start[p] for p in free])
        lo = np.log([bounds[p][0] for p in free])
        hi = np.log([bounds[p][1] for p in free])
        sol = least_squares(fun, z0, bounds=(lo, hi), method="trf", x_scale=1.0, diff_step=1e-7,
                            xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=400)
        z, success, message, nfev = sol.x, bool(sol.success), str(sol.message), int(sol.nfev)
        at_bound = tuple(p for p, zi, a, b in zip(free, z, lo, hi) if min(zi - a, b - zi) < _BOUND_RTOL * max(1.0, abs(zi)))
    else:
        z, success, message, nfev = np.zeros(0), True, "nothing to identify: EI and EA given", 0
    fitted = actuator_at(z)
    r, failed, rms = _residual_vector(model, fitted, groups)
    return StiffnessFit(model, fitted.ei, fitted.ea, free, len(rows), int(r.size), float(r @ r), rms,
                        failed, at_bound, success, message, nfev)


def identify_model_stiffness(model: str, act: Actuator, rows: Sequence[LogRow]) -> tuple[float, float]:
    """``(EI, EA)`` [N·m², N] that ``model`` identifies from ``rows`` (see :func:`fit_model_stiffness`)."""
    fit = fit_model_stiffness(model, act, rows)
    return fit.ei, fit.ea


# --------------------------------------------------------------------------------------------
# comparison
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepErrors:
    """One model's errors on one sweep (SI; NaN where the sweep has nothing to measure it on).

    ``tip_rows``: free rows with a measured tip; ``force_rows``: contact rows with a measured
    force; ``angle_rows``: contact rows with a measured angle where the model is in contact;
    ``no_contact_rows``: force rows where the model's tip does not reach the plane (force 0);
    ``failed_rows``: rows where the model has no solution for another reason. ``tip``, ``force``
    and ``angle`` are the three errors with the rows in each mean and the rows left out.
    """

    label: str
    test: str
    rows: int
    tip_rows: int
    tip_error: float
    force_rows: int
    force_error: float
    angle_rows: int
    angle_error: float
    no_contact_rows: int
    failed_rows: int
    tip: ErrorFigure
    force: ErrorFigure
    angle: ErrorFigure

    def figures(self) -> dict[str, Any]:
        """The three errors with their ``_rows`` and ``_left_out``, in the CLI's units."""
        return {**self.tip.public("tip_error_mm", 1e3), **self.force.public("force_error_n"),
                **self.angle.public("angle_error_deg", 180 / math.pi)}

    def public(self) -> dict[str, Any]:
        """JSON-ready, in the CLI's units."""
        out: dict[str, Any] = {"test": self.test, "rows": self.rows}
        if self.test == "free":
            out.update(tip_rows=self.tip_rows, **self.tip.public("tip_error_mm", 1e3))
        else:
            out.update(force_rows=self.force_rows, **self.force.public("force_error_n"),
                       angle_rows=self.angle_rows, **self.angle.public("angle_error_deg", 180 / math.pi),
                       no_contact_rows=self.no_contact_rows)
        out["failed_rows"] = self.failed_rows
        return out


def _errors(label: str, test: str, preds: Sequence[RowPrediction], no_contact: set[int], failed: set[int]) -> SweepErrors:
    idx = {p.row.index for p in preds}
    tip_rows = sum(1 for p in preds if p.row.test == "free" and p.row.has_tip)
    force_preds = [p for p in preds if p.row.test == "contact" and p.row.force is not None]
    tip, force, angle = tip_error_figure(preds), force_error_figure(preds), angle_error_figure(preds)
    return SweepErrors(
        label=label,
        test=test,
        rows=len(preds),
        tip_rows=tip_rows,
        tip_error=tip.value,
        force_rows=len(force_preds),
        force_error=force.value,
        angle_rows=angle.rows,
        angle_error=angle.value,
        no_contact_rows=sum(1 for p in force_preds if p.row.index in no_contact),
        failed_rows=len(idx & failed),
        tip=tip,
        force=force,
        angle=angle,
    )


@dataclass(frozen=True)
class ModelComparison:
    """One model on the log: its identified stiffness, its predictions and its errors.

    ``predictions`` are in file order (:class:`usba_ctrl.experiments.predict.RowPrediction`, ``result`` an
    ``Equilibrium`` for ``proposed``, a ``BaselineResult`` for the baselines, ``None`` without a
    solution). ``overall`` is :class:`SweepErrors` over the whole log; ``sweeps`` maps each
    sweep's label (:attr:`ComparisonResult.sweep_labels`) to its errors.
    """

    name: str
    fit: StiffnessFit
    predictions: tuple[RowPrediction, ...]
    overall: SweepErrors
    sweeps: Mapping[str, SweepErrors]
    no_contact: frozenset[int]
    failed: frozenset[int]

    @property
    def ei(self) -> float:
        """Identified bending stiffness [N·m²]."""
        return self.fit.ei

    @property
    def ea(self) -> float:
        """Identified tensile stiffness [N]."""
        return self.fit.ea

    @property
    def tip_error(self) -> float:
        """The tip error of docs/cli.md over the log [m]."""
        return self.overall.tip_error

    @property
    def force_error(self) -> float:
        """Mean contact-force error over the log [N] (force 0 where the plane is not reached)."""
        return self.overall.force_error

    @property
    def angle_error(self) -> float:
        """Mean contact-angle error over the log [rad]."""
        return self.overall.angle_error

    def public(self) -> dict[str, Any]:
        """As ``compare --json`` prints it, in the CLI's units."""
        o = self.overall
        return {
            "ei_nm2": self.ei,
            "ea_n": self.ea,
            **o.figures(),
            "tip_rows": o.tip_rows,
            "force_rows": o.force_rows,
            "angle_rows": o.angle_rows,
            "no_contact_rows": o.no_contact_rows,
            "failed_rows": o.failed_rows,
            "identification": self.fit.public(),
            "sweeps": {label: e.public() for label, e in self.sweeps.items()},
        }


@dataclass(frozen=True)
class ComparisonResult:
    """The comparison of :func:`compare_models`.

    ``models`` maps a model's name to its :class:`ModelComparison` (in the order asked for);
    ``sweep_labels`` are the log's sweeps (``log.sweeps()`` order), labelled uniquely;
    ``proposed_effects`` the effects the proposed model ran with (name → SI values), from the
    actuator (``effects_source = "actuator"``) or named by ``discovery`` (``"discover"``).
    """

    log: ExperimentLog
    actuator: Actuator
    models: Mapping[str, ModelComparison]
    sweep_labels: tuple[str, ...]
    identification_rows: int
    proposed_effects: Mapping[str, Mapping[str, float]] = field(default_factory=lambda: MappingProxyType({}))
    effects_source: str = "none"
    discovery: Discovery | None = None

    def public(self) -> dict[str, Any]:
        """As ``compare --json`` prints it."""
        out: dict[str, Any] = {
            "log": self.log.path,
            "rows": len(self.log),
            "identification_rows": self.identification_rows,
            "proposed_effects": {n: to_public(n, dict(v)) for n, v in self.proposed_effects.items()},
            "effects_source": self.effects_source,
            "models": {name: m.public() for name, m in self.models.items()},
        }
        if self.discovery is not None:
            from .discover_report import discovery_json

            full = discovery_json(self.discovery)
            out["discovery"] = {k: full[k] for k in ("effect", "params", "error_before_mm", "error_before_rows",
                                                     "error_before_left_out", "error_after_mm", "error_after_rows",
                                                     "error_after_left_out", "reason")}
        return out

    def sweeps(self) -> list[tuple[str, Sweep]]:
        """``(label, sweep)`` for every sweep of the log."""
        return list(zip(self.sweep_labels, self.log.sweeps()))


def sweep_labels(log: ExperimentLog) -> tuple[str, ...]:
    """Unique labels of the log's sweeps (``Sweep.label``, a clash gets ``#2``, ``#3``...)."""
    out: list[str] = []
    for sw in log.sweeps():
        label, n = sw.label, 1
        while label in out:
            n += 1
            label = f"{sw.label} #{n}"
        out.append(label)
    return tuple(out)


def _run_model(name: str, act: Actuator, log: ExperimentLog, labels: Sequence[str], fit: StiffnessFit) -> ModelComparison:
    fitted = replace(act, ei=fit.ei, ea=fit.ea)
    by_index: dict[int, RowPrediction] = {}
    no_contact: set[int] = set()
    failed: set[int] = set()
    per_sweep: dict[str, SweepErrors] = {}
    for label, sw in zip(labels, log.sweeps()):
        states = model_states(name, fitted, sw.conditions())
        preds = []
        for row, st in zip(sw.rows, states):
            if _not_reached(name, row, st):
                no_contact.add(row.index)
            elif isinstance(st, Exception):
                failed.add(row.index)
            if isinstance(st, Exception):
                p = RowPrediction(row, None, " ".join(str(st).split()) or type(st).__name__,
                                  isinstance(st, NoSolutionError))
            else:
                p = RowPrediction(row, st)
            by_index[row.index] = p
            preds.append(p)
        per_sweep[label] = _errors(label, sw.test, preds, no_contact, failed)
    preds_all = tuple(by_index[r.index] for r in log.rows)
    test = "contact" if all(r.test == "contact" for r in log.rows) else "free"
    overall = _errors("all", test, preds_all, no_contact, failed)
    return ModelComparison(name, fit, preds_all, overall, MappingProxyType(per_sweep), frozenset(no_contact), frozenset(failed))


def compare_models(
    act: Actuator,
    log: ExperimentLog,
    *,
    models: Sequence[str] = MODELS,
    fix_ei: float | None = None,
    fix_ea: float | None = None,
    progress: Callable[[str], None] | None = None,
    discover_effects: bool = True,
    discovery: Discovery | None = None,
) -> ComparisonResult:
    """Identify each model's stiffness from the log's zero-load sweep and run it on the whole log.

    Parameters
    ----------
    act : the actuator (geometry, and effects for ``proposed``); its ``ei``/``ea`` are replaced
        by each model's own
    log : the experiment log
    models : which of :data:`MODELS` to compare, in order
    fix_ei, fix_ea : hold that stiffness fixed for every model instead of identifying it
    progress : called with one-line progress messages
    discover_effects : if ``act`` has no effects, run the discrepancy workflow on ``log`` first
        and give ``proposed`` the effect it names (``False``: the bare model). Discovery fits its
        own EI and EA, also when ``fix_ei``/``fix_ea`` are given.
    discovery : a :class:`usba_ctrl.experiments.discover.Discovery` already run on this log, used instead
        of running it again (only where discovery would run: ``discover_effects`` and an
        actuator without effects)

    Raises
    ------
    UsageError
        For an unknown or repeated model, or a log without identification rows (unless both
        stiffnesses are fixed).
    """
    models = tuple(models)
    if not models:
        raise UsageError("no model to compare")
    for m in models:
        _check_model(m)
    if len(set(models)) != len(models):
        raise UsageError(f"a model is listed twice: {', '.join(models)}")
    say = progress or (lambda _msg: None)
    rows = log.identification_rows()
    _check_identifiable(rows, fix_ei, fix_ea)
    labels = sweep_labels(log)
    proposed_act, source, found = act, ("actuator" if act.effects else "none"), None
    if "proposed" in models and not act.effects and discover_effects:
        found = discovery if discovery is not None else _discover(act, log, say)
        if found is not None and found.effects:
            for name in found.effects:  # every effect discovery named, at the values it fitted together
                proposed_act = proposed_act.with_effect(name, dict(found.augmented.effects[name]))
            source = "discover"
    out: dict[str, ModelComparison] = {}
    for name in models:
        model_act = proposed_act if name == "proposed" else act
        extra = f" with {', '.join(model_act.effects)}" if model_act.effects else ""
        say(f"{name}{extra}: identifying EI, EA on {len(rows)} zero-load rows")
        fit = fit_model_stiffness(name, model_act, rows, fix_ei=fix_ei, fix_ea=fix_ea)
        say(f"{name}: EI = {fit.ei:.5g} N·m², EA = {fit.ea:.5g} N; running {len(log)} rows in {len(labels)} sweeps")
        out[name] = _run_model(name, model_act, log, labels, fit)
    effects = MappingProxyType({n: MappingProxyType(dict(v)) for n, v in proposed_act.effects.items()}
                               if "proposed" in models else {})
    return ComparisonResult(log, act, MappingProxyType(out), labels, len(rows), effects,
                            source if effects else "none", found)


def _discover(act: Actuator, log: ExperimentLog, say: Callable[[str], None]) -> Discovery | None:
    """The discrepancy workflow on ``log``, or ``None`` (said why) where the log cannot support it."""
    from .discover import discover

    say("proposed: looking for a missing effect (the discrepancy workflow; --no-discover skips it)")
    try:
        d = discover(act, log, progress=lambda m: say("  " + m))
    except (UsageError, ConvergenceError, NoSolutionError) as exc:
        say(f"proposed: discovery skipped ({' '.join(str(exc).split())}); the bare model is compared")
        return None
    say(f"proposed: effects {', '.join(d.effects) or 'none'} (verdict {d.verdict})")
    return d


# --------------------------------------------------------------------------------------------
# text
# --------------------------------------------------------------------------------------------

