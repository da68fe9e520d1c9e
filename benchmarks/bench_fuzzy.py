"""Throughput and accuracy of the exact 7x7 Mamdani evaluation vs scikit-fuzzy and pyfuzzylite.

Builds the default 7x7 Mamdani FLC (min AND, min implication, max
aggregation, centroid), evaluates a large random batch with
:meth:`twsbr.fuzzy.FIS.evaluate`, and runs the same system in the same
process with

- scikit-fuzzy's ``ControlSystemSimulation.compute()`` (one input at a time,
  on a vertex-aligned universe), and
- pyfuzzylite's vectorized engine (``Centroid(resolution)``), if installed
  (a benchmark-only peer: ``pip install pyfuzzylite``; skipped otherwise).

It prints evaluations per second, the ratios, and each peer's max deviation
from our exact value (ours is the exact centroid; the peers' deviations are
their discretization errors).

Run: ``python benchmarks/bench_fuzzy.py [--n 2000000] [--json]``
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings

import numpy as np

from twsbr.fuzzy.inference import Evaluator
from twsbr.fuzzy.presets import pd7x7_fis
from twsbr.fuzzy.skfuzzy_export import skfuzzy_simulation, to_skfuzzy


def bench_ours(fis, n: int, repeats: int, workers: int) -> float:
    rng = np.random.default_rng(0)
    e, de = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    fis.evaluate(e[:10000], de[:10000])  # warm up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fis.evaluate(e, de, workers=workers)
        best = min(best, time.perf_counter() - t0)
    return n / best


def bench_skfuzzy(fis, n: int, points: int) -> tuple[float, float]:
    rng = np.random.default_rng(1)
    e, de = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    sim = skfuzzy_simulation(to_skfuzzy(fis, points=points))
    out = np.empty(n)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        for i in range(n):
            sim.input["e"] = e[i]
            sim.input["de"] = de[i]
            sim.compute()
            out[i] = sim.output["u"]
        dt = time.perf_counter() - t0
    return n / dt, float(np.max(np.abs(out - fis.evaluate(e, de))))


def _fuzzylite_engine(fis, resolution: int):
    import fuzzylite as fl

    def term(s):
        a, b, c, d = s.trapezoid
        lo, hi = -2.0, 2.0  # shoulders: flat past the universe
        a = lo if np.isinf(a) else a
        b = lo if np.isinf(b) else b
        c = hi if np.isinf(c) else c
        d = hi if np.isinf(d) else d
        return fl.Trapezoid(s.name, a, b, c, d) if s.kind != "tri" else fl.Triangle(s.name, a, b, d)

    ins = [fl.InputVariable(name=v.name, minimum=v.lo, maximum=v.hi, lock_range=False,
                            terms=[term(s) for s in v.sets]) for v in fis.inputs]
    o = fis.output
    out = fl.OutputVariable(name=o.name, minimum=o.lo, maximum=o.hi, lock_range=False, lock_previous=False,
                            default_value=fl.nan, aggregation=fl.Maximum(),
                            defuzzifier=fl.Centroid(resolution), terms=[term(s) for s in o.sets])
    rules = [fl.Rule.create(f"if {fis.inputs[0].name} is {fis.inputs[0].sets[r.inputs[0]].name} and "
                            f"{fis.inputs[1].name} is {fis.inputs[1].sets[r.inputs[1]].name} then "
                            f"{o.name} is {o.sets[r.output].name}") for r in fis.rules]
    block = fl.RuleBlock(name="rules", conjunction=fl.Minimum(), disjunction=fl.Maximum(),
                         implication=fl.Minimum(), activation=fl.General(), rules=rules)
    return fl.Engine(name="pd7x7", input_variables=ins, output_variables=[out], rule_blocks=[block])


def bench_fuzzylite(fis, n: int, resolution: int) -> tuple[float, float] | None:
    try:
        import fuzzylite  # noqa: F401
    except ImportError:
        return None
    eng = _fuzzylite_engine(fis, resolution)
    rng = np.random.default_rng(2)
    e, de = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    eng.input_variables[0].value = e
    eng.input_variables[1].value = de
    t0 = time.perf_counter()
    eng.process()
    dt = time.perf_counter() - t0
    out = np.asarray(eng.output_variables[0].value, dtype=float)
    return n / dt, float(np.nanmax(np.abs(out - fis.evaluate(e, de))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=2_000_000, help="batch size for our evaluation")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skfuzzy-n", type=int, default=60, help="inputs for scikit-fuzzy (slow)")
    ap.add_argument("--skfuzzy-points", type=int, default=1201, help="scikit-fuzzy universe points")
    ap.add_argument("--fuzzylite-n", type=int, default=20000)
    ap.add_argument("--fuzzylite-resolution", type=int, default=1000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    fis = pd7x7_fis()
    res: dict = {"system": "7x7 Mamdani, min/min/max, centroid", "cpus": os.cpu_count(),
                 "method": Evaluator(fis).method}
    res["ours_per_s_2_threads"] = bench_ours(fis, args.n, args.repeats, workers=min(2, os.cpu_count() or 1))
    res["ours_per_s_1_thread"] = bench_ours(fis, args.n, args.repeats, workers=1)
    # Headline: the better configuration (threads only help on an otherwise idle machine).
    res["ours_per_s"] = max(res["ours_per_s_2_threads"], res["ours_per_s_1_thread"])
    rng = np.random.default_rng(3)
    x = rng.uniform(-1, 1, (2, 20000))
    res["ours_vs_envelope_max_diff"] = float(np.max(np.abs(fis.evaluate(*x) - Evaluator(fis, method="envelope")
                                                           .evaluate(*x))))
    sk_rate, sk_err = bench_skfuzzy(fis, args.skfuzzy_n, args.skfuzzy_points)
    res.update(skfuzzy_per_s=sk_rate, skfuzzy_max_dev=sk_err, skfuzzy_points=args.skfuzzy_points,
               ratio_vs_skfuzzy=res["ours_per_s"] / sk_rate)
    fl_res = bench_fuzzylite(fis, args.fuzzylite_n, args.fuzzylite_resolution)
    if fl_res is None:
        res["fuzzylite"] = "not installed (pip install pyfuzzylite): skipped"
    else:
        res.update(fuzzylite_per_s=fl_res[0], fuzzylite_max_dev=fl_res[1],
                   fuzzylite_resolution=args.fuzzylite_resolution, ratio_vs_fuzzylite=res["ours_per_s"] / fl_res[0])
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    print(f"7x7 Mamdani FLC ({res['method']}), {res['cpus']} CPUs")
    print(f"  twsbr exact evaluate:   {res['ours_per_s']:12,.0f} evals/s (best of 2 threads: "
          f"{res['ours_per_s_2_threads']:,.0f}/s, 1 thread: {res['ours_per_s_1_thread']:,.0f}/s; batch {args.n:,}); "
          f"|inclusion-exclusion - envelope| <= {res['ours_vs_envelope_max_diff']:.1e}")
    print(f"  scikit-fuzzy compute(): {sk_rate:12,.1f} evals/s ({args.skfuzzy_points}-point aligned universe), "
          f"max deviation from exact {sk_err:.2e}  -> ratio {res['ratio_vs_skfuzzy']:,.0f}x")
    if fl_res is None:
        print(f"  pyfuzzylite: {res['fuzzylite']}")
    else:
        print(f"  pyfuzzylite vectorized: {fl_res[0]:12,.0f} evals/s (Centroid({args.fuzzylite_resolution})), "
              f"max deviation from exact {fl_res[1]:.2e}  -> ratio {res['ratio_vs_fuzzylite']:,.0f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
