"""The cold path (the paper's PSO start, then Newton or the paper's IPOPT) against the independent
reference's own loading-path state."""

from __future__ import annotations

import math

import pytest
from reference import reference_loading_path

from usba_ctrl.errors import UsageError
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR as ACT
from usba_ctrl.model.equilibrium import Condition
from usba_ctrl.solvers.paper_solver import pso_start, solve_cold, solve_pso_ipopt


@pytest.mark.parametrize("cond", [Condition(5e3, 0.4905), Condition(10e3, 0.981), Condition(14e3, 0.981), Condition(3e3, 0.2, 0.4)])
@pytest.mark.parametrize("refine", ["newton", "ipopt"])
def test_cold_free_solve_matches_reference(cond, refine):
    eq = solve_cold(ACT, cond, refine=refine)
    ref = reference_loading_path(ACT, cond)  # the reference's own loading-path state
    assert math.hypot(eq.tip_x - ref.x, eq.tip_y - ref.y) < 1e-9
    assert abs(eq.tip_angle - ref.theta) < 1e-9
    assert eq.converged and eq.method == "elliptic"


@pytest.mark.parametrize("p,dy", [(8e3, 0.04), (12e3, 0.08)])
@pytest.mark.parametrize("refine", ["newton", "ipopt"])
def test_cold_contact_solve_matches_reference(p, dy, refine):
    eq = solve_cold(ACT, Condition(p, contact_dy=dy), refine=refine)
    ref = reference_loading_path(ACT, Condition(p, contact_dy=dy))
    assert abs(eq.force - ref.force) < 1e-9
    assert abs(eq.contact_angle - ref.theta) < 1e-9


def test_paper_pso_stopping_rule():
    res, branch = pso_start(ACT, Condition(14e3, 0.981))
    assert res.converged and res.fitness < 1e-4 and branch in (1, -1)
    res, _ = pso_start(ACT, Condition(14e3, 0.981), max_iter=1, tol=1e-30)
    assert not res.converged  # the paper: past the iteration cap there is "no solution"


def test_cold_refinements_are_named_and_checked():
    assert "IPOPT" in solve_pso_ipopt(ACT, Condition(5e3, 0.4905)).notes[0]
    assert "Newton" in solve_cold(ACT, Condition(5e3, 0.4905)).notes[0]
    with pytest.raises(UsageError, match="refinement"):
        solve_cold(ACT, Condition(5e3, 0.4905), refine="bfgs")
