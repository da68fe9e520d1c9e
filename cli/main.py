"""Entry point: the parser with every subcommand, and error handling."""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

import twsbr
from twsbr.errors import TwsbrError

__all__ = ["COMMANDS", "build_parser", "main"]

#: Subcommand name -> module under ``twsbr.cli``, in workflow order.
COMMANDS = {
    "model": "model",
    "simulate": "simulate",
    "ports": "ports",
    "log": "log",
    "recover": "recover",
    "convert": "convert",
    "excite": "excite",
    "identify": "identify",
    "fuzzy": "fuzzy",
    "lut": "lut",
    "tune": "tune",
    "firmware": "firmware",
    "report": "report",
    "demo": "demo",
}


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line and exit 2."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message}\n")


def _load(name: str):
    return importlib.import_module(f"twsbr.cli.{COMMANDS[name]}")


def build_parser() -> argparse.ArgumentParser:
    """Build the full ``twsbr`` parser (imports every command module)."""
    parser = _Parser(
        prog="twsbr",
        description="Toolkit for two-wheeled self-balancing robots: log -> identify -> tune -> firmware.",
    )
    parser.add_argument("--version", action="version", version=f"twsbr {twsbr.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in COMMANDS:
        module = _load(name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``twsbr`` command line.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name; defaults to ``sys.argv[1:]``.

    Returns
    -------
    int
        The exit code: 0 on success, 1 on bad input or a failed step, 2 on a usage error.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "_run", None) is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("twsbr: interrupted", file=sys.stderr)
        return 130
    except TwsbrError as exc:
        print(f"twsbr {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except (OSError, ValueError) as exc:
        # Files that cannot be opened, values that cannot be parsed: the user's
        # input, not a bug, so one line and no traceback.
        print(f"twsbr {args.command}: error: {exc}", file=sys.stderr)
        return 1
