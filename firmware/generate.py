"""Write the Arduino sketch folder: .ino, portable C, PROGMEM tables, Makefiles.

``write_sketch(out_dir, core, config)`` produces ``out_dir/<name>/``::

    <name>.ino            hardware side (Wire, Timer2 tick, TB6612FNG, encoders, protocol)
    twsbr_config.h        this robot's constants (pins, filter weights, limits, units)
    twsbr_control.h/.c    the control core (table FLC or baseline), host-compilable
    twsbr_*_table.h       PROGMEM tables
    twsbr_app.h/.c        per-tick arithmetic (calibration, filter, safety, excitation)
    twsbr_excite.h/.c     on-board excitation (PRBS bit-exact with the host)
    twsbr_proto.h/.c      COBS + CRC-16 framing of docs/protocol.md
    twsbr_pgm.h           flash access on the AVR, plain arrays on a PC
    Makefile              plain avr-gcc build (compiles Debian's Arduino core itself)
    Makefile.arduino      the same sketch through arduino-mk, board uno
    host/twsbr_host.c     PC/AVR test driver of the portable C

All constants are computed here from the robot file (``[robot]``,
``[sensors]``, ``[pins]``, ``[firmware]``) and recorded in ``config.json``.
"""

from __future__ import annotations

import json
import math
import zlib
from dataclasses import asdict, dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from twsbr.errors import ParameterError
from twsbr.files import atomic_write_text
from twsbr.plant.params import RobotParams
from twsbr.plant.sensors import GYRO_LSB_PER_RAD_S, SensorConfig

__all__ = [
    "DEFAULT_PINS",
    "PWM_PINS",
    "FirmwareConfig",
    "firmware_config",
    "derived_constants",
    "write_sketch",
    "SKETCH_STATIC_FILES",
    "atan_table",
]

#: Default pin map (Arduino UNO pin numbers) of the OSOYOO balance shield's
#: TB6612FNG and encoders, as in the kit's example firmware. Check it against
#: your shield and override any entry in the robot file's ``[pins]`` table.
DEFAULT_PINS = {
    "pwm_l": 9, "in1_l": 7, "in2_l": 6,     # TB6612FNG channel A: PWMA, AIN1, AIN2 (left motor)
    "pwm_r": 10, "in1_r": 13, "in2_r": 12,  # channel B: PWMB, BIN1, BIN2 (right motor)
    "stby": 8,                              # STBY (high = driver enabled)
    "enc_l_a": 2, "enc_l_b": 4,             # left encoder channels A (edges counted) and B (direction)
    "enc_r_a": 3, "enc_r_b": 5,             # right encoder
}
#: Pins with a hardware PWM output that Timer2 (the tick) leaves free.
PWM_PINS = (5, 6, 9, 10)

SKETCH_STATIC_FILES = ("twsbr_app.h", "twsbr_app.c", "twsbr_excite.h", "twsbr_excite.c", "twsbr_proto.h",
                       "twsbr_proto.c", "twsbr_pgm.h")

FW_VERSION = (0, 1, 0)


@dataclass(frozen=True)
class FirmwareConfig:
    """Everything of the sketch that is not the controller.

    Attributes
    ----------
    name : str
        Sketch name (folder and .ino), also the HELLO firmware name (first 12 chars).
    rate : int
        Control loop rate [Hz]; must divide 1000 (the Timer2 interrupt runs at 1 kHz).
    baud : int
        Serial baud rate (500000: exact on a 16 MHz UNO).
    wheel_radius : float
        R [m] (for the speed input and HELLO).
    counts_per_rev : float
        Encoder counts per wheel revolution (edges of channel A).
    filter_weight : float
        Complementary filter weight ``a`` on the integrated gyro.
    calib_samples : int
        Gyro-bias calibration samples at start-up (ticks, robot still).
    fall_angle : float
        Motors cut beyond this tilt [rad] (45 deg).
    rearm_angle, still_rate, still_time : float
        Re-arm after a fall once ``|theta| < rearm_angle`` [rad] and
        ``|omega| < still_rate`` [rad/s] hold for ``still_time`` [s].
    fault_ok_ticks : int
        Good IMU reads needed after a sensor failure before the motors run again.
    i2c_timeout_us : int
        Wire timeout [us] (a hung bus is reset).
    dlpf : int
        MPU-6050 CONFIG register (digital low-pass; 2 = 94/98 Hz).
    pins : dict
        Pin map (keys of :data:`DEFAULT_PINS`), plus ``inv_l``/``inv_r`` (0/1: swap a
        motor's direction) and ``enc_l_sign``/``enc_r_sign`` (+1/-1: flip an encoder).
    gyro_axis, gyro_sign : int
        Gyro axis (0 = x) and sign of the pitch rate.
    excitation : str
        Excitation spec compiled in (``none``, ``prbs:...``, ``multisine:...``, ``chirp:...``).
    """

    name: str = "twsbr_flc"
    rate: int = 200
    baud: int = 500000
    wheel_radius: float = 0.035
    counts_per_rev: float = 780.0
    filter_weight: float = 0.98
    calib_samples: int = 200
    fall_angle: float = math.radians(45.0)
    rearm_angle: float = math.radians(5.0)
    still_rate: float = 0.3
    still_time: float = 0.5
    fault_ok_ticks: int = 4
    i2c_timeout_us: int = 3000
    dlpf: int = 2
    pins: Mapping[str, int] = field(default_factory=lambda: dict(DEFAULT_PINS))
    gyro_axis: int = 0
    gyro_sign: int = 1
    excitation: str = "none"

    def __post_init__(self):
        import re

        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,62}", self.name):
            raise ParameterError(f"sketch name must be a C identifier (letters, digits, _), got {self.name!r}")
        if self.rate <= 0 or 1000 % int(self.rate):
            raise ParameterError(f"loop rate must divide 1000 Hz (Timer2 runs at 1 kHz), got {self.rate}")
        if not 0.0 <= self.filter_weight < 1.0:
            raise ParameterError(f"filter_weight must be in [0, 1), got {self.filter_weight}")
        if not 1 <= self.calib_samples <= 10000:
            raise ParameterError(f"calib_samples must be in 1..10000, got {self.calib_samples}")
        if not 0 < self.fall_angle <= math.pi / 2:
            raise ParameterError(f"fall angle must be in (0, 90] deg, got {math.degrees(self.fall_angle)}")
        if not 0 < self.rearm_angle < self.fall_angle:
            raise ParameterError("the re-arm angle must be positive and below the fall angle")
        pins = dict(DEFAULT_PINS)
        extra = {"inv_l": 0, "inv_r": 0, "enc_l_sign": 1, "enc_r_sign": 1}
        for key, value in dict(self.pins).items():
            if key not in pins and key not in extra:
                raise ParameterError(f"unknown pin {key!r} (known: {', '.join(list(DEFAULT_PINS) + list(extra))})")
            if isinstance(value, bool) or not isinstance(value, int):
                raise ParameterError(f"pin {key} must be an integer, got {value!r}")
            (pins if key in pins else extra)[key] = value
        for key, value in pins.items():
            if not 0 <= value <= 19:
                raise ParameterError(f"pin {key}={value}: an UNO has pins 0..19 (A0 = 14)")
            if value in (0, 1, 18, 19):
                raise ParameterError(f"pin {key}={value} is taken by the serial port (0, 1) or I2C (A4, A5)")
        for key in ("pwm_l", "pwm_r"):
            if pins[key] not in PWM_PINS:
                raise ParameterError(f"pin {key}={pins[key]} must be a PWM pin not on Timer2: {PWM_PINS}")
        used = list(pins.values())
        if len(set(used)) != len(used):
            raise ParameterError(f"pin map uses a pin twice: {pins}")
        for key in ("inv_l", "inv_r"):
            if extra[key] not in (0, 1):
                raise ParameterError(f"{key} must be 0 or 1")
        for key in ("enc_l_sign", "enc_r_sign"):
            if extra[key] not in (1, -1):
                raise ParameterError(f"{key} must be +1 or -1")
        pins.update(extra)
        object.__setattr__(self, "pins", pins)
        if self.gyro_axis not in (0, 1, 2) or self.gyro_sign not in (1, -1):
            raise ParameterError("gyro_axis must be 0..2 and gyro_sign +1/-1")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["pins"] = dict(self.pins)
        return d

    @property
    def harness_pins(self) -> str:
        """The pin map as the harness's ``--pins`` option."""
        return ",".join(f"{k}={v}" for k, v in self.pins.items())


_FW_KEYS = {f.name for f in fields(FirmwareConfig)}


def firmware_config(robot: RobotParams | None = None, extra: Mapping[str, Any] | None = None, **overrides
                    ) -> FirmwareConfig:
    """The firmware configuration of a robot file (``load_robot``'s params and extra tables).

    ``[sensors]`` gives counts_per_rev, filter_weight, calib_samples; ``[pins]`` the pin
    map; ``[firmware]`` any :class:`FirmwareConfig` field (angles in degrees with a
    ``_deg`` suffix: ``fall_angle_deg``, ``rearm_angle_deg``).
    """
    robot = robot or RobotParams()
    extra = dict(extra or {})
    sensors = SensorConfig.from_dict(dict(extra.get("sensors", {})))
    values: dict[str, Any] = {
        "wheel_radius": robot.R,
        "counts_per_rev": sensors.counts_per_rev,
        "filter_weight": sensors.filter_weight,
        "calib_samples": int(sensors.calib_samples),
    }
    if "pins" in extra:
        values["pins"] = dict(extra["pins"])
    for key, value in dict(extra.get("firmware", {})).items():
        if key.endswith("_deg") and key[:-4] in ("fall_angle", "rearm_angle"):
            values[key[:-4]] = math.radians(float(value))
        elif key in _FW_KEYS:
            values[key] = value
        else:
            raise ParameterError(f"unknown [firmware] setting {key!r}")
    values.update(overrides)
    return FirmwareConfig(**values)


def _mulshift(factor: float, xmax: int, *, budget: int = 2**30, smax: int = 30) -> tuple[int, int]:
    """Integer ``K, S`` with ``x * factor ~ (x * K) >> S`` and ``xmax * |K| <= budget``."""
    if factor == 0:
        return 0, 0
    best = None
    for s in range(smax + 1):
        k = int(round(factor * 2**s))
        if abs(k) * xmax > budget:
            break
        best = (k, s)
    if best is None or best[0] == 0:
        raise ParameterError(f"scale factor {factor:g} does not fit the 32-bit fixed-point format")
    return best


def derived_constants(cfg: FirmwareConfig, core) -> dict[str, int]:
    """Integer constants of ``twsbr_config.h`` (the twin uses the same dict)."""
    dt = 1.0 / cfg.rate
    rad_per_lsb = 1.0 / GYRO_LSB_PER_RAD_S
    c: dict[str, int] = {}
    c["KG"] = int(round(rad_per_lsb * dt * 2**32))
    c["FILTER_W14"] = int(round((1.0 - cfg.filter_weight) * 2**14))
    c["FALL_U"] = int(round(cfg.fall_angle * 2**24))
    c["REARM_U"] = int(round(cfg.rearm_angle * 2**24))
    c["STILL_LSB"] = max(1, int(round(cfg.still_rate * GYRO_LSB_PER_RAD_S)))
    c["STILL_TICKS"] = max(1, int(round(cfg.still_time * cfg.rate)))
    c["CALIB_N"] = int(cfg.calib_samples)
    c["FAULT_OK_TICKS"] = int(cfg.fault_ok_ticks)
    c["ACC_MIN_SUM"] = 4096  # |ax|+|ay|+|az| below 0.25 g: no valid reading (e.g. a reset, sleeping IMU)
    c["TH_P"] = 8
    c["TH_K"], c["TH_S"] = _mulshift(2.0**-16 / core.theta_lsb, 209716)
    c["OM_K"], c["OM_S"] = _mulshift(rad_per_lsb / core.omega_lsb, 32768)
    ke = cfg.wheel_radius * 2 * math.pi / (2 * cfg.counts_per_rev * dt) / core.speed_lsb
    kw = cfg.wheel_radius * rad_per_lsb / core.speed_lsb
    # one shift for both terms: |denc| <= 512, |om| <= 32768
    s = 30
    while s > 0 and (abs(round(ke * 2**s)) * 512 > 2**30 or abs(round(kw * 2**s)) * 32768 > 2**30):
        s -= 1
    c["SP_KE"], c["SP_KW"], c["SP_S"] = int(round(ke * 2**s)), int(round(kw * 2**s)), s
    for key in ("TH", "OM", "SP"):
        sh = c[f"{key}_S"]
        c[f"{key}_R"] = (1 << (sh - 1)) if sh > 0 else 0
    return c


def _template(*parts: str) -> str:
    return resources.files("twsbr.firmware").joinpath("templates", *parts).read_text(encoding="utf-8")


def atan_table() -> list[int]:
    """``round(atan(i / 128) * 2^24)``, i = 0..128 (the firmware's atan2 table)."""
    return [int(round(math.atan(i / 128) * 2**24)) for i in range(129)]


def _atan_table() -> str:
    vals = atan_table()
    return "\n".join(", ".join(f"{v}L" for v in vals[i:i + 8]) + "," for i in range(0, 129, 8)) + "\n"


def _sin_table() -> str:
    vals = [int(round(32767 * math.sin(math.pi / 2 * j / 256))) for j in range(257)]
    return "\n".join(", ".join(str(v) for v in vals[i:i + 12]) + "," for i in range(0, 257, 12)) + "\n"


def _excitation_defines(cfg: FirmwareConfig) -> tuple[str, str]:
    """``#define``s of the compiled-in excitation, and the multisine table header."""
    from twsbr.datasets.excitation import multisine, parse_excitation

    spec = parse_excitation(cfg.excitation).quantized(cfg.rate)
    f = spec.to_fields(cfg.rate)
    lines = [
        f"#define TWSBR_EXC_KIND {f.kind}",
        f"#define TWSBR_EXC_ORDER {f.order}",
        f"#define TWSBR_EXC_HOLD {f.hold}",
        f"#define TWSBR_EXC_AMP {f.amp}",
        f"#define TWSBR_EXC_SEED {f.seed}",
        f"#define TWSBR_EXC_F_LO {f.f_lo}",
        f"#define TWSBR_EXC_F_HI {f.f_hi}",
        f"#define TWSBR_EXC_PERIOD {f.period}",
    ]
    table = "/* no multisine table in this firmware */\n#define TWSBR_MS_N 0\n"
    if spec.kind == "multisine":
        n = int(f.period)
        if n > 6000:
            raise ParameterError(f"multisine period of {n} ticks does not fit the flash table (at most 6000 ticks)")
        w = multisine(n, rate=cfg.rate, amp=1, fmin=f.f_lo / 100.0, fmax=f.f_hi / 100.0, normalized=True)
        q = np.clip(np.rint(w * 2**14), -16384, 16384).astype(int)
        body = "\n".join(", ".join(str(v) for v in q[i:i + 16]) + "," for i in range(0, n, 16))
        table = (f"/* normalised multisine w / max|w| in Q14, one period, f_lo={f.f_lo} f_hi={f.f_hi} [0.01 Hz] */\n"
                 f"#define TWSBR_MS_N {n}\n#define TWSBR_MS_FLO {f.f_lo}\n#define TWSBR_MS_FHI {f.f_hi}\n"
                 f"static const int16_t twsbr_ms_table[{n}] TWSBR_PROGMEM = {{\n{body}\n}};\n")
    return "\n".join(lines), table


def _config_header(cfg: FirmwareConfig, core, consts: dict[str, int], config_hash: int, exc_defines: str) -> str:
    p = cfg.pins
    name = cfg.name[:12]
    cdef = "\n".join(f"#define TWSBR_{k} {v}L" if abs(v) > 32767 else f"#define TWSBR_{k} {v}"
                     for k, v in consts.items())
    return f"""/* twsbr_config.h -- generated by `twsbr firmware` for this robot; see docs/firmware.md. */
#ifndef TWSBR_CONFIG_H
#define TWSBR_CONFIG_H

#define TWSBR_FW_NAME "{name}"
#define TWSBR_FW_MAJOR {FW_VERSION[0]}
#define TWSBR_FW_MINOR {FW_VERSION[1]}
#define TWSBR_FW_PATCH {FW_VERSION[2]}
#define TWSBR_CONFIG_HASH 0x{config_hash:08X}UL
#define TWSBR_BAUD {cfg.baud}UL
#define TWSBR_MPU_DLPF {int(cfg.dlpf)}
#define TWSBR_I2C_TIMEOUT_US {int(cfg.i2c_timeout_us)}UL
#define TWSBR_ENC_CPR_X100 {int(round(cfg.counts_per_rev * 100))}UL
#define TWSBR_WHEEL_RADIUS_10UM {int(round(cfg.wheel_radius * 1e5))}

/* pins (Arduino UNO numbering) */
#define TWSBR_PIN_PWMA {p['pwm_l']}
#define TWSBR_PIN_AIN1 {p['in1_l']}
#define TWSBR_PIN_AIN2 {p['in2_l']}
#define TWSBR_PIN_PWMB {p['pwm_r']}
#define TWSBR_PIN_BIN1 {p['in1_r']}
#define TWSBR_PIN_BIN2 {p['in2_r']}
#define TWSBR_PIN_STBY {p['stby']}
#define TWSBR_PIN_ENC_L_A {p['enc_l_a']}
#define TWSBR_PIN_ENC_L_B {p['enc_l_b']}
#define TWSBR_PIN_ENC_R_A {p['enc_r_a']}
#define TWSBR_PIN_ENC_R_B {p['enc_r_b']}
#define TWSBR_MOTOR_L_INVERT {p['inv_l']}
#define TWSBR_MOTOR_R_INVERT {p['inv_r']}
#define TWSBR_ENC_L_SIGN {p['enc_l_sign']}
#define TWSBR_ENC_R_SIGN {p['enc_r_sign']}

/* IMU axes: tilt = atan2(acc[1], acc[2]), pitch rate = gyro[{cfg.gyro_axis}] */
#define TWSBR_GYRO_AXIS {cfg.gyro_axis}
#define TWSBR_GYRO_SIGN {cfg.gyro_sign}
#define TWSBR_GYRO_PITCH_CODE {cfg.gyro_sign * (cfg.gyro_axis + 1)}
#define TWSBR_TILT_NUM_AXIS 1
#define TWSBR_TILT_NUM_SIGN 1
#define TWSBR_TILT_DEN_AXIS 2
#define TWSBR_TILT_DEN_SIGN 1

/* fixed-point constants (docs/firmware.md) */
{cdef}

/* compiled-in excitation (docs/protocol.md 3.1) */
{exc_defines}

/* cycle markers for the simavr harness: GPIOR0 is otherwise unused */
#ifdef __AVR__
#include <avr/io.h>
#define TWSBR_MARK(v) (GPIOR0 = (v))
#else
#define TWSBR_MARK(v) ((void)0)
#endif
#endif
"""


def _makefile(name: str, c_sources: list[str]) -> str:
    srcs = " ".join(c_sources)
    return f"""# Plain avr-gcc build of the {name} sketch (no IDE, no arduino-mk): compiles the
# sketch, the portable C, and Debian's Arduino core + Wire library itself.
#   make            -> build/{name}.elf, .hex, prints flash and RAM use
#   make host       -> build/twsbr_host (the portable C on this PC, for tests)
ARDUINO_DIR ?= /usr/share/arduino
CORE ?= $(ARDUINO_DIR)/hardware/arduino/avr
MCU ?= atmega328p
F_CPU ?= 16000000L
CC = avr-gcc
CXX = avr-g++
HOSTCC ?= cc
B ?= build
# Debian's core 1.8.7 with avr-gcc 5.4 needs DECIMAL_DIG (WString.cpp).
DEFS = -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DARDUINO=10807 -DARDUINO_AVR_UNO -DARDUINO_ARCH_AVR \\
       -DDECIMAL_DIG=__DECIMAL_DIG__
INC = -I. -I$(CORE)/cores/arduino -I$(CORE)/variants/standard -I$(CORE)/libraries/Wire/src \\
      -I$(CORE)/libraries/Wire/src/utility
OPT = -Os -g -ffunction-sections -fdata-sections -flto
CFLAGS = $(DEFS) $(INC) $(OPT) -std=gnu11 -Wall
CXXFLAGS = $(DEFS) $(INC) $(OPT) -std=gnu++11 -fno-exceptions -fno-threadsafe-statics -fpermissive -Wall
SKETCH_C = {srcs}
CORE_C = $(wildcard $(CORE)/cores/arduino/*.c) $(CORE)/libraries/Wire/src/utility/twi.c
CORE_CXX = $(wildcard $(CORE)/cores/arduino/*.cpp) $(CORE)/libraries/Wire/src/Wire.cpp
CORE_S = $(wildcard $(CORE)/cores/arduino/*.S)
OBJ = $(B)/{name}.ino.o $(SKETCH_C:%.c=$(B)/%.o)
CORE_OBJ = $(patsubst $(CORE)/%,$(B)/core/%.o,$(CORE_C) $(CORE_CXX) $(CORE_S))

all: $(B)/{name}.hex size

$(B)/{name}.ino.o: {name}.ino $(wildcard *.h)
\t@mkdir -p $(dir $@)
\t$(CXX) $(CXXFLAGS) -x c++ -include Arduino.h -c $< -o $@
$(B)/%.o: %.c $(wildcard *.h)
\t@mkdir -p $(dir $@)
\t$(CC) $(CFLAGS) -c $< -o $@
$(B)/core/%.c.o: $(CORE)/%.c
\t@mkdir -p $(dir $@)
\t$(CC) $(CFLAGS) -c $< -o $@
$(B)/core/%.cpp.o: $(CORE)/%.cpp
\t@mkdir -p $(dir $@)
\t$(CXX) $(CXXFLAGS) -c $< -o $@
$(B)/core/%.S.o: $(CORE)/%.S
\t@mkdir -p $(dir $@)
\t$(CC) $(DEFS) $(INC) -x assembler-with-cpp -flto -c $< -o $@
# the core is an archive, as in the Arduino build: only what the sketch uses is linked
$(B)/core.a: $(CORE_OBJ)
\tavr-gcc-ar rcs $@ $^
$(B)/{name}.elf: $(OBJ) $(B)/core.a
\t$(CC) -mmcu=$(MCU) -Os -flto -fuse-linker-plugin -Wl,--gc-sections -o $@ $(OBJ) $(B)/core.a -lm
$(B)/{name}.hex: $(B)/{name}.elf
\tavr-objcopy -O ihex -R .eeprom $< $@
size: $(B)/{name}.elf
\tavr-size -A $< | awk '/^\\.text|^\\.data|^\\.bss/ {{s[$$1]=$$2}} END {{printf "flash %d bytes (of 32768, limit 24576), static RAM %d bytes (of 2048, limit 1024)\\n", s[".text"]+s[".data"], s[".data"]+s[".bss"]}}'

host: $(B)/twsbr_host
$(B)/twsbr_host: host/twsbr_host.c $(SKETCH_C) $(wildcard *.h)
\t@mkdir -p $(B)
\t$(HOSTCC) -O2 -std=c99 -Wall -Wextra -Wno-unused-parameter -I. -o $@ host/twsbr_host.c $(SKETCH_C)

clean:
\trm -rf $(B)

.PHONY: all size host clean
"""


def _makefile_arduino(name: str) -> str:
    return f"""# The {name} sketch through Debian's arduino-mk (the Arduino build rules), board uno:
#   make -f Makefile.arduino
BOARD_TAG = uno
ARDUINO_LIBS = Wire
ARDUINO_DIR ?= /usr/share/arduino
OBJDIR = build-arduino
# Debian's core 1.8.7 with avr-gcc 5.4 needs DECIMAL_DIG (WString.cpp).
CPPFLAGS += -DDECIMAL_DIG=__DECIMAL_DIG__
include $(ARDUINO_DIR)/Arduino.mk
"""


def config_hash(payload: Mapping[str, Any]) -> int:
    """CRC-32 of the canonical JSON of the configuration (HELLO's ``config_hash``)."""
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), default=str)
    return zlib.crc32(text.encode("utf-8")) & 0xFFFFFFFF


def write_sketch(out_dir, core, cfg: FirmwareConfig, *, source: Mapping[str, Any] | None = None) -> Path:
    """Write the sketch folder ``out_dir/<cfg.name>/``; returns its path.

    Parameters
    ----------
    out_dir : path-like
        Parent folder.
    core : ControlCore
        The controller (C files and Python twin).
    cfg : FirmwareConfig
        Robot-specific settings.
    source : mapping, optional
        Where the controller came from (recorded in ``config.json`` and the hash).
    """
    core_rate = float(getattr(core, "rate", cfg.rate))
    if abs(core_rate - cfg.rate) > 1e-9:
        raise ParameterError(f"the controller was compiled for {core_rate:g} Hz but the firmware runs at {cfg.rate} Hz")
    folder = Path(out_dir) / cfg.name
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "host").mkdir(exist_ok=True)
    consts = derived_constants(cfg, core)
    record = {"config": cfg.to_dict(), "core": core.describe(), "constants": consts, "source": dict(source or {})}
    # The hash identifies what the firmware does (configuration, controller,
    # constants), not where its source file was: the path is left out.
    h = config_hash({**record, "source": {k: v for k, v in record["source"].items() if k != "path"}})
    exc_defines, ms_table = _excitation_defines(cfg)
    files: dict[str, str] = {}
    files[f"{cfg.name}.ino"] = _template("sketch", "sketch.ino")
    for fname in SKETCH_STATIC_FILES:
        files[fname] = _template("sketch", fname)
    files["twsbr_config.h"] = _config_header(cfg, core, consts, h, exc_defines)
    files["twsbr_atan_table.h"] = "/* round(atan(i / 128) * 2^24), i = 0..128 */\n" + _atan_table()
    files["twsbr_sin_table.h"] = "/* sin(pi/2 j/256) in Q15 (32767 = 1), j = 0..256 */\n" + _sin_table()
    files["twsbr_excite_table.h"] = ("#ifndef TWSBR_EXCITE_TABLE_H\n#define TWSBR_EXCITE_TABLE_H\n#include <stdint.h>\n"
                                     '#include "twsbr_pgm.h"\n' + ms_table + "#endif\n")
    files.update(core.c_files())
    c_sources = sorted(n for n in files if n.endswith(".c"))
    files["Makefile"] = _makefile(cfg.name, c_sources)
    files["Makefile.arduino"] = _makefile_arduino(cfg.name)
    files["host/twsbr_host.c"] = _template("host", "twsbr_host.c")
    record["config_hash"] = f"0x{h:08X}"
    record["files"] = sorted(files)
    files["config.json"] = json.dumps(record, indent=1, default=str) + "\n"
    for fname, text in files.items():
        atomic_write_text(folder / fname, text)
    return folder
