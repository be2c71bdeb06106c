"""The discrepancy workflow on synthetic logs with a known truth (issue: discrepancy workflow).

Logs come from the project's own rod model with one hidden effect (or none), random stiffness,
paper-like noise and the ±0.25 kPa gauge error. A reduced plan (2 kPa steps) keeps the suite fast;
``examples``-level runs on the full paper plan are reported in the issue note.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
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


@pytest.mark.slow  # discovery on synthetic logs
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


@pytest.mark.slow  # discovery on synthetic logs
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_no_effect_names_none(seed):
    truth, log = _case(seed, None, None)
    d = discover(START, log)
    assert d.effect == "none", d.reason
    assert d.error_after == d.error_before
    assert d.augmented.effects == {}


@pytest.mark.slow  # discovery on a synthetic log
def test_strong_self_weight_with_snap_through():
    truth = replace(START, ei=0.07).with_effect("self_weight", {"w": 3.0})
    syn = make_log(truth, plan=paper_plan(step_kpa=1.0, contacts_mm=(40.0,), weight_max_kpa=16.0), seed=5)
    assert any(r["snapped"] for r in syn.truth["rows"]), "a weight sweep should snap through"
    d = discover(START, syn.experiment_log())
    assert d.effect == "self_weight", d.reason
    assert d.chosen.fit.effect_params["w"] == pytest.approx(3.0, rel=0.05)
    assert d.error_after < 0.25 * d.error_before


@pytest.mark.slow  # discovery on a synthetic log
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


# ---------------------------------------------------------------- convergence and failed candidates

import usba_ctrl.experiments.discover as discover_module  # noqa: E402
from usba_ctrl.experiments.discover import discovery_json, discovery_report  # noqa: E402
from usba_ctrl.experiments.identify import fit as real_fit  # noqa: E402
from usba_ctrl.experiments.predict import tip_distances  # noqa: E402

_FITS: dict = {}


@pytest.fixture(scope="module")
def weight_case():
    """A log with a clear hidden self-weight; only that candidate is tried (base + one refit)."""
    return _case(11 + len("self_weight") + 10, "self_weight", 1.0)


def _fit_patched(monkeypatch, change, raising: dict[str, Exception] | None = None):
    """``discover``'s ``fit`` made to return the real fit (computed once) passed through ``change``,
    or to raise for the effects in ``raising``."""
    def fake(act, log, free_effect=None, **kw):
        if free_effect in (raising or {}):
            raise raising[free_effect]
        if free_effect not in _FITS:
            _FITS[free_effect] = real_fit(act, log, free_effect, **kw)
        return change(free_effect, _FITS[free_effect])
    monkeypatch.setattr(discover_module, "fit", fake)


@pytest.mark.slow
def test_converged_self_weight_is_named(weight_case, monkeypatch):
    truth, log = weight_case
    _fit_patched(monkeypatch, lambda name, r: r)
    d = discover(START, log, candidates=("self_weight",))
    assert d.effect == "self_weight", d.reason
    assert d.chosen.converged and "self_weight" in d.augmented.effects
    assert discovery_json(d)["candidates"]["self_weight"]["converged"] is True


@pytest.mark.slow
@pytest.mark.parametrize("how", ["optimiser", "reweighting"])
def test_an_unconverged_fit_is_never_named(weight_case, monkeypatch, how):
    truth, log = weight_case
    spoil = {"optimiser": dict(success=False, message="The maximum number of function evaluations is exceeded."),
             "reweighting": dict(settled=False)}[how]
    _fit_patched(monkeypatch, lambda name, r: replace(r, **spoil) if name == "self_weight" else r)
    d = discover(START, log, candidates=("self_weight",))
    assert d.effect == "none", d.reason
    assert d.chosen is None and d.augmented.effects == {}
    assert d.error_after == d.error_before
    assert "did not converge" in d.reason and "cannot be named" in d.reason
    j = discovery_json(d)
    assert j["effect"] == "none" and j["params"] == {}
    assert j["candidates"]["self_weight"]["converged"] is False
    assert j["candidates"]["self_weight"]["significant"] is True  # the evidence alone would have named it
    assert "not converged" in discovery_report(d, log)


@pytest.mark.slow
def test_a_candidate_whose_fit_raises_is_reported(weight_case, monkeypatch):
    truth, log = weight_case

    _fit_patched(monkeypatch, lambda name, r: r, {"base_compliance": RuntimeError("injected | failure")})
    d = discover(START, log, candidates=("self_weight", "base_compliance"))
    assert d.effect == "self_weight", d.reason
    assert d.failed == {"base_compliance": "injected | failure"}
    j = discovery_json(d)
    assert j["candidates"]["base_compliance"] == {"error": "injected | failure", "converged": False,
                                                  "significant": False}
    assert "base_compliance: its fit failed (injected | failure)" in j["reason"]
    report = discovery_report(d, log)
    assert "| base_compliance |" in report and "failed: injected / failure" in report


@pytest.mark.slow
def test_discovery_errors_carry_their_rows(weight_case, monkeypatch):
    truth, log = weight_case
    _fit_patched(monkeypatch, lambda name, r: r)
    d = discover(START, log, candidates=("self_weight",))
    j = discovery_json(d)
    n_tip = sum(1 for r in log.rows if r.test == "free" and r.tip_x is not None and r.tip_y is not None)
    n_force = sum(1 for r in log.rows if r.test == "contact" and r.force is not None)
    for key, n in (("error_before", n_tip), ("error_after", n_tip), ("force_error_before", n_force),
                   ("force_error_after", n_force)):
        assert j[f"{key}_rows"] + j[f"{key}_left_out"] == n, key
    dist = tip_distances(d.predictions_before)
    assert j["error_before_rows"] == int(np.isfinite(dist).sum())
    assert j["error_before_mm"] == pytest.approx(1e3 * float(np.mean(dist[np.isfinite(dist)])), rel=1e-12)
    c = j["candidates"]["self_weight"]
    assert c["error_rows"] + c["error_left_out"] == n_tip
