"""``usba-ctrl solve --object ...``: the body-contact solve behind the ``solve`` command."""

from __future__ import annotations

import argparse
import math

from ..errors import UsageError
from ..model.actuator import Actuator
from .objects import HalfPlane, Object, parse_object


def objects_from_args(args: argparse.Namespace) -> tuple[Object, ...]:
    """The ``--object`` options (and ``--contact-dy-mm D`` as ``plane:0,D,0``) in SI."""
    objs: list[Object] = [parse_object(t) for t in args.object]
    if args.contact_dy_mm is not None:
        objs.append(HalfPlane(0.0, args.contact_dy_mm * 1e-3, 0.0))
    return tuple(objs)


def run_objects(args: argparse.Namespace, act: Actuator) -> int:
    """Solve among the ``--object`` options and print the usual keys plus ``contacts``."""
    from ..commands.common import emit_json
    from .body import solve_contact

    objects = objects_from_args(args)
    if args.cold:
        raise UsageError("--cold solves the tip-on-plane elliptic form only: not with --object")
    if args.method != "rod":
        raise UsageError("--object needs --method rod (the elliptic form has no body contact)")
    if getattr(args, "record", None) is not None:
        raise UsageError("--log is not available with --object yet")
    eq = solve_contact(args.pressure_kpa * 1e3, objects, args.load_n, math.radians(args.load_dir_deg),
                       math.radians(args.gravity_dir_deg), actuator=act, mu=args.mu)
    out: dict[str, object] = dict(eq.summary())
    out.update(method=eq.method, iterations=eq.iterations, residual=eq.residual, converged=True,
               objects=[o.describe() for o in objects], mu=args.mu)
    if eq.notes:
        out["notes"] = list(eq.notes)
    if args.shape:
        out["shape"] = {"x_mm": (eq.x * 1e3).tolist(), "y_mm": (eq.y * 1e3).tolist()}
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
