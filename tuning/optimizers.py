"""Batched derivative-free optimizers: differential evolution, CMA-ES, and a local polish.

Every optimizer here minimises a *batched* objective ``f(X) -> costs`` with
``X`` of shape ``(P, n)`` (one row per candidate, in the unit box
``[0, 1]^n``) and ``costs`` of shape ``(P,)``: the tuner evaluates a whole
generation as one lockstep simulation. Each optimizer runs a fixed number
of generations, so that a seed fixes the result (a wall-clock budget is
turned into a number of generations before the search starts, see
:mod:`twsbr.tuning.tuner`).

- :class:`DifferentialEvolution`: scipy's ``differential_evolution`` with
  ``vectorized=True`` (deferred updating), ``polish=False``.
- :class:`CMAES`: a (mu/mu_w, lambda) CMA-ES (Hansen's tutorial, 2016) on the
  unit box with mirrored boundary repair.
- :func:`compass_polish`: a batched compass (pattern) search around the best
  point: each iteration evaluates ``x +/- h e_i`` for all coordinates in one
  batch, moves to the best improvement, and halves ``h`` otherwise.

Which one the tuner uses by default, and why, is measured in
``benchmarks/bench_tune.py --compare-optimizers`` and written down in
``docs/tuning.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.optimize import differential_evolution

from twsbr.errors import ParameterError

__all__ = [
    "StopSearch",
    "Generation",
    "OptimizeResult",
    "Optimizer",
    "DifferentialEvolution",
    "CMAES",
    "compass_polish",
    "make_optimizer",
    "unique_rows",
    "OPTIMIZERS",
]

Objective = Callable[[np.ndarray], np.ndarray]


class StopSearch(Exception):
    """Raised by a generation callback to end a search early (it returns the best so far)."""


@dataclass(frozen=True)
class Generation:
    """One generation of a search (for the progress bar and the convergence plot).

    Attributes
    ----------
    index : int
        Generation number (0 = the initial population).
    evaluations : int
        Candidates evaluated so far.
    best : float
        Best cost so far.
    median : float
        Median cost of this generation's candidates.
    phase : str
        ``"linear"``, ``"nonlinear"`` or ``"polish"``.
    """

    index: int
    evaluations: int
    best: float
    median: float
    phase: str = ""

    def to_dict(self) -> dict:
        return {"index": self.index, "evaluations": self.evaluations, "best": self.best,
                "median": self.median, "phase": self.phase}

    @classmethod
    def from_dict(cls, d: dict) -> "Generation":
        return cls(int(d["index"]), int(d["evaluations"]), float(d["best"]), float(d["median"]), str(d["phase"]))


@dataclass(frozen=True)
class OptimizeResult:
    """Result of a search in the unit box.

    Attributes
    ----------
    x : ndarray, shape (n,)
        Best point.
    cost : float
        Its cost.
    evaluations : int
        Objective evaluations (candidates) spent.
    history : tuple of Generation
    population : ndarray, shape (P, n)
        The final population, best first (for a follow-up search).
    population_costs : ndarray, shape (P,)
    mean : ndarray, shape (n,) or None
        CMA-ES: the search distribution's final mean (under a noisy
        objective, the estimate of the optimum; ``x`` is the luckiest draw).
    """

    x: np.ndarray
    cost: float
    evaluations: int
    history: tuple = ()
    population: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    population_costs: np.ndarray = field(default_factory=lambda: np.zeros(0))
    mean: np.ndarray | None = None


class _Tracker:
    """Wraps the objective: counts evaluations, keeps the best, records generations."""

    def __init__(self, fobj: Objective, phase: str, callback):
        self.fobj = fobj
        self.phase = phase
        self.callback = callback
        self.evaluations = 0
        self.best_x = None
        self.best = math.inf
        self.history: list[Generation] = []
        self.last = None

    def __call__(self, X: np.ndarray) -> np.ndarray:
        X = np.clip(np.asarray(X, dtype=float), 0.0, 1.0)
        f = np.asarray(self.fobj(X), dtype=float).reshape(len(X))
        f = np.where(np.isfinite(f), f, 1e12)
        self.last = f
        self.evaluations += len(X)
        i = int(np.argmin(f))
        if f[i] < self.best:
            self.best, self.best_x = float(f[i]), X[i].copy()
        gen = Generation(len(self.history), self.evaluations, self.best, float(np.median(f)), self.phase)
        self.history.append(gen)
        if self.callback is not None:
            self.callback(gen)
        return f


class Optimizer:
    """Base class of the batched global optimizers.

    Parameters
    ----------
    generations : int
        Generations after the initial population.
    popsize : int
        Candidates per generation.
    init_sigma : float, optional
        Initial spread around the first start point (unit-box units): the
        initial population (DE) or step size (CMA-ES). Default: the whole
        box (DE: Latin hypercube) or 0.25 (CMA-ES).
    """

    name = "base"

    def __init__(self, *, generations: int = 30, popsize: int = 24, init_sigma: float | None = None):
        if generations < 0 or popsize < 4:
            raise ParameterError("an optimizer needs generations >= 0 and a population of at least 4")
        if init_sigma is not None and not 0 < init_sigma <= 1:
            raise ParameterError("init_sigma must be in (0, 1]")
        self.generations = int(generations)
        self.popsize = int(popsize)
        self.init_sigma = init_sigma

    def minimize(self, fobj: Objective, n: int, *, x0: np.ndarray | None = None, seed: int = 1,
                 callback=None, phase: str = "", init: np.ndarray | None = None) -> OptimizeResult:
        """Minimise ``fobj`` over ``[0, 1]^n``.

        Parameters
        ----------
        fobj : callable
            ``(P, n) -> (P,)`` batched objective.
        n : int
            Dimension.
        x0 : ndarray, shape (n,) or (k, n), optional
            Start point(s), put into the initial population.
        seed : int
        callback : callable, optional
            Called with each :class:`Generation`.
        phase : str
            Label for the history.
        init : ndarray, shape (k, n), optional
            A population to continue from (e.g. the previous stage's, best
            first); completed with points around its best row.
        """
        raise NotImplementedError


class DifferentialEvolution(Optimizer):
    """scipy's differential evolution, vectorized, deferred updating, no polish.

    Parameters
    ----------
    generations, popsize : int
        ``maxiter`` and the population size (scipy's ``popsize`` is per
        dimension; this is the total, rounded up to a multiple of ``n``).
    mutation, recombination : float or tuple
        scipy's options.
    strategy : str
    """

    name = "de"

    def __init__(self, *, generations: int = 30, popsize: int = 24, mutation=(0.5, 1.0),
                 recombination: float = 0.7, strategy: str = "best1bin", init_sigma: float | None = None):
        super().__init__(generations=generations, popsize=popsize, init_sigma=init_sigma)
        self.mutation = mutation
        self.recombination = recombination
        self.strategy = strategy

    def minimize(self, fobj, n, *, x0=None, seed=1, callback=None, phase="", init=None):
        track = _Tracker(fobj, phase, callback)
        rng = np.random.default_rng([int(seed), 0xDE])
        pop = max(5, self.popsize)
        init = _initial_population(rng, pop, n, x0, self.init_sigma, init)

        def vec(xt):  # scipy passes (n, S)
            return track(np.asarray(xt).T)

        try:
            res = differential_evolution(
                vec, [(0.0, 1.0)] * n, strategy=self.strategy, maxiter=self.generations, init=init,
                mutation=self.mutation, recombination=self.recombination, seed=rng, polish=False,
                tol=0.0, atol=0.0, vectorized=True, updating="deferred",
            )
        except StopSearch:
            return OptimizeResult(x=track.best_x, cost=track.best, evaluations=track.evaluations,
                                  history=tuple(track.history), population=track.best_x[None],
                                  population_costs=np.array([track.best]))
        x = np.clip(np.asarray(res.x, dtype=float), 0.0, 1.0)
        cost = float(res.fun)
        if track.best < cost:
            x, cost = track.best_x, track.best
        popn = np.asarray(getattr(res, "population", np.atleast_2d(x)), dtype=float)
        pc = np.asarray(getattr(res, "population_energies", np.full(len(popn), cost)), dtype=float)
        order = np.argsort(pc, kind="stable")
        return OptimizeResult(x=x, cost=cost, evaluations=track.evaluations, history=tuple(track.history),
                              population=popn[order], population_costs=pc[order])


def _initial_population(rng, pop, n, x0, sigma=None, given=None):
    """Initial population: the given rows, then the start points, then a Latin hypercube
    (or, with ``sigma``, a Gaussian cloud around the first row)."""
    rows = []
    if given is not None:
        rows += list(np.clip(np.atleast_2d(np.asarray(given, dtype=float)), 0.0, 1.0))
    if x0 is not None:
        rows += list(np.clip(np.atleast_2d(np.asarray(x0, dtype=float)), 0.0, 1.0))
    rows = rows[:pop]
    if sigma is not None and rows:
        fill = _mirror(rows[0] + sigma * rng.standard_normal((pop, n)))
    else:
        cut = (np.arange(pop)[:, None] + rng.random((pop, n))) / pop
        fill = np.empty((pop, n))
        for j in range(n):
            fill[:, j] = cut[rng.permutation(pop), j]
    init = fill
    if rows:
        init[:len(rows)] = np.array(rows)
    return init


class CMAES(Optimizer):
    """CMA-ES on the unit box with mirrored boundary handling.

    Parameters
    ----------
    generations, popsize : int
        Generations and lambda.
    init_sigma : float, optional
        Initial step size (unit-box units, default 0.25).
    """

    name = "cmaes"

    def __init__(self, *, generations: int = 30, popsize: int = 24, init_sigma: float | None = None):
        super().__init__(generations=generations, popsize=popsize, init_sigma=init_sigma)
        self.sigma0 = 0.25 if init_sigma is None else float(init_sigma)

    def minimize(self, fobj, n, *, x0=None, seed=1, callback=None, phase="", init=None):
        track = _Tracker(fobj, phase, callback)
        rng = np.random.default_rng([int(seed), 0xC3A])
        lam = max(4, self.popsize)
        mu = lam // 2
        w = np.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
        w /= w.sum()
        mueff = 1.0 / np.sum(w**2)
        cc = (4 + mueff / n) / (n + 4 + 2 * mueff / n)
        cs = (mueff + 2) / (n + mueff + 5)
        c1 = 2 / ((n + 1.3) ** 2 + mueff)
        cmu = min(1 - c1, 2 * (mueff - 2 + 1 / mueff) / ((n + 2) ** 2 + mueff))
        damps = 1 + 2 * max(0.0, math.sqrt((mueff - 1) / (n + 1)) - 1) + cs
        chin = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))
        if init is not None:
            x0 = np.vstack([np.atleast_2d(init)[:1]] + ([np.atleast_2d(x0)] if x0 is not None else []))
        if x0 is not None:
            starts = np.clip(np.atleast_2d(np.asarray(x0, dtype=float)), 0.0, 1.0)
            # Evaluate the start points first and centre on the best of them.
            try:
                f0 = track(starts)
            except StopSearch:
                return OptimizeResult(x=track.best_x, cost=track.best, evaluations=track.evaluations,
                                      history=tuple(track.history), population=starts,
                                      population_costs=np.full(len(starts), track.best), mean=track.best_x)
            mean = starts[int(np.argmin(f0))].copy()
        else:
            mean = np.full(n, 0.5)
        sigma = self.sigma0
        C = np.eye(n)
        pc = np.zeros(n)
        ps = np.zeros(n)
        B = np.eye(n)
        D = np.ones(n)
        last_pop, last_f = np.atleast_2d(mean), np.array([math.inf])
        for g in range(self.generations + 1):
            z = rng.standard_normal((lam, n))
            y = (z * D) @ B.T
            X = _mirror(mean + sigma * y)
            y = (X - mean) / sigma  # the repaired steps
            try:
                f = track(X)
            except StopSearch:
                break
            order = np.argsort(f, kind="stable")
            last_pop, last_f = X[order], f[order]
            yw = w @ y[order[:mu]]
            mean = mean + sigma * yw
            # Step-size and covariance adaptation.
            invsqrt = B @ np.diag(1.0 / D) @ B.T
            ps = (1 - cs) * ps + math.sqrt(cs * (2 - cs) * mueff) * (invsqrt @ yw)
            hsig = np.linalg.norm(ps) / math.sqrt(1 - (1 - cs) ** (2 * (g + 1))) / chin < 1.4 + 2 / (n + 1)
            pc = (1 - cc) * pc + hsig * math.sqrt(cc * (2 - cc) * mueff) * yw
            ysel = y[order[:mu]]
            C = ((1 - c1 - cmu) * C + c1 * (np.outer(pc, pc) + (1 - hsig) * cc * (2 - cc) * C)
                 + cmu * (ysel.T * w) @ ysel)
            sigma *= math.exp((cs / damps) * (np.linalg.norm(ps) / chin - 1))
            sigma = min(sigma, 1.0)
            C = 0.5 * (C + C.T)
            evals, B = np.linalg.eigh(C)
            D = np.sqrt(np.maximum(evals, 1e-20))
        return OptimizeResult(x=track.best_x, cost=track.best, evaluations=track.evaluations,
                              history=tuple(track.history), population=last_pop, population_costs=last_f,
                              mean=np.clip(mean, 0.0, 1.0))


def _mirror(X: np.ndarray) -> np.ndarray:
    """Reflect points into the unit box (period 2)."""
    Y = np.mod(X, 2.0)
    return np.where(Y > 1.0, 2.0 - Y, Y)


def compass_polish(fobj: Objective, x: np.ndarray, cost: float | None = None, *, iterations: int = 10,
                   step: float = 0.05, min_step: float = 1e-3, callback=None, phase: str = "polish",
                   extra: np.ndarray | None = None) -> OptimizeResult:
    """Batched compass search from ``x`` in the unit box.

    Each iteration evaluates the ``2 n`` points ``x +/- h e_i`` (plus, on the
    first iteration, the rows of ``extra``) as one batch, moves to the best
    one if it improves, and halves ``h`` otherwise. Deterministic.

    Parameters
    ----------
    fobj : callable
        ``(P, n) -> (P,)``.
    x : ndarray, shape (n,)
    cost : float, optional
        Cost of ``x`` if known (otherwise evaluated with the first batch).
    iterations : int
        Batches.
    step, min_step : float
        Initial and smallest step (unit-box units).
    extra : ndarray, shape (k, n), optional
        Further candidates for the first batch (e.g. runners-up of the global search).
    """
    track = _Tracker(fobj, phase, callback)
    x = np.clip(np.asarray(x, dtype=float), 0.0, 1.0)
    n = x.size
    h = float(step)
    best = math.inf if cost is None else float(cost)
    first = True
    for _ in range(int(iterations)):
        if h < min_step:
            break
        E = np.eye(n) * h
        cands = np.clip(np.vstack([x + E, x - E]), 0.0, 1.0)
        if first:
            rows = [cands]
            if cost is None:
                rows.insert(0, x[None])
            if extra is not None and len(extra):
                rows.append(np.clip(np.atleast_2d(extra), 0.0, 1.0))
            cands = np.vstack(rows)
        try:
            f = track(cands)
        except StopSearch:
            i = int(np.argmin(np.where(np.isfinite(track.last), track.last, np.inf))) if track.last is not None else -1
            if i >= 0 and track.last[i] < best:
                best, x = float(track.last[i]), cands[i].copy()
            break
        if first and cost is None:
            best = float(f[0])
        first = False
        i = int(np.argmin(f))
        if f[i] < best:
            best, x = float(f[i]), cands[i].copy()
        else:
            h *= 0.5
    return OptimizeResult(x=x, cost=best, evaluations=track.evaluations, history=tuple(track.history),
                          population=x[None], population_costs=np.array([best]))


#: Optimizers by name.
OPTIMIZERS = {"de": DifferentialEvolution, "cmaes": CMAES}


def unique_rows(rows) -> list:
    """The distinct points of ``rows`` (arrays of shape (n,)), in their first order."""
    out: list = []
    for r in rows:
        if not any(np.array_equal(r, o) for o in out):
            out.append(r)
    return out


def make_optimizer(name: str, **options) -> Optimizer:
    """An optimizer by name (``"de"`` or ``"cmaes"``)."""
    try:
        cls = OPTIMIZERS[name]
    except KeyError:
        raise ParameterError(f"unknown optimizer {name!r} (choose from {', '.join(OPTIMIZERS)})") from None
    return cls(**options)
