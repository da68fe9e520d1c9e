"""Bit-exactness of the firmware's C code: host build vs the Python references, AVR build vs host build.

- ``twsbr_control_step`` (table FLC of docs/fixed_point.md) vs
  :class:`twsbr.fuzzy.fixed_point.FixedPointCore` on >= 100,000 random and
  edge-case inputs and along a closed-loop trajectory of the Python simulator;
- the same control step compiled with avr-gcc and run in simavr, with its
  exact cycle counts (table path <= 400 cycles, >= 250x eFLL's 107,800);
- ``twsbr_app_step`` (calibration, filter, safety, excitation) vs
  :class:`twsbr.firmware.twin.AppTwin`, on the PC and on the AVR.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from twsbr.datasets.excitation import chirp, multisine, prbs
from twsbr.firmware.build import build_avr_driver, build_host
from twsbr.firmware.core import BaselineCore
from twsbr.firmware.generate import FirmwareConfig, atan_table, write_sketch
from twsbr.firmware.testing import preset_core, toolchain_or_fail
from twsbr.firmware.twin import ATAN_TABLE, AppTwin, TickIn, atan2_u
from twsbr.firmware.verify import (MARK_SCALED_TABLE, MARK_TABLE, avr_app, avr_control, edge_vectors, host_app,
                                   host_control)

EFLL_CYCLES = 107_800


@pytest.fixture(scope="module")
def toolchain():
    return toolchain_or_fail(pytest)


def _sketch(tmp_path_factory, core, name, **cfg):
    folder = write_sketch(tmp_path_factory.mktemp(name), core, FirmwareConfig(name=name, **cfg))
    return folder, build_host(folder), build_avr_driver(folder)


@pytest.fixture(scope="module", params=["paper", "sugeno7x7"])
def lut_sketch(request, toolchain, tmp_path_factory):
    core = preset_core(request.param)
    folder, exe, elf = _sketch(tmp_path_factory, core, f"twsbr_{request.param}")
    return request.param, core, exe, elf


def _reference(core, vectors, resets):
    ref = core.reference()
    ref.reset()
    out = np.empty(len(vectors), dtype=np.int64)
    rs = set(resets)
    fp = ref.core
    # vectorized per segment between resets (the reference is batched over controllers, not time)
    start = 0
    for stop in sorted(rs | {len(vectors)}):
        fp.reset(1)
        for i in range(start, stop):
            out[i] = fp.step(vectors[i:i + 1, 0], vectors[i:i + 1, 1], vectors[i:i + 1, 2])[0]
        start = stop
    return out


def test_host_core_matches_python_reference(lut_sketch):
    name, core, exe, _ = lut_sketch
    v, resets = edge_vectors(core.program, 100_000, seed=1)
    assert len(v) >= 100_000
    y_c = host_control(exe, v, resets=resets)
    y_py = _reference(core, v, resets)
    bad = np.nonzero(y_c != y_py)[0]
    assert bad.size == 0, f"{name}: {bad.size} mismatches, first at {bad[:5]}: {v[bad[:5]]} C={y_c[bad[:5]]} py={y_py[bad[:5]]}"
    # the vectors do reach saturation and both signs
    assert (y_py == 255).any() and (y_py == -255).any() and (np.abs(y_py) < 255).mean() > 0.2


def test_host_core_matches_closed_loop_trajectory(lut_sketch):
    name, core, exe, _ = lut_sketch
    from twsbr.fuzzy.controllers import LutController
    from twsbr.fuzzy.fixed_point import OMEGA_LSB_RAD_S, SPEED_LSB_M_S, THETA_LSB_RAD, quantize
    from twsbr.plant import RobotParams, SensorConfig
    from twsbr.plant.scenario import Scenario
    from twsbr.plant.simulate import simulate

    res = simulate(RobotParams(), LutController(core.program), scenario=Scenario(tilt=0.15, seed=4),
                   sensors=SensorConfig(), duration=5.0)
    v = np.column_stack([quantize(res.theta[0], THETA_LSB_RAD), quantize(res.omega[0], OMEGA_LSB_RAD_S),
                         quantize(res.speed[0], SPEED_LSB_M_S)])
    y_c = host_control(exe, v)
    # after a fall the simulator cuts the motors (u = 0): compare up to it
    n = len(v) if np.isnan(res.fall_time[0]) else int(round(res.fall_time[0] * 200))
    assert n > 200
    assert np.array_equal(y_c[:n], res.u[0][:n]), name
    assert np.abs(res.u[0]).max() > 20  # the trajectory exercises the controller


def test_avr_build_matches_host_and_cycle_counts(lut_sketch):
    name, core, exe, elf = lut_sketch
    v, resets = edge_vectors(core.program, 24_000, seed=2)
    y_host = host_control(exe, v, resets=resets)
    timings = {}
    y_avr, step = avr_control(elf, v, resets=resets, timings=timings)
    assert np.array_equal(y_avr, y_host)
    table = timings[MARK_TABLE].summary()
    scaled = timings[MARK_SCALED_TABLE].summary()
    st = step.summary()
    print(f"\n{name}: table path {table}, scaling+table {scaled}, control step {st}; "
          f"ratio vs eFLL {EFLL_CYCLES / table['max']:.0f}x (worst case)")
    assert table["calls"] == len(v)
    assert table["max"] <= 400, table
    assert EFLL_CYCLES / table["max"] >= 250
    assert st["max"] < 16000 // 4


def test_baseline_core_host_avr_python(toolchain, tmp_path_factory):
    core = BaselineCore()
    folder, exe, elf = _sketch(tmp_path_factory, core, "twsbr_ident", excitation="prbs:amp=40,hold=4,seed=1,order=10")
    rng = np.random.default_rng(3)
    v = np.concatenate([rng.integers(-32768, 32768, (40_000, 3)), rng.integers(-2000, 2001, (60_000, 3))])
    resets = [0, 40_000, 70_000]
    y_c = host_control(exe, v, resets=resets)
    ref = core.reference()
    y_py = np.empty(len(v), dtype=np.int64)
    for i in range(len(v)):
        if i in resets:
            ref.reset()
        y_py[i] = ref.step(*v[i])
    assert np.array_equal(y_c, y_py)
    y_avr, _ = avr_control(elf, v[:5000], resets=[0])
    assert np.array_equal(y_avr, y_c[:5000])


# -- the per-tick arithmetic ---------------------------------------------------------------------

def _raw(theta, omega=0.0, rng=None, bias=0):
    g = 16384 * 9.81 / 9.80665
    n = rng.normal(0, 60, 2) if rng is not None else (0, 0)
    ay = int(np.clip(round(g * math.sin(theta) + n[0]), -32768, 32767))
    az = int(np.clip(round(g * math.cos(theta) + n[1]), -32768, 32767))
    gx = int(np.clip(round(math.degrees(omega) * 131 + bias + (rng.normal(0, 7) if rng is not None else 0)),
                     -32768, 32767))
    return (int(rng.integers(-50, 50)) if rng is not None else 0, ay, az), (gx, 3, -2)


def _scenario_ticks(cfg, seed=0):
    """Calibration, balancing, sensor faults, a fall past 45 deg, held upright, re-armed; START midway."""
    rng = np.random.default_rng(seed)
    ticks = []
    for _ in range(cfg.calib_samples):
        acc, gyro = _raw(0.05, 0.0, rng, bias=120)
        ticks.append(TickIn(acc=acc, gyro=gyro))
    th, om, enc = 0.05, 0.0, 0
    for k in range(1500):
        if k == 100:
            ticks.append("start")
        if k < 600:
            om += rng.normal(0, 0.05) - 2.0 * th * 0.005 - 0.2 * om * 0.005
        elif k < 700:
            om += 0.08  # falling
        else:
            th, om = 0.01 * math.sin(k / 50), 0.0  # held upright and still
        th += om * 0.005
        enc += int(rng.integers(-3, 4))
        acc, gyro = _raw(th, om, rng, bias=120)
        t = TickIn(acc=acc, gyro=gyro, enc_l=enc, enc_r=enc + int(rng.integers(-1, 2)))
        if 300 <= k < 310:
            t.imu_ok, t.imu_status = 0, 2  # address NACK
        if 400 <= k < 404:
            t.acc = (0, 0, 0)  # reset IMU, reads zero
        if k in (450, 451):
            t.overrun = 1
        ticks.append(t)
    return ticks


def _twin_outputs(cfg, core, ticks):
    tw = AppTwin(cfg, core)
    out = []
    for t in ticks:
        if t == "start":
            tw.start()
            continue
        out.append(tw.step(t))
    return out


@pytest.mark.parametrize("exc", ["prbs:amp=40,hold=4,seed=1,order=10", "chirp:amp=30,fmin=0.2,fmax=10,period=5",
                                 "multisine:amp=40,fmin=0.1,fmax=15,period=10"])
def test_app_host_matches_twin(toolchain, tmp_path_factory, exc):
    core = preset_core("sugeno7x7")
    cfg = FirmwareConfig(name="twsbr_app", excitation=exc)
    folder = write_sketch(tmp_path_factory.mktemp("app"), core, cfg)
    exe = build_host(folder)
    ticks = _scenario_ticks(cfg)
    got = host_app(exe, ticks)
    want = _twin_outputs(cfg, core, ticks)
    assert len(got) == len(want)
    for k, (g, w) in enumerate(zip(got, want)):
        assert g.astuple() == w.astuple(), f"tick {k}: C {g} twin {w}"
    flags = np.array([o.flags for o in want])
    codes = {c for o in want for c, _ in o.events}
    # the scenario exercises every path: calibration cut, faults, fall, re-arm, saturation, overrun
    assert {1, 2, 3, 6, 7} <= codes, codes
    assert (flags & 0x20).any() and (flags & 0x04).any() and (flags & 0x02).any()


def test_app_avr_matches_host(toolchain, tmp_path_factory):
    core = preset_core("sugeno7x7")
    cfg = FirmwareConfig(name="twsbr_app", excitation="prbs:amp=40,hold=4,seed=1,order=10")
    folder = write_sketch(tmp_path_factory.mktemp("appavr"), core, cfg)
    ticks = _scenario_ticks(cfg, seed=5)[:900]
    got_host = host_app(build_host(folder), ticks)
    got_avr, timing = avr_app(build_avr_driver(folder), ticks)
    assert [o.astuple() for o in got_avr] == [o.astuple() for o in got_host]
    print(f"\ntwsbr_app_step on the AVR: {timing.summary()}")
    assert timing.summary()["max"] < 6000


def _run_excitation(toolchain, tmp_path_factory, spec, n):
    cfg = FirmwareConfig(name="twsbr_exc", excitation=spec, calib_samples=1)
    folder = write_sketch(tmp_path_factory.mktemp("exc"), BaselineCore(), cfg)
    exe = build_host(folder)
    acc, gyro = _raw(0.0)
    ticks = [TickIn(acc=acc, gyro=gyro), "start"] + [TickIn(acc=acc, gyro=gyro) for _ in range(n)]
    out = host_app(exe, ticks)[1:]
    assert all(o.motors_on for o in out)
    return np.array([o.r for o in out])


def test_prbs_is_bit_exact_with_the_host_generator(toolchain, tmp_path_factory):
    for spec, kw in (("prbs:amp=40,hold=4,seed=1,order=10", dict(amp=40, hold=4, seed=1, order=10)),
                     ("prbs:amp=25,hold=1,seed=44257,order=16", dict(amp=25, hold=1, seed=44257, order=16)),
                     ("prbs:amp=60,hold=3,seed=0,order=7", dict(amp=60, hold=3, seed=0, order=7))):
        r = _run_excitation(toolchain, tmp_path_factory, spec, 5000)
        assert np.array_equal(r, prbs(5000, **kw)), spec


def test_chirp_and_multisine_within_one_count(toolchain, tmp_path_factory):
    r = _run_excitation(toolchain, tmp_path_factory, "chirp:amp=40,fmin=0.1,fmax=15,period=20", 4000)
    want = chirp(4000, rate=200.0, amp=40, fmin=0.1, fmax=15.0)
    assert np.max(np.abs(r - want)) <= 1
    r = _run_excitation(toolchain, tmp_path_factory, "multisine:amp=40,fmin=0.1,fmax=15,period=10", 4000)
    want = np.tile(multisine(2000, rate=200.0, amp=40, fmin=0.1, fmax=15.0), 2)
    assert np.max(np.abs(r - want)) <= 1


def test_atan2_table_and_accuracy():
    assert list(ATAN_TABLE) == atan_table()
    rng = np.random.default_rng(0)
    ys, xs = rng.integers(-32768, 32768, 20000), rng.integers(-32768, 32768, 20000)
    err = max(abs(atan2_u(int(y), int(x)) / 2**24 - math.atan2(y, x)) for y, x in zip(ys, xs) if x or y)
    assert err < 5e-5
    assert atan2_u(0, 0) == 0 and atan2_u(0, -5) == 52707179 and atan2_u(-1, 0) == -26353589
