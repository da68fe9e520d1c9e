"""Generate the CLI reference (``docs/cli.md``) from the parsers themselves.

Run ``python -m twsbr.cli.reference -o docs/cli.md``; a test checks that the
committed file is what this prints, so the reference cannot drift from the code.
"""

from __future__ import annotations

import argparse
import sys

from twsbr.cli.main import build_parser
from twsbr.files import atomic_write_text

__all__ = ["render_reference", "main"]


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:  # argparse has no public accessor
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _help_text(parser: argparse.ArgumentParser) -> str:
    formatter = argparse.HelpFormatter
    parser.formatter_class = lambda prog: formatter(prog, width=100, max_help_position=32)
    return parser.format_help().rstrip()


def _walk(name: str, parser: argparse.ArgumentParser, depth: int, out: list[str]) -> None:
    out += [f"{'#' * depth} `{name}`", "", "```", _help_text(parser), "```", ""]
    for sub_name, sub in _subparsers(parser).items():
        _walk(f"{name} {sub_name}", sub, depth + 1, out)


def render_reference() -> str:
    """The Markdown reference of every command and subcommand."""
    parser = build_parser()
    out = [
        "# CLI reference",
        "",
        "Generated from the parsers by `python -m twsbr.cli.reference -o docs/cli.md`; do not edit.",
        "",
        "Conventions: results go to stdout, and `--json` prints exactly one JSON document;",
        "logs and progress go to stderr. Exit codes: 0 success, 1 bad input or a failed step",
        "(one-line message), 2 usage error.",
        "",
    ]
    _walk("twsbr", parser, 2, out)
    return "\n".join(out).rstrip() + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Write the CLI reference in Markdown.")
    p.add_argument("-o", "--output", help="file to write (default: stdout)")
    args = p.parse_args(argv)
    text = render_reference()
    if args.output:
        atomic_write_text(args.output, text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
