"""The exact contact reference (tests/contact_reference.py) checked against what it does not derive,
and today's package checked against it where the package is exact (tip contacts).

The reference's own checks: statics (the contact force, the tip load, the distributed load and
the clamp balance), the rod on either side of a body contact (a cantilever under the contact
force, solved by tests/reference.py's own shooting, and the pure-pressure arc beyond it), the
first integral of the rod equations (``m²/2EI + n·t`` is constant where ``n`` is), which gives the
frictionless pull force in closed form, and a disc so large that it is the plane of
tests/reference.py. Body-contact errors of the package are measured by
examples/contact_accuracy.py, not asserted here.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from contact_reference import (
    PAPER_ROD,
    Circle,
    Rod,
    contact_reference,
    contact_sweep,
    grasp_reference,
    resistance,
    shoot,
)
from reference import reference_loading_path
from reference import shoot as plane_shoot

from usba_ctrl.model.actuator import DEFAULT_ACTUATOR
from usba_ctrl.model.equilibrium import Condition

pytestmark = pytest.mark.slow

TOL_STATICS = 1e-9  # N, N·m
TOL_EXACT = 1e-9  # m, and relative for forces
BODY_DISC = Circle(0.15, 0.2, 0.03)  # a body contact above 11.7 kPa
ROLL_DISC = Circle(-0.05, 0.15, 0.06)  # the tip touches at 18.08 kPa and rolls onto the body at 19.0 kPa
TIP_DISC = Circle(0.3, 0.25, 0.04)  # disc:300,250,40: the tip touches, 10 to 14 kPa


def _mp(rod: Rod, p: float) -> float:
    return p * rod.a_in * rod.e0


@pytest.mark.parametrize("fx, fy, qx, qy", [(0.0, 0.0, 0.0, 0.0), (0.05, -0.08, 0.4, -0.3)],
                         ids=["no dead load", "tip load and self-weight"])
def test_statics_balance_at_a_body_contact(fx, fy, qx, qy):
    """Contact force + tip load + distributed load + clamp = 0, in force and in moment about the
    clamp; the moment of the distributed load is integrated over the solved shape by quadrature."""
    rod = Rod(fx=fx, fy=fy, qx=qx, qy=qy)
    st = contact_reference(20e3, BODY_DISC, rod)
    (c,) = st.contacts
    assert c.kind == "body" and c.force > 0.5
    shot = shoot(rod, st.pressure, st.disc, st.kinds, st.u, dense=True)
    n0x, n0y = st.base_resultant
    fcx, fcy = c.force_vector
    assert n0x - (fcx + fx + qx * rod.l0) == pytest.approx(0.0, abs=TOL_STATICS)
    assert n0y - (fcy + fy + qy * rod.l0) == pytest.approx(0.0, abs=TOL_STATICS)
    # moment about the clamp of every external load (μ(0) is the loads' moment; the clamp's is −μ(0))
    moment_q = 0.0
    for a, b, sol in shot.pieces:
        S, w = np.polynomial.legendre.leggauss(40)
        S = 0.5 * (b - a) * S + 0.5 * (a + b)
        Y = sol(S)
        moment_q += 0.5 * (b - a) * float(np.sum(w * (Y[1] * qy - Y[2] * qx)))
    _, xt, yt, _ = st.tip
    moment = (c.x * fcy - c.y * fcx) + (xt * fy - yt * fx) + moment_q
    assert st.base_moment - moment == pytest.approx(0.0, abs=TOL_STATICS)
    # the contact itself: on the disc, tangent to it, nothing else inside it
    assert math.hypot(c.x - BODY_DISC.xc, c.y - BODY_DISC.yc) - BODY_DISC.r == pytest.approx(0.0, abs=1e-12)
    assert c.tangency == pytest.approx(0.0, abs=1e-11)
    assert st.min_gap > 0 and st.beside_gap > 0


def test_a_body_contact_is_a_cantilever_under_its_contact_force_and_a_free_arc_beyond():
    """Without dead loads the rod beyond a body contact carries nothing: it is the pure-pressure arc
    (closed form), and the rod up to the contact is a cantilever of length ``S_c`` under the dead
    tip force ``λν`` whose free end closes (``μ = 0``) at the contact point, solved by
    tests/reference.py's own integrator."""
    p = 20e3
    st = contact_reference(p, BODY_DISC)
    (c,) = st.contacts
    rod = PAPER_ROD
    fx, fy = c.force_vector
    end = plane_shoot(st.base_moment, 0.0, l0=c.s_ref, e0=rod.e0, a_in=rod.a_in, ei=rod.ei, ea=rod.ea, p=p,
                      fx=fx, fy=fy).y[:, -1]
    assert end[3] == pytest.approx(0.0, abs=TOL_EXACT)  # μ(S_c), N·m
    assert (end[1], end[2]) == pytest.approx((c.x, c.y), abs=TOL_EXACT)
    theta_c = end[0]
    # beyond the contact: ε = F_p/EA, κ = (1 + ε)·M_p/EI per reference length
    stretch = 1 + p * rod.a_in / rod.ea
    k = stretch * _mp(rod, p) / rod.ei
    L = rod.l0 - c.s_ref
    theta_t = theta_c + k * L
    xt = c.x + stretch * (math.sin(theta_t) - math.sin(theta_c)) / k
    yt = c.y - stretch * (math.cos(theta_t) - math.cos(theta_c)) / k
    assert st.tip[0] == pytest.approx(theta_t, abs=TOL_EXACT)
    assert (st.tip[1], st.tip[2]) == pytest.approx((xt, yt), abs=TOL_EXACT)


def test_a_disc_as_large_as_a_plane_gives_the_plane_contact_of_the_rod_reference():
    """A disc of radius 1e6 m whose lowest point is where tests/reference.py puts the tip on the
    plane y = 100 mm at 15 kPa: the same tip force, angle and position."""
    ref = reference_loading_path(DEFAULT_ACTUATOR, Condition(15e3, contact_dy=0.1))
    big = 1e6
    st = contact_reference(15e3, Circle(ref.x, 0.1 + big, big))
    (c,) = st.contacts
    assert c.kind == "tip"
    assert c.force == pytest.approx(ref.force, rel=1e-8)
    assert st.tip[0] == pytest.approx(ref.theta, abs=1e-8)
    assert (st.tip[1], st.tip[2]) == pytest.approx((ref.x, ref.y), abs=1e-9)


def test_a_tip_contact_rolls_onto_the_body_continuously():
    """Inside the finger's curl the tip touches first; where its tangent turns along the disc
    (``t·ν = 0``) the contact rolls onto the body. Either side of that pressure the states agree."""
    before, after = contact_sweep([18.5e3, 19.8e3], ROLL_DISC)
    assert before.kinds == ("tip",) and after.kinds == ("body",)
    (roll,) = [n for n in after.notes if n.startswith("roll")]
    p_roll = float(roll.split("t = ")[1])
    assert 18.5e3 < p_roll < 19.8e3
    states = contact_sweep([p_roll - 1.5, p_roll - 0.5, p_roll + 0.5, p_roll + 1.5], ROLL_DISC)
    assert [s.kinds for s in states] == [("tip",)] * 2 + [("body",)] * 2
    assert states[1].contacts[0].tangency == pytest.approx(0.0, abs=1e-3)
    assert 0 < PAPER_ROD.l0 - states[2].contacts[0].s_ref < 5e-5  # the contact left the tip 0.5 Pa ago
    # the 1 Pa step across the switch is the 1 Pa steps on either side of it: no jump
    for series in ([s.total_force() for s in states], [s.base_moment for s in states], [s.tip[0] for s in states]):
        d = np.diff(series)
        assert d[1] == pytest.approx(0.5 * (d[0] + d[2]), rel=0.05)


def test_the_pull_force_obeys_the_first_integral_and_its_maximum_is_closed_form():
    """With no dead load, ``m²/2EI + n·t`` is constant on the rod where ``n`` is: from the clamp
    (``θ = 0``) to a frictionless contact (``μ = 0``, ``λν ⟂ t``) it gives
    ``λν_x = (M_p² − m0²)/2EI`` with ``m0 = M_p + μ(0)``, and at a tip contact ``+ λν·t``. So the
    pull force of ``N`` fingers never exceeds ``N·M_p²/2EI``, reached where the clamp's moment
    vanishes. The reference does not use this; its pull samples and its maximum must obey it."""
    p, fingers = 14e3, 3
    hold = grasp_reference(p, fingers=fingers, max_travel=0.1)
    mp, ei = _mp(PAPER_ROD, p), PAPER_ROD.ei
    bound = fingers * mp**2 / (2 * ei)
    bodies = 0
    for sample in hold.pull:
        st = sample.state
        m0 = mp + st.base_moment
        expect = fingers * (mp**2 - m0**2) / (2 * ei)
        if st.kinds == ("tip",):
            expect += fingers * st.contacts[0].force * st.contacts[0].tangency
        if st.contacts:
            bodies += st.kinds == ("body",)
            assert sample.resistance == pytest.approx(expect, abs=1e-9 * bound)
    assert bodies > 20
    assert hold.holding_force == pytest.approx(bound, rel=1e-9)
    assert resistance(hold.state, fingers) == hold.holding_force
    assert 0.05 < hold.delta < 0.095  # inside the pull, away from its ends


def test_the_reference_uses_the_default_actuators_numbers():
    act = DEFAULT_ACTUATOR
    assert (PAPER_ROD.l0, PAPER_ROD.e0, PAPER_ROD.a_in, PAPER_ROD.ei, PAPER_ROD.ea) == (
        act.l0, act.e0, act.a_in, act.ei, act.ea)
    assert not act.effects


# ------------------------------------------------------------------ today's package, where it is exact


@pytest.mark.parametrize("pressure", [10e3, 14e3])
def test_package_tip_contact_agrees_with_the_exact_reference(pressure):
    """disc:300,250,40 touches the tip: the package's contact there is the rod's tip-contact state,
    exact but for its RK4 steps (about 1e-10)."""
    from usba_ctrl.grasp import Disc, solve_contact

    st = contact_reference(pressure, TIP_DISC)
    eq = solve_contact(pressure, [Disc(TIP_DISC.xc, TIP_DISC.yc, TIP_DISC.r)])
    (c,) = st.contacts
    (pc,) = eq.contacts
    assert c.kind == pc.kind == "tip"
    assert pc.normal_force == pytest.approx(c.force, rel=1e-5)
    assert math.hypot(pc.x - c.x, pc.y - c.y) <= 1e-6
    assert eq.tip_angle == pytest.approx(st.tip[0], abs=1e-6)


def test_package_holding_force_agrees_where_the_tip_holds_the_object():
    """3 fingers on a 300 mm radius around a 60 mm sphere 110 mm deep, 12 kPa: the tip touches it
    on the way up and holds it through the whole pull (the reference's pull samples are all tip
    contacts, and obey the first integral with the tip's ``λν·t``). The package's pull test
    takes the best of its 2 mm steps, which misses a smooth maximum by at most ``R''·(1 mm)²/2``
    (7e-5 here): within 1e-4 of the exact maximum, and never above it."""
    from usba_ctrl.grasp import Gripper, Sphere, grasp

    p, fingers, b, r, depth = 12e3, 3, 0.3, 0.06, 0.11
    hold = grasp_reference(p, fingers=fingers, base_radius=b, radius=r, depth=depth, max_travel=0.13)
    mp, ei = _mp(PAPER_ROD, p), PAPER_ROD.ei
    touching = [s for s in hold.pull if s.state.contacts]
    assert len(touching) > 30 and all(s.state.kinds == ("tip",) for s in touching)
    for sample in touching:
        st = sample.state
        c = st.contacts[0]
        expect = fingers * ((mp**2 - (mp + st.base_moment) ** 2) / (2 * ei) + c.force * c.tangency)
        assert sample.resistance == pytest.approx(expect, abs=1e-9 * hold.holding_force)
    assert 0.05 < hold.delta < 0.12
    from dataclasses import replace

    from usba_ctrl.model.actuator import DEFAULT_ACTUATOR

    # the reference's finger is a line (no gripping-face offset) among fingers that pass each other
    line = replace(DEFAULT_ACTUATOR, grip_face=0.0, half_thickness=0.0)
    g = grasp(p, Gripper(fingers=fingers, base_radius=b, actuator=line, finger_contact=False), Sphere(r, depth))
    assert [c.kind for c in g.finger.contacts] == ["tip"]
    assert g.holding_force == pytest.approx(hold.holding_force, rel=1e-4)
    assert g.holding_force <= hold.holding_force * (1 + 1e-8)
