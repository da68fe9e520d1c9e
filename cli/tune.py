"""``twsbr tune``: auto-tune the PID-like fuzzy controller on an identified model."""

from __future__ import annotations

import argparse
import math
import sys

from twsbr.cli.common import emit_json
from twsbr.errors import ParameterError

__all__ = ["HELP", "add_arguments", "run", "ProgressBar"]

HELP = "tune the fuzzy controller (gains, membership functions, rules) on an identified model"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("model", metavar="MODEL", help="model file from `twsbr identify` (model.json)")
    parser.add_argument("-o", "--output", metavar="FILE", default="controller.json",
                        help="tuned controller file (default controller.json)")
    parser.add_argument("--start", default="sugeno7x7", metavar="PRESET|FILE",
                        help="start controller: paper, pd7x7, sugeno7x7 (default) or a controller file")
    parser.add_argument("--tune", default="gains,mfs", metavar="GROUPS",
                        help="what to tune: gains, mfs, rules (comma-separated; default gains,mfs)")
    parser.add_argument("--against", default="linear,nonlinear", metavar="MODELS",
                        help="models of the global search: linear, nonlinear or both (default)")
    parser.add_argument("--robust", default=None, metavar="SPEC",
                        help='ensemble, e.g. "mass=+50%%,Ku=±20%%,ci" (default mass=+50%%,Ku=±20%%,ci=4); '
                             'q=0.9 minimizes a quantile instead of the worst case; none = nominal only')
    parser.add_argument("--scenarios", default=None, metavar="SPEC",
                        help="search scenarios, e.g. tilt=0.1,tilt=0.3,push=0.08,noise=2 (default tilt=0.1,tilt=0.3,push=0.1,noise=2)")
    parser.add_argument("--budget", default="60s", metavar="TIME",
                        help="wall-time budget of the search, e.g. 60s or 2m (default 60s)")
    parser.add_argument("--optimizer", default="de", choices=("de", "cmaes"),
                        help="optimizer of the global search (default de; the refinement is CMA-ES; "
                             "see docs/tuning.md)")
    parser.add_argument("--horizon", type=float, default=5.0, metavar="S",
                        help="simulated seconds per search run (default 5)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the search and the noise (default 1)")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="evaluate generations on a pool of N processes")
    parser.add_argument("--json", action="store_true", help="print one JSON document")
    parser.add_argument("--report", metavar="HTML", help="write the comparison report (HTML with plots)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


class ProgressBar:
    """Progress on stderr: stage, generation, best cost, elapsed and remaining time.

    On a terminal the line is redrawn in place; otherwise one line is printed
    every ``every`` generations.
    """

    def __init__(self, stream=None, every: int = 10):
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every = every

    def __call__(self, stage, phase, k, total, best, elapsed, remaining):
        width = 24
        done = int(width * min(k / max(total, 1), 1.0))
        rem = "?" if not math.isfinite(remaining) else f"{remaining:.0f}s"
        line = (f"tune [{'#' * done}{'.' * (width - done)}] {stage}/{phase} gen {k}/{total} "
                f"best {best:.4g}  {elapsed:.0f}s elapsed, ~{rem} left")
        if self.tty:
            self.stream.write("\r" + line[:120].ljust(120))
            if k >= total:
                self.stream.write("\n")
        elif k % self.every == 0 or k >= total:
            self.stream.write(line + "\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        if self.tty:
            self.stream.write("\n")
        self.stream.write(f"tune: {text}\n")
        self.stream.flush()


def run(args: argparse.Namespace) -> int:
    from twsbr.fuzzy.description import save_controller
    from twsbr.tuning.compare import compare
    from twsbr.tuning.modelfile import load_model
    from twsbr.tuning.tuner import FlcTuner

    if args.workers is not None and args.workers < 1:
        raise ParameterError("--workers must be >= 1")
    model = load_model(args.model)
    bar = None if args.no_progress else ProgressBar()
    tuner = FlcTuner(start=args.start, tune=args.tune, against=args.against, robust=args.robust,
                     scenarios=args.scenarios, budget=args.budget, seed=args.seed, workers=args.workers,
                     optimizer=args.optimizer, horizon=args.horizon, progress=bar)
    result = tuner.fit(model)
    save_controller(args.output, result.controller)
    if bar is not None:
        bar.message(f"wrote {args.output} (cost {result.cost:.4g}, best PD {result.pd.cost:.4g}, "
                    f"{result.seconds:.1f} s)")
        if result.truncated:
            bar.message("warning: the safety deadline cut the search short; the result is not reproducible")
    comparison = None
    if args.report or args.json:
        if bar is not None:
            bar.message("verifying: 30 s runs of every controller, nominal and perturbed robots")
        comparison = compare(result, model, seed=args.seed)
    if args.report:
        from twsbr.tuning.report import write_report

        write_report(args.report, result, comparison, model)
        if bar is not None:
            bar.message(f"wrote {args.report}")
    if args.json:
        emit_json({
            "controller_file": args.output,
            "parameters": result.flc.parameters,
            "controller": result.controller.to_dict(),
            "cost": result.cost,
            "start_cost": result.start_cost,
            "best_pd": {"parameters": result.pd.parameters, "cost": result.pd.cost},
            "lut": result.lut_report,
            "comparison": comparison.to_dict(),
            "ensemble": result.ensemble.to_dict(),
            "scenarios": [s.to_dict() for s in result.scenarios],
            "cost_spec": result.cost_spec.to_dict(),
            "plan": result.plan.to_dict(),
            "options": result.options,
            "finalists": list(result.finalists),
            "truncated": result.truncated,
            "seconds": result.seconds,
        })
    else:
        print(f"tuned controller: {args.output}")
        print(f"cost {result.cost:.5g} (start {result.start_cost:.5g}, best PD {result.pd.cost:.5g})")
        for k, v in result.flc.parameters.items():
            if isinstance(v, float):
                print(f"  {k:>4s} = {v:.6g}")
        if comparison is not None:
            _print_table(comparison)
    return 0


def _print_table(comparison) -> None:
    print(f"{'controller':28s} {'condition':11s} {'settle[s]':>9s} {'overshoot':>9s} {'rms|u|':>7s} "
          f"{'max|u|':>6s}  verdict")
    for row in comparison.table():
        ts = row["settling_time"]
        verdict = "falls" if row["fell"] else ("settles" if row["stabilised"] else "does not settle")
        print(f"{row['label']:28s} {row['condition']:11s} {ts:9.3f} {row['overshoot']:9.4f} "
              f"{row['rms_u']:7.1f} {row['max_abs_u']:6.0f}  {verdict}")
