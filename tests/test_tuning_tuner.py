"""The tuner end to end with small plans: determinism, process pool, result round trip, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from twsbr.errors import FileFormatError, ParameterError
from twsbr.fuzzy.description import load_controller, save_controller
from twsbr.plant import RobotParams
from twsbr.tuning.modelfile import TuningModel, save_model
from twsbr.tuning.plan import split_refinement
from twsbr.tuning.results import TuneResult
from twsbr.tuning.tuner import COST_MODEL, FlcTuner, SearchPlan, parse_budget

SMALL = SearchPlan(popsize=6, pd_linear=2, pd_nonlinear=1, pd_polish=1, refine=2, finalists=2)
OPTS = dict(start="sugeno7x7", robust="mass=+50%,ci=1", scenarios="tilt=0.1,tilt=0.2", horizon=1.5, plan=SMALL)


@pytest.fixture(scope="module")
def model():
    return TuningModel.from_params(RobotParams(), rel_std=0.03)


@pytest.fixture(scope="module")
def small_result(model):
    return FlcTuner(seed=3, **OPTS).fit(model)


def test_same_seed_gives_byte_identical_controller_files(model, small_result, tmp_path):
    again = FlcTuner(seed=3, **OPTS).fit(model)
    save_controller(tmp_path / "a.json", small_result.controller)
    save_controller(tmp_path / "b.json", again.controller)
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    assert again.cost == small_result.cost and again.pd.x == small_result.pd.x
    other = FlcTuner(seed=4, **OPTS).fit(model)
    assert other.flc.x != small_result.flc.x


def test_workers_do_not_change_the_result(model, small_result):
    pooled = FlcTuner(seed=3, workers=2, **OPTS).fit(model)
    assert pooled.controller.to_dict() == small_result.controller.to_dict()
    assert pooled.cost == small_result.cost


def test_result_contents_and_round_trip(small_result):
    r = small_result
    assert r.cost < 1000 and np.isfinite(r.pd.cost)          # stays up in every run
    assert r.lut_report["exact"] and r.lut_report["met"]      # Sugeno: exact table
    phases = {g.phase for g in r.history}
    assert {"pd/linear", "pd/nonlinear", "pd/polish", "flc/refine"} <= phases
    assert "pd/refine" not in phases                          # 2 generations: all the FLC's
    d = json.loads(json.dumps(r.to_dict()))
    back = TuneResult.from_dict(d)
    assert back.to_dict() == r.to_dict()
    assert len(r.ensemble) == 3 and len(r.scenarios) == 2


def test_rescore_gives_back_the_reported_costs_and_pairs_fresh_sets(model, small_result):
    r, tuner = small_result, FlcTuner(seed=3, **OPTS)
    own = tuner.rescore(model, [r, r.pd, r.program, tuner.pd_program(r.pd)], noise_seed=3)
    # The tuning seed's noise is the noise the reported costs were taken on.
    assert own.shape == (1, 4)
    assert own[0, 0] == r.cost and own[0, 2] == r.cost and own[0, 1] == r.pd.cost
    assert own[0, 3] == r.pd.fixed_cost  # the PD as the firmware runs it
    fresh = tuner.rescore(model, [r.pd, r], noise_seed=101, sets=2)
    assert fresh.shape == (2, 2) and np.all(np.isfinite(fresh)) and np.all(fresh < 1000)
    assert fresh[0, 1] != r.cost and fresh[0, 0] != fresh[1, 0]  # other noise, independent sets
    # Set k is seed noise_seed + k, whatever else is scored with it.
    assert tuner.rescore(model, [r], noise_seed=102)[0, 0] == fresh[1, 1]
    with pytest.raises(ParameterError, match="sets"):
        tuner.rescore(model, [r], noise_seed=101, sets=0)
    with pytest.raises(ParameterError, match="rescore takes"):
        tuner.rescore(model, [r.flc], noise_seed=101)


def test_fit_refines_the_pd_as_fit_pd_does_then_the_flc(model):
    plan = SearchPlan(popsize=6, pd_linear=2, pd_nonlinear=1, pd_polish=1, refine=4, finalists=2)
    tuner = FlcTuner(seed=3, **{**OPTS, "plan": plan, "pd_refine_share": 0.5})
    r = tuner.fit(model)
    pd = tuner.fit_pd(model)
    g_pd, g_flc = split_refinement(plan.refine, tuner.pd_refine_share)
    assert (g_pd, g_flc) == (2, 1)
    mine = [g for g in r.pd.history if g.phase == "pd/refine"]
    theirs = [g for g in pd.history if g.phase == "pd/refine"]
    # A refinement of g generations: its start, then g + 1 populations.
    assert len(mine) == g_pd + 2 and len(theirs) == plan.refine + 2
    assert mine == theirs[: len(mine)]  # fit_pd's refinement, stopped after the PD part
    assert len([g for g in r.flc.history if g.phase == "flc/refine"]) == g_flc + 2
    # The FLC part started from the best PD, and that PD's exact FLC is a finalist.
    assert r.finalists[-1]["kind"] == "pd-equivalent"
    assert r.pd.cost == pytest.approx(r.pd.search_cost + r.pd.verify_constraint
                                      + r.cost_spec.w_band * r.pd.verify_band)


def test_the_refinement_split():
    assert split_refinement(14, 0.5) == (7, 6)
    assert split_refinement(14, FlcTuner().pd_refine_share) == (1, 12)  # the 60 s plan's default split
    assert split_refinement(14, 0.0) == (0, 14)
    assert split_refinement(14, 0.9) == (12, 1)   # the FLC keeps a generation
    assert split_refinement(2, 0.5) == (0, 2)     # too small to split
    for refine in range(2, 40):
        g_pd, g_flc = split_refinement(refine, 0.5)
        assert g_flc >= 1 and (g_pd == 0 and g_flc == refine or g_pd + g_flc + 1 == refine)


def test_budget_becomes_a_fixed_plan():
    kw = dict(runs=16, steps_linear=600, steps_nonlinear=1000, n_pd=5, n_flc=19, picks=(24, 3))
    a = SearchPlan.from_budget(60.0, **kw)
    assert a == SearchPlan.from_budget(60.0, **kw)
    assert SearchPlan.from_budget(120.0, **kw).refine > a.refine
    assert a.estimate(**kw) <= 60.0 * 1.05
    # Larger held-out picks are charged: fewer generations for the same budget.
    wide_kw = {**kw, "picks": (64, 15)}
    wide = SearchPlan.from_budget(60.0, **wide_kw)
    assert wide.refine < a.refine and wide.estimate(**wide_kw) <= 60.0 * 1.05
    # The global search's share is capped (GLOBAL_SECONDS); a larger budget's rest is the refinement's.
    mid, big = SearchPlan.from_budget(300.0, **kw), SearchPlan.from_budget(600.0, **kw)
    assert (mid.pd_linear, mid.pd_nonlinear, mid.pd_polish) == (big.pd_linear, big.pd_nonlinear, big.pd_polish)
    assert big.refine > mid.refine and big.estimate(**kw) <= 600.0 * 1.05
    assert parse_budget("2m") == 120.0 and parse_budget("45s") == 45.0 and parse_budget(30) == 30.0
    for bad in ("-1s", "soon", "0"):
        with pytest.raises(ParameterError):
            parse_budget(bad)
    assert set(COST_MODEL) == {"linear", "nonlinear"}
    assert SearchPlan.from_dict(a.to_dict()) == a
    with pytest.raises(ParameterError, match="flc_linear"):
        SearchPlan.from_dict({**a.to_dict(), "flc_linear": 10})


def test_bad_options(model):
    for kw in ({"tune": "gains,shapes"}, {"against": "quantum"}, {"robust": "mass"}, {"start": "nope"},
               {"horizon": 0.1}, {"pd_refine_share": 1.0}, {"pd_refine_share": "half"}, {"heldout_global": 0},
               {"flc_refine_sigma": 0.0}, {"flc_refine_sigma": "small"}):
        with pytest.raises(ParameterError):
            FlcTuner(**{**OPTS, **kw}).fit(model)


def test_cli_tune_json_report_and_errors(model, tmp_path, capsys):
    from twsbr.cli.tune import add_arguments, run
    import argparse

    save_model(tmp_path / "model.json", model)

    def cli(argv):
        p = argparse.ArgumentParser()
        add_arguments(p)
        return run(p.parse_args(argv))

    out = tmp_path / "c.json"
    rc = cli([str(tmp_path / "model.json"), "-o", str(out), "--start", "sugeno7x7", "--budget", "8s",
              "--robust", "none", "--scenarios", "tilt=0.1", "--horizon", "1.5", "--json",
              "--report", str(tmp_path / "r.html")])
    assert rc == 0
    captured = capsys.readouterr()
    doc = json.loads(captured.out)
    assert {"parameters", "comparison", "ensemble", "cost", "best_pd"} <= set(doc)
    assert set(doc["comparison"]["metrics"]) == {"pid", "leadlag", "paper_flc", "lqr", "best_pd", "tuned_flc"}
    assert "gen" in captured.err  # progress on stderr
    load_controller(out)
    html = (tmp_path / "r.html").read_text()
    assert html.count("data:image/png;base64,") >= 6 and "tuned FLC" in html
    # Bad input: a wrong kind of file.
    save_controller(tmp_path / "not_model.json", load_controller(out))
    with pytest.raises(FileFormatError):
        cli([str(tmp_path / "not_model.json"), "-o", str(tmp_path / "x.json")])
