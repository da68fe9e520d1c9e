"""Helpers shared by the subcommands: JSON output, option parsing, log options."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np

from twsbr.errors import ParameterError

__all__ = [
    "emit_json",
    "to_jsonable",
    "parse_assignments",
    "add_log_options",
    "log_options",
    "progress",
]


def to_jsonable(obj: Any) -> Any:
    """Convert numpy scalars/arrays, tuples and non-finite floats for JSON."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        value = float(obj)
        return value if math.isfinite(value) else None
    if isinstance(obj, complex):
        return [obj.real, obj.imag]
    return obj


def emit_json(doc: Any) -> None:
    """Print exactly one JSON document on stdout."""
    sys.stdout.write(json.dumps(to_jsonable(doc), indent=1) + "\n")
    sys.stdout.flush()


def parse_assignments(text: str | list[str] | None, *, what: str = "value") -> dict[str, str]:
    """Parse ``"a=1,b=2"`` (or a list of such strings) into a dict of strings."""
    out: dict[str, str] = {}
    if not text:
        return out
    items = text if isinstance(text, list) else [text]
    for item in items:
        for part in item.split(","):
            part = part.strip()
            if not part:
                continue
            if "=" not in part:
                raise ParameterError(f"expected NAME=VALUE in {what} {part!r}")
            key, value = part.split("=", 1)
            out[key.strip()] = value.strip()
    return out


def add_log_options(parser: argparse.ArgumentParser) -> None:
    """Add the options every command that reads a log shares."""
    g = parser.add_argument_group("foreign logs")
    g.add_argument("--columns", metavar="MAP", help="map column names, e.g. t=timestamp,theta=angle,u=pwm")
    g.add_argument("--units", metavar="MAP", help="convert units, e.g. theta=deg,omega=deg/s,u=percent")
    g.add_argument("--rate", type=float, metavar="HZ", help="sample rate when the log has no time column")


def log_options(args: argparse.Namespace) -> dict[str, Any]:
    """The keyword arguments for :func:`twsbr.datasets.load_log` from parsed options."""
    return {
        "columns": parse_assignments(getattr(args, "columns", None), what="--columns") or None,
        "units": parse_assignments(getattr(args, "units", None), what="--units") or None,
        "rate": getattr(args, "rate", None),
    }


def progress(message: str) -> None:
    """One line of progress on stderr."""
    print(message, file=sys.stderr, flush=True)
