"""From a canonical log segment to the measurements the estimators compare with.

What a log can hold, and how each is used:

- ``gyro_x`` (raw LSB) or else ``omega`` (the firmware's bias-corrected rate):
  the *gyro* channel, modelled as ``omega + gyro_bias``.
- ``acc_y``, ``acc_z`` (raw LSB): the *accel* channel ``atan2(acc_y, acc_z)``,
  modelled through the sensor geometry of :func:`twsbr.plant.sensors.imu_raw`
  (specific force of an IMU at ``imu_height`` above the axle, so the robot's
  own acceleration disturbs it) plus an offset on ``acc_y``.
- ``theta`` (the firmware's complementary-filter estimate) when the raw
  accelerometer is missing: the *cf* channel, one step of the filter
  ``a (theta_{k-1} + omega_k dt) + (1 - a) accel_tilt_k`` with the model's
  accelerometer tilt; ``a`` is estimated unless known.
- ``enc_l``/``enc_r`` (raw counts) or else ``x`` and ``theta``: the *enc*
  channel, the wheel angle relative to the chassis ``alpha = x/R - theta``.

:func:`reconstruct_states` turns these into smooth estimates of the state and
its derivatives (zero-phase filters, the accelerometer tilt corrected for the
robot's acceleration) for the initial estimate and the initial states.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.signal import butter, sosfiltfilt

from twsbr.errors import IdentificationError
from twsbr.plant.params import RobotParams
from twsbr.plant.sensors import G_STANDARD, GYRO_LSB_PER_RAD_S

__all__ = [
    "SensorSetup",
    "Observations",
    "observations",
    "accel_tilt_model",
    "reconstruct_states",
    "estimate_filter_weight",
    "smooth",
]


@dataclass(frozen=True)
class SensorSetup:
    """What is known about the sensors and the firmware.

    Parameters
    ----------
    counts_per_rev : float
        Encoder counts per wheel revolution.
    imu_height : float or None
        IMU height above the axle [m]; ``None``: estimated (nuisance).
    imu_height_guess : float
        Starting value when estimated [m].
    filter_weight : float or None
        Complementary-filter weight on the gyro; ``None``: estimated.
    filter_weight_guess : float
        Starting value when estimated.
    accel_lag : int
        1 if the accelerometer sample at tick k sees the torque of the previous
        command ``u_{k-1}`` (the command changes after the sensors are read), 0 if
        it sees ``u_k``.
    """

    counts_per_rev: float = 780.0
    imu_height: float | None = None
    imu_height_guess: float = 0.06
    filter_weight: float | None = None
    filter_weight_guess: float = 0.98
    accel_lag: int = 1

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, d: dict) -> "SensorSetup":
        return cls(**{k: d[k] for k in d if k in cls.__dataclass_fields__})


@dataclass(frozen=True)
class Observations:
    """Measurements of one continuous segment, on its own time grid.

    All arrays have shape (N,). Missing channels are ``None``.

    Attributes
    ----------
    t : ndarray
        Time [s].
    dt : float
        Sample period [s] (median of the time steps).
    u : ndarray
        Applied PWM command [counts].
    u_prev : float
        The command before the first row [counts] (the first row's when unknown).
    r : ndarray or None
        Excitation component [counts].
    gyro : ndarray
        Measured pitch rate [rad/s], including the bias when raw.
    gyro_raw : bool
        True if ``gyro`` is the raw gyro (full bias), False if the firmware's omega.
    accel : ndarray or None
        Accelerometer tilt ``atan2(acc_y, acc_z)`` [rad].
    theta_cf : ndarray or None
        The firmware's tilt estimate [rad].
    omega_fw : ndarray or None
        The rate the firmware's filter integrated [rad/s] (the ``omega`` column).
    alpha : ndarray or None
        Wheel angle relative to the chassis [rad].
    x : ndarray or None
        The ``x`` column [m].
    log : int
        Index of the log the segment came from (per-log sensor nuisance).
    """

    t: np.ndarray
    dt: float
    u: np.ndarray
    u_prev: float
    r: np.ndarray | None
    gyro: np.ndarray
    gyro_raw: bool
    accel: np.ndarray | None
    theta_cf: np.ndarray | None
    omega_fw: np.ndarray | None
    alpha: np.ndarray | None
    x: np.ndarray | None
    log: int = 0

    @property
    def n(self) -> int:
        return int(self.t.shape[0])

    @property
    def channels(self) -> tuple:
        """Names of the channels the grey-box fit compares: gyro, accel or cf, enc."""
        ch = ["gyro"]
        if self.accel is not None:
            ch.append("accel")
        elif self.theta_cf is not None and self.omega_fw is not None:
            ch.append("cf")
        if self.alpha is not None:
            ch.append("enc")
        return tuple(ch)


def _col(df: pd.DataFrame, name: str) -> np.ndarray | None:
    if name not in df.columns:
        return None
    a = pd.to_numeric(df[name], errors="coerce").to_numpy(dtype=float)
    if not np.all(np.isfinite(a)):
        return None
    return a


def observations(df: pd.DataFrame, known: RobotParams, setup: SensorSetup, *, u_prev: float | None = None,
                 use_raw: bool = True, log: int = 0) -> Observations:
    """The measurements of one continuous segment of a canonical log.

    Parameters
    ----------
    df : pandas.DataFrame
        One segment (no gaps, no falls, no NaN in the needed columns).
    known : RobotParams
        Supplies the wheel radius R.
    setup : SensorSetup
    u_prev : float, optional
        Command before the first row.
    use_raw : bool
        Use the raw IMU/encoder columns when present (else the firmware's).
    log : int
        Index of the log (logs have their own gyro bias and accelerometer offset).
    """
    t = _col(df, "t")
    u = _col(df, "u")
    if t is None or u is None:
        raise IdentificationError("a segment needs finite t and u columns")
    d = np.diff(t)
    dt = float(np.median(d)) if d.size else 0.005
    gyro_x = _col(df, "gyro_x") if use_raw else None
    omega = _col(df, "omega")
    if gyro_x is not None:
        gyro, raw = gyro_x / GYRO_LSB_PER_RAD_S, True
    elif omega is not None:
        gyro, raw = omega, False
    else:
        raise IdentificationError("the log has neither an omega column nor raw gyro_x")
    acc_y, acc_z = (_col(df, "acc_y"), _col(df, "acc_z")) if use_raw else (None, None)
    accel = np.arctan2(acc_y, acc_z) if acc_y is not None and acc_z is not None else None
    theta_cf = _col(df, "theta")
    enc_l, enc_r = (_col(df, "enc_l"), _col(df, "enc_r")) if use_raw else (None, None)
    x = _col(df, "x")
    alpha = None
    encs = [e for e in (enc_l, enc_r) if e is not None]
    if encs:
        alpha = np.mean(encs, axis=0) * 2.0 * math.pi / setup.counts_per_rev
    elif x is not None and theta_cf is not None:
        alpha = x / known.R - theta_cf
    return Observations(t=t, dt=dt, u=u, u_prev=float(u[0] if u_prev is None else u_prev), r=_col(df, "r"),
                        gyro=gyro, gyro_raw=raw, accel=accel, theta_cf=theta_cf, omega_fw=omega,
                        alpha=alpha, x=x, log=int(log))


def accel_tilt_model(theta, omega, vdot, omegadot, *, imu_height, accel_offset=0.0, g=9.81):
    """The accelerometer tilt ``atan2(acc_y, acc_z)`` the sensor model predicts, without rounding.

    Same geometry as :func:`twsbr.plant.sensors.imu_raw` (specific force of
    the IMU at ``imu_height`` above the axle, offset ``accel_offset`` [g] on
    acc_y), but in floating point so that it can be differentiated.
    """
    s, c = np.sin(theta), np.cos(theta)
    w2 = omega * omega
    fx = vdot + imu_height * (omegadot * c - w2 * s)
    fz = -imu_height * (omegadot * s + w2 * c) + g
    f_y = fz * s - fx * c
    f_z = fx * s + fz * c
    return np.arctan2(f_y / G_STANDARD + accel_offset, f_z / G_STANDARD)


def smooth(y: np.ndarray, dt: float, cutoff: float, order: int = 2) -> np.ndarray:
    """Zero-phase Butterworth low-pass of ``y`` (N,) at ``cutoff`` [Hz]."""
    nyq = 0.5 / dt
    if cutoff >= 0.95 * nyq or y.shape[0] < 16:
        return np.asarray(y, dtype=float).copy()
    sos = butter(order, cutoff / nyq, output="sos")
    pad = min(3 * order * 4, y.shape[0] - 1)
    return sosfiltfilt(sos, y, padlen=pad)


def estimate_filter_weight(theta_cf, omega_fw, accel, dt) -> tuple[float, float]:
    """Least-squares complementary-filter weight from the logged estimate and the raw accelerometer.

    ``theta_k - theta_{k-1} - omega_k dt = (1 - a) (accel_k - theta_{k-1} - omega_k dt) + c``;
    the constant ``c = -a b dt`` absorbs a rate offset ``b`` between the logged
    ``omega`` and the rate the firmware integrated (e.g. a log whose omega
    column is the raw, uncalibrated gyro).

    Returns
    -------
    a : float
        Filter weight on the gyro (nan if not determined).
    c : float
        Constant term [rad per tick].
    """
    pred = theta_cf[:-1] + omega_fw[1:] * dt
    lhs = theta_cf[1:] - pred
    rhs = accel[1:] - pred
    X = np.column_stack([rhs, np.ones_like(rhs)])
    ok = np.all(np.isfinite(X), axis=1) & np.isfinite(lhs)
    if ok.sum() < 10 or float(np.var(rhs[ok])) <= 0:
        return float("nan"), 0.0
    coef = np.linalg.lstsq(X[ok], lhs[ok], rcond=None)[0]
    return float(1.0 - coef[0]), float(coef[1])


def reconstruct_states(obs: Observations, known: RobotParams, *, imu_height: float, gyro_bias: float,
                       accel_offset: float = 0.0, filter_weight: float = 0.98, cutoff: float = 12.0,
                       fuse: float = 0.3) -> dict:
    """Smooth estimates of the state and its derivatives from one segment.

    Returns
    -------
    dict of ndarray (N,)
        ``theta, omega, x, v, alpha, alpha_dot, vdot, omegadot`` (SI units) and
        ``theta_meas`` (the accelerometer tilt corrected for acceleration).
    """
    dt = obs.dt
    R, g = known.R, known.g
    omega_raw = obs.gyro - gyro_bias
    omega = smooth(omega_raw, dt, cutoff)
    omegadot = np.gradient(omega, dt)
    if obs.alpha is not None:
        alpha = smooth(obs.alpha, dt, cutoff)
    else:
        alpha = np.zeros(obs.n)
    alpha_dot = np.gradient(alpha, dt)
    alpha_dd = np.gradient(alpha_dot, dt)
    vdot = R * (alpha_dd + omegadot)
    # The accelerometer tilt as measured (raw), or recovered by inverting the filter.
    if obs.accel is not None:
        acc = obs.accel
    elif obs.theta_cf is not None and obs.omega_fw is not None and filter_weight < 1.0:
        a = filter_weight
        acc = obs.theta_cf.copy()
        acc[1:] = (obs.theta_cf[1:] - a * (obs.theta_cf[:-1] + obs.omega_fw[1:] * dt)) / (1.0 - a)
    else:
        acc = obs.theta_cf if obs.theta_cf is not None else np.zeros(obs.n)
    acc = smooth(acc, dt, cutoff)
    theta_int = np.concatenate([[0.0], np.cumsum(0.5 * (omega_raw[1:] + omega_raw[:-1]) * dt)])
    theta = acc.copy()
    for _ in range(3):
        s, c = np.sin(theta), np.cos(theta)
        fx = vdot + imu_height * (omegadot * c - omega**2 * s)
        fz = g - imu_height * (omegadot * s + omega**2 * c)
        theta_meas = acc - accel_offset + np.arctan2(fx, fz)
        if obs.alpha is None and obs.accel is None:
            theta_meas = acc
        # Zero-phase complementary fusion: low frequencies from the corrected
        # accelerometer, high frequencies from the integrated gyro.
        theta = theta_int + smooth(theta_meas - theta_int, dt, fuse)
    v = R * (alpha_dot + omega)
    x = R * (alpha + theta)
    return {"theta": theta, "omega": omega, "x": x, "v": v, "alpha": alpha, "alpha_dot": v / R - omega,
            "vdot": vdot, "omegadot": omegadot, "theta_meas": theta_meas}
