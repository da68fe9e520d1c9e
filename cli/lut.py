"""``twsbr lut``: compile a controller into the fixed-point lookup table the firmware runs."""

from __future__ import annotations

import argparse
import sys

from twsbr.cli.common import emit_json, progress

__all__ = ["HELP", "add_arguments", "run"]

HELP = "compile a fuzzy controller into the int16 lookup table and fixed-point constants (lut.json)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("controller", help="controller file (from `twsbr fuzzy new` or `twsbr tune`)")
    parser.add_argument("--max-error", type=float, default=0.01, metavar="FRAC",
                        help="max table error as a fraction of the output full scale (default 0.01)")
    parser.add_argument("--budget", type=int, default=8192, metavar="BYTES",
                        help="flash budget for table, breakpoints and reciprocals (default 8192)")
    parser.add_argument("--grid", choices=("uniform", "aligned", "optimized"), default="optimized",
                        help="breakpoint placement (default optimized)")
    parser.add_argument("--size", type=int, metavar="N", help="force an N x N table instead of searching")
    parser.add_argument("--origin-step", type=float, metavar="COUNTS",
                        help="halve the table cells at the origin until the output moves at most this much per "
                             "interpolation-fraction LSB (default 1/16 = 0.0625; 0: off)")
    parser.add_argument("--best-effort", action="store_true",
                        help="write the best table even if it misses --max-error")
    parser.add_argument("-o", "--output", required=True, help="lookup-table file to write (lut.json)")
    parser.add_argument("--plot", metavar="PNG", help="also write a heat map of the table error")
    parser.add_argument("--json", action="store_true", help="print the compile report as one JSON document")


def run(args: argparse.Namespace) -> int:
    from twsbr.fuzzy.description import load_controller
    from twsbr.fuzzy.fixed_point import (
        OMEGA_LSB_RAD_S,
        SPEED_LSB_M_S,
        THETA_LSB_RAD,
        FixedPointProgram,
        save_program,
    )
    from twsbr.fuzzy.lut import compile_lut
    from twsbr.fuzzy.lut_grid import ORIGIN_STEP

    desc = load_controller(args.controller)
    progress(f"compiling {args.controller} ({desc.fis.kind}, grid {args.grid}, budget {args.budget} bytes)")
    lut, rep = compile_lut(desc, max_error=args.max_error, budget=args.budget, grid=args.grid, size=args.size,
                           origin_step=ORIGIN_STEP if args.origin_step is None else args.origin_step)
    program = FixedPointProgram.from_description(desc, lut)
    ok = rep.met or args.best_effort or args.size is not None
    if ok:
        save_program(args.output, program)
        if args.plot:
            from twsbr.fuzzy.plot import plot_lut_error

            plot_lut_error(desc, lut, args.plot)
    doc = {"output": args.output if ok else None, "plot": args.plot if ok else None, **rep.to_dict(),
           "lsb": {"TWSBR_THETA_LSB_RAD": THETA_LSB_RAD, "TWSBR_OMEGA_LSB_RAD_S": OMEGA_LSB_RAD_S,
                   "TWSBR_SPEED_LSB_M_S": SPEED_LSB_M_S},
           "effective_gains": program.effective_gains()}
    if args.json:
        emit_json(doc)
    else:
        print(f"{'wrote ' + args.output if ok else 'nothing written'}: {rep.shape[0]}x{rep.shape[1]} {rep.grid} "
              f"table, {rep.bytes} bytes (budget {rep.budget})")
        print(f"  max error {rep.max_error * 100:.3f} % of full scale ({rep.max_error_counts:.3f} counts, "
              f"{rep.max_error_lsb:.1f} LSB), mean {rep.mean_error * 100:.4f} %; target {rep.target * 100:g} % "
              f"{'met' if rep.met else 'NOT met'}" + (" (exactly bilinear: exact table)" if rep.exact else ""))
        print(f"  fixed-point lookup: max {rep.fixed_max_error_counts:.3f} counts, mean "
              f"{rep.fixed_mean_error_counts:.4f} counts; checked on {rep.check_points} points; "
              f"{rep.seconds:.1f} s ({rep.solver})")
    if not ok:
        print(f"twsbr lut: error: cannot meet --max-error {args.max_error:g} within --budget {args.budget} bytes "
              f"with the {args.grid} grid (best {rep.max_error * 100:.3f} % at {rep.shape[0]}x{rep.shape[1]}); "
              f"raise the budget, try --grid optimized, or use --best-effort", file=sys.stderr)
        return 1
    return 0
