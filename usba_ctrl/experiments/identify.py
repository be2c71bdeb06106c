"""The full identification: EI, EA (and any effects' parameters) fitted to every row of a log.

:func:`fit` — nonlinear least squares of the rod model itself over every row of a log at once
(free tips, lengths, bend angles, contact forces and angles), optionally with the parameters of
some effects free (docs/identification.md). ``scipy.optimize.least_squares`` with CasADi's exact
Jacobians (:mod:`usba_ctrl.solvers.sensitivity`). Every evaluation follows each sweep's loading
path at the trial parameters, each row warm-started from the previous row's state
(docs/solvers.md), so the model is a function of the parameters alone. Parameters are optimised in
scaled form (``log EI``, ``log EA``, effect parameters scaled to a tenth of their physical range or
in log for wide positive ranges, each starting from the effect off where admissible:
:mod:`usba_ctrl.model.effects`). EI and EA start from the paper's straight lines
(:mod:`usba_ctrl.experiments.paper_method`) where the log has their rows.

The residuals are weighted by the effective variance of :mod:`usba_ctrl.experiments.noise`
(sensor noise plus the gauge's spread, from three Gauss–Legendre sigma points of its uniform
error: near a fold, where a hanging weight swings over and a row within the gauge's range of it
may be on either branch, the tangent is unbounded or on the wrong branch and the fit would not
settle). Covariance and bias are taken at the current estimate and recomputed after each pass
until the estimate moves less than 0.05 σ (or the likelihood stops improving, when the model does
not fit: the best pass is kept). Intervals come from the whitened Jacobian at the optimum,
``(JᵀJ)⁻¹``; a reduced χ² clearly above 1 (p < 0.01) is reported and inflates them by it.

:func:`linearised_gains` screens candidate effects to first order and :func:`evaluate` scores a
fixed model with the same likelihood (both for :mod:`usba_ctrl.experiments.discover`).
:mod:`usba_ctrl.experiments.identify_report` renders a result as text, in the spirit of lmfit's
``fit_report``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
from scipy import optimize, stats

from ..errors import ConvergenceError, NoSolutionError, UsageError
from ..model.actuator import Actuator
from ..model.effects import get_any, get_effect, is_measurement
from ..model.equilibrium import Condition
from ..solvers.continuation import PathState, loading_path
from ..solvers.sensitivity import state_sensitivities
from .logs import ExperimentLog
from .noise import FitRow, Sigmas, fit_rows, gauge_moments, row_weights, whiten
from .paper_method import paper_estimate, paper_rows
from .predict import RowPrediction, predict_log

_OUTPUT = {"tip_x": 0, "tip_y": 1, "bend_angle": 2, "length": 3, "force": 4, "contact_angle": 2}
_INFLATE_P = 0.01  # χ² upper-tail probability below which the intervals are inflated
_MISFIT = 30.0  # reduced χ² beyond which reweighting passes stop (the model is clearly wrong)
_GAUGE_NODES = 3  # Gauss–Legendre sigma points of the gauge error per row (0: tangent linearisation)
_SETTLED = 0.05  # a reweighting pass that moves the estimate less than this many σ ends the fit


@dataclass(frozen=True)
class Residual:
    """One residual of a fit: ``measured − model`` of one kind on one row (SI).

    ``sigma`` is the effective σ (sensor and gauge) of this component; ``pressure`` the pressure
    the model ran at (the gauge's expected true pressure).
    """

    row: int
    sweep: str
    kind: str
    measured: float
    model: float
    sigma: float
    pressure: float

    @property
    def residual(self) -> float:
        """``measured − model``."""
        return self.measured - self.model

    @property
    def normalized(self) -> float:
        """The residual in units of its effective σ."""
        return self.residual / self.sigma


@dataclass(frozen=True)
class FitResult:
    """The result of :func:`fit` (values SI, keyed by parameter name).

    Parameters
    ----------
    names : the fitted parameters, ``("ei", "ea")`` then the free effect's symbols
    values, stderr, ci95 : estimates, standard errors and 95 % intervals ``(low, high)``
    covariance, correlation : ``len(names)`` square matrices (SI), in the order of ``names``
    chi2, dof, reduced_chi2, p_value : the whitened sum of squares at the optimum (gauge included),
        degrees of freedom, ``chi2/dof`` and its upper-tail probability
    inflation : the factor the covariance was multiplied by (``reduced_chi2`` when the fit is
        clearly worse than the noise allows, else 1)
    neg2_log_likelihood : ``chi2 + Σ log det(2π·C_row)`` (Gaussian, for model comparison)
    n_data, n_rows : residual components and rows in the fit
    residuals : every residual, by row and kind
    actuator : the fitted actuator
    predictions : the fitted model at every row of the log, at the logged pressures
    free_effects : every effect whose parameters were free, in order
    success, message : whether the optimiser converged, and its message
    settled : whether the effective-variance reweighting settled (the last pass moved the estimate
        less than 0.05 σ); if not, the best pass is reported and the fit has not converged
    nfev, n_outer, elapsed : model evaluations, reweighting iterations, seconds
    sigmas : the noise model used
    notes : warnings (inflated intervals, excluded rows, parameters at a bound)
    whitened, whitened_jacobian : the whitened residual vector at the optimum and its Jacobian in the
        fit's scaled coordinates (rows of ``blocks`` in order)
    blocks : per fitted row, ``(sweep label, number of residuals, log det(2π·C_row))``
    row_ids : per fitted row, its row index (in the order of ``blocks``)
    """

    names: tuple[str, ...]
    values: dict[str, float]
    stderr: dict[str, float]
    ci95: dict[str, tuple[float, float]]
    covariance: np.ndarray
    correlation: np.ndarray
    chi2: float
    dof: int
    reduced_chi2: float
    p_value: float
    inflation: float
    neg2_log_likelihood: float
    n_data: int
    n_rows: int
    residuals: tuple[Residual, ...]
    actuator: Actuator
    predictions: tuple[RowPrediction, ...]
    free_effects: tuple[str, ...]
    success: bool
    message: str
    nfev: int
    n_outer: int
    elapsed: float
    sigmas: Sigmas
    notes: tuple[str, ...] = field(default_factory=tuple)
    settled: bool = True
    whitened: np.ndarray = field(default_factory=lambda: np.zeros(0))
    whitened_jacobian: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    blocks: tuple[tuple[str, int, float], ...] = ()
    row_ids: tuple[int, ...] = ()

    @property
    def free_effect(self) -> str | None:
        """The first effect whose parameters were free, or ``None``."""
        return self.free_effects[0] if self.free_effects else None

    @property
    def converged(self) -> bool:
        """Whether the optimiser converged and the effective-variance reweighting settled."""
        return self.success and self.settled

    @property
    def ei(self) -> float:
        """Fitted EI [N·m²]."""
        return self.values["ei"]

    @property
    def ea(self) -> float:
        """Fitted EA [N]."""
        return self.values["ea"]

    @property
    def effect_params(self) -> dict[str, float]:
        """The free effects' fitted parameters (SI, by symbol); empty without one."""
        return {n: self.values[n] for n in self.names[2:]}

    @property
    def calibration(self) -> dict[str, dict[str, float]]:
        """The free measurement effects' fitted parameters, by effect (SI, by symbol)."""
        return {e: self.params_of(e) for e in self.free_effects if is_measurement(e)}

    def params_of(self, effect: str) -> dict[str, float]:
        """One free effect's fitted parameters (SI, by symbol)."""
        return {p.symbol: self.values[p.symbol] for p in get_any(effect).params}

    def correlations(self) -> dict[tuple[str, str], float]:
        """Pairwise correlations ``{(a, b): r}`` for ``a`` before ``b`` in ``names``."""
        n = len(self.names)
        return {(self.names[i], self.names[j]): float(self.correlation[i, j]) for i in range(n) for j in range(i + 1, n)}

    def residual_array(self, kind: str | None = None) -> np.ndarray:
        """Normalized residuals (of one ``kind``, or all)."""
        return np.array([r.normalized for r in self.residuals if kind is None or r.kind == kind])


@dataclass(frozen=True)
class _Param:
    """A fitted parameter and its scaled coordinate ``t``: ``value = exp(t)`` or ``scale·t``."""

    name: str
    log: bool
    scale: float
    lower: float
    upper: float

    def value(self, t: float) -> float:
        return math.exp(t) if self.log else self.scale * t

    def coord(self, v: float) -> float:
        return math.log(v) if self.log else v / self.scale

    def dvalue(self, t: float) -> float:
        return math.exp(t) if self.log else self.scale

    def bounds(self) -> tuple[float, float]:
        return self.coord(self.lower), self.coord(self.upper)


def _effect_names(free_effects: tuple[str, ...]) -> tuple[str, ...]:
    """The free effects, each checked to be known and freed once."""
    if isinstance(free_effects, str):
        raise TypeError(f"free effects are a tuple of names, got the string {free_effects!r}")
    names = tuple(free_effects)
    for name in names:
        get_any(name)
    if len(set(names)) != len(names):
        raise UsageError(f"an effect is freed twice: {', '.join(names)}")
    return names


def _params(free_effects: tuple[str, ...]) -> list[_Param]:
    out = [_Param("ei", True, 1.0, 1e-5, 10.0), _Param("ea", True, 1.0, 1e-1, 1e6)]
    for name in _effect_names(free_effects):
        for p in get_any(name).params:
            out.append(_Param(p.symbol, p.log_scaled, p.scale, p.lower, p.upper))
    return out



def _sweep_states(act: Actuator, conds: Sequence[Condition]) -> list[tuple[Condition, PathState] | Exception]:
    """Follow one sweep's loading path at ``act`` (docs/solvers.md), each row from the previous row's state.

    A contact row whose tip does not touch the plane yields its free state (with the free
    condition), so that its residuals continue smoothly through contact onset; a row without a
    solution yields its exception and the next row continues from the last state that existed.
    """
    out: list[tuple[Condition, PathState] | Exception] = []
    state: PathState | None = None
    for cond in conds:
        try:
            state = loading_path(act, cond, state)
            out.append((cond, state))
        except NoSolutionError as exc:
            if cond.contact_dy is None:
                out.append(exc)
                continue
            free = replace(cond, contact_dy=None)
            try:
                state = loading_path(act, free, state)
                out.append((free, state))
            except (NoSolutionError, ConvergenceError) as exc2:
                out.append(exc2)
        except ConvergenceError as exc:
            out.append(exc)
    return out


def _state_outputs(cond: Condition, state: PathState) -> np.ndarray:
    """Outputs :data:`usba_ctrl.solvers.sensitivity.OUTPUTS` of a rod state, without derivatives."""
    force = state.u[1] if state.mode == "contact" else 0.0
    return np.array([state.out[1], state.out[2], state.out[3], state.out[4], force])


_NO_CALIBRATION = {"cam_dx": 0.0, "cam_dy": 0.0, "cam_scale": 1.0, "gauge_dp": 0.0, "force_df": 0.0}
"""The measurement effects' parameters (docs/effects.md#measurement-effects), neutral."""
_POSITIONS = [0, 1, 3]  # tip_x, tip_y and length among the outputs


def _measured(y: np.ndarray, cal: dict[str, float]) -> np.ndarray:
    """The outputs (tip_x, tip_y, bend angle, length, force) as the measurement chain reports them."""
    y = np.array(y, dtype=float)
    y[_POSITIONS] *= cal["cam_scale"]
    y[0] += cal["cam_dx"]
    y[1] += cal["cam_dy"]
    y[4] += cal["force_df"]
    return y


def _measured_jacobian(y: np.ndarray, jac: np.ndarray, cal: dict[str, float], names: list[str]
                       ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_measured` and its Jacobian: ``jac`` has a column per parameter of ``names`` (the
    measurement effects' still zero) and the pressure last."""
    jac = np.array(jac, dtype=float)
    jac[_POSITIONS, :] *= cal["cam_scale"]
    if "cam_scale" in names:
        jac[_POSITIONS, names.index("cam_scale")] = y[_POSITIONS]
    for name, out in (("cam_dx", 0), ("cam_dy", 1), ("force_df", 4)):
        if name in names:
            jac[out, names.index(name)] = 1.0
    if "gauge_dp" in names:
        jac[:, names.index("gauge_dp")] = jac[:, -1]
    return _measured(y, cal), jac


def _outputs(act: Actuator, cond: Condition, state: PathState, columns: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Outputs :data:`usba_ctrl.solvers.sensitivity.OUTPUTS` of a rod state and their Jacobian in ``columns``."""
    return state_sensitivities(act, cond, state.u, state.mode == "contact", columns)


class _Model:
    """The fit's model: rows, parameters and the evaluation cache.

    Every evaluation follows each sweep's loading path at the trial parameters, so the model is a
    function of the parameters alone: warm-starting rows from the states of earlier trial points
    would let a row near a fold (a heavy weight swinging over) stay on the branch of another
    parameter set. Following a sweep costs about one Newton solve per row.
    """

    def __init__(self, act: Actuator, log: ExperimentLog, rows: list[FitRow], params: list[_Param],
                 free_effects: tuple[str, ...], gauge: float):
        self.act, self.rows, self.params, self.free_effects = act, rows, params, free_effects
        measurement = {p.symbol for e in free_effects if is_measurement(e) for p in get_any(e).params}
        self.physical = [i for i, p in enumerate(params) if p.name not in measurement]
        self.columns = tuple(params[i].name for i in self.physical) + ("pressure",)
        measured = {fr.row.index for fr in rows}
        # every row of a sweep with a measured row is followed (an unmeasured row still shapes the path)
        self.sweeps = [[(r.index, replace(r.condition(), pressure=gauge_moments(r.pressure, gauge)[0]))
                        for r in sw.rows] for sw in log.sweeps() if any(r.index in measured for r in sw.rows)]
        self.logged = {r.index: r.pressure for r in log.rows}
        self.gauge = gauge
        # the actuator's own [calibration] is held fixed, as its effects are (a free one is fitted instead)
        self.fixed_calibration = {k: v for e, vals in act.calibration.items() if e not in free_effects
                                  for k, v in vals.items()}
        self.nfev = 0
        self._key: bytes | None = None
        self._cache: list | None = None

    def actuator(self, t: np.ndarray) -> Actuator:
        v = {p.name: p.value(float(x)) for p, x in zip(self.params, t)}
        act = replace(self.act, ei=v["ei"], ea=v["ea"])
        calibration = dict(act.calibration)
        for name in _effect_names(self.free_effects):
            if is_measurement(name):
                calibration[name] = {p.symbol: v[p.symbol] for p in get_any(name).params}
            else:
                act = act.with_effect(name, {p.symbol: v[p.symbol] for p in get_effect(name).params})
        return replace(act, calibration=calibration) if calibration != act.calibration else act

    def calibration(self, t: np.ndarray) -> dict[str, float]:
        """The measurement effects' parameters at ``t`` (SI, by symbol): the free ones at ``t``, the
        actuator's ``[calibration]`` where not free, neutral elsewhere."""
        v = {p.name: p.value(float(x)) for p, x in zip(self.params, t)}
        return {**_NO_CALIBRATION, **self.fixed_calibration, **{k: v[k] for k in _NO_CALIBRATION if k in v}}

    def pressure_shift(self, t: np.ndarray) -> float:
        """The gauge offset at ``t`` [Pa]: the true pressure is ``max(logged + dp, 0)``."""
        return self.calibration(t)["gauge_dp"]

    def evaluate(self, t: np.ndarray) -> list[tuple[np.ndarray, np.ndarray, np.ndarray] | None]:
        """Per row: model outputs of its kinds, their Jacobian in ``t`` and ``∂/∂P``; ``None`` if unsolvable."""
        key = np.asarray(t, dtype=float).tobytes()
        if key == self._key:
            return self._cache
        act = self.actuator(t)
        cal = self.calibration(t)
        dv = np.array([p.dvalue(float(x)) for p, x in zip(self.params, t)])
        states: dict[int, tuple[Condition, PathState] | Exception] = {}
        for sweep in self.sweeps:
            conds = [c if not cal["gauge_dp"] else replace(c, pressure=max(c.pressure + cal["gauge_dp"], 0.0))
                     for _, c in sweep]
            states.update(zip((i for i, _ in sweep), _sweep_states(act, conds)))
        names = [p.name for p in self.params]
        out = []
        for fr in self.rows:
            st = states[fr.row.index]
            if isinstance(st, Exception):
                out.append(None)
                continue
            y_phys, jac_phys = _outputs(act, *st, self.columns)
            jac = np.zeros((y_phys.size, len(self.params) + 1))
            jac[:, self.physical] = jac_phys[:, :-1]
            jac[:, -1] = jac_phys[:, -1]
            y, jac = _measured_jacobian(y_phys, jac, cal, names)
            idx = [_OUTPUT[k] for k in fr.kinds]
            out.append((y[idx], jac[idx, :-1] * dv, jac[idx, -1]))
        self.nfev += 1
        self._key, self._cache = key, out
        return out

    def gauge_spread(self, t: np.ndarray) -> list[tuple[np.ndarray, np.ndarray] | None]:
        """Per row: the mean and covariance of its outputs over the gauge's error (sigma points).

        Each sweep is followed at the true pressures ``max(logged + δ_j, 0)`` for Gauss–Legendre
        nodes ``δ_j`` of the uniform error on ``[−h, h]``; unlike the tangent ``g·gᵀ·σ_P²`` this
        stays right where the outputs bend sharply with pressure and across a fold inside the
        gauge's range (a weight swinging over), where the row's outputs are ambiguous.
        """
        act = self.actuator(t)
        cal = self.calibration(t)
        xi, w = np.polynomial.legendre.leggauss(_GAUGE_NODES)
        w = w / w.sum()
        samples: dict[int, list[np.ndarray | None]] = {fr.row.index: [] for fr in self.rows}
        for d in xi * self.gauge:
            for sweep in self.sweeps:
                conds = [replace(c, pressure=max(self.logged[i] + d + cal["gauge_dp"], 0.0)) for i, c in sweep]
                for (i, _), st in zip(sweep, _sweep_states(act, conds)):
                    if i in samples:
                        samples[i].append(None if isinstance(st, Exception) else _measured(_state_outputs(*st), cal))
        out = []
        for fr in self.rows:
            ys = samples[fr.row.index]
            if any(y is None for y in ys):
                out.append(None)
                continue
            idx = [_OUTPUT[k] for k in fr.kinds]
            Y = np.array([y[idx] for y in ys])
            mean = w @ Y
            dev = Y - mean
            out.append((mean, (dev * w[:, None]).T @ dev))
        return out


def _covariance(J: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """``(JᵀJ)⁻¹`` of a whitened Jacobian; a parameter no residual depends on gets an infinite variance.

    Returns the covariance (in the fit's scaled coordinates) and the undetermined parameters' indices.
    """
    norms = np.linalg.norm(J, axis=0)
    dead = [i for i, v in enumerate(norms) if not v > 1e-9 * max(float(norms.max()), 1e-300)]
    live = [i for i in range(J.shape[1]) if i not in dead]
    n = J.shape[1]
    cov = np.full((n, n), np.nan)
    if live:
        cov[np.ix_(live, live)] = np.linalg.pinv(J[:, live].T @ J[:, live])
    for i in dead:
        cov[i, i] = np.inf
    return cov, dead


def fit(
    act: Actuator,
    log: ExperimentLog,
    free_effects: tuple[str, ...] = (),
    *,
    sigmas: Sigmas = Sigmas(),
    start: dict[str, float] | None = None,
    max_outer: int = 5,
    max_nfev: int = 200,
    start_from_paper: bool = True,
    progress: Callable[[str], None] | None = None,
) -> FitResult:
    """Fit EI, EA (and the parameters of ``free_effects``) to every row of ``log`` by weighted least squares.

    Parameters
    ----------
    act : geometry, the starting EI/EA, and effects held fixed (an effect named in ``free_effects``
        is freed, starting from its value in ``act``)
    log : the experiment log; every measured cell of every row is a residual
    free_effects : effect names from :data:`usba_ctrl.model.effects.REGISTRY` whose parameters are
        also fitted (``()``: EI and EA alone)
    sigmas : sensor noise and gauge half-width
    start : starting values (SI, by name: ``"ei"``, ``"ea"``, effect symbols) overriding ``act``;
        an effect parameter without one starts at its neutral start
        (:attr:`usba_ctrl.model.effects.EffectParam.start`: the effect off where admissible)
    start_from_paper : start EI and EA (unless given in ``start``) from the paper's straight-line
        estimate when the log has usable identification rows
        (:func:`usba_ctrl.experiments.paper_method.paper_estimate`, no model runs)
    max_outer : most reweighting (effective-variance) iterations
    max_nfev : most model evaluations of the optimiser in one pass
    progress : called with a line of text as the fit proceeds

    Returns
    -------
    FitResult
        Raises :class:`UsageError` for a log without any measured cell, and
        :class:`ConvergenceError` if the model has no solution on any row at the start.
    """
    t0 = time.perf_counter()
    say = progress or (lambda msg: None)
    free_effects = _effect_names(free_effects)
    params = _params(free_effects)
    t, bounds = _start_coordinates(act, log, free_effects, params, start, start_from_paper)
    rows = fit_rows(log, sigmas)
    if not rows:
        raise UsageError(f"{log.path}: no measured cell to fit (every row has empty measurement columns)")
    model = _Model(act, log, rows, params, free_effects, sigmas.gauge)
    say(f"fit: {len(rows)} rows, {sum(len(r.kinds) for r in rows)} residuals, "
        f"parameters {', '.join(p.name for p in params)}")
    notes: list[str] = []
    rows, model = _drop_unsolvable(model, rows, t, notes, log)
    tried: list[str] = []
    passes = _reweighted_passes(model, rows, t, bounds, max_outer, max_nfev, tried, say)
    if not passes.settled and max_outer > 1 and not any("clearly does not fit" in n for n in tried):
        # weights that swing rather than settle: once more from the best pass, damped
        say("fit: the weights did not settle; refitting from the best pass with damped reweighting")
        retry: list[str] = []
        again = _reweighted_passes(model, rows, passes.t, bounds, max_outer, max_nfev, retry, say, damping=0.5)
        if again.settled:
            passes = again
            tried = retry + ["the weights settled only with damped reweighting (from the best undamped pass)"]
        elif again.score < passes.score:
            passes, tried = again, tried + retry
    notes += tried
    result = _result_at(model, rows, passes, bounds, log, sigmas, notes)
    elapsed = time.perf_counter() - t0
    say(f"fit: done in {elapsed:.1f} s ({model.nfev} model evaluations)")
    return replace(result, nfev=model.nfev, elapsed=elapsed)


def linearised_gains(act: Actuator, log: ExperimentLog, free_effects: tuple[str, ...], candidates: Sequence[str],
                     values: dict[str, float], *, sigmas: Sigmas = Sigmas()) -> dict[str, float]:
    """The χ² each candidate effect would remove, to first order, from the model ``values`` (a screen).

    The model is ``act`` with EI, EA and ``free_effects`` at ``values`` (SI, by name), every
    candidate off, at its neutral value (an infinite one, a rigid clamp, at its bound), so each is
    screened at the current model. One evaluation of the whitened residual ``r`` and Jacobian ``J``
    there (effective-variance weights taken at that point) gives, per candidate,
    ``min ‖r + J_cur δ‖² − min ‖r + J_{cur+c} δ‖²`` over steps ``δ`` that keep the current
    parameters inside their bounds and a candidate's free, except one-sided where it is off at a
    bound (``P0 ≥ 0``, ``k ≤ k_max``). The projection then depends only on the direction of a
    candidate's columns, not on their scale.
    Rows without a solution at that point are left out.
    """
    free_effects, candidates = tuple(free_effects), tuple(c for c in candidates if c not in free_effects)
    every = free_effects + candidates
    params = _params(every)
    rows = fit_rows(log, sigmas)
    model = _Model(act, log, rows, params, every, sigmas.gauge)
    init = dict(values)
    for name in candidates:
        for p in get_any(name).params:
            init[p.symbol] = p.neutral  # off: an infinite neutral (a rigid clamp) at its bound
    lo, hi = np.array([p.bounds() for p in params]).T
    t = np.array([p.coord(min(max(init[p.name], p.lower), p.upper)) for p in params])
    t = np.clip(t, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
    # a candidate's step is free, except one-sided where it is off at a bound (P0 ≥ 0, k ≤ k_max)
    n_cur = 2 + sum(len(get_any(e).params) for e in free_effects)
    step_lo, step_hi = lo - t, hi - t
    for i in range(n_cur, len(params)):
        near = 1e-6 * (hi[i] - lo[i])
        step_lo[i] = -np.inf if t[i] - lo[i] > near else 0.0
        step_hi[i] = np.inf if hi[i] - t[i] > near else 0.0
    evals = model.evaluate(t)
    keep = [i for i, ev in enumerate(evals) if ev is not None]
    if not keep:
        return {c: math.nan for c in candidates}
    rows = [rows[i] for i in keep]
    evals = [evals[i] for i in keep]
    spread = model.gauge_spread(t) if _GAUGE_NODES else None
    spread = [spread[i] for i in keep] if spread is not None else None
    r, J = whiten(rows, evals, row_weights(rows, evals, spread), len(params))

    def best(cols: list[int]) -> float:
        sol = optimize.lsq_linear(J[:, cols], -r, bounds=(step_lo[cols], step_hi[cols]), method="bvls")
        e = r + J[:, cols] @ sol.x
        return float(e @ e)

    current = best(list(range(n_cur)))
    out, k = {}, n_cur
    for name in candidates:
        n = len(get_any(name).params)
        out[name] = max(current - best(list(range(n_cur)) + list(range(k, k + n))), 0.0)
        k += n
    return out


def _start_coordinates(act: Actuator, log: ExperimentLog, free_effects: tuple[str, ...], params: list[_Param],
                       start: dict[str, float] | None, start_from_paper: bool
                       ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """The fit's starting point in scaled coordinates (inside the bounds) and those bounds."""
    init = {"ei": act.ei, "ea": act.ea}
    if start_from_paper and len(paper_rows(log)) >= 2:
        kfit, efit = paper_estimate(act, log)
        if kfit.slope > 0 and efit.slope > 0:
            init.update(ei=act.a_in * act.e0 / kfit.slope, ea=act.a_in / efit.slope)
    for name in free_effects:
        given = act.effects.get(name, {})
        for p in get_any(name).params:
            init[p.symbol] = given.get(p.symbol, p.start)
    for k, v in (start or {}).items():
        if k not in init:
            raise UsageError(f"unknown start parameter {k!r} (fitted: {', '.join(init)})")
        init[k] = float(v)
    t = np.array([p.coord(min(max(init[p.name], p.lower), p.upper)) for p in params])
    lo, hi = np.array([p.bounds() for p in params]).T
    return np.clip(t, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo)), (lo, hi)


def _drop_unsolvable(model: _Model, rows: list[FitRow], t: np.ndarray, notes: list[str],
                     log: ExperimentLog) -> tuple[list[FitRow], _Model]:
    """Leave out the rows without a solution at the start (noted); all of them is an error."""
    bad = [fr for fr, ev in zip(rows, model.evaluate(t)) if ev is None]
    if not bad:
        return rows, model
    if len(bad) == len(rows):
        raise ConvergenceError(f"the model has no solution on any row of {log.path} at the starting point")
    notes.append(f"{len(bad)} rows without a solution at the starting point were left out (lines "
                 + ", ".join(str(fr.row.line) for fr in bad) + ")")
    rows = [fr for fr in rows if fr not in bad]
    return rows, _Model(model.act, log, rows, model.params, model.free_effects, model.gauge)


class _Pass(NamedTuple):
    """One reweighting pass: its score (−2 log L), the estimate, the weights there, and how it ended."""

    score: float
    t: np.ndarray
    weights: tuple
    success: bool
    message: str
    n_outer: int
    settled: bool = False


def _reweighted_passes(model: _Model, rows: list[FitRow], t: np.ndarray, bounds, max_outer: int,
                       max_nfev: int, notes: list[str], say: Callable[[str], None], damping: float = 1.0) -> _Pass:
    """Least squares under fixed effective-variance weights, reweighted until the estimate settles.

    With ``damping`` < 1 the weights of the next pass are taken part of the way from the pass's start
    to its optimum (a reweighting that swings between two estimates settles between them).
    Returns the settled pass, or else the pass with the highest likelihood (noted).
    """
    lo, hi = bounds
    n_par = len(model.params)
    params = model.params

    def weights_at(x):
        return row_weights(rows, model.evaluate(x), model.gauge_spread(x) if _GAUGE_NODES else None)

    def score(x, w) -> float:
        """−2 log L up to a constant: χ² with the weights ``w`` plus their log-determinant."""
        r = whiten(rows, model.evaluate(x), w, n_par)[0]
        return float(r @ r) + 2 * sum(float(np.sum(np.log(np.diag(L)))) for L in w[0])

    weights = weights_at(t)
    passes: list[_Pass] = []
    for n_outer in range(1, max_outer + 1):
        w_pass = weights

        def fun(x):
            return whiten(rows, model.evaluate(x), w_pass, n_par)[0]

        def jac(x):
            return whiten(rows, model.evaluate(x), w_pass, n_par)[1]

        sol = optimize.least_squares(fun, t, jac=jac, bounds=(lo, hi), method="trf", x_scale=1.0,
                                     ftol=1e-9, xtol=1e-9, gtol=1e-9, max_nfev=max_nfev)
        J = jac(sol.x)
        sd = np.sqrt(np.maximum(np.diag(np.linalg.pinv(J.T @ J)), 1e-300))
        moved = float(np.max(np.abs(sol.x - t) / sd))
        t_weights = t + damping * (sol.x - t)
        t = sol.x
        weights = weights_at(t)  # reweight at the new estimate (also the next pass's weights)
        passes.append(_Pass(score(t, weights), t.copy(), weights, bool(sol.success), str(sol.message), n_outer))
        say(f"fit: pass {n_outer}: chi2 {2 * sol.cost:.6g}, score {passes[-1].score:.6g}, "
            + ", ".join(f"{p.name} = {p.value(float(x)):.6g}" for p, x in zip(params, t))
            + f" (moved {moved:.3g} σ)")
        if moved < _SETTLED:
            return passes[-1]._replace(settled=True)
        if damping < 1.0:
            weights = weights_at(t_weights)
        if len(passes) > 1 and passes[-1].score > min(p.score for p in passes[:-1]) + 1.0:
            break  # reweighting made the likelihood worse (the model may not fit): keep the best pass
        if 2 * sol.cost > _MISFIT * max(len(sol.fun) - n_par, 1):
            notes.append(f"reduced chi-square above {_MISFIT:g} after pass {n_outer}: the model clearly does not "
                         "fit, so the effective-variance weights were not refined further")
            break
    notes.append(f"the effective-variance weights did not settle in {len(passes)} passes (the model may not "
                 "fit the data); the pass with the highest likelihood is reported")
    best = min(passes, key=lambda p: p.score)
    return best._replace(n_outer=len(passes))


def _result_at(model: _Model, rows: list[FitRow], best: _Pass, bounds, log: ExperimentLog, sigmas: Sigmas,
               notes: list[str]) -> FitResult:
    """Intervals, scores and predictions at the optimum, with the weights taken there."""
    params, t, weights = model.params, best.t, best.weights
    lo, hi = bounds
    n_par = len(params)
    evals = model.evaluate(t)
    chol = weights[0]
    r, J = whiten(rows, evals, weights, n_par)
    failed = sum(ev is None for ev in evals)
    if failed:
        notes.append(f"{failed} rows have no solution at the optimum")
    n_data = int(r.size)
    dof = n_data - n_par
    chi2 = float(r @ r)
    cov_t, undetermined = _covariance(J)
    names = tuple(p.name for p in params)
    if undetermined:
        notes.append("not determined by this log (no residual depends on it): "
                     + ", ".join(names[i] for i in undetermined) + "; its interval is unbounded")
    p_value = float(stats.chi2.sf(chi2, dof)) if dof > 0 else math.nan
    red = chi2 / dof if dof > 0 else math.nan
    inflation = 1.0
    if dof > 0 and p_value < _INFLATE_P and red > 1:
        inflation = red
        notes.append(f"reduced chi-square {red:.3g} is clearly above 1 (p = {p_value:.2g}): the model does not "
                     f"explain the data to within the stated noise; intervals inflated by x{math.sqrt(red):.3g}")
    z = float(stats.t.ppf(0.975, dof)) if inflation > 1 else float(stats.norm.ppf(0.975))
    dv = np.array([p.dvalue(float(x)) for p, x in zip(params, t)])
    with np.errstate(invalid="ignore"):
        cov = cov_t * np.outer(dv, dv) * inflation
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        corr = cov / np.outer(np.where(sd > 0, sd, 1), np.where(sd > 0, sd, 1))
    values = {p.name: p.value(float(x)) for p, x in zip(params, t)}
    for p, x, l_, h_ in zip(params, t, lo, hi):
        if min(x - l_, h_ - x) < 1e-6 * (h_ - l_):
            notes.append(f"{p.name} is at its bound ({p.value(float(x)):.6g}); its interval is not meaningful")
    fitted = model.actuator(t)
    logdet = 2 * sum(float(np.sum(np.log(np.diag(L)))) for L in chol) + n_data * math.log(2 * math.pi)
    residuals = _residuals(rows, evals, weights)
    blocks = tuple((fr.sweep, len(fr.kinds), 2 * float(np.sum(np.log(np.diag(L)))) + len(fr.kinds) * math.log(2 * math.pi))
                   for fr, L in zip(rows, chol))
    preds = tuple(predict_log(fitted, log))
    return FitResult(
        names=names, values=values, stderr=dict(zip(names, map(float, sd))),
        ci95={n: (values[n] - z * s, values[n] + z * s) for n, s in zip(names, map(float, sd))},
        covariance=cov, correlation=corr, chi2=chi2, dof=dof, reduced_chi2=red, p_value=p_value,
        inflation=inflation, neg2_log_likelihood=chi2 + logdet, n_data=n_data, n_rows=len(rows),
        residuals=tuple(residuals), actuator=fitted, predictions=preds,
        free_effects=model.free_effects,
        success=best.success, message=best.message, settled=best.settled, nfev=model.nfev, n_outer=best.n_outer,
        elapsed=0.0,
        sigmas=sigmas, notes=tuple(notes), whitened=r, whitened_jacobian=J, blocks=blocks,
        row_ids=tuple(fr.row.index for fr in rows),
    )


class Evaluation(NamedTuple):
    """A fixed model scored on a log with the fit's noise model (see :func:`evaluate`)."""

    neg2_log_likelihood: float
    chi2: float
    n_data: int
    residuals: tuple[Residual, ...]


def _fixed_model(act: Actuator, log: ExperimentLog, rows: list[FitRow], sigmas: Sigmas,
                 calibration: dict[str, dict[str, float]] | None) -> tuple[_Model, np.ndarray]:
    """A model of ``act`` with the measurement effects of ``calibration`` at their values, and its point."""
    names = tuple(calibration or {})
    params = _params(names)
    values = {"ei": act.ei, "ea": act.ea, **{k: v for e in names for k, v in calibration[e].items()}}
    return _Model(act, log, rows, params, names, sigmas.gauge), np.array([p.coord(values[p.name]) for p in params])


def evaluate(act: Actuator, log: ExperimentLog, sigmas: Sigmas = Sigmas(),
             calibration: dict[str, dict[str, float]] | None = None) -> Evaluation:
    """Score ``act`` as it is (nothing fitted) on every measured cell of ``log``.

    The likelihood of :func:`fit` (sensor noise plus the gauge's spread, taken at ``act``), so a
    model fitted on some sweeps can be scored on held-out ones. ``calibration`` holds measurement
    effects (:attr:`FitResult.calibration`) applied to the outputs. A row the model cannot solve
    makes both scores infinite.
    """
    rows = fit_rows(log, sigmas)
    if not rows:
        raise UsageError(f"{log.path}: no measured cell to score")
    model, t = _fixed_model(act, log, rows, sigmas, calibration)
    params = model.params
    evals = model.evaluate(t)
    n_data = sum(len(fr.kinds) for fr in rows)
    if any(ev is None for ev in evals):
        return Evaluation(math.inf, math.inf, n_data, ())
    weights = row_weights(rows, evals, model.gauge_spread(t) if _GAUGE_NODES else None)
    r = whiten(rows, evals, weights, len(params))[0]
    chi2 = float(r @ r)
    logdet = 2 * sum(float(np.sum(np.log(np.diag(L)))) for L in weights[0]) + n_data * math.log(2 * math.pi)
    return Evaluation(chi2 + logdet, chi2, n_data, tuple(_residuals(rows, evals, weights)))


REACH_NODES = 9  # pressures across the gauge's bound at which :func:`gauge_reach` runs the model


def gauge_reach(act: Actuator, log: ExperimentLog, sigmas: Sigmas = Sigmas(),
                calibration: dict[str, dict[str, float]] | None = None) -> dict[tuple[int, str], tuple[float, float]]:
    """Per measured cell ``(row index, kind)``: the range of the model's output over every true
    pressure the gauge admits, ``max(logged + δ, 0)`` for ``δ`` in ``[−h, h]`` (each sweep followed
    at :data:`REACH_NODES` evenly spaced ``δ``). A measurement farther than its sensor noise from
    that range cannot be explained by the gauge (errors in variables with a bounded error)."""
    rows = fit_rows(log, sigmas)
    model, t = _fixed_model(act, log, rows, sigmas, calibration)
    cal = model.calibration(t)
    samples: dict[int, list[np.ndarray]] = {fr.row.index: [] for fr in rows}
    for d in np.linspace(-sigmas.gauge, sigmas.gauge, REACH_NODES if sigmas.gauge > 0 else 1):
        for sweep in model.sweeps:
            conds = [replace(c, pressure=max(model.logged[i] + d + cal["gauge_dp"], 0.0)) for i, c in sweep]
            for (i, _), st in zip(sweep, _sweep_states(act, conds)):
                if i in samples and not isinstance(st, Exception):
                    samples[i].append(_measured(_state_outputs(*st), cal))
    out = {}
    for fr in rows:
        ys = samples[fr.row.index]
        if not ys:
            continue
        Y = np.array(ys)
        for kind in fr.kinds:
            col = Y[:, _OUTPUT[kind]]
            out[(fr.row.index, kind)] = (float(col.min()), float(col.max()))
    return out


def _residuals(rows, evals, weights) -> list[Residual]:
    """Every residual of the rows that have a solution, with its effective σ and the gauge's bias."""
    out = []
    for fr, ev, L, b in zip(rows, evals, *weights):
        if ev is None:
            continue
        s_eff = np.sqrt(np.sum(L**2, axis=1))
        for k, kind in enumerate(fr.kinds):
            out.append(Residual(fr.row.index, fr.sweep, kind, float(fr.measured[k]), float(ev[0][k] + b[k]),
                                float(s_eff[k]), fr.cond.pressure))
    return out



__all__ = ["Residual", "FitResult", "fit", "linearised_gains", "Evaluation", "evaluate", "gauge_reach"]
