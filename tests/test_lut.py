"""The lookup-table compiler: exact Sugeno tables, minimax LP, grids, breakpoint machinery."""

from __future__ import annotations

import numpy as np
import pytest

from twsbr.errors import ParameterError
from twsbr.fuzzy import preset
from twsbr.fuzzy.lut import compile_lut, is_exact_bilinear, lut_bytes, minimax_values
from twsbr.fuzzy.lut_grid import aligned_breakpoints, axis_scale, optimize_breakpoints, origin_breakpoints, \
    redistribute, uniform_breakpoints
from twsbr.fuzzy.lut_table import FRAC_ONE, Axis, Lut, bucket_shift, interpolate_grid, lookup, reciprocals, \
    segment_fraction
from twsbr.fuzzy.presets import symmetric_partition


def test_sugeno_product_on_triangular_partitions_is_compiled_exactly():
    desc = preset("sugeno7x7")
    assert is_exact_bilinear(desc)
    lut, rep = compile_lut(desc, origin_step=0)
    assert rep.exact and rep.met and rep.shape == (7, 7) and rep.solver == "none"
    assert lut.e.bp == (-16383, -10922, -5461, 0, 5461, 10922, 16383) == lut.d.bp
    assert rep.max_error_lsb <= 1.0          # the table itself: within 1 LSB (here exact)
    assert rep.fixed_max_error_counts <= 1.0  # the integer lookup with 8-bit fractions: within 1 count
    # nodes hold the Sugeno constants times Ku S, in 1/64 counts
    assert lut.value_shift == 6 and lut.table[3][3] == 0 and lut.table[6][6] == 255 * 64
    # With the origin refinement (the default) the cells at the origin are halved three times
    # (85 counts across a 5461-wide cell -> 10.6 across 682, 0.04 count per fraction LSB <= 1/16),
    # and the table stays exact.
    fine, rep_fine = compile_lut(desc)
    assert fine.e.bp == (-16383, -10922, -5461, -2730, -1365, -682, 0, 682, 1365, 2730, 5461, 10922, 16383) \
        == fine.d.bp
    assert rep_fine.exact and rep_fine.shape == (13, 13) and rep_fine.max_error_lsb <= 1.0
    t = np.asarray(fine.table)
    assert np.abs(np.diff(t[6, 5:8])).max() * fine.value_lsb / 256 <= 1 / 16  # the step at the origin
    assert rep_fine.fixed_max_error_counts <= rep.fixed_max_error_counts


def test_sugeno_with_non_uniform_partition_still_exact():
    fis = preset("sugeno7x7").fis
    e = symmetric_partition("e", 7, peaks=[0.1, 0.45, 1.0])
    desc = preset("sugeno7x7").replace(fis=fis.replace(inputs=(e, fis.inputs[1])))
    lut, rep = compile_lut(desc, check_points=400)
    assert rep.exact and rep.max_error_lsb <= 1.0


def test_min_and_sugeno_is_not_exact():
    desc = preset("sugeno7x7")
    desc = desc.replace(fis=desc.fis.replace(and_method="min"))
    assert not is_exact_bilinear(desc)


def test_minimax_lp_known_answer():
    """Best bilinear (here: linear in e) approximation of e^2 on [0, 1] with 2 nodes: error 1/8."""
    f = lambda xe, xd: np.asarray(xe) ** 2 + 0 * np.asarray(xd)
    be = np.array([0.0, 1.0])
    bd = np.array([0.0, 1.0])
    g = np.linspace(0, 1, 201)
    G = f(*np.meshgrid(g, g, indexing="ij"))
    vals = minimax_values(f, be, bd, check=(g, g, G), bound=10.0, per_cell=20)
    err = np.abs(interpolate_grid(be, bd, vals, g, g) - G).max()
    assert err == pytest.approx(1 / 8, abs=1e-6)
    assert vals.reshape(2, 2)[:, 0] == pytest.approx([-1 / 8, 7 / 8], abs=1e-6)


def test_minimax_beats_interpolation():
    desc = preset("pd7x7")
    lut, rep = compile_lut(desc, size=13, grid="aligned", check_points=300)
    be = lut.e.universe_points()
    E, D = np.meshgrid(be, be, indexing="ij")
    nodal = desc.flc_counts(E, D)
    g = np.linspace(-1, 1, 601)
    exact = desc.flc_counts(*np.meshgrid(g, g, indexing="ij"))
    interp_err = np.abs(interpolate_grid(be, be, nodal, g, g) - exact).max()
    assert rep.max_error_counts < 0.75 * interp_err


@pytest.mark.slow
def test_default_mamdani_meets_one_percent_in_8k():
    lut, rep = compile_lut(preset("pd7x7"), max_error=0.01, budget=8192, grid="optimized")
    assert rep.met and rep.max_error <= 0.01 and rep.bytes <= 8192 and lut.nbytes == rep.bytes
    # independent check on yet another grid
    g = np.linspace(-1, 1, 777) * 0.99991
    E, D = np.meshgrid(g, g, indexing="ij")
    err = np.abs(lut.interpolate(E, D) - preset("pd7x7").flc_counts(E, D)).max() / rep.full_scale
    assert err <= 0.0105


@pytest.mark.slow
def test_uniform_grid_misses_one_percent_at_8k():
    lut, rep = compile_lut(preset("pd7x7"), grid="uniform", size=62, origin_step=0)
    assert rep.bytes <= 8192 and rep.max_error > 0.01


def test_budget_and_errors():
    assert lut_bytes(7, 7) == 2 * (49 + 14 + 12)
    with pytest.raises(ParameterError):
        compile_lut(preset("pd7x7"), budget=10)
    with pytest.raises(ParameterError):
        compile_lut(preset("pd7x7"), grid="random")
    with pytest.raises(ParameterError):
        compile_lut(preset("pd7x7"), max_error=0)
    with pytest.raises(ParameterError, match="aligned"):
        compile_lut(preset("pd7x7"), budget=lut_bytes(6, 6))


def test_axis_scale_puts_vertices_on_integers():
    for n in (3, 5, 7, 9):
        v = symmetric_partition("e", n)
        s = axis_scale(v)
        q = v.vertices() * s
        assert np.allclose(q, np.round(q)) and np.abs(q).max() <= 16384 and s >= 8192


def test_breakpoint_placements():
    anc = np.array([-100, -40, 0, 40, 100])
    b = aligned_breakpoints(anc, 13)
    assert len(b) == 13 and set(anc) <= set(b) and np.all(np.diff(b) > 0)
    u = uniform_breakpoints(-100, 100, 5)
    assert list(u) == [-100, -50, 0, 50, 100]
    r = redistribute(anc, 9, cells=(np.array([-100.0, 0, 100]), np.array([3.0, 1.0])))
    assert len(r) == 9 and (r < 0).sum() > (r > 0).sum()
    with pytest.raises(ParameterError):
        redistribute(anc, 3)

    def profiles(be, bd):  # error concentrated near 0 on both axes
        h = np.diff(be).astype(float)
        mid = 0.5 * (be[1:] + be[:-1])
        E = h ** 2 / (1 + np.abs(mid))
        return E, E.copy(), float(E.max())

    be, bd = optimize_breakpoints(anc, anc, 15, 15, profiles)
    assert len(be) == 15 and set(anc) <= set(be)
    assert profiles(be, bd)[2] <= profiles(aligned_breakpoints(anc, 15), aligned_breakpoints(anc, 15))[2]


def test_reciprocals_and_fractions_exact_enough():
    rng = np.random.default_rng(0)
    for _ in range(20):
        bp = np.unique(np.concatenate([[-16384, 16384], rng.integers(-16384, 16384, 30)]))
        rcp, rsh = reciprocals(bp)
        assert rcp.max() <= 65535 and 0 <= rsh <= 22
        q = rng.integers(bp[0], bp[-1] + 1, 5000)
        i, f = segment_fraction(q, bp, rcp, rsh)
        assert np.all((bp[i] <= q) & ((q < bp[i + 1]) | (i == len(bp) - 2)))
        exact = (q - bp[i]) / (bp[i + 1] - bp[i]) * FRAC_ONE
        wmax, wmin = np.diff(bp).max(), np.diff(bp).min()
        assert np.all(np.abs(f - exact) <= 0.5 + wmax / (2.0 * 2**rsh) + 1e-9)
        assert np.all((f >= 0) & (f <= FRAC_ONE))
        assert np.all((q - bp[i]) * rcp[i] + (1 << (rsh - 1)) < 2**31)
        _ = wmin


def test_integer_lookup_matches_real_interpolation_at_nodes_and_is_close_inside():
    desc = preset("pd7x7")
    lut, _ = compile_lut(desc, size=11, grid="aligned", check_points=200, origin_step=0)
    be, bd = lut.e.bp_array, lut.d.bp_array
    E, D = np.meshgrid(be, bd, indexing="ij")
    v = lookup(lut, E.ravel(), D.ravel())
    assert np.array_equal(v, lut.table_flat)  # exact at every node
    rng = np.random.default_rng(1)
    qe, qd = rng.integers(be[0], be[-1] + 1, (2, 20000))
    real = lut.interpolate(qe / lut.e.scale, qd / lut.d.scale) / lut.value_lsb
    span = np.abs(np.diff(lut.table_flat.reshape(11, 11), axis=0)).max() + np.abs(
        np.diff(lut.table_flat.reshape(11, 11), axis=1)).max()
    assert np.abs(lookup(lut, qe, qd) - real).max() <= span / 256 + 1.5


def test_origin_refinement_halves_the_cells_at_the_origin_until_the_step_is_met():
    bp = np.array([-16384, -8192, 0, 8192, 16384])
    slope = 255 / 8192  # counts per axis LSB: 255 counts across the cell, a count per fraction LSB
    out = origin_breakpoints(bp, lambda q: slope * q, step=1 / 16)
    assert out.tolist() == [-16384, -8192, -4096, -2048, -1024, -512, 0, 512, 1024, 2048, 4096, 8192, 16384]
    assert slope * 512 / FRAC_ONE <= 1 / 16 < slope * 1024 / FRAC_ONE
    # A flat side is left alone; a surface steep only near the origin is refined until the step holds.
    one_sided = origin_breakpoints(bp, lambda q: slope * np.maximum(q, 0), step=1 / 16)
    assert one_sided.tolist() == [-16384, -8192, 0, 512, 1024, 2048, 4096, 8192, 16384]
    steep = origin_breakpoints(bp, lambda q: 40 * np.tanh(q / 300.0), step=1 / 16)
    inner = steep[steep > 0].min()
    assert 40 * np.tanh(inner / 300.0) / FRAC_ONE <= 1 / 16 or inner < 2 * (1 << bucket_shift(-16384, 16384))
    # No cell narrower than one firmware bucket (the segment search steps at most once), the origin
    # added when missing, and step 0 (or no origin inside) leaves the grid alone.
    deep = origin_breakpoints(bp, lambda q: 1e6 * q, step=1 / 16)
    assert np.diff(deep).min() >= 1 << bucket_shift(-16384, 16384) == 512
    assert 0 in origin_breakpoints(np.array([-16384, -5000, 6000, 16384]), lambda q: slope * q)
    assert origin_breakpoints(bp, lambda q: slope * q, step=0).tolist() == bp.tolist()
    assert origin_breakpoints(np.array([0, 100, 16384]), lambda q: slope * q).tolist() == [0, 100, 16384]
    with pytest.raises(ParameterError, match="origin step"):
        compile_lut(preset("sugeno7x7"), origin_step=-1)


def test_lut_validation():
    ax = Axis("e", 16383.0, (-16383, 0, 16383))
    with pytest.raises(ParameterError):
        Axis("e", 1.0, (0, 0, 5))
    with pytest.raises(ParameterError):
        Lut(e=ax, d=ax, table=np.zeros((3, 2), dtype=int), value_shift=6)
    with pytest.raises(ParameterError):
        Lut(e=ax, d=ax, table=np.full((3, 3), 20000), value_shift=6)
    lut = Lut(e=ax, d=ax, table=np.arange(9).reshape(3, 3), value_shift=6)
    assert Lut.from_dict(lut.to_dict()) == lut
