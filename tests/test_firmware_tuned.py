"""A controller tuned by `twsbr tune` goes through `twsbr firmware`: builds, bit-exact, fast, balances in simavr."""

from __future__ import annotations

import json

import numpy as np
import pytest

from twsbr.firmware.build import FLASH_LIMIT, RAM_LIMIT, build_avr_driver, build_host
from twsbr.firmware.testing import toolchain_or_fail
from twsbr.firmware.verify import MARK_TABLE, avr_control, edge_vectors, host_control

pytestmark = pytest.mark.slow


def test_tuned_controller_firmware(tmp_path, capsys):
    toolchain_or_fail(pytest)
    from twsbr.cli.main import main
    from twsbr.firmware.lutcore import load_core
    from twsbr.plant import RobotParams
    from twsbr.tuning.modelfile import TuningModel, save_model

    model = tmp_path / "model.json"
    save_model(model, TuningModel.from_params(RobotParams()))
    ctrl = tmp_path / "controller.json"
    assert main(["tune", str(model), "-o", str(ctrl), "--budget", "15s", "--no-progress", "--seed", "1"]) == 0
    capsys.readouterr()
    assert main(["firmware", str(ctrl), "-o", str(tmp_path / "fw"), "--build", "--verify", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["build"]["flash"] <= FLASH_LIMIT and doc["build"]["ram"] <= RAM_LIMIT
    v = doc["verify"]
    print(f"\ntuned controller: {doc['core']['table']} table, flash {doc['build']['flash']} B, "
          f"RAM {doc['build']['ram']} B, PIL {v}")
    assert v["pil_balanced"] and v["within_tolerance"] and v["tick_cycles_max"] <= 16000
    # bit-exact on the host and the AVR, and the table path within 400 cycles
    core, _ = load_core(ctrl)
    folder = doc["sketch"]
    vec, resets = edge_vectors(core.program, 100_000, seed=7)
    y_c = host_control(build_host(folder), vec, resets=resets)
    ref = core.reference().core
    y_py = np.empty(len(vec), dtype=np.int64)
    start = 0
    for stop in sorted(set(resets) | {len(vec)}):
        ref.reset(1)
        for i in range(start, stop):
            y_py[i] = ref.step(vec[i:i + 1, 0], vec[i:i + 1, 1], vec[i:i + 1, 2])[0]
        start = stop
    assert np.array_equal(y_c, y_py)
    timings = {}
    y_avr, _ = avr_control(build_avr_driver(folder), vec[:20_000], resets=[r for r in resets if r < 20_000],
                           timings=timings)
    assert np.array_equal(y_avr, y_c[:20_000])
    assert timings[MARK_TABLE].summary()["max"] <= 400
