"""Experiment: the table's origin refinement, closed loop -- a PD in float against its exact FLC in fixed point.

The PD (default: the bench robot's best PD of docs/tuning.md) is scored with the tuner's
reported cost (5 s search cost over 6 held-out realisations plus the 30 s settle term, the
default robot and ensemble of a 60 s tune) on 4 independent held-out sets: as the float
``PDBank``, and as its exact FLC (``pd_equivalent``) compiled with each ``--origin-step``
(0: the vertices only) and run in the firmware's bit-exact arithmetic. Prints the table
shapes and the costs (mean and per set).

    python benchmarks/experiments/origin_refinement.py [--origin-step 0 0.25 0.0625] [--Kp 460 ...]
"""

import argparse

import numpy as np

from twsbr.plant import RobotParams
from twsbr.tuning import FlcTuner
from twsbr.tuning.final import compile_program
from twsbr.tuning.pdequiv import pd_equivalent
from twsbr.tuning.space import GAIN_BOUNDS
from twsbr.tuning.verify import ProgramSpace

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--origin-step", type=float, nargs="+", default=[0.0, 0.25, 0.0625])
ap.add_argument("--sets", type=int, default=4, help="independent held-out sets (default 4)")
for name, default in (("Kp", 460.1), ("Kd", 19.92), ("Kv", 623.4), ("Kx", 19.01), ("tau", 0.02099)):
    ap.add_argument(f"--{name}", type=float, default=default)
args = ap.parse_args()
pd = {k: getattr(args, k) for k in ("Kp", "Kd", "Kv", "Kx", "tau")}
tuner = FlcTuner(budget="60s", seed=1)
st = tuner._setup(RobotParams())
x = np.array([GAIN_BOUNDS[k].unit(pd[n]) for k, n in zip(st.pd_space.names, ("Kp", "Kd", "Kv", "Kx", "tau"))])
verifiers = [tuner._verifier({**st.common, "seed": s}, None) for s in range(1, args.sets + 1)]


def show(label, costs):
    print(f"{label:<38} {np.mean(costs):.4f}  per set {' '.join(f'{c:.4f}' for c in costs)}", flush=True)


show("float PD", [v.score(st.pd_space, x[None]).cost[0] for v in verifiers])
for step in args.origin_step:
    program, report = compile_program(pd_equivalent(pd, st.start), origin_step=step)
    show(f"exact FLC, origin step {step:g} ({report['shape'][0]}x{report['shape'][1]})",
         [v.score(ProgramSpace([program]), np.zeros((1, 1))).cost[0] for v in verifiers])
