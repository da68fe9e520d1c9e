"""The lookup-table compiler: the smallest int16 table meeting an error target.

:func:`compile_lut` tabulates the fuzzy PD term ``u_F = Ku S FIS(x_e, x_d)``
of a controller description over the two (scaled, saturated) inputs:

1. each axis gets a scale (axis LSB per universe unit) that puts the MF
   vertices on integers (docs/fixed_point.md);
2. a zero-order Sugeno system with product AND, unit-weight full rule grid
   and Ruspini (sum-to-one) piecewise-linear input partitions is exactly
   bilinear between the input vertices: it is recognised and compiled
   exactly, breakpoints at the vertices, values rounded to the LSB;
3. otherwise breakpoints are placed (``uniform``, ``aligned`` or
   ``optimized``, see :mod:`twsbr.fuzzy.lut_grid`) for square sizes
   ``n x n``, the smallest ``n`` that meets ``max_error`` within ``budget``
   bytes is searched, and the table values minimize the **maximum**
   interpolation error (a linear program, solved with cvxpy; samples in
   every cell plus constraint generation from a dense grid);
4. the result is checked on a dense independent grid (max and mean error of
   the int16 table, and of the bit-exact integer lookup).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
import numpy as np
import scipy.sparse as sps

from twsbr.errors import ParameterError
from twsbr.fuzzy.description import ControllerDescription
from twsbr.fuzzy.lut_grid import GRIDS, ORIGIN_STEP, aligned_breakpoints, anchors, axis_scale, \
    optimize_breakpoints, origin_breakpoints, uniform_breakpoints
from twsbr.fuzzy.lut_table import TABLE_MAX, Axis, Lut, interp_weights, interpolate_grid, lookup

__all__ = ["LutReport", "compile_lut", "lut_bytes", "is_exact_bilinear", "table_errors", "lp_solver"]

_SOLVERS = ("CLARABEL", "HIGHS", "SCIPY", "SCS")


def lut_bytes(n_e: int, n_d: int) -> int:
    """Flash bytes of an ``n_e x n_d`` table (int16 values, breakpoints, uint16 reciprocals)."""
    return 2 * (n_e * n_d + n_e + n_d + (n_e - 1) + (n_d - 1))


def lp_solver() -> str:
    """The LP solver used: the first installed of CLARABEL (interior point, fastest here), HiGHS, SciPy, SCS."""
    import cvxpy as cp

    have = set(cp.installed_solvers())
    for s in _SOLVERS:
        if s in have:
            return s
    raise ParameterError("no LP solver for cvxpy is installed (pip install highspy)")


@dataclass(frozen=True)
class LutReport:
    """What the compiler did and how accurate the table is.

    Errors are measured on a dense grid independent of the fitting samples,
    in PWM counts and as a fraction of the output full scale
    ``Ku S (hi - lo) / 2``.
    """

    grid: str
    shape: tuple[int, int]
    bytes: int
    budget: int
    target: float
    met: bool
    exact: bool
    full_scale: float
    value_lsb: float
    max_error: float
    mean_error: float
    max_error_counts: float
    mean_error_counts: float
    max_error_lsb: float
    fixed_max_error_counts: float
    fixed_mean_error_counts: float
    check_points: int
    solver: str
    seconds: float
    tried: tuple = field(default=())
    origin_step: float = ORIGIN_STEP

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["shape"] = list(self.shape)
        d["tried"] = [list(t) for t in self.tried]
        return d


def is_exact_bilinear(desc: ControllerDescription) -> bool:
    """True if ``u_F`` is exactly bilinear between the input vertices.

    That holds for a zero-order Sugeno FIS with weighted average, product
    AND, one unit-weight rule per pair of input sets, and piecewise-linear
    Ruspini partitions on both inputs: the firing strengths then sum to one
    and each is a product of two functions linear between the vertices.
    """
    fis = desc.fis
    return (fis.kind == "sugeno" and fis.defuzz == "wtaver" and fis.and_method == "prod"
            and fis.rule_table() is not None and all(v.is_ruspini() for v in fis.inputs))


def _value_bound(desc: ControllerDescription) -> float:
    fis = desc.fis
    if fis.kind == "mamdani":
        lo, hi = fis.output_range
        bound = max(abs(lo), abs(hi))
    elif fis.defuzz == "wtaver":
        bound = max(abs(v) for v in fis.output.values)
    else:
        bound = sum(abs(v) for v in fis.output.values)
    return desc.Ku * desc.full_scale * bound


def _value_shift(desc: ControllerDescription) -> int:
    bound = _value_bound(desc)
    if bound > TABLE_MAX:
        raise ParameterError(f"the fuzzy term reaches {bound:.0f} counts; the table holds at most "
                             f"{TABLE_MAX} (lower Ku)")
    k = 8
    while k > 0 and bound * 2 ** k > TABLE_MAX:
        k -= 1
    return k


def _check_grid(lo: float, hi: float, points: int, phase: float = 0.5) -> np.ndarray:
    """``points`` cell points at ``phase`` in each of ``points`` cells, plus both ends."""
    return np.concatenate([[lo], lo + (hi - lo) * (np.arange(points) + phase) / points, [hi]])


def _design_matrix(be: np.ndarray, bd: np.ndarray, xe: np.ndarray, xd: np.ndarray) -> sps.csr_matrix:
    i, te = interp_weights(be, xe)
    j, td = interp_weights(bd, xd)
    nd = len(bd)
    k = i * nd + j
    rows = np.repeat(np.arange(xe.size), 4)
    cols = np.stack([k, k + 1, k + nd, k + nd + 1], axis=1).ravel()
    vals = np.stack([(1 - te) * (1 - td), (1 - te) * td, te * (1 - td), te * td], axis=1).ravel()
    return sps.csr_matrix((vals, (rows, cols)), shape=(xe.size, len(be) * nd))


def _cell_samples(b: np.ndarray, r: int) -> np.ndarray:
    pts = [b[:1]]
    for a, c in zip(b[:-1], b[1:]):
        pts.append(a + (c - a) * np.arange(1, r + 2) / (r + 1))
    return np.concatenate(pts)


def minimax_values(f, be: np.ndarray, bd: np.ndarray, *, check: tuple[np.ndarray, np.ndarray, np.ndarray],
                   bound: float, per_cell: int = 2, rounds: int = 3, solver: str | None = None) -> np.ndarray:
    """Table values minimizing the maximum bilinear interpolation error (LP, cvxpy).

    Parameters
    ----------
    f : callable
        Exact function of universe coordinates ``(xe, xd)`` [counts].
    be, bd : ndarray
        Breakpoints in universe units.
    check : (ge, gd, G)
        Dense tensor grid and its exact values ``G[i, j] = f(ge[i], gd[j])``, for
        constraint generation.
    bound : float
        Bound on the magnitude of the values [counts].
    per_cell : int
        Interior samples per interval and axis.
    rounds : int
        Constraint-generation rounds: worst dense-grid points are added.

    Returns
    -------
    ndarray, shape (n_e * n_d,)
        Real values [counts], row-major.
    """
    import cvxpy as cp

    solver = solver or lp_solver()
    se, sd = _cell_samples(be, per_cell), _cell_samples(bd, per_cell)
    SE, SD = np.meshgrid(se, sd, indexing="ij")
    xe, xd = SE.ravel(), SD.ravel()
    fx = f(xe, xd)
    ge, gd, G = check
    nv = len(be) * len(bd)
    vals = None
    for rnd in range(rounds + 1):
        Phi = _design_matrix(be, bd, xe, xd)
        v = cp.Variable(nv)
        t = cp.Variable()
        cons = [Phi @ v - fx <= t, fx - Phi @ v <= t, v <= bound, v >= -bound]
        prob = cp.Problem(cp.Minimize(t), cons)
        try:
            prob.solve(solver=solver)
        except cp.error.SolverError as exc:
            raise ParameterError(f"table LP failed ({solver}): {exc}") from None
        if v.value is None:
            raise ParameterError(f"table LP failed ({solver}): {prob.status}")
        vals = np.asarray(v.value)
        if rnd == rounds:
            break
        err = np.abs(interpolate_grid(be, bd, vals, ge, gd) - G).ravel()
        worst = np.argpartition(-err, 4000)[:4000] if err.size > 4000 else np.arange(err.size)
        worst = worst[err[worst] > float(t.value) * (1 + 1e-6)]
        if worst.size == 0:
            break
        iw, jw = np.unravel_index(worst, G.shape)
        xe = np.concatenate([xe, ge[iw]])
        xd = np.concatenate([xd, gd[jw]])
        fx = np.concatenate([fx, G[iw, jw]])
    return vals


def table_errors(lut: Lut, f, xe: np.ndarray, xd: np.ndarray, F: np.ndarray | None = None) -> dict:
    """Errors of a table on points ``(xe, xd)`` (universe units) against ``f``.

    Returns a dict with ``max``/``mean`` of the int16 table interpolated in
    real arithmetic and ``fixed_max``/``fixed_mean`` of the bit-exact integer
    lookup at ``q = round(x * scale)`` [counts].
    """
    if F is None:
        F = f(xe, xd)
    err = np.abs(lut.interpolate(xe, xd) - F)
    qe = np.clip(np.floor(xe * lut.e.scale + 0.5).astype(np.int64), lut.e.lo, lut.e.hi)
    qd = np.clip(np.floor(xd * lut.d.scale + 0.5).astype(np.int64), lut.d.lo, lut.d.hi)
    ferr = np.abs(lookup(lut, qe, qd) * lut.value_lsb - F)
    return {"max": float(err.max()), "mean": float(err.mean()), "fixed_max": float(ferr.max()),
            "fixed_mean": float(ferr.mean())}


def compile_lut(desc: ControllerDescription, *, max_error: float = 0.01, budget: int = 8192,
                grid: str = "optimized", exact: str = "auto", check_points: int = 1000,
                solver: str | None = None, size: int | None = None,
                origin_step: float = ORIGIN_STEP) -> tuple[Lut, LutReport]:
    """Compile the fuzzy PD term of ``desc`` into an int16 bilinear table.

    Parameters
    ----------
    desc : ControllerDescription
    max_error : float
        Target max error as a fraction of the output full scale.
    budget : int
        Flash budget [bytes] for table, breakpoints and reciprocals.
    grid : {"uniform", "aligned", "optimized"}
        Breakpoint placement.
    exact : {"auto", "never"}
        Recognise exactly bilinear (Sugeno) systems.
    check_points : int
        Dense check grid points per axis (plus the two ends).
    solver : str, optional
        cvxpy solver (default :func:`lp_solver`).
    size : int, optional
        Force an ``n x n`` table (before the origin refinement) instead of searching.
    origin_step : float
        The origin refinement's target [PWM counts]
        (:func:`~twsbr.fuzzy.lut_grid.origin_breakpoints`): the cells at
        the origin are halved until the output moves at most this much per
        interpolation-fraction LSB; 0 turns the refinement off.

    Returns
    -------
    lut : Lut
    report : LutReport
        ``report.met`` says whether the target was met within the budget.
    """
    if grid not in GRIDS:
        raise ParameterError(f"grid must be one of {', '.join(GRIDS)}, got {grid!r}")
    if not 0 < max_error < 1:
        raise ParameterError(f"max error must be a fraction of full scale in (0, 1), got {max_error}")
    if budget < lut_bytes(2, 2):
        raise ParameterError(f"budget of {budget} bytes is too small for any table")
    if not (np.isfinite(origin_step) and origin_step >= 0):
        raise ParameterError(f"origin step must be >= 0 counts, got {origin_step}")
    t0 = time.perf_counter()
    ve, vd = desc.fis.inputs
    se, sd = axis_scale(ve), axis_scale(vd)
    ae, ad = anchors(ve, se), anchors(vd, sd)
    if grid != "uniform" and lut_bytes(len(ae), len(ad)) > budget and not is_exact_bilinear(desc):
        raise ParameterError(f"budget of {budget} bytes cannot hold the {len(ae)}x{len(ad)} aligned breakpoints "
                             f"(needs {lut_bytes(len(ae), len(ad))}); use --grid uniform or a larger budget")
    k = _value_shift(desc)
    lsb = 2.0 ** -k
    bound = TABLE_MAX * lsb
    fs = desc.output_full_scale

    def f(xe, xd):
        return desc.flc_counts(xe, xd)

    def refined(be_q, bd_q):
        """The breakpoints with the origin refinement (lut_grid.origin_breakpoints)."""
        return (origin_breakpoints(be_q, lambda q: f(q / se, np.zeros(q.shape)), step=origin_step),
                origin_breakpoints(bd_q, lambda q: f(np.zeros(q.shape), q / sd), step=origin_step))

    # Verification (never used for fitting): two dense grids, one at phase
    # 0.29 inside uniform cells, one uniform through the ends (it contains the
    # MF vertices of uniform partitions, where the worst kinks sit).
    grids = []
    for ge_, gd_ in ((_check_grid(ve.lo, ve.hi, check_points, 0.29), _check_grid(vd.lo, vd.hi, check_points, 0.29)),
                     (np.linspace(ve.lo, ve.hi, check_points + 201), np.linspace(vd.lo, vd.hi, check_points + 201))):
        GE, GD = np.meshgrid(ge_, gd_, indexing="ij")
        grids.append((ge_, gd_, f(GE, GD)))

    def table_max_error(lut_: Lut) -> float:
        vals = lut_.table_flat * lut_.value_lsb
        be_, bd_ = lut_.e.universe_points(), lut_.d.universe_points()
        return max(float(np.max(np.abs(interpolate_grid(be_, bd_, vals, g1, g2) - F))) for g1, g2, F in grids)

    gen: list = []  # constraint-generation grid, built on first use
    solver_name = solver or "none"
    tried: list[tuple[int, int, float]] = []

    def make(be_q, bd_q, values, kind):
        table = np.clip(np.floor(values.reshape(len(be_q), len(bd_q)) / lsb + 0.5), -TABLE_MAX, TABLE_MAX)
        return Lut(e=Axis(ve.name, se, tuple(be_q)), d=Axis(vd.name, sd, tuple(bd_q)),
                   table=table.astype(np.int64), value_shift=k, grid=kind)

    def finish(lut: Lut, is_exact: bool) -> tuple[Lut, LutReport]:
        pts = [np.meshgrid(g1, g2, indexing="ij") for g1, g2, _ in grids]
        ce = np.concatenate([p[0].ravel() for p in pts])
        cd = np.concatenate([p[1].ravel() for p in pts])
        errs = table_errors(lut, f, ce, cd, np.concatenate([F.ravel() for _, _, F in grids]))
        rep = LutReport(grid=lut.grid, shape=(lut.e.n, lut.d.n), bytes=lut.nbytes, budget=int(budget),
                        target=float(max_error), met=bool(errs["max"] <= max_error * fs and lut.nbytes <= budget),
                        exact=is_exact, full_scale=fs, value_lsb=lsb, max_error=errs["max"] / fs,
                        mean_error=errs["mean"] / fs, max_error_counts=errs["max"], mean_error_counts=errs["mean"],
                        max_error_lsb=errs["max"] / lsb, fixed_max_error_counts=errs["fixed_max"],
                        fixed_mean_error_counts=errs["fixed_mean"], check_points=int(ce.size),
                        solver="none" if is_exact else solver_name, seconds=time.perf_counter() - t0,
                        tried=tuple(tried), origin_step=float(origin_step))
        stats = rep.to_dict()
        stats.pop("tried")
        # The table's stats go into lut.json: no wall-clock time there, so the
        # same controller always gives the same file (and firmware config hash).
        stats.pop("seconds")
        return Lut(e=lut.e, d=lut.d, table=lut.table, value_shift=lut.value_shift, grid=lut.grid,
                   stats=stats), rep

    # -- exactly bilinear systems -------------------------------------------
    if exact == "auto" and is_exact_bilinear(desc):
        verts_ok = all(np.allclose(v.vertices() * s, np.round(v.vertices() * s), atol=1e-7)
                       for v, s in ((ve, se), (vd, sd)))
        be_x, bd_x = refined(ae, ad)  # a bilinear surface stays exact on the refined cells
        if verts_ok and lut_bytes(len(be_x), len(bd_x)) <= budget:
            BE, BD = np.meshgrid(be_x / se, bd_x / sd, indexing="ij")
            lut = make(be_x, bd_x, f(BE.ravel(), BD.ravel()), "exact")
            tried.append((len(be_x), len(bd_x), float("nan")))
            return finish(lut, True)

    # -- search the size ------------------------------------------------------
    sample_pts = 400
    pe = _check_grid(ve.lo, ve.hi, sample_pts)
    pd_ = _check_grid(vd.lo, vd.hi, sample_pts)
    PE, PD = np.meshgrid(pe, pd_, indexing="ij")
    pf = f(PE, PD)

    def interp_profiles(be_q, bd_q):
        be, bd = be_q / se, bd_q / sd
        BE, BD = np.meshgrid(be, bd, indexing="ij")
        vals = f(BE.ravel(), BD.ravel())
        E = np.abs(interpolate_grid(be, bd, vals, pe, pd_) - pf)
        ie = np.clip(np.searchsorted(be, pe, side="right") - 1, 0, len(be) - 2)
        jd = np.clip(np.searchsorted(bd, pd_, side="right") - 1, 0, len(bd) - 2)
        Ee = np.zeros(len(be) - 1)
        Ed = np.zeros(len(bd) - 1)
        np.maximum.at(Ee, ie, E.max(axis=1))
        np.maximum.at(Ed, jd, E.max(axis=0))
        return Ee, Ed, float(E.max())

    def breakpoints(n):
        if grid == "uniform":
            return refined(uniform_breakpoints(ae[0], ae[-1], n), uniform_breakpoints(ad[0], ad[-1], n))
        ne, nd = max(n, len(ae)), max(n, len(ad))
        if grid == "aligned":
            return refined(aligned_breakpoints(ae, ne), aligned_breakpoints(ad, nd))
        return refined(*optimize_breakpoints(ae, ad, ne, nd, interp_profiles))

    def lp_table(n):
        nonlocal solver_name
        if not gen:
            solver_name = solver or lp_solver()
            ng = max(60, min(600, 3 * check_points // 5))
            g1 = np.union1d(_check_grid(ve.lo, ve.hi, ng), np.linspace(ve.lo, ve.hi, ng + 1))
            g2 = np.union1d(_check_grid(vd.lo, vd.hi, ng), np.linspace(vd.lo, vd.hi, ng + 1))
            G1, G2 = np.meshgrid(g1, g2, indexing="ij")
            gen.extend([g1, g2, f(G1, G2)])
        be_q, bd_q = breakpoints(n)
        vals = minimax_values(f, be_q / se, bd_q / sd, check=tuple(gen), bound=bound, solver=solver_name)
        lut = make(be_q, bd_q, vals, grid)
        err = table_max_error(lut) / fs
        tried.append((lut.e.n, lut.d.n, err))
        return lut, err

    n_min = 2 if grid == "uniform" else max(len(ae), len(ad))
    # Room for the origin refinement: what it adds to the anchors (finish() checks the final size).
    xe, xd = (len(b) - len(a) for a, b in zip((ae, ad), refined(ae, ad)))
    n_max = n_min
    while lut_bytes(n_max + 1 + xe, n_max + 1 + xd) <= budget and n_max < 4096:
        n_max += 1
    if lut_bytes(n_min + xe, n_min + xd) > budget:
        raise ParameterError(f"budget of {budget} bytes cannot hold the {n_min} aligned breakpoints per axis")
    if size is not None:
        if size < n_min:
            raise ParameterError(f"size {size} is below the {n_min} breakpoints the grid needs")
        lut, _ = lp_table(int(size))
        return finish(lut, False)
    # Interpolation error (node values = exact values) brackets the minimax
    # error from above; the LP typically halves it.
    target = max_error * fs
    cache: dict[int, float] = {}

    def interp_err(n):
        if n not in cache:
            be_q, bd_q = breakpoints(n)
            cache[n] = interp_profiles(be_q, bd_q)[2]
        return cache[n]

    lo, hi = n_min, n_max
    if interp_err(hi) <= target:  # smallest n whose plain interpolation meets the target
        while lo < hi:
            mid = (lo + hi) // 2
            if interp_err(mid) <= target:
                hi = mid
            else:
                lo = mid + 1
    n_up = hi
    # First guess: the LP typically halves the interpolation error.
    lo, hi = n_min, n_up
    while lo < hi:
        mid = (lo + hi) // 2
        if interp_err(mid) <= 2.0 * target:
            hi = mid
        else:
            lo = mid + 1
    results: dict[int, tuple[Lut, float]] = {}

    def ok(n):
        if n not in results:
            results[n] = lp_table(n)
        return results[n][1] <= max_error

    n = lo
    if ok(n):
        while n > n_min and ok(n - 1):
            n -= 1
    else:
        fail, step = n, 1
        while True:
            n2 = min(n_max, fail + step)
            if ok(n2):
                break
            if n2 >= n_max:
                return finish(results[n2][0], False)  # best effort: report.met is False
            fail, step = n2, step * 2
        good = n2
        while good - fail > 1:
            mid = (good + fail) // 2
            if ok(mid):
                good = mid
            else:
                fail = mid
        n = good
    return finish(results[n][0], False)
