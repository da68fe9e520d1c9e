"""The tuner: global search on the linear model, then the nonlinear model, then a local polish.

:class:`FlcTuner` is the estimator behind ``twsbr tune``: ``__init__`` only
stores the options, :meth:`FlcTuner.fit` takes the identified model and
returns a frozen :class:`TuneResult`.

The search, for a budget of ``T`` seconds (see :class:`SearchPlan`):

1. **best PD** (``PdSpace``: Kp, Kd and the wheel-speed path), with the same
   optimizer, cost, ensemble and scenarios: global search on the linear
   model, then on the nonlinear model from the linear search's final
   population, then a compass polish on the nonlinear model;
2. **the FLC** (``FlcSpace``: gains, membership functions, optionally rule
   consequents), the same three stages. Its first population holds the start
   controller, the FLC that acts like the best PD near upright
   (:meth:`FlcSpace.from_pd`), the same with the identified dead zone
   compensated by a steep surface near zero (:meth:`FlcSpace.from_pd_deadzone`),
   and points around the first;
3. **verification** (:mod:`twsbr.tuning.verify`): the finalists -- the
   best FLC candidates, the dead-zone seeds and the best PD as an exact
   Sugeno FLC (:func:`twsbr.tuning.pdequiv.pd_equivalent`) -- are ranked in
   the firmware's fixed-point arithmetic on the search's noise (5 s search
   cost, the hard constraints over 30 s runs, and ``w_band`` x the nominal
   plant's settle term from the 0.1 rad target tilt); the best few are scored
   with the **reported cost**, the same on held-out noise realisations,
   then compiled as ``twsbr lut`` compiles them and scored again; the
   lowest reported cost of a compiled finalist that keeps every robot up is
   the result. The best PD's reported cost is scored the same way.

The linear phase runs the floating-point controller on exact tables; the
nonlinear phase and the polish run the firmware's fixed-point arithmetic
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
from dataclasses import dataclass, field, fields, replace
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
from twsbr.tuning.optimizers import Generation, StopSearch, compass_polish, make_optimizer
from twsbr.tuning.problem import MODELS, TuningProblem
from twsbr.tuning.scenarios import Scenario, parse_scenarios
from twsbr.tuning.space import TUNE_GROUPS, FlcSpace, PdSpace
from twsbr.tuning.verify import ProgramSpace, Verifier

__all__ = ["COMPILE_SECONDS", "COST_MODEL", "SearchPlan", "StageResult", "TuneResult", "FlcTuner", "parse_budget", "resolve_start"]

#: Cost model of one generation, ``steps * (a + b * runs) + candidates * c`` seconds, per
#: model: (a [s/tick], b [s/(run tick)], c [s/candidate]). Measured on the reference
#: 2-core machine (benchmarks/bench_tune.py prints the measured figures next to these).
COST_MODEL = {
    "linear": (1.6e-4, 0.9e-6, 3e-3),
    "nonlinear": (3.2e-4, 2.2e-6, 3e-3),
}

#: Estimated seconds of the final table compile (``twsbr lut``'s compiler; exact Sugeno tables).
COMPILE_SECONDS = 4.0

#: Share of the search budget of each stage (PD, FLC) and phase (linear, nonlinear, polish).
_STAGE_SHARE = {"pd": 0.45, "flc": 0.55}
_PHASE_SHARE = {"linear": 0.4, "nonlinear": 0.45, "polish": 0.15}


def parse_budget(text) -> float:
    """``"60s"``, ``"2m"``, ``"90"`` -> seconds."""
    if isinstance(text, (int, float)):
        value = float(text)
    else:
        t = str(text).strip().lower()
        scale = 1.0
        if t.endswith("min"):
            t, scale = t[:-3], 60.0
        elif t.endswith("m"):
            t, scale = t[:-1], 60.0
        elif t.endswith("s"):
            t = t[:-1]
        try:
            value = float(t) * scale
        except ValueError:
            raise ParameterError(f"--budget {text!r}: expected seconds, e.g. 60s or 2m") from None
    if not (math.isfinite(value) and value > 0):
        raise ParameterError(f"--budget must be > 0 s, got {text!r}")
    return value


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
class SearchPlan:
    """Generations of every stage and phase (fixes the work, hence the result, for a seed).

    Attributes
    ----------
    popsize : int
        Candidates per generation of the global searches.
    pd_linear, pd_nonlinear, pd_polish : int
        Generations (polish: compass iterations) of the best-PD stage.
    flc_linear, flc_nonlinear, flc_polish : int
        The same for the FLC.
    finalists : int
        FLC candidates re-run over the verification horizon before the table compile.
    """

    popsize: int = 16
    pd_linear: int = 8
    pd_nonlinear: int = 6
    pd_polish: int = 3
    flc_linear: int = 10
    flc_nonlinear: int = 8
    flc_polish: int = 3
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
        return cls(**{k: int(v) for k, v in d.items()})

    @classmethod
    def from_budget(cls, seconds: float, *, runs: int, steps_linear: int, steps_nonlinear: int,
                    n_pd: int, n_flc: int, against=MODELS, popsize: int | None = None) -> "SearchPlan":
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
        against : sequence of str
            Models searched (``linear``, ``nonlinear``).
        popsize : int, optional
            Default: 16, or 24 above 12 dimensions.
        """
        pop = int(popsize or (24 if n_flc > 12 else 16))

        def gen_time(model, P):
            a, b, c = COST_MODEL[model]
            steps = steps_linear if model == "linear" else steps_nonlinear
            return steps * (a + b * P * runs) + P * c

        # Verification (finalists on 5 s and 30 s runs, one table compile) is charged up front.
        out = {"popsize": pop, "finalists": 6}
        budget = max(seconds - 7 * gen_time("nonlinear", 6) - 2 * COMPILE_SECONDS, 0.0)
        for stage, n in (("pd", n_pd), ("flc", n_flc)):
            share = budget * _STAGE_SHARE[stage]
            lin_share = _PHASE_SHARE["linear"] if "linear" in against else 0.0
            nl_share = _PHASE_SHARE["nonlinear"] + (0.0 if "linear" in against else _PHASE_SHARE["linear"])
            if "nonlinear" not in against:
                lin_share += nl_share
                nl_share = 0.0
            # Each global phase also evaluates an initial population (+1 generation).
            lin = int(share * lin_share / gen_time("linear", pop)) - 1 if lin_share else 0
            nl = int(share * nl_share / gen_time("nonlinear", pop)) - 1 if nl_share else 0
            pol = int(share * _PHASE_SHARE["polish"] / gen_time("nonlinear", 2 * n))
            if lin_share:
                lin = max(lin, 2)
            if nl_share:
                nl = max(nl, 1)
            out[f"{stage}_linear"] = max(lin, 0)
            out[f"{stage}_nonlinear"] = max(nl, 0)
            out[f"{stage}_polish"] = max(pol, 1)
        return cls(**out)

    def estimate(self, *, runs: int, steps_linear: int, steps_nonlinear: int, n_pd: int, n_flc: int,
                 against=MODELS) -> float:
        """Estimated seconds of the plan under :data:`COST_MODEL`."""
        def gen_time(model, P):
            a, b, c = COST_MODEL[model]
            steps = steps_linear if model == "linear" else steps_nonlinear
            return steps * (a + b * P * runs) + P * c

        total = 7 * gen_time("nonlinear", self.finalists) + 2 * COMPILE_SECONDS
        for stage, n in (("pd", n_pd), ("flc", n_flc)):
            lin, nl, pol = (getattr(self, f"{stage}_{k}") for k in ("linear", "nonlinear", "polish"))
            if "linear" in against:
                total += (lin + 1) * gen_time("linear", self.popsize)
            if "nonlinear" in against:
                total += (nl + 1) * gen_time("nonlinear", self.popsize)
            total += pol * gen_time("nonlinear", 2 * n)
        return total


@dataclass(frozen=True)
class StageResult:
    """Outcome of one search stage (``pd`` or ``flc``).

    Attributes
    ----------
    name : str
    x : tuple of float
        Best point (unit box).
    cost : float
        Its reported cost (:mod:`twsbr.tuning.verify`): the search-horizon
        ensemble cost and the nominal plant's 30 s settle term on held-out
        sensor noise, plus the hard constraints over 30 s runs;
        ``cost = search_cost + verify_constraint + w_band * verify_band``.
    parameters : dict
        Named parameters of the best point.
    evaluations : int
    history : tuple of Generation
    search_cost : float
        The held-out mean of the ensemble cost over the search horizon.
    verify_band : float
        The held-out mean of the nominal plant's settle term over the
        verification horizon, from the 0.1 rad target tilt.
    verify_constraint : float
        The hard constraints' penalties over the verification horizon, on the
        search's noise (0: every robot of the ensemble stays up within the
        saturation bound).
    arithmetic : str
        How ``cost`` was scored: ``"fixed"`` (the firmware's fixed-point table
        arithmetic on the compiled table) or ``"float"`` (the PD's own float
        controller).
    fixed_cost : float
        PD only: the same cost of the PD's exact FLC equivalent
        (:func:`twsbr.tuning.pdequiv.pd_equivalent`), compiled and run in the
        firmware's fixed-point arithmetic like the tuned FLC (NaN if not scored).
    tuning_cost : float
        The search's own score of the point (its noise realisation, search
        horizon; optimistic: the point was chosen on it).
    """

    name: str
    x: tuple
    cost: float
    parameters: dict
    evaluations: int
    history: tuple = ()
    search_cost: float = float("nan")
    verify_band: float = float("nan")
    verify_constraint: float = float("nan")
    arithmetic: str = "float"
    fixed_cost: float = float("nan")
    tuning_cost: float = float("nan")

    def to_dict(self) -> dict:
        return {"name": self.name, "x": list(self.x), "cost": self.cost, "parameters": self.parameters,
                "evaluations": self.evaluations, "history": [g.to_dict() for g in self.history],
                "search_cost": self.search_cost, "verify_band": self.verify_band,
                "verify_constraint": self.verify_constraint, "arithmetic": self.arithmetic,
                "fixed_cost": self.fixed_cost, "tuning_cost": self.tuning_cost}

    @classmethod
    def from_dict(cls, d: dict) -> "StageResult":
        return cls(name=d["name"], x=tuple(d["x"]), cost=float(d["cost"]), parameters=dict(d["parameters"]),
                   evaluations=int(d["evaluations"]),
                   history=tuple(Generation.from_dict(g) for g in d.get("history", ())),
                   search_cost=float(d.get("search_cost", float("nan"))),
                   verify_band=float(d.get("verify_band", float("nan"))),
                   verify_constraint=_float(d.get("verify_constraint")),
                   arithmetic=str(d.get("arithmetic", "float")),
                   fixed_cost=_float(d.get("fixed_cost")), tuning_cost=_float(d.get("tuning_cost")))


@dataclass(frozen=True)
class TuneResult:
    """What :meth:`FlcTuner.fit` found.

    Attributes
    ----------
    controller : ControllerDescription
        The tuned fuzzy controller.
    cost : float
        Its reported cost (:mod:`twsbr.tuning.verify`) in the firmware's fixed-point
        arithmetic with the compiled table (``flc.search_cost + flc.verify_constraint
        + w_band * flc.verify_band``).
    start_cost : float
        The start controller's reported cost (fixed-point, candidate table).
    program : FixedPointProgram
        The firmware program (compiled table and integer constants).
    lut_report : dict
        The table compiler's report.
    pd : StageResult
        The best PD (same optimizer, cost, ensemble, scenarios).
    flc : StageResult
    finalists : tuple of dict
        The finalists compiled, in the order tried (the PD equivalent last): their
        search-noise rank key, held-out candidate-table cost, and held-out
        compiled-table cost with its terms.
    ensemble : Ensemble
    scenarios : tuple of Scenario
    cost_spec : CostSpec
    plan : SearchPlan
    options : dict
        The tuner's options (JSON-ready).
    truncated : bool
        The safety deadline ended a search early (not reproducible).
    seconds : float
        Wall time (informative; not part of any output file).
    """

    controller: ControllerDescription
    cost: float
    start_cost: float
    program: FixedPointProgram
    lut_report: dict
    pd: StageResult
    flc: StageResult
    finalists: tuple
    ensemble: Ensemble
    scenarios: tuple
    cost_spec: CostSpec
    plan: SearchPlan
    options: dict
    truncated: bool = False
    seconds: float = field(default=0.0, compare=False)

    @property
    def history(self) -> tuple:
        """Convergence history of both stages (PD first)."""
        return tuple(self.pd.history) + tuple(self.flc.history)

    def to_dict(self) -> dict:
        return {
            "controller": self.controller.to_dict(), "cost": self.cost, "start_cost": self.start_cost,
            "program": self.program.to_dict(), "lut_report": self.lut_report,
            "pd": self.pd.to_dict(), "flc": self.flc.to_dict(),
            "finalists": list(self.finalists), "ensemble": self.ensemble.to_dict(),
            "scenarios": [s.to_dict() for s in self.scenarios], "cost_spec": self.cost_spec.to_dict(),
            "plan": self.plan.to_dict(), "options": self.options, "truncated": self.truncated,
            "seconds": self.seconds,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "TuneResult":
        return cls(
            controller=ControllerDescription.from_dict(d["controller"]), cost=float(d["cost"]),
            start_cost=float(d["start_cost"]), program=FixedPointProgram.from_dict(d["program"]),
            lut_report=dict(d["lut_report"]),
            pd=StageResult.from_dict(d["pd"]), flc=StageResult.from_dict(d["flc"]),
            finalists=tuple(d["finalists"]), ensemble=Ensemble.from_dict(d["ensemble"]),
            scenarios=tuple(Scenario.from_dict(s) for s in d["scenarios"]),
            cost_spec=CostSpec.from_dict(d["cost_spec"]), plan=SearchPlan.from_dict(d["plan"]),
            options=dict(d["options"]), truncated=bool(d.get("truncated", False)),
            seconds=float(d.get("seconds", 0.0)),
        )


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
        Global optimizer (see docs/tuning.md for the measured choice).
    cost : CostSpec, optional
        Cost weights and constraints (its quantile is taken from ``robust``).
    horizon : float
        Simulated seconds per run of the nonlinear search (the linear search uses 60 % of it).
    verify_horizon : float
        Simulated seconds of the finalists' re-runs (the paper's 30 s).
    settle_runs : int
        Noise realisations of the nominal plant's 30 s run from the 0.1 rad
        target tilt in the verification (the settling target's term; 0: none).
    verify_noise : int
        Held-out sensor-noise realisations the reported cost (of the tuned FLC
        and of the best PD alike) is averaged over (see :mod:`twsbr.tuning.verify`).
    heldout_finalists : int
        FLC finalists scored on the held-out noise before the table compile.
    heldout_pd : int
        PD candidates (the polished point and the best of the last
        population) the PD stage's result is chosen from on the held-out noise.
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
                 verify_horizon: float = 30.0, settle_runs: int = 8, verify_noise: int = 3,
                 heldout_finalists: int = 3, heldout_pd: int = 4, compiler=None, progress=None):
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
                             ("heldout_pd", 1, 64)):
            v = getattr(self, name)
            if not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and lo <= v <= hi):
                raise ParameterError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
        cost = self.cost or CostSpec()
        cost = CostSpec.from_dict({**cost.to_dict(), "quantile": robust.quantile})
        return tune, against, robust, scen, cost

    # -- the search ---------------------------------------------------------------
    def fit_pd(self, model) -> StageResult:
        """Only the best-PD search, with the whole search budget (the PD baseline at equal budget).

        The same optimizer, cost, ensemble, scenarios and phases as the PD stage
        of :meth:`fit`, with the generations that the FLC stage would have had
        added to it.
        """
        model = _as_model(model)
        tune, against, robust, scen, cost = self._options()
        start = resolve_start(self.start)
        ens = build_ensemble(model, robust, seed=int(self.seed))
        pd_space = PdSpace()
        flc_n = FlcSpace(start, tune=tune).n
        rate = start.rate
        steps_nl = int(round(self.horizon * rate))
        lin_horizon = round(0.6 * self.horizon, 6)
        runs = len(ens) * len(scen)
        kw = dict(runs=runs, steps_linear=int(round(lin_horizon * rate)), steps_nonlinear=steps_nl,
                  n_pd=pd_space.n, n_flc=flc_n, against=against)
        plan = self.plan or SearchPlan.from_budget(parse_budget(self.budget), **kw)
        # All generations of both stages to the PD (the polish keeps its iterations per dimension).
        plan = SearchPlan(popsize=plan.popsize, pd_linear=plan.pd_linear + plan.flc_linear,
                          pd_nonlinear=plan.pd_nonlinear + plan.flc_nonlinear,
                          pd_polish=plan.pd_polish + plan.flc_polish * max(1, flc_n // pd_space.n),
                          flc_linear=0, flc_nonlinear=0, flc_polish=0, finalists=1)
        common = dict(plants=ens.params, scenarios=scen, cost=cost, sensors=model.sensors, seed=int(self.seed),
                      rate=rate)
        executor, own_pool = self.executor, None
        if executor is None and self.workers and int(self.workers) > 1:
            executor = own_pool = process_pool(int(self.workers))
        try:
            stage, runners = self._stage("pd", pd_space, [pd_space.x0()], None, plan, against, common, lin_horizon,
                                         model.linear(rate), lambda p: (lambda X: evaluate(p, X, executor=executor)),
                                         lambda *a: None, int(self.seed))
            verifier = self._verifier(common, executor)
            stage, held = self._pick_pd(stage, runners, pd_space, verifier, common, executor)
            fixed = self._pd_fixed_cost(stage.parameters, start, verifier)
        finally:
            if own_pool is not None:
                own_pool.shutdown()
        return StageResult(stage.name, stage.x, held["cost"], stage.parameters,
                           stage.evaluations, stage.history, search_cost=held["search"],
                           verify_band=held["settle"], verify_constraint=held["constraint"], arithmetic="float",
                           fixed_cost=fixed, tuning_cost=stage.cost)

    def _pick_pd(self, stage, runners, space, verifier, common, executor):
        """The PD stage's result: the lowest reported cost on held-out noise among the polished point
        and the best runners-up of the last population (the search's own noise flatters the point it
        chose; of near-equal PDs on it, one can be robust and another fragile). Returns the stage with
        that point (``cost``: its search-noise cost) and its held-out scores."""
        cands = _unique_rows([np.asarray(stage.x, dtype=float)] + [np.asarray(r, dtype=float) for r in runners])
        cands = np.vstack(cands[: int(self.heldout_pd)])
        sc = verifier.score(space, cands)
        i = int(np.argmin(sc.cost))  # a tie keeps the polished point
        x = cands[i]
        cost = stage.cost if i == 0 else float(evaluate(TuningProblem(space, model="nonlinear", horizon=self.horizon,
                                                                      **common), x[None], executor=executor)[0])
        return replace(stage, x=tuple(float(v) for v in x), cost=cost, parameters=space.parameters(x)), sc.at(i)

    def _pd_fixed_cost(self, pd_params, start, verifier) -> float:
        """The reported cost of the PD's exact FLC equivalent, compiled, in fixed point."""
        program, _ = (self.compiler or compile_program)(pd_equivalent(pd_params, start))
        return float(verifier.score(ProgramSpace([program]), np.zeros((1, 1))).cost[0])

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
        model = _as_model(model)
        tune, against, robust, scen, cost = self._options()
        start = resolve_start(self.start)
        seed = int(self.seed)
        ens = build_ensemble(model, robust, seed=seed)
        flc_space = FlcSpace(start, tune=tune)
        pd_space = PdSpace()
        rate = start.rate
        steps_nl = int(round(self.horizon * rate))
        lin_horizon = round(0.6 * self.horizon, 6)
        runs = len(ens) * len(scen)
        if self.plan is not None:
            plan = self.plan
            budget_s = plan.estimate(runs=runs, steps_linear=int(round(lin_horizon * rate)),
                                     steps_nonlinear=steps_nl, n_pd=pd_space.n, n_flc=flc_space.n,
                                     against=against)
        else:
            budget_s = parse_budget(self.budget)
            plan = SearchPlan.from_budget(budget_s, runs=runs, steps_linear=int(round(lin_horizon * rate)),
                                          steps_nonlinear=steps_nl, n_pd=pd_space.n, n_flc=flc_space.n,
                                          against=against)
        deadline = t0 + 1.5 * budget_s + 15.0
        executor, own_pool = self.executor, None
        if executor is None and self.workers and int(self.workers) > 1:
            executor = own_pool = process_pool(int(self.workers))
        common = dict(plants=ens.params, scenarios=scen, cost=cost, sensors=model.sensors, seed=seed, rate=rate)
        lin_nominal = model.linear(rate)
        state = {"truncated": False, "done": 0}
        total_gens = sum(getattr(plan, f"{s}_{p}") + (1 if p != "polish" else 0)
                         for s in ("pd", "flc") for p in ("linear", "nonlinear", "polish")
                         if p == "polish" or p in against)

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
            pd_stage, pd_runners = self._stage("pd", pd_space, [pd_space.x0()], None, plan, against, common,
                                               lin_horizon, lin_nominal, objective, make_cb, seed)
            verifier = self._verifier(common, executor)
            pd_stage, pd_held = self._pick_pd(pd_stage, pd_runners, pd_space, verifier, common, executor)
            pd_params = pd_space.parameters(np.asarray(pd_stage.x))
            x_pd = flc_space.from_pd(pd_params)
            # The same PD with the identified dead zone compensated by a steep surface near zero.
            seeds = [flc_space.from_pd_deadzone(pd_params, model.params.dead, inner=w) for w in (0.05, 0.1)]
            starts = _unique_rows([x_pd, *seeds, flc_space.x0()])
            flc_stage, runners = self._stage("flc", flc_space, starts, 0.08, plan, against,
                                             common, lin_horizon, lin_nominal, objective, make_cb, seed)
            # The finalists: the best FLC candidates, the dead-zone seeds, and the best PD itself as an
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
            finals = _unique_rows([np.asarray(flc_stage.x)] + [np.asarray(x) for x in runners])[: plan.finalists]
            finals = _unique_rows(finals + seeds)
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
        flc_stage = StageResult(flc_stage.name, tuple(float(v) for v in best_x) if best_x is not None else (),
                                flc_total, best_params, flc_stage.evaluations, flc_stage.history,
                                search_cost=best_sc["search"], verify_band=best_sc["settle"],
                                verify_constraint=best_sc["constraint"],
                                arithmetic="fixed", fixed_cost=flc_total, tuning_cost=flc_stage.cost)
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
        return result, runners[:8]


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


def _float(v) -> float:
    """``v`` as a float; None (a non-finite value in JSON) as NaN."""
    return float("nan") if v is None else float(v)


def _unique_rows(rows):
    out = []
    for r in rows:
        if not any(np.array_equal(r, o) for o in out):
            out.append(r)
    return out
