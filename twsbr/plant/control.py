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

import numpy as np

__all__ = ["Measurements", "Controller"]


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
