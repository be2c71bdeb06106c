"""The experiment log (CSV, docs/log-format.md): read, validate, group into sweeps, write.

A log has one row per measurement and the header :data:`HEADER`. Cells carry the units in
their column names (kPa, N, deg, mm); this module converts them to SI and nowhere else does.
An empty cell means "not measured / not applicable".

Every problem in a file is a :class:`LogError` whose one-line message names the file, the line
and the column: ``FILE: line N, column C (name): what is wrong``.

Rows are grouped into :class:`Sweep` s (docs/solvers.md, the loading path): rows with the same
``test``, load, load direction, gravity direction and contact plane, in file order; each row of
a sweep starts from the previous row's state.
"""

from __future__ import annotations

import csv
import io
import math
import numbers
import os
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import UsageError
from ..model.equilibrium import HANGING, Condition
from ..output.atomic import write_text_atomic

HEADER: tuple[str, ...] = (
    "test",
    "pressure_kpa",
    "load_n",
    "load_dir_deg",
    "gravity_dir_deg",
    "tip_x_mm",
    "tip_y_mm",
    "length_mm",
    "bend_angle_deg",
    "contact_dy_mm",
    "force_n",
    "contact_angle_deg",
)
"""The log's columns, in order (docs/log-format.md)."""

TESTS: tuple[str, ...] = ("free", "contact")
"""The known values of the ``test`` column."""

_COL = {name: i + 1 for i, name in enumerate(HEADER)}  # name → 1-based column
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")
_NONFINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)
_FREE_ONLY_EMPTY = ("contact_dy_mm", "force_n", "contact_angle_deg")  # contact-only columns


class LogError(UsageError):
    """A problem in an experiment log (a ``ValueError``; the CLI exits 2).

    Parameters
    ----------
    path : the file (as given)
    what : what is wrong
    line : 1-based line number in the file (the header is line 1), or ``None``
    column : 1-based column number, or ``None``
    column_name : the column's header name, or ``None``
    """

    def __init__(
        self,
        path: str,
        what: str,
        line: int | None = None,
        column: int | None = None,
        column_name: str | None = None,
    ) -> None:
        self.path = str(path)
        self.what = " ".join(str(what).split())
        self.line = line
        self.column = column
        self.column_name = column_name
        where = []
        if line is not None:
            where.append(f"line {line}")
        if column is not None:
            where.append(f"column {column}" + (f" ({column_name})" if column_name else ""))
        prefix = f"{self.path}: " + (", ".join(where) + ": " if where else "")
        super().__init__(prefix + self.what)

    def __reduce__(self) -> tuple[Any, ...]:
        return (self.__class__, (self.path, self.what, self.line, self.column, self.column_name))


def _finite_or_none(name: str, v: Any) -> None:
    if v is not None and (isinstance(v, bool) or not isinstance(v, numbers.Real) or not math.isfinite(v)):
        raise UsageError(f"{name} must be a finite number or None, got {v!r}")


@dataclass(frozen=True)
class LogRow:
    """One measurement of a log, all values SI; ``None`` = not measured / not applicable.

    Parameters
    ----------
    index : 0-based data row index in file order
    line : 1-based line number in the file (the header is line 1)
    test : ``"free"`` (end-free) or ``"contact"`` (tip on the plane ``y = contact_dy``)
    pressure : the gauge reading [Pa]
    load : magnitude of the tip dead force [N] (an empty cell is 0)
    load_dir : its direction, counter-clockwise from +x [rad] (an empty cell is −π/2)
    gravity_dir : gravity direction in the bending plane [rad]; ``None`` = horizontal plane
    tip_x, tip_y : measured tip position [m]
    length : measured deformed length [m]
    bend_angle : measured tip (bending) angle [rad]
    contact_dy : height of the contact plane [m]; set on contact rows, ``None`` on free rows
    force : measured contact force [N] (contact rows only)
    contact_angle : measured tip angle on the plane [rad] (contact rows only)
    """

    index: int
    line: int
    test: str
    pressure: float
    load: float = 0.0
    load_dir: float = HANGING
    gravity_dir: float | None = None
    tip_x: float | None = None
    tip_y: float | None = None
    length: float | None = None
    bend_angle: float | None = None
    contact_dy: float | None = None
    force: float | None = None
    contact_angle: float | None = None

    def __post_init__(self) -> None:
        if self.test not in TESTS:
            raise UsageError(f"test must be one of {', '.join(TESTS)}, got {self.test!r}")
        for name in ("pressure", "load", "load_dir"):
            v = getattr(self, name)
            _finite_or_none(name, v)
            if v is None:
                raise UsageError(f"{name} must be a finite number, got None")
        for name in ("gravity_dir", "tip_x", "tip_y", "length", "bend_angle", "contact_dy", "force", "contact_angle"):
            _finite_or_none(name, getattr(self, name))
        if self.pressure < 0:
            raise UsageError(f"pressure must not be negative, got {self.pressure!r} Pa")
        if self.load < 0:
            raise UsageError(f"load must not be negative (give the direction instead), got {self.load!r} N")
        if self.length is not None and self.length <= 0:
            raise UsageError(f"length must be positive, got {self.length!r} m")
        if self.test == "contact" and self.contact_dy is None:
            raise UsageError("a contact row needs contact_dy")
        if self.test == "free" and (self.contact_dy, self.force, self.contact_angle) != (None, None, None):
            raise UsageError("a free row has no contact_dy, force or contact_angle")

    @property
    def has_tip(self) -> bool:
        """Whether both tip coordinates were measured."""
        return self.tip_x is not None and self.tip_y is not None

    def condition(self) -> Condition:
        """The :class:`~usba_ctrl.model.equilibrium.Condition` this row was measured under."""
        return Condition(
            pressure=self.pressure,
            load=self.load,
            load_dir=self.load_dir,
            contact_dy=self.contact_dy if self.test == "contact" else None,
            gravity_dir=self.gravity_dir,
        )

    def public(self) -> dict[str, str | float | None]:
        """The row in the log's public units, keyed by column (``None`` = empty cell)."""

        def scaled(v: float | None, f: float) -> float | None:
            return None if v is None else v * f

        def deg(v: float | None) -> float | None:
            return None if v is None else math.degrees(v)

        return {
            "test": self.test,
            "pressure_kpa": self.pressure / 1e3,
            "load_n": self.load,
            "load_dir_deg": math.degrees(self.load_dir),
            "gravity_dir_deg": deg(self.gravity_dir),
            "tip_x_mm": scaled(self.tip_x, 1e3),
            "tip_y_mm": scaled(self.tip_y, 1e3),
            "length_mm": scaled(self.length, 1e3),
            "bend_angle_deg": deg(self.bend_angle),
            "contact_dy_mm": scaled(self.contact_dy, 1e3),
            "force_n": self.force,
            "contact_angle_deg": deg(self.contact_angle),
        }


def _angle_key(a: float | None) -> float | None:
    """An angle wrapped to (−π, π] and rounded, so −90° and 270° group together."""
    if a is None:
        return None
    r = round(math.remainder(a, math.tau), 12) + 0.0
    return -r if r == round(-math.pi, 12) else r


def sweep_key(row: LogRow) -> tuple[str, float, float | None, float | None, float | None]:
    """The sweep a row belongs to: ``(test, load, load_dir, gravity_dir, contact_dy)`` (SI).

    Angles are wrapped to (−π, π]; the load direction is ``None`` for a zero load (it has
    no effect then).
    """
    return (
        row.test,
        row.load + 0.0,
        _angle_key(row.load_dir) if row.load > 0 else None,
        _angle_key(row.gravity_dir),
        row.contact_dy,
    )


@dataclass(frozen=True)
class Sweep:
    """Rows measured along one loading path, in file order (docs/solvers.md).

    Parameters
    ----------
    key : :func:`sweep_key` of every row
    rows : the rows, in file order; each starts from the previous row's state
    """

    key: tuple
    rows: tuple[LogRow, ...]

    @property
    def test(self) -> str:
        """``"free"`` or ``"contact"``."""
        return self.rows[0].test

    @property
    def label(self) -> str:
        """A readable name, e.g. ``free load=0.4905N dir=-90° g=-90°`` or ``contact dy=40mm g=-90°``."""
        r = self.rows[0]
        parts = [r.test]
        if r.test == "free" or r.load > 0:
            parts.append(f"load={r.load:.4g}N")
        if r.load > 0:
            parts.append(f"dir={math.degrees(r.load_dir):.4g}°")
        if r.contact_dy is not None:
            parts.append(f"dy={r.contact_dy * 1e3:.4g}mm")
        if r.gravity_dir is not None:
            parts.append(f"g={math.degrees(r.gravity_dir):.4g}°")
        return " ".join(parts)

    def conditions(self) -> list[Condition]:
        """The rows' conditions, in order."""
        return [r.condition() for r in self.rows]


@dataclass(frozen=True)
class ExperimentLog:
    """A validated experiment log.

    Parameters
    ----------
    path : the file it was read from (or a name for text that was parsed)
    rows : the data rows, in file order
    """

    path: str
    rows: tuple[LogRow, ...]

    def __len__(self) -> int:
        return len(self.rows)

    def sweeps(self) -> list[Sweep]:
        """The sweeps, in order of first appearance; each keeps its rows in file order."""
        groups: dict[tuple, list[LogRow]] = {}
        for row in self.rows:
            groups.setdefault(sweep_key(row), []).append(row)
        return [Sweep(key, tuple(rows)) for key, rows in groups.items()]

    def free_rows(self) -> tuple[LogRow, ...]:
        """The end-free rows."""
        return tuple(r for r in self.rows if r.test == "free")

    def contact_rows(self) -> tuple[LogRow, ...]:
        """The contact rows."""
        return tuple(r for r in self.rows if r.test == "contact")

    def tip_rows(self) -> tuple[LogRow, ...]:
        """Free rows with a measured tip: the rows of the paper's tip error (docs/cli.md)."""
        return tuple(r for r in self.rows if r.test == "free" and r.has_tip)

    def identification_rows(self) -> tuple[LogRow, ...]:
        """Free rows with zero load in a horizontal plane (``gravity_dir`` empty): paper §5."""
        return tuple(r for r in self.rows if r.test == "free" and r.load == 0 and r.gravity_dir is None)


# ---------------------------------------------------------------- reading


def read_log(path: str | os.PathLike[str]) -> ExperimentLog:
    """Read and validate an experiment log.

    Parameters
    ----------
    path : the CSV file

    Returns
    -------
    ExperimentLog

    Raises
    ------
    LogError
        On any problem, naming the file, line and column.
    """
    name = str(path)
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise LogError(name, "no such log file") from None
    except IsADirectoryError:
        raise LogError(name, "is a directory, not a log file") from None
    except OSError as exc:
        raise LogError(name, f"cannot read the log file ({exc.__class__.__name__}: {exc.strerror})") from None
    return parse_log(_decode(data, name), name)


def _decode(data: bytes, name: str) -> str:
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        start = data.rfind(b"\n", 0, exc.start) + 1
        line = data.count(b"\n", 0, exc.start) + 1
        prefix = data[start : exc.start].decode("utf-8", errors="replace")
        if line == 1 and prefix.startswith("\ufeff"):
            prefix = prefix[1:]
        field = prefix.count(",") + 1
        raise LogError(
            name,
            f"not a UTF-8 text file (byte 0x{data[exc.start]:02x} at character {len(prefix) + 1} of the line)",
            line,
            field,
            HEADER[field - 1] if field <= len(HEADER) else None,
        ) from None


def parse_log(text: str, name: str = "<log>") -> ExperimentLog:
    """Validate the text of a log and convert it to SI.

    Parameters
    ----------
    text : the CSV text (header first)
    name : the file name that error messages give

    Returns
    -------
    ExperimentLog
    """
    if text.startswith("\ufeff"):
        text = text[1:]
    if "\x00" in text:
        pos = text.index("\x00")
        line = text.count("\n", 0, pos) + 1
        prefix = text[text.rfind("\n", 0, pos) + 1 : pos]
        field = prefix.count(",") + 1
        raise LogError(name, "not a CSV text file (NUL byte)", line, field, HEADER[field - 1] if field <= len(HEADER) else None)
    if not text.strip():
        raise LogError(name, f"empty file; expected the header {','.join(HEADER)}", 1, 1, HEADER[0])
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    rows: list[LogRow] = []
    header_seen = False
    last = 0
    while True:
        start = last + 1
        try:
            record = next(reader)
        except StopIteration:
            break
        except csv.Error as exc:
            line = reader.line_num or start
            field = _quoted_field(text, line)
            raise LogError(
                name, f"not valid CSV ({exc})", line, field, HEADER[field - 1] if field <= len(HEADER) else None
            ) from None
        last = reader.line_num
        if not record:  # a blank line
            continue
        cells = [c.strip() for c in record]
        if not header_seen:
            _check_header(cells, name, start)
            header_seen = True
            continue
        rows.append(_parse_row(cells, name, start, len(rows)))
    if not header_seen:
        raise LogError(name, f"empty file; expected the header {','.join(HEADER)}", 1, 1, HEADER[0])
    if not rows:
        raise LogError(name, "no data rows after the header", last + 1, 1, HEADER[0])
    return ExperimentLog(name, tuple(rows))


def _quoted_field(text: str, line: int) -> int:
    """The 1-based field of ``line`` that holds the first quote (where CSV parsing fails)."""
    lines = text.splitlines()
    cells = lines[line - 1].split(",") if 0 < line <= len(lines) else []
    return next((k + 1 for k, c in enumerate(cells) if '"' in c), 1)


def _check_header(cells: list[str], name: str, line: int) -> None:
    if tuple(cells) == HEADER:
        return
    i = next(k for k in range(max(len(cells), len(HEADER))) if k >= len(cells) or k >= len(HEADER) or cells[k] != HEADER[k])
    missing = [c for c in HEADER if c not in cells]
    unexpected = [c for c in cells if c not in HEADER]
    duplicated = sorted({c for c in cells if c in HEADER and cells.count(c) > 1}, key=HEADER.index)
    parts = []
    if missing:
        parts.append("missing " + ", ".join(missing))
    if unexpected:
        parts.append("unexpected " + ", ".join(repr(c) for c in unexpected))
    if duplicated:
        parts.append("duplicated " + ", ".join(duplicated))
    if not parts:
        parts.append(f"columns out of order ({HEADER[i]} belongs in column {i + 1})")
    raise LogError(
        name,
        f"wrong header: {'; '.join(parts)}; expected exactly {','.join(HEADER)}",
        line,
        i + 1,
        cells[i] if i < len(cells) and cells[i] else None,
    )


def _parse_row(cells: list[str], name: str, line: int, index: int) -> LogRow:
    if len(cells) != len(HEADER):
        col = min(len(cells), len(HEADER)) + 1
        what = f"the row has {len(cells)} cells, the header has {len(HEADER)}"
        what += f" (first missing: {HEADER[col - 1]})" if len(cells) < len(HEADER) else " (extra cells)"
        raise LogError(name, what, line, col, HEADER[col - 1] if col <= len(HEADER) else None)
    cell = dict(zip(HEADER, cells))

    def fail(column: str, what: str) -> LogError:
        return LogError(name, what, line, _COL[column], column)

    def number(column: str) -> float | None:
        text = cell[column]
        if text == "":
            return None
        if _NONFINITE.fullmatch(text):
            raise fail(column, f"{text!r} is not a finite number")
        if not _NUMBER.fullmatch(text):
            raise fail(column, f"{text!r} is not a number")
        v = float(text)
        if not math.isfinite(v):
            raise fail(column, f"{text!r} is out of range")
        return v + 0.0

    test = cell["test"]
    if test == "":
        raise fail("test", "empty test; expected free or contact")
    if test not in TESTS:
        raise fail("test", f"unknown test {test!r}; expected free or contact")
    values = {c: number(c) for c in HEADER[1:]}

    p = values["pressure_kpa"]
    if p is None:
        raise fail("pressure_kpa", "the pressure is required")
    if p < 0:
        raise fail("pressure_kpa", f"negative pressure {cell['pressure_kpa']} kPa")
    load = values["load_n"]
    if load is not None and load < 0:
        raise fail("load_n", f"negative load {cell['load_n']} N; give the direction in load_dir_deg instead")
    length = values["length_mm"]
    if length is not None and length <= 0:
        raise fail("length_mm", f"the length must be positive, got {cell['length_mm']} mm")
    if test == "contact" and values["contact_dy_mm"] is None:
        raise fail("contact_dy_mm", "a contact row needs contact_dy_mm (the height of the plane)")
    if test == "free":
        for column in _FREE_ONLY_EMPTY:
            if values[column] is not None:
                raise fail(
                    column,
                    f"ambiguous: a free row with {column} = {cell[column]}; "
                    "a row with a contact plane must have test = contact",
                )

    def mm(column: str) -> float | None:
        v = values[column]
        return None if v is None else v / 1e3

    def rad(column: str) -> float | None:
        v = values[column]
        return None if v is None else math.radians(v)

    load_dir = rad("load_dir_deg")
    return LogRow(
        index=index,
        line=line,
        test=test,
        pressure=p * 1e3,
        load=0.0 if load is None else load,
        load_dir=HANGING if load_dir is None else load_dir,
        gravity_dir=rad("gravity_dir_deg"),
        tip_x=mm("tip_x_mm"),
        tip_y=mm("tip_y_mm"),
        length=mm("length_mm"),
        bend_angle=rad("bend_angle_deg"),
        contact_dy=mm("contact_dy_mm"),
        force=values["force_n"],
        contact_angle=rad("contact_angle_deg"),
    )


# ---------------------------------------------------------------- writing


def _format_cell(v: Any) -> str:
    """A cell's text; raises ``TypeError`` for a value that is not a number, text or empty."""
    if v is None:
        return ""
    if isinstance(v, str):
        return v
    if isinstance(v, bool) or not isinstance(v, numbers.Real):
        raise TypeError(f"cannot write {v!r} ({type(v).__name__}) as a number")
    if isinstance(v, numbers.Integral):
        return str(int(v))
    return repr(float(v))


def format_log(rows: Iterable[LogRow | Mapping[str, Any]], name: str = "<log>") -> str:
    """The CSV text of a log, validated as :func:`read_log` would validate it.

    Parameters
    ----------
    rows : :class:`LogRow` s (SI), or mappings from column name to a value in the column's
        public unit (``None`` or a missing key = empty cell); ``index`` and ``line`` of a
        ``LogRow`` are ignored
    name : the file name that error messages give

    Raises
    ------
    LogError
        For a row that cannot be formatted or would not read back as a valid log.
    """
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(HEADER)
    for k, row in enumerate(rows):
        line = k + 2
        if isinstance(row, LogRow):
            public: Mapping[str, Any] = row.public()
        elif isinstance(row, Mapping):
            public = row
            unknown = [c for c in public if c not in _COL]
            if unknown:
                raise LogError(name, f"unknown column {unknown[0]!r}; expected {','.join(HEADER)}", line)
        else:
            raise LogError(name, f"cannot write a {type(row).__name__} as a log row (give a LogRow or a mapping)", line)
        cells = []
        for column in HEADER:
            try:
                cells.append(_format_cell(public.get(column)))
            except TypeError as exc:
                raise LogError(name, str(exc), line, _COL[column], column) from None
        writer.writerow(cells)
    text = out.getvalue()
    parse_log(text, name)  # what is written must read back
    return text


def write_log(path: str | os.PathLike[str], rows: Iterable[LogRow | Mapping[str, Any]]) -> None:
    """Write an experiment log atomically: on any failure an existing file is left untouched.

    Parameters
    ----------
    path : the CSV file
    rows : as for :func:`format_log`

    Raises
    ------
    LogError
        For a row that cannot be written (nothing is written then).
    """
    name = str(path)
    text = format_log(rows, name)
    try:
        write_text_atomic(path, text)
    except LogError:
        raise
    except UsageError as exc:
        raise LogError(name, str(exc).removeprefix(f"{name}: ")) from None
