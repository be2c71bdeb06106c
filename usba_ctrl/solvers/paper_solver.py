"""The paper's solution process (§4, Fig. 5) as a global start, refined by IPOPT.

* End-free: one swarm for the tip angle; fitness ``|S(θ_t) − l0|`` [m], stop below 1e-4 or
  after 10 000 iterations ("no solution in this state").
* End-constrained: two swarms, tip angle and force; fitness ``|S − l0| + |y_t − Δy|`` [m], stop
  below 1e-3 or after 1 000 iterations.

Each particle is tested on both branches of the elliptic form (the sign of the base curvature:
the paper's "is there a point with zero curvature") and keeps the better valid one. The swarm's
best is then refined with IPOPT (CasADi ``nlpsol``) on the elliptic equations and polished by
Newton. This path is global and cold: it does not follow the loading path, so where several
equilibria exist it returns the one the swarm found (the rod's continuation picks the branch).
"""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import casadi as ca
import numpy as np

from ..compiled import numeric
from ..errors import ConvergenceError, NoSolutionError, UsageError
from ..model.actuator import Actuator
from ..model.elliptic import (
    EllipticSolution,
    elliptic_function,
    elliptic_params,
    equilibrium_from_elliptic,
    newton_elliptic,
    symbolic_state,
)
from ..model.elliptic_integrals import NODES
from ..model.equilibrium import Condition, Equilibrium
from .pso import PSOResult, pso_minimize
from .solve import shape_type

FREE_TOL, FREE_MAX_ITER = 1e-4, 10_000
CONTACT_TOL, CONTACT_MAX_ITER = 1e-3, 1_000
# Newton polishes IPOPT's answer to round-off, so IPOPT stops at 1e-9 m. On a square system
# the Hessian of the Lagrangian only shapes the multipliers: evaluated once.
IPOPT_OPTIONS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-9,
                 "ipopt.constr_viol_tol": 1e-9, "ipopt.hessian_constant": "yes", "ipopt.max_iter": 200,
                 "show_eval_warnings": False}


@functools.cache
def fitness_function(contact: bool, pure: bool, n: int, nodes: int) -> ca.Function:
    """``(U, p) → 2 × n``: the paper's fitness of ``n`` particles (columns of ``U``) on both branches.

    Row 0 is the branch with a positive base curvature, row 1 the other; an inadmissible particle
    (outside its shape family, or in contact behind the clamp) gets ``inf``, and so may a ``nan``
    (the caller maps it to ``inf``). One call evaluates the whole swarm.
    """
    u = ca.SX.sym("u", 2 if contact else 1)
    p = ca.SX.sym("p", 9)
    rows = []
    for sign in (1, -1):
        S, _, x, y, _, valid, _ = symbolic_state(u, p, contact, sign, pure, nodes)
        f = ca.fabs(S - p[0])
        if contact:  # the tip presses on the plane from below, ahead of the clamp
            f = ca.if_else(x > 0, f + ca.fabs(y - p[8]), ca.inf)
        rows.append(ca.if_else(valid > 0.5, f, ca.inf))
    one = ca.Function("fitness", [u, p], [ca.vertcat(*rows)])
    U, P = ca.MX.sym("U", u.size1(), n), ca.MX.sym("p", 9)  # MX: the generated C loops over one particle
    return ca.Function("swarm_fitness", [U, P], [one.map(n)(U, P)])


def swarm_fitness(act: Actuator, cond: Condition, n: int, nodes: int = NODES):
    """Vectorised fitness of ``n`` particles (rows ``[θ_t]`` or ``[θ_t, R]``) and the branch each took."""
    contact = cond.contact_dy is not None
    fn = numeric(fitness_function, contact, contact and cond.load == 0, n, nodes)
    p = elliptic_params(act, cond)

    def evaluate(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f = fn(X.T, p)
        f[np.isnan(f)] = np.inf
        return f.min(axis=0), np.where(f[1] < f[0], -1, 1)

    return evaluate


def pso_start(act: Actuator, cond: Condition, *, seed: int = 0, tol: float | None = None,
              max_iter: int | None = None, n_particles: int = 30, spread: bool = False,
              nodes: int = NODES) -> tuple[PSOResult, int]:
    """The paper's PSO on the elliptic equations: the swarm's best and its branch (±1).

    ``spread`` starts the swarm on an even grid over the bounds instead of at random, so that
    narrow admissible intervals of the tip angle are not missed; ``nodes`` sets the quadrature
    of the fitness.
    """
    contact = cond.contact_dy is not None
    tol = tol if tol is not None else (CONTACT_TOL if contact else FREE_TOL)
    max_iter = max_iter if max_iter is not None else (CONTACT_MAX_ITER if contact else FREE_MAX_ITER)
    evaluate = swarm_fitness(act, cond, n_particles, nodes)
    lower, upper = [-math.pi], [2 * math.pi]
    if contact:
        lower, upper = [-math.pi / 2], [math.pi]
        m_p = cond.pressure * act.a_in * act.e0
        lower.append(0.0)
        upper.append(4 * m_p / act.l0 + 2 * cond.load + 1e-3)
    init = _grid(lower, upper, n_particles) if spread else None
    best = {"f": math.inf, "branch": 1}

    def fitness(X: np.ndarray) -> np.ndarray:
        f, branch = evaluate(X)
        i = int(f.argmin())
        if f[i] < best["f"]:  # the swarm's best is the best particle ever evaluated
            best.update(f=f[i], branch=int(branch[i]))
        return f

    res = pso_minimize(fitness, lower, upper, n_particles=n_particles, max_iter=max_iter, tol=tol,
                       seed=seed, init=init)
    if not np.isfinite(res.fitness):
        raise NoSolutionError("the particle swarm found no admissible state")
    return res, best["branch"]


def _grid(lower: list[float], upper: list[float], n: int) -> np.ndarray:
    if len(lower) == 1:
        return np.linspace(lower[0], upper[0], n)[:, None]
    k = int(math.ceil(math.sqrt(n)))
    a, b = np.meshgrid(np.linspace(lower[0], upper[0], k), np.linspace(lower[1], upper[1], k))
    return np.column_stack([a.ravel(), b.ravel()])[:n]


@functools.cache
def _ipopt(contact: bool, base_sign: int, pure: bool) -> ca.Function:
    fn = elliptic_function(contact, base_sign, pure)
    u = ca.SX.sym("u", fn.size1_in(0))
    p = ca.SX.sym("p", 9)
    r, _, _ = fn(u, p)
    return ca.nlpsol("elliptic_ipopt", "ipopt", {"x": u, "p": p, "f": 0, "g": r}, IPOPT_OPTIONS)


def ipopt_refine(act: Actuator, cond: Condition, u0, base_sign: int) -> EllipticSolution:
    """IPOPT on the elliptic equations from ``u0``, polished by Newton to round-off.

    The system is square (as many equations as unknowns), so IPOPT takes Newton steps on it;
    the plane's reaction is bounded below by zero (it can only push), which also keeps IPOPT out
    of the region where the elliptic functions are not defined when the plane is out of reach.
    """
    solver = _ipopt(cond.contact_dy is not None, base_sign, cond.contact_dy is not None and cond.load == 0)
    lbx = [-math.inf, 0.0][: len(u0)]
    sol = solver(x0=np.array(u0, float), p=elliptic_params(act, cond), lbg=0, ubg=0, lbx=lbx)
    stats = solver.stats()
    if not stats["success"]:
        raise ConvergenceError(f"IPOPT: {stats['return_status']}")
    polished = newton_elliptic(act, cond, np.asarray(sol["x"]).ravel(), base_sign)
    if cond.contact_dy is not None and polished.u[1] < 0:
        raise NoSolutionError("the refined contact state would need the plane to pull on the tip")
    return replace(polished, iterations=polished.iterations + int(stats["iter_count"]))


START_TOL, START_MAX_ITER, START_PARTICLES, START_NODES = 1e-2, 300, 32, 6


def cold_start(act: Actuator, cond: Condition, *, seed: int = 0) -> tuple[PSOResult, int]:
    """The global start of :func:`cold_root`: a space-filling swarm, loose tolerance, coarse quadrature."""
    return pso_start(act, cond, seed=seed, tol=START_TOL, max_iter=START_MAX_ITER,
                     n_particles=START_PARTICLES, spread=True, nodes=START_NODES)


REFINERS = ("newton", "ipopt")


def cold_root(act: Actuator, cond: Condition, *, seed: int = 0, refine: str = "newton"
              ) -> tuple[EllipticSolution, int, PSOResult, str]:
    """The tip state from nothing: :func:`cold_start`, then the refinement. Returns the root, its
    branch (±1), the swarm's result and the refinement that found the root (``"Newton"``,
    ``"IPOPT"``).

    ``refine="newton"`` (the default): the system is square, so one compiled Newton solve from the
    swarm's best (:func:`usba_ctrl.model.elliptic.warm_solve`); IPOPT takes over where Newton fails
    or leaves the admissible region (a contact reaction below zero). ``refine="ipopt"``: the
    paper's path, IPOPT from the swarm's best, with the reaction bounded ``R ≥ 0``.
    """
    if refine not in REFINERS:
        raise UsageError(f"unknown refinement {refine!r} (choose from {', '.join(REFINERS)})")
    res, branch = cold_start(act, cond, seed=seed)
    if refine == "newton":
        try:  # the one-call compiled Newton, else the step-limited Newton loop
            sol = newton_elliptic(act, cond, res.x, branch)
        except ConvergenceError:
            sol = None
        if sol is not None and (cond.contact_dy is None or sol.u[1] >= 0):
            return sol, branch, res, "Newton"
    try:
        return ipopt_refine(act, cond, tuple(res.x), branch), branch, res, "IPOPT"
    except ConvergenceError as exc:
        if res.converged:
            raise
        status = str(exc).removeprefix("IPOPT: ")
        raise NoSolutionError(f"the cold solve finds no state: after {res.iterations} iterations the swarm's best "
                              f"misses the equations by {res.fitness * 1e3:.3g} mm, and IPOPT stops with {status}") from None


def solve_cold(act: Actuator, cond: Condition, *, seed: int = 0, refine: str = "newton") -> Equilibrium:
    """Cold solve of the elliptic form (:func:`cold_root`) and the equilibrium's shape."""
    sol, branch, res, how = cold_root(act, cond, seed=seed, refine=refine)
    eq = equilibrium_from_elliptic(act, cond, sol, branch, "type1")
    kappa = np.gradient(eq.theta, eq.s_ref)
    loaded = cond.load != 0 or eq.in_contact
    note = f"cold start: PSO ({res.iterations} iterations, fitness {res.fitness:.2g}) then {how}"
    return replace(eq, shape_type=shape_type(kappa, loaded), method="elliptic", notes=(note,),
                   iterations=res.iterations + sol.iterations)


def solve_pso_ipopt(act: Actuator, cond: Condition, *, seed: int = 0) -> Equilibrium:
    """The paper's literal cold path: :func:`solve_cold` with IPOPT as the refinement."""
    return solve_cold(act, cond, seed=seed, refine="ipopt")
