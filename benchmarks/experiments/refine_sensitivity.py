"""Experiment: how the FLC refinement's start responds to a step along each coordinate.

The FLC refinement starts from the FLC that acts as the best PD (``FlcSpace.from_pd``). This
script tunes the PD baseline (``FlcTuner.fit_pd``, 60 s) on a dataset's identified model, puts
its PD into the FLC space, and scores the start and the ``2 n`` points ``x +/- h e_i`` (the
firmware's fixed-point arithmetic, the search's 5 s runs, mean over ``--noise`` noise sets).
It prints the change of the search cost per coordinate: where the PD's gains sit at cliffs, an
isotropic step as large as the PD refinement's makes most of a generation worse than its start.

    python benchmarks/experiments/refine_sensitivity.py [--dataset added_mass] [--seed 1] [--step 0.02]
"""

import argparse

import numpy as np

from identified import identified_model
from twsbr.tuning import FlcTuner
from twsbr.tuning.problem import TuningProblem

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--dataset", default="added_mass")
ap.add_argument("--seed", type=int, default=1)
ap.add_argument("--step", type=float, default=0.02)
ap.add_argument("--noise", type=int, default=2, help="noise sets averaged over (default 2)")
args = ap.parse_args()
model = identified_model(args.dataset)
tuner = FlcTuner(budget="60s", seed=args.seed)
pd = tuner.fit_pd(model).parameters
st = tuner._setup(model)
space = st.flc_space.with_arithmetic("fixed")
x0 = space.from_pd(pd)
X = [x0]
for i in range(space.n):
    for sign in (1, -1):
        x = x0.copy()
        x[i] = np.clip(x[i] + sign * args.step, 0.0, 1.0)
        X.append(x)
X = np.array(X)
costs = [TuningProblem(space, model="nonlinear", horizon=tuner.horizon, **{**st.common, "seed": 101 + k}).evaluate(X)
         for k in range(args.noise)]
f = np.mean(costs, axis=0)
print(f"{args.dataset} seed {args.seed}: PD {', '.join(f'{k} {v:.4g}' for k, v in pd.items())}")
print(f"start (the PD as an FLC): search cost {f[0]:.4f}; change at +/-{args.step:g}:")
for i, name in enumerate(space.names):
    print(f"  {name:<10} x {x0[i]:.3f}   +h {f[1 + 2 * i] - f[0]:+.4f}   -h {f[2 + 2 * i] - f[0]:+.4f}")
