"""How the tuner scores its finalists: the reported cost, on held-out sensor noise.

The search ranks candidates on one fixed set of sensor-noise realisations
(common random numbers: every candidate sees the same noise, so that
differences are the controllers'). A candidate that wins there is partly
chosen for that noise: on this plant (dead zone, Coulomb friction) the
closed loop is sensitive enough that a late excursion out of the settling
band comes or goes with the noise, and a re-run of the winner on other
noise is worse than its search score (the winner's curse). A comparison of
two controllers each scored on the noise it was tuned on -- the FLC and the
best PD, say -- then compares their luck as much as their merit.

So the **reported cost** of a controller, the one :class:`~twsbr.tuning.FlcTuner`
selects finalists by and that ``twsbr tune`` prints for the tuned FLC and
for the best PD alike, is taken on **held-out** noise (seeds the search
never saw, drawn from the tuning seed)::

    J_search                   the search's cost (5 s, its ensemble and scenarios), every
                               run repeated for ``realisations`` held-out noise realisations
      + C_30s                  the hard constraints only (fall, saturation bound) over 30 s
                               runs of the same ensemble and scenarios (the search's noise)
      + w_band * S_nominal     the settling target: the mean settle term of the nominal
                               plant released at 0.1 rad, 30 s, ``settle_runs`` x
                               ``realisations`` held-out noise realisations

The settle term of a run is the time from ``t_band`` until it enters the
+/-``band`` band for good, as a fraction of the time after ``t_band``
(:func:`settle_spec`). The settling target is a nominal-plant target (the
perturbed robots need only stay up), so it is taken on the nominal plant
over several noise realisations; a settle term on the worst of the
perturbed robots would be the maximum of several noisy, nearly
two-valued quantities (a late excursion happens or not), noisier than any
difference between controllers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twsbr.tuning.cost import CostSpec
from twsbr.tuning.executor import evaluate
from twsbr.tuning.final import firmware_controller
from twsbr.tuning.problem import TuningProblem
from twsbr.tuning.scenarios import Scenario

__all__ = ["SETTLE_TARGET", "Score", "Verifier", "settle_spec", "settle_problem", "constraint_spec", "heldout_seed",
           "ProgramSpace"]

#: The settling target's run: the nominal plant released at 0.1 rad.
SETTLE_TARGET = Scenario("tilt", 0.1)


_NO_TERMS = {"w_itae": 0.0, "w_ise": 0.0, "w_effort": 0.0, "w_chatter": 0.0, "w_x": 0.0, "w_band": 0.0,
             "w_settle": 0.0, "w_nominal": 0.0}


def constraint_spec(cost: CostSpec) -> CostSpec:
    """The hard constraints of ``cost`` alone (fall and saturation penalties; 0 when both hold)."""
    return CostSpec.from_dict({**cost.to_dict(), **_NO_TERMS})


def settle_spec(cost: CostSpec) -> CostSpec:
    """The settle term alone, of weight 1 (with the hard constraints' penalties)."""
    return CostSpec.from_dict({**cost.to_dict(), **_NO_TERMS, "w_settle": 1.0})


def settle_problem(space, common: dict, *, horizon: float, runs: int, seed: int) -> TuningProblem:
    """The settling target's runs: the nominal plant from :data:`SETTLE_TARGET`, ``runs`` noise realisations.

    Its cost is the mean settle term (:func:`settle_spec`) over ``horizon`` seconds, the term the
    reported cost weighs by ``w_band``.

    Parameters
    ----------
    space : SearchSpace
    common : dict
        ``plants`` (the first is the nominal plant), ``scenarios``, ``cost``, ``sensors``, ``seed``,
        ``rate`` of the search's problems.
    horizon : float
        Run length [s].
    runs : int
        Noise realisations (the runs' ``noise_seed`` labels 0 .. runs - 1).
    seed : int
        Base noise seed.
    """
    scen = tuple(Scenario(SETTLE_TARGET.kind, SETTLE_TARGET.value, noise_seed=k) for k in range(int(runs)))
    return TuningProblem(space, model="nonlinear", horizon=horizon,
                         **{**common, "seed": seed, "cost": settle_spec(common["cost"]),
                            "plants": tuple(common["plants"])[:1], "scenarios": scen})


def heldout_seed(seed: int) -> int:
    """Base noise seed of the held-out realisations of tuning seed ``seed`` (never the search's)."""
    return int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x4E1D]).generate_state(1)[0])


@dataclass(frozen=True)
class Score:
    """Held-out scores of ``P`` points, each an array of shape (P,).

    Attributes
    ----------
    cost : ndarray
        The reported cost: ``search + constraint + w_band * settle``.
    search : ndarray
        The search-horizon ensemble cost.
    constraint : ndarray
        The hard constraints' penalties over the verification horizon (0: no
        robot of the ensemble falls or exceeds the saturation bound).
    settle : ndarray
        The nominal plant's mean settle term from the target tilt.
    """

    cost: np.ndarray
    search: np.ndarray
    constraint: np.ndarray
    settle: np.ndarray

    def at(self, i: int) -> dict:
        """Point ``i``'s scores as plain floats."""
        return {k: float(getattr(self, k)[i]) for k in ("cost", "search", "constraint", "settle")}


@dataclass(frozen=True)
class Verifier:
    """Scores points of a search space as the tuner reports them.

    Attributes
    ----------
    common : dict
        ``plants``, ``scenarios``, ``cost``, ``sensors``, ``seed``, ``rate`` of the search's problems.
    horizon : float
        The search horizon [s].
    verify_horizon : float
        The verification horizon [s] (the paper's 30 s).
    settle_runs : int
        Noise realisations of the nominal target run (0: no settle term).
    realisations : int
        Held-out noise realisations the reported cost is averaged over.
    executor : concurrent.futures.Executor-like or None
    """

    common: dict
    horizon: float
    verify_horizon: float
    settle_runs: int
    realisations: int
    executor: object = None

    def _evaluate(self, space, X, *, horizon, seed, **over) -> np.ndarray:
        problem = TuningProblem(space, model="nonlinear", horizon=horizon, **{**self.common, "seed": seed, **over})
        return evaluate(problem, np.atleast_2d(X), executor=self.executor)

    def constraint(self, space, X) -> np.ndarray:
        """The hard constraints' penalties over the verification horizon (the search's noise), shape (P,)."""
        return self._evaluate(space, X, horizon=self.verify_horizon, seed=self.common["seed"],
                              cost=constraint_spec(self.common["cost"]))

    def _terms(self, space, X, *, seed: int, copies: int, constraint) -> Score:
        X = np.atleast_2d(X)
        cost = self.common["cost"]
        # ``copies`` noise realisations of every run in one batch: each run of a problem has its own
        # noise seed (twsbr.tuning.nlsim.noise_seed), so the scenarios are repeated (and labelled).
        scen = tuple(Scenario(sc.kind, sc.value, sc.omega0, noise_seed=r)
                     for r in range(copies) for sc in self.common["scenarios"])
        search = self._evaluate(space, X, horizon=self.horizon, seed=seed, scenarios=scen)
        if constraint is None:
            constraint = self.constraint(space, X)
        if self.settle_runs > 0:
            problem = settle_problem(space, self.common, horizon=self.verify_horizon,
                                     runs=self.settle_runs * copies, seed=seed)
            settle = evaluate(problem, X, executor=self.executor)
        else:
            settle = np.zeros(len(X))
        constraint = np.asarray(constraint, dtype=float)
        return Score(cost=search + constraint + cost.w_band * settle, search=search, constraint=constraint,
                     settle=settle)

    def ranking(self, space, X) -> Score:
        """The reported cost's terms on the search's own noise (one realisation; for a first ranking)."""
        return self._terms(space, X, seed=self.common["seed"], copies=1, constraint=None)

    def score(self, space, X, *, constraint=None) -> Score:
        """The reported cost and its terms.

        The search cost and the settle term are means over the held-out
        realisations (all in one batch); the hard constraints are checked on
        the search's noise (``constraint``: already known values, shape (P,)).
        """
        return self._terms(space, X, seed=heldout_seed(self.common["seed"]), copies=self.realisations,
                           constraint=constraint)


class ProgramSpace:
    """A space whose one coordinate indexes a list of firmware programs.

    The programs are compiled tables, or candidate tables
    (:func:`twsbr.tuning.fixedbank.candidate_program`), built once for every
    evaluation of the space.
    """

    n = 1

    def __init__(self, programs):
        self.programs = list(programs)

    def bank(self, X):
        idx = np.rint(np.atleast_2d(X)[:, 0]).astype(int)
        return firmware_controller([self.programs[i] for i in idx])
