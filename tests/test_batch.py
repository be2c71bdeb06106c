"""Free states over a pressure × load grid (``usba_ctrl.solvers.batch``): each is the loading path's."""

from __future__ import annotations

import numpy as np
import pytest

from usba_ctrl import compiled as jit
from usba_ctrl.errors import ConvergenceError, UsageError
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR as ACT
from usba_ctrl.solvers.batch import solve_free_grid
from usba_ctrl.solvers.solve import clear_path_cache, solve


def _path_states(pressures, loads) -> tuple[np.ndarray, np.ndarray]:
    """Each point's state from its own loading path from zero pressure (``solve`` per point, the
    rod's continuation, then the elliptic equations on its branch), and where that refinement
    fails (``False`` in the mask) the rod's state."""
    ref = np.empty((3, len(pressures), len(loads)))
    elliptic = np.ones((len(pressures), len(loads)), dtype=bool)
    for i, p in enumerate(pressures):
        for j, f in enumerate(loads):
            clear_path_cache()
            try:
                eq = solve(p, f, method="elliptic")
            except ConvergenceError:
                eq, elliptic[i, j] = solve(p, f), False
            ref[:, i, j] = eq.tip_x, eq.tip_y, eq.tip_angle
    return ref, elliptic


@pytest.mark.parametrize("pressures,loads", [
    (np.linspace(6e3, 14e3, 9), np.linspace(0.3, 1.0, 8)),  # both shape types, the branch boundary
    (np.linspace(10e3, 15e3, 21), np.linspace(1.1, 1.7, 13)),  # the path snaps through near 12.5 kPa
], ids=["smooth", "snap-through"])
def test_grid_states_are_the_loading_paths(pressures, loads):
    grid = solve_free_grid(ACT, pressures, loads)
    assert grid.solved.all()
    ref, elliptic = _path_states(pressures, loads)
    got = np.stack([grid.tip_x, grid.tip_y, grid.tip_angle])
    np.testing.assert_allclose(got[:, elliptic], ref[:, elliptic], rtol=0, atol=1e-10)
    # where only the rod has the state: its RK4 steps and the elliptic quadrature agree to ~1e-6
    np.testing.assert_allclose(got[:, ~elliptic], ref[:, ~elliptic], rtol=0, atol=1e-5)


def test_grid_compiled_and_virtual_machine_agree(monkeypatch):
    pressures, loads = np.linspace(8e3, 12e3, 5), np.linspace(0.4, 0.9, 4)
    results = {}
    for jit_on in ("1", "0"):
        monkeypatch.setenv("USBA_CTRL_JIT", jit_on)
        monkeypatch.setattr(jit, "_loaded", {})
        g = solve_free_grid(ACT, pressures, loads)
        results[jit_on] = np.stack([g.tip_x, g.tip_y, g.tip_angle])
    np.testing.assert_allclose(results["1"], results["0"], rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("pressures,loads,message", [
    ([10e3, 8e3], [0.5], "increase"),
    ([8e3, float("nan")], [0.5], "finite"),
    ([], [0.5], "non-empty"),
    ([-1e3, 8e3], [0.5], "negative"),
])
def test_bad_grids_are_usage_errors(pressures, loads, message):
    with pytest.raises(UsageError, match=message):
        solve_free_grid(ACT, pressures, loads)


def test_effects_outside_the_elliptic_form_are_refused():
    act = ACT.with_effect("base_compliance", {"k_base": 5.0})
    with pytest.raises(UsageError, match="clamp"):
        solve_free_grid(act, [8e3, 9e3], [0.5])


def test_the_workspace_example_runs(tmp_path, capsys):
    """examples/workspace_map.py: the grid, its own check against solve() and the figure."""
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "workspace_map.py"
    spec = importlib.util.spec_from_file_location("workspace_map", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path / "w.png"
    assert module.main(["--out", str(out), "--pressures-kpa", "2", "12", "6", "--loads-n", "0.1", "0.8", "4",
                        "--checks", "3"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["solved"] == res["states"] == 24 and res["worst_check_mm"] < 1e-6
    assert out.stat().st_size > 10_000
