"""The public solve remembers loading paths: a solve that continues from a remembered state gives
the state the path from zero gives, snap-through included."""

from __future__ import annotations

import numpy as np
import pytest

from usba_ctrl.solvers import solve as solve_module
from usba_ctrl.solvers.solve import clear_path_cache, solve


@pytest.mark.parametrize("loads", [dict(load=0.49), dict(load=1.5), dict(contact_dy=0.04)],
                         ids=["50 g", "1.5 N (snaps through)", "plane 40 mm"])
def test_remembered_paths_give_the_states_of_the_path_from_zero(loads):
    pressures = np.linspace(2e3, 16e3, 8)
    fresh = []
    for p in pressures:
        clear_path_cache()
        e = solve(p, **loads)
        fresh.append((e.tip_x, e.tip_y, e.tip_angle, e.force or 0.0))
    clear_path_cache()
    order = np.random.default_rng(7).permutation(len(pressures))
    for i in order:
        e = solve(pressures[i], **loads)
        np.testing.assert_allclose((e.tip_x, e.tip_y, e.tip_angle, e.force or 0.0), fresh[i], rtol=1e-10, atol=1e-12)
    assert any(len(states) > 1 for states in solve_module._PATHS.values())  # the memo was used


def test_the_path_memo_is_per_actuator_and_loads():
    from usba_ctrl import DEFAULT_ACTUATOR

    clear_path_cache()
    a = solve(10e3, load=0.49)
    stiff = solve(10e3, load=0.49, actuator=DEFAULT_ACTUATOR.with_effect("pressure_stiffening", {"beta": 2e-5}))
    other_load = solve(10e3, load=0.98)
    assert len(solve_module._PATHS) == 3
    assert abs(a.tip_y - stiff.tip_y) > 1e-3 and abs(a.tip_y - other_load.tip_y) > 1e-3


@pytest.mark.parametrize("load_dir", [-np.pi / 2, np.pi], ids=["hanging", "compressive (buckles past ~1.3 N)"])
def test_remembered_load_ramps_give_the_states_of_the_ramp_from_zero(load_dir):
    """A new load continues the zero-pressure load ramp from the largest smaller load remembered:
    the states must be those of the ramp from the straight rod, buckling included."""
    loads = [0.3, 0.8, 1.2, 1.5, 2.0]
    fresh = {}
    for f in loads:
        clear_path_cache()
        e = solve(9e3, f, load_dir)
        fresh[f] = (e.tip_x, e.tip_y, e.tip_angle, e.notes)
    clear_path_cache()
    for f in np.random.default_rng(3).permutation(loads):
        e = solve(9e3, f, load_dir)
        np.testing.assert_allclose((e.tip_x, e.tip_y, e.tip_angle), fresh[f][:3], rtol=1e-10, atol=1e-12)
        assert e.notes == fresh[f][3]
    assert any(len(known) > 1 for known in solve_module._LOADED.values())  # the memo was used
