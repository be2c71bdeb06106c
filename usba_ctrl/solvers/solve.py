"""Free and contact equilibria: the public ``solve`` and ``solve_sweep``.

``method="rod"`` follows the loading path on the rod ODE (:mod:`usba_ctrl.solvers.continuation`).
``method="elliptic"`` solves the paper's elliptic-integral equations (:mod:`usba_ctrl.model.elliptic`)
for the same branch: the rod's loading path picks the branch and shape type, then Newton on the
elliptic unknowns (tip angle, and contact force) converges to the elliptic form's own root. It
applies to tip loads only (no ``self_weight`` in plane, no ``base_compliance``).

The loading path of each actuator and loads is remembered (the last :data:`PATH_CACHE_SIZE`):
a later ``solve`` at a higher pressure continues from the highest remembered state below it,
which is the state the path from zero passes through, instead of starting again from zero.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from ..compiled import numeric
from ..errors import ConvergenceError, NoSolutionError, UsageError
from ..model.actuator import DEFAULT_ACTUATOR, Actuator
from ..model.elliptic import dead_tip_force
from ..model.equilibrium import HANGING, Condition, Equilibrium
from ..model.rod import param_vector, rod_curve_function
from .continuation import PathState, apply_loads, check_plane, loading_path

METHODS = ("rod", "elliptic")
PATH_CACHE_SIZE = 64  # loading paths remembered (actuator and loads)
PATH_STATES_KEPT = 256  # states remembered per path, the highest pressures

_PATHS: OrderedDict[tuple, list[PathState]] = OrderedDict()
# zero-pressure states under a tip load alone, per actuator and load direction: {load: state}
_LOADED: OrderedDict[tuple, dict[float, PathState]] = OrderedDict()


def clear_path_cache() -> None:
    """Forget every remembered loading path."""
    _PATHS.clear()
    _LOADED.clear()


def _loaded_state(act: Actuator, cond: Condition) -> PathState:
    """The zero-pressure state of the load ramp (``continuation.apply_loads``).

    Where the tip load is the only dead load, the ramp to a load ``F`` passes through the state
    of every smaller load ``F'`` in the same direction (at scale ``F'/F``): it goes on from the
    largest such state remembered. A ramp that buckles on the way is run again from zero.
    """
    scalable = cond.load > 0 and dead_tip_force(act, cond) == cond.tip_force and \
        not (cond.gravity_dir is not None and act.effects.get("self_weight", {}).get("w", 0.0))
    if not scalable:
        return apply_loads(act, cond)
    key = (param_vector(act, replace(cond, load=0.0, contact_dy=None), 0.0).tobytes(), cond.load_dir)
    known = _LOADED.setdefault(key, {})
    below = [f for f in known if f <= cond.load]
    start = (max(below) / cond.load, known[max(below)]) if below else None
    state = apply_loads(act, cond, start)
    if state.snapped and start is not None:
        state = apply_loads(act, cond)
    if not state.snapped:
        known[cond.load] = state
        while len(known) > PATH_STATES_KEPT:
            known.pop(next(iter(known)))
    _LOADED.move_to_end(key)
    while len(_LOADED) > PATH_CACHE_SIZE:
        _LOADED.popitem(last=False)
    return state


def _path_key(act: Actuator, cond: Condition) -> tuple:
    return param_vector(act, cond, 0.0).tobytes(), cond.contact_dy


def _path_state(act: Actuator, cond: Condition) -> PathState:
    """The loading path's state at ``cond``, continued from the highest remembered state below it."""
    key = _path_key(act, cond)
    states = _PATHS.get(key, [])
    below = [s for s in states if s.pressure <= cond.pressure]  # sorted by pressure
    if below:
        start = below[-1]
        # the predictor's history: states on the same side of any snap (the flag sticks once snapped)
        history = tuple(s for s in below[-3:-1] if s.snapped == start.snapped and s.mode == start.mode)
    else:
        start, history = _loaded_state(act, cond), ()
        check_plane(cond, start)
    state = loading_path(act, cond, start, history)
    if start.snapped:
        state = replace(state, snapped=True)
    if all(s.pressure != state.pressure for s in states):
        states = sorted([*states, state], key=lambda s: s.pressure)[-PATH_STATES_KEPT:]
    _PATHS[key] = states
    _PATHS.move_to_end(key)
    while len(_PATHS) > PATH_CACHE_SIZE:
        _PATHS.popitem(last=False)
    return state


def solve(
    pressure: float,
    load: float = 0.0,
    load_dir: float = HANGING,
    contact_dy: float | None = None,
    gravity_dir: float | None = None,
    *,
    actuator: Actuator = DEFAULT_ACTUATOR,
    method: str = "rod",
) -> Equilibrium:
    """Solve the static state of ``actuator`` (all SI).

    Parameters
    ----------
    pressure : driving pressure [Pa]
    load, load_dir : tip dead force [N] and its direction [rad] (−π/2 hangs)
    contact_dy : a frictionless plane ``y = contact_dy`` [m] the tip presses on, or ``None``
    gravity_dir : in-plane gravity direction [rad] for ``self_weight``, or ``None``
    actuator : the actuator (default: the paper's)
    method : ``"rod"`` or ``"elliptic"``

    Returns
    -------
    Equilibrium
        The converged state with its shape; raises :class:`NoSolutionError` if the state does not
        exist and :class:`ConvergenceError` if a solver fails (never an unconverged answer).
    """
    cond = Condition(pressure, load, load_dir, contact_dy, gravity_dir)
    return solve_condition(actuator, cond, method=method)


def solve_condition(act: Actuator, cond: Condition, *, method: str = "rod", start: PathState | None = None) -> Equilibrium:
    """:func:`solve` for a :class:`Condition`, optionally continuing from ``start``."""
    check_method(act, cond, method)
    state = _path_state(act, cond) if start is None else loading_path(act, cond, start)
    eq = equilibrium_from_state(act, cond, state)
    if method == "elliptic":
        from ..model.elliptic import refine_elliptic

        eq = refine_elliptic(act, cond, eq)
    return eq


def solve_sweep(act: Actuator, conds: Sequence[Condition], *, method: str = "rod") -> list[Equilibrium | Exception]:
    """Follow a sweep row by row (docs/solvers.md), each row starting from the previous row's state.

    A row without a solution yields its exception (:class:`NoSolutionError`,
    :class:`ConvergenceError`) in place of an :class:`Equilibrium`; the next row then continues
    from the last state that existed. A row whose elliptic refinement fails yields that error,
    but its rod state exists and the next row starts from it. With ``method="elliptic"``, a row the elliptic form cannot
    represent (in-plane self-weight, a compliant clamp) yields a :class:`UsageError` saying so,
    while the loading path goes on underneath on the rod.
    """
    if method not in METHODS:
        raise UsageError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")
    results: list[Equilibrium | Exception] = []
    state: PathState | None = None
    history: list[PathState] = []  # the rows before ``state`` on the same loads, for the predictor
    loads = None
    for cond in conds:
        if replace(cond, pressure=0.0) != loads:
            history, loads = [], replace(cond, pressure=0.0)
        try:
            check_method(act, cond, method)
            unsupported = None
        except UsageError as exc:
            unsupported = exc
        try:
            # a contact row whose tip is still free continues in free mode until it touches
            new = loading_path(act, cond, state, tuple(history[-2:]))
        except NoSolutionError as exc:
            results.append(exc)
            state, history = _free_state_at(act, cond, state), []
            continue
        except ConvergenceError as exc:
            results.append(exc)  # the next row follows the last state that existed to its own pressure
            continue
        # the rod state is this row's state on the loading path, whether or not the elliptic
        # refinement below converges: the next row starts from it
        history = [*history[-1:], state] if state is not None and state.mode == new.mode and not new.snapped else []
        state = new
        eq = equilibrium_from_state(act, cond, new)
        if method == "elliptic" and unsupported is None:
            from ..model.elliptic import refine_elliptic

            try:
                eq = refine_elliptic(act, cond, eq)
            except (NoSolutionError, ConvergenceError) as exc:
                results.append(exc)
                continue
        results.append(eq if unsupported is None else unsupported)
    return results


def resolve(act: Actuator, cond: Condition, previous: Equilibrium) -> Equilibrium:
    """Re-solve a rod state for slightly changed parameters or condition, by Newton from ``previous``.

    Used inside fits, where each row is re-solved many times: the branch is kept by starting from
    the previous solution. Falls back to the full loading path if Newton fails, the state changes
    mode (contact made or lost) or the root lost stability.
    """
    from ..model.rod import param_vector
    from .continuation import newton

    if previous.in_contact and cond.contact_dy is None:
        return solve_condition(act, cond)
    mode = "contact" if previous.in_contact else "free"
    c = param_vector(act, cond)
    if mode == "contact" and cond.contact_dy is not None:
        c = np.append(c, cond.contact_dy)
    u = previous.unknowns[:2] if mode == "contact" else previous.unknowns[:1]
    state = newton(mode, u, c)
    if state is None or not (state.jac > 0 if mode == "free" else state.u[1] >= 0):
        return solve_condition(act, cond)
    if mode == "free" and cond.contact_dy is not None and state.out[2] >= cond.contact_dy:
        return solve_condition(act, cond)
    if abs(state.out[3] - previous.tip_angle) > 0.5:
        return solve_condition(act, cond)
    return equilibrium_from_state(act, cond, state)


def _free_state_at(act: Actuator, cond: Condition, state: PathState | None) -> PathState | None:
    """The free state at ``cond.pressure`` (a contact row that did not touch): the next row starts here."""
    free_cond = replace(cond, contact_dy=None)
    try:
        return loading_path(act, free_cond, state)
    except (NoSolutionError, ConvergenceError):
        return None


def check_method(act: Actuator, cond: Condition, method: str) -> None:
    """Raise :class:`UsageError` if ``method`` is unknown or cannot represent ``act``/``cond``."""
    if method not in METHODS:
        raise UsageError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")
    if method == "elliptic":
        if "self_weight" in act.effects and cond.gravity_dir is not None and act.effects["self_weight"]["w"] != 0:
            raise UsageError("the elliptic form covers tip loads only: self_weight needs --method rod")
        if "base_compliance" in act.effects:
            raise UsageError("the elliptic form assumes a rigid clamp: base_compliance needs --method rod")
        if "stiffness_taper" in act.effects and act.effects["stiffness_taper"]["taper"] != 0:
            raise UsageError("the elliptic form assumes a uniform EI: stiffness_taper needs --method rod")


def equilibrium_from_state(act: Actuator, cond: Condition, state: PathState) -> Equilibrium:
    """The :class:`Equilibrium` (with its shape) of a converged rod state."""
    u = (state.u[0], state.u[1] if state.mode == "contact" else 0.0)
    c = param_vector(act, cond, cond.pressure)
    nodes = numeric(rod_curve_function)(np.array(u), c)
    theta, x, y, mu, s_def, kappa = nodes.T
    s_ref = np.linspace(0.0, act.l0, nodes.shape[0])
    reaction = u[1]
    fx, fy = dead_tip_force(act, cond)
    w = act.effects.get("self_weight", {}).get("w", 0.0) if cond.gravity_dir is not None else 0.0
    gx, gy = (math.cos(cond.gravity_dir), math.sin(cond.gravity_dir)) if cond.gravity_dir is not None else (0.0, 0.0)
    total = (fx + w * gx * act.l0, fy - reaction + w * gy * act.l0)
    loaded = fx != 0 or fy != 0 or w != 0 or reaction != 0
    notes = ("snapped to another stable state on the loading path (past a fold or a buckling point)",) \
        if state.snapped else ()
    return Equilibrium(
        condition=cond,
        tip_x=float(x[-1]),
        tip_y=float(y[-1]),
        tip_angle=float(theta[-1]),
        length=float(s_def[-1]),
        shape_type=shape_type(kappa, loaded),
        s_ref=s_ref,
        x=x,
        y=y,
        theta=theta,
        method="rod",
        iterations=state.iterations,
        residual=state.residual,
        converged=True,
        base_moment=-float(u[0]),
        base_force=(-total[0], -total[1]),
        unknowns=tuple(state.u),
        force=float(reaction) if state.mode == "contact" else None,
        contact_angle=float(theta[-1]) if state.mode == "contact" else None,
        notes=notes,
    )


def shape_type(kappa: np.ndarray, loaded: bool) -> str:
    """``arc`` without external load; ``type2`` if the curvature changes sign inside the beam."""
    if not loaded:
        return "arc"
    inner = kappa[1:-1]
    scale = max(float(np.max(np.abs(kappa))), 1e-300)
    has_neg = np.any(inner < -1e-9 * scale)
    has_pos = np.any(inner > 1e-9 * scale)
    return "type2" if has_neg and has_pos else "type1"


__all__ = ["solve", "solve_condition", "solve_sweep", "Equilibrium", "Condition", "NoSolutionError", "ConvergenceError"]
