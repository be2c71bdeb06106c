"""Atomic output: write beside the target, then ``os.replace``; a failure leaves it untouched.

Files: :func:`write_atomically`. Folders: :func:`atomic_directory` builds the new folder as a
hidden sibling and swaps it in whole. New names: :func:`create_new_file` never takes an
existing file's name.
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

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


def _mode(path: Path, new: int) -> int:
    """The mode of what ``path`` names, else the mode ``new`` less the umask (what a new one gets)."""
    try:
        return path.stat().st_mode & 0o7777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return new & ~umask


def _file_mode(path: Path) -> int:
    """The mode a new file gets (0o666 less the umask), or that of the file it replaces."""
    return _mode(path, 0o666)


def create_new_file(directory: str | os.PathLike[str], stem: str, suffix: str) -> Path:
    """Create an empty ``directory/<stem><suffix>`` that no other run has, and return its path.

    The name is taken by exclusive creation (``open(..., "x")``); if it exists, ``<stem>-1``,
    ``<stem>-2``, ... are tried. The empty file holds the name until the real content replaces it
    (e.g. by :func:`write_atomically`); if it is still empty when the process exits, it is removed.
    Raises :class:`UsageError` if the directory cannot be created or written.
    """
    directory = Path(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot create directory {directory} ({exc.strerror})") from None
    for k in range(_MAX_NAMES):
        path = directory / (f"{stem}{suffix}" if k == 0 else f"{stem}-{k}{suffix}")
        try:
            with open(path, "x", encoding="utf-8"):
                pass
        except FileExistsError:
            continue
        except OSError as exc:
            raise UsageError(f"{path}: cannot create ({exc.strerror})") from None
        atexit.register(_remove_if_empty, path)
        return path
    raise UsageError(f"{directory}: {_MAX_NAMES} files named {stem}*{suffix} already exist")


_MAX_NAMES = 10_000


def _remove_if_empty(path: Path) -> None:
    try:
        if path.is_file() and path.stat().st_size == 0:
            path.unlink()
    except OSError:
        pass


_BUILDING: set[Path] = set()


@contextmanager
def atomic_directory(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Build a folder in a temporary sibling and put it in place of ``path`` only on success.

    Yields the temporary folder to write into. On normal exit the new folder replaces the old one
    whole: files of the old folder that the new run did not write are gone with it (a report
    folder holds one run's report, never a mix of two runs). On an exception the temporary folder
    is removed and the old folder is left as it was. The swap is two renames (old folder aside,
    new one in), so for an instant ``path`` does not exist; it never holds a partial report.

    A ``path`` that is already being built by an enclosing ``atomic_directory`` (its temporary
    folder) is yielded as it is: the inner writer's files join the outer run's folder.

    Raises :class:`UsageError` (one line) if ``path`` is a file, the current folder or one of its
    parents, or the parent folder cannot be created or written.
    """
    path = Path(path)
    if path.resolve() in _BUILDING:
        yield path
        return
    if path.exists() and not path.is_dir():
        raise UsageError(f"{path}: exists and is not a directory")
    final = path.resolve()
    cwd = Path.cwd().resolve()
    if final == cwd or final in cwd.parents:
        raise UsageError(f"{path}: cannot replace the current directory or one of its parents; name a subfolder")
    parent = final.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=parent, prefix=f".{final.name}.", suffix=".tmp"))
    except OSError as exc:
        raise UsageError(f"{path}: cannot write ({exc.strerror})") from None
    key = tmp.resolve()
    _BUILDING.add(key)
    try:
        try:
            yield tmp
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        try:
            os.chmod(tmp, _dir_mode(final))
            _swap_in(tmp, final)
        except OSError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            raise UsageError(f"{path}: cannot replace the folder ({exc.strerror or exc})") from None
    finally:
        _BUILDING.discard(key)


def _swap_in(tmp: Path, final: Path) -> None:
    """Rename ``tmp`` to ``final``; an existing ``final`` is moved aside first and then deleted."""
    if not final.exists():
        os.rename(tmp, final)
        return
    old = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{final.name}.", suffix=".old"))
    os.rename(final, old / final.name)
    try:
        os.rename(tmp, final)
    except BaseException:
        os.rename(old / final.name, final)
        shutil.rmtree(old, ignore_errors=True)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _dir_mode(path: Path) -> int:
    """The mode of the folder ``path`` replaces, else that of a new folder (0o777 less the umask)."""
    return _mode(path, 0o777)


def relocate(path: str | os.PathLike[str], folder: str | os.PathLike[str], tmp: Path) -> Path:
    """``path`` inside ``tmp`` if it lies in ``folder`` (the folder ``tmp`` will replace), else ``path``.

    A file a command writes into its report folder by an explicit name must go into the folder
    being built, or the swap would delete it.
    """
    p, f = Path(path).resolve(), Path(folder).resolve()
    try:
        return tmp / p.relative_to(f)
    except ValueError:
        return Path(path)
