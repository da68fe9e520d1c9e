"""Scenarios of a simulated run: initial tilt, push, disturbance, added mass, seed.

A :class:`Scenario` describes what happens to one batch element; the
simulator takes one scenario (broadcast to the batch) or one per element.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Mapping, Sequence

import numpy as np

from twsbr.errors import ParameterError
from twsbr.plant.params import RobotParams

__all__ = ["Scenario", "broadcast_scenarios", "push_from_impulse"]


@dataclass(frozen=True)
class Scenario:
    """What happens to one simulated robot.

    Parameters
    ----------
    tilt : float
        Initial tilt theta(0) [rad]; the robot starts at rest (x = v = omega = 0).
    omega0 : float
        Initial tilt rate [rad/s].
    push_omega : float
        Impulsive push: an instantaneous jump of the tilt rate omega [rad/s] at
        ``push_time`` (> 0 tips the robot toward +x).
    push_v : float
        Instantaneous jump of the wheel-centre speed v [m/s] at ``push_time``.
        A horizontal impulse J [N s] on the chassis at height h above the
        axle gives both jumps; see :func:`push_from_impulse`.
    push_time : float
        Time of the push [s]; applied at the first control tick at or after it.
    disturbance : float
        Step disturbance torque on the chassis about the axle [N m] (an
        external torque, e.g. a hand or a cable; > 0 tips toward +x). It acts
        on the chassis only, not between wheel and chassis.
    disturbance_time : float
        Time the disturbance torque switches on [s] (held to the end).
    added_mass : float
        Point mass added to the chassis [kg] (the paper's robustness test),
        see :meth:`RobotParams.with_added_mass`.
    added_mass_height : float or None
        Height of the added mass above the axle [m]; None: at the chassis
        centre of mass.
    seed : int
        Seed of this robot's sensor noise, gyro bias and accelerometer offset.
    """

    tilt: float = 0.0
    omega0: float = 0.0
    push_omega: float = 0.0
    push_v: float = 0.0
    push_time: float = 1.0
    disturbance: float = 0.0
    disturbance_time: float = 0.0
    added_mass: float = 0.0
    added_mass_height: float | None = None
    seed: int = 0

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "added_mass_height" and value is None:
                continue
            if f.name == "seed":
                if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                    raise ParameterError(f"scenario seed must be a non-negative integer, got {value!r}")
                object.__setattr__(self, "seed", int(value))
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise ParameterError(f"scenario {f.name} must be a number, got {value!r}")
            if not math.isfinite(float(value)):
                raise ParameterError(f"scenario {f.name} must be finite, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        if self.added_mass < 0:
            raise ParameterError(f"added mass must be >= 0 kg, got {self.added_mass}")
        if abs(self.tilt) >= math.pi / 2:
            raise ParameterError(f"initial tilt must be within +/-90 deg, got {self.tilt} rad")

    def robot(self, params: RobotParams) -> RobotParams:
        """The robot of this scenario: ``params`` with the added mass, if any."""
        if self.added_mass == 0:
            return params
        return params.with_added_mass(self.added_mass, height=self.added_mass_height)

    def replace(self, **changes: Any) -> "Scenario":
        """A copy with some fields changed (validated)."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Scenario":
        names = {f.name for f in fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ParameterError(f"unknown scenario field(s): {', '.join(sorted(unknown))}")
        return cls(**dict(data))


def broadcast_scenarios(scenario: Scenario | Sequence[Scenario] | None, batch: int | None = None) -> list[Scenario]:
    """One :class:`Scenario` per batch element (a single one is broadcast)."""
    if scenario is None:
        scenario = Scenario()
    if isinstance(scenario, Scenario):
        return [scenario] * (1 if batch is None else int(batch))
    items = list(scenario)
    if not items:
        raise ParameterError("need at least one scenario")
    for s in items:
        if not isinstance(s, Scenario):
            raise ParameterError(f"expected Scenario, got {type(s).__name__}")
    if batch is not None and len(items) != batch:
        if len(items) == 1:
            return items * int(batch)
        raise ParameterError(f"{len(items)} scenarios for a batch of {batch}")
    return items


def push_from_impulse(params: RobotParams, impulse: float, height: float | None = None,
                      theta: float = 0.0) -> tuple[float, float]:
    """Jumps of (v, omega) caused by a horizontal impulse on the chassis.

    A horizontal impulse ``J`` applied at height ``h`` above the axle does
    the virtual work ``J (dx + h cos(theta) dtheta)``, so the generalised
    impulse is ``(J, J h cos(theta))`` and the velocity jump solves
    ``M(theta) [dv, domega] = [J, J h cos(theta)]`` with the mass matrix
    ``[[a11, a12 cos], [a12 cos, a22]]``.

    Parameters
    ----------
    params : RobotParams
    impulse : float
        Horizontal impulse [N s], > 0 toward +x.
    height : float, optional
        Height of the point of application above the axle [m]; default the
        chassis centre of mass ``l``.
    theta : float
        Tilt at the push [rad].

    Returns
    -------
    dv, domega : float
        Jumps of the wheel-centre speed [m/s] and the tilt rate [rad/s],
        to use as :attr:`Scenario.push_v` and :attr:`Scenario.push_omega`.
    """
    h = params.l if height is None else float(height)
    c = math.cos(theta)
    mass = np.array([[params.a11, params.a12 * c], [params.a12 * c, params.a22]])
    dv, dw = np.linalg.solve(mass, np.array([impulse, impulse * h * c]))
    return float(dv), float(dw)
