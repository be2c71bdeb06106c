"""Identification: the paper's straight lines, the full least-squares fit, its intervals, the CLI.

Synthetic logs come from the project's own simulator (:mod:`usba_ctrl.experiments.synthetic`) with the paper's
noise including the ±0.25 kPa gauge error, at several stiffness values and seeds.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from usba_ctrl import cli
from usba_ctrl.experiments.identify import FitResult, fit
from usba_ctrl.experiments.identify_report import fit_report, paper_report
from usba_ctrl.experiments.logs import ExperimentLog, parse_log, read_log
from usba_ctrl.experiments.noise import KINDS, Sigmas, gauge_moments
from usba_ctrl.experiments.paper_method import identify_paper
from usba_ctrl.experiments.synthetic import (
    NO_NOISE,
    PAPER_PLAN,
    effect_values,
    make_log,
    paper_plan,
    random_actuator,
)
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR, Actuator, load_actuator

SAMPLE_DIR = Path(__file__).resolve().parents[1] / "usba_ctrl" / "data"
GEOMETRY = DEFAULT_ACTUATOR  # the synthetic truths share the paper's geometry
# a reduced plan for the many-seed checks: identification, 100 g and the 40 mm plane, 2 kPa steps
REDUCED = paper_plan(step_kpa=2.0, weights_n=(0.981,), contacts_mm=(40.0,))

# acceptance for unseen logs (issue): EI within 2 %, EA within 4 %, truth within 1.5 half-widths of
# the 95 % interval, half-widths under 5 %
EI_TOL, EA_TOL, HALF_WIDTHS, MAX_HALF_WIDTH = 0.02, 0.04, 1.5, 0.05


def _log(truth: Actuator, plan=PAPER_PLAN, seed: int = 0, noise=None) -> ExperimentLog:
    s = make_log(truth, plan, seed=seed) if noise is None else make_log(truth, plan, noise, seed=seed)
    return parse_log(s.csv_text(), f"synthetic-{seed}")


def _check_interval(r: FitResult, name: str, true: float, rel_tol: float) -> None:
    v = r.values[name]
    lo, hi = r.ci95[name]
    half = 0.5 * (hi - lo)
    assert lo < v < hi
    assert abs(v / true - 1) < rel_tol, (name, v, true)
    assert abs(v - true) < HALF_WIDTHS * half, (name, v, true, half)
    assert half / true < MAX_HALF_WIDTH


# ---------------------------------------------------------------- the gauge


def test_gauge_moments_against_sampling():
    h = 250.0
    rng = np.random.default_rng(1)
    u = rng.uniform(-h, h, 400_000)
    for p in (0.0, 100.0, 250.0, 1000.0):
        mean, var = gauge_moments(p, h)
        true = np.maximum(p + u, 0.0)
        assert mean == pytest.approx(true.mean(), abs=1.0)
        assert var == pytest.approx(true.var(), rel=0.01)
    assert gauge_moments(5e3, h) == (5e3, h * h / 3)
    assert gauge_moments(0.0, h) == pytest.approx((h / 4, 5 * h * h / 48))
    assert gauge_moments(3e3, 0.0) == (3e3, 0.0)


def test_sigmas_validated():
    with pytest.raises(ValueError, match="position"):
        Sigmas(position=0.0)
    with pytest.raises(ValueError, match="gauge"):
        Sigmas(gauge=-1.0)


# ---------------------------------------------------------------- the paper's method


@pytest.mark.parametrize("ei,ea", [(0.0806, 308.6), (0.062, 410.0), (0.108, 225.0)])
def test_paper_method_exact_on_noise_free_arcs(ei, ea):
    """The identification sweep is an exact arc: the straight lines give EI and EA to 1e-6."""
    truth = Actuator(ei=ei, ea=ea)
    log = _log(truth, PAPER_PLAN[:1], noise=NO_NOISE)
    r = identify_paper(GEOMETRY, log)
    assert r.ei == pytest.approx(ei, rel=1e-6)
    assert r.ea == pytest.approx(ea, rel=1e-6)
    assert r.endpoint_error < 1e-9
    assert len(r.rows) == 14


def test_paper_method_on_the_sample():
    """The sample's hidden self-weight acts only where gravity is in plane: the paper's sweep is clean."""
    act = load_actuator(SAMPLE_DIR / "sample_actuator.toml")
    log = read_log(SAMPLE_DIR / "sample_log.csv")
    r = identify_paper(act, log)
    truth = json.loads((SAMPLE_DIR / "sample_truth.json").read_text())
    assert r.ei_ci95[0] < truth["EI"] < r.ei_ci95[1]
    assert r.ea_ci95[0] < truth["EA"] < r.ea_ci95[1]
    assert r.ei == pytest.approx(0.0807541, rel=1e-5)
    assert r.ea == pytest.approx(304.999, rel=1e-5)
    assert 1e-3 < r.endpoint_error < 8e-3  # the paper reports 8.1 mm on its bench
    text = paper_report(r, log)
    assert "EI:" in text and "Endpoint error" in text


# ---------------------------------------------------------------- the full fit


@pytest.mark.slow  # long identification fits
@pytest.mark.parametrize("seed,ei,ea", [(1, 0.060, 220.0), (2, 0.110, 420.0), (3, 0.072, 395.0), (4, 0.097, 245.0)])
def test_full_fit_recovers_stiffness(seed, ei, ea):
    """Paper-like logs (all five sweeps), stiffness at the corners of the range; no hidden effect."""
    truth = Actuator(ei=ei, ea=ea)
    r = fit(GEOMETRY, _log(truth, seed=seed))
    assert r.success
    _check_interval(r, "ei", ei, EI_TOL)
    _check_interval(r, "ea", ea, EA_TOL)
    assert r.inflation == 1.0
    assert 0.7 < r.reduced_chi2 < 1.35


@pytest.mark.slow  # a coverage study over many synthetic logs
def test_interval_coverage_over_seeds():
    """Coverage of the 95 % intervals over 30 seeds on a reduced log (random EI, EA per seed).

    Observed when this test was written: EI 30/30 and EA 29/30 here; over 60 seeds 98 % and 97 %,
    with the spread of (estimate − truth)/stderr 1.00 and 0.96. A true 95 % interval covers fewer
    than 25 of 30 with probability 0.3 %; intervals that are too wide show in that spread.
    """
    n = 30
    z = {"ei": [], "ea": []}
    for seed in range(n):
        truth = random_actuator(1000 + seed)
        r = fit(GEOMETRY, _log(truth, REDUCED, seed=seed))
        for name, true in (("ei", truth.ei), ("ea", truth.ea)):
            lo, hi = r.ci95[name]
            z[name].append((r.values[name] - true) / (0.5 * (hi - lo) / stats.norm.ppf(0.975)))
    for name, values in z.items():
        values = np.array(values)
        covered = int(np.sum(np.abs(values) < stats.norm.ppf(0.975)))
        assert covered >= 25, (name, covered)
        assert 0.7 < values.std() < 1.35, (name, values.std())
        assert abs(values.mean()) < 3 / math.sqrt(n), (name, values.mean())


@pytest.fixture(scope="module")
def sample_fit_self_weight():
    act = load_actuator(SAMPLE_DIR / "sample_actuator.toml")
    log = read_log(SAMPLE_DIR / "sample_log.csv")
    return log, fit(act, log, ("self_weight",))


def test_fit_with_a_free_effect_on_the_sample(sample_fit_self_weight):
    """Discovery's call: the sample's hidden self-weight (w = 1.5 N/m) and stiffness come back."""
    log, r = sample_fit_self_weight
    truth = json.loads((SAMPLE_DIR / "sample_truth.json").read_text())
    assert r.names == ("ei", "ea", "w") and r.free_effect == "self_weight"
    _check_interval(r, "ei", truth["EI"], EI_TOL)
    _check_interval(r, "ea", truth["EA"], EA_TOL)
    _check_interval(r, "w", truth["effect_params"]["w"], 0.05)
    assert r.effect_params == {"w": r.values["w"]}
    assert r.actuator.effects == {"self_weight": {"w": r.values["w"]}}
    assert 0.7 < r.reduced_chi2 < 1.3 and r.inflation == 1.0


def test_fit_result_structure(sample_fit_self_weight):
    log, r = sample_fit_self_weight
    n_cells = sum(getattr(row, k) is not None for row in log.rows for k in KINDS)
    assert r.n_data == n_cells == len(r.residuals) and r.dof == n_cells - 3
    assert {res.kind for res in r.residuals} == set(KINDS)
    assert r.chi2 == pytest.approx(r.reduced_chi2 * r.dof)
    assert set(r.correlations()) == {("ei", "ea"), ("ei", "w"), ("ea", "w")}
    assert np.allclose(np.diag(r.correlation), 1.0)
    assert r.covariance.shape == (3, 3) and np.all(np.linalg.eigvalsh(r.covariance) > 0)
    assert math.sqrt(r.covariance[0, 0]) == pytest.approx(r.stderr["ei"])
    assert [p.row.index for p in r.predictions] == [row.index for row in log.rows]
    assert r.actuator.ei == r.ei and r.actuator.ea == r.ea
    assert all(res.sigma >= r.sigmas.of(res.kind) for res in r.residuals)  # the gauge only adds variance
    text = fit_report(r, log)
    for part in ("[[Variables]]", "EI:", "w_n_per_m:", "[[Correlations]]", "chi-square", "tip error"):
        assert part in text


def test_log_scaled_effect_parameter():
    """A stiffness-like effect parameter (k_base, fitted in log) comes back within its interval."""
    truth = Actuator(ei=0.09, ea=280.0).with_effect("base_compliance", effect_values("base_compliance"))
    r = fit(GEOMETRY, _log(truth, REDUCED, seed=7), ("base_compliance",))
    assert r.names == ("ei", "ea", "k_base")
    lo, hi = r.ci95["k_base"]
    assert lo < truth.effects["base_compliance"]["k_base"] < hi
    assert lo > 0


def test_misspecified_model_is_reported_and_intervals_inflated():
    """A hidden pressure threshold the base model cannot follow: χ² says so and the intervals widen."""
    truth = Actuator(ei=0.085, ea=300.0).with_effect("pressure_threshold", effect_values("pressure_threshold"))
    r = fit(GEOMETRY, _log(truth, REDUCED, seed=3))
    assert r.reduced_chi2 > 5 and r.p_value < 1e-6
    assert r.inflation == pytest.approx(r.reduced_chi2)
    assert any("clearly above 1" in n for n in r.notes)


# ---------------------------------------------------------------- the command line


@pytest.fixture(scope="module")
def small_log(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("identify")
    return make_log(Actuator(ei=0.09, ea=330.0), REDUCED, seed=21).write(d)


def _run(capsys, *argv) -> tuple[int, str, str]:
    code = cli.main(["identify", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_json(capsys, small_log):
    code, out, err = _run(capsys, small_log, "--json")
    assert code == 0
    d = json.loads(out)
    for key in ("ei_nm2", "ea_n", "ei_ci95", "ea_ci95", "method", "tip_error_mm", "force_error_n",
                "sweeps", "correlations", "reduced_chi2"):
        assert key in d
    assert d["method"] == "full"
    assert d["ei_ci95"][0] < d["ei_nm2"] < d["ei_ci95"][1] and d["ea_ci95"][0] < d["ea_n"] < d["ea_ci95"][1]
    assert abs(d["ei_nm2"] / 0.09 - 1) < EI_TOL and abs(d["ea_n"] / 330 - 1) < EA_TOL
    assert [s["test"] for s in d["sweeps"]] == ["free", "free", "contact"]
    assert set(d["correlations"]) == {"ei_nm2,ea_n"}
    assert err == ""  # --json: stdout holds the one object, and no progress is printed


def test_cli_paper_json_and_report(capsys, small_log):
    code, out, _ = _run(capsys, small_log, "--method", "paper", "--json")
    assert code == 0
    d = json.loads(out)
    assert d["method"] == "paper" and d["rows_used"] == 7 and "endpoint_error_mm" in d
    assert d["ei_ci95"][0] < d["ei_nm2"] < d["ei_ci95"][1]
    code, out, _ = _run(capsys, small_log, "--method", "paper")
    assert code == 0 and "[[Variables]]" in out and "EA:" in out


def test_cli_out_writes_a_loadable_actuator(capsys, small_log, tmp_path):
    out_path = tmp_path / "identified.toml"
    code, out, err = _run(capsys, small_log, "--out", out_path, "--actuator", small_log.parent / "actuator.toml",
                        "--sigma-pos-mm", "1", "--gauge-kpa", "0.25")
    assert code == 0
    assert "[[Variables]]" in out and "[[Correlations]]" in out and "chi-square" in out
    assert "fit: pass 1" in err  # progress on stderr
    act = load_actuator(out_path)
    assert abs(act.ei / 0.09 - 1) < EI_TOL and abs(act.ea / 330 - 1) < EA_TOL
    assert (act.l0, act.e0, act.a_in) == (GEOMETRY.l0, GEOMETRY.e0, GEOMETRY.a_in)


def test_cli_out_failure_leaves_the_existing_file(capsys, small_log, tmp_path, monkeypatch):
    out_path = tmp_path / "existing.toml"
    out_path.write_text("# keep me\n")
    # a directory that does not exist
    code, out, err = _run(capsys, small_log, "--out", tmp_path / "missing" / "act.toml")
    assert code == 2 and out == "" and err.count("\n") == 1 and "does not exist" in err
    # the write itself fails (a full disk, a permission): nothing replaced, no temporary left

    def refuse(src, dst):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(os, "replace", refuse)
    code, out, err = _run(capsys, small_log, "--out", out_path, "--json")
    assert code == 2 and out == "" and err.count("\n") == 1
    assert err.startswith("usba-ctrl identify: error:") and "cannot write" in err
    assert out_path.read_text() == "# keep me\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["existing.toml"]


def test_cli_malformed_log(capsys, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("test,pressure_kpa\nfree,1\n")
    existing = tmp_path / "act.toml"
    existing.write_text("# keep\n")
    code, out, err = _run(capsys, bad, "--out", existing)
    assert code == 2 and out == "" and err.count("\n") == 1 and "bad.csv" in err
    assert existing.read_text() == "# keep\n"
    # a log the paper's method cannot use: no zero-load horizontal-plane sweep
    no_ident = tmp_path / "weights.csv"
    s = make_log(Actuator(), paper_plan(step_kpa=4.0, weights_n=(0.981,), contacts_mm=(), identification=False))
    no_ident.write_text(s.csv_text())
    code, out, err = _run(capsys, no_ident, "--method", "paper")
    assert code == 2 and err.count("\n") == 1 and "at least 2" in err


def test_cli_plots_only_when_asked(capsys, small_log, tmp_path, monkeypatch):
    work = tmp_path / "cwd"
    work.mkdir()
    monkeypatch.chdir(work)
    code, _, _ = _run(capsys, small_log, "--method", "paper", "--json")
    assert code == 0 and list(work.iterdir()) == []
    code, out, _ = _run(capsys, small_log, "--method", "paper", "--json", "--plot", "figs")
    assert code == 0
    written = sorted(p.name for p in (work / "figs").iterdir())
    assert written == ["identify_contact.png", "identify_curvature_strain.png", "identify_endpoints.png"]
    assert all((work / "figs" / n).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for n in written)
    assert len(json.loads(out)["plots"]) == 3


def test_cli_help(capsys):
    for argv in (["identify", "--help"], ["--help"]):  # argparse %-formats help texts
        with pytest.raises(SystemExit) as info:
            cli.main(argv)
        assert info.value.code == 0
    out = capsys.readouterr().out
    assert "identify EI and EA" in out and "--gauge-kpa" in out


# ---------------------------------------------------------------- starts owe nothing to the sample

from importlib import resources  # noqa: E402

from usba_ctrl.model.effects import REGISTRY, from_public, get_effect  # noqa: E402

PACKAGE_DATA = Path(str(resources.files("usba_ctrl") / "data"))


def test_effect_starts_are_the_effect_off_or_the_range_centre():
    """The fit's start is the neutral value where admissible, else the range's (geometric) centre."""
    for eff in REGISTRY.values():
        for p in eff.params:
            assert p.lower <= p.start <= p.upper, p.symbol
            if math.isfinite(p.neutral) and p.lower <= p.neutral <= p.upper:
                assert p.start == p.neutral, p.symbol
            else:
                assert p.start == pytest.approx(math.sqrt(p.lower * p.upper)), p.symbol
            assert p.scale == pytest.approx((p.upper - p.lower) / 10)
    w = get_effect("self_weight").params[0]
    assert w.start == 0.0 and w.lower < 0 < w.upper  # signed: a net buoyant actuator has w < 0
    assert from_public("self_weight", {"w_n_per_m": -1.0}) == {"w": -1.0}


@pytest.mark.slow
@pytest.mark.parametrize("w_start", [0.2, 0.6, 1.8])  # N/m, a factor of 3 apart, chosen blind to the truth
def test_sample_self_weight_recovered_from_several_starts(w_start):
    act = load_actuator(PACKAGE_DATA / "sample_actuator.toml")
    log = read_log(PACKAGE_DATA / "sample_log.csv")
    truth = json.loads((PACKAGE_DATA / "sample_truth.json").read_text())["effect_params"]["w"]
    r = fit(act, log, ("self_weight",), start={"w": w_start})
    assert r.converged, r.notes
    lo, hi = r.ci95["w"]
    assert lo < truth < hi, (w_start, r.values["w"], (lo, hi))


# ---------------------------------------------------------------- error figures count their rows

import usba_ctrl.experiments.predict as predict_module  # noqa: E402
from usba_ctrl.errors import ConvergenceError  # noqa: E402
from usba_ctrl.experiments.identify_report import sweep_errors  # noqa: E402
from usba_ctrl.experiments.predict import force_error_figure, predict_log, tip_error_figure  # noqa: E402


def _fail_one_weight_row(monkeypatch, pressure_pa: float) -> None:
    """Every sweep solved as usual, except the loaded free row at ``pressure_pa``: no solution."""
    real = predict_module.solve_sweep

    def fake(act, conds, method="rod"):
        out = real(act, conds, method=method)
        return [ConvergenceError("injected: no solution") if c.load > 0 and c.contact_dy is None
                and abs(c.pressure - pressure_pa) < 1.0 else r for c, r in zip(conds, out)]

    monkeypatch.setattr(predict_module, "solve_sweep", fake)


def _small_log(tmp_path: Path) -> Path:
    truth = Actuator(ei=0.085, ea=300.0)
    plan = paper_plan(step_kpa=4.0, weights_n=(0.4905,), contacts_mm=(40.0,))
    path = tmp_path / "small.csv"
    path.write_text(make_log(truth, plan, seed=3).csv_text())
    return path


def test_a_row_without_a_solution_is_counted_as_left_out(tmp_path, monkeypatch, capsys):
    path = _small_log(tmp_path)
    log = read_log(path)
    act = Actuator(ei=0.085, ea=300.0)
    good = predict_log(act, log)
    _fail_one_weight_row(monkeypatch, 8e3)
    preds = predict_log(act, log)
    bad = [p for p in preds if not p.ok]
    assert len(bad) == 1 and bad[0].row.test == "free" and bad[0].row.load > 0
    tip_rows = [i for i, r in enumerate(log.rows) if r.test == "free" and r.tip_x is not None]
    kept = [i for i in tip_rows if preds[i].ok]
    expected = float(np.mean([math.hypot(good[i].result.tip_x - log.rows[i].tip_x,
                                         good[i].result.tip_y - log.rows[i].tip_y) for i in kept]))
    fig = tip_error_figure(preds)
    assert (fig.rows, fig.left_out) == (len(tip_rows) - 1, 1)
    assert fig.value == pytest.approx(expected, rel=1e-12)
    assert force_error_figure(preds).left_out == 0
    assert fig.text(1e3, ".1f", "mm") == f"{expected * 1e3:.1f} mm over {len(tip_rows) - 1} rows, 1 left out"

    assert cli.main(["predict", str(path), "--json", "--ei-nm2", "0.085", "--ea-n", "300"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["tip_error_mm"] == pytest.approx(expected * 1e3, rel=1e-12)
    assert (out["tip_error_rows"], out["tip_error_left_out"]) == (len(tip_rows) - 1, 1)
    assert out["force_error_left_out"] == 0
    assert cli.main(["predict", str(path), "--ei-nm2", "0.085", "--ea-n", "300"]) == 0
    assert f"over {len(tip_rows) - 1} rows, 1 left out" in capsys.readouterr().out

    paper = identify_paper(act, log)  # its predictions meet the same failing row
    text = paper_report(paper, log)
    assert "1 left out" in text
    assert sum(s["tip_error_left_out"] for s in sweep_errors(log, paper.predictions)) == 1


def test_an_actuators_calibration_is_held_fixed_by_identification():
    """A ``[calibration]`` in the actuator (what discover writes) is applied to the model's outputs
    as if given: the same score, and a fit carries it to its actuator."""
    from dataclasses import replace as _replace

    from usba_ctrl.experiments.identify import evaluate

    cal = {"camera_offset": {"cam_dx": 0.004, "cam_dy": -0.002}}
    act = Actuator(ei=0.09, ea=330.0)
    log = make_log(act, REDUCED, seed=22).experiment_log()
    given = evaluate(act, log, calibration=cal)
    held = evaluate(_replace(act, calibration=cal), log)
    assert held.chi2 == given.chi2 and held.chi2 != evaluate(act, log).chi2
    r = fit(_replace(act, calibration=cal), log, max_nfev=5, max_outer=1)
    assert r.actuator.calibration == cal and r.calibration == {}
