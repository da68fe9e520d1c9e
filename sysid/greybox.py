"""Grey-box estimation of the physical parameters: prediction error on short windows.

The robot is open-loop unstable and the data are closed-loop, so the model
is never simulated over a long horizon. Each continuous segment is tiled into
windows a few unstable time constants long (``exp(lambda_max * T) ~ growth``);
every window gets its own free initial state ``[x, theta, v, omega]``, and
the nonlinear model of :mod:`twsbr.plant` (actuator with dead zone, Lagrange
dynamics with viscous and Coulomb friction, RK4 over each control tick with
the logged, applied command held) predicts the window's measurements through
the sensor model (:mod:`twsbr.sysid.measurements`). All windows share the
physical parameters ``l, Jc, Ku, mu0, mu1, dead, coulomb`` and the sensor
nuisance parameters (gyro bias, accelerometer offset, IMU height, filter
weight).

Why this is consistent in closed loop: the command is measured exactly and
used as a known input; the prediction at tick k depends only on commands
before k, which depend on measurement noise before k, so the residual at k
(measurement noise) is uncorrelated with the prediction's sensitivity. A
window short enough that the unstable mode grows only ``growth``-fold keeps
the problem well conditioned, which long simulations of an unstable plant
are not.

The weighted least-squares problem is solved by Levenberg-Marquardt with the
window states eliminated by Schur complement (cost linear in the number of
windows); all windows and all finite-difference perturbations are simulated
in one vectorized batch. Channel weights are re-estimated from the residuals
(iteratively reweighted). Uncertainty: :mod:`twsbr.sysid.uncertainty`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from twsbr.errors import IdentificationError
from twsbr.plant.actuator import effective_pwm
from twsbr.plant.dynamics import accelerations
from twsbr.plant.linear import linearize
from twsbr.plant.params import PARAM_UNITS, RobotParams
from twsbr.sysid.initial import InitialEstimate
from twsbr.sysid.measurements import Observations, SensorSetup, accel_tilt_model, reconstruct_states
from twsbr.sysid.uncertainty import (
    CovarianceResult,
    ParameterEstimate,
    parameter_estimates,
    profiled_covariance,
    profiled_normal_equations,
)

__all__ = [
    "PHYSICAL",
    "NUISANCE",
    "Windows",
    "make_windows",
    "simulate_windows",
    "GreyBoxResult",
    "GreyBoxEstimator",
    "PER_LOG",
    "base_name",
    "resolve_per_log",
    "refit_nuisance",
]

#: Physical parameters the grey-box fit can estimate.
PHYSICAL = ("l", "Jc", "Ku", "mu0", "mu1", "dead", "coulomb")
#: Sensor nuisance parameters.
NUISANCE = ("gyro_bias", "accel_offset", "imu_height", "filter_weight")
#: Nuisance parameters that differ per log (a power cycle): ``gyro_bias#1`` is log 1's.
PER_LOG = ("gyro_bias", "accel_offset")


def base_name(name: str) -> str:
    """``gyro_bias#2`` -> ``gyro_bias``."""
    return name.split("#", 1)[0]


def resolve_per_log(P: dict, log: np.ndarray | None) -> dict:
    """Replace per-log entries (``gyro_bias#i``) by one (S, B) array over the windows."""
    out = dict(P)
    for g in PER_LOG:
        keys = [k for k in P if k.startswith(g + "#")]
        if not keys:
            continue
        B = max(int(np.shape(P[k])[-1]) if np.ndim(P[k]) else 1 for k in keys)
        arr = np.zeros((len(log), B))
        for k in keys:
            rows = log == int(k.split("#", 1)[1])
            arr[rows] = np.broadcast_to(np.atleast_2d(np.asarray(P[k], dtype=float)), (1, B))
            del out[k]
        out[g] = arr
    return out

_TYPICAL = {"l": 0.02, "Jc": 8e-4, "Ku": 2.5e-3, "mu0": 0.1, "mu1": 0.01, "dead": 5.0, "coulomb": 2e-3,
            "gyro_bias": 0.02, "accel_offset": 0.01, "imu_height": 0.05, "filter_weight": 0.02}
_LOWER = {"l": 0.0, "Jc": 0.0, "Ku": 1e-7, "mu0": 0.0, "mu1": 0.0, "dead": 0.0, "coulomb": 0.0,
          "gyro_bias": -np.inf, "accel_offset": -np.inf, "imu_height": -0.5, "filter_weight": 0.0}
_UPPER = {"l": 1.0, "Jc": 1.0, "Ku": 1.0, "mu0": 100.0, "mu1": 10.0, "dead": 250.0, "coulomb": 10.0,
          "gyro_bias": np.inf, "accel_offset": np.inf, "imu_height": 0.5, "filter_weight": 0.9999}
_UNITS = dict(PARAM_UNITS, gyro_bias="rad/s", accel_offset="g", imu_height="m", filter_weight="-")
_ZSCALE = np.array([0.01, 0.01, 0.1, 0.1])
_CHANNEL_UNITS = {"gyro": "rad/s", "accel": "rad", "cf": "rad", "enc": "rad"}


@dataclass(frozen=True)
class Windows:
    """Measurements tiled into fixed-length windows (padded and masked).

    Attributes
    ----------
    U, Uprev : ndarray, shape (S, L)
        Applied command at each tick, and the one before it [counts].
    Y : dict of ndarray (S, L)
        Measured channels (see :class:`twsbr.sysid.measurements.Observations`).
    M : dict of ndarray (S, L)
        1.0 where a channel's sample is used, 0.0 elsewhere.
    cf_prev, omega_fw : ndarray (S, L) or None
        Previous firmware tilt and the firmware's rate, for the ``cf`` channel.
    start : ndarray of int (S, 2)
        (observation index, row) of each window's first sample.
    dt : float
    """

    U: np.ndarray
    Uprev: np.ndarray
    Y: dict
    M: dict
    cf_prev: np.ndarray | None
    omega_fw: np.ndarray | None
    start: np.ndarray
    dt: float
    log: np.ndarray | None = None

    @property
    def shape(self) -> tuple:
        return self.U.shape

    @property
    def channels(self) -> tuple:
        return tuple(self.Y)


def make_windows(obs_list, length: int) -> Windows:
    """Tile each segment into windows of ``length`` samples (the remainder joins the last one)."""
    if not obs_list:
        raise IdentificationError("no usable segment")
    channels = obs_list[0].channels
    for o in obs_list:
        if o.channels != channels:
            raise IdentificationError("the logs carry different columns; identify them separately")
    spans = []
    for i, o in enumerate(obs_list):
        n = o.n
        if n < 4:
            continue
        starts = list(range(0, n, length))
        if len(starts) > 1 and n - starts[-1] < length // 3:
            starts.pop()
        for j, s in enumerate(starts):
            e = starts[j + 1] if j + 1 < len(starts) else n
            spans.append((i, s, e))
    if not spans:
        raise IdentificationError("the segments are too short for the grey-box fit")
    L = max(e - s for _, s, e in spans)
    S = len(spans)
    U = np.zeros((S, L))
    Up = np.zeros((S, L))
    Y = {c: np.zeros((S, L)) for c in channels}
    M = {c: np.zeros((S, L)) for c in channels}
    cf_prev = np.zeros((S, L)) if "cf" in channels else None
    ofw = np.zeros((S, L)) if "cf" in channels else None
    for k, (i, s, e) in enumerate(spans):
        o = obs_list[i]
        m = e - s
        U[k, :m] = o.u[s:e]
        Up[k, 0] = o.u[s - 1] if s > 0 else o.u_prev
        Up[k, 1:m] = o.u[s:e - 1]
        src = {"gyro": o.gyro, "accel": o.accel, "cf": o.theta_cf, "enc": o.alpha}
        for c in channels:
            Y[c][k, :m] = src[c][s:e]
            M[c][k, :m] = 1.0
        if cf_prev is not None:
            cf_prev[k, 1:m] = o.theta_cf[s:e - 1]
            ofw[k, :m] = o.omega_fw[s:e]
            if s > 0:
                cf_prev[k, 0] = o.theta_cf[s - 1]
            else:
                M["cf"][k, 0] = 0.0
        if s == 0 and "accel" in channels:
            M["accel"][k, 0] = 0.0  # the command before the segment is not known
    return Windows(U=U, Uprev=Up, Y=Y, M=M, cf_prev=cf_prev, omega_fw=ofw,
                   start=np.array([(i, s) for i, s, _ in spans], dtype=np.int64), dt=obs_list[0].dt,
                   log=np.array([obs_list[i].log for i, _, _ in spans], dtype=np.int64))


def simulate_windows(win: Windows, P: dict, z: np.ndarray, known: RobotParams, *, accel_lag: int = 1,
                     substeps: int = 1, states: bool = False):
    """Predict every window's measurements for a batch of parameter sets.

    Parameters
    ----------
    win : Windows
    P : dict
        Parameter values (``PHYSICAL`` and ``NUISANCE`` names), floats or
        arrays of shape (1, B) or (S, B).
    z : ndarray, shape (S, B, 4)
        Initial states ``[x, theta, v, omega]`` of each window and batch member.
    known : RobotParams
        The known masses, radius and gravity.
    accel_lag : int
        See :class:`twsbr.sysid.measurements.SensorSetup`.
    substeps : int
        RK4 steps per control tick.
    states : bool
        Also return the simulated states (S, B, L, 4).

    Returns
    -------
    dict of ndarray (S, B, L)
        Predicted channels.
    """
    S, L = win.U.shape
    dt = win.dt
    if win.log is not None:
        P = resolve_per_log(P, win.log)
    pd_ = {"m": known.m, "M": known.M, "R": known.R, "Jw": known.Jw, "g": known.g,
           "l": P["l"], "Jc": P["Jc"], "mu0": P["mu0"], "mu1": P["mu1"], "coulomb": P["coulomb"]}
    Ku, dead = P["Ku"], P["dead"]
    R, g = known.R, known.g
    chans = win.channels
    B = z.shape[1]
    out = {c: np.empty((S, B, L)) for c in chans}
    traj = np.empty((S, B, L, 4)) if states else None
    x, th, v, w = (z[..., i].copy() for i in range(4))
    h = dt / substeps
    need_acc = "accel" in chans or "cf" in chans
    with np.errstate(over="ignore", invalid="ignore"):
        for j in range(L):
            if states:
                traj[:, :, j] = np.stack([x, th, v, w], axis=-1)
            if "gyro" in chans:
                out["gyro"][:, :, j] = w + P["gyro_bias"]
            if "enc" in chans:
                out["enc"][:, :, j] = x / R - th
            tau = Ku * effective_pwm(win.U[:, j:j + 1], dead)
            vd1, wd1 = accelerations(th, v, w, tau, pd_)
            if need_acc:
                if accel_lag:
                    tau_p = Ku * effective_pwm(win.Uprev[:, j:j + 1], dead)
                    vda, wda = accelerations(th, v, w, tau_p, pd_)
                else:
                    vda, wda = vd1, wd1
                tilt = accel_tilt_model(th, w, vda, wda, imu_height=P["imu_height"],
                                        accel_offset=P["accel_offset"], g=g)
                if "accel" in chans:
                    out["accel"][:, :, j] = tilt
                if "cf" in chans:
                    a = P["filter_weight"]
                    out["cf"][:, :, j] = a * (win.cf_prev[:, j:j + 1] + win.omega_fw[:, j:j + 1] * dt) + (1 - a) * tilt
            for sub in range(substeps):
                if sub:
                    vd1, wd1 = accelerations(th, v, w, tau, pd_)
                k1 = (v, w, vd1, wd1)
                t2 = th + 0.5 * h * w
                v2, w2 = v + 0.5 * h * vd1, w + 0.5 * h * wd1
                a2, b2 = accelerations(t2, v2, w2, tau, pd_)
                t3 = th + 0.5 * h * w2
                v3, w3 = v + 0.5 * h * a2, w + 0.5 * h * b2
                a3, b3 = accelerations(t3, v3, w3, tau, pd_)
                t4 = th + h * w3
                v4, w4 = v + h * a3, w + h * b3
                a4, b4 = accelerations(t4, v4, w4, tau, pd_)
                x = x + h / 6 * (k1[0] + 2 * v2 + 2 * v3 + v4)
                th = th + h / 6 * (k1[1] + 2 * w2 + 2 * w3 + w4)
                v = v + h / 6 * (vd1 + 2 * a2 + 2 * a3 + a4)
                w = w + h / 6 * (wd1 + 2 * b2 + 2 * b3 + b4)
    if states:
        return out, traj
    return out


@dataclass(frozen=True)
class GreyBoxResult:
    """Result of :class:`GreyBoxEstimator`.

    Attributes
    ----------
    params : RobotParams
        The full robot: known values plus the estimates.
    estimates : dict of ParameterEstimate
        Every estimated parameter (physical and nuisance) with its uncertainty.
    fixed : dict
        Parameters held at given values (not estimated).
    covariance : CovarianceResult
    sigma : dict
        Residual standard deviation of each channel (its unit in ``channel_units``).
    window : float
        Window length [s].
    windows : int
        Number of windows.
    iterations : int
    converged : bool
    cost : float
        Final weighted cost (sum of squared normalized residuals).
    seconds : float
        Wall time of the fit [s].
    setup : SensorSetup
        Sensor settings with the estimated nuisance values filled in.
    substeps : int
        RK4 steps per tick the model was integrated with.
    residuals : dict of ndarray (S, L)
        Final unweighted residuals (masked samples are NaN); not serialized.
    """

    params: RobotParams
    estimates: dict
    fixed: dict
    covariance: CovarianceResult
    sigma: dict
    window: float
    windows: int
    iterations: int
    converged: bool
    cost: float
    seconds: float
    setup: SensorSetup
    substeps: int = 2
    residuals: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def nuisance(self) -> dict:
        """Estimated or fixed nuisance values by name."""
        out = {k: v.value for k, v in self.estimates.items() if base_name(k) in NUISANCE}
        out.update({k: v for k, v in self.fixed.items() if base_name(k) in NUISANCE})
        return out

    def nuisance_for(self, log: int = 0) -> dict:
        """Nuisance values with plain names for one log (its own gyro bias and offset)."""
        out = {}
        for k, v in self.nuisance.items():
            b = base_name(k)
            if k == b:
                out.setdefault(b, v)
            elif k == f"{b}#{log}":
                out[b] = v
        for g in PER_LOG:
            if g not in out:
                vals = [v for k, v in self.nuisance.items() if base_name(k) == g]
                out[g] = float(np.mean(vals)) if vals else 0.0
        return out

    def to_dict(self) -> dict:
        return {
            "params": self.params.to_dict(),
            "estimates": {k: v.to_dict() for k, v in self.estimates.items()},
            "fixed": dict(self.fixed),
            "covariance": self.covariance.to_dict(),
            "sigma": dict(self.sigma),
            "channel_units": {k: _CHANNEL_UNITS[k] for k in self.sigma},
            "window": self.window,
            "windows": self.windows,
            "iterations": self.iterations,
            "converged": self.converged,
            "cost": self.cost,
            "seconds": self.seconds,
            "setup": self.setup.to_dict(),
            "substeps": self.substeps,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "GreyBoxResult":
        return cls(params=RobotParams.from_dict(d["params"]),
                   estimates={k: ParameterEstimate.from_dict(v) for k, v in d["estimates"].items()},
                   fixed=dict(d.get("fixed", {})), covariance=CovarianceResult.from_dict(d["covariance"]),
                   sigma=dict(d["sigma"]), window=float(d["window"]), windows=int(d["windows"]),
                   iterations=int(d["iterations"]), converged=bool(d["converged"]), cost=float(d["cost"]),
                   seconds=float(d["seconds"]), setup=SensorSetup.from_dict(d["setup"]),
                   substeps=int(d.get("substeps", 2)))


class GreyBoxEstimator:
    """Windowed prediction-error estimator of the nonlinear robot model.

    Parameters
    ----------
    known : RobotParams
        Known ``m, M, R, Jw, g``; also the values of parameters in ``fixed``.
    setup : SensorSetup
        Sensor knowledge (a known ``imu_height`` or ``filter_weight`` is not estimated).
    fixed : sequence of str
        Physical or nuisance parameters held at their given values.
    window : float, optional
        Window length [s]; default from the initial estimate's unstable pole and ``growth``.
    growth : float
        Growth of the unstable mode over one window when ``window`` is not given.
    max_iter : int
        Levenberg-Marquardt iterations per reweighting pass.
    coarse_windows : int
        Windows used by the coarse first stage (a subset, one RK4 step per tick).
    coarse_growth : float
        Growth of the unstable mode over a window of the coarse stage (short
        windows keep the problem nearly linear in the states from a rough start).
    substeps : int
        RK4 steps per tick.
    rel_tol : float
        Relative standard error above which a parameter is flagged not identifiable.
    whiten : sequence of str
        Channels whose residuals get an AR(1) noise model (prewhitening).
    inflate : dict, optional
        Factor on the residual standard deviation of each channel when
        weighting (default ``{"enc": 3}``: encoder quantization fed back by the
        controller's speed path is coloured and correlated with the command,
        so white-noise weighting would overstate its information and bias the
        fit).
    block : float
        Length of the blocks of consecutive windows the robust covariance is
        clustered over [s].
    """

    def __init__(self, known: RobotParams, *, setup: SensorSetup | None = None, fixed=(), window=None,
                 growth: float = 40.0, max_iter: int = 30, coarse_windows: int = 60, coarse_growth: float = 5.0, substeps: int = 2,
                 rel_tol: float = 0.25, whiten=(), inflate=None, block: float = 2.0):
        self.known = known
        self.setup = setup or SensorSetup()
        self.fixed = tuple(fixed)
        self.window = window
        self.growth = growth
        self.max_iter = max_iter
        self.coarse_windows = coarse_windows
        self.coarse_growth = coarse_growth
        self.substeps = substeps
        self.rel_tol = rel_tol
        self._verbose = False
        self.whiten = tuple(whiten)
        self.block = float(block)
        self.inflate = dict({"enc": 3.0} if inflate is None else inflate)
        self._rho = {}
        self._sub = substeps

    # -- set-up -------------------------------------------------------------
    def _free_names(self, channels, logs=(0,)) -> list:
        names = [p for p in PHYSICAL if p not in self.fixed]
        tag = (lambda g: [g]) if len(logs) == 1 else (lambda g: [f"{g}#{i}" for i in logs])  # noqa: E731
        names += tag("gyro_bias")
        if "accel" in channels or "cf" in channels:
            names += tag("accel_offset")
            if self.setup.imu_height is None and "imu_height" not in self.fixed:
                names.append("imu_height")
        if "cf" in channels and self.setup.filter_weight is None and "filter_weight" not in self.fixed:
            names.append("filter_weight")
        return [n for n in names if n not in self.fixed]

    def _window_length(self, params: dict, dt: float, growth: float | None = None) -> int:
        if self.window is not None and growth is None:
            return max(int(round(self.window / dt)), 8)
        try:
            rp = self.known.replace(**{k: max(v, 0.0) for k, v in params.items() if k in PHYSICAL})
            lam = float(np.max(np.real(linearize(rp, rate=1.0 / dt).poles)))
        except Exception:  # noqa: BLE001 - a bad initial estimate only changes the window length
            lam = 8.0
        lam = min(max(lam, 2.0), 40.0)
        return int(np.clip(round(math.log(growth or self.growth) / lam / dt), 16, 200))

    # -- core ---------------------------------------------------------------
    def _predict(self, win, names, theta, z, base, batch_params=None, substeps=None):
        P = dict(base)
        if batch_params is None:
            for n, v in zip(names, theta):
                P[n] = float(v)
        else:
            P.update(batch_params)
        return simulate_windows(win, P, z, self.known, accel_lag=self.setup.accel_lag,
                                substeps=substeps or self._sub)

    def _errors(self, win, pred, b=0):
        """Unweighted residuals per channel (S, L), zero where masked."""
        out = {}
        for c in win.channels:
            e = np.where(win.M[c] > 0, win.Y[c] - pred[c][:, b, :], 0.0)
            out[c] = np.nan_to_num(e, nan=1e3, posinf=1e3, neginf=-1e3)
        return out

    def _filt(self, c, x, mask):
        """Prewhitening of channel ``c`` along the window axis (last): ``x_t - rho x_{t-1}``."""
        rho = self._rho.get(c, 0.0)
        if rho == 0.0:
            return x
        y = x.copy()
        y[..., 1:] -= rho * x[..., :-1]
        y[..., 0] *= math.sqrt(max(1.0 - rho * rho, 1e-6))
        return y * mask

    def _weighted(self, win, err, wts):
        S = win.U.shape[0]
        return np.stack([self._filt(c, err[c], win.M[c]) * wts[c] for c in win.channels],
                        axis=-1).reshape(S, -1)

    def _rms(self, win, err):
        return {c: float(np.sqrt(np.sum(self._filt(c, err[c], win.M[c]) ** 2) / max(np.sum(win.M[c]), 1.0)))
                for c in win.channels}

    def _update_rho(self, win, err):
        """Lag-1 autocorrelation of each prewhitened channel's residuals (the AR(1) noise model)."""
        for c in self.whiten:
            if c not in win.channels:
                continue
            e, m = err[c], win.M[c]
            both = m[:, 1:] * m[:, :-1]
            num = float(np.sum(e[:, 1:] * e[:, :-1] * both))
            den = float(np.sum(e[:, :-1] ** 2 * both))
            self._rho[c] = float(np.clip(num / den, 0.0, 0.98)) if den > 0 else 0.0

    def _jacobian(self, win, names, theta, z, base, wts):
        S, L = win.U.shape
        Pn = len(names)
        B = 1 + Pn + 4
        hp = np.array([1e-6 * max(abs(t), _TYPICAL[base_name(n)]) for n, t in zip(names, theta)])
        bp = {}
        for i, n in enumerate(names):
            col = np.full((1, B), float(theta[i]))
            col[0, 1 + i] += hp[i]
            bp[n] = col
        zz = np.repeat(z[:, None, :], B, axis=1)
        hz = 1e-6 * _ZSCALE
        for k in range(4):
            zz[:, 1 + Pn + k, k] += hz[k]
        P = dict(base)
        P.update(bp)
        pred = simulate_windows(win, P, zz, self.known, accel_lag=self.setup.accel_lag, substeps=self._sub)
        chans = win.channels
        W = np.stack([np.where(win.M[c] > 0, wts[c], 0.0) for c in chans], axis=-1)  # (S, L, C)
        Yh = np.stack([pred[c] for c in chans], axis=-1)  # (S, B, L, C)
        Yh = np.nan_to_num(Yh, nan=0.0, posinf=0.0, neginf=0.0)
        D = (Yh[:, 1:] - Yh[:, :1]) * W[:, None]
        Y = np.stack([win.Y[c] for c in chans], axis=-1)
        R0 = np.where(W > 0, (Y - Yh[:, 0]) * W, 0.0)
        for j, c in enumerate(chans):
            if self._rho.get(c, 0.0):
                D[..., j] = self._filt(c, D[..., j].transpose(0, 1, 2), win.M[c][:, None, :])
                R0[..., j] = self._filt(c, R0[..., j], win.M[c])
        if Pn:
            Jp = (D[:, :Pn] / hp[None, :, None, None]).reshape(S, Pn, -1).transpose(0, 2, 1)
        else:
            Jp = np.zeros((S, D.shape[2] * D.shape[3], 0))
        Jz = (D[:, Pn:] / hz[None, :, None, None]).reshape(S, 4, -1).transpose(0, 2, 1)
        r = R0.reshape(S, -1)
        return Jp, Jz, r

    def _lm(self, win, names, theta, z, base, wts, *, max_iter, fit_params=True, adapt=False, lam=1e-3):
        """Levenberg-Marquardt on (theta, z); with ``adapt`` the channel weights follow the residuals."""
        lo = np.array([_LOWER[base_name(n)] for n in names])
        hi = np.array([_UPPER[base_name(n)] for n in names])
        err = self._errors(win, self._predict(win, names, theta, z[:, None, :], base))

        def reweight(err):
            old_rho = dict(self._rho)
            self._update_rho(win, err)
            new = {c: 1.0 / max(sd, 1e-12) / self.inflate.get(c, 1.0) for c, sd in self._rms(win, err).items()}
            if all(abs(new[c] / wts[c] - 1.0) <= 0.03 for c in new) and all(
                    abs(self._rho.get(c, 0.0) - old_rho.get(c, 0.0)) < 0.02 for c in self._rho):
                self._rho = old_rho
                return False
            wts.update(new)
            return True

        if adapt:
            reweight(err)
        r = self._weighted(win, err, wts)
        cost = float(np.sum(r * r))
        it, converged = 0, False
        for it in range(1, max_iter + 1):
            Jp, Jz, r = self._jacobian(win, names, theta, z, base, wts)
            if not fit_params:
                Jp = Jp[:, :, :0]
            improved = False
            for _ in range(10):
                at_lo = theta <= lo + 1e-15
                at_hi = theta >= hi - 1e-15
                dp, dz, _, _ = profiled_normal_equations(Jp, Jz, r, damping=lam)
                if fit_params:
                    push = (at_lo & (dp < 0)) | (at_hi & (dp > 0))
                    if push.any():
                        dp, dz, _, _ = profiled_normal_equations(Jp, Jz, r, damping=lam, active=push)
                    t_new = np.clip(theta + dp, lo, hi)
                else:
                    t_new = theta
                z_new = z + dz
                err_new = self._errors(win, self._predict(win, names, t_new, z_new[:, None, :], base))
                r_new = self._weighted(win, err_new, wts)
                c_new = float(np.sum(r_new * r_new))
                if self._verbose:
                    print("  lm", it, lam, cost, c_new, fit_params)
                if np.isfinite(c_new) and c_new < cost:
                    gain = cost - c_new
                    theta, z, cost, err = t_new, z_new, c_new, err_new
                    lam = max(lam / 4.0, 1e-9)
                    improved = True
                    break
                lam *= 6.0
            if not improved:
                converged = True
                break
            if adapt and reweight(err):
                r = self._weighted(win, err, wts)
                cost = float(np.sum(r * r))
                continue
            # Converged when the cost (chi-square units once reweighted) stops moving.
            if gain < 0.02 * cost / max(r.size, 1) + 1e-12 * cost:
                converged = True
                break
        return theta, z, cost, it, converged

    def _reweight(self, win, names, theta, z, base, wts) -> float:
        """Set each channel's weight to 1 / its residual RMS (times ``inflate``); returns the largest change."""
        err = self._errors(win, self._predict(win, names, theta, z[:, None, :], base))
        self._update_rho(win, err)
        change = 0.0
        for c, sd in self._rms(win, err).items():
            w_new = 1.0 / max(sd, 1e-12) / self.inflate.get(c, 1.0)
            change = max(change, abs(w_new / wts[c] - 1.0))
            wts[c] = w_new
        return change

    @staticmethod
    def _prefix(win: Windows, n: int) -> Windows:
        """The first ``n`` samples of every window."""
        cut = lambda a: None if a is None else a[:, :n]  # noqa: E731
        return Windows(U=win.U[:, :n], Uprev=win.Uprev[:, :n], Y={c: v[:, :n] for c, v in win.Y.items()},
                       M={c: v[:, :n] for c, v in win.M.items()}, cf_prev=cut(win.cf_prev),
                       omega_fw=cut(win.omega_fw), start=win.start, dt=win.dt, log=win.log)

    @staticmethod
    def _subset(win: Windows, idx) -> Windows:
        pick = lambda a: None if a is None else a[idx]  # noqa: E731
        return Windows(U=win.U[idx], Uprev=win.Uprev[idx], Y={c: v[idx] for c, v in win.Y.items()},
                       M={c: v[idx] for c, v in win.M.items()}, cf_prev=pick(win.cf_prev),
                       omega_fw=pick(win.omega_fw), start=win.start[idx], dt=win.dt,
                       log=None if win.log is None else win.log[idx])

    # -- public -------------------------------------------------------------
    def fit(self, obs_list, initial: InitialEstimate, *, nuisance: dict | None = None) -> GreyBoxResult:
        """Estimate the parameters from segments' observations.

        Parameters
        ----------
        obs_list : list of Observations
        initial : InitialEstimate
            Starting values (and the reconstructed states for the windows' initial states).
        nuisance : dict, optional
            Starting values of the nuisance parameters.
        """
        t_start = time.perf_counter()
        self._rho = {}
        nuisance = dict(nuisance or {})
        channels = obs_list[0].channels
        logs = sorted({o.log for o in obs_list})
        names = self._free_names(channels, logs)
        base = {n: float(getattr(self.known, n)) for n in PHYSICAL}
        base.update({k: float(v) for k, v in initial.params.items() if k in PHYSICAL})
        for g in PER_LOG:
            base[g] = float(np.mean(list(nuisance[g].values()))) if isinstance(nuisance.get(g), dict) \
                else float(nuisance.get(g, 0.0))
            if len(logs) > 1:
                for i in logs:
                    v = nuisance.get(g, 0.0)
                    base[f"{g}#{i}"] = float(v.get(i, base[g]) if isinstance(v, dict) else v)
        base["imu_height"] = float(self.setup.imu_height if self.setup.imu_height is not None
                                   else nuisance.get("imu_height", self.setup.imu_height_guess))
        base["filter_weight"] = float(self.setup.filter_weight if self.setup.filter_weight is not None
                                      else nuisance.get("filter_weight", self.setup.filter_weight_guess))
        for n in self.fixed:
            if n in PHYSICAL:
                base[n] = float(getattr(self.known, n))
        dt = obs_list[0].dt
        L = self._window_length(base, dt)
        win = make_windows(obs_list, L)
        S = win.U.shape[0]

        def initial_states(w):
            z0 = np.empty((w.U.shape[0], 4))
            for k, (i, s) in enumerate(w.start):
                st = initial.states[i]
                z0[k] = (st["x"][s], st["theta"][s], st["v"][s], st["omega"][s])
            return z0

        theta = np.array([base[n] for n in names], dtype=float)
        # Channel weights from nominal sensor noise, then from the residuals.
        wts = {"gyro": 1.0 / 2e-3, "accel": 1.0 / 5e-3, "cf": 1.0 / 2e-4, "enc": 1.0 / 3e-3}
        wts = {c: wts[c] for c in channels}
        iters = 0
        # Coarse stage: short windows (nearly linear in the state even with a rough
        # start), a subset of them, one RK4 step per tick, fixed then re-estimated weights.
        self._sub = 1
        Lc = max(min(L, self._window_length(base, dt, growth=self.coarse_growth)), 8)
        cwin = make_windows(obs_list, Lc)
        step = max(1, cwin.U.shape[0] // self.coarse_windows)
        cwin = self._subset(cwin, np.arange(0, cwin.U.shape[0], step))
        zc = initial_states(cwin)
        theta, zc, _, _, _ = self._lm(cwin, names, theta, zc, base, wts, max_iter=10, fit_params=False)
        for npass in range(3):
            if npass:
                if npass == 2:
                    self._sub = self.substeps  # the weights of the fine stage need the fine integration
                self._reweight(cwin, names, theta, zc, base, wts)
            theta, zc, _, it, _ = self._lm(cwin, names, theta, zc, base, wts, max_iter=self.max_iter)
            iters += it
        # Fine stage: every window at full length (from the coarse estimate's unstable
        # pole), ``substeps`` RK4 steps per tick. Each window's state is first fitted on
        # its short prefix, where the problem is nearly linear.
        self._sub = self.substeps
        base_c = dict(base)
        base_c.update(dict(zip(names, theta.tolist())))
        L = self._window_length(base_c, dt)
        win = make_windows(obs_list, L)
        S = win.U.shape[0]
        z = initial_states(win)
        prefix = self._prefix(win, Lc)
        theta, z, _, _, _ = self._lm(prefix, names, theta, z, base, wts, max_iter=10, fit_params=False)
        converged = False
        for npass in range(3):
            # The first pass keeps the coarse stage's weights (the states are not
            # fitted over the whole windows yet); then the weights follow the residuals.
            if npass and self._reweight(win, names, theta, z, base, wts) < 0.15 and converged:
                break
            theta, z, cost, it, converged = self._lm(win, names, theta, z, base, wts,
                                                     max_iter=3 if npass == 0 else self.max_iter, lam=1e-4)
            iters += it
        Jp, Jz, r = self._jacobian(win, names, theta, z, base, wts)
        # Robust covariance clustered over blocks of consecutive windows (~block seconds).
        per = max(int(round(self.block / (L * dt))), 1)
        groups = win.start[:, 0] * 1_000_000 + win.start[:, 1] // (per * L)
        cov = profiled_covariance(Jp, Jz, r, names, groups=groups)
        values = dict(zip(names, theta.tolist()))
        abs_tol = {"dead": 1.0, "coulomb": max(values.get("Ku", base["Ku"]), 1e-7) * 1.0,
                   "gyro_bias": 1e-3, "accel_offset": 2e-3, "imu_height": 0.01, "filter_weight": 0.005}
        expand = lambda d: {n: d[base_name(n)] for n in names if base_name(n) in d}  # noqa: E731
        est = parameter_estimates(values, cov, lower=expand(_LOWER), upper=expand(_UPPER), units=expand(_UNITS),
                                  rel_tol=self.rel_tol, abs_tol=expand(abs_tol))
        full = {n: base[n] for n in PHYSICAL}
        full.update({k: v for k, v in values.items() if k in PHYSICAL})
        params = self.known.replace(**full)
        pred = self._predict(win, names, theta, z[:, None, :], base)
        resid = {c: np.where(win.M[c] > 0, win.Y[c] - pred[c][:, 0, :], np.nan) for c in channels}
        sigma = {c: float(np.sqrt(np.nanmean(resid[c] ** 2))) for c in channels}
        fixed = {n: base[n] for n in list(PHYSICAL) + list(NUISANCE) if n not in names
                 and (n in PHYSICAL or n in ("imu_height", "filter_weight"))}
        nus = {k: v for k, v in values.items() if base_name(k) in NUISANCE}
        setup = SensorSetup(counts_per_rev=self.setup.counts_per_rev,
                            imu_height=nus.get("imu_height", base["imu_height"]),
                            imu_height_guess=self.setup.imu_height_guess,
                            filter_weight=nus.get("filter_weight", base["filter_weight"]) if "cf" in channels
                            else self.setup.filter_weight,
                            filter_weight_guess=self.setup.filter_weight_guess, accel_lag=self.setup.accel_lag)
        return GreyBoxResult(params=params, estimates=est, fixed=fixed, covariance=cov, sigma=sigma,
                             window=L * dt, windows=S, iterations=iters, converged=converged, cost=cost,
                             seconds=time.perf_counter() - t_start, setup=setup, substeps=self.substeps,
                             residuals=resid)


def refit_nuisance(result: GreyBoxResult, obs_list, *, max_iter: int = 10) -> dict:
    """The gyro bias and accelerometer offset of another log of the same robot.

    The sensor offsets change from one power cycle to the next, so a
    validation log needs its own; the physical parameters (and the IMU
    height, filter weight) stay at ``result``'s values.

    Returns
    -------
    dict
        ``gyro_bias`` [rad/s] and ``accel_offset`` [g] (when the log has an accelerometer channel).
    """
    params = result.params
    nus = result.nuisance_for(0)
    obs_list = [Observations(**{**o.__dict__, "log": 0}) for o in obs_list]
    est = GreyBoxEstimator(params, setup=result.setup, fixed=PHYSICAL, window=result.window, substeps=result.substeps,
                           inflate={c: 1.0 for c in result.sigma})
    chans = obs_list[0].channels
    names = ["gyro_bias"] + (["accel_offset"] if ("accel" in chans or "cf" in chans) else [])
    base = {n: getattr(params, n) for n in PHYSICAL}
    base.update({"gyro_bias": float(np.mean(np.concatenate([o.gyro for o in obs_list]))),
                 "accel_offset": nus.get("accel_offset", 0.0),
                 "imu_height": nus.get("imu_height", result.setup.imu_height or result.setup.imu_height_guess),
                 "filter_weight": nus.get("filter_weight", result.setup.filter_weight
                                          or result.setup.filter_weight_guess)})
    L = max(int(round(result.window / obs_list[0].dt)), 8)
    win = make_windows(obs_list, L)
    states = [reconstruct_states(o, params, imu_height=base["imu_height"], gyro_bias=base["gyro_bias"],
                                 accel_offset=base["accel_offset"], filter_weight=base["filter_weight"])
              for o in obs_list]
    z = np.array([(states[i]["x"][s], states[i]["theta"][s], states[i]["v"][s], states[i]["omega"][s])
                  for i, s in win.start])
    theta = np.array([base[n] for n in names])
    wts = {c: 1.0 / max(sd, 1e-12) for c, sd in result.sigma.items() if c in chans}
    est._sub = result.substeps
    theta, z, _, _, _ = est._lm(win, names, theta, z, base, wts, max_iter=3, fit_params=False)
    theta, z, _, _, _ = est._lm(win, names, theta, z, base, wts, max_iter=max_iter, adapt=True)
    return dict(zip(names, theta.tolist()))
