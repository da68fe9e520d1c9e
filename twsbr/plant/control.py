"""The controller interface the closed-loop simulator drives.

A controller runs at the loop rate (200 Hz by default) on the measurements a
firmware would have, and returns the PWM command. The actuator model then
rounds it to an integer, applies the dead zone and saturates it to +/-255.

Every controller, from the baselines in :mod:`twsbr.plant.baselines` to the
fuzzy controller and its bit-exact fixed-point twin in :mod:`twsbr.fuzzy`, is
a :class:`Controller`, vectorized over a batch of independent loops.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from twsbr.errors import ParameterError

__all__ = ["Measurements", "Controller", "ControllerBank"]


@dataclass(frozen=True)
class Measurements:
    """What the firmware knows at one control tick, for a batch of ``B`` robots.

    Attributes
    ----------
    theta : ndarray, shape (B,)
        Tilt estimate of the complementary filter [rad].
    omega : ndarray, shape (B,)
        Gyro pitch rate, bias-corrected with the start-up calibration [rad/s].
    speed : ndarray, shape (B,)
        Wheel-centre speed from the encoders over the last tick, unfiltered [m/s].
    x : ndarray, shape (B,)
        Wheel-centre position from the encoders [m].
    accel_raw : ndarray, shape (B, 3), int
        Raw accelerometer reading (MPU-6050 LSB, +/-2 g: 16384 LSB/g).
    gyro_raw : ndarray, shape (B, 3), int
        Raw gyro reading (MPU-6050 LSB, +/-250 deg/s: 131 LSB per deg/s).
    enc : ndarray, shape (B,), int
        Encoder count (wheel rotation relative to the chassis).
    dt : float
        Control period [s].
    """

    theta: np.ndarray
    omega: np.ndarray
    speed: np.ndarray
    x: np.ndarray
    accel_raw: np.ndarray
    gyro_raw: np.ndarray
    enc: np.ndarray
    dt: float


class Controller:
    """Base class of discrete-time controllers run by the simulator.

    Subclasses store their parameters in ``__init__`` and keep their state
    (integrators, filters) in attributes created by :meth:`reset`.
    """

    #: Loop rate the controller was designed for [Hz].
    rate: float = 200.0

    def reset(self, batch: int) -> None:
        """Clear the state for a batch of ``batch`` independent loops."""
        raise NotImplementedError

    def step(self, meas: Measurements) -> np.ndarray:
        """Compute the PWM command for one tick.

        Parameters
        ----------
        meas : Measurements
            The batch of measurements at this tick.

        Returns
        -------
        ndarray, shape (B,)
            PWM command [counts]; the actuator rounds it and saturates it to +/-255.
        """
        raise NotImplementedError


class ControllerBank(Controller):
    """Several controllers side by side, each driving a contiguous block of the batch.

    Parameters
    ----------
    controllers : sequence of Controller
    sizes : sequence of int, optional
        Batch elements per controller; default: the batch split as evenly as
        possible (``numpy.array_split``) when :meth:`reset` is called.
    """

    def __init__(self, controllers: Sequence[Controller], sizes: Sequence[int] | None = None):
        self.controllers = list(controllers)
        self.sizes = None if sizes is None else [int(s) for s in sizes]

    def reset(self, batch: int) -> None:
        n = len(self.controllers)
        if n == 0:
            raise ParameterError("a controller bank needs at least one controller")
        if self.sizes is None:
            sizes = [len(a) for a in np.array_split(np.arange(batch), n)]
        else:
            sizes = self.sizes
            if len(sizes) != n or sum(sizes) != batch or min(sizes) < 1:
                raise ParameterError(f"controller block sizes {sizes} do not split a batch of {batch}")
        bounds = np.cumsum([0] + sizes)
        self._slices = [slice(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
        for ctrl, sl in zip(self.controllers, self._slices):
            ctrl.reset(sl.stop - sl.start)
        self._out = np.zeros(batch)

    def step(self, meas: Measurements) -> np.ndarray:
        out = np.empty_like(self._out)
        for ctrl, sl in zip(self.controllers, self._slices):
            part = Measurements(
                theta=meas.theta[sl], omega=meas.omega[sl], speed=meas.speed[sl], x=meas.x[sl],
                accel_raw=meas.accel_raw[sl], gyro_raw=meas.gyro_raw[sl], enc=meas.enc[sl], dt=meas.dt,
            )
            out[sl] = ctrl.step(part)
        return out
