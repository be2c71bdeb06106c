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
    assert [{k: e[k] for k in ("effect", "params", "kind")} for e in out["effects"]] == \
        [{"effect": "pressure_threshold", "params": out["params"], "kind": "physics"}]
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
    "buoyant": (36, {"self_weight": -1.0}),  # it floats up onto the 40 mm plane: in contact from 0 kPa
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


@functools.cache
def _hidden(case: str):
    seed, effects = HIDDEN[case]
    truth = _truth(seed, effects)
    log = make_log(truth, plan=PLAN, seed=seed + 1000).experiment_log()
    return truth, log, discover(START, log)


@functools.cache
def _up_down():
    """Free sweeps up and then down in pressure; on the way down the EI is 0.8 times the way up's."""
    truth = random_actuator(38)
    syn = make_log(truth, plan=up_down_plan(PLAN, 0.8), seed=1038)
    return truth, syn, discover(START, syn.experiment_log())


@functools.cache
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


# ---------------------------------------------------------------- issue 24: noise from the data, structure, the bounded gauge

from usba_ctrl.experiments.identify import _measured, _measured_jacobian  # noqa: E402
from usba_ctrl.experiments.misfit import misfit_blocks, structure_tests  # noqa: E402
from usba_ctrl.experiments.noise import Sigmas  # noqa: E402
from usba_ctrl.experiments.noise_estimate import estimate_noise  # noqa: E402
from usba_ctrl.experiments.synthetic import Noise, SyntheticLog  # noqa: E402


class _Residuals:
    """The attributes the noise estimate and the structure tests read from a fit."""

    def __init__(self, res, dof):
        self.residuals = tuple(res)
        self.chi2 = float(sum(r.normalized**2 for r in res))
        self.dof = dof


def _sweep_residuals(sigma_true: float, misfit_mm: float, n: int = 60, seed: int = 0):
    """One sweep 0..n-1 kPa: white noise of ``sigma_true`` plus a smooth misfit (a parabola of
    ``misfit_mm`` at the top), scored under the declared 1 mm."""
    rng = np.random.default_rng(seed)
    p = np.arange(n, dtype=float)
    smooth = misfit_mm * 1e-3 * (p / p[-1]) ** 2
    e = rng.normal(0, sigma_true, n) + smooth
    log = _tiny_log([(k, 0.0) for k in p])
    res = [Residual(r.index, "s", "tip_y", float(ei), 0.0, 1e-3, r.pressure) for r, ei in zip(log.rows, e)]
    return log, _Residuals(res, n - 2)


@pytest.mark.parametrize("sigma_mm", [0.5, 1.0, 3.0])
def test_noise_from_second_differences_is_not_absorbed_by_a_smooth_misfit(sigma_mm):
    # a 40 mm smooth misfit would make the residuals' own scatter ~12 mm; the differences do not see it
    ratios, covered, checks = [], 0, []
    for seed in range(20):
        log, res = _sweep_residuals(sigma_mm * 1e-3, 40.0, seed=seed)
        (pos,) = estimate_noise(res, log, Sigmas()).classes
        assert not pos.too_small
        ratios.append((pos.estimate / (sigma_mm * 1e-3)) ** 2)
        covered += pos.ci95[0] < sigma_mm * 1e-3 < pos.ci95[1]
        checks.append(pos.check)
        assert np.std([r.residual for r in res.residuals]) > 3 * sigma_mm * 1e-3  # what a σ from the size would absorb
    assert 0.8 < np.mean(ratios) < 1.25
    assert covered >= 16
    expected = "consistent" if sigma_mm == 1.0 else "declared too large" if sigma_mm < 1 else "declared too small"
    assert checks.count(expected) >= 16, checks


def test_noise_too_small_to_estimate_keeps_the_declared():
    log, res = _sweep_residuals(3e-3, 0.0, n=4)
    est = estimate_noise(res, log, Sigmas())
    assert est.too_small and est.classes[0].too_small
    assert est.sigmas(Sigmas()) == Sigmas()


def test_structure_tests_find_runs_but_not_white_noise():
    log, white = _sweep_residuals(1e-3, 0.0, seed=3)
    st = structure_tests(white, log)
    assert not st["beyond_noise"] and st["tests"] == 2
    # a slow wave of 1.5 σ inside the noise: its size passes a χ² test, its runs do not pass
    rng = np.random.default_rng(4)
    p = np.arange(60.0)
    e = 1.5e-3 * np.sin(p / 6) + rng.normal(0, 0.5e-3, 60)
    res = _Residuals([Residual(r.index, "s", "tip_y", float(x), 0.0, 1e-3, r.pressure) for r, x in zip(log.rows, e)], 58)
    st = structure_tests(res, log)
    assert st["beyond_noise"] and st["worst"]["test"] in ("runs", "lag1_correlation")
    # far too little scatter for the stated noise
    quiet = _Residuals([Residual(r.index, "s", "tip_y", float(x), 0.0, 1e-3, r.pressure)
                        for r, x in zip(log.rows, rng.normal(0, 0.3e-3, 60))], 58)
    assert structure_tests(quiet, log)["noise_too_large"]


def test_bounded_gauge_flags_what_no_admissible_pressure_explains():
    rng = np.random.default_rng(5)
    z = list(rng.normal(0, 1, 40))
    log = _tiny_log([(k, 10.0) for k in range(40)])
    res = _res(log, z)
    # 3.7 effective σ (a steep row) is no outlier by size, but no pressure within the bound reaches it
    z2 = list(z)
    z2[11] = 3.7
    res2 = _res(log, z2)
    assert find_outliers(res2, log) == ()
    out = find_outliers(res2, log, {(log.rows[11].index, "tip_y"): 13.0})
    assert [o.line for o in out] == [13]
    # a run of one sign in one sweep is a misfit block, not outliers
    far = {(log.rows[i].index, "tip_y"): 20.0 for i in range(20, 26)}
    z3 = list(z)
    for i in range(20, 26):
        z3[i] = 8.0
    assert find_outliers(_res(log, z3), log, far) == ()
    (block,) = misfit_blocks(_res(log, z3), log, far)
    assert block["rows"] == 6 and block["lines"] == list(range(22, 28))
    assert find_outliers(res, log, {}) == ()


def test_measurement_chain_jacobian_matches_finite_differences():
    y = np.array([0.2, 0.1, 0.7, 0.41, 0.3])
    jac = np.zeros((5, 6))
    jac[:, -1] = [1.0, 2.0, 3.0, 4.0, 5.0]  # ∂/∂P
    names = ["cam_dx", "cam_dy", "cam_scale", "gauge_dp", "force_df"]
    cal = {"cam_dx": 0.003, "cam_dy": -0.002, "cam_scale": 1.03, "gauge_dp": 0.0, "force_df": 0.05}
    y2, J = _measured_jacobian(y, jac, cal, names)
    assert np.allclose(y2, _measured(y, cal))
    for n in names[:3] + names[4:]:
        k = names.index(n)
        h = 1e-7
        up = _measured(y, {**cal, n: cal[n] + h})
        assert np.allclose(J[:, k], (up - y2) / h, atol=1e-6), n
    assert np.allclose(J[:, names.index("gauge_dp")], cal["cam_scale"] ** np.array([1, 1, 0, 1, 0]) * jac[:, -1])


def _noisy_case(seed: int, factor: float, plan=PLAN):
    truth = random_actuator(seed)
    noise = Noise(1e-3 * factor, 1e-3 * factor, math.radians(0.5) * factor, 0.01 * factor, 250.0)
    return truth, make_log(truth, plan=plan, noise=noise, seed=seed + 2000)


@pytest.mark.slow  # 40 discoveries on no-effect logs (1x: test_no_effect_false_positive_rate_over_ten_seeds)
@pytest.mark.parametrize("factor", [0.5, 3.0])
def test_no_effect_is_none_whatever_the_noise(factor):
    verdicts = [discover(START, _noisy_case(seed, factor)[1].experiment_log()).verdict for seed in range(300, 320)]
    assert verdicts.count("none") >= 19, verdicts


@pytest.mark.slow  # a discovery on a synthetic log
def test_camera_offset_is_named_as_a_measurement_and_nothing_physical():
    truth, syn = _noisy_case(61, 1.5)
    rows = [dict(r) for r in syn.rows]
    for r in rows:
        if r.get("tip_x_mm") is not None:
            r["tip_x_mm"] += 5.0
    d = discover(START, SyntheticLog(tuple(rows), syn.truth, truth).experiment_log())
    assert d.physics == () and d.measurement == ("camera_offset",), discovery_reason(d)
    j = discovery_json(d)
    (e,) = j["effects"]
    assert e["kind"] == "measurement" and j["calibration"]["camera_offset"] == e["params"]
    lo, hi = e["ci95"]["dx_mm"]
    assert lo < 5.0 < hi
    lo, hi = e["ci95"]["dy_mm"]
    assert lo < 0.0 < hi
    assert j["base"]["converged"] in (True, False) and "noise" in j


@pytest.mark.slow  # a discovery on a synthetic log
def test_gauge_offset_is_never_a_physical_effect_alone():
    truth, syn = _noisy_case(62, 1.0)
    rows = [dict(r, pressure_kpa=r["pressure_kpa"] + 0.5) for r in syn.rows]  # the gauge reads 0.5 kPa high
    d = discover(START, SyntheticLog(tuple(rows), syn.truth, truth).experiment_log())
    twins = [set(t["effects"]) for t in d.indistinguishable]
    assert d.verdict == "named", discovery_reason(d)
    assert d.effects == ("gauge_offset",) or (len(d.effects) == 1 and {"gauge_offset", "pressure_threshold"} in twins), \
        discovery_reason(d)
    assert "cannot be told apart" in discovery_reason(d) or d.physics == ()


def _steepest(syn, n: int) -> list[int]:
    """The ``n`` rows of different weight sweeps where the true tip moves fastest with pressure."""
    tr = syn.truth["rows"]
    slopes = []
    for i in range(1, len(tr) - 1):
        if tr[i]["sweep"].startswith("free_") and tr[i - 1]["sweep"] == tr[i]["sweep"] == tr[i + 1]["sweep"]:
            dp = tr[i + 1]["pressure_kpa_logged"] - tr[i - 1]["pressure_kpa_logged"]
            slopes.append((abs(tr[i + 1]["tip_y_mm"] - tr[i - 1]["tip_y_mm"]) / dp, i))
    out: list[int] = []
    for _, i in sorted(slopes, reverse=True):
        if all(tr[i]["sweep"] != tr[j]["sweep"] for j in out):
            out.append(i)
    return out[:n]


@pytest.mark.slow  # a discovery on a synthetic log
def test_gross_errors_where_sweeps_are_steepest_are_flagged():
    truth, syn = _noisy_case(63, 1.0)
    rows = [dict(r) for r in syn.rows]
    a, b = _steepest(syn, 2)
    rows[a]["tip_y_mm"] += 25.0
    rows[b]["tip_y_mm"] -= 28.0
    f = [i for i, r in enumerate(rows) if r.get("force_n") is not None][4]
    rows[f]["force_n"] += 0.25
    d = discover(START, SyntheticLog(tuple(rows), syn.truth, truth).experiment_log())
    assert sorted(o.line for o in d.outliers) == sorted(i + 2 for i in (a, b, f)), discovery_reason(d)
    assert d.verdict == "none", discovery_reason(d)


@pytest.mark.slow  # a discovery on a synthetic log at 1 kPa steps
def test_a_block_of_twelve_rows_is_a_misfit():
    truth, syn = _noisy_case(64, 1.0, plan=paper_plan(step_kpa=1.0, contacts_mm=(40.0,)))
    rows = [dict(r) for r in syn.rows]
    sweep = [i for i, t in enumerate(syn.truth["rows"]) if t["sweep"] == "free_100g"]
    for i in sweep[2:14]:
        rows[i]["tip_y_mm"] += 40.0
    d = discover(START, SyntheticLog(tuple(rows), syn.truth, truth).experiment_log())
    assert d.verdict != "none", discovery_reason(d)
    assert not {o.line for o in d.outliers} & {i + 2 for i in sweep[2:14]}
    blocks = d.misfit["blocks"]
    assert blocks and set(blocks[0]["lines"]) <= {i + 2 for i in sweep[2:14]} and blocks[0]["rows"] >= 10


def test_the_command_knows_every_effect_of_the_registries():
    from usba_ctrl.commands import discover as command
    from usba_ctrl.model import effects

    assert command.ALL_NAMES == effects.ALL_NAMES
    assert all(effects.get_any(n).kind == "measurement" for n in command.MEASUREMENT_NAMES)


def _study():
    import runpy
    from pathlib import Path

    return runpy.run_path(str(Path(__file__).resolve().parent.parent / "examples" / "discovery_calibration.py"))


@pytest.mark.slow  # three discoveries: the calibration study's quick mode
@pytest.mark.parametrize("held_out", [False, True])
def test_calibration_study_quick_mode_reports_its_rates(capsys, held_out):
    import sys

    study = _study()
    argv = sys.argv
    try:
        sys.argv = ["discovery_calibration.py"]
        assert study["main"](["--quick", "--json", "--seed", "3", *(["--held-out"] if held_out else [])]) == 0
    finally:
        sys.argv = argv
    out = json.loads(capsys.readouterr().out)
    assert out["logs"] == 3 and len(out["results"]) == 3
    for key in ("none_rate_no_effect", "exact_rate_detectable", "physical_named_for_measurement_rate",
                "false_unexplained_rate"):
        assert key in out
    assert sum(c["logs"] for c in out["classes"].values()) == 3
    assert all(r["right"] in (True, False) and r["verdict"] in ("none", "named", "unexplained") for r in out["results"])


@pytest.mark.slow  # two sweeps by the reference solver
def test_held_out_logs_come_from_the_reference_solver_and_agree_with_the_package():
    """The study's held-out logs are drawn by tests/reference.py, not by the package: without noise
    the two independent solvers give the same rows (to 1e-6 mm, deg, N), and a log made with the
    reference's sweep says so in its states."""
    act = DEFAULT_ACTUATOR.with_effect("self_weight", {"w": 1.0})
    plan = paper_plan(step_kpa=4.0, weights_n=(0.4905,), contacts_mm=(40.0,))
    quiet = Noise(0.0, 0.0, 0.0, 0.0, 0.0)
    ours = make_log(act, plan, quiet, seed=1)
    held = make_log(act, plan, quiet, seed=1, solver=_study()["reference_sweep"])
    assert {t["shape_type"] for t in held.truth["rows"]} == {"reference"}
    assert len(ours.rows) == len(held.rows) > 10
    for a, b in zip(ours.rows, held.rows):
        for c in ("tip_x_mm", "tip_y_mm", "length_mm", "bend_angle_deg", "force_n", "contact_angle_deg"):
            assert (a.get(c) is None) == (b.get(c) is None)
            if a.get(c) is not None:
                assert a[c] == pytest.approx(b[c], abs=1e-6)


@pytest.mark.slow  # a discovery on a synthetic log
def test_the_augmented_file_with_its_calibration_is_read_back_by_every_command(tmp_path, capsys):
    truth, syn = _noisy_case(63, 1.0, plan=paper_plan(step_kpa=2.0, weights_n=(0.981,), contacts_mm=(40.0,)))
    rows = [dict(r) for r in syn.rows]
    for r in rows:
        if r.get("tip_x_mm") is not None:
            r["tip_x_mm"] += 5.0
    path = tmp_path / "log.csv"
    path.write_text(SyntheticLog(tuple(rows), syn.truth, truth).csv_text())
    assert main(["discover", str(path), "--json", "--report", str(tmp_path / "rep"),
                 "--candidates", "camera_offset,self_weight"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [e["effect"] for e in out["effects"]] == ["camera_offset"], out["verdict"]
    aug = tmp_path / "rep" / "actuator_augmented.toml"
    text = aug.read_text()
    assert "[calibration]" in text and "[effects]" not in text
    act = load_actuator(aug)
    assert act.calibration["camera_offset"]["cam_dx"] == pytest.approx(out["calibration"]["camera_offset"]["dx_mm"] * 1e-3)
    assert main(["solve", "--pressure-kpa", "8", "--actuator", str(aug), "--json"]) == 0
    assert main(["predict", str(path), "--actuator", str(aug), "--json"]) == 0
    assert main(["identify", str(path), "--actuator", str(aug), "--json"]) == 0
    capsys.readouterr()


@pytest.mark.slow  # discoveries on a synthetic log, the fit patched
def test_gross_errors_that_keep_an_effects_weights_from_settling_are_judged_under_that_effect(monkeypatch):
    """Where the effect's fit cannot settle while gross errors are in the log (made so here), the
    rows are judged under that provisional model, not under the base one: the errors are flagged,
    and without them the effect is named."""
    truth = random_actuator(32, "self_weight", 1.0)
    syn = with_outliers(make_log(truth, plan=PLAN, seed=1032), 2, seed=3, size_mm=60.0)
    log = syn.experiment_log()
    lines = sorted(o["line"] for o in syn.truth["outliers"])
    fits: dict = {}

    def fake(act, work, free_effects=(), **kw):
        key = (free_effects, len(work.rows), tuple(r.has_tip for r in work.rows))
        if key not in fits:
            fits[key] = real_fit(act, work, free_effects, **kw)
        r = fits[key]
        # the self_weight fit settles only once the gross errors are out of the fit
        polluted = any(r_.line in lines and r_.has_tip for r_ in work.rows)
        return replace(r, settled=False) if free_effects == ("self_weight",) and polluted else r

    monkeypatch.setattr(discover_module, "fit", fake)
    d = discover(START, log, candidates=("self_weight",))
    assert d.effects == ("self_weight",) and d.verdict == "named", discovery_reason(d)
    assert sorted(o.line for o in d.outliers) == lines
