"""The controller description: the FIS plus everything around it.

One :class:`ControllerDescription` is the single source of the fuzzy
controller: the floating-point controller, the lookup table, the bit-exact
fixed-point model, the firmware and the ``.fis``/scikit-fuzzy exports all
come from it. It is saved as a ``twsbr.controller`` JSON file.

Controller structure, per tick of period ``dt = 1 / rate`` (see docs/fuzzy.md)::

    x_e = clip(Kp * e  / S, e-universe)          e  = theta        [rad]
    x_d = clip(Kd * de / S, de-universe)          de = omega (gyro) [rad/s],
                                                  or the low-passed difference of e
    u_F = Ku * S * FIS(x_e, x_d)                  [counts]
    I  += e * dt      unless the previous output was saturated in the direction
                      Ki * e pushes (conditional anti-windup); then
                      |Ki * I| <= integral_limit  (clamp)
    u_I = Ki * I
    v_f += alpha * (v - v_f),  alpha = dt / (tau + dt)   v = wheel-centre speed [m/s]
    p  += v * dt,  |Kx * p| <= speed_limit               (position, integral of speed)
    u_V = clip(Kv * v_f + Kx * p, +-speed_limit)
    u   = clip(u_F + u_I + u_V, +-255)

``S`` (``full_scale``, 255 counts) is the size of one universe unit in PWM
counts, so the gains are physical: Kp [counts/rad], Kd [counts/(rad/s)],
Ki [counts/(rad s)], Kv [counts/(m/s)], Kx [counts/m], Ku dimensionless.
With the speed path off (Kv = Kx = 0) this is exactly the paper's
``u = Ku FLC(sat(Kp e), sat(Kd de)) + Ki int(e)`` saturated to +-255, with the
FLC's universes in units of S counts.

The wheel-speed path is **added to u** (it does not set the tilt
reference): the FLC's input scaling stays independent of the speed loop, the
path is linear and cheap in fixed point, and it is the structure of the kit
firmwares and of the plant's ``PDWheel`` baseline. Stabilising gains are
positive (the non-minimum-phase path of the wheeled pendulum).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping

import numpy as np

from twsbr.errors import ParameterError
from twsbr.files import read_json, write_json
from twsbr.fuzzy.fis import FIS

__all__ = ["SpeedPath", "ControllerDescription", "PWM_LIMIT", "load_controller", "save_controller"]

#: Output saturation [counts].
PWM_LIMIT = 255.0


def _num(value: Any, name: str, *, lo: float | None = None, lo_open: bool = False,
         hi: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ParameterError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(f"{name} must be finite, got {v}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ParameterError(f"{name} must be {'>' if lo_open else '>='} {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise ParameterError(f"{name} must be <= {hi:g}, got {v:g}")
    return v


@dataclass(frozen=True)
class SpeedPath:
    """The wheel-speed path, added to the FLC output.

    Parameters
    ----------
    Kv : float
        Gain on the low-passed wheel-centre speed [counts/(m/s)].
    Kx : float
        Gain on the position, the integral of the speed [counts/m].
    tau : float
        Time constant of the first-order speed low-pass [s]; 0: no filter.
    limit : float
        Clamp of the path's output, and of ``|Kx p|`` [counts].
    """

    Kv: float = 0.0
    Kx: float = 0.0
    tau: float = 0.02
    limit: float = PWM_LIMIT

    def __post_init__(self) -> None:
        object.__setattr__(self, "Kv", _num(self.Kv, "speed path Kv"))
        object.__setattr__(self, "Kx", _num(self.Kx, "speed path Kx"))
        object.__setattr__(self, "tau", _num(self.tau, "speed path tau", lo=0.0, hi=10.0))
        object.__setattr__(self, "limit", _num(self.limit, "speed path limit", lo=0.0, hi=PWM_LIMIT))

    @property
    def enabled(self) -> bool:
        return self.Kv != 0.0 or self.Kx != 0.0

    def alpha(self, dt: float) -> float:
        """Low-pass coefficient ``dt / (tau + dt)`` (1 without filter)."""
        return dt / (self.tau + dt)

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "SpeedPath":
        if not isinstance(d, Mapping):
            raise ParameterError("speed path must be an object")
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown:
            raise ParameterError(f"speed path: unknown key(s) {', '.join(sorted(unknown))}")
        return cls(**d)


@dataclass(frozen=True)
class ControllerDescription:
    """The PID-like fuzzy controller (see the module docstring for the structure).

    Parameters
    ----------
    fis : FIS
        The fuzzy system; its inputs are ``(x_e, x_d)`` in universe units.
    Kp, Kd : float
        Input scaling gains [counts/rad], [counts/(rad/s)], >= 0.
    Ki : float
        Integral gain [counts/(rad s)], >= 0 (0: PD-FLC).
    Ku : float
        Output gain (dimensionless), > 0.
    full_scale : float
        Counts per universe unit ``S`` (255).
    de_source : {"gyro", "difference"}
        ``gyro``: de is the gyro rate (default); ``difference``: de is the
        difference of e over one tick divided by dt, low-passed with ``de_tau``.
    de_tau : float
        Time constant of the de low-pass for ``difference`` [s].
    integral_limit : float
        Clamp of ``|Ki I|`` [counts], at most 255.
    anti_windup : {"conditional", "clamp"}
        ``conditional``: also stop integrating while the output is saturated in
        the direction the integral pushes; ``clamp``: only the clamp.
    speed : SpeedPath
        The wheel-speed path (off by default).
    rate : float
        Loop rate [Hz].
    name, notes : str
    """

    fis: FIS
    Kp: float
    Kd: float
    Ki: float = 0.0
    Ku: float = 1.0
    full_scale: float = PWM_LIMIT
    de_source: str = "gyro"
    de_tau: float = 0.01
    integral_limit: float = PWM_LIMIT
    anti_windup: str = "conditional"
    speed: SpeedPath = field(default_factory=SpeedPath)
    rate: float = 200.0
    name: str = "controller"
    notes: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.fis, FIS):
            raise ParameterError("controller description needs a FIS")
        for g in ("Kp", "Kd", "Ki"):
            object.__setattr__(self, g, _num(getattr(self, g), g, lo=0.0))
        object.__setattr__(self, "Ku", _num(self.Ku, "Ku", lo=0.0, lo_open=True))
        object.__setattr__(self, "full_scale", _num(self.full_scale, "full_scale", lo=0.0, lo_open=True))
        object.__setattr__(self, "de_tau", _num(self.de_tau, "de_tau", lo=0.0, hi=10.0))
        object.__setattr__(self, "integral_limit", _num(self.integral_limit, "integral_limit", lo=0.0,
                                                        hi=PWM_LIMIT))
        object.__setattr__(self, "rate", _num(self.rate, "rate", lo=1.0, hi=100000.0))
        if self.de_source not in ("gyro", "difference"):
            raise ParameterError(f"de_source must be 'gyro' or 'difference', got {self.de_source!r}")
        if self.anti_windup not in ("conditional", "clamp"):
            raise ParameterError(f"anti_windup must be 'conditional' or 'clamp', got {self.anti_windup!r}")
        if not isinstance(self.speed, SpeedPath):
            raise ParameterError("speed must be a SpeedPath")
        object.__setattr__(self, "name", str(self.name))
        object.__setattr__(self, "notes", str(self.notes))

    # -- the structure --------------------------------------------------------
    @property
    def dt(self) -> float:
        """Control period [s]."""
        return 1.0 / self.rate

    def scale_inputs(self, e: Any, de: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(x_e, x_d)``: the scaled and saturated FIS inputs [universe units]."""
        ve, vd = self.fis.inputs
        xe = np.clip(self.Kp * np.asarray(e, dtype=float) / self.full_scale, ve.lo, ve.hi)
        xd = np.clip(self.Kd * np.asarray(de, dtype=float) / self.full_scale, vd.lo, vd.hi)
        return xe, xd

    def flc_counts(self, xe: Any, xd: Any, **options: Any) -> np.ndarray:
        """``u_F = Ku * S * FIS(x_e, x_d)`` [counts] on universe-unit inputs."""
        return (self.Ku * self.full_scale) * self.fis.evaluate(xe, xd, **options)

    def pd_term(self, e: Any, de: Any, **options: Any) -> np.ndarray:
        """The fuzzy PD part ``u_F`` [counts] for tilt ``e`` [rad] and ``de`` [rad/s]."""
        xe, xd = self.scale_inputs(e, de)
        return self.flc_counts(xe, xd, **options)

    @property
    def output_full_scale(self) -> float:
        """Full scale of ``u_F`` [counts]: ``Ku * S * (hi - lo) / 2`` of the output universe."""
        lo, hi = self.fis.output_range
        return self.Ku * self.full_scale * (hi - lo) / 2.0

    def replace(self, **changes: Any) -> "ControllerDescription":
        """A validated copy with some fields changed (``speed`` may be a dict of SpeedPath fields)."""
        if isinstance(changes.get("speed"), Mapping):
            changes["speed"] = replace(self.speed, **changes["speed"])
        return replace(self, **changes)

    # -- files ------------------------------------------------------------------
    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("fis", "speed")}
        d["speed"] = self.speed.to_dict()
        d["fis"] = self.fis.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ControllerDescription":
        if not isinstance(d, Mapping):
            raise ParameterError("controller description must be an object")
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ParameterError(f"controller description: unknown key(s) {', '.join(sorted(unknown))}")
        for key in ("fis", "Kp", "Kd"):
            if key not in d:
                raise ParameterError(f"controller description is missing {key!r}")
        kw = dict(d)
        kw["fis"] = FIS.from_dict(d["fis"])
        if "speed" in d:
            kw["speed"] = SpeedPath.from_dict(d["speed"])
        return cls(**kw)

    def save(self, path) -> None:
        """Write a ``twsbr.controller`` file (atomically)."""
        save_controller(path, self)

    @classmethod
    def load(cls, path) -> "ControllerDescription":
        """Read a ``twsbr.controller`` file."""
        return load_controller(path)


def save_controller(path, desc: ControllerDescription) -> None:
    """Write ``desc`` as a ``twsbr.controller`` JSON file."""
    write_json(path, "twsbr.controller", {"controller": desc.to_dict()})


def load_controller(path) -> ControllerDescription:
    """Read a ``twsbr.controller`` JSON file (validated)."""
    doc = read_json(path, "twsbr.controller")
    if "controller" not in doc:
        raise ParameterError(f"{path}: no 'controller' in the controller file")
    try:
        return ControllerDescription.from_dict(doc["controller"])
    except ParameterError as exc:
        raise ParameterError(f"{path}: {exc}") from None
