"""``twsbr model`` and ``twsbr simulate``: one JSON document, numbers consistent with the library and docs."""

import argparse
import json

import numpy as np
import pytest

from twsbr.cli import model as model_cmd
from twsbr.cli import simulate as sim_cmd
from twsbr.errors import TwsbrError
from twsbr.plant import RobotParams, linearize, save_robot


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _run(module, argv, capsys):
    """Run a command module as twsbr.cli.main does; return (exit code, stdout, stderr)."""
    parser = _Parser(prog="twsbr")
    module.add_arguments(parser)
    try:
        args = parser.parse_args(argv)
        try:
            code = module.run(args)
        except (TwsbrError, OSError, ValueError) as exc:
            print(f"twsbr: error: {exc}", file=__import__("sys").stderr)
            code = 1
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_model_json_is_one_document_matching_linearize(capsys):
    code, out, _ = _run(model_cmd, ["--json", "--set", "m=0.8", "--set", "Ku=3e-3,l=0.025", "--rate", "100"], capsys)
    assert code == 0
    doc = json.loads(out)  # exactly one document
    p = RobotParams(m=0.8, Ku=3e-3, l=0.025)
    lm = linearize(p, rate=100)
    assert doc["robot"] == p.to_dict()
    assert doc["state"] == ["x", "theta", "v", "omega"]
    np.testing.assert_allclose(doc["Ac"], lm.Ac)
    np.testing.assert_allclose(doc["Bc"], lm.Bc)
    np.testing.assert_allclose(doc["A"], lm.A)
    np.testing.assert_allclose(doc["B"], lm.B)
    assert doc["dt"] == 0.01 and doc["unstable_poles"] == 1
    assert sorted(np.array(doc["poles"])[:, 0]) == pytest.approx(sorted(lm.poles.real))


def test_model_reads_robot_file_and_prints_table(tmp_path, capsys):
    path = tmp_path / "robot.toml"
    save_robot(path, RobotParams(m=0.9))
    code, out, _ = _run(model_cmd, ["--robot", str(path)], capsys)
    assert code == 0
    assert "0.9" in out and "Open-loop poles" in out and "(unstable)" in out


@pytest.mark.parametrize("argv", [["--set", "wheels=3"], ["--set", "m=abc"], ["--set", "m"], ["--set", "m=-1"],
                                  ["--robot", "/nonexistent/robot.toml"], ["--rate", "0"]])
def test_model_bad_input_is_one_line_exit_1(argv, capsys):
    code, out, err = _run(model_cmd, argv, capsys)
    assert code == 1 and out == ""
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_model_usage_error_exits_2(capsys):
    code, _, err = _run(model_cmd, ["--rate", "fast"], capsys)
    assert code == 2


def test_simulate_json_reports_each_baseline_honestly(tmp_path, capsys):
    png = tmp_path / "sim.png"
    code, out, _ = _run(sim_cmd, ["--json", "--duration", "8", "--tilt", "0.1", "--seed", "1",
                                  "--plot", str(png)], capsys)
    assert code == 0
    doc = json.loads(out)
    res = {r["controller"]: r for r in doc["results"]}
    assert set(res) == {"pid", "leadlag", "lqr", "pd"}
    assert res["lqr"]["stabilises"] and res["pd"]["stabilises"]
    assert not res["pid"]["stabilises"] and res["pid"]["metrics"]["fell"]
    assert not res["leadlag"]["stabilises"] and res["leadlag"]["metrics"]["fell"]
    assert res["lqr"]["metrics"]["settling_time"] < 2.0
    assert res["pid"]["metrics"]["settling_time"] is None  # inf -> null in JSON
    assert "degrees" in res["pid"]["interpretation"]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_simulate_added_mass_push_and_text(capsys):
    code, out, _ = _run(sim_cmd, ["--controller", "lqr", "--added-mass", "0.2", "--push", "0.5@2",
                                  "--duration", "5", "--json"], capsys)
    assert code == 0
    doc = json.loads(out)
    assert doc["robot"]["m"] == pytest.approx(0.95) and doc["nominal_robot"]["m"] == 0.75
    assert doc["scenario"]["push_omega"] == 0.5 and doc["scenario"]["push_time"] == 2.0
    assert doc["results"][0]["stabilises"]
    code, out, _ = _run(sim_cmd, ["--controller", "pd,lqr", "--duration", "3"], capsys)
    assert code == 0 and "verdict" in out and out.count("stabilises") == 2


@pytest.mark.parametrize("argv", [["--controller", "fuzzy"], ["--push", "x@1"], ["--duration", "-1"],
                                  ["--tilt", "3"], ["--added-mass", "-0.1"], ["--set", "Ku=0"]])
def test_simulate_bad_input_is_one_line_exit_1(argv, capsys):
    code, out, err = _run(sim_cmd, argv + ["--duration", "0.1"] if "--duration" not in argv else argv, capsys)
    assert code == 1 and out == ""
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
