"""The inverse model against the forward model it inverts (issue: inverse model).

Every answer is checked by running the forward model (``solve``, the loading path from zero
pressure) at the pressure found. Named tolerances: tip 1e-9 m, angle 1e-9 rad, force 1e-9 N.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from usba_ctrl.cli import main
from usba_ctrl.contact.body import contact_onset
from usba_ctrl.errors import NoSolutionError, UsageError
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR as ACT
from usba_ctrl.model.actuator import Actuator
from usba_ctrl.model.equilibrium import Condition
from usba_ctrl.solvers import branch as br
from usba_ctrl.solvers import inverse as inv
from usba_ctrl.solvers.pressure_table import pressure_table
from usba_ctrl.solvers.solve import solve, solve_sweep

TOL_TIP = 1e-9  # m
TOL_ANGLE = 1e-9  # rad
TOL_FORCE = 1e-9  # N
G = -math.pi / 2  # gravity and a hanging load

THRESHOLD = Actuator(effects={"pressure_threshold": {"p0": 1e3}})
HEAVY = Actuator(effects={"self_weight": {"w": 1.5}})

# (actuator, load [N], load direction [rad])
CASES = {
    "base": (ACT, 0.0, G),
    "load": (ACT, 0.4, -1.1),
    "threshold": (THRESHOLD, 0.3, G),
    "self_weight": (HEAVY, 0.2, -0.4),
}


def _free(act, load, psi, p):
    return solve(p, load, psi, gravity_dir=G, actuator=act)


def _first_crossing(act, load, psi, quantity, target, p_stop, n=61):
    """The loading path sampled from 0 to ``p_stop``: where does ``quantity − target`` first change sign?"""
    ps = np.linspace(0.0, p_stop, n)
    eqs = solve_sweep(act, [Condition(p, load, psi, None, G) for p in ps])
    g = np.array([getattr(e, quantity) - target for e in eqs])
    idx = np.nonzero(np.sign(g[:-1]) != np.sign(g[1:]))[0]
    return ps[idx[0]] if idx.size else None


@pytest.mark.parametrize("case", list(CASES))
def test_round_trip_tip_y_and_angle(case):
    act, load, psi = CASES[case]
    rng = np.random.default_rng(sum(map(ord, case)))
    for p_true in rng.uniform(1.5e3, 20e3, 2):
        ref = _free(act, load, psi, p_true)
        for quantity, fn, tol in (("tip_y", inv.inverse_tip_y, TOL_TIP), ("tip_angle", inv.inverse_tip_angle, TOL_ANGLE)):
            target = getattr(ref, quantity)
            res = fn(act, target, load=load, load_dir=psi, gravity_dir=G)
            assert res.target == quantity
            assert res.pressure <= p_true + 1e-6  # p_true reaches it too: the answer is the first
            fwd = _free(act, load, psi, res.pressure)
            assert abs(getattr(fwd, quantity) - target) < tol
            assert abs(getattr(res.achieved, quantity) - target) < tol and res.residual < tol
            if res.pressure < p_true - 1.0:
                assert any(abs(p - p_true) < 1e-3 for p in res.other_pressures)


@pytest.mark.parametrize("case,dy", [("base", 0.12), ("self_weight", 0.03), ("threshold", 0.0)])
def test_round_trip_force(case, dy):
    act, load, psi = CASES[case]
    rng = np.random.default_rng(7 + len(case))
    onset = contact_onset(act, Condition(0.0, load, psi, dy, G))
    for p_true in rng.uniform(onset + 500, onset + 9e3, 2):
        f = solve(p_true, load, psi, dy, G, actuator=act).force
        res = inv.inverse_force(act, f, dy, load=load, load_dir=psi, gravity_dir=G)
        fwd = solve(res.pressure, load, psi, dy, G, actuator=act)
        assert abs(fwd.force - f) < TOL_FORCE
        assert abs(res.achieved.force - f) < TOL_FORCE
        assert abs(res.pressure - p_true) < 1e-4  # the grip force rises monotonically here


def test_height_reached_twice_returns_the_smaller_pressure():
    # 100 g hanging: the tip rises, then falls as it curls over
    load = 0.1 * 9.81
    res = inv.inverse_tip_y(ACT, 0.25, load=load)
    assert len(res.other_pressures) == 1
    (other,) = res.other_pressures
    assert res.pressure < other
    for p in (res.pressure, other):
        assert abs(_free(ACT, load, G, p).tip_y - 0.25) < TOL_TIP
    assert res.sensitivity > 0 > (_free(ACT, load, G, other + 1).tip_y - _free(ACT, load, G, other - 1).tip_y)
    # no smaller pressure reaches it
    first = _first_crossing(ACT, load, G, "tip_y", 0.25, res.pressure + 300.0)
    assert first is not None and first <= res.pressure < first + 300.0


def test_target_just_before_a_snap_is_found():
    # 1.5 N hanging: the tip swings over at ~12.89 kPa, its height just below the fold value
    load = 1.5
    fold = next(piece[-1] for piece, end in zip(inv.branch(ACT, Condition(0, load, G, None, G), 30e3).pieces,
                                                inv.branch(ACT, Condition(0, load, G, None, G), 30e3).ends)
                if end == "fold")
    target = fold.out[2] - 1e-4
    res = inv.inverse_tip_y(ACT, target, load=load)
    assert res.pressure < fold.pressure
    assert abs(_free(ACT, load, G, res.pressure).tip_y - target) < 1e-8
    after = _free(ACT, load, G, fold.pressure + 1.0)  # past the fold: snapped, far from there
    assert abs(after.tip_x - res.achieved.tip_x) > 0.1


def test_contact_onset_matches_the_forward_model():
    for load, dy in ((0.0, 0.1), (0.3, 0.02)):
        p = contact_onset(ACT, Condition(0.0, load, G, dy, G))
        with pytest.raises(NoSolutionError):
            solve(p * (1 - 1e-7), load, G, dy, G)
        eq = solve(p * (1 + 1e-7), load, G, dy, G)
        assert eq.in_contact and 0 <= eq.force < 1e-5
        assert abs(_free(ACT, load, G, p).tip_y - dy) < TOL_TIP
        res = inv.inverse_force(ACT, 0.0, dy, load=load)
        assert res.pressure == pytest.approx(p, abs=1e-6)


@pytest.mark.parametrize("target", ["tip_y", "tip_angle", "force", "tip_xy"])
def test_sensitivity_matches_central_difference(target):
    act, load, psi = ACT, 0.3, -1.2
    h = 1.0  # Pa
    if target == "force":
        dy = 0.08
        res = inv.inverse_force(act, 1.2, dy, load=load, load_dir=psi)
        q = lambda p: solve(p, load, psi, dy, G, actuator=act).force  # noqa: E731
    elif target == "tip_xy":
        res = inv.inverse_tip_xy(act, 0.2, 0.3, load=load, load_dir=psi)
        e1, e0 = _free(act, load, psi, res.pressure + h), _free(act, load, psi, res.pressure - h)
        fd = math.hypot(e1.tip_x - e0.tip_x, e1.tip_y - e0.tip_y) / (2 * h)
        assert res.sensitivity == pytest.approx(fd, rel=1e-6)
        return
    else:
        fn = inv.inverse_tip_y if target == "tip_y" else inv.inverse_tip_angle
        res = fn(act, 0.12 if target == "tip_y" else 0.9, load=load, load_dir=psi)
        q = lambda p: getattr(_free(act, load, psi, p), target)  # noqa: E731
    fd = (q(res.pressure + h) - q(res.pressure - h)) / (2 * h)
    assert res.sensitivity == pytest.approx(fd, rel=1e-6)


def test_closest_point_is_a_true_minimum():
    load = 0.25
    for x, y in ((0.30, 0.30), (-0.1, 0.2)):
        res = inv.inverse_tip_xy(ACT, x, y, load=load)
        d0 = math.hypot(res.achieved.tip_x - x, res.achieved.tip_y - y)
        assert res.residual == pytest.approx(d0, abs=1e-12)
        fwd = _free(ACT, load, G, res.pressure)
        assert math.hypot(fwd.tip_x - x, fwd.tip_y - y) == pytest.approx(d0, abs=1e-12)
        for delta in (0.5, 5.0):
            for s in (-1, 1):
                e = _free(ACT, load, G, res.pressure + s * delta)
                assert math.hypot(e.tip_x - x, e.tip_y - y) > d0
        # and the global one: no sampled pressure comes closer
        eqs = solve_sweep(ACT, [Condition(p, load, G, None, G) for p in np.linspace(0, 30e3, 61)])
        assert min(math.hypot(e.tip_x - x, e.tip_y - y) for e in eqs) >= d0 - 1e-12


def test_unreachable_and_contact_state_errors():
    with pytest.raises(NoSolutionError, match=r"in \[0, .*\] N"):
        inv.inverse_force(ACT, 50.0, 0.1)
    with pytest.raises(NoSolutionError):
        inv.inverse_force(ACT, -0.5, 0.1)
    with pytest.raises(NoSolutionError, match="does not reach the plane"):
        inv.inverse_force(ACT, 1.0, 0.5)
    with pytest.raises(NoSolutionError, match="out of reach"):
        inv.inverse_tip_angle(ACT, 3.0, p_max=5e3)
    with pytest.raises(UsageError):
        inv.inverse_force(ACT, 1.0, -0.01)  # the plane is below the tip at zero pressure
    with pytest.raises(UsageError):
        inv.inverse_tip_y(ACT, 0.1, p_max=-1.0)


def _cli(capsys, *argv):
    code = main(["inverse", *argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("argv", [
    ("--target-force-n", "20", "--contact-dy-mm", "100"),
    ("--target-force-n", "1", "--contact-dy-mm", "600"),
    ("--target-y-mm", "900"),
    ("--target-angle-deg", "170", "--p-max-kpa", "8"),
])
def test_cli_unreachable_exits_3(capsys, argv):
    code, out, err = _cli(capsys, *argv)
    assert code == 3 and out == ""
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "range" in err or "in [" in err


@pytest.mark.parametrize("argv", [
    (),
    ("--target-y-mm", "100", "--target-angle-deg", "30"),
    ("--target-force-n", "1", "--target-y-mm", "100", "--contact-dy-mm", "100"),
    ("--target-x-mm", "100"),
    ("--target-force-n", "1"),
    ("--target-y-mm", "100", "--contact-dy-mm", "50"),
    ("--table", "x.csv", "--target-y-mm", "100"),
    ("--target-angle-deg", "30", "--method", "elliptic"),
])
def test_cli_conflicting_or_missing_targets_exit_2(capsys, argv):
    code, out, err = _cli(capsys, *argv)
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_cli_json(capsys):
    import json

    code, out, err = _cli(capsys, "--target-force-n", "1.5", "--contact-dy-mm", "100", "--json")
    assert code == 0
    obj = json.loads(out)
    assert obj["target"] == "force" and obj["force_n"] == pytest.approx(1.5, abs=1e-9)
    eq = solve(obj["pressure_kpa"] * 1e3, contact_dy=0.1, gravity_dir=G)
    assert eq.force == pytest.approx(1.5, abs=1e-9)
    assert {"dforce_dp_n_per_kpa", "residual_n", "other_pressures_kpa", "tip_x_mm"} <= set(obj)


def test_pressure_table(tmp_path, capsys):
    dy = 0.1
    path = tmp_path / "grasp.csv"
    code, out, _ = _cli(capsys, "--table", str(path), "--contact-dy-mm", "100", "--p-max-kpa", "12", "--json")
    assert code == 0
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    assert rows[0]["pressure_kpa"] == "0.0" and float(rows[-1]["pressure_kpa"]) == 12.0
    onset = contact_onset(ACT, Condition(0.0, contact_dy=dy, gravity_dir=G))
    (on,) = [r for r in rows if r["event"] == "contact_onset"]
    assert float(on["pressure_kpa"]) * 1e3 == pytest.approx(onset, abs=1e-9)
    ps = [float(r["pressure_kpa"]) for r in rows]
    assert ps == sorted(ps)
    for r in rows:
        p = float(r["pressure_kpa"]) * 1e3
        f = float(r["force_n"])
        if p < onset:
            assert f == 0.0 and r["mode"] == "free"
        elif r["event"] == "" and p in (6e3, 11e3):
            eq = solve(p, contact_dy=dy, gravity_dir=G)
            assert f == pytest.approx(eq.force, abs=1e-9)
            assert float(r["tip_x_mm"]) == pytest.approx(eq.tip_x * 1e3, abs=1e-6)
    # the table in the API: free tip, with its rates
    table = pressure_table(ACT, [2e3, 4e3])
    assert [r["pressure_kpa"] for r in table] == [2.0, 4.0]
    assert table[1]["tip_y_mm"] == pytest.approx(solve(4e3).tip_y * 1e3, abs=1e-6)


def test_branch_samples_ended_on_predicted_convergence_hold_when_evaluated(monkeypatch):
    """The branch sweep's Newton (``newton_at``) may take its last step without evaluating it:
    its samples must still satisfy the equations when evaluated afresh, with the outputs there."""
    samples = []
    real = br.newton_at

    def spy(mode, pressure, u0, c, dy, max_iter=br.LIMITS["branch"].max_newton):
        s = real(mode, pressure, u0, c, dy, max_iter)
        if s is not None:
            samples.append((s, c, dy))
        return s

    monkeypatch.setattr(br, "newton_at", spy)
    inv.clear_cache()
    inv.inverse_force(ACT, 0.8, 0.05)
    assert len(samples) > 10
    for s, c, dy in samples:
        r, _, out, _ = br._eval(s.mode, s.v, c, dy)
        assert np.all(np.abs(r) <= np.array([br.TOL_MU, br.TOL_Y])[: r.size])
        np.testing.assert_allclose(s.out, out, rtol=1e-13, atol=1e-14)
