"""Free states over a grid of pressures and tip loads, dozens per compiled call.

For maps of the workspace or look-up tables: :func:`solve_free_grid` solves every (pressure,
load) pair of a grid on the elliptic form (tip loads only, like ``method="elliptic"``; no gravity
direction, as for a :class:`~usba_ctrl.model.equilibrium.Condition` without one). The steps are
described in docs/solvers.md ("Grids of free states"):

1. a coarse table of loading-path states (one continuation per load) gives each point a start:
   its tip angle, branch (the sign of the base curvature) and shape family (the sign of the
   first integral ``C``), interpolated, and says where the path snaps;
2. the points of each branch and family go through one compiled function that runs a whole
   Newton solve per point on that family alone, :data:`CHUNK` points a call, on every core
   where the compiler has OpenMP; a point is kept if its residual is at round-off, its root lies
   in its family and its tip angle is near its start;
3. the rest continue along the pressure in their load's column from the nearest solved states;
4. points near a snap, and any the steps above did not settle, are each solved by their own
   loading path (``resolved`` counts them).
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.interpolate import RegularGridInterpolator

from ..compiled import jit_enabled, numeric, openmp_flags
from ..errors import ConvergenceError, NoSolutionError, UsageError
from ..model.actuator import Actuator
from ..model.elliptic import elliptic_params, family_of, family_warm_function
from ..model.equilibrium import HANGING, Condition
from .continuation import loading_path
from .solve import check_method, solve_condition

CHUNK = 64  # points per compiled call
GRID_NEWTON_ITER = 10  # from the starts here Newton converges in 3-6; a start that fails stops early
COARSE = (7, 8)  # loading-path states per axis of the start table (pressures, loads), at most
MAX_TURN_FROM_START = 0.15  # rad: a root farther from its interpolated start is checked on the path
MAX_PROPAGATED_TURN = 0.05  # rad: from the states below it in pressure, at most this turn to the next

__all__ = ["FreeGrid", "solve_free_grid", "grid_function"]


@dataclass(frozen=True)
class FreeGrid:
    """Free states of a pressure × load grid (arrays of shape ``(len(pressures), len(loads))``, SI).

    ``solved`` is false where no state exists (NaN there); ``resolved`` counts the points the
    batch left to the loading path, ``rod_states`` those among them where the elliptic Newton
    failed (in a narrow band around the boundary of the two shape families, ``C ≈ 0``, where the
    quadrature loses accuracy) and the rod's state stands (the formulations agree to about 1e-6
    there, in metres and radians).
    """

    pressures: np.ndarray
    loads: np.ndarray
    tip_x: np.ndarray
    tip_y: np.ndarray
    tip_angle: np.ndarray
    solved: np.ndarray
    resolved: int
    rod_states: int


@functools.cache
def grid_function(base_sign: int, family: str, n: int, parallel: str) -> ca.Function:
    """``(U0, P) → (U, OUT)``: ``n`` warm elliptic Newton solves of one branch and family
    (:func:`usba_ctrl.model.elliptic.family_warm_function`, mapped).

    ``U0`` is ``1 × n`` start tip angles, ``P`` the ``9 × n`` elliptic parameters
    (:func:`usba_ctrl.model.elliptic.elliptic_params`); ``OUT`` rows are
    ``[S, s, x, y, θ_t, valid, C]``. ``parallel`` is CasADi's map parallelization.
    """
    one = family_warm_function(False, base_sign, False, family, GRID_NEWTON_ITER)
    U0, P = ca.MX.sym("U0", 1, n), ca.MX.sym("P", 9, n)
    with _quiet_stderr() if parallel == "openmp" else contextlib.nullcontext():
        mapped = one.map(n, parallel)  # this CasADi build warns that its own evaluation is serial
    return ca.Function("free_grid", [U0, P], mapped(U0, P))


@contextlib.contextmanager
def _quiet_stderr():
    """Silence the process's standard error (file descriptor 2, where CasADi's C++ writes)."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _grid_call(base_sign: int, family: str):
    flags = openmp_flags() if jit_enabled() else None
    parallel = "openmp" if flags else "serial"
    return numeric(grid_function, base_sign, family, CHUNK, parallel, flags=flags or ())


def _axis(name: str, values) -> np.ndarray:
    a = np.asarray(values, dtype=float).ravel()
    if a.size == 0 or not np.all(np.isfinite(a)):
        raise UsageError(f"{name} must be a non-empty list of finite numbers")
    if np.any(np.diff(a) <= 0):
        raise UsageError(f"{name} must increase strictly")
    return a


def _start_table(act: Actuator, pressures: np.ndarray, loads: np.ndarray, load_dir: float):
    """Loading-path states on a coarse sub-grid: tip angle, sign of the base curvature (NaN where
    no state) and, per cell along the pressure, whether the path snapped inside it."""
    cp = np.linspace(pressures[0], pressures[-1], min(COARSE[0], pressures.size))
    cf = np.linspace(loads[0], loads[-1], min(COARSE[1], loads.size))
    theta = np.full((cp.size, cf.size), np.nan)
    kappa = np.full_like(theta, np.nan)
    snapped = np.zeros((max(cp.size - 1, 1), cf.size), dtype=bool)
    for j, f in enumerate(cf):
        state = None
        for i, p in enumerate(cp):
            cond = Condition(float(p), float(f), load_dir)
            try:
                nxt = loading_path(act, cond, state)
            except (NoSolutionError, ConvergenceError):
                snapped[max(i - 1, 0), j], state = True, None  # no state here: leave the cell to the path
                continue
            if nxt.snapped and (state is None or not state.snapped):
                snapped[max(i - 1, 0), j] = True
            theta[i, j] = nxt.out[3]
            kappa[i, j] = elliptic_params(act, cond)[2] + nxt.u[0]  # ∝ the base curvature (M_p + μ0)/EI
            state = nxt
    return cp, cf, theta, kappa, snapped


def _interpolate(axes, table: np.ndarray, pts: np.ndarray) -> np.ndarray:
    if table.shape[0] == 1 or table.shape[1] == 1:  # one coarse row or column: nearest along it
        i = np.abs(axes[0][:, None] - pts[:, 0]).argmin(axis=0)
        j = np.abs(axes[1][:, None] - pts[:, 1]).argmin(axis=0)
        return table[i, j]
    return RegularGridInterpolator(axes, table)(pts)


def _solve_points(fn, start: np.ndarray, params: np.ndarray, pad: tuple[float, np.ndarray] | None = None) -> np.ndarray:
    """``OUT`` (7 × len(start)) of the compiled grid function, :data:`CHUNK` points a call.

    A last, partial call is filled with ``pad`` (a solved tip angle and its parameters, which
    Newton accepts at once), else with copies of a point.
    """
    out = np.empty((7, start.size))
    for k in range(0, start.size, CHUNK):
        m = min(CHUNK, start.size - k)
        u0, pp = np.empty((1, CHUNK)), np.empty((9, CHUNK))
        u0[0, m:], pp[:, m:] = pad if pad is not None else (start[k], params[:, k:k + 1])
        u0[0, :m], pp[:, :m] = start[k:k + m], params[:, k:k + m]
        out[:, k:k + m] = fn(u0, pp)[1][:, :m]
    return out


def solve_free_grid(act: Actuator, pressures, loads, *, load_dir: float = HANGING) -> FreeGrid:
    """Free states of ``act`` at every pressure [Pa] × tip dead load [N] (direction ``load_dir``).

    Parameters
    ----------
    act : the actuator; its effects must be tip-load effects (the elliptic form's scope)
    pressures, loads : increasing 1-D sequences
    load_dir : direction of the loads [rad] (−π/2 hangs)

    Returns
    -------
    FreeGrid
        Each state is the loading path's, to round-off of the elliptic equations.
    """
    P_ax, F_ax = _axis("pressures", pressures), _axis("loads", loads)
    if P_ax[0] < 0:
        raise UsageError("pressures must not be negative")
    check_method(act, Condition(float(P_ax[0]), float(F_ax[0]), load_dir), "elliptic")
    cp, cf, theta_c, kappa_c, snapped = _start_table(act, P_ax, F_ax, load_dir)
    shape = (P_ax.size, F_ax.size)
    P, F = np.meshgrid(P_ax, F_ax, indexing="ij")
    pts = np.column_stack([P.ravel(), F.ravel()])
    # the elliptic parameters: columns 0-4 depend on the pressure only, 5-7 on the load
    by_p = np.array([elliptic_params(act, Condition(float(p), 0.0, load_dir)) for p in P_ax])
    by_f = np.array([elliptic_params(act, Condition(float(P_ax[0]), float(f), load_dir)) for f in F_ax])
    params = np.zeros((9, *shape))
    params[:5] = by_p.T[:5, :, None]
    params[5:8] = by_f.T[5:8, None, :]
    params = params.reshape(9, -1)
    start = _interpolate((cp, cf), theta_c, pts)
    branch = np.where(_interpolate((cp, cf), kappa_c, pts) >= 0, 1, -1)
    family = _family(params, start)
    unsafe = _near_snaps(cp, cf, snapped, pts) | ~np.isfinite(start)
    theta = np.full(pts.shape[0], np.nan)
    tip = np.full((3, pts.shape[0]), np.nan)
    solved_branch = np.zeros(pts.shape[0], dtype=int)
    pads: dict[tuple[int, str], tuple[float, np.ndarray]] = {}

    def attempt(idx: np.ndarray, guess: np.ndarray, b_of: np.ndarray, f_of: np.ndarray, turn: float) -> None:
        """Solve the points ``idx`` from ``guess``; keep the roots within ``turn`` of it."""
        for b in (1, -1):
            for fam in ("a", "b"):
                sel = (b_of == b) & (f_of == fam)
                if not np.any(sel):
                    continue
                i, g = idx[sel], guess[sel]
                out = _solve_points(_grid_call(b, fam), g, params[:, i], pads.get((b, fam)))
                good = (np.abs(out[0] - params[0, i]) < 1e-12) & (out[5] > 0.5) & (np.abs(out[4] - g) <= turn)
                theta[i[good]], tip[:, i[good]], solved_branch[i[good]] = out[4, good], out[2:5, good], b
                if np.any(good) and (b, fam) not in pads:
                    k = i[good][0]
                    pads[(b, fam)] = (theta[k], params[:, k:k + 1])

    idx = np.nonzero(~unsafe)[0]
    attempt(idx, start[idx], branch[idx], family[idx], MAX_TURN_FROM_START)
    # the rest of each load's column continues in pressure from the two nearest solved states, up
    # the column and then down it (the table saw no snap in these cells: the path is smooth there)
    grid_theta, grid_branch = theta.reshape(shape), solved_branch.reshape(shape)
    safe = ~unsafe.reshape(shape)
    for rows in (range(1, shape[0]), range(shape[0] - 2, -1, -1)):
        for i in rows:
            jj = np.nonzero(np.isnan(grid_theta[i]) & safe[i])[0]
            if jj.size == 0:
                continue
            guess, k1 = _extrapolate(P_ax, grid_theta[:, jj], i, up=rows.step == 1)
            keep = np.isfinite(guess)
            jj, guess, k1 = jj[keep], guess[keep], k1[keep]
            if jj.size == 0:
                continue
            flat = np.ravel_multi_index((np.full(jj.size, i), jj), shape)
            b_near, fam = grid_branch[k1, jj], _family(params[:, flat], guess)
            other = np.where(fam == "a", "b", "a")
            for b_try, f_try in ((b_near, fam), (b_near, other), (-b_near, fam), (-b_near, other)):
                left = np.isnan(theta[flat])  # near the shape types' boundary the branch or family changes
                if np.any(left):
                    attempt(flat[left], guess[left], b_try[left], f_try[left], MAX_PROPAGATED_TURN)
    solved = np.isfinite(theta)
    resolved = rod_states = 0
    for i in np.nonzero(~solved)[0]:
        resolved += 1
        cond = Condition(pts[i, 0], pts[i, 1], load_dir)
        try:
            eq = solve_condition(act, cond, method="elliptic")
        except ConvergenceError:  # the elliptic Newton can fail where C is near zero
            try:
                eq = solve_condition(act, cond)
            except (NoSolutionError, ConvergenceError):
                continue
            rod_states += 1
        except NoSolutionError:
            continue
        tip[:, i] = eq.tip_x, eq.tip_y, eq.tip_angle
        solved[i] = True
    return FreeGrid(P_ax, F_ax, tip[0].reshape(shape), tip[1].reshape(shape), tip[2].reshape(shape),
                    solved.reshape(shape), resolved, rod_states)


def _extrapolate(p: np.ndarray, theta: np.ndarray, i: int, up: bool) -> tuple[np.ndarray, np.ndarray]:
    """Tip angles at row ``i`` extrapolated linearly from the two nearest solved rows below it
    (``up``) or above it, per column of ``theta``, and the nearest such row (NaN, -1 if none)."""
    rows = np.arange(i - 1, -1, -1) if up else np.arange(i + 1, p.size)
    guess, nearest = np.full(theta.shape[1], np.nan), np.full(theta.shape[1], -1)
    if rows.size == 0:
        return guess, nearest
    have = np.isfinite(theta[rows])
    n_have = have.cumsum(axis=0)
    found1 = have.any(axis=0)
    k1 = rows[np.argmax(have, axis=0)]
    second = have & (n_have == 2)
    found2 = second.any(axis=0)
    k2 = rows[np.argmax(second, axis=0)]
    cols = np.arange(theta.shape[1])
    t1, t2 = theta[k1, cols], theta[k2, cols]
    slope = np.where(found2, (t1 - t2) / np.where(found2, p[k1] - p[k2], 1.0), 0.0)
    guess = np.where(found1, t1 + slope * (p[i] - p[k1]), np.nan)
    return guess, np.where(found1, k1, -1)


def _family(params: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """The shape family (:func:`usba_ctrl.model.elliptic.family_of`) at tip angles ``theta``."""
    return family_of(theta[None, :], params, False)


def _near_snaps(cp: np.ndarray, cf: np.ndarray, snapped: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Points in a table cell whose pressure interval saw a snap in a neighbouring load column."""
    unsafe = np.zeros(pts.shape[0], dtype=bool)
    for i, j in zip(*np.nonzero(snapped)):
        p_lo, p_hi = cp[i], cp[min(i + 1, cp.size - 1)]
        f_lo, f_hi = cf[max(j - 1, 0)], cf[min(j + 1, cf.size - 1)]
        unsafe |= (pts[:, 0] >= p_lo) & (pts[:, 0] <= p_hi) & (pts[:, 1] >= f_lo) & (pts[:, 1] <= f_hi)
    return unsafe
