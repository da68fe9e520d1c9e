"""Run the sketch's portable C on the PC and on the simulated ATmega328P.

The test driver ``host/twsbr_host.c`` (written into every sketch) takes
binary records (documented in the file) from stdin on a PC, or through the
harness mailbox on the AVR, so the same vectors go through:

- :func:`host_control` / :func:`avr_control`: ``twsbr_control_step`` alone,
  with the cycles of each call on the AVR;
- :func:`host_app` / :func:`avr_app`: the whole per-tick arithmetic
  (``twsbr_app_step``), compared with :class:`twsbr.firmware.twin.AppTwin`.
"""

from __future__ import annotations

import struct
import subprocess
import tempfile
from dataclasses import dataclass

import numpy as np

from twsbr.errors import ToolchainError
from twsbr.firmware.harness import Harness
from twsbr.firmware.twin import TickOut

__all__ = ["control_records", "host_control", "avr_control", "app_records", "host_app", "avr_app",
           "AvrTiming", "decode_app", "avr_timings", "MARK_CONTROL_STEP", "MARK_SCALED_TABLE", "MARK_TABLE",
           "MARK_APP_STEP", "edge_vectors"]

_APP_OUT = struct.Struct("<7h3B" + "Bh" * 4)


def control_records(vectors, *, resets=()) -> bytes:
    """Records for ``twsbr_control_step``: ``vectors`` (N, 3) int16; ``resets``: indices preceded by a reset."""
    v = np.asarray(vectors, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError("vectors must have shape (N, 3)")
    if np.any(v < -32768) or np.any(v > 32767):
        raise ValueError("vectors must be int16")
    rec = np.zeros((len(v), 7), dtype=np.uint8)
    rec[:, 0] = ord("s")
    rec[:, 1:] = v.astype("<i2").view(np.uint8).reshape(len(v), 6)
    chunks = []
    reset_set = sorted(set(int(i) for i in resets))
    start = 0
    for i in reset_set + [len(v)]:
        chunks.append(rec[start:i].tobytes())
        if i < len(v):
            chunks.append(b"r")
        start = i
    return b"r" + b"".join(chunks)


def _run_host(exe, data: bytes, timeout: float = 300) -> bytes:
    with tempfile.TemporaryFile() as f:
        f.write(data + b"q")
        f.seek(0)
        try:
            proc = subprocess.run([str(exe)], stdin=f, capture_output=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            raise ToolchainError("host test driver timed out") from None
    if proc.returncode != 0:
        raise ToolchainError(f"host test driver failed (exit {proc.returncode}): {proc.stderr.decode()[-300:]}")
    return proc.stdout


def host_control(exe, vectors, *, resets=()) -> np.ndarray:
    """Outputs of the host-compiled control step, int64 (N,)."""
    out = _run_host(exe, control_records(vectors, resets=resets))
    return np.frombuffer(out, dtype="<i2").astype(np.int64)


@dataclass(frozen=True)
class AvrTiming:
    """Exact cycle counts from the simulated ATmega328P (16 MHz).

    Attributes
    ----------
    cycles : ndarray
        Cycles between the markers around each measured call.
    overhead : int
        Cycles of an empty marker pair (subtracted in :attr:`net`).
    """

    cycles: np.ndarray
    overhead: int

    @property
    def net(self) -> np.ndarray:
        return self.cycles - self.overhead

    def summary(self) -> dict:
        n = self.net
        return {"calls": int(n.size), "min": int(n.min()), "mean": float(n.mean()), "max": int(n.max()),
                "marker_overhead": int(self.overhead)}


def _avr_session(elf, data: bytes, *, expect: int, max_cycles: int):
    with Harness(elf) as h:
        h.mailbox_send(data + b"q")
        reply = h.run(max_cycles)
    if reply.reason != "mark":
        raise ToolchainError(f"AVR test driver did not finish ({reply.reason} after {reply.cycle} cycles)")
    if len(reply.mailbox) != expect:
        raise ToolchainError(f"AVR test driver returned {len(reply.mailbox)} bytes, expected {expect}")
    return reply


#: Marker ids (GPIOR0 value >> 1) of the measured sections.
MARK_CONTROL_STEP, MARK_SCALED_TABLE, MARK_TABLE, MARK_APP_STEP = 2, 3, 9, 4


def avr_timings(reply) -> dict:
    """All marker timings of a driver run: ``{id: AvrTiming}``."""
    oh = _overhead(reply)
    return {k: AvrTiming(cycles=np.asarray(v, dtype=np.int64), overhead=oh) for k, v in reply.durations.items()
            if k != 5}


def avr_control(elf, vectors, *, resets=(), max_cycles: int | None = None, timings: dict | None = None
                ) -> tuple[np.ndarray, AvrTiming]:
    """Outputs and cycle counts of the AVR-compiled control step (runs in simavr).

    ``timings``: a dict filled with every marker's :class:`AvrTiming` (the
    table path is :data:`MARK_TABLE`, scaling + table :data:`MARK_SCALED_TABLE`).
    """
    v = np.asarray(vectors)
    max_cycles = max_cycles or 5000 * (len(v) + 10) + 10_000_000
    reply = _avr_session(elf, b"mmmm" + control_records(v, resets=resets), expect=2 * len(v),
                         max_cycles=max_cycles)
    out = np.frombuffer(reply.mailbox, dtype="<i2").astype(np.int64)
    cycles = np.asarray(reply.durations.get(MARK_CONTROL_STEP, []), dtype=np.int64)
    if timings is not None:
        timings.update(avr_timings(reply))
    return out, AvrTiming(cycles=cycles, overhead=_overhead(reply))


def _overhead(reply) -> int:
    empty = reply.durations.get(5, [])
    if not empty or len(set(empty)) != 1:
        raise ToolchainError(f"marker calibration failed: {empty}")
    return int(empty[0])


def app_records(ticks, *, start_streaming: bool = False) -> bytes:
    """Records for ``twsbr_app_step`` from a sequence of :class:`TickIn`."""
    parts = [b"i"]
    if start_streaming:
        parts.append(b"S")
    for t in ticks:
        if t == "start":
            parts.append(b"S")
            continue
        if t == "stop":
            parts.append(b"P")
            continue
        parts.append(b"a" + struct.pack("<6h2i3B", *[int(x) for x in t.acc], *[int(x) for x in t.gyro],
                                        int(t.enc_l), int(t.enc_r), int(t.imu_ok), int(t.imu_status),
                                        int(t.overrun)))
    return b"".join(parts)


def decode_app(data: bytes) -> list[TickOut]:
    """Parse the driver's app-tick outputs."""
    if len(data) % _APP_OUT.size:
        raise ToolchainError(f"app output of {len(data)} bytes is not a whole number of records")
    out = []
    for i in range(0, len(data), _APP_OUT.size):
        f = _APP_OUT.unpack_from(data, i)
        n = f[9]
        events = [(f[10 + 2 * j], f[11 + 2 * j]) for j in range(n)]
        out.append(TickOut(pwm=f[0], r=f[1], theta_tel=f[2], theta=f[3], omega=f[4], speed=f[5], u=f[6],
                           flags=f[7], motors_on=f[8], events=events))
    return out


def host_app(exe, ticks, *, start_streaming: bool = False) -> list[TickOut]:
    """Outputs of the host-compiled ``twsbr_app_step`` for a sequence of ticks."""
    return decode_app(_run_host(exe, app_records(ticks, start_streaming=start_streaming)))


def avr_app(elf, ticks, *, start_streaming: bool = False) -> tuple[list[TickOut], AvrTiming]:
    """Outputs and cycles of ``twsbr_app_step`` on the simulated ATmega328P."""
    n = sum(1 for t in ticks if not isinstance(t, str))
    reply = _avr_session(elf, b"mmmm" + app_records(ticks, start_streaming=start_streaming),
                         expect=_APP_OUT.size * n, max_cycles=30000 * (n + 10) + 10_000_000)
    cycles = np.asarray(reply.durations.get(4, []), dtype=np.int64)
    return decode_app(reply.mailbox), AvrTiming(cycles=cycles, overhead=_overhead(reply))


def edge_vectors(program, n_random: int = 100_000, *, seed: int = 0) -> tuple[np.ndarray, list[int]]:
    """Test inputs for a fixed-point program: random, saturating, table edges, windup runs.

    Returns
    -------
    vectors : ndarray (N, 3) int64
        (theta, omega, speed) in a sequence (the controller is stateful).
    resets : list of int
        Indices before which the controller is reset.
    """
    rng = np.random.default_rng(seed)
    parts = []
    # uniform over int16: saturation of every stage
    n3 = n_random // 3 + 1
    parts.append(rng.integers(-32768, 32768, size=(n3, 3)))
    # the operating range
    parts.append(np.column_stack([rng.integers(-3000, 3001, n3), rng.integers(-8000, 8001, n3),
                                  rng.integers(-1500, 1501, n3)]))
    # table edges: theta / omega that land on, and next to, every breakpoint
    lut = program.lut
    edges = []
    for bp, m, sh, col in ((lut.e.bp, program.kp_m, program.kp_sh, 0), (lut.d.bp, program.kd_m, program.kd_sh, 1)):
        if m == 0:
            continue
        for b in bp:
            x0 = int(round(b * 2**sh / m))
            for dx in range(-3, 4):
                v = [0, 0, 0]
                v[col] = int(np.clip(x0 + dx, -32768, 32767))
                v[1 - col] = int(rng.integers(-2000, 2001))
                edges.append(v)
    edges = np.array(edges, dtype=np.int64).reshape(-1, 3)
    parts.append(np.repeat(edges, 3, axis=0))
    # grid of both axes' breakpoints at once (corners of every cell)
    corner = []
    for be in lut.e.bp[:: max(1, len(lut.e.bp) // 12)]:
        for bd in lut.d.bp[:: max(1, len(lut.d.bp) // 12)]:
            th = int(np.clip(round(be * 2**program.kp_sh / program.kp_m), -32768, 32767)) if program.kp_m else 0
            om = int(np.clip(round(bd * 2**program.kd_sh / program.kd_m), -32768, 32767)) if program.kd_m else 0
            corner.append([th, om, 0])
    parts.append(np.array(corner, dtype=np.int64).reshape(-1, 3))
    # windup: long same-sign runs of tilt and speed (integral and position saturate), then reversals
    for sign in (1, -1):
        m = n_random // 6
        run = np.zeros((m, 3), dtype=np.int64)
        run[:, 0] = sign * rng.integers(500, 32768, m)
        run[:, 1] = rng.integers(-500, 501, m)
        run[:, 2] = sign * rng.integers(200, 32768, m)
        parts.append(run)
        parts.append(-run[: n_random // 24])
    v = np.concatenate(parts).astype(np.int64)
    bounds = np.cumsum([len(p) for p in parts])[:-1].tolist()
    resets = sorted(set(bounds + rng.integers(1, len(v), 20).tolist()))
    return v, resets
