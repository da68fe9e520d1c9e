"""``twsbr identify`` end to end: JSON document, model file, report, real logs recorded by others."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

REAL = Path("/work/shared/real-logs")
if not REAL.exists():
    REAL = Path(__file__).resolve().parents[1].parent / "shared" / "real-logs"


def _run(argv, capsys):
    """Run ``twsbr identify ...`` through the real entry point; returns (exit code, stdout, stderr)."""
    from twsbr.cli.main import main

    code = main(["identify", *[str(a) for a in argv]])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def bundled():
    from twsbr import datasets
    from twsbr.datasets.bundled import data_file

    return data_file("prbs"), data_file("validation"), datasets.load("prbs")[1]["robot"]


def test_json_document_model_file_and_report(bundled, tmp_path, capsys):
    log, val, truth = bundled
    known = f"m={truth.m},M={truth.M},R={truth.R},Jw={truth.Jw}"
    model, report = tmp_path / "model.json", tmp_path / "report.html"
    code, out, err = _run([log, "--known", known, "--validate", val, "-o", model, "--report", report, "--json"],
                          capsys)
    assert code == 0, err
    doc = json.loads(out)            # exactly one JSON document on stdout
    assert set(doc) >= {"params", "known", "nuisance", "linear", "blackbox", "fit", "whiteness", "warnings"}
    assert doc["known"]["m"] == pytest.approx(truth.m)
    for n in ("l", "Jc", "Ku", "mu1"):
        assert abs(doc["params"][n]["value"] / getattr(truth, n) - 1) < 0.05
    assert doc["fit"]["theta_k10"] >= 90
    saved = json.loads(model.read_text())
    assert saved["format"] == "twsbr.model" and saved["robot"]["m"] == pytest.approx(truth.m)
    assert report.read_text().count("data:image/png") >= 3
    # The tuner reads the file.
    from twsbr.tuning.modelfile import load_model as tuning_load

    tm = tuning_load(model)
    assert tm.params.l == pytest.approx(doc["params"]["l"]["value"])


def test_robot_file_and_fixed_parameters(bundled, tmp_path, capsys):
    log, _, truth = bundled
    robot = tmp_path / "robot.toml"
    robot.write_text(f'format = "twsbr.robot"\nversion = 1\n[robot]\nm = {truth.m}\nM = {truth.M}\nR = {truth.R}\n'
                     f"Jw = {truth.Jw}\n")
    code, out, err = _run([log, "--robot", robot, "--known", "mu0=0.13", "--no-blackbox", "--json"], capsys)
    assert code == 0, err
    doc = json.loads(out)
    assert doc["params"]["mu0"]["value"] == pytest.approx(0.13) and doc["params"]["mu0"].get("fixed")
    assert doc["blackbox"] is None


def test_bad_options_are_one_line_errors(bundled, capsys, tmp_path):
    log, _, _ = bundled
    code, _, err = _run([log, "--known", "mass=1"], capsys)
    assert code == 1 and "unknown parameter" in err and "\n" not in err.strip()
    code, _, err = _run([tmp_path / "missing.csv"], capsys)
    assert code == 1 and "no such file" in err


@pytest.mark.skipif(not (REAL / "elegoo-tumbller" / "log.csv").exists(), reason="real logs not available")
def test_elegoo_pure_pd_log_is_refused_as_pure_feedback(capsys):
    log = REAL / "elegoo-tumbller" / "log.csv"
    code, out, err = _run([log, "--columns", "theta=0,omega=1,u=2", "--units", "theta=deg,omega=deg/s",
                           "--rate", "200"], capsys)
    assert code == 1
    assert "fixed function of the measured outputs" in err and "twsbr log --excite" in err
    assert "Traceback" not in err


@pytest.mark.skipif(not (REAL / "elegoo-tumbller" / "log.csv").exists(), reason="real logs not available")
def test_degrees_without_units_option_are_diagnosed(capsys):
    log = REAL / "elegoo-tumbller" / "log_unquoted_first16000.csv"
    # The reader spots degrees by itself; forced to read them as radians, identify says what is wrong.
    code, _, err = _run([log, "--columns", "theta=angle,omega=gyro,u=pwm", "--units", "theta=rad,omega=rad/s",
                         "--rate", "200"], capsys)
    assert code == 1 and "degrees" in err and "--units theta=deg" in err


@pytest.mark.skipif(not (REAL / "k0nradg-hanging").exists(), reason="real logs not available")
def test_hanging_robot_black_box_only(tmp_path, capsys):
    logs = sorted((REAL / "k0nradg-hanging").glob("data_pack_*/ident_*.csv"))[:3]
    out_model = tmp_path / "hang.json"
    code, out, err = _run([*logs, "--columns", "t=timestamp,theta=angle,omega=angle_dt,u=pwm,x=pos,v=pos_dt",
                           "--units", "u=percent", "-o", out_model, "--report", tmp_path / "h.html", "--json"],
                          capsys)
    assert code == 0, err
    doc = json.loads(out)
    assert doc["orientation"] == "hanging"
    assert doc["params"] == {} and doc["linear"] is None
    assert any("upside down" in w for w in doc["warnings"])
    assert any("does not describe a robot hung upside down" in w for w in doc["warnings"])
    bb = doc["blackbox"]
    assert bb["order"] >= 2 and bb["dt"] == pytest.approx(0.0488, abs=0.003)
    # The pendulum about theta = pi is stable: every black-box pole inside the unit circle.
    assert max(abs(complex(*z)) for z in bb["poles"]) < 1.0 + 1e-9
    assert doc["fit"]["theta_k1"] > 50
    assert json.loads(out_model.read_text())["orientation"] == "hanging"
