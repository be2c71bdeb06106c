"""``usba-ctrl identify``: EI and EA (95 % intervals) from an experiment log, the paper's way or by a full fit."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import ConvergenceError, UsageError
from .common import (
    EFFECT_NAMES,
    actuator_from_args,
    add_actuator_options,
    add_log_option,
    emit_json,
    log_path,
    nonnegative_float,
    positive_float,
    progress,
    run_summary,
)

if TYPE_CHECKING:
    from ..experiments.identify import FitResult
    from ..experiments.logs import ExperimentLog
    from ..experiments.paper_method import PaperResult

HELP = "identify EI and EA, with 95-percent intervals, from an experiment log"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG.csv", help="experiment log (format: docs/log-format.md)")
    p.add_argument("--method", choices=("full", "paper"), default="full",
                   help="full: least squares of the rod model over every row (default); "
                        "paper: linear fits of curvature and strain on the zero-load sweep (eqs. 32-37)")
    p.add_argument("--effect", choices=EFFECT_NAMES, metavar="NAME",
                   help=f"full method: also fit this effect's parameters ({', '.join(EFFECT_NAMES)})")
    p.add_argument("--out", metavar="ACT.toml", help="write the identified actuator (atomically)")
    p.add_argument("--plot", metavar="DIR", help="write PNG figures (paper Fig. 7 style) into DIR")
    p.add_argument("--sigma-pos-mm", type=positive_float, default=1.0, metavar="S",
                   help="σ of tip positions and lengths [mm] (default 1)")
    p.add_argument("--sigma-angle-deg", type=positive_float, default=0.5, metavar="S",
                   help="σ of bend and contact angles [deg] (default 0.5)")
    p.add_argument("--sigma-force-n", type=positive_float, default=0.01, metavar="S",
                   help="σ of contact forces [N] (default 0.01)")
    p.add_argument("--gauge-kpa", type=nonnegative_float, default=0.25, metavar="H",
                   help="pressure gauge accuracy: uniform ±H [kPa] (default 0.25)")
    add_actuator_options(p)
    add_log_option(p, "identify")


def _check_out(path: str | None) -> None:
    if path is None:
        return
    out = Path(path)
    parent = out.parent if str(out.parent) else Path(".")
    if out.is_dir():
        raise UsageError(f"{out}: is a directory, not an actuator file")
    if not parent.is_dir():
        raise UsageError(f"{out}: directory {parent} does not exist")


def _errors(log: ExperimentLog, preds) -> dict[str, object]:
    from ..experiments.identify_report import error_figures, sweep_errors

    return {
        **error_figures(preds),
        "sweeps": sweep_errors(log, preds),
    }


def _paper_json(r: PaperResult, log: ExperimentLog) -> dict[str, object]:
    return {
        "method": "paper",
        "ei_nm2": r.ei, "ea_n": r.ea,
        "ei_ci95": list(r.ei_ci95), "ea_ci95": list(r.ea_ci95),
        "ei_stderr_nm2": r.ei_stderr, "ea_stderr_n": r.ea_stderr,
        "correlations": {"ei_nm2,ea_n": r.correlation},
        "rows_used": len(r.rows),
        "curvature_slope_per_m_per_kpa": r.curvature.slope * 1e3,
        "strain_slope_per_kpa": r.strain.slope * 1e3,
        **r.endpoint.public("endpoint_error_mm", 1e3),
        **_errors(log, r.predictions),
    }


def _key(name: str, effect: str | None) -> tuple[str, float]:
    from ..model.effects import get_effect

    if name == "ei":
        return "ei_nm2", 1.0
    if name == "ea":
        return "ea_n", 1.0
    p = next(p for p in get_effect(effect).params if p.symbol == name)
    return p.key, 1.0 / p.to_si


def _full_json(r: FitResult, log: ExperimentLog, start: dict[str, float] | None) -> dict[str, object]:
    from ..model.effects import to_public

    keys = {n: _key(n, r.free_effect) for n in r.names}
    out: dict[str, object] = {
        "method": "full",
        "ei_nm2": r.ei, "ea_n": r.ea,
        "ei_ci95": list(r.ci95["ei"]), "ea_ci95": list(r.ci95["ea"]),
        "ei_stderr_nm2": r.stderr["ei"], "ea_stderr_n": r.stderr["ea"],
        "correlations": {f"{keys[a][0]},{keys[b][0]}": c for (a, b), c in r.correlations().items()},
    }
    if r.free_effect is not None:
        out["effect"] = r.free_effect
        out["params"] = to_public(r.free_effect, r.effect_params)
        out["params_ci95"] = {keys[n][0]: sorted(v * keys[n][1] for v in r.ci95[n]) for n in r.names[2:]}
        out["params_stderr"] = {keys[n][0]: r.stderr[n] * abs(keys[n][1]) for n in r.names[2:]}
    out.update({
        "chi2": r.chi2, "dof": r.dof, "reduced_chi2": r.reduced_chi2, "chi2_p_value": r.p_value,
        "interval_inflation": r.inflation,
        "rows_used": r.n_rows, "residuals": r.n_data, "converged": _unconverged(r) is None,
        "optimizer_success": r.success, "weights_settled": r.settled, "evaluations": r.nfev,
        **_errors(log, r.predictions),
        "notes": list(r.notes),
    })
    if start is not None:
        out["paper_start"] = start
    return out


def summary(result: PaperResult | FitResult, log: ExperimentLog, *,
            paper_start: dict[str, float] | None = None) -> dict[str, object]:
    """The JSON object of ``identify --json`` for the paper's fit or the full fit on ``log`` (its
    errors per sweep need the log); ``paper_start`` is the full fit's start from the paper's
    method. ``run`` adds the paths of the plots and the recording it wrote."""
    from ..experiments.paper_method import PaperResult

    if isinstance(result, PaperResult):
        return _paper_json(result, log)
    return _full_json(result, log, paper_start)


def _plots(directory: str, log: ExperimentLog, act, paper: PaperResult | None, full: FitResult | None,
           quiet: bool) -> list[str]:
    from ..experiments.paper_method import paper_estimate, paper_rows
    from ..output import plots

    d = Path(directory)
    try:
        d.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{d}: cannot create the plot directory ({exc.strerror or exc.__class__.__name__})") from None
    written = []
    rows = paper_rows(log)
    if len(rows) >= 2:
        kfit, efit = paper_estimate(act, log)
        k_lines = [("paper fit", kfit.slope * 1e3)]
        e_lines = [("paper fit", efit.slope * 1e3)]
        if full is not None:
            k_lines.append(("full fit", act.a_in * act.e0 / full.ei * 1e3))  # per kPa
            e_lines.append(("full fit", act.a_in / full.ea * 1e3))
        p_kpa = kfit.x / 1e3
        fig = plots.identification_figure(p_kpa, kfit.y, efit.y, k_lines, e_lines)
        written.append(plots.save_figure(fig, d / "identify_curvature_strain.png"))
    preds = (full or paper).predictions
    fig = plots.endpoints_figure(log, preds, "endpoints: measured and estimated")
    written.append(plots.save_figure(fig, d / "identify_endpoints.png"))
    fig = plots.contact_figure(log, preds)
    if fig is not None:
        written.append(plots.save_figure(fig, d / "identify_contact.png"))
    for w in written:
        progress(f"wrote {w}", quiet)
    return [str(w) for w in written]


def _unconverged(r: FitResult) -> str | None:
    """Why the full fit has not converged (``None`` if it has): the optimiser or the reweighting."""
    if not r.success:
        return f"the least-squares optimiser stopped without converging ({' '.join(r.message.split())})"
    if not r.settled:
        return (f"the effective-variance weights did not settle in {r.n_outer} pass(es) (reduced chi2 "
                f"{r.reduced_chi2:.3g}: the model may not fit this log; `usba-ctrl discover` names a missing effect)")
    return None


def run(args: argparse.Namespace) -> int:
    from ..experiments.identify import fit
    from ..experiments.identify_report import fit_report, paper_report
    from ..experiments.logs import read_log
    from ..experiments.noise import Sigmas
    from ..experiments.paper_method import identify_paper, paper_estimate, paper_rows
    from ..model.actuator import save_actuator

    act = actuator_from_args(args)
    _check_out(args.out)
    if args.method == "paper" and args.effect:
        raise UsageError("--effect needs --method full")
    log = read_log(args.log)
    sigmas = Sigmas(position=args.sigma_pos_mm * 1e-3, angle=math.radians(args.sigma_angle_deg),
                    force=args.sigma_force_n, gauge=args.gauge_kpa * 1e3)
    def say(msg: str) -> None:
        progress(msg, args.json)
    paper = full = None
    if args.method == "paper":
        paper = identify_paper(act, log)
        fitted = paper.actuator
        result = summary(paper, log)
        report = paper_report(paper, log)
        comment = (f"identified by usba-ctrl identify --method paper from {args.log}: "
                   f"EI 95% [{paper.ei_ci95[0]:.6g}, {paper.ei_ci95[1]:.6g}], EA 95% [{paper.ea_ci95[0]:.6g}, {paper.ea_ci95[1]:.6g}]")
    else:
        start = None
        if len(paper_rows(log)) >= 2:
            kfit, efit = paper_estimate(act, log)
            if kfit.slope > 0 and efit.slope > 0:
                start = {"ei_nm2": act.a_in * act.e0 / kfit.slope, "ea_n": act.a_in / efit.slope}
        full = fit(act, log, (args.effect,) if args.effect else (), sigmas=sigmas, progress=say)
        why = _unconverged(full) if args.out else None
        if why is not None:  # an unconverged fit is not an answer: nothing is written
            raise ConvergenceError(f"{why}; {args.out} not written")
        fitted = full.actuator
        result = summary(full, log, paper_start=start)
        report = fit_report(full, log)
        comment = (f"identified by usba-ctrl identify --method full from {args.log}: "
                   f"EI 95% [{full.ci95['ei'][0]:.6g}, {full.ci95['ei'][1]:.6g}], "
                   f"EA 95% [{full.ci95['ea'][0]:.6g}, {full.ci95['ea'][1]:.6g}], reduced chi2 {full.reduced_chi2:.3g}")
    if args.plot:
        result["plots"] = _plots(args.plot, log, act, paper, full, args.json)
    path = log_path(args, "identify")
    if path is not None:
        from ..output.recording import log_predictions

        figures = {k: v for k, v in result.items() if k not in ("sweeps", "rows", "plots")}
        log_predictions(path, "identify", log, {"identified": (full or paper).predictions}, fitted,
                        summary=run_summary(args, figures))
        result["recording"] = str(path)
    if args.out:
        save_actuator(fitted, args.out, comment)  # atomic: a failure is a one-line UsageError, nothing replaced
        progress(f"wrote {args.out}", args.json)
    if args.json:
        emit_json(result)
    else:
        print(report)
        if args.out:
            print(f"identified actuator written to {args.out}")
        if path is not None:
            print(f"wrote recording {path}")
    return 0
