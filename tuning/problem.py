"""The batched objective of a search: candidates x plants x scenarios in one lockstep simulation.

:class:`TuningProblem` is what an executor evaluates
(:class:`twsbr.tuning.executor.EvaluationProblem`): a search space, the
ensemble, the scenarios, the horizon, the model (``"linear"`` or
``"nonlinear"``) and the cost. ``evaluate(X)`` builds one population
controller for the ``P`` candidates, runs the ``P x E x S`` closed loops
together (element ``b = (p E + e) S + s``) and returns the ensemble cost of
every candidate. It is small and picklable (no simulated data), so a process
pool or a Dask cluster can evaluate chunks of a generation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from twsbr.errors import ParameterError
from twsbr.plant.sensors import SensorConfig
from twsbr.tuning.cost import CostSpec, aggregate
from twsbr.tuning.executor import EvaluationProblem
from twsbr.tuning.linsim import linear_batch, simulate_linear
from twsbr.tuning.nlsim import noise_seed, plant_scenario, simulate_nonlinear
from twsbr.tuning.scenarios import initial_states

__all__ = ["TuningProblem", "MODELS"]

#: Models a search can run against.
MODELS = ("linear", "nonlinear")


@dataclass
class TuningProblem(EvaluationProblem):
    """Score candidates of a search space over an ensemble and scenarios.

    Attributes
    ----------
    space : SearchSpace
    plants : tuple of RobotParams
        The ensemble (E robots).
    scenarios : tuple of twsbr.tuning.scenarios.Scenario
        S scenarios.
    model : {"linear", "nonlinear"}
    horizon : float
        Simulated time per run [s].
    cost : CostSpec
    sensors : SensorConfig
    seed : int
        Seed of the sensor noise (shared by all candidates).
    rate : float
        Loop rate [Hz].
    linear_nominal : LinearModel or None
        The identified linear model, used for the nominal plant of the linear search.
    """

    space: object
    plants: tuple
    scenarios: tuple
    model: str = "nonlinear"
    horizon: float = 5.0
    cost: CostSpec = field(default_factory=CostSpec)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    seed: int = 1
    rate: float = 200.0
    linear_nominal: object = None

    def __post_init__(self):
        if self.model not in MODELS:
            raise ParameterError(f"unknown model {self.model!r} (linear or nonlinear)")
        if not self.plants or not self.scenarios:
            raise ParameterError("a tuning problem needs at least one plant and one scenario")

    @property
    def steps(self) -> int:
        return max(1, int(round(self.horizon * self.rate)))

    @property
    def runs_per_candidate(self) -> int:
        return len(self.plants) * len(self.scenarios)

    def run_costs(self, X: np.ndarray, *, record: bool = False):
        """Cost of every run, shape (P, E, S) (and the raw simulation output)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        P, E, S = len(X), len(self.plants), len(self.scenarios)
        bank = self.space.bank(X)
        if self.model == "linear":
            s0 = initial_states(self.scenarios, self.plants)            # (E, S, 4)
            s0 = np.broadcast_to(s0[None], (P, E, S, 4)).reshape(-1, 4)
            robots = [p for p in self.plants for _ in range(S)] * P
            plants = linear_batch(robots, rate=self.rate, nominal=self.linear_nominal)
            out = simulate_linear(bank, plants, s0, self.steps, cost=self.cost, record=record,
                                  sensors=self.sensors)
        else:
            robots, scen = [], []
            for e, p in enumerate(self.plants):
                for s, sc in enumerate(self.scenarios):
                    robots.append(p)
                    scen.append(plant_scenario(sc, p, noise_seed(self.seed, s, e, len(self.scenarios))))
            out = simulate_nonlinear(bank, robots * P, scen * P, self.steps, sensors=self.sensors,
                                     cost=self.cost, rate=self.rate, record=record)
        return out["cost"].reshape(P, E, S), out

    def evaluate(self, X: np.ndarray) -> np.ndarray:
        costs, _ = self.run_costs(X)
        return aggregate(costs, self.cost.quantile, self.cost.w_nominal)
