"""Exceptions that the command line maps to exit codes (docs/cli.md)."""

from __future__ import annotations


class UsageError(ValueError):
    """Bad input: a one-line message, exit 2."""


class NoSolutionError(RuntimeError):
    """The requested state does not exist (e.g. the tip never reaches the plane): exit 3."""


class ConvergenceError(RuntimeError):
    """A solver did not converge; an unconverged solve is an error, never an answer."""


class BranchEndError(ConvergenceError):
    """A contact branch ends at a fold: no state on the plane past it (exit 3, "no solution").

    A :class:`ConvergenceError` for the code that follows sweeps (the row has no state on this
    branch), reported to the user as what it is rather than as a solver failure.
    """
