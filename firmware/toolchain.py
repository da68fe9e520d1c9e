"""Find the AVR toolchain, Debian's Arduino core and simavr.

Everything the firmware commands and tests run is a Debian package:
``gcc-avr``, ``avr-libc``, ``binutils-avr`` (compile and size the sketch),
``arduino-core-avr``, ``arduino-mk`` and ``arduino-builder`` (the Arduino
builds of the same sketch), ``simavr`` and ``libsimavr-dev`` with ``libelf-dev`` and
``pkg-config`` (the harness), ``make`` and a host C compiler. A missing piece
raises :class:`~twsbr.errors.ToolchainError` whose message is the one
``apt-get install`` command that fixes it (``firmware/setup_toolchain.sh`` in
the repository runs it when root).
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from twsbr.errors import ToolchainError

__all__ = ["Toolchain", "find_toolchain", "APT_PACKAGES", "install_command"]

#: Debian packages of the firmware toolchain, in install order.
APT_PACKAGES = (
    "gcc-avr",
    "avr-libc",
    "binutils-avr",
    "simavr",
    "libsimavr-dev",
    "arduino-core-avr",
    "arduino-mk",
    "arduino-builder",
    "libelf-dev",
    "pkg-config",
    "make",
    "gcc",
)

_ARDUINO_DIRS = ("/usr/share/arduino",)


def install_command(packages=APT_PACKAGES) -> str:
    """The one command that installs ``packages``."""
    prefix = "" if hasattr(os, "geteuid") and os.geteuid() == 0 else "sudo "
    return f"{prefix}apt-get install {' '.join(packages)}"


@dataclass(frozen=True)
class Toolchain:
    """Paths of the tools the firmware build, the harness and the tests use.

    Attributes
    ----------
    avr_gcc, avr_gxx, avr_size, avr_objcopy : str
        The AVR cross tools.
    make, cc : str
        GNU make and the host C compiler.
    arduino_dir : str
        Root of Debian's Arduino install (``/usr/share/arduino``), holding
        ``hardware/arduino/avr`` (core 1.8.x) and ``Arduino.mk``.
    arduino_core : str
        ``hardware/arduino/avr`` under ``arduino_dir``.
    arduino_mk : str
        Path of arduino-mk's ``Arduino.mk``.
    simavr_include : str
        Folder of simavr's headers (``sim_avr.h``).
    """

    avr_gcc: str
    avr_gxx: str
    avr_size: str
    avr_objcopy: str
    make: str
    cc: str
    arduino_dir: str
    arduino_core: str
    arduino_mk: str
    simavr_include: str

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def _which(name: str) -> str | None:
    return shutil.which(name)


def find_toolchain(*, need_arduino: bool = True, need_simavr: bool = True, need_builder: bool = False) -> Toolchain:
    """Locate the toolchain, or raise with the command that installs what is missing.

    Parameters
    ----------
    need_arduino : bool
        Require Debian's Arduino core and arduino-mk (for building the sketch).
    need_simavr : bool
        Require simavr's library and headers (for the harness).
    need_builder : bool
        Require ``arduino-builder`` (the Arduino IDE's build engine).

    Raises
    ------
    ToolchainError
        A tool or package is missing; the message names the packages and the
        ``apt-get install`` command.
    """
    missing: list[str] = []
    tools = {}
    for key, exe, pkg in (
        ("avr_gcc", "avr-gcc", "gcc-avr"),
        ("avr_gxx", "avr-g++", "gcc-avr"),
        ("avr_size", "avr-size", "binutils-avr"),
        ("avr_objcopy", "avr-objcopy", "binutils-avr"),
        ("make", "make", "make"),
        ("cc", "cc", "gcc"),
    ):
        path = _which(exe)
        if path is None:
            missing.append(pkg)
        tools[key] = path or ""
    if not Path("/usr/lib/avr/include/avr/io.h").exists():
        missing.append("avr-libc")
    arduino_dir = next((d for d in _ARDUINO_DIRS if Path(d, "hardware/arduino/avr/cores/arduino").is_dir()), "")
    arduino_core = str(Path(arduino_dir, "hardware/arduino/avr")) if arduino_dir else ""
    arduino_mk = str(Path(arduino_dir or _ARDUINO_DIRS[0], "Arduino.mk"))
    if need_arduino:
        if not arduino_dir:
            missing.append("arduino-core-avr")
        if not Path(arduino_mk).is_file():
            missing.append("arduino-mk")
    if need_builder and not _which("arduino-builder"):
        missing.append("arduino-builder")
    simavr_include = "/usr/include/simavr"
    if need_simavr:
        if not Path(simavr_include, "sim_avr.h").is_file():
            missing.append("libsimavr-dev")
        if not _which("simavr"):
            missing.append("simavr")
        if not Path("/usr/include/libelf.h").exists() and not Path("/usr/include/gelf.h").exists():
            missing.append("libelf-dev")
        if not _which("pkg-config"):
            missing.append("pkg-config")
    if missing:
        pkgs = list(dict.fromkeys(missing))
        raise ToolchainError(
            f"the firmware toolchain is incomplete (missing: {', '.join(pkgs)}); run:  {install_command(pkgs)}"
        )
    return Toolchain(
        arduino_dir=arduino_dir,
        arduino_core=arduino_core,
        arduino_mk=arduino_mk,
        simavr_include=simavr_include,
        **tools,
    )
