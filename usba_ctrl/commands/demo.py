"""``usba-ctrl demo``: the paper's study end to end on the bundled sample log (the main job)."""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

from .common import emit_json, positive_float, progress, run_summary

if TYPE_CHECKING:
    from ..contact.grasp import GraspPressure
    from ..experiments.compare import ComparisonResult
    from ..experiments.discover import Discovery
    from ..experiments.identify import FitResult
    from ..experiments.logs import ExperimentLog
    from ..experiments.paper_method import PaperResult
    from ..solvers.inverse import InverseResult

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


@dataclass(frozen=True)
class DemoResult:
    """What one demo computed and wrote: the results of its six steps on ``log`` (read from
    ``log_path``), the report folder, the recording (``None`` if none) and the run time [s].
    ``bare`` is the comparison of the proposed model without an effect, when ``comparison`` gave
    it one (else ``None``)."""

    log_path: Path
    log: ExperimentLog
    paper: PaperResult
    full: FitResult
    inverse: InverseResult
    grasp: GraspPressure
    discovery: Discovery
    comparison: ComparisonResult
    bare: ComparisonResult | None
    report: Path
    recording: str | None
    elapsed: float


# the keys of the command summaries that the demo's summary shows, in its order
_PAPER_KEYS = ("ei_nm2", "ea_n", "ei_ci95", "ea_ci95", "endpoint_error_mm", "endpoint_error_rows",
               "endpoint_error_left_out")
_FULL_KEYS = ("ei_nm2", "ea_n", "ei_ci95", "ea_ci95", "reduced_chi2")
_SOLVER_KEYS = ("method", "converged", "notes")  # how the inverse's state was solved: not shown
_GRASP_KEYS = ("target_hold_n", "safety", "pressure_kpa", "holding_force_n", "max_contact_force_n", "object_weight_n",
               "contact_force_holding_n", "held_by", "fingers_pressed", "notes")
_CANDIDATE_KEYS = ("delta_bic", "error_mm", "error_rows", "error_left_out", "converged", "error")
_ERROR_KEYS = ("tip_error_mm", "tip_error_rows", "tip_error_left_out", "force_error_n", "force_error_rows",
               "force_error_left_out")


def _pick(d: dict, keys: tuple[str, ...]) -> dict:
    return {k: d[k] for k in keys}


def _sweep_errors(sweeps: list[dict]) -> dict[str, dict[str, float]]:
    """``{"predict": {sweep: error}, "predict_rows": {sweep: rows}, "predict_left_out": {sweep: rows}}``
    from ``identify --json``'s ``sweeps``: the tip error [mm] of a free sweep, the force error [N]
    of a contact sweep."""
    out: dict[str, dict[str, float]] = {"predict": {}, "predict_rows": {}, "predict_left_out": {}}
    for sw in sweeps:
        key = "tip_error_mm" if sw["test"] == "free" else "force_error_n"
        name = key.rsplit("_", 1)[0]
        out["predict"][sw["sweep"]] = sw[key]
        out["predict_rows"][sw["sweep"]] = sw[name + "_rows"]
        out["predict_left_out"][sw["sweep"]] = sw[name + "_left_out"]
    return out


def summary(result: DemoResult) -> dict[str, object]:
    """The JSON object of ``demo --json``: each step's line, picked from the summary its own
    command prints (``identify``, ``inverse``, ``grasp``, ``discover``, ``compare --json``)."""
    from ..experiments.compare_report import effects_note
    from . import compare, discover, grasp, identify, inverse

    r = result
    out: dict[str, object] = {"log": str(r.log_path), "rows": len(r.log), "sweeps": len(r.log.sweeps())}
    paper = identify.summary(r.paper, r.log)
    out["identify"] = {"paper": _pick(paper, _PAPER_KEYS), "full": _pick(identify.summary(r.full, r.log), _FULL_KEYS)}
    out.update(_sweep_errors(paper["sweeps"]))
    out["inverse"] = {k: v for k, v in inverse.summary(r.inverse).items() if k not in _SOLVER_KEYS}
    out["grasp"] = {"fingers": 3, "base_radius_mm": 100.0, "object": "sphere:75",
                    **_pick(grasp.summary(r.grasp, hold=GRASP_HOLD_N, safety=GRASP_SAFETY), _GRASP_KEYS)}
    found = discover.summary(r.discovery)
    out["discover"] = {k: v for k, v in found.items() if k not in ("candidates", "sweeps", "reason")}
    # a candidate whose fit failed has only some of these keys
    out["discover"]["candidates"] = {k: {kk: v[kk] for kk in _CANDIDATE_KEYS if kk in v}
                                     for k, v in found["candidates"].items()}
    models = compare.summary(r.comparison)["models"]
    out["compare"] = {name: _pick(m, _ERROR_KEYS) for name, m in models.items()}
    if r.bare is not None:
        out["compare"]["proposed (no effect)"] = _pick(compare.summary(r.bare)["models"]["proposed"], _ERROR_KEYS)
    out["compare_note"] = effects_note(r.comparison)
    if r.recording:
        out["recording"] = r.recording
    out["report"] = str(r.report / "demo.md")
    out["elapsed_s"] = r.elapsed
    return out


def _rows(d: dict, key: str) -> str:
    """``"over 42 rows, 1 left out"`` for the figure ``key`` (``<name>_<unit>``) of ``d``."""
    name = key.rsplit("_", 1)[0]
    return f"over {d[name + '_rows']} rows, {d[name + '_left_out']} left out"


def run(args: argparse.Namespace) -> int:
    from ..contact.grasp import Gripper, Sphere, grasp_pressure
    from ..errors import UsageError
    from ..experiments.compare import compare_models
    from ..experiments.compare_report import write_report
    from ..experiments.discover import discover
    from ..experiments.discover_report import discovery_report
    from ..experiments.identify import fit
    from ..experiments.logs import read_log
    from ..experiments.paper_method import identify_paper
    from ..model.actuator import load_actuator, save_actuator
    from ..output import plots
    from ..output.atomic import atomic_directory, relocate, write_text_atomic
    from ..solvers.inverse import inverse_force
    from .grasp_output import grasp_figure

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

    progress(f"[1/6] identify: the paper's linear fits on {len(log.identification_rows())} zero-load rows", quiet)
    paper = identify_paper(act, log)
    progress("[1/6] identify: full least squares over every row", quiet)
    full = fit(act, log)
    identified = paper.actuator

    progress("[2/6] predict the 50 g / 100 g end-free sweeps and the contact sweeps (paper's stiffness)", quiet)
    # identify_paper has predicted every row; the errors per sweep are read from its summary

    progress(f"[3/6] inverse: pressure for {args.target_force_n:g} N on the plane y = {args.contact_dy_mm:g} mm", quiet)
    inv = inverse_force(identified, args.target_force_n, args.contact_dy_mm * 1e-3)

    progress(f"[4/6] grasp: the pressure for a {GRASP_HOLD_N:g} N hold (x{GRASP_SAFETY:g}) of a 150 mm sphere, "
             "3 fingers on a 100 mm radius", quiet)
    held = grasp_pressure(GRASP_HOLD_N, Gripper(3, 0.1, actuator=identified), Sphere(0.075), safety=GRASP_SAFETY)

    progress("[5/6] discover: which effect is missing", quiet)
    d = discover(act, log, progress=lambda m: progress("      " + m, quiet))

    progress("[6/6] compare against classical beam theory and constant curvature", quiet)
    cmp = compare_models(act, log, discovery=d, progress=lambda m: progress("      " + m, quiet))
    bare = compare_models(act, log, models=("proposed",), discover_effects=False) if cmp.proposed_effects else None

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
        plots.save_figure(grasp_figure(held.grasp), tmp / "grasp.png")
        figures.append("grasp.png")
        figures += [p.name for p in write_report(cmp, tmp) if p.suffix == ".png"]
        save_actuator(d.augmented, tmp / "actuator_augmented.toml", comment=f"usba-ctrl demo: effect {d.effect}")
        write_text_atomic(tmp / "discover.md", discovery_report(d, log, figures))
        if args.record:
            from ..experiments.discover_report import discovery_json
            from ..output.recording import log_predictions
            from .discover import FIGURES

            found = discovery_json(d)
            log_predictions(relocate(args.record, report, tmp), "demo", log,
                            {"base": d.predictions_before, "augmented": d.predictions_after}, d.augmented,
                            summary=run_summary(args, {k: found[k] for k in FIGURES if k in found}))
        out = summary(DemoResult(log_path=log_path, log=log, paper=paper, full=full, inverse=inv, grasp=held,
                                 discovery=d, comparison=cmp, bare=bare, report=report,
                                 recording=args.record or None, elapsed=time.perf_counter() - t0))
        write_text_atomic(tmp / "demo.md", _markdown(out, figures))
    if args.json:
        emit_json(out)
    else:
        print(_table(out, d.effect))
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
              f"weight in water ({g['object_weight_n']:g} N), {g['contact_force_holding_n']:.3g} N holding the target; "
              f"held by the fingers' {g['held_by']}"
              f"{', the fingers pressed together at the axis' if g['fingers_pressed'] else ''})"]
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

