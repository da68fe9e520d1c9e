"""The sketch's side of docs/protocol.md, on the simulated chip: HELLO, commands, ACK codes, watchdog set-up."""

from __future__ import annotations

import struct

import pytest

from twsbr.datasets.protocol import (Ack, Deframer, ExcitationFields, Hello, HelloRequest, SetExcitation, Start, Stop,
                                     Telemetry, cobs_encode, crc16, encode_frame)
from twsbr.firmware.build import build_sketch
from twsbr.firmware.core import BaselineCore
from twsbr.firmware.generate import FirmwareConfig, write_sketch
from twsbr.firmware.harness import Harness
from twsbr.firmware.testing import toolchain_or_fail


def _raw_frame(payload: bytes) -> bytes:
    c = crc16(payload)
    return cobs_encode(payload + struct.pack("<H", c)) + b"\x00"


@pytest.fixture(scope="module")
def device(tmp_path_factory):
    toolchain_or_fail(pytest)
    cfg = FirmwareConfig(name="twsbr_proto", excitation="prbs:amp=40,hold=4,seed=1,order=10")
    elf = build_sketch(write_sketch(tmp_path_factory.mktemp("proto"), BaselineCore(), cfg)).elf
    return cfg, elf


class _Session:
    def __init__(self, cfg, elf):
        self.h = Harness(elf, pins=cfg.harness_pins)
        self.h.set_imu([0, 0, 16384], [0, 0, 0])
        self.d = Deframer(synced=True)

    def ticks(self, n, send: bytes = b""):
        frames = []
        if send:
            self.h.uart_send(send)
        for _ in range(n):
            frames += self.d.feed(self.h.run(3_000_000).uart)
        return frames


def test_hello_commands_and_acks(device):
    cfg, elf = device
    s = _Session(cfg, elf)
    try:
        boot = s.ticks(3)
        hello = [f for f in boot if isinstance(f, Hello)]
        assert len(hello) == 1
        h = hello[0]
        assert h.name == "twsbr_proto" and (h.fw_major, h.fw_minor) == (0, 1) and h.reset_cause == 1  # power-on, no watchdog reset
        assert h.excitation.kind == 1 and h.excitation.order == 10 and h.excitation.amp == 40
        # HELLO once per second while not streaming
        idle = s.ticks(400)
        assert sum(isinstance(f, Hello) for f in idle) == 2 and not any(isinstance(f, Telemetry) for f in idle)
        # HELLO_REQUEST: ACK then HELLO
        out = s.ticks(3, encode_frame(HelloRequest()))
        assert isinstance(out[0], Ack) and (out[0].cmd, out[0].status) == (0x13, 0) and isinstance(out[1], Hello)
        # bad commands: unknown type, bad version, bad length; invalid and unsupported excitations
        for raw, want in ((_raw_frame(b"\x55\x01"), (0x55, 3)), (_raw_frame(b"\x10\x02"), (0x10, 4)),
                          (_raw_frame(b"\x10\x01\x00"), (0x10, 1)),
                          (encode_frame(SetExcitation(ExcitationFields(kind=1, order=20, hold=4, amp=40, seed=1,
                                                                       f_lo=0, f_hi=0, period=0))), (0x12, 2)),
                          (encode_frame(SetExcitation(ExcitationFields(kind=2, order=0, hold=0, amp=40, seed=0,
                                                                       f_lo=10, f_hi=1500, period=2000))), (0x12, 2))):
            acks = [f for f in s.ticks(2, raw) if isinstance(f, Ack)]
            assert [(a.cmd, a.status) for a in acks] == [want]
        # a corrupted frame is dropped silently
        bad = bytearray(encode_frame(Start()))
        bad[2] ^= 0x40
        assert not [f for f in s.ticks(2, bytes(bad)) if isinstance(f, (Ack, Telemetry))]
        # SET_EXCITATION, START: TELEMETRY every tick, seq counting every tick
        new = ExcitationFields(kind=1, order=7, hold=2, amp=25, seed=3, f_lo=0, f_hi=0, period=0)
        acks = [f for f in s.ticks(2, encode_frame(SetExcitation(new))) if isinstance(f, Ack)]
        assert [(a.cmd, a.status) for a in acks] == [(0x12, 0)]
        out = s.ticks(250, encode_frame(Start()))
        assert isinstance(out[0], Ack) and (out[0].cmd, out[0].status) == (0x10, 0)
        tel = [f for f in out if isinstance(f, Telemetry)]
        assert len(tel) >= 248 and all(b.seq == a.seq + 1 for a, b in zip(tel, tel[1:]))
        assert all(t.flags & 0x01 for t in tel)
        # the 200 Hz tick from Timer2: 5000 us apart (micros() has 4 us steps and a little wake-up jitter)
        assert all(abs(b.t_us - a.t_us - 5000) <= 8 for a, b in zip(tel, tel[1:]))
        assert abs(tel[-1].t_us - tel[0].t_us - 5000 * (len(tel) - 1)) <= 8
        assert not any(isinstance(f, Hello) for f in out)
        # STOP: ACK, telemetry ends, HELLO again within a second
        out = s.ticks(210, encode_frame(Stop()))
        acks = [f for f in out if isinstance(f, Ack)]
        assert [(a.cmd, a.status) for a in acks] == [(0x11, 0)]
        after = out[out.index(acks[0]) + 1:]
        assert sum(isinstance(f, Telemetry) for f in after) <= 1 and any(isinstance(f, Hello) for f in after)
        hello = [f for f in after if isinstance(f, Hello)][0]
        assert (hello.excitation.kind, hello.excitation.order, hello.excitation.amp) == (1, 7, 25)
    finally:
        regs = s.h.registers()
    # the watchdog runs: WDE set, 120 ms timeout (WDP = 0b011)
    assert regs["wdtcsr"] & 0x08 and regs["wdtcsr"] & 0x27 == 0x03
