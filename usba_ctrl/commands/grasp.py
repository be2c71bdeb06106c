"""``usba-ctrl grasp``: a multi-finger grasp of a sphere or a cylinder (docs/grasping.md).

Forward (``--pressure-kpa``): every finger's state, its contacts and the holding force. Inverse
(``--target-hold-n``): the smallest pressure whose holding force reaches the target times
``--safety``, within ``--max-contact-n``; exit 3 if the contact limit comes first. ``--table``
tabulates holding and contact forces against pressure for one or more object sizes.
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
    progress,
    run_summary,
)

if TYPE_CHECKING:
    from ..contact.grasp import Grasp, GraspObject, GraspPressure, Gripper

HELP = "a multi-finger grasp of a sphere or cylinder: holding force at a pressure, or the pressure for a safe hold"
DEFAULT_OBJECT = "sphere:75"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--fingers", type=int, default=3, metavar="N", help="identical fingers (default 3)")
    p.add_argument("--base-radius-mm", type=positive_float, default=100.0, metavar="B",
                   help="radius of the fingers' clamps around the axis [mm] (default 100)")
    p.add_argument("--layout", choices=("radial", "opposed"), default="radial",
                   help="fingers in planes through the axis, or an opposed pair in one plane (default radial)")
    p.add_argument("--object", dest="grasp_object", metavar="SPEC",
                   help=f"sphere:R[,DEPTH] or cylinder:R[,DEPTH] [mm]; DEPTH is the centre's depth below the base "
                        f"plane (default R: the top touches it); default {DEFAULT_OBJECT}")
    p.add_argument("--mu", type=finite_float, default=0.0, metavar="MU", help="Coulomb friction coefficient (default 0)")
    p.add_argument("--object-weight-n", type=finite_float, default=0.0, metavar="W",
                   help="the object's weight in water [N], down the axis (default 0)")
    t = p.add_argument_group("what to compute (one)")
    t.add_argument("--pressure-kpa", type=nonnegative_float, metavar="P", help="the grasp at this pressure [kPa]")
    t.add_argument("--target-hold-n", type=positive_float, metavar="H",
                   help="the smallest pressure holding H × --safety [N] beyond the weight (needs --object)")
    t.add_argument("--table", metavar="OUT.csv", help="holding and contact forces against pressure, per object size")
    p.add_argument("--safety", type=positive_float, default=1.5, metavar="S", help="safety factor on the hold (default 1.5)")
    p.add_argument("--max-contact-n", type=positive_float, metavar="F",
                   help="largest contact force allowed while holding (fragile objects) [N]")
    p.add_argument("--p-max-kpa", type=positive_float, metavar="P",
                   help="highest pressure [kPa] (default: the actuator file's p_max_kpa, else 30)")
    p.add_argument("--radii-mm", metavar="R1,R2,...", help="object radii for --table [mm] (default: the object's)")
    p.add_argument("--table-step-kpa", type=positive_float, default=2.0, metavar="DP",
                   help="--table pressure step [kPa] (default 2)")
    p.add_argument("--finger-contact", choices=("on", "off"), default="on",
                   help="on: neighbouring fingers meet near the axis and press on each other (default); "
                        "off: they pass each other (interleaved fingers)")
    p.add_argument("--nodes", type=int, default=60, metavar="N",
                   help="contact nodes per finger (default 60; the holding force converges at first order, "
                        "docs/grasping.md)")
    p.add_argument("--plot", metavar="OUT.png", help="draw the grasp and its pull test")
    add_actuator_options(p)
    add_log_option(p, "grasp")


def parse_grasp_object(text: str) -> GraspObject:
    """``sphere:R[,DEPTH]`` or ``cylinder:R[,DEPTH]`` (mm) in SI; a :class:`UsageError` otherwise."""
    from ..contact.grasp import Cylinder, Sphere
    from ..contact.objects import spec_numbers

    kind, vals = spec_numbers(text, {"sphere": (1, 2), "cylinder": (1, 2)}, "sphere:R[,DEPTH] or cylinder:R[,DEPTH] (mm)")
    cls = Sphere if kind == "sphere" else Cylinder
    return cls(vals[0] * 1e-3, vals[1] * 1e-3 if len(vals) == 2 else None)


def _setup(args: argparse.Namespace) -> tuple[Gripper, GraspObject]:
    from ..contact.grasp import Gripper, check

    modes = [m for m, v in (("--pressure-kpa", args.pressure_kpa), ("--target-hold-n", args.target_hold_n),
                            ("--table", args.table)) if v is not None]
    if len(modes) != 1:
        raise UsageError("give one of --pressure-kpa, --target-hold-n or --table" if not modes else
                         f"conflicting {', '.join(modes)}: give one")
    if args.target_hold_n is not None and args.grasp_object is None:
        raise UsageError("--target-hold-n needs --object: the pressure for a safe grasp depends on the object")
    if args.target_hold_n is None and args.max_contact_n is not None:
        raise UsageError("--max-contact-n limits the inverse: it goes with --target-hold-n")
    if args.radii_mm is not None and args.table is None:
        raise UsageError("--radii-mm goes with --table")
    if args.plot is not None and args.table is not None:
        raise UsageError("--plot draws one grasp: it goes with --pressure-kpa or --target-hold-n, not --table")
    if not 10 <= args.nodes <= 400:
        raise UsageError(f"--nodes {args.nodes}: choose 10 to 400")
    gripper = Gripper(args.fingers, args.base_radius_mm * 1e-3, args.layout, actuator_from_args(args),
                      finger_contact=args.finger_contact == "on")
    obj = parse_grasp_object(args.grasp_object or DEFAULT_OBJECT)
    check(gripper, obj, args.mu, args.object_weight_n)
    return gripper, obj


def summary(result: Grasp | GraspPressure, *, hold: float | None = None, safety: float | None = None
            ) -> dict[str, object]:
    """The JSON object of ``grasp --json`` for a grasp at a pressure, or for the inverse's answer
    (asked for ``hold`` [N] beyond the weight times ``safety``); ``run`` adds the paths it wrote.
    With friction, the holding force without it is solved here."""
    from ..contact.grasp import GraspPressure, with_friction_and_without

    if isinstance(result, GraspPressure):
        g = result.grasp
        out = g.summary()
        out.update(target_hold_n=hold, safety=safety, required_hold_n=result.target,
                   contact_force_holding_n=g.contact_force_at(g.weight + result.target),
                   evaluations=len(result.evaluated))
    else:
        g = result
        out = g.summary()
    with_mu, without = with_friction_and_without(g)
    out.update(holding_force_with_friction_n=with_mu, holding_force_without_friction_n=without,
               object=_describe(g.obj), layout=g.gripper.layout, base_radius_mm=g.gripper.base_radius * 1e3)
    return out


def run(args: argparse.Namespace) -> int:
    from ..contact.grasp import check_pressure, grasp, grasp_pressure

    gripper, obj = _setup(args)
    p_max = None if args.p_max_kpa is None else args.p_max_kpa * 1e3
    if args.table is not None:
        return _table(args, gripper, obj, p_max)
    quiet = args.json
    if args.pressure_kpa is not None:
        if p_max is not None and args.pressure_kpa * 1e3 > p_max:
            raise UsageError(f"--pressure-kpa {args.pressure_kpa:g} is above --p-max-kpa {args.p_max_kpa:g}")
        check_pressure(gripper, args.pressure_kpa * 1e3)
        progress(f"grasp at {args.pressure_kpa:g} kPa: closing the fingers, then the pull test", quiet)
        g = grasp(args.pressure_kpa * 1e3, gripper, obj, mu=args.mu, weight=args.object_weight_n, n_nodes=args.nodes)
        out = summary(g)
    else:
        res = grasp_pressure(args.target_hold_n, gripper, obj, safety=args.safety, max_contact=args.max_contact_n,
                             mu=args.mu, weight=args.object_weight_n, p_max=p_max, n_nodes=args.nodes,
                             progress=lambda m: progress(m, quiet))
        g = res.grasp
        out = summary(res, hold=args.target_hold_n, safety=args.safety)
    path = log_path(args, "grasp")
    if path is not None:
        from .grasp_output import log_grasps

        log_grasps(path, [g], summary=run_summary(args, {k: v for k, v in out.items() if k != "fingers"}))
        out["recording"] = str(path)
    if args.plot:
        from ..output.plots import save_figure
        from .grasp_output import grasp_figure

        save_figure(grasp_figure(g), args.plot)
        out["plot"] = str(args.plot)
    if args.json:
        emit_json(out)
    else:
        _print(out, g)
    return 0


def _describe(obj) -> str:
    from ..contact.grasp import centre_depth

    return f"{obj.kind}:{obj.r * 1e3:g},{centre_depth(obj) * 1e3:g}"


def _print(out: dict, g: Grasp) -> None:
    print(f"{g.gripper.fingers} fingers ({g.gripper.layout}, base radius {g.gripper.base_radius * 1e3:g} mm) "
          f"on {out['object']} mm, mu {g.mu:g}, weight {g.weight:g} N")
    for k in ("pressure_kpa", "holding_force_n", "holding_force_with_friction_n", "holding_force_without_friction_n",
              "max_contact_force_n", "max_resistance_n", "required_hold_n", "contact_force_holding_n", "holds_weight",
              "held_by", "fingers_pressed"):
        if k in out:
            v = out[k]
            print(f"  {k:34s} {v:.6g}" if isinstance(v, float) else f"  {k:34s} {v}")
    finger = out["fingers"][0]
    if not finger["contacts"]:
        print("  each finger: no contact at rest (the object is caught when pulled)")
    for ct in finger["contacts"]:
        print(f"  each finger: {ct['kind']} contact with the {ct['with']} at s {ct['s_mm']:.4g} mm, "
              f"normal {ct['normal_force_n']:.4g} N, "
              f"tangential {ct['tangential_force_n']:.3g} N")
    for n in out["notes"]:
        print(f"  note: {n}")
    for k in ("plot", "recording"):
        if k in out:
            print(f"  wrote {k} {out[k]}")


def _table(args: argparse.Namespace, gripper: Gripper, obj: GraspObject, p_max: float | None) -> int:
    from dataclasses import replace

    from ..contact.grasp import check
    from ..output.atomic import write_text_atomic
    from .grasp_output import grasp_table, table_csv

    radii = [obj.r]
    if args.radii_mm is not None:
        try:
            radii = [float(v) * 1e-3 for v in args.radii_mm.split(",")]
        except ValueError:
            raise UsageError(f"--radii-mm {args.radii_mm!r}: expected numbers separated by commas") from None
    objects = [replace(obj, r=r) for r in radii]
    for o in objects:
        check(gripper, o, args.mu, args.object_weight_n)
    top = gripper.actuator.p_max_or_default if p_max is None else p_max
    step = args.table_step_kpa * 1e3
    n = int(math.floor(top / step + 1e-9))
    if n > 200:
        raise UsageError(f"--table-step-kpa {args.table_step_kpa:g} gives {n} pressures per size; at most 200")
    pressures = [k * step for k in range(1, n + 1)] + ([top] if n * step < top else [])
    rows, grasps = grasp_table(gripper, objects, pressures, mu=args.mu, weight=args.object_weight_n, n_nodes=args.nodes,
                               progress=lambda m: progress(m, args.json))
    write_text_atomic(args.table, table_csv(rows))
    path = log_path(args, "grasp")
    out = {"table": str(args.table), "rows": len(rows), "columns": list(rows[0]) if rows else [],
           "radii_mm": [r * 1e3 for r in radii], "pressures_kpa": [p / 1e3 for p in pressures]}
    if path is not None:
        from .grasp_output import log_grasps

        log_grasps(path, grasps, summary=run_summary(args, {k: v for k, v in out.items() if k != "columns"}))
        out["recording"] = str(path)
    if args.json:
        emit_json(out)
    else:
        print(f"wrote {len(rows)} rows to {args.table} ({len(radii)} sizes × {len(pressures)} pressures)")
        if path is not None:
            print(f"wrote recording {path}")
    return 0
