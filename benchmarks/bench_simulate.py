"""Throughput of the closed-loop batch simulator.

Prints simulated 30-second runs per second of the nonlinear plant (RK4 with
the default 1 substep per 5 ms tick, Coulomb friction) with the full sensor
models (noise, bias, calibration, complementary filter, encoders) and the PD
controller, at batch size 1000 (default), by wall-clock time and by process
CPU time (the machine may be shared: the load average is printed with each
figure), first run and best of ``--repeat``. Then the same with 2 RK4
substeps per tick (the accuracy of both is in docs/model.md, "Simulator
numerics"), and for comparison the same runs one at a time (the
named peer: an unbatched loop over robots in the same process).

The first run in a fresh process also pays the first touch of the ~440 MB
of results (page faults; expensive on this VM), later runs reuse the memory.

Usage: python benchmarks/bench_simulate.py [--batch 1000] [--duration 30] [--repeat 3]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from twsbr.plant import RobotParams
from twsbr.plant.baselines import PDWheel
from twsbr.plant.scenario import Scenario
from twsbr.plant.simulate import simulate

TARGET = 500.0  # simulated 30-second runs per second, batch 1000


def _robots(n: int, seed: int = 0) -> list[RobotParams]:
    rng = np.random.default_rng(seed)
    base = RobotParams()
    return [base.replace(m=base.m * rng.uniform(0.8, 1.2), l=base.l * rng.uniform(0.8, 1.2),
                         Ku=base.Ku * rng.uniform(0.8, 1.2)) for _ in range(n)]


def run(batch: int, duration: float, substeps: int = 1) -> tuple[float, float, float]:
    """One batch: (wall [s], process CPU [s], 1-min load average at the start)."""
    robots = _robots(batch)
    scen = [Scenario(tilt=0.05, seed=i) for i in range(batch)]
    load = os.getloadavg()[0]
    w0, c0 = time.perf_counter(), time.process_time()
    res = simulate(robots, PDWheel(), scenario=scen, duration=duration, substeps=substeps)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    assert not res.fell.any()
    return wall, cpu, load


def _rate(batch: int, duration: float, seconds: float) -> float:
    return batch / seconds * (duration / 30.0)


def report(label: str, batch: int, duration: float, runs: list[tuple[float, float, float]]) -> float:
    """Print first and best runs; return the best wall-clock throughput."""
    first = runs[0]
    best_wall = min(runs, key=lambda r: r[0])
    best_cpu = min(runs, key=lambda r: r[1])
    rw, rc = _rate(batch, duration, best_wall[0]), _rate(batch, duration, best_cpu[1])
    verdict = "meets" if rw >= TARGET else "below"
    print(f"{label}: batch {batch}, {duration:g} s runs, best of {len(runs)}: "
          f"{best_wall[0]:.2f} s wall -> {rw:.0f} runs/s ({verdict} the target of {TARGET:.0f}); "
          f"{best_cpu[1]:.2f} s CPU -> {rc:.0f} runs/s by CPU time; "
          f"first run {_rate(batch, duration, first[0]):.0f} runs/s wall, {_rate(batch, duration, first[1]):.0f} by CPU; "
          f"load {', '.join(f'{r[2]:.1f}' for r in runs)} on {os.cpu_count()} cores")
    return rw


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--peer-runs", type=int, default=3, help="unbatched runs timed for the comparison")
    args = ap.parse_args()
    b, d = args.batch, args.duration
    rate1 = report("default (RK4, 1 substep/tick)", b, d, [run(b, d, 1) for _ in range(args.repeat)])
    report("2 RK4 substeps/tick", b, d, [run(b, d, 2) for _ in range(args.repeat)])
    peer = [run(1, d, 1) for _ in range(args.peer_runs)]
    peer_wall = sum(r[0] for r in peer) / len(peer)
    peer_rate = _rate(1, d, peer_wall)
    print(f"peer (same runs one at a time, batch 1, default): {peer_rate:.2f} runs/s wall; "
          f"batched default is {rate1 / peer_rate:.0f}x")


if __name__ == "__main__":
    main()
