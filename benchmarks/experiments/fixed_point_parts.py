"""Experiment: which part of the firmware's arithmetic costs what, closed loop, for a PD.

Tunes the PD baseline (``FlcTuner.fit_pd``, 60 s) on a dataset's identified model and scores it,
with the tuner's reported cost on ``--sets`` independent held-out sets, as the float PD, as its
exact FLC compiled and run in the firmware's bit-exact arithmetic, and as hybrids that run one
part of the firmware's step in float: the fuzzy term (the table on the quantised inputs, or the
exact PD term on the float or the quantised measurements), the wheel-speed path (integer filter
and position, or float) and the output rounding. The all-fixed hybrid equals the compiled
controller (a check of the hybrid). The per-set figures show how much one held-out set moves.

    python benchmarks/experiments/fixed_point_parts.py [--dataset prbs] [--seed 4] [--sets 4]
"""

import argparse

import numpy as np

from identified import identified_model
from twsbr.fuzzy.fixed_point import OMEGA_LSB_RAD_S, THETA_LSB_RAD, U_FRAC
from twsbr.tuning import FlcTuner
from twsbr.tuning.final import compile_program
from twsbr.tuning.fixedbank import FixedFLCBank, measurements_to_int
from twsbr.tuning.pdequiv import pd_equivalent
from twsbr.tuning.verify import ProgramSpace

ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
ap.add_argument("--dataset", default="prbs")
ap.add_argument("--seed", type=int, default=4)
ap.add_argument("--sets", type=int, default=4)
args = ap.parse_args()
model = identified_model(args.dataset)
tuner = FlcTuner(budget="60s", seed=args.seed)
baseline = tuner.fit_pd(model)
pd = baseline.parameters
st = tuner._setup(model)
program, report = compile_program(pd_equivalent(pd, st.start))
verifiers = [tuner._verifier({**st.common, "seed": s}, None) for s in range(1, args.sets + 1)]


class Hybrid(FixedFLCBank):
    """The firmware's step with parts in float: ``term`` fixed|float|float_q, ``speed`` and ``out`` fixed|float."""

    def __init__(self, programs, *, term, speed, out):
        super().__init__(programs)
        self.mode = (term, speed, out)

    def reset(self, batch):
        super().reset(batch)
        self.fvf = np.zeros((self.P, self.m))
        self.fp = np.zeros((self.P, self.m))

    def step(self, meas):
        P, m = self.P, self.m
        th, om, sp = (q.reshape(P, m) for q in measurements_to_int(meas))
        term, speed, out = self.mode
        if term == "fixed":
            uf = self.fuzzy_term(th, om).astype(float)
        elif term == "float_q":
            uf = (pd["Kp"] * th * THETA_LSB_RAD + pd["Kd"] * om * OMEGA_LSB_RAD_S) * (1 << U_FRAC)
        else:
            uf = (pd["Kp"] * meas.theta.reshape(P, m) + pd["Kd"] * meas.omega.reshape(P, m)) * (1 << U_FRAC)
        if speed == "fixed":
            uv = self.speed_term(sp).astype(float)
        else:
            v = meas.speed.reshape(P, m)
            self.fvf += meas.dt / (pd["tau"] + meas.dt) * (v - self.fvf)
            self.fp = np.clip(self.fp + v * meas.dt, -255.0 / pd["Kx"], 255.0 / pd["Kx"])
            uv = np.clip(pd["Kv"] * self.fvf + pd["Kx"] * self.fp, -255.0, 255.0) * (1 << U_FRAC)
        s = uf + uv
        u = np.floor((s + (1 << (U_FRAC - 1))) / (1 << U_FRAC)) if out == "fixed" else s / (1 << U_FRAC)
        return np.clip(u, -255, 255).reshape(-1)


class HybridSpace:
    n = 1

    def __init__(self, **mode):
        self.mode = mode

    def bank(self, X):
        return Hybrid([program] * len(np.atleast_2d(X)), **self.mode)


def show(label, costs):
    print(f"{label:<34} {np.mean(costs):.4f}  per set {' '.join(f'{c:.4f}' for c in costs)}", flush=True)


print(f"{args.dataset} seed {args.seed}: PD {', '.join(f'{k} {v:.4g}' for k, v in pd.items())}; "
      f"reported {baseline.cost:.4f} float, {baseline.fixed_cost:.4f} fixed; table {report['shape']}")
show("float PD", [v.score(st.pd_space, np.asarray(baseline.x)[None]).cost[0] for v in verifiers])
show("compiled exact FLC (firmware)", [v.score(ProgramSpace([program]), np.zeros((1, 1))).cost[0] for v in verifiers])
for mode in (dict(term="fixed", speed="fixed", out="fixed"), dict(term="float", speed="float", out="float"),
             dict(term="fixed", speed="float", out="fixed"), dict(term="float", speed="fixed", out="fixed"),
             dict(term="float_q", speed="float", out="fixed"), dict(term="float", speed="float", out="fixed")):
    show(" ".join(f"{k}={v}" for k, v in mode.items()),
         [v.score(HybridSpace(**mode), np.zeros((1, 1))).cost[0] for v in verifiers])
