"""``usba-ctrl``: argparse → the package's functions; JSON out; exit codes (docs/cli.md).

Each subcommand lives in ``usba_ctrl/commands/<name>.py`` with ``HELP``, ``add_arguments``,
``run(args) -> int`` and ``summary(result) -> dict`` (the JSON object ``--json`` prints, which the
demo also uses); those modules import the numerical code (CasADi, scipy, ...) inside ``run``, so
that ``--help`` and argument errors stay fast.

Errors become one line on stderr, never a traceback: exit 2 for bad input (a
:class:`~usba_ctrl.errors.UsageError`), 3 when no solution exists or a solver did not converge,
1 for anything else, which is a bug in usba-ctrl. ``USBA_CTRL_DEBUG=1`` in the environment adds
the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import traceback

from .errors import BranchEndError, ConvergenceError, NoSolutionError, UsageError

COMMANDS = ("solve", "predict", "inverse", "grasp", "identify", "discover", "compare", "inspect", "demo")
DEBUG_ENV = "USBA_CTRL_DEBUG"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _available() -> dict[str, object]:
    mods = {}
    for name in COMMANDS:
        try:
            mods[name] = importlib.import_module(f"usba_ctrl.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"usba_ctrl.commands.{name}":
                raise
    return mods


def build_parser() -> argparse.ArgumentParser:
    """The full ``usba-ctrl`` parser with every available subcommand."""
    parser = _Parser(prog="usba-ctrl", description="Statics, identification and control of underwater soft bending actuators.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")
    for name, mod in _available().items():
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def _debug() -> bool:
    return os.environ.get(DEBUG_ENV, "") == "1"


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``usba-ctrl`` console script."""
    args = build_parser().parse_args(argv)
    prog = f"usba-ctrl {args.command}"
    try:
        return int(args._run(args) or 0)
    except UsageError as exc:
        return _fail(prog, "error", exc, 2)
    except (NoSolutionError, BranchEndError) as exc:
        return _fail(prog, "no solution", exc, 3)
    except ConvergenceError as exc:
        return _fail(prog, "did not converge", exc, 3)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of stdout went away (e.g. `| head`): not an error of ours
        try:
            sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - keep Python's exit flush quiet
        except OSError:
            pass
        return 141
    except Exception as exc:  # anything else is a bug: say so in one line, exit 1
        return _fail(prog, "internal error (this is a bug, please report it)", exc, 1, typed=True)


def _fail(prog: str, kind: str, exc: BaseException, code: int, typed: bool = False) -> int:
    if _debug():
        traceback.print_exception(exc, file=sys.stderr)
    text = _one_line(exc)
    if typed and text != exc.__class__.__name__:
        text = f"{exc.__class__.__name__}: {text}"
    print(f"{prog}: {kind}: {text}", file=sys.stderr)
    return code


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or exc.__class__.__name__


if __name__ == "__main__":
    sys.exit(main())
