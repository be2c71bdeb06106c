"""The free tip's workspace over a pressure × hanging-load grid (``usba_ctrl.solvers.batch``).

Solves every state of the grid with :func:`usba_ctrl.solvers.batch.solve_free_grid`, checks a
few of them against a ``solve()`` of their own loading path, prints one JSON object (size, time,
points left to the loading path, the check) and draws the tip's positions: one line per load
along the pressure, coloured by the load, on the actuator's frame (mm).

    python examples/workspace_map.py [--out workspace.png] [--pressures-kpa 0 16 81] [--loads-n 0 1 41]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from usba_ctrl.model.actuator import DEFAULT_ACTUATOR
from usba_ctrl.solvers.batch import solve_free_grid
from usba_ctrl.solvers.solve import clear_path_cache, solve


def figure(grid, path: str) -> None:
    """The tip positions, a line per load along the pressure (PNG at ``path``)."""
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 5.4), layout="constrained")
    ax = fig.add_subplot()
    norm = Normalize(float(grid.loads[0]), float(grid.loads[-1]))
    cmap = colormaps["viridis"]
    for j, load in enumerate(grid.loads):
        ax.plot(grid.tip_x[:, j] * 1e3, grid.tip_y[:, j] * 1e3, color=cmap(norm(load)), lw=0.9)
    for i in range(0, grid.pressures.size, max(1, grid.pressures.size // 8)):  # iso-pressure lines
        ax.plot(grid.tip_x[i] * 1e3, grid.tip_y[i] * 1e3, color="0.55", lw=0.6, ls="--")
        ax.annotate(f"{grid.pressures[i] / 1e3:g} kPa", (grid.tip_x[i, 0] * 1e3, grid.tip_y[i, 0] * 1e3),
                    fontsize=7, color="0.35")
    fig.colorbar(ScalarMappable(norm, cmap), ax=ax, label="hanging load [N]")
    ax.set(xlabel="tip x [mm]", ylabel="tip y [mm]", aspect="equal",
           title=f"free tip over {grid.pressures.size} × {grid.loads.size} states")
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=130)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="workspace.png", help="the figure (PNG)")
    ap.add_argument("--pressures-kpa", nargs=3, type=float, default=(0.0, 16.0, 81), metavar=("LO", "HI", "N"))
    ap.add_argument("--loads-n", nargs=3, type=float, default=(0.0, 1.0, 41), metavar=("LO", "HI", "N"))
    ap.add_argument("--checks", type=int, default=10, help="states checked against their own loading path")
    args = ap.parse_args(argv)
    pressures = np.linspace(args.pressures_kpa[0] * 1e3, args.pressures_kpa[1] * 1e3, int(args.pressures_kpa[2]))
    loads = np.linspace(args.loads_n[0], args.loads_n[1], int(args.loads_n[2]))
    solve_free_grid(DEFAULT_ACTUATOR, pressures[:2], loads[:2])  # the compiled functions loaded
    t = time.perf_counter()
    grid = solve_free_grid(DEFAULT_ACTUATOR, pressures, loads)
    elapsed = time.perf_counter() - t
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(args.checks):
        i, j = rng.integers(pressures.size), rng.integers(loads.size)
        clear_path_cache()
        eq = solve(pressures[i], loads[j])
        worst = max(worst, float(np.hypot(eq.tip_x - grid.tip_x[i, j], eq.tip_y - grid.tip_y[i, j])))
    figure(grid, args.out)
    print(json.dumps({"states": int(grid.solved.size), "solved": int(grid.solved.sum()), "seconds": elapsed,
                      "left_to_the_path": grid.resolved, "checked": args.checks, "worst_check_mm": worst * 1e3,
                      "figure": args.out}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
