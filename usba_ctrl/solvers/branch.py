"""The inverse model's branch: the loading path swept over ``[0, p_max]`` with exact events.

The forward model is followed on the loading-path engine (:func:`usba_ctrl.solvers.path.march`,
limits ``LIMITS["branch"]``) from 0 to ``p_max``, sampled on a grid of :data:`SWEEP_STEP` (finer
near folds), with the exact pressure derivative of every output at every sample. The branch is
a list of smooth pieces separated by events, each located exactly:

* ``touch`` — the free tip reaches the contact plane (a root of ``y_tip(P) = Δy``); the next
  piece is in contact, starting with ``R = 0``;
* ``lift`` — the plane's reaction falls to zero; the next piece is free;
* ``fold`` — a free branch ends at a limit point (``∂μ(l0)/∂μ(0) = 0``) and the actuator snaps
  (:func:`usba_ctrl.solvers.continuation.snap`) to the stable state ahead;
* ``branch_end`` — a contact branch ends at a limit point: above it the forward model has no
  state (the tip would slide off), so the reachable range ends there.

Folds are located on the branch parametrised by ``μ(0)`` (free) or ``R`` (contact), where they
are regular points, so a target reached just before a snap is not missed. Branches are memoised
per (actuator parameters, loads, plane, ``p_max``) (:func:`clear_cache` empties the memo).
"""

from __future__ import annotations

import functools
import math
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from ..compiled import numeric
from ..errors import ConvergenceError, NoSolutionError, UsageError
from ..model.actuator import Actuator
from ..model.equilibrium import Condition
from ..model.rod import N_PARAMS, PARAM_NAMES, moment_scale, param_vector, rod_tangent_function
from .continuation import PathState, apply_loads, check_plane, follow, snap
from .path import (
    LIMITS,
    MAX_TURN,
    STOP,
    TOL_MU,
    TOL_Y,
    _event,
    _switch,
    march,
    predicted_residual,
)

SWEEP_STEP = LIMITS["branch"].max_step  # Pa: the longest step of the sweep (27 ms → 9 ms a new plane against 500 Pa, same roots to 1e-12)
STEP_NEWTON = 8  # Newton iterations a sweep step may take before it is refined
SNAP_DP = 1e-3  # Pa: how far past a fold the snapped state is taken
P_SCALE = 1e4  # Pa, nominal pressure for scaling
_IP = PARAM_NAMES.index("pressure")

# quantities a target or a parametrisation can fix: ("out", index) or ("v", index)
_OUT = {"tip_x": 1, "tip_y": 2, "tip_angle": 3}
_TOL_Q = {"tip_x": 1e-13, "tip_y": 1e-13, "tip_angle": 1e-13, "force": 1e-12, "mu0": 1e-14}


# ----------------------------------------------------------------------------------------------
# CasADi functions: one evaluation gives residuals, outputs and their Jacobians in v = [P, u]


@functools.cache
def branch_function(contact: bool) -> ca.Function:
    """``(v, c, dy) → (r, dr/dv, out, dout/dv)`` with ``v = [P, μ0]`` or ``[P, μ0, R]``.

    ``r`` is the equilibrium residual (``[μ_tip]``, or ``[μ_tip, y_tip − Δy]`` in contact),
    ``out`` the rod outputs ``[μ_tip, x_tip, y_tip, θ_tip, length, θ_base]``; the pressure entry
    of ``c`` is ignored (it is ``v[0]``). The derivatives are the rod's forward sensitivities
    (:func:`usba_ctrl.model.rod.rod_tangent_function`), so the function compiles to a small loop.
    """
    nv = 3 if contact else 2
    v, c, dy = ca.MX.sym("v", nv), ca.MX.sym("c", N_PARAMS), ca.MX.sym("dy")
    cc = ca.vertcat(c[:_IP], v[0], c[_IP + 1:])
    out, d = rod_tangent_function(contact, (_IP,))(v[1:], cc)  # columns [u, P]
    dout = ca.horzcat(d[:, nv - 1], d[:, : nv - 1])
    if contact:
        r, dr = ca.vertcat(out[0], out[2] - dy), ca.vertcat(dout[0, :], dout[2, :])
    else:
        r, dr = out[0], dout[0, :]
    return ca.Function("inverse_branch", [v, c, dy], [r, dr, out, dout])


# ----------------------------------------------------------------------------------------------
# samples of the loading path


@dataclass(frozen=True)
class Sample:
    """A converged state on the loading path with its pressure derivatives.

    ``v = [P, μ0]`` (free) or ``[P, μ0, R]`` (contact); ``du`` = du/dP and ``dout`` = dout/dP
    (NaN at a fold); ``state`` is the same state as a :class:`PathState` for ``follow``.
    """

    mode: str
    v: np.ndarray
    out: np.ndarray
    du: np.ndarray
    dout: np.ndarray
    jac: float
    state: PathState

    @property
    def pressure(self) -> float:
        return float(self.v[0])

    @property
    def u(self) -> np.ndarray:
        return self.v[1:]

    @property
    def iterations(self) -> int:
        return self.state.iterations

    def q(self, kind: str) -> float:
        """The value of a target quantity (``tip_x``, ``tip_y``, ``tip_angle``, ``force``, ``mu0``)."""
        if kind in _OUT:
            return float(self.out[_OUT[kind]])
        if kind == "force":
            return float(self.v[2]) if self.mode == "contact" else 0.0
        if kind == "mu0":
            return float(self.v[1])
        raise ValueError(f"unknown quantity {kind!r}")

    def dq(self, kind: str) -> float:
        """d(quantity)/dP along the branch (NaN at a fold)."""
        if kind in _OUT:
            return float(self.dout[_OUT[kind]])
        if kind == "force":
            return float(self.du[1]) if self.mode == "contact" else 0.0
        if kind == "mu0":
            return float(self.du[0])
        raise ValueError(f"unknown quantity {kind!r}")


@dataclass
class Branch:
    """The loading path of one actuator and load case over ``[0, p_max]``.

    ``pieces`` are smooth runs of samples in pressure order; ``ends[i]`` says how piece ``i``
    ends (``touch``, ``lift``, ``fold``, ``break``, ``branch_end`` or ``p_max``). ``p_end`` is the
    highest pressure with a state (``p_max`` unless a contact branch ends first).
    """

    act: Actuator
    cond: Condition
    c: np.ndarray
    dy: float
    p_max: float
    pieces: list[list[Sample]]
    ends: list[str]
    _extrema: dict = field(default_factory=dict, repr=False)

    @property
    def contact(self) -> bool:
        return self.cond.contact_dy is not None

    @property
    def p_end(self) -> float:
        return self.pieces[-1][-1].pressure

    @property
    def onset(self) -> float | None:
        """The contact-onset pressure [Pa] (first ``touch``), or ``None``."""
        for piece, end in zip(self.pieces, self.ends):
            if end == "touch":
                return piece[-1].pressure
        return None

    def samples(self) -> list[Sample]:
        return [s for piece in self.pieces for s in piece]


def _eval(mode: str, v: np.ndarray, c: np.ndarray, dy: float):
    r, J, out, Jout = numeric(branch_function, mode == "contact")(v, c, dy)
    return (np.asarray(r).ravel(), np.asarray(J), np.asarray(out).ravel(), np.asarray(Jout))


def _sample(mode: str, v: np.ndarray, r, J, out, Jout, iterations: int) -> Sample:
    Ju, Jp = J[:, 1:], J[:, 0]
    jac = float(Ju[0, 0]) if mode == "free" else float(np.linalg.det(Ju))
    try:
        du = -np.linalg.solve(Ju, Jp)
        if np.linalg.cond(Ju) > 1e13:
            raise np.linalg.LinAlgError
    except np.linalg.LinAlgError:
        du = np.full(Ju.shape[1], np.nan)
    dout = Jout[:, 0] + Jout[:, 1:] @ du
    state = PathState(mode, float(v[0]), tuple(float(a) for a in v[1:]), tuple(float(a) for a in out),
                      jac, iterations, float(np.max(np.abs(r))))
    return Sample(mode, np.array(v, dtype=float), out, du, dout, jac, state)


def _converged(r: np.ndarray, mode: str, scale: float = 1.0) -> bool:
    tol = np.array([TOL_MU, TOL_Y][: r.size]) * scale
    return bool(np.all(np.abs(r) <= tol))


def newton_at(mode: str, pressure: float, u0, c: np.ndarray, dy: float, max_iter: int = LIMITS["branch"].max_newton) -> Sample | None:
    """Newton on the equilibrium at a fixed pressure from ``u0``; ``None`` if it fails.

    Ends like :func:`usba_ctrl.solvers.continuation.newton`: on the tolerance, or on a last step
    whose residual quadratic convergence predicts below the tolerance
    (:func:`~usba_ctrl.solvers.continuation.predicted_residual`; outputs carried to first order).
    """
    v = np.concatenate([[pressure], np.asarray(u0, dtype=float)])
    tol = np.array([TOL_MU, TOL_Y][: v.size - 1])
    norms: list[float] = []
    for it in range(max_iter):
        r, J, out, Jout = _eval(mode, v, c, dy)
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
            return None
        if _converged(r, mode):
            return _sample(mode, v, r, J, out, Jout, it)
        norms.append(float(np.max(np.abs(r) / tol)))
        try:
            du = np.linalg.solve(J[:, 1:], -r)
        except np.linalg.LinAlgError:
            return None
        lim = 0.5 * (abs(v[1]) + 0.05)
        limited = abs(du[0]) > lim
        if limited:
            du = du * (lim / abs(du[0]))
        v = v.copy()
        v[1:] += du
        predicted = None if limited else predicted_residual(norms)
        if predicted is not None:
            return _sample(mode, v, predicted * tol, J, out + Jout[:, 1:] @ du, Jout, it + 1)
        if it > 2 and np.all(np.abs(du) <= 1e-15 * (1 + np.abs(v[1:]))):
            r, J, out, Jout = _eval(mode, v, c, dy)
            return _sample(mode, v, r, J, out, Jout, it) if _converged(r, mode, 100) else None
    return None


def _q_row(mode: str, kind: str, out, Jout, v) -> tuple[float, np.ndarray]:
    if kind in _OUT:
        return float(out[_OUT[kind]]), Jout[_OUT[kind]]
    row = np.zeros(v.size)
    if kind == "force":
        if mode != "contact":
            raise ValueError("a force is fixed in contact only")
        row[2] = 1.0
        return float(v[2]), row
    row[1] = 1.0
    return float(v[1]), row


def newton_square(mode: str, kind: str, target: float, v0, c: np.ndarray, dy: float,
                  bracket: tuple[float, float]) -> Sample | None:
    """Newton in ``(P, u)`` on ``[equilibrium residuals; q(kind) − target] = 0`` from ``v0``.

    ``None`` if it does not converge or the pressure leaves ``bracket`` (widened by a hair).
    """
    lo, hi = bracket
    width = max(hi - lo, 1.0)
    v = np.array(v0, dtype=float)
    qtol = _TOL_Q[kind]
    for it in range(LIMITS["branch"].max_newton):
        r, J, out, Jout = _eval(mode, v, c, dy)
        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
            return None
        q, row = _q_row(mode, kind, out, Jout, v)
        G = np.append(r, q - target)
        if _converged(r, mode) and abs(G[-1]) <= qtol:
            return _sample(mode, v, r, J, out, Jout, it)
        try:
            dv = np.linalg.solve(np.vstack([J, row]), -G)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(dv)):
            return None
        scale = 1.0
        if abs(dv[0]) > width:
            scale = width / abs(dv[0])
        lim = 0.5 * (abs(v[1]) + 0.05)
        if abs(dv[1]) * scale > lim:
            scale = lim / abs(dv[1])
        v = v + scale * dv
        if not (lo - 2 * width <= v[0] <= hi + 2 * width) or v[0] < -1.0:
            return None
        if it > 3 and np.all(np.abs(dv) <= 1e-15 * (1 + np.abs(v))):
            r, J, out, Jout = _eval(mode, v, c, dy)
            q, _ = _q_row(mode, kind, out, Jout, v)
            ok = _converged(r, mode, 100) and abs(q - target) <= 100 * qtol
            return _sample(mode, v, r, J, out, Jout, it) if ok else None
    return None


def scales(act: Actuator, cond: Condition, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """Nominal magnitudes of the unknowns ``[P, μ0(, R)]`` and of the residuals (for scaling and tolerances)."""
    m = act.a_in * act.e0 * P_SCALE + moment_scale(act, cond)
    f = act.a_in * P_SCALE * 0.01 + cond.load + 0.1
    sv = np.array([P_SCALE, m, f][: 3 if mode == "contact" else 2])
    sr = np.array([m, act.l0][: 2 if mode == "contact" else 1])
    return sv, sr


# ----------------------------------------------------------------------------------------------
# the branch: a sweep of the loading path with exact events


_CACHE: OrderedDict[tuple, Branch] = OrderedDict()
_CACHE_SIZE = 32


def clear_cache() -> None:
    """Forget every memoised branch."""
    _CACHE.clear()


def branch(act: Actuator, cond: Condition, p_max: float, step: float = SWEEP_STEP) -> Branch:
    """The loading path of ``act`` under ``cond`` (its pressure is ignored) over ``[0, p_max]``.

    Memoised on the actuator's parameters, the loads, the plane and ``p_max``.
    """
    c = param_vector(act, cond, 0.0)
    key = (c.tobytes(), cond.contact_dy, float(p_max), float(step))
    hit = _CACHE.get(key)
    if hit is not None:
        _CACHE.move_to_end(key)
        return hit
    b = _sweep(act, replace(cond, pressure=0.0), c, p_max, step)
    _CACHE[key] = b
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return b


def _sweep(act: Actuator, cond: Condition, c: np.ndarray, p_max: float, step: float) -> Branch:
    dy = cond.contact_dy if cond.contact_dy is not None else 0.0
    start = apply_loads(act, cond)
    check_plane(cond, start)
    s = newton_at("free", 0.0, start.u, c, dy)
    if s is None:
        raise ConvergenceError("could not solve the loaded state at zero pressure")
    b = Branch(act, cond, c, dy, p_max, [[s]], [])
    m_tol, _ = scales(act, cond, "contact")
    abs_tol = np.array([2e-3 * m_tol[1], 2e-3 * m_tol[2]])

    def correct(s: Sample, trail: list[Sample], p: float, smallest: bool) -> tuple[Sample | None, str]:
        return _try_step(s, trail[-2] if len(trail) > 1 else None, p, c, dy, abs_tol)

    def failed(s: Sample, trail: list[Sample], previous, p: float, why: str, smallest: bool):
        # no root near the prediction, or it lost stability: does the branch fold before p?
        prev = trail[-2] if len(trail) > 1 else None
        f = locate_fold(b, s, prev, p) if why == "fold?" else None
        if f is None and not smallest:
            return None
        nxt = _fold(b, s, prev, f) if f is not None else _resync(b, s, min(p_max, s.pressure + 2 * limits.min_step))
        return STOP if nxt is None else nxt

    def accept(s: Sample) -> bool:
        b.pieces[-1].append(s)
        return False

    limits = replace(LIMITS["branch"], max_step=step)
    _, reached = march(s, p_max, limits, correct, failed, position=_pressure,
                       event=lambda a, n: _event(cond.contact_dy, a, n),
                       cross=lambda a, n, ev: _switch(a, n, ev, functools.partial(_locate, b),
                                                      functools.partial(_begin, b),
                                                      lambda a, n: _resync(b, a, n.pressure) or STOP),
                       accept=accept)
    if reached:
        b.ends.append("p_max")
    return b


def _pressure(s: Sample) -> float:
    return s.pressure


def _try_step(s: Sample, prev: Sample | None, p_next: float, c, dy, abs_tol) -> tuple[Sample | None, str]:
    """One continuation step with a second-order predictor: ``(sample, "")`` or ``(None, why)``."""
    dp = p_next - s.pressure
    pred = s.u + (s.du * dp if np.all(np.isfinite(s.du)) else 0.0)
    if prev is not None and prev.mode == s.mode and np.all(np.isfinite(prev.du)) and np.all(np.isfinite(s.du)):
        # second order: the change of the tangent over the last step
        pred = pred + 0.5 * (s.du - prev.du) / (s.pressure - prev.pressure) * dp**2
    n = newton_at(s.mode, p_next, pred, c, dy, max_iter=STEP_NEWTON)
    if n is None or n.jac == 0 or np.sign(n.jac) != np.sign(s.jac):
        return None, "fold?"
    err = np.abs(n.u - pred)
    if np.any(err > 0.25 * np.abs(n.u - s.u) + abs_tol[: err.size]):
        return None, "predictor"
    th_s, th_n = s.out[3], n.out[3]
    th_pred = th_s + (s.dout[3] * dp if math.isfinite(s.dout[3]) else 0.0)
    if abs(th_n - th_s) > MAX_TURN or abs(th_n - th_pred) > 0.25 * abs(th_n - th_s) + 0.02:
        return None, "predictor"
    return n, ""


def interpolate(a: Sample, b: Sample, t: float) -> np.ndarray:
    return a.v + t * (b.v - a.v) if a.mode == b.mode else a.v


def _locate(b: Branch, s: Sample, n: Sample, event: str) -> Sample | None:
    """A touch or lift between ``s`` and ``n``, exactly (Newton in ``(P, u)`` on the event's
    condition); ``None`` where that fails. The piece before it ends there."""
    kind, target = ("tip_y", b.dy) if event == "touch" else ("force", 0.0)
    qa, qb = s.q(kind), n.q(kind)
    t = (target - qa) / (qb - qa) if qb != qa else 0.5
    e = newton_square(s.mode, kind, target, interpolate(s, n, t), b.c, b.dy, (s.pressure, n.pressure))
    if e is not None and not (s.pressure - 1e-9 <= e.pressure <= n.pressure + 1e-9 and e.jac * s.jac > 0):
        return None
    if e is not None:
        b.pieces[-1].append(e)
        b.ends.append(event)
    return e


def _begin(b: Branch, e: Sample, mode: str) -> Sample:
    """The first state of the next piece, in ``mode`` at the event ``e``."""
    new = newton_at(mode, e.pressure, (e.v[1], 0.0) if mode == "contact" else (e.v[1],), b.c, b.dy)
    if new is None:
        raise ConvergenceError(f"could not switch to the {mode} state at {e.pressure / 1e3:.6g} kPa")
    b.pieces.append([])
    return new


def _resync(b: Branch, s: Sample, pressure: float) -> Sample | None:
    """Fallback: let the forward model's own continuation carry ``s`` to ``pressure``."""
    try:
        st = follow(b.act, replace(b.cond, pressure=pressure), s.state, pressure)
    except ConvergenceError:
        b.ends.append("branch_end")
        return None
    new = newton_at(st.mode, st.pressure, st.u, b.c, b.dy)
    if new is None:
        raise ConvergenceError(f"lost the loading path near {pressure / 1e3:.6g} kPa")
    b.ends.append("break")
    b.pieces.append([])
    return new


def _fold(b: Branch, s: Sample, prev: Sample | None, f: Sample) -> Sample | None:
    """The branch ends at the limit point ``f`` past ``s``: snap (free) or stop (contact).

    A state a hair before the fold (a thousandth of the last parameter step) is added first: it
    has finite pressure derivatives, so the sign of every rate just before the fold is known.
    """
    kind, j = ("mu0", 1) if s.mode == "free" else ("force", 2)
    w = f.v[j] - 1e-3 * (f.v[j] - s.v[j])
    near = newton_square(s.mode, kind, w, s.v + (1 - 1e-3) * (f.v - s.v), b.c, b.dy, (s.pressure, f.pressure))
    if near is not None and near.jac * s.jac > 0 and s.pressure < near.pressure <= f.pressure:
        b.pieces[-1].append(near)
    b.pieces[-1].append(f)
    if s.mode == "contact":
        b.ends.append("branch_end")
        return None
    b.ends.append("fold")
    p_snap = min(f.pressure + SNAP_DP, b.p_max)
    trend = s.du[0] if np.isfinite(s.du[0]) else (s.v[1] - prev.v[1] if prev is not None else 0.0)
    try:
        st = snap(b.act, replace(b.cond, pressure=p_snap), f.state, p_snap, float(trend))
    except ConvergenceError as exc:
        raise ConvergenceError(f"no stable state after the fold at {f.pressure / 1e3:.6g} kPa") from exc
    new = newton_at("free", p_snap, st.u, b.c, b.dy)
    if new is None:
        raise ConvergenceError(f"could not follow the snap after {f.pressure / 1e3:.6g} kPa")
    b.pieces.append([])
    return new


def locate_fold(b: Branch, s: Sample, prev: Sample | None, p_limit: float) -> Sample | None:
    """The limit point ahead of ``s`` below ``p_limit``, on the branch parametrised by ``μ0`` (free)
    or ``R`` (contact), where it is a regular point; ``None`` if the branch does not fold there."""
    kind = "mu0" if s.mode == "free" else "force"
    j = 1 if s.mode == "free" else 2
    slope = s.du[j - 1]
    if not np.isfinite(slope) or slope == 0:
        return None
    d = math.copysign(1.0, slope)
    w0 = s.v[j]
    delta = max(abs(slope) * (p_limit - s.pressure) / 4, 1e-9 * (1 + abs(w0)))
    last = s
    pts = [s]
    for _ in range(40):
        w = w0 + d * delta
        guess = last.v.copy()
        if len(pts) > 1:
            a, bb = pts[-2], pts[-1]
            t = (w - bb.v[j]) / (bb.v[j] - a.v[j]) if bb.v[j] != a.v[j] else 0.0
            guess = bb.v + t * (bb.v - a.v)
        guess[j] = w
        e = newton_square(s.mode, kind, w, guess, b.c, b.dy, (s.pressure, p_limit))
        if e is None:
            delta /= 2
            if delta < 1e-14 * (1 + abs(w0)):
                return None
            continue
        if e.jac * s.jac <= 0:
            return _refine_fold(b, kind, j, last, e)
        if e.pressure > p_limit or e.pressure < s.pressure - LIMITS["branch"].min_step:
            return None  # no limit point before p_limit: the step failed for another reason
        pts.append(e)
        last = e
        delta *= 2
    return None


def _refine_fold(b: Branch, kind: str, j: int, a: Sample, z: Sample) -> Sample | None:
    """The limit point between ``a`` and ``z`` (opposite stability), by Brent on the Jacobian."""
    cache: dict[float, Sample] = {}

    def jac(w: float) -> float:
        t = (w - a.v[j]) / (z.v[j] - a.v[j])
        e = newton_square(a.mode, kind, w, a.v + t * (z.v - a.v), b.c, b.dy, (a.pressure - 1e3, z.pressure + 1e3))
        if e is None:
            raise ConvergenceError("lost the branch while locating a fold")
        cache[w] = e
        return e.jac

    try:
        w = brentq(jac, a.v[j], z.v[j], xtol=1e-14, rtol=1e-13, maxiter=100)
    except (ConvergenceError, ValueError):
        return None
    e = cache.get(w)
    if e is None:
        jac(w)
        e = cache[w]
    # at the fold the pressure derivatives are unbounded
    return replace(e, du=np.full(e.du.size, np.nan), dout=np.full(e.dout.size, np.nan))


def in_bracket(e: Sample | None, sa: Sample, sb: Sample) -> bool:
    if e is None:
        return False
    lo, hi = sa.pressure, sb.pressure
    tol = 1e-9 * (1 + hi)
    if not lo - tol <= e.pressure <= hi + tol:
        return False
    if e.jac * sa.jac <= 0 and e.jac * sb.jac <= 0:
        return False
    if e.mode == "contact" and e.v[2] < -1e-12:
        return False
    # the same branch: the root lies between the bracket's states
    span = np.abs(sb.u - sa.u)
    mid = 0.5 * (sa.u + sb.u)
    return bool(np.all(np.abs(e.u - mid) <= span + 1e-6 * (1 + np.abs(mid))))


def state_at(b: Branch, pressure: float) -> Sample:
    """The loading-path state at ``pressure`` (within ``[0, p_end]``), with its derivatives."""
    for piece in b.pieces:
        if piece[0].pressure <= pressure <= piece[-1].pressure:
            ps = [s.pressure for s in piece]
            i = int(np.searchsorted(ps, pressure))
            if i < len(piece) and piece[i].pressure == pressure:
                return piece[i]
            sa, sb = piece[i - 1], piece[i]
            t = (pressure - sa.pressure) / (sb.pressure - sa.pressure)
            e = newton_at(sa.mode, pressure, sa.u + t * (sb.u - sa.u), b.c, b.dy)
            if e is not None and in_bracket(e, sa, sb):
                return e
            st = follow(b.act, replace(b.cond, pressure=pressure), sa.state, pressure)
            e = newton_at(st.mode, pressure, st.u, b.c, b.dy)
            if e is None:
                raise ConvergenceError(f"could not solve the state at {pressure / 1e3:.6g} kPa")
            return e
    # between a fold and the snapped state (SNAP_DP wide): the snapped side
    for piece in b.pieces:
        if piece[0].pressure > pressure:
            return piece[0]
    raise NoSolutionError(f"no state at {pressure / 1e3:.6g} kPa: the branch ends at {b.p_end / 1e3:.6g} kPa")


def load_case(load: float, load_dir: float, gravity_dir: float | None, contact_dy: float | None = None) -> Condition:
    """The loads (and plane) of a branch as a :class:`Condition` at zero pressure; bad values are a :class:`UsageError`."""
    try:
        return Condition(0.0, float(load), float(load_dir), contact_dy, gravity_dir)
    except (TypeError, ValueError) as exc:
        raise UsageError(str(exc)) from None


def check_p_max(act: Actuator, p_max: float | None) -> float:
    """``p_max`` [Pa], the actuator's by default, checked positive and finite."""
    p = act.p_max_or_default if p_max is None else p_max
    if isinstance(p, bool) or not isinstance(p, (int, float)) or not math.isfinite(p) or p <= 0:
        raise UsageError(f"p_max must be a positive finite pressure, got {p!r}")
    return float(p)


def check_finite(name: str, v: float) -> float:
    """``v`` as a float, a :class:`UsageError` unless it is a finite number."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise UsageError(f"{name} must be a finite number, got {v!r}")
    return float(v)
