"""``usba-ctrl inverse``: the pressure for one target, or a pressure table for a controller.

Exactly one target: ``--target-y-mm``; ``--target-angle-deg``; ``--target-x-mm`` with
``--target-y-mm`` (the closest approach, least squares); or ``--target-force-n`` with
``--contact-dy-mm`` (the grip force on a plane). The answer is the smallest pressure in
``[0, p_max]`` at which the loading path reaches the target (docs/solvers.md, docs/cli.md). With ``--table
OUT.csv`` instead, the loading path is tabulated from 0 to ``p_max`` (pressure → tip, and with
``--contact-dy-mm`` pressure → grip force, with the exact contact-onset row).
"""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING

from ..errors import UsageError
from .common import (
    actuator_from_args,
    add_actuator_options,
    add_log_option,
    emit_json,
    finite_float,
    log_path,
    nonnegative_float,
    positive_float,
    run_summary,
)
from .solve import add_condition_options, condition_from_args

if TYPE_CHECKING:
    from ..solvers.inverse import InverseResult

MAX_TABLE_ROWS = 100_000  # a table this long is already far finer than any gauge

HELP = "the smallest pressure reaching a target tip height, angle, position or grip force (or a pressure table)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    t = p.add_argument_group("target (exactly one)")
    t.add_argument("--target-y-mm", type=finite_float, metavar="Y", help="tip height [mm] (with --target-x-mm: a tip position)")
    t.add_argument("--target-x-mm", type=finite_float, metavar="X", help="tip x [mm], with --target-y-mm: the closest approach")
    t.add_argument("--target-angle-deg", type=finite_float, metavar="A", help="tip angle [deg]")
    t.add_argument("--target-force-n", type=nonnegative_float, metavar="F",
                   help="grip force on the plane --contact-dy-mm [N] (0: the contact onset)")
    p.add_argument("--contact-dy-mm", type=finite_float, metavar="D", help="frictionless plane y = D [mm] (for --target-force-n or --table)")
    add_condition_options(p, pressure_required=False)
    p.add_argument("--p-max-kpa", type=positive_float, metavar="P",
                   help="highest pressure [kPa] (default: the actuator file's p_max_kpa, else 30)")
    p.add_argument("--table", metavar="OUT.csv",
                   help="instead of a target: write the pressure → tip (and grip force) table from 0 to p_max")
    p.add_argument("--table-step-kpa", type=positive_float, default=0.5, metavar="DP", help="table pressure step [kPa] (default 0.5)")
    add_actuator_options(p)
    add_log_option(p, "inverse")


def target_kind(args: argparse.Namespace) -> str | None:
    """The target the options name (``None`` for ``--table``); a conflict or a gap is a :class:`UsageError`."""
    given = [name for name in ("target_y_mm", "target_x_mm", "target_angle_deg", "target_force_n")
             if getattr(args, name) is not None]
    flags = ", ".join("--" + g.replace("_", "-") for g in given)
    if args.table is not None:
        if given:
            raise UsageError(f"--table tabulates the loading path: it takes no target (got {flags})")
        return None
    if not given:
        raise UsageError("give one target: --target-y-mm, --target-angle-deg, --target-x-mm with --target-y-mm, "
                         "or --target-force-n with --contact-dy-mm (or --table OUT.csv)")
    if set(given) == {"target_x_mm", "target_y_mm"}:
        kind = "tip_xy"
    elif given == ["target_x_mm"]:
        raise UsageError("--target-x-mm needs --target-y-mm (a tip position)")
    elif len(given) > 1:
        raise UsageError(f"conflicting targets {flags}: give exactly one")
    else:
        kind = {"target_y_mm": "tip_y", "target_angle_deg": "tip_angle", "target_force_n": "force"}[given[0]]
    if kind == "force" and args.contact_dy_mm is None:
        raise UsageError("--target-force-n needs --contact-dy-mm (the plane the tip presses on)")
    if kind != "force" and args.contact_dy_mm is not None:
        raise UsageError("--contact-dy-mm goes with --target-force-n or --table; tip targets are end-free")
    return kind


def summary(res: InverseResult) -> dict[str, object]:
    """The JSON object of ``inverse --json`` for one target: the answer (``InverseResult.summary``),
    then the formulation, whether the state converged and its notes."""
    out = res.summary()
    out.update(method="rod", converged=res.achieved.converged)
    if res.achieved.notes:
        out["notes"] = list(res.achieved.notes)
    return out


def run(args: argparse.Namespace) -> int:
    from ..solvers.inverse import inverse_force, inverse_tip_angle, inverse_tip_xy, inverse_tip_y

    kind = target_kind(args)
    if args.method != "rod":
        raise UsageError("inverse solves on the rod formulation: --method elliptic is not supported")
    act = actuator_from_args(args)
    cond = condition_from_args(args, 0.0, args.contact_dy_mm)
    kw = dict(load=cond.load, load_dir=cond.load_dir, gravity_dir=cond.gravity_dir,
              p_max=None if args.p_max_kpa is None else args.p_max_kpa * 1e3)
    if kind is None:
        if args.record is not None:
            raise UsageError("--log records one inverse solve: it does not go with --table")
        return _table(args, act, cond, kw)
    if kind == "tip_y":
        res = inverse_tip_y(act, args.target_y_mm * 1e-3, **kw)
    elif kind == "tip_angle":
        res = inverse_tip_angle(act, math.radians(args.target_angle_deg), **kw)
    elif kind == "tip_xy":
        res = inverse_tip_xy(act, args.target_x_mm * 1e-3, args.target_y_mm * 1e-3, **kw)
    else:
        res = inverse_force(act, args.target_force_n, cond.contact_dy, **kw)
    path = log_path(args, "inverse")
    out = summary(res)
    if path is not None:
        from ..output.recording import log_equilibria

        log_equilibria(path, "inverse", {"model": [res.achieved]}, act=act, summary=run_summary(args, summary(res)))
        out["recording"] = str(path)
    if args.json:
        emit_json(out)
    else:
        _print(res, args)
        if path is not None:
            print(f"  wrote recording {path}")
    return 0


def _print(res: InverseResult, args: argparse.Namespace) -> None:
    if res.target == "tip_y":
        target = f"tip y = {args.target_y_mm:g} mm"
    elif res.target == "tip_angle":
        target = f"tip angle = {args.target_angle_deg:g} deg"
    elif res.target == "tip_xy":
        target = f"tip at ({args.target_x_mm:g}, {args.target_y_mm:g}) mm (closest approach)"
    else:
        target = f"grip force {args.target_force_n:g} N on the plane y = {args.contact_dy_mm:g} mm"
    print(f"target {target}, p_max {res.p_max / 1e3:g} kPa")
    print(f"  {'pressure_kpa':26s} {res.pressure / 1e3:.9g}")
    if res.other_pressures:
        others = ", ".join(f"{p / 1e3:.6g}" for p in res.other_pressures)
        print(f"  {'other_pressures_kpa':26s} {others}")
    for k, v in res.summary().items():
        if k in ("target", "pressure_kpa", "other_pressures_kpa", "p_max_kpa"):
            continue
        print(f"  {k:26s} {v:.6g}" if isinstance(v, float) else f"  {k:26s} {v}")
    for n in res.achieved.notes:
        print(f"  note: {n}")


def _table(args: argparse.Namespace, act, cond, kw) -> int:
    from ..contact.body import contact_onset
    from ..output.atomic import write_text_atomic
    from ..solvers.pressure_table import pressure_table, table_csv

    p_max = act.p_max_or_default if kw["p_max"] is None else kw["p_max"]
    step = args.table_step_kpa * 1e3
    if p_max / step > MAX_TABLE_ROWS:
        raise UsageError(f"--table-step-kpa {args.table_step_kpa:g} gives {p_max / step:.3g} rows up to "
                         f"{p_max / 1e3:g} kPa; at most {MAX_TABLE_ROWS} (a larger step)")
    n = int(math.floor(p_max / step + 1e-9))
    pressures = [k * step for k in range(n + 1)]
    if pressures[-1] < p_max:
        pressures.append(p_max)
    rows = pressure_table(act, pressures, cond.contact_dy, **kw)
    write_text_atomic(args.table, table_csv(rows))
    onset = None
    if cond.contact_dy is not None:
        onset = next((r["pressure_kpa"] for r in rows if r.get("event") == "contact_onset"), None)
        if onset is None:  # tell the caller why there is no onset row
            p_on = contact_onset(act, cond, kw["p_max"])
            onset = None if p_on is None else p_on / 1e3
    end = next((r["pressure_kpa"] for r in rows if r.get("event") == "branch_end"), None)
    out = {"table": str(args.table), "rows": len(rows), "columns": list(rows[0]) if rows else [],
           "p_max_kpa": p_max / 1e3, "pressure_step_kpa": args.table_step_kpa}
    if cond.contact_dy is not None:
        out["contact_dy_mm"] = cond.contact_dy * 1e3
        out["contact_onset_kpa"] = onset
        out["contact_branch_end_kpa"] = end
        forces = [r["force_n"] for r in rows]
        out["max_force_n"] = float(max(forces)) if forces else 0.0
    if args.json:
        emit_json(out)
    else:
        print(f"wrote {len(rows)} rows to {args.table} (0 to {p_max / 1e3:g} kPa)")
        if cond.contact_dy is not None:
            print(f"  contact onset: {'none below p_max' if onset is None else f'{onset:.9g} kPa'}")
            if end is not None:
                print(f"  the contact branch ends at {end:.9g} kPa (max grip force {out['max_force_n']:.6g} N)")
    return 0
