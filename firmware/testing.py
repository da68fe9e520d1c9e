"""Helpers shared by the firmware tests and the benchmark (cached fixtures, toolchain check).

Compiling a Mamdani lookup table takes tens of seconds, so the control cores
of the presets are built once per process and reused.
"""

from __future__ import annotations

import functools
import os

from twsbr.errors import ToolchainError
from twsbr.firmware.toolchain import find_toolchain

__all__ = ["require_toolchain", "preset_core", "preset_program", "in_ci"]


def in_ci() -> bool:
    """Whether we run in CI (``CI=true``), where a missing toolchain is a failure."""
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


def require_toolchain():
    """The toolchain, or a :class:`ToolchainError` naming the install command.

    The firmware tests call this and *fail* (never skip) when it raises: in CI
    a missing toolchain is an error, and outside CI the message says what to run.
    """
    return find_toolchain()


@functools.lru_cache(maxsize=None)
def preset_program(name: str, *, max_error: float = 0.01, budget: int = 8192, grid: str = "optimized"):
    """The fixed-point program (``lut.json`` contents) of a fuzzy preset, compiled once."""
    from twsbr.fuzzy import preset
    from twsbr.fuzzy.fixed_point import FixedPointProgram
    from twsbr.fuzzy.lut import compile_lut

    desc = preset(name)
    lut, _report = compile_lut(desc, max_error=max_error, budget=budget, grid=grid)
    return FixedPointProgram.from_description(desc, lut)


def preset_core(name: str):
    """A :class:`~twsbr.firmware.lutcore.LutCore` of a fuzzy preset (``paper``, ``pd7x7``, ``sugeno7x7``)."""
    from twsbr.firmware.lutcore import LutCore

    return LutCore(preset_program(name))


def toolchain_or_fail(pytest_module):
    """Call from a fixture: ``pytest.fail`` with the install command if the toolchain is missing."""
    try:
        return require_toolchain()
    except ToolchainError as exc:  # never a skip: see the module docstring
        pytest_module.fail(str(exc), pytrace=False)
