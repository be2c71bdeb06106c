"""The loading path (docs/solvers.md) on the rod formulation: Newton, continuation, contact events, folds.

A state is followed quasi-statically: the dead loads are applied at zero pressure, then the
pressure moves to its target in adaptive steps, each Newton solve starting from the previous
state. Two events switch the unknowns: a free tip rising through the contact plane (contact
starts with ``R = 0``) and a contact reaction falling through zero (lift-off). Where a fold ends
the branch (Newton finds no nearby root, or the root found has lost stability, i.e. the sign of
``∂μ(l0)/∂μ(0)``), the actuator snaps: the stable root reached by moving on in the direction the
state was moving is returned.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from ..compiled import numeric
from ..errors import BranchEndError, ConvergenceError, NoSolutionError, UsageError
from ..model.actuator import Actuator
from ..model.equilibrium import Condition
from ..model.rod import moment_scale, param_vector, rod_function, rod_newton_function

MAX_NEWTON = 12
TOL_MU = 1e-13  # N·m
TOL_Y = 1e-13  # m
PREDICTED_TOL = 1e-2  # a residual predicted below 1 % of the tolerance ends Newton without evaluating it
MIN_STEP = 10.0  # Pa: folds are located to 10 Pa (the paper's gauge reads to ±250 Pa)
MAX_STEP = 2000.0  # Pa
MAX_TURN = 0.6  # rad: a step that turns the tip further is refined (a jump to another branch)
MAX_BISECTION = 60  # secant/bisection steps locating a contact event
BRACKET_RETRIES = 6  # trial pressures, each nearer the solved end, before an event counts as not located


@dataclass(frozen=True)
class PathState:
    """A converged rod state on the loading path.

    ``mode`` is ``"free"`` or ``"contact"``; ``u`` the unknowns (``[μ0]`` or ``[μ0, R]``);
    ``out`` the rod outputs ``[μ_tip, x_tip, y_tip, θ_tip, length, θ_base]``.
    """

    mode: str
    pressure: float
    u: tuple[float, ...]
    out: tuple[float, ...]
    jac: float
    iterations: int
    residual: float
    snapped: bool = False


def _c(act: Actuator, cond: Condition, pressure: float, load_scale: float = 1.0) -> np.ndarray:
    c = param_vector(act, cond, pressure, load_scale)
    if cond.contact_dy is not None:
        c = np.append(c, cond.contact_dy)
    return c


def newton(mode: str, u0, c: np.ndarray) -> PathState | None:
    """Newton on the rod residual from ``u0``; ``None`` if it does not converge.

    Converged when the residual is within ``TOL_MU``/``TOL_Y``, or when the last two iterations
    converge so fast (quadratically) that the next residual, ``ρ_k³/ρ_(k−1)²`` in units of the
    tolerance, is below ``PREDICTED_TOL``: then the last step is taken without a further
    evaluation, and the outputs are carried along it to first order (their error is of the
    step's square, below round-off there). One or two unknowns: the arithmetic is on Python
    floats (a 2×2 solve by Cramer's rule), which here costs less than numpy's per-call overhead.
    """
    fn = numeric(rod_newton_function, mode == "contact")
    cc = c if mode == "contact" else c[: fn.size1_in(1)]
    u = [float(v) for v in u0]
    nu = len(u)
    scale = (TOL_MU, TOL_Y)[:nu]
    norms: list[float] = []
    for it in range(MAX_NEWTON):
        rl, jl, out, dout = _evaluate(fn, u, cc)
        if not all(map(math.isfinite, rl)) or not all(map(math.isfinite, jl)):
            return None
        ratio = max(abs(a) / s for a, s in zip(rl, scale))
        if ratio <= 1.0:
            return _state(mode, c, u, jl, out, it, max(abs(v) for v in rl))
        norms.append(ratio)
        if it >= 5 and norms[-1] > 0.1 * norms[-4]:
            return None  # not converging: let the caller shorten the step
        du = _newton_step(jl, rl)
        if du is None:
            return None
        lim = 0.5 * (abs(u[0]) + 0.05)
        limited = abs(du[0]) > lim
        if limited:
            du = [d * (lim / abs(du[0])) for d in du]
        u = [a + d for a, d in zip(u, du)]
        predicted = None if limited else predicted_residual(norms)
        if predicted is not None:
            out = out + dout.reshape(nu, out.size).T @ np.asarray(du)
            return _state(mode, c, u, jl, out, it + 1, predicted * max(scale))
        if it > 2 and all(abs(d) <= 1e-15 * (1 + abs(a)) for a, d in zip(u, du)):
            rl, jl, out, _ = _evaluate(fn, u, cc)
            if all(abs(a) <= 100 * s for a, s in zip(rl, scale)):
                return _state(mode, c, u, jl, out, it, max(abs(v) for v in rl))
    return None


def predicted_residual(norms: list[float]) -> float | None:
    """The next residual (in units of the tolerance) when the last two, ``norms[-2:]``, show
    quadratic convergence and it falls below ``PREDICTED_TOL``: ``ρ_k³/ρ_(k−1)²``; else ``None``."""
    if len(norms) < 2 or not norms[-1] < 1e-2 * norms[-2]:
        return None
    predicted = norms[-1] ** 3 / norms[-2] ** 2
    return predicted if predicted <= PREDICTED_TOL else None


def _evaluate(fn, u: list[float], cc: np.ndarray) -> tuple[list[float], list[float], np.ndarray, np.ndarray]:
    """The rod's residual and row-major Jacobian (Python floats), outputs and their Jacobian
    (column-major buffers, valid until the next call) at ``u``."""
    r, J, out, dout = fn.flat(u, cc)
    rl, jl = r.tolist(), J.tolist()
    if len(rl) == 2:
        jl = [jl[0], jl[2], jl[1], jl[3]]  # row-major
    return rl, jl, out, dout


def _newton_step(jac: list[float], r: list[float]) -> list[float] | None:
    """``−J⁻¹ r`` for the 1×1 or 2×2 row-major Jacobian ``jac``; ``None`` if it is singular."""
    if len(r) == 1:
        return None if jac[0] == 0.0 else [-r[0] / jac[0]]
    a, b, c, d = jac
    det = a * d - b * c
    if det == 0.0 or not math.isfinite(det):
        return None
    return [-(d * r[0] - b * r[1]) / det, -(a * r[1] - c * r[0]) / det]


def _state(mode, c, u, jac: list[float], out, it, residual: float) -> PathState:
    """The state at ``u``; ``jac`` is the row-major Jacobian, kept as its determinant."""
    out = tuple(np.asarray(out).ravel().tolist())
    det = jac[0] if mode == "free" else jac[0] * jac[3] - jac[1] * jac[2]
    return PathState(mode, float(c[5]), tuple(float(v) for v in u), out, float(det), it, float(residual))


def apply_loads(act: Actuator, cond: Condition, start: tuple[float, PathState] | None = None) -> PathState:
    """The free state at zero pressure with the dead loads ramped on from the straight rod.

    Where the ramp meets a fold or a bifurcation (a compressive load past the unpressurised
    actuator's buckling load), the step is refined; if the state ahead is still lost, the rod
    buckles (snaps) to the nearest stable state one full step on. ``start``, ``(scale, state)``:
    the ramp's state at ``scale`` of the loads, known already (not buckled), to go on from.
    """
    alpha = (cond.load * act.l0**2 + _w(act, cond) * act.l0**3) / act.ei
    n = max(1, int(math.ceil(alpha / 0.5)))
    scale, state = start if start is not None else (0.0, newton("free", [0.0], _c(act, cond, 0.0, 0.0)))
    step, buckled = 1.0 / n, False
    ramp = [(scale, state.u)]
    while scale < 1.0:
        nxt_scale = min(1.0, scale + step)
        nxt = newton("free", _extrapolate(ramp, nxt_scale), _c(act, cond, 0.0, nxt_scale))
        if nxt is not None and nxt.jac <= 0 < state.jac:
            nxt = None  # crossed a fold onto the unstable branch
        if nxt is None and step > 1e-3 / n:
            step /= 4
            continue
        if nxt is None:  # the straight-ahead state is lost: buckle, a full step on
            nxt_scale = min(1.0, scale + 1.0 / n)
            nxt, buckled = _buckle(act, cond, state, nxt_scale), True
            ramp = []
        state, scale, step = nxt, nxt_scale, 1.0 / n
        ramp = [*ramp[-2:], (scale, state.u)]
    return replace(state, snapped=buckled)


def _buckle(act: Actuator, cond: Condition, state: PathState, load_scale: float) -> PathState:
    """The stable state nearest ``state`` once the zero-pressure load ramp has lost stability.

    Near a symmetric bifurcation the buckled roots can sit too close to the straight one for the
    scan, so Newton is also started off to either side; a tie goes to the side pressure bends
    towards.
    """
    c = _c(act, cond, 0.0, load_scale)
    bound = moment_scale(act, cond)
    found = free_roots(act, cond, 0.0, load_scale=load_scale)
    found += [r for f in (0.003, 0.01, 0.03, 0.1, 0.3) for sign in (1, -1)
              if (r := newton("free", [state.u[0] + sign * f * bound], c)) is not None]
    stable = [r for r in found if r.jac > 0]
    if not stable:
        raise ConvergenceError(f"could not apply the load at zero pressure ({load_scale:.0%} of it)")
    best = min(stable, key=lambda r: (round(abs(r.u[0] - state.u[0]) / bound, 6), -r.u[0]))
    return replace(best, snapped=True)


def _w(act: Actuator, cond: Condition) -> float:
    return act.effects.get("self_weight", {}).get("w", 0.0) if cond.gravity_dir is not None else 0.0


def follow(act: Actuator, cond: Condition, state: PathState, target: float,
           history: tuple[PathState, ...] = ()) -> PathState:
    """Move ``state`` quasi-statically to pressure ``target`` (up or down), handling events.

    ``history``: states of the same path before ``state`` (oldest first), for the predictor.
    """
    p = state.pressure
    step = min(MAX_STEP, max(abs(target - p), MIN_STEP))
    prev: PathState | None = history[-1] if history else None
    path = [*history[-2:], state]
    snapped = False
    while p != target:
        direction = 1.0 if target > p else -1.0
        p_next = target if abs(target - p) <= step else p + direction * step
        guess = _predict(path, p_next)
        jumped = False
        nxt = newton(state.mode, guess, _c(act, cond, p_next))
        if nxt is not None and state.mode == "free" and nxt.jac <= 0 < state.jac:
            nxt = None  # crossed a fold onto the unstable branch
        if nxt is not None and abs(nxt.out[3] - state.out[3]) > MAX_TURN:
            nxt = None  # too large a jump for one step: refine
        if nxt is None:
            if step > MIN_STEP:
                step = max(step / 4, MIN_STEP)
                continue
            if state.mode != "free":
                raise BranchEndError(
                    f"the contact branch ends near {p / 1e3:.4g} kPa (tip angle {math.degrees(state.out[3]):.0f} deg, "
                    f"force {state.u[1]:.3g} N): no state on the plane was found past it (a fold, where the finger "
                    "would snap along the plane, beyond a frictionless point contact)")
            trend = state.u[0] - prev.u[0] if prev is not None else 0.0
            nxt = snap(act, cond, state, p_next, trend)
            snapped = jumped = True
        event = _event(cond, state, nxt)
        if event is not None:
            nxt, jumped = _switch(act, cond, state, nxt, event), True
        turn = abs(nxt.out[3] - state.out[3]) / max(abs(nxt.pressure - state.pressure), MIN_STEP)
        prev, state, p = state, nxt, nxt.pressure
        path = [nxt] if jumped else [*path[-2:], nxt]
        if nxt.iterations <= 4:
            step = min(step * 2, MAX_STEP)
        if not jumped:  # a step the tip would turn more than MAX_TURN in is refused: do not take it
            step = max(min(step, 0.75 * MAX_TURN / max(turn, 1e-12)), MIN_STEP)
    return replace(state, snapped=True) if snapped else state


def _predict(path: list[PathState], p_next: float):
    """The unknowns at ``p_next`` extrapolated from the last states of ``path`` in the last one's mode."""
    same = [s for s in path if s.mode == path[-1].mode]
    return _extrapolate([(s.pressure, s.u) for s in same], p_next)


def _extrapolate(points: list[tuple[float, tuple[float, ...]]], x: float) -> tuple[float, ...]:
    """Lagrange extrapolation to ``x`` through the last (up to three) ``(x_i, u_i)`` of distinct ``x_i``."""
    pts: list[tuple[float, tuple[float, ...]]] = []
    for xi, ui in reversed(points):
        if len(pts) == 3 or any(xi == xj for xj, _ in pts):
            break
        pts.append((xi, ui))
    guess = [0.0] * len(pts[0][1])
    for i, (xi, ui) in enumerate(pts):
        w = math.prod((x - xj) / (xi - xj) for j, (xj, _) in enumerate(pts) if j != i)
        guess = [g + w * v for g, v in zip(guess, ui)]
    return tuple(guess)


def _event(cond: Condition, a: PathState, b: PathState) -> str | None:
    if cond.contact_dy is None:
        return None
    if a.mode == "free" and a.out[2] < cond.contact_dy <= b.out[2]:
        return "touch"
    if a.mode == "contact" and b.u[1] < 0:
        return "lift"
    return None


def _switch(act: Actuator, cond: Condition, a: PathState, b: PathState, event: str) -> PathState:
    """Locate the event between ``a`` and ``b`` by secant/bisection and carry on in the new mode.

    Where Newton fails at a trial pressure, nearer pressures on the solved side are tried; if the
    event cannot be located to tolerance, :class:`ConvergenceError` is raised: the state before
    the event is never taken for its onset.
    """
    def g(s: PathState) -> float:
        return s.out[2] - cond.contact_dy if event == "touch" else s.u[1]

    what = "contact onset" if event == "touch" else "lift-off"
    lo, hi = a, b
    onset: PathState | None = None
    kept, kept_side = 0, ""
    for _ in range(MAX_BISECTION):
        ga, gb = g(lo), g(hi)
        # secant, but bisect once one end has stayed put twice (the other end creeping to the root)
        p = hi.pressure - gb * (hi.pressure - lo.pressure) / (gb - ga) if gb != ga and kept < 2 else 0.5 * (lo.pressure + hi.pressure)
        if not min(lo.pressure, hi.pressure) < p < max(lo.pressure, hi.pressure):
            p = 0.5 * (lo.pressure + hi.pressure)
        mid = _bracket_state(act, cond, lo, hi, p)
        if mid is None:
            raise ConvergenceError(
                f"could not locate the {what} between {lo.pressure / 1e3:.6g} and {hi.pressure / 1e3:.6g} kPa "
                "(Newton fails inside the bracket)")
        if abs(g(mid)) < 1e-14 or abs(hi.pressure - lo.pressure) < 1e-9:
            onset = mid
            break
        side = "lo" if (g(mid) < 0) == (ga < 0) else "hi"
        if side == "lo":
            lo = mid
        else:
            hi = mid
        kept = kept + 1 if side == kept_side else 1
        kept_side = side
    if onset is None:
        raise ConvergenceError(f"could not locate the {what} between {lo.pressure / 1e3:.6g} and "
                               f"{hi.pressure / 1e3:.6g} kPa to tolerance")
    if event == "touch":
        start = (onset.u[0], 0.0)
        new = newton("contact", start, _c(act, cond, onset.pressure))
        mode = "contact"
    else:
        new = newton("free", (onset.u[0],), _c(act, cond, onset.pressure))
        mode = "free"
    if new is None:
        raise ConvergenceError(f"could not switch to the {mode} state at {onset.pressure / 1e3:.4g} kPa")
    return follow(act, cond, new, b.pressure)


def _bracket_state(act: Actuator, cond: Condition, lo: PathState, hi: PathState, p: float) -> PathState | None:
    """The state in ``lo``'s mode at a pressure inside the bracket ``(lo, hi)``, on ``lo``'s branch.

    Newton starts from ``lo`` and from the interpolation of the ends at ``p``; where both fail,
    ``p`` moves towards ``lo`` (a quarter of the way left each time). ``None`` if nothing converges.
    """
    for _ in range(BRACKET_RETRIES):
        t = (p - lo.pressure) / (hi.pressure - lo.pressure)
        guesses = (lo.u, tuple(x + t * (y - x) for x, y in zip(lo.u, hi.u)))
        for guess in guesses:
            s = newton(lo.mode, guess, _c(act, cond, p))
            if s is None:
                continue
            if lo.mode == "free" and s.jac <= 0 < lo.jac:
                continue  # the unstable branch
            if abs(s.out[3] - lo.out[3]) > abs(hi.out[3] - lo.out[3]) + 0.1:
                continue  # another branch
            return s
        p = lo.pressure + 0.25 * (p - lo.pressure)
    return None


def snap(act: Actuator, cond: Condition, state: PathState, pressure: float, trend: float) -> PathState:
    """The stable free state the actuator snaps to at ``pressure`` after the fold near ``state``.

    ``trend`` is how the base moment was changing along the branch as it ended; the state moves
    on that way to the nearest stable root.
    """
    roots = free_roots(act, cond, pressure)
    stable = [s for s in roots if s.jac > 0]
    if not stable:
        raise ConvergenceError(f"no stable state after the fold near {pressure / 1e3:.4g} kPa")
    ahead = [s for s in stable if (s.u[0] - state.u[0]) * trend > 0] or stable
    best = min(ahead, key=lambda s: abs(s.u[0] - state.u[0]))
    return replace(best, snapped=True)


def free_roots(act: Actuator, cond: Condition, pressure: float, n_grid: int = 160,
               load_scale: float = 1.0) -> list[PathState]:
    """Every free equilibrium at ``pressure`` (dead loads × ``load_scale``) found by scanning the
    base moment ``μ(0)``."""
    bound = moment_scale(act, cond)
    grid = np.linspace(-bound, bound, n_grid)
    c = param_vector(act, cond, pressure, load_scale)
    fn = rod_function().map(n_grid)
    z = np.vstack([grid, np.zeros(n_grid)])
    mu_tip = np.asarray(fn(z, np.repeat(c[:, None], n_grid, axis=1)))[0]
    roots: list[PathState] = []
    for i in np.nonzero(np.sign(mu_tip[:-1]) != np.sign(mu_tip[1:]))[0]:
        s = newton("free", [0.5 * (grid[i] + grid[i + 1])], c)
        if s is not None and all(abs(s.u[0] - r.u[0]) > 1e-9 for r in roots):
            roots.append(s)
    return roots


def check_plane(cond: Condition, state: PathState) -> None:
    """The contact plane must lie above the loaded tip at zero pressure."""
    if cond.contact_dy is not None and state.out[2] >= cond.contact_dy:
        raise UsageError(
            f"the contact plane y = {cond.contact_dy * 1e3:.4g} mm is not above the tip at zero pressure "
            f"(y = {state.out[2] * 1e3:.4g} mm)"
        )


def loading_path(act: Actuator, cond: Condition, start: PathState | None = None,
                 history: tuple[PathState, ...] = ()) -> PathState:
    """The state reached by the loading path for ``cond`` (from ``start`` along a sweep).

    ``history``: earlier states of the same path below ``start`` (oldest first), for the predictor.
    """
    if start is not None and start.mode == "contact" and cond.contact_dy is None:
        start = newton("free", start.u[:1], _c(act, cond, start.pressure))  # the plane is taken away
        history = ()
    buckled = False
    if start is None:
        start, history = apply_loads(act, cond), ()
        check_plane(cond, start)
        buckled = start.snapped
    state = follow(act, cond, start, cond.pressure, history)
    if buckled:
        state = replace(state, snapped=True)
    if cond.contact_dy is not None and state.mode != "contact":
        raise NoSolutionError(
            f"the tip does not reach the plane y = {cond.contact_dy * 1e3:.4g} mm at "
            f"{cond.pressure / 1e3:.4g} kPa (free tip y = {state.out[2] * 1e3:.4g} mm)"
        )
    return state
