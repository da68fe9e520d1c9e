"""The serial protocol: CRC, COBS, frame layouts and the test vectors of docs/protocol.md."""

from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np
import pytest

from twsbr.datasets import protocol as P
from twsbr.datasets.excitation import lfsr_bits, parse_excitation, prbs

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def _crc_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE the slow way (as _crc_xmodem_update from 0xFFFF)."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def test_crc_check_value_and_bitwise_reference():
    assert P.crc16(b"123456789") == 0x29B1
    rng = np.random.default_rng(0)
    for n in (0, 1, 2, 37, 255):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert P.crc16(data) == _crc_bitwise(data)


@pytest.mark.parametrize("n", [0, 1, 2, 100, 253, 254, 255, 508, 1000])
def test_cobs_roundtrip_has_no_zero(n):
    rng = np.random.default_rng(n)
    for zeros in (0.0, 0.3, 1.0):
        data = bytes(int(b) if rng.random() > zeros else 0 for b in rng.integers(1, 256, n))
        enc = P.cobs_encode(data)
        assert 0 not in enc
        assert P.cobs_decode(enc) == data
        assert len(enc) <= n + 1 + n // 254


def test_cobs_known_vectors():
    # From the COBS paper / Wikipedia examples.
    assert P.cobs_encode(b"\x00") == b"\x01\x01"
    assert P.cobs_encode(b"\x00\x00") == b"\x01\x01\x01"
    assert P.cobs_encode(b"\x11\x22\x00\x33") == b"\x03\x11\x22\x02\x33"
    assert P.cobs_encode(b"\x11\x00\x00\x00") == b"\x02\x11\x01\x01\x01"
    assert P.cobs_encode(bytes(range(1, 255))) == b"\xff" + bytes(range(1, 255)) + b"\x01"


def test_body_sizes_match_the_documented_layouts():
    assert P.Hello.body_size() == 47
    assert P.Telemetry.body_size() == 35
    assert P.Event.body_size() == 9
    assert P.Ack.body_size() == 2
    assert P.SetExcitation.body_size() == 14
    for cls in (P.Start, P.Stop, P.HelloRequest):
        assert cls.body_size() == 0
    # TELEMETRY is 41 bytes on the wire: fits 1 kHz at 500000 baud with 18 % spare.
    assert len(P.encode_frame(P.Telemetry(seq=1, t_us=2, ax=-1, enc_l=-1, flags=255))) == 41
    assert 41 * 1000 < 0.85 * P.DEFAULT_BAUD / 10


def test_telemetry_field_offsets():
    tel = P.Telemetry(seq=0x0102, t_us=0x03040506, ax=-2, ay=3, az=16384, gx=-131, gy=7, gz=-8, enc_l=-70000,
                      enc_r=70000, pwm_l=-255, pwm_r=255, r=-40, theta=-31416, flags=0x15)
    body = tel.pack_body()
    assert struct.unpack_from("<H", body, 0)[0] == 0x0102
    assert struct.unpack_from("<I", body, 2)[0] == 0x03040506
    assert struct.unpack_from("<hhhhhh", body, 6) == (-2, 3, 16384, -131, 7, -8)
    assert struct.unpack_from("<ii", body, 18) == (-70000, 70000)
    assert struct.unpack_from("<hhhh", body, 26) == (-255, 255, -40, -31416)
    assert body[34] == 0x15


def _doc_vectors():
    text = DOC.read_text()
    blocks = re.findall(r"fields : (.*?)\npayload: (.*?)\ncrc    : 0x([0-9A-F]{4}).*?\nwire   : (.*?)\n", text)
    assert len(blocks) >= 8
    env = {name: getattr(P, name) for name in P.__all__}
    return [(eval(f, env), bytes.fromhex(p), int(c, 16), bytes.fromhex(w)) for f, p, c, w in blocks]  # noqa: S307


def test_doc_frame_vectors_both_directions():
    kinds = set()
    for frame, payload, crc, wire in _doc_vectors():
        assert payload[0] == frame.TYPE and payload[1] == frame.VERSION
        assert P.crc16(payload) == crc
        assert P.encode_frame(frame) == wire
        assert wire[-1] == 0 and 0 not in wire[:-1]
        assert P.decode_frame(wire[:-1]) == frame
        kinds.add(type(frame))
    assert kinds == set(P.FRAME_TYPES.values())


def test_doc_excitation_vectors():
    text = DOC.read_text()
    bits10 = re.search(r"PRBS order 10 seed 1 first 32 bits: ([01]{32})", text).group(1)
    assert "".join(map(str, lfsr_bits(32, order=10, seed=1))) == bits10
    bits16 = re.search(r"PRBS order 16 seed 0xACE1 first 32 bits: ([01]{32})", text).group(1)
    assert "".join(map(str, lfsr_bits(32, order=16, seed=0xACE1))) == bits16
    r16 = re.search(r"prbs:amp=40,hold=4,seed=1,order=10 r\[0:16\]: \[(.*?)\]", text).group(1)
    assert prbs(16, amp=40, order=10, seed=1, hold=4).tolist() == [int(v) for v in r16.split(",")]
    m = re.search(r"multisine r\[0:16\]: \[(.*?)\] sum (-?\d+) sumsq (\d+)", text)
    ms = parse_excitation("multisine:amp=40,fmin=0.1,fmax=15,period=10").generate(2000, 200)
    assert ms[:16].tolist() == [int(v) for v in m.group(1).split(",")]
    assert int(ms.sum()) == int(m.group(2)) and int((ms * ms).sum()) == int(m.group(3))


def test_decode_rejects_with_reasons():
    good = P.encode_frame(P.Telemetry(seq=5))[:-1]
    data = bytearray(P.cobs_decode(good))
    data[5] ^= 0x40
    with pytest.raises(P.FrameError) as e:
        P.decode_frame(P.cobs_encode(bytes(data)))
    assert e.value.reason == "crc"
    # Wrong version, right CRC.
    payload = bytes((0x02, 9)) + P.Telemetry().pack_body()
    raw = P.cobs_encode(payload + struct.pack("<H", P.crc16(payload)))
    with pytest.raises(P.FrameError) as e:
        P.decode_frame(raw)
    assert e.value.reason == "version"
    # Wrong length for the type.
    payload = bytes((0x02, 1)) + P.Telemetry().pack_body()[:-1]
    with pytest.raises(P.FrameError) as e:
        P.decode_frame(P.cobs_encode(payload + struct.pack("<H", P.crc16(payload))))
    assert e.value.reason == "length"
    payload = bytes((0x7F, 1))
    with pytest.raises(P.FrameError) as e:
        P.decode_frame(P.cobs_encode(payload + struct.pack("<H", P.crc16(payload))))
    assert e.value.reason == "type"
    with pytest.raises(P.FrameError) as e:
        P.decode_frame(b"\x05\x01")
    assert e.value.reason == "cobs"


def test_deframer_any_split_and_counts():
    frames = [P.Telemetry(seq=i, t_us=1000 * i, ax=i - 50, enc_l=-i) for i in range(100)]
    frames.insert(30, P.Event(seq=30, code=1, value=-7000))
    frames.insert(60, P.Hello())
    stream = b"".join(P.encode_frame(f) for f in frames)
    rng = np.random.default_rng(1)
    for _ in range(5):
        d = P.Deframer(synced=True)
        out = []
        i = 0
        while i < len(stream):
            n = int(rng.integers(1, 60))
            out += d.feed(stream[i:i + n])
            i += n
        assert out == frames
        assert d.error_count == 0
    # Joining mid-frame: the partial first frame is discarded, not counted as an error.
    d = P.Deframer()
    out = d.feed(stream[17:])
    assert out == frames[1:] and d.error_count == 0 and d.discarded_bytes == 41 - 17 - 1
    # A corrupted frame is dropped and counted, its neighbours survive.
    bad = bytearray(stream)
    bad[41 * 5 + 10] ^= 0x5A
    d = P.Deframer(synced=True)
    out = d.feed(bytes(bad))
    assert len(out) == len(frames) - 1 and frames[5] not in out
    assert d.error_count == 1
    # Line noise without zeros is dropped as overlong.
    d = P.Deframer(synced=True, max_frame=64)
    out = d.feed(b"\x55" * 500 + b"\x00" + P.encode_frame(frames[0]))
    assert out == [frames[0]] and d.errors.get("overlong", 0) >= 1
