"""The tuning issue's targets, on every bundled dataset: identified model and ground-truth robot.

For each dataset: identify the robot from its log (``twsbr.sysid``), tune
the FLC on the identified model with a 60 s budget, and check the tuned
controller -- as the firmware runs it (compiled table, bit-exact fixed
point) -- on the identified model *and* on the dataset's ground-truth robot:

- from 0.1 rad it settles to +/-0.01 rad within 1.0 s and stays there for 30 s
  (the nominal robot, four sensor-noise realisations the tuner never saw);
- it stays up with +50 % chassis mass and with Ku -20 % / +20 % (no retuning);
- it recovers from the largest initial tilt at which the best PD still recovers;
- its cost is no higher than the best PD found with the same budget: the
  reported cost of both, taken again on noise that picked neither (below).

The datasets run in two worker processes (about 4.5 minutes on 2 quiet cores).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing

import numpy as np
import pytest

pytestmark = pytest.mark.slow

BUDGET = "60s"
#: Sensor-noise realisations of the nominal robot's 30 s run from 0.1 rad.
NOMINAL_SEEDS = 4
#: The cost comparison's noise: FRESH_SETS independent sets of the tuner's held-out size
#: (FlcTuner.rescore), from tuning seeds FRESH_SEED, FRESH_SEED + 1, ... (never the tuner's seed 1).
FRESH_SEED = 10001
FRESH_SETS = 2


def _datasets():
    from twsbr.datasets import bundled

    return list(bundled.names())


def _check(result, pd_params, model) -> dict:
    from twsbr.fuzzy.controllers import LutController
    from twsbr.plant.metrics import tilt_metrics
    from twsbr.plant.scenario import Scenario
    from twsbr.plant.simulate import simulate
    from twsbr.tuning.compare import _pd_controller, recovery_limit

    p = model.params
    # The nominal robot with NOMINAL_SEEDS sensor-noise realisations (none of them the tuner's),
    # then the perturbed robots.
    robots = [p] * NOMINAL_SEEDS + [p.with_added_mass(0.5 * p.m), p.replace(Ku=0.8 * p.Ku), p.replace(Ku=1.2 * p.Ku)]
    res = simulate(robots, LutController(result.program),
                   scenario=[Scenario(tilt=0.1, seed=11 + i) for i in range(len(robots))],
                   duration=30.0, sensors=model.sensors)
    m = tilt_metrics(res.t, res.states[:, :, 1], res.u, fell=res.fell, fall_time=res.fall_time)
    rec = recovery_limit({"best_pd": _pd_controller(pd_params), "tuned_flc": LutController(result.program)}, p,
                         model.sensors, seed=3)
    pd_max = rec["best_pd"]["max_tilt"]
    tilts = rec["tuned_flc"]["tilts"]
    flc_ok_at_pd_max = bool(rec["tuned_flc"]["recovered"][tilts.index(pd_max)]) if pd_max in tilts else True
    return {"settling": m.settling_time[:NOMINAL_SEEDS].tolist(), "fell": m.fell.tolist(), "pd_max_tilt": pd_max,
            "flc_max_tilt": rec["tuned_flc"]["max_tilt"], "flc_recovers_at_pd_max": flc_ok_at_pd_max}


def _pipeline(name: str) -> dict:
    from twsbr.datasets import bundled
    from twsbr.plant.params import load_robot
    from twsbr.plant.sensors import SensorConfig
    from twsbr.sysid.pipeline import identify
    from twsbr.tuning import FlcTuner, TuningModel

    df, _ = bundled.load(name)
    truth, extra = load_robot(bundled.robot_file(name))
    # What the user knows: the masses and the wheel; everything else starts from the defaults.
    known = truth.replace(l=0.02, Jc=7.8e-4, Ku=2.5e-3, mu0=0.1, mu1=0.0107, dead=8.0, coulomb=0.002)
    ident = identify(df, known=known)
    model = TuningModel.from_identification(ident, source=name)
    truth_model = TuningModel.from_params(truth, sensors=SensorConfig.from_dict(extra.get("sensors", {})))
    tuner = FlcTuner(budget=BUDGET, seed=1)
    result = tuner.fit(model)
    pd_full = tuner.fit_pd(model)
    fresh = tuner.rescore(model, [result, pd_full, tuner.pd_program(pd_full)], noise_seed=FRESH_SEED,
                          sets=FRESH_SETS)
    return {
        "name": name,
        "cost": result.cost,
        "pd_stage_cost": result.pd.cost,
        "pd_full_cost": pd_full.cost,
        "pd_full_fixed_cost": pd_full.fixed_cost,
        "pd_stage_fixed_cost": result.pd.fixed_cost,
        "fresh": dict(zip(("flc", "pd_full", "pd_full_fixed"), fresh.mean(axis=0).tolist())),
        "fresh_sets": fresh.tolist(),
        "chosen": [f.get("kind") for f in result.finalists],
        "finalists": [round(f["cost"], 4) for f in result.finalists],
        "truncated": result.truncated,
        "identified": _check(result, result.pd.parameters, model),
        "truth": _check(result, result.pd.parameters, truth_model),
    }


@pytest.fixture(scope="module")
def outcomes():
    names = _datasets()
    ctx = multiprocessing.get_context("forkserver")
    with cf.ProcessPoolExecutor(max_workers=2, mp_context=ctx) as pool:
        out = list(pool.map(_pipeline, names))
    for o in out:
        print(o)
    return {o["name"]: o for o in out}


@pytest.mark.parametrize("name", _datasets())
@pytest.mark.parametrize("robot", ["identified", "truth"])
def test_stays_up_from_the_initial_tilt(outcomes, name, robot):
    assert not any(outcomes[name][robot]["fell"][:NOMINAL_SEEDS])


@pytest.mark.parametrize("name", _datasets())
@pytest.mark.parametrize("robot", ["identified", "truth"])
def test_settles_within_one_second_and_stays(outcomes, name, robot):
    o = outcomes[name][robot]
    assert not any(o["fell"][:NOMINAL_SEEDS])
    assert max(o["settling"]) <= 1.0, f"{name}/{robot}: settles at {o['settling']} s"


@pytest.mark.parametrize("name", _datasets())
@pytest.mark.parametrize("robot", ["identified", "truth"])
def test_stays_up_with_added_mass_and_ku_changes(outcomes, name, robot):
    assert not any(outcomes[name][robot]["fell"]), outcomes[name][robot]


@pytest.mark.parametrize("name", _datasets())
@pytest.mark.parametrize("robot", ["identified", "truth"])
def test_recovers_where_the_best_pd_recovers(outcomes, name, robot):
    o = outcomes[name][robot]
    assert o["flc_recovers_at_pd_max"], o


# The tuned FLC (compiled table, fixed point) against the PD searched with the whole budget
# (FlcTuner.fit_pd), scored with its own float controller and, as the firmware would run it, as its
# exact FLC. The reported costs (printed) are taken on the held-out noise that also picked each result
# among its candidates, the baseline among 24 and then 4 PDs, the FLC among 3 finalists and the PD's
# exact FLC: they flatter the baseline more. So the contest is the same cost on FRESH_SETS noise sets that
# picked neither (FlcTuner.rescore). Seed 1, fresh: prbs 0.2025 against 0.2064 / 0.2069 fixed,
# multisine 0.2104 against 0.2144 / 0.2147, added_mass 0.1855 against 0.1920 / 0.1926, validation
# 0.1973 against 0.2060 / 0.2071. Over seeds 1-8 it holds on 30 of 32 dataset/seed pairs against
# either PD (docs/tuning.md, "The cost target on fresh noise").
@pytest.mark.parametrize("name", _datasets())
def test_cost_no_higher_than_best_pd_with_the_same_budget(outcomes, name):
    o = outcomes[name]
    fresh = o["fresh"]
    assert np.isfinite(fresh["flc"]) and np.isfinite(o["cost"])
    assert fresh["flc"] <= fresh["pd_full"], o
    assert fresh["flc"] <= fresh["pd_full_fixed"], o
