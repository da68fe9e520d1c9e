"""twsbr.datasets: the serial protocol, the logger, log tables, excitation signals and the bundled logs.

Public API
----------
- :func:`load_log` (``path, *, columns=None, units=None, rate=None``) -> canonical log table
  (pandas DataFrame, SI units) from our MCAP files, CSV or Parquet; its quality
  report is ``df.attrs["quality"]``; :func:`check_log` -> :class:`LogQuality`.
- :func:`save_log` (CSV/Parquet), :func:`read_mcap`, :func:`recover_mcap`.
- :func:`load` (``name``) -> (table, metadata with the ground-truth robot) and
  :func:`names` for the bundled example logs.
- Excitation: :func:`parse_excitation`, :class:`ExcitationSpec`, :func:`prbs`,
  :func:`multisine`, :func:`chirp`, :func:`analyze_excitation`.
- Protocol and logging: :mod:`twsbr.datasets.protocol`, :class:`Logger`,
  :class:`SimulatedDevice` (see ``docs/protocol.md`` and ``docs/logging.md``).

Heavy modules are imported on first use.
"""

from __future__ import annotations

import importlib

__all__ = [
    "load_log",
    "save_log",
    "check_log",
    "LogQuality",
    "CANONICAL",
    "load",
    "names",
    "DEFAULT_DATASET",
    "parse_excitation",
    "ExcitationSpec",
    "prbs",
    "multisine",
    "chirp",
    "analyze_excitation",
    "read_mcap",
    "recover_mcap",
    "Logger",
    "LogSummary",
    "SimulatedDevice",
    "Faults",
]

_WHERE = {
    "load_log": "logs", "save_log": "logs", "CANONICAL": "logs",
    "check_log": "quality", "LogQuality": "quality",
    "load": "bundled", "names": "bundled", "DEFAULT_DATASET": "bundled",
    "parse_excitation": "excitation", "ExcitationSpec": "excitation", "prbs": "excitation",
    "multisine": "excitation", "chirp": "excitation", "analyze_excitation": "excitation",
    "read_mcap": "mcaplog", "recover_mcap": "mcaplog",
    "Logger": "logger", "LogSummary": "logger",
    "SimulatedDevice": "simdevice", "Faults": "simdevice",
}


def __getattr__(name: str):
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'twsbr.datasets' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"twsbr.datasets.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + __all__)
