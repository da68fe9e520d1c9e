"""Firmware figures: flash, RAM, exact AVR cycles of the table path, control step and 200 Hz tick.

    python benchmarks/bench_firmware.py [--presets paper,sugeno7x7] [--pil-seconds 3]

For each preset controller the script generates the sketch, builds it with
avr-gcc (and arduino-mk), runs the control step on >= 20,000 edge-case and
random inputs on the simulated ATmega328P (simavr, 16 MHz, exact cycle
counts from GPIOR0 markers), runs the complete sketch in the loop for a few
seconds to time the whole tick (I2C read, filter, control, motors,
telemetry), and prints the ratio against eFLL's 107,800 cycles per
evaluation of a 7x7 Mamdani controller (the figure measured for the issue;
eFLL itself is not packaged for Debian, so it is not re-run here).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time

import numpy as np

from twsbr.firmware.build import build_avr_driver, build_sketch
from twsbr.firmware.core import BaselineCore
from twsbr.firmware.generate import FirmwareConfig, write_sketch
from twsbr.firmware.pil import run_pil
from twsbr.firmware.testing import preset_core
from twsbr.firmware.verify import MARK_SCALED_TABLE, MARK_TABLE, avr_control, edge_vectors
from twsbr.plant.scenario import Scenario

EFLL_CYCLES = 107_800
F_CPU = 16e6


def bench(name: str, core, tmp: str, *, pil_seconds: float, program=None, arduino: bool = True) -> dict:
    cfg = FirmwareConfig(name=f"twsbr_{name}")
    folder = write_sketch(tmp, core, cfg)
    t0 = time.perf_counter()
    res = build_sketch(folder)
    t_build = time.perf_counter() - t0
    out = {"name": name, "flash": res.flash, "ram": res.ram, "build_s": t_build}
    if arduino:
        r2 = build_sketch(folder, method="arduino-mk")
        out.update(flash_arduino=r2.flash, ram_arduino=r2.ram)
    elf = build_avr_driver(folder)
    if program is not None:
        v, resets = edge_vectors(program, 20_000, seed=0)
    else:
        rng = np.random.default_rng(0)
        v, resets = rng.integers(-3000, 3001, (20_000, 3)), [0]
    timings = {}
    _, step = avr_control(elf, v, resets=resets, timings=timings)
    out["step"] = step.summary()
    if MARK_TABLE in timings:
        out["table"] = timings[MARK_TABLE].summary()
        out["scaled_table"] = timings[MARK_SCALED_TABLE].summary()
    pil = run_pil(res.elf, cfg, scenario=Scenario(tilt=0.1, seed=1), duration=pil_seconds)
    out["tick"] = {"max": int(pil.tick_cycles.max()), "mean": float(pil.tick_cycles.mean())}
    out["balanced"] = bool(np.max(np.abs(pil.theta[-100:])) < 0.05)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presets", default="paper,sugeno7x7",
                    help="fuzzy presets to build (pd7x7 too: its Mamdani table takes ~1 min to compile)")
    ap.add_argument("--pil-seconds", type=float, default=3.0)
    ap.add_argument("--no-arduino", action="store_true", help="skip the arduino-mk build")
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in [p for p in args.presets.split(",") if p]:
            t0 = time.perf_counter()
            core = preset_core(name)
            print(f"[{name}] table compiled in {time.perf_counter() - t0:.1f} s "
                  f"({core.program.lut.e.n}x{core.program.lut.d.n}, {core.program.lut.nbytes} B)", file=sys.stderr)
            rows.append(bench(name, core, tmp, pil_seconds=args.pil_seconds, program=core.program,
                              arduino=not args.no_arduino))
        rows.append(bench("ident", BaselineCore(), tmp, pil_seconds=args.pil_seconds, arduino=not args.no_arduino))
    print("firmware (ATmega328P @ 16 MHz, cycles exact from simavr)")
    print(f"{'sketch':<12} {'flash B':>8} {'RAM B':>6} {'table max':>9} {'table mean':>10} {'scal+tab':>8} "
          f"{'step max':>8} {'step mean':>9} {'tick max':>8} {'tick us':>7} {'vs eFLL':>8}")
    for r in rows:
        tab = r.get("table")
        ratio = f"{EFLL_CYCLES / tab['max']:.0f}x" if tab else "-"
        print(f"{r['name']:<12} {r['flash']:>8} {r['ram']:>6} "
              f"{(tab['max'] if tab else '-'):>9} {(round(tab['mean']) if tab else '-'):>10} "
              f"{(r['scaled_table']['max'] if tab else '-'):>8} {r['step']['max']:>8} {round(r['step']['mean']):>9} "
              f"{r['tick']['max']:>8} {r['tick']['max'] / F_CPU * 1e6:>7.0f} {ratio:>8}")
        if "flash_arduino" in r:
            print(f"{'':<12} arduino-mk build: flash {r['flash_arduino']} B, RAM {r['ram_arduino']} B")
    print(f"eFLL 7x7 Mamdani: {EFLL_CYCLES} cycles ({EFLL_CYCLES / F_CPU * 1e3:.2f} ms) per evaluation "
          "(issue figure); ratio = eFLL / worst-case table path")
    print("limits: flash <= 24576 B, static RAM <= 1024 B, table path <= 400 cycles, tick <= 16000 cycles (1 ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
