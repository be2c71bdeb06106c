"""Synthetic logs: the paper's plan and noise, a known truth, reproducibility, the files written."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from usba_ctrl.experiments.logs import parse_log, read_log
from usba_ctrl.experiments.synthetic import (
    NO_NOISE,
    PAPER_NOISE,
    PAPER_PLAN,
    Noise,
    SweepPlan,
    effect_values,
    make_log,
    paper_plan,
    random_actuator,
)
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR, load_actuator
from usba_ctrl.model.effects import REGISTRY

TRUTH = random_actuator(11)
SMALL = paper_plan(step_kpa=3.0, weights_n=(0.981,), contacts_mm=(40.0,))


@pytest.fixture(scope="module")
def paper_log():
    return make_log(TRUTH, PAPER_PLAN, PAPER_NOISE, seed=5)


def test_paper_plan_layout():
    names = [s.name for s in PAPER_PLAN]
    assert names == ["identification", "free_50g", "free_100g", "contact_40mm", "contact_80mm"]
    ident, w50, w100, c40, c80 = PAPER_PLAN
    assert ident.pressures_kpa == tuple(float(p) for p in range(1, 15))
    assert (ident.load_n, ident.gravity_dir_deg) == (0.0, None)
    assert ident.columns == ("tip_x_mm", "tip_y_mm", "length_mm", "bend_angle_deg")
    assert w50.pressures_kpa == tuple(float(p) for p in range(0, 15)) and w50.load_n == 0.4905
    assert (w100.load_n, w100.load_dir_deg, w100.gravity_dir_deg) == (0.981, -90.0, -90.0)
    assert w100.columns == ("tip_x_mm", "tip_y_mm")
    assert c40.pressures_kpa == tuple(float(p) for p in range(0, 17))
    assert (c40.contact_dy_mm, c80.contact_dy_mm, c40.gravity_dir_deg) == (40.0, 80.0, -90.0)
    assert c40.columns == ("force_n", "contact_angle_deg")


def test_plan_validation():
    with pytest.raises(ValueError, match="contact_dy_mm"):
        SweepPlan("x", "contact", (1.0,))
    with pytest.raises(ValueError, match="unknown measured column"):
        SweepPlan("x", "free", (1.0,), measured=("tip_z_mm",))
    with pytest.raises(ValueError):
        Noise(position=-1.0)


def test_log_reads_back_with_the_plan(paper_log):
    log = paper_log.experiment_log("synthetic")
    assert log.rows == parse_log(paper_log.csv_text(), "synthetic").rows
    assert len(log) == paper_log.truth["rows_written"] == len(paper_log.truth["rows"])
    sweeps = log.sweeps()
    assert [s.label.split()[0] for s in sweeps] == ["free", "free", "free", "contact", "contact"]
    assert [len(s.rows) for s in sweeps[:3]] == [14, 15, 15]
    ident = log.identification_rows()
    assert len(ident) == 14
    assert all(r.length is not None and r.bend_angle is not None and r.has_tip for r in ident)
    for r in log.rows:
        if r.test == "free" and r.load > 0:
            assert r.has_tip and r.length is None and r.bend_angle is None
        if r.test == "contact":
            assert r.force is not None and r.contact_angle is not None and not r.has_tip
    # the log shows the gauge's round readings
    assert {r.pressure for r in log.rows} <= {1e3 * p for p in range(0, 17)}


def test_contact_rows_only_where_the_tip_touches(paper_log):
    t = paper_log.truth
    contact = [r for r in t["rows"] if r["sweep"].startswith("contact")]
    assert contact and all(r["force_n"] > 0 for r in contact)
    assert len(contact) + len(t["skipped"]) == 34
    assert all("does not reach" in s["reason"] for s in t["skipped"])
    for name in ("contact_40mm", "contact_80mm"):  # the skipped rows are the low (true) pressures
        skipped = [s["pressure_kpa_true"] for s in t["skipped"] if s["sweep"] == name]
        touching = [r["pressure_kpa_true"] for r in contact if r["sweep"] == name]
        assert skipped and touching and max(skipped) < min(touching)


def test_noise_statistics(paper_log):
    t = paper_log.truth
    log = parse_log(paper_log.csv_text(), "synthetic")
    logged = np.array([r["pressure_kpa_logged"] for r in t["rows"]])
    true = np.array([r["pressure_kpa_true"] for r in t["rows"]])
    err = true - logged
    assert np.all(true >= 0) and np.all(np.abs(err) <= 0.25)
    assert np.std(err[logged >= 0.25]) == pytest.approx(0.25 / math.sqrt(3), rel=0.3)
    pos = [r.tip_x * 1e3 - m["tip_x_mm"] for r, m in zip(log.rows, t["rows"]) if r.tip_x is not None]
    pos += [r.tip_y * 1e3 - m["tip_y_mm"] for r, m in zip(log.rows, t["rows"]) if r.tip_y is not None]
    force = [r.force - m["force_n"] for r, m in zip(log.rows, t["rows"]) if r.force is not None]
    angle = [math.degrees(r.contact_angle) - m["contact_angle_deg"] for r, m in zip(log.rows, t["rows"])
             if r.contact_angle is not None]
    # sample standard deviations of ~88, ~30 and ~30 normal draws: within ±35 %
    assert np.std(pos) == pytest.approx(1.0, rel=0.35)
    assert np.std(force) == pytest.approx(0.01, rel=0.35)
    assert np.std(angle) == pytest.approx(0.5, rel=0.35)


def test_noise_free_log_is_the_model():
    s = make_log(TRUTH, SMALL, NO_NOISE, seed=0)
    log = parse_log(s.csv_text(), "exact")
    for r, m in zip(log.rows, s.truth["rows"]):
        assert m["pressure_kpa_true"] == m["pressure_kpa_logged"] == r.pressure / 1e3
        if r.tip_x is not None:
            assert r.tip_x * 1e3 == pytest.approx(m["tip_x_mm"], abs=1e-9)
        if r.force is not None:
            assert r.force == pytest.approx(m["force_n"], abs=1e-12)


def test_seeded_and_reproducible():
    a = make_log(TRUTH, SMALL, seed=3)
    b = make_log(TRUTH, SMALL, seed=3)
    c = make_log(TRUTH, SMALL, seed=4)
    assert a.rows == b.rows and a.truth == b.truth
    assert a.rows != c.rows


def test_hidden_effect_changes_only_what_it_should():
    base = make_log(TRUTH, SMALL, seed=2)
    heavy = make_log(TRUTH.with_effect("self_weight", effect_values("self_weight")), SMALL, seed=2)
    ident = [r for r in base.rows if r["gravity_dir_deg"] is None]
    assert ident == [r for r in heavy.rows if r["gravity_dir_deg"] is None]  # horizontal plane: no effect
    assert heavy.truth["effect"] == "self_weight" and heavy.truth["params"] == {"w_n_per_m": effect_values("self_weight")["w"]}
    b = [r for r in base.truth["rows"] if r["sweep"] == "free_100g"]
    h = [r for r in heavy.truth["rows"] if r["sweep"] == "free_100g"]
    assert max(abs(x["tip_y_mm"] - y["tip_y_mm"]) for x, y in zip(b, h)) > 20


def test_write_files(tmp_path):
    s = make_log(TRUTH.with_effect("base_compliance", effect_values("base_compliance", 0.5)), SMALL, seed=1)
    csv = s.write(tmp_path / "case")
    log = read_log(csv)
    assert len(log) == len(s.rows)
    truth = json.loads((tmp_path / "case" / "truth.json").read_text())
    assert truth["ei_nm2"] == TRUTH.ei and truth["ea_n"] == TRUTH.ea
    assert truth["effect"] == "base_compliance" and truth["params"] == {"k_nm_per_rad": 6.0}
    text = (tmp_path / "case" / "actuator.toml").read_text()
    assert "ei_nm2" not in text and "ea_n" not in text and "effects" not in text
    geometry = load_actuator(tmp_path / "case" / "actuator.toml")
    assert (geometry.l0, geometry.e0, geometry.a_in) == (TRUTH.l0, TRUTH.e0, TRUTH.a_in)
    assert geometry.effects == {}


def test_random_actuator_and_strengths():
    for seed in range(20):
        a = random_actuator(seed)
        assert 0.06 <= a.ei <= 0.11 and 220 <= a.ea <= 420 and a.effects == {}
        assert (a.l0, a.e0, a.a_in) == (DEFAULT_ACTUATOR.l0, DEFAULT_ACTUATOR.e0, DEFAULT_ACTUATOR.a_in)
    assert random_actuator(1).ei != random_actuator(2).ei
    for name, eff in REGISTRY.items():
        (p,) = eff.params
        assert effect_values(name, 1.0) == {p.symbol: p.typical}
        half = effect_values(name, 0.5)[p.symbol]
        if math.isinf(p.neutral):
            assert half == pytest.approx(2 * p.typical)  # half the compliance
        else:
            assert half - p.neutral == pytest.approx(0.5 * (p.typical - p.neutral))
        a = random_actuator(3, effect=name)
        assert set(a.effects) == {name}
        assert a.effects[name][p.symbol] in (pytest.approx(p.typical), pytest.approx(half))
