"""Lockstep simulation of a batch of controllers on the identified *linear* model.

The fast model of the global search: ``s_{k+1} = A s_k + B u_k`` (zero-order
hold at the loop rate) per batch element, with the controller seeing the
exact state (no sensor model, no dead zone or friction) and its command
rounded and saturated like the firmware's PWM. It drives any
:class:`~twsbr.plant.control.Controller`, so the same controller objects
run here and in the nonlinear simulator.
"""

from __future__ import annotations

import numpy as np

from twsbr.plant.actuator import quantize_pwm
from twsbr.plant.control import Controller, Measurements
from twsbr.plant.linear import linearize
from twsbr.tuning.cost import CostSpec, RunCostAccumulator

__all__ = ["LinearBatch", "linear_batch", "simulate_linear"]


class LinearBatch:
    """Discrete linear models for a batch: ``A`` (B, 4, 4), ``Bu`` (B, 4).

    Parameters
    ----------
    A : ndarray, shape (B, 4, 4)
    Bu : ndarray, shape (B, 4)
    dt : float
    """

    def __init__(self, A: np.ndarray, Bu: np.ndarray, dt: float):
        self.A = np.asarray(A, dtype=float)
        self.Bu = np.asarray(Bu, dtype=float)
        self.dt = float(dt)

    def __len__(self) -> int:
        return len(self.A)


def linear_batch(params_list, *, rate: float = 200.0, nominal=None) -> LinearBatch:
    """Linear models of a list of robots (one per batch element).

    Parameters
    ----------
    params_list : sequence of RobotParams
    rate : float
        Loop rate [Hz].
    nominal : LinearModel, optional
        If given, used for every element whose parameters equal the first
        element's (the identified linear model of the model file).
    """
    cache: dict = {}
    As, Bs = [], []
    for p in params_list:
        key = tuple(p.to_dict().values())
        if key not in cache:
            lm = linearize(p, rate=rate)
            cache[key] = (lm.A, lm.B[:, 0])
        As.append(cache[key][0])
        Bs.append(cache[key][1])
    if nominal is not None:
        first = tuple(params_list[0].to_dict().values())
        for i, p in enumerate(params_list):
            if tuple(p.to_dict().values()) == first:
                As[i], Bs[i] = nominal.A, nominal.B[:, 0]
    return LinearBatch(np.stack(As), np.stack(Bs), 1.0 / rate)


def simulate_linear(controller: Controller, plants: LinearBatch, s0: np.ndarray, steps: int, *,
                    cost: CostSpec | None = None, record: bool = False):
    """Run a batch of closed loops on linear models in lockstep.

    Parameters
    ----------
    controller : Controller
        Vectorized over the batch (reset here).
    plants : LinearBatch
        ``B`` models.
    s0 : ndarray, shape (B, 4)
        Initial states ``[x, theta, v, omega]``.
    steps : int
        Ticks to simulate.
    cost : CostSpec, optional
        If given, the per-run costs are accumulated.
    record : bool
        Also return the trajectories.

    Returns
    -------
    dict
        ``"cost"`` (B,) and ``"fell"`` (B,) if ``cost`` was given; ``"t"`` (T,),
        ``"state"`` (B, T, 4), ``"u"`` (B, T) if ``record``.
    """
    B = len(plants)
    s = np.array(s0, dtype=float).reshape(B, 4)
    dt = plants.dt
    controller.reset(B)
    zeros3 = np.zeros((B, 3), dtype=np.int64)
    zeros = np.zeros(B, dtype=np.int64)
    acc = RunCostAccumulator(cost, B, steps, dt) if cost is not None else None
    if record:
        states = np.empty((B, steps, 4))
        us = np.empty((B, steps))
    AT = np.ascontiguousarray(np.transpose(plants.A, (0, 2, 1)))
    for k in range(steps):
        meas = Measurements(theta=s[:, 1].copy(), omega=s[:, 3].copy(), speed=s[:, 2].copy(), x=s[:, 0].copy(),
                            accel_raw=zeros3, gyro_raw=zeros3, enc=zeros, dt=dt)
        u = quantize_pwm(controller.step(meas)).astype(float)
        if acc is not None:
            acc.update(s[:, 1], u, s[:, 0])
        if record:
            states[:, k] = s
            us[:, k] = u
        s = np.einsum("bi,bij->bj", s, AT) + plants.Bu * u[:, None]
        # A diverged run stays diverged (and counts as a fall), without overflow warnings.
        s = np.clip(np.nan_to_num(s, nan=1e3), -1e3, 1e3)
    out: dict = {}
    if acc is not None:
        out["cost"] = acc.costs()
        out["fell"] = acc.fell()
    if record:
        out.update(t=np.arange(steps) * dt, state=states, u=us)
    return out
