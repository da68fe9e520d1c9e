"""Lockstep simulation of a batch of controllers on the identified *linear* model.

The fast model of the global search: ``s_{k+1} = A s_k + B u_k`` (zero-order
hold at the loop rate) per batch element, no dead zone or friction, the
command rounded and saturated like the firmware's PWM. The tilt the
controller sees comes from the *linearized* complementary filter, because
an aggressive controller tuned on the exact tilt fails on the robot: the
accelerometer measures the chassis' own acceleration, so near upright
(``sin theta ~ theta``, ``cos theta ~ 1``, ``f_z ~ g``)::

    theta_acc_k = sat_a(g theta_k - vdot_k - h omegadot_k) / g
    omega_m_k   = sat_w(omega_k)
    theta_e_k   = a (theta_e_{k-1} + omega_m_k dt) + (1 - a) theta_acc_k

with ``(vdot, omegadot)`` the accelerations at the sampling instant under
the command of the previous tick (as in the nonlinear simulator), ``h`` the
IMU height, ``a`` the filter weight, and the MPU-6050's ranges kept
(``sat_w``: +/-250 deg/s, ``sat_a``: +/-2 g): an aggressive controller
drives the tilt rate past the gyro's range, and the filter then loses the
tilt. The wheel speed and position come from the quantized encoder count
``enc = floor((x / R - theta) cpr / 2 pi)`` as in the firmware (a speed gain
that is harmless on exact speed amplifies the 0.056 m/s encoder quantum)::

    speed_k = R (2 pi (enc_k - enc_{k-1}) / (cpr dt) + omega_m_k),   x_m = R (2 pi enc_k / cpr + theta_e_k)
It drives any :class:`~twsbr.plant.control.Controller`, so the same
controller objects run here and in the nonlinear simulator.
"""

from __future__ import annotations

import numpy as np

from twsbr.plant.actuator import quantize_pwm
from twsbr.plant.control import Controller, Measurements
from twsbr.plant.linear import linearize
from twsbr.plant.sensors import ACCEL_LSB_PER_G, G_STANDARD, GYRO_LSB_PER_RAD_S
from twsbr.tuning.cost import CostSpec, RunCostAccumulator

__all__ = ["LinearBatch", "linear_batch", "simulate_linear"]


class LinearBatch:
    """Discrete linear models for a batch: ``A`` (B, 4, 4), ``Bu`` (B, 4).

    Parameters
    ----------
    A : ndarray, shape (B, 4, 4)
    Bu : ndarray, shape (B, 4)
    dt : float
    """

    def __init__(self, A: np.ndarray, Bu: np.ndarray, dt: float, Ac: np.ndarray | None = None,
                 Bc: np.ndarray | None = None, g: np.ndarray | None = None, R: np.ndarray | None = None):
        self.A = np.asarray(A, dtype=float)
        self.Bu = np.asarray(Bu, dtype=float)
        self.dt = float(dt)
        self.Ac = None if Ac is None else np.asarray(Ac, dtype=float)
        self.Bc = None if Bc is None else np.asarray(Bc, dtype=float)
        self.g = None if g is None else np.asarray(g, dtype=float)
        self.R = None if R is None else np.asarray(R, dtype=float)

    def __len__(self) -> int:
        return len(self.A)


def linear_batch(params_list, *, rate: float = 200.0, nominal=None) -> LinearBatch:
    """Linear models of a list of robots (one per batch element).

    Parameters
    ----------
    params_list : sequence of RobotParams
    rate : float
        Loop rate [Hz].
    nominal : LinearModel, optional
        If given, used for every element whose parameters equal the first
        element's (the identified linear model of the model file).
    """
    cache: dict = {}
    mats = []
    first = tuple(params_list[0].to_dict().values())
    for p in params_list:
        key = tuple(p.to_dict().values())
        if key not in cache:
            lm = nominal if (nominal is not None and key == first) else linearize(p, rate=rate)
            cache[key] = (lm.A, lm.B[:, 0], lm.Ac, lm.Bc[:, 0])
        mats.append(cache[key])
    A, B, Ac, Bc = (np.stack([m[i] for m in mats]) for i in range(4))
    g = np.array([p.g for p in params_list])
    R = np.array([p.R for p in params_list])
    return LinearBatch(A, B, 1.0 / rate, Ac=Ac, Bc=Bc, g=g, R=R)


def simulate_linear(controller: Controller, plants: LinearBatch, s0: np.ndarray, steps: int, *,
                    cost: CostSpec | None = None, record: bool = False, sensors=None):
    """Run a batch of closed loops on linear models in lockstep.

    Parameters
    ----------
    controller : Controller
        Vectorized over the batch (reset here).
    plants : LinearBatch
        ``B`` models.
    s0 : ndarray, shape (B, 4)
        Initial states ``[x, theta, v, omega]``.
    steps : int
        Ticks to simulate.
    cost : CostSpec, optional
        If given, the per-run costs are accumulated.
    record : bool
        Also return the trajectories.
    sensors : SensorConfig, optional
        IMU height and filter weight of the linearized complementary filter;
        None: the controller sees the exact tilt.

    Returns
    -------
    dict
        ``"cost"`` (B,) and ``"fell"`` (B,) if ``cost`` was given; ``"t"`` (T,),
        ``"state"`` (B, T, 4), ``"u"`` (B, T) if ``record``.
    """
    B = len(plants)
    s = np.array(s0, dtype=float).reshape(B, 4)
    dt = plants.dt
    controller.reset(B)
    zeros3 = np.zeros((B, 3), dtype=np.int64)
    zeros = np.zeros(B, dtype=np.int64)
    acc = RunCostAccumulator(cost, B, steps, dt) if cost is not None else None
    if record:
        states = np.empty((B, steps, 4))
        us = np.empty((B, steps))
    AT = np.ascontiguousarray(np.transpose(plants.A, (0, 2, 1)))
    filt = sensors is not None and plants.Ac is not None
    if filt:
        R = plants.R
        cpr = float(sensors.counts_per_rev)
        enc_prev = None
        a = float(sensors.filter_weight)
        h = float(sensors.imu_height)
        # theta_acc = theta - c_s . s - c_u u_prev, from rows 2 and 3 of (Ac, Bc).
        cs = (plants.Ac[:, 2, :] + h * plants.Ac[:, 3, :]) / plants.g[:, None]
        cu = (plants.Bc[:, 2] + h * plants.Bc[:, 3]) / plants.g
        theta_e = s[:, 1].copy()
        w_max = 32767.0 / GYRO_LSB_PER_RAD_S
        f_max = 32767.0 / ACCEL_LSB_PER_G * G_STANDARD / plants.g
    u = np.zeros(B)
    for k in range(steps):
        if filt:
            w_m = np.clip(s[:, 3], -w_max, w_max)
            theta_acc = np.clip(s[:, 1] - np.einsum("bi,bi->b", cs, s) - cu * u, -f_max, f_max)
            if k == 0:
                theta_e = s[:, 1].copy()
            else:
                theta_e = a * (theta_e + w_m * dt) + (1.0 - a) * theta_acc
            th_m = theta_e
            enc = np.floor((s[:, 0] / R - s[:, 1]) * (cpr / (2 * np.pi)))
            d_enc = enc - (enc if enc_prev is None else enc_prev)
            enc_prev = enc
            speed = R * (d_enc * (2 * np.pi / (cpr * dt)) + w_m)
            x_m = R * (enc * (2 * np.pi / cpr) + theta_e)
        else:
            th_m = s[:, 1].copy()
            w_m = s[:, 3].copy()
            speed = s[:, 2].copy()
            x_m = s[:, 0].copy()
        meas = Measurements(theta=th_m, omega=w_m, speed=speed, x=x_m,
                            accel_raw=zeros3, gyro_raw=zeros3, enc=zeros, dt=dt)
        u = quantize_pwm(controller.step(meas)).astype(float)
        if acc is not None:
            acc.update(s[:, 1], u, s[:, 0])
        if record:
            states[:, k] = s
            us[:, k] = u
        s = np.einsum("bi,bij->bj", s, AT) + plants.Bu * u[:, None]
        # A diverged run stays diverged (and counts as a fall), without overflow warnings.
        s = np.clip(np.nan_to_num(s, nan=1e3), -1e3, 1e3)
    out: dict = {}
    if acc is not None:
        out["cost"] = acc.costs()
        out["fell"] = acc.fell()
    if record:
        out.update(t=np.arange(steps) * dt, state=states, u=us)
    return out
