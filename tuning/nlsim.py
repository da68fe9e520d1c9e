"""Lockstep simulation of a batch of controllers on the *nonlinear* plant, cost accumulated online.

This drives the plant's step-wise :class:`twsbr.plant.simulate.Simulator`
(RK4 plant with saturation, dead zone and Coulomb friction, raw MPU-6050 and
encoder models, complementary filter, 200 Hz zero-order hold, integer PWM):
the same engine as :func:`twsbr.plant.simulate.simulate`, tick for tick,
without storing trajectories -- the cost terms are accumulated as the
batch runs.
"""

from __future__ import annotations

import numpy as np

from twsbr.plant.control import Controller
from twsbr.plant.scenario import Scenario as PlantScenario
from twsbr.plant.scenario import push_from_impulse
from twsbr.plant.simulate import Simulator
from twsbr.tuning.cost import CostSpec, RunCostAccumulator

__all__ = ["plant_scenario", "noise_seed", "simulate_nonlinear"]


def noise_seed(seed: int, scenario_index: int, plant_index: int, n_scenarios: int) -> int:
    """Sensor-noise seed of one (plant, scenario) run, shared by every candidate (common random numbers).

    The seeds increase with the run index ``plant_index * n_scenarios +
    scenario_index`` from a base drawn from the tuning seed, so that a block of
    runs lists its seeds in sorted order (the simulator's noise blocks are
    indexed by sorted unique seed).
    """
    base = int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0x5EED]).generate_state(1)[0]) % (1 << 40)
    return base + int(plant_index) * int(n_scenarios) + int(scenario_index)


def plant_scenario(sc, params, seed: int) -> PlantScenario:
    """The plant's :class:`~twsbr.plant.scenario.Scenario` of a tuning scenario on one robot."""
    if sc.kind == "tilt":
        return PlantScenario(tilt=sc.value, omega0=sc.omega0, seed=seed)
    dv, dw = push_from_impulse(params, sc.value)
    return PlantScenario(push_v=dv, push_omega=dw, push_time=0.0, seed=seed)


def simulate_nonlinear(controller: Controller, robots, scenarios, steps: int, *, sensors=None,
                       cost: CostSpec, rate: float = 200.0, substeps: int = 2, record: bool = False) -> dict:
    """Run ``B`` closed loops on the nonlinear plant in lockstep.

    Parameters
    ----------
    controller : Controller
        Vectorized over the batch.
    robots : sequence of RobotParams, length B
    scenarios : sequence of twsbr.plant.scenario.Scenario, length B
    steps : int
        Ticks.
    sensors : SensorConfig, optional
    cost : CostSpec
        Cost weights; its ``fall_angle`` is also the simulator's fall threshold.
    rate : float
        Loop rate [Hz].
    substeps : int
        RK4 steps per tick.
    record : bool
        Also return the trajectories (true state, estimate, command).

    Returns
    -------
    dict
        ``"cost"`` (B,), ``"fell"`` (B,); with ``record``: ``"t"`` (T,),
        ``"state"`` (B, T, 4), ``"theta_est"`` (B, T), ``"u"`` (B, T),
        ``"saturated"`` (B, T).
    """
    sim = Simulator(list(robots), controller, scenario=list(scenarios), sensors=sensors, rate=rate,
                    substeps=substeps, fall_angle=cost.fall_angle)
    B = sim.batch
    acc = RunCostAccumulator(cost, B, steps, sim.dt)
    if record:
        states = np.empty((B, steps, 4))
        th_e = np.empty((B, steps))
        us = np.empty((B, steps))
        sat = np.empty((B, steps), dtype=bool)
    for k in range(steps):
        meas = sim.measure()
        Y = sim.Y
        theta, x = Y[1].copy(), Y[0].copy()
        if record:
            states[:, k] = Y.T
            th_e[:, k] = meas.theta
        out = sim.advance(controller.step(meas))
        u = out.u.astype(float)
        acc.update(theta, u, x)
        if record:
            us[:, k] = u
            sat[:, k] = out.saturated
    res = {"cost": acc.costs(), "fell": acc.fell() | ~sim.alive}
    if record:
        res.update(t=np.arange(steps) / rate, state=states, theta_est=th_e, u=us, saturated=sat)
    return res
