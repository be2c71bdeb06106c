"""The paper's identification of EI and EA (eqs. 32–37, docs/identification.md).

Straight lines through the origin of the curvature ``K = θ/l_d`` and the strain
``ε = (l_d − l0)/l0`` against the logged pressure, on the zero-load, horizontal-plane rows;
``EI = A_in·e0/k_b``, ``EA = A_in/k_e``. No model runs but the final one, which scores the
identified actuator on every row. The full fit (:func:`usba_ctrl.experiments.identify.fit`)
starts from these lines (:func:`paper_estimate`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import stats

from ..errors import UsageError
from ..model.actuator import Actuator
from .logs import ExperimentLog, LogRow
from .predict import ErrorFigure, RowPrediction, predict_log, tip_distances


@dataclass(frozen=True)
class LinearFit:
    """A straight line through the origin, ``y = slope·x`` (SI), by least squares."""

    x: np.ndarray
    y: np.ndarray
    slope: float
    stderr: float
    ci95: tuple[float, float]
    residual_std: float

    @classmethod
    def through_origin(cls, x: np.ndarray, y: np.ndarray) -> LinearFit:
        """Fit ``y = k·x``; the slope's interval from the scatter about the line (Student t)."""
        sxx = float(x @ x)
        k = float(x @ y) / sxx
        r = y - k * x
        dof = x.size - 1
        s = math.sqrt(float(r @ r) / dof) if dof > 0 else math.nan
        se = s / math.sqrt(sxx)
        t = float(stats.t.ppf(0.975, dof)) if dof > 0 else math.nan
        return cls(x, y, k, se, (k - t * se, k + t * se), s)


@dataclass(frozen=True)
class PaperResult:
    """The paper's identification (eqs. 32–37).

    ``curvature`` fits ``K = θ/l_d`` [1/m] against the logged pressure [Pa], ``strain`` fits
    ``ε``; ``ei``/``ea`` with their standard errors, 95 % intervals (the slopes' intervals,
    inverted) and correlation; ``endpoint_error`` is the paper's mean tip distance on the
    identification rows [m] (the model with the identified EI/EA at the logged pressures);
    ``actuator`` is the identified actuator and ``predictions`` the model on every row of the log;
    ``endpoint`` is ``endpoint_error`` with its rows and the rows left out (no solution).
    """

    ei: float
    ea: float
    ei_stderr: float
    ea_stderr: float
    ei_ci95: tuple[float, float]
    ea_ci95: tuple[float, float]
    correlation: float
    curvature: LinearFit
    strain: LinearFit
    rows: tuple[LogRow, ...]
    endpoint_error: float
    actuator: Actuator
    predictions: tuple[RowPrediction, ...]
    endpoint: ErrorFigure

    @property
    def values(self) -> dict[str, float]:
        """``{"ei": …, "ea": …}`` (SI)."""
        return {"ei": self.ei, "ea": self.ea}


def paper_rows(log: ExperimentLog) -> tuple[LogRow, ...]:
    """The identification rows usable by the paper's method: measured length and bend angle, P > 0."""
    return tuple(r for r in log.identification_rows() if r.length is not None and r.bend_angle is not None and r.pressure > 0)


def paper_estimate(act: Actuator, log: ExperimentLog) -> tuple[LinearFit, LinearFit]:
    """The two straight-line fits of the paper's method (no model runs).

    Parameters
    ----------
    act : the geometry (``l0``)
    log : the experiment log; its :func:`paper_rows` are used

    Returns
    -------
    The curvature ``θ/l_d`` [1/m] and the strain against the logged pressure [Pa]; a
    :class:`UsageError` if fewer than 2 rows can be used.
    """
    rows = paper_rows(log)
    if len(rows) < 2:
        raise UsageError(
            f"{log.path}: the paper's identification needs at least 2 free rows with zero load, an empty "
            f"gravity_dir_deg (horizontal plane), a positive pressure and measured length_mm and bend_angle_deg; "
            f"found {len(rows)}"
        )
    p = np.array([r.pressure for r in rows])
    ld = np.array([r.length for r in rows])
    theta = np.array([r.bend_angle for r in rows])
    return LinearFit.through_origin(p, theta / ld), LinearFit.through_origin(p, (ld - act.l0) / act.l0)


def identify_paper(act: Actuator, log: ExperimentLog) -> PaperResult:
    """The paper's identification on ``log``'s zero-load horizontal-plane rows.

    Parameters
    ----------
    act : the geometry (``a_in``, ``e0``, ``l0``) and the effects the identified actuator keeps
    log : the experiment log

    Returns
    -------
    PaperResult
        Raises :class:`UsageError` where the rows do not bend and stretch with pressure.
    """
    kfit, efit = paper_estimate(act, log)
    if kfit.slope <= 0 or efit.slope <= 0:
        raise UsageError(f"{log.path}: the identification rows do not bend and stretch with pressure "
                         f"(curvature slope {kfit.slope:.3g}, strain slope {efit.slope:.3g})")
    num_ei, num_ea = act.a_in * act.e0, act.a_in
    ei, ea = num_ei / kfit.slope, num_ea / efit.slope

    def invert(num: float, ci: tuple[float, float]) -> tuple[float, float]:
        return (num / ci[1], num / ci[0] if ci[0] > 0 else math.inf)

    # both slopes are Σ P·e / Σ P²: their correlation (that of EI and EA, both decreasing in their
    # slope) from the residuals, P²-weighted (sandwich form)
    w = kfit.x**2
    rk, re = kfit.y - kfit.slope * kfit.x, efit.y - efit.slope * efit.x
    denom = math.sqrt(float((rk * rk) @ w) * float((re * re) @ w))
    corr = float((rk * re) @ w) / denom if denom > 0 else 0.0
    fitted = replace(act, ei=ei, ea=ea)
    preds = tuple(predict_log(fitted, log))
    id_index = {r.index for r in paper_rows(log)}
    endpoint = ErrorFigure.of(tip_distances([p for p in preds if p.row.index in id_index]))
    return PaperResult(
        ei=ei, ea=ea,
        ei_stderr=ei * kfit.stderr / kfit.slope, ea_stderr=ea * efit.stderr / efit.slope,
        ei_ci95=invert(num_ei, kfit.ci95), ea_ci95=invert(num_ea, efit.ci95),
        correlation=corr, curvature=kfit, strain=efit, rows=paper_rows(log),
        endpoint_error=endpoint.value, actuator=fitted, predictions=preds, endpoint=endpoint,
    )


__all__ = ["LinearFit", "PaperResult", "paper_rows", "paper_estimate", "identify_paper"]
