"""Tests of the CBT and PCC baselines (usba_ctrl.experiments.baselines).

References the code was not derived from: the textbook cantilever values (Gere, *Mechanics of
Materials*: end load ``F L³/(3EI)``, ``F L²/(2EI)``, mid-span ``5 F L³/(48EI)``), the closed-form
circular arc, and an independent shooting integration of the extensible elastica of docs/model.md
(scipy ``solve_ivp`` + ``fsolve``), used at small loads where the linear theory is its first
order and at zero load where the arc is exact.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, fsolve

from usba_ctrl.experiments.baselines import BASELINES, BaselineResult, cbt, pcc
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR, Actuator
from usba_ctrl.model.equilibrium import Condition

ACT = DEFAULT_ACTUATOR
G = 9.81
TOL_CLOSED = 1e-12  # m / rad: closed forms
TOL_ODE = 1e-9  # m / rad: against the shooting integration (rtol 1e-12)


# ------------------------------------------------------------------------------------------
# independent reference: the extensible elastica with a tip dead load (docs/model.md), by shooting
# ------------------------------------------------------------------------------------------


def elastica_tip(act: Actuator, pressure: float, fx: float, fy: float) -> tuple[float, float, float]:
    """Tip (x, y, θ) of the extensible elastica under pressure and a tip dead force."""
    f_p = pressure * act.a_in
    m_p = f_p * act.e0

    def integrate(tip: np.ndarray) -> np.ndarray:
        xt, yt = tip

        def rhs(_s: float, u: np.ndarray) -> list[float]:
            x, y, th = u
            m = m_p + (xt - x) * fy - (yt - y) * fx
            stretch = 1.0 + (f_p + fx * math.cos(th) + fy * math.sin(th)) / act.ea
            return [stretch * math.cos(th), stretch * math.sin(th), stretch * m / act.ei]

        sol = solve_ivp(rhs, (0.0, act.l0), [0.0, 0.0, 0.0], method="DOP853", rtol=1e-12, atol=1e-15)
        return sol.y[:, -1]

    tip = fsolve(lambda t: integrate(t)[:2] - t, [act.l0, 0.0], xtol=1e-13)
    x, y, th = integrate(tip)
    return float(x), float(y), float(th)


def arc_tip(act: Actuator, pressure: float) -> tuple[float, float, float, float]:
    """The exact zero-load arc: (x, y, θ, l_d)."""
    f_p = pressure * act.a_in
    length = act.l0 * (1.0 + f_p / act.ea)
    kappa = f_p * act.e0 / act.ei
    if kappa == 0.0:
        return length, 0.0, 0.0, length
    return math.sin(kappa * length) / kappa, (1.0 - math.cos(kappa * length)) / kappa, kappa * length, length


# ------------------------------------------------------------------------------------------
# PCC: zero load
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("pressure", [0.0, 500.0, 3e3, 8e3, 15e3, 30e3])
def test_pcc_no_load_is_the_closed_form_arc(pressure: float) -> None:
    res = pcc(ACT, Condition(pressure, 0.0))
    x, y, th, length = arc_tip(ACT, pressure)
    assert res.shape_type == "pcc"
    assert res.tip_x == pytest.approx(x, abs=TOL_CLOSED)
    assert res.tip_y == pytest.approx(y, abs=TOL_CLOSED)
    assert res.tip_angle == pytest.approx(th, abs=TOL_CLOSED)
    assert res.length == pytest.approx(length, abs=TOL_CLOSED)
    assert res.force is None and res.contact_angle is None
    # every sample on the circle of radius 1/κ centred at (0, 1/κ)
    assert (res.x[0], res.y[0]) == (0.0, 0.0)
    if pressure > 0:
        r = length / th
        np.testing.assert_allclose(np.hypot(res.x, res.y - r), r, rtol=0, atol=1e-12)


def test_pcc_no_load_matches_the_elastica() -> None:
    pressure = 9e3
    res = pcc(ACT, Condition(pressure, 0.0))
    x, y, th = elastica_tip(ACT, pressure, 0.0, 0.0)
    assert res.tip_x == pytest.approx(x, abs=TOL_ODE)
    assert res.tip_y == pytest.approx(y, abs=TOL_ODE)
    assert res.tip_angle == pytest.approx(th, abs=TOL_ODE)


def test_pcc_vanishing_curvature_is_exact() -> None:
    pressure = 1e-9  # κ ≈ 5e-12 1/m
    res = pcc(ACT, Condition(pressure, 0.0))
    kappa = pressure * ACT.a_in * ACT.e0 / ACT.ei
    assert np.all(np.isfinite(res.x)) and np.all(np.isfinite(res.y))
    assert res.tip_x == pytest.approx(res.length, rel=1e-15)
    assert res.tip_y == pytest.approx(kappa * res.length**2 / 2, rel=1e-9)


# ------------------------------------------------------------------------------------------
# CBT
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("pressure", [0.0, 2e3, 10e3, 25e3])
def test_cbt_no_load_is_the_small_angle_expansion(pressure: float) -> None:
    res = cbt(ACT, Condition(pressure, 0.0))
    m_p = pressure * ACT.a_in * ACT.e0
    length = ACT.l0 * (1 + pressure * ACT.a_in / ACT.ea)
    assert res.shape_type == "cbt"
    assert res.length == pytest.approx(length, rel=1e-15)
    assert res.tip_x == pytest.approx(length, rel=1e-15)
    assert res.tip_y == pytest.approx(m_p * length**2 / (2 * ACT.ei), rel=1e-14, abs=1e-300)
    assert res.tip_angle == pytest.approx(m_p * length / ACT.ei, rel=1e-14, abs=1e-300)
    np.testing.assert_allclose(res.y, m_p * res.x**2 / (2 * ACT.ei), rtol=1e-14, atol=1e-300)


@pytest.mark.parametrize("direction", [math.pi / 2, -math.pi / 2])
def test_cbt_tip_force_textbook(direction: float) -> None:
    force = 0.3
    res = cbt(ACT, Condition(0.0, force, direction), n_points=101)
    fy = force * math.sin(direction)
    length = ACT.l0  # a transverse force does not extend the bar
    assert res.length == pytest.approx(length, rel=1e-15)
    assert res.tip_y == pytest.approx(fy * length**3 / (3 * ACT.ei), rel=1e-14)
    assert res.tip_angle == pytest.approx(fy * length**2 / (2 * ACT.ei), rel=1e-14)
    assert res.y[50] == pytest.approx(5 * fy * length**3 / (48 * ACT.ei), rel=1e-14)  # mid-span


def test_cbt_axial_force_extends() -> None:
    res = cbt(ACT, Condition(4e3, 1.0, 0.0))
    assert res.length == pytest.approx(ACT.l0 * (1 + (4e3 * ACT.a_in + 1.0) / ACT.ea), rel=1e-15)


def test_cbt_superposition() -> None:
    stiff = dataclasses.replace(ACT, ea=1e15)  # inextensible: one length for all load cases
    pressure, force, direction = 6e3, 0.7, math.radians(-60.0)
    both = cbt(stiff, Condition(pressure, force, direction))
    p_only = cbt(stiff, Condition(pressure, 0.0))
    f_only = cbt(stiff, Condition(0.0, force, direction))
    assert both.tip_y == pytest.approx(p_only.tip_y + f_only.tip_y, rel=1e-12)
    assert both.tip_angle == pytest.approx(p_only.tip_angle + f_only.tip_angle, rel=1e-12)
    np.testing.assert_allclose(both.y, p_only.y + f_only.y, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("direction_deg", [-90.0, -30.0, 45.0, 120.0])
def test_cbt_is_the_first_order_of_the_elastica(direction_deg: float) -> None:
    # pressure and force scaled together by δ: CBT is the elastica's first order, so its error
    # relative to the tip deflection vanishes with δ (at least linearly)
    psi = math.radians(direction_deg)
    errors = []
    for delta in (1.0, 0.5):
        pressure, force = 40.0 * delta, 4e-3 * delta
        cond = Condition(pressure, force, psi)
        _, y_ref, th_ref = elastica_tip(ACT, pressure, *cond.tip_force)
        res = cbt(ACT, cond)
        m_p = pressure * ACT.a_in * ACT.e0
        fy = cond.tip_force[1]
        linear = m_p * ACT.l0**2 / (2 * ACT.ei) + fy * ACT.l0**3 / (3 * ACT.ei)
        assert res.tip_y == pytest.approx(linear, rel=1e-3)
        errors.append(abs(res.tip_y - y_ref) / abs(y_ref))
        assert res.tip_angle == pytest.approx(th_ref, rel=5e-3)
    assert errors[0] < 5e-3
    assert errors[1] < 0.6 * errors[0]


def test_cbt_contact() -> None:
    pressure = 8e3
    free = cbt(ACT, Condition(pressure, 0.0))
    # the plane exactly at the free tip: contact with zero force, the free angle
    touch = cbt(ACT, Condition(pressure, 0.0, contact_dy=free.tip_y))
    assert touch.force == pytest.approx(0.0, abs=1e-12)
    assert touch.contact_angle == pytest.approx(free.tip_angle, abs=1e-12)
    # above the free tip: not reached
    above = cbt(ACT, Condition(pressure, 0.0, contact_dy=free.tip_y + 1e-3))
    assert above.force is None and above.contact_angle is None
    assert above.tip_y == pytest.approx(free.tip_y, rel=1e-15)
    # below: the tip sits on the plane; R by the textbook end-load deflection
    dy = 0.04
    pressed = cbt(ACT, Condition(pressure, 0.0, contact_dy=dy))
    length = free.length
    assert pressed.tip_y == pytest.approx(dy, abs=1e-15)
    assert pressed.force == pytest.approx((free.tip_y - dy) * 3 * ACT.ei / length**3, rel=1e-14)
    assert pressed.contact_angle == pytest.approx(
        free.tip_angle - pressed.force * length**2 / (2 * ACT.ei), rel=1e-14
    )
    forces = [cbt(ACT, Condition(p, 0.0, contact_dy=dy)).force for p in (3e3, 6e3, 10e3, 20e3)]
    assert all(b > a for a, b in zip(forces, forces[1:]))


# ------------------------------------------------------------------------------------------
# PCC under load
# ------------------------------------------------------------------------------------------


def _check_pcc_balance(res: BaselineResult, cond: Condition, section: float, reaction: float = 0.0) -> None:
    """The defining equations, recomputed from the returned arc."""
    theta, length = res.tip_angle, res.length
    kappa = theta / length
    f_p = cond.pressure * ACT.a_in
    fx, fy = cond.tip_force
    fy -= reaction
    s = section * length
    xs = math.sin(kappa * s) / kappa if kappa else s
    ys = (1 - math.cos(kappa * s)) / kappa if kappa else 0.0
    moment = f_p * ACT.e0 + (res.tip_x - xs) * fy - (res.tip_y - ys) * fx
    assert ACT.ei * kappa == pytest.approx(moment, abs=1e-12)
    phi = section * theta
    assert length == pytest.approx(ACT.l0 * (1 + (f_p + fx * math.cos(phi) + fy * math.sin(phi)) / ACT.ea), abs=1e-13)
    assert res.tip_x == pytest.approx(math.sin(theta) / kappa, abs=1e-13)
    assert res.tip_y == pytest.approx((1 - math.cos(theta)) / kappa, abs=1e-13)


@pytest.mark.parametrize("section", [0.5, 0.0, 1 / 3])
@pytest.mark.parametrize("mass", [0.05, 0.1])
def test_pcc_loaded_balance_and_sweep(section: float, mass: float) -> None:
    angles = []
    for pressure in np.arange(0.0, 20.5e3, 2e3):
        cond = Condition(float(pressure), mass * G)
        res = pcc(ACT, cond, section=section)
        _check_pcc_balance(res, cond, section)
        angles.append(res.tip_angle)
        # the path is resolved: more continuation steps, same arc
        assert pcc(ACT, cond, section=section, steps=64).tip_angle == pytest.approx(res.tip_angle, abs=1e-12)
    assert angles[0] < 0  # the weight bends it down at zero pressure
    assert all(b > a for a, b in zip(angles, angles[1:]))


@pytest.mark.parametrize(("section", "factor"), [(0.5, 0.5), (0.0, 1.0), (1 / 3, 2 / 3)])
def test_pcc_linear_limit(section: float, factor: float) -> None:
    # tip force on the unpressurised arc: θ_t → (1 − σ) F L²/EI
    force = 1e-5
    res = pcc(ACT, Condition(0.0, force, math.pi / 2), section=section)
    assert res.tip_angle == pytest.approx(factor * force * ACT.l0**2 / ACT.ei, rel=1e-4)
    # the mid-point convention's tip rotation is the textbook cantilever's
    if section == 0.5:
        assert res.tip_angle == pytest.approx(cbt(ACT, Condition(0.0, force, math.pi / 2)).tip_angle, rel=1e-4)


@pytest.mark.parametrize("dy", [0.04, 0.08])
def test_pcc_contact(dy: float) -> None:
    free_y = lambda p: pcc(ACT, Condition(p, 0.0)).tip_y - dy  # noqa: E731
    onset = brentq(free_y, 1.0, 20e3, xtol=1e-9)
    assert pcc(ACT, Condition(0.5 * onset, 0.0, contact_dy=dy)).force is None
    # the force rises from zero at the onset pressure, linearly
    f1 = pcc(ACT, Condition(onset * (1 + 1e-6), 0.0, contact_dy=dy)).force
    f2 = pcc(ACT, Condition(onset * (1 + 2e-6), 0.0, contact_dy=dy)).force
    assert f1 is not None and 0 < f1 < 1e-4
    assert f2 == pytest.approx(2 * f1, rel=1e-2)
    forces = []
    for pressure in (1.2 * onset, 8e3, 12e3, 18e3, 25e3, 30e3):
        if pressure <= onset:
            continue
        cond = Condition(pressure, 0.0, contact_dy=dy)
        res = pcc(ACT, cond)
        assert res.force is not None and res.force > 0
        assert res.tip_y == pytest.approx(dy, abs=1e-12)
        assert res.contact_angle == res.tip_angle
        assert 0 < res.contact_angle < math.pi / 2  # pressed flat on the plane, not curled over
        _check_pcc_balance(res, cond, 0.5, reaction=res.force)
        forces.append(res.force)
    assert len(forces) >= 4
    assert all(b > a for a, b in zip(forces, forces[1:]))


def test_pcc_contact_with_load_and_straight_plane() -> None:
    # a hanging weight: the plane is reached later, pushed on less
    dy, pressure = 0.04, 12e3
    bare = pcc(ACT, Condition(pressure, 0.0, contact_dy=dy))
    loaded = pcc(ACT, Condition(pressure, 0.5, contact_dy=dy))
    assert loaded.force is not None and loaded.force < bare.force
    assert loaded.tip_y == pytest.approx(dy, abs=1e-12)
    # the plane y = 0: the straight arc, R = M_p/((1 − σ) l_d)
    flat = pcc(ACT, Condition(5e3, 0.0, contact_dy=0.0))
    length = ACT.l0 * (1 + 5e3 * ACT.a_in / ACT.ea)
    assert flat.tip_angle == 0.0 and flat.tip_y == 0.0
    assert flat.force == pytest.approx(5e3 * ACT.a_in * ACT.e0 / (0.5 * length), rel=1e-14)


# ------------------------------------------------------------------------------------------
# API
# ------------------------------------------------------------------------------------------


def test_result_is_frozen_with_read_only_arrays() -> None:
    res = pcc(ACT, Condition(5e3, 0.2))
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.tip_x = 0.0  # type: ignore[misc]
    with pytest.raises(ValueError):
        res.x[0] = 1.0
    summary = cbt(ACT, Condition(5e3, 0.0, contact_dy=0.02)).summary()
    assert set(summary) == {
        "tip_x_mm", "tip_y_mm", "tip_angle_deg", "length_mm", "shape_type", "force_n", "contact_angle_deg"
    }
    assert summary["shape_type"] == "cbt"
    assert dict(BASELINES) == {"cbt": cbt, "pcc": pcc}


@pytest.mark.parametrize(
    ("fn", "kwargs"),
    [
        (cbt, {"n_points": 1}),
        (pcc, {"n_points": 1}),
        (pcc, {"section": 1.0}),
        (pcc, {"section": -0.1}),
        (pcc, {"steps": 0}),
        (pcc, {"section": True}),
    ],
)
def test_bad_arguments(fn, kwargs) -> None:
    with pytest.raises(ValueError):
        fn(ACT, Condition(1e3), **kwargs)


@pytest.mark.parametrize("fn", [cbt, pcc])
def test_bad_inputs(fn) -> None:
    with pytest.raises(ValueError):
        fn(ACT, Condition(1e3, contact_dy=-0.01))
    with pytest.raises(ValueError):
        fn("actuator", Condition(1e3))
    with pytest.raises(ValueError):
        fn(ACT, (1e3, 0.0))
    with pytest.raises(ValueError):  # an axial load that would shorten it to nothing
        fn(ACT, Condition(0.0, 400.0, math.pi))
