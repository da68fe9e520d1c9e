"""``twsbr report OUTDIR``: one offline HTML page of a whole run."""

from __future__ import annotations

import argparse

from twsbr.cli.common import emit_json, progress

__all__ = ["HELP", "add_arguments", "run"]

HELP = "write the HTML report (log quality, identification, tuned controller, comparison, firmware) of an output folder"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("outdir", metavar="OUTDIR",
                        help="folder with the artifacts of a run (model.json, controller.json, lut.json, firmware/)")
    parser.add_argument("--log", action="append", metavar="LOG",
                        help="the identification log(s) (default: those named in model.json)")
    parser.add_argument("--json", action="store_true", help="print one JSON document")


def run(args: argparse.Namespace) -> int:
    from twsbr.report import build_report

    summary = build_report(args.outdir, logs=args.log, progress=progress)
    if args.json:
        emit_json(summary)
    else:
        print(summary["index"])
    return 0
