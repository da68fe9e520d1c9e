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
   steps (default 1 per 5 ms tick; see docs/model.md for the accuracy).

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

The hot loop is careful numpy: parameters as ``(B,)`` arrays, every RK4
stage in one preallocated ``(6, B)`` array whose rows 0:4 are its state and
rows 2:6 its derivative, scratch views made once, ``out`` everywhere, no
allocation in the plant, noise drawn in blocks per robot; the measurements
of :func:`simulate` are written straight into the recorded rows. Every
element goes through the same floating-point operations as the scalar
formulas, so results do not depend on the batch. See ``docs/model.md``
("Simulator numerics") for the accuracy, the measured throughput and why
numba is not used.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from twsbr.errors import ParameterError
from twsbr.plant.actuator import PWM_MAX
from twsbr.plant.batch import broadcast_params
from twsbr.plant.control import Controller, Measurements
from twsbr.plant.dynamics import COULOMB_EPS
from twsbr.plant.params import RobotParams
from twsbr.plant.result import SimResult, TickOutput
from twsbr.plant.scenario import Scenario, broadcast_scenarios
from twsbr.plant.sensors import (
    ACCEL_LSB_PER_G,
    G_STANDARD,
    GYRO_LSB_PER_DPS,
    GYRO_LSB_PER_RAD_S,
    SensorConfig,
)

__all__ = ["FALL_ANGLE", "Simulator", "simulate"]

#: Tilt beyond which a robot counts as fallen [rad] (45 deg).
FALL_ANGLE = math.pi / 4

_NOISE_BLOCK = 256  # ticks of noise generated per robot at a time
_NOISE_CHUNK = 64  # robots per chunk of the noise transposition (fits in cache)
_TWO_PI = 2.0 * math.pi
_PWM_MAX_F = float(PWM_MAX)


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
                 batch: int | None = None, rate: float = 200.0, substeps: int = 1,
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
        self._a22_invR = self.a22 * self.invR
        self._neg_invR = -self.invR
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
        pushed = (self.push_omega != 0) | (self.push_v != 0)
        self.has_push = bool(pushed.any())
        #: tick -> indices of the elements pushed at that tick.
        self._push_at = {int(t): np.flatnonzero(pushed & (self.push_tick == t)) for t in np.unique(self.push_tick[pushed])}
        self.dist = np.array([s.disturbance for s in sc])
        self.dist_tick = np.array([math.ceil(s.disturbance_time * self.rate - 1e-9) for s in sc])
        self.has_dist = bool(np.any(self.dist != 0))
        self._dist_ticks = {int(t) for t in self.dist_tick}
        self.seeds = np.array([s.seed for s in sc], dtype=np.int64)
        self._uniq_seeds, self._seed_index = np.unique(self.seeds, return_inverse=True)
        # Streams are drawn per unique seed, in sorted order: elements need the
        # mapping unless every seed is distinct and already sorted.
        self._remap_noise = not np.array_equal(self._seed_index, np.arange(B))
        self._noisy = cfg.accel_noise > 0 or cfg.gyro_noise > 0
        # RK4 stages: stage j lives in one (6, B) array, rows [x, theta, v, omega, vdot, omegadot];
        # rows 0:4 are the stage state and rows 2:6 its derivative, so d(x, theta)/dt needs no copy.
        # Stage 1 is the state itself: self.Y is a view of rows 0:4 of the first one.
        self._S = [np.zeros((6, B)) for _ in range(4)]
        self.Y = self._S[0][0:4]
        self._stages = [(S[0:4], S[2:6], S[1], S[2], S[3], S[4:6]) for S in self._S]
        # Scratch of the derivative: sin, cos, alpha_dot, tau_net, tmp, f1, f2, a12 cos, 1/det
        # (made once; plain contiguous (B,) arrays, so that every ufunc takes numpy's fast path).
        self._scr = tuple(np.zeros(B) for _ in range(9))
        # Scratch of the sensors and the actuator.
        self._dK = np.zeros((2, B))        # d(vdot, omegadot)/d tau at the start of the tick
        A = np.zeros((3, B))               # acc_y, acc_z, gyro_x before conversion to integers
        self._A = (A, A[0], A[1], A[2], A[0:2])
        self._P = tuple(np.zeros(B) for _ in range(3))  # fx, fz, tmp
        self._ta, self._b1, self._b2, self._rounded = (np.zeros(B) for _ in range(4))
        self._tau_bufs = (np.zeros(B), np.zeros(B))      # this tick's torque and the last one
        self._alpha_bufs = (np.zeros(B), np.zeros(B))    # encoder counts, this tick and the last one

    def _draw_robot_sensors(self) -> None:
        """Per-robot gyro bias, accelerometer offset and start-up calibration, from the seeds."""
        cfg = self.sensors
        n = len(self._uniq_seeds)
        ncal = max(int(cfg.calib_samples), 1) if cfg.calibrate_gyro else 0
        first = np.empty((n, 2 + ncal))  # per robot: bias, offset, calibration samples (one stream)
        self._rng_main = []
        self._rng_aux = []
        gen = lambda seed, kid: np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(kid,))))  # noqa: E731
        for j, seed in enumerate(self._uniq_seeds):
            # Streams of SeedSequence(seed).spawn(3): 0 robot draws, 1 noise, 2 noise of the unused channels.
            seed = int(seed)
            gen(seed, 0).standard_normal(out=first[j])
            self._rng_main.append(gen(seed, 1))
            if self.full_raw:  # only when those channels are simulated
                self._rng_aux.append(gen(seed, 2))
        bias = first[:, 0] * cfg.gyro_bias_std
        offset = first[:, 1] * cfg.accel_offset_std
        cal = np.zeros(n)
        if ncal:
            # Mean of raw readings at rest (firmware start-up calibration).
            raw = np.clip(np.rint((bias[:, None] + first[:, 2:] * cfg.gyro_noise) * GYRO_LSB_PER_DPS), -32768, 32767)
            cal = raw.mean(axis=1)
        idx = self._seed_index
        #: Gyro bias of each robot [deg/s] and accelerometer y offset [g].
        self.gyro_bias = bias[idx]
        self.accel_offset = offset[idx]
        #: Gyro bias the firmware measured at start-up [LSB].
        self.gyro_cal_lsb = cal[idx]
        self._gyro_off_lsb = self.gyro_bias * GYRO_LSB_PER_DPS
        self._acc_off_lsb = self.accel_offset * ACCEL_LSB_PER_G
        self._noise_pos = _NOISE_BLOCK  # forces a refill at the first tick

    def _noise_block(self, rngs, scale) -> np.ndarray:
        """Next ``_NOISE_BLOCK`` ticks of 3 channels from each robot's stream, scaled, as (tick, channel, B).

        Each robot's stream is drawn contiguously (tick-major, then channel), then
        transposed in chunks of robots that stay in cache, scaling on the way.
        """
        n = len(rngs)
        blk = np.empty((_NOISE_CHUNK, _NOISE_BLOCK * 3))
        out = np.empty((_NOISE_BLOCK, 3, n))
        col = np.asarray(scale, dtype=float)[None, :, None]
        for j0 in range(0, n, _NOISE_CHUNK):
            j1 = min(j0 + _NOISE_CHUNK, n)
            for j in range(j0, j1):
                rngs[j].standard_normal(out=blk[j - j0])
            src = blk[: j1 - j0].reshape(j1 - j0, _NOISE_BLOCK, 3).transpose(1, 2, 0)
            np.multiply(src, col, out=out[:, :, j0:j1])
        if self._remap_noise:
            out = out[:, :, self._seed_index]
        return out

    def _refill_noise(self) -> None:
        """Draw the next block of noise of every robot, each (tick, channel, B)."""
        sa = self.sensors.accel_noise * ACCEL_LSB_PER_G
        sg = self.sensors.gyro_noise * GYRO_LSB_PER_DPS
        self._noise_main = self._noise_block(self._rng_main, (sa, sa, sg))  # acc_y, acc_z, gyro_x
        if self.full_raw:
            self._noise_aux = self._noise_block(self._rng_aux, (sa, sg, sg))  # acc_x, gyro_y, gyro_z
        self._noise_pos = 0

    def reset(self) -> None:
        """Back to t = 0: initial states, fresh sensor draws, controller reset."""
        B = self.batch
        self.k = 0
        self.Y[:] = 0.0
        self.Y[1] = [s.tilt for s in self.scenarios]
        self.Y[3] = [s.omega0 for s in self.scenarios]
        self.alive = np.ones(B, dtype=bool)
        self._all_alive = True
        self.fall_time = np.full(B, np.nan)
        self._tau = np.zeros(B)
        self._td = None
        self._theta_e = None
        self._alpha_prev = None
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

    def set_state(self, state, *, revive: bool = True) -> None:
        """Put the robots in the given true states, e.g. picked up and set upright after a fall.

        Parameters
        ----------
        state : array_like, shape (4,) or (B, 4)
            ``[x, theta, v, omega]`` of every element (or one for all).
        revive : bool
            Count fallen elements as standing again (their motors run and their
            state integrates from the next tick on).
        """
        state = np.broadcast_to(np.asarray(state, dtype=float), (self.batch, 4))
        if not np.all(np.isfinite(state)):
            raise ParameterError("set_state needs finite states")
        self.Y[:] = state.T
        self._meas = None
        if revive:
            self.alive[:] = True
            self._all_alive = True

    @property
    def t(self) -> float:
        """Time of the current (next to run) tick [s]."""
        return self.k * self.dt

    @property
    def state(self) -> np.ndarray:
        """True state ``[x, theta, v, omega]`` of each element, shape (B, 4) (a copy)."""
        return self.Y.T.copy()

    # -- the plant ------------------------------------------------------------
    def _acc(self, th, v, w, tau, td, D) -> None:
        """Fill ``D`` (2, B) with the accelerations ``[vdot, omegadot]`` at (th, v, w) under ``tau``.

        Every element goes through the same floating-point operations, in the same
        order, as :func:`twsbr.plant.dynamics.accelerations` written with the
        per-robot constants, each into a preallocated (B,) buffer. Leaves sin,
        cos, a12 cos and 1/det in the scratch (see :meth:`_deriv`).
        """
        s, c, ad, q, t1, f1, f2, k, inv = self._scr
        mul, sub, add = np.multiply, np.subtract, np.add
        np.sin(th, s)
        np.cos(th, c)
        mul(v, self.invR, ad)            # alpha_dot = v / R - omega
        sub(ad, w, ad)
        mul(ad, self.inv_eps, q)
        np.tanh(q, q)
        mul(q, self.cc, q)
        sub(tau, q, q)                   # tau_net = tau - coulomb tanh(alpha_dot / eps)
        mul(self.m1, ad, t1)
        sub(q, t1, q)                    # tau_net - 2 mu1 alpha_dot
        mul(self.mgl, s, f2)             # f2 = m g l s - q (+ td)
        sub(f2, q, f2)
        if td is not None:
            add(f2, td, f2)
        mul(self.a12, s, f1)             # f1 = a12 s w^2 - 2 mu0 v + q / R
        mul(f1, w, f1)
        mul(f1, w, f1)
        mul(self.m0, v, t1)
        sub(f1, t1, f1)
        mul(q, self.invR, t1)
        add(f1, t1, f1)
        mul(self.a12, c, k)
        mul(k, k, inv)
        sub(self.det0, inv, inv)
        np.divide(1.0, inv, inv)
        vd, wd = D[0], D[1]
        mul(self.a22, f1, vd)            # vdot = (a22 f1 - k f2) / det
        mul(k, f2, t1)
        sub(vd, t1, vd)
        mul(vd, inv, vd)
        mul(self.a11, f2, wd)            # omegadot = (a11 f2 - k f1) / det
        mul(k, f1, t1)
        sub(wd, t1, wd)
        mul(wd, inv, wd)

    def _deriv(self, Y: np.ndarray, tau: np.ndarray, td, out: np.ndarray):
        """Fill ``out`` (4, B) with d/dt of ``Y`` (4, B); return (sin, cos, a12 cos, 1/det) (scratch buffers)."""
        self._acc(Y[1], Y[2], Y[3], tau, td, out[2:4])
        out[0:2] = Y[2:4]
        s, c, k, inv = (self._scr[i] for i in (0, 1, 7, 8))
        return s, c, k, inv

    def _integrate(self, tau: np.ndarray, td) -> None:
        """Integrate ``self.Y`` over one tick; the first stage's derivative rows hold the derivative at its start."""
        h = self.dt / self.substeps
        h2, h6 = 0.5 * h, h / 6.0
        (Y, K1, th1, v1, w1, D1), (Y2, K2, th2, v2, w2, D2), (Y3, K3, th3, v3, w3, D3), (Y4, K4, th4, v4, w4, D4) = \
            self._stages
        acc = self._acc
        mul, add = np.multiply, np.add
        for i in range(self.substeps):
            if i:
                acc(th1, v1, w1, tau, td, D1)
            mul(K1, h2, Y2)
            add(Y2, Y, Y2)
            acc(th2, v2, w2, tau, td, D2)
            mul(K2, h2, Y3)
            add(Y3, Y, Y3)
            acc(th3, v3, w3, tau, td, D3)
            mul(K3, h, Y4)
            add(Y4, Y, Y4)
            acc(th4, v4, w4, tau, td, D4)
            add(K2, K3, K2)
            mul(K2, 2.0, K2)
            add(K2, K1, K2)
            add(K2, K4, K2)
            mul(K2, h6, K2)
            add(Y, K2, Y)

    def _torque(self, u: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Motor torque [N m] of the applied commands ``u`` (float, integer-valued): ``Ku sign(u) max(|u| - dead, 0)``."""
        eff = np.abs(u, out)
        np.subtract(eff, self.dead, eff)
        np.maximum(eff, 0.0, out=eff)
        np.copysign(eff, u, eff)
        np.multiply(eff, self.Ku, eff)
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
        if self._meas is None:
            B = self.batch
            self._sense(np.empty(B), np.empty(B), np.empty(B), np.empty(B), np.empty(B, dtype=np.int64))
        return self._meas

    def _sense(self, theta_e, omega_m, speed, xm, enc) -> Measurements:
        """:meth:`measure` writing the measurements into the given (B,) arrays (not reused afterwards)."""
        mul, sub, add = np.multiply, np.subtract, np.add
        k = self.k
        Y, K1, th, v, w, D1 = self._stages[0]
        B = self.batch
        hit = self._push_at.get(k) if self.has_push else None
        if hit is not None:
            hit = hit[self.alive[hit]]
            w[hit] += self.push_omega[hit]
            v[hit] += self.push_v[hit]
        if self.has_dist:
            if self._td is None or k in self._dist_ticks:
                self._td = np.where(k >= self.dist_tick, self.dist, 0.0)
        else:
            self._td = None
        b1, b2 = self._b1, self._b2
        if np.abs(th, b1).max() > self.fall_angle:
            newly = (b1 > self.fall_angle) & self.alive
            if newly.any():
                self.fall_time[newly] = k * self.dt
                self.alive &= ~newly
                self._all_alive = False
        # Accelerations at t_k under the torque applied since t_{k-1}.
        self._acc(th, v, w, self._tau, self._td, D1)
        s, c, kc, inv = (self._scr[i] for i in (0, 1, 7, 8))
        # The derivative is affine in tau: its slope, for the new torque in _apply().
        gv, gw = self._dK
        add(self._a22_invR, kc, gv)             # (a22 / R + k) / det
        mul(gv, inv, gv)
        mul(kc, self._neg_invR, gw)             # -(k / R + a11) / det
        sub(gw, self.a11, gw)
        mul(gw, inv, gw)
        vd, wd = D1[0], D1[1]
        # Specific force at the IMU, world frame (fx, fz), then chassis axes.
        fx, fz, t = self._P
        A, ay, az, gx, a01 = self._A
        w2 = mul(w, w, b1)
        mul(wd, c, fx)                          # fx = vd + h (wd c - w2 s)
        mul(w2, s, t)
        sub(fx, t, fx)
        mul(fx, self.h, fx)
        add(fx, vd, fx)
        mul(wd, s, fz)                          # fz = g - h (wd s + w2 c)
        mul(w2, c, t)
        add(fz, t, fz)
        mul(fz, -self.h, fz)
        add(fz, self.g, fz)
        mul(fz, s, ay)                          # acc_y: fz s - fx c
        mul(fx, c, t)
        sub(ay, t, ay)
        mul(fx, s, az)                          # acc_z: fx s + fz c
        mul(fz, c, t)
        add(az, t, az)
        mul(a01, self.acc_scale, a01)
        add(ay, self._acc_off_lsb, ay)
        mul(w, 180.0 / math.pi * GYRO_LSB_PER_DPS, gx)
        add(gx, self._gyro_off_lsb, gx)
        if self._noisy:
            if self._noise_pos >= _NOISE_BLOCK:
                self._refill_noise()
            add(A, self._noise_main[self._noise_pos], A)
        np.rint(A, A)
        np.maximum(A, -32768.0, out=A)
        np.minimum(A, 32767.0, out=A)
        raw = np.zeros((6, B), dtype=np.int64)  # acc x y z, gyro x y z
        np.copyto(raw[1:4], A, casting="unsafe")
        if self.full_raw and self._noisy:
            aux = np.rint(self._noise_aux[self._noise_pos])
            np.maximum(aux, -32768.0, out=aux)
            np.minimum(aux, 32767.0, out=aux)
            raw[0] = aux[0]
            raw[4:6] = aux[1:3]
        if self._noisy:
            self._noise_pos += 1
        # Firmware arithmetic.
        ta = np.arctan2(ay, az, self._ta)
        sub(gx, self.gyro_cal_lsb, omega_m)
        mul(omega_m, 1.0 / GYRO_LSB_PER_RAD_S, omega_m)
        if self._theta_e is None:
            self._theta_e = self._static_tilt()
        mul(omega_m, self.dt, theta_e)
        add(theta_e, self._theta_e, theta_e)
        mul(theta_e, self.fw, theta_e)
        mul(ta, 1.0 - self.fw, ta)
        add(theta_e, ta, theta_e)
        # Encoder count (as a float: the floor of the wheel angle in counts), speed and position.
        alpha = self._alpha_bufs[0] if self._alpha_prev is not self._alpha_bufs[0] else self._alpha_bufs[1]
        mul(Y[0], self.invR, alpha)
        sub(alpha, th, alpha)
        mul(alpha, self.rad_to_enc, alpha)
        np.floor(alpha, alpha)
        np.copyto(enc, alpha, casting="unsafe")
        sub(alpha, alpha if self._alpha_prev is None else self._alpha_prev, b2)
        mul(b2, self.enc_to_rad * self.rate, speed)
        add(speed, omega_m, speed)
        mul(speed, self.R, speed)
        mul(alpha, self.enc_to_rad, xm)
        add(xm, theta_e, xm)
        mul(xm, self.R, xm)
        self._theta_e = theta_e
        self._alpha_prev = alpha
        self._meas = Measurements(theta=theta_e, omega=omega_m, speed=speed, x=xm,
                                  accel_raw=raw[0:3].T, gyro_raw=raw[3:6].T, enc=enc, dt=self.dt)
        return self._meas

    def _apply(self, command, r, u: np.ndarray, saturated: np.ndarray) -> np.ndarray:
        """The command part of :meth:`advance`: fills ``u`` (int64) and ``saturated``, integrates, returns the command."""
        cmd = np.add(command, r, np.empty(self.batch))
        rounded = np.rint(cmd, self._rounded)
        mag = np.abs(rounded, self._b1)
        if not mag.max() < math.inf:             # a nan or an infinity somewhere (max propagates nan)
            np.nan_to_num(cmd, copy=False, nan=0.0)
            np.abs(np.rint(cmd, rounded), mag)
        np.greater_equal(mag, _PWM_MAX_F, saturated)  # at the limit, clipped here or by the controller
        np.maximum(rounded, -_PWM_MAX_F, out=rounded)
        np.minimum(rounded, _PWM_MAX_F, out=rounded)
        if not self._all_alive:
            rounded[~self.alive] = 0.0
            saturated &= self.alive
        u[...] = rounded
        tau = self._torque(rounded, self._tau_bufs[0] if self._tau is not self._tau_bufs[0] else self._tau_bufs[1])
        # Derivative at t_k under the new torque: affine in tau.
        gv, gw = self._dK
        dtau = np.subtract(tau, self._tau, self._b2)
        vd, wd = self._stages[0][5]
        np.multiply(dtau, gv, gv)
        np.add(vd, gv, vd)
        np.multiply(dtau, gw, gw)
        np.add(wd, gw, wd)
        frozen = self.freeze_on_fall and not self._all_alive
        if frozen:
            Y_old = self.Y.copy()
        self._integrate(tau, self._td)
        if frozen:
            np.copyto(self.Y, Y_old, where=~self.alive)
        self._tau = tau
        self.k += 1
        self._meas = None
        return cmd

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
        k = self.k
        state = self.Y.T.copy()
        u = np.empty(B, dtype=np.int64)
        saturated = np.empty(B, dtype=bool)
        rr = np.broadcast_to(np.asarray(r, dtype=float), (B,)).copy()
        cmd = self._apply(np.broadcast_to(np.asarray(command, dtype=float), (B,)), rr, u, saturated)
        return TickOutput(t=k * self.dt, k=k, meas=meas, u=u, r=rr, command=cmd,
                          saturated=saturated, state=state, fell=~self.alive)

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
             rate: float = 200.0, substeps: int = 1, record_raw: bool = False,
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
    # The measurements are written straight into the recorded rows (the controller sees
    # those rows; they are never overwritten), the state is copied once per tick.
    for k in range(N):
        meas = sim._sense(theta_e[k], omega_m[k], speed[k], xm[k],
                          enc[k] if record_raw else np.empty(B, dtype=np.int64))  # push first
        states[k] = sim.Y
        rk = zero if exc_t is None else exc_t[k]
        if ctrl is None:
            sim._apply(0.0, rk, u[k], sat[k])
        else:
            c = np.asarray(ctrl.step(meas), dtype=float)
            if k == 0 and c.shape not in ((B,), ()):
                raise ParameterError(f"controller returned shape {c.shape}, expected ({B},)")
            sim._apply(c, rk, u[k], sat[k])
        if exc_t is not None:
            r[k] = rk
        if record_raw:
            acc[k] = meas.accel_raw
            gyr[k] = meas.gyro_raw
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
