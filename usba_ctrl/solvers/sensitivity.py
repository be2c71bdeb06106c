"""Exact sensitivities of a converged rod state to every parameter, by the implicit function theorem.

For residual ``r(u, c) = 0`` and outputs ``y(u, c)``: ``dy/dc = ∂y/∂c − ∂y/∂u · (∂r/∂u)⁻¹ · ∂r/∂c``,
with every partial derivative from CasADi's algorithmic differentiation. The outputs are
:data:`OUTPUTS`; the columns are the entries of the rod's parameter vector (:func:`param_names`),
so ``d tip_y / d pressure`` or ``d force / d ei`` are one lookup.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from ..compiled import numeric
from ..model.actuator import Actuator
from ..model.effects import REGISTRY
from ..model.equilibrium import Condition, Equilibrium
from ..model.rod import N_PARAMS, PARAM_NAMES, param_vector, rod_tangent_function

OUTPUTS = ("tip_x", "tip_y", "tip_angle", "length", "force")


def param_names() -> tuple[str, ...]:
    """Names of the columns of :func:`sensitivities`: the rod parameters, then effect symbols."""
    return PARAM_NAMES + tuple(p.symbol for e in REGISTRY.values() for p in e.params)


def param_index(name: str) -> int:
    """Column of parameter ``name`` (e.g. ``"ei"``, ``"ea"``, ``"pressure"``, ``"w"``)."""
    names = param_names()
    if name not in names:
        raise ValueError(f"unknown parameter {name!r} (known: {', '.join(names)})")
    return names.index(name)


def sensitivities(act: Actuator, cond: Condition, eq: Equilibrium) -> tuple[np.ndarray, np.ndarray]:
    """Outputs :data:`OUTPUTS` of the rod state ``eq`` and their Jacobian ``(5, n_params)``.

    ``eq`` must be a rod equilibrium of ``act`` under ``cond`` (its ``unknowns`` are used).
    """
    return state_sensitivities(act, cond, eq.unknowns, eq.in_contact, param_names())


def state_sensitivities(act: Actuator, cond: Condition, unknowns, contact: bool,
                        columns: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Outputs :data:`OUTPUTS` of a converged rod state (``unknowns`` ``[μ0(, R)]``) and their
    Jacobian in ``columns`` (names of :func:`param_names`), from the compiled function."""
    c = param_vector(act, cond)
    if contact:
        y, jac = numeric(sensitivity_columns_function, True, columns)(np.array(unknowns[:2]), c, cond.contact_dy)
    else:
        y, jac = numeric(sensitivity_columns_function, False, columns)(np.array(unknowns[:1]), c)
    return y.ravel(), jac


@functools.cache
def sensitivity_columns_function(contact: bool, columns: tuple[str, ...]) -> ca.Function:
    """``(u, c[, dy]) → (y, dy/dc[:, columns])``: outputs :data:`OUTPUTS` and their selected sensitivities.

    Differentiating only with respect to the columns a fit needs keeps the call cheap. The
    partial derivatives come from the rod's forward sensitivities (:func:`rod_tangent_function`),
    so the function compiles to a small loop (:func:`usba_ctrl.compiled.numeric`).
    """
    nu = 2 if contact else 1
    u, c = ca.MX.sym("u", nu), ca.MX.sym("c", N_PARAMS)
    out, d = rod_tangent_function(contact, tuple(param_index(name) for name in columns))(u, c)
    # outputs tip x, y, angle, length, force and the residual r = [μ_tip(, y_tip − Δy)]
    rows_y = [1, 2, 3, 4]
    y = ca.vertcat(*[out[i] for i in rows_y], u[1] if contact else 0)
    dy_all = ca.vertcat(*[d[i, :] for i in rows_y],
                        ca.horzcat(0, 1, ca.MX(1, len(columns))) if contact else ca.MX(1, nu + len(columns)))
    dr_all = ca.vertcat(d[0, :], d[2, :]) if contact else d[0:1, :]
    dr_du, dr_dc = dr_all[:, :nu], dr_all[:, nu:]
    if contact:
        a, b, cc_, dd = dr_du[0, 0], dr_du[0, 1], dr_du[1, 0], dr_du[1, 1]
        inv = ca.vertcat(ca.horzcat(dd, -b), ca.horzcat(-cc_, a)) / (a * dd - b * cc_)
    else:
        inv = 1 / dr_du
    total = dy_all[:, nu:] - ca.mtimes(dy_all[:, :nu], ca.mtimes(inv, dr_dc))
    if contact:
        dy = ca.MX.sym("dy")
        return ca.Function("sensitivity_columns", [u, c, dy], [y, total])
    return ca.Function("sensitivity_columns", [u, c], [y, total])
