"""Rerun recordings: write synthetic curves (circular arcs, closed form), read them back.

No solver is involved: the pure-pressure state of the base model is a circular arc of
curvature κ = P·A_in·e0/EI over the reference length, which is all these tests need.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from usba_ctrl.cli import main
from usba_ctrl.model.equilibrium import Condition, Equilibrium
from usba_ctrl.output import recording as rec
from usba_ctrl.output.recording import writer as rec_write
from usba_ctrl.output.recording.blueprint import viewer_draws_y_up

LOG_HEADER_5 = (
    "test,pressure_kpa,load_n,load_dir_deg,gravity_dir_deg,tip_x_mm,tip_y_mm,length_mm,"
    "bend_angle_deg,contact_dy_mm,force_n,contact_angle_deg"
)  # docs/log-format.md, verbatim
L0, E0, A_IN, EI = 0.394, 14.3e-3, 2668e-6, 0.0806
# rerun-sdk installs the `rerun` CLI beside the interpreter (a venv's bin), else it is on PATH
RERUN = Path(sys.executable).with_name("rerun")
if not RERUN.exists() and shutil.which("rerun"):
    RERUN = Path(shutil.which("rerun"))


def arc(pressure: float, n: int = 41, length: float = L0) -> np.ndarray:
    """The neutral axis of a pure-pressure state: a circular arc (metres), base to tip."""
    kappa = pressure * A_IN * E0 / EI
    s = np.linspace(0.0, length, n)
    if kappa == 0:
        return np.column_stack([s, np.zeros_like(s)])
    return np.column_stack([np.sin(kappa * s) / kappa, (1 - np.cos(kappa * s)) / kappa])


def sweep_sets(k: int = 12, p_max: float = 12e3, first_row: int = 0):
    """A base and a PCC-like model on one sweep, plus noisy measurements with gaps."""
    rng = np.random.default_rng(7)
    p = np.linspace(0.0, p_max, k)
    rows = np.arange(first_row, first_row + k)
    base_shapes = [arc(pi, n=21 + i) for i, pi in enumerate(p)]  # strips of different lengths
    base_shapes[3] = np.zeros((0, 2))  # a row without a solution
    base_tips = np.array([s[-1] if len(s) else (math.nan, math.nan) for s in base_shapes])
    force = np.where(np.arange(k) % 4 == 1, math.nan, np.linspace(0.0, 1.5, k))
    base = rec.CurveSet("base", "free load=0N", rows, p, base_shapes, base_tips,
                        {"force_n": force, "tip_error_mm": rng.uniform(0, 5, k)})
    pcc_shapes = [arc(pi, length=1.01 * L0) for pi in p]
    pcc = rec.CurveSet("pcc", "free load=0N", rows, p, pcc_shapes, np.array([s[-1] for s in pcc_shapes]), {})
    meas_tips = base_tips + rng.normal(0, 1e-3, base_tips.shape)
    meas_tips[::5] = math.nan  # not measured
    meas = rec.MeasuredSet("free load=0N", rows, p + 300.0, meas_tips, {"length_mm": np.full(k, 400.25)})
    return base, pcc, meas


def f32_mm(a: np.ndarray) -> np.ndarray:
    """What a position in metres is stored as: float32 millimetres."""
    return np.float32(np.asarray(a) * 1e3)


def write_sample(tmp_path: Path, name: str = "run.rrd") -> tuple[Path, tuple]:
    sets = sweep_sets()
    path = rec.write_recording(
        tmp_path / name, "compare", sets[:2], [sets[2]], {"wall": 0.05},
        sweeps={"free load=0N": {"test": "free", "load_n": 0.0, "load_dir_deg": -90.0, "gravity_dir_deg": None}},
        properties={"command": "compare", "ei_nm2": EI},
    )
    return path, sets


# ---------------------------------------------------------------- round trip


def test_round_trip_arrays(tmp_path: Path) -> None:
    path, (base, pcc, meas) = write_sample(tmp_path)
    got = rec.read_recording(path)
    assert got.run == "compare" and got.application_id == rec.APPLICATION_ID and got.has_blueprint
    assert {(c.model, c.sweep) for c in got.curves} == {("base", "free_load0N"), ("pcc", "free_load0N")}
    for want in (base, pcc):
        c = got.curve(want.model, want.sweep)
        np.testing.assert_array_equal(c.rows, want.rows)
        np.testing.assert_array_equal(c.pressure_pa, want.pressure_pa)  # through the pressure_kpa scalar: exact
        assert len(c.shapes) == len(want.shapes)
        for a, b in zip(c.shapes, want.shapes):
            assert a.shape == b.shape
            np.testing.assert_array_equal(f32_mm(a), f32_mm(b))
        np.testing.assert_array_equal(f32_mm(c.tips), f32_mm(want.tips))  # NaN where no tip
        for name, values in want.scalars.items():
            np.testing.assert_array_equal(c.scalars[name], values)  # Scalars are float64: exact, NaN kept
        np.testing.assert_allclose(c.scalars["pressure_kpa"], want.pressure_pa / 1e3, rtol=1e-15)
    m = got.measurement(meas.sweep)
    np.testing.assert_array_equal(f32_mm(m.tips), f32_mm(meas.tips))
    np.testing.assert_array_equal(m.scalars["length_mm"], meas.scalars["length_mm"])
    np.testing.assert_array_equal(m.pressure_pa, meas.pressure_pa)
    assert got.planes == {"wall": pytest.approx(0.05, rel=1e-7)}
    assert got.sweeps["free_load0N"] == {"test": "free", "load_n": 0.0, "load_dir_deg": -90.0}
    assert got.properties["command"] == "compare" and got.properties["ei_nm2"] == EI


def test_entity_layout_and_timelines(tmp_path: Path) -> None:
    path, (base, _, _) = write_sample(tmp_path)
    got = rec.read_recording(path)
    ents = {e.path: e for e in got.entities}
    shape = ents["/compare/base/shape/free_load0N"]
    assert shape.archetypes[0] == "LineStrips2D" and shape.rows == len(base.rows)
    assert shape.timelines == {"pressure_pa": (0, 12000), "row": (0, 11)}
    assert ents["/compare/base/tip/free_load0N"].archetypes == ("Points2D",)
    assert ents["/compare/measured/tip/free_load0N"].archetypes == ("Points2D",)
    for name in ("force_n", "tip_error_mm", "pressure_kpa"):
        e = ents[f"/compare/base/scalars/free_load0N/{name}"]
        assert e.archetypes[0] == "Scalars" and e.rows == len(base.rows)
    assert "SeriesPoints" in ents["/compare/measured/scalars/free_load0N/length_mm"].archetypes
    plane = ents["/compare/contact_plane/wall"]
    assert plane.archetypes == ("LineStrips2D",) and plane.static_rows == 1 and plane.rows == 0
    # the 2-D view's frame, +y up: ViewCoordinates (rerun >= 0.46), else a y flip
    assert ents["/compare"].archetypes == (("ViewCoordinates",) if viewer_draws_y_up() else ("Transform3D",))
    assert got.timelines == {"pressure_pa": (0, 12300), "row": (0, 11)}  # measured pressures are 0.3 kPa higher
    assert not any(p.startswith("/compare/contact_plane/") and p != "/compare/contact_plane/wall" for p in ents)


def test_default_blueprint_has_spatial_and_time_series_views(tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    path, _ = write_sample(tmp_path)
    reader = RrdReader(path)
    kinds, queries = [], []
    for chunk in reader.stream(store=reader.blueprints()[0]):
        batch = chunk.to_record_batch()
        if "ViewBlueprint:class_identifier" in batch.schema.names:
            kinds += [v[0] for v in batch.column("ViewBlueprint:class_identifier").to_pylist()]
        if "ViewContents:query" in batch.schema.names:
            queries += [q for v in batch.column("ViewContents:query").to_pylist() for q in v]
    assert "2D" in kinds and kinds.count("TimeSeries") >= 3
    assert "+ /compare/**" in queries and "/compare/base/scalars/free_load0N/force_n" in queries


def test_many_rows_in_bulk(tmp_path: Path) -> None:
    k = 400
    p = np.linspace(0, 15e3, k)
    shapes = [arc(pi, n=64) for pi in p]
    c = rec.CurveSet("proposed", "s", np.arange(k), p, shapes, np.array([s[-1] for s in shapes]),
                     {"force_n": np.linspace(0, 2, k)})
    got = rec.read_recording(rec.write_recording(tmp_path / "bulk.rrd", "predict", [c], timeline="row"))
    back = got.curve("proposed", "s")
    assert len(back.rows) == k
    np.testing.assert_array_equal(f32_mm(np.concatenate(back.shapes)), f32_mm(np.concatenate(shapes)))
    np.testing.assert_array_equal(back.scalars["force_n"], c.scalars["force_n"])
    shape = next(e for e in got.entities if e.path == "/predict/proposed/shape/s")
    assert shape.rows == k


def test_rerun_rrd_verify_accepts_the_file(tmp_path: Path) -> None:
    assert RERUN.exists(), f"no rerun executable beside {sys.executable} nor on PATH (rerun-sdk installs it)"
    path, _ = write_sample(tmp_path)
    res = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120, env=os.environ)
    assert res.returncode == 0, res.stderr


# ---------------------------------------------------------------- writing


def test_failed_write_leaves_existing_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path, _ = write_sample(tmp_path)
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise RuntimeError("simulated failure while logging")

    monkeypatch.setattr(rec_write, "_log_set", boom)
    with pytest.raises(RuntimeError, match="simulated"):
        rec.write_recording(path, "other", sweep_sets()[:1])
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.rrd"]  # no temporary left behind


def test_write_creates_directory_with_ordinary_permissions(tmp_path: Path) -> None:
    path = rec.write_recording(tmp_path / "logs" / "deep" / "x.rrd", "solve", sweep_sets()[:1])
    assert path.is_file()
    mask = os.umask(0)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask


def test_names_become_entity_parts() -> None:
    assert rec.entity_part("free load=0.4905N dir=-90° g=-90°") == "free_load0.4905N_dir-90deg_g-90deg"
    assert rec.entity_part("a/b") == "a_b"
    assert rec.entity_part("..") == "_.."
    assert rec.entity_part("") == "_"


def test_clashing_sweep_names_stay_distinct(tmp_path: Path) -> None:
    base, _, _ = sweep_sets()
    other = rec.CurveSet("base", "free  load0N", base.rows, base.pressure_pa, base.shapes, base.tips, {})
    got = rec.read_recording(rec.write_recording(tmp_path / "c.rrd", "r", [base, other]))
    assert sorted(c.sweep for c in got.curves) == ["free_load0N", "free_load0N_2"]


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda b: rec.CurveSet("measured", "s", b.rows, b.pressure_pa, b.shapes, b.tips), "reserved"),
        (lambda b: rec.CurveSet("base", "s", b.rows, b.pressure_pa[:-1], b.shapes, b.tips), "pressure_pa"),
        (lambda b: rec.CurveSet("base", "s", b.rows, b.pressure_pa, b.shapes[:-1], b.tips), "shapes"),
        (lambda b: rec.CurveSet("base", "s", b.rows, b.pressure_pa, b.shapes, b.tips, {"bad name": b.pressure_pa}), "scalar name"),
        (lambda b: rec.CurveSet("base", "s", np.zeros(len(b.rows)), b.pressure_pa, b.shapes, b.tips), "unique"),
    ],
)
def test_bad_input_is_a_value_error(tmp_path: Path, make, match: str) -> None:
    base = sweep_sets()[0]
    with pytest.raises(ValueError, match=match):
        rec.write_recording(tmp_path / "bad.rrd", "r", [make(base)])
    assert not (tmp_path / "bad.rrd").exists()


def test_curves_from_equilibria() -> None:
    def eq(p: float, force: float | None = None) -> Equilibrium:
        xy = arc(p)
        return Equilibrium(
            condition=Condition(pressure=p, contact_dy=0.05 if force is not None else None),
            tip_x=xy[-1, 0], tip_y=xy[-1, 1], tip_angle=p * A_IN * E0 / EI * L0, length=L0,
            shape_type="arc", s_ref=np.linspace(0, L0, len(xy)), x=xy[:, 0], y=xy[:, 1],
            theta=np.zeros(len(xy)), method="test", iterations=0, residual=0.0, converged=True,
            base_moment=0.0, base_force=(0.0, 0.0), unknowns=(), force=force,
            contact_angle=None if force is None else 0.5,
        )

    c = rec.curves_from_equilibria("proposed", "contact dy=50mm", [eq(5e3, 0.2), None, eq(9e3, 0.7)],
                                   rows=[4, 5, 6], pressure_pa=[5e3, 7e3, 9e3], scalars={"tip_error_mm": [1, 2, 3]})
    np.testing.assert_array_equal(c.rows, [4, 5, 6])
    assert len(c.shapes[1]) == 0 and np.all(np.isnan(c.tips[1]))
    np.testing.assert_allclose(c.scalars["force_n"], [0.2, math.nan, 0.7])
    np.testing.assert_allclose(c.scalars["contact_angle_deg"][0], math.degrees(0.5))
    np.testing.assert_allclose(c.scalars["tip_y_mm"][2], arc(9e3)[-1, 1] * 1e3)
    assert c.scalars["tip_error_mm"].tolist() == [1, 2, 3]
    with pytest.raises(ValueError, match="pressure_pa"):
        rec.curves_from_equilibria("proposed", "s", [eq(5e3), None])
    assert rec.sweep_conditions(Condition(pressure=1e3, load=0.5, contact_dy=0.05)) == {
        "test": "contact", "load_n": 0.5, "load_dir_deg": -90.0, "gravity_dir_deg": None, "contact_dy_mm": 50.0,
    }


# ---------------------------------------------------------------- export


def test_export_csv_has_the_log_header(tmp_path: Path) -> None:
    path, (base, pcc, meas) = write_sample(tmp_path)
    out = rec.export_csv(rec.read_recording(path), tmp_path / "out.csv")
    lines = out.read_text(encoding="utf-8").splitlines()
    assert lines[0] == "model,sweep,row," + LOG_HEADER_5
    assert ",".join(rec.EXPORT_HEADER[3:]) == LOG_HEADER_5
    import csv

    rows = list(csv.DictReader(lines))
    assert len(rows) == 3 * len(base.rows)  # one per (model, sweep, row)
    assert [r["model"] for r in rows[:3]] == ["measured", "base", "pcc"]  # by row, measured first
    b = [r for r in rows if r["model"] == "base"]
    assert float(b[2]["tip_x_mm"]) == pytest.approx(base.tips[2, 0] * 1e3, rel=1e-6)
    assert b[3]["tip_x_mm"] == "" and b[1]["force_n"] == ""  # no solution / NaN force → empty cells
    assert float(b[2]["force_n"]) == base.scalars["force_n"][2]
    assert float(b[5]["pressure_kpa"]) == base.pressure_pa[5] / 1e3
    assert {r["test"] for r in rows} == {"free"} and {r["load_dir_deg"] for r in rows} == {"-90.0"}
    m = [r for r in rows if r["model"] == "measured"]
    assert m[0]["tip_x_mm"] == "" and float(m[1]["length_mm"]) == 400.25


# ---------------------------------------------------------------- the inspect command


def test_inspect_reports_entities(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    path, _ = write_sample(tmp_path)
    assert main(["inspect", str(path)]) == 0
    out, err = capfd.readouterr()
    for entity in ("/compare/base/shape/free_load0N", "/compare/measured/tip/free_load0N", "/compare/contact_plane/wall"):
        assert entity in out
    assert "LineStrips2D" in out and "Points2D" in out and "Scalars" in out
    assert "row 0..11" in out and err == ""


def test_inspect_json_is_one_object(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    path, _ = write_sample(tmp_path)
    assert main(["inspect", str(path), "--json", "--export", str(tmp_path / "e.csv")]) == 0
    out, _ = capfd.readouterr()
    doc = json.loads(out)
    assert isinstance(doc, dict) and doc["run"] == "compare" and doc["models"] == ["base", "pcc"]
    paths = {e["path"]: e for e in doc["entities"]}
    assert paths["/compare/base/shape/free_load0N"]["timelines"]["row"] == [0, 11]
    assert doc["contact_planes_dy_mm"]["wall"] == pytest.approx(50.0)
    assert doc["export_csv"] == str(tmp_path / "e.csv") and (tmp_path / "e.csv").is_file()


@pytest.mark.parametrize("content", [b"", b"test,pressure_kpa\nfree,1\n", b"RRF2" + bytes(64)])
def test_inspect_rejects_a_non_recording(tmp_path: Path, capfd: pytest.CaptureFixture[str], content: bytes) -> None:
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(content)
    assert main(["inspect", str(bad)]) == 2
    out, err = capfd.readouterr()
    assert out == "" and len(err.strip().splitlines()) == 1 and "error" in err and "Traceback" not in err


def test_inspect_missing_file_and_directory(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    assert main(["inspect", str(tmp_path / "nope.rrd")]) == 2
    assert main(["inspect", str(tmp_path)]) == 2
    _, err = capfd.readouterr()
    assert len(err.strip().splitlines()) == 2 and "no such file" in err


def test_inspect_export_failure_leaves_no_file(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    path, _ = write_sample(tmp_path)
    target = tmp_path / "exists.csv"
    target.write_text("keep me\n")
    (tmp_path / "blocker").write_text("")
    assert main(["inspect", str(path), "--export", str(tmp_path / "blocker" / "x.csv")]) == 2
    assert target.read_text() == "keep me\n"
    _, err = capfd.readouterr()
    assert len(err.strip().splitlines()) == 1


def test_inspect_subprocess_exit_code(tmp_path: Path) -> None:
    bad = tmp_path / "bad.rrd"
    bad.write_text("not a recording\n")
    res = subprocess.run([sys.executable, "-m", "usba_ctrl.cli", "inspect", str(bad)], capture_output=True, text=True,
                         timeout=120, cwd=Path(__file__).resolve().parents[1], env=os.environ)
    assert res.returncode == 2 and res.stdout == ""
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr


# ---------------------------------------------------------------- the commands' recordings


def _equilibrium(p: float, contact_dy: float | None = None, force: float | None = None) -> Equilibrium:
    xy = arc(p)
    kappa = p * A_IN * E0 / EI
    return Equilibrium(
        condition=Condition(pressure=p, contact_dy=contact_dy), tip_x=xy[-1, 0], tip_y=xy[-1, 1],
        tip_angle=kappa * L0, length=L0, shape_type="arc", s_ref=np.linspace(0, L0, len(xy)), x=xy[:, 0], y=xy[:, 1],
        theta=np.linspace(0, kappa * L0, len(xy)), method="test", iterations=0, residual=0.0, converged=True,
        base_moment=0.0, base_force=(0.0, 0.0), unknowns=(), force=force,
        contact_angle=None if force is None else kappa * L0,
    )


def test_log_predictions_records_measurements_and_models(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from usba_ctrl.experiments.logs import ExperimentLog, LogRow, parse_log

    rows = [LogRow(i, i + 2, "free", p, tip_x=arc(p)[-1, 0] + 1e-3, tip_y=arc(p)[-1, 1], bend_angle=0.1 * i)
            for i, p in enumerate((2e3, 4e3, 6e3))]
    rows += [LogRow(3 + i, 5 + i, "contact", p, contact_dy=0.05, force=0.1 * (i + 1)) for i, p in enumerate((8e3, 10e3))]
    log = ExperimentLog("synthetic.csv", tuple(rows))
    preds = [SimpleNamespace(row=r, result=_equilibrium(r.pressure) if r.test == "free" else None) for r in rows]
    preds[4] = SimpleNamespace(row=rows[4], result=_equilibrium(10e3, 0.05, 0.25))
    path = rec.log_predictions(tmp_path / "p.rrd", "predict", log, {"proposed": preds})
    got = rec.read_recording(path)
    free = got.curve("proposed", "free load=0N")
    np.testing.assert_allclose(free.scalars["tip_error_mm"], [1.0, 1.0, 1.0], rtol=1e-9)
    contact = got.curve("proposed", "contact dy=50mm")
    np.testing.assert_allclose(contact.scalars["force_error_n"], [0.1, 0.05], rtol=1e-12)  # no contact counts as 0 N
    assert len(contact.shapes[0]) == 0 and len(contact.shapes[1]) == len(arc(10e3))
    assert got.planes == {"contact_dy50mm": pytest.approx(0.05, rel=1e-7)}
    assert got.sweeps["contact_dy50mm"]["test"] == "contact" and got.sweeps["contact_dy50mm"]["contact_dy_mm"] == 50.0
    np.testing.assert_array_equal(got.measurement("contact dy=50mm").scalars["force_n"], [0.1, 0.2])
    out = rec.export_csv(got, tmp_path / "p.csv")
    lines = out.read_text(encoding="utf-8").splitlines()
    for model in ("measured", "proposed"):  # one model's rows, less model,sweep,row, are a §5 log
        text = "\n".join([lines[0].split(",", 3)[3]] + [ln.split(",", 3)[3] for ln in lines[1:] if ln.startswith(model + ",")])
        assert len(parse_log(text + "\n", model).rows) == len(rows)


def test_log_equilibria_one_solve(tmp_path: Path) -> None:
    path = rec.log_equilibria(tmp_path / "s.rrd", "solve", {"elliptic": [_equilibrium(7e3)], "rod": [None, _equilibrium(8e3)]})
    got = rec.read_recording(path)
    np.testing.assert_array_equal(got.curve("elliptic", "steps").rows, [0])
    np.testing.assert_array_equal(got.curve("rod", "steps").rows, [1])  # the missing state is left out
    assert got.curve("rod", "steps").pressure_pa.tolist() == [8e3]
    assert got.properties["command"] == "solve" and got.sweeps["steps"]["test"] == "free"


class _FrozenClock:
    """A stand-in for the ``time`` module whose clock stands still (every call: the same instant)."""

    NS = 1_700_000_000_123_456_789

    @staticmethod
    def time_ns() -> int:
        return _FrozenClock.NS

    @staticmethod
    def time() -> float:
        return _FrozenClock.NS / 1e9

    @staticmethod
    def localtime(secs: float | None = None):
        import time

        return time.gmtime(_FrozenClock.NS // 10**9 if secs is None else secs)

    @staticmethod
    def strftime(fmt: str, t=None) -> str:
        import time

        return time.strftime(fmt, t if t is not None else _FrozenClock.localtime())


def test_default_recording_names_never_collide(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two runs in the same instant get two recordings: the second never overwrites the first."""
    import argparse

    from usba_ctrl.commands import common

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(common, "time", _FrozenClock)
    args = argparse.Namespace(record="")
    first = common.log_path(args, "solve")
    rec.write_recording(first, "solve", sweep_sets()[:1])
    kept = first.read_bytes()
    second = common.log_path(args, "solve")
    third = common.log_path(args, "solve")
    assert len({first, second, third}) == 3
    assert all(p.parent == Path("logs") and p.name.startswith("solve-") and p.suffix == ".rrd"
               for p in (first, second, third))
    rec.write_recording(second, "solve", sweep_sets()[1:2])
    assert first.read_bytes() == kept  # the first run's recording is untouched
    assert [c.model for c in rec.read_recording(first).curves] == ["base"]
    assert [c.model for c in rec.read_recording(second).curves] == ["pcc"]


def test_default_recording_name_is_held_until_written(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The reserved name exists (empty) until written; an unused reservation is removed at exit."""
    import argparse

    from usba_ctrl.commands import common
    from usba_ctrl.output import atomic

    monkeypatch.chdir(tmp_path)
    path = common.log_path(argparse.Namespace(record=""), "predict")
    assert path.is_file() and path.stat().st_size == 0
    atomic._remove_if_empty(path)  # what the exit hook does when the run wrote nothing
    assert not path.exists()


# ---------------------------------------------------------------- what the viewer shows (issue 26)


def _synthetic_log():
    from usba_ctrl.experiments.logs import ExperimentLog, LogRow

    rows = [LogRow(i, i + 2, "free", p, tip_x=arc(p)[-1, 0] + 1e-3, tip_y=arc(p)[-1, 1], bend_angle=0.1 * i)
            for i, p in enumerate((2e3, 4e3, 6e3))]
    rows += [LogRow(3 + i, 5 + i, "contact", p, contact_dy=0.05, force=0.1 * (i + 1)) for i, p in enumerate((8e3, 10e3))]
    return ExperimentLog("synthetic.csv", tuple(rows))


def _predictions(log, scale: float = 1.0):
    from types import SimpleNamespace

    out = [SimpleNamespace(row=r, result=_equilibrium(r.pressure * scale) if r.test == "free" else None) for r in log.rows]
    out[4] = SimpleNamespace(row=log.rows[4], result=_equilibrium(10e3, 0.05, 0.25))
    return out


def _inspect_json(path: Path, capfd: pytest.CaptureFixture[str]) -> dict:
    capfd.readouterr()
    assert main(["inspect", str(path), "--json"]) == 0
    return json.loads(capfd.readouterr().out)


def _views(doc: dict, cls: str) -> list[dict]:
    return [v for v in doc["blueprint"]["views"] if v["class"] == cls]


def test_inspect_json_reports_the_blueprint_of_a_sweep_run(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    log = _synthetic_log()
    summary = rec.RunSummary("discover", {"log": "synthetic.csv"}, {"verdict": "named", "params": {"w_n_per_m": 1.5}})
    path = rec.log_predictions(tmp_path / "d.rrd", "discover", log, {"base": _predictions(log), "augmented": _predictions(log, 1.1)},
                               summary=summary)
    doc = _inspect_json(path, capfd)
    plots = _views(doc, "TimeSeries")
    assert plots and all(v["whole_timeline"] for v in plots)  # x range and data range infinite at both ends
    assert all(v["x_range"] == {"start": "infinite", "end": "infinite"} for v in plots)
    names = [v["name"] for v in plots]
    assert names[:3] == ["tip_x_mm", "tip_y_mm", "tip_angle_deg"] and "pressure_kpa" not in names  # no series = timeline
    for name in ("tip_x_mm", "tip_y_mm", "tip_angle_deg", "force_n"):  # measured beside model, under one name
        contents = next(v["contents"] for v in plots if v["name"] == name)
        assert any("/measured/scalars/" in c for c in contents), name
        assert any("/base/scalars/" in c for c in contents) and any("/augmented/scalars/" in c for c in contents), name
        assert all(c.endswith("/" + name) for c in contents)
    assert "bend_angle_deg" not in str(doc["entities"])  # the measured angle goes by the model's name
    (text,) = _views(doc, "TextDocument")
    assert text["origin"] == "/discover/summary" and text["active"]
    assert "## usba-ctrl discover" in doc["summary"] and "| verdict | named |" in doc["summary"]
    assert "params.w_n_per_m" in doc["summary"] and "Colour key" in doc["summary"] and "synthetic.csv" in doc["summary"]
    (shapes,) = _views(doc, "2D")
    assert shapes["origin"] == ("/discover" if viewer_draws_y_up() else "/")
    assert shapes["time_ranges"]["pressure_pa"] == {"start": "infinite", "end": "cursor"}
    panel = doc["blueprint"]["time_panel"]
    assert panel["timeline"] == "pressure_pa" and panel["loop_mode"] == "Off"
    assert panel["fps"] == pytest.approx((10e3 - 2e3) / 10.0)  # 2 .. 10 kPa in about ten seconds
    layout = doc["blueprint"]["layout"]
    assert layout["container"] == "Horizontal" and [c.get("container") for c in layout["contents"]] == ["Vertical", "Tabs"]


def test_the_summary_has_a_colour_per_sweep_and_a_shade_per_model(tmp_path: Path) -> None:
    from rerun.chunk import RrdReader

    from usba_ctrl.output.recording.blueprint import PALETTE, set_styles, shaded

    log = _synthetic_log()
    path = rec.log_predictions(tmp_path / "c.rrd", "compare", log,
                               {"proposed": _predictions(log), "pcc": _predictions(log), "cbt": _predictions(log)})
    got = rec.read_recording(path)
    sweeps = [c.sweep for c in got.curves if c.model == "proposed"]
    styles = set_styles([(m, s) for s in sweeps for m in ("proposed", "pcc", "cbt", "measured")])
    for i, s in enumerate(sweeps):
        colour = PALETTE[i][1]
        assert styles[("measured", s)].colour == colour  # measured: the sweep's colour, markers
        assert styles[("proposed", s)].colour == shaded(colour, -0.35) and styles[("cbt", s)].colour == shaded(colour, 0.3)
        assert styles[("proposed", s)].line_width < styles[("cbt", s)].line_width
        assert PALETTE[i][0] in got.summary
    assert len({styles[("measured", s)].marker for s in sweeps}) == len(sweeps)
    # the colours are what the recording holds: a shape's static colour is its style's
    reader = RrdReader(path)
    want = styles[("pcc", sweeps[0])].colour
    for chunk in reader.stream(store=reader.recordings()[0]):
        batch = chunk.to_record_batch()
        if (batch.schema.metadata or {}).get(b"rerun:entity_path", b"").decode() == f"/compare/pcc/shape/{sweeps[0]}" \
                and "LineStrips2D:colors" in batch.schema.names:
            rgba = batch.column("LineStrips2D:colors").to_pylist()[0][0]
            assert [(rgba >> s) & 0xFF for s in (24, 16, 8)] == list(want)
            break
    else:
        raise AssertionError("no colour on the pcc shape")


def test_a_single_state_opens_on_its_summary_and_shows_its_points(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    path = rec.log_equilibria(tmp_path / "s.rrd", "solve", {"model": [_equilibrium(7e3, 0.05, 0.3)]},
                              summary=rec.RunSummary("solve", {"pressure_kpa": 7.0}, {"force_n": 0.3}))
    doc = _inspect_json(path, capfd)
    layout = doc["blueprint"]["layout"]
    assert layout["container"] == "Horizontal"
    spatial, tabs = layout["contents"]
    assert "view" in spatial and tabs["container"] == "Tabs"
    (text,) = _views(doc, "TextDocument")
    assert text["tab"] and text["active"] and tabs["active_tab"] == f"view/{text['id']}"  # opens on the summary
    assert doc["blueprint"]["time_panel"]["timeline"] == "row"
    assert all(v["whole_timeline"] for v in _views(doc, "TimeSeries"))
    ents = {e["path"]: e for e in doc["entities"]}
    assert "SeriesPoints" in ents["/solve/model/scalars/steps/tip_y_mm"]["archetypes"]  # one point, drawn as a point
    assert doc["contact_planes_dy_mm"] == {"dy50mm": pytest.approx(50.0)}
    assert "contact plane y = 50 mm" in str(_plane_labels(path))


def _plane_labels(path: Path) -> list:
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    out = []
    for chunk in reader.stream(store=reader.recordings()[0]):
        batch = chunk.to_record_batch()
        if "LineStrips2D:labels" in batch.schema.names and b"contact_plane" in (batch.schema.metadata or {}).get(
                b"rerun:entity_path", b""):
            out += batch.column("LineStrips2D:labels").to_pylist()
    return out


def test_planes_span_the_reach_of_their_sweep(tmp_path: Path) -> None:
    log = _synthetic_log()
    path = rec.log_predictions(tmp_path / "p.rrd", "predict", log, {"model": _predictions(log)})
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    for chunk in reader.stream(store=reader.recordings()[0]):
        batch = chunk.to_record_batch()
        if (batch.schema.metadata or {}).get(b"rerun:entity_path", b"") == b"/predict/contact_plane/contact_dy50mm" \
                and "LineStrips2D:strips" in batch.schema.names:
            (x0, _), (x1, _) = batch.column("LineStrips2D:strips").to_pylist()[0][0]
    tips = arc(10e3)[:, 0] * 1e3  # the contact sweep's one solved shape
    assert x0 == pytest.approx(tips.min(), abs=1e-3) and tips.max() < x1 < 1.2 * tips.max()


def test_the_legend_goes_where_the_data_are_not() -> None:
    from usba_ctrl.output.recording.blueprint import legend_corner, playback_fps

    x = np.linspace(0, 10, 50)
    rising = np.column_stack([x, x])  # bottom left to top right: the other two corners are free
    assert legend_corner([rising], (0, 10), ["a"]) in ("RightBottom", "LeftTop")
    falling = np.column_stack([x, -x])
    assert legend_corner([falling], (0, 10), ["a"]) in ("LeftBottom", "RightTop")
    full = [np.column_stack([x, np.full_like(x, y)]) for y in np.linspace(0, 1, 6)]  # lines everywhere
    assert legend_corner(full, (0, 10), ["a"] * 6) is None  # no corner free: no legend
    assert legend_corner([rising], (0, 10), ["a"] * 40) is None  # a legend taller than the plot
    assert playback_fps(0, 30000) == pytest.approx(3000.0) and playback_fps(0, 0) == 1.0


def test_drawings_and_series_are_checked(tmp_path: Path) -> None:
    base = sweep_sets()[0]
    with pytest.raises(ValueError, match="clashes"):
        rec.write_recording(tmp_path / "x.rrd", "r", [base], drawings=[rec.Drawing("base/x", "x", strips=[[np.zeros((2, 2))]])])
    with pytest.raises(ValueError, match="timeline"):
        rec.Series("resistance_n", "s", "a", "row", [0, 1], [1.0, 2.0])
    with pytest.raises(ValueError, match="one batch"):
        rec.Drawing("gripper/x", "x", strips=[[np.zeros((2, 2))], [np.zeros((2, 2))]])
    with pytest.raises(ValueError, match="at most one row"):
        rec.write_recording(tmp_path / "x.rrd", "r", [base], also_at={"pull_um": 0})
    assert not (tmp_path / "x.rrd").exists()


def _fake_grasp(pressure: float, r: float = 0.075):
    """A grasp with the public fields of ``contact.grasp.Grasp`` (no solve): a finger that curls
    around a sphere on the axis, one contact, and a pull test."""
    from types import SimpleNamespace

    from usba_ctrl.contact.grasp import Gripper, Sphere

    xy = arc(pressure)
    contact = SimpleNamespace(x=xy[20, 0], y=xy[20, 1], normal_force=0.1 * pressure / 1e3, tangential_force=0.0)
    finger = SimpleNamespace(x=xy[:, 0], y=xy[:, 1], tip_angle=pressure * A_IN * E0 / EI * L0, contacts=[contact])
    pull = [SimpleNamespace(delta=d, resistance=min(d * 200, 0.3 * pressure / 1e3), contacts=1, max_force=0.1)
            for d in np.linspace(0, 0.03, 31)]
    return SimpleNamespace(gripper=Gripper(), obj=Sphere(r), pressure=pressure, mu=0.0, weight=0.0, finger=finger,
                           holding_force=0.3 * pressure / 1e3, max_resistance=0.3 * pressure / 1e3,
                           max_contact_force=0.1 * pressure / 1e3, pull=tuple(pull))


def test_a_grasp_is_drawn_as_a_gripper(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    from usba_ctrl.commands.grasp_output import log_grasps

    path = log_grasps(tmp_path / "g.rrd", [_fake_grasp(12e3)])
    doc = _inspect_json(path, capfd)
    ents = {e["path"]: e for e in doc["entities"]}
    for p in ("/grasp/gripper/axis", "/grasp/gripper/base", "/grasp/gripper/mirrored/sphere_R75mm",
              "/grasp/object/sphere_R75mm", "/grasp/finger/shape/sphere_R75mm"):
        assert p in ents, p
    assert {"LineStrips2D", "Points2D"} <= set(ents["/grasp/object/sphere_R75mm"]["archetypes"])  # an outline, filled
    assert not any("/object/tip" in p for p in ents)  # the object is not a model with a "tip"
    assert doc["models"] == ["finger"]
    back = rec.read_recording(path).curve("finger", "sphere R75mm")
    np.testing.assert_allclose(back.shapes[0][0], [-0.1, 0.0], atol=1e-6)  # the clamp, 100 mm left of the axis
    (pull,) = [v for v in _views(doc, "TimeSeries")]
    assert pull["name"] == "resistance_n" and pull["whole_timeline"]
    assert ents[pull["contents"][0]]["timelines"] == {"pull_um": [0, 30000]}  # R(δ) on its own timeline
    assert doc["blueprint"]["time_panel"]["timeline"] == "pull_um"
    assert ents["/grasp/finger/shape/sphere_R75mm"]["timelines"]["pull_um"] == [0, 0]  # shown on that timeline too
    assert _views(doc, "TextDocument")[0]["active"]


def test_a_grasp_table_has_a_colour_per_size_and_forces_first(tmp_path: Path, capfd: pytest.CaptureFixture[str]) -> None:
    from usba_ctrl.commands.grasp_output import log_grasps
    from usba_ctrl.output.recording.blueprint import PALETTE

    grasps = [_fake_grasp(p, r) for r in (0.06, 0.075) for p in (6e3, 12e3)]
    path = log_grasps(tmp_path / "t.rrd", grasps)
    doc = _inspect_json(path, capfd)
    names = [v["name"] for v in _views(doc, "TimeSeries")]
    assert names[:2] == ["holding_force_n", "max_contact_force_n"] and names.index("tip_angle_deg") > names.index(
        "resistance_n")
    assert doc["blueprint"]["time_panel"]["timeline"] == "pressure_pa"
    assert all(v["whole_timeline"] for v in _views(doc, "TimeSeries"))
    summary = doc["summary"]
    assert f"sweep `sphere R60mm` | {PALETTE[0][0]}" in summary and f"sweep `sphere R75mm` | {PALETTE[1][0]}" in summary
    assert "`pull_um`" in summary  # the key says which timeline the pull test is on


@pytest.mark.parametrize("argv, text_mode", [
    (["solve", "--pressure-kpa", "8"], "wrote recording"),
    (["predict", str(Path(__file__).resolve().parents[1] / "usba_ctrl" / "data" / "sample_log.csv")], "wrote recording"),
])
def test_commands_say_where_they_wrote_the_recording(tmp_path: Path, capfd: pytest.CaptureFixture[str], argv: list[str],
                                                     text_mode: str) -> None:
    rrd = tmp_path / "run.rrd"
    assert main([*argv, "--log", str(rrd), "--json"]) == 0
    out = json.loads(capfd.readouterr().out)
    assert out["recording"] == str(rrd) and rrd.is_file()
    assert main([*argv, "--log", str(tmp_path / "again.rrd")]) == 0
    assert f"{text_mode} {tmp_path / 'again.rrd'}" in capfd.readouterr().out
    doc = _inspect_json(rrd, capfd)
    assert f"## usba-ctrl {argv[0]}" in doc["summary"] and "### Actuator" in doc["summary"]
    assert all(v["whole_timeline"] for v in _views(doc, "TimeSeries"))
    assert all(isinstance(v, (str, int, bool)) or round(v, 7) == v for v in doc["properties"].values())  # rounded


@pytest.mark.slow
@pytest.mark.parametrize("argv", [
    ["inverse", "--target-y-mm", "200"],
    ["identify", "{sample}"],
    ["discover", "{sample}", "--no-report"],
    ["compare", "{sample}"],
    ["grasp", "--pressure-kpa", "12", "--nodes", "30"],
    ["grasp", "--table", "{tmp}/t.csv", "--radii-mm", "60,75", "--table-step-kpa", "6", "--p-max-kpa", "12", "--nodes", "30"],
])
def test_every_command_says_where_and_its_views_span_the_timeline(tmp_path: Path, capfd: pytest.CaptureFixture[str],
                                                                   argv: list[str]) -> None:
    sample = str(Path(__file__).resolve().parents[1] / "usba_ctrl" / "data" / "sample_log.csv")
    argv = [a.replace("{sample}", sample).replace("{tmp}", str(tmp_path)) for a in argv]
    rrd = tmp_path / "run.rrd"
    assert main([*argv, "--log", str(rrd), "--json"]) == 0
    assert json.loads(capfd.readouterr().out)["recording"] == str(rrd)
    assert main([*argv, "--log", str(tmp_path / "text.rrd")]) == 0
    assert str(tmp_path / "text.rrd") in capfd.readouterr().out
    doc = _inspect_json(rrd, capfd)
    plots = _views(doc, "TimeSeries")
    assert plots and all(v["whole_timeline"] for v in plots)
    assert len(_views(doc, "TextDocument")) == 1 and doc["summary"].startswith(f"## usba-ctrl {argv[0]}")
    if "{sample}" in " ".join(argv) or argv[0] in ("identify", "discover", "compare"):
        contents = next(v["contents"] for v in plots if v["name"] == "tip_x_mm")
        assert any("/measured/" in c for c in contents) and any("/measured/" not in c for c in contents)


@pytest.mark.slow
@pytest.mark.skipif(os.environ.get("USBA_CTRL_BROWSER") != "1",
                    reason="the browser check is opt-in: USBA_CTRL_BROWSER=1 (needs Chromium and Playwright)")
def test_recordings_in_a_browser(tmp_path: Path) -> None:
    """examples/view_recordings.py: every command's recording in rerun's web viewer, headless
    Chromium; no view is empty."""
    script = Path(__file__).resolve().parents[1] / "examples" / "view_recordings.py"
    res = subprocess.run([sys.executable, str(script), "--out", str(tmp_path)], capture_output=True, text=True,
                         timeout=3600, env=os.environ)
    doc = json.loads(res.stdout)
    assert res.returncode == 0 and doc["failures"] == [], doc["failures"]
    assert set(doc["results"]) >= {"solve", "discover", "grasp"}
    for name, r in doc["results"].items():
        assert Path(r["layout"]).stat().st_size > 10_000 and r["views"], name
