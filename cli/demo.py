"""``twsbr demo``: the whole workflow on the bundled dataset."""

from __future__ import annotations

import argparse

from twsbr.cli.common import emit_json

__all__ = ["HELP", "add_arguments", "run"]

HELP = "run the whole workflow (log -> identify -> tune -> lut -> firmware -> simavr check -> report) on a bundled dataset"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default="demo-out", metavar="DIR", help="output folder (default demo-out)")
    parser.add_argument("--dataset", default=None, metavar="NAME",
                        help="bundled dataset to identify from (default: the default dataset)")
    parser.add_argument("--budget", default="60s", help="tuning wall-time budget (default 60s)")
    parser.add_argument("--seed", type=int, default=1, help="seed of tuning and simulations (default 1)")
    parser.add_argument("--no-firmware", action="store_true",
                        help="skip building the firmware and the simavr check (no AVR toolchain)")
    parser.add_argument("--json", action="store_true", help="print one JSON document with every step's summary")


def run(args: argparse.Namespace) -> int:
    from twsbr.demo import run_demo

    summary = run_demo(args.out, dataset=args.dataset, budget=args.budget, seed=args.seed,
                       firmware=not args.no_firmware)
    if args.json:
        emit_json(summary)
    else:
        for step in summary["steps"]:
            print(f"{step['step']:<10} {step['seconds']:6.1f} s  {step['line']}")
        print(f"report: {summary['report']}")
    return 0
