"""The local refinement: CMA-ES on the nonlinear model, on fresh sensor noise every generation.

The global search (:mod:`twsbr.tuning.tuner`) scores every candidate on one
fixed set of sensor-noise realisations (common random numbers). That is
right for a global search -- differences between candidates are the
controllers' -- but a search that runs long on one noise realisation fits
it: on this plant (dead zone, Coulomb friction) the late part of a run,
where the ITAE and the band terms are paid, comes and goes with the noise.
In the FLC's 19 dimensions that fit is large: the earlier FLC stage (DE on
the search's noise) ended, on the validation dataset's model, at finalists
that cost more on held-out noise than the PD it started from.

So the refinement draws **new noise realisations for every generation**
(every candidate of a generation sees the same ones, so the ranking within
a generation stays paired) and returns the **mean of the search
distribution**: averaged over the generations, the ranking follows the
expected cost, not one realisation's. The best point seen is the luckiest
draw, not the best controller; it is returned too, with the last
generation, as candidates for the tuner's held-out verification
(:mod:`twsbr.tuning.verify`). The step size and the fresh-noise choice are
measured in ``docs/tuning.md`` ("Refinement on fresh noise";
``benchmarks/experiments/refine_fresh_noise.py``).

The same refinement refines the PD in the PD space and the FLC in the FLC
space. :meth:`twsbr.tuning.FlcTuner.fit_pd` (the PD baseline at equal
budget) spends all its generations on the PD. :meth:`twsbr.tuning.FlcTuner.fit`
spends the first part on the PD -- the same generations on the same noise,
so it stops where ``fit_pd``'s refinement is at that generation -- and the
rest on the FLC, on the noise that follows (``first_generation``). The FLC
part starts from the FLC that acts as the best PD (:meth:`FlcSpace.from_pd
<twsbr.tuning.space.FlcSpace.from_pd>`: the PD up to the output
saturation), so what the FLC gains over the PD is the fuzzy surface's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twsbr.tuning.executor import evaluate
from twsbr.tuning.optimizers import CMAES, unique_rows
from twsbr.tuning.problem import TuningProblem

__all__ = ["FLC_REFINE_SIGMA", "REFINE_SIGMA", "Refinement", "generation_seed", "refine"]

#: Initial CMA-ES step size of the refinement (unit-box units: a local search).
REFINE_SIGMA = 0.02

#: The FLC refinement's initial step: about the PD refinement's step length in the FLC's 19
#: dimensions (0.02 sqrt(5 / 19) = 0.0103). With 0.02 the PD's gains sat at cliffs (added_mass:
#: +0.02 on ``Gp`` cost +25 %), a generation's median candidate cost up to 30 % more than the start,
#: and the result was the PD's exact FLC on 4 of 16 dataset/seed pairs of seeds 1-4 (1 of 16 with
#: 0.01; on seeds 5-8, 4 of 16 either way); docs/tuning.md, "The refinement's split and step".
FLC_REFINE_SIGMA = 0.01


def generation_seed(seed: int, generation: int) -> int:
    """Noise seed of refinement generation ``generation`` of tuning seed ``seed``.

    Distinct from the global search's noise (``seed``) and from the held-out
    noise (:func:`twsbr.tuning.verify.heldout_seed`).
    """
    state = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x5EF1, int(generation)]).generate_state(1)[0]
    return int(state)


class _FreshNoise:
    """The batched objective of the refinement: call ``k`` is scored on generation ``k``'s noise."""

    def __init__(self, space, common: dict, horizon: float, executor, first: int = 0):
        self.space = space
        self.common = common
        self.horizon = horizon
        self.executor = executor
        self.calls = int(first)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        seed = generation_seed(self.common["seed"], self.calls)
        self.calls += 1
        problem = TuningProblem(self.space, model="nonlinear", horizon=self.horizon,
                                **{**self.common, "seed": seed})
        return evaluate(problem, X, executor=self.executor)


@dataclass(frozen=True)
class Refinement:
    """What :func:`refine` found.

    Attributes
    ----------
    mean : ndarray, shape (n,)
        The search distribution's final mean (the refinement's result).
    best : ndarray, shape (n,)
        The lowest-cost point seen (on its own generation's noise).
    population : ndarray, shape (P, n)
        The last generation, best first (on that generation's noise).
    evaluations : int
    history : tuple of Generation
    """

    mean: np.ndarray
    best: np.ndarray
    population: np.ndarray
    evaluations: int
    history: tuple

    def candidates(self, k: int) -> list:
        """The mean, the best point seen and the last generation's best, ``k`` distinct points."""
        return [np.asarray(x, dtype=float) for x in unique_rows([self.mean, self.best, *self.population])[:k]]


def refine(space, starts, *, common: dict, generations: int, popsize: int, horizon: float, executor=None,
           callback=None, phase: str = "refine", sigma: float = REFINE_SIGMA,
           first_generation: int = 0) -> Refinement:
    """CMA-ES from the best of ``starts``, every generation on fresh noise.

    Parameters
    ----------
    space : SearchSpace
        The space (the FLC space with the firmware's fixed-point arithmetic, or the PD space).
    starts : sequence of ndarray, shape (n,)
        Start points; the first batch scores them and the search centres on the best.
    common : dict
        ``plants``, ``scenarios``, ``cost``, ``sensors``, ``seed``, ``rate`` of the problems.
    generations, popsize : int
        CMA-ES generations (after the first) and lambda.
    horizon : float
        Simulated seconds per run.
    executor : concurrent.futures.Executor-like, optional
    callback : callable, optional
        Called with each :class:`~twsbr.tuning.optimizers.Generation`.
    phase : str
        History label.
    sigma : float
        Initial step size.
    first_generation : int
        Noise index of the first batch (:func:`generation_seed`): a refinement that continues
        another one draws the noise that one would have drawn next.

    Returns
    -------
    Refinement
    """
    objective = _FreshNoise(space, common, horizon, executor, first_generation)
    res = CMAES(generations=generations, popsize=popsize, init_sigma=sigma).minimize(
        objective, space.n, x0=np.vstack(starts), seed=int(common["seed"]) + 13, callback=callback, phase=phase)
    mean = res.mean if res.mean is not None else res.x
    return Refinement(mean=np.clip(np.asarray(mean, dtype=float), 0.0, 1.0), best=np.asarray(res.x, dtype=float),
                      population=np.asarray(res.population, dtype=float), evaluations=res.evaluations,
                      history=tuple(res.history))
