"""The command-line contract (DESIGN §6): JSON out, one-line errors, exit codes, untouched outputs."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from usba_ctrl.cli import COMMANDS, main
from usba_ctrl.model.actuator import (
    DEFAULT_ACTUATOR,
    Actuator,
    actuator_to_toml,
    load_actuator,
    save_actuator,
)

SAMPLE = "usba_ctrl/data/sample_log.csv"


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
    ("l0_mm = 394\ne0_mm = 14.3\na_in_mm2 = 2668\ndensity_kg_m3 = 1150\n[effects]\nself_weight = { w_n_per_m = -1 }\n", "outside"),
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
