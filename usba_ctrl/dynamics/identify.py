"""Identification of the dynamic parameters (damping, drag) from a logged step response.

The step log (docs/log-format.md#the-step-response-log) holds ``time_s, pressure_kpa, tip_x_mm,
tip_y_mm`` at a uniform sample time: the commanded pressure and the measured tip. The model
starts at rest at the first row's pressure and is driven by the logged command through its
pressure dynamics; the fit is a Levenberg–Marquardt least squares on the tip positions whose
Jacobian is CasADi's exact forward derivative through every fixed-step (ROS2) step. Intervals are
the linearised 95 % ones, ``±1.96·σ̂·√diag((JᵀJ)⁻¹)`` with ``σ̂`` from the residuals.

Starts are the documented defaults of the ``[dynamics]`` table (or the actuator file's values),
never a log's or a truth's; each parameter moves in units of its default (log-free, bounded by its
table limits).
"""

from __future__ import annotations

import csv
import functools
import io
import math
import os
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import UsageError
from ..io_text import read_user_text
from ..model.actuator import Actuator
from ..model.equilibrium import Condition
from ..output.atomic import write_text_atomic
from .analysis import equilibrium
from .model import DYN_NAMES, DynamicModel, build_model, dyn_index, dynamic_param_vector, straight_state
from .params import DYN_BY_SYMBOL, dyn_value
from .simulate import ros2_step

STEP_LOG_HEADER = ("time_s", "pressure_kpa", "tip_x_mm", "tip_y_mm")
FIT_PARAMS = {"damping": "damping", "cd_normal": "cd_normal", "cd_tangential": "cd_tangential"}
"""Fittable parameters: name in ``p`` → symbol of the ``[dynamics]`` table."""
UNIFORM_RTOL = 1e-6


@dataclass(frozen=True)
class StepLog:
    """A step response in SI: times [s], commanded pressure [Pa], tip x, y [m] (NaN: not measured)."""

    time: np.ndarray
    command: np.ndarray
    tip_x: np.ndarray
    tip_y: np.ndarray

    @property
    def dt(self) -> float:
        """The sample time [s]."""
        return float(self.time[1] - self.time[0])


def parse_step_log(text: str, name: str = "<step log>") -> StepLog:
    """Parse and validate a step log; every error is a one-line :class:`UsageError` naming the place."""
    rows = list(csv.reader(io.StringIO(text.lstrip("\ufeff"))))
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows or tuple(c.strip() for c in rows[0]) != STEP_LOG_HEADER:
        got = ",".join(rows[0]) if rows else "nothing"
        raise UsageError(f"{name}: line 1: the header must be {','.join(STEP_LOG_HEADER)} (got {got!r})")
    if len(rows) < 3:
        raise UsageError(f"{name}: a step log needs at least two data rows")
    data = np.full((len(rows) - 1, 4), np.nan)
    for i, row in enumerate(rows[1:]):
        line = i + 2
        if len(row) != 4:
            raise UsageError(f"{name}: line {line}: {len(row)} cells, expected 4")
        for j, cell in enumerate(row):
            cell = cell.strip()
            if cell == "":
                if j < 2:
                    raise UsageError(f"{name}: line {line}, column {j + 1} ({STEP_LOG_HEADER[j]}): empty")
                continue
            try:
                v = float(cell)
            except ValueError:
                raise UsageError(f"{name}: line {line}, column {j + 1} ({STEP_LOG_HEADER[j]}): "
                                 f"{cell!r} is not a number") from None
            if not math.isfinite(v):
                raise UsageError(f"{name}: line {line}, column {j + 1} ({STEP_LOG_HEADER[j]}): {cell!r} is not finite")
            if j == 1 and v < 0:
                raise UsageError(f"{name}: line {line}, column 2 (pressure_kpa): must not be negative")
            data[i, j] = v
    t = data[:, 0]
    dt = np.diff(t)
    if np.any(dt <= 0):
        line = int(np.argmax(dt <= 0)) + 3
        raise UsageError(f"{name}: line {line}: time_s must increase")
    if np.max(np.abs(dt - dt[0])) > UNIFORM_RTOL * max(dt[0], abs(t[-1])):
        raise UsageError(f"{name}: the sample time must be uniform (from {dt.min():g} to {dt.max():g} s)")
    return StepLog(t - t[0], data[:, 1] * 1e3, data[:, 2] * 1e-3, data[:, 3] * 1e-3)


def read_step_log(path: str | os.PathLike[str]) -> StepLog:
    """Read a step log (:func:`parse_step_log`)."""
    return parse_step_log(read_user_text(path, "step log"), str(Path(path)))


def format_step_log(log: StepLog) -> str:
    """The CSV text of ``log`` in public units."""
    out = [",".join(STEP_LOG_HEADER)]
    for t, u, x, y in zip(log.time, log.command, log.tip_x, log.tip_y):
        cells = [repr(float(t)), repr(float(u * 1e-3))] + ["" if not np.isfinite(v) else repr(float(v * 1e3)) for v in (x, y)]
        out.append(",".join(cells))
    return "\n".join(out) + "\n"


def write_step_log(path: str | os.PathLike[str], log: StepLog) -> None:
    """Write ``log`` atomically."""
    write_text_atomic(path, format_step_log(log))


# ---------------------------------------------------------------- simulation along a log


@functools.cache
def _tip_trajectory(model: DynamicModel, dt: float, substeps: int, samples: int) -> ca.Function:
    """``(x0, U[1×samples−1], p) → tips[2×samples]``: the tip at every sample, ``substeps`` ROS2 steps apart."""
    step = ros2_step(model, dt / substeps)
    x = ca.MX.sym("x", model.nx)
    u = ca.MX.sym("u")
    p = ca.MX.sym("p", model.np)
    xn = x
    for _ in range(substeps):
        xn = step(xn, u, p)
    one = ca.Function("usba_sample", [x, u, p], [xn])
    many = one.mapaccum("usba_samples", samples - 1, [0], [0])
    x0 = ca.MX.sym("x0", model.nx)
    U = ca.MX.sym("U", 1, samples - 1)
    X = ca.horzcat(x0, many(x0, U, p))
    n = model.n
    return ca.Function("usba_tips", [x0, U, p], [X[2 * n - 2:2 * n, :]])


def rest_state(model: DynamicModel, act: Actuator, p: np.ndarray, pressure: float) -> np.ndarray:
    """The rest state at ``pressure`` (Newton from the straight rod, along a pressure ramp)."""
    x = straight_state(model, act, 0.0)
    for frac in np.linspace(0.0, 1.0, 1 + int(math.ceil(pressure / 2e3)))[1:] if pressure > 0 else [0.0]:
        x = equilibrium(model, p, frac * pressure, x).x
    if pressure == 0:
        x = equilibrium(model, p, 0.0, x).x
    return x


def simulate_log(act: Actuator, cond: Condition, log: StepLog, *, n: int = 16, substeps: int = 2,
                 overrides: dict[str, float] | None = None) -> np.ndarray:
    """The model's tip ``2 × samples`` [m] along ``log``'s command (rest at the first command)."""
    model = build_model(n, dyn_value(act.dynamics, "pressure_delay"))
    p = dynamic_param_vector(act, cond, overrides=overrides)
    x0 = rest_state(model, act, p, float(log.command[0]))
    traj = _tip_trajectory(model, log.dt, substeps, len(log.time))
    return np.asarray(traj(x0, log.command[:-1].reshape(1, -1), p))


def synthetic_step_log(act: Actuator, cond: Condition, truth: dict[str, float], *, step_kpa: float = 10.0,
                       duration: float = 4.0, dt: float = 0.01, noise_m: float = 2e-4, seed: int = 0,
                       n: int = 16) -> StepLog:
    """A step 0 → ``step_kpa`` at t = 0 simulated with ``truth`` (SI, names of ``p``) plus Gaussian tip noise."""
    t = np.arange(0.0, duration + dt / 2, dt)
    command = np.full(t.size, step_kpa * 1e3)
    command[0] = 0.0
    log = StepLog(t, command, np.zeros_like(t), np.zeros_like(t))
    tips = simulate_log(act, cond, log, n=n, overrides=truth)
    rng = np.random.default_rng(seed)
    return StepLog(t, command, tips[0] + noise_m * rng.standard_normal(t.size),
                   tips[1] + noise_m * rng.standard_normal(t.size))


# ---------------------------------------------------------------- the fit


@dataclass(frozen=True)
class DynamicFit:
    """Fitted values (SI) with their 95 % intervals, the start, the residual RMS and the iteration record."""

    values: dict[str, float]
    intervals: dict[str, tuple[float, float]]
    start: dict[str, float]
    rms_m: float
    iterations: int
    converged: bool


def fit_dynamic(act: Actuator, cond: Condition, log: StepLog, params: tuple[str, ...] = ("damping", "cd_normal"),
                *, n: int = 16, substeps: int = 2, max_iter: int = 30) -> DynamicFit:
    """Fit ``params`` (names in :data:`FIT_PARAMS`) to the tip positions of ``log`` by Levenberg–Marquardt.

    The Jacobian is CasADi's exact derivative of the simulated tips with respect to the
    parameters. Each starts at the actuator file's value if given, else its documented default.
    """
    for name in params:
        if name not in FIT_PARAMS:
            raise UsageError(f"cannot fit {name!r} (fittable: {', '.join(FIT_PARAMS)})")
    model = build_model(n, dyn_value(act.dynamics, "pressure_delay"))
    p0 = dynamic_param_vector(act, cond)
    x0 = rest_state(model, act, p0, float(log.command[0]))
    traj = _tip_trajectory(model, log.dt, substeps, len(log.time))
    idx = [dyn_index(name) for name in params]
    table = [DYN_BY_SYMBOL[FIT_PARAMS[name]] for name in params]
    start = np.array([p0[i] for i in idx])
    scale = np.array([max(t.default, 1e-3) for t in table])
    lower = np.array([t.lower for t in table])
    upper = np.array([t.upper for t in table])

    theta = ca.MX.sym("theta", len(params))
    pm = ca.MX(ca.DM(p0))
    for k, i in enumerate(idx):
        pm[i] = theta[k] * scale[k]
    tips = traj(ca.DM(x0), ca.DM(log.command[:-1].reshape(1, -1)), pm)
    meas = np.vstack([log.tip_x, log.tip_y])
    mask = np.isfinite(meas)
    keep = mask.ravel(order="F")  # column-major, as ca.vec
    resid = ca.vec(tips)[np.flatnonzero(keep).tolist()] - ca.DM(meas.ravel(order="F")[keep])
    rj = ca.Function("usba_fit_rj", [theta], [resid, ca.jacobian(resid, theta)])

    z = start / scale
    lam = 1e-3
    r, J = (np.asarray(a) for a in rj(z))
    r = r.ravel()
    cost = float(r @ r)
    converged = False
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007 (the count is reported after the loop)
        A = J.T @ J
        g = J.T @ r
        while True:
            step = np.linalg.solve(A + lam * np.diag(np.diag(A) + 1e-12), -g)
            z_new = np.clip(z + step, lower / scale, upper / scale)
            r_new, J_new = (np.asarray(a) for a in rj(z_new))
            r_new = r_new.ravel()
            cost_new = float(r_new @ r_new)
            if cost_new < cost or lam > 1e8:
                break
            lam *= 10
        if cost_new >= cost:
            converged = True
            break
        rel = (cost - cost_new) / cost
        z, r, J, cost = z_new, r_new, J_new, cost_new
        lam = max(lam / 10, 1e-9)
        if rel < 1e-10 or np.max(np.abs(step)) < 1e-8:
            converged = True
            break
    dof = max(r.size - len(params), 1)
    sigma2 = cost / dof
    cov = sigma2 * np.linalg.inv(J.T @ J)
    sd = np.sqrt(np.diag(cov)) * scale
    values = {name: float(z[k] * scale[k]) for k, name in enumerate(params)}
    intervals = {name: (values[name] - 1.96 * sd[k], values[name] + 1.96 * sd[k]) for k, name in enumerate(params)}
    return DynamicFit(values, intervals, {name: float(start[k]) for k, name in enumerate(params)},
                      math.sqrt(cost / r.size), it, converged)


__all__ = ["StepLog", "parse_step_log", "read_step_log", "write_step_log", "format_step_log", "synthetic_step_log",
           "simulate_log", "fit_dynamic", "DynamicFit", "STEP_LOG_HEADER", "DYN_NAMES"]
