"""``twsbr recover``: repair an MCAP file whose logger was killed."""

from __future__ import annotations

import argparse

from twsbr.cli.common import emit_json

__all__ = ["HELP", "add_arguments", "run"]

HELP = "repair an MCAP log left unfinished by a killed logger (keeps all but the last ~1 s)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="RUN.mcap", help="the damaged MCAP file")
    parser.add_argument("-o", "--output", metavar="OUT.mcap", help="write the repaired file here (default: in place)")
    parser.add_argument("--json", action="store_true", help="print the result as one JSON document")


def run(args: argparse.Namespace) -> int:
    from twsbr.datasets.mcaplog import recover_mcap

    result = recover_mcap(args.log, args.output)
    if args.json:
        emit_json(result)
    else:
        counts = ", ".join(f"{k} {v}" for k, v in sorted(result["messages"].items())) or "no messages"
        state = f"was truncated ({result['error']})" if result["truncated"] else "was complete"
        print(f"{result['output']}: {counts}; the input {state}")
    return 0
