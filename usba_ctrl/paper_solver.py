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

from .actuator import Actuator
from .elliptic_integrals import NODES
from .elliptic import (
    EllipticSolution,
    elliptic_function,
    elliptic_params,
    equilibrium_from_elliptic,
    newton_elliptic,
)
from .equilibrium import Condition, Equilibrium
from .errors import ConvergenceError, NoSolutionError
from .pso import PSOResult, pso_minimize
from .solve import shape_type

FREE_TOL, FREE_MAX_ITER = 1e-4, 10_000
CONTACT_TOL, CONTACT_MAX_ITER = 1e-3, 1_000
IPOPT_OPTIONS = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-12,
                 "ipopt.constr_viol_tol": 1e-13}


@functools.lru_cache(maxsize=None)
def _batched(contact: bool, base_sign: int, pure: bool, n: int, nodes: int) -> ca.Function:
    fn = elliptic_function(contact, base_sign, pure, nodes)
    u = ca.SX.sym("u", fn.size1_in(0))
    p = ca.SX.sym("p", 9)
    _, _, out = fn(u, p)
    return ca.Function("elliptic_eval", [u, p], [out]).map(n)


def swarm_fitness(act: Actuator, cond: Condition, n: int, nodes: int = NODES):
    """Vectorised fitness of ``n`` particles (rows ``[θ_t]`` or ``[θ_t, R]``) and the branch each took."""
    contact = cond.contact_dy is not None
    pure = contact and cond.load == 0
    p = elliptic_params(act, cond)
    fns = {b: _batched(contact, b, pure, n, nodes) for b in (1, -1)}

    def evaluate(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        best = np.full(X.shape[0], np.inf)
        branch = np.ones(X.shape[0], dtype=int)
        for b, fn in fns.items():
            out = np.asarray(fn(X.T, p))
            f = np.abs(out[0] - act.l0)
            if contact:  # the tip presses on the plane from below, ahead of the clamp
                f = np.where(out[2] > 0, f + np.abs(out[3] - cond.contact_dy), np.inf)
            f = np.where((out[5] > 0.5) & np.isfinite(f), f, np.inf)
            better = f < best
            best = np.where(better, f, best)
            branch = np.where(better, b, branch)
        return best, branch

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
    res = pso_minimize(lambda X: evaluate(X)[0], lower, upper, n_particles=n_particles,
                       max_iter=max_iter, tol=tol, seed=seed, init=init)
    if not np.isfinite(res.fitness):
        raise NoSolutionError("the particle swarm found no admissible state")
    _, branch = evaluate(np.repeat(res.x[None, :], n_particles, axis=0))
    return res, int(branch[0])


def _grid(lower: list[float], upper: list[float], n: int) -> np.ndarray:
    if len(lower) == 1:
        return np.linspace(lower[0], upper[0], n)[:, None]
    k = int(math.ceil(math.sqrt(n)))
    a, b = np.meshgrid(np.linspace(lower[0], upper[0], k), np.linspace(lower[1], upper[1], k))
    return np.column_stack([a.ravel(), b.ravel()])[:n]


@functools.lru_cache(maxsize=None)
def _ipopt(contact: bool, base_sign: int, pure: bool) -> ca.Function:
    fn = elliptic_function(contact, base_sign, pure)
    u = ca.SX.sym("u", fn.size1_in(0))
    p = ca.SX.sym("p", 9)
    r, _, _ = fn(u, p)
    return ca.nlpsol("elliptic_ipopt", "ipopt", {"x": u, "p": p, "f": 0, "g": r}, IPOPT_OPTIONS)


def ipopt_refine(act: Actuator, cond: Condition, u0, base_sign: int) -> EllipticSolution:
    """IPOPT on the elliptic equations from ``u0``, polished by Newton to round-off."""
    contact = cond.contact_dy is not None
    pure = contact and cond.load == 0
    solver = _ipopt(contact, base_sign, pure)
    n = len(u0)
    lbx = [-math.inf, 0.0][:n]
    sol = solver(x0=np.array(u0, float), p=elliptic_params(act, cond), lbg=0, ubg=0, lbx=lbx)
    if not solver.stats()["success"]:
        raise ConvergenceError(f"IPOPT: {solver.stats()['return_status']}")
    return newton_elliptic(act, cond, np.asarray(sol["x"]).ravel(), base_sign)


START_TOL, START_TOL_CONTACT, START_MAX_ITER, START_PARTICLES, START_NODES = 1e-2, 1e-2, 300, 32, 12


def solve_pso_ipopt(act: Actuator, cond: Condition, *, seed: int = 0) -> Equilibrium:
    """Cold solve of the elliptic form: a PSO start (space-filling swarm, loose tolerance), then IPOPT."""
    tol = START_TOL if cond.contact_dy is None else START_TOL_CONTACT
    res, branch = pso_start(act, cond, seed=seed, tol=tol, max_iter=START_MAX_ITER,
                            n_particles=START_PARTICLES, spread=True, nodes=START_NODES)
    sol = ipopt_refine(act, cond, tuple(res.x), branch)
    eq = equilibrium_from_elliptic(act, cond, sol, branch, "type1")
    kappa = np.gradient(eq.theta, eq.s_ref)
    loaded = cond.load != 0 or eq.in_contact
    note = f"cold start: PSO ({res.iterations} iterations, fitness {res.fitness:.2g}) then IPOPT"
    return replace(eq, shape_type=shape_type(kappa, loaded), method="elliptic", notes=(note,),
                   iterations=res.iterations + sol.iterations)
