"""The logger through the real serial path: a simulated robot on a pty (or a socket), pyserial, MCAP.

Everything here goes through bytes on a pseudo-terminal opened by pyserial as
a real port would be, with the simulated device of :mod:`twsbr.datasets.simdevice`
driven by the plant model, and checks the file against the device's own record
of what it sent (ground truth).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from twsbr.datasets.excitation import parse_excitation
from twsbr.datasets.logger import DeviceError, Logger
from twsbr.datasets.logs import load_log
from twsbr.datasets.mcaplog import CHUNK_LIMIT, read_mcap, recover_mcap
from twsbr.datasets.protocol import Telemetry
from twsbr.datasets.simdevice import Faults, SimulatedDevice
from twsbr.plant.scenario import Scenario

ROOT = Path(__file__).resolve().parents[1]


def _env():
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _telemetry(path):
    c = read_mcap(path)
    return c, [json.loads(m.data) for m in c.topic_messages("/telemetry")]


def _as_tel(d):
    return Telemetry(seq=d["seq"], t_us=d["t_us"], ax=d["ax"], ay=d["ay"], az=d["az"], gx=d["gx"], gy=d["gy"],
                     gz=d["gz"], enc_l=d["enc_l"], enc_r=d["enc_r"], pwm_l=d["pwm_l"], pwm_r=d["pwm_r"], r=d["r"],
                     theta=d["theta_e4"], flags=d["flags"])


def test_pty_roundtrip_is_exact(tmp_path):
    spec = parse_excitation("prbs:amp=40,hold=4,seed=3,order=9")
    dev = SimulatedDevice(rate=200, scenario=Scenario(tilt=0.03, seed=2), record=True)
    url = dev.open_pty()
    dev.start()
    try:
        summary = Logger(url, excitation=spec, duration=4.0, boot_wait=0.2, status=None).run(tmp_path / "run.mcap")
        # The logger's STOP is in the pty's buffer when run() returns; give the
        # device thread time to read it before halting it.
        saw_stop = _wait_command(dev, "stop")
    finally:
        dev.stop()
    assert saw_stop, dev.commands
    assert summary.reason == "duration" and summary.exit_code == 0
    assert summary.frames == 800 and summary.lost == 0 and summary.frame_errors == 0
    assert summary.device_seconds == pytest.approx(4.0)
    contents, msgs = _telemetry(tmp_path / "run.mcap")
    assert not contents.truncated
    sent = [t for _, t in dev.sent[:800]]
    assert [_as_tel(m) for m in msgs] == sent  # every field, every frame
    # The device applied exactly the host's PRBS (bit-exact LFSR on both sides).
    assert [m["r"] for m in msgs] == spec.generate(800, 200).tolist()
    assert dev.commands[:3] == ["hello_request", "set", "start"] or dev.commands[0] in ("set", "hello_request")
    # Metadata: HELLO, calibration, excitation, session, summary.
    for name in ("twsbr.hello", "twsbr.calibration", "twsbr.excitation", "twsbr.session", "twsbr.summary"):
        assert name in contents.metadata
    assert contents.meta_json("twsbr.hello")["loop_hz"] == 200
    assert contents.meta_json("twsbr.summary")["frames"] == 800
    # publish_time = device time mapped to the host clock: exactly 5 ms apart.
    pub = np.array([m.publish_time for m in contents.topic_messages("/telemetry")])
    log = np.array([m.log_time for m in contents.topic_messages("/telemetry")])
    assert np.all(np.diff(pub) == 5_000_000)
    assert np.all(np.diff(log) >= 0) and pub[0] == log[0]  # anchored at the first frame
    assert abs(int(log[0]) - time.time_ns()) < 120e9
    # The canonical table.
    df = load_log(tmp_path / "run.mcap")
    q = df.attrs["quality"]
    assert q["ok"], q["problems"]
    assert q["rate"] == pytest.approx(200.0) and q["samples"] == 800
    assert np.allclose(np.diff(df["t"]), 0.005)
    p = dev.params
    theta = np.array([t.theta for t in sent]) * 1e-4
    enc = np.array([t.enc_l for t in sent])
    assert np.allclose(df["theta"], theta)
    assert np.allclose(df["x"], p.R * (2 * np.pi * enc / dev.sensors.counts_per_rev + theta))
    assert np.allclose(df["omega"], np.array([t.gx for t in sent]) / 131.0 * np.pi / 180)
    assert np.allclose(df["u"], [t.pwm_l for t in sent]) and np.allclose(df["r"], [t.r for t in sent])
    assert df.attrs["excitation"]["spec"] == spec.to_string()
    # The robot stayed up and near home under +-40 counts of PRBS.
    assert np.abs(df["theta"]).max() < 0.3 and np.abs(df["x"]).max() < 0.5


def test_device_still_hears_stop_when_the_host_stops_reading():
    """A host that stops reading fills the pty; the device still reads the STOP that follows."""
    import serial

    from twsbr.datasets.protocol import Start, Stop, encode_frame

    dev = SimulatedDevice(rate=200, scenario=Scenario(seed=4))
    url = dev.open_pty()
    dev.start()
    port = serial.serial_for_url(url, baudrate=115200, timeout=0)
    try:
        port.write(encode_frame(Start()))
        deadline = time.monotonic() + 30
        while dev.tx_discarded == 0 and time.monotonic() < deadline:  # nobody reads: the pty fills
            time.sleep(0.05)
        assert dev.tx_discarded > 0
        port.write(encode_frame(Stop()))
        assert _wait_command(dev, "stop"), dev.commands
        assert dev.error is None
    finally:
        port.close()
        dev.stop()


def test_socket_transport(tmp_path):
    dev = SimulatedDevice(rate=200, scenario=Scenario(seed=1))
    url = dev.open_socket()
    assert url.startswith("socket://127.0.0.1:")
    dev.start()
    try:
        summary = Logger(url, excitation=parse_excitation("multisine:amp=30,fmax=10,period=2"), duration=2.0,
                         boot_wait=0.2, status=None).run(tmp_path / "s.mcap")
    finally:
        dev.stop()
    assert summary.frames == 400 and summary.lost == 0
    df = load_log(tmp_path / "s.mcap")
    assert df["r"].tolist() == parse_excitation("multisine:amp=30,fmax=10,period=2").generate(400, 200).tolist()


def _expected_losses(transmissions):
    """Telemetry frames a correct receiver must lose: the corrupted ones, and the frame after a corrupted delimiter."""
    lost = set()
    prev_delim_hit = False
    for ftype, boot, seq, length, hits in transmissions:
        damaged = bool(hits) or prev_delim_hit
        if ftype == Telemetry.TYPE and damaged:
            lost.add((boot, seq))
        prev_delim_hit = (length - 1) in hits
    return lost


def test_corruption_rejects_exactly_the_corrupted_frames(tmp_path):
    rate, seconds = 1000, 30.0
    dev = SimulatedDevice(rate=rate, scenario=Scenario(seed=4), record=True, replay=2.0,
                          excitation="prbs:amp=40,hold=4", faults=Faults(corrupt_rate=1e-4, seed=11))
    url = dev.open_pty()
    dev.start()
    try:
        summary = Logger(url, duration=seconds, boot_wait=0.2, status=None).run(tmp_path / "c.mcap")
    finally:
        dev.stop()
    n = int(seconds * rate)
    sent = {(b, t.seq): t for b, t in dev.sent[:n]}
    tx = [x for x in dev.transmissions if x[0] != Telemetry.TYPE or (x[1], x[2]) in sent]
    expected_lost = _expected_losses(tx)
    corrupted_frames = {(b, s) for b, s, _ in dev.corrupted if (b, s) in sent}
    assert len(corrupted_frames) > 60  # ~0.41 % of 30000 frames
    _, msgs = _telemetry(tmp_path / "c.mcap")
    got = {(m["boot"], m["seq"]): _as_tel(m) for m in msgs}
    # Every frame received is exactly as sent; none of the damaged ones got through.
    assert all(sent[k] == v for k, v in got.items())
    assert set(sent) - set(got) == expected_lost
    assert not (set(got) & expected_lost)
    # All of them are counted: as lost frames (sequence gaps) and as rejected candidates.
    assert summary.lost == len(expected_lost)
    assert summary.frame_errors >= len({h for h in corrupted_frames})  # >= one rejected candidate per damage
    assert summary.frame_errors <= 2 * len(dev.corrupted)  # a byte turned into 0x00 splits one frame in two
    assert summary.frames == len(got) == n - len(expected_lost)
    df = load_log(tmp_path / "c.mcap")
    q = df.attrs["quality"]
    assert q["missing_samples"] == len(expected_lost)
    assert any("gap" in p for p in q["problems"])


def test_device_reset_is_detected_and_logged(tmp_path):
    dev = SimulatedDevice(rate=200, scenario=Scenario(seed=5), record=True, excitation="prbs:amp=30",
                          faults=Faults(reset_at=1.0))
    url = dev.open_pty()
    dev.start()
    try:
        summary = Logger(url, excitation=parse_excitation("prbs:amp=30,seed=9"), duration=3.0, boot_wait=0.2,
                         status=None).run(tmp_path / "r.mcap")
    finally:
        dev.stop()
    assert dev.resets == 1
    assert summary.resets == 1 and summary.lost == 0
    assert summary.device_seconds == pytest.approx(3.0, abs=0.011)
    contents, msgs = _telemetry(tmp_path / "r.mcap")
    events = [json.loads(m.data) for m in contents.topic_messages("/events")]
    resets = [e for e in events if e["kind"] == "device_reset"]
    assert len(resets) == 1 and "HELLO" in resets[0]["detail"]
    boots = [m["boot"] for m in msgs]
    assert boots.count(0) == 200 and boots.count(1) == 400
    # After the reset the host re-configured the excitation and restarted it from tick 0.
    assert [m["r"] for m in msgs if m["boot"] == 1][:50] == parse_excitation("prbs:amp=30,seed=9").generate(50, 200).tolist()
    assert [m["seq"] for m in msgs if m["boot"] == 1][0] == 0
    assert dev.commands.count("start") == 2
    df = load_log(tmp_path / "r.mcap")
    q = df.attrs["quality"]
    assert len(q["resets"]) == 1 and any("reset" in p for p in q["problems"])
    assert len(q["segments"]) == 2
    assert np.all(np.diff(df["t"]) > 0)  # one monotonic time axis across the reset


def test_unplug_finishes_the_file_and_exits_nonzero(tmp_path, capsys):
    from twsbr.cli import log as cli_log

    dev = SimulatedDevice(rate=200, scenario=Scenario(seed=6), faults=Faults(unplug_at=1.5), speed=1.0)
    url = dev.open_pty()
    dev.start()
    out = tmp_path / "u.mcap"
    try:
        code = cli_log.main(["--port", url, "-o", str(out), "--boot-wait", "0.2", "--quiet"])
    finally:
        dev.stop()
    err = capsys.readouterr().err
    assert code == 1
    assert "disconnected" in err and str(out) in err and "Traceback" not in err
    contents, msgs = _telemetry(out)
    assert not contents.truncated  # finished: summary and footer written
    # 1.5 s at 200 Hz were sent (in real time); what was still in flight when the port vanished
    # is lost, as on a real unplug.
    assert 250 <= len(msgs) <= 300
    assert [m["seq"] for m in msgs] == list(range(len(msgs)))
    assert contents.meta_json("twsbr.summary")["reason"] == "unplugged"
    events = [json.loads(m.data)["kind"] for m in contents.topic_messages("/events")]
    assert "unplugged" in events
    assert len(load_log(out)) == len(msgs)


def test_no_hello_is_a_clear_error(tmp_path, capsys):
    from twsbr.cli import log as cli_log

    master, slave = os.openpty()
    try:
        code = cli_log.main(["--port", os.ttyname(slave), "-o", str(tmp_path / "x.mcap"), "--boot-wait", "0.1",
                             "--hello-timeout", "0.5", "--quiet"])
    finally:
        os.close(master)
        os.close(slave)
    err = capsys.readouterr().err
    assert code == 1 and "no HELLO" in err and "Traceback" not in err
    assert not (tmp_path / "x.mcap").exists()
    with pytest.raises(DeviceError):
        Logger("/dev/does-not-exist", status=None).run(tmp_path / "y.mcap")


def _start_logger_subprocess(url, out, *extra):
    return subprocess.Popen([sys.executable, "-m", "twsbr.cli.log", "--port", url, "-o", str(out), "--boot-wait", "0.2",
                             "--quiet", *extra], env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_command(dev, name, timeout=10.0):
    """True once the simulated device has received command ``name``."""
    deadline = time.monotonic() + timeout
    while name not in dev.commands:
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def _wait_streaming(dev, frames, timeout=30.0):
    t0 = time.monotonic()
    while dev.sent_count < frames:
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"device sent only {dev.sent_count} frames")
        time.sleep(0.02)


def test_sigkill_is_recoverable(tmp_path, capsys):
    from twsbr.cli import recover as cli_recover
    import argparse

    rate = 200
    dev = SimulatedDevice(rate=rate, scenario=Scenario(seed=7), speed=1.0)
    url = dev.open_pty()
    dev.start()
    out = tmp_path / "k.mcap"
    proc = _start_logger_subprocess(url, out)
    try:
        _wait_streaming(dev, int(3.6 * rate))
        proc.send_signal(signal.SIGKILL)
        sent = dev.sent_count
        proc.wait(10)
    finally:
        dev.stop()
        if proc.poll() is None:
            proc.kill()
    before = read_mcap(out)
    assert before.truncated
    partial = load_log(out)  # readable as it is, with a note saying so
    assert any("recover" in n for n in partial.attrs["notes"]) and partial.attrs["truncated"]
    with pytest.raises(Exception):
        from mcap.reader import make_reader

        with open(out, "rb") as fh:
            list(make_reader(fh).iter_messages())  # an indexed reader cannot open it
    p = argparse.ArgumentParser()
    cli_recover.add_arguments(p)
    assert cli_recover.run(p.parse_args([str(out), "--json"])) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["truncated"]
    after = read_mcap(out)
    assert not after.truncated
    n = len(after.topic_messages("/telemetry"))
    assert n == doc["messages"]["/telemetry"]
    # All but at most the last chunk: about 1 s (flush interval) plus the reader's latency.
    assert sent - 1.5 * rate <= n <= sent
    df = load_log(out)
    assert len(df) == n and "twsbr.recovered" in after.metadata
    assert np.all(np.diff(df["seq"]) == 1)


def test_sigint_and_sigterm_finish_cleanly(tmp_path):
    for sig in (signal.SIGINT, signal.SIGTERM):
        dev = SimulatedDevice(rate=200, scenario=Scenario(seed=8), speed=1.0)
        url = dev.open_pty()
        dev.start()
        out = tmp_path / f"{sig.name}.mcap"
        proc = _start_logger_subprocess(url, out)
        try:
            _wait_streaming(dev, 200)
            proc.send_signal(sig)
            stdout, stderr = proc.communicate(timeout=20)
        finally:
            dev.stop()
        assert proc.returncode == 0, stderr
        assert "interrupted" in stdout
        c = read_mcap(out)
        assert not c.truncated and c.meta_json("twsbr.summary")["reason"] == "interrupted"
        n = len(c.topic_messages("/telemetry"))
        assert n > 0 and n == c.meta_json("twsbr.summary")["frames"]


def test_recover_leaves_a_complete_file_alone(tmp_path):
    dev = SimulatedDevice(rate=200, scenario=Scenario(seed=9))
    url = dev.open_pty()
    dev.start()
    try:
        Logger(url, duration=1.0, boot_wait=0.2, status=None).run(tmp_path / "ok.mcap")
    finally:
        dev.stop()
    res = recover_mcap(tmp_path / "ok.mcap", tmp_path / "copy.mcap")
    assert not res["truncated"] and res["messages"]["/telemetry"] == 200
    a = load_log(tmp_path / "ok.mcap")
    b = load_log(tmp_path / "copy.mcap")
    assert a[["t", "u", "theta", "x"]].equals(b[["t", "u", "theta", "x"]])


@pytest.mark.slow
def test_ten_simulated_minutes_at_1khz_lose_no_frame(tmp_path):
    rate, seconds = 1000, 600.0
    proc = subprocess.Popen([sys.executable, "-m", "twsbr.datasets.simdevice", "--pty", "--rate", str(rate),
                             "--replay", "4", "--excite", "prbs:amp=40,hold=2", "--seed", "3"],
                            stdout=subprocess.PIPE, text=True, env=_env())
    try:
        url = proc.stdout.readline().strip()
        summary = Logger(url, duration=seconds, boot_wait=0.2, status=None).run(tmp_path / "long.mcap")
    finally:
        proc.terminate()
        proc.wait(10)
    n = int(rate * seconds)
    assert summary.reason == "duration"
    assert summary.frames == n and summary.lost == 0 and summary.frame_errors == 0 and summary.duplicates == 0
    contents = read_mcap(tmp_path / "long.mcap")
    tel = contents.topic_messages("/telemetry")
    assert len(tel) == n
    seq = np.array([m.sequence for m in tel])
    assert np.all(np.diff(seq) % 65536 == 1)  # consecutive through 9 wraps of the u16 counter
    pub = np.array([m.publish_time for m in tel])
    assert np.all(np.diff(pub) == 1_000_000)
    df = load_log(tmp_path / "long.mcap")
    q = df.attrs["quality"]
    assert q["samples"] == n and q["missing_samples"] == 0 and not q["gaps"]
    assert q["duration"] == pytest.approx(seconds - 1e-3)


def test_chunks_are_bounded_and_flushed(tmp_path):
    from mcap.reader import make_reader

    dev = SimulatedDevice(rate=1000, scenario=Scenario(seed=10), replay=1.0)
    url = dev.open_pty()
    dev.start()
    try:
        Logger(url, duration=20.0, boot_wait=0.2, status=None, flush_interval=1.0).run(tmp_path / "b.mcap")
    finally:
        dev.stop()
    with open(tmp_path / "b.mcap", "rb") as fh:
        summary = make_reader(fh).get_summary()
    sizes = [ci.uncompressed_size for ci in summary.chunk_indexes]
    assert len(sizes) >= 20 and max(sizes) <= CHUNK_LIMIT
    spans = [(ci.message_end_time - ci.message_start_time) * 1e-9 for ci in summary.chunk_indexes]
    assert max(spans) <= 1.5  # device time per chunk at 1 kHz ~ 1 s of data at most


def test_log_simulate_and_ports(tmp_path, capsys):
    from twsbr.cli import log as cli_log
    from twsbr.cli import ports as cli_ports
    import argparse

    out = tmp_path / "sim.mcap"
    assert cli_log.main(["--simulate", "-o", str(out), "--duration", "2", "--excite", "multisine:amp=30,fmax=8",
                         "--quiet", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["frames"] == 400 and doc["reason"] == "duration" and doc["exit_code"] == 0
    df = load_log(out)
    assert df.attrs["excitation"]["spec"] == "multisine:amp=30,fmin=0.1,fmax=8,period=10"
    p = argparse.ArgumentParser()
    cli_ports.add_arguments(p)
    assert cli_ports.run(p.parse_args(["--all", "--json"])) == 0
    listing = json.loads(capsys.readouterr().out)
    assert isinstance(listing["ports"], list)
    assert all({"device", "vid_pid", "candidate"} <= set(x) for x in listing["ports"])
    assert cli_log.main(["--simulate", "-o", str(out), "--excite", "bogus:1"]) == 1
    assert "unknown excitation" in capsys.readouterr().err
