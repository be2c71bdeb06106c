"""Actuator parameters: a frozen dataclass in SI, TOML read/write, the embedded default.

The TOML file uses the units in its key names (docs/log-format.md): ``l0_mm``, ``e0_mm``,
``a_in_mm2``, ``density_kg_m3``, optional ``ei_nm2``, ``ea_n``, ``p_max_kpa``,
``pressure_tau_s``, the section's ``grip_face_mm`` and ``half_thickness_mm`` (docs/grasping.md)
an ``[effects]`` table and a ``[calibration]`` table of measurement effects (docs/effects.md).
Conversion to SI happens here and nowhere else.
"""
from __future__ import annotations

import math
import os
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ..errors import UsageError
from ..io_text import read_user_text
from ..output.atomic import write_text_atomic
from .effects import EFFECT_NAMES, MEASUREMENT_NAMES, from_public, get_effect, is_measurement, to_public

DEFAULT_P_MAX = 30e3
DEFAULT_PRESSURE_TAU = 0.5
# The paper's section (Table 1): a 64 × 42 mm chamber whose pressure centre lies e0 = 14.3 mm from
# the neutral axis, on the side that extends. The chamber's inner side is then 42/2 − 14.3 = 6.7 mm
# past the neutral axis, the gripping face one wall further; the fingers' width across the bending
# plane is the chamber's 64 mm and two walls. The paper gives no wall thickness: 3 mm is assumed.
DEFAULT_GRIP_FACE = 0.0097
DEFAULT_HALF_THICKNESS = 0.035


@dataclass(frozen=True)
class Actuator:
    """A soft bending actuator, all values SI.

    Parameters
    ----------
    l0 : original length [m]
    e0 : offset of the chamber's pressure centre from the neutral axis [m]
    a_in : pressure-bearing end area of the chamber [m²]
    density : silicone density [kg/m³]
    ei : equivalent bending stiffness [N·m²]
    ea : equivalent tensile stiffness [N]
    p_max : highest pressure the actuator may take [Pa], or ``None``
    pressure_tau : time constant of the pump/valve → chamber pressure loop [s], or ``None``
    grip_face : distance from the neutral axis to the gripping face [m] (what an object touches)
    half_thickness : half the finger's width across its bending plane [m] (where neighbouring
        fingers of a radial gripper meet)
    effects : active effects, name → {symbol: SI value} (docs/effects.md)
    dynamics : the optional ``[dynamics]`` table, {symbol: SI value} (docs/dynamics.md); missing → defaults
    calibration : errors of the measurement chain, name → {symbol: SI value}
        (docs/effects.md#measurement-effects): what ``discover`` found in the log, never applied to
        the rod
    """

    l0: float = 0.394
    e0: float = 0.0143
    a_in: float = 2668e-6
    density: float = 1150.0
    ei: float = 0.0806
    ea: float = 308.6
    p_max: float | None = None
    pressure_tau: float | None = None
    grip_face: float = DEFAULT_GRIP_FACE
    half_thickness: float = DEFAULT_HALF_THICKNESS
    effects: dict[str, dict[str, float]] = field(default_factory=dict)
    dynamics: dict[str, float] = field(default_factory=dict)
    calibration: dict[str, dict[str, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("l0", "e0", "a_in", "density", "ei", "ea"):
            _check_positive(name, getattr(self, name))
        for name in ("p_max", "pressure_tau"):
            if getattr(self, name) is not None:
                _check_positive(name, getattr(self, name))
        for name in ("grip_face", "half_thickness"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise UsageError(f"actuator {name} must be a finite number ≥ 0, got {v!r}")
        for name in self.effects:
            get_effect(name)
        for name in self.calibration:
            if not is_measurement(name):
                raise UsageError(f"{name!r} is not a measurement effect (known: {', '.join(MEASUREMENT_NAMES)})")

    @property
    def p_max_or_default(self) -> float:
        """``p_max`` if set, else 30 kPa [Pa]."""
        return DEFAULT_P_MAX if self.p_max is None else self.p_max

    @property
    def pressure_tau_or_default(self) -> float:
        """``pressure_tau`` if set, else 0.5 s."""
        return DEFAULT_PRESSURE_TAU if self.pressure_tau is None else self.pressure_tau

    def with_effect(self, name: str, values: dict[str, float]) -> Actuator:
        """A copy with effect ``name`` switched on at ``values`` (SI, keyed by symbol)."""
        get_effect(name)
        return replace(self, effects={**self.effects, name: dict(values)})

    def without_effects(self) -> Actuator:
        """A copy with every effect switched off."""
        return replace(self, effects={})


def _check_positive(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise UsageError(f"actuator {name} must be a positive finite number, got {value!r}")


DEFAULT_ACTUATOR = Actuator()
"""The paper's actuator (Table 1, §6.1)."""

# public key → (attribute, factor to SI, required)
_KEYS: dict[str, tuple[str, float, bool]] = {
    "l0_mm": ("l0", 1e-3, True),
    "e0_mm": ("e0", 1e-3, True),
    "a_in_mm2": ("a_in", 1e-6, True),
    "density_kg_m3": ("density", 1.0, True),
    "ei_nm2": ("ei", 1.0, False),
    "ea_n": ("ea", 1.0, False),
    "p_max_kpa": ("p_max", 1e3, False),
    "pressure_tau_s": ("pressure_tau", 1.0, False),
    "grip_face_mm": ("grip_face", 1e-3, False),
    "half_thickness_mm": ("half_thickness", 1e-3, False),
}
_MAY_BE_ZERO = ("grip_face_mm", "half_thickness_mm")  # 0: a line finger


def actuator_from_dict(data: dict[str, Any], where: str = "actuator") -> Actuator:
    """Build an :class:`Actuator` from public keys (as in the TOML file), validating them.

    Missing ``ei_nm2``/``ea_n`` take the default actuator's values (they are to be identified).
    """
    values: dict[str, Any] = {}
    effects: dict[str, dict[str, float]] = {}
    calibration: dict[str, dict[str, float]] = {}
    for key, raw in data.items():
        if key == "effects":
            if not isinstance(raw, dict):
                raise UsageError(f"{where}: [effects] must be a table")
            for name, params in raw.items():
                if is_measurement(name):
                    raise UsageError(f"{where}: {name!r} is an error of the measurement chain: it belongs to [calibration]")
                try:
                    get_effect(name)
                except ValueError as exc:
                    raise UsageError(f"{where}: {exc}") from None
                effects[name] = from_public(name, params, where)
            continue
        if key == "calibration":
            if not isinstance(raw, dict):
                raise UsageError(f"{where}: [calibration] must be a table")
            for name, params in raw.items():
                if not is_measurement(name):
                    raise UsageError(f"{where}: [calibration] holds measurement effects, not {name!r} "
                                     f"(known: {', '.join(MEASUREMENT_NAMES)})")
                calibration[name] = from_public(name, params, where)
            continue
        if key == "dynamics":
            from ..dynamics.params import dynamics_from_public

            values["dynamics"] = dynamics_from_public(raw, where)
            continue
        if key not in _KEYS:
            raise UsageError(f"{where}: unknown key {key!r} (known: {', '.join(list(_KEYS) + ['effects', 'dynamics', 'calibration'])})")
        attr, factor, _ = _KEYS[key]
        if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(raw) or raw < 0 or (
                raw == 0 and key not in _MAY_BE_ZERO):
            kind = "a finite number ≥ 0" if key in _MAY_BE_ZERO else "a positive finite number"
            raise UsageError(f"{where}: {key} must be {kind}, got {raw!r}")
        values[attr] = float(raw) * factor
    missing = [k for k, (_, _, req) in _KEYS.items() if req and _KEYS[k][0] not in values]
    if missing:
        raise UsageError(f"{where}: missing {', '.join(missing)}")
    return Actuator(**values, effects=effects, calibration=calibration)


def load_actuator(path: str | os.PathLike[str]) -> Actuator:
    """Read and validate an actuator TOML file; errors are :class:`UsageError` naming the file."""
    path = Path(path)
    text = read_user_text(path, "actuator file")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{path}: not valid TOML ({exc})") from None
    return actuator_from_dict(data, str(path))


def actuator_to_toml(act: Actuator, comment: str | None = None) -> str:
    """The TOML text of ``act`` in public units."""
    lines = [f"# {line}" for line in (comment or "").splitlines()]
    for key, (attr, factor, _) in _KEYS.items():
        v = getattr(act, attr)
        if v is not None:
            lines.append(f"{key} = {v / factor!r}")
    if act.effects:
        lines += ["", "[effects]"]
        for name in EFFECT_NAMES:
            if name in act.effects:
                pub = to_public(name, act.effects[name])
                inner = ", ".join(f"{k} = {v!r}" for k, v in pub.items())
                lines.append(f"{name} = {{ {inner} }}")
    if act.dynamics:
        from ..dynamics.params import dynamics_to_public

        lines += ["", "[dynamics]"] + [f"{k} = {v!r}" for k, v in dynamics_to_public(act.dynamics).items()]
    if act.calibration:
        lines += ["", "[calibration]"]
        for name in MEASUREMENT_NAMES:
            if name in act.calibration:
                inner = ", ".join(f"{k} = {v!r}" for k, v in to_public(name, act.calibration[name]).items())
                lines.append(f"{name} = {{ {inner} }}")
    return "\n".join(lines) + "\n"


def save_actuator(act: Actuator, path: str | os.PathLike[str], comment: str | None = None) -> None:
    """Write ``act`` as TOML to ``path`` atomically."""
    write_text_atomic(path, actuator_to_toml(act, comment))
