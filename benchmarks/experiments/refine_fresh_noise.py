"""Experiment: the refinement on fresh noise against one fixed noise set, and its step size.

For a bundled dataset: identify the robot from its log, run the tuner's
global search (the PD stage of ``FlcTuner.fit``, 60 s plan), then refine
from the best PD -- in the FLC space (the PD's exact FLC as the start) and
in the PD space -- with CMA-ES for ``--generations`` generations, on one
fixed noise set or on fresh noise every generation, for each ``--sigma``.
Every result (the start, the best point seen, the final mean) is scored on
``--sets`` independent held-out noise sets (the tuner's reported cost with
other seeds: 3 realisations each, the 30 s settle term over 32 x 3 runs), so
the figures estimate the true cost, not the luck of one noise draw.

    python benchmarks/experiments/refine_fresh_noise.py validation [--sigma 0.02 0.05] [--generations 14]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from twsbr.tuning import FlcTuner
from twsbr.tuning.executor import evaluate
from twsbr.tuning.fixedbank import candidate_program
from twsbr.tuning.optimizers import CMAES
from twsbr.tuning.problem import TuningProblem
from twsbr.tuning.refine import generation_seed
from twsbr.tuning.verify import ProgramSpace, Verifier

from identified import identified_model  # benchmarks/experiments/identified.py


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dataset")
    ap.add_argument("--sigma", type=float, nargs="+", default=[0.02, 0.05])
    ap.add_argument("--generations", type=int, default=14)
    ap.add_argument("--sets", type=int, default=4)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    model = identified_model(args.dataset)
    tuner = FlcTuner(budget="60s", seed=args.seed)
    st = tuner._setup(model)  # the tuner's own ensemble, spaces, plan and problems
    flc, pd, common = st.flc_space, st.pd_space, st.common
    verifier = tuner._verifier(common, None)
    stage, _ = tuner._global_pd(st, verifier, None, lambda p: (lambda X: evaluate(p, X)), lambda *a: None)
    print(f"{args.dataset}: PD stage {stage.parameters}", flush=True)

    def run(space, x0, sigma, fresh):
        calls = [0]

        def f(X):
            seed = generation_seed(args.seed, calls[0]) if fresh else args.seed
            calls[0] += 1
            return TuningProblem(space, model="nonlinear", horizon=5.0, **{**common, "seed": seed}).evaluate(X)

        res = CMAES(generations=args.generations, popsize=24, init_sigma=sigma).minimize(f, space.n, x0=x0[None],
                                                                                        seed=args.seed + 13)
        return [x0, res.x, res.mean]

    def true_cost(space, X):
        out = []
        for k in range(args.sets):
            v = Verifier(common={**common, "seed": 1000 + k}, horizon=5.0, verify_horizon=30.0, settle_runs=32,
                         realisations=3)
            out.append(v.score(space, X, constraint=np.zeros(len(X))).cost)
        return np.mean(out, axis=0), np.std(out, axis=0) / np.sqrt(args.sets)

    x_flc = flc.from_pd(stage.parameters)
    for sigma in args.sigma:
        for fresh in (False, True):
            pts = run(flc.with_arithmetic("fixed"), x_flc, sigma, fresh)
            ps = ProgramSpace([candidate_program(flc.describe(x)) for x in pts])
            m, se = true_cost(ps, np.arange(3, dtype=float)[:, None])
            print(f"FLC sigma {sigma} {'fresh' if fresh else 'fixed'} noise: start / best / mean = "
                  + " / ".join(f"{a:.4f}±{b:.4f}" for a, b in zip(m, se)), flush=True)
            pts = run(pd, np.asarray(stage.x), sigma, fresh)
            m, se = true_cost(pd, np.vstack(pts))
            print(f"PD  sigma {sigma} {'fresh' if fresh else 'fixed'} noise: start / best / mean = "
                  + " / ".join(f"{a:.4f}±{b:.4f}" for a, b in zip(m, se)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
