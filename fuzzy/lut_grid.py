"""Breakpoint placement for the lookup table: uniform, aligned, optimized.

All breakpoints are integers in axis LSB (``q = x * scale``).

- **uniform**: ``n`` equally spaced points over the universe;
- **aligned**: every MF vertex of the input (the axis-parallel kinks of the
  surface) plus extra points shared among the vertex intervals in
  proportion to their lengths, uniform inside each interval;
- **optimized**: starting from aligned, the points inside the vertex
  intervals are moved to equidistribute the interpolation error: with the
  error of interval ``i`` modelled as ``E_i = C_i h_i**p``, the new density
  is ``C_i**(1/p)`` (a few damped iterations, keeping the best).

Every grid then gets the **origin refinement** (:func:`origin_breakpoints`):
the firmware's interpolation fraction has 8 bits, so a cell's output moves
in steps of 1/256 of its span; the cells at the origin, where a balancing
robot spends its time, are halved until that step is at most
``ORIGIN_STEP`` counts (docs/fixed_point.md, section 5).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from twsbr.errors import ParameterError
from twsbr.fuzzy.lut_table import AXIS_MAX, FRAC_ONE, bucket_shift
from twsbr.fuzzy.sets import Variable

__all__ = ["GRIDS", "ORIGIN_STEP", "axis_scale", "anchors", "uniform_breakpoints", "aligned_breakpoints",
           "redistribute", "optimize_breakpoints", "origin_breakpoints"]

GRIDS = ("uniform", "aligned", "optimized")
#: Largest output step [PWM counts] per interpolation-fraction LSB (1/256 of a cell) in the cells at the
#: origin, after the origin refinement.
ORIGIN_STEP = 1.0 / 16


def axis_scale(var: Variable, *, limit: int = AXIS_MAX) -> float:
    """Axis LSB per universe unit: the largest scale keeping ``|q| <= limit`` that puts
    every MF vertex on an integer, if one exists within a factor 2; else ``limit / max|x|``."""
    top = max(abs(var.lo), abs(var.hi))
    a0 = limit / top
    verts = var.vertices()
    if a0 >= 2:
        for a in range(int(math.floor(a0)), int(math.ceil(a0 / 2)) - 1, -1):
            q = verts * a
            if np.all(np.abs(q - np.round(q)) <= 1e-7 * max(1.0, a)):
                return float(a)
        return float(math.floor(a0))
    return a0


def anchors(var: Variable, scale: float) -> np.ndarray:
    """The MF vertices (and universe ends) in axis LSB, rounded, unique."""
    q = np.unique(np.round(var.vertices() * scale).astype(np.int64))
    return q


def uniform_breakpoints(lo: int, hi: int, n: int) -> np.ndarray:
    """``n`` (or fewer, if the range is short) equally spaced integer points from ``lo`` to ``hi``."""
    if n < 2:
        raise ParameterError("need at least 2 breakpoints per axis")
    return np.unique(np.round(np.linspace(lo, hi, n)).astype(np.int64))


def _share(weights: np.ndarray, extra: int, caps: np.ndarray) -> np.ndarray:
    """Integer split of ``extra`` points over intervals by ``weights`` (largest remainder), capped."""
    k = np.zeros(len(weights), dtype=int)
    w = np.maximum(np.asarray(weights, float), 0.0)
    if extra <= 0 or w.sum() <= 0:
        return k
    for _ in range(4):
        free = extra - k.sum()
        if free <= 0:
            break
        open_ = k < caps
        if not np.any(open_):
            break
        ww = np.where(open_, w, 0.0)
        if ww.sum() <= 0:
            ww = open_.astype(float)
        ideal = ww / ww.sum() * free
        add = np.minimum(np.floor(ideal).astype(int), caps - k)
        k += add
        rem = extra - k.sum()
        order = np.argsort(-(ideal - np.floor(ideal)))
        for i in order:
            if rem <= 0:
                break
            if k[i] < caps[i]:
                k[i] += 1
                rem -= 1
    return k


def redistribute(anchor: np.ndarray, n: int, *, cells: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """``n`` integer breakpoints containing ``anchor``, the others placed by a density.

    Parameters
    ----------
    anchor : ndarray of int
        Breakpoints that must stay (vertices, universe ends), increasing.
    n : int
        Total number of breakpoints (at least ``len(anchor)``).
    cells : (edges, rho), optional
        A piecewise-constant density ``rho[i]`` on ``[edges[i], edges[i+1])``;
        default uniform.
    """
    anchor = np.asarray(anchor, dtype=np.int64)
    if n < len(anchor):
        raise ParameterError(f"{n} breakpoints cannot hold the {len(anchor)} aligned vertices")
    if cells is None:
        edges = anchor.astype(float)
        rho = np.ones(len(anchor) - 1)
    else:
        edges, rho = cells

    def mass(a, b):  # integral of rho over [a, b]
        cum = np.concatenate([[0.0], np.cumsum(rho * np.diff(edges))])
        return np.interp(b, edges, cum) - np.interp(a, edges, cum)

    masses = np.array([mass(a, b) for a, b in zip(anchor[:-1], anchor[1:])])
    caps = np.diff(anchor) - 1  # at most one point per LSB
    k = _share(masses, n - len(anchor), caps)
    out = [anchor]
    cum = np.concatenate([[0.0], np.cumsum(rho * np.diff(edges))])
    for a, b, ki in zip(anchor[:-1], anchor[1:], k):
        if ki <= 0:
            continue
        ma, mb = np.interp([a, b], edges, cum)
        targets = ma + (mb - ma) * np.arange(1, ki + 1) / (ki + 1)
        pts = np.round(np.interp(targets, cum, edges)).astype(np.int64)
        pts = np.clip(pts, a + 1, b - 1)
        # Make the points distinct integers inside (a, b).
        for t in range(1, len(pts)):
            pts[t] = max(pts[t], pts[t - 1] + 1)
        for t in range(len(pts) - 1, -1, -1):
            limit = b - (len(pts) - t)
            pts[t] = min(pts[t], limit)
            if t < len(pts) - 1:
                pts[t] = min(pts[t], pts[t + 1] - 1)
        out.append(pts)
    bp = np.unique(np.concatenate(out))
    return bp


def aligned_breakpoints(anchor: np.ndarray, n: int) -> np.ndarray:
    """``n`` breakpoints: the anchors plus points shared by interval length."""
    if n <= len(anchor):
        return np.asarray(anchor, dtype=np.int64)
    return redistribute(anchor, n)


def optimize_breakpoints(anchor_e: np.ndarray, anchor_d: np.ndarray, n_e: int, n_d: int,
                         error_profiles: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray, float]],
                         *, iterations: int = 6, p: float = 1.5, max_ratio: float = 64.0) -> tuple[np.ndarray, np.ndarray]:
    """Error-equidistributing breakpoints.

    Parameters
    ----------
    anchor_e, anchor_d : ndarray of int
        Fixed breakpoints of each axis.
    n_e, n_d : int
        Breakpoints per axis.
    error_profiles : callable
        ``(bp_e, bp_d) -> (E_e, E_d, max_error)``: the largest error in each
        interval of each axis (max over the other axis) and overall.
    iterations : int
        Redistribution steps.
    p : float
        Assumed convergence order of the error in the interval width.
    max_ratio : float
        Bound on the density ratio (keeps the widths within the fraction
        arithmetic's range, see docs/fixed_point.md).

    Returns
    -------
    bp_e, bp_d : ndarray of int
        The best breakpoints seen (lowest max error).
    """
    be = aligned_breakpoints(anchor_e, n_e)
    bd = aligned_breakpoints(anchor_d, n_d)
    best = None
    for it in range(iterations + 1):
        Ee, Ed, emax = error_profiles(be, bd)
        if best is None or emax < best[0]:
            best = (emax, be, bd)
        if it == iterations:
            break
        new = []
        for bp, E, anc, n in ((be, Ee, anchor_e, n_e), (bd, Ed, anchor_d, n_d)):
            h = np.diff(bp).astype(float)
            C = np.maximum(E, 1e-12 * max(E.max(), 1e-300)) / h ** p
            rho = C ** (1.0 / p)
            rho = np.clip(rho, rho.max() / max_ratio, None)
            # Damping: geometric mean with the current density (1/h).
            rho = np.sqrt(rho * (1.0 / h) / np.mean(1.0 / h) * np.mean(rho))
            new.append(redistribute(anc, n, cells=(bp.astype(float), rho)))
        be, bd = new
    return best[1], best[2]


def origin_breakpoints(bp, values_at: Callable[[np.ndarray], np.ndarray], *,
                       step: float = ORIGIN_STEP) -> np.ndarray:
    """``bp`` with the cells on both sides of the origin halved until their output step is at most ``step``.

    A table cell's output moves in steps of 1/256 of its span (the span: the
    change of the output across the cell), the 8-bit interpolation fraction;
    with the few wide cells an exactly linear surface needs, that step is a
    count or more, a staircase a loop that dwells near the origin feels (a
    PD as its exact table cost 4.8 % more than in floating point on the
    default robot; docs/fixed_point.md, section 5). A breakpoint is added at
    the origin when it is inside the range and not one yet; then, on each
    side, the cell touching the origin is halved while its step exceeds
    ``step`` and its halves stay at least one firmware bucket wide
    (:func:`~twsbr.fuzzy.lut_table.bucket_shift`: the segment search then
    still steps at most once).

    Parameters
    ----------
    bp : array_like of int, shape (n,)
        Strictly increasing breakpoints [axis LSB].
    values_at : callable
        ``q -> output`` along the axis through the origin: ``q`` int64
        ndarray [axis LSB], output [PWM counts], same shape.
    step : float
        Target step [counts]; 0 returns ``bp`` unchanged.

    Returns
    -------
    ndarray of int64
        The breakpoints, strictly increasing, ``bp`` among them.
    """
    bp = np.unique(np.asarray(bp, dtype=np.int64))
    if not step > 0 or not bp[0] < 0 < bp[-1]:
        return bp
    min_width = 1 << bucket_shift(bp[0], bp[-1])
    pts = set(int(b) for b in bp) | {0}
    f0 = float(np.asarray(values_at(np.zeros(1, dtype=np.int64)), dtype=float).ravel()[0])
    for side in (-1, 1):
        edge = int(bp[bp < 0].max()) if side < 0 else int(bp[bp > 0].min())
        while abs(edge) >= 2 * min_width:
            span = abs(float(np.asarray(values_at(np.array([edge], dtype=np.int64)), dtype=float).ravel()[0]) - f0)
            if span <= step * FRAC_ONE:
                break
            edge = side * (abs(edge) // 2)
            pts.add(edge)
    return np.array(sorted(pts), dtype=np.int64)
