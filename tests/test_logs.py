"""The experiment log: reading the sample, validation messages, sweeps, atomic writing."""

from __future__ import annotations

import math
import pickle
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usba_ctrl.experiments.logs import (
    HEADER,
    ExperimentLog,
    LogError,
    LogRow,
    Sweep,
    format_log,
    parse_log,
    read_log,
    write_log,
)
from usba_ctrl.model.equilibrium import Condition

SAMPLE = Path(__file__).resolve().parents[1] / "usba_ctrl" / "data" / "sample_log.csv"

HEAD = ",".join(HEADER)
FREE = "free,5.0,0.0,-90,,349.715,183.122,410.572,54.914,,,"
CONTACT = "contact,4.0,0,-90,-90,,,,,40.0,0.2104,21.421"


@pytest.fixture(scope="module")
def sample() -> ExperimentLog:
    return read_log(SAMPLE)


def _write(tmp_path: Path, text: str | bytes, name: str = "bad.csv") -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text, encoding="utf-8")
    return p


def _error(p: Path) -> LogError:
    with pytest.raises(LogError) as info:
        read_log(p)
    return info.value


def _check(err: LogError, p: Path, line: int, column: str | int) -> None:
    """The message is one line naming the file, the line and the column."""
    msg = str(err)
    assert "\n" not in msg
    assert msg.startswith(f"{p}: line {line}, column "), msg
    assert err.line == line
    if isinstance(column, str):
        assert err.column_name == column, msg
        assert f"column {HEADER.index(column) + 1} ({column}):" in msg
    else:
        assert err.column == column, msg


# ---------------------------------------------------------------- the sample log


def test_sample_rows_in_si(sample: ExperimentLog) -> None:
    assert len(sample.rows) == 71
    assert [r.index for r in sample.rows] == list(range(71))
    assert [r.line for r in sample.rows] == list(range(2, 73))
    r = sample.rows[0]  # free,1.0,0.00000,-90,,394.858,41.145,398.292,11.708,,,
    assert (r.test, r.pressure, r.load, r.gravity_dir) == ("free", 1000.0, 0.0, None)
    assert r.load_dir == pytest.approx(-math.pi / 2, abs=1e-15)
    assert r.tip_x == pytest.approx(0.394858, rel=1e-15)
    assert r.tip_y == pytest.approx(0.041145, rel=1e-15)
    assert r.length == pytest.approx(0.398292, rel=1e-15)
    assert r.bend_angle == pytest.approx(math.radians(11.708), rel=1e-15)
    assert (r.contact_dy, r.force, r.contact_angle) == (None, None, None)
    r = sample.rows[14]  # free,0.0,0.49050,-90,-90,360.565,-148.756,,,,,
    assert (r.pressure, r.load, r.length, r.bend_angle) == (0.0, 0.4905, None, None)
    assert r.gravity_dir == pytest.approx(-math.pi / 2, abs=1e-15)
    assert r.tip_y == pytest.approx(-0.148756, rel=1e-15)
    r = sample.rows[44]  # contact,3.0,0.00000,-90,-90,,,,,40.0,0.0906,18.438
    assert (r.test, r.pressure, r.contact_dy, r.force) == ("contact", 3000.0, 0.04, 0.0906)
    assert r.contact_angle == pytest.approx(math.radians(18.438), rel=1e-15)
    assert (r.tip_x, r.tip_y, r.length) == (None, None, None)
    assert sample.rows[-1].line == 72 and sample.rows[-1].contact_dy == 0.08


def test_sample_conditions(sample: ExperimentLog) -> None:
    c = sample.rows[20].condition()
    assert isinstance(c, Condition)
    assert (c.pressure, c.load, c.contact_dy) == (6000.0, 0.4905, None)
    assert c.gravity_dir == pytest.approx(-math.pi / 2)
    c = sample.rows[-1].condition()
    assert (c.pressure, c.load, c.contact_dy) == (16000.0, 0.0, 0.08)


def test_sample_sweeps(sample: ExperimentLog) -> None:
    sweeps = sample.sweeps()
    assert len(sweeps) == 5
    assert [s.test for s in sweeps] == ["free"] * 3 + ["contact"] * 2
    assert [len(s.rows) for s in sweeps] == [14, 15, 15, 14, 13]
    assert [s.label for s in sweeps] == [
        "free load=0N",
        "free load=0.4905N dir=-90° g=-90°",
        "free load=0.981N dir=-90° g=-90°",
        "contact dy=40mm g=-90°",
        "contact dy=80mm g=-90°",
    ]
    for s in sweeps:  # file order within a sweep, pressures rising along it
        assert [r.index for r in s.rows] == sorted(r.index for r in s.rows)
        assert all(b.pressure > a.pressure for a, b in zip(s.rows, s.rows[1:]))
        assert len(s.conditions()) == len(s.rows)
    assert sum(len(s.rows) for s in sweeps) == 71


def test_sample_identification_rows(sample: ExperimentLog) -> None:
    ident = sample.identification_rows()
    assert len(ident) == 14
    assert [r.index for r in ident] == list(range(14))
    assert all(r.test == "free" and r.load == 0 and r.gravity_dir is None for r in ident)
    assert len(sample.free_rows()) == 44 and len(sample.contact_rows()) == 27
    assert len(sample.tip_rows()) == 44


# ---------------------------------------------------------------- sweeps


def test_sweeps_group_by_key_in_order_of_first_appearance() -> None:
    text = "\n".join([
        HEAD,
        "free,1,0.5,-90,-90,,,,,,,",
        "free,1,0,,,,,,,,,",
        "free,2,0.5,270,-90,,,,,,,",  # same direction as -90°
        "free,2,0,0,,,,,,,,",  # a zero load has no direction
        "free,3,0.5,-90,0,,,,,,,",  # another gravity direction
        "contact,3,0,,,,,,,20,,",
        "contact,4,0,,,,,,,20.0,,",
        "contact,4,0,,,,,,,30,,",
    ]) + "\n"
    sweeps = parse_log(text, "x.csv").sweeps()
    assert [[r.index for r in s.rows] for s in sweeps] == [[0, 2], [1, 3], [4], [5, 6], [7]]
    assert isinstance(sweeps[0], Sweep)


# ---------------------------------------------------------------- malformed files


def test_missing_file(tmp_path: Path) -> None:
    p = tmp_path / "nope.csv"
    err = _error(p)
    assert str(err) == f"{p}: no such log file"


def test_directory(tmp_path: Path) -> None:
    err = _error(tmp_path)
    assert str(err).startswith(f"{tmp_path}: ")


@pytest.mark.parametrize("text", ["", "\n\n", "  \n"])
def test_empty_file(tmp_path: Path, text: str) -> None:
    p = _write(tmp_path, text)
    err = _error(p)
    _check(err, p, 1, "test")
    assert "empty" in str(err)


def test_not_utf8(tmp_path: Path) -> None:
    p = _write(tmp_path, (HEAD + "\n" + FREE + "\n").encode() + b"free,1\xff.0,0,,,,,,,,,\n")
    err = _error(p)
    _check(err, p, 3, "pressure_kpa")
    assert "UTF-8" in str(err)


def test_binary_file(tmp_path: Path) -> None:
    p = _write(tmp_path, b"PK\x03\x04\x00\x00")
    err = _error(p)
    assert str(err).startswith(f"{p}: line 1, column 1")


def test_not_csv(tmp_path: Path) -> None:
    p = _write(tmp_path, HEAD + '\nfree,"1.0"x,0,,,,,,,,,\n')
    err = _error(p)
    _check(err, p, 2, "pressure_kpa")
    assert "CSV" in str(err)


@pytest.mark.parametrize(
    ("header", "column", "words"),
    [
        (HEAD.replace("load_n,", ""), 3, ["missing load_n"]),
        (HEAD.replace("load_n", "load_kg"), 3, ["missing load_n", "unexpected 'load_kg'"]),
        (HEAD + ",comment", 13, ["unexpected 'comment'"]),
        (HEAD.replace("tip_x_mm,tip_y_mm", "tip_y_mm,tip_x_mm"), 6, ["out of order"]),
        (HEAD.replace("pressure_kpa", "test"), 2, ["duplicated test", "missing pressure_kpa"]),
        (FREE, 1, ["missing test"]),  # no header at all
    ],
)
def test_wrong_header(tmp_path: Path, header: str, column: int, words: list[str]) -> None:
    p = _write(tmp_path, header + "\n" + FREE + "\n")
    err = _error(p)
    _check(err, p, 1, column)
    for w in words:
        assert w in str(err)


def test_header_only(tmp_path: Path) -> None:
    p = _write(tmp_path, HEAD + "\n")
    err = _error(p)
    _check(err, p, 2, "test")
    assert "no data rows" in str(err)


@pytest.mark.parametrize(
    ("row", "column", "word"),
    [
        ("free,1.0,0,-90,,1,2,3,4,,", "contact_angle_deg", "11 cells"),
        ("free,1.0,0,-90", "gravity_dir_deg", "4 cells"),
        (FREE + ",", 13, "13 cells"),
        ("free,abc,0,-90,,,,,,,,", "pressure_kpa", "not a number"),
        ("free,1.0,0.5N,-90,,,,,,,,", "load_n", "not a number"),
        ("free,1_0,0,-90,,,,,,,,", "pressure_kpa", "not a number"),
        ("free,1.0,0,-90,,nan,2,,,,,", "tip_x_mm", "not a finite"),
        ("free,1.0,0,-90,,1,-inf,,,,,", "tip_y_mm", "not a finite"),
        ("free,1.0,0,-90,,1,2,1e999,,,,", "length_mm", "out of range"),
        ("free,1.0,0,-90,,1,2,-5,,,,", "length_mm", "positive"),
        ("free,-0.5,0,-90,,,,,,,,", "pressure_kpa", "negative pressure"),
        ("free,,0,-90,,,,,,,,", "pressure_kpa", "required"),
        ("free,1.0,-0.49,-90,,,,,,,,", "load_n", "negative load"),
        ("Free,1.0,0,-90,,,,,,,,", "test", "unknown test"),
        ("bending,1.0,0,-90,,,,,,,,", "test", "unknown test"),
        (",1.0,0,-90,,,,,,,,", "test", "empty test"),
        ("contact,4.0,0,-90,-90,,,,,,0.2,21", "contact_dy_mm", "needs contact_dy_mm"),
        ("free,4.0,0,-90,-90,1,2,,,40,,", "contact_dy_mm", "ambiguous"),
        ("free,4.0,0,-90,-90,1,2,,,,0.3,", "force_n", "ambiguous"),
        ("free,4.0,0,-90,-90,1,2,,,,,30", "contact_angle_deg", "ambiguous"),
    ],
)
def test_bad_row(tmp_path: Path, row: str, column: str | int, word: str) -> None:
    # a good row, a blank line (skipped, still counted), then the bad row on line 4
    p = _write(tmp_path, "\n".join([HEAD, FREE, "", row, CONTACT]) + "\n")
    err = _error(p)
    _check(err, p, 4, column)
    assert word in str(err)


def test_crlf_and_bom(tmp_path: Path) -> None:
    p = _write(tmp_path, ("\ufeff" + HEAD + "\r\n" + FREE + "\r\n" + CONTACT + "\r\n").encode("utf-8"))
    log = read_log(p)
    assert [r.test for r in log.rows] == ["free", "contact"]
    assert [r.line for r in log.rows] == [2, 3]


def test_log_error_is_a_value_error_and_pickles() -> None:
    err = LogError("f.csv", "bad", 3, 2, "pressure_kpa")
    assert isinstance(err, ValueError)
    back = pickle.loads(pickle.dumps(err))
    assert str(back) == str(err) == "f.csv: line 3, column 2 (pressure_kpa): bad"


def test_row_validates_itself() -> None:
    with pytest.raises(ValueError):
        LogRow(0, 2, "contact", 1000.0)  # no contact plane
    with pytest.raises(ValueError):
        LogRow(0, 2, "free", -1.0)
    with pytest.raises(ValueError):
        LogRow(0, 2, "free", 1000.0, tip_x=float("nan"))


# ---------------------------------------------------------------- writing


def test_round_trip(tmp_path: Path, sample: ExperimentLog) -> None:
    p = tmp_path / "copy.csv"
    write_log(p, sample.rows)
    back = read_log(p)
    assert len(back.rows) == len(sample.rows)
    for a, b in zip(sample.rows, back.rows):
        assert (a.index, a.line, a.test) == (b.index, b.line, b.test)
        for name in ("pressure", "load", "load_dir", "gravity_dir", "tip_x", "tip_y", "length",
                     "bend_angle", "contact_dy", "force", "contact_angle"):
            va, vb = getattr(a, name), getattr(b, name)
            assert (va is None) == (vb is None), name
            if va is not None:
                assert vb == pytest.approx(va, rel=1e-14, abs=1e-300), name
    assert [s.label for s in back.sweeps()] == [s.label for s in sample.sweeps()]
    assert [t for t in tmp_path.iterdir() if t.name != "copy.csv"] == []


def test_write_public_mappings(tmp_path: Path) -> None:
    p = tmp_path / "synthetic.csv"
    write_log(p, [
        {"test": "free", "pressure_kpa": 2, "tip_x_mm": 391.631, "tip_y_mm": 73.635},
        {"test": "contact", "pressure_kpa": 4.0, "gravity_dir_deg": -90, "contact_dy_mm": 40.0, "force_n": 0.2},
    ])
    lines = p.read_text(encoding="utf-8").splitlines()
    assert lines[0] == HEAD
    assert lines[1] == "free,2,,,,391.631,73.635,,,,,"
    log = read_log(p)
    assert log.rows[0].load_dir == pytest.approx(-math.pi / 2) and log.rows[0].tip_y == pytest.approx(0.073635)
    assert log.rows[1].condition().contact_dy == pytest.approx(0.04)
    assert format_log(log.rows).splitlines()[0] == HEAD


@pytest.mark.parametrize(
    ("bad", "column", "word"),
    [
        ({"test": "free", "pressure_kpa": object()}, "pressure_kpa", "cannot write"),
        ({"test": "free", "pressure_kpa": 1.0, "load_n": True}, "load_n", "cannot write"),
        ({"test": "free", "pressure_kpa": float("nan")}, "pressure_kpa", "not a finite"),
        ({"test": "free", "pressure_kpa": 1.0, "contact_dy_mm": 40}, "contact_dy_mm", "ambiguous"),
        ({"test": "free", "pressure_kpa": 1.0, "load_kg": 1}, None, "unknown column"),
    ],
)
def test_failed_write_leaves_file_untouched(tmp_path: Path, bad: dict, column: str | None, word: str) -> None:
    p = tmp_path / "log.csv"
    p.write_text("previous content\n", encoding="utf-8")
    good = {"test": "free", "pressure_kpa": 1.0}
    with pytest.raises(LogError) as info:
        write_log(p, [good, bad])
    msg = str(info.value)
    assert msg.startswith(f"{p}: line 3") and word in msg, msg
    if column is not None:
        assert info.value.column_name == column
    assert p.read_text(encoding="utf-8") == "previous content\n"
    assert [t.name for t in tmp_path.iterdir()] == ["log.csv"]


def test_write_no_rows_and_missing_directory(tmp_path: Path) -> None:
    with pytest.raises(LogError, match="no data rows"):
        write_log(tmp_path / "empty.csv", [])
    with pytest.raises(LogError, match="does not exist"):
        write_log(tmp_path / "no" / "such.csv", [{"test": "free", "pressure_kpa": 1}])
    assert list(tmp_path.iterdir()) == []


_finite = st.floats(-1e4, 1e4, allow_nan=False)
_nonneg = st.floats(0, 1e3, allow_nan=False)
_maybe = st.one_of(st.none(), _finite)


@st.composite
def _public_rows(draw: st.DrawFn) -> dict:
    test = draw(st.sampled_from(["free", "contact"]))
    row = {
        "test": test,
        "pressure_kpa": draw(_nonneg),
        "load_n": draw(st.one_of(st.none(), _nonneg)),
        "load_dir_deg": draw(_maybe),
        "gravity_dir_deg": draw(_maybe),
        "tip_x_mm": draw(_maybe),
        "tip_y_mm": draw(_maybe),
        "length_mm": draw(st.one_of(st.none(), st.floats(1e-3, 1e3))),
        "bend_angle_deg": draw(_maybe),
    }
    if test == "contact":
        row.update(contact_dy_mm=draw(_finite), force_n=draw(_maybe), contact_angle_deg=draw(_maybe))
    return row


@settings(derandomize=True, max_examples=60, deadline=None)
@given(st.lists(_public_rows(), min_size=1, max_size=6))
def test_public_rows_round_trip(rows: list[dict]) -> None:
    log = parse_log(format_log(rows, "mem.csv"), "mem.csv")
    assert len(log.rows) == len(rows)
    for row, got in zip(rows, log.rows):
        pub = got.public()
        assert pub["test"] == row["test"]
        for key, value in row.items():
            if key == "test":
                continue
            if value is None:
                expect = {"load_n": 0.0, "load_dir_deg": -90.0}.get(key)
                assert pub[key] == expect, key
            else:
                assert pub[key] == pytest.approx(value, rel=1e-12, abs=1e-12), key
