"""The tuner: a global search over the PD gains, a refinement of the FLC on fresh noise, verification.

:class:`FlcTuner` is the estimator behind ``twsbr tune``: ``__init__`` only
stores the options, :meth:`FlcTuner.fit` takes the identified model and
returns a frozen :class:`TuneResult`.

The search, for a budget of ``T`` seconds (see :class:`SearchPlan`):

1. **global search: the best PD** (``PdSpace``: Kp, Kd and the wheel-speed
   path): differential evolution on the linear model, then on the nonlinear
   model from the linear search's final population, then a compass polish
   on the nonlinear model; its result is chosen on held-out noise;
2. **refinement** (:mod:`twsbr.tuning.refine`: CMA-ES on the nonlinear
   model, on fresh sensor noise every generation), in two parts
   (:func:`~twsbr.tuning.plan.split_refinement`):

   a. **the PD** (``PdSpace``) from the global search's PD, for
      ``pd_refine_share`` of the generations (a tenth by default), then the
      lowest reported cost among its start and its candidates on held-out
      noise: the **best PD**, which :meth:`fit_pd`'s longer refinement of the
      same PD reproduces for those generations;
   b. **the FLC** (``FlcSpace``: gains, membership functions, optionally
      rule consequents) in the firmware's fixed-point arithmetic, for the
      rest, with a smaller initial step (``flc_refine_sigma``), from the
      best of the FLC that acts like the best PD near
      upright (:meth:`FlcSpace.from_pd`), the same with the identified dead
      zone compensated by a steep surface near zero
      (:meth:`FlcSpace.from_pd_deadzone`), and the start controller. In
      the FLC's 19 dimensions CMA-ES moves the PD's gains several times
      slower than in the PD's 5, so the gains are refined where that is
      cheap and the fuzzy surface from there (docs/tuning.md);
3. **verification** (:mod:`twsbr.tuning.verify`): the finalists -- the
   refinement's candidates, the dead-zone seeds and the best PD as an exact
   Sugeno FLC (:func:`twsbr.tuning.pdequiv.pd_equivalent`) -- are ranked in
   the firmware's fixed-point arithmetic on the search's noise (5 s search
   cost, the hard constraints over 30 s runs, and ``w_band`` x the nominal
   plant's settle term from the 0.1 rad target tilt); the best few are scored
   with the **reported cost**, the same on held-out noise realisations,
   then compiled as ``twsbr lut`` compiles them and scored again; the
   lowest reported cost of a compiled finalist that keeps every robot up is
   the result. The best PD's reported cost is scored the same way.

:meth:`FlcTuner.fit_pd` (the PD baseline at equal budget) is the same search
with the whole refinement in the PD space. :meth:`FlcTuner.rescore` takes
the reported cost of tuned controllers again on noise that picked none of
them: each reported cost flatters its own result, and the baseline's more
(it is picked among more candidates).

The linear phase runs the floating-point controller on exact tables; the
refinement runs the firmware's fixed-point arithmetic
(:class:`twsbr.tuning.fixedbank.FixedFLCBank`) on per-candidate tables
sampled on the MF-vertex grid (compiling the minimax table of every
candidate would take seconds per candidate).

Each generation is one lockstep batch (candidates x plants x scenarios)
evaluated through :func:`twsbr.tuning.executor.evaluate`.

**Determinism.** The wall-clock budget is turned into numbers of
generations *before* the search, from a fixed cost model of this code
(:data:`COST_MODEL`, seconds per simulated tick measured on the reference
2-core machine) -- not from a measurement of the machine at hand. So the
same seed, options and budget give the same generations, the same
candidates and byte-identical controller files on any machine and with any
number of workers. A safety deadline (1.5 x budget + 15 s) ends a search
early on a machine much slower than the reference; the result then says
``truncated: true`` and is not reproducible.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from twsbr.errors import ParameterError
from twsbr.fuzzy.description import ControllerDescription, load_controller
from twsbr.fuzzy.presets import PRESETS, preset
from twsbr.plant.params import RobotParams
from twsbr.fuzzy.fixed_point import FixedPointProgram
from twsbr.tuning.cost import FALL_PENALTY, CostSpec
from twsbr.tuning.ensemble import Ensemble, RobustSpec, build_ensemble, parse_robust
from twsbr.tuning.executor import evaluate, process_pool
from twsbr.tuning.final import compile_program
from twsbr.tuning.fixedbank import candidate_program
from twsbr.tuning.modelfile import TuningModel, load_model
from twsbr.tuning.pdequiv import pd_equivalent
from twsbr.tuning.plan import COMPILE_SECONDS, COST_MODEL, SearchPlan, _generations, parse_budget, split_refinement
from twsbr.tuning.optimizers import Generation, StopSearch, compass_polish, make_optimizer, unique_rows
from twsbr.tuning.problem import MODELS, TuningProblem
from twsbr.tuning.refine import FLC_REFINE_SIGMA, refine
from twsbr.tuning.results import StageResult, TuneResult
from twsbr.tuning.scenarios import parse_scenarios
from twsbr.tuning.space import TUNE_GROUPS, FlcSpace, PdSpace
from twsbr.tuning.verify import ProgramSpace, Verifier

__all__ = ["COMPILE_SECONDS", "COST_MODEL", "SearchPlan", "FlcTuner", "parse_budget", "resolve_start"]


def resolve_start(start) -> ControllerDescription:
    """A start controller: a preset name, a controller file, or a description."""
    if isinstance(start, ControllerDescription):
        return start
    if start in PRESETS:
        return preset(start)
    path = Path(str(start))
    if not path.exists():
        raise ParameterError(f"--start {start!r}: not a preset ({', '.join(PRESETS)}) nor an existing file")
    return load_controller(path)


@dataclass(frozen=True)
class _Setup:
    """What :meth:`FlcTuner.fit` and :meth:`FlcTuner.fit_pd` derive from the options and the model."""

    model: TuningModel
    tune: tuple
    against: tuple
    robust: RobustSpec
    scen: tuple
    cost: CostSpec
    start: ControllerDescription
    seed: int
    ens: Ensemble
    flc_space: FlcSpace
    pd_space: PdSpace
    rate: float
    lin_horizon: float
    plan: SearchPlan
    budget_s: float
    common: dict


def _as_model(model) -> TuningModel:
    if isinstance(model, TuningModel):
        return model
    if isinstance(model, RobotParams):
        return TuningModel.from_params(model)
    if isinstance(model, (str, Path)):
        return load_model(model)
    raise ParameterError(f"fit() needs a TuningModel, RobotParams or a model file, got {type(model).__name__}")


class FlcTuner:
    """Auto-tuner of the PID-like fuzzy controller.

    Parameters
    ----------
    start : str or ControllerDescription
        ``"sugeno7x7"`` (default, as ``twsbr tune``), ``"pd7x7"``, ``"paper"``, a controller file, or a description.
    tune : sequence of str
        Groups of :data:`~twsbr.tuning.space.TUNE_GROUPS` to tune.
    against : sequence of str
        Models of the global search: ``("linear", "nonlinear")`` (default),
        or only one of them. The result is always verified on the nonlinear model.
    robust : str or RobustSpec
        Ensemble (see :func:`twsbr.tuning.ensemble.parse_robust`).
    scenarios : str or sequence of Scenario
        Search scenarios (see :func:`twsbr.tuning.scenarios.parse_scenarios`).
    budget : str or float
        Wall-time budget of the search (``"60s"``), or None with ``plan``.
    plan : SearchPlan, optional
        Explicit generations (overrides ``budget``).
    seed : int
        Seed of the search, the confidence-region samples and the sensor noise.
    workers : int, optional
        Evaluate generations on a process pool of this size.
    executor : concurrent.futures.Executor-like, optional
        Evaluate on this executor instead (e.g. a Dask client's ``get_executor()``).
    optimizer : {"de", "cmaes"}
        Optimizer of the global search (see docs/tuning.md for the measured
        choice); the refinement is CMA-ES (:mod:`twsbr.tuning.refine`).
    cost : CostSpec, optional
        Cost weights and constraints (its quantile is taken from ``robust``).
    horizon : float
        Simulated seconds per run of the nonlinear search (the linear search uses 60 % of it).
    verify_horizon : float
        Simulated seconds of the finalists' re-runs (the paper's 30 s).
    settle_runs : int
        Noise realisations of the nominal plant's 30 s run from the 0.1 rad
        target tilt in the verification (the settling target's term; 0: none),
        each repeated for the ``verify_noise`` held-out realisations. A late
        excursion is a rare event per run: 32 x 3 runs see what 8 x 3 missed
        (docs/tuning.md).
    verify_noise : int
        Held-out sensor-noise realisations the reported cost (of the tuned FLC
        and of the best PD alike) is averaged over (see :mod:`twsbr.tuning.verify`;
        with 3 its standard error was the size of the FLC-PD differences, docs/tuning.md).
    heldout_finalists : int
        FLC finalists scored on the held-out noise before the table compile.
    heldout_global : int
        The global search's PD candidates chosen from on the held-out noise:
        its polished point and the best of its last population (default: all
        of it). Its 5 s horizon does not see a late exit from the settling
        band, and the population's best few are often alike in that: with 4
        candidates the pick kept a PD that left the band late in the 30 s
        runs (prbs, seed 4: 0.85), with 24 it found one that does not (0.21;
        docs/tuning.md, "Larger budgets").
    heldout_pd : int
        The PD refinement's candidates chosen from on the held-out noise (its
        start and its candidates).
    pd_refine_share : float
        Share of the refinement's generations that :meth:`fit` spends in the
        PD space before the FLC space (0: all in the FLC space; at most 0.9).
        Measured over seeds 1-4 with the FLC step 0.02 (docs/tuning.md, "The
        refinement's split and step"): 0.5 held the cost target on 9 of 16
        dataset/seed pairs, 0.25 on 12, 0.1 on 13, 0 on 11; 0.1 with the
        step 0.01 on 14.
    flc_refine_sigma : float
        Initial CMA-ES step of the FLC refinement (unit-box units; the PD's
        is :data:`~twsbr.tuning.refine.REFINE_SIGMA`), in (0, 0.25].
    compiler : callable, optional
        ``compiler(description) -> (FixedPointProgram, report dict)``: how the
        final table is built. Default :func:`twsbr.tuning.final.compile_program`
        (the ``twsbr lut`` compiler with its default options).
    progress : callable, optional
        Called with ``(stage, phase, generation, total, best, elapsed, remaining)``.
    """

    def __init__(self, *, start="sugeno7x7", tune=("gains", "mfs"), against=MODELS, robust=None, scenarios=None,
                 budget="60s", plan: SearchPlan | None = None, seed: int = 1, workers: int | None = None,
                 executor=None, optimizer: str = "de", cost: CostSpec | None = None, horizon: float = 5.0,
                 verify_horizon: float = 30.0, settle_runs: int = 32, verify_noise: int = 6,
                 heldout_finalists: int = 3, heldout_pd: int = 4, heldout_global: int = 24,
                 pd_refine_share: float = 0.1, flc_refine_sigma: float = FLC_REFINE_SIGMA, compiler=None,
                 progress=None):
        self.start = start
        self.tune = tune
        self.against = against
        self.robust = robust
        self.scenarios = scenarios
        self.budget = budget
        self.plan = plan
        self.seed = seed
        self.workers = workers
        self.executor = executor
        self.optimizer = optimizer
        self.cost = cost
        self.horizon = horizon
        self.compiler = compiler
        self.verify_horizon = verify_horizon
        self.settle_runs = settle_runs
        self.verify_noise = verify_noise
        self.heldout_finalists = heldout_finalists
        self.heldout_pd = heldout_pd
        self.heldout_global = heldout_global
        self.pd_refine_share = pd_refine_share
        self.flc_refine_sigma = flc_refine_sigma
        self.progress = progress

    # -- option handling --------------------------------------------------------
    def _options(self):
        tune = tuple(self.tune.split(",")) if isinstance(self.tune, str) else tuple(self.tune)
        tune = tuple(t.strip() for t in tune if t.strip())
        bad = set(tune) - set(TUNE_GROUPS)
        if bad:
            raise ParameterError(f"--tune: unknown group(s) {', '.join(sorted(bad))} (gains, mfs, rules)")
        against = tuple(self.against.split(",")) if isinstance(self.against, str) else tuple(self.against)
        against = tuple(a.strip() for a in against if a.strip())
        if not against or set(against) - set(MODELS):
            raise ParameterError(f"--against must list linear and/or nonlinear, got {','.join(against)}")
        robust = self.robust if isinstance(self.robust, RobustSpec) else parse_robust(self.robust)
        scen = (tuple(self.scenarios) if self.scenarios is not None and not isinstance(self.scenarios, str)
                else parse_scenarios(self.scenarios))
        if not (isinstance(self.seed, (int, np.integer)) and not isinstance(self.seed, bool)):
            raise ParameterError(f"--seed must be an integer, got {self.seed!r}")
        if not (math.isfinite(self.horizon) and 0.5 <= self.horizon <= 60):
            raise ParameterError(f"search horizon must be in [0.5, 60] s, got {self.horizon}")
        if not (math.isfinite(self.verify_horizon) and 1.0 <= self.verify_horizon <= 120):
            raise ParameterError(f"verification horizon must be in [1, 120] s, got {self.verify_horizon}")
        for name, lo, hi in (("settle_runs", 0, 64), ("verify_noise", 1, 64), ("heldout_finalists", 1, 64),
                             ("heldout_pd", 1, 64), ("heldout_global", 1, 64)):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and lo <= v <= hi):
                raise ParameterError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
        share = self.pd_refine_share
        if isinstance(share, bool) or not isinstance(share, (int, float, np.number)) or not 0 <= share <= 0.9:
            raise ParameterError(f"pd_refine_share must be a number in [0, 0.9], got {share!r}")
        step = self.flc_refine_sigma
        if isinstance(step, bool) or not isinstance(step, (int, float, np.number)) or not 0 < step <= 0.25:
            raise ParameterError(f"flc_refine_sigma must be a number in (0, 0.25], got {step!r}")
        cost = self.cost or CostSpec()
        cost = CostSpec.from_dict({**cost.to_dict(), "quantile": robust.quantile})
        return tune, against, robust, scen, cost

    # -- the search ---------------------------------------------------------------
    def fit_pd(self, model) -> StageResult:
        """Only the best PD, with the whole search budget (the PD baseline at equal budget).

        The same search as :meth:`fit`, with the same cost, ensemble,
        scenarios, generations and noise, with the refinement in the PD space
        instead of the FLC space: the global search (the PD stage of
        :meth:`fit`, its result chosen on held-out noise), then the
        refinement (:mod:`twsbr.tuning.refine`) from it, then the lowest
        reported cost among the refinement's start and its candidates.
        """
        st = self._setup(model)
        executor, own_pool = self._executor()
        try:
            # The global search of fit(), then the same refinement in the PD space.
            verifier = self._verifier(st.common, executor)
            stage, held = self._global_pd(st, verifier, executor,
                                          lambda p: (lambda X: evaluate(p, X, executor=executor)), lambda *a: None)
            stage, held = self._refined_pd(st, stage, held, verifier, executor, st.plan.refine)
            fixed = self._pd_fixed_cost(stage.parameters, verifier)
        finally:
            if own_pool is not None:
                own_pool.shutdown()
        return StageResult(stage.name, stage.x, held["cost"], stage.parameters,
                           stage.evaluations, stage.history, search_cost=held["search"],
                           verify_band=held["settle"], verify_constraint=held["constraint"], arithmetic="float",
                           fixed_cost=fixed, tuning_cost=stage.cost)

    def rescore(self, model, controllers, *, noise_seed: int, sets: int = 1) -> np.ndarray:
        """The reported cost of tuned controllers again, on noise that chose none of them.

        The reported cost of :meth:`fit` and :meth:`fit_pd` is taken on the
        held-out noise that also picked each result among its candidates, so it
        flatters the result picked among more of them (:mod:`twsbr.tuning.verify`).
        This takes the same cost (this tuner's ensemble, scenarios and
        options) on the noise of tuning seeds ``noise_seed .. noise_seed +
        sets - 1``, one independent set each, paired: every controller sees
        the same noise.

        Parameters
        ----------
        model : TuningModel, RobotParams or path to a ``twsbr.model`` file
            The model the controllers were tuned for.
        controllers : sequence
            :class:`TuneResult` (its compiled table, fixed point), a PD
            :class:`StageResult` (``result.pd`` or :meth:`fit_pd`'s; its float
            controller) or a :class:`~twsbr.fuzzy.fixed_point.FixedPointProgram`
            (e.g. :meth:`pd_program`: a PD in the firmware's arithmetic).
        noise_seed : int
            Seed of the first set. This tuner's own ``seed`` gives back the
            reported costs (``result.cost``, ``result.pd.cost``); fresh noise
            needs seeds that are not a tuning seed of the controllers.
        sets : int
            Independent noise sets (each ``verify_noise`` realisations).

        Returns
        -------
        ndarray, shape (sets, len(controllers))
            The reported cost of every controller on every set.
        """
        sets, noise_seed = int(sets), int(noise_seed)
        if not 1 <= sets <= 64:
            raise ParameterError(f"rescore: sets must be 1-64, got {sets}")
        st = self._setup(model)
        programs, pds, where = [], [], []
        for c in controllers:
            if isinstance(c, (TuneResult, FixedPointProgram)):
                programs.append(c.program if isinstance(c, TuneResult) else c)
                where.append((0, len(programs) - 1))
            elif isinstance(c, StageResult) and c.name == "pd" and len(c.x) == st.pd_space.n:
                pds.append(np.asarray(c.x, dtype=float))
                where.append((1, len(pds) - 1))
            else:
                raise ParameterError(f"rescore takes TuneResult, a PD StageResult or FixedPointProgram, got {c!r:.60}")
        executor, own_pool = self._executor()
        out = np.empty((sets, len(where)))
        try:
            for k in range(sets):
                verifier = self._verifier({**st.common, "seed": noise_seed + k}, executor)
                costs = (verifier.score(ProgramSpace(programs), np.arange(len(programs), dtype=float)[:, None]).cost
                         if programs else None,
                         verifier.score(st.pd_space, np.vstack(pds)).cost if pds else None)
                out[k] = [costs[kind][i] for kind, i in where]
        finally:
            if own_pool is not None:
                own_pool.shutdown()
        return out

    def _setup(self, model) -> "_Setup":
        """The options and the model turned into what :meth:`fit` and :meth:`fit_pd` share."""
        model = _as_model(model)
        tune, against, robust, scen, cost = self._options()
        start = resolve_start(self.start)
        seed = int(self.seed)
        ens = build_ensemble(model, robust, seed=seed)
        flc_space, pd_space = FlcSpace(start, tune=tune), PdSpace()
        rate = start.rate
        lin_horizon = round(0.6 * self.horizon, 6)
        kw = dict(runs=len(ens) * len(scen), steps_linear=int(round(lin_horizon * rate)),
                  steps_nonlinear=int(round(self.horizon * rate)), n_pd=pd_space.n, n_flc=flc_space.n,
                  against=against, picks=(int(self.heldout_global), int(self.heldout_pd) - 1))
        if self.plan is not None:
            plan, budget_s = self.plan, self.plan.estimate(**kw)
        else:
            budget_s = parse_budget(self.budget)
            plan = SearchPlan.from_budget(budget_s, **kw)
        common = dict(plants=ens.params, scenarios=scen, cost=cost, sensors=model.sensors, seed=seed, rate=rate)
        return _Setup(model=model, tune=tune, against=against, robust=robust, scen=scen, cost=cost, start=start,
                      seed=seed, ens=ens, flc_space=flc_space, pd_space=pd_space, rate=rate,
                      lin_horizon=lin_horizon, plan=plan, budget_s=budget_s, common=common)

    def _executor(self):
        """``(executor, own_pool)``: the given executor, or a process pool of ``workers`` to shut down."""
        if self.executor is None and self.workers and int(self.workers) > 1:
            pool = process_pool(int(self.workers))
            return pool, pool
        return self.executor, None

    def _global_pd(self, st: "_Setup", verifier, executor, objective, make_cb):
        """The global search (the PD stage) and its result chosen on held-out noise: ``(stage, scores)``."""
        stage, runners = self._stage("pd", st.pd_space, [st.pd_space.x0()], None, st.plan, st.against, st.common,
                                     st.lin_horizon, st.model.linear(st.rate), objective, make_cb, st.seed)
        return self._pick_pd(stage, runners, st.pd_space, verifier, st.common, executor,
                             count=int(self.heldout_global))

    def _refined_pd(self, st: "_Setup", stage, held: dict, verifier, executor, generations: int, callback=None):
        """The refinement in the PD space from the global search's PD ``stage`` (held-out scores
        ``held``), then the lowest reported cost on held-out noise among its start and its
        candidates: ``(stage, scores)``. The refinement's start stays a candidate, as the PD's exact
        FLC does among the FLC's finalists."""
        ref = refine(st.pd_space, [np.asarray(stage.x)], common=st.common, generations=generations,
                     popsize=st.plan.popsize, horizon=self.horizon, executor=executor, callback=callback,
                     phase="pd/refine")
        stage = replace(stage, evaluations=stage.evaluations + ref.evaluations, history=stage.history + ref.history)
        return self._pick_pd(stage, ref.candidates(int(self.heldout_pd) - 1), st.pd_space, verifier, st.common,
                             executor, known=held)

    def _pick_pd(self, stage, runners, space, verifier, common, executor, known: dict | None = None,
                 count: int | None = None):
        """The PD stage's result: the lowest reported cost on held-out noise among the polished point
        and the best runners-up of the last population (the search's own noise flatters the point it
        chose; of near-equal PDs on it, one can be robust and another fragile). Returns the stage with
        that point (``cost``: its search-noise cost) and its held-out scores. ``known``: the stage
        point's held-out scores, when already taken (every candidate sees the same noise)."""
        cands = unique_rows([np.asarray(stage.x, dtype=float)] + [np.asarray(r, dtype=float) for r in runners])
        cands = np.vstack(cands[: int(self.heldout_pd if count is None else count)])
        if known is None:
            sc = verifier.score(space, cands)
            scores = [sc.at(k) for k in range(len(cands))]
        else:
            sc = verifier.score(space, cands[1:]) if len(cands) > 1 else None
            scores = [dict(known)] + [sc.at(k) for k in range(len(cands) - 1)]
        i = int(np.argmin([v["cost"] for v in scores]))  # a tie keeps the stage's point
        x = cands[i]
        cost = stage.cost if i == 0 and math.isfinite(stage.cost) else float(
            evaluate(TuningProblem(space, model="nonlinear", horizon=self.horizon, **common), x[None],
                     executor=executor)[0])
        return replace(stage, x=tuple(float(v) for v in x), cost=cost, parameters=space.parameters(x)), scores[i]

    def pd_program(self, pd) -> FixedPointProgram:
        """A PD as the firmware runs it: its exact FLC equivalent
        (:func:`~twsbr.tuning.pdequiv.pd_equivalent` on this tuner's start controller), compiled
        with this tuner's ``compiler``, as ``fixed_cost`` is scored.

        Parameters
        ----------
        pd : StageResult or dict
            A PD result (``result.pd`` or :meth:`fit_pd`'s) or its ``parameters``.
        """
        params = pd.parameters if isinstance(pd, StageResult) else pd
        program, _ = (self.compiler or compile_program)(pd_equivalent(params, resolve_start(self.start)))
        return program

    def _pd_fixed_cost(self, pd_params, verifier) -> float:
        """The reported cost of the PD's exact FLC equivalent, compiled, in fixed point."""
        return float(verifier.score(ProgramSpace([self.pd_program(pd_params)]), np.zeros((1, 1))).cost[0])

    def _verifier(self, common, executor) -> Verifier:
        return Verifier(common=common, horizon=self.horizon, verify_horizon=self.verify_horizon,
                        settle_runs=int(self.settle_runs), realisations=int(self.verify_noise), executor=executor)

    def fit(self, model) -> TuneResult:
        """Tune for an identified model.

        Parameters
        ----------
        model : TuningModel, RobotParams or path to a ``twsbr.model`` file

        Returns
        -------
        TuneResult
        """
        t0 = time.perf_counter()
        st = self._setup(model)
        model, tune, against, robust, scen, cost = st.model, st.tune, st.against, st.robust, st.scen, st.cost
        start, seed, ens, plan, budget_s, common = st.start, st.seed, st.ens, st.plan, st.budget_s, st.common
        flc_space, pd_space = st.flc_space, st.pd_space
        deadline = t0 + 1.5 * budget_s + 15.0
        executor, own_pool = self._executor()
        state = {"truncated": False, "done": 0}
        g_pd, g_flc = split_refinement(plan.refine, float(self.pd_refine_share))
        total_gens = _generations(plan, against) + (1 if g_pd > 0 else 0)  # the FLC part's start batch

        def make_cb(stage, phase):
            def cb(gen: Generation):
                state["done"] += 1
                now = time.perf_counter()
                if self.progress is not None:
                    el = now - t0
                    frac = state["done"] / max(total_gens, 1)
                    rem = el * (1 - frac) / frac if frac > 0 else float("nan")
                    self.progress(stage, phase, state["done"], total_gens, gen.best, el, rem)
                if now > deadline:
                    state["truncated"] = True
                    raise StopSearch
            return cb

        def objective(problem):
            return lambda X: evaluate(problem, X, executor=executor)

        try:
            verifier = self._verifier(common, executor)
            pd_stage, pd_held = self._global_pd(st, verifier, executor, objective, make_cb)
            # The refinement, first in the PD space (the best PD), then in the FLC space from it.
            if g_pd > 0:
                pd_stage, pd_held = self._refined_pd(st, pd_stage, pd_held, verifier, executor, g_pd,
                                                     callback=make_cb("pd", "refine"))
            pd_params = pd_space.parameters(np.asarray(pd_stage.x))
            x_pd = flc_space.from_pd(pd_params)
            # The same PD with the identified dead zone compensated by a steep surface near zero.
            seeds = [flc_space.from_pd_deadzone(pd_params, model.params.dead, inner=w) for w in (0.05, 0.1)]
            starts = unique_rows([x_pd, *seeds, flc_space.x0()])
            # The FLC's refinement: gains and membership functions, on the noise that follows the PD part's.
            ref = refine(flc_space.with_arithmetic("fixed"), starts, common=common, generations=g_flc,
                         popsize=plan.popsize, horizon=self.horizon, executor=executor,
                         sigma=float(self.flc_refine_sigma),
                         callback=make_cb("flc", "refine"), phase="flc/refine",
                         first_generation=g_pd + 2 if g_pd > 0 else 0)
            # The finalists: the refinement's candidates (its final mean, the best point it saw, the best
            # of its last generation), the dead-zone seeds, and the best PD itself as an
            # exact Sugeno FLC (twsbr.tuning.pdequiv: the FLC's space contains the PD), all in the
            # firmware's fixed-point arithmetic (twsbr.tuning.verify):
            # 1. ranked on the search's own noise by the reported cost's terms: the 5 s search cost, the
            #    30 s runs' hard constraints, and w_band x the nominal plant's 30 s settle term (the search
            #    horizon cannot see slow events, like the position loop reversing the command through
            #    the dead zone);
            # 2. the best few FLC finalists scored with the reported cost, on held-out noise;
            # 3. compiled as `twsbr lut` compiles them, in that order, and scored again, until one keeps
            #    every robot up; the PD equivalent is compiled and scored in any case.
            # The lowest reported cost (held-out noise, compiled table) wins.
            finals = unique_rows(ref.candidates(plan.finalists) + seeds)
            pd_desc = pd_equivalent(pd_params, start)
            descs = [flc_space.describe(x) for x in finals] + [pd_desc, flc_space.describe(flc_space.x0())]
            i_pd = len(finals)
            desc_space = ProgramSpace([candidate_program(d) for d in descs])  # fixed-point candidate tables
            index = np.arange(len(descs), dtype=float)[:, None]
            ranked = verifier.ranking(desc_space, index)
            key = ranked.cost[:-1]
            top = [int(i) for i in np.argsort(key, kind="stable") if i != i_pd][: int(self.heldout_finalists)]
            chosen = top + [len(descs) - 1]  # and the start controller
            held = verifier.score(desc_space, index[chosen], constraint=ranked.constraint[chosen])
            start_cost = float(held.cost[-1])
            held_cost = {i: float(held.cost[j]) for j, i in enumerate(top)}
            order = [top[j] for j in np.argsort(held.cost[:-1], kind="stable")]
            compiler = self.compiler or compile_program
            # Compile the first FLC finalist and the PD equivalent and score both in one batch; the
            # next FLC finalists only while the ones tried let a robot fall.
            programs, scores = {}, {}
            pending, rest = [order[0], i_pd], order[1:]
            while pending:
                for j in pending:
                    program, report = compiler(descs[j])
                    programs[j] = (program, _plain({k: v for k, v in report.items() if k != "seconds"}))
                sc = verifier.score(ProgramSpace([programs[j][0] for j in pending]),
                                    np.arange(len(pending), dtype=float)[:, None])
                scores.update((j, sc.at(n)) for n, j in enumerate(pending))
                flc_up = any(v["cost"] < FALL_PENALTY for j, v in scores.items() if j != i_pd)
                pending = [rest.pop(0)] if rest and not flc_up else []
            tried = [j for j in scores if j != i_pd] + [i_pd]
            finalists = [{"kind": "pd-equivalent" if j == i_pd else "flc", "search_noise_cost": float(key[j]),
                          "candidate_cost": held_cost.get(j), "cost": scores[j]["cost"],
                          "search_cost": scores[j]["search"], "constraint": scores[j]["constraint"],
                          "settle": scores[j]["settle"],
                          "lut": {k: programs[j][1].get(k) for k in ("shape", "bytes", "max_error", "met")}}
                         for j in tried]
            i_best = min(tried, key=lambda j: (scores[j]["cost"], j == i_pd))  # a tie goes to the FLC
            best_sc = scores[i_best]
            flc_total = best_sc["cost"]
            best_program, best_lut = programs[i_best]
            pd_fw = finalists[-1]
            best_desc = descs[i_best]
        finally:
            if own_pool is not None:
                own_pool.shutdown()
        if i_best == i_pd:
            best_x, best_params = None, {**pd_params, "structure": "pd-equivalent"}
        else:
            best_x = finals[i_best]
            best_params = flc_space.parameters(best_x)
        desc = best_desc.replace(name="tuned", notes=f"twsbr tune: start {getattr(start, 'name', start)}, "
                                                     f"tune {','.join(tune)}, seed {seed}"
                                                     + (" (the best PD as an exact FLC)" if best_x is None else ""))
        flc_stage = StageResult("flc", tuple(float(v) for v in best_x) if best_x is not None else (),
                                flc_total, best_params, ref.evaluations, ref.history,
                                search_cost=best_sc["search"], verify_band=best_sc["settle"],
                                verify_constraint=best_sc["constraint"],
                                arithmetic="fixed", fixed_cost=flc_total, tuning_cost=float(ranked.search[i_best]))
        pd_stage = StageResult(pd_stage.name, pd_stage.x, pd_held["cost"], pd_params,
                               pd_stage.evaluations, pd_stage.history, search_cost=pd_held["search"],
                               verify_band=pd_held["settle"], verify_constraint=pd_held["constraint"],
                               arithmetic="float",
                               fixed_cost=pd_fw["cost"], tuning_cost=pd_stage.cost)
        options = {"start": getattr(start, "name", str(self.start)), "tune": list(tune), "against": list(against),
                   "robust": robust.to_dict(), "seed": seed, "optimizer": self.optimizer, "horizon": self.horizon,
                   "budget_seconds": budget_s}
        return TuneResult(controller=desc, cost=flc_total, start_cost=start_cost, program=best_program,
                          lut_report=best_lut, pd=pd_stage, flc=flc_stage,
                          finalists=tuple(finalists), ensemble=ens, scenarios=scen,
                          cost_spec=cost, plan=plan, options=options, truncated=state["truncated"],
                          seconds=time.perf_counter() - t0)

    def _stage(self, name, space, starts, sigma, plan, against, common, lin_horizon, lin_nominal, objective,
               make_cb, seed):
        """Linear search -> nonlinear search -> polish for one space; returns (StageResult, runners-up)."""
        pop = plan.popsize
        history: list = []
        evals = 0
        x0 = np.vstack(starts)
        init = None
        best_x, best_cost = x0[0], math.inf
        runners = []
        nl_space = space.with_arithmetic("fixed") if isinstance(space, FlcSpace) else space
        for phase in ("linear", "nonlinear"):
            gens = getattr(plan, f"{name}_{phase}")
            if phase not in against:
                continue
            horizon = lin_horizon if phase == "linear" else self.horizon
            problem = TuningProblem(space if phase == "linear" else nl_space, model=phase, horizon=horizon,
                                    linear_nominal=lin_nominal if phase == "linear" else None, **common)
            opt = make_optimizer(self.optimizer, generations=gens, popsize=pop,
                                 init_sigma=sigma if init is None else None)
            if init is not None:
                # Continue from the previous phase's population, with the start points kept in it
                # (a linear-model optimum need not be good on the nonlinear model).
                init = np.vstack([init[:1], x0, init[1:]])[:pop]
            res = opt.minimize(objective(problem), space.n, x0=x0 if init is None else None, init=init,
                               seed=seed + (0 if phase == "linear" else 7), callback=make_cb(name, phase),
                               phase=f"{name}/{phase}")
            history += res.history
            evals += res.evaluations
            init = res.population
            best_x, best_cost = res.x, res.cost
            runners = list(res.population[1:])
            if phase == "linear":
                # Costs on the linear model do not carry over.
                best_cost = math.inf
        problem = TuningProblem(nl_space, model="nonlinear", horizon=self.horizon, **common)
        pol = compass_polish(objective(problem), best_x, None if not math.isfinite(best_cost) else best_cost,
                             iterations=getattr(plan, f"{name}_polish"), step=0.04,
                             callback=make_cb(name, "polish"), phase=f"{name}/polish")
        history += pol.history
        evals += pol.evaluations
        result = StageResult(name, tuple(float(v) for v in pol.x), float(pol.cost), space.parameters(pol.x), evals,
                             tuple(history))
        return result, runners


def _plain(obj):
    """JSON-plain copy: tuples -> lists, numpy scalars -> Python, non-finite floats -> None."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj

