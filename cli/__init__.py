"""The ``twsbr`` command line.

Each subcommand lives in its own module ``twsbr.cli.<name>`` that defines::

    HELP: str                                   # one line for ``twsbr --help``
    def add_arguments(parser) -> None           # fills an argparse parser
    def run(args) -> int                        # does the work, returns the exit code

Modules are imported only when their command runs (or when ``twsbr --help``
lists them), so a command's start-up does not pay for the others.

Conventions: results go to stdout (``--json`` prints exactly one JSON
document), logs and progress to stderr; usage errors exit 2; bad input exits 1
with a one-line message, never a traceback.
"""

from twsbr.cli.main import COMMANDS, build_parser, main

__all__ = ["main", "build_parser", "COMMANDS"]
