"""``usba-ctrl solve``: one static state (free, in contact with a plane, or among ``--object`` objects)."""

from __future__ import annotations

import argparse
import math
from typing import TYPE_CHECKING

from ..errors import UsageError
from .common import (
    METHODS,
    actuator_from_args,
    add_actuator_options,
    add_log_option,
    emit_json,
    finite_float,
    log_path,
    nonnegative_float,
    run_summary,
)

if TYPE_CHECKING:
    from ..contact.body import ContactEquilibrium
    from ..contact.objects import Object
    from ..model.actuator import Actuator
    from ..model.equilibrium import Condition, Equilibrium

HELP = "solve the shape, tip pose and contact force at one pressure"


def add_condition_options(p: argparse.ArgumentParser, pressure_required: bool = True) -> None:
    """Pressure, tip load, contact plane, gravity and method options (CLI units)."""
    if pressure_required:
        p.add_argument("--pressure-kpa", type=nonnegative_float, required=True, metavar="P", help="driving pressure [kPa]")
    p.add_argument("--load-n", type=nonnegative_float, default=0.0, metavar="F", help="tip dead load [N] (default 0)")
    p.add_argument("--load-dir-deg", type=finite_float, default=-90.0, metavar="PSI",
                   help="load direction, counter-clockwise from +x [deg] (default -90: hanging)")
    p.add_argument("--gravity-dir-deg", type=finite_float, default=-90.0, metavar="G",
                   help="in-plane gravity direction for self_weight [deg] (default -90)")
    p.add_argument("--method", choices=METHODS, default="rod", help="formulation (default rod)")


def condition_from_args(args: argparse.Namespace, pressure_pa: float, contact_dy_mm: float | None) -> Condition:
    """The SI :class:`Condition` of the CLI options."""
    from ..model.equilibrium import Condition

    return Condition(
        pressure=pressure_pa,
        load=args.load_n,
        load_dir=math.radians(args.load_dir_deg),
        contact_dy=None if contact_dy_mm is None else contact_dy_mm * 1e-3,
        gravity_dir=math.radians(args.gravity_dir_deg),
    )


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_condition_options(p)
    p.add_argument("--contact-dy-mm", type=finite_float, metavar="D", help="frictionless plane y = D [mm] the tip presses on")
    p.add_argument("--object", action="append", default=[], metavar="SPEC",
                   help="rigid object touched anywhere on the body: disc:XC,YC,R or plane:X,Y,ANGLE_DEG "
                        "(mm, deg; repeatable; with it --contact-dy-mm D is plane:0,D,0); adds 'contacts'")
    p.add_argument("--mu", type=finite_float, default=0.0, metavar="MU",
                   help="Coulomb friction coefficient at the --object contacts (default 0: frictionless)")
    p.add_argument("--cold", action="store_true",
                   help="solve the elliptic form cold, with the paper's PSO start then a refinement, instead of "
                        "following the loading path (tip loads only; where several equilibria exist it may find "
                        "another one)")
    p.add_argument("--refine", choices=("newton", "ipopt"), default="newton",
                   help="the cold solve's refinement: Newton, with IPOPT where it fails (default), or the paper's "
                        "IPOPT")
    p.add_argument("--shape", action="store_true", help="include the neutral-axis curve (x_mm, y_mm) in the output")
    add_actuator_options(p)
    add_log_option(p, "solve")


def summary(eq: Equilibrium | ContactEquilibrium, *, shape: bool = False) -> dict[str, object]:
    """The JSON object of ``solve --json``: the state's keys and how it was solved, with ``shape``
    the neutral axis; a state among ``--object`` objects adds ``contacts``, ``objects`` and ``mu``."""
    from ..model.equilibrium import Equilibrium

    out: dict[str, object] = dict(eq.summary())
    if isinstance(eq, Equilibrium):
        out.update(method=eq.method, iterations=eq.iterations, residual=eq.residual, converged=eq.converged)
    else:
        out.update(method=eq.method, iterations=eq.iterations, residual=eq.residual, converged=True,
                   objects=[o.describe() for o in eq.objects], mu=eq.mu)
    if eq.notes:
        out["notes"] = list(eq.notes)
    if shape:
        out["shape"] = {"x_mm": (eq.x * 1e3).tolist(), "y_mm": (eq.y * 1e3).tolist()}
    return out


def print_result(eq: Equilibrium, act: Actuator) -> None:
    """A short human-readable report."""
    c = eq.condition
    print(f"pressure {c.pressure / 1e3:g} kPa, load {c.load:g} N at {math.degrees(c.load_dir):g} deg"
          + (f", plane y = {c.contact_dy * 1e3:g} mm" if c.contact_dy is not None else "")
          + f"  (EI {act.ei:g} N·m², EA {act.ea:g} N, method {eq.method})")
    for k, v in eq.summary().items():
        print(f"  {k:18s} {v:.6g}" if isinstance(v, float) else f"  {k:18s} {v}")
    for n in eq.notes:
        print(f"  note: {n}")


def run(args: argparse.Namespace) -> int:
    from ..solvers.solve import solve_condition

    act = actuator_from_args(args)
    if args.mu != 0.0 and not args.object:
        raise UsageError("--mu is the friction at --object contacts: give an --object")
    if args.object:
        return run_objects(args, act)
    cond = condition_from_args(args, args.pressure_kpa * 1e3, args.contact_dy_mm)
    if args.cold:
        from ..solvers.paper_solver import solve_cold
        from ..solvers.solve import check_method

        check_method(act, cond, "elliptic")
        eq = solve_cold(act, cond, refine=args.refine)
    else:
        eq = solve_condition(act, cond, method=args.method)
    path = log_path(args, "solve")
    out = summary(eq, shape=args.shape)
    if path is not None:
        from ..output.recording import log_equilibria

        log_equilibria(path, "solve", {"model": [eq]}, act=act, summary=run_summary(args, summary(eq)))
        out["recording"] = str(path)
    if args.json:
        emit_json(out)
    else:
        print_result(eq, act)
        if path is not None:
            print(f"  wrote recording {path}")
    return 0


def objects_from_args(args: argparse.Namespace) -> tuple[Object, ...]:
    """The ``--object`` options (and ``--contact-dy-mm D`` as ``plane:0,D,0``) in SI."""
    from ..contact.objects import HalfPlane, parse_object

    objs: list[Object] = [parse_object(t) for t in args.object]
    if args.contact_dy_mm is not None:
        objs.append(HalfPlane(0.0, args.contact_dy_mm * 1e-3, 0.0))
    return tuple(objs)


def run_objects(args: argparse.Namespace, act: Actuator) -> int:
    """``solve --object ...``: solve among the objects and print the usual keys plus ``contacts``."""
    from ..contact.body import solve_contact

    objects = objects_from_args(args)
    if args.cold:
        raise UsageError("--cold solves the tip-on-plane elliptic form only: not with --object")
    if args.method != "rod":
        raise UsageError("--object needs --method rod (the elliptic form has no body contact)")
    if getattr(args, "record", None) is not None:
        raise UsageError("--log is not available with --object yet")
    eq = solve_contact(args.pressure_kpa * 1e3, objects, args.load_n, math.radians(args.load_dir_deg),
                       math.radians(args.gravity_dir_deg), actuator=act, mu=args.mu)
    out = summary(eq, shape=args.shape)
    if args.json:
        emit_json(out)
        return 0
    print(f"pressure {args.pressure_kpa:g} kPa among {', '.join(o.describe() for o in objects)}"
          f"  (EI {act.ei:g} N·m², EA {act.ea:g} N, body contact, {eq.gaps.shape[0]} nodes, mu {args.mu:g})")
    for k, v in out.items():
        if k in ("contacts", "objects", "shape", "notes"):
            continue
        print(f"  {k:18s} {v:.6g}" if isinstance(v, float) else f"  {k:18s} {v}")
    if not eq.contacts:
        print("  no contact")
    for n in eq.notes:
        print(f"  note: {n}")
    for ct in eq.contacts:
        span = f"s {ct.s * 1e3:.4g}–{ct.s_end * 1e3:.4g} mm" if ct.s_end is not None else f"s {ct.s * 1e3:.4g} mm"
        print(f"  contact {ct.kind:4s} object {ct.obj}  {span}  at ({ct.x * 1e3:.4g}, {ct.y * 1e3:.4g}) mm  "
              f"normal {ct.normal_force:.4g} N  tangential {ct.tangential_force:.3g} N")
    return 0
