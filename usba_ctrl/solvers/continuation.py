"""The loading path (docs/solvers.md) on the rod formulation: Newton, continuation, contact events, folds.

A state is followed quasi-statically: the dead loads are applied at zero pressure (with the
contact plane in place: a tip they carry onto it rests there, :func:`zero_pressure_state`),
then the pressure moves to its target in adaptive steps, each Newton solve starting from the
previous state. Two events switch the unknowns: a free tip rising through the contact plane (contact
starts with ``R = 0``) and a contact reaction falling through zero (lift-off). Where a fold ends
the branch (Newton finds no nearby root, or the root found has lost stability, i.e. the sign of
``∂μ(l0)/∂μ(0)``), the actuator snaps: the stable root reached by moving on in the direction the
state was moving is returned. The steps, events and failures are the loading-path engine's
(:mod:`usba_ctrl.solvers.path`); this module supplies the rod's Newton, predictor and snap.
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
from .path import (
    BRACKET_RETRIES,
    LIMITS,
    MAX_TURN,
    TOL_MU,
    TOL_Y,
    At,
    _event,
    _switch,
    at_x,
    extrapolate,
    locate,
    march,
    predicted_residual,
    turn_limit,
)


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
    tolerance, is below ``path.PREDICTED_TOL``: then the last step is taken without a further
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
    for it in range(LIMITS["forward"].max_newton):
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
    return _load_ramp(act, cond, start)[0]


def _load_ramp(act: Actuator, cond: Condition, start: tuple[float, PathState] | None = None,
               plane: float | None = None) -> tuple[PathState, tuple[float, PathState] | None]:
    """:func:`apply_loads`, ``(state, before)``. With ``plane``, the ramp stops at its first state
    whose tip reaches ``y = plane``; ``before``, ``(scale, state)``, is the ramp's state before it,
    marked snapped if the ramp buckled on the way (``None`` if the ramp ends below the plane)."""
    alpha = (cond.load * act.l0**2 + _w(act, cond) * act.l0**3) / act.ei
    n = max(1, int(math.ceil(alpha / 0.5)))
    if start is None:
        straight = newton("free", [0.0], _c(act, cond, 0.0, 0.0))
        if straight is None:
            raise ConvergenceError("could not solve the unloaded rod at zero pressure")
        start = (0.0, straight)
    scale, state = start
    step, buckled = 1.0 / n, False
    ramp = [(scale, state.u)]
    while scale < 1.0:
        nxt_scale = min(1.0, scale + step)
        nxt = newton("free", extrapolate(ramp, nxt_scale), _c(act, cond, 0.0, nxt_scale))
        if nxt is not None and nxt.jac <= 0 < state.jac:
            nxt = None  # crossed a fold onto the unstable branch
        if nxt is None and step > 1e-3 / n:
            step /= 4
            continue
        jump = nxt is None
        if nxt is None:  # the straight-ahead state is lost: buckle, a full step on
            nxt_scale = min(1.0, scale + 1.0 / n)
            nxt, buckled = _buckle(act, cond, state, nxt_scale), True
            ramp = []
        if plane is not None and nxt.out[2] >= plane:
            if jump:
                raise ConvergenceError(
                    f"the rod buckles onto the contact plane y = {plane * 1e3:.4g} mm while the dead loads "
                    f"are applied at zero pressure ({nxt_scale:.0%} of them): not followed")
            return nxt, (scale, replace(state, snapped=buckled))
        state, scale, step = nxt, nxt_scale, 1.0 / n
        ramp = [*ramp[-2:], (scale, state.u)]
    return replace(state, snapped=buckled), None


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
    """Move ``state`` quasi-statically to pressure ``target`` (up or down), handling events, on the
    loading-path engine (:func:`usba_ctrl.solvers.path.march`, limits ``LIMITS["forward"]``).

    ``history``: states of the same path before ``state`` (oldest first), for the predictor.
    """
    snapped = [False]

    def correct(s: PathState, trail: list[PathState], p: float, smallest: bool) -> tuple[PathState | None, str]:
        nxt = newton(s.mode, _predict(trail, p), _c(act, cond, p))
        if nxt is not None and s.mode == "free" and nxt.jac <= 0 < s.jac:
            return None, "fold"  # crossed a fold onto the unstable branch
        if nxt is not None and abs(nxt.out[3] - s.out[3]) > MAX_TURN:
            return None, "turn"  # too large a jump for one step: refine
        return nxt, "" if nxt is not None else "newton"

    def failed(s: PathState, trail, prev: PathState | None, p: float, why: str, smallest: bool) -> PathState | None:
        if not smallest:
            return None
        if s.mode != "free":
            raise BranchEndError(
                f"the contact branch ends near {s.pressure / 1e3:.4g} kPa (tip angle {math.degrees(s.out[3]):.0f} deg, "
                f"force {s.u[1]:.3g} N): no state on the plane was found past it (a fold, where the finger "
                "would snap along the plane, beyond a frictionless point contact)")
        snapped[0] = True
        return snap(act, cond, s, p, s.u[0] - prev.u[0] if prev is not None else 0.0)

    def begin(onset: PathState, mode: str, b: PathState) -> PathState:
        new = newton(mode, (onset.u[0], 0.0) if mode == "contact" else (onset.u[0],), _c(act, cond, onset.pressure))
        if new is None:
            raise ConvergenceError(f"could not switch to the {mode} state at {onset.pressure / 1e3:.4g} kPa")
        return follow(act, cond, new, b.pressure)

    def cross(a: PathState, b: PathState, event: str) -> PathState:
        return _switch(a, b, event, lambda lo, hi, ev: _onset(act, cond, lo, hi, ev),
                       lambda at, mode: begin(at, mode, b))

    limits = LIMITS["forward"]
    end, _ = march(state, target, limits, correct, failed, position=_pressure,
                   step=min(limits.max_step, max(abs(target - state.pressure), limits.min_step)),
                   previous=history[-1] if history else None, trail=history,
                   event=lambda a, b: _event(cond.contact_dy, a, b), cross=cross,
                   limit_step=lambda a, b, h: turn_limit(a, b, h, limits))
    return replace(end, snapped=True) if snapped[0] else end


def _pressure(s: PathState) -> float:
    return s.pressure


def _predict(path: list[PathState], p_next: float):
    """The unknowns at ``p_next`` extrapolated from the last states of ``path`` in the last one's mode."""
    same = [s for s in path if s.mode == path[-1].mode]
    return extrapolate([(s.pressure, s.u) for s in same], p_next)


def _onset(act: Actuator, cond: Condition, a: PathState, b: PathState, event: str) -> PathState:
    """The state at the contact onset or lift-off between ``a`` and ``b`` (secant/bisection on the
    tip's height or the reaction, :func:`usba_ctrl.solvers.path.locate`), in ``a``'s mode."""
    dy = cond.contact_dy or 0.0

    def g(s: PathState) -> float:
        return s.out[2] - dy if event == "touch" else s.u[1]

    return locate(g, a, b, _pressure, lambda lo, hi, p: _bracket_state(act, cond, lo, hi, p),
                  "contact onset" if event == "touch" else "lift-off")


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


def check_plane(cond: Condition, free: PathState) -> None:
    """A tip the dead loads carry onto the plane (``free``: the free state at zero pressure at or
    above it) can rest there only if the plane lies above the clamp (``y > 0``): it pushes the tip
    towards ``−y``, and a plane through or below the base would cut through the clamp."""
    dy = cond.contact_dy
    if dy is not None and not dy > 0 and free.out[2] >= dy:
        raise UsageError(
            f"the contact plane y = {dy * 1e3:.4g} mm is not above the clamp (y = 0): the loaded tip "
            f"(y = {free.out[2] * 1e3:.4g} mm at zero pressure) cannot rest on it")


def zero_pressure_state(act: Actuator, cond: Condition, free: PathState | None = None) -> PathState:
    """The state at zero pressure with the dead loads ramped on and the contact plane in place.

    ``free``: the free ramp's end (:func:`apply_loads`), if known. Where it lies below the plane
    (or there is none) it is the state. Where the loads carry the tip onto the plane (a buoyant
    finger under a plane above it, a sinking one mounted over a plane below it), the ramp is
    followed again with the plane in place on the loading-path engine (limits ``LIMITS["ramp"]``,
    the load scale as parameter): the touch is located, the tip rests on the plane with the
    reaction as an unknown, and a lift-off on the way is an event too. Refuses a plane the tip
    would rest on that is not above the clamp (:func:`check_plane`).
    """
    if free is None:
        free = apply_loads(act, cond)
    check_plane(cond, free)
    dy = cond.contact_dy
    if dy is None or free.out[2] < dy:
        return free
    after, before = _load_ramp(act, cond, plane=dy)
    if before is None:
        return after
    start = At(*before)

    def correct(r: At, trail: list[At], x: float, smallest: bool) -> tuple[At | None, str]:
        s = r.state
        guess = extrapolate([(t.x, t.state.u) for t in trail if t.state.mode == s.mode], x)
        nxt = newton(s.mode, guess, _c(act, cond, 0.0, x))
        if nxt is not None and s.mode == "free" and nxt.jac <= 0 < s.jac:
            return None, "fold"
        if nxt is not None and abs(nxt.out[3] - s.out[3]) > MAX_TURN:
            return None, "turn"
        return (None, "newton") if nxt is None else (At(x, nxt), "")

    def failed(r: At, trail, prev, x: float, why: str, smallest: bool) -> At | None:
        if not smallest:
            return None
        raise ConvergenceError(
            f"the {r.state.mode} state is lost at {r.x:.4g} of the dead loads on the plane "
            f"y = {dy * 1e3:.4g} mm at zero pressure ({why})")

    def begin(at: At, mode: str) -> At:
        u = (at.state.u[0], 0.0) if mode == "contact" else (at.state.u[0],)
        new = newton(mode, u, _c(act, cond, 0.0, at.x))
        if new is None:
            raise ConvergenceError(f"could not switch to the {mode} state at {at.x:.4g} of the dead loads")
        return At(at.x, new)

    def cross(a: At, b: At, event: str) -> At:
        return _switch(a, b, event, lambda lo, hi, ev: _ramp_onset(act, cond, lo, hi, ev), begin)

    end, _ = march(start, 1.0, LIMITS["ramp"], correct, failed, position=at_x,
                   step=min(LIMITS["ramp"].max_step, 1.0 - start.x),
                   event=lambda a, b: _event(dy, a.state, b.state), cross=cross)
    return replace(end.state, snapped=True) if start.state.snapped else end.state


def _ramp_onset(act: Actuator, cond: Condition, a: At, b: At, event: str) -> At:
    """The touch or lift-off between ``a`` and ``b`` on the load ramp, in ``a``'s mode
    (:func:`usba_ctrl.solvers.path.locate` on the load scale)."""
    dy = cond.contact_dy or 0.0

    def g(r: At) -> float:
        return r.state.out[2] - dy if event == "touch" else r.state.u[1]

    def solve_at(lo: At, hi: At, x: float) -> At | None:
        t = (x - lo.x) / (hi.x - lo.x)
        for guess in (lo.state.u, tuple(p + t * (q - p) for p, q in zip(lo.state.u, hi.state.u))):
            s = newton(lo.state.mode, guess, _c(act, cond, 0.0, x))
            if s is not None and not (lo.state.mode == "free" and s.jac <= 0 < lo.state.jac):
                return At(x, s)
        return None

    return locate(g, a, b, at_x, solve_at, "contact onset" if event == "touch" else "lift-off",
                  unit=(1.0, "of the dead loads at zero pressure"))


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
        start, history = zero_pressure_state(act, cond), ()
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
