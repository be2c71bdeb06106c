"""Closed-loop control of the soft bending actuator: a grip-force step and a tip-height step.

Two cases, each designed on the nominal model and simulated on the nonlinear rod plus the
pressure dynamics (``usba_ctrl.control.loop``):

- ``grip_force``: the tip presses on a plane at Δy = 40 mm; the force steps 0 → 1.0 N
  (0 N is the pressure at which the free tip just reaches the plane).
- ``tip_height``: the actuator holds a 50 g object (0.4905 N hanging); the tip height steps
  50 → 150 mm.

For each case: the PI design (margins of ``L = C·G_p·k_static`` from ``control.stability_margins``),
three nominal steps (static feed-forward + PI on ``r − y``; the same with the nominal
feed-forward response as the reference, a two-degree-of-freedom loop; the feed-forward alone)
and the robustness study: the plant's EI off by ±20 % while controller and feed-forward keep the
nominal model. Prints one JSON object, writes PNG figures to ``--out`` and, with ``--log``, a rerun
recording of every time series.

    python examples/closed_loop_grip.py [--out DIR] [--log RUN.rrd] [--delay-s 0.1] ...
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from usba_ctrl.control import loop as uc
from usba_ctrl.model.actuator import DEFAULT_ACTUATOR, load_actuator

G = 9.81
RUNS = ("closed_loop", "two_dof", "feedforward_only")
RUN_LABELS = {"closed_loop": "feed-forward + PI on r − y", "two_dof": "feed-forward + PI on ŷ − y (2-DOF)",
              "feedforward_only": "feed-forward alone"}
RUN_OPTIONS = {"closed_loop": dict(feedback=True, reference_model=False),
               "two_dof": dict(feedback=True, reference_model=True),
               "feedforward_only": dict(feedback=False, reference_model=False)}


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="identification/control", help="folder for the PNG figures (created)")
    p.add_argument("--log", metavar="RUN.rrd", help="write a rerun recording of the time series")
    p.add_argument("--actuator", metavar="FILE", help="actuator TOML (default: the paper's actuator)")
    p.add_argument("--delay-s", type=float, default=0.1, help="transport delay of the pressure loop [s] (Padé)")
    p.add_argument("--pade-order", type=int, default=3)
    p.add_argument("--crossover-rad-s", type=float, default=None, help="loop crossover (default 2/τ)")
    p.add_argument("--phase-margin-deg", type=float, default=60.0)
    p.add_argument("--contact-dy-mm", type=float, default=40.0)
    p.add_argument("--force-n", type=float, default=1.0, help="grip-force target (step from 0 N)")
    p.add_argument("--object-g", type=float, default=50.0, help="mass held in the tip-height case [g]")
    p.add_argument("--start-y-mm", type=float, default=50.0)
    p.add_argument("--target-y-mm", type=float, default=150.0)
    p.add_argument("--ei-error", type=float, default=0.20, help="relative EI error of the robustness study")
    return p.parse_args(argv)


def run_case(name: str, act, task, start: float, target: float, args) -> tuple[dict, dict]:
    """Design, nominal steps and the robustness study of one case: (JSON summary, responses)."""
    design = uc.design_loop(act, task, target, crossover=args.crossover_rad_s,
                            phase_margin=args.phase_margin_deg, delay=args.delay_s, pade_order=args.pade_order)
    responses: dict[str, uc.StepResponse] = {}
    for run in RUNS:
        responses[run] = uc.simulate_step(design, start, **RUN_OPTIONS[run])
    robustness = []
    for factor in (1.0 - args.ei_error, 1.0 + args.ei_error):
        plant = replace(act, ei=act.ei * factor)
        entry: dict = {"ei_factor": factor, "plant_ei_nm2": plant.ei}
        for run in RUNS:
            r = uc.simulate_step(design, start, plant_actuator=plant, **RUN_OPTIONS[run])
            responses[f"ei{factor:g}_{run}"] = r
            s = uc.step_summary(r)
            entry[run] = {k: s[k] for k in s if k.startswith(("final_", "steady_state_error", "settling", "rise",
                                                               "overshoot"))}
        margins, k_true = uc.plant_margins(design, plant)
        unit = task.public_name.rsplit("_", 1)[1]
        entry["plant_k_static_" + unit + "_per_kpa"] = k_true * task.public_scale * 1e3
        entry["plant_margins"] = uc.margins_summary(margins)
        robustness.append(entry)
    nominal = {run: uc.step_summary(responses[run]) for run in RUNS}
    headline = nominal["closed_loop"]
    summary = {
        "design": uc.design_summary(design),
        "nominal": nominal,
        "robustness": robustness,
        "acceptance": {
            "steady_state_error_pct": headline["steady_state_error_pct"],
            "phase_margin_deg": design.margins.phase_margin,
            "gain_margin_db": uc.margins_summary(design.margins)["gain_margin_db"],
            "rise_time_s": headline["rise_time_s"],
            "settling_time_s": headline["settling_time_s"],
            "two_dof_settling_time_s": nominal["two_dof"]["settling_time_s"],
            "pass": bool(abs(headline["steady_state_error_pct"]) <= 1.0 and design.margins.phase_margin >= 45.0
                         and headline["settling_time_s"] is not None),
        },
    }
    return summary, {"design": design, "responses": responses}


# ---------------------------------------------------------------- figures


def _figure(nrows: int, size: tuple[float, float]):
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, layout="constrained")
    return fig, fig.subplots(nrows, 1, squeeze=False)[:, 0]


def write_figures(name: str, result: dict, out: Path, ei_error: float) -> list[str]:
    design, responses = result["design"], result["responses"]
    task = design.task
    scale = task.public_scale
    quantity, unit = task.public_name.rsplit("_", 1)
    label = f"{quantity.replace('_', ' ')} [{unit.upper() if unit == 'n' else unit}]"
    paths = []

    fig, (ax, axp) = _figure(2, (7.5, 6.5))
    for run, style in zip(RUNS, ("-", "--", ":")):
        r = responses[run]
        ax.plot(r.time, r.output * scale, style, label=RUN_LABELS[run])
    ax.plot(responses["two_dof"].time, responses["two_dof"].reference * scale, color="0.6", lw=0.8,
            label="2-DOF reference ŷ(t)")
    ax.axhline(design.target * scale, color="k", lw=0.6)
    ax.set_ylabel(label)
    ax.set_title(f"{name}: nominal step (PM {design.margins.phase_margin:.1f}°, "
                 f"GM {design.margins.gain_margin_db:.1f} dB)")
    ax.legend(fontsize=8)
    for run, style in zip(RUNS, ("-", "--", ":")):
        r = responses[run]
        axp.plot(r.time, r.pressure * 1e-3, style, label=f"P, {run}")
    r = responses["closed_loop"]
    axp.plot(r.time, r.command * 1e-3, color="0.5", lw=0.8, label="u, closed_loop")
    axp.set_xlabel("time [s]")
    axp.set_ylabel("pressure [kPa]")
    axp.legend(fontsize=8)
    paths.append(_save(fig, out / f"{name}_step.png"))

    fig, (ax,) = _figure(1, (7.5, 4.5))
    for factor, colour in ((1.0 - ei_error, "tab:red"), (1.0, "k"), (1.0 + ei_error, "tab:blue")):
        key = "" if factor == 1.0 else f"ei{factor:g}_"
        ax.plot(responses[key + "closed_loop"].time, responses[key + "closed_loop"].output * scale, "-", color=colour,
                label=f"EI×{factor:g}, feed-forward + PI")
        ax.plot(responses[key + "feedforward_only"].time, responses[key + "feedforward_only"].output * scale, ":",
                color=colour, label=f"EI×{factor:g}, feed-forward alone")
    ax.axhline(design.target * scale, color="0.5", lw=0.6)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(label)
    ax.set_title(f"{name}: plant EI off by ±{100 * ei_error:g} % (design on the nominal model)")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / f"{name}_robustness.png"))

    fig, (axm, axph) = _figure(2, (7.0, 6.0))
    w = np.geomspace(1e-2, 1e3, 2000)
    resp = np.asarray(design.loop(1j * w)).ravel()
    axm.semilogx(w, 20 * np.log10(np.abs(resp)))
    axm.axhline(0, color="0.5", lw=0.6)
    axm.axvline(design.margins.gain_crossover, color="tab:green", lw=0.8, label="gain crossover")
    axm.set_ylabel("|L| [dB]")
    axm.set_title(f"{name}: open loop L = C·G_p·k_static")
    axph.semilogx(w, np.degrees(np.unwrap(np.angle(resp))))
    axph.axhline(-180, color="0.5", lw=0.6)
    if math.isfinite(design.margins.phase_crossover):
        axm.axvline(design.margins.phase_crossover, color="tab:red", lw=0.8, label="phase crossover")
        axph.axvline(design.margins.phase_crossover, color="tab:red", lw=0.8)
    axph.axvline(design.margins.gain_crossover, color="tab:green", lw=0.8)
    axph.set_ylabel("∠L [deg]")
    axph.set_xlabel("ω [rad/s]")
    axph.set_ylim(-360, 0)
    axm.legend(fontsize=8)
    paths.append(_save(fig, out / f"{name}_loop.png"))
    return paths


def _save(fig, path: Path) -> str:
    fig.savefig(path, dpi=110)
    return str(path)


# ---------------------------------------------------------------- rerun


def write_recording(path: Path, results: dict[str, dict]) -> None:
    """Every time series as rerun scalars on a ``time`` (duration) timeline: /<case>/<run>/<signal>."""
    import rerun as rr

    rec = rr.RecordingStream("usba-ctrl")
    rec.save(str(path))
    for case, result in results.items():
        task = result["design"].task
        for run, r in result["responses"].items():
            base = f"{case}/{run.replace('.', 'p')}"
            times = [rr.TimeColumn("time", duration=r.time)]
            series = {task.public_name: r.output * task.public_scale,
                      "reference_" + task.public_name: r.reference * task.public_scale,
                      "pressure_kpa": r.pressure * 1e-3, "command_kpa": r.command * 1e-3}
            for signal, values in series.items():
                rec.log(f"{base}/{signal}", rr.SeriesLines(names=f"{run} {signal}"), static=True)
                rec.send_columns(f"{base}/{signal}", indexes=times, columns=rr.Scalars.columns(scalars=values))
    rec.flush()
    rec.disconnect()


# ---------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    t0 = time.perf_counter()
    act = load_actuator(args.actuator) if args.actuator else DEFAULT_ACTUATOR
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cases = {
        "grip_force": (uc.GripForce(contact_dy=args.contact_dy_mm * 1e-3), 0.0, args.force_n),
        "tip_height": (uc.TipHeight(load=args.object_g * 1e-3 * G), args.start_y_mm * 1e-3, args.target_y_mm * 1e-3),
    }
    summary: dict = {"actuator": {"ei_nm2": act.ei, "ea_n": act.ea, "pressure_tau_s": act.pressure_tau_or_default},
                     "cases": {}}
    results = {}
    for name, (task, start, target) in cases.items():
        s, result = run_case(name, act, task, start, target, args)
        s["figures"] = write_figures(name, result, out, args.ei_error)
        summary["cases"][name] = s
        results[name] = result
    if args.log:
        write_recording(Path(args.log), results)
        summary["recording"] = args.log
    summary["runtime_s"] = time.perf_counter() - t0
    json.dump(summary, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0 if all(c["acceptance"]["pass"] for c in summary["cases"].values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
