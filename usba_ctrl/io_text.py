"""Reading a user's text files (actuator files, step logs): a failure is one :class:`UsageError` line."""

from __future__ import annotations

import os
from pathlib import Path

from .errors import UsageError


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
