"""Exact FIS surfaces on a grid for a whole population, without compiling an evaluator per candidate.

The tuner needs each candidate's FIS at a few hundred grid points, for tens
of candidates per generation. The general exact evaluator
(:class:`twsbr.fuzzy.inference.Evaluator`) pays a set-up cost per FIS
(measured here: 20-80 ms, the polynomial tables of its inclusion-exclusion
centroid), which would dominate a generation. The systems the search
produces have a structure that gives a cheaper exact method:

- the output sets are a **Ruspini partition from peaks** ``p_0 < ... < p_{K-1}``
  (left shoulder, triangles, right shoulder), so on ``[p_k, p_{k+1}]`` only sets
  ``k`` and ``k+1`` are nonzero and the aggregate is
  ``f(t) = max(imp(w_k, 1 - t), imp(w_{k+1}, t))`` with ``t`` the position in
  the interval -- piecewise linear with kinks only at ``t`` in
  ``{1 - w_k, w_{k+1}, 1/2, w_k, 1 - w_{k+1}}`` (min implication) or at
  ``w_k / (w_k + w_{k+1})`` (product implication). Integrating the pieces
  exactly gives the exact centroid;
- zero-order Sugeno: the weighted average of the rule constants.

:func:`surface` evaluates one FIS on a set of points with this method when
it applies (full AND rule table, Mamdani with max aggregation and centroid,
or Sugeno) and falls back to the exact general evaluator otherwise. Tests
check it against :meth:`twsbr.fuzzy.fis.FIS.evaluate` to 1e-9.
"""

from __future__ import annotations

import numpy as np

__all__ = ["surface", "output_peaks", "fast_path"]


def output_peaks(var) -> np.ndarray | None:
    """Peaks of a Ruspini partition built from peaks (shoulders at the ends), or None."""
    sets = var.sets
    K = len(sets)
    if K < 2 or sets[0].kind != "lshoulder" or sets[-1].kind != "rshoulder":
        return None
    p = [sets[0].params[0]]
    for s in sets[1:-1]:
        if s.kind != "tri":
            return None
        p.append(s.params[1])
    p.append(sets[-1].params[1])
    p = np.array(p)
    if np.any(np.diff(p) <= 0):
        return None
    if sets[0].params[1] != p[1] or sets[-1].params[0] != p[-2]:
        return None
    for k in range(1, K - 1):
        a, b, c = sets[k].params
        if a != p[k - 1] or c != p[k + 1]:
            return None
    if p[0] < var.lo or p[-1] > var.hi:
        return None
    return p


def fast_path(fis) -> bool:
    """Whether :func:`surface` can use the structured exact method for this FIS."""
    if fis.rule_table() is None:
        return False
    if fis.kind == "sugeno":
        return True
    return (fis.aggregation == "max" and fis.defuzz == "centroid" and output_peaks(fis.output) is not None)


def _strengths(fis, e, de) -> np.ndarray:
    mu_e = fis.inputs[0].memberships(e)      # (N, ne)
    mu_d = fis.inputs[1].memberships(de)     # (N, nd)
    if fis.and_method == "min":
        return np.minimum(mu_e[:, :, None], mu_d[:, None, :]).reshape(len(e), -1)
    return (mu_e[:, :, None] * mu_d[:, None, :]).reshape(len(e), -1)


def _segments_integrals(t: np.ndarray, f: np.ndarray):
    """``int f dt`` and ``int t f dt`` of piecewise-linear f through sorted points ``t`` (last axis)."""
    t0, t1 = t[..., :-1], t[..., 1:]
    f0, f1 = f[..., :-1], f[..., 1:]
    d = t1 - t0
    area = np.sum(d * (f0 + f1), axis=-1) * 0.5
    moment = np.sum(d * (f0 * (2 * t0 + t1) + f1 * (t0 + 2 * t1)), axis=-1) / 6.0
    return area, moment


def _mamdani(fis, s: np.ndarray) -> np.ndarray:
    table = fis.rule_table().ravel()
    K = fis.n_outputs
    N = s.shape[0]
    w = np.zeros((N, K))
    for k in range(K):
        mask = table == k
        if mask.any():
            w[:, k] = s[:, mask].max(axis=1)
    p = output_peaks(fis.output)
    lo, hi = fis.output.lo, fis.output.hi
    # Shoulder regions outside the first and last peaks: constant w.
    area = w[:, 0] * (p[0] - lo) + w[:, -1] * (hi - p[-1])
    moment = w[:, 0] * (p[0] ** 2 - lo**2) / 2 + w[:, -1] * (hi**2 - p[-1] ** 2) / 2
    w1, w2 = w[:, :-1], w[:, 1:]                    # (N, K-1)
    h = np.diff(p)                                  # (K-1,)
    if fis.implication == "min":
        cand = np.stack([np.zeros_like(w1), np.ones_like(w1), 1 - w1, w2, np.full_like(w1, 0.5), w1, 1 - w2],
                        axis=-1)
        cand = np.sort(np.clip(cand, 0.0, 1.0), axis=-1)
        f = np.maximum(np.minimum(w1[..., None], 1 - cand), np.minimum(w2[..., None], cand))
    else:
        tot = w1 + w2
        with np.errstate(divide="ignore", invalid="ignore"):
            ts = np.where(tot > 0, w1 / tot, 0.5)
        cand = np.stack([np.zeros_like(w1), ts, np.ones_like(w1)], axis=-1)
        f = np.maximum(w1[..., None] * (1 - cand), w2[..., None] * cand)
    a_t, m_t = _segments_integrals(cand, f)
    area = area + np.sum(h * a_t, axis=1)
    moment = moment + np.sum(h * (p[:-1] * a_t + h * m_t), axis=1)
    mid = 0.5 * (lo + hi)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(area > 0, moment / area, mid)


def _sugeno(fis, s: np.ndarray) -> np.ndarray:
    table = fis.rule_table().ravel()
    c = np.asarray(fis.output.values)[table]
    num = s @ c
    if fis.defuzz == "wtsum":
        return num
    den = s.sum(axis=1)
    mid = 0.5 * (fis.output.lo + fis.output.hi)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, num / den, mid)


def surface(fis, e, de) -> np.ndarray:
    """Exact FIS output at points ``(e, de)`` (same shape), structured method when possible.

    Parameters
    ----------
    fis : twsbr.fuzzy.fis.FIS
    e, de : array_like
        Inputs (any matching shape), in universe units.

    Returns
    -------
    ndarray
        Same shape as the inputs.
    """
    e = np.asarray(e, dtype=float)
    de = np.asarray(de, dtype=float)
    shape = np.broadcast(e, de).shape
    if not fast_path(fis):
        return np.asarray(fis.evaluate(e, de), dtype=float).reshape(shape)
    ef = np.broadcast_to(e, shape).ravel()
    df = np.broadcast_to(de, shape).ravel()
    s = _strengths(fis, ef, df)
    out = _mamdani(fis, s) if fis.kind == "mamdani" else _sugeno(fis, s)
    return out.reshape(shape)
