"""The paper's particle swarm (Lin et al., §4, Fig. 5), vectorised in numpy.

A global initialiser for the equilibrium solves, and on its own the paper's PSO-only baseline:
it stops when the best fitness falls below ``tol`` or, after ``max_iter`` iterations, reports
``converged=False`` (the paper's "no solution in this state").
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike


@dataclass(frozen=True)
class PSOResult:
    """Outcome of :func:`pso_minimize`.

    Attributes
    ----------
    x : best position found, shape ``(dim,)``.
    fitness : its fitness (``inf`` if no particle was ever feasible).
    iterations : swarm updates performed (0 if the initial swarm already met ``tol``).
    converged : whether ``fitness < tol``.
    evaluations : particle evaluations, ``n_particles · (iterations + 1)``.
    """

    x: np.ndarray
    fitness: float
    iterations: int
    converged: bool
    evaluations: int


def _evaluate(fitness: Callable[[np.ndarray], ArrayLike], x: np.ndarray) -> np.ndarray:
    values = np.array(fitness(x), dtype=float)
    if values.shape != (x.shape[0],):
        raise ValueError(f"fitness must return shape ({x.shape[0]},), got {values.shape}")
    values[np.isnan(values)] = np.inf
    return values


def pso_minimize(
    fitness: Callable[[np.ndarray], ArrayLike],
    lower: ArrayLike,
    upper: ArrayLike,
    *,
    n_particles: int = 30,
    max_iter: int = 10_000,
    tol: float = 1e-4,
    inertia: float = 0.72,
    c1: float = 1.49,
    c2: float = 1.49,
    seed: int | np.random.Generator | None = 0,
    init: ArrayLike | None = None,
    max_velocity: float = 0.2,
) -> PSOResult:
    """Minimise a vectorised fitness over a box with a global-best particle swarm.

    Parameters
    ----------
    fitness : maps positions ``(n_particles, dim)`` to fitness ``(n_particles,)``; ``inf`` or
        ``nan`` marks an infeasible particle (treated as ``+inf``).
    lower, upper : box bounds, shape ``(dim,)`` (scalars for ``dim = 1``), finite, lower < upper.
    n_particles : swarm size.
    max_iter : maximum number of swarm updates.
    tol : stop as soon as the best fitness is below this.
    inertia, c1, c2 : inertia weight, cognitive and social coefficients.
    seed : seed or numpy Generator; equal seeds give equal runs.
    init : starting positions, ``(dim,)`` or ``(k, dim)`` with ``k ≤ n_particles``; they replace
        the first ``k`` random particles (clipped to the box).
    max_velocity : velocity clamp per coordinate, as a fraction of the box width.

    Returns
    -------
    PSOResult
    """
    lo = np.atleast_1d(np.asarray(lower, dtype=float))
    hi = np.atleast_1d(np.asarray(upper, dtype=float))
    if lo.shape != hi.shape or lo.ndim != 1:
        raise ValueError(f"lower and upper must be 1-D of equal shape, got {lo.shape}, {hi.shape}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
        raise ValueError("bounds must be finite with lower < upper")
    if n_particles < 1 or max_iter < 0:
        raise ValueError("n_particles must be ≥ 1 and max_iter ≥ 0")

    rng = np.random.default_rng(seed)
    dim = lo.size
    v_max = max_velocity * (hi - lo)
    x = rng.uniform(lo, hi, size=(n_particles, dim))
    v = rng.uniform(-v_max, v_max, size=(n_particles, dim))
    if init is not None:
        start = np.atleast_2d(np.asarray(init, dtype=float))
        if start.shape[1] != dim or start.shape[0] > n_particles:
            raise ValueError(f"init must be (dim,) or (k ≤ n_particles, dim), got {start.shape}")
        x[: start.shape[0]] = np.clip(start, lo, hi)

    f = _evaluate(fitness, x)
    best_x, best_f = x.copy(), f.copy()
    g = int(np.argmin(best_f))
    iterations = 0
    while best_f[g] >= tol and iterations < max_iter:
        r1, r2 = rng.random((2, n_particles, dim))
        v = inertia * v + c1 * r1 * (best_x - x) + c2 * r2 * (best_x[g] - x)
        np.minimum(np.maximum(v, -v_max, out=v), v_max, out=v)
        x = x + v
        np.minimum(np.maximum(x, lo, out=x), hi, out=x)
        f = _evaluate(fitness, x)
        improved = f < best_f
        best_x[improved], best_f[improved] = x[improved], f[improved]
        g = int(best_f.argmin())
        iterations += 1

    return PSOResult(
        x=best_x[g].copy(),
        fitness=float(best_f[g]),
        iterations=iterations,
        converged=bool(best_f[g] < tol),
        evaluations=n_particles * (iterations + 1),
    )
