"""Python side of the simavr harness (``templates/harness/twsbr_sim.c``).

:class:`Harness` runs the harness program on a firmware ELF and talks to it
over pipes, one text line per message (the protocol is in the C file's
header). The plant stays in Python (:mod:`twsbr.plant`): each tick the driver
sends the raw MPU-6050 measurement and the encoder counts, the chip runs,
and the harness returns the PWM/direction it applied, the UART bytes and
exact cycle counts.
"""

from __future__ import annotations

import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from twsbr.errors import ToolchainError
from twsbr.firmware.build import build_harness

__all__ = ["Harness", "RunReply", "F_CPU", "FAULT_NONE", "FAULT_NACK", "FAULT_RESET"]

F_CPU = 16_000_000
FAULT_NONE, FAULT_NACK, FAULT_RESET = 0, 1, 2


@dataclass
class RunReply:
    """What the chip did during one ``run``.

    Attributes
    ----------
    cycle : int
        Cycle counter when the run stopped.
    reason : str
        ``tick`` (end of a control tick), ``mark`` (done marker), ``timeout``, ``crash`` or ``done``.
    pwm_l, pwm_r : int
        Signed command the TB6612FNG applies to each motor (+ drives toward +x).
    stby : int
        Standby pin level (1 = driver enabled).
    tick_start, tick_cycles, ctrl_cycles : int
        Cycle at the start of the last tick; cycles of the whole tick and of the control step.
    resets : int
        Resets of the chip seen so far (watchdog).
    uart : bytes
        Bytes the firmware sent on UART0 during the run.
    durations : dict
        Marker id -> list of cycle counts measured during the run.
    mailbox : bytes
        Bytes written to GPIOR2 during the run.
    """

    cycle: int
    reason: str
    pwm_l: int
    pwm_r: int
    stby: int
    tick_start: int
    tick_cycles: int
    ctrl_cycles: int
    resets: int
    uart: bytes
    durations: dict = field(default_factory=dict)
    mailbox: bytes = b""


class Harness:
    """A running simulated ATmega328P with the emulated MPU-6050, encoders and UART.

    Parameters
    ----------
    elf : path-like
        Firmware image.
    pins : str, optional
        Pin map for the harness (``FirmwareConfig.harness_pins``).
    exe : path-like, optional
        Harness executable (default: :func:`~twsbr.firmware.build.build_harness`).
    """

    def __init__(self, elf, *, pins: str | None = None, exe=None):
        self.exe = Path(exe) if exe else build_harness()
        cmd = [str(self.exe)]
        if pins:
            cmd += ["--pins", pins]
        cmd.append(str(elf))
        self._errfile = tempfile.TemporaryFile(mode="w+t")
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._errfile,
                                     text=True, bufsize=1)

    # -- commands -----------------------------------------------------------
    def _send(self, line: str) -> None:
        try:
            self.proc.stdin.write(line + "\n")
        except BrokenPipeError:
            raise ToolchainError(f"harness died: {self._stderr()}") from None

    def _stderr(self) -> str:
        """The harness's error output, once it has ended (never blocks on a live process)."""
        try:
            self._errfile.seek(0)
            return (self._errfile.read() or "").strip()[-500:]
        except Exception:  # pragma: no cover - best effort diagnostics
            return ""

    def set_imu(self, acc, gyro, temp: int = 0) -> None:
        """Set the MPU-6050's next measurement (raw int16 counts)."""
        ax, ay, az = (int(v) for v in acc)
        gx, gy, gz = (int(v) for v in gyro)
        self._send(f"S {ax} {ay} {az} {int(temp)} {gx} {gy} {gz}")

    def move_encoders(self, left: int, right: int, span: int) -> None:
        """Drive the encoder waveforms to these counts, edges spread over ``span`` cycles."""
        self._send(f"N {int(left)} {int(right)} {max(int(span), 1)}")

    def fault(self, mode: int) -> None:
        """I2C fault injection: FAULT_NONE, FAULT_NACK (off the bus) or FAULT_RESET (one-shot reset)."""
        self._send(f"F {int(mode)}")

    def uart_send(self, data: bytes) -> None:
        """Bytes into the chip's UART receiver."""
        if data:
            self._send("U " + bytes(data).hex())

    def mailbox_send(self, data: bytes) -> None:
        """Queue bytes for the firmware's GPIOR1 reads."""
        if data:
            self._send("I " + bytes(data).hex())

    def run(self, max_cycles: int) -> RunReply:
        """Run until the end of the next tick (or a stop condition); see :class:`RunReply`."""
        self._send(f"R {int(max_cycles)}")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line.startswith("T "):
            raise ToolchainError(f"harness: unexpected reply {line!r}: {self._stderr()}")
        p = line.split()
        reply = RunReply(cycle=int(p[1]), reason=p[2], pwm_l=int(p[3]), pwm_r=int(p[4]), stby=int(p[5]),
                         tick_start=int(p[6]), tick_cycles=int(p[7]), ctrl_cycles=int(p[8]), resets=int(p[9]),
                         uart=b"" if p[10] == "-" else bytes.fromhex(p[10]))
        while True:
            line = self.proc.stdout.readline()
            if not line:
                raise ToolchainError(f"harness ended: {self._stderr()}")
            if line.startswith("."):
                break
            if line.startswith("D "):
                q = line.split()
                reply.durations[int(q[1])] = [int(v) for v in q[3:]]
            elif line.startswith("O "):
                reply.mailbox = bytes.fromhex(line[2:].strip())
        return reply

    def registers(self) -> dict:
        """End the session; the MPU-6050 register file and bus statistics."""
        self._send("Q")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        self.proc.wait(timeout=10)
        if not line.startswith("M "):
            raise ToolchainError(f"harness: unexpected reply {line!r}")
        p = line.split()
        regs = bytes.fromhex(p[1])
        keys = ("transactions", "bytes_read", "bytes_written", "nacks", "resets", "cycle", "wdtcsr")
        out = {k: int(v) for k, v in zip(keys, p[2:])}
        out["regs"] = regs
        return out

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
            except Exception:
                pass
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
