"""Baseline controllers: the paper's PID and lead-lag, an LQR, and a robust PD with a wheel-speed path.

All are :class:`~twsbr.plant.control.Controller` subclasses, vectorized over
the batch; gains may be scalars or ``(B,)`` arrays (one controller per batch
element, in lockstep). Sign convention: u > 0 drives toward +x and theta > 0
leans toward +x, so stabilising gains on tilt and tilt rate are positive.

Units of the paper's gains (the paper does not state them; see
``docs/model.md``, "Baseline controllers"): the controllers act on the tilt
estimate in **degrees** (the rate in deg/s, the integral in deg s) and output
**PWM counts**; the continuous-time gains are discretized at the loop rate
(PID: rectangle-rule integral, derivative from the gyro rate; lead-lag:
Tustin).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_discrete_are

from twsbr.errors import ParameterError
from twsbr.plant.control import Controller, Measurements
from twsbr.plant.linear import linearize
from twsbr.plant.params import RobotParams

__all__ = [
    "PAPER_PID",
    "PAPER_LEADLAG",
    "PID",
    "LeadLag",
    "LQR",
    "PDWheel",
    "lqr_gain",
    "tustin",
    "make_baseline",
    "BASELINES",
]

#: The paper's PID gains (Kp, Ki, Kd).
PAPER_PID = (10.0, 0.005, 0.015)
#: The paper's lead-lag: gain Kc and Gc(s) numerator, denominator (descending powers of s).
PAPER_LEADLAG = (3.25, (0.13998, 1.40322, 1.1381), (1.0, 20.4484, 2.53227))

_DEG = 180.0 / math.pi


def _gain(value, name):
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ParameterError(f"controller gain {name} must be finite")
    if arr.ndim > 1:
        raise ParameterError(f"controller gain {name} must be a scalar or a (B,) array")
    return arr


def _check_batch(arr, batch, name):
    if arr.ndim == 1 and arr.shape[0] not in (1, batch):
        raise ParameterError(f"gain {name} has {arr.shape[0]} values for a batch of {batch}")


class PID(Controller):
    """PID on the tilt estimate, in the paper's form ``u = Kp e + Ki int(e) + Kd de/dt``.

    ``e`` is the tilt estimate (setpoint upright), ``de/dt`` the calibrated
    gyro rate (derivative on the measurement, no derivative kick), the
    integral is a rectangle-rule sum times ``dt``.

    Parameters
    ----------
    kp, ki, kd : float or array_like (B,)
        Gains [counts per unit, counts per unit s, counts per unit/s].
    unit : {"deg", "rad"}
        Unit of the tilt the gains act on (the paper's gains: degrees).
    integral_limit : float
        Anti-windup clamp of the integral term's contribution [counts].
    """

    def __init__(self, kp=PAPER_PID[0], ki=PAPER_PID[1], kd=PAPER_PID[2], *, unit: str = "deg",
                 integral_limit: float = 255.0):
        if unit not in ("deg", "rad"):
            raise ParameterError(f"PID unit must be 'deg' or 'rad', got {unit!r}")
        self.kp, self.ki, self.kd = _gain(kp, "kp"), _gain(ki, "ki"), _gain(kd, "kd")
        self.unit = unit
        self.integral_limit = float(integral_limit)

    def reset(self, batch: int) -> None:
        for name in ("kp", "ki", "kd"):
            _check_batch(getattr(self, name), batch, name)
        self._i = np.zeros(batch)

    def step(self, meas: Measurements) -> np.ndarray:
        scale = _DEG if self.unit == "deg" else 1.0
        e = meas.theta * scale
        self._i += e * meas.dt
        if self.integral_limit > 0:
            with np.errstate(divide="ignore", invalid="ignore"):
                lim = np.where(self.ki != 0, self.integral_limit / np.abs(self.ki), np.inf)
            np.clip(self._i, -lim, lim, out=self._i)
        return self.kp * e + self.ki * self._i + self.kd * (meas.omega * scale)


def tustin(num, den, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Tustin (bilinear) discretization of a proper transfer function.

    Parameters
    ----------
    num, den : sequence of float
        Coefficients in descending powers of s (``len(num) <= len(den)``).
    dt : float
        Sample period [s].

    Returns
    -------
    b, a : ndarray
        Discrete coefficients in descending powers of z, ``a[0] == 1``.
    """
    from scipy.signal import bilinear

    num = np.atleast_1d(np.asarray(num, dtype=float))
    den = np.atleast_1d(np.asarray(den, dtype=float))
    if len(num) > len(den) or den[0] == 0:
        raise ParameterError("transfer function must be proper with a nonzero leading denominator coefficient")
    b, a = bilinear(num, den, fs=1.0 / dt)
    b = np.concatenate([np.zeros(len(a) - len(b)), b])
    return b / a[0], a / a[0]


class LeadLag(Controller):
    """The paper's lead-lag compensator ``u = Kc Gc(s) e``, Tustin-discretized at the loop rate.

    Parameters
    ----------
    kc : float or array_like (B,)
        Gain [counts per unit].
    num, den : sequence of float
        Gc(s) coefficients, descending powers of s.
    unit : {"deg", "rad"}
        Unit of the tilt error (the paper's: degrees).
    rate : float
        Loop rate the filter is discretized at [Hz].
    """

    def __init__(self, kc=PAPER_LEADLAG[0], num=PAPER_LEADLAG[1], den=PAPER_LEADLAG[2], *, unit: str = "deg",
                 rate: float = 200.0):
        if unit not in ("deg", "rad"):
            raise ParameterError(f"lead-lag unit must be 'deg' or 'rad', got {unit!r}")
        self.kc = _gain(kc, "kc")
        self.num = tuple(float(v) for v in num)
        self.den = tuple(float(v) for v in den)
        self.unit = unit
        self.rate = float(rate)
        self.b, self.a = tustin(self.num, self.den, 1.0 / self.rate)

    def reset(self, batch: int) -> None:
        _check_batch(self.kc, batch, "kc")
        self._z = np.zeros((len(self.a) - 1, batch))  # direct form II transposed

    def step(self, meas: Measurements) -> np.ndarray:
        e = meas.theta * (_DEG if self.unit == "deg" else 1.0)
        b, a, z = self.b, self.a, self._z
        y = b[0] * e + z[0]
        n = z.shape[0]
        for i in range(n - 1):
            z[i] = b[i + 1] * e - a[i + 1] * y + z[i + 1]
        z[n - 1] = b[n] * e - a[n] * y
        return self.kc * y


def lqr_gain(params: RobotParams, *, q=(4.0, 400.0, 4.0, 1.0), r: float = 1e-4, rate: float = 200.0) -> np.ndarray:
    """Discrete LQR gain on the ZOH linear model, state ``[x, theta, v, omega]``, u in counts.

    Minimises ``sum x' Q x + r u^2`` with ``Q = diag(q)``. The default is
    Bryson's rule: 0.5 m, 0.05 rad, 0.5 m/s, 1 rad/s and 100 counts as the
    acceptable sizes.

    Returns
    -------
    ndarray, shape (4,)
        ``K`` such that ``u = -K x``.
    """
    lm = linearize(params, rate=rate)
    Q = np.diag(np.asarray(q, dtype=float))
    R = np.array([[float(r)]])
    if Q.shape != (4, 4) or np.any(np.diag(Q) < 0) or not r > 0:
        raise ParameterError("LQR needs four non-negative state weights and a positive input weight")
    try:
        P = solve_discrete_are(lm.A, lm.B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ParameterError(f"LQR design failed: {exc}") from None
    K = np.linalg.solve(R + lm.B.T @ P @ lm.B, lm.B.T @ P @ lm.A)
    return K.ravel()


def _deadband(u: np.ndarray, comp: float) -> np.ndarray:
    """Dead-zone compensation: ``u + comp sign(u)`` (the motors start to turn at ``dead`` counts)."""
    if comp > 0:
        u += comp * np.sign(u)
    return u


class _SpeedFilter:
    """First-order low-pass of the encoder speed (its quantization is 0.056 m/s per count per tick)."""

    def _filter_speed(self, meas: Measurements) -> np.ndarray:
        if self.speed_tau <= 0:
            return meas.speed
        if self._vf is None:
            self._vf = np.array(meas.speed, dtype=float)
        else:
            a = meas.dt / (self.speed_tau + meas.dt)
            self._vf += a * (meas.speed - self._vf)
        return self._vf


class LQR(Controller, _SpeedFilter):
    """State feedback ``u = -K [x, theta, v, omega]`` on the firmware's measurements.

    ``x`` and ``v`` come from the encoders (plus the tilt estimate, see the
    simulator), ``theta`` is the complementary filter's estimate, ``omega``
    the gyro rate; the speed is low-passed with time constant ``speed_tau``.

    Parameters
    ----------
    K : array_like, shape (4,) or (B, 4)
        Gains [counts per m, per rad, per m/s, per rad/s].
    speed_tau : float
        Time constant of the speed low-pass [s] (0: none).
    deadband : float
        Dead-zone compensation [counts]: ``u + deadband sign(u)`` (0: none).
    """

    def __init__(self, K, *, speed_tau: float = 0.02, deadband: float = 0.0):
        self.K = np.asarray(K, dtype=float)
        if self.K.shape[-1:] != (4,) or self.K.ndim > 2 or not np.all(np.isfinite(self.K)):
            raise ParameterError(f"LQR gain must have shape (4,) or (B, 4), got {self.K.shape}")
        self.speed_tau = float(speed_tau)
        self.deadband = float(deadband)

    @classmethod
    def design(cls, params: RobotParams | None = None, *, q=(4.0, 400.0, 4.0, 1.0), r: float = 1e-4,
               rate: float = 200.0, speed_tau: float = 0.02, deadband: float | None = None) -> "LQR":
        """The LQR of :func:`lqr_gain` for ``params`` (default robot).

        ``deadband`` defaults to the robot's dead zone ``params.dead``.
        """
        params = params or RobotParams()
        return cls(lqr_gain(params, q=q, r=r, rate=rate), speed_tau=speed_tau,
                   deadband=params.dead if deadband is None else deadband)

    def reset(self, batch: int) -> None:
        if self.K.ndim == 2 and self.K.shape[0] not in (1, batch):
            raise ParameterError(f"LQR gains for {self.K.shape[0]} elements, batch of {batch}")
        self._vf = None
        K = self.K.T if self.K.ndim == 2 else self.K
        self._k = [K[i] for i in range(4)]

    def step(self, meas: Measurements) -> np.ndarray:
        v = self._filter_speed(meas)
        kx, kt, kv, kw = self._k
        u = kx * meas.x
        u += kt * meas.theta
        u += kv * v
        u += kw * meas.omega
        np.negative(u, out=u)
        return _deadband(u, self.deadband)


class PDWheel(Controller, _SpeedFilter):
    """PD on the tilt with a wheel-speed and position path; all gains positive.

    ``u = kp theta + kd omega + kv v_f + kx x`` with the encoder speed
    low-passed (``speed_tau``). Positive ``kv`` and ``kx`` look backwards
    but are what stops the robot driving off: to slow down a robot rolling
    toward +x the wheels must first run *further* toward +x so the chassis
    leans back (the non-minimum-phase path of the inverted pendulum).

    The defaults are the stabilising controller of the identification
    experiments: tested to stay up and not drive away for 60 s with +/-40
    counts of PRBS excitation on robots whose parameters differ by +/-30 %
    from the defaults (tests/test_simulate_baselines.py).

    Parameters
    ----------
    kp : float or array_like (B,)
        Tilt gain [counts/rad].
    kd : float or array_like (B,)
        Tilt-rate gain [counts/(rad/s)].
    kv : float or array_like (B,)
        Wheel-speed gain [counts/(m/s)].
    kx : float or array_like (B,)
        Position gain [counts/m].
    speed_tau : float
        Time constant of the speed low-pass [s].
    deadband : float
        Dead-zone compensation [counts], ``u + deadband sign(u)``; the default
        6 is below the default dead zone (8) so that robots with a smaller
        one do not chatter.
    """

    def __init__(self, kp=1300.0, kd=45.0, kv=800.0, kx=150.0, *, speed_tau: float = 0.02, deadband: float = 6.0):
        self.kp, self.kd, self.kv, self.kx = (_gain(kp, "kp"), _gain(kd, "kd"), _gain(kv, "kv"), _gain(kx, "kx"))
        self.speed_tau = float(speed_tau)
        self.deadband = float(deadband)

    def reset(self, batch: int) -> None:
        for name in ("kp", "kd", "kv", "kx"):
            _check_batch(getattr(self, name), batch, name)
        self._vf = None

    def step(self, meas: Measurements) -> np.ndarray:
        v = self._filter_speed(meas)
        u = self.kp * meas.theta
        u += self.kd * meas.omega
        u += self.kv * v
        u += self.kx * meas.x
        return _deadband(u, self.deadband)


#: Names accepted by :func:`make_baseline` (and ``twsbr simulate --controller``).
BASELINES = ("pid", "leadlag", "lqr", "pd")


def make_baseline(name: str, params: RobotParams | None = None, *, rate: float = 200.0) -> Controller:
    """A baseline controller by name: ``pid``, ``leadlag`` (the paper's), ``lqr`` (on ``params``), ``pd``."""
    if name == "pid":
        return PID()
    if name == "leadlag":
        return LeadLag(rate=rate)
    if name == "lqr":
        return LQR.design(params or RobotParams(), rate=rate)
    if name == "pd":
        return PDWheel()
    raise ParameterError(f"unknown baseline controller {name!r} (choose from {', '.join(BASELINES)})")
