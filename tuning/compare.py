"""Comparison of the tuned FLC with the baselines on the identified nonlinear model.

Controllers (all on the full nonlinear loop: saturation, dead zone, Coulomb
friction, sensor models and complementary filter, 200 Hz ZOH, integer PWM):

- ``pid``, ``leadlag``: the paper's PID and lead-lag (:mod:`twsbr.plant.baselines`);
- ``paper_flc``: the paper's hand-tuned FLC (floating point, exact FIS);
- ``lqr``: an LQR on the identified linear model (with dead-zone compensation);
- ``best_pd``: the best PD found by the same optimizer, cost, ensemble and scenarios;
- ``tuned_flc``: the tuned FLC as the firmware runs it (compiled table,
  bit-exact fixed-point arithmetic, :class:`twsbr.fuzzy.controllers.LutController`).

Conditions: ``nominal`` (the identified robot), ``added_mass`` (chassis
mass +50 %, the paper's robustness test), ``Ku-20%`` and ``Ku+20%``
(battery voltage), each released at 0.1 rad and run for the paper's 30 s.
The largest recoverable initial tilt of the best PD and of the tuned FLC is
found by a scan (both in one batch).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from twsbr.fuzzy.controllers import FuzzyController, LutController
from twsbr.fuzzy.presets import preset
from twsbr.plant.baselines import LQR, make_baseline
from twsbr.plant.control import ControllerBank
from twsbr.plant.metrics import tilt_metrics
from twsbr.plant.scenario import Scenario as PlantScenario
from twsbr.plant.simulate import simulate
from twsbr.tuning.population import PDBank

__all__ = ["Comparison", "compare", "CONTROLLERS", "CONDITIONS", "recovery_limit", "REPORTED_METRICS"]

#: Controllers of the comparison, in table order.
CONTROLLERS = ("pid", "leadlag", "paper_flc", "lqr", "best_pd", "tuned_flc")
#: Labels of the controllers.
LABELS = {"pid": "paper PID", "leadlag": "paper lead-lag", "paper_flc": "paper FLC (hand-tuned)",
          "lqr": "LQR", "best_pd": "best PD (same search)", "tuned_flc": "tuned FLC (fixed point)"}
#: Conditions of the comparison.
CONDITIONS = ("nominal", "added_mass", "Ku-20%", "Ku+20%")
#: Metrics kept per run.
REPORTED_METRICS = ("settling_time", "overshoot", "max_abs_u", "rms_u", "saturation_fraction", "sum_abs_du",
                    "itae", "ise", "max_abs_x", "fell", "stabilised", "drifting")


@dataclass(frozen=True)
class Comparison:
    """Metrics of every controller under every condition.

    Attributes
    ----------
    metrics : dict
        ``metrics[controller][condition]`` -> dict of :data:`REPORTED_METRICS`.
    recovery : dict
        Largest recoverable initial tilt [rad] of ``best_pd`` and ``tuned_flc``.
    tilt : float
        Initial tilt of the runs [rad].
    duration : float
        Length of the runs [s].
    added_mass : float
        Relative chassis-mass increase of ``added_mass``.
    traces : dict
        ``traces[controller][condition]`` -> dict of ``t``, ``theta``, ``omega``,
        ``u`` arrays (for the plots; not serialized).
    """

    metrics: dict
    recovery: dict
    tilt: float
    duration: float
    added_mass: float
    traces: dict = field(default_factory=dict, compare=False, repr=False)

    def to_dict(self) -> dict:
        return {"metrics": self.metrics, "recovery": self.recovery, "tilt": self.tilt, "duration": self.duration,
                "added_mass": self.added_mass, "labels": {k: LABELS[k] for k in self.metrics}}

    @classmethod
    def from_dict(cls, d: dict) -> "Comparison":
        return cls(metrics=d["metrics"], recovery=d["recovery"], tilt=float(d["tilt"]),
                   duration=float(d["duration"]), added_mass=float(d["added_mass"]))

    def table(self) -> list[dict]:
        """Rows ``{controller, condition, settling_time, overshoot, rms_u, max_abs_u, ...}``."""
        rows = []
        for c, per in self.metrics.items():
            for cond, m in per.items():
                rows.append({"controller": c, "label": LABELS.get(c, c), "condition": cond, **m})
        return rows


def _pd_controller(pd: dict) -> PDBank:
    return PDBank(Kp=[pd["Kp"]], Kd=[pd["Kd"]], Kv=[pd["Kv"]], Kx=[pd["Kx"]], tau=[pd["tau"]])


def _robots(params, added_mass: float):
    return {
        "nominal": params,
        "added_mass": params.with_added_mass(added_mass * params.m),
        "Ku-20%": params.replace(Ku=params.Ku * 0.8),
        "Ku+20%": params.replace(Ku=params.Ku * 1.2),
    }


def _controllers(result, params):
    return {
        "pid": make_baseline("pid"),
        "leadlag": make_baseline("leadlag"),
        "paper_flc": FuzzyController(preset("paper")),
        "lqr": LQR.design(params),
        "best_pd": _pd_controller(result.pd.parameters),
        "tuned_flc": LutController(result.program),
    }


def compare(result, model, *, tilt: float = 0.1, duration: float = 30.0, added_mass: float = 0.5,
            seed: int = 1, controllers=CONTROLLERS, recovery: bool = True) -> Comparison:
    """Run the comparison.

    Parameters
    ----------
    result : TuneResult
    model : TuningModel
        The identified model (its nominal robot and sensors).
    tilt : float
        Initial tilt [rad].
    duration : float
        Run length [s].
    added_mass : float
        Relative chassis-mass increase of the added-mass condition.
    seed : int
        Sensor-noise seed (the same for every controller).
    controllers : sequence of str
        Subset of :data:`CONTROLLERS`.
    recovery : bool
        Also scan the largest recoverable tilt of the best PD and the tuned FLC.

    Returns
    -------
    Comparison
    """
    params = model.params
    robots = _robots(params, added_mass)
    ctrls = _controllers(result, params)
    names = [c for c in CONTROLLERS if c in controllers]
    conds = list(CONDITIONS)
    # One batch: controllers x conditions, each controller on its own block.
    bank = ControllerBank([ctrls[c] for c in names], sizes=[len(conds)] * len(names))
    rob = [robots[k] for _ in names for k in conds]
    scen = [PlantScenario(tilt=tilt, seed=int(seed) * 1000 + i) for _ in names for i in range(len(conds))]
    res = simulate(rob, bank, scenario=scen, duration=duration, sensors=model.sensors)
    st = res.states
    m = tilt_metrics(res.t, st[:, :, 1], res.u, x=st[:, :, 0], v=st[:, :, 2], fell=res.fell,
                     fall_time=res.fall_time)
    metrics: dict = {}
    traces: dict = {}
    step = max(1, int(round(0.01 * res.rate)))  # plots at 100 Hz
    for a, c in enumerate(names):
        metrics[c] = {}
        traces[c] = {}
        for b, cond in enumerate(conds):
            i = a * len(conds) + b
            row = m.row(i)
            metrics[c][cond] = {k: row[k] for k in REPORTED_METRICS}
            traces[c][cond] = {"t": res.t[::step], "theta": st[i, ::step, 1], "omega": st[i, ::step, 3],
                               "u": res.u[i, ::step].astype(float)}
    rec = {}
    if recovery and "best_pd" in names and "tuned_flc" in names:
        rec = recovery_limit({"best_pd": ctrls["best_pd"], "tuned_flc": LutController(result.program)}, params,
                             model.sensors, seed=seed)
    return Comparison(metrics=metrics, recovery=rec, tilt=float(tilt), duration=float(duration),
                      added_mass=float(added_mass), traces=traces)


def recovery_limit(controllers: dict, params, sensors, *, tilts=None, duration: float = 10.0,
                   seed: int = 1) -> dict:
    """Largest initial tilt each controller recovers from (no fall, settled in +/-0.01 rad at the end).

    Parameters
    ----------
    controllers : dict of name -> Controller
    params : RobotParams
    sensors : SensorConfig
    tilts : array_like, optional
        Tilts scanned [rad] (default 0.05 to 0.75 rad in 0.025 steps).
    duration : float
        Run length [s].

    Returns
    -------
    dict
        ``name -> {"max_tilt": float, "tilts": [...], "recovered": [...]}``.
    """
    tilts = np.round(np.arange(0.05, 0.7501, 0.025), 6) if tilts is None else np.asarray(tilts, dtype=float)
    names = list(controllers)
    bank = ControllerBank([controllers[n] for n in names], sizes=[len(tilts)] * len(names))
    scen = [PlantScenario(tilt=float(t), seed=int(seed) * 1000 + 77) for _ in names for t in tilts]
    res = simulate(params, bank, scenario=scen, duration=duration, sensors=sensors)
    st = res.states
    m = tilt_metrics(res.t, st[:, :, 1], res.u, fell=res.fell, fall_time=res.fall_time)
    out = {}
    for a, n in enumerate(names):
        ok = m.stabilised[a * len(tilts):(a + 1) * len(tilts)]
        # The largest tilt below which every scanned tilt is recovered.
        bad = np.flatnonzero(~ok)
        k = int(bad[0]) if bad.size else len(tilts)
        out[n] = {"max_tilt": float(tilts[k - 1]) if k > 0 else 0.0, "tilts": tilts.tolist(),
                  "recovered": ok.tolist()}
    return out
