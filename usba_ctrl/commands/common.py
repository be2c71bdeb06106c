"""Options every command shares, and their conversion to SI (the CLI edge).

Nothing here imports the numerical code (CasADi, numpy, scipy): building the parser must stay
cheap, so the commands import it inside ``run``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import UsageError

if TYPE_CHECKING:
    from ..model.actuator import Actuator
    from ..output.recording import RunSummary

# The choices of --method and --effect, spelled here so that the parser needs no CasADi; they are
# usba_ctrl.solvers.solve.METHODS and usba_ctrl.model.effects.EFFECT_NAMES (a test holds them equal).
METHODS: tuple[str, ...] = ("rod", "elliptic")
EFFECT_NAMES: tuple[str, ...] = ("self_weight", "base_compliance", "pressure_stiffening", "pressure_threshold",
                                 "stiffness_taper", "tip_weight")


def finite_float(text: str) -> float:
    """argparse type: a finite float."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return v


def positive_float(text: str) -> float:
    """argparse type: a finite float > 0."""
    v = finite_float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be positive: {text!r}")
    return v


def positive_int(text: str) -> int:
    """argparse type: an integer ≥ 1."""
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1: {text!r}")
    return v


def nonnegative_float(text: str) -> float:
    """argparse type: a finite float ≥ 0."""
    v = finite_float(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must not be negative: {text!r}")
    return v


def add_actuator_options(p: argparse.ArgumentParser) -> None:
    """``--actuator FILE``, ``--ei-nm2``, ``--ea-n`` and ``--json``."""
    p.add_argument("--actuator", metavar="FILE", help="actuator TOML file (default: the paper's actuator)")
    p.add_argument("--ei-nm2", type=positive_float, metavar="EI", help="bending stiffness override [N·m²]")
    p.add_argument("--ea-n", type=positive_float, metavar="EA", help="tensile stiffness override [N]")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")


def add_log_option(p: argparse.ArgumentParser, command: str) -> None:
    """``--log [RUN.rrd]``: a rerun recording (default ``logs/<command>-<timestamp>.rrd``)."""
    p.add_argument(
        "--log", dest="record", nargs="?", const="", default=None, metavar="RUN.rrd",
        help=f"write a rerun recording (default path: logs/{command}-<timestamp>.rrd)",
    )


def log_path(args: argparse.Namespace, command: str) -> Path | None:
    """The recording path asked for by ``--log``, or ``None``.

    The default name has microseconds and is created exclusively (a ``-1``, ``-2``, ... suffix if
    taken), so no run overwrites another's recording.
    """
    if args.record is None:
        return None
    if args.record == "":
        from ..output.atomic import create_new_file

        ns = time.time_ns()
        stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(ns // 1_000_000_000))
        return create_new_file("logs", f"{command}-{stamp}-{ns // 1000 % 1_000_000:06d}", ".rrd")
    return Path(args.record)


def run_summary(args: argparse.Namespace, figures: dict[str, Any] | None = None) -> RunSummary:
    """What a recording says about its run: the command, its arguments as parsed (those with a
    value: not ``None``, ``False`` or empty), and ``figures`` (the command's results, e.g. from
    the object ``--json`` prints)."""
    from ..output.recording import RunSummary

    arguments = {k: v for k, v in vars(args).items()
                 if k not in ("command", "record", "json") and not k.startswith("_")
                 and v is not None and v is not False and v != []}
    return RunSummary(command=args.command, arguments=arguments, figures=dict(figures or {}))


def actuator_from_args(args: argparse.Namespace) -> Actuator:
    """The actuator named by ``--actuator`` (else the default), with stiffness overrides."""
    from dataclasses import replace

    from ..model.actuator import DEFAULT_ACTUATOR, load_actuator

    act = DEFAULT_ACTUATOR if not getattr(args, "actuator", None) else load_actuator(args.actuator)
    if getattr(args, "ei_nm2", None) is not None:
        act = replace(act, ei=args.ei_nm2)
    if getattr(args, "ea_n", None) is not None:
        act = replace(act, ea=args.ea_n)
    return act


def emit_json(obj: dict[str, Any]) -> None:
    """Print one JSON object on stdout (NaN is not JSON: it becomes null)."""
    print(json.dumps(_clean(obj), indent=1, allow_nan=False))


def _clean(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if hasattr(v, "item") and callable(v.item):
        return _clean(v.item())
    return v


def progress(msg: str, quiet: bool = False) -> None:
    """Progress output on stderr (stdout stays clean for ``--json``)."""
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


def require(cond: bool, message: str) -> None:
    """Raise :class:`UsageError` with ``message`` unless ``cond``."""
    if not cond:
        raise UsageError(message)
