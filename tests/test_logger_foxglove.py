"""Our MCAP files open in Foxglove's own TypeScript reader (@mcap/core, run under node).

Needs node and the packages of tests/node (``make node-deps`` installs them:
``cd tests/node && npm install``); the fixture installs them itself when npm
is there and they are missing.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from twsbr.datasets.excitation import parse_excitation
from twsbr.datasets.logger import Logger
from twsbr.datasets.mcaplog import CHUNK_LIMIT, read_mcap, recover_mcap
from twsbr.datasets.simdevice import Faults, SimulatedDevice
from twsbr.plant.scenario import Scenario

NODE_DIR = Path(__file__).resolve().parent / "node"


@pytest.fixture(scope="module")
def node():
    exe = shutil.which("node")
    if exe is None:
        pytest.fail("node is needed for the @mcap/core test (apt-get install nodejs npm; make node-deps)")
    if not (NODE_DIR / "node_modules" / "@mcap" / "core").is_dir():
        npm = shutil.which("npm")
        if npm is None:
            pytest.fail("npm is needed to install @mcap/core (make node-deps)")
        res = subprocess.run([npm, "install", "--no-audit", "--no-fund", "--silent"], cwd=NODE_DIR,
                             capture_output=True, text=True, timeout=300)
        if res.returncode != 0:
            pytest.skip(f"cannot install @mcap/core (no registry access?): {res.stderr.strip()[-300:]}")
    return exe


def _read_ts(node, path) -> dict:
    res = subprocess.run([node, str(NODE_DIR / "read_mcap.mjs"), str(path)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def _log(tmp_path, name, flush_interval=1.0, **dev_kw):
    dev = SimulatedDevice(rate=dev_kw.pop("rate", 200), scenario=Scenario(seed=3), **dev_kw)
    url = dev.open_pty()
    dev.start()
    try:
        summary = Logger(url, excitation=parse_excitation("prbs:amp=40"), duration=dev_kw.get("duration", 6.0),
                         boot_wait=0.2, status=None, flush_interval=flush_interval).run(tmp_path / name)
    finally:
        dev.stop()
    return tmp_path / name, summary


def test_foxglove_reader_opens_our_file(node, tmp_path):
    path, summary = _log(tmp_path, "run.mcap", rate=1000, replay=1.0, faults=Faults(reset_at=2.0))
    ts = _read_ts(node, path)
    py = read_mcap(path)
    assert ts["library"] == "twsbr"
    assert ts["topics"]["/telemetry"] == summary.frames == len(py.topic_messages("/telemetry"))
    assert ts["streamMessages"] == len(py.messages) == ts["messageCount"]
    assert ts["streamDone"]
    for topic, title in (("/telemetry", "twsbr.Telemetry"), ("/events", "twsbr.Event"),
                         ("/excitation", "twsbr.Excitation")):
        ch = ts["channels"][topic]
        assert ch["messageEncoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
        assert ch["schemaName"] == ch["schemaTitle"] == title
    assert ts["decodeErrors"] == 0
    first = json.loads(py.topic_messages("/telemetry")[0].data)
    assert ts["first"]["/telemetry"] == first
    assert ts["telemetrySeqSum"] == sum(json.loads(m.data)["seq"] for m in py.topic_messages("/telemetry"))
    kinds = [json.loads(m.data)["kind"] for m in py.topic_messages("/events")]
    assert ts["topics"]["/events"] == len(kinds) and "device_reset" in kinds
    assert ts["first"]["/events"]["kind"] == kinds[0] and ts["last"]["/events"]["kind"] == kinds[-1]
    assert ts["topics"]["/excitation"] == 2  # at START and again after the reset
    for name in ("twsbr.hello", "twsbr.calibration", "twsbr.excitation", "twsbr.session", "twsbr.summary"):
        assert name in ts["metadata"]
    assert json.loads(ts["metadata"]["twsbr.summary"]["json"])["resets"] == 1
    assert ts["chunks"] >= 6 and ts["maxChunkUncompressed"] <= CHUNK_LIMIT


def test_foxglove_reader_opens_a_recovered_file(node, tmp_path):
    path, _ = _log(tmp_path, "k.mcap", flush_interval=0.02)
    assert len(read_mcap(path).topic_messages("/telemetry")) == 1200
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])  # as if the logger had been killed
    res = subprocess.run([node, str(NODE_DIR / "read_mcap.mjs"), str(cut)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode != 0  # no summary: an indexed reader refuses it
    out = recover_mcap(cut, tmp_path / "fixed.mcap")
    ts = _read_ts(node, tmp_path / "fixed.mcap")
    assert ts["topics"]["/telemetry"] == out["messages"]["/telemetry"] > 0
    assert ts["streamDone"] and ts["decodeErrors"] == 0
