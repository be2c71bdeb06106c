"""The paper's elliptic-integral form (paper §3; docs/model.md) in CasADi, for tip loads.

With a resultant tip force ``F`` at direction ``ψ`` and ``κ_t = M_p/EI``, the first integral is
``κ² = C + (4F/EI) sin²u`` with ``u = (ϑ − ψ)/2`` and ``C = κ_t² + (2F/EI)(cos(θ_t − ψ) − 1)``.

* ``C > 0`` (non-inflectional, κ > 0 throughout), integrated in ``u`` over ``[u0, u_t]``:
  ``s = (2/√C) F``, ``S = EA/(EA+F_p+F)·(2/√C) Π(n)``, ``∫cos(ϑ−ψ)ds = (2/√C)(F − 2D)`` with
  ``m = −4F/(EI·C)``, ``n = 2F/(EA+F+F_p)`` and ``D = (F − E)/m`` taken directly, and
  ``∫sin(ϑ−ψ)ds = 4(sin²u_t − sin²u0)/(κ_t + κ0)``. Nothing divides by ``F``, so the ``F → 0``
  limit (the pure-pressure arc) is exact.
* ``C < 0`` (inflectional), the substitution ``cos u = k sin φ``, ``k² = 1 + C·EI/(4F)``, gives
  ``κ = 2k√(F/EI) cos φ``: the curvature changes sign where φ passes π/2, and the integrands in φ
  are smooth through the inflection. ``φ`` at each end follows from ``sin φ = cos u/k`` and
  ``cos φ = κ/(2k√(F/EI))``; the sign of the base curvature picks the branch (``base_sign``:
  +1 is the paper's type 1 when κ_t > 0, −1 its type 2).

The unknown tip angle solves ``S(θ_t) = l0``; contact adds the plane's reaction ``R`` and
``y_t = Δy``. The elliptic integrals are Gauss–Legendre quadratures
(:mod:`usba_ctrl.model.elliptic_integrals`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..compiled import FastFunction, numeric
from ..errors import ConvergenceError
from .actuator import Actuator
from .elliptic_integrals import NODES, integrals
from .equilibrium import Condition, Equilibrium

N_CURVE = 101


def _pieces(th_t, F, psi, fp, mp, ei, ea, base_sign: int, frac=1.0, nodes: int = NODES, family: str | None = None):
    """Symbolic ``(S, s, x, y, θ, valid, C)`` of the section at fraction ``frac`` of the parameter range.

    ``family`` ``"a"`` (``C > 0``) or ``"b"`` (``C < 0``) builds that family alone, whose ``valid``
    then also says whether the state is in it; ``None`` selects by the sign of ``C``.
    """
    kt = mp / ei
    u0 = -psi / 2
    ut = (th_t - psi) / 2
    C = kt**2 + (2 * F / ei) * (ca.cos(th_t - psi) - 1)
    ncar = 2 * F / (ea + F + fp)
    fac = ea / (ea + fp + F)
    args = (C, F, psi, kt, u0, ut, ei, ncar, fac, base_sign, frac, nodes)
    if family == "a":
        S, s, xs, ys, th, valid = _family_a(*args)
    elif family == "b":
        S, s, xs, ys, th, valid = _family_b(*args)
    else:
        fam_a = C > 0
        S, s, xs, ys, th, valid = (ca.if_else(fam_a, a, b) for a, b in zip(_family_a(*args), _family_b(*args)))
    x = ca.cos(psi) * xs - ca.sin(psi) * ys
    y = ca.sin(psi) * xs + ca.cos(psi) * ys
    return S, s, x, y, th, valid, C


# Each family gets benign inputs where it is not selected: a NaN there would leak into the
# derivative of if_else (0·NaN).
def _family_a(C, F, psi, kt, u0, ut, ei, ncar, fac, base_sign, frac, nodes):
    """``C > 0`` (non-inflectional), integrated in ``u``: ``(S, s, x', y', θ, valid)`` in the load's frame."""
    Ca = ca.if_else(C > 0, C, 1.0)
    a = ca.sqrt(Ca)
    m = -4 * F / (ei * Ca)
    u_end = u0 + frac * (ut - u0)
    Fa, _, Pa, Da = integrals(u0, u_end, m, ncar, nodes=nodes)
    k0a = ca.sqrt(ca.fmax(Ca + (4 * F / ei) * ca.sin(u0) ** 2, 0))
    k_end_a = ca.sqrt(ca.fmax(Ca + (4 * F / ei) * ca.sin(u_end) ** 2, 0))
    sA = 2 / a * Fa
    SA = fac * 2 / a * Pa
    xsA = 2 / a * (Fa - 2 * Da)
    ysA = 4 * (ca.sin(u_end) ** 2 - ca.sin(u0) ** 2) / (k_end_a + k0a)
    thA = psi + 2 * u_end
    validA = ca.logic_and(C > 0, ca.logic_and(ut > u0, base_sign > 0))
    return SA, sA, xsA, ysA, thA, validA


def _family_b(C, F, psi, kt, u0, ut, ei, ncar, fac, base_sign, frac, nodes):
    """``C < 0`` (inflectional), integrated in ``φ``: ``(S, s, x', y', θ, valid)`` in the load's frame."""
    Cb = ca.if_else(C < 0, C, -1.0)
    Fb = ca.if_else(C < 0, F, 1.0)
    root = ca.sqrt(Fb / ei)
    k2 = ca.fmin(ca.fmax(1 + Cb * ei / (4 * Fb), 1e-30), 1 - 1e-16)
    k = ca.sqrt(k2)
    sig = ca.sign(ca.sin(u0))
    k0sq_raw = Cb + (4 * Fb / ei) * ca.sin(u0) ** 2
    k0sq = ca.fmax(k0sq_raw, 0)
    phi_t = ca.atan2(ca.cos(ut), kt / (2 * root))
    phi_0 = ca.atan2(ca.cos(u0), base_sign * ca.sqrt(k0sq) / (2 * root))
    if base_sign < 0:
        phi_0 = ca.if_else(sig * phi_0 < 0, phi_0 + sig * 2 * math.pi, phi_0)
    phi_end = phi_0 + frac * (phi_t - phi_0)
    nprime = -ncar * k2 / (1 - ncar)
    Fbi, _, Pbi, Dbi = integrals(phi_0, phi_end, k2, nprime, nodes=nodes)
    r = 1 / root
    sB = -sig * r * Fbi
    SB = -sig * fac / (1 - ncar) * r * Pbi
    xsB = -sig * r * (2 * k2 * Dbi - Fbi)
    ysB = 2 * k * r * (ca.cos(phi_end) - ca.cos(phi_0))
    thB = psi + 2 * sig * ca.acos(ca.fmin(ca.fmax(k * ca.sin(phi_end), -1), 1))
    ordered = (phi_0 - phi_t) * sig > 0
    validB = ca.logic_and(ca.logic_and(C < 0, k0sq_raw >= 0), ca.logic_and(sig * ca.sin(ut) > 0, ordered))
    return SB, sB, xsB, ysB, thB, validB


def _load(u, p, contact: bool):
    """Resultant tip force magnitude and direction from the dead load and, in contact, ``R``."""
    fx, fy = p[6], p[7]
    if not contact:
        return ca.sqrt(fx**2 + fy**2), ca.atan2(fy, fx)
    R = u[1]
    return ca.sqrt(fx**2 + (fy - R) ** 2), ca.atan2(fy - R, fx)


def symbolic_state(u, p, contact: bool, base_sign: int, pure_contact: bool = False, nodes: int = NODES, frac=1.0,
                   family: str | None = None):
    """Symbolic ``(S, s, x, y, θ, valid, C)`` at fraction ``frac`` of the arc, for unknowns ``u``.

    ``u = [θ_t]`` (free) or ``[θ_t, R]`` (contact); ``p`` as for :func:`elliptic_function`;
    ``family`` as for :func:`_pieces`.
    """
    F, psi = (u[1], -math.pi / 2 + 0 * u[1]) if pure_contact else _load(u, p, contact)
    return _pieces(u[0], F, psi, p[1], p[2], p[3], p[4], base_sign, frac, nodes, family)


# p = [l0, fp, mp, ei, ea, |F_dead| (unused), fx, fy, dy]
@functools.cache
def elliptic_function(contact: bool, base_sign: int, pure_contact: bool = False, nodes: int = NODES) -> ca.Function:
    """``(u, p) → (r, J, out)``: residual, its Jacobian and ``[S, s, x, y, θ_t, valid, C]``.

    Free: ``u = [θ_t]``, ``r = [S − l0]``. Contact: ``u = [θ_t, R]``, ``r = [S − l0, y − Δy]``.
    ``pure_contact`` (no dead load) uses ``F = R``, ``ψ = −π/2`` exactly, smooth at ``R = 0``.
    ``nodes`` sets the quadrature (fewer give a cheap, rougher residual for the particle swarm).
    """
    u = ca.SX.sym("u", 2 if contact else 1)
    p = ca.SX.sym("p", 9)
    S, s, x, y, th, valid, C = symbolic_state(u, p, contact, base_sign, pure_contact, nodes)
    r = ca.vertcat(S - p[0], y - p[8]) if contact else S - p[0]
    out = ca.vertcat(S, s, x, y, th, valid, C)
    return ca.Function("elliptic", [u, p], [r, ca.jacobian(r, u), out], ["u", "p"], ["r", "J", "out"])


@functools.cache
def elliptic_curve_function(contact: bool, base_sign: int, pure_contact: bool = False, n: int = N_CURVE) -> ca.Function:
    """``(u, p) → n × 5`` nodes ``[S, s, x, y, θ]`` from base to tip."""
    u = ca.SX.sym("u", 2 if contact else 1)
    p = ca.SX.sym("p", 9)
    frac = ca.SX.sym("frac")
    S, s, x, y, th, _, _ = symbolic_state(u, p, contact, base_sign, pure_contact, frac=frac)
    one = ca.Function("node", [u, p, frac], [ca.horzcat(S, s, x, y, th)])
    fr = np.linspace(0.0, 1.0, n)
    rows = [one(u, p, f) for f in fr]
    return ca.Function("elliptic_curve", [u, p], [ca.vertcat(*rows)])


def elliptic_params(act: Actuator, cond: Condition, pressure: float | None = None) -> np.ndarray:
    """The numeric ``p`` of the elliptic functions (pressure effects applied)."""
    P = cond.pressure if pressure is None else pressure
    p_eff, ei = effective_pressure_and_ei(act, P)
    fx, fy = dead_tip_force(act, cond)
    dy = 0.0 if cond.contact_dy is None else cond.contact_dy
    return np.array([act.l0, p_eff * act.a_in, p_eff * act.a_in * act.e0, ei, act.ea, math.hypot(fx, fy), fx, fy, dy])


def dead_tip_force(act: Actuator, cond: Condition) -> tuple[float, float]:
    """The dead tip force [N]: the logged load plus ``tip_weight`` along the in-plane gravity direction."""
    fx, fy = cond.tip_force
    w_tip = act.effects.get("tip_weight", {}).get("w_tip", 0.0) if cond.gravity_dir is not None else 0.0
    if w_tip:
        fx, fy = fx + w_tip * math.cos(cond.gravity_dir), fy + w_tip * math.sin(cond.gravity_dir)
    return fx, fy


def _pure_contact(act: Actuator, cond: Condition) -> bool:
    """A contact row with no dead tip force at all (the plane's reaction is the only tip load)."""
    return cond.contact_dy is not None and dead_tip_force(act, cond) == (0.0, 0.0)


def effective_pressure_and_ei(act: Actuator, P: float) -> tuple[float, float]:
    """Driving pressure and bending stiffness after the pressure effects (threshold, stiffening)."""
    p_eff, ei = P, act.ei
    if "pressure_threshold" in act.effects:
        p_eff = max(P - act.effects["pressure_threshold"]["p0"], 0.0)
    if "pressure_stiffening" in act.effects:
        ei = act.ei * (1 + act.effects["pressure_stiffening"]["beta"] * P)
    return p_eff, ei


@dataclass(frozen=True)
class EllipticSolution:
    """A root of the elliptic equations."""

    u: tuple[float, ...]
    out: tuple[float, ...]
    iterations: int
    residual: float


@functools.cache
def warm_function(contact: bool, base_sign: int, pure: bool = False) -> ca.Function:
    """``(u0, p) → (u, out)``: a whole Newton solve in one CasADi call (``fast_newton``).

    For warm starts along sweeps; the caller checks the residual and validity of the answer. The
    equations are built in MX, where each quadrature rule is a handful of vector operations, so
    the generated C is about 100 kB and compiles in about a second (:func:`warm_call`); in SX
    every node would be unrolled. The numbers are those of :func:`elliptic_function`.
    """
    u = ca.MX.sym("u", 2 if contact else 1)
    p = ca.MX.sym("p", 9)
    S, s, x, y, th, valid, C = symbolic_state(u, p, contact, base_sign, pure, NODES)
    r = ca.vertcat(S - p[0], y - p[8]) if contact else S - p[0]
    out = ca.Function("elliptic_out", [u, p], [ca.vertcat(S, s, x, y, th, valid, C)])
    rf = ca.rootfinder("elliptic_rf", "fast_newton", ca.Function("g", [u, p], [r]),
                       {"abstolStep": 1e-16, "max_iter": 30, "error_on_fail": False})
    u0 = ca.MX.sym("u0", u.size1())
    pp = ca.MX.sym("p", 9)
    us = rf(u0, pp)
    return ca.Function("elliptic_warm", [u0, pp], [us, out(us, pp)])


@functools.cache
def family_warm_function(contact: bool, base_sign: int, pure: bool, family: str, max_iter: int = 30) -> ca.Function:
    """:func:`warm_function` on one shape family alone (``"a"``: ``C > 0``, ``"b"``: ``C < 0``).

    With that family's quadrature only, it does half the arithmetic of the general form (which
    evaluates both): 1.6-1.8 times faster once compiled. In MX like :func:`warm_function`, it
    compiles in about a second (in SX, two to four times longer, for 10 % more speed). Its
    ``valid`` output also says whether the root lies in the family.
    """
    u = ca.MX.sym("u", 2 if contact else 1)
    p = ca.MX.sym("p", 9)
    S, s, x, y, th, valid, C = symbolic_state(u, p, contact, base_sign, pure, NODES, family=family)
    r = ca.vertcat(S - p[0], y - p[8]) if contact else S - p[0]
    rf = ca.rootfinder("elliptic_family_rf", "fast_newton", ca.Function("g", [u, p], [r]),
                       {"abstolStep": 1e-16, "max_iter": max_iter, "error_on_fail": False})
    out = ca.Function("elliptic_family_out", [u, p], [ca.vertcat(S, s, x, y, th, valid, C)])
    u0, pp = ca.MX.sym("u0", u.size1()), ca.MX.sym("p", 9)
    us = rf(u0, pp)
    return ca.Function("elliptic_family_warm", [u0, pp], [us, out(us, pp)])


def first_integral(u, p, contact: bool, pure: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """``C = κ_t² + (2F/EI)(cos(θ_t − ψ) − 1)`` at unknowns ``u`` and its scale ``κ_t² + 4F/EI``
    (the range of ``κ²`` along the arc); ``p`` as for :func:`elliptic_function` (numpy).

    Vectorised: ``u`` of shape ``(unknowns, n)`` and ``p`` of ``(9, n)`` give ``n`` values.
    """
    u, p = np.asarray(u, float), np.asarray(p, float)
    fx, fy = p[6], p[7]
    if contact:
        fx, fy = (0.0 * u[1], -u[1]) if pure else (fx, fy - u[1])
    F, kt2 = np.hypot(fx, fy), (p[2] / p[3]) ** 2
    return kt2 + 2 * F / p[3] * (np.cos(u[0] - np.arctan2(fy, fx)) - 1), kt2 + 4 * F / p[3]


def family_of(u, p, contact: bool, pure: bool = False):
    """The shape family (``"a"`` or ``"b"``) of unknowns ``u`` by the sign of :func:`first_integral`.

    Vectorised like it: an array of families for arrays, a string for one state.
    """
    family = np.where(first_integral(u, p, contact, pure)[0] > 0, "a", "b")
    return str(family) if family.ndim == 0 else family


def warm_call(contact: bool, base_sign: int, pure: bool, family: str | None = None) -> FastFunction:
    """:func:`warm_function` (or, given ``family``, :func:`family_warm_function`) compiled and
    called through buffers (:func:`usba_ctrl.compiled.numeric`)."""
    if family is None:
        return numeric(warm_function, contact, base_sign, pure)
    return numeric(family_warm_function, contact, base_sign, pure, family)


def warm_solve(act: Actuator, cond: Condition, u0, base_sign: int, p: np.ndarray | None = None) -> EllipticSolution | None:
    """One-call warm Newton solve; ``None`` if its answer is not a valid root.

    The family of ``u0`` is tried first on its own (:func:`family_warm_function`); where the root
    lies in the other family, the general form follows.
    """
    contact = cond.contact_dy is not None
    pure = _pure_contact(act, cond)
    p = elliptic_params(act, cond) if p is None else p
    u0 = np.asarray(u0, float)
    for family in (family_of(u0, p, contact, pure), None):
        u, out = warm_call(contact, base_sign, pure, family)(u0, p)
        u = u.ravel()
        out = out.ravel()
        res = abs(out[0] - act.l0) + (abs(out[3] - cond.contact_dy) if contact else 0.0)
        if np.isfinite(res) and res < 1e-12 and out[5] > 0.5:
            return EllipticSolution(tuple(u), tuple(out), 0, float(res))
    return None


def newton_elliptic(act: Actuator, cond: Condition, u0, base_sign: int, max_iter: int = 40) -> EllipticSolution:
    """Newton on the elliptic residual from ``u0``; raises :class:`ConvergenceError` on failure."""
    contact = cond.contact_dy is not None
    pure = _pure_contact(act, cond)
    p = elliptic_params(act, cond)
    fast = warm_solve(act, cond, u0, base_sign, p)
    if fast is not None:
        return fast
    fn = elliptic_function(contact, base_sign, pure)
    u = np.array(u0, dtype=float)
    du = np.full_like(u, np.inf)
    tol = np.array([1e-14, 1e-14][: u.size])
    for it in range(max_iter):
        r, J, out = fn(u, p)
        r = np.asarray(r).ravel()
        J = np.asarray(J)
        if np.all(np.abs(r) <= tol) or (it > 3 and np.all(np.abs(r) <= 1e3 * tol) and np.max(np.abs(du)) < 1e-13):
            out = np.asarray(out).ravel()
            if out[5] < 0.5:
                raise ConvergenceError("the elliptic root lies outside its shape family")
            return EllipticSolution(tuple(u), tuple(out), it, float(np.max(np.abs(r))))
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
            raise ConvergenceError("elliptic residual is not finite")
        try:
            du = np.linalg.solve(J, -r)
        except np.linalg.LinAlgError:
            raise ConvergenceError("singular elliptic Jacobian") from None
        if abs(du[0]) > 0.3:
            du = du * (0.3 / abs(du[0]))
        u = u + du
    raise ConvergenceError(f"elliptic Newton did not converge in {max_iter} iterations")


def refine_elliptic(act: Actuator, cond: Condition, eq: Equilibrium) -> Equilibrium:
    """Solve the elliptic equations on the branch of the rod state ``eq`` and return their state."""
    for name in act.effects:
        if name not in ("pressure_threshold", "pressure_stiffening", "self_weight", "tip_weight"):
            raise ConvergenceError(f"the elliptic form does not model {name}")
    # the sign of the base curvature (M_p + μ0)/EI, μ0 = −base_moment (not θ's first step, whose
    # sign differs where κ(0) is near zero and κ grows along the arc)
    p = elliptic_params(act, cond)
    kappa0 = p[2] - eq.base_moment
    base_sign = 1 if kappa0 >= 0 else -1
    contact = cond.contact_dy is not None
    u0 = (eq.tip_angle, eq.force) if contact else (eq.tip_angle,)
    try:
        try:
            sol = newton_elliptic(act, cond, u0, base_sign)
        except ConvergenceError:
            # at a base curvature this near zero both branches describe the shape: the other one,
            # if its root is the rod's state
            base_sign = -base_sign
            sol = newton_elliptic(act, cond, u0, base_sign)
            if abs(sol.out[4] - eq.tip_angle) > 1e-6 or math.hypot(sol.out[2] - eq.tip_x, sol.out[3] - eq.tip_y) > 1e-6:
                raise ConvergenceError("the elliptic Newton fails on the rod state's branch") from None
    except ConvergenceError as exc:
        C, scale = first_integral(u0, p, contact, _pure_contact(act, cond))
        if abs(C) < 1e-2 * scale:
            raise ConvergenceError(
                "the elliptic form cannot be solved at this state: it lies at the boundary of its two shape "
                f"families (first integral C = {C:.2g}, against {scale:.2g} for the arc's range), where its "
                "quadrature loses accuracy; --method rod solves it") from exc
        raise
    return equilibrium_from_elliptic(act, cond, sol, base_sign, eq.shape_type, eq.notes)


def equilibrium_from_elliptic(act: Actuator, cond: Condition, sol: EllipticSolution, base_sign: int,
                              shape_type: str, notes: tuple[str, ...] = ()) -> Equilibrium:
    """The :class:`Equilibrium` of an elliptic root, with its neutral-axis curve."""
    contact = cond.contact_dy is not None
    pure = _pure_contact(act, cond)
    p = elliptic_params(act, cond)
    nodes = np.asarray(elliptic_curve_function(contact, base_sign, pure)(np.array(sol.u), p))
    S, s, x, y, th = nodes.T
    _, s_t, x_t, y_t, th_t, _, _ = sol.out
    fx, fy = dead_tip_force(act, cond)
    R = sol.u[1] if contact else 0.0
    total = (fx, fy - R)
    mu0 = x_t * total[1] - y_t * total[0]
    return Equilibrium(
        condition=cond, tip_x=x_t, tip_y=y_t, tip_angle=th_t, length=s_t, shape_type=shape_type,
        s_ref=S, x=x, y=y, theta=th, method="elliptic", iterations=sol.iterations, residual=sol.residual,
        converged=True, base_moment=-mu0, base_force=(-total[0], -total[1]), unknowns=sol.u,
        force=R if contact else None, contact_angle=th_t if contact else None, notes=notes,
    )


__all__ = ["elliptic_function", "newton_elliptic", "refine_elliptic", "effective_pressure_and_ei", "dead_tip_force"]
