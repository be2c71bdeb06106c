"""The command-line contract (docs/cli.md): JSON out, one-line errors, exit codes, untouched outputs."""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from usba_ctrl.cli import COMMANDS, main
from usba_ctrl.model.actuator import (
    DEFAULT_ACTUATOR,
    Actuator,
    actuator_to_toml,
    load_actuator,
    save_actuator,
)

SAMPLE = str(Path(__file__).parent.parent / "usba_ctrl" / "data" / "sample_log.csv")  # not the cwd


def run(capsys, *argv):
    """Exit code, stdout and stderr of ``usba-ctrl argv`` (argparse errors exit through SystemExit)."""
    try:
        rc = main(list(argv))
    except SystemExit as exc:
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    assert "usage" in capsys.readouterr().out


def test_solve_json_keys(capsys):
    rc, out, _ = run(capsys, "solve", "--pressure-kpa", "10", "--contact-dy-mm", "40", "--json")
    assert rc == 0
    obj = json.loads(out)
    for key in ("tip_x_mm", "tip_y_mm", "tip_angle_deg", "length_mm", "shape_type", "force_n", "contact_angle_deg"):
        assert key in obj
    assert obj["tip_y_mm"] == pytest.approx(40.0, abs=1e-9)


def test_solve_methods_agree_through_cli(capsys):
    a = json.loads(run(capsys, "solve", "--pressure-kpa", "9", "--load-n", "0.49", "--json")[1])
    b = json.loads(run(capsys, "solve", "--pressure-kpa", "9", "--load-n", "0.49", "--json", "--method", "elliptic")[1])
    assert math.hypot(a["tip_x_mm"] - b["tip_x_mm"], a["tip_y_mm"] - b["tip_y_mm"]) < 1e-5


@pytest.mark.parametrize("argv", [
    ["solve", "--pressure-kpa", "abc"],
    ["solve", "--pressure-kpa", "nan"],
    ["solve", "--pressure-kpa", "-1"],
    ["solve", "--pressure-kpa", "5", "--load-n", "-2"],
    ["solve", "--pressure-kpa", "5", "--ei-nm2", "0"],
    ["solve"],
    ["solve", "--pressure-kpa", "5", "--contact-dy-mm", "-10"],
    ["solve", "--pressure-kpa", "5", "--actuator", "/no/such/file.toml"],
    ["predict", "/no/such/log.csv"],
    ["identify", "/no/such/log.csv"],
    ["compare", "/no/such/log.csv"],
    ["discover", "/no/such/log.csv"],
    ["inverse"],
    ["inverse", "--target-y-mm", "50", "--target-angle-deg", "30"],
    ["inverse", "--target-force-n", "1.0"],
    ["inspect", SAMPLE],
])
def test_bad_input_exits_2_with_one_line(argv, capsys):
    rc, out, err = run(capsys, *argv)
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_state_that_does_not_exist_exits_3(capsys):
    rc, _, err = run(capsys, "solve", "--pressure-kpa", "1", "--contact-dy-mm", "40")
    assert rc == 3 and len(err.strip().splitlines()) == 1
    rc, _, err = run(capsys, "inverse", "--target-force-n", "50", "--contact-dy-mm", "40")
    assert rc == 3 and len(err.strip().splitlines()) == 1
    # a plane 100 mm up: the contact branch folds (the tip curls past 130°) below 25 kPa
    rc, _, err = run(capsys, "solve", "--pressure-kpa", "25", "--contact-dy-mm", "100")
    assert rc == 3 and len(err.strip().splitlines()) == 1
    assert "no solution: the contact branch ends near" in err
    # the cold path (PSO + IPOPT) on a plane out of reach: one line, exit 3, no solver noise
    rc, _, err = run(capsys, "solve", "--cold", "--pressure-kpa", "2", "--contact-dy-mm", "120")
    assert rc == 3 and len(err.strip().splitlines()) == 1 and "no solution" in err


@pytest.mark.parametrize("text,fragment", [
    ("l0_mm = 394\ne0_mm = 14.3\na_in_mm2 = 2668\n", "missing density_kg_m3"),
    ("l0_mm = 394\ne0_mm = 14.3\na_in_mm2 = 2668\ndensity_kg_m3 = 1150\ncolour = 1\n", "unknown key"),
    ("l0_mm = -394\ne0_mm = 14.3\na_in_mm2 = 2668\ndensity_kg_m3 = 1150\n", "positive"),
    ("l0_mm = 394\ne0_mm = 14.3\na_in_mm2 = 2668\ndensity_kg_m3 = 1150\n[effects]\ngravity = { g = 1 }\n", "unknown effect"),
    ("l0_mm = 394\ne0_mm = 14.3\na_in_mm2 = 2668\ndensity_kg_m3 = 1150\n[effects]\nself_weight = { w = 1 }\n", "no parameter"),
    ("l0_mm = 394\ne0_mm = 14.3\na_in_mm2 = 2668\ndensity_kg_m3 = 1150\n[effects]\nself_weight = { w_n_per_m = 100 }\n", "outside"),
    ("l0_mm = = 3\n", "not valid TOML"),
])
def test_malformed_actuator_file(tmp_path, capsys, text, fragment):
    path = tmp_path / "act.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=fragment):
        load_actuator(path)
    rc, _, err = run(capsys, "solve", "--pressure-kpa", "5", "--actuator", str(path))
    assert rc == 2 and fragment.split()[0] in err and len(err.strip().splitlines()) == 1


def test_actuator_toml_round_trip(tmp_path):
    act = Actuator(l0=0.3, e0=0.01, a_in=2e-3, density=1100.0, ei=0.05, ea=250.0, p_max=25e3,
                   effects={"self_weight": {"w": 1.2}, "pressure_threshold": {"p0": 800.0},
                            "pressure_stiffening": {"beta": 1.5e-5}, "base_compliance": {"k_base": 4.0}})
    path = tmp_path / "a.toml"
    save_actuator(act, path)
    back = load_actuator(path)
    assert back.l0 == pytest.approx(act.l0) and back.p_max == pytest.approx(act.p_max)
    for name, values in act.effects.items():
        for k, v in values.items():
            assert back.effects[name][k] == pytest.approx(v, rel=1e-12)
    assert "[effects]" in actuator_to_toml(act) and "beta_per_kpa = 0.015" in actuator_to_toml(act)


def test_default_actuator_is_the_papers():
    a = DEFAULT_ACTUATOR
    assert (a.l0, a.e0, a.a_in, a.density, a.ei, a.ea) == (0.394, 0.0143, 2668e-6, 1150.0, 0.0806, 308.6)


def test_failing_command_leaves_existing_output_untouched(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("test,pressure_kpa\nfree,1\n")
    for argv, out in ((["predict", str(bad), "--out"], "pred.csv"), (["identify", str(bad), "--out"], "act.toml")):
        target = tmp_path / out
        target.write_text("keep me\n")
        rc, _, _ = run(capsys, *argv, str(target))
        assert rc == 2 and target.read_text() == "keep me\n"


def test_predict_on_sample_log(capsys, tmp_path):
    rc, out, _ = run(capsys, "predict", SAMPLE, "--json", "--out", str(tmp_path / "p.csv"))
    assert rc == 0
    rows = json.loads(out)["rows"]
    assert len(rows) == 71 and all(r["ok"] for r in rows)
    assert (tmp_path / "p.csv").read_text().startswith("test,pressure_kpa,")


def test_console_script_runs_without_traceback(tmp_path):
    exe = [sys.executable, "-m", "usba_ctrl.cli"]
    p = subprocess.run(exe + ["solve", "--pressure-kpa", "x"], capture_output=True, text=True)
    assert p.returncode == 2 and "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_elliptic_predict_flags_rows_it_cannot_represent():
    from usba_ctrl.experiments.logs import read_log
    from usba_ctrl.experiments.predict import force_error, predict_log

    act = DEFAULT_ACTUATOR.with_effect("self_weight", {"w": 1.5})
    log = read_log(SAMPLE)
    ell = predict_log(act, log, "elliptic")
    rod = predict_log(act, log, "rod")
    for e, r in zip(ell, rod):
        if r.row.gravity_dir is None:  # horizontal plane: tip loads only, both formulations apply
            assert e.ok and math.hypot(e.result.tip_x - r.result.tip_x, e.result.tip_y - r.result.tip_y) < 1e-8
        else:
            assert not e.ok and "self_weight" in e.reason and not e.no_solution
    assert math.isnan(force_error(ell)) and force_error(rod) < 0.1


# ---------------------------------------------------------------------------------------------
# exit codes: bad input (UsageError) 2, no solution 3, anything else a bug (1, one line)


def _raising(exc: BaseException):
    def run(args):
        raise exc
    return run


@pytest.mark.parametrize("exc", [ValueError("operands could not be broadcast together"),
                                 RuntimeError(".../casadi/core/function.cpp: Error in Function::call"),
                                 KeyError("ei"), ZeroDivisionError("float division by zero")])
def test_unexpected_exception_is_an_internal_error(exc, monkeypatch, capsys):
    import usba_ctrl.commands.solve as cmd

    monkeypatch.delenv("USBA_CTRL_DEBUG", raising=False)
    monkeypatch.setattr(cmd, "run", _raising(exc))
    rc, _, err = run(capsys, "solve", "--pressure-kpa", "10")
    assert rc == 1
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert "internal error" in err and "bug" in err and type(exc).__name__ in err


def test_debug_environment_shows_the_traceback(monkeypatch, capsys):
    import usba_ctrl.commands.solve as cmd

    monkeypatch.setenv("USBA_CTRL_DEBUG", "1")
    monkeypatch.setattr(cmd, "run", _raising(RuntimeError("deep inside")))
    rc, _, err = run(capsys, "solve", "--pressure-kpa", "10")
    assert rc == 1 and "Traceback" in err and "deep inside" in err


def test_usage_error_exits_2(monkeypatch, capsys):
    import usba_ctrl.commands.solve as cmd
    from usba_ctrl.errors import UsageError
    from usba_ctrl.experiments.logs import LogError

    monkeypatch.delenv("USBA_CTRL_DEBUG", raising=False)
    for exc in (UsageError("--thing must be positive"), LogError("x.csv", "bad cell", 3, 2, "pressure_kpa")):
        monkeypatch.setattr(cmd, "run", _raising(exc))
        rc, _, err = run(capsys, "solve", "--pressure-kpa", "10")
        assert rc == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err and "error:" in err


def test_library_rejects_user_input_with_usage_error(tmp_path):
    """User input refused by the library is a UsageError (exit 2), not a bare ValueError (a bug)."""
    from usba_ctrl.errors import UsageError
    from usba_ctrl.experiments.logs import LogRow
    from usba_ctrl.model.effects import from_public, get_effect
    from usba_ctrl.model.equilibrium import Condition
    from usba_ctrl.output.recording import read_recording

    bad = tmp_path / "act.toml"
    bad.write_text("l0_mm = 394\n")
    for call in (lambda: load_actuator(tmp_path / "missing.toml"), lambda: load_actuator(bad),
                 lambda: Actuator(ei=-1.0), lambda: Condition(-1.0), lambda: Condition(1.0, load=math.nan),
                 lambda: get_effect("gravity"), lambda: from_public("self_weight", {"w": 1}),
                 lambda: LogRow(index=0, line=2, test="free", pressure=-1.0),
                 lambda: read_recording(tmp_path)):
        with pytest.raises(UsageError):
            call()


@pytest.mark.parametrize("argv", [
    ["discover", SAMPLE, "--candidates", "gravity"],
    ["discover", SAMPLE, "--no-report", "--out", "x.toml"],
])
def test_discover_option_errors_exit_2(argv, monkeypatch, capsys):
    monkeypatch.delenv("USBA_CTRL_DEBUG", raising=False)
    rc, _, err = run(capsys, *argv)
    assert rc == 2 and len(err.strip().splitlines()) == 1


# ---------------------------------------------------------------------------------------------
# float options: finite everywhere, one argparse type


def _float_actions():
    from usba_ctrl.cli import build_parser
    from usba_ctrl.commands import common

    parser = build_parser()
    sub = next(a for a in parser._actions if a.choices and "solve" in a.choices)
    for name, p in sub.choices.items():
        for a in p._actions:
            if a.type in (float, common.finite_float, common.positive_float, common.nonnegative_float):
                yield name, a


def test_every_float_option_is_finite_checked():
    from usba_ctrl.commands import common

    found = list(_float_actions())
    assert {name for name, _ in found} >= {"solve", "inverse", "identify", "discover", "demo"}
    for name, a in found:
        assert a.type is not float, f"{name} {a.option_strings[0]} takes any float (nan, inf)"
        for text in ("nan", "inf", "-inf", "NaN"):
            with pytest.raises((argparse.ArgumentTypeError, ValueError)):
                a.type(text)
        if a.type is common.positive_float:
            with pytest.raises((argparse.ArgumentTypeError, ValueError)):
                a.type("0")


@pytest.mark.parametrize("argv", [
    ["--target-force-n", "nan"], ["--target-force-n", "inf"], ["--target-force-n", "-1"], ["--target-force-n", "0"],
    ["--contact-dy-mm", "nan"], ["--contact-dy-mm=-inf"], ["--contact-dy-mm", "-40"], ["--contact-dy-mm", "0"],
])
def test_demo_rejects_meaningless_floats(argv, monkeypatch, capsys):
    import usba_ctrl.commands.demo as cmd

    monkeypatch.setattr(cmd, "run", lambda args: 0)  # the study itself is not under test
    rc, _, err = run(capsys, "demo", *argv)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and argv[0].split("=")[0] in err


# ---------------------------------------------------------------------------------------------
# identify --out: only a converged fit is written


def _synthetic_log(tmp_path, misfit: bool):
    from dataclasses import replace

    from usba_ctrl.experiments.logs import write_log
    from usba_ctrl.experiments.synthetic import SweepPlan, make_log

    plan = [SweepPlan("identification", "free", (2.0, 4.0, 6.0, 8.0, 10.0, 12.0))]
    truth = replace(DEFAULT_ACTUATOR, ei=0.09, ea=330.0)
    if misfit:  # a heavy self-weight in a vertical plane that the bare model cannot produce
        truth = truth.with_effect("self_weight", {"w": 3.0})
        plan.append(SweepPlan("free_100g", "free", (0.0, 3.0, 6.0, 9.0, 12.0), load_n=0.981, gravity_dir_deg=-90.0))
    path = tmp_path / ("misfit.csv" if misfit else "log.csv")
    write_log(path, make_log(truth, plan, seed=1).rows)
    return str(path)


def test_identify_out_writes_a_converged_fit(tmp_path, capsys):
    out = tmp_path / "act.toml"
    rc, stdout, _ = run(capsys, "identify", _synthetic_log(tmp_path, False), "--out", str(out), "--json")
    assert rc == 0 and json.loads(stdout)["converged"] is True
    assert load_actuator(out).ei == pytest.approx(json.loads(stdout)["ei_nm2"], rel=1e-5)


def test_identify_out_refuses_a_fit_whose_weights_did_not_settle(tmp_path, capsys):
    out = tmp_path / "act.toml"
    out.write_text("keep me\n")
    rc, _, err = run(capsys, "identify", _synthetic_log(tmp_path, True), "--out", str(out), "--json")
    assert rc == 3 and out.read_text() == "keep me\n"
    assert len(err.strip().splitlines()) == 1 and "did not settle" in err and "not written" in err


def test_identify_out_refuses_an_unconverged_optimiser(tmp_path, monkeypatch, capsys):
    import functools

    import usba_ctrl.experiments.identify as ident

    monkeypatch.setattr(ident, "fit", functools.partial(ident.fit, max_nfev=1))
    out = tmp_path / "act.toml"
    rc, _, err = run(capsys, "identify", _synthetic_log(tmp_path, False), "--out", str(out), "--json")
    assert rc == 3 and not out.exists()
    assert len(err.strip().splitlines()) == 1 and "optimiser" in err and "not written" in err


# ---------------------------------------------------------------------------------------------
# start-up: the parser and the package import no numerical library


HEAVY = ("casadi", "numpy", "scipy", "matplotlib", "rerun", "control")


def test_help_and_argument_errors_import_no_numerical_library():
    code = (
        "import sys, contextlib, io\n"
        "import usba_ctrl\n"
        "from usba_ctrl.cli import COMMANDS, main\n"
        "with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):\n"
        "    for argv in [['--help']] + [[c, '--help'] for c in COMMANDS] + [['solve', '--pressure-kpa', 'x']]:\n"
        "        try:\n"
        "            main(argv)\n"
        "        except SystemExit:\n"
        "            pass\n"
        f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert p.stdout.strip() == ""


def test_package_names_load_on_first_use():
    code = ("import sys, usba_ctrl\n"
            "before = 'casadi' in sys.modules\n"
            "eq = usba_ctrl.solve(10e3, load=0.49)\n"
            "print(before, 'casadi' in sys.modules, 'solve' in dir(usba_ctrl), usba_ctrl.DEFAULT_ACTUATOR.ei)\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert p.stdout.split() == ["False", "True", "True", "0.0806"]
    import usba_ctrl

    with pytest.raises(AttributeError):
        usba_ctrl.no_such_name  # noqa: B018


def test_parser_choices_match_the_library():
    from usba_ctrl.commands.common import EFFECT_NAMES, METHODS
    from usba_ctrl.model import effects
    from usba_ctrl.solvers import solve

    assert METHODS == solve.METHODS and EFFECT_NAMES == effects.EFFECT_NAMES


def test_every_command_module_turns_its_result_into_a_summary():
    import importlib

    for name in COMMANDS:
        module = importlib.import_module(f"usba_ctrl.commands.{name}")
        assert callable(getattr(module, "summary", None)), name


@pytest.mark.parametrize("argv", [
    ["inverse", "--target-force-n=-1", "--contact-dy-mm", "40"],
    ["inverse", "--target-force-n", "nan", "--contact-dy-mm", "40"],
    ["inverse", "--table", "t.csv", "--table-step-kpa", "1e-6"],
])
def test_inverse_rejects_meaningless_numbers(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    rc, _, err = run(capsys, *argv)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and not (tmp_path / "t.csv").exists()
