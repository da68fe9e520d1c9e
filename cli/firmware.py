"""``twsbr firmware``: write (and build, and check in simavr) the UNO sketch.

    twsbr firmware controller.json -o DIR [--robot robot.toml] [--build] [--verify] [--json]
    twsbr firmware lut.json -o DIR ...
    twsbr firmware --excite SPEC -o DIR [--robot robot.toml] [--build]

The first form emits the table FLC of a controller file (its lookup table is
compiled as ``twsbr lut`` would) or of a ``lut.json``; the second the
identification firmware: the stabilising fixed-point baseline (PD with a
wheel-speed and position path) with the excitation generated on board.
"""

from __future__ import annotations

import argparse
import sys

from twsbr.cli.common import emit_json

__all__ = ["HELP", "add_arguments", "run"]

HELP = "generate the Arduino UNO sketch (table FLC or identification firmware); build it and check it in simavr"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("controller", nargs="?", metavar="CONTROLLER",
                        help="controller file (twsbr.controller) or lookup-table file (twsbr.lut)")
    parser.add_argument("--excite", metavar="SPEC",
                        help="write the identification firmware with this on-board excitation instead, e.g. "
                             "prbs:amp=40,hold=4,seed=1,order=10 (none: baseline only)")
    parser.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for the sketch folder")
    parser.add_argument("--robot", metavar="TOML", help="robot file ([robot], [sensors], [pins], [firmware])")
    parser.add_argument("--name", help="sketch name (default: twsbr_<controller name>, or twsbr_ident)")
    parser.add_argument("--build", action="store_true", help="compile with avr-gcc and print flash and RAM use")
    parser.add_argument("--arduino", action="store_true",
                        help="also build through Debian's arduino-mk (Arduino core, board uno)")
    parser.add_argument("--verify", action="store_true",
                        help="after building: run the sketch in simavr against the Python plant for --duration "
                             "seconds from a 0.1 rad tilt and compare with the Python simulation")
    parser.add_argument("--duration", type=float, default=10.0, help="--verify run length [s] (default 10)")
    g = parser.add_argument_group("lookup table (when CONTROLLER is a controller file)")
    g.add_argument("--max-error", type=float, default=0.01, help="target max table error, fraction of full scale")
    g.add_argument("--budget", type=int, default=8192, help="flash budget of the table [bytes]")
    g.add_argument("--grid", choices=("uniform", "aligned", "optimized"), default="optimized")
    parser.add_argument("--json", action="store_true", help="print one JSON document")


def run(args: argparse.Namespace) -> int:
    from twsbr.firmware.build import FLASH_LIMIT, RAM_LIMIT
    from twsbr.firmware.pipeline import make_firmware

    if bool(args.controller) == bool(args.excite):  # a usage error: exit 2, like argparse's
        print("twsbr firmware: error: give either a CONTROLLER file or --excite SPEC (one of them)", file=sys.stderr)
        return 2
    doc = make_firmware(args.controller, args.output, excite=args.excite, robot=args.robot, name=args.name,
                        build=args.build, arduino=args.arduino, verify=args.verify, duration=args.duration,
                        max_error=args.max_error, budget=args.budget, grid=args.grid)
    if args.json:
        emit_json(doc)
    else:
        if "build" in doc:
            b = doc["build"]
            print(f"avr-gcc: flash {b['flash']} bytes (limit {FLASH_LIMIT}), static RAM {b['ram']} bytes "
                  f"(limit {RAM_LIMIT}) -> {b['hex']}")
        if "build_arduino" in doc:
            b = doc["build_arduino"]
            print(f"arduino-mk: flash {b['flash']} bytes, static RAM {b['ram']} bytes -> {b['hex']}")
        if "verify" in doc:
            v = doc["verify"]
            print(f"simavr: tick {v['tick_cycles_max']} cycles max ({v['tick_cycles_max'] / 16:.0f} us), "
                  f"control step {v['control_cycles_max']} cycles; theta vs Python simulation: max "
                  f"{v['theta_max_abs_diff']:.4f} rad, rms {v['theta_rms_diff']:.4f} rad "
                  f"({'within' if v['within_tolerance'] else 'OUTSIDE'} tolerance); "
                  f"{'balances' if v['pil_balanced'] else 'does NOT balance'}")
        print(f"sketch: {doc['ino']}")
    if "build" in doc and not doc["build"]["within_limits"]:
        b = doc["build"]
        print(f"twsbr firmware: error: the image exceeds the limits (flash {b['flash']}/{FLASH_LIMIT}, "
              f"static RAM {b['ram']}/{RAM_LIMIT})", file=sys.stderr)
        return 1
    return 0
