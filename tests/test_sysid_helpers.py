"""Shared helpers of the identification tests: simulated closed-loop logs with known truth.

The logs come from the batch simulator :func:`twsbr.plant.simulate.simulate`
(nonlinear plant, realistic MPU-6050/encoder sensor model, complementary
filter) under a stabilising controller with excitation added, and many seeds
run in one batched call.
"""

from __future__ import annotations

import numpy as np

from twsbr.datasets.excitation import multisine, prbs
from twsbr.plant import RobotParams
from twsbr.plant.baselines import LQR, PDWheel
from twsbr.plant.scenario import Scenario
from twsbr.plant.simulate import simulate

__all__ = ["SUBSTEPS", "TRUTH_NAMES", "draw_params", "excitation", "simulate_logs"]

#: The parameters identification estimates.
TRUTH_NAMES = ("l", "Jc", "Ku", "mu0", "mu1", "dead", "coulomb")


def draw_params(rng, *, dead: bool = True, base: RobotParams | None = None, spread=(0.1, 0.25)) -> RobotParams:
    """Parameters drawn away from the defaults: each identifiable one off by +/-10..25 %."""
    base = base or RobotParams()
    out = {}
    for name in TRUTH_NAMES:
        sign = rng.choice([-1.0, 1.0])
        out[name] = getattr(base, name) * (1.0 + sign * rng.uniform(*spread))
    if not dead:
        out["dead"] = 0.0
    return base.replace(**out)


def excitation(kind: str, n: int, *, rate: float = 200.0, amp: int = 40, seed: int = 1) -> np.ndarray:
    """PRBS (bits of 4 ticks) or a multisine (0.1-15 Hz, 10 s period) of ``n`` ticks [counts]."""
    if kind == "prbs":
        return prbs(n, amp=amp, hold=4, order=10, seed=seed).astype(float)
    if kind == "multisine":
        one = multisine(int(10 * rate), rate=rate, amp=amp, fmin=0.1, fmax=15.0)
        return np.resize(one, n).astype(float)
    raise ValueError(kind)


#: RK4 steps per tick of the simulated "truth" (the bundled datasets were made with 2, as the
#: identification's predictor integrates; the simulator's own default is 1).
SUBSTEPS = 2


def simulate_logs(params, *, duration: float = 60.0, kind: str = "prbs", controller: str = "pd", seed: int = 0,
                  rate: float = 200.0, amp: int = 40, truth: bool = True, substeps: int | None = None):
    """Closed-loop logs (raw columns included) of a batch of robots, one simulator call.

    Parameters
    ----------
    params : list of RobotParams
    duration : float
        Log length [s].
    kind : str
        Excitation, ``"prbs"`` or ``"multisine"``.
    controller : str
        ``"pd"`` (PD with wheel-speed path) or ``"lqr"`` (designed on the default robot).
    seed : int
        Base seed of the sensor noise (element i gets ``seed + i``).
    substeps : int, optional
        RK4 steps per tick of the simulation (default :data:`SUBSTEPS`).

    Returns
    -------
    list of pandas.DataFrame
        Canonical log tables; ``attrs["robot"]`` holds the true parameters.
    """
    n = int(round(duration * rate))
    exc = excitation(kind, n, rate=rate, amp=amp, seed=1 + seed % 7)
    ctrl = PDWheel() if controller == "pd" else LQR.design(RobotParams(), rate=rate)
    scen = [Scenario(tilt=0.01, seed=seed + i) for i in range(len(params))]
    res = simulate(list(params), ctrl, scenario=scen, excitation=exc, rate=rate, record_raw=True,
                   substeps=SUBSTEPS if substeps is None else int(substeps))
    return [res.to_log_table(i, truth=truth) for i in range(len(params))]
