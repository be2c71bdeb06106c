"""The main job: ``usba-ctrl demo`` runs end to end on the bundled sample and writes its outputs."""

from __future__ import annotations

import json

import pytest

from usba_ctrl.cli import main
from usba_ctrl.output.recording import read_recording


@pytest.mark.slow
def test_demo_runs_end_to_end(tmp_path, capsys, shared_discovery):
    rc = main(["demo", "--report", str(tmp_path / "rep"), "--log", str(tmp_path / "demo.rrd"), "--json"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    # the bundled sample hides a self-weight of 1.5 N/m (an independent solver made it)
    assert out["discover"]["effect"] == "self_weight"
    assert abs(out["discover"]["params"]["w_n_per_m"] - 1.5) < 0.1
    assert out["discover"]["error_after_mm"] < 0.2 * out["discover"]["error_before_mm"]
    assert abs(out["inverse"]["force_n"] - 1.0) < 1e-9
    # the grasp line: the smallest pressure holding 2 N x 1.5 on the paper's actuator
    assert out["grasp"]["holding_force_n"] >= 3.0 and 0 < out["grasp"]["pressure_kpa"] < 30
    assert {"proposed", "pcc", "cbt"} <= set(out["compare"])
    # compare gives the proposed model the discovered effect: the most accurate on tips and forces
    for measure in ("tip_error_mm", "force_error_n"):
        assert min(out["compare"], key=lambda m: out["compare"][m][measure]) == "proposed", measure
    assert out["compare"]["proposed"]["tip_error_mm"] < out["compare"]["proposed (no effect)"]["tip_error_mm"]
    for name in ("demo.md", "discover.md", "actuator_augmented.toml", "residuals.png", "tip_paths.png",
                 "fig13_endpoints.png", "fig18_forces.png", "compare.md", "grasp.png"):
        assert (tmp_path / "rep" / name).stat().st_size > 100
    contents = read_recording(tmp_path / "demo.rrd")
    assert {c.model for c in contents.curves} == {"base", "augmented"}
