"""Experiment: the cost target on noise that chose nothing.

The reported costs of ``FlcTuner.fit`` (the tuned FLC) and ``FlcTuner.fit_pd``
(the PD baseline) are taken on the held-out noise that also picked the best
PD and the FLC's finalists, so each is the lowest of several estimates on
that noise (a selection bias). This script tunes both as
``targets_over_seeds.py`` does and scores the two results again, with the
same reported cost, on ``--sets`` independent noise sets that neither search
nor selection saw (``FlcTuner.rescore`` with tuning seeds 10001, 10002,
..., as ``tests/test_tuning_targets.py`` does). It prints the reported
costs and the fresh ones (mean over the sets) of the FLC (compiled table,
fixed point) and of the PD (float and as its exact FLC in fixed point), and
the FLC's minus the float PD's on each set.

    python benchmarks/experiments/fresh_report.py [--datasets prbs,validation] [--seeds 1,2] [--sets 2]
        [--tuner-options '{"pd_refine_share": 0.25}'] [--no-baseline]

``--no-baseline`` tunes and re-scores the FLC only (its PD columns are NaN):
for options of the FLC part, which do not change ``fit_pd``'s result.
"""

import argparse
import concurrent.futures as cf
import json
import multiprocessing


def _pair(job):
    import math
    from types import SimpleNamespace

    import numpy as np

    from identified import identified_model
    from twsbr.tuning import FlcTuner

    name, seed, budget, sets, options, baseline = job
    model = identified_model(name)
    tuner = FlcTuner(budget=budget, seed=seed, **options)
    flc = tuner.fit(model)
    if baseline:
        pd = tuner.fit_pd(model)
        fresh = tuner.rescore(model, [flc, pd, tuner.pd_program(pd)], noise_seed=10001, sets=sets)
    else:
        pd = SimpleNamespace(cost=math.nan, fixed_cost=math.nan)
        fresh = np.pad(tuner.rescore(model, [flc], noise_seed=10001, sets=sets), ((0, 0), (0, 2)),
                       constant_values=math.nan)
    return {"name": name, "seed": seed, "flc": flc.cost, "pd": pd.cost, "pd_fixed": pd.fixed_cost,
            **{f"fresh_{k}": float(v) for k, v in zip(("flc", "pd", "pd_fixed"), fresh.mean(axis=0))},
            "set_diffs": (fresh[:, 0] - fresh[:, 1]).tolist()}


def main():
    from twsbr.datasets import bundled

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--datasets", default=",".join(bundled.names()))
    ap.add_argument("--seeds", default="1,2")
    ap.add_argument("--budget", default="60s")
    ap.add_argument("--sets", type=int, default=2, help="independent fresh noise sets (default 2)")
    ap.add_argument("--tuner-options", default="{}", help="FlcTuner keyword arguments, as a JSON object")
    ap.add_argument("--no-baseline", action="store_true", help="tune and re-score the FLC only")
    args = ap.parse_args()
    options = json.loads(args.tuner_options)
    jobs = [(n, int(s), args.budget, args.sets, options, not args.no_baseline)
            for s in args.seeds.split(",") for n in args.datasets.split(",")]
    held = {"reported": 0, "fresh": 0}
    print(f"{'dataset':<11} {'seed':>4}  reported FLC / PD / PD fixed   fresh FLC / PD / PD fixed   "
          "FLC - PD per set")
    with cf.ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("forkserver")) as pool:
        for o in pool.map(_pair, jobs):
            held["reported"] += o["flc"] <= o["pd"]
            held["fresh"] += o["fresh_flc"] <= o["fresh_pd"]
            print(f"{o['name']:<11} {o['seed']:>4}  {o['flc']:.4f} / {o['pd']:.4f} / {o['pd_fixed']:.4f}    "
                  f"{o['fresh_flc']:.4f} / {o['fresh_pd']:.4f} / {o['fresh_pd_fixed']:.4f}   "
                  + " ".join(f"{d:+.4f}" for d in o["set_diffs"]), flush=True)
    print(f"FLC no higher than the float PD: {held['reported']} of {len(jobs)} reported, "
          f"{held['fresh']} of {len(jobs)} on fresh noise")


if __name__ == "__main__":
    main()
