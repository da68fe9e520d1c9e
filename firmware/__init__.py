"""twsbr.firmware: the UNO sketch generator, its builds, and its verification in simavr.

- :func:`~twsbr.firmware.generate.write_sketch`, :class:`~twsbr.firmware.generate.FirmwareConfig`,
  :func:`~twsbr.firmware.generate.firmware_config` -- the sketch folder for a robot;
- :class:`~twsbr.firmware.lutcore.LutCore` (table FLC of ``docs/fixed_point.md``) and
  :class:`~twsbr.firmware.core.BaselineCore` (identification firmware) -- controller cores,
  C code plus a bit-exact Python reference;
- :func:`~twsbr.firmware.build.build_sketch` (avr-gcc or arduino-mk), :func:`~twsbr.firmware.build.build_host`;
- :class:`~twsbr.firmware.harness.Harness` -- the simavr harness; :func:`~twsbr.firmware.pil.run_pil` --
  processor-in-the-loop runs against :mod:`twsbr.plant`; :class:`~twsbr.firmware.twin.AppTwin` -- the
  bit-exact twin of the per-tick arithmetic.

See ``docs/firmware.md``. Heavy modules are imported on first use.
"""

from __future__ import annotations

import importlib

__all__ = ["write_sketch", "FirmwareConfig", "firmware_config", "LutCore", "BaselineCore", "load_core",
           "build_sketch", "build_host", "Harness", "run_pil", "AppTwin", "find_toolchain"]

_WHERE = {
    "write_sketch": "generate", "FirmwareConfig": "generate", "firmware_config": "generate",
    "LutCore": "lutcore", "load_core": "lutcore", "BaselineCore": "core",
    "build_sketch": "build", "build_host": "build", "Harness": "harness", "run_pil": "pil",
    "AppTwin": "twin", "find_toolchain": "toolchain",
}


def __getattr__(name):
    if name in _WHERE:
        return getattr(importlib.import_module(f"twsbr.firmware.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'twsbr.firmware' has no attribute {name!r}")
