"""The result of a batch simulation, and its conversion to canonical log tables."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from twsbr.errors import ParameterError
from twsbr.plant.control import Measurements
from twsbr.plant.params import RobotParams
from twsbr.plant.scenario import Scenario

__all__ = ["SimResult", "TickOutput", "FLAG_STREAMING", "FLAG_EXCITING", "FLAG_FALLEN", "FLAG_MOTOR_CUT",
           "FLAG_SATURATED"]

#: Status bits of the ``flags`` log column (docs/protocol.md, TELEMETRY).
FLAG_STREAMING = 0x01
FLAG_EXCITING = 0x02
FLAG_FALLEN = 0x04
FLAG_MOTOR_CUT = 0x08
FLAG_SATURATED = 0x10


@dataclass(frozen=True)
class SimResult:
    """A batch of ``B`` simulated runs of ``N`` control ticks.

    Every array is indexed ``[element, tick, ...]``; tick ``k`` is at
    ``t[k] = k / rate`` and holds the state at the sampling instant, the
    measurements the controller saw there and the command applied from
    there to the next tick.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Time [s].
    states : ndarray, shape (B, N, 4)
        True state ``[x, theta, v, omega]`` [m, rad, m/s, rad/s].
    theta : ndarray, shape (B, N)
        Firmware tilt estimate (complementary filter) [rad].
    omega : ndarray, shape (B, N)
        Gyro pitch rate, calibrated [rad/s].
    speed : ndarray, shape (B, N)
        Wheel-centre speed from the encoders [m/s].
    x : ndarray, shape (B, N)
        Wheel-centre position from the encoders [m].
    u : ndarray of int64, shape (B, N)
        Applied PWM command [counts] (0 after a fall).
    r : ndarray, shape (B, N)
        Excitation component of the command [counts].
    saturated : ndarray of bool, shape (B, N)
        The command was clipped at +/-255.
    fell : ndarray of bool, shape (B,)
        The element fell (|theta| > the fall angle) during the run.
    fall_time : ndarray, shape (B,)
        Time of the fall [s], nan if none.
    accel_raw, gyro_raw : ndarray of int16, shape (B, N, 3), or None
        Raw MPU-6050 readings [LSB] (only when recorded).
    enc : ndarray of int64, shape (B, N), or None
        Encoder count, wheel rotation relative to the chassis (only when recorded).
    robots : tuple of RobotParams
        The robot of each element (added mass included).
    scenarios : tuple of Scenario
    rate : float
        Control rate [Hz].
    """

    t: np.ndarray
    states: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    speed: np.ndarray
    x: np.ndarray
    u: np.ndarray
    r: np.ndarray
    saturated: np.ndarray
    fell: np.ndarray
    fall_time: np.ndarray
    accel_raw: np.ndarray | None
    gyro_raw: np.ndarray | None
    enc: np.ndarray | None
    robots: tuple
    scenarios: tuple
    rate: float

    @property
    def batch(self) -> int:
        """Number of elements ``B``."""
        return self.states.shape[0]

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return 1.0 / self.rate

    def metrics(self, *, band: float = 0.01):
        """Performance metrics of every element, see :func:`twsbr.plant.metrics.compute_metrics`."""
        from twsbr.plant.metrics import compute_metrics

        return compute_metrics(self, band=band)

    def _check(self, i: int) -> int:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not -self.batch <= i < self.batch:
            raise ParameterError(f"element {i!r} out of range for a batch of {self.batch}")
        return int(i) % self.batch

    def flags(self, i: int) -> np.ndarray:
        """Status bits per tick of element ``i`` (see the ``FLAG_*`` constants)."""
        i = self._check(i)
        f = np.full(self.t.shape, FLAG_STREAMING, dtype=np.int64)
        f[self.r[i] != 0] |= FLAG_EXCITING
        if self.fell[i]:
            down = self.t >= self.fall_time[i] - 0.5 * self.dt
            f[down] |= FLAG_FALLEN | FLAG_MOTOR_CUT
        f[self.saturated[i]] |= FLAG_SATURATED
        return f

    def to_log_table(self, i: int = 0, *, truth: bool = False) -> pd.DataFrame:
        """Element ``i`` as a canonical log table (SI units, see the team conventions).

        Columns: ``t, u, r, theta, omega, x, v`` and, when raw readings were
        recorded, ``acc_x, acc_y, acc_z, gyro_x, gyro_y, gyro_z, enc_l, enc_r``
        (both wheels turn alike in the planar model), then ``pwm_l, pwm_r,
        seq, flags``. ``theta`` is the firmware's estimate, ``omega`` the gyro
        rate, ``x`` and ``v`` from the encoders.

        Parameters
        ----------
        i : int
            Batch element.
        truth : bool
            Also add the true state as ``true_x, true_theta, true_v, true_omega``.

        Returns
        -------
        pandas.DataFrame
            With ``attrs``: ``rate``, ``source="simulation"``, ``robot``
            (parameters dict), ``scenario`` (dict), ``fell``, ``fall_time``.
        """
        i = self._check(i)
        u = self.u[i].astype(float)
        cols = {
            "t": self.t.copy(),
            "u": u,
            "r": self.r[i].astype(float),
            "theta": self.theta[i].copy(),
            "omega": self.omega[i].copy(),
            "x": self.x[i].copy(),
            "v": self.speed[i].copy(),
        }
        if self.accel_raw is not None:
            for j, axis in enumerate("xyz"):
                cols[f"acc_{axis}"] = self.accel_raw[i, :, j].astype(np.int64)
            for j, axis in enumerate("xyz"):
                cols[f"gyro_{axis}"] = self.gyro_raw[i, :, j].astype(np.int64)
            cols["enc_l"] = self.enc[i].astype(np.int64)
            cols["enc_r"] = self.enc[i].astype(np.int64)
        cols["pwm_l"] = self.u[i].astype(np.int64)
        cols["pwm_r"] = self.u[i].astype(np.int64)
        cols["seq"] = np.arange(self.t.size, dtype=np.int64) % 65536
        cols["flags"] = self.flags(i)
        if truth:
            for j, name in enumerate(("x", "theta", "v", "omega")):
                cols[f"true_{name}"] = self.states[i, :, j].copy()
        df = pd.DataFrame(cols)
        df.attrs.update({
            "rate": float(self.rate),
            "source": "simulation",
            "robot": self.robots[i].to_dict(),
            "scenario": self.scenarios[i].to_dict(),
            "fell": bool(self.fell[i]),
            "fall_time": None if np.isnan(self.fall_time[i]) else float(self.fall_time[i]),
        })
        return df

    def to_dict(self) -> dict:
        """JSON-ready dict (nested lists); raw arrays only if recorded."""
        d = {
            "rate": self.rate,
            "t": self.t.tolist(),
            "states": self.states.tolist(),
            "theta": self.theta.tolist(),
            "omega": self.omega.tolist(),
            "speed": self.speed.tolist(),
            "x": self.x.tolist(),
            "u": self.u.tolist(),
            "r": self.r.tolist(),
            "saturated": self.saturated.tolist(),
            "fell": self.fell.tolist(),
            "fall_time": [None if np.isnan(v) else float(v) for v in self.fall_time],
            "robots": [p.to_dict() for p in self.robots],
            "scenarios": [s.to_dict() for s in self.scenarios],
        }
        if self.accel_raw is not None:
            d["accel_raw"] = self.accel_raw.tolist()
            d["gyro_raw"] = self.gyro_raw.tolist()
            d["enc"] = self.enc.tolist()
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "SimResult":
        """Inverse of :meth:`to_dict`."""
        raw = "accel_raw" in d
        return cls(
            t=np.asarray(d["t"], dtype=float),
            states=np.asarray(d["states"], dtype=float),
            theta=np.asarray(d["theta"], dtype=float),
            omega=np.asarray(d["omega"], dtype=float),
            speed=np.asarray(d["speed"], dtype=float),
            x=np.asarray(d["x"], dtype=float),
            u=np.asarray(d["u"], dtype=np.int64),
            r=np.asarray(d["r"], dtype=float),
            saturated=np.asarray(d["saturated"], dtype=bool),
            fell=np.asarray(d["fell"], dtype=bool),
            fall_time=np.array([np.nan if v is None else v for v in d["fall_time"]], dtype=float),
            accel_raw=np.asarray(d["accel_raw"], dtype=np.int16) if raw else None,
            gyro_raw=np.asarray(d["gyro_raw"], dtype=np.int16) if raw else None,
            enc=np.asarray(d["enc"], dtype=np.int64) if raw else None,
            robots=tuple(RobotParams.from_dict(p) for p in d["robots"]),
            scenarios=tuple(Scenario.from_dict(s) for s in d["scenarios"]),
            rate=float(d["rate"]),
        )


@dataclass(frozen=True)
class TickOutput:
    """What one tick of :class:`twsbr.plant.simulate.Simulator` produced, for a batch of ``B``.

    Attributes
    ----------
    t : float
        Time of the tick (the sampling instant) [s].
    k : int
        Tick index.
    meas : Measurements
        Measurements the controller saw at ``t``.
    u : ndarray of int64, shape (B,)
        Applied PWM command, held until the next tick [counts].
    r : ndarray, shape (B,)
        Excitation component added to the controller output [counts] (0 when stopped).
    command : ndarray, shape (B,)
        Controller output plus excitation before rounding and saturation [counts].
    saturated : ndarray of bool, shape (B,)
        Whether the applied command is at the +/-255 limit (clipped here, or
        already by the controller).
    state : ndarray, shape (B, 4)
        True state ``[x, theta, v, omega]`` at ``t``.
    fell : ndarray of bool, shape (B,)
        Whether the element has fallen (at or before ``t``).
    """

    t: float
    k: int
    meas: Measurements
    u: np.ndarray
    r: np.ndarray
    command: np.ndarray
    saturated: np.ndarray
    state: np.ndarray
    fell: np.ndarray
