"""``twsbr identify``: physical parameters with uncertainty, linear models and validation from logs."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import twsbr
from twsbr.cli.common import add_log_options, emit_json, log_options, parse_assignments, progress
from twsbr.errors import ParameterError

__all__ = ["HELP", "add_arguments", "run", "known_params"]

HELP = "identify the robot (grey-box parameters with confidence intervals, linear models) from closed-loop logs"

_IDENTIFIABLE = ("l", "Jc", "Ku", "mu0", "mu1", "dead", "coulomb")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("logs", nargs="+", metavar="LOG", help="log files (MCAP, CSV or Parquet)")
    parser.add_argument("--known", action="append", metavar="NAME=VALUE,...",
                        help="measured constants, e.g. m=0.75,M=0.08,R=0.035,Jw=4.9e-5 (default: the robot file's "
                             "m, M, R, Jw); naming an identifiable parameter (l, Jc, Ku, ...) holds it fixed")
    parser.add_argument("--robot", metavar="ROBOT.toml",
                        help="robot file: known constants, starting values, [sensors] (IMU height, encoder counts)")
    parser.add_argument("--validate", action="append", metavar="LOG",
                        help="validation log of the same robot (default: hold out the last 20 %% of the data)")
    add_log_options(parser)
    parser.add_argument("-o", "--output", metavar="MODEL.json", help="write the model file (input of `twsbr tune`)")
    parser.add_argument("--report", metavar="REPORT.html", help="write an HTML report with plots")
    parser.add_argument("--holdout", type=float, default=0.2, metavar="FRAC",
                        help="fraction held out for validation when no --validate is given (default 0.2)")
    parser.add_argument("--no-blackbox", action="store_true", help="skip the black-box linear model")
    parser.add_argument("--substeps", type=int, default=2, metavar="N",
                        help="RK4 steps per control tick of the model's predictions (default 2; for a simulated log "
                             "use the simulator's: 2 for the bundled datasets, 1 for `twsbr simulate`'s default)")
    parser.add_argument("--json", action="store_true", help="print one JSON document with the results")


def known_params(args):
    """The known robot, sensor settings and the parameters held fixed, from --robot and --known.

    Returns
    -------
    known : RobotParams
    sensors : SensorConfig
    fixed : tuple of str
    imu_height_known : bool
    """
    from twsbr.plant.params import RobotParams, load_robot
    from twsbr.plant.sensors import SensorConfig

    known, extra = RobotParams(), {}
    if args.robot:
        known, extra = load_robot(args.robot)
    sens_table = dict(extra.get("sensors", {}) or {})
    try:
        sensors = SensorConfig.from_dict(sens_table) if sens_table else SensorConfig()
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"{args.robot}: [sensors] table: {exc}") from None
    given = parse_assignments(args.known, what="--known")
    values = {}
    for name, text in given.items():
        if name not in RobotParams.names():
            raise ParameterError(f"--known: unknown parameter {name!r}; expected one of "
                                 f"{', '.join(RobotParams.names())}")
        try:
            values[name] = float(text)
        except ValueError:
            raise ParameterError(f"--known: {name}={text!r} is not a number") from None
    known = known.replace(**values) if values else known
    fixed = tuple(n for n in _IDENTIFIABLE if n in values)
    return known, sensors, fixed, "imu_height" in sens_table


def _load(paths, args):
    from twsbr.datasets import load_log

    opts = log_options(args)
    frames = []
    for p in paths:
        df = load_log(p, **opts)
        # Canonical columns absent from a foreign log come as all-NaN: drop them.
        empty = [c for c in df.columns if df[c].isna().all()]
        frames.append(df.drop(columns=empty))
    return frames


def _text(result, files) -> str:
    lines = []
    if result.estimates:
        lines.append(f"{'parameter':10s} {'estimate':>12s} {'std':>10s}   {'95 % interval':25s} identifiable")
        for n, e in result.estimates.items():
            lines.append(f"{n:10s} {e.value:12.5g} {e.std:10.2g}   [{e.ci95[0]:.5g}, {e.ci95[1]:.5g}]".ljust(63)
                         + f" {'yes' if e.identifiable else 'NO'}  {e.unit}")
        lines.append("known: " + ", ".join(f"{k}={v:g}" for k, v in result.known.items()))
        if result.nuisance:
            lines.append("nuisance: " + ", ".join(f"{k}={e.value:.4g}" for k, e in result.nuisance.items()))
    if result.linear is not None:
        poles = sorted(result.linear.poles, key=lambda z: z.real)
        lines.append("linear model poles [1/s]: " + ", ".join(f"{z.real:.3g}" + (f"{z.imag:+.3g}j" if abs(z.imag) > 1e-9
                                                                             else "") for z in poles))
    if result.blackbox is not None:
        lines.append(f"black-box model: order {result.blackbox.order} (outputs {', '.join(result.blackbox.outputs)})")
    if result.fit:
        lines.append(f"fit on {result.validation} (NRMSE %): " + ", ".join(
            f"{k}={v:.1f}" for k, v in result.fit.items() if v is not None))
    if result.blackbox_fit and result.greybox is not None:
        lines.append("black-box fit (NRMSE %): " + ", ".join(f"{k}={v:.1f}" for k, v in result.blackbox_fit.items()))
    for w in result.warnings:
        lines.append(f"warning: {w}")
    for kind, path in files.items():
        lines.append(f"wrote {kind}: {path}")
    return "\n".join(lines)


def run(args) -> int:
    from twsbr.sysid.model_file import model_payload, save_model
    from twsbr.sysid.pipeline import IdentifyConfig, identify

    if not 0.0 <= args.holdout < 0.9:
        raise ParameterError(f"--holdout must be in [0, 0.9), got {args.holdout}")
    if not 1 <= args.substeps <= 16:
        raise ParameterError(f"--substeps must be between 1 and 16, got {args.substeps}")
    known, sensors, fixed, imu_known = known_params(args)
    logs = _load(args.logs, args)
    vlogs = _load(args.validate, args) if args.validate else None
    config = IdentifyConfig(fixed=fixed, holdout=args.holdout, blackbox=not args.no_blackbox, substeps=args.substeps)
    say = (lambda m: None) if args.json else progress
    result = identify(logs, known=known, sensors=sensors, imu_height_known=imu_known, validate=vlogs,
                      config=config, names=[Path(p).name for p in args.logs], progress=say)
    files = {}
    if args.output:
        save_model(args.output, model_payload(result, logs=args.logs, validate=args.validate or (),
                                              version=twsbr.__version__))
        files["model"] = args.output
    if args.report:
        from twsbr.sysid.report import write_report

        write_report(args.report, result, title=f"twsbr identify: {', '.join(Path(p).name for p in args.logs)}")
        files["report"] = args.report
    if args.json:
        doc = result.summary()
        doc["files"] = files
        emit_json(doc)
    else:
        print(_text(result, files))
    sys.stdout.flush()
    return 0
