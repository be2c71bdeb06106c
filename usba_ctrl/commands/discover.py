"""``usba-ctrl discover``: which physical effect the base model is missing on a log, and the gap it closes."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import UsageError
from .common import (
    EFFECT_NAMES,
    actuator_from_args,
    add_actuator_options,
    add_log_option,
    emit_json,
    log_path,
    nonnegative_float,
    positive_float,
    positive_int,
    progress,
    run_summary,
)

if TYPE_CHECKING:
    from ..experiments.discover import Discovery

# usba_ctrl.model.effects.ALL_NAMES without importing the numerical libraries (a test holds them equal)
MEASUREMENT_NAMES: tuple[str, ...] = ("camera_offset", "camera_scale", "gauge_offset", "force_offset")
ALL_NAMES: tuple[str, ...] = EFFECT_NAMES + MEASUREMENT_NAMES

FIGURES = ("verdict", "effect", "params", "ei_nm2", "ea_n", "error_before_mm", "error_after_mm",
           "force_error_before_n", "force_error_after_n")
"""The figures of ``discover --json`` that its recording's summary shows (those it prints)."""

HELP = ("find where model and log disagree, name the missing effects (or say the log is unexplained), "
        "add them and show the gap shrink")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG.csv", help="experiment log (format: docs/log-format.md)")
    p.add_argument("--report", metavar="DIR",
                   help="folder for the markdown report, plots and augmented actuator (default identification/<log name>/)")
    p.add_argument("--out", metavar="ACT.toml",
                   help="augmented actuator file (default <report>/actuator_augmented.toml)")
    p.add_argument("--no-report", action="store_true", help="write no report, plots or actuator file")
    p.add_argument("--candidates", metavar="NAMES",
                   help=f"comma-separated effects to try, physical and of the measurement chain (default all: {','.join(ALL_NAMES)})")
    p.add_argument("--sigma-pos-mm", type=positive_float, default=1.0, metavar="S", help="σ of positions [mm] (default 1)")
    p.add_argument("--sigma-angle-deg", type=positive_float, default=0.5, metavar="S", help="σ of angles [deg] (default 0.5)")
    p.add_argument("--sigma-force-n", type=positive_float, default=0.01, metavar="S", help="σ of forces [N] (default 0.01)")
    p.add_argument("--gauge-kpa", type=nonnegative_float, default=0.25, metavar="H",
                   help="pressure gauge accuracy: uniform ±H [kPa] (default 0.25)")
    p.add_argument("--jobs", type=positive_int, default=os.cpu_count() or 1, metavar="N",
                   help="processes fitting a step's candidates side by side (default: the machine's cores, "
                        f"{os.cpu_count() or 1}; the result is the same for any N)")
    add_actuator_options(p)
    add_log_option(p, "discover")


def _candidates(text: str | None) -> tuple[str, ...]:
    if not text:
        return ALL_NAMES
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in ALL_NAMES]
    if unknown or not names:
        raise UsageError(f"unknown effect {', '.join(unknown) or repr(text)} (known: {', '.join(ALL_NAMES)})")
    return names


def summary(d: Discovery) -> dict[str, object]:
    """The JSON object of ``discover --json`` (without the report's path, which ``run`` adds)."""
    from ..experiments.discover_report import discovery_json

    return discovery_json(d)


def run(args: argparse.Namespace) -> int:
    from ..experiments.discover import discover
    from ..experiments.discover_report import discovery_reason, discovery_report
    from ..experiments.logs import read_log
    from ..experiments.noise import Sigmas
    from ..model.actuator import save_actuator

    act = actuator_from_args(args)
    log = read_log(args.log)
    candidates = _candidates(args.candidates)
    sigmas = Sigmas(args.sigma_pos_mm * 1e-3, math.radians(args.sigma_angle_deg), args.sigma_force_n, args.gauge_kpa * 1e3)
    report_dir = None if args.no_report else Path(args.report) if args.report else Path("identification") / Path(args.log).stem
    if args.no_report and args.out:
        raise UsageError("--out and --no-report contradict each other")
    d = discover(act, log, sigmas=sigmas, candidates=candidates, progress=lambda m: progress(m, False),
                 jobs=args.jobs)
    progress(f"discover: done in {d.elapsed:.1f} s", False)
    written: list[str] = []
    if report_dir is not None:
        from ..output import plots
        from ..output.atomic import atomic_directory, relocate, write_text_atomic

        # the folder is built aside and replaces the old report whole only once complete
        with atomic_directory(report_dir) as tmp:
            step_figures: dict[int, str] = {}
            outlier_rows = [o.row for o in d.outliers]
            for k, step in enumerate(d.steps, 1):
                if step.after is step.before:
                    continue
                what = f"step {k}: {'add' if step.action == 'add' else 'remove'} {step.effect}"
                name = f"step_{k}_residuals.png"
                plots.save_figure(plots.step_residuals_figure(step.before, step.after, what, outlier_rows), tmp / name)
                step_figures[k] = name
            for name, fig in (("residuals.png", plots.residuals_figure(d, log)),
                              ("tip_paths.png", plots.tip_paths_figure(log, [("base", d.predictions_before),
                                                                             ("augmented", d.predictions_after)]))):
                if fig is not None:
                    plots.save_figure(fig, tmp / name)
                    written.append(name)
            out = relocate(args.out, report_dir, tmp) if args.out else tmp / "actuator_augmented.toml"
            effects = ", ".join(d.physics) or "none"
            mark = ("; verdict: unexplained: this model does NOT explain the log within the noise (see discover.md)"
                    if d.verdict == "unexplained" else f"; verdict: {d.verdict}")
            # the measurement chain's errors go to its [calibration] table, never to [effects]
            save_actuator(d.augmented, out, comment=f"identified by usba-ctrl discover from {args.log}; effects: {effects}{mark}")
            write_text_atomic(tmp / "discover.md", discovery_report(d, log, written, step_figures))
    path = log_path(args, "discover")
    out = summary(d)
    if path is not None:
        from ..output.recording import log_predictions

        figures = {k: out[k] for k in FIGURES if k in out}
        log_predictions(path, "discover", log, {"base": d.predictions_before, "augmented": d.predictions_after}, d.augmented,
                        summary=run_summary(args, figures))
        out["recording"] = str(path)
    if args.json:
        if report_dir is not None:
            out["report"] = str(report_dir / "discover.md")
        emit_json(out)
        return 0
    print(discovery_reason(d))
    print()
    print(f"verdict: {d.verdict}")
    for e in d.physics or (() if d.measurement else ("none",)):
        print(f"effect: {e}  " + ("  ".join(f"{k} = {v:.4g}" for k, v in d.params_public(e).items()) if d.effects else ""))
    for e in d.measurement:
        print(f"measurement: {e}  " + "  ".join(f"{k} = {v:.4g}" for k, v in d.params_public(e).items()))
    for t in d.indistinguishable:
        print(f"indistinguishable: {' / '.join(t['effects'])}")
    for o in d.outliers:
        print(f"outlier: line {o.line} ({', '.join(o.columns)})")
    print(f"EI {d.augmented.ei:.5g} N·m², EA {d.augmented.ea:.5g} N")
    print(f"mean tip error   {d.tip_before.text(1e3, '.3f', 'mm')} -> {d.tip_after.text(1e3, '.3f', 'mm')}")
    if d.force_before.rows or d.force_before.left_out:
        print(f"mean force error {d.force_before.text(1.0, '.4f', 'N')} -> {d.force_after.text(1.0, '.4f', 'N')}")
    if report_dir is not None:
        print(f"report: {report_dir / 'discover.md'}")
    if path is not None:
        print(f"recording: {path}")
    return 0
