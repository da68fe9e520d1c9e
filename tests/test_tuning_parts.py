"""Parts of the tuner: parsing, ensemble, cost, optimizers, spaces, exact tables, population controllers."""

from __future__ import annotations

import numpy as np
import pytest

from twsbr.errors import ParameterError
from twsbr.fuzzy.controllers import FuzzyController
from twsbr.fuzzy.fixed_point import FixedPointCore
from twsbr.fuzzy.lut_grid import axis_scale as ref_axis_scale
from twsbr.fuzzy.presets import pd7x7_fis, preset
from twsbr.plant import RobotParams
from twsbr.plant.scenario import Scenario as PlantScenario
from twsbr.plant.simulate import simulate
from twsbr.tuning.cost import FALL_PENALTY, CostSpec, RunCostAccumulator, aggregate
from twsbr.tuning.ensemble import build_ensemble, parse_robust
from twsbr.tuning.executor import chunk_bounds, evaluate, process_pool
from twsbr.tuning.fastfis import fast_path, surface
from twsbr.tuning.fixedbank import FixedFLCBank, axis_scale, candidate_lut, candidate_program
from twsbr.tuning.linsim import linear_batch, simulate_linear
from twsbr.tuning.modelfile import TuningModel, load_model, save_model
from twsbr.tuning.optimizers import CMAES, DifferentialEvolution, StopSearch, compass_polish
from twsbr.tuning.population import FloatFLCBank, PDBank, table_error
from twsbr.tuning.problem import TuningProblem
from twsbr.tuning.scenarios import initial_states, parse_scenarios, push_velocity
from twsbr.tuning.space import GAIN_BOUNDS, FlcSpace, PdSpace


# -- parsing ---------------------------------------------------------------------
def test_parse_scenarios():
    sc = parse_scenarios("tilt=0.1,tilt=6deg,push=0.08,noise=2")
    assert [s.kind for s in sc] == ["tilt", "tilt", "tilt", "tilt", "push", "push"]
    assert sc[2].value == pytest.approx(np.radians(6))
    assert [s.noise_seed for s in sc] == [0, 1, 0, 1, 0, 1]
    assert parse_scenarios(None) == parse_scenarios("tilt=0.1,tilt=0.3,push=0.1,noise=2")
    for bad in ("tilt=abc", "wobble=1", "noise=2", "tilt=2.0", "tilt"):
        with pytest.raises(ParameterError):
            parse_scenarios(bad)


def test_quantity_and_the_parsers_built_on_it():
    from twsbr.tuning.plan import parse_budget
    from twsbr.tuning.quantity import quantity

    units = {"s": 1.0, "m": 60.0, "min": 60.0}
    assert quantity("2min", units) == quantity(" 2 M ", units) == 120.0 and quantity("90", units) == 90.0
    for bad in ("x", "inf", "2h", ""):
        with pytest.raises(ValueError):
            quantity(bad, units)
    assert parse_budget("1.5m") == 90.0 and parse_budget(60) == 60.0
    for bad in ("nan", "-1s", "0", "fast"):
        with pytest.raises(ParameterError, match="--budget"):
            parse_budget(bad)
    assert parse_robust("mass=+50%,Ku=±20%").ku == (-0.2, 0.2)
    with pytest.raises(ParameterError, match="--robust"):
        parse_robust("mass=inf%")


def test_push_matches_plant_impulse():
    from twsbr.plant.scenario import push_from_impulse

    p = RobotParams()
    assert push_velocity(p, 0.08) == pytest.approx(push_from_impulse(p, 0.08))
    s0 = initial_states(parse_scenarios("tilt=0.2,push=0.08"), [p])
    assert s0.shape == (1, 2, 4) and s0[0, 0, 1] == 0.2 and s0[0, 1, 2] > 0


def test_parse_robust_and_ensemble():
    spec = parse_robust("mass=+50%,Ku=±20%,ci=6,q=0.9")
    assert spec.mass == (0.5,) and spec.ku == (-0.2, 0.2) and spec.ci == 6 and spec.quantile == 0.9
    assert parse_robust("Ku=+-10%").ku == (-0.1, 0.1)
    assert parse_robust("none").ci == 0
    for bad in ("mass", "Ku=abc", "q=0.2", "color=red"):
        with pytest.raises(ParameterError):
            parse_robust(bad)
    model = TuningModel.from_params(RobotParams(), rel_std=0.05)
    ens = build_ensemble(model, parse_robust(None), seed=3)
    assert len(ens) == 8 and ens.labels[0] == "nominal"
    assert ens.params[1].m == pytest.approx(1.5 * 0.75)
    assert ens.params[2].Ku == pytest.approx(0.8 * RobotParams().Ku)
    # Confidence-region samples lie on the 95 % ellipsoid, deterministically.
    again = build_ensemble(model, parse_robust(None), seed=3)
    assert again.to_dict() == ens.to_dict()
    from scipy.stats import chi2

    names = model.names
    inv = np.linalg.inv(model.cov)
    base = np.array([getattr(model.params, n) for n in names])
    for p in ens.params[4:]:
        d = np.array([getattr(p, n) for n in names]) - base
        assert d @ inv @ d == pytest.approx(chi2.ppf(0.95, len(names)), rel=1e-6)


def test_model_file_roundtrip(tmp_path):
    m = TuningModel.from_params(RobotParams(l=0.025), rel_std=0.02)
    save_model(tmp_path / "model.json", m)
    back = load_model(tmp_path / "model.json")
    assert back.params == m.params
    np.testing.assert_allclose(back.cov, m.cov)
    # The identification's --json layout (value/std per parameter, known constants) is read too.
    doc = {"params": {"l": {"value": 0.03, "std": 0.001, "ci95": [0.028, 0.032], "identifiable": True},
                      "Ku": {"value": 0.002, "std": 1e-5}},
           "known": {"m": 0.8, "M": 0.07, "R": 0.034, "Jw": 4e-5, "g": 9.81}}
    tm = TuningModel.from_dict(doc)
    assert tm.params.l == 0.03 and tm.params.m == 0.8 and tm.std["l"] == pytest.approx(0.001)


# -- cost ------------------------------------------------------------------------
def test_cost_accumulator_terms_and_fall():
    spec = CostSpec(w_itae=1, w_ise=0, w_effort=0, w_chatter=0, w_x=0, fall_angle=0.5)
    acc = RunCostAccumulator(spec, 2, 100, 0.01)
    for k in range(100):
        th = np.array([0.1, 0.1 if k < 50 else 0.9])
        acc.update(th, np.zeros(2), np.zeros(2))
    c = acc.costs()
    # ITAE of a constant 0.1 over 1 s, divided by the horizon: 0.1 * sum(t) dt / 1 s.
    assert c[0] == pytest.approx(0.1 * np.sum(np.arange(100) * 0.01) * 0.01)
    assert acc.fell().tolist() == [False, True]
    assert c[1] > FALL_PENALTY * 1.49
    costs = np.array([[[1.0, 3.0], [2.0, 2.0], [5.0, 1.0]]])
    assert aggregate(costs, 1.0)[0] == 3.0
    # The nominal plant's (plant 0's) own mean cost, weighted, on top of the worst plant's.
    assert aggregate(costs, 1.0, 0.5)[0] == 3.0 + 0.5 * 2.0


def test_band_and_settle_terms():
    # 2 s at 100 Hz, band enforced from 1 s (100 ticks after it): run 0 leaves the band for the
    # first 10 ticks after 1 s; run 1 for one tick at 1.8 s only (a late excursion).
    zero = dict(w_itae=0, w_ise=0, w_effort=0, w_chatter=0, w_x=0)
    for spec, expect in ((CostSpec(**zero, w_band=1.0), [0.10, 0.01]),
                         (CostSpec(**zero, w_band=0.0, w_settle=1.0), [0.10, 0.81])):
        acc = RunCostAccumulator(spec, 2, 200, 0.01)
        for k in range(200):
            th = np.array([0.05 if 100 <= k < 110 else 0.0, 0.05 if k == 180 else 0.0])
            acc.update(th, np.zeros(2), np.zeros(2))
        np.testing.assert_allclose(acc.costs(), expect)


# -- optimizers ------------------------------------------------------------------
def _sphere(X):
    return np.sum((X - 0.3) ** 2, axis=1)


@pytest.mark.parametrize("cls", [DifferentialEvolution, CMAES])
def test_optimizers_deterministic_and_converge(cls):
    a = cls(generations=25, popsize=12).minimize(_sphere, 4, x0=np.full(4, 0.8), seed=5)
    b = cls(generations=25, popsize=12).minimize(_sphere, 4, x0=np.full(4, 0.8), seed=5)
    assert np.array_equal(a.x, b.x) and a.cost == b.cost
    assert a.cost < 1e-3
    assert len(a.history) >= 25 and a.history[-1].best == a.cost
    calls = []

    def stop(gen):
        calls.append(gen)
        if len(calls) == 3:
            raise StopSearch

    c = cls(generations=25, popsize=12).minimize(_sphere, 4, seed=5, callback=stop)
    assert len(calls) == 3 and np.isfinite(c.cost)


def test_compass_polish_improves():
    r = compass_polish(_sphere, np.full(3, 0.5), iterations=30, step=0.1)
    assert r.cost < 1e-4


# -- spaces ----------------------------------------------------------------------
@pytest.mark.parametrize("name", ["pd7x7", "sugeno7x7", "paper"])
def test_flc_space_points_are_valid_controllers(name):
    sp = FlcSpace(preset(name), tune=("gains", "mfs", "rules"))
    rng = np.random.default_rng(0)
    for x in np.vstack([np.zeros(sp.n), np.ones(sp.n), rng.random((20, sp.n))]):
        d = sp.describe(x)  # validated by ControllerDescription / FIS
        for var in d.fis.inputs:
            assert var.is_ruspini()
            c = np.array([s.center for s in var.sets])
            assert np.all(np.diff(c) > 0) and np.allclose(c, -c[::-1])
        t = d.fis.rule_table() - d.fis.n_outputs // 2
        assert np.all(np.diff(t, axis=0) >= 0) and np.all(np.diff(t, axis=1) >= 0)
        assert np.array_equal(t, -t[::-1, ::-1])
    if name != "paper":
        # The start point reproduces the start controller's FIS (peaks on a 1/16384 grid) and gains.
        d0 = sp.describe(sp.x0())
        for a, b in zip(d0.fis.inputs, preset(name).fis.inputs):
            np.testing.assert_allclose([s.center for s in a.sets], [s.center for s in b.sets], atol=1e-4)
        assert d0.fis.rule_table().tolist() == preset(name).fis.rule_table().tolist()
        assert d0.Kp == pytest.approx(preset(name).Kp) and d0.speed.Kv == pytest.approx(preset(name).speed.Kv)


def test_pd_space_and_from_pd():
    sp = PdSpace()
    p = sp.parameters(sp.x0())
    assert p["Kp"] == pytest.approx(900) and p["tau"] == pytest.approx(0.02)
    flc = FlcSpace(preset("sugeno7x7"))
    d = flc.describe(flc.from_pd(p))
    # Near upright the FLC acts like the PD: u_F ~ Kp theta + Kd omega.
    assert d.pd_term(0.002, 0.0) == pytest.approx(900 * 0.002, rel=1e-3)
    assert d.pd_term(0.0, 0.05) == pytest.approx(45 * 0.05, rel=1e-3)
    assert GAIN_BOUNDS["Gp"].value(GAIN_BOUNDS["Gp"].unit(1234.0)) == pytest.approx(1234.0)
    # With width 2 the sugeno7x7 start is the PD while each term is within 2 x 255 counts,
    # e.g. a large tilt braked by a large rate of the other sign (width 1 clips each term first).
    pd = {"Kp": 1500.0, "Kd": 75.0, "Kv": 1500.0, "Kx": 40.0, "tau": 0.025}
    d2, d1 = (flc.describe(flc.from_pd(pd, width=w)) for w in (2.0, 1.0))
    th, om = np.array([0.3, 0.25, 0.1, -0.2]), np.array([-5.0, -4.0, 1.0, 3.0])
    u_pd = pd["Kp"] * th + pd["Kd"] * om
    inside = np.abs(u_pd) <= 255
    assert inside.all()
    np.testing.assert_allclose(d2.pd_term(th, om), u_pd, rtol=2e-3, atol=0.5)
    assert np.max(np.abs(d1.pd_term(th, om) - u_pd)) > 50
    with pytest.raises(ParameterError):
        flc.from_pd(pd, width=0.5)


# -- exact tables and population controllers ------------------------------------------
def test_structured_surface_is_exact():
    rng = np.random.default_rng(1)
    systems = [pd7x7_fis(and_method=a, implication=i) for a in ("min", "prod") for i in ("min", "prod")]
    for name in ("pd7x7", "sugeno7x7"):
        sp = FlcSpace(preset(name), tune=("gains", "mfs", "rules"))
        systems += [sp.describe(x).fis for x in rng.random((6, sp.n))]
    for fis in systems:
        assert fast_path(fis)
        e, d = rng.uniform(-1.1, 1.1, (2, 2000))
        np.testing.assert_allclose(surface(fis, e, d), fis.evaluate(e, d), atol=1e-9)
    assert table_error(preset("sugeno7x7").fis) < 1e-12


def test_float_bank_equals_fuzzy_controller():
    sp = FlcSpace(preset("sugeno7x7"))
    rng = np.random.default_rng(2)
    for x in [sp.x0(), *rng.random((2, sp.n))]:
        d = sp.describe(x)
        a = simulate(RobotParams(), FuzzyController(d), scenario=PlantScenario(tilt=0.1, seed=2), duration=1.5)
        b = simulate(RobotParams(), FloatFLCBank.from_descriptions([d]), scenario=PlantScenario(tilt=0.1, seed=2),
                     duration=1.5)
        np.testing.assert_array_equal(a.u, b.u)


def test_axis_scale_matches_compiler():
    rng = np.random.default_rng(3)
    sp = FlcSpace(preset("pd7x7"))
    for x in [sp.x0(), *rng.random((8, sp.n))]:
        for var in sp.describe(x).fis.inputs:
            assert axis_scale(var) == ref_axis_scale(var)


@pytest.mark.parametrize("name", ["pd7x7", "sugeno7x7"])
def test_fixed_bank_bit_exact(name):
    rng = np.random.default_rng(4)
    sp = FlcSpace(preset(name), tune=("gains", "mfs"))
    X = rng.random((5, sp.n))
    X[0] = sp.x0()
    X[1, 3] = 0.9  # a large integral gain
    programs = [candidate_program(sp.describe(x)) for x in X]
    m = 4
    bank = FixedFLCBank(programs)
    bank.reset(len(programs) * m)
    cores = [FixedPointCore(p, check=True) for p in programs]
    for c in cores:
        c.reset(m)
    for k in range(300):
        th = rng.integers(-4000, 4000, (5, m))
        if k % 40 == 0:
            th = rng.integers(-32768, 32768, (5, m))
        om = rng.integers(-20000, 20000, (5, m))
        spd = rng.integers(-1000, 1000, (5, m))
        u = bank.step_int(th, om, spd)
        for p, core in enumerate(cores):
            np.testing.assert_array_equal(u[p], core.step(th[p], om[p], spd[p]))


def test_candidate_tables_get_the_compilers_origin_refinement():
    desc = preset("sugeno7x7")
    plain, fine = candidate_lut(desc, origin_step=0), candidate_lut(desc)
    assert plain.e.n == 25 and set(plain.e.bp) < set(fine.e.bp) and fine.e.n > plain.e.n
    t = np.asarray(fine.table)
    i, j = fine.e.bp.index(0), fine.d.bp.index(0)
    # the step per fraction LSB (1/256 of a cell) in the cells at the origin, along both axes
    steps = [abs(t[i + s, j] - t[i, j]) for s in (-1, 1)] + [abs(t[i, j + s] - t[i, j]) for s in (-1, 1)]
    assert max(steps) * fine.value_lsb / 256 <= 1 / 16
    assert fine.e.bp[i + 1] < plain.e.bp[plain.e.bp.index(0) + 1]  # narrower cells there than the plain grid's


def test_linear_model_sees_firmware_measurements():
    p = RobotParams()
    plants = linear_batch([p, p])
    s0 = np.array([[0, 0.1, 0, 0], [0, 0.1, 0, 0]], dtype=float)
    ctrl = PDBank(Kp=[900, 900], Kd=[45, 45], Kv=[400, 400], Kx=[60, 60], tau=[0.02, 0.02])
    ideal = simulate_linear(ctrl, plants, s0, 600, record=True)
    real = simulate_linear(ctrl, plants, s0, 600, record=True, sensors=TuningModel.from_params(p).sensors)
    assert np.abs(ideal["state"][0, -1, 1]) < 0.01 and np.abs(real["state"][0, -1, 1]) < 0.02
    assert not np.allclose(ideal["u"], real["u"])  # filter lag and encoder quantization change the loop


# -- batched evaluation ----------------------------------------------------------------
def _problem(model="nonlinear"):
    tm = TuningModel.from_params(RobotParams())
    ens = build_ensemble(tm, parse_robust("mass=+50%,ci=1"), seed=1)
    sp = FlcSpace(preset("sugeno7x7"), arithmetic="fixed")
    return sp, TuningProblem(sp, ens.params, parse_scenarios("tilt=0.1,push=0.05"), model=model, horizon=1.0,
                             sensors=tm.sensors)


@pytest.mark.parametrize("model", ["linear", "nonlinear"])
def test_candidate_cost_independent_of_batch(model):
    sp, prob = _problem(model)
    rng = np.random.default_rng(5)
    X = np.vstack([sp.x0(), 0.5 + 0.1 * rng.standard_normal((3, sp.n))]).clip(0, 1)
    together = prob.evaluate(X)
    alone = np.array([prob.evaluate(x[None])[0] for x in X])
    np.testing.assert_array_equal(together, alone)
    assert np.all(np.isfinite(together))


def test_process_pool_gives_the_same_costs():
    sp, prob = _problem()
    X = np.vstack([sp.x0()] * 2 + [np.full(sp.n, 0.45)] * 2)
    here = evaluate(prob, X)
    with process_pool(2) as pool:
        there = evaluate(prob, X, executor=pool)
    np.testing.assert_array_equal(here, there)
    assert chunk_bounds(5, 2) == [(0, 2), (2, 5)] or chunk_bounds(5, 2) == [(0, 3), (3, 5)]
    with pytest.raises(ParameterError):
        process_pool(0)


# -- the best PD as an exact FLC ----------------------------------------------------------
def test_pd_equivalent_is_the_pd_exactly():
    from twsbr.tuning.final import compile_program, firmware_controller
    from twsbr.tuning.pdequiv import PD_WIDTH, pd_equivalent

    pd = {"Kp": 1500.0, "Kd": 60.0, "Kv": 400.0, "Kx": 60.0, "tau": 0.02}
    d = pd_equivalent(pd, preset("sugeno7x7"))
    E, W = np.meshgrid(np.linspace(-0.4, 0.4, 17), np.linspace(-10, 10, 21))
    inside = (np.abs(pd["Kp"] * E) <= PD_WIDTH * 255) & (np.abs(pd["Kd"] * W) <= PD_WIDTH * 255)
    np.testing.assert_allclose(d.pd_term(E, W)[inside], (pd["Kp"] * E + pd["Kd"] * W)[inside], atol=1e-9)
    program, report = compile_program(d)
    assert report["exact"] and report["met"]
    # Closed loop on the nonlinear model: the firmware arithmetic of the equivalent vs the float PD.
    p = RobotParams()
    tm = TuningModel.from_params(p)
    scen = [PlantScenario(tilt=0.1, seed=3)]
    r_fw = simulate([p], firmware_controller([program]), scenario=scen, duration=3.0, sensors=tm.sensors)
    r_pd = simulate([p], PDBank(**{k: [v] for k, v in pd.items()}), scenario=scen, duration=3.0, sensors=tm.sensors)
    assert not r_fw.fell[0] and not r_pd.fell[0]
    th_fw, th_pd = r_fw.states[0, :, 1], r_pd.states[0, :, 1]
    assert np.max(np.abs(th_fw - th_pd)) < 0.01          # the same loop, up to fixed-point rounding
    du = np.abs(r_fw.u[0] - r_pd.u[0])[:200]              # integer PWM, fixed-point speed path
    assert np.mean(du) < 1.5 and np.max(du) < 10
