"""The effect registry: physics the paper's base model leaves out (docs/effects.md).

Each effect declares its parameters (public key, unit, bounds, the factor to SI) and how it
changes the rod equations. The rod model builds its equations as a :class:`RodTerms` and lets
every effect rewrite it, so an effect is a local change: add an :class:`Effect` to
:data:`REGISTRY` and the rod, identification and discovery pick it up.

Every effect is always present in the compiled equations; an inactive effect simply gets its
neutral parameter values, which leave the equations exactly as the base model's.

Nothing here comes from a log or a truth. Each parameter's bounds are physical limits (the
reasons are beside :data:`REGISTRY`); a fit starts from the effect switched off where that value
is admissible (``w = 0``, ``β = 0``, ``P0 = 0``, ``taper = 0``, ``w_tip = 0``), else from the centre of the physical range
(``k_base``: the geometric centre, √(0.5·10⁴) ≈ 71 N·m/rad, a stiff clamp), and moves in
coordinates scaled by the range (:class:`EffectParam`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import casadi as ca

from ..errors import UsageError


@dataclass(frozen=True)
class EffectParam:
    """One parameter of an effect.

    ``symbol`` names it inside the code (values in SI); ``key`` is the public name used in TOML
    and JSON, in the unit its name carries; ``to_si`` multiplies a public value into SI.
    ``lower``, ``upper``, ``neutral`` (switches the effect off) and ``typical`` are SI.

    The bounds are physical limits, not a prior: values outside them are not this actuator
    (each effect's reasons are beside it in :data:`REGISTRY`). ``typical`` is a realistic size,
    the example in docs/effects.md; it makes synthetic truths and is never the fit's
    start nor its scale. The fit (:func:`usba_ctrl.experiments.identify.fit`) owes nothing to a log
    or a truth: it starts from :attr:`start` and moves in the coordinate :attr:`log_scaled` /
    :attr:`scale`, all from the bounds and the neutral value alone.
    """

    symbol: str
    key: str
    unit: str
    to_si: float
    lower: float
    upper: float
    neutral: float
    typical: float

    @property
    def log_scaled(self) -> bool:
        """Whether the fit moves in ``log`` of the value: a positive range over more than two decades."""
        return self.lower > 0 and self.upper / self.lower > 100

    @property
    def scale(self) -> float:
        """The size of one unit of the fit's linear coordinate: a tenth of the physical range."""
        return (self.upper - self.lower) / 10

    @property
    def start(self) -> float:
        """The fit's neutral start: the effect off where that value is admissible (inside the bounds),
        else the centre of the range (geometric for a log-scaled one)."""
        if math.isfinite(self.neutral) and self.lower <= self.neutral <= self.upper:
            return self.neutral
        return math.sqrt(self.lower * self.upper) if self.log_scaled else 0.5 * (self.lower + self.upper)


@dataclass(frozen=True)
class RodTerms:
    """Symbolic pieces of the rod equations that effects may rewrite.

    ``pressure`` drives ``F_p = P·A_in`` and ``M_p = P·A_in·e0``; ``ei`` is the bending
    stiffness; ``q`` the distributed dead load per reference length (x, y); ``base_angle`` maps
    the base bending moment ``m(0)`` to ``θ(0)``; ``tip_force`` is the dead tip force (x, y);
    ``taper`` makes the stiffness ``ei·(1 − taper·S/l0)`` along the reference length.
    """

    pressure: Any
    ei: Any
    q: tuple[Any, Any]
    base_angle: Callable[[Any], Any]
    gauge_pressure: Any
    gravity_dir: Any
    gravity_on: Any
    tip_force: tuple[Any, Any] = (0, 0)
    taper: Any = 0


@dataclass(frozen=True)
class Effect:
    """A named effect: its parameters and how it rewrites :class:`RodTerms`."""

    name: str
    description: str
    params: tuple[EffectParam, ...]
    apply: Callable[[RodTerms, tuple[Any, ...]], RodTerms]
    kind: str = "physics"

    def neutral(self) -> tuple[float, ...]:
        """SI parameter values that leave the base model unchanged."""
        return tuple(p.neutral for p in self.params)


def _self_weight(t: RodTerms, v: tuple[Any, ...]) -> RodTerms:
    (w,) = v
    w_on = w * t.gravity_on
    return replace(t, q=(t.q[0] + w_on * ca.cos(t.gravity_dir), t.q[1] + w_on * ca.sin(t.gravity_dir)))


def _base_compliance(t: RodTerms, v: tuple[Any, ...]) -> RodTerms:
    (k,) = v
    previous = t.base_angle
    return replace(t, base_angle=lambda m0: previous(m0) + m0 / k)


def _pressure_stiffening(t: RodTerms, v: tuple[Any, ...]) -> RodTerms:
    (beta,) = v  # 1/Pa
    return replace(t, ei=t.ei * (1 + beta * t.gauge_pressure))


def _pressure_threshold(t: RodTerms, v: tuple[Any, ...]) -> RodTerms:
    (p0,) = v
    # switched off (p0 = 0) the pressure passes unchanged, so its derivative at P = 0 stays 1
    return replace(t, pressure=ca.if_else(p0 > 0, ca.fmax(t.pressure - p0, 0), t.pressure))


def _stiffness_taper(t: RodTerms, v: tuple[Any, ...]) -> RodTerms:
    (taper,) = v
    return replace(t, taper=taper)


def _tip_weight(t: RodTerms, v: tuple[Any, ...]) -> RodTerms:
    (w_tip,) = v
    w_on = w_tip * t.gravity_on
    fx, fy = t.tip_force
    return replace(t, tip_force=(fx + w_on * ca.cos(t.gravity_dir), fy + w_on * ca.sin(t.gravity_dir)))


# The bounds are physical limits for actuators like the paper's (docs/frame-and-units.md: A_in = 2668 mm²,
# e0 = 14.3 mm, ρ_s = 1150 kg/m³, working ceiling 30 kPa), with water ρ_w = 1000 kg/m³.
# self_weight, w [N/m], signed (docs/effects.md). The most buoyant actuator has its chamber full of air:
# w ≥ −ρ_w·g·A_in = −26 N/m for the paper's chamber (silicone denser than water only adds weight).
# The same magnitude bounds a sinking one: its silicone's weight in water (ρ_s − ρ_w)·g·A_wall
# reaches 26 N/m only for a wall section ~7 times the chamber's at ρ_s = 1150 kg/m³. Rounded out.
_W_MAX = 30.0
# base_compliance, k_base [N·m/rad]. The base moment reaches P·A_in·e0 = 1.1 N·m at the ceiling: a
# clamp with k < 0.5 would turn by more than 2 rad (a hinge, not a clamp); with k > 1e4 it turns
# < 0.12 mrad, < 0.05 mm at the tip, far below any tip sensor: indistinguishable from rigid.
_K_MIN, _K_MAX = 0.5, 1e4
# pressure_stiffening, β [1/Pa]. EI·(1 + β·P) must stay positive up to the ceiling:
# β > −1/P_ceil = −3.3e-5 (rounded in to −3e-5); above 2e-4 EI would grow 7-fold by the ceiling,
# beyond the elastomer's stiffening under a wall stretch of a few percent.
_BETA_MIN, _BETA_MAX = -3e-5, 2e-4
# pressure_threshold, P0 [Pa]: a threshold is ≥ 0, and one above two thirds of the ceiling
# would leave the actuator no range to bend in.
_P0_MAX = 20e3
# stiffness_taper, taper [–]: EI must stay positive to the tip (taper < 1). Above 0.9 the tip's
# EI would be under a tenth of the base's: with EI ∝ wall³ a tip wall under 0.46 of the base's,
# thinner than a moulded finger keeps; the curvature there would also outrun the fixed-step rod.
_TAPER_MAX = 0.9
# tip_weight, w_tip [N], signed (a buoyant cap, e.g. foam, pulls against gravity). The blocked
# tip moment at the ceiling is P·A_in·e0 = 1.1 N·m: a dead tip force above M_p/l0 = 2.9 N for
# the paper's l0 = 394 mm could not be lifted at all at any working pressure. Rounded out to 3 N.
_W_TIP_MAX = 3.0

REGISTRY: dict[str, Effect] = {
    e.name: e
    for e in (
        Effect(
            "self_weight",
            "buoyancy-corrected weight of the silicone, a distributed dead load along gravity "
            "(signed: w < 0 is a net buoyant actuator)",
            (EffectParam("w", "w_n_per_m", "N/m", 1.0, -_W_MAX, _W_MAX, 0.0, 1.8),),
            _self_weight,
        ),
        Effect(
            "base_compliance",
            "the clamp rotates: θ(0) = m(0)/k_base",
            (EffectParam("k_base", "k_nm_per_rad", "N·m/rad", 1.0, _K_MIN, _K_MAX, math.inf, 3.0),),
            _base_compliance,
        ),
        Effect(
            "pressure_stiffening",
            "bending stiffness grows with pressure: EI_eff = EI·(1 + β·P_kPa)",
            (EffectParam("beta", "beta_per_kpa", "1/kPa", 1e-3, _BETA_MIN, _BETA_MAX, 0.0, 2e-5),),
            _pressure_stiffening,
        ),
        Effect(
            "pressure_threshold",
            "no drive below a threshold: P_eff = max(P − P0, 0)",
            (EffectParam("p0", "p0_kpa", "kPa", 1e3, 0.0, _P0_MAX, 0.0, 1.2e3),),
            _pressure_threshold,
        ),
        Effect(
            "stiffness_taper",
            "the bending stiffness falls linearly along the reference length: EI(S) = EI_eff·(1 − taper·S/l0)",
            (EffectParam("taper", "taper", "–", 1.0, 0.0, _TAPER_MAX, 0.0, 0.3),),
            _stiffness_taper,
        ),
        Effect(
            "tip_weight",
            "net weight in water of the end cap: a dead tip force along the in-plane gravity direction "
            "(signed: w_tip < 0 is a buoyant cap), added to the logged load",
            (EffectParam("w_tip", "w_tip_n", "N", 1.0, -_W_TIP_MAX, _W_TIP_MAX, 0.0, 0.2),),
            _tip_weight,
        ),
    )
}

EFFECT_NAMES: tuple[str, ...] = tuple(REGISTRY)


def get_effect(name: str) -> Effect:
    """Return the registered effect ``name``; raise :class:`UsageError` naming the known ones."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise UsageError(f"unknown effect {name!r} (known: {', '.join(EFFECT_NAMES)})") from None


@dataclass(frozen=True)
class MeasurementEffect:
    """An error of the measurement chain (camera, gauge, force sensor): its parameters, applied to
    the model's outputs by identification, never to the rod (docs/effects.md#measurement-effects).

    ``kind`` is ``"measurement"`` (a physical :class:`Effect` is ``"physics"``).
    """

    name: str
    description: str
    params: tuple[EffectParam, ...]
    kind: str = "measurement"

    def neutral(self) -> tuple[float, ...]:
        """SI parameter values that leave the measurements unchanged."""
        return tuple(p.neutral for p in self.params)


# camera_offset: the camera's origin off the clamp by dx, dy; a misplaced origin larger than
# 50 mm is a wrong setup (a tenth of the actuator's reach), not a calibration error.
_CAM_MAX = 0.05
# camera_scale: a scale error of the image beyond ±20 % is a wrong calibration target, not a drift.
_SCALE_RANGE = (0.8, 1.2)
# gauge_offset: true = logged + dp; beyond ±5 kPa (a sixth of the 30 kPa ceiling) the gauge is broken.
_DP_MAX = 5e3
# force_offset: a load cell's zero off by more than 0.5 N (50 times its noise) is a broken tare.
_DF_MAX = 0.5

MEASUREMENT_REGISTRY: dict[str, MeasurementEffect] = {
    e.name: e
    for e in (
        MeasurementEffect("camera_offset", "the camera's origin is off the clamp: measured tip = tip + (dx, dy)",
                          (EffectParam("cam_dx", "dx_mm", "mm", 1e-3, -_CAM_MAX, _CAM_MAX, 0.0, 2e-3),
                           EffectParam("cam_dy", "dy_mm", "mm", 1e-3, -_CAM_MAX, _CAM_MAX, 0.0, 2e-3))),
        MeasurementEffect("camera_scale", "the image scale is off: measured positions and lengths = scale × true",
                          (EffectParam("cam_scale", "scale", "–", 1.0, *_SCALE_RANGE, 1.0, 1.02),)),
        MeasurementEffect("gauge_offset", "the gauge's zero is off: true pressure = max(logged + dp, 0)",
                          (EffectParam("gauge_dp", "dp_kpa", "kPa", 1e3, -_DP_MAX, _DP_MAX, 0.0, 300.0),)),
        MeasurementEffect("force_offset", "the force sensor's zero is off: measured force = force + df",
                          (EffectParam("force_df", "df_n", "N", 1.0, -_DF_MAX, _DF_MAX, 0.0, 0.03),)),
    )
}

MEASUREMENT_NAMES: tuple[str, ...] = tuple(MEASUREMENT_REGISTRY)
ALL_NAMES: tuple[str, ...] = EFFECT_NAMES + MEASUREMENT_NAMES
"""Every effect discovery may select: the physical ones, then those of the measurement chain."""


def is_measurement(name: str) -> bool:
    """Whether ``name`` is an effect of the measurement chain (:data:`MEASUREMENT_REGISTRY`)."""
    return name in MEASUREMENT_REGISTRY


def get_any(name: str) -> Effect | MeasurementEffect:
    """A physical effect or a measurement effect by name; :class:`UsageError` naming both kinds."""
    if name in MEASUREMENT_REGISTRY:
        return MEASUREMENT_REGISTRY[name]
    if name in REGISTRY:
        return REGISTRY[name]
    raise UsageError(f"unknown effect {name!r} (known: {', '.join(ALL_NAMES)})")


def n_effect_params() -> int:
    """Number of effect parameters in the compiled equations (all effects, in registry order)."""
    return sum(len(e.params) for e in REGISTRY.values())


def effect_vector(effects: dict[str, dict[str, float]]) -> list[float]:
    """SI values of every effect parameter in registry order; inactive effects are neutral.

    ``effects`` maps an effect name to its parameters in SI, keyed by symbol.
    """
    out: list[float] = []
    for name, eff in REGISTRY.items():
        given = effects.get(name)
        for p in eff.params:
            out.append(p.neutral if given is None else float(given[p.symbol]))
    return out


def to_public(name: str, values: dict[str, float]) -> dict[str, float]:
    """SI values keyed by symbol → public values keyed as in TOML/JSON (docs/effects.md)."""
    return {p.key: values[p.symbol] / p.to_si for p in get_any(name).params}


def from_public(name: str, values: dict[str, Any], where: str = "") -> dict[str, float]:
    """Public values (TOML/JSON keys and units) → SI keyed by symbol, validated (either kind of effect)."""
    eff = get_any(name)
    known = {p.key: p for p in eff.params}
    prefix = f"{where}: " if where else ""
    if not isinstance(values, dict):
        raise UsageError(f"{prefix}effect {name!r} must be a table of parameters")
    for key in values:
        if key not in known:
            raise UsageError(f"{prefix}effect {name!r} has no parameter {key!r} (known: {', '.join(known)})")
    out: dict[str, float] = {}
    for key, p in known.items():
        if key not in values:
            raise UsageError(f"{prefix}effect {name!r} needs {key!r} [{p.unit}]")
        v = values[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise UsageError(f"{prefix}effect {name!r}: {key} must be a finite number, got {v!r}")
        si = float(v) * p.to_si
        if not p.lower <= si <= p.upper:
            raise UsageError(
                f"{prefix}effect {name!r}: {key} = {v} is outside [{p.lower / p.to_si:g}, {p.upper / p.to_si:g}] {p.unit}"
            )
        out[p.symbol] = si
    return out
