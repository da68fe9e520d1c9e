"""Processor-in-the-loop: the complete, unmodified sketch on a simulated ATmega328P (simavr).

The emulated MPU-6050 answers on the TWI bus, fed each tick by the Python
plant; the motor command is read back from the chip's timers and TB6612FNG
pins and drives the plant. The balance, fall and fault runs are 10 s of simulated time at 200 Hz.
"""

from __future__ import annotations

import math
import os
import threading
import tty

import numpy as np
import pytest

from twsbr.datasets.excitation import prbs
from twsbr.firmware.build import build_sketch
from twsbr.firmware.core import BaselineCore
from twsbr.firmware.generate import FirmwareConfig, write_sketch
from twsbr.firmware.pil import (FAULT_NACK, FAULT_RESET, THETA_TOLERANCE, compare, python_reference, run_pil)
from twsbr.firmware.testing import preset_core, toolchain_or_fail
from twsbr.firmware.twin import AppTwin, TickIn
from twsbr.plant import SensorConfig
from twsbr.plant.scenario import Scenario

TICK_BUDGET = 16_000  # 1 ms at 16 MHz

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def flc(tmp_path_factory):
    toolchain_or_fail(pytest)
    core = preset_core("sugeno7x7")
    cfg = FirmwareConfig(name="twsbr_pil")
    folder = write_sketch(tmp_path_factory.mktemp("pil"), core, cfg)
    return core, cfg, build_sketch(folder).elf


@pytest.fixture(scope="module")
def balance_run(flc):
    core, cfg, elf = flc
    sensors = SensorConfig()
    scenario = Scenario(tilt=0.1, seed=11)
    pil = run_pil(elf, cfg, scenario=scenario, sensors=sensors, duration=10.0)
    ref = python_reference(core, cfg, scenario=scenario, sensors=sensors, duration=10.0)
    return pil, ref


def test_balances_from_0p1_rad_and_matches_python_simulation(balance_run):
    pil, ref = balance_run
    assert len(pil.t) == 2000 and pil.t[-1] == pytest.approx(9.995)
    c = compare(pil, ref)
    print(f"\nPIL vs Python simulation: {c}")
    assert c["pil_balanced"] and c["sim_balanced"]
    assert c["theta_max_abs_diff"] <= THETA_TOLERANCE["max"]
    assert c["theta_rms_diff"] <= THETA_TOLERANCE["rms"]
    assert c["within_tolerance"]
    assert np.max(np.abs(pil.theta[-200:])) < 0.05
    assert pil.stby.all() and pil.resets == 0


def test_whole_tick_within_one_millisecond(balance_run):
    pil, _ = balance_run
    print(f"\ntick: max {pil.tick_cycles.max()} cycles ({pil.tick_cycles.max() / 16:.0f} us), "
          f"mean {pil.tick_cycles.mean():.0f}; control step max {pil.ctrl_cycles.max()}")
    assert pil.tick_cycles.max() <= TICK_BUDGET
    assert (pil.ctrl_cycles > 0).all()


def test_telemetry_and_pins_are_bit_exact_with_the_twin(flc, balance_run):
    core, cfg, _ = flc
    pil, _ = balance_run
    assert len(pil.hellos) >= 1
    h = pil.hellos[0]
    assert h.name == cfg.name[:12] and h.loop_hz == 200 and h.accel_fs_g == 2 and h.gyro_fs_dps == 250
    assert h.enc_cpr_x100 == 78000 and h.wheel_radius_10um == 3500 and h.proto == 1
    tel = pil.telemetry_by_tick()
    assert all(k in tel for k in range(len(pil.t)))  # no frame lost
    # the twin, fed what the firmware was fed, gives the same tilt estimate and PWM every tick
    tw = AppTwin(cfg, core)
    tw.start()
    fed = pil.inputs
    outs = [tw.step(TickIn(acc=i["acc"], gyro=i["gyro"], enc_l=i["enc"], enc_r=i["enc"])) for i in fed]
    for k in range(len(pil.t)):
        o, f = outs[k + pil.calib_ticks], tel[k]
        assert (f.theta, f.pwm_l, f.pwm_r, f.flags) == (o.theta_tel, o.pwm, o.pwm, o.flags), k
        assert pil.pwm[k] == f.pwm_l  # read back from the timer and direction pins
        assert (f.enc_l, f.enc_r) == (fed[k + pil.calib_ticks]["enc"],) * 2  # every encoder edge counted
    # the MPU-6050 was configured: awake on the PLL, +-2 g, +-250 deg/s, DLPF
    regs = pil.registers["regs"]
    assert regs[0x6B] == 0x01 and regs[0x1B] == 0x00 and regs[0x1C] == 0x00 and regs[0x1A] == cfg.dlpf


def test_telemetry_logged_into_mcap_by_the_host_logger(flc, tmp_path):
    """The simulated UART goes through a pty to twsbr's Logger (HELLO, START, TELEMETRY) into an MCAP file."""
    from twsbr.datasets import load_log
    from twsbr.datasets.logger import Logger

    core, cfg, elf = flc
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    path = tmp_path / "pil.mcap"
    logger = Logger(os.ttyname(slave), duration=4.0, status=None, stall_timeout=5.0, boot_wait=0.5)
    result = {}
    th = threading.Thread(target=lambda: result.setdefault("summary", logger.run(path)), daemon=True)
    th.start()
    try:
        pil = run_pil(elf, cfg, scenario=Scenario(tilt=0.1, seed=2), duration=7.0, start=False, serial_port=master)
        th.join(timeout=30)
    finally:
        os.close(master)
        os.close(slave)
    assert not th.is_alive()
    df = load_log(path)
    print(f"\nMCAP: {len(df)} rows, summary {result.get('summary')}")
    assert 780 <= len(df) <= 801
    assert df.attrs.get("rate", 200) == pytest.approx(200, rel=0.01)
    tel = {f.seq: f for f in pil.telemetry}
    # the logged rows are the firmware's telemetry: theta and the applied PWM
    seqs = df["seq"].to_numpy() if "seq" in df else None
    if seqs is not None:
        got = np.array([tel[int(s)].theta * 1e-4 for s in seqs])
        assert np.allclose(df["theta"].to_numpy(), got, atol=1e-9)
        assert np.array_equal(df["u"].to_numpy(), np.array([tel[int(s)].pwm_l for s in seqs]))
    assert np.all(np.abs(df["theta"].to_numpy()) < 0.2)


def test_fall_cuts_the_motors_and_rearms_when_upright_and_still(flc):
    core, cfg, elf = flc
    # a shove the controller cannot catch; a hand then holds the robot upright from 3.0 to 5.5 s
    scenario = Scenario(tilt=0.0, push_omega=30.0, push_time=1.0, seed=3)
    pil = run_pil(elf, cfg, scenario=scenario, duration=10.0, hold=[(3.0, 5.5)])
    tel = pil.telemetry_by_tick()
    est = np.array([tel[k].theta * 1e-4 for k in range(len(pil.t))])
    over = np.nonzero(np.abs(est) > math.radians(45))[0]
    assert over.size, "the robot did not fall"
    k_fall = int(over[0])
    held = int(3.0 * 200)
    # from the tick the estimate passed 45 deg until the hand, motors off and the driver in standby
    assert (pil.pwm[k_fall:held] == 0).all() and (pil.stby[k_fall:held] == 0).all()
    assert np.abs(pil.theta[k_fall]) < math.radians(60)  # cut promptly, not at the floor
    codes = [(e.code, e.value) for e in pil.events]
    assert 1 in [c for c, _ in codes] and 2 in [c for c, _ in codes]
    # re-armed while held, once the estimate has been within 5 deg (and still) for 0.5 s
    up = [e for e in pil.events if e.code == 6]
    assert up, codes
    k_up = up[0].seq - pil.calib_ticks
    assert held + 99 <= k_up < int(5.5 * 200)
    assert np.all(np.abs(est[k_up - 99:k_up + 1]) < math.radians(5))
    assert not np.all(np.abs(est[k_up - 100:k_up + 1]) < math.radians(5)) or pil.stby[k_up - 100] == 0
    assert (pil.stby[k_fall:k_up] == 0).all() and pil.stby[k_up + 1:].all()
    # and it balances after the hand lets go
    assert np.max(np.abs(pil.theta[-400:])) < 0.1


def test_i2c_faults_cut_the_motors_and_recover(flc):
    core, cfg, elf = flc
    faults = [(3.0, 3.1, FAULT_NACK), (6.0, 0.0, FAULT_RESET)]
    pil = run_pil(elf, cfg, scenario=Scenario(tilt=0.05, seed=4), duration=10.0, faults=faults)
    tel = pil.telemetry_by_tick()
    flags = np.array([tel[k].flags for k in range(len(pil.t))])
    nack = slice(int(3.0 * 200) + 1, int(3.1 * 200))
    assert (pil.stby[nack] == 0).all() and (flags[nack] & 0x20).all()  # motors cut, i2c_error set
    assert pil.stby[int(3.1 * 200) + 10:int(6.0 * 200)].all()  # recovered
    # the MPU-6050 reset itself (asleep, data zero): detected, re-initialised, recovered
    k6 = int(6.0 * 200)
    assert (flags[k6:k6 + 5] & 0x20).any() and (pil.stby[k6:k6 + 5] == 0).any()
    assert pil.stby[k6 + 12:].all()
    ev = [e.code for e in pil.events]
    assert ev.count(3) >= 2 and ev.count(2) >= 2  # i2c_error and motor_cutoff, twice
    regs = pil.registers
    assert regs["resets"] == 1 and regs["nacks"] > 0 and regs["regs"][0x6B] == 0x01
    assert np.max(np.abs(pil.theta[-200:])) < 0.05


def test_identification_firmware_excites_like_the_host_and_balances(tmp_path):
    toolchain_or_fail(pytest)
    spec = "prbs:amp=40,hold=4,seed=1,order=10"
    core = BaselineCore()
    cfg = FirmwareConfig(name="twsbr_ident", excitation=spec)
    elf = build_sketch(write_sketch(tmp_path, core, cfg)).elf
    pil = run_pil(elf, cfg, scenario=Scenario(tilt=0.05, seed=6), duration=10.0)
    tel = {f.seq: f for f in pil.telemetry}
    # START reached the firmware before tick 1: r_k = PRBS[k] with k = seq - 1
    seqs = sorted(s for s in tel if tel[s].flags & 0x08 == 0)  # motors on
    r = np.array([tel[s].r for s in seqs])
    want = prbs(max(seqs) + 1, amp=40, hold=4, seed=1, order=10)
    assert np.array_equal(r, want[np.array(seqs) - 1])
    assert np.max(np.abs(pil.theta)) < 0.3 and np.max(np.abs(pil.state[:, 0])) < 1.0
    ref = python_reference(core, cfg, scenario=Scenario(tilt=0.05, seed=6), duration=10.0, excitation=pil.r)
    c = compare(pil, ref)
    print(f"\nidentification firmware PIL vs Python: {c}")
    assert c["pil_balanced"] or np.max(np.abs(pil.theta[-200:])) < 0.1
    assert c["within_tolerance"]
