"""Exceptions that the command line maps to exit codes (DESIGN §6)."""

from __future__ import annotations


class UsageError(ValueError):
    """Bad input: a one-line message, exit 2."""


class NoSolutionError(RuntimeError):
    """The requested state does not exist (e.g. the tip never reaches the plane): exit 3."""


class ConvergenceError(RuntimeError):
    """A solver did not converge; an unconverged solve is an error, never an answer."""
