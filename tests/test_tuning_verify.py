"""The tuner's reported cost (twsbr.tuning.verify): held-out noise, hard constraints, settle term."""

from __future__ import annotations

import numpy as np
import pytest

from twsbr.plant import RobotParams
from twsbr.tuning.cost import FALL_PENALTY, CostSpec
from twsbr.tuning.nlsim import noise_seed
from twsbr.tuning.scenarios import parse_scenarios
from twsbr.tuning.space import PdSpace
from twsbr.tuning.verify import Verifier, constraint_spec, heldout_seed, settle_spec


def _verifier(**kw) -> Verifier:
    p = RobotParams()
    common = dict(plants=(p, p.with_added_mass(0.5 * p.m)), scenarios=parse_scenarios("tilt=0.1,push=0.05"),
                  cost=CostSpec(), sensors=None, seed=5, rate=200.0)
    from twsbr.plant.sensors import SensorConfig

    common["sensors"] = SensorConfig()
    return Verifier(common=common, **{"horizon": 1.0, "verify_horizon": 3.0, "settle_runs": 2, "realisations": 2,
                                      **kw})


def _points():
    sp = PdSpace()
    good = sp.x0()
    limp = np.zeros(sp.n)  # the smallest gains of the box: the robot falls
    return sp, np.vstack([good, limp])


def test_heldout_noise_is_not_the_searchs():
    # The held-out base seed gives noise seeds disjoint from the search's for any realistic run count.
    for seed in (0, 1, 5, 123):
        search = {noise_seed(seed, s, e, 6) for e in range(16) for s in range(6)}
        held = {noise_seed(heldout_seed(seed), s, e, 12) for e in range(16) for s in range(12)}
        assert not search & held
        assert heldout_seed(seed) == heldout_seed(seed)
    assert heldout_seed(1) != heldout_seed(2)


def test_the_cost_specs_keep_only_what_they_say():
    c = constraint_spec(CostSpec())
    assert (c.w_itae, c.w_ise, c.w_effort, c.w_chatter, c.w_x, c.w_band, c.w_settle, c.w_nominal) == (0,) * 8
    s = settle_spec(CostSpec(band=0.02))
    assert s.w_settle == 1.0 and s.band == 0.02 and s.w_itae == 0.0 and s.w_nominal == 0.0


def test_score_terms_and_constraints():
    v = _verifier()
    sp, X = _points()
    sc = v.score(sp, X)
    good, limp = sc.at(0), sc.at(1)
    # The reported cost is its terms' sum.
    for s in (good, limp):
        assert s["cost"] == pytest.approx(s["search"] + s["constraint"] + v.common["cost"].w_band * s["settle"])
    # A robot that stays up pays no constraint; one that falls pays the fall penalty.
    assert good["constraint"] == 0.0 and 0.0 <= good["settle"] <= 1.0
    assert limp["constraint"] >= FALL_PENALTY and limp["cost"] > good["cost"]


def test_score_is_deterministic_and_independent_of_the_batch():
    v = _verifier()
    sp, X = _points()
    together = v.score(sp, X)
    alone = [v.score(sp, x[None]) for x in X]
    np.testing.assert_array_equal(together.cost, [a.cost[0] for a in alone])
    np.testing.assert_array_equal(v.score(sp, X).cost, together.cost)
    # Given constraints are used as given (the tuner passes the ranking's, already computed).
    given = v.score(sp, X, constraint=np.array([0.0, 7.0]))
    np.testing.assert_array_equal(given.search, together.search)
    assert given.constraint.tolist() == [0.0, 7.0]


def test_more_realisations_average_more_runs():
    sp, X = _points()
    one, two = _verifier(realisations=1), _verifier(realisations=2)
    # Two realisations run every scenario twice, on other noise: another (lower-variance) estimate.
    a, b = one.score(sp, X[:1]), two.score(sp, X[:1])
    assert a.search[0] != b.search[0]
    no_settle = _verifier(settle_runs=0).score(sp, X[:1])
    assert no_settle.settle[0] == 0.0
