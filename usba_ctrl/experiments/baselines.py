"""The two baseline models the paper compares against (§6.2–6.3, Figs. 13 and 18): CBT and PCC.

Both are pure functions of ``(actuator, condition)`` that return a :class:`BaselineResult`
(SI, frozen, shape arrays read-only). They use the actuator's ``l0``, ``e0``, ``a_in``, ``ei``
and ``ea`` only: the effects of docs/effects.md (``actuator.effects``) and ``condition.gravity_dir``
are *not* part of these classical models and are ignored by construction. Loads follow
docs/model.md: pressure gives the tension ``F_p = P·A_in`` and the moment ``M_p = P·A_in·e0``; the
dead tip force is ``condition.tip_force = (F_x, F_y)``; a contact plane ``y = Δy`` pushes on the
tip with ``(0, −R)``, ``R ≥ 0``.

- :func:`cbt` — classical (small-deflection, linear Euler–Bernoulli) beam theory by
  superposition of the textbook cantilever cases.
- :func:`pcc` — a single constant-curvature arc whose curvature is set by the moment balance of
  the loads on the arc itself, evaluated at one section (the mid-point by default).

The paper's elliptic model is measured against these two, so each docstring states the exact
definition implemented.

References
----------
- S. P. Timoshenko and J. M. Gere, *Mechanics of Materials*; J. M. Gere, *Mechanics of
  Materials* (Appendix "Deflections and slopes of beams", cantilever cases: end moment
  ``w = M s²/(2EI)``, end load ``w = F s²(3L − s)/(6EI)``).
- The paper's refs. [21]–[23] (Benjamin et al., Gursel et al., Zhong et al.): constant-curvature
  models of soft actuators on an Euler–Bernoulli beam; refs. [24], [25] (Sadati et al., Alici
  et al.): piecewise constant curvature (PCC) models. The paper (Lin et al.) names these models
  but does not write down the CBT/PCC equations it used for Figs. 13 and 18, so the exact
  definitions below are this module's, stated so that results are reproducible.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from types import MappingProxyType

import numpy as np
from scipy.optimize import brentq

from ..errors import ConvergenceError, NoSolutionError
from ..model.actuator import Actuator
from ..model.equilibrium import Condition, state_summary

__all__ = ["BaselineResult", "cbt", "pcc", "BASELINES"]

DEFAULT_POINTS = 101
DEFAULT_STEPS = 16
_XTOL = 1e-15  # rad, root tolerance on the arc's tip angle
_RTOL = 4 * np.finfo(float).eps
_H0 = 1e-3  # rad, first half-width of the bracket search around the previous root
_HMAX = 8 * math.pi  # rad, widest bracket half-width searched
_TOL_CONTACT = 1e-12  # m, tip-height residual accepted for a PCC contact solve
_TOL_CONTACT_LEN = 1e-10  # m, |length residual| above which a sign change is a pole, not a root
_THETA_MIN = 1e-6  # rad, smallest tip angle of a contact arc on a plane above the base


@dataclass(frozen=True)
class BaselineResult:
    """The answer of a baseline model (SI). Shape arrays run from base to tip.

    Attributes
    ----------
    shape_type : str
        ``"cbt"`` or ``"pcc"``: which baseline produced it.
    tip_x, tip_y : float
        Tip position [m].
    tip_angle : float
        Tip tangent angle from +x, counter-clockwise [rad] (for CBT the slope ``w'(L)``).
    length : float
        Deformed length [m].
    x, y : numpy.ndarray
        The neutral axis sampled at equal steps of deformed arc length (CBT: of ``x = s``),
        read-only.
    force : float or None
        Contact reaction ``R ≥ 0`` [N] (the plane pushes on the tip with ``(0, −R)``) when the
        tip rests on the plane, else ``None`` (no plane, or the plane is not reached).
    contact_angle : float or None
        Tip angle in contact [rad], else ``None``.
    """

    shape_type: str
    tip_x: float
    tip_y: float
    tip_angle: float
    length: float
    x: np.ndarray
    y: np.ndarray
    force: float | None = None
    contact_angle: float | None = None

    def __post_init__(self) -> None:
        for name in ("x", "y"):
            arr = np.array(getattr(self, name), dtype=float)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def in_contact(self) -> bool:
        """Whether the tip rests on the contact plane."""
        return self.force is not None

    def summary(self) -> dict[str, float | str | None]:
        """Public summary in the CLI's units (mm, deg, N), with the keys of ``solve --json``."""
        return state_summary(self)


# --------------------------------------------------------------------------------------------
# input checks
# --------------------------------------------------------------------------------------------


def _check_inputs(actuator: Actuator, condition: Condition, n_points: int) -> None:
    if not isinstance(actuator, Actuator):
        raise ValueError(f"actuator must be an Actuator, got {type(actuator).__name__}")
    if not isinstance(condition, Condition):
        raise ValueError(f"condition must be a Condition, got {type(condition).__name__}")
    if condition.contact_dy is not None and condition.contact_dy < 0.0:
        raise ValueError(
            f"contact_dy must be >= 0 (the plane is on the bending side), got {condition.contact_dy!r} m"
        )
    if isinstance(n_points, bool) or not isinstance(n_points, (int, np.integer)) or n_points < 2:
        raise ValueError(f"n_points must be an integer >= 2, got {n_points!r}")


def _length(actuator: Actuator, tension: float) -> float:
    length = actuator.l0 * (1.0 + tension / actuator.ea)
    if not length > 0.0:
        raise ValueError(
            f"the axial load ({tension:.6g} N) compresses the actuator to zero length "
            f"(EA = {actuator.ea:.6g} N)"
        )
    return length


# --------------------------------------------------------------------------------------------
# CBT
# --------------------------------------------------------------------------------------------


def cbt(actuator: Actuator, condition: Condition, *, n_points: int = DEFAULT_POINTS) -> BaselineResult:
    """Classical (small-deflection) beam theory: a linear Euler–Bernoulli cantilever.

    Definition (all loads superposed on the *undeformed* axis, along +x):

    - ``F_p = P·A_in``, ``M_p = F_p·e0`` (docs/model.md); tip force ``(F_x, F_y)``; contact
      reaction ``(0, −R)``.
    - Length: ``L = l0·(1 + (F_p + F_x)/EA)`` (the bar's axial extension; ``R`` is transverse
      and does not change it).
    - Deflection, for ``s ∈ [0, L]`` (Gere, cantilever with end moment and end load)::

          w(s) = M_p s²/(2EI) + F_y,tot s²(3L − s)/(6EI),     F_y,tot = F_y − R

      shape ``x = s``, ``y = w(s)``; tip ``(L, w(L))``; tip angle ``w'(L) = M_p L/EI +
      F_y,tot L²/(2EI)`` (the slope, as linear theory gives it: no ``atan``).
    - Contact with the plane ``y = Δy``: ``w(L) = Δy`` with the reaction superposed gives
      ``R = (w_free(L) − Δy)·3EI/L³``, ``w_free(L) = M_p L²/(2EI) + F_y L³/(3EI)``. If
      ``R ≥ 0`` the tip is in contact (``force = R``, ``contact_angle = w'(L)`` with ``R``);
      if ``R < 0`` the plane is not reached and the free state is returned (``force = None``).

    This is the model the soft-robotics literature calls classical beam theory (the paper's §1
    and §6.2–6.3; its refs. [21]–[23] build on the same Euler–Bernoulli beam); the cantilever
    formulas are those of Timoshenko & Gere / Gere, *Mechanics of Materials*.

    Parameters
    ----------
    actuator : Actuator
        Geometry and stiffness (``l0``, ``e0``, ``a_in``, ``ei``, ``ea``); effects are ignored.
    condition : Condition
        Pressure [Pa], tip load [N] and direction [rad], optional contact plane [m].
    n_points : int, optional
        Number of shape samples (≥ 2).

    Returns
    -------
    BaselineResult
        With ``shape_type = "cbt"``.

    Raises
    ------
    ValueError
        On bad input, or an axial load that would shorten the beam to zero length.
    """
    _check_inputs(actuator, condition, n_points)
    ei = actuator.ei
    f_p = condition.pressure * actuator.a_in
    m_p = f_p * actuator.e0
    f_x, f_y = condition.tip_force
    length = _length(actuator, f_p + f_x)

    force: float | None = None
    f_y_tot = f_y
    if condition.contact_dy is not None:
        w_free = m_p * length**2 / (2 * ei) + f_y * length**3 / (3 * ei)
        r = (w_free - condition.contact_dy) * 3 * ei / length**3
        if r >= 0.0:
            force = float(r)
            f_y_tot = f_y - r

    s = np.linspace(0.0, length, n_points)
    w = m_p * s**2 / (2 * ei) + f_y_tot * s**2 * (3 * length - s) / (6 * ei)
    tip_y = m_p * length**2 / (2 * ei) + f_y_tot * length**3 / (3 * ei)
    tip_angle = m_p * length / ei + f_y_tot * length**2 / (2 * ei)
    w[-1] = tip_y
    return BaselineResult(
        shape_type="cbt",
        tip_x=float(length),
        tip_y=float(tip_y),
        tip_angle=float(tip_angle),
        length=float(length),
        x=s,
        y=w,
        force=force,
        contact_angle=float(tip_angle) if force is not None else None,
    )


# --------------------------------------------------------------------------------------------
# PCC
# --------------------------------------------------------------------------------------------


def _sinc(a: float) -> float:
    """``sin(a)/a``, exactly 1 at 0."""
    return math.sin(a) / a if a != 0.0 else 1.0


def _arc_point(s: float, kappa: float) -> tuple[float, float]:
    """Point at arc length ``s`` of a circular arc of curvature ``kappa`` from the origin along +x.

    ``(sin(κs)/κ, (1 − cos κs)/κ)`` written as ``s·sinc(κs)`` and ``s·sin(κs/2)·sinc(κs/2)``,
    exact as ``κ → 0``.
    """
    a = kappa * s
    return s * _sinc(a), s * math.sin(0.5 * a) * _sinc(0.5 * a)


class _PccArc:
    """The PCC residual for given loads, as a function of the arc's tip angle ``θ = κ·l_d``."""

    def __init__(self, actuator: Actuator, f_p: float, m_p: float, f_x: float, f_y: float, section: float):
        self.act = actuator
        self.f_p = f_p
        self.m_p = m_p
        self.f_x = f_x
        self.f_y = f_y
        self.sigma = section

    def length(self, theta: float) -> float:
        """``l_d = l0(1 + (F_p + F·t(σθ))/EA)``: tension at the moment section."""
        phi = self.sigma * theta
        return _length(self.act, self.f_p + self.f_x * math.cos(phi) + self.f_y * math.sin(phi))

    def load_moment(self, theta: float, length: float) -> float:
        """Moment of the tip force about the section at ``σ·l_d`` (counter-clockwise +)."""
        kappa = theta / length
        xt, yt = _arc_point(length, kappa)
        xs, ys = _arc_point(self.sigma * length, kappa)
        return (xt - xs) * self.f_y - (yt - ys) * self.f_x

    def residual(self, theta: float) -> float:
        """``EI·κ − M_p − M_load`` [N·m] at tip angle ``θ``."""
        length = self.length(theta)
        return self.act.ei * theta / length - self.m_p - self.load_moment(theta, length)

    def tip(self, theta: float) -> tuple[float, float, float]:
        """Tip ``(x, y)`` and length of the arc of tip angle ``θ``."""
        length = self.length(theta)
        xt, yt = _arc_point(length, theta / length)
        return xt, yt, length

    def contact(self, theta: float, dy: float) -> tuple[float, float, float]:
        """The contact equations at tip angle ``θ`` with the tip on ``y = dy > 0``.

        The tip height fixes the length, ``l = dy·θ/(1 − cos θ)``; the moment balance (linear in
        ``R``) then gives the reaction ``R``; the residual is the length equation
        ``l − l0(1 + (F_p + (F − (0, R))·t_σ)/EA)`` [m]. Returns ``(residual, R, l)``; the
        residual is ``nan`` where the arc's tip cannot be at ``dy`` or ``R`` has no lever arm.
        """
        sig = self.sigma
        xt1, yt1 = _arc_point(1.0, theta)  # unit-length arc, curvature θ
        xs1, ys1 = _arc_point(sig, theta)
        if not yt1 > 0.0:
            return math.nan, math.nan, math.nan
        length = dy / yt1
        gx, gy = length * (xt1 - xs1), length * (yt1 - ys1)
        if gx == 0.0:
            return math.nan, math.nan, length
        r = (self.m_p + gx * self.f_y - gy * self.f_x - self.act.ei * theta / length) / gx
        phi = sig * theta
        tension = self.f_p + self.f_x * math.cos(phi) + (self.f_y - r) * math.sin(phi)
        return length - self.act.l0 * (1.0 + tension / self.act.ea), r, length


def _brentq(f: Callable[[float], float], a: float, b: float) -> float:
    root, info = brentq(f, a, b, xtol=_XTOL, rtol=_RTOL, maxiter=200, full_output=True, disp=False)
    if not info.converged:
        raise ConvergenceError(f"PCC: brentq did not converge on [{a:.6g}, {b:.6g}] ({info.flag})")
    return float(root)


def _nearest_root(
    f: Callable[[float], float],
    x0: float,
    lo: float = -math.inf,
    hi: float = math.inf,
    tol: float | None = None,
) -> float:
    """The root of ``f`` nearest ``x0`` in ``[lo, hi]``.

    Two frontiers move away from ``x0`` in doubling steps; the first sub-interval with a sign
    change on either side is refined by ``brentq``. With ``tol``, a refined point where
    ``|f| > tol`` is a pole, not a root, and the search moves past it; ``nan`` values are skipped.
    """
    f0 = f(x0)
    if f0 == 0.0:
        return x0
    h = _H0
    left = right = (x0, f0)
    left_open, right_open = x0 > lo, x0 < hi
    while (left_open or right_open) and h <= _HMAX:
        roots = []
        for side in (-1, 1):
            if side < 0 and not left_open or side > 0 and not right_open:
                continue
            xp, fp = left if side < 0 else right
            xn = max(x0 - h, lo) if side < 0 else min(x0 + h, hi)
            fn = f(xn)
            a, b, fa, fb = (xn, xp, fn, fp) if side < 0 else (xp, xn, fp, fn)
            if fn == 0.0:
                roots.append(xn)
            elif math.isfinite(fa) and math.isfinite(fb) and (fa < 0.0) != (fb < 0.0):
                root = _brentq(f, a, b)
                if tol is None or abs(f(root)) <= tol:
                    roots.append(root)
            if side < 0:
                left, left_open = (xn, fn), xn > lo
            else:
                right, right_open = (xn, fn), xn < hi
        if roots:
            return min(roots, key=lambda r: abs(r - x0))
        h *= 2.0
    raise NoSolutionError(f"PCC: no equilibrium arc within {_HMAX:.3g} rad of tip angle {x0:.6g} rad")


class _PccPath:
    """The loading path of docs/solvers.md for the PCC arc, parameterised by ``t ∈ [0, 2]``.

    ``t ∈ [0, 1]``: the dead load ramps as ``t·F`` at zero pressure; ``t ∈ [1, 2]``: the
    pressure ramps as ``(t − 1)·P`` at full load. A contact reaction ``(0, −R)`` is added on top.
    """

    def __init__(self, actuator: Actuator, condition: Condition, section: float):
        self.act = actuator
        self.p = condition.pressure
        self.f_x, self.f_y = condition.tip_force
        self.sigma = section

    def arc(self, t: float, r: float = 0.0) -> _PccArc:
        lam = min(t, 1.0)
        p = max(t - 1.0, 0.0) * self.p
        f_p = p * self.act.a_in
        return _PccArc(self.act, f_p, f_p * self.act.e0, lam * self.f_x, lam * self.f_y - r, self.sigma)

    def grid(self, steps: int) -> list[float]:
        ts: list[float] = []
        if self.f_x != 0.0 or self.f_y != 0.0:
            ts += [k / steps for k in range(1, steps + 1)]
        if self.p > 0.0:
            ts += [1.0 + k / steps for k in range(1, steps + 1)]
        return ts


def _tip_y(arc: _PccArc, theta: float) -> float:
    return arc.tip(theta)[1]


def _contact_angle(path: _PccPath, t: float, dy: float, theta0: float) -> tuple[float, float]:
    """Contact state ``(θ, R)`` at path point ``t``: the contact arc nearest ``θ0``."""
    arc = path.arc(t)
    theta = _nearest_root(
        lambda th: arc.contact(th, dy)[0], theta0, _THETA_MIN, 2 * math.pi - _THETA_MIN, _TOL_CONTACT_LEN
    )
    return theta, arc.contact(theta, dy)[1]


def _pcc_follow(
    actuator: Actuator, condition: Condition, section: float, steps: int
) -> tuple[_PccArc, float, float | None]:
    """Follow the PCC arc along the loading path; the final arc, its tip angle and ``R`` (or ``None``)."""
    path = _PccPath(actuator, condition, section)
    dy = condition.contact_dy
    theta, r = 0.0, None  # straight and free at t = 0
    t_prev = 0.0
    for t in path.grid(steps):
        if r is not None:
            theta_c, r_c = _contact_angle(path, t, dy, theta)
            if r_c >= 0.0:
                theta, r = theta_c, r_c
            else:  # lift-off: the free arc at t, nearest the last contact arc
                theta, r = _nearest_root(path.arc(t).residual, theta), None
            t_prev = t
            continue
        theta_new = _nearest_root(path.arc(t).residual, theta)
        if dy is not None and _tip_y(path.arc(t), theta_new) >= dy:
            # onset inside (t_prev, t]: the free tip rises through the plane (R = 0 there)
            theta_start = theta

            def gap_free(tt: float) -> float:
                arc = path.arc(tt)
                return _tip_y(arc, _nearest_root(arc.residual, theta_start)) - dy

            t_on = _brentq(gap_free, t_prev, t)
            theta_on = _nearest_root(path.arc(t_on).residual, theta_start)
            theta_c, r_c = _contact_angle(path, t, dy, theta_on)
            if r_c >= 0.0:
                theta, r = theta_c, r_c
            else:  # touched and left within the step
                theta = theta_new
        else:
            theta = theta_new
        t_prev = t
    return path.arc(t_prev, 0.0 if r is None else r), theta, r


def _pcc_straight_contact(actuator: Actuator, condition: Condition, section: float) -> tuple[float, float]:
    """The plane ``y = 0``: the straight arc pressed on it; ``(length, R)``."""
    f_p = condition.pressure * actuator.a_in
    f_x, f_y = condition.tip_force
    length = _length(actuator, f_p + f_x)
    return length, f_y + f_p * actuator.e0 / ((1.0 - section) * length)


def _pcc_straight_result(length: float, n_points: int, force: float) -> BaselineResult:
    return BaselineResult(
        shape_type="pcc",
        tip_x=float(length),
        tip_y=0.0,
        tip_angle=0.0,
        length=float(length),
        x=np.linspace(0.0, length, n_points),
        y=np.zeros(n_points),
        force=float(force),
        contact_angle=0.0,
    )


def _pcc_result(arc: _PccArc, theta: float, n_points: int, force: float | None) -> BaselineResult:
    length = arc.length(theta)
    kappa = theta / length
    s = np.linspace(0.0, length, n_points)
    a = kappa * s
    half = 0.5 * a
    # s·sinc(a) and s·sin(a/2)·sinc(a/2); numpy's sinc(x) is sin(πx)/(πx)
    x = s * np.sinc(a / math.pi)
    y = s * np.sin(half) * np.sinc(half / math.pi)
    tip_x, tip_y = _arc_point(length, kappa)
    x[-1], y[-1] = tip_x, tip_y
    return BaselineResult(
        shape_type="pcc",
        tip_x=float(tip_x),
        tip_y=float(tip_y),
        tip_angle=float(theta),
        length=float(length),
        x=x,
        y=y,
        force=force,
        contact_angle=float(theta) if force is not None else None,
    )


def pcc(
    actuator: Actuator,
    condition: Condition,
    *,
    section: float = 0.5,
    n_points: int = DEFAULT_POINTS,
    steps: int = DEFAULT_STEPS,
) -> BaselineResult:
    """Constant curvature (a single PCC segment) with the curvature from the arc's own moment balance.

    Definition. The shape is a circular arc from the clamped base along +x, of deformed length
    ``l_d`` and curvature ``κ``, tip angle ``θ = κ·l_d``: ``x(s) = sin(κs)/κ``,
    ``y(s) = (1 − cos κs)/κ`` (exact as ``κ → 0``). With ``F = (F_x, F_y)`` the total tip force
    (dead load plus the contact reaction ``(0, −R)``) and the *moment section* at arc length
    ``σ·l_d`` (point ``r_σ``, tangent ``t_σ = (cos σθ, sin σθ)``)::

        EI·κ = M_p + M_load(κ),   M_load = (x_t − x_σ)·F_y − (y_t − y_σ)·F_x
        l_d  = l0·(1 + (F_p + F·t_σ)/EA)

    i.e. the bending moment and the wall tension of docs/model.md (moment of the distal loads about
    the section; tension along its tangent), evaluated *on the arc* at that one section, with
    ``M_p = P·A_in·e0`` and ``F_p = P·A_in``. The unknown ``θ`` solves this 1-D equation.

    **Convention chosen: the mid-point, σ = 1/2** (``section=0.5``; ``section=0.0`` gives the
    base-section variant, the "global moment balance about the clamp"). Justification: the
    constant-curvature models of the paper's refs. [21]–[23] (Benjamin et al., Gursel et al.,
    Zhong et al.) represent the whole Euler–Bernoulli beam by one curvature ``κ = M/EI``, and
    the PCC models of refs. [24], [25] (Sadati et al., Alici et al.) give each segment one
    curvature from the moment of the loads on it; for a single segment the mid-point is the
    section whose moment equals the segment's mean moment when the moment varies linearly (a
    tip force on a straight beam), so this PCC reproduces the exact linear tip rotation
    ``F L²/(2EI)`` of the cantilever, where the base section would double it. The paper does not
    write down which section it used; this choice is ours. With no load, both conventions
    coincide with the exact model: ``κ = M_p/EI``, ``l_d = l0(1 + P·A_in/EA)``, and that case is
    computed in closed form.

    Branch: the state is followed along the loading path of docs/solvers.md (the dead load ramped at
    zero pressure, then the pressure ramped, ``steps`` steps each), each step taking the root
    nearest the previous one (so after a fold the arc snaps to the nearest remaining root).

    Contact with the plane ``y = Δy`` (``Δy ≥ 0``): along the same path, contact starts where
    the free tip rises through the plane (the onset, found by ``brentq`` on the path
    parameter; ``R = 0`` there). In contact, ``R ≥ 0`` is the reaction for which the arc's tip
    height is ``Δy``: the two equations (moment balance and tip height) are reduced to one, in
    ``θ``: the tip height fixes ``l_d = Δy·θ/(1 − cos θ)``, the moment balance (linear in ``R``)
    gives ``R(θ)``, and the length equation above is the 1-D residual, solved with
    ``scipy.optimize.brentq`` for the root nearest the previous contact arc (poles, where the
    reaction passes through the moment section, are rejected). This is the same solution as
    "find ``R`` such that ``y_t(R) = Δy``", but without its folds: at fixed ``R`` the arc can
    have several roots ``θ``, and a root chosen per ``R`` jumps between them. ``contact_angle =
    θ``, the arc's tip angle. If ``R`` falls below 0 at a step, the tip lifts off (free arc
    again). A plane the tip never reaches leaves the free state, with ``force = None``. The
    plane ``Δy = 0`` is met by the straight arc: ``R = F_y + M_p/((1 − σ)·l_d)`` with
    ``l_d = l0(1 + (F_p + F_x)/EA)``, when that is ``≥ 0``.

    Note (linear limit, for choosing ``section``): for a tip force ``F_y`` on an unpressurised
    beam the arc gives ``θ_t = (1 − σ)F_y L²/EI``, ``y_t ≈ (1 − σ)F_y L³/(2EI)`` and, pressed
    onto ``Δy = 0``, ``R = M_p/((1 − σ)L)``. Linear beam theory has ``F_y L²/(2EI)``,
    ``F_y L³/(3EI)`` and ``3M_p/(2L)``: ``σ = 1/2`` matches the tip rotation, ``σ = 1/3`` the
    tip deflection and the blocked force, ``σ = 0`` none of them (rotation and deflection
    twice / 1.5 times too large, force 2/3).

    Parameters
    ----------
    actuator : Actuator
        Geometry and stiffness (``l0``, ``e0``, ``a_in``, ``ei``, ``ea``); effects are ignored.
    condition : Condition
        Pressure [Pa], tip load [N] and direction [rad], optional contact plane [m].
    section : float, optional
        Fraction ``σ ∈ [0, 1)`` of the arc length at which the moment balance is taken
        (default 0.5, the mid-point).
    n_points : int, optional
        Number of shape samples (≥ 2).
    steps : int, optional
        Continuation steps per loading stage (≥ 1).

    Returns
    -------
    BaselineResult
        With ``shape_type = "pcc"``.

    Raises
    ------
    ValueError
        On bad input, or an axial load that would shorten the arc to zero length.
    NoSolutionError
        If no equilibrium arc is found near the loading path.
    ConvergenceError
        If a root search fails, or a contact solve ends off the plane.
    """
    _check_inputs(actuator, condition, n_points)
    if isinstance(section, bool) or not isinstance(section, (int, float)) or not 0.0 <= section < 1.0:
        raise ValueError(f"section must be a number in [0, 1), got {section!r}")
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be an integer >= 1, got {steps!r}")
    section = float(section)
    f_x, f_y = condition.tip_force
    if condition.contact_dy == 0.0:
        length, r = _pcc_straight_contact(actuator, condition, section)
        if r >= 0.0:
            return _pcc_straight_result(length, n_points, r)
        condition = replace(condition, contact_dy=None)  # the tip hangs below the plane y = 0
    if condition.contact_dy is None and f_x == 0.0 and f_y == 0.0:
        # closed form: κ = M_p/EI, l_d = l0(1 + F_p/EA)
        f_p = condition.pressure * actuator.a_in
        arc = _PccArc(actuator, f_p, f_p * actuator.e0, 0.0, 0.0, section)
        theta = f_p * actuator.e0 / actuator.ei * _length(actuator, f_p)
        return _pcc_result(arc, theta, n_points, None)
    arc, theta, r = _pcc_follow(actuator, condition, section, int(steps))
    if r is not None:
        residual = _tip_y(arc, theta) - condition.contact_dy
        if not abs(residual) <= _TOL_CONTACT:
            raise ConvergenceError(
                f"PCC contact: the tip ends {residual:.3g} m off the plane (the arc changed branch)"
            )
    return _pcc_result(arc, theta, n_points, r)


BASELINES: Mapping[str, Callable[..., BaselineResult]] = MappingProxyType({"cbt": cbt, "pcc": pcc})
"""The baseline models by ``shape_type`` name (read-only)."""
