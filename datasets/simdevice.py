"""A simulated robot that speaks the serial protocol, for tests and demos.

:class:`SimulatedDevice` runs the team's plant (:class:`twsbr.plant.Simulator`:
nonlinear dynamics, raw MPU-6050 and encoder models, actuator with dead zone)
under a stabilising baseline controller (:class:`twsbr.plant.baselines.PDWheel`
by default, which has a wheel-speed path) with the requested excitation added
to its output, exactly as ``docs/protocol.md`` describes the firmware: HELLO
at boot and once a second while idle, START/STOP/SET_EXCITATION/HELLO_REQUEST
with ACKs, one TELEMETRY per control tick, EVENTs for falls and saturation.

It talks over a pty (:meth:`open_pty` returns the slave path that the logger
opens with pyserial like a real port) or a TCP socket (:meth:`open_socket`
returns ``socket://127.0.0.1:PORT``), as fast as the reader takes the bytes
(``speed=None``) or paced to real time (``speed=1``).

Fault injection (:class:`Faults`): random byte corruption, dropped frames, a
reset at a given device time, an unplug at a given device time. The device
keeps the ground truth of what it did (:attr:`sent`, :attr:`corrupted`,
:attr:`dropped`) for the tests.

Run it standalone: ``python -m twsbr.datasets.simdevice --pty`` prints the
port path and serves until killed.
"""

from __future__ import annotations

import argparse
import os
import select
import socket
import sys
import threading
import time
import tty
from dataclasses import dataclass

import numpy as np

from twsbr.errors import ParameterError
from twsbr.datasets.excitation import ExcitationSpec, lfsr_bits
from twsbr.datasets.protocol import (
    THETA_LSB,
    Ack,
    Deframer,
    Event,
    ExcitationFields,
    Hello,
    HelloRequest,
    SetExcitation,
    Start,
    Stop,
    Telemetry,
    encode_frame,
)

__all__ = ["Faults", "ExcitationGenerator", "SimulatedDevice", "plant_tick", "main"]



@dataclass(frozen=True)
class Faults:
    """Faults the simulated device injects.

    Attributes
    ----------
    corrupt_rate : float
        Probability per transmitted byte of being corrupted (XOR with a random non-zero byte).
    drop_rate : float
        Probability per tick that the TELEMETRY frame is not sent (a seq gap).
    reset_at : float or None
        Device time after the first START [s] at which the device resets (once).
    unplug_at : float or None
        Device time after the first START [s] at which the port goes away.
    seed : int
        Seed of the fault draws.
    """

    corrupt_rate: float = 0.0
    drop_rate: float = 0.0
    reset_at: float | None = None
    unplug_at: float | None = None
    seed: int = 0

    def __post_init__(self):
        for name in ("corrupt_rate", "drop_rate"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ParameterError(f"{name} must be in [0, 1)")


class ExcitationGenerator:
    """The device side of the excitation: ``value(k)`` for tick ``k`` since START [counts].

    Parameters
    ----------
    fields : ExcitationFields
        As received in SET_EXCITATION.
    rate : float
        Loop rate [Hz].
    """

    def __init__(self, fields: ExcitationFields, rate: float):
        self.fields = fields
        self.spec = ExcitationSpec.from_fields(fields, rate)
        s = self.spec
        if s.kind == "none":
            self._table = np.zeros(1, dtype=np.int64)
            self._hold = 1
        elif s.kind == "prbs":
            bits = lfsr_bits((1 << s.order) - 1, order=s.order, seed=s.seed).astype(np.int64)
            self._table = (2 * bits - 1) * int(s.amp)
            self._hold = s.hold
        else:
            self._table = s.generate(fields.period, rate)
            self._hold = 1
        self._values = self._table.tolist()
        self._n = len(self._values)

    @property
    def active(self) -> bool:
        return self.spec.kind != "none" and self.spec.amp > 0

    def value(self, k: int) -> int:
        return self._values[(k // self._hold) % self._n]


def plant_tick(sim, r: int, excite: bool) -> tuple:
    """One firmware tick on a :class:`twsbr.plant.Simulator` (batch of 1), in TELEMETRY units.

    Returns
    -------
    tuple
        ``(acc (3 ints), gyro (3 ints), enc, pwm, theta_e4, saturated, fallen, r_applied)``; a
        fallen robot has its motors cut and no excitation (r = 0).
    """
    out = sim.step(r=float(r) if excite else 0.0)
    m = out.meas
    acc = m.accel_raw[0]
    gyr = m.gyro_raw[0]
    fell = bool(out.fell[0])
    theta_e4 = int(round(float(m.theta[0]) / THETA_LSB))
    theta_e4 = -32768 if theta_e4 < -32768 else 32767 if theta_e4 > 32767 else theta_e4
    return ((int(acc[0]), int(acc[1]), int(acc[2])), (int(gyr[0]), int(gyr[1]), int(gyr[2])), int(m.enc[0]),
            int(out.u[0]), theta_e4, bool(out.saturated[0]), fell, 0 if (fell or not excite) else int(r))


def _validate(fields: ExcitationFields) -> bool:
    try:
        if fields.kind == 1 and (fields.hold < 1 or not 2 <= fields.order <= 16):
            return False
        if fields.kind in (2, 3) and (fields.f_lo >= fields.f_hi or fields.period < 2):
            return False
        if fields.kind > 3 or fields.amp > 255:
            return False
        ExcitationGenerator(fields, 200.0)
        return True
    except (ParameterError, ValueError):
        return False


class SimulatedDevice:
    """A simulated robot on a pty or TCP socket (see the module docstring).

    Parameters
    ----------
    params : RobotParams, optional
        The robot (default ``RobotParams()``).
    controller : Controller or str
        A :class:`~twsbr.plant.control.Controller` or a baseline name for
        :func:`twsbr.plant.baselines.make_baseline` (default ``"pd"``).
    rate : int
        Control loop rate [Hz].
    sensors : SensorConfig, optional
        Sensor model (noise, bias, counts per revolution).
    scenario : Scenario, optional
        Initial tilt, pushes, added mass and the sensor seed.
    excitation : str or ExcitationSpec, optional
        The excitation configured at boot (before any SET_EXCITATION).
    faults : Faults, optional
        Faults to inject.
    speed : float or None
        None: as fast as the reader takes the bytes; otherwise a multiple of real time.
    hello_period : float
        Seconds between HELLOs while idle (host clock).
    replay : float or None
        If given, simulate this many seconds of plant at START and then stream
        that trajectory in a loop (device time, seq and encoders continue):
        for long transport tests at rates the live plant cannot keep up with.
    record : bool
        Keep every TELEMETRY frame sent (:attr:`sent`) for comparisons.
    name : str
        Firmware name in HELLO.
    """

    def __init__(self, params=None, *, controller="pd", rate: int = 200, sensors=None, scenario=None,
                 excitation=None, faults: Faults | None = None, speed: float | None = None,
                 hello_period: float = 1.0, replay: float | None = None, record: bool = False,
                 name: str = "twsbr-sim"):
        from twsbr.plant.params import RobotParams
        from twsbr.plant.sensors import SensorConfig

        self.params = params if params is not None else RobotParams()
        self.controller = controller
        self.rate = int(rate)
        self.sensors = sensors if sensors is not None else SensorConfig()
        self.scenario = scenario
        if isinstance(excitation, str):
            from twsbr.datasets.excitation import parse_excitation

            excitation = parse_excitation(excitation)
        self.excitation = excitation
        self.faults = faults if faults is not None else Faults()
        self.speed = speed
        self.hello_period = hello_period
        self.replay = replay
        self.record = record
        self.name = name
        # Ground truth for the tests.
        self.sent: list[tuple[int, Telemetry]] = []
        self.sent_count = 0
        self.corrupted: list[tuple[int, int, int]] = []  # (boot, seq, byte index in frame)
        self.dropped: list[tuple[int, int]] = []
        #: With ``record``: every frame sent, as (type, boot, seq or -1, length, corrupted byte positions).
        self.transmissions: list[tuple] = []
        self.resets = 0
        self.commands: list[str] = []
        self.bytes_out = 0
        #: Frames cut short because the host stopped reading (see :meth:`_write`).
        self.tx_discarded = 0
        self.error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._halt = threading.Event()
        self._master = self._slave = None
        self._server = self._conn = None
        self.url = None

    # -- transports -----------------------------------------------------------
    def open_pty(self) -> str:
        """Create a pty; returns the slave path to open with pyserial."""
        master, slave = os.openpty()
        tty.setraw(slave)
        self._master, self._slave = master, slave
        self.url = os.ttyname(slave)
        return self.url

    def open_socket(self, port: int = 0) -> str:
        """Listen on 127.0.0.1; returns ``socket://127.0.0.1:PORT`` (one client at a time)."""
        srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(("127.0.0.1", port))
        srv.listen(1)
        self._server = srv
        self.url = f"socket://127.0.0.1:{srv.getsockname()[1]}"
        return self.url

    def _write(self, data: bytes) -> bool:
        """Write ``data``; False when the other side is gone.

        When nobody has read for 2 s (the host stopped reading but the port is
        still open), the rest of the frame is discarded, as the UNO's USB
        bridge does, and counted in :attr:`tx_discarded`: the device carries
        on and still reads the host's commands (a STOP sent after the host's
        last read is then seen).
        """
        view = memoryview(data)
        deadline = None
        while view:
            if self._halt.is_set():
                return False
            try:
                if self._conn is not None:
                    n = self._conn.send(view)
                else:
                    n = os.write(self._master, view)
                view = view[n:]
                deadline = None
            except BlockingIOError:
                now = time.monotonic()
                deadline = deadline or now + 2.0
                if now > deadline:
                    self.tx_discarded += 1
                    self.bytes_out += len(data) - len(view)
                    return True
                fd = self._conn.fileno() if self._conn is not None else self._master
                select.select([], [fd], [], 0.05)
            except OSError:
                return False
        self.bytes_out += len(data)
        return True

    def _read_commands(self) -> bytes:
        fd = self._conn.fileno() if self._conn is not None else self._master
        try:
            r, _, _ = select.select([fd], [], [], 0)
            if not r:
                return b""
            data = self._conn.recv(4096) if self._conn is not None else os.read(self._master, 4096)
            if self._conn is not None and not data:
                raise ConnectionError("client closed")
            return data
        except BlockingIOError:
            return b""

    # -- lifecycle --------------------------------------------------------------
    def start(self) -> "SimulatedDevice":
        """Serve in a background thread."""
        if self.url is None:
            self.open_pty()
        self._thread = threading.Thread(target=self._serve, name="twsbr-simdevice", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop serving and close the transport."""
        self._halt.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self.close()

    def close(self) -> None:
        for attr in ("_conn", "_server"):
            obj = getattr(self, attr)
            if obj is not None:
                try:
                    obj.close()
                except OSError:
                    pass
                setattr(self, attr, None)
        for attr in ("_master", "_slave"):
            fd = getattr(self, attr)
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
                setattr(self, attr, None)

    def unplug(self) -> None:
        """Make the port go away (the logger sees a disconnected device)."""
        self._halt.set()
        self.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    # -- the firmware ----------------------------------------------------------
    def _make_sim(self):
        from twsbr.plant.baselines import make_baseline
        from twsbr.plant.scenario import Scenario
        from twsbr.plant.simulate import Simulator

        ctrl = self.controller
        if isinstance(ctrl, str):
            ctrl = make_baseline(ctrl, self.params, rate=self.rate)
        scenario = self.scenario if self.scenario is not None else Scenario(seed=0)
        return Simulator(self.params, ctrl, scenario=scenario, sensors=self.sensors, rate=self.rate,
                         full_raw=True, running=False)

    def _hello(self, reset_cause: int) -> Hello:
        return Hello(name=self.name, fw_major=0, fw_minor=1, fw_patch=0, config_hash=0x51D0_0001,
                     loop_hz=self.rate, accel_fs_g=2, gyro_fs_dps=250, gyro_pitch=1,
                     enc_cpr_x100=int(round(self.sensors.counts_per_rev * 100)),
                     wheel_radius_10um=int(round(self.params.R * 1e5)), reset_cause=reset_cause,
                     excitation=self._fields)

    def _serve(self) -> None:
        try:
            if self._server is not None:
                self._server.settimeout(0.2)
                while not self._halt.is_set():
                    try:
                        self._conn, _ = self._server.accept()
                        break
                    except socket.timeout:
                        continue
                if self._conn is None:
                    return
                self._conn.setblocking(False)
            else:
                os.set_blocking(self._master, False)
            self._run()
        except Exception as exc:  # noqa: BLE001 - reported through .error
            if not self._halt.is_set():
                self.error = exc

    def _run(self) -> None:
        rng = np.random.default_rng(self.faults.seed)
        faults = self.faults
        corrupt_p = faults.corrupt_rate
        next_corrupt = int(rng.geometric(corrupt_p)) - 1 if corrupt_p > 0 else -1
        sim = self._make_sim()
        sim.reset()
        self._fields = self.excitation.to_fields(self.rate) if self.excitation is not None else ExcitationFields()
        gen = ExcitationGenerator(self._fields, self.rate)
        deframer = Deframer(synced=True)  # like the firmware's receiver: clean at boot
        boot = 0
        tick = 0                 # control ticks since boot (seq, t_us)
        k = 0                    # excitation tick since START
        streaming = False
        first_start_tick = None  # device ticks streamed since the first START (fault clock)
        streamed = 0
        did_reset = False
        fallen_reported = False
        sat_run = False
        period_us = 1_000_000 // self.rate if 1_000_000 % self.rate == 0 else None
        last_hello = -1e9
        reset_cause = 0x01
        wall0 = time.monotonic()
        wall_tick0 = 0
        replay_buf = None
        replay_i = 0
        enc_offset = 0
        sent_append = self.sent.append

        def send(frame) -> bool:
            nonlocal next_corrupt
            data = encode_frame(frame)
            hits = ()
            if next_corrupt >= 0:
                if next_corrupt < len(data):
                    buf = bytearray(data)
                    pos = []
                    while 0 <= next_corrupt < len(buf):
                        buf[next_corrupt] ^= int(rng.integers(1, 256))
                        pos.append(next_corrupt)
                        self.corrupted.append((boot, frame.seq if isinstance(frame, Telemetry) else -1,
                                               next_corrupt))
                        next_corrupt += int(rng.geometric(corrupt_p))
                    next_corrupt -= len(buf)
                    data = bytes(buf)
                    hits = tuple(pos)
                else:
                    next_corrupt -= len(data)
            if self.record:
                self.transmissions.append((frame.TYPE, boot, getattr(frame, "seq", -1), len(data), hits))
            return self._write(data)

        def boot_hello():
            nonlocal last_hello
            last_hello = time.monotonic()
            return send(self._hello(reset_cause))

        if not boot_hello():
            return
        while not self._halt.is_set():
            # Commands from the host.
            data = self._read_commands()
            if data:
                for fr in deframer.feed(data):
                    if isinstance(fr, Start):
                        self.commands.append("start")
                        if not streaming:
                            sim.start()
                        streaming = True
                        k = 0
                        if first_start_tick is None:
                            first_start_tick = 0
                        send(Ack(cmd=Start.TYPE, status=0))
                        if self.replay is not None and replay_buf is None:
                            replay_buf = self._precompute(sim, gen)
                            replay_i = 0
                        wall0, wall_tick0 = time.monotonic(), tick
                    elif isinstance(fr, Stop):
                        self.commands.append("stop")
                        streaming = False
                        sim.stop()
                        send(Ack(cmd=Stop.TYPE, status=0))
                    elif isinstance(fr, SetExcitation):
                        self.commands.append("set")
                        if _validate(fr.excitation):
                            self._fields = fr.excitation
                            gen = ExcitationGenerator(self._fields, self.rate)
                            k = 0
                            send(Ack(cmd=SetExcitation.TYPE, status=0))
                        else:
                            send(Ack(cmd=SetExcitation.TYPE, status=2))
                    elif isinstance(fr, HelloRequest):
                        self.commands.append("hello_request")
                        send(self._hello(reset_cause))
            if not streaming:
                if time.monotonic() - last_hello >= self.hello_period:
                    if not boot_hello():
                        return
                time.sleep(0.002)
                continue
            # Fault clock: device time since the first START.
            t_fault = streamed / self.rate
            if faults.unplug_at is not None and t_fault >= faults.unplug_at:
                self.unplug()
                return
            if faults.reset_at is not None and not did_reset and t_fault >= faults.reset_at:
                did_reset = True
                self.resets += 1
                boot += 1
                tick = 0
                k = 0
                streaming = False
                sim.stop()
                reset_cause = 0x02  # external reset
                self._fields = self.excitation.to_fields(self.rate) if self.excitation is not None \
                    else ExcitationFields()
                gen = ExcitationGenerator(self._fields, self.rate)
                if not boot_hello():
                    return
                continue
            # One control tick.
            r = gen.value(k)
            if replay_buf is not None:
                acc, gyr, enc, u, th, sat, fell, r = replay_buf[replay_i]
                enc += enc_offset
                replay_i += 1
                if replay_i == len(replay_buf):
                    replay_i = 0
                    enc_offset += replay_buf[-1][2] - replay_buf[0][2]
            else:
                acc, gyr, enc, u, th, sat, fell, r = plant_tick(sim, r, gen.active)
            flags = 0x01 | (0x02 if gen.active else 0)
            if fell:
                flags |= 0x04 | 0x08
            if sat:
                flags |= 0x10
            t_us = tick * period_us if period_us is not None else (tick * 1_000_000) // self.rate
            seq = tick & 0xFFFF
            tel = Telemetry(seq=seq, t_us=t_us & 0xFFFFFFFF, ax=acc[0], ay=acc[1], az=acc[2],
                            gx=gyr[0], gy=gyr[1], gz=gyr[2], enc_l=enc, enc_r=enc, pwm_l=u, pwm_r=u,
                            r=r, theta=th, flags=flags)
            if fell and not fallen_reported:
                fallen_reported = True
                send(Event(seq=seq, t_us=tel.t_us, code=1, value=th))
                send(Event(seq=seq, t_us=tel.t_us, code=2, value=0))
            if sat and not sat_run:
                send(Event(seq=seq, t_us=tel.t_us, code=5, value=u))
            sat_run = sat
            if faults.drop_rate > 0 and rng.random() < faults.drop_rate:
                self.dropped.append((boot, seq))
            else:
                if self.record:
                    sent_append((boot, tel))
                self.sent_count += 1
                if not send(tel):
                    return
            tick += 1
            k += 1
            streamed += 1
            if self.speed is not None:
                ahead = (tick - wall_tick0) / (self.rate * self.speed) - (time.monotonic() - wall0)
                if ahead > 0.002:
                    time.sleep(ahead)

    def _precompute(self, sim, gen) -> list:
        """Simulate ``replay`` seconds of plant with the current excitation (for replay mode)."""
        n = max(1, int(round(self.replay * self.rate)))
        return [plant_tick(sim, gen.value(k), gen.active) for k in range(n)]


def main(argv=None) -> int:
    """``python -m twsbr.datasets.simdevice``: serve a simulated robot until killed."""
    p = argparse.ArgumentParser(prog="python -m twsbr.datasets.simdevice", description=__doc__.splitlines()[0])
    g = p.add_mutually_exclusive_group()
    g.add_argument("--pty", action="store_true", help="serve on a new pty (default)")
    g.add_argument("--socket", type=int, metavar="PORT", help="serve on socket://127.0.0.1:PORT (0: any)")
    p.add_argument("--robot", help="robot TOML file (default: the default robot)")
    p.add_argument("--rate", type=int, default=200, help="loop rate [Hz]")
    p.add_argument("--excite", help="excitation at boot, e.g. prbs:amp=40")
    p.add_argument("--speed", type=float, help="multiple of real time (default: as fast as the reader)")
    p.add_argument("--replay", type=float, help="loop a precomputed trajectory of this many seconds")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    p.add_argument("--tilt", type=float, default=0.02, help="initial tilt [rad]")
    p.add_argument("--corrupt", type=float, default=0.0, help="byte corruption probability")
    p.add_argument("--drop", type=float, default=0.0, help="frame drop probability")
    p.add_argument("--reset-at", type=float, help="reset after this much streamed time [s]")
    p.add_argument("--unplug-at", type=float, help="unplug after this much streamed time [s]")
    p.add_argument("--hello-period", type=float, default=1.0)
    args = p.parse_args(argv)
    from twsbr.plant.scenario import Scenario

    params = None
    sensors = None
    if args.robot:
        from twsbr.plant.params import load_robot
        from twsbr.plant.sensors import SensorConfig

        params, extra = load_robot(args.robot)
        if "sensors" in extra:
            sensors = SensorConfig.from_dict(extra["sensors"])
    dev = SimulatedDevice(params, rate=args.rate, sensors=sensors, scenario=Scenario(tilt=args.tilt, seed=args.seed),
                          excitation=args.excite, speed=args.speed, replay=args.replay,
                          hello_period=args.hello_period,
                          faults=Faults(corrupt_rate=args.corrupt, drop_rate=args.drop, reset_at=args.reset_at,
                                        unplug_at=args.unplug_at, seed=args.seed))
    url = dev.open_socket(args.socket) if args.socket is not None else dev.open_pty()
    print(url, flush=True)
    dev.start()
    try:
        while dev._thread.is_alive():
            dev._thread.join(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        dev.stop()
    if dev.error is not None:
        print(f"simdevice: {type(dev.error).__name__}: {dev.error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
