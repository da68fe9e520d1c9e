"""Coverage of the 95 % confidence intervals over 20 simulated robots (one batched simulation).

Each robot's parameters are drawn away from the defaults; 60 s of PRBS at
+/-40 counts on the PD + wheel-speed controller with the realistic sensor
model. The test prints the coverage of every parameter and the largest
relative errors, and checks the accuracy targets on every seed.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from test_sysid_helpers import TRUTH_NAMES, draw_params, simulate_logs
from twsbr.plant import RobotParams

SEEDS = 20


def _fit(args):
    truth, df = args
    from twsbr.sysid.pipeline import IdentifyConfig, identify

    known = RobotParams(m=truth.m, M=truth.M, R=truth.R, Jw=truth.Jw)
    res = identify(df, known=known, config=IdentifyConfig(blackbox=False, validation=False, holdout=0.0))
    return {n: (res.estimates[n].value, res.estimates[n].std, res.estimates[n].ci95, res.estimates[n].identifiable)
            for n in TRUTH_NAMES}


@pytest.mark.slow
def test_confidence_interval_coverage_over_20_seeds():
    rng = np.random.default_rng(2024)
    robots = [draw_params(rng) for _ in range(SEEDS)]
    t0 = time.perf_counter()
    logs = simulate_logs(robots, kind="prbs", controller="pd", seed=7000, truth=False)   # one batch of 20
    t_sim = time.perf_counter() - t0
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=min(2, os.cpu_count() or 1)) as pool:
        results = list(pool.map(_fit, zip(robots, logs)))
    t_fit = time.perf_counter() - t0
    print(f"\nsimulated {SEEDS} x 60 s in {t_sim:.1f} s (one batch); identified in {t_fit:.1f} s")
    print(f"{'param':8s} {'coverage':>8s} {'max |rel err|':>14s} {'mean z':>7s} {'std z':>6s}")
    coverage = {}
    for n in TRUTH_NAMES:
        truth = np.array([getattr(r, n) for r in robots])
        est = np.array([res[n][0] for res in results])
        std = np.array([res[n][1] for res in results])
        inside = np.array([res[n][2][0] <= t <= res[n][2][1] for res, t in zip(results, truth)])
        z = (est - truth) / std
        rel = np.abs(est / truth - 1)
        coverage[n] = float(inside.mean())
        print(f"{n:8s} {coverage[n]:8.2f} {rel.max():14.4f} {z.mean():+7.2f} {z.std():6.2f}")
        if n in ("l", "Jc", "Ku", "mu1"):
            assert rel.max() < 0.05
        if n == "dead":
            assert np.max(np.abs(est - truth)) <= 2.0
        if n == "mu0":
            ok = (rel < 0.25) | np.array([(not res[n][3]) and res[n][2][0] <= t <= res[n][2][1]
                                          for res, t in zip(results, truth)])
            assert ok.all()
    pooled = float(np.mean(list(coverage.values())))
    print(f"pooled coverage {pooled:.3f} over {len(TRUTH_NAMES)} parameters x {SEEDS} seeds")
    assert pooled >= 0.90
    assert min(coverage.values()) >= 0.85, coverage
