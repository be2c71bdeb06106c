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
from usba_ctrl.experiments.discover_report import discovery_reason
from usba_ctrl.experiments.predict import predict_log, tip_error
from usba_ctrl.experiments.synthetic import make_log, paper_plan, random_actuator
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR, load_actuator
from usba_ctrl.model.effects import ALL_NAMES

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
    assert d.effect == effect, discovery_reason(d)
    true_error = tip_error(predict_log(truth, log))
    assert d.tip_after.value < d.tip_before.value
    assert d.tip_after.value <= 1.25 * true_error + 0.5e-3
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
    assert d.effect == "none", discovery_reason(d)
    assert d.tip_after.value == d.tip_before.value
    assert d.augmented.effects == {}


@pytest.mark.slow  # discovery on a synthetic log
def test_strong_self_weight_with_snap_through():
    truth = replace(START, ei=0.07).with_effect("self_weight", {"w": 3.0})
    syn = make_log(truth, plan=paper_plan(step_kpa=1.0, contacts_mm=(40.0,), weight_max_kpa=16.0), seed=5)
    assert any(r["snapped"] for r in syn.truth["rows"]), "a weight sweep should snap through"
    d = discover(START, syn.experiment_log())
    assert d.effect == "self_weight", discovery_reason(d)
    assert d.chosen.fit.effect_params["w"] == pytest.approx(3.0, rel=0.05)
    assert d.tip_after.value < 0.25 * d.tip_before.value


@pytest.mark.slow  # discovery on a synthetic log
def test_discover_cli_json_report_and_actuator(tmp_path, capsys):
    truth, log = _case(21, "pressure_threshold", 1.0)
    path = tmp_path / "log.csv"
    path.write_text(make_log(truth, plan=PLAN, seed=1021).csv_text())
    rc = main(["discover", str(path), "--json", "--report", str(tmp_path / "rep"), "--log", str(tmp_path / "d.rrd")])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("effect", "params", "ei_nm2", "ea_n", "error_before_mm", "error_after_mm", "candidates", "verdict",
                "effects", "steps", "outliers", "misfit", "error_after_rows", "error_after_left_out"):
        assert key in out
    assert out["effect"] == "pressure_threshold"
    assert out["verdict"] == "named" and out["outliers"] == []
    assert out["effects"] == [{"effect": "pressure_threshold", "params": out["params"]}]
    assert set(out["params"]) == {"p0_kpa"}
    assert set(out["candidates"]) == set(ALL_NAMES)
    assert out["steps"][0]["action"] == "add" and out["steps"][0]["effect"] == "pressure_threshold"
    assert (tmp_path / "rep" / "step_1_residuals.png").stat().st_size > 1000
    assert "![residuals before and after step 1](step_1_residuals.png)" in (tmp_path / "rep" / "discover.md").read_text()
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
from usba_ctrl.experiments.discover_report import discovery_json, discovery_report  # noqa: E402
from usba_ctrl.experiments.identify import fit as real_fit  # noqa: E402
from usba_ctrl.experiments.predict import tip_distances  # noqa: E402

_FITS: dict = {}


@pytest.fixture(scope="module")
def weight_case():
    """A log with a clear hidden self-weight; only that candidate is tried (base + one refit)."""
    return _case(11 + len("self_weight") + 10, "self_weight", 1.0)


def _fit_patched(monkeypatch, change, raising: dict[tuple[str, ...], Exception] | None = None):
    """``discover``'s ``fit`` made to return the real fit (computed once) passed through ``change``,
    or to raise for the effects in ``raising``."""
    def fake(act, log, free_effects=(), **kw):
        if free_effects in (raising or {}):
            raise raising[free_effects]
        if free_effects not in _FITS:
            _FITS[free_effects] = real_fit(act, log, free_effects, **kw)
        return change(free_effects, _FITS[free_effects])
    monkeypatch.setattr(discover_module, "fit", fake)


@pytest.mark.slow
def test_converged_self_weight_is_named(weight_case, monkeypatch):
    truth, log = weight_case
    _fit_patched(monkeypatch, lambda name, r: r)
    d = discover(START, log, candidates=("self_weight",))
    assert d.effect == "self_weight", discovery_reason(d)
    assert d.chosen.converged and "self_weight" in d.augmented.effects
    assert discovery_json(d)["candidates"]["self_weight"]["converged"] is True


@pytest.mark.slow
@pytest.mark.parametrize("how", ["optimiser", "reweighting"])
def test_an_unconverged_fit_is_never_named(weight_case, monkeypatch, how):
    truth, log = weight_case
    spoil = {"optimiser": dict(success=False, message="The maximum number of function evaluations is exceeded."),
             "reweighting": dict(settled=False)}[how]
    _fit_patched(monkeypatch, lambda name, r: replace(r, **spoil) if name == ("self_weight",) else r)
    d = discover(START, log, candidates=("self_weight",))
    assert d.effect == "none", discovery_reason(d)
    assert d.chosen is None and d.augmented.effects == {}
    assert d.tip_after.value == d.tip_before.value
    assert "did not converge" in discovery_reason(d) and "cannot be named" in discovery_reason(d)
    j = discovery_json(d)
    assert j["effect"] == "none" and j["params"] == {}
    assert j["candidates"]["self_weight"]["converged"] is False
    assert j["candidates"]["self_weight"]["significant"] is True  # the evidence alone would have named it
    assert "not converged" in discovery_report(d, log)


@pytest.mark.slow
def test_a_candidate_whose_fit_raises_is_reported(weight_case, monkeypatch):
    truth, log = weight_case

    _fit_patched(monkeypatch, lambda name, r: r, {("base_compliance",): RuntimeError("injected | failure")})
    # the first-order screen would not refit base_compliance on this log: make both worth a refit
    monkeypatch.setattr(discover_module, "linearised_gains", lambda act, log, effects, cands, values, **kw:
                        {c: 1e6 for c in cands})
    d = discover(START, log, candidates=("self_weight", "base_compliance"))
    assert d.effect == "self_weight", discovery_reason(d)
    assert d.steps[0].failed == {"base_compliance": "injected | failure"}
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


# ---------------------------------------------------------------- issue 15: several effects, outliers, unexplained

import functools  # noqa: E402

from usba_ctrl.experiments.discover import without_rows  # noqa: E402
from usba_ctrl.experiments.identify import Residual  # noqa: E402
from usba_ctrl.experiments.logs import parse_log  # noqa: E402
from usba_ctrl.experiments.misfit import find_outliers, misfit_summary  # noqa: E402
from usba_ctrl.experiments.synthetic import effect_values, up_down_plan, with_outliers  # noqa: E402

# hidden effects at their typical size (docs/effects.md), or a buoyant actuator (w < 0); seeds are arbitrary
HIDDEN = {
    "stiffness_taper": (31, {"stiffness_taper": 1.0}),
    "tip_weight": (32, {"tip_weight": 1.0}),
    "buoyant": (36, {"self_weight": -1.0}),  # free sweeps only: it floats above a contact plane at rest
    "self_weight+base_compliance": (33, {"self_weight": 1.0, "base_compliance": 1.0}),
    "pressure_threshold+stiffness_taper": (34, {"pressure_threshold": 1.0, "stiffness_taper": 1.0}),
    "tip_weight+pressure_stiffening": (35, {"tip_weight": 1.0, "pressure_stiffening": 1.0}),
}


def _truth(seed: int, effects: dict[str, float]):
    act = random_actuator(seed)
    for name, strength in effects.items():
        values = effect_values(name, abs(strength))
        act = act.with_effect(name, {k: v if strength > 0 else -v for k, v in values.items()})
    return act


@functools.lru_cache(maxsize=None)
def _hidden(case: str):
    seed, effects = HIDDEN[case]
    truth = _truth(seed, effects)
    plan = PLAN if case != "buoyant" else paper_plan(step_kpa=2.0, contacts_mm=())
    log = make_log(truth, plan=plan, seed=seed + 1000).experiment_log()
    return truth, log, discover(START, log)


@functools.lru_cache(maxsize=None)
def _up_down():
    """Free sweeps up and then down in pressure; on the way down the EI is 0.8 times the way up's."""
    truth = random_actuator(38)
    syn = make_log(truth, plan=up_down_plan(PLAN, 0.8), seed=1038)
    return truth, syn, discover(START, syn.experiment_log())


@functools.lru_cache(maxsize=None)
def _outlier_case():
    truth = random_actuator(37)
    syn = with_outliers(make_log(truth, plan=PLAN, seed=1037), 3, seed=1, size_mm=60.0)
    return truth, syn, discover(START, syn.experiment_log())


@pytest.mark.slow  # discovery on synthetic logs
@pytest.mark.parametrize("case", list(HIDDEN))
def test_exactly_the_hidden_effects_are_named(case):
    truth, log, d = _hidden(case)
    assert d.verdict == "named", discovery_reason(d)
    assert set(d.effects) == set(truth.effects), discovery_reason(d)
    assert d.effect == d.effects[0]
    assert d.augmented.effects.keys() == truth.effects.keys()
    true_error = tip_error(predict_log(truth, log))
    assert d.tip_after.value <= 1.25 * true_error + 0.5e-3
    assert d.tip_after.value < d.tip_before.value
    j = discovery_json(d)
    assert [e["effect"] for e in j["effects"]] == list(d.effects)
    added = [s for s in j["steps"] if s["action"] == "add" and s["effect"]]
    removed = [s["effect"] for s in j["steps"] if s["action"] == "remove"]
    assert [s["effect"] for s in added if s["effect"] not in removed] == list(d.effects)
    assert all(s["evidence"]["delta_bic"] >= 10 and s["evidence"]["lrt_p"] < 1e-3 for s in added)
    # each named effect stays clearly significant given the others (the backward check)
    assert {c.effect for c in d.named} == set(d.effects)
    assert all(c.delta_bic >= 10 and c.lrt_p < 1e-3 and c.fit is d.final for c in d.named)
    assert j["error_after_rows"] == sum(1 for r in log.rows if r.test == "free" and r.has_tip)
    if case == "buoyant":
        assert j["effects"][0]["params"]["w_n_per_m"] < 0


@pytest.mark.slow  # discovery on a synthetic log
def test_gross_outliers_are_flagged_and_never_an_effect():
    truth, syn, d = _outlier_case()
    assert d.effects == () and d.verdict == "none", discovery_reason(d)
    lines = sorted(o["line"] for o in syn.truth["outliers"])
    assert sorted(o.line for o in d.outliers) == lines
    assert all(o.columns == ("tip_y_mm",) for o in d.outliers)
    j = discovery_json(d)
    assert [o["line"] for o in j["outliers"]] == lines and all(o["columns"] == ["tip_y_mm"] for o in j["outliers"])
    # the error after leaves them out and says over how many rows it is
    log = syn.experiment_log()
    clean = without_rows(log, [o.row for o in d.outliers])
    assert j["error_after_rows"] == sum(1 for r in clean.rows if r.test == "free" and r.has_tip)
    assert d.tip_after.value <= 1.25 * tip_error(predict_log(truth, clean)) + 0.5e-3
    assert all(f"line {n}" in discovery_reason(d) for n in lines)
    assert "## Outliers (left out)" in discovery_report(d, log)


@pytest.mark.slow  # discovery on a synthetic log
def test_up_and_down_with_a_softer_way_down_is_unexplained_on_the_downward_rows():
    truth, syn, d = _up_down()
    assert d.verdict == "unexplained", discovery_reason(d)
    assert not d.explains
    m = d.misfit
    # fitted to the way up (the loading path the model describes), the way down is where it misfits
    ref = m["way_up_reference"]
    assert ref["misfit_on"] == "falling", m["where"]
    assert ref["rising"]["p_value"] > 1e-3 and ref["falling"]["p_value"] < 1e-3
    assert ref["falling"]["rows"] == sum(1 for r in syn.truth["rows"] if r["sweep"].endswith("_down"))
    assert "the misfit sits on the rows of falling pressure" in m["where"]
    # the structure is named: rows at the same pressure and load disagree
    assert m["disagreeing_repeats"]
    down_lines = {i + 2 for i, r in enumerate(syn.truth["rows"]) if r["sweep"].endswith("_down")}
    assert all(rep["lines"][1] in down_lines for rep in m["disagreeing_repeats"])
    j = discovery_json(d)
    assert j["verdict"] == "unexplained" and j["explains_log"] is False


@pytest.mark.slow  # discovery on a synthetic log, through the CLI
def test_unexplained_cli_writes_the_marked_actuator_and_exits_0(tmp_path, capsys, monkeypatch):
    truth, syn, d = _up_down()
    monkeypatch.setattr(discover_module, "discover", lambda *a, **k: d)
    path = tmp_path / "log.csv"
    path.write_text(syn.csv_text())
    assert main(["discover", str(path), "--json", "--report", str(tmp_path / "rep")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["verdict"] == "unexplained"
    text = (tmp_path / "rep" / "actuator_augmented.toml").read_text()
    assert "does NOT explain the log" in text
    assert load_actuator(tmp_path / "rep" / "actuator_augmented.toml").effects.keys() == set(d.effects)
    assert "does **not** explain" in (tmp_path / "rep" / "discover.md").read_text()


@pytest.mark.slow  # ten discoveries on no-effect logs
def test_no_effect_false_positive_rate_over_ten_seeds():
    named = []
    for seed in range(101, 111):
        truth = random_actuator(seed)
        log = make_log(truth, plan=PLAN, seed=seed + 1000).experiment_log()
        d = discover(START, log)
        named.append(d.verdict != "none")
    assert sum(named) <= 1, named


# ---------------------------------------------------------------- quick: the outlier criterion and the misfit's structure

_HEADER = "test,pressure_kpa,load_n,load_dir_deg,gravity_dir_deg,tip_x_mm,tip_y_mm,length_mm,bend_angle_deg,contact_dy_mm,force_n,contact_angle_deg\n"


def _tiny_log(rows: list[tuple[float, float]]):
    return parse_log(_HEADER + "".join(f"free,{p},0,-90,,100,{y},,,,,\n" for p, y in rows), "<tiny>")


def _res(log, z: list[float], sigma: float = 1e-3):
    return tuple(Residual(r.index, "s", "tip_y", r.tip_y, r.tip_y - zi * sigma, sigma, r.pressure)
                 for r, zi in zip(log.rows, z))


def test_outlier_criterion_median_and_mad():
    rng = np.random.default_rng(0)
    z = list(rng.normal(0, 1, 40))
    log = _tiny_log([(k, 10.0) for k in range(40)])
    assert find_outliers(_res(log, z), log) == ()
    z_bad = list(z)
    z_bad[7], z_bad[20] = 9.0, -12.0
    out = find_outliers(_res(log, z_bad), log)
    assert [o.line for o in out] == [9, 22] and out[0].columns == ("tip_y_mm",)
    # a broad misfit (MAD-σ of 4) lifts the threshold to 20: 12 σ is then no outlier
    wide = [4 * v for v in z]
    wide[20] = -12.0
    assert find_outliers(_res(log, wide), log) == ()
    # more rows beyond the threshold than max(3, 10 %) is a misfit, not outliers
    many = list(z)
    for i in (1, 5, 9, 13, 17):
        many[i] = 30.0
    assert find_outliers(_res(log, many), log) == ()


def test_misfit_names_falling_rows_and_disagreeing_repeats():
    # up 0, 4, 8 kPa, down 4, 0: the downward rows measured 10 mm above the upward ones
    log = _tiny_log([(0, -400), (4, -300), (8, -200), (4, -290), (0, -390)])
    z = [0.1, -0.2, 0.3, 10.0, 10.0]
    res = _res(log, z)

    class _Fit:  # the few attributes misfit_summary reads
        residuals = res
        chi2 = float(np.sum(np.square(z)))
        dof = 3
        from scipy import stats as _st
        p_value = float(_st.chi2.sf(chi2, dof))

    m = misfit_summary(_Fit(), log)
    assert m["beyond_noise"]
    assert m["pressure_change"]["falling"]["rows"] == 2 and m["pressure_change"]["rising"]["rows"] == 3
    assert m["pressure_change"]["falling"]["share_of_chi2"] > 0.99
    reps = m["disagreeing_repeats"]
    assert {tuple(r["lines"]) for r in reps} == {(2, 6), (3, 5)}
    assert all(r["difference"] == pytest.approx(10.0) and r["unit"] == "mm" for r in reps)
    assert "falling pressure" in m["where"] and "same pressure and load disagree" in m["where"]


def test_synthetic_up_down_and_outliers_are_what_they_say():
    """The generator's new logs, checked against single solves (no noise)."""
    from usba_ctrl.experiments.synthetic import NO_NOISE, SweepPlan
    from usba_ctrl.solvers.solve import solve

    truth = random_actuator(3)
    plan = up_down_plan((SweepPlan("w", "free", (0.0, 4.0, 8.0), load_n=0.3, gravity_dir_deg=-90.0),), 0.8)
    syn = make_log(truth, plan=plan, noise=NO_NOISE)
    assert [r["pressure_kpa"] for r in syn.rows] == [0.0, 4.0, 8.0, 4.0, 0.0]
    assert len(syn.experiment_log().sweeps()) == 1  # the way down continues the sweep
    for row, ei in zip(syn.rows, [1, 1, 1, 0.8, 0.8]):
        eq = solve(row["pressure_kpa"] * 1e3, 0.3, -math.pi / 2, gravity_dir=-math.pi / 2,
                   actuator=replace(truth, ei=truth.ei * ei))
        assert row["tip_y_mm"] == pytest.approx(eq.tip_y * 1e3, abs=1e-6)
    bad = with_outliers(syn, 2, seed=4, size_mm=25.0)
    moved = [i for i, (a, b) in enumerate(zip(syn.rows, bad.rows)) if a != b]
    assert [o["row"] for o in bad.truth["outliers"]] == moved and len(moved) == 2
    assert all(abs(bad.rows[i]["tip_y_mm"] - syn.rows[i]["tip_y_mm"]) == pytest.approx(25.0) for i in moved)
    log = bad.experiment_log()
    assert [log.rows[i].line for i in moved] == [o["line"] for o in bad.truth["outliers"]]


# ---------------------------------------------------------------- candidates in parallel processes


@pytest.mark.slow
def test_parallel_candidates_give_the_sequential_discovery():
    """``jobs=2`` fits a step's candidates in two processes; the discovery is the same, to the bit."""
    truth = DEFAULT_ACTUATOR.with_effect("pressure_threshold", {"p0": 1.5e3})
    log = make_log(truth, seed=21, plan=paper_plan(step_kpa=2.0)).experiment_log()
    one = discover(DEFAULT_ACTUATOR, log, jobs=1)
    two = discover(DEFAULT_ACTUATOR, log, jobs=2)
    assert one.effects == two.effects and one.verdict == two.verdict
    assert one.final.values == two.final.values
    assert [(s.action, s.effect) for s in one.steps] == [(s.action, s.effect) for s in two.steps]


def test_jobs_must_be_at_least_one(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["discover", "no-such.csv", "--jobs", "0"])
    assert exc.value.code == 2 and "--jobs" in capsys.readouterr().err
    with pytest.raises(Exception, match="jobs"):
        discover(DEFAULT_ACTUATOR, make_log(DEFAULT_ACTUATOR, seed=1, plan=paper_plan(step_kpa=4.0)).experiment_log(), jobs=0)
