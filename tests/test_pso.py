"""The particle swarm on functions with known minimisers."""

from __future__ import annotations

import numpy as np
import pytest

from usba_ctrl.solvers.pso import PSOResult, pso_minimize


def parabola(x: np.ndarray) -> np.ndarray:
    return (x[:, 0] - 0.3) ** 2


def rosenbrock(x: np.ndarray) -> np.ndarray:
    return (1 - x[:, 0]) ** 2 + 100 * (x[:, 1] - x[:, 0] ** 2) ** 2


def test_one_dimensional_minimum():
    res = pso_minimize(parabola, -1.0, 1.0, tol=1e-12)
    assert isinstance(res, PSOResult)
    assert res.converged and res.fitness < 1e-12
    assert res.x.shape == (1,)
    assert abs(res.x[0] - 0.3) < 1e-6
    assert res.evaluations == 30 * (res.iterations + 1)


def test_rosenbrock_minimum():
    res = pso_minimize(rosenbrock, [-2.0, -2.0], [2.0, 2.0], tol=1e-10, max_iter=3000)
    assert res.converged
    np.testing.assert_allclose(res.x, [1.0, 1.0], atol=1e-4)


def test_respects_bounds():
    seen = []

    def shifted(x: np.ndarray) -> np.ndarray:
        seen.append(x.copy())
        return np.sum((x - [5.0, -5.0]) ** 2, axis=1)

    lower, upper = np.array([0.0, -1.0]), np.array([1.0, 2.0])
    res = pso_minimize(shifted, lower, upper, max_iter=200, tol=0.0)
    positions = np.concatenate(seen)
    assert np.all(positions >= lower) and np.all(positions <= upper)
    np.testing.assert_allclose(res.x, [1.0, -1.0], atol=1e-9)


def test_reproducible_with_seed():
    kwargs = dict(tol=1e-9, max_iter=500)
    a = pso_minimize(rosenbrock, [-2, -2], [2, 2], seed=7, **kwargs)
    b = pso_minimize(rosenbrock, [-2, -2], [2, 2], seed=7, **kwargs)
    c = pso_minimize(rosenbrock, [-2, -2], [2, 2], seed=8, **kwargs)
    assert np.array_equal(a.x, b.x)
    assert (a.fitness, a.iterations, a.evaluations) == (b.fitness, b.iterations, b.evaluations)
    assert not np.array_equal(a.x, c.x)


def test_unreachable_tolerance_is_not_converged():
    res = pso_minimize(lambda x: 1.0 + parabola(x), -1.0, 1.0, max_iter=25, n_particles=10)
    assert not res.converged
    assert res.iterations == 25
    assert res.evaluations == 10 * 26
    assert res.fitness >= 1.0


def test_infeasible_particles_are_ignored():
    def guarded(x: np.ndarray) -> np.ndarray:
        f = parabola(x)
        f[x[:, 0] < 0.0] = np.nan
        f[x[:, 0] > 0.8] = np.inf
        return f

    res = pso_minimize(guarded, -1.0, 1.0, tol=1e-12)
    assert res.converged and abs(res.x[0] - 0.3) < 1e-6


def test_nowhere_feasible():
    res = pso_minimize(lambda x: np.full(len(x), np.nan), -1.0, 1.0, max_iter=5)
    assert not res.converged and res.fitness == np.inf
    assert -1.0 <= res.x[0] <= 1.0


def test_init_seeds_the_swarm():
    res = pso_minimize(parabola, -1.0, 1.0, init=[0.3], tol=1e-20)
    assert res.iterations == 0 and res.converged and res.x[0] == 0.3


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(lower=[0.0], upper=[0.0]),
        dict(lower=[0.0, 0.0], upper=[1.0]),
        dict(lower=[-np.inf], upper=[1.0]),
        dict(lower=[0.0], upper=[1.0], init=np.zeros((31, 1))),
    ],
)
def test_rejects_bad_input(kwargs):
    with pytest.raises(ValueError):
        pso_minimize(parabola, **kwargs)


def test_rejects_wrong_fitness_shape():
    with pytest.raises(ValueError):
        pso_minimize(lambda x: np.zeros((len(x), 1)), 0.0, 1.0)
