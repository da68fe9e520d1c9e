"""The ensemble of plants a controller is tuned over.

The cost of a candidate is taken over several robots, not only the nominal
identified one, so that the tuned controller keeps a margin for what the
identification could not pin down and for what changes in use:

- ``ci`` / ``ci=N``: ``N`` (default 4) robots on the surface of the 95 %
  confidence ellipsoid of the identified parameters (antithetic pairs of
  directions, drawn with the tuning seed);
- ``mass=+50%``: the paper's added-mass test, chassis mass +50 % (the mass
  at the chassis centre of mass; ``mass=+50%@0.1`` puts it 0.1 m above the axle);
- ``Ku=±20%`` (or ``Ku=+-20%``): the torque constant -20 % and +20 %
  (battery voltage);
- ``q=0.9``: minimise the 0.9 quantile of the per-plant costs instead of the
  worst case (``q=1``, the default).

The nominal robot is always the first member.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from twsbr.errors import ParameterError
from twsbr.plant.params import RobotParams
from twsbr.tuning.modelfile import TuningModel
from twsbr.tuning.quantity import quantity

__all__ = ["RobustSpec", "Ensemble", "parse_robust", "build_ensemble", "DEFAULT_ROBUST"]

#: Default ``--robust`` specification.
DEFAULT_ROBUST = "mass=+50%,Ku=±20%,ci=4"


@dataclass(frozen=True)
class RobustSpec:
    """What the ensemble contains.

    Attributes
    ----------
    mass : tuple of float
        Relative chassis-mass increases (0.5 = +50 %).
    mass_height : float or None
        Height of the added mass above the axle [m]; None: at the centre of mass.
    ku : tuple of float
        Relative torque-constant changes (-0.2, 0.2).
    ci : int
        Robots sampled on the 95 % confidence ellipsoid.
    quantile : float
        Quantile of the per-plant costs minimised (1.0: worst case).
    """

    mass: tuple = (0.5,)
    mass_height: float | None = None
    ku: tuple = (-0.2, 0.2)
    ci: int = 4
    quantile: float = 1.0

    def __post_init__(self):
        if not 0.5 <= self.quantile <= 1.0:
            raise ParameterError(f"robust quantile must be in [0.5, 1], got {self.quantile}")
        if self.ci < 0 or self.ci > 256:
            raise ParameterError(f"ci samples must be in [0, 256], got {self.ci}")
        for m in self.mass:
            if not -0.5 < m <= 3.0:
                raise ParameterError(f"mass change {m:+.0%} out of range (-50 %, +300 %]")
        for k in self.ku:
            if not -0.8 < k <= 3.0:
                raise ParameterError(f"Ku change {k:+.0%} out of range (-80 %, +300 %]")

    def to_dict(self) -> dict:
        return {"mass": list(self.mass), "mass_height": self.mass_height, "ku": list(self.ku),
                "ci": self.ci, "quantile": self.quantile}

    @classmethod
    def from_dict(cls, d: dict) -> "RobustSpec":
        return cls(mass=tuple(d.get("mass", ())), mass_height=d.get("mass_height"), ku=tuple(d.get("ku", ())),
                   ci=int(d.get("ci", 0)), quantile=float(d.get("quantile", 1.0)))


def _percent(text: str, what: str) -> tuple[float, ...]:
    t = text.strip().replace(" ", "")
    sym = False
    for pm in ("±", "+-", "+/-"):
        if t.startswith(pm):
            t, sym = t[len(pm):], True
            break
    try:
        v = quantity(t, {"%": 0.01})
    except ValueError:
        raise ParameterError(f"--robust {what}={text!r}: expected a finite change like +50% or ±20%") from None
    return (-abs(v), abs(v)) if sym else (v,)


def parse_robust(text: str | None) -> RobustSpec:
    """Parse a ``--robust`` specification, e.g. ``"mass=+50%,Ku=±20%,ci"``.

    ``None`` gives :data:`DEFAULT_ROBUST`; ``"none"`` gives the nominal robot only.
    """
    text = DEFAULT_ROBUST if text is None else text.strip()
    if text.lower() in ("", "none", "nominal"):
        return RobustSpec(mass=(), ku=(), ci=0)
    mass: list = []
    ku: list = []
    ci = 0
    q = 1.0
    height = None
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        key, _, value = part.partition("=")
        key = key.strip().lower()
        if key == "mass":
            if not value:
                raise ParameterError("--robust mass needs a change, e.g. mass=+50%")
            if "@" in value:
                value, h = value.split("@", 1)
                try:
                    height = float(h)
                except ValueError:
                    raise ParameterError(f"--robust mass height {h!r} is not a number") from None
            mass.extend(_percent(value, "mass"))
        elif key == "ku":
            if not value:
                raise ParameterError("--robust Ku needs a change, e.g. Ku=±20%")
            ku.extend(_percent(value, "Ku"))
        elif key == "ci":
            try:
                ci = int(value) if value else 4
            except ValueError:
                raise ParameterError(f"--robust ci={value!r}: expected a number of samples") from None
        elif key in ("q", "quantile"):
            try:
                q = float(value)
            except ValueError:
                raise ParameterError(f"--robust q={value!r}: expected a quantile in [0.5, 1]") from None
        elif key in ("worst",):
            q = 1.0
        else:
            raise ParameterError(f"--robust: unknown item {key!r} (mass=, Ku=, ci[=N], q=)")
    return RobustSpec(mass=tuple(mass), mass_height=height, ku=tuple(ku), ci=ci, quantile=q)


@dataclass(frozen=True)
class Ensemble:
    """Plants of the ensemble, nominal first.

    Attributes
    ----------
    labels : tuple of str
    params : tuple of RobotParams
    spec : RobustSpec
    """

    labels: tuple
    params: tuple
    spec: RobustSpec

    def __len__(self) -> int:
        return len(self.params)

    def to_dict(self) -> dict:
        return {"spec": self.spec.to_dict(),
                "plants": [{"label": lab, "params": p.to_dict()} for lab, p in zip(self.labels, self.params)]}

    @classmethod
    def from_dict(cls, d: dict) -> "Ensemble":
        plants = d["plants"]
        return cls(labels=tuple(p["label"] for p in plants),
                   params=tuple(RobotParams.from_dict(p["params"]) for p in plants),
                   spec=RobustSpec.from_dict(d["spec"]))


def _valid(values: dict) -> dict:
    out = dict(values)
    for name in ("l", "Jc", "mu0", "mu1", "dead", "coulomb", "Jw"):
        if name in out:
            out[name] = max(out[name], 0.0)
    if "Ku" in out:
        out["Ku"] = max(out["Ku"], 1e-9)
    if "dead" in out:
        out["dead"] = min(out["dead"], 200.0)
    return out


def _ci_samples(model: TuningModel, n: int, rng: np.random.Generator) -> list[tuple[str, RobotParams]]:
    k = len(model.names)
    if n == 0 or k == 0 or not np.any(model.cov):
        return []
    radius = math.sqrt(chi2.ppf(0.95, k))
    w, v = np.linalg.eigh(model.cov)
    root = v * np.sqrt(np.maximum(w, 0.0))
    base = model.params.to_dict()
    out = []
    dirs = []
    for i in range((n + 1) // 2):
        d = rng.standard_normal(k)
        d /= np.linalg.norm(d) or 1.0
        dirs += [d, -d]
    for i, d in enumerate(dirs[:n]):
        delta = root @ (radius * d)
        vals = dict(base)
        for j, name in enumerate(model.names):
            vals[name] = base[name] + float(delta[j])
        out.append((f"ci95#{i}", RobotParams.from_dict(_valid(vals))))
    return out


def build_ensemble(model: TuningModel, spec: RobustSpec, *, seed: int = 1) -> Ensemble:
    """The plants for a model and a robustness specification.

    Parameters
    ----------
    model : TuningModel
    spec : RobustSpec
    seed : int
        Seed of the confidence-region directions (deterministic).

    Returns
    -------
    Ensemble
        Nominal, added masses, Ku changes, then the confidence-region samples.
    """
    p = model.params
    labels = ["nominal"]
    plants = [p]
    for dm in spec.mass:
        labels.append(f"mass{dm:+.0%}")
        plants.append(p.with_added_mass(dm * p.m, height=spec.mass_height) if dm >= 0
                      else p.replace(m=p.m * (1 + dm)))
    for dk in spec.ku:
        labels.append(f"Ku{dk:+.0%}")
        plants.append(p.replace(Ku=p.Ku * (1 + dk)))
    rng = np.random.default_rng([int(seed), 0x7E5B])
    for lab, q in _ci_samples(model, spec.ci, rng):
        labels.append(lab)
        plants.append(q)
    return Ensemble(labels=tuple(labels), params=tuple(plants), spec=spec)
