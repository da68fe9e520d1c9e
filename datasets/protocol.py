"""The serial protocol between the robot and the host (see ``docs/protocol.md``).

Wire format of every frame, in both directions::

    COBS( payload || crc16_le(payload) ) 0x00

where ``payload = type:u8 version:u8 body`` (little-endian fields) and the CRC
is CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final
xor) over the payload. This module is the host's reference implementation:
frame classes (frozen dataclasses), :func:`encode_frame` /
:func:`decode_frame`, COBS, the CRC, and the incremental :class:`Deframer`.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import asdict, dataclass, field, fields
from typing import ClassVar

from twsbr.errors import ParameterError

__all__ = [
    "PROTOCOL_VERSION",
    "DEFAULT_BAUD",
    "THETA_LSB",
    "crc16",
    "cobs_encode",
    "cobs_decode",
    "FrameError",
    "Frame",
    "Hello",
    "Telemetry",
    "Event",
    "Ack",
    "Start",
    "Stop",
    "SetExcitation",
    "HelloRequest",
    "ExcitationFields",
    "FRAME_TYPES",
    "EVENT_CODES",
    "FLAG_BITS",
    "encode_frame",
    "decode_frame",
    "Deframer",
]

#: Protocol version carried in HELLO; the per-frame version byte is per type.
PROTOCOL_VERSION = 1
#: Default baud rate (exact on a 16 MHz ATmega328P with U2X: UBRR = 3).
DEFAULT_BAUD = 500_000
#: Resolution of the tilt estimate in TELEMETRY [rad per LSB].
THETA_LSB = 1e-4

#: EVENT codes.
EVENT_CODES = {
    1: "fall",
    2: "motor_cutoff",
    3: "i2c_error",
    4: "watchdog_reset",
    5: "saturation",
    6: "upright",
    7: "overrun",
}

#: TELEMETRY status flag bits.
FLAG_BITS = {
    "streaming": 0x01,
    "exciting": 0x02,
    "fallen": 0x04,
    "motor_cut": 0x08,
    "saturated": 0x10,
    "i2c_error": 0x20,
    "overrun": 0x40,
}

#: ACK status codes.
ACK_STATUS = {0: "ok", 1: "bad_length", 2: "bad_argument", 3: "unknown_type", 4: "bad_version"}


class FrameError(ValueError):
    """A frame could not be decoded (bad COBS, CRC, type, version or length)."""

    def __init__(self, message: str, *, reason: str):
        super().__init__(message)
        self.reason = reason


def crc16(data: bytes, init: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE of ``data`` (poly 0x1021, init 0xFFFF); ``crc16(b"123456789") == 0x29B1``.

    This is avr-libc's ``_crc_xmodem_update`` applied byte by byte from 0xFFFF.
    """
    return binascii.crc_hqx(data, init)


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data`` (the result has no 0x00 byte; the delimiter is not added)."""
    out = bytearray(b"\x00")
    code_idx = 0
    code = 1
    for b in data:
        if b == 0:
            out[code_idx] = code
            code_idx = len(out)
            out.append(0)
            code = 1
        else:
            out.append(b)
            code += 1
            if code == 0xFF:
                out[code_idx] = code
                code_idx = len(out)
                out.append(0)
                code = 1
    out[code_idx] = code
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Decode one COBS block sequence (without its 0x00 delimiter).

    Raises
    ------
    FrameError
        On a zero byte inside, or a code that runs past the end.
    """
    out = bytearray()
    i = 0
    n = len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise FrameError("zero byte inside a COBS frame", reason="cobs")
        j = i + code
        if j > n:
            raise FrameError("COBS code runs past the end of the frame", reason="cobs")
        out += data[i + 1 : j]
        if code != 0xFF and j < n:
            out.append(0)
        i = j
    return bytes(out)


# ---------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ExcitationFields:
    """The 14-byte excitation block shared by HELLO and SET_EXCITATION.

    Attributes
    ----------
    kind : int
        0 none, 1 PRBS, 2 multisine, 3 chirp.
    order : int
        PRBS LFSR order n (2..16); 0 for other kinds.
    hold : int
        PRBS: control ticks per bit (>= 1).
    amp : int
        Amplitude [PWM counts], 0..255.
    seed : int
        PRBS LFSR seed (u16).
    f_lo, f_hi : int
        Band [0.01 Hz]: multisine tone band, chirp start/end frequency.
    period : int
        Multisine period N / chirp sweep length [control ticks].
    """

    kind: int = 0
    order: int = 0
    hold: int = 0
    amp: int = 0
    seed: int = 0
    f_lo: int = 0
    f_hi: int = 0
    period: int = 0

    FORMAT: ClassVar[str] = "<BBBxHHHHH"
    SIZE: ClassVar[int] = 14

    def pack(self) -> bytes:
        try:
            return struct.pack(self.FORMAT, self.kind, self.order, self.hold, self.amp, self.seed,
                               self.f_lo, self.f_hi, self.period)
        except struct.error as exc:
            raise ParameterError(f"excitation field out of range: {exc}") from None

    @classmethod
    def unpack(cls, data: bytes) -> "ExcitationFields":
        return cls(*struct.unpack(cls.FORMAT, data))

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "ExcitationFields":
        return cls(**data)


class Frame:
    """Base class of protocol frames: ``TYPE``, ``VERSION``, ``pack_body``/``unpack_body``."""

    TYPE: ClassVar[int]
    VERSION: ClassVar[int] = 1
    NAME: ClassVar[str]
    FORMAT: ClassVar[str] = "<"

    def pack_body(self) -> bytes:
        return struct.pack(self.FORMAT, *(getattr(self, f.name) for f in fields(self)))

    @classmethod
    def unpack_body(cls, body: bytes) -> "Frame":
        return cls(*struct.unpack(cls.FORMAT, body))

    @classmethod
    def body_size(cls) -> int:
        return struct.calcsize(cls.FORMAT)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Hello(Frame):
    """HELLO (device -> host, type 0x01): who the device is and how to read its numbers.

    Attributes
    ----------
    name : str
        Firmware name (up to 12 ASCII bytes).
    fw_major, fw_minor, fw_patch : int
        Firmware version.
    proto : int
        Protocol version (:data:`PROTOCOL_VERSION`).
    config_hash : int
        u32 hash of the firmware configuration (controller/LUT), 0 if unknown.
    loop_hz : int
        Control loop rate = TELEMETRY rate [Hz].
    accel_fs_g : int
        Accelerometer full scale [g] (2, 4, 8, 16): 32768/fs LSB per g.
    gyro_fs_dps : int
        Gyro full scale [deg/s] (250, 500, 1000, 2000): 32768/fs LSB per deg/s.
    gyro_pitch : int
        Pitch-rate axis of the gyro: +-1 = +-x, +-2 = +-y, +-3 = +-z.
    enc_cpr_x100 : int
        Encoder counts per wheel revolution x 100.
    wheel_radius_10um : int
        Wheel radius [10 um]; 0 if unknown.
    reset_cause : int
        ATmega MCUSR at boot (bit0 power-on, bit1 external, bit2 brown-out, bit3 watchdog).
    excitation : ExcitationFields
        The excitation currently configured.
    """

    name: str = "twsbr"
    fw_major: int = 0
    fw_minor: int = 0
    fw_patch: int = 0
    proto: int = PROTOCOL_VERSION
    config_hash: int = 0
    loop_hz: int = 200
    accel_fs_g: int = 2
    gyro_fs_dps: int = 250
    gyro_pitch: int = 1
    enc_cpr_x100: int = 78000
    wheel_radius_10um: int = 3500
    reset_cause: int = 1
    excitation: ExcitationFields = field(default_factory=ExcitationFields)

    TYPE: ClassVar[int] = 0x01
    NAME: ClassVar[str] = "hello"
    FORMAT: ClassVar[str] = "<12sBBBBIHBHbIHB"

    def pack_body(self) -> bytes:
        name = self.name.encode("ascii", "replace")[:12]
        return struct.pack(self.FORMAT, name, self.fw_major, self.fw_minor, self.fw_patch, self.proto,
                           self.config_hash, self.loop_hz, self.accel_fs_g, self.gyro_fs_dps,
                           self.gyro_pitch, self.enc_cpr_x100, self.wheel_radius_10um,
                           self.reset_cause) + self.excitation.pack()

    @classmethod
    def unpack_body(cls, body: bytes) -> "Hello":
        n = struct.calcsize(cls.FORMAT)
        vals = list(struct.unpack(cls.FORMAT, body[:n]))
        vals[0] = vals[0].split(b"\x00", 1)[0].decode("ascii", "replace")
        return cls(*vals, excitation=ExcitationFields.unpack(body[n:]))

    @classmethod
    def body_size(cls) -> int:
        return struct.calcsize(cls.FORMAT) + ExcitationFields.SIZE

    def to_dict(self) -> dict:
        d = asdict(self)
        d["excitation"] = self.excitation.to_dict()
        return d

    @classmethod
    def from_dict(cls, data: dict) -> "Hello":
        data = dict(data)
        data["excitation"] = ExcitationFields.from_dict(data.get("excitation", {}))
        return cls(**data)

    # Calibration derived from the HELLO ------------------------------------
    @property
    def accel_lsb_per_g(self) -> float:
        return 32768.0 / self.accel_fs_g

    @property
    def gyro_lsb_per_dps(self) -> float:
        # The MPU-6050 datasheet rounds: 131, 65.5, 32.8, 16.4 LSB per deg/s.
        return {250: 131.0, 500: 65.5, 1000: 32.8, 2000: 16.4}.get(self.gyro_fs_dps,
                                                                   32768.0 / self.gyro_fs_dps)

    @property
    def counts_per_rev(self) -> float:
        return self.enc_cpr_x100 / 100.0

    @property
    def wheel_radius(self) -> float:
        return self.wheel_radius_10um * 1e-5


@dataclass(frozen=True)
class Telemetry(Frame):
    """TELEMETRY (device -> host, type 0x02): one per control tick while streaming.

    Attributes
    ----------
    seq : int
        Control tick counter since boot, mod 2^16.
    t_us : int
        Device time since boot [us], mod 2^32.
    ax, ay, az, gx, gy, gz : int
        Raw MPU-6050 accelerometer and gyro (int16 LSB).
    enc_l, enc_r : int
        Encoder counts (int32), positive = wheel turning toward +x relative to the chassis.
    pwm_l, pwm_r : int
        PWM applied (after saturation) [-255, 255].
    r : int
        Excitation component of the command [PWM counts].
    theta : int
        Firmware tilt estimate [1e-4 rad].
    flags : int
        Status bits, see :data:`FLAG_BITS`.
    """

    seq: int = 0
    t_us: int = 0
    ax: int = 0
    ay: int = 0
    az: int = 0
    gx: int = 0
    gy: int = 0
    gz: int = 0
    enc_l: int = 0
    enc_r: int = 0
    pwm_l: int = 0
    pwm_r: int = 0
    r: int = 0
    theta: int = 0
    flags: int = 0

    TYPE: ClassVar[int] = 0x02
    NAME: ClassVar[str] = "telemetry"
    FORMAT: ClassVar[str] = "<HIhhhhhhiihhhhB"


@dataclass(frozen=True)
class Event(Frame):
    """EVENT (device -> host, type 0x03): something happened at tick ``seq``.

    Attributes
    ----------
    seq, t_us : int
        Tick counter and device time as in TELEMETRY.
    code : int
        See :data:`EVENT_CODES`.
    value : int
        Code-specific detail (int16): fall/upright: theta [1e-4 rad]; saturation:
        PWM; i2c_error: TWI status; others 0.
    """

    seq: int = 0
    t_us: int = 0
    code: int = 0
    value: int = 0

    TYPE: ClassVar[int] = 0x03
    NAME: ClassVar[str] = "event"
    FORMAT: ClassVar[str] = "<HIBh"


@dataclass(frozen=True)
class Ack(Frame):
    """ACK (device -> host, type 0x04): answer to a host command."""

    cmd: int = 0
    status: int = 0

    TYPE: ClassVar[int] = 0x04
    NAME: ClassVar[str] = "ack"
    FORMAT: ClassVar[str] = "<BB"


@dataclass(frozen=True)
class Start(Frame):
    """START (host -> device, type 0x10): reset the excitation generator, start streaming."""

    TYPE: ClassVar[int] = 0x10
    NAME: ClassVar[str] = "start"
    FORMAT: ClassVar[str] = "<"


@dataclass(frozen=True)
class Stop(Frame):
    """STOP (host -> device, type 0x11): stop the excitation and the streaming."""

    TYPE: ClassVar[int] = 0x11
    NAME: ClassVar[str] = "stop"
    FORMAT: ClassVar[str] = "<"


@dataclass(frozen=True)
class SetExcitation(Frame):
    """SET_EXCITATION (host -> device, type 0x12): configure the excitation."""

    excitation: ExcitationFields = field(default_factory=ExcitationFields)

    TYPE: ClassVar[int] = 0x12
    NAME: ClassVar[str] = "set_excitation"

    def pack_body(self) -> bytes:
        return self.excitation.pack()

    @classmethod
    def unpack_body(cls, body: bytes) -> "SetExcitation":
        return cls(ExcitationFields.unpack(body))

    @classmethod
    def body_size(cls) -> int:
        return ExcitationFields.SIZE

    def to_dict(self) -> dict:
        return {"excitation": self.excitation.to_dict()}


@dataclass(frozen=True)
class HelloRequest(Frame):
    """HELLO_REQUEST (host -> device, type 0x13): answer with a HELLO."""

    TYPE: ClassVar[int] = 0x13
    NAME: ClassVar[str] = "hello_request"
    FORMAT: ClassVar[str] = "<"


#: Frame classes by type byte.
FRAME_TYPES: dict[int, type[Frame]] = {
    cls.TYPE: cls for cls in (Hello, Telemetry, Event, Ack, Start, Stop, SetExcitation, HelloRequest)
}
_SIZES = {t: cls.body_size() for t, cls in FRAME_TYPES.items()}


def encode_frame(frame: Frame) -> bytes:
    """The bytes on the wire for ``frame``: COBS(payload + CRC) followed by 0x00."""
    payload = bytes((frame.TYPE, frame.VERSION)) + frame.pack_body()
    crc = crc16(payload)
    return cobs_encode(payload + struct.pack("<H", crc)) + b"\x00"


def decode_frame(raw: bytes) -> Frame:
    """Decode one frame from its COBS bytes (without the 0x00 delimiter).

    Raises
    ------
    FrameError
        With ``reason`` one of ``cobs``, ``short``, ``crc``, ``type``, ``version``, ``length``.
    """
    data = cobs_decode(raw)
    if len(data) < 4:
        raise FrameError(f"frame too short ({len(data)} bytes)", reason="short")
    payload = data[:-2]
    (crc,) = struct.unpack_from("<H", data, len(data) - 2)
    if crc16(payload) != crc:
        raise FrameError("CRC mismatch", reason="crc")
    ftype, version = payload[0], payload[1]
    cls = FRAME_TYPES.get(ftype)
    if cls is None:
        raise FrameError(f"unknown frame type 0x{ftype:02x}", reason="type")
    if version != cls.VERSION:
        raise FrameError(f"{cls.NAME} version {version} not supported (expected {cls.VERSION})",
                         reason="version")
    body = payload[2:]
    if len(body) != _SIZES[ftype]:
        raise FrameError(f"{cls.NAME} body is {len(body)} bytes, expected {_SIZES[ftype]}",
                         reason="length")
    return cls.unpack_body(body)


_TELEMETRY_STRUCT = struct.Struct("<" + Telemetry.FORMAT[1:])


class Deframer:
    """Incremental deframer: feed it bytes as they arrive, get decoded frames back.

    Bytes up to each 0x00 delimiter form one candidate frame; a candidate that
    fails to decode is dropped and counted in :attr:`errors` (by reason).
    Empty candidates (repeated delimiters) are ignored. Bytes before the first
    delimiter seen are a partial frame of unknown start and are discarded
    (counted in :attr:`discarded_bytes`) unless ``synced=True``.

    Parameters
    ----------
    max_frame : int
        Candidates longer than this are garbage (line noise without a zero) and dropped.
    synced : bool
        Whether the stream is known to start on a frame boundary.
    """

    def __init__(self, *, max_frame: int = 256, synced: bool = False):
        self.max_frame = max_frame
        self.synced = synced
        self._buf = b""
        self.frames = 0
        self.errors: dict[str, int] = {}
        self.discarded_bytes = 0
        self.bytes_in = 0

    @property
    def error_count(self) -> int:
        """Candidate frames dropped, all reasons."""
        return sum(self.errors.values())

    def _error(self, reason: str) -> None:
        self.errors[reason] = self.errors.get(reason, 0) + 1

    def feed(self, data: bytes) -> list[Frame]:
        """Add ``data``; return the frames completed by it, in order."""
        self.bytes_in += len(data)
        buf = self._buf + data if self._buf else data
        parts = buf.split(b"\x00")
        self._buf = parts.pop()
        if len(self._buf) > self.max_frame:
            self.discarded_bytes += len(self._buf)
            self._error("overlong")
            self._buf = b""
            self.synced = False
        out: list[Frame] = []
        if not parts:
            return out
        if not self.synced:
            self.discarded_bytes += len(parts[0])
            parts = parts[1:]
            self.synced = True
        for raw in parts:
            if not raw:
                continue
            if len(raw) > self.max_frame:
                self._error("overlong")
                continue
            try:
                out.append(decode_frame(raw))
            except FrameError as exc:
                self._error(exc.reason)
        self.frames += len(out)
        return out
