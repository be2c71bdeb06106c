"""Dynamic parameters of an actuator: the optional ``[dynamics]`` table of the actuator file.

Every key is optional; a missing key takes the documented default (docs/dynamics.md). Values are
stored in SI in :attr:`usba_ctrl.model.actuator.Actuator.dynamics`, keyed by symbol. The
defaults are textbook values for a smooth circular cylinder in water and a geometry consistent
with the paper's actuator (docs/dynamics.md says where each comes from); none comes from a log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from ..errors import UsageError


@dataclass(frozen=True)
class DynParam:
    """One dynamic parameter: public key (unit in its name), SI symbol, factor to SI, bounds, default (SI)."""

    symbol: str
    key: str
    to_si: float
    lower: float
    upper: float
    default: float
    doc: str


DYN_PARAMS: tuple[DynParam, ...] = (
    DynParam("wall_area", "wall_area_mm2", 1e-6, 1e-5, 1e-1, 1200e-6,
             "silicone cross-section (its mass ρ_s·A per length)"),
    DynParam("outer_diameter", "outer_diameter_mm", 1e-3, 1e-3, 1.0, 0.070,
             "outer diameter of the equivalent circular section (drag and added mass)"),
    DynParam("water_density", "water_density_kg_m3", 1.0, 0.0, 2000.0, 1000.0,
             "density of the surrounding water (0: vacuum; the chamber water is always carried)"),
    DynParam("cd_normal", "cd_normal", 1.0, 0.0, 5.0, 1.2, "Morison normal drag coefficient"),
    DynParam("cd_tangential", "cd_tangential", 1.0, 0.0, 1.0, 0.02, "Morison tangential (skin) drag coefficient"),
    DynParam("ca_normal", "ca_normal", 1.0, 0.0, 3.0, 1.0, "normal added-mass coefficient"),
    DynParam("damping", "damping_s", 1.0, 0.0, 1.0, 0.01, "Kelvin–Voigt retardation time η"),
    DynParam("pressure_delay", "pressure_delay_s", 1.0, 0.0, 2.0, 0.0, "transport delay of the pressure loop"),
)
DYN_BY_KEY = {p.key: p for p in DYN_PARAMS}
DYN_BY_SYMBOL = {p.symbol: p for p in DYN_PARAMS}


def dynamics_from_public(raw: Any, where: str = "actuator") -> dict[str, float]:
    """Validate a ``[dynamics]`` table (public keys and units) into SI values keyed by symbol."""
    if not isinstance(raw, dict):
        raise UsageError(f"{where}: [dynamics] must be a table")
    out: dict[str, float] = {}
    for key, v in raw.items():
        if key not in DYN_BY_KEY:
            raise UsageError(f"{where}: [dynamics] has no key {key!r} (known: {', '.join(DYN_BY_KEY)})")
        p = DYN_BY_KEY[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise UsageError(f"{where}: [dynamics] {key} must be a finite number, got {v!r}")
        si = float(v) * p.to_si
        if not p.lower <= si <= p.upper:
            raise UsageError(f"{where}: [dynamics] {key} = {v} is outside [{p.lower / p.to_si:g}, {p.upper / p.to_si:g}]")
        out[p.symbol] = si
    return out


def dynamics_to_public(values: dict[str, float]) -> dict[str, float]:
    """SI values keyed by symbol → public keys, in table order."""
    return {p.key: values[p.symbol] / p.to_si for p in DYN_PARAMS if p.symbol in values}


def dyn_value(values: dict[str, float], symbol: str) -> float:
    """The SI value of ``symbol`` in ``values``, else its default."""
    return float(values.get(symbol, DYN_BY_SYMBOL[symbol].default))
