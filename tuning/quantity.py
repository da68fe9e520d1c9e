"""Numbers with a unit suffix in the tuner's option strings (``--budget 2m``, ``tilt=5deg``, ``mass=+50%``)."""

from __future__ import annotations

import math
from typing import Mapping

__all__ = ["quantity"]


def quantity(text: str, units: Mapping[str, float]) -> float:
    """``text``, a number with an optional unit suffix, times that unit's factor.

    Parameters
    ----------
    text : str
        E.g. ``"60s"``, ``" 2 min"``, ``"0.1"`` (case and surrounding spaces ignored).
    units : mapping of str to float
        Suffix -> factor; the longest matching suffix wins (``"min"`` before ``"m"``).

    Returns
    -------
    float
        Finite.

    Raises
    ------
    ValueError
        Not a number, or not finite; callers turn it into their own message.
    """
    t = str(text).strip().lower()
    scale = 1.0
    for suffix in sorted(units, key=len, reverse=True):
        if suffix and t.endswith(suffix):
            t, scale = t[: -len(suffix)], float(units[suffix])
            break
    value = float(t) * scale
    if not math.isfinite(value):
        raise ValueError(f"{text!r} is not finite")
    return value
