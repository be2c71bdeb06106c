"""The CasADi functions of body contact (docs/grasping.md): one node's step, folded along the rod.

Between two contact nodes the distal resultant ``n`` only changes by the distributed load, so a
segment is the rod's own RK4 step (:func:`usba_ctrl.model.rod._rk4_step`, taper and effects
included) with its tip force set to give that ``n``. At the end of the segment the node's contact
forces are subtracted from ``n``. One node is an SX function; the rod is a ``mapaccum`` of it in
MX, so the generated C is a loop over one node, compiles in about a second and is called through
:func:`usba_ctrl.compiled.numeric`.

Unknowns ``u = [μ0, n0x, n0y, λ...]``: per node ``j`` and object ``k`` the normal force ``λn_jk``
and, with friction, the tangential force ``λt_jk`` (along ``τ = (−νy, νx)``), node after node.
Residuals: the free end ``μ(l0) = 0``, ``n(l0) = F_tip``, then per node and object

* ``φn = min(λn, k_c·g)`` (no penetration, push only, force only where touching), with ``g``
  raised by ``|∂g/∂τ|`` where the segment's closest point is held at an end beyond which the gap
  still falls (that point is its neighbour's: :func:`_closest`);
* with friction, ``φt = λt − clamp(λt − k_t·Δt, −b, b)`` with ``b = μ·max(λn − k_c·g, 0)``
  (``μ·λn`` at a contact, 0 off it), ``Δt`` the node's slip along
  ``τ`` relative to the object since the previous state of the path: zero while sticking, and on
  the cone's edge against the slip while sliding (Alart–Curnier).
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from ..model.rod import K_SIZE, N_PARAMS, _rk4_step, _step_terms
from .objects import KINDS, param_slices
from .objects import N_PARAMS as OBJ_PARAMS

N_NODES = 120


def n_params(kinds: tuple[str, ...]) -> int:
    """Length of the objects' parameter vector ``op`` for objects of ``kinds``."""
    return int(sum(OBJ_PARAMS[t] for t in kinds))


def per_node(friction: bool) -> int:
    """Unknowns per node and object: ``λn`` (and ``λt`` with friction)."""
    return 2 if friction else 1


SEARCH_ITERATIONS = 3  # projected Newton steps locating the closest point of a segment to an object


@functools.cache
def _closest(kind: str) -> ca.Function:
    """``(p0, t0, p1, t1, L, prm, lo, last) → (τ*, g*, x*, y*, claim)``: the point of a segment closest to an object.

    The segment is the cubic Hermite curve through the node positions ``p0, p1`` with the unit
    tangents ``t0, t1`` and length ``L`` (fourth-order accurate for the RK4 rod); ``τ* ∈ [0, 1]``
    minimises the object's gap along it (for a plane exactly, the gap being a cubic in ``τ``; for a
    disc by projected Newton, the curvature clipped positive, from the best of five points along
    it), ``g*`` is the gap there and ``(x*, y*)`` the point. The search is over
    ``[lo, 1]``: the first segment's starts at its end node (the clamp's own point, on the palm,
    is held by the clamp). ``claim`` is the gap the complementarity uses: ``g*`` raised by the
    slope where ``τ*`` is held at an end with the gap still falling beyond it (not the tip's end:
    ``last`` marks the tip's segment), so that a point at a shared node has one owner.
    """
    p0, t0, p1, t1 = ca.SX.sym("p0", 2), ca.SX.sym("t0", 2), ca.SX.sym("p1", 2), ca.SX.sym("t1", 2)
    L, prm, tau, lo = ca.SX.sym("L"), ca.SX.sym("prm", OBJ_PARAMS[kind]), ca.SX.sym("tau"), ca.SX.sym("lo")
    last = ca.SX.sym("last")

    def point(t):
        t2, t3 = t * t, t * t * t
        return ((2 * t3 - 3 * t2 + 1) * p0 + (t3 - 2 * t2 + t) * L * t0
                + (-2 * t3 + 3 * t2) * p1 + (t3 - t2) * L * t1)

    p = point(tau)
    g = KINDS[kind].gap_normal(prm, p[0], p[1])[0]
    g1 = ca.jacobian(g, tau)
    g2 = ca.jacobian(g1, tau)
    step = ca.Function("gap_step", [tau, p0, t0, p1, t1, L, prm], [g1, g2])
    gap = ca.Function("gap", [tau, p0, t0, p1, t1, L, prm], [g])
    if kind == "plane":  # the gap is a cubic in τ: its least value on [lo, 1] is at an end or a root of g'
        nv = prm[2:4]
        a = ca.dot(nv, 2 * p0 + L * t0 - 2 * p1 + L * t1)
        b = ca.dot(nv, -3 * p0 - 2 * L * t0 + 3 * p1 - L * t1)
        c = L * ca.dot(nv, t0)
        root = ca.sqrt(ca.fmax(b * b - 3 * a * c, 1e-300))
        q = -(b + ca.if_else(b >= 0, root, -root))  # g' = 3aτ² + 2bτ + c has the roots q/3a and c/q
        q = ca.if_else(ca.fabs(q) > 1e-18, q, 1e-18)
        candidates = [1, q / (3 * ca.if_else(ca.fabs(a) > 1e-18, a, 1e-18)), c / q]
    else:  # from the best of five points of the segment, refined by projected Newton
        candidates = [lo + frac * (1 - lo) for frac in (0.25, 0.5, 0.75, 1.0)]
    t = lo
    best = gap(lo, p0, t0, p1, t1, L, prm)
    for cand in candidates:
        cand = ca.fmin(ca.fmax(cand, lo), 1)
        gc = gap(cand, p0, t0, p1, t1, L, prm)
        t = ca.if_else(gc < best, cand, t)
        best = ca.fmin(gc, best)
    for _ in range(SEARCH_ITERATIONS if kind != "plane" else 0):
        d1, d2 = step(t, p0, t0, p1, t1, L, prm)
        t = ca.fmin(ca.fmax(t - d1 / ca.fmax(d2, 1e-3 * ca.fabs(d1) + 1e-12), lo), 1)
    q = point(t)
    gq = KINDS[kind].gap_normal(prm, q[0], q[1])[0]
    # A segment whose closest point is held at its end, with the gap still falling beyond it,
    # leaves that point to its neighbour: its gap is raised by the slope there. Else two segments
    # claim one point near their shared node and the split of its force is undetermined.
    d1 = step(t, p0, t0, p1, t1, L, prm)[0]
    claim = gq + ca.if_else(ca.logic_and(t >= 1, ca.logic_not(last)), ca.fmax(-d1, 0), 0) \
        + ca.if_else(ca.logic_and(t <= lo, lo < 1), ca.fmax(d1, 0), 0)
    return ca.Function(f"closest_{kind}", [p0, t0, p1, t1, L, prm, lo, last], [t, gq, q[0], q[1], claim])


@functools.cache
def _node_step(kinds: tuple[str, ...], friction: bool, sub: int, derivatives: bool = False) -> ca.Function:
    """``([st; n], S, h, k, lam, op, xprev, dop, fr, kc) → ([st; n]⁺, phi, gap, node, points, where)``.

    Each object's force of the segment acts where the segment comes closest to the object
    (:func:`_closest`, between the nodes), statically moved to the node at its end: the force
    there and its moment ``(x* − x_j) × f`` (``μ`` is the moment of the distal loads). ``gap`` is
    the gap at that point and ``where`` its ``[τ*, x*, y*]`` per object.

    With ``derivatives`` the node also carries ``P``, the transition of ``[st; n]`` from the clamp
    to its start (an input after ``[st; n]``, accumulated), and returns ``P⁺ = A·P`` after ``[st; n]⁺``
    and, at the end, ``U = G·P``, ``B`` and ``H``, where ``A = ∂acc⁺/∂acc``, ``B = ∂acc⁺/∂lam``,
    ``G = ∂phi/∂acc`` and ``H = ∂phi/∂lam`` (``phi`` is taken at the segment's end, before the
    node's own forces act, so it depends on ``acc`` and ``lam`` only through these).
    """
    K, m = len(kinds), per_node(friction)
    acc, S, h, k = ca.SX.sym("acc", 7), ca.SX.sym("S"), ca.SX.sym("h"), ca.SX.sym("k", K_SIZE)
    lam, op = ca.SX.sym("lam", m * K), ca.SX.sym("op", n_params(kinds))
    xprev, dop, fr, kc = ca.SX.sym("xprev", 2), ca.SX.sym("dop", 2 * K), ca.SX.sym("fr", K + 1), ca.SX.sym("kc")
    st, n = acc[:5], acc[5:]
    st0 = st
    l0, qx, qy = k[4], k[5], k[6]
    # the rod's step with the tip force that makes its n(S) = n − q·(S − S_j) on this segment
    k_seg = ca.vertcat(k[:7], n[0] - qx * (l0 - S), n[1] - qy * (l0 - S), k[9])
    step = _rk4_step()
    points, hh = [], h / sub
    for i in range(sub):
        st = step(st, S + i * hh, hh, k_seg)
        points.append(st)
    n = n - ca.vertcat(qx, qy) * h
    p0, p1 = st0[1:3], st[1:3]
    t0, t1 = ca.vertcat(ca.cos(st0[0]), ca.sin(st0[0])), ca.vertcat(ca.cos(st[0]), ca.sin(st[0]))
    seg = st[4] - st0[4]
    phis, gaps, where, moment = [], [], [], 0
    for kk, (kind, prm) in enumerate(zip(kinds, param_slices(kinds))):
        tau, g, cx, cy, gc = _closest(kind)(p0, t0, p1, t1, seg, op[prm], ca.if_else(S > 0, 0, 1),
                                            S + h >= l0 * (1 - 1e-9))
        _, nx, ny = KINDS[kind].gap_normal(op[prm], cx, cy)
        ln = lam[m * kk]
        gaps.append(g)
        where += [tau, cx, cy]
        phis.append(ca.fmin(ln, kc * gc))
        force = ln * ca.vertcat(nx, ny)
        if friction:
            lt = lam[m * kk + 1]
            slip = (st[1] - xprev[0] - dop[2 * kk]) * -ny + (st[2] - xprev[1] - dop[2 * kk + 1]) * nx
            bound = fr[kk] * ca.fmax(ln - kc * gc, 0)  # Alart–Curnier: the augmented normal force
            # off contact (no bound) the row is λt itself: a unit row, whatever the slip (a node that
            # has not moved would otherwise sit on the clamp's ties, with derivatives of ½)
            phis.append(ca.if_else(bound > 0, lt - ca.fmin(ca.fmax(lt - fr[K] * slip, -bound), bound), lt))
            force = force + lt * ca.vertcat(-ny, nx)
        n = n - force
        moment = moment + (cx - st[1]) * force[1] - (cy - st[2]) * force[0]
    st = ca.vertcat(st[:3], st[3] - moment, st[4])
    node = ca.vertcat(st, (k[1] + st[3]) / (k[2] * (1 - k[9] * (S + h) / l0)))
    acc_out, phi = ca.vertcat(st, n), ca.vertcat(*phis)
    outs = [acc_out, phi, ca.vertcat(*gaps), node, ca.horzcat(*points), ca.vertcat(*where)]
    ins = [acc, S, h, k, lam, op, xprev, dop, fr, kc]
    if derivatives:  # P: the transition from the clamp to this node, carried along
        P = ca.SX.sym("P", 7, 7)
        P_out = ca.mtimes(ca.jacobian(acc_out, acc), P)
        U = ca.mtimes(ca.jacobian(phi, acc), P)
        ins = [acc, P, *ins[1:]]
        outs = [acc_out, P_out, *outs[1:], U, ca.jacobian(acc_out, lam), ca.jacobian(phi, lam)]
    return ca.Function("contact_node", ins, outs)


def _fold(kinds: tuple[str, ...], friction: bool, n_nodes: int, sub: int = 1, derivatives: bool = False):
    """The MX graph: symbols ``(u, c, op, xprev, dop, fr)`` and ``(r, nodes, gaps, points)``, plus,
    with ``derivatives``, ``(P, U, B, H, C0)``: the transitions from the clamp ``T_1..T_N``, the
    nodes' ``U_j``, ``B_j``, ``H_j`` side by side (:func:`_node_step`) and
    ``C0 = ∂[st; n]_0/∂[μ0, n0]``."""
    K, m = len(kinds), per_node(friction)
    u, c = ca.MX.sym("u", 3 + m * K * n_nodes), ca.MX.sym("c", N_PARAMS)
    op = ca.MX.sym("op", n_params(kinds))
    xprev, dop, fr = ca.MX.sym("xprev", 2, n_nodes), ca.MX.sym("dop", 2 * K), ca.MX.sym("fr", K + 1)
    z_s, c_s = ca.SX.sym("z", 3), ca.SX.sym("c", N_PARAMS)
    k_s, st0_s, h_s = _step_terms(c_s, ca.vertcat(z_s[0], 0), n_nodes)
    kc_s = 3 * c_s[3] / c_s[0] ** 3  # 3·EI/l0³ of the parameter vector (EI before effects)
    acc0_s = ca.vertcat(st0_s, z_s[1], z_s[2])
    setup = ca.Function("contact_setup", [z_s, c_s], [k_s, acc0_s, h_s, kc_s, ca.jacobian(acc0_s, z_s)])
    k, acc0, h, kc, C0 = setup(u[:3], c)
    starts = ca.DM(np.arange(n_nodes)).T * h
    lam = ca.reshape(u[3:], m * K, n_nodes)
    rest = (starts, h, k, lam, op, xprev, dop, fr, kc)
    if derivatives:
        res = _node_step(kinds, friction, sub, True).mapaccum("contact_nodes", n_nodes, 2, {})(
            acc0, ca.DM.eye(7), *rest)
        res = [res[0], *res[2:7], res[1], *res[7:]]  # P after the last node joins the extras
    else:
        res = _node_step(kinds, friction, sub).mapaccum(n_nodes)(acc0, *rest)
    acc, phi, gap, node, pts, where = res[:6]
    end = acc[:, -1]
    r = ca.vertcat(end[3], end[5] - k[7], end[6] - k[8], ca.vec(phi))
    first = ca.vertcat(acc0[:5], (k[1] + acc0[3]) / k[2])
    nodes = ca.horzcat(first, node).T
    points = ca.horzcat(acc0[:5], pts).T
    extra = (*res[6:], C0) if derivatives else ()
    return (u, c, op, xprev, dop, fr), (r, nodes, gap.T, points, where.T, *extra)


@functools.cache
def contact_function(kinds: tuple[str, ...], friction: bool = False, n_nodes: int = N_NODES) -> ca.Function:
    """``(u, c, op, xprev, dop, fr) → (r, nodes, gaps, where, P, U, B, H, C0)``; :func:`newton_step`
    takes the Newton step ``−(∂r/∂u)⁻¹·r`` from the last five.

    ``nodes`` is ``(N+1) × [θ, x, y, μ, s, κ]`` from the clamp, ``gaps`` is ``N × K`` (each
    segment's closest approach to each object), ``where`` ``N × 3K`` (``[τ*, x*, y*]`` there); ``xprev``
    (``2 × N``) are the nodes' positions and ``dop`` (``2K``) the objects' displacement since the
    previous state, ``fr = [μ_1..μ_K, k_t]``: each object's friction coefficient and the tangential
    penalty (unused without friction).
    """
    ins, (r, nodes, gaps, _, where, P, U, B, H, C0) = _fold(kinds, friction, n_nodes, derivatives=True)
    return ca.Function("contact", list(ins), [r, nodes, gaps, where, P, U, B, H, C0],
                       ["u", "c", "op", "xprev", "dop", "fr"], ["r", "nodes", "gaps", "where", "P", "U", "B", "H", "C0"])


def newton_step(r: np.ndarray, P: np.ndarray, U: np.ndarray, B: np.ndarray, H: np.ndarray,
                C0: np.ndarray, hold: np.ndarray | None = None) -> np.ndarray | None:
    """``−J⁻¹·r`` with ``J = ∂r/∂u``, by the chain rule along the rod, never assembled whole.

    With ``T_j`` the transition of the state ``[st; n]`` from the clamp to the start of node ``j``
    (``P`` holds ``T_1..T_N``; ``T_0 = I``), node ``i``'s forces reach node ``j > i`` through
    ``T_j·T_(i+1)⁻¹·B_i``. So the contact rows are ``U_j·C0`` on ``[μ0, n0]``,
    ``U_j·T_(i+1)⁻¹·B_i`` on the forces of earlier nodes and ``H_j`` on their own, with
    ``U_j = ∂φ_j/∂[st; n]·T_j`` computed in the fold; the free end's rows are those of ``T_N``.
    A contact row whose derivative is a unit vector (a node on the ``λ`` branch of its
    complementarity function, away from every object) gives its step directly; only the rows of
    the free end and of the nodes in contact, usually a handful of the ``3 + N·m``, are assembled
    and solved, by least squares where two segments claim one point (a contact at their shared
    node splits its force between them in any proportion). The contact rows ``hold`` (a mask over
    the ``N·m`` of them) keep their forces: their step is zero. ``None`` where ``J`` is not finite.
    """
    n_nodes = U.shape[1] // 7
    mk = B.shape[1] // n_nodes
    M = mk * n_nodes
    n = 3 + M
    with np.errstate(all="ignore"):
        T = P.reshape(7, n_nodes, 7).transpose(1, 0, 2)
        Bs = B.reshape(7, n_nodes, mk).transpose(1, 0, 2)
        try:
            W = np.linalg.solve(T, Bs)
        except np.linalg.LinAlgError:
            return None
        Wbig = W.transpose(1, 0, 2).reshape(7, M)
        Ubig = U.reshape(mk, n_nodes, 7).transpose(1, 0, 2).reshape(M, 7)
        Hrows = H.reshape(mk, n_nodes, mk).transpose(1, 0, 2).reshape(M, mk)  # row q: node q // mk
        comp = np.arange(M) % mk
        unit = (~np.any(Ubig != 0, axis=1)) & (Hrows[np.arange(M), comp] == 1.0) & (np.count_nonzero(Hrows, axis=1) == 1)
        if hold is not None:
            unit = unit | hold
        solve_q = np.nonzero(~unit)[0]
        rows = np.concatenate([[0, 1, 2], 3 + solve_q])
        Jk = np.zeros((rows.size, n))
        Jk[:3, :3] = core_jacobian(P, C0)
        Jk[:3, 3:] = T[-1][[3, 5, 6]] @ Wbig
        if solve_q.size:
            Uq = Ubig[solve_q]
            node_q = solve_q // mk
            Jk[3:, :3] = Uq @ C0
            Jk[3:, 3:] = np.where(node_q[:, None] > (np.arange(M) // mk)[None, :], Uq @ Wbig, 0.0)
            own = 3 + node_q[:, None] * mk + np.arange(mk)[None, :]
            Jk[np.arange(3, rows.size)[:, None], own] = Hrows[solve_q]
        if not np.all(np.isfinite(Jk)):
            return None
        du = np.zeros(n)
        eye = 3 + np.nonzero(unit)[0]
        du[eye] = -r[eye]
        if hold is not None:
            du[3:][hold] = 0.0
        A, rhs = Jk[:, rows], -r[rows] - Jk[:, eye] @ du[eye]
        if np.linalg.cond(A) < 1e12:
            du[rows] = np.linalg.solve(A, rhs)
        else:  # two segments claiming one point (a contact at their shared node): the least-norm step
            du[rows] = np.linalg.lstsq(A, rhs, rcond=1e-12)[0]
    return du


def core_jacobian(P: np.ndarray, C0: np.ndarray) -> np.ndarray:
    """``∂[μ(l0), n(l0)]/∂[μ0, n0]``, the 3 × 3 block of ``∂r/∂u`` the free-end Newton
    needs, from the transition to the tip alone."""
    return P[[3, 5, 6], -7:] @ C0


@functools.cache
def state_function(kinds: tuple[str, ...], friction: bool = False, n_nodes: int = N_NODES) -> ca.Function:
    """``(u, c, op, xprev, dop, fr) → (r, nodes, gaps, where)``: :func:`contact_function` without
    the derivatives, about a fifth of its cost (a line search's merit, a state Newton is
    predicted to have reached, the free state's gaps)."""
    ins, (r, nodes, gaps, _, where) = _fold(kinds, friction, n_nodes)
    return ca.Function("contact_state", list(ins), [r, nodes, gaps, where], ["u", "c", "op", "xprev", "dop", "fr"],
                       ["r", "nodes", "gaps", "where"])


@functools.cache
def dense_function(kinds: tuple[str, ...], friction: bool = False, n_nodes: int = N_NODES,
                   sub: int = 9) -> ca.Function:
    """``(u, c, op, xprev, dop, fr) → points``: ``N·sub + 1`` rows ``[θ, x, y, μ, s]`` of the rod
    under the solved forces at ``sub`` RK4 steps per segment (a check between the nodes)."""
    ins, (_, _, _, points, _) = _fold(kinds, friction, n_nodes, sub)
    return ca.Function("contact_dense", list(ins), [points])
