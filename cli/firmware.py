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
import re
import sys
from pathlib import Path

from twsbr.cli.common import emit_json, progress
from twsbr.errors import ParameterError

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


def _default_name(text: str) -> str:
    name = re.sub(r"[^A-Za-z0-9_]", "_", text).strip("_") or "flc"
    name = "twsbr_" + name if not name.startswith("twsbr") else name
    if name[0].isdigit():
        name = "t" + name
    return name[:40]


def run(args: argparse.Namespace) -> int:
    from twsbr.firmware.core import BaselineCore
    from twsbr.firmware.generate import firmware_config, write_sketch
    from twsbr.plant.params import load_robot

    if bool(args.controller) == bool(args.excite):
        raise ParameterError("give either a CONTROLLER file or --excite SPEC (not both)")
    params, extra = (None, {})
    if args.robot:
        params, extra = load_robot(args.robot)
    if args.excite:
        from twsbr.datasets.excitation import parse_excitation

        spec = parse_excitation(args.excite)
        core = BaselineCore(rate=200.0)
        source = {"kind": "identification", "excitation": spec.to_string()}
        cfg = firmware_config(params, extra, name=args.name or "twsbr_ident", excitation=spec.to_string())
    else:
        from twsbr.firmware.lutcore import load_core

        progress(f"firmware: reading {args.controller}")
        core, source = load_core(args.controller, max_error=args.max_error, budget=args.budget, grid=args.grid)
        cname = (core.program.controller or {}).get("name") or Path(args.controller).stem
        cfg = firmware_config(params, extra, name=args.name or _default_name(str(cname)))
    folder = write_sketch(args.output, core, cfg, source=source)
    progress(f"firmware: wrote {folder}")
    doc = {"sketch": str(folder), "ino": str(folder / f"{cfg.name}.ino"), "name": cfg.name,
           "core": core.describe(), "config": cfg.to_dict(), "source": source,
           "files": sorted(p.name for p in folder.iterdir() if p.is_file())}
    if args.build or args.verify or args.arduino:
        from twsbr.firmware.build import FLASH_LIMIT, RAM_LIMIT, build_sketch

        res = build_sketch(folder, method="make")
        doc["build"] = res.to_dict()
        doc["build"]["within_limits"] = res.within_limits
        if not args.json:
            print(f"avr-gcc: flash {res.flash} bytes (limit {FLASH_LIMIT}), static RAM {res.ram} bytes "
                  f"(limit {RAM_LIMIT}) -> {res.hex}")
        if args.arduino:
            res2 = build_sketch(folder, method="arduino-mk")
            doc["build_arduino"] = res2.to_dict()
            if not args.json:
                print(f"arduino-mk: flash {res2.flash} bytes, static RAM {res2.ram} bytes -> {res2.hex}")
        if not res.within_limits:
            print(f"twsbr firmware: error: the image exceeds the limits (flash {res.flash}/{FLASH_LIMIT}, "
                  f"RAM {res.ram}/{RAM_LIMIT})", file=sys.stderr)
            if args.json:
                emit_json(doc)
            return 1
        if args.verify:
            from twsbr.firmware.pil import compare, python_reference, run_pil
            from twsbr.plant.params import RobotParams
            from twsbr.plant.sensors import SensorConfig

            robot = params or RobotParams()
            sensors = SensorConfig.from_dict(dict(extra.get("sensors", {})))
            progress(f"firmware: processor-in-the-loop, {args.duration:g} s in simavr")
            pil = run_pil(res.elf, cfg, params=robot, sensors=sensors, duration=args.duration)
            ref = python_reference(core, cfg, params=robot, sensors=sensors, duration=args.duration,
                                   excitation=pil.r)
            doc["verify"] = compare(pil, ref)
            if not args.json:
                v = doc["verify"]
                print(f"simavr: tick {v['tick_cycles_max']} cycles max ({v['tick_cycles_max'] / 16:.0f} us), "
                      f"control step {v['control_cycles_max']} cycles; theta vs Python simulation: max "
                      f"{v['theta_max_abs_diff']:.4f} rad, rms {v['theta_rms_diff']:.4f} rad "
                      f"({'within' if v['within_tolerance'] else 'OUTSIDE'} tolerance); "
                      f"{'balances' if v['pil_balanced'] else 'does NOT balance'}")
    if args.json:
        emit_json(doc)
    else:
        print(f"sketch: {doc['ino']}")
    return 0
