"""The noise of a log, estimated from the log itself (docs/identification.md#noise-from-the-data).

A missing effect leaves a misfit that is smooth along a sweep's pressure; the noise is not. The
second difference of the residuals of three neighbouring rows of a sweep (in file order, where the
pressure runs one way), with the weights that cancel a constant and a linear trend in pressure,

    d = c₀·r₀ + c₁·r₁ + c₂·r₂,   c = (h₂, −(h₁ + h₂), h₁)·2/(h₁ + h₂)   (h the pressure steps),

keeps the noise and nearly none of a smooth misfit (a repeated row, ``h₁ = 0``, gives the plain
difference of the two repeats). Its variance is ``Σ c_j² (σ_k² + v·g_j)``, ``σ_k`` the sensor σ of
the measurement's class (positions, angles, forces) and ``g_j`` the row's gauge variance under
the declared half-width (the effective variance less the sensor's), ``v`` the gauge's variance
relative to the declared. ``(σ_pos², σ_ang², σ_force², v)`` are fitted by iteratively reweighted
non-negative least squares of ``d²`` on those terms (the Gaussian likelihood's scoring
iteration), with the declared values as a weak prior (:data:`PRIOR_N` pseudo-observations each),
and second differences beyond :data:`TRIM_Z2` of their fitted variance trimmed (an outlier; the
kept squares' mean is corrected by :data:`TRIM_BIAS`, that of noise trimmed the same way).
Neighbouring second differences overlap; their variance's information is reduced by
:data:`OVERLAP` (white noise: ``Var Σ d² = 140/72`` that of as many independent terms). A class
with fewer than :data:`MIN_EFFECTIVE` effective terms is *too small to estimate*: the declared σ
is kept.

The intervals are χ² intervals on ``n_eff = 2·σ⁴/Var(σ̂²)`` degrees of freedom.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np
from scipy import optimize, stats

from .logs import ExperimentLog
from .noise import Sigmas

if TYPE_CHECKING:
    from .identify import FitResult

CLASSES: dict[str, tuple[str, ...]] = {"position": ("tip_x", "tip_y", "length"),
                                       "angle": ("bend_angle", "contact_angle"), "force": ("force",)}
"""The sensor classes of :class:`usba_ctrl.experiments.noise.Sigmas` and their residual kinds."""
PUBLIC = {"position": ("mm", 1e3), "angle": ("deg", 180 / math.pi), "force": ("N", 1.0)}
PRIOR_N = 2.0  # the declared sensor σ weigh as this many independent squared residuals each
GAUGE_PRIOR_N = 10.0  # the declared gauge (a specified bound) weighs as this many
TRIM_Z2 = 9.0  # a second difference whose square exceeds this many times its variance is trimmed (3 σ)
TRIM_BIAS = float(stats.chi2.cdf(TRIM_Z2, 3) / stats.chi2.cdf(TRIM_Z2, 1))  # E[z² | z² < TRIM_Z2] of noise
OVERLAP = 72.0 / 140.0  # information of overlapping second differences against independent ones
MIN_EFFECTIVE = 2.0  # effective second differences (beyond the prior's) a class needs to be estimated
GAUGE_MIN_SHARE = 0.2  # the gauge is estimated only where it carries this share of the variance somewhere


@dataclass(frozen=True)
class ClassEstimate:
    """One sensor class's σ: declared, estimated (SI) with its 95 % interval, ``n_eff`` and whether
    the log was too small to estimate it (then ``used`` is the declared value)."""

    name: str
    declared: float
    estimate: float
    ci95: tuple[float, float]
    n_eff: float
    terms: int
    too_small: bool

    @property
    def used(self) -> float:
        """The σ the discovery uses: the estimate, or the declared value where the log is too small."""
        return self.declared if self.too_small else self.estimate

    @property
    def check(self) -> str:
        """``"consistent"``, ``"declared too large"`` or ``"declared too small"`` (the declared σ outside
        the interval), or ``"not estimated"``."""
        if self.too_small:
            return "not estimated"
        lo, hi = self.ci95
        return "declared too large" if self.declared > hi else "declared too small" if self.declared < lo else "consistent"


@dataclass(frozen=True)
class NoiseEstimate:
    """The noise estimated from a log (:func:`estimate_noise`).

    ``classes`` the sensor classes that the log measures; the gauge's half-width declared,
    estimated and its interval [Pa] (``None`` where the gauge's share of the variance is too small
    anywhere to tell, or the log too small); ``trimmed`` the second differences left out as outliers.
    """

    classes: tuple[ClassEstimate, ...]
    gauge_declared: float
    gauge_estimate: float | None
    gauge_ci95: tuple[float, float] | None
    trimmed: int

    def sigmas(self, declared: Sigmas) -> Sigmas:
        """The noise model to use: each class's :attr:`ClassEstimate.used`, and the gauge's declared
        bound (a specification: the estimate is a check, :attr:`gauge_check`; on a log it trades
        against the sensors' σ and a gross error on a steep row, so it is no bound)."""
        return replace(declared, **{c.name: c.used for c in self.classes})

    @property
    def gauge_check(self) -> str:
        """``"consistent"``, ``"declared too large"`` or ``"declared too small"`` (the declared
        half-width outside the estimate's interval), or ``"not estimated"``."""
        if self.gauge_ci95 is None:
            return "not estimated"
        lo, hi = self.gauge_ci95
        d = self.gauge_declared
        return "declared too large" if d > hi else "declared too small" if d < lo else "consistent"

    @property
    def too_small(self) -> bool:
        """Whether no class could be estimated."""
        return all(c.too_small for c in self.classes)


def _triples(result: FitResult, log: ExperimentLog, declared: Sigmas):
    """Per second difference: its class index, ``(d, Σc²·sensor, Σc²·gauge)``."""
    cls_of = {k: i for i, ks in enumerate(CLASSES.values()) for k in ks}
    cells = {(r.row, r.kind): r for r in result.residuals}
    pressure = {r.index: r.pressure for r in log.rows}
    out = []
    for sweep in log.sweeps():
        for kind in cls_of:
            seq = [cells[(r.index, kind)] for r in sweep.rows if (r.index, kind) in cells]
            for a, b, c in zip(seq, seq[1:], seq[2:]):
                h1, h2 = pressure[b.row] - pressure[a.row], pressure[c.row] - pressure[b.row]
                if h1 * h2 < 0 or h1 + h2 == 0:
                    continue  # the pressure turns (or three repeats): no trend to cancel
                w = np.array([h2, -(h1 + h2), h1]) * 2.0 / (h1 + h2)
                res = np.array([x.residual for x in (a, b, c)])
                s0 = declared.of(kind)
                g = np.array([max(x.sigma**2 - s0**2, 0.0) for x in (a, b, c)])
                out.append((cls_of[kind], float(w @ res), float(w @ w), float((w * w) @ g)))
    return out


def _irls(X: np.ndarray, y: np.ndarray, theta0: np.ndarray, cols: list[int], fixed: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray, dict[int, float]]:
    """The variance components ``cols`` (the others at ``fixed``) fitted to the squares ``y``:
    the estimate, which terms were kept (not trimmed) and each component's variance."""
    keep = np.ones(y.size, dtype=bool)
    theta = theta0.copy()
    theta[[k for k in range(theta.size) if k not in cols]] = fixed[[k for k in range(theta.size) if k not in cols]]
    prior_n = _prior_n(cols, theta.size - 1)
    for _ in range(30):
        m = np.maximum(X @ theta, 1e-300)
        w = np.where(keep, OVERLAP / (2 * m * m), 0.0)
        prior_w = prior_n / (2 * theta[cols] ** 2)  # their information at the current value
        A = np.vstack([X[:, cols] * np.sqrt(w)[:, None], np.diag(np.sqrt(prior_w))])
        rest = X @ np.where(np.isin(np.arange(theta.size), cols), 0.0, theta)
        b = np.concatenate([(y - rest) * np.sqrt(w), theta0[cols] * np.sqrt(prior_w)])
        new = theta.copy()
        new[cols] = np.maximum(optimize.nnls(A, b)[0], 1e-6 * theta0[cols])
        keep_new = y <= TRIM_Z2 * np.maximum(X @ new, 1e-300) / TRIM_BIAS
        done = np.allclose(new, theta, rtol=1e-6) and np.array_equal(keep_new, keep)
        theta, keep = new, keep_new
        if done:
            break
    m = np.maximum(X @ theta, 1e-300)
    w = np.where(keep, OVERLAP / (2 * m * m), 0.0)
    info = (X[:, cols] * w[:, None]).T @ X[:, cols] + np.diag(prior_n / (2 * theta[cols] ** 2))
    return theta, keep, dict(zip(cols, np.diag(np.linalg.pinv(info))))


def estimate_noise(result: FitResult, log: ExperimentLog, declared: Sigmas) -> NoiseEstimate:
    """The sensor σ of each class measured on ``log`` and the gauge's half-width, from ``result``'s
    residuals (a fit under the ``declared`` noise) by second differences along each sweep.

    The sensors' σ are fitted with the gauge at its declared bound (the noise model discovery uses);
    the gauge's own estimate, fitted with them, is a check.

    Parameters
    ----------
    result : a fit of some model to ``log`` (its residuals and effective σ)
    log : the log (the sweeps' order and logged pressures)
    declared : the declared noise (the prior, and the check)
    """
    names = list(CLASSES)
    terms = _triples(result, log, declared)
    measured = sorted({t[0] for t in terms})
    n_cls = len(names)
    theta0 = np.array([declared.of(CLASSES[n][0]) ** 2 for n in names] + [1.0])
    if not terms:
        return NoiseEstimate((), declared.gauge, None, None, 0)
    X = np.zeros((len(terms), n_cls + 1))
    y = np.zeros(len(terms))
    for i, (k, d, s, g) in enumerate(terms):
        X[i, k], X[i, n_cls], y[i] = s, g, d * d
    X *= TRIM_BIAS  # the kept squares' mean, noise trimmed at TRIM_Z2 (the variances are fitted untrimmed)
    theta, keep, var = _irls(X, y, theta0, measured, theta0)
    classes = []
    for k in measured:
        est = theta[k]
        n_eff = 2 * est * est / var[k] if var[k] > 0 else 0.0
        classes.append(ClassEstimate(names[k], math.sqrt(theta0[k]), math.sqrt(est), _chi2_interval(math.sqrt(est), n_eff),
                                     float(n_eff), int(np.sum(keep & (X[:, k] > 0))), bool(n_eff - PRIOR_N < MIN_EFFECTIVE)))
    g_est = g_ci = None
    if np.any(X[:, n_cls] > GAUGE_MIN_SHARE * (X[:, :n_cls] @ theta0[:n_cls] + X[:, n_cls])):
        both, _, var_g = _irls(X, y, theta0, measured + [n_cls], theta0)
        v = both[n_cls]
        n_eff = 2 * v * v / var_g[n_cls] if var_g[n_cls] > 0 else 0.0
        if n_eff - GAUGE_PRIOR_N >= MIN_EFFECTIVE:
            g_est = declared.gauge * math.sqrt(v)
            g_ci = _chi2_interval(g_est, n_eff)
    return NoiseEstimate(tuple(classes), declared.gauge, g_est, g_ci, int(np.sum(~keep)))


SCALE_TRIM_Z2 = 25.0  # the differences' scale trims only gross errors (5 σ): a class mixes rows of unlike noise


def difference_scale(result: FitResult, log: ExperimentLog) -> dict[str, tuple[float, float]]:
    """Per sensor class: the ratio ``λ²`` of the second differences' scatter to what ``result``'s
    effective variance predicts for them, and its effective number of terms (beyond
    :data:`SCALE_TRIM_Z2` trimmed, the trimmed mean's bias corrected).

    Under a noise model that is right ``λ² ≈ 1`` whatever the model's smooth misfit; the model's
    own χ²/n of the class against ``λ²`` is an F-test of its size that a mis-stated σ does not bias.
    """
    cells = {(r.row, r.kind): r for r in result.residuals}
    pressure = {r.index: r.pressure for r in log.rows}
    ratios: dict[str, list[float]] = {}
    for sweep in log.sweeps():
        for cls, kinds in CLASSES.items():
            for kind in kinds:
                seq = [cells[(r.index, kind)] for r in sweep.rows if (r.index, kind) in cells]
                for a, b, c in zip(seq, seq[1:], seq[2:]):
                    h1, h2 = pressure[b.row] - pressure[a.row], pressure[c.row] - pressure[b.row]
                    if h1 * h2 < 0 or h1 + h2 == 0:
                        continue
                    w = np.array([h2, -(h1 + h2), h1]) * 2.0 / (h1 + h2)
                    d = float(w @ np.array([x.residual for x in (a, b, c)]))
                    ratios.setdefault(cls, []).append(d * d / float((w * w) @ np.array([x.sigma**2 for x in (a, b, c)])))
    bias = float(stats.chi2.cdf(SCALE_TRIM_Z2, 3) / stats.chi2.cdf(SCALE_TRIM_Z2, 1))
    out = {}
    for cls, qs in ratios.items():
        q = np.array(qs)
        lam = float(np.median(q)) / stats.chi2.ppf(0.5, 1)
        kept = q
        for _ in range(20):
            kept = q[q <= SCALE_TRIM_Z2 * lam]
            new = float(np.mean(kept)) / bias if kept.size else lam
            if new == lam:
                break
            lam = new
        out[cls] = (lam, OVERLAP * kept.size)
    return out


def _prior_n(cols: Sequence[int], n_cls: int) -> np.ndarray:
    return np.array([GAUGE_PRIOR_N if k == n_cls else PRIOR_N for k in cols])


def _chi2_interval(sigma: float, n_eff: float) -> tuple[float, float]:
    """The 95 % interval of a σ estimated from ``n_eff`` squared residuals."""
    if not n_eff > 0:
        return (0.0, math.inf)
    low = stats.chi2.ppf(0.025, n_eff)
    return (sigma * math.sqrt(n_eff / stats.chi2.ppf(0.975, n_eff)), sigma * math.sqrt(n_eff / low) if low > 0 else math.inf)


def noise_json(est: NoiseEstimate) -> dict[str, object]:
    """The ``noise`` object of ``discover --json`` (public units)."""
    out: dict[str, object] = {}
    for c in est.classes:
        unit, f = PUBLIC[c.name]
        out[c.name] = {"unit": unit, "declared": c.declared * f,
                       "estimate": None if c.too_small and not math.isfinite(c.estimate) else c.estimate * f,
                       "ci95": [c.ci95[0] * f, c.ci95[1] * f] if math.isfinite(c.ci95[0]) else None,
                       "used": c.used * f, "n_eff": c.n_eff, "second_differences": c.terms,
                       "too_small": c.too_small, "check": c.check}
    out["gauge"] = {"unit": "kPa", "declared_halfwidth": est.gauge_declared / 1e3,
                    "estimate": None if est.gauge_estimate is None else est.gauge_estimate / 1e3,
                    "ci95": None if est.gauge_ci95 is None else [x / 1e3 for x in est.gauge_ci95],
                    "too_small": est.gauge_estimate is None, "check": est.gauge_check, "used": est.gauge_declared / 1e3}
    out["trimmed"] = est.trimmed
    out["too_small"] = est.too_small
    return out


def noise_text(est: NoiseEstimate) -> str:
    """A sentence per class: declared, estimated with its interval, and the check."""
    parts = []
    for c in est.classes:
        unit, f = PUBLIC[c.name]
        if c.too_small:
            parts.append(f"{c.name}: the log is too small to estimate it ({c.n_eff:.3g} effective second differences); "
                         f"the declared {c.declared * f:.3g} {unit} is used")
        else:
            parts.append(f"{c.name} σ = {c.estimate * f:.3g} {unit} (95 % {c.ci95[0] * f:.3g}–{c.ci95[1] * f:.3g}; "
                         f"declared {c.declared * f:.3g}: {c.check})")
    if est.gauge_estimate is not None:
        lo, hi = est.gauge_ci95
        parts.append(f"gauge ±{est.gauge_estimate / 1e3:.3g} kPa (95 % {lo / 1e3:.3g}–{hi / 1e3:.3g}; declared "
                     f"±{est.gauge_declared / 1e3:.3g}: {est.gauge_check}; the declared bound is used)")
    return "Noise from the log (second differences along each sweep): " + "; ".join(parts) + "."


__all__ = ["CLASSES", "ClassEstimate", "NoiseEstimate", "estimate_noise", "difference_scale", "noise_json",
           "noise_text"]
