"""The loading-path engine (docs/solvers.md): natural-parameter continuation, one for every path.

A state is followed quasi-statically along a parameter ``x`` (the pressure, or the fraction of
an object's travel): each step predicts the state at ``x + h`` and corrects it by Newton; a step
that fails is cut by :attr:`Limits.cut` down to :attr:`Limits.floor`, a step that converges fast
lets the next one double. Between two accepted states an *event* may lie (a free tip reaching
the contact plane, a contact force falling through zero): it is located and the path restarts
in the other mode there (:func:`_switch`). Where no step of the smallest size converges (a fold,
a lost contact state) the user's failure hook decides: snap to the stable state ahead, end the
path, or raise.

Four paths use it, each supplying its corrector (predictor and Newton) and hooks:
:func:`usba_ctrl.solvers.continuation.follow` (the public solve's rod states),
:func:`usba_ctrl.solvers.continuation.zero_pressure_state` (the dead loads ramped onto a contact
plane at zero pressure, the load scale as parameter),
:func:`usba_ctrl.solvers.branch.branch` (the inverse model's sweep, with pressure derivatives and
exactly located folds) and :func:`usba_ctrl.contact.body.advance` (contact along the body, its
semismooth Newton as corrector). Their step limits and tolerances are the rows of
:data:`LIMITS`; the Newton tolerances and the early-end rule they share are here too.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar

TOL_MU = 1e-13  # N·m, the rod's tip moment
TOL_Y = 1e-13  # m, the tip's height on the contact plane
TOL_F = 1e-12  # N, contact force balance and complementarity
PREDICTED_TOL = 1e-2  # a residual predicted below 1 % of the tolerance ends Newton without evaluating it
MAX_TURN = 0.6  # rad: a step that turns the tip further is refused (a jump to another branch)
MAX_BISECTION = 60  # secant/bisection steps locating an event
BRACKET_RETRIES = 6  # trial pressures, each nearer the solved end, before an event counts as not located


@dataclass(frozen=True)
class Limits:
    """Step control and Newton limit of one kind of path (units of its parameter).

    ``max_step`` the longest step; a failed step longer than ``min_step`` is cut by ``cut``, to
    no less than ``floor``; a step that converged in at most ``fast`` Newton iterations doubles
    the next. With ``grid`` steps end on the multiples of ``max_step`` (samples at round
    pressures); with ``reset_after_jump`` the step goes back to ``max_step`` after an event or a
    snap. ``max_newton`` is the corrector's iteration limit.
    """

    max_step: float
    min_step: float
    floor: float
    fast: int
    max_newton: int
    cut: float = 4.0
    grid: bool = False
    reset_after_jump: bool = False


# The one table of step limits [Pa]: the public solve's forward path (folds located to 10 Pa; the
# paper's gauge reads to ±250 Pa), the inverse's branch sweep (samples every 2 kPa, folds located
# exactly from a 0.5 Pa step), contact along the body (semismooth Newton; 1 mm of object travel
# counts as a full step, :data:`usba_ctrl.contact.body.MAX_MOVE`); the zero-pressure load ramp
# onto a contact plane [fraction of the dead loads] (the rod's Newton, whose limit is the forward row's).
LIMITS = {
    "forward": Limits(max_step=2000.0, min_step=10.0, floor=10.0, fast=4, max_newton=12),
    "branch": Limits(max_step=2000.0, min_step=0.5, floor=0.25, fast=3, max_newton=30, grid=True,
                     reset_after_jump=True),
    "contact": Limits(max_step=1000.0, min_step=1.0, floor=1.0, fast=4, max_newton=20),
    "ramp": Limits(max_step=0.125, min_step=1e-4, floor=1e-4, fast=4, max_newton=12),
}


class _Stop:
    """The path ends here (a contact branch that ends, a state that cannot be followed on)."""

    def __repr__(self) -> str:
        return "STOP"


STOP: Any = _Stop()


class State(Protocol):
    """What the engine reads of a state: how many Newton iterations it took."""

    @property
    def iterations(self) -> int: ...


S = TypeVar("S", bound=State)
T = TypeVar("T", bound=State)


@dataclass(frozen=True)
class At(Generic[T]):
    """A state at the engine's parameter ``x`` where that is not the state's own pressure (a load
    scale, a fraction of a path): what :func:`march` steps along, with :func:`at_x` as position."""

    x: float
    state: T

    @property
    def iterations(self) -> int:
        return self.state.iterations


def at_x(a: At) -> float:
    """The parameter of an :class:`At`."""
    return a.x


def predicted_residual(norms: list[float]) -> float | None:
    """The next residual (in units of the tolerance) when the last two, ``norms[-2:]``, show
    quadratic convergence and it falls below ``PREDICTED_TOL``: ``ρ_k³/ρ_(k−1)²``; else ``None``."""
    if len(norms) < 2 or not norms[-1] < 1e-2 * norms[-2]:
        return None
    predicted = norms[-1] ** 3 / norms[-2] ** 2
    return predicted if predicted <= PREDICTED_TOL else None


def extrapolate(points: list[tuple[float, tuple[float, ...]]], x: float) -> tuple[float, ...]:
    """Lagrange extrapolation to ``x`` through the last (up to three) ``(x_i, u_i)`` of distinct ``x_i``."""
    pts: list[tuple[float, tuple[float, ...]]] = []
    for xi, ui in reversed(points):
        if len(pts) == 3 or any(xi == xj for xj, _ in pts):
            break
        pts.append((xi, ui))
    guess = [0.0] * len(pts[0][1])
    for i, (xi, ui) in enumerate(pts):
        w = math.prod((x - xj) / (xi - xj) for j, (xj, _) in enumerate(pts) if j != i)
        guess = [g + w * v for g, v in zip(guess, ui)]
    return tuple(guess)


def march(
    start: S,
    end: float,
    limits: Limits,
    correct: Callable[[S, list[S], float, bool], tuple[S | None, str]],
    failed: Callable[[S, list[S], S | None, float, str, bool], S | None],
    *,
    position: Callable[[S], float],
    step: float | None = None,
    previous: S | None = None,
    trail: tuple[S, ...] = (),
    event: Callable[[S, S], str | None] | None = None,
    cross: Callable[[S, S, str], S] | None = None,
    accept: Callable[[S], bool] | None = None,
    limit_step: Callable[[S, S, float], float] | None = None,
) -> tuple[S, bool]:
    """Follow ``start`` to the parameter ``end``: ``(last state, reached end)``.

    ``correct(state, trail, x, smallest)`` predicts and solves the state at ``x`` from ``state``
    (``trail``: the states since the last jump, oldest first, ``state`` last; ``smallest``: the
    step is as short as it gets), returning ``(state, "")`` or ``(None, why)``. On a failure,
    ``failed(state, trail, previous, x, why, smallest)`` returns the state to jump to, ``STOP``,
    or ``None`` (cut the step; at the smallest step that is an error). ``event(a, b)`` names an
    event between two states, ``cross(a, b, event)`` returns the state the path goes on from
    (:func:`_switch`) or ``STOP``. ``accept`` sees every accepted state and ends the path by
    returning ``True``; ``limit_step(a, b, h)`` may shorten the next step after an ordinary one.
    ``position`` reads a state's parameter; ``step`` is the first step (default ``max_step``);
    ``previous`` and ``trail`` the states before ``start``.
    """
    state, x = start, position(start)
    h = limits.max_step if step is None else step
    path = [*trail[-2:], start]
    prev = previous
    while x != end:
        if limits.grid:
            k = math.floor(x / limits.max_step + 1e-9) + 1
            x_next = min(k * limits.max_step, end, x + h)
        else:
            x_next = end if abs(end - x) <= h else x + math.copysign(h, end - x)
        smallest = h <= limits.min_step * (1 + 1e-9)
        nxt, why = correct(state, path, x_next, smallest)
        jumped = False
        if nxt is None:
            nxt = failed(state, path, prev, x_next, why, smallest)
            if nxt is None:
                if smallest:
                    raise RuntimeError("the failure hook neither jumped nor stopped at the smallest step")
                h = max(h / limits.cut, limits.floor)
                continue
            if nxt is STOP:
                return state, False
            jumped = True
        if event is not None and cross is not None:
            kind = event(state, nxt)
            if kind is not None:
                nxt, jumped = cross(state, nxt, kind), True
                if nxt is STOP:
                    return state, False
        prev, state, x = state, nxt, position(nxt)
        path = [nxt] if jumped else [*path[-2:], nxt]
        if accept is not None and accept(nxt):
            return state, x == end
        if jumped and limits.reset_after_jump:
            h = limits.max_step
            continue
        if nxt.iterations <= limits.fast:
            h = min(2 * h, limits.max_step)
        if not jumped and limit_step is not None:
            h = limit_step(prev, nxt, h)
    return state, True


def turn_limit(a: Any, b: Any, h: float, limits: Limits) -> float:
    """The next step after ``a → b`` such that the tip turns at most ¾ of :data:`MAX_TURN` in it
    at the rate of that step (``out[3]`` the tip angle, ``pressure`` the parameter)."""
    turn = abs(b.out[3] - a.out[3]) / max(abs(b.pressure - a.pressure), limits.min_step)
    return max(min(h, 0.75 * MAX_TURN / max(turn, 1e-12)), limits.min_step)


def _event(contact_dy: float | None, a: Any, b: Any) -> str | None:
    """``touch`` where the free tip reaches the plane ``y = contact_dy`` between states ``a`` and
    ``b``, ``lift`` where the plane's reaction ``u[1]`` falls below zero; else ``None``."""
    if contact_dy is None:
        return None
    if a.mode == "free" and b.out[2] >= contact_dy:
        return "touch"
    if a.mode == "contact" and b.u[1] < 0:
        return "lift"
    return None


def _switch(a: S, b: S, event: str, locate: Callable[[S, S, str], S | None],
            begin: Callable[[S, str], S], lost: Callable[[S, S], S] | None = None) -> S:
    """The event between ``a`` and ``b`` located (``locate``: the state at it, in ``a``'s mode)
    and the path begun in the other mode there (``begin(state, mode)``); where it cannot be
    located (``locate`` returns ``None``), ``lost(a, b)`` says how the path goes on. Without
    ``lost`` the locator raises instead."""
    at = locate(a, b, event)
    if at is None:
        if lost is None:
            raise RuntimeError(f"the {event} event's locator returned no state and the path has no fallback")
        return lost(a, b)
    return begin(at, "contact" if event == "touch" else "free")


def locate(g: Callable[[S], float], lo: S, hi: S, position: Callable[[S], float],
           solve_at: Callable[[S, S, float], S | None], what: str, tol: float = 1e-14,
           unit: tuple[float, str] = (1e3, "kPa")) -> S:
    """The state where ``g`` changes sign between ``lo`` and ``hi``, by secant steps (bisection once
    one end has stayed put twice). ``solve_at(lo, hi, x)`` gives the state at ``x`` on ``lo``'s
    branch or ``None``; raises :class:`~usba_ctrl.errors.ConvergenceError` where it cannot be
    located: the state before an event is never taken for it. ``unit``: the parameter's divisor
    and name in those messages."""
    from ..errors import ConvergenceError

    kept, kept_side = 0, ""
    for _ in range(MAX_BISECTION):
        ga, gb = g(lo), g(hi)
        xa, xb = position(lo), position(hi)
        x = xb - gb * (xb - xa) / (gb - ga) if gb != ga and kept < 2 else 0.5 * (xa + xb)
        if not min(xa, xb) < x < max(xa, xb):
            x = 0.5 * (xa + xb)
        mid = solve_at(lo, hi, x)
        if mid is None:
            raise ConvergenceError(
                f"could not locate the {what} between {xa / unit[0]:.6g} and {xb / unit[0]:.6g} {unit[1]} "
                "(Newton fails inside the bracket)")
        if abs(g(mid)) < tol or abs(xb - xa) < 1e-9:
            return mid
        side = "lo" if (g(mid) < 0) == (ga < 0) else "hi"
        if side == "lo":
            lo = mid
        else:
            hi = mid
        kept = kept + 1 if side == kept_side else 1
        kept_side = side
    raise ConvergenceError(f"could not locate the {what} between {position(lo) / unit[0]:.6g} and "
                           f"{position(hi) / unit[0]:.6g} {unit[1]} to tolerance")
