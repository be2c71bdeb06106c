"""The rod formulation (docs/model.md): the planar extensible elastica over reference arc length.

State along ``S ∈ [0, l0]``: ``(θ, x, y, μ)`` with ``μ`` the moment of the distal loads about the
section. The distal resultant ``n(S) = F_tip + q·(l0 − S)`` is known in closed form (dead loads),
so a free state has one unknown, the base value ``μ(0)``, and the residual ``μ(l0) = 0``; a
contact state adds the plane's reaction ``R`` and the residual ``y(l0) = Δy``.

Discretisation: classical fixed-step RK4 with :data:`N_STEPS` steps: unrolled in CasADi SX in
:func:`rod_function` (for symbolic use), a ``fold``/``mapaccum`` of the same step in the functions
that are compiled (:func:`rod_tangent_function`, :func:`rod_curve_function`). The
ODE is analytic in ``S``, so RK4 converges at fourth order. Measured against DOP853 shooting at
rtol 1e-13 on heavy type-1/type-2 cases, the worst tip error is 1.0e-8 m at 60 steps,
2.0e-9 m at 90, 6.3e-10 m at 120 and 4.0e-11 m at 240; 120 steps keep the rod within the 1e-8
relative agreement with the elliptic form at half the cost of 240 (``tests/test_forward.py`` holds
that measurement).

Parameter vector ``c`` (all SI), in the order of :data:`PARAM_NAMES`, followed by every effect's
parameters in registry order (inactive effects at their neutral values).
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from .actuator import Actuator
from .effects import REGISTRY, RodTerms, effect_vector, n_effect_params
from .equilibrium import Condition

N_STEPS = 120
PARAM_NAMES = ("l0", "e0", "a_in", "ei", "ea", "pressure", "fx", "fy", "gravity_dir", "gravity_on")
N_PARAMS = len(PARAM_NAMES) + n_effect_params()
OUTPUT_NAMES = ("mu_tip", "x_tip", "y_tip", "theta_tip", "length", "theta_base")


def rod_terms(c: ca.SX) -> tuple[RodTerms, dict[str, ca.SX]]:
    """The base model's terms, rewritten by every registered effect (symbolic in ``c``)."""
    named = {name: c[i] for i, name in enumerate(PARAM_NAMES)}
    terms = RodTerms(
        pressure=named["pressure"],
        ei=named["ei"],
        q=(ca.SX(0), ca.SX(0)),
        base_angle=lambda m0: 0,
        gauge_pressure=named["pressure"],
        gravity_dir=named["gravity_dir"],
        gravity_on=named["gravity_on"],
        tip_force=(named["fx"], named["fy"]),
    )
    k = len(PARAM_NAMES)
    for eff in REGISTRY.values():
        vals = tuple(c[k + j] for j in range(len(eff.params)))
        k += len(eff.params)
        terms = eff.apply(terms, vals)
    return terms, named


K_SIZE = 10  # the step's constants k, as _step_terms builds them


def _rhs(S: ca.SX, st: ca.SX, k: ca.SX) -> ca.SX:
    fp, mp, ei0, ea, l0, qx, qy, ftx, fty, taper = (k[i] for i in range(K_SIZE))
    ei = ei0 * (1 - taper * S / l0)
    th, _, _, mu = st[0], st[1], st[2], st[3]
    cth, sth = ca.cos(th), ca.sin(th)
    nx = ftx + qx * (l0 - S)
    ny = fty + qy * (l0 - S)
    stretch = 1 + (fp + nx * cth + ny * sth) / ea
    return ca.vertcat(stretch * (mp + mu) / ei, stretch * cth, stretch * sth,
                      -stretch * (cth * ny - sth * nx), stretch)


@functools.cache
def _rk4_step() -> ca.Function:
    """One RK4 step ``(st, S, h, k) → st⁺`` (the state first, as ``fold``/``mapaccum`` want it);
    calling it on SX expands it in C++, not Python."""
    st, S, h, k = ca.SX.sym("st", 5), ca.SX.sym("S"), ca.SX.sym("h"), ca.SX.sym("k", K_SIZE)
    k1 = _rhs(S, st, k)
    k2 = _rhs(S + h / 2, st + h / 2 * k1, k)
    k3 = _rhs(S + h / 2, st + h / 2 * k2, k)
    k4 = _rhs(S + h, st + h * k3, k)
    return ca.Function("rod_rk4_step", [st, S, h, k], [st + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])


def _step_starts(n_steps: int, h) -> ca.DM:
    """The reference arc length at the start of each step, a row for ``fold``/``mapaccum``."""
    return ca.DM(np.arange(n_steps)).T * h


@functools.cache
def rod_function(n_steps: int = N_STEPS) -> ca.Function:
    """``rod(z=[μ0, R], c) → [μ_tip, x_tip, y_tip, θ_tip, length, θ_base]`` (CasADi SX, steps unrolled)."""
    z = ca.SX.sym("z", 2)
    c = ca.SX.sym("c", N_PARAMS)
    k, st, h = _step_terms(c, z, n_steps)
    th0 = st[0]
    step = _rk4_step()
    for i in range(n_steps):
        st = step(st, i * h, h, k)
    out = ca.vertcat(st[3], st[1], st[2], st[0], st[4], th0)
    return ca.Function("rod", [z, c], [out], ["z", "c"], ["out"])


@functools.cache
def rod_curve_function(n_steps: int = N_STEPS) -> ca.Function:
    """``rod_curve(z, c) → (n_steps+1) × 6`` nodes ``[θ, x, y, μ, s, κ]`` from base to tip.

    The steps are a CasADi ``mapaccum`` of one RK4 step (the arithmetic of :func:`rod_function`),
    so the function compiles to a small loop (:func:`usba_ctrl.compiled.numeric`).
    """
    z_s, c_s = ca.SX.sym("z", 2), ca.SX.sym("c", N_PARAMS)
    k_s, st0_s, h_s = _step_terms(c_s, z_s, n_steps)
    setup = ca.Function("rod_curve_setup", [z_s, c_s], [k_s, st0_s, h_s])
    z, c = ca.MX.sym("z", 2), ca.MX.sym("c", N_PARAMS)
    k, st0, h = setup(z, c)
    states = _rk4_step().mapaccum(n_steps)(st0, _step_starts(n_steps, h), h, k)
    nodes = ca.horzcat(st0, states).T
    mp, ei, l0, taper = k[1], k[2], k[4], k[9]
    s_ref = ca.DM(np.linspace(0.0, 1.0, n_steps + 1)) * l0
    kappa = (mp + nodes[:, 3]) / (ei * (1 - taper * s_ref / l0))
    return ca.Function("rod_curve", [z, c], [ca.horzcat(nodes, kappa)], ["z", "c"], ["nodes"])


def _step_terms(c: ca.SX, z: ca.SX, n_steps: int) -> tuple[ca.SX, ca.SX, ca.SX]:
    """The RK4 step's constant vector ``k``, the base state ``[θ0, 0, 0, μ0, 0]`` and the step ``h``."""
    terms, p = rod_terms(c)
    fp = terms.pressure * p["a_in"]
    mp = fp * p["e0"]
    k = ca.vertcat(fp, mp, terms.ei, p["ea"], p["l0"], terms.q[0], terms.q[1],
                   terms.tip_force[0], terms.tip_force[1] - z[1], terms.taper)
    th0 = terms.base_angle(mp + z[0])
    return k, ca.vertcat(th0, 0, 0, z[0], 0), p["l0"] / n_steps


@functools.cache
def _rk4_sensitivity_step(n_dirs: int) -> ca.Function:
    """One RK4 step carrying the state's derivatives in ``n_dirs`` directions (forward sensitivities).

    ``(X, S, h, k, Dk) → X⁺`` with ``X = [st; vec(∂st/∂w)]`` and ``Dk = ∂k/∂w``: the same
    arithmetic as :func:`_rk4_step`, plus its directional derivatives.
    """
    X, S, h = ca.SX.sym("X", 5 * (1 + n_dirs)), ca.SX.sym("S"), ca.SX.sym("h")
    k, dk = ca.SX.sym("k", K_SIZE), ca.SX.sym("Dk", K_SIZE, n_dirs)
    st, d = X[:5], ca.reshape(X[5:], 5, n_dirs)
    nxt = _rk4_step()(st, S, h, k)
    dn = ca.jtimes(nxt, ca.vertcat(st, k), ca.vertcat(d, dk))
    return ca.Function("rod_rk4_sensitivity", [X, S, h, k, dk], [ca.vertcat(nxt, ca.vec(dn))])


@functools.cache
def rod_tangent_function(contact: bool, columns: tuple[int, ...] = (), n_steps: int = N_STEPS) -> ca.Function:
    """``(u, c) → (out, ∂out/∂[u; c[columns]])``: the rod's outputs and their exact derivatives.

    ``u`` is ``[μ0, R]`` (contact) or ``[μ0]`` (free, ``R = 0``); ``out`` as :func:`rod_function`.
    Built for compilation (:func:`usba_ctrl.compiled.numeric`): the steps are a CasADi ``fold``
    of one RK4 step with its forward sensitivities, so the generated C is a loop of a few
    kilobytes rather than every step unrolled; the numbers are those of :func:`rod_function`.
    """
    nu = 2 if contact else 1
    u_s, c_s = ca.SX.sym("u", nu), ca.SX.sym("c", N_PARAMS)
    w_s = ca.vertcat(u_s, *[c_s[i] for i in columns])
    k, st0, h = _step_terms(c_s, u_s if contact else ca.vertcat(u_s, 0), n_steps)
    setup = ca.Function("rod_setup", [u_s, c_s],
                        [ca.vertcat(st0, ca.vec(ca.jacobian(st0, w_s))), k, ca.jacobian(k, w_s), h])
    u, c = ca.MX.sym("u", nu), ca.MX.sym("c", N_PARAMS)
    x0, k, dk, h = setup(u, c)
    n_dirs = w_s.numel()
    x = _rk4_sensitivity_step(n_dirs).fold(n_steps)(x0, _step_starts(n_steps, h), h, k, dk)
    st, d, d0 = x[:5], ca.reshape(x[5:], 5, n_dirs), ca.reshape(x0[5:], 5, n_dirs)
    order = [3, 1, 2, 0, 4]  # μ, x, y, θ, s at the tip, as OUTPUT_NAMES
    out = ca.vertcat(*[st[i] for i in order], x0[0])
    dout = ca.vertcat(*[d[i, :] for i in order], d0[0, :])
    return ca.Function("rod_tangent", [u, c], [out, dout], ["u", "c"], ["out", "dout"])


@functools.cache
def rod_newton_function(contact: bool, n_steps: int = N_STEPS) -> ca.Function:
    """Residual, its Jacobian, the outputs and their Jacobian in the unknowns, in one call (from
    :func:`rod_tangent_function`).

    Free: unknowns ``[μ0]``, residual ``[μ_tip]``. Contact: unknowns ``[μ0, R]``, residual
    ``[μ_tip, y_tip − Δy]`` with ``Δy`` appended to ``c``. ``dout = ∂out/∂u`` (6 × unknowns).
    """
    nu = 2 if contact else 1
    u, c = ca.MX.sym("u", nu), ca.MX.sym("c", N_PARAMS)
    out, dout = rod_tangent_function(contact, (), n_steps)(u, c)
    if contact:
        dy = ca.MX.sym("dy")
        r, jac, cc = ca.vertcat(out[0], out[2] - dy), ca.vertcat(dout[0, :], dout[2, :]), ca.vertcat(c, dy)
    else:
        r, jac, cc = out[0:1], dout[0:1, :], c
    return ca.Function("rod_newton", [u, cc], [r, jac, out, dout], ["u", "c"], ["r", "J", "out", "dout"])


def param_vector(act: Actuator, cond: Condition, pressure: float | None = None, load_scale: float = 1.0) -> np.ndarray:
    """The numeric ``c`` for ``act`` under ``cond``; ``load_scale`` scales tip and distributed loads."""
    fx, fy = cond.tip_force
    g = cond.gravity_dir
    effects = dict(act.effects)
    if load_scale != 1.0 and "self_weight" in effects:
        effects["self_weight"] = {"w": effects["self_weight"]["w"] * load_scale}
    if load_scale != 1.0 and "tip_weight" in effects:
        effects["tip_weight"] = {"w_tip": effects["tip_weight"]["w_tip"] * load_scale}
    base = [act.l0, act.e0, act.a_in, act.ei, act.ea,
            cond.pressure if pressure is None else pressure,
            fx * load_scale, fy * load_scale,
            0.0 if g is None else g, 0.0 if g is None else 1.0]
    return np.array(base + effect_vector(effects), dtype=float)


def moment_scale(act: Actuator, cond: Condition) -> float:
    """A bound on the base moment |μ(0)| from the dead loads alone [N·m]."""
    on = cond.gravity_dir is not None
    w = act.effects.get("self_weight", {}).get("w", 0.0) if on else 0.0
    w_tip = act.effects.get("tip_weight", {}).get("w_tip", 0.0) if on else 0.0
    stretch = 1.6
    return (cond.load + abs(w_tip) + abs(w) * act.l0 / 2) * act.l0 * stretch + 1e-12

