"""Contact of one actuator with rigid objects anywhere along its body, with Coulomb friction
(docs/grasping.md).

Formulation. The rod ODE of docs/model.md, with the distal resultant ``n`` carried as a state
(it is no longer known in closed form: contact forces act where the rod happens to be). The
reference length is cut into :data:`N_NODES` equal RK4 steps (segments); each segment ``j``
touches each object ``k`` where it comes closest to it, the point ``x*_jk`` of the cubic Hermite
curve through its end nodes that minimises the gap (between the nodes, not at them), with a force
``λn_jk·ν_k(x*) + λt_jk·τ_k(x*)`` (normal and, with friction, tangential). Integrating from the
clamp with the unknown base moment ``μ0`` and base resultant ``n0``, ``n`` drops by each
segment's force at its end node and ``μ`` by that force's moment about the node (statically the
load at ``x*``); the residuals (:mod:`usba_ctrl.contact.functions`) are the tip's free-end
conditions and, for every segment and object, the complementarity functions of contact (at
``x*``) and of Coulomb's law (the slip measured at the end node). The square, piecewise smooth system is solved by semismooth Newton (the
primal–dual active-set method) with exact Jacobians, along the loading path: the dead loads at
zero pressure, then the pressure raised (or an object moved) in steps; past a fold the state
snaps to one found from the free shape. Friction makes the state depend on that path: each
step's slip is measured from the state before it.

Accuracy. The contact point slides continuously along the rod, so forces and points converge
smoothly with the node count (second order from moving the force within its segment, ``F·h²``):
a body contact's force to about 1e-5 relative at 60 nodes (docs/grasping.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from ..compiled import numeric
from ..errors import ConvergenceError, UsageError
from ..model.actuator import DEFAULT_ACTUATOR, Actuator
from ..model.equilibrium import Condition, state_summary
from ..model.rod import param_vector
from ..solvers.branch import branch, check_p_max
from ..solvers.path import LIMITS, PREDICTED_TOL, TOL_F, TOL_MU, At, at_x, march
from ..solvers.path import extrapolate as extrapolate_path
from . import functions as cf
from .functions import N_NODES
from .objects import Disc, HalfPlane, Object, param_slices

MAX_MOVE = 1e-3  # m: the largest step of an object moved along a path
MAX_CORRECTION = 0.05  # rad: a step whose solution turns the tip this far from the prediction is refined
_CLASSES: dict[str, type[Disc] | type[HalfPlane]] = {"disc": Disc, "plane": HalfPlane}


@dataclass(frozen=True)
class Contact:
    """One contact: at the tip, at a body point, or along an arc (``s_end`` set), SI.

    ``s`` is the deformed arc length from the clamp (``s_end`` the far end of an arc); ``force``
    is the total force the object exerts on the actuator there, ``normal_force`` its part along
    the object's normal, ``tangential_force`` its part along the object's tangent ``τ = (−νy, νx)``
    (signed; zero without friction).
    """

    kind: str
    obj: int
    s: float
    x: float
    y: float
    normal_force: float
    tangential_force: float
    force: tuple[float, float]
    s_end: float | None = None
    nodes: tuple[int, ...] = ()

    def as_dict(self) -> dict[str, object]:
        """The CLI's JSON form (mm, N)."""
        d: dict[str, object] = {"kind": self.kind, "object": self.obj, "s_mm": self.s * 1e3,
                                "x_mm": self.x * 1e3, "y_mm": self.y * 1e3,
                                "normal_force_n": self.normal_force, "tangential_force_n": self.tangential_force}
        if self.s_end is not None:
            d["s_end_mm"] = self.s_end * 1e3
        return d


@dataclass(frozen=True)
class ContactEquilibrium:
    """A solved state of one actuator among objects (SI). Shape arrays run from clamp to tip.

    ``lam`` (``N × K``) are each segment's force along each object's normal, ``lam_t`` along its
    tangent (zeros without friction), acting at ``where`` (``N × K × [τ*, x*, y*]``: the point of
    segment ``j``, from node ``j`` to ``j + 1``, closest to the object), ``gaps`` the gaps there; ``force``/``contact_angle`` are
    the tip's normal force and angle when the tip touches. ``mu`` is the friction coefficient.
    """

    condition: Condition
    objects: tuple[Object, ...]
    tip_x: float
    tip_y: float
    tip_angle: float
    length: float
    shape_type: str
    s_ref: np.ndarray
    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    lam: np.ndarray
    gaps: np.ndarray
    contacts: tuple[Contact, ...]
    base_moment: float
    base_force: tuple[float, float]
    unknowns: np.ndarray
    iterations: int
    residual: float
    force: float | None = None
    contact_angle: float | None = None
    method: str = "rod-contact"
    notes: tuple[str, ...] = field(default_factory=tuple)
    lam_t: np.ndarray | None = None
    mu: float = 0.0
    where: np.ndarray | None = None  # N × K × [τ*, x*, y*]: where each segment's force acts

    def summary(self) -> dict[str, object]:
        """The ``solve --json`` keys plus ``contacts``."""
        out: dict[str, object] = dict(state_summary(self))
        out["contacts"] = [ct.as_dict() for ct in self.contacts]
        return out


@dataclass(frozen=True)
class _Setting:
    """What stays fixed along one contact path: object kinds, friction, discretisation."""

    kinds: tuple[str, ...]
    mu: tuple[float, ...]  # each object's friction coefficient
    n_nodes: int = N_NODES

    @property
    def friction(self) -> bool:
        return max(self.mu) > 0

    @property
    def m(self) -> int:
        return cf.per_node(self.friction)


@dataclass(frozen=True)
class PathPoint:
    """A converged state on a contact path: unknowns, pressure [Pa], object parameters and the
    nodes' positions (``2 × N``, what the next step's slip is measured from)."""

    u: np.ndarray
    pressure: float
    op: np.ndarray
    xy: np.ndarray
    iterations: int = 0
    residual: float = 0.0
    snaps: tuple[float, ...] = ()
    where: np.ndarray | None = None  # N × K × [τ*, x*, y*]: where each segment's force acts


def _op(objects: Sequence[Object]) -> np.ndarray:
    return np.array([v for o in objects for v in o.params()], dtype=float)


def _anchor(kinds: tuple[str, ...], op: np.ndarray) -> np.ndarray:
    """Each object's reference point (a disc's centre, a plane's point): ``2K``, for its displacement."""
    return np.concatenate([op[w][:2] for w in param_slices(kinds)])


def _q(act: Actuator, cond: Condition) -> tuple[float, float]:
    if cond.gravity_dir is None:
        return (0.0, 0.0)
    w = act.effects.get("self_weight", {}).get("w", 0.0)
    return (w * math.cos(cond.gravity_dir), w * math.sin(cond.gravity_dir)) if w else (0.0, 0.0)


def _kc(c: np.ndarray) -> float:
    return 3 * c[3] / c[0] ** 3


def _evaluate(st: _Setting, u, c, op, xprev, op_prev, jac: bool = True, core: bool = False):
    """``(r, D, nodes, gaps, where)`` at ``u``: ``D`` the derivatives :func:`_newton_step` takes
    (``None`` without ``jac``; with ``core``, the 3 × 3 Jacobian of the free end in the base
    unknowns); ``where`` each segment's closest point to each object, ``N × K × [τ*, x*, y*]``."""
    fr = np.array([*st.mu, _kc(c)])
    dop = _anchor(st.kinds, op) - _anchor(st.kinds, op_prev)
    if not (jac or core):
        r, nodes, gaps, where = numeric(cf.state_function, st.kinds, st.friction, st.n_nodes)(u, c, op, xprev, dop, fr)
        return r.ravel(), None, nodes, gaps, np.asarray(where).reshape(st.n_nodes, len(st.kinds), 3)
    fn = numeric(cf.contact_function, st.kinds, st.friction, st.n_nodes)
    r, nodes, gaps, where, *derivatives = fn(u, c, op, xprev, dop, fr)
    D: Any
    if core:
        D = cf.core_jacobian(derivatives[0], derivatives[-1])
    else:
        D = derivatives if jac else None
    return r.ravel(), D, nodes, gaps, np.asarray(where).reshape(st.n_nodes, len(st.kinds), 3)


def newton(st: _Setting, u0: np.ndarray, c: np.ndarray, op: np.ndarray, xprev: np.ndarray,
           op_prev: np.ndarray, line_search: bool = True) -> tuple[np.ndarray, int, float, np.ndarray, float] | None:
    """Semismooth Newton: full steps first (an active-set change may raise ``|r|`` on the way),
    then, if that fails and ``line_search``, with a backtracking line search on ``max |r|``;
    ``None`` if they fail.

    Returns the root, the iterations, ``max |r|``, the nodes there and the tip angle at ``u0``.
    """
    args = (st, u0, c, op, xprev, op_prev)
    return _newton(*args, line_search=False) or (_newton(*args, line_search=True) if line_search else None)


def _newton(st: _Setting, u0, c, op, xprev, op_prev, line_search: bool):
    u = np.array(u0, dtype=float)
    scale = _tolerances(st, c, op)
    r, D, nodes, _, where = _evaluate(st, u, c, op, xprev, op_prev)
    tip0 = float(nodes[-1, 0])
    slid = _slide(st, u, r, where)
    if slid is not None:
        u = slid
        r, D, nodes, _, where = _evaluate(st, u, c, op, xprev, op_prev)
    history: list[float] = []
    for it in range(LIMITS["contact"].max_newton):
        if not np.all(np.isfinite(r)):
            return None
        merit = float(np.max(np.abs(r) / scale))
        if merit <= 1.0:
            return u, it, float(np.max(np.abs(r))), nodes, tip0, where
        history.append(merit)
        if it >= 6 and merit > 1e-2 * history[-5]:
            return None  # not converging: let the caller shorten the step
        du = _newton_step(D, r, _held(st, u, r, it == 0))
        if du is None:
            return None
        t = 1.0
        for _ in range(8 if line_search else 0):
            rn = _evaluate(st, u + t * du, c, op, xprev, op_prev, jac=False)[0]
            if merit < 1e4 or (np.all(np.isfinite(rn)) and np.max(np.abs(rn) / scale) < merit * (1 - 1e-4 * t)):
                break
            t /= 2
        else:
            if line_search:
                return None
        u = u + t * du
        if t == 1.0 and len(history) >= 2 and merit < 1e-2 * history[-2] \
                and merit**3 / history[-2] ** 2 <= PREDICTED_TOL:  # converging quadratically: probably there
            rl, _, nl, _, wl = _evaluate(st, u, c, op, xprev, op_prev, jac=False)
            if np.all(np.isfinite(rl)) and float(np.max(np.abs(rl) / scale)) <= 1.0:
                return u, it + 1, float(np.max(np.abs(rl))), nl, tip0, wl
        r, D, nodes, _, where = _evaluate(st, u, c, op, xprev, op_prev)
    return None


def _tolerances(st: _Setting, c: np.ndarray, op: np.ndarray) -> np.ndarray:
    """Per-residual tolerances: ``TOL_MU``, ``TOL_F``, and for each node and object ``TOL_F`` or
    ``k_c`` times the gap the object's numbers resolve (``8·eps·max|params|``, 1.8e-9 m for a
    disc of 1e6 m standing in for a plane), whichever is larger; ``TOL_F`` for friction rows."""
    kc = _kc(c)
    per_obj = []
    for where, mu in zip(param_slices(st.kinds), st.mu):
        per_obj.append(max(TOL_F, kc * (1e-13 + 8 * np.finfo(float).eps * float(np.max(np.abs(op[where]))))))
        if st.friction:
            per_obj.append(max(TOL_F, per_obj[-1] * mu))
    return np.concatenate([[TOL_MU, TOL_F, TOL_F], np.tile(per_obj, st.n_nodes)])


def _newton_step(derivatives, r: np.ndarray, hold: np.ndarray | None = None) -> np.ndarray | None:
    """``J⁻¹·(−r)`` from the contact function's derivatives (:func:`contact.functions.newton_step`:
    the rows of nodes on their ``λ`` branch give ``Δλ_j = −r_j`` directly; only the free end and
    the contact rows are assembled and solved); the rows ``hold`` keep their forces."""
    P, U, B, H, C0 = derivatives
    return cf.newton_step(r, P, U, B, H, C0, hold=hold)


def _held(st: _Setting, u: np.ndarray, r: np.ndarray, first: bool) -> np.ndarray | None:
    """The contact rows a Newton step leaves without force, of the segments that touch no object
    in ``u`` but are inside it: of each run of such neighbours, all but the deepest, and in the
    ``first`` step all of a run beside a touching segment (the prediction of a body that wraps the
    object: its touching segment corrects the shape first). Made active at once, such a run asks
    for forces of alternating sign that put every one of its points on the object (a tip swung
    into a wall, a body that wraps the object moved rigidly into it); the next iterations make
    contact where the corrected shape still enters the object. ``None`` where there is none to
    hold."""
    m, K = st.m, len(st.kinds)
    lam_n, phi_n = u[3::m].reshape(-1, K), r[3::m].reshape(-1, K)
    fresh = (lam_n <= 0) & (phi_n < 0)
    if not np.any(fresh):
        return None
    hold = fresh.copy()
    for k in range(K):
        for run in _runs(np.nonzero(fresh[:, k])[0]):
            beside = (run[0] > 0 and lam_n[run[0] - 1, k] > 0) or (run[-1] + 1 < len(lam_n) and lam_n[run[-1] + 1, k] > 0)
            if not (first and beside):
                hold[run[int(np.argmin(phi_n[run, k]))], k] = False
    return np.repeat(hold.ravel(), m) if np.any(hold) else None


def _slide(st: _Setting, u: np.ndarray, r: np.ndarray, where: np.ndarray) -> np.ndarray | None:
    """The prediction ``u`` with each force moved on to the neighbouring segment where its own
    segment's closest point is held at the end they share and the neighbour, free in ``u``, is
    inside the object there (a contact that slid past a node in the step); ``None`` if none did."""
    m, K = st.m, len(st.kinds)
    lam = u[3:].reshape(-1, K, m)
    phi_n = r[3::m].reshape(-1, K)
    out = None
    for j, k in zip(*np.nonzero(lam[:, :, 0] > 0)):
        tau = where[j, k, 0]
        nb = j + 1 if tau >= 1.0 else (j - 1 if tau <= 0.0 else None)
        if nb is None or not 0 <= nb < lam.shape[0] or lam[nb, k, 0] > 0 or phi_n[nb, k] >= 0:
            continue
        if out is None:
            out = u.copy()
        moved = out[3:].reshape(-1, K, m)
        moved[nb, k], moved[j, k] = moved[j, k].copy(), 0.0
    return out


def _active(st: _Setting, u: np.ndarray) -> frozenset[int]:
    return frozenset(np.nonzero(np.asarray(u[3::st.m]) > 0)[0].tolist())


def _one_change(new: frozenset[int], old: frozenset[int], n_objects: int) -> bool:
    """Whether the contact set changes by one segment at most: one contact made or released, or
    one moved to the neighbouring segment (a contact point sliding past a node)."""
    gained, lost = new - old, old - new
    if len(gained) + len(lost) <= 1:
        return True
    return len(gained) == len(lost) == 1 and abs(next(iter(gained)) - next(iter(lost))) == n_objects


def _zero_pressure_start(act: Actuator, cond: Condition, st: _Setting) -> np.ndarray:
    from ..solvers.continuation import apply_loads

    free = apply_loads(act, Condition(0.0, cond.load, cond.load_dir, None, cond.gravity_dir))
    fx, fy = cond.tip_force
    qx, qy = _q(act, cond)
    u = np.zeros(3 + st.n_nodes * len(st.kinds) * st.m)
    u[:3] = (free.u[0], fx + qx * act.l0, fy + qy * act.l0)
    return u


def _check_objects(objects: tuple[Object, ...]) -> None:
    if not objects:
        raise UsageError("no object given")
    for i, o in enumerate(objects):
        if o.overlaps_base():
            raise UsageError(f"object {i} ({o.describe()}) overlaps the actuator's base")


def check_mu(mu: float) -> None:
    """Raise :class:`UsageError` unless ``mu`` is a finite friction coefficient ≥ 0."""
    if not (isinstance(mu, (int, float)) and math.isfinite(mu) and mu >= 0):
        raise UsageError(f"the friction coefficient must be a finite number ≥ 0, got {mu!r}")


def _setting(objects: Sequence[Object], mu: float | Sequence[float], n_nodes: int) -> _Setting:
    """The path's setting; ``mu`` one coefficient for every object or one per object."""
    mus = tuple(float(m) for m in mu) if isinstance(mu, Sequence) else (float(mu),) * len(objects)
    if len(mus) != len(objects):
        raise UsageError(f"{len(mus)} friction coefficients for {len(objects)} objects")
    return _Setting(tuple(o.kind for o in objects), mus, n_nodes)


def start_point(act: Actuator, cond: Condition, objects: tuple[Object, ...], *, mu: float | Sequence[float] = 0.0,
                n_nodes: int = N_NODES) -> PathPoint:
    """The path's first state: the dead loads at zero pressure, touching no object (else
    :class:`UsageError`)."""
    _check_objects(objects)
    for m in (mu if isinstance(mu, (tuple, list)) else (mu,)):
        check_mu(m)
    st = _setting(objects, mu, n_nodes)
    op = _op(objects)
    u = _zero_pressure_start(act, cond, st)
    c0 = param_vector(act, cond, 0.0)
    xy0 = np.zeros((2, n_nodes))
    free = _free_newton(st, u, c0, op, xy0)
    if free is None:
        raise ConvergenceError("could not solve the loaded state at zero pressure")
    u = free
    _, _, nodes, gaps, _ = _evaluate(st, u, c0, op, xy0, op, jac=False)
    if np.any(gaps <= 0):
        j, k = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
        raise UsageError(f"object {k} ({objects[k].describe()}) overlaps the actuator at zero pressure "
                         f"(at {nodes[j + 1, 4] * 1e3:.4g} mm from the clamp)")
    return PathPoint(u, 0.0, op, nodes[1:, 1:3].T.copy())


def advance(act: Actuator, cond: Condition, objects: tuple[Object, ...], point: PathPoint, pressure: float,
            op_target: np.ndarray | None = None, *, mu: float | Sequence[float] = 0.0, n_nodes: int = N_NODES,
            max_step: float = LIMITS["contact"].max_step, max_move: float = MAX_MOVE,
            on_step: Callable[[PathPoint], bool] | None = None, snap: bool = True,
            min_move: float = 0.0, line_search: bool = True) -> PathPoint:
    """Follow the path from ``point`` to ``pressure`` [Pa] with the objects moved (linearly, along
    the way) to the parameters ``op_target`` (default: where they are), on the loading-path
    engine (:func:`usba_ctrl.solvers.path.march`, limits ``LIMITS["contact"]``).

    Steps are at most ``max_step`` Pa and ``max_move`` m of object travel, cut by 4 on a failure.
    A step may change the contact set by one segment at most (a contact made, released or moved to
    the neighbouring segment as it slides) and its solution must stay near the prediction. Where no step of the smallest size
    converges (a fold) the state snaps (:func:`_snap`, with ``snap``), and the point records the
    pressure in ``snaps``; the smallest step is a thousandth of the largest, or ``min_move`` m of
    travel if that is longer; ``line_search`` (at the smallest step only) may be turned off where
    a failure there is an answer. ``on_step`` sees every accepted state and may stop the path there by
    returning ``True``. Raises :class:`ConvergenceError` when there is nothing to snap to.
    """
    st = _setting(objects, mu, n_nodes)
    op0 = np.array(point.op, float)
    op1 = op0 if op_target is None else np.asarray(op_target, float)
    travel = float(np.max(np.abs(_anchor(st.kinds, op1) - _anchor(st.kinds, op0)))) if op_target is not None else 0.0
    span = max(abs(pressure - point.pressure) / max_step, travel / max_move)
    if span == 0.0:
        return point
    dt_max = 1.0 / span  # the largest step in the path parameter t ∈ [0, 1]
    dt_min = min(max(dt_max * LIMITS["contact"].min_step / max_step, min_move / travel if travel else 0.0), dt_max)
    limits = replace(LIMITS["contact"], max_step=dt_max, min_step=dt_min, floor=dt_min)

    def at(tt: float) -> tuple[float, np.ndarray]:
        return point.pressure + tt * (pressure - point.pressure), op0 + tt * (op1 - op0)

    def correct(cur: At, trail: list[At], t_next: float, small: bool) -> tuple[At | None, str]:
        p_next, op_next = at(t_next)
        prev = trail[-2] if len(trail) > 1 else None
        extrapolate = prev is not None and _active(st, prev.state.u) == _active(st, cur.state.u)
        guess = cur.state.u
        if prev is not None and extrapolate:  # through the states since the contact set last changed
            same = [a for a in trail[-3:] if _active(st, a.state.u) == _active(st, cur.state.u)]
            guess = np.array(extrapolate_path([(a.x, tuple(a.state.u)) for a in same], t_next))
        c = param_vector(act, cond, p_next)
        # a shorter step is cheaper than a line search: that is kept for the smallest steps
        sol = newton(st, guess, c, op_next, cur.state.xy, cur.state.op, line_search=small and line_search)
        if sol is None and extrapolate:
            sol = newton(st, cur.state.u, c, op_next, cur.state.xy, cur.state.op, line_search=small and line_search)
        if sol is not None and not small:
            if not _one_change(_active(st, sol[0]), _active(st, cur.state.u), len(st.kinds)):
                sol = None
            elif not _near(guess, sol):
                sol = None  # Newton went far from the prediction: perhaps another branch; refine
        return (None, "newton") if sol is None else (At(t_next, _point(sol, p_next, op_next, cur.state.snaps)), "")

    def failed(cur: At, trail, previous, t_next: float, why: str, small: bool) -> At | None:
        if not small:
            return None
        p_next, op_next = at(t_next)
        sol = _snap(act, cond, objects, st, cur.state, param_vector(act, cond, p_next), p_next, op_next) if snap else None
        if sol is None:
            raise ConvergenceError(f"the contact state is lost near {cur.state.pressure / 1e3:.5g} kPa "
                                   f"(no converged state a step further, and none to snap to)")
        return At(t_next, _point(sol, p_next, op_next, cur.state.snaps + (p_next,)))

    end, _ = march(At(0.0, point), 1.0, limits, correct, failed, position=at_x,
                   accept=None if on_step is None else (lambda a: on_step(a.state)))
    return end.state



def _point(sol, pressure: float, op: np.ndarray, snaps: tuple[float, ...]) -> PathPoint:
    return PathPoint(sol[0], pressure, op, sol[3][1:, 1:3].T.copy(), sol[1], sol[2], snaps, sol[5])


def _snap(act: Actuator, cond: Condition, objects: tuple[Object, ...], st: _Setting, cur: PathPoint,
          c: np.ndarray, pressure: float, op: np.ndarray):
    """Past a fold: the state the actuator jumps to, found from its free shape at the new load.

    First semismooth Newton from that shape (every contact released; the objects push the body
    out wherever it entered them). If that fails, the objects are moved clear of the free shape
    along their normals and brought back to their places quasi-statically at this pressure.
    The state's stability is not checked; ``None`` if neither converges.
    """
    free = _free_newton(st, cur.u, c, op, cur.xy)
    if free is None:
        return None
    sol = newton(st, free, c, op, cur.xy, cur.op)
    if sol is not None:
        return sol
    _, _, nodes, _, _ = _evaluate(st, free, c, op, cur.xy, op, jac=False)
    xy = nodes[1:, 1:3].T.copy()
    clear = op.copy()
    for _ in range(8):  # move each object off its deepest node until nothing is inside
        _, _, _, gaps, _ = _evaluate(st, free, c, clear, xy, clear, jac=False)
        if np.all(gaps > 0):
            break
        for k, (kind, where) in enumerate(zip(st.kinds, param_slices(st.kinds))):
            j = int(np.argmin(gaps[:, k]))
            if gaps[j, k] > 0:
                continue
            _, nx, ny = _CLASSES[kind].gap_normal(clear[where], float(xy[0, j]), float(xy[1, j]))
            d = -float(gaps[j, k]) * 1.05 + 1e-4
            clear[where.start] -= d * float(nx)
            clear[where.start + 1] -= d * float(ny)
    else:
        return None
    start = PathPoint(free, pressure, clear, xy)
    try:
        back = advance(act, cond, objects, start, pressure, op, mu=st.mu, n_nodes=st.n_nodes, snap=False)
    except ConvergenceError:
        return None
    _, _, nodes, _, where = _evaluate(st, back.u, c, op, cur.xy, cur.op, jac=False)
    return back.u, back.iterations, back.residual, nodes, float(nodes[-1, 0]), where


def _near(guess: np.ndarray, sol) -> bool:
    """Whether Newton's root stays near the prediction ``guess``: the tip angle within
    :data:`MAX_CORRECTION` and the base moment within 5 % (a guard against landing on another
    branch, which a semismooth Newton step can do)."""
    u, _, _, nodes, tip_guess, _ = sol
    return abs(float(nodes[-1, 0]) - tip_guess) <= MAX_CORRECTION and abs(u[0] - guess[0]) <= 0.05 * abs(guess[0]) + 1e-3


def solve_contact(
    pressure: float,
    objects: Sequence[Object],
    load: float = 0.0,
    load_dir: float = -math.pi / 2,
    gravity_dir: float | None = None,
    *,
    actuator: Actuator = DEFAULT_ACTUATOR,
    mu: float | Sequence[float] = 0.0,
    n_nodes: int = N_NODES,
) -> ContactEquilibrium:
    """The state the loading path reaches at ``pressure`` [Pa] among rigid ``objects`` (SI),
    with Coulomb friction of coefficient ``mu`` at every contact.

    The dead loads are applied at zero pressure (where no object may touch the actuator), then
    the pressure is raised in steps, each solved by semismooth Newton from the previous state.
    An object out of reach leaves the free state. Raises :class:`UsageError` for an object that
    overlaps the unpressurised actuator and :class:`ConvergenceError` if a step cannot be solved.
    """
    cond = Condition(pressure, load, load_dir, None, gravity_dir)
    return contact_path(actuator, cond, tuple(objects), n_nodes=n_nodes, mu=mu)[-1]


def contact_path(act: Actuator, cond: Condition, objects: tuple[Object, ...], *, n_nodes: int = N_NODES,
                 pressures: Sequence[float] | None = None, mu: float | Sequence[float] = 0.0) -> list[ContactEquilibrium]:
    """States along the loading path to ``cond.pressure`` (the last), or at each of ``pressures``
    (increasing, ending anywhere), each continued from the one before."""
    objects = tuple(objects)
    point = start_point(act, cond, objects, mu=mu, n_nodes=n_nodes)
    out: list[ContactEquilibrium] = []
    for target in (list(pressures) if pressures is not None else [cond.pressure]):
        point = advance(act, cond, objects, point, float(target), mu=mu, n_nodes=n_nodes)
        out.append(equilibrium(act, replace_pressure(cond, target), objects, point, mu=mu))
    return out


def replace_pressure(cond: Condition, pressure: float) -> Condition:
    return Condition(pressure, cond.load, cond.load_dir, cond.contact_dy, cond.gravity_dir)


def objects_at(objects: tuple[Object, ...], op: np.ndarray) -> tuple[Object, ...]:
    """The objects with the parameters ``op`` (as moved along a path)."""
    out = []
    for o, where in zip(objects, param_slices(tuple(o.kind for o in objects))):
        prm = op[where]
        out.append(replace(o, x=float(prm[0]), y=float(prm[1])) if isinstance(o, HalfPlane) else
                   Disc(*map(float, prm)))
    return tuple(out)


def equilibrium(act: Actuator, cond: Condition, objects: tuple[Object, ...], point: PathPoint, *,
                mu: float | Sequence[float] = 0.0) -> ContactEquilibrium:
    """The :class:`ContactEquilibrium` of a path point (objects where the point has them)."""
    from ..solvers.solve import shape_type

    objects = objects_at(objects, point.op)
    st = _setting(objects, mu, point.xy.shape[1])
    K, m, n_nodes = len(objects), st.m, st.n_nodes
    c = param_vector(act, cond)
    fn = numeric(cf.contact_function, st.kinds, st.friction, st.n_nodes)
    _, nodes, gaps, where, *_ = fn(point.u, c, point.op, point.xy, np.zeros(2 * K), np.array([*st.mu, _kc(c)]))
    where = np.asarray(where).reshape(n_nodes, K, 3)
    lam_all = np.asarray(point.u[3:]).reshape(n_nodes, K, m)
    lam = np.where(lam_all[:, :, 0] > 0, lam_all[:, :, 0], 0.0)
    lam_t = np.where(lam > 0, lam_all[:, :, 1], 0.0) if m == 2 else np.zeros_like(lam)
    theta, x, y, _, s, kappa = nodes.T
    contacts: list[Contact] = []
    for k in range(K):
        for run in _runs(np.nonzero(lam[:, k] > 0)[0]):
            contacts.append(_contact(objects[k], k, run, lam[:, k], lam_t[:, k], where[:, k], s, n_nodes))
    contacts.sort(key=lambda ct: ct.s)
    fx, fy = cond.tip_force
    qx, qy = _q(act, cond)
    ext = np.array([fx + qx * act.l0, fy + qy * act.l0]) + sum((np.array(ct.force) for ct in contacts), np.zeros(2))
    tip = [ct for ct in contacts if ct.kind == "tip"]
    loaded = cond.load != 0 or (qx, qy) != (0.0, 0.0) or bool(contacts)
    return ContactEquilibrium(
        condition=cond, objects=objects, tip_x=float(x[-1]), tip_y=float(y[-1]), tip_angle=float(theta[-1]),
        length=float(s[-1]), shape_type=shape_type(kappa, loaded), s_ref=np.linspace(0.0, act.l0, n_nodes + 1),
        s=s, x=x, y=y, theta=theta, lam=lam, gaps=gaps, contacts=tuple(contacts), base_moment=-float(point.u[0]),
        base_force=(-float(ext[0]), -float(ext[1])), unknowns=np.array(point.u), iterations=point.iterations,
        residual=point.residual, force=tip[0].normal_force if tip else None,
        contact_angle=float(theta[-1]) if tip else None, lam_t=lam_t, mu=max(st.mu), where=where,
        notes=tuple(f"snapped to another state past a fold at {p / 1e3:.6g} kPa (its stability is not checked)"
                    for p in point.snaps))


def _runs(active: np.ndarray) -> list[list[int]]:
    runs: list[list[int]] = []
    for j in active:
        if runs and j == runs[-1][-1] + 1:
            runs[-1].append(int(j))
        else:
            runs.append([int(j)])
    return runs


def _contact(obj: Object, k: int, run: list[int], lam: np.ndarray, lam_t: np.ndarray, where: np.ndarray,
             s: np.ndarray, n_nodes: int) -> Contact:
    """The contact of a run of segments touching ``obj``: each segment's force acts where it comes
    closest to the object (``where``: ``[τ*, x*, y*]`` per segment; ``s`` the nodes' arc lengths)."""
    tau, xs, ys = where[run, 0], where[run, 1], where[run, 2]
    ss = s[np.array(run)] + tau * (s[np.array(run) + 1] - s[np.array(run)])  # segment j runs from node j to j + 1
    fvec = np.zeros(2)
    for j, x, y in zip(run, xs, ys):
        _, nx, ny = _normal(obj, x, y)
        fvec += lam[j] * np.array([nx, ny]) + lam_t[j] * np.array([-ny, nx])
    total = float(np.sum(lam[run]))
    w = lam[run] / total
    if len(run) >= 3:
        kind, s0, s1 = "arc", float(ss[0]), float(ss[-1])
    else:
        kind = "tip" if run[-1] == n_nodes - 1 and tau[-1] >= 1.0 - 1e-9 else "body"
        s0, s1 = float(np.dot(w, ss)), None
    return Contact(kind, k, s0, float(np.dot(w, xs)), float(np.dot(w, ys)), total,
                   float(np.sum(lam_t[run])), (float(fvec[0]), float(fvec[1])), s1, tuple(run))


def _normal(obj: Object, x: float, y: float) -> tuple[float, float, float]:
    g, nx, ny = type(obj).gap_normal(obj.params(), x, y)
    return float(g), float(nx), float(ny)


def dense_points(eq: ContactEquilibrium, act: Actuator = DEFAULT_ACTUATOR, sub: int = 9) -> np.ndarray:
    """The rod under ``eq``'s contact forces at ``sub`` finer RK4 steps per segment: ``[θ, x, y, μ, s]`` rows."""
    kinds = tuple(o.kind for o in eq.objects)
    n_nodes = eq.gaps.shape[0]
    friction = eq.mu > 0
    fn = numeric(cf.dense_function, kinds, friction, n_nodes, sub)
    op = _op(eq.objects)
    return fn(eq.unknowns, param_vector(act, eq.condition), op, np.zeros((2, n_nodes)),
              np.zeros(2 * len(kinds)), np.zeros(len(kinds) + 1))


def _free_newton(st: _Setting, u: np.ndarray, c: np.ndarray, op: np.ndarray, xy: np.ndarray) -> np.ndarray | None:
    """Newton on ``μ(l0) = 0, n(l0) = F_tip`` with every contact force held at zero."""
    u = np.array(u, dtype=float)
    u[3:] = 0.0
    for _ in range(LIMITS["contact"].max_newton):
        r, J, _, _, _ = _evaluate(st, u, c, op, xy, op, core=True)
        r = r[:3]
        if abs(r[0]) <= TOL_MU and np.all(np.abs(r[1:]) <= TOL_F):
            return u
        u[:3] += np.linalg.solve(J, -r)
    return None


def contact_onset(act: Actuator, cond: Condition, p_max: float | None = None, objects: Sequence[Object] = (),
                  *, n_nodes: int = N_NODES, tol: float = 1e-6) -> float | None:
    """The pressure [Pa] at which the free actuator first touches, on the way to ``p_max`` (the
    actuator's by default), or ``None`` if it does not.

    Without ``objects``: the tip on the plane ``y = cond.contact_dy``, located exactly on the
    inverse model's branch (:attr:`usba_ctrl.solvers.branch.Branch.onset`). With ``objects``:
    the first of them that any point of the body touches; the free state's smallest node gap is
    followed in steps and its first zero located by bisection to ``tol`` Pa.
    """
    p_top = check_p_max(act, p_max)
    if not objects:
        if cond.contact_dy is None:
            raise UsageError("a contact onset needs a contact plane or objects")
        return branch(act, replace_pressure(cond, 0.0), p_top).onset
    objects = tuple(objects)
    st = _setting(objects, 0.0, n_nodes)
    op = _op(objects)
    xy = np.zeros((2, n_nodes))
    u = _zero_pressure_start(act, cond, st)

    def gap(p: float, start: np.ndarray) -> tuple[float, np.ndarray]:
        c = param_vector(act, cond, p)
        sol = _free_newton(st, start, c, op, xy)
        if sol is None:
            raise ConvergenceError(f"the free state is lost near {p / 1e3:.5g} kPa")
        return float(np.min(_evaluate(st, sol, c, op, xy, op, jac=False)[3])), sol

    g0, u = gap(0.0, u)
    if g0 <= 0:
        raise UsageError("an object overlaps the actuator at zero pressure")
    p, step = 0.0, 250.0
    while p < p_top:
        p_next = min(p + step, p_top)
        g1, u1 = gap(p_next, u)
        if g1 <= 0:
            lo, hi, ulo = p, p_next, u
            while hi - lo > tol:
                mid = 0.5 * (lo + hi)
                gm, um = gap(mid, ulo)
                if gm > 0:
                    lo, ulo = mid, um
                else:
                    hi = mid
            return 0.5 * (lo + hi)
        p, u = p_next, u1
    return None
