"""The planar actuator in water as a CasADi ODE ``ẋ = f(x, u, p)`` (docs/dynamics.md).

Discretisation: a discrete extensible rod of ``N`` straight edges of reference length
``h = l0/N`` between nodes ``r_0 = 0 (clamp), r_1 … r_N (tip)``. Edge ``i`` has the stretch
``ε_i = |r_i − r_{i−1}|/h − 1``; vertex ``v`` turns by ``φ_v`` (the angle between edges ``v`` and
``v+1``; at the base between the clamp direction ``θ_b`` and edge 1). Curvature per deformed length
is ``κ_v = φ_v / (ℓ_v (1 + ε̄_v))`` with the dual length ``ℓ_v = h`` (``h/2`` at the base). The
section resultants are the static model's constitutive law (docs/model.md) plus Kelvin–Voigt::

    N_i = EA·(ε_i + η ε̇_i) − P·A_in        μ_v = EI·(κ_v + η κ̇_v) − P·A_in·e0

and act on the nodes through virtual work, ``F_int = −(J_εᵀ h N + J_φᵀ μ)``. The tip has no
vertex (μ = 0 there, as in the static model). A compliant clamp (``base_compliance``) is a
massless rotational spring in series with the base cell, solved in closed form at every instant.

Masses are lumped at the nodes (tributary length ``h``, ``h/2`` at the tip): silicone ``ρ_s A_wall``
and chamber water ``ρ_w A_in`` in every direction, added mass ``C_a ρ_w π D²/4`` normal to the
local tangent only (the 2×2 node mass matrix is inverted in closed form). Morison drag on every
node with the water at rest: ``−½ρ_w C_n D |v_n| v_n`` normal and ``−½ρ_w C_t π D |v_t| v_t``
tangential, per unit reference length. Dead loads: the effects' distributed load ``q`` (net
weight) and the tip force. Contact: a penalty plane ``y = Δy`` on the tip node,
``R = max(0, k_c·δ + c_c·δ̇)`` for penetration ``δ = y_N − Δy > 0``, frictionless.
Pressure: ``Ṗ = (u_d − P)/τ`` behind a Padé approximation (order ``pade_order``) of the
transport delay, as in :func:`usba_ctrl.control.loop.pressure_plant`.

State ``x = [x_1, y_1, …, x_N, y_N, vx_1, vy_1, …, z_pade…, P]``, input ``u = [u_cmd]`` [Pa],
parameters ``p`` in the order of :func:`param_names`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..model.actuator import Actuator
from ..model.equilibrium import Condition
from ..model.rod import N_PARAMS as N_ROD_PARAMS
from ..model.rod import PARAM_NAMES as ROD_PARAM_NAMES
from ..model.rod import param_vector as rod_param_vector
from ..model.rod import rod_terms
from .params import dyn_value

DEFAULT_N = 32
DEFAULT_CONTACT_K = 2e4
"""Penalty stiffness [N/m]: 1 N presses the tip 0.05 mm into the plane."""
DEFAULT_CONTACT_C = 20.0
"""Penalty damping [N·s/m]."""
CONTACT_NEAR = 2e-3
"""Distance [m] from the plane within which the integrator's W matrix carries the penalty's stiffness."""
DRAG_EPS = 1e-4
"""Velocity [m/s] that smooths ``|v|`` at rest in the drag law (``√(v² + ε²)``)."""

DYN_NAMES = ("mass_per_length", "added_mass_per_length", "water_density", "outer_diameter", "cd_normal",
             "cd_tangential", "damping", "pressure_tau", "contact_dy", "contact_on", "contact_k", "contact_c")


def param_names() -> tuple[str, ...]:
    """Names of the entries of ``p``: the rod's parameter vector (effects included), then :data:`DYN_NAMES`."""
    return ROD_PARAM_NAMES + tuple(f"effect_{i}" for i in range(N_ROD_PARAMS - len(ROD_PARAM_NAMES))) + DYN_NAMES


def dyn_index(name: str) -> int:
    """Index of a dynamic parameter in ``p``."""
    return N_ROD_PARAMS + DYN_NAMES.index(name)


@dataclass(frozen=True, eq=False)
class DynamicModel:
    """A built dynamic model: ``f(x, u, p) → ẋ`` and its helpers (all CasADi SX functions).

    ``n`` segments; ``n_pade`` delay states; ``nx`` states.
    """

    n: int
    n_pade: int
    pade: tuple[np.ndarray, np.ndarray, np.ndarray, float]
    f: ca.Function
    forces: ca.Function = field(repr=False)
    energy: ca.Function = field(repr=False)
    outputs: ca.Function = field(repr=False)
    jac_w: ca.Function = field(repr=False)
    """The Jacobian the fixed-step integrator uses: exact, except that the contact penalty's
    stiffness is in it wherever the tip is within :data:`CONTACT_NEAR` of the plane."""

    @property
    def nx(self) -> int:
        return 4 * self.n + self.n_pade + 1

    @property
    def np(self) -> int:
        return N_ROD_PARAMS + len(DYN_NAMES)

    def pos_slice(self) -> slice:
        return slice(0, 2 * self.n)

    def vel_slice(self) -> slice:
        return slice(2 * self.n, 4 * self.n)

    @property
    def pressure_index(self) -> int:
        return self.nx - 1


def pade_state_space(delay: float, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """State space (A, B, C, D) of the Padé approximation of ``e^{−s·delay}`` (empty for no delay)."""
    if delay <= 0:
        return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), 1.0
    import control as ct

    num, den = ct.pade(delay, order)
    sys = ct.ss(ct.tf(num, den))
    return np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C), float(np.asarray(sys.D).ravel()[0])


def _cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


@functools.cache
def build_model(n: int = DEFAULT_N, delay: float = 0.0, pade_order: int = 3) -> DynamicModel:
    """Build ``f(x, u, p)`` for ``n`` segments and a transport delay ``delay`` [s] (Padé, ``pade_order``)."""
    A, B, C, D = pade_state_space(delay, pade_order)
    k = A.shape[0]
    r = ca.SX.sym("r", 2 * n)
    v = ca.SX.sym("v", 2 * n)
    z = ca.SX.sym("z", k)
    P = ca.SX.sym("P")
    u = ca.SX.sym("u")
    p = ca.SX.sym("p", N_ROD_PARAMS + len(DYN_NAMES))
    c = ca.vertcat(p[:5], P, p[6:N_ROD_PARAMS])  # the rod's pressure slot is the chamber pressure state
    terms, named = rod_terms(c)
    dp = {name: p[N_ROD_PARAMS + i] for i, name in enumerate(DYN_NAMES)}
    l0, e0, a_in, ea = named["l0"], named["e0"], named["a_in"], named["ea"]
    ei0 = terms.ei
    taper = terms.taper
    ftx, fty = terms.tip_force
    fp = terms.pressure * a_in
    mp = fp * e0
    h = l0 / n
    eta = dp["damping"]

    nodes = [ca.vertcat(0, 0)] + [r[2 * i:2 * i + 2] for i in range(n)]
    vel = [ca.vertcat(0, 0)] + [v[2 * i:2 * i + 2] for i in range(n)]
    edges = [nodes[i + 1] - nodes[i] for i in range(n)]
    lengths = [ca.sqrt(ca.dot(e, e)) for e in edges]
    eps = ca.vertcat(*[ln / h - 1 for ln in lengths])
    theta1 = ca.atan2(edges[0][1], edges[0][0])
    phis = [ca.atan2(_cross(edges[i], edges[i + 1]), ca.dot(edges[i], edges[i + 1])) for i in range(n - 1)]
    # base cell: wall moment m0 = c0·(θ1 − θ_b), clamp θ_b = comp·m0 (affine, so solved exactly)
    ei = ca.vertcat(*[ei0 * (1 - taper * (v_ * h) / l0) for v_ in range(n)])  # EI(S) at the vertices
    comp = terms.base_angle(ca.SX(1.0)) - terms.base_angle(ca.SX(0.0))
    c0 = ei[0] / ((h / 2) * (1 + eps[0]))
    m0 = c0 * theta1 / (1 + c0 * comp)
    kappa_int = [phis[i] / (h * (1 + (eps[i] + eps[i + 1]) / 2)) for i in range(n - 1)]
    kappa = ca.vertcat(m0 / ei[0], *kappa_int)  # curvature per deformed length at the vertices 0 … n−1
    angle_dofs = ca.vertcat(theta1, *phis)  # the generalised coordinates conjugate to μ
    eps_dot = ca.jtimes(eps, r, v)
    kappa_dot = ca.jtimes(kappa, r, v)
    N_res = ea * (eps + eta * eps_dot) - fp
    mu_res = ei * (kappa + eta * kappa_dot) - mp
    Ns, Ms = ca.SX.sym("Ns", n), ca.SX.sym("Ms", n)
    work = ca.dot(h * Ns, eps) + ca.dot(Ms, angle_dofs)
    f_int = -ca.substitute(ca.gradient(work, r), ca.vertcat(Ns, Ms), ca.vertcat(N_res, mu_res))

    # lumped masses and loads per node 1 … n
    rho_w, dia = dp["water_density"], dp["outer_diameter"]
    qx, qy = terms.q
    acc, net, acc_w = [], [], []
    for j in range(1, n + 1):
        trib = h if j < n else h / 2
        tang = edges[j - 1] + edges[j] if j < n else edges[j - 1]
        t = tang / ca.sqrt(ca.dot(tang, tang))
        nrm = ca.vertcat(-t[1], t[0])
        vj = vel[j]
        vt = ca.dot(vj, t)
        vn = ca.dot(vj, nrm)
        fd_n = -0.5 * rho_w * dp["cd_normal"] * dia * vn * ca.sqrt(vn ** 2 + DRAG_EPS ** 2) * trib
        fd_t = -0.5 * rho_w * dp["cd_tangential"] * math.pi * dia * vt * ca.sqrt(vt ** 2 + DRAG_EPS ** 2) * trib
        f = f_int[2 * j - 2:2 * j] + ca.vertcat(qx, qy) * trib + fd_n * nrm + fd_t * t
        if j == n:
            pen = nodes[n][1] - dp["contact_dy"]
            push = ca.fmax(0, dp["contact_k"] * pen + dp["contact_c"] * vel[n][1])
            reaction = dp["contact_on"] * ca.if_else(pen > 0, push, 0)
            # for the integrator's W matrix only: the penalty's stiffness wherever the tip is near the plane
            near = dp["contact_on"] * ca.if_else(pen > -CONTACT_NEAR, dp["contact_k"] * pen + dp["contact_c"] * vel[n][1], 0)
            f_w = f + ca.vertcat(ftx, fty - near)
            f = f + ca.vertcat(ftx, fty - reaction)
        m = dp["mass_per_length"] * trib
        ma = dp["added_mass_per_length"] * trib
        fn = ca.dot(f, nrm)
        acc.append((f - ma / (m + ma) * fn * nrm) / m)
        net.append(f)
        if j == n:
            acc_w.append((f_w - ma / (m + ma) * ca.dot(f_w, nrm) * nrm) / m)
        else:
            acc_w.append(acc[-1])
    accel = ca.vertcat(*acc)

    zdot = ca.mtimes(ca.DM(A), z) + ca.mtimes(ca.DM(B), u) if k else ca.SX(0, 1)
    u_delayed = (ca.mtimes(ca.DM(C), z) + D * u) if k else u
    pdot = (u_delayed - P) / dp["pressure_tau"]
    x = ca.vertcat(r, v, z, P)
    xdot = ca.vertcat(v, accel, zdot, pdot)
    f_fun = ca.Function("usba_dyn", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])
    xdot_w = ca.vertcat(v, ca.vertcat(*acc_w), zdot, pdot)
    jac_w = ca.Function("usba_dyn_jac_w", [x, u, p], [ca.jacobian(xdot_w, x)], ["x", "u", "p"], ["J"])

    # net nodal forces (zero at an equilibrium) and the reaction
    forces = ca.Function("usba_forces", [x, u, p], [ca.vertcat(*net), reaction], ["x", "u", "p"], ["f", "R"])

    # a hyperelastic energy of the undamped, pressure-free rod: V = Σ ½EA h ε² + Σ ½EI φ²/(ℓ(1+ε̄)),
    # kinetic energy with the added mass; P_nc = q̇·(F + ∇V) is the power of every force V does not hold
    ell = [h / 2] + [h] * (n - 1)
    eps_bar = [eps[0]] + [(eps[i] + eps[i + 1]) / 2 for i in range(n - 1)]
    V = sum(0.5 * ea * h * eps[i] ** 2 for i in range(n))
    V = V + sum(0.5 * ei[v_] * angle_dofs[v_] ** 2 / (ell[v_] * (1 + eps_bar[v_])) for v_ in range(n))
    V = V - sum(ca.dot(ca.vertcat(qx, qy) * (h if j < n else h / 2), nodes[j]) for j in range(1, n + 1))
    V = V - (ftx * nodes[n][0] + fty * nodes[n][1])
    kin = 0
    f_total_nodes = []
    for j in range(1, n + 1):
        trib = h if j < n else h / 2
        tang = edges[j - 1] + edges[j] if j < n else edges[j - 1]
        t = tang / ca.sqrt(ca.dot(tang, tang))
        nrm = ca.vertcat(-t[1], t[0])
        m = dp["mass_per_length"] * trib
        ma = dp["added_mass_per_length"] * trib
        vj = vel[j]
        kin = kin + 0.5 * m * ca.dot(vj, vj) + 0.5 * ma * ca.dot(vj, nrm) ** 2
        a_j = accel[2 * j - 2:2 * j]
        f_total_nodes.append(m * a_j + ma * ca.dot(a_j, nrm) * nrm)
    p_nc = ca.dot(v, ca.vertcat(*f_total_nodes) + ca.gradient(V, r))
    energy = ca.Function("usba_energy", [x, u, p], [kin + V, p_nc], ["x", "u", "p"], ["E", "P_nc"])

    tip = nodes[n]
    theta_n = theta1 + sum(phis)  # unwrapped, unlike atan2 of the last edge
    # the last edge holds θ at S = l0 − h/2; the tip's wall moment is M_p (μ = 0 there)
    tip_angle = theta_n + (h / 2) * (1 + eps[-1]) * mp / (ei0 * (1 - taper))
    outputs = ca.Function("usba_outputs", [x, u, p], [ca.vertcat(tip[0], tip[1], tip_angle, reaction, P)],
                          ["x", "u", "p"], ["y"])
    return DynamicModel(n, k, (A, B, C, D), f_fun, forces, energy, outputs, jac_w)


OUTPUT_NAMES = ("tip_x", "tip_y", "tip_angle", "force", "pressure")


def dynamic_param_vector(act: Actuator, cond: Condition | None = None, *, vacuum: bool = False,
                         contact_k: float = DEFAULT_CONTACT_K, contact_c: float = DEFAULT_CONTACT_C,
                         overrides: dict[str, float] | None = None) -> np.ndarray:
    """The numeric ``p`` of ``act`` under ``cond`` (its pressure slot is unused: the state ``P`` drives).

    ``vacuum`` removes the surrounding water (added mass and drag; the chamber water stays).
    ``overrides`` replaces entries of :data:`DYN_NAMES` by name (SI).
    """
    cond = cond or Condition(0.0)
    c = rod_param_vector(act, cond)
    dyn = act.dynamics
    rho_w = 0.0 if vacuum else dyn_value(dyn, "water_density")
    rho_chamber = dyn_value(dyn, "water_density")  # the chamber is filled with water, in vacuum too
    dia = dyn_value(dyn, "outer_diameter")
    values = {
        "mass_per_length": act.density * dyn_value(dyn, "wall_area") + rho_chamber * act.a_in,
        "added_mass_per_length": dyn_value(dyn, "ca_normal") * rho_w * math.pi * dia ** 2 / 4,
        "water_density": rho_w,
        "outer_diameter": dia,
        "cd_normal": dyn_value(dyn, "cd_normal"),
        "cd_tangential": dyn_value(dyn, "cd_tangential"),
        "damping": dyn_value(dyn, "damping"),
        "pressure_tau": act.pressure_tau_or_default,
        "contact_dy": 0.0 if cond.contact_dy is None else cond.contact_dy,
        "contact_on": 0.0 if cond.contact_dy is None else 1.0,
        "contact_k": contact_k,
        "contact_c": contact_c,
    }
    for key, val in (overrides or {}).items():
        if key not in values:
            raise KeyError(f"unknown dynamic parameter {key!r} (known: {', '.join(values)})")
        values[key] = float(val)
    return np.concatenate([c, [values[name] for name in DYN_NAMES]])


def straight_state(model: DynamicModel, act: Actuator, pressure: float = 0.0) -> np.ndarray:
    """The straight, unstretched rod at rest with the chamber at ``pressure`` (delay states settled)."""
    x = np.zeros(model.nx)
    s = np.arange(1, model.n + 1) * act.l0 / model.n
    x[0:2 * model.n:2] = s
    if model.n_pade:
        A, B, _, _ = model.pade[:4]
        x[4 * model.n:4 * model.n + model.n_pade] = -np.linalg.solve(A, B[:, 0] * pressure)
    x[-1] = pressure
    return x


def state_from_shape(model: DynamicModel, act: Actuator, s_ref: np.ndarray, xs: np.ndarray, ys: np.ndarray,
                     pressure: float) -> np.ndarray:
    """A rest state whose nodes sit on a given curve (e.g. a static equilibrium), sampled at ``S = i·h``."""
    x = straight_state(model, act, pressure)
    s = np.arange(1, model.n + 1) * act.l0 / model.n
    x[0:2 * model.n:2] = np.interp(s, s_ref, xs)
    x[1:2 * model.n:2] = np.interp(s, s_ref, ys)
    return x
