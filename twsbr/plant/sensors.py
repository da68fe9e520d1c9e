"""Sensor models in raw units, so that firmware arithmetic can be simulated.

- MPU-6050 accelerometer at +/-2 g (16384 LSB/g) and gyro at +/-250 deg/s
  (131 LSB per deg/s), mounted on the chassis at height ``imu_height`` above
  the axle. The accelerometer measures specific force, so the robot's own
  linear acceleration disturbs the accelerometer tilt.
- Axes (as the OSOYOO firmware uses them): the tilt from the accelerometer is
  ``atan2(acc_y, acc_z)`` and the pitch rate is ``gyro_x``; both are > 0 when
  the robot leans or rotates toward +x. ``acc_x`` is the lateral axis.
- Encoders count wheel rotation *relative to the chassis*,
  ``alpha = x / R - theta``, with ``counts_per_rev`` counts per wheel turn.
- The paper's complementary filter:
  ``theta_k = a (theta_{k-1} + omega_k dt) + (1 - a) atan2(acc_y, acc_z)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from twsbr.errors import ParameterError

__all__ = [
    "ACCEL_LSB_PER_G",
    "GYRO_LSB_PER_DPS",
    "GYRO_LSB_PER_RAD_S",
    "G_STANDARD",
    "SensorConfig",
    "imu_raw",
    "encoder_counts",
    "accel_tilt",
    "gyro_rate",
    "ComplementaryFilter",
]

ACCEL_LSB_PER_G = 16384.0
GYRO_LSB_PER_DPS = 131.0
GYRO_LSB_PER_RAD_S = GYRO_LSB_PER_DPS * 180.0 / math.pi
#: The MPU-6050's "g" (the scale of its accelerometer) [m/s^2].
G_STANDARD = 9.80665


@dataclass(frozen=True)
class SensorConfig:
    """Sensor and filter settings (the ``[sensors]`` table of a robot file).

    Parameters
    ----------
    imu_height : float
        Height of the IMU above the axle [m].
    accel_noise : float
        Accelerometer white noise, standard deviation per sample [g]
        (MPU-6050: 400 ug/sqrt(Hz) over ~100 Hz bandwidth ~ 0.004 g).
    gyro_noise : float
        Gyro white noise, standard deviation per sample [deg/s]
        (0.005 deg/s/sqrt(Hz) over ~100 Hz ~ 0.05 deg/s).
    gyro_bias_std : float
        Standard deviation of the per-robot gyro bias drawn by a simulation [deg/s].
    accel_offset_std : float
        Standard deviation of the per-robot accelerometer offset on y [g].
    counts_per_rev : float
        Encoder counts per wheel revolution (13-line encoder, 1:30 gear, both edges).
    filter_weight : float
        Complementary filter weight ``a`` on the integrated gyro.
    calibrate_gyro : bool
        Whether the firmware removes the gyro bias measured at start-up
        (the residual is the calibration error, ``gyro_noise / sqrt(calib_samples)``).
    calib_samples : int
        Samples averaged by the start-up gyro calibration.
    """

    imu_height: float = 0.06
    accel_noise: float = 0.004
    gyro_noise: float = 0.05
    gyro_bias_std: float = 1.0
    accel_offset_std: float = 0.005
    counts_per_rev: float = 780.0
    filter_weight: float = 0.98
    calibrate_gyro: bool = True
    calib_samples: int = 200

    def __post_init__(self):
        if not 0.0 <= self.filter_weight < 1.0:
            raise ParameterError(f"filter_weight must be in [0, 1), got {self.filter_weight}")
        if self.counts_per_rev <= 0:
            raise ParameterError(f"counts_per_rev must be > 0, got {self.counts_per_rev}")
        for name in ("accel_noise", "gyro_noise", "gyro_bias_std", "accel_offset_std"):
            if getattr(self, name) < 0:
                raise ParameterError(f"{name} must be >= 0")

    def noiseless(self) -> "SensorConfig":
        """The same sensors without noise, bias or offset."""
        return SensorConfig(
            imu_height=self.imu_height,
            accel_noise=0.0,
            gyro_noise=0.0,
            gyro_bias_std=0.0,
            accel_offset_std=0.0,
            counts_per_rev=self.counts_per_rev,
            filter_weight=self.filter_weight,
            calibrate_gyro=self.calibrate_gyro,
            calib_samples=self.calib_samples,
        )

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: dict) -> "SensorConfig":
        names = {f.name for f in fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ParameterError(f"unknown sensor setting(s): {', '.join(sorted(unknown))}")
        return cls(**data)


def _int16(x) -> np.ndarray:
    return np.clip(np.rint(x), -32768, 32767).astype(np.int64)


def imu_raw(theta, omega, vdot, omegadot, *, imu_height, gyro_bias=0.0, accel_offset=0.0,
            accel_noise=0.0, gyro_noise=0.0, rng=None, g=9.81):
    """Raw MPU-6050 readings for chassis states.

    Parameters
    ----------
    theta, omega : array_like, shape (B,)
        Tilt [rad] and tilt rate [rad/s].
    vdot, omegadot : array_like, shape (B,)
        Wheel-centre and tilt accelerations [m/s^2, rad/s^2] at the same instant.
    imu_height : float or array_like
        IMU height above the axle [m].
    gyro_bias : float or array_like
        Gyro bias on the pitch axis [deg/s].
    accel_offset : float or array_like
        Offset on acc_y [g].
    accel_noise, gyro_noise : float
        Noise standard deviations [g], [deg/s].
    rng : numpy.random.Generator, optional
        Source of the noise (no noise without one).
    g : float
        Local gravity [m/s^2].

    Returns
    -------
    accel : ndarray, shape (B, 3), int64
        (acc_x, acc_y, acc_z) in LSB, saturated to int16.
    gyro : ndarray, shape (B, 3), int64
        (gyro_x, gyro_y, gyro_z) in LSB, saturated to int16.
    """
    theta = np.atleast_1d(np.asarray(theta, dtype=float))
    omega = np.broadcast_to(np.asarray(omega, dtype=float), theta.shape)
    s, c = np.sin(theta), np.cos(theta)
    h = imu_height
    # Acceleration of the IMU in the world frame, plus gravity: specific force.
    fx = vdot + h * (omegadot * c - omega * omega * s)
    fz = -h * (omegadot * s + omega * omega * c) + g
    # Chassis axes: "up" (sin, cos); sensor y points backward (-cos, sin).
    f_y = -(fx * c - fz * s)
    f_z = fx * s + fz * c
    scale = ACCEL_LSB_PER_G / G_STANDARD
    n = theta.shape[0]
    if rng is not None and (accel_noise > 0 or gyro_noise > 0):
        na = rng.standard_normal((n, 3)) * accel_noise
        ng = rng.standard_normal((n, 3)) * gyro_noise
    else:
        na = np.zeros((n, 3))
        ng = np.zeros((n, 3))
    accel = np.empty((n, 3))
    accel[:, 0] = na[:, 0] * ACCEL_LSB_PER_G
    accel[:, 1] = f_y * scale + (accel_offset + na[:, 1]) * ACCEL_LSB_PER_G
    accel[:, 2] = f_z * scale + na[:, 2] * ACCEL_LSB_PER_G
    gyro = np.empty((n, 3))
    gyro[:, 0] = (np.degrees(omega) + gyro_bias + ng[:, 0]) * GYRO_LSB_PER_DPS
    gyro[:, 1] = ng[:, 1] * GYRO_LSB_PER_DPS
    gyro[:, 2] = ng[:, 2] * GYRO_LSB_PER_DPS
    return _int16(accel), _int16(gyro)


def encoder_counts(x, theta, R, counts_per_rev) -> np.ndarray:
    """Encoder count of the wheel rotation relative to the chassis (floor of the angle)."""
    alpha = np.asarray(x, dtype=float) / R - np.asarray(theta, dtype=float)
    return np.floor(alpha * counts_per_rev / (2 * math.pi)).astype(np.int64)


def accel_tilt(accel) -> np.ndarray:
    """Tilt from the accelerometer, ``atan2(acc_y, acc_z)`` [rad]; ``accel`` is (..., 3)."""
    accel = np.asarray(accel, dtype=float)
    return np.arctan2(accel[..., 1], accel[..., 2])


def gyro_rate(gyro, bias_lsb=0.0) -> np.ndarray:
    """Pitch rate from the raw gyro, bias-corrected [rad/s]; ``gyro`` is (..., 3)."""
    gyro = np.asarray(gyro, dtype=float)
    return (gyro[..., 0] - bias_lsb) / GYRO_LSB_PER_RAD_S


class ComplementaryFilter:
    """The paper's complementary filter, vectorized over a batch.

    Parameters
    ----------
    weight : float
        Weight ``a`` of the integrated gyro (the accelerometer gets ``1 - a``).
    dt : float
        Sample period [s].
    """

    def __init__(self, weight: float = 0.98, dt: float = 0.005):
        self.weight = weight
        self.dt = dt

    def reset(self, theta0) -> None:
        """Start from the tilts ``theta0`` (B,) [rad], e.g. the first accelerometer tilt."""
        self.theta = np.array(theta0, dtype=float, copy=True)

    def update(self, omega, theta_acc) -> np.ndarray:
        """One step; returns the new estimate (B,) [rad]."""
        a = self.weight
        self.theta = a * (self.theta + omega * self.dt) + (1.0 - a) * theta_acc
        return self.theta
