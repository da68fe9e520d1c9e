"""``twsbr model``: the robot's parameters and its linearization at the upright equilibrium."""

from __future__ import annotations

import argparse
import math

import numpy as np

from twsbr.cli.common import emit_json
from twsbr.errors import ParameterError
from twsbr.plant.linear import STATE_NAMES, linearize
from twsbr.plant.params import PARAM_UNITS, RobotParams, load_robot
from twsbr.plant.sensors import SensorConfig

__all__ = ["HELP", "add_arguments", "run", "robot_from_args", "add_robot_options"]

HELP = "print the robot's parameters, its linear model (Ac, Bc, ZOH A, B) and open-loop poles"


def add_robot_options(parser: argparse.ArgumentParser) -> None:
    """``--robot FILE`` and ``--set NAME=VALUE`` (shared with ``twsbr simulate``)."""
    parser.add_argument("--robot", metavar="FILE", help="TOML robot file (default: the built-in default robot)")
    parser.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                        help="override a robot parameter (SI units), e.g. --set m=0.8 --set Ku=3e-3; repeatable")


def robot_from_args(args: argparse.Namespace) -> tuple[RobotParams, SensorConfig]:
    """The robot (``--robot`` then ``--set``) and its sensor settings (the file's ``[sensors]`` table)."""
    sensors = SensorConfig()
    if getattr(args, "robot", None):
        params, extra = load_robot(args.robot)
        table = extra.get("sensors")
        if table is not None:
            if not isinstance(table, dict):
                raise ParameterError(f"{args.robot}: [sensors] must be a table")
            try:
                sensors = SensorConfig.from_dict(table)
            except TypeError as exc:
                raise ParameterError(f"{args.robot}: bad [sensors] table ({exc})") from None
    else:
        params = RobotParams()
    changes = {}
    for item in getattr(args, "set", None) or []:
        for part in item.split(","):
            part = part.strip()
            if not part:
                continue
            if "=" not in part:
                raise ParameterError(f"--set expects NAME=VALUE, got {part!r}")
            name, value = (s.strip() for s in part.split("=", 1))
            if name not in RobotParams.names():
                raise ParameterError(f"--set: unknown robot parameter {name!r} (known: {', '.join(RobotParams.names())})")
            try:
                changes[name] = float(value)
            except ValueError:
                raise ParameterError(f"--set {name}: not a number: {value!r}") from None
    if changes:
        params = params.replace(**changes)
    return params, sensors


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_robot_options(parser)
    parser.add_argument("--rate", type=float, default=200.0, metavar="HZ",
                        help="loop rate for the zero-order-hold discretization (default 200)")
    parser.add_argument("--json", action="store_true", help="print one JSON document")


def _fmt_matrix(name: str, M: np.ndarray, cols) -> list[str]:
    lines = [f"{name}:", "  " + " ".join(f"{c:>13}" for c in cols)]
    for i, row in enumerate(M):
        lines.append("  " + " ".join(f"{v:13.6g}" for v in row) + f"   {STATE_NAMES[i]}")
    return lines


def model_document(params: RobotParams, rate: float) -> dict:
    """The JSON document of ``twsbr model``."""
    lm = linearize(params, rate=rate)
    doc = {
        "robot": params.to_dict(),
        "units": dict(PARAM_UNITS),
        "rate": rate,
        **lm.to_dict(),
        "discrete_poles": [[float(z.real), float(z.imag)]
                           for z in sorted(lm.discrete_poles, key=lambda z: (z.real, z.imag))],
        "unstable_poles": int(np.sum(lm.poles.real > 1e-9)),
    }
    return doc


def run(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.rate) and args.rate > 0):
        raise ParameterError(f"--rate must be > 0 Hz, got {args.rate}")
    params, _ = robot_from_args(args)
    doc = model_document(params, args.rate)
    if args.json:
        emit_json(doc)
        return 0
    lines = ["Robot parameters (SI):"]
    for name, value in params.to_dict().items():
        lines.append(f"  {name:8s} {value:12.6g}  {PARAM_UNITS[name]}")
    lines.append("")
    lines.append("Linearization at the upright equilibrium; state [x, theta, v, omega], u in PWM counts")
    lm = linearize(params, rate=args.rate)
    lines += _fmt_matrix("Ac", lm.Ac, STATE_NAMES)
    lines += _fmt_matrix("Bc", lm.Bc, ["u"])
    lines.append(f"Zero-order hold at {args.rate:g} Hz (dt = {lm.dt:g} s):")
    lines += _fmt_matrix("A", lm.A, STATE_NAMES)
    lines += _fmt_matrix("B", lm.B, ["u"])
    lines.append("Open-loop poles [1/s]:")
    for re, im in doc["poles"]:
        tag = "  (unstable)" if re > 1e-9 else ""
        lines.append(f"  {re:12.6g} {im:+12.6g}j{tag}")
    print("\n".join(lines))
    return 0
