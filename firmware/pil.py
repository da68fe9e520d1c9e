"""Processor-in-the-loop: the complete, unmodified sketch in simavr, closed around the Python plant.

One plant model: :class:`twsbr.plant.simulate.Simulator` steps the robot
and its sensors; the harness runs the sketch's ELF on a simulated
ATmega328P with the emulated MPU-6050 on its TWI bus and the encoders on its
pins; the motor command read back from the chip's timers and TB6612FNG pins
drives the plant. Per tick (see ``docs/firmware.md``, "Processor in the loop"):

1. the harness runs the chip to the end of tick ``k`` (cycle marker); the
   PWM and direction pins then hold the command ``u_k``;
2. the simulator integrates the plant over ``[t_k, t_k+1]`` with ``u_k``
   (zero-order hold, as in the Python simulation) and samples the sensors at
   ``t_k+1``;
3. the raw accelerometer/gyro counts go into the MPU-6050's data registers,
   and the encoders are driven to the new counts with edges spread evenly
   over the time left before tick ``k+1`` starts.

Before the run the robot is held still at its initial tilt for the
firmware's calibration (``calib_samples`` ticks: gyro bias and initial tilt);
the first tick after it is ``t = 0`` of the Python simulation it is
compared with, whose filter also starts from the held robot's tilt.
"""

from __future__ import annotations

import math
import os
import select
from dataclasses import dataclass, field

import numpy as np

from twsbr.datasets.protocol import Deframer, Event, Hello, Start, Telemetry, encode_frame
from twsbr.errors import ToolchainError
from twsbr.firmware.harness import FAULT_NACK, FAULT_NONE, FAULT_RESET, F_CPU, Harness
from twsbr.plant.control import Controller, Measurements
from twsbr.plant.params import RobotParams
from twsbr.plant.scenario import Scenario
from twsbr.plant.sensors import SensorConfig, imu_raw
from twsbr.plant.simulate import Simulator

__all__ = ["CoreController", "PilResult", "run_pil", "python_reference", "compare", "FAULT_NACK", "FAULT_RESET",
           "THETA_TOLERANCE"]

#: Documented agreement of the processor-in-the-loop tilt with the Python simulation of the same
#: controller over 10 s from 0.1 rad (docs/firmware.md): max |delta theta| [rad] and RMS [rad].
THETA_TOLERANCE = {"max": 0.02, "rms": 0.005}


class CoreController(Controller):
    """A control core's bit-exact Python reference as a :class:`~twsbr.plant.control.Controller`.

    The simulator's float measurements are rounded to the core's input LSBs
    (saturated to int16), as the firmware's fixed-point front end does.
    """

    def __init__(self, core):
        self.core = core
        self.rate = 200.0

    def reset(self, batch: int) -> None:
        self.ref = self.core.reference()
        self.ref.reset()

    def step(self, meas: Measurements) -> np.ndarray:
        def q(x, lsb):  # round half up, saturate (as twsbr.fuzzy.fixed_point.quantize)
            return np.clip(np.floor(np.asarray(x, dtype=float) / lsb + 0.5), -32768, 32767).astype(np.int64)

        u = self.ref.step(q(meas.theta, self.core.theta_lsb), q(meas.omega, self.core.omega_lsb),
                          q(meas.speed, self.core.speed_lsb))
        return np.asarray(u, dtype=float)


@dataclass
class PilResult:
    """A processor-in-the-loop run, one entry per control tick after the calibration.

    Attributes
    ----------
    t : ndarray (N,)
        Time since the end of the calibration [s].
    state : ndarray (N, 4)
        True plant state ``[x, theta, v, omega]`` at each tick.
    pwm : ndarray (N,)
        Command the simulated TB6612FNG applied (read back from the chip).
    stby : ndarray (N,)
        Standby pin (1 = motors enabled).
    tick_cycles, ctrl_cycles : ndarray (N,)
        Exact cycles of the whole tick and of ``twsbr_control_step`` (0 when not called).
    inputs : list
        What the firmware was fed at each of its ticks from boot (acc, gyro, enc, fault; ``k`` is the
        simulation tick, negative during the calibration).
    telemetry : list of Telemetry
        Frames decoded from the simulated UART (all ticks, calibration included).
    events : list of Event
        EVENT frames decoded from the UART.
    hellos : list of Hello
    calib_ticks : int
        Ticks spent in the start-up calibration before ``t = 0``.
    resets : int
        Chip resets seen (watchdog).
    uart : bytes
        Everything the firmware sent.
    """

    t: np.ndarray
    state: np.ndarray
    pwm: np.ndarray
    stby: np.ndarray
    tick_cycles: np.ndarray
    ctrl_cycles: np.ndarray
    inputs: list
    telemetry: list
    events: list
    hellos: list
    calib_ticks: int
    resets: int
    uart: bytes = b""
    registers: dict = field(default_factory=dict)

    @property
    def theta(self) -> np.ndarray:
        return self.state[:, 1]

    @property
    def r(self) -> np.ndarray:
        """Excitation applied at each tick (from TELEMETRY; 0 where a frame is missing)."""
        tb = self.telemetry_by_tick()
        return np.array([tb[k].r if k in tb else 0 for k in range(len(self.t))], dtype=np.int64)

    def telemetry_by_tick(self) -> dict:
        """Telemetry frames indexed by tick since ``t = 0`` (the boot tick counter minus the calibration)."""
        out = {}
        for f in self.telemetry:
            out[f.seq - self.calib_ticks] = f
        return out


def _held_reading(sim: Simulator, theta0: float, rng, sensors: SensorConfig, params: RobotParams):
    """Raw readings of the robot held still at ``theta0`` (no acceleration), fresh noise each tick."""
    acc, gyro = imu_raw([theta0], [0.0], [0.0], [0.0], imu_height=sensors.imu_height,
                        gyro_bias=float(sim.gyro_bias[0]), accel_offset=float(sim.accel_offset[0]),
                        accel_noise=sensors.accel_noise, gyro_noise=sensors.gyro_noise, rng=rng, g=params.g)
    return [int(v) for v in acc[0]], [int(v) for v in gyro[0]]


def _pick_up(sim: Simulator) -> None:
    """Put the robot upright and still at its place (and count it as standing again after a fall)."""
    sim.set_state([sim.state[0, 0], 0.0, 0.0, 0.0], revive=True)


def run_pil(elf, cfg, *, params: RobotParams | None = None, scenario: Scenario | None = None,
            sensors: SensorConfig | None = None, duration: float = 10.0, faults=(), hold=(),
            start: bool = True, serial_port: int | None = None, wait_host: float = 10.0, freeze_on_fall: bool = True,
            fall_angle: float = math.pi / 2, seed: int = 0, harness_exe=None) -> PilResult:
    """Run the sketch in the loop for ``duration`` seconds after its calibration.

    Parameters
    ----------
    elf : path-like
        The sketch's firmware image (``build_sketch(...).elf``).
    cfg : FirmwareConfig
        Its configuration (pin map, calibration length).
    params, scenario, sensors :
        The plant (defaults: default robot, 0.1 rad initial tilt, default sensors).
    duration : float
        Simulated time after the calibration [s].
    faults : sequence of (t_start, t_end, mode)
        I2C faults: ``FAULT_NACK`` (device off the bus from t_start to t_end)
        or ``FAULT_RESET`` (the MPU-6050 resets at t_start: registers back to
        power-on, asleep; t_end is ignored).
    hold : sequence of (t_start, t_end)
        A hand holds the robot upright and still (state forced to
        ``[x, 0, 0, 0]``) over these intervals.
    start : bool
        Send the protocol's START right after boot (TELEMETRY every tick).
    serial_port : int, optional
        File descriptor of a pty master: the UART bytes go there and host
        bytes read from it go to the chip (so the host logger can run on the
        slave side); without it, START is injected directly.
    wait_host : float
        With ``serial_port``: before letting go of the robot, wait up to this
        long (wall clock) for the host's first bytes (its START), so that a
        slow host does not miss the run.
    freeze_on_fall, fall_angle :
        Passed to the simulator (default: keep simulating past 45 deg so the
        firmware's cut-off can be observed).
    seed : int
        Seed of the calibration-phase gyro noise.
    """
    params = params or RobotParams()
    scenario = scenario if scenario is not None else Scenario(tilt=0.1)
    sensors = sensors or SensorConfig()
    sim = Simulator(params, None, scenario=scenario, sensors=sensors, rate=cfg.rate, full_raw=True,
                    freeze_on_fall=freeze_on_fall, fall_angle=fall_angle)
    rng = np.random.default_rng(seed)
    period = F_CPU // cfg.rate
    calib = int(cfg.calib_samples)
    n_run = int(round(duration * cfg.rate))
    deframer = Deframer(synced=True)  # the simulated UART starts clean: keep the boot HELLO
    frames = []
    uart = bytearray()

    meas0 = sim.measure()
    enc0 = int(meas0.enc[0])
    out_t, out_state, out_pwm, out_stby, out_tick, out_ctrl, inputs = [], [], [], [], [], [], []
    fault_mode = FAULT_NONE
    heard_host = False
    with Harness(elf, pins=cfg.harness_pins, exe=harness_exe) as h:
        theta0 = float(sim.state[0][1])
        acc, gyro = _held_reading(sim, theta0, rng, sensors, params)
        h.set_imu(acc, gyro)
        inputs.append({"k": -calib, "acc": acc, "gyro": gyro, "enc": 0, "fault": FAULT_NONE})
        boot = h.run(40 * period)  # setup() (100 ms MPU reset wait) and the first tick
        if boot.reason != "tick":
            raise ToolchainError(f"the sketch did not reach its first tick ({boot.reason} at cycle {boot.cycle})")
        replies = [boot]
        if start and serial_port is None:
            h.uart_send(encode_frame(Start()))
        tick = 0  # firmware tick index of the reply just received
        k = -calib  # simulation tick of that reply (0 = first control tick)
        while k < n_run:
            reply = replies[-1]
            uart += reply.uart
            frames.extend(deframer.feed(reply.uart))
            if serial_port is not None:
                if k == -1 and not heard_host:
                    select.select([serial_port], [], [], wait_host)
                view = memoryview(reply.uart)
                while view:
                    try:
                        view = view[os.write(serial_port, view):]
                    except BlockingIOError:
                        select.select([], [serial_port], [], 0.05)
                try:
                    host = os.read(serial_port, 4096)
                except BlockingIOError:
                    host = b""
                heard_host = heard_host or bool(host)
                h.uart_send(host)
            if reply.reason != "tick":
                raise ToolchainError(f"firmware stopped ticking ({reply.reason} at cycle {reply.cycle})")
            if k >= 0:
                if reply.pwm_l != reply.pwm_r:
                    raise ToolchainError(f"left and right PWM differ: {reply.pwm_l} vs {reply.pwm_r}")
                out_t.append(k / cfg.rate)
                out_state.append(sim.state[0])
                out_pwm.append(reply.pwm_l)
                out_stby.append(reply.stby)
                out_tick.append(reply.tick_cycles)
                out_ctrl.append(reply.ctrl_cycles)
                sim.advance(float(reply.pwm_l))
                t_next = (k + 1) / cfg.rate
                held = any(a <= t_next < b for a, b in hold)
                if held:  # a hand holds the chassis upright and still: no acceleration either
                    _pick_up(sim)
                meas = sim.measure()
                acc = [int(v) for v in meas.accel_raw[0]]
                gyro = [int(v) for v in meas.gyro_raw[0]]
                if held:
                    acc, gyro = _held_reading(sim, 0.0, rng, sensors, params)
                enc = int(meas.enc[0]) - enc0
            elif k == -1:
                # the next tick is the first control tick: the robot is let go, t = 0
                acc, gyro = [int(v) for v in meas0.accel_raw[0]], [int(v) for v in meas0.gyro_raw[0]]
                enc = 0
            else:
                acc, gyro = _held_reading(sim, theta0, rng, sensors, params)
                enc = 0
            t_next = (k + 1) / cfg.rate
            mode = FAULT_NONE
            for a, b, m in faults:
                if m == FAULT_NACK and a <= t_next < b:
                    mode = FAULT_NACK
                if m == FAULT_RESET and k / cfg.rate < a <= t_next:
                    h.fault(FAULT_RESET)
            if mode != fault_mode:
                h.fault(mode)
                fault_mode = mode
            h.set_imu(acc, gyro)
            span = reply.tick_start + period - reply.cycle - 4000
            h.move_encoders(enc, enc, max(span, 1000))
            inputs.append({"k": k + 1, "acc": acc, "gyro": gyro, "enc": enc, "fault": mode})
            replies.append(h.run(3 * period))
            replies = replies[-2:]
            tick += 1
            k += 1
        # the last reply's bytes, and one more tick so that the last frames leave the UART
        for rest in (replies[-1].uart, h.run(3 * period).uart):
            uart += rest
            frames.extend(deframer.feed(rest))
        regs = h.registers()
    telemetry = [f for f in frames if isinstance(f, Telemetry)]
    events = [f for f in frames if isinstance(f, Event)]
    hellos = [f for f in frames if isinstance(f, Hello)]
    return PilResult(t=np.array(out_t), state=np.array(out_state), pwm=np.array(out_pwm), stby=np.array(out_stby),
                     tick_cycles=np.array(out_tick), ctrl_cycles=np.array(out_ctrl), inputs=inputs,
                     telemetry=telemetry, events=events, hellos=hellos, calib_ticks=calib,
                     resets=replies[-1].resets, uart=bytes(uart), registers=regs)


def python_reference(core, cfg, *, params: RobotParams | None = None, scenario: Scenario | None = None,
                     sensors: SensorConfig | None = None, duration: float = 10.0, excitation=None):
    """The Python simulation of the same controller (``twsbr.plant.simulate``), for :func:`compare`.

    ``excitation``: the r the firmware applied (``PilResult.r``), added to the controller output.
    """
    from twsbr.plant.simulate import simulate

    controller = None
    if getattr(core, "name", "") == "lut-flc":
        from twsbr.fuzzy.controllers import LutController

        controller = LutController(core.program)
    else:
        controller = CoreController(core)
    return simulate(params or RobotParams(), controller, scenario=scenario if scenario is not None else Scenario(tilt=0.1),
                    sensors=sensors or SensorConfig(), duration=duration, rate=cfg.rate, fall_angle=math.pi / 2,
                    excitation=None if excitation is None else np.asarray(excitation, dtype=float))


def compare(pil: PilResult, ref) -> dict:
    """Agreement of the PIL run with the Python simulation ``ref`` (a SimResult of one robot)."""
    n = min(len(pil.t), ref.states.shape[1])
    th_pil = pil.theta[:n]
    th_sim = ref.states[0, :n, 1]
    d = th_pil - th_sim
    tail = slice(max(0, n - int(1.0 / (pil.t[1] - pil.t[0]))), n) if n > 1 else slice(0, n)
    return {
        "ticks": int(n),
        "theta_max_abs_diff": float(np.max(np.abs(d))),
        "theta_rms_diff": float(np.sqrt(np.mean(d * d))),
        "pwm_max_abs_diff": int(np.max(np.abs(pil.pwm[:n] - ref.u[0, :n]))),
        "pil_theta_final": float(th_pil[-1]),
        "sim_theta_final": float(th_sim[-1]),
        "pil_balanced": bool(np.all(np.abs(th_pil) < math.radians(45)) and np.max(np.abs(th_pil[tail])) < 0.05),
        "sim_balanced": bool(np.all(np.abs(th_sim) < math.radians(45)) and np.max(np.abs(th_sim[tail])) < 0.05),
        "tick_cycles_max": int(np.max(pil.tick_cycles)),
        "control_cycles_max": int(np.max(pil.ctrl_cycles)),
        "tolerance": dict(THETA_TOLERANCE),
        "within_tolerance": bool(np.max(np.abs(d)) <= THETA_TOLERANCE["max"]
                                 and np.sqrt(np.mean(d * d)) <= THETA_TOLERANCE["rms"]),
    }
