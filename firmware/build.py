"""Build the sketch (plain avr-gcc or arduino-mk), the host test driver and the simavr harness."""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from twsbr.errors import ToolchainError
from twsbr.firmware.toolchain import find_toolchain

__all__ = ["BuildResult", "build_sketch", "build_host", "build_avr_driver", "build_harness", "elf_size", "FLASH_LIMIT", "RAM_LIMIT"]

#: Limits of the issue: flash <= 24 KB (the UNO has 32 KB, 0.5 KB of it the bootloader), static RAM <= 1 KB.
FLASH_LIMIT = 24 * 1024
RAM_LIMIT = 1024


@dataclass(frozen=True)
class BuildResult:
    """A built firmware image.

    Attributes
    ----------
    elf, hex : str
        Paths of the image.
    flash : int
        Program memory used, ``.text + .data`` [bytes].
    ram : int
        Static RAM, ``.data + .bss`` [bytes] (the stack and heap come on top).
    method : str
        ``make`` (plain avr-gcc), ``arduino-mk`` or ``arduino-builder``.
    """

    elf: str
    hex: str
    flash: int
    ram: int
    method: str

    def to_dict(self) -> dict:
        return dict(self.__dict__)

    @property
    def within_limits(self) -> bool:
        return self.flash <= FLASH_LIMIT and self.ram <= RAM_LIMIT


def _run(cmd, cwd, what: str, timeout: float = 600) -> str:
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    except FileNotFoundError as exc:
        raise ToolchainError(f"{what}: {exc}") from None
    except subprocess.TimeoutExpired:
        raise ToolchainError(f"{what}: timed out after {timeout:.0f} s") from None
    if proc.returncode != 0:
        tail = "\n".join((proc.stderr or proc.stdout).strip().splitlines()[-15:])
        raise ToolchainError(f"{what} failed (exit {proc.returncode}):\n{tail}")
    return proc.stdout


def elf_size(elf) -> tuple[int, int]:
    """``(flash, ram)`` of an AVR ELF from ``avr-size -A``."""
    out = _run(["avr-size", "-A", str(elf)], None, "avr-size")
    sec = {}
    for line in out.splitlines():
        m = re.match(r"^(\.\w+)\s+(\d+)\s+\d+", line)
        if m:
            sec[m.group(1)] = int(m.group(2))
    return sec.get(".text", 0) + sec.get(".data", 0), sec.get(".data", 0) + sec.get(".bss", 0)


def build_sketch(folder, *, method: str = "make", jobs: int = 2) -> BuildResult:
    """Compile a generated sketch folder for the UNO.

    Parameters
    ----------
    folder : path-like
        ``DIR/<name>`` as written by :func:`twsbr.firmware.generate.write_sketch`.
    method : {"make", "arduino-mk", "arduino-builder"}
        The plain avr-gcc ``Makefile``, ``Makefile.arduino`` (Debian's arduino-mk), or the
        Arduino IDE's build engine ``arduino-builder`` on the sketch folder as it is.
    """
    find_toolchain(need_simavr=False)
    folder = Path(folder)
    name = folder.name
    if method == "make":
        _run(["make", f"-j{jobs}", "all"], folder, f"avr-gcc build of {name}")
        elf = folder / "build" / f"{name}.elf"
        hexf = folder / "build" / f"{name}.hex"
    elif method == "arduino-mk":
        _run(["make", f"-j{jobs}", "-f", "Makefile.arduino"], folder, f"arduino-mk build of {name}")
        # arduino-mk names the image after the folder, with a trailing "_"
        elfs = sorted((folder / "build-arduino").glob("*.elf"))
        elf = elfs[0] if elfs else folder / "build-arduino" / f"{name}.elf"
        hexf = elf.with_suffix(".hex")
    elif method == "arduino-builder":
        tc = find_toolchain(need_simavr=False, need_builder=True)
        bp = folder / "build-ide"
        bp.mkdir(exist_ok=True)
        # the Arduino IDE's own build engine (prototypes, core, Wire), board uno; Debian's core needs DECIMAL_DIG
        flag = "-DDECIMAL_DIG=__DECIMAL_DIG__"
        _run(["arduino-builder", "-compile", "-hardware", f"{tc.arduino_dir}/hardware",
              "-tools", f"{tc.arduino_dir}/hardware/tools/avr", "-fqbn", "arduino:avr:uno", "-build-path", str(bp),
              "-prefs", f"compiler.cpp.extra_flags={flag}", "-prefs", f"compiler.c.extra_flags={flag}",
              str(folder / f"{name}.ino")], folder, f"arduino-builder build of {name}")
        elf = bp / f"{name}.ino.elf"
        hexf = bp / f"{name}.ino.hex"
    else:
        raise ValueError(f"unknown build method {method!r}")
    if not elf.is_file():
        raise ToolchainError(f"build of {name} produced no {elf}")
    flash, ram = elf_size(elf)
    return BuildResult(elf=str(elf), hex=str(hexf), flash=flash, ram=ram, method=method)


def build_host(folder) -> Path:
    """Compile the sketch's portable C with the host driver; returns the executable."""
    folder = Path(folder)
    _run(["make", "host"], folder, f"host build of {folder.name}")
    return folder / "build" / "twsbr_host"


def build_avr_driver(folder) -> Path:
    """Compile ``host/twsbr_host.c`` and the portable C for the ATmega328P (no Arduino core).

    This is the micro-benchmark image: the harness feeds it through its
    mailbox and times the control step with cycle markers.
    """
    find_toolchain(need_arduino=False, need_simavr=False)
    folder = Path(folder)
    out = folder / "build" / "twsbr_avr_driver.elf"
    out.parent.mkdir(parents=True, exist_ok=True)
    srcs = sorted(str(p.name) for p in folder.glob("*.c"))
    _run(["avr-gcc", "-mmcu=atmega328p", "-DF_CPU=16000000L", "-Os", "-std=gnu11", "-ffunction-sections",
          "-fdata-sections", "-Wl,--gc-sections", "-I.", "-o", str(out), "host/twsbr_host.c", *srcs],
         folder, "AVR build of the test driver")
    return out


def _cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "twsbr"


def build_harness(cache_dir=None) -> Path:
    """Build the simavr harness (once per source version); returns the executable.

    The C source and Makefile ship in ``twsbr/firmware/templates/harness``;
    the binary goes to ``cache_dir`` (default ``~/.cache/twsbr/harness-<hash>``).
    """
    find_toolchain(need_arduino=False)
    src_dir = resources.files("twsbr.firmware").joinpath("templates", "harness")
    source = src_dir.joinpath("twsbr_sim.c").read_text(encoding="utf-8")
    makefile = src_dir.joinpath("Makefile").read_text(encoding="utf-8")
    digest = hashlib.sha256((source + makefile).encode()).hexdigest()[:12]
    root = Path(cache_dir) if cache_dir else _cache_root() / f"harness-{digest}"
    exe = root / "twsbr_sim"
    if exe.is_file() and os.access(exe, os.X_OK):
        return exe
    root.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=root) as tmp:
        Path(tmp, "twsbr_sim.c").write_text(source, encoding="utf-8")
        Path(tmp, "Makefile").write_text(makefile, encoding="utf-8")
        _run(["make", "OUT=twsbr_sim"], tmp, "harness build")
        os.replace(Path(tmp, "twsbr_sim"), exe)
    return exe


def copy_tree(src, dst) -> None:
    """Copy a sketch folder (for builds that must not touch the original)."""
    shutil.copytree(src, dst, dirs_exist_ok=True)
