"""The MPC: its reduced model against closed forms and an independent integration, its constraints on a
plant that is not its model, its real-time rules, and the example's claims.

References used here and not by the module: CVODES on the reduced ODE written out from its
parameters (the Padé delay realised by scipy's ``tf2ss``, not the module's state space), and a
plant whose map, mode and pressure loop differ from the controller's.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import casadi as ca
import control as ct
import numpy as np
import pytest
from scipy.signal import tf2ss

from usba_ctrl.control.mpc import MPC
from usba_ctrl.control.reduced import ReducedModel, slow_mode, smooth_table
from usba_ctrl.dynamics.analysis import linearise
from usba_ctrl.dynamics.model import build_model, dynamic_param_vector, straight_state
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "mpc_grip.py"
TOL_HOLD = 0.015
"""Relative to the output's change: the condensed prediction against CVODES at the default 75 ms grid on
a map tabulated every 1 kPa (the hold of ``g`` at the mid-interval pressure across the table's
rounded kinks; measured 0.83 % on the test's commands)."""


def _toy_model(omega=5.0, zeta=0.3, delay=0.1, tau=0.5, gain=1.0) -> ReducedModel:
    """A convex static map (force-like: 0 up to 2 kPa, then rising), a known mode and pressure loop."""
    P = np.arange(0.0, 30e3 + 1, 1e3)
    y = gain * np.where(P > 2e3, 1e-4 * (P - 2e3) + 2e-9 * (P - 2e3) ** 2, 0.0)
    return ReducedModel(P, y, omega, zeta, tau, delay, 3, "force")


def _reduced_ode(model: ReducedModel, width: float):
    """CVODES over one interval of the reduced ODE, ``(x0=[z, P, y, ẏ], p=[u, h]) → xf``, written out from
    the model's parameters; the Padé delay is scipy's controllable canonical realisation."""
    num, den = ct.pade(model.delay, model.pade_order)
    Az, Bz, Cz, Dz = (np.atleast_2d(a) for a in tf2ss(num, den))
    k = Az.shape[0]
    x = ca.SX.sym("x", k + 3)
    up = ca.SX.sym("up", 2)
    u, h = up[0], up[1]
    z, P, y, v = x[:k], x[k], x[k + 1], x[k + 2]
    ud = ca.mtimes(ca.DM(Cz), z) + float(Dz[0, 0]) * u
    g = smooth_table(model.pressures, model.outputs, P, width)
    rhs = ca.vertcat(ca.mtimes(ca.DM(Az), z) + ca.DM(Bz) * u, (ud - P) / model.tau, v,
                     model.omega ** 2 * (g - y) - 2 * model.zeta * model.omega * v)
    ode = {"x": x, "p": up, "ode": h * rhs}  # time scaled to [0, 1]: one function for every interval
    F = ca.integrator("ref_reduced", "cvodes", ode, 0.0, 1.0, {"reltol": 1e-11, "abstol": 1e-13})
    return F, k, (Az, Bz)


def _at_rest_delay(Az, Bz, u0):
    return -np.linalg.solve(Az, Bz[:, 0] * u0)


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
    omega, zeta = slow_mode(linearise(model, p, straight_state(model, DEFAULT_ACTUATOR), "tip_y"))
    mu = p[-12]
    eb = 1.8751040687 ** 2 / DEFAULT_ACTUATOR.l0 ** 2 * math.sqrt(DEFAULT_ACTUATOR.ei / mu)
    assert omega == pytest.approx(eb, rel=5e-3)  # N = 16: −0.33 %
    assert abs(zeta) < 1e-6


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


def _prediction_error(model: ReducedModel, dt_pred: float, horizon: int, U_coarse: np.ndarray) -> float:
    """Largest |condensed prediction − CVODES| over the horizon, relative to the output's change."""
    mpc = MPC(model, p_max=30e3, horizon=horizon, dt_pred=dt_pred, first_interval_dt=False)
    F, k, (Az, Bz) = _reduced_ode(model, mpc._width)
    u0, P0, y0, v0 = 4e3, 6e3, 0.3, -0.5  # the delay line holds u0, the chamber relaxes from P0, the mode moves
    U = np.repeat(U_coarse, horizon // U_coarse.size)
    x_mpc = np.zeros(mpc.nx)
    x_mpc[:k] = -np.linalg.solve(mpc._pade[0], mpc._pade[1][:, 0] * u0)
    x_mpc[k:] = [P0, y0, v0]
    Mx, Mu, Yx, Yg = mpc._cond
    y_pred = Yx @ x_mpc + Yg @ mpc._table(Mx @ x_mpc + Mu @ U)[0]
    x = np.concatenate([_at_rest_delay(Az, Bz, u0), [P0, y0, v0]])
    ys = []
    for u in U:
        x = np.asarray(F(x0=x, p=[u, dt_pred])["xf"]).ravel()
        ys.append(x[k + 1])
    ys = np.array(ys)
    return float(np.max(np.abs(y_pred - ys)) / np.ptp(np.concatenate([[y0], ys])))


def test_condensed_prediction_against_cvodes():
    """The condensed prediction ``Yx x0 + Yg g(Mx x0 + Mu U)`` against CVODES on the reduced ODE written out
    independently, from a state off rest, under commands that sweep the map: within ``TOL_HOLD`` at the
    default 75 ms intervals on a tabulated (kinked) map, and, on a linear map, second order in the
    interval once it resolves the Padé delay's fast poles (halving it under the same commands then
    divides the error by about 4; measured 3.8 from 9.4 ms)."""
    U = np.array([12e3, 20e3, 8e3, 15e3, 5e3, 25e3, 10e3, 10e3])
    assert _prediction_error(_toy_model(omega=3.0, zeta=0.1), 0.075, 8, U) < TOL_HOLD
    P = np.arange(0.0, 30e3 + 1, 1e3)
    linear = ReducedModel(P, 0.1 + 2e-5 * P, 3.0, 0.1, 0.5, 0.1, 3, "force")
    coarse = _prediction_error(linear, 0.075 / 8, 64, U)  # fine enough to resolve the Padé's fast poles
    fine = _prediction_error(linear, 0.075 / 16, 128, U)
    assert 3.0 < coarse / fine < 5.0, (coarse, fine)


def test_mid_interval_hold_of_g_against_the_exact_response():
    """One interval, the chamber relaxing towards the delayed command: the mid-interval pressure
    ``c·x + e·u`` is CVODES's ``P(h/2)`` to rounding, and for a linear map the held ``g(P_mid)`` leaves a
    local error of third order in ``h`` (the midpoint rule)."""
    P = np.arange(0.0, 30e3 + 1, 1e3)
    model = ReducedModel(P, 0.1 + 2e-5 * P, 4.0, 0.2, 0.5, 0.1, 3, "force")  # g linear: no table error
    errs = []
    for h in (0.1, 0.05, 0.025):
        mpc = MPC(model, p_max=30e3, horizon=2, dt=h, dt_pred=h)
        F, k, (Az, Bz) = _reduced_ode(model, mpc._width)
        u = 20e3  # the delay line holds it already: the chamber moves from t = 0
        x_mpc = np.zeros(mpc.nx)
        x_mpc[:k] = -np.linalg.solve(mpc._pade[0], mpc._pade[1][:, 0] * u)
        x_mpc[k:] = [3e3, 0.16, 0.0]
        x_ref = np.concatenate([_at_rest_delay(Az, Bz, u), [3e3, 0.16, 0.0]])
        _, _, _, c, e = mpc._matrices_ctrl
        half = np.asarray(F(x0=x_ref, p=[u, h / 2])["xf"]).ravel()
        assert c @ x_mpc + e * u == pytest.approx(half[k], rel=1e-9)
        full = np.asarray(F(x0=x_ref, p=[u, h])["xf"]).ravel()
        step = np.asarray(mpc._step_ctrl(x_mpc, u)).ravel()
        assert step[k] == pytest.approx(full[k], rel=1e-9)  # the pressure loop is exact
        errs.append(abs(step[k + 1] - full[k + 1]))
    assert errs[-1] > 1e-12  # the pressure does move within the interval: there is a hold error to see
    ratios = [errs[i] / errs[i + 1] for i in range(2)]
    assert all(6.0 < r < 10.0 for r in ratios), ratios


def _mismatched_loop(mpc: MPC, plant_model: ReducedModel, reference, steps: int, start_pressure: float):
    """The MPC on a plant that is not its model: the reduced ODE of ``plant_model`` by CVODES at 100 Hz.
    Returns the plant's outputs and chamber pressures (after each step) and the applied commands."""
    F, k, (Az, Bz) = _reduced_ode(plant_model, 250.0)
    g0 = float(np.interp(start_pressure, plant_model.pressures, plant_model.outputs))
    x = np.concatenate([_at_rest_delay(Az, Bz, start_pressure), [start_pressure, g0, 0.0]])
    mpc.reset(start_pressure, g0)
    ys, ps, us = [g0], [start_pressure], []
    for i in range(steps):
        u = mpc.control(ys[-1], reference, i * mpc.dt)
        x = np.asarray(F(x0=x, p=[u, mpc.dt])["xf"]).ravel()
        ys.append(x[k + 1])
        ps.append(x[k])
        us.append(u)
    return np.array(ys), np.array(ps), np.array(us)


def test_mpc_holds_its_limits_on_a_plant_that_is_not_its_model():
    """A force step to 1.0 under a 1.02 limit, on a plant with 15 % more gain than the model, its mode 10 %
    slower and less damped (ζ 0.25 for 0.3), its pressure lag and delay 10 % longer. The back-off covers a
    declared ±20 % of the model's largest slope (not the plant's). Checked on the plant's own trajectory:
    its output never passes the limit by more than 1 %, its chamber pressure stays in ``[0, p_max]``, the
    applied commands keep the rate limit, and the output settles on the target (offset-free)."""
    model = _toy_model()
    plant = _toy_model(omega=4.5, zeta=0.25, delay=0.11, tau=0.55, gain=1.15)
    slopes = np.diff(model.outputs) / np.diff(model.pressures)
    target, limit, rate, p_max = 1.0, 1.02, 40e3, 30e3
    mpc = MPC(model, p_max=p_max, rate=rate, output_max=limit, limit_backoff=0.2 * float(np.max(slopes)))
    ys, ps, us = _mismatched_loop(mpc, plant, lambda t: target, 600, 2e3)
    assert np.max(ys) <= limit * 1.01
    assert np.min(ps) >= -1.0 and np.max(ps) <= p_max + 1.0
    assert np.max(np.abs(np.diff(np.concatenate([[2e3], us])))) <= rate * mpc.dt * (1 + 1e-9)
    assert abs(np.mean(ys[-50:]) - target) < 0.01 * target
    assert np.max(ys) > 0.9 * target  # it did move: the limit was in play
    assert mpc.failures == 0


def test_time_budget_is_checked_before_every_qp():
    """With no budget no QP runs: every step applies the previous plan, within the rate limit and bounds."""
    model = _toy_model()
    mpc = MPC(model, p_max=30e3, rate=40e3, output_max=1.05, time_budget_ms=0.0)
    mpc.reset(3e3, 0.1)
    u_prev, moves = 3e3, []
    for i in range(20):
        u = mpc.control(0.1, 1.0, i * mpc.dt)
        moves.append(u - u_prev)
        u_prev = u
    assert mpc.fallbacks == 20 and sum(mpc.iterations) == 0
    assert max(abs(m) for m in moves) <= 40e3 * mpc.dt * (1 + 1e-12)
    assert len(mpc.step_ms) == 20


def test_qp_iteration_cap_fails_the_qp_not_the_step():
    """A cap of one active-set iteration: the QPs that need more fail and are counted; the step still
    applies a command within the rate limit."""
    model = _toy_model()
    mpc = MPC(model, p_max=30e3, rate=40e3, output_max=1.05, qp_iterations=1)
    mpc.reset(3e3, 0.1)
    u_prev = 3e3
    for i in range(10):
        u = mpc.control(0.1, 1.0, i * mpc.dt)
        assert abs(u - u_prev) <= 40e3 * mpc.dt * (1 + 1e-9)
        u_prev = u
    assert mpc.failures > 0


def test_reference_is_previewed_at_the_end_of_each_interval():
    """A callable reference is sampled at ``t + dt, t + dt + dt_pred, …``: where the outputs are predicted."""
    mpc = MPC(_toy_model(), p_max=30e3, horizon=5)
    seen = []
    mpc.reset(3e3, 0.1)
    mpc.control(0.1, lambda t: seen.append(t) or 0.5, 2.0)
    assert np.allclose(seen, 2.0 + 0.01 + 0.075 * np.arange(5))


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


@pytest.mark.slow
def test_rti_iterated_is_the_nlp_optimum():
    """Iterated to convergence, the Gauss–Newton SQP on the condensed problem finds IPOPT's optimum of
    the multiple-shooting NLP (same grid, same cost and constraints) to well under 1 Pa."""
    model = _toy_model()
    kw = dict(p_max=30e3, rate=40e3, output_max=0.5, horizon=12, first_interval_dt=False)
    rti = MPC(model, sqp_iterations=50, sqp_tol=1e-6, time_budget_ms=1e9, qp_iterations=1000, **kw)
    ipopt = MPC(model, solver="ipopt", **kw)
    first = {}
    for name, mpc in (("rti", rti), ("ipopt", ipopt)):
        mpc.reset(3e3, 0.05)
        first[name] = mpc.control(0.05, 0.6)  # a target beyond the limit
    assert first["rti"] == pytest.approx(first["ipopt"], abs=1.0)
    assert ipopt.failures == 0 and rti.failures == 0
    assert rti.iterations[-1] < 50


def test_rti_plan_respects_the_backed_off_limit():
    """The plan keeps ``y_k + δ·[Yg (P_mid − P_now)]_k ≤ y_max`` (slack zero: feasible) and the rate limit."""
    model = _toy_model()
    delta, ymax = 2e-5, 0.5
    mpc = MPC(model, p_max=30e3, rate=40e3, output_max=ymax, limit_backoff=delta, horizon=10)
    mpc.reset(3e3, 0.05)
    for i in range(5):
        mpc.control(0.05, 1.0, i * mpc.dt)
    U = mpc._warm
    Mx, Mu, Yx, Yg = mpc._cond
    k = model.pade_order
    p_mid = Mx @ mpc._x_plan + Mu @ U
    y = Yx @ mpc._x_plan + Yg @ mpc._table(p_mid)[0] + mpc.d
    backoff = delta * Yg @ (p_mid - mpc._x_plan[k])
    assert np.max(backoff) > 1e-3  # the back-off is in play
    assert np.all(y + backoff <= ymax + 1e-6)
    assert np.all(np.abs(np.diff(U)) <= 40e3 * mpc.dt_pred * (1 + 1e-9))


@pytest.mark.slow
def test_example_quick_run_backs_its_claims(tmp_path):
    """``examples/mpc_grip.py --quick``: the JSON has the three controllers per task and plant with the issue's
    keys, the MPC meets the targets on the nominal plant, holds its limit on the soft corner, and fails
    only where it states why, every controller respects the plant-side constraints, and the baselines' margins are the
    design's (GM ≥ 6 dB, Ms ≤ 1.7, PM ≥ 60°). Speed is reported, not judged here."""
    proc = subprocess.run([sys.executable, str(EXAMPLE), "--quick", "--no-figures", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode in (0, 1), proc.stderr[-2000:]
    out = json.loads(proc.stdout)
    assert set(out["tasks"]) == {"grip_force_step", "tip_tracking"}
    assert out["held_out"] == ["ei_x0.7"]
    for name, task in out["tasks"].items():
        pi = task["design"]["pi"]
        assert pi["gain_margin_db"] >= 6.0 and pi["sensitivity_peak"] <= 1.7 and pi["slowest_pole_real_1_s"] < 0
        assert pi["phase_margin_deg"] >= 60.0 - 1e-6
        for plant, row in task["plants"].items():
            assert set(row) == {"mpc", "pi", "pi_2dof"}
            for ctrl, m in row.items():
                for key in ("steady_state_error_pct", "limit_overshoot_pct", "settling_s"):
                    assert key in m
                assert not m["constraints_violated"], (name, plant, ctrl)
            for key in ("step_ms_median", "step_ms_p99", "step_ms_max"):
                assert row["mpc"][key] > 0
            if plant == "nominal":
                assert all(row["mpc"]["meets_targets"].values()), (name, row["mpc"])
            if plant == "corner_soft":  # the limit holds; the tracking's error at 8 s is a stated exception
                assert row["mpc"]["meets_targets"]["limit_overshoot"], (name, row["mpc"])
                assert name == "tip_tracking" or all(row["mpc"]["meets_targets"].values()), (name, row["mpc"])
    step = out["tasks"]["grip_force_step"]["plants"]["nominal"]
    assert step["pi"]["limit_overshoot_pct"] > 5.0  # the 1-DOF PI passes the limit on a step; the MPC does not
    assert out["timing"]["steps"] == 2 * 3 * 800
    # the held-out softer plant (EI −30 %) is beyond the declared ±20 %: a stated exception for tracking only
    assert out["mpc_failures_outside_stated_exceptions"] == []
    assert out["stated_exceptions"]["tip_tracking/ei_x0.7"]["failed_in_this_run"]
