"""Equilibria, linearisation and natural frequencies of the dynamic model (docs/dynamics.md)."""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np
from scipy.linalg import eig

from ..errors import ConvergenceError, NoSolutionError
from ..model.actuator import Actuator
from ..model.equilibrium import Condition
from ..solvers.solve import solve_condition
from .model import OUTPUT_NAMES, DynamicModel, state_from_shape


@functools.cache
def _force_functions(model: DynamicModel) -> ca.Function:
    """``(r, P, p) → (F(r), ∂F/∂r)`` at rest with the chamber at ``P`` (the delay states settled)."""
    n = model.n
    r = ca.SX.sym("r", 2 * n)
    P = ca.SX.sym("P")
    p = ca.SX.sym("p", model.np)
    z = ca.SX(model.n_pade, 1)
    if model.n_pade:
        A, B, _, _ = model.pade
        z = -ca.mtimes(ca.DM(np.linalg.solve(A, B)), P)
    x = ca.vertcat(r, ca.SX(2 * n, 1), z, P)
    f, _ = model.forces(x, P, p)
    return ca.Function("usba_static", [r, P, p], [f, ca.jacobian(f, r)])


@dataclass(frozen=True)
class DynamicEquilibrium:
    """A rest state of the dynamic model: the state ``x``, its outputs and the Newton record."""

    x: np.ndarray
    tip_x: float
    tip_y: float
    tip_angle: float
    force: float
    iterations: int
    residual: float


def equilibrium(model: DynamicModel, p: np.ndarray, pressure: float, x0: np.ndarray, *,
                tol: float = 1e-12, max_iter: int = 60) -> DynamicEquilibrium:
    """Newton on the nodal forces ``F(r) = 0`` from the node positions of ``x0``.

    ``tol`` bounds the largest nodal force relative to ``EA`` (or, with that force under 1e-8·EA,
    the Newton step falls below 1e-14·l0 or no fraction of it down to 1/1024 lowers the force: the
    rounding floor, which a stiff contact penalty lifts above ``tol``); damped Newton (halving) keeps the residual falling. Raises
    :class:`ConvergenceError` if it does not converge.
    """
    fun = _force_functions(model)
    n = model.n
    r = np.array(x0[:2 * n], dtype=float)
    scale = float(p[4])  # EA
    res = np.inf
    for it in range(max_iter):  # noqa: B007 (the count is reported after the loop)
        f, J = fun(r, pressure, p)
        f = np.asarray(f).ravel()
        res = float(np.max(np.abs(f))) / scale
        if res < tol:
            break
        step = np.linalg.solve(np.asarray(J), -f)
        if np.max(np.abs(step)) < 1e-14 * float(p[0]) and res < 1e-8:
            break  # at the rounding floor (a stiff contact penalty lifts it above tol)
        t = 1.0
        while True:
            f_new = np.asarray(fun(r + t * step, pressure, p)[0]).ravel()
            decreased = np.max(np.abs(f_new)) < (1 - 1e-4 * t) * np.max(np.abs(f))
            if decreased or t < 1e-3:
                break
            t /= 2
        if not decreased and res < 1e-8:
            break  # no step along Newton's direction lowers the residual: its rounding noise (a stiff penalty)
        r = r + t * step
    else:
        raise ConvergenceError(f"dynamic equilibrium: Newton did not converge (residual {res:.2e})")
    x = np.array(x0, dtype=float)
    x[:2 * n] = r
    x[2 * n:4 * n] = 0.0
    if model.n_pade:
        A, B, _, _ = model.pade
        x[4 * n:4 * n + model.n_pade] = -np.linalg.solve(A, B[:, 0] * pressure)
    x[-1] = pressure
    y = np.asarray(model.outputs(x, pressure, p)).ravel()
    return DynamicEquilibrium(x, float(y[0]), float(y[1]), float(y[2]), float(y[3]), it, res)


def static_rest_state(model: DynamicModel, act: Actuator, p: np.ndarray, cond: Condition) -> DynamicEquilibrium:
    """The rest state under ``cond`` by :func:`equilibrium` from the static model's state there (the free
    state where the static contact solve finds no touch: a tip just at, or short of, the plane)."""
    try:
        eq = solve_condition(act, cond)
    except NoSolutionError:
        if cond.contact_dy is None:
            raise
        eq = solve_condition(act, replace(cond, contact_dy=None))
    x0 = state_from_shape(model, act, eq.s_ref, eq.x, eq.y, cond.pressure)
    return equilibrium(model, p, cond.pressure, x0)


def natural_frequencies(model: DynamicModel, p: np.ndarray, x_eq: np.ndarray, count: int = 3,
                        pressure: float = 0.0, kind: str = "bending") -> np.ndarray:
    """The lowest ``count`` undamped natural frequencies [rad/s] about the rest state ``x_eq``.

    CasADi linearises ``ẋ = f``: with ``q`` the node positions, ``q̈ = −M⁻¹K q`` where
    ``M⁻¹K = −∂(accel)/∂q`` (the mass matrix is inside ``f``); the frequencies are the square
    roots of its eigenvalues. Damping and drag must be off (``η = 0``, no water) for the modes to
    be the undamped ones. About the straight rod (along x) bending and stretching decouple:
    ``kind="bending"`` keeps the modes whose motion is mostly transverse (y), ``"axial"`` the
    others, ``"all"`` every mode.
    """
    n = model.n
    x = ca.SX.sym("x", model.nx)
    acc = model.f(x, pressure, ca.DM(p))[2 * n:4 * n]
    jac = ca.Function("usba_stiffness", [x], [ca.jacobian(acc, x[:2 * n])])
    mk = -np.asarray(jac(x_eq))
    lam, vec = eig(mk)
    lam, vec = np.real(lam), np.real(vec)
    transverse = np.linalg.norm(vec[1::2], axis=0) > np.linalg.norm(vec[0::2], axis=0)
    keep = lam > 0
    if kind == "bending":
        keep &= transverse
    elif kind == "axial":
        keep &= ~transverse
    elif kind != "all":
        raise ValueError(f"unknown kind {kind!r}")
    return np.sqrt(np.sort(lam[keep])[:count])


@dataclass(frozen=True)
class MechanicalLinearisation:
    """The mechanical part of the dynamic model linearised at a rest state, driven by the chamber pressure.

    ``ẋ_m = A x_m + B δP``, ``δy = C x_m + D δP`` with ``x_m`` the node positions and velocities
    (``4n`` states), ``δP`` the chamber pressure's deviation [Pa] and ``y`` the output ``output``
    (one of :data:`usba_ctrl.dynamics.model.OUTPUT_NAMES`, SI). The pressure loop (Padé delay and lag)
    is not in it: it is linear and known, and composes in series.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float
    output: str
    pressure: float

    @property
    def static_gain(self) -> float:
        """``dy/dP`` at rest: ``D − C A⁻¹ B`` [unit/Pa]."""
        return float(self.D - self.C @ np.linalg.solve(self.A, self.B))


def linearise(model: DynamicModel, p: np.ndarray, x_eq: np.ndarray, output: str) -> MechanicalLinearisation:
    """CasADi's exact Jacobians of the mechanical ODE and of ``output`` at the rest state ``x_eq``."""
    if output not in OUTPUT_NAMES:
        raise ValueError(f"unknown output {output!r} (known: {', '.join(OUTPUT_NAMES)})")
    n = model.n
    x = ca.SX.sym("x", model.nx)
    pressure = float(x_eq[model.pressure_index])
    mech, P = x[:4 * n], x[model.pressure_index]
    f = model.f(x, pressure, ca.DM(p))[:4 * n]
    y = model.outputs(x, pressure, ca.DM(p))[OUTPUT_NAMES.index(output)]
    jac = ca.Function("usba_mech_lin", [x], [ca.jacobian(f, mech), ca.jacobian(f, P), ca.jacobian(y, mech),
                                              ca.jacobian(y, P)])
    A, B, C, D = (np.asarray(v) for v in jac(x_eq))
    return MechanicalLinearisation(A, B.ravel(), C.ravel(), float(D.ravel()[0]), output, pressure)
