"""Experiment: the firmware's fixed-point core against the float PD, open loop, on the same measurements.

The PD (default: the bench robot's best PD of docs/tuning.md) runs as its exact FLC
(``pd_equivalent``, compiled) in the firmware's arithmetic and as the float ``PDBank``, on 64
random 10 s sequences of tilt, rate and encoder-quantised wheel speed; prints the difference of the
commands (fixed point minus the float command rounded to counts).

    python benchmarks/experiments/fixed_vs_float_pd.py [--Kp 460 --Kd 20 --Kv 623 --Kx 19 --tau 0.021]
"""

import argparse

import numpy as np
from twsbr.plant.control import Measurements
from twsbr.tuning.population import PDBank
from twsbr.tuning.pdequiv import pd_equivalent
from twsbr.tuning.final import compile_program
from twsbr.tuning.tuner import resolve_start
from twsbr.fuzzy.controllers import LutController
ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
for name, default in (("Kp", 460.1), ("Kd", 19.92), ("Kv", 623.4), ("Kx", 19.01), ("tau", 0.02099)):
    ap.add_argument(f"--{name}", type=float, default=default)
pd = vars(ap.parse_args())
start = resolve_start("sugeno7x7")
prog, _ = compile_program(pd_equivalent(pd, start))
B, T, dt = 64, 2000, 0.005
rng = np.random.default_rng(0)
t = np.arange(T) * dt
th = 0.02 * np.sin(2 * np.pi * rng.uniform(0.3, 3, B)[None] * t[:, None] + rng.uniform(0, 6, B)[None]) + 0.002 * rng.standard_normal((T, B))
om = np.gradient(th, dt, axis=0)
sp = np.round(0.15 * np.sin(2 * np.pi * rng.uniform(0.1, 1, B)[None] * t[:, None]) / 0.0561) * 0.0561
x = np.cumsum(sp, axis=0) * dt
f = PDBank(Kp=np.array([pd["Kp"]]), Kd=np.array([pd["Kd"]]), Kv=np.array([pd["Kv"]]), Kx=np.array([pd["Kx"]]), tau=np.array([pd["tau"]]))
f.reset(B); g = LutController(prog); g.reset(B)
du = []
for k in range(T):
    m = Measurements(theta=th[k], omega=om[k], speed=sp[k], x=x[k], accel_raw=np.zeros((B, 3), int), gyro_raw=np.zeros((B, 3), int), enc=np.zeros(B, int), dt=dt)
    uf = f.step(m); ug = g.step(m)
    du.append(ug - np.round(uf))
du = np.array(du)
print("u fixed - round(u float): mean %.3f, mean|.| %.3f, max|.| %.1f" % (du.mean(), np.abs(du).mean(), np.abs(du).max()))
print("mean over time windows:", [round(float(du[i:i+400].mean()), 3) for i in range(0, T, 400)])
