"""Test scenarios a candidate controller is scored on: initial tilts, pushes, noise seeds.

A scenario is an initial condition of the closed loop (the robot is released
at rest at a tilt, or standing upright and pushed), plus the seed of the
sensor noise. The ``--scenarios`` option of ``twsbr tune`` is a comma
separated list of items::

    tilt=0.1            release at 0.1 rad (also "tilt=6deg")
    push=0.08           upright and at rest, then an impulsive horizontal push of
                        0.08 N s at the chassis centre of mass at t = 0
    tilt=0.1@-0.5       a tilt with an initial tilt rate [rad/s]
    noise=2             every scenario is run with 2 sensor-noise seeds

Each ``tilt=``/``push=`` item is one scenario; ``noise=K`` multiplies them by
``K`` noise seeds (default 1: one seed per scenario).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from twsbr.errors import ParameterError
from twsbr.plant.params import RobotParams
from twsbr.tuning.quantity import quantity

__all__ = ["Scenario", "parse_scenarios", "initial_states", "push_velocity", "DEFAULT_SCENARIOS"]

#: Default search scenarios: a small and a large initial tilt, and a push, each with two
#: sensor-noise seeds. The push makes the robot roll and the position loop bring it back within
#: the horizon, so the command crosses the motors' dead zone, which a controller without
#: dead-zone compensation does with a tilt spike (seen otherwise only in long runs). Two noise
#: seeds, not one: with one, the search fits that one noise realisation (a point that wins on it
#: can be worse on any other, more so in the FLC's 19 dimensions than in the PD's 5); measured
#: in docs/tuning.md.
DEFAULT_SCENARIOS = "tilt=0.1,tilt=0.3,push=0.1,noise=2"


@dataclass(frozen=True)
class Scenario:
    """One initial condition of the closed loop.

    Attributes
    ----------
    kind : {"tilt", "push"}
        Released at a tilt, or pushed while upright.
    value : float
        Initial tilt [rad] for ``"tilt"``; horizontal impulse at the chassis
        centre of mass [N s] for ``"push"``.
    omega0 : float
        Initial tilt rate [rad/s] (``"tilt"`` only).
    noise_seed : int
        Index of the sensor-noise realisation (combined with the tuning seed).
    """

    kind: str
    value: float
    omega0: float = 0.0
    noise_seed: int = 0

    def __post_init__(self):
        if self.kind not in ("tilt", "push"):
            raise ParameterError(f"unknown scenario kind {self.kind!r} (tilt or push)")
        if not math.isfinite(self.value) or not math.isfinite(self.omega0):
            raise ParameterError("scenario values must be finite")
        if self.kind == "tilt" and abs(self.value) >= 1.2:
            raise ParameterError(f"initial tilt {self.value} rad is not a recoverable start (|tilt| < 1.2 rad)")

    @property
    def label(self) -> str:
        """Short text label, e.g. ``"tilt=0.1"``."""
        if self.kind == "tilt":
            s = f"tilt={self.value:g}"
            if self.omega0:
                s += f"@{self.omega0:g}"
        else:
            s = f"push={self.value:g}"
        return s + (f"#{self.noise_seed}" if self.noise_seed else "")

    def to_dict(self) -> dict:
        return {"kind": self.kind, "value": self.value, "omega0": self.omega0, "noise_seed": self.noise_seed}

    @classmethod
    def from_dict(cls, data: dict) -> "Scenario":
        return cls(
            kind=str(data["kind"]),
            value=float(data["value"]),
            omega0=float(data.get("omega0", 0.0)),
            noise_seed=int(data.get("noise_seed", 0)),
        )


def _number(text: str, what: str) -> float:
    try:
        return quantity(text, {"deg": math.pi / 180.0, "rad": 1.0})
    except ValueError:
        raise ParameterError(f"scenario {what}: {text.strip()!r} is not a finite number") from None


def parse_scenarios(text: str | None) -> tuple[Scenario, ...]:
    """Parse a ``--scenarios`` specification.

    Parameters
    ----------
    text : str or None
        E.g. ``"tilt=0.1,tilt=0.3,push=0.08,noise=2"``; ``None`` or empty gives
        :data:`DEFAULT_SCENARIOS`.

    Returns
    -------
    tuple of Scenario
        In the order given, each repeated for every noise seed (seed-major
        inner loop: ``s0#0, s0#1, s1#0, ...``).

    Raises
    ------
    ParameterError
        On an unknown key, a bad number or no scenario at all.
    """
    text = (text or "").strip() or DEFAULT_SCENARIOS
    base: list[tuple[str, float, float]] = []
    n_noise = 1
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        if "=" not in part:
            raise ParameterError(f"scenario {part!r}: expected tilt=RAD, push=NS or noise=K")
        key, value = (s.strip() for s in part.split("=", 1))
        key = key.lower()
        if key == "tilt":
            if "@" in value:
                a, b = value.split("@", 1)
                base.append(("tilt", _number(a, "tilt"), _number(b, "tilt rate")))
            else:
                base.append(("tilt", _number(value, "tilt"), 0.0))
        elif key == "push":
            base.append(("push", _number(value, "push"), 0.0))
        elif key in ("noise", "seeds"):
            try:
                n_noise = int(value)
            except ValueError:
                raise ParameterError(f"scenario noise={value!r}: expected an integer number of seeds") from None
            if not 1 <= n_noise <= 64:
                raise ParameterError(f"scenario noise={n_noise}: between 1 and 64 seeds")
        else:
            raise ParameterError(f"unknown scenario {key!r} (tilt=RAD, push=NS, noise=K)")
    if not base:
        raise ParameterError(f"no scenario in {text!r} (give e.g. tilt=0.1,tilt=0.3)")
    return tuple(Scenario(kind, v, w, k) for kind, v, w in base for k in range(n_noise))


def push_velocity(params: RobotParams, impulse: float) -> tuple[float, float]:
    """Velocity jump of the upright robot under a horizontal impulse at the chassis centre of mass.

    A force F at the point ``(x + l sin(theta), l cos(theta))`` has the
    generalised forces ``(F, F l cos(theta))``; an impulse J at theta = 0
    changes the velocities by ``M^-1 (J, J l)`` with the mass matrix
    ``[[a11, a12], [a12, a22]]``.

    Returns
    -------
    dv, domega : float
        [m/s], [rad/s].
    """
    a11, a12, a22 = params.a11, params.a12, params.a22
    det = a11 * a22 - a12 * a12
    f1, f2 = impulse, impulse * params.l
    return (a22 * f1 - a12 * f2) / det, (a11 * f2 - a12 * f1) / det


def initial_states(scenarios, params_list) -> np.ndarray:
    """Initial states for every (plant, scenario) pair.

    Parameters
    ----------
    scenarios : sequence of Scenario, length S
    params_list : sequence of RobotParams, length E

    Returns
    -------
    ndarray, shape (E, S, 4)
        ``[x, theta, v, omega]`` at t = 0.
    """
    out = np.zeros((len(params_list), len(scenarios), 4))
    for i, p in enumerate(params_list):
        for j, sc in enumerate(scenarios):
            if sc.kind == "tilt":
                out[i, j, 1] = sc.value
                out[i, j, 3] = sc.omega0
            else:
                dv, dw = push_velocity(p, sc.value)
                out[i, j, 2] = dv
                out[i, j, 3] = dw
    return out
