"""``usba-ctrl``: argparse → the package's functions; JSON out; exit codes (DESIGN §6).

Each subcommand lives in ``usba_ctrl/commands/<name>.py`` with ``HELP``, ``add_arguments``
and ``run(args) -> int``. Errors become one line on stderr: exit 2 for bad input, 3 when no
solution exists, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .errors import BranchEndError, ConvergenceError, NoSolutionError, UsageError

COMMANDS = ("solve", "predict", "inverse", "identify", "discover", "compare", "inspect", "demo")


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


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``usba-ctrl`` console script."""
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except (UsageError, ValueError) as exc:
        print(f"usba-ctrl {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except (NoSolutionError, BranchEndError) as exc:
        print(f"usba-ctrl {args.command}: no solution: {_one_line(exc)}", file=sys.stderr)
        return 3
    except ConvergenceError as exc:
        print(f"usba-ctrl {args.command}: did not converge: {_one_line(exc)}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"usba-ctrl {args.command}: interrupted", file=sys.stderr)
        return 130


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or exc.__class__.__name__


if __name__ == "__main__":
    sys.exit(main())
