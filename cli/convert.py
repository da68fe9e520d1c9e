"""``twsbr convert``: a log (MCAP, CSV, Parquet) to the canonical table as CSV or Parquet."""

from __future__ import annotations

import argparse
import sys

from twsbr.cli.common import add_log_options, emit_json, log_options

__all__ = ["HELP", "add_arguments", "run"]

HELP = "convert a log (MCAP, CSV, Parquet) to the canonical log table as CSV or Parquet"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="RUN", help="input log: .mcap, .csv or .parquet")
    parser.add_argument("-o", "--output", required=True, metavar="OUT", help="output file: .csv or .parquet")
    add_log_options(parser)
    parser.add_argument("--json", action="store_true", help="print the result and the quality report as JSON")


def run(args: argparse.Namespace) -> int:
    from twsbr.datasets.logs import load_log, save_log
    from twsbr.errors import LogFormatError
    from pathlib import Path

    ext = Path(args.output).suffix.lower()
    if ext not in (".csv", ".parquet", ".pq"):
        raise LogFormatError(f"{args.output}: unknown output format {ext or '(no extension)'!r}; "
                             "expected .csv or .parquet")
    df = load_log(args.log, **log_options(args))
    fmt = save_log(df, args.output)
    quality = df.attrs.get("quality", {})
    for line in quality.get("problems", []):
        print(f"twsbr convert: warning: {line}", file=sys.stderr)
    if args.json:
        emit_json({"input": args.log, "output": args.output, "format": fmt, "rows": len(df),
                   "columns": list(df.columns), "quality": quality})
    else:
        print(f"{args.output}: {len(df)} rows, {len(df.columns)} columns ({fmt})")
    return 0
