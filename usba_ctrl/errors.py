"""Exceptions that the command line maps to exit codes (docs/cli.md)."""

from __future__ import annotations

import os
from pathlib import Path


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


def read_user_text(path: str | os.PathLike[str], what: str) -> str:
    """A user's UTF-8 text file, its absence or unreadability a :class:`UsageError` naming the file
    and ``what`` it is (``"actuator file"``, ``"step log"``)."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UsageError(f"{path}: no such {what}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: cannot read the {what} ({exc.__class__.__name__})") from None
