"""Exact evaluation: against scikit-fuzzy's control API, between our two exact methods, and closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from twsbr.errors import ParameterError
from twsbr.fuzzy import FIS, MembershipFunction, Rule, SugenoOutput, Variable
from twsbr.fuzzy.inference import Evaluator
from twsbr.fuzzy.presets import diagonal_table, partition_from_peaks, pd7x7_fis, sugeno7x7_fis, symmetric_partition
from twsbr.fuzzy.skfuzzy_export import to_skfuzzy, skfuzzy_simulation

skfuzzy_control = pytest.importorskip("skfuzzy.control")
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def _dense_reference(fis: FIS, e: float, de: float, points: int = 400001) -> float:
    """Brute force: aggregate on a very fine grid, trapezoid integrals (independent of our code paths)."""
    out = fis.output
    y = np.linspace(out.lo, out.hi, points)
    me = [s(e) for s in fis.inputs[0].sets]
    md = [s(de) for s in fis.inputs[1].sets]
    agg = np.zeros_like(y)
    for r in fis.rules:
        a = me[r.inputs[0]]
        b = md[r.inputs[1]]
        w = (min(a, b) if fis.and_method == "min" else a * b) * r.weight
        mf = out.sets[r.output](y)
        imp = np.minimum(w, mf) if fis.implication == "min" else w * mf
        agg = np.maximum(agg, imp)
    if fis.defuzz == "centroid":
        return float(np.trapezoid(agg * y, y) / np.trapezoid(agg, y))
    raise AssertionError


def _random_partition_fis(rng, n=5) -> FIS:
    """Random, not symmetric, overlapping sets of mixed kinds (more than two may overlap)."""
    for _ in range(100):
        try:
            return _random_fis_once(rng, n)
        except ParameterError:
            continue
    raise AssertionError("no valid random FIS")


def _random_fis_once(rng, n) -> FIS:
    def var(name):
        sets = []
        centers = np.sort(rng.uniform(-1, 1, n))
        centers[0], centers[-1] = -1.0, 1.0
        for i, c in enumerate(centers):
            w1, w2 = rng.uniform(0.2, 0.9, 2)
            if rng.random() < 0.5:
                sets.append(MembershipFunction(f"S{i}", "tri", (c - w1, c, c + w2)))
            else:
                t = rng.uniform(0.02, 0.2)
                sets.append(MembershipFunction(f"S{i}", "trap", (c - w1, c - t, c + t, c + w2)))
        return Variable(name, (-1.0, 1.0), tuple(sets))
    e, de, u = var("e"), var("de"), var("u")
    table = rng.integers(0, n, (n, n))
    return FIS.from_table("rand", "mamdani", (e, de), u, table)


def test_pd7x7_matches_skfuzzy_control_api_to_1e6_of_range():
    """>= 1000 random inputs, vertex-aligned universe of 2401 points (>= 1201 as required)."""
    fis = pd7x7_fis()
    rng = np.random.default_rng(12345)
    n = 1000
    e = rng.uniform(-1, 1, n)
    de = rng.uniform(-1, 1, n)
    sim = skfuzzy_simulation(to_skfuzzy(fis, points=2401))
    sim.input["e"] = e
    sim.input["de"] = de
    sim.compute()
    ref = np.asarray(sim.output["u"])
    ours = fis.evaluate(e, de)
    span = fis.output.hi - fis.output.lo
    assert np.max(np.abs(ours - ref)) <= 1e-6 * span


def test_product_and_matches_skfuzzy():
    fis = pd7x7_fis(and_method="prod")
    rng = np.random.default_rng(3)
    e, de = rng.uniform(-1, 1, 300), rng.uniform(-1, 1, 300)
    sim = skfuzzy_simulation(to_skfuzzy(fis, points=2401))
    sim.input["e"], sim.input["de"] = e, de
    sim.compute()
    assert np.max(np.abs(fis.evaluate(e, de) - sim.output["u"])) <= 2e-6


def test_skfuzzy_residual_is_its_discretization():
    """scikit-fuzzy only inserts each set's own cut points, so its error shrinks ~h^2 toward our value."""
    fis = pd7x7_fis()
    rng = np.random.default_rng(5)
    e, de = rng.uniform(-1, 1, 200), rng.uniform(-1, 1, 200)
    ours = fis.evaluate(e, de)
    errs = []
    for pts in (601, 1201, 2401):
        sim = skfuzzy_simulation(to_skfuzzy(fis, points=pts))
        sim.input["e"], sim.input["de"] = e, de
        sim.compute()
        errs.append(np.max(np.abs(sim.output["u"] - ours)))
    assert errs[0] > errs[1] > errs[2]
    assert errs[0] / errs[2] > 8  # close to 16 for h^2


@pytest.mark.parametrize("seed", range(4))
def test_inclusion_exclusion_equals_envelope_on_random_systems(seed):
    rng = np.random.default_rng(seed)
    fis = _random_partition_fis(rng)
    fast = Evaluator(fis)
    env = Evaluator(fis, method="envelope")
    assert fast.method == "inclusion-exclusion"
    x = rng.uniform(-1.2, 1.2, (2, 5000))
    assert np.max(np.abs(fast.evaluate(*x) - env.evaluate(*x))) < 1e-12


@pytest.mark.parametrize("seed", range(3))
def test_against_brute_force_integration(seed):
    rng = np.random.default_rng(100 + seed)
    fis = _random_partition_fis(rng)
    for imp in ("min", "prod"):
        f = fis.replace(implication=imp, and_method="prod" if seed % 2 else "min")
        for e, de in rng.uniform(-1, 1, (5, 2)):
            ref = _dense_reference(f, e, de)
            assert abs(float(f.evaluate(e, de)) - ref) < 1e-7


def test_closed_form_single_and_two_sets():
    # At the input vertex (1/3, 0) only rule (PS, ZE) -> PS fires, with strength 1: the centroid of
    # the symmetric PS triangle is its peak.
    fis = pd7x7_fis()
    assert float(fis.evaluate(1 / 3, 0.0)) == pytest.approx(1 / 3, abs=1e-15)
    # At (-1, -1) only NB fires; NB on [-1, 1] is the right triangle (-1, 1) -> (-2/3, 0): centroid -1 + 1/9.
    assert float(fis.evaluate(-1.0, -1.0)) == pytest.approx(-1 + 1 / 9, abs=1e-15)
    # Two clipped sets: ZE cut at a, PS cut at b, computed by hand from trapezoid areas.
    e = 1 / 6 * 0.6  # mu_ZE(e) = 0.7, mu_PS(e) = 0.3 with de on the ZE vertex
    x = float(fis.evaluate(e, 0.0))
    a, b, h = 0.7, 0.3, 1 / 3
    # Aggregate: ZE clipped at a, PS clipped at b, overlapping on [0, h].
    ys = np.linspace(-1, 1, 2000001)
    agg = np.maximum(np.minimum(a, fis.output.sets[3](ys)), np.minimum(b, fis.output.sets[4](ys)))
    ref = np.trapezoid(agg * ys, ys) / np.trapezoid(agg, ys)
    assert x == pytest.approx(ref, abs=1e-9)
    assert h > 0


def test_bisector_and_mom_against_skfuzzy():
    rng = np.random.default_rng(9)
    e, de = rng.uniform(-1, 1, 150), rng.uniform(-1, 1, 150)
    for method, tol in (("bisector", 2e-6), ("mom", 2e-3)):
        fis = pd7x7_fis(defuzz=method)
        sim = skfuzzy_simulation(to_skfuzzy(fis, points=2401))
        sim.input["e"], sim.input["de"] = e, de
        sim.compute()
        assert np.max(np.abs(fis.evaluate(e, de) - sim.output["u"])) <= tol, method


def test_bisector_splits_area_in_half_exactly():
    fis = pd7x7_fis(defuzz="bisector", implication="prod")
    ys = np.linspace(-1, 1, 400001)
    for e, de in ((0.1, 0.4), (-0.7, 0.2), (0.95, 0.9)):
        b = float(fis.evaluate(e, de))
        me = fis.inputs[0].memberships(e)
        md = fis.inputs[1].memberships(de)
        agg = np.zeros_like(ys)
        for r in fis.rules:
            agg = np.maximum(agg, min(me[r.inputs[0]], md[r.inputs[1]]) * fis.output.sets[r.output](ys))
        left = np.trapezoid(np.where(ys <= b, agg, 0), ys)
        assert left / np.trapezoid(agg, ys) == pytest.approx(0.5, abs=1e-4)


def test_sugeno_weighted_average_formula():
    fis = sugeno7x7_fis(and_method="min")
    rng = np.random.default_rng(2)
    e, de = rng.uniform(-1, 1, 50), rng.uniform(-1, 1, 50)
    out = fis.evaluate(e, de)
    for k in range(50):
        me = fis.inputs[0].memberships(e[k])
        md = fis.inputs[1].memberships(de[k])
        w = np.array([min(me[r.inputs[0]], md[r.inputs[1]]) for r in fis.rules])
        z = np.array([fis.output.values[r.output] for r in fis.rules])
        assert out[k] == pytest.approx((w @ z) / w.sum(), abs=1e-14)


def test_sugeno_product_is_bilinear_between_vertices():
    fis = sugeno7x7_fis()
    e = np.linspace(0, 1 / 3, 11)
    de = np.linspace(1 / 3, 2 / 3, 7)
    E, D = np.meshgrid(e, de, indexing="ij")
    U = fis.evaluate(E, D)
    # second mixed differences of a bilinear function vanish on a uniform grid inside one cell
    assert np.max(np.abs(np.diff(U, 2, axis=0))) < 1e-14
    assert np.max(np.abs(np.diff(U, 2, axis=1))) < 1e-14


def test_rules_with_weights_negation_dont_care_and_or():
    e = symmetric_partition("e", 3)
    de = symmetric_partition("de", 3)
    u = symmetric_partition("u", 3)
    rules = (Rule((0, None), 0), Rule((2, 2), 2, weight=0.5), Rule((1, 1), 1, connective="or"),
             Rule((None, 0), 0, negate=(False, False)), Rule((1, 0), 2, negate=(True, False)))
    fis = FIS("mixed", "mamdani", (e, de), u, rules)
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (2, 400))
    fast = fis.evaluate(*x)
    for k in range(0, 400, 40):
        me, md = e.memberships(x[0, k]), de.memberships(x[1, k])
        ys = np.linspace(-1, 1, 200001)
        agg = np.zeros_like(ys)
        for r in rules:
            degs = []
            for mu, idx, neg in ((me, r.inputs[0], r.negate[0]), (md, r.inputs[1], r.negate[1])):
                if idx is not None:
                    degs.append(1 - mu[idx] if neg else mu[idx])
            w = (min(degs) if r.connective == "and" else max(degs)) * r.weight
            agg = np.maximum(agg, np.minimum(w, u.sets[r.output](ys)))
        ref = np.trapezoid(agg * ys, ys) / np.trapezoid(agg, ys)
        assert fast[k] == pytest.approx(ref, abs=1e-8)


def test_no_rule_fires_gives_middle_of_universe():
    e = Variable("e", (-1, 1), (MembershipFunction("A", "tri", (-1, -1, 0.1)), MembershipFunction("B", "tri", (-0.1, 1, 1))))
    u = Variable("u", (0, 4), (MembershipFunction("L", "tri", (0, 1, 2)),))
    fis = FIS("one", "mamdani", (e, e.__class__("de", (-1, 1), e.sets)), u, (Rule((0, 0), 0),))
    assert float(fis.evaluate(0.9, 0.9)) == 2.0


def test_shapes_broadcast_and_large_batches_threaded():
    fis = pd7x7_fis()
    out = fis.evaluate(np.zeros((3, 1)), np.linspace(-1, 1, 4))
    assert out.shape == (3, 4)
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, (2, 50000))
    assert np.array_equal(fis.evaluate(*x, workers=2, chunk=4096), fis.evaluate(*x, workers=1, chunk=4096))


def test_invalid_systems_are_refused():
    e = symmetric_partition("e", 5)
    with pytest.raises(ParameterError, match="out of range"):
        FIS.from_table("x", "mamdani", (e, e), e, np.full((5, 5), 7))
    gap = Variable("e", (-1, 1), (MembershipFunction("A", "tri", (-1, -0.5, 0)), MembershipFunction("B", "tri", (0.2, 0.5, 1))))
    with pytest.raises(ParameterError, match="not covered"):
        FIS.from_table("x", "mamdani", (gap, e), e, np.zeros((2, 5), dtype=int))
    with pytest.raises(ParameterError, match="not in order"):
        MembershipFunction("A", "tri", (0.5, 0.2, 1.0))
    with pytest.raises(ParameterError):
        FIS.from_table("x", "sugeno", (e, e), e, diagonal_table(5, 5, 5))
    with pytest.raises(ParameterError, match="no area"):
        FIS.from_table("x", "mamdani", (e, e), Variable("u", (-1, 1), (MembershipFunction("F", "tri", (2, 3, 4)),)),
                       np.zeros((5, 5), dtype=int))
    out = SugenoOutput("u", (-1, 1), ("a",), (0.0,))
    with pytest.raises(ParameterError, match="defuzz"):
        FIS.from_table("x", "sugeno", (e, e), out, np.zeros((5, 5), dtype=int), defuzz="centroid")


def test_partition_helpers():
    v = partition_from_peaks("x", [-1, -0.2, 0.5, 1], (-1, 1))
    assert v.is_ruspini()
    assert symmetric_partition("x", 9).is_ruspini()
