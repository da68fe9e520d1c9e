"""The logger: serial port -> reader thread + deframer -> MCAP file.

:class:`Logger` opens any pyserial URL (``/dev/ttyACM0``, ``COM5``,
``socket://127.0.0.1:PORT``, a pty) exclusively, waits for the device's
HELLO (an UNO resets when the port opens), flushes, configures the
excitation, sends START and streams every frame into a
:class:`~twsbr.datasets.mcaplog.McapLogWriter`. A :class:`SerialReader`
thread reads and deframes; the calling thread keeps the books (sequence
gaps, resets, time mapping), writes the file and prints the live status.

The file is finished (summary written) however the run ends: ``duration``
reached, a stop request, Ctrl-C, or an unplugged port (then
:attr:`LogSummary.reason` is ``"unplugged"`` and the exit code 1).
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from dataclasses import asdict, dataclass, field

import serial

import twsbr
from twsbr.errors import TwsbrError
from twsbr.datasets.excitation import ExcitationSpec
from twsbr.datasets.mcaplog import Calibration, McapLogWriter
from twsbr.datasets.protocol import (
    DEFAULT_BAUD,
    EVENT_CODES,
    Ack,
    Deframer,
    Event,
    Hello,
    HelloRequest,
    SetExcitation,
    Start,
    Stop,
    Telemetry,
    encode_frame,
)

__all__ = ["DeviceError", "LogSummary", "SerialReader", "Logger", "open_port"]

_WRAP = 2**32
_WRAP_WINDOW = 10_000_000  # a u32 microsecond wrap: from the last 10 s to the first 10 s
_FLAG_SAT = 0x10


class DeviceError(TwsbrError, OSError):
    """The serial device cannot be opened, does not answer, or went away."""


def open_port(port: str, *, baud: int = DEFAULT_BAUD, timeout: float = 0.05) -> serial.SerialBase:
    """Open a pyserial port or URL exclusively (8N1, no flow control).

    Raises
    ------
    DeviceError
        If it cannot be opened (missing, busy, permission).
    """
    try:
        return serial.serial_for_url(port, baudrate=baud, timeout=timeout, exclusive=True)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise DeviceError(f"cannot open {port}: {exc}") from None


@dataclass(frozen=True)
class LogSummary:
    """How a logging run went.

    Attributes
    ----------
    path : str
        The MCAP file.
    reason : str
        ``duration``, ``stopped``, ``interrupted`` (Ctrl-C / SIGTERM) or ``unplugged``.
    frames : int
        TELEMETRY frames written.
    lost : int
        TELEMETRY frames missing (sequence gaps).
    frame_errors : int
        Candidate frames rejected by the deframer (CRC, COBS, length, ...).
    error_reasons : dict
        ``frame_errors`` by reason.
    resets : int
        Device resets detected (unexpected HELLO or device time going back).
    duplicates : int
        Repeated TELEMETRY frames (same seq) dropped.
    events : int
        Device EVENT frames.
    device_seconds : float
        Telemetry time covered (device clock) [s].
    elapsed : float
        Host wall time from START to the end [s].
    saturation : float
        Fraction of frames with a saturated PWM.
    bytes_in : int
        Bytes read from the port after START.
    message : str
        One line for the user.
    """

    path: str
    reason: str
    frames: int
    lost: int
    frame_errors: int
    error_reasons: dict = field(default_factory=dict)
    resets: int = 0
    duplicates: int = 0
    events: int = 0
    device_seconds: float = 0.0
    elapsed: float = 0.0
    saturation: float = 0.0
    bytes_in: int = 0
    message: str = ""

    @property
    def exit_code(self) -> int:
        return 1 if self.reason == "unplugged" else 0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["exit_code"] = self.exit_code
        return d

    @classmethod
    def from_dict(cls, data: dict) -> "LogSummary":
        return cls(**{k: v for k, v in data.items() if k != "exit_code"})


class SerialReader(threading.Thread):
    """Reads a port in a dedicated thread and deframes incrementally.

    Each read's frames go to ``out`` as ``(host_time_ns, [frames])``; when the
    port fails (unplugged) ``error`` is set and ``None`` is queued.

    Parameters
    ----------
    port : serial.SerialBase
        An open port (with a read timeout).
    out : queue.Queue
        Where frame batches go.
    """

    def __init__(self, port, out: "queue.Queue", *, deframer: Deframer | None = None):
        super().__init__(name="twsbr-serial-reader", daemon=True)
        self.port = port
        self.out = out
        self.deframer = deframer if deframer is not None else Deframer()
        self.error: BaseException | None = None
        self._stop_event = threading.Event()

    def stop(self) -> None:
        self._stop_event.set()

    def run(self) -> None:
        port = self.port
        feed = self.deframer.feed
        put = self.out.put
        try:
            while not self._stop_event.is_set():
                # Block until 4 KiB or the port's timeout: few, large reads (CPU), bounded latency.
                waiting = port.in_waiting
                data = port.read(waiting if waiting > 4096 else 4096)
                if not data:
                    continue
                frames = feed(data)
                if frames:
                    put((time.time_ns(), frames))
        except (serial.SerialException, OSError, TypeError, AttributeError, ValueError) as exc:
            # TypeError/AttributeError: pyserial after the fd was closed under it; ValueError: its
            # socket:// handler's select() on the closed socket (fd -1).
            if not self._stop_event.is_set():
                self.error = exc
        finally:
            put(None)


class _Status:
    """Live status line on stderr, at most once per ``interval`` seconds."""

    def __init__(self, stream, interval: float):
        self.stream = stream
        self.interval = interval
        self.last = 0.0
        self.last_frames = 0
        self.tty = bool(getattr(stream, "isatty", lambda: False)())

    def __call__(self, logger: "Logger", *, final: bool = False) -> None:
        if self.stream is None:
            return
        now = time.monotonic()
        if not final and now - self.last < self.interval:
            return
        dt = now - self.last if self.last else 0.0
        fps = (logger.frames - self.last_frames) / dt if dt > 0 else 0.0
        self.last, self.last_frames = now, logger.frames
        sat = 100.0 * logger.saturated / logger.frames if logger.frames else 0.0
        line = (f"{now - logger.t_start:7.1f} s  {fps:7.0f} frames/s  frames {logger.frames}  dropped {logger.lost}  "
                f"crc errors {logger.deframer.error_count}  saturation {sat:4.1f} %  resets {logger.resets}")
        end = "\n" if (final or not self.tty) else "\r"
        self.stream.write(line + end)
        self.stream.flush()


class Logger:
    """Log a device into an MCAP file (see the module docstring).

    Parameters
    ----------
    port : str
        pyserial port name or URL.
    baud : int
        Baud rate.
    excitation : ExcitationSpec, optional
        Sent with SET_EXCITATION before START (and after every reset); none: the device's own.
    duration : float, optional
        Stop after this much telemetry (device clock) [s]; default: until stopped.
    boot_wait : float
        How long to wait for the boot HELLO before asking for one [s].
    hello_timeout : float
        Give up without a HELLO after this long [s].
    restart_on_reset : bool
        Send SET_EXCITATION + START again after a device reset.
    wheel_radius : float, optional
        Wheel radius [m] when the device's HELLO does not give one.
    status : file-like or None
        Where the live status goes (default stderr; None for none).
    status_interval : float
        Seconds between status lines.
    flush_interval : float
        Longest time data waits in memory before it is written to the file [s].
    stall_timeout : float
        Stop with reason ``stalled`` after this long without any frame [s] (None: never).
    """

    def __init__(self, port: str, *, baud: int = DEFAULT_BAUD, excitation: ExcitationSpec | None = None,
                 duration: float | None = None, boot_wait: float = 2.0, hello_timeout: float = 10.0,
                 restart_on_reset: bool = True, wheel_radius: float | None = None, status=sys.stderr,
                 status_interval: float = 1.0, flush_interval: float = 1.0, stall_timeout: float | None = None):
        self.port_name = port
        self.baud = baud
        self.excitation = excitation
        self.duration = duration
        self.boot_wait = boot_wait
        self.hello_timeout = hello_timeout
        self.restart_on_reset = restart_on_reset
        self.wheel_radius = wheel_radius
        self.status_stream = status
        self.status_interval = status_interval
        self.flush_interval = flush_interval
        self.stall_timeout = stall_timeout

    # -- helpers --------------------------------------------------------------
    def _send(self, frame) -> None:
        # A leading 0x00 (an empty frame, ignored by the device) ends whatever
        # partial frame a previous session left in the device's receive
        # buffer, so every command is heard even on a device that was not reset.
        self.port.write(b"\x00" + encode_frame(frame))
        self.port.flush()

    def _wait_hello(self) -> Hello:
        """Read until a HELLO arrives (own deframer, no thread yet)."""
        deframer = Deframer()
        t0 = time.monotonic()
        next_request = t0 + self.boot_wait
        while True:
            try:
                data = self.port.read(4096)
            except (serial.SerialException, OSError) as exc:
                raise DeviceError(f"{self.port_name}: read failed while waiting for HELLO ({exc})") from None
            for frame in deframer.feed(data) if data else ():
                if isinstance(frame, Hello):
                    return frame
            now = time.monotonic()
            if now - t0 > self.hello_timeout:
                raise DeviceError(
                    f"no HELLO from {self.port_name} within {self.hello_timeout:g} s "
                    f"({deframer.bytes_in} bytes, {deframer.frames} frames, {deframer.error_count} bad frames): "
                    f"is a twsbr firmware running at {self.baud} baud?")
            if now >= next_request:
                self._send(HelloRequest())
                next_request = now + 0.5

    def _configure(self, hello: Hello, *, boot: int, log_time: int) -> None:
        if self.excitation is not None:
            rate = float(hello.loop_hz)
            fields = self.excitation.to_fields(rate)
            self._send(SetExcitation(fields))
            record = {"spec": self.excitation.to_string(), "rate": rate, "boot": boot, **fields.to_dict()}
            self.writer.write_excitation(record, log_time=log_time)
        self._send(Start())

    # -- main -------------------------------------------------------------------
    def run(self, path, *, stop: threading.Event | None = None, stop_reason: str = "stopped") -> LogSummary:
        """Log until ``duration``, ``stop``, Ctrl-C or unplug; the file is always finished.

        ``stop`` is checked between batches of frames; ``stop_reason`` is the
        :attr:`LogSummary.reason` recorded when it ends the run.

        Raises
        ------
        DeviceError
            If the port cannot be opened or no HELLO arrives (no file is left then).
        """
        self.port = open_port(self.port_name, baud=self.baud)
        try:
            hello = self._wait_hello()
        except BaseException:
            self.port.close()
            raise
        try:
            self.port.reset_input_buffer()
        except (serial.SerialException, OSError):
            pass
        self.writer = McapLogWriter(path, flush_interval=self.flush_interval).open()
        cal = Calibration.from_hello(hello, wheel_radius=self.wheel_radius)
        now_ns = time.time_ns()
        self.writer.add_metadata("twsbr.hello", hello.to_dict())
        self.writer.set_calibration(cal)
        self.writer.add_metadata("twsbr.excitation", {
            "spec": (self.excitation.to_string() if self.excitation is not None else "device default"),
            "rate": float(hello.loop_hz),
            **(self.excitation.to_fields(hello.loop_hz) if self.excitation is not None else hello.excitation).to_dict(),
        })
        self.writer.add_metadata("twsbr.session", {
            "port": self.port_name, "baud": self.baud, "host_start_ns": now_ns,
            "twsbr_version": twsbr.__version__, "duration_requested": self.duration,
        })
        self.hello = hello
        self.q: queue.Queue = queue.Queue()
        self.deframer = Deframer()
        self.reader = SerialReader(self.port, self.q, deframer=self.deframer)
        self.frames = self.lost = self.resets = self.saturated = self.duplicates = self.events = 0
        self.t_start = time.monotonic()
        status = _Status(self.status_stream, self.status_interval)
        reason = "stopped"
        message = ""
        boot = 0
        boot_frames = 0
        last_seq = None
        last_tus = None
        wraps = 0
        first_dev = None
        dev_now = 0
        streamed_us = 0  # telemetry time of the boots before the current one
        offset = None
        errors_seen = 0
        last_frame_time = time.monotonic()
        self._configure(hello, boot=boot, log_time=now_ns)
        self.reader.start()
        try:
            done = False
            while not done:
                try:
                    item = self.q.get(timeout=0.1)
                except queue.Empty:
                    item = ()
                if item is None:
                    if self.reader.error is not None:
                        reason = "unplugged"
                        message = (f"{self.port_name} disconnected ({self.reader.error}); "
                                   f"file finished with {self.frames} frames")
                    break
                if item:
                    host_ns, frames = item
                    last_frame_time = time.monotonic()
                    for fr in frames:
                        if isinstance(fr, Telemetry):
                            t_us = fr.t_us
                            if last_tus is not None and t_us < last_tus and not (
                                    last_tus > _WRAP - _WRAP_WINDOW and t_us < _WRAP_WINDOW):
                                # Device time went back without a HELLO: a reset whose HELLO was lost.
                                boot, offset, last_seq, wraps, streamed_us, first_dev = self._reset(
                                    boot, host_ns, "device time went backwards", streamed_us, dev_now, first_dev)
                                boot_frames = 0
                                last_tus = None
                            if last_tus is not None and t_us < last_tus:
                                wraps += 1
                            last_tus = t_us
                            dev_us = wraps * _WRAP + t_us
                            if last_seq is not None:
                                d = (fr.seq - last_seq) & 0xFFFF
                                if d == 0:
                                    self.duplicates += 1
                                    continue
                                if d > 1:
                                    self.lost += d - 1
                                    self.writer.write_event({"kind": "gap", "source": "host", "boot": boot,
                                                             "seq": fr.seq, "count": d - 1}, log_time=host_ns)
                            last_seq = fr.seq
                            if offset is None:
                                # Anchor the device clock to the host clock at the first frame of each boot.
                                offset = host_ns - dev_us * 1000
                            if first_dev is None:
                                first_dev = dev_us
                            if self.duration is not None and \
                                    (streamed_us + dev_us - first_dev) * 1e-6 >= self.duration - 0.5e-6:
                                reason = "duration"
                                done = True
                                break
                            dev_now = dev_us
                            self.writer.write_telemetry(fr, boot=boot, log_time=host_ns,
                                                        publish_time=dev_us * 1000 + offset)
                            self.frames += 1
                            boot_frames += 1
                            if fr.flags & _FLAG_SAT:
                                self.saturated += 1
                        elif isinstance(fr, Event):
                            self.events += 1
                            self.writer.write_event({
                                "kind": EVENT_CODES.get(fr.code, f"code_{fr.code}"), "source": "device",
                                "boot": boot, "seq": fr.seq, "t_us": fr.t_us, "code": fr.code, "value": fr.value,
                            }, log_time=host_ns)
                        elif isinstance(fr, Hello):
                            if boot_frames == 0:
                                # No telemetry since START: START was lost or this HELLO crossed it. Retry.
                                self._configure(fr, boot=boot, log_time=host_ns)
                                continue
                            boot_frames = 0
                            boot, offset, last_seq, wraps, streamed_us, first_dev = self._reset(
                                boot, host_ns, "unexpected HELLO", streamed_us, dev_now, first_dev, hello=fr)
                            last_tus = None
                        elif isinstance(fr, Ack):
                            if fr.status != 0:
                                self.writer.write_event({"kind": "command_rejected", "source": "host", "boot": boot,
                                                         "code": fr.cmd, "value": fr.status,
                                                         "detail": f"device rejected command 0x{fr.cmd:02x} "
                                                                   f"(status {fr.status})"}, log_time=host_ns)
                if self.deframer.error_count != errors_seen:
                    delta = self.deframer.error_count - errors_seen
                    errors_seen = self.deframer.error_count
                    self.writer.write_event({"kind": "frame_error", "source": "host", "boot": boot, "count": delta,
                                             "detail": ",".join(f"{k}={v}" for k, v in
                                                                sorted(self.deframer.errors.items()))},
                                            log_time=time.time_ns())
                self.writer.maybe_flush()
                status(self)
                if stop is not None and stop.is_set():
                    reason = stop_reason
                    break
                if self.stall_timeout is not None and time.monotonic() - last_frame_time > self.stall_timeout:
                    reason = "stalled"
                    message = f"no frame from {self.port_name} for {self.stall_timeout:g} s"
                    break
        except KeyboardInterrupt:
            reason = "interrupted"
        finally:
            elapsed = time.monotonic() - self.t_start
            self.reader.stop()
            if reason != "unplugged":
                try:
                    self._send(Stop())
                except (serial.SerialException, OSError, TypeError, AttributeError):
                    pass
            try:
                self.port.close()
            except (serial.SerialException, OSError, TypeError, AttributeError):
                pass
            self.reader.join(timeout=2.0)
            device_s = (streamed_us + (dev_now - first_dev if first_dev is not None else 0)) * 1e-6
            if self.frames:
                device_s += 1.0 / max(self.hello.loop_hz, 1)  # the last frame's own period
            if not message:
                message = f"{self.frames} frames, {device_s:.1f} s of telemetry ({reason})"
            summary = LogSummary(
                path=str(path), reason=reason, frames=self.frames, lost=self.lost,
                frame_errors=self.deframer.error_count, error_reasons=dict(self.deframer.errors),
                resets=self.resets, duplicates=self.duplicates, events=self.events, device_seconds=device_s,
                elapsed=elapsed, saturation=self.saturated / self.frames if self.frames else 0.0,
                bytes_in=self.deframer.bytes_in, message=message)
            if reason == "unplugged":
                self.writer.write_event({"kind": "unplugged", "source": "host", "boot": boot, "detail": message},
                                        log_time=time.time_ns())
            status(self, final=True)
            self.writer.finish(summary.to_dict())
        return summary

    def _reset(self, boot, host_ns, why, streamed_us, dev_now, first_dev, *, hello: Hello | None = None):
        """Book a device reset; returns the new (boot, offset, last_seq, wraps, streamed_us, first_dev)."""
        self.resets += 1
        detail = why if hello is None else f"{why} (reset cause 0x{hello.reset_cause:02x})"
        self.writer.write_event({"kind": "device_reset", "source": "host", "boot": boot + 1, "detail": detail},
                                log_time=host_ns)
        if hello is not None and self.restart_on_reset:
            self._configure(hello, boot=boot + 1, log_time=host_ns)
        elif hello is None and self.restart_on_reset:
            self._configure(self.hello, boot=boot + 1, log_time=host_ns)
        if first_dev is not None:
            streamed_us += dev_now - first_dev + 1_000_000 / max(self.hello.loop_hz, 1)  # + the last frame's period
        return boot + 1, None, None, 0, streamed_us, None
