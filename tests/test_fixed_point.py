"""The fixed-point program and the bit-exact core: constants, ranges, anti-windup, controllers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from twsbr.errors import FileFormatError, ParameterError
from twsbr.files import write_json
from twsbr.fuzzy import preset
from twsbr.fuzzy.controllers import FuzzyController, LutController
from twsbr.fuzzy.fixed_point import (
    OMEGA_LSB_RAD_S,
    THETA_LSB_RAD,
    FixedPointCore,
    FixedPointProgram,
    fixed_multiplier,
    load_program,
    quantize,
    save_program,
)
from twsbr.fuzzy.lut import compile_lut
from twsbr.plant import RobotParams
from twsbr.plant.control import Measurements
from twsbr.plant.scenario import Scenario
from twsbr.plant.simulate import simulate


@pytest.fixture(scope="module")
def pd_program():
    desc = preset("pd7x7").replace(Ki=300.0)
    lut, _ = compile_lut(desc, size=15, check_points=150)
    return desc, FixedPointProgram.from_description(desc, lut)


@pytest.fixture(scope="module")
def sugeno_program():
    desc = preset("sugeno7x7")
    lut, _ = compile_lut(desc, check_points=150)
    return desc, FixedPointProgram.from_description(desc, lut)


def test_fixed_multiplier():
    for c in (1e-5, 0.0768, 1.0, 55.2, 150.1, 3000.0):
        m, sh = fixed_multiplier(c)
        assert abs(m) <= 32767 and m / 2**sh == pytest.approx(c, rel=2**-14)
        assert 32768 * abs(m) + (1 << (sh - 1) if sh else 0) < 2**31
    assert fixed_multiplier(0.0) == (0, 0)
    assert fixed_multiplier(-2.5)[0] < 0
    with pytest.raises(ParameterError):
        fixed_multiplier(1e6)


def test_effective_gains_and_lsbs(pd_program):
    desc, prog = pd_program
    g = prog.effective_gains()
    assert g["Kp"] == pytest.approx(desc.Kp, rel=1e-4)
    assert g["Kd"] == pytest.approx(desc.Kd, rel=1e-4)
    assert g["Ki"] == pytest.approx(desc.Ki, rel=1e-4)
    assert g["Kv"] == pytest.approx(desc.speed.Kv, rel=1e-3)
    assert g["Kx"] == pytest.approx(desc.speed.Kx, rel=1e-4)
    assert g["alpha_speed"] == pytest.approx(desc.speed.alpha(desc.dt), abs=1 / 512)
    assert OMEGA_LSB_RAD_S == pytest.approx(math.radians(1 / 131))
    assert THETA_LSB_RAD == 1e-4


def test_lut_json_round_trip_and_refusals(tmp_path, pd_program):
    _, prog = pd_program
    path = tmp_path / "lut.json"
    save_program(path, prog)
    back = load_program(path)
    assert back == prog
    doc = json.loads(path.read_text())
    assert doc["format"] == "twsbr.lut"
    assert doc["c_constants"]["TWSBR_E_N"] == prog.lut.e.n == len(doc["lut"]["table"]) > 2
    doc["lsb"]["TWSBR_THETA_LSB_RAD"] = 2e-4
    write_json(tmp_path / "bad.json", "twsbr.lut", {k: v for k, v in doc.items() if k not in ("format", "version")})
    with pytest.raises(FileFormatError, match="THETA"):
        load_program(tmp_path / "bad.json")
    write_json(tmp_path / "c.json", "twsbr.controller", {"controller": {}})
    with pytest.raises(FileFormatError, match="lookup-table file"):
        load_program(tmp_path / "c.json")


@pytest.mark.parametrize("which", ["pd", "sugeno"])
def test_no_int32_overflow_on_extreme_inputs(which, pd_program, sugeno_program):
    _, prog = pd_program if which == "pd" else sugeno_program
    for diff in (False, True):
        p = prog
        if diff:
            desc = preset("pd7x7").replace(de_source="difference", Ki=50.0)
            p = FixedPointProgram.from_description(desc, prog.lut)
        core = FixedPointCore(p, check=True)
        core.reset(64)
        rng = np.random.default_rng(0)
        for k in range(3000):
            pick = rng.random(3)
            th = rng.choice([-32768, 32767], 64) if pick[0] < 0.3 else rng.integers(-32768, 32768, 64)
            om = rng.choice([-32768, 32767], 64) if pick[1] < 0.3 else rng.integers(-32768, 32768, 64)
            sp = rng.choice([-32768, 32767], 64) if pick[2] < 0.5 else rng.integers(-32768, 32768, 64)
            u = core.step(th, om, sp)
            assert np.all(np.abs(u) <= 255)
            assert np.all(np.abs(core.integ) <= p.i_max) and np.all(np.abs(core.pos) <= p.p_max)


def test_conditional_anti_windup_and_clamp(pd_program):
    desc, _ = pd_program
    lut = pd_program[1].lut
    for mode in ("conditional", "clamp"):
        prog = FixedPointProgram.from_description(desc.replace(anti_windup=mode, Ki=2000.0), lut)
        core = FixedPointCore(prog)
        core.reset(1)
        hist = []
        for _ in range(400):  # large tilt: the integral drives the output into saturation
            u = core.step([3000], [0], [0])
            hist.append((int(core.sat[0]), int(core.integ[0])))
        assert u[0] == 255
        first = next(k for k, (s, _) in enumerate(hist) if s == 1)  # first tick with ur > 255
        assert 0 < first < 50
        if mode == "conditional":
            # frozen from the tick after the saturation was seen
            assert hist[first][1] == (first + 1) * 3000 and all(h[1] == hist[first][1] for h in hist[first:])
        else:
            assert core.integ[0] == min(400 * 3000, prog.i_max)
        # integral term never exceeds the integral limit
        ui = ((core.integ * prog.ki_m) + (1 << (prog.ki_sh - 1))) >> prog.ki_sh
        assert np.all(np.abs(ui) <= prog.ui_max)


def _meas(theta, omega, speed, dt=0.005):
    b = len(theta)
    z = np.zeros(b)
    return Measurements(theta=np.asarray(theta, float), omega=np.asarray(omega, float),
                        speed=np.asarray(speed, float), x=z, accel_raw=np.zeros((b, 3), int),
                        gyro_raw=np.zeros((b, 3), int), enc=np.zeros(b, int), dt=dt)


def test_float_controller_matches_direct_formula():
    desc = preset("pd7x7").replace(Ki=80.0, integral_limit=50.0)
    ctl = FuzzyController(desc)
    ctl.reset(2)
    rng = np.random.default_rng(4)
    I = np.zeros(2)
    vf = np.zeros(2)
    pos = np.zeros(2)
    sat = np.zeros(2)
    a = desc.speed.alpha(0.005)
    for _ in range(300):
        th, om, sp = rng.normal(0, 0.05, 2), rng.normal(0, 1, 2), rng.normal(0, 0.3, 2)
        u = ctl.step(_meas(th, om, sp))
        skip = ((sat > 0) & (th > 0)) | ((sat < 0) & (th < 0))
        I = np.where(skip, I, np.clip(I + th * 0.005, -50 / 80, 50 / 80))
        vf += a * (sp - vf)
        pos = np.clip(pos + sp * 0.005, -255 / 60, 255 / 60)
        s = desc.pd_term(th, om) + 80 * I + np.clip(400 * vf + 60 * pos, -255, 255)
        sat = np.sign(s) * (np.abs(s) > 255)
        assert np.allclose(u, np.clip(s, -255, 255), atol=1e-9)


def test_lut_controller_quantizes_and_runs_the_core(sugeno_program):
    _, prog = sugeno_program
    ctl = LutController(prog)
    ctl.reset(3)
    core = FixedPointCore(prog)
    core.reset(3)
    rng = np.random.default_rng(5)
    for _ in range(100):
        th, om, sp = rng.normal(0, 0.1, 3), rng.normal(0, 2, 3), rng.normal(0, 0.5, 3)
        m = _meas(th, om, sp)
        u = ctl.step(m)
        ref = core.step(quantize(th, 1e-4), quantize(om, OMEGA_LSB_RAD_S), quantize(sp, 1e-3))
        assert np.array_equal(u, ref.astype(float))
    with pytest.raises(ParameterError, match="Hz"):
        ctl.step(_meas([0.0], [0.0], [0.0], dt=0.01))


@pytest.mark.parametrize("name", ["pd7x7", "sugeno7x7"])
def test_float_and_fixed_point_controllers_balance_the_robot_alike(name):
    desc = preset(name)
    lut, _ = compile_lut(desc, check_points=300)
    prog = FixedPointProgram.from_description(desc, lut)
    sc = [Scenario(tilt=0.08, seed=s) for s in range(3)]
    r_f = simulate(RobotParams(), FuzzyController(desc), duration=8.0, scenario=sc)
    r_q = simulate(RobotParams(), LutController(prog), duration=8.0, scenario=sc)
    assert not r_f.fell.any() and not r_q.fell.any()
    # the tilt recovers from 0.08 rad and the robot does not drive off
    for r in (r_f, r_q):
        assert np.abs(r.theta[:, -400:]).max() < 0.03 and np.abs(r.x).max() < 1.0
    # same transient to within a few counts on average over the first second
    assert np.abs(r_f.u[:, :200] - r_q.u[:, :200]).mean() < 4.0
