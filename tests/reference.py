"""An independent reference for the statics: scipy DOP853 shooting written from docs/model.md and docs/effects.md.

Shares no code with the package: its own equations, its own integrator (adaptive DOP853 at
tight tolerance), its own root finder and its own loading path (:func:`reference_loading_path`:
the dead loads ramped on at zero pressure, then the pressure raised in small steps, each step
starting from the previous state; a free tip that reaches the contact plane continues with the
reaction as a second unknown; where a fold ends the branch, the state moves on to the nearest
stable equilibrium). Only the numbers of the package's ``Actuator`` and ``Condition`` are read.
Used only by the tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

TOL_MU = 1e-13  # N·m: the tip moment at a root
TOL_Y = 1e-13  # m: the tip height on the plane at a root
MAX_JUMP = 0.3  # rad: a step that turns the tip more than this is refined
RAMP = dict(rtol=1e-10, tol=1e-10, max_iter=12)  # along the path; the final state is polished at 1e-13
STALL = 3  # Newton iterations without a smaller residual: the residual is at its noise floor
ACCEPT = 100.0  # a stalled Newton keeps its best iterate within ACCEPT × its tolerance


def shoot(mu0, reaction, *, l0, e0, a_in, ei, ea, p, fx=0.0, fy=0.0, qx=0.0, qy=0.0,
          k_base=math.inf, beta=0.0, p0=0.0, taper=0.0, rtol=1e-13, dense=False):
    """Integrate the rod from the base with base moment μ(0) = mu0; returns the tip state."""
    p_eff = max(p - p0, 0.0)
    fp, mp = p_eff * a_in, p_eff * a_in * e0
    ei_eff = ei * (1 + beta * p)
    ftx, fty = fx, fy - reaction

    def rhs(S, st):
        th, x, y, mu, s = st
        nx, ny = ftx + qx * (l0 - S), fty + qy * (l0 - S)
        str_ = 1 + (fp + nx * math.cos(th) + ny * math.sin(th)) / ea
        return [str_ * (mp + mu) / (ei_eff * (1 - taper * S / l0)), str_ * math.cos(th), str_ * math.sin(th),
                -str_ * (math.cos(th) * ny - math.sin(th) * nx), str_]

    th0 = (mp + mu0) / k_base
    sol = solve_ivp(rhs, (0.0, l0), [th0, 0.0, 0.0, mu0, 0.0], method="DOP853",
                    rtol=rtol, atol=1e-15, dense_output=dense)
    return sol


# ------------------------------------------------------------------------------------------
# the loading path
# ------------------------------------------------------------------------------------------


class ReferenceError_(RuntimeError):
    """The reference's own loading path ends (a contact fold, a lift-off, no stable state)."""


@dataclass(frozen=True)
class RefState:
    """A state of the reference: tip, base moment, reaction (``None`` for a free tip)."""

    pressure: float
    mu0: float
    theta: float
    x: float
    y: float
    length: float
    force: float | None = None
    jac: float = math.nan  # ∂μ(l0)/∂μ(0) of a free state: > 0 is stable
    snapped: bool = False
    notes: tuple[str, ...] = field(default_factory=tuple)


def problem(act, cond) -> dict:
    """The keyword arguments of :func:`shoot` for ``act`` under ``cond`` (without ``p``).

    Reads only numbers: geometry, stiffness and the effects of docs/effects.md. A gravity-dependent
    effect acts only where the condition has an in-plane gravity direction.
    """
    eff = act.effects
    fx, fy = cond.load * math.cos(cond.load_dir), cond.load * math.sin(cond.load_dir)
    qx = qy = 0.0
    if cond.gravity_dir is not None:
        g = (math.cos(cond.gravity_dir), math.sin(cond.gravity_dir))
        w = eff.get("self_weight", {}).get("w", 0.0)
        qx, qy = w * g[0], w * g[1]
        w_tip = eff.get("tip_weight", {}).get("w_tip", 0.0)
        fx, fy = fx + w_tip * g[0], fy + w_tip * g[1]
    unknown = set(eff) - {"self_weight", "tip_weight", "base_compliance", "pressure_stiffening",
                          "pressure_threshold", "stiffness_taper"}
    if unknown:
        raise NotImplementedError(f"the reference does not model {sorted(unknown)}")
    return dict(l0=act.l0, e0=act.e0, a_in=act.a_in, ei=act.ei, ea=act.ea, fx=fx, fy=fy, qx=qx, qy=qy,
                k_base=eff.get("base_compliance", {}).get("k_base", math.inf),
                beta=eff.get("pressure_stiffening", {}).get("beta", 0.0),
                p0=eff.get("pressure_threshold", {}).get("p0", 0.0),
                taper=eff.get("stiffness_taper", {}).get("taper", 0.0))


def _scaled(kw: dict, lam: float) -> dict:
    return {**kw, "fx": lam * kw["fx"], "fy": lam * kw["fy"], "qx": lam * kw["qx"], "qy": lam * kw["qy"]}


def _tip(mu0, r, kw, p, rtol=1e-13):
    return shoot(mu0, r, p=p, rtol=rtol, **kw).y[:, -1]


def _g(mu0, kw, p, rtol=1e-13):
    return _tip(mu0, 0.0, kw, p, rtol)[3]


def _newton(fun, u, tol, max_iter):
    """Newton on ``fun(u) = (residual, tip state)`` with forward-difference columns.

    It ends where every |residual| < ``tol``. Near 1e-13 the residual is the integrator's noise: on
    a heavily loaded rod one ulp of μ(0) moves μ(l0) by ~1e-13 N·m and the adaptive steps scatter
    it by as much, with last digits that differ between machines, so the iteration may circle
    there above ``tol`` (a 2-cycle at ±2.5e-13 N·m for the 20 N buckled rod at 5 kPa). It then ends
    after ``STALL`` iterations without a smaller residual and keeps its best iterate if that is
    within ``ACCEPT``·tol, well above the noise.

    Returns (u, tip state, the Jacobian of the iteration before or ``None``), or ``None``.
    """
    u = np.array(u, dtype=float)
    best, stall, J = None, 0, None
    for _ in range(max_iter):
        r, st = fun(u)
        size = float(np.max(np.abs(r)))
        if not math.isfinite(size):
            break
        if size < tol:
            return u, st, J
        if best is None or size < best[0]:
            best, stall = (size, u, st, J), 0
        else:
            stall += 1
            if stall >= STALL:
                break
        J = np.empty((r.size, u.size))
        for j in range(u.size):
            e = np.zeros(u.size)
            e[j] = 1e-6 * max(1.0, abs(u[j]))
            J[:, j] = (fun(u + e)[0] - r) / e[j]
        try:
            u = u - (r / J[0, 0] if u.size == 1 else np.linalg.solve(J, r))
        except np.linalg.LinAlgError:
            break
        if not np.all(np.isfinite(u)):
            break
    if best is None or not best[0] < ACCEPT * tol:
        return None
    return best[1], best[2], best[3]


def _newton_free(mu0, kw, p, max_iter=30, rtol=1e-13, tol=TOL_MU):
    """Newton on μ(l0) = 0 for μ0 (:func:`_newton`).

    Returns (μ0, ∂μ(l0)/∂μ(0), tip state [θ, x, y, μ, s]) or ``None`` if it does not converge.
    The slope is the last iteration's forward difference, enough for its sign (stability).
    """
    def fun(v):
        st = _tip(v[0], 0.0, kw, p, rtol)
        return st[3:4], st

    with np.errstate(divide="ignore", invalid="ignore"):  # a zero slope ends the iteration
        out = _newton(fun, [mu0], tol, max_iter)
    if out is None:
        return None
    u, st, J = out
    if J is None:
        h = 1e-6 * max(1.0, abs(u[0]))
        return u[0], (_g(u[0] + h, kw, p, rtol) - st[3]) / h, st
    return u[0], J[0, 0], st


def _newton_contact(u, kw, p, dy, max_iter=30, rtol=1e-13, tol=TOL_MU):
    """Newton on (μ(l0), y(l0) − dy) = 0 for (μ0, R) (:func:`_newton`); ``None`` if it fails."""
    def fun(v):
        st = _tip(v[0], v[1], kw, p, rtol)
        return np.array([st[3], (st[2] - dy) * (TOL_MU / TOL_Y)]), st

    out = _newton(fun, u, tol, max_iter)
    return None if out is None else out[0]


def _free(mu0, kw, p, jac=None, rtol=1e-13, st=None) -> RefState:
    if st is None:
        st = _tip(mu0, 0.0, kw, p, rtol)
    if jac is None:
        h = 1e-6 * max(1.0, abs(mu0))
        jac = (_g(mu0 + h, kw, p, rtol) - _g(mu0 - h, kw, p, rtol)) / (2 * h)
    return RefState(p, mu0, st[0], st[1], st[2], st[4], None, jac)


def moment_bound(kw: dict, p: float) -> float:
    """A bound on |μ(0)| from statics: the dead loads' moment on the rod stretched by ≤ 2."""
    f = math.hypot(kw["fx"], kw["fy"]) + math.hypot(kw["qx"], kw["qy"]) * kw["l0"] / 2
    return 2.0 * f * kw["l0"] + 1e-9


def free_roots_reference(kw: dict, p: float, n_grid: int = 400) -> list[RefState]:
    """Every free equilibrium at pressure ``p``: sign changes of μ(l0) over a grid of μ(0)."""
    bound = moment_bound(kw, p)
    grid = np.linspace(-bound, bound, n_grid)
    g = np.array([_g(m, kw, p, RAMP["rtol"]) for m in grid])
    roots = []
    for i in np.nonzero(np.sign(g[:-1]) != np.sign(g[1:]))[0]:
        mu = brentq(lambda m: _g(m, kw, p), grid[i], grid[i + 1], xtol=1e-15, rtol=1e-15)
        roots.append(_free(mu, kw, p))
    return roots


def _snap(prev: RefState, kw: dict, p: float, notes: list[str]) -> RefState:
    """Past a fold (or a bifurcation) the state moves on to the nearest stable equilibrium.

    At a fold the stable root (∂μ(l0)/∂μ(0) > 0) merges with an unstable partner: between them
    μ(l0) had the sign opposite to its sign now, so the partner lay on the side −sign(μ(l0)) of
    the lost root, and the state moves on that way (overdamped, dμ(0)/dt = −μ(l0)). At a symmetric
    bifurcation (the straight rod stays a root, μ(l0) = 0) the tie goes to the side pressure bends
    towards (μ(0) > 0). The first stable root that way is the state.
    """
    rtol = RAMP["rtol"]
    g0 = _g(prev.mu0, kw, p, rtol)
    direction = -1.0 if g0 > RAMP["tol"] else 1.0
    h = moment_bound(kw, p) / 1000
    a, ga = prev.mu0, g0
    for k in range(1, 4001):
        b = prev.mu0 + direction * k * h
        gb = _g(b, kw, p, rtol)
        if abs(ga) > RAMP["tol"] and np.sign(gb) != np.sign(ga):
            lo, hi = (a, b) if a < b else (b, a)
            mu = brentq(lambda m: _g(m, kw, p, rtol), lo, hi, xtol=1e-13, rtol=1e-15)
            s = _free(mu, kw, p, rtol=rtol)
            if s.jac > 0:
                notes.append(f"snapped at {p:.6g} Pa from mu0 = {prev.mu0:.6g} to {mu:.6g} N m")
                return s
        a, ga = b, gb
    raise ReferenceError_(f"no stable state found past the fold at {p:.6g} Pa")


def _ramp_loads(kw: dict, load_steps: int, notes: list[str]) -> RefState:
    """The free state at zero pressure, dead loads ramped on from the straight rod."""
    state = _free(0.0, _scaled(kw, 0.0), 0.0, rtol=RAMP["rtol"])
    lam, step, full = 0.0, 1.0 / load_steps, 1.0 / load_steps
    while lam < 1.0:
        nxt_lam = min(1.0, lam + step)
        kw_l = _scaled(kw, nxt_lam)
        r = _newton_free(state.mu0, kw_l, 0.0, **RAMP)
        ok = r is not None and r[1] > 0
        if ok:
            nxt = _free(r[0], kw_l, 0.0, r[1], st=r[2])
            ok = abs(nxt.theta - state.theta) <= MAX_JUMP
        if not ok and step > full / 64:
            step /= 2
            continue
        if not ok:  # the straight-ahead state is lost: a full step on, move to the stable one
            nxt_lam = min(1.0, lam + full)
            nxt = _snap(state, _scaled(kw, nxt_lam), 0.0, notes)
        state, lam, step = nxt, nxt_lam, full
    return state


def reference_loading_path(act, cond, steps: int | None = None, start: RefState | None = None) -> RefState:
    """The state the loading path of docs/solvers.md reaches for ``cond``, found from the unloaded rod.

    Parameters
    ----------
    act : the package's ``Actuator`` (only its numbers are read)
    cond : the package's ``Condition``
    steps : pressure steps from the start to ``cond.pressure`` (default: one per 250 Pa); a step
        that loses the branch is halved down to 1/64 of it before the state snaps (a full step on)
    start : the previous row's state along a sweep (same loads): the pressure moves from there,
        up or down, instead of from the unloaded rod

    Returns
    -------
    RefState, with ``force`` set when the tip rests on the plane, polished at rtol 1e-13.
    Raises :class:`ReferenceError_` where the contact branch ends, the tip lifts off, or no
    stable state is found; a free tip below the plane at ``cond.pressure`` is returned free.
    """
    kw = problem(act, cond)
    notes: list[str] = []
    alpha = (math.hypot(kw["fx"], kw["fy"]) * act.l0**2 + math.hypot(kw["qx"], kw["qy"]) * act.l0**3) / act.ei
    dy = cond.contact_dy
    if start is None:
        state = _ramp_loads(kw, max(4, math.ceil(alpha / 0.5)), notes)
        if dy is not None and state.y >= dy:
            raise ReferenceError_("the plane is not above the loaded tip at zero pressure")
    else:
        state = start
        if start.force is not None and dy is None:
            raise NotImplementedError("the reference does not take a plane away along a sweep")
    target = cond.pressure
    n = steps if steps is not None else max(1, math.ceil(abs(target - state.pressure) / 250.0))
    full = (target - state.pressure) / n
    p, step, prev = state.pressure, full, None
    while p != target:
        p_next = target if abs(target - p) <= abs(step) else p + step
        if state.force is None:
            guess = state.mu0
            if prev is not None and prev.force is None and prev.pressure != p:
                guess += (state.mu0 - prev.mu0) * (p_next - p) / (p - prev.pressure)
            r = _newton_free(guess, kw, p_next, **RAMP)
            ok = r is not None and r[1] > 0
            nxt = _free(r[0], kw, p_next, r[1], st=r[2]) if ok else None
        else:
            u = _newton_contact((state.mu0, state.force), kw, p_next, dy, **RAMP)
            ok = u is not None
            if ok:
                st = _tip(u[0], u[1], kw, p_next, RAMP["rtol"])
                nxt = RefState(p_next, u[0], st[0], st[1], st[2], st[4], u[1])
        ok = ok and abs(nxt.theta - state.theta) <= MAX_JUMP
        if not ok and abs(step) > abs(full) / 64:
            step /= 2
            continue
        if not ok:
            if state.force is not None:
                raise ReferenceError_(f"the contact branch ends near {p:.6g} Pa")
            p_next = target if abs(target - p) <= abs(full) else p + full
            nxt = _snap(state, kw, p_next, notes)
        if dy is not None and state.force is None and nxt.y >= dy:
            nxt = _touch(state, kw, dy, nxt.pressure, notes)
        if nxt.force is not None and nxt.force < 0:
            raise ReferenceError_(f"the tip lifts off the plane near {p_next:.6g} Pa")
        prev, state, p, step = state, nxt, p_next, full
    return _polish(state, kw, target, dy, notes)


def _polish(state: RefState, kw: dict, p: float, dy: float | None, notes: list[str]) -> RefState:
    """The path's last state solved again at the integrator's tight tolerance (to ``TOL_MU``, or to
    the residual's noise floor where that lies above it: :func:`_newton`)."""
    if state.force is None:
        r = _newton_free(state.mu0, kw, p)
        if r is None:
            raise ReferenceError_(f"could not polish the free state at {p:.6g} Pa")
        s = _free(r[0], kw, p, st=r[2])  # the stability from a central difference
    else:
        u = _newton_contact((state.mu0, state.force), kw, p, dy)
        if u is None:
            raise ReferenceError_(f"could not polish the contact state at {p:.6g} Pa")
        st = _tip(u[0], u[1], kw, p)
        s = RefState(p, u[0], st[0], st[1], st[2], st[4], u[1])
    snapped = any("snapped" in m for m in notes)
    return RefState(**{**s.__dict__, "snapped": snapped, "notes": tuple(notes)})


def _touch(before: RefState, kw: dict, dy: float, p_after: float, notes: list[str]) -> RefState:
    """The free tip rises through the plane between ``before`` and ``p_after``: locate the
    onset (tip height = dy, R = 0) and follow the contact state from it to ``p_after``."""
    def height(p):
        r = _newton_free(before.mu0, kw, p)
        if r is None:
            raise ReferenceError_(f"free state lost at {p:.6g} Pa while locating the contact onset")
        return r[2][2] - dy

    p_on = brentq(height, before.pressure, p_after, xtol=1e-10, rtol=1e-15)
    r = _newton_free(before.mu0, kw, p_on)
    if r is None:
        raise ReferenceError_(f"free state lost at the contact onset ({p_on:.6g} Pa)")
    mu_on = r[0]
    notes.append(f"contact onset at {p_on:.10g} Pa")
    u = (mu_on, 0.0)
    for p in np.linspace(p_on, p_after, 5)[1:]:
        u = _newton_contact(u, kw, p, dy, **RAMP)
        if u is None:
            raise ReferenceError_(f"contact state lost right after the onset ({p:.6g} Pa)")
    st = _tip(u[0], u[1], kw, p_after, RAMP["rtol"])
    return RefState(p_after, u[0], st[0], st[1], st[2], st[4], u[1])


def contact_onset(notes) -> float | None:
    """The onset pressure a path's notes record [Pa], if the tip touched the plane."""
    for m in notes:
        if m.startswith("contact onset at "):
            return float(m.split()[3])
    return None
