"""The controllers' prediction model, reduced from the dynamic model (docs/mpc.md#the-prediction-model).

::

    u ──► Padé(T) ──► Ṗ = (u_d − P)/τ ──► g(P) ──► ÿ = ω²(g(P) − y) − 2ζω ẏ ──► y

- :func:`static_map`: ``g``, the task's output (tip height, or contact force, 0 before the touch) on
  the static model's loading path every 1 kPa; :func:`smooth_table` rounds its kinks by softplus so
  that an NLP has exact second derivatives; :func:`rising_branch` is the part a controller works on.
- :func:`slow_mode`: ``(ω, ζ)`` of the slowest mechanical eigenvalue of the dynamic model linearised at
  the operating point (:func:`usba_ctrl.dynamics.analysis.linearise`). Morison drag is quadratic,
  so it does not damp the linearised mode; :func:`fit_mode` fits ``(ω, ζ)`` instead to the nominal
  plant's own response to a pressure step of the task's amplitude, where the drag acts.
- :func:`map_gain_uncertainty`: how far the slope of ``g`` moves when ``EI`` is off by a declared
  fraction (static model only), the input of the MPC's limit back-off.

Everything here is computed on the nominal actuator: no plant the controllers are tested on
enters it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
from scipy.optimize import least_squares

from ..dynamics.analysis import DynamicEquilibrium, MechanicalLinearisation, linearise, static_rest_state
from ..dynamics.model import DEFAULT_N, OUTPUT_NAMES, DynamicModel, build_model, dynamic_param_vector
from ..dynamics.simulate import DEFAULT_DT, fixed_step_simulator
from ..model.actuator import Actuator
from ..solvers.solve import solve_sweep

MAP_STEP = 1000.0
"""[Pa]: the static map's table spacing."""


@dataclass(frozen=True)
class ReducedModel:
    """The prediction model (SI): the static map's table, the mode ``(ω, ζ)``, the pressure loop.

    ``pressures`` [Pa] and ``outputs`` (the task's unit) tabulate ``g``; ``tau`` [s] is the
    pressure lag, ``delay`` [s] the transport delay (Padé of order ``pade_order``).
    """

    pressures: np.ndarray
    outputs: np.ndarray
    omega: float
    zeta: float
    tau: float
    delay: float
    pade_order: int
    output_name: str


def static_map(act: Actuator, task, p_max: float, step: float = MAP_STEP) -> tuple[np.ndarray, np.ndarray]:
    """The task's output every ``step`` [Pa] from 0 along the loading path, up to ``p_max`` or the
    last pressure with a state (a contact row before the touch counts as output 0)."""
    grid = np.arange(0.0, p_max + step / 2, step)
    out = []
    for res in solve_sweep(act, [task.condition(float(P)) for P in grid]):
        if isinstance(res, Exception):
            if any(v != 0 for v in out):
                break
            out.append(0.0)
            continue
        out.append(task.measure(res))
    return grid[:len(out)], np.array(out)


def rising_branch(outputs: np.ndarray, output_max: float | None = None) -> int:
    """The number of table rows on the map's first rising branch: up to its first maximum, and no
    further than the first row past ``output_max`` (the range a controller guarding that value
    works in; beyond the maximum the map falls back, e.g. a free tip curling over)."""
    rise = np.diff(outputs)
    started = np.cumsum(rise > 0) > 0
    falls = np.nonzero(started & (rise < 0))[0]
    end = int(falls[0]) + 1 if falls.size else outputs.size
    if output_max is not None:
        past = np.nonzero(outputs[:end] > output_max)[0]
        if past.size:
            end = int(past[0]) + 1
    return end


def inverse_table(pressures: np.ndarray, outputs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(outputs, pressures)`` of the rising branch, strictly increasing in the output, for
    ``np.interp(target, *inverse_table(...))``: the static inverse (the lowest pressure of a target)."""
    end = rising_branch(outputs)
    y, P = outputs[:end], pressures[:end]
    first = int(np.nonzero(y > y[0])[0][0]) - 1 if np.any(y > y[0]) else 0  # the last row at the start value
    y, P = y[first:], P[first:]
    keep = np.concatenate([[True], np.diff(y) > 0])
    return y[keep], P[keep]


def map_gain_uncertainty(act: Actuator, task, p_max: float, output_max: float, ei_rel: float = 0.2,
                         step: float = MAP_STEP) -> float:
    """The largest change of the static map's slope [unit/Pa] when ``EI`` is off by ``±ei_rel``, over the
    rising branch up to ``output_max`` (:func:`rising_branch`) where the nominal output is positive.

    An absolute slope, not a ratio: where the map's slope nears zero its relative change does not
    stay finite, while ``|Δy_true − Δŷ| ≤ δ·|ΔP|`` bounds the error of a predicted change by the
    pressure change at any slope.
    """
    P, y = static_map(act, task, p_max, step)
    end = rising_branch(y, output_max)
    slope = np.diff(y[:end]) / np.diff(P[:end])
    worst = 0.0
    for f in (1.0 - ei_rel, 1.0 + ei_rel):
        P2, y2 = static_map(replace(act, ei=act.ei * f), task, p_max, step)
        n = min(end, P2.size)
        s2 = np.diff(y2[:n]) / np.diff(P2[:n])
        rows = (y[1:n] > 0) & (y[:n - 1] > 0)
        if np.any(rows):
            worst = max(worst, float(np.max(np.abs(s2[rows] - slope[:n - 1][rows]))))
    return worst


def smooth_table(pressures: np.ndarray, values: np.ndarray, P: ca.SX, width: float) -> ca.SX:
    """The piecewise-linear interpolant of the table with its kinks rounded over ``width`` [Pa] (SX).

    ``g(P) = g_0 + s_0 (P − P_0) + Σ_i (s_i − s_{i−1})·softplus_w(P − P_i)``, exact between knots
    away from them; smooth, so the NLP has exact second derivatives.
    """
    slopes = np.diff(values) / np.diff(pressures)
    g = values[0] + slopes[0] * (P - pressures[0])
    for i in range(1, slopes.size):
        dz = (P - pressures[i]) / width
        g = g + (slopes[i] - slopes[i - 1]) * width * ca.log1p(ca.exp(-ca.fabs(dz))) + \
            (slopes[i] - slopes[i - 1]) * ca.fmax(P - pressures[i], 0)
    return g


def operating_point(act: Actuator, task, pressure: float, n: int = DEFAULT_N,
                    delay: float = 0.0) -> tuple[DynamicModel, np.ndarray, DynamicEquilibrium]:
    """The dynamic model (``n`` segments, ``delay``), its parameters and its rest state for ``task`` at
    ``pressure`` [Pa] (:func:`usba_ctrl.dynamics.analysis.static_rest_state`)."""
    cond = task.condition(float(pressure))
    model = build_model(n, delay)
    p = dynamic_param_vector(act, cond)
    return model, p, static_rest_state(model, act, p, cond)


def slow_mode(lin: MechanicalLinearisation) -> tuple[float, float]:
    """``(ω, ζ)`` of the eigenvalue of ``lin.A`` nearest zero: ``ω = |λ|``, ``ζ = −Re λ/|λ|``."""
    lam = np.linalg.eigvals(lin.A)
    slow = lam[np.argmin(np.abs(lam))]
    omega = float(abs(slow))
    return omega, float(-slow.real / omega)


def reduced_model(act: Actuator, task, target_pressure: float, *, delay: float = 0.0, pade_order: int = 3,
                  p_max: float | None = None, n: int = 16) -> ReducedModel:
    """The reduced model of ``task`` for ``act``, its mode linearised at ``target_pressure`` [Pa]."""
    p_max = act.p_max_or_default if p_max is None else p_max
    grid, values = static_map(act, task, p_max)
    model, p, d = operating_point(act, task, target_pressure, n)
    omega, zeta = slow_mode(linearise(model, p, d.x, task.name))
    return ReducedModel(grid, values, omega, zeta, act.pressure_tau_or_default, float(delay), pade_order, task.name)


SETTLED_TAUS = 4.0
"""The free oscillation is fitted from ``delay + SETTLED_TAUS·τ`` on, once the pressure is within 2 % of its end."""


@dataclass(frozen=True)
class ModeFit:
    """``(ω, ζ)`` fitted to the free oscillation of a step response about the static map, the start (the
    linearised mode), the fit's RMS residual, the oscillation's size at the window's start (SI), and
    the response (``time``, ``output``, ``pressure``) with the window's first index."""

    omega: float
    zeta: float
    start: tuple[float, float]
    rms: float
    amplitude: float
    time: np.ndarray
    output: np.ndarray
    pressure: np.ndarray
    window: int


def fit_mode(act: Actuator, task, red: ReducedModel, p_start: float, p_end: float, duration: float, *,
             n: int = DEFAULT_N, dt: float = DEFAULT_DT) -> ModeFit:
    """Fit ``(ω, ζ)`` to the nominal dynamic model's response to a command step ``p_start → p_end`` [Pa]
    (from rest, through its pressure loop and ``red.delay``) over ``duration`` [s].

    Once the pressure has settled (``t ≥ delay + 4τ``) the output rings freely about the static map:
    ``y − g(P) = e^{−ζω t}(a cos ω_d t + b sin ω_d t)``, ``ω_d = ω√(1 − ζ²)``, fitted by least
    squares (``a``, ``b`` linear, ``ω``, ``ζ`` from the linearised mode at ``p_end``). The step is the
    task's, so the amplitude-dependent Morison drag is in the fitted ``ζ``.
    """
    model, p, d = operating_point(act, task, p_start, n, red.delay)
    steps = int(round(duration / dt))
    X = np.asarray(fixed_step_simulator(model, dt, steps)(d.x, np.full((1, steps), float(p_end)), p))
    X = np.hstack([d.x[:, None], X])
    y = np.asarray(model.outputs.map(steps + 1)(X, 0.0, p))[OUTPUT_NAMES.index(task.name)]
    P = X[model.pressure_index]
    t = np.arange(steps + 1) * dt
    m_end, p_end_vec, d_end = operating_point(act, task, p_end, n)
    start = slow_mode(linearise(m_end, p_end_vec, d_end.x, task.name))
    k0 = int(np.searchsorted(t, red.delay + SETTLED_TAUS * red.tau))
    if steps + 1 - k0 < 20:
        raise ValueError(f"fit_mode: {duration:g} s leaves no free oscillation after the pressure settles")
    tt = t[k0:] - t[k0]
    e = y[k0:] - np.interp(P[k0:], red.pressures, red.outputs)

    def basis(z):
        omega, zeta = float(np.exp(z[0])), float(z[1])
        wd = omega * np.sqrt(max(1.0 - zeta ** 2, 1e-12))
        env = np.exp(-zeta * omega * tt)
        return np.column_stack([env * np.cos(wd * tt), env * np.sin(wd * tt), np.ones_like(tt)])

    def resid(z):
        B = basis(z)
        coef, *_ = np.linalg.lstsq(B, e, rcond=None)
        return B @ coef - e

    sol = least_squares(resid, [np.log(start[0]), max(start[1], 1e-3)], bounds=([-np.inf, 0.0], [np.inf, 0.99]),
                        x_scale=[0.05, 0.01])
    coef, *_ = np.linalg.lstsq(basis(sol.x), e, rcond=None)
    return ModeFit(float(np.exp(sol.x[0])), float(sol.x[1]), start, float(np.sqrt(np.mean(sol.fun ** 2))),
                   float(np.hypot(coef[0], coef[1])), t, y, P, k0)
