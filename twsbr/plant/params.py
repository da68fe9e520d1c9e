"""Physical parameters of the robot: the one parameter set every part uses.

All values are SI. The defaults are the seed paper's where it gives them
(m, M, l, R, mu0) and documented estimates for the OSOYOO kit otherwise; see
``docs/model.md`` for the reasoning behind each estimate.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping

from twsbr.errors import ParameterError
from twsbr.files import atomic_write_text

__all__ = ["RobotParams", "load_robot", "save_robot", "PARAM_UNITS"]

#: Unit of each parameter, for tables and reports.
PARAM_UNITS = {
    "m": "kg",
    "M": "kg",
    "R": "m",
    "Jw": "kg m^2",
    "l": "m",
    "Jc": "kg m^2",
    "Ku": "N m / count",
    "mu0": "N s / m",
    "mu1": "N m s / rad",
    "dead": "count",
    "coulomb": "N m",
    "g": "m / s^2",
}


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters of a two-wheeled self-balancing robot.

    Parameters
    ----------
    m : float
        Chassis mass (everything but the two wheels) [kg]. Paper: 0.75.
    M : float
        Mass of one wheel [kg]. Paper: 0.08.
    R : float
        Wheel radius [m]. Paper: 0.035.
    Jw : float
        Inertia of one wheel (with the gear train reflected to it) about its
        axle [kg m^2]. Estimate: uniform disc, M R^2 / 2 = 4.9e-5.
    l : float
        Distance from the axle to the chassis centre of mass [m]. Paper: 0.02.
    Jc : float
        Chassis inertia about its own centre of mass, pitch axis [kg m^2].
        Estimate: 0.75 kg box 0.10 m tall, 0.05 m deep: m (h^2 + d^2) / 12.
    Ku : float
        Total wheel torque (both wheels) per PWM count [N m / count].
        Estimate: two gear motors with ~0.32 N m stall torque each at 7.4 V
        and 255 counts.
    mu0 : float
        Wheel-ground dissipation coefficient: the dissipation function is
        F = mu0 v^2 + mu1 (v/R - omega)^2, so the force is 2 mu0 v [N s / m].
        Paper: 0.1.
    mu1 : float
        Wheel-chassis (axle) dissipation coefficient on the relative rate
        v/R - omega [N m s / rad]. It includes the motors' back-EMF damping,
        which is why it is not the paper's 0: stall torque / (2 x no-load
        speed) = 0.64 / (2 x 30 rad/s).
    dead : float
        PWM dead zone [counts]: the effective command is
        sign(u) max(|u| - dead, 0).
    coulomb : float
        Coulomb friction torque at the axles (both wheels) [N m], opposing the
        wheel-chassis relative rotation.
    g : float
        Gravitational acceleration [m / s^2].
    """

    m: float = 0.75
    M: float = 0.08
    R: float = 0.035
    Jw: float = 4.9e-5
    l: float = 0.02
    Jc: float = 7.8e-4
    Ku: float = 2.5e-3
    mu0: float = 0.1
    mu1: float = 0.0107
    dead: float = 8.0
    coulomb: float = 0.002
    g: float = 9.81

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(f"robot parameter {f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ParameterError(f"robot parameter {f.name} must be finite, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        for name in ("m", "M", "R", "Ku", "g"):
            if getattr(self, name) <= 0:
                raise ParameterError(f"robot parameter {name} must be > 0, got {getattr(self, name)}")
        for name in ("Jw", "Jc", "mu0", "mu1", "dead", "coulomb", "l"):
            if getattr(self, name) < 0:
                raise ParameterError(f"robot parameter {name} must be >= 0, got {getattr(self, name)}")
        if self.dead >= 255:
            raise ParameterError(f"dead zone must be below 255 counts, got {self.dead}")

    # -- derived quantities -------------------------------------------------
    @property
    def a11(self) -> float:
        """Translational inertia m + 2M + 2Jw/R^2 [kg]."""
        return self.m + 2 * self.M + 2 * self.Jw / self.R**2

    @property
    def a22(self) -> float:
        """Chassis inertia about the axle m l^2 + Jc [kg m^2]."""
        return self.m * self.l**2 + self.Jc

    @property
    def a12(self) -> float:
        """Coupling inertia m l [kg m]."""
        return self.m * self.l

    # -- conversions --------------------------------------------------------
    def replace(self, **changes: float) -> "RobotParams":
        """A copy with some parameters changed (validated)."""
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ParameterError(f"unknown robot parameter(s): {', '.join(sorted(unknown))}")
        return dataclasses.replace(self, **changes)

    def with_added_mass(self, added: float, *, height: float | None = None) -> "RobotParams":
        """The robot with a point mass ``added`` [kg] fixed on the chassis.

        Parameters
        ----------
        added : float
            Added mass [kg] (the paper's robustness test).
        height : float, optional
            Height of the added mass above the axle [m]; default: at the
            chassis centre of mass (``l``), which then stays where it is. The
            new centre of mass and inertia follow from the parallel-axis
            theorem.
        """
        h = self.l if height is None else float(height)
        m_new = self.m + added
        l_new = (self.m * self.l + added * h) / m_new
        # Inertia about the new centre of mass (parallel-axis theorem).
        jc_new = self.Jc + self.m * (self.l - l_new) ** 2 + added * (h - l_new) ** 2
        return self.replace(m=m_new, l=l_new, Jc=jc_new)

    def to_dict(self) -> dict[str, float]:
        """Parameters as a plain dict (SI units)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "RobotParams":
        """Build from a dict; unknown keys are an error, missing keys take defaults."""
        names = {f.name for f in fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ParameterError(f"unknown robot parameter(s): {', '.join(sorted(unknown))}")
        return cls(**{k: data[k] for k in data})

    @classmethod
    def names(cls) -> list[str]:
        """Parameter names in declaration order."""
        return [f.name for f in fields(cls)]


def load_robot(path: str | Path) -> tuple[RobotParams, dict]:
    """Load a TOML robot file.

    The file has a ``[robot]`` table of parameters (SI units) and optional
    other tables (``[sensors]``, ``[pins]``, ...) that are returned as-is::

        format = "twsbr.robot"
        version = 1
        [robot]
        m = 0.75
        l = 0.02

    Returns
    -------
    params : RobotParams
    extra : dict
        The file's other tables (e.g. ``sensors``, ``pins``).
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ParameterError(f"{path}: no such robot file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ParameterError(f"{path}: not a valid TOML robot file ({exc})") from None
    fmt = data.pop("format", "twsbr.robot")
    version = data.pop("version", 1)
    if fmt != "twsbr.robot":
        raise ParameterError(f"{path}: not a robot file (format {fmt!r})")
    if not isinstance(version, int) or version > 1:
        raise ParameterError(f"{path}: robot file version {version!r} is newer than this twsbr reads (1)")
    table = data.pop("robot", None)
    if not isinstance(table, dict):
        raise ParameterError(f"{path}: a robot file needs a [robot] table of parameters")
    try:
        params = RobotParams.from_dict(table)
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None
    return params, data


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(float(value)) if isinstance(value, float) else str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise ParameterError(f"cannot write {value!r} to TOML")


def save_robot(path: str | Path, params: RobotParams, extra: Mapping[str, Mapping[str, Any]] | None = None) -> None:
    """Write a TOML robot file (atomically); ``extra`` holds further flat tables."""
    lines = ['format = "twsbr.robot"', "version = 1", "", "[robot]"]
    for name, value in params.to_dict().items():
        lines.append(f"{name} = {_toml_value(value)}  # {PARAM_UNITS[name]}")
    for table, items in (extra or {}).items():
        lines += ["", f"[{table}]"]
        for key, value in items.items():
            lines.append(f"{key} = {_toml_value(value)}")
    atomic_write_text(path, "\n".join(lines) + "\n")
