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

from ..model.actuator import Actuator
from ..model.effects import REGISTRY
from ..model.equilibrium import Condition, Equilibrium
from ..model.rod import N_PARAMS, PARAM_NAMES, param_vector, rod_function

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


def sensitivity_function(contact: bool) -> ca.Function:
    """``(u, c[, dy]) → (y, dy/dc)`` for a converged state (``u`` = ``[μ0]`` or ``[μ0, R]``), every column."""
    return sensitivity_columns_function(contact, param_names())


def sensitivities(act: Actuator, cond: Condition, eq: Equilibrium) -> tuple[np.ndarray, np.ndarray]:
    """Outputs :data:`OUTPUTS` of the rod state ``eq`` and their Jacobian ``(5, n_params)``.

    ``eq`` must be a rod equilibrium of ``act`` under ``cond`` (its ``unknowns`` are used).
    """
    c = param_vector(act, cond)
    if eq.in_contact:
        y, jac = sensitivity_function(True)(np.array(eq.unknowns[:2]), c, cond.contact_dy)
    else:
        y, jac = sensitivity_function(False)(np.array(eq.unknowns[:1]), c)
    return np.asarray(y).ravel(), np.asarray(jac)


@functools.lru_cache(maxsize=None)
def sensitivity_columns_function(contact: bool, columns: tuple[str, ...]) -> ca.Function:
    """``(u, c[, dy]) → (y, dy/dc[:, columns])``: outputs :data:`OUTPUTS` and their selected sensitivities.

    Differentiating only with respect to the columns a fit needs keeps the call cheap.
    """
    c = ca.SX.sym("c", N_PARAMS)
    sel = ca.vertcat(*[c[param_index(name)] for name in columns])
    rod = rod_function()
    if contact:
        u = ca.SX.sym("u", 2)
        dy = ca.SX.sym("dy")
        out = rod(u, c)
        r = ca.vertcat(out[0], out[2] - dy)
        y = ca.vertcat(out[1], out[2], out[3], out[4], u[1])
    else:
        u = ca.SX.sym("u", 1)
        out = rod(ca.vertcat(u, 0), c)
        r = out[0]
        y = ca.vertcat(out[1], out[2], out[3], out[4], 0)
    total = ca.jacobian(y, sel) - ca.jacobian(y, u) @ ca.solve(ca.jacobian(r, u), ca.jacobian(r, sel))
    ins = [u, c, dy] if contact else [u, c]
    return ca.Function("sensitivity_columns", ins, [y, total])
