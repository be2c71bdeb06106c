"""Contact of the actuator with rigid objects anywhere along its body (docs/grasping.md)."""

from .objects import Disc, HalfPlane, parse_object

__all__ = ["Disc", "HalfPlane", "parse_object"]
