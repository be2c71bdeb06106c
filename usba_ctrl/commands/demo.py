"""``usba-ctrl demo``: the paper's study end to end on the bundled sample log (the main job)."""

from __future__ import annotations

import argparse
import time
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

from .common import emit_json, positive_float, progress

if TYPE_CHECKING:
    from ..experiments.logs import ExperimentLog

HELP = "run the paper's study end to end on the bundled sample log (identify, predict, inverse, grasp, discover, compare)"
GRASP_HOLD_N, GRASP_SAFETY = 2.0, 1.5  # the demo's grasp: a 2 N hold with a 1.5 safety factor


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--log-file", metavar="LOG.csv", help="experiment log to use (default: the bundled sample)")
    p.add_argument("--report", metavar="DIR", default="identification/demo",
                   help="folder for the report and plots (default identification/demo)")
    p.add_argument("--log", dest="record", metavar="RUN.rrd", default="logs/demo.rrd",
                   help="rerun recording of the models (default logs/demo.rrd)")
    p.add_argument("--target-force-n", type=positive_float, default=1.0, metavar="F",
                   help="grip force for the inverse step [N] (default 1.0)")
    p.add_argument("--contact-dy-mm", type=positive_float, default=40.0, metavar="D",
                   help="plane for the inverse step [mm] (default 40)")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object with the summary")


def _sample() -> tuple[Path, Path]:
    data = resources.files("usba_ctrl") / "data"
    return Path(str(data / "sample_log.csv")), Path(str(data / "sample_actuator.toml"))


def _sweep_errors(log: ExperimentLog, preds) -> dict[str, dict[str, float]]:
    """``{"predict": {sweep: error}, "predict_rows": {sweep: rows}, "predict_left_out": {sweep: rows}}``."""
    from ..experiments.predict import force_error_figure, tip_error_figure

    by_index = {p.row.index: p for p in preds}
    out: dict[str, dict[str, float]] = {"predict": {}, "predict_rows": {}, "predict_left_out": {}}
    for sweep in log.sweeps():
        ps = [by_index[r.index] for r in sweep.rows]
        free = sweep.test == "free"
        fig = tip_error_figure(ps) if free else force_error_figure(ps)
        out["predict"][sweep.label] = fig.value * (1e3 if free else 1.0)
        out["predict_rows"][sweep.label] = fig.rows
        out["predict_left_out"][sweep.label] = fig.left_out
    return out


def _rows(d: dict, key: str) -> str:
    """``"over 42 rows, 1 left out"`` for the figure ``key`` (``<name>_<unit>``) of ``d``."""
    name = key.rsplit("_", 1)[0]
    return f"over {d[name + '_rows']} rows, {d[name + '_left_out']} left out"


def run(args: argparse.Namespace) -> int:
    from ..errors import UsageError
    from ..experiments.discover import discover
    from ..experiments.discover_report import discovery_report
    from ..experiments.identify import fit
    from ..experiments.logs import read_log
    from ..experiments.paper_method import identify_paper
    from ..model.actuator import load_actuator, save_actuator
    from ..output import plots
    from ..output.atomic import atomic_directory, relocate, write_text_atomic
    from ..tasks.compare import compare_models
    from ..tasks.compare_report import effects_note, write_report
    from ..tasks.inverse import inverse_force

    t0 = time.perf_counter()
    quiet = args.json
    log_path, act_path = _sample()
    if args.log_file:
        log_path = Path(args.log_file)
    act = load_actuator(act_path)
    log = read_log(log_path)
    report = Path(args.report)
    if report.exists() and not report.is_dir():
        raise UsageError(f"--report {report}: exists and is not a directory")
    summary: dict[str, object] = {"log": str(log_path), "rows": len(log), "sweeps": len(log.sweeps())}

    progress(f"[1/6] identify: the paper's linear fits on {len(log.identification_rows())} zero-load rows", quiet)
    paper = identify_paper(act, log)
    progress("[1/6] identify: full least squares over every row", quiet)
    full = fit(act, log)
    summary["identify"] = {
        "paper": {"ei_nm2": paper.ei, "ea_n": paper.ea, "ei_ci95": list(paper.ei_ci95), "ea_ci95": list(paper.ea_ci95),
                  **paper.endpoint.public("endpoint_error_mm", 1e3)},
        "full": {"ei_nm2": full.ei, "ea_n": full.ea, "ei_ci95": list(full.ci95["ei"]), "ea_ci95": list(full.ci95["ea"]),
                 "reduced_chi2": full.reduced_chi2},
    }
    identified = paper.actuator

    progress("[2/6] predict the 50 g / 100 g end-free sweeps and the contact sweeps (paper's stiffness)", quiet)
    summary.update(_sweep_errors(log, paper.predictions))

    progress(f"[3/6] inverse: pressure for {args.target_force_n:g} N on the plane y = {args.contact_dy_mm:g} mm", quiet)
    inv = inverse_force(identified, args.target_force_n, args.contact_dy_mm * 1e-3)
    summary["inverse"] = inv.summary()

    from ..contact.grasp import Gripper, Sphere, grasp_pressure

    progress(f"[4/6] grasp: the pressure for a {GRASP_HOLD_N:g} N hold (x{GRASP_SAFETY:g}) of a 150 mm sphere, "
             "3 fingers on a 100 mm radius", quiet)
    held = grasp_pressure(GRASP_HOLD_N, Gripper(3, 0.1, actuator=identified), Sphere(0.075), safety=GRASP_SAFETY)
    summary["grasp"] = {"fingers": 3, "base_radius_mm": 100.0, "object": "sphere:75", "target_hold_n": GRASP_HOLD_N,
                        "safety": GRASP_SAFETY, "pressure_kpa": held.grasp.pressure / 1e3,
                        "holding_force_n": held.grasp.holding_force,
                        "max_contact_force_n": held.grasp.max_contact_force, "object_weight_n": held.grasp.weight,
                        "contact_force_holding_n": held.grasp.contact_force_at(held.grasp.weight + held.target),
                        "notes": list(held.grasp.notes)}

    progress("[5/6] discover: which effect is missing", quiet)
    d = discover(act, log, progress=lambda m: progress("      " + m, quiet))
    from ..experiments.discover_report import discovery_json

    found = discovery_json(d)
    summary["discover"] = {k: v for k, v in found.items() if k not in ("candidates", "sweeps", "reason")}
    summary["discover"]["candidates"] = {k: {kk: v[kk] for kk in ("delta_bic", "error_mm", "error_rows",
                                                                 "error_left_out", "converged", "error") if kk in v}
                                         for k, v in found["candidates"].items()}

    progress("[6/6] compare against classical beam theory and constant curvature", quiet)
    cmp = compare_models(act, log, discovery=d, progress=lambda m: progress("      " + m, quiet))
    summary["compare"] = {name: {**m.overall.tip.public("tip_error_mm", 1e3), **m.overall.force.public("force_error_n")}
                          for name, m in cmp.models.items()}
    if cmp.proposed_effects:
        bare = compare_models(act, log, models=("proposed",), discover_effects=False)
        o = bare.models["proposed"].overall
        summary["compare"]["proposed (no effect)"] = {**o.tip.public("tip_error_mm", 1e3),
                                                      **o.force.public("force_error_n")}
    summary["compare_note"] = effects_note(cmp)

    # the report folder is built aside and replaces the old one whole only once complete
    with atomic_directory(report) as tmp:
        figures = []
        ident = plots.identification_figure(paper.curvature.x / 1e3, paper.curvature.y, paper.strain.y,
                                            [("paper fit", paper.curvature.slope * 1e3)],
                                            [("paper fit", paper.strain.slope * 1e3)])
        for name, fig in (("identification.png", ident),
                          ("endpoints.png", plots.endpoints_figure(log, paper.predictions, "paper stiffness")),
                          ("residuals.png", plots.residuals_figure(d, log)),
                          ("tip_paths.png", plots.tip_paths_figure(log, [("base", d.predictions_before),
                                                                         ("augmented", d.predictions_after)]))):
            if fig is not None:
                plots.save_figure(fig, tmp / name)
                figures.append(name)
        from ..contact.grasp_output import grasp_figure

        plots.save_figure(grasp_figure(held.grasp), tmp / "grasp.png")
        figures.append("grasp.png")
        figures += [p.name for p in write_report(cmp, tmp) if p.suffix == ".png"]
        save_actuator(d.augmented, tmp / "actuator_augmented.toml", comment=f"usba-ctrl demo: effect {d.effect}")
        write_text_atomic(tmp / "discover.md", discovery_report(d, log, figures))
        if args.record:
            from ..output.recording import log_predictions

            log_predictions(relocate(args.record, report, tmp), "demo", log,
                            {"base": d.predictions_before, "augmented": d.predictions_after}, d.augmented)
            summary["recording"] = args.record
        summary["report"] = str(report / "demo.md")
        summary["elapsed_s"] = time.perf_counter() - t0
        write_text_atomic(tmp / "demo.md", _markdown(summary, figures))
    if args.json:
        emit_json(summary)
    else:
        print(_table(summary, d.effect))
    return 0


def _table(s: dict, effect: str) -> str:
    i = s["identify"]
    lines = ["", "usba-ctrl demo: the paper's study on " + s["log"], "",
             f"  identification (paper)  EI {i['paper']['ei_nm2']:.4g} N·m²  EA {i['paper']['ea_n']:.4g} N  "
             f"endpoint error {i['paper']['endpoint_error_mm']:.2f} mm {_rows(i['paper'], 'endpoint_error_mm')}",
             f"  identification (full)   EI {i['full']['ei_nm2']:.4g} N·m²  EA {i['full']['ea_n']:.4g} N",
             "", "  prediction error per sweep (tip mm for free sweeps, force N for contact sweeps):"]
    lines += [f"    {k:40s} {v:9.3f} over {s['predict_rows'][k]} rows, {s['predict_left_out'][k]} left out"
              for k, v in s["predict"].items()]
    inv = s["inverse"]
    lines += ["", f"  inverse: {inv['force_n']:.4g} N at {inv['pressure_kpa']:.4f} kPa "
                  f"(dF/dP {inv['dforce_dp_n_per_kpa']:.4g} N/kPa)"]
    g = s["grasp"]
    lines += [f"  grasp: {g['target_hold_n']:g} N x {g['safety']:g} held at {g['pressure_kpa']:.3f} kPa "
              f"({g['fingers']} fingers on {g['base_radius_mm']:g} mm, {g['object']} mm; holding "
              f"{g['holding_force_n']:.3g} N; largest contact {g['max_contact_force_n']:.3g} N carrying its "
              f"weight in water ({g['object_weight_n']:g} N), {g['contact_force_holding_n']:.3g} N holding the target)"]
    dd = s["discover"]
    params = ", ".join(f"{k} = {v:.4g}" for k, v in dd["params"].items())
    lines += ["", f"  discover: effect {effect} {params}",
              f"    tip error {dd['error_before_mm']:.2f} mm {_rows(dd, 'error_before_mm')} -> "
              f"{dd['error_after_mm']:.2f} mm {_rows(dd, 'error_after_mm')}",
              f"    force error {dd['force_error_before_n']:.4f} N {_rows(dd, 'force_error_before_n')} -> "
              f"{dd['force_error_after_n']:.4f} N {_rows(dd, 'force_error_after_n')}"]
    lines += ["", "  compare (mean tip error mm, mean force error N):"]
    lines += [f"    {k:28s} {v['tip_error_mm']:9.2f} ({v['tip_error_rows']} rows, {v['tip_error_left_out']} left out) "
              f"{v['force_error_n']:9.4f} ({v['force_error_rows']} rows, {v['force_error_left_out']} left out)"
              for k, v in s["compare"].items()]
    lines += [f"    {s['compare_note']}"] if s.get("compare_note") else []
    lines += ["", f"  report {s['report']}" + (f", recording {s['recording']}" if "recording" in s else ""),
              f"  {s['elapsed_s']:.1f} s"]
    return "\n".join(lines)


def _markdown(s: dict, figures: list[str]) -> str:
    out = ["# usba-ctrl demo", "", "```", _table(s, s["discover"]["effect"]).strip(), "```", ""]
    out += [f"![{f}]({f})" for f in figures]
    return "\n".join(out) + "\n"

