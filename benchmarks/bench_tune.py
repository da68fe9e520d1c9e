"""Benchmark of `twsbr tune`: a full tune on the nonlinear plant with table arithmetic.

Workload (the tuning issue's speed target): gains + membership functions of
the default (sugeno7x7) FLC, an ensemble of 8 plants (nominal, +50 % mass,
Ku -20 %/+20 %, 4 confidence-region samples) x 6 runs (tilts 0.1 and 0.3 rad
and a push, two noise seeds each), 5 s horizons at 200 Hz; the refinement runs the
firmware's fixed-point table arithmetic; the final table is compiled and
verified. Prints the wall time, the simulated runs per second (runs of the
search horizon), and, for reference, the throughput of one bare plant
simulation batch measured in the same process (peer:
``twsbr.plant.simulate.simulate`` with the plant's PD baseline).

It also measures the generation time per model (one generation of P
candidates, ``steps * (a + b * P * runs)`` seconds, fitted over P = 4..48) and
prints it next to the tuner's fixed cost model (``COST_MODEL``).

    python benchmarks/bench_tune.py [--budget 50s] [--workers N] [--compare-optimizers]

``--workers`` evaluates the generations on a process pool (``twsbr tune
--workers``; default: one per core, as a user of the 2-core machine would
run it; ``--workers 1``: one process). The plan, and so the result, does not
depend on it.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from twsbr.plant import RobotParams
from twsbr.plant.baselines import PDWheel
from twsbr.plant.scenario import Scenario
from twsbr.plant.simulate import simulate
from twsbr.tuning import FlcTuner, TuningModel
from twsbr.tuning.tuner import COST_MODEL


def _runs(result) -> int:
    """Simulated runs of the search (candidates x plants x scenarios, all phases)."""
    m = len(result.ensemble) * len(result.scenarios)
    return (result.pd.evaluations + result.flc.evaluations) * m


def _measure_cost_model(model) -> dict:
    """Fitted (a, b) of one generation, per model: the PD on the linear model, the FLC in fixed point."""
    from twsbr.tuning.ensemble import build_ensemble, parse_robust
    from twsbr.tuning.problem import TuningProblem
    from twsbr.tuning.scenarios import parse_scenarios
    from twsbr.tuning.space import FlcSpace, PdSpace
    from twsbr.fuzzy.presets import preset

    ens = build_ensemble(model, parse_robust(None), seed=1)
    scen = parse_scenarios(None)
    runs = len(ens) * len(scen)
    flc = FlcSpace(preset("sugeno7x7"), tune=("gains", "mfs"))
    rng = np.random.default_rng(0)
    out = {}
    for name, space, horizon, x0 in (("linear", PdSpace(), 3.0, PdSpace().x0()),
                                     ("nonlinear", flc.with_arithmetic("fixed"), 5.0, flc.x0())):
        problem = TuningProblem(space, plants=ens.params, scenarios=scen, model=name, horizon=horizon,
                                sensors=model.sensors, linear_nominal=model.linear(200.0) if name == "linear" else None)
        rows, times = [], []
        for P in (4, 12, 24, 48):
            X = np.clip(x0 + 0.02 * rng.standard_normal((P, space.n)), 0.0, 1.0)
            problem.evaluate(X[:2])
            best = min(_timed(problem.evaluate, X) for _ in range(2))
            rows.append([problem.steps, problem.steps * P * runs])
            times.append(best)
        out[name] = tuple(float(v) for v in np.linalg.lstsq(np.array(rows, float), np.array(times), rcond=None)[0])
    return out


def _timed(f, *a) -> float:
    t0 = time.perf_counter()
    f(*a)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budget", default="50s")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help="process-pool workers (default: one per core; 1: one process, no pool)")
    ap.add_argument("--compare-optimizers", action="store_true",
                    help="also run the same tune with CMA-ES and print both costs")
    args = ap.parse_args(argv)
    model = TuningModel.from_params(RobotParams(), rel_std=0.03)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"machine: {os.cpu_count()} cores, load average {load:.2f} at start")

    # Peer: one bare batch of the plant simulator (same size as a search generation, 5 s).
    B = 24 * 16
    t0 = time.perf_counter()
    simulate(RobotParams(), PDWheel(), scenario=[Scenario(tilt=0.1, seed=i % 16) for i in range(B)], duration=5.0)
    peer = B / (time.perf_counter() - t0)
    print(f"peer: plant simulator with the PD baseline, batch of {B} x 5 s: {peer:.0f} runs/s")

    for opt in (["de", "cmaes"] if args.compare_optimizers else ["de"]):
        t0 = time.perf_counter()
        r = FlcTuner(budget=args.budget, seed=args.seed, optimizer=opt, workers=args.workers).fit(model)
        wall = time.perf_counter() - t0
        runs = _runs(r)
        print(f"[{opt}] full tune (gains+mfs, {len(r.ensemble)} plants x {len(r.scenarios)} scenarios, "
              f"{r.options['horizon']} s horizons, fixed-point table arithmetic, workers {args.workers}): "
              f"wall {wall:.1f} s "
              f"(budget {r.options['budget_seconds']:.0f} s)")
        print(f"[{opt}] simulated runs: {runs} ({runs / wall:.0f} runs/s overall, "
              f"{runs / wall / peer:.2f} x the bare simulator peer)")
        print(f"[{opt}] plan {r.plan.to_dict()}")
        print(f"[{opt}] cost: tuned FLC {r.cost:.5f} (compiled table), best PD {r.pd.cost:.5f}, "
              f"start {r.start_cost:.5f}; table {r.lut_report.get('shape')} {r.lut_report.get('bytes')} B")
        if wall > 60.0:
            print(f"[{opt}] NOTE: above the 60 s target (load average {os.getloadavg()[0]:.2f})")
    print(f"cost model constants (a [s/tick], b [s/run tick], c [s/candidate]): {COST_MODEL}")
    for name, (a, b) in _measure_cost_model(model).items():
        ma, mb, _ = COST_MODEL[name]
        print(f"measured {name}: a {a:.2e} s/tick, b {b:.2e} s/run tick "
              f"(cost model / measured: a {ma / a:.1f}x, b {mb / b:.1f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
