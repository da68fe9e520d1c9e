"""MATLAB .fis interchange: round trips, a hand-written toolbox file, and refusals."""

from __future__ import annotations

import numpy as np
import pytest

from twsbr.errors import FileFormatError, ParameterError
from twsbr.fuzzy import FIS, Rule
from twsbr.fuzzy.fis_format import format_fis, parse_fis, read_fis, write_fis
from twsbr.fuzzy.presets import pd7x7_fis, sugeno7x7_fis, symmetric_partition

MATLAB_TEXT = """\
[System]
Name='tipper'
Type='mamdani'
Version=2.0
NumInputs=2
NumOutputs=1
NumRules=4
AndMethod='prod'
OrMethod='max'
ImpMethod='min'
AggMethod='max'
DefuzzMethod='centroid'

[Input1]
Name='service'
Range=[0 10]
NumMFs=3
MF1='poor':'trimf',[-5 0 5]
MF2='good':'trimf',[0 5 10]
MF3='excellent':'trapmf',[5 10 15 20]

[Input2]
Name='food'
Range=[0,10]
NumMFs=2
MF1='rancid':'trapmf',[-Inf -Inf 1 6]
MF2='delicious':'trapmf',[4 9 Inf Inf]

[Output1]
Name='tip'
Range=[0 30]
NumMFs=3
MF1='cheap':'trimf',[0 5 10]
MF2='average':'trimf',[10 15 20]
MF3='generous':'trimf',[20 25 30]

[Rules]
1 1, 1 (1) : 2
2 0, 2 (1) : 1
3 2, 3 (0.5) : 1
-1 2, 2 (1) : 1
"""


def test_parse_toolbox_file_and_evaluate():
    fis = parse_fis(MATLAB_TEXT)
    assert fis.kind == "mamdani" and fis.and_method == "prod"
    assert [s.kind for s in fis.inputs[1].sets] == ["lshoulder", "rshoulder"]
    r = fis.rules
    assert r[0].connective == "or" and r[1].inputs == (1, None) and r[2].weight == 0.5 and r[3].negate == (True, False)
    u = fis.evaluate([2.0, 5.0, 9.0], [3.0, 5.0, 8.0])
    assert np.all((u > 0) & (u < 30)) and u[2] > u[0]


@pytest.mark.parametrize("fis", [pd7x7_fis(), sugeno7x7_fis(), pd7x7_fis(5, and_method="prod", implication="prod",
                                                                          defuzz="bisector"),
                                 sugeno7x7_fis(5, and_method="min").replace(defuzz="wtsum")])
def test_round_trip_is_exact(tmp_path, fis):
    path = tmp_path / "x.fis"
    write_fis(path, fis)
    back = read_fis(path)
    assert back == fis
    assert format_fis(back) == path.read_text()
    x = np.random.default_rng(0).uniform(-1, 1, (2, 100))
    assert np.array_equal(back.evaluate(*x), fis.evaluate(*x))


def test_round_trip_of_a_toolbox_file():
    fis = parse_fis(MATLAB_TEXT)
    again = parse_fis(format_fis(fis))
    assert again == fis


def test_rules_with_dont_care_negation_or_round_trip():
    v = symmetric_partition("e", 3)
    rules = (Rule((0, None), 0, weight=0.25), Rule((None, 2), 2, connective="or"), Rule((1, 1), 1, negate=(True, True)))
    fis = FIS("m", "mamdani", (v, symmetric_partition("de", 3)), symmetric_partition("u", 3), rules)
    assert parse_fis(format_fis(fis)) == fis


@pytest.mark.parametrize("text,error,match", [
    ("hello", FileFormatError, "before the first"),
    ("[Input1]\nName='a'\n", FileFormatError, "no \\[System\\]"),
    (MATLAB_TEXT.replace("'trimf',[-5 0 5]", "'gaussmf',[1 0]"), FileFormatError, "unsupported membership"),
    (MATLAB_TEXT.replace("[-5 0 5]", "[5 0 -5]"), ParameterError, "not in order"),
    (MATLAB_TEXT.replace("3 2, 3 (0.5) : 1", "4 2, 3 (0.5) : 1"), ParameterError, "out of range"),
    (MATLAB_TEXT.replace("NumRules=4", "NumRules=5"), FileFormatError, "NumRules"),
    (MATLAB_TEXT.replace("Type='mamdani'", "Type='tsk'"), FileFormatError, "not supported"),
    (MATLAB_TEXT.replace("NumInputs=2", "NumInputs=3"), FileFormatError, "2-input"),
    (MATLAB_TEXT.replace("AggMethod='max'", "AggMethod='sum'"), ParameterError, "aggregation"),
])
def test_refusals(text, error, match):
    with pytest.raises(error, match=match):
        parse_fis(text)


def test_linear_sugeno_refused():
    text = format_fis(sugeno7x7_fis(3)).replace("'constant',[-1]", "'linear',[1 2 3]")
    with pytest.raises(FileFormatError, match="zero-order"):
        parse_fis(text)


def test_missing_file(tmp_path):
    with pytest.raises(FileFormatError, match="no such file"):
        read_fis(tmp_path / "nope.fis")
