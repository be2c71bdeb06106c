"""The effects added for issue 15 (stiffness_taper, tip_weight) against references they were not derived from."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from reference import problem, reference_loading_path
from scipy.integrate import quad

from usba_ctrl.errors import UsageError
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR as ACT
from usba_ctrl.model.effects import REGISTRY, from_public
from usba_ctrl.model.equilibrium import Condition
from usba_ctrl.solvers.solve import check_method, solve

DOWN = -math.pi / 2


def _same(eq, ref, tol):
    assert math.hypot(eq.tip_x - ref.x, eq.tip_y - ref.y) < tol
    assert abs(eq.tip_angle - ref.theta) < tol
    assert abs(eq.length - ref.length) < tol


@pytest.mark.parametrize("taper", [0.3, 0.7])
@pytest.mark.parametrize("p_kpa", [4.0, 10.0])
def test_taper_pure_pressure_matches_the_closed_form(taper, p_kpa):
    """No tip load: n = 0, so the stretch is 1 + F_p/EA and θ'(S) = stretch·M_p/(EI·(1 − τS/l0)):
    θ(S) = −stretch·M_p·l0/(EI·τ)·ln(1 − τS/l0); x, y by quadrature of cos θ, sin θ."""
    act = ACT.with_effect("stiffness_taper", {"taper": taper})
    P = p_kpa * 1e3
    fp, mp = P * act.a_in, P * act.a_in * act.e0
    lam = 1 + fp / act.ea
    c = lam * mp * act.l0 / (act.ei * taper)

    def theta(S):
        return -c * math.log(1 - taper * S / act.l0)

    x = lam * quad(lambda S: math.cos(theta(S)), 0, act.l0, epsabs=1e-14, epsrel=1e-13)[0]
    y = lam * quad(lambda S: math.sin(theta(S)), 0, act.l0, epsabs=1e-14, epsrel=1e-13)[0]
    eq = solve(P, actuator=act)
    assert eq.tip_angle == pytest.approx(theta(act.l0), abs=1e-8)
    assert math.hypot(eq.tip_x - x, eq.tip_y - y) < 1e-8
    assert eq.length == pytest.approx(lam * act.l0, abs=1e-10)
    # and the taper bends it more than the uniform rod
    assert eq.tip_angle > solve(P, actuator=ACT).tip_angle + 0.05


@pytest.mark.parametrize("effects,cond", [
    ({"stiffness_taper": {"taper": 0.4}}, Condition(9e3, 0.49, DOWN, None, DOWN)),
    ({"stiffness_taper": {"taper": 0.5}, "pressure_stiffening": {"beta": 3e-5}}, Condition(12e3, 0.3, DOWN)),
    ({"stiffness_taper": {"taper": 0.3}, "self_weight": {"w": 1.5}}, Condition(8e3, 0.2, -2.0, None, DOWN)),
    ({"tip_weight": {"w_tip": 0.4}}, Condition(9e3, 0.2, DOWN, None, DOWN)),
    ({"tip_weight": {"w_tip": -0.3}, "self_weight": {"w": -1.0}}, Condition(7e3, 0.0, 0.0, None, -2.5)),
])
def test_new_effects_match_independent_shooting(effects, cond):
    act = replace(ACT, effects=effects)
    kw = problem(act, cond)
    assert kw["taper"] == effects.get("stiffness_taper", {}).get("taper", 0.0)
    ref = reference_loading_path(act, cond)
    eq = solve(cond.pressure, cond.load, cond.load_dir, gravity_dir=cond.gravity_dir, actuator=act)
    _same(eq, ref, 1e-8)


@pytest.mark.parametrize("w_tip,P,F,psi,g", [(0.3, 8e3, 0.0, 0.0, DOWN), (0.5, 11e3, 0.2, 0.3, -2.0),
                                             (-0.4, 6e3, 0.1, DOWN, DOWN)])
@pytest.mark.parametrize("method", ["rod", "elliptic"])
def test_tip_weight_equals_a_logged_load_along_gravity(w_tip, P, F, psi, g, method):
    """A tip weight w adds the dead force w·(cos g, sin g) to the logged load."""
    act = ACT.with_effect("tip_weight", {"w_tip": w_tip})
    eq = solve(P, F, psi, gravity_dir=g, actuator=act, method=method)
    fx, fy = F * math.cos(psi) + w_tip * math.cos(g), F * math.sin(psi) + w_tip * math.sin(g)
    same = solve(P, math.hypot(fx, fy), math.atan2(fy, fx), gravity_dir=g, actuator=ACT, method=method)
    scale = math.hypot(same.tip_x, same.tip_y)
    assert math.hypot(eq.tip_x - same.tip_x, eq.tip_y - same.tip_y) < 1e-10 * scale
    assert eq.tip_angle == pytest.approx(same.tip_angle, abs=1e-10)
    assert eq.base_force == pytest.approx(same.base_force, abs=1e-10)


@pytest.mark.parametrize("w_tip,P,F,psi,g,dy", [(0.3, 8e3, 0.0, 0.0, DOWN, None), (0.6, 12e3, 0.3, 0.5, -2.2, None),
                                                (0.2, 11e3, 0.0, 0.0, DOWN, 0.06), (0.3, 12e3, 0.1, DOWN, DOWN, 0.05)])
def test_tip_weight_rod_and_elliptic_agree(w_tip, P, F, psi, g, dy):
    act = ACT.with_effect("tip_weight", {"w_tip": w_tip})
    rod = solve(P, F, psi, contact_dy=dy, gravity_dir=g, actuator=act, method="rod")
    ell = solve(P, F, psi, contact_dy=dy, gravity_dir=g, actuator=act, method="elliptic")
    scale = math.hypot(rod.tip_x, rod.tip_y)
    assert math.hypot(rod.tip_x - ell.tip_x, rod.tip_y - ell.tip_y) < 1e-8 * scale
    assert rod.tip_angle == pytest.approx(ell.tip_angle, rel=1e-8)
    if dy is not None:
        assert rod.force == pytest.approx(ell.force, rel=1e-8)
    assert rod.base_moment == pytest.approx(ell.base_moment, rel=1e-7)


def test_tip_weight_has_no_effect_without_an_in_plane_gravity():
    act = ACT.with_effect("tip_weight", {"w_tip": 0.8})
    for method in ("rod", "elliptic"):
        a = solve(9e3, 0.2, DOWN, gravity_dir=None, actuator=act, method=method)
        b = solve(9e3, 0.2, DOWN, gravity_dir=None, actuator=ACT, method=method)
        assert (a.tip_x, a.tip_y) == pytest.approx((b.tip_x, b.tip_y), abs=1e-14)


def test_bounds_and_formulations():
    taper = REGISTRY["stiffness_taper"].params[0]
    w_tip = REGISTRY["tip_weight"].params[0]
    assert taper.lower == 0 and taper.upper < 1 and taper.start == 0
    assert w_tip.lower < 0 < w_tip.upper and w_tip.start == 0
    with pytest.raises(UsageError, match="outside"):
        from_public("stiffness_taper", {"taper": 1.0})
    with pytest.raises(UsageError, match="outside"):
        from_public("tip_weight", {"w_tip_n": 50.0})
    assert from_public("tip_weight", {"w_tip_n": -0.2}) == {"w_tip": -0.2}
    act = ACT.with_effect("stiffness_taper", {"taper": 0.3})
    with pytest.raises(UsageError, match="stiffness_taper"):
        check_method(act, Condition(5e3), "elliptic")
    check_method(ACT.with_effect("tip_weight", {"w_tip": 0.3}), Condition(5e3, 0, 0, None, DOWN), "elliptic")


def test_sensitivities_of_the_new_parameters_match_finite_differences():
    """The fit's Jacobian columns (``taper``, ``w_tip``) against central differences of the reference."""
    from usba_ctrl.solvers.sensitivity import param_index, sensitivities

    base = replace(ACT, effects={"stiffness_taper": {"taper": 0.3}, "tip_weight": {"w_tip": 0.3}})
    cond = Condition(9e3, 0.1, 0.0, None, DOWN)
    eq = solve(cond.pressure, cond.load, cond.load_dir, gravity_dir=DOWN, actuator=base)
    _, jac = sensitivities(base, cond, eq)
    for name, sym, h in (("stiffness_taper", "taper", 1e-4), ("tip_weight", "w_tip", 1e-4)):
        tips = []
        for d in (h, -h):
            act = base.with_effect(name, {sym: base.effects[name][sym] + d})
            ref = reference_loading_path(act, cond)
            tips.append(np.array([ref.x, ref.y]))
        fd = (tips[0] - tips[1]) / (2 * h)
        col = jac[:2, param_index(sym)]
        assert np.allclose(col, fd, rtol=1e-4, atol=1e-7)


def test_calibration_table_reads_back_and_is_kept_apart_from_the_effects(tmp_path):
    """A ``[calibration]`` table (what discover writes) round-trips; each kind stays in its table."""
    from usba_ctrl.model.actuator import actuator_from_dict, actuator_to_toml, load_actuator, save_actuator

    act = replace(ACT.with_effect("tip_weight", {"w_tip": 0.2}),
                  calibration={"camera_offset": {"cam_dx": 0.005, "cam_dy": -0.001}, "gauge_offset": {"gauge_dp": 300.0}})
    path = tmp_path / "a.toml"
    save_actuator(act, path)
    text = path.read_text()
    assert "[calibration]" in text and "camera_offset = { dx_mm = 5.0, dy_mm = -1.0 }" in text
    back = load_actuator(path)
    assert back.calibration == {"camera_offset": {"cam_dx": 0.005, "cam_dy": -0.001}, "gauge_offset": {"gauge_dp": 300.0}}
    assert back.effects == act.effects and actuator_to_toml(back) == actuator_to_toml(act)
    geometry = {"l0_mm": 394, "e0_mm": 14.3, "a_in_mm2": 2668, "density_kg_m3": 1150}
    with pytest.raises(UsageError, match="belongs to \\[calibration\\]"):
        actuator_from_dict({**geometry, "effects": {"camera_offset": {"dx_mm": 1.0, "dy_mm": 0.0}}})
    with pytest.raises(UsageError, match="measurement effects, not 'tip_weight'"):
        actuator_from_dict({**geometry, "calibration": {"tip_weight": {"w_tip_n": 0.1}}})
    with pytest.raises(UsageError, match="outside"):
        actuator_from_dict({**geometry, "calibration": {"camera_scale": {"scale": 2.0}}})
    # the rod ignores it: the same state with and without
    a = solve(8e3, actuator=ACT)
    b = solve(8e3, actuator=replace(ACT, calibration={"camera_scale": {"cam_scale": 1.1}}))
    assert (a.tip_x, a.tip_y, a.tip_angle) == (b.tip_x, b.tip_y, b.tip_angle)
