"""The inverse model: the pressure for a target tip height, tip angle, tip position or grip force.

A gripper controller raises the pressure from zero; the answer it wants is the **smallest
pressure at which the loading path (docs/solvers.md) reaches the target**. So every query starts
from the *branch* (:mod:`usba_ctrl.solvers.branch`): the forward model swept along the loading
path from 0 to ``p_max`` with the exact pressure derivative of every output at every sample, its
events (contact onset, lift-off, folds, the end of a contact branch) located exactly.

Targets are then bracketed on the samples (with the interior extrema of the target quantity
located exactly, so a target touched between two samples is found), and each bracket is solved
as one system in the pressure *and* the equilibrium unknowns ``u = [μ0]`` (free) or
``[μ0, R]`` (contact):

* square targets (``tip_y``, ``tip_angle``, ``force``): Newton on ``[equilibrium residuals;
  target residual] = 0`` in ``(P, u)``, warm-started from the bracket — the fast path;
* the general solver, used for the least-squares ``tip_xy`` target and whenever Newton fails:
  one CasADi NLP ``min Σ wᵢ(qᵢ − qᵢ*)²  s.t.  equilibrium residuals = 0,  P ∈ bracket``, solved by
  IPOPT; one ``nlpsol`` per contact state, built once and cached, every number (actuator, loads,
  weights, targets, bounds) passed as a parameter (rockit style).

Every root is then checked against the forward model itself (:func:`continuation.follow` from
the sample before it), so the returned state is the one ``solve`` gives at that pressure. A
target the tip passes only during a snap-through (between the fold and the state it snaps to) has
no static state: it is not reached, and the error says so.

Branches are memoised: a controller asking for many grip forces on one plane pays for the sweep
once (:func:`usba_ctrl.solvers.branch.clear_cache` empties the memo).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from ..errors import ConvergenceError, NoSolutionError
from ..model.actuator import Actuator
from ..model.equilibrium import HANGING, Equilibrium
from ..model.rod import N_PARAMS, rod_function
from .branch import (
    _IP,
    Branch,
    Sample,
    branch,
    check_finite,
    check_p_max,
    clear_cache,
    in_bracket,
    interpolate,
    load_case,
    newton_at,
    newton_square,
    scales,
)
from .continuation import PathState, follow
from .sensitivity import OUTPUTS, param_index, sensitivities
from .solve import equilibrium_from_state

TARGETS = ("tip_y", "tip_angle", "tip_xy", "force")


@dataclass(frozen=True)
class InverseResult:
    """The answer of an inverse query (SI).

    Attributes
    ----------
    pressure : the smallest pressure [Pa] at which the loading path reaches the target (for
        ``tip_xy``: the pressure of the closest approach, ties going to the smaller pressure)
    achieved : the forward model's state at ``pressure`` (tip, angle, force, shape)
    sensitivity : d(target quantity)/dP at ``pressure``, in SI per Pa: ``tip_y`` m/Pa,
        ``tip_angle`` rad/Pa, ``force`` N/Pa. For ``tip_xy`` the distance is stationary at the
        closest point, so this is instead the speed of the tip along its path, ``|d tip/dP|``
        [m/Pa]: the gain from pressure to the along-path component of a tip error (the direction
        is ``tip_velocity``).
    other_pressures : every other pressure in ``[0, p_max]`` where the loading path reaches the
        target, ascending (for ``tip_xy``: the other local minima of the distance)
    target : ``"tip_y"``, ``"tip_angle"``, ``"tip_xy"`` or ``"force"``
    residual : ``|achieved − target|`` (m, rad or N; for ``tip_xy`` the closest distance [m])
    tip_velocity : ``(dx_tip/dP, dy_tip/dP)`` at ``pressure`` [m/Pa]
    p_max : the highest pressure considered [Pa]
    """

    pressure: float
    achieved: Equilibrium
    sensitivity: float
    other_pressures: tuple[float, ...]
    target: str
    residual: float
    tip_velocity: tuple[float, float] = (math.nan, math.nan)
    p_max: float = math.nan

    def summary(self) -> dict[str, object]:
        """Public summary in the CLI's units (kPa, mm, deg, N), as ``inverse --json`` prints it."""
        out: dict[str, object] = {"target": self.target, "pressure_kpa": self.pressure / 1e3,
                                  "other_pressures_kpa": [p / 1e3 for p in self.other_pressures]}
        out.update(self.achieved.summary())
        key, factor = _PUBLIC_SENS[self.target]
        out[key] = self.sensitivity * factor
        rkey, rfactor = _PUBLIC_RESIDUAL[self.target]
        out[rkey] = self.residual * rfactor
        out["dtip_x_dp_mm_per_kpa"] = self.tip_velocity[0] * 1e6
        out["dtip_y_dp_mm_per_kpa"] = self.tip_velocity[1] * 1e6
        out["p_max_kpa"] = self.p_max / 1e3
        return out


_PUBLIC_SENS = {
    "tip_y": ("dtip_y_dp_mm_per_kpa", 1e6),
    "tip_angle": ("dtip_angle_dp_deg_per_kpa", math.degrees(1.0) * 1e3),
    "tip_xy": ("dpath_dp_mm_per_kpa", 1e6),
    "force": ("dforce_dp_n_per_kpa", 1e3),
}
_PUBLIC_RESIDUAL = {"tip_y": ("residual_mm", 1e3), "tip_angle": ("residual_deg", math.degrees(1.0)),
                    "tip_xy": ("distance_mm", 1e3), "force": ("residual_n", 1.0)}


def _symbols(contact: bool):
    c = ca.SX.sym("c", N_PARAMS)
    dy = ca.SX.sym("dy")
    v = ca.SX.sym("v", 3 if contact else 2)
    z = v[1:3] if contact else ca.vertcat(v[1], 0)
    cc = ca.vertcat(c[:_IP], v[0], c[_IP + 1:])
    out = rod_function()(z, cc)
    r = ca.vertcat(out[0], out[2] - dy) if contact else out[0]
    return v, c, dy, out, r


@functools.cache
def nlp_solver(contact: bool) -> ca.Function:
    """The inverse NLP for one contact state, built once (IPOPT, silent).

    Unknowns ``x = v / scale`` (``v = [P, μ0(, R)]``). Parameters ``[c, Δy, w(4), q*(4),
    scale(nv), r_scale(nr)]``: ``min Σ wᵢ (qᵢ − qᵢ*)²`` over ``q = (x_tip, y_tip, θ_tip, R)``
    subject to the scaled equilibrium residuals being zero. Bounds on ``x`` (the pressure bracket,
    ``R ≥ 0``) are numeric arguments of the call.
    """
    v, c, dy, out, r = _symbols(contact)
    nv, nr = v.numel(), r.numel()
    x = ca.SX.sym("x", nv)
    w = ca.SX.sym("w", 4)
    qt = ca.SX.sym("qt", 4)
    sv = ca.SX.sym("sv", nv)
    sr = ca.SX.sym("sr", nr)
    f_out = ca.Function("f", [v, c, dy], [out, r])
    o, rr = f_out(x * sv, c, dy)
    q = ca.vertcat(o[1], o[2], o[3], x[2] * sv[2] if contact else 0)
    f = ca.sum1(w * (q - qt) ** 2)
    g = rr / sr
    p = ca.vertcat(c, dy, w, qt, sv, sr)
    opts: dict[str, Any] = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-13,
            "ipopt.acceptable_tol": 1e-10, "ipopt.max_iter": 200}
    return ca.nlpsol("inverse_nlp", "ipopt", {"x": x, "p": p, "f": f, "g": g}, opts)


def ipopt_solve(branch: Branch, mode: str, weights: Sequence[float] | np.ndarray, targets: Sequence[float] | np.ndarray, v0,
                bracket: tuple[float, float]) -> tuple[np.ndarray, bool]:
    """Solve the inverse NLP from ``v0`` with the pressure in ``bracket``: ``(v, success)``."""
    solver = nlp_solver(mode == "contact")
    sv, sr = scales(branch.act, branch.cond, mode)
    p = np.concatenate([branch.c, [branch.dy], weights, targets, sv, sr])
    lbx = np.full(sv.size, -np.inf)
    ubx = np.full(sv.size, np.inf)
    lbx[0], ubx[0] = bracket[0] / sv[0], bracket[1] / sv[0]
    if mode == "contact":
        lbx[2] = 0.0
    x0 = np.clip(np.asarray(v0, dtype=float) / sv, lbx, ubx)
    sol = solver(x0=x0, p=p, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
    ok = bool(solver.stats()["success"])
    return np.asarray(sol["x"]).ravel() * sv, ok


# ----------------------------------------------------------------------------------------------
# queries on a branch


def _extremum(b: Branch, kind: str, pi: int, i: int) -> Sample | None:
    """The interior extremum of ``kind`` between samples ``i`` and ``i+1`` of piece ``pi``."""
    key = (kind, pi, i)
    if key in b._extrema:
        return b._extrema[key]
    sa, sb = b.pieces[pi][i], b.pieces[pi][i + 1]
    found: dict[float, Sample] = {}

    def dq(p: float) -> float:
        t = (p - sa.pressure) / (sb.pressure - sa.pressure)
        e = newton_at(sa.mode, p, sa.u + t * (sb.u - sa.u), b.c, b.dy)
        if e is None or e.jac * sa.jac <= 0:
            raise ConvergenceError("lost the branch while locating an extremum")
        found[p] = e
        return e.dq(kind)

    try:
        p = brentq(dq, sa.pressure, sb.pressure, xtol=1e-9, rtol=1e-15, maxiter=100)
        if p not in found:
            dq(p)
        e = found[p]
    except (ConvergenceError, ValueError):
        e = None
    b._extrema[key] = e
    return e


def _finite(*xs: float) -> bool:
    return all(math.isfinite(x) for x in xs)


def _brackets(b: Branch, kind: str, target: float) -> list[tuple[Sample, Sample]]:
    """Pairs of adjacent branch states between which ``kind`` crosses ``target``, in pressure order."""
    out: list[tuple[Sample, Sample]] = []
    for pi, piece in enumerate(b.pieces):
        if kind == "force" and piece[0].mode != "contact":
            continue
        for i in range(len(piece) - 1):
            sa, sb = piece[i], piece[i + 1]
            ga, gb = sa.q(kind) - target, sb.q(kind) - target
            if ga == 0 or ga * gb < 0:
                out.append((sa, sb))
                continue
            da, db = sa.dq(kind), sb.dq(kind)
            if not _finite(da, db) or da * db >= 0:
                continue
            # an interior extremum: a maximum if q rises at sa; can it reach the target?
            rising = da > 0
            if (rising and ga > 0) or (not rising and ga < 0):
                continue
            bound = (abs(da) + abs(db)) * (sb.pressure - sa.pressure)
            if min(abs(ga), abs(gb)) > bound:
                continue
            e = _extremum(b, kind, pi, i)
            if e is None:
                continue
            ge = e.q(kind) - target
            if ge == 0 or ge * ga < 0:
                out.append((sa, e))
                if ge != 0:
                    out.append((e, sb))
        last = piece[-1]
        if last is b.pieces[-1][-1] and last.q(kind) == target:
            out.append((last, last))
    return out


def _solve_bracket(b: Branch, kind: str, target: float, sa: Sample, sb: Sample) -> Sample | None:
    ga, gb = sa.q(kind) - target, sb.q(kind) - target
    if ga == 0:
        return sa
    t = ga / (ga - gb) if ga != gb else 0.5
    bracket = (sa.pressure, sb.pressure)
    e = newton_square(sa.mode, kind, target, interpolate(sa, sb, t), b.c, b.dy, bracket)
    if not in_bracket(e, sa, sb):
        w = np.zeros(4)
        w[{"tip_y": 1, "tip_angle": 2, "force": 3}[kind]] = 1.0 / _q_scale(b, kind) ** 2
        qt = np.zeros(4)
        qt[{"tip_y": 1, "tip_angle": 2, "force": 3}[kind]] = target
        v, _ = ipopt_solve(b, sa.mode, w, qt, interpolate(sa, sb, t), bracket)
        e = newton_square(sa.mode, kind, target, v, b.c, b.dy, bracket)
        if not in_bracket(e, sa, sb):
            return None
    return e


def _q_scale(b: Branch, kind: str) -> float:
    return {"tip_x": b.act.l0, "tip_y": b.act.l0, "tip_angle": 1.0, "force": 1.0}[kind]


def _confirm(b: Branch, start: Sample, e: Sample) -> PathState:
    """The forward model's own state at ``e``'s pressure, continued from ``start``; it must be ``e``."""
    p = e.pressure
    if p == start.pressure:
        st = start.state
    else:
        st = follow(b.act, replace(b.cond, pressure=p), start.state, p)
    if st.mode != e.mode or not np.allclose(st.u, e.u, rtol=1e-7, atol=1e-10):
        raise ConvergenceError(
            f"the inverse solution at {p / 1e3:.6g} kPa is not on the loading path (internal inconsistency)")
    return st


def _roots(b: Branch, kind: str, target: float) -> list[tuple[Sample, PathState]]:
    roots: list[tuple[Sample, PathState]] = []
    for sa, sb in _brackets(b, kind, target):
        e = _solve_bracket(b, kind, target, sa, sb)
        if e is None:
            raise ConvergenceError(f"could not solve for the target between {sa.pressure / 1e3:.6g} and "
                                   f"{sb.pressure / 1e3:.6g} kPa")
        if roots and abs(e.pressure - roots[-1][0].pressure) <= 1e-7 * (1 + e.pressure):
            continue
        roots.append((e, _confirm(b, sa, e)))
    return roots


def reachable_range(b: Branch, kind: str) -> tuple[float, float]:
    """``(min, max)`` of a quantity along the loading path over ``[0, p_end]`` (extrema located)."""
    vals = []
    for pi, piece in enumerate(b.pieces):
        for i, s in enumerate(piece):
            vals.append(s.q(kind))
            if i + 1 < len(piece):
                da, db = s.dq(kind), piece[i + 1].dq(kind)
                if _finite(da, db) and da * db < 0:
                    e = _extremum(b, kind, pi, i)
                    if e is not None:
                        vals.append(e.q(kind))
    return min(vals), max(vals)


# ----------------------------------------------------------------------------------------------
# public API


_WORDS = {"tip_y": ("tip y", 1e3, "mm"), "tip_angle": ("tip angle", math.degrees(1.0), "deg"),
          "force": ("grip force", 1.0, "N")}


def _unreachable(b: Branch, kind: str, target: float) -> NoSolutionError:
    name, f, unit = _WORDS[kind]
    lo, hi = reachable_range(b, kind)
    where = f"[0, {b.p_end / 1e3:.6g}] kPa"
    if kind == "force":
        lo = 0.0
        where = f"[{(b.onset or 0.0) / 1e3:.6g}, {b.p_end / 1e3:.6g}] kPa (contact onset to " + (
            "the end of the contact branch)" if b.ends[-1] == "branch_end" else "p_max)")
    elif b.ends[-1] == "branch_end":
        where += " (the branch ends there)"
    jump = ""
    for k, end in enumerate(b.ends):
        if end == "fold" and k + 1 < len(b.pieces):
            a, z = b.pieces[k][-1].q(kind), b.pieces[k + 1][0].q(kind)
            if min(a, z) <= target <= max(a, z):
                jump = f"; it is passed only in the snap-through at {b.pieces[k][-1].pressure / 1e3:.6g} kPa"
                break
    return NoSolutionError(
        f"target {name} {target * f:.6g} {unit} is out of reach below p_max = {b.p_max / 1e3:.6g} kPa: "
        f"the loading path gives {name} in [{lo * f:.6g}, {hi * f:.6g}] {unit} over {where}{jump}")


def _result(act: Actuator, b: Branch, kind: str, target, roots: list[tuple[Sample, PathState]]) -> InverseResult:
    e, st = roots[0]
    cond = replace(b.cond, pressure=e.pressure)
    eq = equilibrium_from_state(act, cond, st)
    _, jac = sensitivities(act, cond, eq)
    ip = param_index("pressure")
    vel = (float(jac[OUTPUTS.index("tip_x"), ip]), float(jac[OUTPUTS.index("tip_y"), ip]))
    if kind == "tip_xy":
        sens = math.hypot(*vel)
        residual = math.hypot(eq.tip_x - target[0], eq.tip_y - target[1])
    else:
        sens = float(jac[OUTPUTS.index(kind), ip])
        achieved = {"tip_y": eq.tip_y, "tip_angle": eq.tip_angle, "force": eq.force}[kind]
        residual = abs(achieved - target)
    return InverseResult(pressure=e.pressure, achieved=eq, sensitivity=sens,
                         other_pressures=tuple(r[0].pressure for r in roots[1:]), target=kind,
                         residual=residual, tip_velocity=vel, p_max=b.p_max)


def _free_inverse(act, kind, target, load, load_dir, gravity_dir, p_max) -> InverseResult:
    b = branch(act, load_case(load, load_dir, gravity_dir), check_p_max(act, p_max))
    roots = _roots(b, kind, target)
    if not roots:
        raise _unreachable(b, kind, target)
    return _result(act, b, kind, target, roots)


def inverse_tip_y(act: Actuator, y: float, *, load: float = 0.0, load_dir: float = HANGING,
                  gravity_dir: float | None = HANGING, p_max: float | None = None) -> InverseResult:
    """The smallest pressure at which the free tip reaches height ``y`` [m].

    Parameters
    ----------
    act : the actuator
    y : target tip height [m]
    load, load_dir : a held tip dead load [N] and its direction [rad] (−π/2 hangs)
    gravity_dir : in-plane gravity direction for ``self_weight`` [rad], or ``None``
    p_max : highest pressure [Pa] (default ``act.p_max_or_default``)

    Raises :class:`NoSolutionError` (naming the reachable range) if no pressure in
    ``[0, p_max]`` reaches ``y``.
    """
    return _free_inverse(act, "tip_y", check_finite("y", y), load, load_dir, gravity_dir, p_max)


def inverse_tip_angle(act: Actuator, angle: float, *, load: float = 0.0, load_dir: float = HANGING,
                      gravity_dir: float | None = HANGING, p_max: float | None = None) -> InverseResult:
    """The smallest pressure at which the free tip angle reaches ``angle`` [rad]; as :func:`inverse_tip_y`."""
    return _free_inverse(act, "tip_angle", check_finite("angle", angle), load, load_dir, gravity_dir, p_max)


def inverse_tip_xy(act: Actuator, x: float, y: float, *, load: float = 0.0, load_dir: float = HANGING,
                   gravity_dir: float | None = HANGING, p_max: float | None = None) -> InverseResult:
    """The pressure in ``[0, p_max]`` that brings the free tip closest to ``(x, y)`` [m].

    The closest approach over the loading path (least squares); ties go to the smaller pressure.
    ``other_pressures`` are the other local minima of the distance, ``residual`` the distance and
    ``sensitivity`` the tip's speed along its path ``|d tip/dP|`` [m/Pa]. Each local minimum is
    solved by the IPOPT NLP in ``(P, μ0)`` and polished on the stationarity condition.
    """
    tx, ty = check_finite("x", x), check_finite("y", y)
    b = branch(act, load_case(load, load_dir, gravity_dir), check_p_max(act, p_max))
    cands = _xy_candidates(b, tx, ty)
    dist = [math.hypot(e.out[1] - tx, e.out[2] - ty) for e, _ in cands]
    best = min(dist)
    i = min(k for k, d in enumerate(dist) if d <= best + 1e-12)
    order = [cands[i]] + sorted((c for k, c in enumerate(cands) if k != i), key=lambda c: c[0].pressure)
    return _result(act, b, "tip_xy", (tx, ty), order)


def _dd(s: Sample, tx: float, ty: float) -> float:
    """d|tip − target|²/dP / 2 along the branch."""
    return (s.out[1] - tx) * s.dout[1] + (s.out[2] - ty) * s.dout[2]


def _xy_candidates(b: Branch, tx: float, ty: float) -> list[tuple[Sample, PathState]]:
    """Local minima of the distance along the loading path: interior and one-sided ends of pieces."""
    cands: list[tuple[Sample, PathState]] = []

    def d2(s: Sample) -> float:
        return (s.out[1] - tx) ** 2 + (s.out[2] - ty) ** 2

    for pi, piece in enumerate(b.pieces):
        first, last = piece[0], piece[-1]
        if len(piece) > 1:
            if _dd(first, tx, ty) >= 0 or (not math.isfinite(_dd(first, tx, ty)) and d2(first) < d2(piece[1])):
                if pi == 0 or b.ends[pi - 1] in ("fold", "break"):
                    cands.append((first, first.state))
            dl = _dd(last, tx, ty)
            if (dl < 0 if math.isfinite(dl) else d2(last) < d2(piece[-2])):
                if pi == len(b.pieces) - 1 or b.ends[pi] in ("fold", "break", "branch_end", "p_max"):
                    prev = piece[-2]
                    cands.append((last, _confirm(b, prev, last) if b.ends[pi] != "fold" else last.state))
        for i in range(len(piece) - 1):
            sa, sb = piece[i], piece[i + 1]
            da, db = _dd(sa, tx, ty), _dd(sb, tx, ty)
            if _finite(da, db) and da < 0 <= db:
                e = _xy_minimum(b, sa, sb, tx, ty)
                cands.append((e, _confirm(b, sa, e)))
    # never worse than the best sampled state (a minimum the rates could not bracket)
    best = min(b.samples(), key=d2)
    if not cands or d2(best) < min(d2(e) for e, _ in cands) - 1e-24:
        cands.append((best, best.state))
    return cands


def _xy_minimum(b: Branch, sa: Sample, sb: Sample, tx: float, ty: float) -> Sample:
    """The minimum of the distance between ``sa`` and ``sb``: IPOPT, then Newton on d(dist²)/dP = 0."""
    da, db = _dd(sa, tx, ty), _dd(sb, tx, ty)
    t = da / (da - db) if da != db else 0.5
    w = np.array([1.0, 1.0, 0.0, 0.0]) / b.act.l0**2
    v, _ = ipopt_solve(b, sa.mode, w, np.array([tx, ty, 0.0, 0.0]), interpolate(sa, sb, t), (sa.pressure, sb.pressure))
    lo, hi = sa.pressure, sb.pressure

    def state(p: float) -> Sample:
        tt = (p - lo) / (hi - lo)
        e = newton_at(sa.mode, p, sa.u + tt * (sb.u - sa.u), b.c, b.dy)
        if e is None or e.jac * sa.jac <= 0:
            raise ConvergenceError(f"lost the branch near {p / 1e3:.6g} kPa")
        return e

    def g(p: float) -> float:
        return _dd(state(p), tx, ty)

    # IPOPT's pressure narrows the bracket of the stationarity condition; Brent polishes it
    p0 = float(np.clip(v[0], lo, hi))
    g0 = g(p0)
    if g0 == 0:
        return state(p0)
    delta = 1e-6 * (hi - lo)
    if g0 < 0:
        a, z = p0, min(p0 + delta, hi)
        if z < hi and g(z) < 0:
            z = hi
    else:
        a, z = max(p0 - delta, lo), p0
        if a > lo and g(a) > 0:
            a = lo
    p = brentq(g, a, z, xtol=1e-12 * (1 + hi), rtol=1e-15, maxiter=200)
    return state(p)


def inverse_force(act: Actuator, force: float, contact_dy: float, *, load: float = 0.0,
                  load_dir: float = HANGING, gravity_dir: float | None = HANGING,
                  p_max: float | None = None) -> InverseResult:
    """The smallest pressure at which the tip presses on the plane ``y = contact_dy`` [m] with
    ``force`` [N]; as :func:`inverse_tip_y`.

    A zero force gives the contact-onset pressure. Raises :class:`NoSolutionError` if the tip
    never reaches the plane below ``p_max``, or the force is negative or above the largest grip
    force of the contact branch; :class:`UsageError` if the plane is not above the tip at zero
    pressure.
    """
    f = check_finite("force", force)
    dy = check_finite("contact_dy", contact_dy)
    b = branch(act, load_case(load, load_dir, gravity_dir, dy), check_p_max(act, p_max))
    if b.onset is None:
        raise _no_contact(b)
    roots = _roots(b, "force", f) if f >= 0 else []
    if not roots:
        raise _unreachable(b, "force", f)
    return _result(act, b, "force", f, roots)


def _no_contact(b: Branch) -> NoSolutionError:
    lo, hi = reachable_range(b, "tip_y")
    return NoSolutionError(
        f"the tip does not reach the plane y = {b.dy * 1e3:.6g} mm below p_max = {b.p_max / 1e3:.6g} kPa "
        f"(the free tip y stays in [{lo * 1e3:.6g}, {hi * 1e3:.6g}] mm, grip force 0 N)")


__all__ = ["InverseResult", "inverse_tip_y", "inverse_tip_angle", "inverse_tip_xy", "inverse_force",
           "branch", "clear_cache", "TARGETS"]
