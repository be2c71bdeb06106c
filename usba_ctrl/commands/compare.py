"""``usba-ctrl compare``: the proposed model against CBT and PCC on a log (paper Figs. 13 and 18)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import UsageError
from .common import (
    actuator_from_args,
    add_actuator_options,
    add_log_option,
    emit_json,
    log_path,
    progress,
    run_summary,
)

if TYPE_CHECKING:
    from ..experiments.compare import ComparisonResult

_FIGURES = ("ei_nm2", "ea_n", "tip_error_mm", "force_error_n", "angle_error_deg")
"""A model's figures in the recording's summary."""

HELP = "compare the proposed model with classical beam theory (CBT) and constant curvature (PCC) on a log"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG.csv", help="experiment log (format: docs/log-format.md) with a zero-load horizontal sweep")
    p.add_argument("--report", metavar="DIR",
                   help="write fig13_endpoints.png, fig18_forces.png and compare.md into DIR (created if needed)")
    p.add_argument("--no-discover", action="store_true",
                   help="compare the bare proposed model: skip the discrepancy workflow that otherwise gives it "
                        "the effect missing on this log (an --actuator with effects is always used as it is)")
    add_actuator_options(p)
    p.epilog = ("Each model identifies its own EI and EA from the log's zero-load sweep in a horizontal plane; "
                "--ei-nm2 / --ea-n hold that stiffness fixed for all three models instead. "
                "Geometry comes from --actuator (default: the paper's actuator). The proposed model first gets "
                "the effect `usba-ctrl discover` names on the log, if any (10-30 s).")
    add_log_option(p, "compare")


def summary(result: ComparisonResult) -> dict[str, Any]:
    """The JSON object of ``compare --json`` (:meth:`ComparisonResult.public`)."""
    return result.public()


def run(args: argparse.Namespace) -> int:
    from ..experiments.compare import compare_models
    from ..experiments.compare_report import format_table, write_comparison_recording, write_report
    from ..experiments.logs import read_log

    act = actuator_from_args(args)
    report_dir = Path(args.report) if args.report else None
    if report_dir is not None and report_dir.exists() and not report_dir.is_dir():
        raise UsageError(f"--report {report_dir}: exists and is not a directory")
    log = read_log(args.log)
    progress(f"comparing proposed, pcc, cbt on {len(log)} rows in {len(log.sweeps())} sweeps", args.json)
    result = compare_models(act, log, fix_ei=args.ei_nm2, fix_ea=args.ea_n, discover_effects=not args.no_discover,
                            progress=lambda msg: progress(msg, args.json))
    if report_dir is not None:
        try:
            written = write_report(result, report_dir)
        except OSError as exc:
            raise UsageError(f"cannot write the report into {report_dir}: {exc.strerror or exc}") from None
        progress(f"wrote {', '.join(str(p) for p in written)}", args.json)
    path = log_path(args, "compare")
    out = summary(result)
    if path is not None:
        figures: dict[str, Any] = {"proposed_effects": out["proposed_effects"] or "none"}
        figures.update({name: {k: m[k] for k in _FIGURES if k in m} for name, m in out["models"].items()})
        try:
            written_rrd = write_comparison_recording(result, path, summary=run_summary(args, figures))
        except OSError as exc:
            raise UsageError(f"cannot write the recording {path}: {exc.strerror or exc}") from None
        out["recording"] = str(written_rrd)
    if args.json:
        emit_json(out)
        return 0
    print(format_table(result))
    if path is not None:
        print(f"wrote recording {path}")
    return 0
