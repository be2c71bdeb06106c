"""Elliptic integrals by quadrature against scipy (never against the module itself)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import special

from usba_ctrl.model.elliptic_integrals import (
    ellipd,
    ellipe,
    ellipf,
    ellippi,
    gauss_legendre_panels,
    integrals,
)

TOL = 1e-12  # absolute, relative where |value| > 1


def ref_pi(n, phi, m):
    """Π(n; φ|m): Carlson's form for |φ| ≤ π/2, extended by Π(φ + jπ) = Π(φ) + 2j·Π(n|m)."""
    n, phi, m = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (n, phi, m)))
    j = np.round(phi / np.pi)
    r = phi - j * np.pi
    s, c = np.sin(r), np.cos(r)
    part = s * special.elliprf(c * c, 1 - m * s * s, 1) + n / 3 * s**3 * special.elliprj(
        c * c, 1 - m * s * s, 1, 1 - n * s * s
    )
    complete = special.elliprf(0, 1 - m, 1) + n / 3 * special.elliprj(0, 1 - m, 1, 1 - n)
    return part + 2 * j * complete


def references(phi, m, n):
    return special.ellipkinc(phi, m), special.ellipeinc(phi, m), ref_pi(n, phi, m)


def scaled_error(value, ref):
    return np.max(np.abs(np.asarray(value) - ref) / np.maximum(1.0, np.abs(ref)))


def delta(t, m):
    return math.sqrt(1 - m * math.sin(t) ** 2)


def test_rule_is_normalised_and_exact_on_polynomials():
    for panels in (1, 3):
        u, w = gauss_legendre_panels(8, panels)
        assert u.shape == w.shape == (8 * panels,)
        assert np.all((u > 0) & (u < 1))
        for k in range(16):  # 8-point Gauss is exact up to degree 15 on each panel
            assert abs(w @ u**k - 1 / (k + 1)) < 1e-15


def test_grid_against_scipy():
    m = np.concatenate([np.linspace(-50, 0.9, 96), [-1e-9, 0.0, 1e-9]])[:, None, None]
    phi = np.linspace(-np.pi, np.pi, 121)[None, :, None]
    n = np.linspace(-0.5, 0.5, 5)[None, None, :]
    f, e, p, _ = integrals(0.0, phi, m, n)
    rf, re_, rp = references(phi, m, n)
    assert scaled_error(f, rf) < TOL
    assert scaled_error(e, re_) < TOL
    assert scaled_error(p, rp) < TOL


def test_pi_beyond_half_period():
    phi = np.linspace(-2 * np.pi, 2 * np.pi, 241)[:, None]
    for m in (-50.0, -3.0, 0.0, 0.6, 0.9):
        for n in (-0.5, 0.25, 0.5):
            assert scaled_error(ellippi(n, phi, m), ref_pi(n, phi, m)) < TOL


def test_documented_accuracy_close_to_one():
    # The module docstring's table for m → 1 (the inflectional family's k² → 1).
    phi = np.linspace(0, np.pi / 2, 401)
    assert scaled_error(ellipf(phi, 0.99), special.ellipkinc(phi, 0.99)) < 1e-12
    short = phi[phi <= 1.5]
    assert scaled_error(ellipf(short, 0.999), special.ellipkinc(short, 0.999)) < 1e-12
    assert scaled_error(ellipf(phi, 0.999), special.ellipkinc(phi, 0.999)) < 1e-7
    assert scaled_error(ellippi(0.3, phi, 0.999), ref_pi(0.3, phi, 0.999)) < 1e-7


@settings(max_examples=300, deadline=None, derandomize=True)
@given(
    a=st.floats(-2 * math.pi, 2 * math.pi),
    b=st.floats(-2 * math.pi, 2 * math.pi),
    m=st.floats(-50, 0.9),
    n=st.floats(-0.5, 0.5),
)
def test_interval_property(a, b, m, n):
    got = integrals(a, b, m, n)
    ref_a, ref_b = references(a, m, n), references(b, m, n)
    for value, ra, rb in zip(got[:3], ref_a, ref_b):
        scale = max(1.0, abs(ra), abs(rb))
        assert abs(value - (rb - ra)) <= TOL * scale
    assert math.isclose(got[3], -integrals(b, a, m, n)[3], rel_tol=1e-13, abs_tol=1e-13)


@pytest.mark.parametrize("m", [-50.0, -2.0, -0.1, 0.1, 0.5, 0.9])
def test_d_is_f_minus_e_over_m(m):
    phi = np.linspace(-np.pi, np.pi, 101)
    ref = (special.ellipkinc(phi, m) - special.ellipeinc(phi, m)) / m
    assert scaled_error(ellipd(phi, m), ref) < TOL


def test_d_at_m_zero_is_elementary():
    phi = np.linspace(-2 * np.pi, 2 * np.pi, 201)
    exact = phi / 2 - np.sin(2 * phi) / 4
    assert np.max(np.abs(ellipd(phi, 0.0) - exact)) < 4e-15


@pytest.mark.parametrize("sym", [ca.SX, ca.MX])
def test_symbolic_matches_numeric(sym):
    a, b, m, n = (sym.sym(name) for name in "abmn")
    fn = ca.Function("elliptic", [a, b, m, n], list(integrals(a, b, m, n)))
    for point in [(0.3, -5.1, -20.0, 0.4), (-1.0, 2.5, 0.0, 0.0), (0.7, 6.2, 0.85, -0.5)]:
        symbolic = [float(v) for v in fn(*point)]
        numeric = integrals(*point)
        np.testing.assert_allclose(symbolic, numeric, rtol=1e-14, atol=1e-14)
        a0, b0, m0, n0 = point
        ref = np.subtract(references(b0, m0, n0), references(a0, m0, n0))
        assert scaled_error(symbolic[:3], ref) < TOL


def test_symbolic_wrappers_and_derivatives():
    # d/db of the integrals is the integrand at b, also across the period jumps of the reduction.
    phi, m, n = ca.SX.sym("phi"), ca.SX.sym("m"), ca.SX.sym("n")
    values = ca.vertcat(ellipf(phi, m), ellipe(phi, m), ellippi(n, phi, m), ellipd(phi, m))
    fn = ca.Function("f", [phi, m, n], [values, ca.jacobian(values, phi)])
    cases = [(1.0, 0.5, 0.2), (2.0, -30.0, -0.4), (-4.4, 0.8, 0.5), (math.pi / 2, 0.3, 0.1)]
    for p, mm, nn in cases:
        val, jac = (np.asarray(v).ravel() for v in fn(p, mm, nn))
        ref = references(p, mm, nn)
        assert scaled_error(val[:3], np.array(ref)) < TOL
        d, s2 = delta(p, mm), math.sin(p) ** 2
        np.testing.assert_allclose(jac, [1 / d, d, 1 / ((1 - nn * s2) * d), s2 / d], rtol=1e-12)
