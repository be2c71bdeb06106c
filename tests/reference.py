"""An independent reference for the statics: scipy DOP853 shooting written from DESIGN §2.

Shares no code with the package: its own equations, its own integrator (adaptive DOP853 at
tight tolerance) and its own root finder. Used only by the tests.
"""

from __future__ import annotations

import math
import warnings

from scipy.integrate import solve_ivp
from scipy.optimize import fsolve


def shoot(mu0, reaction, *, l0, e0, a_in, ei, ea, p, fx=0.0, fy=0.0, qx=0.0, qy=0.0,
          k_base=math.inf, beta=0.0, p0=0.0, rtol=1e-13, dense=False):
    """Integrate the rod from the base with base moment μ(0) = mu0; returns the tip state."""
    p_eff = max(p - p0, 0.0)
    fp, mp = p_eff * a_in, p_eff * a_in * e0
    ei_eff = ei * (1 + beta * p)
    ftx, fty = fx, fy - reaction

    def rhs(S, st):
        th, x, y, mu, s = st
        nx, ny = ftx + qx * (l0 - S), fty + qy * (l0 - S)
        str_ = 1 + (fp + nx * math.cos(th) + ny * math.sin(th)) / ea
        return [str_ * (mp + mu) / ei_eff, str_ * math.cos(th), str_ * math.sin(th),
                -str_ * (math.cos(th) * ny - math.sin(th) * nx), str_]

    th0 = (mp + mu0) / k_base
    sol = solve_ivp(rhs, (0.0, l0), [th0, 0.0, 0.0, mu0, 0.0], method="DOP853",
                    rtol=rtol, atol=1e-15, dense_output=dense)
    return sol


def free_state(mu_guess, **kw):
    """Free tip: solve μ(l0) = 0 for μ0 from ``mu_guess``. Returns (tip dict, mu0)."""
    def res(v):
        return [shoot(v[0], 0.0, **kw).y[3, -1]]

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # "not making progress" = at round-off
        mu0 = fsolve(res, [mu_guess], xtol=1e-14)[0]
    st = shoot(mu0, 0.0, **kw).y[:, -1]
    return {"theta": st[0], "x": st[1], "y": st[2], "length": st[4]}, mu0


def contact_state(mu_guess, r_guess, dy, **kw):
    """Tip on the plane y = dy: solve μ(l0) = 0 and y(l0) = dy for (μ0, R)."""
    def res(v):
        st = shoot(v[0], v[1], **kw).y[:, -1]
        return [st[3], st[2] - dy]

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mu0, r = fsolve(res, [mu_guess, r_guess], xtol=1e-14)
    st = shoot(mu0, r, **kw).y[:, -1]
    return {"theta": st[0], "x": st[1], "y": st[2], "length": st[4], "force": r}, (mu0, r)
