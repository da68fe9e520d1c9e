"""The search plan: a wall-clock budget turned into numbers of generations, before the search.

:class:`SearchPlan` fixes the work of :meth:`twsbr.tuning.FlcTuner.fit`
(and so its result, for a seed): the generations of the global search's
phases (linear, nonlinear, polish) and of the refinement. It is computed from
the budget with a fixed cost model of this code (:data:`COST_MODEL`), not
from a measurement of the machine at hand, so the same seed, options and
budget give the same result on any machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from twsbr.errors import ParameterError
from twsbr.tuning.problem import MODELS
from twsbr.tuning.quantity import quantity

__all__ = ["COMPILE_SECONDS", "COST_MODEL", "GLOBAL_SECONDS", "SearchPlan", "parse_budget", "split_refinement"]

#: Cost model of one generation, ``steps * (a + b * runs) + candidates * c`` seconds, per
#: model: (a [s/tick], b [s/(run tick)], c [s/candidate]), where ``runs`` counts every
#: candidate's runs. A nonlinear generation of 24 candidates x 48 runs is modelled at 1.2 s,
#: about 1.4x its measured time on the reference 2-core machine, quiet (linear: about 1.4x);
#: ``benchmarks/bench_tune.py`` measures the constants and prints them next to these.
COST_MODEL = {
    "linear": (1.2e-4, 0.11e-6, 1e-3),
    "nonlinear": (4.5e-4, 0.60e-6, 3e-3),
}

#: Estimated seconds of the final table compile (``twsbr lut``'s compiler; exact Sugeno tables).
COMPILE_SECONDS = 4.0

#: Share of the search budget of the global search (the PD stage) and the refinement, and of the
#: global search's phases (linear, nonlinear, polish).
_STAGE_SHARE = {"pd": 0.45, "refine": 0.55}
_PHASE_SHARE = {"linear": 0.4, "nonlinear": 0.45, "polish": 0.15}

#: Most modelled seconds of the global search (its share of a 60 s budget); a larger budget's
#: remainder goes to the refinement. The global search scores every candidate on one noise
#: realisation over 5 s horizons, and more of it went on to fit them: at 120 s its PDs left the
#: settling band late in the 30 s runs (docs/tuning.md, "Larger budgets"). The refinement draws
#: fresh noise every generation and hands its start to a held-out pick with the 30 s runs.
GLOBAL_SECONDS = 15.0


def parse_budget(text) -> float:
    """``"60s"``, ``"2m"``, ``"90"`` -> seconds."""
    try:
        value = float(text) if isinstance(text, (int, float)) else quantity(text, {"s": 1.0, "m": 60.0, "min": 60.0})
    except ValueError:
        raise ParameterError(f"--budget {text!r}: expected seconds, e.g. 60s or 2m") from None
    if not (math.isfinite(value) and value > 0):
        raise ParameterError(f"--budget must be > 0 s, got {text!r}")
    return value


@dataclass(frozen=True)
class SearchPlan:
    """Generations of every stage and phase (fixes the work, hence the result, for a seed).

    Attributes
    ----------
    popsize : int
        Candidates per generation of the global searches.
    pd_linear, pd_nonlinear, pd_polish : int
        Generations (polish: compass iterations) of the global search, the best-PD stage.
    refine : int
        Generations of the refinement (:mod:`twsbr.tuning.refine`): in
        :meth:`FlcTuner.fit`, of the PD then of the FLC (:func:`split_refinement`);
        in :meth:`FlcTuner.fit_pd`, all of the PD.
    finalists : int
        FLC candidates of the refinement ranked in the verification before the table compile.
    """

    popsize: int = 16
    pd_linear: int = 8
    pd_nonlinear: int = 6
    pd_polish: int = 3
    refine: int = 16
    finalists: int = 6

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ParameterError(f"search plan {f.name} must be a non-negative integer")
        if self.popsize < 5:
            raise ParameterError("search plan popsize must be >= 5")
        if self.finalists < 1:
            raise ParameterError("search plan needs at least one finalist")

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> "SearchPlan":
        names = {f.name for f in fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise ParameterError(f"search plan: unknown field(s) {', '.join(bad)} (a plan of another twsbr "
                                 f"version? fields: {', '.join(sorted(names))})")
        return cls(**{k: int(v) for k, v in d.items()})

    @classmethod
    def from_budget(cls, seconds: float, *, runs: int, steps_linear: int, steps_nonlinear: int,
                    n_pd: int, n_flc: int, picks: tuple, against=MODELS,
                    popsize: int | None = None) -> "SearchPlan":
        """The plan that fits ``seconds`` under :data:`COST_MODEL` (deterministic).

        Parameters
        ----------
        seconds : float
            Search budget.
        runs : int
            Runs per candidate (plants x scenarios).
        steps_linear, steps_nonlinear : int
            Ticks per run of each model.
        n_pd, n_flc : int
            Dimensions of the two spaces.
        picks : (int, int)
            PD candidates scored in the held-out picks: after the global search
            (``FlcTuner(heldout_global=...)``) and after the PD refinement (``heldout_pd``
            less its start, whose scores are known).
        against : sequence of str
            Models searched (``linear``, ``nonlinear``).
        popsize : int, optional
            Default: 16, or 24 above 12 dimensions.
        """
        pop = int(popsize or (24 if n_flc > 12 else 16))
        gen_time = _generation_time(runs, steps_linear, steps_nonlinear)
        out = {"popsize": pop, "finalists": 6}
        budget = max(seconds - _verification_time(gen_time, out["finalists"], picks), 0.0)
        share = min(budget * _STAGE_SHARE["pd"], GLOBAL_SECONDS)
        lin_share = _PHASE_SHARE["linear"] if "linear" in against else 0.0
        nl_share = _PHASE_SHARE["nonlinear"] + (0.0 if "linear" in against else _PHASE_SHARE["linear"])
        if "nonlinear" not in against:
            lin_share += nl_share
            nl_share = 0.0
        # Each global phase also evaluates an initial population (+1 generation).
        lin = int(share * lin_share / gen_time("linear", pop)) - 1 if lin_share else 0
        nl = int(share * nl_share / gen_time("nonlinear", pop)) - 1 if nl_share else 0
        pol = int(share * _PHASE_SHARE["polish"] / gen_time("nonlinear", 2 * n_pd))
        out["pd_linear"] = max(lin, 2) if lin_share else 0
        out["pd_nonlinear"] = max(nl, 1) if nl_share else 0
        out["pd_polish"] = max(pol, 1)
        # The refinement (always on the nonlinear model): its start points (one batch) and generations.
        out["refine"] = max(int((budget - share) / gen_time("nonlinear", pop)) - 2, 2)
        return cls(**out)

    def estimate(self, *, runs: int, steps_linear: int, steps_nonlinear: int, n_pd: int, n_flc: int,
                 picks: tuple, against=MODELS) -> float:
        """Estimated seconds of the plan under :data:`COST_MODEL` (arguments as :meth:`from_budget`'s)."""
        gen_time = _generation_time(runs, steps_linear, steps_nonlinear)
        total = _verification_time(gen_time, self.finalists, picks)
        if "linear" in against:
            total += (self.pd_linear + 1) * gen_time("linear", self.popsize)
        if "nonlinear" in against:
            total += (self.pd_nonlinear + 1) * gen_time("nonlinear", self.popsize)
        total += self.pd_polish * gen_time("nonlinear", 2 * n_pd)
        return total + (self.refine + 2) * gen_time("nonlinear", self.popsize)


def split_refinement(refine: int, share: float) -> tuple[int, int]:
    """Generations of :meth:`FlcTuner.fit`'s refinement in the PD space and in the FLC space.

    Parameters
    ----------
    refine : int
        The plan's refinement generations (:attr:`SearchPlan.refine`).
    share : float
        Share of them in the PD space, in [0, 1).

    Returns
    -------
    (g_pd, g_flc) : tuple of int
        ``g_pd = round(share * refine)``, at most ``refine - 2``, and ``g_flc = refine - g_pd - 1``:
        a refinement of ``g`` generations evaluates its start points and then ``g + 1``
        populations, so the two parts evaluate ``refine + 1`` populations, as
        :meth:`FlcTuner.fit_pd`'s one refinement of ``refine`` generations does. With ``g_pd``
        0 (a small share or plan) the whole refinement is the FLC's.
    """
    refine = int(refine)
    g_pd = min(int(round(float(share) * refine)), refine - 2)
    if g_pd < 1:
        return 0, refine
    return g_pd, refine - g_pd - 1


def _generation_time(runs: int, steps_linear: int, steps_nonlinear: int):
    """``gen_time(model, P)``: modelled seconds of one generation of ``P`` candidates (:data:`COST_MODEL`)."""
    def gen_time(model: str, P: int) -> float:
        a, b, c = COST_MODEL[model]
        steps = steps_linear if model == "linear" else steps_nonlinear
        return steps * (a + b * P * runs) + P * c
    return gen_time


def _verification_time(gen_time, finalists: int, picks) -> float:
    """The verification's up-front charge: the finalists on 5 s and 30 s runs, the table compiles,
    and the held-out picks of the best PD of ``picks = (global, refined)`` candidates."""
    pick_time = sum(7 * gen_time("nonlinear", int(k)) for k in picks)
    return 7 * gen_time("nonlinear", finalists) + pick_time + 2 * COMPILE_SECONDS


def _generations(plan: SearchPlan, against) -> int:
    """Generations of :meth:`FlcTuner.fit` (for the progress bar): the global search's and the refinement's."""
    total = plan.pd_polish + plan.refine + 2
    for phase in ("linear", "nonlinear"):
        if phase in against:
            total += getattr(plan, f"pd_{phase}") + 1
    return total
