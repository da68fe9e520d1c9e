"""Excitation signals: the LFSR the firmware reproduces, multisine, chirp, spec strings, `twsbr excite`."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from twsbr.datasets.excitation import (
    LFSR_TAPS,
    ExcitationSpec,
    analyze_excitation,
    chirp,
    lfsr_bits,
    multisine,
    multisine_tones,
    parse_excitation,
    prbs,
)
from twsbr.datasets.simdevice import ExcitationGenerator
from twsbr.errors import ParameterError


def _lfsr_reference(order, seed, count):
    """The C code of docs/protocol.md 6.1, transcribed literally."""
    s = seed & ((1 << order) - 1)
    if s == 0:
        s = 1
    out = []
    for _ in range(count):
        bit = s & 1
        s >>= 1
        if bit:
            s ^= LFSR_TAPS[order]
        out.append(bit)
    return out


@pytest.mark.parametrize("order", sorted(LFSR_TAPS))
def test_lfsr_is_maximal_length_and_balanced(order):
    period = (1 << order) - 1
    bits = lfsr_bits(2 * period, order=order, seed=1)
    assert bits[:period].sum() == 1 << (order - 1)  # 2^(n-1) ones per period
    assert np.array_equal(bits[:period], bits[period:])
    # No shorter period: all states visited exactly once.
    s, seen = 1, set()
    for _ in range(period):
        seen.add(s)
        b = s & 1
        s >>= 1
        if b:
            s ^= LFSR_TAPS[order]
    assert len(seen) == period and s == 1
    assert bits[:200].tolist() == _lfsr_reference(order, 1, min(200, 2 * period))[: min(200, 2 * period)]


def test_seed_handling_and_mapping():
    assert lfsr_bits(50, order=7, seed=0).tolist() == lfsr_bits(50, order=7, seed=1).tolist()
    assert lfsr_bits(50, order=7, seed=0x80 | 5).tolist() == lfsr_bits(50, order=7, seed=5).tolist()
    assert lfsr_bits(64, order=16, seed=0xACE1).tolist() == _lfsr_reference(16, 0xACE1, 64)
    r = prbs(40, amp=30, order=5, seed=3, hold=4)
    bits = _lfsr_reference(5, 3, 10)
    assert r.tolist() == [30 if b else -30 for b in bits for _ in range(4)]


def test_prbs_spectrum_flat_in_band():
    spec = parse_excitation("prbs:amp=40,hold=4,seed=1,order=10")
    report, x, f, p = analyze_excitation(spec, rate=200)
    assert report.crest_factor == pytest.approx(1.0)
    assert report.coverage == 1.0 and report.band == pytest.approx((200 / 4092, 20.0))
    assert report.period_ticks == 4092


def test_multisine_tones_phases_and_crest():
    n, rate = 2000, 200.0
    w = multisine(n, rate=rate, fmin=0.1, fmax=15, normalized=True)
    k = multisine_tones(n, rate=rate, fmin=0.1, fmax=15)
    assert k[0] == 1 and k[-1] == 150
    spec = np.abs(np.fft.rfft(w))
    excited = spec > 1e-6 * spec.max()
    assert set(np.flatnonzero(excited)) == set(k.tolist())
    assert np.allclose(spec[k], spec[k].mean(), rtol=1e-9)  # flat amplitude
    # Equals the documented sum of cosines (Schroeder phases).
    K = len(k)
    phi = -np.pi * np.arange(1, K + 1) * np.arange(K) / K
    i = np.arange(n)[:, None]
    ref = np.cos(2 * np.pi * k[None, :] * i / n + phi[None, :]).sum(axis=1)
    assert np.allclose(w, ref / np.abs(ref).max(), atol=1e-12)
    rep, *_ = analyze_excitation(parse_excitation("multisine:amp=40,fmax=15"), rate=200)
    assert 1.3 < rep.crest_factor < 2.0  # a random-phase multisine is ~3-4
    assert rep.coverage == 1.0 and rep.band_power_fraction > 0.99


def test_chirp_sweeps_its_band():
    x = chirp(4000, rate=200, amp=40, fmin=1.0, fmax=10.0)
    assert np.abs(x).max() == 40
    rep, *_ = analyze_excitation(parse_excitation("chirp:amp=40,fmin=1,fmax=10,period=20"), rate=200)
    assert rep.band_power_fraction > 0.95 and rep.coverage > 0.9


@pytest.mark.parametrize("text", [
    "prbs:amp=40,hold=4,seed=1,order=10", "prbs:amp=25,hold=1,seed=7,order=16",
    "multisine:amp=40,fmin=0.1,fmax=15,period=10", "multisine:amp=30,fmin=0.5,fmax=7.25,period=4",
    "chirp:amp=40,fmin=0.1,fmax=15,period=20", "none",
])
def test_spec_roundtrip_and_device_reproduces_host(text):
    spec = parse_excitation(text)
    assert parse_excitation(spec.to_string()) == spec
    assert ExcitationSpec.from_dict(spec.to_dict()) == spec
    for rate in (200, 1000):
        f = spec.to_fields(rate)
        assert ExcitationSpec.from_fields(f, rate).to_fields(rate) == f
        gen = ExcitationGenerator(f, rate)
        n = 3000
        host = spec.generate(n, rate)
        dev = np.array([gen.value(k) for k in range(n)])
        assert np.array_equal(host, dev)


def test_spec_errors():
    for bad in ("square:amp=3", "prbs:amp=300", "prbs:order=17", "prbs:hold=0", "prbs:amp=4.5",
                "multisine:fmin=5,fmax=2", "prbs:foo=1", "prbs:amp", "prbs:seed=x", "chirp:period=-1"):
        with pytest.raises(ParameterError):
            parse_excitation(bad)
    assert parse_excitation("PRBS").kind == "prbs"
    assert parse_excitation(None).kind == "none"
    with pytest.raises(ParameterError):
        multisine(100, rate=200, fmin=0.5, fmax=1.5)  # resolution 2 Hz: no tone in the band


def test_cli_excite_json_and_plot(tmp_path, capsys, monkeypatch):
    from twsbr.cli import excite

    p = argparse.ArgumentParser()
    excite.add_arguments(p)
    png = tmp_path / "ms.png"
    csv = tmp_path / "ms.csv"
    assert excite.run(p.parse_args(["multisine:amp=40,fmax=15", "--json", "--plot", str(png), "-o", str(csv)])) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["crest_factor"] == pytest.approx(1.697, abs=0.01)
    assert doc["coverage"] == 1.0 and doc["frame_fields"]["period"] == 2000
    assert png.read_bytes()[:4] == b"\x89PNG"
    lines = csv.read_text().splitlines()
    assert lines[0] == "tick,t,r" and len(lines) == 2001
    assert excite.run(p.parse_args(["prbs:amp=40", "--band", "0.5,10"])) == 0
    out = capsys.readouterr().out
    assert "crest factor 1.000" in out and "0.5 - 10 Hz" in out
    with pytest.raises(ParameterError):
        excite.run(p.parse_args(["prbs", "--band", "3"]))
    monkeypatch.chdir(tmp_path)
    assert excite.run(p.parse_args(["chirp:amp=20", "--plot"])) == 0
    assert (tmp_path / "excite.png").read_bytes()[:4] == b"\x89PNG"
