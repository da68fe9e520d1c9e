"""Experiment: the tuning issue's cost target over seeds and budgets.

For each bundled dataset and seed: identify the robot from its log as
``tests/test_tuning_targets.py`` does, tune the FLC (``FlcTuner.fit``) and the PD
baseline at equal budget (``FlcTuner.fit_pd``), and print the reported costs
(FLC, compiled table in fixed point; PD in float / as its exact table in fixed
point; ``fit``'s own best PD, the one its FLC refinement starts from; whether
the result is a tuned surface or that PD as an exact FLC) and whether
the FLC is no higher than the PD.
The pairs run in two worker processes.

    python benchmarks/experiments/targets_over_seeds.py [--datasets prbs,validation] [--seeds 1,2,3,4] [--budget 60s]
        [--tuner-options '{"heldout_pd": 12}'] [--no-baseline]
"""

import argparse
import concurrent.futures as cf
import json
import multiprocessing


def _pair(job):
    from identified import identified_model
    from twsbr.tuning import FlcTuner

    name, seed, budget, options, baseline = job
    model = identified_model(name)
    tuner = FlcTuner(budget=budget, seed=seed, **options)
    flc = tuner.fit(model)
    pd = tuner.fit_pd(model) if baseline else None
    nan = float("nan")
    return {"name": name, "seed": seed, "flc": flc.cost, "pd": pd.cost if pd else nan,
            "pd_fixed": pd.fixed_cost if pd else nan,
            "own_pd": flc.pd.cost, "own_pd_fixed": flc.pd.fixed_cost, "truncated": flc.truncated,
            "kind": flc.flc.parameters.get("structure", "flc")}


def main():
    from twsbr.datasets import bundled

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--datasets", default=",".join(bundled.names()))
    ap.add_argument("--seeds", default="1,2,3,4")
    ap.add_argument("--budget", default="60s")
    ap.add_argument("--tuner-options", default="{}", help="FlcTuner keyword arguments, as a JSON object")
    ap.add_argument("--no-baseline", action="store_true",
                    help="tune the FLC only (the PD baseline does not depend on the FLC part's options)")
    args = ap.parse_args()
    options = json.loads(args.tuner_options)
    jobs = [(n, int(s), args.budget, options, not args.no_baseline)
            for s in args.seeds.split(",") for n in args.datasets.split(",")]
    held = 0
    print(f"{'dataset':<11} {'seed':>4} {'FLC':>7} {'PD float':>8} {'PD fixed':>8} {'fit PD':>9} {'result':>13}  FLC <= PD float")
    with cf.ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("forkserver")) as pool:
        for o in pool.map(_pair, jobs):
            ok = o["flc"] <= o["pd"]
            held += ok
            print(f"{o['name']:<11} {o['seed']:>4} {o['flc']:>7.4f} {o['pd']:>8.4f} {o['pd_fixed']:>8.4f} "
                  f"{o['own_pd']:>9.4f} {o['kind']:>13}  {'yes' if ok else 'no'}{' (truncated)' if o['truncated'] else ''}",
                  flush=True)
    print(f"FLC no higher than the float PD baseline on {held} of {len(jobs)} dataset/seed pairs")


if __name__ == "__main__":
    main()
