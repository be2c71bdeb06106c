"""The MPC: its reduced model against closed forms, its constraints and warm starts on a known plant."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest

from usba_ctrl.control.mpc import MPC, ReducedModel, slow_mode, smooth_table
from usba_ctrl.dynamics.model import build_model, dynamic_param_vector, straight_state
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR


def _toy_model(omega=5.0, zeta=0.3, delay=0.1) -> ReducedModel:
    """A convex static map (force-like: 0 up to 2 kPa, then rising), a known mode and pressure loop."""
    P = np.arange(0.0, 30e3 + 1, 1e3)
    y = np.where(P > 2e3, 1e-4 * (P - 2e3) + 2e-9 * (P - 2e3) ** 2, 0.0)
    return ReducedModel(P, y, omega, zeta, 0.5, delay, 3, "force")


def test_smooth_table_is_the_interpolant_away_from_its_knots():
    P = np.arange(0.0, 10e3 + 1, 1e3)
    y = np.sqrt(P)  # kinks everywhere
    width = 250.0
    p = ca.SX.sym("p")
    g = ca.Function("g", [p], [smooth_table(P, y, p, width)])
    slopes = np.diff(y) / np.diff(P)
    for q in np.linspace(100.0, 9900.0, 37):
        # each knot's rounding adds |Δs|·w·log(1 + e^(−|q − P_i|/w)): bounded by their sum
        bound = sum(abs(slopes[i] - slopes[i - 1]) * width * math.log1p(math.exp(-abs(q - P[i]) / width))
                    for i in range(1, slopes.size))
        assert abs(float(g(q)) - np.interp(q, P, y)) <= bound + 1e-12


def test_slow_mode_is_the_euler_bernoulli_first_mode_in_vacuum():
    model = build_model(16)
    p = dynamic_param_vector(DEFAULT_ACTUATOR, vacuum=True, overrides={"damping": 0.0})
    omega, zeta = slow_mode(model, p, straight_state(model, DEFAULT_ACTUATOR), 0.0)
    mu = p[-12]
    eb = 1.8751040687 ** 2 / DEFAULT_ACTUATOR.l0 ** 2 * math.sqrt(DEFAULT_ACTUATOR.ei / mu)
    assert omega == pytest.approx(eb, rel=5e-3)  # N = 16: −0.33 %
    assert abs(zeta) < 1e-6


def _closed_loop(mpc: MPC, model: ReducedModel, target: float, steps: int, start_pressure: float):
    """The MPC on its own prediction model (exact plant): outputs and commands at 100 Hz."""
    plant = MPC(model, p_max=mpc.p_max, horizon=2, dt=mpc.dt)  # only its exact discretisation is used
    plant.reset(start_pressure, 0.0)
    x = plant.x_obs.copy()
    k = model.pade_order
    mpc.reset(start_pressure, float(x[k + 1]))
    ys, us = [], []
    for _ in range(steps):
        y = float(x[k + 1])
        u = mpc.control(y, target)
        x = np.asarray(plant._step_ctrl(x, u)).ravel()
        ys.append(y)
        us.append(u)
    return np.array(ys), np.array(us)


@pytest.mark.slow
def test_mpc_reaches_the_target_within_its_limits():
    """On an exact plant: no more than the force limit, rate and bounds respected, target held."""
    model = _toy_model()
    target, limit = 1.0, 1.02
    mpc = MPC(model, p_max=30e3, rate=40e3, output_max=limit)
    ys, us = _closed_loop(mpc, model, target, 500, 2e3)
    assert abs(np.mean(ys[-50:]) - target) < 0.002 * target
    assert np.max(ys) <= limit * 1.001
    assert np.all(us >= 0) and np.all(us <= 30e3)
    rate = np.abs(np.diff(np.concatenate([[2e3], us]))) / mpc.dt
    assert np.max(rate) <= 40e3 * (1 + 1e-6)
    assert mpc.failures == 0


@pytest.mark.slow
def test_warm_start_cuts_the_iterations():
    model = _toy_model()
    mpc = MPC(model, p_max=30e3, rate=40e3, output_max=1.05, solver="ipopt")
    mpc.reset(2e3, 0.0)
    mpc._warm = None  # a cold start: the primal guess is the held command, no multipliers
    mpc.control(0.0, 1.0)
    cold = mpc._solver.stats()["iter_count"]
    warm = []
    for _ in range(5):
        mpc.control(float(mpc.x_obs[model.pade_order + 1] + mpc.d), 1.0)
        warm.append(mpc._solver.stats()["iter_count"])
    assert np.median(warm) < cold


def test_numpy_table_is_smooth_table_and_its_derivative():
    """The RTI's numpy ``g`` and ``g′`` against CasADi's ``smooth_table`` and its automatic derivative."""
    model = _toy_model()
    mpc = MPC(model, p_max=30e3, horizon=4)
    p = ca.SX.sym("p")
    gs = smooth_table(model.pressures, model.outputs, p, mpc._width)
    f = ca.Function("g", [p], [gs, ca.jacobian(gs, p)])
    P = np.linspace(0.0, 30e3, 301)
    g, dg = mpc._table(P)
    ref = np.array([[float(v) for v in f(q)] for q in P])
    assert np.allclose(g, ref[:, 0], rtol=1e-12, atol=1e-14)
    assert np.allclose(dg, ref[:, 1], rtol=1e-10, atol=1e-16)


def test_condensed_prediction_is_the_stepwise_simulation():
    """``y = Yx x0 + Yu U + Yg g(Mx x0 + Mu U)`` equals stepping the exact discretisation (the control
    period first, then ``dt_pred``) under the same commands."""
    model = _toy_model()
    mpc = MPC(model, p_max=30e3, horizon=8)
    mpc.reset(3e3, 0.0)
    rng = np.random.default_rng(0)
    x0 = mpc.x_obs + rng.normal(0, 1, mpc.nx) * np.r_[np.full(model.pade_order + 1, 500.0), 0.05, 0.2]
    U = rng.uniform(0.0, 20e3, mpc.horizon)
    Mx, Mu, Yx, Yu, Yg = mpc._cond
    y = Yx @ x0 + Yu @ U + Yg @ mpc._table(Mx @ x0 + Mu @ U)[0]
    x, ys = x0, []
    for j, u in enumerate(U):
        x = np.asarray((mpc._step_ctrl if j == 0 else mpc._step_pred)(x, u)).ravel()
        ys.append(x[model.pade_order + 1])
    assert np.allclose(y, ys, rtol=1e-10, atol=1e-12)


@pytest.mark.slow
def test_rti_iterated_is_the_nlp_optimum():
    """Iterated to convergence, the Gauss–Newton SQP on the condensed problem finds IPOPT's optimum of
    the multiple-shooting NLP (same grid, same cost and constraints) to well under 1 Pa."""
    model = _toy_model()
    kw = dict(p_max=30e3, rate=40e3, output_max=0.5, horizon=12, first_interval_dt=False)
    rti = MPC(model, sqp_iterations=50, sqp_tol=1e-6, time_budget_ms=1e9, **kw)
    ipopt = MPC(model, solver="ipopt", **kw)
    first = {}
    for name, mpc in (("rti", rti), ("ipopt", ipopt)):
        mpc.reset(3e3, 0.05)
        first[name] = mpc.control(0.05, 0.6)  # a target beyond the limit
    assert first["rti"] == pytest.approx(first["ipopt"], abs=1.0)
    assert ipopt.failures == 0 and rti.failures == 0
    assert rti.iterations[-1] < 50


def test_rti_plan_respects_the_backed_off_limit():
    """The plan keeps ``y_k + δ (y_k − y_meas) ≤ y_max`` (slack zero: feasible), and the rate and bounds."""
    model = _toy_model()
    delta, ymax = 0.1, 0.5
    mpc = MPC(model, p_max=30e3, rate=40e3, output_max=ymax, limit_backoff=delta, horizon=10)
    mpc.reset(3e3, 0.05)
    for _ in range(5):
        mpc.control(0.05, 1.0)
    U = mpc._warm
    Mx, Mu, Yx, Yu, Yg = mpc._cond
    y = Yx @ mpc._x_plan + Yu @ U + Yg @ mpc._table(Mx @ mpc._x_plan + Mu @ U)[0] + mpc.d
    assert np.all(y + delta * (y - 0.05) <= ymax + 1e-6)
    assert np.all(U >= 0) and np.all(U <= 30e3)
    assert np.all(np.abs(np.diff(U)) <= 40e3 * mpc.dt_pred * (1 + 1e-9))
