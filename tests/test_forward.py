"""The forward model against references it was not derived from (issue: forward static model)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import (
    contact_onset,
    free_roots_reference,
    problem,
    reference_loading_path,
)
from scipy.integrate import simpson
from scipy.optimize import brentq

from usba_ctrl.errors import NoSolutionError
from usba_ctrl.model import rod
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR as ACT
from usba_ctrl.model.equilibrium import Condition
from usba_ctrl.solvers.solve import clear_path_cache, solve

INEXTENSIBLE = replace(ACT, ea=1e13)
GEOM = dict(l0=ACT.l0, e0=ACT.e0, a_in=ACT.a_in, ei=ACT.ei, ea=ACT.ea)

# Mattiasson (1981), Table: inextensible cantilever, vertical tip load, alpha = F L^2 / EI
MATTIASSON = [(1, 0.30172, 0.05643), (2, 0.49346, 0.16064), (5, 0.71379, 0.38763), (10, 0.81061, 0.55500)]


@pytest.mark.parametrize("method", ["rod", "elliptic"])
@pytest.mark.parametrize("alpha,v,h", MATTIASSON)
def test_mattiasson_table(method, alpha, v, h):
    act = INEXTENSIBLE
    eq = solve(0.0, alpha * act.ei / act.l0**2, -math.pi / 2, actuator=act, method=method)
    # the table has five decimals: agreement to within its rounding (plus 1e-6 model error)
    assert abs(-eq.tip_y / act.l0 - v) < 6e-6
    assert abs((act.l0 - eq.tip_x) / act.l0 - h) < 6e-6


@pytest.mark.parametrize("method", ["rod", "elliptic"])
@pytest.mark.parametrize("p_kpa", [0.5, 4.0, 10.0, 16.0])
def test_pure_pressure_is_circular_arc(method, p_kpa):
    P = p_kpa * 1e3
    eq = solve(P, method=method)
    kappa = P * ACT.a_in * ACT.e0 / ACT.ei
    ld = ACT.l0 * (1 + P * ACT.a_in / ACT.ea)
    assert eq.length == pytest.approx(ld, abs=1e-10)
    assert eq.tip_angle == pytest.approx(kappa * ld, abs=1e-10)
    assert eq.tip_x == pytest.approx(math.sin(kappa * ld) / kappa, abs=1e-10)
    assert eq.tip_y == pytest.approx((1 - math.cos(kappa * ld)) / kappa, abs=1e-10)
    # every shape point lies on the circle of radius 1/kappa centred at (0, 1/kappa)
    r = np.hypot(eq.x, eq.y - 1 / kappa)
    assert np.max(np.abs(r - 1 / kappa)) < 1e-10
    assert eq.shape_type == "arc"


def test_reference_loading_path_meets_the_closed_form_arc():
    """The reference itself, checked where the answer is closed form: without load the path ends
    on the arc, and a plane is touched where the arc's tip height reaches it."""
    def arc_tip(P):
        kappa = P * ACT.a_in * ACT.e0 / ACT.ei
        ld = ACT.l0 * (1 + P * ACT.a_in / ACT.ea)
        return math.sin(kappa * ld) / kappa, (1 - math.cos(kappa * ld)) / kappa, kappa * ld

    ref = reference_loading_path(ACT, Condition(9e3))
    x, y, th = arc_tip(9e3)
    assert math.hypot(ref.x - x, ref.y - y) < 1e-11 and abs(ref.theta - th) < 1e-11
    dy = 0.04
    on = contact_onset(reference_loading_path(ACT, Condition(6e3, contact_dy=dy)).notes)
    assert on == pytest.approx(brentq(lambda P: arc_tip(P)[1] - dy, 100.0, 6e3, xtol=1e-9), abs=1e-6)



def test_reference_newton_ends_on_a_noise_floor_above_its_tolerance():
    """The reference's Newton where its residual cannot go below its tolerance, as μ(l0) of the
    20 N buckled rod at rtol 1e-13 circles at ±2.5e-13 N·m (TOL_MU = 1e-13) with last digits that
    differ between machines: a residual that jumps by ±2e-13 across its root 2-cycles, and the
    Newton keeps its best iterate. Where no iterate comes near a root it still fails."""
    from reference import TOL_MU, _newton

    def floor(u):  # slope 1, root at 1, |residual| >= 2e-13 everywhere
        return (u - 1.0) + np.where(u >= 1.0, 2e-13, -2e-13), None

    u, _, _ = _newton(floor, [1.1], TOL_MU, 30)
    assert abs(u[0] - 1.0) < 1e-12
    assert _newton(lambda u: (u**2 + 1.0, None), [0.3], TOL_MU, 30) is None

def _random_cases(seed, n):
    rng = np.random.default_rng(seed)
    cases = []
    for _ in range(n):
        cases.append((rng.uniform(0.5e3, 14e3), rng.uniform(0.05, 2.0), rng.uniform(-math.pi, math.pi)))
    return cases


def test_formulations_agree_on_random_tip_loads():
    seen = set()
    for P, F, psi in _random_cases(7, 14) + [(3e3, 0.49, -math.pi / 2), (12e3, 3.0, -2.5)]:
        try:
            r = solve(P, F, psi)
        except NoSolutionError:
            continue
        e = solve(P, F, psi, method="elliptic")
        seen.add(r.shape_type)
        scale = math.hypot(r.tip_x, r.tip_y)
        assert math.hypot(e.tip_x - r.tip_x, e.tip_y - r.tip_y) < 1e-8 * scale
        assert abs(e.tip_angle - r.tip_angle) < 1e-8 * max(1, abs(r.tip_angle))
        assert abs(e.length - r.length) < 1e-8 * r.length
    assert {"type1", "type2"} <= seen


@pytest.mark.parametrize("P,F,dy", [(6e3, 0.0, 0.04), (10e3, 0.0, 0.08), (12e3, 0.3, 0.08), (15e3, 0.2, 0.04)])
def test_formulations_agree_in_contact(P, F, dy):
    r = solve(P, F, contact_dy=dy)
    e = solve(P, F, contact_dy=dy, method="elliptic")
    assert abs(e.force - r.force) < 1e-8 * r.force
    assert abs(e.tip_x - r.tip_x) < 1e-8 * r.tip_x
    assert abs(e.contact_angle - r.contact_angle) < 1e-8
    assert abs(r.tip_y - dy) < 1e-12


CASES_WITH_EFFECTS = [
    ({}, Condition(9e3, 0.49, -math.pi / 2, None, -math.pi / 2), {}),
    ({"self_weight": {"w": 1.5}}, Condition(9e3, 0.49, -math.pi / 2, None, -math.pi / 2), {"qy": -1.5}),
    ({"self_weight": {"w": 2.0}}, Condition(5e3, 0.3, 0.4, None, -2.0), {"qx": 2.0 * math.cos(-2.0), "qy": 2.0 * math.sin(-2.0)}),
    ({"base_compliance": {"k_base": 2.0}}, Condition(8e3, 0.98, -math.pi / 2), {"k_base": 2.0}),
    ({"pressure_stiffening": {"beta": 3e-5}}, Condition(12e3, 0.49, -math.pi / 2), {"beta": 3e-5}),
    ({"pressure_threshold": {"p0": 1.5e3}}, Condition(7e3, 0.49, -math.pi / 2), {"p0": 1.5e3}),
]


def _same_state(eq, ref, tol):
    """The package's state and the reference's own loading-path state agree: tip x, y, angle, force."""
    assert math.hypot(eq.tip_x - ref.x, eq.tip_y - ref.y) < tol
    assert abs(eq.tip_angle - ref.theta) < tol
    assert abs(eq.length - ref.length) < tol
    assert (eq.force is None) == (ref.force is None)
    if ref.force is not None:
        assert abs(eq.force - ref.force) < tol
        assert abs(eq.contact_angle - ref.theta) < tol


@pytest.mark.parametrize("effects,cond,ref_kw", CASES_WITH_EFFECTS)
def test_rod_matches_independent_shooting_with_effects(effects, cond, ref_kw):
    act = replace(ACT, effects=effects)
    eq = solve(cond.pressure, cond.load, cond.load_dir, gravity_dir=cond.gravity_dir, actuator=act)
    # the reference reads the effects from the actuator as docs/effects.md states them
    kw = problem(act, cond)
    fx, fy = cond.tip_force
    expect = {"fx": fx, "fy": fy, "qx": 0.0, "qy": 0.0, "k_base": math.inf, "beta": 0.0, "p0": 0.0, **ref_kw}
    assert {k: kw[k] for k in expect} == pytest.approx(expect, abs=1e-15)
    ref = reference_loading_path(act, cond)
    _same_state(eq, ref, 1e-8)
    assert not ref.snapped


@pytest.mark.parametrize("P,F,dy", [(11e3, 0.2, 0.08), (6e3, 0.0, 0.04)])
def test_contact_matches_independent_shooting(P, F, dy):
    eq = solve(P, F, contact_dy=dy)
    ref = reference_loading_path(ACT, Condition(P, F, contact_dy=dy))
    _same_state(eq, ref, 1e-8)
    assert abs(eq.tip_y - dy) < 1e-12


def test_rk4_discretisation_accuracy_measured():
    """Record the measurement that chose N_STEPS: fourth-order convergence, < 2e-9 m at 120."""
    cond = Condition(12e3, 3.0, -2.5)
    eq = solve(cond.pressure, cond.load, cond.load_dir)
    ref = reference_loading_path(ACT, cond)
    ref = {"x": ref.x, "y": ref.y}
    errs = {}
    for n in (60, 120):
        fn = rod.rod_newton_function(False, n)
        c = rod.param_vector(ACT, cond)
        u = np.array(eq.unknowns[:1])
        for _ in range(8):
            r, J, out, _ = fn(u, c)
            u = u - float(r) / float(J)
        out = np.asarray(out).ravel()
        errs[n] = math.hypot(out[1] - ref["x"], out[2] - ref["y"])
    assert errs[120] < 2e-9
    assert 8 < errs[60] / errs[120] < 32  # halving h divides the error by ~2^4


@pytest.mark.parametrize("effects,gdir", [({}, None), ({"self_weight": {"w": 1.8}}, -math.pi / 2)])
@pytest.mark.parametrize("P,F,psi,dy", [(8e3, 0.49, -math.pi / 2, None), (10e3, 1.0, 0.7, None), (12e3, 0.1, -math.pi / 2, 0.06)])
def test_statics_base_reactions_balance_loads(effects, gdir, P, F, psi, dy):
    act = replace(ACT, effects=effects)
    eq = solve(P, F, psi, dy, gdir, actuator=act)
    fx, fy = eq.condition.tip_force
    R = eq.force or 0.0
    w = effects.get("self_weight", {}).get("w", 0.0)
    qx, qy = (w * math.cos(gdir), w * math.sin(gdir)) if gdir is not None else (0.0, 0.0)
    # forces: clamp + tip load + contact reaction + distributed load = 0
    assert eq.base_force[0] + fx + qx * act.l0 == pytest.approx(0, abs=1e-12)
    assert eq.base_force[1] + fy - R + qy * act.l0 == pytest.approx(0, abs=1e-12)
    # moments about the base, from the computed shape (Simpson over reference arc length)
    m_loads = eq.tip_x * (fy - R) - eq.tip_y * fx + simpson(eq.x * qy - eq.y * qx, x=eq.s_ref)
    assert eq.base_moment + m_loads == pytest.approx(0, abs=1e-9)


@pytest.mark.parametrize("dy,F", [(0.04, 0.0), (0.08, 0.2)])
def test_contact_onset_force_vanishes(dy, F):
    # the onset as the reference's own loading path locates it (free tip at the plane's height)
    p_on = contact_onset(reference_loading_path(ACT, Condition(12e3, F, contact_dy=dy)).notes)
    with pytest.raises(NoSolutionError):
        solve(p_on - 1.0, F, contact_dy=dy)
    r1 = solve(p_on + 1.0, F, contact_dy=dy).force
    r2 = solve(p_on + 2.0, F, contact_dy=dy).force
    assert 0 < r1 < 1e-3
    assert r2 / r1 == pytest.approx(2.0, rel=1e-2)  # R rises linearly from zero at the onset


@pytest.mark.parametrize("F", [1e-300, 1e-12, 1e-9])
def test_elliptic_small_load_limit_is_exact(F):
    P = 8e3
    eq = solve(P, F, -math.pi / 2, method="elliptic")
    kappa = P * ACT.a_in * ACT.e0 / ACT.ei
    ld = ACT.l0 * (1 + P * ACT.a_in / ACT.ea)
    # the load moves the tip by O(F L^3 / EI): nothing else may differ from the arc
    bound = 1e-13 + 2 * F * ACT.l0**3 / ACT.ei
    assert abs(eq.tip_y - (1 - math.cos(kappa * ld)) / kappa) < bound
    assert abs(eq.tip_x - math.sin(kappa * ld) / kappa) < bound


@settings(max_examples=15, deadline=None)
@given(F=st.floats(0.05, 2.0), psi=st.floats(-3.0, 3.0))
def test_mirrored_load_gives_mirrored_shape(F, psi):
    a = solve(0.0, F, psi)
    b = solve(0.0, F, -psi)
    assert b.tip_x == pytest.approx(a.tip_x, abs=1e-12)
    assert b.tip_y == pytest.approx(-a.tip_y, abs=1e-12)
    assert b.tip_angle == pytest.approx(-a.tip_angle, abs=1e-12)


@settings(max_examples=15, deadline=None)
@given(P=st.floats(0.0, 14e3), F=st.floats(0.0, 1.0))
def test_continuity_in_pressure_and_load(P, F):
    a = solve(P, F)
    b = solve(P + 1.0, F)
    c = solve(P, F + 1e-4)
    # d(tip)/dP is at most ~ l0^2 A e0 / EI per Pa, d(tip)/dF at most ~ l0^3 / EI per N
    assert math.hypot(b.tip_x - a.tip_x, b.tip_y - a.tip_y) < 5 * ACT.l0**2 * ACT.a_in * ACT.e0 / ACT.ei
    assert math.hypot(c.tip_x - a.tip_x, c.tip_y - a.tip_y) < 5e-4 * ACT.l0**3 / ACT.ei


def test_fold_snaps_to_the_stable_state_and_keeps_it():
    """A 1.5 N weight swings over near 12.5–13 kPa: the loading path ends at a fold and snaps."""
    from usba_ctrl.solvers.continuation import free_roots
    from usba_ctrl.solvers.solve import solve_sweep

    up = [Condition(p, 1.5) for p in np.arange(11e3, 13.01e3, 500.0)]
    res = solve_sweep(ACT, up)
    before, after = res[-2], res[-1]
    assert math.degrees(before.tip_angle) < 90 < 180 < math.degrees(after.tip_angle)
    assert any("snapped" in n for n in after.notes)
    # the snapped state is the one the independent reference's own loading path snaps to ...
    ref = reference_loading_path(ACT, Condition(13e3, 1.5))
    assert ref.snapped
    _same_state(after, ref, 1e-8)
    # ... and no equilibrium is left near the branch the actuator was on
    roots = free_roots(ACT, Condition(13e3, 1.5), 13e3)
    assert all(abs(r.out[3] - before.tip_angle) > 0.5 for r in roots)
    assert any(abs(r.out[3] - after.tip_angle) < 1e-9 for r in roots if r.jac > 0)
    # a single solve follows the same loading path; lowering the pressure keeps the new branch
    assert solve(13e3, 1.5).tip_angle == pytest.approx(after.tip_angle, abs=1e-10)
    down = solve_sweep(ACT, up + [Condition(12.5e3, 1.5)])
    assert math.degrees(down[-1].tip_angle) > 180


@pytest.mark.parametrize("w,P,method", [(0.0, 12e3, "rod"), (0.0, 12e3, "elliptic"), (1.5, 13e3, "rod")])
def test_heavy_weight_with_several_equilibria_takes_the_loading_path_branch(w, P, method):
    """A 1.5 N weight below its swing-over pressure: three equilibria (the loading path's, an
    unstable one and a stable swung-over one). Every one is a root of the shooting problem, so a
    reference seeded with the package's answer would accept a wrong branch; the reference's own
    loading path picks the branch, and the package must be on it."""
    act = ACT.with_effect("self_weight", {"w": w}) if w else ACT
    cond = Condition(P, 1.5, -math.pi / 2, None, -math.pi / 2 if w else None)
    roots = free_roots_reference(problem(act, cond), P)
    stable = [r for r in roots if r.jac > 0]
    assert len(roots) == 3 and len(stable) == 2
    ref = reference_loading_path(act, cond)
    assert not ref.snapped
    assert min(abs(ref.theta - r.theta) for r in stable) < 1e-8  # one of the stable roots ...
    assert max(abs(ref.theta - r.theta) for r in stable) > 1.0  # ... and the other is far away
    eq = solve(P, 1.5, -math.pi / 2, gravity_dir=cond.gravity_dir, actuator=act, method=method)
    _same_state(eq, ref, 1e-8)


@pytest.mark.parametrize("w,load", [(0.0, 5.0), (1.5, 5.0), (0.0, 20.0)])
def test_a_load_past_the_buckling_load_buckles_at_zero_pressure(w, load):
    """Tip loads along −x past the unpressurised cantilever's Euler load π²EI/(4 l0²) ≈ 1.2 N. The
    perfect rod (w = 0) meets the bifurcation on the load ramp and buckles (to the side pressure
    bends it); with self-weight the path is smooth. Either way the state is an equilibrium of the
    independent shooting solver, and a stable one (∂μ(l0)/∂μ(0) > 0), not the straight rod."""
    act = ACT.with_effect("self_weight", {"w": w}) if w else ACT
    assert load > math.pi**2 * act.ei / (4 * act.l0**2)
    eq = solve(5e3, load=load, load_dir=math.pi, gravity_dir=-math.pi / 2 if w else None, actuator=act)
    assert eq.converged and abs(eq.tip_y) > 0.03
    if w == 0:
        assert any("snapped" in n for n in eq.notes) and eq.tip_y > 0
    # the reference ramps the load on itself (buckling, a tie to the side pressure bends towards)
    ref = reference_loading_path(act, Condition(5e3, load, math.pi, None, -math.pi / 2 if w else None))
    assert ref.snapped == (w == 0)
    _same_state(eq, ref, 1e-7)
    # stable by the reference's own measure: the tip moment grows with the base moment
    assert ref.jac > 0


def test_a_failed_elliptic_refinement_does_not_stale_the_next_row(monkeypatch):
    """Up past the 1.5 N weight's snap (12.5–13 kPa) and back to 12.5 kPa: the last row is on the
    snapped branch only if it starts from the 13 kPa state. When the elliptic refinement of the
    13 kPa row fails, the next row must still start from that row's rod state, not from 12 kPa."""
    from usba_ctrl.errors import ConvergenceError
    from usba_ctrl.model import elliptic
    from usba_ctrl.solvers.continuation import loading_path
    from usba_ctrl.solvers.solve import solve_condition, solve_sweep

    conds = [Condition(12e3, 1.5), Condition(13e3, 1.5), Condition(12.5e3, 1.5)]
    refine = elliptic.refine_elliptic

    def failing(act, cond, eq):
        if cond.pressure == 13e3:
            raise ConvergenceError("refinement failed (test)")
        return refine(act, cond, eq)

    monkeypatch.setattr(elliptic, "refine_elliptic", failing)
    res = solve_sweep(ACT, conds, method="elliptic")
    assert isinstance(res[1], ConvergenceError)
    monkeypatch.setattr(elliptic, "refine_elliptic", refine)
    # the reference: a fresh elliptic solve of the last row, started from the 13 kPa rod state
    fresh = solve_condition(ACT, conds[2], method="elliptic", start=loading_path(ACT, conds[1]))
    assert math.degrees(fresh.tip_angle) > 180  # the snapped branch, not the one 12 kPa was on
    last = res[2]
    assert last.method == "elliptic"
    assert last.tip_angle == pytest.approx(fresh.tip_angle, abs=1e-9)
    assert math.hypot(last.tip_x - fresh.tip_x, last.tip_y - fresh.tip_y) < 1e-9
    # and the same state as the sweep without the failure; the reference's own sweep (up past the
    # snap, then down) finds it
    assert solve_sweep(ACT, conds, method="elliptic")[2].tip_angle == pytest.approx(last.tip_angle, abs=1e-9)
    ref = reference_loading_path(ACT, conds[2], start=reference_loading_path(ACT, conds[1]))
    assert math.hypot(last.tip_x - ref.x, last.tip_y - ref.y) < 1e-6
    assert last.tip_angle == pytest.approx(ref.theta, abs=1e-6)


def _newton_failing_in_the_event_search(monkeypatch, fail_calls):
    """Make the rod Newton fail on the first ``fail_calls`` pre-event-mode solves made while a
    contact event is being located (``_switch`` on the stack); record where contact starts."""
    import sys

    from usba_ctrl.solvers import continuation, path

    newton, follow = continuation.newton, continuation.follow
    failed, starts = [0], []

    def failing_newton(mode, u0, c):
        f, locating = sys._getframe(1), False
        while f is not None:
            locating |= f.f_code.co_name == "_switch" and f.f_globals.get("__name__") == path.__name__
            f = f.f_back
        if locating and mode == "free" and failed[0] < fail_calls:
            failed[0] += 1
            return None
        return newton(mode, u0, c)

    def spying_follow(act, cond, state, target, history=()):
        if state.mode == "contact":
            starts.append(state)
        return follow(act, cond, state, target, history)

    monkeypatch.setattr(continuation, "newton", failing_newton)
    monkeypatch.setattr(continuation, "follow", spying_follow)
    return failed, starts


@pytest.mark.parametrize("dy,F", [(0.04, 0.0), (0.08, 0.2)])
def test_contact_onset_is_located_when_newton_fails_in_the_bisection(monkeypatch, dy, F):
    """A Newton failure at a trial pressure of the event search must not make the state before
    the event the onset: contact starts at the pressure where the free tip reaches the plane
    (root of the free solves, scipy's brentq), with zero force."""
    p_on = brentq(lambda P: solve(P, F).tip_y - dy, 0.5e3, 12e3, xtol=1e-9)
    good = solve(p_on + 50.0, F, contact_dy=dy)
    failed, starts = _newton_failing_in_the_event_search(monkeypatch, fail_calls=1)
    clear_path_cache()  # the path from zero again, through the event search
    eq = solve(p_on + 50.0, F, contact_dy=dy)
    assert failed[0] == 1
    onset = starts[0]
    assert onset.pressure == pytest.approx(p_on, abs=1e-6)
    assert abs(onset.u[1]) < 1e-9  # the force at the onset [N]
    assert eq.force == pytest.approx(good.force, rel=1e-9)


def test_contact_onset_that_cannot_be_located_is_an_error(monkeypatch):
    """If Newton fails at every trial pressure of the event search, the solve fails loudly."""
    from usba_ctrl.errors import ConvergenceError

    dy, F = 0.04, 0.0
    p_on = brentq(lambda P: solve(P, F).tip_y - dy, 0.5e3, 12e3, xtol=1e-9)
    _, starts = _newton_failing_in_the_event_search(monkeypatch, fail_calls=10**9)
    with pytest.raises(ConvergenceError, match="contact onset"):
        solve(p_on + 50.0, F, contact_dy=dy)
    assert not starts


@pytest.mark.parametrize("contact", [False, True], ids=["free", "contact"])
def test_newton_states_ended_on_predicted_convergence_hold_when_evaluated(monkeypatch, contact):
    """A Newton solve that takes its last step without evaluating it (the residual predicted from
    quadratic convergence) must return a state whose residual, evaluated afresh, is within the
    tolerance, and whose outputs (carried along the step to first order) are the outputs there."""
    from usba_ctrl.solvers import continuation

    states = []
    real_newton = continuation.newton

    def spy(mode, u0, c):
        s = real_newton(mode, u0, c)
        if s is not None:
            states.append((s, np.array(c)))
        return s

    monkeypatch.setattr(continuation, "newton", spy)
    clear_path_cache()
    for p in np.linspace(3e3, 15e3, 5):
        solve(p, 0.0 if contact else 0.6, contact_dy=0.06 if contact else None)
    assert states
    # the solves end one step after a measured residual: re-measure at the returned unknowns
    predicted = [(s, c) for s, c in states if s.iterations > 0]
    for s, c in predicted:
        fn = rod.rod_newton_function(s.mode == "contact")
        cc = c if s.mode == "contact" else c[: fn.size1_in(1)]
        r, _, out, _ = (np.asarray(v) for v in fn(np.array(s.u), cc))
        assert np.all(np.abs(r.ravel()) <= np.array([continuation.TOL_MU, continuation.TOL_Y])[: r.size])
        np.testing.assert_allclose(s.out, out.ravel(), rtol=1e-13, atol=1e-14)


@pytest.mark.parametrize("cond", [Condition(8e3, 0.49), Condition(12e3, 0.98), Condition(4e3, 0.98),
                                  Condition(14e3, 0.2), Condition(12e3, 0.0, contact_dy=0.04),
                                  Condition(10e3, 0.3, contact_dy=0.08)])
def test_one_family_warm_solve_finds_the_general_forms_root(cond):
    """The warm Newton built on one shape family alone gives the root of the general elliptic form
    (which selects the family by the sign of C), and the other family's says its answer is not
    in that family."""
    from usba_ctrl.model.elliptic import elliptic_params, family_of, family_warm_function, warm_function

    eq = solve(cond.pressure, cond.load, contact_dy=cond.contact_dy, method="elliptic")
    contact, pure = cond.contact_dy is not None, cond.contact_dy is not None and cond.load == 0
    branch = 1 if eq.theta[1] - eq.theta[0] >= 0 else -1
    p = elliptic_params(ACT, cond)
    u0 = np.array(eq.unknowns) * (1 + 1e-3)
    u_ref, out_ref = (np.asarray(v).ravel() for v in warm_function(contact, branch, pure)(u0, p))
    fam = "a" if out_ref[6] > 0 else "b"
    assert family_of(np.array(eq.unknowns), p, contact, pure) == fam
    u, out = (np.asarray(v).ravel() for v in family_warm_function(contact, branch, pure, fam)(u0, p))
    np.testing.assert_allclose(u, u_ref, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(out, out_ref, rtol=1e-12, atol=1e-14)
    _, out_other = (np.asarray(v).ravel() for v in
                    family_warm_function(contact, branch, pure, "b" if fam == "a" else "a")(u0, p))
    assert not out_other[5] > 0.5


@pytest.mark.parametrize("pressure,load", [(8545.45, 0.839), (8727.27, 0.860)])
def test_elliptic_refinement_where_the_base_curvature_nearly_vanishes(pressure, load):
    """Near the boundary between shape types the base curvature is almost zero: the elliptic
    equations must still be solved on the right branch (they once failed with 'not finite',
    after a branch read from the sign of θ's first step), agreeing with the rod formulation."""
    rod_eq = solve(pressure, load)
    assert abs(rod_eq.theta[1] - rod_eq.theta[0]) < 1e-3  # the base is nearly straight in bending
    ell = solve(pressure, load, method="elliptic")
    np.testing.assert_allclose([ell.tip_x, ell.tip_y, ell.tip_angle], [rod_eq.tip_x, rod_eq.tip_y, rod_eq.tip_angle],
                               rtol=0, atol=1e-8)
