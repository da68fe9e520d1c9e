"""Shared helpers of the identification tests: simulated closed-loop logs with known truth.

Uses the batch simulator :mod:`twsbr.plant.simulate` when available; until it
landed a short closed-loop loop built from the plant functions stood in.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy.linalg import solve_discrete_are

from twsbr.plant import RobotParams, SensorConfig, linearize
from twsbr.plant.actuator import effective_pwm, quantize_pwm
from twsbr.plant.dynamics import accelerations
from twsbr.plant.sensors import (
    GYRO_LSB_PER_RAD_S,
    ComplementaryFilter,
    accel_tilt,
    encoder_counts,
    gyro_rate,
    imu_raw,
)

__all__ = ["draw_params", "lqr_gains", "simulate_logs", "TRUTH_NAMES"]

TRUTH_NAMES = ("l", "Jc", "Ku", "mu0", "mu1", "dead", "coulomb")


def draw_params(rng, *, dead: bool = True, base: RobotParams | None = None) -> RobotParams:
    """Parameters drawn away from the defaults (+/-15..35 % on each identifiable one)."""
    base = base or RobotParams()
    out = {}
    for name in TRUTH_NAMES:
        sign = rng.choice([-1.0, 1.0])
        out[name] = getattr(base, name) * (1.0 + sign * rng.uniform(0.15, 0.35))
    if not dead:
        out["dead"] = 0.0
    return base.replace(**out)


def lqr_gains(p: RobotParams, *, rate: float = 200.0, q=(200.0, 2000.0, 10.0, 10.0), r: float = 1e-3):
    """LQR state-feedback gains ``u = -K s`` on the linearization (s = [x, theta, v, omega])."""
    lm = linearize(p, rate=rate)
    P = solve_discrete_are(lm.A, lm.B, np.diag(q), np.array([[r]]))
    K = np.linalg.solve(lm.B.T @ P @ lm.B + r, lm.B.T @ P @ lm.A)
    return K.ravel()


def simulate_logs(params, excitation, *, rate=200.0, sensors: SensorConfig | None = None, gains=None,
                  seed=0, substeps=4, theta0=0.02):
    """Closed-loop logs of a batch of robots under state feedback plus excitation.

    Parameters
    ----------
    params : list of RobotParams
    excitation : ndarray, shape (B, n) or (n,)
        Excitation r added to the controller output [counts].
    gains : ndarray, shape (B, 4) or (4,), optional
        ``u = -K [x, theta, v, omega] + r`` on the firmware's measurements;
        default: LQR on each robot's nominal (default) model.

    Returns
    -------
    list of pandas.DataFrame
        Canonical log tables with raw columns.
    """
    sensors = sensors or SensorConfig()
    B = len(params)
    r_all = np.broadcast_to(np.asarray(excitation, dtype=float), (B, np.shape(excitation)[-1]))
    n = r_all.shape[1]
    dt = 1.0 / rate
    keys = RobotParams.names()
    pd_ = {k: np.array([getattr(p, k) for p in params]) for k in keys}
    if gains is None:
        gains = lqr_gains(RobotParams(), rate=rate)
    K = np.broadcast_to(np.asarray(gains, dtype=float), (B, 4))
    rng = np.random.default_rng(seed)
    gbias = rng.standard_normal(B) * sensors.gyro_bias_std
    aoff = rng.standard_normal(B) * sensors.accel_offset_std
    calib = gbias * 131.0 + rng.standard_normal(B) * sensors.gyro_noise * 131.0 / math.sqrt(sensors.calib_samples)
    state = np.zeros((B, 4))
    state[:, 1] = theta0
    cf = ComplementaryFilter(sensors.filter_weight, dt)
    u_prev = np.zeros(B)
    cols = {k: np.zeros((B, n)) for k in ("u", "r", "theta", "omega", "x", "v", "acc_x", "acc_y", "acc_z",
                                          "gyro_x", "gyro_y", "gyro_z", "enc_l", "enc_r", "true_theta")}
    x_prev = None
    h = dt / substeps
    for k in range(n):
        tau_prev = pd_["Ku"] * effective_pwm(u_prev, pd_["dead"])
        vd, wd = accelerations(state[:, 1], state[:, 2], state[:, 3], tau_prev, pd_)
        acc, gyr = imu_raw(state[:, 1], state[:, 3], vd, wd, imu_height=sensors.imu_height, gyro_bias=gbias,
                           accel_offset=aoff, accel_noise=sensors.accel_noise, gyro_noise=sensors.gyro_noise,
                           rng=rng, g=pd_["g"])
        enc = encoder_counts(state[:, 0], state[:, 1], pd_["R"], sensors.counts_per_rev)
        th_acc = accel_tilt(acc)
        omega_m = gyro_rate(gyr, calib)
        if k == 0:
            cf.reset(th_acc)
        theta_est = cf.update(omega_m, th_acc)
        x_m = pd_["R"] * (enc * 2 * math.pi / sensors.counts_per_rev + theta_est)
        v_m = np.zeros(B) if x_prev is None else (x_m - x_prev) / dt
        x_prev = x_m
        meas = np.stack([x_m, theta_est, v_m, omega_m], axis=1)
        u = quantize_pwm(-(K * meas).sum(axis=1) + r_all[:, k]).astype(float)
        for name, val in (("u", u), ("r", r_all[:, k]), ("theta", theta_est), ("omega", omega_m), ("x", x_m),
                          ("v", v_m), ("acc_x", acc[:, 0]), ("acc_y", acc[:, 1]), ("acc_z", acc[:, 2]),
                          ("gyro_x", gyr[:, 0]), ("gyro_y", gyr[:, 1]), ("gyro_z", gyr[:, 2]), ("enc_l", enc),
                          ("enc_r", enc), ("true_theta", state[:, 1])):
            cols[name][:, k] = val
        tau = pd_["Ku"] * effective_pwm(u, pd_["dead"])
        for _ in range(substeps):
            s = state

            def f(s):
                a, b = accelerations(s[:, 1], s[:, 2], s[:, 3], tau, pd_)
                return np.stack([s[:, 2], s[:, 3], a, b], axis=1)

            k1 = f(s)
            k2 = f(s + 0.5 * h * k1)
            k3 = f(s + 0.5 * h * k2)
            k4 = f(s + h * k3)
            state = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        u_prev = u
    out = []
    t = np.arange(n) * dt
    for b in range(B):
        df = pd.DataFrame({"t": t, **{name: cols[name][b] for name in cols}})
        for name in ("acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z", "enc_l", "enc_r"):
            df[name] = df[name].astype(np.int64)
        df.attrs["rate"] = rate
        df.attrs["truth"] = params[b].to_dict()
        df.attrs["gyro_bias_dps"] = float(gbias[b])
        df.attrs["accel_offset_g"] = float(aoff[b])
        out.append(df)
    return out
