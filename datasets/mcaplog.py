"""MCAP files of robot runs: the writer the logger streams into, a tolerant reader, recovery.

Layout of a twsbr MCAP file (profile ``""``, message encoding ``json``,
schema encoding ``jsonschema``, so Foxglove and PlotJuggler open it as is):

- channel ``/telemetry`` (schema ``twsbr.Telemetry``): one message per
  TELEMETRY frame, raw integer fields as on the wire (``theta_e4`` is the
  tilt in 1e-4 rad) plus ``boot`` (reset counter) and, for viewers,
  ``theta`` [rad], ``omega`` [rad/s], ``u`` [counts] and ``x`` [m];
- channel ``/events`` (schema ``twsbr.Event``): device EVENT frames and host
  events (``device_reset``, ``gap``, ``frame_error``, ``unplugged``, ...);
- channel ``/excitation`` (schema ``twsbr.Excitation``): the excitation spec,
  each time it is (re)applied;
- metadata ``twsbr.hello``, ``twsbr.calibration``, ``twsbr.excitation``,
  ``twsbr.session`` and, when the run ends, ``twsbr.summary``.

``log_time`` is the host receive time, ``publish_time`` the device time
mapped to the host clock (ns since the Unix epoch): device time plus a
fixed offset taken at the first TELEMETRY frame of each boot, so it keeps
the device's exact sample spacing (a ceramic-resonator UNO drifts up to
~0.5 % against the host). Chunks hold at most
256 KiB and are flushed to the OS at least every second, so a killed logger
loses at most the last second; :func:`recover_mcap` rewrites the rest into
a complete file.
"""

from __future__ import annotations

import io
import json
import math
import os
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, get_chunk_data_stream
from mcap.writer import CompressionType, Writer

from twsbr.errors import LogFormatError
from twsbr.files import atomic_write_bytes
from twsbr.datasets.protocol import THETA_LSB, Hello, Telemetry

__all__ = [
    "CHUNK_LIMIT",
    "TELEMETRY_TOPIC",
    "EVENTS_TOPIC",
    "EXCITATION_TOPIC",
    "TELEMETRY_SCHEMA",
    "EVENT_SCHEMA",
    "EXCITATION_SCHEMA",
    "Calibration",
    "McapLogWriter",
    "McapContents",
    "read_mcap",
    "recover_mcap",
]

#: Largest chunk written [bytes, uncompressed].
CHUNK_LIMIT = 256 * 1024
TELEMETRY_TOPIC = "/telemetry"
EVENTS_TOPIC = "/events"
EXCITATION_TOPIC = "/excitation"

_INT = {"type": "integer"}
_NUM = {"type": "number"}
TELEMETRY_SCHEMA = {
    "title": "twsbr.Telemetry",
    "description": "One TELEMETRY frame (docs/protocol.md 3.3) plus SI values for viewers.",
    "type": "object",
    "properties": {
        "seq": _INT, "t_us": _INT, "boot": _INT,
        "ax": _INT, "ay": _INT, "az": _INT, "gx": _INT, "gy": _INT, "gz": _INT,
        "enc_l": _INT, "enc_r": _INT, "pwm_l": _INT, "pwm_r": _INT, "r": _INT,
        "theta_e4": _INT, "flags": _INT,
        "theta": {"type": "number", "description": "tilt estimate [rad]"},
        "omega": {"type": "number", "description": "gyro pitch rate [rad/s]"},
        "u": {"type": "number", "description": "mean applied PWM [counts]"},
        "x": {"type": "number", "description": "wheel-centre position [m]"},
    },
    "required": ["seq", "t_us", "boot", "ax", "ay", "az", "gx", "gy", "gz", "enc_l", "enc_r",
                 "pwm_l", "pwm_r", "r", "theta_e4", "flags"],
}
EVENT_SCHEMA = {
    "title": "twsbr.Event",
    "description": "A device EVENT frame or an event noticed by the host.",
    "type": "object",
    "properties": {
        "kind": {"type": "string"},
        "source": {"type": "string", "enum": ["device", "host"]},
        "boot": _INT, "seq": _INT, "t_us": _INT, "code": _INT, "value": _INT,
        "count": _INT,
        "detail": {"type": "string"},
    },
    "required": ["kind", "source"],
}
EXCITATION_SCHEMA = {
    "title": "twsbr.Excitation",
    "description": "The excitation the host asked for (docs/protocol.md 6).",
    "type": "object",
    "properties": {
        "spec": {"type": "string"}, "rate": _NUM, "boot": _INT,
        "kind": _INT, "order": _INT, "hold": _INT, "amp": _INT, "seed": _INT,
        "f_lo": _INT, "f_hi": _INT, "period": _INT,
    },
    "required": ["spec"],
}
_SCHEMAS = {
    TELEMETRY_TOPIC: TELEMETRY_SCHEMA,
    EVENTS_TOPIC: EVENT_SCHEMA,
    EXCITATION_TOPIC: EXCITATION_SCHEMA,
}

_TEL_TEMPLATE = (
    '{"seq":%d,"t_us":%d,"boot":%d,"ax":%d,"ay":%d,"az":%d,"gx":%d,"gy":%d,"gz":%d,'
    '"enc_l":%d,"enc_r":%d,"pwm_l":%d,"pwm_r":%d,"r":%d,"theta_e4":%d,"flags":%d,'
    '"theta":%.4f,"omega":%.6g,"u":%.1f,"x":%.6g}'
)


@dataclass(frozen=True)
class Calibration:
    """How to turn raw TELEMETRY numbers into SI (from HELLO, or host overrides).

    Attributes
    ----------
    accel_lsb_per_g, gyro_lsb_per_dps : float
        IMU scales.
    gyro_pitch : int
        Pitch-rate axis, +-1/+-2/+-3 for +-x/y/z.
    counts_per_rev : float
        Encoder counts per wheel revolution.
    wheel_radius : float
        Wheel radius [m].
    theta_lsb : float
        Tilt resolution [rad].
    loop_hz : float
        Nominal sample rate [Hz].
    """

    accel_lsb_per_g: float = 16384.0
    gyro_lsb_per_dps: float = 131.0
    gyro_pitch: int = 1
    counts_per_rev: float = 780.0
    wheel_radius: float = 0.035
    theta_lsb: float = THETA_LSB
    loop_hz: float = 200.0

    @classmethod
    def from_hello(cls, hello: Hello, *, wheel_radius: float | None = None) -> "Calibration":
        radius = wheel_radius if wheel_radius is not None else (hello.wheel_radius or 0.035)
        return cls(accel_lsb_per_g=hello.accel_lsb_per_g, gyro_lsb_per_dps=hello.gyro_lsb_per_dps,
                   gyro_pitch=hello.gyro_pitch or 1, counts_per_rev=hello.counts_per_rev or 780.0,
                   wheel_radius=radius, loop_hz=float(hello.loop_hz))

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    @classmethod
    def from_dict(cls, data: dict) -> "Calibration":
        known = set(cls.__dataclass_fields__)
        return cls(**{k: type(getattr(cls(), k))(v) for k, v in data.items() if k in known})

    def omega_of(self, gx: int, gy: int, gz: int) -> float:
        axis = abs(self.gyro_pitch)
        raw = (gx, gy, gz)[axis - 1] if 1 <= axis <= 3 else gx
        sign = -1.0 if self.gyro_pitch < 0 else 1.0
        return sign * raw / self.gyro_lsb_per_dps * (math.pi / 180.0)


def _meta(values: dict[str, Any]) -> dict[str, str]:
    """Metadata values must be strings: scalars as text, plus the whole as JSON."""
    out = {}
    for k, v in values.items():
        out[str(k)] = v if isinstance(v, str) else json.dumps(v)
    out["json"] = json.dumps(values, sort_keys=True)
    return out


class McapLogWriter:
    """Stream a run into an MCAP file (see the module docstring for the layout).

    Parameters
    ----------
    path : path-like
        Output file (created/truncated).
    flush_interval : float
        Longest time a message waits in memory before its chunk is written
        and flushed to the OS [s].
    compression : str
        ``"zstd"``, ``"lz4"`` or ``"none"``.
    """

    def __init__(self, path, *, flush_interval: float = 1.0, compression: str = "zstd"):
        self.path = Path(path)
        self.flush_interval = flush_interval
        self.compression = compression
        self._fh: BinaryIO | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._last_flush = 0.0
        self.calibration = Calibration()
        self.counts = {TELEMETRY_TOPIC: 0, EVENTS_TOPIC: 0, EXCITATION_TOPIC: 0}
        self._finished = False

    # -- lifecycle ----------------------------------------------------------
    def open(self) -> "McapLogWriter":
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if self.compression not in comp:
            raise LogFormatError(f"unknown MCAP compression {self.compression!r}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, "wb")
        # A chunk is closed once it exceeds chunk_size, so leave room for one message.
        self._writer = Writer(self._fh, chunk_size=CHUNK_LIMIT - 2048, compression=comp[self.compression])
        self._writer.start(profile="", library="twsbr")
        for topic, schema in _SCHEMAS.items():
            sid = self._writer.register_schema(name=schema["title"], encoding="jsonschema",
                                               data=json.dumps(schema).encode())
            self._channels[topic] = self._writer.register_channel(topic=topic, message_encoding="json",
                                                                  schema_id=sid)
        self._flush()
        return self

    def __enter__(self) -> "McapLogWriter":
        return self.open() if self._writer is None else self

    def __exit__(self, *exc) -> None:
        self.finish()

    def _flush(self) -> None:
        self._writer.flush()
        self._last_flush = time.monotonic()

    def maybe_flush(self) -> None:
        """Write the open chunk if it is older than ``flush_interval``."""
        if self._writer is not None and time.monotonic() - self._last_flush >= self.flush_interval:
            self._flush()

    def finish(self, summary: dict | None = None) -> None:
        """Write the summary section and close the file (safe to call twice)."""
        if self._finished or self._writer is None:
            return
        self._finished = True
        try:
            if summary is not None:
                self._writer.add_metadata("twsbr.summary", _meta(summary))
            self._writer.finish()
            self._fh.flush()
            os.fsync(self._fh.fileno())
        finally:
            self._fh.close()

    # -- content ------------------------------------------------------------
    def add_metadata(self, name: str, values: dict[str, Any]) -> None:
        self._writer.add_metadata(name, _meta(values))
        self._flush()

    def set_calibration(self, calibration: Calibration) -> None:
        self.calibration = calibration
        self.add_metadata("twsbr.calibration", calibration.to_dict())

    def write_telemetry(self, tel: Telemetry, *, boot: int, log_time: int, publish_time: int) -> None:
        """One TELEMETRY frame; times in ns since the Unix epoch."""
        cal = self.calibration
        theta = tel.theta * cal.theta_lsb
        alpha = (tel.enc_l + tel.enc_r) * (math.pi / cal.counts_per_rev)
        data = _TEL_TEMPLATE % (
            tel.seq, tel.t_us, boot, tel.ax, tel.ay, tel.az, tel.gx, tel.gy, tel.gz, tel.enc_l, tel.enc_r,
            tel.pwm_l, tel.pwm_r, tel.r, tel.theta, tel.flags, theta, cal.omega_of(tel.gx, tel.gy, tel.gz),
            (tel.pwm_l + tel.pwm_r) / 2.0, cal.wheel_radius * (alpha + theta))
        self._writer.add_message(self._channels[TELEMETRY_TOPIC], log_time=log_time, publish_time=publish_time,
                                 data=data.encode(), sequence=tel.seq)
        self.counts[TELEMETRY_TOPIC] += 1
        self.maybe_flush()

    def write_event(self, event: dict, *, log_time: int, publish_time: int | None = None) -> None:
        self._writer.add_message(self._channels[EVENTS_TOPIC], log_time=log_time,
                                 publish_time=log_time if publish_time is None else publish_time,
                                 data=json.dumps(event).encode())
        self.counts[EVENTS_TOPIC] += 1
        self.maybe_flush()

    def write_excitation(self, record: dict, *, log_time: int) -> None:
        self._writer.add_message(self._channels[EXCITATION_TOPIC], log_time=log_time, publish_time=log_time,
                                 data=json.dumps(record).encode())
        self.counts[EXCITATION_TOPIC] += 1
        self.maybe_flush()


# ---------------------------------------------------------------------------
# Reading and recovery
# ---------------------------------------------------------------------------


@dataclass
class McapContents:
    """Everything readable in an MCAP file.

    Attributes
    ----------
    schemas, channels : dict
        By id.
    messages : list of mcap.records.Message
        In file order.
    metadata : dict of str -> dict
        Metadata records by name (the last one of each name wins).
    truncated : bool
        Whether the file ended before its footer (a killed writer).
    error : str
        What stopped the reading, if it was truncated or damaged.
    """

    schemas: dict = field(default_factory=dict)
    channels: dict = field(default_factory=dict)
    messages: list = field(default_factory=list)
    metadata: dict = field(default_factory=dict)
    metadata_records: list = field(default_factory=list)
    truncated: bool = False
    error: str = ""

    def topic_messages(self, topic: str) -> list:
        ids = {cid for cid, ch in self.channels.items() if ch.topic == topic}
        return [m for m in self.messages if m.channel_id in ids]

    def meta_json(self, name: str) -> dict:
        """A twsbr metadata record decoded from its ``json`` key (empty if absent)."""
        rec = self.metadata.get(name)
        if not rec:
            return {}
        if "json" in rec:
            try:
                return json.loads(rec["json"])
            except json.JSONDecodeError:
                pass
        return dict(rec)


def _chunk_records(chunk: Chunk) -> list:
    """The records of a chunk (CRC checked), parsed with struct: ~4x faster than mcap's reader for messages."""
    stream, n = get_chunk_data_stream(chunk, validate_crc=True)
    data = stream.read(n)
    out = []
    unpack = struct.unpack_from
    i = 0
    while i < n:
        op = data[i]
        (length,) = unpack("<Q", data, i + 1)
        b = i + 9
        e = b + length
        if e > n:
            raise ValueError("chunk record runs past the end of its chunk")
        if op == 0x05:
            cid, seq, log_time, pub_time = unpack("<HIQQ", data, b)
            out.append(Message(channel_id=cid, sequence=seq, log_time=log_time, publish_time=pub_time,
                               data=data[b + 22:e]))
        elif op == 0x03:
            out.append(Schema.read(ReadDataStream(io.BytesIO(data[b:e]))))
        elif op == 0x04:
            out.append(Channel.read(ReadDataStream(io.BytesIO(data[b:e]))))
        i = e
    return out


def read_mcap(path) -> McapContents:
    """Read every record of an MCAP file in order, tolerating a truncated tail.

    Raises
    ------
    LogFormatError
        If the file is missing or not an MCAP file at all.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise LogFormatError(f"{path}: no such file") from None
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot read ({exc})") from None
    if not raw.startswith(b"\x89MCAP0\r\n"):
        raise LogFormatError(f"{path}: not an MCAP file")
    out = McapContents()
    reader = StreamReader(io.BytesIO(raw), skip_magic=False, emit_chunks=True, validate_crcs=True)
    saw_footer = False

    def records():
        for rec in reader.records:
            if isinstance(rec, Chunk):
                yield from _chunk_records(rec)
            else:
                yield rec

    try:
        for rec in records():
            if isinstance(rec, Message):
                out.messages.append(rec)
            elif isinstance(rec, Schema):
                out.schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                out.channels[rec.id] = rec
            elif isinstance(rec, Metadata):
                out.metadata[rec.name] = dict(rec.metadata)
                out.metadata_records.append(rec)
            elif isinstance(rec, Footer):
                saw_footer = True
    except Exception as exc:  # noqa: BLE001 - any damage at the end of a killed writer's file
        # Stop at the last good record.
        out.error = f"{type(exc).__name__}: {exc}"
    if not saw_footer:
        out.truncated = True
        if not out.error:
            out.error = "file ends before the MCAP footer"
    return out


def recover_mcap(path, output=None) -> dict:
    """Rewrite a truncated MCAP file (killed logger) into a complete one.

    Every message of every complete chunk is kept; the chunk being written
    when the logger died (at most ~1 s of data) is lost.

    Parameters
    ----------
    path : path-like
        The damaged file.
    output : path-like, optional
        Where to write the repaired file (atomically); default: ``path`` itself.

    Returns
    -------
    dict
        ``messages`` (per topic), ``truncated`` (whether anything was wrong),
        ``error``, ``output``.
    """
    contents = read_mcap(path)
    output = Path(output) if output is not None else Path(path)
    buf = io.BytesIO()
    writer = Writer(buf, chunk_size=CHUNK_LIMIT - 2048, compression=CompressionType.ZSTD)
    writer.start(profile="", library="twsbr recover")
    schema_map = {}
    for sid, s in sorted(contents.schemas.items()):
        schema_map[sid] = writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)
    chan_map = {}
    for cid, c in sorted(contents.channels.items()):
        chan_map[cid] = writer.register_channel(topic=c.topic, message_encoding=c.message_encoding,
                                                schema_id=schema_map.get(c.schema_id, 0), metadata=dict(c.metadata))
    counts: dict[str, int] = {}
    for m in contents.messages:
        if m.channel_id not in chan_map:
            continue
        writer.add_message(chan_map[m.channel_id], log_time=m.log_time, publish_time=m.publish_time,
                           data=m.data, sequence=m.sequence)
        topic = contents.channels[m.channel_id].topic
        counts[topic] = counts.get(topic, 0) + 1
    for rec in contents.metadata_records:
        writer.add_metadata(rec.name, dict(rec.metadata))
    if contents.truncated:
        writer.add_metadata("twsbr.recovered", {"from": str(path), "error": contents.error,
                                                "json": json.dumps({"error": contents.error})})
    writer.finish()
    atomic_write_bytes(output, buf.getvalue())
    return {"output": str(output), "messages": counts, "truncated": contents.truncated, "error": contents.error}
