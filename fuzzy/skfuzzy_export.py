"""Export a Mamdani :class:`~twsbr.fuzzy.fis.FIS` as a scikit-fuzzy ``ControlSystem``.

scikit-fuzzy samples every variable on a universe array; the export uses a
*vertex-aligned* universe (a uniform grid with every MF breakpoint added), on
which scikit-fuzzy's linear interpolation of the MFs is exact. Its own
defuzzification is then exact on the sampled aggregate except for kinks
between grid points (it inserts each set's own cut points only), which is
the residual the exactness test bounds.

>>> from twsbr.fuzzy.presets import pd7x7_fis
>>> system = to_skfuzzy(pd7x7_fis())                        # doctest: +SKIP
>>> sim = skfuzzy_simulation(system); sim.input["e"] = 0.3; sim.compute()  # doctest: +SKIP

Requires scikit-fuzzy's control API (which needs networkx).
"""

from __future__ import annotations

import math

import numpy as np

from twsbr.errors import ParameterError
from twsbr.fuzzy.fis import FIS
from twsbr.fuzzy.sets import MembershipFunction, Variable

__all__ = ["aligned_universe", "to_skfuzzy", "skfuzzy_simulation"]


def aligned_universe(var: Variable, points: int = 1201) -> np.ndarray:
    """A uniform grid of ``points`` on the universe with every MF breakpoint inside it added."""
    if points < 2:
        raise ParameterError("a universe needs at least 2 points")
    grid = np.linspace(var.lo, var.hi, int(points))
    return np.union1d(grid, var.vertices())


def _mf_array(mf: MembershipFunction, x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    import skfuzzy as fuzz

    a, b, c, d = mf.trapezoid
    span = hi - lo
    # Shoulders: a trapezoid whose flat part runs past the universe edge.
    if math.isinf(a):
        a = b = min(lo, c) - span
    if math.isinf(d):
        c = d = max(hi, b) + span
    if mf.kind == "tri":
        return fuzz.trimf(x, [a, b, d])
    return fuzz.trapmf(x, [a, b, c, d])


def _import_control():
    try:
        from skfuzzy import control as ctrl
    except ImportError as exc:  # networkx missing
        raise ParameterError(f"scikit-fuzzy's control API is not available ({exc}); pip install networkx") from None
    return ctrl


def to_skfuzzy(fis: FIS, *, points: int = 1201):
    """Build the same Mamdani system in scikit-fuzzy.

    Parameters
    ----------
    fis : FIS
        A Mamdani FIS with min implication (scikit-fuzzy always cuts) and
        max aggregation.
    points : int
        Uniform points per universe (breakpoints are added).

    Returns
    -------
    skfuzzy.control.ControlSystem
    """
    if fis.kind != "mamdani":
        raise ParameterError("scikit-fuzzy's control API has no Sugeno systems; export a Mamdani FIS")
    if fis.implication != "min":
        raise ParameterError("scikit-fuzzy's control API only does min (cut) implication")
    ctrl = _import_control()
    ants = []
    for var in fis.inputs:
        x = aligned_universe(var, points)
        ant = ctrl.Antecedent(x, var.name)
        for s in var.sets:
            ant[s.name] = _mf_array(s, x, var.lo, var.hi)
        ants.append(ant)
    out = fis.output
    y = aligned_universe(out, points)
    con = ctrl.Consequent(y, out.name, defuzzify_method=fis.defuzz)
    for s in out.sets:
        con[s.name] = _mf_array(s, y, out.lo, out.hi)
    and_func = np.fmin if fis.and_method == "min" else np.multiply
    or_func = np.fmax if fis.or_method == "max" else (lambda a, b: a + b - a * b)
    rules = []
    for r in fis.rules:
        terms = []
        for ant, var, idx, neg in zip(ants, fis.inputs, r.inputs, r.negate):
            if idx is None:
                continue
            t = ant[var.sets[idx].name]
            terms.append(~t if neg else t)
        expr = terms[0]
        for t in terms[1:]:
            expr = (expr & t) if r.connective == "and" else (expr | t)
        cons = con[out.sets[r.output].name]
        if r.weight != 1.0:
            cons = cons % r.weight
        rules.append(ctrl.Rule(expr, cons, and_func=and_func, or_func=or_func))
    return ctrl.ControlSystem(rules)


def skfuzzy_simulation(system, **kwargs):
    """A ``ControlSystemSimulation`` of ``system`` (no result caching by default)."""
    ctrl = _import_control()
    kwargs.setdefault("cache", False)
    return ctrl.ControlSystemSimulation(system, **kwargs)
