"""Speed of ``twsbr identify``: a 60 s and a 10-minute closed-loop log at 200 Hz.

Targets (2-core machine): 60 s log -> grey-box with confidence intervals plus
the linear model in <= 10 s; 10-minute log in <= 60 s. Prints the figures,
the time of each stage, the functions that dominate, and the ratio to a
named peer measured in the same process: the batch simulator producing the
same log (``twsbr.plant.simulate``).

Run: ``python benchmarks/bench_identify.py [--long-only|--short-only]``
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from test_sysid_helpers import draw_params, simulate_logs  # noqa: E402

from twsbr.plant import RobotParams  # noqa: E402
from twsbr.sysid.pipeline import IdentifyConfig, identify  # noqa: E402


def _case(duration: float, seed: int, *, profile: bool, full: bool):
    rng = np.random.default_rng(seed)
    truth = draw_params(rng)
    t0 = time.perf_counter()
    df = simulate_logs([truth], duration=duration, seed=seed, truth=False)[0]
    t_sim = time.perf_counter() - t0
    known = RobotParams(m=truth.m, M=truth.M, R=truth.R, Jw=truth.Jw)
    # The target: grey-box with confidence intervals plus the linear model.
    cfg = IdentifyConfig(blackbox=False, validation=False, holdout=0.0)
    prof = cProfile.Profile() if profile else None
    t0 = time.perf_counter()
    if prof:
        prof.enable()
    res = identify(df, known=known, config=cfg)
    if prof:
        prof.disable()
    t_core = time.perf_counter() - t0
    errs = {n: res.estimates[n].value / getattr(truth, n) - 1 for n in ("l", "Jc", "Ku", "mu1")}
    out = {"duration": duration, "samples": len(df), "simulate": t_sim, "core": t_core, "timing": res.timing,
           "windows": res.greybox.windows, "window": res.greybox.window, "iterations": res.greybox.iterations,
           "max_rel_err": max(abs(v) for v in errs.values())}
    if prof:
        s = io.StringIO()
        pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(6)
        out["profile"] = s.getvalue()
    if full:
        t0 = time.perf_counter()
        res_full = identify(df, known=known)
        out["full"] = time.perf_counter() - t0
        out["full_timing"] = res_full.timing
    return out


def _print(r, target):
    print(f"\n== {r['duration']:.0f} s log ({r['samples']} samples at 200 Hz) ==")
    print(f"grey-box with CIs + linear model: {r['core']:.2f} s   (target <= {target:.0f} s: "
          f"{'met' if r['core'] <= target else 'NOT met'})")
    t = r["timing"]
    print(f"  stages: initial least squares {t.get('initial', 0):.2f} s, grey-box prediction-error fit "
          f"{t.get('greybox', 0):.2f} s ({r['windows']} windows of {r['window']:.2f} s, {r['iterations']} "
          "Levenberg-Marquardt iterations)")
    print(f"  largest relative error of l, Jc, Ku, mu1: {100 * r['max_rel_err']:.2f} %")
    print(f"peer: the batch simulator made this log in {r['simulate']:.2f} s; identification/simulation = "
          f"{r['core'] / r['simulate']:.2f}")
    if "full" in r:
        ft = r["full_timing"]
        print(f"full `twsbr identify` (plus hold-out validation, residual tests, black-box model): {r['full']:.2f} s "
              f"(validation {ft.get('validation', 0):.2f} s, black-box {ft.get('blackbox', 0):.2f} s)")
    if "profile" in r:
        lines = [ln for ln in r["profile"].splitlines() if ln.strip()]
        print("  what dominates (top functions by own time):")
        start = next((i for i, ln in enumerate(lines) if ln.strip().startswith("ncalls")), 0)
        for ln in lines[start:start + 7]:
            print("   ", ln)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--short-only", action="store_true")
    ap.add_argument("--long-only", action="store_true")
    args = ap.parse_args(argv)
    if not args.long_only:
        _print(_case(60.0, 1, profile=True, full=True), 10.0)
    if not args.short_only:
        _print(_case(600.0, 2, profile=True, full=False), 60.0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
