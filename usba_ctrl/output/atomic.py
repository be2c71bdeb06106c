"""Atomic file output: write beside the target, then ``os.replace``; a failure leaves it untouched."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable

from ..errors import UsageError


def write_atomically(path: str | os.PathLike[str], write: Callable[[Path], None],
                     check: Callable[[Path], None] | None = None, *, make_dirs: bool = False) -> Path:
    """Call ``write(tmp)`` on a temporary file beside ``path``, optionally ``check(tmp)``, then move it.

    Raises :class:`UsageError` (one line) if the directory is missing or not writable; on any
    failure the temporary file is removed and an existing ``path`` is left as it was.
    """
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    if make_dirs:
        try:
            directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UsageError(f"{path}: cannot create directory {directory} ({exc.strerror})") from None
    if not directory.is_dir():
        raise UsageError(f"{path}: directory {directory} does not exist")
    try:
        fd, name = tempfile.mkstemp(dir=directory, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as exc:
        raise UsageError(f"{path}: cannot write ({exc.strerror})") from None
    os.close(fd)
    tmp = Path(name)
    try:
        write(tmp)
        if check is not None:
            check(tmp)
        os.chmod(tmp, _file_mode(path))
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        if isinstance(exc, OSError) and not isinstance(exc, FileNotFoundError):
            raise UsageError(f"{path}: cannot write ({exc.strerror or exc})") from None
        raise
    return path


def write_text_atomic(path: str | os.PathLike[str], text: str, *, make_dirs: bool = False) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return write_atomically(path, lambda tmp: tmp.write_text(text, encoding="utf-8", newline=""), make_dirs=make_dirs)


def _file_mode(path: Path) -> int:
    """The mode a new file gets (0o666 less the umask), or that of the file it replaces."""
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask
