"""`twsbr fuzzy` and `twsbr lut` end to end: outputs, --json, one-line errors, no partial files."""

from __future__ import annotations

import importlib
import json

import pytest

from twsbr.files import write_json
from twsbr.fuzzy import load_controller, preset
from twsbr.fuzzy.fis_format import read_fis


def _cli(argv):
    """Run the real `twsbr` entry point when every command module exists, else a parser with ours."""
    cli_main = importlib.import_module("twsbr.cli.main")

    try:
        for name in cli_main.COMMANDS.values():
            importlib.import_module(f"twsbr.cli.{name}")
    except ImportError:
        pass
    else:
        return cli_main.main(argv)
    from twsbr.errors import TwsbrError

    parser = cli_main._Parser(prog="twsbr")
    sub = parser.add_subparsers(dest="command", parser_class=cli_main._Parser)
    for name in ("fuzzy", "lut"):
        mod = importlib.import_module(f"twsbr.cli.{name}")
        p = sub.add_parser(name, help=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    args = parser.parse_args(argv)
    try:
        return int(args._run(args) or 0)
    except (TwsbrError, OSError, ValueError) as exc:
        import sys

        print(f"twsbr {args.command}: error: {exc}", file=sys.stderr)
        return 1


def test_new_show_export_import(tmp_path, capsys):
    c = tmp_path / "c.json"
    assert _cli(["fuzzy", "new", "--preset", "paper", "-o", str(c)]) == 0
    assert load_controller(c) == preset("paper")
    assert "wrote" in capsys.readouterr().out
    assert _cli(["fuzzy", "new", "--preset", "pd7x7", "--set", "Kp=800,Kv=300", "-o", str(c), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["controller"]["Kp"] == 800 and doc["controller"]["speed"]["Kv"] == 300
    assert _cli(["fuzzy", "show", str(c)]) == 0
    out = capsys.readouterr().out
    assert "rule table" in out and "Kp = 800" in out and "PB" in out
    assert _cli(["fuzzy", "show", str(c), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["rule_table"][3][3] == 3 and doc["Kp"] == 800
    fis = tmp_path / "x.fis"
    assert _cli(["fuzzy", "export", str(c), "--format", "fis", "-o", str(fis)]) == 0
    assert read_fis(fis) == load_controller(c).fis
    c2 = tmp_path / "c2.json"
    assert _cli(["fuzzy", "import", str(fis), "--gains", "pd7x7", "-o", str(c2)]) == 0
    d2 = load_controller(c2)
    assert d2.fis == load_controller(c).fis and d2.Kp == preset("pd7x7").Kp


def test_plot(tmp_path):
    c = tmp_path / "c.json"
    _cli(["fuzzy", "new", "--preset", "sugeno7x7", "-o", str(c)])
    lut = tmp_path / "lut.json"
    assert _cli(["lut", str(c), "-o", str(lut)]) == 0
    png = tmp_path / "f.png"
    assert _cli(["fuzzy", "plot", str(c), "--lut", str(lut), "-o", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_lut_json_sugeno_exact(tmp_path, capsys):
    c = tmp_path / "c.json"
    _cli(["fuzzy", "new", "--preset", "sugeno7x7", "-o", str(c)])
    capsys.readouterr()
    lut = tmp_path / "lut.json"
    heat = tmp_path / "heat.png"
    assert _cli(["lut", str(c), "-o", str(lut), "--json", "--plot", str(heat)]) == 0
    doc = json.loads(capsys.readouterr().out)
    # the exact table at the MF vertices, with the cells at the origin halved (the origin refinement)
    assert doc["exact"] and doc["met"] and doc["shape"] == [13, 13] and doc["max_error_lsb"] <= 1.0
    assert doc["origin_step"] == 1 / 16
    assert heat.exists()
    saved = json.loads(lut.read_text())
    assert saved["format"] == "twsbr.lut"
    assert saved["lut"]["axes"][0]["breakpoints"] == [-16383, -10922, -5461, -2730, -1365, -682, 0, 682, 1365, 2730,
                                                      5461, 10922, 16383]
    assert _cli(["lut", str(c), "-o", str(lut), "--json", "--origin-step", "0"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["shape"] == [7, 7] and doc["origin_step"] == 0
    assert json.loads(lut.read_text())["lut"]["axes"][0]["breakpoints"] == [-16383, -10922, -5461, 0, 5461, 10922,
                                                                            16383]


@pytest.mark.slow
def test_lut_json_mamdani_target(tmp_path, capsys):
    c = tmp_path / "c.json"
    _cli(["fuzzy", "new", "--preset", "pd7x7", "-o", str(c)])
    capsys.readouterr()
    lut = tmp_path / "lut.json"
    assert _cli(["lut", str(c), "--max-error", "0.01", "--budget", "8192", "-o", str(lut), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["met"] and doc["max_error"] <= 0.01 and doc["bytes"] <= 8192 and not doc["exact"]


def test_lut_target_missed_writes_nothing(tmp_path, capsys):
    c = tmp_path / "c.json"
    _cli(["fuzzy", "new", "--preset", "pd7x7", "-o", str(c)])
    lut = tmp_path / "lut.json"
    rc = _cli(["lut", str(c), "--grid", "uniform", "--budget", "400", "--max-error", "0.001", "-o", str(lut)])
    err = capsys.readouterr().err
    assert rc == 1 and not lut.exists() and "cannot meet" in err


@pytest.mark.parametrize("mutate", [
    lambda d: d["fis"]["inputs"][0]["sets"][2].__setitem__("params", [0.1, -0.5, 0.0]),  # unordered
    lambda d: d["fis"]["rule_table"][0].__setitem__(0, -1),                             # index out of range
    lambda d: d["fis"]["inputs"][0]["sets"].__setitem__(3, {"name": "ZE", "kind": "tri",
                                                             "params": [0.4, 0.5, 0.6]}),  # gap at 0
])
def test_bad_descriptions_one_line_error_no_output(tmp_path, capsys, mutate):
    doc = preset("pd7x7").to_dict()
    mutate(doc)
    bad = tmp_path / "bad.json"
    write_json(bad, "twsbr.controller", {"controller": doc})
    for argv in (["lut", str(bad), "-o", str(tmp_path / "lut.json")],
                 ["fuzzy", "export", str(bad), "-o", str(tmp_path / "x.fis")],
                 ["fuzzy", "show", str(bad)]):
        assert _cli(argv) == 1
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "error" in err and "Traceback" not in err
    assert not (tmp_path / "lut.json").exists() and not (tmp_path / "x.fis").exists()


def test_wrong_kind_and_bad_fis(tmp_path, capsys):
    m = tmp_path / "model.json"
    write_json(m, "twsbr.model", {"a": 1})
    assert _cli(["lut", str(m), "-o", str(tmp_path / "l.json")]) == 1
    assert "controller file" in capsys.readouterr().err
    f = tmp_path / "x.fis"
    f.write_text("[System]\nType='mamdani'\nNumInputs=1\nNumOutputs=1\n")
    assert _cli(["fuzzy", "import", str(f), "-o", str(tmp_path / "c.json")]) == 1
    assert not (tmp_path / "c.json").exists()
    assert capsys.readouterr().err.count("\n") == 1
    assert _cli(["fuzzy", "new", "--preset", "pd7x7", "--set", "Kq=3", "-o", str(tmp_path / "c.json")]) == 1
    assert not (tmp_path / "c.json").exists()


def test_usage_error_exits_2():
    with pytest.raises(SystemExit) as exc:
        _cli(["fuzzy", "new", "--preset", "nonsense", "-o", "x.json"])
    assert exc.value.code == 2

