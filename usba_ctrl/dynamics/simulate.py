"""Time integration of the dynamic model (docs/dynamics.md#integrators).

- :func:`cvodes_integrator`: CasADi's CVODES (BDF, adaptive, tolerances given), for reference
  runs and the energy checks.
- :func:`ros2_step` / :func:`fixed_step_simulator`: a fixed-step, linearly implicit Rosenbrock
  scheme (ROS2, second order, L-stable; Verwer et al. 1999) with the exact CasADi Jacobian,
  compiled with ``mapaccum`` into one function over many steps. Kelvin–Voigt damping on the
  short segments makes the model stiff (eigenvalues to ~7·10⁴ 1/s at the defaults), which rules
  out explicit schemes at a useful step; ROS2 costs one Jacobian, one sparse LU pair and two
  right-hand sides per step, no Newton iteration. ROS2 keeps its order with any matrix in place
  of the Jacobian (a W-method); the one used carries the contact penalty's stiffness whenever the
  tip is near the plane (``DynamicModel.jac_w``), else a step that enters contact treats the
  penalty explicitly and the tip chatters on the plane.
"""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import casadi as ca
import numpy as np

from .analysis import static_rest_state
from .model import OUTPUT_NAMES, DynamicModel, build_model, dynamic_param_vector

ROS2_GAMMA = 1.0 + 1.0 / math.sqrt(2.0)
DEFAULT_DT = 5e-3
"""Fixed step [s]: at the defaults the tip after a 10 kPa step is within 2e-5 m of CVODES at rtol 1e-8."""


def cvodes_integrator(model: DynamicModel, dt: float, *, rtol: float = 1e-8, atol: float = 1e-10,
                      extra: ca.SX | None = None) -> ca.Function:
    """CVODES over one interval ``dt`` [s] with ``u`` held: ``(x0, p=[u; p]) → xf``."""
    x = ca.SX.sym("x", model.nx)
    up = ca.SX.sym("up", 1 + model.np)
    ode = model.f(x, up[0], up[1:])
    return ca.integrator("usba_cvodes", "cvodes", {"x": x, "p": up, "ode": ode}, 0.0, dt,
                         {"reltol": rtol, "abstol": atol, "max_num_steps": 200000})


def energy_integrator(model: DynamicModel, dt: float, *, rtol: float = 1e-10, atol: float = 1e-12) -> ca.Function:
    """CVODES on the state augmented by ``W = ∫P_nc dt``, the work of every force the energy ``E`` does not hold.

    ``(x0=[x; 0], p=[u; p]) → xf=[x; W]``: ``E(x) − W`` is constant along an exact solution, so its
    drift measures the integration error alone (docs/dynamics.md#energy).
    """
    x = ca.SX.sym("x", model.nx)
    w = ca.SX.sym("w")
    up = ca.SX.sym("up", 1 + model.np)
    _, p_nc = model.energy(x, up[0], up[1:])
    ode = ca.vertcat(model.f(x, up[0], up[1:]), p_nc)
    return ca.integrator("usba_energy_int", "cvodes", {"x": ca.vertcat(x, w), "p": up, "ode": ode}, 0.0, dt,
                         {"reltol": rtol, "abstol": atol, "max_num_steps": 500000})


@functools.cache
def _jacobian_function(model: DynamicModel) -> ca.Function:
    x = ca.SX.sym("x", model.nx)
    u = ca.SX.sym("u")
    p = ca.SX.sym("p", model.np)
    return ca.Function("usba_dyn_jac", [x, u, p], [model.f(x, u, p), model.jac_w(x, u, p)])


@functools.cache
def ros2_step(model: DynamicModel, dt: float) -> ca.Function:
    """One ROS2 step ``(x, u, p) → x⁺`` of length ``dt`` [s] (``u`` held over the step)."""
    x = ca.MX.sym("x", model.nx)
    u = ca.MX.sym("u")
    p = ca.MX.sym("p", model.np)
    f0, J = _jacobian_function(model)(x, u, p)
    W = ca.MX.eye(model.nx) - ROS2_GAMMA * dt * J
    k1 = ca.solve(W, f0, "qr")
    f1 = model.f(x + dt * k1, u, p)
    k2 = ca.solve(W, f1 - 2 * k1, "qr")
    xn = x + dt * (1.5 * k1 + 0.5 * k2)
    return ca.Function("usba_ros2", [x, u, p], [xn], ["x", "u", "p"], ["xn"])


@functools.cache
def fixed_step_simulator(model: DynamicModel, dt: float, steps: int) -> ca.Function:
    """``steps`` ROS2 steps in one call: ``(x0, U[1×steps], p) → X[nx×steps]`` (the state after each step)."""
    step = ros2_step(model, dt)
    x = ca.MX.sym("x", model.nx)
    u = ca.MX.sym("u")
    p = ca.MX.sym("p", model.np)
    acc = ca.Function("usba_ros2_acc", [x, u, p], [step(x, u, p)]).mapaccum("usba_ros2_many", steps, [0], [0])
    return acc


def simulate(model: DynamicModel, x0: np.ndarray, u: np.ndarray, p: np.ndarray, dt: float = DEFAULT_DT,
             method: str = "ros2", **opts) -> np.ndarray:
    """States after each of ``len(u)`` steps of ``dt`` [s] with the command ``u[k]`` held over step ``k``.

    ``method``: ``"ros2"`` (fixed step) or ``"cvodes"`` (``opts``: ``rtol``, ``atol``).
    Returns an array ``(len(u) + 1) × nx`` starting with ``x0``.
    """
    u = np.asarray(u, dtype=float).ravel()
    if method == "ros2":
        sim = fixed_step_simulator(model, float(dt), len(u))
        X = np.asarray(sim(x0, u.reshape(1, -1), p))
        return np.vstack([np.asarray(x0, dtype=float)[None, :], X.T])
    if method == "cvodes":
        F = cvodes_integrator(model, dt, **opts)
        out = [np.asarray(x0, dtype=float)]
        for uk in u:
            out.append(np.asarray(F(x0=out[-1], p=np.concatenate([[uk], p]))["xf"]).ravel())
        return np.vstack(out)
    raise ValueError(f"unknown method {method!r} (ros2, cvodes)")


class SimulatedPlant:
    """The dynamic model as a plant: ``substeps`` ROS2 steps per sample of ``dt`` [s] under a held command.

    Built from ``act`` under ``cond`` with ``n`` segments and the transport ``delay`` [s] (Padé, order
    3), ``overrides`` of :data:`usba_ctrl.dynamics.model.DYN_NAMES` (SI); it starts at rest at
    ``start_pressure`` [Pa] (:func:`usba_ctrl.dynamics.analysis.static_rest_state`). :attr:`x` is the
    state; :meth:`output` reads one of :data:`usba_ctrl.dynamics.model.OUTPUT_NAMES`.
    """

    def __init__(self, act, cond, start_pressure: float, *, n: int, delay: float = 0.0,
                 overrides: dict[str, float] | None = None, dt: float = 0.01, substeps: int = 2) -> None:
        self.model = build_model(n, delay)
        cond = replace(cond, pressure=float(start_pressure))
        self.p = dynamic_param_vector(act, cond, overrides=overrides)
        self.x = static_rest_state(self.model, act, self.p, cond).x
        self.dt = float(dt)
        self.substeps = int(substeps)
        self._step = ros2_step(self.model, self.dt / self.substeps)

    @property
    def pressure(self) -> float:
        """The chamber pressure [Pa]."""
        return float(self.x[self.model.pressure_index])

    def output(self, name: str) -> float:
        """The output ``name`` (SI) of the present state."""
        return float(np.asarray(self.model.outputs(self.x, 0.0, self.p)).ravel()[OUTPUT_NAMES.index(name)])

    def advance(self, u: float) -> None:
        """One sample ``dt`` under the command ``u`` [Pa]."""
        for _ in range(self.substeps):
            self.x = np.asarray(self._step(self.x, u, self.p)).ravel()
