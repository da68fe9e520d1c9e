"""The refinement on fresh noise (twsbr.tuning.refine): seeds, the objective, determinism, candidates."""

from __future__ import annotations

import numpy as np
import pytest

from twsbr.plant import RobotParams
from twsbr.tuning.cost import CostSpec
from twsbr.tuning.problem import TuningProblem
from twsbr.tuning.refine import Refinement, _FreshNoise, generation_seed, refine
from twsbr.tuning.scenarios import parse_scenarios
from twsbr.tuning.space import PdSpace
from twsbr.tuning.verify import heldout_seed

# The PD stage's typical result on the default robot (a stabilising start for a short refinement).
START = {"Gp": 1300.0, "Gd": 65.0, "Kv": 1500.0, "Kx": 40.0, "tau": 0.025}


@pytest.fixture(scope="module")
def common():
    p = RobotParams()
    return dict(plants=(p, p.with_added_mass(0.5 * p.m)), scenarios=parse_scenarios("tilt=0.1,tilt=0.3"),
                cost=CostSpec(), seed=5, rate=200.0)


def test_generation_seeds_are_distinct_from_each_other_and_from_the_other_noise():
    seeds = [generation_seed(1, k) for k in range(50)]
    assert len(set(seeds)) == 50
    assert 1 not in seeds and heldout_seed(1) not in seeds
    assert generation_seed(1, 3) == generation_seed(1, 3) != generation_seed(2, 3)


def test_every_call_of_the_objective_sees_new_noise_shared_by_its_candidates(common):
    space = PdSpace(START)
    x = space.x0()
    f = _FreshNoise(space, common, 1.0, None)
    a = f(np.vstack([x, x]))
    b = f(x[None])
    assert a[0] == a[1]                       # one call: the same noise for every candidate
    assert b[0] != a[0]                       # the next call: other noise
    fixed = TuningProblem(space, model="nonlinear", horizon=1.0, **{**common, "seed": generation_seed(5, 1)})
    assert fixed.evaluate(x[None])[0] == b[0]  # call k is generation k's noise
    later = _FreshNoise(space, common, 1.0, None, first=1)
    assert later(x[None])[0] == b[0]           # a continued refinement starts at its first generation


def test_refine_is_deterministic_and_returns_distinct_candidates_in_the_box(common):
    space = PdSpace(START)
    kw = dict(common=common, generations=2, popsize=6, horizon=1.0)
    r = refine(space, [space.x0()], **kw)
    again = refine(space, [space.x0()], **kw)
    assert isinstance(r, Refinement)
    assert np.array_equal(r.mean, again.mean) and np.array_equal(r.best, again.best)
    assert r.evaluations == 1 + 3 * 6 and len(r.history) == 4
    assert {g.phase for g in r.history} == {"refine"}
    cands = r.candidates(4)
    assert len(cands) == 4 and np.array_equal(cands[0], r.mean)
    assert all(np.all((c >= 0) & (c <= 1)) for c in cands)
    assert all(not np.array_equal(a, b) for i, a in enumerate(cands) for b in cands[i + 1:])
