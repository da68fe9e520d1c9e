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

A peer measured in the same process stands in for it: the pd7x7 preset's
7x7 Mamdani FIS evaluated at run time on the same simulated ATmega328P, as
an Arduino fuzzy library does it (float, min AND, min implication, max
aggregation, centroid over a 101-point output universe), in C generated
here. Its outputs are checked against the same discretized centroid in
Python, and its error against twsbr's exact evaluator is printed.
"""

from __future__ import annotations

import argparse
import struct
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


_PEER_N = 101
_KIND = {"tri": 0, "lshoulder": 1, "rshoulder": 2}

_PEER_C = r"""
#include <stdint.h>
#include <avr/io.h>
/* runtime Mamdani FIS, float: the way an Arduino fuzzy library evaluates it */
#define NS 7
#define NPTS @N@
static const uint8_t kin[3][NS] = {@KINDS@};
static const float par[3][NS][3] = {@PARAMS@};
static const uint8_t rule_out[NS][NS] = {@RULES@};
static float mu(uint8_t v, uint8_t s, float x)
{
	const float *p = par[v][s];
	switch (kin[v][s]) {
	case 0:
		if (x <= p[0] || x >= p[2]) return x == p[1] ? 1.0f : 0.0f;
		return x <= p[1] ? (x - p[0]) / (p[1] - p[0]) : (p[2] - x) / (p[2] - p[1]);
	case 1:
		if (x <= p[0]) return 1.0f;
		if (x >= p[1]) return 0.0f;
		return (p[1] - x) / (p[1] - p[0]);
	default:
		if (x <= p[0]) return 0.0f;
		if (x >= p[1]) return 1.0f;
		return (x - p[0]) / (p[1] - p[0]);
	}
}
static float flc(float e, float de)
{
	float me[NS], md[NS], clip[NS];
	for (uint8_t i = 0; i < NS; i++) { me[i] = mu(0, i, e); md[i] = mu(1, i, de); clip[i] = 0.0f; }
	for (uint8_t i = 0; i < NS; i++)
		for (uint8_t j = 0; j < NS; j++) {
			float w = me[i] < md[j] ? me[i] : md[j];
			uint8_t o = rule_out[i][j];
			if (w > clip[o]) clip[o] = w;
		}
	float num = 0.0f, den = 0.0f;
	for (uint8_t k = 0; k < NPTS; k++) {
		float x = -1.0f + 2.0f * k / (NPTS - 1), m = 0.0f;
		for (uint8_t o = 0; o < NS; o++) {
			if (clip[o] <= 0.0f) continue;
			float v = mu(2, o, x);
			if (v > clip[o]) v = clip[o];
			if (v > m) m = v;
		}
		num += m * x;
		den += m;
	}
	return den > 0.0f ? num / den : 0.0f;
}
static int16_t get16(void) { uint8_t lo = GPIOR1; return (int16_t)(lo | ((uint16_t)GPIOR1 << 8)); }
int main(void)
{
	uint16_t n = (uint16_t)get16();
	for (uint16_t i = 0; i < n; i++) {
		float e = get16() / 32767.0f, de = get16() / 32767.0f;
		GPIOR0 = 0x14;
		float u = flc(e, de);
		GPIOR0 = 0x15;
		int16_t q = (int16_t)(u * 32767.0f + (u >= 0 ? 0.5f : -0.5f));
		GPIOR2 = (uint8_t)q;
		GPIOR2 = (uint8_t)((uint16_t)q >> 8);
	}
	GPIOR0 = 0xFE;
	for (;;) {}
}
"""


def _peer_python(fis, e, de):
    """The peer's discretized centroid in double precision (to check the C)."""

    xs = -1.0 + 2.0 * np.arange(_PEER_N) / (_PEER_N - 1)
    ins = fis.inputs
    out = []
    table = np.asarray(fis.rule_table(), dtype=int)
    for a, b in zip(e, de):
        me = [float(s(np.array([a]))[0]) for s in ins[0].sets]
        md = [float(s(np.array([b]))[0]) for s in ins[1].sets]
        clip = np.zeros(7)
        for i in range(7):
            for j in range(7):
                o = int(table[i][j])
                clip[o] = max(clip[o], min(me[i], md[j]))
        m = np.zeros_like(xs)
        for o, st in enumerate(fis.output.sets):
            if clip[o] > 0:
                m = np.maximum(m, np.minimum(clip[o], st(xs)))
        out.append(float((m * xs).sum() / m.sum()) if m.sum() > 0 else 0.0)
    return np.array(out)


def bench_peer(tmp: str, n: int = 300) -> dict:
    """Cycles of a run-time 7x7 Mamdani evaluation on the simulated ATmega328P (the eFLL stand-in)."""
    import pathlib
    import subprocess

    from twsbr.firmware.harness import Harness
    from twsbr.fuzzy import preset

    fis = preset("pd7x7").fis
    variables = [fis.inputs[0], fis.inputs[1], fis.output]
    kinds = ",".join("{" + ",".join(str(_KIND[s.kind]) for s in v.sets) + "}" for v in variables)
    params = ",".join("{" + ",".join("{" + ",".join(f"{float(p)!r}f" for p in (list(s.params) + [0.0])[:3]) + "}"
                                      for s in v.sets) + "}" for v in variables)
    table = np.asarray(fis.rule_table(), dtype=int)
    rules = ",".join("{" + ",".join(str(int(x)) for x in row) + "}" for row in table)
    src = _PEER_C.replace("@N@", str(_PEER_N)).replace("@KINDS@", kinds).replace("@PARAMS@", params) \
                 .replace("@RULES@", rules)
    d = pathlib.Path(tmp) / "peer"
    d.mkdir(exist_ok=True)
    (d / "peer.c").write_text(src)
    subprocess.run(["avr-gcc", "-mmcu=atmega328p", "-Os", "-o", str(d / "peer.elf"), str(d / "peer.c")], check=True)
    rng = np.random.default_rng(0)
    e, de = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    qe, qd = np.rint(e * 32767).astype(int), np.rint(de * 32767).astype(int)
    data = struct.pack("<h", n) + b"".join(struct.pack("<hh", a, b) for a, b in zip(qe, qd))
    with Harness(d / "peer.elf") as h:
        h.mailbox_send(data)
        reply = h.run(10**10)
    got = np.frombuffer(reply.mailbox, dtype="<i2") / 32767.0
    want = _peer_python(fis, qe / 32767.0, qd / 32767.0)
    exact = fis.evaluate(qe / 32767.0, qd / 32767.0)
    cyc = np.asarray(reply.durations.get(10, []))
    return {"cycles_mean": float(cyc.mean()), "cycles_max": int(cyc.max()), "calls": int(cyc.size),
            "vs_python_max": float(np.max(np.abs(got - want))),
            "vs_exact_max_counts": float(np.max(np.abs(got - exact)) * 255)}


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
        peer = bench_peer(tmp)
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
    worst = max(r["table"]["max"] for r in rows if "table" in r)
    print(f"peer measured here: run-time 7x7 Mamdani (pd7x7 FIS, float, {_PEER_N}-point centroid) on the same "
          f"simulated chip: {peer['cycles_mean']:.0f} cycles mean, {peer['cycles_max']} max over {peer['calls']} "
          f"evaluations ({peer['cycles_mean'] / F_CPU * 1e3:.2f} ms); table path is "
          f"{peer['cycles_mean'] / worst:.0f}x faster (mean peer / worst table); peer vs its Python model "
          f"{peer['vs_python_max']:.1e}, vs the exact FIS {peer['vs_exact_max_counts']:.2f} counts max")
    print("limits: flash <= 24576 B, static RAM <= 1024 B, table path <= 400 cycles, tick <= 16000 cycles (1 ms)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
