"""The fuzzy controllers the simulator and the tuner run.

- :class:`FuzzyController` -- the floating-point controller of a
  :class:`~twsbr.fuzzy.description.ControllerDescription`, with the exact
  FIS evaluation;
- :class:`LutController` -- the firmware's controller: quantizes the
  measurements to the int16 LSBs of docs/fixed_point.md and runs the
  bit-exact :class:`~twsbr.fuzzy.fixed_point.FixedPointCore`.

Both are :class:`twsbr.plant.control.Controller` objects, vectorized over
the batch, and share the structure and state update order of
docs/fuzzy.md: de, FLC term, integral (conditional anti-windup using the
previous tick's saturation), wheel-speed path, sum and saturation.
"""

from __future__ import annotations

import numpy as np

from twsbr.errors import ParameterError
from twsbr.fuzzy.description import PWM_LIMIT, ControllerDescription
from twsbr.fuzzy.fixed_point import (
    OMEGA_LSB_RAD_S,
    SPEED_LSB_M_S,
    THETA_LSB_RAD,
    FixedPointCore,
    FixedPointProgram,
    quantize,
)
from twsbr.plant.control import Controller, Measurements

__all__ = ["FuzzyController", "LutController"]


class FuzzyController(Controller):
    """Floating-point PID-like fuzzy controller.

    Parameters
    ----------
    desc : ControllerDescription
        The controller. Its ``rate`` is informative: the integrators and
        filters use the simulator's ``meas.dt``.
    """

    def __init__(self, desc: ControllerDescription):
        if not isinstance(desc, ControllerDescription):
            raise ParameterError("FuzzyController needs a ControllerDescription")
        self.desc = desc
        self.rate = desc.rate

    def reset(self, batch: int) -> None:
        z = np.zeros(int(batch))
        self._i = z.copy()
        self._sat = z.copy()
        self._vf = z.copy()
        self._p = z.copy()
        self._th_prev = z.copy()
        self._df = z.copy()
        self._first = True
        self.last_terms: dict[str, np.ndarray] = {}

    def step(self, meas: Measurements) -> np.ndarray:
        d = self.desc
        dt = float(meas.dt)
        e = np.asarray(meas.theta, dtype=float)
        if d.de_source == "difference":
            if self._first:
                self._th_prev = e.copy()
            raw = (e - self._th_prev) / dt
            self._df += (dt / (d.de_tau + dt)) * (raw - self._df)
            de = self._df.copy()
            self._th_prev = e.copy()
        else:
            de = np.asarray(meas.omega, dtype=float)
        self._first = False
        uf = d.pd_term(e, de)
        if d.Ki > 0:
            if d.anti_windup == "conditional":
                skip = ((self._sat > 0) & (e > 0)) | ((self._sat < 0) & (e < 0))
                self._i = np.where(skip, self._i, self._i + e * dt)
            else:
                self._i = self._i + e * dt
            lim = d.integral_limit / d.Ki
            np.clip(self._i, -lim, lim, out=self._i)
            ui = d.Ki * self._i
        else:
            ui = np.zeros_like(e)
        sp = d.speed
        if sp.enabled:
            v = np.asarray(meas.speed, dtype=float)
            self._vf += sp.alpha(dt) * (v - self._vf)
            self._p += v * dt
            if sp.Kx != 0:
                plim = sp.limit / abs(sp.Kx)
                np.clip(self._p, -plim, plim, out=self._p)
            uv = np.clip(sp.Kv * self._vf + sp.Kx * self._p, -sp.limit, sp.limit)
        else:
            uv = np.zeros_like(e)
        s = uf + ui + uv
        self._sat = np.where(s > PWM_LIMIT, 1.0, np.where(s < -PWM_LIMIT, -1.0, 0.0))
        self.last_terms = {"fuzzy": uf, "integral": ui, "speed": uv}
        return np.clip(s, -PWM_LIMIT, PWM_LIMIT)


class LutController(Controller):
    """The firmware's fixed-point controller, bit-exact (what the UNO runs).

    Parameters
    ----------
    program : FixedPointProgram
        From ``lut.json`` (:func:`twsbr.fuzzy.fixed_point.load_program`) or
        :meth:`FixedPointProgram.from_description`.
    """

    def __init__(self, program: FixedPointProgram):
        if not isinstance(program, FixedPointProgram):
            raise ParameterError("LutController needs a FixedPointProgram")
        self.program = program
        self.rate = program.rate
        self.core = FixedPointCore(program)

    def reset(self, batch: int) -> None:
        self.core.reset(int(batch))

    @staticmethod
    def quantize_measurements(meas: Measurements) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """int16 ``(theta, omega, speed)`` in the C interface LSBs (round half up, saturate)."""
        return (quantize(meas.theta, THETA_LSB_RAD), quantize(meas.omega, OMEGA_LSB_RAD_S),
                quantize(meas.speed, SPEED_LSB_M_S))

    def step(self, meas: Measurements) -> np.ndarray:
        if abs(float(meas.dt) * self.program.rate - 1.0) > 1e-6:
            raise ParameterError(f"the lookup-table controller was compiled for {self.program.rate:g} Hz, "
                                 f"the simulation runs at {1.0 / float(meas.dt):g} Hz")
        th, om, sp = self.quantize_measurements(meas)
        return self.core.step(th, om, sp).astype(float)
