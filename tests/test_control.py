"""Closed-loop control (issue: feed-forward from the inverse model plus feedback on the pressure loop).

References used here and not by the module: central finite differences of the forward model,
the loop's frequency response written out by hand from the controller's gains and the Padé
coefficients (crossovers found by root bracketing), and the linear closed loop predicted by
python-control's LTI algebra for a small step.
"""

from __future__ import annotations

import math
from dataclasses import replace

import control as ct
import numpy as np
import pytest
from scipy.optimize import brentq

from usba_ctrl.control import loop as uc
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR as ACT
from usba_ctrl.model.equilibrium import Condition
from usba_ctrl.solvers.solve import solve_condition

TAU = ACT.pressure_tau_or_default
DELAY = 0.1  # s, the transport delay of the examples
OBJECT_50G = 0.05 * 9.81  # N, hanging
GRIP = uc.GripForce(contact_dy=0.040)
HOLD = uc.TipHeight(load=OBJECT_50G)

TOL_FD = 1e-6  # relative, central difference (h = 1 Pa) against the exact derivative
TOL_SS = 0.01  # the steady-state error bound, relative to the step
TOL_MARGIN = 1e-6  # relative: python-control's margins against the hand-written loop


@pytest.fixture(scope="module")
def grip_design():
    return uc.design_loop(ACT, GRIP, 1.0, delay=DELAY)


@pytest.fixture(scope="module")
def hold_design():
    return uc.design_loop(ACT, HOLD, 0.150, delay=DELAY)


@pytest.fixture(scope="module")
def grip_step(grip_design):
    return uc.simulate_step(grip_design, 0.0)


# ---------------------------------------------------------------- linearisation


@pytest.mark.parametrize("cond", [
    Condition(6e3, OBJECT_50G, -math.pi / 2),
    Condition(9e3, 0.3, -math.pi / 4),
    Condition(8e3, contact_dy=0.040),
], ids=["free-hanging", "free-oblique", "contact"])
def test_linearisation_matches_finite_difference(cond):
    eq = solve_condition(ACT, cond)
    lin = uc.linearise(ACT, cond, eq)
    h = 1.0  # Pa
    up = solve_condition(ACT, replace(cond, pressure=cond.pressure + h))
    dn = solve_condition(ACT, replace(cond, pressure=cond.pressure - h))

    def value(e, name):
        return {"tip_x": e.tip_x, "tip_y": e.tip_y, "tip_angle": e.tip_angle, "length": e.length,
                "force": e.force or 0.0}[name]

    for name in ("tip_x", "tip_y", "tip_angle", "length", "force"):
        fd = (value(up, name) - value(dn, name)) / (2 * h)
        assert lin.values[name] == pytest.approx(value(eq, name), abs=1e-12)
        assert lin.gain(name) == pytest.approx(fd, rel=TOL_FD, abs=1e-14), name
    if cond.contact_dy is None:
        assert lin.gain("force") == 0.0
    else:
        assert lin.gain("force") > 0


# ---------------------------------------------------------------- plant and design


def test_pressure_plant_is_a_unit_lag_behind_a_delay():
    g = uc.pressure_plant(TAU, DELAY, 3)
    assert float(ct.dcgain(g)) == pytest.approx(1.0, abs=1e-12)
    for w in (0.1, 1.0, 4.0):
        resp = complex(np.asarray(g(1j * w)).ravel()[0])
        exact = np.exp(-1j * w * DELAY) / (1j * w * TAU + 1)
        # a third-order Padé is exact to O((wT)^7) in phase at these frequencies
        assert abs(resp - exact) < 1e-5 * max(1.0, (w * DELAY / 0.4) ** 7)
    assert uc.pressure_plant(TAU).nstates == 1


def test_pi_design_places_crossover_and_margin():
    plant = uc.pressure_plant(TAU, DELAY)
    k = 1.4e-4
    pid = uc.design_controller(plant, k, 4.0, phase_margin=60.0)
    m = uc.loop_margins(pid.transfer_function() * ct.tf(plant) * k)
    assert m.gain_crossover == pytest.approx(4.0, rel=1e-9)
    assert m.phase_margin == pytest.approx(60.0, rel=1e-9)
    # a falling static map: the gains change sign, the loop does not
    neg = uc.design_controller(plant, -k, 4.0, phase_margin=60.0)
    assert neg.kp == pytest.approx(-pid.kp) and neg.ki == pytest.approx(-pid.ki)


def test_pid_reaches_a_margin_the_pi_cannot():
    plant = uc.pressure_plant(TAU, DELAY)
    with pytest.raises(ValueError, match="PI cannot reach"):
        uc.design_controller(plant, 1.0, 8.0, phase_margin=60.0)
    pid = uc.design_controller(plant, 1.0, 8.0, phase_margin=60.0, derivative=True)
    m = uc.loop_margins(pid.transfer_function() * ct.tf(plant))
    assert pid.kd > 0
    assert m.phase_margin == pytest.approx(60.0, rel=1e-6)
    assert m.gain_crossover == pytest.approx(8.0, rel=1e-6)


def _hand_loop(design):
    """``L(jω)`` from the PI gains, the lag and the Padé polynomials, without python-control's LTI code."""
    num, den = ct.pade(design.delay, design.pade_order)
    c = design.controller

    def L(w):
        s = 1j * np.asarray(w, dtype=float)
        return ((c.kp + c.ki / s) * np.polyval(num, s) / np.polyval(den, s) / (design.tau * s + 1)
                * design.k_static)

    return L


def _hand_margins(L):
    """Gain and phase margins of ``L`` by bracketing on a dense grid and refining with brentq."""
    w = np.geomspace(1e-3, 1e3, 100001)
    resp = L(w)
    mag, phase = np.abs(resp), np.unwrap(np.angle(resp))

    def cphase(x, ref):  # the continuous phase at x, on the branch of ref
        a = float(np.angle(L(x)))
        return a + 2 * math.pi * round((ref - a) / (2 * math.pi))

    i = np.nonzero(np.diff(np.sign(mag - 1.0)))[0]
    assert i.size == 1, "one gain crossover"
    i = int(i[0])
    wgc = brentq(lambda x: abs(L(x)) - 1.0, w[i], w[i + 1], xtol=1e-14, rtol=1e-15)
    pm = 180.0 + math.degrees(cphase(wgc, phase[i]))
    k = np.nonzero(np.diff(np.sign(phase + math.pi)))[0]
    assert k.size >= 1, "a phase crossover"
    k = int(k[0])
    wpc = brentq(lambda x: cphase(x, phase[k]) + math.pi, w[k], w[k + 1], xtol=1e-14, rtol=1e-15)
    return 1.0 / abs(L(wpc)), pm, wgc, wpc


@pytest.mark.parametrize("which", ["grip", "hold"])
def test_margins_match_an_independent_computation(which, grip_design, hold_design):
    design = grip_design if which == "grip" else hold_design
    gm, pm, wgc, wpc = _hand_margins(_hand_loop(design))
    m = design.margins
    assert m.gain_margin > 1 and m.phase_margin >= 45.0 and m.stability_margin > 0
    assert m.phase_margin == pytest.approx(pm, rel=TOL_MARGIN)
    assert m.gain_crossover == pytest.approx(wgc, rel=TOL_MARGIN)
    assert m.gain_margin == pytest.approx(gm, rel=TOL_MARGIN)
    assert m.phase_crossover == pytest.approx(wpc, rel=TOL_MARGIN)
    # and python-control's own frequency response at the crossovers agrees with the hand loop
    fr = ct.frequency_response(design.loop, np.array([wgc, wpc]))  # a 2-list would be omega_limits
    assert np.abs(fr.complex.ravel()) == pytest.approx(np.abs(_hand_loop(design)([wgc, wpc])), rel=1e-9)


# ---------------------------------------------------------------- closed loop


@pytest.mark.slow  # closed-loop runs
@pytest.mark.parametrize("which", ["grip", "hold"])
def test_closed_loop_reaches_the_target(which, grip_design, hold_design, grip_step):
    design, start = (grip_design, 0.0) if which == "grip" else (hold_design, 0.050)
    resp = grip_step if which == "grip" else uc.simulate_step(design, start)
    assert abs(resp.relative_error) <= TOL_SS
    assert resp.relative_error < 1e-4  # integral action: far inside the bound
    assert math.isfinite(resp.info["SettlingTime"]) and resp.info["SettlingTime"] < resp.time[-1] / 2
    assert not resp.saturated and not resp.notes
    assert resp.output[0] == pytest.approx(start, abs=1e-9)


def test_small_step_follows_the_linear_prediction(grip_design):
    """Around the operating point the nonlinear loop is the LTI loop python-control predicts."""
    start = 0.98
    resp = uc.simulate_step(grip_design, start, duration=3.0, n_points=301)
    g = ct.tf(grip_design.plant)
    c = grip_design.controller.transfer_function()
    k = grip_design.k_static
    # y = k G (u_ff + C e): the step of u_ff is (target − start)/k on the linear model
    closed = ct.minreal(g * (1 + k * c) / (1 + k * c * g), verbose=False)
    lin = start + (grip_design.target - start) * ct.step_response(closed, resp.time).outputs
    step = grip_design.target - start
    assert np.max(np.abs(resp.output - lin)) < 1e-3 * step  # measured 1.1e-4: the nonlinearity over 0.02 N


@pytest.mark.slow  # closed-loop runs
def test_reference_model_removes_the_overshoot(grip_design, grip_step):
    plain = grip_step
    shaped = uc.simulate_step(grip_design, 0.0, reference_model=True, duration=4.0, n_points=201)
    assert plain.info["Overshoot"] > 10.0  # static feed-forward + integral action: ∫e = 0
    assert shaped.info["Overshoot"] < 0.1
    # on the nominal model the shaped loop is the feed-forward's own response (up to the linear
    # interpolation of the sampled reference between the 20 ms samples, largest at contact onset)
    alone = uc.simulate_step(grip_design, 0.0, feedback=False, duration=4.0, n_points=201)
    assert np.max(np.abs(shaped.output - alone.output)) < 1e-3 * grip_design.target


@pytest.mark.slow  # closed-loop runs
@pytest.mark.parametrize("which", ["grip", "hold"])
@pytest.mark.parametrize("ei_factor", [0.8, 1.2])
def test_stiffness_error_feedforward_misses_feedback_does_not(which, ei_factor, grip_design, hold_design):
    design, start = (grip_design, 0.0) if which == "grip" else (hold_design, 0.050)
    plant = replace(ACT, ei=ACT.ei * ei_factor)
    run = dict(plant_actuator=plant, duration=4.0, n_points=201)  # the lag is down to e^-7.8 by then
    alone = uc.simulate_step(design, start, feedback=False, **run)
    closed = uc.simulate_step(design, start, **run)
    assert abs(alone.relative_error) > 2 * TOL_SS
    assert abs(closed.relative_error) <= TOL_SS
    # the direction is physical: a softer actuator bends (and presses) more
    assert np.sign(alone.steady_state_error) == (1 if ei_factor < 1 else -1)
    # the loop keeps its margins on the wrong plant
    m, _ = uc.plant_margins(design, plant)
    assert m.phase_margin >= 45.0 and m.gain_margin > 1.5


def test_grip_measures_zero_force_off_the_plane():
    g = uc.StaticMap(ACT, GRIP)
    assert g(500.0) == 0.0
    assert g(8e3) == pytest.approx(solve_condition(ACT, GRIP.condition(8e3)).force, rel=1e-10)
    assert g(500.0) == 0.0  # lift-off again
    assert g(8e3 + 10) == pytest.approx(solve_condition(ACT, GRIP.condition(8e3 + 10)).force, rel=1e-10)


# ---------------------------------------------------------------- baselines on the dynamic plant


def test_frequency_margins_match_python_control(grip_design):
    """``baseline.frequency_margins`` on a sampled loop against ``control.stability_margins`` on its LTI."""
    from usba_ctrl.control.baseline import frequency_margins

    w = np.geomspace(1e-3, 1e3, 200001)
    L = np.asarray(grip_design.loop(1j * w)).ravel()
    m = frequency_margins(w, L)
    ref = grip_design.margins
    assert m.gain_margin == pytest.approx(ref.gain_margin, rel=1e-6)
    assert m.phase_margin == pytest.approx(ref.phase_margin, rel=1e-6)
    assert m.gain_crossover == pytest.approx(ref.gain_crossover, rel=1e-6)
    assert m.phase_crossover == pytest.approx(ref.phase_crossover, rel=1e-6)
    assert m.stability_margin == pytest.approx(ref.stability_margin, rel=1e-4)


@pytest.fixture(scope="module")
def grip_plant_n8():
    from usba_ctrl.control.baseline import linear_plant

    return linear_plant(ACT, uc.GripForce(contact_dy=0.040, gravity_dir=None), 8e3, delay=DELAY, n=8)


def test_linear_plant_response_and_closed_loop_poles(grip_plant_n8):
    """The modal frequency response and the closed loop's eigenvalues against python-control's state-space
    algebra on the same linearisation (``series``, ``feedback``, ``poles``)."""
    plant = grip_plant_n8
    m = plant.mechanical
    full = ct.series(uc.pressure_plant(plant.tau, plant.delay, plant.pade_order), ct.ss(m.A, m.B[:, None], m.C[None, :],
                                                                                        m.D))
    w = np.array([0.05, 0.7, 3.0, 9.0, 40.0])
    ref = np.asarray(full(1j * w)).ravel()
    assert np.allclose(plant.frequency_response(w), ref, rtol=1e-8, atol=0)
    pid = uc.PID(kp=2000.0, ki=1e4)
    cl = ct.feedback(ct.series(pid.state_space(), full), 1)
    got = np.sort_complex(plant.closed_loop_poles(pid))
    want = np.sort_complex(np.linalg.eigvals(np.asarray(cl.A)))
    assert got.size == want.size
    for z in want:  # every reference pole has a match (orderings of near-equal poles may differ)
        assert np.min(np.abs(got - z)) <= 1e-7 * max(1.0, abs(z))


def test_design_pi_takes_the_highest_qualifying_crossover(grip_plant_n8):
    """The chosen PI crosses over where it was placed with the rule's 60° (unclamped), has GM ≥ 6 dB,
    Ms ≤ 1.7 and a stable closed loop on the plant; the grid's next crossover up fails one of them."""
    from usba_ctrl.control.baseline import design_pi, frequency_margins

    grid = np.geomspace(0.1, 10.0, 120)
    d = design_pi(grip_plant_n8, crossovers=grid)
    L_c = (d.controller.kp + d.controller.ki / (1j * d.crossover)) * grip_plant_n8.frequency_response([d.crossover])[0]
    assert abs(L_c) == pytest.approx(1.0, rel=1e-3)  # the rule's crossover, with its 60°
    assert 180.0 + math.degrees(np.angle(L_c)) == pytest.approx(60.0, abs=0.05)
    assert d.margins.gain_margin_db >= 6.0 and d.sensitivity_peak <= 1.7 and d.max_pole_real < 0
    # another crossover near the resonance may lower the loop's phase margin, never below what Ms allows
    assert d.margins.phase_margin >= math.degrees(2 * math.asin(1 / (2 * d.sensitivity_peak))) - 1e-6
    up = grid[np.searchsorted(grid, d.crossover) + 1]
    w = np.geomspace(1e-4, 1e3, 40000)
    G = grip_plant_n8.frequency_response(w)
    i = np.searchsorted(w, up)
    pid = uc.pi_at_crossover(abs(G[i]), np.unwrap(np.angle(G))[i], float(w[i]), sign=grip_plant_n8.static_gain,
                             max_integrator_lag=89.9)
    m = frequency_margins(w, (pid.kp + pid.ki / (1j * w)) * G)
    fails = (m.gain_margin_db < 6.0, 1 / m.stability_margin > 1.7,
             np.max(grip_plant_n8.closed_loop_poles(pid).real) >= 0)
    assert any(fails)


def test_pi_loop_keeps_the_rate_limit_and_does_not_wind_up():
    """Far below its reference the command ramps at exactly the rate limit up to ``p_max`` and stays there;
    with the integrator held at the limit, it leaves the limit at the first step the error turns."""
    from usba_ctrl.control.baseline import PILoop
    from usba_ctrl.control.reduced import ReducedModel

    P = np.arange(0.0, 30e3 + 1, 1e3)
    model = ReducedModel(P, 1e-4 * P, 5.0, 0.3, 0.5, 0.1, 3, "force")
    for kind in ("pi", "pi_2dof"):
        loop = PILoop(uc.PID(kp=5e3, ki=2e4), model, 20e3, 40e3, kind=kind)
        loop.reset(5e3, 0.5)
        u = [loop.control(0.5, lambda t: 2.5, 0.01 * i) for i in range(500)]
        du = np.diff(np.concatenate([[5e3], u]))
        assert np.max(np.abs(du)) <= 40e3 * 0.01 * (1 + 1e-12)
        assert np.max(u) == pytest.approx(20e3) and u[-1] == pytest.approx(20e3)
        assert du[0] == pytest.approx(400.0)  # at the rate limit from the first step
        after = loop.control(2.6, lambda t: 0.5, 5.0)  # the error turns: off the limit at once
        assert after < 20e3 - 1.0, kind
