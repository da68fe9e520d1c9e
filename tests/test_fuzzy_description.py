"""Controller descriptions: validation, files, presets, the tuner's parameter space."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from twsbr.errors import FileFormatError, ParameterError
from twsbr.files import write_json
from twsbr.fuzzy import ControllerDescription, load_controller, preset, save_controller
from twsbr.fuzzy.params import ParameterSpace, monotone_odd_table, peaks_to_z, z_to_peaks
from twsbr.fuzzy.presets import PRESETS, diagonal_table, pd7x7_fis, symmetric_partition


@pytest.mark.parametrize("name", PRESETS)
def test_presets_round_trip_through_files(tmp_path, name):
    desc = preset(name)
    save_controller(tmp_path / "c.json", desc)
    back = load_controller(tmp_path / "c.json")
    assert back == desc
    doc = json.loads((tmp_path / "c.json").read_text())
    assert doc["format"] == "twsbr.controller" and doc["version"] == 1


def test_paper_preset_units():
    d = preset("paper")
    deg = 180 / math.pi
    assert (d.Kp, d.Kd, d.Ki, d.Ku) == pytest.approx((150 * deg, deg, 1.5 * deg, 1.0))
    assert not d.speed.enabled and d.de_source == "gyro" and d.full_scale == 255
    # the tilt input saturates at 255/150 degrees
    xe, _ = d.scale_inputs(math.radians(255 / 150), 0.0)
    assert float(xe) == pytest.approx(1.0)


def test_structure_without_speed_path_is_the_papers():
    d = preset("paper")
    rng = np.random.default_rng(0)
    e, de = rng.uniform(-0.05, 0.05, 100), rng.uniform(-2, 2, 100)
    expect = d.Ku * 255 * d.fis.evaluate(np.clip(d.Kp * e / 255, -1, 1), np.clip(d.Kd * de / 255, -1, 1))
    assert np.allclose(d.pd_term(e, de), expect, rtol=0, atol=1e-12)


def _bad_payload(mutate):
    doc = preset("pd7x7").to_dict()
    mutate(doc)
    return doc


@pytest.mark.parametrize("mutate,match", [
    (lambda d: d["fis"]["inputs"][0]["sets"][3].__setitem__("params", [0.3, 0.0, -0.3]), "not in order"),
    (lambda d: d["fis"]["rule_table"][2].__setitem__(4, 9), "out of range"),
    (lambda d: d["fis"]["inputs"][1]["sets"].__setitem__(0, {"name": "NB", "kind": "tri",
                                                               "params": [-0.9, -0.8, -0.6]}), "not covered"),
    (lambda d: d.__setitem__("Kp", -1.0), "Kp must be >= 0"),
    (lambda d: d.__setitem__("Ku", 0.0), "Ku must be > 0"),
    (lambda d: d.__setitem__("de_source", "camera"), "de_source"),
    (lambda d: d.__setitem__("bogus", 1), "unknown key"),
    (lambda d: d["speed"].__setitem__("limit", 300), "limit"),
])
def test_invalid_descriptions_are_refused(tmp_path, mutate, match):
    write_json(tmp_path / "c.json", "twsbr.controller", {"controller": _bad_payload(mutate)})
    with pytest.raises(ParameterError, match=match):
        load_controller(tmp_path / "c.json")


def test_wrong_file_kind(tmp_path):
    write_json(tmp_path / "m.json", "twsbr.model", {"x": 1})
    with pytest.raises(FileFormatError, match="controller file"):
        load_controller(tmp_path / "m.json")


def test_diagonal_table_is_monotone_and_odd():
    for n in (3, 5, 7, 9):
        t = diagonal_table(n, n, n) - (n - 1) // 2
        assert np.all(np.diff(t, axis=0) >= 0) and np.all(np.diff(t, axis=1) >= 0)
        assert np.array_equal(t, -t[::-1, ::-1])
    t = diagonal_table(5, 7, 9)
    assert t.shape == (5, 7) and t.min() == 0 and t.max() == 8


def test_peak_parameterisation_always_valid():
    rng = np.random.default_rng(0)
    for _ in range(200):
        z = rng.normal(0, 3, 3)
        p = z_to_peaks(z, 1.0)
        assert np.all(np.diff(np.concatenate([[0], p])) > 0) and p[-1] == 1.0
        assert np.allclose(peaks_to_z(p), z)
        assert symmetric_partition("x", 9, peaks=p).is_ruspini()


def test_parameter_space_round_trip_and_validity():
    base = preset("pd7x7")
    space = ParameterSpace(base, gains=("Kp", "Kd", "Ki", "Ku", "Kv", "Kx", "tau"), mfs=("e", "de", "u"), rules=True)
    x = space.to_vector()
    assert space.size == len(x) == 7 + 3 * 2 + 24
    assert space.from_vector(x) == base
    lo, hi = space.bounds()
    rng = np.random.default_rng(1)
    for _ in range(50):
        d = space.from_vector(rng.uniform(lo, hi))
        t = d.fis.rule_table() - 3
        assert np.all(np.diff(t, axis=0) >= 0) and np.all(np.diff(t, axis=1) >= 0)
        assert np.array_equal(t, -t[::-1, ::-1])
        for v in d.fis.inputs + (d.fis.output,):
            assert v.is_ruspini()
    with pytest.raises(ParameterError):
        space.from_vector(x[:-1])


def test_parameter_space_sugeno_values():
    base = preset("sugeno7x7")
    space = ParameterSpace(base, gains=("Kp",), rules=True)
    x = space.to_vector()
    d = space.from_vector(x)
    pts = np.random.default_rng(2).uniform(-1, 1, (2, 200))
    assert np.allclose(d.fis.evaluate(*pts), base.fis.evaluate(*pts), atol=1e-15)
    x2 = x.copy()
    x2[-1] = 0.3  # the corner: projection keeps the table monotone and odd
    t = np.asarray(space.from_vector(x2).fis.output.values)[space.from_vector(x2).fis.rule_table()]
    assert np.all(np.diff(t, axis=0) >= -1e-15) and np.allclose(t, -t[::-1, ::-1])
    with pytest.raises(ParameterError, match="Sugeno output"):
        ParameterSpace(base, mfs=("u",))


def test_monotone_odd_projection_is_idempotent():
    rng = np.random.default_rng(3)
    t = monotone_odd_table(rng.normal(size=(7, 7)))
    assert np.allclose(monotone_odd_table(t), t)


def test_replace_validates():
    d = preset("pd7x7")
    assert d.replace(speed={"Kv": 10.0}).speed.Kv == 10.0
    with pytest.raises(ParameterError):
        d.replace(Kd=float("nan"))
    with pytest.raises(ParameterError):
        ControllerDescription(fis=pd7x7_fis(), Kp=1.0, Kd=1.0, anti_windup="none")
