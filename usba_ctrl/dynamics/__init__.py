"""Underwater dynamics of the actuator: a discrete extensible rod in CasADi (docs/dynamics.md)."""
