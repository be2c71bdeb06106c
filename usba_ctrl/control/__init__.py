"""Closed-loop control of the actuator with python-control."""
