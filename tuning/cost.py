"""The tuning cost: weighted ITAE/ISE of the tilt, effort and chattering, with hard constraints.

For one simulated run of ``T`` ticks at period ``dt`` (tilt ``theta_k``,
applied PWM ``u_k``, wheel-centre position ``x_k``)::

    J = w_itae * sum(t_k |theta_k|) dt  +  w_ise * sum(theta_k^2) dt
      + w_effort * sum((u_k / 255)^2) dt  +  w_chatter * sum(|u_k - u_{k-1}| / 255)
      + w_x * sum(x_k^2) dt  +  w_band * T_band * (fraction of ticks t_k >= t_band with |theta_k| > band)
      + w_settle * T_band * (fraction of the ticks t_k >= t_band up to the last one with |theta_k| > band)

All terms are divided by the horizon ``T dt`` (time averages; the chattering
term is the command's total variation per second) so that weights mean the
same for any horizon. Hard constraints are penalties far above any feasible cost:

- **fall** (``|theta| > fall_angle`` at any tick): ``FALL_PENALTY * (1 + remaining fraction
  of the horizon)``, so that falling later is still better than falling early;
- **saturation**: fraction of ticks with ``|u| >= 255`` above ``max_saturation``:
  ``SAT_PENALTY * excess``.

The band term is the settling target (within +/-0.01 rad after 1 s, and
staying there) as a cost: a controller that keeps a small limit cycle around
upright (the dead zone and the Coulomb friction make one) pays for the time
it spends outside the band. The settle term measures the target itself: the
time from ``t_band`` until the run enters the band for good (one late
excursion -- a dead-zone crossing of the position loop at 20 s -- costs the
whole 19 s, where the band term charges the few ticks outside). The tuner's
30 s verification uses the settle term (see ``twsbr.tuning.tuner``); the
search's default weight is 0.

The per-plant cost is the mean over the scenarios (and noise seeds); the
ensemble cost is the worst case or a high quantile over the plants
(:attr:`CostSpec.quantile`, from the ``--robust`` option), plus
:attr:`CostSpec.w_nominal` times the nominal plant's own cost (the settling
target is the nominal robot's; the worst plant alone does not rank
candidates on it).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from twsbr.errors import ParameterError

__all__ = ["CostSpec", "RunCostAccumulator", "aggregate", "FALL_PENALTY", "SAT_PENALTY"]

#: Penalty of a fall (plus the same again times the fraction of the horizon left).
FALL_PENALTY = 1000.0
#: Penalty per unit of saturation fraction above the bound.
SAT_PENALTY = 100.0


@dataclass(frozen=True)
class CostSpec:
    """Weights and constraints of the tuning cost.

    Attributes
    ----------
    w_itae : float
        Weight of the time-weighted absolute tilt [1/(rad s)].
    w_ise : float
        Weight of the squared tilt [1/rad^2].
    w_effort : float
        Weight of the squared normalised command.
    w_chatter : float
        Weight of the total variation of the normalised command per second [s].
    w_x : float
        Weight of the squared wheel-centre position [1/m^2] (keeps the robot in place).
    w_band : float
        Weight of the time spent outside the settling band after ``t_band``.
    w_settle : float
        Weight of the time from ``t_band`` to the last tick outside the band
        (the settling time beyond the target, as a fraction of the horizon after ``t_band``).
    band : float
        Settling band [rad].
    t_band : float
        Time from which the band is enforced [s] (the settling-time target).
    fall_angle : float
        Tilt beyond which a run counts as a fall [rad].
    max_saturation : float
        Largest allowed fraction of ticks at full command.
    quantile : float
        Quantile of the per-plant costs (1.0: worst case).
    w_nominal : float
        Weight of the nominal plant's own cost added to the ensemble cost
        (the settling target is a nominal-plant target; the worst plant alone
        does not rank candidates on it).
    """

    w_itae: float = 20.0
    w_ise: float = 100.0
    w_effort: float = 0.2
    w_chatter: float = 0.002
    w_x: float = 1.0
    w_band: float = 2.0
    w_settle: float = 0.0
    band: float = 0.01
    t_band: float = 1.0
    fall_angle: float = 0.6
    max_saturation: float = 0.05
    quantile: float = 1.0
    w_nominal: float = 1.0

    def __post_init__(self):
        for f in fields(self):
            v = float(getattr(self, f.name))
            if not np.isfinite(v) or v < 0:
                raise ParameterError(f"cost {f.name} must be finite and >= 0, got {v}")
            object.__setattr__(self, f.name, v)
        if not 0 < self.band < 0.5:
            raise ParameterError("band must be in (0, 0.5) rad")
        if not 0 < self.fall_angle < 1.5:
            raise ParameterError("fall_angle must be in (0, 1.5) rad")
        if not 0.5 <= self.quantile <= 1.0:
            raise ParameterError("quantile must be in [0.5, 1]")
        if self.max_saturation > 1:
            raise ParameterError("max_saturation is a fraction in [0, 1]")

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> "CostSpec":
        names = {f.name for f in fields(cls)}
        bad = set(d) - names
        if bad:
            raise ParameterError(f"unknown cost setting(s): {', '.join(sorted(bad))}")
        return cls(**d)


class RunCostAccumulator:
    """Accumulates the cost of a batch of runs tick by tick (no stored trajectories).

    Parameters
    ----------
    spec : CostSpec
    batch : int
        Runs ``B``.
    steps : int
        Ticks ``T`` of the horizon.
    dt : float
        Tick period [s].
    """

    def __init__(self, spec: CostSpec, batch: int, steps: int, dt: float):
        self.spec = spec
        self.steps = int(steps)
        self.dt = float(dt)
        self.k = 0
        self.itae = np.zeros(batch)
        self.ise = np.zeros(batch)
        self.effort = np.zeros(batch)
        self.chatter = np.zeros(batch)
        self.xsq = np.zeros(batch)
        self.sat = np.zeros(batch)
        self.out_band = np.zeros(batch)
        self.last_out = np.full(batch, -1, dtype=np.int64)
        self.k_band = int(np.ceil(spec.t_band / self.dt - 1e-9))
        self.fall_tick = np.full(batch, -1, dtype=np.int64)
        self.u_prev = None

    def update(self, theta: np.ndarray, u: np.ndarray, x: np.ndarray) -> None:
        """Add one tick: true tilt [rad], applied PWM [counts], position [m], all (B,)."""
        t = self.k * self.dt
        a = np.abs(theta)
        self.itae += t * a
        self.ise += theta * theta
        un = u / 255.0
        self.effort += un * un
        if self.u_prev is not None:
            self.chatter += np.abs(un - self.u_prev)
        self.u_prev = un
        self.xsq += x * x
        self.sat += np.abs(u) >= 255.0
        if self.k >= self.k_band:
            out = ~(a <= self.spec.band)
            self.out_band += out
            self.last_out[out] = self.k
        newly = (self.fall_tick < 0) & ~(a <= self.spec.fall_angle)  # NaN counts as a fall
        self.fall_tick[newly] = self.k
        self.k += 1

    def costs(self) -> np.ndarray:
        """Cost of every run, shape (B,) (penalties included)."""
        s = self.spec
        horizon = max(self.k, 1) * self.dt
        T = max(self.k, 1)
        j = (s.w_itae * self.itae * self.dt / horizon + s.w_ise * self.ise / T
             + s.w_effort * self.effort / T + s.w_chatter * self.chatter / horizon
             + s.w_x * self.xsq / T
             + s.w_band * self.out_band / max(T - self.k_band, 1)
             + s.w_settle * np.where(self.last_out >= 0, self.last_out - self.k_band + 1, 0) / max(T - self.k_band, 1))
        j = np.where(np.isfinite(j), j, 0.0)
        fell = self.fall_tick >= 0
        remaining = np.where(fell, 1.0 - self.fall_tick / T, 0.0)
        j = j + fell * FALL_PENALTY * (1.0 + remaining)
        excess = np.maximum(self.sat / T - s.max_saturation, 0.0)
        return j + SAT_PENALTY * excess

    def fell(self) -> np.ndarray:
        """Which runs fell, shape (B,) bool."""
        return self.fall_tick >= 0


def aggregate(run_costs: np.ndarray, quantile: float = 1.0, w_nominal: float = 0.0) -> np.ndarray:
    """Ensemble cost of each candidate.

    Parameters
    ----------
    run_costs : ndarray, shape (P, E, S)
        Cost of every candidate x plant x scenario run.
    quantile : float
        Quantile over the plants of the per-plant mean over scenarios (1: max).
    w_nominal : float
        Weight of the nominal plant's (plant 0's) mean cost added to it.

    Returns
    -------
    ndarray, shape (P,)
    """
    per_plant = run_costs.mean(axis=2)
    if quantile >= 1.0:
        ens = per_plant.max(axis=1)
    else:
        ens = np.quantile(per_plant, quantile, axis=1, method="higher")
    return ens + w_nominal * per_plant[:, 0] if w_nominal else ens
