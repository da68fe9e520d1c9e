"""``twsbr simulate``: closed-loop simulation of the baseline controllers on the nonlinear model."""

from __future__ import annotations

import argparse
import io
import math

import numpy as np

from twsbr.cli.common import emit_json, progress
from twsbr.cli.model import add_robot_options, robot_from_args
from twsbr.errors import ParameterError
from twsbr.files import atomic_write_bytes
from twsbr.plant.baselines import BASELINES, make_baseline
from twsbr.plant.control import ControllerBank
from twsbr.plant.scenario import Scenario
from twsbr.plant.simulate import simulate

__all__ = ["HELP", "add_arguments", "run", "INTERPRETATION", "verdict"]

HELP = "simulate the baseline controllers (paper's PID and lead-lag, LQR, PD) and print their metrics"

#: How each baseline's gains are read (the paper gives no units), see docs/model.md.
INTERPRETATION = {
    "pid": "paper's Kp=10, Ki=0.005, Kd=0.015 on the tilt in degrees (rate in deg/s from the gyro), output PWM counts",
    "leadlag": "paper's Kc=3.25, Gc(s)=(0.13998s^2+1.40322s+1.1381)/(s^2+20.4484s+2.53227), Tustin at the loop rate, "
               "tilt in degrees, output PWM counts",
    "lqr": "discrete LQR on the linear model, Bryson weights (0.5 m, 0.05 rad, 0.5 m/s, 1 rad/s, 100 counts), "
           "state from the firmware's measurements, dead-zone compensation",
    "pd": "PD on tilt with wheel-speed and position paths (kp=1300/rad, kd=45/(rad/s), kv=800/(m/s), kx=150/m), "
          "the identification experiments' stabilising controller",
}


def _timed(text: str, what: str, default_time: float) -> tuple[float, float]:
    value, _, when = text.partition("@")
    try:
        v = float(value)
        t = float(when) if when else default_time
    except ValueError:
        raise ParameterError(f"{what} expects VALUE[@TIME], got {text!r}") from None
    if not (math.isfinite(v) and math.isfinite(t) and t >= 0):
        raise ParameterError(f"{what}: value and time must be finite, time >= 0, got {text!r}")
    return v, t


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--controller", default="all", metavar="NAME",
                        help=f"{', '.join(BASELINES)}, a comma-separated list, or all (default)")
    add_robot_options(parser)
    parser.add_argument("--tilt", type=float, default=0.1, metavar="RAD", help="initial tilt [rad] (default 0.1)")
    parser.add_argument("--added-mass", type=float, default=0.0, metavar="KG",
                        help="mass added to the chassis at its centre of mass [kg] (the paper's robustness test)")
    parser.add_argument("--push", metavar="DOMEGA[@T]",
                        help="impulsive push: jump of the tilt rate [rad/s] at time T [s] (default 1 s)")
    parser.add_argument("--disturbance", metavar="TAU[@T]",
                        help="step disturbance torque on the chassis [N m] from time T [s] (default 0)")
    parser.add_argument("--duration", type=float, default=30.0, metavar="S", help="length of the run [s] (default 30)")
    parser.add_argument("--seed", type=int, default=0, help="seed of sensor noise, gyro bias and offsets (default 0)")
    parser.add_argument("--rate", type=float, default=200.0, metavar="HZ", help="control loop rate (default 200)")
    parser.add_argument("--substeps", type=int, default=1, help="RK4 steps per control tick (default 1)")
    parser.add_argument("--band", type=float, default=0.01, metavar="RAD", help="settling band [rad] (default 0.01)")
    parser.add_argument("--noiseless", action="store_true", help="ideal sensors: no noise, bias or offset")
    parser.add_argument("--json", action="store_true", help="print one JSON document")
    parser.add_argument("--plot", metavar="PNG", help="write theta, omega and the control action against time")


def verdict(row: dict) -> str:
    """One-line verdict from a :meth:`Metrics.row`."""
    if row["fell"]:
        return f"falls at t = {row['fall_time']:.2f} s"
    if not row["stabilised"]:
        return "stays up but the tilt does not settle in the band"
    if row["drifting"]:
        return "keeps the tilt but drives off (no position/speed feedback)"
    return "stabilises"


def _controllers(text: str) -> list[str]:
    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    if names == ["all"]:
        return list(BASELINES)
    for n in names:
        if n not in BASELINES:
            raise ParameterError(f"unknown controller {n!r} (choose from {', '.join(BASELINES)} or all)")
    if not names:
        raise ParameterError("--controller needs a name")
    return list(dict.fromkeys(names))


def _plot(path: str, res, names: list[str]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    for i, name in enumerate(names):
        axes[0].plot(res.t, res.states[i, :, 1], label=name, lw=1)
        axes[1].plot(res.t, res.states[i, :, 3], label=name, lw=1)
        axes[2].plot(res.t, res.u[i], label=name, lw=1)
    axes[0].set_ylabel("theta [rad]")
    axes[1].set_ylabel("omega [rad/s]")
    axes[2].set_ylabel("control action u [PWM]")
    axes[2].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right")
    fig.suptitle("twsbr simulate: tilt, tilt rate and control action")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def run(args: argparse.Namespace) -> int:
    names = _controllers(args.controller)
    for what, v in (("--duration", args.duration), ("--rate", args.rate), ("--band", args.band)):
        if not (math.isfinite(v) and v > 0):
            raise ParameterError(f"{what} must be > 0, got {v}")
    if args.seed < 0:
        raise ParameterError(f"--seed must be >= 0, got {args.seed}")
    if args.substeps < 1:
        raise ParameterError(f"--substeps must be >= 1, got {args.substeps}")
    params, sensors = robot_from_args(args)
    if args.noiseless:
        sensors = sensors.noiseless()
    kw = dict(tilt=args.tilt, added_mass=args.added_mass, seed=args.seed)
    if args.push:
        kw["push_omega"], kw["push_time"] = _timed(args.push, "--push", 1.0)
    if args.disturbance:
        kw["disturbance"], kw["disturbance_time"] = _timed(args.disturbance, "--disturbance", 0.0)
    scenario = Scenario(**kw)
    # The model the LQR is designed on is the nominal robot (without the added mass).
    ctrls = [make_baseline(n, params, rate=args.rate) for n in names]
    progress(f"simulating {', '.join(names)} for {args.duration:g} s at {args.rate:g} Hz")
    res = simulate(params, ControllerBank(ctrls, sizes=[1] * len(ctrls)), scenario=scenario,
                   duration=args.duration, sensors=sensors, batch=len(ctrls), rate=args.rate,
                   substeps=args.substeps)
    met = res.metrics(band=args.band)
    results = []
    for i, name in enumerate(names):
        row = met.row(i)
        results.append({
            "controller": name,
            "interpretation": INTERPRETATION[name],
            "stabilises": bool(row["stabilised"] and not row["drifting"]),
            "verdict": verdict(row),
            "metrics": row,
        })
    if args.plot:
        _plot(args.plot, res, names)
        progress(f"wrote {args.plot}")
    if args.json:
        emit_json({
            "robot": res.robots[0].to_dict(),
            "nominal_robot": params.to_dict(),
            "scenario": scenario.to_dict(),
            "sensors": sensors.to_dict(),
            "duration": args.duration,
            "rate": args.rate,
            "substeps": args.substeps,
            "band": args.band,
            "results": results,
        })
        return 0
    print(f"Scenario: tilt {args.tilt:g} rad, added mass {args.added_mass:g} kg"
          + (f", push {kw['push_omega']:g} rad/s at {kw['push_time']:g} s" if args.push else "")
          + (f", disturbance {kw['disturbance']:g} N m from {kw['disturbance_time']:g} s" if args.disturbance else "")
          + f"; {args.duration:g} s at {args.rate:g} Hz, seed {args.seed}")
    head = (f"{'controller':10s} {'settle[s]':>9s} {'overshoot':>9s} {'ITAE':>9s} {'ISE':>9s} {'max|u|':>7s} "
            f"{'rms u':>7s} {'sat%':>6s} {'max|x|':>7s}  verdict")
    print(head)
    for r in results:
        m = r["metrics"]
        st = "inf" if not np.isfinite(m["settling_time"]) else f"{m['settling_time']:.2f}"
        print(f"{r['controller']:10s} {st:>9s} {m['overshoot']:9.4f} {m['itae']:9.4g} {m['ise']:9.4g} "
              f"{m['max_abs_u']:7.0f} {m['rms_u']:7.1f} {100 * m['saturation_fraction']:6.1f} "
              f"{m['max_abs_x']:7.3f}  {r['verdict']}")
    return 0
