"""Exact, vectorized evaluation of a :class:`~twsbr.fuzzy.fis.FIS`.

All membership functions are piecewise linear, so every Mamdani aggregate
``A(y) = max_k imp(a_k, mu_k(y))`` is piecewise linear too and its centroid,
bisector and mean of maximum have closed forms. Two exact methods are used:

**Inclusion-exclusion (Mamdani, min implication, centroid).** For real
numbers ``max_k x_k = sum_{S != {}} (-1)^(|S|+1) min_{k in S} x_k``. With
``x_k = min(a_k, mu_k(y))`` each term is ``min(c_S, m_S(y))`` with
``c_S = min_{k in S} a_k`` (sample dependent) and ``m_S = min_{k in S} mu_k``
(static). Only subsets whose sets overlap with positive length contribute
(for a partition: the single sets and the neighbouring pairs). For a static
piecewise-linear ``m``, ``F(c) = int min(c, m(y)) dy`` is a piecewise quadratic
and ``G(c) = int y min(c, m(y)) dy`` a piecewise cubic polynomial of ``c``
whose breakpoints are the vertex heights of ``m``; their coefficients are
derived exactly once, so evaluating the centroid ``sum(+-G) / sum(+-F)`` costs
a few polynomial evaluations per sample, with no sampling and no sorting.

**Envelope (everything else).** On each interval between consecutive
output-MF vertices every MF is linear, so the aggregate can only kink where a
line meets a cut level or another line. Those candidate points are computed
per sample, sorted, and the piecewise-linear aggregate is integrated
exactly (centroid), its cumulative area inverted (bisector), or its maximum
set measured (mom).

Sugeno systems are a weighted average of the rule constants.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
from numpy.polynomial import Polynomial as P

from twsbr.errors import ParameterError
from twsbr.fuzzy.sets import Variable, min_segments

__all__ = ["Evaluator", "centroid_of_segments"]

_VERTICAL = 1e150  # slope used for vertical MF edges (MATLAB closed-top semantics)
_MAX_TERMS = 512


class _MFTable:
    """Vectorized membership evaluation of one input variable."""

    def __init__(self, var: Variable):
        b, ia, c, id_ = [], [], [], []
        for s in var.sets:
            a_, b_, c_, d_ = s.trapezoid
            if np.isinf(a_):
                b.append(0.0), ia.append(0.0)
            else:
                b.append(b_), ia.append(_VERTICAL if b_ == a_ else 1.0 / (b_ - a_))
            if np.isinf(d_):
                c.append(0.0), id_.append(0.0)
            else:
                c.append(c_), id_.append(_VERTICAL if d_ == c_ else 1.0 / (d_ - c_))
        self.b, self.ia = np.array(b)[:, None], np.array(ia)[:, None]
        self.c, self.id = np.array(c)[:, None], np.array(id_)[:, None]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Memberships of ``x`` (N,) in every set: shape (K, N)."""
        left = (x - self.b) * self.ia
        left += 1.0
        right = (self.c - x) * self.id
        right += 1.0
        np.minimum(left, right, out=left)
        np.clip(left, 0.0, 1.0, out=left)
        return left


def _segments_area(seg: np.ndarray) -> float:
    return float(np.sum((seg[:, 1] - seg[:, 0]) * (seg[:, 2] + seg[:, 3]) * 0.5))


def centroid_of_segments(seg: np.ndarray) -> tuple[float, float]:
    """Exact area and first moment of a piecewise-linear function given as segments ``(x0, x1, h0, h1)``."""
    x0, x1, h0, h1 = seg.T
    d = x1 - x0
    area = np.sum(d * (h0 + h1) / 2)
    moment = np.sum(d / 6 * (x0 * (2 * h0 + h1) + x1 * (h0 + 2 * h1)))
    return float(area), float(moment)


def _band_polys(seg: np.ndarray, lo_level: float, hi_level: float) -> tuple[P, P]:
    """Exact ``F(c)``, ``G(c)`` as polynomials of ``u = c - lo_level`` for ``c`` in the band."""
    c = P([lo_level, 1.0])  # c as a polynomial of u
    F = P([0.0])
    G = P([0.0])
    for x0, x1, h0, h1 in seg:
        d = x1 - x0
        lo_h, hi_h = min(h0, h1), max(h0, h1)
        if hi_h <= lo_level:  # segment entirely under the cut: full area
            F = F + d * (h0 + h1) / 2
            G = G + d / 6 * (x0 * (2 * h0 + h1) + x1 * (h0 + 2 * h1))
        elif lo_h >= hi_level:  # segment entirely above the cut: rectangle of height c
            F = F + c * d
            G = G + c * ((x1 * x1 - x0 * x0) / 2)
        elif h1 > h0:  # rising, crossed by the cut inside the band
            yc = x0 + (c - h0) * (d / (h1 - h0))
            F = F + (yc - x0) * (c + h0) / 2 + c * (x1 - yc)
            G = G + (yc - x0) / 6 * ((2 * h0 + c) * x0 + (h0 + 2 * c) * yc) + c * (x1 * x1 - yc * yc) / 2
        else:  # falling
            yc = x0 + (h0 - c) * (d / (h0 - h1))
            F = F + c * (yc - x0) + (x1 - yc) * (c + h1) / 2
            G = G + c * (yc * yc - x0 * x0) / 2 + (x1 - yc) / 6 * ((2 * c + h1) * yc + (c + 2 * h1) * x1)
    return F, G


class Evaluator:
    """Compiled exact evaluator of a FIS (built once, reused for every batch).

    Parameters
    ----------
    fis : FIS
        The system.
    method : {"auto", "envelope"}
        ``auto`` uses the inclusion-exclusion closed form where it applies
        (Mamdani, min implication, centroid) and the envelope otherwise;
        ``envelope`` forces the envelope method (a cross-check).
    """

    def __init__(self, fis, *, method: str = "auto"):
        if method not in ("auto", "envelope"):
            raise ParameterError(f"unknown evaluation method {method!r}")
        self.fis = fis
        self._mf = [_MFTable(v) for v in fis.inputs]
        self._setup_rules()
        self.method = "weighted"
        if fis.kind == "mamdani":
            out = fis.output
            self._lo, self._hi = out.lo, out.hi
            self.method = "envelope"
            if method == "auto" and fis.implication == "min" and fis.defuzz == "centroid":
                if self._setup_inclusion_exclusion():
                    self.method = "inclusion-exclusion"
            if self.method == "envelope":
                self._setup_envelope()
        else:
            self._lo, self._hi = fis.output.lo, fis.output.hi
            self._z = np.array([fis.output.values[r.output] for r in self._sorted_rules])
        self._default = 0.5 * (self._lo + self._hi)

    # -- rules --------------------------------------------------------------
    def _setup_rules(self) -> None:
        # Rules are kept sorted by consequent so that the firing strengths come
        # out grouped by output set (rows of a (R, N) array).
        rules = self.fis.rules
        out = np.array([r.output for r in rules])
        order = np.argsort(out, kind="stable")
        rules = [rules[i] for i in order]
        self._sorted_rules = rules
        self._w = np.array([r.weight for r in rules])[:, None]
        self._unit_weights = bool(np.all(self._w == 1.0))
        simple = all(r.connective == "and" and None not in r.inputs and not any(r.negate) for r in rules)
        self._simple = simple
        if simple:
            self._ri = np.array([r.inputs[0] for r in rules])
            self._rj = np.array([r.inputs[1] for r in rules])
        else:
            # Extended rows: [mu (K), 1 - mu (K), 1, 0]; pick per rule.
            cols = []
            for v_idx, var in enumerate(self.fis.inputs):
                k = len(var.sets)
                col = []
                for r in rules:
                    i = r.inputs[v_idx]
                    if i is None:
                        col.append(2 * k if r.connective == "and" else 2 * k + 1)
                    else:
                        col.append(i + (k if r.negate[v_idx] else 0))
                cols.append(np.array(col))
            self._ri, self._rj = cols
            self._is_or = np.array([r.connective == "or" for r in rules])[:, None]
        used, starts = np.unique(out[order], return_index=True)
        self._used = used  # output indices that have rules
        self._starts = starts
        self._one_rule_per_output = len(used) == len(rules)

    def _firing(self, e: np.ndarray, de: np.ndarray) -> np.ndarray:
        """Firing strengths, shape (R, N), rules sorted by consequent."""
        me = self._mf[0](e)
        md = self._mf[1](de)
        f = self.fis
        if self._simple:
            ae = me[self._ri]
            ad = md[self._rj]
            if f.and_method == "min":
                w = np.minimum(ae, ad, out=ae)
            else:
                w = np.multiply(ae, ad, out=ae)
        else:
            n = e.shape[0]
            one, zero = np.ones((1, n)), np.zeros((1, n))
            me = np.concatenate([me, 1.0 - me, one, zero], axis=0)
            md = np.concatenate([md, 1.0 - md, one, zero], axis=0)
            ae, ad = me[self._ri], md[self._rj]
            w_and = np.minimum(ae, ad) if f.and_method == "min" else ae * ad
            w_or = np.maximum(ae, ad) if f.or_method == "max" else ae + ad - ae * ad
            w = np.where(self._is_or, w_or, w_and)
        if not self._unit_weights:
            w = w * self._w
        return w

    def _activations(self, w: np.ndarray) -> np.ndarray:
        """Largest firing strength per used output set: shape (G, N)."""
        if self._one_rule_per_output:
            return w
        return np.maximum.reduceat(w, self._starts, axis=0)

    # -- inclusion-exclusion --------------------------------------------------
    def _setup_inclusion_exclusion(self) -> bool:
        out = self.fis.output
        sets = [out.sets[k] for k in self._used]
        g = len(sets)
        terms: list[tuple[int, ...]] = []
        segs: dict[tuple[int, ...], np.ndarray] = {}

        def grow(S: tuple[int, ...]) -> bool:
            for k in range(S[-1] + 1, g):
                S2 = S + (k,)
                seg = min_segments([sets[i] for i in S2], out.lo, out.hi)
                if _segments_area(seg) > 0.0:
                    terms.append(S2)
                    segs[S2] = seg
                    if len(terms) > _MAX_TERMS or not grow(S2):
                        return False
            return True

        for k in range(g):
            seg = min_segments([sets[k]], out.lo, out.hi)
            terms.append((k,))
            segs[(k,)] = seg
            if not grow((k,)):
                return False
        t = len(terms)
        smax = max(len(S) for S in terms)
        members = np.array([list(S) + [S[0]] * (smax - len(S)) for S in terms])
        sign = np.array([1.0 if len(S) % 2 else -1.0 for S in terms])
        levels, fco, gco = [], [], []
        for S in terms:
            seg = segs[S]
            seg = seg[(seg[:, 2] > 0) | (seg[:, 3] > 0)]
            lv = np.unique(np.concatenate([[0.0], seg[:, 2], seg[:, 3]]))
            lv = lv[lv >= 0.0]
            fs, gs = [], []
            for j in range(len(lv) - 1):
                F, G = _band_polys(seg, lv[j], lv[j + 1])
                fs.append(np.pad(F.coef, (0, 3 - len(F.coef)))[:3])
                gs.append(np.pad(G.coef, (0, 4 - len(G.coef)))[:4])
            levels.append(lv)
            fco.append(fs)
            gco.append(gs)
        lmax = max(len(lv) - 1 for lv in levels)
        self._ie_members = members
        self._ie_sign = sign
        self._ie_top = np.array([lv[-1] for lv in levels])
        self._ie_nbands = lmax
        if lmax == 1:
            self._ie_fT = np.array([f[0] for f in fco]).T[:, :, None]  # (3, T, 1)
            self._ie_gT = np.array([g_[0] for g_ in gco]).T[:, :, None]  # (4, T, 1)
        else:
            lev = np.full((t, lmax + 1), np.inf)
            fpad = np.zeros((t, lmax, 3))
            gpad = np.zeros((t, lmax, 4))
            for i, (lv, fs, gs) in enumerate(zip(levels, fco, gco)):
                lev[i, : len(lv)] = lv
                fpad[i, : len(fs)] = fs
                gpad[i, : len(gs)] = gs
                # Bands past the top are never selected (c is clipped to the top).
            self._ie_levels = lev
            self._ie_f = fpad.reshape(t * lmax, 3)
            self._ie_g = gpad.reshape(t * lmax, 4)
        self.n_terms = t
        return True

    def _centroid_ie(self, act: np.ndarray) -> np.ndarray:
        mem = self._ie_members
        c = act[mem[:, 0]]
        for s in range(1, mem.shape[1]):
            np.minimum(c, act[mem[:, s]], out=c)
        np.minimum(c, self._ie_top[:, None], out=c)
        if self._ie_nbands == 1:
            f, g = self._ie_fT, self._ie_gT
            F = f[2] * c
            F += f[1]
            F *= c
            F += f[0]
            G = g[3] * c
            G += g[2]
            G *= c
            G += g[1]
            G *= c
            G += g[0]
        else:
            lev = self._ie_levels
            t, lmax = lev.shape[0], self._ie_nbands
            band = np.zeros(c.shape, dtype=np.intp)
            for j in range(1, lmax):
                band += c > lev[:, j:j + 1]  # strict: c == top stays in the last band
            flat = band + (np.arange(t) * lmax)[:, None]
            u = c - lev[np.arange(t)[:, None], band]
            f, g = self._ie_f[flat], self._ie_g[flat]
            F = ((f[..., 2] * u + f[..., 1]) * u) + f[..., 0]
            G = (((g[..., 3] * u + g[..., 2]) * u + g[..., 1]) * u) + g[..., 0]
        den = self._ie_sign @ F
        num = self._ie_sign @ G
        return self._finish(num, den)

    def _finish(self, num: np.ndarray, den: np.ndarray) -> np.ndarray:
        scale = (self._hi - self._lo)
        ok = den > 1e-300 * scale
        out = np.full(num.shape, self._default)
        np.divide(num, den, out=out, where=ok)
        return out

    # -- envelope -------------------------------------------------------------
    def _setup_envelope(self) -> None:
        out = self.fis.output
        sets = [out.sets[k] for k in self._used]
        pts = {out.lo, out.hi}
        for s in sets:
            for p in s.trapezoid:
                if out.lo < p < out.hi:
                    pts.add(float(p))
        xs = np.array(sorted(pts))
        self._env_x = xs
        intervals = []
        for p in range(len(xs) - 1):
            x0, x1 = xs[p], xs[p + 1]
            h0 = np.array([s._value_side(x0, +1) for s in sets])
            h1 = np.array([s._value_side(x1, -1) for s in sets])
            act = np.nonzero((h0 > 0) | (h1 > 0))[0]
            stat = []
            for ii, k in enumerate(act):
                for j in act[ii + 1:]:
                    d0, d1 = h0[k] - h0[j], h1[k] - h1[j]
                    if d0 * d1 < 0:
                        stat.append(d0 / (d0 - d1))
            intervals.append((x0, x1, act, h0[act], h1[act], np.array(stat)))
        self._env_iv = intervals

    def _envelope(self, act: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Aggregate as points ``(y, A)``, each (N, M), sorted in ``y``; linear in between."""
        n = act.shape[0]
        imp_min = self.fis.implication == "min"
        ys, vs = [], []
        for x0, x1, idx, h0, h1, stat in self._env_iv:
            a = act[:, idx]  # (N, m)
            s = h1 - h0
            cands = [np.zeros((n, 1)), np.ones((n, 1))]
            if stat.size and imp_min:
                cands.append(np.broadcast_to(stat, (n, stat.size)))
            m = len(idx)
            if m:
                with np.errstate(divide="ignore", invalid="ignore"):
                    if imp_min:
                        for k in range(m):
                            if s[k] != 0:
                                cands.append((a - h0[k]) / s[k])
                    else:
                        for k in range(m):
                            for j in range(k + 1, m):
                                num = a[:, j] * h0[j] - a[:, k] * h0[k]
                                den = a[:, k] * s[k] - a[:, j] * s[j]
                                cands.append((num / den)[:, None])
            t = np.concatenate(cands, axis=1)
            t = np.nan_to_num(t, nan=0.0, posinf=1.0, neginf=0.0)
            np.clip(t, 0.0, 1.0, out=t)
            t.sort(axis=1)
            if m:
                lines = h0[None, None, :] + t[:, :, None] * s[None, None, :]
                if imp_min:
                    val = np.minimum(lines, a[:, None, :]).max(axis=2)
                else:
                    val = (lines * a[:, None, :]).max(axis=2)
            else:
                val = np.zeros_like(t)
            ys.append(x0 + t * (x1 - x0))
            vs.append(val)
        return np.concatenate(ys, axis=1), np.concatenate(vs, axis=1)

    def _defuzz_envelope(self, act: np.ndarray) -> np.ndarray:
        y, v = self._envelope(act)
        dy = np.diff(y, axis=1)
        v0, v1 = v[:, :-1], v[:, 1:]
        area = dy * (v0 + v1) * 0.5
        how = self.fis.defuzz
        if how == "centroid":
            mom = dy / 6.0 * (y[:, :-1] * (2 * v0 + v1) + y[:, 1:] * (v0 + 2 * v1))
            return self._finish(mom.sum(axis=1), area.sum(axis=1))
        if how == "bisector":
            return self._bisector(y, v, area)
        return self._mom(y, v, dy)

    def _bisector(self, y, v, area) -> np.ndarray:
        n = y.shape[0]
        cum = np.cumsum(area, axis=1)
        total = cum[:, -1]
        half = 0.5 * total
        i = np.argmax(cum >= half[:, None], axis=1)
        rows = np.arange(n)
        before = np.where(i > 0, cum[rows, np.maximum(i - 1, 0)], 0.0)
        need = half - before
        y0, y1 = y[rows, i], y[rows, i + 1]
        a0, a1 = v[rows, i], v[rows, i + 1]
        w = y1 - y0
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = np.where(w > 0, (a1 - a0) / w, 0.0)
            # a0*t + slope*t^2/2 = need, root in [0, w]
            disc = np.sqrt(np.maximum(a0 * a0 + 2 * slope * need, 0.0))
            t_quad = 2 * need / (a0 + disc)  # stable form of (-a0 + disc)/slope
            t = np.where(a0 + disc > 0, t_quad, 0.0)
        t = np.clip(t, 0.0, np.maximum(w, 0.0))
        out = y0 + t
        return np.where(total > 0, out, self._default)

    def _mom(self, y, v, dy) -> np.ndarray:
        vmax = v.max(axis=1, keepdims=True)
        tol = 1e-12 * np.maximum(vmax, 1e-300)
        at = np.abs(v - vmax) <= tol
        plateau = at[:, :-1] & at[:, 1:] & (dy > 0)
        length = np.where(plateau, dy, 0.0)
        tot = length.sum(axis=1)
        mid = 0.5 * (y[:, :-1] + y[:, 1:])
        with np.errstate(invalid="ignore", divide="ignore"):
            plat_mean = (length * mid).sum(axis=1) / tot
            # Isolated maxima: distinct y values where A attains its maximum.
            pts_mean = np.nansum(np.where(at, y, 0.0), axis=1) / at.sum(axis=1)
        res = np.where(tot > 0, plat_mean, pts_mean)
        return np.where(vmax[:, 0] > 0, res, self._default)

    # -- public -------------------------------------------------------------
    def _eval_flat(self, e: np.ndarray, de: np.ndarray) -> np.ndarray:
        w = self._firing(e, de)
        if self.fis.kind == "sugeno":
            num = self._z @ w
            if self.fis.defuzz == "wtsum":
                return num
            return self._finish(num, w.sum(axis=0))
        act = self._activations(w)
        if self.method == "inclusion-exclusion":
            return self._centroid_ie(act)
        return self._defuzz_envelope(np.ascontiguousarray(act.T))

    def evaluate(self, e: Any, de: Any, *, workers: int | None = None, chunk: int = 8192) -> np.ndarray:
        """Exact crisp output, vectorized.

        Parameters
        ----------
        e, de : array_like
            Inputs of broadcastable shapes.
        workers : int, optional
            Threads for large batches (default: up to 2, one per core).
        chunk : int
            Samples per block (blocks stay in the CPU cache).

        Returns
        -------
        ndarray
            Output of shape ``broadcast(e, de)``.
        """
        e, de = np.broadcast_arrays(np.asarray(e, dtype=float), np.asarray(de, dtype=float))
        shape = e.shape
        ef, df = e.ravel(), de.ravel()
        n = ef.size
        if n <= chunk:
            return self._eval_flat(ef, df).reshape(shape) if n else np.zeros(shape)
        out = np.empty(n)
        bounds = [(i, min(i + chunk, n)) for i in range(0, n, chunk)]

        def job(b):
            out[b[0]:b[1]] = self._eval_flat(ef[b[0]:b[1]], df[b[0]:b[1]])

        if workers is None:
            workers = min(2, os.cpu_count() or 1)
        if workers > 1 and len(bounds) > 1:
            with ThreadPoolExecutor(max_workers=workers) as pool:
                list(pool.map(job, bounds))
        else:
            for b in bounds:
                job(b)
        return out.reshape(shape)
