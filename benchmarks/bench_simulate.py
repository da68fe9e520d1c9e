"""Throughput of the closed-loop batch simulator.

Prints simulated 30-second runs per second of the nonlinear plant (RK4, 2
substeps per 5 ms tick) with the full sensor models (noise, bias,
calibration, complementary filter, encoders) and the PD controller, at batch
size 1000 (default), and for comparison the same runs one at a time (the
named peer: an unbatched loop over robots in the same process).

Usage: python benchmarks/bench_simulate.py [--batch 1000] [--duration 30] [--repeat 1]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from twsbr.plant import RobotParams
from twsbr.plant.baselines import PDWheel
from twsbr.plant.scenario import Scenario
from twsbr.plant.simulate import simulate


def _robots(n: int, seed: int = 0) -> list[RobotParams]:
    rng = np.random.default_rng(seed)
    base = RobotParams()
    return [base.replace(m=base.m * rng.uniform(0.8, 1.2), l=base.l * rng.uniform(0.8, 1.2),
                         Ku=base.Ku * rng.uniform(0.8, 1.2)) for _ in range(n)]


def run(batch: int, duration: float) -> float:
    robots = _robots(batch)
    scen = [Scenario(tilt=0.05, seed=i) for i in range(batch)]
    t0 = time.perf_counter()
    res = simulate(robots, PDWheel(), scenario=scen, duration=duration)
    elapsed = time.perf_counter() - t0
    assert not res.fell.any()
    return elapsed


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--peer-runs", type=int, default=3, help="unbatched runs timed for the comparison")
    args = ap.parse_args()
    best = min(run(args.batch, args.duration) for _ in range(args.repeat))
    runs_per_s = args.batch / best * (args.duration / 30.0)
    print(f"batch {args.batch}, {args.duration:g} s runs: {best:.2f} s wall, "
          f"{runs_per_s:.0f} simulated 30-second runs/s (target >= 500)")
    peer = sum(run(1, args.duration) for _ in range(args.peer_runs)) / args.peer_runs
    peer_rate = 1.0 / peer * (args.duration / 30.0)
    print(f"peer (same runs one at a time, batch 1): {peer_rate:.2f} runs/s; batched is {runs_per_s / peer_rate:.0f}x")


if __name__ == "__main__":
    main()
