"""Frictionless contact of one actuator with rigid objects anywhere along its body (docs/grasping.md).

Formulation. The rod ODE of docs/model.md, with the distal resultant ``n`` carried as a state
(it is no longer known in closed form: contact forces act where the rod happens to be). The
reference length is cut into :data:`N_NODES` equal RK4 steps; every node ``j = 1..N`` (the tip
is node ``N``) is a candidate contact point with every object ``k``, with a force
``λ_jk·ν_k(x_j)`` along the object's normal at the node. Integrating from the clamp with the
unknown base moment ``μ0`` and base resultant ``n0``, ``n`` drops by each node's force; the
residuals are the tip's free-end conditions ``μ(l0) = 0``, ``n(l0) = F_tip`` and, at every
node and object, the complementarity function

    φ_jk = min(λ_jk, k_c·g_jk(x_j)) = 0        (λ ≥ 0, g ≥ 0, λ·g = 0)

with ``k_c = 3EI/l0³`` a stiffness that only scales the two arguments. The square, piecewise
smooth system is solved by semismooth Newton (the primal–dual active-set method) with exact
CasADi Jacobians, warm-started along the loading path (the dead loads at zero pressure, then the
pressure raised in steps). With only the tip in contact, the equations are those of the rod's
tip-contact state step for step (``n`` is then constant between clamp and tip).

Accuracy. Contact is enforced at the nodes: between two nodes, the rod can enter a disc by at
most about ``h²/8·(κ + 1/r)`` (``h = l0/N``), 4e-5 m for a 75 mm disc at ``N = 120``; a point
contact between nodes is carried by the one or two nodes beside it.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Sequence

import casadi as ca
import numpy as np

from ..errors import ConvergenceError, UsageError
from ..model.actuator import DEFAULT_ACTUATOR, Actuator
from ..model.equilibrium import Condition, state_summary
from ..model.rod import N_PARAMS, param_vector, rod_terms
from .objects import N_PARAMS as OBJ_PARAMS, Disc, HalfPlane, Object

N_NODES = 120
MAX_NEWTON = 20
TOL_MU = 1e-13  # N·m, tip moment
TOL_F = 1e-12  # N, tip force balance and complementarity
MAX_STEP = 1000.0  # Pa
MIN_STEP = 1.0  # Pa
MAX_CORRECTION = 0.05  # rad: a step whose solution turns the tip this far from the prediction is refined
_CLASSES = {"disc": Disc, "plane": HalfPlane}


def _rhs(S, st, n, k):
    """The rod ODE with the distal resultant ``n(S) = n_j − q·(S − S_j)`` passed as ``n``."""
    fp, mp, ei, ea = k[0], k[1], k[2], k[3]
    th, mu = st[0], st[3]
    cth, sth = ca.cos(th), ca.sin(th)
    stretch = 1 + (fp + n[0] * cth + n[1] * sth) / ea
    return ca.vertcat(stretch * (mp + mu) / ei, stretch * cth, stretch * sth,
                      -stretch * (cth * n[1] - sth * n[0]), stretch)


@functools.lru_cache(maxsize=None)
def _segment(sub: int) -> ca.Function:
    """``(S, h, st, n, q, k) → [st at the sub-steps]``: ``sub`` RK4 steps over one segment."""
    S, h, st, n, q, k = (ca.SX.sym(a, m) for a, m in (("S", 1), ("h", 1), ("st", 5), ("n", 2), ("q", 2), ("k", 4)))
    hh = h / sub
    out = []
    x = st
    for i in range(sub):
        s0 = i * hh

        def nn(t):
            return n - q * t

        k1 = _rhs(S + s0, x, nn(s0), k)
        k2 = _rhs(S + s0 + hh / 2, x + hh / 2 * k1, nn(s0 + hh / 2), k)
        k3 = _rhs(S + s0 + hh / 2, x + hh / 2 * k2, nn(s0 + hh / 2), k)
        k4 = _rhs(S + s0 + hh, x + hh * k3, nn(s0 + hh), k)
        x = x + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x)
    return ca.Function("contact_segment", [S, h, st, n, q, k], [ca.horzcat(*out)])


def _integrate(u, c, op, kinds: tuple[str, ...], n_nodes: int, sub: int = 1):
    terms, p = rod_terms(c)
    fp = terms.pressure * p["a_in"]
    mp = fp * p["e0"]
    ei, ea, l0 = terms.ei, p["ea"], p["l0"]
    q = ca.vertcat(*terms.q)
    k = ca.vertcat(fp, mp, ei, ea)
    h = l0 / n_nodes
    kc = 3 * p["ei"] / l0**3
    K = len(kinds)
    offs = np.cumsum([0] + [OBJ_PARAMS[t] for t in kinds])
    mu0, n = u[0], ca.vertcat(u[1], u[2])
    st = ca.vertcat(terms.base_angle(mp + mu0), 0, 0, mu0, 0)
    seg = _segment(sub)
    nodes, dense, gaps, phis, forces = [st], [st], [], [], []
    for j in range(n_nodes):
        pts = seg(j * h, h, st, n, q, k)
        st = pts[:, -1]
        dense.append(pts)
        n = n - q * h
        nodes.append(st)
        f = ca.vertcat(0, 0)
        for kk, kind in enumerate(kinds):
            lam = u[3 + j * K + kk]
            g, nx, ny = _CLASSES[kind].gap_normal(op[int(offs[kk]):int(offs[kk + 1])], st[1], st[2])
            gaps.append(g)
            phis.append(ca.fmin(lam, kc * g))
            f = f + lam * ca.vertcat(nx, ny)
            forces.append(ca.vertcat(lam * nx, lam * ny))
        n = n - f
    r = ca.vertcat(st[3], n[0] - p["fx"], n[1] - p["fy"], *phis)
    return r, nodes, dense, gaps, forces, mp, ei


@functools.lru_cache(maxsize=None)
def contact_function(kinds: tuple[str, ...], n_nodes: int = N_NODES) -> ca.Function:
    """``(u, c, op) → (r, J, nodes, gaps)`` for objects of ``kinds`` (parameters ``op``).

    ``u = [μ0, n0x, n0y, λ_11..λ_1K, ..., λ_N1..λ_NK]``; ``nodes`` is ``(N+1) × [θ, x, y, μ, s, κ]``,
    ``gaps`` is ``N × K``.
    """
    K = len(kinds)
    u = ca.SX.sym("u", 3 + n_nodes * K)
    c = ca.SX.sym("c", N_PARAMS)
    op = ca.SX.sym("op", int(sum(OBJ_PARAMS[t] for t in kinds)))
    r, nodes, _, gaps, _, mp, ei = _integrate(u, c, op, kinds, n_nodes)
    nd = ca.horzcat(*nodes).T
    nd = ca.horzcat(nd, (mp + nd[:, 3]) / ei)
    gm = ca.reshape(ca.vertcat(*gaps), K, n_nodes).T
    return ca.Function("contact", [u, c, op], [r, ca.jacobian(r, u), nd, gm], ["u", "c", "op"], ["r", "J", "nodes", "gaps"])


@functools.lru_cache(maxsize=None)
def residual_function(kinds: tuple[str, ...], n_nodes: int = N_NODES) -> ca.Function:
    """``(u, c, op) → r`` alone (the line search's merit)."""
    K = len(kinds)
    u = ca.SX.sym("u", 3 + n_nodes * K)
    c = ca.SX.sym("c", N_PARAMS)
    op = ca.SX.sym("op", int(sum(OBJ_PARAMS[t] for t in kinds)))
    r = _integrate(u, c, op, kinds, n_nodes)[0]
    return ca.Function("contact_residual", [u, c, op], [r])


@functools.lru_cache(maxsize=None)
def dense_function(kinds: tuple[str, ...], n_nodes: int = N_NODES, sub: int = 9) -> ca.Function:
    """``(u, c, op) → points``: the rod under the solved forces at ``sub`` RK4 steps per segment.

    The points (``N·sub + 1`` rows of ``[θ, x, y, μ, s]``) are integrated independently of the
    nodes, at the finer step, so a check on them sees the rod between the contact nodes.
    """
    K = len(kinds)
    u = ca.SX.sym("u", 3 + n_nodes * K)
    c = ca.SX.sym("c", N_PARAMS)
    op = ca.SX.sym("op", int(sum(OBJ_PARAMS[t] for t in kinds)))
    _, _, dense, _, _, _, _ = _integrate(u, c, op, kinds, n_nodes, sub)
    return ca.Function("contact_dense", [u, c, op], [ca.horzcat(*dense).T])


@dataclass(frozen=True)
class Contact:
    """One contact: at the tip, at a body point, or along an arc (``s_end`` set), SI.

    ``s`` is the deformed arc length from the clamp (``s_end`` the far end of an arc); ``force``
    is the total force the object exerts on the actuator there, ``normal_force`` its magnitude
    along the object's normal, ``tangential_force`` the rest (zero without friction).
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

    ``lam`` (``N × K``) are the node forces along each object's normal, ``gaps`` the nodes' gaps;
    ``force``/``contact_angle`` are the tip's normal force and angle when the tip touches.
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

    def summary(self) -> dict[str, object]:
        """The ``solve --json`` keys plus ``contacts``."""
        out: dict[str, object] = dict(state_summary(self))
        out["contacts"] = [ct.as_dict() for ct in self.contacts]
        return out


def _op(objects: Sequence[Object]) -> np.ndarray:
    return np.array([v for o in objects for v in o.params()], dtype=float)


def _q(act: Actuator, cond: Condition) -> tuple[float, float]:
    w = act.effects.get("self_weight", {}).get("w", 0.0) if cond.gravity_dir is not None else 0.0
    return (w * math.cos(cond.gravity_dir), w * math.sin(cond.gravity_dir)) if w else (0.0, 0.0)


def newton(kinds: tuple[str, ...], n_nodes: int, u0: np.ndarray, c: np.ndarray,
           op: np.ndarray) -> tuple[np.ndarray, int, float] | None:
    """Semismooth Newton: full steps first (an active-set change may raise ``|r|`` on the way),
    then, if that fails, with a backtracking line search on ``max |r|``; ``None`` if both fail."""
    return _newton(kinds, n_nodes, u0, c, op, False) or _newton(kinds, n_nodes, u0, c, op, True)


def _newton(kinds: tuple[str, ...], n_nodes: int, u0: np.ndarray, c: np.ndarray,
            op: np.ndarray, line_search: bool) -> tuple[np.ndarray, int, float] | None:
    fn = contact_function(kinds, n_nodes)
    res = residual_function(kinds, n_nodes)
    u = np.array(u0, dtype=float)
    scale = _tolerances(kinds, n_nodes, c, op)
    r, J, _, _ = fn(u, c, op)
    r = np.asarray(r).ravel()
    history: list[float] = []
    for it in range(MAX_NEWTON):
        if not np.all(np.isfinite(r)):
            return None
        merit = float(np.max(np.abs(r) / scale))
        if merit <= 1.0:
            return u, it, float(np.max(np.abs(r)))
        history.append(merit)
        if it >= 6 and merit > 1e-2 * history[-5]:
            return None  # not converging: let the caller shorten the step
        du = _newton_step(np.asarray(J), r)
        if du is None:
            return None
        t = 1.0
        for _ in range(8 if line_search else 0):
            rn = np.asarray(res(u + t * du, c, op)).ravel()
            if merit < 1e4 or (np.all(np.isfinite(rn)) and np.max(np.abs(rn) / scale) < merit * (1 - 1e-4 * t)):
                break
            t /= 2
        else:
            if line_search:
                return None
        u = u + t * du
        r, J, _, _ = fn(u, c, op)
        r = np.asarray(r).ravel()
    return None


def _tolerances(kinds: tuple[str, ...], n_nodes: int, c: np.ndarray, op: np.ndarray) -> np.ndarray:
    """Per-residual tolerances: ``TOL_MU``, ``TOL_F``, and for each node and object ``TOL_F`` or
    ``k_c`` times the gap the object's numbers resolve (``8·eps·max|params|``, 1.8e-9 m for a
    disc of 1e6 m standing in for a plane), whichever is larger."""
    kc = 3 * c[3] / c[0] ** 3
    offs = np.cumsum([0] + [OBJ_PARAMS[t] for t in kinds])
    per_obj = [max(TOL_F, kc * (1e-13 + 8 * np.finfo(float).eps * float(np.max(np.abs(op[offs[k]:offs[k + 1]])))))
               for k in range(len(kinds))]
    return np.concatenate([[TOL_MU, TOL_F, TOL_F], np.tile(per_obj, n_nodes)])


def _newton_step(J: np.ndarray, r: np.ndarray) -> np.ndarray | None:
    """``J⁻¹·(−r)`` using the rows of nodes on their ``λ`` branch (``J`` row = unit vector).

    Those rows give ``Δλ_j = −r_j`` directly; only the core and the contact rows are solved.
    """
    n = r.size
    if not np.all(np.isfinite(J)):
        return None
    eye_rows = np.zeros(n, dtype=bool)
    idx = np.arange(3, n)
    eye_rows[3:] = (J[idx, idx] == 1.0) & (np.count_nonzero(J[3:], axis=1) == 1)
    du = np.zeros(n)
    du[eye_rows] = -r[eye_rows]
    keep = ~eye_rows
    rhs = -r[keep] - J[np.ix_(keep, eye_rows)] @ du[eye_rows]
    try:
        du[keep] = np.linalg.solve(J[np.ix_(keep, keep)], rhs)
    except np.linalg.LinAlgError:
        return None
    return du


def _active(u: np.ndarray) -> frozenset[int]:
    return frozenset(np.nonzero(np.asarray(u[3:]) > 0)[0].tolist())


def _zero_pressure_start(act: Actuator, cond: Condition, K: int, n_nodes: int) -> np.ndarray:
    from ..solvers.continuation import apply_loads

    free = apply_loads(act, Condition(0.0, cond.load, cond.load_dir, None, cond.gravity_dir))
    fx, fy = cond.tip_force
    qx, qy = _q(act, cond)
    u = np.zeros(3 + n_nodes * K)
    u[:3] = (free.u[0], fx + qx * act.l0, fy + qy * act.l0)
    return u


def solve_contact(
    pressure: float,
    objects: Sequence[Object],
    load: float = 0.0,
    load_dir: float = -math.pi / 2,
    gravity_dir: float | None = None,
    *,
    actuator: Actuator = DEFAULT_ACTUATOR,
    n_nodes: int = N_NODES,
) -> ContactEquilibrium:
    """The state the loading path reaches at ``pressure`` [Pa] among rigid ``objects`` (SI).

    The dead loads are applied at zero pressure (where no object may touch the actuator), then
    the pressure is raised in steps, each solved by semismooth Newton from the previous state.
    An object out of reach leaves the free state. Raises :class:`UsageError` for an object that
    overlaps the unpressurised actuator and :class:`ConvergenceError` if a step cannot be solved.
    """
    cond = Condition(pressure, load, load_dir, None, gravity_dir)
    return contact_path(actuator, cond, tuple(objects), n_nodes=n_nodes)[-1]


def contact_path(act: Actuator, cond: Condition, objects: tuple[Object, ...], *, n_nodes: int = N_NODES,
                 pressures: Sequence[float] | None = None) -> list[ContactEquilibrium]:
    """States along the loading path to ``cond.pressure`` (the last), or at each of ``pressures``
    (increasing, ending anywhere), each continued from the one before."""
    if not objects:
        raise UsageError("no object given")
    for i, o in enumerate(objects):
        if o.overlaps_base():
            raise UsageError(f"object {i} ({o.describe()}) overlaps the actuator's base")
    kinds = tuple(o.kind for o in objects)
    fn = contact_function(kinds, n_nodes)
    op = _op(objects)
    K = len(objects)
    u = _zero_pressure_start(act, cond, K, n_nodes)
    c0 = param_vector(act, cond, 0.0)
    _, _, nodes, gaps = fn(u, c0, op)
    gaps = np.asarray(gaps)
    if np.any(gaps <= 0):
        j, k = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
        raise UsageError(f"object {k} ({objects[k].describe()}) overlaps the actuator at zero pressure "
                         f"(at {np.asarray(nodes)[j + 1, 4] * 1e3:.4g} mm from the clamp)")
    targets = list(pressures) if pressures is not None else [cond.pressure]
    out: list[ContactEquilibrium] = []
    p, prev_u, prev_p, its, res = 0.0, None, None, 0, 0.0
    step = MAX_STEP
    for target in targets:
        while p != target:
            direction = 1.0 if target > p else -1.0
            p_next = target if abs(target - p) <= step else p + direction * step
            guess = u if prev_u is None or _active(prev_u) != _active(u) else \
                u + (u - prev_u) * (p_next - p) / (p - prev_p)
            c = param_vector(act, cond, p_next)
            sol = newton(kinds, n_nodes, guess, c, op)
            if sol is None and guess is not u:
                sol = newton(kinds, n_nodes, u, c, op)
            if sol is not None and step > MIN_STEP:
                # one change of the contact set per step: contacts are followed node by node
                if len(_active(sol[0]) ^ _active(u)) > 1:
                    sol = None
            if sol is not None and step > MIN_STEP and not _near(fn, guess, sol[0], c, op):
                sol = None  # Newton went far from the prediction: perhaps another branch; refine
            if sol is None:
                if step <= MIN_STEP:
                    raise ConvergenceError(f"the contact state is lost near {p / 1e3:.5g} kPa (no converged state "
                                           f"{step:g} Pa further)")
                step = max(step / 4, MIN_STEP)
                continue
            prev_u, prev_p, u, p = u, p, sol[0], p_next
            its, res = sol[1], sol[2]
            if sol[1] <= 4:
                step = min(2 * step, MAX_STEP)
        out.append(_result(act, replace_pressure(cond, target), objects, fn, u, c=param_vector(act, cond, target),
                           op=op, iterations=its, residual=res))
    return out


def _near(fn: ca.Function, guess: np.ndarray, u: np.ndarray, c: np.ndarray, op: np.ndarray) -> bool:
    """Whether the solution ``u`` stays near the prediction ``guess``: the tip angle within
    :data:`MAX_CORRECTION` and the base moment within 5 % (a guard against landing on another
    branch, which a semismooth Newton step can do)."""
    th_g = float(np.asarray(fn(guess, c, op)[2])[-1, 0])
    th_u = float(np.asarray(fn(u, c, op)[2])[-1, 0])
    return abs(th_u - th_g) <= MAX_CORRECTION and abs(u[0] - guess[0]) <= 0.05 * abs(guess[0]) + 1e-3


def replace_pressure(cond: Condition, pressure: float) -> Condition:
    return Condition(pressure, cond.load, cond.load_dir, cond.contact_dy, cond.gravity_dir)


def _result(act, cond, objects, fn, u, c, op, iterations, residual) -> ContactEquilibrium:
    from ..solvers.solve import shape_type

    K = len(objects)
    r, _, nodes, gaps = fn(u, c, op)
    nodes, gaps = np.asarray(nodes), np.asarray(gaps)
    n_nodes = gaps.shape[0]
    lam = np.asarray(u[3:]).reshape(n_nodes, K)
    lam = np.where(lam > 0, lam, 0.0)
    theta, x, y, mu, s, kappa = nodes.T
    contacts: list[Contact] = []
    for k in range(K):
        active = np.nonzero(lam[:, k] > 0)[0]
        runs: list[list[int]] = []
        for j in active:
            if runs and j == runs[-1][-1] + 1:
                runs[-1].append(int(j))
            else:
                runs.append([int(j)])
        for run in runs:
            idx = np.array(run) + 1  # node rows (row 0 is the clamp)
            fvec = np.zeros(2)
            for j in run:
                _, nx, ny = _normal(objects[k], x[j + 1], y[j + 1])
                fvec += lam[j, k] * np.array([nx, ny])
            total = float(np.sum(lam[run, k]))
            w = lam[run, k] / total
            if len(run) >= 3:
                kind, s0, s1 = "arc", float(s[idx[0]]), float(s[idx[-1]])
            else:
                kind = "tip" if run[-1] == n_nodes - 1 else "body"
                s0, s1 = float(np.dot(w, s[idx])), None
            contacts.append(Contact(kind, k, s0, float(np.dot(w, x[idx])), float(np.dot(w, y[idx])),
                                    total, 0.0, (float(fvec[0]), float(fvec[1])), s1, tuple(run)))
    contacts.sort(key=lambda ct: ct.s)
    fx, fy = cond.tip_force
    qx, qy = _q(act, cond)
    ext = np.array([fx + qx * act.l0, fy + qy * act.l0]) + sum((np.array(ct.force) for ct in contacts), np.zeros(2))
    tip = [ct for ct in contacts if ct.kind == "tip"]
    loaded = cond.load != 0 or (qx, qy) != (0.0, 0.0) or bool(contacts)
    return ContactEquilibrium(
        condition=cond, objects=tuple(objects), tip_x=float(x[-1]), tip_y=float(y[-1]), tip_angle=float(theta[-1]),
        length=float(s[-1]), shape_type=shape_type(kappa, loaded), s_ref=np.linspace(0.0, act.l0, n_nodes + 1),
        s=s, x=x, y=y, theta=theta, lam=lam, gaps=gaps, contacts=tuple(contacts), base_moment=-float(u[0]),
        base_force=(-float(ext[0]), -float(ext[1])), unknowns=np.array(u), iterations=iterations,
        residual=residual, force=tip[0].normal_force if tip else None,
        contact_angle=float(theta[-1]) if tip else None)


def _normal(obj: Object, x: float, y: float) -> tuple[float, float, float]:
    g, nx, ny = type(obj).gap_normal(obj.params(), x, y)
    return float(g), float(nx), float(ny)


def dense_points(eq: ContactEquilibrium, act: Actuator = DEFAULT_ACTUATOR, sub: int = 9) -> np.ndarray:
    """The rod under ``eq``'s contact forces at ``sub`` finer RK4 steps per segment: ``[θ, x, y, μ, s]`` rows."""
    kinds = tuple(o.kind for o in eq.objects)
    fn = dense_function(kinds, eq.gaps.shape[0], sub)
    return np.asarray(fn(eq.unknowns, param_vector(act, eq.condition), _op(eq.objects)))


def _free_newton(fn: ca.Function, u: np.ndarray, c: np.ndarray, op: np.ndarray) -> np.ndarray | None:
    """Newton on ``μ(l0) = 0, n(l0) = F_tip`` with every contact force held at zero."""
    u = np.array(u, dtype=float)
    u[3:] = 0.0
    for _ in range(MAX_NEWTON):
        r, J, _, _ = fn(u, c, op)
        r, J = np.asarray(r).ravel()[:3], np.asarray(J)[:3, :3]
        if abs(r[0]) <= TOL_MU and np.all(np.abs(r[1:]) <= TOL_F):
            return u
        u[:3] += np.linalg.solve(J, -r)
    return None


def contact_onset(act: Actuator, cond: Condition, objects: Sequence[Object], p_max: float,
                  *, n_nodes: int = N_NODES, tol: float = 1e-6) -> float | None:
    """The pressure [Pa] at which the free actuator first touches one of ``objects`` on the way
    to ``p_max``, or ``None`` if it does not: the free state's smallest node gap is followed in
    steps and its first zero located by bisection to ``tol`` Pa."""
    objects = tuple(objects)
    kinds = tuple(o.kind for o in objects)
    fn = contact_function(kinds, n_nodes)
    op = _op(objects)
    u = _zero_pressure_start(act, cond, len(objects), n_nodes)

    def gap(p: float, start: np.ndarray) -> tuple[float, np.ndarray]:
        sol = _free_newton(fn, start, param_vector(act, cond, p), op)
        if sol is None:
            raise ConvergenceError(f"the free state is lost near {p / 1e3:.5g} kPa")
        return float(np.min(np.asarray(fn(sol, param_vector(act, cond, p), op)[3]))), sol

    g0, u = gap(0.0, u)
    if g0 <= 0:
        raise UsageError("an object overlaps the actuator at zero pressure")
    p, step = 0.0, 250.0
    while p < p_max:
        p_next = min(p + step, p_max)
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
