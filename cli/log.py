"""``twsbr log``: record a run from the robot (or a simulated one) into an MCAP file."""

from __future__ import annotations

import argparse
import signal
import sys
import threading

from twsbr.cli.common import emit_json
from twsbr.errors import ParameterError

__all__ = ["HELP", "add_arguments", "run", "main"]

HELP = "record telemetry from the robot over a serial port into an MCAP file (with optional excitation)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--port", metavar="PORT|URL",
                     help="serial port or pyserial URL: /dev/ttyACM0, COM5, socket://127.0.0.1:PORT (see `twsbr ports`)")
    src.add_argument("--simulate", action="store_true",
                     help="log a simulated robot (the plant model on a pty) instead of a real one")
    parser.add_argument("--baud", type=int, default=500000, help="baud rate (default 500000)")
    parser.add_argument("-o", "--output", required=True, metavar="RUN.mcap", help="output MCAP file")
    parser.add_argument("--duration", type=float, metavar="S",
                        help="stop after S seconds of telemetry (default: until Ctrl-C)")
    parser.add_argument("--excite", metavar="SPEC",
                        help="excitation, e.g. prbs:amp=40,hold=4,seed=1 | multisine:amp=40,fmax=15 | "
                             "chirp:amp=40,fmin=0.1,fmax=15,period=20 | none (default: the device's own)")
    parser.add_argument("--boot-wait", type=float, default=2.0, metavar="S",
                        help="wait this long for the boot HELLO before asking for one (default 2)")
    parser.add_argument("--hello-timeout", type=float, default=10.0, metavar="S",
                        help="give up without a HELLO after S seconds (default 10)")
    parser.add_argument("--wheel-radius", type=float, metavar="M",
                        help="wheel radius [m] if the firmware does not report one")
    parser.add_argument("--no-restart", action="store_true",
                        help="do not send START again after a device reset")
    sim = parser.add_argument_group("simulated robot (--simulate)")
    sim.add_argument("--robot", metavar="ROBOT.toml", help="robot file for the simulated robot")
    sim.add_argument("--rate", type=int, default=200, help="loop rate of the simulated robot [Hz]")
    sim.add_argument("--seed", type=int, default=0, help="sensor-noise seed of the simulated robot")
    sim.add_argument("--realtime", action="store_true", help="pace the simulated robot to real time")
    parser.add_argument("--quiet", action="store_true", help="no live status on stderr")
    parser.add_argument("--json", action="store_true", help="print the run summary as one JSON document")


def _simulated(args):
    from twsbr.datasets.simdevice import SimulatedDevice
    from twsbr.plant.scenario import Scenario

    params = sensors = None
    if args.robot:
        from twsbr.plant.params import load_robot
        from twsbr.plant.sensors import SensorConfig

        params, extra = load_robot(args.robot)
        if extra.get("sensors"):
            sensors = SensorConfig.from_dict(extra["sensors"])
    if args.rate <= 0:
        raise ParameterError("--rate must be > 0")
    dev = SimulatedDevice(params, rate=args.rate, sensors=sensors, scenario=Scenario(tilt=0.02, seed=args.seed),
                          speed=1.0 if args.realtime else None, hello_period=0.2)
    dev.open_pty()
    return dev.start()


def run(args: argparse.Namespace) -> int:
    from twsbr.datasets.excitation import parse_excitation
    from twsbr.datasets.logger import Logger

    excitation = parse_excitation(args.excite) if args.excite else None
    if args.duration is not None and args.duration <= 0:
        raise ParameterError("--duration must be > 0 seconds")
    device = _simulated(args) if args.simulate else None
    port = device.url if device is not None else args.port
    logger = Logger(port, baud=args.baud, excitation=excitation, duration=args.duration,
                    boot_wait=0.2 if device is not None else args.boot_wait, hello_timeout=args.hello_timeout,
                    restart_on_reset=not args.no_restart, wheel_radius=args.wheel_radius,
                    status=None if args.quiet else sys.stderr)
    # Ctrl-C and SIGTERM ask the logger to stop between two batches of frames (never in the
    # middle of writing a chunk); the file is then finished as after --duration.
    stop = threading.Event()
    previous = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda signum, frame: stop.set())
    try:
        summary = logger.run(args.output, stop=stop, stop_reason="interrupted")
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if device is not None:
            device.stop()
    if args.json:
        emit_json(summary.to_dict())
    else:
        print(f"{summary.path}: {summary.frames} frames, {summary.device_seconds:.1f} s, lost {summary.lost}, "
              f"frame errors {summary.frame_errors}, resets {summary.resets}, "
              f"saturation {100 * summary.saturation:.1f} % ({summary.reason})")
    if summary.exit_code:
        print(f"twsbr log: error: {summary.message}; the file is finished and readable: {summary.path}",
              file=sys.stderr)
    return summary.exit_code


def main(argv=None) -> int:
    """Run ``twsbr log`` alone (``python -m twsbr.cli.log ...``)."""
    from twsbr.errors import TwsbrError

    parser = argparse.ArgumentParser(prog="twsbr log", description=HELP)
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except KeyboardInterrupt:
        return 130
    except (TwsbrError, OSError, ValueError) as exc:
        print(f"twsbr log: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
