"""The noise model of identification: what a logged measurement is, and how far from the model it
may lie (docs/identification.md).

Each measured cell of a log row (:data:`KINDS`) has a sensor σ (:class:`Sigmas`). The logged
pressure is a reading with a uniform ±h error (paper: h = 0.25 kPa), which near 10 kPa moves the
tip by tens of mm. The fit (:func:`usba_ctrl.experiments.identify.fit`) uses the effective
variance: per row the residual vector has covariance ``diag(σ_sensor²) + Cov_P(outputs)``, the
second term being the spread of the row's outputs over the gauge's error (:func:`row_weights`).
To first order that is ``g·gᵀ·σ_P²`` with ``g = ∂(outputs)/∂P`` (σ_P² = h²/3); the fit computes it
from three Gauss–Legendre sigma points of the uniform error, which equals the tangent form where
the outputs are smooth in P and stays right where they are not (near a fold). The model runs at
the gauge's expected true pressure (:func:`gauge_moments`: the logged value; below ``h`` the
clipping at 0 shifts it) and each row's prediction carries the gauge's mean effect
``E[y] − y(P̄)``. Residuals are whitened by the covariance's Cholesky factor (:func:`whiten`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..errors import UsageError
from ..model.equilibrium import Condition
from .logs import ExperimentLog, LogRow

KINDS: tuple[str, ...] = ("tip_x", "tip_y", "length", "bend_angle", "force", "contact_angle")
"""Residual kinds; each is the :class:`LogRow` attribute of the same name."""

GAUGE_BIAS = True  # correct each row's prediction by the gauge's mean effect E[y] − y(P̄)
FAILED_RESIDUAL = 1e3  # whitened residual of a row the model cannot solve at a trial point


@dataclass(frozen=True)
class Sigmas:
    """Measurement noise of the residual kinds (SI) and the gauge's half-width.

    ``position`` is the σ of tip coordinates and lengths [m], ``angle`` of bend and contact
    angles [rad], ``force`` of contact forces [N]; ``gauge`` is the half-width ``h`` of the
    uniform gauge error [Pa] (σ_P = h/√3).
    """

    position: float = 1e-3
    angle: float = math.radians(0.5)
    force: float = 0.01
    gauge: float = 250.0

    def __post_init__(self) -> None:
        for name in ("position", "angle", "force"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise UsageError(f"sigma {name} must be a positive finite number, got {v!r}")
        if not (math.isfinite(self.gauge) and self.gauge >= 0):
            raise UsageError(f"the gauge half-width must be a finite number >= 0, got {self.gauge!r}")

    def of(self, kind: str) -> float:
        """The sensor σ of residual ``kind`` (SI)."""
        if kind in ("tip_x", "tip_y", "length"):
            return self.position
        if kind in ("bend_angle", "contact_angle"):
            return self.angle
        return self.force


def gauge_moments(logged: float, half_width: float) -> tuple[float, float]:
    """Mean and variance of the true pressure given a reading: ``max(logged + U(−h, h), 0)`` [Pa, Pa²]."""
    h = half_width
    if h == 0:
        return logged, 0.0
    if logged >= h:
        return logged, h * h / 3
    top = logged + h
    mean = top * top / (4 * h)
    second = top**3 / (6 * h)
    return mean, max(second - mean * mean, 0.0)


@dataclass(frozen=True)
class FitRow:
    """A log row's measured cells with their noise: ``kinds`` (of :data:`KINDS`), their values and
    sensor σ (SI), the row's sweep label, its condition at the gauge's expected true pressure and
    the gauge's variance ``var_p`` there [Pa²]."""

    row: LogRow
    sweep: str
    cond: Condition  # at the gauge's expected true pressure
    kinds: tuple[str, ...]
    measured: np.ndarray
    sigma: np.ndarray
    var_p: float


def fit_rows(log: ExperimentLog, sigmas: Sigmas) -> list[FitRow]:
    """Every row of ``log`` with at least one measured cell, as a :class:`FitRow` under ``sigmas``."""
    labels = {r.index: s.label for s in log.sweeps() for r in s.rows}
    out = []
    for r in log.rows:
        kinds = tuple(k for k in KINDS if getattr(r, k) is not None)
        if not kinds:
            continue
        mean, var = gauge_moments(r.pressure, sigmas.gauge)
        out.append(FitRow(r, labels[r.index], replace(r.condition(), pressure=mean), kinds,
                          np.array([getattr(r, k) for k in kinds]), np.array([sigmas.of(k) for k in kinds]), var))
    return out


def row_weights(rows: Sequence[FitRow], evals: Sequence[tuple[np.ndarray, ...] | None],
                spread: Sequence[tuple[np.ndarray, np.ndarray] | None] | None
                ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per row, the lower Cholesky factor of the residual covariance and the gauge's bias.

    Parameters
    ----------
    rows : the measured rows
    evals : per row, the model's outputs of its kinds, their Jacobian in the parameters and
        ``∂/∂P`` (``None`` where the model has no solution)
    spread : per row, the mean and covariance of its outputs over the gauge's error (sigma points,
        ``None`` where a point has no solution), or ``None`` for the tangent form

    Returns
    -------
    With ``spread``: ``diag(σ²) + Cov_gauge`` and the bias ``E[y] − y(P̄)``; without: the tangent
    ``diag(σ²) + g gᵀ σ_P²`` and no bias.
    """
    chol, bias = [], []
    for fr, ev, sp in zip(rows, evals, spread or [None] * len(rows)):
        cov = np.diag(fr.sigma**2)
        b = np.zeros(len(fr.kinds))
        if sp is not None and ev is not None:
            cov = cov + sp[1]
            b = sp[0] - ev[0] if GAUGE_BIAS else b
        elif ev is not None:
            g = ev[2]
            cov = cov + fr.var_p * np.outer(g, g)
        chol.append(np.linalg.cholesky(cov))
        bias.append(b)
    return chol, bias


def lower_solve(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``L⁻¹ b`` for a small lower-triangular ``L`` (a row's few measurements) by forward substitution.

    For these 1–5-row systems this is ~100× faster than LAPACK's ``trsm``, whose threads spin on
    a busy machine.
    """
    x = np.array(b, dtype=float)
    for i in range(L.shape[0]):
        x[i] = (x[i] - L[i, :i] @ x[:i]) / L[i, i]
    return x


def whiten(rows: Sequence[FitRow], evals: Sequence[tuple[np.ndarray, ...] | None],
           weights: tuple[list[np.ndarray], list[np.ndarray]], n_par: int) -> tuple[np.ndarray, np.ndarray]:
    """The whitened residual vector ``L⁻¹(model + bias − measured)`` of every row and its Jacobian
    (``n_par`` columns); a row without a solution gets :data:`FAILED_RESIDUAL` and zero derivatives."""
    res, jac = [], []
    for fr, ev, L, b in zip(rows, evals, *weights):
        if ev is None:
            res.append(np.full(len(fr.kinds), FAILED_RESIDUAL))
            jac.append(np.zeros((len(fr.kinds), n_par)))
            continue
        res.append(lower_solve(L, ev[0] + b - fr.measured))
        jac.append(lower_solve(L, ev[1]))
    return np.concatenate(res), np.vstack(jac)


__all__ = ["KINDS", "Sigmas", "gauge_moments", "FitRow", "fit_rows", "row_weights", "lower_solve", "whiten"]
