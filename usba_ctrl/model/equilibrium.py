"""Data types of a static problem and its answer: :class:`Condition` in, :class:`Equilibrium` out."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import UsageError

HANGING = -math.pi / 2


@dataclass(frozen=True)
class Condition:
    """What the actuator is subjected to (SI).

    Parameters
    ----------
    pressure : driving (gauge) pressure [Pa]
    load : magnitude of the tip dead force [N]
    load_dir : its direction, counter-clockwise from +x [rad] (a hanging weight is −π/2)
    contact_dy : height of a frictionless plane ``y = contact_dy`` on the bending side [m], or
        ``None`` for an end-free tip
    gravity_dir : gravity direction in the bending plane [rad], or ``None`` when gravity is out
        of plane (then ``self_weight`` has no in-plane effect)
    """

    pressure: float
    load: float = 0.0
    load_dir: float = HANGING
    contact_dy: float | None = None
    gravity_dir: float | None = None

    def __post_init__(self) -> None:
        for name in ("pressure", "load", "load_dir"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise UsageError(f"{name} must be a finite number, got {v!r}")
        for name in ("contact_dy", "gravity_dir"):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, (int, float)) or not math.isfinite(v)):
                raise UsageError(f"{name} must be a finite number or None, got {v!r}")
        if self.pressure < 0:
            raise UsageError(f"pressure must not be negative, got {self.pressure!r} Pa")
        if self.load < 0:
            raise UsageError(f"load must not be negative (give the direction instead), got {self.load!r} N")

    @property
    def tip_force(self) -> tuple[float, float]:
        """The dead tip force (x, y) [N], without any contact reaction."""
        return (self.load * math.cos(self.load_dir), self.load * math.sin(self.load_dir))


@dataclass(frozen=True)
class Equilibrium:
    """A solved static state (SI). Shape arrays run from base to tip.

    ``force`` and ``contact_angle`` are set in contact (the plane's reaction ``(0, −force)`` on
    the tip, and the tip angle there); ``base_force``/``base_moment`` are the clamp's reactions.
    ``unknowns`` warm-start the next solve along a sweep.
    """

    condition: Condition
    tip_x: float
    tip_y: float
    tip_angle: float
    length: float
    shape_type: str
    s_ref: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    method: str
    iterations: int
    residual: float
    converged: bool
    base_moment: float
    base_force: tuple[float, float]
    unknowns: tuple[float, ...]
    force: float | None = None
    contact_angle: float | None = None
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def in_contact(self) -> bool:
        """Whether the tip rests on the contact plane."""
        return self.force is not None

    def summary(self) -> dict[str, float | str | None]:
        """Public summary in the CLI's units (mm, deg, N), as ``solve --json`` prints it."""
        return state_summary(self)


def state_summary(state) -> dict[str, float | str | None]:
    """The ``solve --json`` keys (mm, deg, N) of any state with tip, length, shape type and contact fields."""
    out: dict[str, float | str | None] = {
        "tip_x_mm": state.tip_x * 1e3,
        "tip_y_mm": state.tip_y * 1e3,
        "tip_angle_deg": math.degrees(state.tip_angle),
        "length_mm": state.length * 1e3,
        "shape_type": state.shape_type,
    }
    if state.force is not None:
        out["force_n"] = state.force
        out["contact_angle_deg"] = math.degrees(state.contact_angle) if state.contact_angle is not None else None
    return out
