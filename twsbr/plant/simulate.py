"""Closed-loop batch simulator: the nonlinear plant, sensors, actuator and a controller.

Many robots (parameters, scenarios, noise seeds) and controllers run in
lockstep, vectorized over the batch ``B``. One control tick (period
``dt = 1 / rate``, 200 Hz by default) is, in order:

1. at ``t_k = k dt``, apply any scheduled push (a jump of omega and/or v) and
   switch on any step disturbance torque;
2. fall detection: ``|theta| > fall_angle`` (45 deg) marks the element as
   fallen; a fallen element's motors are cut and (by default) its state is
   frozen from then on;
3. sample the sensors from the state at ``t_k`` (the accelerometer sees the
   accelerations produced by the torque still applied from the previous
   tick): raw MPU-6050 accelerometer and gyro with noise, per-robot gyro
   bias and accelerometer offset, encoders (wheel rotation relative to the
   chassis); then the firmware-side arithmetic: gyro bias removed with the
   start-up calibration, complementary filter, encoder position and speed;
4. the controller computes its output from these :class:`Measurements`; the
   excitation sample ``r_k`` is added; the sum is rounded to an integer and
   saturated to +/-255 (the applied PWM ``u_k``); the dead zone turns it into
   the motor torque ``Ku * sign(u) max(|u| - dead, 0)``;
5. the torque is held (zero-order hold) while the continuous plant is
   integrated from ``t_k`` to ``t_{k+1}`` with ``substeps`` classical RK4
   steps (default 2 per 5 ms tick).

The firmware-side measurements are::

    omega_m = (gyro_x - bias_cal) / (131 * 180 / pi)             [rad/s]
    theta_e = a (theta_e + omega_m dt) + (1 - a) atan2(acc_y, acc_z)
    x_m     = R (2 pi enc / cpr + theta_e)                        [m]
    speed   = R (2 pi (enc_k - enc_{k-1}) / (cpr dt) + omega_m)   [m/s]

(``enc`` is the encoder count, zero with the wheel and chassis aligned at
x = 0; ``bias_cal`` is the mean of ``calib_samples`` raw gyro readings taken
at rest before the run; the filter starts from the accelerometer tilt of the
robot held still at its initial tilt, i.e. before it is released.)

Two interfaces share one engine:

- :func:`simulate` runs whole batches and returns a :class:`SimResult`;
- :class:`Simulator` is the step-wise interface (``reset``, ``start``,
  ``stop``, ``measure``, ``advance``, ``step``) that a simulated serial
  device or a firmware-in-the-loop driver can run tick by tick.

The hot loop is careful numpy: parameters as ``(B,)`` arrays, the state as
one ``(4, B)`` array, noise generated in blocks per robot, no Python object
per element. See ``docs/model.md`` ("Simulator numerics") for the measured
throughput and why numba is not used.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from twsbr.errors import ParameterError
from twsbr.plant.actuator import PWM_MAX
from twsbr.plant.batch import broadcast_params
from twsbr.plant.control import Controller, Measurements
from twsbr.plant.dynamics import COULOMB_EPS
from twsbr.plant.params import RobotParams
from twsbr.plant.result import SimResult
from twsbr.plant.scenario import Scenario, broadcast_scenarios
from twsbr.plant.sensors import (
    ACCEL_LSB_PER_G,
    G_STANDARD,
    GYRO_LSB_PER_DPS,
    GYRO_LSB_PER_RAD_S,
    SensorConfig,
)

__all__ = ["FALL_ANGLE", "ControllerBank", "Simulator", "TickOutput", "simulate"]

#: Tilt beyond which a robot counts as fallen [rad] (45 deg).
FALL_ANGLE = math.pi / 4

_NOISE_BLOCK = 256  # ticks of noise generated per robot at a time
_TWO_PI = 2.0 * math.pi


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


@dataclass(frozen=True)
class TickOutput:
    """What one tick of :class:`Simulator` produced, for a batch of ``B``.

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
        Whether the command was clipped at +/-255.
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


def _batch_size(params, scenario, excitation, batch) -> int:
    sizes = set()
    if batch is not None:
        if int(batch) < 1:
            raise ParameterError(f"batch size must be >= 1, got {batch}")
        sizes.add(int(batch))
    if not isinstance(params, RobotParams):
        n = len(list(params))
        if n > 1:
            sizes.add(n)
    if scenario is not None and not isinstance(scenario, Scenario):
        n = len(list(scenario))
        if n > 1:
            sizes.add(n)
    if excitation is not None and np.ndim(excitation) == 2 and np.shape(excitation)[0] > 1:
        sizes.add(int(np.shape(excitation)[0]))
    if len(sizes) > 1:
        raise ParameterError(f"inconsistent batch sizes: {sorted(sizes)}")
    return sizes.pop() if sizes else 1


class Simulator:
    """Step-wise closed-loop simulation of a batch of robots.

    Parameters
    ----------
    params : RobotParams or sequence of RobotParams
        One robot (broadcast) or one per batch element.
    controller : Controller or None
        Run at each tick while the simulator is started. ``None``: no
        controller; the applied command is the excitation only (or whatever
        is passed to :meth:`advance`).
    scenario : Scenario or sequence of Scenario, optional
        One (broadcast) or one per element; default :class:`Scenario()`.
    sensors : SensorConfig, optional
        Sensor and filter settings shared by the batch (biases and noise are
        drawn per element from its scenario seed). Default ``SensorConfig()``.
    batch : int, optional
        Batch size, when neither ``params`` nor ``scenario`` is a list.
    rate : float
        Control loop rate [Hz].
    substeps : int
        RK4 steps per control tick.
    fall_angle : float
        Tilt that counts as a fall [rad].
    freeze_on_fall : bool
        Stop integrating a fallen element (its state stays as at the fall).
    full_raw : bool
        Also simulate the noise of the channels the balance loop does not use
        (acc_x, gyro_y, gyro_z); without it they read exactly 0 (acc_x,
        gyro_y, gyro_z carry no signal in a planar model).
    running : bool
        Whether the controller starts enabled (see :meth:`start`, :meth:`stop`).

    Notes
    -----
    Usage, one tick at a time (e.g. a simulated serial device)::

        sim = Simulator(RobotParams(), PDWheel(), scenario=Scenario(tilt=0.05), full_raw=True)
        sim.reset()
        out = sim.step(r=0.0)         # one 5 ms tick: out.meas, out.u, out.state ...

    or, when something else computes the command (firmware in the loop)::

        meas = sim.measure()          # sensors at the current tick
        out = sim.advance(command)    # command [counts] -> applied u, integrate one tick

    While stopped (:meth:`stop`) the motors are off (u = 0, the excitation
    is ignored), the controller is not called, and the plant and sensors
    keep running (an unattended robot falls over). :meth:`start` resets the
    controller and enables it. :meth:`reset` puts the robots back at their
    scenario's initial state at t = 0 with fresh sensor draws.
    """

    def __init__(self, params: RobotParams | Sequence[RobotParams], controller: Controller | None = None, *,
                 scenario: Scenario | Sequence[Scenario] | None = None, sensors: SensorConfig | None = None,
                 batch: int | None = None, rate: float = 200.0, substeps: int = 2,
                 fall_angle: float = FALL_ANGLE, freeze_on_fall: bool = True, full_raw: bool = False,
                 running: bool = True):
        if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
            raise ParameterError(f"loop rate must be > 0 Hz, got {rate!r}")
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ParameterError(f"substeps must be a positive integer, got {substeps!r}")
        if not 0 < fall_angle <= math.pi / 2:
            raise ParameterError(f"fall angle must be in (0, pi/2], got {fall_angle}")
        if controller is not None and not isinstance(controller, Controller):
            raise ParameterError(f"controller must be a twsbr Controller, got {type(controller).__name__}")
        B = _batch_size(params, scenario, None, batch)
        self.batch = B
        self.scenarios = broadcast_scenarios(scenario, B)
        base = broadcast_params(params, B)
        #: Robot of each element, with its scenario's added mass.
        self.robots = [s.robot(p) for s, p in zip(self.scenarios, base)]
        self.sensors = SensorConfig() if sensors is None else sensors
        if not isinstance(self.sensors, SensorConfig):
            raise ParameterError("sensors must be a SensorConfig")
        self.controller = controller
        self.rate = float(rate)
        self.dt = 1.0 / self.rate
        self.substeps = int(substeps)
        self.fall_angle = float(fall_angle)
        self.freeze_on_fall = bool(freeze_on_fall)
        self.full_raw = bool(full_raw)
        self._start_running = bool(running)
        self._setup_constants()
        self.reset()

    # -- set-up ---------------------------------------------------------------
    def _setup_constants(self) -> None:
        B = self.batch
        get = lambda name: np.array([getattr(p, name) for p in self.robots], dtype=float)  # noqa: E731
        m, M, R, Jw, l, Jc = get("m"), get("M"), get("R"), get("Jw"), get("l"), get("Jc")
        self.R = R
        self.invR = 1.0 / R
        self.a11 = m + 2 * M + 2 * Jw / R**2
        self.a12 = m * l
        self.a22 = m * l**2 + Jc
        self.det0 = self.a11 * self.a22
        self.mgl = m * get("g") * l
        self.m0 = 2 * get("mu0")
        self.m1 = 2 * get("mu1")
        self.cc = get("coulomb")
        self.Ku = get("Ku")
        self.dead = get("dead")
        self.g = get("g")
        self.inv_eps = 1.0 / COULOMB_EPS
        cfg = self.sensors
        self.h = float(cfg.imu_height)
        self.cpr = float(cfg.counts_per_rev)
        self.enc_to_rad = _TWO_PI / self.cpr
        self.rad_to_enc = self.cpr / _TWO_PI
        self.fw = float(cfg.filter_weight)
        self.acc_scale = ACCEL_LSB_PER_G / G_STANDARD
        sc = self.scenarios
        self.push_tick = np.array([math.ceil(s.push_time * self.rate - 1e-9) for s in sc])
        self.push_omega = np.array([s.push_omega for s in sc])
        self.push_v = np.array([s.push_v for s in sc])
        self.has_push = bool(np.any(self.push_omega != 0) or np.any(self.push_v != 0))
        self.dist = np.array([s.disturbance for s in sc])
        self.dist_tick = np.array([math.ceil(s.disturbance_time * self.rate - 1e-9) for s in sc])
        self.has_dist = bool(np.any(self.dist != 0))
        self.seeds = np.array([s.seed for s in sc], dtype=np.int64)
        self._uniq_seeds, self._seed_index = np.unique(self.seeds, return_inverse=True)
        self._noisy = cfg.accel_noise > 0 or cfg.gyro_noise > 0
        # Scratch (4, B) arrays for RK4.
        self._K = [np.zeros((4, B)) for _ in range(4)]
        self._Ys = np.zeros((4, B))

    def _draw_robot_sensors(self) -> None:
        """Per-robot gyro bias, accelerometer offset and start-up calibration, from the seeds."""
        cfg = self.sensors
        n = len(self._uniq_seeds)
        bias = np.zeros(n)
        offset = np.zeros(n)
        cal = np.zeros(n)
        self._rng_main = []
        self._rng_aux = []
        for j, seed in enumerate(self._uniq_seeds):
            kids = np.random.SeedSequence(int(seed)).spawn(3)
            rd = np.random.Generator(np.random.PCG64(kids[0]))
            bias[j] = rd.standard_normal() * cfg.gyro_bias_std
            offset[j] = rd.standard_normal() * cfg.accel_offset_std
            if cfg.calibrate_gyro:
                # Mean of raw readings at rest (firmware start-up calibration).
                noise = rd.standard_normal(max(int(cfg.calib_samples), 1)) * cfg.gyro_noise
                raw = np.clip(np.rint((bias[j] + noise) * GYRO_LSB_PER_DPS), -32768, 32767)
                cal[j] = raw.mean()
            self._rng_main.append(np.random.Generator(np.random.PCG64(kids[1])))
            self._rng_aux.append(np.random.Generator(np.random.PCG64(kids[2])))
        idx = self._seed_index
        #: Gyro bias of each robot [deg/s] and accelerometer y offset [g].
        self.gyro_bias = bias[idx]
        self.accel_offset = offset[idx]
        #: Gyro bias the firmware measured at start-up [LSB].
        self.gyro_cal_lsb = cal[idx]
        self._gyro_off_lsb = self.gyro_bias * GYRO_LSB_PER_DPS
        self._acc_off_lsb = self.accel_offset * ACCEL_LSB_PER_G
        self._noise_pos = _NOISE_BLOCK  # forces a refill at the first tick

    def _refill_noise(self) -> None:
        """Draw the next block of noise: per robot contiguous, then one transpose to (tick, channel, B)."""
        cfg = self.sensors
        n = len(self._uniq_seeds)
        blk = np.empty((n, _NOISE_BLOCK * 3))
        for j, rng in enumerate(self._rng_main):
            rng.standard_normal(out=blk[j])
        main = blk.reshape(n, _NOISE_BLOCK, 3).transpose(1, 2, 0)
        if n != self.batch:
            main = main[:, :, self._seed_index]
        main = main.copy()  # (also when B == 1, where the transposed view is contiguous)
        main[:, 0:2] *= cfg.accel_noise * ACCEL_LSB_PER_G
        main[:, 2] *= cfg.gyro_noise * GYRO_LSB_PER_DPS
        self._noise_main = main
        if self.full_raw:
            for j, rng in enumerate(self._rng_aux):
                rng.standard_normal(out=blk[j])
            aux = blk.reshape(n, _NOISE_BLOCK, 3).transpose(1, 2, 0)
            if n != self.batch:
                aux = aux[:, :, self._seed_index]
            aux = aux.copy()
            aux[:, 0] *= cfg.accel_noise * ACCEL_LSB_PER_G
            aux[:, 1:] *= cfg.gyro_noise * GYRO_LSB_PER_DPS
            self._noise_aux = aux
        self._noise_pos = 0

    def reset(self) -> None:
        """Back to t = 0: initial states, fresh sensor draws, controller reset."""
        B = self.batch
        self.k = 0
        self.Y = np.zeros((4, B))
        self.Y[1] = [s.tilt for s in self.scenarios]
        self.Y[3] = [s.omega0 for s in self.scenarios]
        self.alive = np.ones(B, dtype=bool)
        self.fall_time = np.full(B, np.nan)
        self._tau = np.zeros(B)
        self._theta_e = None
        self._enc_prev = None
        self._meas = None
        self._draw_robot_sensors()
        self.running = self._start_running
        if self.controller is not None and self.running:
            self.controller.reset(B)

    def start(self) -> None:
        """Enable the controller (reset first) from the next tick on."""
        if self.controller is not None:
            self.controller.reset(self.batch)
        self.running = True

    def stop(self) -> None:
        """Motors off from the next tick on; the plant and sensors keep running."""
        self.running = False

    @property
    def t(self) -> float:
        """Time of the current (next to run) tick [s]."""
        return self.k * self.dt

    @property
    def state(self) -> np.ndarray:
        """True state ``[x, theta, v, omega]`` of each element, shape (B, 4) (a copy)."""
        return self.Y.T.copy()

    # -- the plant ------------------------------------------------------------
    def _deriv(self, Y: np.ndarray, tau: np.ndarray, td, out: np.ndarray):
        """Fill ``out`` (4, B) with d/dt of ``Y`` (4, B); return (sin, cos, a12 cos, 1/det)."""
        th, v, w = Y[1], Y[2], Y[3]
        s = np.sin(th)
        c = np.cos(th)
        ad = v * self.invR
        ad -= w
        q = np.tanh(ad * self.inv_eps)
        q *= self.cc
        np.subtract(tau, q, out=q)          # tau_net
        q -= self.m1 * ad                   # tau_net - 2 mu1 alpha_dot
        f2 = self.mgl * s
        f2 -= q
        if td is not None:
            f2 += td
        f1 = self.a12 * s
        f1 *= w
        f1 *= w
        f1 -= self.m0 * v
        f1 += q * self.invR
        k = self.a12 * c
        inv = self.det0 - k * k
        np.divide(1.0, inv, out=inv)
        vd = out[2]
        np.multiply(self.a22, f1, out=vd)
        vd -= k * f2
        vd *= inv
        wd = out[3]
        np.multiply(self.a11, f2, out=wd)
        wd -= k * f1
        wd *= inv
        out[0:2] = Y[2:4]
        return s, c, k, inv

    def _integrate(self, tau: np.ndarray, td) -> None:
        """Integrate ``self.Y`` over one tick; ``self._K[0]`` holds the derivative at its start."""
        h = self.dt / self.substeps
        K1, K2, K3, K4 = self._K
        Ys = self._Ys
        Y = self.Y
        for i in range(self.substeps):
            if i:
                self._deriv(Y, tau, td, K1)
            np.multiply(K1, 0.5 * h, out=Ys)
            Ys += Y
            self._deriv(Ys, tau, td, K2)
            np.multiply(K2, 0.5 * h, out=Ys)
            Ys += Y
            self._deriv(Ys, tau, td, K3)
            np.multiply(K3, h, out=Ys)
            Ys += Y
            self._deriv(Ys, tau, td, K4)
            K2 += K3
            K2 *= 2.0
            K2 += K1
            K2 += K4
            K2 *= h / 6.0
            Y += K2

    def _torque(self, u: np.ndarray) -> np.ndarray:
        uf = u.astype(float)
        eff = np.abs(uf)
        eff -= self.dead
        np.maximum(eff, 0.0, out=eff)
        eff *= np.sign(uf)
        eff *= self.Ku
        return eff

    def _static_tilt(self) -> np.ndarray:
        """Accelerometer tilt of the robots held still at their current tilt (noise-free, with offsets).

        The firmware starts its filter from the accelerometer while the robot
        is held before the run, so this is the filter's initial state.
        """
        th = self.Y[1]
        gs = self.g * self.acc_scale
        ay = np.clip(np.rint(gs * np.sin(th) + self._acc_off_lsb), -32768, 32767)
        az = np.clip(np.rint(gs * np.cos(th)), -32768, 32767)
        return np.arctan2(ay, az)

    # -- one tick -------------------------------------------------------------
    def measure(self) -> Measurements:
        """Sample the sensors at the current tick (cached until :meth:`advance`).

        Applies the tick's scheduled push and fall detection first.
        """
        if self._meas is not None:
            return self._meas
        k = self.k
        Y = self.Y
        B = self.batch
        if self.has_push:
            hit = self.push_tick == k
            if hit.any():
                hit &= self.alive
                Y[3, hit] += self.push_omega[hit]
                Y[2, hit] += self.push_v[hit]
        self._td = np.where(k >= self.dist_tick, self.dist, 0.0) if self.has_dist else None
        fallen = np.abs(Y[1]) > self.fall_angle
        newly = fallen & self.alive
        if newly.any():
            self.fall_time[newly] = k * self.dt
            self.alive &= ~newly
        # Accelerations at t_k under the torque applied since t_{k-1}.
        K1 = self._K[0]
        s, c, kc, inv = self._deriv(Y, self._tau, self._td, K1)
        self._lin = (kc, inv)
        th, w = Y[1], Y[3]
        vd, wd = K1[2], K1[3]
        # Specific force at the IMU, world frame, then chassis axes.
        w2 = w * w
        fx = wd * c
        fx -= w2 * s
        fx *= self.h
        fx += vd
        fz = wd * s
        fz += w2 * c
        fz *= -self.h
        fz += self.g
        if self._noisy and self._noise_pos >= _NOISE_BLOCK:
            self._refill_noise()
        noise = self._noise_main[self._noise_pos] if self._noisy else None
        acc = np.empty((3, B), dtype=np.int64)
        gyr = np.empty((3, B), dtype=np.int64)
        ay = fz * s
        ay -= fx * c
        ay *= self.acc_scale
        ay += self._acc_off_lsb
        az = fx * s
        az += fz * c
        az *= self.acc_scale
        gx = w * (180.0 / math.pi * GYRO_LSB_PER_DPS)
        gx += self._gyro_off_lsb
        if noise is not None:
            ay += noise[0]
            az += noise[1]
            gx += noise[2]
        np.rint(ay, out=ay)
        np.rint(az, out=az)
        np.rint(gx, out=gx)
        np.clip(ay, -32768, 32767, out=ay)
        np.clip(az, -32768, 32767, out=az)
        np.clip(gx, -32768, 32767, out=gx)
        acc[1] = ay
        acc[2] = az
        gyr[0] = gx
        if self.full_raw and self._noisy:
            aux = self._noise_aux[self._noise_pos]
            acc[0] = np.clip(np.rint(aux[0]), -32768, 32767)
            gyr[1] = np.clip(np.rint(aux[1]), -32768, 32767)
            gyr[2] = np.clip(np.rint(aux[2]), -32768, 32767)
        else:
            acc[0] = 0
            gyr[1:] = 0
        self._noise_pos += 1
        # Firmware arithmetic.
        theta_acc = np.arctan2(ay, az)
        omega_m = gx - self.gyro_cal_lsb
        omega_m *= 1.0 / GYRO_LSB_PER_RAD_S
        if self._theta_e is None:
            self._theta_e = self._static_tilt()
        theta_e = omega_m * self.dt
        theta_e += self._theta_e
        theta_e *= self.fw
        theta_e += (1.0 - self.fw) * theta_acc
        alpha = Y[0] * self.invR
        alpha -= th
        alpha *= self.rad_to_enc
        enc = np.floor(alpha).astype(np.int64)
        enc_prev = enc if self._enc_prev is None else self._enc_prev
        speed = (enc - enc_prev) * (self.enc_to_rad * self.rate)
        speed += omega_m
        speed *= self.R
        xm = enc * self.enc_to_rad
        xm += theta_e
        xm *= self.R
        self._theta_e = theta_e
        self._enc_prev = enc
        self._meas = Measurements(theta=theta_e, omega=omega_m, speed=speed, x=xm,
                                  accel_raw=acc.T, gyro_raw=gyr.T, enc=enc, dt=self.dt)
        return self._meas

    def advance(self, command=0.0, r=0.0) -> TickOutput:
        """Apply ``command + r`` (rounded, saturated; 0 for fallen elements) and integrate one tick.

        Parameters
        ----------
        command : float or array_like, shape (B,)
            Controller output [counts].
        r : float or array_like, shape (B,)
            Excitation component [counts], recorded separately.

        Returns
        -------
        TickOutput
        """
        meas = self.measure()
        B = self.batch
        cmd = np.broadcast_to(np.asarray(command, dtype=float), (B,)) + np.broadcast_to(np.asarray(r, dtype=float), (B,))
        cmd = np.nan_to_num(cmd, nan=0.0)
        rounded = np.rint(cmd)
        saturated = np.abs(rounded) > PWM_MAX
        u = np.clip(rounded, -PWM_MAX, PWM_MAX).astype(np.int64)
        if not self.alive.all():
            u[~self.alive] = 0
            saturated = saturated & self.alive
        tau = self._torque(u)
        # Derivative at t_k under the new torque: affine in tau.
        kc, inv = self._lin
        dtau = tau - self._tau
        K1 = self._K[0]
        gv = self.a22 * self.invR
        gv += kc
        gv *= inv
        gw = kc * self.invR
        gw += self.a11
        gw *= inv
        K1[2] += dtau * gv
        K1[3] -= dtau * gw
        state = self.Y.T.copy()
        frozen = self.freeze_on_fall and not self.alive.all()
        if frozen:
            Y_old = self.Y.copy()
        self._integrate(tau, self._td)
        if frozen:
            np.copyto(self.Y, Y_old, where=~self.alive)
        self._tau = tau
        out = TickOutput(t=self.k * self.dt, k=self.k, meas=meas, u=u,
                         r=np.broadcast_to(np.asarray(r, dtype=float), (B,)).copy(), command=cmd,
                         saturated=saturated, state=state, fell=~self.alive)
        self.k += 1
        self._meas = None
        return out

    def step(self, r=0.0) -> TickOutput:
        """One tick: measure, run the controller (if started), add ``r``, apply, integrate.

        While stopped, or without a controller, the controller output is 0;
        while stopped the excitation is ignored too (motors off).
        """
        meas = self.measure()
        if not self.running:
            return self.advance(0.0, 0.0)
        if self.controller is None:
            return self.advance(0.0, r)
        out = self.controller.step(meas)
        out = np.asarray(out, dtype=float)
        if out.shape != (self.batch,) and out.shape != ():
            raise ParameterError(f"controller returned shape {out.shape}, expected ({self.batch},)")
        return self.advance(out, r)


def simulate(params: RobotParams | Sequence[RobotParams], controller: Controller | None, *,
             scenario: Scenario | Sequence[Scenario] | None = None, duration: float | None = None,
             excitation=None, sensors: SensorConfig | None = None, batch: int | None = None,
             rate: float = 200.0, substeps: int = 2, record_raw: bool = False,
             fall_angle: float = FALL_ANGLE, freeze_on_fall: bool = True) -> SimResult:
    """Simulate a batch of closed-loop runs.

    Parameters
    ----------
    params : RobotParams or sequence of RobotParams
        One robot (broadcast) or one per element (``B``).
    controller : Controller or None
        One vectorized controller for the whole batch (see also
        :class:`ControllerBank`); None: open loop, u = excitation.
    scenario : Scenario or sequence of Scenario, optional
        One (broadcast) or one per element.
    duration : float, optional
        Length of the run [s]; ``N = round(duration * rate)`` ticks. Default
        30 s, or the length of ``excitation``.
    excitation : array_like, shape (N,) or (B, N), optional
        Additive excitation r [counts] added to the controller output before
        rounding and saturation (identification experiments).
    sensors : SensorConfig, optional
    batch : int, optional
        Batch size when nothing else gives it.
    rate : float
        Control rate [Hz].
    substeps : int
        RK4 steps per tick.
    record_raw : bool
        Record the raw accelerometer, gyro and encoder readings (and simulate
        the noise of the unused channels too).
    fall_angle : float
        Fall threshold [rad].
    freeze_on_fall : bool
        Freeze a fallen element's state.

    Returns
    -------
    SimResult
    """
    B = _batch_size(params, scenario, excitation, batch)
    rate = float(rate)
    if excitation is not None:
        exc = np.asarray(excitation, dtype=float)
        if exc.ndim not in (1, 2) or exc.shape[-1] == 0:
            raise ParameterError(f"excitation must have shape (N,) or (B, N), got {exc.shape}")
        if not np.all(np.isfinite(exc)):
            raise ParameterError("excitation must be finite")
        n_exc = exc.shape[-1]
        if duration is None:
            N = n_exc
        else:
            N = int(round(duration * rate))
            if N != n_exc:
                raise ParameterError(f"excitation has {n_exc} samples but {duration} s at {rate} Hz is {N}")
        exc = np.broadcast_to(exc if exc.ndim == 2 else exc[None, :], (B, N))
        exc_t = np.ascontiguousarray(exc.T)
    else:
        if duration is None:
            duration = 30.0
        if not (math.isfinite(duration) and duration > 0):
            raise ParameterError(f"duration must be > 0 s, got {duration}")
        N = max(int(round(duration * rate)), 1)
        exc_t = None
    sim = Simulator(params, controller, scenario=scenario, sensors=sensors, batch=B, rate=rate,
                    substeps=substeps, fall_angle=fall_angle, freeze_on_fall=freeze_on_fall,
                    full_raw=record_raw)
    states = np.empty((N, 4, B))
    theta_e = np.empty((N, B))
    omega_m = np.empty((N, B))
    speed = np.empty((N, B))
    xm = np.empty((N, B))
    u = np.empty((N, B), dtype=np.int64)
    r = np.zeros((N, B))
    sat = np.empty((N, B), dtype=bool)
    if record_raw:
        acc = np.empty((N, B, 3), dtype=np.int16)
        gyr = np.empty((N, B, 3), dtype=np.int16)
        enc = np.empty((N, B), dtype=np.int64)
    ctrl = controller
    zero = np.zeros(B)
    for k in range(N):
        meas = sim.measure()  # applies the tick's push first
        states[k] = sim.Y
        rk = zero if exc_t is None else exc_t[k]
        if ctrl is None:
            out = sim.advance(0.0, rk)
        else:
            c = np.asarray(ctrl.step(meas), dtype=float)
            if k == 0 and c.shape not in ((B,), ()):
                raise ParameterError(f"controller returned shape {c.shape}, expected ({B},)")
            out = sim.advance(c, rk)
        theta_e[k] = meas.theta
        omega_m[k] = meas.omega
        speed[k] = meas.speed
        xm[k] = meas.x
        u[k] = out.u
        if exc_t is not None:
            r[k] = rk
        sat[k] = out.saturated
        if record_raw:
            acc[k] = meas.accel_raw
            gyr[k] = meas.gyro_raw
            enc[k] = meas.enc
    t = np.arange(N) * sim.dt
    return SimResult(
        t=t,
        states=states.transpose(2, 0, 1),
        theta=theta_e.T,
        omega=omega_m.T,
        speed=speed.T,
        x=xm.T,
        u=u.T,
        r=r.T,
        saturated=sat.T,
        fell=~sim.alive,
        fall_time=sim.fall_time.copy(),
        accel_raw=acc.transpose(1, 0, 2) if record_raw else None,
        gyro_raw=gyr.transpose(1, 0, 2) if record_raw else None,
        enc=enc.T if record_raw else None,
        robots=tuple(sim.robots),
        scenarios=tuple(sim.scenarios),
        rate=rate,
    )
