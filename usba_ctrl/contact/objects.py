"""Rigid objects in the actuator's plane (SI): a disc and a half-plane, with gap and normal.

The gap ``g(p)`` is the signed distance from a point to the object's boundary, positive outside
the solid; the normal ``ν(p)`` is the unit vector along which the object pushes a point on its
boundary (away from the solid). Both are written once for numpy floats and CasADi symbols.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca

from ..errors import UsageError


def _sqrt(v: Any) -> Any:
    return ca.sqrt(v) if isinstance(v, (ca.SX, ca.MX)) else math.sqrt(v)


@dataclass(frozen=True)
class Disc:
    """A disc of centre ``(xc, yc)`` and radius ``r`` [m]: the section of a cylinder or a sphere."""

    xc: float
    yc: float
    r: float

    kind = "disc"

    def __post_init__(self) -> None:
        for name in ("xc", "yc", "r"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise UsageError(f"disc {name} must be a finite number, got {v!r}")
        if self.r <= 0:
            raise UsageError(f"disc radius must be positive, got {self.r * 1e3:g} mm")

    def params(self) -> tuple[float, ...]:
        """The numbers the compiled contact functions take for this object."""
        return (self.xc, self.yc, self.r)

    @staticmethod
    def gap_normal(prm: Any, x: Any, y: Any) -> tuple[Any, Any, Any]:
        """``(g, νx, νy)`` at ``(x, y)`` for parameters ``prm = (xc, yc, r)``.

        ``g = (d² − r²)/(d + r)``, with ``d² − r²`` grouped so that a very large disc (a plane)
        keeps its digits.
        """
        xc, yc, r = prm[0], prm[1], prm[2]
        dx, dy = x - xc, y - yc
        d = _sqrt(dx * dx + dy * dy)
        # dy² − r² = (dy − r)(dy + r): exact cancellation near the boundary for any r
        g = (dx * dx + (dy - r) * (dy + r)) / (d + r)
        return g, dx / d, dy / d

    def overlaps_base(self) -> bool:
        """Whether the clamp (the origin) lies inside or on the disc."""
        return math.hypot(self.xc, self.yc) <= self.r

    def describe(self) -> str:
        return f"disc:{self.xc * 1e3:g},{self.yc * 1e3:g},{self.r * 1e3:g}"


@dataclass(frozen=True)
class HalfPlane:
    """A half-plane whose boundary passes through ``(x, y)`` [m] with direction ``angle`` [rad].

    The solid lies on the side of the boundary away from the actuator's base (the origin), or,
    for a boundary through the base (the gripper's palm, beside the clamp), on the side opposite
    ``facing``, the unit normal out of the solid.
    """

    x: float
    y: float
    angle: float
    facing: tuple[float, float] | None = None

    kind = "plane"

    def __post_init__(self) -> None:
        for name in ("x", "y", "angle"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise UsageError(f"plane {name} must be a finite number, got {v!r}")
        nx, ny = -math.sin(self.angle), math.cos(self.angle)
        if self.facing is None and abs(nx * self.x + ny * self.y) <= 1e-12:
            raise UsageError("the plane's boundary passes through the actuator's base")

    @property
    def normal(self) -> tuple[float, float]:
        """The unit normal pointing out of the solid, towards the base (or ``facing``)."""
        if self.facing is not None:
            return self.facing
        nx, ny = -math.sin(self.angle), math.cos(self.angle)
        s = 1.0 if nx * (0 - self.x) + ny * (0 - self.y) > 0 else -1.0
        return (s * nx, s * ny)

    def params(self) -> tuple[float, ...]:
        nx, ny = self.normal
        return (self.x, self.y, nx, ny)

    @staticmethod
    def gap_normal(prm: Any, x: Any, y: Any) -> tuple[Any, Any, Any]:
        """``(g, νx, νy)`` at ``(x, y)`` for parameters ``prm = (px, py, νx, νy)``."""
        px, py, nx, ny = prm[0], prm[1], prm[2], prm[3]
        return nx * (x - px) + ny * (y - py), nx + 0 * x, ny + 0 * x

    def overlaps_base(self) -> bool:
        return False  # by construction the base is on the free side

    def describe(self) -> str:
        return f"plane:{self.x * 1e3:g},{self.y * 1e3:g},{math.degrees(self.angle):g}"


Object = Disc | HalfPlane
N_PARAMS = {"disc": 3, "plane": 4}
KINDS = {"disc": Disc, "plane": HalfPlane}


def param_slices(kinds: tuple[str, ...]) -> list[slice]:
    """Where each object's numbers lie in the parameter vector of objects of ``kinds``."""
    out, i = [], 0
    for kind in kinds:
        out.append(slice(i, i + N_PARAMS[kind]))
        i += N_PARAMS[kind]
    return out


def spec_numbers(text: str, counts: dict[str, tuple[int, ...]], expected: str) -> tuple[str, list[float]]:
    """``KIND:N1,N2,...`` → the kind and its finite numbers; ``counts`` gives each kind's allowed
    counts. Raises :class:`UsageError` (one line, naming ``--object`` and ``expected``) otherwise."""
    kind, sep, rest = text.partition(":")
    kind = kind.strip().lower()
    if not sep or kind not in counts:
        raise UsageError(f"--object {text!r}: expected {expected}")
    parts = [p.strip() for p in rest.split(",")]
    if len(parts) not in counts[kind]:
        n = " or ".join(str(c) for c in counts[kind])
        raise UsageError(f"--object {text!r}: {kind} takes {n} number{'s' if counts[kind] != (1,) else ''}")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise UsageError(f"--object {text!r}: not a number") from None
    if not all(math.isfinite(v) for v in vals):
        raise UsageError(f"--object {text!r}: numbers must be finite")
    return kind, vals


def parse_object(text: str) -> Object:
    """An object from its CLI form ``disc:XC,YC,R`` or ``plane:X,Y,ANGLE_DEG`` (mm, degrees).

    Raises :class:`UsageError` (one line) on anything else.
    """
    kind, vals = spec_numbers(text, {"disc": (3,), "plane": (3,)}, "disc:XC,YC,R or plane:X,Y,ANGLE_DEG (mm, deg)")
    if kind == "disc":
        if vals[2] <= 0:
            raise UsageError(f"--object {text!r}: the radius must be positive")
        obj: Object = Disc(vals[0] * 1e-3, vals[1] * 1e-3, vals[2] * 1e-3)
        if obj.overlaps_base():
            raise UsageError(f"--object {text!r}: the disc overlaps the actuator's base")
        return obj
    return HalfPlane(vals[0] * 1e-3, vals[1] * 1e-3, math.radians(vals[2]))
