"""The discrepancy workflow on synthetic logs with a known truth (issue: discrepancy workflow).

Logs come from the project's own rod model with one hidden effect (or none), random stiffness,
paper-like noise and the ±0.25 kPa gauge error. A reduced plan (2 kPa steps) keeps the suite fast;
``examples``-level runs on the full paper plan are reported in the issue note.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import pytest

from usba_ctrl.cli import main
from usba_ctrl.experiments.discover import discover
from usba_ctrl.experiments.predict import predict_log, tip_error
from usba_ctrl.experiments.synthetic import make_log, paper_plan, random_actuator
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR, load_actuator

PLAN = paper_plan(step_kpa=2.0)
START = DEFAULT_ACTUATOR.without_effects()


def _case(seed: int, effect: str | None, strength: float | None):
    truth = random_actuator(seed, effect, strength)
    log = make_log(truth, plan=PLAN, seed=seed + 1000).experiment_log()
    return truth, log


@pytest.mark.parametrize("strength", [1.0, 0.5])
@pytest.mark.parametrize("effect", ["self_weight", "base_compliance", "pressure_stiffening", "pressure_threshold"])
def test_hidden_effect_is_named_and_closes_the_gap(effect, strength):
    truth, log = _case(11 + len(effect) + int(strength * 10), effect, strength)
    d = discover(START, log)
    assert d.effect == effect, d.reason
    true_error = tip_error(predict_log(truth, log))
    assert d.error_after < d.error_before
    assert d.error_after <= 1.25 * true_error + 0.5e-3
    # the named effect's parameter is recovered to within a few of its standard errors
    for sym, value in d.chosen.fit.effect_params.items():
        truth_value = truth.effects[effect][sym]
        if math.isfinite(truth_value):
            assert abs(value - truth_value) < 5 * d.chosen.fit.stderr[sym] + 0.05 * abs(truth_value)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_no_effect_names_none(seed):
    truth, log = _case(seed, None, None)
    d = discover(START, log)
    assert d.effect == "none", d.reason
    assert d.error_after == d.error_before
    assert d.augmented.effects == {}


def test_strong_self_weight_with_snap_through():
    truth = replace(START, ei=0.07).with_effect("self_weight", {"w": 3.0})
    syn = make_log(truth, plan=paper_plan(step_kpa=1.0, contacts_mm=(40.0,), weight_max_kpa=16.0), seed=5)
    assert any(r["snapped"] for r in syn.truth["rows"]), "a weight sweep should snap through"
    d = discover(START, syn.experiment_log())
    assert d.effect == "self_weight", d.reason
    assert d.chosen.fit.effect_params["w"] == pytest.approx(3.0, rel=0.05)
    assert d.error_after < 0.25 * d.error_before


def test_discover_cli_json_report_and_actuator(tmp_path, capsys):
    truth, log = _case(21, "pressure_threshold", 1.0)
    path = tmp_path / "log.csv"
    path.write_text(make_log(truth, plan=PLAN, seed=1021).csv_text())
    rc = main(["discover", str(path), "--json", "--report", str(tmp_path / "rep"), "--log", str(tmp_path / "d.rrd")])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("effect", "params", "ei_nm2", "ea_n", "error_before_mm", "error_after_mm", "candidates"):
        assert key in out
    assert out["effect"] == "pressure_threshold"
    assert set(out["params"]) == {"p0_kpa"}
    assert set(out["candidates"]) == {"self_weight", "base_compliance", "pressure_stiffening", "pressure_threshold"}
    aug = load_actuator(tmp_path / "rep" / "actuator_augmented.toml")
    assert "pressure_threshold" in aug.effects
    assert (tmp_path / "rep" / "discover.md").read_text().startswith("# Discrepancy report")
    assert (tmp_path / "rep" / "residuals.png").stat().st_size > 1000
    assert (tmp_path / "d.rrd").stat().st_size > 1000


def test_discover_cli_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("not,a,log\n")
    assert main(["discover", str(bad)]) == 2
    assert main(["discover", str(bad), "--candidates", "gravity"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all("error" in line for line in err)
