"""Firmware generation and the real AVR toolchain: the sketch builds with avr-gcc and arduino-mk.

A missing toolchain fails these tests (with the apt-get command), in CI and
outside it: they never skip.
"""

from __future__ import annotations

import argparse
import json
import re

import pytest

from twsbr.errors import FileFormatError, ParameterError
from twsbr.firmware.build import FLASH_LIMIT, RAM_LIMIT, build_sketch, elf_size
from twsbr.firmware.core import BaselineCore
from twsbr.firmware.generate import DEFAULT_PINS, FirmwareConfig, firmware_config, write_sketch
from twsbr.firmware.testing import preset_core, toolchain_or_fail
from twsbr.files import write_json
from twsbr.plant.params import RobotParams, save_robot


@pytest.fixture(scope="module")
def toolchain():
    return toolchain_or_fail(pytest)


@pytest.fixture(scope="module")
def paper_sketch(tmp_path_factory):
    out = tmp_path_factory.mktemp("fw_paper")
    return write_sketch(out, preset_core("paper"), FirmwareConfig(name="twsbr_paper"))


def test_sketch_folder_layout(paper_sketch):
    names = {p.name for p in paper_sketch.iterdir()}
    for f in ("twsbr_paper.ino", "twsbr_control.h", "twsbr_control.c", "twsbr_lut_table.h", "twsbr_app.c",
              "twsbr_config.h", "Makefile", "Makefile.arduino", "config.json"):
        assert f in names
    assert (paper_sketch / "host" / "twsbr_host.c").is_file()
    # the portable C core has no Arduino headers and the API
    for f in ("twsbr_control.h", "twsbr_control.c", "twsbr_app.c", "twsbr_app.h", "twsbr_excite.c", "twsbr_proto.c"):
        text = (paper_sketch / f).read_text()
        assert "Arduino.h" not in text and "Wire.h" not in text, f
    h = (paper_sketch / "twsbr_control.h").read_text()
    for sym in ("TWSBR_RATE_HZ", "TWSBR_THETA_LSB_RAD", "TWSBR_OMEGA_LSB_RAD_S", "TWSBR_SPEED_LSB_M_S",
                "void twsbr_control_reset(void);", "int16_t twsbr_control_step(int16_t theta, int16_t omega, int16_t speed);"):
        assert sym in h
    # tables in flash
    assert "PROGMEM" in (paper_sketch / "twsbr_pgm.h").read_text()
    assert "TWSBR_PROGMEM" in (paper_sketch / "twsbr_lut_table.h").read_text()
    # Debian's core 1.8.7 + avr-gcc 5.4 need DECIMAL_DIG: both build files set it
    for mk in ("Makefile", "Makefile.arduino"):
        assert "-DDECIMAL_DIG=__DECIMAL_DIG__" in (paper_sketch / mk).read_text()
    # the sketch uses a hardware timer for the tick, the watchdog and Wire at 400 kHz, never delay() in loop()
    ino = (paper_sketch / "twsbr_paper.ino").read_text()
    assert "TIMER2_COMPA_vect" in ino and "wdt_enable" in ino and "setClock(400000UL)" in ino
    assert "setWireTimeout" in ino and "requestFrom((uint8_t)MPU_ADDR, (uint8_t)14)" in ino
    loop = ino[ino.index("void loop(void)"):]
    assert "delay(" not in loop
    cfg = json.loads((paper_sketch / "config.json").read_text())
    assert re.fullmatch(r"0x[0-9A-F]{8}", cfg["config_hash"])


def test_builds_avr_gcc_and_arduino_mk_within_limits(toolchain, paper_sketch):
    res = build_sketch(paper_sketch, method="make")
    print(f"\navr-gcc: flash {res.flash} B, static RAM {res.ram} B")
    assert 4000 < res.flash <= FLASH_LIMIT
    assert 300 < res.ram <= RAM_LIMIT
    res2 = build_sketch(paper_sketch, method="arduino-mk")
    print(f"arduino-mk (core {toolchain.arduino_core}): flash {res2.flash} B, static RAM {res2.ram} B")
    assert res2.flash <= FLASH_LIMIT and res2.ram <= RAM_LIMIT
    assert abs(res2.flash - res.flash) < 2048
    assert elf_size(res.elf) == (res.flash, res.ram)
    assert res.hex.endswith(".hex")
    # and the Arduino IDE's build engine on the folder as it is (prototypes, core, Wire; no extra library)
    res3 = build_sketch(paper_sketch, method="arduino-builder")
    print(f"arduino-builder (IDE engine): flash {res3.flash} B, static RAM {res3.ram} B")
    assert res3.flash <= FLASH_LIMIT and res3.ram <= RAM_LIMIT


@pytest.mark.parametrize("spec", ["prbs:amp=40,hold=4,seed=1,order=10", "multisine:amp=40,fmin=0.1,fmax=15,period=10",
                                  "chirp:amp=30,fmin=0.2,fmax=10,period=20", "none"])
def test_identification_firmware_builds(toolchain, tmp_path, spec):
    cfg = FirmwareConfig(name="twsbr_ident", excitation=spec)
    folder = write_sketch(tmp_path, BaselineCore(), cfg)
    res = build_sketch(folder)
    assert res.within_limits, res
    hdr = (folder / "twsbr_config.h").read_text()
    kind = {"prbs": 1, "multisine": 2, "chirp": 3, "none": 0}[spec.split(":")[0]]
    assert f"#define TWSBR_EXC_KIND {kind}" in hdr
    if kind == 2:
        assert "TWSBR_MS_N 2000" in (folder / "twsbr_excite_table.h").read_text()


def test_robot_file_overrides_pins_and_settings(tmp_path):
    robot = tmp_path / "robot.toml"
    save_robot(robot, RobotParams(R=0.04), {"sensors": {"counts_per_rev": 1560.0, "filter_weight": 0.99},
                                            "pins": {"pwm_l": 5, "enc_r_b": 14, "in1_l": 11, "inv_r": 1},
                                            "firmware": {"fall_angle_deg": 40.0, "name": "bot7"}})
    from twsbr.plant.params import load_robot

    params, extra = load_robot(robot)
    cfg = firmware_config(params, extra)
    assert cfg.name == "bot7" and cfg.pins["pwm_l"] == 5 and cfg.pins["in1_l"] == 11 and cfg.pins["inv_r"] == 1
    assert cfg.counts_per_rev == 1560 and cfg.wheel_radius == 0.04 and cfg.filter_weight == 0.99
    folder = write_sketch(tmp_path, BaselineCore(), cfg)
    hdr = (folder / "twsbr_config.h").read_text()
    assert "#define TWSBR_PIN_PWMA 5" in hdr and "#define TWSBR_PIN_AIN1 11" in hdr
    assert "#define TWSBR_MOTOR_R_INVERT 1" in hdr and "#define TWSBR_ENC_CPR_X100 156000UL" in hdr
    assert f"#define TWSBR_FILTER_W14 {round(0.01 * 16384)}" in hdr
    assert "#define TWSBR_WHEEL_RADIUS_10UM 4000" in hdr
    # the default map is the documented one
    assert FirmwareConfig().pins == {**DEFAULT_PINS, "inv_l": 0, "inv_r": 0, "enc_l_sign": 1, "enc_r_sign": 1}


@pytest.mark.parametrize("pins, what", [({"pwm_l": 3}, "PWM pin"), ({"stby": 1}, "serial"), ({"in1_l": 18}, "I2C"),
                                        ({"in2_l": 9}, "twice"), ({"bogus": 2}, "unknown pin"), ({"inv_l": 2}, "inv_l")])
def test_invalid_pin_maps_are_refused(pins, what):
    with pytest.raises(ParameterError, match=what):
        FirmwareConfig(pins=pins)


def test_invalid_settings_are_refused():
    with pytest.raises(ParameterError, match="divide 1000"):
        FirmwareConfig(rate=300)
    with pytest.raises(ParameterError, match="C identifier"):
        FirmwareConfig(name="my sketch")
    with pytest.raises(ParameterError, match="unknown \\[firmware\\]"):
        firmware_config(None, {"firmware": {"colour": "red"}})


def _cli(argv):
    from twsbr.cli import firmware as cmd

    p = argparse.ArgumentParser()
    cmd.add_arguments(p)
    return cmd.run(p.parse_args(argv))


def test_cli_writes_builds_and_reports_json(toolchain, tmp_path, capsys):
    from twsbr.firmware.testing import preset_program
    from twsbr.fuzzy.fixed_point import save_program

    lut = tmp_path / "lut.json"
    save_program(lut, preset_program("paper"))
    assert _cli([str(lut), "-o", str(tmp_path / "out"), "--build", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["build"]["flash"] <= FLASH_LIMIT and doc["build"]["ram"] <= RAM_LIMIT
    assert doc["core"]["core"] == "lut-flc" and doc["source"]["kind"] == "twsbr.lut"
    assert (tmp_path / "out" / doc["name"] / f"{doc['name']}.ino").is_file()


def test_cli_excite_text_output(toolchain, tmp_path, capsys):
    assert _cli(["--excite", "prbs:amp=40,hold=4,seed=1,order=10", "-o", str(tmp_path), "--build"]) == 0
    out = capsys.readouterr().out
    assert "flash" in out and "static RAM" in out and "twsbr_ident.ino" in out


def test_cli_refuses_other_files(tmp_path):
    model = tmp_path / "model.json"
    write_json(model, "twsbr.model", {"params": {}})
    with pytest.raises(FileFormatError, match="controller file"):
        _cli([str(model), "-o", str(tmp_path)])
    assert _cli(["-o", str(tmp_path)]) == 2
    assert _cli(["x.json", "--excite", "none", "-o", str(tmp_path)]) == 2
    with pytest.raises(FileFormatError, match="no such file"):
        _cli([str(tmp_path / "missing.json"), "-o", str(tmp_path)])
