"""Bit-exact Python twin of the sketch's per-tick arithmetic (``twsbr_app.c``).

Fed the same raw MPU-6050 readings and encoder counts as the firmware, the
twin gives the same tilt estimate, controller inputs, PWM, flags and events,
bit for bit: the tests compare it with the host build and with the complete
sketch running in simavr. The integer formulas are documented in
``docs/firmware.md`` ("Sensor and safety arithmetic").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from twsbr.firmware.generate import FirmwareConfig, derived_constants

__all__ = ["AppTwin", "TickIn", "TickOut", "atan2_u", "ATAN_TABLE", "HALF_PI_U",
           "S_CALIB", "S_RUN", "S_FALLEN", "S_FAULT", "FLAGS"]

S_CALIB, S_RUN, S_FALLEN, S_FAULT = 0, 1, 2, 3
FLAGS = {"streaming": 0x01, "exciting": 0x02, "fallen": 0x04, "motor_cut": 0x08, "saturated": 0x10,
         "i2c_error": 0x20, "overrun": 0x40}
EV_FALL, EV_MOTOR_CUTOFF, EV_I2C_ERROR, EV_WATCHDOG, EV_SATURATION, EV_UPRIGHT, EV_OVERRUN = range(1, 8)

HALF_PI_U = 26353589
PI_U = 52707179
TH_LIMIT_U = 53687091
#: round(atan(i / 128) * 2^24), i = 0..128: the firmware's atan table [2^-24 rad].
ATAN_TABLE = tuple(int(round(math.atan(i / 128) * 2**24)) for i in range(129))


def _sat16(v: int) -> int:
    return 32767 if v > 32767 else -32768 if v < -32768 else v


def _div_round(a: int, b: int) -> int:
    """C's ``a >= 0 ? (a + b/2) / b : -((-a + b/2) / b)`` (round half away from zero)."""
    return (a + b // 2) // b if a >= 0 else -((-a + b // 2) // b)


def _atan_q15(t: int) -> int:
    i, f = t >> 8, t & 255
    lo = ATAN_TABLE[i]
    if i >= 128:
        return lo
    return lo + (((ATAN_TABLE[i + 1] - lo) * f + 128) >> 8)


def atan2_u(y: int, x: int) -> int:
    """The firmware's ``atan2(y, x)`` [2^-24 rad]: one rounded division and the table, exact integers."""
    if x == 0 and y == 0:
        return 0
    ax, ay = abs(x), abs(y)
    if ay <= ax:
        a = _atan_q15(((ay << 15) + ax // 2) // ax)
    else:
        a = HALF_PI_U - _atan_q15(((ax << 15) + ay // 2) // ay)
    if x < 0:
        a = PI_U - a
    return -a if y < 0 else a


@dataclass
class TickIn:
    """Inputs of one tick (raw counts), as ``twsbr_in_t``."""

    acc: tuple
    gyro: tuple
    enc_l: int = 0
    enc_r: int = 0
    imu_ok: int = 1
    imu_status: int = 0
    overrun: int = 0


@dataclass
class TickOut:
    """Outputs of one tick, as ``twsbr_out_t``."""

    pwm: int = 0
    r: int = 0
    theta_tel: int = 0
    theta: int = 0
    omega: int = 0
    speed: int = 0
    u: int = 0
    flags: int = 0
    motors_on: int = 0
    events: list = field(default_factory=list)

    def astuple(self) -> tuple:
        return (self.pwm, self.r, self.theta_tel, self.theta, self.omega, self.speed, self.u, self.flags,
                self.motors_on, tuple(self.events))


class AppTwin:
    """The per-tick state machine of the sketch, one robot.

    Parameters
    ----------
    cfg : FirmwareConfig
    core : ControlCore
        Its :meth:`~ControlCore.reference` provides the controller step.
    """

    def __init__(self, cfg: FirmwareConfig, core):
        self.cfg = cfg
        self.core = core
        self.c = derived_constants(cfg, core)
        self.ctrl = core.reference()
        self.exc = _ExcitationTwin(cfg)
        self.init()

    def init(self) -> None:
        self.state = S_CALIB
        self.calibrated = False
        self.streaming = False
        self.saturated_prev = False
        self.count = 0
        self.gyro_sum = 0
        self.acc_sum = [0, 0]
        self.bias = 0
        self.th = 0
        self.enc_prev = 0
        self.exc.restart()
        self.ctrl.reset()

    def start(self) -> None:
        self.exc.restart()
        self.streaming = True

    def stop(self) -> None:
        self.streaming = False
        self.exc.restart()

    def _tilt(self, acc) -> int:
        return atan2_u(int(acc[1]), int(acc[2]))

    @staticmethod
    def tel_theta(th: int) -> int:
        return _sat16(((th >> 8) * 10000 + 32768) >> 16)

    def _go_running(self) -> None:
        self.state = S_RUN
        self.count = 0
        self.ctrl.reset()

    def step(self, t: TickIn) -> TickOut:
        c = self.c
        o = TickOut()
        enc = int(t.enc_l) + int(t.enc_r)
        denc = enc - self.enc_prev
        self.enc_prev = enc
        was_on = self.state == S_RUN
        o.flags = FLAGS["streaming"] if self.streaming else 0
        if t.overrun:
            o.flags |= FLAGS["overrun"]
            o.events.append((EV_OVERRUN, 0))
        asum = sum(abs(int(v)) for v in t.acc)
        if not t.imu_ok or asum < c["ACC_MIN_SUM"]:
            o.flags |= FLAGS["i2c_error"]
            if self.state != S_FAULT:
                o.events.append((EV_I2C_ERROR, 0x100 if t.imu_ok else int(t.imu_status)))
                if was_on:
                    o.events.append((EV_MOTOR_CUTOFF, EV_I2C_ERROR))
                self.state = S_FAULT
            self.count = 0
            return self._cut(o)
        g = _sat16(self.cfg.gyro_sign * int(t.gyro[self.cfg.gyro_axis]))
        if self.state == S_FAULT:
            self.count += 1
            if self.count < c["FAULT_OK_TICKS"]:
                return self._cut(o)
            self.th = self._tilt(t.acc)
            if not self.calibrated:
                self.state, self.count, self.gyro_sum = S_CALIB, 0, 0
                self.acc_sum = [0, 0]
                return self._cut(o)
            if abs(self.th) < c["FALL_U"]:
                self._go_running()
            else:
                self.state, self.count = S_FALLEN, 0
            denc = 0
        if self.state == S_CALIB:
            self.gyro_sum += g
            self.acc_sum[0] += int(t.acc[1])
            self.acc_sum[1] += int(t.acc[2])
            self.count += 1
            if self.count < c["CALIB_N"]:
                return self._cut(o)
            n = c["CALIB_N"]
            self.bias = _div_round(self.gyro_sum, n)
            self.calibrated = True
            self.th = atan2_u(_div_round(self.acc_sum[0], n), _div_round(self.acc_sum[1], n))
            if abs(self.th) < c["FALL_U"]:
                self._go_running()
            else:
                self.state, self.count = S_FALLEN, 0
            return self._cut(o)
        om = _sat16(g - self.bias)
        p = self.th + ((om * c["KG"] + 128) >> 8)
        d = max(-16777216, min(16777216, self._tilt(t.acc) - p))
        p += ((d >> 8) * c["FILTER_W14"]) >> 6
        p = max(-TH_LIMIT_U, min(TH_LIMIT_U, p))
        self.th = p
        denc = max(-4096, min(4096, denc))
        o.theta = _sat16((((p >> c["TH_P"]) * c["TH_K"]) + c["TH_R"]) >> c["TH_S"])
        o.omega = _sat16(((om * c["OM_K"]) + c["OM_R"]) >> c["OM_S"])
        o.speed = _sat16((denc * c["SP_KE"] + om * c["SP_KW"] + c["SP_R"]) >> c["SP_S"])
        if self.state == S_RUN and abs(p) > c["FALL_U"]:
            self.state, self.count = S_FALLEN, 0
            o.events.append((EV_FALL, self.tel_theta(p)))
            o.events.append((EV_MOTOR_CUTOFF, EV_FALL))
        elif self.state == S_FALLEN:
            if abs(p) < c["REARM_U"] and -c["STILL_LSB"] < om < c["STILL_LSB"]:
                self.count += 1
                if self.count >= c["STILL_TICKS"]:
                    self._go_running()
                    o.events.append((EV_UPRIGHT, self.tel_theta(p)))
            else:
                self.count = 0
        if self.state != S_RUN:
            return self._cut(o)
        u = int(self.ctrl.step(o.theta, o.omega, o.speed))
        o.u = u
        r = 0
        if self.streaming:
            r = self.exc.next()
            if self.exc.kind:
                o.flags |= FLAGS["exciting"]
        v = u + r
        sat = False
        if v > 255:
            v, sat = 255, True
        if v < -255:
            v, sat = -255, True
        if u >= 255 or u <= -255:
            sat = True
        if sat:
            o.flags |= FLAGS["saturated"]
            if not self.saturated_prev:
                o.events.append((EV_SATURATION, v))
        self.saturated_prev = sat
        o.pwm, o.r, o.motors_on = v, r, 1
        o.theta_tel = self.tel_theta(self.th)
        return o

    def _cut(self, o: TickOut) -> TickOut:
        if self.streaming:
            self.exc.next()
        o.flags |= FLAGS["motor_cut"]
        if self.state == S_FALLEN:
            o.flags |= FLAGS["fallen"]
        self.saturated_prev = False
        o.pwm = o.r = o.motors_on = 0
        o.theta_tel = self.tel_theta(self.th)
        return o


class _ExcitationTwin:
    """``twsbr_excite.c``: PRBS (bit-exact with the host), table multisine, fixed-point chirp."""

    def __init__(self, cfg: FirmwareConfig):
        from twsbr.datasets.excitation import LFSR_TAPS, multisine, parse_excitation

        self.rate = cfg.rate
        spec = parse_excitation(cfg.excitation).quantized(cfg.rate)
        self.f = spec.to_fields(cfg.rate)
        self.taps = LFSR_TAPS
        self.kind = self.f.kind
        self.table = None
        if self.kind == 2:
            import numpy as np

            n = int(self.f.period)
            w = multisine(n, rate=cfg.rate, amp=1, fmin=self.f.f_lo / 100.0, fmax=self.f.f_hi / 100.0,
                          normalized=True)
            self.table = [int(v) for v in np.clip(np.rint(w * 2**14), -16384, 16384)]
        self.sin_q = [int(round(32767 * math.sin(math.pi / 2 * j / 256))) for j in range(257)]
        self.restart()

    def restart(self) -> None:
        f = self.f
        self.i = 0
        self.r = 0
        self.hold_left = 0
        self.phase = 0
        if f.kind == 1:
            mask = (1 << f.order) - 1
            self.lfsr = (f.seed & mask) or 1
        if f.kind == 3:
            den_a = 100 * self.rate
            den_b = 200 * self.rate * f.period
            self.inc_a = (((f.f_lo << 32) + den_a // 2) // den_a) & 0xFFFFFFFF
            self.inc_b = ((((f.f_hi - f.f_lo) << 32) + den_b // 2) // den_b) & 0xFFFFFFFF

    def sin_q15(self, phase: int) -> int:
        quadrant = phase >> 30
        within = phase & 0x3FFFFFFF
        if quadrant & 1:
            within = 0x40000000 - within
        j = within >> 22
        frac = (within >> 6) & 0xFFFF
        a = self.sin_q[j]
        b = self.sin_q[j + 1 if j < 256 else 256]
        s = a + ((((b - a) * frac) + 32768) >> 16)
        return -s if quadrant & 2 else s

    def next(self) -> int:
        f = self.f
        if f.kind == 1:
            if self.hold_left == 0:
                bit = self.lfsr & 1
                self.lfsr >>= 1
                if bit:
                    self.lfsr ^= self.taps[f.order]
                self.r = f.amp if bit else -f.amp
                self.hold_left = f.hold
            self.hold_left -= 1
            return self.r
        if f.kind == 2:
            w = self.table[self.i]
            self.i = (self.i + 1) % f.period
            v = f.amp * w
            self.r = (v + (8192 if v >= 0 else 8191)) >> 14
            return self.r
        if f.kind == 3:
            v = f.amp * self.sin_q15(self.phase)
            self.r = (v + (16384 if v >= 0 else 16383)) >> 15
            self.phase = (self.phase + self.inc_a + self.inc_b * (2 * self.i + 1)) & 0xFFFFFFFF
            self.i += 1
            if self.i >= f.period:
                self.i, self.phase = 0, 0
            return self.r
        self.r = 0
        return 0
