"""Many rod states at once: vectorised Newton and sensitivities through mapped CasADi calls.

Fits re-solve every row of a log many times with slightly changed parameters. Each row is
warm-started from its previous state, so all rows can take their Newton steps together: one
mapped call evaluates every row's residual and Jacobian. Rows whose warm Newton fails, changes
mode or loses stability are handed back for the full loading path.
"""

from __future__ import annotations

import functools

import casadi as ca
import numpy as np

from .rod import rod_newton_function
from .sensitivity import OUTPUTS, sensitivity_columns_function

TOL_MU, TOL_Y = 1e-13, 1e-13
MAX_NEWTON = 20


@functools.lru_cache(maxsize=None)
def _mapped_newton(contact: bool, n: int) -> ca.Function:
    return rod_newton_function(contact).map(n)


@functools.lru_cache(maxsize=None)
def _mapped_sensitivity(contact: bool, columns: tuple[str, ...], n: int) -> ca.Function:
    return sensitivity_columns_function(contact, columns).map(n)


def newton_many(contact: bool, u0: np.ndarray, c: np.ndarray, dy: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Newton on ``n`` rod states at once.

    Parameters
    ----------
    contact : contact states (unknowns ``[μ0, R]``) or free ones (``[μ0]``)
    u0 : ``(n, k)`` starting unknowns
    c : ``(n, N_PARAMS)`` parameter vectors
    dy : ``(n,)`` contact planes (contact only)

    Returns
    -------
    u, out, jac, ok
        Unknowns ``(n, k)``, rod outputs ``(n, 6)``, the Jacobian determinant ``(n,)`` and a
        converged flag ``(n,)``.
    """
    n, k = u0.shape
    fn = _mapped_newton(contact, n)
    cc = np.vstack([c.T, dy[None, :]]) if contact else c.T
    u = np.array(u0, dtype=float)
    scale = np.array([TOL_MU, TOL_Y][:k])
    done = np.zeros(n, dtype=bool)
    det = np.zeros(n)
    out = np.zeros((n, 6))
    for _ in range(MAX_NEWTON):
        r, J, o = fn(u.T, cc)
        r = np.asarray(r).T.reshape(n, k)
        J = np.asarray(J).reshape(k, n, k).transpose(1, 0, 2) if k > 1 else np.asarray(J).reshape(n, 1, 1)
        out = np.asarray(o).T
        finite = np.all(np.isfinite(r), axis=1) & np.all(np.isfinite(J.reshape(n, -1)), axis=1)
        done = finite & np.all(np.abs(r) <= scale, axis=1)
        det = np.linalg.det(J) if k > 1 else J[:, 0, 0]
        if np.all(done | ~finite):
            break
        todo = ~done & finite & (np.abs(det) > 0)
        du = np.zeros_like(u)
        du[todo] = np.linalg.solve(J[todo], -r[todo][..., None])[..., 0]
        lim = 0.5 * (np.abs(u[:, 0]) + 0.05)
        over = np.abs(du[:, 0]) > lim
        du[over] *= (lim[over] / np.abs(du[over, 0]))[:, None]
        u = u + du
    return u, out, det, done


def sensitivities_many(contact: bool, u: np.ndarray, c: np.ndarray, columns: tuple[str, ...],
                       dy: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Outputs ``(n, 5)`` (:data:`OUTPUTS`) and their sensitivities ``(n, 5, len(columns))``."""
    n = u.shape[0]
    fn = _mapped_sensitivity(contact, columns, n)
    if contact:
        y, jac = fn(u.T, c.T, dy[None, :])
    else:
        y, jac = fn(u.T, c.T)
    y = np.asarray(y).T
    jac = np.asarray(jac).reshape(len(OUTPUTS), n, len(columns)).transpose(1, 0, 2)
    return y, jac
