"""Every command takes the previous command's file and refuses anything else, with one line."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from twsbr.cli.main import main
from twsbr.datasets.bundled import data_file


def run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def controller(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("files") / "controller.json"
    code, _, err = run(["fuzzy", "new", "--preset", "pd7x7", "-o", str(path)])
    assert code == 0, err
    return path


def _one_line_error(code, out, err, *needles):
    assert code == 1
    assert "Traceback" not in err
    errors = [ln for ln in err.splitlines() if ": error: " in ln]
    assert len(errors) == 1, err
    assert err.strip().splitlines()[-1] == errors[0]
    for n in needles:
        assert n in errors[0], errors[0]


def test_firmware_refuses_a_model_file(tmp_path, controller):
    model = tmp_path / "model.json"
    model.write_text(json.dumps({"format": "twsbr.model", "version": 1, "params": {}}))
    _one_line_error(*run(["firmware", str(model), "-o", str(tmp_path / "fw")]), "twsbr.model")
    assert not (tmp_path / "fw").exists() or not any((tmp_path / "fw").rglob("*.ino"))


def test_identify_refuses_a_controller_file(tmp_path, controller):
    _one_line_error(*run(["identify", str(controller), "-o", str(tmp_path / "m.json")]))
    assert not (tmp_path / "m.json").exists()


def test_tune_refuses_a_controller_file(tmp_path, controller):
    _one_line_error(*run(["tune", str(controller), "-o", str(tmp_path / "c.json")]), "controller file")
    assert not (tmp_path / "c.json").exists()


def test_lut_refuses_a_log(tmp_path):
    _one_line_error(*run(["lut", str(data_file("prbs")), "-o", str(tmp_path / "lut.json")]))
    assert not (tmp_path / "lut.json").exists()


def test_a_file_from_a_newer_version_is_refused(tmp_path, controller):
    doc = json.loads(controller.read_text())
    doc["version"] = 99
    newer = tmp_path / "newer.json"
    newer.write_text(json.dumps(doc))
    _one_line_error(*run(["lut", str(newer), "-o", str(tmp_path / "lut.json")]), "newer")
    assert not (tmp_path / "lut.json").exists()


def test_every_file_carries_a_format_version(tmp_path, controller):
    doc = json.loads(controller.read_text())
    assert doc["format"] == "twsbr.controller" and doc["version"] == 1
    code, _, err = run(["lut", str(controller), "-o", str(tmp_path / "lut.json")])
    assert code == 0, err
    lut = json.loads((tmp_path / "lut.json").read_text())
    assert lut["format"] == "twsbr.lut" and lut["version"] == 1


def test_report_refuses_a_folder_without_a_model(tmp_path):
    _one_line_error(*run(["report", str(tmp_path)]), "model.json")


def test_tune_refuses_a_model_of_a_hanging_robot(tmp_path):
    hanging = tmp_path / "hanging.json"
    hanging.write_text(json.dumps({"format": "twsbr.model", "version": 1, "params": {}, "orientation": "hanging",
                                   "known": {"m": 0.75, "M": 0.08, "R": 0.035, "Jw": 4.9e-5}}))
    _one_line_error(*run(["tune", str(hanging), "-o", str(tmp_path / "c.json")]), "hanging")
    assert not (tmp_path / "c.json").exists()
