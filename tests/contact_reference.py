"""An exact reference for one actuator touching a rigid disc anywhere on its body, and for the
holding force of a frictionless radial grasp: DOP853 shooting with each contact's arc length and
force as unknowns.

Shares no code with ``usba_ctrl`` (numpy and scipy only). The equations are those of
docs/model.md (the extensible rod: ``ε = (F_p + n·t)/EA``, ``dθ/dS = (1 + ε)(M_p + μ)/EI``,
``dμ/dS = −(1 + ε)(cos θ·n_y − sin θ·n_x)``, ``x' = (1 + ε) cos θ``, ``y' = (1 + ε) sin θ``,
rigid clamp), with a dead tip force ``F`` and a dead distributed load ``q`` per reference length.
The actuator's numbers are those of the package's default actuator, written here as plain numbers
(:data:`PAPER_ROD`).

Contact. A contact is a point of the rod where it touches the disc: a *body* contact at an
unknown reference arc length ``S_c`` inside the rod, where the rod is tangent to the disc, or the
*tip*. Its force ``λ·ν`` acts along the disc's normal ``ν`` at the contact point (frictionless).
Integrating from the clamp with the unknown base moment ``μ0`` and base resultant ``n0``, the
resultant of the distal loads is ``n(S) = n0 − q·S − Σ_{S_i < S} λ_i·ν_i``; the integration is cut
at each ``S_i``. Unknowns and conditions:

=========  =====================================  ============================================
contact    unknowns (besides ``μ0, n0``)          conditions (besides ``μ(l0) = 0``, ``n(l0) = F``)
=========  =====================================  ============================================
body       ``S_c, λ``                             ``gap(S_c) = 0``, ``t(S_c)·ν = 0`` (tangency)
tip        ``λ`` (the tip angle is free)          ``gap(l0) = 0``
=========  =====================================  ============================================

The roots are found by Newton with finite-difference Jacobians (Broyden updates between them),
the integrator at ``rtol`` 1e-12 (:data:`RTOL`); the contact point and force are then exact to
the integrator's tolerance, not to a discretisation.

Loading path (:func:`follow`). A parameter ``t`` (the pressure, or the object's travel in a pull
test) moves in steps, each state continued from the previous one with a secant predictor. After
each step the state is checked: every ``λ ≥ 0``; a body contact inside the rod; a tip contact
with the rod heading into the disc (``t·ν ≤ 0`` at the tip, else the contact rolls onto the
body); and no other point of the rod inside the disc (the gap sampled on DOP853's dense output
and its local minima refined). Where a check fails, the event is located by ``brentq`` on that
indicator (the rod equations continue smoothly past it: a body contact past the tip is
integrated back to ``l0``) and the contact set changes there: a lift-off, a body contact reaching
the tip, a tip contact rolling onto the body, or a new contact. Where no state is found a step
further (down to 1e-6 of the path), the branch folds: :class:`FoldError`.

Grasp (:func:`grasp_reference`). ``N`` fingers on the radius ``B`` around a sphere of radius
``r`` whose centre lies ``depth`` below the base plane: in a finger's frame the disc of centre
``(depth + δ, B)``, gravity along the finger's +x (no self-weight on the default actuator). The
pressure is ramped from 0 with the object at its place, then the object is pulled down the axis
(``δ`` increasing). The fingers' axial resistance is ``R(δ) = N·Σ λ_i·ν_ix`` (the object feels
``−λν`` from each contact; up the axis is the finger's −x). The holding force is ``max R`` over
the pull, its maximum bracketed by the path's samples and located by golden section to
:data:`HOLD_TOL` in ``δ``.

Used by the tests and by examples/contact_accuracy.py only.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, minimize_scalar

RTOL = 1e-12  # DOP853's relative tolerance at every state
ATOL = 1e-15
FD_STEP = 1e-7  # finite-difference step of the Jacobian, in scaled unknowns
TOL = 2e-11  # Newton's tolerance on the scaled residuals
TOL_CHECK = 1e-10  # m, N (scaled): how far past zero an indicator may be before it is an event
HOLD_TOL = 2e-5  # m: the holding force's maximum located to 0.02 mm in δ
SAMPLES = 240  # dense-output samples of the gap per segment


@dataclass(frozen=True)
class Rod:
    """The actuator as plain numbers (SI): geometry, stiffness, a dead tip force and a dead load per
    reference length (the ``self_weight`` effect along an in-plane gravity)."""

    l0: float = 0.394
    e0: float = 0.0143
    a_in: float = 2668e-6
    ei: float = 0.0806
    ea: float = 308.6
    fx: float = 0.0
    fy: float = 0.0
    qx: float = 0.0
    qy: float = 0.0

    @property
    def moment_scale(self) -> float:
        return self.ei / self.l0

    @property
    def force_scale(self) -> float:
        return self.ei / self.l0**2


PAPER_ROD = Rod()
"""The package's DEFAULT_ACTUATOR (l0 394 mm, e0 14.3 mm, A_in 2668 mm², EI 0.0806 N·m², EA 308.6 N)."""


@dataclass(frozen=True)
class Circle:
    """A rigid disc of centre ``(xc, yc)`` and radius ``r`` [m]."""

    xc: float
    yc: float
    r: float

    def gap_normal(self, x: float, y: float) -> tuple[float, float, float]:
        """The signed distance to the boundary (positive outside) and the outward unit normal."""
        dx, dy = x - self.xc, y - self.yc
        d = math.hypot(dx, dy)
        return (dx * dx + (dy - self.r) * (dy + self.r)) / (d + self.r), dx / d, dy / d

    def gaps(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        dx, dy = x - self.xc, y - self.yc
        return (dx * dx + (dy - self.r) * (dy + self.r)) / (np.hypot(dx, dy) + self.r)

    def moved(self, dx: float) -> Circle:
        return Circle(self.xc + dx, self.yc, self.r)


class ReferenceFailure(RuntimeError):
    """The reference cannot follow the path (a state it does not model, or no root)."""


class FoldError(ReferenceFailure):
    """No state a step further along the path: the branch folds after ``last``, its last state."""

    def __init__(self, message: str, last: State):
        super().__init__(message)
        self.last = last


@dataclass(frozen=True)
class Contact:
    """One contact of a solved state (SI): ``kind`` ``"body"`` or ``"tip"``, its reference and deformed
    arc lengths, position, force magnitude ``force`` along the disc's outward normal ``normal``."""

    kind: str
    s_ref: float
    s: float
    x: float
    y: float
    force: float
    normal: tuple[float, float]
    tangency: float  # t·ν at the point (0 for a body contact, ≤ 0 for a valid tip contact)

    @property
    def force_vector(self) -> tuple[float, float]:
        return (self.force * self.normal[0], self.force * self.normal[1])


@dataclass(frozen=True)
class Shot:
    """One integration from the clamp: the residuals, the contacts and the rod's dense pieces."""

    residual: np.ndarray
    contacts: tuple[Contact, ...]
    tip: tuple[float, float, float, float]  # θ, x, y, deformed length at S = l0
    pieces: tuple  # (S_from, S_to, OdeSolution) of every integrated segment


@dataclass(frozen=True)
class State:
    """A converged state at the path parameter ``t``: the contact kinds (body contacts in order of
    ``S``, then the tip), the unknowns ``[μ0, n0x, n0y, (S_i, λ_i)..., (λ_tip)]`` and what they give."""

    t: float
    pressure: float
    disc: Circle
    kinds: tuple[str, ...]
    u: np.ndarray
    contacts: tuple[Contact, ...]
    tip: tuple[float, float, float, float]
    min_gap: float  # the smallest gap of the rod away from its contacts [m]
    min_gap_s: float  # its reference arc length [m]
    beside_gap: float  # the smallest gap sampled beside a contact [m] (< 0: the rod crosses the disc there)
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def base_moment(self) -> float:
        """``μ(0)``: the moment of all external loads about the clamp [N·m] (the clamp's is its negative)."""
        return float(self.u[0])

    @property
    def base_resultant(self) -> tuple[float, float]:
        """``n(0)``: the resultant of all external loads [N] (the clamp's reaction is its negative)."""
        return (float(self.u[1]), float(self.u[2]))

    def total_force(self) -> float:
        """The sum of the contact force magnitudes [N]."""
        return float(sum(c.force for c in self.contacts))


# ------------------------------------------------------------------------------------------
# one integration
# ------------------------------------------------------------------------------------------


def _rhs(rod: Rod, p: float, cx: float, cy: float, n0x: float, n0y: float):
    fp, mp = p * rod.a_in, p * rod.a_in * rod.e0
    ei, ea, qx, qy = rod.ei, rod.ea, rod.qx, rod.qy
    ax, ay = n0x - cx, n0y - cy

    def rhs(S, st):
        th, _, _, mu, _ = st
        c, s = math.cos(th), math.sin(th)
        nx, ny = ax - qx * S, ay - qy * S
        k = 1.0 + (fp + nx * c + ny * s) / ea
        return [k * (mp + mu) / ei, k * c, k * s, -k * (c * ny - s * nx), k]

    return rhs


def n_body(kinds: tuple[str, ...]) -> int:
    return sum(1 for k in kinds if k == "body")


def shoot(rod: Rod, p: float, disc: Circle, kinds: tuple[str, ...], u: np.ndarray, *,
          rtol: float = RTOL, dense: bool = False) -> Shot:
    """Integrate from the clamp with the unknowns ``u`` of the contact set ``kinds``; the residuals
    (unscaled) are ``[μ(l0), n(l0) − F (2), (gap, t·ν) per body contact, (gap) at the tip]``."""
    nb = n_body(kinds)
    tip_contact = "tip" in kinds
    mu0, n0x, n0y = float(u[0]), float(u[1]), float(u[2])
    state = [0.0, 0.0, 0.0, mu0, 0.0]
    S, cx, cy = 0.0, 0.0, 0.0
    pieces = []
    contacts: list[Contact] = []
    res_contact: list[float] = []
    stops = [(float(u[3 + 2 * i]), float(u[4 + 2 * i])) for i in range(nb)] + [(rod.l0, None)]
    for S_next, lam in stops:
        if S_next != S:
            sol = solve_ivp(_rhs(rod, p, cx, cy, n0x, n0y), (S, S_next), state, method="DOP853",
                            rtol=rtol, atol=ATOL, dense_output=dense)
            if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
                raise ReferenceFailure(f"integration failed: {sol.message}")
            state = list(sol.y[:, -1])
            pieces.append((S, S_next, sol.sol if dense else None))
        S = S_next
        if lam is None:
            break
        th, x, y, _, s = map(float, state)
        g, nx, ny = disc.gap_normal(x, y)
        tang = math.cos(th) * nx + math.sin(th) * ny
        contacts.append(Contact("body", S, s, x, y, lam, (nx, ny), tang))
        res_contact += [g, tang]
        cx, cy = cx + lam * nx, cy + lam * ny
    th, x, y, mu_end, s_end = map(float, state)
    fx, fy = rod.fx, rod.fy
    if tip_contact:
        lam = float(u[-1])
        g, nx, ny = disc.gap_normal(x, y)
        tang = math.cos(th) * nx + math.sin(th) * ny
        contacts.append(Contact("tip", rod.l0, s_end, x, y, lam, (nx, ny), tang))
        res_contact.append(g)
        fx, fy = fx + lam * nx, fy + lam * ny
    r = [mu_end, n0x - rod.qx * rod.l0 - cx - fx, n0y - rod.qy * rod.l0 - cy - fy] + res_contact
    return Shot(np.array(r), tuple(contacts), (th, x, y, s_end), tuple(pieces))


def _scales(rod: Rod, kinds: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Scales of the unknowns and of the residuals (to O(1))."""
    m, f, l0 = rod.moment_scale, rod.force_scale, rod.l0
    us, rs = [m, f, f], [m, f, f]
    for _ in range(n_body(kinds)):
        us += [l0, f]
        rs += [l0, 1.0]
    if "tip" in kinds:
        us.append(f)
        rs.append(l0)
    return np.array(us), np.array(rs)


def _gap_rows(kinds: tuple[str, ...]) -> list[int]:
    """The residual rows that are gaps (their tolerance is what the disc's numbers resolve)."""
    nb = n_body(kinds)
    return [3 + 2 * i for i in range(nb)] + ([3 + 2 * nb] if "tip" in kinds else [])


# ------------------------------------------------------------------------------------------
# Newton
# ------------------------------------------------------------------------------------------


def _fd_jacobian(fun, z: np.ndarray, r: np.ndarray) -> np.ndarray:
    J = np.empty((r.size, z.size))
    for j in range(z.size):
        e = np.zeros(z.size)
        e[j] = FD_STEP
        J[:, j] = (fun(z + e) - r) / FD_STEP
    return J


def newton(fun, z0: np.ndarray, J0: np.ndarray | None = None, tol: np.ndarray | float = TOL,
           max_iter: int = 25) -> tuple[np.ndarray, np.ndarray] | None:
    """Newton on scaled unknowns until every ``|r_i| < tol_i``: Broyden updates of a
    finite-difference Jacobian (``J0`` if given), recomputed where the residual does not fall by
    half; ``None`` if it fails."""
    z = np.array(z0, float)
    r = fun(z)
    if not np.all(np.isfinite(r)):
        return None
    J = J0 if J0 is not None else _fd_jacobian(fun, z, r)
    fresh = J0 is None
    for _ in range(max_iter):
        nr = float(np.max(np.abs(r)))
        if not np.all(np.isfinite(J)):
            return None
        if np.all(np.abs(r) < tol):
            return z, J
        try:
            dz = np.linalg.solve(J, -r)
        except np.linalg.LinAlgError:
            if fresh:
                return None
            J, fresh = _fd_jacobian(fun, z, r), True
            continue
        if np.max(np.abs(dz)) > 0.5:  # a step beyond the path's reach: damp it
            dz *= 0.5 / np.max(np.abs(dz))
        r_new = fun(z + dz)
        # a step must halve the residual, or keep it near the tolerance (the integrator's noise)
        ok = bool(np.all(np.isfinite(r_new))) and np.max(np.abs(r_new)) < max(0.5 * nr, 10 * np.max(tol))
        if not ok and not fresh:
            J, fresh = _fd_jacobian(fun, z, r), True
            continue
        if not ok:
            # a fresh Jacobian and still no decrease: backtrack once or twice, then give up
            for t in (0.5, 0.25, 0.125):
                r_try = fun(z + t * dz)
                if np.all(np.isfinite(r_try)) and np.max(np.abs(r_try)) < nr:
                    dz, r_new, ok = t * dz, r_try, True
                    break
            if not ok:
                return None
        J = J + np.outer(r_new - r - J @ dz, dz) / float(dz @ dz)
        z, r, fresh = z + dz, r_new, False
    return None


def solve_state(rod: Rod, t: float, p: float, disc: Circle, kinds: tuple[str, ...], guess: np.ndarray,
                J0: np.ndarray | None = None) -> tuple[State, np.ndarray] | None:
    """The state of the contact set ``kinds`` at pressure ``p`` from ``guess``; ``None`` if Newton fails."""
    us, rs = _scales(rod, kinds)
    tol = np.full(rs.size, TOL)
    tol[_gap_rows(kinds)] = max(TOL, 8 * np.finfo(float).eps * max(abs(disc.xc), abs(disc.yc), disc.r) / rod.l0)

    def fun(z):
        try:
            return shoot(rod, p, disc, kinds, z * us).residual / rs
        except ReferenceFailure:  # the integration failed: no residual there
            return np.full(rs.size, np.inf)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        out = newton(fun, np.asarray(guess, float) / us, J0, tol)
    if out is None:
        return None
    z, J = out
    return make_state(rod, t, p, disc, kinds, z * us), J


def make_state(rod: Rod, t: float, p: float, disc: Circle, kinds: tuple[str, ...], u: np.ndarray) -> State:
    """The :class:`State` of the unknowns ``u`` (one more integration, with dense output)."""
    shot = shoot(rod, p, disc, kinds, u, dense=True)
    g, s_min, beside = _gap_elsewhere(rod, disc, shot)
    return State(t, p, disc, kinds, np.array(u, float), shot.contacts, shot.tip, g, s_min, beside)


def _gap_elsewhere(rod: Rod, disc: Circle, shot: Shot) -> tuple[float, float, float]:
    """The smallest gap of the rod away from its contacts and where (the sampled gap's local minima,
    and the ends, refined on the dense output), and the smallest sampled gap beside a contact
    (within two samples of it: negative where the rod crosses the disc at the contact)."""
    contact_s = [c.s_ref for c in shot.contacts]
    best = (math.inf, math.nan)
    beside = math.inf
    for a, b, sol in shot.pieces:
        lo, hi = min(a, b), min(max(a, b), rod.l0)
        if hi <= lo:
            continue
        S = np.linspace(lo, hi, SAMPLES)
        Y = sol(S)
        g = disc.gaps(Y[1], Y[2])
        window = 2.5 * (hi - lo) / (SAMPLES - 1)
        near = np.zeros(SAMPLES, bool)
        at = np.zeros(SAMPLES, bool)
        for sc in contact_s:
            near |= np.abs(S - sc) <= window
            at |= np.abs(S - sc) <= 1e-9 * rod.l0
        if np.any(near & ~at):
            beside = min(beside, float(np.min(g[near & ~at])))

        def gap_at(x, sol=sol):
            st = sol(x)
            return float(disc.gaps(np.array([st[1]]), np.array([st[2]]))[0])

        ends = [i for i in (0, SAMPLES - 1) if g[i] < g[1 if i == 0 else SAMPLES - 2]]
        inner = [i for i in range(1, SAMPLES - 1) if g[i] <= g[i - 1] and g[i] <= g[i + 1]]
        for i in ends + inner:
            if near[i] or S[i] <= 1e-9 * rod.l0:  # a contact's own minimum; the clamp cannot move
                continue
            s_c, g_c = float(S[i]), float(g[i])
            if 0 < i < SAMPLES - 1:
                m = minimize_scalar(gap_at, bounds=(S[i - 1], S[i + 1]), method="bounded",
                                    options={"xatol": 1e-10 * rod.l0})
                s_c, g_c = float(m.x), float(m.fun)
            if g_c < best[0]:
                best = (g_c, s_c)
    return best[0], best[1], beside


# ------------------------------------------------------------------------------------------
# checks and events
# ------------------------------------------------------------------------------------------


def indicators(rod: Rod, st: State) -> dict[str, float]:
    """Every quantity that must stay ≥ 0 for ``st`` to be a valid state of its contact set (scaled):
    ``lam<i>`` the forces, ``end<i>`` a body contact inside the rod, ``roll`` a tip contact heading
    into the disc, ``gap`` no other point inside the disc, ``cross`` the rod outside the disc beside
    its contacts."""
    f, l0 = rod.force_scale, rod.l0
    out: dict[str, float] = {}
    for i, c in enumerate(st.contacts):
        out[f"lam{i}"] = c.force / f
        if c.kind == "body":
            out[f"end{i}"] = (l0 - c.s_ref) / l0
        else:
            out["roll"] = -c.tangency
    out["gap"] = st.min_gap / l0 if math.isfinite(st.min_gap) else 1.0
    out["cross"] = st.beside_gap / l0 if math.isfinite(st.beside_gap) else 1.0
    return out


def violated(rod: Rod, st: State) -> list[str]:
    return [k for k, v in indicators(rod, st).items() if v < -TOL_CHECK]


def _transition(rod: Rod, st: State, what: str) -> tuple[tuple[str, ...], np.ndarray]:
    """The contact set and unknowns just past the event ``what`` at the state ``st`` (at the event)."""
    nb = n_body(st.kinds)
    body = [(float(st.u[3 + 2 * i]), float(st.u[4 + 2 * i])) for i in range(nb)]
    tip = float(st.u[-1]) if "tip" in st.kinds else None
    if what.startswith("lam"):
        i = int(what[3:])
        if i < nb:
            body.pop(i)
        else:
            tip = None
    elif what.startswith("end"):
        i = int(what[3:])
        if tip is not None:
            raise ReferenceFailure("a body contact reaches a tip that already touches")
        tip = body.pop(i)[1]
    elif what == "roll":
        body.append((rod.l0, float(tip)))
        tip = None
    elif what == "gap":
        s_new = st.min_gap_s
        if s_new >= rod.l0 * (1 - 1e-9):
            if tip is not None:
                raise ReferenceFailure("a new contact at a tip that already touches")
            tip = 0.0
        else:
            body.append((s_new, 0.0))
            body.sort()
    else:  # "cross": the rod wraps the disc beside a point contact (an arc contact)
        raise ReferenceFailure(f"the rod crosses the disc beside a contact at t = {st.t:.10g} (an arc contact, not modelled)")
    kinds = ("body",) * len(body) + (("tip",) if tip is not None else ())
    u = list(st.u[:3]) + [v for b in body for v in b] + ([tip] if tip is not None else [])
    return kinds, np.array(u)


Setting = Callable[[float], tuple[float, Circle]]  # t → (pressure, disc)


def _solve_at(rod: Rod, setting: Setting, t: float, kinds, guess, J0=None):
    p, disc = setting(t)
    return solve_state(rod, t, p, disc, kinds, guess, J0)


def _locate(rod: Rod, setting: Setting, a: State, b_t: float, what: str) -> State:
    """The state where the indicator ``what`` of ``a``'s contact set crosses zero between ``a.t``
    and ``b_t`` (brentq; each state continued from the nearest one found)."""
    # the root of ``indicator + TOL_CHECK/2``: positive at every valid state, negative past the event
    if indicators(rod, a)[what] + TOL_CHECK / 2 <= 0:
        return a  # the event is where the path stands (a contact just made or just lost)
    known = [a]

    def ind(t):
        near = min(known, key=lambda s: abs(s.t - t))
        out = _solve_at(rod, setting, t, a.kinds, near.u)
        if out is None:
            raise ReferenceFailure(f"lost the state at t = {t:.10g} while locating an event")
        known.append(out[0])
        return indicators(rod, out[0])[what] + TOL_CHECK / 2

    span = abs(b_t - a.t)
    t_ev = brentq(ind, a.t, b_t, xtol=max(1e-12, 1e-11 * span), rtol=1e-14)
    near = min(known, key=lambda s: abs(s.t - t_ev))
    out = _solve_at(rod, setting, t_ev, a.kinds, near.u)
    if out is None:
        raise ReferenceFailure("lost the state at the event")
    return out[0]


def start_state(rod: Rod, setting: Setting, t0: float) -> State:
    """The free state at ``t0`` (in practice the unpressurised rod under its dead loads), found by
    a ramp of the dead loads from the straight rod; it must touch nothing."""
    p, disc = setting(t0)
    mu0, J = 0.0, None
    for lam in np.linspace(0.0, 1.0, 9)[1:]:
        r = replace(rod, fx=lam * rod.fx, fy=lam * rod.fy, qx=lam * rod.qx, qy=lam * rod.qy)
        out = solve_state(r, t0, p, disc, (), np.array([mu0, r.fx + r.qx * r.l0, r.fy + r.qy * r.l0]), J)
        if out is None:
            raise ReferenceFailure("could not solve the free rod at the start")
        st, J = out
        mu0 = st.base_moment
    if st.min_gap <= 0:
        raise ReferenceFailure("the disc overlaps the rod at the start")
    return st


def follow(rod: Rod, setting: Setting, start: State, t_end: float, *, max_step: float,
           min_step: float | None = None, on_state: Callable[[State], bool] | None = None,
           max_events: int = 50) -> list[State]:
    """Follow the loading path from ``start`` to ``t_end``; every accepted state, in order.

    ``max_step`` is the largest step in ``t``; a step that fails is halved down to ``min_step``
    (default 1e-6 of the path), then :class:`FoldError`. ``on_state`` may end the path early by
    returning ``True``.
    """
    span = t_end - start.t
    if span == 0:
        return [start]
    sign = 1.0 if span > 0 else -1.0
    h_min = min_step if min_step is not None else 1e-6 * abs(span)
    cur, prev, J = start, None, None
    states = [start]
    h = max_step
    events = 0
    while sign * (t_end - cur.t) > 1e-15 * max(1.0, abs(t_end)):
        t_next = cur.t + sign * min(h, abs(t_end - cur.t))
        guess = cur.u
        if prev is not None and prev.kinds == cur.kinds and prev.t != cur.t:
            guess = cur.u + (cur.u - prev.u) * (t_next - cur.t) / (cur.t - prev.t)
        out = _solve_at(rod, setting, t_next, cur.kinds, guess, J if prev is not None and prev.kinds == cur.kinds else None)
        if out is None and guess is not cur.u:
            out = _solve_at(rod, setting, t_next, cur.kinds, cur.u)
        if out is None or _jumped(rod, cur, out[0]):
            if h / 2 < h_min:
                raise FoldError(f"no state past t = {cur.t:.10g} (the branch folds)", cur)
            h /= 2
            continue
        nxt, J_next = out
        bad = violated(rod, nxt)
        if bad:
            events += 1
            if events > max_events:
                raise ReferenceFailure("too many contact events")
            ev_state, what = _earliest(rod, setting, cur, nxt.t, bad)
            kinds, u = _transition(rod, ev_state, what)
            new = _solve_at(rod, setting, ev_state.t, kinds, u)
            if new is None:
                raise ReferenceFailure(f"no state after the event {what} at t = {ev_state.t:.10g}")
            cur = replace(new[0], notes=cur.notes + (f"{what} at t = {ev_state.t:.10g}",))
            prev, J = None, None
            states.append(cur)
            h = max_step
            if on_state is not None and on_state(cur):
                break
            continue
        prev, cur, J = cur, replace(nxt, notes=cur.notes), J_next
        states.append(cur)
        h = min(max_step, 2 * h)
        if on_state is not None and on_state(cur):
            break
    return states


def _earliest(rod: Rod, setting: Setting, cur: State, t_bad: float, bad: Iterable[str]) -> tuple[State, str]:
    best = None
    for w in bad:
        ev = _locate(rod, setting, cur, t_bad, w)
        if best is None or abs(ev.t - cur.t) < abs(best[0].t - cur.t):
            best = (ev, w)
    assert best is not None
    return best


def _jumped(rod: Rod, a: State, b: State) -> bool:
    """A step that turned the tip by more than 0.2 rad is refined (another branch, perhaps)."""
    return abs(b.tip[0] - a.tip[0]) > 0.2


# ------------------------------------------------------------------------------------------
# one actuator among one disc, on its loading path
# ------------------------------------------------------------------------------------------


def contact_reference(pressure: float, disc: Circle, rod: Rod = PAPER_ROD, *, step: float = 1000.0,
                      start: State | None = None) -> State:
    """The state the loading path reaches at ``pressure`` [Pa]: the dead loads at zero pressure,
    then the pressure raised in steps of at most ``step`` Pa (from ``start``, if given)."""
    def setting(t):
        return t, disc

    st = start if start is not None else start_state(rod, setting, 0.0)
    return follow(rod, setting, st, pressure, max_step=step)[-1]


def contact_sweep(pressures: Iterable[float], disc: Circle, rod: Rod = PAPER_ROD, *, step: float = 1000.0
                  ) -> list[State]:
    """The states at each of ``pressures`` (increasing), each continued from the one before."""
    out, st = [], None
    for p in pressures:
        st = contact_reference(p, disc, rod, step=step, start=st)
        out.append(st)
    return out


# ------------------------------------------------------------------------------------------
# the frictionless radial grasp: pull test and holding force
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PullSample:
    """One state of the pull: the object's travel ``delta`` [m], the fingers' axial resistance [N]
    and the finger's state."""

    delta: float
    resistance: float
    state: State


@dataclass(frozen=True)
class HoldReference:
    """The reference's holding force [N] (``max R``), where it is (``delta``, the state there) and
    the pull samples; ``fold`` when the path ended at a fold before the object was free."""

    pressure: float
    holding_force: float
    delta: float
    state: State
    grasp_state: State
    pull: tuple[PullSample, ...]
    fold: bool
    notes: tuple[str, ...]


def resistance(st: State, fingers: int) -> float:
    """``R = N·Σ λ_i·ν_ix``: the fingers' axial force on the object, up the axis [N]."""
    return fingers * float(sum(c.force * c.normal[0] for c in st.contacts))


def grasp_reference(pressure: float, *, fingers: int = 3, base_radius: float = 0.1, radius: float = 0.075,
                    depth: float | None = None, rod: Rod = PAPER_ROD, pressure_step: float = 1000.0,
                    pull_step: float = 2e-3, max_travel: float | None = None) -> HoldReference:
    """The frictionless holding force of ``fingers`` fingers on ``base_radius`` around a sphere of
    ``radius`` (centre ``depth`` below the base plane, default ``radius``), at ``pressure`` [Pa].

    The pressure is ramped from 0 with the object at its place, then the object is pulled down
    the axis in steps of at most ``pull_step`` until no finger touches it and it is past the
    finger, or the path folds; ``max R`` is bracketed by the samples and located by golden section
    to :data:`HOLD_TOL` in ``δ``, each state continued from the nearest sample.
    """
    d0 = radius if depth is None else depth
    disc0 = Circle(d0, base_radius, radius)
    grasp_state = contact_reference(pressure, disc0, rod, step=pressure_step)
    notes = list(grasp_state.notes)
    limit = max_travel if max_travel is not None else rod.l0 + 2 * radius

    def setting(t):
        return pressure, disc0.moved(t)

    st0 = replace(grasp_state, t=0.0)
    samples: list[State] = [st0]

    def done(st: State) -> bool:
        samples.append(st)
        # free and past the finger: the object's top below every point of the rod
        return not st.contacts and st.disc.xc - radius > _rod_max_x(rod, st)

    fold = False
    start = st0
    if not st0.contacts:
        # the fingers do not move until the object touches them: carry it to just before that
        travel = _travel_to_touch(rod, st0, radius)
        if travel is None:
            return HoldReference(pressure, 0.0, 0.0, st0, grasp_state, (PullSample(0.0, 0.0, st0),), False,
                                 tuple(notes + ["nothing of the finger lies under the object"]))
        jump = max(0.0, travel - 0.5 * pull_step)
        start = make_state(rod, jump, pressure, disc0.moved(jump), (), st0.u)
        samples.append(start)
    try:
        follow(rod, setting, start, limit, max_step=pull_step, min_step=1e-7, on_state=done)
    except FoldError as exc:
        fold = True
        notes.append(f"the pull folds at δ = {exc.last.t * 1e3:.6g} mm")
    except ReferenceFailure as exc:  # the path ends; what came before it stands
        fold = True
        notes.append(f"the pull ends at δ = {samples[-1].t * 1e3:.6g} mm: {exc}")
    R = np.array([resistance(s, fingers) for s in samples])
    k = int(np.argmax(R))
    best = samples[k]
    if 0 < k < len(samples) - 1:
        best = _refine_max(rod, setting, samples[k - 1], samples[k], samples[k + 1], fingers)
    elif k == 0:
        notes.append("the largest resistance is at the start of the pull")
    else:
        notes.append("the largest resistance is at the end of the pull" + (" (the fold)" if fold else ""))
    pull = tuple(PullSample(s.t, resistance(s, fingers), s) for s in samples)
    return HoldReference(pressure, resistance(best, fingers), best.t, best, grasp_state, pull, fold, tuple(notes))


def _rod_max_x(rod: Rod, st: State) -> float:
    shot = shoot(rod, st.pressure, st.disc, st.kinds, st.u, dense=True)
    xs = [sol(np.linspace(min(a, b), min(max(a, b), rod.l0), 200))[1] for a, b, sol in shot.pieces]
    return float(max(np.max(x) for x in xs))


def _travel_to_touch(rod: Rod, st: State, radius: float) -> float | None:
    """How far the object moves down the axis before its surface meets the free rod (``None``
    if no point of the rod lies under it): sampled on the dense output, refined by brentq."""
    shot = shoot(rod, st.pressure, st.disc, st.kinds, st.u, dense=True)
    best = None
    b = st.disc.yc
    for a, e, sol in shot.pieces:
        S = np.linspace(a, e, 4001)
        Y = sol(S)
        x, y = Y[1], Y[2]
        under = np.abs(y - b) < radius
        if not np.any(under):
            continue
        ahead = np.full_like(x, np.inf)
        ahead[under] = x[under] - (st.disc.xc + np.sqrt(radius**2 - (y[under] - b) ** 2))
        ok = ahead >= 0
        if not np.any(ok):
            continue
        i = int(np.argmin(np.where(ok, ahead, np.inf)))
        val = float(ahead[i])
        best = val if best is None else min(best, val)
    return best


def _refine_max(rod: Rod, setting: Setting, a: State, m: State, b: State, fingers: int) -> State:
    """The state of largest resistance between ``a`` and ``b`` (``m`` between them is larger than
    both), by golden section to :data:`HOLD_TOL` in ``δ``. Each state is followed from the nearest
    known one before it (:func:`follow`, so a contact event inside the bracket is taken)."""
    known = [a, m, b]

    def R_at(t: float) -> float:
        base = max((s for s in known if s.t <= t), key=lambda s: s.t)
        st = base if base.t == t else follow(rod, setting, base, t, max_step=max(t - base.t, 1e-9))[-1]
        known.append(st)
        return resistance(st, fingers)

    g = (math.sqrt(5) - 1) / 2
    lo, hi = a.t, b.t
    x1, x2 = hi - g * (hi - lo), lo + g * (hi - lo)
    f1, f2 = R_at(x1), R_at(x2)
    while hi - lo > HOLD_TOL:
        if f1 >= f2:
            hi, x2, f2 = x2, x1, f1
            x1 = hi - g * (hi - lo)
            f1 = R_at(x1)
        else:
            lo, x1, f1 = x1, x2, f2
            x2 = lo + g * (hi - lo)
            f2 = R_at(x2)
    return max(known, key=lambda s: resistance(s, fingers))


__all__ = ["Rod", "PAPER_ROD", "Circle", "Contact", "State", "Shot", "ReferenceFailure", "FoldError", "shoot",
           "solve_state", "make_state", "follow", "start_state", "contact_reference", "contact_sweep",
           "grasp_reference", "HoldReference", "PullSample", "resistance", "indicators"]
