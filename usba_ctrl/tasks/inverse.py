"""The inverse model: the pressure for a target tip height, tip angle, tip position or grip force.

A gripper controller raises the pressure from zero; the answer it wants is the **smallest
pressure at which the loading path (docs/solvers.md) reaches the target**. So every query starts from
a *branch*: the forward model followed along the loading path from 0 to ``p_max`` in steps of
:data:`SWEEP_STEP` (smaller near folds), with the exact pressure derivative of every output at
every sample. The branch is a list of smooth pieces separated by events, each located exactly:

* ``touch`` — the free tip reaches the contact plane (the contact-onset pressure, a root of
  ``y_tip(P) = Δy``); the next piece is in contact, starting with ``R = 0``;
* ``lift`` — the plane's reaction falls to zero; the next piece is free;
* ``fold`` — a free branch ends at a limit point (``∂μ(l0)/∂μ(0) = 0``) and the actuator snaps
  (:func:`usba_ctrl.solvers.continuation.snap`) to the stable state ahead;
* ``branch_end`` — a contact branch ends at a limit point: above it the forward model has no
  state (the tip would slide off), so the reachable range ends there.

Folds are located on the branch parametrised by ``μ(0)`` (free) or ``R`` (contact), where they
are regular points, so a target reached just before a snap is not missed.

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

Branches are memoised per (actuator parameters, loads, plane, ``p_max``): a controller asking for
many grip forces on one plane pays for the sweep once (:func:`clear_cache` empties the memo).
"""

from __future__ import annotations

import functools
import math
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from typing import Sequence

import casadi as ca
import numpy as np
from scipy.optimize import brentq

from ..compiled import numeric
from ..errors import ConvergenceError, NoSolutionError, UsageError
from ..model.actuator import Actuator
from ..model.equilibrium import HANGING, Condition, Equilibrium
from ..model.rod import (
    N_PARAMS,
    PARAM_NAMES,
    moment_scale,
    param_vector,
    rod_function,
    rod_tangent_function,
)
from ..output.tables import rows_csv
from ..solvers.continuation import (
    TOL_MU,
    TOL_Y,
    PathState,
    apply_loads,
    check_plane,
    follow,
    predicted_residual,
    snap,
)
from ..solvers.sensitivity import OUTPUTS, param_index, sensitivities
from ..solvers.solve import equilibrium_from_state

TARGETS = ("tip_y", "tip_angle", "tip_xy", "force")
SWEEP_STEP = 2000.0  # Pa: the longest step of the sweep (27 ms → 9 ms a new plane against 500 Pa, same roots to 1e-12)
MIN_STEP = 0.5  # Pa: below this a failing step is a fold (then located exactly)
SNAP_DP = 1e-3  # Pa: how far past a fold the snapped state is taken (continuation.MIN_STEP)
MAX_NEWTON = 30
P_SCALE = 1e4  # Pa, nominal pressure for scaling the NLP
_IP = PARAM_NAMES.index("pressure")

# quantities a target or a parametrisation can fix: ("out", index) or ("v", index)
_OUT = {"tip_x": 1, "tip_y": 2, "tip_angle": 3}
_TOL_Q = {"tip_x": 1e-13, "tip_y": 1e-13, "tip_angle": 1e-13, "force": 1e-12, "mu0": 1e-14}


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


# ----------------------------------------------------------------------------------------------
# CasADi functions: one evaluation gives residuals, outputs and their Jacobians in v = [P, u]


@functools.lru_cache(maxsize=None)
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


def _symbols(contact: bool):
    c = ca.SX.sym("c", N_PARAMS)
    dy = ca.SX.sym("dy")
    v = ca.SX.sym("v", 3 if contact else 2)
    z = v[1:3] if contact else ca.vertcat(v[1], 0)
    cc = ca.vertcat(c[:_IP], v[0], c[_IP + 1:])
    out = rod_function()(z, cc)
    r = ca.vertcat(out[0], out[2] - dy) if contact else out[0]
    return v, c, dy, out, r


@functools.lru_cache(maxsize=None)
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
    opts = {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes", "ipopt.tol": 1e-13,
            "ipopt.acceptable_tol": 1e-10, "ipopt.max_iter": 200}
    return ca.nlpsol("inverse_nlp", "ipopt", {"x": x, "p": p, "f": f, "g": g}, opts)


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


def newton_at(mode: str, pressure: float, u0, c: np.ndarray, dy: float, max_iter: int = MAX_NEWTON) -> Sample | None:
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
    for it in range(MAX_NEWTON):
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


def _scales(act: Actuator, cond: Condition, mode: str) -> tuple[np.ndarray, np.ndarray]:
    m = act.a_in * act.e0 * P_SCALE + moment_scale(act, cond)
    f = act.a_in * P_SCALE * 0.01 + cond.load + 0.1
    sv = np.array([P_SCALE, m, f][: 3 if mode == "contact" else 2])
    sr = np.array([m, act.l0][: 2 if mode == "contact" else 1])
    return sv, sr


def ipopt_solve(branch: Branch, mode: str, weights: Sequence[float], targets: Sequence[float], v0,
                bracket: tuple[float, float]) -> tuple[np.ndarray, bool]:
    """Solve the inverse NLP from ``v0`` with the pressure in ``bracket``: ``(v, success)``."""
    solver = nlp_solver(mode == "contact")
    sv, sr = _scales(branch.act, branch.cond, mode)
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
# the branch: a sweep of the loading path with exact events


_CACHE: "OrderedDict[tuple, Branch]" = OrderedDict()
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
    m_tol, _ = _scales(act, cond, "contact")
    abs_tol = np.array([2e-3 * m_tol[1], 2e-3 * m_tol[2]])
    h = step
    prev: Sample | None = None
    while s.pressure < p_max:
        k = math.floor(s.pressure / step + 1e-9) + 1
        p_next = min(k * step, p_max, s.pressure + h)
        n, why = _try_step(s, prev, p_next, c, dy, abs_tol)
        if n is not None:
            event = _event(b, s, n)
            if event is not None:
                s, prev, h = _switch(b, s, n, event), None, step
                if s is None:
                    return b
                continue
            b.pieces[-1].append(n)
            prev, s = s, n
            if n.state.iterations <= 3:
                h = min(2 * h, step)
            continue
        # no root near the prediction, or it lost stability: does the branch fold before p_next?
        f = locate_fold(b, s, prev, p_next) if why == "fold?" else None
        if f is None and h > MIN_STEP:
            h = max(h / 4, MIN_STEP / 2)
            continue
        nxt = _fold(b, s, prev, f) if f is not None else _resync(b, s, min(p_max, s.pressure + 2 * MIN_STEP))
        if nxt is None:
            return b
        s, prev, h = nxt, None, step
    b.ends.append("p_max")
    return b


def _try_step(s: Sample, prev: Sample | None, p_next: float, c, dy, abs_tol) -> tuple[Sample | None, str]:
    """One continuation step with a second-order predictor: ``(sample, "")`` or ``(None, why)``."""
    dp = p_next - s.pressure
    pred = s.u + (s.du * dp if np.all(np.isfinite(s.du)) else 0.0)
    if prev is not None and prev.mode == s.mode and np.all(np.isfinite(prev.du)) and np.all(np.isfinite(s.du)):
        # second order: the change of the tangent over the last step
        pred = pred + 0.5 * (s.du - prev.du) / (s.pressure - prev.pressure) * dp**2
    n = newton_at(s.mode, p_next, pred, c, dy, max_iter=8)
    if n is None or n.jac == 0 or np.sign(n.jac) != np.sign(s.jac):
        return None, "fold?"
    err = np.abs(n.u - pred)
    if np.any(err > 0.25 * np.abs(n.u - s.u) + abs_tol[: err.size]):
        return None, "predictor"
    th_s, th_n = s.out[3], n.out[3]
    th_pred = th_s + (s.dout[3] * dp if math.isfinite(s.dout[3]) else 0.0)
    if abs(th_n - th_s) > 0.6 or abs(th_n - th_pred) > 0.25 * abs(th_n - th_s) + 0.02:
        return None, "predictor"
    return n, ""


def _event(b: Branch, s: Sample, n: Sample) -> str | None:
    if not b.contact:
        return None
    if s.mode == "free" and n.out[2] >= b.dy:
        return "touch"
    if s.mode == "contact" and n.v[2] < 0:
        return "lift"
    return None


def _interp(a: Sample, b: Sample, t: float) -> np.ndarray:
    return a.v + t * (b.v - a.v) if a.mode == b.mode else a.v


def _switch(b: Branch, s: Sample, n: Sample, event: str) -> Sample | None:
    """Locate a touch or lift between ``s`` and ``n`` exactly; start the next piece there."""
    kind, target = ("tip_y", b.dy) if event == "touch" else ("force", 0.0)
    qa, qb = s.q(kind), n.q(kind)
    t = (target - qa) / (qb - qa) if qb != qa else 0.5
    e = newton_square(s.mode, kind, target, _interp(s, n, t), b.c, b.dy, (s.pressure, n.pressure))
    if e is not None and not (s.pressure - 1e-9 <= e.pressure <= n.pressure + 1e-9 and e.jac * s.jac > 0):
        e = None
    if e is None:
        return _resync(b, s, n.pressure)
    b.pieces[-1].append(e)
    b.ends.append(event)
    if event == "touch":
        new = newton_at("contact", e.pressure, (e.v[1], 0.0), b.c, b.dy)
    else:
        new = newton_at("free", e.pressure, (e.v[1],), b.c, b.dy)
    if new is None:
        raise ConvergenceError(f"could not switch to the {'contact' if event == 'touch' else 'free'} state "
                               f"at {e.pressure / 1e3:.6g} kPa")
    b.pieces.append([new])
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
    b.pieces.append([new])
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
    b.pieces.append([new])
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
        if e.pressure > p_limit or e.pressure < s.pressure - MIN_STEP:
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
    e = newton_square(sa.mode, kind, target, _interp(sa, sb, t), b.c, b.dy, bracket)
    if not _in_bracket(e, sa, sb):
        w = np.zeros(4)
        w[{"tip_y": 1, "tip_angle": 2, "force": 3}[kind]] = 1.0 / _q_scale(b, kind) ** 2
        qt = np.zeros(4)
        qt[{"tip_y": 1, "tip_angle": 2, "force": 3}[kind]] = target
        v, _ = ipopt_solve(b, sa.mode, w, qt, _interp(sa, sb, t), bracket)
        e = newton_square(sa.mode, kind, target, v, b.c, b.dy, bracket)
        if not _in_bracket(e, sa, sb):
            return None
    return e


def _q_scale(b: Branch, kind: str) -> float:
    return {"tip_x": b.act.l0, "tip_y": b.act.l0, "tip_angle": 1.0, "force": 1.0}[kind]


def _in_bracket(e: Sample | None, sa: Sample, sb: Sample) -> bool:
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


def _condition(load: float, load_dir: float, gravity_dir: float | None, contact_dy: float | None = None) -> Condition:
    try:
        return Condition(0.0, float(load), float(load_dir), contact_dy, gravity_dir)
    except (TypeError, ValueError) as exc:
        raise UsageError(str(exc)) from None


def _p_max(act: Actuator, p_max: float | None) -> float:
    p = act.p_max_or_default if p_max is None else p_max
    if isinstance(p, bool) or not isinstance(p, (int, float)) or not math.isfinite(p) or p <= 0:
        raise UsageError(f"p_max must be a positive finite pressure, got {p!r}")
    return float(p)


def _check_finite(name: str, v: float) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise UsageError(f"{name} must be a finite number, got {v!r}")
    return float(v)


_WORDS = {"tip_y": ("tip y", 1e3, "mm"), "tip_angle": ("tip angle", math.degrees(1.0), "deg"),
          "force": ("grip force", 1.0, "N")}


def _unreachable(b: Branch, kind: str, target: float) -> NoSolutionError:
    name, f, unit = _WORDS[kind]
    lo, hi = reachable_range(b, kind)
    where = f"[0, {b.p_end / 1e3:.6g}] kPa"
    if kind == "force":
        lo = 0.0
        where = f"[{b.onset / 1e3:.6g}, {b.p_end / 1e3:.6g}] kPa (contact onset to " + (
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
    b = branch(act, _condition(load, load_dir, gravity_dir), _p_max(act, p_max))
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
    return _free_inverse(act, "tip_y", _check_finite("y", y), load, load_dir, gravity_dir, p_max)


def inverse_tip_angle(act: Actuator, angle: float, *, load: float = 0.0, load_dir: float = HANGING,
                      gravity_dir: float | None = HANGING, p_max: float | None = None) -> InverseResult:
    """The smallest pressure at which the free tip angle reaches ``angle`` [rad]; as :func:`inverse_tip_y`."""
    return _free_inverse(act, "tip_angle", _check_finite("angle", angle), load, load_dir, gravity_dir, p_max)


def inverse_tip_xy(act: Actuator, x: float, y: float, *, load: float = 0.0, load_dir: float = HANGING,
                   gravity_dir: float | None = HANGING, p_max: float | None = None) -> InverseResult:
    """The pressure in ``[0, p_max]`` that brings the free tip closest to ``(x, y)`` [m].

    The closest approach over the loading path (least squares); ties go to the smaller pressure.
    ``other_pressures`` are the other local minima of the distance, ``residual`` the distance and
    ``sensitivity`` the tip's speed along its path ``|d tip/dP|`` [m/Pa]. Each local minimum is
    solved by the IPOPT NLP in ``(P, μ0)`` and polished on the stationarity condition.
    """
    tx, ty = _check_finite("x", x), _check_finite("y", y)
    b = branch(act, _condition(load, load_dir, gravity_dir), _p_max(act, p_max))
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
    v, _ = ipopt_solve(b, sa.mode, w, np.array([tx, ty, 0.0, 0.0]), _interp(sa, sb, t), (sa.pressure, sb.pressure))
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
    f = _check_finite("force", force)
    dy = _check_finite("contact_dy", contact_dy)
    b = branch(act, _condition(load, load_dir, gravity_dir, dy), _p_max(act, p_max))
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


def contact_onset(act: Actuator, contact_dy: float, *, load: float = 0.0, load_dir: float = HANGING,
                  gravity_dir: float | None = HANGING, p_max: float | None = None) -> float:
    """The pressure [Pa] at which the free tip first reaches the plane ``y = contact_dy`` [m].

    Found exactly on the loading path (Newton on ``y_tip(P) = Δy`` with the equilibrium);
    below it ``solve`` has no contact state, above it the grip force rises from zero. Raises
    :class:`NoSolutionError` if the tip does not reach the plane below ``p_max``.
    """
    dy = _check_finite("contact_dy", contact_dy)
    b = branch(act, _condition(load, load_dir, gravity_dir, dy), _p_max(act, p_max))
    if b.onset is None:
        raise _no_contact(b)
    return b.onset


TABLE_COLUMNS = ("pressure_kpa", "mode", "tip_x_mm", "tip_y_mm", "tip_angle_deg", "length_mm",
                 "dtip_x_dp_mm_per_kpa", "dtip_y_dp_mm_per_kpa", "dtip_angle_dp_deg_per_kpa")
CONTACT_COLUMNS = ("force_n", "dforce_dp_n_per_kpa")
EVENTS = ("contact_onset", "lift_off", "fold", "snap", "branch_end")


def grasp_table(act: Actuator, pressures: Sequence[float], contact_dy: float | None = None, *,
                load: float = 0.0, load_dir: float = HANGING, gravity_dir: float | None = HANGING,
                p_max: float | None = None, include_events: bool = True) -> list[dict[str, object]]:
    """The loading path tabulated at ``pressures`` [Pa], for a controller's lookup table.

    Each row (public units) has :data:`TABLE_COLUMNS` — pressure, ``mode`` (``free``/``contact``),
    tip pose and its pressure derivatives — then with a plane :data:`CONTACT_COLUMNS` (the grip
    force, 0 while free, and its rate), and last ``event`` (empty on the rows asked for). With
    ``include_events``, rows are added at the exact pressures of the loading path's events up to
    the highest pressure asked for (:data:`EVENTS`): ``contact_onset`` (the contact side, ``R = 0``
    and its rate), ``lift_off``, ``fold`` (the last state before a snap-through; its rates are
    unbounded, left empty) and ``snap`` (the state it snaps to), and ``branch_end`` where a contact
    branch ends: above it the forward model has no state and no rows are given. Rows are in
    pressure order. The range considered is ``[0, max(p_max, max(pressures))]``.
    """
    ps = sorted(float(_check_finite("pressure", p)) for p in pressures)
    if any(p < 0 for p in ps):
        raise UsageError("pressures must not be negative")
    top = _p_max(act, p_max)
    if ps and ps[-1] > top:
        top = ps[-1]
    dy = None if contact_dy is None else _check_finite("contact_dy", contact_dy)
    b = branch(act, _condition(load, load_dir, gravity_dir, dy), top)
    rows: list[tuple[float, int, Sample, str]] = [(p, 0, state_at(b, p), "") for p in ps if p <= b.p_end]
    if include_events and ps:
        for k, end in enumerate(b.ends):
            last = b.pieces[k][-1]
            if last.pressure > ps[-1] and end != "branch_end":
                break
            if end == "touch":
                rows.append((last.pressure, 1, b.pieces[k + 1][0], "contact_onset"))
            elif end == "lift":
                rows.append((last.pressure, 1, b.pieces[k + 1][0], "lift_off"))
            elif end == "fold":
                rows.append((last.pressure, 1, last, "fold"))
                nxt = b.pieces[k + 1][0]
                if nxt.pressure <= ps[-1]:
                    rows.append((nxt.pressure, 2, nxt, "snap"))
            elif end == "branch_end" and ps[-1] > last.pressure:
                rows.append((last.pressure, 1, last, "branch_end"))
    rows.sort(key=lambda r: (r[0], r[1]))
    return [_row(s, dy is not None, event) for _, _, s, event in rows]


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
            if e is not None and _in_bracket(e, sa, sb):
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


def _row(s: Sample, plane: bool, event: str) -> dict[str, object]:
    row: dict[str, object] = {
        "pressure_kpa": s.pressure / 1e3, "mode": s.mode,
        "tip_x_mm": float(s.out[1]) * 1e3, "tip_y_mm": float(s.out[2]) * 1e3,
        "tip_angle_deg": math.degrees(s.out[3]), "length_mm": float(s.out[4]) * 1e3,
        "dtip_x_dp_mm_per_kpa": float(s.dout[1]) * 1e6, "dtip_y_dp_mm_per_kpa": float(s.dout[2]) * 1e6,
        "dtip_angle_dp_deg_per_kpa": math.degrees(s.dout[3]) * 1e3,
    }
    if plane:
        row["force_n"] = max(s.q("force"), 0.0)
        row["dforce_dp_n_per_kpa"] = s.dq("force") * 1e3
    row["event"] = event
    return row


def table_csv(rows: Sequence[dict[str, object]]) -> str:
    """CSV text of :func:`grasp_table` rows (NaN as an empty cell; the header alone without rows)."""
    return rows_csv(rows, TABLE_COLUMNS)


__all__ = ["InverseResult", "inverse_tip_y", "inverse_tip_angle", "inverse_tip_xy", "inverse_force",
           "contact_onset", "grasp_table", "table_csv", "branch", "clear_cache", "TARGETS"]
