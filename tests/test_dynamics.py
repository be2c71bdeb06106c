"""The dynamic model against what is known: the static model, Euler–Bernoulli, energy, a pressure step."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from usba_ctrl.dynamics.analysis import equilibrium, natural_frequencies
from usba_ctrl.dynamics.model import DEFAULT_N, build_model, dyn_index, dynamic_param_vector, state_from_shape, straight_state
from usba_ctrl.dynamics.params import DYN_PARAMS
from usba_ctrl.dynamics.simulate import energy_integrator, simulate
from usba_ctrl.errors import UsageError
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR, actuator_from_dict, actuator_to_toml
from usba_ctrl.model.equilibrium import HANGING, Condition
from usba_ctrl.solvers.solve import solve_condition

ACT = DEFAULT_ACTUATOR
EB_BETA_L = (1.8751040687, 4.6940911330, 7.8547574382)  # roots of 1 + cos βL cosh βL = 0


def _dynamic_equilibrium(n, act, cond, contact_k=None):
    """The dynamic model's rest state at ``cond`` by Newton, started from the static shape."""
    eq = solve_condition(act, cond)
    model = build_model(n)
    kw = {} if contact_k is None else {"contact_k": contact_k}
    p = dynamic_param_vector(act, cond, **kw)
    x0 = state_from_shape(model, act, eq.s_ref, eq.x, eq.y, cond.pressure)
    return eq, equilibrium(model, p, cond.pressure, x0)


def _errors(eq, d):
    """Tip x, tip y, tip angle and contact force of ``d`` relative to the static ``eq``'s scale."""
    scale = math.hypot(eq.tip_x, eq.tip_y)
    out = [(d.tip_x - eq.tip_x) / scale, (d.tip_y - eq.tip_y) / scale, (d.tip_angle - eq.tip_angle) / abs(eq.tip_angle)]
    if eq.force is not None:
        out.append((d.force - eq.force) / eq.force)
    return np.array(out)


CASES = {
    "free_loaded": (ACT, Condition(10e3, 0.3, HANGING)),
    "contact": (ACT, Condition(15e3, 0.0, HANGING, 0.04)),
    "effects": (ACT.with_effect("self_weight", {"w": 1.8}).with_effect("base_compliance", {"k_base": 3.0})
                .with_effect("pressure_stiffening", {"beta": 2e-5}),
                Condition(12e3, 0.2, 0.0, None, HANGING)),
    # EI(S) = EI·(1 − 0.3·S/l0) at the vertices and a 0.2 N hanging end cap on top of a sideways load
    "taper_tip_weight": (ACT.with_effect("stiffness_taper", {"taper": 0.3}).with_effect("tip_weight", {"w_tip": 0.2}),
                         Condition(12e3, 0.1, 0.0, None, HANGING)),
    # the same finger pressing on the plane: the end cap's weight adds to the rod's push
    "taper_tip_weight_contact": (ACT.with_effect("stiffness_taper", {"taper": 0.3})
                                 .with_effect("tip_weight", {"w_tip": 0.2}),
                                 Condition(15e3, 0.0, HANGING, 0.04, HANGING)),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(CASES))
def test_equilibria_converge_to_the_static_model(case):
    """Second order in N (error ratio 4 per halving of h); Richardson from N = 32, 64 agrees to 1e-6 relative."""
    act, cond = CASES[case]
    k = 1e9 if cond.contact_dy is not None else None  # penetration R/k below 1e-8 of the tip's distance
    errs = {}
    for n in (16, 32, 64):
        eq, d = _dynamic_equilibrium(n, act, cond, k)
        errs[n] = _errors(eq, d)
        if eq.force is not None:
            # the penalty: the tip sits R/k above the plane, independently of N
            assert d.tip_y - cond.contact_dy == pytest.approx(d.force / k, rel=1e-6)
            errs[n] = np.delete(errs[n], 1)
    assert np.all(np.abs(errs[32]) < 1e-3)
    ratio = np.abs(errs[32]) / np.abs(errs[64])
    assert np.all((ratio > 3.6) & (ratio < 4.4)), ratio
    richardson = (4 * errs[64] - errs[32]) / 3
    assert np.all(np.abs(richardson) < 1e-6), richardson


def test_tapered_rod_under_pressure_alone_matches_its_closed_form():
    """``stiffness_taper`` alone: with no load the moment balance is ``EI(S)·κ = M_p`` and ``N = 0``, so
    ``θ(S) = −(1 + ε) M_p l0/(EI·t)·ln(1 − t S/l0)`` with ``ε = P A_in/EA``, and the tip is its quadrature.

    The dynamic model's vertex curvatures make that integral a trapezoid rule: second order in N,
    and the Richardson extrapolation of N = 32, 64 meets the closed form to 1e-6 relative."""
    from scipy.integrate import quad

    taper, P = 0.3, 8e3
    act = ACT.with_effect("stiffness_taper", {"taper": taper})
    eps, mp = P * act.a_in / act.ea, P * act.a_in * act.e0

    def theta(S):
        return -(1 + eps) * mp * act.l0 / (act.ei * taper) * math.log(1 - taper * S / act.l0)

    ref = np.array([theta(act.l0)] + [quad(lambda S, f=f: (1 + eps) * f(theta(S)), 0, act.l0,
                                           epsabs=1e-14, epsrel=1e-13)[0] for f in (math.cos, math.sin)])
    scale = np.array([abs(ref[0]), act.l0, act.l0])
    eq = solve_condition(act, Condition(P))  # only the start of Newton
    errs = {}
    for n in (16, 32, 64):
        model = build_model(n)
        p = dynamic_param_vector(act, Condition(P))
        d = equilibrium(model, p, P, state_from_shape(model, act, eq.s_ref, eq.x, eq.y, P))
        errs[n] = (np.array([d.tip_angle, d.tip_x, d.tip_y]) - ref) / scale
    assert np.all(np.abs(errs[32]) > 1e-5)  # the taper is felt: a uniform rod would be off by far more
    ratio = np.abs(errs[32]) / np.abs(errs[64])
    assert np.all((ratio > 3.9) & (ratio < 4.1)), ratio
    richardson = (4 * errs[64] - errs[32]) / 3
    assert np.all(np.abs(richardson) < 1e-6), richardson


def test_tip_weight_is_a_dead_tip_force_along_gravity():
    """``tip_weight`` ``w_tip`` with gravity hanging is, by definition, a logged load ``w_tip`` hanging: the same
    rest state of the dynamic model (free and on the plane), and the effect is not a no-op."""
    model = build_model(16)
    w_tip = 0.2
    act = ACT.with_effect("tip_weight", {"w_tip": w_tip})
    for contact_dy in (None, 0.04):
        cond = Condition(12e3, 0.0, HANGING, contact_dy, HANGING)
        loaded = Condition(12e3, w_tip, HANGING, contact_dy, HANGING)
        eq = solve_condition(ACT, loaded)  # the start of Newton for both
        x0 = state_from_shape(model, ACT, eq.s_ref, eq.x, eq.y, 12e3)
        d_eff = equilibrium(model, dynamic_param_vector(act, cond), 12e3, x0)
        d_load = equilibrium(model, dynamic_param_vector(ACT, loaded), 12e3, x0)
        d_none = equilibrium(model, dynamic_param_vector(ACT, cond), 12e3, x0)
        a = np.array([d_eff.tip_x, d_eff.tip_y, d_eff.tip_angle, d_eff.force])
        b = np.array([d_load.tip_x, d_load.tip_y, d_load.tip_angle, d_load.force])
        c = np.array([d_none.tip_x, d_none.tip_y, d_none.tip_angle, d_none.force])
        assert np.allclose(a, b, rtol=1e-9, atol=1e-12)
        if contact_dy is None:
            assert np.max(np.abs(a - c)[:2]) > 1e-3  # the cap moves the free tip by millimetres
        else:
            assert abs(a[3] - c[3]) > 0.25 * w_tip  # on the plane it changes the contact force


def test_natural_frequencies_match_euler_bernoulli():
    """In vacuum, no pressure, damping or drag: β_n L within 1 % at the default N; second order in N."""
    rel = {}
    for n in (16, DEFAULT_N):
        model = build_model(n)
        p = dynamic_param_vector(ACT, vacuum=True, overrides={"damping": 0.0})
        mu = p[dyn_index("mass_per_length")]
        w = natural_frequencies(model, p, straight_state(model, ACT), 3)
        eb = np.array(EB_BETA_L) ** 2 / ACT.l0 ** 2 * math.sqrt(ACT.ei / mu)
        rel[n] = w / eb - 1
    assert DEFAULT_N == 32
    assert np.all(np.abs(rel[DEFAULT_N]) < 0.01), rel
    order = np.log2(np.abs(rel[16]) / np.abs(rel[DEFAULT_N]))
    assert np.all((order > 1.8) & (order < 2.2)), order


def test_added_mass_lowers_frequencies_by_the_mass_ratio():
    """Water's added mass (normal to the rod) scales every bending frequency by √(m/(m + m_a)) about the straight rod."""
    model = build_model(16)
    pv = dynamic_param_vector(ACT, vacuum=True, overrides={"damping": 0.0})
    pw = dynamic_param_vector(ACT, overrides={"damping": 0.0, "cd_normal": 0.0, "cd_tangential": 0.0})
    x = straight_state(model, ACT)
    m, ma = pw[dyn_index("mass_per_length")], pw[dyn_index("added_mass_per_length")]
    assert ma == pytest.approx(1000.0 * math.pi * 0.070 ** 2 / 4)
    ratio = natural_frequencies(model, pw, x) / natural_frequencies(model, pv, x)
    assert np.allclose(ratio, math.sqrt(m / (m + ma)), rtol=1e-9)


@pytest.mark.slow
def test_energy_conserved_without_damping_and_decays_with_it():
    """Released from a loaded shape in vacuum: E − W constant to the integrator's tolerance; with damping E falls."""
    model = build_model(8)
    rtol = 1e-10
    for eta in (0.0, 0.01):
        over = {"damping": eta}
        loaded = dynamic_param_vector(ACT, Condition(0.0, 0.2, math.pi / 2), vacuum=True, overrides=over)
        start = equilibrium(model, loaded, 0.0, straight_state(model, ACT)).x
        p = dynamic_param_vector(ACT, vacuum=True, overrides=over)
        F = energy_integrator(model, 0.05, rtol=rtol, atol=1e-14)
        e0 = float(model.energy(start, 0.0, p)[0])
        x = np.append(start, 0.0)
        energies, balance = [e0], []
        for _ in range(40):  # 2 s, several periods of the first mode (≈ 0.4 s)
            x = np.asarray(F(x0=x, p=np.concatenate([[0.0], p]))["xf"]).ravel()
            e = float(model.energy(x[:-1], 0.0, p)[0])
            energies.append(e)
            balance.append(e - x[-1] - e0)
        if eta == 0.0:
            assert max(abs(b) for b in balance) < 1e3 * rtol * e0
            assert max(energies) - min(energies) < 0.01 * e0  # and the motion is real, not damped
        else:
            assert np.all(np.diff(energies) < 0)
            assert energies[-1] < 0.9 * e0


@pytest.mark.slow
def test_pressure_step_settles_on_the_static_answer():
    """A 0 → 10 kPa step (fixed-step ROS2 and CVODES) ends at the static state, within the N = 16 discretisation error."""
    n = 16
    model = build_model(n)
    cond = Condition(10e3)
    p = dynamic_param_vector(ACT, cond, overrides={"damping": 0.3})  # ζ₁ ≈ 0.35: settled in 15 s
    x0 = straight_state(model, ACT)
    steps = 3000  # 15 s at 5 ms
    X = simulate(model, x0, np.full(steps, cond.pressure), p, 5e-3)
    eq = solve_condition(ACT, cond)
    tip = X[-1, 2 * n - 2:2 * n]
    dyn_eq = equilibrium(model, p, cond.pressure, X[-1])
    assert np.max(np.abs(X[-1, 2 * n:4 * n])) < 1e-4  # at rest
    assert np.allclose(tip, [dyn_eq.tip_x, dyn_eq.tip_y], atol=2e-5)
    assert np.allclose(tip, [eq.tip_x, eq.tip_y], atol=1e-3)  # N = 16 is 2.5e-4 m off the static model
    Xc = simulate(model, x0, np.full(15, cond.pressure), p, 1.0, method="cvodes")
    assert np.allclose(Xc[-1, 2 * n - 2:2 * n], tip, atol=5e-5)


def test_dynamics_table_round_trips_and_old_files_load():
    base = {"l0_mm": 394.0, "e0_mm": 14.3, "a_in_mm2": 2668.0, "density_kg_m3": 1150.0}
    old = actuator_from_dict(base)
    assert old.dynamics == {}
    act = actuator_from_dict({**base, "dynamics": {"cd_normal": 1.5, "damping_s": 0.02, "outer_diameter_mm": 60.0}})
    assert act.dynamics == {"cd_normal": 1.5, "damping": 0.02, "outer_diameter": 0.06}
    import tomllib

    again = actuator_from_dict(tomllib.loads(actuator_to_toml(act)))
    assert again.dynamics == pytest.approx(act.dynamics)
    for bad in ({"cd_norm": 1.0}, {"cd_normal": -1.0}, {"damping_s": float("nan")}, {"cd_normal": True}):
        with pytest.raises(UsageError):
            actuator_from_dict({**base, "dynamics": bad})
    p = dynamic_param_vector(replace(act, dynamics={}))
    assert p[dyn_index("cd_normal")] == next(q.default for q in DYN_PARAMS if q.symbol == "cd_normal")


# ---------------------------------------------------------------- identification


def test_step_log_parses_and_rejects_bad_input(tmp_path):
    from usba_ctrl.dynamics.identify import StepLog, parse_step_log, read_step_log, write_step_log

    log = StepLog(np.array([0.0, 0.01, 0.02]), np.array([0.0, 5e3, 5e3]), np.array([0.394, 0.39, np.nan]),
                  np.array([0.0, 0.01, 0.02]))
    path = tmp_path / "step.csv"
    write_step_log(path, log)
    again = read_step_log(path)
    assert np.allclose(again.command, log.command) and np.isnan(again.tip_x[2])
    assert again.dt == pytest.approx(0.01)
    head = "time_s,pressure_kpa,tip_x_mm,tip_y_mm\n"
    for bad, words in ((head.replace("time_s", "t") + "0,0,1,1\n0.1,0,1,1\n", "header"),
                       (head + "0,0,1,1\n0.1,-1,1,1\n", "negative"),
                       (head + "0,0,1,1\n0.1,x,1,1\n", "not a number"),
                       (head + "0,0,1,1\n0,0,1,1\n", "increase"),
                       (head + "0,0,1,1\n0.1,0,1,1\n0.3,0,1,1\n", "uniform"),
                       (head + "0,,1,1\n0.1,0,1,1\n", "empty")):
        with pytest.raises(UsageError, match=words):
            parse_step_log(bad, "s.csv")


@pytest.mark.slow
def test_fit_recovers_damping_and_drag_within_their_intervals():
    """Synthetic step (10 kPa, 0.3 mm tip noise), truth away from the defaults the fit starts from."""
    from usba_ctrl.dynamics.identify import fit_dynamic, synthetic_step_log

    cond = Condition(0.0)
    truth = {"damping": 0.03, "cd_normal": 2.0}
    log = synthetic_step_log(ACT, cond, truth, noise_m=3e-4, seed=1, duration=3.0)
    fit = fit_dynamic(ACT, cond, log)
    assert fit.converged
    for name, value in truth.items():
        assert fit.start[name] != value
        lo, hi = fit.intervals[name]
        assert lo <= value <= hi, (name, fit.intervals)
        assert hi - lo < 0.2 * value  # an informative interval, not a vacuous one
    assert fit.rms_m == pytest.approx(3e-4, rel=0.1)


@pytest.mark.slow
def test_fixed_step_contact_settles_on_the_static_force():
    """A free tip stepped onto the plane (ROS2, 5 ms): the force at rest is the static model's, not a chatter."""
    from usba_ctrl.dynamics.identify import rest_state

    n = 16
    model = build_model(n)
    cond = Condition(8e3, 0.0, HANGING, 0.04)
    p = dynamic_param_vector(ACT, cond, overrides={"damping": 0.3})
    x0 = rest_state(model, ACT, p, 0.5e3)
    X = simulate(model, x0, np.full(2000, cond.pressure), p, 5e-3)
    force = [float(np.asarray(model.outputs(x, 0.0, p))[3, 0]) for x in X[-200:]]
    eq = solve_condition(ACT, cond)
    assert np.ptp(force) < 1e-3 * eq.force  # at rest on the plane
    assert np.mean(force) == pytest.approx(eq.force, rel=5e-3)  # N = 16 discretisation


@pytest.mark.parametrize("contact_dy", [None, 0.04], ids=["free", "contact"])
def test_linearisation_matches_central_differences(contact_dy):
    """``analysis.linearise`` (CasADi's Jacobians) against central differences of ``f`` and of the output,
    column by column, at a rest state: free (tip height) and on the plane (contact force)."""
    from usba_ctrl.dynamics.analysis import linearise, static_rest_state
    from usba_ctrl.dynamics.model import OUTPUT_NAMES

    n = 8
    model = build_model(n)
    cond = Condition(8e3, 0.0, HANGING, contact_dy)
    p = dynamic_param_vector(ACT, cond)
    x = static_rest_state(model, ACT, p, cond).x
    output = "tip_y" if contact_dy is None else "force"
    lin = linearise(model, p, x, output)

    def f(z):
        return np.asarray(model.f(z, 8e3, p)).ravel()[:4 * n]

    def y(z):
        return float(np.asarray(model.outputs(z, 8e3, p)).ravel()[OUTPUT_NAMES.index(output)])

    scale = np.max(np.abs(lin.A))
    for j in list(range(0, 4 * n, 3)) + [model.pressure_index]:
        h = 1e-7 if j < 2 * n else (1e-5 if j < 4 * n else 1.0)  # m, m/s, Pa
        e = np.zeros(model.nx)
        e[j] = h
        col = (f(x + e) - f(x - e)) / (2 * h)
        dy = (y(x + e) - y(x - e)) / (2 * h)
        ref_col, ref_y = (lin.B, lin.D) if j == model.pressure_index else (lin.A[:, j], lin.C[j])
        assert np.max(np.abs(col - ref_col)) <= 1e-6 * (scale if j < 4 * n else np.max(np.abs(lin.B))), j
        assert dy == pytest.approx(ref_y, rel=1e-5, abs=1e-9 * max(1.0, abs(ref_y))), j
    assert lin.pressure == 8e3
    # the static gain dy/dP equals the static model's along the loading path (to the N = 8 error)
    eq_lo, eq_hi = (solve_condition(ACT, replace(cond, pressure=8e3 + s)) for s in (-50.0, 50.0))
    meas = (lambda e: e.tip_y) if contact_dy is None else (lambda e: e.force)
    assert lin.static_gain == pytest.approx((meas(eq_hi) - meas(eq_lo)) / 100.0, rel=0.02)


def test_simulated_plant_is_the_fixed_step_simulation():
    """``SimulatedPlant`` advanced sample by sample equals ``simulate`` over the same command (ROS2, 5 ms)."""
    from usba_ctrl.dynamics.simulate import SimulatedPlant

    n = 8
    cond = Condition(4e3)
    plant = SimulatedPlant(ACT, cond, 4e3, n=n, dt=0.01, substeps=2)
    model = build_model(n)
    x0 = plant.x.copy()
    commands = np.repeat([6e3, 5e3, 7e3], 5)
    for u in commands:
        plant.advance(u)
    X = simulate(model, x0, np.repeat(commands, 2), plant.p, 5e-3)
    assert np.allclose(plant.x, X[-1], rtol=1e-12, atol=1e-12)
    assert plant.pressure == pytest.approx(X[-1, model.pressure_index], rel=1e-12)
    assert plant.output("tip_y") == pytest.approx(float(np.asarray(model.outputs(X[-1], 0.0, plant.p))[1, 0]))
