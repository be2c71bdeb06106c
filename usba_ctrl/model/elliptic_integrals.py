"""Incomplete elliptic integrals by Gauss–Legendre quadrature, in CasADi or numpy (docs/model.md, docs/libraries.md).

With ``Δ(t) = sqrt(1 − m sin²t)``, over an interval ``[a, b]`` (any reals, ``b < a`` allowed)::

    F  = ∫ dt / Δ                      first kind
    E  = ∫ Δ dt                        second kind
    Pi = ∫ dt / ((1 − n sin²t) Δ)      third kind, characteristic n
    D  = ∫ sin²t / Δ dt                = (F − E)/m, but exact and smooth at m = 0

Method
------
The integrands are even and π-periodic, so with ``j = floor(φ/π + 1/2)`` and ``r = φ − jπ``
(``|r| ≤ π/2``) the integral from 0 is ``G(φ) = Q(r) + 2j·Q(π/2)``, where ``Q(r)`` is one
``NODES``-point Gauss–Legendre rule on ``[0, r]``. Then ``∫_a^b = G(b) − G(a)``. This keeps every
near-real singularity of the integrand (``t = jπ ± i·asinh(1/√−m)`` for ``m < 0``,
``t = π/2 + jπ ± i·acosh(1/√m)`` for ``0 < m < 1``) at an end of a rule, where Gauss–Legendre
converges much faster than at an interior point, and it makes the cost independent of
``|b − a|``. Three rules (``r_a``, ``r_b`` and the complete one, whose nodes are constants)
share the node values of all four integrals, and ``E = F − m·D`` is the same quadrature sum.

Measured accuracy (``NODES = 40``, float64; max error over a grid against scipy's
``ellipkinc``/``ellipeinc`` and Carlson's form of Π, n in [−0.5, 0.5]; absolute, relative
where |value| > 1)::

    m                 φ range          F, Pi      E
    [−50, −10]        |φ| ≤ 2π         5e-15      2e-15
    [−10, 0.95]       |φ| ≤ 2π         3e-15      2e-15
    0.99              |φ| ≤ 2π         1e-13      3e-15
    0.999             0 ≤ φ ≤ 1.5      1e-14      2e-15
    0.999             0 ≤ φ ≤ π/2      2e-8       1e-11   (worst at φ = π/2, i.e. K(m))
    0.9999            0 ≤ φ ≤ π/2      1e-5       3e-9
    −200, −1000, −1e4 |φ| ≤ π          3e-12, 6e-9, 7e-7

The error grows as the singularity nears the real axis: ``m → 1`` (near φ = π/2 + jπ) and
``m → −∞`` (near φ = jπ). ``m ≥ 1`` is outside the domain. For symbolic scalar inputs,
``casadi.Function('f', [a, b, m, n], integrals(a, b, m, n))`` has 2,059 SX instructions
(1,655 with 32 nodes, which is still 3e-13 on m ≥ −50 but 4e-11 at m = 0.99).

All four are returned as casadi expressions when any input is a casadi SX/MX/DM (scalars), and
as numpy values (broadcast over the inputs) otherwise.
"""

from __future__ import annotations

import math
from functools import cache
from typing import Any

import casadi as ca
import numpy as np

NODES = 40

_CASADI_TYPES = (ca.SX, ca.MX, ca.DM)


@cache
def gauss_legendre_panels(nodes: int = NODES, panels: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Composite Gauss–Legendre rule on ``[0, 1]``.

    Parameters
    ----------
    nodes : Gauss–Legendre nodes per panel.
    panels : number of equal panels.

    Returns
    -------
    u, w : nodes in ``[0, 1]`` and their weights (``sum(w) == 1``), each ``nodes·panels`` long.
        Read-only arrays (cached).
    """
    if nodes < 1 or panels < 1:
        raise ValueError(f"nodes and panels must be positive, got {nodes}, {panels}")
    x, w = np.polynomial.legendre.leggauss(nodes)
    starts = np.arange(panels)[:, None] / panels
    u = (starts + (1 + x) / (2 * panels)).ravel()
    wu = np.tile(w / (2 * panels), panels)
    u.setflags(write=False)
    wu.setflags(write=False)
    return u, wu


def _is_casadi(*args: Any) -> bool:
    return any(isinstance(v, _CASADI_TYPES) for v in args)


def _integrands(s2: Any, m: Any, n: Any, sqrt: Any) -> tuple[Any, Any, Any]:
    inv_delta = 1 / sqrt(1 - m * s2)
    return inv_delta, s2 * inv_delta, inv_delta / (1 - n * s2)


def _reduce(phi: Any, floor: Any) -> tuple[Any, Any]:
    j = floor(phi / math.pi + 0.5)
    return j, phi - j * math.pi


def _integrals_casadi(a: Any, b: Any, m: Any, n: Any, nodes: int) -> tuple[Any, ...]:
    u, w = gauss_legendre_panels(nodes)
    u_dm, w_dm = ca.DM(u), ca.DM(w)

    def rule(s2: Any, r: Any) -> list[Any]:
        return [r * ca.dot(w_dm, f) for f in _integrands(s2, m, n, ca.sqrt)]

    j_a, r_a = _reduce(a, ca.floor)
    j_b, r_b = _reduce(b, ca.floor)
    q_a = rule(ca.sin(r_a * u_dm) ** 2, r_a)
    q_b = rule(ca.sin(r_b * u_dm) ** 2, r_b)
    complete = rule(ca.DM(np.sin(0.5 * math.pi * u) ** 2), 0.5 * math.pi)
    f, d, p = (qb - qa + 2 * (j_b - j_a) * c for qa, qb, c in zip(q_a, q_b, complete))
    return f, f - m * d, p, d


def _integrals_numpy(a: Any, b: Any, m: Any, n: Any, nodes: int) -> tuple[Any, ...]:
    u, w = gauss_legendre_panels(nodes)
    a, b, m, n = (np.asarray(v, dtype=float)[..., None] for v in (a, b, m, n))

    def rule(r: np.ndarray) -> list[np.ndarray]:
        s2 = np.sin(r * u) ** 2
        return [r[..., 0] * (f @ w) for f in _integrands(s2, m, n, np.sqrt)]

    j_a, r_a = _reduce(a, np.floor)
    j_b, r_b = _reduce(b, np.floor)
    q_a, q_b = rule(r_a), rule(r_b)
    complete = rule(np.full_like(r_a, 0.5 * math.pi))
    dj = (j_b - j_a)[..., 0]
    f, d, p = (qb - qa + 2 * dj * c for qa, qb, c in zip(q_a, q_b, complete))
    out = (f, f - m[..., 0] * d, p, d)
    if out[0].ndim == 0:
        return tuple(float(v) for v in out)
    return out


def integrals(
    a: Any, b: Any, m: Any, n: Any = 0.0, *, nodes: int = NODES
) -> tuple[Any, Any, Any, Any]:
    """F, E, Π and D over ``[a, b]`` with parameter ``m`` and characteristic ``n``.

    Parameters
    ----------
    a, b : interval ends (any reals; ``b < a`` gives the negated integral).
    m : parameter, ``m < 1`` (accurate to ~1e-14 for −50 ≤ m ≤ 0.95, see the module docstring).
    n : characteristic of Π, ``n < 1``.
    nodes : Gauss–Legendre nodes per rule.

    Returns
    -------
    F, E, Pi, D : casadi expressions if any input is SX/MX/DM (scalars), else floats or numpy
        arrays broadcast over the inputs.
    """
    if _is_casadi(a, b, m, n):
        return _integrals_casadi(a, b, m, n, nodes)
    return _integrals_numpy(a, b, m, n, nodes)


def ellipf(phi: Any, m: Any) -> Any:
    """Incomplete elliptic integral of the first kind F(φ|m) (scipy ``ellipkinc``)."""
    return integrals(0.0, phi, m, 0.0)[0]


def ellipe(phi: Any, m: Any) -> Any:
    """Incomplete elliptic integral of the second kind E(φ|m) (scipy ``ellipeinc``)."""
    return integrals(0.0, phi, m, 0.0)[1]


def ellippi(n: Any, phi: Any, m: Any) -> Any:
    """Incomplete elliptic integral of the third kind Π(n; φ|m)."""
    return integrals(0.0, phi, m, n)[2]


def ellipd(phi: Any, m: Any) -> Any:
    """D(φ|m) = ∫₀^φ sin²t/Δ dt = (F − E)/m, exact at m = 0."""
    return integrals(0.0, phi, m, 0.0)[3]
