"""``usba-ctrl predict``: the model's value for every row of a log."""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from .common import (
    METHODS,
    actuator_from_args,
    add_actuator_options,
    add_log_option,
    emit_json,
    log_path,
    progress,
    run_summary,
)

if TYPE_CHECKING:
    from ..experiments.predict import RowPrediction

HELP = "predict every row of an experiment log (sweeps followed row by row)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG.csv", help="experiment log (format: docs/log-format.md)")
    p.add_argument("--out", metavar="PRED.csv", help="write the predictions as a log-format CSV")
    p.add_argument("--method", choices=METHODS, default="rod", help="formulation (default rod)")
    add_actuator_options(p)
    add_log_option(p, "predict")


def summary(preds: Sequence[RowPrediction]) -> dict[str, object]:
    """The JSON object of ``predict --json``: every row's prediction and the mean tip and force errors."""
    from ..experiments.predict import force_error_figure, tip_error_figure

    return {"rows": [p.summary() for p in preds], **tip_error_figure(preds).public("tip_error_mm", 1e3),
            **force_error_figure(preds).public("force_error_n")}


def run(args: argparse.Namespace) -> int:
    from ..experiments.logs import read_log, write_log
    from ..experiments.predict import force_error_figure, predict_log, prediction_rows, tip_error_figure

    act = actuator_from_args(args)
    log = read_log(args.log)
    progress(f"predicting {len(log)} rows in {len(log.sweeps())} sweeps", args.json)
    preds = predict_log(act, log, args.method)
    if args.out:
        write_log(args.out, prediction_rows(preds))
    path = log_path(args, "predict")
    out = summary(preds)
    if path is not None:
        from ..output.recording import log_predictions

        figures = {k: v for k, v in out.items() if k != "rows"}
        log_predictions(path, "predict", log, {"model": preds}, act, summary=run_summary(args, figures))
        out["recording"] = str(path)
    if args.json:
        emit_json(out)
        return 0
    print(f"{'row':>4} {'test':7} {'P kPa':>7} {'tip x mm':>9} {'tip y mm':>9} {'angle deg':>9} {'force N':>8}  shape")
    for p in preds:
        r = p.row
        if not p.ok:
            print(f"{r.index:4d} {r.test:7} {r.pressure / 1e3:7.2f}  -- {p.reason}")
            continue
        e = p.result
        f = f"{e.force:8.4f}" if e.force is not None else " " * 8
        print(f"{r.index:4d} {r.test:7} {r.pressure / 1e3:7.2f} {e.tip_x * 1e3:9.3f} {e.tip_y * 1e3:9.3f} "
              f"{math.degrees(e.tip_angle):9.3f} {f}  {e.shape_type}")
    te, fe = tip_error_figure(preds), force_error_figure(preds)
    if te.rows or te.left_out:
        print(f"mean tip error over free rows with a measured tip: {te.text(1e3, '.3f', 'mm')}")
    if fe.rows or fe.left_out:
        print(f"mean contact-force error: {fe.text(1.0, '.4f', 'N')}")
    if path is not None:
        print(f"wrote recording {path}")
    return 0
