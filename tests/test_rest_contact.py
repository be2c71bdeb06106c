"""Contact from rest (issue 24, item 6): dead loads that carry the unpressurised tip onto the plane.

A buoyant finger (``self_weight`` with w < 0, gravity down) floats up onto a plane above it; a
sinking one mounted with gravity along +y sags onto a plane on its bending side. The loading path
ramps the dead loads on at zero pressure with the plane in place, then raises the pressure. The
references are independent of the package: the small-deflection propped cantilever in closed
form, the rod's moment balance from its own shape, and ``tests/reference.py`` (scipy shooting
with its own load ramp onto the plane).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from reference import ReferenceError_, reference_loading_path

from usba_ctrl.cli import main
from usba_ctrl.errors import BranchEndError, NoSolutionError, UsageError
from usba_ctrl.experiments.identify import fit
from usba_ctrl.experiments.predict import predict_log
from usba_ctrl.experiments.synthetic import effect_values, make_log, paper_plan, random_actuator
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR as ACT
from usba_ctrl.model.equilibrium import Condition
from usba_ctrl.solvers import inverse as inv
from usba_ctrl.solvers.branch import branch
from usba_ctrl.solvers.solve import clear_path_cache, solve, solve_sweep

DOWN, UP = -math.pi / 2, math.pi / 2
TOL_FORCE = 1e-8  # N: package against the shooting reference (the rod's discretisation)
TOL_TIP = 1e-8  # m
TOL_ANGLE = 1e-7  # rad
SMALL_DEFLECTION = 5e-3  # relative: the linear beam's error at tip slopes of ~0.06 rad (θ² ~ 4e-3)
BUOYANT_TOML = ("l0_mm = 394.0\ne0_mm = 14.3\na_in_mm2 = 2668.0\ndensity_kg_m3 = 1150.0\n"
                "ei_nm2 = 0.0806\nea_n = 308.6\n[effects]\nself_weight = { w_n_per_m = -1.8 }\n")


def _buoyant(w: float = -1.8):
    return ACT.with_effect("self_weight", {"w": w})


def _check_against_reference(act, cond, eq, start=None):
    ref = reference_loading_path(act, cond, start=start)
    assert (ref.force is not None) == eq.in_contact
    if eq.in_contact:
        assert abs(eq.force - ref.force) < TOL_FORCE
    assert math.hypot(eq.tip_x - ref.x, eq.tip_y - ref.y) < TOL_TIP
    assert abs(eq.tip_angle - ref.theta) < TOL_ANGLE
    return ref


def test_buoyant_rod_resting_on_a_plane_matches_the_propped_cantilever():
    """A uniform upward load q on a clamped rod whose tip is held at height δ: R = 3qL/8 − 3EIδ/L³."""
    q, dy = 0.5, 0.010
    act = _buoyant(-q)
    free = solve(0.0, gravity_dir=DOWN, actuator=act)
    assert free.tip_y > dy  # the loads alone carry the tip above the plane
    eq = solve(0.0, contact_dy=dy, gravity_dir=DOWN, actuator=act)
    assert eq.in_contact and abs(eq.tip_y - dy) < 1e-12
    L = act.l0
    closed = 3 * q * L / 8 - 3 * act.ei * dy / L**3
    assert eq.force == pytest.approx(closed, rel=SMALL_DEFLECTION)
    _check_against_reference(act, Condition(0.0, 0.0, DOWN, dy, DOWN), eq)


def test_resting_state_balances_moments_and_forces():
    """Statics from the state's own shape: the base moment is the buoyancy's moment less the
    reaction's, ∫ q x dS − R x_tip, and the base force carries the net load qL − R."""
    q, dy = 1.8, 0.040
    eq = solve(0.0, contact_dy=dy, gravity_dir=DOWN, actuator=_buoyant(-q))
    x = np.asarray(eq.x)
    moment = float(np.sum(0.5 * (x[1:] + x[:-1]) * np.diff(eq.s_ref))) * q - eq.force * eq.tip_x
    assert eq.base_moment == pytest.approx(-moment, rel=1e-4)  # the trapezoid's error on the nodes
    assert eq.base_force == pytest.approx((0.0, -(q * ACT.l0 - eq.force)), abs=1e-12)


@pytest.mark.parametrize("name,act,gravity,dy", [
    ("buoyant", _buoyant(-1.8), DOWN, 0.040),
    ("sinking, gravity along +y", ACT.with_effect("self_weight", {"w": 1.8}), UP, 0.030),
    ("buoyant tip", ACT.with_effect("tip_weight", {"w_tip": -0.3}), DOWN, 0.020),
])
def test_the_path_from_rest_keeps_contact_as_the_reference(name, act, gravity, dy):
    clear_path_cache()
    pressures = (0.0, 6e3, 15e3)
    sweep = solve_sweep(act, [Condition(p, 0.0, DOWN, dy, gravity) for p in pressures])
    ref = None
    for p, eq in zip(pressures, sweep):
        assert eq.in_contact, (name, p)
        ref = _check_against_reference(act, Condition(p, 0.0, DOWN, dy, gravity), eq, start=ref)
        # each pressure solved on its own path from zero lands on the same state
        one = solve(p, 0.0, DOWN, dy, gravity, actuator=act)
        assert abs(one.force - eq.force) < TOL_FORCE and abs(one.tip_angle - eq.tip_angle) < TOL_ANGLE
    forces = [eq.force for eq in sweep]
    assert all(b > a for a, b in zip(forces, forces[1:]))  # pressure presses the tip harder


@pytest.mark.slow  # the reference's path to the fold near 27 kPa
def test_the_contact_branch_from_rest_ends_where_the_reference_does():
    act, dy = _buoyant(-0.5), 0.010
    b = branch(act, Condition(0.0, 0.0, DOWN, dy, DOWN), 30e3)
    assert b.onset == 0.0 and b.pieces[0][0].mode == "contact" and b.ends[-1] == "branch_end"
    with pytest.raises(ReferenceError_, match="contact branch ends") as exc:
        reference_loading_path(act, Condition(30e3, 0.0, DOWN, dy, DOWN))
    p_ref = float(str(exc.value).split()[-2])
    assert abs(b.p_end - p_ref) < 250.0 / 64  # the reference's finest step
    with pytest.raises(BranchEndError):
        solve(30e3, contact_dy=dy, gravity_dir=DOWN, actuator=act)


def test_a_plane_the_loaded_tip_stays_below_is_touched_later():
    """w < 0 lifts the tip to ~66 mm: an 80 mm plane is touched at a pressure, as before."""
    act, dy = _buoyant(-1.8), 0.080
    eq0 = solve(0.0, gravity_dir=DOWN, actuator=act)
    assert 0.0 < eq0.tip_y < dy
    with pytest.raises(NoSolutionError, match="does not reach"):
        solve(0.0, contact_dy=dy, gravity_dir=DOWN, actuator=act)
    b = branch(act, Condition(0.0, 0.0, DOWN, dy, DOWN), 10e3)
    assert b.onset is not None and b.onset > 0 and b.pieces[0][0].mode == "free"
    eq = solve(6e3, contact_dy=dy, gravity_dir=DOWN, actuator=act)
    _check_against_reference(act, Condition(6e3, 0.0, DOWN, dy, DOWN), eq)


def test_inverse_force_from_rest():
    act, dy = _buoyant(-1.8), 0.040
    rest = solve(0.0, contact_dy=dy, gravity_dir=DOWN, actuator=act).force
    res = inv.inverse_force(act, 1.0, dy, gravity_dir=DOWN)
    assert abs(solve(res.pressure, contact_dy=dy, gravity_dir=DOWN, actuator=act).force - 1.0) < TOL_FORCE
    with pytest.raises(NoSolutionError):
        inv.inverse_force(act, 0.5 * rest, dy, gravity_dir=DOWN)  # less than the buoyancy presses with
    assert inv.inverse_force(act, rest, dy, gravity_dir=DOWN).pressure == pytest.approx(0.0, abs=1e-6)


def test_a_plane_not_above_the_clamp_is_refused_in_one_line(tmp_path, capsys):
    act = _buoyant(-1.8)
    for dy in (0.0, -0.01):
        with pytest.raises(UsageError, match="not above the clamp"):
            solve(0.0, contact_dy=dy, gravity_dir=DOWN, actuator=act)
    f = tmp_path / "buoyant.toml"
    f.write_text(BUOYANT_TOML)
    rc = main(["solve", "--pressure-kpa", "0", "--contact-dy-mm", "0", "--actuator", str(f)])
    _, err = capsys.readouterr()
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "not above the clamp" in err


def test_cli_solve_from_rest_exits_0(tmp_path, capsys):
    f = tmp_path / "buoyant.toml"
    f.write_text(BUOYANT_TOML)

    ref = None
    for p in ("0", "6"):
        rc = main(["solve", "--pressure-kpa", p, "--contact-dy-mm", "40", "--actuator", str(f), "--json"])
        out, err = capsys.readouterr()
        assert rc == 0, err
        j = json.loads(out)
        ref = reference_loading_path(_buoyant(-1.8), Condition(float(p) * 1e3, 0.0, DOWN, 0.040, DOWN), start=ref)
        assert j["force_n"] == pytest.approx(ref.force, abs=TOL_FORCE)
        assert j["tip_y_mm"] == pytest.approx(40.0, abs=1e-9)


def _buoyant_log():
    truth = random_actuator(36).with_effect("self_weight", {"w": -effect_values("self_weight")["w"]})
    syn = make_log(truth, plan=paper_plan(step_kpa=2.0), seed=1036)
    return truth, syn


def test_synthetic_log_has_contact_rows_from_rest_and_predict_solves_them():
    truth, syn = _buoyant_log()
    rest_rows = [r for r in syn.rows if r["test"] == "contact" and r["pressure_kpa"] == 0.0]
    assert [r["contact_dy_mm"] for r in rest_rows] == [40.0]  # the tip floats to ~70 mm: above 40, below 80
    log = syn.experiment_log()
    preds = predict_log(truth, log)
    contact = [p for p in preds if p.row.test == "contact"]
    assert contact and all(p.ok and p.result.in_contact for p in contact)


def test_identify_recovers_a_buoyant_self_weight_from_contact_rows_at_rest():
    truth, syn = _buoyant_log()
    log = syn.experiment_log()
    r = fit(ACT.without_effects(), log, ("self_weight",))
    lo, hi = r.ci95["w"]
    assert lo < truth.effects["self_weight"]["w"] < hi < 0
    # the contact rows at rest enter the fit
    zero = {row.index for row in log.rows if row.test == "contact" and row.pressure == 0.0}
    assert zero and zero <= {res.row for res in r.residuals}


# discover on this log (the "buoyant" case of tests/test_discover.py, slow tier): self_weight, w < 0, named
